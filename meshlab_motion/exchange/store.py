"""Frames kept on disk, not in memory: what a long sequence is read into when it is streamed.

``FrameStore`` holds ``(F, N, 3)`` float64 positions in an unnamed temporary file (plain ``write`` /
``pread``, no memory map, so the pages are the page cache's, not the process's). The loader appends
every frame as it parses it (``exchange.load.open_sequence``); the encoder then reads the frames back
fragment by fragment. The file is deleted when the store is closed or garbage collected, and by the
operating system if the process dies (it never has a name).

The directory is ``$MESHLAB_MOTION_TMPDIR`` if set, else the system's temporary directory; it needs
``F x N x 24`` bytes free (2,000 frames of 50,000 vertices: 2.4 GB).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np

from ..errors import SequenceError

ROW = 3 * 8  # bytes of one vertex
#: Frames read at a time when gathering a few vertices' trajectories.
COLUMN_CHUNK = 16


def _tmpdir() -> str | None:
    return os.environ.get("MESHLAB_MOTION_TMPDIR") or None


class FrameStore:
    """``(F, N, 3)`` float64 frames in a temporary file, written in frame order, read in any order.

    Parameters
    ----------
    n_frames, n_vertices : int
        The shape; frames are appended one at a time (``append``) until ``n_frames`` are in.
    """

    def __init__(self, n_frames: int, n_vertices: int, *, shared: bool = False):
        self.n_frames, self.n_vertices = int(n_frames), int(n_vertices)
        self.shape = (self.n_frames, self.n_vertices, 3)
        self.count = 0
        self.path = None
        if shared:  # a named file other processes open (workers write their frames into it)
            self._file = tempfile.NamedTemporaryFile(dir=_tmpdir(), prefix="meshlab-motion-frames-",
                                                     suffix=".f64")
            self.path = self._file.name
            self._file.truncate(self.n_frames * self.n_vertices * ROW)
        else:
            self._file = tempfile.TemporaryFile(dir=_tmpdir(), prefix="meshlab-motion-frames-")
        self._fd = self._file.fileno()
        self._frame_bytes = self.n_vertices * ROW

    def handle(self) -> StoreFile:
        """The store's file as a picklable :class:`StoreFile` (a shared store only)."""
        if self.path is None:
            raise ValueError("only a shared FrameStore has a file other processes can open")
        return StoreFile(self.path, self.n_frames, self.n_vertices)

    def filled(self) -> None:
        """Every frame was written through :meth:`handle` (by other processes): readable now."""
        self.count = self.n_frames

    # -- writing ----------------------------------------------------------------------------------
    def append(self, positions: np.ndarray) -> None:
        """Add the next frame ``(N, 3)``."""
        x = np.ascontiguousarray(positions, dtype="<f8")
        if x.shape != (self.n_vertices, 3):
            raise SequenceError(f"frame {self.count + 1}: {x.shape[0]} vertices, expected {self.n_vertices}")
        if self.count >= self.n_frames:
            raise SequenceError(f"more than {self.n_frames} frames appended")
        try:
            os.pwrite(self._fd, x.tobytes(), self.count * self._frame_bytes)
        except OSError as e:  # disk full: say where and how much
            raise SequenceError(
                f"cannot keep the frames on disk ({e.strerror}); the sequence needs "
                f"{self.n_frames * self._frame_bytes / 1e9:.2f} GB in {_tmpdir() or tempfile.gettempdir()} "
                "(set MESHLAB_MOTION_TMPDIR to a larger disk)"
            ) from None
        self.count += 1

    # -- reading ----------------------------------------------------------------------------------
    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames ``start..stop-1`` as a new ``(stop - start, N, 3)`` float64 array."""
        start, stop = int(start), int(stop)
        if not 0 <= start <= stop <= self.count:
            raise IndexError(f"frames {start}..{stop - 1} outside the {self.count} stored")
        return _pread_frames(self._fd, start, stop, self.n_vertices)

    def columns(self, index: np.ndarray, chunk: int = COLUMN_CHUNK) -> np.ndarray:
        """``frames[:, index]`` for every stored frame, ``(F, len(index), 3)``, read ``chunk`` at a time."""
        index = np.asarray(index, dtype=np.int64)
        out = np.empty((self.count, index.size, 3), dtype=np.float64)
        if index.size == 0:
            return out
        for a in range(0, self.count, chunk):
            b = min(a + chunk, self.count)
            out[a:b] = self.read(a, b)[:, index]
        return out

    def __getitem__(self, i):
        """``store[i]``: frame ``i`` ``(N, 3)``."""
        if isinstance(i, (int, np.integer)):
            i = int(i) + (self.count if i < 0 else 0)
            return self.read(i, i + 1)[0]
        raise TypeError("a FrameStore is indexed by one frame number; use read(start, stop) or columns()")

    def __len__(self) -> int:
        return self.count

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __del__(self):  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:
            pass


def _pread_frames(fd: int, start: int, stop: int, n_vertices: int) -> np.ndarray:
    frame_bytes = n_vertices * ROW
    n = (stop - start) * frame_bytes
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:  # pread may return less than asked
        k = os.preadv(fd, [view[got:]], start * frame_bytes + got)
        if k <= 0:
            raise SequenceError("the temporary frame store was truncated")
        got += k
    return np.frombuffer(buf, dtype="<f8").reshape(stop - start, n_vertices, 3)


@dataclass(frozen=True)
class StoreFile:
    """A shared :class:`FrameStore`'s file, as another process (a worker) opens it: ``write(k, X)``
    puts frames ``k .. k + len(X) - 1``, ``read(a, b)`` returns frames ``a .. b-1`` (``(b - a, N, 3)``
    float64). Picklable (a path and a shape); the file must be on storage every worker sees
    (``$MESHLAB_MOTION_TMPDIR``)."""

    path: str
    n_frames: int
    n_vertices: int

    def _open(self, flags: int) -> int:
        try:
            return os.open(self.path, flags)
        except OSError as e:
            raise SequenceError(
                f"cannot open the shared frame store {self.path} ({e.strerror}): workers must see the "
                "parent's MESHLAB_MOTION_TMPDIR"
            ) from None

    def write(self, k: int, X: np.ndarray) -> None:
        x = np.ascontiguousarray(X, dtype="<f8")
        if x.ndim != 3 or x.shape[1:] != (self.n_vertices, 3) or not 0 <= k <= k + len(x) <= self.n_frames:
            raise SequenceError(f"frames {k}..{k + len(x) - 1}: shape {x.shape} does not fit the frame store")
        fd = self._open(os.O_WRONLY)
        try:
            data = memoryview(x.reshape(-1).view(np.uint8))
            offset, done = k * self.n_vertices * ROW, 0
            while done < len(data):
                try:
                    done += os.pwrite(fd, data[done:], offset + done)
                except OSError as e:  # disk full: say where and how much
                    raise SequenceError(
                        f"cannot keep the frames on disk ({e.strerror}); the sequence needs "
                        f"{self.n_frames * self.n_vertices * ROW / 1e9:.2f} GB in "
                        f"{os.path.dirname(self.path)} "
                        "(set MESHLAB_MOTION_TMPDIR to a larger disk)"
                    ) from None
        finally:
            os.close(fd)

    def read(self, start: int, stop: int) -> np.ndarray:
        if not 0 <= start <= stop <= self.n_frames:
            raise IndexError(f"frames {start}..{stop - 1} outside the {self.n_frames} stored")
        fd = self._open(os.O_RDONLY)
        try:
            return _pread_frames(fd, int(start), int(stop), self.n_vertices)
        finally:
            os.close(fd)
