"""Headless rendering: camera framing (pure numpy), and real renders in the watched worker (small, fast).

Reruns are compared for exact equality: Mesa's llvmpipe is deterministic on one machine (20 of 20
horse-gallop runs were bit-identical, see benchmarks/render_reliability.py).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from meshlab_motion import ParameterError
from meshlab_motion.errors import RenderError
from meshlab_motion.fields import FieldScale, field_scale
from meshlab_motion.vis import colormap
from meshlab_motion.vis.render import (
    FAULT_ENV,
    FAULT_ONCE_ENV,
    RenderStats,
    annotate_image,
    frame_camera,
    layout,
    render_field,
    render_meshes,
    view_axes,
    write_images,
)

needs_xvfb = pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed")


def grid_mesh(n: int = 21):
    """A flat n x n grid in the x-y plane, z = 0: vertices (n*n, 3), faces (2(n-1)^2, 3)."""
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="xy")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="xy")
    a = (j * n + i).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n], 1), np.stack([a + 1, a + n + 1, a + n], 1)])
    return V, faces


def hot_spot_sequence(F: int = 3, n: int = 21):
    """A grid sliding in x, with a field that is 1 at one vertex, falling off as a Gaussian."""
    V, faces = grid_mesh(n)
    frames = np.stack([V + [0.1 * k, 0, 0] for k in range(F)])
    hot = np.array([n * (n // 2) + n // 3 + 2 * k for k in range(F)])  # one hot vertex per frame
    d2 = ((V[None, :, :2] - V[hot][:, None, :2]) ** 2).sum(-1)
    values = np.exp(-d2 / 0.3)
    return frames, faces, values, hot


def test_view_axes_side_view_of_a_horse_like_box():
    front, up, right = view_axes(np.array([-0.2, 0.0, -1.3]), np.array([0.2, 1.4, 0.8]))
    np.testing.assert_array_equal(front, [1, 0, 0])
    np.testing.assert_array_equal(up, [0, 1, 0])
    np.testing.assert_array_equal(right, [0, 0, -1])


def test_frame_camera_sees_every_point_of_every_frame():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(7, 500, 3)) * [3.0, 1.0, 0.2] + [5, -2, 1]
    front, up, _ = view_axes(pts.reshape(-1, 3).min(0), pts.reshape(-1, 3).max(0))
    cam = frame_camera(pts, 320, 200, front=front, up=up, margin=0.05)
    u, v, z = cam.project(pts)
    assert (z > 0).all()
    assert u.min() >= 0 and u.max() <= 319 and v.min() >= 0 and v.max() <= 199
    # tight: some point is near the border along the limiting axis
    half_u, half_v = max(u.max() - 159.5, 159.5 - u.min()), max(v.max() - 99.5, 99.5 - v.min())
    assert half_u > 0.85 * 160 or half_v > 0.85 * 100
    with pytest.raises(ParameterError, match="16x16"):
        frame_camera(pts, 8, 200, front=front, up=up)


def test_layout_puts_the_reconstruction_right_of_the_original():
    frames, faces, _, _ = hot_spot_sequence()
    lay = layout(frames, frames + 0.01, faces, width=200, height=100)
    assert lay.copies == 2 and lay.vertices.shape == (3, 2 * frames.shape[1], 3)
    assert lay.label_x[0] < 100 < lay.label_x[1]
    with pytest.raises(ParameterError, match="needs a reconstruction"):
        layout(frames, None, faces, show="both")


def test_annotate_image_adds_title_and_legend():
    img = np.full((60, 200, 3), 255, np.uint8)
    out = annotate_image(img, FieldScale("error", 0.0, 2.0, "sequential"), title="frame 1/1")
    assert out.shape == (60 + 26 + 46, 200, 3)
    legend_row = out[26 + 60 + 12]
    hot = colormap.to_uint8(colormap.turbo(np.array([1.0])))[0]
    assert np.abs(legend_row.astype(int) - hot).sum(axis=1).min() <= 12  # the bar reaches the hot end
    assert (out[:26] < 128).any()  # title text drawn


@pytest.mark.render
@needs_xvfb
def test_render_colours_follow_the_field_and_reruns_are_identical():
    frames, faces, values, hot = hot_spot_sequence()
    scale = field_scale("error", values, percentile=100)
    lay = layout(frames, None, faces, width=160, height=120, show="original")
    colors = scale.colors(values)
    stats = RenderStats()
    a = render_meshes(lay.vertices, lay.faces, colors, lay.camera, light=False, stats=stats)
    b = render_meshes(lay.vertices, lay.faces, colors, lay.camera, light=False)
    assert a.shape == (3, 120, 160, 3) and a.dtype == np.uint8
    assert stats.attempts == 1 and stats.frames == 3
    np.testing.assert_array_equal(a, b)
    hot_rgb = colormap.to_uint8(scale.colors(np.array([scale.hi])))[0].astype(int)
    cold_rgb = colormap.to_uint8(scale.colors(np.array([scale.lo])))[0].astype(int)
    for f in range(3):
        img = a[f].astype(int)
        assert (img != 255).any(axis=-1).mean() > 0.2  # not blank: the grid covers the view
        u, v, _ = lay.camera.project(lay.vertices[f, hot[f]])
        r, c = int(round(float(v))), int(round(float(u)))
        patch = img[r - 1:r + 2, c - 1:c + 2].reshape(-1, 3)
        assert np.abs(patch - hot_rgb).sum(axis=1).min() <= 20, (f, patch, hot_rgb)
        # the hottest-looking pixel of the image is at the projected hot vertex
        dist = np.abs(img - hot_rgb).sum(-1)
        rr, cc = np.unravel_index(np.argmin(dist), dist.shape)
        assert abs(rr - r) <= 3 and abs(cc - c) <= 3
        # a far corner of the grid is at the cold end
        u0, v0, _ = lay.camera.project(lay.vertices[f, 0])
        corner = img[int(round(float(v0))) - 3, int(round(float(u0))) + 3]
        assert np.abs(corner - cold_rgb).sum() < np.abs(corner - hot_rgb).sum() / 4


@pytest.mark.render
@needs_xvfb
def test_render_field_with_lighting_side_by_side(tmp_path):
    frames, faces, values, hot = hot_spot_sequence(F=2)
    scale = field_scale("error", values, percentile=100)
    imgs = render_field(frames, frames, faces, values, scale, names=["a.obj", "b.obj"],
                        per_frame_kg=np.array([0.5, 0.7]), width=200, height=100)
    assert imgs.shape == (2, 100 + 26 + 46, 200, 3)
    lay = layout(frames, frames, faces, width=200, height=100)
    for copy in (0, 1):  # hot vertex is red-dominant in both copies, under lighting
        u, v, _ = lay.camera.project(lay.vertices[0, hot[0] + copy * frames.shape[1]])
        px = imgs[0, 26 + int(round(float(v))), int(round(float(u)))].astype(int)
        assert px[0] > px[1] + 40 and px[0] > px[2] + 40, px
    for out in ("x.gif", "x.mp4", "pngs"):
        path = write_images(imgs, tmp_path / out, fps=5, names=["a.obj", "b.obj"])
        assert path.exists()
    assert sorted(p.name for p in (tmp_path / "pngs").iterdir()) == ["a.png", "b.png"]
    import imageio.v2 as imageio

    np.testing.assert_array_equal(imageio.imread(tmp_path / "pngs" / "b.png"), imgs[1])
    with pytest.raises(ParameterError, match=r"\.gif, \.mp4 or \.png"):
        write_images(imgs, tmp_path / "x.avi")


@pytest.mark.render
@needs_xvfb
def test_watchdog_kills_a_stalled_worker_and_fails_clearly(monkeypatch):
    frames, faces, values, _ = hot_spot_sequence(F=3, n=5)
    lay = layout(frames, None, faces, width=64, height=48, show="original")
    monkeypatch.setenv(FAULT_ENV, "stall:1")
    stats = RenderStats()
    with pytest.raises(RenderError, match=r"after 2 attempts .*no frame for 2 s"):
        render_meshes(lay.vertices, lay.faces, np.full(lay.vertices.shape, 0.5), lay.camera,
                      frame_timeout=2, stats=stats)
    assert stats.attempts == 2


@pytest.mark.render
@needs_xvfb
def test_watchdog_retry_resumes_and_gives_the_same_images(monkeypatch):
    frames, faces, values, _ = hot_spot_sequence(F=4, n=5)
    lay = layout(frames, None, faces, width=64, height=48, show="original")
    colors = field_scale("error", values).colors(values)
    clean = render_meshes(lay.vertices, lay.faces, colors, lay.camera)
    monkeypatch.setenv(FAULT_ONCE_ENV, "stall:2")
    stats = RenderStats()
    again = render_meshes(lay.vertices, lay.faces, colors, lay.camera, frame_timeout=2, stats=stats)
    assert stats.attempts == 2
    np.testing.assert_array_equal(again, clean)
    monkeypatch.delenv(FAULT_ONCE_ENV)
    monkeypatch.setenv(FAULT_ENV, "crash:0")
    with pytest.raises(RenderError, match="exited with status 1 .*injected crash"):
        render_meshes(lay.vertices, lay.faces, colors, lay.camera, retries=0)


def test_render_meshes_rejects_bad_arrays():
    frames, faces, values, _ = hot_spot_sequence(F=2, n=5)
    lay = layout(frames, None, faces, width=64, height=48, show="original")
    with pytest.raises(ParameterError, match="colours"):
        render_meshes(lay.vertices, lay.faces, np.zeros((2, 3, 3)), lay.camera)
    with pytest.raises(ParameterError, match="faces"):
        render_meshes(lay.vertices, lay.faces + 100, np.zeros(lay.vertices.shape), lay.camera)


@pytest.mark.render
@needs_xvfb
def test_a_failed_attempt_on_a_display_retries_on_a_private_xvfb(monkeypatch):
    frames, faces, values, _ = hot_spot_sequence(F=2, n=5)
    lay = layout(frames, None, faces, width=64, height=48, show="original")
    monkeypatch.setenv("DISPLAY", ":987")  # no such server (open3d would fall back to EGL)
    monkeypatch.setenv(FAULT_ONCE_ENV, "crash:0")
    stats = RenderStats()
    imgs = render_meshes(lay.vertices, lay.faces, np.full(lay.vertices.shape, 0.5), lay.camera, stats=stats)
    assert stats.attempts == 2 and imgs.shape == (2, 48, 64, 3)
    assert stats.displays[0] == ":987" and stats.displays[1] not in (":987", "egl")
    assert (imgs != 255).any()


@pytest.mark.render
def test_without_x_the_worker_uses_open3d_egl_and_draws_the_same(monkeypatch):
    """No DISPLAY and no Xvfb wanted: open3d 0.20's legacy Visualizer falls back to EGL offscreen."""
    frames, faces, values, _ = hot_spot_sequence(F=2, n=9)
    lay = layout(frames, None, faces, width=64, height=48, show="original")
    colors = field_scale("error", values).colors(values)
    monkeypatch.delenv("DISPLAY", raising=False)
    stats = RenderStats()
    egl = render_meshes(lay.vertices, lay.faces, colors, lay.camera, light=False, use_xvfb=False, stats=stats)
    assert stats.displays == ["egl"] and stats.attempts == 1
    assert (egl != 255).any(axis=-1).mean() > 0.2
    if shutil.which("Xvfb"):
        x = render_meshes(lay.vertices, lay.faces, colors, lay.camera, light=False, use_xvfb=True)
        assert np.abs(x.astype(int) - egl.astype(int)).max() <= 2  # same rasteriser (llvmpipe)


@pytest.mark.render
@needs_xvfb
def test_real_error_field_the_worst_visible_vertex_is_drawn_hot():
    """Sample creature, real reconstruction: the worst vertex that the camera sees shows its own colour."""
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "samples" / "creature"
    if not sample.is_dir():
        pytest.skip("bundled sample not present")
    from meshlab_motion.pipeline import inspect as inspect_sequence

    ins = inspect_sequence(sample, frames=6)
    err, scale = ins.fields["error"], ins.scales["error"]
    lay = layout(ins.anim.frames, ins.reconstructed, ins.anim.faces, width=480, height=240)
    colors = np.concatenate([scale.colors(err)] * 2, axis=1)
    imgs, depth = render_meshes(lay.vertices, lay.faces, colors, lay.camera, light=False, depth=True)
    assert depth.shape == imgs.shape[:3] and (depth > 0).mean() > 0.05
    hot = colormap.to_uint8(scale.colors(np.array([scale.hi])))[0].astype(int)
    u, v, z = lay.camera.project(lay.vertices)
    r, c = np.rint(v).astype(int), np.rint(u).astype(int)
    checked = 0
    for f in range(imgs.shape[0]):
        ok = (r[f] >= 1) & (r[f] < 239) & (c[f] >= 1) & (c[f] < 479)
        d = np.stack([depth[f, np.clip(r[f] + dr, 0, 239), np.clip(c[f] + dc, 0, 479)]
                      for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
        visible = ok & (np.abs(d - z[f]) < 0.002 * z[f]).all(axis=0)  # not hidden, not on a silhouette
        e = np.concatenate([err[f], err[f]])
        e_vis = np.where(visible, e, -1.0)
        k = int(np.argmax(e_vis))
        assert visible[k]
        want = colormap.to_uint8(scale.colors(np.array([e[k]])))[0].astype(int)
        patch = imgs[f, r[f, k] - 1:r[f, k] + 2, c[f, k] - 1:c[f, k] + 2].reshape(-1, 3).astype(int)
        # within 60 (sum over RGB) of its colour: the colour varies inside the pixel around the vertex;
        # hot and cold ends are ~300 apart
        assert np.abs(patch - want).sum(axis=1).min() <= 60, (f, k, patch, want)
        if e[k] >= scale.hi:
            assert np.abs(patch - hot).sum(axis=1).min() <= 60
            checked += 1
    assert checked >= 1  # at least one frame's worst visible vertex is beyond the scale: the hot end


# ------------------------------------------------------------------------------- the follow camera
def walking_creature(frames: int = 120, travel: float = 8.0):
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "samples"))
    from make_sample import make_creature

    return make_creature(frames, 6, 7, travel=travel)


def test_views_and_their_axes():
    from meshlab_motion.vis.render import parse_view

    lo, hi = np.array([-0.2, 0.0, -1.3]), np.array([0.2, 1.4, 0.8])  # a horse: thin in x, long in z
    for view, front, up in (("side", [1, 0, 0], [0, 1, 0]), ("front", [0, 0, 1], [0, 1, 0]),
                            ("top", [0, 1, 0], [1, 0, 0])):
        f, u, r = view_axes(lo, hi, view)
        np.testing.assert_allclose(f, front)
        np.testing.assert_allclose(u, up)
        np.testing.assert_allclose(r, np.cross(u, f))
    f, u, _ = view_axes(lo, hi, "1,0,1")
    np.testing.assert_allclose(f, np.array([1, 0, 1]) / np.sqrt(2))
    np.testing.assert_allclose(u, [0, 1, 0], atol=1e-12)
    f, u, _ = view_axes(lo, hi, "0,-2,0")  # straight down the up axis: the side axis is up instead
    np.testing.assert_allclose(u @ f, 0, atol=1e-12)
    for bad in ("diagonal", "1,2", "0,0,0", "a,b,c"):
        with pytest.raises(ParameterError, match="view must be"):
            parse_view(bad)


def test_auto_follows_a_travelling_model_and_not_one_in_place():
    from meshlab_motion.vis.render import choose_camera, travel_ratio

    walk, _ = walking_creature(60, travel=6.0)
    still, _ = walking_creature(60, travel=0.0)
    assert travel_ratio(walk) > 3 and travel_ratio(still) < 0.3
    assert choose_camera(walk) == "follow" and choose_camera(still) == "fixed"
    assert choose_camera(walk, "fixed") == "fixed"
    with pytest.raises(ParameterError, match="camera must be"):
        choose_camera(walk, "orbit")


def test_follow_shifts_track_the_model_without_jitter():
    from meshlab_motion.vis.render import follow_shifts, frame_boxes

    walk, faces = walking_creature(120, travel=8.0)
    lo, hi = frame_boxes(walk)
    raw = 0.5 * (lo + hi)
    s = follow_shifts(walk)
    assert np.abs(s - raw).max() < 0.1 * np.linalg.norm(hi - lo, axis=1).min()  # it keeps up with the walk
    jerk = lambda c: np.abs(np.diff(c, 2, axis=0)).max()  # noqa: E731 - frame-to-frame acceleration
    assert jerk(s) < 0.25 * jerk(raw)  # smoothed: the trot's bobbing does not shake the camera
    lay = layout(walk, walk, faces, width=400, height=200, camera="follow")
    assert lay.mode == "follow"
    centres = 0.5 * (lay.vertices.min(1) + lay.vertices.max(1))
    assert np.ptp(centres, axis=0).max() < 0.2 * np.ptp(raw, axis=0).max()  # drawn in place
    u, v, z = lay.camera.project(lay.vertices)
    assert (z > 0).all() and u.min() >= 0 and u.max() <= 399 and v.min() >= 0 and v.max() <= 199
    # to_view maps a world point of a frame to where it is drawn
    np.testing.assert_allclose(lay.to_view(walk[7, 5], 7, 0), lay.vertices[7, 5])
    np.testing.assert_allclose(lay.to_view(walk[7, 5], 7, 1), lay.vertices[7, walk.shape[1] + 5])


@needs_xvfb
@pytest.mark.render
def test_a_walking_creature_fills_the_frame_with_the_follow_camera():
    """The issue's 'drawn 50 pixels long in an 800-pixel frame', measured on non-background pixels."""
    walk, faces = walking_creature(120, travel=12.0)
    picks = [0, 40, 80, 119]
    fill = {}
    for mode in ("fixed", "auto"):
        lay = layout(walk, None, faces, width=400, height=200, show="original", camera=mode)
        imgs = render_meshes(lay.vertices[picks], lay.faces, np.full((len(picks), walk.shape[1], 3), 0.6),
                             lay.camera)
        boxes = []
        for im in imgs:
            ys, xs = np.nonzero((im != 255).any(-1))
            boxes.append(((np.ptp(xs) + 1) / im.shape[1], (np.ptp(ys) + 1) / im.shape[0]))
        fill[mode] = np.array(boxes)
    assert (fill["fixed"][:, 0] < 0.12).all()  # the whole trajectory framed: a speck
    print({k: np.round(v, 3).tolist() for k, v in fill.items()})
    assert (fill["auto"][:, 0] > 0.5).all() and (fill["auto"][:, 1] > 0.4).all()  # follow: fills it
    assert np.ptp(fill["auto"][:, 0]) < 0.1  # same zoom in every frame
