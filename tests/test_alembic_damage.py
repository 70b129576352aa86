"""Damaged Alembic archives (issue 15): each is one error line naming the file (exit status 2 from the CLI)
or reads, never a crash of the process, a traceback or Alembic's own stderr lines.

The archives are damaged copies of the committed fixtures (``forge_abc``); each is read in a forked child
(``forge_abc.read_isolated``) so that a regression shows as a failed test, not a dead test run. The cases
named here crashed the process (SIGSEGV) before the container check (``exchange.ogawa``) and the reading
in a child process (``exchange.isolated``).
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import forge_abc
import numpy as np
import pytest

from meshlab_motion.errors import SequenceError
from meshlab_motion.exchange import ogawa

pytest.importorskip("alembic3d", reason="alembic3d not installed (pip install 'meshlab-motion[alembic]')")

DATA = Path(__file__).resolve().parent / "data"
MOVER = DATA / "blender-scenes" / "mover" / "mover.abc"  # 14388 bytes: Xform over a PolyMesh
ANIM = DATA / "blender-abc" / "anim.abc"


def put(data: bytes, at: int, value: int) -> bytes:
    buf = bytearray(data)
    struct.pack_into("<Q", buf, at, value)
    return bytes(buf)


def _mover(change) -> bytes:
    return change(MOVER.read_bytes())


# offsets of mover.abc's Ogawa groups (forge_abc.ogawa_nodes): 12239, 12100, 11890, 12124 are property
# groups of two children (a sample's data block, then the empty data 2**63)
CRASHED = {
    "a property's data child made an empty group": (
        lambda d: put(d, 12239 + 16, 0), "the Alembic library crashed reading it (SIGSEGV)"),
    "a property's data child pointed at the header": (
        lambda d: put(d, 12239 + 16, (1 << 63) | 16), "the Alembic library crashed reading it (SIGSEGV)"),
    "a property group cut to one child": (
        lambda d: put(d, 12100, 1), "the Alembic library crashed reading it (SIGSEGV)"),
    "a group with no children": (lambda d: put(d, 11890, 0), "group at byte 11890 has no children"),
    "a child count of 2**63": (
        lambda d: put(d, 12124, 1 << 63), "group at byte 12124 has 9223372036854775808 children, more than"),
    "60 zero bytes over group offsets": (
        lambda d: d[:11840] + bytes(60) + d[11900:], "group at byte 11890 has no children"),
    "a group that is its own child": (
        lambda d: put(d, 11890 + 16, 11890), "group at byte 11890 leads back to group 11890 (a cycle"),
}


@pytest.mark.parametrize("case", sorted(CRASHED))
def test_archives_that_crashed_alembic_are_one_line(tmp_path, case):
    change, expected = CRASHED[case]
    path = tmp_path / "mover.abc"
    path.write_bytes(_mover(change))
    outcome, message, stderr = forge_abc.read_isolated(path)
    assert outcome == "error" and stderr == "", (outcome, message, stderr)
    assert message.startswith("mover.abc: damaged Alembic archive: ") and expected in message, message
    assert "\n" not in message


def test_a_crash_inside_alembic_is_exit_2_and_one_line_from_the_cli(tmp_path, capsys):
    path = tmp_path / "mover.abc"
    path.write_bytes(_mover(CRASHED["a property group cut to one child"][0]))
    line = ("meshlab-motion: error: mover.abc: damaged Alembic archive: the Alembic library crashed reading "
            "it (SIGSEGV)")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1]), "PYTHONFAULTHANDLER": "1"}
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "validate", str(path)], capture_output=True,
                       text=True, timeout=120, env=env)
    assert r.returncode == 2 and r.stderr.splitlines() == [line], r
    from meshlab_motion.cli import main

    assert main(["compress", str(path), "-o", str(tmp_path / "x.mmc")]) == 2  # in this process: it lives
    assert capsys.readouterr().err.splitlines() == [line]
    assert not (tmp_path / "x.mmc").exists()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d: b"", r"not an Ogawa archive \(0 bytes"),
        (lambda d: d[:10], "10 bytes, shorter than the 16-byte Ogawa header"),
        (lambda d: d[:5000], r"root group offset 14332 is outside the file \(5000 bytes\)"),
        (lambda d: d[:14350], "group at byte 14332 has 6 children, more than the file holds"),
        (lambda d: d[:5] + b"\0" + d[6:], "not finished"),
        (lambda d: d[:6] + b"\0\2" + d[8:], "Ogawa version 2, only version 1"),
        (lambda d: b"\x89HDF\r\n\x1a\n" + d[8:], "an HDF5 archive"),
        (lambda d: put(d, 14332 + 8 + 8 * 2, 1 << 40), "child group offset 1099511627776 is outside"),
        (lambda d: put(d, 14332 + 8, (1 << 63) | 14384), "data offset 14384 is outside the file"),
        (lambda d: put(d, 16, 2**64 - 1), "data at byte 16 says 18446744073709551615 bytes, the file ends"),
        (lambda d: put(d, 14332 + 8 + 8 * 2, (1 << 63) | 16), "its root group is not an Alembic archive's"),
    ],
)
def test_container_damage_is_named(tmp_path, change, match):
    path = tmp_path / "mover.abc"
    path.write_bytes(change(MOVER.read_bytes()))
    kinds = "(damaged Alembic archive|cannot open as Alembic)"
    with pytest.raises(SequenceError, match=rf"^mover\.abc: {kinds}: .*{match}"):
        ogawa.check_ogawa(path.read_bytes(), "mover.abc")
    outcome, message, _ = forge_abc.read_isolated(path)
    assert outcome == "error" and message.startswith("mover.abc: "), message


def test_a_cycle_of_groups_is_named():
    data = ANIM.read_bytes()
    groups, _ = forge_abc.ogawa_nodes(data)
    children = dict(groups)
    parent = next(p for p, kids in groups if any(k and not k >> 63 and k in children for k in kids))
    child = next(k for k in children[parent] if k and not k >> 63)
    bad = put(data, child + 8, parent)  # the child's first child is its parent
    with pytest.raises(SequenceError, match=rf"leads back to group {parent} \(a cycle of group offsets\)"):
        ogawa.check_ogawa(bad, "anim.abc")


def test_the_check_passes_every_committed_archive_and_costs_little_beside_reading():
    from meshlab_motion.exchange import alembic

    for path in sorted(DATA.rglob("*.abc")):
        ogawa.check_ogawa(path.read_bytes(), path.name)
    data = ANIM.read_bytes()
    t = time.process_time()
    for _ in range(10):
        ogawa.check_ogawa(data, ANIM.name)
    check = time.process_time() - t
    t = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(10):
            alembic._read(ANIM, None, None, {}, positions=True)
    read = time.process_time() - t
    assert check < 0.5 * read, (check, read)  # measured: about 1 ms against 7 ms (CPU seconds)


def _writer_archive(tmp_path) -> Path:
    from meshlab_motion.exchange import alembic
    from meshlab_motion.sequence import Surface

    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    frames = np.repeat(P[None], 5, axis=0)
    frames[:, :, 2] = 0.2 * np.arange(5)[:, None] * P[None, :, 0]
    sizes, ccw = np.array([4, 4]), np.array([0, 1, 4, 3, 1, 2, 5, 4])
    surface = Surface(sizes, ccw, uv=P[:, :2] / 2, uv_index=ccw, statements=((0, "usemtl", "a"),))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (out,) = alembic.write_sequence(tmp_path / "ours.abc", frames, surface,
                                        [f"ours.{k + 1:04d}.obj" for k in range(5)])
    return out


def fuzz(sources, n_each: int, seed: int, tmp_path) -> dict:
    """Read ``n_each`` damaged variants of every source; every outcome must be a read or one error line
    naming the file, with nothing on stderr."""
    counts = {"ok": 0, "error": 0}
    for k, src in enumerate(sources):
        path = tmp_path / f"fuzz-{src.name}"
        for label, blob in forge_abc.damaged(src.read_bytes(), seed + k, n_each):
            path.write_bytes(blob)
            outcome, message, stderr = forge_abc.read_isolated(path)
            assert outcome in counts and stderr == "", (src.name, label, outcome, message, stderr)
            if outcome == "error":
                assert message.startswith(path.name) and "\n" not in message, (label, message)
            counts[outcome] += 1
    return counts


def test_quick_seeded_fuzz_of_damaged_archives(tmp_path):
    counts = fuzz([MOVER, _writer_archive(tmp_path)], 16, seed=15, tmp_path=tmp_path)
    assert counts["error"] > counts["ok"] > 0


@pytest.mark.slow
def test_long_seeded_fuzz_of_damaged_archives(tmp_path):
    sources = [MOVER, ANIM, _writer_archive(tmp_path), *sorted((DATA / "blender-scenes").rglob("*.abc"))]
    counts = fuzz(sorted(set(sources)), 150, seed=1500, tmp_path=tmp_path)
    assert counts["error"] > counts["ok"] > 0
