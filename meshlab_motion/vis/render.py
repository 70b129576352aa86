"""Headless rendering of an animation with a per-vertex field as colours: PNG frames, GIF or MP4.

The layout is original | reconstruction side by side (two copies of the mesh offset across the image),
coloured by one field on one scale fixed over the whole sequence, seen by one camera: fixed (framing
every frame of the whole trajectory) or following a travelling model (:func:`follow_shifts`: the
bounding-box centres smoothed over time, constant zoom), chosen automatically (``camera="auto"``) when
the model travels more than its own size; the view direction is ``side``, ``front``, ``top`` or any
``x,y,z`` (:func:`view_axes`). Text (frame, field, scale, KG error) and a colour legend are drawn
onto the captured images with PIL.

Drawing happens in a child process (:mod:`meshlab_motion.vis.render_worker`, open3d's legacy Visualizer)
under an Xvfb server this module starts when ``DISPLAY`` is unset. A progress-based watchdog kills a
worker that produces no frame for ``frame_timeout`` seconds, retries once from the first missing
frame, and then raises :class:`RenderError`: rendering never hangs. This module itself imports neither
open3d nor pymeshlab.
"""

from __future__ import annotations

import os
import queue
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ParameterError, RenderError
from ..exchange.atomic import AtomicFiles, atomic_path, atomic_write_bytes
from ..extras import require
from ..fields import FieldScale
from . import colormap

# Fault injection (tests of the watchdog): the worker reads FAULT_ENV ("stall:K" or "crash:K"); a value
# in FAULT_ONCE_ENV is passed to the first attempt only.
FAULT_ENV = "MESHLAB_MOTION_RENDER_FAULT"
FAULT_ONCE_ENV = "MESHLAB_MOTION_RENDER_FAULT_ONCE"


# ----------------------------------------------------------------------------------------------- camera
@dataclass(frozen=True)
class Camera:
    """A pinhole camera in open3d's convention (x right, y down, looking along +z).

    Attributes
    ----------
    extrinsic : (4, 4) float64
        World to camera transform.
    intrinsic : (3, 3) float64
        ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]`` in pixels.
    width, height : int
    """

    extrinsic: np.ndarray
    intrinsic: np.ndarray
    width: int
    height: int

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates of world points ``(..., 3)``: ``(u, v, depth)``, each ``(...)`` float64.

        ``u`` is the column and ``v`` the row (pixel centres at integers), ``depth`` the distance along
        the view axis.
        """
        p = np.asarray(points, dtype=np.float64)
        cam = p @ self.extrinsic[:3, :3].T + self.extrinsic[:3, 3]
        z = cam[..., 2]
        u = self.intrinsic[0, 0] * cam[..., 0] / z + self.intrinsic[0, 2]
        v = self.intrinsic[1, 1] * cam[..., 1] / z + self.intrinsic[1, 2]
        return u, v, z


VIEWS = ("side", "front", "top")
CAMERAS = ("fixed", "follow", "auto")
#: ``camera="auto"`` follows a model whose bounding-box centre travels more than this many times the
#: model's own size (median bounding-box diagonal of a frame).
FOLLOW_TRAVEL = 1.0
#: Temporal smoothing of the follow camera: Gaussian sigma in frames.
FOLLOW_SIGMA = 4.0


def parse_view(view) -> str | np.ndarray:
    """Check a view direction: ``"side"``, ``"front"``, ``"top"``, or ``"x,y,z"`` / a (3,) vector.

    Returns the name, or the direction as a ``(3,)`` unit vector (the camera sits on that side of the
    model and looks back along it).
    """
    if isinstance(view, str) and view in VIEWS:
        return view
    try:
        v = np.array([float(x) for x in view.split(",")] if isinstance(view, str) else view, dtype=np.float64)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all() or not np.linalg.norm(v) > 0:
        raise ParameterError(f"view must be side, front, top or a direction x,y,z (not all 0), got {view!r}")
    return v / np.linalg.norm(v)


def view_axes(lo: np.ndarray, hi: np.ndarray, view="side") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera axes for a view of a model whose bounding box is ``lo..hi``: ``(front, up, right)``.

    The world's up axis is +y unless y is the box's smallest extent (then +z). ``front`` is where the
    camera sits (it looks along ``-front``); ``right = up x front`` is the image's horizontal axis.

    ``"side"`` (default): along the smallest extent, i.e. at the box's largest face (a walking animal in
    profile). ``"front"``: along the larger horizontal extent (the animal head-on). ``"top"``: from
    above, the larger horizontal extent across the image. A direction ``x,y,z``: from there, world up
    up in the image (or the side axis when the direction is vertical).
    """
    extent = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    side = int(np.argmin(extent))
    up_axis = 1 if side != 1 else 2
    (long_axis,) = {0, 1, 2} - {side, up_axis}
    eye = np.eye(3)
    view = parse_view(view)
    up = eye[up_axis]
    if isinstance(view, np.ndarray):
        front = view
        if abs(float(front @ up)) > 0.999:
            up = eye[side]
    elif view == "side":
        front = eye[side]
    elif view == "front":
        front = eye[long_axis]
    else:  # top
        front, up = eye[up_axis], eye[side]
    up = up - (up @ front) * front
    up /= np.linalg.norm(up)
    right = np.cross(up, front)
    return front, up, right


def frame_boxes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame bounding boxes of ``points (F, V, 3)``: ``lo (F, 3)``, ``hi (F, 3)``."""
    p = np.asarray(points, dtype=np.float64)
    return p.min(axis=1), p.max(axis=1)


def travel_ratio(points: np.ndarray) -> float:
    """How far a model travels relative to its size: the extent of the path of its bounding-box centre
    over the median diagonal of one frame's bounding box (``points (F, V, 3)``; 0 for a still model)."""
    lo, hi = frame_boxes(points)
    c = 0.5 * (lo + hi)
    size = float(np.median(np.linalg.norm(hi - lo, axis=1)))
    path = float(np.linalg.norm(c.max(axis=0) - c.min(axis=0)))
    return path / size if size > 0 else 0.0


def choose_camera(points: np.ndarray, camera: str = "auto") -> str:
    """``"fixed"`` or ``"follow"``: ``auto`` follows when :func:`travel_ratio` exceeds
    :data:`FOLLOW_TRAVEL` (the model travels more than its own size)."""
    if camera not in CAMERAS:
        raise ParameterError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
    if camera != "auto":
        return camera
    return "follow" if travel_ratio(points) > FOLLOW_TRAVEL else "fixed"


def follow_shifts(points: np.ndarray, *, sigma: float = FOLLOW_SIGMA) -> np.ndarray:
    """Where a follow camera looks in each frame: the bounding-box centres smoothed over time.

    Parameters
    ----------
    points : (F, V, 3) float array
    sigma : float
        Gaussian smoothing along time, in frames (0: no smoothing). The path is extended past its ends
        by point reflection, so constant motion is followed exactly to the last frame.

    Returns
    -------
    (F, 3) float64
        Subtracting ``shifts[f]`` from frame ``f`` keeps the model in place for one fixed camera: the
        equivalent of a camera that translates with the model (same orientation and zoom), without
        the frame-to-frame jitter of the raw centres.
    """
    from scipy.ndimage import gaussian_filter1d

    if not sigma >= 0:
        raise ParameterError(f"sigma must be >= 0, got {sigma}")
    lo, hi = frame_boxes(points)
    c = 0.5 * (lo + hi)
    F = c.shape[0]
    if sigma == 0 or F < 3:
        return c
    # Extend each end by its point reflection (2 c[0] - c[k]) so a steady walk stays a straight line up
    # to the last frame (a held or mirrored end would make the camera brake and lag there).
    pad = min(F - 1, int(np.ceil(4 * sigma)))
    ext = np.concatenate([2 * c[0] - c[pad:0:-1], c, 2 * c[-1] - c[-2:-pad - 2:-1]])
    return gaussian_filter1d(ext, sigma, axis=0, mode="nearest")[pad:pad + F]


def side_by_side(
    original: np.ndarray, reconstructed: np.ndarray | None, faces: np.ndarray, right: np.ndarray,
    *, gap: float = 0.15, per_frame: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two copies of a mesh sequence placed side by side along ``right``.

    Parameters
    ----------
    original : (F, N, 3) float array
    reconstructed : (F, N, 3) float array or None
        None gives the original alone.
    faces : (M, 3) int array
    right : (3,) float array
        Unit axis along which the reconstruction is shifted (it appears to the right).
    gap : float
        Space between the copies, as a fraction of the sequence's extent along ``right``.
    per_frame : bool
        Measure that extent frame by frame (the largest one) instead of over the whole sequence: for a
        travelling model seen by a follow camera, the copies stay one model-width apart.

    Returns
    -------
    vertices : (F, N, 3) or (F, 2N, 3) float64
    faces : (M, 3) or (2M, 3) int64
    offset : (3,) float64
        The shift applied to the reconstruction.
    """
    A = np.asarray(original, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if reconstructed is None:
        return A, faces, np.zeros(3)
    B = np.asarray(reconstructed, dtype=np.float64)
    if B.shape != A.shape:
        raise ParameterError(f"reconstruction has shape {B.shape}, the original {A.shape}")
    if per_frame:
        along = np.concatenate([A, B], axis=1) @ right  # (F, 2N)
        width = float((along.max(axis=1) - along.min(axis=1)).max())
    else:
        along = np.concatenate([A.reshape(-1, 3), B.reshape(-1, 3)]) @ right
        width = float(along.max() - along.min())
    offset = np.asarray(right, dtype=np.float64) * width * (1.0 + gap)
    vertices = np.concatenate([A, B + offset], axis=1)
    return vertices, np.concatenate([faces, faces + A.shape[1]]), offset


def frame_camera(
    points: np.ndarray, width: int, height: int, *, front: np.ndarray, up: np.ndarray,
    fov_deg: float = 30.0, margin: float = 0.05,
) -> Camera:
    """A fixed camera that sees every point of a whole sequence.

    Parameters
    ----------
    points : (..., 3) float array
        Every vertex position of every frame (e.g. ``(F, V, 3)``).
    width, height : int
        Image size in pixels.
    front, up : (3,) float arrays
        The camera sits on the ``+front`` side and looks along ``-front``, with ``up`` up in the image.
    fov_deg : float
        Vertical field of view.
    margin : float
        Fraction of the half-width/half-height kept free at the borders.

    Returns
    -------
    Camera
        Looking at the centre of the points' bounding box from the distance at which the box's corners
        just fit inside the image (minus the margin).
    """
    if width < 16 or height < 16:
        raise ParameterError(f"image size must be at least 16x16, got {width}x{height}")
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    front = np.asarray(front, dtype=np.float64) / np.linalg.norm(front)
    up = np.asarray(up, dtype=np.float64) - np.dot(up, front) * front
    up /= np.linalg.norm(up)
    right = np.cross(up, front)
    lo, hi = p.min(axis=0), p.max(axis=0)
    center = 0.5 * (lo + hi)
    corners = np.stack(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij"), axis=-1).reshape(-1, 3) - center
    f = 0.5 * height / np.tan(np.radians(fov_deg) / 2.0)
    x, y, z = corners @ right, corners @ up, corners @ front
    need_x = z + np.abs(x) * f / (0.5 * width * (1.0 - margin))
    need_y = z + np.abs(y) * f / (0.5 * height * (1.0 - margin))
    dist = float(max(need_x.max(), need_y.max(), 1e-9))
    eye = center + front * dist
    R = np.stack([right, -up, -front])  # rows: camera x, y, z axes in world coordinates
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = R
    extrinsic[:3, 3] = -R @ eye
    intrinsic = np.array([[f, 0.0, width / 2.0 - 0.5], [0.0, f, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])
    return Camera(extrinsic, intrinsic, int(width), int(height))


# ------------------------------------------------------------------------------------ X server, worker
class _Xvfb:
    """An Xvfb server on a free display number (``-displayfd``), stopped by :meth:`stop`.

    With ``terminate`` (the renderer's private server) it also exits by itself when its last client
    disconnects, so nothing outlives a killed renderer; a shared server (tests of the viewer) keeps
    running until :meth:`stop`.
    """

    def __init__(self, width: int, height: int, timeout: float = 20.0, *, terminate: bool = True):
        exe = shutil.which("Xvfb")
        if exe is None:
            raise RenderError("no DISPLAY and no Xvfb found: install xvfb (Debian: apt-get install xvfb)")
        r, w = os.pipe()
        screen = f"{max(1280, width)}x{max(1024, height)}x24"
        try:
            self.proc = subprocess.Popen(
                [exe, "-displayfd", str(w), "-screen", "0", screen, "-nolisten", "tcp",
                 "-terminate" if terminate else "-noreset"],
                pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            )
        finally:
            os.close(w)
        try:
            data = b""
            deadline = time.monotonic() + timeout
            while not data.endswith(b"\n"):
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([r], [], [], left)[0]:
                    self.stop()
                    raise RenderError(f"Xvfb did not start within {timeout:.0f} s")
                chunk = os.read(r, 64)
                if not chunk:
                    self.stop()
                    raise RenderError("Xvfb exited before reporting its display")
                data += chunk
        finally:
            os.close(r)
        self.display = f":{int(data.strip())}"

    def stop(self) -> None:
        _kill(self.proc)


def _kill(proc: subprocess.Popen) -> None:
    """Stop a child we started (its own process group), escalating to SIGKILL."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=3)
    except (ProcessLookupError, PermissionError):
        pass
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=3)


def _pump(stream, q: queue.Queue) -> None:
    for line in iter(stream.readline, ""):
        q.put(line.strip())
    q.put(None)


@dataclass
class RenderStats:
    """What a render cost.

    ``attempts`` (1 = no retry), ``seconds`` from launch to the last frame (X server, worker start and
    drawing), ``startup`` seconds from launch to the first frame of the last attempt, ``frames`` drawn,
    ``displays`` the X display of each attempt (``"egl"``: none, open3d's EGL offscreen context).
    """

    attempts: int = 0
    seconds: float = 0.0
    startup: float = 0.0
    frames: int = 0
    displays: list = field(default_factory=list)

    @property
    def fps(self) -> float:
        """Frames per second including start-up."""
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    @property
    def drawing_fps(self) -> float:
        """Frames per second after the first frame (steady drawing rate)."""
        dt = self.seconds - self.startup
        return (self.frames - 1) / dt if self.frames > 1 and dt > 0 else float("nan")


def render_meshes(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, camera: Camera, *,
    light: bool = True, background=(1.0, 1.0, 1.0), startup_timeout: float = 60.0,
    frame_timeout: float = 15.0, retries: int = 1, progress: bool = False, use_xvfb: bool | None = None,
    stats: RenderStats | None = None, depth: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Draw a coloured mesh sequence with a fixed camera in a watched child process.

    Parameters
    ----------
    vertices : (F, V, 3) float array
    faces : (M, 3) int array
    colors : (F, V, 3) float array in [0, 1]
        Per-vertex colours of every frame.
    camera : Camera
    light : bool
        Shade with open3d's default lighting (False: flat, the exact vertex colours).
    background : (3,) floats in [0, 1]
    startup_timeout, frame_timeout : float
        Seconds the watchdog waits for the worker to set up its window (``ready``), then for each
        frame.
    retries : int
        Extra attempts after a stall or crash; each resumes at the first frame not yet drawn.
    progress : bool
        A tqdm bar on stderr.
    use_xvfb : bool, optional
        Start a private Xvfb server. By default: when ``DISPLAY`` is unset and Xvfb is installed;
        without either, the worker runs with no display and open3d 0.20 falls back to an EGL offscreen
        context. A retry after a failure uses a private Xvfb whenever Xvfb is installed.
    stats : RenderStats, optional
        Filled with attempts, drawing time and frame count.
    depth : bool
        Also return the depth buffers (to tell visible vertices from hidden ones).

    Returns
    -------
    images : (F, H, W, 3) uint8 array
    depths : (F, H, W) float32 array, only with ``depth=True``
        Distance along the view axis of the drawn surface at each pixel, 0 for the background.

    Raises
    ------
    RenderError
        When the worker fails or stalls more than ``retries`` times.
    """
    V = np.asarray(vertices, dtype=np.float32)
    C = np.asarray(colors, dtype=np.float32)
    faces = np.asarray(faces)
    if V.ndim != 3 or V.shape[2] != 3 or C.shape != V.shape:
        raise ParameterError(f"vertices and colours must both be (F, V, 3), got {V.shape} and {C.shape}")
    bad_index = faces.size and (faces.min() < 0 or faces.max() >= V.shape[1])
    if faces.ndim != 2 or faces.shape[1] != 3 or bad_index:
        raise ParameterError(f"faces must be (M, 3) indices into {V.shape[1]} vertices")
    n_frames = V.shape[0]
    have_xvfb = shutil.which("Xvfb") is not None
    if use_xvfb is None:  # no DISPLAY: a private Xvfb, or open3d's own EGL context when there is no Xvfb
        use_xvfb = not os.environ.get("DISPLAY") and have_xvfb
    stats = RenderStats() if stats is None else stats
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames, desc="render", unit="frame", file=sys.stderr, leave=False,
                   disable=not sys.stderr.isatty())  # quiet when piped
    with tempfile.TemporaryDirectory(prefix="mm-render-") as tmp:
        job = Path(tmp) / "job.npz"
        out_path = Path(tmp) / "frames.npy"
        np.savez(
            job, vertices=V, faces=faces.astype(np.int32), colors=np.clip(C, 0, 1),
            extrinsic=camera.extrinsic, intrinsic=camera.intrinsic,
            size=np.array([camera.width, camera.height]), light=np.array([bool(light)]),
            background=np.asarray(background, dtype=np.float64),
        )
        out = np.lib.format.open_memmap(
            out_path, mode="w+", dtype=np.uint8, shape=(n_frames, camera.height, camera.width, 3)
        )
        depth_path = None
        if depth:
            depth_path = Path(tmp) / "depth.npy"
            np.lib.format.open_memmap(depth_path, mode="w+", dtype=np.float32,
                                      shape=(n_frames, camera.height, camera.width)).flush()
        done = 0
        reasons = []
        t0 = time.monotonic()
        try:
            for _attempt in range(retries + 1):
                stats.attempts += 1
                t_launch = time.monotonic()
                first: list[float] = []
                # A retry on a given DISPLAY that failed moves to a private Xvfb when there is one.
                xvfb_now = use_xvfb or (_attempt > 0 and have_xvfb)
                reason = _run_worker(job, out_path, depth_path, done, n_frames, xvfb_now, camera,
                                     startup_timeout, frame_timeout, bar, first, _attempt == 0, stats)
                if first:
                    stats.startup = first[0] - t_launch
                if isinstance(reason, int):
                    done = reason
                    if done == n_frames:
                        break
                    reasons.append(f"stopped at frame {done + 1}")
                else:
                    done, why = reason
                    reasons.append(why)
            else:
                raise RenderError(
                    f"headless rendering failed after {retries + 1} attempts ({'; '.join(reasons)})"
                )
        finally:
            if bar is not None:
                bar.close()
        stats.seconds += time.monotonic() - t0
        stats.frames += n_frames
        result = np.array(out)
        del out
        if depth_path is not None:
            return result, np.load(depth_path)
    return result


def runtime_dir(current: str | None) -> str:
    """``current`` when it is an absolute folder (what libwayland-client accepts without printing
    ``error: XDG_RUNTIME_DIR is invalid or not set``), else a private 0700 folder
    ``<tmp>/meshlab-motion-runtime-<uid>`` (a fresh ``mkdtemp`` one when that name is someone else's)."""
    if current and os.path.isabs(current) and os.path.isdir(current):
        return current
    folder = os.path.join(tempfile.gettempdir(), f"meshlab-motion-runtime-{os.getuid()}")
    try:
        os.makedirs(folder, mode=0o700, exist_ok=True)
        st = os.stat(folder)
        if st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise PermissionError(folder)
    except OSError:  # someone else's: a private one for this process
        folder = tempfile.mkdtemp(prefix="meshlab-motion-runtime-")
    return folder


def _run_worker(job, out_path, depth_path, start, n_frames, use_xvfb, camera, startup_timeout,
                frame_timeout, bar, first: list, first_attempt: bool, stats):
    """One worker attempt. Returns the frame count reached, or ``(count, reason)`` after a failure."""
    xvfb = None
    env = dict(os.environ)
    try:
        if use_xvfb:
            xvfb = _Xvfb(camera.width, camera.height)
            env["DISPLAY"] = xvfb.display
        env["XDG_RUNTIME_DIR"] = runtime_dir(env.get("XDG_RUNTIME_DIR"))
        stats.displays.append(env.get("DISPLAY") or "egl")
        once = env.pop(FAULT_ONCE_ENV, None)
        if once and first_attempt:  # fault injection for tests: only the first attempt misbehaves
            env[FAULT_ENV] = once
        proc = subprocess.Popen(
            [sys.executable, "-m", "meshlab_motion.vis.render_worker", str(job), str(out_path),
             "--start", str(start)] + (["--depth", str(depth_path)] if depth_path is not None else []),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
        )
        q: queue.Queue = queue.Queue()
        err_lines: list[str] = []
        threading.Thread(target=_pump, args=(proc.stdout, q), daemon=True).start()
        err_thread = threading.Thread(
            target=lambda: err_lines.extend(proc.stderr.read().splitlines()), daemon=True
        )
        err_thread.start()
        done = start
        timeout = startup_timeout
        try:
            while done < n_frames:
                try:
                    line = q.get(timeout=timeout)
                except queue.Empty:
                    return done, f"no frame for {timeout:.0f} s after frame {done} (killed)"
                if line is None:
                    proc.wait(timeout=5)
                    err_thread.join(timeout=2)
                    last = next((ln for ln in reversed(err_lines) if ln.strip()), "")
                    return done, f"worker exited with status {proc.returncode} at frame {done + 1}" + (
                        f": {last.strip()}" if last else "")
                if line == "ready":  # window and camera are set up: from now on, per-frame patience
                    timeout = frame_timeout
                elif line.startswith("frame "):
                    if not first:
                        first.append(time.monotonic())
                    done = int(line.split()[1]) + 1
                    timeout = frame_timeout
                    if bar is not None:
                        bar.update(1)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass  # every frame is in; a worker stuck in teardown is simply killed below
            return done
        finally:
            _kill(proc)
    except RenderError as exc:
        return start, str(exc)
    finally:
        if xvfb is not None:
            xvfb.stop()


# ------------------------------------------------------------------------------------------- overlays
def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


TOP_BAR = 26
BOTTOM_BAR = 46


def annotate_image(
    image: np.ndarray, scale: FieldScale, *, title: str = "", labels: tuple[str, ...] = (),
    label_x: tuple[float, ...] = (),
) -> np.ndarray:
    """An image with a text line above and a colour legend below.

    Parameters
    ----------
    image : (H, W, 3) uint8 array
    scale : FieldScale
        The legend: colour bar from ``scale.lo`` to ``scale.hi`` with its end values and field name.
    title : str
        Text drawn in the top bar (frame number, field, KG error).
    labels, label_x : sequences
        Texts drawn just under the top bar, centred on the given column (pixels).

    Returns
    -------
    (H + 26 + 46, W, 3) uint8 array
    """
    from PIL import Image, ImageDraw

    H, W = image.shape[:2]
    canvas = np.full((H + TOP_BAR + BOTTOM_BAR, W, 3), 255, dtype=np.uint8)
    canvas[TOP_BAR:TOP_BAR + H] = image
    bar_w = max(32, int(0.6 * W))
    x0 = (W - bar_w) // 2
    y0 = TOP_BAR + H + 6
    if scale.kind == "categorical":
        ids = np.arange(int(scale.lo), int(scale.hi) + 1)
        t = np.floor(np.linspace(0, ids.size, bar_w, endpoint=False)).astype(np.int64)
        strip = colormap.categorical(ids[t])
    else:
        strip = scale.colors(np.linspace(scale.lo, scale.hi, bar_w))
    canvas[y0:y0 + 14, x0:x0 + bar_w] = colormap.to_uint8(strip)[None]
    canvas[y0 - 1, x0 - 1:x0 + bar_w + 1] = 0
    canvas[y0 + 14, x0 - 1:x0 + bar_w + 1] = 0
    canvas[y0 - 1:y0 + 15, x0 - 1] = 0
    canvas[y0 - 1:y0 + 15, x0 + bar_w] = 0
    img = Image.fromarray(canvas)
    draw = ImageDraw.Draw(img)
    font = _font(14)
    small = _font(12)
    draw.text((6, 5), title, fill=(0, 0, 0), font=font)
    for text, x in zip(labels, label_x, strict=True):
        draw.text((x, TOP_BAR + 4), text, fill=(60, 60, 60), font=small, anchor="ma")
    if scale.kind == "categorical":
        lo_txt, hi_txt = f"{int(scale.lo)}", f"{int(scale.hi)}"
    else:
        lo_txt, hi_txt = f"{scale.lo:.3g}", f"{scale.hi:.3g}"
    ty = y0 + 16
    draw.text((x0, ty), lo_txt, fill=(0, 0, 0), font=small, anchor="la")
    draw.text((x0 + bar_w, ty), hi_txt, fill=(0, 0, 0), font=small, anchor="ra")
    draw.text((W // 2, ty), scale.name, fill=(0, 0, 0), font=small, anchor="ma")
    return np.asarray(img)


# ------------------------------------------------------------------------------------------ animation
@dataclass(frozen=True)
class Layout:
    """Geometry and camera of a side-by-side rendering (see :func:`layout`).

    ``vertices (F, V, 3)`` as drawn (follow camera: each frame moved by ``-shifts[f]``), ``faces (M, 3)``,
    ``camera`` (one camera for every frame, in drawing coordinates), ``n_vertices`` (N, per copy),
    ``copies`` (1 or 2), ``label_x`` (image column of each copy's centre), ``mode`` (``"fixed"`` or
    ``"follow"``), ``shifts (F, 3)`` (zero for a fixed camera) and ``offset (3,)`` (the
    reconstruction's shift beside the original).
    """

    vertices: np.ndarray
    faces: np.ndarray
    camera: Camera
    n_vertices: int
    copies: int
    label_x: tuple[float, ...]
    mode: str = "fixed"
    shifts: np.ndarray | None = None
    offset: np.ndarray | None = None

    def to_view(self, points: np.ndarray, frame: int, copy: int = 0) -> np.ndarray:
        """Drawing coordinates of world points ``(..., 3)`` of the original (``copy=0``) or the
        reconstruction (``copy=1``) in ``frame``."""
        p = np.asarray(points, dtype=np.float64)
        if self.shifts is not None:
            p = p - self.shifts[frame]
        if copy == 1 and self.offset is not None:
            p = p + self.offset
        return p


def layout(
    original: np.ndarray, reconstructed: np.ndarray | None, faces: np.ndarray, *, width: int = 640,
    height: int = 480, show: str = "both", camera: str = "fixed", view="side",
    sigma: float = FOLLOW_SIGMA, margin: float = 0.05,
) -> Layout:
    """Place the copies and frame them with one camera.

    Parameters
    ----------
    original : (F, N, 3) float array
    reconstructed : (F, N, 3) float array or None
    faces : (M, 3) int array
    width, height : int
        Image size.
    show : {"both", "original", "reconstructed"}
        Original left and reconstruction right, or one of them.
    camera : {"fixed", "follow", "auto"}
        ``fixed``: one camera sees every vertex of every frame (the whole trajectory). ``follow``: the
        camera moves with the model (:func:`follow_shifts`, smoothed over ``sigma`` frames) at the
        constant distance where every frame fits. ``auto``: follow when the model travels more than
        its own size (:func:`choose_camera`).
    view : "side", "front", "top" or "x,y,z"
        View direction (:func:`view_axes`), from the median per-frame extent of the original.
    """
    if show not in ("both", "original", "reconstructed"):
        raise ParameterError(f"show must be 'both', 'original' or 'reconstructed', got {show!r}")
    if show != "original" and reconstructed is None:
        raise ParameterError(f"show={show!r} needs a reconstruction")
    A = np.asarray(original, dtype=np.float64)
    mode = choose_camera(A, camera)
    lo, hi = frame_boxes(A)
    ext = np.median(hi - lo, axis=0)
    front, up, right = view_axes(np.zeros(3), ext, view)
    shifts = follow_shifts(A, sigma=sigma) if mode == "follow" else np.zeros((A.shape[0], 3))
    A_view = A - shifts[:, None]
    R = None if reconstructed is None else np.asarray(reconstructed, dtype=np.float64) - shifts[:, None]
    offset = np.zeros(3)
    if show == "both":
        verts, fcs, offset = side_by_side(A_view, R, faces, right, per_frame=mode == "follow")
    else:
        verts = A_view if show == "original" else R
        fcs = np.asarray(faces, dtype=np.int64)
    cam = frame_camera(verts, width, height, front=front, up=up, margin=margin)
    centers = [A_view.reshape(-1, 3).mean(axis=0)]
    if show == "both":
        centers.append(centers[0] + offset)
    u, _, _ = cam.project(np.stack(centers))
    return Layout(verts, fcs, cam, A.shape[1], len(centers), tuple(float(x) for x in u), mode,
                  shifts, offset if show == "both" else None)


def render_field(
    original: np.ndarray, reconstructed: np.ndarray | None, faces: np.ndarray, values: np.ndarray,
    scale: FieldScale, *, names=None, per_frame_kg=None, width: int = 640, height: int = 480,
    show: str = "both", light: bool = True, overlay: bool = True, progress: bool = False,
    stats: RenderStats | None = None, camera: str = "fixed", view="side", **worker_options,
) -> np.ndarray:
    """Images of a sequence coloured by one field: the layout of :func:`layout` with overlays.

    Parameters
    ----------
    original : (F, N, 3) float array
    reconstructed : (F, N, 3) float array or None
    faces : (M, 3) int array
    values : (F, N) float array
        The field, coloured with ``scale`` on every copy.
    scale : FieldScale
    names : sequence of str, optional
        Frame names for the title.
    per_frame_kg : (F,) float array, optional
        KG error (percent) of each frame, shown in the title.
    width, height : int
        Size of the 3-D view; the overlays add 72 rows.
    show, camera, view, light, progress, stats, **worker_options
        See :func:`layout` and :func:`render_meshes`.
    overlay : bool
        Draw the title and legend (False returns the bare ``(F, height, width, 3)`` renders).

    Returns
    -------
    (F, H', width, 3) uint8 array
    """
    values = np.asarray(values, dtype=np.float64)
    A = np.asarray(original, dtype=np.float64)
    if values.shape != A.shape[:2]:
        raise ParameterError(f"field has shape {values.shape}, expected {A.shape[:2]}")
    lay = layout(A, reconstructed, faces, width=width, height=height, show=show, camera=camera, view=view)
    colors = scale.colors(values)
    if lay.copies == 2:
        colors = np.concatenate([colors, colors], axis=1)
    images = render_meshes(lay.vertices, lay.faces, colors, lay.camera, light=light, progress=progress,
                           stats=stats, **worker_options)
    if not overlay:
        return images
    F = A.shape[0]
    labels = {"both": ("original", "reconstruction"), "original": ("original",),
              "reconstructed": ("reconstruction",)}[show]
    out = []
    for i in range(F):
        title = f"frame {i + 1}/{F}"
        if names is not None:
            title += f" ({names[i]})"
        title += f"   field: {scale.name}"
        if per_frame_kg is not None:
            title += f"   KG error {float(per_frame_kg[i]):.4g} %"
        out.append(annotate_image(images[i], scale, title=title, labels=labels, label_x=lay.label_x))
    return np.stack(out)


def write_images(images: np.ndarray, out, *, fps: float = 12.0, names=None) -> Path:
    """Write rendered frames ``(F, H, W, 3) uint8`` as a GIF, an MP4, or PNGs in a folder.

    ``out`` ending in ``.gif`` or ``.mp4`` gives one file, ``.png`` the first image; anything else is a
    folder (created) with one ``<frame stem>.png`` per frame (``names`` give the stems; default
    ``0001.png`` ...). Written atomically (``exchange.atomic``): a failure leaves no part of a file.
    """
    import imageio.v2 as imageio

    out = Path(out)
    if fps <= 0:
        raise ParameterError(f"fps must be positive, got {fps}")
    suffix = out.suffix.lower()
    if suffix == ".gif":
        atomic_write_bytes(out, imageio.mimwrite("<bytes>", list(images), format="GIF",
                                                 duration=1000.0 / fps, loop=0))
    elif suffix == ".png":
        atomic_write_bytes(out, imageio.imwrite("<bytes>", images[0], format="png"))
    elif suffix == ".mp4":
        require("imageio_ffmpeg", f"{out.name}: MP4 output")
        F, H, W, _ = images.shape
        pad = np.full((F, -(-H // 16) * 16, -(-W // 16) * 16, 3), 255, dtype=np.uint8)
        pad[:, :H, :W] = images
        with atomic_path(out) as tmp, imageio.get_writer(
            tmp, format="FFMPEG", fps=fps, codec="libx264", quality=8, macro_block_size=16,
            ffmpeg_log_level="error",
        ) as w:
            for frame in pad:
                w.append_data(frame)
    elif suffix:
        raise ParameterError(f"output {out} must end in .gif, .mp4 or .png, or be a folder (no suffix)")
    else:
        if names is None:
            names = [f"{i + 1:04d}" for i in range(len(images))]
        stems = [Path(n).stem for n in names]
        with AtomicFiles(out) as files:
            for stem, frame in zip(stems, images, strict=True):
                files.write(f"{stem}.png", imageio.imwrite("<bytes>", frame, format="png"))
    return out
