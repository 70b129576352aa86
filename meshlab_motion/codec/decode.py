"""The decoder: file -> header, side information -> bases rebuilt from faces + labels -> frames.

Truncation (documented in ``docs/bitstream.md``): a file cut inside the COEFFICIENTS section (the last
one) decodes progressively: every cluster uses its complete, CRC-valid chunks up to its first missing
one. A file cut anywhere before that section raises ``BitstreamError``. ``max_bytes`` decodes the
prefix ``data[:max_bytes]`` exactly as if the file had been cut there.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, replace

import numpy as np

from ..errors import BitstreamError, ParameterError
from ..sequence import Animation, Cleaning
from . import attributes, bitplane
from .bitstream import (
    SECTION_ATTRIBUTES,
    SECTION_CLEANING,
    SECTION_COEFFICIENTS,
    SECTION_CONNECTIVITY,
    SECTION_HEADER,
    SECTION_INDEX,
    SECTION_LABELS,
    SECTION_NAMES,
    SECTION_TEMPORAL,
    TEMPORAL_KLT,
    Header,
    read_container,
    unpack_header,
)
from .connectivity import decode_faces
from .entropy import decode_uints, read_uvarints, unzigzag
from .quantize import dequantize
from .records import decode_cleaning, decode_labels, decode_names
from .transform import (
    KLT_MAX_BITS,
    build_bases,
    check_segments,
    derive_clean_faces,
    inverse_cluster,
    layout_of,
    temporal_basis,
)


@dataclass(frozen=True)
class CodedLabels:
    """The labels a file carries (duck-compatible with ``method.Analysis`` for labels)."""

    frame_labels: np.ndarray
    segment_labels: list

    @property
    def n_clusters(self) -> int:
        return len(self.segment_labels)

    def cluster_frames(self, c: int) -> np.ndarray:
        return np.flatnonzero(self.frame_labels == c)


@dataclass(frozen=True)
class Decoded:
    """What :func:`decode_bytes` returns.

    Attributes
    ----------
    animation : Animation
        Decoded cleaned frames ``(F', N, 3)`` (the selected frames only), faces, names, cleaning
        record (``removed_positions`` of the selected frames): write it back in input order with
        ``sequence.restore_input_order``.
    analysis : CodedLabels
        ``frame_labels (F,)`` and ``segment_labels`` (per cluster) of the whole file.
    header : Header
    frames : (F',) int64 array
        Indices of the decoded frames in the file.
    planes_decoded : list of int
        Per cluster, how many bit-planes were decoded (``None`` for clusters not decoded).
    bytes_used : int
        Bytes of the file that the decoded data came from (the whole prefix given).
    complete : bool
        True when every chunk of every decoded cluster was present.
    """

    animation: Animation
    analysis: CodedLabels
    header: Header
    frames: np.ndarray
    planes_decoded: list
    bytes_used: int
    complete: bool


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


def _frame_selection(frames, F: int) -> np.ndarray:
    if frames is None:
        return np.arange(F)
    from ..exchange import select_frames

    if isinstance(frames, tuple) and len(frames) == 2:
        frames = slice(*frames)
    return np.asarray(select_frames(list(range(F)), frames), dtype=np.int64)


def parse(data: bytes) -> dict:
    """Container + header of a file (no decoding of the coefficients)."""
    sections = read_container(data)
    h = unpack_header(sections[SECTION_HEADER].data)
    return {"sections": sections, "header": h}


def decode_bytes(data: bytes, *, max_bytes: int | None = None, frames=None, _bases=None) -> Decoded:
    """Decode an ``.mmc`` file (or a prefix of it).

    Parameters
    ----------
    data : bytes
        The file.
    max_bytes : int, optional
        Decode only ``data[:max_bytes]`` (progressive decoding: a coarser animation).
    frames : None, int, slice, (start, stop) or "start:stop[:step]"
        Frames to decode (0-based, Python slice semantics as in ``exchange.select_frames``); only the
        temporal clusters holding them are decoded.

    Returns
    -------
    Decoded

    Raises
    ------
    BitstreamError, UnsupportedVersionError
        Corrupt, forged, or truncated before the coefficient section.
    """
    data = bytes(data)
    if max_bytes is not None:
        if int(max_bytes) < 0:
            raise ParameterError(f"max_bytes must be >= 0, got {max_bytes}")
        data = data[: int(max_bytes)]
    sections = read_container(data)
    h = unpack_header(sections[SECTION_HEADER].data)
    names = decode_names(sections[SECTION_NAMES].data, h.n_frames)
    original_faces = decode_faces(sections[SECTION_CONNECTIVITY].data, h.n_original_faces, h.n_original)
    cbuf = sections[SECTION_CLEANING].data
    if not cbuf:
        raise BitstreamError("cleaning section: empty")
    # the cleaning record is followed by one flag byte (+ explicit cleaned faces when set)
    to_clean, removed, faces = _decode_cleaning_section(cbuf, h, original_faces)
    frame_labels, seg_labels = decode_labels(
        sections[SECTION_LABELS].data, h.n_frames, h.n_vertices, h.n_clusters, faces
    )
    check_segments(seg_labels)
    levels, lengths, crcs = _read_index(sections[SECTION_INDEX].data, h)
    sel = _frame_selection(frames, h.n_frames)
    clusters = sorted({int(c) for c in frame_labels[sel]})
    bases = _bases if _bases is not None else build_bases(faces, seg_labels)
    T = np.bincount(frame_labels, minlength=h.n_clusters)
    rows, tbases = _read_temporal(sections[SECTION_TEMPORAL].data, h, T)
    layouts = [layout_of(bases[c], rows[c]) for c in range(h.n_clusters)]
    # chunks present
    coeff = sections[SECTION_COEFFICIENTS].data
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
    if not sections[SECTION_COEFFICIENTS].truncated and pos != len(coeff):
        raise BitstreamError(f"coefficients section: {len(coeff)} bytes, the index describes {pos}")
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
    cleaning = Cleaning(
        n_original=h.n_original,
        to_clean=to_clean,
        original_faces=original_faces,
        removed_positions=np.ascontiguousarray(removed[sel]),
        counts={},
    )
    surface = (
        attributes.decode_surface(sections[SECTION_ATTRIBUTES].data, original_faces, h.n_original, h.n_frames)
        if SECTION_ATTRIBUTES in sections
        else None
    )
    if surface is not None and surface.mtllib:
        surface = replace(surface, mtllib=tuple(surface.mtllib[int(i)] for i in sel))
    anim = Animation(out, faces, tuple(names[i] for i in sel), cleaning, surface=surface)
    return Decoded(
        animation=anim,
        analysis=CodedLabels(frame_labels, seg_labels),
        header=h,
        frames=sel,
        planes_decoded=planes,
        bytes_used=len(data),
        complete=complete,
    )


def _decode_cleaning_section(cbuf: bytes, h: Header, original_faces: np.ndarray):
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
        faces = decode_faces(rest[1:], h.n_faces, h.n_vertices)
    else:
        raise BitstreamError(f"cleaning section: unknown faces flag {rest[0]}")
    if faces.shape[0] != h.n_faces:
        raise BitstreamError(f"cleaning section: {faces.shape[0]} cleaned faces, header says {h.n_faces}")
    if faces.size and faces.max() >= h.n_vertices:
        raise BitstreamError("cleaning section: cleaned face index out of range")
    return to_clean, removed, faces


def file_info(data: bytes) -> dict:
    """Header fields, sections (offset, length, CRC) and sizes of a file, JSON-ready."""
    data = bytes(data)
    sections = read_container(data)
    h = unpack_header(sections[SECTION_HEADER].data)
    from .bitstream import container_version

    info = {
        "format_version": container_version(data),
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
    }
    if SECTION_ATTRIBUTES in sections:
        info["attributes"] = attributes.surface_info(sections[SECTION_ATTRIBUTES].data)
    try:
        levels, lengths, _ = _read_index(sections[SECTION_INDEX].data, h)
        info["plane_bytes"] = lengths.sum(axis=1).tolist()
        info["cluster_bytes"] = lengths.sum(axis=0).tolist()
    except BitstreamError:  # pragma: no cover - reported by decode_bytes
        pass
    return info
