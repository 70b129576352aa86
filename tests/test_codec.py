"""End-to-end codec: round trips, progressive prefixes, rate control, corruption, determinism, golden."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import warnings
import zlib

import numpy as np
import pytest
from conftest import assert_positions_close, fragment_heads
from golden import make_golden
from threadpoolctl import threadpool_limits

from meshlab_motion import Animation, metrics
from meshlab_motion.codec import (
    EncodeOptions,
    bitstream,
    decode_bytes,
    decode_file,
    encode_animation,
    file_info,
)
from meshlab_motion.codec.bitstream import ByteSource, read_container
from meshlab_motion.codec.decode import V2File
from meshlab_motion.errors import BitstreamError, DamagedFileWarning, ParameterError, UnsupportedVersionError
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
    data, rep = encode_animation(
        wave, params, EncodeOptions(step=2e-3, fragment_frames=4), return_report=True
    )
    return data, rep


def test_round_trip_fine_step_reaches_quantization_precision(wave, params):
    step = 1e-6
    data = encode_animation(wave, params, EncodeOptions(step=step))
    dec = decode_bytes(data)
    err = np.abs(dec.animation.frames - wave.frames).max()
    # orthonormal transforms: the error per coordinate is bounded by the coefficients' errors
    assert err < step * np.sqrt(wave.n_vertices * wave.n_frames)
    assert metrics.kg_error(wave.frames, dec.animation.frames) < 1e-3
    a = dec.animation
    assert a.names == wave.names and np.array_equal(a.faces, wave.faces)
    assert np.array_equal(a.cleaning.original_faces, wave.cleaning.original_faces)
    assert dec.complete and all(
        p == f["planes"] for p, f in zip(dec.planes_decoded, dec.fragments, strict=True)
    )


@pytest.mark.parametrize("temporal", ["klt", "dct", "none"])
def test_every_time_transform_round_trips(wave, params, temporal):
    data = encode_animation(wave, params, EncodeOptions(step=1e-4, temporal=temporal))
    dec = decode_bytes(data)
    assert {f["temporal"] for f in dec.fragments} == {{"klt": 2, "dct": 1, "none": 0}[temporal]}
    assert metrics.kg_error(wave.frames, dec.animation.frames) < 0.05


def test_report_bytes_by_section(coded, wave):
    data, rep = coded
    assert rep["bytes"] == len(data)
    assert sum(rep["bytes_by_section"].values()) == len(data)
    assert set(rep["bytes_by_section"]) >= {"header", "connectivity", "cleaning", "labels", "coefficients"}
    assert rep["bpvf"] == pytest.approx(8 * len(data) / (wave.n_frames * wave.n_vertices))
    assert rep["kg"] == pytest.approx(metrics.kg_error(wave.frames, decode_bytes(data).animation.frames))


def _layout(data):
    """Shared sections, fragment table entries, table offset of a version-2 file."""
    f = V2File(ByteSource(data))
    return f.sections, f.entries, f.shared_end


def test_coded_fixture_has_several_fragments(coded):
    data, rep = coded
    _, entries, _ = _layout(data)
    assert len(entries) == rep["n_fragments"] >= 2
    assert [e.first_frame for e in entries] == [f["frames"][0] for f in rep["fragments"]]


def test_progressive_prefixes_error_falls(coded, wave):
    data, _ = coded
    info = file_info(data)
    side, least = info["side_info_bytes"], info["min_budget_bytes"]
    assert side < least < len(data)
    cuts = np.linspace(least, len(data), 7).astype(int)
    errs = []
    for n in cuts:
        dec = decode_bytes(data, max_bytes=int(n))
        errs.append(metrics.kg_error(wave.frames, dec.animation.frames))
        assert dec.complete == (n == len(data))
        assert dec.bytes_used <= n
    assert errs[0] > errs[-1]
    assert all(b <= a + 1e-12 for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] == pytest.approx(metrics.kg_error(wave.frames, decode_bytes(data).animation.frames))
    with pytest.raises(ParameterError, match="side information"):
        decode_bytes(data, max_bytes=side - 1)
    # a budget that leaves a fragment no whole bit-plane would decode it to nothing: refused, not zeros
    with pytest.raises(ParameterError, match=f"not one whole bit-plane; ask for at least {least} bytes"):
        decode_bytes(data, max_bytes=least - 1)
    # the same budget gives the same frames whichever frames are asked for
    n = int(cuts[3])
    assert_positions_close(
        decode_bytes(data, max_bytes=n, frames="6:9").animation.frames,
        decode_bytes(data, max_bytes=n).animation.frames[6:9],
    )


def test_truncated_files(coded):
    data, _ = coded
    secs, entries, shared_end = _layout(data)
    for s in secs.values():  # cut inside the shared sections: nothing decodes
        short = data[: s.offset + max(s.length - 1, 0)] if s.length else data[: s.offset - 1]
        with pytest.raises(BitstreamError, match=f"^cut.mmc: file truncated in section {s.name}|inside"):
            decode_bytes(short, name="cut.mmc")
    with pytest.raises(BitstreamError, match="too short|truncated"):
        decode_bytes(data[:10])
    full = decode_bytes(data).animation.frames
    # cut inside fragment 1's chunks: fragment 0 decodes exactly, fragment 1 from its complete chunks,
    # later frames are missing; each decode says so in one warning naming the file
    e0, e1 = entries[0], entries[1]
    cut = data[: e1.offset + e1.length - 3]
    with pytest.warns(DamagedFileWarning, match=f"^cut.mmc: file truncated: {len(cut)} of at least "):
        d0 = decode_bytes(cut, frames=f"0:{e0.stop}", name="cut.mmc")
    assert_positions_close(d0.animation.frames, full[: e0.stop])
    with pytest.warns(DamagedFileWarning):
        d1 = decode_bytes(cut, frames=f"{e1.first_frame}:{e1.stop}")
    assert not d1.complete and d1.animation.frames.shape == full[e1.first_frame : e1.stop].shape
    with pytest.warns(DamagedFileWarning), pytest.raises(BitstreamError, match=f"frame {e1.stop} .* missing"):
        decode_bytes(cut, frames=f"0:{e1.stop + 1}")
    # all frames asked for: those the complete bytes give, and what is missing said once
    with pytest.warns(DamagedFileWarning) as got:
        d = decode_bytes(cut, name="cut.mmc")
    assert len(got) == 1 and str(got[0].message) == d.damage[0]
    assert d.damage[0].startswith(f"cut.mmc: file truncated: {len(cut)} of at least ")
    assert f"complete bytes give frames 0..{e1.stop - 1} of {len(full)} (fragment 1 from " in d.damage[0]
    assert f"frames {e1.stop}..{len(full) - 1} are missing" in d.damage[0]
    assert d.frames.tolist() == list(range(e1.stop)) and not d.complete
    assert_positions_close(d.animation.frames[: e0.stop], full[: e0.stop])
    # cut before fragment 1's top bit-plane is whole: its frames are missing, never zeros
    h1 = bitstream.unpack_fragment_head(data[e1.offset :], "f")
    cut = data[: e1.offset + bitstream.FRAGMENT_HEAD_SIZE + h1.side_length + 1]
    with pytest.warns(DamagedFileWarning, match=f"give frames 0..{e0.stop - 1} of [0-9]+; frames {e0.stop}"):
        d = decode_bytes(cut)
    assert d.frames.tolist() == list(range(e0.stop))
    with pytest.warns(DamagedFileWarning), pytest.raises(BitstreamError, match="is missing"):
        decode_bytes(cut, frames=f"{e1.first_frame}:{e1.stop}")
    cut = data[: e0.offset + 60]  # inside fragment 0's side information: nothing to decode
    with pytest.raises(BitstreamError, match="^cut.mmc: file truncated: .* no frame can be decoded"):
        decode_bytes(cut, name="cut.mmc")
    # the table and trailer cut off: the records are walked, every frame decodes exactly, said once
    last = entries[-1]
    with pytest.warns(DamagedFileWarning, match="give every frame exactly"):
        d = decode_bytes(data[: last.offset + last.length])
    assert_positions_close(d.animation.frames, full)
    assert d.complete


def test_appended_bytes_and_a_damaged_table_or_trailer_are_reported(coded):
    data, _ = coded
    full = decode_bytes(data).animation.frames
    with pytest.warns(DamagedFileWarning, match="^x.mmc: 7 bytes after its end .* are not part of it$"):
        d = decode_bytes(data + b"garbage", name="x.mmc")
    assert_positions_close(d.animation.frames, full)
    for where, what in ((-2, "its trailer is damaged"), (-30, "its fragment table is damaged")):
        bad = bytearray(data)
        bad[len(data) + where] ^= 0x40
        with pytest.warns(DamagedFileWarning, match=f"^x.mmc: {what}.*read from its own record"):
            d = decode_bytes(bytes(bad), name="x.mmc")
        assert_positions_close(d.animation.frames, full)
        assert d.complete and d.damage


def test_bit_flips_are_detected_in_every_section_and_fragment(coded):
    data, _ = coded
    secs, entries, _ = _layout(data)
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
    full = decode_bytes(data).animation.frames
    for k, e in enumerate(entries):
        for where in (e.offset + 9, e.offset + e.length // 2, e.offset + e.length - 1):
            d = bytearray(data)
            d[where] ^= 0x08
            with pytest.raises(
                BitstreamError, match=f"fragment {k} \\(frames {e.first_frame}..{e.stop - 1}\\)"
            ):
                decode_bytes(bytes(d))
            # the other fragments still decode
            other = entries[(k + 1) % len(entries)]
            part = decode_bytes(bytes(d), frames=f"{other.first_frame}:{other.stop}")
            assert_positions_close(part.animation.frames, full[other.first_frame : other.stop])


def test_truncated_fragment_with_flip_in_a_complete_chunk_names_it(coded):
    data, _ = coded
    _, entries, _ = _layout(data)
    e = entries[-1]
    d = bytearray(data[: e.offset + e.length - 1])  # last fragment cut: no table, chunk CRCs checked
    h = bitstream.unpack_fragment_head(data[e.offset :], "f")
    d[e.offset + bitstream.FRAGMENT_HEAD_SIZE + h.side_length + 1] ^= 0x01  # inside the first chunk
    with pytest.raises(BitstreamError, match=f"fragment {len(entries) - 1}"):
        decode_bytes(bytes(d), frames=f"{e.first_frame}:{e.stop}")


def _rebuild(data, replace):
    """The same file with some shared sections replaced (fragments and table moved along)."""
    import io

    secs, entries, _ = _layout(data)
    out = io.BytesIO()
    w = bitstream.ContainerWriter(out, [(sid, replace.get(sid, s.data)) for sid, s in secs.items()])
    for e in entries:
        w.add(e.first_frame, e.n_frames, data[e.offset : e.offset + e.length], e.segmentation)
    w.finish()
    return out.getvalue()


def test_forged_header_counts_fail_before_allocation(coded):
    data, _ = coded
    assert _rebuild(data, {}) == data
    h = bitstream.unpack_sequence_header(read_container(data)[bitstream.SECTION_HEADER].data)
    import dataclasses

    forged = dataclasses.replace(h, n_vertices=2**31 - 1, n_original=2**31 - 1)
    bad = _rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_sequence_header(forged)})
    with pytest.raises(BitstreamError, match="vertex count"):
        decode_bytes(bad)
    forged = dataclasses.replace(h, n_faces=h.n_faces + 1)
    with pytest.raises(BitstreamError, match="cleaned faces"):
        decode_bytes(_rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_sequence_header(forged)}))
    forged = dataclasses.replace(h, n_fragments=h.n_fragments + 1)
    with pytest.raises(BitstreamError, match="fragment table"):
        decode_bytes(_rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_sequence_header(forged)}))
    forged = dataclasses.replace(h, max_fragment=1)
    with pytest.raises(BitstreamError, match="fragment table"):
        decode_bytes(_rebuild(data, {bitstream.SECTION_HEADER: bitstream.pack_sequence_header(forged)}))


def test_unknown_version_is_rejected(coded):
    data, _ = coded
    d = bytearray(data)
    d[4] = max(bitstream.READ_VERSIONS) + 1
    with pytest.raises(UnsupportedVersionError, match="not supported"):
        decode_bytes(bytes(d))


def test_frame_range_decodes_only_its_fragments(coded, wave, tmp_path):
    data, _ = coded
    full = decode_bytes(data)
    _, entries, _ = _layout(data)
    part = decode_bytes(data, frames="9:12")
    assert part.animation.names == wave.names[9:12]
    assert_positions_close(part.animation.frames, full.animation.frames[9:12])
    hit = [k for k, e in enumerate(entries) if e.first_frame < 12 and e.stop > 9]
    assert [k for k, p in enumerate(part.planes_decoded) if p is not None] == hit
    with pytest.raises(ParameterError):
        decode_bytes(data, frames="20:30")
    # from disk: only the shared part, the table and the fragments needed are read
    path = tmp_path / "f.mmc"
    path.write_bytes(data)
    one = decode_file(path, frames="0:2")
    assert_positions_close(one.animation.frames, full.animation.frames[:2])
    _, _, shared_end = _layout(data)
    table = 4 + bitstream.TABLE_ENTRY_SIZE * len(entries) + bitstream.TRAILER_SIZE
    assert one.bytes_read <= shared_end + table + entries[0].length + 64
    assert one.bytes_read < len(data)


def test_target_kg_is_honoured(wave, params):
    for target in (1.0, 0.2):
        data, rep = encode_animation(wave, params, EncodeOptions(target_kg=target), return_report=True)
        kg = metrics.kg_error(wave.frames, decode_bytes(data).animation.frames)
        assert kg <= target
        assert kg > 0.3 * target  # the step is not needlessly fine
        assert rep["kg"] == pytest.approx(kg)
    with pytest.raises(ParameterError, match="at most one"):
        encode_animation(wave, params, EncodeOptions(target_kg=1.0, step=0.1))


def test_target_bpvf_is_honoured(wave, params):
    data, rep = encode_animation(wave, params, EncodeOptions(target_bpvf=40.0), return_report=True)
    assert rep["bpvf"] <= 40.0 and len(data) * 8 / (wave.n_frames * wave.n_vertices) <= 40.0
    with pytest.raises(ParameterError, match="cannot be reached"):
        encode_animation(wave, params, EncodeOptions(target_bpvf=0.5))


def test_cleaning_map_and_input_order_survive(params):
    X, faces, names = make_golden.wave_grid()
    X0 = np.concatenate([X, X[:, [3]], X[:, :1] * 0 + 5.0], axis=1)  # a duplicate and an unused vertex
    faces0 = np.concatenate([faces, [[81, 4, 13]]])  # a face on the duplicate of vertex 3
    from meshlab_motion.clean import clean_sequence

    Xc, fc, cl = clean_sequence(X0, faces0)
    anim = Animation(Xc, fc, names, cl)
    dec = decode_bytes(encode_animation(anim, params, EncodeOptions(step=1e-6)))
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
    assert_positions_close(ref, out)


def test_golden_file_decodes_to_expected_frames():
    golden = make_golden.GOLDEN.read_bytes()
    assert golden[:4] == bitstream.MAGIC
    assert golden[4] == bitstream.FORMAT_VERSION
    expected = np.load(make_golden.EXPECTED)
    assert_positions_close(decode_bytes(golden).animation.frames, expected)
    assert len(file_info(golden)["fragments"]) == 4


def _assert_reencodes_like(new: bytes, golden: bytes) -> None:
    """A re-encode of a golden file's input keeps what the format fixes exactly -- the container's
    section ids, the header fields, the shared sections coded from integers (names, connectivity,
    cleaning map), the fragments' frames, steps and plane counts -- and decodes to the same positions
    within half a quantization step of the golden's.

    The bytes themselves are not required to match on every machine: the quantized coefficients come
    from floats (the GFT, the temporal KLT), and a coefficient within a few ulps of a quantization
    threshold may round the other way under another CPU's BLAS (byte equality does hold here and on the
    AMD EPYC machine of issue 15)."""
    a, b = read_container(new), read_container(golden)
    assert list(a) == list(b)
    exact = (bitstream.SECTION_HEADER, bitstream.SECTION_NAMES, bitstream.SECTION_CONNECTIVITY)
    for sid in (*exact, bitstream.SECTION_CLEANING):
        assert a[sid].data == b[sid].data, bitstream.SECTION_NAMES_BY_ID[sid]
    fa, fb = file_info(new)["fragments"], file_info(golden)["fragments"]
    def layout(frags):
        return [(f["frames"], f["step"], f["planes"]) for f in frags]

    assert layout(fa) == layout(fb)
    assert abs(len(new) - len(golden)) <= 0.01 * len(golden)
    step = max(f["step"] for f in fb)
    da, db = decode_bytes(new).animation.frames, decode_bytes(golden).animation.frames
    assert np.abs(da - db).max() <= 0.5 * step


def test_golden_file_reencodes_to_the_same_container():
    _assert_reencodes_like(make_golden.encode_golden(), make_golden.GOLDEN.read_bytes())


def test_shapes_golden_file_decodes_to_expected_frames():
    golden = make_golden.GOLDEN_SHAPES.read_bytes()
    assert golden[4:6] == bytes([bitstream.FORMAT_VERSION, 0])
    heads = fragment_heads(golden)
    assert len(heads) == 3 and all(h.n_shapes and h.weights == bitstream.WEIGHTS_DCT for h in heads)
    assert_positions_close(decode_bytes(golden).animation.frames, np.load(make_golden.EXPECTED_SHAPES))
    _assert_reencodes_like(make_golden.encode_golden_shapes(), golden)


def test_atoms_golden_file_sends_no_weights_and_decodes_to_expected_frames():
    golden = make_golden.GOLDEN_ATOMS.read_bytes()
    assert golden[4:6] == bytes([bitstream.FORMAT_VERSION, 0])
    heads = fragment_heads(golden)
    assert len(heads) == 3 and all(h.n_shapes and h.weights == bitstream.WEIGHTS_ATOMS for h in heads)
    frames = np.load(make_golden.EXPECTED_ATOMS)
    assert_positions_close(decode_bytes(golden).animation.frames, frames)
    assert_positions_close(decode_bytes(golden, frames="9:14").animation.frames, frames[9:14])
    _assert_reencodes_like(make_golden.encode_golden_atoms(), golden)


def test_integer_streams_are_coded_exactly_as_the_golden_file_does():
    # what the format fixes bit for bit: the decoder's integers from a given stream, and the stream the
    # encoder writes for given integers (connectivity, bit-planes of the golden file's first fragment)
    from meshlab_motion.codec.connectivity import decode_faces, encode_faces

    golden = make_golden.GOLDEN.read_bytes()
    faces = make_golden.grid_faces(9)
    conn = read_container(golden)[bitstream.SECTION_CONNECTIVITY].data
    assert encode_faces(faces) == conn
    np.testing.assert_array_equal(decode_faces(conn, faces.shape[0], 81), faces)
    rng = np.random.default_rng(5)
    Q = (rng.laplace(0, 3, size=(6, 81, 3)) * (rng.random((6, 81, 3)) < 0.4)).astype(np.int64)
    from meshlab_motion.codec import bitplane
    from meshlab_motion.codec.records import encode_planes_block

    lay = bitplane.Layout(6, np.arange(81))
    P, index, chunks = encode_planes_block(Q, lay)
    P2, index2, chunks2 = encode_planes_block(Q, lay)
    assert (P, index, chunks) == (P2, index2, chunks2)  # deterministic
    import hashlib

    assert hashlib.sha256(index + chunks).hexdigest() == PLANES_SHA256
    from meshlab_motion.codec.entropy import stream_sentinels

    with stream_sentinels(False):  # the same integers as versions 2 to 5 code them
        _, index5, chunks5 = encode_planes_block(Q, lay)
    assert hashlib.sha256(index5 + chunks5).hexdigest() == PLANES_SHA256_V5


#: sha256 of the bit-plane block of the seeded integers above (index + chunks), format version 6
#: (``PLANES_SHA256_V5``: versions 2 to 5, without the streams' sentinels). Integers in, bytes out: the
#: same on every machine (constriction's ANS coder and zlib's deflate at level 9 are part of the
#: format; a zlib-ng build would be the one thing to change these bytes).
PLANES_SHA256 = "4d7f2c38b0a4f907cbcdff70fd0887dc142c242589676becee3b42a0c0b04332"
PLANES_SHA256_V5 = "3b6c40df267e04d7352d338cae184655ad3202525fd77d48b58778075a57f72d"


def test_quad_golden_file_keeps_polygons_uvs_and_materials():
    golden = make_golden.GOLDEN_QUADS.read_bytes()
    _assert_reencodes_like(make_golden.encode_golden_quads(), golden)
    dec = decode_bytes(golden)
    want = make_golden.quad_animation().surface
    got = dec.animation.surface
    np.testing.assert_array_equal(got.face_sizes, want.face_sizes)
    np.testing.assert_array_equal(got.face_corners, want.face_corners)
    np.testing.assert_array_equal(got.uv_index, want.uv_index)
    assert np.abs(got.uv - want.uv).max() <= 1 / 8192
    assert got.statements == want.statements
    assert file_info(golden)["attributes"]["polygon_sizes"] == {4: 64}
    part = decode_bytes(golden, frames="3:5").animation  # random access keeps the surface too
    assert part.surface is not None and part.n_frames == 2


def _decoded_old_golden(old: bytes, version: int):
    """``(old, its decode)`` of a frozen golden file of ``version``: it declares it and decodes whole."""
    assert old[4] == version
    dec = decode_bytes(old)
    assert dec.version == version and dec.complete and file_info(old)["format_version"] == version
    return old, dec


def test_version_2_golden_files_still_decode():
    old, dec = _decoded_old_golden(make_golden.GOLDEN_V2.read_bytes(), 2)
    assert_positions_close(dec.animation.frames, np.load(make_golden.EXPECTED_V2))
    np.testing.assert_array_equal(dec.animation.cleaning.original_faces, make_golden.grid_faces(9))
    quads = decode_bytes(make_golden.GOLDEN_QUADS_V2.read_bytes()).animation.surface
    want = make_golden.quad_animation().surface
    np.testing.assert_array_equal(quads.face_corners, want.face_corners)
    assert quads.statements == want.statements


@pytest.mark.parametrize("name", sorted(make_golden.GOLDEN_V4))
def test_version_4_golden_files_still_decode(name):
    path, expected = make_golden.GOLDEN_V4[name]
    old, dec = _decoded_old_golden(path.read_bytes(), 4)
    current = {"wave-grid": make_golden.GOLDEN, "quad-grid": make_golden.GOLDEN_QUADS,
               "warped-grid": make_golden.GOLDEN_WARPED,
               "warped-grid-shapes": make_golden.GOLDEN_WARPED_SHAPES,
               "wave-grid-shapes": make_golden.GOLDEN_SHAPES,
               **{f"shuffled-grid-{o}": p for o, p in make_golden.GOLDEN_SHUFFLED.items()}}[name]
    new = current.read_bytes()
    now = decode_bytes(new).animation
    if expected is not None:
        assert_positions_close(dec.animation.frames, np.load(expected))
    # the same coding modes in version 5: the same sections; the same positions while the sections but
    # the header hold the same bytes -- an encoder change since (issue 17: the shapes' steps searched
    # finer) re-encodes a version-5 twin differently, decoded against its own expected positions
    a, b = read_container(old), read_container(new)
    assert list(a) == list(b)
    if all(a[sid].data == b[sid].data for sid in a if sid != bitstream.SECTION_HEADER):
        assert_positions_close(dec.animation.frames, now.frames)
    np.testing.assert_array_equal(dec.animation.cleaning.original_faces, now.cleaning.original_faces)


_CURRENT_TWIN = {  # the version-6 golden file coded as each frozen version-5 one was
    "wave-grid": "GOLDEN", "quad-grid": "GOLDEN_QUADS", "fan-grid-keep": "GOLDEN_FANS",
    "warped-grid": "GOLDEN_WARPED", "warped-grid-shapes": "GOLDEN_WARPED_SHAPES",
    "warped-grid-cotangent": "GOLDEN_COTANGENT", "wave-grid-shapes": "GOLDEN_SHAPES",
    "jitter-grid-atoms": "GOLDEN_ATOMS", "hard-frame-corrected": "GOLDEN_CORRECTED",
    "rigid-parts-motion": "GOLDEN_MOTION",
}


def _current_twin(name: str):
    if name.startswith("shuffled-grid-"):
        return make_golden.GOLDEN_SHUFFLED[name.rsplit("-", 1)[1]]
    return getattr(make_golden, _CURRENT_TWIN[name])


@pytest.mark.parametrize("name", sorted(make_golden.GOLDEN_V5))
def test_version_5_golden_files_still_decode(name):
    """Version 6 only adds the streams' sentinels: a frozen version-5 file decodes (sentinels off) to
    its committed frames, and to its version-6 twin's, whose sections are its own plus a sentinel per
    non-empty stream (a few bytes each); a version-5 file relabelled 6 is refused (no sentinels)."""
    path, expected = make_golden.GOLDEN_V5[name]
    old, dec = _decoded_old_golden(path.read_bytes(), 5)
    new = _current_twin(name).read_bytes()
    now = decode_bytes(new)
    assert now.version == bitstream.FORMAT_VERSION == bitstream.VERSION_6
    if expected is not None:
        assert_positions_close(dec.animation.frames, np.load(expected))
    assert_positions_close(dec.animation.frames, now.animation.frames)
    faces = now.animation.cleaning.original_faces
    np.testing.assert_array_equal(dec.animation.cleaning.original_faces, faces)  # integers: exact
    a, b = read_container(old), read_container(new)
    assert list(a) == list(b)
    assert min(len(b[sid].data) - len(a[sid].data) for sid in a) >= 0  # a sentinel per stream, or
    assert len(old) < len(new) < 1.02 * len(old)  # nothing: it fits in the last word's slack
    sections = [(sid, sec.data) for sid, sec in a.items()]
    head = bitstream.write_container(sections, bitstream.VERSION_5)
    assert old.startswith(head)
    as_v6 = bitstream.write_container(sections, bitstream.VERSION_6) + old[len(head):]
    with pytest.raises(BitstreamError, match="not read exactly to its end"):
        decode_bytes(as_v6)


def test_version_5_integer_streams_still_decode():
    """The frozen version-5 permutation code and connectivity section decode with the sentinels off
    (integers: exact) and are refused with them on."""
    from meshlab_motion.codec import connectivity as cn
    from meshlab_motion.codec import permutation as pm
    from meshlab_motion.codec.entropy import stream_sentinels

    p = make_golden.golden_permutation()
    faces, n = make_golden.creature_faces()
    perm = make_golden.GOLDEN_PERMUTATION_V5.read_bytes()
    conn = make_golden.GOLDEN_CREATURE_FACES_V5.read_bytes()
    with stream_sentinels(False):
        np.testing.assert_array_equal(pm.decode_permutation(perm, p.size), p)  # integers: exact
        np.testing.assert_array_equal(cn.decode_faces(conn, len(faces), n), faces)
        assert make_golden.encode_golden_creature_faces() == conn  # the version-5 encoder's bytes
    with pytest.raises(BitstreamError, match="not read exactly to its end"):
        cn.decode_faces(conn, len(faces), n)


def test_version_3_golden_files_still_decode():
    old, dec = _decoded_old_golden(make_golden.GOLDEN_V3.read_bytes(), 3)
    assert_positions_close(dec.animation.frames, np.load(make_golden.EXPECTED_V3))
    quads = decode_bytes(make_golden.GOLDEN_QUADS_V3.read_bytes()).animation.surface
    np.testing.assert_array_equal(quads.face_corners, make_golden.quad_animation().surface.face_corners)
    shuffled = make_golden.GOLDEN_SHUFFLED_V3
    keep, anyo = (decode_bytes(shuffled[o].read_bytes()).animation for o in ("keep", "any"))
    assert_positions_close(keep.frames, anyo.frames)
    want = make_golden.shuffled_animation().cleaning.original_faces
    np.testing.assert_array_equal(keep.cleaning.original_faces, want)


def test_version_3_file_may_not_use_the_edge_length_bases():
    from meshlab_motion.codec.bitstream import write_container

    v4 = make_golden.GOLDEN_V5["warped-grid"][0].read_bytes()  # (no sentinels, as a version 3 file)
    sections = [(sid, sec.data) for sid, sec in read_container(v4).items()]
    head = write_container(sections, bitstream.VERSION_5)
    assert v4.startswith(head)
    as_v3 = write_container(sections, bitstream.VERSION_3) + v4[len(head) :]
    with pytest.raises(BitstreamError, match="geometry mode 1 in a version-3 file"):
        decode_bytes(as_v3)


def test_version_2_file_may_not_use_the_traversal_connectivity_mode():
    from meshlab_motion.codec.bitstream import write_container

    v3 = make_golden.GOLDEN_SHUFFLED_V3["any"].read_bytes()
    sections = [(sid, sec.data) for sid, sec in read_container(v3).items()]
    head = write_container(sections, bitstream.VERSION_3)
    assert v3.startswith(head)
    as_v2 = write_container(sections, bitstream.VERSION_2) + v3[len(head) :]  # same offsets
    with pytest.raises(BitstreamError, match="connectivity section: unknown coding mode 3"):
        decode_bytes(as_v2)


@pytest.mark.parametrize("face_order", ["keep", "any"])
def test_shuffled_golden_files_code_the_face_order_they_were_asked_for(face_order):
    golden = make_golden.GOLDEN_SHUFFLED[face_order].read_bytes()
    assert golden[4] == bitstream.FORMAT_VERSION
    conn = read_container(golden)[bitstream.SECTION_CONNECTIVITY].data
    # MODE_TRAVERSAL, the order block or not (keep: FLAG_ORDER_KEPT, with or without FLAG_FACE_KEY)
    assert conn[0] == 3 and (conn[1] & 1, conn[1] & ~3) == (int(face_order == "keep"), 0)
    info = file_info(golden)["connectivity"]
    assert info["mode"] == 3 and info["bytes"] == len(conn)
    assert info["face_order"] == ("input" if face_order == "keep" else "traversal")
    _assert_reencodes_like(make_golden.encode_golden_shuffled(face_order), golden)
    anim = make_golden.shuffled_animation()
    dec = decode_bytes(golden).animation
    got = dec.cleaning.original_faces
    if face_order == "keep":
        np.testing.assert_array_equal(got, anim.cleaning.original_faces)
    else:  # the same oriented triangles, in the decoder's order
        def canon(f):
            r = np.argmin(f, axis=1)[:, None]
            return {tuple(t) for t in f[np.arange(len(f))[:, None], (np.arange(3)[None, :] + r) % 3]}

        assert not np.array_equal(got, anim.cleaning.original_faces)
        assert canon(got) == canon(anim.cleaning.original_faces) and len(got) == len(anim.faces)
    # the face order is not geometry: both files code the same fragments
    keep = decode_bytes(make_golden.GOLDEN_SHUFFLED["keep"].read_bytes()).animation.frames
    assert_positions_close(dec.frames, keep)


def test_fan_golden_file_codes_its_corner_shifts_in_context():
    from meshlab_motion.codec.bitstream import write_container
    from meshlab_motion.codec.connectivity import (
        SHIFT_BY_RANKS,
        SHIFT_BY_RANKS_AND_SYMBOL,
        connectivity_parts,
    )

    golden = make_golden.GOLDEN_FANS.read_bytes()
    assert golden[4] == bitstream.FORMAT_VERSION
    conn = read_container(golden)[bitstream.SECTION_CONNECTIVITY].data
    assert conn[:2] == bytes([3, 1])  # MODE_TRAVERSAL, FLAG_ORDER_KEPT
    assert connectivity_parts(conn)["shift model"] in (SHIFT_BY_RANKS, SHIFT_BY_RANKS_AND_SYMBOL)
    _assert_reencodes_like(make_golden.encode_golden_fans(), golden)
    anim = make_golden.fan_animation()
    np.testing.assert_array_equal(decode_bytes(golden).animation.cleaning.original_faces,
                                  anim.cleaning.original_faces)
    # the shift models in context are version 5's: the same sections in a version-4 container are refused
    golden = make_golden.GOLDEN_V5["fan-grid-keep"][0].read_bytes()  # (no sentinels, as version 4)
    sections = [(sid, sec.data) for sid, sec in read_container(golden).items()]
    head = write_container(sections, bitstream.VERSION_5)
    as_v4 = write_container(sections, bitstream.VERSION_4) + golden[len(head) :]
    with pytest.raises(BitstreamError, match="bad corner shift model"):
        decode_bytes(as_v4)


def test_golden_delta_context_permutation_decodes_and_reencodes_identically():
    from meshlab_motion.codec import permutation as pm

    golden = make_golden.GOLDEN_PERMUTATION.read_bytes()  # integers only: exact on every machine
    assert golden[0] == pm.PERM_DELTA_CONTEXT
    p = make_golden.golden_permutation()
    np.testing.assert_array_equal(pm.decode_permutation(golden, p.size), p)
    assert make_golden.encode_golden_permutation() == golden


def test_golden_creature_connectivity_decodes_and_reencodes_identically():
    from meshlab_motion.codec import connectivity as cn

    golden = make_golden.GOLDEN_CREATURE_FACES.read_bytes()  # integers only: exact on every machine
    assert cn.connectivity_parts(golden)["shift model"] == cn.SHIFT_BATCHED
    faces, n = make_golden.creature_faces()
    np.testing.assert_array_equal(cn.decode_faces(golden, len(faces), n), faces)
    with pytest.raises(BitstreamError, match="bad corner shift model"):  # not in a version-4 file
        cn.decode_faces(golden, len(faces), n, contexts=False)
    assert make_golden.encode_golden_creature_faces() == golden


def test_version_1_golden_file_still_decodes_bit_identically():
    old = make_golden.GOLDEN_V1.read_bytes()
    assert old[4] == 1
    dec = decode_bytes(old)
    assert dec.version == 1 and dec.complete
    assert_positions_close(dec.animation.frames, np.load(make_golden.EXPECTED_V1))
    assert_positions_close(decode_bytes(old, frames="3:7").animation.frames, dec.animation.frames[3:7])
    info = file_info(old)
    assert info["format_version"] == 1 and info["fragments"] == [] and "plane_bytes" in info
    assert decode_bytes(old, max_bytes=info["side_info_bytes"] + 100).complete is False


def test_a_version_1_file_cut_short_decodes_its_whole_planes_and_says_so():
    old = make_golden.GOLDEN_V1.read_bytes()
    info = file_info(old)
    side, least = info["side_info_bytes"], info["min_budget_bytes"]
    full = decode_bytes(old)
    # cut after cluster 0's top chunk, before cluster 1's: cluster 1's frames are missing, not zeros
    cut = old[: side + 6]
    with pytest.warns(DamagedFileWarning, match=f"^v1.mmc: file truncated: {side + 6} of {len(old)} bytes "):
        d = decode_bytes(cut, name="v1.mmc")
    c0 = np.flatnonzero(full.analysis.frame_labels == 0)
    assert d.frames.tolist() == c0.tolist() and not d.complete
    assert "cluster 0 from 1 of 14 bit-planes" in d.damage[0] and "are missing" in d.damage[0]
    with pytest.raises(BitstreamError, match="^v1.mmc: file truncated in section coefficients .* is missing"):
        decode_bytes(cut, name="v1.mmc", frames=f"{int(np.flatnonzero(full.analysis.frame_labels == 1)[0])}:")
    with pytest.raises(BitstreamError, match="no cluster holds a whole bit-plane"):
        decode_bytes(old[: side + 3])
    # a deliberate prefix stays quiet, and one without every cluster's top plane is refused
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert decode_bytes(old, max_bytes=least).complete is False
    with pytest.raises(ParameterError, match="no whole bit-plane of temporal cluster 1"):
        decode_bytes(old, max_bytes=least - 1)


def test_file_info(coded, wave):
    data, _ = coded
    info = file_info(data)
    assert info["bytes"] == len(data) and info["header"]["n_frames"] == wave.n_frames
    assert [s["name"] for s in info["sections"]][:2] == ["header", "names"]
    assert sum(s["length"] for s in info["sections"]) + 8 + 4 + 12 * len(read_container(data)) == len(data)
    frags = info["fragments"]
    assert frags[0]["frames"][0] == 0 and frags[-1]["frames"][1] == wave.n_frames
    assert all(f["bpvf"] > 0 and f["planes"] >= 1 for f in frags)
    json.dumps(info)


def test_bad_calls():
    with pytest.raises(ParameterError, match="Animation"):
        encode_animation(np.zeros((2, 3, 3)), Params())
    anim = make_golden.golden_animation()
    with pytest.raises(ParameterError, match="step"):
        encode_animation(anim, make_golden.golden_params(), EncodeOptions(step=-1.0))
    with pytest.raises(ParameterError, match="temporal"):
        encode_animation(anim, make_golden.golden_params(), EncodeOptions(temporal="wavelet"))


# --------------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------------


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "meshlab_motion", *map(str, args)], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize("path", sorted(make_golden.GOLDEN.parent.glob("*.mmc")), ids=lambda p: p.name)
def test_info_json_of_every_golden_file(path, capsys):
    """``info --json`` serializes every version's sections (a traversal-mode connectivity block's part
    sizes were numpy integers, which ``json`` refuses: a traceback on ``fan-grid-keep``) and gives the
    smallest byte budget of every fragmented file."""
    from meshlab_motion.cli import main

    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["bytes"] == path.stat().st_size
    # the smallest byte budget is found on every complete fragmented file (the edge-length rows' geometry
    # block was not skipped: "114 contexts, this coder has 1023", None in info, and a BitstreamError
    # instead of "ask for at least N bytes" under a budget), and decodes
    if info["format_version"] >= 2:
        budget = info["min_budget_bytes"]
        assert budget is not None and info["side_info_bytes"] <= budget <= info["bytes"]
        assert decode_bytes(path.read_bytes(), max_bytes=budget).animation.n_frames > 0


def test_cli_decompress_refuses_a_cut_file_unless_partial(tmp_path, coded, capsys):
    from meshlab_motion.cli import main
    from meshlab_motion.exchange import load_sequence

    data, _ = coded
    _, entries, _ = _layout(data)
    e1 = entries[1]
    cut = tmp_path / "cut.mmc"
    cut.write_bytes(data[: e1.offset + e1.length - 3])  # a broken download: fragment 1 cut in its chunks
    assert main(["decompress", str(cut), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"meshlab-motion: error: {cut}: file truncated: ")
    assert "nothing written (--partial" in err and not (tmp_path / "out").exists()
    assert main(["decompress", str(cut), "-o", str(tmp_path / "out"), "--partial"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"meshlab-motion: warning: {cut}: file truncated: ")
    back = load_sequence(tmp_path / "out")
    assert back.n_frames == e1.stop and np.abs(back.frames).max(axis=(1, 2)).min() > 0.1  # never zeros
    # appended bytes lose nothing: a warning, exit 0
    extra = tmp_path / "extra.mmc"
    extra.write_bytes(data + b"\0" * 5)
    assert main(["decompress", str(extra), "-o", str(tmp_path / "o2"), "-q"]) == 0
    assert capsys.readouterr().err == (
        f"meshlab-motion: warning: {extra}: 5 bytes after its end (offset {len(data)}) are not part of it\n"
    )
    # a corrupt file: one line naming it
    bad = tmp_path / "bad.mmc"
    bad.write_bytes(data[:40] + bytes([data[40] ^ 1]) + data[41:])
    assert main(["decompress", str(bad), "-o", str(tmp_path / "o3")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"meshlab-motion: error: {bad}: CRC mismatch")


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
        "--fragment-frames",
        "4",
        "--report",
        rep,
        "-q",
    )
    assert r.returncode == 0, r.stderr
    report = json.loads(rep.read_text())
    f = report["file"]
    assert f["bytes"] == mmc.stat().st_size and f["kg_error"] <= 0.5
    assert [x["frames"] for x in f["fragments"]] == [[0, 3], [3, 6], [6, 9], [9, 12]]
    assert set(f["bytes_by_section"]) >= {"header", "connectivity", "cleaning", "labels", "coefficients"}
    r = _cli("info", mmc, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["bytes"] == f["bytes"]
    r = _cli("info", mmc)
    assert "fragments" in r.stdout and "frames      0.." in r.stdout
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
    side = info["side_info_bytes"]
    r = _cli("decompress", mmc, "-o", tmp_path / "prefix", "--max-bytes", side + (info["bytes"] - side) // 2)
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
    data, rep = encode_animation(
        anim, Params(clusters=1, segments=4), EncodeOptions(target_kg=0.5), return_report=True
    )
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
def test_decoder_matches_encoder_error_for_every_klt_column_count(wave, params, k1):
    from meshlab_motion.codec import fragment_coder, plan
    from meshlab_motion.codec.decode import decode_fragment
    from meshlab_motion.codec.rate import FixedStep
    from meshlab_motion.sequence import FrameSource

    data = encode_animation(wave, params, EncodeOptions(step=1e-3, fragment_frames=12))
    f = V2File(ByteSource(data))
    src = FrameSource.from_animation(wave)
    ctx = plan.fragment_context(src, f.segment_labels, EncodeOptions(step=1e-3), FixedStep(1e-3))
    e = f.entries[0]
    removed = wave.cleaning.removed_positions[: e.stop]
    fc = fragment_coder.FragmentCoder(ctx, 0, 0, wave.frames[: e.stop], removed, 0)
    step = 1e-3
    qz = fc.quantize(step, k1)
    rec, _ = fc.record(qz, step)
    out = decode_fragment(fc.state, rec, "fragment 0")[0]
    err2 = float(((out - wave.frames[: e.stop]) ** 2).sum())
    assert err2 == pytest.approx(fc.error2(qz, step), rel=1e-9)  # transform-domain error is exact
    assert metrics.kg_error(wave.frames[: e.stop], out) < 1.0


def test_forged_sections_with_valid_crcs_raise_only_bitstream_errors(coded):
    """Mutate one shared section or one fragment (bit flips, cuts, random bytes) and recompute every
    CRC: the decoder must either decode or raise BitstreamError -- never IndexError, ValueError from
    numpy, MemoryError."""
    import io

    data, _ = coded
    secs, entries, _ = _layout(data)
    parts = [("s", sid) for sid, s in secs.items() if s.length] + [("f", k) for k in range(len(entries))]
    rng = np.random.default_rng(7)
    raised = 0
    for _ in range(200):
        kind, which = parts[rng.integers(len(parts))]
        if kind == "s":
            payload = bytearray(secs[which].data)
        else:
            e = entries[which]
            payload = bytearray(data[e.offset : e.offset + e.length])
        mut = rng.integers(3)
        if mut == 0:
            for _ in range(rng.integers(1, 4)):
                payload[rng.integers(len(payload))] ^= 1 << int(rng.integers(8))
        elif mut == 1:
            payload = payload[: rng.integers(len(payload))]
        else:
            payload[rng.integers(len(payload))] = int(rng.integers(256))
        if kind == "f":  # make the side CRC valid again when the head still parses
            try:
                h = bitstream.unpack_fragment_head(bytes(payload), "f")
            except BitstreamError:
                h = None
            if h is not None:
                H = bitstream.FRAGMENT_HEAD_SIZE
                crc = zlib.crc32(bytes(payload[H : H + h.side_length]), zlib.crc32(bytes(payload[: H - 4])))
                payload[H - 4 : H] = struct.pack("<I", crc)
        out = io.BytesIO()
        shared = [(sid, bytes(payload) if (kind, which) == ("s", sid) else s.data) for sid, s in secs.items()]
        w = bitstream.ContainerWriter(out, shared)
        for k, e in enumerate(entries):
            rec = bytes(payload) if (kind, which) == ("f", k) else data[e.offset : e.offset + e.length]
            w.entries.append(
                bitstream.FragmentEntry(e.first_frame, e.n_frames, w.pos, len(rec), zlib.crc32(rec))
            )
            out.write(rec)
            w.pos += len(rec)
        w.finish()
        try:
            decode_bytes(out.getvalue())
        except BitstreamError:
            raised += 1
    assert raised > 120
