"""The decoder: file -> header, side information -> bases rebuilt from faces + labels -> frames.

Version 2 (fragments, ``docs/bitstream.md``): the shared sections are read first; the fragment table
(located by the trailer) gives every fragment's frame range, offset, length and CRC32, so
:func:`decode_file` reads from disk only the shared part and the fragments overlapping the frames
asked for, and :func:`iter_decode` yields the frames fragment by fragment. A corrupt fragment fails
only its own frames (``BitstreamError`` naming the fragment). A file cut short (no valid trailer) is
read by walking the fragment records: complete fragments decode, the one cut decodes from its complete
chunks, the frames after it are missing.

``max_bytes=N`` (progressive decoding): version 1 decodes ``data[:N]`` exactly as if the file had been
cut there. Version 2 keeps all side information ``S`` (shared sections, every fragment's head, weights,
temporal basis and index, the table) and decodes every fragment from the same fraction
``phi = (N - S) / (sum of the fragments' chunk bytes)`` of its coefficient chunks (plane-major, so a
prefix of them holds whole top planes): a budget gives the same coarser quality everywhere, whichever
frames are decoded; ``bytes_used`` reports ``S + sum floor(phi * chunks_k)``.

Version 1 (one temporal block, still read): a file cut inside the COEFFICIENTS section decodes
progressively; a cut anywhere before it raises ``BitstreamError``.
"""

from __future__ import annotations

import contextlib
import functools
import os
import struct
import warnings
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.fft

from .. import gft
from ..errors import BitstreamError, DamagedFileWarning, ParameterError
from ..sequence import Animation, Cleaning, Labels
from ..validation import frame_indices
from . import attributes, bitplane
from .bitstream import (
    FLAG_FRAME_CORRECTIONS,
    FLAG_MIN_VERSION,
    FLAG_MOTION,
    FLAG_SHAPES_COTANGENT,
    FLAG_SHAPES_EDGE_LENGTH,
    FRAGMENT_HEAD_SIZE,
    GEOMETRY_EDGE_LENGTH,
    MAX_KLT_FRAMES,
    SECTION_ATTRIBUTES,
    SECTION_CLEANING,
    SECTION_COEFFICIENTS,
    SECTION_CONNECTIVITY,
    SECTION_FRAGMENTS,
    SECTION_HEADER,
    SECTION_INDEX,
    SECTION_LABELS,
    SECTION_MOTION,
    SECTION_NAMES,
    SECTION_SHAPES,
    SECTION_TEMPORAL,
    TABLE_ENTRY_SIZE,
    TEMPORAL_DCT,
    TEMPORAL_KLT,
    TRAILER_SIZE,
    VERSION_1,
    VERSION_3,
    VERSION_4,
    VERSION_5,
    VERSION_6,
    WEIGHTS_MIN_VERSION,
    ByteSource,
    FragmentEntry,
    FragmentHead,
    Header,
    check_fragment_side,
    read_container,
    read_prefix,
    unpack_fragment_head,
    unpack_header,
    unpack_sequence_header,
    unpack_table,
    unpack_trailer,
)
from .compensation import apply_motion, decode_motion_section, read_tail
from .connectivity import (
    FLAG_ORDER_KEPT,
    MODE_TRAVERSAL,
    MODES,
    MODES_V2,
    connectivity_parts,
    decode_faces,
)
from .correction import apply_corrections, read_corrections
from .entropy import decode_uints, read_blob, read_uvarints, stream_sentinels, unzigzag
from .quantize import dequantize, dequantize_sparse
from .records import (
    decode_cleaning,
    decode_labels,
    decode_names,
    decode_segmentations,
    read_planes_index,
    read_temporal_block,
    read_weights,
    segment_counts,
    split_chunks,
)
from .shared import CodecCache, SharedState, dequantized_shapes, segmentation_bases
from .transform import (
    GEOMETRY_BLOCK,
    KLT_MAX_BITS,
    check_segments,
    derive_clean_faces,
    geometry_positions,
    inverse_cluster,
    inverse_spatial,
    layout_of,
    temporal_basis,
)


@dataclass(frozen=True)
class Decoded:
    """What :func:`decode_bytes` / :func:`decode_file` return.

    Attributes
    ----------
    animation : Animation
        Decoded cleaned frames ``(F', N, 3)`` (the selected frames only), faces, names, cleaning
        record (``removed_positions`` of the selected frames): write it back in input order with
        ``sequence.restore_input_order``. ``None`` when a ``sink`` took the frames (:func:`decode_file`).
    analysis : Labels
        ``frame_labels (F,)`` and ``segment_labels`` (per cluster / segmentation) of the whole file.
    header : Header (version 1) or SequenceHeader (version 2)
    frames : (F',) int64 array
        Indices of the decoded frames in the file.
    planes_decoded : list of int
        Per cluster (version 1) or fragment (version 2), how many bit-planes were decoded (``None``
        for those not decoded).
    bytes_used : int
        Bytes of the file the decoded data came from (version 1: the prefix given; version 2: see the
        module docstring).
    complete : bool
        True when every chunk of every decoded cluster / fragment was present.
    version : int
        Format version of the file.
    fragments : tuple of dict
        Version 2: every fragment of the file (``index``, ``frames`` [start, stop), ``offset``,
        ``bytes``); empty for version 1.
    attributes : bytes or None
        Version 2: the ATTRIBUTES section's payload (``codec/attributes.py`` decodes it), if any.
    bytes_read : int
        Bytes read from the file or buffer to decode (the shared part and the fragments needed).
    damage : tuple of str
        What was wrong with the file and what was decoded instead, one line each (the
        ``DamagedFileWarning`` messages: cut short, bytes after its end, a damaged fragment table);
        empty for an intact file.
    """

    animation: Animation
    analysis: Labels
    header: object
    frames: np.ndarray
    planes_decoded: list
    bytes_used: int
    complete: bool
    version: int = 2
    fragments: tuple = ()
    attributes: bytes | None = None
    bytes_read: int = 0
    damage: tuple = ()

    @property
    def n_planes(self) -> int:
        """Most bit-planes of the file (version 1: the header's; version 2: of the decoded fragments)."""
        if isinstance(self.header, Header):
            return self.header.n_planes
        return max((f["planes"] for f in self.fragments if "planes" in f), default=0)


def _read_index(buf: bytes, h: Header) -> tuple[np.ndarray, np.ndarray, list[int]]:
    what = "index section"
    (P, S, C, nlev), pos = read_uvarints(buf, 4, 0, what=what)
    if P != h.n_planes or S != h.n_clusters:
        raise BitstreamError(f"{what}: {P} planes x {S} clusters, header says {h.n_planes} x {h.n_clusters}")
    if C != bitplane.N_CONTEXTS:
        raise BitstreamError(f"{what}: {C} contexts, this coder has {bitplane.N_CONTEXTS}")
    if pos + nlev > len(buf):
        raise BitstreamError(f"{what}: truncated level table")
    try:
        raw = zlib.decompressobj().decompress(buf[pos : pos + nlev], P * C + 1)
    except zlib.error as exc:
        raise BitstreamError(f"{what}: corrupt level table ({exc})") from None
    if len(raw) != P * C:
        raise BitstreamError(f"{what}: level table of {len(raw)} bytes, expected {P * C}")
    levels = bitplane.unpack_levels(raw, P, C)
    bitplane.check_levels(levels)
    pos += nlev
    lengths, pos = read_uvarints(buf, P * S, pos, what=what)
    lengths = lengths.reshape(P, S)
    n_crc = int((lengths > 0).sum())
    if len(buf) - pos != 4 * n_crc:
        raise BitstreamError(f"{what}: {len(buf) - pos} bytes of chunk CRCs, expected {4 * n_crc}")
    crcs = list(struct.unpack(f"<{n_crc}I", buf[pos:]))
    return levels, lengths, crcs


def _read_temporal(buf: bytes, h: Header, T: np.ndarray) -> tuple[list[int], list]:
    """Per cluster: number of coded temporal rows, and the KLT basis ``(T_c, k)`` (or None)."""
    what = "temporal section"
    if h.temporal != TEMPORAL_KLT:
        if buf:
            raise BitstreamError(f"{what}: {len(buf)} bytes, expected none for this transform")
        return [int(t) for t in T], [None] * len(T)
    rows, bases = [], []
    pos = 0
    if T.size and int(T.max()) > MAX_KLT_FRAMES:
        raise BitstreamError(f"{what}: a KLT cluster of {int(T.max())} frames (at most {MAX_KLT_FRAMES})")
    for c, Tc in enumerate(T):
        (k1, nrows), pos = read_uvarints(buf, 2, pos, what=what)
        if not (1 <= nrows <= Tc and k1 <= nrows):
            raise BitstreamError(f"{what}: cluster {c}: {k1} columns, {nrows} rows of {int(Tc)} frames")
        bits, pos = read_uvarints(buf, int(k1), pos, what=what)
        if (bits < 1).any() or (bits > KLT_MAX_BITS).any():
            raise BitstreamError(f"{what}: cluster {c}: bad basis precision")
        (n,), pos = read_uvarints(buf, 1, pos, what=what)
        if pos + n > len(buf):
            raise BitstreamError(f"{what}: truncated")
        d = unzigzag(decode_uints(buf[pos : pos + n], int(k1 * Tc), what=what)).reshape(int(k1), int(Tc))
        q = np.cumsum(np.cumsum(d, axis=1), axis=1).T
        pos += n
        if k1 and (np.abs(q) > (1 << int(bits.max()))).any():
            raise BitstreamError(f"{what}: cluster {c}: basis entry out of range")
        rows.append(int(nrows))
        bases.append(temporal_basis(q, bits, int(Tc), int(nrows)))
    if pos != len(buf):
        raise BitstreamError(f"{what}: {len(buf) - pos} trailing bytes")
    return rows, bases


def _decode_v1(data: bytes, cache: CodecCache, **kw) -> Decoded:
    """:func:`_decode_v1_streams` with the entropy-coded streams of version 1 (no sentinels)."""
    with stream_sentinels(False):
        return _decode_v1_streams(data, cache, **kw)


def _decode_v1_streams(
    data: bytes, cache: CodecCache, *, max_bytes: int | None = None, frames=None, name: str | None = None
) -> Decoded:
    """Decode a version-1 file (one temporal block; see ``docs/bitstream.md`` section 11). A file cut
    inside its coefficients decodes the clusters that hold a whole top bit-plane (all frames asked
    for: their frames; a frame of another cluster asked for: ``BitstreamError``) and says so in one
    ``DamagedFileWarning``; a budget (``max_bytes``) stays quiet."""
    size = len(data)
    if max_bytes is not None:
        data = data[: int(max_bytes)]
    sections = read_container(data)
    h = unpack_header(sections[SECTION_HEADER].data)
    check_values(h.n_frames, h.n_original, size, "header section")
    names, original_faces, to_clean, removed, faces = _names_faces_cleaning(sections, h)
    frame_labels, seg_labels = decode_labels(
        sections[SECTION_LABELS].data, h.n_frames, h.n_vertices, h.n_clusters, faces
    )
    check_segments(seg_labels)
    levels, lengths, crcs = _read_index(sections[SECTION_INDEX].data, h)
    prefix = f"{name}: " if name else ""
    coefficients = sections[SECTION_COEFFICIENTS]
    cut = coefficients.truncated
    sel = _v1_selection(h, frame_labels, lengths, len(coefficients.data), len(data), frames=frames,
                        cut=cut, budget=max_bytes is not None, prefix=prefix)
    clusters = sorted({int(c) for c in frame_labels[sel]})
    bases = [segmentation_bases(faces, lab, cache.bases) for lab in seg_labels]
    T = np.bincount(frame_labels, minlength=h.n_clusters)
    rows, tbases = _read_temporal(sections[SECTION_TEMPORAL].data, h, T)
    layouts = [layout_of(bases[c], rows[c]) for c in range(h.n_clusters)]
    chunks, complete = _v1_chunks(h, coefficients.data, lengths, crcs, clusters, cut=cut)
    Qs, low = bitplane.decode_planes(layouts, h.n_planes, levels, chunks, clusters)
    out = np.zeros((sel.size, h.n_vertices, 3), dtype=np.float64)
    where = {int(f): i for i, f in enumerate(sel)}
    planes = [None] * h.n_clusters
    for c in clusters:
        J = np.flatnonzero(frame_labels == c)
        C = dequantize(Qs[c], h.step, h.rounding, h.bias, low[c])
        X = inverse_cluster(C, bases[c], h.temporal, h.n_vertices, tbases[c])
        take = [i for i, f in enumerate(J) if int(f) in where]
        out[[where[int(J[i])] for i in take]] = X[take]
        planes[c] = h.n_planes - low[c]
    if not np.isfinite(out).all():
        raise BitstreamError(
            f"decoded coordinates are not finite (quantization step {h.step:g}; corrupt or forged file)"
        )
    damage = ()
    if cut and max_bytes is None:
        expected = coefficients.offset + coefficients.length
        done = ", ".join(f"cluster {c} from {planes[c]}" for c in clusters)
        damage = (
            f"{prefix}file truncated: {len(data)} of {expected} bytes present; its complete bytes give "
            f"frames {_ranges(sel)} of {h.n_frames} ({done} of {h.n_planes} bit-planes)"
            + (f"; frames {_ranges(np.setdiff1d(np.arange(h.n_frames), sel))} are missing"
               if sel.size < h.n_frames else ""),
        )
        complete = False
        warnings.warn(damage[0], DamagedFileWarning, stacklevel=5)
    cleaning = Cleaning(
        n_original=h.n_original,
        to_clean=to_clean,
        original_faces=original_faces,
        removed_positions=np.ascontiguousarray(removed[sel]),
        counts={},
    )
    anim = Animation(out, faces, tuple(names[i] for i in sel), cleaning)
    return Decoded(
        animation=anim,
        analysis=Labels(frame_labels, seg_labels),
        header=h,
        frames=sel,
        planes_decoded=planes,
        bytes_used=len(data),
        complete=complete,
        version=VERSION_1,
        damage=damage,
    )


def _v1_selection(
    h, frame_labels: np.ndarray, lengths: np.ndarray, n_coefficients: int, n_data: int, *, frames, cut: bool,
    budget: bool, prefix: str,
) -> np.ndarray:
    """The frames ``(k,) int64`` a version-1 file decodes: those asked for (default all; a cut file
    without a budget: every frame of a cluster holding a whole top bit-plane). A frame asked for whose
    cluster has no whole top bit-plane in the ``n_coefficients`` bytes present raises
    ``ParameterError`` under a budget (``max_bytes``), ``BitstreamError`` in a cut file."""
    # clusters without a whole top bit-plane: their frames are unknown (never zeros)
    top = np.cumsum(lengths.ravel())[: h.n_clusters] if h.n_planes else np.zeros(h.n_clusters, np.int64)
    empty = np.flatnonzero(top > n_coefficients)
    present = np.flatnonzero(~np.isin(frame_labels, empty))
    if frames is None and cut and not budget:
        if present.size == 0:
            raise BitstreamError(
                f"file truncated in section coefficients ({n_data} bytes present): no cluster holds a "
                "whole bit-plane, no frame can be decoded"
            )
        sel = present
    else:
        sel = frame_indices(frames, h.n_frames)
    lost = np.flatnonzero(np.isin(frame_labels[sel], empty))
    if lost.size:
        c, f = int(frame_labels[sel[lost[0]]]), int(sel[lost[0]])
        if budget:
            raise ParameterError(
                f"{prefix}a prefix of {n_data} bytes holds no whole bit-plane of temporal cluster {c} "
                f"(frame {f}); ask for at least {int(top[c])} bytes more than the side information"
            )
        raise BitstreamError(
            f"file truncated in section coefficients ({n_data} bytes present): frame {f} "
            f"(temporal cluster {c}) is missing; frames {_ranges(present)} can be decoded"
        )
    return sel


def _v1_chunks(
    h, coeff: bytes, lengths: np.ndarray, crcs: np.ndarray, clusters: list[int], *, cut: bool
) -> tuple[list[list[bytes | None]], bool]:
    """A version-1 file's coefficient chunks (per plane, top first, per cluster; ``None``: cut off),
    each checked against its CRC, and whether every chunk of ``clusters`` is present."""
    chunks: list[list[bytes | None]] = []
    pos, k = 0, 0
    complete = True
    for row in range(h.n_planes):
        rowc = []
        for c in range(h.n_clusters):
            n = int(lengths[row, c])
            piece = coeff[pos : pos + n]
            if len(piece) < n:
                rowc.append(None)
                if c in clusters:
                    complete = False
            else:
                if n and zlib.crc32(piece) != crcs[k]:
                    raise BitstreamError(
                        f"CRC mismatch in coefficient chunk (plane {h.n_planes - 1 - row}, cluster {c})"
                    )
                rowc.append(piece)
            if n:
                k += 1
            pos += n
        chunks.append(rowc)
    if not cut and pos != len(coeff):
        raise BitstreamError(f"coefficients section: {len(coeff)} bytes, the index describes {pos}")
    return chunks, complete


def _ranges(frames: np.ndarray) -> str:
    """``"0..3, 8..11"``: sorted frame indices as runs."""
    f = np.asarray(frames, dtype=np.int64)
    if f.size == 0:
        return "none"
    breaks = np.flatnonzero(np.diff(f) != 1)
    starts, stops = np.r_[f[0], f[breaks + 1]], np.r_[f[breaks], f[-1]]
    return ", ".join(f"{a}..{b}" if a != b else f"{a}" for a, b in zip(starts, stops, strict=True))


def _decode_cleaning_section(cbuf: bytes, h: Header, original_faces: np.ndarray, modes=MODES_V2,
                             contexts: bool = False):
    # varint length + cleaning record, then a flag byte (1: explicit cleaned faces follow)
    (n,), pos = read_uvarints(cbuf, 1, 0, what="cleaning section")
    if pos + n > len(cbuf):
        raise BitstreamError("cleaning section: truncated record")
    to_clean, removed = decode_cleaning(cbuf[pos : pos + n], h.n_original, h.n_vertices, h.n_frames)
    rest = cbuf[pos + n :]
    if not rest:
        raise BitstreamError("cleaning section: missing faces flag")
    if rest[0] == 0:
        if len(rest) != 1:
            raise BitstreamError("cleaning section: trailing bytes")
        faces = derive_clean_faces(original_faces, to_clean)
    elif rest[0] == 1:
        faces = decode_faces(rest[1:], h.n_faces, h.n_vertices, modes=modes, contexts=contexts)
    else:
        raise BitstreamError(f"cleaning section: unknown faces flag {rest[0]}")
    if faces.shape[0] != h.n_faces:
        raise BitstreamError(f"cleaning section: {faces.shape[0]} cleaned faces, header says {h.n_faces}")
    if faces.size and faces.max() >= h.n_vertices:
        raise BitstreamError("cleaning section: cleaned face index out of range")
    return to_clean, removed, faces


# ---------------------------------------------------------------------------------------------------
# version 2: shared part, fragment table, fragments
# ---------------------------------------------------------------------------------------------------


def _what(k: int, first: int, n: int) -> str:
    return f"fragment {k} (frames {first}..{first + n - 1})"


def decode_fragment(
    state: SharedState, record: bytes, what: str, head: FragmentHead | None = None, frames=None,
    corrections: bytes | None = None, base=None,
):
    """Frames of one fragment record (possibly cut short inside its chunks).

    ``frames``: indices inside the fragment to rebuild (default all): every chunk is still decoded,
    but only those frames go through the inverse transforms. After the chunks a version-5 record ends
    with the blocks its file's header flags announce, in this order: the motion block (``state.motion``,
    ``FLAG_MOTION``: checked where the record holds it; the decoded frames then go through
    ``compensation.apply_motion``) and the per-frame corrections (``state.corrections``,
    ``FLAG_FRAME_CORRECTIONS``), applied to the frames when the record holds the block whole; a record
    cut short before its end decodes without them (``complete`` is then False); ``corrections``: that
    block read apart (a byte budget cutting the chunks keeps it). ``base``: :func:`decode_base` of a
    record with the same bytes up to the end of its chunks, all frames (the encoder decodes a record
    before and after its corrections block is added: the chunks are decoded once).

    Returns
    -------
    X : (T, N, 3) float64 array (or ``(len(frames), N, 3)``)
    head : FragmentHead
    planes : int
        Bit-planes decoded.
    complete : bool
    """
    if base is not None and frames is None:
        X, h, planes, complete = base
        X = X.copy()
    else:
        h = head if head is not None else unpack_fragment_head(record, what)
        X, h, planes, complete = _decode_base(state, record, what, h, frames)
    pos = h.length  # the record's chunks end here; its version-5 blocks follow
    if state.motion is not None and len(record) > pos:  # a record cut inside its chunks has no motion block
        pos = read_tail(record, pos, what)
    if state.corrections:
        X, complete = _corrected(state, record, what, h, frames, X, complete, corrections, pos)
    if state.motion is not None:
        local = np.arange(h.n_frames) if frames is None else np.asarray(frames, dtype=np.int64)
        X = apply_motion(X, state.motion, h.first_frame + local)
    return X, h, planes, complete


def _corrected(state: SharedState, record: bytes, what: str, h: FragmentHead, frames, X, complete: bool,
               corrections: bytes | None, pos: int):
    """``(X, complete)`` with the record's per-frame corrections (its block at ``pos``, or
    ``corrections`` read apart) applied; without them where the record is cut before or inside it."""
    if corrections is None:
        tail = record[pos:]
        if not complete or not tail:
            return X, False
        try:
            corrections, end = read_blob(tail, 0, f"{what}: frame corrections")
        except BitstreamError:
            return X, False  # cut inside the block: the frames without their corrections
        if end != len(tail):
            raise BitstreamError(f"{what}: {len(tail) - end} trailing bytes after the frame corrections")
    found = read_corrections(corrections, h.n_frames, state.bases_of(h.segmentation), what)
    return apply_corrections(X, found, state.bases_of(h.segmentation), h.rounding, h.bias, frames), complete


def correction_block(record: bytes, h: FragmentHead, what: str, motion: bool = False) -> bytes:
    """The per-frame corrections block of a whole record (format version 5, ``FLAG_FRAME_CORRECTIONS``;
    ``motion``: the file's records hold a motion block before it, ``FLAG_MOTION``)."""
    pos = read_tail(record, h.length, what) if motion else h.length
    tail = record[pos:]
    block, end = read_blob(tail, 0, f"{what}: frame corrections")
    if end != len(tail):
        raise BitstreamError(f"{what}: {len(tail) - end} trailing bytes after the frame corrections")
    return block


def decode_base(state: SharedState, record: bytes, what: str) -> tuple:
    """``(X, head, planes, complete)`` of a whole record's chunks (every frame), before its version-5
    blocks: what :func:`decode_fragment` takes as ``base``."""
    return _decode_base(state, record, what, unpack_fragment_head(record, what), None)


def _decode_base(state: SharedState, record: bytes, what: str, h: FragmentHead, frames):
    """:func:`decode_fragment` without the version-5 blocks (the motion model, the corrections)."""
    check_fragment_side(record, h, what)
    if h.segmentation >= len(state.segment_labels):
        raise BitstreamError(f"{what}: segmentation {h.segmentation} of {len(state.segment_labels)}")
    n_sh = 0 if state.shapes is None else state.shapes.shape[0]
    if h.n_shapes > n_sh or (h.n_shapes and h.segmentation != 0):
        raise BitstreamError(f"{what}: uses {h.n_shapes} shapes, the file has {n_sh}")
    side = record[FRAGMENT_HEAD_SIZE : FRAGMENT_HEAD_SIZE + h.side_length]
    T, N = h.n_frames, state.n_vertices
    A, klt, geometry, (levels, lengths, crcs) = read_fragment_side(side, h, what, state.n_frames)
    tbasis = None
    rows = T
    if klt is not None:
        rows, q, bits = klt
        tbasis = state.cache.temporal_basis(q, bits, T, rows)
    if int(lengths.sum()) != h.coeff_length:
        raise BitstreamError(f"{what}: chunks of {int(lengths.sum())} bytes, head says {h.coeff_length}")
    chunks, complete = split_chunks(record[FRAGMENT_HEAD_SIZE + h.side_length :], lengths, crcs, what)
    bases = state.bases_of(h.segmentation)
    if h.n_planes == 0 and h.temporal != TEMPORAL_DCT and geometry is None:
        C, low = _shapes_only(state, A, h, T, N), [h.n_planes]
    else:
        layout = layout_of(bases, rows)
        Qs, low = bitplane.decode_planes([layout], h.n_planes, levels, [[c] for c in chunks])
        if geometry is not None:
            X = _geometric_rows(state, Qs[0], low[0], h, geometry, bases, tbasis)
            if frames is not None:
                X = X[np.asarray(frames, dtype=np.int64)]
            return X, h, h.n_planes - low[0], complete
        C = dequantize(Qs[0], h.step, h.rounding, h.bias, low[0])
        # the products along time run on every frame (a one-row product would take another BLAS path
        # and round differently); only the selected frames go through the inverse GFT (exact per column)
        if h.temporal == TEMPORAL_KLT:
            C = (tbasis @ C.reshape(rows, -1)).reshape(T, N, 3)
        elif h.temporal == TEMPORAL_DCT:
            C = scipy.fft.idct(C, type=2, norm="ortho", axis=0, workers=1)
        if A is not None:
            C = C + (A @ state.shapes[: h.n_shapes].reshape(h.n_shapes, -1)).reshape(T, N, 3)
    if frames is not None:
        C = C[np.asarray(frames, dtype=np.int64)]
    return inverse_spatial(C, bases, N), h, h.n_planes - low[0], complete


def read_fragment_side(side: bytes, h: FragmentHead, what: str, n_file_frames: int) -> tuple:
    """A fragment's side information, in its order: ``(weights (T, r) or None, (rows, q, bits) of the
    KLT block or None, the edge-length geometry block or None, (levels, lengths, crcs) of its planes
    index)``, checked (to its last byte). What the decoder and ``V2File``'s budget both read."""
    T = h.n_frames
    pos = 0
    A = klt = geometry = None
    if h.n_shapes:
        A, pos = read_weights(side, pos, T, h.n_shapes, what, h.weights, h.first_frame, n_file_frames)
    if h.temporal == TEMPORAL_KLT:
        *klt, pos = read_temporal_block(side, pos, T, KLT_MAX_BITS, what)
    if h.geometry == GEOMETRY_EDGE_LENGTH:
        if h.n_shapes or pos + GEOMETRY_BLOCK.size > len(side):
            raise BitstreamError(f"{what}: edge-length bases with shapes, or a truncated geometry block")
        geometry = GEOMETRY_BLOCK.unpack_from(side, pos)
        pos += GEOMETRY_BLOCK.size
        if not (0 < geometry[0] < float("inf")) or geometry[1] >= max(h.n_planes, 1):
            raise BitstreamError(f"{what}: implausible geometry block {geometry}")
    levels, lengths, crcs, pos = read_planes_index(side, pos, h.n_planes, what)
    if pos != len(side):
        raise BitstreamError(f"{what}: {len(side) - pos} trailing bytes of side information")
    return A, (None if klt is None else tuple(klt)), geometry, (levels, lengths, crcs)


def _shapes_only(state: SharedState, A: np.ndarray | None, h: FragmentHead, T: int, N: int) -> np.ndarray:
    """The GFT coefficients ``(T, N, 3)`` of a fragment with no coefficient planes, without the products
    of zeros: every quantized value is 0, ``dequantize`` gives +0.0 and the KLT's product of +0.0 is +0.0,
    so the general path's ``C + A @ S`` is ``A @ S + 0.0`` bit for bit (-0.0 becomes +0.0 there too)."""
    if A is None:
        return np.zeros((T, N, 3))
    C = (A @ state.shapes[: h.n_shapes].reshape(h.n_shapes, -1)).reshape(T, N, 3)
    C += 0.0
    return C


def _geometric_rows(state: SharedState, Q: np.ndarray, low: int, h: FragmentHead, geometry, bases, tbasis):
    """Frames ``(T, N, 3)`` of a ``GEOMETRY_EDGE_LENGTH`` fragment from its decoded integers ``Q (rows,
    N, 3)`` (known down to plane ``low``): row 0 at its own step through the combinatorial bases, rows
    1.. through the edge-length bases of row 0 known down to ``geometry[1]``, then along time. A prefix
    cut above that plane (progressive decoding) cannot rebuild the encoder's bases: it uses those of row
    0 as far as decoded, an approximation (the sample creature, 16,457 bytes cut to 50 %: KG 5.0 %
    against 9.2 % with row 0 alone)."""
    step0, low_plane = geometry
    N = state.n_vertices
    V = np.zeros(Q.shape)
    V[:1] = inverse_spatial(dequantize(Q[:1], step0, h.rounding, h.bias, low), bases, N)
    if Q.shape[0] > 1:  # cut above the plane: the bases of row 0 as decoded (close to the encoder's)
        positions = geometry_positions(Q[0], step0, h.rounding, h.bias, max(low_plane, low), bases, N)
        gbases = state.cache.geometric_bases(state.faces, bases, positions)
        V[1:] = inverse_spatial(dequantize(Q[1:], h.step, h.rounding, h.bias, low), gbases, N)
    rows = Q.shape[0]
    if h.temporal == TEMPORAL_KLT:
        with gft.single_thread():
            return (tbasis @ V.reshape(rows, -1)).reshape(h.n_frames, N, 3)
    if h.temporal == TEMPORAL_DCT:
        return scipy.fft.idct(V, type=2, norm="ortho", axis=0, workers=1)
    return V


def read_shapes(
    buf: bytes, n_shapes: int, bases: list, what: str = "shapes section", *, edge_length=None
) -> np.ndarray:
    """The SHAPES section: ``(r, N, 3)`` dequantized shapes (GFT domain of segmentation 0).

    ``edge_length`` (format version 4, ``FLAG_SHAPES_EDGE_LENGTH``): ``(faces, cache)``, or ``(faces,
    cache, laplacian)`` (``"cotangent"``: version 5's ``FLAG_SHAPES_COTANGENT``); the section then
    holds ``u8 low_plane`` after the plane count and codes shapes 1.. in the edge-length (or cotangent)
    bases of shape 0 (``shared.dequantized_shapes``)."""
    (r,), pos = read_uvarints(buf, 1, 0, what=what)
    if r != n_shapes or r < 1:
        raise BitstreamError(f"{what}: {r} shapes, header says {n_shapes}")
    extra = 9 if edge_length is not None else 0
    if pos + 13 + extra > len(buf):
        raise BitstreamError(f"{what}: truncated")
    step, rnd, bias, P = struct.unpack_from("<dHHB", buf, pos)
    low_plane, step1 = struct.unpack_from("<Bd", buf, pos + 13) if extra else (None, step)
    pos += 13 + extra
    if not (0 < step < float("inf")) or not (0 < step1 < float("inf")) or P > 60 or (
        extra and low_plane >= max(P, 1)
    ):
        raise BitstreamError(f"{what}: implausible steps {step}, {step1}, {P} planes, low plane {low_plane}")
    levels, lengths, crcs, pos = read_planes_index(buf, pos, P, what)
    if pos + int(lengths.sum()) != len(buf):
        raise BitstreamError(
            f"{what}: {len(buf) - pos} bytes of chunks, the index describes {int(lengths.sum())}"
        )
    chunks, _ = split_chunks(buf[pos:], lengths, crcs, what)
    layout = layout_of(bases, int(r))
    # the shapes are mostly zeros (221 x 50k x 3 of which 0.3 % are not): decoded as lists of those
    (idx, values), = bitplane.decode_planes([layout], P, levels, [[c] for c in chunks], sparse=True)[0]
    if edge_length is None:  # dequantized_shapes of the integers, without them
        return dequantize_sparse(idx, values, layout.shape, step, rnd / 65536.0, bias / 65536.0)
    Q = np.zeros(layout.shape, dtype=np.int64)
    Q.reshape(-1)[idx] = values
    faces, cache, *kind = edge_length
    return dequantized_shapes(Q, step, rnd / 65536.0, bias / 65536.0, low_plane, step1=step1,
                              faces=faces, bases=bases, cache=cache,
                              laplacian=kind[0] if kind else "edge-length")


def _shared_key(sections: dict) -> tuple:
    """Identifies shared sections by their IDs, lengths and CRCs (checked when read)."""
    return tuple((s.id, s.length, s.crc) for s in sections.values())


def _connectivity_info(buf: bytes) -> dict:
    """``file_info``'s connectivity entry: the mode, the face order, bytes per block (traversal mode)."""
    info = connectivity_parts(buf)
    traversal = info["mode"] == MODE_TRAVERSAL and not buf[1] & FLAG_ORDER_KEPT
    info["face_order"] = "traversal" if traversal else "input"
    return info


def _names_faces_cleaning(sections: dict, h, modes=MODES_V2, contexts: bool = False) -> tuple:
    """The sections every version shares: names, input faces, cleaning map, removed positions, cleaned
    faces (the cleaning record is followed by one flag byte, + explicit cleaned faces when set).
    ``modes``, ``contexts``: the connectivity modes the file's version may use, and whether its face
    order may use version 5's context models (``connectivity.decode_faces``)."""
    names = decode_names(sections[SECTION_NAMES].data, h.n_frames)
    original_faces = decode_faces(
        sections[SECTION_CONNECTIVITY].data, h.n_original_faces, h.n_original, modes=modes,
        contexts=contexts,
    )
    cbuf = sections[SECTION_CLEANING].data
    if not cbuf:
        raise BitstreamError("cleaning section: empty")
    to_clean, removed, faces = _decode_cleaning_section(cbuf, h, original_faces, modes, contexts)
    return names, original_faces, to_clean, removed, faces


def _parse_shared(sections: dict, cache: CodecCache, version: int) -> tuple:
    """Header, names, input faces, cleaning map, removed positions, cleaned faces, segmentations and
    the (lazily filled) SharedState of a version-2 or -3 file's shared sections."""
    h = unpack_sequence_header(sections[SECTION_HEADER].data)
    labels = sections[SECTION_LABELS].data
    segment_counts(labels, h.n_segmentations, h.n_vertices, h.max_segment)  # N vs the labels' bytes first
    for flag, need in FLAG_MIN_VERSION.items():  # the header's own fields first
        if h.flags & flag and version < need:
            raise BitstreamError(f"header section: flags {h.flags} in a version-{version} file")
    modes = MODES if version >= VERSION_3 else MODES_V2
    contexts = version >= VERSION_5
    names, original_faces, to_clean, removed, faces = _names_faces_cleaning(sections, h, modes, contexts)
    segment_labels = decode_segmentations(labels, h.n_segmentations, h.n_vertices, faces, h.max_segment)
    check_segments(segment_labels)
    if (SECTION_SHAPES in sections) != (h.n_shapes > 0):
        raise BitstreamError(f"shapes section {'missing' if h.n_shapes else 'unexpected'}")
    if h.flags & FLAG_SHAPES_EDGE_LENGTH and not h.n_shapes:
        raise BitstreamError(f"header section: flags {h.flags} in a version-{version} file without shapes")
    if h.flags & FLAG_SHAPES_COTANGENT and not h.flags & FLAG_SHAPES_EDGE_LENGTH:
        raise BitstreamError(f"header section: flags {h.flags}: cotangent shapes without geometric bases")
    motion = None
    if h.flags & FLAG_MOTION:
        if SECTION_MOTION not in sections:
            raise BitstreamError("motion section missing (the header's flag FLAG_MOTION is set)")
        motion = decode_motion_section(sections[SECTION_MOTION].data, h.n_vertices, h.n_frames, faces)
    elif SECTION_MOTION in sections:
        raise BitstreamError("motion section unexpected (the header's flag FLAG_MOTION is not set)")
    state = SharedState(h.n_vertices, faces, segment_labels, cache=cache, n_frames=h.n_frames,
                        corrections=bool(h.flags & FLAG_FRAME_CORRECTIONS), motion=motion)
    return h, names, original_faces, to_clean, removed, faces, segment_labels, state


def _in_file_streams(method):
    """A ``V2File`` method that decodes entropy-coded streams, run under the file's version's streams
    (:meth:`V2File.streams`)."""

    @functools.wraps(method)
    def wrapped(self, *args, **kwargs):
        with self.streams():
            return method(self, *args, **kwargs)

    return wrapped


class V2File:
    """An open version-2 file: shared sections parsed, fragment table loaded (or the records walked
    when the file is cut short). Fragments are read from the source only when decoded; the parsed side
    information, bases and shapes (the fixed cost of decoding) are kept in ``cache`` for the next call
    given it with a file of the same shared sections (a player seeking in a long file pays them once)."""

    def __init__(self, src: ByteSource, cache: CodecCache | None = None):
        self.src = src
        self.version = read_prefix(src)[0]
        with self.streams():
            self._open(cache)

    def streams(self):
        """The entropy-coded streams of this file's version: with sentinels from version 6 on
        (``entropy.stream_sentinels``); every method that decodes a stream runs inside it."""
        return stream_sentinels(self.version >= VERSION_6)

    def _open(self, cache: CodecCache | None) -> None:
        src = self.src
        sections = read_container(src)
        self.sections = sections
        last = list(sections.values())[-1]
        self.shared_end = last.offset + last.length
        # the fragment table (or the records) first: the header's frame and fragment counts are checked
        # against it before the shared sections allocate anything per frame or vertex
        self.header = unpack_sequence_header(sections[SECTION_HEADER].data)
        self.notes: list[str] = []
        self._partial = None
        self.entries, self.truncated = self._fragment_table()
        # the values the header describes (F x N0 x 3: positions and removed vertices) against the bytes,
        # before the shared sections allocate anything per frame (a cut file: the bytes it should have)
        h = self.header
        size = max(src.size, self.expected)
        check_values(h.max_fragment, h.n_original, size, "header section (longest fragment)")
        check_values(h.n_frames, h.n_original, size, "header section", SEQUENCE_VALUES_PER_BYTE)
        cache = CodecCache() if cache is None else cache
        key = (self.version, *_shared_key(sections))  # the version says which modes are allowed
        cached = cache.shared_part(key, lambda: _parse_shared(sections, cache, self.version))
        (
            self.header,
            self.names,
            self.original_faces,
            self.to_clean,
            self.removed,
            self.faces,
            self.segment_labels,
            self.state,
        ) = cached
        att = sections.get(SECTION_ATTRIBUTES)
        self.attributes = att.data if att is not None else None
        h = self.header
        self._surface = (
            attributes.decode_surface(self.attributes, self.original_faces, h.n_original, h.n_frames)
            if self.attributes
            else None
        )

    def _fragment_table(self) -> tuple[list[FragmentEntry], bool]:
        """``(entries, truncated)``: the table of a complete file, else the records found by walking the
        file (each head says how long its record is; every byte of a record is covered by its side CRC
        or a chunk CRC). ``truncated``: the file ends before its trailer should (``expected`` bytes,
        a lower bound unless ``expected_exact``). A damaged table or trailer, or bytes after the end,
        add a sentence to ``notes``."""
        src, h = self.src, self.header
        tr = unpack_trailer(src.read(src.size - TRAILER_SIZE, TRAILER_SIZE), src.size)
        self.expected, self.expected_exact = src.size, True
        if tr is not None:
            off, length, crc = tr
            buf = src.read(off, length)
            if zlib.crc32(buf) == crc:
                return unpack_table(buf, h, self.shared_end, off), False
            self.notes.append("its fragment table is damaged (CRC mismatch)")
        entries, pos, frame = [], self.shared_end, 0
        while frame < h.n_frames and pos + FRAGMENT_HEAD_SIZE <= src.size:
            k = len(entries)
            what = f"fragment {k}"
            fh = unpack_fragment_head(src.read(pos, FRAGMENT_HEAD_SIZE), what)
            if fh.index != k or fh.first_frame != frame or fh.n_frames > h.max_fragment:
                raise BitstreamError(f"{what}: head says fragment {fh.index} at frame {fh.first_frame}")
            length = fh.length + self._walked_tail(pos + fh.length)
            entries.append(FragmentEntry(frame, fh.n_frames, pos, length, -1, fh.segmentation))
            pos += length
            frame += fh.n_frames
        if frame > h.n_frames or len(entries) > h.n_fragments:
            raise BitstreamError(
                f"fragment records: {len(entries)} fragments of {frame} frames, header says "
                f"{h.n_fragments} fragments of {h.n_frames} frames"
            )
        table = 4 + TABLE_ENTRY_SIZE * h.n_fragments
        missing = (h.n_fragments - len(entries)) * FRAGMENT_HEAD_SIZE  # at least their heads
        self.expected = pos + missing + table + TRAILER_SIZE
        self.expected_exact = frame == h.n_frames
        if frame < h.n_frames or self.expected > src.size:
            return entries, True
        if src.size > self.expected:  # a table and a trailer where they belong, then bytes appended?
            end = self.expected
            tr = unpack_trailer(src.read(end - TRAILER_SIZE, TRAILER_SIZE), end)
            buf = src.read(pos, table) if tr is not None and tr[:2] == (pos, table) else None
            if buf is not None and zlib.crc32(buf) == tr[2]:
                self.notes.append(f"{src.size - end} bytes after its end (offset {end}) are not part of it")
                return unpack_table(buf, h, self.shared_end, pos), False
            self.notes.append(
                f"its {src.size - pos} bytes after the fragment records are not a fragment table and a "
                f"trailer ({table + TRAILER_SIZE} bytes)"
            )
        elif not self.notes:
            self.notes.append("its trailer is damaged")
        self.notes[-1] += "; every fragment was read from its own record (each CRC-checked)"
        return entries, False

    def _walked_tail(self, pos: int) -> int:
        """Bytes of the blocks after a record's chunks ending at ``pos`` (version 5: the motion block
        with ``FLAG_MOTION``, then the corrections with ``FLAG_FRAME_CORRECTIONS``), read from the file
        when walking its records; what is there where the file ends."""
        total = 0
        for flag, name in ((FLAG_MOTION, "motion block"), (FLAG_FRAME_CORRECTIONS, "frame corrections")):
            if not self.header.flags & flag:
                continue
            buf = self.src.read(pos + total, min(10, max(self.src.size - pos - total, 0)))
            if not buf:
                return total
            try:
                (n,), end = read_uvarints(buf, 1, 0, what=name)
            except BitstreamError:  # cut inside the block's length: the record runs to the end
                return total + len(buf)
            total += end + int(n)
        return total

    def tail_bytes(self, k: int) -> int:
        """Bytes of fragment ``k``'s record after its chunks (version 5: the motion block, the
        corrections)."""
        if not self.header.flags & (FLAG_MOTION | FLAG_FRAME_CORRECTIONS):
            return 0
        return self.entries[k].length - self._head(k).length

    @property
    def partial(self) -> bool:
        """The last record found is cut short (the file ends inside it)."""
        return bool(self.entries) and self.entries[-1].offset + self.entries[-1].length > self.src.size

    def usable_stop(self) -> int:
        """First frame the file's complete bytes do not give: ``n_frames`` for a complete file; the
        first frame of a last record cut before its side information or its top bit-plane."""
        if not self.entries:
            return 0
        if self.partial and self._partial is None:
            try:
                self._partial = self.decode_fragment(len(self.entries) - 1)
            except _Missing:
                self._partial = False
        return self.entries[-1].first_frame if self._partial is False else self.entries[-1].stop

    @property
    def frame_labels(self) -> np.ndarray:
        """Segmentation of every frame (from the fragment heads; -1 where no fragment is present)."""
        if not hasattr(self, "_frame_labels"):
            fl = np.full(self.header.n_frames, -1, dtype=np.int64)
            for e in self.entries:
                fl[e.first_frame : e.stop] = e.segmentation
            self._frame_labels = fl
        return self._frame_labels

    def _head(self, k: int) -> FragmentHead:
        e = self.entries[k]
        return unpack_fragment_head(
            self.src.read(e.offset, FRAGMENT_HEAD_SIZE), _what(k, e.first_frame, e.n_frames)
        )

    def checked_head(self, k: int, record: bytes) -> FragmentHead:
        """Fragment ``k``'s head (``record``: its bytes), checked against its table entry."""
        e = self.entries[k]
        what = _what(k, e.first_frame, e.n_frames)
        head = unpack_fragment_head(record, what)
        if (
            head.index != k
            or head.first_frame != e.first_frame
            or head.n_frames != e.n_frames
            or head.segmentation != e.segmentation
        ):
            raise BitstreamError(f"{what}: its head says fragment {head.index} at frame {head.first_frame}")
        return head

    @_in_file_streams
    def shapes(self) -> np.ndarray | None:
        if self.header.n_shapes and self.state.shapes is None:
            edge = None
            if self.header.flags & FLAG_SHAPES_EDGE_LENGTH:
                kind = "cotangent" if self.header.flags & FLAG_SHAPES_COTANGENT else "edge-length"
                edge = (self.state.faces, self.state.cache, kind)
            self.state.shapes = read_shapes(
                self.sections[SECTION_SHAPES].data, self.header.n_shapes, self.state.bases_of(0),
                edge_length=edge,
            )
        return self.state.shapes

    def coefficient_bytes(self) -> list[int]:
        """Chunk bytes of every fragment (from the heads, read once)."""
        if not hasattr(self, "_coeff"):
            self._coeff = [self._head(k).coeff_length for k in range(len(self.entries))]
        return self._coeff

    def side_bytes(self) -> int:
        """Every byte of the file but the fragments' chunks: what any budget must hold."""
        return self.src.size - sum(self.coefficient_bytes())

    def keep_fraction(self, max_bytes: int | None) -> float | None:
        """phi of the module docstring (None: whole fragments)."""
        if max_bytes is None:
            return None
        if self.truncated:
            raise ParameterError(
                f"{_prefix(self.src)}max_bytes needs a complete file (with its fragment table); this one "
                f"is cut short ({self.src.size} of {'' if self.expected_exact else 'at least '}"
                f"{self.expected} bytes)"
            )
        total = sum(self.coefficient_bytes())
        outside = self.side_bytes()
        if max_bytes < outside:
            raise ParameterError(
                f"a budget of {max_bytes} bytes does not hold the {outside} bytes of side information "
                "(shared sections, fragment heads, bases and indexes, fragment table); ask for more"
            )
        return 1.0 if total == 0 else min(1.0, (max_bytes - outside) / total)

    def min_budget(self) -> int:
        """The smallest ``max_bytes`` that gives every fragment its top bit-plane (below it a fragment
        would decode to nothing: refused)."""
        c = np.array(self.coefficient_bytes(), dtype=np.int64)
        top = np.array([self._top_chunk(k) for k in range(len(self.entries))], dtype=np.int64)
        total, outside = int(c.sum()), self.side_bytes()
        if total == 0:
            return outside
        need = outside + int(np.ceil(float(np.max(np.where(c > 0, top / np.maximum(c, 1), 0))) * total))
        while need < outside + total and (np.floor((need - outside) / total * c) < top).any():
            need += 1
        return need

    @_in_file_streams
    def _top_chunk(self, k: int) -> int:
        """Bytes of fragment ``k``'s top bit-plane chunk (from its side information)."""
        e = self.entries[k]
        what = _what(k, e.first_frame, e.n_frames)
        head = self._head(k)
        side = self.src.read(e.offset + FRAGMENT_HEAD_SIZE, head.side_length)
        lengths = read_fragment_side(side, head, what, self.state.n_frames)[3][1]  # (its geometry block too)
        return int(lengths[0]) if lengths.size else 0

    def kept_bytes(self, k: int, phi: float | None) -> int:
        """Bytes of fragment ``k``'s record decoded under ``phi``."""
        e = self.entries[k]
        if phi is None:
            return e.length
        c = self.coefficient_bytes()[k]
        return e.length - self.tail_bytes(k) - c + int(np.floor(phi * c))

    def fragments_for(self, sel: np.ndarray) -> list[int]:
        """Fragments holding any of the frames ``sel``; BitstreamError when some are missing."""
        starts = np.array([e.first_frame for e in self.entries], dtype=np.int64)
        have = self.usable_stop()
        if sel.size and int(sel.max()) >= have:
            first_missing = int(sel[sel >= have].min())
            raise BitstreamError(
                f"file truncated ({self.src.size} of {'' if self.expected_exact else 'at least '}"
                f"{self.expected} bytes): frame {first_missing} (and every frame from {have} on) is "
                "missing; " + (f"frames 0..{have - 1} can be decoded" if have else "no frame can be decoded")
            )
        return sorted({int(k) for k in np.searchsorted(starts, sel, side="right") - 1})

    @_in_file_streams
    def decode_fragment(self, k: int, phi: float | None = None, frames=None):
        """``(X (T, N, 3), head, planes, complete)`` of fragment ``k`` (``frames``: local indices)."""
        e = self.entries[k]
        what = _what(k, e.first_frame, e.n_frames)
        if self._partial and k == len(self.entries) - 1:  # decoded already by usable_stop
            X, head, pl, ok = self._partial
            return (X if frames is None else X[np.asarray(frames, dtype=np.int64)]), head, pl, ok
        n = self.kept_bytes(k, phi)
        record = self.src.read(e.offset, n)
        head = self.checked_head(k, record)
        block = None  # the per-frame corrections, read apart when a byte budget cuts the chunks
        has_side = len(record) >= FRAGMENT_HEAD_SIZE + head.side_length
        if self.state.corrections and phi is not None and has_side:  # (n: the chunks kept, no tail)
            whole = self.src.read(e.offset, e.length)
            block = correction_block(whole, head, what, self.state.motion is not None)
        if head.geometry and self.version < VERSION_4:
            raise BitstreamError(f"{what}: geometry mode {head.geometry} in a version-{self.version} file")
        if len(record) < FRAGMENT_HEAD_SIZE + head.side_length:
            raise _Missing(f"file truncated: {what}: its side information is cut")
        if phi is None and e.crc >= 0 and zlib.crc32(record) != e.crc:
            raise BitstreamError(f"CRC mismatch in {what} (corrupt file)")
        if head.n_shapes:  # (the head's fields against the version before any stream is decoded)
            if WEIGHTS_MIN_VERSION[head.weights] > self.version:
                raise BitstreamError(
                    f"{what}: shape weights coding {head.weights} in a version-{self.version} file"
                )
            self.shapes()
        if self.state.corrections and block is None and len(record) == e.length:
            block = correction_block(record, head, what, self.state.motion is not None)  # must be whole
        X, head, planes, complete = decode_fragment(self.state, record, what, head, frames, block)
        if planes == 0 and head.n_planes > 0:  # no bit-plane: the frames are unknown, not zeros
            if phi is not None:
                c = self.coefficient_bytes()[k]
                raise ParameterError(
                    f"{_prefix(self.src)}the byte budget keeps {int(np.floor(phi * c))} of the {c} "
                    f"coefficient bytes of {what}, not one whole bit-plane; ask for at least "
                    f"{self.min_budget()} bytes"
                )
            raise _Missing(f"file truncated: {what} holds none of its {head.n_planes} bit-planes")
        if not np.isfinite(X).all():
            raise BitstreamError(
                f"{what}: decoded coordinates are not finite (quantization step {head.step:g}; "
                "corrupt or forged file)"
            )
        return X, head, planes, complete

    def surface(self, sel: np.ndarray):
        """The file's ``Surface`` (None when it carries no attributes), with the selected frames' mtllib."""
        surface = self._surface
        if surface is not None and surface.mtllib:
            surface = replace(surface, mtllib=tuple(surface.mtllib[int(i)] for i in sel))
        return surface

    def fragment_list(self) -> tuple:
        return tuple(
            {"index": k, "frames": [e.first_frame, e.stop], "offset": e.offset, "bytes": e.length}
            for k, e in enumerate(self.entries)
        )


class _Missing(BitstreamError):
    """A fragment whose bytes end before its side information or its top bit-plane (a file cut short):
    its frames are missing, not zeros."""


def _prefix(src: ByteSource) -> str:
    return f"{src.name}: " if src.name else ""


@contextlib.contextmanager
def _named(name: str | None):
    """Start the message of every ``BitstreamError`` raised inside with ``"<name>: "``."""
    try:
        yield
    except BitstreamError as exc:
        if name and not str(exc).startswith(f"{name}: "):
            raise type(exc)(f"{name}: {exc}") from None
        raise


def _open(source, name: str | None = None) -> tuple[ByteSource, object]:
    """A ByteSource over bytes, a path or an open binary file (and the file to close, if opened); a
    path names the source (``name`` for bytes or a file object)."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        return ByteSource(source, name), None
    if isinstance(source, (str, Path)):
        p = Path(source)
        if p.is_dir():
            raise ParameterError(f"{source}: is a folder, expected an .mmc file")
        if not p.exists():
            raise ParameterError(f"{source}: no such file")
        fh = open(p, "rb")  # noqa: SIM115 - closed by the caller
        return ByteSource(fh, str(source)), fh
    return ByteSource(source, name or getattr(source, "name", None)), None


def _selection(f: V2File, frames) -> tuple[np.ndarray, int, list[str]]:
    """``(sel, stop, damage)`` of a version-2 decode: the frames to decode (all frames asked for: those
    the complete bytes give), the first frame they do not give, and the sentences of ``Decoded.damage``
    (also warned, each starting with the file's name, by the caller)."""
    h = f.header
    stop = f.usable_stop()
    damage = []
    if f.truncated:
        present = f"{f.src.size} of {'' if f.expected_exact else 'at least '}{f.expected} bytes present"
        if frames is None and stop == 0:
            raise BitstreamError(
                f"file truncated: {present}, which hold no whole bit-plane of fragment 0: no frame can "
                "be decoded"
            )
        text = f"file truncated: {present}; "
        cut = len(f.entries) - 1 if f.partial and f._partial else None
        if stop == h.n_frames and cut is None:
            text += "its complete bytes give every frame exactly (its fragment table is missing)"
        else:
            text += f"its complete bytes give frames 0..{stop - 1} of {h.n_frames}"
            if cut is not None:
                _, head, planes, _ = f._partial
                text += f" (fragment {cut} from {planes} of its {head.n_planes} bit-planes)"
            if stop < h.n_frames:
                text += f"; frames {stop}..{h.n_frames - 1} are missing"
        damage.append(text)
    if frames is None and f.truncated:
        sel = np.arange(stop, dtype=np.int64)
    else:
        sel = frame_indices(frames, h.n_frames)
    return sel, stop, damage + list(f.notes)


def _physical_memory() -> int | None:
    """Bytes of this machine's memory (None where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


#: Decoded values (coordinates) a file may ask to hold at once whatever its size: 2^23 float64, 64 MiB
#: (with the decoder's working arrays about 256 MB at the most).
VALUES_FLOOR = 1 << 23
#: ... and per byte of the file beyond that, for what a decoder holds at once (one fragment's T x N0
#: x 3: its coefficients and positions): a real file carries at least 3 / VALUES_PER_BYTE bytes per
#: vertex and frame of its longest fragment (0.023 bits; a fragment that does not move at all could
#: need more); a forged count asking for more is refused before anything is allocated from it.
VALUES_PER_BYTE = 1024
#: ... and for the whole sequence (F x N0 x 3: every frame decoded). Real files go far below 0.1 bits
#: per vertex and frame over many frames when little moves: the 2,000 x 50,412 file of
#: ``benchmarks/cold_start.py`` is 0.0106 bpvf, 2,273 values per byte (the fragment bound, applied to
#: the whole, refused it), and a still sequence pays only its first frame and a few bytes per fragment
#: (about 6 x F values per byte over F frames). 2^16 admits files down to 0.00037 bpvf; a whole decode
#: in memory is also bounded by the machine's memory (``_check_memory``).
SEQUENCE_VALUES_PER_BYTE = 1 << 16


def check_values(n_frames: int, n_vertices: int, file_bytes: int, what: str,
                 per_byte: int | None = None) -> None:
    """Refuse ``(n_frames, n_vertices, 3)`` values (what a header describes) more than
    ``max(VALUES_FLOOR, per_byte * file_bytes)`` (``per_byte``: ``VALUES_PER_BYTE`` by default, for a
    fragment's frames; ``SEQUENCE_VALUES_PER_BYTE`` for the whole sequence): counts a file of
    ``file_bytes`` bytes cannot carry."""
    per_byte = VALUES_PER_BYTE if per_byte is None else per_byte
    values = 3 * int(n_frames) * int(n_vertices)
    allowed = max(VALUES_FLOOR, per_byte * int(file_bytes))
    if values > allowed:
        raise BitstreamError(
            f"{what}: {n_frames} frames of {n_vertices} vertices are {values} values, more than a file of "
            f"{file_bytes} bytes can carry (at most {allowed}: {per_byte} per byte): forged or corrupt"
        )


def _check_memory(n_frames: int, n_vertices: int) -> None:
    """Refuse, before allocating, decoded positions ``(n_frames, n_vertices, 3)`` larger than this
    machine's memory (a header whose counts no machine could hold is forged or corrupt; a real file
    that large is decoded a few frames at a time: ``frames=`` / ``--frames``, ``iter_decode``)."""
    need, have = 24 * int(n_frames) * int(n_vertices), _physical_memory()
    if have is not None and need > have:
        raise BitstreamError(
            f"decoding {n_frames} frames of {n_vertices} vertices needs {need / 1e6:.4g} MB, more than this "
            f"machine's {have / 1e6:.4g} MB: ask for fewer frames (--frames), or the file is forged"
        )


def _decode_v2(
    src: ByteSource, cache: CodecCache, *, max_bytes=None, frames=None, progress=None, sink=None
) -> Decoded:
    """Version 2. A file cut short decodes what its complete bytes give (all frames asked for: the
    frames up to the last record holding its top bit-plane) and says so in one
    ``DamagedFileWarning`` (also in ``Decoded.damage``), as do bytes after its end and a damaged table
    or trailer (then the records are read one after the other); a budget (``max_bytes``) stays quiet.
    ``sink``: see :func:`decode_file`."""
    f = V2File(src, cache)
    h = f.header
    phi = f.keep_fraction(max_bytes)
    sel, stop, damage = _selection(f, frames)
    for text in damage:
        warnings.warn(_prefix(src) + text, DamagedFileWarning, stacklevel=4)
    todo = f.fragments_for(sel)
    if sink is None:  # (the file's bytes bound F x N0 x 3 already: V2File)
        _check_memory(sel.size, h.n_vertices)
    out = np.empty((sel.size, h.n_vertices, 3), dtype=np.float64) if sink is None else None
    planes: list = [None] * len(f.entries)
    complete = True
    frag_info = list(f.fragment_list())
    for done, k in enumerate(todo, 1):
        e = f.entries[k]
        m = (sel >= e.first_frame) & (sel < e.stop)
        X, head, pl, ok = f.decode_fragment(k, phi, sel[m] - e.first_frame)
        if sink is None:
            out[m] = X
        else:
            sink(_block(f, sel[m], X), sel.size)
        planes[k] = pl
        frag_info[k] = dict(frag_info[k], planes=head.n_planes, step=head.step, temporal=head.temporal)
        complete &= ok
        if progress is not None:
            progress(done, len(todo))
    used = src.size
    if phi is not None:
        used = src.size - sum(e.length for e in f.entries)
        used += sum(f.kept_bytes(k, phi) for k in range(len(f.entries)))
        complete = complete and phi >= 1.0
    complete = complete and (frames is not None or stop == h.n_frames)
    cleaning = Cleaning(
        n_original=h.n_original,
        to_clean=f.to_clean,
        original_faces=f.original_faces,
        removed_positions=np.ascontiguousarray(f.removed[sel]),
        counts={},
    )
    anim = None if sink is not None else Animation(
        out, f.faces, tuple(f.names[i] for i in sel), cleaning, surface=f.surface(sel)
    )
    return Decoded(
        animation=anim,
        analysis=Labels(f.frame_labels, f.segment_labels),
        header=h,
        frames=sel,
        planes_decoded=planes,
        bytes_used=used,
        complete=complete,
        version=f.version,
        fragments=tuple(frag_info),
        attributes=f.attributes,
        bytes_read=src.bytes_read,
        damage=tuple(_prefix(src) + t for t in damage),
    )


def _block(f: V2File, idx: np.ndarray, X: np.ndarray) -> Animation:
    """The decoded frames ``idx`` of ``f`` as an animation of their own (names, removed positions and
    ``mtllib`` of those frames): what a ``sink`` is handed."""
    cleaning = Cleaning(
        n_original=f.header.n_original,
        to_clean=f.to_clean,
        original_faces=f.original_faces,
        removed_positions=np.ascontiguousarray(f.removed[idx]),
        counts={},
    )
    return Animation(X, f.faces, tuple(f.names[i] for i in idx), cleaning, surface=f.surface(idx))


def _decode_source(
    src: ByteSource, cache, *, max_bytes=None, frames=None, progress=None, sink=None
) -> Decoded:
    if max_bytes is not None and int(max_bytes) < 0:
        raise ParameterError(f"max_bytes must be >= 0, got {max_bytes}")
    cache = CodecCache() if cache is None else cache
    with _named(src.name):
        version, _ = read_prefix(src)
        if version == VERSION_1:
            dec = _decode_v1(src.read(0, src.size), cache, max_bytes=max_bytes, frames=frames, name=src.name)
            if sink is None:
                return dec
            sink(dec.animation, dec.animation.n_frames)
            return replace(dec, animation=None)
        max_bytes = None if max_bytes is None else int(max_bytes)
        return _decode_v2(src, cache, max_bytes=max_bytes, frames=frames, progress=progress, sink=sink)


def decode_bytes(
    data: bytes,
    *,
    max_bytes: int | None = None,
    frames=None,
    name: str | None = None,
    cache: CodecCache | None = None,
) -> Decoded:
    """Decode an ``.mmc`` file held in memory (or a prefix of it).

    Parameters
    ----------
    data : bytes
        The file (version 1 or 2).
    max_bytes : int, optional
        Progressive decoding with a byte budget (a coarser animation): version 1 decodes
        ``data[:max_bytes]``; version 2 cuts every fragment to the same fraction of its record (see
        the module docstring).
    frames : None, int, slice, (start, stop) or "start:stop[:step]"
        Frames to decode (0-based, Python slice semantics: ``validation.frame_indices``); only the
        fragments (version 1: temporal clusters) holding them are decoded. All frames of a file cut
        short: those its complete bytes give.
    name : str, optional
        Where the bytes came from: starts every error and warning message.
    cache : CodecCache, optional
        Bases and parsed side information to reuse (and keep) across calls; default: this call's own.

    Returns
    -------
    Decoded

    Raises
    ------
    BitstreamError, UnsupportedVersionError
        Corrupt, forged or truncated; a corrupt fragment fails only when its frames are asked for.
    ParameterError
        A frame selection outside the file, a budget smaller than the side information.

    Warns
    -----
    DamagedFileWarning
        A file cut short (what was decoded, what is missing), bytes after its end, a damaged fragment
        table or trailer; the same lines are in ``Decoded.damage``.
    """
    return _decode_source(ByteSource(data, name), cache, max_bytes=max_bytes, frames=frames)


def decode_file(
    path, *, max_bytes: int | None = None, frames=None, progress=None, cache: CodecCache | None = None,
    sink=None,
) -> Decoded:
    """Decode an ``.mmc`` file on disk, reading only what the frames asked for need.

    Version 2: the shared sections, the trailer and table, and the fragments overlapping ``frames``
    are read (``Decoded.bytes_read`` says how much); version 1 files are read whole. Parameters as
    :func:`decode_bytes`; ``progress(done, total)`` after each fragment decoded (version 2). A player
    seeking in one file passes one ``cache`` to every call: the bases are built once.

    ``sink(block, total)``: each fragment's decoded frames, as they decode, as an ``Animation`` of
    those frames (their names, removed positions and ``mtllib``; ``total`` frames in all), and not
    kept: memory then holds one fragment, and ``Decoded.animation`` is ``None`` (version 1: one block).
    """
    src, fh = _open(path)
    try:
        return _decode_source(src, cache, max_bytes=max_bytes, frames=frames, progress=progress, sink=sink)
    finally:
        if fh is not None:
            fh.close()


def iter_decode(source, *, frames=None, max_bytes: int | None = None, cache: CodecCache | None = None):
    """Decode fragment by fragment: yields ``(frame_indices (f,) int64, frames (f, N, 3))``.

    Parameters
    ----------
    source : bytes, path, or binary file object
    frames, max_bytes, cache
        As :func:`decode_bytes`; only the fragments holding the selected frames are read and decoded,
        one at a time, so memory holds one fragment. A version-1 file is decoded at once (one item).
    """
    src, fh = _open(source)
    cache = CodecCache() if cache is None else cache
    try:
        with _named(src.name):
            version, _ = read_prefix(src)
            if version == VERSION_1:
                data = src.read(0, src.size)
                dec = _decode_v1(data, cache, max_bytes=max_bytes, frames=frames, name=src.name)
                yield dec.frames, dec.animation.frames
                return
            f = V2File(src, cache)
            phi = f.keep_fraction(max_bytes)
            sel, _, damage = _selection(f, frames)
            for text in damage:
                warnings.warn(_prefix(src) + text, DamagedFileWarning, stacklevel=3)
            for k in f.fragments_for(sel):
                e = f.entries[k]
                m = sel[(sel >= e.first_frame) & (sel < e.stop)]
                yield m, f.decode_fragment(k, phi, m - e.first_frame)[0]
    finally:
        if fh is not None:
            fh.close()


def file_info(data) -> dict:
    """Header fields, sections (offset, length, CRC), fragments and sizes of a file, JSON-ready.

    ``data``: the bytes, or a path (version 2 files are then read only where needed).
    """
    src, fh = _open(data)
    try:
        with _named(src.name):
            return _file_info(src)
    finally:
        if fh is not None:
            fh.close()


def _file_info(src: ByteSource) -> dict:
    version, _ = read_prefix(src)
    if version == VERSION_1:
        return _file_info_v1(src.read(0, src.size))
    f = V2File(src)
    with f.streams():
        return _file_info_v2(src, version, f)


def _file_info_v2(src: ByteSource, version: int, f: V2File) -> dict:
    h = f.header
    F, N0 = h.n_frames, h.n_original
    secs = [
        {
            "name": s.name,
            "id": s.id,
            "offset": s.offset,
            "length": s.length,
            "crc32": f"{s.crc:08x}",
            "truncated": False,
        }
        for s in f.sections.values()
    ]
    frag_total = sum(e.length for e in f.entries)
    if f.entries:
        secs.append(
            {
                "name": "fragments",
                "id": 0,
                "offset": f.shared_end,
                "length": frag_total,
                "crc32": "",
                "truncated": f.truncated,
            }
        )
    if not f.truncated:
        secs.append(
            {
                "name": "fragment table",
                "id": SECTION_FRAGMENTS,
                "offset": f.shared_end + frag_total,
                "length": src.size - f.shared_end - frag_total,
                "crc32": "",
                "truncated": False,
            }
        )
    frags = []
    for k, e in enumerate(f.entries):
        head = f._head(k)
        frags.append(
            {
                "index": k,
                "frames": [e.first_frame, e.stop],
                "offset": e.offset,
                "bytes": e.length,
                "bpvf": 8.0 * e.length / (e.n_frames * N0),
                "step": head.step,
                "planes": head.n_planes,
                "temporal": head.temporal,
                "segmentation": head.segmentation,
                "shapes": head.n_shapes,
                "geometry": "edge_length" if head.geometry == GEOMETRY_EDGE_LENGTH else "combinatorial",
                "crc32": f"{e.crc:08x}" if e.crc >= 0 else None,
            }
        )
    return {
        "format_version": version,
        "bytes": src.size,
        "bpvf": 8.0 * src.size / (F * N0),
        "header": {k: getattr(h, k) for k in h.__dataclass_fields__},
        "sections": secs,
        "side_info_bytes": f.side_bytes(),
        "min_budget_bytes": _min_budget(f),
        "fragments": frags,
        "truncated": f.truncated,
        "damage": list(f.notes),
        **({"attributes": attributes.surface_info(f.attributes)} if f.attributes else {}),
        "connectivity": _connectivity_info(f.sections[SECTION_CONNECTIVITY].data),
    }


def _min_budget(f: V2File) -> int | None:
    """``V2File.min_budget`` of a complete file whose fragments' side information parses (else None:
    ``info`` still prints the rest; decoding reports the error)."""
    if f.truncated:
        return None
    try:
        return f.min_budget()
    except BitstreamError:
        return None


def _file_info_v1(data: bytes) -> dict:
    """:func:`file_info` of a version-1 file."""
    sections = read_container(data)
    h = unpack_header(sections[SECTION_HEADER].data)
    info = {
        "format_version": VERSION_1,
        "bytes": len(data),
        "bpvf": 8.0 * len(data) / (h.n_frames * h.n_original),
        "header": {k: getattr(h, k) for k in h.__dataclass_fields__},
        "sections": [
            {
                "name": s.name,
                "id": s.id,
                "offset": s.offset,
                "length": s.length,
                "crc32": f"{s.crc:08x}",
                "truncated": s.truncated,
            }
            for s in sections.values()
        ],
        "side_info_bytes": sections[SECTION_COEFFICIENTS].offset,
        "min_budget_bytes": None,
        "fragments": [],
    }
    try:
        levels, lengths, _ = _read_index(sections[SECTION_INDEX].data, h)
        info["plane_bytes"] = lengths.sum(axis=1).tolist()
        info["cluster_bytes"] = lengths.sum(axis=0).tolist()
        info["min_budget_bytes"] = info["side_info_bytes"] + (int(lengths[0].sum()) if h.n_planes else 0)
    except BitstreamError:  # pragma: no cover - reported by decode_bytes
        pass
    return info
