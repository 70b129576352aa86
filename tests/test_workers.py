"""Workers that read their own frames (issue 19 item 1): the parent parses frame 1 and plans; worker jobs
(local processes or Dask) parse, check and code their own frames; the file does not depend on where
they ran. Also ``parallel.Runner``: contexts sent once per worker and kept between calls, affinity,
Dask retries (a transient failure and a lost worker are retried, bad input is not)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from meshes import write_wave
from test_streaming import welded_sheet

from meshlab_motion import exchange, pipeline
from meshlab_motion.codec import EncodeOptions, encode_stream
from meshlab_motion.errors import SequenceError
from meshlab_motion.method import Params
from meshlab_motion.parallel import Runner
from meshlab_motion.sequence import FrameSource

ROOT = Path(__file__).resolve().parents[1]
OPTS = {"target_kg": 0.5, "fragment_frames": 8}


@pytest.fixture(scope="module")
def sheet(tmp_path_factory):
    """40 frames (5 fragments of 8) with a welded duplicate, a loose vertex and a degenerate face."""
    return welded_sheet(tmp_path_factory.mktemp("sheet") / "w", n_frames=40)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed", reason="Dask distributed not installed (extra [dask])")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
        distributed.Client(c) as client,
    ):
        yield client


def count_parses(monkeypatch) -> list:
    """Frame files parsed in this process (the parent): ``exchange.load.read_frame_mesh`` counted."""
    seen: list = []
    real = exchange.load.read_frame_mesh

    def counted(path, *args, **kwargs):
        seen.append(Path(path).name)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(exchange.load, "read_frame_mesh", counted)
    return seen


@pytest.mark.slow
def test_file_is_the_same_for_1_and_2_workers_and_dask_and_the_parent_parses_frame_1(
    sheet, tmp_path, monkeypatch, cluster
):
    one = pipeline.compress(sheet, tmp_path / "1.mmc", options=EncodeOptions(**OPTS))
    data = (tmp_path / "1.mmc").read_bytes()
    assert len(one.report["file"]["fragments"]) == 5
    parsed = count_parses(monkeypatch)
    two = pipeline.compress(sheet, tmp_path / "2.mmc", options=EncodeOptions(workers=2, **OPTS))
    assert parsed == ["s001.obj"]  # frames 2..40 were parsed by the workers
    assert (tmp_path / "2.mmc").read_bytes() == data
    parsed.clear()
    dask = pipeline.compress(sheet, tmp_path / "d.mmc", options=EncodeOptions(scheduler=cluster, **OPTS))
    assert parsed == ["s001.obj"]
    assert (tmp_path / "d.mmc").read_bytes() == data
    for rep in (two.report, dask.report):
        assert rep["kg_error"] == pytest.approx(one.report["kg_error"], rel=1e-12)
        assert rep["cleaning"] == one.report["cleaning"]


def test_workers_check_frames_as_one_process_does(tmp_path):
    """Surface, notices, warnings and cleaning gathered from the workers' records are the one process's
    (flipped diagonals: a notice; the welded sheet: a merged and a removed vertex)."""
    for src in (ROOT / "tests" / "data" / "blender-tris", welded_sheet(tmp_path / "w", n_frames=12)):
        with warnings.catch_warnings(record=True) as w1:
            warnings.simplefilter("always")
            a = exchange.open_sequence(src)
        with warnings.catch_warnings(record=True) as w2:
            warnings.simplefilter("always")
            b = exchange.open_sequence(src, workers=2)
        assert [str(x.message) for x in w1] == [str(x.message) for x in w2]
        assert a.reader is None and b.reader is not None
        np.testing.assert_array_equal(b.reader(0, b.n_frames), a.frames(0, a.n_frames))
        np.testing.assert_array_equal(b.faces, a.faces)
        np.testing.assert_array_equal(b.cleaning.to_clean, a.cleaning.to_clean)
        np.testing.assert_array_equal(b.cleaning.removed_positions, a.cleaning.removed_positions)
        assert b.notices == a.notices and b.names == a.names
        for name in a.surface.__dataclass_fields__:
            x, y = getattr(a.surface, name), getattr(b.surface, name)
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
            else:
                assert x == y, name


def bad_wave(folder: Path) -> Path:
    src = write_wave(folder, n_frames=20)
    text = (src / "16.obj").read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.startswith("v "))
    text[i + 3] = "v nan 0 0"
    (src / "16.obj").write_text("\n".join(text) + "\n")
    return src


def test_bad_frame_found_by_a_worker_is_one_line_naming_file_frame_and_job(tmp_path):
    src = bad_wave(tmp_path / "wave")
    out = tmp_path / "w.mmc"
    with pytest.raises(SequenceError) as err:
        pipeline.compress(src, out, options=EncodeOptions(workers=2, **OPTS))
    msg = str(err.value)
    assert "\n" not in msg
    assert re.fullmatch(r"16\.obj \(frame 16\): non-finite coordinate at vertex 4 \(worker job \d+ of \d+: "
                        r"frames 1\d-\d+\)", msg), msg
    assert not out.exists()
    # the command: that line, exit status 2
    cmd = [sys.executable, "-m", "meshlab_motion", "compress", str(src), "-o", str(out), "--target-kg", "0.5",
           "--workers", "2", "-q"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert proc.returncode == 2
    assert "16.obj (frame 16): non-finite coordinate at vertex 4 (worker job" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


class _BadAfter:
    """A reader (picklable) whose frame ``bad`` has a non-finite coordinate."""

    def __init__(self, X, bad):
        self.X, self.bad = X, bad

    def __call__(self, a, b):
        Y = self.X[a:b].copy()
        if a <= self.bad < b:
            Y[self.bad - a, 2, 1] = np.inf
        return Y


def test_a_coding_job_reading_bad_frames_names_the_fragment_file_and_frame(tmp_path):
    anim = exchange.load_sequence(write_wave(tmp_path / "wave", n_frames=20))
    src = FrameSource.from_animation(anim)
    src = FrameSource(src.read, src.n_frames, src.faces, src.names, src.cleaning, src.surface, src.n_vertices,
                      reader=_BadAfter(anim.frames, 10))
    opts = EncodeOptions(target_kg=0.5, fragment_frames=8, shapes=0)
    with pytest.raises(SequenceError, match=r"^fragment 2 \(frames 7-13\): 11\.obj \(frame 11\): non-finite"):
        encode_stream(src, Params(), None, opts)


# --------------------------------------------------------------------------------------------------
# the runner
# --------------------------------------------------------------------------------------------------


def _whoami(ctx, i):
    return os.getpid(), id(ctx), ctx["n"] + i


def test_runner_sends_the_context_once_per_worker_keeps_it_and_follows_affinity():
    ctx = {"n": 100, "payload": np.zeros(1000)}
    items = [(i,) for i in range(6)]
    with Runner(workers=2) as runner:
        first = list(runner.run_ordered(_whoami, items, context=ctx, affinity=lambda it: it[0]))
        second = list(runner.run_ordered(_whoami, items, context=ctx, affinity=lambda it: it[0]))
    assert [r[2] for r in first] == [r[2] for r in second] == [100 + i for i in range(6)]
    assert len({r[0] for r in first}) == 2  # both workers ran jobs
    assert [r[0] for r in second] == [r[0] for r in first]  # each item where its key ran before
    # one copy of the context per worker, the same object in both calls
    assert len({(r[0], r[1]) for r in first + second}) == 2


def _attempt(log: str, mode: str):
    with open(log, "a") as f:
        f.write("x")
    n = len(Path(log).read_text())
    if mode == "bad":
        raise SequenceError("f7.obj (frame 7): bad vertex line")
    if n == 1 and mode == "flaky":
        raise OSError("shared storage hiccup")
    if n == 1 and mode == "die":
        os._exit(1)  # the worker process is lost
    return n


@pytest.mark.slow
def test_dask_retries_transient_failures_and_lost_workers_but_not_bad_input(cluster, tmp_path):
    with Runner(scheduler=cluster) as runner:
        assert list(runner.run_ordered(_attempt, [(str(tmp_path / "flaky"), "flaky")])) == [2]
        assert list(runner.run_ordered(_attempt, [(str(tmp_path / "die"), "die")])) == [2]
        with pytest.raises(SequenceError, match=r"^f7\.obj \(frame 7\): bad vertex line$"):
            list(runner.run_ordered(_attempt, [(str(tmp_path / "bad"), "bad")]))
    assert (tmp_path / "bad").read_text() == "x"  # tried once


def _killed_once(log: str, i: int):
    """Item ``i``; the first time item 1 runs, its worker process is killed (as the OOM killer does)."""
    if i == 1 and not os.path.exists(log):
        Path(log).write_text("x")
        os.kill(os.getpid(), 9)
    return os.getpid(), i


def test_a_local_worker_killed_during_a_job_is_replaced_and_the_job_runs_again(tmp_path):
    log = str(tmp_path / "killed")
    with Runner(workers=2) as runner:
        got = list(runner.run_ordered(_killed_once, [(log, i) for i in range(5)]))
        assert [i for _, i in got] == list(range(5)) and os.path.exists(log)
        assert len({pid for pid, _ in got}) >= 2
        again = list(runner.run_ordered(_killed_once, [(log, i) for i in range(3)]))  # the new process serves
    assert [i for _, i in again] == [0, 1, 2]


def _raise_once(log: str):
    with open(log, "a") as f:
        f.write("x")
    if len(Path(log).read_text()) == 1:
        raise OSError("shared storage hiccup")
    return len(Path(log).read_text())


def test_a_local_job_that_raises_is_retried_once_but_bad_input_is_not(tmp_path):
    with Runner(workers=2) as runner:
        assert list(runner.run_ordered(_raise_once, [(str(tmp_path / "flaky"),)])) == [2]
        with pytest.raises(SequenceError, match=r"^f7\.obj \(frame 7\): bad vertex line$"):
            list(runner.run_ordered(_attempt, [(str(tmp_path / "bad"), "bad")]))
    assert (tmp_path / "bad").read_text() == "x"  # tried once, as on Dask


@pytest.mark.slow
def test_a_worker_killed_while_coding_a_fragment_leaves_the_file_byte_identical(sheet, tmp_path, monkeypatch):
    from meshlab_motion.parallel import KILL_WORKER_ENV

    pipeline.compress(sheet, tmp_path / "1.mmc", options=EncodeOptions(**OPTS))
    # the test hook: the worker coding fragment 3 (item 2 of the records' pass) is killed on its first try
    monkeypatch.setenv(KILL_WORKER_ENV, "encode_reading_job:2")
    pipeline.compress(sheet, tmp_path / "2.mmc", options=EncodeOptions(workers=2, **OPTS))
    assert (tmp_path / "2.mmc").read_bytes() == (tmp_path / "1.mmc").read_bytes()
    # killed on its retry too: one line naming the fragment and its frames, nothing written, exit 2
    monkeypatch.setenv(KILL_WORKER_ENV, "encode_reading_job:2:2")
    out = tmp_path / "3.mmc"
    cmd = [sys.executable, "-m", "meshlab_motion", "compress", str(sheet), "-o", str(out), "--target-kg",
           "0.5", "--fragment-frames", "8", "--workers", "2", "-q"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert proc.returncode == 2, proc.stderr
    want = (r"meshlab-motion: error: fragment 3 \(frames 17-24\): its worker process died on 2 attempts "
            r"\(killed, or out of memory\); try fewer --workers\n")
    assert re.fullmatch(want, proc.stderr), proc.stderr
    assert not out.exists()


class _LoggedBad(_BadAfter):
    """:class:`_BadAfter` that appends every range it reads to ``log``."""

    def __init__(self, X, bad, log):
        super().__init__(X, bad)
        self.log = log

    def __call__(self, a, b):
        with open(self.log, "a") as f:
            f.write(f"{a}-{b}\n")
        return super().__call__(a, b)


def test_bad_frames_read_by_a_local_worker_fail_the_run_naming_fragment_and_frame_without_retry(tmp_path):
    anim = exchange.load_sequence(write_wave(tmp_path / "wave", n_frames=20))
    src = FrameSource.from_animation(anim)
    log = tmp_path / "reads"
    src = FrameSource(src.read, src.n_frames, src.faces, src.names, src.cleaning, src.surface, src.n_vertices,
                      reader=_LoggedBad(anim.frames, 10, str(log)))
    opts = EncodeOptions(target_kg=0.5, fragment_frames=8, shapes=0, workers=2)
    with pytest.raises(SequenceError, match=r"^fragment 2 \(frames 7-13\): 11\.obj \(frame 11\): non-finite"):
        encode_stream(src, Params(), None, opts)
    assert log.read_text().splitlines().count("6-13") == 1  # read once: not retried


# --------------------------------------------------------------------------------------------------
# point caches: frame ranges read by offset
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def caches(sheet, tmp_path_factory):
    """The sheet as a PC2 and an MDD (with a rest block) over its first frame as topology."""
    d = tmp_path_factory.mktemp("caches")
    anim = exchange.load_sequence(sheet, clean=False)
    X = anim.frames.astype(np.float32).astype(np.float64)
    exchange.write_obj_sequence(d / "rest", X[:1], anim.faces, ["rest.obj"])
    from meshlab_motion.exchange import pointcache

    (d / "a.pc2").write_bytes(pointcache.pc2_bytes(X, start_frame=3.0, sample_rate=1.0))
    (d / "a.mdd").write_bytes(pointcache.mdd_bytes(X, np.arange(X.shape[0]) / 24.0, rest_frame=True))
    return d


@pytest.mark.parametrize("name, frames", [("a.pc2", None), ("a.pc2", "2:37:3"), ("a.mdd", "5:30")])
def test_a_point_cache_opened_by_offset_is_the_loaded_sequence(caches, name, frames):
    kw = {"topology": caches / "rest" / "rest.obj", "frames": frames}
    with warnings.catch_warnings(record=True) as w1:
        warnings.simplefilter("always")
        anim = exchange.load_sequence(caches / name, **kw)
    with warnings.catch_warnings(record=True) as w2:
        warnings.simplefilter("always")
        src = exchange.open_sequence(caches / name, **kw)
    assert [str(x.message) for x in w1] == [str(x.message) for x in w2]
    assert src.reader is not None and src.n_frames == anim.n_frames
    np.testing.assert_array_equal(src.frames(0, src.n_frames), anim.frames)
    np.testing.assert_array_equal(src.reader(3, 7), anim.frames[3:7])
    np.testing.assert_array_equal(src.faces, anim.faces)
    np.testing.assert_array_equal(src.cleaning.to_clean, anim.cleaning.to_clean)
    np.testing.assert_array_equal(src.cleaning.removed_positions, anim.cleaning.removed_positions)
    assert src.names == anim.names and src.notices == anim.notices
    assert src.surface.extras == anim.surface.extras and src.surface.mtllib == anim.surface.mtllib


@pytest.mark.slow
def test_a_point_cache_codes_to_the_same_file_with_workers_reading_their_ranges(caches, tmp_path):
    kw = {"topology": str(caches / "rest" / "rest.obj")}
    mem = pipeline.run(exchange.load_sequence(caches / "a.pc2", **kw), options=EncodeOptions(**OPTS),
                       file=True)
    one = pipeline.compress(caches / "a.pc2", tmp_path / "1.mmc", options=EncodeOptions(**OPTS),
                            load_options=kw)
    assert one.report["streamed"] is True
    assert (tmp_path / "1.mmc").read_bytes() == mem.data
    pipeline.compress(caches / "a.pc2", tmp_path / "2.mmc", options=EncodeOptions(workers=2, **OPTS),
                      load_options=kw)
    assert (tmp_path / "2.mmc").read_bytes() == mem.data


def test_a_non_finite_point_in_a_cache_is_named(caches, tmp_path):
    data = bytearray((caches / "a.pc2").read_bytes())
    n = exchange.load_sequence(caches / "a.pc2", topology=caches / "rest" / "rest.obj").cleaning.n_original
    off = 32 + 12 * n  # the header, then frame 1: frame 2's vertex 1, x
    data[off : off + 4] = np.float32(np.nan).tobytes()
    (tmp_path / "b.pc2").write_bytes(bytes(data))
    with pytest.raises(SequenceError, match=r"^b\.pc2 \(frame 2\): non-finite coordinate at vertex 1$"):
        exchange.open_sequence(tmp_path / "b.pc2", topology=caches / "rest" / "rest.obj")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_jobs_on_dask_workers_undo_the_nannys_malloc_trim_threshold(cluster):
    """Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_`` set, which turns glibc's dynamic mmap
    threshold off (1,000 x 50k on 2 Dask workers: 174.8 s against 132.7 s once undone,
    benchmarks/results/workers.md); every job there calls ``parallel.numpy_malloc`` first, which sets
    the thresholds back with ``mallopt``. In this process (no such variable) it does nothing."""
    from meshlab_motion import parallel

    assert list(parallel.run_ordered(os.getenv, [("MALLOC_TRIM_THRESHOLD_",)] * 2, scheduler=cluster)) == [
        "65536"
    ] * 2  # the nanny's
    assert list(parallel.run_ordered(parallel.numpy_malloc, [()] * 4, scheduler=cluster)) == [True] * 4
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        assert parallel.numpy_malloc() is False
    code = "from meshlab_motion import parallel as p; print(p.numpy_malloc(), p.numpy_malloc())"
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True"]  # once per process, the same answer after
    env["MALLOC_TRIM_THRESHOLD_"] = "131072"  # someone's own value: kept
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
