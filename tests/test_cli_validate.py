"""`meshlab-motion validate` and `clean`: summaries, JSON, one-line errors with exit status 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from meshlab_motion import exchange, summary
from meshlab_motion.cli import main

try:  # the tests folder is not a package (pytest puts it on sys.path)
    from test_io import animate, messy, octahedron, write_frames
except ImportError:  # pragma: no cover - if tests/ becomes a package
    from tests.test_io import animate, messy, octahedron, write_frames


def run_module(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, "-m", "meshlab_motion", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


@pytest.fixture
def seq(tmp_path):
    v, f = octahedron()
    write_frames(tmp_path / "seq", animate(v, 6), f)
    return tmp_path / "seq"


@pytest.fixture
def messy_seq(tmp_path):
    frames, faces = messy()
    write_frames(tmp_path / "messy", frames, faces)
    return tmp_path / "messy"


def test_validate_prints_summary(seq, capsys):
    assert main(["validate", str(seq)]) == 0
    out = capsys.readouterr().out
    assert "frames:   6  (1.obj, 2.obj, 3.obj, 4.obj, ..., 6.obj)" in out
    assert "vertices: 6" in out and "faces:    8" in out
    assert (
        "cleaning: 0 merged vertices, 0 unreferenced vertices, 0 degenerate faces, 0 duplicate faces" in out
    )


def test_validate_json_matches_library(messy_seq, capsys):
    assert main(["validate", str(messy_seq), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got == json.loads(json.dumps(summary.read_sequence_summary(str(messy_seq))))
    assert got["cleaning"]["merged_vertices"] == 1 and got["cleaning"]["duplicate_faces"] == 2
    assert got["cleaning"]["vertices_after"] == 7
    assert got["vertices"] == 9 and got["frames"] == 5
    topo = got["topology"]  # the extra face (8, 2, 5) hangs on edge 2-5: two boundary edges
    assert topo["connected_components"] == 1 and topo["boundary_edges"] == 2
    assert topo["non_manifold_edges"] == 1


def test_validate_frame_selection_and_file_list(seq, capsys):
    files = [str(seq / f"{k}.obj") for k in (10 - 4, 1, 2)]  # 6, 1, 2 -> natural order 1, 2, 6
    assert main(["validate", *files, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frame_order"] == ["1.obj", "2.obj", "6.obj"]
    assert main(["validate", str(seq), "--frames", "1:6:2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frame_order"] == ["2.obj", "4.obj", "6.obj"]


def one_error_line(capsys, code):
    assert code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("plant", "match"),
    [
        (lambda d: (d / "2.obj").write_text(""), "2.obj (frame 2): empty file"),
        (
            lambda d: (d / "3.obj").write_text((d / "3.obj").read_text().replace("f 3 2 5", "f 3 2 5 6")),
            "3.obj (frame 3): connectivity differs from 1.obj (frame 1): face 2 has 4 corners, expected 3",
        ),
        (
            lambda d: (d / "4.obj").write_text((d / "4.obj").read_text().replace("f 3 2 5", "f 3 2 9")),
            "4.obj (frame 4): face 2 (line 8) refers to vertex 9 but the file has 6 vertices",
        ),
        (
            lambda d: (d / "5.obj").write_text("v nan 0 0\n" + (d / "5.obj").read_text().split("\n", 1)[1]),
            "5.obj (frame 5): non-finite coordinate at vertex 1",
        ),
        (
            lambda d: (d / "6.obj").write_text("v 1 2 3\n" + (d / "6.obj").read_text()),
            "6.obj (frame 6): connectivity differs from 1.obj (frame 1): 7 vertices vs 6",
        ),
    ],
)
def test_validate_planted_problems(seq, capsys, plant, match):
    plant(seq)
    line = one_error_line(capsys, main(["validate", str(seq)]))
    assert line == f"meshlab-motion: error: {match}" or line.startswith(f"meshlab-motion: error: {match}")


def test_missing_folder_via_subprocess(tmp_path):
    r = run_module("validate", tmp_path / "absent")
    assert r.returncode == 2
    expected = f"meshlab-motion: error: {tmp_path / 'absent'}: no such folder or file"
    assert r.stderr.strip().splitlines() == [expected]
    assert r.stdout == ""


def test_faces_differ_via_subprocess(seq):
    p = seq / "3.obj"
    p.write_text(p.read_text().replace("f 4 2 6", "f 4 6 2"))
    r = run_module("validate", seq)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == (
        "meshlab-motion: error: 3.obj (frame 3): connectivity differs from 1.obj (frame 1): "
        "face 7 is (4, 6, 2), expected (4, 2, 6)"
    )


def test_empty_folder_message(tmp_path, capsys):
    (tmp_path / "e").mkdir()
    line = one_error_line(capsys, main(["validate", str(tmp_path / "e")]))
    assert line.endswith("e: folder holds no frame files (.obj, .off, .ply)")


def test_clean_writes_cleaned_frames(messy_seq, tmp_path, capsys):
    out = tmp_path / "clean"
    assert main(["clean", str(messy_seq), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert (
        "cleaned: 1 merged vertices, 1 unreferenced vertices, 1 degenerate faces, 2 duplicate faces" in text
    )
    back = exchange.load_sequence(out)
    assert (
        back.n_vertices == 7 and back.n_faces == 9 and back.names == exchange.load_sequence(messy_seq).names
    )
    assert back.cleaning.is_identity  # cleaning is idempotent
    np.testing.assert_array_equal(back.frames, exchange.load_sequence(messy_seq).frames)


def test_clean_refuses_input_folder_and_non_empty_output(messy_seq, tmp_path, capsys):
    before = sorted(p.name for p in messy_seq.iterdir())
    line = one_error_line(capsys, main(["clean", str(messy_seq), "-o", str(messy_seq), "--overwrite"]))
    assert "output folder is the input folder" in line
    assert sorted(p.name for p in messy_seq.iterdir()) == before
    out = tmp_path / "busy"
    out.mkdir()
    (out / "x.txt").write_text("keep")
    line = one_error_line(capsys, main(["clean", str(messy_seq), "-o", str(out)]))
    assert "not empty (use --overwrite" in line
    assert main(["clean", str(messy_seq), "-o", str(out), "--overwrite"]) == 0
    assert (out / "x.txt").read_text() == "keep" and (out / "1.obj").exists()


def test_clean_writes_nothing_when_a_frame_is_bad(messy_seq, tmp_path, capsys):
    (messy_seq / "4.obj").write_text("v 0 0 0\n")
    out = tmp_path / "never"
    line = one_error_line(capsys, main(["clean", str(messy_seq), "-o", str(out)]))
    assert "4.obj (frame 4): no faces" in line
    assert not out.exists() or not list(out.iterdir())
