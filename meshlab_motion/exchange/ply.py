"""PLY frames: the reader (``plyfile``: polygons, colours, texture coordinates, normals) and the writer
(binary little-endian, what MeshLab reads with per-vertex quality and colours, polygons of any size).

pymeshlab triangulates polygons on load, so frames are read with ``plyfile`` (a maintained, pure-numpy
PLY library) instead. What the reader maps:

* ``vertex``: ``x y z``; ``red green blue [alpha]`` (``uchar`` 0..255 or floats in [0, 1]) -> colours;
  ``nx ny nz`` -> per-vertex normals; ``s t`` / ``u v`` / ``texture_u texture_v`` / ``texture_s
  texture_t`` -> per-vertex texture coordinates;
* ``face``: ``vertex_indices`` (or ``vertex_index``) lists of any length; MeshLab's per-corner
  ``texcoord`` lists (``2k`` floats) -> per-corner texture coordinates.

Any other element or property (``quality``, ``flags``, face colours, ``edge`` elements, ...) cannot be
kept in a :class:`~meshlab_motion.sequence.Surface`: the loader names them in one ``DroppedDataWarning``.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import DroppedDataWarning, ParameterError, SequenceError
from ..sequence import Surface, validate_arrays
from .atomic import atomic_write_bytes
from .frame import Format, FrameMesh
from .frame import where as _where

__all__ = ["read_ply_frame", "write_ply"]

_PLY_RESERVED = {"x", "y", "z", "red", "green", "blue", "alpha", "quality", "vertex_indices", "texcoord",
                 "texture_u", "texture_v"}
_PLY_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_UV_NAMES = (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))


# --------------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------------
def _list_property(element, names):
    for name in names:
        if name in [p.name for p in element.properties]:
            return name
    return None


def _flatten_lists(column) -> tuple[np.ndarray, np.ndarray]:
    """An object array of per-face arrays (what plyfile returns for list properties) -> sizes, values."""
    if column.dtype != object:  # plyfile memory-mapped a fixed-length list: (n, k)
        arr = np.asarray(column)
        return np.full(arr.shape[0], arr.shape[1], dtype=np.int64), arr.reshape(-1)
    sizes = np.fromiter((len(x) for x in column), dtype=np.int64, count=len(column))
    values = np.concatenate(list(column)) if len(column) else np.zeros(0)
    return sizes, values


def read_ply_frame(path, frame: int | None = None) -> FrameMesh:
    """Read one PLY frame (ASCII or binary) with ``plyfile``: polygons, colours, texture coordinates,
    normals (see the module docstring). Raises ``SequenceError`` naming the file (and frame)."""
    import plyfile

    path = Path(path)
    where = _where(path, frame)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    if size == 0:
        raise SequenceError(f"{where}: empty file")
    try:
        ply = plyfile.PlyData.read(str(path))
    except (plyfile.PlyParseError, plyfile.PlyHeaderParseError, ValueError, IndexError, TypeError) as exc:
        msg = str(exc).strip().splitlines()
        shown = msg[0] if msg else type(exc).__name__
        raise SequenceError(f"{where}: cannot read the file: {shown}") from None
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise SequenceError(f"{where}: no 'vertex' element in the file")
    if "face" not in names:
        raise SequenceError(f"{where}: no 'face' element in the file")
    vert, face = ply["vertex"], ply["face"]
    vprops = {p.name for p in vert.properties}
    if not {"x", "y", "z"} <= vprops:
        raise SequenceError(f"{where}: the vertex element has no x, y, z properties")
    data = vert.data
    vertices = np.stack([np.asarray(data[c], dtype=np.float64) for c in "xyz"], axis=1)
    if vertices.shape[0] == 0:
        raise SequenceError(f"{where}: no vertices in the file")
    used = {"x", "y", "z"}
    lost: list[str] = []
    colors = None
    rgb = [c for c in ("red", "green", "blue", "alpha") if c in vprops]
    if {"red", "green", "blue"} <= set(rgb):
        c = np.stack([np.asarray(data[n], dtype=np.float64) for n in rgb], axis=1)
        if np.issubdtype(data["red"].dtype, np.integer):
            c = c / 255.0
        if np.isfinite(c).all() and c.min() >= 0 and c.max() <= 1:
            colors = c
            used.update(rgb)
    uv = uv_index = normals = normal_index = None
    ilist = _list_property(face, ("vertex_indices", "vertex_index"))
    if ilist is None:
        raise SequenceError(f"{where}: the face element has no vertex_indices list")
    sizes, corners = _flatten_lists(face.data[ilist])
    corners = corners.astype(np.int64)
    if sizes.size == 0:
        raise SequenceError(f"{where}: no faces in the file")
    short = np.flatnonzero(sizes < 3)
    if short.size:
        i = int(short[0])
        raise SequenceError(f"{where}: face {i + 1} has only {int(sizes[i])} vertices")
    bad = (corners < 0) | (corners >= vertices.shape[0])
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        i = int(np.searchsorted(np.cumsum(sizes), c, side="right"))
        raise SequenceError(
            f"{where}: face {i + 1} refers to vertex {int(corners[c]) + 1} but the file has "
            f"{vertices.shape[0]} vertices"
        )
    fused = {ilist}
    if "texcoord" in {p.name for p in face.properties}:
        tsizes, tvals = _flatten_lists(face.data["texcoord"])
        if np.array_equal(tsizes, 2 * sizes):
            uv = tvals.astype(np.float64).reshape(-1, 2)
            uv_index = np.arange(uv.shape[0], dtype=np.int64)
            fused.add("texcoord")
    if uv is None:
        for su, sv in _UV_NAMES:
            if su in vprops and sv in vprops:
                uv = np.stack([np.asarray(data[su], np.float64), np.asarray(data[sv], np.float64)], axis=1)
                uv_index = corners.copy()
                used.update((su, sv))
                break
    if {"nx", "ny", "nz"} <= vprops:
        normals = np.stack([np.asarray(data[c], dtype=np.float64) for c in ("nx", "ny", "nz")], axis=1)
        normal_index = corners.copy()
        used.update(("nx", "ny", "nz"))
    rest_v = [p.name for p in vert.properties if p.name not in used]
    rest_f = [p.name for p in face.properties if p.name not in fused]
    rest_e = [n for n in names if n not in ("vertex", "face")]
    if rest_v:
        lost.append(f"PLY vertex properties {', '.join(rest_v)}")
    if rest_f:
        lost.append(f"PLY face properties {', '.join(rest_f)}")
    if rest_e:
        lost.append(f"PLY elements {', '.join(rest_e)}")
    return FrameMesh(
        vertices=vertices, face_sizes=sizes, face_corners=corners, uv=uv, uv_index=uv_index,
        normals=normals, normal_index=normal_index, n_normals=0 if normals is None else normals.shape[0],
        colors=colors, lost=lost,
    )


# --------------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------------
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


def _face_block(sizes: np.ndarray, corners: np.ndarray, texcoords: np.ndarray | None) -> bytes:
    """Binary face records: ``uchar k, int32 x k`` (and ``uchar 2k, float32 x 2k`` texture coordinates)."""
    sizes = np.asarray(sizes, dtype=np.int64)
    if sizes.size and (sizes.max() > 255 or (texcoords is not None and sizes.max() > 127)):
        raise ParameterError("a PLY polygon can have at most 255 corners (127 with texture coordinates)")
    if texcoords is None and sizes.size and (sizes == sizes[0]).all():
        k = int(sizes[0])
        rec = np.empty(sizes.size, dtype=[("n", "u1"), ("i", "<i4", (k,))])
        rec["n"] = k
        rec["i"] = np.asarray(corners).reshape(-1, k)
        return rec.tobytes()
    # variable-length records, scattered into one byte buffer
    lists = [(sizes, np.asarray(corners, dtype="<i4"))]
    if texcoords is not None:
        lists.append((2 * sizes, np.asarray(texcoords, dtype="<f4").reshape(-1)))
    rec_len = sum(1 + 4 * k for k, _ in lists)
    off = np.concatenate([[0], np.cumsum(rec_len)[:-1]])
    buf = np.zeros(int(rec_len.sum()), dtype=np.uint8)
    at = off.copy()
    for k, values in lists:
        buf[at] = k.astype(np.uint8)
        item = np.arange(values.size) - np.repeat(np.cumsum(k) - k, k)  # index inside the face's list
        pos = np.repeat(at + 1, k) + 4 * item
        buf[(pos[:, None] + np.arange(4)).ravel()] = values.view(np.uint8)
        at = at + 1 + 4 * k
    return buf.tobytes()


def ply_uvs(surface: Surface, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The texture coordinates of ``surface`` as a MeshLab-readable PLY holds them: ``(per corner (C, 2)
    or None, per vertex (n, 2) or None)``; per corner (``texcoord``) for triangles, per vertex
    (``texture_u texture_v``) for polygons whose vertices have one each; else neither."""
    if surface.uv is None:
        return None, None
    idx = surface.uv_index
    per_corner = np.where((idx >= 0)[:, None], surface.uv[np.maximum(idx, 0)], 0.0)
    if surface.is_triangles:
        return per_corner, None
    per_vertex = np.zeros((n, 2))
    per_vertex[surface.face_corners] = per_corner
    if np.array_equal(per_vertex[surface.face_corners], per_corner):
        return None, per_vertex
    return None, None


def _ply_uvs(surface: Surface, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    texcoords, vertex_uv = ply_uvs(surface, n)
    if texcoords is None and vertex_uv is None:
        warnings.warn(
            "PLY polygons: texture coordinates with seams (several per vertex) are not written (MeshLab "
            "reads per-corner texture coordinates of triangles only)",
            DroppedDataWarning,
            stacklevel=3,
        )
    return texcoords, vertex_uv


def write_ply(path, vertices, faces, *, quality=None, colors=None, extra=None) -> None:
    """Write a binary little-endian PLY that MeshLab reads with per-vertex quality and colours.

    Parameters
    ----------
    path : str or PathLike
    vertices : (N, 3) float array (stored as float64 ``double x, y, z``)
    faces : (M, 3) int array (0-based), or a ``Surface``
        A :class:`~meshlab_motion.sequence.Surface` writes its polygons with their own sizes
        (``property list uchar int vertex_indices``) and its texture coordinates as MeshLab reads them:
        per corner (``property list uchar float texcoord``) for triangles, per vertex (``float
        texture_u, texture_v``) for polygons whose vertices have one each; MeshLab cannot read seams
        on polygons, so those are not written (one ``DroppedDataWarning``).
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
    texcoords = vertex_uv = None
    if isinstance(faces, Surface):
        sizes, corners = faces.face_sizes, faces.face_corners
        tri, _ = faces.triangles()
        if faces.uv is not None:
            texcoords, vertex_uv = _ply_uvs(faces, v.shape[0])
    else:
        f = np.asarray(faces, dtype=np.int64)
        tri, sizes, corners = f, np.full(f.shape[0] if f.ndim == 2 else 0, 3), f.reshape(-1)
    validate_arrays(v[None], tri)
    n = v.shape[0]
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    values: dict[str, np.ndarray] = {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}
    if colors is not None:
        c = _as_colors(colors, n)
        for i, name in enumerate(("red", "green", "blue", "alpha")):
            fields.append((name, "u1"))
            values[name] = c[:, i]
    if vertex_uv is not None:
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
        values["texture_u"], values["texture_v"] = vertex_uv[:, 0], vertex_uv[:, 1]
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
    ply_type = {"<f8": "double", "<f4": "float", "u1": "uchar"}
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment written by meshlab-motion",
        f"element vertex {n}",
    ]
    header += [f"property {ply_type[t]} {name}" for name, t in fields]
    header += [f"element face {len(sizes)}", "property list uchar int vertex_indices"]
    if texcoords is not None:
        header.append("property list uchar float texcoord")
    header.append("end_header")
    payload = (
        ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + _face_block(sizes, corners, texcoords)
    )
    atomic_write_bytes(Path(path), payload)


def _read_frame(path, frame, ref, normals) -> FrameMesh:
    """The registry's frame reader (``frame.Format.read``): :func:`read_ply_frame` (a PLY is parsed
    whole with plyfile: nothing of ``ref`` is reused, and its normals are always read)."""
    return read_ply_frame(path, frame)


FORMAT = Format("ply", "PLY frames", (".ply",), frames=True, read=_read_frame,
                note="read only (frame folders are written as OBJ; `annotate` writes PLY)")
