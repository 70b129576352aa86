"""End-to-end codec: round trips, progressive prefixes, rate control, corruption, determinism, golden."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from golden import make_golden
from threadpoolctl import threadpool_limits

from meshlab_motion import Animation, metrics
from meshlab_motion.codec import bitstream, decode_bytes, encode_animation, file_info
from meshlab_motion.codec.bitstream import SECTION_ORDER, read_container
from meshlab_motion.errors import BitstreamError, ParameterError, UnsupportedVersionError
from meshlab_motion.method import Params
from meshlab_motion.sequence import restore_input_order


@pytest.fixture(scope="module")
def wave():
    return make_golden.golden_animation()


@pytest.fixture(scope="module")
def params():
    return make_golden.golden_params()


@pytest.fixture(scope="module")
def coded(wave, params):
    data, rep = encode_animation(wave, params, step=2e-3, return_report=True)
    return data, rep


def test_round_trip_fine_step_reaches_quantization_precision(wave, params):
    step = 1e-6
    data = encode_animation(wave, params, step=step)
    dec = decode_bytes(data)
    err = np.abs(dec.animation.frames - wave.frames).max()
    # orthonormal transforms: the error per coordinate is bounded by the coefficients' errors
    assert err < step * np.sqrt(wave.n_vertices * wave.n_frames)
    assert metrics.kg_error(wave.frames, dec.animation.frames) < 1e-3
    a = dec.animation
    assert a.names == wave.names and np.array_equal(a.faces, wave.faces)
    assert np.array_equal(a.cleaning.original_faces, wave.cleaning.original_faces)
    assert dec.complete and all(p == dec.header.n_planes for p in dec.planes_decoded)


@pytest.mark.parametrize("temporal", ["klt", "dct", "none"])
def test_every_time_transform_round_trips(wave, params, temporal):
    data = encode_animation(wave, params, step=1e-4, temporal=temporal)
    dec = decode_bytes(data)
    assert dec.header.temporal == {"klt": 2, "dct": 1, "none": 0}[temporal]
    assert metrics.kg_error(wave.frames, dec.animation.frames) < 0.05


def test_report_bytes_by_section(coded, wave):
    data, rep = coded
    assert rep["bytes"] == len(data)
    assert sum(rep["bytes_by_section"].values()) == len(data)
    assert set(rep["bytes_by_section"]) >= {"header", "connectivity", "cleaning", "labels", "coefficients"}
    assert rep["bpvf"] == pytest.approx(8 * len(data) / (wave.n_frames * wave.n_vertices))
    assert rep["kg"] == pytest.approx(metrics.kg_error(wave.frames, decode_bytes(data).animation.frames))


def test_progressive_prefixes_error_falls(coded, wave):
    data, _ = coded
    secs = read_container(data)
    start = secs[bitstream.SECTION_COEFFICIENTS].offset
    cuts = np.linspace(start, len(data), 7).astype(int)
    errs = []
    for n in cuts:
        dec = decode_bytes(data, max_bytes=int(n))
        errs.append(metrics.kg_error(wave.frames, dec.animation.frames))
        assert dec.complete == (n == len(data))
    assert errs[0] > errs[-1]
    assert all(b <= a + 1e-12 for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] == pytest.approx(metrics.kg_error(wave.frames, decode_bytes(data).animation.frames))


def test_truncated_before_coefficients_is_rejected(coded):
    data, _ = coded
    secs = read_container(data)
    for sid in SECTION_ORDER[:-1]:
        s = secs[sid]
        if not s.length:  # an empty section (attributes of a triangle mesh) cannot be cut inside
            continue
        with pytest.raises(BitstreamError, match=f"truncated in section {s.name}|truncated inside"):
            decode_bytes(data[: s.offset + max(s.length - 1, 0)] if s.length else data[: s.offset - 1])
    with pytest.raises(BitstreamError, match="too short|truncated"):
        decode_bytes(data[:10])


def test_bit_flips_are_detected_in_every_section(coded):
    data, _ = coded
    secs = read_container(data)
    for s in secs.values():
        if not s.length:
            continue
        for where in (s.offset, s.offset + s.length // 2, s.offset + s.length - 1):
            d = bytearray(data)
            d[where] ^= 0x10
            with pytest.raises(BitstreamError, match=f"CRC mismatch in section {s.name}"):
                decode_bytes(bytes(d))
    d = bytearray(data)
    d[7] ^= 1  # section count / directory
    with pytest.raises(BitstreamError):
        decode_bytes(bytes(d))


def test_truncated_file_with_flip_in_a_complete_chunk_names_the_chunk(coded):
    data, _ = coded
    secs = read_container(data)
    c = secs[bitstream.SECTION_COEFFICIENTS]
    d = bytearray(data[:-3])  # cut: the section CRC cannot be checked, chunk CRCs are
    d[c.offset + 1] ^= 0x01
    with pytest.raises(BitstreamError, match="CRC mismatch in coefficient chunk"):
        decode_bytes(bytes(d))


def _rebuild(data, replace):
    secs = read_container(data)
    return bitstream.write_container([(sid, replace.get(sid, s.data)) for sid, s in secs.items()])


def test_forged_header_counts_fail_before_allocation(coded):
    data, _ = coded
    h = bitstream.unpack_header(read_container(data)[bitstream.SECTION_HEADER].data)
    import dataclasses

    forged = dataclasses.replace(h, n_vertices=2**31 - 1, n_original=2**31 - 1)
    bad = _rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_header(forged)})
    with pytest.raises(BitstreamError, match="vertex count"):
        decode_bytes(bad)
    forged = dataclasses.replace(h, n_faces=h.n_faces + 1)
    with pytest.raises(BitstreamError, match="cleaned faces"):
        decode_bytes(_rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_header(forged)}))
    forged = dataclasses.replace(h, n_planes=h.n_planes + 1)
    with pytest.raises(BitstreamError, match="index section"):
        decode_bytes(_rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_header(forged)}))


def test_unknown_version_is_rejected(coded):
    data, _ = coded
    d = bytearray(data)
    d[4] = bitstream.FORMAT_VERSION + 1
    with pytest.raises(UnsupportedVersionError, match="not supported"):
        decode_bytes(bytes(d))


def test_frame_range_decodes_only_its_clusters(coded, wave):
    data, _ = coded
    full = decode_bytes(data)
    fl = full.analysis.frame_labels
    c_last = int(fl[-1])
    part = decode_bytes(data, frames="9:12")
    assert part.animation.names == wave.names[9:12]
    assert np.array_equal(part.animation.frames, full.animation.frames[9:12])
    assert part.planes_decoded[c_last] is not None
    assert all(
        part.planes_decoded[c] is None for c in set(range(len(part.planes_decoded))) - set(fl[9:12].tolist())
    )
    with pytest.raises(ParameterError):
        decode_bytes(data, frames="20:30")


def test_target_kg_is_honoured(wave, params):
    for target in (1.0, 0.2):
        data, rep = encode_animation(wave, params, target_kg=target, return_report=True)
        kg = metrics.kg_error(wave.frames, decode_bytes(data).animation.frames)
        assert kg <= target
        assert kg > 0.3 * target  # the step is not needlessly fine
        assert rep["kg"] == pytest.approx(kg)
    with pytest.raises(ParameterError, match="at most one"):
        encode_animation(wave, params, target_kg=1.0, step=0.1)


def test_target_bpvf_is_honoured(wave, params):
    data, rep = encode_animation(wave, params, target_bpvf=40.0, return_report=True)
    assert rep["bpvf"] <= 40.0 and len(data) * 8 / (wave.n_frames * wave.n_vertices) <= 40.0
    with pytest.raises(ParameterError, match="cannot be reached"):
        encode_animation(wave, params, target_bpvf=0.5)


def test_cleaning_map_and_input_order_survive(params):
    X, faces, names = make_golden.wave_grid()
    X0 = np.concatenate([X, X[:, [3]], X[:, :1] * 0 + 5.0], axis=1)  # a duplicate and an unused vertex
    faces0 = np.concatenate([faces, [[81, 4, 13]]])  # a face on the duplicate of vertex 3
    from meshlab_motion.clean import clean_sequence

    Xc, fc, cl = clean_sequence(X0, faces0)
    anim = Animation(Xc, fc, names, cl)
    dec = decode_bytes(encode_animation(anim, params, step=1e-6))
    a = dec.animation
    assert np.array_equal(a.faces, fc) and np.array_equal(a.cleaning.original_faces, faces0)
    assert np.array_equal(a.cleaning.to_clean, cl.to_clean)
    back = restore_input_order(a.frames, a.cleaning)
    assert back.shape == X0.shape and np.abs(back - X0).max() < 1e-3
    assert np.array_equal(back[:, 82], X0[:, 82])  # removed vertex: exact


@pytest.mark.parametrize("threads", [1, 2])
def test_decoder_identical_across_thread_counts(coded, threads):
    # the grid is symmetric: its segments' Laplacians have repeated eigenvalues
    data, _ = coded
    with threadpool_limits(1):
        ref = decode_bytes(data).animation.frames
    with threadpool_limits(threads):
        out = decode_bytes(data).animation.frames
    assert np.array_equal(ref, out)


def test_golden_file_reencodes_identically_and_decodes_to_expected_frames():
    golden = make_golden.GOLDEN.read_bytes()
    assert golden[:4] == bitstream.MAGIC
    assert golden[4] == bitstream.FORMAT_VERSION
    assert make_golden.encode_golden() == golden
    expected = np.load(make_golden.EXPECTED)
    out = decode_bytes(golden).animation.frames
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)


def test_version_1_golden_file_still_decodes_to_the_same_frames():
    old = make_golden.GOLDEN_V1.read_bytes()
    assert old[4] == 1
    dec = decode_bytes(old)
    np.testing.assert_allclose(dec.animation.frames, np.load(make_golden.EXPECTED), rtol=0, atol=1e-12)
    assert dec.animation.surface is None and file_info(old)["format_version"] == 1


def test_quad_golden_file_keeps_polygons_uvs_and_materials():
    golden = make_golden.GOLDEN_QUADS.read_bytes()
    assert make_golden.encode_golden_quads() == golden
    dec = decode_bytes(golden)
    want = make_golden.quad_animation().surface
    got = dec.animation.surface
    np.testing.assert_array_equal(got.face_sizes, want.face_sizes)
    np.testing.assert_array_equal(got.face_corners, want.face_corners)
    np.testing.assert_array_equal(got.uv_index, want.uv_index)
    assert np.abs(got.uv - want.uv).max() <= 1 / 8192
    assert got.statements == want.statements
    np.testing.assert_allclose(dec.animation.frames, np.load(make_golden.EXPECTED), rtol=0, atol=1e-12)
    assert file_info(golden)["attributes"]["polygon_sizes"] == {4: 64}


def test_file_info(coded, wave):
    data, _ = coded
    info = file_info(data)
    assert info["bytes"] == len(data) and info["header"]["n_frames"] == wave.n_frames
    assert [s["name"] for s in info["sections"]][:2] == ["header", "names"]
    json.dumps(info)


def test_bad_calls():
    with pytest.raises(ParameterError, match="Animation"):
        encode_animation(np.zeros((2, 3, 3)), Params())
    anim = make_golden.golden_animation()
    with pytest.raises(ParameterError, match="step"):
        encode_animation(anim, make_golden.golden_params(), step=-1.0)
    with pytest.raises(ParameterError, match="temporal"):
        encode_animation(anim, make_golden.golden_params(), temporal="wavelet")


# --------------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------------


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "meshlab_motion", *map(str, args)], capture_output=True, text=True, timeout=300
    )


def test_cli_compress_decompress_info(tmp_path, wave):
    from meshlab_motion.exchange import load_sequence, write_obj_sequence

    src = tmp_path / "in"
    write_obj_sequence(src, wave.frames, wave.faces, wave.names)
    mmc = tmp_path / "a.mmc"
    rep = tmp_path / "r.json"
    r = _cli(
        "compress",
        src,
        "-S",
        "2",
        "-K",
        "2",
        "--max-segment-vertices",
        "60",
        "-o",
        mmc,
        "--target-kg",
        "0.5",
        "--report",
        rep,
        "-q",
    )
    assert r.returncode == 0, r.stderr
    report = json.loads(rep.read_text())
    f = report["file"]
    assert f["bytes"] == mmc.stat().st_size and f["kg_error"] <= 0.5
    assert set(f["bytes_by_section"]) >= {"header", "connectivity", "cleaning", "labels", "coefficients"}
    r = _cli("info", mmc, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["bytes"] == f["bytes"]
    r = _cli("info", mmc)
    assert "coefficients" in r.stdout
    out = tmp_path / "out"
    r = _cli("decompress", mmc, "-o", out)
    assert r.returncode == 0, r.stderr
    back = load_sequence(out)
    assert back.names == wave.names and np.array_equal(back.faces, wave.faces)
    assert metrics.kg_error(wave.frames, back.frames) <= 0.5 + 1e-9
    r = _cli("decompress", mmc, "-o", tmp_path / "part", "--frames", "2:4")
    assert r.returncode == 0 and sorted(p.name for p in (tmp_path / "part").iterdir()) == [
        "0003.obj",
        "0004.obj",
    ]
    info = json.loads(_cli("info", mmc, "--json").stdout)
    coeff = next(x for x in info["sections"] if x["name"] == "coefficients")
    r = _cli(
        "decompress", mmc, "-o", tmp_path / "prefix", "--max-bytes", coeff["offset"] + coeff["length"] // 2
    )
    assert r.returncode == 0 and "progressive prefix" in r.stdout, r.stderr
    coarse = load_sequence(tmp_path / "prefix")
    assert metrics.kg_error(wave.frames, coarse.frames) > metrics.kg_error(wave.frames, back.frames)
    bad = tmp_path / "bad.mmc"
    bad.write_bytes(mmc.read_bytes()[:-1][:60])
    r = _cli("decompress", bad, "-o", tmp_path / "o2")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "error:" in r.stderr


# --------------------------------------------------------------------------------------------------
# real data (subsets, skipped when ../shared/data is absent)
# --------------------------------------------------------------------------------------------------


@pytest.mark.realdata
def test_cow_subset_round_trip_keeps_input_connectivity(cow_dir):
    from meshlab_motion.exchange import load_sequence

    anim = load_sequence(cow_dir, frames=16)
    assert not anim.cleaning.is_identity  # two vertices coincide
    data, rep = encode_animation(anim, Params(clusters=1, segments=4), target_kg=0.5, return_report=True)
    dec = decode_bytes(data)
    a = dec.animation
    assert np.array_equal(a.cleaning.original_faces, anim.cleaning.original_faces)
    assert np.array_equal(a.faces, anim.faces)
    kg = metrics.kg_error(
        restore_input_order(anim.frames, anim.cleaning), restore_input_order(a.frames, a.cleaning)
    )
    assert kg <= 0.5 + 0.01
    assert rep["bytes_by_section"]["connectivity"] < 2.5 * anim.cleaning.original_faces.shape[0]


@pytest.mark.parametrize("k1", [0, 1, 3, 100])
def test_decoder_matches_encoder_reconstruction_for_every_klt_column_count(wave, params, k1):
    from meshlab_motion.codec import encode as E

    prep = E.prepare(wave, params)
    prep.k1 = [k1] * len(prep.coeffs)
    step = 1e-3
    qz = E._quantize_all(prep, step, E.DEFAULT_ROUNDING)
    data, _ = E.assemble(prep, step, E.DEFAULT_ROUNDING, E.DEFAULT_BIAS, qz)
    expect = E.reconstruct(prep, qz, step, E.DEFAULT_ROUNDING, E.DEFAULT_BIAS)
    out = decode_bytes(data).animation.frames
    np.testing.assert_allclose(out, expect, rtol=0, atol=1e-12)
    assert metrics.kg_error(wave.frames, out) < 1.0


def test_forged_sections_with_valid_crcs_raise_only_bitstream_errors(coded):
    """Mutate one section (bit flips, cuts, random bytes) and recompute every CRC: the decoder must
    either decode or raise BitstreamError -- never IndexError, ValueError from numpy, MemoryError."""
    data, _ = coded
    secs = read_container(data)
    ids = [sid for sid, s in secs.items() if s.length]
    rng = np.random.default_rng(7)
    raised = 0
    for _ in range(150):
        sid = ids[rng.integers(len(ids))]
        payload = bytearray(secs[sid].data)
        kind = rng.integers(3)
        if kind == 0:
            for _ in range(rng.integers(1, 4)):
                payload[rng.integers(len(payload))] ^= 1 << int(rng.integers(8))
        elif kind == 1:
            payload = payload[: rng.integers(len(payload))]
        else:
            payload[rng.integers(len(payload))] = int(rng.integers(256))
        forged = bitstream.write_container([(s, bytes(payload) if s == sid else secs[s].data) for s in secs])
        try:
            decode_bytes(forged)
        except BitstreamError:
            raised += 1
    assert raised > 100
