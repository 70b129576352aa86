"""Temporal fragments: frames read on demand, fragment boundaries, and the codec's own analysis.

A version-2 file codes the sequence as contiguous fragments of at most ``fragment_frames`` frames,
each decodable on its own. This module decides them without holding the sequence in memory:

* :class:`FrameSource` is what the encoder reads: ``read(start, stop) -> (stop - start, N, 3)``
  cleaned positions plus the static parts (faces, names, cleaning map). ``FrameSource.from_animation``
  wraps an in-memory :class:`~meshlab_motion.sequence.Animation`; a loader can supply a lazy one (OBJ
  frames read per fragment).
* :func:`scan` reads the frames once, a chunk at a time, keeping only the bounding box, the
  trajectories of a fixed subsample of vertices (``SUBSAMPLE_VERTICES``) and a few evenly spaced
  frames (``SAMPLE_FRAMES``).
* :func:`motion_cuts` places ``n`` boundaries where the motion changes: the contiguous split of the
  frames' curvature/torsion feature rows (``temporal.frame_features`` of the subsample) minimising
  the within-fragment sum of squares (the paper's contiguous temporal clustering), with every fragment
  at most ``max_frames`` long, by dynamic programming over a band of the frames' Gram matrix
  (``O(F L D)`` time, ``O(F L)`` memory); :func:`equal_cuts` is the fixed-length alternative.
* :func:`plan` turns a method analysis (or :func:`analyse_source`'s) into fragments: every run of
  frames of one temporal cluster is split into ``ceil(run / max_frames)`` fragments, and every fragment
  refers to its cluster's spatial segmentation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import gft, motion, spatial, temporal
from ..errors import ParameterError, SequenceError
from ..sequence import Animation, Cleaning, FrameSource, Labels, identity_cleaning  # noqa: F401 (FrameSource re-exported)

#: Vertices whose trajectories feed the motion features of the fragment boundaries.
SUBSAMPLE_VERTICES = 1024
#: Evenly spaced frames kept by the scan (spatial segmentation when K > 1, shared shapes).
SAMPLE_FRAMES = 64
#: Frames read at a time by the scan.
SCAN_CHUNK = 64
#: Frames sampled for the shared shapes: every frame up to this many (evenly spaced beyond), and at most
#: ``SHAPES_SAMPLE_BYTES`` of float64 positions (at least ``SAMPLE_FRAMES`` frames). 64 samples found
#: the principal shapes of periodic motion only: on the tuning sequences whose motion changes (generated
#: "mixed" clips, cow) the shapes of 64 samples left so much to every fragment that they did not pay.
SHAPES_SAMPLE_FRAMES = 512
SHAPES_SAMPLE_BYTES = 256 << 20


# ---------------------------------------------------------------------------------------------------
# boundaries
# ---------------------------------------------------------------------------------------------------


def n_fragments_for(n_frames: int, max_frames: int) -> int:
    """``ceil(n_frames / max_frames)``."""
    return -(-int(n_frames) // int(max_frames))


def equal_cuts(n_frames: int, n: int) -> np.ndarray:
    """Boundaries ``(n + 1,)`` of ``n`` fragments of (almost) equal length: ``round(k F / n)``."""
    return np.round(np.arange(n + 1) * (n_frames / n)).astype(np.int64)


def motion_cuts(rows: np.ndarray, n: int, max_frames: int) -> np.ndarray:
    """Boundaries of the contiguous split of ``rows`` into ``n`` runs of at most ``max_frames`` rows
    that minimises the within-run sum of squared distances to the run mean.

    Parameters
    ----------
    rows : (F, D) float array
        One feature row per frame (``temporal.frame_features``).
    n : int
        Fragments, ``ceil(F / max_frames) <= n <= F``.
    max_frames : int

    Returns
    -------
    (n + 1,) int64 array
        ``0 = c_0 < c_1 < ... < c_n = F``. Among (near-)equal costs the most even lengths win (a
        penalty of 1e-9 of the total sum of squares on the squared lengths, as in
        ``temporal.contiguous_segmentation``).
    """
    X = np.asarray(rows, dtype=np.float64)
    F = X.shape[0]
    L = min(int(max_frames), F)
    if not n_fragments_for(F, L) <= n <= F:
        raise ParameterError(f"cannot split {F} frames into {n} fragments of at most {max_frames}")
    X = X - X.mean(axis=0)
    # band of the Gram matrix: K[d][i] = <x_i, x_{i+d}>, d < L
    K = np.zeros((L, F))
    for d in range(L):
        K[d, : F - d] = np.einsum("ij,ij->i", X[: F - d], X[d:])
    diag = K[0]
    total = float(diag.sum())
    w = (1e-9 * total if total > 0 else 1.0) / float(F * F)
    # cost[l - 1, a] of run [a, a + l): sum of squares - |sum|^2 / l, built up over l
    cost = np.full((L, F), np.inf)
    S = np.zeros(F)  # sum of the Gram block of [a, a + l)
    sq = np.zeros(F)
    col = np.zeros(F)  # col[b] = sum_{d=1}^{l-1} K[d, b - d]
    for ln in range(1, L + 1):
        m = F - ln + 1  # runs starting at a = 0..m-1
        b = np.arange(ln - 1, F)  # their last row
        if ln > 1:
            col[ln - 1 :] += K[ln - 1, : F - ln + 1]
        S[:m] = S[:m] + 2.0 * col[b] + diag[b]
        sq[:m] = sq[:m] + diag[b]
        cost[ln - 1, :m] = np.maximum(sq[:m] - S[:m] / ln, 0.0) + w * ln * ln
    # D[b]: best cost of the first b rows in s + 1 runs; back[s, b]: length of the last run
    D = np.full(F + 1, np.inf)
    D[1 : L + 1] = cost[np.arange(L), 0]
    back = np.zeros((n, F + 1), dtype=np.int64)
    back[0, 1 : L + 1] = np.arange(1, L + 1)
    lengths = np.arange(1, L + 1)
    for s in range(1, n):
        a = np.arange(F + 1)[None, :] - lengths[:, None]  # (L, F + 1): start of the last run
        ok = a >= 0
        prev = np.where(ok, D[np.maximum(a, 0)], np.inf)
        c = np.where(ok, cost[lengths[:, None] - 1, np.maximum(a, 0)], np.inf)
        tot = prev + c
        k = np.argmin(tot, axis=0)
        D = tot[k, np.arange(F + 1)]
        back[s] = k + 1
    if not np.isfinite(D[F]):  # pragma: no cover - guarded by the count check
        raise ParameterError(f"cannot split {F} frames into {n} fragments of at most {max_frames}")
    cuts = [F]
    b = F
    for s in range(n - 1, -1, -1):
        b -= int(back[s, b])
        cuts.append(b)
    return np.asarray(cuts[::-1], dtype=np.int64)


# ---------------------------------------------------------------------------------------------------
# the codec's analysis: one pass over the frames
# ---------------------------------------------------------------------------------------------------


def vertex_subsample(n_vertices: int, m: int = SUBSAMPLE_VERTICES) -> np.ndarray:
    """``min(N, m)`` evenly spaced vertex indices (deterministic)."""
    return np.unique(np.round(np.linspace(0, n_vertices - 1, min(n_vertices, m))).astype(np.int64))


def sample_frames(n_frames: int, m: int = SAMPLE_FRAMES) -> np.ndarray:
    """``min(F, m)`` evenly spaced frame indices (deterministic)."""
    return np.unique(np.round(np.linspace(0, n_frames - 1, min(n_frames, m))).astype(np.int64))


@dataclass(frozen=True, eq=False)
class Scan:
    """What one pass over the frames keeps.

    Attributes
    ----------
    lo, hi : (3,) float64 arrays
        Bounding box over every frame.
    vertices : (M,) int64 array
        The vertex subsample.
    trajectories : (F, M, 3) float64 array or None
        Their positions in every frame (None when not asked for).
    sample_index : (m,) int64 array
        The sampled frames.
    samples : (m, N, 3) float64 array or None
    seconds : float
    """

    lo: np.ndarray
    hi: np.ndarray
    vertices: np.ndarray
    trajectories: np.ndarray | None
    sample_index: np.ndarray
    samples: np.ndarray | None
    seconds: float

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.hi - self.lo))


def scan(source: FrameSource, *, trajectories: bool = True, samples: bool = False, progress=None) -> Scan:
    """Read every frame once, ``SCAN_CHUNK`` at a time, keeping the box, subsample and samples."""
    t = time.perf_counter()
    F, N = source.n_frames, source.n_vertices
    sub = vertex_subsample(N)
    si = sample_frames(F)
    traj = np.empty((F, sub.size, 3)) if trajectories else None
    smp = np.empty((si.size, N, 3)) if samples else None
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for a in range(0, F, SCAN_CHUNK):
        b = min(F, a + SCAN_CHUNK)
        X = source.frames(a, b)
        flat = X.reshape(-1, 3)
        lo = np.minimum(lo, flat.min(axis=0))
        hi = np.maximum(hi, flat.max(axis=0))
        if traj is not None:
            traj[a:b] = X[:, sub]
        if smp is not None:
            k = np.flatnonzero((si >= a) & (si < b))
            smp[k] = X[si[k] - a]
        if progress is not None:
            progress(f"scan {b}/{F}")
    return Scan(lo, hi, sub, traj, si, smp, time.perf_counter() - t)


def shape_sample_count(n_frames: int, n_vertices: int) -> int:
    """Frames sampled for the shared shapes: ``min(F, SHAPES_SAMPLE_FRAMES)``, fewer when their
    positions would take more than ``SHAPES_SAMPLE_BYTES`` (never fewer than ``SAMPLE_FRAMES``)."""
    cap = SHAPES_SAMPLE_BYTES // max(24 * int(n_vertices), 1)
    return int(min(n_frames, max(SAMPLE_FRAMES, min(SHAPES_SAMPLE_FRAMES, cap))))


def read_frames_at(source: FrameSource, index: np.ndarray, chunk: int = SCAN_CHUNK) -> np.ndarray:
    """Frames ``index`` (sorted, unique) as ``(m, N, 3)``: read one by one when they are sparse (at
    most a quarter of the frames), else ``chunk`` frames at a time."""
    index = np.asarray(index, dtype=np.int64)
    F = source.n_frames
    if index.size * 4 <= F:
        return np.stack([source.frames(int(i), int(i) + 1)[0] for i in index])
    out = np.empty((index.size, source.n_vertices, 3))
    for a in range(0, F, chunk):
        b = min(F, a + chunk)
        k = np.flatnonzero((index >= a) & (index < b))
        if k.size:
            out[k] = source.frames(a, b)[index[k] - a]
    return out


def sample(source: FrameSource) -> Scan:
    """Only the sampled frames, read one by one (no pass over the sequence); the box is theirs."""
    t = time.perf_counter()
    si = sample_frames(source.n_frames)
    smp = read_frames_at(source, si)
    flat = smp.reshape(-1, 3)
    sub = vertex_subsample(source.n_vertices)
    return Scan(flat.min(axis=0), flat.max(axis=0), sub, None, si, smp, time.perf_counter() - t)


@dataclass(frozen=True, eq=False)
class CodecAnalysis(Labels):
    """The :class:`~meshlab_motion.sequence.Labels` the codec uses (``frame_labels (F,)``: the
    segmentation of every frame's fragment; ``segment_labels``: one spatial segmentation per cluster),
    with the fragments cut from them.

    Attributes
    ----------
    cuts : (n + 1,) int64 array
        Fragment boundaries: fragment k holds frames ``cuts[k]..cuts[k+1]-1``.
    boundaries : str
        "motion" or "fixed".
    features : (F, D) float64 array or None
        The motion feature rows the motion boundaries were placed with.
    seconds : dict
    """

    cuts: np.ndarray
    boundaries: str
    features: np.ndarray | None = None
    seconds: dict = field(default_factory=dict)

    @property
    def n_fragments(self) -> int:
        return int(self.cuts.size - 1)

    def fragments(self) -> list[tuple[int, int, int]]:
        """``(start, stop, segmentation)`` of every fragment."""
        return [
            (int(a), int(b), int(self.frame_labels[a]))
            for a, b in zip(self.cuts[:-1], self.cuts[1:], strict=True)
        ]


def motion_rows(trajectories: np.ndarray, params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Curvature, torsion ``(F, M)`` of subsampled trajectories and their feature rows ``(F, 2M)``."""
    kappa, tau = motion.motion_strength(trajectories, rel_tol=params.motion_rel_tol)
    return kappa, tau, temporal.frame_features(kappa, tau, params.scaling)


def plan(
    frame_labels: np.ndarray, max_frames: int, boundaries: str, rows: np.ndarray | None = None
) -> np.ndarray:
    """Fragment boundaries: every run of equal ``frame_labels`` split into ``ceil(run / max_frames)``
    fragments, at the motion (``rows`` required) or at equal lengths."""
    fl = np.asarray(frame_labels, dtype=np.int64)
    F = fl.size
    starts = np.flatnonzero(np.r_[True, fl[1:] != fl[:-1]])
    ends = np.r_[starts[1:], F]
    cuts = [0]
    for a, b in zip(starts, ends, strict=True):
        n = n_fragments_for(b - a, max_frames)
        if n == 1:
            c = np.array([0, b - a])
        elif boundaries == "motion":
            c = motion_cuts(rows[a:b], n, max_frames)
        else:
            c = equal_cuts(b - a, n)
        cuts.extend((a + c[1:]).tolist())
    return np.asarray(cuts, dtype=np.int64)


def check_fits(source: FrameSource, params, analysis=None) -> None:
    """Refuse, before any frame is read, method parameters (or an analysis) that do not fit the
    sequence's frame and vertex counts."""
    F, N = source.n_frames, source.n_vertices
    if analysis is None:
        params.check(F, N)
        return
    fl = np.asarray(analysis.frame_labels)
    if fl.shape != (F,) or any(np.shape(s) != (N,) for s in analysis.segment_labels):
        raise ParameterError("the analysis given does not match the sequence (frame or vertex count)")


def analyse_source(
    source: FrameSource,
    params,
    *,
    fragment_frames: int,
    boundaries: str = "motion",
    analysis=None,
    scanned: Scan | None = None,
    progress=None,
) -> CodecAnalysis:
    """Clusters, segments and fragments of a sequence read through ``source``.

    Parameters
    ----------
    source : FrameSource
    params : method.Params
        ``clusters``, ``segments``, ``contiguous``, ``scaling``, seeds, segment sizes, ``motion_rel_tol``.
    fragment_frames : int
        Longest fragment (>= 1, as ``EncodeOptions`` checked it).
    boundaries : {"motion", "fixed"}
    analysis : method.Analysis, optional
        Use its ``frame_labels`` and ``segment_labels`` (the method's analysis of the same frames)
        instead of computing them; the fragment boundaries are still placed here.
    scanned : Scan, optional
        A :func:`scan` already made (with ``trajectories`` when the motion is needed).

    Returns
    -------
    CodecAnalysis

    Notes
    -----
    Without ``analysis``: the temporal clusters come from ``temporal.cluster_frames`` on the
    curvature/torsion of ``SUBSAMPLE_VERTICES`` vertices (all frames); each cluster's segmentation
    from ``spatial.segment_vertices`` on up to ``SAMPLE_FRAMES`` evenly spaced frames of it (with
    ``segments = 1`` it depends on the faces only, so no frame is needed). So memory does not grow
    with ``F x N``; with ``clusters = 1, segments = 1`` the result equals ``method.analyse``'s.
    """
    check_fits(source, params, analysis)
    F = source.n_frames
    sec: dict = {}
    need_clusters = analysis is None and params.clusters > 1
    need_motion = need_clusters or (boundaries == "motion" and F > fragment_frames)
    need_samples = analysis is None and params.segments > 1
    if need_motion or need_samples:
        if (
            scanned is None
            or (need_motion and scanned.trajectories is None)
            or (need_samples and scanned.samples is None)
        ):
            scanned = scan(source, trajectories=need_motion, samples=need_samples, progress=progress)
        sec["scan"] = scanned.seconds
    t = time.perf_counter()
    kappa = tau = rows = None
    if need_motion:
        if F < 2:
            raise SequenceError("motion boundaries need at least 2 frames")
        kappa, tau, rows = motion_rows(scanned.trajectories, params)
    sec["motion"] = time.perf_counter() - t
    if analysis is None:
        fl, seg = source_labels(source, params, scanned, (kappa, tau), sec)
    else:
        fl = np.asarray(analysis.frame_labels, dtype=np.int64)
        seg = [np.asarray(s, dtype=np.int64) for s in analysis.segment_labels]
    t = time.perf_counter()
    cuts = plan(fl, fragment_frames, boundaries, rows)
    sec["plan"] = time.perf_counter() - t
    return CodecAnalysis(fl, seg, cuts, boundaries, rows, sec)


def source_labels(source: FrameSource, params, scanned: Scan | None, motion_fm, sec: dict):
    """The codec's own analysis: frame labels ``(F,) int64`` (``temporal.cluster_frames`` on the
    subsample's curvature/torsion ``motion_fm = (kappa, tau)``, when ``params.clusters > 1``) and one
    segmentation ``(N,) int64`` per cluster (:func:`cluster_segmentation`). ``sec`` gets the seconds
    of ``"temporal"`` and ``"spatial"``."""
    t = time.perf_counter()
    if params.clusters > 1:
        kappa, tau = motion_fm
        fl = temporal.cluster_with(params, kappa, tau)
    else:
        fl = np.zeros(source.n_frames, dtype=np.int64)
    sec["temporal"] = time.perf_counter() - t
    t = time.perf_counter()
    edges = gft.mesh_edges(source.faces)
    seg = [cluster_segmentation(source, params, scanned, fl, c, edges) for c in range(int(fl.max()) + 1)]
    sec["spatial"] = time.perf_counter() - t
    return fl, seg


def cluster_segmentation(source: FrameSource, params, scanned, frame_labels, c: int, edges) -> np.ndarray:
    """Spatial segment labels ``(N,) int64`` of cluster ``c`` (``spatial.segment_with``) on the sampled
    frames of it (a short cluster: up to ``SAMPLE_FRAMES`` of its own frames, read); with
    ``segments = 1`` on no frame (the labels depend on the faces only)."""
    N = source.n_vertices
    if params.segments <= 1:
        Xc = np.zeros((1, N, 3))
        kc = tc = np.zeros((1, N))
        return spatial.segment_with(params, Xc, kc, tc, source.faces, edges=edges)
    J = np.flatnonzero(frame_labels[scanned.sample_index] == c)
    if J.size < 2:  # a short cluster: its own frames
        fr = np.flatnonzero(frame_labels == c)
        Xc = source.frames(int(fr[0]), int(fr[0]) + min(fr.size, SAMPLE_FRAMES))
    else:
        Xc = scanned.samples[J]
    if Xc.shape[0] >= 2:
        kc, tc = motion.motion_strength(Xc, rel_tol=params.motion_rel_tol)
    else:
        kc, tc = np.zeros(Xc.shape[:2]), np.zeros(Xc.shape[:2])
    return spatial.segment_with(params, Xc, kc, tc, source.faces, edges=edges)
