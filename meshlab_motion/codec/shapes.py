"""Shared shapes: a few principal shapes of sampled frames, stored once, that every fragment builds on.

Independent fragments lose what one block shares across time: each would code the mesh's mean shape
and main modes again. The top ``r`` principal shapes of ``SAMPLE_FRAMES`` frames spread over the
sequence (GFT domain, :func:`sample_shapes`) are quantized and bit-plane coded once in the SHAPES
section (:func:`shapes_section`); every fragment then codes its weights on them and the residual.
Whether they pay off, and their precision, is measured (:func:`choose_shapes`, see ``docs/codec.md``):
the coarsest shapes that alone rebuild the samples at the target KG (and a finer one), kept if the
first fragment (the pilot) then scores better than without.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import ParameterError
from . import fragment_coder as fcm
from .bitstream import WEIGHTS_BANDED
from .entropy import write_uvarints
from .fragment_coder import (
    WEIGHT_LEAKAGE,
    FragmentContext,
    derived_context,
    encode_fragment,
    least_squares_weights,
    quantize_weights,
)
from .quantize import dequantize, quantize
from .records import encode_planes_block, weights_value
from .transform import (
    change_of_basis,
    forward_spatial,
    geometry_positions,
    layout_of,
    to_geometric,
)

#: Besides the shapes that alone rebuild the sampled frames at the target KG, finer ones (at this
#: fraction of it) are tried: when the target is met only just, many fragments code a plane of residual,
#: which costs more than finer shapes (measured on the tuning sequences).
SHAPES_KG_MARGIN = 0.95
#: Shapes steps tried are ``pilot step * 2**-k``, ``k`` in this range; the coarsest found to 8 / 2**10.
SHAPES_K_RANGE = (0.0, 8.0)
#: Besides, the steps of equal slope: ``pilot step * 2**-(log2(F) / 2 + d)``, ``d`` in these offsets
#: (see :func:`choose_shapes`), where the shapes alone cannot reach the target (high-rank motion).
SHAPES_SLOPE_OFFSETS = (0.0, 1.0)


@dataclass(frozen=True, eq=False)
class Shapes:
    """The shapes chosen: the SHAPES ``section``, their integers ``Q (r, N, 3)`` and their ``step``."""

    section: bytes
    Q: np.ndarray
    step: float


def sample_shapes(samples: np.ndarray, bases: list, r: int) -> tuple[np.ndarray, np.ndarray]:
    """The top ``r`` principal shapes ``(r, N, 3)`` of sampled frames ``(m, N, 3)`` in the GFT domain,
    RMS-scaled (``sigma_j v_j / sqrt(m)``: a frame is about ``sum_j w_j Z_j`` with weights of order 1),
    the largest entry of every shape positive; and the samples' GFT coefficients ``(m, N, 3)``."""
    C = forward_spatial(samples, bases)
    m = C.shape[0]
    M = C.reshape(m, -1)
    # sigma_j v_j = u_j^T M with u_j the eigenvectors of the (m, m) Gram matrix: m^2 D work, not an
    # SVD's (the shapes are quantized and sent: the encoder may compute them any deterministic way)
    with threadpool_limits(1):
        w, U = np.linalg.eigh(M @ M.T)
        r = min(int(r), m)
        S = (U[:, np.argsort(-w, kind="stable")[:r]].T @ M) / np.sqrt(m)  # (r, D)
    j = np.argmax(np.abs(S), axis=1)
    sign = np.where(S[np.arange(r), j] < 0, -1.0, 1.0)
    return (sign[:, None] * S).reshape(r, *C.shape[1:]), C


def shapes_section(Z: np.ndarray, bases: list, step_z: float, rounding: float, bias: float):
    """The SHAPES section of shapes ``Z (r, N, 3)`` quantized with ``step_z``: ``varint r``, ``f64``
    step, ``u16`` rounding and bias (x 2^16), ``u8`` planes, then a bit-plane block (as a fragment's).

    Returns ``(section bytes, Q (r, N, 3) int64)``.
    """
    r = Z.shape[0]
    Q = quantize(Z, step_z, rounding)
    P, index, chunks = encode_planes_block(Q, layout_of(bases, r))
    head = write_uvarints([r]) + struct.pack(
        "<dHHB", step_z, int(round(rounding * 65536)), int(round(bias * 65536)), P
    )
    return head + index + chunks, Q


def samples_kg(
    Cs: np.ndarray, den: float, Z: np.ndarray, bases, step_z: float, rounding, bias, leakage=WEIGHT_LEAKAGE
) -> float:
    """KG (percent) of the sampled frames -- their GFT coefficients ``Cs (m, N, 3)``, KG denominator
    ``den`` -- rebuilt from the shapes ``Z (r, N, 3)`` quantized with ``step_z`` alone (their quantized
    least-squares weights at ``leakage``, no residual): what the shapes leave to the fragments."""
    m, r = Cs.shape[0], Z.shape[0]
    Zq = dequantize(quantize(Z, step_z, rounding), step_z, rounding, bias, 0).reshape(r, -1)
    C = Cs.reshape(m, -1)
    with threadpool_limits(1):
        A = least_squares_weights(Zq, C)
        w, e = quantize_weights(A, Zq, step_z, leakage)
        W = weights_value(w, e)
        # |C - W Zq|^2 from the Gram matrices (r^2 m work, not m r D): the residual is never formed
        live = np.flatnonzero(np.abs(W).max(axis=0) > 0)
        Zl, Wl = Zq[live], W[:, live]
        e2 = float(np.einsum("ij,ij->", C, C)) - 2.0 * float(np.einsum("ij,ji->", Wl, Zl @ C.T))
        e2 += float(np.einsum("ij,ij->", Wl.T @ Wl, Zl @ Zl.T))
    return 100.0 * float(np.sqrt(max(e2, 0.0) / den)) if den > 0 else 0.0


def coarsest_shapes(samples_kg_at, goal: float) -> float:
    """The smallest ``k`` (to ``8 / 2**10``, in ``SHAPES_K_RANGE``) with ``samples_kg_at(k) <= goal``
    (KG falls as ``k`` grows): bisection."""
    lo, hi = SHAPES_K_RANGE
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        if samples_kg_at(mid) <= goal:
            hi = mid
        else:
            lo = mid
    return hi


def choose_shapes(
    ctx: FragmentContext, Z, sampled, pilot, n_fragments: int, n_frames: int, log: dict
) -> Shapes | None:
    """Shapes worth sharing and their quantization step (None: none is).

    Without shapes the first fragment (the pilot) takes step ``s0`` and KG ``e0`` (the target, for
    ``target_kg``). The shapes are quantized with ``s0 * 2**-k_s``, ``k_s`` the coarsest (to 1/128)
    whose shapes alone rebuild the *sampled frames* (spread over the whole sequence) with KG ``e0``:
    coarser shapes make every fragment code a residual, finer ones leave the fragments below the target
    (both measured on the tuning sequences); and at ``SHAPES_KG_MARGIN * e0``. They are kept if the
    pilot (coded without the KLT search, not decoded to check) then scores better than without
    (``ctx.rate.pilot_score``: bytes with the shapes' share for a step or KG target; its error with its
    budget reduced by the shapes' share for a byte budget).

    Parameters
    ----------
    ctx : FragmentContext
        The file's context, without shapes.
    Z : (r, N, 3) float array
        :func:`sample_shapes`.
    sampled : ((m, N, 3) float array, float)
        The samples' GFT coefficients and KG denominator.
    pilot : (Job, (T, N, 3) frames, (T, U, 3) removed positions)
    n_fragments, n_frames : int
        Of the file.
    log : dict
        Gets ``"shapes"``: the pilot's step, ``k_s`` and every trial.
    """
    job, frames, removed = pilot
    bases0 = ctx.memory().state(ctx).bases_of(0)
    rec, rep = encode_fragment(derived_context(ctx, klt_search=False), job, frames, removed, verify=False)
    score0 = ctx.rate.pilot_score(rep, 0, n_fragments)
    tried = [{"k": None, "shapes_bytes": 0, "pilot_bytes": len(rec), "pilot_kg": rep["kg"], "score": score0}]
    best: list = [score0, None]
    scores: dict = {}

    Cs, den_s = sampled
    e0 = ctx.rate.shapes_goal_kg(rep["kg"])
    Cp = forward_spatial(frames, bases0)
    den_p = float(((frames - frames.mean(axis=1, keepdims=True)) ** 2).sum())

    memo: dict = {}  # (k, samples or pilot) -> KG: the two bisections and the trials share points

    def kg_at(k: float, pilot_frames: bool = False) -> float:
        if (k, pilot_frames) not in memo:
            C, den = (Cp, den_p) if pilot_frames else (Cs, den_s)
            step_z = rep["step"] * 2.0**-k
            memo[k, pilot_frames] = samples_kg(
                C, den, Z, bases0, step_z, ctx.rounding, ctx.bias, ctx.weight_leakage
            )
        return memo[k, pilot_frames]

    def trial(k: float) -> None:
        if k in scores or not 0.0 <= k <= 2 * SHAPES_K_RANGE[1]:
            return
        step_z = rep["step"] * 2.0**-k
        section, Q = shapes_section(Z, bases0, step_z, ctx.rounding, ctx.bias)
        counts = (n_fragments, n_frames)
        kg_s, kg_p = kg_at(k), kg_at(k, True)  # the shapes alone: samples, pilot
        rate = ctx.rate.for_pilot(kg_p / kg_s if kg_s > 0 and kg_p > 0 else 1.0)
        scores[k] = score = _pilot_with(ctx, rate, pilot, Q, step_z, len(section), counts, tried, k)
        if score < best[0]:
            best[:] = [score, Shapes(section, Q, step_z)]

    k_s = coarsest_shapes(kg_at, e0)
    trial(k_s)
    trial(coarsest_shapes(kg_at, SHAPES_KG_MARGIN * e0))
    # equal slope: a shape's weights have an RMS of about 1 over the samples, so its quantization error
    # counts about F times in the file, and step_z = step / sqrt(F) gives its coefficients the slope of
    # the fragments' (the shapes then hold what one block's first temporal rows would). Only below k_s:
    # finer shapes than those that alone meet the target over the samples leave every fragment below it
    # (residuals all zero) -- bytes the rate control cannot take back.
    k0 = 0.5 * np.log2(max(n_frames, 1))
    for d in SHAPES_SLOPE_OFFSETS:
        k = round(8 * (k0 + d)) / 8
        if k < k_s:
            trial(k)
    log["shapes"] = {"pilot_step": rep["step"], "k_samples": k_s, "tried": tried}
    return best[1]


def _pilot_with(ctx, rate, pilot, Q, step_z: float, shapes_bytes: int, counts: tuple, tried, k) -> float:
    """The pilot's score coded at ``rate`` (``FragmentRate.for_pilot``) with the shapes ``Q`` (step
    ``step_z``, a section of ``shapes_bytes``; ``counts``: the file's fragments and frames); inf when
    the rate leaves it no room. The trial is appended to ``tried``."""
    job, frames, removed = pilot
    n_fragments, n_frames = counts
    rate = rate.with_shapes(shapes_bytes, n_frames)
    if rate is None:
        return np.inf
    c = derived_context(
        ctx, klt_search=False, shapes_q=Q, shapes_step=step_z, rate=rate, weights_coding=WEIGHTS_BANDED
    )
    try:
        rec, rep = encode_fragment(c, job, frames, removed, verify=False)
    except ParameterError:  # the budget left cannot hold the pilot
        return np.inf
    if not rate.leaves_room(len(rec) - rep["sizes"]["coefficients"], frames.shape[0]):
        return np.inf  # side information would leave too little for the other fragments
    score = rate.pilot_score(rep, shapes_bytes, n_fragments)
    tried.append({"k": k, "shapes_bytes": shapes_bytes, "pilot_bytes": len(rec), "pilot_kg": rep["kg"],
                  "pilot_step": rep["step"], "score": score})
    return score


def edge_length_shapes(ctx: FragmentContext, Z: np.ndarray, bases: list, chosen: Shapes, log: dict):
    """The chosen shapes with shapes 1.. in the edge-length bases of shape 0 (format version 4,
    ``FLAG_SHAPES_EDGE_LENGTH``; ``gft.geometric_bases`` of shape 0, every plane: the section is always
    decoded whole): shape 0 as chosen, shapes 1.. at the coarsest step ``step1``
    (to 1/64 octave, 1/4 to 4 x the step) whose squared error is at most the combinatorial shapes 1..'s
    -- the shapes' error the pilot trials measured: ``(Shapes, low_plane, step1)`` when the section is
    smaller by more than ``GEOMETRY_MARGIN``, else None. The section: as :func:`shapes_section`'s with
    ``u8 low_plane`` and ``f64 step1`` after the plane count. Not tried above ``GEOMETRY_MAX_WORK`` (the
    decoder builds the bases once per file)."""
    r, N = Z.shape[0], Z.shape[1]
    if r < 2 or float(sum(float(b.size) ** 3 for b in bases)) > fcm.GEOMETRY_MAX_WORK:
        return None
    step, rnd, bias = chosen.step, ctx.rounding, ctx.bias
    Q0 = chosen.Q[0]
    top = int(np.abs(Q0).max()).bit_length() - 1
    if top < 0:
        return None
    low = 0  # the section is always decoded whole: the bases of shape 0 at full precision
    positions = geometry_positions(Q0, step, rnd, bias, low, bases, N)
    G = ctx.memory().cache.geometric_bases(ctx.faces, bases, positions)
    Zg = Z[1:].copy()
    Zg = to_geometric(Zg, bases, change_of_basis(bases, G))

    def err2(Y, s):
        E = Y - dequantize(quantize(Y, s, rnd), s, rnd, bias, 0)
        return float(np.einsum("ijk,ijk->", E, E))

    goal = err2(Z[1:], step)
    lo, hi = -2.0, 2.0  # log2(step1 / step): the coarsest within the goal
    if err2(Zg, step * 2.0**lo) > goal:
        return None
    for _ in range(8):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if err2(Zg, step * 2.0**mid) <= goal else (lo, mid)
    step1 = step * 2.0**lo
    Q = np.concatenate([Q0[None], quantize(Zg, step1, rnd)])
    P, index, chunks = encode_planes_block(Q, layout_of(bases, r))
    fields = (step, int(round(rnd * 65536)), int(round(bias * 65536)), P, low, step1)
    head = write_uvarints([r]) + struct.pack("<dHHBBd", *fields)
    section = head + index + chunks
    log["shapes_geometry"] = {"bytes": {"combinatorial": len(chosen.section), "edge_length": len(section)},
                              "low_plane": low, "step1_octaves": lo}
    if len(section) >= (1.0 - fcm.GEOMETRY_MARGIN) * len(chosen.section):
        return None
    return Shapes(section, Q, step), low, step1


__all__ = [
    "SHAPES_KG_MARGIN", "Shapes", "choose_shapes", "edge_length_shapes", "sample_shapes", "samples_kg",
    "shapes_section",
]
