"""Seeded damaged Alembic (Ogawa) archives, and a reader run that survives a crash of the C++ library.

:func:`ogawa_nodes` walks an Ogawa file (independently of the reader's own check) into its groups and
data blocks; :func:`damaged` makes ``(label, bytes)`` variants of a good archive from a seed:
truncations at many offsets, bit flips, runs of bytes set to 0xFF or 0, and forged Ogawa fields (a
group's child count, a child offset pointed elsewhere, a data block's size, the root offset, the
header's frozen byte and version). :func:`read_isolated` reads one file with ``load.read_raw`` in a
forked child process with its stderr captured, so a segfault or abort is an outcome, not a dead test
run.
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

DATA_BIT = 1 << 63


def ogawa_nodes(data: bytes) -> tuple[list[tuple[int, list[int]]], list[tuple[int, int]]]:
    """``(groups, datas)`` of a well-formed Ogawa file: ``groups`` as ``(offset, children)``, datas as
    ``(offset, size)`` (offsets of the size / count fields)."""
    (root,) = struct.unpack_from("<Q", data, 8)
    groups, datas, todo, seen = [], [], [root], set()
    while todo:
        pos = todo.pop()
        if pos in seen or pos == 0:
            continue
        seen.add(pos)
        (n,) = struct.unpack_from("<Q", data, pos)
        children = list(struct.unpack_from(f"<{n}Q", data, pos + 8))
        groups.append((pos, children))
        for c in children:
            if c & DATA_BIT:
                at = c & ~DATA_BIT
                if at:
                    (size,) = struct.unpack_from("<Q", data, at)
                    datas.append((at, size))
            else:
                todo.append(c)
    return groups, sorted(set(datas))


def _put(buf: bytearray, at: int, value: int) -> None:
    struct.pack_into("<Q", buf, at, value % (1 << 64))


def _pick(rng, values: list) -> int:
    return int(values[int(rng.integers(0, len(values)))])


def damaged(data: bytes, seed: int, n: int):
    """``n`` damaged variants of ``data`` as ``(label, bytes)``, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    groups, datas = ogawa_nodes(data)
    size = len(data)
    kinds = ("truncate", "flip", "run", "count", "child", "size", "root", "header")
    for i in range(n):
        kind = kinds[i % len(kinds)]
        buf = bytearray(data)
        if kind == "truncate":
            cut = int(rng.integers(0, size))
            yield f"truncate at {cut}", bytes(buf[:cut])
            continue
        if kind == "flip":
            flips = [(int(rng.integers(0, size)), int(rng.integers(0, 8)))
                     for _ in range(int(rng.integers(1, 4)))]
            for at, bit in flips:
                buf[at] ^= 1 << bit
            label = "flip " + ", ".join(f"{a}:{b}" for a, b in flips)
        elif kind == "run":
            at, length = int(rng.integers(0, size)), int(rng.integers(1, 64))
            fill = _pick(rng, [0, 0xFF])
            buf[at : at + length] = bytes([fill]) * len(buf[at : at + length])
            label = f"run {fill:#x} at {at}+{length}"
        elif kind == "count":
            pos, children = groups[int(rng.integers(0, len(groups)))]
            value = _pick(rng, [0, 1, len(children) + 1, len(children) * 3 + 7, size // 8, 2**31,
                                2**63 - 1, 2**64 - 1])
            _put(buf, pos, value)
            label = f"group {pos} count {value}"
        elif kind == "child":
            pos, children = groups[int(rng.integers(0, len(groups)))]
            if not children:
                continue
            j = int(rng.integers(0, len(children)))
            other = groups[int(rng.integers(0, len(groups)))][0]
            target = _pick(rng, [0, 8, 16, pos, other, size - 4, size + 100, 2**40])
            value = target | (DATA_BIT if rng.random() < 0.5 else 0)
            _put(buf, pos + 8 + 8 * j, value)
            label = f"group {pos} child {j} -> {value:#x}"
        elif kind == "size":
            at, old = datas[int(rng.integers(0, len(datas)))]
            value = _pick(rng, [0, 1, old + 1, old - 1, old * 4 + 3, size - at, size, 2**32, 2**63,
                                2**64 - 1])
            _put(buf, at, value)
            label = f"data {at} size {old} -> {value}"
        elif kind == "root":
            other = groups[int(rng.integers(0, len(groups)))][0]
            value = _pick(rng, [0, 8, 16, 24, size - 8, size, 2**62, other])
            _put(buf, 8, value)
            label = f"root -> {value}"
        else:
            at = int(rng.integers(0, 8))
            buf[at] = int(rng.integers(0, 256))
            label = f"header byte {at} = {buf[at]}"
        yield label, bytes(buf)


def read_isolated(path: Path, *, timeout: float = 60.0) -> tuple[str, str, str]:
    """Read ``path`` with ``load.read_raw`` in a forked child: ``(outcome, message, stderr)``.

    ``outcome`` is ``"ok"`` (read; message: the frame and vertex counts), ``"error"`` (an error the
    package raises on purpose; message: its text), ``"exception"`` (any other exception, i.e. a
    traceback for the user; message: its type and text) or ``"crash"`` (the child died: signal or
    status; also on ``timeout``). ``stderr`` is what the child printed there (Alembic's own lines; the
    reader's Python warnings are not shown).
    """
    from meshlab_motion.errors import MeshlabMotionError
    from meshlab_motion.exchange.load import read_raw

    with tempfile.TemporaryDirectory() as tmp:
        result, err = Path(tmp) / "result", Path(tmp) / "stderr"
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            code = 0
            try:
                fd = os.open(err, os.O_WRONLY | os.O_CREAT)
                os.dup2(fd, 2)
                try:
                    with warnings.catch_warnings():  # the reader's warnings are not the library's stderr
                        warnings.simplefilter("ignore")
                        raw = read_raw(path)
                    out = ("ok", f"{len(raw.frames)} frames of {np.asarray(raw.frames[0]).shape[0]} vertices")
                except MeshlabMotionError as exc:
                    out = ("error", str(exc))
                except BaseException as exc:  # noqa: BLE001 - what a user would see as a traceback
                    out = ("exception", f"{type(exc).__name__}: {exc}")
                result.write_bytes(pickle.dumps(out))
            except BaseException:  # noqa: BLE001
                code = 3
            finally:
                os._exit(code)
        deadline = timeout
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if deadline <= 0:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return "crash", f"no result after {timeout} s", ""
            time.sleep(0.005)
            deadline -= 0.005
        text = err.read_text(errors="replace") if err.exists() else ""
        if os.WIFSIGNALED(status):
            return "crash", f"signal {signal.Signals(os.WTERMSIG(status)).name}", text
        if os.WEXITSTATUS(status) or not result.exists():
            return "crash", f"exit status {os.WEXITSTATUS(status)}", text
        outcome, message = pickle.loads(result.read_bytes())
        return outcome, message, text
