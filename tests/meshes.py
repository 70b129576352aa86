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
