"""Per-part motion compensation (format version 5: SECTION_MOTION, FLAG_MOTION; codec/compensation.py):
an analytic rigid-parts fixture (three separate slabs, each moving rigidly), the model's round trips,
files with the mode (KG, random access, progressive and truncated decoding), forged MOTION sections and
motion blocks, the options' checks."""

from __future__ import annotations

import dataclasses

import forge
import numpy as np
import pytest
from conftest import assert_positions_close
from golden import make_golden

from meshlab_motion import Animation, metrics
from meshlab_motion.codec import EncodeOptions, decode_bytes, encode_animation
from meshlab_motion.codec import bitstream as B
from meshlab_motion.codec import compensation as mc
from meshlab_motion.codec.encode import MOTION_MIN_FRAMES, MOTION_PILOT_FRAMES, input_kg
from meshlab_motion.codec.options import FRAME_KG_FACTOR
from meshlab_motion.errors import BitstreamError, DamagedFileWarning, ParameterError
from meshlab_motion.method import Params
from meshlab_motion.sequence import FrameSource

PARAMS = Params(clusters=1, segments=1)


def rigid_parts(frames: int = 40, n: int = 8):
    return make_golden.rigid_parts(frames, n)


def _assert_frames_within(anim, data: bytes, bound: float) -> None:
    """Every decoded frame's own KG (against its own spread, over the input's vertices) within ``bound``
    percent: the per-frame bound is kept in the input's frames, the motion put back."""
    kg = metrics.per_frame_kg(anim.frames, decode_bytes(data).animation.frames)
    assert kg.max() <= bound * (1 + 1e-9), kg.max()


@pytest.fixture(scope="module")
def parts():
    return rigid_parts()


@pytest.fixture(scope="module")
def coded(parts):
    anim = parts[0]
    opts = dict(target_kg=0.2, fragment_frames=16, shapes=0)
    on = encode_animation(anim, PARAMS, EncodeOptions(**opts, motion="on"), return_report=True)
    off = encode_animation(anim, PARAMS, EncodeOptions(**opts), return_report=True)
    return anim, on, off


def test_rotations_round_trip():
    rng = np.random.default_rng(0)
    rv = rng.normal(size=(50, 3))
    rv *= (rng.uniform(0, np.pi - 1e-3, 50) / np.linalg.norm(rv, axis=1))[:, None]
    R = mc.rotation_matrices(rv)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(np.einsum("fij,fkj->fik", R, R), eye, atol=1e-12)
    np.testing.assert_allclose(mc.rotation_vectors(R), rv, atol=1e-9)


def test_solve3_inverts_blended_rotations():
    """The encoder's adjugate solve against LAPACK's on blends of two rotations (what ``L`` is): equal
    to 1e-13 of the result's size (the blends' condition numbers reach 183 at this seed, median 1.6:
    1e-13 leaves a factor of 2 over 183 x eps x the sizes), and ``L solve3(L, r) == r`` to the same."""
    rng = np.random.default_rng(3)
    rv = rng.normal(size=(2, 4, 500, 3))
    R = mc.rotation_matrices(rv.reshape(-1, 3)).reshape(2, 4, 500, 3, 3)
    w = rng.uniform(0.2, 0.8, size=(4, 500, 1, 1))
    L = w * R[0] + (1 - w) * R[1]
    r = rng.normal(size=(4, 500, 3)) * 10
    y = mc.solve3(L, r)
    scale = np.abs(y).max()
    np.testing.assert_allclose(y, np.linalg.solve(L, r[..., None])[..., 0], rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", L, y), r, rtol=0, atol=1e-13 * scale)


def test_solve3_of_a_singular_blend_is_finite():
    """Two rotations half a turn apart blended half and half (``L`` of rank 1 about the axis): the
    least-squares answer, finite, whose ``L y`` is ``r``'s component along the axis (what ``L``
    reaches), not an infinity; the regular matrix beside it is solved as before."""
    R = mc.rotation_matrices(np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.3 + np.pi]]))
    L = np.stack([0.5 * R[0] + 0.5 * R[1], R[0]])
    r = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    y = mc.solve3(L, r)
    assert np.isfinite(y).all()
    np.testing.assert_allclose(L[0] @ y[0], [0.0, 0.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(L[1] @ y[1], r[1], atol=1e-12)


def test_fit_recovers_analytic_motion(parts):
    anim, labels, truth = parts
    fitted = mc.fit_parts(anim.frames[0], anim.frames, labels)
    np.testing.assert_allclose(fitted, truth, atol=1e-9)


def test_parts_found_and_residual_vanishes(parts):
    """The model's parts are the three slabs; with the motion removed the frames stand still but for
    the parameters' quantization (at most half a step of rotation times the radius plus half a step of
    translation); removing and putting back is exact."""
    anim, labels, _ = parts
    model = mc.fit_motion(FrameSource.from_animation(anim), 8, smoothing=0)
    assert model.n_parts == 3
    assert all(len(np.unique(model.labels[labels == p])) == 1 for p in range(3))
    F = anim.n_frames
    Y = mc.remove_motion(anim.frames, model, np.arange(F))
    radius = np.linalg.norm(anim.frames[0] - anim.frames[0].mean(0), axis=1).max()
    bound = np.sqrt(3) * (model.rot_step / 2 * radius + model.shift_step / 2)
    assert np.linalg.norm(Y - Y[:1], axis=2).max() <= bound
    moved = ((anim.frames - anim.frames.mean(0)) ** 2).sum()
    assert ((Y - Y.mean(0)) ** 2).sum() < 1e-3 * moved  # 3e-4 measured: the parameters' rounding
    np.testing.assert_allclose(mc.apply_motion(Y, model, np.arange(F)), anim.frames, atol=1e-12)


def test_section_round_trip(parts):
    anim = parts[0]
    model = mc.fit_motion(FrameSource.from_animation(anim), 8)
    sec = mc.encode_motion_section(model)
    back = mc.decode_motion_section(sec, anim.n_vertices, anim.n_frames, anim.faces)
    assert np.array_equal(back.q, model.q) and np.array_equal(back.labels, model.labels)
    assert (back.rot_step, back.shift_step) == (model.rot_step, model.shift_step)
    assert back.smoothing == model.smoothing
    # the blend weights are rebuilt from the decoded labels (sparse smoothing): within float rounding
    np.testing.assert_allclose(back.weights(), model.weights(), rtol=0, atol=1e-12)


def test_section_round_trip_whatever_the_first_frame(parts):
    """The section's integers come back whatever frame 0's parameters: a fit from frame 0 gives
    ``q[0] = 0``, and until 2026-12-25 the encoder's second differences were the decoder's inverse only
    then (a model with ``q[0] != 0`` decoded to other rotations: "implausible rotation", or a file far
    off its KG)."""
    anim = parts[0]
    model = mc.fit_motion(FrameSource.from_animation(anim), 8)
    assert not model.q[0].any()
    rng = np.random.default_rng(5)
    shifted = dataclasses.replace(model, q=model.q + rng.integers(-40, 41, size=(1, *model.q.shape[1:])))
    back = mc.decode_motion_section(mc.encode_motion_section(shifted), anim.n_vertices, anim.n_frames,
                                    anim.faces)
    assert np.array_equal(back.q, shifted.q)


def test_file_with_motion(coded):
    """The mode's file: version 5, the section and the flag, its KG within the target (decoded as any
    reader does, and as the report says), and smaller than the file without it."""
    anim, (data, rep), (data_off, rep_off) = coded
    assert rep["motion"]["chosen"] == "on" and rep["motion"]["parts"] == 3
    f = forge.parse(data)
    assert f.header["flags"] & B.FLAG_MOTION
    assert any(i == B.SECTION_MOTION for i, _ in f.sections)
    assert all(bytes(r.tail) == b"\x00" for r in f.records)  # every record ends with an empty motion block
    kg = input_kg(anim, decode_bytes(data).animation.frames)
    assert kg <= 0.2 * 1.001
    assert rep["kg"] == pytest.approx(kg, rel=1e-9)
    # the records hold the slabs' shape (row 0 of every fragment's KLT) and the parameters' rounding
    # (2271 against 2681 B when measured; the records' temporal bases, indexes and coefficients 1587
    # against 2221 B)
    assert len(data) < 0.9 * len(data_off)
    kinds = ("temporal", "index", "coefficients")
    records = [sum(r["bytes_by_section"][k] for k in kinds) for r in (rep, rep_off)]
    assert records[0] < 0.75 * records[1]


def test_random_access_and_truncation(coded):
    anim, (data, _), _ = coded
    full = decode_bytes(data).animation.frames
    part = decode_bytes(data, frames="20:30")
    assert_positions_close(part.animation.frames, full[20:30])  # partial and full decodes
    # a file cut inside its last fragment: the frames before it decode as they do in the whole file,
    # its own from the bit-planes left (the motion put back on them)
    with pytest.warns(DamagedFileWarning, match="truncated"):
        cut = decode_bytes(data[: len(data) - 200])
    assert not cut.complete
    last = cut.fragments[-1]["frames"][0]
    assert_positions_close(cut.animation.frames[:last], full[:last])
    assert input_kg(anim, cut.animation.frames) < 1.0
    # a byte budget: every fragment's chunks cut, the motion still applied (coarse, not garbage)
    coarse = decode_bytes(data, max_bytes=int(0.85 * len(data)))
    assert input_kg(anim, coarse.animation.frames) < 5.0


def _forged(data: bytes, change) -> bytes:
    f = forge.parse(data)
    change(f)
    return forge.build(f)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda f: f.section(B.SECTION_MOTION).__setitem__(0, 7), "motion section: unknown model coding 7"),
        (lambda f: f.section(B.SECTION_MOTION).__delitem__(slice(-3, None)), "motion section"),
        (lambda f: f.section(B.SECTION_MOTION).__setitem__(2, 0), "motion section: 0 parts"),
        (lambda f: f.sections.__setitem__(
            next(k for k, (i, _) in enumerate(f.sections) if i == B.SECTION_MOTION),
            [B.SECTION_MOTION, bytearray(b"\x00\x10")]), "motion section"),
        (lambda f: f.set_header(flags=0), "motion section unexpected"),
        (lambda f: f.sections.pop(next(k for k, (i, _) in enumerate(f.sections) if i == B.SECTION_MOTION)),
         "motion section missing"),
        (lambda f: f.records[1].tail.__setitem__(slice(None), b"\x02ab"),
         "fragment 1.*motion block of 2 bytes"),
    ],
    ids=["coding", "truncated", "no-parts", "short", "no-flag", "no-section", "motion-block"],
)
def test_forged_motion(coded, change, match):
    data = coded[1][0]
    with pytest.raises(BitstreamError, match=match):
        decode_bytes(_forged(data, change))


def test_corrupt_motion_section_crc(coded):
    data = bytearray(coded[1][0])
    sections = B.read_container(B.ByteSource(bytes(data)))
    s = sections[B.SECTION_MOTION]
    data[s.offset + s.length // 2] ^= 0x40
    with pytest.raises(BitstreamError, match="motion"):
        decode_bytes(bytes(data))


def test_version_4_file_refuses_the_flag(coded):
    def change(f):
        f.version = B.VERSION_4

    with pytest.raises(BitstreamError, match="flags 2 in a version-4 file"):
        decode_bytes(_forged(coded[1][0], change))


def waving_sheet(frames: int = 72, n: int = 16):
    """A square sheet of ``n x n`` vertices bent by a travelling wave (nothing rigid in it)."""
    from meshlab_motion import Animation

    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    V0 = np.stack([i.ravel() / (n - 1), j.ravel() / (n - 1), np.zeros(n * n)], axis=1)
    k = (i[:-1, :-1] * n + j[:-1, :-1]).ravel()
    faces = np.concatenate([np.stack([k, k + n, k + 1], 1), np.stack([k + 1, k + n, k + n + 1], 1)])
    t = np.linspace(0.0, 1.0, frames)[:, None]
    X = np.repeat(V0[None], frames, axis=0)
    X[..., 2] = 0.15 * np.sin(2 * np.pi * (2 * V0[:, 0] + 1.5 * V0[:, 1] - 3 * t))
    return Animation(X, faces, tuple(f"{f + 1:04d}.obj" for f in range(frames)))


def test_auto_keeps_it_where_it_pays():
    """72 frames of rigid slabs: the cheap test sends it to the pilot (the parts explain the motion)
    and the pilot keeps it."""
    anim = rigid_parts(72)[0]
    data, rep = encode_animation(
        anim, PARAMS, EncodeOptions(target_kg=0.2, fragment_frames=16, shapes=0, motion="auto"),
        return_report=True,
    )
    m = rep["motion"]
    assert m["chosen"] == "on", m["reason"]
    assert m["test"]["chosen"] == "pilot" and m["test"]["rigid_ratio"] < 0.7, m["test"]
    assert m["estimated_bytes"]["on"] < m["estimated_bytes"]["off"]
    assert "rigid parts leave" in m["reason"] and "estimated" in m["reason"]


def test_auto_prices_a_short_clip_whole(parts):
    """40 frames of rigid slabs, fewer than the pilot's window and one default fragment: the pilot is
    the whole clip coded both ways, the mode is kept and the file is the one ``on`` writes."""
    anim = parts[0]
    assert MOTION_MIN_FRAMES <= anim.n_frames < MOTION_PILOT_FRAMES
    opts = dict(target_kg=0.2, shapes=0)
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(**opts, motion="auto"), return_report=True)
    m = rep["motion"]
    assert m["chosen"] == "on" and m["priced"] == "window" and m["window"] == [0, anim.n_frames], m
    assert m["estimated_bytes"]["on"] < 0.9 * m["estimated_bytes"]["off"], m
    assert data == encode_animation(anim, PARAMS, EncodeOptions(**opts, motion="on"))
    assert len(data) < 0.9 * len(encode_animation(anim, PARAMS, EncodeOptions(**opts)))


def test_auto_left_off_by_the_cheap_test():
    """A waving sheet: the rigid parts explain little (ratio above ``MOTION_TEST_RATIO``), so no model
    is fitted and no pilot coded; the file is the one without the mode, byte for byte."""
    from meshlab_motion.codec.encode import MOTION_TEST_RATIO

    anim = waving_sheet()
    opts = dict(target_kg=0.2, fragment_frames=16, shapes=0)
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(**opts, motion="auto"), return_report=True)
    m = rep["motion"]
    assert m["chosen"] == "off" and m["rigid_ratio"] > MOTION_TEST_RATIO, m
    assert "pilot_bytes" not in m and "parts" not in m  # neither a pilot nor a model
    assert f"{m['rigid_ratio']:.2f}" in m["reason"]
    assert data == encode_animation(anim, PARAMS, EncodeOptions(**opts))


def test_auto_off_on_few_frames_and_under_a_long_sequence_bound():
    """``auto`` is off without a model on fewer than ``MOTION_MIN_FRAMES`` frames, and under a
    per-frame bound on more than ``MOTION_PILOT_FRAMES`` frames (the plans' pilots miss the fragment
    the bound makes dearest): the file is the one without the mode. ``on`` keeps that bound, every
    frame within it, and pays on the rigid slabs."""
    anim = rigid_parts(MOTION_MIN_FRAMES - 1)[0]
    opts = dict(target_kg=0.2, fragment_frames=16, shapes=0)
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(**opts, motion="auto"), return_report=True)
    assert rep["motion"]["chosen"] == "off" and "15 frames are too few" in rep["motion"]["reason"]
    assert data == encode_animation(anim, PARAMS, EncodeOptions(**opts))
    long = rigid_parts(72)[0]
    bound = dict(opts, max_frame_kg="auto")
    data, rep = encode_animation(long, PARAMS, EncodeOptions(**bound, motion="auto"), return_report=True)
    assert rep["motion"]["chosen"] == "off" and "--max-frame-kg" in rep["motion"]["reason"]
    assert data == encode_animation(long, PARAMS, EncodeOptions(**bound))
    on = encode_animation(long, PARAMS, EncodeOptions(**bound, motion="on"))
    assert forge.parse(on).header["flags"] & B.FLAG_MOTION and len(on) < 0.9 * len(data)
    _assert_frames_within(long, on, FRAME_KG_FACTOR * 0.2)


def test_rigid_residual_ratio():
    """The cheap test's ratio: rigid slabs leave almost nothing (their parts are found), a waving sheet
    leaves more than it had; the ratio is the same on a second call (seeded)."""
    anim, truth, _ = rigid_parts(72)
    sample = anim.frames[np.linspace(0, 71, 16).astype(int)]
    r, labels = mc.rigid_residual_ratio(sample, anim.faces, 8, 1e-3)
    assert r < 0.7  # what is left: the static shape
    # the test's parts (not merged) are pieces of the slabs: each within one slab
    assert all(np.unique(truth[labels == p]).size == 1 for p in range(int(labels.max()) + 1))
    assert mc.rigid_residual_ratio(sample, anim.faces, 8, 1e-3)[0] == pytest.approx(r, rel=1e-9)
    sheet = waving_sheet()
    assert mc.rigid_residual_ratio(sheet.frames[::5][:16], sheet.faces, 8, 1e-3)[0] > 0.9


def test_options():
    with pytest.raises(ParameterError, match="motion"):
        EncodeOptions(motion="yes")
    with pytest.raises(ParameterError, match="motion_parts"):
        EncodeOptions(motion="on", motion_parts=0)
    assert EncodeOptions().motion == "off"
    assert EncodeOptions(target_kg=0.2, motion="auto", max_frame_kg="auto").motion == "auto"
    assert EncodeOptions(target_kg=0.2, motion="on", max_frame_kg=0.3).max_frame_kg == 0.3


def test_motion_golden_file():
    """The version-5 golden file of the mode decodes to its frames, whole and by frame range, and the
    encoder writes the same container again."""
    golden = make_golden.GOLDEN_MOTION.read_bytes()
    assert golden[4:6] == bytes([B.FORMAT_VERSION, 0])
    f = forge.parse(golden)
    assert f.header["flags"] == B.FLAG_MOTION and len(f.records) == 3
    expected = np.load(make_golden.EXPECTED_MOTION)
    assert_positions_close(decode_bytes(golden).animation.frames, expected)
    assert_positions_close(decode_bytes(golden, frames="9:15").animation.frames, expected[9:15])
    new = make_golden.encode_golden_motion()
    assert forge.parse(new).sections[-1][0] == f.sections[-1][0] == B.SECTION_MOTION
    assert abs(len(new) - len(golden)) <= 0.01 * len(golden)


def bending_bar(frames: int = 64, n: int = 24):
    """A ribbon of ``n`` x 4 vertices (every one on a triangle) whose two halves turn apart about its
    middle (up to 60 degrees) with a wobble: two rigid parts whose blended weights meet where it bends."""
    from meshlab_motion.sequence import Animation

    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-0.1, 0.1, 4), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange(V.shape[0]).reshape(n, 4)
    quads = [(idx[i, j], idx[i + 1, j], idx[i + 1, j + 1]) for i in range(n - 1) for j in range(3)]
    quads += [(idx[i, j + 1], idx[i, j], idx[i + 1, j + 1]) for i in range(n - 1) for j in range(3)]
    F = np.asarray(quads, dtype=np.int64)
    t = np.arange(frames)
    angle = np.radians(60) * np.sin(2 * np.pi * t / frames) + 0.02 * np.sin(1.3 * t)
    X = np.repeat(V[None], frames, axis=0)
    for f in range(frames):
        for side in (-1, 1):
            a = side * angle[f] / 2
            R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            sel = np.sign(V[:, 0]) == side
            X[f, sel] = V[sel] @ R.T
    return Animation(X, F, [f"{k:04d}.obj" for k in range(frames)])


def test_decoded_error_is_the_error_the_input_sees_over_the_contraction():
    """``fragment_coder.decoded_error2`` of frames with the motion removed is the squared error of the
    same frames with the motion put back (``apply_motion``), over the model's contraction; the pilot's
    contraction of a bending bar is below 1 (its parts' blended weights shrink an error) and a file
    coded with it reaches its target from below, closer than the denominators' scaling alone."""
    from meshlab_motion.codec import plan as pl
    from meshlab_motion.codec.encode import choose_motion
    from meshlab_motion.codec.fragment_coder import EncodeMemo, Job, decoded_error2
    from meshlab_motion.codec.shared import CodecCache

    anim = bending_bar()
    source = FrameSource.from_animation(anim)
    opts = EncodeOptions(target_kg=0.5, motion="on", shapes=0)
    model, log, _ = choose_motion(source, PARAMS, opts, CodecCache())
    assert 0.5 < log["contraction"] < 1.0 and model.contraction == log["contraction"]
    frames = np.arange(anim.n_frames)
    Y = mc.remove_motion(anim.frames, model, frames)
    Yhat = Y + np.random.default_rng(0).normal(scale=1e-3, size=Y.shape)
    ctx = pl.pilot_context(source, PARAMS, opts.replace(motion="off"), EncodeMemo(CodecCache()), Y, model)
    seen = ((mc.apply_motion(Y, model, frames) - mc.apply_motion(Yhat, model, frames)) ** 2).sum()
    job = Job(0, 0, anim.n_frames, 0)
    assert decoded_error2(ctx, job, Y, Yhat) == pytest.approx(seen / model.contraction, rel=1e-9)
    data = encode_animation(anim, PARAMS, opts)
    kg = input_kg(anim, decode_bytes(data).animation.frames)
    assert 0.5 * np.sqrt(model.contraction) < kg <= 0.5 * (1 + 1e-6)


def test_motion_on_keeps_the_short_sequence_bound(parts):
    """``motion="on"`` with ``max_frame_kg="short"`` (``compress -o``'s default) on a 40-frame sequence:
    the frames with the motion removed are coded within the bound measured against the input's frames
    (``FragmentCoder._frame_dens``), and every decoded frame is within it (the mode used to drop the
    bound; a corrections block, which the writer once put before the motion block, then decodes)."""
    anim = parts[0]
    opts = EncodeOptions(target_kg=0.2, motion="on", max_frame_kg="short", choose="auto")
    data, rep = encode_animation(anim, PARAMS, opts, return_report=True)
    assert forge.parse(data).header["flags"] & B.FLAG_MOTION
    assert input_kg(anim, decode_bytes(data).animation.frames) <= 0.2 * (1 + 1e-6)
    _assert_frames_within(anim, data, FRAME_KG_FACTOR * 0.2)


def test_motion_block_goes_before_the_frame_corrections():
    """The writer puts version 5's motion block right after a record's chunks, before its per-frame
    corrections block: where the decoder (``decode.correction_block``) reads them."""
    from meshlab_motion.codec.decode import correction_block
    from meshlab_motion.codec.encode import with_motion_block
    from meshlab_motion.codec.entropy import write_blob

    anim = rigid_parts(24, 6)[0]
    data = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.5, max_frame_kg=0.5, shapes=0))
    (entry,) = forge.parse(data).table
    rec = data[entry["offset"] : entry["offset"] + entry["length"]]
    head = B.unpack_fragment_head(rec, "fragment")
    coded = rec[: head.length] + write_blob(b"corrections")  # a record whose corrections are not empty
    assert with_motion_block(coded, False) == coded
    written = with_motion_block(coded, True)
    assert written == rec[: head.length] + write_blob(b"") + write_blob(b"corrections")
    assert correction_block(written, head, "fragment 0", motion=True) == b"corrections"


def blended_strip(frames: int = 40, nx: int = 24, ny: int = 8, noise: float = 2e-3):
    """A connected strip whose halves turn about different axes: the parts' weights blend across the
    joint (contraction about 0.95), with seeded noise, a duplicate of vertex 5 used by one face (merged by
    the cleaning) and an unreferenced vertex far away (removed): the per-frame bound must be kept in the
    input's frames through the blend, the cleaning and the corrections."""
    u, v = np.meshgrid(np.linspace(0, 2, nx), np.linspace(0, 0.5, ny), indexing="ij")
    V0 = np.stack([u.ravel(), v.ravel(), np.zeros(nx * ny)], 1)
    k = np.arange(nx * ny).reshape(nx, ny)[:-1, :-1].ravel()  # quads (k, k + ny, k + ny + 1, k + 1)
    faces = np.stack([np.stack([k, k + ny, k + ny + 1], 1), np.stack([k, k + ny + 1, k + 1], 1)], 1)
    faces = faces.reshape(-1, 3)
    t = np.linspace(0, 1, frames)
    left = V0[:, 0] < 1.0
    c = np.array([1.0, 0.25, 0.0])
    X = np.empty((frames, len(V0), 3))
    for f in range(frames):
        R1 = mc.rotation_matrices(np.array([0, 0.0, 1.5 * t[f]]))
        R2 = mc.rotation_matrices(np.array([0, -2.5 * t[f], 0.3 * t[f]]))
        X[f, left] = (V0[left] - c) @ R1.T + c + [0, 0.3 * t[f], 0]
        X[f, ~left] = (V0[~left] - c) @ R2.T + c + [0.1 * t[f], 0, 0.2 * t[f]]
    rng = np.random.default_rng(0)
    X += noise * rng.standard_normal(X.shape)
    X = np.concatenate([X, X[:, 5:6], 3 * rng.standard_normal((frames, 1, 3))], 1)
    first = int(np.flatnonzero((faces == 5).any(axis=1))[0])
    faces[first][faces[first] == 5] = len(V0)
    return Animation(X, faces, tuple(f"{f + 1:04d}.obj" for f in range(frames)))


def test_frame_bound_kept_through_blended_parts_and_corrections():
    """Where parts blend, the frames coded (motion removed) have another spread than the input's: the
    bound is measured against the input's (``FragmentCoder._frame_dens``; with Y's own spread a frame of
    this strip decoded at KG 0.238 % under a 0.21 % bound), some frames get corrections (in Y, before
    the motion is put back), and every decoded input frame is within the bound, whole or by range."""
    anim = blended_strip()
    opts = EncodeOptions(target_kg=0.2, max_frame_kg=0.21, motion="on", shapes=0, fragment_frames=16)
    data, rep = encode_animation(anim, PARAMS, opts, return_report=True)
    flags = forge.parse(data).header["flags"]
    assert flags & B.FLAG_MOTION and flags & B.FLAG_FRAME_CORRECTIONS
    assert rep["motion"]["contraction"] < 0.99  # the parts blend
    _assert_frames_within(anim, data, 0.21)
    assert any(f["corrected_frames"] for f in rep["fragments"]), rep["fragments"]
    # each fragment's reported worst frame is the input's (the motion put back), as the file decodes:
    # its KG to float rounding (the encoder's frames went through the motion twice; 1e-9 relative, far
    # above ~1e-14 of rounding and far below the 1.07 x of Y's spread the fix removed)
    whole = decode_bytes(data).animation.frames
    kg = metrics.per_frame_kg(anim.frames, whole)
    for f in rep["fragments"]:
        a, b = f["frames"]
        frame, worst = f["worst_frame"]
        assert a <= frame < b and worst == pytest.approx(kg[a:b].max(), rel=1e-9)
        assert kg[frame] == pytest.approx(worst, rel=1e-9)  # (not argmax: a near tie may flip it)
    # a range takes other floating-point paths than the whole (conftest.FLOAT_PATH_RTOL says why)
    assert_positions_close(decode_bytes(data, frames=(5, 23)).animation.frames, whole[5:23])


def test_compress_motion_flag(parts, tmp_path, capsys):
    """``compress -o --motion on`` writes the mode's file and says so; ``--motion-parts 0`` is one
    line naming the flag."""
    from meshlab_motion.cli import main
    from meshlab_motion.exchange.write import write_sequence

    src = tmp_path / "slabs"
    write_sequence(src, parts[0])
    out = tmp_path / "slabs.mmc"
    assert main(["compress", str(src), "-o", str(out), "--target-kg", "0.2", "--motion", "on"]) == 0
    text = capsys.readouterr().out
    assert "motion compensation: asked for (motion on)" in text
    assert forge.parse(out.read_bytes()).header["flags"] & B.FLAG_MOTION
    assert "bound 0.24%" in text  # the short sequence's per-frame bound is kept with the mode
    assert main(["compress", str(src), "-o", str(out), "--motion", "on", "--motion-parts", "0",
                 "--overwrite", "-q"]) == 2
    assert "--motion-parts" in capsys.readouterr().err


def test_compress_chooses_motion_by_default(parts, tmp_path, capsys):
    """``compress -o`` is ``--motion auto`` by default and prints what it chose, on a short sequence
    (40 frames: the pilot is the whole clip) under its per-frame bound too; ``--motion on`` goes with
    ``--max-frame-kg``."""
    from meshlab_motion.cli import main
    from meshlab_motion.exchange.write import write_sequence

    src = tmp_path / "slabs"
    write_sequence(src, parts[0])
    out = tmp_path / "slabs.mmc"
    assert main(["compress", str(src), "-o", str(out), "--target-kg", "0.2"]) == 0
    text = capsys.readouterr().out
    assert "motion compensation: motion on: " in text and "frames 0..39 coded" in text, text
    assert "bound 0.24%" in text
    assert main(["compress", str(src), "-o", str(out), "--target-kg", "0.2", "--max-frame-kg", "0.3",
                 "--motion", "on", "--overwrite"]) == 0
    text = capsys.readouterr().out
    assert "asked for (motion on)" in text and "bound 0.3%" in text, text
    _assert_frames_within(parts[0], out.read_bytes(), 0.3)


def test_auto_decides_the_same_for_fragments_and_one_block(monkeypatch):
    """The choice is priced at the default fragment length whatever length is asked for
    (``encode.pricing_options``): the default's fragments and one block get the same model, the same
    estimates and the same on/off (they used to be priced on what each wrote: the one block's pilot
    window against its own single fragment); at the default length the file reuses the winner's plan
    and its bytes are those of a plan made afresh. (The default's own pricing against one block is
    turned off: it would write the one block here, and the estimate checked is the fragments'.)"""
    from meshlab_motion.codec import encode as enc

    monkeypatch.setattr(enc, "BLOCK_PRICED_SPREAD", float("inf"))
    anim = rigid_parts(72)[0]  # 2 default fragments: both plans price the shapes' pilot
    opts = dict(target_kg=0.2, motion="auto")
    frag, rf = encode_animation(anim, PARAMS, EncodeOptions(**opts), return_report=True)
    one = EncodeOptions(**opts, fragment_frames=10**6)
    block, rb = encode_animation(anim, PARAMS, one, return_report=True)
    mf, mb = rf["motion"], rb["motion"]
    assert mf["priced"] == mb["priced"] == "plans", mf["reason"]
    assert mf["chosen"] == mb["chosen"], (mf["reason"], mb["reason"])
    assert mf["estimated_bytes"] == mb["estimated_bytes"]
    assert mf["section_bytes"] == mb["section_bytes"]
    assert len(rb["fragments"]) == 1 and len(rf["fragments"]) == 2
    # the estimate of the file written is its size within 10 %
    est = mf["estimated_bytes"][mf["chosen"]]
    assert abs(est / len(frag) - 1.0) < 0.1, (mf["estimated_bytes"], len(frag))
    # the reused plan writes what a fresh plan writes ("on" and "off" plan afresh)
    assert frag == encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.2, motion=mf["chosen"]))


def test_the_fit_and_the_kg_denominators_share_one_read_of_the_frames():
    """``encode.fit_motion_dens``: the model and both KG denominators from the fit's one pass over the
    frames are those of the fit followed by a second pass (the same blocks, the same sums in the same
    order: equal floats), and the frames are read once, 64 at a time (150 frames: three blocks)."""
    from meshlab_motion.codec import encode as E

    anim = rigid_parts(150)[0]
    source = FrameSource.from_animation(anim)
    reads = []

    class Counted:  # the source, its reads of more than one frame counted (the parts' sample reads 1)
        def __getattr__(self, name):
            return getattr(source, name)

        def frames(self, a, b):
            reads.append((a, b))
            return source.frames(a, b)

    options = EncodeOptions(target_kg=0.2, motion="on")
    model, den, den_removed = E.fit_motion_dens(Counted(), options)
    blocks = [(a, min(a + 64, 150)) for a in range(0, 150, 64)]
    assert [r for r in reads if r[1] - r[0] > 1] == blocks
    again = mc.fit_motion(source, options.motion_parts, shift_step=E.motion_shift_step(source, options))
    np.testing.assert_array_equal(model.q, again.q)  # integers
    dx = dy = 0.0  # the second pass the fit replaced (encode.motion_dens until 2026-12-25)
    for a, b in blocks:
        X = source.frames(a, b)
        dx += E._input_den(source, X, a)
        dy += E._input_den(source, mc.remove_motion(X, again, np.arange(a, b)), a)
    assert (den, den_removed) == (dx, dy)  # exact: the same float operations in the same order, one process


@pytest.mark.slow
def test_short_clip_kept_on_two_workers_gives_the_bytes_of_one_process(parts, tmp_path):
    """The short clip's decision on workers (the model planned on a worker, priced and its contraction
    measured in the parent: ``encode.contraction_deferred``) writes the file of one process."""
    from meshlab_motion import exchange
    from meshlab_motion.codec import encode_stream
    from meshlab_motion.exchange.write import write_sequence
    from meshlab_motion.parallel import Runner

    src = tmp_path / "slabs"
    write_sequence(src, parts[0])  # (separate slabs: contraction 1; no short clip of the fixtures that
    # blends passes the cheap test, so the contraction's own agreement is checked on the slabs only)
    options = EncodeOptions(target_kg=0.2, max_frame_kg="short", motion="auto")
    out = []
    for n in (1, 2):
        with Runner(n) as runner:
            source = exchange.open_sequence(src, runner=runner)
            rep = encode_stream(source, PARAMS, None, options, runner=runner)
        out.append((rep.pop("data"), rep["motion"]))
    assert out[1][0] == out[0][0]
    assert out[0][1]["chosen"] == out[1][1]["chosen"] == "on"
    assert out[1][1]["contraction"] == out[0][1]["contraction"]  # in the parent both times


def test_short_clip_at_a_quality_keeps_contraction_one(parts):
    """The short clip's deferred contraction is a KG target's only (a quality or step target scales
    nothing by it): kept at a quality, the model's contraction is 1, as ``measured_contraction`` leaves
    it, and the file is the one ``on`` writes."""
    anim = parts[0]
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(quality=10, shapes=0, motion="auto"),
                                 return_report=True)
    m = rep["motion"]
    assert m["chosen"] == "on" and m["priced"] == "window" and "contraction" not in m, m
    assert data == encode_animation(anim, PARAMS, EncodeOptions(quality=10, shapes=0, motion="on"))
