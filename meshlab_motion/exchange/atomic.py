"""The one atomic-write helper every writer in the project uses.

A file is written to a temporary file in its target folder and renamed over the final name
(``os.replace``) only once it is complete, so a crash or an error never leaves a half-written file and
never damages an existing one. :class:`AtomicFiles` does the same for a set of files (the frames of a
sequence, an export folder): nothing is renamed until every file is written, and on error every
temporary file is removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

from ..errors import ParameterError

__all__ = [
    "AtomicFiles", "atomic_open", "atomic_write_bytes", "atomic_write_text", "json_ready", "write_json",
]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_beside(path: Path):
    """A temporary file beside ``path``, with the permissions a plain ``open`` would give it
    (``mkstemp`` makes 0600 files; a written frame must be readable like any other file)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    os.fchmod(fd, 0o666 & ~_umask())
    return os.fdopen(fd, "wb"), Path(tmp)


@contextlib.contextmanager
def atomic_open(path):
    """``with atomic_open(path) as fh: fh.write(...)``: a binary file written in pieces (a stream
    coded as it goes) that appears at ``path`` only when the block ends without an error; on an
    error the temporary file is removed and an existing ``path`` is left as it was."""
    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"{path}: is a folder, expected a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fh, tmp = _temp_beside(path)
    try:
        with fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
        self.folder.mkdir(parents=True, exist_ok=True)
        return self

    def write(self, name, payload: bytes | str) -> Path:
        """Stage ``payload`` (bytes, or str written as UTF-8) for ``folder / name``."""
        final = self.folder / name
        final.parent.mkdir(parents=True, exist_ok=True)
        fh, tmp = _temp_beside(final)
        self._pending.append((tmp, final))
        with fh:
            fh.write(payload.encode("utf-8") if isinstance(payload, str) else payload)
        return final

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                for tmp, final in self._pending:
                    os.replace(tmp, final)
                    self.written.append(final)
            finally:
                for tmp, _ in self._pending:
                    tmp.unlink(missing_ok=True)
        else:
            for tmp, _ in self._pending:
                tmp.unlink(missing_ok=True)
        return False
