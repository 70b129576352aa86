"""Per-part motion compensation (format version 5: SECTION_MOTION, FLAG_MOTION; codec/compensation.py):
an analytic rigid-parts fixture (three separate slabs, each moving rigidly), the model's round trips,
files with the mode (KG, random access, progressive and truncated decoding), forged MOTION sections and
motion blocks, the options' checks."""

from __future__ import annotations

import forge
import numpy as np
import pytest
from conftest import assert_positions_close
from golden import make_golden

from meshlab_motion.codec import EncodeOptions, decode_bytes, encode_animation
from meshlab_motion.codec import bitstream as B
from meshlab_motion.codec import compensation as mc
from meshlab_motion.codec.encode import input_kg
from meshlab_motion.errors import BitstreamError, DamagedFileWarning, ParameterError
from meshlab_motion.method import Params
from meshlab_motion.sequence import FrameSource

PARAMS = Params(clusters=1, segments=1)


def rigid_parts(frames: int = 40, n: int = 8):
    return make_golden.rigid_parts(frames, n)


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


def test_auto_keeps_it_where_it_pays(parts):
    anim = parts[0]
    data, rep = encode_animation(
        anim, PARAMS, EncodeOptions(target_kg=0.2, fragment_frames=16, shapes=0, motion="auto"),
        return_report=True,
    )
    assert rep["motion"]["chosen"] == "on", rep["motion"]["reason"]
    assert rep["motion"]["estimated_bytes"]["on"] < rep["motion"]["estimated_bytes"]["off"]


def test_options():
    with pytest.raises(ParameterError, match="motion"):
        EncodeOptions(motion="yes")
    with pytest.raises(ParameterError, match="max_frame_kg"):
        EncodeOptions(target_kg=0.2, motion="on", max_frame_kg="auto")
    with pytest.raises(ParameterError, match="motion_parts"):
        EncodeOptions(motion="on", motion_parts=0)
    assert EncodeOptions().motion == "off"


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
    assert main(["compress", str(src), "-o", str(out), "--motion", "on", "--motion-parts", "0",
                 "--overwrite", "-q"]) == 2
    assert "--motion-parts" in capsys.readouterr().err
