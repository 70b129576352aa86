"""Small records of a file: frame names, cluster and segment labels, the cleaning map, and (version 2)
the blocks of a fragment record (bit-plane index, temporal basis, shape weights).

Each ``encode_*`` returns the bytes of one section and each ``decode_*`` checks what it reads against
the counts of the header, raising ``BitstreamError`` with the section's name.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Sequence

import numpy as np
import scipy.fft
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

from ..errors import BitstreamError, SequenceError
from ..gft import MAX_DENSE_VERTICES, mesh_edges
from . import bitplane
from .bitstream import NAMES_LIST, NAMES_PATTERN, WEIGHTS_ATOMS, WEIGHTS_DCT, WEIGHTS_SECOND_DIFFERENCES
from .entropy import (
    StreamReader,
    StreamWriter,
    decode_uints,
    encode_uints,
    probabilities_from_counts,
    read_blob,
    read_uvarints,
    unzigzag,
    write_blob,
    write_uvarints,
    zigzag,
)

# ----------------------------------------------------------------------------------------------------
# names
# ----------------------------------------------------------------------------------------------------

_PAT = re.compile(r"^(.*?)(\d+)(\D*)$", re.S)





def encode_names(names, *, files: bool = True) -> bytes:
    """Frame names: a ``prefix + counter + suffix`` pattern when they follow one, else a zlib list.

    Names are stored as UTF-8: a file name that is not (bytes Python decoded with surrogate escapes)
    raises ``SequenceError`` naming the frame; so does, with ``files``, a name that is not a plain file
    name (what :func:`decode_names` refuses)."""
    names = list(names)
    for k, n in enumerate(names):
        if files and (not n or n in (".", "..") or "\0" in n or "/" in n):
            raise SequenceError(f"frame {k + 1}'s name {n!r} is not a plain file name (as .mmc files store)")
        try:
            n.encode("utf-8")
        except UnicodeEncodeError:
            shown = n.encode("utf-8", "surrogateescape").decode("ascii", "backslashreplace")
            raise SequenceError(
                f"{shown} (frame {k + 1}): the file name is not UTF-8, as an .mmc file stores names; "
                "rename the file"
            ) from None
    m = _PAT.match(names[0]) if names else None
    if m:
        prefix, digits, suffix = m.groups()
        width = len(digits) if digits.startswith("0") and len(digits) > 1 else 0
        start = int(digits)
        fmt = [f"{prefix}{start + i:0{width}d}{suffix}" for i in range(len(names))]
        if fmt == names:
            enc = [s.encode("utf-8") for s in (prefix, suffix)]
            head = bytes([NAMES_PATTERN]) + write_blob(enc[0]) + write_blob(enc[1])
            return head + write_uvarints([start, width])
    return bytes([NAMES_LIST]) + zlib.compress("\n".join(names).encode("utf-8"), 9)


class PatternNames(Sequence):
    """The names ``prefix + counter + suffix`` of ``n`` frames, made when asked for (a header may say
    16 million frames: the names a decode selects are built, not all of them)."""

    def __init__(self, prefix: str, suffix: str, start: int, width: int, n: int):
        self.prefix, self.suffix, self.start, self.width, self.n = prefix, suffix, start, width, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return tuple(self[k] for k in range(*i.indices(self.n)))
        k = int(i) + self.n if int(i) < 0 else int(i)
        if not 0 <= k < self.n:
            raise IndexError(i)
        return f"{self.prefix}{self.start + k:0{self.width}d}{self.suffix}"


def decode_names(buf: bytes, n_frames: int, *, files: bool = True) -> Sequence:
    """The ``n_frames`` names of a NAMES record (a tuple, or a :class:`PatternNames`).

    ``files``: they are frame file names (what ``decompress`` writes), each checked to be a plain file
    name: no NUL, no ``/``, not empty, ``.`` or ``..`` (a writer on a system with other separators
    checks its own, see ``exchange.obj.obj_file_names``); mtllib names may hold folders."""
    what = "names section"
    if not buf:
        raise BitstreamError(f"{what}: empty")
    try:
        if buf[0] == NAMES_PATTERN:
            prefix, pos = read_blob(buf, 1, what)
            suffix, pos = read_blob(buf, pos, what)
            (start, width), pos = read_uvarints(buf, 2, pos, what=what)
            if width > 32:
                raise BitstreamError(f"{what}: implausible counter width {width}")
            p, s = prefix.decode("utf-8"), suffix.decode("utf-8")
            if files:  # the counter is digits: prefix and suffix decide
                _check_names((f"{p}{int(start)}{s}",), what)
            return PatternNames(p, s, int(start), int(width), int(n_frames))
        if buf[0] == NAMES_LIST:
            d = zlib.decompressobj()
            text = d.decompress(buf[1:], 1 << 24).decode("utf-8")
            names = tuple(text.split("\n"))
            if len(names) != n_frames:
                raise BitstreamError(f"{what}: {len(names)} names for {n_frames} frames")
            if files:
                _check_names(names, what)
            return names
    except (UnicodeDecodeError, zlib.error) as exc:
        raise BitstreamError(f"{what}: corrupt ({exc})") from None
    raise BitstreamError(f"{what}: unknown names mode {buf[0]}")


def _check_names(names, what: str) -> None:
    for k, n in enumerate(names):
        if not n or n in (".", "..") or "\0" in n or "/" in n:
            raise BitstreamError(f"{what}: frame {k}'s name {n!r} is not a plain file name (corrupt, forged)")


# ----------------------------------------------------------------------------------------------------
# labels
# ----------------------------------------------------------------------------------------------------


def _encode_label_array(labels: np.ndarray, n_labels: int) -> bytes:
    """Labels in ``0..n_labels-1``: a "changes from the previous entry" bit per entry (counted
    probability), then the new label at each change (categorical over the labels, counted)."""
    labels = np.asarray(labels, dtype=np.int64)
    change = np.concatenate([[True], labels[1:] != labels[:-1]])
    vals = labels[change]
    counts = np.bincount(vals, minlength=n_labels)
    n_change = int(change.sum())
    w = StreamWriter()
    p = n_change / labels.size
    if 0 < n_change < labels.size:
        w.bits(change[1:], min(max(p, 1e-6), 1 - 1e-6))
    if n_labels > 1:
        w.categorical(vals, probabilities_from_counts(counts[None, :])[0])
    return write_uvarints([n_change]) + write_uvarints(counts) + write_blob(w.finish())


def _decode_label_array(buf: bytes, pos: int, n: int, n_labels: int, what: str) -> tuple[np.ndarray, int]:
    (n_change,), pos = read_uvarints(buf, 1, pos, what=what)
    if not 1 <= n_change <= n:
        raise BitstreamError(f"{what}: {n_change} label changes for {n} entries")
    counts, pos = read_uvarints(buf, n_labels, pos, what=what)
    if counts.sum() != n_change:
        raise BitstreamError(f"{what}: label counts do not add up")
    stream, pos = read_blob(buf, pos, what)
    r = StreamReader(stream, what=what)
    change = np.ones(n, dtype=bool)
    if n_change < n:
        p = min(max(n_change / n, 1e-6), 1 - 1e-6)
        change[1:] = r.bits(n - 1, p).astype(bool)
        if int(change.sum()) != n_change:
            raise BitstreamError(f"{what}: corrupt label changes")
    if n_labels > 1:
        vals = r.categorical(n_change, probabilities_from_counts(counts[None, :])[0])
    else:
        vals = np.zeros(n_change, dtype=np.int64)
    r.end()
    if not np.array_equal(np.bincount(vals, minlength=n_labels), counts):
        raise BitstreamError(f"{what}: the decoded labels do not match their counts")
    return vals[np.cumsum(change) - 1], pos


def spanning_parents(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Parent of every vertex in a breadth-first spanning forest of the mesh, ``(N,) int64``.

    Each connected component (isolated vertices included) is rooted at its lowest vertex index; a
    root's parent is ``-1``. Built from ``gft.mesh_edges`` (sorted) with scipy's breadth-first search
    from a virtual node joined to every root, so encoder and decoder get the same forest.
    """
    N = int(n_vertices)
    E = mesh_edges(faces)
    A = sp.csr_matrix((np.ones(2 * len(E)), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(N, N))
    _, comp = connected_components(A, directed=False)
    _, roots = np.unique(comp, return_index=True)
    V = N  # virtual node
    rows = np.r_[E[:, 0], E[:, 1], np.full(roots.size, V), roots]
    cols = np.r_[E[:, 1], E[:, 0], roots, np.full(roots.size, V)]
    G = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(N + 1, N + 1))
    G.sum_duplicates()
    G.sort_indices()
    _, pred = breadth_first_order(G, V, directed=False, return_predecessors=True)
    parent = pred[:N].astype(np.int64)
    parent[parent == V] = -1
    if (parent < -1).any() or (parent[roots] != -1).any():  # pragma: no cover - scipy contract
        raise RuntimeError("spanning forest does not cover the mesh")
    return parent


def _encode_tree_labels(labels: np.ndarray, n_labels: int, parent: np.ndarray) -> bytes:
    """Segment labels along a spanning forest: one "differs from the parent" bit per non-root vertex
    (counted probability), then the label of every root and differing vertex (categorical, counted)."""
    labels = np.asarray(labels, dtype=np.int64)
    root = parent < 0
    change = root.copy()
    change[~root] = labels[~root] != labels[parent[~root]]
    vals = labels[change]
    counts = np.bincount(vals, minlength=n_labels)
    n_flag = int((~root).sum())
    k = int(change[~root].sum())
    w = StreamWriter()
    if 0 < k < n_flag:
        w.bits(change[~root], k / n_flag)
    if n_labels > 1:
        w.categorical(vals, probabilities_from_counts(counts[None, :])[0])
    return write_uvarints([k]) + write_uvarints(counts) + write_blob(w.finish())


def _decode_tree_labels(
    buf: bytes, pos: int, parent: np.ndarray, n_labels: int, what: str
) -> tuple[np.ndarray, int]:
    N = parent.shape[0]
    root = parent < 0
    n_flag = int((~root).sum())
    (k,), pos = read_uvarints(buf, 1, pos, what=what)
    if k > n_flag:
        raise BitstreamError(f"{what}: {k} label changes for {n_flag} vertices")
    counts, pos = read_uvarints(buf, n_labels, pos, what=what)
    n_change = int(k) + int(root.sum())
    if counts.sum() != n_change:
        raise BitstreamError(f"{what}: label counts do not add up")
    stream, pos = read_blob(buf, pos, what)
    r = StreamReader(stream, what=what)
    change = root.copy()
    if 0 < k < n_flag:
        change[~root] = r.bits(n_flag, k / n_flag).astype(bool)
        if int(change[~root].sum()) != k:
            raise BitstreamError(f"{what}: corrupt label changes")
    elif k == n_flag:
        change[:] = True
    vals = (
        r.categorical(n_change, probabilities_from_counts(counts[None, :])[0])
        if n_labels > 1
        else np.zeros(n_change, dtype=np.int64)
    )
    r.end()
    if not np.array_equal(np.bincount(vals, minlength=n_labels), counts):
        raise BitstreamError(f"{what}: the decoded labels do not match their counts")
    lab = np.full(N, -1, dtype=np.int64)
    lab[change] = vals
    ptr = np.where(change, np.arange(N), parent)
    for _ in range(64):  # pointer jumping up the forest to the nearest vertex with a coded label
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            break
        ptr = nxt
    return lab[ptr], pos


def encode_labels(frame_labels: np.ndarray, segment_labels: list[np.ndarray], faces: np.ndarray) -> bytes:
    """Frame labels ``(F,)`` in ``0..S-1`` (runs in frame order) and one segment labelling ``(N,)``
    per cluster (along the mesh's spanning forest, :func:`spanning_parents` of the cleaned faces)."""
    ks = [int(np.max(s)) + 1 for s in segment_labels]
    parent = spanning_parents(faces, segment_labels[0].shape[0])
    out = [write_uvarints(ks), _encode_label_array(frame_labels, len(segment_labels))]
    for s, k in zip(segment_labels, ks, strict=True):
        out.append(_encode_tree_labels(s, k, parent))
    return b"".join(out)


def decode_labels(
    buf: bytes, n_frames: int, n_vertices: int, n_clusters: int, faces: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray]]:
    what = "labels section"
    ks, pos = read_uvarints(buf, n_clusters, 0, what=what)
    if (ks < 1).any() or (ks > n_vertices).any():
        raise BitstreamError(f"{what}: implausible segment count")
    frame_labels, pos = _decode_label_array(buf, pos, n_frames, n_clusters, what)
    if not np.array_equal(np.unique(frame_labels), np.arange(n_clusters)):
        raise BitstreamError(f"{what}: a temporal cluster has no frame")
    parent = spanning_parents(faces, n_vertices)
    segs = []
    for c, k in enumerate(ks):
        s, pos = _decode_tree_labels(buf, pos, parent, int(k), f"{what} (cluster {c})")
        if np.bincount(s, minlength=int(k)).min() == 0:
            raise BitstreamError(f"{what} (cluster {c}): a segment has no vertex")
        segs.append(s)
    if pos != len(buf):
        raise BitstreamError(f"{what}: {len(buf) - pos} trailing bytes")
    return frame_labels, segs


# ----------------------------------------------------------------------------------------------------
# cleaning map
# ----------------------------------------------------------------------------------------------------

CLEAN_IDENTITY = 0
CLEAN_MAP = 1


def encode_cleaning(to_clean: np.ndarray, removed_positions: np.ndarray, identity: bool) -> bytes:
    """``to_clean (N0,)`` (cleaned index or -1) and ``removed_positions (F, U, 3)`` (float64, exact).

    The map is coded as one symbol per input vertex: 0 "next cleaned index" (running max + 1),
    1 "removed" (-1), 2 "an earlier cleaned index" (a merged duplicate, then ``max - index`` follows).
    """
    if identity:
        return bytes([CLEAN_IDENTITY])
    t = np.asarray(to_clean, dtype=np.int64)
    runmax = np.concatenate([[-1], np.maximum.accumulate(t)[:-1]])
    sym = np.where(t == runmax + 1, 0, np.where(t < 0, 1, 2))
    if (sym == 2).any() and (t[sym == 2] > runmax[sym == 2]).any():
        raise ValueError("cleaning map skips a cleaned index")
    counts = np.bincount(sym, minlength=3)
    w = StreamWriter()
    w.categorical(sym, probabilities_from_counts(counts[None, :])[0])
    back = encode_uints(runmax[sym == 2] - t[sym == 2])
    rp = np.ascontiguousarray(removed_positions, dtype="<f8")
    pos_blob = zlib.compress(rp.tobytes(), 9)
    return (
        bytes([CLEAN_MAP])
        + write_uvarints(counts)
        + write_blob(w.finish())
        + write_blob(back)
        + write_uvarints([rp.shape[1]])
        + write_blob(pos_blob)
    )


def decode_cleaning(
    buf: bytes, n_original: int, n_vertices: int, n_frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """Returns ``to_clean (N0,) int64`` and ``removed_positions (F, U, 3) float64``."""
    what = "cleaning section"
    if not buf:
        raise BitstreamError(f"{what}: empty")
    if buf[0] == CLEAN_IDENTITY:
        if n_original != n_vertices:
            raise BitstreamError(f"{what}: identity map but {n_original} input vertices for {n_vertices}")
        return np.arange(n_original, dtype=np.int64), np.zeros((n_frames, 0, 3))
    if buf[0] != CLEAN_MAP:
        raise BitstreamError(f"{what}: unknown mode {buf[0]}")
    counts, pos = read_uvarints(buf, 3, 1, what=what)
    if counts.sum() != n_original or counts[0] != n_vertices:
        raise BitstreamError(f"{what}: map counts do not match the header")
    stream, pos = read_blob(buf, pos, what)
    sr = StreamReader(stream, what=what)
    sym = sr.categorical(n_original, probabilities_from_counts(counts[None, :])[0])
    sr.end()
    if np.bincount(sym, minlength=3).tolist() != counts.tolist():
        raise BitstreamError(f"{what}: corrupt map")
    back_blob, pos = read_blob(buf, pos, what)
    back = decode_uints(back_blob, int(counts[2]), what=what)
    after = np.cumsum(sym == 0) - 1
    before = np.concatenate([[-1], after[:-1]])
    t = np.where(sym == 0, before + 1, -1)
    t[sym == 2] = before[sym == 2] - back
    if (t[sym == 2] < 0).any():
        raise BitstreamError(f"{what}: merged vertex points before the first vertex")
    (U,), pos = read_uvarints(buf, 1, pos, what=what)
    if U != counts[1]:
        raise BitstreamError(f"{what}: {U} removed positions for {int(counts[1])} removed vertices")
    pos_blob, pos = read_blob(buf, pos, what)
    try:
        raw = zlib.decompressobj().decompress(pos_blob, n_frames * int(U) * 24 + 1)
    except zlib.error as exc:
        raise BitstreamError(f"{what}: corrupt positions ({exc})") from None
    if len(raw) != n_frames * int(U) * 24:
        raise BitstreamError(f"{what}: removed positions have the wrong size")
    rp = np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(n_frames, int(U), 3)
    return t, rp


# ----------------------------------------------------------------------------------------------------
# version 2: segmentations, bit-plane blocks, temporal bases, shape weights, shared shapes
# ----------------------------------------------------------------------------------------------------


def encode_segmentations(segment_labels: list[np.ndarray], faces: np.ndarray) -> bytes:
    """LABELS section of a version-2 file: ``varint G``, ``G`` segment counts, then every labelling
    along the mesh's spanning forest (as in version 1; the frame labels are the fragments')."""
    ks = [int(np.max(s)) + 1 for s in segment_labels]
    parent = spanning_parents(faces, segment_labels[0].shape[0])
    out = [write_uvarints([len(ks)]), write_uvarints(ks)]
    for s, k in zip(segment_labels, ks, strict=True):
        out.append(_encode_tree_labels(s, k, parent))
    return b"".join(out)


def segment_counts(
    buf: bytes, n_segmentations: int, n_vertices: int, max_segment: int | None = None
) -> tuple[np.ndarray, int]:
    """``(K (G,) int64, pos)``: the segment counts at the start of a version-2 LABELS section, checked
    against its bytes and the header before anything of size N is made.

    Each segmentation ``g`` then takes at least ``K_g + 2`` bytes (its change count, ``K_g`` label
    counts and its stream's length, varints of one byte or more), so the ``K_g`` are bounded by the
    section's bytes; every segmentation covers the N vertices with segments of at most ``max_segment``
    (the header's, which the encoder writes as the largest segment) and ``gft.MAX_DENSE_VERTICES``
    vertices, so ``N <= max_segment * min(K)``: N is bounded by the section's bytes too.
    """
    what = "labels section"
    (G,), pos = read_uvarints(buf, 1, 0, what=what)
    if G != n_segmentations:
        raise BitstreamError(f"{what}: {G} segmentations, header says {n_segmentations}")
    ks, pos = read_uvarints(buf, int(G), pos, what=what)
    if (ks < 1).any() or (ks > n_vertices).any():
        raise BitstreamError(f"{what}: implausible segment count")
    if int(ks.sum()) + 2 * int(G) > len(buf) - pos:
        raise BitstreamError(
            f"{what}: {int(ks.sum())} segments need more than the {len(buf) - pos} bytes that follow"
        )
    most = MAX_DENSE_VERTICES if max_segment is None else min(int(max_segment), MAX_DENSE_VERTICES)
    if n_vertices > most * int(ks.min()):
        raise BitstreamError(
            f"{what}: {int(ks.min())} segments cannot hold {n_vertices} vertices (at most {most} each)"
        )
    return ks, pos


def decode_segmentations(
    buf: bytes, n_segmentations: int, n_vertices: int, faces: np.ndarray, max_segment: int | None = None
) -> list:
    """The ``G`` segment labellings ``(N,) int64`` of a version-2 LABELS section (see
    :func:`segment_counts`); no segment is empty or (given ``max_segment``) larger than it."""
    what = "labels section"
    ks, pos = segment_counts(buf, n_segmentations, n_vertices, max_segment)
    parent = spanning_parents(faces, n_vertices)
    segs = []
    for g, k in enumerate(ks):
        s, pos = _decode_tree_labels(buf, pos, parent, int(k), f"{what} (segmentation {g})")
        sizes = np.bincount(s, minlength=int(k))
        if sizes.min() == 0:
            raise BitstreamError(f"{what} (segmentation {g}): a segment has no vertex")
        if max_segment is not None and sizes.max() > max_segment:
            raise BitstreamError(
                f"{what} (segmentation {g}): a segment of {int(sizes.max())} vertices, header says at "
                f"most {max_segment}"
            )
        segs.append(s)
    if pos != len(buf):
        raise BitstreamError(f"{what}: {len(buf) - pos} trailing bytes")
    return segs


def encode_planes_block(Q: np.ndarray, layout) -> tuple[int, bytes, bytes]:
    """Bit-plane code one block of quantized coefficients ``(rows, N, 3)``.

    Returns ``(P, index, chunks)``: ``index`` = ``varint C`` (contexts), ``varint`` length + zlib
    level table (``bitplane.pack_levels``), ``P`` varint chunk lengths (top plane first), one ``u32``
    CRC32 per non-empty chunk; ``chunks`` = the chunks back to back.
    """
    P, levels, chunks = bitplane.encode_planes([Q], [layout])
    flat = [row[0] for row in chunks]
    lev = bitplane.pack_levels(levels)
    crcs = [zlib.crc32(c) for c in flat if c]
    index = (
        write_uvarints([bitplane.N_CONTEXTS, len(lev)])
        + lev
        + write_uvarints([len(c) for c in flat])
        + struct.pack(f"<{len(crcs)}I", *crcs)
    )
    return P, index, b"".join(flat)


def read_planes_index(buf: bytes, pos: int, n_planes: int, what: str):
    """Inverse of the index of :func:`encode_planes_block`: ``(levels, lengths, crcs, pos)``."""
    (C, nlev), pos = read_uvarints(buf, 2, pos, what=what)
    if C != bitplane.N_CONTEXTS:
        raise BitstreamError(f"{what}: {C} contexts, this coder has {bitplane.N_CONTEXTS}")
    if pos + nlev > len(buf):
        raise BitstreamError(f"{what}: truncated level table")
    P = int(n_planes)
    try:
        raw = zlib.decompressobj().decompress(buf[pos : pos + nlev], P * C + 1)
    except zlib.error as exc:
        raise BitstreamError(f"{what}: corrupt level table ({exc})") from None
    if len(raw) != P * C:
        raise BitstreamError(f"{what}: level table of {len(raw)} bytes, expected {P * C}")
    levels = bitplane.unpack_levels(raw, P, int(C))
    bitplane.check_levels(levels)
    pos += int(nlev)
    lengths, pos = read_uvarints(buf, P, pos, what=what)
    n_crc = int((lengths > 0).sum())
    if pos + 4 * n_crc > len(buf):
        raise BitstreamError(f"{what}: truncated chunk CRCs")
    crcs = np.array(struct.unpack_from(f"<{n_crc}I", buf, pos), dtype=np.int64)
    return levels, lengths, crcs, pos + 4 * n_crc


def split_chunks(data: bytes, lengths: np.ndarray, crcs: np.ndarray, what: str) -> tuple[list, bool]:
    """Chunks of ``data`` (possibly cut short): the complete ones CRC-checked, ``None`` from the first
    incomplete one on. Returns ``(chunks, complete)``."""
    out: list = []
    pos, k = 0, 0
    complete = True
    for p, n in enumerate(int(x) for x in lengths):
        piece = data[pos : pos + n]
        if not complete or len(piece) < n:
            complete = False
            out.append(None)
            continue
        if n and zlib.crc32(piece) != int(crcs[k]):
            raise BitstreamError(f"CRC mismatch in {what} chunk (plane {len(lengths) - 1 - p})")
        out.append(piece)
        if n:
            k += 1
        pos += n
    return out, complete


def encode_temporal_block(q: np.ndarray, bits: np.ndarray, rows: int) -> bytes:
    """A KLT temporal basis as in version 1: ``varint k1``, ``varint rows``, ``k1`` varint bits,
    ``varint`` length + the columns' second differences along time (zigzag, ``encode_uints``)."""
    d2 = np.diff(np.diff(q.T, axis=1, prepend=0), axis=1, prepend=0)
    blob = encode_uints(zigzag(d2.ravel()))
    return write_uvarints([q.shape[1], rows]) + write_uvarints(bits) + write_blob(blob)


def read_temporal_block(buf: bytes, pos: int, T: int, max_bits: int, what: str):
    """Inverse of :func:`encode_temporal_block`: ``(rows, q (T, k1), bits (k1,), pos)``."""
    (k1, rows), pos = read_uvarints(buf, 2, pos, what=what)
    if not (1 <= rows <= T and k1 <= rows):
        raise BitstreamError(f"{what}: {k1} basis columns, {rows} rows of {T} frames")
    bits, pos = read_uvarints(buf, int(k1), pos, what=what)
    if (bits < 1).any() or (bits > max_bits).any():
        raise BitstreamError(f"{what}: bad basis precision")
    blob, pos = read_blob(buf, pos, what)
    d = unzigzag(decode_uints(blob, int(k1 * T), what=what)).reshape(int(k1), T)
    q = np.cumsum(np.cumsum(d, axis=1), axis=1).T
    if k1 and (np.abs(q) > (1 << int(bits.max()))).any():
        raise BitstreamError(f"{what}: basis entry out of range")
    return int(rows), q, bits, pos


#: Shape weights are sent as ``w * 2**e`` with ``|e| <= WEIGHT_MAX_EXPONENT``.
WEIGHT_MAX_EXPONENT = 60


def _weight_bands(r: int) -> np.ndarray:
    """Band of every weight column ``(r,)``: 0 for column 0, else its bit length (1, 2-3, 4-7, ...)."""
    j = np.arange(r)
    return np.where(j > 0, np.floor(np.log2(np.maximum(j, 1))).astype(np.int64) + 1, 0)


def _differences(W: np.ndarray, orders: np.ndarray) -> np.ndarray:
    """Per row of ``W (r, T)`` its differences of order ``orders[j]`` (0, 1, 2) along time, entries
    before the first taken as 0."""
    D = W.copy()
    for k in (1, 2):
        sel = orders >= k
        D[sel] = np.diff(D[sel], axis=1, prepend=0)
    return D


def encode_weights(w: np.ndarray, e: np.ndarray, coding: int = WEIGHTS_SECOND_DIFFERENCES) -> bytes:
    """Shape weights ``(T, r)`` integers and their column exponents ``(r,)``: ``r`` zigzag varints
    ``e``, then (``WEIGHTS_SECOND_DIFFERENCES``) ``varint`` length + second differences along time of
    every column (zigzag, ``encode_uints``), or (``WEIGHTS_BANDED``) ``ceil(r / 4)`` bytes of 2-bit
    predictor orders (column j in bits ``2 (j mod 4)`` of byte ``j // 4``: its order-0, 1 or 2
    differences along time), then per band of columns (``_weight_bands``: 0, 1, 2-3, 4-7, ...) a
    ``varint`` length + those differences of its columns, column after column (zigzag, ``encode_uints``).
    The banded coding gives columns of different magnitudes their own statistics and noisy columns no
    second differences (cow, 128 shapes: 14 % fewer weight bytes)."""
    if coding == WEIGHTS_ATOMS:
        return b""
    W = np.asarray(w, dtype=np.int64).T
    head = write_uvarints(zigzag(np.asarray(e, dtype=np.int64)))
    if coding == WEIGHTS_DCT:
        # the merge of the blocks of smallest size: each block's class table costs bytes, so small
        # fragments do better with fewer blocks (robot-arm, tuning set: 18 % fewer weight bytes)
        best = None
        for merge in WEIGHTS_DCT_MERGES:
            body = bytes([WEIGHTS_DCT_OFFSET, merge]) + b"".join(
                write_blob(encode_uints(zigzag(g))) for g in _dct_groups(W.T, merge)
            )
            if best is None or len(body) < len(best):
                best = body
        return head + best
    if coding == WEIGHTS_SECOND_DIFFERENCES:
        return head + write_blob(encode_uints(zigzag(_differences(W, np.full(W.shape[0], 2)).ravel())))
    r = W.shape[0]
    # the order of smallest estimated cost (about log2 of the zigzag value per entry)
    cost = np.stack([np.log2(1.0 + zigzag(_differences(W, np.full(r, o))).astype(np.float64)).sum(axis=1)
                     for o in (0, 1, 2)])
    orders = np.argmin(cost, axis=0).astype(np.int64)
    packed = np.zeros(-(-r // 4), dtype=np.int64)
    np.add.at(packed, np.arange(r) // 4, orders << (2 * (np.arange(r) % 4)))
    D = _differences(W, orders)
    bands = _weight_bands(r)
    out = head + packed.astype(np.uint8).tobytes()
    for b in range(int(bands.max()) + 1 if r else 0):
        out += write_blob(encode_uints(zigzag(D[bands == b].ravel())))
    return out


def read_weights(
    buf: bytes, pos: int, T: int, r: int, what: str, coding: int = WEIGHTS_SECOND_DIFFERENCES,
    first: int = 0, n_frames: int = 0,
) -> tuple[np.ndarray, int]:
    """Inverse of :func:`encode_weights`: the dequantized weights ``(T, r)`` float64 and ``pos``.
    ``WEIGHTS_DCT`` (version 4): ``r`` zigzag varints ``e`` (quarter octaves), the reconstruction
    offset byte, the merge byte ``m >= 1``, then one ``blob`` of integers per block of
    :func:`_dct_group_of` ``// m``. ``WEIGHTS_ATOMS``
    (version 4): nothing is read; the weights are :func:`atom_weights` of frames ``first ..
    first + T - 1`` of the file's ``n_frames``."""
    if coding == WEIGHTS_ATOMS:
        if not 0 <= first <= first + T <= n_frames or r > n_frames:
            raise BitstreamError(f"{what}: {r} DCT shapes for frames {first}..{first + T - 1} of {n_frames}")
        return atom_weights(first, T, n_frames, r), pos
    e, pos = read_uvarints(buf, r, pos, what=what)
    e = unzigzag(e)
    if (np.abs(e) > WEIGHT_MAX_EXPONENT * (WEIGHTS_DCT_EXPONENT_STEPS if coding == WEIGHTS_DCT else 1)).any():
        raise BitstreamError(f"{what}: shape weight exponent out of range")
    if coding == WEIGHTS_DCT:
        if pos >= len(buf):
            raise BitstreamError(f"{what}: truncated shape weights")
        if pos + 2 > len(buf):
            raise BitstreamError(f"{what}: truncated shape weights")
        offset, merge = buf[pos], buf[pos + 1]
        pos += 2
        if merge == 0:
            raise BitstreamError(f"{what}: shape weight blocks merged by 0")
        q = np.zeros((T, r), dtype=np.int64)
        groups = _dct_group_of(T, r) // merge
        for g in range(int(groups.max()) + 1 if q.size else 0):
            blob, pos = read_blob(buf, pos, what)
            sel = groups == g
            q[sel] = unzigzag(decode_uints(blob, int(sel.sum()), what=what))
        if (np.abs(q) > (1 << 52)).any():
            raise BitstreamError(f"{what}: shape weight out of range")
        return dct_weights_value(q, e, offset), pos
    if coding == WEIGHTS_SECOND_DIFFERENCES:
        blob, pos = read_blob(buf, pos, what)
        d = unzigzag(decode_uints(blob, int(r * T), what=what)).reshape(r, T)
        orders = np.full(r, 2)
    else:
        n = -(-r // 4)
        if pos + n > len(buf):
            raise BitstreamError(f"{what}: truncated shape weight orders")
        packed = np.frombuffer(buf, dtype=np.uint8, count=n, offset=pos).astype(np.int64)
        pos += n
        orders = (packed[np.arange(r) // 4] >> (2 * (np.arange(r) % 4))) & 3
        if (orders > 2).any():
            raise BitstreamError(f"{what}: shape weight predictor order 3")
        bands = _weight_bands(r)
        d = np.zeros((r, T), dtype=np.int64)
        for b in range(int(bands.max()) + 1 if r else 0):
            blob, pos = read_blob(buf, pos, what)
            sel = bands == b
            d[sel] = unzigzag(decode_uints(blob, int(sel.sum()) * T, what=what)).reshape(-1, T)
    for k in (2, 1):  # undo the differences, highest order first
        sel = orders >= k
        d[sel] = np.cumsum(d[sel], axis=1)
    w = d.T
    if (np.abs(w) > (1 << 52)).any():
        raise BitstreamError(f"{what}: shape weight out of range")
    return weights_value(w, e), pos


def weights_value(w: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``w * 2**e`` per column, float64 (shared by both sides)."""
    return np.asarray(w, dtype=np.float64) * np.exp2(np.asarray(e, dtype=np.float64))[None, :]


#: WEIGHTS_DCT: a column's step is ``2**(e / WEIGHTS_DCT_EXPONENT_STEPS)`` (quarter octaves).
WEIGHTS_DCT_EXPONENT_STEPS = 4
#: WEIGHTS_DCT: the reconstruction point the encoder writes (the byte after the exponents, ``o``): a
#: magnitude ``m >= 1`` is rebuilt as ``(m + o / 256 - 1/2) * step``; 179 puts it 0.2 step above ``m``,
#: near the centroid of the quantizer's interval ``[m - r, m + 1 - r)`` (``r`` the encoder's
#: ``fragment_coder.WEIGHTS_DCT_ROUNDING``, 0.25) for the Laplacian-like coefficients.
WEIGHTS_DCT_OFFSET = 179


def atom_weights(first: int, T: int, n_frames: int, r: int) -> np.ndarray:
    """The weights ``(T, r)`` of ``WEIGHTS_ATOMS`` (shared by both sides): ``sqrt(F)`` times the
    orthonormal DCT-II atoms of length ``F = n_frames`` at frames ``first .. first + T - 1``:
    ``w[t, 0] = 1``, ``w[t, k] = sqrt(2) cos(pi (2 (first + t) + 1) k / (2 F))`` (RMS 1 over the file,
    as the principal shapes' weights)."""
    t = np.arange(first, first + T, dtype=np.float64)[:, None]
    k = np.arange(r, dtype=np.float64)[None, :]
    w = np.sqrt(2.0) * np.cos(np.pi * (2.0 * t + 1.0) * k / (2.0 * n_frames))
    w[:, :1] = 1.0
    return w


#: WEIGHTS_DCT: the block merges the encoder tries (the byte after the offset: block ``g // merge``).
WEIGHTS_DCT_MERGES = (1, 2, 3, 255)


def _dct_group_of(T: int, r: int) -> np.ndarray:
    """Integer block of every DCT weight ``(T, r)``: rank band of the column (``_weight_bands``: 0, 1,
    2-3, 4-7, ...) plus frequency band of the row (the same bands of the frequency index)."""
    return _weight_bands(T)[:, None] + _weight_bands(r)[None, :]


def _dct_groups(q: np.ndarray, merge: int = 1) -> list:
    """The DCT weight integers ``q (T, r)`` split into their blocks (:func:`_dct_group_of` ``// merge``),
    each in C order of (frequency, column)."""
    groups = _dct_group_of(*q.shape) // merge
    return [q[groups == g] for g in range(int(groups.max()) + 1 if q.size else 0)]


def dct_weights_value(q: np.ndarray, e: np.ndarray, offset: int = WEIGHTS_DCT_OFFSET) -> np.ndarray:
    """Weights ``(T, r)`` float64 of WEIGHTS_DCT integers ``q (T, r)`` (DCT-II coefficients along time)
    with column exponents ``e (r,)`` and reconstruction ``offset`` (shared by both sides: the inverse
    orthonormal DCT, one thread)."""
    q = np.asarray(q, dtype=np.int64)
    step = np.exp2(np.asarray(e, dtype=np.float64) / WEIGHTS_DCT_EXPONENT_STEPS)[None, :]
    mag = np.abs(q).astype(np.float64)
    Y = np.where(q != 0, np.sign(q) * (mag + (offset / 256.0 - 0.5)), 0.0) * step
    if Y.shape[0] == 0 or Y.shape[1] == 0:
        return Y
    return scipy.fft.idct(Y, type=2, norm="ortho", axis=0, workers=1)
