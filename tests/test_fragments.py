"""Temporal fragments (format version 2): boundaries, lazy frame reading, streaming writer, random
access, shared shapes, parallel and distributed coding with byte-identical output."""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_positions_close, fragment_heads

from meshlab_motion import Animation, metrics
from meshlab_motion.codec import (
    EncodeOptions,
    FrameSource,
    bitstream,
    decode_bytes,
    decode_file,
    encode_animation,
    encode_stream,
    file_info,
    iter_decode,
)
from meshlab_motion.codec import fragments as fr
from meshlab_motion.errors import BitstreamError, MissingDependencyError, ParameterError
from meshlab_motion.method import Params

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
import make_sample  # noqa: E402

PARAMS = Params(clusters=1, segments=1, max_segment_vertices=200)


def creature(n_frames: int, period: float, freq: int = 5, seed: int = 3) -> Animation:
    """The sample creature (``10 freq^2 + 2`` vertices) trotting with one gait cycle per ``period``."""
    sphere, faces = make_sample.geodesic_sphere(freq)
    rest, limbs = make_sample.rest_shape(sphere, seed)
    X = make_sample.animate(rest, limbs, n_frames, cycles=n_frames / period)
    return Animation(X, faces, tuple(f"{i + 1:04d}.obj" for i in range(n_frames)))


@pytest.fixture(scope="module")
def trot():
    return creature(72, 24.0)


@pytest.fixture(scope="module")
def coded(trot):
    return encode_animation(
        trot, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=16), return_report=True
    )


# --------------------------------------------------------------------------------------------------
# boundaries
# --------------------------------------------------------------------------------------------------


def _run_cost(X, cuts):
    return sum(((X[a:b] - X[a:b].mean(0)) ** 2).sum() for a, b in zip(cuts[:-1], cuts[1:], strict=True))


def test_motion_cuts_unconstrained_match_the_temporal_clustering():
    from meshlab_motion.temporal import contiguous_segmentation

    rng = np.random.default_rng(1)
    for _ in range(20):
        F, D, n = int(rng.integers(4, 40)), int(rng.integers(1, 6)), int(rng.integers(1, 6))
        n = min(n, F)
        X = rng.normal(size=(F, D)) + np.repeat(rng.normal(size=(5, D)) * 4, -(-F // 5), axis=0)[:F]
        lab = contiguous_segmentation(X, n)
        ref = np.r_[0, np.flatnonzero(np.diff(lab)) + 1, F]
        np.testing.assert_array_equal(fr.motion_cuts(X, n, F), ref)


def test_motion_cuts_with_a_longest_fragment_are_optimal():
    rng = np.random.default_rng(2)
    for _ in range(25):
        F, n = int(rng.integers(4, 14)), int(rng.integers(2, 5))
        n = min(n, F)
        L = int(rng.integers(-(-F // n), F + 1))
        X = rng.normal(size=(F, 3)) * rng.uniform(0.1, 3, size=(F, 1))
        best = min(
            (_run_cost(X, (0, *c, F)), (0, *c, F))
            for c in itertools.combinations(range(1, F), n - 1)
            if max(np.diff((0, *c, F))) <= L
        )
        cuts = fr.motion_cuts(X, n, L)
        assert np.diff(cuts).max() <= L and cuts[0] == 0 and cuts[-1] == F and len(cuts) == n + 1
        assert _run_cost(X, cuts) == pytest.approx(best[0], rel=1e-9, abs=1e-12)
    with pytest.raises(ParameterError, match="cannot split"):
        fr.motion_cuts(np.zeros((10, 2)), 2, 4)


def test_motion_cuts_find_a_change_of_motion_and_split_evenly_without_one():
    X = np.r_[np.zeros((30, 4)), np.ones((10, 4))]
    assert fr.motion_cuts(X, 2, 32).tolist() == [0, 30, 40]
    assert fr.motion_cuts(np.zeros((40, 4)), 4, 16).tolist() == [0, 10, 20, 30, 40]


def test_plan_splits_every_cluster_run():
    fl = np.r_[np.zeros(10, int), np.ones(25, int), np.zeros(3, int)]
    cuts = fr.plan(fl, 8, "fixed")
    assert cuts.tolist() == [0, 5, 10, 16, 22, 29, 35, 38]
    assert fr.equal_cuts(100, 3).tolist() == [0, 33, 67, 100]


def test_fragment_frames_at_least_the_frame_count_gives_one_block(trot):
    data, rep = encode_animation(
        trot, PARAMS, EncodeOptions(step=1e-3, fragment_frames=trot.n_frames), return_report=True
    )
    assert rep["n_fragments"] == 1 and "shapes" not in rep["bytes_by_section"]
    assert len(file_info(data)["fragments"]) == 1


def test_fragments_respect_the_longest_length(coded, trot):
    data, rep = coded
    lengths = [b - a for a, b in (f["frames"] for f in rep["fragments"])]
    assert max(lengths) <= 16 and sum(lengths) == trot.n_frames and len(lengths) == -(-trot.n_frames // 16)
    with pytest.raises(ParameterError, match="fragment_frames"):
        encode_animation(trot, PARAMS, EncodeOptions(step=1e-3, fragment_frames=0))
    with pytest.raises(ParameterError, match="boundaries"):
        encode_animation(trot, PARAMS, EncodeOptions(step=1e-3, boundaries="random"))


# --------------------------------------------------------------------------------------------------
# lazy frames, streaming writer
# --------------------------------------------------------------------------------------------------


class CountingSource:
    """A FrameSource reader that records every range it is asked for."""

    def __init__(self, frames):
        self.frames = frames
        self.calls = []

    def __call__(self, start, stop):
        self.calls.append((start, stop))
        return self.frames[start:stop].copy()


def test_stream_reads_frames_lazily_and_writes_the_same_file(trot, tmp_path, coded):
    data, _ = coded
    reader = CountingSource(trot.frames)
    src = FrameSource(reader, trot.n_frames, trot.faces, trot.names)
    out = tmp_path / "s.mmc"
    rep = encode_stream(src, PARAMS, out, EncodeOptions(target_kg=0.5, fragment_frames=16))
    assert out.read_bytes() == data and rep["bytes"] == len(data)
    assert not list(tmp_path.glob(".*.tmp"))  # atomic: the temporary file was renamed
    # never more than a scan chunk or a fragment at a time; every frame read at most four times (shape
    # sample, shapes pilot (the first fragment), the error curves of the global rate control, its
    # fragment), and once more where the per-frame bound limits its fragment (its exact measure)
    assert max(b - a for a, b in reader.calls) <= max(fr.SCAN_CHUNK, 16)
    reads = np.zeros(trot.n_frames, int)
    for a, b in reader.calls:
        reads[a:b] += 1
    limited = np.zeros(trot.n_frames, int)
    for k in rep["choices"]["global_rate"].get("frame_limited", []):
        a, b = rep["fragments"][k]["frames"]
        limited[a:b] = 1
    assert reads.min() >= 2 and (reads <= 4 + limited).all()
    # a file object works too (sequential writes only)
    import io

    class NoSeek(io.RawIOBase):
        def __init__(self):
            self.buf = bytearray()

        def writable(self):
            return True

        def write(self, b):
            self.buf += b
            return len(b)

    sink = NoSeek()
    encode_stream(src, PARAMS, sink, EncodeOptions(target_kg=0.5, fragment_frames=16))
    assert bytes(sink.buf) == data


def test_frame_source_checks_what_it_reads(trot):
    src = FrameSource(lambda a, b: trot.frames[a:b, :-1], trot.n_frames, trot.faces, trot.names)
    with pytest.raises(Exception, match="shape"):
        encode_stream(src, PARAMS, None, EncodeOptions(step=1e-3))
    bad = trot.frames.copy()
    bad[5, 3, 1] = np.nan
    src = FrameSource(lambda a, b: bad[a:b], trot.n_frames, trot.faces, trot.names)
    with pytest.raises(Exception, match="0006.obj"):
        encode_stream(src, PARAMS, None, EncodeOptions(step=1e-3))


def test_a_failed_stream_leaves_no_file(trot, tmp_path):
    def broken(a, b):
        if a >= 32:
            raise OSError("disk gone")
        return trot.frames[a:b]

    src = FrameSource(broken, trot.n_frames, trot.faces, trot.names)
    out = tmp_path / "x.mmc"
    with pytest.raises(OSError, match="disk gone"):
        encode_stream(
            src, PARAMS, out, EncodeOptions(step=1e-3, fragment_frames=16, boundaries="fixed", shapes=0)
        )
    assert not out.exists() and not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------------
# rate control per fragment
# --------------------------------------------------------------------------------------------------


def test_target_kg_over_the_file_with_a_common_step(coded, trot):
    data, rep = coded
    dec = decode_bytes(data).animation.frames
    kg = metrics.kg_error(trot.frames, dec)
    assert 0.45 <= kg <= 0.5 and rep["kg"] == pytest.approx(kg)
    for f in rep["fragments"]:
        a, b = f["frames"]
        assert f["kg"] == pytest.approx(metrics.kg_error(trot.frames[a:b], dec[a:b]))
    # without shapes every fragment codes its residual: (nearly) one step for the whole file
    _, rep = encode_animation(
        trot, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=16, shapes=0), return_report=True
    )
    steps = [f["step"] for f in rep["fragments"]]
    assert max(steps) / min(steps) < 1.3 and rep["kg"] <= 0.5
    common = rep["choices"]["global_rate"]["common_step"]
    assert all(abs(np.log2(s / common)) < 0.5 for s in steps)


def test_target_kg_per_fragment(trot):
    data, rep = encode_animation(
        trot,
        PARAMS,
        EncodeOptions(target_kg=0.5, fragment_frames=16, rate_scope="fragment"),
        return_report=True,
    )
    dec = decode_bytes(data).animation.frames
    assert metrics.kg_error(trot.frames, dec) <= 0.5
    for f in rep["fragments"]:
        a, b = f["frames"]
        assert metrics.kg_error(trot.frames[a:b], dec[a:b]) <= 0.5 + 1e-9
    assert "global_rate" not in rep["choices"]
    with pytest.raises(ParameterError, match="rate_scope"):
        encode_animation(trot, PARAMS, EncodeOptions(target_kg=0.5, rate_scope="frame"))


def test_rate_control_reuses_the_transform(trot, monkeypatch):
    from meshlab_motion.codec import fragment_coder as E

    calls = []
    real = E.forward_spatial
    monkeypatch.setattr(E, "forward_spatial", lambda X, b: calls.append(X.shape[0]) or real(X, b))
    _, rep = encode_animation(
        trot,
        PARAMS,
        EncodeOptions(target_kg=0.5, fragment_frames=24, boundaries="fixed", shapes=0, rate_scope="fragment"),
        return_report=True,
    )
    evals = sum(len(r["kg_evaluations"]) for r in rep["rate_search"])
    assert evals > 3 * rep["n_fragments"]  # many steps tried ...
    assert calls == [24, 24, 24]  # ... one spatial transform per fragment
    calls.clear()  # global: the first pass (the error curves) keeps its coders for the second
    encode_animation(
        trot, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=24, boundaries="fixed", shapes=0)
    )
    assert calls == [24, 24, 24]
    calls.clear()  # ... only while they fit in the cache
    monkeypatch.setattr(E, "CODER_CACHE_BYTES", 0)
    encode_animation(
        trot, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=24, boundaries="fixed", shapes=0)
    )
    assert calls == [24, 24, 24] * 2


def test_target_bpvf_with_fragments(trot):
    data, rep = encode_animation(
        trot, PARAMS, EncodeOptions(target_bpvf=3.0, fragment_frames=16), return_report=True
    )
    assert 8 * len(data) / (trot.n_frames * trot.n_vertices) <= 3.0
    assert rep["bpvf"] > 2.0  # the budget is used


# --------------------------------------------------------------------------------------------------
# random access, iteration, progressive budgets
# --------------------------------------------------------------------------------------------------


def test_decode_file_reads_only_the_fragments_asked_for(coded, tmp_path):
    data, rep = coded
    path = tmp_path / "a.mmc"
    path.write_bytes(data)
    full = decode_bytes(data)
    frags = file_info(data)["fragments"]
    for a, b in [(0, 1), (20, 30), (71, 72)]:
        part = decode_file(path, frames=f"{a}:{b}")
        assert_positions_close(part.animation.frames, full.animation.frames[a:b])
        need = sum(f["bytes"] for f in frags if f["frames"][0] < b and f["frames"][1] > a)
        assert part.bytes_read <= file_info(data)["side_info_bytes"] + need
        assert part.bytes_read < len(data)
    assert decode_file(path, frames="0:1").bytes_read < decode_file(path).bytes_read
    assert_positions_close(
        decode_file(path, frames="::7").animation.frames, full.animation.frames[::7]
    )


def test_iter_decode_yields_fragment_by_fragment(coded, tmp_path):
    data, rep = coded
    full = decode_bytes(data).animation.frames
    items = list(iter_decode(data))
    assert [int(i[0]) for i, _ in items] == [f["frames"][0] for f in rep["fragments"]]
    assert_positions_close(np.concatenate([x for _, x in items]), full)
    path = tmp_path / "a.mmc"
    path.write_bytes(data)
    sub = list(iter_decode(path, frames="10:40"))
    idx = np.concatenate([i for i, _ in sub])
    assert idx.tolist() == list(range(10, 40))
    assert_positions_close(np.concatenate([x for _, x in sub]), full[10:40])


def test_progressive_budget_is_shared_by_every_fragment(trot):
    # without shapes every fragment codes bit-planes (with them, the shapes alone may meet the target)
    data = encode_animation(trot, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=16, shapes=0))
    side = file_info(data)["side_info_bytes"]
    half = decode_bytes(data, max_bytes=side + (len(data) - side) // 2)
    planes = [p for p in half.planes_decoded if p is not None]
    assert len(planes) == len(half.fragments) and not half.complete
    full = decode_bytes(data)
    assert all(p < f["planes"] or f["planes"] <= 2 for p, f in zip(planes, full.fragments, strict=True))
    err_half = metrics.per_frame_kg(trot.frames, half.animation.frames)
    err_full = metrics.per_frame_kg(trot.frames, full.animation.frames)
    assert err_half.mean() > err_full.mean()
    assert metrics.kg_error(trot.frames, half.animation.frames) > metrics.kg_error(
        trot.frames, full.animation.frames
    )


def test_a_corrupt_fragment_on_disk_fails_only_its_frames(coded, tmp_path):
    data, _ = coded
    frags = file_info(data)["fragments"]
    f2 = frags[2]
    d = bytearray(data)
    d[f2["offset"] + f2["bytes"] // 2] ^= 0x20
    path = tmp_path / "bad.mmc"
    path.write_bytes(bytes(d))
    a, b = f2["frames"]
    with pytest.raises(BitstreamError, match=f"fragment 2 \\(frames {a}..{b - 1}\\)"):
        decode_file(path, frames=f"{a}:{b}")
    with pytest.raises(BitstreamError, match="fragment 2"):
        list(iter_decode(path))
    ok = decode_file(path, frames=f"0:{a}")
    assert_positions_close(ok.animation.frames, decode_bytes(data, frames=f"0:{a}").animation.frames)


# --------------------------------------------------------------------------------------------------
# shared shapes
# --------------------------------------------------------------------------------------------------


def test_shared_shapes_pay_on_a_smooth_periodic_sequence():
    slow = creature(96, 48.0)
    with_shapes, r1 = encode_animation(
        slow, PARAMS, EncodeOptions(target_kg=0.3, fragment_frames=16), return_report=True
    )
    without, r0 = encode_animation(
        slow, PARAMS, EncodeOptions(target_kg=0.3, fragment_frames=16, shapes=0), return_report=True
    )
    assert r1["shapes"] > 0 and "shapes" in r1["bytes_by_section"]
    assert len(with_shapes) < 0.9 * len(without)
    dec = decode_bytes(with_shapes)
    assert metrics.kg_error(slow.frames, dec.animation.frames) <= 0.3
    assert_positions_close(
        decode_bytes(with_shapes, frames="40:50").animation.frames, dec.animation.frames[40:50]
    )
    info = file_info(with_shapes)
    assert info["header"]["n_shapes"] == r1["shapes"] and any(f["shapes"] for f in info["fragments"])
    tried = r1["choices"]["shapes"]["tried"]
    steps = [t for t in tried if "rank" not in t]
    assert tried[0]["k"] is None and len(steps) == 3  # kept by measured size against no shapes
    # the principal shapes twice; not the DCT rows (low-rank motion: their estimated bits are too many)
    assert [t.get("coding") for t in steps[1:]] == [bitstream.WEIGHTS_DCT] * 2
    assert tried[1]["k"] == r1["choices"]["shapes"]["k_samples"]
    # the pilots code no residual: the number of shapes is not priced (fewer would only add one)
    assert all(t["pilot_coefficients"] == 0 for t in steps[1:]) and len(steps) == len(tried)


def test_fewer_shared_shapes_when_the_pilot_prices_them_better(monkeypatch):
    """The number of shapes is a priced choice (``shapes.SHAPES_RANK_TRIALS``) where the pilot codes a
    residual (here: shapes from 8 sampled frames only): the first r / 2, r / 4, ... shapes are tried;
    with the margin made negative every halving wins, so the file keeps one shape, and decodes (whole
    and by frames) at the target with the fragments coding the rest."""
    from meshlab_motion.codec import shapes

    monkeypatch.setattr(fr, "SHAPES_SAMPLE_FRAMES", 8)
    monkeypatch.setattr(fr, "SAMPLE_FRAMES", 8)
    anim = changing_creature(96)
    options = EncodeOptions(target_kg=0.3, fragment_frames=16)
    _, r_full = encode_animation(anim, PARAMS, options, return_report=True)
    tried = r_full["choices"]["shapes"]["tried"]
    ranks = [t["rank"] for t in tried if "rank" in t]
    assert ranks == [4, 2, 1] and r_full["shapes"] == 8  # tried, none 3 % better: the 8 kept
    assert all(t["pilot_coefficients"] > 0 for t in tried[1:])
    monkeypatch.setattr(shapes, "SHAPES_RANK_MARGIN", -1.0)
    data, rep = encode_animation(anim, PARAMS, options, return_report=True)
    assert rep["shapes"] == 1
    info = file_info(data)
    assert info["header"]["n_shapes"] == 1 and all(f["shapes"] <= 1 for f in info["fragments"])
    dec = decode_bytes(data)
    assert metrics.kg_error(anim.frames, dec.animation.frames) <= 0.3
    assert_positions_close(decode_bytes(data, frames="40:50").animation.frames, dec.animation.frames[40:50])
    monkeypatch.setattr(shapes, "SHAPES_RANK_TRIALS", 0)  # as before the trials: every shape kept
    _, r0 = encode_animation(anim, PARAMS, options, return_report=True)
    assert r0["shapes"] == 8 and not any("rank" in t for t in r0["choices"]["shapes"]["tried"])


def changing_creature(n_frames: int = 192, freq: int = 5, seed: int = 3) -> Animation:
    """The sample creature whose motion changes along the clip, as captures do: its gait period jumps
    every 48 frames (20..60 frames a cycle) and six Gaussian bumps of the surface move with their own
    periods, each switched on or off every 32 frames (seeded)."""
    rng = np.random.default_rng(seed)
    sphere, faces = make_sample.geodesic_sphere(freq)
    rest, limbs = make_sample.rest_shape(sphere, seed)
    period = np.repeat(rng.uniform(20, 60, -(-n_frames // 48)), 48)[:n_frames]
    X = make_sample.animate(rest, limbs, 1, 1.0, frames=np.cumsum(1.0 / period))
    size = float(np.ptp(rest, axis=0).max())
    t = np.arange(n_frames)
    for c in rest[rng.integers(0, rest.shape[0], 6)]:
        w = np.exp(-np.sum((rest - c) ** 2, axis=1) / (0.2 * size) ** 2)
        on = (rng.random(n_frames // 32 + 1) < 0.6).repeat(32)[:n_frames]
        a = 0.05 * size * np.sin(2 * np.pi * t / rng.uniform(15, 90) + rng.uniform(0, 6)) * on
        X += a[:, None, None] * w[None, :, None] * rng.standard_normal(3)[None, None, :]
    return Animation(X, faces, tuple(f"{i + 1:04d}.obj" for i in range(n_frames)))


#: The default fragments' file against one block's at the same KG on ``changing_creature`` (252
#: vertices, where the per-fragment heads, tables and weights weigh more than on real meshes). Measured
#: +6.7 % at KG 0.5 and +4.4 % at KG 0.2 since the last plane's rate-distortion choices
#: (``fragment_coder.RDO_KAPPA``) made the one-block file 19 % smaller while this file is coded by its
#: shared shapes alone, which keep the plain quantizer (without the choices: -14 % and +2.7 %); +88 % and
#: +95 % without shared shapes. Issue 17's goal is 2 %: not met here. Format version 4's edge-length
#: bases made both files about a quarter smaller (one block 6,637 -> 4,924 bytes at KG 0.5, 8,963 ->
#: 6,836 at 0.2; fragments 7,079 -> 5,360 and 9,360 -> 7,204): the gap in bytes is the same (the
#: fragments' weights and heads), as a fraction +8.9 % and +5.4 %.
FRAGMENT_COST_MARGIN = 1.10


@pytest.mark.parametrize("kg", [0.5, 0.2])
def test_default_fragments_cost_about_one_block(kg, tmp_path, monkeypatch):
    """The default is priced against one block and keeps the smaller (here one block); the fragments
    themselves, the pricing turned off, cost at most ``FRAGMENT_COST_MARGIN`` more and each decodes
    from the shared sections and its own bytes."""
    from meshlab_motion.codec import encode as enc

    anim = changing_creature()
    one = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg, fragment_frames=anim.n_frames))
    priced, rep = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg), return_report=True)
    assert rep["choices"]["block_pricing"]["chosen"] == "one block" and priced == one
    monkeypatch.setattr(enc, "BLOCK_PRICED_SPREAD", float("inf"))  # the fragments' own file
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg), return_report=True)
    assert rep["n_fragments"] == 3 and rep["shapes"] > 0
    assert rep["choices"]["block_pricing"]["kg_spread"] >= 1.0  # measured, not priced (the rule off)
    assert len(data) <= FRAGMENT_COST_MARGIN * len(one)
    full = decode_bytes(data)
    assert metrics.kg_error(anim.frames, full.animation.frames) <= kg
    # every fragment decodes from the shared sections and its own bytes, and only those are read
    path = tmp_path / "a.mmc"
    path.write_bytes(data)
    frags = file_info(data)["fragments"]
    shared = len(data) - sum(f["bytes"] for f in frags)  # sections, table, trailer
    for f in frags:
        a, b = f["frames"]
        part = decode_file(path, frames=f"{a}:{b}")
        assert_positions_close(part.animation.frames, full.animation.frames[a:b])
        # no other fragment read (the reader may read a few bytes of the container twice)
        assert part.bytes_read < shared + f["bytes"] + min(g["bytes"] for g in frags if g is not f)


def settling_creature(n_frames: int = 192, moving: int = 48, freq: int = 5, seed: int = 3) -> Animation:
    """The sample creature trotting for ``moving`` frames, then coming to rest (its motion decays with a
    time constant of 6 frames): an impact followed by near-stillness, like a soft body that settles."""
    sphere, faces = make_sample.geodesic_sphere(freq)
    rest, limbs = make_sample.rest_shape(sphere, seed)
    X = make_sample.animate(rest, limbs, n_frames, cycles=n_frames / 24.0)
    decay = np.exp(-np.arange(n_frames - moving) / 6.0)[:, None, None]
    X[moving:] = X[moving - 1] + decay * (X[moving:] - X[moving - 1])
    return Animation(X, faces, tuple(f"{i + 1:04d}.obj" for i in range(n_frames)))


def test_unequal_fragments_are_priced_against_one_block(monkeypatch, tmp_path):
    """Where the fragments' errors at the common step differ (one holds the motion, the others are
    still), the default is coded both ways and the smaller file is written: here one block (the three
    fragments measured 44 % larger at KG 0.5); without the pricing the file is the fragments' own."""
    from meshlab_motion.codec import encode as enc

    anim = settling_creature()
    kg = 0.5
    one = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg, fragment_frames=anim.n_frames))
    path = tmp_path / "a.mmc"
    rep = encode_stream(anim, PARAMS, path, EncodeOptions(target_kg=kg))
    data = path.read_bytes()
    priced = rep["choices"]["block_pricing"]
    assert priced["kg_spread"] >= enc.BLOCK_PRICED_SPREAD
    assert priced["chosen"] == "one block" and priced["one_block_bytes"] < priced["default_bytes"]
    assert data == one and rep["bytes"] == len(one) and rep["n_fragments"] == 1
    assert metrics.kg_error(anim.frames, decode_bytes(data).animation.frames) <= kg
    part = decode_file(path, frames="10:20")  # --frames still works (the one fragment is read)
    assert_positions_close(part.animation.frames, decode_bytes(data).animation.frames[10:20])
    monkeypatch.setattr(enc, "BLOCK_PRICED_SPREAD", float("inf"))  # the rule off: main's fragments
    plain, rep2 = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg), return_report=True)
    assert len(plain) == priced["default_bytes"] and rep2["n_fragments"] == 3
    assert rep2["choices"]["block_pricing"]["kg_spread"] == pytest.approx(priced["kg_spread"], rel=1e-9)
    # a length asked for is kept (no pricing)
    _, rep3 = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg, fragment_frames=48),
                               return_report=True)
    assert "block_pricing" not in rep3["choices"] and rep3["n_fragments"] == 4


@pytest.mark.parametrize("coding", [bitstream.WEIGHTS_SECOND_DIFFERENCES, bitstream.WEIGHTS_BANDED])
def test_shape_weights_round_trip(coding):
    from meshlab_motion.codec.records import encode_weights, read_weights

    rng = np.random.default_rng(5)
    for r in (1, 2, 3, 5, 17, 40):
        T = 23
        smooth = np.cumsum(np.cumsum(rng.integers(-3, 4, (T, r)), axis=0), axis=0)
        w = np.where(np.arange(r) % 3 == 0, smooth, rng.integers(-40, 41, (T, r)))  # smooth and noisy
        e = rng.integers(-8, 8, r)
        data = encode_weights(w, e, coding)
        A, pos = read_weights(data + b"tail", 0, T, r, "fragment 0", coding)
        assert pos == len(data)
        np.testing.assert_array_equal(A, w * np.exp2(e)[None, :])
    if coding == bitstream.WEIGHTS_BANDED:  # noisy columns coded without differences: fewer bytes
        assert len(data) < len(encode_weights(w, e, bitstream.WEIGHTS_SECOND_DIFFERENCES))
        bad = bytearray(data)
        bad[r] |= 3  # byte of columns 0..3's orders: order 3 for column 0
        with pytest.raises(BitstreamError, match="predictor order 3"):
            read_weights(bytes(bad), 0, T, r, "fragment 0", coding)


def test_dct_shape_weights_round_trip_within_their_step():
    from meshlab_motion.codec.fragment_coder import quantize_weights, weights_of
    from meshlab_motion.codec.records import encode_weights, read_weights

    rng = np.random.default_rng(5)
    for r, T in ((1, 1), (2, 7), (5, 23), (17, 64), (40, 33)):
        t = np.linspace(0, 1, T)[:, None]
        A = np.where(np.arange(r) % 2 == 0, 30 * np.sin(3 * t + np.arange(r)), rng.normal(0, 4, (T, r)))
        Z = rng.normal(0, 1, (r, 60)) * np.linspace(2, 0.1, r)[:, None]
        w, e = quantize_weights(A, Z, 0.05, 0.2, bitstream.WEIGHTS_DCT)
        data = encode_weights(w, e, bitstream.WEIGHTS_DCT)
        Ahat, pos = read_weights(data + b"tail", 0, T, r, "fragment 0", bitstream.WEIGHTS_DCT)
        assert pos == len(data)
        # what the encoder used: the same integers through the same inverse DCT (FFT floats: 1e-12)
        np.testing.assert_allclose(Ahat, weights_of(w, e, bitstream.WEIGHTS_DCT), rtol=0, atol=1e-12)
        step = np.exp2(e / 4.0)
        # orthonormal DCT: a column's error is its coefficients' error, at most a step each
        err = np.sqrt(((Ahat - A) ** 2).sum(axis=0))
        assert (err <= step * np.sqrt(T)).all()
    dct = encode_weights(w, e, bitstream.WEIGHTS_DCT)
    with pytest.raises(BitstreamError, match="truncated|out of range|fragment 0"):
        read_weights(dct[: len(dct) // 2], 0, T, r, "fragment 0", bitstream.WEIGHTS_DCT)
    bad = encode_weights(w, np.full(r, 241), bitstream.WEIGHTS_DCT)  # beyond 2**60
    with pytest.raises(BitstreamError, match="exponent out of range"):
        read_weights(bad, 0, T, r, "fragment 0", bitstream.WEIGHTS_DCT)


def test_files_with_shapes_code_their_weights_in_the_dct_domain():
    anim = changing_creature(96)
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=32),
                                 return_report=True)
    assert rep["shapes"] > 0 and data[4:6] == bytes([bitstream.FORMAT_VERSION, 0])
    heads = fragment_heads(data)
    assert all(h.weights == bitstream.WEIGHTS_DCT for h in heads if h.n_shapes)
    dec = decode_bytes(data)
    assert dec.version == 6 and file_info(data)["format_version"] == 6
    assert metrics.kg_error(anim.frames, dec.animation.frames) <= 0.5
    # the same file declared version 3 is refused: by its header flag where its shapes are in the
    # edge-length bases (FLAG_SHAPES_EDGE_LENGTH), else where a fragment's weights need version 4 (the
    # file coded without the version-6 stream sentinels, as a version-3 file would be)
    from meshlab_motion.codec.entropy import stream_sentinels

    with stream_sentinels(False):
        data = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=32))
    flagged = bitstream.unpack_sequence_header(_section(data, bitstream.SECTION_HEADER)).flags
    with pytest.raises(BitstreamError, match="flags 1 in a version-3 file" if flagged else
                       "shape weights coding 2 in a version-3 file"):
        decode_bytes(_as_version(data, 3))
    from golden import make_golden

    golden = make_golden.GOLDEN_V5["wave-grid-shapes"][0].read_bytes()  # DCT weights, combinatorial
    # shapes: no flag (version 5: no sentinels)
    assert bitstream.unpack_sequence_header(_section(golden, bitstream.SECTION_HEADER)).flags == 0
    with pytest.raises(BitstreamError, match="shape weights coding 2 in a version-3 file"):
        decode_bytes(_as_version(golden, 3))
    plain = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.5, fragment_frames=32, shapes=0))
    assert plain[4:6] == bytes([bitstream.FORMAT_VERSION, 0]) == bytes([6, 0])


def jitter_grid(n: int = 12, frames: int = 48, seed: int = 3) -> Animation:
    """A grid whose every vertex moves on its own smooth random path in z (a motion of full rank: no
    few principal shapes hold it, the low temporal frequencies do)."""
    from golden.make_golden import wave_grid
    from scipy.ndimage import gaussian_filter1d

    X, faces, names = wave_grid(n=n, frames=frames)
    z = gaussian_filter1d(np.random.default_rng(seed).normal(0, 1, (frames, n * n)), 4.0, axis=0)
    X = X.copy()
    X[:, :, 2] += 0.1 * z / z.std()
    return Animation(X, faces, names)


def test_full_rank_motion_shares_its_dct_rows_and_sends_no_weights(tmp_path):
    anim = jitter_grid()
    params = Params(clusters=1, segments=1, max_segment_vertices=200)
    data, rep = encode_animation(anim, params, EncodeOptions(target_kg=0.2, fragment_frames=16),
                                 return_report=True)
    frags = file_info(data)["fragments"]
    heads = fragment_heads(data)
    assert data[4] == bitstream.FORMAT_VERSION and len(heads) == 3
    assert all(h.n_shapes and h.weights == bitstream.WEIGHTS_ATOMS for h in heads)
    assert rep["bytes_by_section"]["weights"] == 0
    full = decode_bytes(data)
    assert metrics.kg_error(anim.frames, full.animation.frames) <= 0.2
    path = tmp_path / "a.mmc"
    path.write_bytes(data)
    a, b = frags[1]["frames"]  # a middle fragment alone: its atoms are those of its own frames
    assert_positions_close(decode_file(path, frames=f"{a}:{b}").animation.frames, full.animation.frames[a:b])
    # the weights are the DCT atoms of the file's frames: 1 for row 0, RMS 1 over the file
    from meshlab_motion.codec.records import atom_weights

    W = atom_weights(0, 48, 48, 48)
    np.testing.assert_allclose(W.T @ W / 48, np.eye(48), atol=1e-12)
    np.testing.assert_allclose(atom_weights(16, 16, 48, 5), W[16:32, :5], rtol=0, atol=1e-12)  # cosines


def test_atom_shapes_error_over_every_frame_is_the_general_one():
    # samples_kg's shortcut for the DCT rows of every frame (orthogonal atoms) against the Gram form
    from types import SimpleNamespace

    from meshlab_motion.codec import shapes
    from meshlab_motion.codec.records import atom_weights

    rng = np.random.default_rng(1)
    F, N, r, step = 40, 30, 25, 0.3
    Cs = np.cumsum(rng.normal(size=(F, N, 3)), axis=0)
    Z = shapes.atom_shapes(Cs, r)
    bases = [SimpleNamespace(size=N)]
    fast = shapes.samples_kg(Cs, 100.0, Z, bases, step, 0.15, 0.45, 0.2, bitstream.WEIGHTS_ATOMS, 64, 0, F)
    Zq = shapes.dequantize(shapes.quantize_shapes(Z, bases, step, 0.15, 0.45), step, 0.15, 0.45, 0)
    general = shapes._kg_of(Cs.reshape(F, -1), atom_weights(0, F, F, r), Zq.reshape(r, -1), 100.0)
    np.testing.assert_allclose(fast, general, rtol=1e-9)


def test_the_typical_fragment_is_the_one_whose_frames_vary_as_the_mean():
    from meshlab_motion.codec.plan import fragment_spreads, typical_fragment

    rng = np.random.default_rng(2)
    Xs = np.zeros((40, 5, 3))
    for k, scale in enumerate((0.1, 1.0, 3.0, 1.9)):  # spreads ~ 1, 100, 900, 361: mean ~ 340
        Xs[10 * k : 10 * k + 10] += scale * rng.normal(0, 1.0, (10, 5, 3))
    frags = [(0, 10, 0), (10, 20, 0), (20, 30, 0), (30, 40, 0)]
    spread = fragment_spreads(Xs, np.arange(40), frags)
    assert np.argmax(spread) == 2 and typical_fragment(spread, 2) == 3
    assert typical_fragment(spread, 3) != 3
    np.testing.assert_allclose(fragment_spreads(Xs[::2], np.arange(0, 40, 2), frags), spread, rtol=0.5)


def _sections(data: bytes):
    """``(id, bytes)`` of a file's shared sections, in directory order."""
    for sid, s in bitstream.read_container(data).items():
        yield sid, data[s.offset : s.offset + s.length]


def _section(data: bytes, sid: int) -> bytes:
    return dict(_sections(data))[sid]


def _as_version(data: bytes, version: int) -> bytes:
    """``data`` with its container head rewritten to declare ``version`` (directory CRC recomputed)."""
    sections = list(_sections(data))
    head = bitstream.write_container(sections, version)
    assert data.startswith(bitstream.write_container(sections, data[4]))  # (its own version: the same head)
    return head + data[len(head):]


def test_shapes_section_corruption_is_a_bitstream_error():
    slow = creature(64, 48.0)
    data = encode_animation(slow, PARAMS, EncodeOptions(target_kg=0.3, fragment_frames=16))
    s = bitstream.read_container(data)[bitstream.SECTION_SHAPES]
    d = bytearray(data)
    d[s.offset + s.length // 2] ^= 1
    with pytest.raises(BitstreamError, match="CRC mismatch in section shapes"):
        decode_bytes(bytes(d), frames="0:2")


# --------------------------------------------------------------------------------------------------
# parallel and distributed
# --------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_output_is_byte_identical_for_any_worker_count_and_dask(trot, coded):
    data, _ = coded
    kw = dict(target_kg=0.5, fragment_frames=16)
    assert encode_animation(trot, PARAMS, EncodeOptions(workers=2, **kw)) == data
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as c,
        distributed.Client(c) as client,
    ):
        assert encode_animation(trot, PARAMS, EncodeOptions(scheduler=client, **kw)) == data
        assert encode_animation(trot, PARAMS, EncodeOptions(scheduler=c.scheduler_address, **kw)) == data


def test_workers_and_scheduler_are_validated(trot, monkeypatch):
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ParameterError, match="workers"):
            encode_animation(trot, PARAMS, EncodeOptions(step=1e-3, workers=bad))
    with pytest.raises(ParameterError, match="not both"):
        encode_animation(trot, PARAMS, EncodeOptions(step=1e-3, workers=2, scheduler="tcp://127.0.0.1:1"))
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if the extra were not installed
    monkeypatch.setitem(sys.modules, "distributed", None)
    missing = r"needs the optional package dask: pip install 'meshlab-motion\[dask\]'"
    with pytest.raises(MissingDependencyError, match=missing):
        encode_animation(trot, PARAMS, EncodeOptions(step=1e-3, scheduler="tcp://127.0.0.1:1"))


def test_decoding_time_grows_with_the_frames_asked_for(tmp_path):
    long = creature(192, 24.0, freq=6)
    data = encode_animation(long, PARAMS, EncodeOptions(step=2e-3, fragment_frames=16, shapes=0))
    path = tmp_path / "long.mmc"
    path.write_bytes(data)

    def best(frames):
        ts = []
        for _ in range(3):
            t = time.perf_counter()
            decode_file(path, frames=frames)
            ts.append(time.perf_counter() - t)
        return min(ts)

    decode_file(path, frames="0:1")  # warm up imports
    assert best("100:110") < 0.5 * best(None)


def test_attributes_section_is_stored_once_and_returned():
    from meshlab_motion.codec.plan import attributes_section
    from meshlab_motion.exchange import load_sequence

    anim = load_sequence(Path(__file__).parent / "data" / "blender-quads")
    section = attributes_section(anim)  # from the animation's surface: what every front end stores
    data = encode_animation(anim, PARAMS, EncodeOptions(step=1e-3, fragment_frames=4))
    secs = bitstream.read_container(data)
    assert section and secs[bitstream.SECTION_ATTRIBUTES].data == section
    assert sum(section in data[i : i + len(section)] for i in range(len(data) - len(section) + 1)) == 1
    part = decode_bytes(data, frames="5:6")
    assert part.attributes == section and part.animation.surface is not None
    assert part.animation.surface.face_sizes.tolist() == anim.surface.face_sizes.tolist()
    assert decode_bytes(encode_animation(creature(8, 4), PARAMS, EncodeOptions(step=1e-3))).attributes is None
    exact = attributes_section(anim, exact=True)
    assert exact != section  # UVs bit-exact: another section, and the one the option stores
    options = EncodeOptions(step=1e-3, fragment_frames=4, exact_attributes=True)
    rep = encode_stream(FrameSource.from_animation(anim), PARAMS, None, options)
    secs = bitstream.read_container(rep["data"])
    assert secs[bitstream.SECTION_ATTRIBUTES].data == exact  # a frame source keeps its surface too


def test_iter_decode_of_a_version_1_file_is_one_item():
    from golden import make_golden

    old = make_golden.GOLDEN_V1.read_bytes()
    items = list(iter_decode(old, frames="2:5"))
    assert len(items) == 1 and items[0][0].tolist() == [2, 3, 4]
    assert_positions_close(items[0][1], np.load(make_golden.EXPECTED_V1)[2:5])


def test_common_step_budgets_stop_at_a_fragments_coarsest_step():
    """A fragment whose error levels off past its curve's grid (the shapes rebuild it: every value in
    the zero bin) cannot use a budget above what its coarsest step reaches; the common step of the
    others grows so the budgets still add up to the target (main extrapolated the grid's end slope:
    the fragment got a budget it could not use, the file landed under the target)."""
    from meshlab_motion.codec.rate import BUDGET_MARGIN, common_step_budgets

    grid = np.arange(-1.5, 1.51, 0.5)
    fine = {"den": 1.0, "log_steps": (grid - 6.0).tolist(),
            "log_err2": (2 * np.log(2) * (grid - 6.0)).tolist(), "log_max": 2.0, "log_err2_max": 0.0}
    # the second fragment's error grows at the fine end slope up to its grid's end (0.9e-4), then levels
    # off: 1.0e-4 at its coarsest step
    flat = {"den": 1.0, "log_steps": (grid - 9.0).tolist(),
            "log_err2": np.log(0.9e-4 * 4.0 ** (grid - 1.5)).tolist(),
            "log_max": -5.5, "log_err2_max": float(np.log(1.0e-4))}
    target = 1.0  # percent: a squared error of 2e-4 over the two fragments
    s, budgets = common_step_budgets([fine, flat], target)
    goal = (target / 100.0) ** 2 * 2.0 * (1.0 - BUDGET_MARGIN)
    assert 0.9e-4 <= budgets[1] <= 1.0e-4  # no more than its coarsest step reaches
    assert sum(budgets) == pytest.approx(goal, rel=1e-9)  # and the rest to the other fragment
    # without the coarsest point: the grid's end slope, a budget the fragment cannot use
    plain = [{k: v for k, v in c.items() if k not in ("log_max", "log_err2_max")} for c in (fine, flat)]
    s0, b0 = common_step_budgets(plain, target)
    assert b0[1] > 1.1e-4 and sum(b0) == pytest.approx(goal, rel=1e-9)


def test_target_kg_reached_from_below_within_a_fraction(coded, trot):
    """The file's KG lands at the target from below, within 0.4 % of it (issue 17: bytes left on the
    table otherwise). On main this file stopped at KG 0.4950 for 0.5 (1 % under): the shapes' step
    was searched to 1/128 octave, and the samples' KG moves by 1 % for that; it still jitters by about
    0.3 % between steps 1/1000 octave apart (the last plane's choices, the weights' rounding)."""
    data, rep = coded
    kg = metrics.kg_error(trot.frames, decode_bytes(data).animation.frames)
    assert 0.5 * (1.0 - 0.004) <= kg <= 0.5


@pytest.mark.slow
def test_long_sequences_are_priced_against_one_block():
    """Every default cut one block can code is priced (``BLOCK_PRICED_FRAGMENTS``: up to
    ``MAX_KLT_FRAMES`` frames, 16 default fragments): a 600-frame clip (10 fragments, not priced before
    2026-12-25) gets both sizes and the smaller; over ``MAX_KLT_FRAMES`` frames nothing is priced (one
    block cannot code them)."""
    from meshlab_motion.codec import encode as enc
    from meshlab_motion.codec.bitstream import MAX_KLT_FRAMES

    assert enc.BLOCK_PRICED_FRAGMENTS * enc.DEFAULT_FRAGMENT_FRAMES == MAX_KLT_FRAMES
    anim = changing_creature(n_frames=600, freq=3)
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.5), return_report=True)
    priced = rep["choices"]["block_pricing"]
    assert priced["chosen"] in ("one block", "fragments") and rep["bytes"] == len(data)
    assert len(data) == min(priced["one_block_bytes"], priced["default_bytes"])
    assert rep["n_fragments"] == (1 if priced["chosen"] == "one block" else 10)
    assert metrics.kg_error(anim.frames, decode_bytes(data).animation.frames) <= 0.5
    longer = changing_creature(n_frames=MAX_KLT_FRAMES + 40, freq=2)
    _, rep2 = encode_animation(longer, PARAMS, EncodeOptions(target_kg=0.5), return_report=True)
    assert "block_pricing" not in rep2["choices"] and rep2["n_fragments"] == 17
