"""A check of an Ogawa file's structure (the container of Alembic archives), before the C++ reader sees it.

Alembic's Ogawa reader trusts the offsets and counts it reads: a damaged file can make it read past
its buffers or follow a pointer to nowhere, which kills the process (a segfault cannot be caught).
:func:`check_ogawa` walks the container as Alembic's ``lib/Alembic/Ogawa`` lays it out and raises one
``SequenceError`` line naming the file and the first fault:

- header (16 bytes): ``b"Ogawa"``, a frozen byte (``0xff`` once the writer closed the file; ``0x00``
  while it is written), a version (big-endian ``uint16``, 1) and the root group's offset
  (little-endian ``uint64``);
- group: a child count ``n`` (``uint64``, at least 1: the writer stores a group without children as
  offset 0) and ``n`` child offsets; an offset with the high bit set is a data block, 0 is the empty
  group and ``2**63`` the empty data;
- data block: a size (``uint64``) and that many bytes.

Every group and data block must lie inside the file, a group's children must not lead back to it
(no cycles; a group may be shared), and, for what Alembic's archive reader (AbcCoreOgawa) expects of
the root: at least six children, 0, 1, 3, 4, 5 data and 2 a group. The walk visits each group once;
a group's children are checked together (numpy over the child offsets), so the cost is a small
fraction of reading the archive.
"""

from __future__ import annotations

import numpy as np

from ..errors import SequenceError

DATA_BIT = np.uint64(1 << 63)
HEADER = 16
OGAWA_VERSION = 1


def _u64(buf: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The little-endian ``uint64`` at each byte offset ``at`` (all inside ``buf``)."""
    return buf[at[:, None] + np.arange(8)].view("<u8").ravel()


def check_ogawa(data, name: str) -> None:
    """Raise ``SequenceError`` (``"<name>: damaged Alembic archive: ..."``) unless ``data`` (the file's
    bytes: ``bytes`` or a read-only ``np.memmap``) is a structurally sound, finished Ogawa file (see the
    module docstring)."""

    def fail(what: str, kind: str = "damaged Alembic archive"):
        raise SequenceError(f"{name}: {kind}: {what}")

    alien = "cannot open as Alembic"  # not an Ogawa file at all

    buf = np.frombuffer(data, dtype=np.uint8) if len(data) else np.zeros(0, np.uint8)
    size = int(buf.size)
    head = bytes(buf[:HEADER])
    if size < HEADER or head[:5] != b"Ogawa":
        if head[1:4] == b"HDF":
            fail("an HDF5 archive (Alembic's old back end); only Ogawa archives are read", alien)
        if size >= 5 and head[:5] == b"Ogawa":
            fail(f"{size} bytes, shorter than the 16-byte Ogawa header")
        fail(f"not an Ogawa archive ({size} bytes, no 'Ogawa' magic)", alien)
    if head[5] != 0xFF:
        fail("not finished (the header's frozen byte is not set: its writer did not close it)")
    version = (head[6] << 8) | head[7]
    if version != OGAWA_VERSION:
        fail(f"Ogawa version {version}, only version {OGAWA_VERSION} is read", alien)
    root = int(_u64(buf, np.array([8]))[0])
    if not HEADER <= root <= size - 16:
        fail(f"root group offset {root} is outside the file ({size} bytes)")

    state: dict[int, int] = {}  # group offset -> 1 while on the walk's path, 2 when checked
    children_of: dict[int, np.ndarray] = {}

    def group_children(pos: int) -> np.ndarray:
        if pos + 8 > size:
            fail(f"group at byte {pos} is outside the file ({size} bytes)")
        n = int(_u64(buf, np.array([pos]))[0])
        if n == 0:
            fail(f"group at byte {pos} has no children")
        if n > (size - pos - 8) // 8:
            fail(f"group at byte {pos} has {n} children, more than the file holds")
        kids = buf[pos + 8 : pos + 8 + 8 * n].view("<u8")
        is_data = (kids & DATA_BIT) != 0
        at = (kids & ~DATA_BIT)[is_data]
        at = at[at != 0].astype(np.int64)
        if at.size:
            bad = (at < HEADER) | (at > size - 8)
            if bad.any():
                fail(f"group at byte {pos}: data offset {int(at[bad][0])} is outside the file ({size} bytes)")
            lengths = _u64(buf, at)
            room = (size - 8 - at).astype(np.uint64)
            over = lengths > room
            if over.any():
                j = int(np.flatnonzero(over)[0])
                fail(f"data at byte {int(at[j])} says {int(lengths[j])} bytes, the file ends "
                     f"{int(room[j])} bytes after it")
        groups = kids[~is_data]
        groups = groups[groups != 0].astype(np.int64)
        bad = (groups < HEADER) | (groups > size - 16)
        if bad.any():
            fail(f"group at byte {pos}: child group offset {int(groups[bad][0])} is outside the file")
        return groups

    stack = [(root, 0)]
    while stack:  # iterative depth-first walk; state 1 = on the current path (a cycle if met again)
        pos, k = stack[-1]
        if k == 0:
            if state.get(pos) == 1:
                fail(f"group at byte {pos} contains itself (a cycle of group offsets)")
            state[pos] = 1
            children_of[pos] = group_children(pos)
        kids = children_of[pos]
        if k < kids.size:
            stack[-1] = (pos, k + 1)
            child = int(kids[k])
            seen = state.get(child)
            if seen == 1:
                fail(f"group at byte {pos} leads back to group {child} (a cycle of group offsets)")
            if seen is None:
                stack.append((child, 0))
        else:
            state[pos] = 2
            children_of.pop(pos)
            stack.pop()

    top = buf[root + 8 : root + 8 + 8 * 6].view("<u8") if _u64(buf, np.array([root]))[0] >= 6 else None
    if top is None or not (
        all(int(top[j]) & (1 << 63) for j in (0, 1, 3, 4, 5)) and not int(top[2]) & (1 << 63)
    ):
        fail("its root group is not an Alembic archive's (version, file version, objects, metadata, "
             "time samplings, indexed metadata)")
