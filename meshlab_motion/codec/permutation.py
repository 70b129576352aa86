"""Lossless coding of permutations: an order relative to another, at about its entropy.

:func:`encode_permutation` codes ``p``, a permutation of ``0..n-1`` (``p[i]`` = the rank of item
``i``), in the smallest of its modes (first byte):

* ``PERM_IDENTITY``: ``p[i] = i``, nothing else;
* ``PERM_DELTA``: ``zigzag(p[i] - p[i-1] - 1)`` (``p[-1] = -1``) as integers (``entropy.encode_uints``):
  an order made of long increasing runs costs little;
* ``PERM_DELTA_CONTEXT`` (format version 5): the integers of ``PERM_DELTA``, their classes coded in
  dyadic batches (as ``edgebreaker`` codes its symbols), each in the context of the classes of the
  values already known on either side: deltas that come in patterns (a jump after every few steps)
  cost what the pattern leaves unknown;
* ``PERM_MERGE``: the bits of a bottom-up merge sort of ``p`` (blocks of ``2^l`` items merged in pairs;
  a bit per element of a merged block: it came from the right block), coded with the exact counts of
  the block being merged for blocks of at most ``EXACT_BLOCK`` elements (the uniform distribution over
  interleavings: ``log2 C(a + b, a)`` bits per merge) and with ``p(1) = b / (a + b)`` above. A random
  permutation costs ``log2(n!)`` plus 0.02 (``n`` = 20,000) to 0.06 (``n`` = 1,000) bit per item
  (measured: see ``benchmarks/connectivity.py``).

:func:`encode_chains` codes a permutation of items that carry *candidates* -- items that are likely to
come just before them (mesh neighbours of a vertex, of a face): per item, which candidate precedes it in
the target order (``ESC`` when none does: the item starts a *chain*), then the order of the chains as a
permutation (above). An order that walks from neighbour to neighbour costs a few bits per item; a random
one ``log2(n!)`` plus the ``ESC`` symbols (near 0 bits each when almost every item escapes).

``CHAINS_BY_HINT`` and ``CHAINS_BY_HINT_AND_CANDIDATES`` (``encode_chains(..., hint=h, n_hints=H)``)
count the chain symbols per value of a hint the caller derives per item as its decoder will (e.g.
"this face probably continues the fan across its edge 2"), alone or with the number of candidates.

``CHAINS_STRIDES`` (``encode_chains(..., strides=True)``) reads the items in index order instead: an
item's rank is the rank of one of its *earlier* candidates (a smaller index) plus one of a few strides
learned per code (``+1``, ``-1``, a grid's row length ...), or, when none fits, that of its latest
earlier candidate (the previous item if it has none) plus a coded residual: a grid in row-major or
column-major order, or ranks that follow a spatial sort, cost a few bits per item. Ranks are resolved by
pointer jumping (every pointer goes to a smaller index, so there is no cycle to check).

Both decoders are vectorized: merges are undone level by level (a Python loop over levels, and inside
the exactly-coded levels over the positions of a block: at most ``2 * EXACT_BLOCK`` steps per level,
each a vectorized call over all blocks), chains are resolved by pointer jumping. Every decoded count
is checked against what the caller gave (``n``), never allocated from the stream alone.
"""

from __future__ import annotations

import numpy as np

from ..errors import BitstreamError
from .entropy import (
    MAX_CLASS,
    StreamReader,
    StreamWriter,
    batch_counts,
    batch_table_size,
    decode_uints,
    encode_uints,
    probabilities_from_counts,
    read_batches,
    read_blob,
    read_mantissas,
    read_uvarints,
    static_bits,
    uint_classes,
    unzigzag,
    write_batches,
    write_blob,
    write_mantissas,
    write_uvarints,
    zigzag,
)

# Frozen on-disk IDs. DO NOT CHANGE: add new ones, never reuse.
PERM_IDENTITY = 0
PERM_DELTA = 1
PERM_MERGE = 2
PERM_DELTA_CONTEXT = 3  # PERM_DELTA's integers, their classes coded in context (format version 5)
#: PERM_DELTA_CONTEXT: the most dyadic levels, the classes a context distinguishes (larger are merged),
#: and the fewest items the encoder tries it on (below, its count tables cost more than they save).
PERM_MAX_LEVELS = 4
PERM_CONTEXT_CLASSES = 6
PERM_CONTEXT_MIN_ITEMS = 256
#: Merges of blocks of at most this many elements are coded with exact counts (larger: static p).
EXACT_BLOCK = 256

CHAINS_FLAT = 0  # chain symbols: one probability row
CHAINS_BY_CANDIDATES = 1  # one row per number of candidates of the item
CHAINS_STRIDES = 2  # per item in index order: rank = rank of an earlier candidate + a learned stride
CHAINS_BY_HINT = 3  # one row per value of a hint the caller derives (as the decoder will) per item
CHAINS_BY_HINT_AND_CANDIDATES = 4  # one row per (hint, number of candidates)
#: Strides a CHAINS_STRIDES code may hold, and the stride-symbol contexts (earlier candidates, clipped).
MAX_STRIDES = 16
STRIDE_CONTEXTS = 4





# ---------------------------------------------------------------------------------------------------
# permutations
# ---------------------------------------------------------------------------------------------------


def encode_permutation(p: np.ndarray) -> bytes:
    """Code a permutation ``p (n,)`` of ``0..n-1`` (``n`` is the caller's to store): mode byte first,
    the smallest of the modes of the module docstring."""
    p = np.asarray(p, dtype=np.int64).ravel()
    n = p.size
    if n == 0 or np.array_equal(p, np.arange(n)):
        return bytes([PERM_IDENTITY])
    d = zigzag(np.diff(p, prepend=-1) - 1)
    delta = bytes([PERM_DELTA]) + encode_uints(d)
    if n >= PERM_CONTEXT_MIN_ITEMS:  # the level count of the smallest estimate, coded if it is smaller
        cls = uint_classes(d)
        sizes = [_delta_context_estimate(cls, levels) for levels in range(1, PERM_MAX_LEVELS + 1)]
        levels = 1 + int(np.argmin(sizes))
        if min(sizes) < len(delta):
            delta = min(delta, _encode_delta_context(d, levels), key=len)
    # the merge mode costs log2(n!) and 0.02 to 0.06 bit per item more: not tried when delta is smaller
    if len(delta) * 8 < float(np.sum(np.log2(np.arange(2, n + 1)))):
        return delta
    merge = bytes([PERM_MERGE]) + _encode_merge(p)
    return min(delta, merge, key=len)


def _delta_context_tables(cls: np.ndarray, levels: int) -> list:
    """``[(positions, contexts, counts)]`` of every batch of PERM_DELTA_CONTEXT for classes ``cls``
    (``entropy.batch_counts``: the classes ``2^j`` before and after, merged above
    ``PERM_CONTEXT_CLASSES - 1``)."""
    zero = np.zeros(cls.size, dtype=np.int64)
    return batch_counts(cls, zero, 1, PERM_CONTEXT_CLASSES, int(cls.max()) + 1, levels)


def _delta_context_estimate(cls: np.ndarray, levels: int) -> float:
    """Bytes :func:`_encode_delta_context` would take (its tables, the classes' entropy, the
    mantissas), without coding."""
    batches = _delta_context_tables(cls, levels)
    tables = encode_uints(np.concatenate([c.ravel() for _, _, c in batches]))
    bits = sum(static_bits(c) for _, _, c in batches) + float(np.maximum(cls - 1, 0).sum())
    return 4 + len(tables) + bits / 8


def _encode_delta_context(d: np.ndarray, levels: int) -> bytes:
    """PERM_DELTA_CONTEXT: mode byte, ``u8 levels``, ``varint C`` (classes: 0, then bit lengths), the
    count tables (section 11 integers: per batch of ``entropy.batch_counts`` its rows x C), then one
    ANS stream: the classes batch after batch, then every
    value's bits below its leading one (p = 1/2) in index order."""
    cls = uint_classes(d)
    C = int(cls.max()) + 1
    batches = _delta_context_tables(cls, levels)
    w = StreamWriter()
    write_batches(w, cls, batches)
    write_mantissas(w, d, cls)
    tables = encode_uints(np.concatenate([c.ravel() for _, _, c in batches]))
    return bytes([PERM_DELTA_CONTEXT, levels]) + write_uvarints([C]) + write_blob(tables) + w.finish()


def _decode_delta_context(buf: bytes, n: int, what: str) -> np.ndarray:
    """Inverse of :func:`_encode_delta_context` from the byte after the mode: the ``n`` integers."""
    if not buf:
        raise BitstreamError(f"{what}: truncated permutation")
    levels = buf[0]
    if not 1 <= levels <= PERM_MAX_LEVELS:
        raise BitstreamError(f"{what}: {levels} permutation context levels")
    (C,), pos = read_uvarints(buf, 1, 1, what=what)
    if not 1 <= C <= MAX_CLASS:
        raise BitstreamError(f"{what}: bad class count {C}")
    C = int(C)
    tb, pos = read_blob(buf, pos, what)
    K = PERM_CONTEXT_CLASSES
    tables = decode_uints(tb, batch_table_size(n, 1, K, C, levels), what=what)
    r = StreamReader(buf[pos:], what=what)
    cls = read_batches(r, tables, n, np.zeros(n, dtype=np.int64), 1, K, C, levels, what)
    v = read_mantissas(r, cls)
    r.end()
    return v


def decode_permutation(
    buf: bytes, n: int, *, what: str = "permutation", contexts: bool = True
) -> np.ndarray:
    """Inverse of :func:`encode_permutation`: ``(n,) int64``, checked to be a permutation.
    ``contexts``: ``PERM_DELTA_CONTEXT`` allowed (format version 5)."""
    if not buf:
        raise BitstreamError(f"{what}: empty")
    mode = buf[0]
    if mode == PERM_IDENTITY:
        if len(buf) != 1:
            raise BitstreamError(f"{what}: trailing bytes")
        return np.arange(n, dtype=np.int64)
    if mode == PERM_DELTA:
        p = np.cumsum(unzigzag(decode_uints(buf[1:], n, what=what)) + 1) - 1
    elif mode == PERM_MERGE:
        p = _decode_merge(buf[1:], n, what)
    elif mode == PERM_DELTA_CONTEXT and contexts:
        p = np.cumsum(unzigzag(_decode_delta_context(buf[1:], n, what)) + 1) - 1
    else:
        raise BitstreamError(f"{what}: unknown permutation mode {mode}")
    if n and (p.min() < 0 or p.max() >= n or np.bincount(p, minlength=n).max() != 1):
        raise BitstreamError(f"{what}: not a permutation of {n} items")
    return p


def _levels(n: int) -> int:
    return int(n - 1).bit_length() if n > 1 else 0


def _block_sizes(n: int, level: int) -> tuple[np.ndarray, np.ndarray]:
    """Sizes ``(a, b)`` of the left and right blocks of every merge of ``level`` (blocks of ``2^level``
    items merged into ``2^(level+1)``), nodes in item order."""
    half = 1 << level
    starts = np.arange(0, n, 2 * half, dtype=np.int64)
    a = np.minimum(half, n - starts)
    b = np.clip(n - starts - half, 0, half)
    return a, b


def _encode_merge(p: np.ndarray) -> bytes:
    n = p.size
    w = StreamWriter()
    raw = []  # bits of the levels above EXACT_BLOCK, top level first
    arr = np.argsort(p, kind="stable")  # items by value: one node holding everything
    for level in range(_levels(n) - 1, -1, -1):
        a, b = _block_sizes(n, level)
        bits = (arr >> level) & 1  # the item came from the right block
        if 2 << level > EXACT_BLOCK:  # full nodes: p(1) = 1/2, raw bits; the last one with its counts
            full = np.repeat(a == b, a + b)
            raw.append(bits[full])
            part = np.repeat((a != b) & (b > 0), a + b)
            w.bits(bits[part], (b / (a + b))[np.repeat(np.arange(a.size), a + b)][part])
        else:
            _exact_level(w, None, bits, a, b)
        arr = _split(arr, bits, a, level)
    packed = np.packbits(np.concatenate(raw).astype(np.uint8)).tobytes() if raw else b""
    return write_blob(packed) + w.finish()


def _decode_merge(buf: bytes, n: int, what: str) -> np.ndarray:
    packed, pos = read_blob(buf, 0, what)
    raw = np.unpackbits(np.frombuffer(packed, dtype=np.uint8)).astype(np.int64)
    r = StreamReader(buf[pos:], what=what)
    used = 0
    arr = np.arange(n, dtype=np.int64)  # values, node-major, sorted inside each node
    for level in range(_levels(n) - 1, -1, -1):
        a, b = _block_sizes(n, level)
        bits = np.zeros(n, dtype=np.int64)
        if 2 << level > EXACT_BLOCK:
            full = np.repeat(a == b, a + b)
            k = int(full.sum())
            if used + k > raw.size:
                raise BitstreamError(f"{what}: truncated merge bits")
            bits[full] = raw[used : used + k]
            used += k
            part = np.repeat((a != b) & (b > 0), a + b)
            if part.any():
                p1 = (b / (a + b))[np.repeat(np.arange(a.size), a + b)][part]
                bits[part] = r.bits(int(part.sum()), p1)
            node = np.arange(n) >> (level + 1)
            if not np.array_equal(np.bincount(node, weights=bits, minlength=a.size).astype(np.int64), b):
                raise BitstreamError(f"{what}: corrupt merge bits")
        else:
            _exact_level(None, r, bits, a, b)
        arr = _split(arr, bits, a, level)
    r.end()
    if raw.size - used >= 8:
        raise BitstreamError(f"{what}: trailing merge bits")
    return arr


def _split(arr: np.ndarray, bits: np.ndarray, a: np.ndarray, level: int) -> np.ndarray:
    """Every node of ``level`` (``2^(level+1)`` contiguous elements, the last one shorter) split stably
    into its left (bit 0) then its right (bit 1) block."""
    pos = np.arange(arr.size)
    node = pos >> (level + 1)
    first = node << (level + 1)
    ones_before = np.cumsum(bits) - bits
    ones_in_node = ones_before - ones_before[first]
    dest = np.where(bits == 0, pos - ones_in_node, first + a[node] + ones_in_node)
    new = np.empty_like(arr)
    new[dest] = arr
    return new


def _exact_level(w, r, bits, a, b):
    """Code (``w``) or decode (``r``; ``bits`` is filled in) the bits of a merge level with exact
    counts: position after position, vectorized over the nodes, ``p(1) = ones left / bits left``."""
    size = a + b
    ones_left = b.astype(np.int64).copy()
    starts = np.cumsum(size) - size
    for k in range(int(size.max(initial=0))):
        live = np.flatnonzero(size > k)
        p1 = ones_left[live] / (size[live] - k)
        coded = (p1 > 0) & (p1 < 1)
        idx = starts[live] + k
        if r is None:
            bk = bits[idx]
            if coded.any():
                w.bits(bk[coded], p1[coded])
        else:
            bk = (p1 >= 1).astype(np.int64)
            if coded.any():
                bk[coded] = r.bits(int(coded.sum()), p1[coded])
            bits[idx] = bk
        ones_left[live] -= bk


# ---------------------------------------------------------------------------------------------------
# chains: an order walking from candidate to candidate
# ---------------------------------------------------------------------------------------------------


def chain_symbols(target: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """Per item, the column of ``cand (n, D)`` holding the item that precedes it in ``target`` (a
    permutation), or ``D`` (ESC). ``cand`` entries ``-1`` are no candidate."""
    n, D = cand.shape
    inv = np.empty(n, dtype=np.int64)
    inv[target] = np.arange(n)
    pred = np.where(target > 0, inv[np.maximum(target - 1, 0)], -1)
    hit = (cand == pred[:, None]) & (pred[:, None] >= 0)
    return np.where(hit.any(axis=1), np.argmax(hit, axis=1), D)


def _chain_contexts(kind: int, cand: np.ndarray, hint, n_hints: int) -> tuple[np.ndarray, int]:
    """``(contexts (n,), rows)`` of the chain symbols under model ``kind``."""
    n, D = cand.shape
    if kind == CHAINS_FLAT:
        return np.zeros(n, dtype=np.int64), 1
    n_cand = (cand >= 0).sum(axis=1)
    if kind == CHAINS_BY_CANDIDATES:
        return n_cand, D + 1
    if kind == CHAINS_BY_HINT:
        return hint, n_hints
    return hint * (D + 1) + n_cand, n_hints * (D + 1)


def permutation_estimate(p: np.ndarray) -> float:
    """About the bytes :func:`encode_permutation` takes for ``p`` (the entropy of its modes' integer
    classes, their mantissas and tables; ``log2(n!)`` for the merge mode), without coding."""
    p = np.asarray(p, dtype=np.int64).ravel()
    n = p.size
    if n == 0 or np.array_equal(p, np.arange(n)):
        return 1.0
    cls = uint_classes(zigzag(np.diff(p, prepend=-1) - 1))
    counts = np.bincount(cls)
    mantissas = float(np.maximum(cls - 1, 0).sum())
    delta = 4 + len(write_uvarints(counts)) + (static_bits(counts[None, :]) + mantissas) / 8
    if n >= PERM_CONTEXT_MIN_ITEMS:
        delta = min([delta] + [_delta_context_estimate(cls, lv) for lv in range(1, PERM_MAX_LEVELS + 1)])
    merge = 8 + float(np.sum(np.log2(np.arange(2, n + 1))) + 0.06 * n) / 8
    return min(delta, merge)


def encode_chains(target: np.ndarray, cand: np.ndarray, *, strides: bool = False, hint=None,
                  n_hints: int = 0, root_key=None, estimate: bool = False):
    """Code the permutation ``target (n,)`` of items with candidate predecessors ``cand (n, D) int``
    (item indices, ``-1``: none; the decoder must build the same array). ``strides``: also try
    ``CHAINS_STRIDES`` and keep the smaller code. ``hint (n,)``: a value ``0 .. n_hints - 1`` per item
    that the decoder derives too (before the chains); the symbols may then be counted per hint.
    ``root_key (n,)``: the chains' order is coded relative to their first items sorted by this key
    (ties by index; the decoder must be given the same key), not in index order. ``estimate``: return
    about the bytes of the code (a float, without coding; ``strides`` not tried)."""
    target = np.asarray(target, dtype=np.int64)
    cand = np.asarray(cand, dtype=np.int64)
    n, D = cand.shape
    sym = chain_symbols(target, cand)
    roots = np.flatnonzero(sym == D)
    rank = np.empty(roots.size, dtype=np.int64)
    rank[np.argsort(target[roots], kind="stable")] = np.arange(roots.size)
    best = None
    kinds = [CHAINS_FLAT, CHAINS_BY_CANDIDATES]
    if hint is not None and n_hints > 1:
        hint = np.asarray(hint, dtype=np.int64)
        kinds += [CHAINS_BY_HINT, CHAINS_BY_HINT_AND_CANDIDATES]
    for kind in kinds:
        ctx, rows = _chain_contexts(kind, cand, hint, n_hints)
        counts = np.bincount(ctx * (D + 1) + sym, minlength=rows * (D + 1)).reshape(rows, D + 1)
        tab = encode_uints(counts.ravel())
        size = len(tab) + static_bits(counts) / 8
        if best is None or size < best[0]:
            best = (size, kind, tab, ctx, counts)
    if root_key is not None:
        rank = rank[np.argsort(np.asarray(root_key)[roots], kind="stable")]
    if estimate:
        return best[0] + 4 + permutation_estimate(rank)
    _, kind, tab, ctx, counts = best
    w = StreamWriter()
    w.categorical_by_context(sym, ctx, probabilities_from_counts(counts))
    best = bytes([kind]) + write_blob(tab) + write_blob(w.finish())
    out = write_uvarints([roots.size]) + best + encode_permutation(rank)
    if strides and n:
        alt = _encode_strides(target, cand)
        if len(alt) < len(out):
            return alt
    return out


def earlier_candidates(cand: np.ndarray) -> np.ndarray:
    """``cand (n, D)`` reduced to the candidates with a smaller index than their item, in their
    column order, left-aligned (``-1`` padding)."""
    n, D = cand.shape
    ok = (cand >= 0) & (cand < np.arange(n)[:, None])
    col = np.cumsum(ok, axis=1) - 1
    out = np.full((n, D), -1, dtype=np.int64)
    r, c = np.nonzero(ok)
    out[r, col[r, c]] = cand[r, c]
    return out


def _stride_parts(target: np.ndarray, ecand: np.ndarray, S: np.ndarray):
    """Per item: the stride symbol (``S.size`` = residual), the column of the candidate it follows
    (``-1`` for residuals), the residual (0 for strides) and the stride-symbol context."""
    n, D = ecand.shape
    k = S.size
    valid = ecand >= 0
    nctx = valid.sum(axis=1)
    d = np.where(valid, target[:, None] - target[np.maximum(ecand, 0)], 0)
    by = np.argsort(S)  # the strides are distinct: a (item, column) pair fits at most one
    at = np.minimum(np.searchsorted(S[by], d), k - 1)
    fits = valid & (S[by][at] == d)
    pair = np.where(fits, np.arange(D)[None, :] * k + by[at], -1)  # (n, D): column * k + stride
    score = np.bincount(pair[fits], minlength=D * k).astype(np.float64)
    rows = np.arange(n)
    for _ in range(2):  # prefer the (column, stride) pairs items use most (ties: the lowest pair)
        sc = np.where(fits, (score + 1e-3)[np.maximum(pair, 0)], -1.0)
        pick = np.where(fits.any(axis=1), pair[rows, np.argmax(sc, axis=1)], -1)
        score = np.bincount(pick[pick >= 0], minlength=D * k).astype(np.float64)
    s_sym = np.where(pick >= 0, pick % k, k)
    col = np.where(pick >= 0, pick // k, -1)
    ref = np.where(nctx > 0, ecand[:, 0], np.arange(n) - 1)
    res = np.where(pick >= 0, 0, target - np.where(ref >= 0, target[np.maximum(ref, 0)], 0))
    return s_sym, col, res, np.minimum(nctx, STRIDE_CONTEXTS - 1)


def _encode_strides(target: np.ndarray, cand: np.ndarray) -> bytes:
    """``CHAINS_STRIDES`` (module docstring): ``varint K`` (residual items), ``u8 2``, ``varint k`` and
    the ``k`` strides (section 11 integers of their zigzags), the count tables (stride symbol by
    context, column by stride), the ANS stream of the stride symbols then of the columns, then section
    11 integers of the zigzagged residuals."""
    n, D = cand.shape
    ecand = earlier_candidates(cand)
    valid = ecand >= 0
    d = (target[:, None] - target[np.maximum(ecand, 0)])[valid]
    vals, cnt = np.unique(d, return_counts=True)
    order = np.argsort(-cnt, kind="stable")
    best = None
    for k in sorted({min(k, vals.size) for k in (1, 2, 4, 8, MAX_STRIDES)} - {0}):  # estimated sizes
        S = vals[order[:k]]
        s_sym, col, res, sctx = _stride_parts(target, ecand, S)
        sc = np.zeros((STRIDE_CONTEXTS, k + 1), dtype=np.int64)
        np.add.at(sc, (sctx, s_sym), 1)
        hit = s_sym < k
        cc = np.zeros((k, D), dtype=np.int64)
        np.add.at(cc, (s_sym[hit], col[hit]), 1)
        tab = encode_uints(np.concatenate([sc.ravel(), cc.ravel()]))
        resb = encode_uints(zigzag(res[~hit]))
        size = len(tab) + len(resb) + (static_bits(sc) + static_bits(cc)) / 8
        if best is None or size < best[0]:
            best = (size, S, s_sym, col, hit, sctx, sc, cc, tab, resb)
    _, S, s_sym, col, hit, sctx, sc, cc, tab, resb = best
    w = StreamWriter()
    w.categorical_by_context(s_sym, sctx, probabilities_from_counts(sc))
    w.categorical_by_context(col[hit], s_sym[hit], probabilities_from_counts(cc))
    return (
        write_uvarints([int((~hit).sum())])
        + bytes([CHAINS_STRIDES])
        + write_uvarints([S.size])
        + write_blob(encode_uints(zigzag(S)))
        + write_blob(tab)
        + write_blob(w.finish())
        + resb
    )


def _decode_strides(buf: bytes, pos: int, cand: np.ndarray, K: int, what: str) -> np.ndarray:
    """Inverse of :func:`_encode_strides` from the byte after the model id."""
    n, D = cand.shape
    (k,), pos = read_uvarints(buf, 1, pos, what=what)
    if not 1 <= k <= MAX_STRIDES:
        raise BitstreamError(f"{what}: {k} strides")
    k = int(k)
    sb, pos = read_blob(buf, pos, what)
    S = unzigzag(decode_uints(sb, k, what=what))
    tb, pos = read_blob(buf, pos, what)
    tab = decode_uints(tb, STRIDE_CONTEXTS * (k + 1) + k * D, what=what)
    sc = tab[: STRIDE_CONTEXTS * (k + 1)].reshape(STRIDE_CONTEXTS, k + 1)
    cc = tab[STRIDE_CONTEXTS * (k + 1) :].reshape(k, D)
    ecand = earlier_candidates(cand)
    nctx = (ecand >= 0).sum(axis=1)
    sctx = np.minimum(nctx, STRIDE_CONTEXTS - 1)
    if not np.array_equal(sc.sum(axis=1), np.bincount(sctx, minlength=STRIDE_CONTEXTS)):
        raise BitstreamError(f"{what}: stride counts do not match {n} items")
    if int(sc[:, k].sum()) != K or int(cc.sum()) != n - K:
        raise BitstreamError(f"{what}: {int(sc[:, k].sum())} residual items, {K} announced")
    stream, pos = read_blob(buf, pos, what)
    r = StreamReader(stream, what=what)
    s_sym = r.categorical_by_context(sctx, probabilities_from_counts(sc))
    hit = s_sym < k
    if not np.array_equal(np.bincount(s_sym[hit], minlength=k), cc.sum(axis=1)):
        raise BitstreamError(f"{what}: column counts do not match the strides")
    col = np.full(n, -1, dtype=np.int64)
    col[hit] = r.categorical_by_context(s_sym[hit], probabilities_from_counts(cc))
    r.end()
    idx = np.arange(n)
    if (hit & (col >= nctx)).any():
        raise BitstreamError(f"{what}: an item follows a candidate it does not have")
    res = unzigzag(decode_uints(buf[pos:], K, what=what))
    ptr = np.where(hit, ecand[idx, np.maximum(col, 0)], np.where(nctx > 0, ecand[:, 0], idx - 1))
    val = np.zeros(n, dtype=np.int64)
    val[hit] = S[s_sym[hit]]
    val[~hit] = res
    ptr = np.where(ptr < 0, idx, ptr)  # item 0: its residual is its rank
    # pointer jumping: val = the offsets from an item down to (not including) ptr; ptr == item: done
    for _ in range(max(n, 1).bit_length() + 1):
        live = ptr != idx
        if not live.any():
            break
        p = ptr
        val = np.where(live, val + val[p], val)
        ptr = np.where(live & (p[p] != p), p[p], idx)
    if (ptr != idx).any():  # pragma: no cover - every pointer goes to a smaller index
        raise BitstreamError(f"{what}: unresolved ranks")
    if n and (val.min() < 0 or val.max() >= n or np.bincount(val, minlength=n).max() != 1):
        raise BitstreamError(f"{what}: not a permutation of {n} items")
    return val


def decode_chains(buf: bytes, cand: np.ndarray, *, what: str = "chains", hint=None,
                  n_hints: int = 0, root_key=None, contexts: bool = True) -> np.ndarray:
    """Inverse of :func:`encode_chains` given the same candidates (hints, root key): ``target (n,)
    int64``."""
    cand = np.asarray(cand, dtype=np.int64)
    n, D = cand.shape
    (K,), pos = read_uvarints(buf, 1, 0, what=what)
    if n and not 1 <= K <= n or (n == 0 and K != 0):
        raise BitstreamError(f"{what}: {K} chains for {n} items")
    if pos >= len(buf):
        raise BitstreamError(f"{what}: truncated")
    kind = buf[pos]
    pos += 1
    if kind == CHAINS_STRIDES:
        return _decode_strides(buf, pos, cand, int(K), what)
    hinted = (CHAINS_BY_HINT, CHAINS_BY_HINT_AND_CANDIDATES)
    if kind not in (CHAINS_FLAT, CHAINS_BY_CANDIDATES, *hinted) or (kind in hinted and hint is None):
        raise BitstreamError(f"{what}: unknown chain model {kind}")
    ctx, rows = _chain_contexts(kind, cand, None if hint is None else np.asarray(hint, np.int64), n_hints)
    tab, pos = read_blob(buf, pos, what)
    counts = decode_uints(tab, rows * (D + 1), what=what).reshape(rows, D + 1)
    if not np.array_equal(counts.sum(axis=1), np.bincount(ctx, minlength=rows)):
        raise BitstreamError(f"{what}: symbol counts do not match {n} items")
    stream, pos = read_blob(buf, pos, what)
    r = StreamReader(stream, what=what)
    sym = r.categorical_by_context(ctx, probabilities_from_counts(counts))
    r.end()
    is_root = sym == D
    if int(is_root.sum()) != K:
        raise BitstreamError(f"{what}: {int(is_root.sum())} chain starts, {K} announced")
    rank = decode_permutation(buf[pos:], K, what=what, contexts=contexts)
    if root_key is not None:  # the permutation lists the chains with their first items in key order
        keyed = rank
        rank = np.empty(K, dtype=np.int64)
        rank[np.argsort(np.asarray(root_key)[is_root], kind="stable")] = keyed
    idx = np.arange(n)
    ptr = np.where(is_root, idx, cand[idx, np.minimum(sym, D - 1)] if D else idx)
    if (ptr < 0).any():
        raise BitstreamError(f"{what}: an item follows a candidate it does not have")
    succ = np.bincount(ptr[~is_root], minlength=n)
    if n and succ.max(initial=0) > 1:
        raise BitstreamError(f"{what}: an item has two successors")
    depth = (~is_root).astype(np.int64)
    for _ in range(max(n, 1).bit_length() + 1):  # pointer jumping: chains of length L in log2(L) steps
        if is_root[ptr].all():
            break
        depth = depth + depth[ptr]
        ptr = ptr[ptr]
    if not is_root[ptr].all():
        raise BitstreamError(f"{what}: a chain has no start (cycle)")
    root_id = np.cumsum(is_root) - 1
    length = np.bincount(root_id[ptr], minlength=K)
    by_rank = np.empty(K, dtype=np.int64)
    by_rank[rank] = np.arange(K)
    start = np.empty(K, dtype=np.int64)
    start[by_rank] = np.cumsum(length[by_rank]) - length[by_rank]
    return start[root_id[ptr]] + depth
