"""Which GUI toolkit can carry ``meshlab-motion gui`` here? Reliability and speed, measured.

Each trial is a fresh process (under a fresh Xvfb, or with no X at all for EGL) that opens a window
with a 3-D view and a control panel, loads a sequence (horse-gallop by default), plays 30 frames
(new vertex positions and colours each frame, the panel updated), saves a screenshot and closes.
A trial fails when the process crashes, hangs past the timeout, or its screenshot shows no mesh.

Candidates:

``open3d-tick``      open3d.visualization.gui (Filament) window, SceneWidget + panel, frames advanced
                     from ``Window.set_on_tick_event``
``open3d-post``      the same, frames posted from a thread with ``Application.post_to_main_thread``
                     (no tick handler)
``open3d-offscreen`` ``open3d.visualization.rendering.OffscreenRenderer`` (no window, no panel: the
                     headless path only)
``polyscope-xvfb``   polyscope's GLFW backend on Xvfb, imgui panel, ``frame_tick`` per frame
``polyscope-egl``    polyscope's EGL backend (no X server at all), same panel

    python benchmarks/gui_toolkits.py ../shared/data/horse-gallop --runs 20 \
        --json benchmarks/results/gui_toolkits.json

The per-trial figures are printed as they come; the JSON holds every trial.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CANDIDATES = ("open3d-tick", "open3d-post", "open3d-offscreen", "polyscope-xvfb", "polyscope-egl")
FRAMES = 30
SIZE = (1024, 600)


# ------------------------------------------------------------------------------------------- trials
def _load(source):
    from meshlab_motion import exchange

    anim = exchange.load_sequence(source)
    import numpy as np

    mean = anim.frames.mean(axis=1, keepdims=True)
    values = np.linalg.norm(anim.frames - mean, axis=-1)
    from meshlab_motion.fields import field_scale

    scale = field_scale("distance", values)
    return anim, scale.colors(values)


def _open3d_window(source, shot, mode):
    import threading

    import numpy as np
    import open3d as o3d
    import open3d.visualization.gui as gui
    import open3d.visualization.rendering as rendering

    t0 = time.monotonic()
    anim, colors = _load(source)
    app = gui.Application.instance
    app.initialize()
    w = app.create_window("meshlab-motion trial", *SIZE)
    scene = gui.SceneWidget()
    scene.scene = rendering.Open3DScene(w.renderer)
    scene.scene.set_background([1, 1, 1, 1])
    panel = gui.Vert(4, gui.Margins(8, 8, 8, 8))
    label = gui.Label("frame 0")
    slider = gui.Slider(gui.Slider.INT)
    slider.set_limits(0, anim.n_frames - 1)
    for widget in (label, gui.Button("Reconstruct"), slider):
        panel.add_child(widget)
    w.add_child(scene)
    w.add_child(panel)

    def on_layout(_ctx):
        r = w.content_rect
        panel.frame = gui.Rect(r.x, r.y, 260, r.height)
        scene.frame = gui.Rect(r.x + 260, r.y, r.width - 260, r.height)

    w.set_on_layout(on_layout)
    mat = rendering.MaterialRecord()
    mat.shader = "defaultLit"
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(anim.frames[0]),
                                     o3d.utility.Vector3iVector(anim.faces.astype(np.int32)))
    mesh.compute_vertex_normals()
    scene.scene.add_geometry("m", mesh, mat)
    bb = scene.scene.bounding_box
    scene.setup_camera(30, bb, bb.get_center())
    state = {"i": 0, "first": None, "done": False}

    def step():
        i = state["i"] % anim.n_frames
        mesh.vertices = o3d.utility.Vector3dVector(anim.frames[i])
        mesh.vertex_colors = o3d.utility.Vector3dVector(colors[i])
        mesh.compute_vertex_normals()
        scene.scene.remove_geometry("m")
        scene.scene.add_geometry("m", mesh, mat)
        label.text = f"frame {i + 1}"
        slider.int_value = i
        state["i"] += 1
        if state["first"] is None:
            state["first"] = time.monotonic()

    def finish():
        def got(img):
            import imageio.v2 as imageio

            imageio.imwrite(shot, np.asarray(img)[..., :3])
            app.post_to_main_thread(w, w.close)

        scene.scene.scene.render_to_image(got)

    if mode == "tick":
        def on_tick():
            if state["done"]:
                return False
            step()
            if state["i"] >= FRAMES:
                state["done"] = True
                finish()
            return True

        w.set_on_tick_event(on_tick)
    else:
        def worker():
            for _ in range(FRAMES):
                ev = threading.Event()

                def one(ev=ev):
                    step()
                    ev.set()

                app.post_to_main_thread(w, one)
                if not ev.wait(60):
                    return
            app.post_to_main_thread(w, finish)

        threading.Thread(target=worker, daemon=True).start()
    app.run()
    return t0, state["first"], state["i"]


def _open3d_offscreen(source, shot):
    import numpy as np
    import open3d as o3d
    import open3d.visualization.rendering as rendering

    t0 = time.monotonic()
    anim, colors = _load(source)
    r = rendering.OffscreenRenderer(*SIZE)
    r.scene.set_background([1, 1, 1, 1])
    mat = rendering.MaterialRecord()
    mat.shader = "defaultLit"
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(anim.frames[0]),
                                     o3d.utility.Vector3iVector(anim.faces.astype(np.int32)))
    first = None
    img = None
    for i in range(FRAMES):
        k = i % anim.n_frames
        mesh.vertices = o3d.utility.Vector3dVector(anim.frames[k])
        mesh.vertex_colors = o3d.utility.Vector3dVector(colors[k])
        mesh.compute_vertex_normals()
        if r.scene.has_geometry("m"):
            r.scene.remove_geometry("m")
        r.scene.add_geometry("m", mesh, mat)
        if i == 0:
            bb = r.scene.bounding_box
            c = bb.get_center()
            r.setup_camera(30.0, c, c + np.array([0.0, 0.0, 3.0 * bb.get_max_extent()]), [0.0, 1.0, 0.0])
        img = np.asarray(r.render_to_image())
        first = first or time.monotonic()
    import imageio.v2 as imageio

    imageio.imwrite(shot, img[..., :3])
    return t0, first, FRAMES


def _polyscope(source, shot, backend):
    import numpy as np
    import polyscope as ps
    import polyscope.imgui as psim

    t0 = time.monotonic()
    anim, colors = _load(source)
    ps.set_program_name("meshlab-motion trial")
    ps.set_use_prefs_file(False)
    ps.set_allow_headless_backends(True)
    ps.set_window_size(*SIZE)
    ps.init("openGL3_egl" if backend == "egl" else "openGL3_glfw")
    ps.set_ground_plane_mode("none")
    m = ps.register_surface_mesh("mesh", anim.frames[0], anim.faces)
    state = {"i": 0}
    curve = np.sin(np.arange(anim.n_frames) / 5.0).astype(np.float32)

    def panel():
        psim.TextUnformatted(f"frame {state['i'] + 1}")
        psim.Button("Reconstruct")
        psim.SliderInt("frame", state["i"], 0, anim.n_frames - 1)
        psim.PlotLines("KG", curve, graph_size=(220, 60))

    ps.set_user_callback(panel)
    first = None
    for i in range(FRAMES):
        k = i % anim.n_frames
        state["i"] = k
        m.update_vertex_positions(anim.frames[k])
        m.add_color_quantity("c", colors[k], enabled=True)
        ps.frame_tick()
        first = first or time.monotonic()
    img = ps.screenshot_to_buffer(transparent_bg=False, include_UI=True)
    import imageio.v2 as imageio

    imageio.imwrite(shot, img[..., :3])
    ps.shutdown()
    return t0, first, FRAMES


def trial(candidate: str, source: str, shot: str) -> int:
    """Run one trial in this process; print one JSON line with its timings."""
    if candidate.startswith("open3d-") and candidate != "open3d-offscreen":
        t0, first, n = _open3d_window(source, shot, candidate.split("-")[1])
    elif candidate == "open3d-offscreen":
        t0, first, n = _open3d_offscreen(source, shot)
    else:
        t0, first, n = _polyscope(source, shot, candidate.split("-")[1])
    t1 = time.monotonic()
    print(json.dumps({"frames": n, "startup_s": round(first - t0, 3) if first else None,
                      "total_s": round(t1 - t0, 3)}), flush=True)
    return 0


# --------------------------------------------------------------------------------------------- study
def blank(path: Path) -> bool:
    """True when the screenshot is missing or shows nothing but the background."""
    if not path.is_file():
        return True
    import imageio.v2 as imageio
    import numpy as np

    img = imageio.imread(path)[..., :3].astype(np.int16)
    bg = np.median(img.reshape(-1, 3), axis=0)
    return float((np.abs(img - bg).sum(-1) > 30).mean()) < 0.01


def run_one(candidate: str, source: str, shot: Path, timeout: float) -> dict:
    sys.path.insert(0, str(ROOT))
    from meshlab_motion.vis.render import _Xvfb

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("XDG_RUNTIME_DIR", "/tmp")
    xvfb = None
    if candidate in ("open3d-tick", "open3d-post", "polyscope-xvfb"):
        xvfb = _Xvfb(*SIZE, terminate=False)
        env["DISPLAY"] = xvfb.display
    t = time.monotonic()
    row = {"candidate": candidate}
    try:
        p = subprocess.run([sys.executable, __file__, "--trial", candidate, source, "--shot", str(shot)],
                           capture_output=True, text=True, timeout=timeout, env=env)
        row["status"] = p.returncode
        row["stderr_tail"] = [ln for ln in p.stderr.splitlines() if ln.strip()][-3:]
        for ln in p.stdout.splitlines():
            if ln.startswith("{"):
                row.update(json.loads(ln))
    except subprocess.TimeoutExpired:
        row["status"] = "timeout"
    finally:
        if xvfb is not None:
            xvfb.stop()
    row["wall_s"] = round(time.monotonic() - t, 3)
    row["blank"] = blank(shot)
    row["ok"] = row["status"] == 0 and not row["blank"] and row.get("frames") == FRAMES
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--candidates", default=",".join(CANDIDATES))
    ap.add_argument("--timeout", type=float, default=240.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--shots", default="/tmp/gui-toolkits")
    ap.add_argument("--trial", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--shot", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.trial:
        return trial(args.trial, args.source, args.shot)
    import numpy as np

    shots = Path(args.shots)
    shots.mkdir(parents=True, exist_ok=True)
    rows = []
    for cand in args.candidates.split(","):
        for k in range(args.runs):
            shot = shots / f"{cand}-{k + 1:02d}.png"
            shot.unlink(missing_ok=True)
            row = run_one(cand, args.source, shot, args.timeout)
            row["run"] = k + 1
            rows.append(row)
            print(json.dumps(row), flush=True)
        mine = [r for r in rows if r["candidate"] == cand]
        ok = [r for r in mine if r["ok"]]
        wall = np.array([r["wall_s"] for r in ok]) if ok else np.array([np.nan])
        print(f"== {cand}: {len(ok)}/{len(mine)} ok; wall median {np.median(wall):.1f} s "
              f"(range {np.min(wall):.1f}-{np.max(wall):.1f})", flush=True)
    if args.json:
        payload = {"frames": FRAMES, "size": SIZE, "trials": rows}
        Path(args.json).write_text(json.dumps(payload, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
