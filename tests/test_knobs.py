"""The automatic choice of the method parameters (``EncodeOptions(choose="auto")``, issue 17 item 3)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import pytest
from golden import make_golden

from meshlab_motion import codec, exchange, pipeline
from meshlab_motion.cli import main
from meshlab_motion.cli.args import choose_from_args
from meshlab_motion.codec import EncodeOptions
from meshlab_motion.codec.options import KNOB_MARGIN
from meshlab_motion.errors import ParameterError
from meshlab_motion.method import Params
from meshlab_motion.sequence import Animation, FrameSource

ROOT = Path(__file__).resolve().parents[1]
FIXED = Params(**codec.RECOMMENDED_PARAMS)
#: The chosen file may exceed the fixed default's by at most this (the pilot's estimate is not exact;
#: a candidate must beat the default by KNOB_MARGIN on the pilot to be chosen).
LARGER_AT_MOST = 0.02


@pytest.fixture(scope="module")
def creature():
    """A generated sequence: 80 frames (two fragments) of a 1442-vertex creature walking (pieces of
    1000 and 2000 differ: the mesh is larger than 1000 vertices)."""
    spec = importlib.util.spec_from_file_location("make_sample", ROOT / "samples" / "make_sample.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    frames, faces = gen.make_creature(n_frames=80, freq=12, travel=3.0)
    return Animation(frames, faces, tuple(f"{k:04d}.obj" for k in range(1, 81)))


class Untouchable:
    def __call__(self, a, b):
        raise AssertionError(f"frames {a}..{b} were read before the call was refused")


def test_a_bad_choice_is_refused_when_built():
    with pytest.raises(ParameterError, match=r"^choose must be one of \('fixed', 'auto'\), got 'best'$"):
        EncodeOptions(choose="best")
    with pytest.raises(ParameterError, match="^choose auto measures the candidates at a KG, step or quality"):
        EncodeOptions(choose="auto", target_bpvf=2.0)
    assert EncodeOptions().choose == "fixed"  # library callers keep their parameters


def test_the_choice_refuses_what_does_not_fit_before_reading_a_frame():
    X, faces, names = make_golden.wave_grid(frames=6)
    src = FrameSource(Untouchable(), 6, faces, names, n_vertices=X.shape[1])
    one = FrameSource(Untouchable(), 1, faces, names[:1], n_vertices=X.shape[1])
    with pytest.raises(ParameterError, match=r"the method needs at least 2 frames \(motion over time\)"):
        codec.choose_params(one, FIXED, EncodeOptions(target_kg=0.5, choose="auto"))
    with pytest.raises(ParameterError, match=r"clusters \(9\) is larger than the number of frames \(6\)"):
        codec.choose_params(src, FIXED, EncodeOptions(target_kg=0.5), clusters=(1, 9))


def test_cli_refuses_auto_beside_an_explicit_knob_before_reading_a_frame(monkeypatch, tmp_path, capsys):
    def fail(*args, **kwargs):
        raise AssertionError("a sequence was read before the bad call was refused")

    for name in ("open_sequence", "load_sequence"):
        monkeypatch.setattr(exchange, name, fail)
    frames = tmp_path / "seq"
    frames.mkdir()
    for k in range(3):
        (frames / f"{k}.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "x.mmc"
    assert main(["compress", str(frames), "-o", str(out), "--choose", "auto", "-S", "2"]) == 2
    assert capsys.readouterr().err.strip() == (
        "meshlab-motion: error: --choose auto picks -S and --max-segment-vertices itself: drop -S or give "
        "--choose fixed"
    )
    with pytest.raises(SystemExit) as exc:  # argparse refuses it
        main(["compress", str(frames), "-o", str(out), "--choose", "best"])
    assert exc.value.code == 2 and "invalid choice: 'best'" in capsys.readouterr().err
    assert not out.exists()


def test_explicit_flags_and_byte_budgets_keep_the_fixed_parameters():
    args = dict(clusters=None, segments=None, max_segment_vertices=None, target_bpvf=None, choose=None)
    assert choose_from_args(SimpleNamespace(**args), True) == "auto"  # compress -o
    assert choose_from_args(SimpleNamespace(**args), False) is None  # batch: the options' default
    assert choose_from_args(SimpleNamespace(**{**args, "max_segment_vertices": 500}), True) is None
    assert choose_from_args(SimpleNamespace(**{**args, "segments": 2}), True) is None
    assert choose_from_args(SimpleNamespace(**{**args, "target_bpvf": 2.0}), True) is None
    assert choose_from_args(SimpleNamespace(**{**args, "choose": "fixed"}), True) == "fixed"


def test_the_choice_is_deterministic_and_lists_its_candidates(creature):
    o = EncodeOptions(target_kg=0.5, choose="auto")
    src = FrameSource.from_animation(creature)
    p1, c1 = codec.choose_params(src, FIXED, o)
    p2, c2 = codec.choose_params(src, FIXED, o)
    c1.pop("seconds"), c2.pop("seconds")
    assert p1 == p2 and c1 == c2
    names = [r["name"] for r in c1["candidates"]]
    assert names[0] == "S=1 pieces<=1000" and "S=2" in names[-1] and len(names) >= 3
    priced = [r for r in c1["candidates"] if r["estimated_bytes"] is not None]
    assert [r["clusters"] for r in priced] == [1] * len(priced)  # several fragments: shapes apply
    assert c1["candidates"][-1]["note"].startswith("not priced: S > 1 codes without the shared shapes")
    for r in priced:
        assert r["estimated_bytes"] > 0 and abs(r["kg"] - 0.5) < 0.01  # at the target, on the pilot
    _, c3 = codec.choose_params(src, FIXED, o.replace(shapes=0))  # no shapes: S = 2 priced too
    assert all(r["estimated_bytes"] > 0 for r in c3["candidates"]) and c3["candidates"][-1]["clusters"] == 2
    assert c1["reason"].startswith(("kept the fixed default", "chose ")) and "target_kg 0.5" in c1["reason"]
    assert f"S={p1.clusters} pieces<={p1.max_segment_vertices}" == c1["chosen"]


def test_the_chosen_file_is_never_much_larger_than_the_fixed_default(creature):
    fixed = codec.encode_animation(creature, FIXED, EncodeOptions(target_kg=0.5))
    data, rep = codec.encode_animation(creature, FIXED, EncodeOptions(target_kg=0.5, choose="auto"),
                                       return_report=True)
    assert rep["kg"] <= 0.5
    assert len(data) <= (1 + LARGER_AT_MOST) * len(fixed), rep["choice"]["reason"]
    chosen = rep["choice"]["chosen"]
    if chosen == "S=1 pieces<=1000":
        assert data == fixed  # the fixed default kept: the same bytes
    assert rep["params"]["max_segment_vertices"] == int(chosen.split("<=")[1])
    assert KNOB_MARGIN < LARGER_AT_MOST


def test_compress_prints_the_choice_and_reports_it(creature, tmp_path, capsys):
    seq = tmp_path / "seq"
    exchange.write_sequence(seq, creature, creature.frames)
    out, report = tmp_path / "c.mmc", tmp_path / "c.json"
    assert main(["compress", str(seq), "-o", str(out), "--target-kg", "0.5", "--report", str(report),
                 "-q"]) == 0
    res = pipeline.compress(seq, tmp_path / "d.mmc", options=EncodeOptions(target_kg=0.5, choose="auto"))
    choice = res.report["file"]["choice"]
    assert [r["name"] for r in choice["candidates"]][0] == "S=1 pieces<=1000"
    assert res.report["params"]["max_segment_vertices"] == int(choice["chosen"].split("<=")[1])
    assert out.read_bytes() == (tmp_path / "d.mmc").read_bytes()  # compress -o chooses by default
    assert main(["compress", str(seq), "-o", str(tmp_path / "e.mmc"), "--target-kg", "0.5"]) == 0
    printed = capsys.readouterr().out.splitlines()
    lines = [ln for ln in printed if ln.startswith("method parameters: ")]
    assert len(lines) == 1 and choice["reason"] in lines[0]
    # two default fragments: coded both ways, the choice and both sizes reported and printed
    bp = res.report["file"]["block_pricing"]
    assert bp["chosen"] in ("one block", "fragments")
    assert res.report["file"]["bytes"] == min(bp["default_bytes"], bp["one_block_bytes"])
    lines = [ln for ln in printed if ln.startswith("fragments: coded both ways")]
    assert len(lines) == 1 and f"{bp['default_bytes']:,} bytes" in lines[0]
    assert f"{bp['one_block_bytes']:,} in one block" in lines[0]


def test_no_pilot_where_it_would_cost_more_than_the_budget(creature, monkeypatch):
    X, faces, names = make_golden.wave_grid(frames=12)
    short = FrameSource.from_animation(Animation(X, faces, names))
    p, choice = codec.choose_params(short, FIXED, EncodeOptions(target_kg=0.5))
    assert p == FIXED and choice["candidates"] == []
    assert choice["reason"] == ("kept the fixed default S=1 pieces<=1000: 12 frames are too few for a pilot "
                                "within the time budget (it needs 64)")
    # pieces of 2000 on 1442 vertices (one piece) against pieces of 150: 88x the bases' work, yet
    # under FREE_BASIS_WORK, so tried; with no free work, not tried and listed with the ratio
    src = FrameSource.from_animation(creature)
    _, c = codec.choose_params(src, FIXED, EncodeOptions(target_kg=0.5), pieces=(150, 2000))
    assert [r["max_segment_vertices"] for r in c["candidates"] if r["estimated_bytes"]][:2] == [150, 2000]
    monkeypatch.setattr(codec.encode, "FREE_BASIS_WORK", 0.0)
    _, c = codec.choose_params(src, FIXED, EncodeOptions(target_kg=0.5), pieces=(150, 2000))
    (skip,) = [r for r in c["candidates"] if r["max_segment_vertices"] == 2000]
    assert skip["estimated_bytes"] is None and skip["note"].startswith("not tried: its bases take ")
    assert skip["note"] in c["reason"]
