"""The one atomic-write helper every writer in the project uses.

A file is written to a temporary file in its target folder and renamed over the final name
(``os.replace``) only once it is complete, so a crash or an error never leaves a half-written file and
never damages an existing one. :class:`AtomicFiles` does the same for a set of files (the frames of a
sequence, an export folder): nothing is renamed until every file is written, and on error every
temporary file is removed.

Temporary files are hidden and say whose they are: ``.<final name>~meshlab-motion-<pid>@<host>-<random>.tmp``
(:func:`temp_name_info` reads them back). A process killed with ``kill -9`` cannot remove its own, so
every write to a final name first removes the temporaries of that name left by processes of this host
that are no longer running (:func:`remove_stale_temporaries`); a live writer's are never touched. An
``OSError`` while writing names the final path the user asked for, not the temporary one.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import socket
import tempfile
from pathlib import Path

from ..errors import ParameterError

__all__ = [
    "AtomicFiles", "atomic_open", "atomic_path", "atomic_write_bytes", "atomic_write_text", "json_ready",
    "remove_stale_temporaries", "temp_name_info", "write_json",
]

#: What every temporary file of ours carries after ``.<final name>``.
TEMP_TAG = "~meshlab-motion-"
_TEMP_NAME = re.compile(r"^\.(?P<final>.+)~meshlab-motion-(?P<pid>\d+)@(?P<host>[A-Za-z0-9]*)-[^.]+\.tmp")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:32]


def temp_name_info(name: str) -> tuple[str, int, str] | None:
    """``(final name, pid, host)`` of one of our temporary file names, else None."""
    m = _TEMP_NAME.match(name)
    return (m["final"], int(m["pid"]), m["host"]) if m else None


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (a zombie -- killed, not yet reaped -- does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's: alive
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def remove_stale_temporaries(path) -> list[Path]:
    """Remove the temporaries for ``path`` (same folder, same final name) left by processes of this host
    that no longer run; returns those removed. Others' files and live writers' are left alone."""
    path = Path(path)
    host, removed = _host(), []
    try:
        candidates = list(path.parent.glob(f".{glob.escape(path.name)}{TEMP_TAG}*"))
    except OSError:
        return removed
    for c in candidates:
        info = temp_name_info(c.name)
        if info is None or info[0] != path.name or info[2] != host or info[1] == os.getpid():
            continue
        if not _running(info[1]):
            with contextlib.suppress(OSError):
                c.unlink()
                removed.append(c)
    return removed


def _user_path(exc: OSError, path: Path) -> OSError:
    """``exc`` naming ``path`` (the user's file) instead of our temporary."""
    return type(exc)(exc.errno, exc.strerror, str(path))


def _temp_beside(path: Path, suffix: str = ""):
    """A temporary file beside ``path`` (named as the module docstring says; stale ones of ``path``
    removed first), with the permissions a plain ``open`` would give it (``mkstemp`` makes 0600 files;
    a written frame must be readable like any other file)."""
    remove_stale_temporaries(path)
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}{TEMP_TAG}{os.getpid()}@{_host()}-", suffix=".tmp" + suffix,
            dir=str(path.parent),
        )
    except OSError as exc:
        raise _user_path(exc, path) from None
    os.fchmod(fd, 0o666 & ~_umask())
    return os.fdopen(fd, "wb"), Path(tmp)


def _commit(tmp: Path, path: Path) -> None:
    try:
        os.replace(tmp, path)
    except OSError as exc:
        raise _user_path(exc, path) from None


@contextlib.contextmanager
def atomic_open(path):
    """``with atomic_open(path) as fh: fh.write(...)``: a binary file written in pieces (a stream
    coded as it goes) that appears at ``path`` only when the block ends without an error; on an
    error the temporary file is removed and an existing ``path`` is left as it was."""
    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"{path}: is a folder, expected a file name")
    _make_folder(path.parent)
    fh, tmp = _temp_beside(path)
    try:
        with fh:
            try:
                yield fh
            except OSError as exc:  # the temporary's (a full disk): named by the user's path
                if exc.filename == str(tmp) or (exc.filename is None and exc.errno is not None):
                    raise _user_path(exc, path) from None
                raise
        _commit(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_path(path):
    """``with atomic_path(path) as tmp: library.save(tmp)``: for writers that want a file name (an MP4
    through ffmpeg): ``tmp`` is a temporary file beside ``path`` ending in ``path``'s suffix, renamed to
    ``path`` when the block ends without an error, removed otherwise."""
    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"{path}: is a folder, expected a file name")
    _make_folder(path.parent)
    fh, tmp = _temp_beside(path, path.suffix)
    fh.close()
    try:
        yield tmp
        _commit(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _make_folder(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise type(exc)(exc.errno, exc.strerror, str(folder)) from None


def atomic_write_bytes(path, payload: bytes) -> Path:
    """Write ``payload`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    with atomic_open(path) as fh:
        fh.write(payload)
    return Path(path)


def atomic_write_text(path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_ready(x):
    """``x`` with non-finite floats replaced by ``None`` (JSON has no NaN/Infinity)."""
    if isinstance(x, float) and not (x == x and abs(x) != float("inf")):
        return None
    if isinstance(x, dict):
        return {k: json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    return x


def write_json(path, payload: dict) -> Path:
    """Write ``payload`` as indented JSON atomically; non-finite floats become ``null``."""
    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"{path}: report path is a folder")
    return atomic_write_text(path, json.dumps(json_ready(payload), indent=1, allow_nan=False) + "\n")


class AtomicFiles:
    """Write several files all-or-nothing.

    >>> with AtomicFiles(folder) as files:          # doctest: +SKIP
    ...     files.write("0001.obj", payload)
    ...     files.write("0001.mtl", other)

    Each ``write`` goes to a temporary file beside its final name; when the block ends without an
    error, all are renamed to their final names; on an error, all temporary files are removed and no
    final file is touched. ``written`` lists the final paths once committed.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._pending: list[tuple[Path, Path]] = []
        self.written: list[Path] = []

    def __enter__(self) -> AtomicFiles:
        _make_folder(self.folder)
        return self

    def write(self, name, payload: bytes | str) -> Path:
        """Stage ``payload`` (bytes, or str written as UTF-8) for ``folder / name``."""
        final = self.folder / name
        _make_folder(final.parent)
        fh, tmp = _temp_beside(final)
        self._pending.append((tmp, final))
        with fh:
            try:
                fh.write(payload.encode("utf-8") if isinstance(payload, str) else payload)
            except OSError as exc:  # a full disk: the user's file, not our temporary
                raise _user_path(exc, final) from None
        return final

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                for tmp, final in self._pending:
                    _commit(tmp, final)
                    self.written.append(final)
            finally:
                for tmp, _ in self._pending:
                    tmp.unlink(missing_ok=True)
        else:
            for tmp, _ in self._pending:
                tmp.unlink(missing_ok=True)
        return False
