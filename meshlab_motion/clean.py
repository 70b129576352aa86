"""Cleaning a sequence identically in every frame: welding, degenerate and duplicate faces, unreferenced
vertices, and the map back to the input (``sequence.Cleaning``)."""

from __future__ import annotations

import numpy as np

from .errors import SequenceError
from .sequence import Cleaning, validate_arrays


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




def cleaned_surface(anim):
    """The input's polygons of ``anim`` on its cleaned vertices (what ``clean`` writes).

    For now: the cleaned triangles (attributes are not carried yet). # TODO(issue 8): polygons, UVs,
    normals, statements mapped through ``anim.cleaning.to_clean``.
    """
    from .sequence import triangle_surface

    return triangle_surface(anim.faces)
