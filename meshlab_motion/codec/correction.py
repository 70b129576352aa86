"""Per-frame corrections (format version 5, header flag ``FLAG_FRAME_CORRECTIONS``).

Under a per-frame KG bound (``EncodeOptions.max_frame_kg``), a frame whose decoded error is still over
its bound once the fragment is coded gets a *correction*: its residual ``X_f - X̂_f`` (cleaned vertices,
``(N, 3)``) in the GFT bases of the fragment's segmentation (combinatorial: the decoder has them),
quantized with the coarsest step that brings the frame within its bound and bit-plane coded as one row
of the fragment's layout. The corrections of a fragment are one block at the end of its record
(``docs/bitstream.md`` "Version 5: per-frame corrections"), so a fragment still decodes alone and a
``frames=`` selection applies the corrections of the frames it holds.

Block (inside the record's length-prefixed blob; empty: no frame corrected)::

    varint n                  corrected frames (>= 1)
    n x:  varint gap          local frame index: first = gap, then previous + 1 + gap
          varint P            bit-planes of the correction
          f64 step            its quantization step (the record's rounding and bias)
          planes index        as a fragment's (records.encode_planes_block), P chunk lengths
          chunks              the P chunks, top plane first

Encoder and decoder both use this module (the encoder decodes its corrections with the same code).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..errors import BitstreamError
from . import bitplane
from .bitstream import MAX_PLANES
from .entropy import read_uvarints, write_uvarints
from .quantize import dequantize, quantize
from .records import encode_planes_block, read_planes_index, split_chunks
from .transform import forward_spatial, inverse_spatial, layout_of

_STEP = struct.Struct("<d")
#: A correction's step is the coarsest (to ``2**-STEP_RESOLUTION`` in log2) that brings its frame within
#: this fraction of its budget of squared error (the check decode then never refines for float rounding).
CORRECTION_GOAL = 0.98
STEP_RESOLUTION = 6  # bisections of the log2 step after bracketing (1/64 of an octave)


@dataclass(frozen=True)
class Correction:
    """One frame's correction as read: local ``frame``, ``step``, planes ``P`` and the integers ``Q``
    ``(1, N, 3)`` known down to plane ``low``."""

    frame: int
    step: float
    n_planes: int
    Q: np.ndarray
    low: int


def _coded_error2(C: np.ndarray, R: np.ndarray, step: float, rounding: float, bias: float, bases, w):
    """Squared error (vertex weights ``w (N,)``) of residual ``R (N, 3)`` after its coefficients ``C``
    are quantized at ``step``: ``(err2, Q (1, N, 3))``."""
    Q = quantize(C[None], step, rounding)
    D = R - inverse_spatial(dequantize(Q, step, rounding, bias, 0), bases, R.shape[0])[0]
    return float(np.einsum("nk,nk->n", D, D) @ w), Q


def correction_step(R: np.ndarray, bases, budget2: float, rounding: float, bias: float, w):
    """The coarsest step (bisection in log2 step) whose quantized correction of residual ``R (N, 3)``
    leaves a squared error within ``CORRECTION_GOAL * budget2``: ``(step, Q (1, N, 3), err2)``; None if
    even a step 2**-40 of the residual's size does not (a frame that cannot be corrected)."""
    C = forward_spatial(R[None], bases)[0]
    goal = CORRECTION_GOAL * budget2
    top = float(np.abs(C).max())
    if top <= 0:
        return None
    hi = np.log2(top) + 1.0  # every value in the zero bin: not ok
    lo = hi - 4.0
    found = None
    while lo > hi - 44.0:
        e2, Q = _coded_error2(C, R, 2.0**lo, rounding, bias, bases, w)
        if e2 <= goal:
            found = (lo, Q, e2)
            break
        hi, lo = lo, lo - 4.0
    if found is None:
        return None
    for _ in range(2 + STEP_RESOLUTION):
        mid = 0.5 * (lo + hi)
        e2, Q = _coded_error2(C, R, 2.0**mid, rounding, bias, bases, w)
        if e2 <= goal:
            lo, found = mid, (mid, Q, e2)
        else:
            hi = mid
    return 2.0 ** found[0], found[1], found[2]


def encode_corrections(entries: list[tuple[int, float, np.ndarray]], bases) -> bytes:
    """The block of ``[(local frame, step, Q (1, N, 3) int64)]`` (increasing frames; b"" for none)."""
    if not entries:
        return b""
    out = [write_uvarints([len(entries)])]
    prev = -1
    layout = layout_of(bases, 1)
    for f, step, Q in entries:
        P, index, chunks = encode_planes_block(Q, layout)
        out += [write_uvarints([f - prev - 1, P]), _STEP.pack(float(step)), index, chunks]
        prev = f
    return b"".join(out)


def frame_corrections(X, Xhat, over, budgets2, bases, rounding: float, bias: float, w):
    """Corrections of frames ``over`` (local indices, increasing) of decoded frames ``Xhat (T, N, 3)``
    against ``X``, each within its budget ``budgets2[f]`` of squared error (vertex weights ``w``).

    Returns ``(block bytes, Xcorrected (T, N, 3), steps {frame: step})``; a frame that cannot be corrected
    is left out (the caller's check then refines the fragment)."""
    entries = []
    Xc = np.array(Xhat, dtype=np.float64, copy=True)
    for f in (int(v) for v in over):
        found = correction_step(X[f] - Xhat[f], bases, float(budgets2[f]), rounding, bias, w)
        if found is None:
            continue
        step, Q, _ = found
        entries.append((f, step, Q))
    block = encode_corrections(entries, bases)
    for c in read_corrections(block, X.shape[0], bases, "correction"):  # as the decoder rebuilds them
        Xc[c.frame] += correction_positions(c, bases, X.shape[1], rounding, bias)
    return block, Xc, {f: s for f, s, _ in entries}


def read_corrections(block: bytes, n_frames: int, bases, what: str) -> list[Correction]:
    """The corrections of a fragment of ``n_frames`` frames from its block (BitstreamError on a bad one)."""
    if not block:
        return []
    what = f"{what}: frame corrections"
    (n,), pos = read_uvarints(block, 1, 0, what=what)
    if not 1 <= n <= n_frames:
        raise BitstreamError(f"{what}: {n} corrected frames in a fragment of {n_frames}")
    layout = layout_of(bases, 1)
    out, prev = [], -1
    for _ in range(n):
        (gap, P), pos = read_uvarints(block, 2, pos, what=what)
        f = prev + 1 + int(gap)
        if f >= n_frames or not 1 <= P <= MAX_PLANES:
            raise BitstreamError(f"{what}: implausible entry (frame {f} of {n_frames}, {P} planes)")
        if pos + _STEP.size > len(block):
            raise BitstreamError(f"{what}: truncated step of frame {f}")
        (step,) = _STEP.unpack_from(block, pos)
        pos += _STEP.size
        if not 0 < step < float("inf"):
            raise BitstreamError(f"{what}: quantization step {step} of frame {f}")
        levels, lengths, crcs, pos = read_planes_index(block, pos, P, f"{what} (frame {f})")
        n_chunks = int(lengths.sum())
        if pos + n_chunks > len(block):
            raise BitstreamError(
                f"{what}: chunks of frame {f} truncated ({len(block) - pos} of {n_chunks} bytes)"
            )
        chunks, _ = split_chunks(block[pos : pos + n_chunks], lengths, crcs, f"{what} (frame {f})")
        pos += n_chunks
        Qs, low = bitplane.decode_planes([layout], int(P), levels, [[c] for c in chunks])
        out.append(Correction(f, float(step), int(P), Qs[0], int(low[0])))
        prev = f
    if pos != len(block):
        raise BitstreamError(f"{what}: {len(block) - pos} trailing bytes")
    return out


def correction_positions(c: Correction, bases, n_vertices: int, rounding: float, bias: float) -> np.ndarray:
    """``(N, 3)`` what correction ``c`` adds to its frame."""
    return inverse_spatial(dequantize(c.Q, c.step, rounding, bias, c.low), bases, n_vertices)[0]


def apply_corrections(X: np.ndarray, corrections: list[Correction], bases, rounding: float, bias: float,
                      frames=None) -> np.ndarray:
    """Decoded frames ``X`` (all of the fragment's, or its local ``frames``) with their corrections added."""
    if not corrections:
        return X
    rows = {int(f): i for i, f in enumerate(range(X.shape[0]) if frames is None else frames)}
    X = np.array(X, dtype=np.float64, copy=True)
    for c in corrections:
        i = rows.get(c.frame)
        if i is not None:
            X[i] += correction_positions(c, bases, X.shape[1], rounding, bias)
    return X


__all__ = [
    "CORRECTION_GOAL",
    "Correction",
    "apply_corrections",
    "correction_positions",
    "correction_step",
    "encode_corrections",
    "frame_corrections",
    "read_corrections",
]
