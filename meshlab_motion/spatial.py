"""Spatial segmentation of the vertices inside one temporal cluster.

One feature row per vertex ``i`` (cluster frames ``J``)::

    [a_p * x_i, a_p * y_i, a_p * z_i,  a_m * k_ij, a_m * t_ij  for j in J]

where ``(x, y, z)`` is the vertex's mean position over ``J``. The weights are the paper's ``alpha`` and
``(1 - alpha) / 2``, applied after a normalisation that makes them mean what they say: the position
block, the curvature block and the torsion block are each scaled to unit total variance (sum of
column variances), then multiplied by ``sqrt(alpha)``, ``sqrt((1 - alpha) / 2)`` and
``sqrt((1 - alpha) / 2)``. So ``alpha`` is exactly the share of the k-means objective (total
variance) carried by position: ``alpha = 1`` segments by position only, ``alpha = 0`` by motion only.
Curvature and torsion are first scaled like the temporal features (:func:`temporal.scale_motion`).

k-means labels are then made into connected pieces of the mesh (:func:`connected_segments`):
every label is split into its connected components; pieces smaller than ``min_vertices`` are merged
into the neighbouring piece they share most edges with; pieces larger than ``max_vertices`` are split
into compact connected parts (graph Voronoi cells around farthest-point seeds), because the GFT
decomposes every segment densely. Final labels are numbered by their lowest vertex index.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .errors import ParameterError
from .gft import mesh_edges, single_thread
from .temporal import relabel_by_first_occurrence, scale_motion


def vertex_features(
    frames_c: np.ndarray,
    kappa_c: np.ndarray,
    tau_c: np.ndarray,
    *,
    alpha: float = 0.5,
    scaling: str = "log1p",
) -> np.ndarray:
    """The spatial feature matrix of one temporal cluster.

    Parameters
    ----------
    frames_c : (Fc, N, 3) float array
        Positions of the cluster's frames.
    kappa_c, tau_c : (Fc, N) float arrays
        Curvature and torsion at those frames (unscaled).
    alpha : float in [0, 1]
        Share of the total feature variance carried by position.
    scaling : str
        Motion feature scaling (see :func:`meshlab_motion.temporal.scale_motion`).

    Returns
    -------
    (N, 3 + 2 Fc) float64 array
        ``[positions | kappa interleaved with tau]``, weighted as described in the module docstring.
    """
    if not (0.0 <= float(alpha) <= 1.0):
        raise ParameterError(f"alpha must be in [0, 1], got {alpha}")
    frames_c = np.asarray(frames_c, dtype=np.float64)
    Fc, N = frames_c.shape[:2]
    ks, ts = scale_motion(kappa_c, tau_c, scaling)
    pos = frames_c.mean(axis=0)

    def unit(block: np.ndarray) -> np.ndarray:
        block = block - block.mean(axis=0)
        tv = float(np.sum(block.var(axis=0)))
        return block / np.sqrt(tv) if tv > 0 else block

    wm = (1.0 - float(alpha)) / 2.0
    out = np.empty((N, 3 + 2 * Fc))
    out[:, :3] = np.sqrt(float(alpha)) * unit(pos)
    out[:, 3::2] = np.sqrt(wm) * unit(ks.T)
    out[:, 4::2] = np.sqrt(wm) * unit(ts.T)
    return out


def _components(n: int, edges: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Connected components of the graph of same-label edges: (n,) int64 piece ids."""
    same = edges[labels[edges[:, 0]] == labels[edges[:, 1]]]
    A = sp.coo_matrix((np.ones(same.shape[0]), (same[:, 0], same[:, 1])), shape=(n, n)).tocsr()
    _, comp = csgraph.connected_components(A, directed=False)
    return comp.astype(np.int64)


def _merge_small(n: int, edges: np.ndarray, pieces: np.ndarray, min_vertices: int) -> np.ndarray:
    """Merge pieces smaller than ``min_vertices`` into their most-connected neighbour piece."""
    pieces = relabel_by_first_occurrence(pieces)
    for _ in range(64):  # each round at least one small piece disappears or nothing changes
        P = int(pieces.max()) + 1
        size = np.bincount(pieces, minlength=P)
        small = size < min_vertices
        if not small.any():
            break
        pu, pv = pieces[edges[:, 0]], pieces[edges[:, 1]]
        cross = pu != pv
        if not cross.any():
            break
        a = np.concatenate([pu[cross], pv[cross]])
        b = np.concatenate([pv[cross], pu[cross]])
        W = sp.coo_matrix((np.ones(a.shape[0]), (a, b)), shape=(P, P)).tocsr()
        W.sum_duplicates()
        # Prefer large neighbours: weight = shared edges, +inf-ish bonus if the neighbour is not small.
        W = W.tocoo()
        score = W.data + np.where(small[W.col], 0.0, 1e9)
        order = np.lexsort((W.col, -score, W.row))  # per row: best score, then lowest neighbour id
        rows_sorted = W.row[order]
        first = np.concatenate([[True], rows_sorted[1:] != rows_sorted[:-1]])
        best_row, best_col = rows_sorted[first], W.col[order][first]
        target = np.arange(P)
        sel = small[best_row]
        # A small piece merges into its best neighbour; to avoid two small pieces swapping, a small
        # piece whose best neighbour is small merges only if it is the smaller one (ties: lower id).
        r, c = best_row[sel], best_col[sel]
        ok = ~small[c] | (size[r] < size[c]) | ((size[r] == size[c]) & (r > c))
        if not ok.any():
            break
        target[r[ok]] = c[ok]
        # resolve chains (a -> b -> c)
        for _ in range(P):
            nxt = target[target]
            if np.array_equal(nxt, target):
                break
            target = nxt
        new = relabel_by_first_occurrence(target[pieces])
        if np.array_equal(new, pieces):
            break
        pieces = new
    return pieces


def _split_piece(verts: np.ndarray, A: sp.csr_matrix, max_vertices: int) -> list[np.ndarray]:
    """Split one connected piece into connected parts of at most ``max_vertices`` (recursively)."""
    n = verts.shape[0]
    if n <= max_vertices:
        return [verts]
    sub = A[verts][:, verts]
    p = int(np.ceil(n / max_vertices))
    # farthest-point seeds in hop distance, starting from the vertex farthest from the lowest index
    d0 = csgraph.shortest_path(sub, unweighted=True, directed=False, indices=0)
    seeds = [int(np.argmax(np.where(np.isfinite(d0), d0, -1)))]
    dmin = csgraph.shortest_path(sub, unweighted=True, directed=False, indices=seeds[0])
    for _ in range(p - 1):
        seeds.append(int(np.argmax(dmin)))
        d = csgraph.shortest_path(sub, unweighted=True, directed=False, indices=seeds[-1])
        dmin = np.minimum(dmin, d)
    _, _, src = csgraph.dijkstra(
        sub, directed=False, indices=seeds, unweighted=True, min_only=True, return_predecessors=True
    )
    cell = np.searchsorted(np.sort(seeds), src)  # seeds are distinct vertices
    parts = []
    for k in np.unique(cell):
        parts.extend(_split_piece(verts[cell == k], A, max_vertices))
    return parts


def connected_segments(
    labels: np.ndarray,
    faces: np.ndarray,
    *,
    min_vertices: int = 1,
    max_vertices: int | None = None,
    edges: np.ndarray | None = None,
) -> np.ndarray:
    """Turn a vertex labelling into connected segments of bounded size.

    Parameters
    ----------
    labels : (N,) int array
        Any labelling (e.g. k-means output).
    faces : (M, 3) int array
    min_vertices : int
        Pieces smaller than this are merged into a neighbouring piece (when they have one).
    max_vertices : int, optional
        Pieces larger than this are split into compact connected parts.
    edges : (E, 2) int array, optional
        ``gft.mesh_edges(faces)`` if already computed.

    Returns
    -------
    (N,) int64 array
        Labels ``0..K'-1`` numbered by lowest vertex; each label's vertices form one connected piece of
        the mesh (a vertex in no face is a piece of its own).
    """
    labels = np.asarray(labels, dtype=np.int64)
    N = labels.shape[0]
    E = mesh_edges(faces) if edges is None else np.asarray(edges, dtype=np.int64)
    pieces = _components(N, E, labels)
    if min_vertices > 1:
        pieces = _merge_small(N, E, pieces, int(min_vertices))
    if max_vertices is not None:
        if max_vertices < 1:
            raise ParameterError(f"max_vertices must be >= 1, got {max_vertices}")
        size = np.bincount(pieces)
        if size.max() > max_vertices:
            A = sp.coo_matrix((np.ones(E.shape[0]), (E[:, 0], E[:, 1])), shape=(N, N)).tocsr()
            A = A + A.T
            out = pieces.copy()
            nxt = int(pieces.max()) + 1
            order = np.argsort(pieces, kind="stable")
            bounds = np.concatenate([[0], np.cumsum(size)])
            for p in np.flatnonzero(size > max_vertices):
                verts = order[bounds[p] : bounds[p + 1]]
                parts = _split_piece(verts, A, int(max_vertices))
                for part in parts[1:]:
                    out[part] = nxt
                    nxt += 1
            pieces = out
    return relabel_by_first_occurrence(pieces)


def segment_vertices(
    frames_c: np.ndarray,
    kappa_c: np.ndarray,
    tau_c: np.ndarray,
    faces: np.ndarray,
    n_segments: int,
    *,
    alpha: float = 0.5,
    scaling: str = "log1p",
    random_state: int = 0,
    n_init: int = 3,
    min_fraction: float = 0.1,
    max_vertices: int | None = None,
    edges: np.ndarray | None = None,
) -> np.ndarray:
    """Connected spatial segments of one temporal cluster.

    Parameters
    ----------
    frames_c : (Fc, N, 3) float array
    kappa_c, tau_c : (Fc, N) float arrays
    faces : (M, 3) int array
    n_segments : int, 1 <= n_segments <= N
        K, the number of k-means clusters (the final count K' can differ, see below).
    alpha : float in [0, 1]
        Position weight (share of feature variance), see the module docstring.
    scaling : str
        Motion feature scaling.
    random_state : int
        k-means seed.
    n_init : int
        k-means restarts.
    min_fraction : float
        Pieces smaller than ``min_fraction * N / K`` vertices are merged into a neighbour.
    max_vertices : int, optional
        Pieces larger than this are split (the GFT cost grows as the cube of a segment's size).
    edges : (E, 2) int array, optional
        ``gft.mesh_edges(faces)`` if already computed.

    Returns
    -------
    (N,) int64 array
        Labels ``0..K'-1``; every segment is connected (islands of a k-means label become separate
        segments or are merged into a neighbour; big ones are split), numbered by lowest vertex.
    """
    frames_c = np.asarray(frames_c, dtype=np.float64)
    N = frames_c.shape[1]
    K = int(n_segments)
    if not 1 <= K <= N:
        raise ParameterError(f"segments must be between 1 and the number of vertices ({N}), got {n_segments}")
    if not 0.0 <= float(min_fraction) < 1.0:
        raise ParameterError(f"min_fraction must be in [0, 1), got {min_fraction}")
    if K == 1:
        raw = np.zeros(N, dtype=np.int64)
    else:
        rows = vertex_features(frames_c, kappa_c, tau_c, alpha=alpha, scaling=scaling)
        from sklearn.cluster import KMeans
        from sklearn.exceptions import ConvergenceWarning

        # One thread: the same bits whatever the machine's core count, and no OpenMP oversubscription.
        with warnings.catch_warnings(), single_thread():
            warnings.simplefilter("ignore", ConvergenceWarning)
            km = KMeans(n_clusters=K, n_init=int(n_init), random_state=int(random_state)).fit(rows)
        raw = km.labels_.astype(np.int64)
    min_v = max(1, int(np.floor(min_fraction * N / K)))
    return connected_segments(raw, faces, min_vertices=min_v, max_vertices=max_vertices, edges=edges)


def segment_with(params, frames, kappa, tau, faces, *, edges=None) -> np.ndarray:
    """:func:`segment_vertices` of ``frames (Fc, N, 3)`` with the segmentation knobs of ``params`` (a
    ``method.Params``: ``segments``, ``alpha``, ``scaling``, ``random_state``, ``spatial_n_init``,
    ``min_segment_fraction``, ``max_segment_vertices``), as the method and the encoder's fragments
    segment: ``(N,) int64`` connected segment labels."""
    return segment_vertices(
        frames,
        kappa,
        tau,
        faces,
        params.segments,
        alpha=params.alpha,
        scaling=params.scaling,
        random_state=params.random_state,
        n_init=params.spatial_n_init,
        min_fraction=params.min_segment_fraction,
        max_vertices=params.max_segment_vertices,
        edges=edges,
    )
