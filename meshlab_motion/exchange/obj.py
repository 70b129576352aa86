"""Wavefront OBJ frames: the numpy reader and the writer."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from ..sequence import validate_arrays
from .atomic import AtomicFiles, atomic_write_bytes
from .paths import check_output_dir
from .paths import where as _where

_SLASH_TAIL = re.compile(rb"/\S*")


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
    atomic_write_bytes(Path(path), _obj_bytes(vertices, faces, precision, header))


def obj_file_names(names) -> list[str]:
    """The OBJ file name of every frame name (``.off``/``.ply`` become ``.obj``); checked plain and unique."""
    finals = []
    for n in (str(n) for n in names):
        if not n or os.path.basename(n) != n or n in (".", ".."):
            raise ParameterError(f"frame name {n!r} must be a plain file name")
        p = Path(n)
        finals.append(p.name if p.suffix.lower() == ".obj" else p.stem + ".obj")
    if len(set(finals)) != len(finals):
        raise ParameterError("frame names must be unique")
    return finals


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
    list of Path, the files written (see ``atomic.AtomicFiles``: nothing is renamed into place until
    every frame is written).
    """
    frames = np.asarray(frames, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    validate_arrays(frames, faces, list(names))
    finals = obj_file_names(names)
    out = check_output_dir(outdir, inputs=inputs, overwrite=overwrite)
    with AtomicFiles(out) as files:
        for k, name in enumerate(finals):
            files.write(name, _obj_bytes(frames[k], faces, precision, None))
    return files.written


def write_sequence(
    output, frames, surface, names, *, moved=True, overwrite=False, inputs=None, precision=None
):
    """The OBJ-folder writer ``write.write_sequence`` dispatches to (triangles only for now)."""
    if not surface.is_triangles:  # TODO(issue 8): polygons and attributes
        raise ParameterError("writing polygons is not supported yet")
    return write_obj_sequence(
        output,
        frames,
        surface.face_corners.reshape(-1, 3),
        names,
        overwrite=overwrite,
        inputs=inputs,
        precision=precision,
    )
