"""Run a reader of a C++ library in a forked child process, so a damaged file that crashes the library
(a segfault, an abort) is one error line instead of a dead process.

The child runs the call with its standard error sent to a temporary file (the library's own
``ERROR`` lines never reach the user) and the warnings it raises recorded; it sends back the result
(or the error it raised) pickled through a pipe, and the parent re-raises the warnings and the error
as they were. A child killed by a signal, or exiting without a result, becomes
``SequenceError("<name>: <what>: ...")``. Where ``os.fork`` does not exist the call runs in-process.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import tempfile
import warnings

from ..errors import MeshlabMotionError, SequenceError


def _child(write_fd: int, err_fd: int, fn, args, kwargs) -> None:  # pragma: no cover - in the child
    code = 0
    try:
        os.dup2(err_fd, 2)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                out = ("ok", fn(*args, **kwargs))
            except MeshlabMotionError as exc:
                out = ("error", exc)
            except BaseException as exc:  # noqa: BLE001 - sent to the parent, which raises it
                out = ("exception", exc)
        sent = [(w.category, str(w.message)) for w in caught]
        try:
            payload = pickle.dumps((*out, sent), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - an unpicklable exception: its type and text
            payload = pickle.dumps(("exception", RuntimeError(f"{type(out[1]).__name__}: {exc}"), sent))
        with os.fdopen(write_fd, "wb") as pipe:
            pipe.write(payload)
    except BaseException:  # noqa: BLE001
        code = 3
    finally:
        os._exit(code)


def run_isolated(fn, *args, name: str, what: str, library: str, **kwargs):
    """``fn(*args, **kwargs)`` in a forked child (see the module docstring); ``name`` (the file),
    ``what`` (``"damaged Alembic archive"``) and ``library`` (``"the Alembic library"``) make the
    error line of a crashed child: ``"<name>: <what>: <library> crashed reading it (SIGSEGV)"``."""
    if not hasattr(os, "fork"):  # pragma: no cover - Windows
        return fn(*args, **kwargs)
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as err:
        read_fd, write_fd = os.pipe()
        with warnings.catch_warnings():  # Python >= 3.12 warns about fork() beside threads
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            os.close(read_fd)
            _child(write_fd, err.fileno(), fn, args, kwargs)
        os.close(write_fd)
        try:
            with os.fdopen(read_fd, "rb") as pipe:
                payload = pipe.read()
            _, status = os.waitpid(pid, 0)
        except BaseException:  # an interrupt: the child goes too
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except OSError:
                pass
            raise
        if not payload:
            err.seek(0)
            lines = [ln for ln in err.read().decode(errors="replace").splitlines() if ln.strip()]
            last = " ".join(lines[-1].replace("ERROR: EXCEPTION:", " ").split())[:120] if lines else ""
            if os.WIFSIGNALED(status):
                how = f"{library} crashed reading it ({signal.Signals(os.WTERMSIG(status)).name})"
            else:
                how = f"{library} stopped reading it (exit status {os.WEXITSTATUS(status)})"
            raise SequenceError(f"{name}: {what}: {how}{': ' + last if last else ''}")
    outcome, value, sent = pickle.loads(payload)
    for category, message in sent:
        warnings.warn(message, category, stacklevel=2)
    if outcome == "ok":
        return value
    raise value
