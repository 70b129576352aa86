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
Mode ``MODE_TRAVERSAL`` (format version 3) codes the structure as Edgebreaker symbols
(:mod:`.edgebreaker`: any triangle list, boundaries, components, non-manifold and degenerate faces
included), then which input vertex every traversal vertex is (chains over mesh neighbours and a
permutation, :mod:`.permutation`: the vertex order is always kept), then -- unless
``face_order="any"`` -- every face's corner rotation and input position relative to the traversal
(chains over neighbouring faces, in the input's corner order): an input in the traversal's order pays
nothing for it, a shuffled one about ``log2(F!)`` and its rotations. The labels may be strides over
earlier neighbours (``permutation.CHAINS_STRIDES``: spatially sorted or gridded vertex numberings), and
the face order may be coded relative to the faces sorted by a key of their vertex labels
(``FLAG_FACE_KEY``: faces listed in the order of their vertices); the encoder keeps the smallest code.
Field by field:
``docs/bitstream.md`` section 4.1; measured: ``benchmarks/connectivity.py``.
:func:`encode_faces` writes whichever mode is smallest; the first byte names the mode.
"""

from __future__ import annotations

import lzma
from dataclasses import dataclass

import numpy as np

from ..errors import BitstreamError, ParameterError
from . import edgebreaker as eb
from .entropy import (
    StreamReader,
    StreamWriter,
    batch_table_size,
    decode_uints,
    encode_uints,
    probabilities_from_counts,
    read_batches,
    read_blob,
    read_uvarints,
    smallest_batches,
    unzigzag,
    write_batches,
    write_blob,
    write_uvarints,
    zigzag,
)
from .permutation import (
    decode_chains,
    decode_permutation,
    encode_chains,
    encode_permutation,
    permutation_estimate,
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


def encode_faces(
    faces: np.ndarray, n_vertices: int | None = None, *, face_order: str = "keep", modes=None
) -> bytes:
    """Code a triangle list ``(M, 3) int`` (indices ``0 .. n_vertices - 1``) exactly -- its order and
    corner order too with ``face_order="keep"`` -- in the smallest mode (mode byte first).

    ``face_order="any"``: the decoder may return the faces in its own order and corner rotation
    (the same oriented triangles); :func:`encode_connectivity` says which.
    """
    return encode_connectivity(faces, n_vertices, face_order=face_order, modes=modes).data


def encode_connectivity(
    faces: np.ndarray, n_vertices: int | None = None, *, face_order: str = "keep", modes=None
) -> ConnectivityCode:
    """:func:`encode_faces` with the order the decoder will return.

    Parameters
    ----------
    faces : (M, 3) int array
        Any triangle list: boundaries, several components, non-manifold edges and vertices,
        degenerate or repeated triangles.
    n_vertices : int, optional
        Vertex count (the vertex order is always kept; vertices no face uses are allowed). Default:
        ``faces.max() + 1``.
    face_order : {"keep", "any"}
        ``"any"`` lets the traversal mode return the faces in its own order (the other modes always
        keep the input's).
    modes : sequence of int, optional
        The modes tried (default ``MODES``: all; ``MODES_V2`` for what a version-2 reader knows).

    Returns
    -------
    ConnectivityCode
    """
    if face_order not in FACE_ORDERS:
        raise ParameterError(f"face_order must be one of {FACE_ORDERS}, got {face_order!r}")
    modes = MODES if modes is None else tuple(int(m) for m in modes)
    if not modes or not set(modes) <= set(MODES):
        raise ParameterError(f"connectivity modes must be a non-empty subset of {MODES}, got {modes}")
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    M = faces.shape[0]
    if M and faces.min() < 0:
        raise ParameterError("face indices must be >= 0")
    N = int(faces.max()) + 1 if M else 0
    if n_vertices is not None:
        if int(n_vertices) < N:
            raise ParameterError(f"faces index vertex {N - 1} but n_vertices is {n_vertices}")
        N = int(n_vertices)
    ident, zero = np.arange(M, dtype=np.int64), np.zeros(M, dtype=np.int64)
    cands = []
    coders = ((MODE_SYMBOLS, _encode_symbols), (MODE_LZMA, _encode_lzma), (MODE_COPY_LZMA, _encode_copy_lzma))
    for mode, coder in coders:
        if mode not in modes:
            continue
        try:
            cands.append(ConnectivityCode(bytes([mode]) + coder(faces), ident, zero))
        except ValueError:  # indices the mode cannot hold (32 bits for LZMA, 47 for the symbols)
            pass
    unordered = min((len(c.data) for c in cands), default=None)
    if M and MODE_TRAVERSAL in modes:
        tr = _encode_traversal(faces, N, keep=face_order == "keep")
        if tr is not None:
            data, order, shift, n_unordered = tr
            cands.append(ConnectivityCode(data, order, shift))
            unordered = n_unordered if unordered is None else min(unordered, n_unordered)
    if not cands:
        raise ParameterError(f"no connectivity mode of {modes} can code these faces (indices up to {N - 1})")
    best = min(cands, key=lambda c: len(c.data))
    best = ConnectivityCode(best.data, best.order, best.shift, unordered)
    check = best.data[0] == MODE_TRAVERSAL  # the decoder's output, checked once here
    if check and not np.array_equal(decode_faces(best.data, M, N), best.apply(faces)):
        raise RuntimeError("connectivity: the traversal code does not decode to its faces (a bug)")
    return best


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


#: Most output bytes an LZMA2 block gives per compressed byte, with margin: 1 GiB of zeros compresses
#: to about 6,900 times fewer bytes with the encoder's filters (the asymptote of LZMA2's longest
#: repeated match); a count asking for more than this is forged, refused before the decoder (and its
#: dictionary) is set up.
LZMA_MAX_RATIO = 8192


def _unlzma_values(buf: bytes, count: int) -> np.ndarray:
    what = "connectivity section"
    if not buf or buf[0] not in (2, 4):
        raise BitstreamError(f"{what}: bad LZMA value width")
    width = buf[0]
    if width * count > LZMA_MAX_RATIO * len(buf) + (1 << 16):
        raise BitstreamError(
            f"{what}: {count} values of {width} bytes, more than its {len(buf)}-byte LZMA block can carry "
            f"(at most {LZMA_MAX_RATIO} bytes per byte)"
        )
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


def decode_faces(
    buf: bytes, n_faces: int, n_vertices: int, *, modes=None, contexts: bool = True
) -> np.ndarray:
    """Inverse of :func:`encode_faces`; every index is checked against ``n_vertices``. ``modes``: the
    modes the file may use (default ``MODES``; ``MODES_V2`` for a version-1 or -2 file); ``contexts``:
    the face order block may use format version 5's context models (corner shift models 2 and 3, the
    chains counted by the fan hint; ``False`` for a file of version 4 or older).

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
    if buf[0] not in (MODES if modes is None else modes):
        raise BitstreamError(f"{what}: unknown coding mode {buf[0]}")
    if buf[0] == MODE_LZMA:
        return _decode_lzma(buf[1:], M, n_vertices)
    if buf[0] == MODE_COPY_LZMA:
        return _decode_copy_lzma(buf[1:], M, n_vertices)
    if buf[0] == MODE_TRAVERSAL:
        return _decode_traversal(buf[1:], M, int(n_vertices), bool(contexts))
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


# ---------------------------------------------------------------------------------------------------
# MODE_TRAVERSAL: Edgebreaker structure, vertex labels and face order relative to the traversal
# ---------------------------------------------------------------------------------------------------

MODE_TRAVERSAL = 3  # frozen on-disk ID (format version 3 and later)
MODES_V2 = (MODE_SYMBOLS, MODE_LZMA, MODE_COPY_LZMA)  # what a version-1 or -2 file may hold
MODES = (*MODES_V2, MODE_TRAVERSAL)
FLAG_ORDER_KEPT = 1  # the face order block is present: faces come back in the input's order
#: with FLAG_ORDER_KEPT: the face order is coded relative to the faces sorted by their vertex labels
#: (a key byte and a coding byte after the corner shifts; docs/bitstream.md section 4.1)
FLAG_FACE_KEY = 2
FACE_ORDERS = ("keep", "any")
#: Candidates per vertex for the label chains (its neighbours, latest class first).
LABEL_CANDIDATES = 12
#: Face-order chain candidates (see ``_face_candidates``).
FACE_CANDIDATES = 15


@dataclass(frozen=True, eq=False)
class ConnectivityCode:
    """A coded face list and the order its decoder returns.

    Attributes
    ----------
    data : bytes
        The connectivity block (mode byte first).
    order : (M,) int64 array
        Decoded face ``k`` is input face ``order[k]`` ...
    shift : (M,) int64 array
        ... with its corners rotated: ``decoded[k] = np.roll(faces[order[k]], -shift[k])`` (the same
        oriented triangle). Identity and zeros when the order is kept.
    unordered_bytes : int or None
        Bytes of the smallest code of the same faces with ``face_order="any"`` (what not keeping the
        order would give; measured on the way, ``None`` when not).
    """

    data: bytes
    order: np.ndarray
    shift: np.ndarray
    unordered_bytes: int | None = None

    @property
    def kept(self) -> bool:
        return bool(np.array_equal(self.order, np.arange(self.order.size)) and not self.shift.any())

    def apply(self, faces: np.ndarray) -> np.ndarray:
        """``faces (M, 3)`` (the input's, or any array in its face order) as the decoder returns them."""
        f = np.asarray(faces)[self.order]
        return f[np.arange(f.shape[0])[:, None], (np.arange(3)[None, :] + self.shift[:, None]) % 3]





def _sorted_set(values: np.ndarray) -> bytes:
    """A sorted set of non-negative integers: varint count, §11 integers of the gaps."""
    v = np.asarray(values, dtype=np.int64)
    return write_uvarints([v.size]) + (encode_uints(np.diff(v, prepend=0)) if v.size else b"")


def _read_sorted_set(buf: bytes, limit: int, what: str) -> np.ndarray:
    (k,), pos = read_uvarints(buf, 1, 0, what=what)
    if k > limit:
        raise BitstreamError(f"{what}: {k} entries, at most {limit} possible")
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    v = np.cumsum(decode_uints(buf[pos:], int(k), what=what))
    if v[-1] >= limit or (np.diff(v) <= 0).any():
        raise BitstreamError(f"{what}: entries out of order or out of range")
    return v


LABELS_UNUSED = 0  # the label set block lists the vertices no class carries
LABELS_USED = 1  # it lists the vertices the classes carry


def _label_set(used: np.ndarray, N: int) -> bytes:
    """The sorted labels ``used`` of ``0 .. N - 1``: mode byte, then the smaller of the set and its
    complement."""
    if N - used.size <= used.size:
        unused = np.ones(N, dtype=bool)
        unused[used] = False
        return bytes([LABELS_UNUSED]) + _sorted_set(np.flatnonzero(unused))
    return bytes([LABELS_USED]) + _sorted_set(used)


def _read_label_set(buf: bytes, N: int, n_items: int, what: str) -> np.ndarray:
    if not buf or buf[0] not in (LABELS_UNUSED, LABELS_USED):
        raise BitstreamError(f"{what}: bad vertex label set")
    (k,), _ = read_uvarints(buf, 1, 1, what=what)  # the set's size: checked before N is allocated
    n_used = int(k) if buf[0] == LABELS_USED else N - int(k)
    if 0 <= k <= N and n_used != n_items:
        raise BitstreamError(f"{what}: {n_items} vertices in the traversal, {n_used} labels")
    if buf[0] == LABELS_USED:
        used = _read_sorted_set(buf[1:], N, what)
    else:
        unused = _read_sorted_set(buf[1:], N, what)
        keep = np.ones(N, dtype=bool)
        keep[unused] = False
        used = np.flatnonzero(keep)
    if used.size != n_items:
        raise BitstreamError(f"{what}: {n_items} vertices in the traversal, {used.size} labels")
    return used


def _class_items(n_classes: int, classes: np.ndarray, apex: np.ndarray, dup_of: np.ndarray):
    """Per class its label item (``-1`` for an apex): primaries numbered in class order, a duplicate
    class takes its primary's item."""
    primary = ~apex & (dup_of < 0)
    item = np.full(n_classes, -1, dtype=np.int64)
    item[primary] = np.arange(int(primary.sum()))
    d = dup_of >= 0
    item[d] = item[dup_of[d]]
    return item, int(primary.sum())


def _label_candidates(tri_items: np.ndarray, n_items: int) -> np.ndarray:
    """``(n, LABEL_CANDIDATES)`` neighbour items of every item through the real triangles' edges,
    latest item first (``-1`` padding)."""
    t = tri_items
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    e = e[e[:, 0] != e[:, 1]]
    key = eb.sorted_unique(e[:, 0] * n_items + (n_items - 1 - e[:, 1]))  # by item, latest neighbour first
    e = np.stack([key // n_items, n_items - 1 - key % n_items], axis=1)
    deg = np.bincount(e[:, 0], minlength=n_items)
    rank = np.arange(e.shape[0]) - (np.cumsum(deg) - deg)[e[:, 0]]
    keep = rank < LABEL_CANDIDATES
    cand = np.full((n_items, LABEL_CANDIDATES), -1, dtype=np.int64)
    cand[e[keep, 0], rank[keep]] = e[keep, 1]
    return cand


def _face_candidates(opposite: np.ndarray, real_pos: np.ndarray, n_triangles: int, n_rest: int) -> np.ndarray:
    """``(n_real + n_rest, FACE_CANDIDATES)`` candidate predecessors of every face item: the faces
    across the edges opposite its decoded corners 0, 1, 2, then per corner the faces 2 and 3 steps away
    around it (both ways). Cone triangles, repeats and the face itself are ``-1``; the faces past the
    traversal's (degenerate ones) have none."""
    n_real = real_pos.size
    item_of_pos = np.full(n_triangles, -1, dtype=np.int64)
    item_of_pos[real_pos] = np.arange(n_real)
    cand = np.full((n_real + n_rest, FACE_CANDIDATES), -1, dtype=np.int64)
    if n_real == 0:
        return cand
    corners = np.arange(opposite.size, dtype=np.int64)
    nxt, prv = eb.next_corner(corners), eb.prev_corner(corners)
    ccw1 = nxt[opposite[nxt]]  # the same vertex's corner in the next triangle around it
    cw1 = prv[opposite[prv]]
    ccw2, cw2 = ccw1[ccw1], cw1[cw1]
    ccw3, cw3 = ccw1[ccw2], cw1[cw2]
    c = 3 * real_pos[:, None] + np.arange(3)[None, :]
    cols = [opposite[c[:, j]] for j in range(3)]
    for j in range(3):
        cols += [ccw2[c[:, j]], cw2[c[:, j]], ccw3[c[:, j]], cw3[c[:, j]]]
    it = item_of_pos[np.stack(cols, axis=1) // 3]
    it[it == np.arange(n_real)[:, None]] = -1
    # a face reached twice keeps its first column: rows sorted by (item, column), repeats dropped
    key = np.sort((it + 1) * 16 + np.arange(FACE_CANDIDATES)[None, :], axis=1)
    item = key >> 4
    r, c = np.nonzero((item[:, 1:] == item[:, :-1]) & (item[:, 1:] > 0))
    it[r, key[r, c + 1] & 15] = -1
    cand[:n_real] = it
    return cand


def _encode_traversal(faces: np.ndarray, N: int, keep: bool):
    """``(bytes, order, shift, bytes without an order block)`` of MODE_TRAVERSAL, or None when the
    traversal cannot code ``faces``."""

    M = faces.shape[0]
    degenerate = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    tri_idx = np.flatnonzero(~degenerate)
    rest_idx = np.flatnonzero(degenerate)
    st = eb.encode_structure(faces[tri_idx])
    if st is None:  # pragma: no cover - the explicit pairs make every structure decodable
        return None
    T = st.classes.size // 3
    cls = st.classes.reshape(T, 3)
    apex = st.class_vertex < 0
    real_pos = np.flatnonzero(~apex[cls].any(axis=1))
    tip = st.surface_corner[3 * real_pos]
    order = np.concatenate([tri_idx[tip // 3], rest_idx])
    shift = np.concatenate([tip % 3, np.zeros(rest_idx.size, dtype=np.int64)])
    # labels: every class's input vertex; a vertex split into several classes is one primary + duplicates
    lab = st.class_vertex
    real = np.flatnonzero(~apex)
    by_label = real[np.lexsort((real, lab[real]))]  # real classes by (label, class)
    lead = np.r_[True, lab[by_label[1:]] != lab[by_label[:-1]]][: by_label.size]  # lowest class of a label
    primary_of = by_label[np.maximum.accumulate(np.where(lead, np.arange(by_label.size), 0))]
    dup_of = np.full(st.n_classes, -1, dtype=np.int64)
    dup_of[by_label[~lead]] = primary_of[~lead]
    dups = np.sort(by_label[~lead])
    item, n_items = _class_items(st.n_classes, st.classes, apex, dup_of)
    prim = np.flatnonzero(~apex & (dup_of < 0))
    used = np.sort(lab[prim])  # the vertex labels the traversal's classes carry
    target = np.searchsorted(used, lab[prim])
    cand = _label_candidates(item[cls[real_pos]], n_items)
    if keep and np.array_equal(order, np.arange(M)) and not shift.any():
        keep = False  # the input is in the traversal's own order: no order block needed
    parts = [
        bytes([MODE_TRAVERSAL, FLAG_ORDER_KEPT if keep else 0]),
        write_uvarints([T, st.n_components, rest_idx.size, st.explicit.shape[0]]),
        write_blob(eb.encode_symbols(st.symbols)),
        write_blob(encode_uints(st.explicit.ravel()) if st.explicit.size else b""),
        write_blob(_sorted_set(np.flatnonzero(apex))),
        write_blob(_sorted_set(dups)),
        write_blob(encode_uints(dups - dup_of[dups]) if dups.size else b""),
        write_blob(_label_set(used, N)),
        write_blob(encode_chains(target, cand, strides=True)),
        write_blob(encode_uints(faces[rest_idx].ravel()) if rest_idx.size else b""),
    ]
    n_unordered = sum(len(b) for b in parts)  # the code without an order block (flags 0)
    if keep:
        labels = np.concatenate([lab[cls[real_pos]], faces[rest_idx]])
        fcand = _face_candidates(st.opposite, real_pos, T, rest_idx.size)
        fsym = face_symbols(st.symbols, st.symbol_position, real_pos, T, rest_idx.size)
        block, keyed = _encode_face_order(order, shift, labels, fcand, fsym)
        parts.append(write_blob(block))
        if keyed:
            parts[0] = bytes([MODE_TRAVERSAL, FLAG_ORDER_KEPT | FLAG_FACE_KEY])
        order, shift = np.arange(M, dtype=np.int64), np.zeros(M, dtype=np.int64)
    return b"".join(parts), order, shift, n_unordered


TRAVERSAL_BLOCKS = (
    "symbols",
    "explicit",
    "apexes",
    "duplicates",
    "duplicate offsets",
    "label set",
    "labels",
    "degenerate",
    "face order",
)


def connectivity_parts(buf: bytes) -> dict:
    """Bytes of every part of a connectivity block: ``{"mode": m, "bytes": n}``, and for the traversal
    mode the bytes of its head and of every block of ``TRAVERSAL_BLOCKS`` present (docs/bitstream.md,
    section 4.1) and the face order's corner ``"shift model"`` -- what ``benchmarks/connectivity.py``
    reports."""
    what = "connectivity section"
    if not buf:
        raise BitstreamError(f"{what}: empty")
    out = {"mode": int(buf[0]), "bytes": len(buf)}
    if buf[0] != MODE_TRAVERSAL:
        return out
    if len(buf) < 2:
        raise BitstreamError(f"{what}: missing flags")
    _, pos = read_uvarints(buf, 4, 2, what=what)
    out["head"] = pos
    n_blocks = len(TRAVERSAL_BLOCKS) if buf[1] & FLAG_ORDER_KEPT else len(TRAVERSAL_BLOCKS) - 1
    for name in TRAVERSAL_BLOCKS[:n_blocks]:
        start = pos
        block, pos = read_blob(buf, pos, what)
        out[name] = pos - start
        if name == "face order" and block:
            out["shift model"] = int(block[0])
    return out


SHIFT_DECODED = 0  # corner shift coded as is
SHIFT_BY_LABEL = 1  # coded as the input corner that holds the face's least vertex label
SHIFT_BY_RANKS = 2  # as is, one context per decoded corner of the least and of the greatest label
SHIFT_BY_RANKS_AND_SYMBOL = 3  # as is, context: those corners and the face's traversal symbol
SHIFT_BATCHED = 4  # model 3's context and the shifts of the faces 2^j before and after (dyadic batches)
#: SHIFT_BATCHED: the dyadic levels the encoder tries.
SHIFT_MAX_LEVELS = 4
SHIFT_MODELS_V4 = (SHIFT_DECODED, SHIFT_BY_LABEL)  # what a file of version 3 or 4 may hold
SHIFT_MODELS_V5 = (*SHIFT_MODELS_V4, SHIFT_BY_RANKS, SHIFT_BY_RANKS_AND_SYMBOL, SHIFT_BATCHED)
SHIFT_MODELS = SHIFT_MODELS_V5  # the models the encoder tries
#: Traversal "symbol" of a decoded face beyond ``C L E R S`` (0-4): a component's root, a degenerate face.
FACE_ROOT, FACE_REST = eb.N_SYMBOLS, eb.N_SYMBOLS + 1
N_FACE_SYMBOLS = eb.N_SYMBOLS + 2


def _shift_symbols(shift: np.ndarray, labels: np.ndarray, model: int) -> np.ndarray:
    """The coded symbol of every face's corner shift (``labels``: the decoded faces' vertex labels)."""
    return (shift + np.argmin(labels, axis=1)) % 3 if model == SHIFT_BY_LABEL else shift


def _shift_contexts(labels: np.ndarray, face_symbol: np.ndarray, model: int) -> tuple[np.ndarray, int]:
    """``(contexts (M,), rows)`` of the shift symbols under ``model``: the decoded corners of the least
    and greatest vertex label (``3 argmin + argmax``: 9 rows, ties included) and, for
    ``SHIFT_BY_RANKS_AND_SYMBOL``, the face's traversal symbol (:func:`face_symbols`)."""
    if model in (SHIFT_DECODED, SHIFT_BY_LABEL):
        return np.zeros(labels.shape[0], dtype=np.int64), 1
    ranks = 3 * np.argmin(labels, axis=1) + np.argmax(labels, axis=1)
    if model == SHIFT_BY_RANKS:
        return ranks, 9
    return ranks * N_FACE_SYMBOLS + face_symbol, 9 * N_FACE_SYMBOLS  # also SHIFT_BATCHED's base


def _encode_batched_shifts(sym: np.ndarray, base: np.ndarray, n_base: int) -> bytes:
    """SHIFT_BATCHED: ``u8 4``, ``u8 levels`` (1 .. SHIFT_MAX_LEVELS, the smallest estimate), ``blob``
    section 11 integers of the count tables (``entropy.batch_counts``: the first batch per ``base``
    row, then per level ``base`` x the shifts ``2^j`` before and after), ``blob`` the ANS stream."""
    levels, tab, batches = smallest_batches(
        sym, base, n_base, 3, 3, range(1, min(SHIFT_MAX_LEVELS, max(sym.size - 1, 1).bit_length()) + 1)
    )
    w = StreamWriter()
    write_batches(w, sym, batches)
    return bytes([SHIFT_BATCHED, levels]) + write_blob(tab) + write_blob(w.finish())


def _decode_batched_shifts(obuf: bytes, base: np.ndarray, n_base: int, what: str):
    """Inverse of :func:`_encode_batched_shifts`: ``(shifts, position after the block)``."""
    if len(obuf) < 2 or not 1 <= obuf[1] <= SHIFT_MAX_LEVELS:
        raise BitstreamError(f"{what}: bad corner shift levels")
    levels, n = obuf[1], base.size
    tb, p = read_blob(obuf, 2, what)
    tables = decode_uints(tb, batch_table_size(n, n_base, 3, 3, levels), what=what)
    sb, p = read_blob(obuf, p, what)
    r = StreamReader(sb, what=what)
    sym = read_batches(r, tables, n, base, n_base, 3, 3, levels, what)
    r.end()
    return sym, p


def face_symbols(symbols: np.ndarray, symbol_position: np.ndarray, real_pos: np.ndarray, n_triangles: int,
                 n_rest: int) -> np.ndarray:
    """``(n_real + n_rest,)``: per decoded face the Edgebreaker symbol of its traversal position
    (``FACE_ROOT`` for a component's root), then ``FACE_REST`` for every degenerate face."""
    at = np.full(n_triangles, FACE_ROOT, dtype=np.int64)
    at[symbol_position] = symbols
    return np.concatenate([at[real_pos], np.full(n_rest, FACE_REST, dtype=np.int64)])


def _by_input_corner(cand: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``cand`` of :func:`_face_candidates` with its columns in the *input's* corner order: column
    ``j`` (and the fan group ``j``) of a face is that of its decoded corner ``(j - shift) % 3``, the
    input's corner ``j`` -- so an input order that steps across the same edge of every face (strips,
    rows) gives the same chain symbol again and again."""
    src = (np.arange(3)[None, :] - np.arange(3)[:, None]) % 3  # per shift: the decoded corner of j
    cols = np.concatenate([src, (3 + 4 * src[:, :, None] + np.arange(4)).reshape(3, 12)], axis=1)
    return cand[np.arange(cand.shape[0])[:, None], cols[shift]]


KEY_ASCENDING = 0  # faces sorted by (least, middle, greatest) vertex label
KEY_DESCENDING = 1  # by (greatest, middle, least)
KEY_CORNERS = 2  # by the labels of input corners 0, 1, 2
FACE_KEYS = (KEY_ASCENDING, KEY_DESCENDING, KEY_CORNERS)
KEYED_ROOT_ORDERS = True  # the encoder also tries KEYED_ROOTS and KEYED_CHAINS_ROOTS
#: The face order codings the encoder codes in full, of smallest estimated size (the others: estimated).
FACE_ORDER_CODED = 2
KEYED_PERMUTATION = 0  # the input position of the faces in key order, as a permutation
KEYED_CHAINS = 1  # chains over the face before it in key order, then the FACE_CANDIDATES
KEYED_ROOTS = 2  # chains over the FACE_CANDIDATES, their order relative to key order (version 5)
KEYED_CHAINS_ROOTS = 3  # KEYED_CHAINS, their order relative to key order (version 5)
KEYED_CODINGS_V4 = (KEYED_PERMUTATION, KEYED_CHAINS)
KEYED_CODINGS_V5 = (*KEYED_CODINGS_V4, KEYED_ROOTS, KEYED_CHAINS_ROOTS)


def _key_order(rolled: np.ndarray, key: int) -> np.ndarray:
    """``(M,)`` the decoded faces sorted by ``key`` of their vertex labels in the input's corner order
    ``rolled (M, 3)`` (ties keep the decoded order)."""
    if key == KEY_CORNERS:
        return np.lexsort((rolled[:, 2], rolled[:, 1], rolled[:, 0]))
    s = np.sort(rolled, axis=1)
    if key == KEY_DESCENDING:
        return np.lexsort((s[:, 0], s[:, 1], s[:, 2]))
    return np.lexsort((s[:, 2], s[:, 1], s[:, 0]))


def _key_rank(srt: np.ndarray) -> np.ndarray:
    """``(M,)`` every face's position in key order ``srt``."""
    rank = np.empty(srt.size, dtype=np.int64)
    rank[srt] = np.arange(srt.size)
    return rank


def _keyed_candidates(srt: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """``(M, 1 + FACE_CANDIDATES)``: the face before each one in key order (``srt``), then ``cand``."""
    prev = np.full(cand.shape[0], -1, dtype=np.int64)
    prev[srt[1:]] = srt[:-1]
    return np.concatenate([prev[:, None], cand], axis=1)


def _fan_hint(rolled: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """``(M,)`` 1 where a face may continue a fan (the OBJ reader's triangulation of a polygon): the
    face across the edge opposite its input corner 2 (column 2 of ``cand`` in the input's corner
    order) has the same corner 0 and, as corner 2, this face's corner 1 -- so it likely comes just
    before it. ``rolled``: the faces' labels in the input's corner order."""
    g = cand[:, 2]
    h = np.maximum(g, 0)
    return ((g >= 0) & (rolled[h, 0] == rolled[:, 0]) & (rolled[h, 2] == rolled[:, 1])).astype(np.int64)


def _roll_input(decoded: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """The decoded faces' corners in the input's order (corner ``j`` = decoded ``(j - shift) % 3``)."""
    return decoded[np.arange(decoded.shape[0])[:, None], (np.arange(3)[None, :] - shift[:, None]) % 3]


def _encode_face_order(order: np.ndarray, shift: np.ndarray, labels: np.ndarray, cand: np.ndarray,
                       face_symbol: np.ndarray):
    """``(bytes, keyed)``: the corner shift of every decoded face, then its input position: shift model
    byte (the smallest of ``SHIFT_MODELS``), ``blob`` section 11 integers of the shift counts (3 per
    context row, :func:`_shift_contexts`), ``blob`` their ANS stream, then the smallest of: the chains
    of ``order`` over the candidates in the input's corner
    order (:func:`_by_input_corner`; ``keyed`` False), or (``keyed`` True, ``FLAG_FACE_KEY``) a key byte
    and a coding byte and the order relative to the faces sorted by that key of their vertex labels
    (:func:`_key_order`): a permutation, or chains with the face before in key order as candidate 0."""
    best = None
    for model in SHIFT_MODELS:
        sym = _shift_symbols(shift, labels, model)
        ctx, rows = _shift_contexts(labels, face_symbol, model)
        if model == SHIFT_BATCHED:
            out = _encode_batched_shifts(sym, ctx, rows)
        else:
            counts = np.bincount(ctx * 3 + sym, minlength=3 * rows).reshape(rows, 3)
            w = StreamWriter()
            w.categorical_by_context(sym, ctx, probabilities_from_counts(counts))
            out = bytes([model]) + write_blob(encode_uints(counts.ravel())) + write_blob(w.finish())
        if best is None or len(out) < len(best):
            best = out
    cand = _by_input_corner(cand, shift)
    rolled = _roll_input(labels, shift)
    hint = _fan_hint(rolled, cand)
    # (prefix, chains arguments or a permutation, keyed): estimated first, the best few coded
    options = [(b"", dict(cand=cand), False)]
    if FACE_KEYS:  # the key under which most faces follow their key predecessor (one ordered pair)
        srts = [_key_order(rolled, key) for key in FACE_KEYS]
        hits = [int((np.diff(order[srt]) == 1).sum()) for srt in srts]
        key = FACE_KEYS[int(np.argmax(hits))]
        srt = srts[int(np.argmax(hits))]
        if 64 * max(hits) >= order.size:  # some order under the key (else the chains are smaller)
            options.append((bytes([key, KEYED_PERMUTATION]), order[srt], True))
        options.append((bytes([key, KEYED_CHAINS]), dict(cand=_keyed_candidates(srt, cand)), True))
        if KEYED_ROOT_ORDERS:  # the chains' order relative to key order, under every key
            for key, srt in zip(FACE_KEYS, srts, strict=True):
                rk = _key_rank(srt)
                for coding, cd in ((KEYED_ROOTS, cand), (KEYED_CHAINS_ROOTS, _keyed_candidates(srt, cand))):
                    options.append((bytes([key, coding]), dict(cand=cd, root_key=rk), True))

    def estimated(o):
        if isinstance(o[1], dict):
            return len(o[0]) + encode_chains(order, hint=hint, n_hints=2, estimate=True, **o[1])
        return len(o[0]) + permutation_estimate(o[1])

    def coded(o):
        if isinstance(o[1], dict):
            return o[0] + encode_chains(order, hint=hint, n_hints=2, **o[1])
        return o[0] + encode_permutation(o[1])

    ranked = sorted(options, key=estimated)[:FACE_ORDER_CODED]
    tail, keyed = min(((coded(o), o[2]) for o in ranked), key=lambda t: len(t[0]))
    return best + tail, keyed


def _decode_face_order(
    obuf: bytes, decoded: np.ndarray, cand: np.ndarray, keyed: bool, face_symbol: np.ndarray,
    contexts: bool, what: str,
) -> np.ndarray:
    """Inverse of :func:`_encode_face_order`: the faces in the input's order and corner order
    (``contexts``: version 5's models allowed)."""
    M = decoded.shape[0]
    if not obuf or obuf[0] not in (SHIFT_MODELS_V5 if contexts else SHIFT_MODELS_V4):
        raise BitstreamError(f"{what}: bad corner shift model")
    model = obuf[0]
    ctx, rows = _shift_contexts(decoded, face_symbol, model)
    if model == SHIFT_BATCHED:
        sym, p = _decode_batched_shifts(obuf, ctx, rows, what)
    else:
        tb, p = read_blob(obuf, 1, what)
        counts = decode_uints(tb, 3 * rows, what=what).reshape(rows, 3)
        if not np.array_equal(counts.sum(axis=1), np.bincount(ctx, minlength=rows)):
            raise BitstreamError(f"{what}: corner shift counts do not match {M} faces")
        sb, p = read_blob(obuf, p, what)
        r = StreamReader(sb, what=what)
        sym = r.categorical_by_context(ctx, probabilities_from_counts(counts))
        r.end()
    shift = (sym - np.argmin(decoded, axis=1)) % 3 if model == SHIFT_BY_LABEL else sym
    rolled = _roll_input(decoded, shift)
    cand = _by_input_corner(cand, shift)
    hint = _fan_hint(rolled, cand) if contexts else None
    if not keyed:
        target = decode_chains(obuf[p:], cand, what=what, hint=hint, n_hints=2, contexts=contexts)
    else:
        codings = KEYED_CODINGS_V5 if contexts else KEYED_CODINGS_V4
        if p + 2 > len(obuf) or obuf[p] not in FACE_KEYS or obuf[p + 1] not in codings:
            raise BitstreamError(f"{what}: bad face order key")
        srt = _key_order(rolled, obuf[p])
        coding = obuf[p + 1]
        if coding == KEYED_PERMUTATION:
            target = np.empty(M, dtype=np.int64)
            target[srt] = decode_permutation(obuf[p + 2 :], M, what=what, contexts=contexts)
        else:
            cd = cand if coding == KEYED_ROOTS else _keyed_candidates(srt, cand)
            rk = _key_rank(srt) if coding in (KEYED_ROOTS, KEYED_CHAINS_ROOTS) else None
            target = decode_chains(obuf[p + 2 :], cd, what=what, hint=hint, n_hints=2, root_key=rk,
                                   contexts=contexts)
    out = np.empty_like(rolled)
    out[target] = rolled
    return out


def _decode_traversal(buf: bytes, M: int, N: int, contexts: bool = True) -> np.ndarray:

    what = "connectivity section"
    if len(buf) < 1:
        raise BitstreamError(f"{what}: missing flags")
    flags = buf[0]
    if flags & ~(FLAG_ORDER_KEPT | FLAG_FACE_KEY) or flags == FLAG_FACE_KEY:
        raise BitstreamError(f"{what}: unknown flags {flags}")
    (T, K, n_rest, n_explicit), pos = read_uvarints(buf, 4, 1, what=what)
    # a traversal triangle is an input face or a cone over one of its (at most 3) boundary edges
    if n_rest > M or T > 4 * (M - n_rest) or K > T or n_explicit > 3 * T:
        raise BitstreamError(f"{what}: counts ({T} triangles, {K} components, {n_rest} others) "
                             f"do not fit {M} faces")
    blocks = []
    for _ in range(9 if flags & FLAG_ORDER_KEPT else 8):
        b, pos = read_blob(buf, pos, what)
        blocks.append(b)
    if pos != len(buf):
        raise BitstreamError(f"{what}: trailing bytes")
    symbols = eb.decode_symbols(blocks[0], T - K, what=what)
    explicit = (
        decode_uints(blocks[1], 2 * n_explicit, what=what).reshape(-1, 2)
        if n_explicit
        else np.zeros((0, 2), dtype=np.int64)
    )
    w, partner, n_cls, classes = eb.decode_structure(symbols, K, explicit, what=what)
    cls = classes.reshape(T, 3)
    apex = np.zeros(n_cls, dtype=bool)
    apex[_read_sorted_set(blocks[2], n_cls, what)] = True
    real_pos = np.flatnonzero(~apex[cls].any(axis=1))
    if real_pos.size + n_rest != M:
        raise BitstreamError(f"{what}: {real_pos.size + n_rest} faces decoded, expected {M}")
    dups = _read_sorted_set(blocks[3], n_cls, what)
    dup_of = np.full(n_cls, -1, dtype=np.int64)
    if dups.size:
        src = dups - decode_uints(blocks[4], dups.size, what=what)
        if (src < 0).any() or (src >= dups).any() or apex[dups].any() or apex[src].any():
            raise BitstreamError(f"{what}: bad duplicate vertex reference")
        dup_of[dups] = src
        if (dup_of[src] >= 0).any():
            raise BitstreamError(f"{what}: a duplicate refers to a duplicate")
    item, n_items = _class_items(n_cls, classes, apex, dup_of)
    labels_of_rank = _read_label_set(blocks[5], N, n_items, what)
    cand = _label_candidates(item[cls[real_pos]], n_items)
    target = decode_chains(blocks[6], cand, what=what, contexts=contexts)
    item_label = labels_of_rank[target]
    class_label = np.where(item >= 0, item_label[np.maximum(item, 0)], -1)
    rest = (
        decode_uints(blocks[7], 3 * n_rest, what=what).reshape(-1, 3)
        if n_rest
        else np.zeros((0, 3), dtype=np.int64)
    )
    if rest.size and rest.max() >= N:
        raise BitstreamError(f"{what}: face index out of range 0..{N - 1}")
    decoded = np.concatenate([class_label[cls[real_pos]], rest])
    if not flags & FLAG_ORDER_KEPT:
        return decoded
    opp = eb.glued_opposite(w, partner)
    fcand = _face_candidates(opp, real_pos, T, n_rest)
    fsym = face_symbols(symbols, w.symbol_position, real_pos, T, n_rest)
    keyed = bool(flags & FLAG_FACE_KEY)
    return _decode_face_order(blocks[8], decoded, fcand, keyed, fsym, contexts, what)
