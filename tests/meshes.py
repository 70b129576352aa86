"""Small synthetic meshes shared by the tests."""

from __future__ import annotations

import numpy as np


def grid(nx: int, ny: int, *, unit: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A flat triangulated grid: vertices ``(nx*ny, 3)`` float, faces ``(2(nx-1)(ny-1), 3)`` int.

    Vertex ``(i, j)`` has index ``i*ny + j`` and sits at ``(i, j, 0)``, divided by ``max(nx, ny)`` when
    ``unit`` (so the grid fits the unit square).
    """
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    idx = i * ny + j
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    V = np.stack([i.ravel(), j.ravel(), np.zeros(nx * ny)], 1).astype(float)
    return (V / max(nx, ny) if unit else V), faces


def write_wave(folder, *, nx: int = 12, ny: int = 10, n_frames: int = 12, speed: float = 1.0):
    """Write a waving-sheet OBJ sequence (``1.obj`` ...) into ``folder`` and return the folder."""
    from meshlab_motion import exchange

    V, faces = grid(nx, ny, unit=True)
    t = np.linspace(0, 2 * np.pi, n_frames)[:, None]
    X = np.repeat(V[None], n_frames, axis=0)
    X[..., 2] = 0.2 * np.sin(3 * V[None, :, 0] + speed * t) * V[None, :, 1]
    exchange.write_obj_sequence(folder, X, faces, [f"{k + 1}.obj" for k in range(n_frames)])
    return folder


def quad_grid(nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat grid of quads: vertices ``(nx*ny, 3)`` at ``(i, j, 0)`` (index ``i*ny + j``), quads
    ``((nx-1)(ny-1), 4)`` counter-clockwise seen from +z: ``(i,j), (i+1,j), (i+1,j+1), (i,j+1)``."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    idx = i * ny + j
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    V = np.stack([i.ravel(), j.ravel(), np.zeros(nx * ny)], 1).astype(float)
    return V, quads


def obj_text(
    vertices,
    polygons,
    *,
    uv=None,
    uv_index=None,
    normals=None,
    normal_index=None,
    colors=None,
    statements=(),
    mtllib=(),
    header=(),
    newline="\n",
) -> str:
    """An OBJ file written line by line, independently of meshlab_motion's writer (for fixtures).

    ``polygons`` is a list of vertex-index lists (0-based); ``uv_index``/``normal_index`` the same shape
    (``None`` entries: no index). ``statements`` are ``(faces_before, keyword, rest)``; ``mtllib`` names.
    """
    lines = [f"# {h}" for h in header] + [f"mtllib {m}" for m in mtllib]
    for k, p in enumerate(vertices):
        extra = "" if colors is None else " " + " ".join(repr(float(c)) for c in colors[k])
        lines.append("v " + " ".join(repr(float(x)) for x in p) + extra)
    lines += ["vt " + " ".join(repr(float(x)) for x in t) for t in (uv if uv is not None else [])]
    lines += ["vn " + " ".join(repr(float(x)) for x in n) for n in (normals if normals is not None else [])]
    stmts = sorted(statements, key=lambda s: s[0])
    si = 0
    for f, poly in enumerate(polygons):
        while si < len(stmts) and stmts[si][0] <= f:
            lines.append(f"{stmts[si][1]} {stmts[si][2]}".rstrip())
            si += 1
        toks = []
        for c, v in enumerate(poly):
            t = None if uv_index is None else uv_index[f][c]
            n = None if normal_index is None else normal_index[f][c]
            tok = str(v + 1)
            if t is not None or n is not None:
                tok += "/" + ("" if t is None else str(t + 1))
            if n is not None:
                tok += "/" + str(n + 1)
            toks.append(tok)
        lines.append("f " + " ".join(toks))
    lines += [f"{kw} {rest}".rstrip() for _, kw, rest in stmts[si:]]
    return newline.join(lines) + newline
