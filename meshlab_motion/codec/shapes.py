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
import scipy.fft

from .. import gft
from ..errors import ParameterError
from . import fragment_coder as fcm
from .bitplane import rdo_drop_ones
from .bitstream import WEIGHTS_ATOMS, WEIGHTS_DCT, WEIGHTS_SECOND_DIFFERENCES
from .entropy import write_uvarints
from .fragment_coder import (
    RDO_KAPPA,
    WEIGHT_LEAKAGE,
    FragmentContext,
    ShapeProducts,
    derived_context,
    encode_fragment,
    quantize_weights,
    weights_and_products,
    weights_of,
)
from .quantize import compact_integers, dequantize, quantize
from .rate import kg_ratio, lowest_grid_quality
from .records import atom_weights, encode_planes_block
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
#: How the fragments of a file with shapes code their weights (``bitstream.WEIGHTS_*``).
SHAPES_WEIGHTS = WEIGHTS_DCT
#: Also try the DCT rows of every frame as the shapes (``WEIGHTS_ATOMS``: no weights sent) where every
#: frame is sampled.
SHAPES_ATOMS = True
#: ... when their estimated bits are at most this many times the principal shapes' (``_atoms_may_pay``).
SHAPES_ATOMS_RATIO = 1.5
#: Resolution (in ``k``, octaves of the shapes' step) of the searches for the coarsest shapes that alone
#: meet a KG (:func:`coarsest_shapes`) and of the edge-length shapes' step (:func:`edge_length_shapes`):
#: where the fragments then code no residual the file's KG is the shapes', and the samples' KG moves by
#: 1 % for 1/128 in ``k``. With bisections to 8 / 2**10 (principal shapes), 8 / 2**7 (DCT rows) and
#: 4 / 2**8 (edge-length step) files landed up to 1.6 % under the target (cloth-flag, tuning set, KG
#: 0.1 %: 0.0984; the trotting creature of the tests at KG 0.5 %: 0.4950).
SHAPES_K_TOLERANCE = 1 / 1024
#: The shapes' last-plane choices (``bitplane.rdo_drop_ones``), slope in units of ``step_z**2`` per bit:
#: the fragments' ``RDO_KAPPA`` (a shape's error counts about ``F`` times, its step is about the
#: fragments' over ``sqrt(F)``: the same slope). Measured on cloth-flag (tuning set) at KG 0.5 / 0.2 %:
#: 0.1 -> 100,480 / 220,879 B, 0.2 -> 99,576 / 220,260, 0 -> 100,851 / 221,461.
SHAPES_RDO_KAPPA = RDO_KAPPA
#: After the steps, the number of shapes is priced: the first ``r / 2``, ``r / 4``, ... of the best
#: shapes (``r``: their last non-zero row) at the best step, at most this many halvings with ``r >=
#: SHAPES_MIN_RANK`` (0: every shape kept, as before), where that pilot codes a residual; fewer shapes
#: are kept when the pilot scores better than the best so far by more than ``SHAPES_RANK_MARGIN``
#: (softbody-cube, tuning set: -8.1 / -16.3 / -6.2 % at KG 0.5 / 0.2 / 0.1 %; the margin because one
#: fragment's score is a noisy estimate of the file's: humanoid-actions:200, KG 0.5 %, 10 shapes of 20
#: scored 0.6 % better on the pilot and made the file 6 % larger).
SHAPES_RANK_TRIALS = 6
SHAPES_MIN_RANK = 1
SHAPES_RANK_MARGIN = 0.03
#: Quantized shapes a choice keeps at once (the samples' KG, the pilot's and the section ask for one in turn;
#: each holds (r, N, 3) integers and (r, D) floats: 268 MB + 536 MB at 221 shapes of 50k vertices).
QUANTIZED_KEPT = 3


@dataclass(frozen=True, eq=False)
class Shapes:
    """The shapes chosen: the SHAPES ``section``, their integers ``Q (r, N, 3)``, their ``step``, how
    the fragments' weights on them are coded (``bitstream.WEIGHTS_*``; ``Q`` as compact as its values
    allow, ``quantize.compact_integers``) and the shapes ``Z (r, N, 3)``
    the integers quantize (the principal shapes, or the DCT rows for ``WEIGHTS_ATOMS``; what
    :func:`edge_length_shapes` codes again)."""

    section: bytes
    Q: np.ndarray
    step: float
    coding: int = SHAPES_WEIGHTS
    Z: np.ndarray | None = None


def sample_shapes(samples: np.ndarray, bases: list, r: int) -> tuple[np.ndarray, np.ndarray]:
    """The top ``r`` principal shapes ``(r, N, 3)`` of sampled frames ``(m, N, 3)`` in the GFT domain,
    RMS-scaled (``sigma_j v_j / sqrt(m)``: a frame is about ``sum_j w_j Z_j`` with weights of order 1),
    the largest entry of every shape positive; and the samples' GFT coefficients ``(m, N, 3)``."""
    C = forward_spatial(samples, bases)
    m = C.shape[0]
    M = C.reshape(m, -1)
    # sigma_j v_j = u_j^T M with u_j the eigenvectors of the (m, m) Gram matrix: m^2 D work, not an
    # SVD's (the shapes are quantized and sent: the encoder may compute them any deterministic way)
    with gft.single_thread():
        w, U = np.linalg.eigh(M @ M.T)
        r = min(int(r), m)
        S = (U[:, np.argsort(-w, kind="stable")[:r]].T @ M) / np.sqrt(m)  # (r, D)
    j = np.argmax(np.abs(S), axis=1)
    sign = np.where(S[np.arange(r), j] < 0, -1.0, 1.0)
    return (sign[:, None] * S).reshape(r, *C.shape[1:]), C


def quantize_shapes(
    Z: np.ndarray, bases: list, step_z: float, rounding: float, bias: float, layout=None
) -> np.ndarray:
    """The integers ``Q (r, N, 3)`` the SHAPES section codes for shapes ``Z (r, N, 3)`` at ``step_z``:
    the plain quantizer, then the last plane's rate-distortion choices (``bitplane.rdo_drop_ones`` at
    ``SHAPES_RDO_KAPPA``, the bit-plane layout of ``r`` rows)."""
    Q = quantize(Z, step_z, rounding)
    kappa = SHAPES_RDO_KAPPA
    if kappa > 0:
        layout = layout_of(bases, Z.shape[0]) if layout is None else layout
        Q = rdo_drop_ones(Z, Q, step_z, layout, rounding, bias, kappa, copy=False)[0]
    return Q


def shapes_section(
    Z: np.ndarray, bases: list, step_z: float, rounding: float, bias: float, Q=None, layout=None
):
    """The SHAPES section of shapes ``Z (r, N, 3)`` quantized with ``step_z``: ``varint r``, ``f64``
    step, ``u16`` rounding and bias (x 2^16), ``u8`` planes, then a bit-plane block (as a fragment's).
    ``Q``: :func:`quantize_shapes` of the same arguments, if already computed; ``layout``:
    ``transform.layout_of(bases, r)``, if already made (the same for every step).

    Returns ``(section bytes, Q (r, N, 3))``, ``Q`` as :func:`quantize.compact_integers` keeps it
    (int16 or int32 as the values allow: the shapes' integers are held through the pilot trials, in
    the file's context and by every worker).
    """
    r = Z.shape[0]
    layout = layout_of(bases, r) if layout is None else layout
    if Q is None:
        Q = quantize_shapes(Z, bases, step_z, rounding, bias, layout)
    Q = compact_integers(Q)  # the coder's |Q| as compact (no copy when it is already)
    P, index, chunks = encode_planes_block(Q, layout)
    head = write_uvarints([r]) + struct.pack(
        "<dHHB", step_z, int(round(rounding * 65536)), int(round(bias * 65536)), P
    )
    return head + index + chunks, Q


def atom_shapes(Cs: np.ndarray, r: int) -> np.ndarray:
    """The first ``r`` rows ``(r, N, 3)`` of the orthonormal DCT-II along time of every frame's GFT
    coefficients ``Cs (F, N, 3)``, over ``sqrt(F)``: the shapes whose weights are the DCT atoms
    (``records.atom_weights``, RMS 1 as the principal shapes' weights; ``WEIGHTS_ATOMS``)."""
    F = Cs.shape[0]
    r = min(int(r), F)
    return scipy.fft.dct(Cs, type=2, norm="ortho", axis=0, workers=1)[:r] / np.sqrt(F)


@dataclass(eq=False)
class QuantizedShapes:
    """Shapes as a decoder rebuilds them at one step, with what :func:`samples_kg` derives from them
    once: the integers ``Q (r, N, 3)`` (:func:`quantize_shapes`, or the plain quantizer), the
    dequantized shapes ``Zq (r, D)`` and their Gram matrix ``G`` (``Zq @ Zq.T``, formed on first use).
    One per step and shapes in a choice (:func:`choose_shapes`): the samples' and the pilot's KG and the
    section share it."""

    Q: np.ndarray
    Zq: np.ndarray
    G: np.ndarray | None = None


def quantized_shapes(
    Z: np.ndarray, bases, step_z: float, rounding: float, bias: float, rdo: bool = True, layout=None
) -> QuantizedShapes:
    """:class:`QuantizedShapes` of shapes ``Z (r, N, 3)`` at ``step_z`` (``rdo``: the SHAPES section's
    last-plane choices, :func:`quantize_shapes` with ``layout``; else the plain quantizer)."""
    Qz = quantize_shapes(Z, bases, step_z, rounding, bias, layout) if rdo else quantize(Z, step_z, rounding)
    Qz = compact_integers(Qz)  # int16/int32: these are held through a choice's trials
    return QuantizedShapes(Qz, dequantize(Qz, step_z, rounding, bias, 0).reshape(Z.shape[0], -1))


def samples_kg(
    Cs: np.ndarray, den: float, Z: np.ndarray, bases, step_z: float, rounding, bias, leakage=WEIGHT_LEAKAGE,
    coding: int = WEIGHTS_SECOND_DIFFERENCES, run: int = 64, first: int = 0, n_frames: int = 0,
    rdo: bool = True, quantized: QuantizedShapes | None = None,
) -> float:
    """KG (percent) of the sampled frames -- their GFT coefficients ``Cs (m, N, 3)``, KG denominator
    ``den`` -- rebuilt from the shapes ``Z (r, N, 3)`` quantized with ``step_z`` alone (their quantized
    least-squares weights at ``leakage`` in the weights ``coding``, runs of ``run`` samples taken as a
    fragment's frames; no residual): what the shapes leave to the fragments. ``WEIGHTS_ATOMS``: the
    weights are the atoms at frames ``first .. first + m - 1`` of ``n_frames``, not fitted (for every
    frame, ``Z`` must be ``atom_shapes(Cs, r)``). ``rdo=False``: the plain quantizer (not the SHAPES
    section's last-plane choices: a little less error, a quarter of the time). ``quantized``:
    :func:`quantized_shapes` of the same shapes, step and ``rdo`` (computed here if not given; its Gram
    matrix is kept in it)."""
    m, r = Cs.shape[0], Z.shape[0]
    if quantized is None:
        quantized = quantized_shapes(Z, bases, step_z, rounding, bias, rdo)
    Zq = quantized.Zq
    C = Cs.reshape(m, -1)
    with gft.single_thread():
        if coding == WEIGHTS_ATOMS and first == 0 and m == n_frames:
            # every frame, Z = atom_shapes(Cs): the atoms are orthogonal (W^T W = F I, W^T C = F Z), so
            # |C - W Zq|^2 = |C|^2 - F |Z|^2 + F |Z - Zq|^2 -- r D work, not r m D
            Zf = Z.reshape(r, -1)
            e2 = float(np.einsum("ij,ij->", C, C)) - m * float(np.einsum("ij,ij->", Zf, Zf))
            e2 += m * float(np.einsum("ij,ij->", Zf - Zq, Zf - Zq))
            return 100.0 * float(np.sqrt(max(e2, 0.0) / den)) if den > 0 else 0.0
        if coding == WEIGHTS_ATOMS:
            W = atom_weights(first, m, n_frames, r)
            return _kg_of(C, W, Zq, den)
        A, products = weights_and_products(Zq, C, quantized.G)
        quantized.G = products.G
        W = np.empty_like(A)
        step = m if coding != WEIGHTS_DCT else max(int(run), 1)
        for a in range(0, m, step):
            w, e = quantize_weights(A[a : a + step], Zq, step_z, leakage, coding)
            W[a : a + step] = weights_of(w, e, coding)
        return _kg_of(C, W, Zq, den, products)


def _kg_of(
    C: np.ndarray, W: np.ndarray, Zq: np.ndarray, den: float, products: ShapeProducts | None = None
) -> float:
    """KG (percent) of rows ``C (m, D)`` rebuilt as ``W (m, r) @ Zq (r, D)``, KG denominator ``den``.
    ``products``: those the weights were solved with (``fragment_coder.weights_and_products``): used
    where they are exactly the products formed here (the same arrays, so the same bits)."""
    # |C - W Zq|^2 from the Gram matrices (r^2 m work, not m r D): the residual is never formed
    live = np.flatnonzero(np.abs(W).max(axis=0) > 0)
    Zl = Zq if live.size == Zq.shape[0] else Zq[live]  # no copy of (r, D) when every shape is used
    Wl = W[:, live]
    if products is not None and products.ZC is not None and np.array_equal(live, products.live):
        ZC = products.ZC  # Zq[live] @ C.T
    else:
        ZC = Zl @ C.T
    if products is not None and live.size == Zq.shape[0]:
        ZZ = products.G  # every shape live: Zq @ Zq.T
    else:
        ZZ = Zl @ Zl.T
    e2 = float(np.einsum("ij,ij->", C, C)) - 2.0 * float(np.einsum("ij,ji->", Wl, ZC))
    e2 += float(np.einsum("ij,ij->", Wl.T @ Wl, ZZ))
    return 100.0 * float(np.sqrt(max(e2, 0.0) / den)) if den > 0 else 0.0


def coarsest_shapes(samples_kg_at, goal: float, start: float = 4.0, tol: float = SHAPES_K_TOLERANCE) -> float:
    """The smallest ``k`` (to ``tol``, in ``SHAPES_K_RANGE``) with ``samples_kg_at(k) <= goal`` (KG falls
    as ``k`` grows; the end of the range if none): ``rate.lowest_quality``'s secant search, ended on
    the grid of ``tol`` (:func:`rate.lowest_grid_quality`), from ``start`` on the log of the squared
    KG over the goal's (about ``-2 ln 2`` per unit of ``k``, as the
    fragments' error per unit of quality)."""
    lo, hi = SHAPES_K_RANGE

    def g(k):
        return 2.0 * kg_ratio(samples_kg_at(k), goal) if goal > 0 else np.inf

    k = lowest_grid_quality(g, float(np.clip(start, lo, hi)), tol, [], lo=lo, hi=hi)
    return hi if k is None else float(k)


def choose_shapes(
    ctx: FragmentContext, Z, sampled, pilot, n_fragments: int, n_frames: int, log: dict, extra=()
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
    extra : list of pilots
        Also coded without shapes (``plan.typical_fragment``), the score without shapes their mean with
        the pilot's: the middle fragment alone may be much cheaper than the file's average
        (humanoid-actions, tuning set, KG 0.1 %: shapes refused on it, the file 62 % larger than one
        block).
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
    for job_x, frames_x, removed_x in extra:
        rec_x, rep_x = encode_fragment(
            derived_context(ctx, klt_search=False), job_x, frames_x, removed_x, verify=False
        )
        score_x = ctx.rate.pilot_score(rep_x, 0, n_fragments)
        tried[0].setdefault("also", []).append(
            {"fragment": int(job_x.index), "pilot_bytes": len(rec_x), "score": score_x}
        )
        score0 = (score0 + score_x) / 2.0
    tried[0]["score"] = score0
    best: list = [score0, None, None]  # score, Shapes, their k
    scores: dict = {}

    Cs, den_s = sampled
    e0 = ctx.rate.shapes_goal_kg(rep["kg"])
    Cp = forward_spatial(frames, bases0)
    den_p = float(((frames - frames.mean(axis=1, keepdims=True)) ** 2).sum())

    memo: dict = {}  # (k, samples or pilot, coding) -> KG: the bisections and the trials share points
    quantized: dict = {}  # (k, coding, rdo, r) -> QuantizedShapes: the samples', the pilot's KG, the section
    # the DCT rows of every frame (WEIGHTS_ATOMS) when every frame is sampled
    shapes_of = {SHAPES_WEIGHTS: Z}
    if SHAPES_ATOMS and Cs.shape[0] == n_frames and n_frames > frames.shape[0]:
        shapes_of[WEIGHTS_ATOMS] = atom_shapes(Cs, Z.shape[0])
    layouts: dict = {}  # (coding, r) -> the bit-plane layout of those shapes, the same at every step

    def layout_at(coding: int, r: int = 0):
        if (coding, r) not in layouts:
            layouts[coding, r] = layout_of(bases0, shapes_of[coding][: r or None].shape[0])
        return layouts[coding, r]

    def shapes_at(k: float, coding: int, rdo: bool = True, r: int = 0) -> QuantizedShapes:
        key = (k, coding, rdo, r)
        if key not in quantized:
            step_z = rep["step"] * 2.0**-k
            quantized[key] = quantized_shapes(
                shapes_of[coding][: r or None], bases0, step_z, ctx.rounding, ctx.bias, rdo,
                layout_at(coding, r),
            )
            while len(quantized) > QUANTIZED_KEPT:  # (r, N, 3) integers and (r, D) floats each: few kept
                quantized.pop(next(iter(quantized)))
        return quantized[key]

    def kg_at(
        k: float, pilot_frames: bool = False, coding: int = SHAPES_WEIGHTS, rdo: bool = True, r: int = 0
    ) -> float:
        if (k, pilot_frames, coding, rdo, r) not in memo:
            C, den = (Cp, den_p) if pilot_frames else (Cs, den_s)
            step_z = rep["step"] * 2.0**-k
            memo[k, pilot_frames, coding, rdo, r] = samples_kg(
                C, den, shapes_of[coding][: r or None], bases0, step_z, ctx.rounding, ctx.bias,
                ctx.weight_leakage, coding, frames.shape[0], job.start if pilot_frames else 0, n_frames, rdo,
                shapes_at(k, coding, rdo, r),
            )
        return memo[k, pilot_frames, coding, rdo, r]

    def trial(k: float, coding: int = SHAPES_WEIGHTS, r: int = 0) -> None:
        """The pilot with shapes ``shapes_of[coding]`` (their first ``r``; 0: all) at ``k``."""
        if (k, coding, r) in scores or not 0.0 <= k <= 2 * SHAPES_K_RANGE[1]:
            return
        step_z = rep["step"] * 2.0**-k
        Zc = shapes_of[coding][: r or None]
        # the shapes alone: samples, pilot
        kg_s, kg_p = kg_at(k, False, coding, r=r), kg_at(k, True, coding, r=r)
        section, Q = shapes_section(
            Zc, bases0, step_z, ctx.rounding, ctx.bias, shapes_at(k, coding, True, r).Q, layout_at(coding, r)
        )
        counts = (n_fragments, n_frames)
        rate = ctx.rate.for_pilot(kg_p / kg_s if kg_s > 0 and kg_p > 0 else 1.0)
        n_tried = len(tried)
        scores[k, coding, r] = score = _pilot_with(
            ctx, rate, pilot, Q, step_z, len(section), counts, tried, k, coding
        )
        if r and len(tried) > n_tried:  # (a pilot the rate leaves no room for is not listed)
            tried[-1]["rank"] = r
        if score < (1.0 - (SHAPES_RANK_MARGIN if r else 0.0)) * best[0]:
            best[:] = [score, Shapes(section, Q, step_z, coding, Zc), k]

    k_s = coarsest_shapes(kg_at, e0)
    trial(k_s)
    trial(coarsest_shapes(kg_at, SHAPES_KG_MARGIN * e0, start=k_s))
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
    if WEIGHTS_ATOMS in shapes_of and _atoms_may_pay(shapes_of, rep["step"], k_s, k0, ctx.rounding):
        # the DCT rows: what one block codes, at the slope of the fragments' step (k0) and the coarsest
        # that alone meet the target when that is coarser (cloth-flag, tuning set, KG 0.2: k0 alone
        # left the file at KG 0.193, 2.8 % larger)
        k_a = coarsest_shapes(lambda k: kg_at(k, False, WEIGHTS_ATOMS), e0, start=k0)
        trial(min(round(8 * k0) / 8, k_a), WEIGHTS_ATOMS)
    residual = best[1] is not None and any(
        t.get("pilot_coefficients") for t in tried if t["score"] == best[0] and t["k"] == best[2]
    )
    if SHAPES_RANK_TRIALS and residual:
        # the number of shapes priced too: the first r / 2, r / 4, ... of the best shapes at their
        # step (the shapes' weights and the rows the fragments' residual no longer needs may cost
        # more than the error they remove, where the fragments code a residual; where the pilot codes
        # none, the shapes and weights hold the whole file and fewer would only add one: not tried)
        chosen, k_best = best[1], best[2]
        rows = np.flatnonzero(np.abs(chosen.Q).reshape(chosen.Q.shape[0], -1).max(axis=1) > 0)
        r = int(rows[-1]) + 1 if rows.size else 0
        for _ in range(SHAPES_RANK_TRIALS):
            r //= 2
            if r < SHAPES_MIN_RANK:
                break
            trial(k_best, chosen.coding, r)
    log["shapes"] = {"pilot_step": rep["step"], "k_samples": k_s, "tried": tried}
    return best[1]


def _bits_estimate(Z: np.ndarray, step_z: float, rounding: float) -> float:
    """About the bits of shapes ``Z`` quantized with ``step_z``: ``log2 |q| + 2`` per significant
    integer (its planes, significance and sign), what :func:`_atoms_may_pay` compares."""
    q = np.abs(quantize(Z, step_z, rounding))
    q = q[q > 0]
    return float(np.log2(q).sum() + 2.0 * q.size)


def _atoms_may_pay(shapes_of: dict, step: float, k_s: float, k0: float, rounding: float) -> bool:
    """Whether the DCT rows (quantized at the equal-slope ``k0``) may cost less than the principal
    shapes (at ``k_s``, the coarsest that alone rebuild the samples): their estimated bits at most
    ``SHAPES_ATOMS_RATIO`` times the principal shapes' (which also send weights). Low-rank motion
    (robot-arm, tuning set: 3.2 times the bytes) skips the trial and its time."""
    pca = _bits_estimate(shapes_of[SHAPES_WEIGHTS], step * 2.0**-k_s, rounding)
    atoms = _bits_estimate(shapes_of[WEIGHTS_ATOMS], step * 2.0**-k0, rounding)
    return atoms <= SHAPES_ATOMS_RATIO * pca


def _pilot_with(ctx, rate, pilot, Q, step_z: float, shapes_bytes: int, counts: tuple, tried, k,
                coding: int = SHAPES_WEIGHTS) -> float:
    """The pilot's score coded at ``rate`` (``FragmentRate.for_pilot``) with the shapes ``Q`` (step
    ``step_z``, a section of ``shapes_bytes``; ``counts``: the file's fragments and frames); inf when
    the rate leaves it no room. The trial is appended to ``tried``."""
    job, frames, removed = pilot
    n_fragments, n_frames = counts
    rate = rate.with_shapes(shapes_bytes, n_frames)
    if rate is None:
        return np.inf
    c = derived_context(
        ctx, klt_search=False, shapes_q=Q, shapes_step=step_z, rate=rate, weights_coding=coding
    )
    try:
        rec, rep = encode_fragment(c, job, frames, removed, verify=False)
    except ParameterError:  # the budget left cannot hold the pilot
        return np.inf
    finally:  # the trial's dequantized shapes ((r, N, 3) float64) are of no use to the next trial
        c.memory().states.pop(c.token, None)
    if not rate.leaves_room(len(rec) - rep["sizes"]["coefficients"], frames.shape[0]):
        return np.inf  # side information would leave too little for the other fragments
    score = rate.pilot_score(rep, shapes_bytes, n_fragments)
    tried.append({"k": k, "coding": coding, "shapes_bytes": shapes_bytes, "pilot_bytes": len(rec),
                  "pilot_coefficients": rep["sizes"]["coefficients"], "pilot_kg": rep["kg"],
                  "pilot_step": rep["step"], "score": score})
    return score


#: The Laplacians of shape 0 whose bases :func:`edge_length_shapes` tries for shapes 1.. (the smaller
#: section kept; ``"cotangent"``: format version 5's ``FLAG_SHAPES_COTANGENT``). Offline on the shapes
#: of the tuning set's files (KG 0.5 %, shapes 1.. at equal squared error, against the combinatorial
#: bases): humanoid-actions -44.5 % (edge length) / -55.0 % (cotangent), quadruped-actions -10.1 /
#: -13.6 %, robot-arm +6.8 / -21.2 %, cloth-flag (a regular grid) +29 / +70 % (neither kept).
SHAPES_LAPLACIANS = ("edge-length", "cotangent")


def edge_length_shapes(ctx: FragmentContext, bases: list, chosen: Shapes, log: dict):
    """The chosen shapes with shapes 1.. in the geometric bases of shape 0 (format version 4,
    ``FLAG_SHAPES_EDGE_LENGTH``; ``gft.geometric_bases`` of shape 0, every plane: the section is always
    decoded whole) of each Laplacian of ``SHAPES_LAPLACIANS`` (version 5's ``FLAG_SHAPES_COTANGENT``
    for the cotangent one): shape 0 as chosen, shapes 1.. (``chosen.Z``: the principal shapes or, for
    ``WEIGHTS_ATOMS``, the DCT rows) at the coarsest step ``step1`` (to ``SHAPES_K_TOLERANCE`` octave,
    1/4 to 4 x the step) whose squared error, with the last plane's rate-distortion choices
    (:func:`quantize_shapes`), is at most that of the combinatorial shapes 1.. chosen -- the shapes'
    error the pilot trials measured: ``(Shapes, low_plane, step1, laplacian)`` of the smallest section
    when it is smaller than the combinatorial one by more than ``GEOMETRY_MARGIN``, else None. The
    section: as :func:`shapes_section`'s with ``u8 low_plane`` and ``f64 step1`` after the plane count.
    Not tried above ``GEOMETRY_MAX_WORK`` (the decoder builds the bases once per file)."""
    Z = chosen.Z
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

    def err2(Y, Q, s):
        E = Y - dequantize(Q, s, rnd, bias, 0)
        return float(np.einsum("ijk,ijk->", E, E))

    layout1 = layout_of(bases, r - 1)  # shapes 1.., every step of the search
    goal = err2(Z[1:], chosen.Q[1:], step)  # the combinatorial shapes 1.. as the section codes them
    sizes = {"combinatorial": len(chosen.section)}
    best = None
    for laplacian in SHAPES_LAPLACIANS:
        G = ctx.memory().cache.geometric_bases(ctx.faces, bases, positions, laplacian)
        Zg = to_geometric(Z[1:].copy(), bases, change_of_basis(bases, G))

        def coded(s, Zg=Zg):
            return quantize_shapes(Zg, bases, s, rnd, bias, layout1)

        def g(q, Zg=Zg, coded=coded):  # q = -log2(step1 / step), in [-2, 2]: the coarsest within the goal
            s1 = step * 2.0**-q
            return kg_ratio(err2(Zg, coded(s1), s1), goal) if goal > 0 else np.inf

        q = lowest_grid_quality(g, 0.0, SHAPES_K_TOLERANCE, [], lo=-2.0, hi=2.0)
        if q is None:
            continue
        lo = -q
        step1 = step * 2.0**lo
        Q = compact_integers(np.concatenate([Q0[None], coded(step1)]))
        P, index, chunks = encode_planes_block(Q, layout_of(bases, r))
        fields = (step, int(round(rnd * 65536)), int(round(bias * 65536)), P, low, step1)
        head = write_uvarints([r]) + struct.pack("<dHHBBd", *fields)
        section = head + index + chunks
        sizes[laplacian] = len(section)
        if best is None or len(section) < len(best[0].section):
            best = (Shapes(section, Q, step, chosen.coding, Z), low, step1, laplacian, lo)
    if best is None:
        return None
    log["shapes_geometry"] = {
        "bytes": sizes, "laplacian": best[3], "low_plane": low, "step1_octaves": best[4],
    }
    if len(best[0].section) >= (1.0 - fcm.GEOMETRY_MARGIN) * len(chosen.section):
        return None
    return best[:4]


__all__ = [
    "SHAPES_KG_MARGIN", "Shapes", "choose_shapes", "edge_length_shapes", "sample_shapes", "samples_kg",
    "shapes_section",
]
