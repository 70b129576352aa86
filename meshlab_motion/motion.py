"""Motion strength: curvature and torsion of every vertex trajectory.

Vertex ``i`` moves along the space curve ``r(t) = X[t, i]`` sampled at frames ``t = 0..F-1``.
Derivatives are finite differences along the time axis (``np.gradient``: central inside, one-sided
second-order at the ends), applied repeatedly for ``r''`` and ``r'''``. Then

    kappa = |r' x r''| / |r'|^3,       tau = ((r' x r'') . r''') / |r' x r''|^2.

Where a vertex does not move (``|r'|`` small) or moves along a straight line (``|r' x r''|`` small)
these divide by ~0. Both are defined as 0 there, with thresholds relative to the sequence's own
motion scale (RMS speed and RMS acceleration over all vertices and frames), so no NaN or inf appears
and the result does not depend on the unit of length.

With 2 frames only ``r'`` can be estimated (``r''``, ``r'''`` are 0, so kappa = tau = 0); with 3
frames ``r'''`` is 0 (tau = 0). At least 2 frames are needed.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError, SequenceError

#: Relative thresholds (fractions of the RMS speed, resp. RMS speed x RMS acceleration).
DEFAULT_REL_TOL = 1e-3


def _check_frames(X) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise ParameterError(f"trajectories must have shape (F, N, 3), got {X.shape}")
    if X.shape[0] < 2:
        raise SequenceError(
            f"motion strength needs at least 2 frames (derivatives over time), got {X.shape[0]}"
        )
    if not np.isfinite(X).all():
        raise SequenceError("trajectories hold non-finite coordinates")
    return X


def _grad(a: np.ndarray) -> np.ndarray:
    return np.gradient(a, axis=0, edge_order=2 if a.shape[0] >= 3 else 1)


def trajectory_derivatives(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First, second and third time derivatives of vertex trajectories.

    Parameters
    ----------
    X : (F, N, 3) float array, F >= 2
        Positions, time axis first (unit time step = one frame).

    Returns
    -------
    d1, d2, d3 : (F, N, 3) float64 arrays
        ``r'``, ``r''``, ``r'''`` by repeated ``np.gradient`` along axis 0 (second-order one-sided
        differences at the ends). ``r''`` is 0 when F < 3 and ``r'''`` is 0 when F < 4.
    """
    X = _check_frames(X)
    F = X.shape[0]
    d1 = _grad(X)
    # A k-th derivative needs k + 1 samples: with fewer it is exactly 0, not rounding noise.
    d2 = _grad(d1) if F >= 3 else np.zeros_like(X)
    d3 = _grad(d2) if F >= 4 else np.zeros_like(X)
    return d1, d2, d3


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("...k,...k->...", v, v))))


def motion_strength(X: np.ndarray, *, rel_tol: float = DEFAULT_REL_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Curvature and torsion of every vertex trajectory at every frame.

    Parameters
    ----------
    X : (F, N, 3) float array, F >= 2
        Positions, time axis first.
    rel_tol : float
        kappa is 0 where ``|r'| <= rel_tol * v_rms``; kappa and tau are 0 where
        ``|r' x r''| <= rel_tol * v_rms * a_rms`` (``v_rms``, ``a_rms``: RMS of ``|r'|``, ``|r''|``
        over all frames and vertices). A static sequence gives all zeros.

    Returns
    -------
    kappa : (F, N) float64 array, >= 0
    tau : (F, N) float64 array, signed
        Finite everywhere.
    """
    if not (np.isfinite(rel_tol) and rel_tol >= 0):
        raise ParameterError(f"rel_tol must be a finite number >= 0, got {rel_tol}")
    d1, d2, d3 = trajectory_derivatives(X)
    F, N = d1.shape[:2]
    v_rms, a_rms = _rms(d1), _rms(d2)
    kappa = np.zeros((F, N))
    tau = np.zeros((F, N))
    if v_rms == 0.0 or a_rms == 0.0:
        return kappa, tau
    speed = np.sqrt(np.einsum("fik,fik->fi", d1, d1))
    c = np.cross(d1, d2)
    c2 = np.einsum("fik,fik->fi", c, c)
    cn = np.sqrt(c2)
    ok = (speed > rel_tol * v_rms) & (cn > rel_tol * v_rms * a_rms) & (speed > 0) & (cn > 0)
    kappa[ok] = cn[ok] / speed[ok] ** 3
    tau[ok] = np.einsum("fik,fik->fi", c, d3)[ok] / c2[ok]
    # Guard against overflow in pathological inputs (huge/small coordinate ranges).
    bad = ~(np.isfinite(kappa) & np.isfinite(tau))
    if bad.any():
        kappa[bad] = 0.0
        tau[bad] = 0.0
    return kappa, tau


def trajectory_curvature(X: np.ndarray, *, rel_tol: float = DEFAULT_REL_TOL) -> np.ndarray:
    """Curvature ``(F, N) float64`` of every vertex trajectory (see :func:`motion_strength`)."""
    return motion_strength(X, rel_tol=rel_tol)[0]


def trajectory_torsion(X: np.ndarray, *, rel_tol: float = DEFAULT_REL_TOL) -> np.ndarray:
    """Torsion ``(F, N) float64`` of every vertex trajectory (see :func:`motion_strength`)."""
    return motion_strength(X, rel_tol=rel_tol)[1]
