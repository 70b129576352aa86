"""OFF frames: a small numpy reader (polygons of any size, ``COFF`` colours, ``NOFF`` normals, ``STOFF``
texture coordinates).

OFF is text: a keyword line (``[ST][C][N]OFF``, the counts may follow on the same line), ``nv nf ne``,
``nv`` vertex lines (``x y z [nx ny nz] [r g b [a]] [s t]``) and ``nf`` face lines (``k i0 .. ik-1
[r g b [a]]``); ``#`` starts a comment. Vertex lines are parsed with one ``np.fromstring`` call, face lines
grouped by corner count with one call per group. Face colours cannot be kept (one warning). Variants this
reader does not handle (``OFF BINARY``, ``4OFF``, ``nOFF``) are read through pymeshlab, which accepts
triangles only (``exchange.meshlab``).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import SequenceError
from .frame import Format, FrameMesh
from .frame import where as _where
from .meshlab import _read_with_pymeshlab

__all__ = ["read_off_frame"]

_KEYWORD = re.compile(rb"^(ST)?(C)?(N)?OFF$")


def _numbers(text: bytes, dtype) -> np.ndarray | None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(text, sep=" ", dtype=dtype)
        except (ValueError, DeprecationWarning):
            return None


def read_off_frame(path, frame: int | None = None) -> FrameMesh:
    """Read one OFF frame with its polygons (see the module docstring). Raises ``SequenceError``."""
    path = Path(path)
    where = _where(path, frame)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    if not data.strip():
        raise SequenceError(f"{where}: empty file")
    head = data[:64].lstrip().split(None, 2)
    if not head or not head[0].endswith(b"OFF"):
        raise SequenceError(f"{where}: not an OFF file (no OFF keyword)")
    m = _KEYWORD.match(head[0])
    if m is None or (len(head) > 1 and head[1] == b"BINARY") or b"\0" in data[:4096]:
        return _with_pymeshlab(path, frame)
    has_uv, has_color, has_normal = bool(m.group(1)), bool(m.group(2)), bool(m.group(3))
    lines = [ln.split(b"#", 1)[0].replace(b"\t", b" ").strip() if b"#" in ln or b"\t" in ln else ln.strip()
             for ln in data.splitlines()]
    lines = [ln for ln in lines if ln]
    first = lines[0].split()
    body = lines[1:]
    counts = first[1:]
    if len(counts) < 2:
        if not body:
            raise SequenceError(f"{where}: cannot parse the OFF header")
        counts, body = body[0].split(), body[1:]
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        shown = b" ".join(counts)[:40]
        raise SequenceError(f"{where}: cannot parse the OFF header counts: {shown!r}") from None
    if nv <= 0:
        raise SequenceError(f"{where}: no vertices in the file")
    if nf <= 0:
        raise SequenceError(f"{where}: no faces in the file")
    if len(body) < nv + nf:
        raise SequenceError(f"{where}: the header declares {nv} vertices and {nf} faces but the file has "
                            f"{len(body)} data lines")
    width = 3 + 3 * has_normal + 2 * has_uv
    vals = _numbers(b"\n".join(body[:nv]), np.float64)
    if vals is None or vals.size not in {nv * (width + c * has_color) for c in (0, 3, 4)}:
        raise SequenceError(f"{where}: cannot parse the vertex lines")
    row = vals.reshape(nv, -1)
    k_color = row.shape[1] - width
    if not has_color and k_color:  # pragma: no cover - sizes above exclude it
        raise SequenceError(f"{where}: cannot parse the vertex lines")
    vertices = np.ascontiguousarray(row[:, :3])
    col = 3
    normals = None
    if has_normal:
        normals = np.ascontiguousarray(row[:, col : col + 3])
        col += 3
    colors = None
    lost: list[str] = []
    if has_color:
        c = row[:, col : col + k_color]
        col += k_color
        if k_color in (3, 4) and c.min() >= 0 and c.max() <= (255 if c.max() > 1 else 1):
            colors = c / 255.0 if c.max() > 1 else np.ascontiguousarray(c)
        else:
            lost.append("OFF vertex colours outside [0, 1] and 0..255")
    uv = np.ascontiguousarray(row[:, col : col + 2]) if has_uv else None

    flines = body[nv : nv + nf]
    ntok = np.fromiter((len(ln.split()) for ln in flines), dtype=np.int64, count=nf)
    firsts = _numbers(b" ".join([ln.split(None, 1)[0] for ln in flines]), np.int64)
    if firsts is None or firsts.size != nf:
        raise SequenceError(f"{where}: cannot parse the face lines")
    sizes = firsts
    short = np.flatnonzero(sizes < 3)
    if short.size:
        i = int(short[0])
        raise SequenceError(f"{where}: face {i + 1} has only {int(sizes[i])} vertices")
    extra = ntok - 1 - sizes
    if ((extra != 0) & (extra != 3) & (extra != 4)).any():
        i = int(np.flatnonzero((extra != 0) & (extra != 3) & (extra != 4))[0])
        raise SequenceError(
            f"{where}: face {i + 1} has {int(ntok[i]) - 1} values after its corner count {int(sizes[i])}"
        )
    if (extra > 0).any():
        lost.append("OFF face colours")
    start = np.cumsum(sizes) - sizes
    corners = np.empty(int(sizes.sum()), dtype=np.int64)
    for t in np.unique(ntok).tolist():  # one parse per distinct line length (a handful)
        idx = np.flatnonzero(ntok == t)
        arr = _numbers(b"\n".join([flines[i] for i in idx.tolist()]), np.float64)
        if arr is None or arr.size != idx.size * t:
            raise SequenceError(f"{where}: cannot parse the face lines")
        arr = arr.reshape(idx.size, t)
        for k in np.unique(sizes[idx]).tolist():
            sel = sizes[idx] == k
            block = arr[sel, 1 : 1 + k]
            if not np.array_equal(block, np.round(block)):
                raise SequenceError(f"{where}: face {int(idx[sel][0]) + 1} has a non-integer vertex index")
            corners[(start[idx[sel]][:, None] + np.arange(k)).ravel()] = block.astype(np.int64).ravel()
    bad = (corners < 0) | (corners >= nv)
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        i = int(np.searchsorted(np.cumsum(sizes), c, side="right"))
        raise SequenceError(
            f"{where}: face {i + 1} refers to vertex {int(corners[c]) + 1} but the file has {nv} vertices"
        )
    return FrameMesh(
        vertices=vertices, face_sizes=sizes, face_corners=corners,
        uv=uv, uv_index=None if uv is None else corners.copy(),
        normals=normals, normal_index=None if normals is None else corners.copy(),
        n_normals=0 if normals is None else nv, colors=colors, lost=lost,
    )


def _with_pymeshlab(path: Path, frame: int | None) -> FrameMesh:
    verts, faces, split = _read_with_pymeshlab(path, frame)
    lost = ["polygons of OFF files read through pymeshlab (it splits them into triangles)"] if split else []
    return FrameMesh(
        vertices=verts, face_sizes=np.full(faces.shape[0], 3, dtype=np.int64), face_corners=faces.reshape(-1),
        lost=lost,
    )


def _read_frame(path, frame, ref, normals) -> FrameMesh:
    """The registry's frame reader (``frame.Format.read``): :func:`read_off_frame` (OFF has no
    normals or parts a reference frame could spare)."""
    return read_off_frame(path, frame)


FORMAT = Format("off", "OFF frames", (".off",), frames=True, read=_read_frame,
                note="read only; binary / 4OFF / nOFF variants through pymeshlab: [meshlab]")
