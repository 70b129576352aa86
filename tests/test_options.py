"""One options value, checked when built: every bad value is refused before the first frame is read,
named as the caller typed it (``target_kg`` in Python, ``--target-kg`` on the command line)."""

from __future__ import annotations

import dataclasses
import pickle
from types import SimpleNamespace

import numpy as np
import pytest
from golden import make_golden

from meshlab_motion import codec, exchange, pipeline, validation
from meshlab_motion.cli import build_parser, main
from meshlab_motion.cli.args import encode_options
from meshlab_motion.codec import EncodeOptions, RateTarget
from meshlab_motion.codec.options import options_from_flags
from meshlab_motion.errors import ParameterError
from meshlab_motion.method import Params
from meshlab_motion.sequence import FrameSource
from meshlab_motion.vis.gui.state import Settings

BAD = [  # (keywords, the Python message, the flag it has on the command line or None)
    ({"target_kg": -1}, "target_kg must be a positive number, got -1", "--target-kg"),
    ({"target_bpvf": 0.0}, "target_bpvf must be a positive number, got 0", "--target-bpvf"),
    ({"step": float("nan")}, "step must be a positive number, got nan", "--step"),
    ({"quality": 41}, "quality must be in [0, 40], got 41", "--quality"),
    ({"fragment_frames": 0}, "fragment_frames must be >= 1, got 0", "--fragment-frames"),
    ({"fragment_frames": 2.5}, "fragment_frames must be an integer, got 2.5", "--fragment-frames"),
    ({"boundaries": "random"}, "boundaries must be one of ('motion', 'fixed'), got 'random'",
     "--fragment-boundaries"),
    ({"temporal": "wavelet"}, "temporal must be one of ('klt', 'dct', 'none'), got 'wavelet'",
     "--time-transform"),
    ({"workers": 0}, "workers must be an integer >= 1, got 0", "--workers"),
    ({"workers": True}, "workers must be an integer >= 1, got True", "--workers"),
    ({"shapes": 300}, "shapes must be an integer in [0, 256], got 300", None),
    ({"rate_scope": "frame"}, "rate_scope must be one of ('global', 'fragment'), got 'frame'", None),
    ({"rounding": 0.7}, "rounding must be in [0, 0.5], got 0.7", None),
    ({"klt_search": "yes"}, "klt_search must be True or False, got 'yes'", None),
]


@pytest.mark.parametrize("kw, message, flag", BAD)
def test_a_bad_value_is_refused_when_built_and_named_as_typed(kw, message, flag):
    with pytest.raises(ParameterError) as exc:
        EncodeOptions(**kw)
    assert str(exc.value) == message
    with pytest.raises(ParameterError) as exc:
        options_from_flags(**kw)
    name = next(iter(kw))
    assert str(exc.value) == (message.replace(name, flag, 1) if flag else message)


def test_one_rate_target_of_one_kind():
    assert EncodeOptions().rate == RateTarget("quality", codec.DEFAULT_QUALITY)
    assert EncodeOptions(target_kg=0.2).rate == RateTarget("target_kg", 0.2)
    assert EncodeOptions(rate=RateTarget("step", 1e-3)).rate.as_dict() == {"step": 1e-3}
    with pytest.raises(ParameterError, match="give at most one of rate, step, quality, target_kg"):
        EncodeOptions(step=1e-3, target_kg=0.2)
    with pytest.raises(ParameterError, match="rate kind must be one of"):
        RateTarget("kg", 0.2)


def test_options_echo_copy_and_travel():
    o = EncodeOptions(target_kg=0.3, fragment_frames=16, boundaries="motion", workers=2, rounding=0.15)
    d = o.as_dict()
    assert d["target_kg"] == 0.3 and d["fragment_frames"] == 16 and d["workers"] == 2
    assert d["rounding"] == round(0.15 * 65536) / 65536  # as the header stores it
    assert EncodeOptions(**d) == o and pickle.loads(pickle.dumps(o)) == o
    assert o.replace(quality=9).rate == RateTarget("quality", 9.0)  # a new target replaces the old one
    assert dataclasses.replace(o, shapes=0).shapes == 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.shapes = 3
    with pytest.raises(ParameterError, match="fragment_frames"):
        o.replace(fragment_frames=-4)


class Untouchable:
    """A frame reader that fails the test if anything reads a frame."""

    def __call__(self, a, b):
        raise AssertionError(f"frames {a}..{b} were read before the call was refused")


def untouchable_source(n_frames=6):
    X, faces, names = make_golden.wave_grid(frames=n_frames)
    return FrameSource(Untouchable(), n_frames, faces, names, n_vertices=X.shape[1])


def test_the_codec_refuses_what_does_not_fit_before_reading_a_frame():
    src = untouchable_source()
    with pytest.raises(ParameterError, match=r"clusters \(7\) is larger than the number of frames \(6\)"):
        codec.encode_stream(src, Params(clusters=7, segments=1), None, EncodeOptions(boundaries="motion"))
    wrong = Params(clusters=1, segments=1)
    labels = SimpleNamespace(frame_labels=np.zeros(5, np.int64), segment_labels=[np.zeros(81, np.int64)])
    with pytest.raises(ParameterError, match="does not match the sequence"):
        codec.encode_stream(src, wrong, None, EncodeOptions(), analysis=labels)
    with pytest.raises(ParameterError, match="options must be an EncodeOptions"):
        codec.encode_stream(src, wrong, None, {"target_kg": 0.2})


@pytest.fixture
def never_read(monkeypatch):
    """Every loader of the package fails the test when called."""

    def fail(*args, **kwargs):
        raise AssertionError("a sequence was read before the bad call was refused")

    for name in ("open_sequence", "load_sequence"):
        monkeypatch.setattr(exchange, name, fail)
    return fail


@pytest.mark.parametrize(
    "flags, line",
    [
        (["--target-kg", "-1"], "--target-kg must be a positive number, got -1"),
        (["--fragment-frames", "0"], "--fragment-frames must be >= 1, got 0"),
        (["--quality", "50"], "--quality must be in [0, 40], got 50"),
        (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
    ],
)
def test_cli_refuses_a_bad_option_before_reading_a_frame(never_read, tmp_path, capsys, flags, line):
    frames = tmp_path / "seq"
    frames.mkdir()
    for k in range(3):
        (frames / f"{k}.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert main(["compress", str(frames), "-o", str(tmp_path / "x.mmc"), *flags]) == 2
    assert capsys.readouterr().err.strip() == f"meshlab-motion: error: {line}"
    if flags[0] != "--workers":  # batch's --workers runs sequences (checked by batch)
        assert main(["batch", str(frames), "-o", str(tmp_path / "b"), *flags]) == 2
        assert capsys.readouterr().err.strip() == f"meshlab-motion: error: {line}"
    assert not (tmp_path / "x.mmc").exists() and not (tmp_path / "b").exists()


def test_pipeline_takes_the_options_untouched(never_read, tmp_path):
    with pytest.raises(ParameterError, match="need an output file"):
        pipeline.compress(tmp_path, None, options=EncodeOptions())
    anim = make_golden.golden_animation()
    o = EncodeOptions(step=2e-3, fragment_frames=4, shapes=0)
    res = pipeline.run(anim, Params(clusters=1, segments=1), options=o, file=True)
    assert res.report["file"]["options"] == o.as_dict()  # the report echoes what was used
    assert res.data == codec.encode_animation(anim, Params(clusters=1, segments=1), o)


def test_the_window_builds_the_same_options():
    s = Settings(codec="target-kg", target_kg=0.25)  # compress -o --target-kg 0.25: the automatic choice
    file = codec.options.FILE_DEFAULTS  # compress -o's file defaults (motion, per-frame bound)
    assert s.options() == EncodeOptions(target_kg=0.25, choose="auto", **file)
    assert s.rate() == {"target_kg": 0.25}
    assert Settings().options() == EncodeOptions(choose="auto", **file)  # the window's default: compress -o's
    assert Settings(codec="target-kg", clusters=2).options() == EncodeOptions(target_kg=0.5, **file)  # fixed
    args = build_parser().parse_args(["compress", "seq", "-o", "x.mmc", "--target-kg", "0.25"])
    assert encode_options(args, auto_default=True) == s.options()  # the CLI's, built from its flags
    assert Settings(codec="off").options() is None  # the method in memory
    with pytest.raises(ParameterError, match=r"^target-kg must be a positive number, got -1$"):
        Settings(codec="target-kg", target_kg=-1.0).check()


def test_validators_refuse_what_they_cannot_parse():
    assert validation.frame_indices("2:8:3", 10).tolist() == [2, 5]
    assert validation.frame_indices((1, 3), 10).tolist() == [1, 2]
    assert validation.frame_indices(4, 10).tolist() == [0, 1, 2, 3]
    for bad in ("a:b", "1:2:3:4", 0, True, 1.5, "5:5", slice(0, 3, -1)):
        with pytest.raises(ParameterError):
            validation.frame_indices(bad, 10)
    assert validation.check_positive(np.float32(2), "x") == 2.0
    for bad in (0, -1e-300, float("inf"), "1", None, True):
        with pytest.raises(ParameterError, match="^x must be a positive number"):
            validation.check_positive(bad, "x")
    assert validation.check_in_range(40, "q", 0, 40) == 40.0  # both ends included
    with pytest.raises(ParameterError, match=r"q must be in \[0, 40\], got 40.5"):
        validation.check_in_range(40.5, "q", 0, 40)
    assert validation.check_integer(np.int64(3), "n", min_val=1) == 3
    with pytest.raises(ParameterError, match="n must be <= 2, got 3"):
        validation.check_integer(3, "n", max_val=2)
    assert validation.check_workers(None, "tcp://host:8786") is None
    with pytest.raises(ParameterError, match="not both"):
        validation.check_workers(2, "tcp://host:8786")
    with pytest.raises(ParameterError, match="scheduler must be an address"):
        validation.check_workers(None, 8786)
