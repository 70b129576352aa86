"""Entropy coding primitives over constriction's ANS coder, vectorized.

Every model here is *static*: the encoder counts symbol frequencies, sends a small table, then codes a
whole array of symbols in one call of ``constriction.stream.stack.AnsCoder`` with per-symbol
probabilities. Probabilities are computed from integers with one fixed float64 formula, so the encoder
and any decoder (any machine, any thread count) build bit-identical model parameters.

Streams are sequences of little-endian ``uint32`` words (constriction's native unit). A stream holds
several arrays coded one after the other; decode them in the same order.

From format version 6 every non-empty stream but the integer blocks of :func:`encode_uints` ends with
a *sentinel*: the encoder pushes the value ``SENTINEL`` of a uniform 24-bit alphabet before anything
else, so the decoder pops it last (:meth:`StreamReader.end`) and a read past the stream's last symbol
is caught (docs/bitstream.md section 12). Whether streams carry it is :func:`stream_sentinels`'
setting (on unless a decoder of an older file turns it off) and the stream's own ``sentinel=``.
"""

from __future__ import annotations

import contextlib
import contextvars

import numpy as np

from ..errors import BitstreamError

try:  # constriction is a hard dependency; import it once here.
    import constriction

    _ANS = constriction.stream.stack.AnsCoder
    _BERNOULLI = constriction.stream.model.Bernoulli(perfect=False)
    _CATEGORICAL = constriction.stream.model.Categorical(perfect=False)
    _SENTINEL_MODEL = constriction.stream.model.Uniform(1 << 24)
except ImportError as exc:  # pragma: no cover - declared dependency
    raise ImportError("meshlab_motion.codec needs the 'constriction' package") from exc

#: Quantized probability levels of a binary context (index 0 and LEVELS-1 are "certain" and skip coding).
LEVELS = 64
_LOGIT = (np.arange(1, LEVELS - 1, dtype=np.float64) - LEVELS // 2 + 1) * 0.5  # log2 odds, level 31 = 1/2
#: p(bit = 1) of levels 1..LEVELS-2 (levels 0 and LEVELS-1 mean "all 0" / "all 1": nothing coded).
LEVEL_P = np.concatenate([[0.0], 1.0 / (1.0 + np.exp2(-_LOGIT)), [1.0]])


# ----------------------------------------------------------------------------------------------------
# varints and raw bytes
# ----------------------------------------------------------------------------------------------------


def write_uvarints(values) -> bytes:
    """LEB128 encoding of non-negative integers (vectorized over the values)."""
    v = np.asarray(values, dtype=np.uint64).ravel()
    if v.size == 0:
        return b""
    nbytes = np.ones(v.size, dtype=np.int64)
    t = v >> np.uint64(7)
    while t.any():
        nbytes += t > 0
        t >>= np.uint64(7)
    total = int(nbytes.sum())
    out = np.empty(total, dtype=np.uint8)
    start = np.concatenate([[0], np.cumsum(nbytes)[:-1]])
    for k in range(int(nbytes.max())):
        has = nbytes > k
        byte = ((v[has] >> np.uint64(7 * k)) & np.uint64(0x7F)).astype(np.uint8)
        more = (nbytes[has] > k + 1).astype(np.uint8) << 7
        out[start[has] + k] = byte | more
    return out.tobytes()


def read_uvarints(buf: bytes, count: int, pos: int = 0, *, what: str = "varints") -> tuple[np.ndarray, int]:
    """Read ``count`` LEB128 integers from ``buf[pos:]``; return ``(values int64, new_pos)``."""
    if count == 0:
        return np.zeros(0, dtype=np.int64), pos
    arr = np.frombuffer(buf, dtype=np.uint8, offset=pos)
    ends = np.flatnonzero(arr < 0x80)
    if ends.size < count:
        raise BitstreamError(f"{what}: truncated ({ends.size} of {count} values)")
    ends = ends[:count]
    starts = np.concatenate([[0], ends[:-1] + 1])
    lengths = ends - starts + 1
    if lengths.max() > 9:
        raise BitstreamError(f"{what}: value longer than 63 bits")
    vals = np.zeros(count, dtype=np.int64)
    for k in range(int(lengths.max())):
        has = lengths > k
        vals[has] |= (arr[starts[has] + k].astype(np.int64) & 0x7F) << (7 * k)
    return vals, pos + int(ends[-1]) + 1


def write_blob(b: bytes) -> bytes:
    """``b`` behind its length (a varint): a block the reader can skip or take whole."""
    return write_uvarints([len(b)]) + b


def read_blob(buf: bytes, pos: int, what: str) -> tuple[bytes, int]:
    """The block :func:`write_blob` wrote at ``buf[pos:]``: ``(bytes, new_pos)``; one line naming ``what``
    when the buffer holds less than the block announces."""
    (n,), pos = read_uvarints(buf, 1, pos, what=what)
    n = int(n)  # a Python int: positions go into ``file_info`` (JSON) and slices
    if pos + n > len(buf):
        raise BitstreamError(f"{what}: truncated block ({n} bytes announced, {len(buf) - pos} left)")
    return buf[pos : pos + n], pos + n


def zigzag(v: np.ndarray) -> np.ndarray:
    """Signed -> unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ..."""
    v = np.asarray(v, dtype=np.int64)
    return np.where(v >= 0, 2 * v, -2 * v - 1)


def unzigzag(u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=np.int64)
    return np.where(u % 2 == 0, u // 2, -(u + 1) // 2)


# ----------------------------------------------------------------------------------------------------
# ANS streams
# ----------------------------------------------------------------------------------------------------

#: The sentinel of a version-6 stream: the top value of a uniform 24-bit alphabet (probability 2^-24,
#: 24 bits; about 1.3 bytes per stream after the last word's slack, measured). Pushed first on an empty
#: coder (state 0) it leaves the state at ``SENTINEL``; a read past the last data symbol pops the
#: sentinel's state with a data model, leaving a state ``< p(symbol) <= 2^24 - 1`` (constriction's
#: models are leaky: no symbol has probability 1), which cannot decode as ``SENTINEL`` again: every
#: read past the end is caught, whatever the models.
SENTINEL = (1 << 24) - 1
_SENTINELS = contextvars.ContextVar("meshlab_motion_stream_sentinels", default=True)


@contextlib.contextmanager
def stream_sentinels(on: bool):
    """Within the block, streams are written and read with (``on``) or without the version-6 sentinel.

    The default is on (the version written); the decoder of a file of version 5 or older turns it off
    around each of its calls (``decode.V2File``), never across a ``yield``.
    """
    token = _SENTINELS.set(bool(on))
    try:
        yield
    finally:
        _SENTINELS.reset(token)



class StreamWriter:
    """Collects arrays of symbols with their models; :meth:`finish` codes them into one word stream.

    The decoder reads them back in the same order with :class:`StreamReader`.
    """

    def __init__(self, *, sentinel: bool = True):
        self._parts = []  # (kind, symbols, params)
        self._sentinel = sentinel  # (version 6) this stream ends with the sentinel

    def bits(self, bits: np.ndarray, p: np.ndarray | float) -> None:
        """Binary symbols with p(1) per symbol (scalar or array of the same length)."""
        bits = np.asarray(bits, dtype=np.int32).ravel()
        if bits.size == 0:
            return
        p = np.broadcast_to(np.asarray(p, dtype=np.float64), bits.shape)
        self._parts.append(("b", bits, np.ascontiguousarray(p)))

    def categorical(self, symbols: np.ndarray, probs: np.ndarray) -> None:
        """Symbols ``0..n-1`` with one probability row ``(m, n)`` per symbol (or one row ``(n,)``)."""
        symbols = np.asarray(symbols, dtype=np.int32).ravel()
        if symbols.size == 0:
            return
        probs = np.asarray(probs, dtype=np.float64)
        if probs.shape[-1] == 1:  # a one-symbol alphabet carries no information
            return
        if probs.ndim == 1:
            probs = np.broadcast_to(probs, (symbols.size, probs.size))
        self._parts.append(("c", symbols, np.ascontiguousarray(probs)))

    def categorical_by_context(self, symbols: np.ndarray, ctx: np.ndarray, rows: np.ndarray) -> None:
        """Symbols ``0..n-1`` with a context each (``ctx``, known to the decoder beforehand) and one
        probability row per context ``rows (R, n)``: the symbols of context 0 first (in their order),
        then of context 1, ..., each group with its row's one model -- about 20x faster than
        :meth:`categorical`'s model per symbol on large arrays (format version 3's traversal mode)."""
        symbols = np.asarray(symbols, dtype=np.int32).ravel()
        rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
        if symbols.size == 0 or rows.shape[-1] == 1:
            return
        ctx = np.asarray(ctx, dtype=np.int64).ravel()
        order = np.argsort(ctx, kind="stable")
        counts = np.bincount(ctx, minlength=rows.shape[0])
        self._parts.append(("g", symbols[order], (rows, counts)))

    def finish(self) -> bytes:
        if not self._parts:
            return b""  # no symbols: no sentinel either (a reader reads nothing from an empty stream)
        coder = _ANS()
        if self._sentinel and _SENTINELS.get():
            coder.encode_reverse(np.array([SENTINEL], dtype=np.int32), _SENTINEL_MODEL)
        for kind, sym, par in reversed(self._parts):
            if kind == "g":
                rows, counts = par
                ends = np.cumsum(counts)
                for r in range(rows.shape[0] - 1, -1, -1):
                    if counts[r]:
                        coder.encode_reverse(sym[ends[r] - counts[r] : ends[r]], _fixed_categorical(rows[r]))
                continue
            coder.encode_reverse(sym, _BERNOULLI if kind == "b" else _CATEGORICAL, par)
        return coder.get_compressed().astype("<u4").tobytes()


#: Probability entries a categorical decode with one model for every symbol holds at once (the
#: symbols are decoded in pieces): a large alphabet and a large count cannot ask for gigabytes.
_PROBABILITY_ENTRIES = 1 << 20


def _fixed_categorical(p: np.ndarray):
    """constriction's leaky categorical model of one probability row."""
    return constriction.stream.model.Categorical(np.ascontiguousarray(p, dtype=np.float64), perfect=False)


class StreamReader:
    """Reads back, in order, what a :class:`StreamWriter` coded."""

    def __init__(self, data: bytes, *, what: str = "stream", sentinel: bool = True):
        if len(data) % 4:
            raise BitstreamError(f"{what}: length {len(data)} is not a multiple of 4")
        self.what = what
        self._sentinel = sentinel and _SENTINELS.get()
        self._empty = len(data) == 0
        words = np.frombuffer(data, dtype="<u4").astype(np.uint32)
        try:
            self._coder = _ANS(words)
        except Exception as exc:  # constriction rejects e.g. a zero top word
            raise BitstreamError(f"{what}: corrupt entropy-coded stream ({exc})") from None

    def _past_end(self, n: int) -> None:
        """An empty stream holds no symbols: with sentinels, any read from it is past its end."""
        if self._empty and self._sentinel and n:
            raise BitstreamError(
                f"{self.what}: {n} symbols read from an empty entropy-coded stream (corrupt or forged counts)"
            )

    def bits(self, n: int, p: np.ndarray | float) -> np.ndarray:
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        self._past_end(n)
        p = np.ascontiguousarray(np.broadcast_to(np.asarray(p, dtype=np.float64), (n,)))
        try:
            return self._coder.decode(_BERNOULLI, p).astype(np.int64)
        except Exception as exc:
            raise BitstreamError(f"{self.what}: corrupt entropy-coded stream ({exc})") from None

    def categorical_by_context(self, ctx: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`StreamWriter.categorical_by_context`: one symbol per entry of ``ctx``."""
        ctx = np.asarray(ctx, dtype=np.int64).ravel()
        rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
        out = np.zeros(ctx.size, dtype=np.int64)
        if ctx.size == 0 or rows.shape[-1] == 1:
            return out
        if ctx.min() < 0 or ctx.max() >= rows.shape[0]:
            raise BitstreamError(f"{self.what}: context out of range")
        self._past_end(ctx.size)
        order = np.argsort(ctx, kind="stable")
        counts = np.bincount(ctx, minlength=rows.shape[0])
        got = []
        try:
            for r in range(rows.shape[0]):
                if counts[r]:
                    got.append(self._coder.decode(_fixed_categorical(rows[r]), int(counts[r])))
        except Exception as exc:
            raise BitstreamError(f"{self.what}: corrupt entropy-coded stream ({exc})") from None
        out[order] = np.concatenate(got).astype(np.int64)
        return out

    def categorical(self, n: int, probs: np.ndarray) -> np.ndarray:
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        probs = np.asarray(probs, dtype=np.float64)
        if probs.shape[-1] == 1:
            return np.zeros(n, dtype=np.int64)
        self._past_end(n)
        if probs.ndim == 1:
            rows = max(1, _PROBABILITY_ENTRIES // probs.size)
            if n > rows:  # one model for all: decoded in pieces, the same symbols (a stack pops in order)
                return np.concatenate([self.categorical(min(rows, n - a), probs) for a in range(0, n, rows)])
            probs = np.broadcast_to(probs, (n, probs.size))
        try:
            return self._coder.decode(_CATEGORICAL, np.ascontiguousarray(probs)).astype(np.int64)
        except Exception as exc:
            raise BitstreamError(f"{self.what}: corrupt entropy-coded stream ({exc})") from None

    def categorical_rows(self, table: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Symbol ``i`` with the probabilities ``table[rows[i]]`` (``table (R, n)``), decoded in pieces
        so that at most ``_PROBABILITY_ENTRIES`` probabilities are held at once."""
        rows = np.asarray(rows, dtype=np.int64)
        table = np.asarray(table, dtype=np.float64)
        step = max(1, _PROBABILITY_ENTRIES // table.shape[1])
        if rows.size <= step:
            return self.categorical(rows.size, table[rows])
        return np.concatenate([self.categorical(rows[a : a + step].size, table[rows[a : a + step]])
                               for a in range(0, rows.size, step)])

    def end(self) -> None:
        """Check that the stream was read exactly to its end.

        With sentinels (version 6), pop the sentinel: a read past the last data symbol has consumed its
        state, and a read short of it leaves data above it, so neither decodes it with the coder then
        empty. Without (version 5 and older) only words left over can be seen: constriction's decoder,
        once its words are used up, returns symbol 0 at no cost, exactly as the encoder stores a stream's
        trailing zero symbols, so a read past the end gives zeros (the decoders check what they read
        against the counts the file sends).
        """
        if self._sentinel and not self._empty:
            try:
                got = int(self._coder.decode(_SENTINEL_MODEL))
            except Exception as exc:
                raise BitstreamError(f"{self.what}: corrupt entropy-coded stream ({exc})") from None
            if got != SENTINEL or not self._coder.is_empty():
                raise BitstreamError(
                    f"{self.what}: the entropy-coded stream was not read exactly to its end (read past "
                    "it or short of it: corrupt or forged counts)"
                )
            return
        if not self._coder.is_empty():
            raise BitstreamError(
                f"{self.what}: {self._coder.num_valid_bits()} bits of the entropy-coded stream are "
                "left unread (corrupt or forged counts)"
            )


# ----------------------------------------------------------------------------------------------------
# probability tables
# ----------------------------------------------------------------------------------------------------


_LOG2_P = np.log2(LEVEL_P[1:-1])[None, :]
_LOG2_1MP = np.log2(1 - LEVEL_P[1:-1])[None, :]


def _level_costs(n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Coded bits ``(C, LEVELS)`` of every context at every level (inf where a level cannot code)."""
    n = np.asarray(n, dtype=np.float64)
    k = np.asarray(k, dtype=np.float64)
    mid = -(k[:, None] * _LOG2_P + (n - k)[:, None] * _LOG2_1MP)
    zero = np.where(k == 0, 0.0, np.inf)[:, None]
    one = np.where(k == n, 0.0, np.inf)[:, None]
    return np.concatenate([zero, mid, one], axis=1)


def binary_levels(n: np.ndarray, k: np.ndarray, prev: np.ndarray | None = None, snap_bits: float = 0.0):
    """Quantized level (``0..LEVELS-1``) per context with ``n`` symbols of which ``k`` are ones.

    Level 0 means "every symbol is 0" and LEVELS-1 "every symbol is 1" (then nothing is coded);
    otherwise the level of least coded size. With ``prev`` (the levels of the previous plane), a
    context keeps its previous level when that costs less than ``snap_bits`` more (the level table is
    sent as differences from the previous plane, so repeated levels are nearly free); empty contexts
    always keep it.
    """
    cost = _level_costs(n, k)
    lev = np.argmin(cost, axis=1)
    if prev is not None:
        prev = np.asarray(prev, dtype=np.int64)
        keep = cost[np.arange(lev.size), prev] <= cost[np.arange(lev.size), lev] + snap_bits
        lev = np.where(keep, prev, lev)
    return lev.astype(np.int64)


def probabilities_from_counts(counts: np.ndarray) -> np.ndarray:
    """Rows of a count table ``(C, n)`` as float64 probabilities (zero rows become uniform)."""
    counts = np.asarray(counts, dtype=np.float64)
    tot = counts.sum(axis=-1, keepdims=True)
    return np.where(tot > 0, counts / np.where(tot > 0, tot, 1.0), 1.0 / counts.shape[-1])


def static_bits(counts: np.ndarray) -> float:
    """Bits that coding the symbols counted in ``counts (C, n)`` with the rows' own probabilities takes
    (the entropy; the ANS stream is within a word or so of it): lets an encoder compare models
    without coding each."""
    c = np.asarray(counts, dtype=np.float64).reshape(-1, np.shape(counts)[-1])
    tot = c.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.where(c > 0, c * np.log2(np.where(c > 0, tot / c, 1.0)), 0.0).sum())


# ----------------------------------------------------------------------------------------------------
# unsigned integers: Elias-gamma-like classes, class coded with counts, mantissa raw
# ----------------------------------------------------------------------------------------------------

_MAX_CLASS = 48
MAX_CLASS = _MAX_CLASS  # classes of encode_uints (values below 2**47)
#: Whether :func:`encode_uints`' stream ends with the version-6 sentinel: no. Its class counts are sent
#: and checked against what is decoded (the counts set the model, so a count forged to read further
#: decodes other classes), and its streams often end in long runs of zeros in decode order (the motion
#: section's still parts, a table's empty rows), which constriction's coder stores for nothing only
#: from its empty state: with a sentinel first, the MOTION section of 600 frames of three rigid parts
#: grew 1,531 -> 1,779 B and moved a motion decision (review of 2026-12-25; docs/bitstream.md).
UINTS_SENTINEL = False


def encode_uints(values: np.ndarray) -> bytes:
    """Self-describing coding of non-negative int64 values (count stored by the caller).

    Layout: varint number of classes ``C``, ``C`` varint class counts, then one ANS stream with the
    class of each value (categorical) and its mantissa bits (p = 1/2).
    """
    v = np.asarray(values, dtype=np.int64).ravel()
    if v.size == 0:
        return write_uvarints([0])
    if v.min() < 0:
        raise ValueError("encode_uints takes non-negative values")
    cls = uint_classes(v)
    C = int(cls.max()) + 1
    counts = np.bincount(cls, minlength=C)
    w = StreamWriter(sentinel=UINTS_SENTINEL)
    w.categorical(cls, probabilities_from_counts(counts[None, :])[0])
    write_mantissas(w, v, cls)
    return write_uvarints([C]) + write_uvarints(counts) + w.finish()


def uint_classes(v: np.ndarray) -> np.ndarray:
    """The class of every non-negative value: 0 for 0, else its bit length."""
    cls = np.zeros(v.size, dtype=np.int64)
    nz = v > 0
    cls[nz] = np.floor(np.log2(v[nz].astype(np.float64))).astype(np.int64) + 1
    # fix float rounding of log2 near powers of two
    cls[nz] += (v[nz] >= (np.int64(1) << cls[nz])).astype(np.int64)
    cls[nz] -= (v[nz] < (np.int64(1) << (cls[nz] - 1))).astype(np.int64)
    return cls


def write_mantissas(w: StreamWriter, v: np.ndarray, cls: np.ndarray) -> None:
    """The bits of every value below its leading one, MSB first, value after value (p = 1/2)."""
    nb = np.maximum(cls - 1, 0)
    if nb.any():
        rep = np.repeat(np.arange(v.size), nb)
        offs = np.arange(rep.size) - np.repeat(np.cumsum(nb) - nb, nb)
        shift = nb[rep] - 1 - offs
        w.bits((v[rep] >> shift) & 1, 0.5)


def read_mantissas(r: StreamReader, cls: np.ndarray) -> np.ndarray:
    """Inverse of :func:`write_mantissas`: the values of classes ``cls`` (checked ``< _MAX_CLASS``)."""
    nb = np.maximum(cls - 1, 0)
    v = np.where(cls > 0, np.int64(1) << nb, 0).astype(np.int64)
    total = int(nb.sum())
    if total:
        bits = r.bits(total, 0.5)
        rep = np.repeat(np.arange(cls.size), nb)
        offs = np.arange(total) - np.repeat(np.cumsum(nb) - nb, nb)
        shift = nb[rep] - 1 - offs
        np.add.at(v, rep, bits << shift)
    return v


def decode_uints(buf: bytes, count: int, *, what: str = "integers") -> np.ndarray:
    """Inverse of :func:`encode_uints` for ``count`` values."""
    (C,), pos = read_uvarints(buf, 1, 0, what=what)
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    if not 1 <= C <= _MAX_CLASS:
        raise BitstreamError(f"{what}: bad class count {C}")
    counts, pos = read_uvarints(buf, int(C), pos, what=what)
    if counts.sum() != count:
        raise BitstreamError(f"{what}: class counts sum to {int(counts.sum())}, expected {count}")
    r = StreamReader(buf[pos:], what=what, sentinel=UINTS_SENTINEL)
    cls = r.categorical(count, probabilities_from_counts(counts[None, :])[0])
    if not np.array_equal(np.bincount(cls, minlength=int(C)), counts):
        raise BitstreamError(f"{what}: the decoded classes do not match their counts (corrupt or forged)")
    v = read_mantissas(r, cls)
    r.end()
    return v


# ----------------------------------------------------------------------------------------------------
# symbols in dyadic batches, each in the context of its neighbours already known
# ----------------------------------------------------------------------------------------------------


def dyadic_batches(n: int, levels: int):
    """``(positions, gap)`` of ``n`` symbols coded batch after batch: every ``2^levels``-th first (gap
    0), then per level ``j`` from ``levels - 1`` down the positions ``2^j`` (mod ``2^(j+1)``), each
    between two known ones ``gap = 2^j`` away."""
    idx = np.arange(n, dtype=np.int64)
    yield idx[idx % (1 << levels) == 0], 0
    for j in range(levels - 1, -1, -1):
        yield idx[idx % (2 << j) == (1 << j)], 1 << j


def batch_rows(gap: int, n_base: int, S: int) -> int:
    """Context rows of a batch: ``n_base`` for the first, ``n_base * S * (S + 1)`` for the others."""
    return n_base if gap == 0 else n_base * S * (S + 1)


def batch_context(sym: np.ndarray, at: np.ndarray, gap: int, base: np.ndarray, S: int) -> np.ndarray:
    """Context of positions ``at``: ``base[at]`` for the first batch, else ``(base * S + left) * (S +
    1) + right`` with ``left``, ``right`` the symbols ``gap`` before and after, merged at ``S - 1``
    (``right = S`` past the end)."""
    if gap == 0:
        return base[at]
    after = at + gap
    right = np.where(after < sym.size, np.minimum(sym[np.minimum(after, sym.size - 1)], S - 1), S)
    return (base[at] * S + np.minimum(sym[at - gap], S - 1)) * (S + 1) + right


def batch_counts(sym: np.ndarray, base: np.ndarray, n_base: int, S: int, C: int, levels: int) -> list:
    """The encoder's ``[(positions, contexts, counts (rows, C))]`` of every batch of ``sym`` (symbols
    ``0 .. C - 1``; ``base (n,)`` a context ``0 .. n_base - 1`` both sides know beforehand)."""
    out = []
    for at, gap in dyadic_batches(sym.size, levels):
        ctx = batch_context(sym, at, gap, base, S)
        rows = batch_rows(gap, n_base, S)
        out.append((at, ctx, np.bincount(ctx * C + sym[at], minlength=rows * C).reshape(rows, C)))
    return out


def smallest_batches(sym: np.ndarray, base: np.ndarray, n_base: int, S: int, C: int, levels) -> tuple:
    """``(levels, tables, batches)`` of the level count in ``levels`` whose :func:`batch_counts` code
    smallest (estimated: the count tables' bytes, ``tables``, and the symbols' entropy)."""
    best = None
    for lv in levels:
        batches = batch_counts(sym, base, n_base, S, C, lv)
        tab = encode_uints(np.concatenate([c.ravel() for _, _, c in batches]))
        size = len(tab) + sum(static_bits(c) for _, _, c in batches) / 8
        if best is None or size < best[0]:
            best = (size, lv, tab, batches)
    return best[1:]


def write_batches(w: StreamWriter, sym: np.ndarray, batches: list) -> None:
    """The symbols of :func:`batch_counts`' batches, in order, each with its rows' probabilities."""
    for at, ctx, counts in batches:
        w.categorical_by_context(sym[at], ctx, probabilities_from_counts(counts))


def read_batches(r: StreamReader, tables: np.ndarray, n: int, base: np.ndarray, n_base: int, S: int,
                 C: int, levels: int, what: str) -> np.ndarray:
    """Inverse of :func:`write_batches`: ``n`` symbols from the counts ``tables`` (every batch's rows
    of ``C``, concatenated), each batch's row sums checked against its contexts."""
    sym = np.zeros(n, dtype=np.int64)
    t0 = 0
    for at, gap in dyadic_batches(n, levels):
        rows = batch_rows(gap, n_base, S)
        if t0 + rows * C > tables.size:
            raise BitstreamError(f"{what}: truncated count tables")
        counts = tables[t0 : t0 + rows * C].reshape(rows, C)
        t0 += rows * C
        ctx = batch_context(sym, at, gap, base, S)
        if not np.array_equal(counts.sum(axis=1), np.bincount(ctx, minlength=rows)):
            raise BitstreamError(f"{what}: symbol counts do not match {n} symbols")
        sym[at] = r.categorical_by_context(ctx, probabilities_from_counts(counts))
    return sym


def batch_table_size(n: int, n_base: int, S: int, C: int, levels: int) -> int:
    """Count-table entries of :func:`batch_counts` for ``n`` symbols."""
    return sum(batch_rows(g, n_base, S) for _, g in dyadic_batches(n, levels)) * C
