"""No input is ever written, whatever the flags; no output replaced without --overwrite; side files named
after their own output; temporaries of killed processes cleaned by the next run; read-only folders refused
before any work, naming the user's path (``exchange.outputs``, ``exchange.atomic``)."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from meshes import grid, obj_text

from meshlab_motion import ParameterError
from meshlab_motion.cli import main
from meshlab_motion.exchange import atomic, check_outputs, input_files

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def frames(tmp_path) -> Path:
    """6 OBJ frames naming a material library beside them and one in a sibling folder (``../mat``)."""
    V, faces = grid(8, 6, unit=True)
    folder, mat = tmp_path / "frames", tmp_path / "mat"
    folder.mkdir()
    mat.mkdir()
    (folder / "local.mtl").write_text("newmtl a\nKd 1 0 0\n")
    (mat / "shared.mtl").write_text("newmtl b\nKd 0 1 0\n")
    for k in range(6):
        X = V.copy()
        X[:, 2] = 0.1 * np.sin(3 * X[:, 0] + 0.5 * k)
        text = obj_text(X, faces.tolist(), mtllib=("local.mtl", "../mat/shared.mtl"))
        (folder / f"f{k + 1:04d}.obj").write_text(text)
    return folder


def digest(folder: Path) -> dict:
    """Every file under ``folder`` (hidden ones included) with its SHA-256: what must not change."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def error_line(capsys, code) -> str:
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


# ------------------------------------------------------------------------------- inputs never written
def test_input_files_lists_frames_and_every_material_library(frames, tmp_path):
    files = input_files(frames)
    assert set(files) >= {*(frames.glob("*.obj")), frames / "local.mtl", tmp_path / "mat" / "shared.mtl"}


@pytest.mark.parametrize("overwrite", [False, True])
@pytest.mark.parametrize("spell", ["frame", "symlink", "dotdot", "hardlink", "mtl", "sibling_mtl"])
def test_no_output_of_compress_replaces_an_input(frames, tmp_path, capsys, spell, overwrite):
    target = {
        "frame": frames / "f0002.obj",
        "symlink": tmp_path / "link.obj",
        "dotdot": frames / ".." / "frames" / "f0003.obj",
        "hardlink": tmp_path / "hard.obj",
        "mtl": frames / "local.mtl",
        "sibling_mtl": frames / ".." / "mat" / "shared.mtl",
    }[spell]
    if spell == "symlink":
        target.symlink_to(frames / "f0001.obj")
    if spell == "hardlink":
        os.link(frames / "f0004.obj", target)
    before = {**digest(frames), **digest(tmp_path / "mat")}
    flags = ["--overwrite"] if overwrite else []
    for argv in (["-o", str(target)], ["-o", str(tmp_path / "a.mmc"), "--report", str(target)],
                 ["--reconstruct", str(tmp_path / "r"), "--report", str(target)]):
        line = error_line(capsys, main(["compress", str(frames), *argv, *flags, "-q"]))
        assert "output is an input file" in line and line.startswith(f"meshlab-motion: error: {target}")
    assert {**digest(frames), **digest(tmp_path / "mat")} == before  # not a byte, not a new file
    assert not (tmp_path / "a.mmc").exists() and not (tmp_path / "r").exists()


def test_report_equal_to_the_output_or_to_its_plot_is_refused(frames, tmp_path, capsys):
    out = tmp_path / "b.mmc"
    line = error_line(capsys, main(["compress", str(frames), "-o", str(out), "--report", str(out), "-q"]))
    assert "named twice as an output" in line
    rep = tmp_path / "r.json"
    line = error_line(capsys, main(["compress", str(frames), "-o", str(tmp_path / "r.json.per_frame_kg.png"),
                                    "--report", str(rep), "-q"]))
    assert "named twice" in line
    assert not out.exists() and not rep.exists()


def test_topology_mesh_and_its_material_are_inputs(tmp_path, capsys):
    src = ROOT / "tests" / "data" / "blender-cache"
    if not (src / "anim.pc2").is_file():
        pytest.skip("blender-cache fixture not present")
    work = tmp_path / "cache"
    shutil.copytree(src, work)
    before = digest(work)
    for target in ("rest.obj", "rest.mtl"):
        code = main(["compress", str(work / "anim.pc2"), "--topology", str(work / "rest.obj"),
                     "-o", str(work / target), "--overwrite", "-q"])
        assert "output is an input file" in error_line(capsys, code)
    assert digest(work) == before


def test_output_folders_never_hold_inputs(frames, tmp_path):
    with pytest.raises(ParameterError, match="output folder is the input folder"):
        check_outputs(folders=[frames], inputs=input_files(frames), overwrite=True)
    with pytest.raises(ParameterError, match="holds the input"):
        check_outputs(folders=[tmp_path], inputs=input_files(frames), overwrite=True)
    with pytest.raises(ParameterError, match="output folder is the input folder"):
        check_outputs(folders=[tmp_path / "mat"], inputs=input_files(frames), overwrite=True)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old.txt").write_text("x")
    with pytest.raises(ParameterError, match="not empty"):
        check_outputs(folders=[tmp_path / "out"], inputs=input_files(frames))
    assert check_outputs(folders=[tmp_path / "out"], inputs=input_files(frames), overwrite=True) == [
        tmp_path / "out"
    ]


def test_reconstruction_input_of_render_and_annotate_is_protected(frames, tmp_path, capsys):
    rec = tmp_path / "rec"
    shutil.copytree(frames, rec)
    before = digest(rec)
    for cmd in ("render", "annotate"):
        code = main([cmd, str(frames), str(rec), "-o", str(rec / ".." / "rec"), "--overwrite"])
        assert "output folder is the input folder" in error_line(capsys, code)
    assert digest(rec) == before


# ----------------------------------------------------------------------------- no silent overwrite
def test_render_and_report_refuse_an_existing_file_before_any_work(frames, tmp_path, capsys):
    gif = tmp_path / "horse.gif"
    gif.write_bytes(b"old")
    t = time.perf_counter()
    line = error_line(capsys, main(["render", str(frames), "-o", str(gif)]))
    assert line.endswith("horse.gif: file exists; pass --overwrite to replace it")
    assert time.perf_counter() - t < 5 and gif.read_bytes() == b"old"  # refused before the analysis
    gif.unlink()  # its plot alone still blocks it: a side file is an output like any other
    (tmp_path / "horse.gif.per_frame_kg.png").write_bytes(b"old plot")
    line = error_line(capsys, main(["render", str(frames), "-o", str(gif)]))
    assert line.endswith("horse.gif.per_frame_kg.png: file exists; pass --overwrite to replace it")
    rep = tmp_path / "horse.json"
    rep.write_text("{}")
    line = error_line(capsys, main(["compress", str(frames), "--report", str(rep), "-q"]))
    assert line.endswith("horse.json: file exists; pass --overwrite to replace it")
    assert rep.read_text() == "{}"


def test_side_outputs_are_named_after_their_own_output(tmp_path):
    from meshlab_motion.pipeline import render_plot_path as plot_path
    from meshlab_motion.pipeline import report_plot

    assert plot_path(tmp_path / "horse.gif") == tmp_path / "horse.gif.per_frame_kg.png"
    assert report_plot(tmp_path / "horse.json") == tmp_path / "horse.json.per_frame_kg.png"
    assert plot_path(tmp_path / "pngs") == tmp_path / "pngs" / "per_frame_kg.png"


def test_compress_report_writes_its_own_plot_and_refuses_it_existing(frames, tmp_path, capsys):
    rep = tmp_path / "horse.json"
    assert main(["compress", str(frames), "--report", str(rep), "-q"]) == 0
    assert (tmp_path / "horse.json.per_frame_kg.png").stat().st_size > 1000
    rep.unlink()  # the plot alone is still there: not replaced without --overwrite
    line = error_line(capsys, main(["compress", str(frames), "--report", str(rep), "-q"]))
    assert "horse.json.per_frame_kg.png: file exists" in line and not rep.exists()


# --------------------------------------------------------------------------------- temporary files
CHILD = """
import sys, time
from meshlab_motion.exchange.atomic import atomic_open
with atomic_open(sys.argv[1]) as fh:
    fh.write(b"partial")
    fh.flush()
    print("writing", flush=True)
    time.sleep(120)
"""


def _writer(out: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(out)], stdout=subprocess.PIPE, text=True, env=env)
    assert p.stdout.readline().strip() == "writing"
    return p


def _temps(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}{atomic.TEMP_TAG}*"))


def test_temporaries_say_whose_they_are_and_a_killed_writers_are_cleaned_by_the_next_run(tmp_path):
    out = tmp_path / "anim.mmc"
    killed = _writer(out)
    (tmp, ) = _temps(out)
    assert tmp.name.startswith(".anim.mmc~meshlab-motion-") and tmp.name.endswith(".tmp")
    assert atomic.temp_name_info(tmp.name)[:2] == ("anim.mmc", killed.pid)
    killed.kill()  # kill -9: nothing of the child's own cleanup runs
    killed.wait()
    assert _temps(out) == [tmp]
    live = _writer(out)  # a writer still running: its temporary is not ours to remove
    try:
        live_tmp = [t for t in _temps(out) if t != tmp]
        atomic.atomic_write_bytes(out, b"done")
        assert out.read_bytes() == b"done"
        assert _temps(out) == live_tmp  # the dead one's removed, the live one's kept
    finally:
        live.kill()
        live.wait()
    other = tmp_path / ".other.mmc~meshlab-motion-1@x-abc.tmp"  # another output's: left alone
    other.write_bytes(b"")
    atomic.atomic_write_bytes(out, b"again")
    assert other.exists()


def test_compress_after_a_killed_compress_leaves_no_temporary(tmp_path):
    sample = ROOT / "samples" / "creature"
    if not sample.is_dir():
        pytest.skip("bundled sample not present")
    out = tmp_path / "c.mmc"
    dead = _writer(out)
    dead.kill()
    dead.wait()
    assert len(_temps(out)) == 1
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "compress", str(sample), "--frames", "6",
                        "-o", str(out), "-q"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert _temps(out) == [] and out.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["c.mmc"]


def test_kill_9_during_a_real_compress_then_the_next_run_leaves_no_temporary(tmp_path):
    sample = ROOT / "samples" / "creature"
    if not sample.is_dir():
        pytest.skip("bundled sample not present")
    out = tmp_path / "c.mmc"
    cmd = [sys.executable, "-m", "meshlab_motion", "compress", str(sample), "-o", str(out),
           "--fragment-frames", "5", "--target-kg", "0.1", "-q"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t = time.monotonic()
        while not _temps(out) and p.poll() is None and time.monotonic() - t < 240:
            time.sleep(0.02)
        assert p.poll() is None, "compress ended before its temporary file was seen"
    finally:
        p.kill()  # SIGKILL: mid-write
        p.wait()
    (tmp,) = _temps(out)
    assert atomic.temp_name_info(tmp.name)[1] == p.pid and not out.exists()
    r = subprocess.run(cmd[:-5] + ["-q"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert [q.name for q in tmp_path.iterdir()] == ["c.mmc"]


def test_an_error_creating_the_temporary_names_the_users_path(tmp_path, monkeypatch):
    def refuse(*args, dir=None, **kw):
        raise PermissionError(13, "Permission denied", os.path.join(dir, ".x.mmc~meshlab-motion-1@h-abc.tmp"))

    monkeypatch.setattr(atomic.tempfile, "mkstemp", refuse)
    with pytest.raises(PermissionError) as info:
        atomic.atomic_write_bytes(tmp_path / "x.mmc", b"1")
    assert info.value.filename == str(tmp_path / "x.mmc")


# ------------------------------------------------------------------------------- read-only folders
def _without_root(cmd: list) -> list:
    """``cmd`` run so that ``chmod`` holds: as ``nobody`` (``setpriv``) when the tests run as root, who
    writes into a 0555 folder."""
    if os.geteuid() != 0:
        return cmd
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: a read-only folder cannot be made")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]


@pytest.fixture
def shared_dir():
    """A folder outside root's 0700 pytest tree, so that ``nobody`` can reach it."""
    d = Path(tempfile.mkdtemp(prefix="mm-outputs-"))
    d.chmod(0o777)
    yield d
    for p in [d, *d.rglob("*")]:
        if p.is_dir():
            p.chmod(0o777)
    shutil.rmtree(d)


def test_report_into_a_read_only_folder_writes_nothing_and_exits_2(frames, shared_dir):
    src = shared_dir / "frames"
    shutil.copytree(frames, src)
    shutil.copytree(frames.parent / "mat", shared_dir / "mat")
    ro = shared_dir / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    for p in [shared_dir, *shared_dir.rglob("*")]:
        if p != ro:
            p.chmod(0o777 if p.is_dir() else 0o666)
    out = shared_dir / "a.mmc"
    cmd = [sys.executable, "-m", "meshlab_motion", "compress", str(src), "-o", str(out), "--report",
           str(ro / "r.json"), "-q"]
    r = subprocess.run(_without_root(cmd), capture_output=True, text=True, timeout=300, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (
        f"meshlab-motion: error: {ro / 'r.json'}: cannot write into {ro} (permission denied or read-only)"
    )
    assert not out.exists() and list(ro.iterdir()) == []
    assert not [p for p in shared_dir.iterdir() if p.name.startswith(".")]  # no temporary either


def test_writing_into_a_read_only_folder_names_the_users_file(shared_dir):
    ro = shared_dir / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    code = ("import sys\nfrom meshlab_motion.exchange.atomic import atomic_write_bytes\n"
            "try:\n    atomic_write_bytes(sys.argv[1], b'x')\n"
            "except PermissionError as e:\n    print(e.filename)\n")
    r = subprocess.run(_without_root([sys.executable, "-c", code, str(ro / "x.mmc")]), capture_output=True,
                       text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.stdout.strip() == str(ro / "x.mmc"), r.stderr
    assert list(ro.iterdir()) == []


def test_a_failed_write_leaves_no_folder_it_created(tmp_path):
    out = tmp_path / "new" / "deeper"
    with pytest.raises(RuntimeError, match="half way"), atomic.AtomicFiles(out) as files:
        files.write("0001.obj", "v 0 0 0\n")
        files.write("sub/0002.obj", "v 0 0 0\n")
        raise RuntimeError("half way")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError, match="cut"), atomic.atomic_open(tmp_path / "a" / "b.mmc") as fh:
        fh.write(b"x")
        raise RuntimeError("cut")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "kept").mkdir()  # a folder that was there before stays
    with pytest.raises(RuntimeError), atomic.AtomicFiles(tmp_path / "kept") as files:
        files.write("x.obj", "v\n")
        raise RuntimeError
    assert [p.name for p in tmp_path.iterdir()] == ["kept"]


def test_names_of_ours_never_replace_a_file(tmp_path):
    from meshlab_motion.exchange import outputs

    shot = tmp_path / "meshlab-motion-0003-error.png"
    assert outputs.free_name(shot) == shot
    shot.write_bytes(b"earlier")
    (tmp_path / "meshlab-motion-0003-error-2.png").write_bytes(b"earlier")
    assert outputs.free_name(shot) == tmp_path / "meshlab-motion-0003-error-3.png"


def test_the_windows_screenshot_refuses_an_existing_file(tmp_path):
    from meshlab_motion.vis.gui.script import parse
    from meshlab_motion.vis.gui.state import GuiState

    st = GuiState()
    shots = []
    st.screenshot_hook = shots.append
    old = tmp_path / "shot.png"
    old.write_bytes(b"old")
    with pytest.raises(ParameterError, match="shot.png: file exists; pass --overwrite"):
        st.screenshot(old)
    assert st.screenshot(old, overwrite=True) == f"saved screenshot {old}" and shots == [old]
    (step,) = parse(f"screenshot {old} overwrite")
    assert step.kwargs == {"overwrite": True}


def test_batch_still_reports_a_bad_sequence_of_a_library_as_a_row(tmp_path, frames, capsys):
    lib = tmp_path / "lib"
    lib.mkdir()
    shutil.copytree(frames, lib / "good")
    (lib / "empty").mkdir()  # no frames: its row fails, the others are compressed
    (lib / "empty" / "notes.txt").write_text("x")
    assert main(["batch", str(lib), "-o", str(tmp_path / "out")]) in (0, 1)
    err = capsys.readouterr()
    assert (tmp_path / "out" / "good.mmc").is_file() and "FAILED" in err.out
    code = main(["batch", str(lib), "-o", str(lib / "empty")])  # still never into a sequence's folder
    assert "output folder is the input folder" in error_line(capsys, code)
