"""The ``.mmc`` container: magic, version, section directory with lengths and CRC32s, header record.

Layout (all integers little-endian; see ``docs/bitstream.md``)::

    magic        4 bytes  b"MMC\\x1a"
    version      u16      FORMAT_VERSION
    n_sections   u16
    directory    n_sections x (id u16, flags u16, length u32, crc32 u32)
    dir_crc      u32      CRC32 of the 8 bytes before the directory and of the directory
    sections     their bytes, in directory order, back to back

The last section (COEFFICIENTS) may be cut short: :func:`read_container` then reports it as truncated
instead of failing, so the decoder can decode the complete chunks it holds (progressive decoding).
A cut anywhere before it, a bad CRC, an unknown version or a forged count raises ``BitstreamError``.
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
FORMAT_VERSION = 2
#: Versions this build reads (version 1: no attributes section).
READABLE_VERSIONS = (1, 2)

SECTION_HEADER = 1
SECTION_NAMES = 2
SECTION_CONNECTIVITY = 3
SECTION_CLEANING = 4
SECTION_LABELS = 5
SECTION_INDEX = 6
SECTION_COEFFICIENTS = 7
SECTION_TEMPORAL = 8
SECTION_ATTRIBUTES = 9  # version 2: polygons, UVs, normal layout, colours, statements, materials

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
}
#: Sections every version-1 file holds, in this order.
SECTION_ORDER_V1 = (
    SECTION_HEADER,
    SECTION_NAMES,
    SECTION_CONNECTIVITY,
    SECTION_CLEANING,
    SECTION_LABELS,
    SECTION_TEMPORAL,
    SECTION_INDEX,
    SECTION_COEFFICIENTS,
)
#: Sections every version-2 file holds, in this order (the attributes section may be empty).
SECTION_ORDER = (
    SECTION_HEADER,
    SECTION_NAMES,
    SECTION_CONNECTIVITY,
    SECTION_CLEANING,
    SECTION_ATTRIBUTES,
    SECTION_LABELS,
    SECTION_TEMPORAL,
    SECTION_INDEX,
    SECTION_COEFFICIENTS,
)
SECTION_ORDERS = {1: SECTION_ORDER_V1, 2: SECTION_ORDER}

TEMPORAL_NONE = 0  # coefficients coded frame by frame
TEMPORAL_DCT = 1  # orthonormal DCT-II along time inside each temporal cluster
TEMPORAL_KLT = 2  # per-cluster temporal PCA basis, sent quantized in the TEMPORAL section

BASIS_GFT_COMBINATORIAL = 1  # gft.segment_bases: eigenvectors of L = D - A per segment

CODER_BITPLANE_CONTEXT = 1  # bitplane.py context model, version 1

NAMES_PATTERN = 0  # prefix + counter (+ zero padding) + suffix
NAMES_LIST = 1  # zlib-compressed, newline-separated UTF-8

# Sanity limits checked before any allocation (a forged header must not exhaust memory).
MAX_FRAMES = 1 << 20
MAX_VERTICES = 1 << 24
MAX_FACES = 1 << 26
MAX_VALUES = 1 << 28  # frames * vertices * 3 doubles held by the decoder
MAX_CLUSTERS = 4096
MAX_PLANES = 60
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


def pack_header(h: Header) -> bytes:
    return _HEADER.pack(
        h.n_frames,
        h.n_vertices,
        h.n_original,
        h.n_faces,
        h.n_original_faces,
        h.n_clusters,
        h.n_planes,
        h.temporal,
        h.basis,
        h.coder,
        h.step,
        int(round(h.rounding * 65536)) & 0xFFFF,
        int(round(h.bias * 65536)) & 0xFFFF,
        h.max_segment,
    )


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


def write_container(sections: list[tuple[int, bytes]]) -> bytes:
    """Assemble a file from ``(section_id, payload)`` pairs (in file order)."""
    prefix = _PREFIX.pack(MAGIC, FORMAT_VERSION, len(sections))
    directory = b"".join(_ENTRY.pack(sid, 0, len(p), zlib.crc32(p)) for sid, p in sections)
    dir_crc = struct.pack("<I", zlib.crc32(prefix + directory))
    return prefix + directory + dir_crc + b"".join(p for _, p in sections)


def container_version(data: bytes) -> int:
    """The format version in a file's prefix (checked by :func:`read_container`)."""
    return int(_PREFIX.unpack_from(bytes(data[: _PREFIX.size]), 0)[1]) if len(data) >= _PREFIX.size else 0


def read_container(data: bytes, *, allow_truncated_last: bool = True) -> dict[int, Section]:
    """Parse the container and verify CRCs.

    Returns
    -------
    dict section id -> Section
        Every section in the file, in file order. When the file is cut short inside its last
        section and ``allow_truncated_last`` is true, that section's ``data`` is the prefix present
        (its CRC cannot be checked: the coder's per-chunk CRCs are).

    Raises
    ------
    BitstreamError
        Not an .mmc file, truncated before the last section, CRC mismatch (naming the section).
    UnsupportedVersionError
        A format version this build does not read.
    """
    data = bytes(data)
    if len(data) < _PREFIX.size:
        raise BitstreamError(f"not a meshlab-motion file: {len(data)} bytes, too short")
    magic, version, n = _PREFIX.unpack_from(data, 0)
    if magic != MAGIC:
        raise BitstreamError(f"not a meshlab-motion file (magic {magic!r}, expected {MAGIC!r})")
    if version not in READABLE_VERSIONS:
        raise UnsupportedVersionError(
            f"format version {version} is not supported (this build reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))})"
        )
    if not 1 <= n <= 64:
        raise BitstreamError(f"implausible section count {n}")
    dir_end = _PREFIX.size + n * _ENTRY.size
    if len(data) < dir_end + 4:
        raise BitstreamError("file truncated inside the section directory")
    (dir_crc,) = struct.unpack_from("<I", data, dir_end)
    if zlib.crc32(data[:dir_end]) != dir_crc:
        raise BitstreamError("CRC mismatch in the section directory (corrupt file)")
    out: dict[int, Section] = {}
    pos = dir_end + 4
    for i in range(n):
        sid, _flags, length, crc = _ENTRY.unpack_from(data, _PREFIX.size + i * _ENTRY.size)
        name = SECTION_NAMES_BY_ID.get(sid, f"#{sid}")
        if sid in out:
            raise BitstreamError(f"section {name} appears twice")
        chunk = data[pos : pos + length]
        last = i == n - 1
        if len(chunk) < length:
            if not (last and allow_truncated_last):
                raise BitstreamError(
                    f"file truncated in section {name} ({len(chunk)} of {length} bytes present)"
                )
        elif zlib.crc32(chunk) != crc:
            raise BitstreamError(f"CRC mismatch in section {name} (corrupt file)")
        out[sid] = Section(sid, name, pos, length, crc, chunk)
        pos += length
    if pos < len(data):
        raise BitstreamError(f"{len(data) - pos} unexpected bytes after the last section")
    for sid in SECTION_ORDERS[version]:
        if sid not in out:
            raise BitstreamError(f"missing section {SECTION_NAMES_BY_ID[sid]}")
    return out
