"""Cleaning a sequence identically in every frame: welding, degenerate and duplicate faces, unreferenced
vertices, and the map back to the input (``sequence.Cleaning``); the input's polygons and attributes on
the cleaned vertices (:func:`cleaned_surface`, what ``clean`` writes)."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from .errors import DroppedDataWarning, SequenceError
from .sequence import (
    RULE_LOCAL,
    Cleaning,
    Surface,
    fan_triangulate,
    local_normals,
    recompute_normals,
    triangle_surface,
    validate_arrays,
)


def _coincident_groups(first: np.ndarray, trajectories) -> np.ndarray:
    """``rep (N,) int64``: the smallest index of the vertex group that coincides in every frame.

    ``first (N, 3)``: frame 1; ``trajectories(index) -> (F, len(index), 3)``: those vertices in every
    frame (asked for the candidates only)."""
    n = first.shape[0]
    rep = np.arange(n, dtype=np.int64)
    # Candidates: vertices whose frame-1 position is shared (cheap); then verify over all frames.
    p0 = first + 0.0  # -0.0 -> 0.0
    _, inv, cnt = np.unique(p0, axis=0, return_inverse=True, return_counts=True)
    cand = np.flatnonzero(cnt[inv.ravel()] > 1)
    if cand.size == 0:
        return rep
    rows = trajectories(cand).transpose(1, 0, 2).reshape(cand.size, -1) + 0.0
    _, first_row, inv2 = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    rep[cand] = cand[first_row[inv2.ravel()]]
    return rep


def _kept_faces(f: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Which triangles ``f (M, 3)`` (welded vertex ids) survive: not degenerate (a repeated vertex) and the
    first of those with the same vertex set. Returns ``(keep (M,) bool, n_degenerate, n_duplicate)``."""
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    kept_idx = np.flatnonzero(~degenerate)
    _, first = np.unique(np.sort(f[kept_idx], axis=1), axis=0, return_index=True)
    keep = np.zeros(f.shape[0], dtype=bool)
    keep[kept_idx[first]] = True
    return keep, int(degenerate.sum()), int(kept_idx.size - first.size)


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
    rep = _coincident_groups(frames[0], lambda idx: frames[:, idx])
    where = None if not names else names[0] if len(names) == 1 else f"frames {names[0]} .. {names[-1]}"
    referenced, out_faces, to_clean, counts = _plan(rep, faces, where)
    removed = to_clean < 0
    cleaning = Cleaning(
        n_original=frames.shape[1],
        to_clean=to_clean,
        original_faces=faces.copy(),
        removed_positions=np.ascontiguousarray(frames[:, removed]),
        counts=counts,
    )
    return np.ascontiguousarray(frames[:, referenced]), out_faces, cleaning


def clean_store(store, faces, where: str | None = None) -> tuple[np.ndarray, np.ndarray, Cleaning]:
    """:func:`clean_sequence` of frames kept on disk (``exchange.store.FrameStore``), without
    reading them into memory: frame 1 and the trajectories of the weld candidates are read.
    ``where`` (the input, for the error message) starts a refusal's line.

    Returns
    -------
    kept : (N,) int64 array
        Input vertex of every cleaned vertex (cleaned frames are ``store.read(a, b)[:, kept]``).
    faces : (M, 3) int64 array
    cleaning : Cleaning
    """
    faces = np.asarray(faces, dtype=np.int64)
    n0 = store.shape[1]
    rep = _coincident_groups(store[0], store.columns)
    referenced, out_faces, to_clean, counts = _plan(rep, faces, where)
    removed = to_clean < 0
    cleaning = Cleaning(
        n_original=n0,
        to_clean=to_clean,
        original_faces=faces.copy(),
        removed_positions=store.columns(np.flatnonzero(removed)),
        counts=counts,
    )
    return np.flatnonzero(referenced), out_faces, cleaning


def _plan(rep: np.ndarray, faces: np.ndarray, where: str | None = None):
    """From the weld map ``rep``: ``(referenced (N0,) bool, cleaned faces, to_clean, counts)``;
    ``where`` names the input in the refusal of a mesh with no face left."""
    n0 = rep.size
    f = rep[faces]
    keep, degenerate, n_duplicate = _kept_faces(f)
    f = f[keep]
    if f.shape[0] == 0:
        lead = f"{where}: " if where else ""
        raise SequenceError(f"{lead}no faces left after cleaning (every face is degenerate in every frame)")
    referenced = np.zeros(n0, dtype=bool)
    referenced[f.ravel()] = True
    new_index = np.cumsum(referenced) - 1
    to_clean = np.where(referenced[rep], new_index[rep], -1).astype(np.int64)
    out_faces = new_index[f].astype(np.int64)
    removed = to_clean < 0
    counts = {
        "merged_vertices": int((~removed).sum() - referenced.sum()),
        "unreferenced_vertices": int(removed.sum()),
        "degenerate_faces": int(degenerate),
        "duplicate_faces": n_duplicate,
    }
    return referenced, out_faces, to_clean, counts


def cleaned_surface(anim) -> Surface:
    """The input's polygons and attributes of ``anim`` on its cleaned vertices (what ``clean`` writes).

    Corners are mapped through ``anim.cleaning.to_clean`` (merged vertices share an index). Polygons
    follow ``clean_sequence``'s triangle rules exactly, so that the fan triangulation of the result *is*
    ``anim.faces`` (same triangles, same order):

    * a polygon all of whose fan triangles survive is kept whole (its corners, ``vt``/``vn`` indices);
    * one none of whose fan triangles survive (collapsed below 3 distinct corners, or a duplicate of an
      earlier polygon) is dropped;
    * one that lost some: its corners with cyclically repeated neighbours removed, when that polygon's
      fan is exactly the surviving triangles (a collapsed edge: a quad becomes a triangle); otherwise
      its surviving triangles, as triangles.

    Statements' face positions are shifted to the polygons kept; per-vertex colours are those of the
    first input vertex of every cleaned vertex (one ``DroppedDataWarning`` when merged vertices had other
    colours). Texture coordinates, normals, materials are unchanged.

    Returns
    -------
    Surface, with vertex indices of the cleaned vertices (``0 .. anim.n_vertices - 1``).
    """
    s = anim.polygons
    c = anim.cleaning
    to_clean = c.to_clean
    if c.is_identity and not any(c.counts.values()):
        return s
    pos_tri, poly = fan_triangulate(s.face_sizes, np.arange(s.face_corners.size))  # corner positions
    mapped = to_clean[s.face_corners]
    t = mapped[pos_tri]
    keep, _, _ = _kept_faces(t)
    keep &= (t >= 0).all(axis=1)
    if not np.array_equal(t[keep], anim.faces):
        # the animation was not cleaned from these polygons: all we know is its triangles
        warnings.warn(
            "the cleaned triangles do not come from the input's polygons; writing triangles only",
            DroppedDataWarning, stacklevel=2,
        )
        return triangle_surface(anim.faces)
    sizes = s.face_sizes
    P = sizes.size
    start = np.cumsum(sizes) - sizes
    kept_count = np.bincount(poly[keep], minlength=P)
    full = kept_count == sizes - 2
    partial = ~full & (kept_count > 0)
    poly_of_corner = np.repeat(np.arange(P), sizes)
    # partial polygons: drop corners equal to the previous corner (cyclically)
    prev = np.arange(mapped.size) - 1
    prev[start] = start + sizes - 1
    q_corner = partial[poly_of_corner] & (mapped != mapped[prev])
    q_sizes = np.bincount(poly_of_corner[q_corner], minlength=P)
    as_q = partial & (q_sizes == kept_count + 2)
    if as_q.any():  # is the shortened polygon's fan exactly the surviving triangles?
        qp = np.flatnonzero(as_q)
        q_pos = np.flatnonzero(q_corner & as_q[poly_of_corner])
        q_tri, q_of = fan_triangulate(q_sizes[qp], mapped[q_pos])
        want = t[keep & as_q[poly]]
        same = (q_tri == want).all(axis=1)
        bad = np.bincount(q_of[~same], minlength=qp.size) > 0
        as_q[qp[bad]] = False
    as_tri = partial & ~as_q
    # output polygons: (owner polygon, order inside it, corner positions)
    corner_pos = [np.flatnonzero(full[poly_of_corner]), np.flatnonzero(q_corner & as_q[poly_of_corner])]
    owners = [poly_of_corner[corner_pos[0]], poly_of_corner[corner_pos[1]]]
    out_sizes = [sizes[full], q_sizes[as_q]]
    out_owner = [np.flatnonzero(full), np.flatnonzero(as_q)]
    out_sub = [np.zeros(int(full.sum()), np.int64), np.zeros(int(as_q.sum()), np.int64)]
    tri_keep = np.flatnonzero(keep & as_tri[poly])
    corner_pos.append(pos_tri[tri_keep].ravel())
    owners.append(np.repeat(poly[tri_keep], 3))
    out_sizes.append(np.full(tri_keep.size, 3, np.int64))
    out_owner.append(poly[tri_keep])
    out_sub.append(tri_keep)
    o_owner, o_sub, o_size = (np.concatenate(x) for x in (out_owner, out_sub, out_sizes))
    order = np.lexsort((o_sub, o_owner))
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    corner_of = np.repeat(np.arange(o_size.size), o_size)  # output polygon of every listed corner
    pos = np.concatenate(corner_pos)[np.argsort(rank[corner_of], kind="stable")]
    per_input = np.bincount(o_owner, minlength=P)
    before = np.concatenate([[0], np.cumsum(per_input)])
    statements = tuple((int(before[min(n, P)]), kw, v) for n, kw, v in s.statements)
    # colours and the v-line positions of statements, on cleaned vertices
    kept_v = np.flatnonzero(to_clean >= 0)
    first = np.full(anim.n_vertices, -1, dtype=np.int64)
    first[to_clean[kept_v[::-1]]] = kept_v[::-1]  # the first input vertex of every cleaned vertex
    colors = None
    if s.colors is not None:
        colors = s.colors[first]
        if not np.array_equal(colors[to_clean[kept_v]], s.colors[kept_v]):
            warnings.warn(
                "merged vertices had other colours than the vertex they were merged into: the first "
                "vertex's colour is kept", DroppedDataWarning, stacklevel=2,
            )
    extras = dict(s.extras)
    counts = extras.get("obj", {}).get("statement_counts")
    if counts is not None and len(counts) == len(s.statements):
        new = [[int(np.searchsorted(first, v)), vt, vn] for v, vt, vn in counts]
        extras["obj"] = {**extras["obj"], "statement_counts": new}
    out = dataclasses.replace(
        s,
        face_sizes=o_size[order],
        face_corners=mapped[pos],
        uv_index=None if s.uv_index is None else s.uv_index[pos],
        normal_index=None if s.normal_index is None else s.normal_index[pos],
        colors=colors,
        statements=statements,
        extras=extras,
    )
    if s.normal_local is not None:
        # custom normals live in their reference corners' frames, which dropped or split polygons may
        # have moved: the same normals (frame 1's), expressed in the cleaned layout's frames
        input0 = np.zeros((to_clean.size, 3))
        input0[kept_v] = anim.frames[0][to_clean[kept_v]]
        local = local_normals(anim.frames[0], out, recompute_normals(input0, s))
        rows = s.normal_rule == RULE_LOCAL
        lost = rows & ~np.isfinite(local).all(axis=1)  # no corner left, or a degenerate one
        local[~rows] = np.nan
        rule = np.where(lost, 0, s.normal_rule)
        out = dataclasses.replace(out, normal_rule=rule,
                                  normal_local=local if (rule == RULE_LOCAL).any() else None)
    return out
