"""Per-frame corrections (format version 5, ``FLAG_FRAME_CORRECTIONS``): under a per-frame KG bound, a
frame still over it once its fragment is coded gets its residual coded on its own, in the fragment's
record; on an analytic sheet whose one frame (shrunk about its centre) is hard, that frame alone is
corrected, the record decodes alone, by frame, under a byte budget, and a damaged block is refused."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from conftest import FLOAT_PATH_RTOL, assert_positions_close
from golden import make_golden

from meshlab_motion import metrics
from meshlab_motion.codec import bitstream, correction, decode_bytes, file_info
from meshlab_motion.codec.decode import correction_block
from meshlab_motion.errors import BitstreamError, DamagedFileWarning

TARGET = 0.5
BOUND = 1.2 * TARGET
HARD = make_golden.HARD_FRAME


@pytest.fixture(scope="module")
def sheet():
    return make_golden.hard_frame_animation()


@pytest.fixture(scope="module")
def coded():
    return make_golden.encode_golden_corrected()


def header_flags(data: bytes) -> int:
    sections = bitstream.read_container(data)
    return bitstream.unpack_sequence_header(sections[bitstream.SECTION_HEADER].data).flags


def record_of(data: bytes, k: int = 0):
    f = file_info(data)["fragments"][k]
    rec = data[f["offset"] : f["offset"] + f["bytes"]]
    return f["offset"], rec, bitstream.unpack_fragment_head(rec, "f")


def test_only_the_hard_frame_is_corrected(sheet, coded):
    free = make_golden.encode_golden_corrected(max_frame_kg=None)
    kg_free = metrics.per_frame_kg(sheet.frames, decode_bytes(free).animation.frames)
    assert kg_free[HARD] > 2.5 * BOUND and np.delete(kg_free, HARD).max() <= BOUND  # one hard frame
    assert header_flags(free) == 0  # no bound: the file of version 4 but for the version field
    assert header_flags(coded) & bitstream.FLAG_FRAME_CORRECTIONS
    kg = metrics.per_frame_kg(sheet.frames, decode_bytes(coded).animation.frames)
    assert kg.max() <= BOUND * (1 + 1e-6), f"frame {kg.argmax()}: {kg.max():.4f} %"
    assert metrics.kg_error(sheet.frames, decode_bytes(coded).animation.frames) <= TARGET * (1 + 1e-6)
    _, rec, head = record_of(coded)
    found = correction.read_corrections(correction_block(rec, head, "f"), head.n_frames,
                                        _bases(coded), "f")
    assert [c.frame for c in found] == [HARD]  # its correction present, the others' not
    # cheaper than refining the whole fragment until frame 12 is within the bound
    refined = make_golden.encode_golden_corrected(frame_corrections=False)
    assert len(coded) < len(refined)
    assert header_flags(refined) == 0


def _bases(data: bytes):
    from meshlab_motion.codec.decode import V2File, _open

    src, _ = _open(data)
    return V2File(src).state.bases_of(0)


def test_golden_corrected_file(coded):
    golden = make_golden.GOLDEN_CORRECTED.read_bytes()
    assert golden[4] == bitstream.FORMAT_VERSION == bitstream.VERSION_6
    assert header_flags(golden) == bitstream.FLAG_FRAME_CORRECTIONS
    assert_positions_close(decode_bytes(golden).animation.frames, np.load(make_golden.EXPECTED_CORRECTED))
    assert abs(len(coded) - len(golden)) <= 0.01 * len(golden)
    _, rec, head = record_of(golden)
    assert len(correction_block(rec, head, "f")) > 0


def test_random_access_into_a_corrected_fragment(coded):
    full = decode_bytes(coded).animation.frames
    for sel in (slice(HARD, HARD + 1), slice(HARD - 1, HARD + 2), slice(0, 32, 31), slice(HARD + 1, None)):
        part = decode_bytes(coded, frames=sel).animation.frames
        assert_positions_close(part, full[sel])  # partial and full decodes: other float paths


def test_byte_budget_keeps_the_corrections(sheet, coded):
    whole = decode_bytes(coded, max_bytes=len(coded)).animation.frames
    assert_positions_close(whole, decode_bytes(coded).animation.frames)
    _, rec, head = record_of(coded)
    block = len(rec) - bitstream.FRAGMENT_HEAD_SIZE - head.side_length - head.coeff_length
    cut = decode_bytes(coded, max_bytes=len(coded) - head.coeff_length // 3)
    assert cut.bytes_used <= len(coded) - head.coeff_length // 3 and block > 0
    frames = cut.animation.frames
    assert np.isfinite(frames).all()
    # the correction is kept whole (counted with the side information) and still applied to the cut
    # frame, where it still lowers the error: the frame without it is worse
    (c,) = correction.read_corrections(correction_block(rec, head, "f"), head.n_frames, _bases(coded), "f")
    without = frames.copy()
    bases = _bases(coded)
    without[HARD] -= correction.correction_positions(c, bases, frames.shape[1], head.rounding, head.bias)
    kg = metrics.per_frame_kg(sheet.frames, frames)
    kg_without = metrics.per_frame_kg(sheet.frames, without)
    assert kg[HARD] < kg_without[HARD]
    # the other frames are the same arrays (only HARD was changed), so their KG is computed identically
    np.testing.assert_allclose(np.delete(kg, HARD), np.delete(kg_without, HARD), rtol=1e-12)


def test_a_file_cut_inside_the_block_decodes_without_it(coded):
    offset, rec, head = record_of(coded)
    end_chunks = offset + bitstream.FRAGMENT_HEAD_SIZE + head.side_length + head.coeff_length
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DamagedFileWarning)
        cut = decode_bytes(coded[: end_chunks + 3])
    assert not cut.complete
    base = cut.animation.frames
    full = decode_bytes(coded).animation.frames
    assert_positions_close(np.delete(base, HARD, axis=0), np.delete(full, HARD, axis=0))
    # the frame without its correction: farther from the full decode than any float path moves it
    diagonal = float(np.linalg.norm(np.ptp(full.reshape(-1, 3), axis=0)))
    assert np.abs(base[HARD] - full[HARD]).max() > 1e3 * FLOAT_PATH_RTOL * diagonal


def test_a_corrupted_block_is_refused(coded):
    offset, rec, head = record_of(coded)
    at = offset + len(rec) - 5  # inside the block's chunks
    bad = bytearray(coded)
    bad[at] ^= 0x40
    with pytest.raises(BitstreamError, match="CRC mismatch"):
        decode_bytes(bytes(bad))
    block = correction_block(rec, head, "f")
    bases = _bases(coded)
    with pytest.raises(BitstreamError, match="corrected frames"):
        correction.read_corrections(b"\x05" + block[1:], 2, bases, "f")  # more entries than frames
    with pytest.raises(BitstreamError, match="truncated|trailing"):
        correction.read_corrections(block[:-3], head.n_frames, bases, "f")
    with pytest.raises(BitstreamError, match="trailing"):
        correction.read_corrections(block + b"\x00", head.n_frames, bases, "f")
    with pytest.raises(BitstreamError, match="CRC mismatch"):
        correction.read_corrections(block[:-1] + bytes([block[-1] ^ 1]), head.n_frames, bases, "f")


def test_compress_frame_corrections_flag(tmp_path, sheet):
    from meshlab_motion import exchange
    from meshlab_motion.cli import main

    folder = tmp_path / "seq"
    exchange.write_obj_sequence(folder, sheet.frames, sheet.faces, list(sheet.names))
    flags = {}
    for fix in ("on", "off"):
        out = tmp_path / f"{fix}.mmc"
        assert main(["compress", str(folder), "-o", str(out), "--target-kg", "0.5", "--max-frame-kg", "auto",
                     "--frame-corrections", fix, "-S", "1", "--report", str(tmp_path / f"{fix}.json")]) == 0
        flags[fix] = header_flags(out.read_bytes())
        kg = json.loads((tmp_path / f"{fix}.json").read_text())["per_frame_kg"]
        assert max(kg) <= BOUND * (1 + 1e-6)
    assert flags == {"on": bitstream.FLAG_FRAME_CORRECTIONS, "off": 0}
    rep = json.loads((tmp_path / "on.json").read_text())
    assert [f.get("corrected_frames") for f in rep["file"]["fragments"]] == [[HARD]]
