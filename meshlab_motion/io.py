"""Reading, validating and cleaning frame sets; atomic OBJ and PLY writers.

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

import glob as _glob
import os
import re
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from .errors import ParameterError, SequenceError
from .sequence import Animation, Cleaning, restore_input_order, validate_arrays

FRAME_SUFFIXES = (".obj", ".off", ".ply")
_GLOB_CHARS = re.compile(r"[*?\[]")
_DIGITS = re.compile(r"(\d+)")
_SLASH_TAIL = re.compile(rb"/\S*")

__all__ = [
    "FRAME_SUFFIXES",
    "check_output_dir",
    "clean_sequence",
    "load_sequence",
    "mesh_topology",
    "natural_key",
    "natural_sorted",
    "read_frame",
    "read_sequence_summary",
    "require_frames",
    "resolve_frame_paths",
    "select_frames",
    "sequence_summary",
    "write_obj",
    "write_obj_sequence",
    "write_ply",
]


# --------------------------------------------------------------------------------------------------
# Ordering and selection
# --------------------------------------------------------------------------------------------------
def natural_key(name: str) -> tuple:
    """Sort key that orders digit runs by value: ``1.obj < 2.obj < 10.obj``.

    Case-insensitive; the name itself breaks ties so the order is total.
    """
    parts = _DIGITS.split(str(name).lower())
    key = tuple((0, int(p), "") if i % 2 else (1, 0, p) for i, p in enumerate(parts) if p != "")
    return key, str(name)


def natural_sorted(items: Iterable) -> list:
    """``items`` (strings or paths) in natural order of their file names, then of their full paths."""
    return sorted(items, key=lambda p: (natural_key(os.path.basename(str(p))), natural_key(str(p))))


def resolve_frame_paths(source, *, sort: bool = True) -> list[Path]:
    """The frame files named by ``source``, as absolute paths in natural order.

    Parameters
    ----------
    source : str or os.PathLike or sequence of them
        A folder (its ``.obj``/``.off``/``.ply`` files, hidden files skipped), a glob pattern
        (``"run/*.obj"``), one file, or a list of files (or of folders/globs, concatenated).
    sort : bool
        Natural-sort the files by name (default). With ``False`` a list keeps the given order.

    Raises
    ------
    SequenceError
        Missing folder or file, empty folder, glob matching nothing, unsupported file type, or two
        frames with the same file name (the names are used when writing results).
    """
    if isinstance(source, (str, os.PathLike)):
        items = [source]
        single = True
    elif isinstance(source, Sequence) and not isinstance(source, bytes):
        items = list(source)
        single = False
        if not items:
            raise SequenceError("no input frames given (empty list)")
    else:
        raise ParameterError(
            f"source must be a folder, a glob or a list of files, got {type(source).__name__}"
        )

    paths: list[Path] = []
    for item in items:
        text = os.fspath(item)
        p = Path(text)
        if p.is_dir():
            found = [
                c
                for c in p.iterdir()
                if c.is_file() and not c.name.startswith(".") and c.suffix.lower() in FRAME_SUFFIXES
            ]
            if not found:
                raise SequenceError(f"{text}: folder holds no frame files ({', '.join(FRAME_SUFFIXES)})")
            paths.extend(natural_sorted(found))
        elif p.is_file():
            if p.suffix.lower() not in FRAME_SUFFIXES:
                raise SequenceError(
                    f"{text}: unsupported frame file type (expected {', '.join(FRAME_SUFFIXES)})"
                )
            paths.append(p)
        elif _GLOB_CHARS.search(text):
            found = [Path(c) for c in _glob.glob(text) if Path(c).is_file()]
            found = [c for c in found if c.suffix.lower() in FRAME_SUFFIXES]
            if not found:
                raise SequenceError(f"{text}: pattern matches no frame files")
            paths.extend(natural_sorted(found))
        else:
            raise SequenceError(f"{text}: no such folder or file")
    paths = [p.resolve() for p in paths]
    if sort and not single:
        paths = natural_sorted(paths)
    names = [p.name for p in paths]
    if len(set(names)) != len(names):
        seen: set[str] = set()
        dup = next(n for n in names if n in seen or seen.add(n))
        raise SequenceError(f"two frames are named {dup!r}; frame file names must be unique")
    return paths


def select_frames(items: Sequence, frames=None) -> list:
    """Apply a frame selection to the ordered frame list.

    ``frames`` is ``None`` (all), an int ``n`` (the first ``n``), a slice, or a string
    ``"start:stop:step"`` (Python slice syntax, 0-based, e.g. ``"0:48:2"``; a plain ``"10"`` means
    the first 10).
    """
    items = list(items)
    if frames is None:
        return items
    if isinstance(frames, bool):
        raise ParameterError(f"frames must be an int, a slice or 'start:stop:step', got {frames!r}")
    if isinstance(frames, (int, np.integer)):
        if frames < 1:
            raise ParameterError(f"frames must be at least 1, got {int(frames)}")
        sel = slice(0, int(frames))
    elif isinstance(frames, slice):
        sel = frames
    elif isinstance(frames, str):
        text = frames.strip()
        try:
            if ":" not in text:
                return select_frames(items, int(text))
            parts = text.split(":")
            if len(parts) > 3:
                raise ValueError
            nums = [int(p) if p.strip() else None for p in parts]
        except ValueError:
            raise ParameterError(f"frame selection {frames!r} is not N or start:stop:step") from None
        sel = slice(*nums)
    else:
        raise ParameterError(f"frames must be an int, a slice or 'start:stop:step', got {frames!r}")
    if sel.step is not None and sel.step <= 0:
        raise ParameterError(f"frame selection step must be positive, got {sel.step}")
    chosen = items[sel]
    if not chosen:
        raise ParameterError(f"frame selection {frames!r} selects none of the {len(items)} frames")
    return chosen


# --------------------------------------------------------------------------------------------------
# Reading one frame
# --------------------------------------------------------------------------------------------------
def _where(path: Path, frame: int | None) -> str:
    return f"{path.name} (frame {frame})" if frame is not None else path.name


def _obj_slow_vertices(lines: list[bytes], where: str, line_of_vertex) -> np.ndarray:
    """Parse ``v`` lines one by one (when the fast path fails: extra values, or a bad line)."""
    out = np.empty((len(lines), 3))
    for i, line in enumerate(lines):
        toks = line.split()[1:]
        shown = line[:60].decode(errors="replace")
        if len(toks) < 3:
            raise SequenceError(
                f"{where}: vertex {i + 1} (line {line_of_vertex(i)}) has {len(toks)} coordinates: {shown!r}"
            )
        try:
            out[i] = [float(t) for t in toks[:3]]
        except ValueError:
            raise SequenceError(
                f"{where}: cannot parse vertex {i + 1} (line {line_of_vertex(i)}): {shown!r}"
            ) from None
    return out


def _obj_vertices(vlines: list[bytes], where: str, line_of_vertex) -> np.ndarray:
    if not vlines:
        return np.zeros((0, 3))
    # Each v line must have x y z (optionally w or r g b after them, ignored).
    ntok = np.fromiter((len(line.split()) for line in vlines), dtype=np.int64, count=len(vlines))
    if (ntok == 4).all():
        try:
            flat = np.fromstring(b"\n".join([line[2:] for line in vlines]), sep=" ")
            if flat.size == 3 * len(vlines):
                return flat.reshape(-1, 3)
        except ValueError:
            pass
    return _obj_slow_vertices(vlines, where, line_of_vertex)


def _obj_slow_faces(flines: list[bytes], where: str, line_of_face) -> None:
    for i, line in enumerate(flines):
        for tok in line.split()[1:]:
            head = tok.split(b"/")[0]
            try:
                int(head)
            except ValueError:
                shown = line[:60].decode(errors="replace")
                raise SequenceError(
                    f"{where}: cannot parse face {i + 1} (line {line_of_face(i)}): {shown!r}"
                ) from None
    raise SequenceError(f"{where}: cannot parse the face lines")  # pragma: no cover


def _obj_faces(
    flines: list[bytes], nv_before: np.ndarray | None, n_vertices: int, where: str, line_of_face
) -> np.ndarray:
    """Triangles ``(M, 3) int64`` (0-based) of the ``f`` lines; polygons and bad indices raise."""
    if not flines:
        return np.zeros((0, 3), dtype=np.int64)
    ntok = np.fromiter((len(line.split()) for line in flines), dtype=np.int64, count=len(flines))
    bad = np.flatnonzero(ntok != 4)
    if bad.size:
        i = int(bad[0])
        k = int(ntok[i]) - 1
        if k > 3:
            raise SequenceError(
                f"{where}: face {i + 1} (line {line_of_face(i)}) has {k} vertices; only triangles are "
                "supported: triangulate the frames first (e.g. MeshLab 'Turn into a pure triangular mesh')"
            )
        raise SequenceError(f"{where}: face {i + 1} (line {line_of_face(i)}) has only {k} vertices")
    text = b"\n".join([line[2:] for line in flines])
    if b"/" in text:
        text = _SLASH_TAIL.sub(b"", text)
    try:
        flat = np.fromstring(text, sep=" ", dtype=np.int64)
    except ValueError:
        flat = None
    if flat is None or flat.size != 3 * len(flines):
        _obj_slow_faces(flines, where, line_of_face)
    faces = flat.reshape(-1, 3)
    if (faces == 0).any():
        i = int(np.flatnonzero((faces == 0).any(axis=1))[0])
        raise SequenceError(
            f"{where}: face {i + 1} (line {line_of_face(i)}) uses vertex index 0 (OBJ indices start at 1)"
        )
    neg = faces < 0
    if neg.any():
        # relative index -k means the k-th vertex defined before this face line
        faces = np.where(neg, nv_before[:, None] + faces, faces - 1)
    else:
        faces = faces - 1
    out = (faces < 0) | (faces >= n_vertices)
    if out.any():
        i = int(np.flatnonzero(out.any(axis=1))[0])
        j = int(np.flatnonzero(out[i])[0])
        raise SequenceError(
            f"{where}: face {i + 1} (line {line_of_face(i)}) refers to vertex {int(faces[i, j]) + 1} "
            f"but the file has {n_vertices} vertices"
        )
    return faces


def _read_obj(path: Path, frame: int | None, ref_face_text: bytes | None = None):
    """Parse an OBJ file; return ``(vertices (N,3) f64, faces (M,3) i64 or None, face_text)``.

    ``faces`` is ``None`` when the face lines are byte-identical to ``ref_face_text`` (the caller's
    frame 1), which skips re-parsing them.
    """
    where = _where(path, frame)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    if not data.strip():
        raise SequenceError(f"{where}: empty file")
    if b"\0" in data[:4096]:
        raise SequenceError(f"{where}: not a text OBJ file (binary data)")
    lines = data.splitlines()
    if b"\t" in data or data[:1] == b" " or b"\n " in data or b"\r " in data:
        lines = [line.strip().replace(b"\t", b" ") for line in lines]
    vlines = [line for line in lines if line[:2] == b"v "]
    flines = [line for line in lines if line[:2] == b"f "]
    if b"#" in data:  # trailing comments on v/f lines
        vlines = [line.split(b"#", 1)[0].rstrip() if b"#" in line else line for line in vlines]
        flines = [line.split(b"#", 1)[0].rstrip() if b"#" in line else line for line in flines]
    if not vlines:
        raise SequenceError(f"{where}: no vertices ('v' lines) in the file")
    if not flines:
        raise SequenceError(f"{where}: no faces ('f' lines) in the file")
    state: dict = {}

    def layout():  # line numbers of v and f lines, vertices defined before each f line (lazy)
        if not state:
            kind = np.array(
                [1 if line[:2] == b"v " else 2 if line[:2] == b"f " else 0 for line in lines], dtype=np.int8
            )
            fpos = np.flatnonzero(kind == 2)
            state["vline"] = np.flatnonzero(kind == 1) + 1
            state["fline"] = fpos + 1
            state["nv_before"] = np.cumsum(kind == 1)[fpos]
        return state

    def line_of_vertex(i):
        return int(layout()["vline"][i])

    def line_of_face(i):
        return int(layout()["fline"][i])

    verts = _obj_vertices(vlines, where, line_of_vertex)
    face_text = b"\n".join(flines)
    # byte-identical face lines mean identical faces (unless relative indices depend on where the
    # v lines are), so skip re-parsing them
    if ref_face_text is not None and face_text == ref_face_text and b"-" not in face_text:
        return verts, None, face_text

    needs_rel = b"-" in face_text
    nv_before = layout()["nv_before"] if needs_rel else None
    faces = _obj_faces(flines, nv_before, len(verts), where, line_of_face)
    return verts, faces, face_text


def _read_with_pymeshlab(path: Path, frame: int | None, ms=None):
    """Read an OFF/PLY (or any pymeshlab-readable) file; return ``(vertices, faces)``."""
    import pymeshlab

    where = _where(path, frame)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    if size == 0:
        raise SequenceError(f"{where}: empty file")
    ms = ms if ms is not None else pymeshlab.MeshSet()
    cwd = os.getcwd()
    try:
        ms.load_new_mesh(str(path.resolve()))
    except Exception as exc:  # pymeshlab raises its own PyMeshLabException
        msg = str(exc).strip().splitlines()
        raise SequenceError(
            f"{where}: cannot read the file: {msg[0] if msg else type(exc).__name__}"
        ) from None
    finally:
        if os.getcwd() != cwd:  # pymeshlab changes the working directory while loading
            os.chdir(cwd)
    m = ms.current_mesh()
    verts = np.array(m.vertex_matrix(), dtype=np.float64)
    faces = np.array(m.face_matrix(), dtype=np.int64).reshape(-1, 3)
    ms.clear()
    if verts.shape[0] == 0:
        raise SequenceError(f"{where}: no vertices in the file")
    if faces.shape[0] == 0:
        raise SequenceError(f"{where}: no faces in the file")
    declared = _declared_face_count(path)
    if declared is not None and faces.shape[0] > declared:
        raise SequenceError(
            f"{where}: the file's {declared} faces include polygons (pymeshlab made {faces.shape[0]} "
            "triangles of them); only triangles are supported: triangulate the frames first"
        )
    return verts, faces


def _declared_face_count(path: Path) -> int | None:
    """The face count an OFF or PLY header declares (``None`` when it cannot be told)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8192)
    except OSError:
        return None
    suffix = path.suffix.lower()
    if suffix == ".ply":
        m = re.search(rb"^element\s+face\s+(\d+)\s*$", head.split(b"end_header")[0], re.M)
        return int(m.group(1)) if m else None
    if suffix == ".off":
        text = b"\n".join(line.split(b"#")[0] for line in head.splitlines()[:20])
        toks = text.split()
        if not toks or not toks[0].endswith(b"OFF") or b"BINARY" in toks[:2]:
            return None
        try:
            return int(toks[2])
        except (IndexError, ValueError):
            return None
    return None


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
    source, *, frames=None, max_vertices: int | None = None, clean: bool = True, sort: bool = True
) -> Animation:
    """Read a frame set into an ``Animation``.

    Parameters
    ----------
    source : folder, glob pattern, file, or list of files
        See ``resolve_frame_paths``. Frames are ordered by natural sort of their file names.
    frames : None, int, slice or "start:stop:step"
        Which frames to read (see ``select_frames``); only the selected files are opened.
    max_vertices : int, optional
        Keep the first ``max_vertices`` vertices (file order) and the faces entirely among them.
    clean : bool
        Clean the mesh in every frame the same way (see ``clean_sequence``). The returned arrays are
        then the cleaned ones and ``anim.cleaning`` maps back to the input vertices.
    sort : bool
        Natural-sort a list of files (default); ``False`` keeps a list's order.

    Returns
    -------
    Animation
        ``frames (F, N, 3) float64``, ``faces (M, 3) int64``, ``names`` (file basenames),
        ``cleaning``.

    Raises
    ------
    SequenceError
        One line naming the file and 1-based frame number (position in the ordered listing) and
        what is wrong.
    ParameterError
        A bad ``frames`` or ``max_vertices``.
    """
    all_paths = resolve_frame_paths(source, sort=sort)
    chosen = select_frames(range(len(all_paths)), frames)
    paths = [all_paths[i] for i in chosen]
    numbers = [i + 1 for i in chosen]
    data, faces = _read_frames(paths, numbers)
    names = tuple(p.name for p in paths)
    if max_vertices is not None:
        data, faces = cap_vertices(data, faces, max_vertices)
    _check_finite(data, names, numbers)
    if not clean:
        return Animation(data, faces, names)
    cframes, cfaces, cleaning = clean_sequence(data, faces, names)
    return Animation(cframes, cfaces, names, cleaning)


def cap_vertices(frames: np.ndarray, faces: np.ndarray, max_vertices: int):
    """The first ``max_vertices`` vertices ``(F, K, 3)`` and the faces ``(M', 3)`` entirely among them."""
    if isinstance(max_vertices, bool) or not isinstance(max_vertices, (int, np.integer)) or max_vertices < 3:
        raise ParameterError(f"max_vertices must be an int >= 3, got {max_vertices!r}")
    k = int(max_vertices)
    if k >= frames.shape[1]:
        return frames, faces
    keep = (faces < k).all(axis=1)
    if not keep.any():
        raise ParameterError(f"max_vertices={k} keeps no face: the first {k} vertices form no triangle")
    return np.ascontiguousarray(frames[:, :k]), faces[keep]


def _check_finite(frames: np.ndarray, names, numbers) -> None:
    ok = np.isfinite(frames).all(axis=(1, 2))
    if not ok.all():
        f = int(np.flatnonzero(~ok)[0])
        v = int(np.flatnonzero(~np.isfinite(frames[f]).all(axis=1))[0])
        raise SequenceError(f"{names[f]} (frame {numbers[f]}): non-finite coordinate at vertex {v + 1}")


def _coincident_groups(frames: np.ndarray) -> np.ndarray:
    """``rep (N,) int64``: the smallest index of the vertex group that coincides in every frame."""
    n = frames.shape[1]
    rep = np.arange(n, dtype=np.int64)
    # Candidates: vertices whose frame-1 position is shared (cheap); then verify over all frames.
    p0 = frames[0] + 0.0  # -0.0 -> 0.0
    _, inv, cnt = np.unique(p0, axis=0, return_inverse=True, return_counts=True)
    cand = np.flatnonzero(cnt[inv.ravel()] > 1)
    if cand.size == 0:
        return rep
    rows = frames[:, cand].transpose(1, 0, 2).reshape(cand.size, -1) + 0.0
    _, first, inv2 = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    rep[cand] = cand[first[inv2.ravel()]]
    return rep


def clean_sequence(frames, faces, names=None) -> tuple[np.ndarray, np.ndarray, Cleaning]:
    """Clean a sequence identically in every frame.

    Parameters
    ----------
    frames : (F, N0, 3) float array
    faces : (M0, 3) int array, 0-based
    names : sequence of F str, optional (used in error messages)

    Returns
    -------
    frames : (F, N, 3) float64 array, the kept vertices in input order
    faces : (M, 3) int64 array into them, in input order
    cleaning : Cleaning
        ``to_clean (N0,)`` maps every input vertex to its cleaned index (``-1`` when removed),
        ``counts`` has ``merged_vertices``, ``unreferenced_vertices``, ``degenerate_faces``,
        ``duplicate_faces``.

    Notes
    -----
    Merging needs exact equality in every frame (see the module docstring); vectorized with
    ``np.unique`` over the frame-1 positions, then over the ``(C, F*3)`` trajectories of the
    candidates only.
    """
    frames = np.asarray(frames, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    validate_arrays(frames, faces, names)
    n0 = frames.shape[1]
    rep = _coincident_groups(frames)
    f = rep[faces]
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    keep = ~degenerate
    kept_idx = np.flatnonzero(keep)
    _, first = np.unique(np.sort(f[kept_idx], axis=1), axis=0, return_index=True)
    unique_mask = np.zeros(kept_idx.size, dtype=bool)
    unique_mask[first] = True
    n_duplicate = int(kept_idx.size - first.size)
    kept_idx = kept_idx[unique_mask]
    f = f[kept_idx]
    if f.shape[0] == 0:
        raise SequenceError("no faces left after cleaning (every face is degenerate)")
    referenced = np.zeros(n0, dtype=bool)
    referenced[f.ravel()] = True
    new_index = np.cumsum(referenced) - 1
    to_clean = np.where(referenced[rep], new_index[rep], -1).astype(np.int64)
    out_faces = new_index[f].astype(np.int64)
    out_frames = np.ascontiguousarray(frames[:, referenced])
    removed = to_clean < 0
    counts = {
        "merged_vertices": int((~removed).sum() - referenced.sum()),
        "unreferenced_vertices": int(removed.sum()),
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": n_duplicate,
    }
    cleaning = Cleaning(
        n_original=n0,
        to_clean=to_clean,
        original_faces=faces.copy(),
        removed_positions=np.ascontiguousarray(frames[:, removed]),
        counts=counts,
    )
    return out_frames, out_faces, cleaning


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


# --------------------------------------------------------------------------------------------------
# Summary (what `validate --json` prints)
# --------------------------------------------------------------------------------------------------
def mesh_topology(faces, n_vertices: int | None = None) -> dict:
    """Topology of a triangle list ``faces (M, 3) int`` (vectorized; connectivity only).

    Returns ``{"connected_components", "boundary_edges", "non_manifold_edges",
    "non_manifold_vertices", "euler_characteristic", "closed", "two_manifold"}``: an edge is a
    boundary edge with one face and non-manifold with more than two; a vertex is non-manifold when its
    faces form more than one edge-connected fan (a pinch point). Components are those of the vertex
    graph (what a graph Laplacian sees; a pinch point joins two parts), over referenced vertices.
    Boundary and non-manifold counts agree with pymeshlab's ``get_topological_measures`` (tested;
    pymeshlab counts face-connected components instead), which we do not call here because its
    non-manifold edge count varies between calls on non-manifold meshes (pymeshlab 2025.7).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    m = f.shape[0]
    n = int(f.max()) + 1 if n_vertices is None else int(n_vertices)
    # the 3 edges of every face, as (lo, hi), with their face and the corners at both ends
    ea, eb = f[:, [0, 1, 2]].ravel(), f[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
    corner_a = (np.arange(m)[:, None] * 3 + np.array([0, 1, 2])).ravel()
    corner_b = (np.arange(m)[:, None] * 3 + np.array([1, 2, 0])).ravel()
    edge_key = lo * n + hi
    order = np.argsort(edge_key, kind="stable")
    key_sorted = edge_key[order]
    counts = np.unique(key_sorted, return_counts=True)[1]
    # vertex graph -> components (referenced vertices only)
    used = np.unique(f)
    g = coo_matrix((np.ones(lo.size), (lo, hi)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    n_components = int(np.unique(labels[used]).size)
    # corner graph: link the two corners at each end of consecutive faces around every edge
    same = key_sorted[1:] == key_sorted[:-1]
    i1, i2 = order[:-1][same], order[1:][same]
    # for an edge (a, b) shared by faces, the corner of vertex lo in each face, and of vertex hi
    lo_corner = np.where(ea == lo, corner_a, corner_b)
    hi_corner = np.where(ea == lo, corner_b, corner_a)
    rows = np.concatenate([lo_corner[i1], hi_corner[i1]])
    cols = np.concatenate([lo_corner[i2], hi_corner[i2]])
    cg = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * m, 3 * m))
    _, fan = connected_components(cg, directed=False)
    vert_of_corner = f.ravel()
    pairs = np.unique(np.stack([vert_of_corner, fan], axis=1), axis=0)
    fans_per_vertex = np.bincount(pairs[:, 0], minlength=n)
    n_edges = int(counts.size)
    boundary = int((counts == 1).sum())
    nonman_e = int((counts > 2).sum())
    nonman_v = int((fans_per_vertex > 1).sum())
    return {
        "connected_components": n_components,
        "boundary_edges": boundary,
        "non_manifold_edges": nonman_e,
        "non_manifold_vertices": nonman_v,
        "euler_characteristic": int(used.size - n_edges + m),
        "closed": boundary == 0,
        "two_manifold": nonman_e == 0 and nonman_v == 0,
    }


def sequence_summary(anim: Animation, source=None, *, topology: bool = True) -> dict:
    """A JSON-ready summary of a loaded (cleaned) ``Animation``: counts, bbox, cleaning, frame order.

    With ``topology`` it also holds ``mesh_topology`` of the cleaned faces (the connectivity every
    frame shares).
    """
    c = anim.cleaning
    raw = restore_input_order(anim.frames, c)
    lo, hi = raw.reshape(-1, 3).min(axis=0), raw.reshape(-1, 3).max(axis=0)
    # merged groups as 1-based input indices
    kept = c.to_clean >= 0
    order = np.argsort(c.to_clean, kind="stable")
    order = order[kept[order]]
    tc = c.to_clean[order]
    starts = np.flatnonzero(np.r_[True, tc[1:] != tc[:-1]])
    groups = [g for g in np.split(order, starts[1:]) if g.size > 1] if order.size else []
    groups_1b = [[int(i) + 1 for i in g] for g in groups]
    # vertices that coincide in frame 1 but not in every frame: kept apart on purpose
    p0 = raw[0] + 0.0
    _, inv, cnt = np.unique(p0, axis=0, return_inverse=True, return_counts=True)
    touching = int((cnt[inv.ravel()] > 1).sum()) - sum(len(g) for g in groups)
    summary = {
        "source": [str(s) for s in source]
        if isinstance(source, (list, tuple))
        else (str(source) if source is not None else None),
        "frames": anim.n_frames,
        "vertices": int(c.n_original),
        "faces": int(c.original_faces.shape[0]),
        "bbox": {"min": lo.tolist(), "max": hi.tolist(), "diagonal": float(np.linalg.norm(hi - lo))},
        "cleaning": {
            **{k: int(v) for k, v in c.counts.items()},
            "merged_groups": groups_1b[:20],
            "n_merged_groups": len(groups_1b),
            "coincide_in_frame1_only": touching,
            "vertices_after": anim.n_vertices,
            "faces_after": anim.n_faces,
        },
        "frame_order": list(anim.names),
    }
    if topology:
        summary["topology"] = mesh_topology(anim.faces, anim.n_vertices)
    return summary


def read_sequence_summary(source, *, frames=None, max_vertices=None, sort: bool = True) -> dict:
    """Load ``source`` and return its ``sequence_summary`` (the dict ``validate --json`` prints)."""
    anim = load_sequence(source, frames=frames, max_vertices=max_vertices, clean=True, sort=sort)
    return sequence_summary(anim, source)


# --------------------------------------------------------------------------------------------------
# Writers (atomic: temporary file in the target folder, then os.replace)
# --------------------------------------------------------------------------------------------------
def _atomic_temp(path: Path):
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    return os.fdopen(fd, "wb"), Path(tmp)


def _atomic_write_bytes(path: Path, payload: bytes) -> None:
    fh, tmp = _atomic_temp(path)
    try:
        with fh:
            fh.write(payload)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _obj_bytes(vertices: np.ndarray, faces: np.ndarray, precision: int | None, header: str | None) -> bytes:
    p = 17 if precision is None else int(precision)
    vfmt = f"v %.{p}g %.{p}g %.{p}g\n"
    parts = []
    if header:
        parts.append("".join(f"# {line}\n" for line in header.splitlines()))
    parts.append((vfmt * vertices.shape[0]) % tuple(vertices.ravel().tolist()))
    parts.append(("f %d %d %d\n" * faces.shape[0]) % tuple((faces.ravel() + 1).tolist()))
    return "".join(parts).encode("ascii")


def write_obj(path, vertices, faces, *, precision: int | None = None, header: str | None = None) -> None:
    """Write one OBJ file atomically.

    Parameters
    ----------
    path : str or PathLike
    vertices : (N, 3) float array
    faces : (M, 3) int array, 0-based
    precision : int, optional
        Significant digits; ``None`` writes 17 (exact float64 round trip).
    header : str, optional
        Comment lines written first.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    validate_arrays(vertices[None], faces)
    _atomic_write_bytes(Path(path), _obj_bytes(vertices, faces, precision, header))


def check_output_dir(outdir, *, inputs=None, overwrite: bool = False) -> Path:
    """Refuse an output folder that is an input folder, or that is not empty (unless ``overwrite``).

    ``inputs`` are the input frame files (or folders); the folder of any of them is refused.
    Returns the absolute output path. Raises ``ParameterError``.
    """
    out = Path(outdir).expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{outdir}: output exists and is not a folder")
    for item in inputs or ():
        p = Path(item).resolve()
        folder = p if p.is_dir() else p.parent
        if folder == out:
            raise ParameterError(f"{outdir}: output folder is the input folder; choose another one")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ParameterError(f"{outdir}: output folder is not empty (use --overwrite to replace files)")
    return out


def write_obj_sequence(
    outdir, frames, faces, names, *, overwrite: bool = False, inputs=None, precision: int | None = None
) -> list[Path]:
    """Write one OBJ file per frame into ``outdir``; all-or-nothing, each file atomic.

    Parameters
    ----------
    outdir : str or PathLike
        Created if missing. Refused if it is the folder of any of ``inputs``, or not empty unless
        ``overwrite`` (files with other names are left alone).
    frames : (F, N, 3) float array
    faces : (M, 3) int array, 0-based
    names : sequence of F str
        File names (basenames); a ``.off``/``.ply`` suffix becomes ``.obj``.
    precision : int, optional
        Significant digits (``None``: 17, exact round trip).

    Returns
    -------
    list of Path, the files written.

    Notes
    -----
    Every frame is first written to a temporary file in ``outdir``; only when all are written are they
    renamed (``os.replace``) to their final names. On error the temporary files are removed.
    """
    frames = np.asarray(frames, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    names = [str(n) for n in names]
    validate_arrays(frames, faces, names)
    finals = []
    for n in names:
        if not n or os.path.basename(n) != n or n in (".", ".."):
            raise ParameterError(f"frame name {n!r} must be a plain file name")
        p = Path(n)
        finals.append(p.name if p.suffix.lower() == ".obj" else p.stem + ".obj")
    if len(set(finals)) != len(finals):
        raise ParameterError("frame names must be unique")
    out = check_output_dir(outdir, inputs=inputs, overwrite=overwrite)
    out.mkdir(parents=True, exist_ok=True)
    temps: list[Path] = []
    try:
        for k, name in enumerate(finals):
            fh, tmp = _atomic_temp(out / name)
            temps.append(tmp)
            with fh:
                fh.write(_obj_bytes(frames[k], faces, precision, None))
        written = []
        for tmp, name in zip(temps, finals, strict=True):
            os.replace(tmp, out / name)
            written.append(out / name)
        return written
    except BaseException:
        for tmp in temps:
            tmp.unlink(missing_ok=True)
        raise


_PLY_RESERVED = {"x", "y", "z", "red", "green", "blue", "alpha", "quality", "vertex_indices"}
_PLY_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _as_colors(colors, n: int) -> np.ndarray:
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
        raise ParameterError(f"colors must have shape ({n}, 3) or ({n}, 4), got {c.shape}")
    if np.issubdtype(c.dtype, np.floating):
        if not np.isfinite(c).all() or c.min() < 0 or c.max() > 1:
            raise ParameterError("float colors must lie in [0, 1]")
        c = np.rint(c * 255.0)
    elif c.min() < 0 or c.max() > 255:
        raise ParameterError("integer colors must lie in 0..255")
    c = c.astype(np.uint8)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((n, 1), 255, np.uint8)], axis=1)
    return c


def write_ply(path, vertices, faces, *, quality=None, colors=None, extra=None) -> None:
    """Write a binary little-endian PLY that MeshLab reads with per-vertex quality and colours.

    Parameters
    ----------
    path : str or PathLike
    vertices : (N, 3) float array (stored as float64 ``double x, y, z``)
    faces : (M, 3) int array, 0-based
    quality : (N,) float array, optional
        The per-vertex scalar MeshLab shows (``float quality``).
    colors : (N, 3) or (N, 4) array, optional
        ``uint8`` 0..255 or float in [0, 1]; written as ``uchar red green blue alpha``.
    extra : dict[str, (N,) float array], optional
        More named ``float`` vertex properties, for tools other than MeshLab (MeshLab/pymeshlab ignore
        them on import). Names must be identifiers and not clash with the standard ones.

    Written atomically (temporary file, then ``os.replace``).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    validate_arrays(v[None], f)
    n = v.shape[0]
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    values: dict[str, np.ndarray] = {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}
    if colors is not None:
        c = _as_colors(colors, n)
        for i, name in enumerate(("red", "green", "blue", "alpha")):
            fields.append((name, "u1"))
            values[name] = c[:, i]
    if quality is not None:
        q = np.asarray(quality, dtype=np.float64)
        if q.shape != (n,):
            raise ParameterError(f"quality must have shape ({n},), got {q.shape}")
        fields.append(("quality", "<f4"))
        values["quality"] = q
    for name, arr in (extra or {}).items():
        if not _PLY_NAME.match(str(name)) or name in _PLY_RESERVED:
            raise ParameterError(f"extra property name {name!r} is not a valid, free PLY property name")
        a = np.asarray(arr, dtype=np.float64)
        if a.shape != (n,):
            raise ParameterError(f"extra property {name!r} must have shape ({n},), got {a.shape}")
        fields.append((str(name), "<f4"))
        values[str(name)] = a
    vert = np.empty(n, dtype=fields)
    for name, _ in fields:
        vert[name] = values[name]
    face = np.empty(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    ply_type = {"<f8": "double", "<f4": "float", "u1": "uchar"}
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment written by meshlab-motion",
        f"element vertex {n}",
    ]
    header += [f"property {ply_type[t]} {name}" for name, t in fields]
    header += [f"element face {f.shape[0]}", "property list uchar int vertex_indices", "end_header"]
    payload = ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()
    _atomic_write_bytes(Path(path), payload)
