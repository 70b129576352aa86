"""Progress bars (issue 19 #5): fragments coded and decoded by ``compress -o`` / ``decompress``, sequences
of ``batch``; shown on a terminal, quiet when stderr is not one or with ``--quiet``."""

from __future__ import annotations

import io
import sys

import pytest
from meshes import write_wave

from meshlab_motion.cli import main


class Terminal(io.StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self) -> bool:
        return True


class Pipe(io.StringIO):
    def isatty(self) -> bool:
        return False


#: (stderr is a terminal, --quiet, bar expected)
CASES = [(True, False, True), (True, True, False), (False, False, False)]


@pytest.fixture
def seq(tmp_path):
    path = tmp_path / "wave"
    write_wave(path, nx=9, ny=8, n_frames=12)
    return path


def _run(argv, monkeypatch, stream):
    monkeypatch.setattr(sys, "stderr", stream)
    rc = main(argv)
    monkeypatch.undo()
    return rc, stream.getvalue()


@pytest.mark.parametrize("terminal, quiet, shown", CASES)
def test_fragment_bars_of_compress_and_decompress(seq, tmp_path, monkeypatch, terminal, quiet, shown):
    out = tmp_path / "w.mmc"
    q = ["-q"] if quiet else []
    rc, err = _run(["compress", str(seq), "-o", str(out), "--quality", "9", "--fragment-frames", "4", *q],
                   monkeypatch, Terminal() if terminal else Pipe())
    assert rc == 0
    assert ("fragments:" in err and "/3 " in err and "fragment" in err) is shown, err
    rc, err = _run(["decompress", str(out), "-o", str(tmp_path / "dec"), *q], monkeypatch,
                   Terminal() if terminal else Pipe())
    assert rc == 0
    assert ("decoding:" in err and "/3 " in err and "fragment" in err) is shown, err
    if not shown:
        assert "\r" not in err


@pytest.mark.parametrize("terminal, quiet, shown", CASES)
def test_batch_bar_of_sequences(tmp_path, monkeypatch, terminal, quiet, shown):
    lib = tmp_path / "lib"
    write_wave(lib / "a", nx=6, ny=5, n_frames=4)
    write_wave(lib / "b", nx=7, ny=5, n_frames=4)
    q = ["-q"] if quiet else []
    rc, err = _run(["batch", str(lib), "-o", str(tmp_path / "out"), "--quality", "8", *q], monkeypatch,
                   Terminal() if terminal else Pipe())
    assert rc == 0
    assert ("sequences:" in err and "/2 " in err and "sequence" in err) is shown, err
    if not shown:
        assert err == ""
