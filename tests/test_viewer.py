"""The viewer: playback state, key list, clean failure without a display, a short run under Xvfb."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import ParameterError
from meshlab_motion.fields import FIELD_NAMES
from meshlab_motion.vis.viewer import KEYS, Player, keys_help

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "creature"


def no_display_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    return env


def test_player_keys_change_state():
    p = Player(5, FIELD_NAMES, fps=10)
    assert p.playing and p.frame == 0 and p.show == "both"
    assert p.tick(0.35) and p.frame == 3 and p.advanced == 3
    assert p.tick(0.2) and p.frame == 0  # wraps
    p.act("play")
    assert not p.playing and not p.tick(1.0)
    assert p.act("previous") and p.frame == 4
    assert p.act("next") and p.frame == 0
    p.act("play")
    assert p.playing
    assert p.act("next") and not p.playing  # stepping pauses
    p.act("faster")
    assert p.fps == pytest.approx(15)
    for _ in range(3):
        p.act("slower")
    assert p.fps == pytest.approx(10 / 1.5**2)
    for _ in range(40):
        p.act("slower")
    assert p.fps == pytest.approx(0.25)
    seen = [p.field]
    for _ in range(len(FIELD_NAMES)):
        assert p.act("field")
        seen.append(p.field)
    assert seen == [*FIELD_NAMES, FIELD_NAMES[0]]
    assert p.act("original") and p.show == "original"
    assert not p.act("original")
    assert p.act("reconstructed") and p.act("both") and p.show == "both"
    with pytest.raises(ParameterError, match="action"):
        p.act("dance")
    with pytest.raises(ParameterError, match="field"):
        Player(3, FIELD_NAMES, field="heat")


def test_every_key_is_listed_and_bound_once():
    text = keys_help()
    actions = [a for _, _, a, _ in KEYS]
    assert len(set(actions)) == len(actions)
    codes = [c for _, cs, _, _ in KEYS for c in cs]
    assert len(set(codes)) == len(codes)
    for label, _, _, _ in KEYS:
        assert label in text
    for action in ("play", "next", "previous", "faster", "slower", "field", "original", "reconstructed",
                   "both", "screenshot"):
        assert action in actions


def test_view_help_lists_the_keys():
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "view", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0
    for word in ("space", "play / pause", "screenshot", "render"):
        assert word in r.stdout


def test_view_without_display_fails_in_one_line_pointing_to_render():
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "view", str(SAMPLE)], capture_output=True,
                       text=True, timeout=60, env=no_display_env())
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "meshlab-motion render" in lines[0]


def test_view_with_an_unreachable_display_fails_instead_of_playing_invisibly():
    """open3d would fall back to an invisible EGL context; the viewer must refuse instead."""
    env = {**no_display_env(), "DISPLAY": ":987"}
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "view", str(SAMPLE)], capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "DISPLAY=:987" in lines[0] and "meshlab-motion render" in lines[0]


def test_x_display_reachable():
    from meshlab_motion.vis.viewer import x_display_reachable

    assert not x_display_reachable(":987")
    assert not x_display_reachable("unix:987.0")
    assert not x_display_reachable("garbage")
    if shutil.which("Xvfb"):
        from meshlab_motion.vis.render import _Xvfb

        x = _Xvfb(64, 64, terminate=False)
        try:
            assert x_display_reachable(x.display) and x_display_reachable(x.display + ".0")
        finally:
            x.stop()


def test_view_function_without_display_raises(monkeypatch):
    from meshlab_motion.errors import NoDisplayError
    from meshlab_motion.vis.viewer import view

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(NoDisplayError, match="render"):
        view(None)


@pytest.mark.render
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed")
def test_view_plays_under_xvfb_and_saves_a_screenshot(tmp_path):
    if not SAMPLE.is_dir():
        pytest.skip("bundled sample not present")
    from meshlab_motion.vis.render import _Xvfb

    x = _Xvfb(640, 360, terminate=False)  # the display check connects before open3d does
    try:
        env = {**no_display_env(), "DISPLAY": x.display}
        r = subprocess.run(
            [sys.executable, "-m", "meshlab_motion", "view", str(SAMPLE), "--frames", "6",
             "--exit-after", "4", "--size", "640x320", "--screenshot-dir", str(tmp_path),
             "--camera", "follow", "--view", "side"],
            capture_output=True, text=True, timeout=240, env=env,
        )
    finally:
        x.stop()
    assert r.returncode == 0, r.stderr
    assert "space" in r.stderr and "frame " in r.stderr
    shots = list(tmp_path.glob("meshlab-motion-*-error.png"))
    assert len(shots) == 1
    import imageio.v2 as imageio

    img = imageio.imread(shots[0])
    assert img.shape == (320 + 26 + 46, 640, 3)
    view = img[26:26 + 320]
    assert (view != 255).any(axis=-1).mean() > 0.02  # the meshes are drawn, not a blank window
    # One legend, with its numbers (the overlay's, below the view): inside the 3-D view the drawn rows
    # form one band (the models), not a second one (the unlabelled in-scene colour bar, hidden for it).
    rows = (view[24:] != 255).any(axis=-1).any(axis=-1)  # below the copy labels
    starts = np.flatnonzero(np.diff(rows.astype(int)) == 1)
    assert len(starts) + int(rows[0]) == 1, f"{len(starts)} bands of drawn rows in the 3-D view"
