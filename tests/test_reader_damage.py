"""A second batch of bad inputs for every reader (issue 15; the cases are ``bad_inputs.CASES``): through
``validate`` and ``compress``, each gives exit status 2 and one stderr line naming the file (and frame),
or succeeds with at most its notes; never a traceback. Huge counts in small files allocate nothing big.
"""

from __future__ import annotations

import os
import resource
import warnings

import bad_inputs
import pytest

from meshlab_motion.cli import main

NEEDS = {"glb": "pygltflib", "gltf": "pygltflib", "usda": "pxr", "usdc": "pxr", "usdz": "pxr"}


def _run(capsys, argv) -> tuple[int, list[str]]:
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a numpy warning fails the case
        status = main(argv)
    return status, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("name", list(bad_inputs.CASES))
def test_a_bad_input_is_one_line_or_reads(tmp_path, capsys, name):
    kind = name.split()[0]
    if kind in NEEDS:
        pytest.importorskip(NEEDS[kind])
    arg, extra, shown = bad_inputs.CASES[name](tmp_path / "case")
    out = tmp_path / "out.mmc"
    for argv in (["validate", arg, *extra], ["compress", arg, *extra, "-o", str(out)]):
        status, err = _run(capsys, argv)
        row = {"status": status, "stderr": err, "shown": shown}
        if status == 0:
            notes = ("meshlab-motion: note: ", "meshlab-motion: warning: ")
            assert all(ln.startswith(notes) for ln in err), err
        else:
            assert bad_inputs.verdict(row) == "ok", (argv[0], status, err)
            assert argv[0] != "compress" or not out.exists()


def test_the_batch_covers_every_reader():
    kinds = {name.split()[0] for name in bad_inputs.CASES}
    assert kinds >= {"obj", "mtl", "ply", "off", "glb", "gltf", "usda", "usdc", "usdz", "pc2", "mdd"}
    assert len(bad_inputs.CASES) >= 120


HUGE = [name for name in bad_inputs.CASES if any(w in name for w in ("2**3", "2**4", "2**6", "10**9"))]


@pytest.mark.parametrize("name", HUGE)
def test_a_huge_count_in_a_small_file_allocates_little(tmp_path, name):
    """Read in a forked child: its peak resident memory above this process's stays under 256 MB."""
    kind = name.split()[0]
    if kind in NEEDS:
        pytest.importorskip(NEEDS[kind])
    arg, extra, _ = bad_inputs.CASES[name](tmp_path / "case")
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        try:
            code = main(["validate", arg, *extra])
        except BaseException:  # noqa: BLE001
            code = 1
        os._exit(code)
    _, status, usage = os.wait4(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 2, status
    assert usage.ru_maxrss / 1024 - base < 256, usage.ru_maxrss
