"""The ``.mmc`` container: magic, version, section directory with lengths and CRC32s, header records.

Layout (all integers little-endian; see ``docs/bitstream.md``)::

    magic        4 bytes  b"MMC\\x1a"
    version      u16      1 to 6 (FORMAT_VERSION = 6 is written)
    n_sections   u16
    directory    n_sections x (id u16, flags u16, length u32, crc32 u32)
    dir_crc      u32      CRC32 of the 8 bytes before the directory and of the directory
    sections     their bytes, in directory order, back to back
    -- versions 2 and 3 --
    fragments    one self-delimiting record per temporal fragment (FragmentHead + side + chunks)
    table        the fragment table (frame range, offset, length, CRC32 of every fragment)
    trailer      20 bytes: table offset u64, table length u32, table CRC32 u32, b"\\x1aCMM"

Version 1 (one temporal block, frozen): the last section (COEFFICIENTS) may be cut short:
:func:`read_container` then reports it as truncated instead of failing, so the decoder can decode the
complete chunks it holds (progressive decoding). Version 2 puts the shared side information in the
sections and every fragment after them; a writer can stream fragments out as they are coded and write
the table last (:class:`ContainerWriter`); a reader seeks (:class:`ByteSource`) to the trailer, the
table, and the fragments it needs. Version 3 is version 2's layout; its connectivity section (and the
cleaning section's explicit faces) may use the traversal mode (``connectivity.MODE_TRAVERSAL``), which
can return the faces in the decoder's order (``face_order="any"``). A bad CRC, an unknown version or a
forged count raises ``BitstreamError``.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, fields

from ..errors import BitstreamError, UnsupportedVersionError

# ---------------------------------------------------------------------------------------------------
# Frozen on-disk constants. DO NOT CHANGE: files in the wild depend on them. Add new IDs, never reuse.
# ---------------------------------------------------------------------------------------------------
MAGIC = b"MMC\x1a"
FORMAT_VERSION = 6  # the version written
VERSION_1 = 1  # one temporal block (still read)
VERSION_2 = 2  # fragments (still read)
VERSION_3 = 3  # version 2 + the traversal connectivity mode (connectivity.MODE_TRAVERSAL) and the banded
#              shape weights (WEIGHTS_BANDED)
VERSION_4 = 4  # version 3 + a fragment's KLT rows after the first in the edge-length Laplacian's basis
#              (the head's geometry byte, GEOMETRY_EDGE_LENGTH), the shared shapes in it (header flag
#              FLAG_SHAPES_EDGE_LENGTH) and the shape weights along time in the DCT domain (WEIGHTS_DCT)
#              or not sent (WEIGHTS_ATOMS); each read from its own byte, any combination
VERSION_5 = 5  # version 4 + this round's coding modes (docs/bitstream.md "Version 5"); a version-5 file that
#              uses none of them holds exactly what a version-4 file would, but for this field
VERSION_6 = 6  # version 5 + every non-empty entropy-coded stream ends with a sentinel (entropy.SENTINEL),
#              so a read past a stream's end is caught (docs/bitstream.md section 12); nothing else changes
READ_VERSIONS = (1, 2, 3, 4, 5, 6)
FRAGMENT_MAGIC = b"MMFR"  # starts every fragment record (version 2)
TRAILER_MAGIC = b"\x1aCMM"  # ends a complete version-2 file

SECTION_HEADER = 1
SECTION_NAMES = 2
SECTION_CONNECTIVITY = 3
SECTION_CLEANING = 4
SECTION_LABELS = 5
SECTION_INDEX = 6
SECTION_COEFFICIENTS = 7
SECTION_TEMPORAL = 8
SECTION_ATTRIBUTES = 9  # version 2: the input's polygons/attributes (codec/attributes.py); optional
SECTION_FRAGMENTS = 10  # version 2: the fragment table (after the fragments, located by the trailer)
SECTION_SHAPES = 11  # version 2: shapes shared by every fragment (optional)
SECTION_MOTION = 12  # version 5: the motion model (codec/compensation.py; with the header flag FLAG_MOTION)
# shape weights coding of a fragment (byte 0 of the head's reserved pair; 0 in every version-2 file)
WEIGHTS_SECOND_DIFFERENCES = 0  # version 2: one integer block of every column's second differences
WEIGHTS_BANDED = 1  # version 3: a predictor order per column, one integer block per band of columns
WEIGHTS_DCT = 2  # version 4: every column's orthonormal DCT-II along time, quantized (deadzone), in
#                 integer blocks by rank band + frequency band
WEIGHTS_ATOMS = 3  # version 4: no weights sent: the shapes are the DCT-II rows of the file's frames,
#                   a fragment's weights the atoms' values at its frames (records.atom_weights)
WEIGHTS_CODINGS = (WEIGHTS_SECOND_DIFFERENCES, WEIGHTS_BANDED, WEIGHTS_DCT, WEIGHTS_ATOMS)
#: The version a file must declare to hold a fragment whose weights use a coding.
WEIGHTS_MIN_VERSION = {WEIGHTS_SECOND_DIFFERENCES: 2, WEIGHTS_BANDED: 3, WEIGHTS_DCT: 4, WEIGHTS_ATOMS: 4}
# spatial basis of a fragment's coefficient rows (byte 1 of the head's reserved pair; 0 before version 4)
GEOMETRY_COMBINATORIAL = 0  # every row in the segments' combinatorial GFT (gft.segment_bases)
GEOMETRY_EDGE_LENGTH = 1  # version 4: row 0 as before, at its own step; rows 1.. in the bases of the
#                           Laplacian weighted by 1 / edge length of row 0 decoded (gft.geometric_bases)
GEOMETRIES = (GEOMETRY_COMBINATORIAL, GEOMETRY_EDGE_LENGTH)

SECTION_NAMES_BY_ID = {
    SECTION_HEADER: "header",
    SECTION_NAMES: "names",
    SECTION_CONNECTIVITY: "connectivity",
    SECTION_CLEANING: "cleaning",
    SECTION_LABELS: "labels",
    SECTION_INDEX: "index",
    SECTION_COEFFICIENTS: "coefficients",
    SECTION_TEMPORAL: "temporal",
    SECTION_ATTRIBUTES: "attributes",
    SECTION_FRAGMENTS: "fragment table",
    SECTION_SHAPES: "shapes",
    SECTION_MOTION: "motion",
}
#: Sections every version-1 file holds, in this order.
SECTION_ORDER = (
    SECTION_HEADER,
    SECTION_NAMES,
    SECTION_CONNECTIVITY,
    SECTION_CLEANING,
    SECTION_LABELS,
    SECTION_TEMPORAL,
    SECTION_INDEX,
    SECTION_COEFFICIENTS,
)
#: Version 2: shared sections, in this order; the first five are required, the others optional.
SECTION_ORDER_V2 = (
    SECTION_HEADER,
    SECTION_NAMES,
    SECTION_CONNECTIVITY,
    SECTION_CLEANING,
    SECTION_LABELS,
    SECTION_ATTRIBUTES,
    SECTION_SHAPES,
    SECTION_MOTION,
)
REQUIRED_V2 = SECTION_ORDER_V2[:5]

TEMPORAL_NONE = 0  # coefficients coded frame by frame
TEMPORAL_DCT = 1  # orthonormal DCT-II along time inside each temporal cluster
TEMPORAL_KLT = 2  # per-cluster temporal PCA basis, sent quantized in the TEMPORAL section

BASIS_GFT_COMBINATORIAL = 1  # gft.segment_bases: eigenvectors of L = D - A per segment
# HEADER flags (version 4; 0 before)
FLAG_SHAPES_EDGE_LENGTH = 1  # the SHAPES section codes shapes 1.. in the edge-length bases of shape 0
FLAG_MOTION = 2  # version 5: the MOTION section is present, every fragment codes its frames with the
#                  motion removed, and every fragment record ends with a motion block (a blob, empty)
# (version 5) every fragment record ends with its per-frame corrections block (codec/correction.py;
# docs/bitstream.md "Version 5: per-frame corrections"), after the motion block if both are present;
FLAG_FRAME_CORRECTIONS = 4
# (version 5, with FLAG_SHAPES_EDGE_LENGTH) the geometric bases of shape 0 that code shapes 1.. are
# those of its cotangent Laplacian (gft.cotangent_laplacian), not of its edge-length one
FLAG_SHAPES_COTANGENT = 8
HEADER_FLAGS = FLAG_SHAPES_EDGE_LENGTH | FLAG_MOTION | FLAG_FRAME_CORRECTIONS | FLAG_SHAPES_COTANGENT
#: The version each header flag needs.
FLAG_MIN_VERSION = {
    FLAG_SHAPES_EDGE_LENGTH: 4, FLAG_MOTION: 5, FLAG_FRAME_CORRECTIONS: 5, FLAG_SHAPES_COTANGENT: 5,
}

CODER_BITPLANE_CONTEXT = 1  # bitplane.py context model, version 1

NAMES_PATTERN = 0  # prefix + counter (+ zero padding) + suffix
NAMES_LIST = 1  # zlib-compressed, newline-separated UTF-8

# Sanity limits checked before any allocation (a forged header must not exhaust memory).
MAX_FRAMES = 1 << 20  # version 1
MAX_VERTICES = 1 << 24
MAX_FACES = 1 << 26
MAX_VALUES = 1 << 28  # version 1: frames * vertices * 3; version 2: per fragment
MAX_CLUSTERS = 4096
MAX_PLANES = 60
MAX_FRAMES_V2 = 1 << 24  # version 2: frames of a file (each fragment: MAX_VALUES)
MAX_SEGMENTATIONS = 4096
MAX_SHAPES = 1024
#: Frames of a KLT fragment (version 1: cluster): its temporal basis and complement are (T, T), built in
#: O(T^3); the encoder refuses longer KLT fragments, the decoder longer ones before building anything.
MAX_KLT_FRAMES = 1024
# ---------------------------------------------------------------------------------------------------

_PREFIX = struct.Struct("<4sHH")
_ENTRY = struct.Struct("<HHII")


@dataclass(frozen=True)
class Header:
    """The HEADER section: counts and every option that changes the bytes.

    Attributes
    ----------
    n_frames, n_vertices : int
        F and N of the cleaned animation the coefficients describe.
    n_original : int
        Vertex count of the input files (N0).
    n_faces : int
        Cleaned face count M.
    n_original_faces : int
        Face count of the input files M0.
    n_clusters : int
        Temporal clusters S.
    n_planes : int
        Bit-planes of the coefficient magnitudes (P; plane P-1 is coded first).
    temporal : int
        ``TEMPORAL_*`` transform along time inside a cluster.
    basis : int
        ``BASIS_*`` spatial transform.
    coder : int
        ``CODER_*`` coefficient coder.
    step : float
        Quantization step (coordinate units, applied in the orthonormal transform domain).
    rounding : float
        Quantizer rounding offset r: ``q = floor(|c| / step + r)``.
    bias : float
        Reconstruction point inside the last known interval (0.5 = midpoint).
    max_segment : int
        Largest segment allowed when rebuilding bases.
    """

    n_frames: int
    n_vertices: int
    n_original: int
    n_faces: int
    n_original_faces: int
    n_clusters: int
    n_planes: int
    temporal: int
    basis: int
    coder: int
    step: float
    rounding: float
    bias: float
    max_segment: int


_HEADER = struct.Struct("<IIIIIHBBBBdHHI")


def unpack_header(buf: bytes) -> Header:
    """Parse and sanity-check the HEADER section (before anything is allocated from it)."""
    if len(buf) != _HEADER.size:
        raise BitstreamError(f"header section: {len(buf)} bytes, expected {_HEADER.size}")
    v = _HEADER.unpack(buf)
    names = [f.name for f in fields(Header)]
    d = dict(zip(names, v, strict=True))
    d["rounding"] = v[11] / 65536.0
    d["bias"] = v[12] / 65536.0
    h = Header(**d)
    check = [
        (1 <= h.n_frames <= MAX_FRAMES, f"frame count {h.n_frames}"),
        (1 <= h.n_vertices <= MAX_VERTICES, f"vertex count {h.n_vertices}"),
        (h.n_vertices <= h.n_original <= MAX_VERTICES, f"input vertex count {h.n_original}"),
        (h.n_faces <= MAX_FACES, f"face count {h.n_faces}"),
        (h.n_original_faces <= MAX_FACES, f"input face count {h.n_original_faces}"),
        (h.n_frames * h.n_original * 3 <= MAX_VALUES, f"{h.n_frames} frames x {h.n_original} vertices"),
        (1 <= h.n_clusters <= min(MAX_CLUSTERS, h.n_frames), f"cluster count {h.n_clusters}"),
        (h.n_planes <= MAX_PLANES, f"plane count {h.n_planes}"),
        (h.temporal in (TEMPORAL_NONE, TEMPORAL_DCT, TEMPORAL_KLT), f"temporal transform id {h.temporal}"),
        (h.basis == BASIS_GFT_COMBINATORIAL, f"basis id {h.basis}"),
        (h.coder == CODER_BITPLANE_CONTEXT, f"coder id {h.coder}"),
        (h.step > 0 and h.step < float("inf"), f"quantization step {h.step}"),
        (1 <= h.max_segment <= MAX_VERTICES, f"max segment size {h.max_segment}"),
    ]
    for ok, what in check:
        if not ok:
            raise BitstreamError(f"header section: implausible {what}")
    return h


@dataclass(frozen=True)
class Section:
    id: int
    name: str
    offset: int  # in the file
    length: int  # declared length
    crc: int
    data: bytes  # what the file holds (shorter than ``length`` only for a truncated last section)

    @property
    def truncated(self) -> bool:
        return len(self.data) < self.length


def write_container(sections: list[tuple[int, bytes]], version: int = FORMAT_VERSION) -> bytes:
    """Magic, version, directory and ``(section_id, payload)`` sections (in file order).

    Version 1: the whole file. Version 2: the shared part; fragments, table and trailer follow
    (:class:`ContainerWriter`).
    """
    prefix = _PREFIX.pack(MAGIC, version, len(sections))
    directory = b"".join(_ENTRY.pack(sid, 0, len(p), zlib.crc32(p)) for sid, p in sections)
    dir_crc = struct.pack("<I", zlib.crc32(prefix + directory))
    return prefix + directory + dir_crc + b"".join(p for _, p in sections)


class ByteSource:
    """Random access to the bytes of a file: an in-memory buffer or a seekable binary file.

    ``read(offset, n)`` returns at most ``n`` bytes (fewer at the end of the file); ``size`` is the
    length of what is available. Files are read with ``seek`` + ``read``, so only the ranges asked
    for are read from disk; ``bytes_read`` counts them. ``name`` (the file's path, or None for bytes
    in memory) starts the decoder's error and warning messages.
    """

    def __init__(self, data_or_file, name: str | None = None):
        self.name = name
        self.bytes_read = 0
        if isinstance(data_or_file, (bytes, bytearray, memoryview)):
            self._buf = memoryview(bytes(data_or_file))
            self._fh = None
            self.size = len(self._buf)
        else:
            self._buf = None
            self._fh = data_or_file
            self._fh.seek(0, 2)
            self.size = self._fh.tell()

    def read(self, offset: int, n: int) -> bytes:
        offset = max(0, int(offset))
        n = max(0, min(int(n), self.size - offset))
        self.bytes_read += n
        if self._buf is not None:
            return bytes(self._buf[offset : offset + n])
        self._fh.seek(offset)
        return self._fh.read(n)


def read_prefix(src: ByteSource) -> tuple[int, int]:
    """Magic and version of a file: ``(version, n_sections)`` (checked)."""
    head = src.read(0, _PREFIX.size)
    if len(head) < _PREFIX.size:
        raise BitstreamError(f"not a meshlab-motion file: {src.size} bytes, too short")
    magic, version, n = _PREFIX.unpack(head)
    if magic != MAGIC:
        raise BitstreamError(f"not a meshlab-motion file (magic {magic!r}, expected {MAGIC!r})")
    if version not in READ_VERSIONS:
        raise UnsupportedVersionError(
            f"format version {version} is not supported (this build reads versions "
            f"{', '.join(map(str, READ_VERSIONS))})"
        )
    if not 1 <= n <= 64:
        raise BitstreamError(f"implausible section count {n}")
    return version, n


def read_directory(src: ByteSource) -> tuple[int, list[tuple[int, str, int, int, int]], int]:
    """The section directory: ``(version, [(id, name, offset, length, crc)], end_of_sections)``."""
    version, n = read_prefix(src)
    dir_end = _PREFIX.size + n * _ENTRY.size
    raw = src.read(0, dir_end + 4)
    if len(raw) < dir_end + 4:
        raise BitstreamError("file truncated inside the section directory")
    (dir_crc,) = struct.unpack_from("<I", raw, dir_end)
    if zlib.crc32(raw[:dir_end]) != dir_crc:
        raise BitstreamError("CRC mismatch in the section directory (corrupt file)")
    out = []
    seen = set()
    pos = dir_end + 4
    for i in range(n):
        sid, _flags, length, crc = _ENTRY.unpack_from(raw, _PREFIX.size + i * _ENTRY.size)
        name = SECTION_NAMES_BY_ID.get(sid, f"#{sid}")
        if sid in seen:
            raise BitstreamError(f"section {name} appears twice")
        seen.add(sid)
        out.append((sid, name, pos, length, crc))
        pos += length
    return version, out, pos


def read_container(data, *, allow_truncated_last: bool = True) -> dict[int, Section]:
    """Parse the container and verify CRCs.

    Returns
    -------
    dict section id -> Section
        Every section in the file, in file order. Version 1: when the file is cut short inside its
        last section and ``allow_truncated_last`` is true, that section's ``data`` is the prefix
        present (its CRC cannot be checked: the coder's per-chunk CRCs are). Version 2: the shared
        sections only (every one complete); the fragments after them are read by the decoder.

    Raises
    ------
    BitstreamError
        Not an .mmc file, truncated before the last section, CRC mismatch (naming the section).
    UnsupportedVersionError
        A format version this build does not read.
    """
    src = data if isinstance(data, ByteSource) else ByteSource(data)
    version, entries, end = read_directory(src)
    out: dict[int, Section] = {}
    v1 = version == VERSION_1
    for i, (sid, name, pos, length, crc) in enumerate(entries):
        chunk = src.read(pos, length)
        last = i == len(entries) - 1
        if len(chunk) < length:
            if not (v1 and last and allow_truncated_last):
                raise BitstreamError(
                    f"file truncated in section {name} ({len(chunk)} of {length} bytes present)"
                )
        elif zlib.crc32(chunk) != crc:
            raise BitstreamError(f"CRC mismatch in section {name} (corrupt file)")
        out[sid] = Section(sid, name, pos, length, crc, chunk)
    if v1:
        if end < src.size:
            raise BitstreamError(f"{src.size - end} unexpected bytes after the last section")
        required, known = SECTION_ORDER, SECTION_ORDER
    else:
        required, known = REQUIRED_V2, SECTION_ORDER_V2
    for sid in out:
        if sid not in known:
            raise BitstreamError(f"unknown section {out[sid].name} in a version-{version} file")
    for sid in required:
        if sid not in out:
            raise BitstreamError(f"missing section {SECTION_NAMES_BY_ID[sid]}")
    return out


# ---------------------------------------------------------------------------------------------------
# version 2: sequence header, fragment records, fragment table, trailer
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SequenceHeader:
    """The HEADER section of a version-2 file: counts shared by every fragment.

    Attributes
    ----------
    n_frames, n_vertices, n_original, n_faces, n_original_faces : int
        F, N (cleaned), N0 (input), M (cleaned), M0 (input).
    n_fragments : int
        Temporal fragments (each decodable on its own, see :class:`FragmentHead`).
    n_segmentations : int
        Spatial segmentations in the LABELS section (each fragment uses one).
    basis, coder : int
        ``BASIS_*`` spatial transform and ``CODER_*`` coefficient coder of every fragment.
    max_segment : int
        Largest segment allowed when rebuilding bases.
    max_fragment : int
        Frames of the longest fragment (``max_fragment * n_original * 3 <= MAX_VALUES``).
    n_shapes : int
        Rows of the SHAPES section (0 when absent).
    flags : int
        ``FLAG_*`` bits (version 4; 0 before).
    """

    n_frames: int
    n_vertices: int
    n_original: int
    n_faces: int
    n_original_faces: int
    n_fragments: int
    n_segmentations: int
    basis: int
    coder: int
    max_segment: int
    max_fragment: int
    n_shapes: int
    flags: int = 0


_HEADER_V2 = struct.Struct("<IIIIIIHBBIIHH")


def pack_sequence_header(h: SequenceHeader) -> bytes:
    return _HEADER_V2.pack(*(getattr(h, f.name) for f in fields(SequenceHeader)))


def unpack_sequence_header(buf: bytes) -> SequenceHeader:
    """Parse and sanity-check a version-2 HEADER section (before anything is allocated from it)."""
    if len(buf) != _HEADER_V2.size:
        raise BitstreamError(f"header section: {len(buf)} bytes, expected {_HEADER_V2.size}")
    h = SequenceHeader(*_HEADER_V2.unpack(buf))
    check = [
        (1 <= h.n_frames <= MAX_FRAMES_V2, f"frame count {h.n_frames}"),
        (1 <= h.n_vertices <= MAX_VERTICES, f"vertex count {h.n_vertices}"),
        (h.n_vertices <= h.n_original <= MAX_VERTICES, f"input vertex count {h.n_original}"),
        (h.n_faces <= MAX_FACES, f"face count {h.n_faces}"),
        (h.n_original_faces <= MAX_FACES, f"input face count {h.n_original_faces}"),
        (1 <= h.n_fragments <= h.n_frames, f"fragment count {h.n_fragments}"),
        (1 <= h.n_segmentations <= MAX_SEGMENTATIONS, f"segmentation count {h.n_segmentations}"),
        (h.basis == BASIS_GFT_COMBINATORIAL, f"basis id {h.basis}"),
        (h.coder == CODER_BITPLANE_CONTEXT, f"coder id {h.coder}"),
        (1 <= h.max_segment <= MAX_VERTICES, f"max segment size {h.max_segment}"),
        (1 <= h.max_fragment <= h.n_frames, f"longest fragment {h.max_fragment}"),
        (
            h.max_fragment * h.n_original * 3 <= MAX_VALUES,
            f"fragment of {h.max_fragment} frames x {h.n_original} vertices",
        ),
        (h.n_shapes <= MAX_SHAPES, f"shape count {h.n_shapes}"),
        (h.flags & ~HEADER_FLAGS == 0, f"flags {h.flags}"),
    ]
    for ok, what in check:
        if not ok:
            raise BitstreamError(f"header section: implausible {what}")
    return h


@dataclass(frozen=True)
class FragmentHead:
    """The fixed head of a fragment record (version 2).

    A fragment record is ``head | side | chunks``: ``side`` (``side_length`` bytes) holds the
    fragment's shape weights, temporal basis and coefficient index, ``chunks`` (``coeff_length``
    bytes) its bit-plane chunks, top plane first. ``side_crc`` is the CRC32 of the head's bytes
    before it and of the side block; every chunk has its own CRC32 in the index.
    """

    index: int
    first_frame: int
    n_frames: int
    step: float
    rounding: float
    bias: float
    n_planes: int
    temporal: int
    segmentation: int
    n_shapes: int
    side_length: int
    coeff_length: int
    side_crc: int = 0
    weights: int = WEIGHTS_SECOND_DIFFERENCES  # shape weights coding (WEIGHTS_*; version 3)
    geometry: int = GEOMETRY_COMBINATORIAL  # spatial basis of rows 1.. (GEOMETRY_*; version 4)

    @property
    def length(self) -> int:
        """Bytes of the whole record."""
        return FRAGMENT_HEAD_SIZE + self.side_length + self.coeff_length

    @property
    def stop(self) -> int:
        return self.first_frame + self.n_frames


_FRAG_HEAD = struct.Struct("<4sIIIdHHBBBBHHIII")
FRAGMENT_HEAD_SIZE = _FRAG_HEAD.size


def header_fraction(x: float) -> float:
    """``x`` as a fragment head (or the SHAPES section) stores it, a multiple of 2**-16 (the quantizer's
    rounding and bias): the value encoder and decoder both use."""
    return round(float(x) * 65536) / 65536


def _head_fields(h: FragmentHead) -> tuple:
    return (
        FRAGMENT_MAGIC,
        h.index,
        h.first_frame,
        h.n_frames,
        h.step,
        int(round(h.rounding * 65536)) & 0xFFFF,
        int(round(h.bias * 65536)) & 0xFFFF,
        h.n_planes,
        h.temporal,
        h.weights,
        h.geometry,
        h.segmentation,
        h.n_shapes,
        h.side_length,
        h.coeff_length,
    )


def pack_fragment(h: FragmentHead, side: bytes, chunks: bytes) -> bytes:
    """A whole fragment record; ``side_crc`` is computed here."""
    head = _FRAG_HEAD.pack(*_head_fields(h), 0)[:-4]
    crc = zlib.crc32(side, zlib.crc32(head))
    return head + struct.pack("<I", crc) + side + chunks


def unpack_fragment_head(buf: bytes, what: str) -> FragmentHead:
    """Parse and sanity-check a fragment head (the CRC is checked with the side block)."""
    if len(buf) < FRAGMENT_HEAD_SIZE:
        raise BitstreamError(f"{what}: truncated head ({len(buf)} of {FRAGMENT_HEAD_SIZE} bytes)")
    v = _FRAG_HEAD.unpack_from(buf, 0)
    if v[0] != FRAGMENT_MAGIC:
        raise BitstreamError(f"{what}: not a fragment record (magic {v[0]!r})")
    if v[10] not in GEOMETRIES:
        raise BitstreamError(f"{what}: unknown geometry mode {v[10]}")
    if v[9] not in WEIGHTS_CODINGS:
        raise BitstreamError(f"{what}: unknown shape weights coding {v[9]}")
    h = FragmentHead(
        index=v[1],
        first_frame=v[2],
        n_frames=v[3],
        step=v[4],
        rounding=v[5] / 65536.0,
        bias=v[6] / 65536.0,
        n_planes=v[7],
        temporal=v[8],
        segmentation=v[11],
        n_shapes=v[12],
        side_length=v[13],
        coeff_length=v[14],
        side_crc=v[15],
        weights=v[9],
        geometry=v[10],
    )
    check = [
        (h.n_frames >= 1, f"frame count {h.n_frames}"),
        (h.n_planes <= MAX_PLANES, f"plane count {h.n_planes}"),
        (h.temporal in (TEMPORAL_NONE, TEMPORAL_DCT, TEMPORAL_KLT), f"temporal transform id {h.temporal}"),
        (h.step > 0 and h.step < float("inf"), f"quantization step {h.step}"),
        (h.n_shapes <= MAX_SHAPES, f"shape count {h.n_shapes}"),
        (
            h.temporal != TEMPORAL_KLT or h.n_frames <= MAX_KLT_FRAMES,
            f"KLT fragment of {h.n_frames} frames (at most {MAX_KLT_FRAMES})",
        ),
    ]
    for ok, name in check:
        if not ok:
            raise BitstreamError(f"{what}: implausible {name}")
    return h


def check_fragment_side(buf: bytes, h: FragmentHead, what: str) -> None:
    """Verify ``side_crc`` over the head's bytes and the side block ``buf``."""
    head = buf[: FRAGMENT_HEAD_SIZE - 4]
    side = buf[FRAGMENT_HEAD_SIZE : FRAGMENT_HEAD_SIZE + h.side_length]
    if len(side) < h.side_length:
        raise BitstreamError(f"{what}: truncated side information")
    if zlib.crc32(side, zlib.crc32(head)) != h.side_crc:
        raise BitstreamError(f"CRC mismatch in {what} (head or side information)")


@dataclass(frozen=True)
class FragmentEntry:
    """One row of the fragment table."""

    first_frame: int
    n_frames: int
    offset: int
    length: int
    crc: int
    segmentation: int = 0

    @property
    def stop(self) -> int:
        return self.first_frame + self.n_frames


_TABLE_ENTRY = struct.Struct("<IIQIIHH")
TABLE_ENTRY_SIZE = _TABLE_ENTRY.size
_TRAILER = struct.Struct("<QII4s")
TRAILER_SIZE = _TRAILER.size


def pack_table(entries: list[FragmentEntry]) -> bytes:
    return struct.pack("<I", len(entries)) + b"".join(
        _TABLE_ENTRY.pack(e.first_frame, e.n_frames, e.offset, e.length, e.crc, e.segmentation, 0)
        for e in entries
    )


def unpack_table(buf: bytes, h: SequenceHeader, first_offset: int, table_offset: int) -> list[FragmentEntry]:
    """Parse and check the fragment table against the header and the file layout."""
    what = "fragment table"
    if len(buf) < 4:
        raise BitstreamError(f"{what}: truncated")
    (n,) = struct.unpack_from("<I", buf, 0)
    if n != h.n_fragments or len(buf) != 4 + n * _TABLE_ENTRY.size:
        raise BitstreamError(
            f"{what}: {n} entries in {len(buf)} bytes, header says {h.n_fragments} fragments"
        )
    out = []
    frame, pos = 0, first_offset
    for k in range(n):
        *v, reserved = _TABLE_ENTRY.unpack_from(buf, 4 + k * _TABLE_ENTRY.size)
        e = FragmentEntry(*v)
        if reserved or e.segmentation >= h.n_segmentations:
            raise BitstreamError(f"{what}: fragment {k} uses segmentation {e.segmentation}")
        if e.first_frame != frame or not 1 <= e.n_frames <= h.max_fragment:
            raise BitstreamError(f"{what}: fragment {k} covers frames {e.first_frame}+{e.n_frames}")
        if e.offset != pos or e.length < FRAGMENT_HEAD_SIZE:
            raise BitstreamError(f"{what}: fragment {k} at offset {e.offset}, length {e.length}")
        frame, pos = e.stop, e.offset + e.length
        out.append(e)
    if frame != h.n_frames or pos != table_offset:
        raise BitstreamError(f"{what}: fragments cover {frame} of {h.n_frames} frames, end at {pos}")
    return out


def pack_trailer(table_offset: int, table: bytes) -> bytes:
    return _TRAILER.pack(table_offset, len(table), zlib.crc32(table), TRAILER_MAGIC)


def unpack_trailer(buf: bytes, size: int) -> tuple[int, int, int] | None:
    """``(table_offset, table_length, table_crc)`` of a complete file, or None when the last bytes
    are not a plausible trailer (a file cut short)."""
    if len(buf) != TRAILER_SIZE:
        return None
    off, length, crc, magic = _TRAILER.unpack(buf)
    if magic != TRAILER_MAGIC or off + length + TRAILER_SIZE != size:
        return None
    return off, length, crc


class ContainerWriter:
    """Writes a version-2 file as it goes: shared sections first, then each fragment record as it is
    appended, the fragment table and the trailer on :meth:`finish`.

    Parameters
    ----------
    out : binary file object
        Written sequentially (no seek needed: a pipe works).
    sections : list of (section id, bytes)
        The shared sections, HEADER first.
    version : int
        ``FORMAT_VERSION`` (6; older versions are only read).
    """

    def __init__(self, out, sections: list[tuple[int, bytes]], version: int = FORMAT_VERSION):
        self.out = out
        self.entries: list[FragmentEntry] = []
        head = write_container(sections, version)
        out.write(head)
        self.pos = len(head)
        self.shared_bytes = len(head)
        self.next_frame = 0

    def add(self, first_frame: int, n_frames: int, record: bytes, segmentation: int = 0) -> FragmentEntry:
        if first_frame != self.next_frame:
            raise ValueError(f"fragment starts at frame {first_frame}, expected {self.next_frame}")
        e = FragmentEntry(first_frame, n_frames, self.pos, len(record), zlib.crc32(record), segmentation)
        self.out.write(record)
        self.pos += len(record)
        self.next_frame += n_frames
        self.entries.append(e)
        return e

    def finish(self) -> int:
        """Write the table and the trailer; returns the file's size."""
        table = pack_table(self.entries)
        self.out.write(table + pack_trailer(self.pos, table))
        self.pos += len(table) + TRAILER_SIZE
        return self.pos
