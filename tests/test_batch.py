"""``batch``: a library of sequences -> one .mmc each, a summary, bad sequences reported, any engine."""

from __future__ import annotations

import json

import numpy as np
import pytest
from meshes import write_wave

from meshlab_motion import batch, codec, exchange
from meshlab_motion.cli import main


@pytest.fixture
def library(tmp_path):
    lib = tmp_path / "lib"
    write_wave(lib / "wave", nx=12, ny=10, n_frames=12)
    write_wave(lib / "fast", nx=9, ny=8, n_frames=10, speed=3.0)
    bad = lib / "broken"  # frame 2 has a vertex more: connectivity not shared
    write_wave(bad, nx=6, ny=5, n_frames=3)
    (bad / "2.obj").write_text((bad / "2.obj").read_text() + "v 0 0 0\n")
    return lib


def test_batch_compresses_good_sequences_and_reports_the_bad_one(library, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["batch", str(library), "-o", str(out), "--quality", "9"])
    assert rc == 1  # one sequence failed
    table = capsys.readouterr().out
    assert "2 of 3 sequences compressed, 1 failed" in table
    assert "broken" in table and "FAILED: 2.obj (frame 2): connectivity differs" in table
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["name"]: r for r in summary["sequences"]}
    assert set(rows) == {"broken", "fast", "wave"} and summary["failed"] == 1
    for name, n_frames, n_vertices in (("wave", 12, 120), ("fast", 10, 72)):
        row = rows[name]
        assert row["status"] == "ok" and row["frames"] == n_frames and row["vertices"] == n_vertices
        data = (out / f"{name}.mmc").read_bytes()
        assert row["bytes"] == len(data)
        dec = codec.decode_bytes(data)
        src = exchange.load_sequence(library / name)
        kg = 100 * np.linalg.norm(src.frames - dec.animation.frames) / np.linalg.norm(
            src.frames - src.frames.mean(axis=1, keepdims=True)
        )
        assert row["kg_error"] == pytest.approx(kg, rel=1e-9)
    assert not (out / "broken.mmc").exists()


def test_batch_all_good_exits_0_and_refuses_to_overwrite(library, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["batch", str(library / "wave"), str(library / "fast"), "-o", str(out), "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["fast.mmc", "summary.json", "wave.mmc"]
    capsys.readouterr()
    assert main(["batch", str(library / "wave"), "-o", str(out)]) == 2
    assert "wave.mmc: file exists; pass --overwrite" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, match",
    [
        (["batch", "nowhere", "-o", "OUT"], "nowhere: no such folder or file"),
        (["batch", "LIB", "-o", "OUT", "--workers", "0"], "workers must be an integer >= 1"),
        (["batch", "LIB", "-o", "OUT", "--clusters", "0"], "clusters must be >= 1"),
    ],
)
def test_batch_bad_calls_exit_2(library, tmp_path, capsys, argv, match):
    argv = [a.replace("LIB", str(library)).replace("OUT", str(tmp_path / "o")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_find_sequences_names_and_collisions(tmp_path):
    write_wave(tmp_path / "a" / "run", n_frames=3)
    write_wave(tmp_path / "b" / "run", n_frames=3)
    write_wave(tmp_path / "b" / "walk", n_frames=3)
    seqs = batch.find_sequences([tmp_path / "a", tmp_path / "b"])
    assert [n for n, _ in seqs] == ["a__run", "b__run", "walk"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no frame files, sequence folders or animation files"):
        batch.find_sequences([tmp_path / "empty"])


def _bytes(folder, name):
    return (folder / f"{name}.mmc").read_bytes()


@pytest.mark.slow
def test_files_identical_for_1_and_2_workers_and_dask(library, tmp_path):
    good = [library / "wave", library / "fast"]
    one = batch.batch(good, tmp_path / "w1", options=codec.EncodeOptions(quality=9))
    two = batch.batch(good, tmp_path / "w2", options=codec.EncodeOptions(quality=9), workers=2)
    assert one["ok"] == two["ok"] == 2
    for name in ("wave", "fast"):
        assert _bytes(tmp_path / "w1", name) == _bytes(tmp_path / "w2", name)
    distributed = pytest.importorskip("distributed", reason="Dask distributed not installed (extra [dask])")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:
        dk = batch.batch(good, tmp_path / "dk", options=codec.EncodeOptions(quality=9), scheduler=client)
    assert dk["ok"] == 2
    for name in ("wave", "fast"):
        assert _bytes(tmp_path / "w1", name) == _bytes(tmp_path / "dk", name)
