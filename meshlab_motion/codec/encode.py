"""The encoder: frames -> temporal fragments -> per fragment (GFT x time) coefficients -> quantized -> file.

The sequence is cut into contiguous fragments (``fragments.py``: at the motion or at equal lengths, at
most ``fragment_frames`` frames each). What every fragment shares is stored once: names, connectivity,
cleaning map, spatial segmentations (the decoder rebuilds their GFT bases), attributes, and optionally
a few *shapes* (``shapes=r``: the top principal shapes of a frame sample in the GFT domain; every
fragment then codes its weights on them and the residual). Each fragment is coded on its own (its own
temporal KLT, quantization step, probability tables and bit-planes), so fragments are independent
jobs: :func:`encode_stream` runs them in this process, in ``workers`` local processes or on a Dask
cluster (``scheduler``) with byte-identical output, and writes the file as they come back.

Rate control (one of; see ``docs/codec.md``):

* ``step``: the quantization step, in coordinate units of the orthonormal transform domain, for every
  fragment;
* ``quality``: ``step = bbox_diagonal * 2**-quality`` (default ``DEFAULT_QUALITY``; the box of every
  frame, from one pass over them);
* ``target_kg``: the decoded file has KG error <= the target over the input's vertices. With
  ``rate_scope="global"`` (default) a first pass measures every fragment's error curve, one common
  step makes the errors add up to the target, and each fragment's error at that step is its budget
  (equal slope: the cheapest way to a total error); ``"fragment"``: every fragment meets the target on
  its own frames (one pass). Per fragment, a secant search in quality (``_search``) measures the error
  in the orthonormal transform domain (no inverse transform per step; only the few merged-duplicate
  vertices of the cleaning in the vertex domain): first *estimated* on the coefficient columns of most
  energy and a strided sample of the others (``FragmentCoder.estimate_error2``; the first pass's
  curves use the estimate alone), then exactly with a fused kernel (``quantize.quantization_error2``)
  to the final resolution; the GFT, the temporal KLT, the shape weights and the KG denominator are
  computed once per fragment (and kept from the first pass for the second while they fit in
  ``CODER_CACHE_BYTES``), the temporal bases cached by (columns, precision); the KLT columns are chosen
  on estimated coded sizes; the fragment is decoded once at the end to check.
* ``target_bpvf``: the whole file holds at most ``target_bpvf`` bits per vertex per frame: every
  fragment gets the bytes of its frames' share after the side information, and takes the finest step
  that fits.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..sequence import Animation, restore_input_order
from . import fragments as fr
from .bitstream import (
    BASIS_GFT_COMBINATORIAL,
    CODER_BITPLANE_CONTEXT,
    FRAGMENT_HEAD_SIZE,
    MAX_KLT_FRAMES,
    SECTION_ATTRIBUTES,
    SECTION_CLEANING,
    SECTION_CONNECTIVITY,
    SECTION_HEADER,
    SECTION_LABELS,
    SECTION_NAMES,
    SECTION_NAMES_BY_ID,
    SECTION_SHAPES,
    TABLE_ENTRY_SIZE,
    TEMPORAL_DCT,
    TEMPORAL_KLT,
    TEMPORAL_NONE,
    TRAILER_SIZE,
    ContainerWriter,
    FragmentHead,
    SequenceHeader,
    pack_fragment,
    pack_sequence_header,
    write_container,
)
from .connectivity import encode_faces
from .entropy import write_uvarints
from .quantize import dequantize, quantization_error2, quantization_error2_parts, quantize
from .records import (
    encode_cleaning,
    encode_names,
    encode_planes_block,
    encode_segmentations,
    encode_temporal_block,
    encode_weights,
    weights_value,
)
from .transform import (
    derive_clean_faces,
    forward_spatial,
    klt_basis,
    klt_bits,
    klt_quantize,
    layout_of,
    temporal_basis,
)

DEFAULT_QUALITY = 11.0

#: Method parameters ``compress -o`` uses unless given: one temporal cluster (one temporal KLT per
#: fragment compacts the motion better than three clusters), one k-means segment split into connected
#: pieces of at most 1000 vertices. Measured with benchmarks/rd.py (version 1, one block): horse-gallop
#: 1.485 bpvf at KG 0.2 %, cow 1.866 bpvf at KG 0.5 %, against 2.119 and 2.138 with the method's defaults.
RECOMMENDED_PARAMS = {"clusters": 1, "segments": 1, "max_segment_vertices": 1000}

#: Longest fragment (frames). Measured in benchmarks/fragments.py: see docs/codec.md.
DEFAULT_FRAGMENT_FRAMES = 64
#: Where fragment boundaries go: "motion" (curvature/torsion) or "fixed" (equal lengths). Equal lengths
#: measured as small or smaller on the tuning sequences and need no pass over the frames before coding.
DEFAULT_BOUNDARIES = "fixed"
#: Most shared shapes (0: none); whether they are used and their precision is chosen by measured size
#: on the first fragment. Measured in benchmarks/fragments.py: see docs/codec.md.
DEFAULT_SHAPES = 32
#: ``target_kg`` over the whole file with a common step ("global", two passes) or per fragment.
RATE_SCOPES = ("global", "fragment")
DEFAULT_RATE_SCOPE = "global"


def header_fraction(x: float) -> float:
    """``x`` as the header stores it (a multiple of 2**-16): encoder and decoder use this value."""
    return round(float(x) * 65536) / 65536


DEFAULT_ROUNDING = header_fraction(0.15)
DEFAULT_BIAS = header_fraction(0.45)
TEMPORAL_IDS = {"klt": TEMPORAL_KLT, "dct": TEMPORAL_DCT, "none": TEMPORAL_NONE}
DEFAULT_TEMPORAL = "klt"
#: Leakage budgets tried besides ``transform.KLT_LEAKAGE`` once the KLT columns are chosen.
KLT_LEAKAGE_CHOICES = (0.3, 0.6)
#: Besides the shapes that alone rebuild the sampled frames at the target KG, finer ones (at this
#: fraction of it) are tried: when the target is met only just, many fragments code a plane of residual,
#: which costs more than finer shapes (measured on the tuning sequences).
SHAPES_KG_MARGIN = 0.95
#: Rate searches estimate the error on about this many columns of a fragment's ``(T, 3N)`` coefficients
#: (every ``3N // SUBSAMPLE_COLUMNS``-th, all rows) before measuring it exactly at the end.
SUBSAMPLE_COLUMNS = 4096
#: Quality (``log2(diag / step)``) resolution of the KG step searches: the step of the first search
#: (all KLT columns, where the columns are chosen), of the estimate, and of the exact boundary.
KG_TOLERANCES = (1 / 8, 1 / 128, 1 / 512)
#: Shape weights are quantized so that their error moves at most this fraction of the shapes'
#: quantization noise into a frame.
WEIGHT_LEAKAGE = 0.2


# ---------------------------------------------------------------------------------------------------
# what a fragment job receives
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rate:
    """Rate control of a fragment: ``kind`` "step" (``value`` = step), "kg" (target percent) or
    "bytes" (``value`` = bytes per frame of the fragment's record)."""

    kind: str
    value: float


@dataclass(frozen=True, eq=False)
class FragmentContext:
    """Everything a fragment job needs besides its frames (picklable, sent once per worker).

    ``token`` identifies it: a worker builds the bases, shapes and duplicate rows once per token.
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
    rate: Rate
    shapes_q: np.ndarray | None = None  # (r, N, 3) int64 quantized shapes
    shapes_step: float = 0.0
    klt_search: bool = True
    bases_token: str = ""  # identifies faces + segmentations: contexts sharing it share their bases


_STATES: dict = {}  # token -> SharedState (at most 2 kept)
_BASES: dict = {}  # bases token -> {segmentation: bases} (one kept: a process codes one file at a time)


def shared_state(ctx: FragmentContext):
    """The decoder's :class:`~meshlab_motion.codec.decode.SharedState` for ``ctx`` (cached per token)."""
    from .decode import SharedState

    st = _STATES.get(ctx.token)
    if st is None:
        shapes = None
        if ctx.shapes_q is not None:
            shapes = dequantize(ctx.shapes_q, ctx.shapes_step, ctx.rounding, ctx.bias, 0)
        key = ctx.bases_token or ctx.token
        if key not in _BASES:
            _BASES.clear()
            _BASES[key] = {}
        st = SharedState(ctx.n_vertices, ctx.faces, list(ctx.segment_labels), shapes, _BASES[key])
        keep = ctx.to_clean >= 0
        st.multiplicity = np.bincount(ctx.to_clean[keep], minlength=ctx.n_vertices)
        if len(_STATES) >= 2:
            _STATES.clear()
        _STATES[ctx.token] = st
    return st


#: The global rate control's first pass keeps the fragments' coders (their transforms) for the second
#: while they hold at most this many bytes in all (the first fragments of a long sequence).
CODER_CACHE_BYTES = 256 << 20
_CODERS: dict = {}  # (context token, fragment, frames digest) -> FragmentCoder
_SPATIAL: dict = {}  # "key": (bases token, segmentation, frames digest), "C": its GFT coefficients


def _coder(ctx: FragmentContext, index, first, frames, removed, segmentation, keep: bool):
    """A FragmentCoder for these frames: the one the first pass kept (taken out of the cache) or a new
    one; ``keep``: keep it for the next pass if the cache has room."""
    X = np.ascontiguousarray(frames, dtype=np.float64)
    h = hashlib.blake2b(digest_size=20)
    for a in (X, np.ascontiguousarray(removed, dtype=np.float64)):
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    digest = h.digest()
    key = (ctx.token, int(index), int(first), int(segmentation), digest)
    for k in [k for k in _CODERS if k[0] != ctx.token]:  # another file: forget its coders
        del _CODERS[k]
    fc = _CODERS.pop(key, None)
    if fc is None:
        fc = FragmentCoder(ctx, index, first, X, removed, segmentation, digest)
    if keep:
        fc._yb = None
        size = fc.nbytes()
        if size + sum(c.nbytes() for c in _CODERS.values()) <= CODER_CACHE_BYTES:
            _CODERS[key] = fc
    return fc


def _dup_rows(st, g: int):
    """Vertices counted more than once in the input (merged duplicates) and, per vertex, the GFT row
    mapping its segment's coefficients to its position: ``[(vertex, weight m-1, start, U row)]``."""
    if g not in st.dup_rows:
        dup = np.flatnonzero(st.multiplicity > 1)
        rows = []
        if dup.size:
            start = 0
            for b in st.bases_of(g):
                loc = np.flatnonzero(np.isin(b.vertices, dup))
                for li in loc:
                    v = int(b.vertices[li])
                    rows.append((v, float(st.multiplicity[v] - 1), start, b.U[li].copy()))
                start += b.size
        st.dup_rows[g] = rows
    return st.dup_rows[g]


# ---------------------------------------------------------------------------------------------------
# one fragment
# ---------------------------------------------------------------------------------------------------


@dataclass
class _Quantized:
    Q: np.ndarray  # (T, N, 3) int64, zero rows after ``rows``
    rows: int
    tq: np.ndarray | None  # (T, k1) KLT columns sent
    tbits: np.ndarray | None
    B: np.ndarray | None  # (T, T) the encoder's orthonormal temporal basis


def least_squares_weights(Z: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Least-squares weights ``A (m, r)`` of rows ``C (m, D)`` on shapes ``Z (r, D)`` (``C ~ A Z``).

    Normal equations with a Cholesky factor of the Gram matrix of the non-zero shapes (the weights are
    quantized and sent, so the encoder may solve them any way; a zero shape -- coarsely quantized --
    gets weight 0, as the minimum-norm solution gives it); ``lstsq`` when that matrix is ill-conditioned.
    """
    import scipy.linalg

    G = Z @ Z.T
    d = np.diag(G)
    live = np.flatnonzero(d > 0)
    A = np.zeros((C.shape[0], Z.shape[0]))
    if live.size == 0:
        return A
    Gl = G[np.ix_(live, live)]
    try:
        cf = scipy.linalg.cho_factor(Gl, lower=False, check_finite=False)
        L = np.abs(np.diag(cf[0]))
        if L.min() > 1e-6 * L.max():  # condition number below about 1e12
            A[:, live] = scipy.linalg.cho_solve(cf, Z[live] @ C.T, check_finite=False).T
            return A
    except np.linalg.LinAlgError:
        pass
    return np.linalg.lstsq(Z.T, C.T, rcond=None)[0].T


def quantize_weights(A: np.ndarray, Z: np.ndarray, step_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer shape weights ``(T, r)`` and column exponents ``(r,)`` of weights ``A (T, r)`` on shapes
    ``Z (r, D)`` quantized with ``step_z``: column j has precision ``2**e_j <= sqrt(WEIGHT_LEAKAGE * D)
    * step_z / |Z_j|``."""
    norms = np.sqrt(np.einsum("ij,ij->i", Z, Z))
    delta = np.sqrt(WEIGHT_LEAKAGE * Z.shape[1]) * step_z / np.maximum(norms, 1e-300)
    e = np.clip(np.floor(np.log2(delta)), -60, 60).astype(np.int64)
    return np.round(A / np.exp2(e)[None, :]).astype(np.int64), e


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
    """

    def __init__(
        self, ctx: FragmentContext, index: int, first: int, frames, removed, segmentation: int, digest=None
    ):
        t0 = time.perf_counter()
        self.ctx, self.index, self.first, self.g = ctx, int(index), int(first), int(segmentation)
        self.state = st = shared_state(ctx)
        X = np.asarray(frames, dtype=np.float64)
        self.X = X
        self.T, N = X.shape[:2]
        self.bases = st.bases_of(self.g)
        # the GFT coefficients of the last frames seen (the shapes' pilot fragment is coded 3 or 4 times)
        skey = (ctx.bases_token or ctx.token, self.g, digest) if digest is not None else None
        if skey is not None and _SPATIAL.get("key") == skey:
            C = _SPATIAL["C"]
        else:
            C = forward_spatial(X, self.bases)
            if skey is not None:
                C.setflags(write=False)
                _SPATIAL.update(key=skey, C=C)
        D = 3 * N
        self.r = 0
        self.wq = self.we = None
        if st.shapes is not None and self.g == 0:
            Z = st.shapes.reshape(st.shapes.shape[0], D)
            norms = np.sqrt(np.einsum("ij,ij->i", Z, Z))
            use = norms > 0
            self.r = int(np.flatnonzero(use)[-1]) + 1 if use.any() else 0
        if self.r:
            Z = st.shapes[: self.r].reshape(self.r, D)
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):
                A = least_squares_weights(Z, C.reshape(self.T, D))  # (T, r)
            self.wq, self.we = quantize_weights(A, Z, ctx.shapes_step)
            Ahat = weights_value(self.wq, self.we)
            with threadpool_limits(1):
                C = C - (Ahat @ Z).reshape(C.shape)
        self.R = C
        self.tid = ctx.temporal
        self.V = self.energies = None
        if self.tid == TEMPORAL_KLT:
            self.V, self.energies = klt_basis(C)
            self.Y = None
        elif self.tid == TEMPORAL_DCT:
            import scipy.fft

            self.Y = scipy.fft.dct(C, type=2, norm="ortho", axis=0, workers=1)
        else:
            self.Y = C
        # KG denominator over the input's vertices (removed ones included)
        Xin = restore_input_order(X, ctx, removed)
        self.den = float(((Xin - Xin.mean(axis=1, keepdims=True)) ** 2).sum())
        lo, hi = X.reshape(-1, 3).min(axis=0), X.reshape(-1, 3).max(axis=0)
        self.diag = max(float(np.linalg.norm(hi - lo)), 1e-300)
        self.k1 = self.T
        self.leakage = None
        self._bases_cache: dict = {}
        self._yb = None  # (basis key, Yb): the last full product B.T @ R
        self._weights_bytes = None
        # what the searches estimate the error on: the columns of the (T, 3N) coefficients of most energy
        # (the temporal basis is orthonormal: a column keeps its energy), measured, and a deterministic
        # strided sample of the others (see estimate_error2)
        Dc = 3 * N
        n_top = SUBSAMPLE_COLUMNS // 4
        stride = max(1, (Dc - n_top) // (SUBSAMPLE_COLUMNS - n_top))
        if stride > 1 and stride % 3 == 0:  # every coordinate sampled
            stride += 1
        self.stride = stride
        self._sub = None
        if stride > 1:
            src = (self.R if self.tid == TEMPORAL_KLT else self.Y).reshape(self.T, Dc)
            energy = np.einsum("tj,tj->j", src, src)
            top = np.sort(np.argpartition(-energy, n_top)[:n_top])
            rest = np.ones(Dc, dtype=bool)
            rest[top] = False
            rest = np.flatnonzero(rest)
            cols = rest[stride // 2 :: stride]
            self._sub = (
                np.ascontiguousarray(src[:, top]),
                np.ascontiguousarray(src[:, cols]),
                rest.size / cols.size,
                float(energy[rest].sum()),
                float(energy[cols].sum()),
            )
        self.seconds = {"prepare": time.perf_counter() - t0}

    # -- quantization and error -------------------------------------------------------------------

    def quantize(self, step: float, k1: int | None = None, leakage=None) -> _Quantized:
        rnd = self.ctx.rounding
        T = self.T
        if self.tid != TEMPORAL_KLT:
            return _Quantized(quantize(self.Y, step, rnd), T, None, None, None)
        key, bits, q, B = self._basis(step, k1, leakage)
        k1 = q.shape[1]
        Yb = self._product(key, B)
        Q = quantize(Yb, step, rnd)
        nz = np.flatnonzero(np.abs(Q).reshape(T, -1).max(axis=1) > 0)
        rows = int(nz[-1]) + 1 if nz.size else 1
        k = min(k1, rows)
        qz = _Quantized(Q, rows, q[:, :k], bits[:k], B)
        qz.Yb = Yb
        return qz

    def nbytes(self) -> int:
        """Bytes of the arrays held."""
        arrays = [self.X, self.R, self.Y, self.V, *(self._sub[:2] if self._sub else ())]
        if self._yb is not None:
            arrays.append(self._yb[1])
        return sum(a.nbytes for a in arrays if a is not None)

    def _basis(self, step: float, k1=None, leakage=None):
        """The KLT basis at ``step``: ``(key, bits, quantized columns (T, k1), B (T, T))``, cached."""
        T = self.T
        k1 = min(self.k1 if k1 is None else int(k1), T)
        bits = klt_bits(self.energies[:k1], step, self.R.shape[1] * 3, leakage)
        key = (k1, bits.tobytes())
        if key not in self._bases_cache:
            q = klt_quantize(self.V[:, :k1], bits)
            self._bases_cache[key] = (q, temporal_basis(q, bits, T, T))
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
        """Squared error of the fragment at ``step`` estimated on the column subsample (scaled to every
        column; the merged duplicates' extra weight left out): what the searches use before the exact
        measure."""
        if self._sub is None:
            return self.exact_error2(step, k1, leakage)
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
        if _dup_rows(self.state, self.g):
            return self.error2(self.quantize(step, k1, leakage), step)
        if self.tid == TEMPORAL_KLT:
            key, _, _, B = self._basis(step, k1, leakage)
            Y = self._product(key, B)
        else:
            Y = self.Y
        return quantization_error2(Y, step, self.ctx.rounding, self.ctx.bias)

    def error2(self, qz: _Quantized, step: float) -> float:
        """Squared error over the input's vertices of the decoded fragment (transform domain)."""
        Y = qz.Yb if self.tid == TEMPORAL_KLT else self.Y
        E = Y - dequantize(qz.Q, step, self.ctx.rounding, self.ctx.bias, 0)
        err = float(np.einsum("ijk,ijk->", E, E))
        rows = _dup_rows(self.state, self.g)
        if rows:
            T = self.T
            for _v, w, start, u in rows:
                Es = E[:, start : start + u.size, :]  # (T, n, 3) coefficient errors of the segment
                if self.tid == TEMPORAL_KLT:
                    Es = (qz.B @ Es.reshape(T, -1)).reshape(Es.shape)
                elif self.tid == TEMPORAL_DCT:
                    import scipy.fft

                    Es = scipy.fft.idct(Es, type=2, norm="ortho", axis=0, workers=1)
                ev = np.einsum("n,tnk->tk", u, Es)
                err += w * float(np.einsum("tk,tk->", ev, ev))
        return err

    def record(self, qz: _Quantized, step: float) -> tuple[bytes, dict]:
        """The fragment record and its sizes."""
        t = time.perf_counter()
        Qr = qz.Q[: qz.rows]
        P, index, chunks = encode_planes_block(Qr, layout_of(self.bases, qz.rows))
        weights = encode_weights(self.wq, self.we) if self.r else b""
        temporal = encode_temporal_block(qz.tq, qz.tbits, qz.rows) if self.tid == TEMPORAL_KLT else b""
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
        )
        rec = pack_fragment(head, side, chunks)
        self.seconds["coding"] = self.seconds.get("coding", 0.0) + time.perf_counter() - t
        sizes = {
            "fragment heads": FRAGMENT_HEAD_SIZE,
            "weights": len(weights),
            "temporal": len(temporal),
            "index": len(index),
            "coefficients": len(chunks),
        }
        return rec, {"planes": P, "rows": qz.rows, "sizes": sizes}

    def size(self, step: float, k1=None, leakage=None) -> int:
        return len(self.record(self.quantize(step, k1, leakage), step)[0])

    def estimated_size(self, step: float, k1=None, leakage=None) -> int:
        """:meth:`size` with the chunks' sizes estimated (``bitplane.estimate_planes``: the same plane
        levels, each chunk its information content; an ANS stream comes within a few words of it) and
        the side information exact: what the KLT choices compare (about 4 times faster than coding)."""
        from . import bitplane

        qz = self.quantize(step, k1, leakage)
        _, levels, sizes = bitplane.estimate_planes([qz.Q[: qz.rows]], [layout_of(self.bases, qz.rows)])
        chunks = sizes[:, 0]
        lev = bitplane.pack_levels(levels)
        index = (
            len(write_uvarints([bitplane.N_CONTEXTS, len(lev)]))
            + len(lev)
            + len(write_uvarints(chunks.tolist()))
            + 4 * int(np.count_nonzero(chunks))
        )
        if self._weights_bytes is None:
            self._weights_bytes = len(encode_weights(self.wq, self.we)) if self.r else 0
        temporal = len(encode_temporal_block(qz.tq, qz.tbits, qz.rows)) if self.tid == TEMPORAL_KLT else 0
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


def _boundary(ok, q0: float, ok_above: bool, log: list, *, lo=0.0, hi=40.0, iters=8, d0=2.0):
    """Bisection in quality ``q`` (``step = diag * 2**-q``) for a monotone predicate.

    ``ok_above``: ``ok(q)`` holds for every q above the boundary (KG target) -- else below it (rate
    target). Returns the q on the ok side of the boundary closest to it, or None if never ok.
    """
    d = d0 if ok_above else -d0  # direction towards "ok"
    q = q0
    first = ok(q)
    log.append([q, first])
    good_q, bad_q = (q, None) if first else (None, q)
    walk = -d if first else d
    while (bad_q if first else good_q) is None:
        q += walk
        if not lo <= q <= hi:
            return good_q
        g = ok(q)
        log.append([q, g])
        if g:
            good_q = q
        else:
            bad_q = q
    for _ in range(iters):
        mid = 0.5 * (good_q + bad_q)
        g = ok(mid)
        log.append([mid, g])
        if g:
            good_q = mid
        else:
            bad_q = mid
    return good_q


def _search(g, q0: float, tol: float, log: list, *, lo=0.0, hi=40.0, max_evals=32):
    """The smallest quality ``q`` (to ``tol``) with ``g(q) <= 0``, for ``g`` decreasing in ``q``.

    ``g`` is the log of error over its budget (about ``-2 ln 2`` per unit of ``q`` at fine steps): a
    secant (regula falsi) search in ``q`` that aims just beside the estimated root, so it usually ends
    in two or three evaluations once near it. Until both sides are known, every further evaluation on
    the same side moves at least 4 times farther (a flat error -- everything in the zero bin -- still
    brackets quickly); once bracketed, bisection after 3 secant steps. Returns the ok ``q`` closest to a
    non-ok one within ``tol`` (or the best ok one after ``max_evals``), None if no ok ``q`` was found in
    ``[lo, hi]``.
    """
    slope0 = -2.0 * np.log(2.0)
    good = bad = None  # (q, g) closest to the boundary on each side
    pts: list = []

    def ev(q):
        nonlocal good, bad
        v = float(g(q))
        log.append([float(q), v <= 0])
        pts.append((q, v))
        if v <= 0:
            if good is None or q < good[0]:
                good = (q, v)
            if bad is not None and bad[0] >= q:  # not monotone: forget the contradicted side
                bad = None
        else:
            if bad is None or q > bad[0]:
                bad = (q, v)
            if good is not None and good[0] <= q:
                good = None

    ev(float(q0))
    bracketed = 0
    while True:
        if good is not None and bad is not None and good[0] - bad[0] <= tol:
            return good[0]
        if len(pts) >= max_evals:
            return None if good is None else good[0]
        if good is not None and bad is not None:
            w = good[0] - bad[0]
            bracketed += 1
            if w <= 2 * tol or bracketed > 3:
                q = 0.5 * (good[0] + bad[0])
            else:
                r = bad[0] + w * bad[1] / (bad[1] - good[1]) if np.isfinite(good[1]) else good[0] - tol
                q = r + 0.5 * tol if good[0] - r > r - bad[0] else r - 0.5 * tol
                q = min(max(q, bad[0] + 0.25 * tol), good[0] - 0.25 * tol)
        else:
            p = good if good is not None else bad
            s = slope0
            if len(pts) >= 2 and pts[-1][0] != pts[-2][0] and all(np.isfinite(v) for _, v in pts[-2:]):
                est = (pts[-1][1] - pts[-2][1]) / (pts[-1][0] - pts[-2][0])
                if est < 0:
                    s = min(max(est, 4 * slope0), slope0 / 64)  # flat: nearly everything in the zero bin
            r = p[0] - p[1] / s if np.isfinite(p[1]) else p[0] - 4.0
            same = 0
            while same < len(pts) and (pts[-1 - same][1] <= 0) == (bad is None):
                same += 1
            move = min(tol * 4.0 ** (same - 1), 4.0)
            if bad is None:  # only ok points: look for a non-ok one below
                q = max(min(r - 0.5 * tol, p[0] - move), p[0] - 4.0, lo)
            else:
                q = min(max(r + 0.5 * tol, p[0] + move), p[0] + 4.0, hi)
            if q == p[0]:  # at the end of the range
                return None if good is None else good[0]
        ev(q)


def _kg_ratio(e2: float, goal: float) -> float:
    """``log(e2 / goal)`` (-inf for no error): the function the KG searches find the root of."""
    return float(np.log(e2 / goal)) if e2 > 0 else -np.inf


def _input_error2(ctx: FragmentContext, X: np.ndarray, Xhat: np.ndarray) -> float:
    """Squared error over the input's vertices (merged duplicates counted as often as listed,
    removed vertices exact)."""
    D = X - Xhat
    e = np.einsum("tnk,tnk->n", D, D)
    keep = ctx.to_clean >= 0
    m = np.bincount(ctx.to_clean[keep], minlength=X.shape[1])
    return float((e * m).sum())


def encode_fragment(
    ctx: FragmentContext,
    index: int,
    first: int,
    frames,
    removed,
    segmentation: int = 0,
    verify: bool = True,
    target2: float | None = None,
):
    """Code one fragment: returns ``(record bytes, report dict)``.

    The report holds the fragment's ``frames`` [first, stop), ``bytes``, ``step``, ``planes``, KLT
    choices, ``err2`` / ``den`` (squared error and KG denominator of the decoded record over the
    input's vertices), ``kg`` and seconds. ``verify=False`` skips the decoding check (the errors are
    then the transform-domain ones). ``target2`` (rate "kg" only): the fragment's budget of squared
    error over the input's vertices instead of ``(target / 100)**2 * den`` (the global rate control).
    """
    from .. import gft

    with gft.single_thread():  # the products are small: threads only cost (and workers share cores)
        return _encode_fragment(ctx, index, first, frames, removed, segmentation, verify, target2)


def _encode_fragment(ctx, index, first, frames, removed, segmentation, verify, target2):
    from .decode import decode_fragment

    t0 = time.perf_counter()
    fc = _coder(ctx, index, first, frames, removed, segmentation, keep=False)
    rate = ctx.rate
    log: dict = {}
    if rate.kind == "step":
        step = float(rate.value)
        fc.choose_klt(step, log)
    elif rate.kind == "kg":
        if target2 is None:
            target2 = (rate.value / 100.0) ** 2 * fc.den * (1.0 - BUDGET_MARGIN)
        evals = log.setdefault("kg_evaluations", [])
        # a budget from the global pass may equal an error measured otherwise to the last bits (a
        # fragment the shapes rebuild: every value in the zero bin): within the check's tolerance is ok
        goal2 = target2 * (1.0 + ROUNDING_TOLERANCE)

        def ratio(measure, k1=None, leak=None):
            def g(q):
                e2 = measure(fc.diag * 2.0**-q, k1, leak)
                evals.append([q, 100.0 * np.sqrt(e2 / fc.den), measure == fc.exact_error2])
                return _kg_ratio(e2, goal2)

            return g

        if fc.den <= 0:  # every frame a single point: code finely
            step = fc.diag * 2.0**-30
            fc.choose_klt(step, log)
        else:
            # the step with every KLT column (estimated), the columns chosen there, then the boundary
            # with them: estimated, then measured exactly from there
            tol_cols, tol_est, tol_exact = KG_TOLERANCES
            steps = log.setdefault("kg_steps", [])
            q = _search(ratio(fc.estimate_error2), DEFAULT_QUALITY, tol_cols, steps)
            if q is None:
                raise ParameterError(
                    f"fragment {index}: target KG {rate.value} cannot be reached even at the finest step"
                )
            fc.choose_klt(fc.diag * 2.0**-q, log)
            if fc.stride > 1:
                q = _search(ratio(fc.estimate_error2, fc.k1, fc.leakage), q, tol_est, steps) or q
            q = _search(ratio(fc.exact_error2, fc.k1, fc.leakage), q, tol_exact, steps)
            if q is None:
                raise ParameterError(
                    f"fragment {index}: target KG {rate.value} cannot be reached even at the finest step"
                )
            step = fc.diag * 2.0**-q
    elif rate.kind == "bytes":
        budget = int(np.floor(rate.value * fc.T))
        fc.choose_klt(fc.diag * 2.0**-DEFAULT_QUALITY, log)
        evals = log.setdefault("size_evaluations", [])

        def fits(q):
            n = fc.size(fc.diag * 2.0**-q, fc.k1, fc.leakage)
            evals.append([q, n])
            return n <= budget

        q = _boundary(fits, DEFAULT_QUALITY, False, log.setdefault("size_steps", []), iters=6)
        if q is None:
            raise ParameterError(
                f"fragment {index} (frames {first}..{first + fc.T - 1}): {budget} bytes cannot hold it "
                "even at the coarsest step"
            )
        step = fc.diag * 2.0**-q
    else:  # pragma: no cover - built by encode_stream
        raise ParameterError(f"unknown rate control {rate.kind!r}")
    qz = fc.quantize(step, fc.k1, fc.leakage)
    rec, info = fc.record(qz, step)
    # decode the record exactly as a reader will, for the report (and the KG target's guarantee)
    what = f"fragment {index}"
    err2 = fc.error2(qz, step)  # without verify: the transform-domain measure
    tries = 0
    while verify:
        Xhat = decode_fragment(fc.state, rec, what)[0]
        err2 = _input_error2(ctx, fc.X, Xhat)
        if rate.kind != "kg" or fc.den <= 0 or err2 <= target2 * (1.0 + ROUNDING_TOLERANCE):
            break
        # the bisection measured the same error in the transform domain: only rounding lands here
        tries += 1
        step *= 0.9 if tries > 2 else 0.99
        qz = fc.quantize(step, fc.k1, fc.leakage)
        rec, info = fc.record(qz, step)
    errors = None
    if verify:  # the report's figures of the decoded fragment over the input's vertices
        from ..metrics import ErrorAccumulator

        acc = ErrorAccumulator()
        acc.add(restore_input_order(fc.X, ctx, removed), restore_input_order(Xhat, ctx, removed))
        errors = acc.state()
    fc.seconds["total"] = time.perf_counter() - t0
    report = {
        "index": int(index),
        "frames": [int(first), int(first) + fc.T],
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
        "rate_search": log,
        "seconds": fc.seconds,
        "errors": errors,
    }
    return rec, report


def _encode_job(ctx: FragmentContext, job: tuple, frames, removed):
    """The unit of work run by :mod:`~meshlab_motion.codec.jobs` (importable by worker processes)."""
    index, first, _stop, g, target2 = job
    return encode_fragment(ctx, index, first, frames, removed, g, target2=target2)


#: Error budgets are this much below the KG target, and a decoded fragment may exceed its budget by
#: ``ROUNDING_TOLERANCE`` (float rounding between the transform-domain measure and the decoder), so the
#: file stays within the target.
BUDGET_MARGIN = 1e-7
ROUNDING_TOLERANCE = 1e-9
#: Global rate control: each fragment's squared error is measured at steps ``2**d`` times the step of
#: its own KG target, ``d`` in this grid (a common step of the file lies within their range).
CURVE_GRID = tuple(np.arange(-1.5, 1.51, 0.5))


def _curve_job(ctx: FragmentContext, job: tuple, frames, removed) -> dict:
    """Pass 1 of the global rate control: the fragment's squared error (transform domain, all KLT
    columns) at a grid of steps around the step of its own KG target, and its KG denominator."""
    from .. import gft

    with gft.single_thread():
        return _curve(ctx, job, frames, removed)


def _curve(ctx: FragmentContext, job: tuple, frames, removed) -> dict:
    index, first, _stop, g, _ = job
    fc = _coder(ctx, index, first, frames, removed, g, keep=True)
    if fc.den <= 0:
        return {"den": 0.0, "log_steps": [], "log_err2": []}
    target2 = (ctx.rate.value / 100.0) ** 2 * fc.den
    q = _search(lambda x: _kg_ratio(fc.estimate_error2(fc.diag * 2.0**-x), target2), DEFAULT_QUALITY,
                KG_TOLERANCES[0], [])
    if q is None:
        raise ParameterError(
            f"fragment {index}: target KG {ctx.rate.value} cannot be reached even at the finest step"
        )
    ls = np.log2(fc.diag) - q + np.asarray(CURVE_GRID)
    e2 = [fc.estimate_error2(2.0**x) for x in ls]
    return {"den": fc.den, "log_steps": ls.tolist(), "log_err2": np.log(np.maximum(e2, 1e-300)).tolist()}


def common_step_budgets(curves: list[dict], target: float) -> tuple[float, list[float | None]]:
    """The common step ``s*`` at which the fragments' squared errors add up to the KG target over the
    whole file, and each fragment's error at ``s*`` (its budget; None for degenerate fragments).

    Each curve is interpolated linearly in (log2 step, log error), extended by its end slopes.
    """
    den = sum(c["den"] for c in curves)
    goal = (target / 100.0) ** 2 * den * (1.0 - BUDGET_MARGIN)
    live = [c for c in curves if c["den"] > 0]

    def at(c, x):
        xs, ys = np.asarray(c["log_steps"]), np.asarray(c["log_err2"])
        if x <= xs[0]:
            y = ys[0] + (x - xs[0]) * (ys[1] - ys[0]) / (xs[1] - xs[0])
        elif x >= xs[-1]:
            y = ys[-1] + (x - xs[-1]) * (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
        else:
            y = np.interp(x, xs, ys)
        return float(np.exp(y))

    lo = min(c["log_steps"][0] for c in live)
    hi = max(c["log_steps"][-1] for c in live)
    for _ in range(60):  # total error grows with the step: bisection in log2(step)
        mid = 0.5 * (lo + hi)
        if sum(at(c, mid) for c in live) <= goal:
            lo = mid
        else:
            hi = mid
    return 2.0**lo, [at(c, lo) if c["den"] > 0 else None for c in curves]


# ---------------------------------------------------------------------------------------------------
# the file
# ---------------------------------------------------------------------------------------------------


def input_kg(anim: Animation, frames: np.ndarray) -> float:
    """KG error (percent) of cleaned ``frames`` against ``anim``, over the vertices of the input files
    (``sequence.restore_input_order``: merged duplicates counted as often as the input lists them,
    removed vertices exact); the plain KG when nothing was cleaned."""
    from .. import metrics

    cl = anim.cleaning
    if cl.is_identity:
        return metrics.kg_error(anim.frames, frames)
    return metrics.kg_error(restore_input_order(anim.frames, cl), restore_input_order(frames, cl))


def bpvf(n_bytes: int, n_frames: int, n_vertices: int) -> float:
    """Bits per vertex per frame of a file of ``n_bytes``."""
    return 8.0 * n_bytes / (n_frames * n_vertices)


def _check_rate_args(step, quality, target_kg, target_bpvf):
    given = [
        n
        for n, v in (
            ("step", step),
            ("quality", quality),
            ("target_kg", target_kg),
            ("target_bpvf", target_bpvf),
        )
        if v is not None
    ]
    if len(given) > 1:
        raise ParameterError(f"give at most one of step, quality, target_kg, target_bpvf (got {given})")
    for name, v in (("step", step), ("target_kg", target_kg), ("target_bpvf", target_bpvf)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise ParameterError(f"{name} must be a positive number, got {v}")
    if quality is not None and not (np.isfinite(quality) and 0 <= quality <= 40):
        raise ParameterError(f"quality must be in [0, 40], got {quality}")


def sample_shapes(samples: np.ndarray, bases: list, r: int) -> np.ndarray:
    """The top ``r`` principal shapes ``(r, N, 3)`` of sampled frames ``(m, N, 3)`` in the GFT domain,
    RMS-scaled (``sigma_j v_j / sqrt(m)``: a frame is about ``sum_j w_j Z_j`` with weights of order 1),
    the largest entry of every shape positive; and the samples' GFT coefficients ``(m, N, 3)``."""
    from threadpoolctl import threadpool_limits

    C = forward_spatial(samples, bases)
    m = C.shape[0]
    with threadpool_limits(1):
        _, s, Wt = np.linalg.svd(C.reshape(m, -1), full_matrices=False)
    r = min(int(r), s.size)
    j = np.argmax(np.abs(Wt[:r]), axis=1)
    sign = np.where(Wt[np.arange(r), j] < 0, -1.0, 1.0)
    return ((sign * s[:r] / np.sqrt(m))[:, None] * Wt[:r]).reshape(r, *C.shape[1:]), C


def shapes_section(Z: np.ndarray, bases: list, step_z: float, rounding: float, bias: float):
    """The SHAPES section of shapes ``Z (r, N, 3)`` quantized with ``step_z``: ``varint r``, ``f64``
    step, ``u16`` rounding and bias (x 2^16), ``u8`` planes, then a bit-plane block (as a fragment's).

    Returns ``(section bytes, Q (r, N, 3) int64)``.
    """
    import struct

    r = Z.shape[0]
    Q = quantize(Z, step_z, rounding)
    P, index, chunks = encode_planes_block(Q, layout_of(bases, r))
    head = write_uvarints([r]) + struct.pack(
        "<dHHB", step_z, int(round(rounding * 65536)), int(round(bias * 65536)), P
    )
    return head + index + chunks, Q


def _token(*parts) -> str:
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(repr(p).encode())
    return h.hexdigest()


@dataclass
class _Plan:
    """What the parent decides before any fragment is coded."""

    analysis: object
    sections: list
    ctx: FragmentContext
    jobs: list
    header: SequenceHeader
    seconds: dict = field(default_factory=dict)
    log: dict = field(default_factory=dict)


def _prepare(
    source: fr.FrameSource,
    params,
    *,
    step,
    quality,
    target_kg,
    target_bpvf,
    analysis,
    temporal,
    rounding,
    bias,
    fragment_frames,
    boundaries,
    shapes,
    attributes,
    klt_search,
    progress,
) -> _Plan:
    if temporal not in TEMPORAL_IDS:
        raise ParameterError(f"temporal transform must be one of {sorted(TEMPORAL_IDS)}, got {temporal!r}")
    tid = TEMPORAL_IDS[temporal]
    fr.check_plan_args(fragment_frames, boundaries)
    if tid == TEMPORAL_KLT and min(int(fragment_frames), source.n_frames) > MAX_KLT_FRAMES:
        raise ParameterError(
            f"temporal='klt' codes fragments of at most {MAX_KLT_FRAMES} frames (its basis is T x T), got "
            f"fragment_frames={fragment_frames}: use fewer, or temporal='dct'"
        )
    if isinstance(shapes, bool) or not isinstance(shapes, (int, np.integer)) or not 0 <= shapes <= 256:
        raise ParameterError(f"shapes must be an integer in [0, 256], got {shapes!r}")
    if attributes is not None and not isinstance(attributes, (bytes, bytearray)):
        raise ParameterError("attributes must be the bytes of an ATTRIBUTES section")
    names = encode_names(source.names)  # first: a name the file cannot store fails before any work
    sec: dict = {}
    log: dict = {}
    F, N = source.n_frames, source.n_vertices
    # one scan when the box (quality), the motion (boundaries, clusters) or samples (shapes) are needed
    need_motion = (analysis is None and params.clusters > 1) or (
        boundaries == "motion" and F > fragment_frames
    )
    need_samples = (shapes > 0 and F > fragment_frames) or (analysis is None and params.segments > 1)
    need_box = step is None and target_kg is None and target_bpvf is None
    scanned = None
    if need_motion or need_box:
        scanned = fr.scan(source, trajectories=need_motion, samples=need_samples, progress=progress)
    elif need_samples:  # equal-length fragments: the samples alone, no pass over the frames
        scanned = fr.sample(source)
    t = time.perf_counter()
    ca = fr.analyse_source(
        source,
        params,
        fragment_frames=fragment_frames,
        boundaries=boundaries,
        analysis=analysis,
        scanned=scanned,
        progress=progress,
    )
    sec.update(ca.seconds)
    sec["analysis"] = time.perf_counter() - t
    seg = ca.segment_labels
    t = time.perf_counter()
    cl = source.cleaning
    sections = [
        (SECTION_NAMES, names),
        (SECTION_CONNECTIVITY, encode_faces(cl.original_faces)),
    ]
    derived = derive_clean_faces(cl.original_faces, cl.to_clean)
    record = encode_cleaning(cl.to_clean, cl.removed_positions, cl.is_identity)
    cleaning = write_uvarints([len(record)]) + record
    if np.array_equal(derived, source.faces):
        cleaning += b"\x00"
    else:  # cleaned faces not derivable from the input faces: store them too
        cleaning += b"\x01" + encode_faces(source.faces)
    sections.append((SECTION_CLEANING, cleaning))
    sections.append((SECTION_LABELS, encode_segmentations(seg, source.faces)))
    if attributes:
        sections.append((SECTION_ATTRIBUTES, bytes(attributes)))
    # rate control of the fragments
    if target_kg is not None:
        rate = Rate("kg", float(target_kg))
    elif target_bpvf is not None:
        rate = Rate("bytes", 0.0)  # filled in below, once the side information is known
    else:
        if step is None:
            diag = max(scanned.diagonal, 1e-300)
            step = diag * 2.0 ** -(DEFAULT_QUALITY if quality is None else quality)
        rate = Rate("step", float(step))
    frags = ca.fragments()
    header = SequenceHeader(
        n_frames=F,
        n_vertices=N,
        n_original=cl.n_original,
        n_faces=int(source.faces.shape[0]),
        n_original_faces=int(cl.original_faces.shape[0]),
        n_fragments=len(frags),
        n_segmentations=len(seg),
        basis=BASIS_GFT_COMBINATORIAL,
        coder=CODER_BITPLANE_CONTEXT,
        max_segment=max(int(np.bincount(s).max()) for s in seg),
        max_fragment=max(b - a for a, b, _ in frags),
        n_shapes=0,
    )
    sections.insert(0, (SECTION_HEADER, pack_sequence_header(header)))
    per_frame = 0.0
    if rate.kind == "bytes":
        outside = len(write_container(sections)) + 4 + TABLE_ENTRY_SIZE * len(frags) + TRAILER_SIZE
        per_frame = (target_bpvf * F * cl.n_original / 8.0 - outside) / F
        if per_frame <= 0:
            raise ParameterError(
                f"target {target_bpvf} bpvf cannot be reached: the side information alone (connectivity, "
                f"labels, names, cleaning map, fragment table: {outside} bytes) is "
                f"{bpvf(outside, F, cl.n_original):.3f} bpvf"
            )
        rate = Rate("bytes", per_frame)
    ctx = FragmentContext(
        token=_token(source.faces, *seg, cl.to_clean, tid, rounding, bias, rate),
        bases_token=_token(source.faces, *seg),
        n_vertices=N,
        faces=source.faces,
        segment_labels=tuple(seg),
        to_clean=np.asarray(cl.to_clean, dtype=np.int64),
        n_original=cl.n_original,
        temporal=tid,
        rounding=rounding,
        bias=bias,
        rate=rate,
        klt_search=klt_search,
    )
    if shapes > 0 and len(seg) == 1 and len(frags) > 1:
        Z, Cs = sample_shapes(scanned.samples, shared_state(ctx).bases_of(0), shapes)
        Xs = scanned.samples
        den_s = float(((Xs - Xs.mean(axis=1, keepdims=True)) ** 2).sum())
        a, b, g = frags[0]
        pilot = (0, a, source.frames(a, b), np.ascontiguousarray(cl.removed_positions[a:b]), g)

        def budget(shapes_bytes: int) -> float:
            """Bytes per frame left to the fragments with a SHAPES section of ``shapes_bytes``."""
            # the directory grows by one entry, the section varint-free: exact
            return per_frame - (shapes_bytes + 12) / F

        payload, Q, step_z = _choose_shapes(ctx, Z, (Cs, den_s), pilot, len(frags), log, budget)
        if payload is not None:
            sections.append((SECTION_SHAPES, payload))
            header = dataclasses.replace(header, n_shapes=int(Q.shape[0]))
            sections[0] = (SECTION_HEADER, pack_sequence_header(header))
            if rate.kind == "bytes":  # the shapes take their share of the budget
                outside = len(write_container(sections)) + 4 + TABLE_ENTRY_SIZE * len(frags) + TRAILER_SIZE
                rate = Rate("bytes", (target_bpvf * F * cl.n_original / 8.0 - outside) / F)
                if rate.value <= 0:  # pragma: no cover - the choice checked the budget
                    raise ParameterError(f"target {target_bpvf} bpvf cannot be reached")
            ctx = dataclasses.replace(ctx, shapes_q=Q, shapes_step=step_z, rate=rate)
            ctx = dataclasses.replace(ctx, token=_token(ctx.token, Q, step_z, rate))
    sec["side_info"] = time.perf_counter() - t
    jobs = [(k, a, b, g, None) for k, (a, b, g) in enumerate(frags)]
    return _Plan(ca, sections, ctx, jobs, header, sec, log)


def _context_like(ctx: FragmentContext, **changes) -> FragmentContext:
    """A context differing from ``ctx`` in ``changes`` (its own token, the same bases)."""
    new = dataclasses.replace(ctx, **changes)
    return dataclasses.replace(
        new, token=_token(ctx.token, new.shapes_q, new.shapes_step, new.rate, new.klt_search)
    )


def _samples_kg(Cs: np.ndarray, den: float, Z: np.ndarray, bases, step_z: float, rounding, bias) -> float:
    """KG (percent) of the sampled frames rebuilt from the shapes quantized with ``step_z`` alone
    (their quantized least-squares weights, no residual): what the shapes leave to the fragments."""
    from threadpoolctl import threadpool_limits

    m, r = Cs.shape[0], Z.shape[0]
    Zq = dequantize(quantize(Z, step_z, rounding), step_z, rounding, bias, 0).reshape(r, -1)
    C = Cs.reshape(m, -1)
    with threadpool_limits(1):
        A = least_squares_weights(Zq, C)
        w, e = quantize_weights(A, Zq, step_z)
        E = C - weights_value(w, e) @ Zq
    return 100.0 * float(np.sqrt(np.einsum("ij,ij->", E, E) / den)) if den > 0 else 0.0


def _choose_shapes(ctx: FragmentContext, Z, sampled, pilot, n_fragments: int, log: dict, budget=None):
    """Shapes worth sharing and their quantization step.

    Without shapes the first fragment (the pilot) takes step ``s0`` and KG ``e0`` (the target, for
    ``target_kg``). The shapes are quantized with ``s0 * 2**-k_s``, ``k_s`` the coarsest (to 1/8) whose
    shapes alone rebuild the *sampled frames* (spread over the whole sequence) with KG ``e0``: coarser
    shapes make every fragment code a residual, finer ones leave the fragments below the target (both
    measured on the tuning sequences). They are kept if the pilot (coded without the KLT search, not
    decoded to check) then scores better than without: ``shapes bytes / fragments + pilot bytes``
    (``step`` and ``target_kg``), or the pilot's error with its budget reduced by the shapes' share
    (``target_bpvf``; refused when the pilot's side information takes more than half its budget).
    Returns ``(section bytes or None, Q or None, step_z)``.
    """
    index, first, frames, removed, g = pilot
    bases0 = shared_state(ctx).bases_of(0)
    c0 = _context_like(ctx, klt_search=False)
    rec, rep = encode_fragment(c0, index, first, frames, removed, g, verify=False)
    T = frames.shape[0]
    bytes_mode = ctx.rate.kind == "bytes"
    score0 = rep["err2"] if bytes_mode else len(rec)
    tried = [{"k": None, "shapes_bytes": 0, "pilot_bytes": len(rec), "pilot_kg": rep["kg"], "score": score0}]
    best = (score0, None, None, 0.0)
    scores: dict = {}

    def trial(k: float):
        nonlocal best
        if k in scores or not 0.0 <= k <= 8:
            return scores.get(k, np.inf)
        step_z = rep["step"] * 2.0**-k
        payload, Q = shapes_section(Z, bases0, step_z, ctx.rounding, ctx.bias)
        rate = ctx.rate
        if bytes_mode:
            rate = Rate("bytes", budget(len(payload)))
            if rate.value <= 0:
                scores[k] = np.inf
                return np.inf
        c = _context_like(ctx, klt_search=False, shapes_q=Q, shapes_step=step_z, rate=rate)
        try:
            rec_k, rep_k = encode_fragment(c, index, first, frames, removed, g, verify=False)
        except ParameterError:  # the budget left cannot hold the pilot
            scores[k] = np.inf
            return np.inf
        if bytes_mode and len(rec_k) - rep_k["sizes"]["coefficients"] > 0.5 * rate.value * T:
            scores[k] = np.inf  # side information would leave too little for the other fragments
            return np.inf
        score = rep_k["err2"] if bytes_mode else len(payload) / n_fragments + len(rec_k)
        tried.append(
            {
                "k": k,
                "shapes_bytes": len(payload),
                "pilot_bytes": len(rec_k),
                "pilot_kg": rep_k["kg"],
                "score": score,
            }
        )
        scores[k] = score
        if score < best[0]:
            best = (score, payload, Q, step_z)
        return score

    # k: the coarsest shapes alone at the pilot's KG (and at SHAPES_KG_MARGIN of it) on the samples,
    # by bisection on k (KG falls as k grows); both tried on the pilot
    Cs, den_s = sampled
    e0 = ctx.rate.value if ctx.rate.kind == "kg" else rep["kg"]

    def coarsest(goal: float) -> float:
        lo, hi = 0.0, 8.0
        for _ in range(10):
            mid = 0.5 * (lo + hi)
            if _samples_kg(Cs, den_s, Z, bases0, rep["step"] * 2.0**-mid, ctx.rounding, ctx.bias) <= goal:
                hi = mid
            else:
                lo = mid
        return hi

    k_s = coarsest(e0)
    trial(k_s)
    trial(coarsest(SHAPES_KG_MARGIN * e0))
    log["shapes"] = {"pilot_step": rep["step"], "k_samples": k_s, "tried": tried}
    return best[1], best[2], best[3]


def encode_stream(
    source,
    params,
    output=None,
    *,
    step: float | None = None,
    quality: float | None = None,
    target_kg: float | None = None,
    target_bpvf: float | None = None,
    analysis=None,
    temporal: str = DEFAULT_TEMPORAL,
    rounding: float = DEFAULT_ROUNDING,
    bias: float = DEFAULT_BIAS,
    fragment_frames: int = DEFAULT_FRAGMENT_FRAMES,
    boundaries: str = DEFAULT_BOUNDARIES,
    shapes: int = DEFAULT_SHAPES,
    attributes: bytes | None = None,
    workers: int | None = None,
    scheduler=None,
    klt_search: bool = True,
    rate_scope: str = DEFAULT_RATE_SCOPE,
    progress=None,
) -> dict:
    """Compress a sequence read fragment by fragment, writing the file as the fragments are coded.

    Parameters
    ----------
    source : FrameSource or Animation
        The frames (``FrameSource.read(start, stop)`` is called once per fragment, plus once over the
        whole sequence by the analysis when the motion, the box or frame samples are needed).
    params : method.Params
        Method parameters (clusters, segments, seeds, segment sizes, ...).
    output : path, binary file object, or None
        Where the file goes: a path is written atomically (temporary file beside it, renamed when
        complete); a file object is written sequentially (a pipe works); None keeps the bytes in the
        report (``report["data"]``).
    step, quality, target_kg, target_bpvf : float, optional
        Rate control, at most one (see the module docstring); default ``quality=DEFAULT_QUALITY``.
    analysis : method.Analysis, optional
        Use its temporal clusters and spatial segments (each cluster's runs are split into fragments).
    temporal : {"klt", "dct", "none"}
        Transform along time inside each fragment.
    rounding, bias : float
        Quantizer rounding offset and reconstruction point (see ``quantize``).
    fragment_frames : int
        Longest fragment; ``>= F`` gives one fragment (one temporal block, as version 1 coded).
    boundaries : {"motion", "fixed"}
        Fragment boundaries at the motion (curvature/torsion, ``fragments.motion_cuts``) or at equal
        lengths.
    shapes : int
        Shared shapes (0: none).
    attributes : bytes, optional
        Payload of the ATTRIBUTES section (``codec/attributes.py``), stored once.
    workers : int, optional
        Local worker processes coding fragments (``None`` / 1: this process).
    scheduler : str or dask.distributed.Client, optional
        Run the fragment jobs on a Dask cluster (address, or a client); needs the ``dask`` extra.
    klt_search : bool
        Choose the KLT columns and their precision by coded size (True) or send them all.
    rate_scope : {"global", "fragment"}
        ``target_kg`` over the whole file with (nearly) one common step -- a first pass measures every
        fragment's error curve, each fragment then gets its error at the common step as its budget, so
        the frames are read twice -- or over every fragment on its own (one pass).
    progress : callable, optional
        Called with a short status string as work advances: "measured 3/8" (the global rate pass),
        "fragment 3/8" (coded and written).

    Returns
    -------
    dict
        ``bytes``, ``bpvf``, ``bytes_by_section``, ``step`` (median over fragments), ``planes``,
        ``kg`` (of the decoded file over the input's vertices), ``fragments`` (per fragment: frames,
        bytes, bpvf, step, kg, KLT columns), ``analysis`` (the CodecAnalysis), ``seconds``; and
        ``data`` when ``output`` is None.
    """
    from . import jobs as jobs_mod

    if isinstance(source, Animation):
        source = fr.FrameSource.from_animation(source)
    if not isinstance(source, fr.FrameSource):
        raise ParameterError(f"source must be a FrameSource or an Animation, got {type(source).__name__}")
    _check_rate_args(step, quality, target_kg, target_bpvf)
    if not 0.0 <= rounding <= 0.5 or not 0.0 <= bias <= 1.0:
        raise ParameterError(f"rounding must be in [0, 0.5] and bias in [0, 1], got {rounding}, {bias}")
    rounding, bias = header_fraction(rounding), header_fraction(bias)
    jobs_mod.check_workers(workers, scheduler)
    if rate_scope not in RATE_SCOPES:
        raise ParameterError(f"rate_scope must be one of {RATE_SCOPES}, got {rate_scope!r}")
    t0 = time.perf_counter()
    plan = _prepare(
        source,
        params,
        step=step,
        quality=quality,
        target_kg=target_kg,
        target_bpvf=target_bpvf,
        analysis=analysis,
        temporal=temporal,
        rounding=rounding,
        bias=bias,
        fragment_frames=fragment_frames,
        boundaries=boundaries,
        shapes=shapes,
        attributes=attributes,
        klt_search=klt_search,
        progress=progress,
    )
    t_enc = time.perf_counter()
    cl = source.cleaning

    def job_inputs():
        for job in plan.jobs:
            _, a, b, _, _ = job
            yield job, source.frames(a, b), np.ascontiguousarray(cl.removed_positions[a:b])

    if rate_scope == "global" and plan.ctx.rate.kind == "kg" and len(plan.jobs) > 1:
        # pass 1: every fragment's error curve; then one common step and each fragment's error there
        t = time.perf_counter()
        curves = []
        for curve in jobs_mod.run_ordered(_curve_job, plan.ctx, job_inputs(), workers, scheduler):
            curves.append(curve)
            if progress is not None:
                progress(f"measured {len(curves)}/{len(plan.jobs)}")
        s_star, budgets = common_step_budgets(curves, target_kg)
        plan.jobs = [(*job[:4], b) for job, b in zip(plan.jobs, budgets, strict=True)]
        plan.log["global_rate"] = {"common_step": s_star, "budgets": budgets}
        plan.seconds["rate_pass"] = time.perf_counter() - t

    if output is None:
        sink = contextlib.nullcontext(io.BytesIO())
    elif isinstance(output, (str, Path)):
        from ..exchange.atomic import atomic_open

        sink = atomic_open(output)  # appears at ``output`` only once complete
    else:
        sink = contextlib.nullcontext(output)
    reports = []
    try:
        with sink as out:
            writer = ContainerWriter(out, plan.sections)
            n = len(plan.jobs)
            for k, (rec, rep) in enumerate(
                jobs_mod.run_ordered(_encode_job, plan.ctx, job_inputs(), workers, scheduler)
            ):
                job = plan.jobs[k]
                writer.add(job[1], job[2] - job[1], rec, job[3])
                reports.append(rep)
                if progress is not None:
                    progress(f"fragment {k + 1}/{n}")
            size = writer.finish()
            data = out.getvalue() if output is None else None
    finally:  # this process's coders and coefficients of the file are of no use to the next one
        _CODERS.clear()
        _SPATIAL.clear()
    seconds = dict(plan.seconds)
    seconds["fragments"] = time.perf_counter() - t_enc
    seconds["encode"] = time.perf_counter() - t0
    N0 = cl.n_original
    by_section = {SECTION_NAMES_BY_ID[sid]: len(p) for sid, p in plan.sections}
    for key in ("fragment heads", "weights", "temporal", "index", "coefficients"):
        by_section[key] = sum(r["sizes"][key] for r in reports)
    by_section["fragment table"] = 4 + TABLE_ENTRY_SIZE * len(reports) + TRAILER_SIZE
    by_section["container"] = size - sum(by_section.values())
    err2 = sum(r["err2"] for r in reports)
    den = sum(r["den"] for r in reports)
    errors = None
    if all(r.get("errors") for r in reports):  # every fragment decoded and measured: the file's figures
        from ..metrics import ErrorAccumulator

        acc = ErrorAccumulator()
        for r in reports:
            acc.merge(r.pop("errors"))
        errors = acc.report()
    else:
        for r in reports:
            r.pop("errors", None)
    for r in reports:
        r["bpvf"] = bpvf(r["bytes"], r["frames"][1] - r["frames"][0], N0)
    report = {
        "bytes": size,
        "bpvf": bpvf(size, source.n_frames, N0),
        "bytes_by_section": by_section,
        "step": float(np.median([r["step"] for r in reports])),
        "planes": max(r["planes"] for r in reports),
        "kg": 100.0 * np.sqrt(err2 / den) if den > 0 else (0.0 if err2 == 0 else float("inf")),
        "n_fragments": len(reports),
        "fragment_frames": int(fragment_frames),
        "boundaries": boundaries,
        "shapes": plan.header.n_shapes,
        "fragments": reports,
        "errors": errors,
        "choices": plan.log,
        "analysis": plan.analysis,
        "seconds": seconds,
    }
    if output is None:
        report["data"] = data
    if target_bpvf is not None and report["bpvf"] > target_bpvf:  # pragma: no cover - budgets guarantee
        raise ParameterError(f"cannot reach {target_bpvf} bpvf")
    return report


def attributes_section(anim: Animation, *, exact: bool = False) -> bytes | None:
    """The ATTRIBUTES section of ``anim.surface`` (``None`` for a plain triangle mesh)."""
    from . import attributes

    surface = anim.surface
    if surface is None or surface.is_plain:
        return None
    cl = anim.cleaning
    return attributes.encode_surface(
        surface, cl.n_original, exact=exact, original_faces=cl.original_faces, n_frames=anim.n_frames
    )


def encode_animation(
    anim: Animation,
    params,
    *,
    step: float | None = None,
    quality: float | None = None,
    target_kg: float | None = None,
    target_bpvf: float | None = None,
    analysis=None,
    temporal: str = DEFAULT_TEMPORAL,
    rounding: float = DEFAULT_ROUNDING,
    bias: float = DEFAULT_BIAS,
    return_report: bool = False,
    progress=None,
    exact_attributes: bool = False,
    **options,
):
    """Compress an in-memory animation to the bytes of an ``.mmc`` file (format version 2).

    Parameters
    ----------
    anim : Animation
        ``frames (F, N, 3)``, ``faces (M, 3)``, names, cleaning record.
    params : method.Params
    step, quality, target_kg, target_bpvf, analysis, temporal, rounding, bias
        As :func:`encode_stream`.
    return_report : bool
        Also return the JSON-ready report: ``bytes``, ``bpvf``, ``bytes_by_section``, ``step``,
        ``kg`` (of the decoded file vs ``anim.frames``, over the input's vertices), ``fragments``,
        seconds, ``rate_search`` (per fragment).
    exact_attributes : bool
        Store UVs bit-exact in the ATTRIBUTES section (default: within 1/8192 of their range); the
        section holds ``anim.surface`` (polygons, UVs, normal layout, colours, statements, materials)
        and is left out for a plain triangle mesh.
    **options
        ``fragment_frames``, ``boundaries``, ``shapes``, ``attributes``, ``workers``, ``scheduler``,
        ``klt_search``, ``rate_scope`` of :func:`encode_stream`.

    Returns
    -------
    bytes, or (bytes, dict) with ``return_report``
    """
    if not isinstance(anim, Animation):
        raise ParameterError(f"anim must be an Animation, got {type(anim).__name__}")
    if "attributes" not in options:
        options["attributes"] = attributes_section(anim, exact=exact_attributes)
    rep = encode_stream(
        fr.FrameSource.from_animation(anim),
        params,
        None,
        step=step,
        quality=quality,
        target_kg=target_kg,
        target_bpvf=target_bpvf,
        analysis=analysis,
        temporal=temporal,
        rounding=rounding,
        bias=bias,
        progress=progress,
        **options,
    )
    data = rep.pop("data")
    if not return_report:
        return data
    rep.pop("analysis")
    rep["seconds_encode"] = rep["seconds"]["encode"]
    rep["rate_search"] = [r.pop("rate_search") for r in rep["fragments"]]
    return data, rep
