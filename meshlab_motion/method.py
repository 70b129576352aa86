"""The method end to end: motion -> temporal clusters -> spatial segments -> GFT -> truncation.

``analyse(anim, params)`` runs the analysis stages (everything the encoder decides); the decoder needs
only ``Analysis.frame_labels`` and ``Analysis.segment_labels`` plus the faces to rebuild every basis with
:func:`bases_for` (the one basis builder both sides use). ``run(anim, params)`` adds the transform,
zeroes the ``factor`` percent smallest-magnitude coefficients and reports the error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from . import gft, metrics, motion, spatial, temporal
from .errors import ParameterError
from .sequence import Animation, Labels
from .validation import require_frames  # a 1-frame sequence is a bad input (SequenceError naming it)

TRUNCATION_SCOPES = ("cluster", "global")
TRUNCATION_MODES = ("scalar", "vector")

#: Default cap on segment size. eigh of an n x n Laplacian costs ~n^3 (single thread here:
#: n=250 7 ms, 500 30 ms, 1000 0.22 s, 2000 1.4 s), and the decoder rebuilds every basis.
DEFAULT_MAX_SEGMENT_VERTICES = 500


@dataclass(frozen=True)
class Params:
    """Every knob of the method.

    Attributes
    ----------
    clusters : int
        S, number of temporal clusters (1 <= S <= frames).
    segments : int
        K, number of k-means spatial segments per cluster (1 <= K <= vertices). The final number of
        segments can differ: islands are split or merged, big segments split (see ``spatial``).
    alpha : float
        Position weight in [0, 1] (share of the spatial feature variance carried by position).
    factor : float
        Compression factor in percent [0, 99]: the share of GFT coefficients set to zero.
    contiguous : bool
        Temporal clusters are runs of consecutive frames (True) or plain k-means labels (False).
    scaling : str
        Curvature/torsion feature scaling: "log1p", "robust" or "none".
    random_state : int
        Seed of every k-means.
    max_segment_vertices : int
        Largest segment; bigger ones are split into compact connected parts.
    min_segment_fraction : float
        Segments smaller than this fraction of ``N / K`` are merged into a neighbour.
    truncation_scope : str
        "cluster": the factor applies to each temporal cluster's coefficients; "global": to all.
    truncation_mode : str
        "scalar": every x/y/z coefficient on its own; "vector": the (x, y, z) triple by its norm.
    temporal_n_init, spatial_n_init : int
        k-means restarts.
    motion_rel_tol : float
        Relative threshold below which curvature/torsion are 0 (see ``motion.motion_strength``).
    shared_segments : bool
        False (the paper): segment the vertices inside every temporal cluster. True: one segmentation
        from all frames, used by every cluster, so each basis is built once (a decoder rebuilds 1/S of
        the bases); see docs/method.md for what it costs in KG error.
    """

    clusters: int = 3
    segments: int = 8
    alpha: float = 0.5
    factor: float = 90.0
    contiguous: bool = True
    scaling: str = "log1p"
    random_state: int = 0
    max_segment_vertices: int = DEFAULT_MAX_SEGMENT_VERTICES
    min_segment_fraction: float = 0.1
    truncation_scope: str = "cluster"
    truncation_mode: str = "scalar"
    temporal_n_init: int = 10
    spatial_n_init: int = 3
    motion_rel_tol: float = motion.DEFAULT_REL_TOL
    shared_segments: bool = False

    def __post_init__(self):
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ParameterError(msg)

        for name in (
            "clusters",
            "segments",
            "random_state",
            "max_segment_vertices",
            "temporal_n_init",
            "spatial_n_init",
        ):
            v = getattr(self, name)
            need(
                isinstance(v, (int, np.integer)) and not isinstance(v, bool),
                f"{name} must be an integer, got {v!r}",
            )
        for name in ("alpha", "factor", "min_segment_fraction", "motion_rel_tol"):
            v = getattr(self, name)
            need(
                isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool),
                f"{name} must be a number, got {v!r}",
            )
        for name in ("contiguous", "shared_segments"):
            v = getattr(self, name)
            need(isinstance(v, (bool, np.bool_)), f"{name} must be True or False, got {v!r}")
        need(self.clusters >= 1, f"clusters must be >= 1, got {self.clusters}")
        need(self.segments >= 1, f"segments must be >= 1, got {self.segments}")
        need(self.random_state >= 0, f"random_state (seed) must be >= 0, got {self.random_state}")
        need(
            np.isfinite(self.alpha) and 0.0 <= self.alpha <= 1.0, f"alpha must be in [0, 1], got {self.alpha}"
        )
        need(
            np.isfinite(self.factor) and 0.0 <= self.factor <= 99.0,
            f"factor must be in [0, 99] (percent of coefficients zeroed), got {self.factor}",
        )
        need(
            self.scaling in temporal.SCALINGS,
            f"scaling must be one of {temporal.SCALINGS}, got {self.scaling!r}",
        )
        need(
            self.max_segment_vertices >= 1,
            f"max_segment_vertices must be >= 1, got {self.max_segment_vertices}",
        )
        need(
            self.max_segment_vertices <= gft.MAX_DENSE_VERTICES,
            f"max_segment_vertices must be <= {gft.MAX_DENSE_VERTICES}, got {self.max_segment_vertices}",
        )
        need(
            0.0 <= self.min_segment_fraction < 1.0,
            f"min_segment_fraction must be in [0, 1), got {self.min_segment_fraction}",
        )
        need(
            self.truncation_scope in TRUNCATION_SCOPES,
            f"truncation_scope must be one of {TRUNCATION_SCOPES}, got {self.truncation_scope!r}",
        )
        need(
            self.truncation_mode in TRUNCATION_MODES,
            f"truncation_mode must be one of {TRUNCATION_MODES}, got {self.truncation_mode!r}",
        )
        need(self.temporal_n_init >= 1 and self.spatial_n_init >= 1, "n_init must be >= 1")
        need(np.isfinite(self.motion_rel_tol) and self.motion_rel_tol >= 0, "motion_rel_tol must be >= 0")

    def check(self, n_frames: int, n_vertices: int) -> None:
        """Raise ``ParameterError`` if the parameters do not fit a sequence of this size."""
        if self.clusters > n_frames:
            raise ParameterError(
                f"clusters ({self.clusters}) is larger than the number of frames ({n_frames})"
            )
        if self.segments > n_vertices:
            raise ParameterError(
                f"segments ({self.segments}) is larger than the number of vertices ({n_vertices})"
            )
        if n_frames < 2:
            raise ParameterError(f"the method needs at least 2 frames (motion over time), got {n_frames}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class Analysis(Labels):
    """What the analysis stages decided: the :class:`~meshlab_motion.sequence.Labels` (``frame_labels
    (F,)``, cluster ``0..S'-1`` numbered by first frame; ``segment_labels``, per cluster the connected
    segment of every vertex) and the motion they came from.

    Attributes
    ----------
    kappa, tau : (F, N) float64 arrays
        Curvature and torsion of every vertex trajectory.
    """

    kappa: np.ndarray
    tau: np.ndarray


@dataclass(frozen=True, eq=False)
class Result:
    """Output of :func:`run`: ``frames (F, N, 3)`` reconstruction, the analysis, a JSON-ready report."""

    frames: np.ndarray
    analysis: Analysis
    report: dict
    vertex_error: np.ndarray = field(repr=False, default=None)

    @property
    def frames_hat(self) -> np.ndarray:
        return self.frames


def _stage(progress, name):
    if progress is not None:
        progress(name)


def analyse(
    anim: Animation,
    params: Params,
    *,
    seconds: dict | None = None,
    progress: Callable[[str], None] | None = None,
) -> Analysis:
    """Motion strength, temporal clusters and spatial segments of an animation.

    Parameters
    ----------
    anim : Animation
        ``frames (F, N, 3)``, ``faces (M, 3)``.
    params : Params
    seconds : dict, optional
        Filled with the time of each stage ("motion", "temporal", "spatial").
    progress : callable, optional
        Called with the stage name when a stage starts.

    Returns
    -------
    Analysis
    """
    require_frames(anim, 2, "(the method follows every vertex over time)")
    params.check(anim.n_frames, anim.n_vertices)
    sec = seconds if seconds is not None else {}
    t = time.perf_counter()
    _stage(progress, "motion")
    kappa, tau = motion.motion_strength(anim.frames, rel_tol=params.motion_rel_tol)
    sec["motion"] = time.perf_counter() - t

    t = time.perf_counter()
    _stage(progress, "temporal")
    frame_labels = temporal.cluster_with(params, kappa, tau)
    sec["temporal"] = time.perf_counter() - t

    t = time.perf_counter()
    _stage(progress, "spatial")
    edges = gft.mesh_edges(anim.faces)
    n_clusters = int(frame_labels.max()) + 1

    def segment(J: np.ndarray) -> np.ndarray:
        return spatial.segment_with(params, anim.frames[J], kappa[J], tau[J], anim.faces, edges=edges)

    if params.shared_segments:
        one = segment(np.arange(anim.n_frames))
        seg = [one.copy() for _ in range(n_clusters)]
    else:
        seg = [segment(np.flatnonzero(frame_labels == c)) for c in range(n_clusters)]
    sec["spatial"] = time.perf_counter() - t
    return Analysis(frame_labels=frame_labels, segment_labels=seg, kappa=kappa, tau=tau)


def bases_for(
    faces: np.ndarray,
    analysis_or_labels,
    *,
    cache: dict | None = None,
    workers: int | None = None,
) -> list[list[gft.SegmentBasis]]:
    """The GFT bases of every segment of every temporal cluster (encoder and decoder share this).

    Parameters
    ----------
    faces : (M, 3) int array
    analysis_or_labels : Analysis or list of (N,) int arrays
        The analysis, or just its ``segment_labels``.
    cache : gft.BasisCache or dict, optional
        Bases already built, kept for the next call; within a call identical segments (in any clusters)
        are decomposed once.
    workers : int, optional
        Threads building bases (default ``gft.default_workers()``); the bases do not depend on it.

    Returns
    -------
    list (per cluster) of list (per segment, by label) of SegmentBasis
    """
    labels = (
        analysis_or_labels.segment_labels if isinstance(analysis_or_labels, Labels) else analysis_or_labels
    )
    return gft.labelling_bases(faces, list(labels), cache=cache, workers=workers)


def transform(frames: np.ndarray, analysis: Analysis, bases: list) -> list[list[np.ndarray]]:
    """GFT coefficients: per cluster, per segment, ``(Fc, n_k, 3)`` arrays."""
    return [gft.forward(frames[analysis.cluster_frames(c)], bases[c]) for c in range(analysis.n_clusters)]


def _zero_smallest(blocks: list[np.ndarray], factor: float, mode: str) -> tuple[list[np.ndarray], int, int]:
    """Zero the ``factor`` % smallest-magnitude coefficients among ``blocks`` (stable tie order)."""
    if mode == "scalar":
        mags = np.concatenate([np.abs(b).ravel() for b in blocks])
    else:
        mags = np.concatenate([np.linalg.norm(b, axis=-1).ravel() for b in blocks])
    total = mags.shape[0]
    k = int(np.floor(factor / 100.0 * total + 1e-9))
    out = [b.copy() for b in blocks]
    if k == 0:
        return out, 0, total
    # The k smallest magnitudes; ties at the threshold are taken in index order (as a stable sort
    # would), so the choice is deterministic. O(n) with a partition instead of a sort.
    thr = np.partition(mags, k - 1)[k - 1]
    drop = mags < thr
    tie = np.flatnonzero(mags == thr)
    drop[tie[: k - int(drop.sum())]] = True
    pos = 0
    for b in out:
        m = b.size if mode == "scalar" else b.size // 3
        d = drop[pos : pos + m]
        if mode == "scalar":
            b.reshape(-1)[d] = 0.0
        else:
            b.reshape(-1, 3)[d] = 0.0
        pos += m
    return out, k, total


def truncate(
    coeffs: list[list[np.ndarray]], factor: float, *, scope: str = "cluster", mode: str = "scalar"
) -> tuple[list[list[np.ndarray]], int]:
    """Zero the ``factor`` percent smallest-magnitude coefficients.

    Parameters
    ----------
    coeffs : list (cluster) of list (segment) of (Fc, n_k, 3) arrays
    factor : float in [0, 99]
    scope : {"cluster", "global"}
        Rank coefficients within each temporal cluster, or over the whole animation.
    mode : {"scalar", "vector"}
        Rank single coordinates, or (x, y, z) triples by their norm (zeroed together).

    Returns
    -------
    truncated : same structure, new arrays
    n_zeroed : int
        Number of scalars (or triples) zeroed.
    """
    if not 0.0 <= factor <= 99.0:
        raise ParameterError(f"factor must be in [0, 99], got {factor}")
    if scope not in TRUNCATION_SCOPES or mode not in TRUNCATION_MODES:
        raise ParameterError(f"bad truncation scope/mode {scope!r}/{mode!r}")
    if scope == "cluster":
        res = [_zero_smallest(c, factor, mode) for c in coeffs]
        return [r[0] for r in res], sum(r[1] for r in res)
    flat = [b for c in coeffs for b in c]
    out, k, _ = _zero_smallest(flat, factor, mode)
    it = iter(out)
    return [[next(it) for _ in c] for c in coeffs], k


def reconstruct(
    coeffs: list[list[np.ndarray]], analysis: Analysis, bases: list, n_vertices: int
) -> np.ndarray:
    """Frames ``(F, N, 3)`` from per-cluster, per-segment coefficients (inverse GFT)."""
    F = analysis.frame_labels.shape[0]
    out = np.empty((F, int(n_vertices), 3))
    for c in range(analysis.n_clusters):
        out[analysis.cluster_frames(c)] = gft.inverse(coeffs[c], bases[c], n_vertices)
    return out


def run(
    anim: Animation,
    params: Params,
    *,
    progress: Callable[[str], None] | None = None,
    vertex_errors: bool = False,
) -> Result:
    """Analyse, transform, truncate, reconstruct and measure.

    Parameters
    ----------
    anim : Animation
    params : Params
    progress : callable, optional
        Called with each stage's name when it starts.
    vertex_errors : bool
        Keep the ``(F, N)`` per-vertex error in ``Result.vertex_error``.

    Returns
    -------
    Result
        ``frames (F, N, 3)`` reconstruction; ``report`` with ``frames``, ``vertices``, ``faces``,
        ``clusters`` (frame indices), ``segments`` (sizes per cluster), ``kg_error``, ``rmse``,
        ``max_error``, ``per_frame_kg``, ``coefficients``/``zeroed`` counts, ``params`` and
        ``seconds`` per stage.
    """
    seconds: dict = {}
    analysis = analyse(anim, params, seconds=seconds, progress=progress)
    t = time.perf_counter()
    _stage(progress, "bases")
    bases = bases_for(anim.faces, analysis)
    seconds["bases"] = time.perf_counter() - t

    t = time.perf_counter()
    _stage(progress, "transform")
    coeffs = transform(anim.frames, analysis, bases)
    kept, n_zeroed = truncate(
        coeffs, params.factor, scope=params.truncation_scope, mode=params.truncation_mode
    )
    frames_hat = reconstruct(kept, analysis, bases, anim.n_vertices)
    seconds["transform"] = time.perf_counter() - t

    t = time.perf_counter()
    _stage(progress, "metrics")
    err = metrics.error_report(anim.frames, frames_hat, with_vertex_error=vertex_errors)
    ve = err.pop("vertex_error", None)
    seconds["metrics"] = time.perf_counter() - t

    n_coef = anim.n_frames * anim.n_vertices * (3 if params.truncation_mode == "scalar" else 1)
    report = {
        "frames": anim.n_frames,
        "vertices": anim.n_vertices,
        "faces": anim.n_faces,
        "clusters": analysis.clusters(),
        "segments": analysis.segment_sizes(),
        **err,
        "coefficients": int(n_coef),
        "zeroed": int(n_zeroed),
        "params": params.to_dict(),
        "seconds": {k: round(v, 4) for k, v in seconds.items()},
    }
    return Result(frames=frames_hat, analysis=analysis, report=report, vertex_error=ve)
