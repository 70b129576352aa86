"""PLY writer (binary little-endian, what MeshLab reads with per-vertex quality and colours)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..sequence import validate_arrays
from .atomic import atomic_write_bytes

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
    atomic_write_bytes(Path(path), payload)
