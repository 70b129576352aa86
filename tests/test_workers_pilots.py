"""The encoder's pilots on the workers, run at once (``encode.pilots_on_workers``): the parameter choice, the
shapes' choice of the plan with the parameters given and the motion decision start together; a pilot whose
premise the results refute (other parameters chosen, the motion model kept) runs again after them. The file
is the same bytes as one process's, whichever branch is taken, with 2 local workers and on Dask."""

from __future__ import annotations

import pytest
from meshes import write_wave

from meshlab_motion import exchange, pipeline
from meshlab_motion.codec import EncodeOptions, encode_stream
from meshlab_motion.method import Params
from meshlab_motion.parallel import Runner

#: 72 frames of 900 vertices: the parameter choice pilots (at least 64 frames), five fragments of 16 share
#: shapes, the motion test runs (at least 64 frames).
OPTS = {"target_kg": 0.5, "fragment_frames": 16, "choose": "auto"}


@pytest.fixture(scope="module")
def wave(tmp_path_factory):
    return write_wave(tmp_path_factory.mktemp("wave") / "w", nx=30, ny=30, n_frames=72)


def encoded(folder, params: Params, options: EncodeOptions, runner: Runner) -> tuple[bytes, dict, list]:
    """The file's bytes, its report and the runner's placements of the pilots (the jobs after the check
    pass: local worker indices)."""
    source = exchange.open_sequence(folder, runner=runner)
    before = len(runner.placements)
    rep = encode_stream(source, params, None, options, runner=runner)
    return rep.pop("data"), rep, runner.placements[before:]


#: What ``compress -o`` codes with (one temporal cluster, one segmentation: the shapes apply).
FILE = {"clusters": 1, "segments": 1}
CASES = {
    # the usual outcome: the given parameters kept, the model left out (the test or the pilot)
    "kept": (Params(**FILE), {"motion": "auto"}),
    # another piece size than the one given is chosen: the shapes' choice runs again with it
    "rechosen": (Params(**FILE, max_segment_vertices=700), {"motion": "off"}),
    # the model is used: the choice and the shapes run again on the frames with the motion removed
    "motion": (Params(**FILE), {"motion": "on"}),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_pilots_at_once_on_two_workers_give_the_bytes_of_one_process(wave, case):
    params, extra = CASES[case]
    options = EncodeOptions(**OPTS, **extra)
    with Runner(1) as one:
        data1, rep1, _ = encoded(wave, params, options, one)
    with Runner(2) as two:
        data2, rep2, placed = encoded(wave, params, options, two)
    assert data2 == data1
    assert rep2["params"] == rep1["params"]
    assert rep2["choice"]["chosen"] == rep1["choice"]["chosen"]
    if case == "rechosen":
        assert rep1["params"]["max_segment_vertices"] != 700
    if case != "motion":  # the pilots were sent together: the first two went to both workers
        assert {w for _, w in placed[:2]} == {0, 1}
    if case == "motion":
        assert rep2["motion"]["chosen"] == rep1["motion"]["chosen"] == "on"


@pytest.mark.slow
def test_pilots_at_once_on_dask_and_through_the_pipeline_give_the_same_file(wave, tmp_path):
    distributed = pytest.importorskip("distributed", reason="Dask distributed not installed (extra [dask])")
    opts = {**OPTS, "motion": "auto"}
    pipeline.compress(wave, tmp_path / "1.mmc", options=EncodeOptions(**opts))
    pipeline.compress(wave, tmp_path / "2.mmc", options=EncodeOptions(workers=2, **opts))
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
        distributed.Client(c) as client,
    ):
        pipeline.compress(wave, tmp_path / "d.mmc", options=EncodeOptions(scheduler=client, **opts))
    data = (tmp_path / "1.mmc").read_bytes()
    assert (tmp_path / "2.mmc").read_bytes() == data
    assert (tmp_path / "d.mmc").read_bytes() == data


@pytest.mark.slow
@pytest.mark.parametrize(("kg", "chosen"), [(0.5, "off"), (0.1, "on")])
def test_motion_priced_on_two_workers_gives_the_bytes_of_one_process(tmp_path, kg, chosen):
    """At the default fragment length, with workers, the file without the model is the plan drafted in
    the parent (its shapes on one worker) while the motion job plans the one with it on the other; the
    decision made from both is the one process's, and so are the bytes -- the model rejected (KG 0.5 %)
    and kept (0.1 %: its plan, made on the worker, is the file's)."""
    from golden import make_golden

    from meshlab_motion.exchange.write import write_sequence

    folder = tmp_path / "slabs"
    write_sequence(folder, make_golden.rigid_parts(130, 8)[0])  # rigid slabs: past the cheap test
    options = EncodeOptions(target_kg=kg, choose="auto", motion="auto")
    with Runner(1) as one:
        data1, rep1, _ = encoded(folder, Params(**FILE), options, one)
    with Runner(2) as two:
        data2, rep2, _ = encoded(folder, Params(**FILE), options, two)
    assert rep1["motion"].get("priced") == "plans", rep1["motion"]["reason"]  # both files planned
    assert data2 == data1
    assert rep2["motion"]["chosen"] == rep1["motion"]["chosen"] == chosen  # both branches of the decision
    assert rep2["motion"]["estimated_bytes"] == rep1["motion"]["estimated_bytes"]


@pytest.mark.slow
def test_a_file_priced_against_one_block_is_coded_at_once_with_the_same_bytes(tmp_path):
    """The default fragments priced against one block (``encode.priced_against_block``): the block's job
    and the fragments' go to the workers in one pass (``encode.run_plans``, the block first); the file
    and the choice are the one process's, on 2 local workers and on a Dask ``LocalCluster``."""
    distributed = pytest.importorskip("distributed", reason="Dask distributed not installed (extra [dask])")
    from golden import make_golden

    from meshlab_motion.exchange.write import write_sequence

    folder = tmp_path / "slabs"
    write_sequence(folder, make_golden.rigid_parts(130, 8)[0])  # 3 default fragments
    options = EncodeOptions(target_kg=0.2, motion="off")
    with Runner(1) as one:
        data1, rep1, _ = encoded(folder, Params(**FILE), options, one)
    priced = rep1["choices"]["block_pricing"]
    assert {"default_bytes", "one_block_bytes", "chosen"} <= set(priced)
    with Runner(2) as two:
        data2, rep2, placed = encoded(folder, Params(**FILE), options, two)
    assert data2 == data1 and rep2["choices"]["block_pricing"]["chosen"] == priced["chosen"]
    assert {w for _, w in placed[-4:]} == {0, 1}  # the block's job beside the fragments'
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
        distributed.Client(c) as client,
    ):
        pipeline.compress(folder, tmp_path / "d.mmc", params=Params(**FILE),
                          options=EncodeOptions(target_kg=0.2, motion="off", scheduler=client))
    assert (tmp_path / "d.mmc").read_bytes() == data1
