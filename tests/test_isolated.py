"""``exchange.isolated.run_isolated``: a call in a forked child gives back its result (arrays out of band),
its warnings and its errors as they were; a child that dies is one ``SequenceError`` line."""

from __future__ import annotations

import os
import signal
import warnings

import numpy as np
import pytest

from meshlab_motion.errors import DroppedDataWarning, ParameterError, SequenceError
from meshlab_motion.exchange.isolated import run_isolated

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork")


def _arrays(n):
    warnings.warn("x.abc: not kept: something", DroppedDataWarning, stacklevel=1)
    rng = np.random.default_rng(n)
    return {"frames": rng.random((n, 50, 3)), "faces": np.arange(30).reshape(10, 3)[:, ::-1], "n": n}


def _raise(kind):
    if kind == "ours":
        raise ParameterError("x.abc: option(s) foo do not apply to Alembic")
    if kind == "other":
        raise RuntimeError("ERROR: EXCEPTION: inside the C++ reader")
    if kind == "segv":
        os.write(2, b"ERROR: EXCEPTION: the library's own line\n")  # as C++ writes: to descriptor 2
        os.kill(os.getpid(), signal.SIGSEGV)
    os._exit(5)


def test_the_result_warnings_and_errors_come_back():
    with pytest.warns(DroppedDataWarning, match="x.abc: not kept: something"):
        got = run_isolated(_arrays, 40, name="x.abc", what="damaged Alembic archive", library="lib")
    rng = np.random.default_rng(40)
    np.testing.assert_array_equal(got["frames"], rng.random((40, 50, 3)))  # the same bytes, no arithmetic
    np.testing.assert_array_equal(got["faces"], np.arange(30).reshape(10, 3)[:, ::-1])
    assert got["n"] == 40
    with pytest.raises(ParameterError, match="option"):
        run_isolated(_raise, "ours", name="x.abc", what="w", library="lib")
    with pytest.raises(RuntimeError, match="inside the C\\+\\+ reader"):
        run_isolated(_raise, "other", name="x.abc", what="w", library="lib")


def test_a_child_that_dies_is_one_line(capfd):
    with pytest.raises(SequenceError) as exc:
        run_isolated(_raise, "segv", name="x.abc", what="damaged Alembic archive",
                     library="the Alembic library")
    assert str(exc.value) == ("x.abc: damaged Alembic archive: the Alembic library crashed reading it "
                              "(SIGSEGV): the library's own line")
    with pytest.raises(SequenceError, match=r"^x\.abc: w: lib stopped reading it \(exit status 5\)$"):
        run_isolated(_raise, "exit", name="x.abc", what="w", library="lib")
    assert capfd.readouterr().err == ""  # the child's stderr went to its own file
