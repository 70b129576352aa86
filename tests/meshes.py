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
