"""Interactive playback with open3d: original and reconstruction with a per-vertex field as a heatmap.

The window shows the layout of :func:`meshlab_motion.vis.render.layout` (original | reconstruction, or one
of them; fixed or follow camera, view direction) coloured by one field on its fixed scale, with a colour
bar under the models. Frame, field, scale and KG error are printed on one status line of the terminal
(the legacy open3d window cannot draw text); screenshots carry them as overlays, with the overlay's
legend (its numbers) in place of the unlabelled 3-D colour bar, so a screenshot shows one legend.
Playback state lives in :class:`Player`, which has no open3d dependency and is tested on its own;
:func:`view` wires it to ``open3d.visualization.VisualizerWithKeyCallback``. open3d is imported only
by :func:`view`.
"""

from __future__ import annotations

import os
import re
import socket
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import NoDisplayError, ParameterError
from ..exchange.atomic import atomic_write_bytes
from ..exchange.outputs import free_name
from ..extras import require
from ..fields import FIELD_NAMES
from .render import annotate_image, layout, runtime_dir

# (key label, GLFW key codes, action, help text), in the order printed.
KEYS = (
    ("space", (32,), "play", "play / pause"),
    ("right", (262,), "next", "next frame (pauses)"),
    ("left", (263,), "previous", "previous frame (pauses)"),
    ("+", (61, 334), "faster", "faster playback (x1.5)"),
    ("-", (45, 333), "slower", "slower playback (/1.5)"),
    ("F", (70,), "field", "next field: " + ", ".join(FIELD_NAMES)),
    ("O", (79,), "original", "show the original only"),
    ("R", (82,), "reconstructed", "show the reconstruction only"),
    ("B", (66,), "both", "show both side by side"),
    ("S", (83,), "screenshot", "save a screenshot PNG (with frame, field, scale and KG error)"),
    ("Q / Esc", (81, 256), "quit", "close the window"),
)


def keys_help() -> str:
    """The key bindings, one per line."""
    return "\n".join(f"  {label:<8} {text}" for label, _, _, text in KEYS)


def ensure_runtime_dir() -> str:
    """Set ``XDG_RUNTIME_DIR`` when it is unset, empty, relative or not a folder (a login without a
    session, ``sudo``, a container, ``XDG_RUNTIME_DIR=run`` typed in a shell), so the window libraries do
    not print ``error: XDG_RUNTIME_DIR is invalid or not set in the environment.`` on a run that works
    (libwayland-client, which GLFW tries before X11, prints it for any value that does not start with
    ``/``): a private 0700 folder ``<tmp>/meshlab-motion-runtime-<uid>``, as the specification asks.
    An absolute folder the user set is kept (a Wayland session's sockets live there). Returns the
    folder in use."""
    os.environ["XDG_RUNTIME_DIR"] = folder = runtime_dir(os.environ.get("XDG_RUNTIME_DIR"))
    return folder


def x_display_reachable(display: str, timeout: float = 2.0) -> bool:
    """True when an X server accepts connections at ``display`` (``:N``, ``:N.S``, ``host:N``).

    Needed because open3d 0.20 silently falls back to an invisible EGL context when the X server is
    unreachable, which would leave the viewer playing where nobody can see or close it.
    """
    m = re.fullmatch(r"(?P<host>[^:]*):(?P<num>\d+)(?:\.\d+)?", display.strip())
    if m is None:
        return Path(display.split(":")[0]).exists() if display.startswith("/") else False
    host, num = m.group("host"), int(m.group("num"))
    if host.startswith("/"):  # launchd-style socket path (macOS XQuartz)
        return Path(host).exists()
    if host in ("", "unix"):
        for address in (f"/tmp/.X11-unix/X{num}", f"\0/tmp/.X11-unix/X{num}"):  # file, then abstract
            try:
                with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
                    sock.settimeout(timeout)
                    sock.connect(address)
                return True
            except OSError:
                continue
        if host == "unix":
            return False
        host = "localhost"
    try:
        with socket.create_connection((host, 6000 + num), timeout=timeout):
            return True
    except OSError:
        return False


def has_display() -> bool:
    """True when ``DISPLAY`` names an X server that accepts connections (open3d's windows are X11)."""
    display = os.environ.get("DISPLAY", "")
    return bool(display) and x_display_reachable(display)


NO_DISPLAY = ("no display to open a window on (DISPLAY is unset); "
              "use `meshlab-motion render` for images/GIF/MP4")


def no_display_message() -> str:
    """The one-line error for a machine where the viewer cannot open a window."""
    display = os.environ.get("DISPLAY", "")
    if not display:
        return NO_DISPLAY
    return (f"no X server answers at DISPLAY={display}; "
            "use `meshlab-motion render` for images/GIF/MP4")


class Player:
    """Playback state: frame, play/pause, speed, field, which copies are shown.

    Parameters
    ----------
    n_frames : int
    fields : sequence of str
        Field names in cycling order.
    field : str
        Field shown first.
    show : {"both", "original", "reconstructed"}
    fps : float
        Playback speed in frames per second.
    """

    SHOWS = ("both", "original", "reconstructed")

    def __init__(self, n_frames: int, fields, field: str = "error", show: str = "both", fps: float = 12.0):
        self.n_frames = int(n_frames)
        self.fields = tuple(fields)
        if field not in self.fields:
            raise ParameterError(f"field must be one of {self.fields}, got {field!r}")
        if show not in self.SHOWS:
            raise ParameterError(f"show must be one of {self.SHOWS}, got {show!r}")
        if not fps > 0:
            raise ParameterError(f"fps must be positive, got {fps}")
        self.frame = 0
        self.playing = True
        self.fps = float(fps)
        self.field = field
        self.show = show
        self.advanced = 0  # frames advanced by playback

    def act(self, action: str) -> bool:
        """Apply a key's action; True when the picture changes."""
        if action == "play":
            self.playing = not self.playing
            return False
        if action in ("next", "previous"):
            self.playing = False
            self.frame = (self.frame + (1 if action == "next" else -1)) % self.n_frames
            return True
        if action == "faster":
            self.fps = min(self.fps * 1.5, 240.0)
            return False
        if action == "slower":
            self.fps = max(self.fps / 1.5, 0.25)
            return False
        if action == "field":
            self.field = self.fields[(self.fields.index(self.field) + 1) % len(self.fields)]
            return True
        if action in self.SHOWS:
            changed = self.show != action
            self.show = action
            return changed
        raise ParameterError(f"unknown viewer action {action!r}")

    def tick(self, elapsed: float) -> bool:
        """Advance playback by ``elapsed`` seconds' worth (whole frames); True when the frame changed."""
        if not self.playing:
            return False
        steps = int(elapsed * self.fps)
        if steps <= 0:
            return False
        self.frame = (self.frame + steps) % self.n_frames
        self.advanced += steps
        return True


def _legend_mesh(scale, lo: np.ndarray, hi: np.ndarray, right: np.ndarray, up: np.ndarray, n: int = 64):
    """A colour-bar strip (open3d TriangleMesh) centred under the box ``lo..hi``."""
    o3d = require("open3d", "view")

    center = 0.5 * (lo + hi)
    width = float(np.abs((hi - lo) @ right)) * 0.6
    height = float(np.abs((hi - lo) @ up))
    base = center - up * (0.5 * height + 0.08 * height) - right * (width / 2)
    t = np.linspace(0.0, 1.0, n + 1)
    bottom = base + np.outer(t * width, right)
    top = bottom + up * (0.04 * height)
    verts = np.concatenate([bottom, top])
    i = np.arange(n)
    faces = np.concatenate([np.stack([i, i + 1, i + n + 1], 1), np.stack([i + 1, i + n + 2, i + n + 1], 1)])
    if scale.kind == "categorical":
        vals = scale.lo + np.floor(t * (scale.hi - scale.lo + 1 - 1e-9))
    else:
        vals = scale.lo + t * (scale.hi - scale.lo)
    colors = np.concatenate([scale.colors(vals)] * 2)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(faces))
    mesh.vertex_colors = o3d.utility.Vector3dVector(colors)
    mesh.compute_vertex_normals()
    return mesh


def view(inspection, *, field: str = "error", show: str = "both", fps: float = 12.0, width: int = 1280,
         height: int = 640, exit_after: int | None = None, screenshot_dir=".", out=sys.stderr,
         camera: str = "auto", view="side") -> int:
    """Open the interactive window and play the sequence until it is closed.

    Parameters
    ----------
    inspection : fields.Inspection
        The sequence, its reconstruction, fields and scales.
    field, show, fps :
        Initial state (see :class:`Player`).
    width, height : int
        Window size.
    exit_after : int, optional
        Close after playback has advanced this many frames (for tests and demos), saving a screenshot.
    screenshot_dir : path
        Where ``S`` saves ``meshlab-motion-<frame>-<field>.png``.
    out : text stream
        Where the key list and the status line go.
    camera, view :
        Camera mode (``fixed``, ``follow`` or ``auto``) and view direction (see ``render.layout``).

    Returns
    -------
    int
        Frames advanced by playback.

    Raises
    ------
    NoDisplayError
        No display, or open3d could not create a window.
    """
    if not has_display():
        raise NoDisplayError(no_display_message())
    ensure_runtime_dir()
    o3d = require("open3d", "view")

    ins = inspection
    player = Player(ins.anim.n_frames, list(ins.fields), field=field, show=show, fps=fps)
    layouts = {s: layout(ins.anim.frames, ins.reconstructed, ins.anim.faces, width=width, height=height,
                         show=s, camera=camera, view=view) for s in Player.SHOWS}
    vis = o3d.visualization.VisualizerWithKeyCallback()
    if not vis.create_window(window_name="meshlab-motion view", width=width, height=height):
        raise NoDisplayError("open3d could not create a window on this display; use `meshlab-motion render`")
    state = {"mesh": None, "legend": None, "last": time.monotonic(), "status": ""}

    def colors_now(lay):
        c = ins.scales[player.field].colors(ins.fields[player.field][player.frame])
        return np.concatenate([c] * lay.copies)

    def status() -> str:
        sc = ins.scales[player.field]
        return (f"frame {player.frame + 1}/{player.n_frames} ({ins.anim.names[player.frame]})  "
                f"field {sc.describe()}  KG error {ins.per_frame_kg[player.frame]:.4g} %  "
                f"[{player.show}, {player.fps:.3g} fps{'' if player.playing else ', paused'}]")

    def print_status():
        line = status()
        if line != state["status"]:
            print("\r" + line.ljust(len(state["status"])), end="", file=out, flush=True)
            state["status"] = line

    def build(reset_camera: bool):
        lay = layouts[player.show]
        for key in ("mesh", "legend"):
            if state[key] is not None:
                vis.remove_geometry(state[key], reset_bounding_box=False)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(lay.vertices[player.frame]),
                                         o3d.utility.Vector3iVector(lay.faces.astype(np.int32)))
        mesh.vertex_colors = o3d.utility.Vector3dVector(colors_now(lay))
        mesh.compute_vertex_normals()
        flat = lay.vertices.reshape(-1, 3)
        ext = lay.camera.extrinsic
        legend = _legend_mesh(ins.scales[player.field], flat.min(0), flat.max(0), ext[0, :3], -ext[1, :3])
        vis.add_geometry(mesh, reset_bounding_box=reset_camera)
        vis.add_geometry(legend, reset_bounding_box=False)
        state["mesh"], state["legend"] = mesh, legend
        if reset_camera:
            cam = lay.camera
            params = o3d.camera.PinholeCameraParameters()
            params.extrinsic = cam.extrinsic
            params.intrinsic = o3d.camera.PinholeCameraIntrinsic(
                width, height, cam.intrinsic[0, 0], cam.intrinsic[1, 1], cam.intrinsic[0, 2],
                cam.intrinsic[1, 2])
            vis.get_view_control().convert_from_pinhole_camera_parameters(params, allow_arbitrary=True)

    def update_frame():
        lay = layouts[player.show]
        mesh = state["mesh"]
        mesh.vertices = o3d.utility.Vector3dVector(lay.vertices[player.frame])
        mesh.vertex_colors = o3d.utility.Vector3dVector(colors_now(lay))
        mesh.compute_vertex_normals()
        vis.update_geometry(mesh)

    def screenshot():
        # One legend, with its numbers: the overlay's. The unlabelled 3-D strip is hidden for the capture.
        if state["legend"] is not None:
            vis.remove_geometry(state["legend"], reset_bounding_box=False)
        img = np.asarray(vis.capture_screen_float_buffer(do_render=True))
        if state["legend"] is not None:
            vis.add_geometry(state["legend"], reset_bounding_box=False)
        img = np.rint(np.clip(img, 0, 1) * 255).astype(np.uint8)
        lay = layouts[player.show]
        labels = {"both": ("original", "reconstruction"), "original": ("original",),
                  "reconstructed": ("reconstruction",)}[player.show]
        title = (f"frame {player.frame + 1}/{player.n_frames}   field: {player.field}   "
                 f"KG error {ins.per_frame_kg[player.frame]:.4g} %")
        shot = annotate_image(img, ins.scales[player.field], title=title, labels=labels,
                              label_x=lay.label_x[:len(labels)])
        import imageio.v2 as imageio

        # a name of ours: never an existing file (S pressed twice, an earlier session's)
        path = free_name(Path(screenshot_dir) / f"meshlab-motion-{player.frame + 1:04d}-{player.field}.png")
        atomic_write_bytes(path, imageio.imwrite("<bytes>", shot, format="png"))
        print(f"\nsaved {path}", file=out, flush=True)
        state["status"] = ""

    def on_key(action):
        def callback(_vis):
            if action == "quit":
                vis.close()
                return False
            if action == "screenshot":
                screenshot()
                return False
            before_show, before_field = player.show, player.field
            changed = player.act(action)
            if player.show != before_show or player.field != before_field:
                build(reset_camera=player.show != before_show)
            elif changed:
                update_frame()
            print_status()
            return True
        return callback

    for _label, codes, action, _text in KEYS:
        for code in codes:
            vis.register_key_callback(code, on_key(action))

    def on_tick(_vis):
        now = time.monotonic()
        elapsed = now - state["last"]
        if elapsed * player.fps < 1.0:
            return False
        state["last"] = now
        changed = player.tick(elapsed)
        if changed:
            update_frame()
            print_status()
        if exit_after is not None and player.advanced >= exit_after:
            screenshot()
            vis.close()
        return changed

    opt = vis.get_render_option()
    opt.mesh_show_back_face = True
    opt.background_color = np.ones(3)
    build(reset_camera=True)
    print("meshlab-motion view: keys\n" + keys_help(), file=out, flush=True)
    print_status()
    vis.register_animation_callback(on_tick)
    vis.run()
    vis.destroy_window()
    print("", file=out, flush=True)
    return player.advanced
