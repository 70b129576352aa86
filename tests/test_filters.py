"""Each filters/ script: --help, a real run on a few frames of the bundled sample (and on real data when
present), and the CLI's refusals (an input's folder as output, bad fields) in one line."""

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
FILTERS = ROOT / "filters"
SCRIPTS = ("preprocess", "inspect_errors", "export_meshlab")


@pytest.fixture
def sample_dir() -> Path:
    path = ROOT / "samples" / "creature"
    if not path.is_dir():
        pytest.skip(f"bundled sample not present at {path}")
    return path


def run(script: str, *args, timeout: float = 300, env=None):
    return subprocess.run(
        [sys.executable, str(FILTERS / f"{script}.py"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


@pytest.mark.parametrize("script", SCRIPTS)
def test_help(script):
    r = run(script, "--help", timeout=60)
    assert r.returncode == 0, r.stderr
    assert f"python filters/{script}.py" in r.stdout and "-o" in r.stdout
    # the shared input arguments (the CLI's): frame selection and the one-file format options
    assert all(flag in r.stdout for flag in ("--frames", "--max-vertices", "--prim", "--topology"))


def messy_copy(sample_dir: Path, dest: Path, n: int = 3) -> Path:
    """The first n sample frames with one unreferenced vertex appended and one face repeated."""
    dest.mkdir()
    for src in sorted(sample_dir.glob("*.obj"))[:n]:
        lines = src.read_text().splitlines()
        first_face = next(ln for ln in lines if ln.startswith("f "))
        (dest / src.name).write_text("\n".join([*lines, "v 0 0 0", first_face]) + "\n")
    return dest


def test_preprocess_cleans_and_summarises(tmp_path, sample_dir):
    messy = messy_copy(sample_dir, tmp_path / "messy")
    r = run("preprocess", messy, "-o", tmp_path / "clean")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "clean" / "summary.json").read_text())
    assert summary["frames"] == 3
    assert summary["cleaning"]["unreferenced_vertices"] == 1
    assert summary["cleaning"]["duplicate_faces"] == 1
    # MeshLab's own filters on frame 1 find the same repeated face and the unreferenced vertex
    assert summary["meshlab_frame1"]["duplicate_faces"] == 1
    assert summary["meshlab_frame1"]["unreferenced_vertices"] == 1
    from meshlab_motion import exchange, summary

    cleaned = exchange.load_sequence(tmp_path / "clean")
    original = exchange.load_sequence(sample_dir, frames=3)
    assert cleaned.names == original.names
    np.testing.assert_allclose(cleaned.frames, original.frames, atol=1e-9)
    assert cleaned.n_faces == original.n_faces


def test_preprocess_rejects_a_broken_set_in_one_line(tmp_path, sample_dir):
    bad = messy_copy(sample_dir, tmp_path / "bad")
    victim = sorted(bad.glob("*.obj"))[1]
    text = victim.read_text().splitlines()
    victim.write_text("\n".join(ln for ln in text if not ln.startswith("f ")) + "\n")
    r = run("preprocess", bad, "-o", tmp_path / "out")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("preprocess: error:") and victim.name in lines[0]


@pytest.mark.render
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed")
def test_inspect_errors_renders_heatmaps_and_the_plot(tmp_path, sample_dir):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    r = run("inspect_errors", sample_dir, "-o", tmp_path / "ins", "--frames", 4, "--size", "320x160", env=env)
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / "ins" / "error").glob("*.png"))
    assert [p.name for p in pngs] == ["0001.png", "0002.png", "0003.png", "0004.png"]
    import imageio.v2 as imageio

    img = imageio.imread(pngs[0])
    assert img.shape == (160 + 26 + 46, 320, 3)
    assert (img[26:186] != 255).any(axis=-1).mean() > 0.02
    assert (tmp_path / "ins" / "per_frame_kg.png").stat().st_size > 1000
    rep = json.loads((tmp_path / "ins" / "errors.json").read_text())
    assert len(rep["per_frame_kg"]) == 4 and rep["kg_error"] > 0
    # MeshLab's Hausdorff distance (vertex to surface) never exceeds our vertex-to-vertex error
    hd = [h["max"] for h in rep["meshlab_hausdorff"]]
    assert all(0 < h <= e * (1 + 1e-5) for h, e in zip(hd, rep["max_vertex_error"], strict=True))


def test_export_meshlab_quality_is_the_error_field(tmp_path, sample_dir):
    pymeshlab = pytest.importorskip("pymeshlab")
    r = run("export_meshlab", sample_dir, "-o", tmp_path / "exp", "--frames", 4, "--fields", "error,cluster")
    assert r.returncode == 0, r.stderr
    from meshlab_motion.pipeline import inspect as inspect_sequence
    from meshlab_motion.sequence import restore_input_field

    ins = inspect_sequence(sample_dir, frames=4)
    err = restore_input_field(ins.fields["error"], ins.anim.cleaning)
    ms = pymeshlab.MeshSet()
    ms.load_project(str(tmp_path / "exp" / "error.mlp"))
    assert ms.mesh_number() == 4
    for i in range(4):
        ms.set_current_mesh(i)
        np.testing.assert_allclose(ms.current_mesh().vertex_scalar_array(), err[i], rtol=1e-12)  # doubles
    assert not (tmp_path / "exp" / "torsion").exists()
    r = run("export_meshlab", sample_dir, "-o", tmp_path / "exp2", "--fields", "heat")
    assert r.returncode == 2 and "fields must be among" in r.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_an_input_folder_is_refused_as_output(tmp_path, sample_dir, script):
    frames = tmp_path / "frames"
    shutil.copytree(sample_dir, frames)
    before = sorted(p.name for p in frames.iterdir())
    r = run(script, frames, "-o", frames, "--overwrite", "--frames", 3)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0] == f"{script}: error: {frames}: output folder is the input folder; choose another one"
    )
    assert sorted(p.name for p in frames.iterdir()) == before


def test_preprocess_one_file_input_to_one_file_output(tmp_path):
    pytest.importorskip("pxr")
    src = ROOT / "tests" / "data" / "blender-usd" / "anim.usdc"
    if not src.exists():
        pytest.skip("Blender USD fixture not present")
    r = run("preprocess", src, "-o", tmp_path / "clean.usda", "--frames", "0:10:2")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "clean.usda.summary.json").read_text())
    assert summary["frames"] == 5
    from meshlab_motion import exchange

    back = exchange.load_sequence(tmp_path / "clean.usda")
    orig = exchange.load_sequence(src, frames="0:10:2")
    assert back.n_frames == 5 and back.n_vertices == orig.n_vertices
    np.testing.assert_allclose(back.frames, orig.frames, atol=1e-6)
    r = run("preprocess", src, "-o", src.parent, "--overwrite")
    assert r.returncode == 2 and "output folder is the input folder" in r.stderr


def test_export_meshlab_colours_are_meshlabs_on_the_fixed_scale(tmp_path, sample_dir):
    pymeshlab = pytest.importorskip("pymeshlab")
    r = run("export_meshlab", sample_dir, "-o", tmp_path / "exp", "--frames", 3, "--fields", "error")
    assert r.returncode == 0, r.stderr
    from meshlab_motion.pipeline import inspect as inspect_sequence

    ins = inspect_sequence(sample_dir, frames=3)
    sc = ins.scales["error"]
    ms = pymeshlab.MeshSet()
    ms.load_project(str(tmp_path / "exp" / "error.mlp"))
    for i in range(3):
        ms.set_current_mesh(i)
        m = ms.current_mesh()
        ref = pymeshlab.MeshSet()
        ref.add_mesh(
            pymeshlab.Mesh(
                vertex_matrix=m.vertex_matrix(),
                face_matrix=m.face_matrix(),
                v_scalar_array=m.vertex_scalar_array(),
            ),
            "ref",
        )
        ref.compute_color_from_scalar_per_vertex(minval=sc.lo, maxval=sc.hi, colormap="Turbo")
        np.testing.assert_allclose(
            m.vertex_color_matrix(), ref.current_mesh().vertex_color_matrix(), atol=1 / 255
        )
    assert (tmp_path / "exp" / "recolor_error.mlx").is_file() and (tmp_path / "exp" / "all_fields").is_dir()


@pytest.mark.slow
@pytest.mark.realdata
def test_filters_on_real_data(tmp_path, horse_dir):
    r = run("preprocess", horse_dir, "-o", tmp_path / "clean", "--frames", 8)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "clean" / "summary.json").read_text())
    assert summary["frames"] == 8 and summary["vertices"] == 8431
    assert len(list((tmp_path / "clean").glob("*.obj"))) == 8
    r = run("export_meshlab", horse_dir, "-o", tmp_path / "exp", "--frames", 8, "--fields", "error")
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "exp" / "error").glob("*.ply"))) == 8
    r = run("export_meshlab", horse_dir, "-o", horse_dir, "--overwrite")
    assert r.returncode == 2 and "output folder is the input folder" in r.stderr


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.render
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb not installed")
def test_inspect_errors_on_real_data(tmp_path, horse_dir):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    r = run("inspect_errors", horse_dir, "-o", tmp_path / "ins", "--frames", 6, "--size", "240x120", env=env)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "ins" / "errors.json").read_text())
    assert len(rep["per_frame_kg"]) == 6 and len(list((tmp_path / "ins" / "error").glob("*.png"))) == 6
    assert all(
        h["max"] <= e * (1 + 1e-5)
        for h, e in zip(rep["meshlab_hausdorff"], rep["max_vertex_error"], strict=True)
    )


def _load_filter(script: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"filters_{script}", FILTERS / f"{script}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("script", ["inspect_errors", "export_meshlab"])
def test_the_reconstruction_is_the_second_positional_as_in_the_cli(script, monkeypatch, capsys):
    """INPUT [RECONSTRUCTION] as ``view``/``render``/``annotate`` take them (one definition:
    ``cli.args.add_shown_input_arguments``); the old ``-r`` is a hidden alias with one deprecation line;
    both at once is a one-line usage error."""
    module = _load_filter(script)
    seen = []
    monkeypatch.setattr(module, "run", lambda args: seen.append((args.input, args.reconstruction)) or 0)
    assert module.main(["frames/", "anim.mmc", "-o", "out"]) == 0
    assert module.main(["frames/", "-o", "out"]) == 0
    assert capsys.readouterr().err == ""
    assert module.main(["frames/", "-o", "out", "-r", "anim.mmc"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"{script}: warning: -r RECONSTRUCTION is deprecated: give it as the second argument "
                   "(INPUT RECONSTRUCTION, as meshlab-motion view takes it)"]
    assert seen == [("frames/", "anim.mmc"), ("frames/", None), ("frames/", "anim.mmc")]
    with pytest.raises(SystemExit) as exc:
        module.main(["frames/", "a.mmc", "-o", "out", "-r", "b.mmc"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "RECONSTRUCTION given twice ('a.mmc' and -r 'b.mmc')" in err[0]
    out = _load_filter(script).parser().format_help()
    assert "INPUT [RECONSTRUCTION]" in out and "--reconstruction" not in out  # the alias is hidden
