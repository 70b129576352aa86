"""Container, header checks, entropy primitives, quantizer, bit-plane coder, side-information records."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshlab_motion.codec import bitplane, bitstream, connectivity, entropy, records
from meshlab_motion.codec.quantize import dequantize, quantize
from meshlab_motion.codec.transform import derive_clean_faces
from meshlab_motion.errors import BitstreamError, ParameterError, UnsupportedVersionError

# --------------------------------------------------------------------------------------------------
# container
# --------------------------------------------------------------------------------------------------


def _container(version=bitstream.VERSION_1):
    return bitstream.write_container([(1, b"abc"), (2, b""), (7, b"0123456789")], version)


def test_container_round_trip():
    data = _container()
    assert data[:4] == bitstream.MAGIC
    assert struct.unpack_from("<H", data, 4)[0] == 1
    with pytest.raises(BitstreamError, match="missing section"):
        bitstream.read_container(data)  # not all version-1 sections
    for version in (bitstream.VERSION_2, bitstream.VERSION_4, bitstream.FORMAT_VERSION):
        v = _container(version)
        assert struct.unpack_from("<H", v, 4)[0] == version
        with pytest.raises(BitstreamError, match=f"unknown section coefficients in a version-{version} file"):
            bitstream.read_container(v)
    assert bitstream.FORMAT_VERSION == bitstream.VERSION_6 == 6
    assert bitstream.READ_VERSIONS == (1, 2, 3, 4, 5, 6)


def _full(payloads=None):
    payloads = payloads or {}
    return bitstream.write_container(
        [(sid, payloads.get(sid, b"x" * sid)) for sid in bitstream.SECTION_ORDER], bitstream.VERSION_1
    )


def test_container_sections_and_truncated_last():
    data = _full()
    secs = bitstream.read_container(data)
    assert [s.name for s in secs.values()][0] == "header"
    assert secs[bitstream.SECTION_COEFFICIENTS].data == b"x" * 7
    cut = bitstream.read_container(data[:-3])
    assert cut[bitstream.SECTION_COEFFICIENTS].truncated
    with pytest.raises(BitstreamError, match="truncated in section index"):
        bitstream.read_container(data[: secs[bitstream.SECTION_INDEX].offset + 2])


def test_container_rejects_bad_magic_version_and_crc():
    data = bytearray(_full())
    with pytest.raises(BitstreamError, match="not a meshlab-motion file"):
        bitstream.read_container(b"PK\x03\x04" + bytes(data[4:]))
    with pytest.raises(BitstreamError, match="too short"):
        bitstream.read_container(b"MM")
    newer = bytearray(data)
    newer[4:6] = struct.pack("<H", max(bitstream.READ_VERSIONS) + 1)
    with pytest.raises(UnsupportedVersionError, match="format version 7 is not supported"):
        bitstream.read_container(bytes(newer))
    d = bytearray(data)
    d[10] ^= 0x40  # inside the directory
    with pytest.raises(BitstreamError, match="section directory"):
        bitstream.read_container(bytes(d))
    secs = bitstream.read_container(bytes(data))
    off = secs[bitstream.SECTION_LABELS].offset
    d = bytearray(data)
    d[off] ^= 1
    with pytest.raises(BitstreamError, match="CRC mismatch in section labels"):
        bitstream.read_container(bytes(d))
    with pytest.raises(BitstreamError, match="unexpected bytes"):
        bitstream.read_container(bytes(data) + b"\0")


def test_frozen_section_ids():
    # on-disk IDs never change (files in the wild depend on them); 9 is the attributes section
    ids = {
        "header": 1,
        "names": 2,
        "connectivity": 3,
        "cleaning": 4,
        "labels": 5,
        "index": 6,
        "coefficients": 7,
        "temporal": 8,
        "attributes": 9,
        "fragment table": 10,
        "shapes": 11,
        "motion": 12,  # version 5 (the mocomp branch's reservation)
    }
    assert {v: k for k, v in bitstream.SECTION_NAMES_BY_ID.items()} == ids
    assert (bitstream.FLAG_SHAPES_EDGE_LENGTH, bitstream.FLAG_MOTION) == (1, 2)
    assert bitstream.SECTION_ATTRIBUTES == 9 and bitstream.SECTION_FRAGMENTS == 10
    assert bitstream.MAGIC == b"MMC\x1a" and bitstream.READ_VERSIONS == (1, 2, 3, 4, 5, 6)
    # connectivity modes: 0-2 in every version, the traversal (3) from version 3 on
    assert connectivity.MODES_V2 == (0, 1, 2) and connectivity.MODE_TRAVERSAL == 3
    assert connectivity.MODES == (0, 1, 2, 3)
    # shape weights codings (byte 0 of a fragment head's reserved pair): 1 is version 3's
    assert (bitstream.WEIGHTS_SECOND_DIFFERENCES, bitstream.WEIGHTS_BANDED, bitstream.VERSION_3) == (0, 1, 3)
    # spatial bases of a fragment's rows (byte 1 of the pair): the edge-length bases are version 4's
    assert (bitstream.GEOMETRY_COMBINATORIAL, bitstream.GEOMETRY_EDGE_LENGTH) == (0, 1)
    # 2 (the DCT along time) and 3 (the DCT atoms: no weights sent) are version 4's
    assert (bitstream.WEIGHTS_DCT, bitstream.WEIGHTS_ATOMS, bitstream.VERSION_4) == (2, 3, 4)
    assert bitstream.WEIGHTS_MIN_VERSION == {0: 2, 1: 3, 2: 4, 3: 4}


# --------------------------------------------------------------------------------------------------
# entropy primitives
# --------------------------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2**62), max_size=50))
def test_uvarints_round_trip(values):
    buf = entropy.write_uvarints(values)
    out, pos = entropy.read_uvarints(buf, len(values))
    assert out.tolist() == values and pos == len(buf)


def test_uvarints_truncated():
    with pytest.raises(BitstreamError, match="truncated"):
        entropy.read_uvarints(entropy.write_uvarints([300, 5])[:-1], 2)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2**40), max_size=200))
def test_uints_round_trip(values):
    buf = entropy.encode_uints(np.array(values, dtype=np.int64))
    assert entropy.decode_uints(buf, len(values)).tolist() == values


def test_zigzag():
    v = np.array([0, -1, 1, -2, 2, -(2**40)])
    assert entropy.zigzag(v).tolist()[:5] == [0, 1, 2, 3, 4]
    assert np.array_equal(entropy.unzigzag(entropy.zigzag(v)), v)


def test_stream_mixed_round_trip_and_rate():
    rng = np.random.default_rng(0)
    bits = (rng.random(20000) < 0.05).astype(np.int64)
    cats = rng.integers(0, 5, 300)
    w = entropy.StreamWriter()
    w.bits(bits, 0.05)
    w.categorical(cats, np.full(5, 0.2))
    data = w.finish()
    r = entropy.StreamReader(data)
    assert np.array_equal(r.bits(bits.size, 0.05), bits)
    assert np.array_equal(r.categorical(cats.size, np.full(5, 0.2)), cats)
    # the binary part costs about its entropy (0.286 bits/symbol), not 1 bit
    assert len(data) * 8 < 1.1 * (20000 * 0.2864 + 300 * np.log2(5)) + 64


def test_binary_levels_extremes():
    lev = entropy.binary_levels(np.array([10, 10, 0, 1000]), np.array([0, 10, 0, 500]))
    assert lev[0] == 0 and lev[1] == entropy.LEVELS - 1 and lev[2] == 0
    assert abs(entropy.LEVEL_P[lev[3]] - 0.5) < 0.01


# --------------------------------------------------------------------------------------------------
# quantizer
# --------------------------------------------------------------------------------------------------


def test_quantize_round_trip_precision_and_deadzone():
    rng = np.random.default_rng(1)
    c = rng.normal(size=1000) * 10
    for r in (0.5, 0.25, 0.0):
        q = quantize(c, 0.1, r)
        d = dequantize(q, 0.1, r, 0.5)
        big = np.abs(c) > 0.2
        assert np.abs(d - c)[big].max() <= 0.05 + 1e-12 + 0.1 * abs(0.5 - r)
    q = quantize(np.array([0.07, -0.07, 0.13]), 0.1, 0.25)
    assert q.tolist() == [0, 0, 1]  # |c| < (1 - r) step falls in the deadzone
    with pytest.raises(ParameterError, match="step"):
        quantize(c, 0.0)
    with pytest.raises(ParameterError, match="rounding"):
        quantize(c, 0.1, 0.7)


def test_dequantize_partial_planes_midpoint():
    # magnitude 13 = 0b1101 known down to plane 2 -> 12, interval [12, 16): midpoint 14 (r = 0)
    assert dequantize(np.array([12, -12]), 1.0, 0.0, 0.5, 2).tolist() == [14.0, -14.0]


# --------------------------------------------------------------------------------------------------
# bit-plane coder
# --------------------------------------------------------------------------------------------------


def _spectra(seed=0, T=6, sizes=(40, 25, 35)):
    rng = np.random.default_rng(seed)
    spec = np.concatenate([np.arange(n) for n in sizes])
    scale = 200.0 / (1 + spec[None, :, None]) ** 1.3 / (1 + np.arange(T)[:, None, None]) ** 1.5
    Q = np.round(rng.laplace(size=(T, spec.size, 3)) * scale).astype(np.int64)
    return Q, bitplane.Layout(T, spec)


def test_bitplane_round_trip_exact():
    Q1, L1 = _spectra(0)
    Q2, L2 = _spectra(1, T=3)
    P, levels, chunks = bitplane.encode_planes([Q1, Q2], [L1, L2])
    assert P == int(max(np.abs(Q1).max(), np.abs(Q2).max())).bit_length()
    out, low = bitplane.decode_planes([L1, L2], P, levels, chunks)
    assert np.array_equal(out[0], Q1) and np.array_equal(out[1], Q2) and low == [0, 0]


def test_bitplane_prefix_gives_top_bits_and_cluster_subset():
    Q, L = _spectra(2)
    Q2, L2 = _spectra(3)
    P, levels, chunks = bitplane.encode_planes([Q, Q2], [L, L2])
    keep = 4
    cut = [[b if row < keep else None for b in r] for row, r in enumerate(chunks)]
    out, low = bitplane.decode_planes([L, L2], P, levels, cut, clusters=[1])
    assert out[0] is None and low[1] == P - keep
    shift = P - keep
    expect = np.sign(Q2) * ((np.abs(Q2) >> shift) << shift)
    assert np.array_equal(out[1], expect)


def test_bitplane_all_zero():
    Q = np.zeros((2, 5, 3), dtype=np.int64)
    L = bitplane.Layout(2, np.arange(5))
    P, levels, chunks = bitplane.encode_planes([Q], [L])
    assert P == 0 and chunks == []
    out, _ = bitplane.decode_planes([L], P, levels, chunks)
    assert not out[0].any()


# --------------------------------------------------------------------------------------------------
# connectivity and records
# --------------------------------------------------------------------------------------------------


def _strip_faces(n=30):
    i = np.arange(n)
    return np.stack([i, i + 1, i + 2], 1)


@pytest.mark.parametrize(
    "mode", [connectivity.MODE_SYMBOLS, connectivity.MODE_LZMA, connectivity.MODE_COPY_LZMA]
)
@pytest.mark.parametrize("kind", ["strip", "random", "grid", "one"])
def test_connectivity_round_trip_both_modes(mode, kind):
    rng = np.random.default_rng(5)
    from golden.make_golden import grid_faces

    faces = {
        "strip": _strip_faces(),
        "random": rng.integers(0, 70000, (300, 3)),
        "grid": grid_faces(12),
        "one": np.array([[4, 2, 0]]),
    }[kind]
    body = {
        connectivity.MODE_SYMBOLS: connectivity._encode_symbols,
        connectivity.MODE_LZMA: connectivity._encode_lzma,
        connectivity.MODE_COPY_LZMA: connectivity._encode_copy_lzma,
    }[mode](faces)
    buf = bytes([mode]) + body
    n = int(faces.max()) + 1
    assert np.array_equal(connectivity.decode_faces(buf, faces.shape[0], n), faces)
    best = connectivity.encode_faces(faces)
    assert len(best) <= len(buf)
    assert np.array_equal(connectivity.decode_faces(best, faces.shape[0], n), faces)


def test_connectivity_rejects_out_of_range_and_garbage():
    faces = _strip_faces()
    buf = connectivity.encode_faces(faces)
    with pytest.raises(BitstreamError, match="connectivity"):
        connectivity.decode_faces(buf, faces.shape[0], 10)
    with pytest.raises(BitstreamError, match="connectivity"):
        connectivity.decode_faces(b"\x07" + buf[1:], faces.shape[0], 40)
    with pytest.raises(BitstreamError, match="connectivity"):
        connectivity.decode_faces(bytes([connectivity.MODE_LZMA, 2]) + b"garbage", faces.shape[0], 40)


@pytest.mark.parametrize(
    "names",
    [
        [f"{i:04d}.obj" for i in range(1, 49)],
        [f"{i}.obj" for i in range(1, 205)],
        ["frame_a.obj", "frame_b.obj"],
        ["walk-07.obj", "walk-08.obj", "walk-10.obj"],
    ],
)
def test_names_round_trip(names):
    buf = records.encode_names(names)
    assert list(records.decode_names(buf, len(names))) == names
    if names[0] == "0001.obj":
        assert len(buf) < 12


def test_labels_round_trip():
    rng = np.random.default_rng(3)
    fl = np.repeat([0, 1, 2], [5, 4, 7])
    segs = [np.sort(rng.integers(0, 6, 200)), rng.integers(0, 3, 200), np.zeros(200, dtype=np.int64)]
    for s in segs[:2]:
        s[: s.max() + 1] = np.arange(s.max() + 1)  # every label used
    from golden.make_golden import grid_faces

    faces = grid_faces(14)[:300]  # 196 vertices in faces, 4 isolated ones
    buf = records.encode_labels(fl, segs, faces)
    f2, s2 = records.decode_labels(buf, 16, 200, 3, faces)
    assert np.array_equal(f2, fl) and all(np.array_equal(a, b) for a, b in zip(s2, segs, strict=True))
    with pytest.raises(BitstreamError, match="labels section"):
        records.decode_labels(buf[:-2], 16, 200, 3, faces)


def test_cleaning_map_round_trip():
    to_clean = np.array([0, 1, -1, 2, 1, 3, -1, 4, 0])
    removed = np.arange(2 * 2 * 3, dtype=np.float64).reshape(2, 2, 3) / 7
    buf = records.encode_cleaning(to_clean, removed, identity=False)
    t, rp = records.decode_cleaning(buf, 9, 5, 2)
    assert np.array_equal(t, to_clean) and np.array_equal(rp, removed)
    t, rp = records.decode_cleaning(records.encode_cleaning(np.arange(4), np.zeros((3, 0, 3)), True), 4, 4, 3)
    assert np.array_equal(t, np.arange(4)) and rp.shape == (3, 0, 3)
    with pytest.raises(BitstreamError, match="cleaning section"):
        records.decode_cleaning(buf, 9, 6, 2)


def test_derive_clean_faces_matches_io_cleaning():
    from meshlab_motion.clean import clean_sequence

    rng = np.random.default_rng(0)
    X = rng.normal(size=(3, 8, 3))
    X[:, 5] = X[:, 2]  # 5 duplicates 2 in every frame
    faces = np.array([[0, 1, 2], [0, 1, 5], [2, 3, 4], [2, 5, 4], [3, 4, 1], [4, 3, 1]])
    _, cleaned, cl = clean_sequence(X, faces)
    assert np.array_equal(derive_clean_faces(cl.original_faces, cl.to_clean), cleaned)


def test_crc_is_zlib_crc32():
    data = _full()
    secs = bitstream.read_container(data)
    s = secs[bitstream.SECTION_NAMES]
    assert s.crc == zlib.crc32(s.data)
