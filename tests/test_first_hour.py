"""What a new user meets in the first hour: one-line argument errors, a rate target out of reach said in
one line, a quiet ``view``, a set-up that says what it is doing."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from meshes import write_wave

from meshlab_motion.cli import main

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "creature"


@pytest.mark.parametrize("argv, expected", [
    (["compress", "x", "--target-kg", "abc"],
     "meshlab-motion compress: error: argument --target-kg: invalid float value: 'abc' "
     "(see meshlab-motion compress --help)"),
    (["render", "x"], "meshlab-motion render: error: the following arguments are required: -o/--output "
                      "(see meshlab-motion render --help)"),
    (["compresss"], "meshlab-motion: error: argument COMMAND: invalid choice: 'compresss'"),
])
def test_a_bad_argument_is_one_line_not_the_usage_block(argv, expected, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(expected), err


def test_a_filter_script_bad_argument_is_one_line():
    r = subprocess.run([sys.executable, "filters/preprocess.py", "--frames"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("python filters/preprocess.py: error: argument --frames: expected one")


def test_a_kg_target_out_of_reach_says_what_was_reached(tmp_path, capsys):
    seq = write_wave(tmp_path / "wave", n_frames=8)
    assert main(["compress", str(seq), "-o", str(tmp_path / "a.mmc"), "--target-kg", "1000", "-q"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the KG target is out of reach: even the coarsest step gives KG" in err[0], err
    assert err[0].startswith(f"meshlab-motion: warning: {tmp_path / 'a.mmc'}:") and "bpvf" in err[0]
    assert main(["compress", str(seq), "-o", str(tmp_path / "b.mmc"), "--target-kg", "1", "-q"]) == 0
    assert "out of reach" not in capsys.readouterr().err


def test_a_file_over_its_kg_target_is_said_in_one_line(tmp_path, capsys, monkeypatch):
    """The file's KG is measured by decoding it; over the target (an encoder fault: the MOTION section's
    second differences once decoded to other rotations, a file at KG 303 % with exit 0) it is one warning
    line, and a file within its target says nothing."""
    from meshlab_motion import pipeline

    seq = write_wave(tmp_path / "wave", n_frames=8)
    assert main(["compress", str(seq), "-o", str(tmp_path / "a.mmc"), "--target-kg", "0.5", "-q"]) == 0
    assert capsys.readouterr().err == ""
    real = pipeline._file_report
    monkeypatch.setattr(pipeline, "_file_report", lambda rep, options, kg, n: real(rep, options, 3 * kg, n))
    assert main(["compress", str(seq), "-o", str(tmp_path / "b.mmc"), "--target-kg", "0.5", "-q"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"meshlab-motion: warning: {tmp_path / 'b.mmc'}: the file "
                                               "decodes at KG 1."), err
    assert "over the --target-kg 0.5 asked for" in err[0]
    within = {"kg_error": 0.5 * (1 + 1e-4)}  # float rounding over the target is not a fault
    assert pipeline.kg_over_target(within, pipeline.codec.EncodeOptions(target_kg=0.5)) is None


def test_the_runtime_dir_is_set_to_a_private_folder_only_when_missing(monkeypatch, tmp_path):
    from meshlab_motion.vis.viewer import ensure_runtime_dir

    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert ensure_runtime_dir() == str(tmp_path)
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    folder = ensure_runtime_dir()
    assert os.environ["XDG_RUNTIME_DIR"] == folder and os.path.isdir(folder)
    st = os.stat(folder)
    assert st.st_uid == os.getuid() and stat.S_IMODE(st.st_mode) == 0o700
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "gone"))
    assert ensure_runtime_dir() == folder
    # libwayland-client prints "XDG_RUNTIME_DIR is invalid" for any value not starting with "/": a
    # relative folder that exists (from this cwd) or an empty value is replaced too
    monkeypatch.chdir(tmp_path)
    (tmp_path / "run").mkdir()
    for value in ("run", "", "./run"):
        monkeypatch.setenv("XDG_RUNTIME_DIR", value)
        assert ensure_runtime_dir() == folder and os.environ["XDG_RUNTIME_DIR"] == folder


@pytest.mark.render
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed")
@pytest.mark.parametrize("runtime_dir", [None, "shots"])
def test_view_without_xdg_runtime_dir_prints_no_error(tmp_path, runtime_dir):
    if not SAMPLE.is_dir():
        pytest.skip("bundled sample not present")
    from meshlab_motion.vis.render import _Xvfb

    x = _Xvfb(640, 360, terminate=False)
    try:
        env = {k: v for k, v in os.environ.items() if k not in ("WAYLAND_DISPLAY", "XDG_RUNTIME_DIR")}
        env.update(DISPLAY=x.display, PYTHONPATH=str(ROOT))
        if runtime_dir is not None:  # set, but relative: libwayland-client calls it invalid
            (tmp_path / runtime_dir).mkdir()
            env["XDG_RUNTIME_DIR"] = runtime_dir
        r = subprocess.run([sys.executable, "-m", "meshlab_motion", "view", str(SAMPLE), "--frames", "4",
                            "--exit-after", "2", "--size", "320x160", "--screenshot-dir", str(tmp_path)],
                           capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    finally:
        x.stop()
    assert r.returncode == 0, r.stderr
    assert "XDG_RUNTIME_DIR" not in r.stderr and "error:" not in r.stderr, r.stderr
    assert "saved " in r.stderr  # it did run: a screenshot at exit


FAKE_PIP = """#!/usr/bin/env bash
echo "Collecting numpy"
sleep 1.5
echo "Collecting scipy"
echo "  Downloading scipy-1.14.whl (40 MB)"
sleep 1.5
echo "Installing collected packages: numpy, scipy"
sleep 1.5
exit "${FAKE_PIP_RC:-0}"
"""


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash not available")
@pytest.mark.parametrize("rc", [0, 1])
def test_bootstrap_says_what_pip_is_doing_while_it_runs(tmp_path, rc):
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    fake = venv / "bin" / "python"
    fake.write_text(FAKE_PIP)
    fake.chmod(0o755)
    script = ROOT / "scripts" / "bootstrap.sh"
    # the script's own functions, without running its set-up
    prog = (f'set -euo pipefail; eval "$(sed -n \'/^say()/p; /^die()/p; /^quiet_pip()/,/^}}/p\' {script})"; '
            f'VENV={venv}; quiet_pip install -e ".[dev]"')
    r = subprocess.run(["bash", "-c", prog], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PROGRESS_SECONDS": "1", "FAKE_PIP_RC": str(rc)})
    lines = [x for x in r.stderr.splitlines() if x.startswith("bootstrap: pip install:")]
    assert len(lines) >= 3, r.stderr  # one a second here, one every 15 s by default
    assert "packages collected" in lines[-1] and "now: Installing collected packages" in lines[-1]
    assert any("2 packages collected; now: Downloading scipy" in x for x in lines)
    if rc:
        assert r.returncode == 1 and "bootstrap: error: pip install -e .[dev] failed" in r.stderr
    else:
        assert r.returncode == 0


def test_decompress_and_info_help_say_what_each_does(capsys):
    # issue 15: `info --help` repeated decompress's description; decompress's -o said "OBJ frames" only
    texts = {}
    for cmd in ("decompress", "info"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        texts[cmd] = " ".join(capsys.readouterr().out.split())
    assert "rebuilds the frames" in texts["decompress"] and ".usdc" in texts["decompress"]
    assert "rebuilds" not in texts["info"] and "prints the header" in texts["info"]
