"""The real gui window (polyscope) under Xvfb and on EGL: reconstruct, play, screenshot, save, errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "creature"
PANEL = 430  # gui.window.PANEL_WIDTH

needs_polyscope = pytest.mark.skipif(
    __import__("importlib").util.find_spec("polyscope") is None,
    reason="polyscope not installed (pip install 'meshlab-motion[gui]')")
needs_xvfb = pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed")


def no_display_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.setdefault("XDG_RUNTIME_DIR", "/tmp")
    # the child runs in tmp_path: import this checkout's package, not whichever one is installed
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def run(args, *, display: str | None, cwd, timeout=300) -> subprocess.CompletedProcess:
    env = no_display_env()
    if display:
        env["DISPLAY"] = display
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "gui", *map(str, args)], capture_output=True,
                       text=True, timeout=timeout, env=env, cwd=cwd)
    if "could not open the window" in r.stderr:
        pytest.skip(f"no OpenGL window here: {r.stderr.strip().splitlines()[-1]}")
    return r


def run_script(script: str, *, cwd, timeout=300) -> subprocess.CompletedProcess:
    """``python -c script SAMPLE`` without a display (EGL); skipped where no OpenGL context opens."""
    r = subprocess.run([sys.executable, "-c", script, str(SAMPLE)], capture_output=True, text=True,
                       timeout=timeout, env=no_display_env(), cwd=cwd)
    if "could not open the window" in r.stderr:
        pytest.skip("no OpenGL context on EGL here")
    return r


@pytest.fixture
def xvfb():
    from meshlab_motion.vis.render import _Xvfb

    x = _Xvfb(1440, 900, terminate=False)
    try:
        yield x.display
    finally:
        x.stop()


def check_screenshot(path: Path, size=(1100, 700)):
    """The panel is drawn on the left, a coloured mesh and a legend on the right."""
    import imageio.v2 as imageio

    img = imageio.imread(path)[..., :3].astype(np.int32)
    assert img.shape == (size[1], size[0], 3)
    panel = img[:, :PANEL - 10]
    dark = (panel.max(axis=-1) < 110).mean()
    assert dark > 0.4, f"panel not drawn ({dark:.2f} dark)"
    view = img[40:-90, PANEL + 5:]
    drawn = (np.abs(view - 255).sum(-1) > 40)
    assert drawn.mean() > 0.03, f"no mesh in the 3-D view ({drawn.mean():.3f} of pixels)"
    spread = view[drawn].max(-1) - view[drawn].min(-1)
    assert (spread > 80).mean() > 0.2  # coloured by the field, not plain grey
    legend = img[-70:-40, PANEL + 5:]
    colourful = (legend.max(-1) - legend.min(-1)) > 80
    assert colourful.any(axis=0).sum() > 0.3 * legend.shape[1], "no colour legend under the view"
    return img


def test_gui_help_lists_keys_and_actions():
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "gui", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0
    for word in ("space", "play / pause", "Enter", "screenshot", "save-frames", "save-mmc", "--camera",
                 "--view", "try ACTION"):
        assert word in r.stdout


def test_gui_without_display_fails_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "gui", str(SAMPLE)], capture_output=True,
                       text=True, timeout=120, env=no_display_env(), cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "--do" in lines[0]


@needs_polyscope
def test_a_script_error_exits_2_with_the_panels_line(tmp_path):
    r = run([SAMPLE, "--size", "1100x700", "--do", "frame 3; frame 99; quit"], display=None, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "meshlab-motion: error: frame must be in 1..50, got 99"
    assert "frame 3/50 (0003.obj)" in r.stdout
    r = run(["/nonexistent/frames", "--do", "quit"], display=None, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip() == "meshlab-motion: error: /nonexistent/frames: no such folder or file"


SCRIPT = ("set clusters=3 segments=8 factor=90; reconstruct; play 4; frame 20; field error; hottest; "
          "screenshot shot.png; save-frames OUT; save-mmc out.mmc; command; quit")


def _check_session(r, tmp_path):
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"loaded {SAMPLE}: 50 frames")
    kg = next(ln for ln in lines if ln.startswith("factor 90%: KG error "))
    ref = subprocess.run([sys.executable, "-m", "meshlab_motion", "compress", str(SAMPLE), "--clusters", "3",
                          "--segments", "8", "--factor", "90"], capture_output=True, text=True, timeout=300)
    assert kg in ref.stdout.splitlines()
    assert any(ln.startswith("played 4 frames; frame 5/50") for ln in lines)
    assert "saved screenshot shot.png" in lines
    assert len(list((tmp_path / "OUT").glob("*.obj"))) == 50 and (tmp_path / "out.mmc").stat().st_size > 0
    assert lines[-1].startswith("meshlab-motion compress ")
    check_screenshot(tmp_path / "shot.png")


@needs_polyscope
@needs_xvfb
@pytest.mark.render
def test_window_under_xvfb_reconstructs_plays_screenshots_and_saves(tmp_path, xvfb):
    r = run([SAMPLE, "--size", "1100x700", "--do", SCRIPT], display=xvfb, cwd=tmp_path)
    _check_session(r, tmp_path)


@needs_polyscope
@pytest.mark.render
def test_window_on_egl_without_any_x_server(tmp_path):
    r = run([SAMPLE, "--size", "1100x700", "--do", SCRIPT], display=None, cwd=tmp_path)
    _check_session(r, tmp_path)


@needs_polyscope
@pytest.mark.render
def test_the_window_survives_bad_inputs_and_shows_the_error(tmp_path):
    from conftest import DATA

    (tmp_path / "bad.mmc").write_bytes(b"MMC2 this is not a compressed animation" * 10)
    camel = DATA / "camel-remeshed"
    steps = ["set clusters=2 segments=4 factor=80", "reconstruct", "try load /nonexistent/frames",
             "try read bad.mmc"]
    if camel.is_dir():
        steps.append(f"try load {camel}")
    steps += ["frame 3", "try frame 0", "screenshot err.png", "quit"]
    r = run([SAMPLE, "--size", "1100x700", "--do", "; ".join(steps)], display=None, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    errors = [ln for ln in r.stdout.splitlines() if ln.startswith("meshlab-motion: error: ")]
    assert errors[0] == "meshlab-motion: error: /nonexistent/frames: no such folder or file"
    assert "bad.mmc" in errors[1] or "not a meshlab-motion file" in errors[1]
    if camel.is_dir():
        assert "connectivity differs" in errors[2]
    assert errors[-1] == "meshlab-motion: error: frame must be in 1..50, got 0"
    assert "frame 3/50 (0003.obj): KG error" in r.stdout  # the sample is still loaded and reconstructed
    img = check_screenshot(tmp_path / "err.png")
    top = img[:60, :PANEL - 10]
    red = (top[..., 0] > 180) & (top[..., 1] < 120) & (top[..., 2] < 120)
    assert red.sum() > 30, "the error line is not shown at the top of the panel"


BACKGROUND = r"""
import json, sys, time
from meshlab_motion.vis.gui.state import GuiState
from meshlab_motion.vis.gui.window import Window
st = GuiState()
st.load(sys.argv[1])
win = Window(st, size=(1000, 640), backend="egl")
win.open()
st.set(clusters=3, segments=8, factor=90, fps=30)
st.play(True)  # play the original while the method runs: every new frame is drawn
win._start_job()
drawn = 0
t0 = last = time.monotonic()
while win.job is not None:
    now = time.monotonic()
    drawn += st.tick(now - last)
    last = now
    win._poll_job(); win._update_scene(); win.ps.frame_tick()
first = st.current
seconds = time.monotonic() - t0
st.set(factor=50)
win._start_job()
proc = win.job._proc
t1 = time.monotonic()
while time.monotonic() - t1 < 0.5:
    win._poll_job(); win.ps.frame_tick()
win._run_action("cancel", (), {})
print(json.dumps({"drawn": drawn, "seconds": seconds, "kept": st.current is first,
                  "alive": proc.is_alive(), "results": len(st.results), "job": win.job is None,
                  "line": win.job_line}))
win.close()
"""


@needs_polyscope
@pytest.mark.render
def test_reconstruct_in_the_background_keeps_drawing_and_cancel_keeps_the_previous_result(tmp_path):
    r = run_script(BACKGROUND, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["drawn"] >= 3 * out["seconds"]  # the window kept playing (>= 3 new frames/s) meanwhile
    assert out["kept"] and out["results"] == 1 and out["job"] and not out["alive"]
    assert out["line"].startswith("reconstruction cancelled")


def test_without_polyscope_the_error_names_the_extra(monkeypatch):
    from meshlab_motion.vis.gui import window

    for name in ("polyscope", "polyscope.imgui", "polyscope.implot"):
        monkeypatch.setitem(sys.modules, name, None)  # import fails as if not installed
    from meshlab_motion.errors import MissingDependencyError

    with pytest.raises(MissingDependencyError, match=r"pip install 'meshlab-motion\[gui\]'"):
        window._import_polyscope()
    import meshlab_motion.cli.gui  # noqa: F401 - the command itself loads without polyscope


# ------------------------------------------------------------------------------- polygons and layout
def ngon_sheet(out: Path, nx: int = 12, ny: int = 8, frames: int = 6) -> Path:
    """OBJ frames of a waving sheet of hexagons whose first fan triangle is degenerate: a corner sits in
    the middle of the polygon's first edge (printed to 6 decimals, as Blender's Dissolve Edges leaves
    them), so that triangle's corners are collinear to rounding."""
    out.mkdir(parents=True, exist_ok=True)
    gx, gy = np.meshgrid(np.linspace(0, 3, nx + 1), np.linspace(0, 2, ny + 1), indexing="ij")
    nv = (nx + 1) * (ny + 1)
    polys = []
    for i in range(nx):
        for j in range(ny):
            v = [i * (ny + 1) + j, (i + 1) * (ny + 1) + j, (i + 1) * (ny + 1) + j + 1, i * (ny + 1) + j + 1]
            m0, m1 = nv + i * (ny + 1) + j, nv + i * (ny + 1) + j + 1  # middles of the edges along x
            polys.append([v[0], m0, v[1], v[2], m1, v[3]])
    for t in range(frames):
        P = np.stack([gx, gy, 0.3 * np.sin(2.0 * gx - 0.6 * t) * np.cos(1.2 * gy)], -1)
        V = np.concatenate([P.reshape(-1, 3), (0.5 * (P[:-1] + P[1:])).reshape(-1, 3)])
        lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
        lines += ["f " + " ".join(str(k + 1) for k in p) for p in polys]
        (out / f"{t + 1:04d}.obj").write_text("\n".join(lines) + "\n")
    return out


def test_the_window_draws_polygons_and_leaves_out_those_without_area(tmp_path):
    """No display needed: the faces given to polyscope are the input's polygons (their fan is the
    triangulation), and a polygon without area in a frame is left out of that frame."""
    from meshlab_motion import exchange
    from meshlab_motion.vis.gui.window import drawn_polygons, flat_polygons, polygon_areas, polyscope_faces

    anim = exchange.load_sequence(ngon_sheet(tmp_path / "sheet"))
    sizes, corners = drawn_polygons(anim, copies=2)
    assert sizes.size == 2 * 96 and (sizes == 6).all() and corners.size == 2 * 96 * 6
    n = anim.n_vertices
    assert corners[:576].max() < n <= corners[576:].min()  # the second copy on the second vertices
    V = np.concatenate([anim.frames[0], anim.frames[0] + [4.0, 0, 0]])
    tri = anim.faces  # fan triangles: the first of every hexagon has collinear corners
    t0 = np.cross(V[tri[0::4, 1]] - V[tri[0::4, 0]], V[tri[0::4, 2]] - V[tri[0::4, 0]])
    assert np.linalg.norm(t0, axis=1).max() < 1e-5  # degenerate to the printed digits
    areas = polygon_areas(V, sizes, corners)
    fan = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]]).reshape(-1, 4, 3).sum(1)
    assert np.allclose(areas[:96], 0.5 * np.linalg.norm(fan, axis=1))  # Newell's vector: the fan's sum
    assert np.allclose(areas[96:], areas[:96])
    tri_cross = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])
    tri_areas = polygon_areas(V, np.full(tri.shape[0], 3), tri.ravel())  # the triangles' own path
    assert np.allclose(tri_areas, 0.5 * np.linalg.norm(tri_cross, axis=1))
    assert flat_polygons(V, sizes, corners).size == 0
    faces = polyscope_faces(sizes, corners)
    assert isinstance(faces, np.ndarray) and faces.shape == (192, 6)
    # a polygon squashed onto a line in one frame has no area (and no normal): left out of that frame
    W = V.copy()
    W[corners[6:12], 1] = W[corners[6], 1]  # polygon 1's corners all on one line y = const, z = const
    W[corners[6:12], 2] = W[corners[6], 2]
    assert flat_polygons(W, sizes, corners).tolist() == [1]
    mixed = polyscope_faces(np.array([3, 4]), np.array([0, 1, 2, 0, 2, 3, 4]), leave_out=[0])
    assert mixed == [[0, 2, 3, 4]]


def _black_share(img, panel=PANEL):
    view = img[40:-90, panel + 5:].astype(np.int32)
    drawn = np.abs(view - 255).sum(-1) > 40
    return drawn.mean(), ((view.max(-1) < 40) & drawn).sum() / max(int(drawn.sum()), 1)


@needs_polyscope
@pytest.mark.render
def test_a_polygon_with_a_degenerate_fan_triangle_is_not_drawn_black(tmp_path):
    """Issue 15: a polygon whose first fan triangle has collinear corners was drawn solid black (68 % of
    the sheet's pixels, measured before the fix); drawn as a polygon it is lit by its own normal."""
    import imageio.v2 as imageio

    sheet = ngon_sheet(tmp_path / "sheet")
    script = ("screenshot grey.png; set factor=50 S=1 K=1; reconstruct; field cluster; show reconstructed; "
              "frame 4; screenshot recon.png; quit")
    r = run([sheet, "--size", "1100x700", "--do", script], display=None, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("grey.png", "recon.png"):
        covered, black = _black_share(imageio.imread(tmp_path / name)[..., :3])
        assert covered > 0.3, f"{name}: the sheet is not drawn ({covered:.2f} of the view)"
        assert black < 0.005, f"{name}: {100 * black:.1f} % of the sheet's pixels are black"


LAYOUT = ("set target-kg=0.5; reconstruct; set factor=90 S=3 K=8; reconstruct; set quality=9; reconstruct; "
          "choose 1; frame 12; candidates; layout; tab Rate; screenshot rate.png; tab Results; "
          "screenshot results.png; quit")


@needs_polyscope
@pytest.mark.render
@pytest.mark.parametrize("size", ["1440x820", "1024x640"])
def test_the_panel_fits_the_default_and_the_smallest_window(tmp_path, size):
    """Issue 15: at 1440x820 text was cut at the panel's right edge, the KG plot's axis cut, and playback,
    field and save reachable only by scrolling. `layout` draws every tab and measures from imgui what
    each holds beyond its size (and the text over the view): nothing, with three results listed; the
    playback, field and view rows are drawn under every tab."""
    import imageio.v2 as imageio

    r = run([SAMPLE, "--frames", "0:20", "--size", size, "--do", LAYOUT], display=None, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("layout "))
    assert line.startswith(f"layout {size}: fits: "), line
    for part in ("tab Load", "tab Method", "tab Results", "tab Rate", "tab Save", "tab Keys", "panel",
                 "view text"):
        assert part in line
    assert any(ln.startswith("#1 file: ") for ln in r.stdout.splitlines())  # candidates: the file's line
    w, h = (int(x) for x in size.split("x"))
    for name in ("rate.png", "results.png"):
        img = imageio.imread(tmp_path / name)[..., :3]
        assert img.shape == (h, w, 3)
        panel = img[:, :PANEL - 10].astype(np.int32)
        assert (panel.max(-1) < 110).mean() > 0.4, f"{name}: panel not drawn"


def test_a_window_smaller_than_the_layout_is_refused_in_one_line():
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "gui", "--size", "800x500", "--do", "quit"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "size must be between 1024x640 and 8192x8192, got '800x500'" in lines[0]


MEASURE = r"""
import sys
from meshlab_motion.vis.gui.state import GuiState
from meshlab_motion.vis.gui.window import Window

def too_wide(self, psim):  # a line that does not wrap: wider than the panel
    psim.PopTextWrapPos()
    psim.TextUnformatted("an unwrapped line " * 12)
    psim.PushTextWrapPos(0.0)

st = GuiState()
st.load(sys.argv[1], frames="0:12")
win = Window(st, size=(1024, 420), backend="egl")  # below the smallest supported height
win.open()
print(win.layout_line())
Window._tab_keys = too_wide
print(win.layout_line())
win.close()
"""


@needs_polyscope
@pytest.mark.render
def test_the_layout_measure_sees_what_is_clipped(tmp_path):
    """The measure behind `layout` is not blind: a window too low for the Method tab, and a line that does
    not wrap, are reported with their pixels."""
    r = run_script(MEASURE, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    low, wide = r.stdout.strip().splitlines()[-2:]
    assert low.startswith("layout 1024x420: clipped: ") and "tab Method" in low and "px too tall" in low
    assert "tab Keys" in wide and "px too wide" in wide, wide


def test_the_gui_flags_are_compress_os_and_refused_as_compress_refuses_them(tmp_path):
    """Before any window: a factor with a rate, and --choose auto beside -S, are one line and exit 2."""
    err = "meshlab-motion: error: "
    for args, want in ((["--target-kg", "0.2", "--factor", "90"],
                        err + "factor (the in-memory experiment) not allowed with target-kg"),
                       (["--choose", "auto", "-S", "2"],
                        err + "--choose auto picks -S and --max-segment-vertices itself")):
        r = subprocess.run([sys.executable, "-m", "meshlab_motion", "gui", str(SAMPLE), *args, "--do",
                            "quit"], capture_output=True, text=True, timeout=120, env=no_display_env(),
                           cwd=tmp_path)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(want), lines


@needs_polyscope
@pytest.mark.render
def test_a_rate_flag_opens_the_window_in_that_file_mode(tmp_path):
    r = run([SAMPLE, "--frames", "0:12", "--target-kg", "0.3", "--do", "command; quit"], display=None,
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    cmd = r.stdout.strip().splitlines()[-1]
    assert cmd.endswith("-o out.mmc --target-kg 0.3") and "--clusters" not in cmd and "--factor" not in cmd


@needs_polyscope
@pytest.mark.render
def test_the_rate_tab_shows_the_candidates_beside_the_chosen_one(tmp_path):
    """Issue 17 item 3: the automatic choice's candidates as rate-error points in the window (64 frames:
    the pilot runs), listed by `candidates`."""
    import importlib.util

    import imageio.v2 as imageio

    spec = importlib.util.spec_from_file_location("make_sample", ROOT / "samples" / "make_sample.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    frames, faces = gen.make_creature(n_frames=64, freq=8, travel=2.0)
    gen.write_frames(tmp_path / "walk", frames, faces)
    r = run([tmp_path / "walk", "--do", "set target-kg=0.5; reconstruct; candidates; tab Rate; "
             "screenshot rate.png; quit"], display=None, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    head = next(i for i, ln in enumerate(out) if ln.startswith("#1 file: "))
    rows = [ln for ln in out[head + 1:] if ln.startswith(("* ", "  "))]
    priced = [ln for ln in rows if ": pilot " in ln]
    assert len(priced) >= 2 and sum(ln.startswith("* ") for ln in rows) == 1, out
    img = imageio.imread(tmp_path / "rate.png")[..., :3].astype(np.int32)
    panel = img[:, :PANEL - 10]

    def pixels(rgb):
        return int((np.abs(panel - np.array(rgb)).max(-1) < 25).sum())

    assert pixels((26, 115, 230)) > 20, "no chosen candidate (blue) in the rate-error plot"
    assert pixels((242, 140, 26)) > 20, "no other candidate (orange) in the rate-error plot"
