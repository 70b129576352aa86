"""The ATTRIBUTES section: what a sequence carries besides moving positions, coded once.

:func:`encode_surface` turns a :class:`~meshlab_motion.sequence.Surface` into the bytes of one section,
:func:`decode_surface` gives it back from those bytes, the connectivity section's fan triangles and the
header's counts. A plain triangle mesh (no polygons, UVs, normals, colours, statements, materials or
extras) is an **empty** section: nothing is coded, the decoder returns ``None``.

What is stored (field by field: ``docs/bitstream-attributes.md``):

* polygon corner counts (the corners themselves are the connectivity section's fan triangles,
  :func:`~meshlab_motion.sequence.polygons_from_fan`);
* per-corner UV and normal indices, coded against the corner's vertex (the index the same vertex had
  at its last corners), the previous corner, "the previous new index + 1" and the vertex index
  itself, with static models in 12 contexts that depend on the connectivity alone;
* UV values: quantized by default so that no value moves by more than ``1 / uv_precision`` of its
  axis' range (``exact=True``: exactly, see below), predicted by parallelograms over the UV mesh in a
  breadth-first order both sides rebuild from the indices, residuals entropy-coded;
* normal *values* are not stored: they move with the mesh, so the decoder returns zeros of the right
  count ``(Q, 3)`` and writers recompute them from decoded positions
  (:func:`~meshlab_motion.sequence.recompute_normals`);
* how each normal is rebuilt (``Surface.normal_rule``: corner-angle, face-area or area x angle
  weighting, or a custom normal) and the custom normals' coefficients in their reference corner's
  local frame, in octahedral coordinates of 16 bits (part 8, format version 3);
* vertex colours, always exact: 8 bits per channel when every value is ``k / 255``, else as the exact
  values below; delta-coded along the vertex order or the mesh's spanning forest;
* OBJ statements, material libraries (identical contents once), ``extras`` (JSON): compressed text;
  ``mtllib`` names per frame, as a name pattern when they follow one (``0001.mtl`` ...).

Exact values (``exact=True``, and always for values the default cannot hold: non-finite UVs, colours
outside [0, 1]): when every value of an axis is a decimal number with at most 15 digits after the
point (what OBJ text holds), the integers ``k = value * 10^d`` are coded and the decoder returns
``k / 10^d`` -- bit-exact float64, ``-0.0`` included. Otherwise values are rounded to float32 and
their bit patterns coded: bit-exact float32.
"""

from __future__ import annotations

import json
import lzma
import zlib

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import BitstreamError, ParameterError, SequenceError
from ..sequence import RULE_LOCAL, RULE_NAMES, Surface, fan_triangulate, polygons_from_fan
from .entropy import (
    UINTS_SENTINEL,
    StreamReader,
    StreamWriter,
    decode_uints,
    encode_uints,
    probabilities_from_counts,
    read_uvarints,
    unzigzag,
    write_uvarints,
    zigzag,
)
from .records import decode_names, encode_names, spanning_parents

# ---------------------------------------------------------------------------------------------------
# Frozen on-disk constants of the section. DO NOT CHANGE: add new IDs, never reuse.
# ---------------------------------------------------------------------------------------------------
LAYOUT_1 = 1  # first byte of a non-empty section

PART_SIZES = 1
PART_UV_INDEX = 2
PART_UV = 3
PART_NORMAL_INDEX = 4
PART_COLORS = 5
PART_TEXT = 6
PART_MTLLIB = 7
PART_NORMAL_RULES = 8  # format version 3: how each normal is rebuilt; custom normals in local frames
PART_NAMES = {
    PART_SIZES: "sizes",
    PART_UV_INDEX: "uv_index",
    PART_UV: "uv",
    PART_NORMAL_INDEX: "normal_index",
    PART_COLORS: "colors",
    PART_TEXT: "text",
    PART_MTLLIB: "mtllib",
    PART_NORMAL_RULES: "normal_rules",
}

SIZES_CLASSES = 0  # entropy.encode_uints of (size - 3), polygon order
SIZES_RUNS = 1  # runs: values and lengths - 1

VALUES_QUANTIZED = 0  # q = round((x - lo) / step), step = (hi - lo) / L
VALUES_DECIMAL = 1  # k = x * 10^d, exact float64
VALUES_FLOAT32 = 2  # ordered float32 bit patterns, exact float32
VALUES_8BIT = 3  # q = round(255 x), colours

PRED_DELTA = 0  # previous value in index order
PRED_PARALLELOGRAM = 1  # UVs: breadth-first parallelogram prediction over the UV mesh
PRED_TREE = 2  # colours: parent in the breadth-first spanning forest of the input faces

TEXT_STORED = 0
TEXT_DEFLATE = 1  # raw deflate (zlib wbits -15, level 9)
TEXT_LZMA = 2  # raw LZMA2, preset 9 | extreme, 4 MiB dictionary

NORMAL_RULE_COUNT = RULE_LOCAL + 1  # sequence.RULE_ANGLE .. sequence.RULE_LOCAL (0..3), frozen there
OCT_BITS = 16  # custom normals: octahedral coordinates, 16 bits each (at most 0.004 degrees off)

MTLLIB_NAMES = 0  # one name per frame, records.encode_names (pattern or list)
MTLLIB_SAME = 1  # every frame names the same libraries
MTLLIB_LISTS = 2  # per-frame counts + all names (compressed text)

# corner-index symbols: the encoder takes the first that matches in the order NONE, SAME1, SAME2,
# SAME3, PREV, VERTEX; every other corner is a literal: NEW or ESCAPE, relative to the previous literal
SYM_NONE = 0  # -1: the corner has no value
SYM_NEW = 1  # the previous literal's value + 1 (-1 + 1 = 0 for the first)
SYM_SAME1 = 2  # same as the 1st, 2nd, 3rd most recent earlier corner of the same vertex
SYM_SAME2 = 3
SYM_SAME3 = 4
SYM_PREV = 5  # same as the previous corner (corner order)
SYM_VERTEX = 6  # equal to the corner's vertex index
SYM_ESCAPE = 7  # a literal at e = value - (previous literal + 1) != 0; zigzag(e) follows
N_SYM = 8
N_CTX = 12  # min(earlier corners of the vertex, 3) * 3 + min(position in polygon, 2)

STATEMENT_KEYWORDS = ("o", "g", "s", "usemtl")
KEYWORD_OTHER = 255

MAX_VALUES = 1 << 24  # UVs, normals
MAX_TEXT = 1 << 30  # uncompressed text bytes
MAX_DIGITS = 15
MAX_UV_LEVELS = 1 << 30
# ---------------------------------------------------------------------------------------------------

WHAT = "attributes section"
_POW10 = np.array([float(10**d) for d in range(MAX_DIGITS + 1)])  # exact: 10^15 < 2^53
_LZMA_TEXT = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME, "dict_size": 1 << 22}]


# ----------------------------------------------------------------------------------------------------
# bytes in and out
# ----------------------------------------------------------------------------------------------------


def _varint(*values) -> bytes:
    return write_uvarints(np.asarray(values, dtype=np.int64))


def _blob(b: bytes) -> bytes:
    return _varint(len(b)) + b


def _text_blob(s: str) -> bytes:
    return _blob(s.encode("utf-8"))


class _Reader:
    """Bounds-checked reading of ``buf``; every failure is a ``BitstreamError`` naming ``what``."""

    def __init__(self, buf: bytes, what: str):
        self.buf = bytes(buf)
        self.pos = 0
        self.what = what

    def _need(self, n: int) -> None:
        if n < 0 or self.pos + n > len(self.buf):
            raise BitstreamError(f"{self.what}: truncated")

    def byte(self) -> int:
        self._need(1)
        self.pos += 1
        return self.buf[self.pos - 1]

    def varints(self, n: int) -> np.ndarray:
        if n and self.pos >= len(self.buf):
            raise BitstreamError(f"{self.what}: truncated")
        v, self.pos = read_uvarints(self.buf, int(n), self.pos, what=self.what)
        return v

    def varint(self, limit: int | None = None, name: str = "count") -> int:
        v = int(self.varints(1)[0])
        if limit is not None and v > limit:
            raise BitstreamError(f"{self.what}: implausible {name} {v} (at most {limit})")
        return v

    def blob(self) -> bytes:
        n = self.varint()
        self._need(n)
        self.pos += n
        return self.buf[self.pos - n : self.pos]

    def text(self) -> str:
        try:
            return self.blob().decode("utf-8")
        except UnicodeDecodeError:
            raise BitstreamError(f"{self.what}: text is not UTF-8") from None

    def f64(self, n: int) -> np.ndarray:
        self._need(8 * n)
        v = np.frombuffer(self.buf, dtype="<f8", count=n, offset=self.pos).astype(np.float64)
        self.pos += 8 * n
        return v

    def rest(self) -> bytes:
        out = self.buf[self.pos :]
        self.pos = len(self.buf)
        return out

    def end(self) -> None:
        if self.pos != len(self.buf):
            raise BitstreamError(f"{self.what}: {len(self.buf) - self.pos} trailing bytes")


_CHUNK = 1 << 16  # symbols decoded per call: bounds the probability rows held at once


def _uints(r: _Reader, count: int) -> np.ndarray:
    """A blob holding ``entropy.encode_uints`` of ``count`` values, decoded with bounded memory.

    Same bytes as :func:`entropy.decode_uints`, but symbols are decoded in chunks, so a forged count
    cannot make the decoder hold a ``(count, classes)`` probability array: it allocates a few arrays
    of ``count`` integers at most (``count`` is checked against the section's limits before). The
    length of the blob bounds nothing: an ANS stream decodes trailing zero symbols for free.
    """
    buf = r.blob()
    count = int(count)
    what = r.what
    if count == 0:
        decode_uints(buf, 0, what=what)  # checks the class-count varint is there
        return np.zeros(0, dtype=np.int64)
    (n_cls,), pos = read_uvarints(buf, 1, 0, what=what)
    if not 1 <= n_cls <= 48:
        raise BitstreamError(f"{what}: bad class count {n_cls}")
    if pos >= len(buf):
        raise BitstreamError(f"{what}: truncated")
    counts, pos = read_uvarints(buf, int(n_cls), pos, what=what)
    if int(counts.sum()) != count:
        raise BitstreamError(f"{what}: class counts sum to {int(counts.sum())}, expected {count}")
    probs = probabilities_from_counts(counts[None, :])[0]
    sr = StreamReader(buf[pos:], what=what, sentinel=UINTS_SENTINEL)  # encode_uints' bytes
    cls = np.concatenate([sr.categorical(min(_CHUNK, count - i), probs) for i in range(0, count, _CHUNK)])
    if not np.array_equal(np.bincount(cls, minlength=int(n_cls)), counts):
        raise BitstreamError(f"{what}: corrupt integer classes")
    nb = np.maximum(cls - 1, 0)
    v = np.where(cls > 0, np.int64(1) << nb, 0).astype(np.int64)
    total = int(nb.sum())
    if total:
        bits = np.concatenate([sr.bits(min(_CHUNK, total - i), 0.5) for i in range(0, total, _CHUNK)])
        rep = np.repeat(np.arange(count), nb)
        shift = nb[rep] - 1 - (np.arange(total) - np.repeat(np.cumsum(nb) - nb, nb))
        np.add.at(v, rep, bits << shift)
    sr.end()
    return v


def _stream(r: _Reader) -> StreamReader:
    return StreamReader(r.blob(), what=r.what)


# ----------------------------------------------------------------------------------------------------
# polygon sizes
# ----------------------------------------------------------------------------------------------------


def _encode_sizes(sizes: np.ndarray) -> bytes:
    v = sizes - 3
    classes = bytes([SIZES_CLASSES]) + _blob(encode_uints(v))
    change = np.concatenate([[True], v[1:] != v[:-1]])
    starts = np.flatnonzero(change)
    lengths = np.diff(np.append(starts, v.size))
    runs = (
        bytes([SIZES_RUNS])
        + _varint(starts.size)
        + _blob(encode_uints(v[starts]))
        + _blob(encode_uints(lengths - 1))
    )
    return min(classes, runs, key=len)


def _decode_sizes(r: _Reader, P: int, C: int) -> np.ndarray:
    mode = r.byte()
    if mode == SIZES_CLASSES:
        v = _uints(r, P)
    elif mode == SIZES_RUNS:
        n = r.varint(P, "run count")
        vals = _uints(r, n)
        lengths = _uints(r, n) + 1
        if int(lengths.sum()) != P:
            raise BitstreamError(f"{r.what}: size runs cover {int(lengths.sum())} polygons, expected {P}")
        v = np.repeat(vals, lengths)
    else:
        raise BitstreamError(f"{r.what}: unknown sizes mode {mode}")
    r.end()
    if v.size and int(v.max()) > C:
        raise BitstreamError(f"{r.what}: implausible polygon size {int(v.max()) + 3}")
    sizes = v + 3
    if int(sizes.sum()) != C:
        raise BitstreamError(f"{r.what}: polygon sizes sum to {int(sizes.sum())} corners, expected {C}")
    return sizes


# ----------------------------------------------------------------------------------------------------
# per-corner indices (uv_index, normal_index)
# ----------------------------------------------------------------------------------------------------


def _corner_contexts(face_sizes: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Context ``(C,)`` of every corner and its 1st..3rd most recent earlier corner of the same vertex
    ``(3, C)`` (``-1``: none) -- from the connectivity alone."""
    C = corners.size
    order = np.argsort(corners, kind="stable")
    sc = corners[order]
    first = np.concatenate([[True], sc[1:] != sc[:-1]]) if C else np.zeros(0, dtype=bool)
    at = np.arange(C)
    gstart = np.maximum.accumulate(np.where(first, at, 0)) if C else at
    rank = at - gstart
    occ = np.empty(C, dtype=np.int64)
    occ[order] = rank
    prev = np.full((3, C), -1, dtype=np.int64)
    for k in range(1, 4):
        ok = rank >= k
        p = np.full(C, -1, dtype=np.int64)
        p[ok] = order[at[ok] - k]
        prev[k - 1, order] = p
    start = (np.cumsum(face_sizes) - face_sizes).astype(np.int64)
    pos = at - np.repeat(start, face_sizes)
    return np.minimum(occ, 3) * 3 + np.minimum(pos, 2), prev


def _encode_index(idx: np.ndarray, corners: np.ndarray, contexts) -> bytes:
    """Per-corner indices; the smaller of the codings with and without the VERTEX symbol (files that
    number UVs like vertices want it; elsewhere its chance matches break runs of NEW).
    ``contexts`` is :func:`_corner_contexts` of the polygons."""
    return min((_encode_index_symbols(idx, corners, contexts, v) for v in (False, True)), key=len)


def _encode_index_symbols(idx: np.ndarray, corners: np.ndarray, contexts, vertex: bool) -> bytes:
    C = idx.size
    ctx, prev = contexts
    sym = np.full(C, -1, dtype=np.int64)

    def take(mask, s):
        m = mask & (sym < 0)
        sym[m] = s

    take(idx < 0, SYM_NONE)
    for k in range(3):
        p = prev[k]
        take((p >= 0) & (idx == idx[np.maximum(p, 0)]), SYM_SAME1 + k)
    if C:
        take(np.concatenate([[False], idx[1:] == idx[:-1]]), SYM_PREV)
    if vertex:
        take(idx == corners, SYM_VERTEX)
    lit = sym < 0  # literals: relative to the previous literal's value
    lv = idx[lit]
    e = lv - np.concatenate([[-1], lv[:-1]]) - 1
    sym[lit] = np.where(e == 0, SYM_NEW, SYM_ESCAPE)
    esc = e[e != 0]
    counts = np.zeros((N_CTX, N_SYM), dtype=np.int64)
    np.add.at(counts, (ctx, sym), 1)
    probs = probabilities_from_counts(counts)
    w = StreamWriter()
    for c in range(N_CTX):  # contexts one after the other: no (C, N_SYM) probability array
        w.categorical(sym[ctx == c], probs[c])
    return (
        _blob(encode_uints(counts.ravel()))
        + _varint(esc.size)
        + _blob(encode_uints(zigzag(esc)))
        + _blob(w.finish())
    )


def _decode_index(r: _Reader, corners: np.ndarray, contexts, n_values: int) -> np.ndarray:
    C = corners.size
    ctx, prev = contexts
    counts = _uints(r, N_CTX * N_SYM).reshape(N_CTX, N_SYM)
    if not np.array_equal(counts.sum(axis=1), np.bincount(ctx, minlength=N_CTX)):
        raise BitstreamError(f"{r.what}: symbol counts do not match the {C} corners")
    n_esc = r.varint(C, "escape count")
    if n_esc != int(counts[:, SYM_ESCAPE].sum()):
        raise BitstreamError(
            f"{r.what}: {n_esc} escape values for {int(counts[:, SYM_ESCAPE].sum())} escapes"
        )
    esc = unzigzag(_uints(r, n_esc))
    if (esc == 0).any():
        raise BitstreamError(f"{r.what}: an escape codes a new index")
    stream = _stream(r)
    r.end()
    probs = probabilities_from_counts(counts)
    sym = np.empty(C, dtype=np.int64)
    for c in range(N_CTX):
        sel = ctx == c
        sym[sel] = stream.categorical(int(sel.sum()), probs[c])
    stream.end()
    got = np.zeros((N_CTX, N_SYM), dtype=np.int64)
    np.add.at(got, (ctx, sym), 1)
    if not np.array_equal(got, counts):
        raise BitstreamError(f"{r.what}: corrupt index symbols")
    at = np.arange(C)
    ptr = at.copy()
    for k in range(3):
        m = sym == SYM_SAME1 + k
        if (prev[k, m] < 0).any():
            raise BitstreamError(f"{r.what}: a corner copies a missing earlier corner of its vertex")
        ptr[m] = prev[k, m]
    m = sym == SYM_PREV
    if C and m[0]:
        raise BitstreamError(f"{r.what}: the first corner copies a previous corner")
    ptr[m] = at[m] - 1
    val = np.full(C, -1, dtype=np.int64)
    lit = (sym == SYM_NEW) | (sym == SYM_ESCAPE)
    step = np.ones(int(lit.sum()), dtype=np.int64)
    step[sym[lit] == SYM_ESCAPE] += esc
    val[lit] = np.cumsum(step) - 1
    val[sym == SYM_VERTEX] = corners[sym == SYM_VERTEX]
    for _ in range(64):  # pointer jumping: copy chains of length L resolve in log2(L) steps
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            break
        ptr = nxt
    else:  # pragma: no cover - copies point strictly backwards, so chains end
        raise BitstreamError(f"{r.what}: unresolvable copy chain")
    val = val[ptr]
    bad = (sym != SYM_NONE) & ((val < 0) | (val >= n_values))
    if bad.any():
        raise BitstreamError(f"{r.what}: index out of range 0..{n_values - 1}")
    return val


# ----------------------------------------------------------------------------------------------------
# integer representations of values (shared by UVs and colours)
# ----------------------------------------------------------------------------------------------------


def _quantize_uv(uv: np.ndarray, levels: int) -> tuple[bytes, np.ndarray]:
    if uv.shape[0] == 0:
        return _varint(levels) + bytes(32), np.zeros((0, 2), dtype=np.int64)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    step = (hi - lo) / levels
    safe = np.where(step > 0, step, 1.0)
    q = np.where(step > 0, np.rint((uv - lo) / safe), 0.0)
    q = np.clip(q, 0, levels).astype(np.int64)
    header = _varint(levels) + np.ascontiguousarray(np.stack([lo, hi]), dtype="<f8").tobytes()
    return header, q


def _decimal_ints(x: np.ndarray) -> tuple[bytes, np.ndarray] | None:
    """``k = x * 10^d`` per column with the fewest digits ``d`` for which ``k / 10^d`` gives ``x`` back
    bit for bit (``-0.0`` listed apart); ``None`` when some column has no such ``d``."""
    if not np.isfinite(x).all():
        return None
    ks, ds = [], []
    for col in x.T:
        for d in range(MAX_DIGITS + 1):
            s = col * _POW10[d]
            if s.size and np.abs(s).max() >= 2.0**53:
                return None
            k = np.rint(s)
            if np.array_equal(k / _POW10[d], col):
                ks.append(k.astype(np.int64))
                ds.append(d)
                break
        else:
            return None
    negzero = np.flatnonzero(((x == 0) & np.signbit(x)).ravel())
    header = bytes(ds) + _varint(negzero.size) + _blob(encode_uints(np.diff(negzero, prepend=0)))
    return header, np.stack(ks, axis=1) if ks else np.zeros(x.shape, dtype=np.int64)


def _float32_ints(x: np.ndarray) -> np.ndarray:
    """Ordered integers of the float32 bit patterns (monotone in the float value, -0 < +0)."""
    with np.errstate(over="ignore"):  # values beyond float32 become +-inf, as documented
        bits = np.ascontiguousarray(x, dtype=np.float32).view(np.uint32).astype(np.int64)
    return np.where(bits >= 1 << 31, -(bits & 0x7FFFFFFF) - 1, bits)


def _float32_values(o: np.ndarray) -> np.ndarray:
    bits = np.where(o < 0, (-(o + 1)) | (1 << 31), o).astype(np.uint32)
    return bits.view(np.float32).astype(np.float64)


def _exact_ints(x: np.ndarray) -> tuple[int, bytes, np.ndarray]:
    dec = _decimal_ints(x)
    if dec is not None:
        return VALUES_DECIMAL, dec[0], dec[1]
    return VALUES_FLOAT32, b"", _float32_ints(x)


def _read_values(r: _Reader, mode: int, shape: tuple[int, int]) -> tuple[object, tuple | None]:
    """Read a value-mode header; returns (state for :func:`_ints_to_values`, clip range or None)."""
    n, k = shape
    if mode == VALUES_QUANTIZED:
        levels = r.varint(MAX_UV_LEVELS, "UV level count")
        if levels < 1:
            raise BitstreamError(f"{r.what}: implausible UV level count 0")
        lohi = r.f64(2 * k).reshape(2, k)
        if not np.isfinite(lohi).all() or (lohi[1] < lohi[0]).any():
            raise BitstreamError(f"{r.what}: bad UV range {lohi.tolist()}")
        return (levels, lohi), (0, levels)
    if mode == VALUES_DECIMAL:
        ds = [r.byte() for _ in range(k)]
        if max(ds, default=0) > MAX_DIGITS:
            raise BitstreamError(f"{r.what}: implausible decimal digits {max(ds)}")
        n_neg = r.varint(n * k, "negative-zero count")
        neg = np.cumsum(_uints(r, n_neg))
        if neg.size and (neg.max() >= n * k or (np.diff(neg) <= 0).any()):
            raise BitstreamError(f"{r.what}: negative-zero positions out of range")
        return (ds, neg), None
    if mode == VALUES_FLOAT32:
        return None, None
    if mode == VALUES_8BIT:
        return None, (0, 255)
    raise BitstreamError(f"{r.what}: unknown value mode {mode}")


def _ints_to_values(r: _Reader, mode: int, state, q: np.ndarray) -> np.ndarray:
    if mode == VALUES_QUANTIZED:
        levels, (lo, hi) = state
        if q.size and (q.min() < 0 or q.max() > levels):
            raise BitstreamError(f"{r.what}: quantized value out of range 0..{levels}")
        return lo + q * ((hi - lo) / levels)
    if mode == VALUES_DECIMAL:
        ds, neg = state
        if q.size and np.abs(q).max() >= 1 << 53:
            raise BitstreamError(f"{r.what}: decimal value out of range")
        x = q.astype(np.float64) / _POW10[np.asarray(ds, dtype=np.int64)]
        flat = x.reshape(-1)
        if neg.size and (flat[neg] != 0).any():
            raise BitstreamError(f"{r.what}: negative zero at a non-zero value")
        flat[neg] = -0.0
        return x
    if mode == VALUES_FLOAT32:
        if q.size and (q.min() < -(1 << 31) or q.max() >= 1 << 31):
            raise BitstreamError(f"{r.what}: float32 pattern out of range")
        return _float32_values(q)
    # VALUES_8BIT
    if q.size and (q.min() < 0 or q.max() > 255):
        raise BitstreamError(f"{r.what}: colour value out of range 0..255")
    return q / 255.0


# ----------------------------------------------------------------------------------------------------
# UV prediction: breadth-first parallelograms over the UV mesh
# ----------------------------------------------------------------------------------------------------


def _group_pairs(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair ``(i, j)``, ``i != j``, of entries with the same ``key`` (i-major, stable)."""
    n = key.size
    hs = np.argsort(key, kind="stable")
    sk = key[hs]
    first = np.concatenate([[True], sk[1:] != sk[:-1]]) if n else np.zeros(0, dtype=bool)
    at = np.arange(n)
    gstart = np.maximum.accumulate(np.where(first, at, 0)) if n else at
    gid = np.cumsum(first) - 1
    gsize = np.bincount(gid)[gid] if n else at
    i_parts, j_parts = [], []
    for d in range(1, int(gsize.max()) if n else 1):  # d-th other member of the group, cyclically
        ok = gsize > d
        s = at[ok]
        other = gstart[ok] + (s - gstart[ok] + d) % gsize[ok]
        i_parts.append(hs[s])
        j_parts.append(hs[other])
    if not i_parts:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    i, j = np.concatenate(i_parts), np.concatenate(j_parts)
    o = np.lexsort((j, i))
    return i[o], j[o]


def uv_schedule(face_sizes, uv_index, n_uv: int) -> dict:
    """Decoding order and predictors of ``n_uv`` UV values, from the connectivity alone.

    The UV mesh is the fan triangulation of the polygons in UV indices (triangles with a corner
    without UV, or a repeated UV, are left out), grouped in edge-connected components; each
    component's lowest triangle is its seed. After the seeds, UVs are decoded in layers: a layer is
    every UV that is the third corner of a triangle whose other two corners are known. Each is
    predicted by the rounded mean of its *parallelograms* ``a + b - o`` whose three UVs are known:
    one per triangle ``(a, b, c)`` and triangle ``(b, a, o)`` across its edge, and one per quad
    ``(c, a, o, b)`` (the quad's fourth corner); with none, by ``(a + b) // 2`` of its lowest triangle.

    Parameters
    ----------
    face_sizes : (P,) int array
    uv_index : (C,) int array
        UV of every corner, ``-1`` for none.
    n_uv : int
        T, the number of UV values.

    Returns
    -------
    dict
        ``chain (S,)``: the seed triangles' UVs (first occurrence, seed after seed), then the UVs in
        no triangle in index order -- each predicted by the one before it (the first by 0);
        ``layers``: list of dicts with ``c (n,)`` the layer's UVs, ``owner, a, b, o (m,)`` its
        parallelograms (``owner`` indexes ``c``), ``mid (n,) bool`` (no parallelogram) and
        ``ma, mb (n,)`` the corners of the midpoint prediction. Every UV appears exactly once.
    """
    T = int(n_uv)
    sizes = np.asarray(face_sizes, dtype=np.int64)
    uvi = np.asarray(uv_index, dtype=np.int64)
    tri = _uv_triangles(sizes, uvi)
    in_tri = np.zeros(T, dtype=bool)
    in_tri[tri.ravel()] = True
    seedv = np.zeros(0, dtype=np.int64)
    layers = []
    if tri.shape[0]:
        # half-edge h = 3t + j is the edge of triangle t opposite its corner j
        ea = tri[:, [1, 2, 0]].ravel()
        eb = tri[:, [2, 0, 1]].ravel()
        h1, h2 = _group_pairs(np.minimum(ea, eb) * T + np.maximum(ea, eb))
        seedv = _uv_seeds(tri, h1, h2)
        corner = tri.ravel()
        grams = _uv_parallelograms(sizes, uvi, T, (corner[h1], ea[h1], eb[h1], corner[h2]))
        # triangles of every UV (CSR)
        vt = np.argsort(corner, kind="stable") // 3
        vptr = np.concatenate([[0], np.cumsum(np.bincount(corner, minlength=T))])
    chain = np.concatenate([seedv, np.flatnonzero(~in_tri)]).astype(np.int64)
    known = np.zeros(T, dtype=bool)
    known[chain] = True
    frontier = seedv
    while frontier.size:
        cand = np.unique(vt[_ranges(vptr[frontier], vptr[frontier + 1])])
        layer = _uv_layer(tri, cand, known, grams)
        if layer is None:
            break
        layers.append(layer)
        known[layer["c"]] = True
        frontier = layer["c"]
    if not known.all():  # pragma: no cover - every triangle is edge-connected to its seed
        raise RuntimeError("UV schedule does not reach every UV")
    return {"chain": chain, "layers": layers}


def _uv_triangles(sizes: np.ndarray, uvi: np.ndarray) -> np.ndarray:
    """The UV mesh's triangles ``(K, 3)``: the polygons' fan triangulation in UV indices, less those
    with a corner without UV or a repeated UV."""
    tri, _ = fan_triangulate(sizes, uvi)
    ok = (
        (tri >= 0).all(axis=1)
        & (tri[:, 0] != tri[:, 1])
        & (tri[:, 1] != tri[:, 2])
        & (tri[:, 0] != tri[:, 2])
    )
    return tri[ok]


def _uv_seeds(tri: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """The UVs of every edge-connected component's lowest triangle (first occurrence, seed after seed);
    ``h1, h2``: the pairs of half-edges on one edge."""
    K = tri.shape[0]
    A = sp.csr_matrix((np.ones(h1.size), (h1 // 3, h2 // 3)), shape=(K, K))
    _, comp = connected_components(A, directed=False)
    _, seeds = np.unique(comp, return_index=True)
    sv = tri[np.sort(seeds)].ravel()
    _, fi = np.unique(sv, return_index=True)
    return sv[np.sort(fi)]


def _uv_parallelograms(sizes: np.ndarray, uvi: np.ndarray, T: int, across: tuple) -> tuple:
    """Every parallelogram that can predict a UV, ``(pc, pa, pb, po, pptr)`` sorted by the predicted
    UV ``pc`` (``pptr (T + 1,)``: CSR rows): those ``across`` triangle edges, then one per quad corner."""
    pc, pa, pb, po = across
    start = np.cumsum(sizes) - sizes
    quads = start[sizes == 4][:, None] + np.arange(4)
    qv = uvi[quads] if quads.size else np.zeros((0, 4), dtype=np.int64)
    qv = qv[(qv >= 0).all(axis=1) & (np.sort(qv, axis=1)[:, 1:] != np.sort(qv, axis=1)[:, :-1]).all(axis=1)]
    for k in range(4):
        pc, pa, pb, po = (
            np.r_[pc, qv[:, k]],
            np.r_[pa, qv[:, (k + 1) % 4]],
            np.r_[pb, qv[:, (k + 3) % 4]],
            np.r_[po, qv[:, (k + 2) % 4]],
        )
    srt = np.argsort(pc, kind="stable")
    pc, pa, pb, po = pc[srt], pa[srt], pb[srt], po[srt]
    pptr = np.concatenate([[0], np.cumsum(np.bincount(pc, minlength=T))])
    return pc, pa, pb, po, pptr


def _uv_layer(tri: np.ndarray, cand: np.ndarray, known: np.ndarray, grams: tuple) -> dict | None:
    """The next layer of :func:`uv_schedule` from the candidate triangles ``cand`` (None: none has two
    known corners): every UV that is the third corner of one, its known parallelograms, its midpoint."""
    _, pa, pb, po, pptr = grams
    kn = known[tri[cand]]
    sel = kn.sum(axis=1) == 2
    if not sel.any():
        return None
    t = cand[sel]
    j = np.argmin(kn[sel], axis=1)
    c = tri[t, j]
    pick = np.lexsort((t, c))  # per UV its lowest triangle (for the midpoint)
    cs = c[pick]
    pick = pick[np.concatenate([[True], cs[1:] != cs[:-1]])]
    c, t, j = c[pick], t[pick], j[pick]
    rows = _ranges(pptr[c], pptr[c + 1])
    owner = np.repeat(np.arange(c.size), pptr[c + 1] - pptr[c])
    good = known[pa[rows]] & known[pb[rows]] & known[po[rows]]
    rows, owner = rows[good], owner[good]
    return {
        "c": c,
        "owner": owner,
        "a": pa[rows],
        "b": pb[rows],
        "o": po[rows],
        "mid": np.bincount(owner, minlength=c.size) == 0,
        "ma": tri[t, (j + 1) % 3],
        "mb": tri[t, (j + 2) % 3],
    }


def _ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(lo[i], hi[i])``."""
    n = hi - lo
    tot = int(n.sum())
    return np.repeat(lo - (np.cumsum(n) - n), n) + np.arange(tot)


def _delta_schedule(n: int) -> dict:
    return {"chain": np.arange(n, dtype=np.int64), "layers": []}


def _layer_prediction(x: np.ndarray, layer: dict, clip) -> tuple[np.ndarray, np.ndarray]:
    """Prediction ``(n, k)`` of a layer's UVs from known ``x``, and its parallelogram count ``(n,)``."""
    n, k = layer["c"].size, x.shape[1]
    owner = layer["owner"]
    count = np.bincount(owner, minlength=n)
    total = np.zeros((n, k), dtype=np.int64)
    np.add.at(total, owner, x[layer["a"]] + x[layer["b"]] - x[layer["o"]])
    c = np.maximum(count, 1)[:, None]
    pred = (2 * total + c) // (2 * c)  # rounded mean, halves up
    mid = layer["mid"]
    pred[mid] = (x[layer["ma"][mid]] + x[layer["mb"][mid]]) // 2
    return (pred if clip is None else np.clip(pred, clip[0], clip[1])), count


def _residuals(x: np.ndarray, sched: dict, clip) -> list[np.ndarray]:
    """Residuals ``[seed, midpoint, one parallelogram, several]`` (each ``(., k)``), schedule order."""
    k = x.shape[1]
    chain = sched["chain"]
    out = [np.diff(x[chain], axis=0, prepend=np.zeros((1, k), dtype=np.int64))]
    parts = [[], [], []]
    for layer in sched["layers"]:
        pred, count = _layer_prediction(x, layer, clip)
        res = x[layer["c"]] - pred
        kind = np.minimum(count, 2)
        for i in range(3):
            parts[i].append(res[kind == i])
    for p in parts:
        out.append(np.concatenate(p) if p else np.zeros((0, k), dtype=np.int64))
    return out


def _unpredict(res: list[np.ndarray], sched: dict, n: int, k: int, clip) -> np.ndarray:
    x = np.zeros((n, k), dtype=np.int64)
    x[sched["chain"]] = np.cumsum(res[0], axis=0)
    at = [0, 0, 0]
    for layer in sched["layers"]:
        pred, count = _layer_prediction(x, layer, clip)
        kind = np.minimum(count, 2)
        r = np.empty_like(pred)
        for i in range(3):
            m = kind == i
            nm = int(m.sum())
            r[m] = res[1 + i][at[i] : at[i] + nm]
            at[i] += nm
        x[layer["c"]] = pred + r
    return x


def _kind_counts(sched: dict) -> list[int]:
    n = [int(sched["chain"].size), 0, 0, 0]
    for layer in sched["layers"]:
        kind = np.minimum(np.bincount(layer["owner"], minlength=layer["c"].size), 2)
        for i in range(3):
            n[1 + i] += int((kind == i).sum())
    return n


def _encode_residuals(res: list[np.ndarray]) -> bytes:
    return b"".join(_blob(encode_uints(zigzag(r.ravel()))) for r in res)


def _decode_residuals(r: _Reader, sched: dict, k: int) -> list[np.ndarray]:
    return [unzigzag(_uints(r, n * k)).reshape(n, k) for n in _kind_counts(sched)]


# ----------------------------------------------------------------------------------------------------
# UV values
# ----------------------------------------------------------------------------------------------------


def _encode_uv(uv: np.ndarray, face_sizes, uv_index, exact: bool, levels: int) -> bytes:
    T = uv.shape[0]
    if not exact and np.isfinite(uv).all():
        mode, (header, q) = VALUES_QUANTIZED, _quantize_uv(uv, levels)
        clip = (0, levels)
    else:
        mode, header, q = _exact_ints(uv)
        clip = None
    out = []
    para = uv_schedule(face_sizes, uv_index, T)
    for pred, sched in ((PRED_PARALLELOGRAM, para), (PRED_DELTA, _delta_schedule(T))):
        body = _encode_residuals(_residuals(q, sched, clip))
        out.append(bytes([mode]) + header + bytes([pred]) + body)
    return _varint(T) + min(out, key=len)


def _decode_uv(r: _Reader, face_sizes, uv_index, T: int) -> np.ndarray:
    mode = r.byte()
    state, clip = _read_values(r, mode, (T, 2))
    if mode == VALUES_8BIT:
        raise BitstreamError(f"{r.what}: 8-bit mode for UVs")
    pred = r.byte()
    if pred == PRED_PARALLELOGRAM:
        sched = uv_schedule(face_sizes, uv_index, T)
    elif pred == PRED_DELTA:
        sched = _delta_schedule(T)
    else:
        raise BitstreamError(f"{r.what}: unknown UV predictor {pred}")
    res = _decode_residuals(r, sched, 2)
    r.end()
    return _ints_to_values(r, mode, state, _unpredict(res, sched, T, 2, clip))


# ----------------------------------------------------------------------------------------------------
# colours
# ----------------------------------------------------------------------------------------------------


def _tree_decode(parent: np.ndarray, res: np.ndarray) -> np.ndarray:
    """``x[v] = res[v] + x[parent[v]]`` (roots: ``parent = -1``) by pointer jumping."""
    n = parent.size
    Z = n
    ptr = np.append(np.where(parent < 0, Z, parent), Z)
    off = np.concatenate([res, np.zeros((1, res.shape[1]), dtype=np.int64)])
    for _ in range(64):
        if (ptr == Z).all():
            break
        off = off + off[ptr]
        ptr = ptr[ptr]
    else:  # pragma: no cover - a BFS forest has depth < 2^64
        raise BitstreamError(f"{WHAT}: unresolvable colour tree")
    return off[:-1]


def _encode_colors(colors: np.ndarray, original_faces, exact: bool) -> bytes:
    N, k = colors.shape
    q8 = None
    if np.isfinite(colors).all() and (colors.size == 0 or (colors.min() >= 0 and colors.max() <= 1)):
        q8 = np.rint(colors * 255.0).astype(np.int64)
        if not np.array_equal((q8 / 255.0).view(np.int64), np.ascontiguousarray(colors).view(np.int64)):
            q8 = None  # 8 bits would lose something: colours are always kept exactly (they are small)
    if q8 is not None:
        mode, header, q = VALUES_8BIT, b"", q8
    else:
        mode, header, q = _exact_ints(colors)
    cands = []
    cands.append((PRED_DELTA, np.diff(q, axis=0, prepend=np.zeros((1, k), dtype=np.int64))))
    if original_faces is not None and N > 1:
        parent = spanning_parents(original_faces, N)
        base = np.where((parent >= 0)[:, None], q[np.maximum(parent, 0)], 0)
        cands.append((PRED_TREE, q - base))
    out = [bytes([mode]) + header + bytes([p]) + _blob(encode_uints(zigzag(res.ravel()))) for p, res in cands]
    return _varint(N, k) + min(out, key=len)


def _decode_colors(r: _Reader, original_faces, n_original: int) -> np.ndarray:
    N = r.varint()
    k = r.varint()
    if N != n_original or k not in (3, 4):
        raise BitstreamError(
            f"{r.what}: colours for {N} vertices x {k} channels, expected {n_original} x 3|4"
        )
    mode = r.byte()
    state, _ = _read_values(r, mode, (N, k))
    if mode == VALUES_QUANTIZED:
        raise BitstreamError(f"{r.what}: UV quantization mode for colours")
    pred = r.byte()
    res = unzigzag(_uints(r, N * k)).reshape(N, k)
    r.end()
    if pred == PRED_DELTA:
        q = np.cumsum(res, axis=0)
    elif pred == PRED_TREE and original_faces is not None:
        q = _tree_decode(spanning_parents(original_faces, N), res)
    else:
        raise BitstreamError(f"{r.what}: unknown colour predictor {pred}")
    return _ints_to_values(r, mode, state, q)


# ----------------------------------------------------------------------------------------------------
# text: statements, materials, extras; mtllib names
# ----------------------------------------------------------------------------------------------------


def _pack_text(data: bytes) -> bytes:
    deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
    cands = [
        bytes([TEXT_STORED]) + data,
        bytes([TEXT_DEFLATE]) + deflate.compress(data) + deflate.flush(),
        bytes([TEXT_LZMA]) + lzma.compress(data, format=lzma.FORMAT_RAW, filters=_LZMA_TEXT),
    ]
    best = min(cands, key=len)
    return _varint(len(data)) + best


def _unpack_text(r: _Reader) -> bytes:
    n = r.varint(MAX_TEXT, "text length")
    mode = r.byte()
    data = r.rest()
    try:
        if mode == TEXT_STORED:
            raw = data
        elif mode == TEXT_DEFLATE:
            raw = zlib.decompressobj(-15).decompress(data, n + 1)
        elif mode == TEXT_LZMA:
            raw = lzma.LZMADecompressor(format=lzma.FORMAT_RAW, filters=_LZMA_TEXT).decompress(data, n + 1)
        else:
            raise BitstreamError(f"{r.what}: unknown text mode {mode}")
    except (zlib.error, lzma.LZMAError) as exc:
        raise BitstreamError(f"{r.what}: corrupt compressed text ({exc})") from None
    if len(raw) != n:
        raise BitstreamError(f"{r.what}: {len(raw)} bytes of text, expected {n}")
    return raw


def _encode_text(surface: Surface) -> bytes:
    st = surface.statements
    fb = np.asarray([s[0] for s in st], dtype=np.int64)
    codes = bytes(STATEMENT_KEYWORDS.index(s[1]) if s[1] in STATEMENT_KEYWORDS else KEYWORD_OTHER for s in st)
    parts = [_varint(len(st)), write_uvarints(zigzag(np.diff(fb, prepend=0))), codes]
    for _, kw, rest in st:
        if kw not in STATEMENT_KEYWORDS:
            parts.append(_text_blob(kw))
        parts.append(_text_blob(rest))
    contents: dict[bytes, int] = {}
    parts.append(_varint(len(surface.materials)))
    for name, data in surface.materials.items():
        parts.append(_text_blob(name))
        parts.append(_varint(contents.setdefault(bytes(data), len(contents))))
    parts.append(_varint(len(contents)))
    parts.extend(_blob(c) for c in contents)
    extras = ""
    if surface.extras:
        try:
            extras = json.dumps(surface.extras, ensure_ascii=False, separators=(",", ":"))
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"surface extras are not JSON-ready ({exc})") from None
    parts.append(_text_blob(extras))
    return _pack_text(b"".join(parts))


def _decode_text(r: _Reader, P: int) -> tuple[tuple, dict, dict]:
    t = _Reader(_unpack_text(r), r.what)
    n = t.varint(MAX_TEXT, "statement count")
    fb = np.cumsum(unzigzag(t.varints(n)))
    if fb.size and (fb.min() < 0 or fb.max() > P):
        raise BitstreamError(f"{r.what}: statement position out of range 0..{P}")
    t._need(n)
    codes = t.buf[t.pos : t.pos + n]
    t.pos += n
    st = []
    for i, code in enumerate(codes):
        if code == KEYWORD_OTHER:
            kw = t.text()
        elif code < len(STATEMENT_KEYWORDS):
            kw = STATEMENT_KEYWORDS[code]
        else:
            raise BitstreamError(f"{r.what}: unknown statement keyword code {code}")
        st.append((int(fb[i]), kw, t.text()))
    n_mat = t.varint(MAX_TEXT, "material count")
    names = []
    for _ in range(n_mat):
        names.append((t.text(), t.varint()))
    n_unique = t.varint(n_mat, "material content count")
    blobs = [t.blob() for _ in range(n_unique)]
    materials = {}
    for name, i in names:
        if i >= n_unique:
            raise BitstreamError(f"{r.what}: material {name!r} refers to content {i} of {n_unique}")
        materials[name] = blobs[i]
    if len(materials) != n_mat:
        raise BitstreamError(f"{r.what}: duplicate material library name")
    ex = t.text()
    t.end()
    extras = {}
    if ex:
        try:
            extras = json.loads(ex)
        except ValueError as exc:
            raise BitstreamError(f"{r.what}: corrupt extras ({exc})") from None
        if not isinstance(extras, dict):
            raise BitstreamError(f"{r.what}: extras are not a JSON object")
    return tuple(st), materials, extras


def _encode_mtllib(mtllib: tuple) -> bytes:
    head = _varint(len(mtllib))
    if all(m == mtllib[0] for m in mtllib):
        return (
            head + bytes([MTLLIB_SAME]) + _varint(len(mtllib[0])) + b"".join(_text_blob(s) for s in mtllib[0])
        )
    if all(len(m) == 1 for m in mtllib):
        return head + bytes([MTLLIB_NAMES]) + encode_names([m[0] for m in mtllib], files=False)
    counts = write_uvarints([len(m) for m in mtllib])
    return (
        head + bytes([MTLLIB_LISTS]) + counts + _pack_text(b"".join(_text_blob(s) for m in mtllib for s in m))
    )


def _decode_mtllib(r: _Reader, n_frames: int) -> tuple:
    n = r.varint()
    if n != n_frames:
        raise BitstreamError(f"{r.what}: mtllib names for {n} frames, the file has {n_frames}")
    mode = r.byte()
    if mode == MTLLIB_SAME:
        k = r.varint(MAX_TEXT, "library count")
        one = tuple(r.text() for _ in range(k))
        r.end()
        return (one,) * n
    if mode == MTLLIB_NAMES:
        try:
            names = decode_names(r.rest(), n, files=False)  # library paths may hold folders
        except BitstreamError as exc:
            raise BitstreamError(f"{r.what}: {exc}") from None
        return tuple((s,) for s in names)
    if mode == MTLLIB_LISTS:
        counts = r.varints(n)
        t = _Reader(_unpack_text(r), r.what)
        if int(counts.sum()) > MAX_TEXT:
            raise BitstreamError(f"{r.what}: implausible library name count")
        out = tuple(tuple(t.text() for _ in range(int(c))) for c in counts)
        t.end()
        return out
    raise BitstreamError(f"{r.what}: unknown mtllib mode {mode}")


# ----------------------------------------------------------------------------------------------------
# normal rules and custom normals (part 8)
# ----------------------------------------------------------------------------------------------------


def octahedral_encode(n: np.ndarray, bits: int = OCT_BITS) -> np.ndarray:
    """Unit vectors ``(K, 3)`` as octahedral integer coordinates ``(K, 2)`` in ``0 .. 2**bits - 1``."""
    n = np.asarray(n, dtype=np.float64)
    p = n[:, :2] / np.abs(n).sum(axis=1, keepdims=True)
    neg = n[:, 2] < 0
    sign = np.where(p >= 0, 1.0, -1.0)
    p = np.where(neg[:, None], (1.0 - np.abs(p[:, ::-1])) * sign, p)
    top = (1 << bits) - 1
    return np.clip(np.rint((p * 0.5 + 0.5) * top), 0, top).astype(np.int64)


def octahedral_decode(q: np.ndarray, bits: int = OCT_BITS) -> np.ndarray:
    """Inverse of :func:`octahedral_encode`: unit vectors ``(K, 3)``."""
    p = np.asarray(q, dtype=np.float64) / ((1 << bits) - 1) * 2.0 - 1.0
    z = 1.0 - np.abs(p).sum(axis=1)
    t = np.maximum(-z, 0.0)
    xy = p - np.where(p >= 0, t[:, None], -t[:, None])
    v = np.concatenate([xy, z[:, None]], axis=1)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _encode_normal_rules(surface: Surface) -> bytes:
    rules = surface.normal_rule
    local = rules == NORMAL_RULE_COUNT - 1
    q = octahedral_encode(surface.normal_local[local]) if local.any() else np.zeros((0, 2), np.int64)
    return _varint(rules.size) + _blob(encode_uints(rules)) + _blob(encode_uints(q.ravel()))


def _decode_normal_rules(r: _Reader, Q: int) -> tuple[np.ndarray, np.ndarray | None]:
    n = r.varint(MAX_VALUES, "normal count")
    if n != Q:
        raise BitstreamError(f"{r.what}: rules for {n} normals, the normal index part has {Q}")
    rules = _uints(r, n)
    if rules.size and rules.max() >= NORMAL_RULE_COUNT:
        raise BitstreamError(f"{r.what}: unknown normal rule {int(rules.max())}")
    local = rules == NORMAL_RULE_COUNT - 1
    k = int(local.sum())
    q = _uints(r, 2 * k).reshape(k, 2)
    r.end()
    if q.size and q.max() >= 1 << OCT_BITS:
        raise BitstreamError(f"{r.what}: octahedral coordinate out of range")
    out = None
    if k:
        out = np.full((n, 3), np.nan)
        out[local] = octahedral_decode(q)
    return rules, out


# ----------------------------------------------------------------------------------------------------
# the section
# ----------------------------------------------------------------------------------------------------


def _is_empty(surface: Surface | None) -> bool:
    return surface is None or (surface.is_plain and not surface.extras)


def _check_surface(surface: Surface, n_original: int) -> None:
    if not isinstance(surface, Surface):
        raise ParameterError(f"surface must be a sequence.Surface or None, got {type(surface).__name__}")
    c = surface.face_corners
    if c.size and (c.min() < 0 or c.max() >= n_original):
        raise ParameterError(f"surface corners index vertices 0..{int(c.max())} but there are {n_original}")
    if surface.uv is not None and (surface.uv.ndim != 2 or surface.uv.shape[1] != 2):
        raise ParameterError(f"surface uv must have shape (T, 2), got {surface.uv.shape}")
    for name, vals in (("uv", surface.uv), ("normals", surface.normals)):
        if vals is not None and vals.shape[0] > MAX_VALUES:
            raise ParameterError(f"surface has {vals.shape[0]} {name}; at most {MAX_VALUES} are supported")
    col = surface.colors
    if col is not None and (col.ndim != 2 or col.shape[0] != n_original or col.shape[1] not in (3, 4)):
        raise ParameterError(f"surface colors must have shape ({n_original}, 3|4), got {col.shape}")
    for s in surface.statements:
        if len(s) != 3 or not 0 <= int(s[0]) <= surface.n_polygons:
            raise ParameterError(f"surface statement {s!r}: expected (faces_before 0..P, keyword, text)")
    for name, data in surface.materials.items():
        if not isinstance(data, bytes | bytearray):
            raise ParameterError(f"material library {name!r}: contents must be bytes")


def encode_surface(
    surface: Surface | None,
    n_original: int,
    *,
    exact: bool = False,
    uv_precision: int = 8192,
    original_faces=None,
    n_frames: int | None = None,
) -> bytes:
    """The ATTRIBUTES section of a sequence: ``b""`` for a plain triangle mesh.

    Parameters
    ----------
    surface : Surface or None
        The input's polygons and attributes (input vertex indices). Its fan triangles
        (``surface.triangles()[0]``) must be the connectivity section's faces
        (``cleaning.original_faces``): the polygon corners are rebuilt from them, not stored.
    n_original : int
        N0, vertices of the input files.
    exact : bool
        Store UV values exactly instead of quantized: bit-exact float64 for values that are decimals
        with at most 15 digits (OBJ's ``vt 0.625000 0.500000``), else rounded to float32 and
        bit-exact float32. Without it UVs are quantized; values the default cannot hold (non-finite
        UVs) are stored exactly anyway. Colours are always exact (8 bits when they are ``k / 255``).
    uv_precision : int
        Default quantization: no UV moves by more than ``1 / uv_precision`` of its axis' range
        (``L = ceil(uv_precision / 2)`` steps per range), up to float64 rounding.
    original_faces : (M0, 3) int array, optional
        The connectivity section's triangles; when given, checked against the surface's fan
        triangles (the decoder rebuilds the polygons from them).
    n_frames : int, optional
        F; when given, ``surface.mtllib`` must hold one entry per frame (or none).

    Returns
    -------
    bytes
    """
    n_original = int(n_original)
    if not isinstance(uv_precision, int | np.integer) or not 2 <= int(uv_precision) <= 2 * MAX_UV_LEVELS:
        raise ParameterError(
            f"uv_precision must be an integer in 2..{2 * MAX_UV_LEVELS}, got {uv_precision!r}"
        )
    if _is_empty(surface):
        return b""
    _check_surface(surface, n_original)
    _check_fits_sequence(surface, original_faces, n_frames)
    levels = (int(uv_precision) + 1) // 2
    sizes, corners = surface.face_sizes, surface.face_corners
    contexts = (
        _corner_contexts(sizes, corners) if surface.uv is not None or surface.normals is not None else None
    )
    parts = []
    if not surface.is_triangles:
        parts.append((PART_SIZES, _encode_sizes(sizes)))
    if surface.uv is not None:
        parts.append(
            (PART_UV_INDEX, _varint(surface.uv.shape[0]) + _encode_index(surface.uv_index, corners, contexts))
        )
        parts.append((PART_UV, _encode_uv(surface.uv, sizes, surface.uv_index, exact, levels)))
    if surface.normals is not None:
        parts.append(
            (
                PART_NORMAL_INDEX,
                _varint(surface.normals.shape[0]) + _encode_index(surface.normal_index, corners, contexts),
            )
        )
    if surface.colors is not None:
        tri = surface.triangles()[0] if sizes.size else None
        parts.append((PART_COLORS, _encode_colors(surface.colors, tri, exact)))
    if surface.statements or surface.materials or surface.extras:
        parts.append((PART_TEXT, _encode_text(surface)))
    if surface.mtllib:
        parts.append((PART_MTLLIB, _encode_mtllib(surface.mtllib)))
    if surface.normals is not None and surface.normal_rule is not None and surface.normal_rule.any():
        parts.append((PART_NORMAL_RULES, _encode_normal_rules(surface)))
    head = bytes([LAYOUT_1]) + _varint(surface.n_polygons, corners.size, len(parts))
    return head + b"".join(bytes([pid]) + _blob(p) for pid, p in parts)


def _check_fits_sequence(surface: Surface, original_faces, n_frames) -> None:
    """Refuse a surface whose fan triangles are not ``original_faces`` (when given) or whose ``mtllib``
    is not one entry per frame (``n_frames``, when given)."""
    if original_faces is not None:
        fan = surface.triangles()[0]
        if not np.array_equal(fan, np.asarray(original_faces, dtype=np.int64).reshape(-1, 3)):
            raise ParameterError(
                "surface polygons do not fan-triangulate to the connectivity's faces "
                f"({fan.shape[0]} fan triangles, {len(original_faces)} faces)"
            )
    if n_frames is not None and surface.mtllib and len(surface.mtllib) != int(n_frames):
        raise ParameterError(f"surface mtllib has {len(surface.mtllib)} entries for {int(n_frames)} frames")


def _parts(buf: bytes) -> tuple[int, int, dict[int, bytes]]:
    r = _Reader(buf, WHAT)
    layout = r.byte()
    if layout != LAYOUT_1:
        raise BitstreamError(f"{WHAT}: unknown layout {layout}")
    P = r.varint()
    C = r.varint()
    n = r.varint(len(PART_NAMES), "part count")
    parts: dict[int, bytes] = {}
    last = 0
    for _ in range(n):
        pid = r.byte()
        if pid not in PART_NAMES or pid <= last:
            raise BitstreamError(f"{WHAT}: unknown or out-of-order part id {pid}")
        parts[pid] = r.blob()
        last = pid
    r.end()
    if (PART_UV_INDEX in parts) != (PART_UV in parts):
        raise BitstreamError(f"{WHAT}: UV indices and UV values must come together")
    if PART_NORMAL_RULES in parts and PART_NORMAL_INDEX not in parts:
        raise BitstreamError(f"{WHAT}: normal rules without normal indices")
    return P, C, parts


def decode_surface(buf: bytes, original_faces, n_original: int, n_frames: int) -> Surface | None:
    """Inverse of :func:`encode_surface`.

    Parameters
    ----------
    buf : bytes
        The section (``b""``: a plain triangle mesh).
    original_faces : (M0, 3) int array
        The connectivity section's fan triangles (input vertex indices).
    n_original : int
        N0 from the header.
    n_frames : int
        F from the header (``mtllib`` holds one entry per frame).

    Returns
    -------
    Surface or None
        ``None`` for an empty section. ``normals`` (when the input had some) are zeros ``(Q, 3)``:
        recompute them from decoded positions with :func:`~meshlab_motion.sequence.recompute_normals`.

    Raises
    ------
    BitstreamError
        Truncated, corrupt or inconsistent with the counts given.
    """
    buf = bytes(buf)
    if not buf:
        return None
    tri = np.asarray(original_faces, dtype=np.int64).reshape(-1, 3)
    M0 = tri.shape[0]
    P, C, parts = _parts(buf)

    def reader(pid):
        return _Reader(parts[pid], f"{WHAT} ({PART_NAMES[pid]})")

    sizes, corners = _decode_polygons(reader, parts, tri, P, C)
    uv = uv_index = normals = normal_index = colors = None
    contexts = _corner_contexts(sizes, corners) if PART_UV in parts or PART_NORMAL_INDEX in parts else None
    if PART_UV in parts:
        r = reader(PART_UV_INDEX)
        T = r.varint(MAX_VALUES, "UV count")
        uv_index = _decode_index(r, corners, contexts, T)
        r = reader(PART_UV)
        if r.varint() != T:
            raise BitstreamError(f"{r.what}: UV count differs from the UV index part's {T}")
        uv = _decode_uv(r, sizes, uv_index, T)
    if PART_NORMAL_INDEX in parts:
        r = reader(PART_NORMAL_INDEX)
        Q = r.varint(MAX_VALUES, "normal count")
        normal_index = _decode_index(r, corners, contexts, Q)
        normals = np.zeros((Q, 3))
    normal_rule = normal_local = None
    if PART_NORMAL_RULES in parts:
        normal_rule, normal_local = _decode_normal_rules(reader(PART_NORMAL_RULES), Q)
    if PART_COLORS in parts:
        colors = _decode_colors(reader(PART_COLORS), tri if M0 else None, int(n_original))
    statements, materials, extras = (), {}, {}
    if PART_TEXT in parts:
        statements, materials, extras = _decode_text(reader(PART_TEXT), P)
    mtllib = _decode_mtllib(reader(PART_MTLLIB), int(n_frames)) if PART_MTLLIB in parts else ()
    if corners.size and corners.max() >= n_original:
        raise BitstreamError(f"{WHAT}: corner index out of range 0..{int(n_original) - 1}")
    try:
        return Surface(
            face_sizes=sizes,
            face_corners=corners,
            uv=uv,
            uv_index=uv_index,
            normals=normals,
            normal_index=normal_index,
            colors=colors,
            statements=statements,
            mtllib=mtllib,
            materials=materials,
            extras=extras,
            normal_rule=normal_rule,
            normal_local=normal_local,
        )
    except SequenceError as exc:
        raise BitstreamError(f"{WHAT}: {exc}") from None


def _decode_polygons(reader, parts: dict, tri: np.ndarray, P: int, C: int) -> tuple[np.ndarray, np.ndarray]:
    """Polygon sizes ``(P,)`` and corners ``(C,)`` from the sizes part (all triangles without it) and the
    fan triangles ``tri (M0, 3)``."""
    M0 = tri.shape[0]
    if P > M0 or C != M0 + 2 * P:
        raise BitstreamError(f"{WHAT}: {P} polygons with {C} corners do not make {M0} fan triangles")
    if PART_SIZES in parts:
        sizes = _decode_sizes(reader(PART_SIZES), P, C)
    else:
        if P != M0:
            raise BitstreamError(f"{WHAT}: no polygon sizes but {P} polygons for {M0} triangles")
        sizes = np.full(P, 3, dtype=np.int64)
    try:
        corners = polygons_from_fan(tri, sizes) if P else np.zeros(0, dtype=np.int64)
    except SequenceError as exc:
        raise BitstreamError(f"{WHAT}: {exc}") from None
    return sizes, corners


def surface_info(buf: bytes) -> dict:
    """Counts and bytes per part of an ATTRIBUTES section (what ``info`` prints), JSON-ready.

    ``bytes`` holds ``sizes``, ``uv``, ``uv_index``, ``normal_index``, ``normal_rules``, ``colors``,
    ``text`` (statements,
    materials, extras and mtllib names); the section's own framing is the rest of ``total``.
    """
    buf = bytes(buf)
    info = {"total": len(buf), "empty": not buf}
    keys = ("sizes", "uv", "uv_index", "normal_index", "normal_rules", "colors", "text")
    info["bytes"] = dict.fromkeys(keys, 0)
    if not buf:
        return info
    P, C, parts = _parts(buf)
    info.update(polygons=P, corners=C)
    if PART_SIZES in parts:
        sizes = _decode_sizes(_Reader(parts[PART_SIZES], f"{WHAT} (sizes)"), P, C)
        k, n = np.unique(sizes, return_counts=True)
        info["polygon_sizes"] = {int(a): int(b) for a, b in zip(k, n, strict=True)}
    else:
        info["polygon_sizes"] = {3: P} if P else {}
    for pid, p in parts.items():
        name = "text" if pid == PART_MTLLIB else PART_NAMES[pid]
        info["bytes"][name] += len(p)
    mode_names = {
        VALUES_QUANTIZED: "quantized",
        VALUES_DECIMAL: "decimal",
        VALUES_FLOAT32: "float32",
        VALUES_8BIT: "8-bit",
    }
    if PART_UV in parts:
        r = _Reader(parts[PART_UV], f"{WHAT} (uv)")
        info["uv_count"] = r.varint()
        mode = r.byte()
        info["uv_mode"] = mode_names.get(mode, f"#{mode}")
        if mode == VALUES_QUANTIZED:
            info["uv_levels"] = r.varint()
    if PART_NORMAL_INDEX in parts:
        info["normal_count"] = int(_Reader(parts[PART_NORMAL_INDEX], WHAT).varint())
    if PART_NORMAL_RULES in parts:
        rules, _ = _decode_normal_rules(_Reader(parts[PART_NORMAL_RULES], f"{WHAT} (normal_rules)"),
                                        info["normal_count"])
        counts = np.bincount(rules, minlength=NORMAL_RULE_COUNT)
        info["normal_rules"] = {RULE_NAMES[k]: int(c) for k, c in enumerate(counts) if c}
    if PART_COLORS in parts:
        r = _Reader(parts[PART_COLORS], f"{WHAT} (colors)")
        info["color_channels"] = int(r.varints(2)[1])
        mode = r.byte()
        info["color_mode"] = mode_names.get(mode, f"#{mode}")
    if PART_TEXT in parts:
        st, mats, extras = _decode_text(_Reader(parts[PART_TEXT], f"{WHAT} (text)"), P)
        info.update(statements=len(st), materials=len(mats), extras=sorted(extras))
    if PART_MTLLIB in parts:
        info["mtllib_frames"] = int(_Reader(parts[PART_MTLLIB], WHAT).varint())
    return info
