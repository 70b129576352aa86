"""The gui's panel actions as plain functions over the window state, compared with the CLI's results."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import ParameterError
from meshlab_motion.vis.gui.script import parse
from meshlab_motion.vis.gui.state import GuiState, Settings

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "creature"


def cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "meshlab_motion", *map(str, args)], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


def kg_line(stdout: str) -> str:
    """The error line(s) of `compress` output, joined as the gui prints them."""
    lines = stdout.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(("factor ", "file ")))
    end = start + (2 if lines[start].startswith("file ") else 1)
    return "; ".join(lines[start:end])


@pytest.fixture(scope="module")
def loaded():
    if not SAMPLE.is_dir():
        pytest.skip("bundled sample not present")
    st = GuiState()
    assert st.do("load", str(SAMPLE)) is not None, st.error
    return st


@pytest.fixture(scope="module")
def reconstructed(loaded):
    st = loaded
    assert st.do("set", clusters=3, segments=8, factor=90) == "set clusters=3 segments=8 factor=90 codec=off"
    line = st.do("reconstruct")
    assert line is not None, st.error
    return st, line


def test_load_reports_what_was_loaded(loaded):
    assert loaded.loaded.startswith(f"loaded {SAMPLE}: 50 frames, 2892 vertices, 5780 faces")
    assert "cleaning: nothing to change" in loaded.loaded
    assert loaded.n_frames == 50 and loaded.current is None and loaded.show == "original"


def test_reconstruct_gives_the_kg_line_of_compress(reconstructed):
    st, line = reconstructed
    r = cli("compress", SAMPLE, "--clusters", 3, "--segments", 8, "--factor", 90)
    assert r.returncode == 0, r.stderr
    assert line == kg_line(r.stdout)  # the same KG error, RMSE and max error, printed the same way
    assert line.startswith("factor 90%: KG error ")


def test_the_command_line_reproduces_the_result(reconstructed, tmp_path):
    import shlex

    st, line = reconstructed
    cmd = shlex.split(st.command_line())
    assert cmd[:3] == ["meshlab-motion", "compress", str(SAMPLE)]
    r = cli(*cmd[1:])
    assert r.returncode == 0, r.stderr
    assert kg_line(r.stdout) == line


def test_a_larger_factor_gives_a_larger_error_and_both_are_listed(reconstructed):
    st, line = reconstructed
    first = st.current
    assert st.do("set", factor=99) is not None
    assert st.do("reconstruct") is not None, st.error
    assert st.current.kg_error > first.kg_error
    assert [r.settings.factor for r in st.results[-2:]] == [90.0, 99.0]
    text = st.results_text()
    assert f"KG {first.kg_error:.4g}%" in text and f"KG {st.current.kg_error:.4g}%" in text
    assert st.do("choose", first.number).startswith("showing #")
    assert st.current is first
    st.do("set", factor=90)


def test_playback_steps_and_wraps(reconstructed):
    st, _ = reconstructed
    assert st.do("goto", 20).startswith("frame 20/50 (0020.obj): KG error ")
    assert st.frame == 19 and not st.playing
    st.do("step", 1)
    assert st.frame == 20
    st.do("goto", 50)
    st.do("step", 1)
    assert st.frame == 0
    st.do("play")
    st.do("set_fps", 10)
    assert st.tick(0.35) and st.frame == 3
    assert not st.tick(0.04)  # less than a frame's worth, kept for the next tick
    assert st.tick(0.07) and st.frame == 4
    st.do("play")
    assert not st.tick(1.0)
    assert st.do("goto", 51) is None and st.error == "meshlab-motion: error: frame must be in 1..50, got 51"


def test_fields_and_hottest_vertex(reconstructed):
    st, _ = reconstructed
    st.do("goto", 20)
    for name in ("error", "curvature", "torsion", "segment", "cluster"):
        assert st.do("set_field", name) is not None
    st.do("set_field", "error")
    line = st.do("hottest")
    err = st.current.fields["error"][19]
    v = int(np.argmax(err))
    assert st.marker == (19, v)
    assert f"hottest vertex {v + 1} " in line and f"error {err[v]:.4g}" in line
    assert st.do("set_field", "heat") is None and "field must be one of" in st.error


def test_save_frames_writes_what_validate_accepts_with_the_panels_kg(reconstructed, tmp_path):
    from meshlab_motion import exchange, metrics

    st, _ = reconstructed
    out = tmp_path / "recon"
    line = st.do("save_frames", str(out))
    assert line is not None, st.error
    assert sorted(p.name for p in out.iterdir()) == list(st.anim.names)
    r = cli("validate", out)
    assert r.returncode == 0, r.stderr
    back = exchange.load_sequence(out)
    kg = metrics.kg_error(st.anim.frames, back.frames)
    assert kg == pytest.approx(st.current.kg_error, rel=1e-4)  # OBJ text keeps enough digits
    assert f"KG error {st.current.kg_error:.4g}%" in line
    assert st.do("save_frames", str(out)) is None and "not empty" in st.error  # never overwritten silently
    assert st.do("save_frames", str(SAMPLE)) is None and "input folder" in st.error


def test_save_mmc_and_read_it_back(reconstructed, tmp_path):
    st, _ = reconstructed
    path = tmp_path / "a.mmc"
    line = st.do("save_mmc", str(path))
    assert line is not None, st.error
    assert line.startswith(f"wrote {path}: {path.stat().st_size} bytes, ")
    assert "coded now with quality 11" in line  # the shown result is the in-memory factor experiment
    shown = st.current
    assert st.do("load_reconstruction", str(path)) is not None, st.error
    assert st.current.source == str(path) and st.current.n_bytes == path.stat().st_size
    assert st.current.kg_error < shown.kg_error  # quality 11 is far finer than zeroing 90 %
    st.do("choose", shown.number)


def test_errors_are_one_line_and_keep_the_state(reconstructed, tmp_path):
    st, _ = reconstructed
    before = (st.anim, st.current)
    r = cli("compress", "/nonexistent/frames")
    assert st.do("load", "/nonexistent/frames") is None
    assert st.error == r.stderr.strip()
    bad = tmp_path / "bad.mmc"
    bad.write_bytes(b"MMC\x00 definitely not a file")
    assert st.do("load_reconstruction", str(bad)) is None
    assert st.error.startswith("meshlab-motion: error: ") and "\n" not in st.error
    assert (st.anim, st.current) == before
    assert st.do("set", clusters=99) is None and "larger than the number of frames (50)" in st.error
    assert st.do("set", factor=120) is None and "factor must be in [0, 99]" in st.error
    assert st.do("set", sparkle=1) is None and "unknown setting 'sparkle'" in st.error
    assert st.settings.clusters == 3 and st.settings.factor == 90


@pytest.mark.realdata
def test_camel_remeshed_gives_the_clis_line(camel_dir, reconstructed):
    st, _ = reconstructed
    before = st.anim
    r = cli("compress", camel_dir)
    assert r.returncode == 2
    assert st.do("load", str(camel_dir)) is None
    assert st.error == r.stderr.strip().splitlines()[-1]
    assert "connectivity differs" in st.error and st.anim is before


def test_actions_need_a_sequence_and_a_result():
    st = GuiState()
    assert st.do("reconstruct") is None and "nothing loaded" in st.error
    assert st.do("load", "") is None and "no input given" in st.error
    st2 = GuiState()
    if SAMPLE.is_dir():
        st2.load(str(SAMPLE), frames="0:10")
        assert st2.n_frames == 10
        assert st2.do("save_frames", "/tmp/never") is None and "no reconstruction yet" in st2.error
        assert "--frames 0:10" in st2.command_line()


def test_settings_check_and_rate():
    assert Settings(codec="off").rate() is None
    assert Settings(codec="target-kg", target_kg=0.3).rate() == {"target_kg": 0.3}
    with pytest.raises(ParameterError, match="quality must be in"):
        Settings(codec="quality", quality=50).check()
    with pytest.raises(ParameterError, match="temporal must be"):
        Settings(temporal="random").check()
    st = GuiState()
    st.set(codec="target-bpvf", target_bpvf=3)
    assert "-o out.mmc --target-bpvf 3" in st.command_line() and "--factor" not in st.command_line()


def cli_values(*argv):
    """``method.Params`` and ``EncodeOptions`` (None without -o) the real CLI builds for ``compress argv``."""
    from meshlab_motion.cli import build_parser
    from meshlab_motion.cli.args import FILE_DEFAULTS, encode_options, params_from_args

    args = build_parser().parse_args(["compress", "IN", *map(str, argv)])
    file_mode = args.output is not None
    params = params_from_args(args, FILE_DEFAULTS if file_mode else None)
    return params, encode_options(args, auto_default=True) if file_mode else None


@pytest.mark.parametrize("panel, argv", [
    ({}, ["-o", "x.mmc"]),                                     # the window's defaults are compress -o's
    ({"target-kg": "0.2"}, ["-o", "x.mmc", "--target-kg", "0.2"]),
    ({"target-bpvf": "1.5"}, ["-o", "x.mmc", "--target-bpvf", "1.5"]),
    ({"quality": "9", "S": "2"}, ["-o", "x.mmc", "--quality", "9", "-S", "2"]),
    ({"target-kg": "0.3", "max-segment-vertices": "500"},
     ["-o", "x.mmc", "--target-kg", "0.3", "--max-segment-vertices", "500"]),
    ({"target-kg": "0.3", "choose": "fixed"}, ["-o", "x.mmc", "--target-kg", "0.3", "--choose", "fixed"]),
    ({"factor": "95"}, ["--factor", "95"]),                     # compress without -o
    ({"factor": "80", "K": "4"}, ["--factor", "80", "-K", "4"]),
])
def test_the_panel_builds_the_clis_params_and_options(panel, argv):
    """The same settings give the same method.Params and EncodeOptions as the command line (no copy of
    its defaults: both read them from method.Params, codec.RECOMMENDED_PARAMS and EncodeOptions)."""
    st = GuiState()
    if panel:
        assert st.do("set", **panel) is not None, st.error
    params, options = cli_values(*argv)
    assert st.settings.params().to_dict() == params.to_dict()
    got = st.settings.options()
    assert (got is None) == (options is None)
    if options is not None:
        assert got.as_dict() == options.as_dict()
    # and the command the panel prints builds them again
    cmd = shlex.split(st.command_line(output="x.mmc"))[3:]
    again_params, again_options = cli_values(*cmd)
    assert again_params.to_dict() == params.to_dict()
    assert (again_options is None) == (options is None)
    if options is not None:
        assert again_options.as_dict() == options.as_dict()


def test_a_rate_selects_its_mode_and_two_are_refused():
    st = GuiState()
    assert st.settings.codec == "quality" and st.settings.auto  # compress -o's default
    assert st.do("set", **{"target-kg": "0.2"}) == "set target-kg=0.2 codec=target-kg"
    assert st.settings.options().rate.as_dict() == {"target_kg": 0.2} and st.settings.auto
    assert st.do("set", **{"target-bpvf": "2"}) == "set target-bpvf=2 codec=target-bpvf"
    assert not st.settings.auto  # as compress -o --target-bpvf: fixed parameters
    assert st.do("set", factor="90") == "set factor=90 codec=off"
    assert st.settings.options() is None and st.settings.params().clusters == 3  # compress's defaults
    before = st.settings
    two_rates = {"target-kg": "0.2", "target-bpvf": "2"}
    for values, match in ((two_rates, "target-bpvf: not allowed with target-kg"),
                          ({"quality": "9", "factor": "50"}, "factor .* not allowed with quality"),
                          ({"codec": "off", "target-kg": "0.2"}, "codec=off not allowed with target-kg=0.2"),
                          ({"choose": "auto", "S": "2", "quality": "9"}, "choose auto picks clusters"),
                          ({"choose": "auto", "target-bpvf": "2"}, "choose auto .* not at a bpvf target")):
        assert st.do("set", **values) is None
        assert "\n" not in st.error
        assert __import__("re").search(match, st.error), st.error
        assert st.settings == before  # all or nothing
    assert st.do("set", codec="target-kg", **{"target-kg": "0.1"}) == "set codec=target-kg target-kg=0.1"
    assert st.do("set", S="2") is not None and not st.settings.auto
    assert st.do("set", S="default") == "set clusters=default" and st.settings.auto


def test_save_mmc_equals_compress_o_byte_for_byte_and_reports_the_files_kg(tmp_path):
    """`set target-kg=0.2; reconstruct; save-mmc` writes the file `compress -o --target-kg 0.2` writes,
    and the KG the window reports is the decoded file's."""
    from meshlab_motion import codec, metrics

    if not SAMPLE.is_dir():
        pytest.skip("bundled sample not present")
    st = GuiState()
    st.load(str(SAMPLE))
    assert st.do("set", **{"target-kg": "0.2"}) is not None, st.error
    line = st.do("reconstruct")
    assert line is not None, st.error
    saved = st.do("save_mmc", str(tmp_path / "gui.mmc"))
    assert saved is not None, st.error
    r = cli("compress", SAMPLE, "-o", tmp_path / "cli.mmc", "--target-kg", "0.2")
    assert r.returncode == 0, r.stderr
    gui, ref = (tmp_path / "gui.mmc").read_bytes(), (tmp_path / "cli.mmc").read_bytes()
    assert gui == ref, f"{len(gui)} bytes from the window, {len(ref)} from compress -o"
    assert line == kg_line(r.stdout).replace(f"file {tmp_path / 'cli.mmc'}:", "file (not saved):")
    dec = codec.decode_file(tmp_path / "gui.mmc")
    kg = metrics.kg_error(st.anim.frames, dec.animation.frames)
    assert st.current.kg_error == pytest.approx(kg, rel=1e-9)
    assert saved.endswith(f"decoded KG error {st.current.kg_error:.4g}%")
    # the printed command writes the same file again
    cmd = shlex.split(st.command_line(output=tmp_path / "cmd.mmc"))
    assert cli(*cmd[1:]).returncode == 0
    assert (tmp_path / "cmd.mmc").read_bytes() == ref


@pytest.mark.slow
def test_file_mode_matches_compress_o(tmp_path):
    if not SAMPLE.is_dir():
        pytest.skip("bundled sample not present")
    st = GuiState()
    st.load(str(SAMPLE), frames="0:20")
    st.set(clusters=2, segments=4, codec="quality", quality=9)
    line = st.do("reconstruct")
    assert line is not None, st.error

    cmd = shlex.split(st.command_line(output=tmp_path / "cli.mmc"))
    r = cli(*cmd[1:])
    assert r.returncode == 0, r.stderr
    want = kg_line(r.stdout).replace(f"file {tmp_path / 'cli.mmc'}:", "file (not saved):")
    assert line == want
    assert st.current.n_bytes == (tmp_path / "cli.mmc").stat().st_size
    st.do("save_mmc", str(tmp_path / "gui.mmc"))
    assert (tmp_path / "gui.mmc").read_bytes() == (tmp_path / "cli.mmc").read_bytes()


@pytest.mark.slow
@pytest.mark.realdata
def test_horse_panel_kg_equals_compress(horse_dir):
    st = GuiState()
    st.load(str(horse_dir))
    st.set(clusters=3, segments=8, factor=90)
    line90 = st.do("reconstruct")
    r = cli("compress", horse_dir, "--clusters", 3, "--segments", 8, "--factor", 90)
    assert line90 == kg_line(r.stdout)
    st.set(factor=99)
    st.do("reconstruct")
    assert st.current.kg_error > st.results[0].kg_error and len(st.results) == 2


def test_script_parsing():
    steps = parse("set clusters=3 segments=8 factor=90; reconstruct; frame 20; field error; "
                  "screenshot 'my shot.png'; save-frames OUT overwrite; try load /x frames=0:4; quit")
    assert [s.verb for s in steps] == ["set", "reconstruct", "frame", "field", "screenshot", "save-frames",
                                       "load", "quit"]
    assert steps[0].kwargs == {"clusters": "3", "segments": "8", "factor": "90"}
    assert steps[4].args == ("my shot.png",)
    assert steps[5].kwargs == {"overwrite": True}
    assert steps[6].tolerant and steps[6].kwargs == {"frames": "0:4"} and steps[6].args == ("/x",)
    for bad, match in (("dance", "unknown action 'dance'"), ("frame", "frame takes N"),
                       ("set", "set takes NAME=VALUE"), ("set factor", "set takes NAME=VALUE"),
                       ("screenshot 'open", "cannot parse"), ("try", "try needs an action")):
        with pytest.raises(ParameterError, match=match):
            parse(bad)


DATA = ROOT / "tests" / "data"


def test_one_file_inputs_load_save_and_reproduce(tmp_path):
    """A point cache needs --topology in the gui too; saving frames of a one-file input works (it
    failed with 'unsupported frame file type'), and refuses to overwrite the input file."""
    from meshlab_motion import exchange

    st = GuiState()
    cache, rest = DATA / "blender-cache" / "anim.pc2", DATA / "blender-cache" / "rest.obj"
    assert st.do("load", str(cache)) is None and "--topology MESH" in st.error
    assert st.do("load", str(cache), topology=str(rest)) is not None, st.error
    assert st.do("load", str(cache)) is not None, st.error  # the same path again keeps its topology
    assert st.do("set", clusters=1, segments=2, factor=50) is not None
    assert st.do("reconstruct") is not None, st.error
    line = st.do("save_frames", str(tmp_path / "frames"))
    assert line is not None, st.error
    assert sorted(p.name for p in (tmp_path / "frames").glob("*.obj")) == sorted(st.anim.names)
    assert f"--topology {rest}" in st.command_line()
    r = cli(*shlex.split(st.command_line())[1:])
    assert r.returncode == 0, r.stderr
    with pytest.warns(UserWarning, match="stores positions only"):
        assert st.do("save_frames", str(tmp_path / "out.pc2")) is not None, st.error
    assert exchange.load_sequence(tmp_path / "out.pc2", topology=rest).n_frames == st.n_frames
    assert st.do("save_frames", str(cache), overwrite=True) is None and "input" in st.error
    pytest.importorskip("pxr", reason="usd-core not installed (pip install 'meshlab-motion[usd]')")
    usd = DATA / "blender-usd" / "anim.usdc"
    assert st.do("load", str(usd)) is not None, st.error
    assert st.do("reconstruct") is not None, st.error
    assert st.do("save_frames", str(tmp_path / "usd-frames")) is not None, st.error
    assert st.do("save_annotated", str(tmp_path / "ann")) is not None, st.error
    assert (tmp_path / "ann" / "error.mlp").is_file()


def test_script_load_takes_format_options():
    step = parse("load x.pc2 topology=rest.obj frames=5")[0]
    assert step.kwargs == {"topology": "rest.obj", "frames": "5"}


@pytest.fixture(scope="module")
def walker(tmp_path_factory):
    """80 OBJ frames of a 1442-vertex creature walking: enough frames for the automatic choice's pilot
    (64), and pieces of 1000 and 2000 differ (the mesh is larger than 1000 vertices)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_sample", ROOT / "samples" / "make_sample.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    frames, faces = gen.make_creature(n_frames=80, freq=12, travel=3.0)
    out = tmp_path_factory.mktemp("walker") / "frames"
    gen.write_frames(out, frames, faces)
    return out


def test_the_automatic_choices_candidates_are_the_files_and_listed(walker, tmp_path):
    """After a reconstruct at a KG target the window has every candidate of ``file.choice`` as a
    rate-error point (the pilot's estimated bpvf, its KG and step), the chosen one marked, the same as
    the report of `compress -o` with the same target; `candidates` lists them; the file is the CLI's."""
    import json

    st = GuiState()
    st.load(str(walker))
    assert st.do("candidates") is None and "no reconstruction yet" in st.error
    assert st.do("set", **{"target-kg": "0.5"}) is not None, st.error
    assert st.do("reconstruct") is not None, st.error
    got = st.candidates()
    r = cli("compress", walker, "-o", tmp_path / "cli.mmc", "--target-kg", "0.5",
            "--report", tmp_path / "r.json")
    assert r.returncode == 0, r.stderr
    choice = json.loads((tmp_path / "r.json").read_text())["file"]["choice"]
    assert got["reason"] == choice["reason"] and got["chosen"] == choice["chosen"]
    priced = [c for c in choice["candidates"] if c.get("estimated_bytes") is not None]
    assert len(priced) >= 2  # the pilot ran: at least the fixed default and one other piece size
    assert [p["name"] for p in got["points"]] == [c["name"] for c in choice["candidates"]]
    for p, c in zip(got["points"], choice["candidates"], strict=True):
        if c.get("estimated_bytes") is None:
            assert p["bpvf"] is None and p["note"] == c["note"]
            continue
        assert p["bpvf"] == pytest.approx(c["estimated_bpvf"]) and p["kg"] == pytest.approx(c["kg"])
        assert p["step"] == pytest.approx(c["step"]) and p["pilot_bytes"] == c["pilot_bytes"]
        assert p["kg"] <= 0.5 * 1.001  # every pilot at the target
    assert sum(p["chosen"] for p in got["points"]) == 1
    chosen = next(p for p in got["points"] if p["chosen"])
    params = st.current.report["params"]
    assert (chosen["clusters"], chosen["max_segment_vertices"]) == (params["clusters"],
                                                                    params["max_segment_vertices"])
    assert got["file"] == (st.current.bpvf, st.current.kg_error)
    assert chosen["file_bpvf"] == pytest.approx(st.current.bpvf)  # the chosen one sits on the file
    for p in got["points"]:
        if p["bpvf"] is not None:
            assert p["file_bpvf"] / chosen["file_bpvf"] == pytest.approx(p["bpvf"] / chosen["bpvf"])
    text = st.do("candidates_text")  # the --do action `candidates`
    assert parse("candidates")[0].method == "candidates_text"
    assert text is not None, st.error
    lines = text.splitlines()
    assert lines[0].startswith(f"#{st.current.number} file: {st.current.bpvf:.4g} bpvf")
    assert len(lines) == 1 + len(got["points"])
    assert sum(ln.startswith("* ") for ln in lines[1:]) == 1 and f"* {got['chosen']}: pilot " in text
    st.do("save_mmc", str(tmp_path / "gui.mmc"))
    assert (tmp_path / "gui.mmc").read_bytes() == (tmp_path / "cli.mmc").read_bytes()
    # in memory, or with the parameters fixed, there is no choice to show
    assert st.do("set", S="1") is not None and st.do("reconstruct") is not None
    assert st.candidates() is None and "its method parameters were fixed" in st.do("candidates_text")
    assert st.do("set", factor="90") is not None and st.do("reconstruct") is not None
    assert "an in-memory result" in st.do("candidates_text")
