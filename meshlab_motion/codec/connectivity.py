"""Lossless coding of a triangle list in its own face order and corner order.

Each corner ``faces[i, j]`` becomes one symbol:

* ``0 .. 3W-1``: equal to corner ``k`` of face ``i - 1 - d`` (``symbol = 3 d + k``, the first match
  in that order, window of ``W`` previous faces);
* ``NEW``: the next unseen vertex index, ``running max + 1`` (files list vertices in first-use order);
* ``ESCAPE``: anything else; then ``zigzag(v - (running max + 1))`` is coded as an integer.

Symbols are coded with static, counted models: corner 0 of every face has one context, corner 1 is
conditioned on the symbol of corner 0, corner 2 on that of corner 1 -- so the decoder decodes the
three corner columns in three vectorized calls. The running maximum only grows on ``NEW`` (+1) and on
escapes with a non-negative offset, so the decoder rebuilds it with a cumulative sum; copies are then
resolved by pointer jumping. No Python loop runs over faces.

Layout of mode ``MODE_SYMBOLS``: varint ``n_escapes``, the count tables (varints), varint length of
the escape block, the escape block (:func:`entropy.encode_uints`), then the ANS stream of the symbols.

Some files number vertices in an order unrelated to their face order (the horse of Sumner & Popovic:
3.6 bytes/face with the symbols above); mode ``MODE_LZMA`` then codes, per face, the zigzagged
``a - a_prev``, ``b - a``, ``c - a`` (``uint16`` when they fit, else ``uint32``, little-endian) with raw
LZMA2 (preset 9e, lc=1 lp=1 pb=1), which reaches 1.6 bytes/face there (2.1 on the cow).
Mode ``MODE_COPY_LZMA`` combines both: corners that copy a corner of the two previous faces are
context-coded symbols (as above, with one ``LITERAL`` symbol for all others), and only the literal
corners' deltas go to LZMA2 (1.65 bytes/face on the cow, 1.59 on the horse). The decoder resolves
``value = offset + value[pointer]`` chains by pointer jumping.
:func:`encode_faces` writes whichever of the three is smallest; the first byte names the mode.
"""

from __future__ import annotations

import lzma

import numpy as np

from ..errors import BitstreamError
from .entropy import (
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

WINDOW = 2
NEW = 3 * WINDOW
ESCAPE = NEW + 1
N_SYMBOLS = ESCAPE + 1
# count-table rows: corner 0 (1 row), corner 1 | symbol of corner 0, corner 2 | symbol of corner 1
N_ROWS = 1 + 2 * N_SYMBOLS


def _symbols(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner symbols ``(M, 3)`` and escape offsets (in corner order) of a face list."""
    M = faces.shape[0]
    flat = faces.ravel()
    prev_max = np.concatenate([[-1], np.maximum.accumulate(flat)[:-1]])
    sym = np.full(M * 3, ESCAPE, dtype=np.int64)
    undecided = np.ones(M * 3, dtype=bool)
    for d in range(WINDOW):
        if M <= d + 1:
            break
        for k in range(3):
            s = 3 * d + k
            match = np.zeros((M, 3), dtype=bool)
            match[d + 1 :] = faces[d + 1 :] == faces[: M - d - 1, k : k + 1]
            m = match.ravel() & undecided
            sym[m] = s
            undecided &= ~m
    new = undecided & (flat == prev_max + 1)
    sym[new] = NEW
    undecided &= ~new
    esc = flat[undecided] - (prev_max[undecided] + 1)
    return sym.reshape(M, 3), esc


MODE_SYMBOLS = 0  # frozen on-disk IDs
MODE_LZMA = 1
MODE_COPY_LZMA = 2
LITERAL = NEW  # in MODE_COPY_LZMA: every corner that is not a copy
N_COPY_SYMBOLS = LITERAL + 1


def encode_faces(faces: np.ndarray) -> bytes:
    """Code a triangle list ``(M, 3) int`` (indices >= 0) exactly, order included (mode byte first)."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    cands = [
        bytes([MODE_SYMBOLS]) + _encode_symbols(faces),
        bytes([MODE_LZMA]) + _encode_lzma(faces),
        bytes([MODE_COPY_LZMA]) + _encode_copy_lzma(faces),
    ]
    return min(cands, key=len)


def _corner_contexts(sym: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Count table ``(1 + 2 n, n)`` of corner symbols: corner 0; corner 1 | corner 0; 2 | 1."""
    counts = np.zeros((1 + 2 * n, n), dtype=np.int64)
    counts[0] = np.bincount(sym[:, 0], minlength=n)
    np.add.at(counts, (1 + sym[:, 0], sym[:, 1]), 1)
    np.add.at(counts, (1 + n + sym[:, 1], sym[:, 2]), 1)
    return counts, probabilities_from_counts(counts)


def _encode_copy_lzma(faces: np.ndarray) -> bytes:
    """Copies from the ``WINDOW`` previous faces as context-coded symbols; the other corners'
    per-face deltas (as in ``MODE_LZMA``) with LZMA2."""
    M = faces.shape[0]
    if M == 0:
        return write_uvarints([0])
    sym, _ = _symbols(faces)
    sym = np.where(sym < NEW, sym, LITERAL)
    counts, probs = _corner_contexts(sym, N_COPY_SYMBOLS)
    w = StreamWriter()
    w.categorical(sym[:, 0], probs[0])
    w.categorical(sym[:, 1], probs[1 + sym[:, 0]])
    w.categorical(sym[:, 2], probs[1 + N_COPY_SYMBOLS + sym[:, 1]])
    lit = _lzma_values(_face_deltas(faces)[sym == LITERAL])
    stream = w.finish()
    return write_uvarints(counts.ravel()) + write_uvarints([len(stream)]) + stream + lit


def _decode_copy_lzma(buf: bytes, M: int, n_vertices: int) -> np.ndarray:
    what = "connectivity section"
    n = N_COPY_SYMBOLS
    counts, pos = read_uvarints(buf, (1 + 2 * n) * n, 0, what=what)
    counts = counts.reshape(1 + 2 * n, n)
    if counts[0].sum() != M:
        raise BitstreamError(f"{what}: symbol counts do not match {M} faces")
    (slen,), pos = read_uvarints(buf, 1, pos, what=what)
    if pos + slen > len(buf):
        raise BitstreamError(f"{what}: truncated symbol stream")
    sym = _read_corner_symbols(StreamReader(buf[pos : pos + slen], what=what), counts, M, what)
    flat = sym.ravel()
    is_lit = flat == LITERAL
    d = _unlzma_values(buf[pos + slen :], int(is_lit.sum()))
    # val[x] = off[x] + val[ptr[x]], resolved by pointer jumping towards a zero node Z
    idx = np.arange(3 * M)
    face, j = np.divmod(idx, 3)
    Z = 3 * M
    ptr = np.empty(3 * M + 1, dtype=np.int64)
    off = np.zeros(3 * M + 1, dtype=np.int64)
    dd, k = np.divmod(flat, 3)
    ptr[:-1] = np.where(is_lit, np.where(j == 0, (face - 1) * 3, face * 3), (face - 1 - dd) * 3 + k)
    ptr[:-1][is_lit & (idx == 0)] = Z
    ptr[Z] = Z
    off[:-1][is_lit] = d
    if (ptr[:-1] < 0).any():
        raise BitstreamError(f"{what}: a corner refers to a face before the first one")
    if not is_lit[0]:
        raise BitstreamError(f"{what}: the first corner is a copy")
    for _ in range(64):
        if (ptr == Z).all():
            break
        off = off + off[ptr]
        ptr = ptr[ptr]
    else:
        raise BitstreamError(f"{what}: unresolvable corner references")
    faces = off[:-1].reshape(M, 3)
    if faces.min() < 0 or faces.max() >= n_vertices:
        raise BitstreamError(f"{what}: face index out of range 0..{n_vertices - 1}")
    return faces


_LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME, "lc": 1, "lp": 1, "pb": 1}]


def _face_deltas(faces: np.ndarray) -> np.ndarray:
    """``(M, 3)``: first corner minus the previous face's first corner, then ``b - a``, ``c - a``."""
    a = faces[:, 0]
    return np.stack([np.diff(np.concatenate([[0], a])), faces[:, 1] - a, faces[:, 2] - a], axis=1)


def _lzma_values(values: np.ndarray) -> bytes:
    """Signed integers, zigzagged, ``uint16`` when they fit else ``uint32`` (width byte first), LZMA2."""
    z = zigzag(np.asarray(values, dtype=np.int64).ravel())
    if z.size and z.max() >= 1 << 32:
        raise ValueError("connectivity value does not fit in 32 bits")
    width = 2 if (z.size == 0 or z.max() < 1 << 16) else 4
    raw = z.astype("<u2" if width == 2 else "<u4").tobytes()
    return bytes([width]) + lzma.compress(raw, format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS)


def _unlzma_values(buf: bytes, count: int) -> np.ndarray:
    what = "connectivity section"
    if not buf or buf[0] not in (2, 4):
        raise BitstreamError(f"{what}: bad LZMA value width")
    width = buf[0]
    # the dictionary need not be larger than the output (LZMA matches reach back inside it): preset 9
    # would make the decoder allocate 64 MiB for any mesh
    dict_size = max(4096, min(_LZMA_FILTERS[0].get("dict_size", 1 << 26), width * count))
    try:
        dec = lzma.LZMADecompressor(
            format=lzma.FORMAT_RAW, filters=[dict(_LZMA_FILTERS[0], dict_size=dict_size)]
        )
        raw = dec.decompress(buf[1:], max_length=width * count + 1)
    except lzma.LZMAError as exc:
        raise BitstreamError(f"{what}: corrupt LZMA block ({exc})") from None
    if len(raw) != width * count:
        raise BitstreamError(f"{what}: {len(raw)} bytes of values, expected {width * count}")
    return unzigzag(np.frombuffer(raw, dtype="<u2" if width == 2 else "<u4").astype(np.int64))


def _encode_lzma(faces: np.ndarray) -> bytes:
    return _lzma_values(_face_deltas(faces))


def _decode_lzma(buf: bytes, M: int, n_vertices: int) -> np.ndarray:
    d = _unlzma_values(buf, 3 * M).reshape(M, 3)
    a = np.cumsum(d[:, 0])
    faces = np.stack([a, a + d[:, 1], a + d[:, 2]], axis=1)
    if M and (faces.min() < 0 or faces.max() >= n_vertices):
        raise BitstreamError(f"connectivity section: face index out of range 0..{n_vertices - 1}")
    return faces


def _encode_symbols(faces: np.ndarray) -> bytes:
    M = faces.shape[0]
    if M == 0:
        return write_uvarints([0])
    sym, esc = _symbols(faces)
    counts = np.zeros((N_ROWS, N_SYMBOLS), dtype=np.int64)
    counts[0] = np.bincount(sym[:, 0], minlength=N_SYMBOLS)
    np.add.at(counts, (1 + sym[:, 0], sym[:, 1]), 1)
    np.add.at(counts, (1 + N_SYMBOLS + sym[:, 1], sym[:, 2]), 1)
    probs = probabilities_from_counts(counts)
    w = StreamWriter()
    w.categorical(sym[:, 0], probs[0])
    w.categorical(sym[:, 1], probs[1 + sym[:, 0]])
    w.categorical(sym[:, 2], probs[1 + N_SYMBOLS + sym[:, 1]])
    esc_block = encode_uints(zigzag(esc))
    return (
        write_uvarints([esc.size])
        + write_uvarints(counts.ravel())
        + write_uvarints([len(esc_block)])
        + esc_block
        + w.finish()
    )


def _read_corner_symbols(r, counts: np.ndarray, M: int, what: str) -> np.ndarray:
    """The ``(M, 3)`` corner symbols of an ANS stream coded with the count table ``counts (1 + 2n, n)``
    (row 0: corner 0; rows 1..n: corner 1 given corner 0's symbol; rows n+1..2n: corner 2 given corner
    1's), read to the stream's end and checked against the table."""
    n = counts.shape[1]
    probs = probabilities_from_counts(counts)
    sym = np.empty((M, 3), dtype=np.int64)
    sym[:, 0] = r.categorical(M, probs[0])
    sym[:, 1] = r.categorical_rows(probs, 1 + sym[:, 0])
    sym[:, 2] = r.categorical_rows(probs, 1 + n + sym[:, 1])
    r.end()
    got = np.concatenate([
        np.bincount(sym[:, 0], minlength=n),
        np.bincount(sym[:, 0] * n + sym[:, 1], minlength=n * n),
        np.bincount(sym[:, 1] * n + sym[:, 2], minlength=n * n),
    ])
    if not np.array_equal(got, counts.ravel()):
        raise BitstreamError(f"{what}: the decoded corner symbols do not match their counts")
    return sym


def decode_faces(buf: bytes, n_faces: int, n_vertices: int) -> np.ndarray:
    """Inverse of :func:`encode_faces`; every index is checked against ``n_vertices``.

    Returns
    -------
    (n_faces, 3) int64 array
    """
    what = "connectivity section"
    M = int(n_faces)
    if M == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if len(buf) < 1:
        raise BitstreamError(f"{what}: empty")
    if buf[0] == MODE_LZMA:
        return _decode_lzma(buf[1:], M, n_vertices)
    if buf[0] == MODE_COPY_LZMA:
        return _decode_copy_lzma(buf[1:], M, n_vertices)
    if buf[0] != MODE_SYMBOLS:
        raise BitstreamError(f"{what}: unknown coding mode {buf[0]}")
    buf = buf[1:]
    (n_esc,), pos = read_uvarints(buf, 1, 0, what=what)
    if n_esc > 3 * M:
        raise BitstreamError(f"{what}: {n_esc} escapes for {M} faces")
    counts, pos = read_uvarints(buf, N_ROWS * N_SYMBOLS, pos, what=what)
    counts = counts.reshape(N_ROWS, N_SYMBOLS)
    if counts[0].sum() != M:
        raise BitstreamError(f"{what}: symbol counts do not match {M} faces")
    (elen,), pos = read_uvarints(buf, 1, pos, what=what)
    if pos + elen > len(buf):
        raise BitstreamError(f"{what}: truncated escape block")
    esc = unzigzag(decode_uints(buf[pos : pos + elen], int(n_esc), what=what))
    pos += elen
    sym = _read_corner_symbols(StreamReader(buf[pos:], what=what), counts, M, what)
    flat_sym = sym.ravel()
    is_esc = flat_sym == ESCAPE
    if int(is_esc.sum()) != n_esc:
        raise BitstreamError(f"{what}: {int(is_esc.sum())} escape symbols, {n_esc} escape values")
    # running max before each corner: grows by 1 on NEW, by 1 + offset on a non-negative escape
    inc = np.zeros(M * 3, dtype=np.int64)
    inc[flat_sym == NEW] = 1
    e_full = np.zeros(M * 3, dtype=np.int64)
    e_full[is_esc] = esc
    grow = is_esc & (e_full >= 0)
    inc[grow] = 1 + e_full[grow]
    after = np.cumsum(inc) - 1  # running max after each corner
    before = np.concatenate([[-1], after[:-1]])
    val = np.full(M * 3, -1, dtype=np.int64)
    lit = (flat_sym == NEW) | is_esc
    val[lit] = before[lit] + 1 + np.where(is_esc, e_full, 0)[lit]
    # copies: corner (i, j) with symbol 3d + k points at corner (i - 1 - d, k)
    copy = flat_sym < NEW
    idx = np.arange(M * 3)
    d, k = np.divmod(flat_sym, 3)
    ptr = np.where(copy, (idx // 3 - 1 - d) * 3 + k, idx)
    if (ptr < 0).any():
        raise BitstreamError(f"{what}: a corner copies a face before the first one")
    for _ in range(64):  # pointer jumping: chains of length L resolve in log2(L) steps
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            break
        ptr = nxt
    else:
        raise BitstreamError(f"{what}: unresolvable copy chain")
    val = val[ptr]
    faces = val.reshape(M, 3)
    if faces.min() < 0 or faces.max() >= n_vertices:
        raise BitstreamError(f"{what}: face index out of range 0..{n_vertices - 1}")
    return faces
