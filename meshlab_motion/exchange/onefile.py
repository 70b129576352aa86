"""What the one-file animation formats share (USD, PC2/MDD, glTF, Alembic): output checks, frame
selection over time samples, frame names, optional dependencies, the one-line "dropped" warning.

Frame names
    A one-file animation has no file per frame, so its frames are named ``"<stem>.<k>.obj"`` (``k`` the
    1-based sample number in the file, zero-padded to 4 digits): written to a folder they become OBJ
    files of those names, and a writer that can store names (USD, glTF) stores the input's own names
    and its reader gives them back.
Timing (``Surface.extras``)
    Readers put what they know of the timing into ``extras``: ``"fps"`` (frames per second) and
    ``"start_frame"`` (frame number of the first frame, in the source's own time code), plus a
    sub-dictionary per format (``extras["usd"]``, ``extras["pc2"]``, ...) with its header fields.
    Writers of another format use ``fps``/``start_frame`` when they have no header of their own
    (defaults: 24 fps, the format's usual first frame).
"""

from __future__ import annotations

import dataclasses
import importlib
import warnings
from pathlib import Path

import numpy as np

from .. import errors
from ..errors import ParameterError, SequenceError
from .paths import select_frames

#: fps written when the input carried none (USD's and Blender's default).
DEFAULT_FPS = 24.0


def check_output_file(output, *, inputs=None, overwrite: bool = False) -> Path:
    """Refuse an output file that is a folder, one of ``inputs``, or exists (unless ``overwrite``).

    Returns the absolute path. Raises ``ParameterError``.
    """
    out = Path(output).expanduser().resolve()
    if out.is_dir():
        raise ParameterError(f"{output}: is a folder, expected a file name")
    for item in inputs or ():
        if Path(item).expanduser().resolve() == out:
            raise ParameterError(f"{output}: output is an input file; choose another file name")
    if out.exists() and not overwrite:
        raise ParameterError(f"{output}: file exists; pass --overwrite to replace it")
    return out


def chosen_samples(path: Path, n_total: int, frames) -> list[int]:
    """0-based indices of the samples ``frames`` selects (``paths.select_frames`` semantics)."""
    if n_total < 1:
        raise SequenceError(f"{path.name}: the file holds no frames")
    return select_frames(range(n_total), frames)


def sample_names(path: Path, chosen) -> tuple[str, ...]:
    """``("walk.0001.obj", ...)``: the names of samples ``chosen`` (0-based) of the file ``path``."""
    return tuple(f"{Path(path).stem}.{k + 1:04d}.obj" for k in chosen)


def names_from_file(stored, path: Path, chosen, n_total: int) -> tuple[str, ...]:
    """The stored names of the ``chosen`` samples if there is one per sample, else :func:`sample_names`."""
    plain = stored is not None and all(
        isinstance(n, str) and n not in ("", ".", "..") and "/" not in n and "\0" not in n for n in stored
    )  # names decompress can write as files (``codec.records.decode_names`` checks them too)
    if plain and len(stored) == n_total and len(set(stored)) == n_total:
        return tuple(str(stored[k]) for k in chosen)
    return sample_names(path, chosen)


def require(module: str, extra: str, what: str):
    """Import an optional dependency or raise one line naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        pip = module.split(".")[0].replace("_", "-")
        raise SequenceError(
            f"{what} needs the optional package {pip}: pip install 'meshlab-motion[{extra}]'"
        ) from None


def warn_dropped(message: str) -> None:
    """One warning line for something a writer cannot keep (``errors.DroppedDataWarning``)."""
    category = getattr(errors, "DroppedDataWarning", UserWarning)
    warnings.warn(message, category, stacklevel=3)


def fps_and_start(extras: dict, default_start: float) -> tuple[float, float]:
    """``(fps, start_frame)`` from ``Surface.extras`` (defaults :data:`DEFAULT_FPS`, ``default_start``)."""
    fps = extras.get("fps")
    fps = float(fps) if isinstance(fps, (int, float)) and fps > 0 else DEFAULT_FPS
    start = extras.get("start_frame")
    start = float(start) if isinstance(start, (int, float)) else float(default_start)
    return fps, start


def frame_times(extras: dict, key: str, n: int):
    """``extras[fmt][key]`` when it is a list of ``n`` numbers (one per frame written), else ``None``."""
    fmt, _, name = key.partition(".")
    values = (extras.get(fmt) or {}).get(name)
    if isinstance(values, (list, tuple)) and len(values) == n:
        try:
            return [float(v) for v in values]
        except (TypeError, ValueError):
            return None
    return None


def describe_dropped(surface, *, polygons: bool = True) -> list[str]:
    """What of ``surface`` a positions-only (or triangles-only) format loses, as short phrases."""
    lost = []
    if polygons and surface.n_polygons:
        lost.append("polygons")
    for name, label in (("uv", "UVs"), ("normals", "normals"), ("colors", "vertex colours")):
        if getattr(surface, name) is not None:
            lost.append(label)
    if any(k in ("g", "o") for _, k, _ in surface.statements):
        lost.append("groups")
    if any(k == "usemtl" for _, k, _ in surface.statements) or surface.materials:
        lost.append("materials")
    return lost


def mark_moving_normals(frames, surface):
    """``surface`` with ``extras["normals_vary"]`` set when it has normals and ``frames (F, N, 3)`` move.

    A one-file animation stores (or its reader keeps) the normals of one time only, while its positions
    change from frame to frame; the normals move with the mesh, so writers recompute them per frame
    (``normals_move``) even when the positions are written unchanged (``clean``), as the OBJ frames
    reader arranges for sequences whose ``vn`` differ between frames.
    """
    if surface.normals is None or surface.extras.get("normals_vary"):
        return surface
    f = np.asarray(frames)
    if f.shape[0] < 2 or bool((f == f[:1]).all()):
        return surface
    return dataclasses.replace(surface, extras={**surface.extras, "normals_vary": True})


def normals_move(surface, moved: bool) -> bool:
    """Whether a writer recomputes ``surface``'s normals per frame: positions ``moved``, or the input's
    normals moved with the mesh (``extras["normals_vary"]``)."""
    return surface.normals is not None and (bool(moved) or bool(surface.extras.get("normals_vary")))


def weld_corner_values(face_corners, values, index, more=()):
    """Share per-corner values: corners of one vertex with identical values get one entry.

    USD's non-indexed ``faceVarying`` primvars (what Blender writes for ``st`` and ``normals``) and
    Alembic's non-indexed normals give every corner an entry of its own, so a UV seam cannot be told
    from a shared UV, nor a smooth normal (shared by the corners of a vertex, recomputed from their
    faces when the mesh moves) from a flat one (recomputed from its own face alone): without this,
    every face would come out flat-shaded once the positions move. Only a layout where no two corners
    share an entry is welded; an indexed layout is the file's own and is kept as it is. Values of
    other times (``more``: time-sampled normals) must agree too: a flat face lying in the plane of its
    smooth neighbours in one frame only is not welded to them.

    Parameters
    ----------
    face_corners : (C,) int array
        Vertex of every corner.
    values : (V, D) float array
    index : (C,) int array
        Entry of every corner (``-1``: none).
    more : sequence of (V, D) float arrays
        The same entries at other times (ignored when their shape differs from ``values``').

    Returns
    -------
    (values (V', D), index (C,)): entries in the order of their first corner.
    """
    idx = np.asarray(index, dtype=np.int64)
    ok = idx >= 0
    if not ok.any() or np.unique(idx[ok]).size != int(ok.sum()):
        return values, index
    vals = np.asarray(values)
    cols = [np.asarray(face_corners, dtype=np.float64)[ok, None], vals[idx[ok]]]
    cols += [np.asarray(m)[idx[ok]] for m in more if np.shape(m) == vals.shape]
    key = np.concatenate(cols, axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # groups by first corner
    rank = np.empty(order.size, dtype=np.int64)
    rank[order] = np.arange(order.size)
    out = np.full(idx.shape, -1, dtype=np.int64)
    out[ok] = rank[inverse.ravel()]
    return vals[idx[ok][first[order]]], out


def split_pose_normals(surface):
    """``surface`` with normals shared across vertices by coincidence split apart.

    A mesh file of one pose (a point cache's ``--topology`` rest mesh) may share one normal among
    corners of different vertices only because their values were equal in that pose: Blender's OBJ
    exporter de-duplicates ``vn`` by value, so on a straight body every vertex of a line along it uses
    one normal. When the cache moves those vertices apart, one shared normal cannot follow them all
    (``sequence.recompute_normals`` would give them the average of all their faces). So a normal keeps
    only the corners of one vertex, or of one flat face: a face whose corners all use one normal (and
    that no ``s`` statement marks smooth: ``s 0``/``s off`` or none) keeps that normal as its face
    normal. Each normal keeps its index for its first group of corners; the others get new normals
    (the same value) appended, so a layout without such sharing comes back unchanged.
    """
    from .load import _normal_layout, _refine

    idx = surface.normal_index
    if surface.normals is None or idx is None:
        return surface
    sizes = surface.face_sizes
    ok = idx >= 0
    if not ok.any():
        return surface
    start = np.cumsum(sizes) - sizes
    safe = np.where(ok, idx, -1)
    one_normal = (np.minimum.reduceat(safe, start) == np.maximum.reduceat(safe, start)) & (
        np.minimum.reduceat(safe, start) >= 0
    )
    values, per_poly = surface.face_runs("s")
    if values:
        smooth_value = np.array([v.strip().lower() not in ("0", "off") for v in values] + [False])
        one_normal &= ~smooth_value[per_poly]  # per_poly -1 (before any s) picks the False
    corner_face = np.repeat(np.arange(sizes.size), sizes)
    key = np.where(one_normal[corner_face], -1 - corner_face, surface.face_corners)
    label = _refine(idx, key)
    if np.unique(label[ok]).size == np.unique(idx[ok]).size:
        return surface
    normals, normal_index = _normal_layout(surface.normals, idx, label)
    return dataclasses.replace(surface, normals=normals, normal_index=normal_index)
