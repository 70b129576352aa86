"""Structure-aware forgeries of version-2 ``.mmc`` files, for the corruption and fuzz tests.

:func:`parse` splits a file into its parts (shared sections, fragment records with their head fields,
side block and chunks, fragment table); change any of them and :func:`build` writes the file back with
every CRC recomputed (sections, directory, each record's side CRC and chunk CRCs, the table's entries,
the trailer), so a forgery gets past the CRCs and reaches the checks behind them. A field set to a
value (``head["n_frames"] = 2**20``) is written as given; lengths, offsets and CRCs left alone are
recomputed from the parts.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from meshlab_motion.codec import bitstream as B
from meshlab_motion.codec.entropy import read_uvarints, write_uvarints
from meshlab_motion.codec.records import read_temporal_block, read_weights

HEAD = struct.Struct("<4sIIIdHHBBBBHHIII")
HEAD_FIELDS = (
    "magic", "index", "first_frame", "n_frames", "step", "rounding", "bias", "n_planes", "temporal",
    "reserved0", "reserved1", "segmentation", "n_shapes", "side_length", "coeff_length", "side_crc",
)
SEQ = struct.Struct("<IIIIIIHBBIIHH")
SEQ_FIELDS = tuple(f.name for f in dataclasses.fields(B.SequenceHeader))
TABLE_FIELDS = ("first_frame", "n_frames", "offset", "length", "crc", "segmentation", "reserved")


@dataclass
class Record:
    """One fragment record: head fields (``HEAD_FIELDS``), side block, chunks.

    ``crc_at`` is where the chunk CRCs start in ``side`` and ``lengths`` the chunk lengths (top plane
    first), so :func:`build` can recompute the CRCs of changed chunks.
    """

    head: dict
    side: bytearray
    chunks: bytearray
    lengths: list
    crc_at: int
    forced: set = field(default_factory=set)  # head fields set by hand (not recomputed)
    tail: bytearray = field(default_factory=bytearray)  # version 5: the blocks after the chunks (motion,
    # frame corrections)


@dataclass
class File:
    sections: list  # [id, bytearray] in file order
    records: list  # Record
    table: list  # dict per entry (TABLE_FIELDS)
    forced_table: set = field(default_factory=set)  # (k, field) set by hand
    table_count: int | None = None  # the table's n, when forged
    trailer: dict = field(default_factory=dict)  # offset / length / crc / magic set by hand
    appended: bytes = b""
    version: int = B.FORMAT_VERSION  # the prefix's (the directory CRC covers it)

    def section(self, sid: int) -> bytearray:
        return next(p for i, p in self.sections if i == sid)

    @property
    def header(self) -> dict:
        return dict(zip(SEQ_FIELDS, SEQ.unpack(bytes(self.section(B.SECTION_HEADER))), strict=True))

    def set_header(self, **values) -> None:
        h = self.header
        h.update(values)
        self.section(B.SECTION_HEADER)[:] = SEQ.pack(*(h[k] for k in SEQ_FIELDS))

    def set_head(self, k: int, **values) -> None:
        self.records[k].head.update(values)
        self.records[k].forced |= set(values)

    def set_entry(self, k: int, **values) -> None:
        self.table[k].update(values)
        self.forced_table |= {(k, f) for f in values}


def _side_layout(side: bytes, head: dict, n_frames: int) -> tuple[list, int]:
    """Chunk lengths and the offset of the chunk CRCs in a side block (``n_frames``: the file's)."""
    pos = 0
    T = head["n_frames"]
    if head["n_shapes"]:
        _, pos = read_weights(
            side, pos, T, head["n_shapes"], "side", head["reserved0"], head["first_frame"], n_frames
        )
    if head["temporal"] == B.TEMPORAL_KLT:
        *_, pos = read_temporal_block(side, pos, T, 24, "side")
    if head["reserved1"] == B.GEOMETRY_EDGE_LENGTH:  # version 4: row 0's step and plane
        pos += 9
    (_, nlev), pos = read_uvarints(side, 2, pos)
    pos += int(nlev)
    lengths, pos = read_uvarints(side, head["n_planes"], pos)
    return [int(n) for n in lengths], pos


def parse(data: bytes) -> File:
    """The parts of a complete version-2 file."""
    src = B.ByteSource(data)
    sections = B.read_container(src)
    last = list(sections.values())[-1]
    pos = last.offset + last.length
    off, length, _ = B.unpack_trailer(data[-B.TRAILER_SIZE :], len(data))
    records = []
    seq = SEQ.unpack(sections[B.SECTION_HEADER].data)
    flags, n_frames = seq[SEQ_FIELDS.index("flags")], seq[SEQ_FIELDS.index("n_frames")]
    while pos < off:
        head = dict(zip(HEAD_FIELDS, HEAD.unpack_from(data, pos), strict=True))
        H = B.FRAGMENT_HEAD_SIZE
        side = data[pos + H : pos + H + head["side_length"]]
        chunks = data[pos + H + head["side_length"] : pos + H + head["side_length"] + head["coeff_length"]]
        lengths, crc_at = _side_layout(side, head, n_frames)
        pos += H + head["side_length"] + head["coeff_length"]
        start = pos
        for flag in (B.FLAG_MOTION, B.FLAG_FRAME_CORRECTIONS):  # version 5: the motion block, the corrections
            if flags & flag:  # each a blob
                (n,), end = read_uvarints(data, 1, pos)
                pos = end + int(n)
        tail = data[start:pos]
        rec = Record(head, bytearray(side), bytearray(chunks), lengths, crc_at, tail=bytearray(tail))
        records.append(rec)
    (n,) = struct.unpack_from("<I", data, off)
    table = [
        dict(zip(TABLE_FIELDS, struct.unpack_from("<IIQIIHH", data, off + 4 + 28 * k), strict=True))
        for k in range(n)
    ]
    version = B.read_prefix(src)[0]
    return File([[s.id, bytearray(s.data)] for s in sections.values()], records, table, version=version)


def _record_bytes(r: Record) -> bytes:
    h = dict(r.head)
    side = bytearray(r.side)
    if r.crc_at + 4 * sum(1 for n in r.lengths if n) <= len(side):  # chunk CRCs of the chunks as they are
        pos, k = 0, 0
        for n in r.lengths:
            if n:
                struct.pack_into("<I", side, r.crc_at + 4 * k, zlib.crc32(bytes(r.chunks[pos : pos + n])))
                k += 1
            pos += n
    for name, value in (("side_length", len(side)), ("coeff_length", len(r.chunks))):
        if name not in r.forced:
            h[name] = value
    head = HEAD.pack(*(h[k] for k in HEAD_FIELDS))
    if "side_crc" not in r.forced:
        crc = zlib.crc32(bytes(side), zlib.crc32(head[: B.FRAGMENT_HEAD_SIZE - 4]))
        head = head[:-4] + struct.pack("<I", crc)
    return head + bytes(side) + bytes(r.chunks) + bytes(r.tail)


def build(f: File) -> bytes:
    """The file of ``f``'s parts, every CRC, length and offset recomputed unless set by hand."""
    out = bytearray(B.write_container([(i, bytes(p)) for i, p in f.sections], f.version))
    entries = []
    for k, r in enumerate(f.records):
        rec = _record_bytes(r)
        e = dict(f.table[k]) if k < len(f.table) else {"first_frame": 0, "n_frames": 0, "segmentation": 0}
        e.setdefault("reserved", 0)
        auto = {"offset": len(out), "length": len(rec), "crc": zlib.crc32(rec)}
        auto.update(
            first_frame=int(r.head["first_frame"]), n_frames=int(r.head["n_frames"]),
            segmentation=int(r.head["segmentation"]),
        )
        for name, value in auto.items():
            if (k, name) not in f.forced_table:
                e[name] = value
        entries.append(e)
        out += rec
    table_offset = len(out)
    n = len(entries) if f.table_count is None else f.table_count
    table = struct.pack("<I", n) + b"".join(
        struct.pack("<IIQIIHH", *(int(e[k]) for k in TABLE_FIELDS)) for e in entries
    )
    out += table
    tr = {"offset": table_offset, "length": len(table), "crc": zlib.crc32(table), "magic": B.TRAILER_MAGIC}
    tr.update(f.trailer)
    out += struct.pack("<QII4s", tr["offset"], tr["length"], tr["crc"], tr["magic"])
    return bytes(out) + f.appended


def flip(buf: bytearray, rng: np.random.Generator, n: int = 1) -> None:
    """Flip ``n`` random bits of ``buf`` in place."""
    for _ in range(n):
        if buf:
            buf[int(rng.integers(len(buf)))] ^= 1 << int(rng.integers(8))


#: Values a forged count is set to (each beyond what the small files carry).
BIG = (2**16, 2**20, 2**24, 2**28, 2**31, 2**32 - 1, 2**40)


def splice_varint(part: bytearray, rng: np.random.Generator) -> None:
    """Replace one varint of ``part`` (one starting at a random varint boundary: offset 0 or after a
    byte below 0x80) by a large value of :data:`BIG`: a forged count, length or size in a section,
    side block or tail whose grammar the forger need not know."""
    if not part:
        return
    arr = np.frombuffer(bytes(part), dtype=np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(arr < 0x80) + 1])
    starts = starts[starts < len(part)]
    at = int(starts[rng.integers(starts.size)])
    ends = np.flatnonzero(arr[at:] < 0x80)
    if not ends.size:
        return
    part[at : at + int(ends[0]) + 1] = write_uvarints([int(rng.choice(BIG))])


def stretch_fragment(f: File, k: int, T: int) -> None:
    """Fragment ``k`` says ``T`` frames, with the table, the later fragments' first frames and the
    header's frame count and longest fragment to agree (a forgery consistent everywhere but in the
    fragment's own coded bytes)."""
    r = f.records[k]
    shift = T - r.head["n_frames"]
    f.set_head(k, n_frames=T)
    f.set_entry(k, n_frames=T)
    for j, later in enumerate(f.records[k + 1 :], k + 1):
        f.set_head(j, first_frame=later.head["first_frame"] + shift)
    h = f.header
    f.set_header(n_frames=h["n_frames"] + shift, max_fragment=max(h["max_fragment"], T))
