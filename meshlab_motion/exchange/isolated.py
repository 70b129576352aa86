"""Run a reader of a C++ library in a forked child process, so a damaged file that crashes the library
(a segfault, an abort) is one error line instead of a dead process.

The child runs the call with its standard error sent to a temporary file (the library's own
``ERROR`` lines never reach the user) and the warnings it raises recorded; it sends back the result
(or the error it raised) pickled through a pipe, the arrays' bytes out of band (pickle protocol 5:
read straight into the arrays' memory, so the parent holds one copy of the frames), and the parent
re-raises the warnings and the error as they were. A child killed by a signal, or exiting without a
result, becomes ``SequenceError("<name>: <what>: ...")``. Where ``os.fork`` does not exist the call
runs in-process.
"""

from __future__ import annotations

import faulthandler
import os
import pickle
import signal
import struct
import sys
import tempfile
import warnings

from ..errors import MeshlabMotionError, SequenceError


def _child(write_fd: int, err_fd: int, fn, args, kwargs) -> None:  # pragma: no cover - in the child
    code = 0
    try:
        faulthandler.disable()  # its dump of a crash would go to the parent's stderr (PYTHONFAULTHANDLER)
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
        buffers = []
        try:
            head = pickle.dumps((*out, sent), protocol=5, buffer_callback=buffers.append)
        except Exception as exc:  # noqa: BLE001 - an unpicklable exception: its type and text
            buffers = []
            head = pickle.dumps(("exception", RuntimeError(f"{type(out[1]).__name__}: {exc}"), sent))
        with os.fdopen(write_fd, "wb") as pipe:  # the arrays' bytes go out of band: no copy of them
            pipe.write(struct.pack("<QQ", len(head), len(buffers)))
            pipe.write(head)
            for buf in buffers:
                raw = buf.raw()
                pipe.write(struct.pack("<Q", raw.nbytes))
                pipe.write(raw)
    except BaseException:  # noqa: BLE001
        code = 3
    finally:
        os._exit(code)


def _exactly(pipe, n: int) -> bytearray | None:
    """``n`` bytes from ``pipe`` read into one new buffer, or None when the child stopped before."""
    out = bytearray(n)
    view, got = memoryview(out), 0
    while got < n:
        k = pipe.readinto(view[got:])
        if not k:
            return None
        got += k
    return out


def _receive(pipe):
    """``(pickle head, out-of-band buffers)`` the child sent, or None (it sent nothing whole)."""
    sizes = _exactly(pipe, 16)
    if sizes is None:
        return None
    n_head, n_buffers = struct.unpack("<QQ", sizes)
    head = _exactly(pipe, n_head)
    buffers = []
    for _ in range(n_buffers if head is not None else 0):
        size = _exactly(pipe, 8)
        buf = None if size is None else _exactly(pipe, struct.unpack("<Q", size)[0])
        if buf is None:
            return None
        buffers.append(buf)
    return None if head is None else (head, buffers)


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
                payload = _receive(pipe)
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
    outcome, value, sent = pickle.loads(payload[0], buffers=payload[1])
    for category, message in sent:
        warnings.warn(message, category, stacklevel=2)
    if outcome == "ok":
        return value
    raise value
