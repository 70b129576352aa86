"""Uniform scalar quantization with a deadzone, and its progressive (bit-plane) dequantization.

``q = sign(c) * floor(|c| / step + r)``: ``r = 0.5`` is plain rounding, smaller ``r`` widens the
zero bin (deadzone ``2 (1 - r) step``). A magnitude known only down to bit-plane ``p`` lies in
``[m, m + 2**p)``; it is reconstructed at ``(m - r + bias * 2**p) * step`` (``bias = 0.5`` is the
interval midpoint), which for ``p = 0`` is ``(|q| - r + bias) * step``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError


def quantize(c: np.ndarray, step: float, rounding: float = 0.5) -> np.ndarray:
    """Quantized integers of coefficients.

    Parameters
    ----------
    c : (...) float array
    step : float > 0
    rounding : float in [0, 0.5]

    Returns
    -------
    (...) int64 array, same shape as ``c``.
    """
    if not (np.isfinite(step) and step > 0):
        raise ParameterError(f"quantization step must be a positive number, got {step}")
    if not 0.0 <= rounding <= 0.5:
        raise ParameterError(f"rounding offset must be in [0, 0.5], got {rounding}")
    c = np.asarray(c, dtype=np.float64)
    # floor(|c| / step + r) with its sign, in place (the same operations, one temporary)
    mag = np.abs(c)
    mag /= step
    mag += rounding
    np.floor(mag, out=mag)
    if mag.size and mag.max() >= 2.0**52:
        raise ParameterError(
            f"quantization step {step} is too small for coefficients up to {np.abs(c).max()}"
        )
    np.copysign(mag, c, out=mag)  # -0.0 for c = -0.0 converts to 0
    return mag.astype(np.int64)


def dequantize(
    q: np.ndarray, step: float, rounding: float = 0.5, bias: float = 0.5, low_plane: np.ndarray | int = 0
) -> np.ndarray:
    """Coefficients from quantized magnitudes known down to bit-plane ``low_plane``.

    Parameters
    ----------
    q : (...) int64 array
        Signed known magnitudes (the bits below ``low_plane`` are zero; 0 = not significant).
    step, rounding, bias : float
        As in the header.
    low_plane : int or (...) int array
        Lowest bit-plane known for each value (0 when fully decoded).

    Returns
    -------
    (...) float64 array
    """
    q = np.asarray(q, dtype=np.int64)
    m = np.abs(q).astype(np.float64)
    zero = m == 0
    m -= rounding
    if np.ndim(low_plane) == 0:
        m += bias * float(np.exp2(np.float64(low_plane)))
    else:
        m += bias * np.exp2(np.asarray(low_plane, dtype=np.float64))
    np.maximum(m, 0.0, out=m)
    m *= step  # sign(q) * val * step == sign(q) * (val * step) exactly
    m[zero] = 0.0
    np.copysign(m, q, out=m)  # q = 0 gives +0.0, as sign(0) * 0 does
    return m
