"""Point caches: PC2 (Blender's Mesh Cache modifier, 3ds Max) and MDD (LightWave, Blender).

Both hold positions only, one block of ``N`` float32 ``xyz`` per frame; the polygons come from the rest
mesh (``topology=`` option, ``--topology MESH`` on the command line: an OBJ/PLY/OFF/USD file read with
``load.read_raw``, whose vertex count must match).

PC2 (little-endian)::

    char[12]  signature "POINTCACHE2\\0"
    int32     file version (1)
    int32     numPoints
    float32   startFrame
    float32   sampleRate      (frames between two samples)
    int32     numSamples
    float32   [numSamples][numPoints][3]

MDD (big-endian)::

    int32     frame count F
    int32     point count N
    float32   [F] time of each frame, in seconds
    float32   [F][N][3]

Some MDD writers (Blender's MDD add-on) store one extra block first, the rest pose, so the data holds
``F + 1`` blocks; the reader skips it (noting so) and records ``extras["mdd"]["rest_frame"]``, and the
writer then repeats the first frame as rest block.

Headers are kept in ``Surface.extras``: ``extras["pc2"] = {"start_frame", "sample_rate"}``,
``extras["mdd"] = {"times": [...] (seconds, of the frames read), "rest_frame"}``, plus the shared
``"fps"`` (MDD: from the frame times) and ``"start_frame"``.
"""

from __future__ import annotations

import dataclasses
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from .atomic import atomic_open, atomic_write_bytes
from .frame import Format, RawSequence
from .onefile import (
    DEFAULT_FPS,
    check_output_file,
    chosen_samples,
    fps_and_start,
    frame_times,
    sample_names,
    split_pose_normals,
    warn_dropped,
)

PC2_SIGNATURE = b"POINTCACHE2\0"
PC2_HEADER = struct.Struct("<12siiffi")  # 32 bytes
MDD_HEADER = struct.Struct(">ii")  # 8 bytes

__all__ = [
    "CacheFrames", "open_cache", "read_mdd", "read_pc2", "read_sequence", "write_mdd", "write_pc2",
    "write_sequence",
]


# --------------------------------------------------------------------------------------------------
# Raw caches: positions and header
# --------------------------------------------------------------------------------------------------
def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise SequenceError(f"{path.name}: cannot read file: {exc.strerror or exc}") from None


def _blocks(path: Path, data: bytes, offset: int, n_blocks: int, n_points: int, dtype: str) -> np.ndarray:
    """``(n_blocks, n_points, 3) float64`` from float32 blocks at ``offset`` (truncation names the frame)."""
    frame_bytes = 12 * n_points
    have = len(data) - offset
    if have < n_blocks * frame_bytes:
        complete = max(have, 0) // frame_bytes
        raise SequenceError(
            f"{path.name}: truncated at frame {complete + 1} of {n_blocks}: the header declares "
            f"{n_blocks} frames of {n_points} points ({offset + n_blocks * frame_bytes} bytes), "
            f"the file holds {len(data)} bytes"
        )
    arr = np.frombuffer(data, dtype=dtype, count=n_blocks * n_points * 3, offset=offset)
    with np.errstate(invalid="ignore"):  # NaN of a damaged file: the loader names its frame and vertex
        return arr.reshape(n_blocks, n_points, 3).astype(np.float64)


def read_pc2(path) -> tuple[np.ndarray, dict]:
    """Every frame of a PC2 file: ``(frames (F, N, 3) float64, header dict)``.

    ``header`` has ``version``, ``points``, ``start_frame``, ``sample_rate``, ``samples``.
    """
    path = Path(path)
    data = _read_bytes(path)
    if len(data) < PC2_HEADER.size:
        raise SequenceError(f"{path.name}: not a PC2 file ({len(data)} bytes, shorter than its header)")
    sig, version, n_points, start, rate, n_samples = PC2_HEADER.unpack_from(data)
    if sig != PC2_SIGNATURE:
        raise SequenceError(f"{path.name}: not a PC2 file (signature {sig[:11]!r}, expected 'POINTCACHE2')")
    if n_points < 1 or n_samples < 1:
        raise SequenceError(f"{path.name}: PC2 header declares {n_samples} samples of {n_points} points")
    frames = _blocks(path, data, PC2_HEADER.size, n_samples, n_points, "<f4")
    extra = len(data) - PC2_HEADER.size - 12 * n_points * n_samples
    header = {
        "version": version,
        "points": n_points,
        "start_frame": float(start),
        "sample_rate": float(rate),
        "samples": n_samples,
        "trailing_bytes": extra,
    }
    return frames, header


def read_mdd(path) -> tuple[np.ndarray, dict]:
    """Every frame of an MDD file: ``(frames (F, N, 3) float64, header dict)``.

    ``header`` has ``frames``, ``points``, ``times`` (seconds, ``F`` floats) and ``rest_frame`` (the
    file stores a rest block before the frames; it is not part of ``frames``).
    """
    path = Path(path)
    data = _read_bytes(path)
    if len(data) < MDD_HEADER.size:
        raise SequenceError(f"{path.name}: not an MDD file ({len(data)} bytes, shorter than its header)")
    n_frames, n_points = MDD_HEADER.unpack_from(data)
    if n_frames < 1 or n_points < 1 or n_frames > len(data) or n_points > len(data):
        raise SequenceError(
            f"{path.name}: not an MDD file (header declares {n_frames} frames of {n_points} points)"
        )
    times_end = MDD_HEADER.size + 4 * n_frames
    if len(data) < times_end:
        raise SequenceError(f"{path.name}: truncated in the frame times ({len(data)} bytes)")
    times = np.frombuffer(data, dtype=">f4", count=n_frames, offset=MDD_HEADER.size).astype(np.float64)
    frame_bytes = 12 * n_points
    rest = len(data) == times_end + (n_frames + 1) * frame_bytes
    if not rest and len(data) > times_end + n_frames * frame_bytes:
        raise SequenceError(
            f"{path.name}: {len(data) - times_end - n_frames * frame_bytes} bytes after the {n_frames} "
            f"frames the header declares: not an MDD file of {n_points} points"
        )
    blocks = _blocks(path, data, times_end, n_frames + int(rest), n_points, ">f4")
    header = {"frames": n_frames, "points": n_points, "times": times.tolist(), "rest_frame": rest}
    return (blocks[1:] if rest else blocks), header


# --------------------------------------------------------------------------------------------------
# The sequence reader (load.read_raw dispatches here)
# --------------------------------------------------------------------------------------------------
def _rest_surface(path: Path, topology, n_points: int):
    from .load import read_raw, sequence_format  # the loader reads the rest mesh (it imports this module)

    kind = path.suffix.lower().lstrip(".").upper()
    if topology is None:
        raise SequenceError(
            f"{path.name}: a {kind} point cache holds positions only; give the rest mesh with its "
            "polygons: --topology MESH (an OBJ/PLY/OFF/USD file with the same vertices)"
        )
    topo = Path(topology)
    if topo.suffix.lower() in (".pc2", ".mdd"):
        raise ParameterError(f"--topology {topology}: a point cache has no polygons; give a mesh file")
    if sequence_format(topo) is not None:
        rest = read_raw(topo, frames=1)
    else:
        rest = read_raw(topo)
        if rest.frames.shape[0] != 1:
            raise ParameterError(f"--topology {topology}: names {rest.frames.shape[0]} frames; give one mesh")
    if rest.frames.shape[1] != n_points:
        raise SequenceError(
            f"{path.name}: the cache has {n_points} points but the topology {topo.name} has "
            f"{rest.frames.shape[1]} vertices"
        )
    return rest.surface


def read_sequence(path: Path, *, frames=None, topology=None, **options):
    """Read a ``.pc2`` or ``.mdd`` cache with the polygons of ``topology`` into a ``frame.RawSequence``.

    Parameters
    ----------
    path : Path
    frames : None, int, slice or "start:stop:step"
        Samples to keep (``paths.select_frames``).
    topology : str or PathLike
        The rest mesh (required): its polygons, UVs, groups and materials become the sequence's.

    Returns
    -------
    frame.RawSequence
        ``frames (F, N, 3)``, names ``"<stem>.<k>.obj"``, numbers ``k`` (1-based sample).
    """

    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to point caches")
    suffix = path.suffix.lower()
    if suffix == ".pc2":
        data, head = read_pc2(path)
        ext = {"start_frame": head["start_frame"], "sample_rate": head["sample_rate"]}
    elif suffix == ".mdd":
        data, head = read_mdd(path)
        ext = {"times": head["times"], "rest_frame": head["rest_frame"]}
    else:
        raise ParameterError(f"{path.name}: not a point cache (.pc2 or .mdd)")
    # the rest mesh is one pose: normals it shares between vertices by coincidence must come apart
    surface = split_pose_normals(_rest_surface(path, topology, data.shape[1]))
    chosen = chosen_samples(path, data.shape[0], frames)
    head = {**head, **ext}
    surface, notices = _cache_surface(path, suffix, head, surface, chosen)
    return RawSequence(
        np.ascontiguousarray(data[chosen]),
        surface,
        sample_names(path, chosen),
        tuple(k + 1 for k in chosen),
        notices,
        source=path.name,
    )


# --------------------------------------------------------------------------------------------------
# Frame ranges by offset (workers read their own frames)
# --------------------------------------------------------------------------------------------------
def _read_head(path: Path, n: int) -> tuple[bytes, int]:
    """The first ``n`` bytes of ``path`` (fewer if shorter) and its size."""
    try:
        with open(path, "rb") as f:
            return f.read(n), os.fstat(f.fileno()).st_size
    except OSError as exc:
        raise SequenceError(f"{path.name}: cannot read file: {exc.strerror or exc}") from None


@dataclass(frozen=True)
class CacheFrames:
    """Frames of a PC2/MDD cache read by offset (picklable: any process that sees the file reads a
    range itself): ``cache(a, b)`` -> ``(b - a, N, 3)`` float64, the ``a``-th to ``b-1``-th of the
    chosen samples.

    ``offset``: byte of the first block; ``blocks``: the file's block of every chosen sample (the rest
    block of an MDD is not one); ``dtype``: ``"<f4"`` (PC2) or ``">f4"`` (MDD)."""

    path: str
    offset: int
    n_points: int
    dtype: str
    blocks: tuple

    @property
    def n_frames(self) -> int:
        return len(self.blocks)

    def __call__(self, start: int, stop: int) -> np.ndarray:
        out = np.empty((stop - start, self.n_points, 3), dtype=np.float64)
        frame = 12 * self.n_points
        with open(self.path, "rb") as f:
            i = start
            while i < stop:  # runs of consecutive blocks in one read
                j = i + 1
                while j < stop and self.blocks[j] == self.blocks[j - 1] + 1:
                    j += 1
                f.seek(self.offset + frame * self.blocks[i])
                data = f.read(frame * (j - i))
                if len(data) < frame * (j - i):
                    raise SequenceError(f"{Path(self.path).name}: truncated at frame {i + 1}")
                arr = np.frombuffer(data, dtype=self.dtype).reshape(j - i, self.n_points, 3)
                with np.errstate(invalid="ignore"):
                    out[i - start : j - start] = arr
                i = j
        return out


def open_cache(path: Path, *, frames=None, topology=None, normal_frames_budget=None, **options):
    """:func:`read_sequence` without reading the positions: ``(CacheFrames, surface, names, numbers,
    notices)`` with the same checks of the header and the file's size, and the same surface, names and
    notices (the positions are then read by frame range, ``CacheFrames``). ``normal_frames_budget``
    does not apply (a cache has no normals of its own: the rest mesh's are static)."""
    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to point caches")
    suffix = path.suffix.lower()
    if suffix == ".pc2":
        data, size = _read_head(path, PC2_HEADER.size)
        if len(data) < PC2_HEADER.size:
            raise SequenceError(f"{path.name}: not a PC2 file ({len(data)} bytes, shorter than its header)")
        sig, _version, n_points, start, rate, n_samples = PC2_HEADER.unpack_from(data)
        if sig != PC2_SIGNATURE:
            raise SequenceError(
                f"{path.name}: not a PC2 file (signature {sig[:11]!r}, expected 'POINTCACHE2')"
            )
        if n_points < 1 or n_samples < 1:
            raise SequenceError(f"{path.name}: PC2 header declares {n_samples} samples of {n_points} points")
        offset, n_blocks, first, dtype = PC2_HEADER.size, n_samples, 0, "<f4"
        head = {"start_frame": float(start), "sample_rate": float(rate),
                "trailing_bytes": size - PC2_HEADER.size - 12 * n_points * n_samples}
    elif suffix == ".mdd":
        data, size = _read_head(path, MDD_HEADER.size)
        if len(data) < MDD_HEADER.size:
            raise SequenceError(f"{path.name}: not an MDD file ({len(data)} bytes, shorter than its header)")
        n_frames, n_points = MDD_HEADER.unpack_from(data)
        if n_frames < 1 or n_points < 1 or n_frames > size or n_points > size:
            raise SequenceError(
                f"{path.name}: not an MDD file (header declares {n_frames} frames of {n_points} points)"
            )
        offset = MDD_HEADER.size + 4 * n_frames
        if size < offset:
            raise SequenceError(f"{path.name}: truncated in the frame times ({size} bytes)")
        data, _ = _read_head(path, offset)
        times = np.frombuffer(data, dtype=">f4", count=n_frames, offset=MDD_HEADER.size).astype(np.float64)
        rest = size == offset + (n_frames + 1) * 12 * n_points
        if not rest and size > offset + n_frames * 12 * n_points:
            raise SequenceError(
                f"{path.name}: {size - offset - n_frames * 12 * n_points} bytes after the {n_frames} "
                f"frames the header declares: not an MDD file of {n_points} points"
            )
        n_blocks, first, dtype = n_frames + int(rest), int(rest), ">f4"
        head = {"times": times.tolist(), "rest_frame": rest}
    else:
        raise ParameterError(f"{path.name}: not a point cache (.pc2 or .mdd)")
    frame_bytes = 12 * n_points
    if size - offset < n_blocks * frame_bytes:
        complete = max(size - offset, 0) // frame_bytes
        raise SequenceError(
            f"{path.name}: truncated at frame {complete + 1} of {n_blocks}: the header declares "
            f"{n_blocks} frames of {n_points} points ({offset + n_blocks * frame_bytes} bytes), "
            f"the file holds {size} bytes"
        )
    surface = split_pose_normals(_rest_surface(path, topology, n_points))
    chosen = chosen_samples(path, n_blocks - first, frames)
    surface, notices = _cache_surface(path, suffix, head, surface, chosen)
    cache = CacheFrames(str(path), offset, n_points, dtype, tuple(first + k for k in chosen))
    return cache, surface, sample_names(path, chosen), tuple(k + 1 for k in chosen), notices


def _cache_surface(path: Path, suffix: str, head: dict, surface, chosen) -> tuple:
    """The sequence's surface (the rest mesh's, with the cache's header in its extras) and notices."""
    extras = dict(surface.extras)
    if "upAxis" in (extras.get("usd") or {}):  # the positions are the cache's, not the stage's
        extras["usd"] = {k: v for k, v in extras["usd"].items() if k != "upAxis"}
    notices = []
    if suffix == ".pc2":
        rate, start = head["sample_rate"], head["start_frame"]
        if not (np.isfinite(rate) and rate > 0):  # a damaged header: one notice, the defaults used
            notices.append(f"{path.name}: the header's sample rate {rate:g} is not a positive number; "
                           "1 (one frame between samples) is used")
            rate = 1.0
        if not np.isfinite(start):
            notices.append(f"{path.name}: the header's start frame {start:g} is not a finite number; "
                           "1 is used")
            start = 1.0
        ext = {"start_frame": start, "sample_rate": rate}
        extras["start_frame"] = start + rate * chosen[0]
        ext["start_frame"] = extras["start_frame"]
        extras["pc2"] = ext
        if head["trailing_bytes"]:
            notices.append(f"{path.name}: ignored {head['trailing_bytes']} bytes after the last sample")
    else:
        ext = {"times": head["times"], "rest_frame": head["rest_frame"]}
        times = np.asarray(head["times"])
        if not np.isfinite(times).all():  # a damaged header: one notice, times from the frame numbers
            bad = int(np.flatnonzero(~np.isfinite(times))[0])
            notices.append(f"{path.name}: frame time {bad + 1} is {times[bad]:g}; the times are not kept "
                           f"(frames taken 1/{DEFAULT_FPS:g} s apart)")
            times = np.arange(times.size) / DEFAULT_FPS
        sel = times[chosen]
        dt = np.diff(times)
        if dt.size and (dt > 0).all():
            fps = float(np.round(1.0 / np.median(dt), 6))
            extras["fps"] = fps
            extras["start_frame"] = float(np.round(sel[0] * fps, 6))
        ext["times"] = sel.tolist()
        extras["mdd"] = ext
        if head["rest_frame"]:
            notices.append(f"{path.name}: skipped the rest-pose block stored before the {len(times)} frames")
    # the rest mesh's material library serves every frame of the cache
    mtllib = tuple(surface.mtllib[0] for _ in chosen) if surface.mtllib else ()
    return dataclasses.replace(surface, extras=extras, mtllib=mtllib), tuple(notices)


# --------------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------------
def _as_frames(frames) -> np.ndarray:
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3 or f.shape[2] != 3 or f.shape[0] < 1 or f.shape[1] < 1:
        raise ParameterError(f"frames must have shape (F, N, 3), got {f.shape}")
    if not np.isfinite(f).all():
        raise ParameterError("frames hold non-finite coordinates")
    big = np.abs(f).max()
    if big > np.finfo(np.float32).max:
        raise ParameterError(f"a coordinate ({big:.3g}) does not fit the float32 of a point cache")
    return f


def pc2_bytes(frames, *, start_frame: float = 1.0, sample_rate: float = 1.0) -> bytes:
    """The bytes of a PC2 file holding ``frames (F, N, 3)`` (stored as float32)."""
    f = _as_frames(frames)
    head = PC2_HEADER.pack(PC2_SIGNATURE, 1, f.shape[1], float(start_frame), float(sample_rate), f.shape[0])
    return head + f.astype("<f4").tobytes()


def mdd_bytes(frames, times, *, rest_frame: bool = False) -> bytes:
    """The bytes of an MDD file holding ``frames (F, N, 3)`` at ``times (F,)`` seconds (float32)."""
    f = _as_frames(frames)
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (f.shape[0],) or not np.isfinite(t).all():
        raise ParameterError(f"MDD needs one finite time per frame ({f.shape[0]}), got shape {t.shape}")
    blocks = np.concatenate([f[:1], f]) if rest_frame else f
    head = MDD_HEADER.pack(f.shape[0], f.shape[1])
    return head + t.astype(">f4").tobytes() + blocks.astype(">f4").tobytes()


def write_pc2(path, frames, *, start_frame: float = 1.0, sample_rate: float = 1.0) -> Path:
    """Write ``frames (F, N, 3)`` as a PC2 file atomically."""
    return atomic_write_bytes(Path(path), pc2_bytes(frames, start_frame=start_frame, sample_rate=sample_rate))


def write_mdd(path, frames, times, *, rest_frame: bool = False) -> Path:
    """Write ``frames (F, N, 3)`` at ``times (F,)`` seconds as an MDD file atomically."""
    return atomic_write_bytes(Path(path), mdd_bytes(frames, times, rest_frame=rest_frame))


def write_sequence(
    output, frames, surface, names, *, moved=True, overwrite=False, inputs=None, precision=None
) -> list[Path]:
    """The point-cache writer ``write.write_sequence`` dispatches to (``.pc2`` or ``.mdd``).

    Positions only: one warning line says that the polygons (and UVs, ...) stay with the rest mesh.
    The header comes from ``surface.extras`` (see the module docstring); without one, PC2 starts at
    frame ``extras["start_frame"]`` (1) with sample rate 1, and MDD times are ``(start + k) / fps``
    (``extras["fps"]``, 24 by default; start 0).
    """
    out = check_output_file(output, inputs=inputs, overwrite=overwrite)
    f = _as_frames(frames)
    head, dtype, rest = _cache_layout(output, out, surface.extras or {}, f.shape[0], f.shape[1])
    blocks = np.concatenate([f[:1], f]) if rest else f
    _warn_positions_only(out, surface, names, f.shape[0], f.shape[1])
    return [atomic_write_bytes(out, head + blocks.astype(dtype).tobytes())]


def _cache_layout(output, out: Path, extras: dict, n_frames: int, n_points: int) -> tuple[bytes, str, bool]:
    """``(header bytes, block dtype, rest block)`` of the point cache ``out`` holding ``n_frames`` frames
    of ``n_points`` points, with the header ``extras`` keep (module docstring; MDD: the times too)."""
    suffix = out.suffix.lower()
    if suffix == ".pc2":
        pc2 = extras.get("pc2") or {}
        _, start = fps_and_start(extras, 1.0)
        rate = float(pc2.get("sample_rate", 1.0)) if isinstance(pc2.get("sample_rate"), (int, float)) else 1.0
        return PC2_HEADER.pack(PC2_SIGNATURE, 1, n_points, start, rate, n_frames), "<f4", False
    if suffix == ".mdd":
        times = frame_times(extras, "mdd.times", n_frames)
        if times is None:
            fps, start = fps_and_start(extras, 0.0)
            times = (start + np.arange(n_frames)) / (fps or DEFAULT_FPS)
        t = np.asarray(times, dtype=np.float64)
        if not np.isfinite(t).all():
            raise ParameterError(f"MDD needs one finite time per frame ({n_frames})")
        rest = bool((extras.get("mdd") or {}).get("rest_frame", False))
        return MDD_HEADER.pack(n_frames, n_points) + t.astype(">f4").tobytes(), ">f4", rest
    raise ParameterError(f"{output}: not a point cache name (.pc2 or .mdd)")


def _warn_positions_only(out: Path, surface, names, n_frames: int, n_points: int) -> None:
    lost = ["polygons"]
    for name, label in (("uv", "UVs"), ("normals", "normals"), ("colors", "vertex colours")):
        if getattr(surface, name) is not None:
            lost.append(label)
    if tuple(names) != sample_names(out, range(n_frames)):
        lost.append("frame names")
    warn_dropped(
        f"{out.name} stores positions only ({n_frames} frames x {n_points} points, float32); "
        f"{', '.join(lost)} stay with the rest mesh: read it back with --topology MESH"
    )


class FrameStream:
    """A point cache written as its frames come, all-or-nothing: the streaming form of
    :func:`write_sequence`, byte for byte the same file.

    The header (``n_frames`` frames of ``n_points`` points; MDD: every frame's time) is written first,
    then each ``write(frames (f, N, 3), names)`` appends its blocks to a temporary file beside
    ``output`` (``atomic.atomic_open``), renamed to ``output`` when the ``with`` block ends without an
    error after exactly ``n_frames`` frames; otherwise the temporary is removed and an existing
    ``output`` is left as it was. ``written`` lists the file once committed.
    """

    def __init__(self, output, surface, n_points: int, n_frames: int, *, overwrite: bool = False,
                 inputs=None, precision: int | None = None):
        self.out = check_output_file(output, inputs=inputs, overwrite=overwrite)
        self.surface, self.n, self.n_frames = surface, int(n_points), int(n_frames)
        self.head, self.dtype, self.rest = _cache_layout(output, self.out, surface.extras or {},
                                                         self.n_frames, self.n)
        self.names: list[str] = []
        self.written: list[Path] = []
        self._ctx = atomic_open(self.out)
        self._fh = None

    def __enter__(self) -> FrameStream:
        self._fh = self._ctx.__enter__()
        self._fh.write(self.head)
        return self

    def write(self, frames, names, mtllib=()) -> None:
        """Append a block of frames (``mtllib`` is not kept: positions only)."""
        f = _as_frames(frames)
        if f.shape[1] != self.n or len(self.names) + f.shape[0] > self.n_frames or len(names) != f.shape[0]:
            raise ParameterError(
                f"{self.out.name}: a block of {f.shape[0]} frames x {f.shape[1]} points ({len(names)} names) "
                f"after {len(self.names)} of {self.n_frames} frames x {self.n} points"
            )
        if self.rest and not self.names:
            self._fh.write(f[:1].astype(self.dtype).tobytes())
        self._fh.write(f.astype(self.dtype).tobytes())
        self.names += list(names)

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None and len(self.names) != self.n_frames:
            exc = ParameterError(f"{self.out.name}: {len(self.names)} of {self.n_frames} frames written")
            self._ctx.__exit__(type(exc), exc, None)
            raise exc
        if self._ctx.__exit__(exc_type, exc, tb):
            return True
        if exc_type is None:
            _warn_positions_only(self.out, self.surface, self.names, self.n_frames, self.n)
            self.written = [self.out]
        return False


FORMAT = Format("pointcache", "point cache (PC2, MDD)", (".pc2", ".mdd"), frames=False,
                read=read_sequence, write=write_sequence, stream=FrameStream, open=open_cache,
                note="positions only: the polygons come from --topology MESH")
