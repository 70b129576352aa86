"""Uniform scalar quantization with a deadzone, and its progressive (bit-plane) dequantization.

``q = sign(c) * floor(|c| / step + r)``: ``r = 0.5`` is plain rounding, smaller ``r`` widens the
zero bin (deadzone ``2 (1 - r) step``). A magnitude known only down to bit-plane ``p`` lies in
``[m, m + 2**p)``; it is reconstructed at ``(m - r + bias * 2**p) * step`` (``bias = 0.5`` is the
interval midpoint), which for ``p = 0`` is ``(|q| - r + bias) * step``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError

#: Elements per block of the element-wise loops (their temporaries stay in cache).
BLOCK = 1 << 14
#: ``dequantize`` of more than ``SPARSE_MIN`` values computes only the non-zero ones when they are at
#: most this share (the same element-wise operations: the same floats).
SPARSE_MIN = 1 << 16
SPARSE_SHARE = 0.25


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
    flat = c.reshape(-1)
    out = np.empty(flat.shape, dtype=np.int64)
    buf = np.empty(min(BLOCK, flat.size))
    for a in range(0, flat.size, BLOCK):  # floor(|c| / step + r) with its sign, block by block (cache)
        x = flat[a : a + BLOCK]
        mag = buf[: x.size]
        np.abs(x, out=mag)
        mag /= step
        mag += rounding
        np.floor(mag, out=mag)
        np.copysign(mag, x, out=mag)  # -0.0 for c = -0.0 converts to 0
        out[a : a + BLOCK] = mag
    # the largest magnitude: floor(x / step + r) does not decrease with x, so it is that of max |c|
    # (two reductions of the input instead of one per block)
    biggest = max(float(flat.max()), -float(flat.min())) if flat.size else 0.0
    top = float(np.floor(biggest / step + rounding))
    if top >= 2.0**52:
        raise ParameterError(
            f"quantization step {step} is too small for coefficients up to {np.abs(c).max()}"
        )
    return out.reshape(c.shape)


def compact_integers(q: np.ndarray) -> np.ndarray:
    """The same integers ``q`` in the narrowest of int16 / int32 / int64 that holds them with their
    magnitudes (the type's lowest value excluded, so ``abs`` cannot overflow): what is kept for long
    (the shared shapes' integers: ``(r, N, 3)``, 268 MB as int64 at 221 shapes x 50k vertices)."""
    q = np.asarray(q)
    if q.size == 0 or q.dtype.kind != "i":
        return q
    lo, hi = int(q.min()), int(q.max())
    for dt in (np.int16, np.int32):
        info = np.iinfo(dt)
        if info.min < lo and hi <= info.max:
            return q.astype(dt) if q.dtype.itemsize > info.bits // 8 else q
    return q


def dequantize(
    q: np.ndarray, step: float, rounding: float = 0.5, bias: float = 0.5, low_plane: np.ndarray | int = 0
) -> np.ndarray:
    """Coefficients from quantized magnitudes known down to bit-plane ``low_plane``.

    Parameters
    ----------
    q : (...) signed integer array
        Signed known magnitudes (the bits below ``low_plane`` are zero; 0 = not significant): int64,
        or narrower as :func:`compact_integers` keeps them (used as they are: the same floats).
    step, rounding, bias : float
        As in the header.
    low_plane : int or (...) int array
        Lowest bit-plane known for each value (0 when fully decoded).

    Returns
    -------
    (...) float64 array
    """
    q = np.asarray(q)
    if q.dtype.kind != "i":
        q = q.astype(np.int64)
    if np.ndim(low_plane) != 0:
        m = np.abs(q).astype(np.float64)
        zero = m == 0
        m -= rounding
        m += bias * np.exp2(np.asarray(low_plane, dtype=np.float64))
        np.maximum(m, 0.0, out=m)
        m *= step  # sign(q) * val * step == sign(q) * (val * step) exactly
        m[zero] = 0.0
        np.copysign(m, q, out=m)  # q = 0 gives +0.0, as sign(0) * 0 does
        return m
    half = bias * float(np.exp2(np.float64(low_plane)))
    flat = q.reshape(-1)
    if flat.size > SPARSE_MIN and np.count_nonzero(flat) <= SPARSE_SHARE * flat.size:
        # mostly zeros (high planes cut, shapes, bits-starved fragments): zeros are +0.0 (as m[zero] = 0
        # then copysign with +0 gives), the others go through the same element-wise operations
        nz = np.flatnonzero(flat)
        out = np.zeros(flat.shape, dtype=np.float64)
        x = flat[nz]
        m = np.abs(x).astype(np.float64)
        m -= rounding
        m += half
        np.maximum(m, 0.0, out=m)
        m *= step
        np.copysign(m, x, out=m)
        out[nz] = m
        return out.reshape(q.shape)
    out = np.empty(flat.shape, dtype=np.float64)
    for a in range(0, flat.size, BLOCK):  # the same operations, block by block (cache)
        x = flat[a : a + BLOCK]
        m = out[a : a + BLOCK]
        np.abs(x, out=m, casting="unsafe")
        zero = m == 0
        m -= rounding
        m += half
        np.maximum(m, 0.0, out=m)
        m *= step
        m[zero] = 0.0
        np.copysign(m, x, out=m)
    return out.reshape(q.shape)


def dequantize_sparse(
    idx: np.ndarray, values: np.ndarray, shape: tuple, step: float, rounding: float = 0.5, bias: float = 0.5
) -> np.ndarray:
    """:func:`dequantize` (``low_plane = 0``) of the integer array ``shape`` that is zero but at the flat
    indices ``idx``, where it holds ``values`` (not zero): the same floats (zeros are +0.0, the others go
    through the same element-wise operations), without the integer array.

    Parameters
    ----------
    idx : (k,) int array, flat indices into ``shape``
    values : (k,) signed integer array, not zero
    shape : tuple
    step, rounding, bias : float

    Returns
    -------
    shape float64 array
    """
    out = np.zeros(shape, dtype=np.float64)
    if len(idx):
        out.reshape(-1)[idx] = dequantize(np.asarray(values), step, rounding, bias, 0)
    return out


def quantization_error2(c: np.ndarray, step: float, rounding: float = 0.5, bias: float = 0.5) -> float:
    """``sum((c - dequantize(quantize(c, step, rounding), step, rounding, bias)) ** 2)`` without the
    integer and dequantized arrays (fully decoded values: ``low_plane = 0``).

    Every element's error is computed with the same floating-point operations as the two functions
    (``|c| - (floor(|c| / step + r) - r + bias) * step``, 0 in the zero bin), so only the order of the
    final sum differs (block by block).

    Parameters
    ----------
    c : (...) float array
    step : float > 0
    rounding, bias : float

    Returns
    -------
    float
    """
    return quantization_error2_parts(c, step, rounding, bias)[0]


def quantization_error2_parts(c: np.ndarray, step: float, rounding: float = 0.5, bias: float = 0.5):
    """``(quantization_error2(c, ...), sum of c**2 over the values quantized to 0)``."""
    if not (np.isfinite(step) and step > 0):
        raise ParameterError(f"quantization step must be a positive number, got {step}")
    if not 0.0 <= rounding <= 0.5:
        raise ParameterError(f"rounding offset must be in [0, 0.5], got {rounding}")
    flat = np.asarray(c, dtype=np.float64).reshape(-1)
    n = min(BLOCK, flat.size)
    a_buf, m_buf = np.empty(n), np.empty(n)
    z_buf = np.empty(n, dtype=bool)
    half = float(bias)
    total = zero_energy = 0.0
    top = 0.0
    for s in range(0, flat.size, BLOCK):  # no BLAS (a threaded dot on small blocks is slow)
        x = flat[s : s + BLOCK]
        a, m, coded = a_buf[: x.size], m_buf[: x.size], z_buf[: x.size]
        np.abs(x, out=a)
        np.divide(a, step, out=m)
        m += rounding
        np.floor(m, out=m)  # the quantized magnitude
        top = max(top, float(m.max()))
        np.greater(m, 0.0, out=coded)
        m -= rounding
        m += half
        np.maximum(m, 0.0, out=m)
        m *= step
        np.multiply(m, coded, out=m)  # 0 in the zero bin (m >= 0: exactly what dequantize gives)
        a -= m
        np.multiply(a, a, out=a)
        block = float(a.sum())
        total += block
        np.multiply(a, coded, out=m)
        zero_energy += block - float(m.sum())  # the zero bin's error is its energy
    if top >= 2.0**52:
        raise ParameterError(
            f"quantization step {step} is too small for coefficients up to {np.abs(flat).max()}"
        )
    return total, zero_energy
