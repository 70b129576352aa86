"""The ``compress`` command: outputs in the input's order, the report, errors and exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import exchange
from meshlab_motion.cli import main


def read_objs(folder: Path):
    names = sorted(p.name for p in folder.glob("*.obj"))
    frames, faces = [], None
    for n in names:
        v, f = [], []
        for line in (folder / n).read_text().splitlines():
            if line.startswith("v "):
                v.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                f.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
        frames.append(v)
        faces = f if faces is None else faces
    return names, np.array(frames), np.array(faces)


def kg(A, B):
    return 100 * np.linalg.norm(A - B) / np.linalg.norm(A - A.mean(axis=1, keepdims=True))


@pytest.fixture
def sheet(tmp_path) -> Path:
    """20 frames of a waving sheet, plus one vertex in no face (removed by cleaning, restored on write)."""
    V, faces = grid(16, 12, unit=True)
    F = 20
    t = np.linspace(0, 2 * np.pi, F)[:, None]
    X = np.repeat(V[None], F, axis=0)
    X[..., 2] = 0.2 * np.sin(3 * V[None, :, 0] + t) * V[None, :, 1]
    X = np.concatenate([X, np.full((F, 1, 3), 0.5)], axis=1)  # unreferenced vertex
    folder = tmp_path / "sheet"
    exchange.write_obj_sequence(folder, X, faces, [f"{k + 1}.obj" for k in range(F)])
    return folder


def test_compress_writes_frames_and_report(sheet, tmp_path, capsys):
    out, rep = tmp_path / "out", tmp_path / "r.json"
    argv = [str(sheet), "--clusters", "2", "--segments", "3", "--factor", "90"]
    code = main(["compress", *argv, "--reconstruct", str(out), "--report", str(rep)])
    assert code == 0
    r = json.loads(rep.read_text())
    for key in (
        "frames",
        "vertices",
        "faces",
        "clusters",
        "segments",
        "kg_error",
        "rmse",
        "max_error",
        "per_frame_kg",
        "seconds",
    ):
        assert key in r
    assert r["frames"] == 20 and len(r["per_frame_kg"]) == 20 and len(r["clusters"]) == 2
    names_in, A, faces_in = read_objs(sheet)
    names_out, B, faces_out = read_objs(out)
    assert names_out == names_in
    np.testing.assert_array_equal(faces_out, faces_in)
    assert B.shape == A.shape  # the unreferenced vertex is written back in place
    np.testing.assert_array_equal(B[:, -1], A[:, -1])
    assert kg(A, B) == pytest.approx(r["kg_error"], rel=1e-6)
    summary = capsys.readouterr().out
    assert "KG error" in summary and "wrote 20 frames" in summary


def test_factor_zero_is_exact_through_files(sheet, tmp_path):
    out = tmp_path / "out0"
    code = main(
        ["compress", str(sheet), "-S", "3", "-K", "4", "--factor", "0", "--reconstruct", str(out), "-q"]
    )
    assert code == 0
    _, A, _ = read_objs(sheet)
    _, B, _ = read_objs(out)
    assert kg(A, B) < 1e-6


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--clusters", "21"], "larger than the number of frames"),
        (["--segments", "100000"], "larger than the number of vertices"),
        (["--alpha", "1.2"], "alpha"),
        (["--factor", "99.9"], "factor"),
        (["--factor", "-5"], "factor"),
        (["--max-segment-vertices", "0"], "max_segment_vertices"),
    ],
)
def test_bad_parameters_exit_2_with_one_line(sheet, args, match, capsys):
    assert main(["compress", str(sheet), *args, "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_output_folder_rules(sheet, tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["compress", str(sheet), "-S", "1", "-K", "2", "--reconstruct", str(out), "-q"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (
        main(["compress", str(sheet), "-S", "1", "-K", "2", "--reconstruct", str(out), "-q", "--overwrite"])
        == 0
    )
    assert len(list(out.glob("*.obj"))) == 20
    assert main(["compress", str(sheet), "-S", "1", "-K", "2", "--reconstruct", str(sheet), "-q"]) == 2


def test_same_seed_same_report(sheet, tmp_path):
    reps = []
    for k in range(2):
        rep = tmp_path / f"r{k}.json"
        argv = ["compress", str(sheet), "-S", "3", "-K", "5", "--temporal", "kmeans", "--seed", "3"]
        assert main([*argv, "--report", str(rep), "-q"]) == 0
        r = json.loads(rep.read_text())
        reps.append((r["clusters"], r["segments"], r["kg_error"]))
    assert reps[0] == reps[1]


@pytest.mark.realdata
def test_horse_frames_subset(horse_dir, tmp_path):
    out, rep = tmp_path / "h", tmp_path / "h.json"
    argv = ["compress", str(horse_dir), "--frames", "0:48:6", "-S", "2", "-K", "8", "--factor", "90"]
    assert main([*argv, "--reconstruct", str(out), "--report", str(rep), "-q"]) == 0
    r = json.loads(rep.read_text())
    assert r["frames"] == 8 and r["vertices"] == 8431
    names = sorted(p.name for p in out.glob("*.obj"))
    assert names == [f"{k:04d}.obj" for k in range(1, 49, 6)]
    assert 0.1 < r["kg_error"] < 10


def test_shared_segments_flag(sheet, tmp_path):
    rep = tmp_path / "s.json"
    argv = ["compress", str(sheet), "-S", "3", "-K", "3", "--shared-segments", "--report", str(rep), "-q"]
    assert main(argv) == 0
    r = json.loads(rep.read_text())
    assert r["params"]["shared_segments"] is True
    assert r["segments"][0] == r["segments"][1] == r["segments"][2]


def test_file_mode_reports_and_writes_the_decoded_file(sheet, tmp_path, capsys):
    """With -o, --reconstruct and every error figure of the report are those of the decoded file."""
    from meshlab_motion import codec
    from meshlab_motion.cli.compress import FILE_DEFAULTS

    assert FILE_DEFAULTS == codec.RECOMMENDED_PARAMS
    mmc, out, rep = tmp_path / "a.mmc", tmp_path / "rec", tmp_path / "r.json"
    argv = ["compress", str(sheet), "-o", str(mmc), "--quality", "8", "--reconstruct", str(out)]
    assert main([*argv, "--report", str(rep)]) == 0
    report = json.loads(rep.read_text())
    assert report["errors_of"] == "decoded file"
    assert report["params"]["clusters"] == 1 and report["params"]["segments"] == 1  # file defaults
    assert report["kg_error"] == pytest.approx(report["file"]["kg_error"], rel=1e-12)
    _, A, _ = read_objs(sheet)
    _, B, _ = read_objs(out)
    assert kg(A, B) == pytest.approx(report["kg_error"], rel=1e-3)
    dec = tmp_path / "dec"
    assert main(["decompress", str(mmc), "-o", str(dec)]) == 0
    np.testing.assert_allclose(read_objs(dec)[1], B, atol=1e-12)
    assert "decoded file: KG error" in capsys.readouterr().out
    # an existing file is not replaced without --overwrite; explicit -S/-K win over the file defaults
    assert main([*argv, "--overwrite", "-S", "2", "-K", "2", "--report", str(rep)]) == 0
    assert json.loads(rep.read_text())["params"]["clusters"] == 2
    capsys.readouterr()
    assert main(["compress", str(sheet), "-o", str(mmc)]) == 2
    assert "file exists" in capsys.readouterr().err


def test_frames_read_are_reported_for_the_progress_bar(sheet):
    """``load_progress(done, total)`` is called once per frame file read, ending at the frame count."""
    from meshlab_motion import pipeline

    calls = []
    res = pipeline.compress(sheet, load_progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k + 1, 20) for k in range(20)] and res.anim.n_frames == 20


def _oriented(faces) -> set:
    """The oriented triangles of ``faces``, each rotated to start at its least index."""
    f = np.asarray(faces)
    r = np.argmin(f, axis=1)[:, None]
    return {tuple(t) for t in f[np.arange(len(f))[:, None], (np.arange(3)[None, :] + r) % 3]}


def test_face_order_any_writes_the_same_triangles_in_the_decoders_order(sheet, tmp_path, capsys):
    rng = np.random.default_rng(4)  # a shuffled face order: what "any" saves
    V, faces = grid(16, 12, unit=True)
    names, X, _ = read_objs(sheet)
    faces = faces[rng.permutation(len(faces))]
    shuffled = tmp_path / "shuffled"
    exchange.write_obj_sequence(shuffled, X, faces, names)
    sizes = {}
    for order in ("keep", "any"):
        mmc, dec, rep = tmp_path / f"{order}.mmc", tmp_path / f"dec-{order}", tmp_path / f"{order}.json"
        argv = ["compress", str(shuffled), "-o", str(mmc), "--quality", "8", "--face-order", order]
        assert main([*argv, "--report", str(rep)]) == 0
        out = capsys.readouterr().out
        f = json.loads(rep.read_text())["file"]
        assert f["face_order"]["used"] == order
        sizes[order] = f["bytes_by_section"]["connectivity"]
        if order == "keep":
            assert f"--face-order any: {f['face_order']['any_would_be']}" in out
        else:
            assert "face order: the decoder's traversal order" in out
        assert main(["decompress", str(mmc), "-o", str(dec)]) == 0
        _, Y, g = read_objs(dec)
        assert len(g) == len(faces) and _oriented(g) == _oriented(faces)
        assert np.array_equal(g, faces) == (order == "keep")
        assert kg(X, Y) < 1.0 and Y.shape == X.shape  # the vertex order is kept (the unused vertex too)
    assert sizes["any"] < sizes["keep"] / 2


def test_face_order_any_is_not_applied_to_polygons(tmp_path, capsys):
    src = Path(__file__).parent / "data" / "blender-quads"
    mmc, rep = tmp_path / "q.mmc", tmp_path / "q.json"
    argv = ["compress", str(src), "-o", str(mmc), "--quality", "6", "--face-order", "any"]
    assert main([*argv, "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    assert "face order: kept, --face-order any not applied (the faces carry polygons" in out
    assert json.loads(rep.read_text())["file"]["face_order"]["used"] == "keep"
    with pytest.raises(SystemExit) as exc:  # argparse: one line, status 2
        main(["compress", str(src), "-o", str(mmc), "--face-order", "random", "--overwrite"])
    assert exc.value.code == 2 and "invalid choice: 'random'" in capsys.readouterr().err
