"""One fragment coded on its own: its transforms once, the rate control's evaluations, its record.

A fragment job receives a :class:`FragmentContext` (what every fragment of the file shares, picklable,
sent once per worker) and its frames. :class:`FragmentCoder` does the step-independent work once --
the GFT of the frames, the least-squares weights on the shared shapes, the temporal KLT, the KG
denominator, a column sample for error estimates -- and then answers the rate control
(``rate.py``): the error of a step (estimated or exact, in the transform domain), the size of a
record, the KLT columns to send. :func:`encode_fragment` picks the step (``ctx.rate.fragment_step``),
writes the record, decodes it as a reader will (``decode.decode_fragment``) to check it and report
its error.

What one encode call keeps between evaluations lives in the context's :class:`EncodeMemo` (never at
module level): the shared state per context, the duplicate rows, the last fragment's GFT
coefficients (the shapes' pilot is coded three or four times) and the first pass's coders for the
second (global rate control), within ``CODER_CACHE_BYTES``. A worker process gets the context without
it and builds its own.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.fft
import scipy.linalg

from .. import gft
from ..metrics import ErrorAccumulator
from ..sequence import restore_input_order
from . import bitplane
from .bitstream import (
    FRAGMENT_HEAD_SIZE,
    GEOMETRY_COMBINATORIAL,
    GEOMETRY_EDGE_LENGTH,
    TEMPORAL_DCT,
    TEMPORAL_KLT,
    WEIGHTS_ATOMS,
    WEIGHTS_DCT,
    WEIGHTS_SECOND_DIFFERENCES,
    FragmentHead,
    pack_fragment,
)
from .compensation import MotionModel, apply_motion, linear_motion
from .correction import frame_corrections
from .decode import decode_base, decode_fragment
from .entropy import write_blob, write_uvarints
from .quantize import dequantize, quantization_error2, quantization_error2_parts, quantize
from .rate import FragmentRate
from .records import (
    WEIGHTS_DCT_EXPONENT_STEPS,
    atom_weights,
    dct_weights_value,
    encode_planes_block,
    encode_temporal_block,
    encode_weights,
    weights_value,
)
from .shared import CodecCache, SharedState, dequantized_shapes, input_multiplicity
from .transform import (
    GEOMETRY_BLOCK,
    change_of_basis,
    forward_spatial,
    geometry_plane,
    geometry_positions,
    inverse_spatial,
    klt_basis,
    klt_bits,
    klt_quantize,
    layout_of,
    segments_to_geometric,
    to_geometric,
)

#: Leakage budgets tried besides ``transform.KLT_LEAKAGE`` once the KLT columns are chosen.
KLT_LEAKAGE_CHOICES = (0.3, 0.6)
#: Rate-distortion slope (squared error per bit, in units of step**2) of the encoder's choice to code
#: a magnitude 1 as 0 where its significance and sign cost more than the error it removes is worth
#: (``bitplane.rdo_drop_ones``; encoder only, every decoder reads the result); 0 turns it off. 0.2
#: measured best of 0.1 / 0.15 / 0.2 / 0.3 / 0.4 on the sample creature at KG 0.5 / 0.2 / 0.1 %.
RDO_KAPPA = 0.2
#: Rate searches estimate the error on about this many columns of a fragment's ``(T, 3N)`` coefficients
#: (every ``3N // SUBSAMPLE_COLUMNS``-th, all rows) before measuring it exactly at the end.
SUBSAMPLE_COLUMNS = 4096
#: Shape weights are quantized so that their error moves at most a fraction (the *leakage*) of the
#: shapes' quantization noise into a frame: this one by default (version 2's encoder), and
#: ``weight_leakage(F, N)`` where the shapes are chosen.
WEIGHT_LEAKAGE = 0.2
#: ``WEIGHTS_DCT``: the quantizer's rounding offset of the weights' DCT coefficients (``floor(|y| / step
#: + r)``: a deadzone; the decoder's reconstruction point is ``records.WEIGHTS_DCT_OFFSET``).
WEIGHTS_DCT_ROUNDING = 0.25
#: ``weight_leakage``: ``clip(2 F / (3 N), *WEIGHT_LEAKAGE_RANGE)``.
WEIGHT_LEAKAGE_RANGE = (0.02, 0.25)


def weight_leakage(n_frames: int, n_vertices: int) -> float:
    """The weights' leakage for a file of ``n_frames`` frames of ``n_vertices`` vertices.

    A finer weight costs about a bit per frame and shape; the shapes it spares a finer step cost about
    a bit per significant coefficient, up to ``3 N`` per shape: the balance is near ``F / (3 N)``. Measured
    (cow, F / 3N = 0.023: leakage 0.6 -> 309,462 B at KG 0.2, 0.2 -> 306,118, 0.05 -> 304,000, 0.0125 ->
    305,516; a 252-vertex test creature, F / 3N = 0.25: 0.2 within 2.2 % of one block, 0.05 7 %)."""
    lo, hi = WEIGHT_LEAKAGE_RANGE
    return float(np.clip(2.0 * n_frames / (3.0 * max(int(n_vertices), 1)), lo, hi))
#: Edge-length bases for a fragment's KLT rows after the first (format version 4,
#: ``GEOMETRY_EDGE_LENGTH``; ``gft.geometric_bases``): tried where the KLT columns are chosen, kept when
#: the record is smaller. They are built from row 0 known to the plane whose resolution is at most
#: ``GEOMETRY_PRECISION`` times its median edge length (``transform.geometry_plane``; progressive decoding
#: needs the planes down to it for the encoder's bases: 1/16 left the sample creature at KG 9 % for any
#: cut below 90 % of its bytes, 1/4 costs 0.4 % more bytes and keeps KG 1.0 % at 70 %, 1 costs 3.6 %
#: and keeps 2.9 % at 50 %), and not tried when
#: their eigendecompositions (sum of cubed segment sizes) exceed ``GEOMETRY_MAX_WORK``: encoder and
#: decoder build them for every such fragment (no store on disk: they depend on the coded shape).
GEOMETRY_PRECISION = 0.25
#: The two records are compared by bits plus squared error at this many ``step**2`` per bit (the two
#: bases quantize to different errors at one step); the ones' choice's slope (``RDO_KAPPA``).
GEOMETRY_SLOPE = 0.2
#: ... and the edge-length bases kept only when that cost is smaller by more than this fraction (their
#: row 0 stays at the step of the choice while the rate control moves on: quadruped-actions' first 64
#: frames (tuning set), 2 % smaller by the estimate, came out 0.7 % larger).
GEOMETRY_MARGIN = 0.03
GEOMETRY_MAX_WORK = 8e9
#: The global rate control's first pass keeps the fragments' coders (their transforms) for the second
#: while they hold at most this many bytes in all (the first fragments of a long sequence).
CODER_CACHE_BYTES = 256 << 20
#: ``FragmentCoder.quantize`` keeps its last results (the KLT and geometry choices, the rate searches
#: and the record ask for the same step again) while two of them hold at most ``QUANTIZED_BYTES``.
QUANTIZED_KEPT = 3
#: ... and its bit-plane layouts of the last row counts (the quantizer's, the record's, the estimates').
LAYOUTS_KEPT = 4
QUANTIZED_BYTES = 96 << 20
#: ``FragmentCoder.record`` and ``frame_error2`` keep their last results by the quantization's key and
#: step (the per-frame bound's choices code and measure the step chosen again; a record with frame
#: corrections costs a decode).
RECORDS_KEPT = 2
#: ... and the searches' error measures (a point evaluated again) and the integers of the last exact
#: measures (what quantize() at the point a search settles on takes).
ERRORS_KEPT = 16
BLOCKS_KEPT = 1
FRAME_ERRORS_KEPT = 4
#: Shared states (one per context: contexts differ by their shapes) an :class:`EncodeMemo` keeps.
STATES_KEPT = 2


class Job(NamedTuple):
    """One fragment to code: its number, frames ``[start, stop)``, segmentation, and (global rate
    control) its budget of squared error over the input's vertices."""

    index: int
    start: int
    stop: int
    segmentation: int
    budget2: float | None = None


class EncodeMemo:
    """What one encode call keeps in one process between its fragments' evaluations.

    Parameters
    ----------
    cache : CodecCache
        The call's bases (shared with the decode that checks the file when the caller passes one).
    """

    def __init__(self, cache: CodecCache):
        self.cache = cache
        self.bases: dict = {}  # segmentation -> bases: one per call (every context has the same faces)
        self.states: dict = {}  # context token -> SharedState (at most STATES_KEPT)
        self.dup_rows: dict = {}  # segmentation -> duplicate_rows
        self.coders: dict = {}  # (token, index, first, segmentation, frames digest) -> FragmentCoder
        self.coefficients: tuple | None = None  # ((segmentation, frames digest), GFT coefficients)

    def state(self, ctx: FragmentContext) -> SharedState:
        """The :class:`~meshlab_motion.codec.shared.SharedState` of ``ctx`` (built once per context)."""
        st = self.states.get(ctx.token)
        if st is None:
            if len(self.states) >= STATES_KEPT:  # before the new one's shapes exist: one set at a time
                self.states.clear()
            labels = list(ctx.segment_labels)
            st = SharedState(ctx.n_vertices, ctx.faces, labels, None, self.cache, self.bases, ctx.n_frames,
                             ctx.corrections)
            if ctx.shapes_q is not None:
                st.shapes = dequantized_shapes(
                    ctx.shapes_q, ctx.shapes_step, ctx.rounding, ctx.bias, ctx.shapes_low_plane,
                    step1=ctx.shapes_step1, faces=ctx.faces, bases=st.bases_of(0), cache=self.cache,
                    laplacian=ctx.shapes_laplacian,
                )
            self.states[ctx.token] = st
        return st


@dataclass(frozen=True, eq=False)
class FragmentContext:
    """Everything a fragment job needs besides its frames (picklable, sent once per worker).

    ``token`` identifies the context's content (contexts of one call differ by their shapes, rate or
    KLT search). ``memo`` is this process's :class:`EncodeMemo` of the call: shared by the contexts
    derived from one another (``dataclasses.replace``), left out when the context is pickled (a
    worker makes its own on first use).
    """

    token: str
    n_vertices: int
    faces: np.ndarray
    segment_labels: tuple
    to_clean: np.ndarray
    n_original: int
    temporal: int
    rounding: float
    bias: float
    rate: FragmentRate
    shapes_q: np.ndarray | None = None  # (r, N, 3) quantized shapes, int16/int32 (compact_integers)
    shapes_step: float = 0.0
    shapes_low_plane: int | None = None  # FLAG_SHAPES_EDGE_LENGTH: shapes 1.. in shape 0's edge-length bases
    shapes_step1: float | None = None  # ... at this step
    shapes_laplacian: str = "edge-length"  # ... of this Laplacian ("cotangent": FLAG_SHAPES_COTANGENT)
    klt_search: bool = True
    weights_coding: int = WEIGHTS_SECOND_DIFFERENCES  # of the shape weights (bitstream.WEIGHTS_*)
    weight_leakage: float = WEIGHT_LEAKAGE  # precision of the shape weights (quantize_weights)
    n_frames: int = 0  # of the file (WEIGHTS_ATOMS)
    corrections: bool = False  # records end with per-frame corrections (FLAG_FRAME_CORRECTIONS, version 5)
    motion: MotionModel | None = None  # FLAG_MOTION: the frames have it removed; errors checked with it back
    memo: EncodeMemo | None = field(default=None, repr=False)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "memo": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    def memory(self) -> EncodeMemo:
        """This process's memo of the call (made on first use in a worker)."""
        if self.memo is None:
            object.__setattr__(self, "memo", EncodeMemo(CodecCache()))
        return self.memo


def context_token(*parts) -> str:
    """A digest of a context's content (arrays by shape and bytes, other values by ``repr``)."""
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(repr(p).encode())
    return h.hexdigest()


def derived_context(ctx: FragmentContext, **changes) -> FragmentContext:
    """A context differing from ``ctx`` in ``changes`` (shapes, rate, KLT search): its own token, the
    same memo (bases, coefficients)."""
    new = dataclasses.replace(ctx, **changes)
    token = context_token(
        ctx.token, new.shapes_q, new.shapes_step, new.rate, new.klt_search, new.weights_coding,
        new.weight_leakage, new.shapes_low_plane, new.shapes_step1,
    )
    return dataclasses.replace(new, token=token)


def duplicate_rows(ctx: FragmentContext, g: int) -> list:
    """Vertices counted more than once in the input (merged duplicates) and, per vertex, the GFT row
    mapping its segment's coefficients to its position: ``[(vertex, weight m-1, start, U row (n,))]``."""
    memo = ctx.memory()
    if g not in memo.dup_rows:
        multiplicity = input_multiplicity(ctx.to_clean, ctx.n_vertices)
        dup = np.flatnonzero(multiplicity > 1)
        rows = []
        if dup.size:
            start = 0
            for b in memo.state(ctx).bases_of(g):
                for li in np.flatnonzero(np.isin(b.vertices, dup)):
                    v = int(b.vertices[li])
                    rows.append((v, float(multiplicity[v] - 1), start, b.U[li].copy()))
                start += b.size
        memo.dup_rows[g] = rows
    return memo.dup_rows[g]


def frames_digest(frames: np.ndarray, removed: np.ndarray) -> bytes:
    """A digest of a fragment's frames and removed vertices (what its coder and coefficients are kept by)."""
    h = hashlib.blake2b(digest_size=20)
    for a in (frames, np.ascontiguousarray(removed, dtype=np.float64)):
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.digest()


def coder_for(ctx: FragmentContext, job: Job, frames, removed, keep: bool) -> FragmentCoder:
    """A FragmentCoder for these frames: the one the first pass kept (taken out of the memo) or a new
    one; ``keep``: keep it for the next pass if the memo has room (``CODER_CACHE_BYTES``)."""
    X = np.ascontiguousarray(frames, dtype=np.float64)
    digest = frames_digest(X, removed)
    key = (ctx.token, int(job.index), int(job.start), int(job.segmentation), digest)
    coders = ctx.memory().coders
    fc = coders.pop(key, None)
    if fc is None:
        fc = FragmentCoder(ctx, job.index, job.start, X, removed, job.segmentation, digest)
    if keep:
        fc._yb = None
        fc._quantized = []
        fc._layouts = {}
        fc._records, fc._frame_errors, fc._blocks, fc._base_decodes = [], [], [], []
        if fc.nbytes() + sum(c.nbytes() for c in coders.values()) <= CODER_CACHE_BYTES:
            coders[key] = fc
    return fc


# ---------------------------------------------------------------------------------------------------
# shape weights
# ---------------------------------------------------------------------------------------------------


def least_squares_weights(Z: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Least-squares weights ``A (m, r)`` of rows ``C (m, D)`` on shapes ``Z (r, D)`` (``C ~ A Z``).

    Normal equations with a Cholesky factor of the Gram matrix of the non-zero shapes (the weights are
    quantized and sent, so the encoder may solve them any way; a zero shape -- coarsely quantized --
    gets weight 0, as the minimum-norm solution gives it); where that matrix is ill-conditioned, the
    minimum-norm solution on its eigenvectors above 1e-12 of its largest eigenvalue.
    """
    return weights_and_products(Z, C)[0]


class ShapeProducts(NamedTuple):
    """The products :func:`weights_and_products` formed: the Gram matrix ``G = Z Z^T (r, r)`` of all
    the shapes, the non-zero shapes ``live`` and ``ZC = Z[live] C^T (len(live), m)`` (None where no
    shape is live)."""

    G: np.ndarray
    live: np.ndarray
    ZC: np.ndarray | None


def weights_and_products(
    Z: np.ndarray, C: np.ndarray, G: np.ndarray | None = None
) -> tuple[np.ndarray, ShapeProducts]:
    """:func:`least_squares_weights` and the products it formed (:class:`ShapeProducts`), so that a
    caller measuring the fit (``shapes._kg_of``) does not form them again; ``G``: ``Z @ Z.T`` if
    already formed (the same product: the same bits)."""
    if G is None:
        G = Z @ Z.T
    d = np.diag(G)
    live = np.flatnonzero(d > 0)
    A = np.zeros((C.shape[0], Z.shape[0]))
    if live.size == 0:
        return A, ShapeProducts(G, live, None)
    Gl = G[np.ix_(live, live)]
    try:
        cf = scipy.linalg.cho_factor(Gl, lower=False, check_finite=False)
        L = np.abs(np.diag(cf[0]))
        if L.min() > 1e-6 * L.max():  # condition number below about 1e12
            Zl = Z if live.size == Z.shape[0] else Z[live]  # no copy of (r, D) when every shape is live
            ZC = Zl @ C.T
            A[:, live] = scipy.linalg.cho_solve(cf, ZC, check_finite=False).T
            return A, ShapeProducts(G, live, ZC)
    except np.linalg.LinAlgError:
        pass
    # ill-conditioned: the minimum-norm solution on the Gram matrix's eigenvectors above 1e-12 of its
    # largest eigenvalue (shapes' singular values above 1e-6 of the largest); an SVD of Z, which
    # resolves smaller ones, took 0.1 s a call on cow (16 calls, 10 % of its encode) for weights that
    # are quantized and sent anyway
    Zl = Z if live.size == Z.shape[0] else Z[live]
    ZC = Zl @ C.T
    lam, V = np.linalg.eigh(Gl)
    keep = lam > 1e-12 * lam[-1]
    A[:, live] = ((ZC.T @ V[:, keep]) / lam[keep]) @ V[:, keep].T
    return A, ShapeProducts(G, live, ZC)


def quantize_weights(
    A: np.ndarray, Z: np.ndarray, step_z: float, leakage: float = WEIGHT_LEAKAGE,
    coding: int = WEIGHTS_SECOND_DIFFERENCES,
) -> tuple[np.ndarray, np.ndarray]:
    """Integer shape weights ``(T, r)`` and column exponents ``(r,)`` of weights ``A (T, r)`` on shapes
    ``Z (r, D)`` quantized with ``step_z``: column j has precision ``2**e_j <= sqrt(leakage * D)
    * step_z / |Z_j|`` (a weight's error costs its shape's norm squared: every column's error moves
    the same energy into a frame). ``WEIGHTS_DCT``: the integers are the columns' orthonormal DCT-II
    along time quantized with a deadzone (``WEIGHTS_DCT_ROUNDING``), the precision in quarter octaves
    (``records.WEIGHTS_DCT_EXPONENT_STEPS``); rebuild with :func:`weights_of`."""
    norms = np.sqrt(np.einsum("ij,ij->i", Z, Z))
    delta = np.sqrt(leakage * Z.shape[1]) * step_z / np.maximum(norms, 1e-300)
    if coding == WEIGHTS_DCT:
        n = WEIGHTS_DCT_EXPONENT_STEPS
        e = np.clip(np.floor(n * np.log2(delta)), -60 * n, 60 * n).astype(np.int64)
        Y = scipy.fft.dct(A, type=2, norm="ortho", axis=0, workers=1) if A.size else np.zeros(A.shape)
        Y /= np.exp2(e / n)[None, :]
        return (np.sign(Y) * np.floor(np.abs(Y) + WEIGHTS_DCT_ROUNDING)).astype(np.int64), e
    e = np.clip(np.floor(np.log2(delta)), -60, 60).astype(np.int64)
    return np.round(A / np.exp2(e)[None, :]).astype(np.int64), e


def weights_of(w: np.ndarray, e: np.ndarray, coding: int = WEIGHTS_SECOND_DIFFERENCES) -> np.ndarray:
    """The weights ``(T, r)`` float64 a decoder rebuilds from :func:`quantize_weights`' integers."""
    if coding == WEIGHTS_DCT:
        return dct_weights_value(w, e)
    return weights_value(w, e)


# ---------------------------------------------------------------------------------------------------
# the coder
# ---------------------------------------------------------------------------------------------------


@dataclass
class QuantizedFragment:
    """A fragment's coefficients at one step: ``Q (T, N, 3) int64`` (zero rows after ``rows``), the KLT
    columns sent ``tq (T, k1)`` and their bits, the encoder's orthonormal temporal basis ``B (T, T)``
    and the coefficients it quantized ``Yb (T, N, 3)`` (KLT only)."""

    Q: np.ndarray
    rows: int
    tq: np.ndarray | None
    tbits: np.ndarray | None
    B: np.ndarray | None
    Yb: np.ndarray | None = None  # GEOMETRY_EDGE_LENGTH: rows 1.. in the edge-length bases
    memo: tuple | None = None  # (quantize's key, its Geometry): what the record and frame errors are kept by


@dataclass
class Geometry:
    """A fragment's edge-length bases (``GEOMETRY_EDGE_LENGTH``): row 0's integers ``Q0 (N, 3)``, fixed
    at ``step0`` once chosen, the plane ``low_plane`` they are built from, the bases ``gbases``."""

    step0: float
    low_plane: int
    Q0: np.ndarray
    gbases: list
    M: list  # transform.change_of_basis(the combinatorial bases, gbases)


class FragmentCoder:
    """The step-independent work of one fragment, reused by every rate-control evaluation.

    Parameters
    ----------
    ctx : FragmentContext
    index, first : int
        Fragment number and first frame.
    frames : (T, N, 3) float array
    removed : (T, U, 3) float array
        Positions of the input vertices the cleaning removed (for the KG over the input's vertices).
    segmentation : int
    digest : bytes, optional
        :func:`frames_digest` of the frames: the GFT coefficients of the same frames are reused.
    """

    def __init__(self, ctx: FragmentContext, index: int, first: int, frames, removed, segmentation: int,
                 digest=None):
        t0 = time.perf_counter()
        self.ctx, self.index, self.first, self.g = ctx, int(index), int(first), int(segmentation)
        self.state = ctx.memory().state(ctx)
        self.X = X = np.asarray(frames, dtype=np.float64)
        self.T = X.shape[0]
        self.bases = self.state.bases_of(self.g)
        self.R = self._residual(self._coefficients(digest))
        self.tid = ctx.temporal
        self.V = self.energies = None
        self.Y = None
        if self.tid == TEMPORAL_KLT:
            self.V, self.energies = klt_basis(self.R)
        elif self.tid == TEMPORAL_DCT:
            self.Y = scipy.fft.dct(self.R, type=2, norm="ortho", axis=0, workers=1)
        else:
            self.Y = self.R
        # KG denominator over the input's vertices (removed ones included)
        Xin = restore_input_order(X, ctx, removed)
        Cin = Xin - Xin.mean(axis=1, keepdims=True)
        self.den = float((Cin**2).sum())
        self.den_frames = self._frame_dens(Cin, removed)  # (T,) each frame's own (per-frame KG)
        lo, hi = X.reshape(-1, 3).min(axis=0), X.reshape(-1, 3).max(axis=0)
        self.diag = max(float(np.linalg.norm(hi - lo)), 1e-300)
        self.k1 = self.T
        self.leakage = None
        self.rows_cap = None  # rows past it are coded as 0 (``cap_rows``)
        self._layouts: dict = {}  # bit-plane layouts by row count (_layout_of)
        self._bases_cache: dict = {}
        self._yb = None  # (basis key, Yb): the last full product B.T @ R
        self._quantized: list = []  # the last quantize() results: (key, geometry, QuantizedFragment)
        self.geo: Geometry | None = None  # edge-length bases of rows 1.. (choose_geometry)
        self._yg = None  # (basis key, Yb with rows 1.. in the edge-length bases)
        self._weights_bytes = None
        self._records: list = []  # the last record() results: (key, geometry, record, info)
        self._frame_errors: list = []  # the last frame_error2() results: (key, geometry, (T,) array)
        self._base_decodes: list = []  # the last (record without its corrections block, decode_base of it)
        self._errors: dict = {}  # the last estimate_error2 / exact_error2 results (_error_key)
        self._blocks: list = []  # the last _quantize_block results of exact_error2: (key, (Q, extra))
        self.stride, self._sub = self._column_sample()
        self.seconds = {"prepare": time.perf_counter() - t0}

    def _coefficients(self, digest) -> np.ndarray:
        """The GFT coefficients ``(T, N, 3)`` of the frames (those of the last frames seen if the same)."""
        memo = self.ctx.memory()
        key = (self.g, digest) if digest is not None else None
        if key is not None and memo.coefficients is not None and memo.coefficients[0] == key:
            return memo.coefficients[1]
        C = forward_spatial(self.X, self.bases)
        if key is not None:
            C.setflags(write=False)
            memo.coefficients = (key, C)
        return C

    def _residual(self, C: np.ndarray) -> np.ndarray:
        """``C`` less its quantized least-squares weights on the shared shapes (segmentation 0 only);
        sets ``r`` (shapes used), ``wq``/``we`` (the weights sent)."""
        st = self.state
        D = 3 * self.X.shape[1]
        self.r = 0
        self.wq = self.we = None
        if st.shapes is not None and self.g == 0:
            Z = st.shapes.reshape(st.shapes.shape[0], D)
            norms = np.sqrt(np.einsum("ij,ij->i", Z, Z))
            use = norms > 0
            self.r = int(np.flatnonzero(use)[-1]) + 1 if use.any() else 0
        if not self.r:
            return C
        Z = st.shapes[: self.r].reshape(self.r, D)
        coding = self.ctx.weights_coding
        if coding == WEIGHTS_ATOMS:  # the weights are known to the decoder: nothing to fit or send
            Ahat = atom_weights(self.first, self.T, self.ctx.n_frames, self.r)
            with gft.single_thread():
                return C - (Ahat @ Z).reshape(C.shape)
        with gft.single_thread():
            A = least_squares_weights(Z, C.reshape(self.T, D))  # (T, r)
        self.wq, self.we = quantize_weights(A, Z, self.ctx.shapes_step, self.ctx.weight_leakage, coding)
        Ahat = weights_of(self.wq, self.we, coding)
        with gft.single_thread():
            return C - (Ahat @ Z).reshape(C.shape)

    def _column_sample(self) -> tuple[int, tuple | None]:
        """What the searches estimate the error on: the columns of the ``(T, 3N)`` coefficients of most
        energy (the temporal basis is orthonormal: a column keeps its energy), measured, and a
        deterministic strided sample of the others (see :meth:`estimate_error2`)."""
        Dc = 3 * self.X.shape[1]
        n_top = SUBSAMPLE_COLUMNS // 4
        stride = max(1, (Dc - n_top) // (SUBSAMPLE_COLUMNS - n_top))
        if stride > 1 and stride % 3 == 0:  # every coordinate sampled
            stride += 1
        if stride == 1:
            return stride, None
        src = (self.R if self.tid == TEMPORAL_KLT else self.Y).reshape(self.T, Dc)
        energy = np.einsum("tj,tj->j", src, src)
        top = np.sort(np.argpartition(-energy, n_top)[:n_top])
        rest = np.ones(Dc, dtype=bool)
        rest[top] = False
        rest = np.flatnonzero(rest)
        cols = rest[stride // 2 :: stride]
        return stride, (
            np.ascontiguousarray(src[:, top]),
            np.ascontiguousarray(src[:, cols]),
            rest.size / cols.size,
            float(energy[rest].sum()),
            float(energy[cols].sum()),
        )

    # -- quantization and error -------------------------------------------------------------------

    def quantize(self, step: float, k1: int | None = None, leakage=None) -> QuantizedFragment:
        """The fragment's integers at ``step`` with ``k1`` KLT columns at ``leakage`` (the KLT choices,
        the edge-length bases and the rows cap in force). The last ``QUANTIZED_KEPT`` results are kept:
        the choices and the rate searches ask for the same point again (read-only arrays)."""
        T = self.T
        if self.tid != TEMPORAL_KLT:
            memo_key = (float(step),)
            qz = self._recall(memo_key)
            if qz is None:
                Q, _ = self._shared_block(self.Y, None, step, T)
                qz = self._remember(memo_key, QuantizedFragment(Q, T, None, None, None))
            return qz
        key, bits, q, B = self._basis(step, k1, leakage)
        memo_key = (float(step), key, self.rows_cap)
        qz = self._recall(memo_key)
        if qz is not None:
            return qz
        k1 = q.shape[1]
        Yb = self._product(key, B)
        if self.geo is not None:
            Yb = self._geometric(key, Yb)
        cap = T if self.rows_cap is None else min(self.rows_cap, T)
        Q, _ = self._shared_block(Yb, key, step, cap)
        if self.geo is not None:  # row 0 as chosen (the bases of rows 1.. are built from it)
            Q[0] = self.geo.Q0
        if cap < T:  # the rows past the cap are coded as 0
            Q = np.concatenate([Q, np.zeros((T - cap, *Q.shape[1:]), dtype=Q.dtype)])
        nz = np.flatnonzero(np.abs(Q).reshape(T, -1).max(axis=1) > 0)
        rows = int(nz[-1]) + 1 if nz.size else 1
        k = min(k1, rows)
        return self._remember(memo_key, QuantizedFragment(Q, rows, q[:, :k], bits[:k], B, Yb))

    def _recall(self, memo_key) -> QuantizedFragment | None:
        """A kept :meth:`quantize` result of ``memo_key`` under the edge-length bases in force."""
        for k, geo, qz in self._quantized:
            if k == memo_key and geo is self.geo:
                return qz
        return None

    def _remember(self, memo_key, qz: QuantizedFragment) -> QuantizedFragment:
        qz.Q.setflags(write=False)
        qz.memo = (memo_key, self.geo)
        kept = [e for e in self._quantized if e[2].Q.nbytes + qz.Q.nbytes <= QUANTIZED_BYTES]
        self._quantized = [*kept[-(QUANTIZED_KEPT - 1) :], (memo_key, self.geo, qz)]
        return qz

    def _geometric(self, key, Yb: np.ndarray) -> np.ndarray:
        """``Yb`` with rows 1.. in the edge-length bases (the last one kept)."""
        if self._yg is None or self._yg[0] != key:
            Yg = Yb.copy()
            Yg[1:] = to_geometric(Yb[1:], self.bases, self.geo.M)
            self._yg = (key, Yg)
        return self._yg[1]

    def _shared_block(self, Y: np.ndarray, key, step: float, cap: int) -> tuple[np.ndarray, float]:
        """``_quantize_block(Y[:cap], step)`` of the coefficients of basis ``key`` (None: no KLT) in
        the combinatorial bases: the one :meth:`exact_error2` measured at that point if kept (taken
        out: :meth:`quantize` keeps its integers), else made."""
        if self.geo is None:
            want = (key, float(step), int(cap))
            for i, (k, block) in enumerate(self._blocks):
                if k == want:
                    del self._blocks[i]
                    return block
        return self._quantize_block(Y[:cap], step)

    def _error_key(self, name: str, step: float, k1, leakage) -> tuple:
        """What :meth:`estimate_error2` / :meth:`exact_error2` at these arguments depend on besides the
        fragment: the step, the KLT columns and precision asked, the rows cap and the bases in force."""
        k = None if self.tid != TEMPORAL_KLT else min(self.k1 if k1 is None else int(k1), self.T)
        return (name, float(step), k, leakage, self.rows_cap, id(self.geo))

    def _kept_error(self, key: tuple, compute) -> float:
        """``compute()``, kept by ``key`` (the last ``ERRORS_KEPT``; the searches evaluate a point again)."""
        got = self._errors.get(key)
        if got is not None and got[1] is self.geo:
            return got[0]
        e2 = compute()
        if len(self._errors) >= ERRORS_KEPT:
            del self._errors[next(iter(self._errors))]
        self._errors[key] = (e2, self.geo)
        return e2

    def _dequantized(self, qz: QuantizedFragment, step: float) -> np.ndarray:
        """What the decoder dequantizes (row 0 at its own step with edge-length bases)."""
        D = dequantize(qz.Q, step, self.ctx.rounding, self.ctx.bias, 0)
        if self.geo is not None:
            D[0] = dequantize(qz.Q[:1], self.geo.step0, self.ctx.rounding, self.ctx.bias, 0)[0]
        return D

    def _quantize_block(self, Y: np.ndarray, step: float) -> tuple[np.ndarray, float]:
        """:func:`quantize_block` of ``Y (rows, N, 3)`` with this fragment's layout of that many rows
        (kept), and the squared error its rate-distortion choices add."""
        return quantize_block(Y, step, self.ctx.rounding, self.ctx.bias, self._layout_of(Y.shape[0]))

    def _layout_of(self, rows: int):
        """The bit-plane layout of ``rows`` rows of this fragment's bases (made once per row count)."""
        if rows not in self._layouts:
            if len(self._layouts) >= LAYOUTS_KEPT:
                self._layouts.pop(next(iter(self._layouts)))
            self._layouts[rows] = layout_of(self.bases, rows)
        return self._layouts[rows]

    def nbytes(self) -> int:
        """Bytes of the arrays held."""
        arrays = [self.X, self.R, self.Y, self.V, *(self._sub[:2] if self._sub else ())]
        if self._yb is not None:
            arrays.append(self._yb[1])
        return sum(a.nbytes for a in arrays if a is not None)

    def _basis(self, step: float, k1=None, leakage=None):
        """The KLT basis at ``step``: ``(key, bits, quantized columns (T, k1), B (T, T))``, kept."""
        T = self.T
        k1 = min(self.k1 if k1 is None else int(k1), T)
        bits = klt_bits(self.energies[:k1], step, self.R.shape[1] * 3, leakage)
        key = (k1, bits.tobytes())
        if key not in self._bases_cache:
            q = klt_quantize(self.V[:, :k1], bits)
            self._bases_cache[key] = (q, self.state.cache.temporal_basis(q, bits, T, T))
        q, B = self._bases_cache[key]
        return key, bits, q, B

    def _product(self, key, B) -> np.ndarray:
        """``B.T @ R`` as ``(T, N, 3)``; the last one is kept (the search ends where it quantizes)."""
        if self._yb is not None and self._yb[0] == key:
            return self._yb[1]
        T = self.T
        Yb = (B.T @ self.R.reshape(T, -1)).reshape(self.R.shape)
        self._yb = (key, Yb)
        return Yb

    def estimate_error2(self, step: float, k1=None, leakage=None) -> float:
        """Squared error of the fragment at ``step`` estimated on the column sample (scaled to every
        column; the merged duplicates' extra weight left out): what the searches use before the exact
        measure."""
        if self._sub is None or self.geo is not None:
            return self.exact_error2(step, k1, leakage)
        return self._kept_error(self._error_key("estimate", step, k1, leakage),
                                lambda: self._estimate_error2(step, k1, leakage))

    def _estimate_error2(self, step: float, k1, leakage) -> float:
        top, sample, scale, e_rest, e_sample = self._sub
        if self.tid == TEMPORAL_KLT:
            _, _, _, B = self._basis(step, k1, leakage)
            top, sample = B.T @ top, B.T @ sample
        rnd, bias = self.ctx.rounding, self.ctx.bias
        # the sample's error scaled by the column count, corrected by the share of the sample's energy
        # left in the zero bin times the sample's miss of the other columns' energy: exact when every
        # value is in the zero bin (a fragment the shapes rebuild), the plain estimate when none is
        e_s, zero_s = quantization_error2_parts(sample, step, rnd, bias)
        z = zero_s / e_sample if e_sample > 0 else 1.0
        rest = scale * e_s + z * (e_rest - scale * e_sample)
        return quantization_error2(top, step, rnd, bias) + max(rest, 0.0)

    def exact_error2(self, step: float, k1=None, leakage=None) -> float:
        """``error2(quantize(step, k1, leakage), step)`` without the quantized arrays when no merged
        duplicates need the vertex-domain term (same per-element operations; the sum's order differs)."""
        if duplicate_rows(self.ctx, self.g) or self.geo is not None:
            return self.error2(self.quantize(step, k1, leakage), step)
        return self._kept_error(self._error_key("exact", step, k1, leakage),
                                lambda: self._exact_error2(step, k1, leakage))

    def _exact_error2(self, step: float, k1, leakage) -> float:
        key = None
        if self.tid == TEMPORAL_KLT:
            key, _, _, B = self._basis(step, k1, leakage)
            Y = self._product(key, B)
        else:
            Y = self.Y
        rnd, bias = self.ctx.rounding, self.ctx.bias
        cap = Y.shape[0] if self.rows_cap is None else min(self.rows_cap, Y.shape[0])
        extra = float(np.einsum("ijk,ijk->", Y[cap:], Y[cap:])) if cap < Y.shape[0] else 0.0
        if RDO_KAPPA > 0:  # the plain quantizer's error plus what the last plane's choices add
            block = self._quantize_block(Y[:cap], step)
            extra += block[1]
            memo_key = (float(step),) if key is None else (float(step), key, self.rows_cap)
            if block[0].nbytes <= QUANTIZED_BYTES // 4 and self._recall(memo_key) is None:
                # quantize() at this point may follow (the search's answer): it takes these integers
                self._blocks = [*self._blocks, ((key, float(step), int(cap)), block)][-BLOCKS_KEPT:]
        return quantization_error2(Y[:cap], step, rnd, bias) + extra

    def error2(self, qz: QuantizedFragment, step: float) -> float:
        """Squared error over the input's vertices of the decoded fragment (transform domain)."""
        Y = qz.Yb if self.tid == TEMPORAL_KLT else self.Y
        E = Y - self._dequantized(qz, step)
        err = float(np.einsum("ijk,ijk->", E, E))
        T = self.T
        if self.geo is not None and duplicate_rows(self.ctx, self.g):  # the rows' errors in the GFT's terms
            # (only the segments holding a merged duplicate: each segment's product is its own)
            starts = np.cumsum([0] + [b.size for b in self.bases])
            used = sorted({int(np.searchsorted(starts, start, side="right")) - 1
                           for _v, _w, start, _u in duplicate_rows(self.ctx, self.g)})
            E[1:] = segments_to_geometric(E[1:], self.bases, self.geo.M, used, transpose=True)
        for _v, w, start, u in duplicate_rows(self.ctx, self.g):
            Es = E[:, start : start + u.size, :]  # (T, n, 3) coefficient errors of the segment
            if self.tid == TEMPORAL_KLT:
                Es = (qz.B @ Es.reshape(T, -1)).reshape(Es.shape)
            elif self.tid == TEMPORAL_DCT:
                Es = scipy.fft.idct(Es, type=2, norm="ortho", axis=0, workers=1)
            ev = np.einsum("n,tnk->tk", u, Es)
            err += w * float(np.einsum("tk,tk->", ev, ev))
        return err

    def _frame_dens(self, Cin: np.ndarray, removed) -> np.ndarray:
        """Every frame's own KG denominator ``(T,)``, over the input's vertices: of the frames coded
        (``Cin``, centred) or, with the file's motion model, of the input's frames (the motion put
        back). A per-frame bound is then kept in the frames coded against the input's spread: their
        error is at least the input's (``compensation.linear_motion``: a blend of rotations), so the
        input's frames are within it too."""
        if self.ctx.motion is None or getattr(self.ctx.rate, "frame_percent", None) is None:  # no bound
            return np.einsum("tnk,tnk->t", Cin, Cin)
        X = apply_motion(self.X, self.ctx.motion, np.arange(self.first, self.first + self.T))
        Xin = restore_input_order(X, self.ctx, removed)
        C = Xin - Xin.mean(axis=1, keepdims=True)
        return np.einsum("tnk,tnk->t", C, C)

    def frame_error2(self, qz: QuantizedFragment, step: float) -> np.ndarray:
        """``(T,)`` squared error of every decoded frame over the input's vertices (the per-frame
        terms of :meth:`error2`: the coefficient errors taken back along time)."""
        key = self._kept_key(qz, step)
        for k, geo, e2 in self._frame_errors:
            if key is not None and k == key and geo is self.geo:
                return e2.copy()
        Y = qz.Yb if self.tid == TEMPORAL_KLT else self.Y
        E = Y - self._dequantized(qz, step)
        if self.geo is not None:  # rows 1.. back in the combinatorial bases (every row in one basis)
            E[1:] = to_geometric(E[1:], self.bases, self.geo.M, transpose=True)
        e2 = self._frames_of(E, qz.B)
        if key is not None:
            self._frame_errors = [*self._frame_errors[-(FRAME_ERRORS_KEPT - 1) :], (key, self.geo, e2.copy())]
        return e2

    def _kept_key(self, qz: QuantizedFragment, step: float):
        """What a result computed from ``qz`` at ``step`` is kept by: its :meth:`quantize` key and the
        step (None for a quantization not made by :meth:`quantize` under the bases in force)."""
        if qz.memo is None or qz.memo[1] is not self.geo:
            return None
        return (qz.memo[0], float(step))

    def corrected_error2(self, step: float, k1=None, leakage=None) -> float:
        """Squared error of the fragment at ``step`` once the frames over the per-frame bound are
        corrected (format version 5): every frame's exact error (:meth:`frame_error2`) capped at its
        budget (a correction brings its frame within it; ``correction.CORRECTION_GOAL``)."""
        e2 = self.frame_error2(self.quantize(step, k1, leakage), step)
        b2 = self.ctx.rate.frame_budgets2(self.den_frames)
        return float(np.where(b2 > 0, np.minimum(e2, b2), e2).sum())

    def _frames_of(self, E: np.ndarray, B) -> np.ndarray:
        """Per-frame squared error ``(T,)`` of coefficient errors ``E (T, N, 3)`` (time-transform domain)."""
        T = self.T
        if self.tid == TEMPORAL_KLT:
            E = (B @ E.reshape(T, -1)).reshape(E.shape)
        elif self.tid == TEMPORAL_DCT:
            E = scipy.fft.idct(E, type=2, norm="ortho", axis=0, workers=1)
        err = np.einsum("tnk,tnk->t", E, E)
        for _v, w, start, u in duplicate_rows(self.ctx, self.g):
            ev = np.einsum("n,tnk->tk", u, E[:, start : start + u.size, :])
            err += w * np.einsum("tk,tk->t", ev, ev)
        return err

    def estimate_frame_error2(self, step: float) -> np.ndarray:
        """``(T,)`` :meth:`frame_error2` estimated on the column sample with the current KLT columns
        (every one in the global rate control's first pass), scaled to :meth:`estimate_error2`'s total."""
        if self._sub is None:
            return self.frame_error2(self.quantize(step), step)
        top, sample, scale, _, _ = self._sub
        B = None
        if self.tid == TEMPORAL_KLT:
            _, _, _, B = self._basis(step)
            top, sample = B.T @ top, B.T @ sample
        rnd, bias = self.ctx.rounding, self.ctx.bias
        per = []
        for cols in (top, sample):
            E = cols - dequantize(quantize(cols, step, rnd), step, rnd, bias, 0)
            if self.tid == TEMPORAL_KLT:
                E = B @ E
            elif self.tid == TEMPORAL_DCT:
                E = scipy.fft.idct(E, type=2, norm="ortho", axis=0, workers=1)
            per.append(np.einsum("tj,tj->t", E, E))
        f = per[0] + scale * per[1]
        total = float(f.sum())
        return f * (self.estimate_error2(step) / total) if total > 0 else f

    # -- records and sizes --------------------------------------------------------------------------

    def record(self, qz: QuantizedFragment, step: float) -> tuple[bytes, dict]:
        """The fragment record and its sizes (the last ``RECORDS_KEPT`` kept: the same quantization at
        the same step gives the same bytes)."""
        key = self._kept_key(qz, step)
        for k, geo, rec, info in self._records:
            if key is not None and k == key and geo is self.geo:
                return rec, _copied_info(info)
        t = time.perf_counter()
        Qr = qz.Q[: qz.rows]
        P, index, chunks = encode_planes_block(Qr, self._layout_of(qz.rows))
        weights = encode_weights(self.wq, self.we, self.ctx.weights_coding) if self.r else b""
        temporal = encode_temporal_block(qz.tq, qz.tbits, qz.rows) if self.tid == TEMPORAL_KLT else b""
        if self.geo is not None:
            temporal += GEOMETRY_BLOCK.pack(self.geo.step0, self.geo.low_plane)
        side = weights + temporal + index
        head = FragmentHead(
            index=self.index,
            first_frame=self.first,
            n_frames=self.T,
            step=float(step),
            rounding=self.ctx.rounding,
            bias=self.ctx.bias,
            n_planes=P,
            temporal=self.tid,
            segmentation=self.g,
            n_shapes=self.r,
            side_length=len(side),
            coeff_length=len(chunks),
            weights=self.ctx.weights_coding if self.r else WEIGHTS_SECOND_DIFFERENCES,
            geometry=GEOMETRY_COMBINATORIAL if self.geo is None else GEOMETRY_EDGE_LENGTH,
        )
        rec = pack_fragment(head, side, chunks)
        sizes = {
            "fragment heads": FRAGMENT_HEAD_SIZE,
            "weights": len(weights),
            "temporal": len(temporal),
            "index": len(index),
            "coefficients": len(chunks),
        }
        info = {"planes": P, "rows": qz.rows, "sizes": sizes}
        if self.ctx.corrections:  # format version 5: the frames still over the bound corrected
            block, info["corrected"] = self.corrections(rec)
            rec += write_blob(block)
            sizes["frame corrections"] = len(write_blob(block))
        self.seconds["coding"] = self.seconds.get("coding", 0.0) + time.perf_counter() - t
        if key is not None:
            self._records = [*self._records[-(RECORDS_KEPT - 1) :], (key, self.geo, rec, _copied_info(info))]
        return rec, info

    def corrections(self, rec: bytes) -> tuple[bytes, dict]:
        """The per-frame corrections block of record ``rec`` (without its block): the frames the record
        decodes over the per-frame bound (``ctx.rate.frame_budgets2``), each corrected at the coarsest step
        that brings it within (``correction.frame_corrections``); and ``{local frame: step}``."""
        rate = self.ctx.rate
        if getattr(rate, "frame_percent", None) is None:
            return b"", {}
        plain = rec + write_blob(b"")
        what = f"fragment {self.index}"
        base = decode_base(self.state, plain, what)
        # the check decode of the record with its block reads the same chunks again
        self._base_decodes = [*self._base_decodes, (rec, base)][-RECORDS_KEPT:]
        Xhat = decode_fragment(self.state, plain, what, base=base)[0]
        e2 = input_frame_error2(self.ctx, self.X, Xhat)
        b2 = rate.frame_budgets2(self.den_frames)
        over = np.flatnonzero((b2 > 0) & (e2 > b2))
        if not over.size:
            return b"", {}
        w = input_multiplicity(self.ctx.to_clean, self.X.shape[1]).astype(np.float64)
        block, _, steps = frame_corrections(self.X, Xhat, over, b2, self.bases, self.ctx.rounding,
                                            self.ctx.bias, w)
        return block, steps

    def decoded_base(self, rec: bytes):
        """``decode.decode_base`` of record ``rec`` if :meth:`corrections` decoded it already: the same
        bytes up to the record's chunks (its corrections block follows them), else None."""
        for plain, base in reversed(self._base_decodes):
            n = base[1].length
            if len(rec) >= n and len(plain) >= n and rec[:n] == plain[:n]:
                return base
        return None

    def size(self, step: float, k1=None, leakage=None) -> int:
        return len(self.record(self.quantize(step, k1, leakage), step)[0])

    def estimated_size(self, step: float, k1=None, leakage=None) -> int:
        """:meth:`size` with the chunks' sizes estimated (``bitplane.estimate_planes``: the same plane
        levels, each chunk its information content; an ANS stream comes within a few words of it) and
        the side information exact: what the KLT choices compare (about 4 times faster than coding)."""
        qz = self.quantize(step, k1, leakage)
        _, levels, sizes = bitplane.estimate_planes([qz.Q[: qz.rows]], [self._layout_of(qz.rows)])
        chunks = sizes[:, 0]
        lev = bitplane.pack_levels(levels)
        index = (
            len(write_uvarints([bitplane.N_CONTEXTS, len(lev)]))
            + len(lev)
            + len(write_uvarints(chunks.tolist()))
            + 4 * int(np.count_nonzero(chunks))
        )
        if self._weights_bytes is None:
            coding = self.ctx.weights_coding
            self._weights_bytes = len(encode_weights(self.wq, self.we, coding)) if self.r else 0
        temporal = len(encode_temporal_block(qz.tq, qz.tbits, qz.rows)) if self.tid == TEMPORAL_KLT else 0
        temporal += GEOMETRY_BLOCK.size if self.geo is not None else 0
        return FRAGMENT_HEAD_SIZE + self._weights_bytes + temporal + index + int(chunks.sum())

    # -- choices by coded size ----------------------------------------------------------------------

    def choose_klt(self, step: float, log: dict) -> None:
        """KLT columns to send (the candidate of smallest record: all, then halving ..., 2, 1, 0; the
        search stops once two candidates in a row are larger than the best), then the column
        precision (leakage budget) of smallest record."""
        if self.tid != TEMPORAL_KLT or not self.ctx.klt_search:
            return
        T = self.T
        cands = sorted({0, T} | {1 << i for i in range(T.bit_length()) if 1 << i < T}, reverse=True)
        sizes, tried = [], []
        worse = 0
        for k in cands:
            n = self.estimated_size(step, k)
            worse = worse + 1 if sizes and n > min(sizes) else 0
            sizes.append(n)
            tried.append(k)
            if worse >= 2:
                break
        best = tried[int(np.argmin(sizes))]
        for k in sorted({best + best // 2, (best * 3) // 4} - set(tried)):  # between the powers of two
            if 0 < k < T:
                sizes.append(self.estimated_size(step, k))
                tried.append(k)
        best = tried[int(np.argmin(sizes))]
        log["klt_columns"] = {"candidates": tried, "bytes": sizes, "chosen": best}
        self.k1 = best
        leaks = {None: min(sizes)}
        for leak in KLT_LEAKAGE_CHOICES:
            leaks[leak] = self.estimated_size(step, best, leak)
        self.leakage = min(leaks, key=lambda x: leaks[x])
        log["klt_leakage"] = {"bytes": {str(k): v for k, v in leaks.items()}, "chosen": self.leakage}
        self.choose_geometry(step, log, leaks[self.leakage])
        if RDO_KAPPA > 0:
            self.cap_rows(step, log)

    def basis_work(self) -> float:
        """Sum of cubed segment sizes: the work of this fragment's eigendecompositions."""
        return float(sum(float(b.size) ** 3 for b in self.bases))

    def choose_geometry(self, step: float, log: dict, plain: int | None = None) -> None:
        """Rows 1.. in the edge-length bases of row 0 at ``step`` (``GEOMETRY_EDGE_LENGTH``) when that
        record is smaller (estimated) than the combinatorial one; row 0 then stays as quantized here.
        Not tried with shared shapes (row 0 is then a residual, not the shape), above
        ``GEOMETRY_MAX_WORK``, nor under a per-frame bound without corrections (row 0 keeps the step it
        was chosen at, so a finer step the bound asks for could not lower its error; with corrections
        the frames over the bound are corrected instead). ``plain``: the combinatorial record's
        estimated size, if known."""
        self.geo = None
        self._yg = None
        bounded = getattr(self.ctx.rate, "frame_percent", None) is not None and not self.ctx.corrections
        if (self.tid != TEMPORAL_KLT or self.r or self.T < 2 or bounded
                or self.basis_work() > GEOMETRY_MAX_WORK):
            return
        t = time.perf_counter()
        if plain is None:
            plain = self.estimated_size(step, self.k1, self.leakage)
        qz = self.quantize(step, self.k1, self.leakage)
        plain_err2 = self.error2(qz, step)
        Q0 = qz.Q[0].copy()
        N = self.X.shape[1]
        V0 = inverse_spatial(qz.Yb[:1], self.bases, N)[0]
        top = int(np.abs(Q0).max()).bit_length() - 1
        low = geometry_plane(V0, self.ctx.faces, step, GEOMETRY_PRECISION, top)
        rnd, bias = self.ctx.rounding, self.ctx.bias
        positions = geometry_positions(Q0, step, rnd, bias, low, self.bases, N)
        gbases = self.state.cache.geometric_bases(self.ctx.faces, self.bases, positions)
        self.geo = Geometry(float(step), int(low), Q0, gbases, change_of_basis(self.bases, gbases))
        edge = self.estimated_size(step, self.k1, self.leakage)
        edge_err2 = self.error2(self.quantize(step, self.k1, self.leakage), step)
        # bits and squared error on one scale: a bit is worth GEOMETRY_SLOPE step**2 of squared error
        lam = 1.0 / (GEOMETRY_SLOPE * step * step)
        costs = (8.0 * plain + lam * plain_err2, 8.0 * edge + lam * edge_err2)
        if costs[1] >= (1.0 - GEOMETRY_MARGIN) * costs[0]:
            self.geo = None
            self._yg = None
        log["geometry"] = {"bytes": {"combinatorial": plain, "edge_length": edge},
                           "err2": {"combinatorial": plain_err2, "edge_length": edge_err2}, "low_plane": low,
                           "chosen": "combinatorial" if self.geo is None else "edge_length",
                           "seconds": time.perf_counter() - t}

    def cap_rows(self, step: float, log: dict) -> None:
        """Code at most the rows coded at ``step`` (the step the KLT columns were chosen at) at every
        step the rate control then tries: a little finer or coarser, the last plane's choices
        (``RDO_KAPPA``) may keep a lone coefficient in a far row, and its basis column with it (the
        sample creature at KG 0.5 %: 48 rows and columns instead of 11, 10 % more bytes)."""
        self.rows_cap = self.quantize(step, self.k1, self.leakage).rows
        log["rows_cap"] = self.rows_cap

    def recap_rows(self, step: float, log: dict) -> None:
        """:meth:`cap_rows` again at ``step``, where a cap is in force: the per-frame bound's search
        goes finer than the step the cap was set at, and the rows past the cap, coded as 0, would
        put a floor under the error of the frames they hold."""
        if self.rows_cap is not None:
            self.rows_cap = None
            self.cap_rows(step, log)

    def klt_state(self) -> tuple:
        """The KLT choices in force (columns, leakage, rows cap), for :meth:`set_klt_state`."""
        return self.k1, self.leakage, self.rows_cap

    def set_klt_state(self, state: tuple) -> None:
        self.k1, self.leakage, self.rows_cap = state

    def all_klt_columns(self, step: float, log: dict) -> None:
        """Send every KLT column at the default precision (the rows capped at ``step``): the per-frame
        bound's alternative to the columns chosen by size (:meth:`choose_klt`)."""
        self.k1, self.leakage, self.rows_cap = self.T, None, None
        if RDO_KAPPA > 0:
            self.cap_rows(step, log)


def _copied_info(info: dict) -> dict:
    """A record's ``info`` with its dicts copied (a kept record's is handed out again)."""
    return {k: dict(v) if isinstance(v, dict) else v for k, v in info.items()}


def quantize_block(
    Y: np.ndarray, step: float, rounding: float, bias: float, layout: bitplane.Layout
) -> tuple[np.ndarray, float]:
    """``quantize(Y, step, rounding)`` of a fragment's coefficients ``(rows, N, 3)`` (bit-plane
    ``layout`` of that many rows), then the last plane's rate-distortion choices
    (``bitplane.rdo_drop_ones`` at ``RDO_KAPPA``): what the encoder codes, and the squared error the
    choices add to the plain quantizer's."""
    Q = quantize(Y, step, rounding)
    if RDO_KAPPA > 0:
        return bitplane.rdo_drop_ones(Y, Q, step, layout, rounding, bias, RDO_KAPPA, copy=False)
    return Q, 0.0


# ---------------------------------------------------------------------------------------------------
# coding a fragment
# ---------------------------------------------------------------------------------------------------


def input_error2(ctx: FragmentContext, X: np.ndarray, Xhat: np.ndarray) -> float:
    """Squared error over the input's vertices (merged duplicates counted as often as listed,
    removed vertices exact) of cleaned frames ``Xhat`` against ``X``, both ``(T, N, 3)``."""
    D = X - Xhat
    e = np.einsum("tnk,tnk->n", D, D)
    return float((e * input_multiplicity(ctx.to_clean, X.shape[1])).sum())


def decoded_error2(ctx: FragmentContext, job: Job, X: np.ndarray, Xhat: np.ndarray) -> float:
    """:func:`input_error2` of a decoded fragment as its budget counts it. With the file's motion model
    (``ctx.motion``) the frames are coded with the motion removed and the budgets are of that error
    over the model's measured ``contraction`` (``encode.motion_options``): the error here is the one
    the input sees -- the difference through the model's linear parts (``compensation.linear_motion``),
    as the decoder puts the motion back -- over that contraction, so that the fragments within their
    budgets keep the input within the target wherever the contraction was measured."""
    if ctx.motion is None:
        return input_error2(ctx, X, Xhat)
    D = linear_motion(X - Xhat, ctx.motion, np.arange(job.start, job.start + X.shape[0]))
    e = np.einsum("tnk,tnk->n", D, D)
    return float((e * input_multiplicity(ctx.to_clean, X.shape[1])).sum()) / ctx.motion.contraction


def decoded_pilot(ctx: FragmentContext, job: Job, frames, removed) -> np.ndarray:
    """Frames ``(T, N, 3)`` of one fragment coded at ``ctx``'s rate target and decoded (a pilot: no
    check, no report)."""
    with gft.single_thread():
        fc = coder_for(ctx, job, frames, removed, keep=False)
        step = ctx.rate.fragment_step(fc, {}, job.budget2)
        rec, _ = fc.record(fc.quantize(step, fc.k1, fc.leakage), step)
        return decode_fragment(fc.state, rec, f"fragment {job.index}", base=fc.decoded_base(rec))[0]


def input_frame_error2(ctx: FragmentContext, X: np.ndarray, Xhat: np.ndarray) -> np.ndarray:
    """:func:`input_error2` of every frame, ``(T,)``."""
    D = X - Xhat
    return np.einsum("tnk,tnk->tn", D, D) @ input_multiplicity(ctx.to_clean, X.shape[1]).astype(np.float64)


def encode_fragment(ctx: FragmentContext, job: Job, frames, removed, verify: bool = True):
    """Code one fragment: returns ``(record bytes, report dict)``.

    The report holds the fragment's ``frames`` [first, stop), ``bytes``, ``step``, ``planes``, KLT
    choices, ``err2`` / ``den`` (squared error and KG denominator of the decoded record over the
    input's vertices), ``kg``, ``rate_search`` and seconds. ``verify=False`` skips the decoding check
    (the errors are then the transform-domain ones). ``job.budget2`` (KG target only): the fragment's
    budget of squared error over the input's vertices from the global rate control.
    """
    with gft.single_thread():  # the products are small: threads only cost (and workers share cores)
        t0 = time.perf_counter()
        fc = coder_for(ctx, job, frames, removed, keep=False)
        log: dict = {}
        step = ctx.rate.fragment_step(fc, log, job.budget2)
        qz = fc.quantize(step, fc.k1, fc.leakage)
        rec, info = fc.record(qz, step)
        err2 = fc.error2(qz, step)  # without verify: the transform-domain measure
        errors = None
        if verify:
            rec, info, qz, step, err2, errors = _checked(fc, job, removed, rec, info, qz, step)
        fc.seconds["total"] = time.perf_counter() - t0
        return rec, _fragment_report(fc, job, rec, info, qz, step, err2, log, errors)


#: A fragment with a motion model over its budget once decoded is searched again this much under the
#: budget its own contraction asks for (:func:`_motion_retry_step`).
MOTION_RETRY_MARGIN = 0.005


def _motion_retry_step(fc: FragmentCoder, job: Job, Xhat: np.ndarray, err2: float, step: float) -> float:
    """The step of a fragment coded with the motion removed whose decoded error ``err2`` (as its budget
    counts it, :func:`decoded_error2`) is over the budget: the budget's search again
    (``rate.fragment_step``) at the coded error this fragment's own contraction allows -- where the
    pilot's (``MotionModel.contraction``) shrank the error more than this fragment's does -- rather than
    a walk of small steps."""
    budget2 = fc.ctx.rate.budget2(fc.den) if job.budget2 is None else job.budget2
    coded = input_error2(fc.ctx, fc.X, Xhat)
    goal2 = budget2 * coded / err2 * (1.0 - MOTION_RETRY_MARGIN)
    finer = fc.ctx.rate.finer_step(fc, step, goal2, {})
    return fc.ctx.rate.fragment_step(fc, {}, goal2) if finer is None else finer


def _checked(fc: FragmentCoder, job: Job, removed, rec, info, qz, step):
    """Decode the record exactly as a reader will, for the report (and the KG target's guarantee):
    the step made finer until the decoded error is within the budget (only float rounding between the
    transform-domain measure and the decoder lands here). Returns the record, its info and
    quantization, the step, the decoded squared error and the ErrorAccumulator state."""
    ctx = fc.ctx
    tries = 0
    while True:
        Xhat = decode_fragment(fc.state, rec, f"fragment {job.index}", base=fc.decoded_base(rec))[0]
        err2 = decoded_error2(ctx, job, fc.X, Xhat)
        if ctx.rate.within(err2, fc.den, job.budget2) and ctx.rate.frames_within(
            input_frame_error2(ctx, fc.X, Xhat), fc.den_frames
        ):
            break
        tries += 1
        if tries == 1 and ctx.motion is not None:  # this fragment's own contraction, not the pilot's
            step = min(_motion_retry_step(fc, job, Xhat, err2, step), step * 0.99)
        else:
            step *= 0.9 if tries > 2 else 0.99
        qz = fc.quantize(step, fc.k1, fc.leakage)
        rec, info = fc.record(qz, step)
    X = fc.X
    if ctx.motion is not None:  # err2 of the frames with the motion removed (what the budget aimed at)
        err2 = input_error2(ctx, fc.X, Xhat)
        local = np.arange(job.start, job.start + fc.T)  # the figures below: the input's, motion put back
        X, Xhat = apply_motion(fc.X, ctx.motion, local), apply_motion(Xhat, ctx.motion, local)
    acc = ErrorAccumulator()  # the report's figures of the decoded fragment over the input's vertices
    acc.add(restore_input_order(X, ctx, removed), restore_input_order(Xhat, ctx, removed))
    return rec, info, qz, step, err2, acc.state()


def _fragment_report(fc: FragmentCoder, job: Job, rec, info, qz, step, err2, log, errors) -> dict:
    return {
        "index": int(job.index),
        "frames": [int(job.start), int(job.start) + fc.T],
        "bytes": len(rec),
        "step": float(step),
        "planes": info["planes"],
        "rows": info["rows"],
        "klt_columns": int(qz.tq.shape[1]) if qz.tq is not None else None,
        "shapes": fc.r,
        "sizes": info["sizes"],
        "err2": err2,
        "den": fc.den,
        "kg": 100.0 * np.sqrt(err2 / fc.den) if fc.den > 0 else (0.0 if err2 == 0 else float("inf")),
        "at_coarsest": bool(log.get("coarsest", False)),
        "rate_search": log,
        "seconds": fc.seconds,
        "errors": errors,
        **({"corrected_frames": [int(job.start) + int(f) for f in sorted(info.get("corrected", {}))]}
           if fc.ctx.corrections else {}),
        **_worst_frame(job, errors),
    }


def _worst_frame(job: Job, errors: dict | None) -> dict:
    """``{"worst_frame": [frame, its KG]}`` of a decoded fragment (the file's frame number), or nothing."""
    if not errors or not errors["per_frame"]:
        return {}
    k = int(np.argmax(errors["per_frame"]))
    return {"worst_frame": [int(job.start) + k, float(errors["per_frame"][k])]}


def encode_job(ctx: FragmentContext, job: Job, frames, removed):
    """A fragment coded and checked: the unit of work of the second pass (``parallel.run_ordered``;
    importable by worker processes)."""
    return encode_fragment(ctx, job, frames, removed)


def curve_job(ctx: FragmentContext, job: Job, frames, removed) -> dict:
    """A fragment's error curve (``rate.KGTarget.error_curve``): the unit of work of the global rate
    control's first pass; its coder is kept for the second."""
    with gft.single_thread():
        return ctx.rate.error_curve(coder_for(ctx, job, frames, removed, keep=True))


def limit_job(ctx: FragmentContext, job: Job, frames, removed) -> dict:
    """A fragment the per-frame bound limits, measured exactly in the first pass
    (``rate.KGTarget.limit_point`` from ``job.budget2``); its coder is kept for the second."""
    with gft.single_thread():
        return ctx.rate.limit_point(coder_for(ctx, job, frames, removed, keep=True), job.budget2)


__all__ = [
    "CODER_CACHE_BYTES",
    "EncodeMemo",
    "FragmentCoder",
    "FragmentContext",
    "Job",
    "QuantizedFragment",
    "context_token",
    "curve_job",
    "derived_context",
    "encode_fragment",
    "encode_job",
    "least_squares_weights",
    "weights_and_products",
    "limit_job",
    "quantize_weights",
    "weight_leakage",
    "weights_of",
]
