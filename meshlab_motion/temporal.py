"""Temporal clustering: group frames whose vertices move alike.

One feature row per frame ``j``: ``[kappa_1j, tau_1j, kappa_2j, tau_2j, ..., kappa_Nj, tau_Nj]``
(after a feature scaling, see :func:`scale_motion`). Two ways to cluster the rows into ``S`` groups:

* ``contiguous=True`` (default): the fragments of consecutive frames that minimise the k-means
  objective (sum of squared distances of rows to their fragment mean), found exactly by dynamic
  programming over the frame axis (``O(S F^2)`` after an ``O(F^2 D)`` Gram matrix). No randomness.
* ``contiguous=False``: plain scikit-learn k-means on the rows (frames of one cluster need not be
  adjacent), ``n_init`` fixed and ``random_state`` passed.

Labels are numbered by first frame: cluster 0 holds frame 0, cluster 1 the first frame not in 0, ...
"""

from __future__ import annotations

import warnings

import numpy as np

from .errors import ParameterError
from .gft import single_thread

SCALINGS = ("log1p", "robust", "none")


def scale_motion(kappa: np.ndarray, tau: np.ndarray, scaling: str = "log1p") -> tuple[np.ndarray, np.ndarray]:
    """Tame the heavy tails of curvature and torsion.

    Parameters
    ----------
    kappa, tau : (F, N) float arrays
    scaling : {"log1p", "robust", "none"}
        ``"log1p"``: ``sign(x) * log1p(|x| / m)`` with ``m`` the median of the non-zero ``|x|`` (one
        ``m`` for kappa, one for tau), so the result does not depend on the unit of length.
        ``"robust"``: ``(x - median) / IQR`` per vertex column (IQR 0 -> 1), clipped to [-10, 10].
        ``"none"``: unchanged.

    Returns
    -------
    kappa_s, tau_s : (F, N) float64 arrays
    """
    if scaling not in SCALINGS:
        raise ParameterError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    out = []
    for x in (np.asarray(kappa, dtype=np.float64), np.asarray(tau, dtype=np.float64)):
        if scaling == "none":
            out.append(x.copy())
        elif scaling == "log1p":
            a = np.abs(x)
            nz = a[a > 0]
            m = float(np.median(nz)) if nz.size else 1.0
            out.append(np.sign(x) * np.log1p(a / m))
        else:
            q1, med, q3 = np.percentile(x, [25, 50, 75], axis=0)
            iqr = q3 - q1
            iqr[iqr <= 0] = 1.0
            out.append(np.clip((x - med) / iqr, -10.0, 10.0))
    return out[0], out[1]


def frame_features(kappa: np.ndarray, tau: np.ndarray, scaling: str = "log1p") -> np.ndarray:
    """The temporal feature matrix.

    Parameters
    ----------
    kappa, tau : (F, N) float arrays
    scaling : str
        See :func:`scale_motion`.

    Returns
    -------
    (F, 2N) float64 array
        Row ``j`` is ``[k_1j, t_1j, k_2j, t_2j, ...]`` (scaled).
    """
    ks, ts = scale_motion(kappa, tau, scaling)
    F, N = ks.shape
    T = np.empty((F, 2 * N))
    T[:, 0::2] = ks
    T[:, 1::2] = ts
    return T


def relabel_by_first_occurrence(labels: np.ndarray) -> np.ndarray:
    """Renumber labels ``(n,)`` to ``0..C-1`` in order of first occurrence."""
    labels = np.asarray(labels)
    _, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(first.shape[0], dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.shape[0])
    return rank[inv.ravel()]


def contiguous_segmentation(rows: np.ndarray, n_segments: int) -> np.ndarray:
    """Optimal split of rows into consecutive runs minimising the within-run sum of squares.

    Parameters
    ----------
    rows : (F, D) float array
    n_segments : int, 1 <= n_segments <= F

    Returns
    -------
    (F,) int64 array
        Non-decreasing labels ``0..n_segments-1``, every label used. Among (near-)equal costs the most
        even run lengths win (so rows without information are split evenly).
    """
    rows = np.asarray(rows, dtype=np.float64)
    F = rows.shape[0]
    S = int(n_segments)
    if not 1 <= S <= F:
        raise ParameterError(f"cannot split {F} frames into {S} contiguous fragments")
    # Centre for numerical stability. With prefix sums P[j] = sum of rows[:j], the cost of run [a, b)
    # is sq[b] - sq[a] - |P[b] - P[a]|^2 / (b - a); the Gram matrix G = P P^T is the doubly cumulated
    # Gram matrix of the rows, so P (as large as the features) is never formed.
    X = rows - rows.mean(axis=0)
    with single_thread():
        Kx = X @ X.T  # (F, F)
    G = np.zeros((F + 1, F + 1))
    G[1:, 1:] = np.cumsum(np.cumsum(Kx, axis=0), axis=1)
    sq = np.concatenate([[0.0], np.cumsum(np.diag(Kx))])
    dg = np.diag(G)
    i = np.arange(F + 1)
    length = i[None, :] - i[:, None]  # (F+1, F+1): run [a, b) has length b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = (sq[None, :] - sq[:, None]) - (dg[None, :] + dg[:, None] - 2 * G) / length
    cost = np.where(length > 0, np.maximum(cost, 0.0), np.inf)
    # Ties (e.g. rows without information: a static or rigidly translating sequence) go to runs of
    # equal length: a penalty of 1e-9 of the total sum of squares per squared run length / F^2,
    # far below any real difference in cost.
    total = float(sq[-1])
    w = (1e-9 * total if total > 0 else 1.0) / float(F * F)
    cost = cost + w * length.astype(np.float64) ** 2
    # D[s, b]: best cost of the first b frames in s+1 runs; back[s, b]: start of the last run.
    D = np.full((S, F + 1), np.inf)
    back = np.zeros((S, F + 1), dtype=np.int64)
    D[0] = cost[0]
    for s in range(1, S):
        tot = D[s - 1][:, None] + cost  # (a, b): runs up to a, then run [a, b)
        back[s] = np.argmin(tot, axis=0)
        D[s] = tot[back[s], np.arange(F + 1)]
    labels = np.empty(F, dtype=np.int64)
    b = F
    for s in range(S - 1, -1, -1):
        a = int(back[s, b]) if s > 0 else 0
        labels[a:b] = s
        b = a
    return labels


def cluster_frames(
    kappa: np.ndarray,
    tau: np.ndarray,
    n_clusters: int,
    *,
    contiguous: bool = True,
    scaling: str = "log1p",
    random_state: int = 0,
    n_init: int = 10,
) -> np.ndarray:
    """Temporal clusters of frames from their motion strength.

    Parameters
    ----------
    kappa, tau : (F, N) float arrays
        Curvature and torsion (from :func:`meshlab_motion.motion.motion_strength`).
    n_clusters : int, 1 <= n_clusters <= F
        S.
    contiguous : bool
        Contiguous fragments (exact dynamic programming) or plain k-means labels.
    scaling : {"log1p", "robust", "none"}
        Feature scaling, see :func:`scale_motion`.
    random_state : int
        Seed of k-means (``contiguous=False`` only).
    n_init : int
        k-means restarts.

    Returns
    -------
    (F,) int64 array
        Labels ``0..S'-1`` numbered by first frame. ``S' = S`` except for k-means on rows with fewer
        than ``S`` distinct values (e.g. a static sequence), where empty clusters are dropped.
    """
    kappa = np.asarray(kappa, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64)
    if kappa.ndim != 2 or kappa.shape != tau.shape:
        raise ParameterError(
            f"kappa and tau must be (F, N) arrays of one shape, got {kappa.shape}, {tau.shape}"
        )
    F = kappa.shape[0]
    S = int(n_clusters)
    if not 1 <= S <= F:
        raise ParameterError(f"clusters must be between 1 and the number of frames ({F}), got {n_clusters}")
    if S == 1:
        return np.zeros(F, dtype=np.int64)
    rows = frame_features(kappa, tau, scaling)
    if contiguous:
        return contiguous_segmentation(rows, S)
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    # One thread: the same bits whatever the machine's core count, and no OpenMP oversubscription.
    with warnings.catch_warnings(), single_thread():
        warnings.simplefilter("ignore", ConvergenceWarning)
        km = KMeans(n_clusters=S, n_init=int(n_init), random_state=int(random_state)).fit(rows)
    return relabel_by_first_occurrence(km.labels_)


def cluster_with(params, kappa: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """:func:`cluster_frames` of the motion strength ``kappa, tau (F, N)`` with the temporal knobs of
    ``params`` (a ``method.Params``: ``clusters``, ``contiguous``, ``scaling``, ``random_state``,
    ``temporal_n_init``), as the method and the encoder's own analysis cluster: ``(F,) int64``."""
    return cluster_frames(
        kappa,
        tau,
        params.clusters,
        contiguous=params.contiguous,
        scaling=params.scaling,
        random_state=params.random_state,
        n_init=params.temporal_n_init,
    )
