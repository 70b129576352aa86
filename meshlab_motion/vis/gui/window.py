"""The ``gui`` window: polyscope (OpenGL 3, imgui panel), the control panel beside the 3-D view.

Everything the panel does is a method of :class:`~meshlab_motion.vis.gui.state.GuiState`; this module
draws the state (mesh, colours, marker, legend, plot, lists) and queues the panel's button presses,
which the main loop runs between frames (so a screenshot or a save never happens inside a draw).
Reconstructions run in a child process (:mod:`.worker`) while the loop keeps drawing.

Why polyscope (measured, see docs/gui.md): on this machine's software OpenGL, open3d's GUI drew 30
frames of horse-gallop in about 50 s (Filament on Mesa's Vulkan llvmpipe), polyscope in about 3 s; both
its GLFW (X11, Xvfb) and EGL (no X server) backends ran 20 out of 20 trials.

polyscope is imported only here (``pip install meshlab-motion[gui]``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ...errors import GuiError, MeshlabMotionError, ParameterError
from ...exchange.atomic import atomic_write_bytes
from ...exchange.outputs import free_name
from ...extras import require
from ...fields import FIELD_NAMES
from .state import SHOWS, TABS, TEMPORAL, GuiState, ranges

PANEL_WIDTH = 430
#: Room kept right of every field of the panel for its label (imgui's negative item width).
LABEL_WIDTH = 150
#: polyscope's frame limit in the loop: a tick that comes too early is skipped (the loop polls the job)
FPS_MODE = "skip_frames_to_hit_target"
#: Lines of the last action's line at the top of the panel (a longer one is cut there, whole in a tooltip).
STATUS_LINES = 3
#: The smallest window the layout is made (and tested) for; ``gui --size`` refuses smaller.
MIN_SIZE = (1024, 640)
#: The codec combo's entries: a file's rate targets first (``compress -o``), then the in-memory experiment.
CODEC_ORDER = ("quality", "target-kg", "target-bpvf", "off")
CODEC_LABELS = ("file: quality", "file: target KG %", "file: target bpvf", "in memory: factor %")

# (label, imgui key names, action, help), in the order listed by --help and in the window.
KEYS = (
    ("space", ("Space",), "play", "play / pause"),
    ("right / left", ("RightArrow", "LeftArrow"), "step", "next / previous frame (pauses)"),
    ("+ / -", ("Equal", "KeypadAdd", "Minus", "KeypadSubtract"), "speed", "faster / slower playback (x1.5)"),
    ("F", ("F",), "field", "next field: " + ", ".join(FIELD_NAMES)),
    ("O / R / B", ("O", "R", "B"), "show", "original only / reconstruction only / both"),
    ("Enter", ("Enter",), "reconstruct", "reconstruct with the panel's settings"),
    ("Esc", ("Escape",), "cancel", "cancel the running reconstruction"),
    ("H", ("H",), "hottest", "locate the hottest vertex of the frame"),
    ("S", ("S",), "screenshot", "save a screenshot (panel and 3-D view)"),
    ("C", ("C",), "copy", "copy the equivalent `meshlab-motion compress` command"),
    ("Q", ("Q",), "quit", "close the window"),
)


def keys_help() -> str:
    """The key bindings, one per line."""
    return "\n".join(f"  {label:<13} {text}" for label, _, _, text in KEYS)


def _import_polyscope():
    """polyscope and its imgui/implot modules, or the one ``MissingDependencyError`` naming ``[gui]``."""
    ps = require("polyscope", "the gui window")
    return ps, require("polyscope.imgui", "the gui window"), require("polyscope.implot", "the gui window")


def choose_backend(script: bool) -> str:
    """``"glfw"`` with a reachable X display; ``"egl"`` (no window on screen) for a script without one."""
    from ..viewer import has_display, no_display_message

    if has_display():
        return "glfw"
    if script:
        return "egl"
    raise GuiError(no_display_message().replace("`meshlab-motion render` for images/GIF/MP4",
                                                "`meshlab-motion gui INPUT --do ...` (EGL) or `render`"))


def drawn_polygons(anim, copies: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The polygons the window draws: the input's (``clean.cleaned_surface``, whose fan is
    ``anim.faces``) on the cleaned vertices, once per copy (copy ``k`` on vertices ``k N ..``).

    Drawn as polygons, not as their fan triangles, so that polyscope lights each with the polygon's own
    normal (the sum of its fan's cross products, Newell's vector): a fan triangle with collinear corners
    (a corner left in the middle of an edge, as Blender's Dissolve Edges leaves them) has no normal of its
    own and drew its polygon, and every face around its corners, black.

    Returns ``sizes (P * copies,) int64`` and ``corners (C * copies,) int64``.
    """
    from ...clean import cleaned_surface

    surf = cleaned_surface(anim)
    n = anim.n_vertices
    sizes = np.tile(np.asarray(surf.face_sizes, dtype=np.int64), copies)
    corners = np.concatenate([np.asarray(surf.face_corners, dtype=np.int64) + k * n for k in range(copies)])
    return sizes, corners


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of ``(n, 3)`` arrays (``np.cross`` without its overhead)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def polygon_areas(V: np.ndarray, sizes: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Area of every polygon ``(P,) float64`` at positions ``V (n, 3)``: half the norm of its Newell
    vector (the sum of ``(v_i - v_0) x (v_{i+1} - v_0)`` over its corners; exact for planar polygons)."""
    if sizes.size and (sizes == 3).all():  # triangles: one cross product each
        t = corners.reshape(-1, 3)
        a = V[t[:, 0]]
        n = _cross(V[t[:, 1]] - a, V[t[:, 2]] - a)
    else:
        start = np.cumsum(sizes) - sizes
        first = np.repeat(V[corners[start]], sizes, axis=0)
        nxt = np.arange(1, corners.size + 1)
        nxt[start + sizes - 1] = start
        n = np.add.reduceat(_cross(V[corners] - first, V[corners[nxt]] - first), start, axis=0)
    return 0.5 * np.sqrt(np.einsum("ij,ij->i", n, n))


def flat_polygons(V: np.ndarray, sizes: np.ndarray, corners: np.ndarray, rel: float = 1e-10) -> np.ndarray:
    """Indices of the polygons with no area at positions ``V`` (below ``rel`` x the squared bounding-box
    diagonal): they cover no pixel, and a polygon without a normal would turn the smooth normals of
    its corners -- and every face around them -- black, so the window leaves them out of that frame."""
    diag2 = float(np.sum((V.max(axis=0) - V.min(axis=0)) ** 2)) if V.size else 0.0
    return np.flatnonzero(polygon_areas(V, sizes, corners) <= rel * max(diag2, 1e-300))


def polyscope_faces(sizes: np.ndarray, corners: np.ndarray, leave_out=()):
    """``register_surface_mesh`` faces: an ``(P, k)`` array when every polygon has ``k`` corners, else a
    list of corner lists; the polygons ``leave_out`` are not drawn."""
    keep = np.ones(sizes.size, dtype=bool)
    keep[np.asarray(leave_out, dtype=np.int64)] = False
    if sizes.size and (sizes == sizes[0]).all():
        return corners.reshape(-1, int(sizes[0]))[keep]
    start = np.cumsum(sizes) - sizes
    return [corners[a:a + k].tolist() for a, k, ok in zip(start, sizes, keep, strict=True) if ok]


def layout_summary(size, measured: dict) -> str:
    """The ``layout`` line of the measured regions (``Window.measured``): ``fits`` or what is clipped
    (too wide: text or fields cut at the edge) or needs scrolling (too tall), with the pixels."""
    bad, parts = [], []
    for name, m in measured.items():
        w, h = m["size"]
        parts.append(f"{name} {w:.0f}x{h:.0f}")
        if m["over_x"] > 0.5:
            bad.append(f"{name} {m['over_x']:.0f} px too wide")
        if m["over_y"] > 0.5:
            bad.append(f"{name} {m['over_y']:.0f} px too tall")
    head = f"layout {size[0]}x{size[1]}: "
    return head + ("fits: " + ", ".join(parts) if not bad else "clipped: " + "; ".join(bad))


def _rgba(c, a=1.0):
    return (float(c[0]), float(c[1]), float(c[2]), a)


def _u32(c, a=1.0) -> int:
    r, g, b = (int(round(255 * float(x))) for x in c[:3])
    return (int(round(255 * a)) << 24) | (b << 16) | (g << 8) | r


class Window:
    """The window around a :class:`GuiState`.

    Parameters
    ----------
    state : GuiState
    size : (int, int)
        Window size in pixels (the panel takes :data:`PANEL_WIDTH` on the left).
    backend : {"glfw", "egl"}
    out, err : text streams
        Where result lines and errors go (besides the panel).
    """

    def __init__(self, state: GuiState, *, size=(1440, 820), backend: str = "glfw", out=sys.stdout,
                 err=sys.stderr):
        self.state = state
        self.size = (int(size[0]), int(size[1]))
        self.backend = backend
        self.out, self.err = out, err
        self.pending: list[tuple] = []   # (method, args, kwargs) queued by the panel
        self.job = None                  # worker.Job running
        self.job_line = ""
        self.quit = False
        self._drawn = -1
        self._layout_key = None
        self._lay = None
        self._mesh = None
        self._polys, self._polys_key, self._flat = None, None, None
        self._flat_frames: dict = {}     # frame -> its polygons without area (this layout)
        self.flat_left_out = 0           # polygons without area left out of the frame drawn
        self.measured: dict = {}         # name -> {"size": (w, h), "over_x": px, "over_y": px}
        self._footer_h = 6 * 27.0        # the playback rows' height, measured each frame
        self._shots = 0
        self.frames_drawn = 0
        # text fields of the panel
        self.f_path = state.source or ""
        self.f_frames = "" if state.frames_sel is None else str(state.frames_sel)
        self.f_cap = "" if state.max_vertices is None else str(state.max_vertices)
        self.f_recon = ""
        self.f_frames_out = "reconstructed"
        self.f_mmc = "out.mmc"
        self.f_annot = "annotated"
        self.f_shot = "meshlab-motion-gui.png"
        self.f_view = state.view if isinstance(state.view, str) else ",".join(f"{x:g}" for x in state.view)
        self.overwrite = False
        self._browse = None

    # ------------------------------------------------------------------------------------- set-up
    def open(self):
        ps, _, psplot = _import_polyscope()
        self.ps, self.psplot = ps, psplot
        ps.set_program_name("meshlab-motion gui")
        ps.set_verbosity(0)
        ps.set_use_prefs_file(False)
        ps.set_allow_headless_backends(True)
        ps.set_window_size(*self.size)
        ps.set_errors_throw_exceptions(True)
        ps.set_frame_tick_limit_fps_mode(FPS_MODE)
        try:
            ps.init("openGL3_egl" if self.backend == "egl" else "openGL3_glfw")
        except Exception as exc:  # noqa: BLE001 - any failure to get a GL context is one line
            raise GuiError(f"could not open the window ({self.backend}): {exc}") from None
        ps.set_build_default_gui_panels(False)
        ps.set_ground_plane_mode("none")
        ps.set_background_color((1.0, 1.0, 1.0))
        ps.set_navigation_style("turntable")
        ps.set_vertical_fov_degrees(30.0)
        ps.set_automatically_compute_scene_extents(False)
        ps.set_open_imgui_window_for_user_callback(False)
        ps.set_user_callback(self._panel)
        self.state.screenshot_hook = self._screenshot
        self.state.layout_hook = self.layout_line
        from .worker import Job

        if Job.context().get_start_method() == "forkserver":  # start it now, not at the first Reconstruct
            from multiprocessing import forkserver

            forkserver.ensure_running()

    def close(self):
        if self.job is not None and not self.job.finished:
            self.job.cancel()
        try:
            self.ps.shutdown()
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------------------------------ the loop
    def run(self, steps=None, *, timeout: float = 600.0) -> int:
        """Run until closed (or the script ends). Returns the exit status (2 after a script error)."""
        steps = list(steps) if steps is not None else None
        last = time.monotonic()
        playing_left = 0
        waiting = False
        tolerant = False
        play_line = False
        n = 0
        t_start = time.monotonic()
        try:
            while not self.quit:
                if self.backend == "glfw" and self.ps.window_requests_close():
                    break
                now = time.monotonic()
                dt, last = now - last, now
                self._poll_job()
                if steps is not None and now - t_start > timeout:
                    print(f"meshlab-motion: error: --do did not finish in {timeout:g} s", file=self.err)
                    return 2
                if steps is None:
                    self.state.tick(dt)
                while self.pending:
                    method, args, kwargs = self.pending.pop(0)
                    self._run_action(method, args, kwargs, echo=steps is not None)
                if steps is not None:
                    if waiting and self.job is None:
                        waiting = False
                        if self.state.error:
                            if not tolerant:
                                print(self.state.error, file=self.err)
                                return 2
                            print(self.state.error, file=self.out, flush=True)
                    if playing_left > 0:
                        self.state.play_frames(1)
                        playing_left -= 1
                        if playing_left == 0 and play_line:
                            play_line = False
                            print(f"played {n} frames; " + self.state.frame_line(), file=self.out, flush=True)
                    elif not waiting:
                        if not steps:
                            break
                        step = steps.pop(0)
                        tolerant = step.tolerant
                        if step.verb == "quit":
                            break
                        self._update_scene()
                        self.ps.frame_tick()  # the state is on screen before the action runs
                        if step.verb == "play":
                            try:
                                n = self.state.play_count(step.args[0])
                            except MeshlabMotionError as exc:
                                from .state import error_line

                                self.state.error = error_line(exc)
                                print(self.state.error, file=self.out if tolerant else self.err, flush=True)
                                if not tolerant:
                                    return 2
                            else:
                                playing_left = n  # drawn one by one below, then the line
                                play_line = True
                        elif step.verb == "reconstruct":
                            if self._start_job():
                                waiting = True
                            elif not tolerant:
                                print(self.state.error, file=self.err)
                                return 2
                            else:
                                print(self.state.error, file=self.out, flush=True)
                        else:
                            line = self.state.do(step.method, *step.args, **step.kwargs)
                            if line is None:
                                if not tolerant:
                                    print(self.state.error, file=self.err)
                                    return 2
                                line = self.state.error
                            print(line, file=self.out, flush=True)
                self._update_scene()
                self.ps.frame_tick()
                self.frames_drawn += 1
        finally:
            self.close()
        return 0

    def _run_action(self, method, args, kwargs, echo=False):
        if method == "reconstruct":
            self._start_job()
            return
        if method == "cancel":
            if self.job is not None:
                self.job.cancel()
                self.job = None
                self.state.error = ""
                self.job_line = "reconstruction cancelled (the previous result stays)"
                self.state.log.append(self.job_line)
            return
        if method == "quit":
            self.quit = True
            return
        if method == "copy":
            line = self.state.command_line()
            try:
                self.ps.imgui.SetClipboardText(line)
            except Exception:  # noqa: BLE001 - no clipboard (EGL): the line is printed anyway
                pass
            self.state.log.append(line)
            print(line, file=self.out, flush=True)
            return
        line = self.state.do(method, *args, **kwargs)
        if line is not None and (echo or method in ("command_line",)):
            print(line, file=self.out, flush=True)

    def _start_job(self) -> bool:
        from .worker import Job

        st = self.state
        try:
            anim = st._need_anim()
            st.settings.check()
            st.settings.params().check(anim.n_frames, anim.n_vertices)
        except MeshlabMotionError as exc:
            from .state import error_line

            st.error = error_line(exc)
            st.log.append(st.error)
            return False
        if self.job is not None:
            self.job.cancel()
        self.job = Job(anim, st.settings)
        st.error = ""
        self.job_line = "reconstructing ..."
        return True

    def _poll_job(self):
        if self.job is None:
            return
        kind, *payload = self.job.poll()
        if kind == "running":
            return
        st = self.state
        if kind == "done":
            line = st.finish(payload[0])
            st.error = ""
            st.log.append(line)
            self.job_line = line
            print(line, file=self.out, flush=True)
        elif kind == "error":
            st.error = payload[0]
            st.log.append(st.error)
            self.job_line = ""
        self.job = None

    # ----------------------------------------------------------------------------------- the scene
    def _view_size(self):
        return max(64, self.size[0] - PANEL_WIDTH), self.size[1]

    def _update_scene(self):
        st = self.state
        if st.version == self._drawn:
            return
        self._drawn = st.version
        ps = self.ps
        if st.anim is None:
            if self._mesh is not None:
                ps.remove_all_structures()
                self._mesh, self._layout_key = None, None
            return
        from ..render import layout, view_axes

        res = st.current
        show = st.show if res is not None else "original"
        key = (id(st.anim), id(res), show, st.camera, str(st.view))
        if key != self._layout_key:
            w, h = self._view_size()
            recon = res.frames_hat if res is not None else None
            self._lay = layout(st.anim.frames, recon, st.anim.faces, width=w, height=h, show=show,
                               camera=st.camera, view=st.view)
            ps.remove_all_structures()
            if self._polys_key != (id(st.anim), self._lay.copies):
                self._polys = drawn_polygons(st.anim, self._lay.copies)
                self._polys_key = (id(st.anim), self._lay.copies)
            self._mesh, self._flat, self._flat_frames = None, None, {}
            self._register_mesh(st.frame)
            lo, hi = self._lay.vertices.reshape(-1, 3).min(0), self._lay.vertices.reshape(-1, 3).max(0)
            ps.set_bounding_box(lo, hi)
            ps.set_length_scale(float(np.linalg.norm(hi - lo)))
            lo_f, hi_f = st.anim.frames.min(axis=1), st.anim.frames.max(axis=1)
            _, world_up, _ = view_axes(np.zeros(3), np.median(hi_f - lo_f, axis=0), "side")  # as layout
            ps.set_up_dir(["x_up", "y_up", "z_up"][int(np.argmax(np.abs(world_up)))])  # orbit about it
            self._apply_camera(self._lay)
            self._layout_key = key
        else:
            self._register_mesh(st.frame)
        lay = self._lay
        if res is not None:
            scale = res.scales[st.field]
            colors = np.tile(scale.colors(res.fields[st.field][st.frame]), (lay.copies, 1))
        else:
            colors = np.full((lay.vertices.shape[1], 3), 0.72)
        self._mesh.add_color_quantity("field", colors, enabled=True)
        if st.marker is not None and st.marker[0] == st.frame and res is not None:
            f, v = st.marker
            pts = [lay.to_view(st.anim.frames[f, v], f, 0)] if show != "reconstructed" else []
            if show == "both":
                pts.append(lay.to_view(res.frames_hat[f, v], f, 1))
            elif show == "reconstructed":
                pts.append(lay.to_view(res.frames_hat[f, v], f, 0))
            ps.register_point_cloud("hottest", np.array(pts), radius=0.012, color=(1.0, 0.0, 1.0))
        elif ps.has_point_cloud("hottest"):
            ps.remove_point_cloud("hottest")

    def _register_mesh(self, frame: int):
        """The mesh at ``frame``: its positions updated, or registered again when the polygons without
        area in this frame (:func:`flat_polygons`) are not those of the mesh drawn."""
        V = self._lay.vertices[frame]
        flat = self._flat_frames.get(frame)
        if flat is None:  # once per frame of this layout (playback loops over the same frames)
            flat = self._flat_frames[frame] = flat_polygons(V, *self._polys)
        if self._mesh is not None and self._flat is not None and np.array_equal(flat, self._flat):
            self._mesh.update_vertex_positions(V)
            return
        self._flat = flat
        self._mesh = self.ps.register_surface_mesh("mesh", V, polyscope_faces(*self._polys, flat),
                                                   smooth_shade=True, back_face_policy="identical")
        self.flat_left_out = int(flat.size)

    def _apply_camera(self, lay):
        """The layout's camera, moved so the model is centred in the area right of the panel."""
        cam = lay.camera
        flip = np.diag([1.0, -1.0, -1.0, 1.0])  # open3d camera (y down, z forward) -> OpenGL
        view = flip @ cam.extrinsic
        pts = lay.vertices.reshape(-1, 3)
        target = 0.5 * (pts.min(0) + pts.max(0))
        depth = float((cam.extrinsic[:3, :3] @ target + cam.extrinsic[:3, 3])[2])
        f = cam.intrinsic[1, 1]
        view = view.copy()
        view[0, 3] += 0.5 * PANEL_WIDTH * depth / f
        self.ps.set_view_center_raw(target)
        self.ps.set_camera_view_matrix(view)

    def _screenshot(self, path: Path):
        import imageio.v2 as imageio

        self._update_scene()
        self.ps.frame_tick()
        img = self.ps.screenshot_to_buffer(transparent_bg=False, include_UI=True)
        path = Path(path)
        if path.suffix.lower() != ".png":
            raise ParameterError(f"{path}: screenshots are PNG files (name ending in .png)")
        atomic_write_bytes(path, imageio.imwrite("<bytes>", np.ascontiguousarray(img[..., :3]), format="png"))
        self._shots += 1

    # ----------------------------------------------------------------------------------- the panel
    def _queue(self, method, *args, **kwargs):
        self.pending.append((method, args, kwargs))

    def _panel(self):
        import polyscope.imgui as psim

        st = self.state
        psim.SetNextWindowPos((0.0, 0.0))
        psim.SetNextWindowSize((float(PANEL_WIDTH), float(self.size[1])))
        flags = (psim.ImGuiWindowFlags_NoMove | psim.ImGuiWindowFlags_NoResize
                 | psim.ImGuiWindowFlags_NoCollapse | psim.ImGuiWindowFlags_NoTitleBar)
        psim.Begin("meshlab-motion", True, flags)
        psim.PushItemWidth(-LABEL_WIDTH)  # every field leaves room for its label
        psim.PushTextWrapPos(0.0)          # every text wraps at the panel's edge
        # the last action's line (its error in red) first, where it is always seen: at most
        # STATUS_LINES lines (the whole line in a tooltip and on stdout)
        if st.error:
            text, colour = st.error, (1.0, 0.25, 0.25, 1.0)
        elif self.job is not None:
            text, colour = (f"reconstructing ({self.job.stage}, {self.job.elapsed:.0f} s); the previous "
                            "result stays shown"), None
        elif st.log:
            text, colour = st.log[-1].splitlines()[-1], None
        else:
            text, colour = "meshlab-motion: load a sequence (Load), set the codec (Method), Reconstruct", None
        line = psim.GetTextLineHeight()
        psim.BeginChild("status", (0.0, STATUS_LINES * line + 2), 0, psim.ImGuiWindowFlags_NoScrollbar)
        psim.PushTextWrapPos(0.0)
        if colour is None:
            psim.TextUnformatted(text)
        else:
            psim.TextColored(colour, text)
        psim.PopTextWrapPos()
        psim.EndChild()
        if psim.IsItemHovered() and psim.BeginTooltip():
            psim.PushTextWrapPos(PANEL_WIDTH)
            psim.TextUnformatted(text)
            psim.PopTextWrapPos()
            psim.EndTooltip()
        # the tabs: one row of selectable names (imgui's tab bar puts a close button on them)
        gap = psim.GetStyle().ItemSpacing[0]
        width = (psim.GetContentRegionAvail()[0] - gap * (len(TABS) - 1)) / len(TABS)
        for k, name in enumerate(TABS):
            if k:
                psim.SameLine()
            if psim.Selectable(name, st.tab == name, 0, (width, 0.0)) and st.tab != name:
                st.show_tab(name)
        psim.Separator()
        name = st.tab
        height = psim.GetContentRegionAvail()[1] - self._footer_h
        psim.BeginChild(f"tab {name}", (0.0, max(40.0, height)))
        psim.PushTextWrapPos(0.0)
        getattr(self, f"_tab_{name.lower()}")(psim)
        psim.PopTextWrapPos()
        self._measure(f"tab {name}", psim)
        psim.EndChild()
        y0 = psim.GetCursorPosY()
        psim.Separator()
        self._panel_playback(psim)
        self._footer_h = psim.GetCursorPosY() - y0 + psim.GetStyle().ItemSpacing[1]
        psim.PopTextWrapPos()
        psim.PopItemWidth()
        self._measure("panel", psim)
        psim.End()
        self._overlay(psim)
        self._keys(psim)

    def _measure(self, name, psim):
        """What the current imgui window (the panel or a tab) holds beyond its size, in pixels
        (imgui's scroll range: the content's size, as drawn last frame, past the visible size)."""
        w, h = psim.GetWindowSize()
        self.measured[name] = {"size": (float(w), float(h)), "over_x": float(psim.GetScrollMaxX()),
                               "over_y": float(psim.GetScrollMaxY())}

    def layout_line(self) -> str:
        """Draw every tab in turn and report the measured layout (``layout`` in ``--do``)."""
        st = self.state
        shown = st.tab
        self.measured.clear()
        self.ps.set_frame_tick_limit_fps_mode("block_to_hit_target")  # every tick draws (none skipped)
        for name in TABS:
            st.tab, st.tab_version = name, st.tab_version + 1
            for _ in range(3):  # imgui's content size is the last frame's: let it settle
                self._update_scene()
                self.ps.request_redraw()  # polyscope draws (and runs the panel) only when asked
                self.ps.frame_tick()
        st.tab, st.tab_version = shown, st.tab_version + 1
        self._update_scene()
        self.ps.request_redraw()
        self.ps.frame_tick()
        self.ps.set_frame_tick_limit_fps_mode(FPS_MODE)
        missing = [f"tab {t}" for t in TABS if f"tab {t}" not in self.measured]
        if missing:
            raise GuiError(f"layout: {', '.join(missing)} not drawn (the window drew no frame)")
        return layout_summary(self.size, self.measured)

    def _field_button(self, psim, ident: str, value: str, label: str):
        """A text field and a button on one line, the field as wide as the line leaves:
        ``(text, pressed)``."""
        style = psim.GetStyle()
        button = psim.CalcTextSize(label)[0] + 2 * style.FramePadding[0]
        psim.SetNextItemWidth(max(60.0, psim.GetContentRegionAvail()[0] - button - style.ItemSpacing[0]))
        _, text = psim.InputText(f"##{ident}", value)
        psim.SameLine()
        return text, psim.Button(label)

    def _tab_load(self, psim):
        st = self.state
        psim.TextUnformatted("input: a folder of frames, a glob or a one-file sequence")
        if self._browse_available():
            self.f_path, pressed = self._field_button(psim, "input", self.f_path, "Browse")
            if pressed:
                self._start_browse()
        else:
            psim.SetNextItemWidth(-1.0)
            _, self.f_path = psim.InputText("##input", self.f_path)
        _, self.f_frames = psim.InputText("frames (N or a:b:c)", self.f_frames)
        _, self.f_cap = psim.InputText("vertex cap", self.f_cap)
        if psim.Button("Load"):
            self._queue("load", self.f_path, frames=self.f_frames or None, max_vertices=self.f_cap or None)
        if st.load_error:
            psim.TextColored((1.0, 0.25, 0.25, 1.0), st.load_error)
        if st.loaded:
            psim.TextUnformatted(("still shown: " if st.load_error else "") + st.loaded)
        psim.Separator()
        psim.TextUnformatted("a reconstruction made before (.mmc file or folder of frames)")
        self.f_recon, pressed = self._field_button(psim, "recon", self.f_recon, "Read")
        if pressed:
            self._queue("load_reconstruction", self.f_recon)
        self._poll_browse()

    def _tab_method(self, psim):
        st = self.state
        s = st.settings
        r = ranges(st.n_frames or None, None if st.anim is None else st.anim.n_vertices)
        changes = {}
        ch, v = psim.Combo("codec", CODEC_ORDER.index(s.codec), list(CODEC_LABELS))
        if ch:
            changes["codec"] = CODEC_ORDER[v]
        if s.codec == "quality":
            ch, v = psim.SliderFloat("quality", s.quality, 0.0, 40.0, "%.1f")
            if ch:
                changes["quality"] = round(v, 2)
        elif s.codec == "target-kg":
            ch, v = psim.InputFloat("target KG %", s.target_kg, 0.05, 0.5, "%.3f")
            if ch:
                changes["target_kg"] = max(1e-4, v)
        elif s.codec == "target-bpvf":
            ch, v = psim.InputFloat("target bpvf", s.target_bpvf, 0.5, 2.0, "%.2f")
            if ch:
                changes["target_bpvf"] = max(0.01, v)
        else:
            ch, v = psim.SliderFloat("factor %", s.factor, 0.0, 99.0, "%.1f")
            if ch:
                changes["factor"] = round(v, 1)
        auto = s.file and s.auto
        if s.file:
            psim.BeginDisabled(s.codec == "target-bpvf")
            ch, v = psim.Checkbox("S and pieces chosen by a pilot", auto)
            psim.EndDisabled()
            if ch:
                if v:
                    changes.update(clusters=None, segments=None, max_segment_vertices=None, choose=None)
                else:
                    changes["choose"] = "fixed"
            if auto:
                psim.TextUnformatted("compress -o's automatic choice: measured at Reconstruct (Rate tab)")
            elif s.codec == "target-bpvf":
                psim.TextUnformatted("a bpvf target keeps S, K and pieces fixed (as compress -o)")
        psim.BeginDisabled(auto)
        ch, v = psim.SliderInt("S clusters", s.knob("clusters"), *r["clusters"])
        if ch:
            changes["clusters"] = v
        ch, v = psim.SliderInt("K segments", s.knob("segments"), *r["segments"])
        if ch:
            changes["segments"] = v
        ch, v = psim.InputInt("max piece size", s.knob("max_segment_vertices"), 50, 500)
        if ch:
            changes["max_segment_vertices"] = int(np.clip(v, *r["max_segment_vertices"]))
        psim.EndDisabled()
        ch, v = psim.SliderFloat("alpha", s.alpha, 0.0, 1.0, "%.2f")
        if ch:
            changes["alpha"] = round(v, 3)
        ch, v = psim.InputInt("seed", s.seed)
        if ch:
            changes["seed"] = max(0, v)
        ch, v = psim.Combo("temporal", TEMPORAL.index(s.temporal), list(TEMPORAL))
        if ch:
            changes["temporal"] = TEMPORAL[v]
        if changes:
            st.do("set", **changes)
        running = self.job is not None
        psim.BeginDisabled(running or st.anim is None)
        if psim.Button("Reconstruct (Enter)"):
            self._queue("reconstruct")
        psim.EndDisabled()
        psim.SameLine()
        if running:
            if psim.Button("Cancel (Esc)"):
                self._queue("cancel")
            psim.ProgressBar(self.job.fraction, (-1.0, 0.0), f"{self.job.stage}  {self.job.elapsed:.1f} s")
        elif psim.Button("Defaults (compress -o)"):
            st.do("defaults")

    def _tab_results(self, psim):
        st = self.state
        res = st.current
        if res is None:
            psim.TextUnformatted("no reconstruction yet: set the codec (Method) and press Reconstruct")
            return
        psim.TextUnformatted(res.line(st.source))
        for r in st.results[::-1]:
            if psim.Selectable(r.short(), r is res):
                self._queue("choose", r.number)
            if psim.IsItemHovered():
                psim.SetTooltip(r.describe())
        self._kg_plot(psim, res)

    def _kg_plot(self, psim, res):
        from .. import colormap
        from ..plots import cluster_spans

        psplot = self.psplot
        st = self.state
        kg = res.per_frame_kg
        x = np.arange(1, kg.size + 1, dtype=np.float64)
        top = float(max(kg.max(), 1e-9)) * 1.1
        spans = cluster_spans(res.analysis.frame_labels)
        line = psim.GetTextLineHeightWithSpacing()
        height = max(110.0, psim.GetContentRegionAvail()[1] - 2 * line - 8)
        if psplot.BeginPlot("per-frame KG error, temporal clusters shaded", (-1.0, height),
                            psplot.ImPlotFlags_NoLegend):
            psplot.SetupAxes("frame", "KG %")
            psplot.SetupAxesLimits(0.5, kg.size + 0.5, 0.0, top, psplot.ImPlotCond_Always)
            for a, b, lab in spans:
                xs = np.array([a + 0.5, b + 0.5], dtype=np.float64)
                psplot.SetNextFillStyle(_rgba(colormap.categorical(lab), 0.35))
                psplot.PlotShaded(f"cluster {lab}##{a}", xs, np.array([top, top]), 0.0, 0)
            psplot.SetNextLineStyle((0.0, 0.0, 0.0, 1.0), 1.5)
            psplot.PlotLine("KG", x, kg)
            psplot.SetNextLineStyle((0.85, 0.0, 0.0, 1.0), 1.0)
            psplot.PlotInfLines("frame", np.array([st.frame + 1.0]))
            if psplot.IsPlotHovered() and psim.IsMouseClicked(0):
                fx = psplot.GetPlotMousePos()[0]
                self._queue("goto", int(np.clip(round(fx), 1, kg.size)))
            psplot.EndPlot()
        words = [(f"{lab}: {a + 1}-{b}" if b > a + 1 else f"{lab}: {a + 1}", lab) for a, b, lab in spans[:12]]
        if len(spans) > 12:
            words.append((f"... ({len(spans)} runs)", None))
        self._flow(psim, [("clusters:", None), *words])

    def _flow(self, psim, words):
        """Words on lines, wrapped at the panel's edge (each in its cluster's colour)."""
        spacing = psim.GetStyle().ItemSpacing[0]
        room = psim.GetContentRegionAvail()[0]
        used = 0.0
        for k, (text, lab) in enumerate(words):
            w = psim.CalcTextSize(text)[0]
            if k and used + spacing + w <= room:
                psim.SameLine()
                used += spacing + w
            else:
                used = w
            if lab is None:
                psim.TextUnformatted(text)
            else:
                from .. import colormap

                psim.TextColored(_rgba(colormap.categorical(lab)), text)

    def _tab_rate(self, psim):
        """The rate-error plot: every file in the results list, and the automatic choice's candidates of
        the shown one (``GuiState.candidates``) beside the chosen one."""
        st = self.state
        files = [r for r in st.results if r.bpvf is not None]
        if not files:
            psim.TextUnformatted("no file yet: Reconstruct with a file's rate (Method: codec) to see its "
                                 "rate and error, and the candidates of the automatic choice")
            return
        res = st.current
        got = st.candidates(res) if res is not None else None
        pts = [p for p in (got or {}).get("points", []) if p["file_bpvf"] is not None]
        xs = [r.bpvf for r in files] + [p["file_bpvf"] for p in pts]
        ys = [r.kg_error for r in files] + [p["kg"] for p in pts]
        x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
        dx, dy = max(x1 - x0, 0.05 * x1, 1e-3), max(y1 - y0, 0.05 * y1, 1e-4)
        texts = self._rate_texts(got, res)
        wrap = psim.GetContentRegionAvail()[0]
        below = sum(psim.CalcTextSize(t, False, wrap)[1] + psim.GetStyle().ItemSpacing[1] for t, _ in texts)
        height = max(120.0, psim.GetContentRegionAvail()[1] - below - psim.GetStyle().ItemSpacing[1])
        psplot = self.psplot
        if psplot.BeginPlot("rate and error of the files; candidates", (-1.0, height)):
            psplot.SetupAxes("bpvf", "KG %")
            psplot.SetupAxesLimits(max(0.0, x0 - 0.25 * dx), x1 + 0.25 * dx, max(0.0, y0 - 0.3 * dy),
                                   y1 + 0.3 * dy, psplot.ImPlotCond_Always)
            others = [r for r in files if r is not res]
            if others:
                grey = (0.55, 0.55, 0.55, 1.0)
                psplot.SetNextLineStyle(grey)
                psplot.SetNextMarkerStyle(psplot.ImPlotMarker_Circle, 4.0, grey, 1.0, grey)
                psplot.PlotScatter("other files", np.array([r.bpvf for r in others]),
                                   np.array([r.kg_error for r in others]))
            for k, p in enumerate(pts):
                colour = (0.10, 0.45, 0.90, 1.0) if p["chosen"] else (0.95, 0.55, 0.10, 1.0)
                label = "chosen candidate" if p["chosen"] else "other candidates"
                psplot.SetNextLineStyle(colour)  # the legend's swatch
                psplot.SetNextMarkerStyle(psplot.ImPlotMarker_Diamond, 6.0, colour, 1.0, colour)
                psplot.PlotScatter(label, np.array([p["file_bpvf"]]), np.array([p["kg"]]))
                short = f"S{p['clusters']} p{p['max_segment_vertices']}"
                psplot.PlotText(short, p["file_bpvf"], p["kg"], (0.0, -14.0 if k % 2 == 0 else 14.0))
            if res is not None and res.bpvf is not None:
                psplot.SetNextLineStyle((0.0, 0.0, 0.0, 1.0))
                psplot.SetNextMarkerStyle(psplot.ImPlotMarker_Square, 4.0, (0.0, 0.0, 0.0, 0.0), 1.5,
                                          (0.0, 0.0, 0.0, 1.0))
                psplot.PlotScatter("shown file", np.array([res.bpvf]), np.array([res.kg_error]))
            psplot.EndPlot()
        for text, tip in texts:
            psim.TextUnformatted(text)
            if tip and psim.IsItemHovered() and psim.BeginTooltip():
                psim.PushTextWrapPos(PANEL_WIDTH)
                psim.TextUnformatted(tip)
                psim.PopTextWrapPos()
                psim.EndTooltip()

    def _rate_texts(self, got, res) -> list[tuple[str, str | None]]:
        """The lines under the rate-error plot: ``(text, tooltip)``."""
        st = self.state
        if res is None:
            return []
        if got is None:
            return [(st.candidates_text(), None)]
        lines = st.candidates_text().splitlines()
        out = [(f"method parameters: {got['chosen']} (hover: why)", got["reason"])]
        if any(p["file_bpvf"] is not None for p in got["points"]):
            out.append(("candidates at the pilot's estimate, scaled so the chosen one sits on the file:",
                        None))
        out += [(ln, None) for ln in lines[1:]]
        return out

    def _panel_playback(self, psim):
        st = self.state
        if st.anim is None:
            psim.TextUnformatted("playback, field and view: after Load")
            return
        if psim.Button("Pause" if st.playing else "Play "):
            st.do("play")
        psim.SameLine()
        if psim.Button("<"):
            st.do("step", -1)
        psim.SameLine()
        if psim.Button(">"):
            st.do("step", 1)
        psim.SameLine()
        psim.SetNextItemWidth(max(60.0, psim.GetContentRegionAvail()[0] - psim.CalcTextSize("frame")[0] - 8))
        ch, v = psim.SliderInt("frame", st.frame + 1, 1, st.n_frames)
        if ch:
            st.do("goto", v)
        psim.TextUnformatted(st.frame_line())
        for which in SHOWS:
            if psim.RadioButton(which, st.show == which) and which != st.show:
                st.do("set_show", which)
            if which != SHOWS[-1]:
                psim.SameLine()
        psim.SetNextItemWidth(120.0)
        ch, v = psim.Combo("field", FIELD_NAMES.index(st.field), list(FIELD_NAMES))
        if ch:
            st.do("set_field", FIELD_NAMES[v])
        psim.SameLine()
        cams = ("auto", "fixed", "follow")
        psim.SetNextItemWidth(90.0)
        ch, v = psim.Combo("camera", cams.index(st.camera), list(cams))
        if ch:
            st.do("set_camera", cams[v])
        psim.SetNextItemWidth(120.0)
        ch, v = psim.SliderFloat("fps", st.fps, 0.25, 60.0, "%.2f")
        if ch:
            st.do("set_fps", v)
        psim.SameLine()
        psim.SetNextItemWidth(90.0)
        ch, txt = psim.InputText("view", self.f_view, psim.ImGuiInputTextFlags_EnterReturnsTrue)
        self.f_view = txt
        if ch:
            st.do("set_view", txt)
        if psim.Button("Reset camera"):
            self._layout_key = None
            st.version += 1
        psim.SameLine()
        psim.BeginDisabled(st.current is None)
        if psim.Button("Hottest vertex (H)"):
            st.do("hottest")
        psim.EndDisabled()

    def _overlay(self, psim):
        """Over the 3-D view: a title line, a label over each copy, and the one colour legend."""
        st = self.state
        if st.anim is None or self._lay is None:
            return
        dl = psim.GetForegroundDrawList()
        black, grey = _u32((0, 0, 0)), _u32((0.3, 0.3, 0.3))
        x0 = float(PANEL_WIDTH)
        width, height = self.size[0] - PANEL_WIDTH, self.size[1]
        res = st.current
        mode = self._lay.mode
        title = st.frame_line() + f"   field: {st.field}" * (res is not None) + f"   camera: {mode}"
        dl.AddText((x0 + 10, 8), black, title)
        over = max(0.0, 10 + psim.CalcTextSize(title)[0] - width)
        self.measured["view text"] = {"size": (float(width), float(height)), "over_x": over, "over_y": 0.0}
        # labels over the copies, projected with the current (orbited, zoomed) view
        lay = self._lay
        names = {"both": ("original", "reconstruction"), "original": ("original",),
                 "reconstructed": ("reconstruction",)}[st.show if res is not None else "original"]
        centers = [lay.to_view(st.anim.frames[st.frame].mean(0), st.frame, 0)]
        if len(names) == 2:
            centers.append(lay.to_view(res.frames_hat[st.frame].mean(0), st.frame, 1))
        tops = [lay.to_view(st.anim.frames[st.frame], st.frame, k) for k in range(len(names))]
        view = np.asarray(self.ps.get_camera_view_matrix())
        f = 0.5 * height / np.tan(np.radians(30.0) / 2)
        for name, c, pts in zip(names, centers, tops, strict=True):
            pc = view[:3, :3] @ c + view[:3, 3]
            pp = pts @ view[:3, :3].T + view[:3, 3]
            if pc[2] >= 0 or (pp[:, 2] >= 0).any():
                continue
            u = self.size[0] / 2 + f * pc[0] / -pc[2]
            v_top = height / 2 - f * (pp[:, 1] / -pp[:, 2]).max()
            tw = psim.CalcTextSize(name)[0]
            dl.AddText((float(u - tw / 2), float(max(28.0, v_top - 22))), grey, name)
        if res is None:
            return
        scale = res.scales[st.field]
        bar_w = 0.6 * width
        bx, by, bh = x0 + (width - bar_w) / 2, height - 58.0, 14.0
        if scale.kind == "categorical":
            from .. import colormap

            ids = np.arange(int(scale.lo), int(scale.hi) + 1)
            n = ids.size
            for k, i in enumerate(ids):
                c = _u32(colormap.categorical(i))
                dl.AddRectFilled((bx + bar_w * k / n, by), (bx + bar_w * (k + 1) / n, by + bh), c)
            ticks = ids if n <= 12 else ids[np.linspace(0, n - 1, 7).round().astype(int)]
            pos = [(t - ids[0] + 0.5) / n for t in ticks]
            texts = [str(int(t)) for t in ticks]
        else:
            n = 64
            t = np.linspace(scale.lo, scale.hi, n + 1)
            cols = scale.colors(t)
            for k in range(n):
                a, b = _u32(cols[k]), _u32(cols[k + 1])
                left, right = bx + bar_w * k / n, bx + bar_w * (k + 1) / n + 0.5
                dl.AddRectFilledMultiColor((left, by), (right, by + bh), a, b, b, a)
            pos = np.linspace(0.0, 1.0, 5)
            texts = [f"{scale.lo + p * (scale.hi - scale.lo):.3g}" for p in pos]
        dl.AddRect((bx - 1, by - 1), (bx + bar_w + 1, by + bh + 1), black)
        for p, text in zip(pos, texts, strict=True):
            x = bx + bar_w * float(p)
            dl.AddLine((x, by + bh), (x, by + bh + 4), black)
            tw = psim.CalcTextSize(text)[0]
            dl.AddText((float(x - tw / 2), by + bh + 5), black, text)
        unit = {"error": " (distance |A - A^|)", "curvature": " (kappa)", "torsion": " (tau)",
                "segment": " (spatial segment id)", "cluster": " (temporal cluster id)"}.get(scale.name, "")
        if scale.kind == "categorical":
            label = f"{scale.name}{unit}: ids {int(scale.lo)} .. {int(scale.hi)}"
        else:
            label = f"{scale.name}{unit}: clipped to {scale.lo:.3g} .. {scale.hi:.3g}"
        tw = psim.CalcTextSize(label)[0]
        dl.AddText((float(x0 + width / 2 - tw / 2), by + bh + 22), black, label)
        self.measured["view text"]["over_x"] = max(self.measured["view text"]["over_x"], tw - width)

    def _tab_save(self, psim):
        st = self.state
        psim.BeginDisabled(st.current is None)
        self.f_frames_out, pressed = self._field_button(psim, "frames_out", self.f_frames_out, "Save frames")
        if pressed:
            self._queue("save_frames", self.f_frames_out, overwrite=self.overwrite)
        self.f_mmc, pressed = self._field_button(psim, "mmc", self.f_mmc, "Save .mmc")
        if pressed:
            self._queue("save_mmc", self.f_mmc, overwrite=self.overwrite)
        self.f_annot, pressed = self._field_button(psim, "annot", self.f_annot, "Save MeshLab export")
        if pressed:
            self._queue("save_annotated", self.f_annot, overwrite=self.overwrite)
        psim.EndDisabled()
        self.f_shot, pressed = self._field_button(psim, "shot", self.f_shot, "Screenshot (S)")
        if pressed:
            self._queue("screenshot", self.f_shot, overwrite=self.overwrite)
        _, self.overwrite = psim.Checkbox("overwrite", self.overwrite)
        cmd = st.command_line()
        psim.TextUnformatted(cmd)
        if psim.Button("Copy command (C)"):
            psim.SetClipboardText(cmd)
            self._queue("command_line")

    def _tab_keys(self, psim):
        for label, _, _, text in KEYS:
            psim.TextUnformatted(f"{label:<13} {text}")

    def _keys(self, psim):
        io = psim.GetIO()
        if io.WantCaptureKeyboard or io.WantTextInput:
            return
        st = self.state

        def pressed(name, repeat=False):
            return psim.IsKeyPressed(getattr(psim, f"ImGuiKey_{name}"), repeat)

        if pressed("Space"):
            st.do("play")
        if pressed("RightArrow", True):
            st.do("step", 1)
        if pressed("LeftArrow", True):
            st.do("step", -1)
        if pressed("Equal") or pressed("KeypadAdd"):
            st.do("set_fps", min(st.fps * 1.5, 240.0))
        if pressed("Minus") or pressed("KeypadSubtract"):
            st.do("set_fps", max(st.fps / 1.5, 0.25))
        if pressed("F") and st.current is not None:
            st.do("set_field", FIELD_NAMES[(FIELD_NAMES.index(st.field) + 1) % len(FIELD_NAMES)])
        for key, which in (("O", "original"), ("R", "reconstructed"), ("B", "both")):
            if pressed(key):
                st.do("set_show", which)
        if pressed("Enter") and self.job is None:
            self._queue("reconstruct")
        if pressed("Escape") and self.job is not None:
            self._queue("cancel")
        if pressed("H"):
            st.do("hottest")
        if pressed("S"):
            self._queue("screenshot", self._next_shot_name())
        if pressed("C"):
            self._queue("copy")
        if pressed("Q"):
            self._queue("quit")

    def _next_shot_name(self) -> str:
        st = self.state
        return str(free_name(f"meshlab-motion-gui-{st.frame + 1:04d}-{st.field}.png"))  # never replaces one

    # ------------------------------------------------------------------------------- file dialog
    @staticmethod
    def _browse_available() -> bool:
        import importlib.util

        return importlib.util.find_spec("tkinter") is not None

    def _start_browse(self):
        import subprocess

        if self._browse is not None:
            return
        code = ("import tkinter, tkinter.filedialog as fd; r = tkinter.Tk(); r.withdraw(); "
                "print(fd.askdirectory(title='meshlab-motion: folder of frames') or '')")
        self._browse = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                                        stderr=subprocess.DEVNULL, text=True)

    def _poll_browse(self):
        if self._browse is None or self._browse.poll() is None:
            return
        path = (self._browse.stdout.read() or "").strip()
        self._browse = None
        if path:
            self.f_path = path


def run_gui(state: GuiState, *, steps=None, size=(1440, 820), out=sys.stdout, err=sys.stderr,
            timeout: float = 600.0) -> int:
    """Open the window on ``state`` and run it (``steps``: a parsed ``--do`` script)."""
    backend = choose_backend(steps is not None)
    win = Window(state, size=size, backend=backend, out=out, err=err)
    win.open()
    return win.run(steps, timeout=timeout)
