"""The per-frame KG bound of ``--target-kg`` (``EncodeOptions.max_frame_kg``, issue 18): every decoded
frame's own KG (``metrics.per_frame_kg``: the frame against its own spread) within the bound, the
sequence's KG within the target, on an analytic sequence whose second fragment is much harder than the
first and on the Blender scenes against Blender's own evaluated meshes (``truth.npz``)."""

from __future__ import annotations

import importlib.util
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import Animation, codec, exchange, metrics
from meshlab_motion.cli.args import frame_bound_arg
from meshlab_motion.codec import RECOMMENDED_PARAMS, EncodeOptions, decode_bytes, encode_animation
from meshlab_motion.errors import ParameterError
from meshlab_motion.method import Params
from meshlab_motion.sequence import restore_input_order

SCENES = Path(__file__).resolve().parent / "data" / "blender-scenes"
TARGET = 0.5
BOUND = 1.2 * TARGET  # what --target-kg 0.5 --max-frame-kg auto bounds every frame at
ROUNDING = 1e-6  # float rounding between the encoder's measure and a decode (relative)


def hard_second_fragment(n_frames: int = 96, seed: int = 0) -> Animation:
    """A 16 x 16 sheet bulging smoothly for 48 frames (the first fragment of two: two temporal modes),
    then rippling with 24 seeded travelling waves (the second: every frame new detail), 100x smaller
    than the bulge but far more costly to code: equal-slope rate control gives the second fragment
    most of the error."""
    V, faces = grid(16, 16, unit=True)
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None]
    x, y = V[None, :, 0], V[None, :, 1]
    X = np.repeat(V[None], n_frames, axis=0)
    X[..., 2] = 0.3 * np.sin(2 * np.pi * t / 64) * np.sin(np.pi * x) * np.sin(np.pi * y)
    k = rng.integers(1, 8, size=(24, 2))
    phase = rng.uniform(0, 2 * np.pi, size=(24, 2))
    speed = rng.uniform(0.2, 1.5, 24)
    hard = t >= n_frames // 2
    for (a, b), (p, q), w in zip(k, phase, speed, strict=True):
        X[..., 2] += hard * 0.01 * np.sin(a * np.pi * x + p) * np.sin(b * np.pi * y + w * t + q)
    return Animation(X, faces, [f"{i + 1:04d}.obj" for i in range(n_frames)])


@pytest.fixture(scope="module")
def hard():
    return hard_second_fragment()


def coded(anim, **options):
    options = EncodeOptions(target_kg=TARGET, **{"max_frame_kg": "auto", **options})
    data, rep = encode_animation(anim, Params(**RECOMMENDED_PARAMS), options, return_report=True)
    frames = decode_bytes(data).animation.frames
    return data, rep, metrics.per_frame_kg(anim.frames, frames), metrics.kg_error(anim.frames, frames)


@pytest.mark.parametrize("options", [{}, {"shapes": 0}, {"rate_scope": "fragment"}, {"temporal": "dct"}])
def test_every_frame_within_the_bound(hard, options):
    _, free, per_frame_free, _ = coded(hard, max_frame_kg=None, **options)
    assert per_frame_free.max() > 1.15 * BOUND  # the sequence's target alone leaves hard frames over
    data, rep, per_frame, kg = coded(hard, **options)
    worst_kg = per_frame.max()
    assert worst_kg <= BOUND * (1 + ROUNDING), f"frame {per_frame.argmax()}: KG {worst_kg:.4f} %"
    assert kg <= TARGET * (1 + ROUNDING)
    assert len(data) > free["bytes"]  # the bound costs bytes where it binds ...
    worst = rep["errors"]["worst_frame"]  # ... and the report names the worst frame
    assert worst["frame"] == int(per_frame.argmax()) and worst["kg"] == pytest.approx(worst_kg, rel=1e-9)


def test_the_easy_fragment_takes_the_error_the_hard_one_gives_back(hard):
    """Global rate control: the hard fragment is coded finer for its frames, the easy one coarser (without
    shapes, which fix the error of the frames they rebuild), so the sequence stays near the target."""
    _, free, _, kg_free = coded(hard, max_frame_kg=None, shapes=0)
    _, bound, _, kg = coded(hard, shapes=0)
    easy_free, hard_free = (f["kg"] for f in free["fragments"])
    easy, hard_kg = (f["kg"] for f in bound["fragments"])
    assert hard_kg < 0.8 * hard_free and easy > 1.5 * easy_free
    assert kg > 0.85 * TARGET
    assert 1 in bound["choices"]["global_rate"]["frame_limited"]  # the hard one, measured exactly


def test_an_explicit_bound_and_none(hard):
    _, _, per_frame, _ = coded(hard, max_frame_kg=0.8)
    assert 0.6 < per_frame.max() <= 0.8 * (1 + ROUNDING)
    with pytest.raises(ParameterError, match="max_frame_kg must be a positive number"):
        EncodeOptions(target_kg=0.5, max_frame_kg=-1)
    with pytest.raises(ParameterError, match="must be a positive number, 'auto', 'short' or None"):
        EncodeOptions(target_kg=0.5, max_frame_kg="tight")
    with pytest.raises(ParameterError, match="under a KG target only .target_kg, --target-kg., not quality"):
        EncodeOptions(quality=10, max_frame_kg=0.6)
    assert EncodeOptions(target_kg=0.5, max_frame_kg="auto").frame_bound_for(1000) == pytest.approx(BOUND)
    assert EncodeOptions(target_kg=0.5).frame_bound_for(10) is None  # not EncodeOptions' default
    assert EncodeOptions(quality=10).frame_bound_for(10) is None  # "auto" bounds a KG target only
    assert EncodeOptions(**EncodeOptions(target_kg=0.5, max_frame_kg=0.7).as_dict()).frame_bound_for(9) == 0.7
    short = EncodeOptions(target_kg=0.5, max_frame_kg="short")  # compress -o's: one fragment only
    assert short.frame_bound_for(64) == pytest.approx(BOUND) and short.frame_bound_for(65) is None
    block = EncodeOptions(target_kg=0.5, max_frame_kg="short", fragment_frames=10**6)  # one block: 64 frames
    assert block.frame_bound_for(64) == pytest.approx(BOUND) and block.frame_bound_for(100) is None
    # motion compensation keeps the bound (tests/test_motion_compensation.py checks the decoded frames)
    on = EncodeOptions(target_kg=0.5, max_frame_kg="short", motion="on")
    assert on.frame_bound_for(10) == pytest.approx(BOUND) and on.frame_bound_for(65) is None
    on = EncodeOptions(target_kg=0.5, max_frame_kg="auto", motion="on")
    assert on.frame_bound_for(1000) == pytest.approx(BOUND)
    assert [frame_bound_arg(s) for s in ("0.7", "auto", "None", "short")] == [0.7, "auto", "none", "short"]


def test_compress_prints_the_worst_frame(tmp_path, hard, capsys):
    from meshlab_motion.cli import main

    folder = tmp_path / "seq"
    exchange.write_obj_sequence(folder, hard.frames[:40], hard.faces, list(hard.names[:40]))
    for name, bound in (("x", "auto"), ("y", "none")):
        assert main(["compress", str(folder), "-o", str(tmp_path / f"{name}.mmc"), "--target-kg", "0.5",
                     "--max-frame-kg", bound, "--report", str(tmp_path / f"{name}.json")]) == 0
    out = capsys.readouterr().out
    for name, bound in (("x", BOUND), ("y", None)):
        rep = json.loads((tmp_path / f"{name}.json").read_text())
        w = rep["worst_frame"]
        assert w["name"] == hard.names[w["frame"]] and w["kg"] == max(rep["per_frame_kg"])
        assert f"worst frame {w['kg']:.4g}% (frame {w['frame'] + 1}, {w['name']}" in out
        assert rep["file"]["max_frame_kg"] == bound
    assert f"; bound {BOUND:.4g}%)" in out
    assert f"; --max-frame-kg auto bounds every frame at {BOUND:.4g}%)" in out  # y's worst is over it


def test_compress_bounds_every_frame_of_a_short_sequence_by_default(tmp_path, hard):
    """``compress -o --target-kg`` with no ``--max-frame-kg``: "short" (codec.options.FILE_DEFAULTS), the
    bound on a sequence of one fragment (40 frames of the hard sheet, whose worst frame is over 1.2 x the
    target without it: test_compress_prints_the_worst_frame), none on one of several (96 frames)."""
    from meshlab_motion.cli import main

    for n, bound in ((40, BOUND), (96, None)):
        folder = tmp_path / f"seq{n}"
        exchange.write_obj_sequence(folder, hard.frames[:n], hard.faces, list(hard.names[:n]))
        report = tmp_path / f"r{n}.json"
        assert main(["compress", str(folder), "-o", str(tmp_path / f"{n}.mmc"), "--target-kg", "0.5",
                     "--report", str(report), "-q"]) == 0
        rep = json.loads(report.read_text())
        assert rep["file"]["options"]["max_frame_kg"] == "short"
        assert rep["file"]["max_frame_kg"] == bound
        if bound is not None:
            assert max(rep["per_frame_kg"]) <= BOUND * (1 + ROUNDING)


# ----------------------------------------------------------------------------------------------------
# the Blender scenes: compress -o --target-kg 0.5, then every frame against Blender's evaluated mesh

MANIFEST = json.loads((SCENES / "manifest.json").read_text()) if (SCENES / "manifest.json").exists() else None
HAVE_USD = importlib.util.find_spec("pxr") is not None


@pytest.mark.skipif(MANIFEST is None or not HAVE_USD, reason="needs tests/data/blender-scenes and usd-core")
@pytest.mark.parametrize("scene", sorted(MANIFEST["scenes"]) if MANIFEST else [])
def test_blender_scene_every_frame_within_the_bound_of_blenders_mesh(tmp_path, scene):
    truth_npz = SCENES / scene / "truth.npz"
    if not truth_npz.exists():
        pytest.skip(f"{scene}: no truth.npz")
    t = np.load(truth_npz)
    truth = np.concatenate([t[f"{o['name']}.positions"].astype(np.float64)
                            for o in MANIFEST["scenes"][scene]["objects"]], axis=1)
    src = SCENES / scene / f"{scene}.usdc"
    out = tmp_path / "x.mmc"
    from meshlab_motion.cli import main

    # the plain command issue 18 checks: compress -o's defaults bound every frame of these short scenes
    assert main(["compress", str(src), "-o", str(out), "--target-kg", str(TARGET), "-q"]) == 0
    with warnings.catch_warnings():  # the readers' notes (world space, Z up)
        warnings.simplefilter("ignore")
        anim = exchange.load_sequence(src)
    decoded = restore_input_order(codec.decode_file(out).animation.frames, anim.cleaning)
    read = restore_input_order(anim.frames, anim.cleaning)
    # our input vertices -> Blender's by trajectory (the reader is within 2.4e-7 of the diagonal)
    d = np.linalg.norm(read[:, :, None, :] - truth[:, None, :, :], axis=3).max(axis=0)  # (n, N)
    match = d.argmin(axis=1)
    assert np.unique(match).size == truth.shape[1]
    per_frame = metrics.per_frame_kg(truth[:, match], decoded)
    assert per_frame.max() <= BOUND, f"{scene}: frame {per_frame.argmax() + 1} at KG {per_frame.max():.4f} %"
    assert metrics.kg_error(truth[:, match], decoded) <= TARGET * (1 + 1e-4)

