"""Per-vertex fields of an analysed animation, for viewing, rendering and export.

A field is an ``(F, N) float64`` array on the cleaned vertices: one value per vertex per frame. Each field
has one colour scale fixed over the whole sequence (:class:`FieldScale`), so colours compare across frames.

=========  ==========================================================  ============  ==================
name       value                                                       colour map    scale
=========  ==========================================================  ============  ==================
error      distance ``|A - Â|`` between original and reconstruction      sequential    0 .. p99.5
curvature  trajectory curvature kappa                                  sequential    0 .. p99.5
torsion    trajectory torsion tau (signed)                             diverging     ±p99.5 of |tau|
segment    spatial segment id of the vertex in its frame's cluster     categorical   0 .. max id
cluster    temporal cluster of the frame, the same for every vertex    categorical   0 .. max id
=========  ==========================================================  ============  ==================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import metrics
from .errors import ParameterError
from .vis import colormap

FIELD_NAMES = ("error", "curvature", "torsion", "segment", "cluster")

_KIND = {
    "error": "sequential",
    "curvature": "sequential",
    "torsion": "diverging",
    "segment": "categorical",
    "cluster": "categorical",
}

ROBUST_PERCENTILE = 99.5


@dataclass(frozen=True)
class FieldScale:
    """The fixed colour scale of one field over a whole sequence.

    Attributes
    ----------
    name : str
        Field name (one of :data:`FIELD_NAMES`, or any name for a custom field).
    lo, hi : float
        Values mapped to the two ends of the colour map; values outside are clipped.
    kind : {"sequential", "diverging", "categorical"}
    """

    name: str
    lo: float
    hi: float
    kind: str

    def colors(self, values: np.ndarray) -> np.ndarray:
        """Colours ``(..., 3) float64`` in ``[0, 1]`` of ``values (...)`` on this scale."""
        return colormap.apply(values, self.lo, self.hi, self.kind)

    def describe(self) -> str:
        """One line: ``"error 0 .. 0.0123"`` (ids shown as integers)."""
        if self.kind == "categorical":
            return f"{self.name} ids {int(self.lo)} .. {int(self.hi)}"
        return f"{self.name} {self.lo:.4g} .. {self.hi:.4g}"


def field_kind(name: str) -> str:
    """Colour map kind of a named field (``sequential`` for unknown names)."""
    return _KIND.get(name, "sequential")


def field_scale(name: str, values: np.ndarray, *, kind: str | None = None,
                percentile: float = ROBUST_PERCENTILE) -> FieldScale:
    """The robust colour scale of a field over the whole sequence.

    Parameters
    ----------
    name : str
    values : (F, N) float array
        The field over every frame (any shape is accepted; non-finite values are ignored).
    kind : str, optional
        Colour map kind; by default the kind of the named field (see :func:`field_kind`).
    percentile : float
        Upper end of a sequential scale, and of ``|values|`` for a diverging one.

    Returns
    -------
    FieldScale
        ``sequential``: ``0 .. p`` when the field is non-negative, else ``p_low .. p`` (the
        ``100 - percentile`` and ``percentile`` percentiles); ``diverging``: ``-p .. p`` with ``p`` the
        percentile of ``|values|``; ``categorical``: ``min .. max``. A constant field gets a span of 1.
    """
    kind = field_kind(name) if kind is None else kind
    if kind not in colormap.KINDS:
        raise ParameterError(f"colour map kind must be one of {colormap.KINDS}, got {kind!r}")
    if not 50.0 < percentile <= 100.0:
        raise ParameterError(f"percentile must be in (50, 100], got {percentile}")
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return FieldScale(name, 0.0, 1.0, kind)
    if kind == "categorical":
        lo, hi = float(v.min()), float(v.max())
    elif kind == "diverging":
        p = float(np.percentile(np.abs(v), percentile))
        lo, hi = -p, p
    else:
        hi = float(np.percentile(v, percentile))
        lo = 0.0 if v.min() >= 0 else float(np.percentile(v, 100.0 - percentile))
    if not hi > lo:
        hi = lo + 1.0
    return FieldScale(name, lo, hi, kind)


def vertex_fields(anim, analysis, reconstructed: np.ndarray) -> dict[str, np.ndarray]:
    """Every per-vertex field of an analysed, reconstructed animation.

    Parameters
    ----------
    anim : Animation
        The original: ``frames (F, N, 3) float64``.
    analysis : method.Analysis
        With ``frame_labels (F,) int``, ``segment_labels`` (a list, one ``(N,) int`` array per temporal
        cluster, indexed by cluster id), ``kappa (F, N)`` and ``tau (F, N)``.
    reconstructed : (F, N, 3) float array
        The decoded frames, on the same cleaned vertices as ``anim.frames``.

    Returns
    -------
    dict[str, (F, N) float64]
        Keys :data:`FIELD_NAMES`, in that order.
    """
    A = anim.frames
    B = np.asarray(reconstructed, dtype=np.float64)
    F, N = A.shape[:2]
    if B.shape != A.shape:
        raise ParameterError(f"reconstruction has shape {B.shape}, the original {A.shape}")
    frame_labels = np.asarray(analysis.frame_labels, dtype=np.int64)
    if frame_labels.shape != (F,):
        raise ParameterError(f"analysis has {frame_labels.shape[0]} frame labels for {F} frames")
    seg = np.asarray([np.asarray(s, dtype=np.int64) for s in analysis.segment_labels])
    if seg.ndim != 2 or seg.shape[1] != N:
        raise ParameterError(f"segment labels must be one (N={N},) array per cluster, got {seg.shape}")
    if frame_labels.min() < 0 or frame_labels.max() >= seg.shape[0]:
        raise ParameterError(
            f"frame labels span 0..{int(frame_labels.max())} but there are {seg.shape[0]} segmentations"
        )
    kappa = np.asarray(analysis.kappa, dtype=np.float64)
    tau = np.asarray(analysis.tau, dtype=np.float64)
    for name, arr in (("kappa", kappa), ("tau", tau)):
        if arr.shape != (F, N):
            raise ParameterError(f"analysis.{name} has shape {arr.shape}, expected {(F, N)}")
    return {
        "error": np.linalg.norm(A - B, axis=-1),
        "curvature": kappa.copy(),
        "torsion": tau.copy(),
        "segment": seg[frame_labels].astype(np.float64),
        "cluster": np.broadcast_to(frame_labels[:, None], (F, N)).astype(np.float64),
    }


def field_scales(fields: dict[str, np.ndarray]) -> dict[str, FieldScale]:
    """The fixed scale of every field in ``fields`` (see :func:`field_scale`)."""
    return {name: field_scale(name, values) for name, values in fields.items()}


@dataclass(frozen=True, eq=False)
class Inspection:
    """Everything the viewer, renderer and exporter show about one compressed sequence.

    Attributes
    ----------
    anim : Animation
        The original (cleaned vertices).
    reconstructed : (F, N, 3) float64
        The reconstruction on the same vertices.
    analysis : method.Analysis
    fields : dict[str, (F, N) float64]
        :func:`vertex_fields`.
    scales : dict[str, FieldScale]
        One fixed scale per field.
    per_frame_kg : (F,) float64
        KG error of each frame (percent).
    kg_error : float
        KG error of the whole sequence (percent).
    source : str
        Where the reconstruction came from: ``"pipeline"``, a folder or an ``.mmc`` file.
    """

    anim: object
    reconstructed: np.ndarray
    analysis: object
    fields: dict
    scales: dict
    per_frame_kg: np.ndarray
    kg_error: float
    source: str


def inspection(anim, reconstructed: np.ndarray, analysis, source: str) -> Inspection:
    """The :class:`Inspection` of ``anim`` against ``reconstructed (F, N, 3)`` (on its cleaned vertices)
    with ``analysis``: every field, its scale and the KG errors (``pipeline.inspect`` loads them)."""
    flds = vertex_fields(anim, analysis, reconstructed)
    return Inspection(
        anim=anim, reconstructed=reconstructed, analysis=analysis, fields=flds, scales=field_scales(flds),
        per_frame_kg=np.asarray(metrics.per_frame_kg(anim.frames, reconstructed), dtype=np.float64),
        kg_error=float(metrics.kg_error(anim.frames, reconstructed)), source=source,
    )
