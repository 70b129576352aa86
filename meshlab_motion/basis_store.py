"""GFT segment bases kept on disk, by content, so a fresh process need not decompose them again.

A decode of a few frames from a 50,000-vertex file spends most of its time rebuilding the mesh's GFT
bases (about fifty dense ``eigh`` of ~1000 × 1000); a player or a render farm asks for a few frames
at a time, each from a fresh process. :class:`BasisStore` keeps every basis built in the user's cache
folder, under the digest of the segment's graph (the same key :class:`~meshlab_motion.gft.BasisCache`
uses), so the second process reads it back instead.

* **Same bits as a rebuild.** An entry is keyed by the segment graph *and* by this machine's
  floating-point path (numpy and scipy versions, the BLAS/LAPACK library and its kernel, the CPU
  architecture, :data:`ALGORITHM`): on one machine a stored basis is bit-identical to the one the
  process would build, so files and decodes do not depend on whether the store was warm. A cache folder
  shared between machines keeps one entry per machine kind.
* **Checked.** Every entry carries its size and a CRC-32 of its payload; an entry that fails the check
  (a damaged disk, a foreign file) is deleted and rebuilt.
* **Bounded.** The entries' total stays under ``max_bytes`` (default :data:`DEFAULT_MAX_BYTES`,
  ``MESHLAB_MOTION_CACHE_BYTES``): after a write the least recently used entries go (reads refresh an
  entry's time).
* **Safe when two processes fill it at once.** An entry is written to a temporary file of its own and
  renamed into place (atomic on POSIX and Windows); a reader sees a whole entry or none. A process
  killed mid-write leaves a ``.tmp-*`` file that the next eviction removes once it is an hour old.
* **Read without a copy.** On POSIX an entry is mapped (``mmap``) rather than read: its pages come
  straight from the page cache (a 50k-vertex mesh's 270 MB of bases: ~0.1 CPU-s against ~0.4 read
  into new arrays, mostly the kernel's page zeroing and copying); the arrays are read-only, with the
  layout and the values a rebuild gives.
* **Never in the way.** Where the folder cannot be written (read-only home, full disk) the store says
  so in one warning line and the process goes on without it.

The folder is ``$MESHLAB_MOTION_CACHE`` when set (``off`` turns the store off), else the platform's
user cache folder (``platformdirs.user_cache_dir("meshlab-motion")``, ``~/.cache/meshlab-motion`` on
Linux) with a ``bases`` sub-folder.
"""

from __future__ import annotations

import functools
import hashlib
import mmap
import os
import platform
import struct
import time
import warnings
import zlib
from pathlib import Path

import numpy as np

from .errors import CacheWarning

#: Version of the basis computation (``gft._eigenbasis`` and its canonical-eigenspace/sign rules) and
#: of the entries' layout. Change it whenever the bases a build computes change, so old entries are not
#: used. 2: ``U`` stored column by column (Fortran order, as ``eigh`` gives it) and read back so -- the
#: same values in another memory layout take another BLAS path in the products with ``U`` and change
#: their last bits (version 1 entries, row by row, changed files).
ALGORITHM = 2
#: Bytes the entries may take in all unless ``MESHLAB_MOTION_CACHE_BYTES`` says otherwise.
DEFAULT_MAX_BYTES = 2 * 2**30
#: Temporary files older than this (seconds) are a killed writer's and are removed.
STALE_TEMP_SECONDS = 3600

_MAGIC = b"MMBS"
_HEAD = struct.Struct("<4sIII")  # magic, ALGORITHM, n, crc32 of the payload (w then U by columns, f64 LE)


def default_folder() -> Path | None:
    """The store's folder from the environment: ``None`` when ``MESHLAB_MOTION_CACHE=off``."""
    env = os.environ.get("MESHLAB_MOTION_CACHE")
    if env is not None:
        if env.strip().lower() in ("off", "0", "none", ""):
            return None
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("meshlab-motion", appauthor=False)) / "bases"


@functools.lru_cache(maxsize=1)
def machine_tag() -> str:
    """A short digest of everything that can change a basis's bits on this machine (computed once per
    process: it is a fact about the process, not a cache of data)."""
    import scipy
    from threadpoolctl import threadpool_info

    libs = sorted(
        (i.get("internal_api", ""), i.get("version") or "", i.get("architecture") or "")
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    )
    text = repr((ALGORITHM, np.__version__, scipy.__version__, platform.machine(), libs))
    return hashlib.blake2b(text.encode(), digest_size=6).hexdigest()


def _max_bytes_from_env() -> int:
    env = os.environ.get("MESHLAB_MOTION_CACHE_BYTES")
    if not env:
        return DEFAULT_MAX_BYTES
    try:
        value = int(float(env))
    except ValueError:
        warnings.warn(
            f"MESHLAB_MOTION_CACHE_BYTES={env!r} is not a number; using the default",
            CacheWarning,
            stacklevel=2,
        )
        return DEFAULT_MAX_BYTES
    return max(0, value)


def _read_entry(path: Path, n: int) -> tuple[bytes, np.ndarray, int, bool]:
    """The head, the payload as ``n + n * n`` float64 values (read-only), the payload bytes found and
    whether bytes follow it. On POSIX the file is mapped (its pages come from the page cache: no copy,
    no fresh memory; the mapping outlives a later eviction of the file); elsewhere it is read into a new
    array (a mapped file could not be replaced there)."""
    nbytes = 8 * (n + n * n)
    with open(path, "rb") as fh:
        if os.name == "posix":
            size = os.fstat(fh.fileno()).st_size
            if size < _HEAD.size + nbytes:
                return fh.read(_HEAD.size), np.empty(n + n * n, dtype="<f8"), size - _HEAD.size, False
            buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
            data = np.frombuffer(buf, dtype="<f8", count=n + n * n, offset=_HEAD.size)
            return bytes(buf[: _HEAD.size]), data, nbytes, size > _HEAD.size + nbytes
        data = np.empty(n + n * n, dtype="<f8")  # read straight into the arrays returned: no copy
        head = fh.read(_HEAD.size)
        got = fh.readinto(memoryview(data).cast("B"))
        return head, data, got, bool(fh.read(1))


class BasisStore:
    """Segment bases on disk under ``folder``, by key, bounded by ``max_bytes``.

    Parameters
    ----------
    folder : path
        Where entries go (created when first written). A sub-folder per :func:`machine_tag` is used.
    max_bytes : int, optional
        Bound on the entries' total size (default: ``MESHLAB_MOTION_CACHE_BYTES`` or
        :data:`DEFAULT_MAX_BYTES`).
    """

    def __init__(self, folder, max_bytes: int | None = None):
        self.folder = Path(folder)
        self.max_bytes = _max_bytes_from_env() if max_bytes is None else int(max_bytes)
        self._dir = self.folder / machine_tag()
        self._disabled = False
        self.hits = 0
        self.misses = 0

    @classmethod
    def from_environment(cls) -> BasisStore | None:
        """The store the environment asks for (see the module's text), or ``None`` when it is off."""
        folder = default_folder()
        return None if folder is None else cls(folder)

    def _path(self, key: bytes) -> Path:
        return self._dir / f"{key.hex()}.basis"

    def get(self, key: bytes, n: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(eigenvalues (n,), U (n, n))`` stored under ``key``, or ``None`` (absent or damaged)."""
        if self._disabled:
            return None
        path = self._path(key)
        try:
            head, data, got, extra = _read_entry(path, n)
        except (OSError, ValueError):
            self.misses += 1
            return None
        ok = len(head) == _HEAD.size and got == data.nbytes and not extra
        if ok:
            magic, algorithm, stored_n, crc = _HEAD.unpack(head)
            ok = magic == _MAGIC and algorithm == ALGORITHM and stored_n == n and zlib.crc32(data) == crc
        if not ok:
            self.misses += 1
            self._remove(path)
            return None
        w, U = data[:n], data[n:].reshape(n, n, order="F")  # the layout a rebuild gives
        try:
            os.utime(path)
        except OSError:
            pass
        self.hits += 1
        return w, U

    def put(self, key: bytes, eigenvalues: np.ndarray, U: np.ndarray) -> None:
        """Store one basis (written whole or not at all), then keep the total under ``max_bytes``."""
        if self._disabled or self.max_bytes <= 0:
            return
        n = int(eigenvalues.shape[0])
        payload = (
            np.ascontiguousarray(eigenvalues, dtype="<f8").tobytes()
            + np.asfortranarray(U, dtype="<f8").tobytes(order="F")
        )
        if len(payload) + _HEAD.size > self.max_bytes:
            return
        head = _HEAD.pack(_MAGIC, ALGORITHM, n, zlib.crc32(payload))
        path = self._path(key)
        tmp = path.with_name(f".tmp-{os.getpid()}-{time.monotonic_ns()}-{path.name}")
        try:
            self._dir.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as fh:
                fh.write(head)
                fh.write(payload)
            os.replace(tmp, path)
        except OSError as exc:
            self._remove(tmp)
            self._disabled = True
            warnings.warn(
                f"basis cache {self.folder}: cannot write ({exc.strerror or exc}); going on without it "
                "(set MESHLAB_MOTION_CACHE to another folder, or to off)",
                CacheWarning,
                stacklevel=2,
            )
            return
        self.evict()

    def evict(self) -> None:
        """Remove least recently used entries until the total is under ``max_bytes``; remove killed
        writers' temporary files."""
        try:
            entries = list(os.scandir(self._dir))
        except OSError:
            return
        now = time.time()
        kept = []
        for e in entries:
            try:
                st = e.stat()
            except OSError:
                continue
            if e.name.startswith(".tmp-"):
                if now - st.st_mtime > STALE_TEMP_SECONDS:
                    self._remove(Path(e.path))
            elif e.name.endswith(".basis"):
                kept.append((st.st_mtime, st.st_size, e.path))
        total = sum(size for _, size, _ in kept)
        for _, size, path in sorted(kept):
            if total <= self.max_bytes:
                break
            self._remove(Path(path))
            total -= size

    def size(self) -> int:
        """Bytes the entries take now."""
        try:
            return sum(e.stat().st_size for e in os.scandir(self._dir) if e.name.endswith(".basis"))
        except OSError:
            return 0

    @staticmethod
    def _remove(path: Path) -> None:
        try:
            path.unlink()
        except OSError:
            pass
