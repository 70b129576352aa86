"""Reconstruction error: the Karni-Gotsman (KG) error and friends.

``A`` is the original animation, ``B`` its reconstruction, both ``(F, N, 3)``.

* KG error = ``100 * ||A - B||_F / ||A - E(A)||_F`` where ``E(A)`` replaces every vertex of a frame by
  that frame's centroid (per-frame, per-axis mean). In percent.
* per-frame KG: the same ratio for each frame alone.
* RMSE: root mean square of the vertex distances ``|a_fi - b_fi|`` over all frames and vertices, in
  the model's units.
* max error: the largest vertex distance, as a fraction of the bounding-box diagonal of ``A``.

A degenerate reference (every frame a single point: ``||A - E(A)|| = 0``) gives a KG error of 0 when
``A == B`` and ``inf`` otherwise.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError


def _pair(A, B) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.ndim != 3 or A.shape[2] != 3:
        raise ParameterError(f"animations must have shape (F, N, 3), got {A.shape}")
    if A.shape != B.shape:
        raise ParameterError(f"cannot compare animations of shapes {A.shape} and {B.shape}")
    return A, B


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    num = np.asarray(num, dtype=np.float64)
    den = np.asarray(den, dtype=np.float64)
    out = np.where(num == 0, 0.0, np.inf)
    pos = den > 0
    np.divide(num, den, out=out, where=pos)
    return 100.0 * out


def kg_error(A: np.ndarray, B: np.ndarray) -> float:
    """KG error in percent.

    Parameters
    ----------
    A, B : (F, N, 3) float arrays
        Original and reconstruction.

    Returns
    -------
    float
    """
    A, B = _pair(A, B)
    num = np.linalg.norm((A - B).ravel())
    den = np.linalg.norm((A - A.mean(axis=1, keepdims=True)).ravel())
    return float(_ratio(num, den))


def per_frame_kg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """KG error of every frame, ``(F,) float64`` in percent."""
    A, B = _pair(A, B)
    num = np.sqrt(np.einsum("fik,fik->f", A - B, A - B))
    C = A - A.mean(axis=1, keepdims=True)
    den = np.sqrt(np.einsum("fik,fik->f", C, C))
    return _ratio(num, den)


def vertex_error(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distance between original and reconstructed vertices, ``(F, N) float64`` (model units)."""
    A, B = _pair(A, B)
    D = A - B
    return np.sqrt(np.einsum("fik,fik->fi", D, D))


def rmse(A: np.ndarray, B: np.ndarray) -> float:
    """Root mean square vertex distance (model units)."""
    e = vertex_error(A, B)
    return float(np.sqrt(np.mean(e * e)))


def bbox_diagonal(A: np.ndarray) -> float:
    """Diagonal of the bounding box of all frames of ``A (F, N, 3)``."""
    flat = np.asarray(A, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0)))


def max_error(A: np.ndarray, B: np.ndarray) -> float:
    """Largest vertex distance as a fraction of the bounding-box diagonal of ``A``."""
    e = vertex_error(A, B)
    m = float(e.max())
    return float(_ratio(m, bbox_diagonal(A)) / 100.0)


class ErrorAccumulator:
    """The figures of :func:`error_report` accumulated block of frames by block (a long sequence
    decoded fragment by fragment): ``add(A, B)`` for consecutive blocks ``(f, N, 3)``, then
    ``report()``."""

    def __init__(self):
        self.num2 = self.den2 = self.sum_e2 = 0.0
        self.count = 0
        self.max_e2 = 0.0
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)
        self.per_frame: list[float] = []

    def add(self, A: np.ndarray, B: np.ndarray) -> None:
        A, B = _pair(A, B)
        D = A - B
        e2 = np.einsum("fik,fik->fi", D, D)  # squared vertex distances (F, N)
        C = A - A.mean(axis=1, keepdims=True)
        num_f = e2.sum(axis=1)
        den_f = np.einsum("fik,fik->f", C, C)
        self.num2 += float(num_f.sum())
        self.den2 += float(den_f.sum())
        self.sum_e2 += float(e2.sum())
        self.count += e2.size
        if e2.size:
            self.max_e2 = max(self.max_e2, float(e2.max()))
            flat = A.reshape(-1, 3)
            self.lo = np.minimum(self.lo, flat.min(axis=0))
            self.hi = np.maximum(self.hi, flat.max(axis=0))
        self.per_frame.extend(float(x) for x in _ratio(np.sqrt(num_f), np.sqrt(den_f)))

    def state(self) -> dict:
        """What has been accumulated, JSON-ready (to merge elsewhere: :meth:`merge`)."""
        return {
            "num2": self.num2, "den2": self.den2, "sum_e2": self.sum_e2, "count": self.count,
            "max_e2": self.max_e2, "lo": self.lo.tolist(), "hi": self.hi.tolist(),
            "per_frame": list(self.per_frame),
        }

    def merge(self, state: dict) -> None:
        """Add the frames another accumulator saw (:meth:`state`), after the ones seen here."""
        self.num2 += state["num2"]
        self.den2 += state["den2"]
        self.sum_e2 += state["sum_e2"]
        self.count += state["count"]
        self.max_e2 = max(self.max_e2, state["max_e2"])
        self.lo = np.minimum(self.lo, state["lo"])
        self.hi = np.maximum(self.hi, state["hi"])
        self.per_frame.extend(state["per_frame"])

    def report(self) -> dict:
        """As :func:`error_report` (without ``vertex_error``)."""
        if not self.count:
            raise ParameterError("no frames were compared")
        diag = float(np.linalg.norm(self.hi - self.lo))
        r = float(np.sqrt(self.sum_e2 / self.count))
        per_frame = np.asarray(self.per_frame, dtype=np.float64)
        worst = int(np.argmax(per_frame))
        return {
            "kg_error": float(_ratio(np.sqrt(self.num2), np.sqrt(self.den2))),
            "rmse": r,
            "rmse_rel": float(_ratio(r, diag) / 100.0),
            "max_error": float(_ratio(float(np.sqrt(self.max_e2)), diag) / 100.0),
            "bbox_diagonal": diag,
            "per_frame_kg": list(self.per_frame),
            "worst_frame": {"frame": worst, "kg": float(per_frame[worst])},
        }


def error_report(A: np.ndarray, B: np.ndarray, *, with_vertex_error: bool = False) -> dict:
    """All error figures in one dict.

    Parameters
    ----------
    A, B : (F, N, 3) float arrays
        Original and reconstruction.
    with_vertex_error : bool
        Also return ``vertex_error`` as an ``(F, N)`` array (not JSON-ready).

    Returns
    -------
    dict
        ``kg_error`` (percent), ``rmse`` (model units), ``rmse_rel`` (fraction of the bbox diagonal),
        ``max_error`` (fraction of the bbox diagonal), ``bbox_diagonal``, ``per_frame_kg`` (list of
        percent), ``worst_frame`` (``{"frame": 0-based index, "kg": its per-frame KG}``: the largest
        per-frame KG), and ``vertex_error`` when asked.
    """
    A, B = _pair(A, B)
    acc = ErrorAccumulator()
    acc.add(A, B)
    out = acc.report()
    if with_vertex_error:
        out["vertex_error"] = vertex_error(A, B)
    return out
