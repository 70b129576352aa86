"""Streaming compress (issue 10, bounded memory): frames parsed once into a FrameStore on disk, coded
and checked fragment by fragment; same file and figures as the in-memory path."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from meshes import grid, write_wave

from meshlab_motion import exchange, metrics, pipeline
from meshlab_motion.codec import EncodeOptions
from meshlab_motion.errors import SequenceError
from meshlab_motion.exchange.store import COLUMN_CHUNK, FrameStore
from meshlab_motion.sequence import FrameSource

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"


def welded_sheet(folder: Path, n_frames: int = 9) -> Path:
    """A waving sheet whose OBJ frames also hold a duplicate of vertex 1 (welded by the cleaning), an
    unreferenced vertex and a degenerate face."""
    V, faces = grid(6, 5, unit=True)
    n = V.shape[0]
    t = np.linspace(0, 2 * np.pi, n_frames)[:, None]
    X = np.repeat(V[None], n_frames, axis=0)
    X[..., 2] = 0.2 * np.sin(3 * V[None, :, 0] + t) * V[None, :, 1]
    extra = np.concatenate([X[:, :1], X[:, :1] + 5.0], axis=1)  # vertex n = copy of 0, n + 1 = loose
    X = np.concatenate([X, extra], axis=1)
    F = np.concatenate([faces, [[n, 1, 7], [2, 2, 3]]])  # the copy used by a face; a degenerate face
    exchange.write_obj_sequence(folder, X, F, [f"s{k + 1:03d}.obj" for k in range(n_frames)])
    return folder


def test_frame_store_round_trips_and_gathers_columns():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(7, 11, 3))
    store = FrameStore(7, 11)
    for x in X:
        store.append(x)
    np.testing.assert_array_equal(store.read(0, 7), X)
    np.testing.assert_array_equal(store.read(2, 5), X[2:5])
    np.testing.assert_array_equal(store[-1], X[-1])
    np.testing.assert_array_equal(store.columns(np.array([3, 0, 10]), chunk=2), X[:, [3, 0, 10]])
    with pytest.raises(IndexError):
        store.read(5, 8)
    with pytest.raises(SequenceError, match="vertices"):
        store.append(np.zeros((10, 3)))
    store.close()


@pytest.mark.parametrize("fixture", ["welded", "blender-tris", "blender-quads"])
def test_open_sequence_is_load_sequence_kept_on_disk(tmp_path, fixture):
    src = welded_sheet(tmp_path / "w") if fixture == "welded" else DATA / fixture
    with warnings.catch_warnings(record=True) as w1:
        warnings.simplefilter("always")
        anim = exchange.load_sequence(src)
    with warnings.catch_warnings(record=True) as w2:
        warnings.simplefilter("always")
        lazy = exchange.open_sequence(src)
    assert [str(w.message) for w in w1] == [str(w.message) for w in w2]
    assert bool(w1) == (fixture == "blender-tris")  # its flipped diagonals: one notice
    assert isinstance(lazy, FrameSource)
    np.testing.assert_array_equal(lazy.frames(0, lazy.n_frames), anim.frames)
    np.testing.assert_array_equal(lazy.frames(3, 5), anim.frames[3:5])
    np.testing.assert_array_equal(lazy.faces, anim.faces)
    np.testing.assert_array_equal(lazy.cleaning.to_clean, anim.cleaning.to_clean)
    np.testing.assert_array_equal(lazy.cleaning.removed_positions, anim.cleaning.removed_positions)
    assert lazy.cleaning.counts == anim.cleaning.counts
    assert lazy.names == anim.names and lazy.notices == anim.notices
    assert lazy.polygons.n_polygons == anim.polygons.n_polygons
    if fixture == "welded":
        assert anim.cleaning.counts["merged_vertices"] == 1
        assert anim.cleaning.counts["unreferenced_vertices"] == 1


def test_non_finite_frame_is_named_and_nothing_is_written(tmp_path):
    src = write_wave(tmp_path / "wave", n_frames=8)
    text = (src / "6.obj").read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.startswith("v "))
    text[i + 3] = "v nan 0 0"
    (src / "6.obj").write_text("\n".join(text) + "\n")
    out = tmp_path / "w.mmc"
    with pytest.raises(SequenceError, match=r"6\.obj \(frame 6\): non-finite coordinate at vertex 4"):
        pipeline.compress(src, out, options=EncodeOptions(target_kg=0.5))
    assert not out.exists() and list(tmp_path.iterdir()) == [src]


def test_streamed_compress_writes_the_in_memory_file_and_figures(tmp_path):
    src = welded_sheet(tmp_path / "w", n_frames=30)
    opts = {"target_kg": 0.5, "fragment_frames": 8}
    res = pipeline.compress(src, tmp_path / "a.mmc", options=EncodeOptions(**opts))
    assert res.report["streamed"] is True and res.frames is None
    mem = pipeline.run(exchange.load_sequence(src), options=EncodeOptions(**opts), file=True)
    assert (tmp_path / "a.mmc").read_bytes() == mem.data
    for key in ("kg_error", "rmse", "rmse_rel", "max_error", "bbox_diagonal"):
        assert res.report[key] == pytest.approx(mem.report[key], rel=1e-12), key
    np.testing.assert_allclose(res.report["per_frame_kg"], mem.report["per_frame_kg"], rtol=1e-12)
    assert res.report["file"]["bytes"] == len(mem.data)
    assert res.report["cleaning"] == mem.report["cleaning"]
    # --reconstruct needs the frames in memory: the same file again
    res2 = pipeline.compress(
        src, tmp_path / "b.mmc", options=EncodeOptions(**opts), reconstruct=tmp_path / "r"
    )
    assert "streamed" not in res2.report and (tmp_path / "b.mmc").read_bytes() == mem.data


def test_streaming_reads_at_most_a_fragment_at_a_time(tmp_path, monkeypatch):
    src = write_wave(tmp_path / "wave", nx=8, ny=6, n_frames=40)
    spans = []
    real = FrameStore.read

    def spy(self, start, stop):
        spans.append(stop - start)
        return real(self, start, stop)

    monkeypatch.setattr(FrameStore, "read", spy)
    res = pipeline.compress(src, tmp_path / "w.mmc", options=EncodeOptions(target_kg=0.5, fragment_frames=8))
    assert res.report["file"]["fragments"] and len(res.report["file"]["fragments"]) == 5
    # fragments of 8 frames; the cleaning gathers trajectories COLUMN_CHUNK frames at a time
    assert spans and max(spans) <= max(8, COLUMN_CHUNK)
    assert sum(spans) <= 40 * 5  # samples for the shapes, curve pass, coding, check decode, cleaning


def test_error_accumulator_matches_error_report_in_blocks():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(13, 20, 3))
    B = A + 0.01 * rng.normal(size=A.shape)
    whole = metrics.error_report(A, B)
    acc = metrics.ErrorAccumulator()
    for a, b in ((0, 4), (4, 5), (5, 13)):
        acc.add(A[a:b], B[a:b])
    got = acc.report()
    for key in ("kg_error", "rmse", "rmse_rel", "max_error", "bbox_diagonal"):
        assert got[key] == pytest.approx(whole[key], rel=1e-12), key
    np.testing.assert_allclose(got["per_frame_kg"], whole["per_frame_kg"], rtol=1e-12)


def test_cli_fragment_bar_is_quiet_when_piped(tmp_path):
    src = write_wave(tmp_path / "wave", n_frames=20)
    r = subprocess.run(
        [sys.executable, "-m", "meshlab_motion", "compress", str(src), "-o", str(tmp_path / "w.mmc"),
         "--target-kg", "0.5", "--fragment-frames", "5", "--report", str(tmp_path / "r.json")],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # no bar, no warnings on a pipe
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["streamed"] is True and len(rep["file"]["fragments"]) == 4


def test_decompress_reports_every_fragment_it_decodes(tmp_path):
    src = write_wave(tmp_path / "wave", n_frames=20)
    pipeline.compress(src, tmp_path / "w.mmc", options=EncodeOptions(target_kg=0.5, fragment_frames=5))
    calls = []

    def note(done, total):
        calls.append((done, total))

    pipeline.decompress(tmp_path / "w.mmc", tmp_path / "out", fragment_progress=note)
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    calls.clear()
    res = pipeline.decompress(tmp_path / "w.mmc", frames="6:9", fragment_progress=note)
    assert calls == [(1, 1)] and res.animation.n_frames == 3


def test_compress_reports_fragments_measured_coded_and_checked(tmp_path):
    src = write_wave(tmp_path / "wave", n_frames=20)
    calls = []
    pipeline.compress(
        src,
        tmp_path / "w.mmc",
        options=EncodeOptions(target_kg=0.5, fragment_frames=5),
        fragment_progress=lambda d,
        t: calls.append((d, t)),
    )
    passes = [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert calls == passes * 2  # the global rate pass, coding (each fragment decoded as it is coded)


def test_decompress_prints_a_file_whose_fragments_have_no_bit_planes(tmp_path):
    # a coarse step zeroes every coefficient: every fragment codes 0 planes (shapes can do the same)
    src = write_wave(tmp_path / "wave", n_frames=12)
    mmc = tmp_path / "w.mmc"
    run = [sys.executable, "-m", "meshlab_motion"]
    subprocess.run([*run, "compress", str(src), "-o", str(mmc), "--step", "1000", "-q"], check=True, cwd=ROOT)
    r = subprocess.run([*run, "decompress", str(mmc), "-o", str(tmp_path / "out")], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "bit-planes 0-0 of 0" in r.stdout


def test_a_failure_while_streaming_leaves_the_old_file_and_no_temporary(tmp_path):
    from meshlab_motion.codec import encode_stream
    from meshlab_motion.method import Params

    src = exchange.open_sequence(write_wave(tmp_path / "wave", n_frames=20))

    def read(a, b):
        if b > 15:
            raise SequenceError("frame 16: the disk went away")
        return src.frames(a, b)

    broken = FrameSource(read, src.n_frames, src.faces, src.names, src.cleaning, src.surface)
    out = tmp_path / "out" / "w.mmc"
    out.parent.mkdir()
    out.write_bytes(b"old")
    with pytest.raises(SequenceError, match="disk went away"):
        encode_stream(
            broken,
            Params(clusters=1, segments=1),
            out,
            EncodeOptions(target_kg=0.5, fragment_frames=5, rate_scope="fragment"),
        )
    assert out.read_bytes() == b"old" and [p.name for p in out.parent.iterdir()] == ["w.mmc"]
