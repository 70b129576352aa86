"""Loading a frame set: read every frame, check shared connectivity, cap, clean -> ``Animation``.

A mesh animation on disk is a folder (or glob, or list) of frame files that share one triangle list.
``load_sequence`` reads them in natural order, checks that every frame has the same connectivity as
the first one, cleans the mesh identically in every frame and returns an ``Animation``.

Reading
    OBJ frames are parsed with numpy (``v`` and ``f`` lines; ``f`` entries may be ``a``, ``a/b``,
    ``a/b/c`` or ``a//c`` and negative/relative indices; ``vt``/``vn``/``g``/``o``/comments are
    ignored). That is a little faster than pymeshlab's ``load_new_mesh`` (about 13 vs 16 ms per
    horse-gallop frame, see ``benchmarks/load_speed.py``), keeps the file's vertex order exactly, skips
    re-parsing face lines that are byte-identical to frame 1's and gives line-exact error messages.
    OFF and PLY frames are read through pymeshlab.
Polygons
    Faces with more than three corners are rejected with a message naming the file, frame and face
    (for OFF/PLY: when pymeshlab returns more triangles than the header declares faces). Fan
    triangulation would be identical in every frame, but results could not be written back with the
    input's faces, so we ask for triangulated frames (e.g. MeshLab "Turn into a pure triangular mesh").
Cleaning (``clean_sequence``)
    Vertices are merged only when their coordinates are *exactly* equal in *every* frame (``-0.0``
    equals ``0.0``), so two vertices that touch in some frames and separate in others stay apart and the
    connectivity stays shared. Then faces that became degenerate (a repeated vertex index) and duplicate
    faces (the same vertex set, whatever the orientation; the first one is kept) are removed, and
    finally vertices no face references. One map is applied to every frame; ``Cleaning`` records it.
Vertex cap (``max_vertices=K``)
    Keeps the first ``K`` vertices in file order and the faces whose three corners are all among them;
    cleaning then runs on that sub-mesh (vertices left without faces count as unreferenced). The cap is
    for quick trials only.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..clean import clean_sequence
from ..errors import ParameterError, SequenceError
from ..sequence import Animation, Surface, triangle_surface
from .meshlab import _read_with_pymeshlab
from .obj import _read_obj
from .paths import resolve_frame_paths, select_frames
from .paths import where as _where


def read_frame(path, frame: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read one frame file.

    Returns
    -------
    vertices : (N, 3) float64 array
    faces : (M, 3) int64 array, 0-based

    Raises ``SequenceError`` naming the file (and ``frame``, 1-based, when given).
    """
    path = Path(path)
    if path.suffix.lower() == ".obj":
        verts, faces, _ = _read_obj(path, frame)
        return verts, faces
    return _read_with_pymeshlab(path, frame)


def _first_difference(faces: np.ndarray, ref: np.ndarray) -> str:
    i = int(np.flatnonzero((faces != ref).any(axis=1))[0])
    got = ", ".join(str(int(x) + 1) for x in faces[i])
    exp = ", ".join(str(int(x) + 1) for x in ref[i])
    return f"face {i + 1} is ({got}), expected ({exp})"


@dataclass(frozen=True, eq=False)
class RawSequence:
    """A sequence as read, before capping and cleaning: what every reader returns.

    Attributes
    ----------
    frames : (F, N0, 3) float64 array
        Positions of the input vertices in every frame.
    surface : Surface
        The input's polygons and static attributes (input vertex indices).
    names : tuple of F str
        Frame names (file basenames for frame folders; ``"<stem>.<frame>"``-style names for one-file
        formats, as their reader documents).
    numbers : tuple of F int
        1-based frame numbers used in messages (position in the ordered listing / time samples).
    notices : tuple of str
        One-line remarks the reader made (what it repaired or ignored).
    """

    frames: np.ndarray
    surface: Surface
    names: tuple
    numbers: tuple
    notices: tuple = ()


#: One-file animation formats: suffix -> module of this package with ``read_sequence(path, *, frames,
#: **options) -> RawSequence`` (and ``write_sequence``). Imported only when such a file is read.
SEQUENCE_FORMATS = {
    ".usd": "usd",
    ".usda": "usd",
    ".usdc": "usd",
    ".pc2": "pointcache",
    ".mdd": "pointcache",
    ".abc": "alembic",
    ".glb": "gltf",
    ".gltf": "gltf",
}


def sequence_format(source) -> str | None:
    """The one-file format module that reads ``source`` (``None``: a frame folder, glob or list)."""
    if isinstance(source, (str, os.PathLike)):
        suffix = Path(source).suffix.lower()
        if suffix in SEQUENCE_FORMATS:
            return SEQUENCE_FORMATS[suffix]
    return None


def read_raw(source, *, frames=None, sort: bool = True, **options) -> RawSequence:
    """Read ``source`` (frame files, or one animation file) without capping or cleaning."""
    fmt = sequence_format(source)
    if fmt is not None:
        if not Path(source).is_file():
            raise SequenceError(f"{source}: no such file")
        module = importlib.import_module(f"{__package__}.{fmt}")
        return module.read_sequence(Path(source), frames=frames, **options)
    if options:
        raise ParameterError(
            f"option(s) {', '.join('--' + k.replace('_', '-') for k in options)} apply to one-file formats "
            f"({', '.join(sorted(SEQUENCE_FORMATS))}), not to frame files"
        )
    all_paths = resolve_frame_paths(source, sort=sort)
    chosen = select_frames(range(len(all_paths)), frames)
    paths = [all_paths[i] for i in chosen]
    numbers = [i + 1 for i in chosen]
    data, faces = _read_frames(paths, numbers)
    return RawSequence(data, triangle_surface(faces), tuple(p.name for p in paths), tuple(numbers))


def _read_frames(paths: list[Path], numbers: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Read every frame; check shared connectivity; return ``(frames (F,N,3), faces (M,3))``."""
    first = paths[0]
    w0 = _where(first, numbers[0])
    ms = None
    is_obj = [p.suffix.lower() == ".obj" for p in paths]
    if not all(is_obj):
        import pymeshlab

        ms = pymeshlab.MeshSet()
    ref_text = None
    if is_obj[0]:
        v0, f0, ref_text = _read_obj(first, numbers[0])
    else:
        v0, f0 = _read_with_pymeshlab(first, numbers[0], ms)
    n, m = v0.shape[0], f0.shape[0]
    out = np.empty((len(paths), n, 3), dtype=np.float64)
    out[0] = v0
    for k in range(1, len(paths)):
        p = paths[k]
        where = _where(p, numbers[k])
        if is_obj[k]:
            v, f, _ = _read_obj(p, numbers[k], ref_text)
        else:
            v, f = _read_with_pymeshlab(p, numbers[k], ms)
        if v.shape[0] != n:
            raise SequenceError(f"{where}: connectivity differs from {w0}: {v.shape[0]} vertices vs {n}")
        if f is not None:
            if f.shape[0] != m:
                raise SequenceError(f"{where}: connectivity differs from {w0}: {f.shape[0]} faces vs {m}")
            if not np.array_equal(f, f0):
                raise SequenceError(f"{where}: connectivity differs from {w0}: {_first_difference(f, f0)}")
        out[k] = v
    return out, f0


# --------------------------------------------------------------------------------------------------
# Loading, cleaning
# --------------------------------------------------------------------------------------------------
def load_sequence(
    source,
    *,
    frames=None,
    max_vertices: int | None = None,
    clean: bool = True,
    sort: bool = True,
    **options,
) -> Animation:
    """Read a frame set (or one animation file) into an ``Animation``.

    Parameters
    ----------
    source : folder, glob pattern, file, or list of files
        See ``resolve_frame_paths``. Frames are ordered by natural sort of their file names. One file
        of a format in ``SEQUENCE_FORMATS`` (USD, point caches, ...) holds the whole animation.
    frames : None, int, slice or "start:stop:step"
        Which frames to read (see ``select_frames``); only the selected files are opened.
    max_vertices : int, optional
        Keep the first ``max_vertices`` vertices (file order) and the faces entirely among them.
    clean : bool
        Clean the mesh in every frame the same way (see ``clean.clean_sequence``). The returned arrays
        are then the cleaned ones and ``anim.cleaning`` maps back to the input vertices.
    sort : bool
        Natural-sort a list of files (default); ``False`` keeps a list's order.
    **options
        Options of one-file formats (``prim=`` for USD, ``topology=`` for point caches).

    Returns
    -------
    Animation
        ``frames (F, N, 3) float64``, ``faces (M, 3) int64`` (the fixed triangulation of the input's
        polygons, cleaned), ``names``, ``cleaning``, ``surface`` (the input's polygons and attributes),
        ``notices``.

    Raises
    ------
    SequenceError
        One line naming the file and 1-based frame number (position in the ordered listing) and
        what is wrong.
    ParameterError
        A bad ``frames`` or ``max_vertices``.
    """
    return finish_sequence(
        read_raw(source, frames=frames, sort=sort, **options), max_vertices=max_vertices, clean=clean
    )


def finish_sequence(raw: RawSequence, *, max_vertices: int | None = None, clean: bool = True) -> Animation:
    """Cap, check and clean a :class:`RawSequence` into an ``Animation`` (what every reader shares)."""
    data, surface = raw.frames, raw.surface
    if max_vertices is not None:
        data, surface = cap_vertices(data, surface, max_vertices)
    _check_finite(data, raw.names, raw.numbers)
    triangles, _ = surface.triangles()
    if not clean:
        return Animation(data, triangles, raw.names, surface=surface, notices=raw.notices)
    cframes, cfaces, cleaning = clean_sequence(data, triangles, raw.names)
    return Animation(cframes, cfaces, raw.names, cleaning, surface=surface, notices=raw.notices)


def cap_vertices(frames: np.ndarray, surface: Surface, max_vertices: int) -> tuple[np.ndarray, Surface]:
    """The first ``max_vertices`` vertices ``(F, K, 3)`` and the polygons entirely among them."""
    if isinstance(max_vertices, bool) or not isinstance(max_vertices, (int, np.integer)) or max_vertices < 3:
        raise ParameterError(f"max_vertices must be an int >= 3, got {max_vertices!r}")
    k = int(max_vertices)
    if k >= frames.shape[1]:
        return frames, surface
    sizes = surface.face_sizes
    poly_of_corner = np.repeat(np.arange(sizes.size), sizes)
    outside = np.zeros(sizes.size, dtype=bool)
    outside[poly_of_corner[surface.face_corners >= k]] = True
    keep = ~outside
    if not keep.any():
        raise ParameterError(f"max_vertices={k} keeps no face: the first {k} vertices form no polygon")
    corner_keep = keep[poly_of_corner]
    before = np.concatenate([[0], np.cumsum(keep)])  # kept polygons before polygon i
    sub = lambda a: None if a is None else a[corner_keep]  # noqa: E731
    capped = dataclasses.replace(
        surface,
        face_sizes=sizes[keep],
        face_corners=surface.face_corners[corner_keep],
        uv_index=sub(surface.uv_index),
        normal_index=sub(surface.normal_index),
        colors=None if surface.colors is None else surface.colors[:k],
        statements=tuple((int(before[min(n, sizes.size)]), kw, v) for n, kw, v in surface.statements),
    )
    return np.ascontiguousarray(frames[:, :k]), capped


def _check_finite(frames: np.ndarray, names, numbers) -> None:
    ok = np.isfinite(frames).all(axis=(1, 2))
    if not ok.all():
        f = int(np.flatnonzero(~ok)[0])
        v = int(np.flatnonzero(~np.isfinite(frames[f]).all(axis=1))[0])
        raise SequenceError(f"{names[f]} (frame {numbers[f]}): non-finite coordinate at vertex {v + 1}")


def require_frames(anim: Animation, n: int, why: str) -> None:
    """Raise ``SequenceError`` unless ``anim`` has at least ``n`` frames.

    ``why`` completes the message: ``require_frames(anim, 3, "for torsion")`` ->
    ``"needs at least 3 frames for torsion, got 2"``.
    """
    got = anim.n_frames if isinstance(anim, Animation) else int(np.asarray(anim).shape[0])
    if got < n:
        first = f" ({anim.names[0]} ...)" if isinstance(anim, Animation) and anim.names else ""
        raise SequenceError(
            f"the sequence{first} needs at least {n} frames {why}, got {got}".replace("  ", " ")
        )
