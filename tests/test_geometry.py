"""Format version 4's edge-length bases: a fragment's KLT rows after the first coded in the bases of the
Laplacian weighted by 1 / edge length of its decoded row 0 (``bitstream.GEOMETRY_EDGE_LENGTH``)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_positions_close, fragment_heads
from forge import build, parse
from golden import make_golden

from meshlab_motion import gft
from meshlab_motion.codec import EncodeOptions, bitstream, decode_bytes, encode_animation, file_info
from meshlab_motion.codec.bitstream import read_container
from meshlab_motion.codec.transform import change_of_basis, to_geometric, truncated_magnitudes
from meshlab_motion.errors import BitstreamError, ParameterError
from meshlab_motion.method import Params
from meshlab_motion.metrics import kg_error

PARAMS = Params(clusters=1, segments=1, max_segment_vertices=150)


@pytest.fixture(scope="module")
def warped():
    return make_golden.warped_animation()


@pytest.fixture(scope="module")
def coded(warped):
    return encode_animation(warped, PARAMS, EncodeOptions(target_kg=0.2), return_report=True)


def test_edge_length_laplacian_of_a_triangle():
    p = np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 1.0, 0]])
    L = gft.edge_length_laplacian(3, np.array([[0, 1], [0, 2], [1, 2]]), p)
    assert L[0, 1] == -0.5 and L[0, 2] == -1.0 and L[1, 2] == pytest.approx(-1 / np.sqrt(5), rel=2**-8)
    np.testing.assert_allclose(L, L.T)
    np.testing.assert_allclose(L.sum(axis=1), 0.0, atol=1e-15)


def test_geometric_bases_are_orthonormal_and_rebuilt_identically(warped):
    faces = warped.faces
    labels = np.arange(warped.n_vertices) * 3 // warped.n_vertices  # three strips
    bases = gft.segment_bases(faces, labels, store=None)
    G = gft.geometric_bases(faces, bases, warped.frames[0])
    G2 = gft.geometric_bases(faces, bases, warped.frames[0].copy(), workers=1)
    for b, g, g2 in zip(bases, G, G2, strict=True):
        np.testing.assert_array_equal(g.vertices, b.vertices)
        np.testing.assert_allclose(g.U.T @ g.U, np.eye(b.size), atol=1e-12)
        # threads against one thread: the eigensolver's floats within 1e-12 per basis entry (the
        # bases are orthonormal, entries <= 1; test_float_paths.py measures such paths below 1e-13)
        np.testing.assert_allclose(g2.U, g.U, rtol=0, atol=1e-12)
        assert not np.allclose(np.abs(g.U), np.abs(b.U))  # an irregular grid: other bases
    Y = np.random.default_rng(0).standard_normal((4, warped.n_vertices, 3))
    M = change_of_basis(bases, G)
    Z = to_geometric(Y, bases, M)
    assert np.einsum("ijk,ijk->", Z, Z) == pytest.approx(np.einsum("ijk,ijk->", Y, Y))
    np.testing.assert_allclose(to_geometric(Z, bases, M, transpose=True), Y, atol=1e-12)


def test_truncated_magnitudes_keep_the_planes_above():
    Q = np.array([-13, -1, 0, 5, 8, 15])
    np.testing.assert_array_equal(truncated_magnitudes(Q, 2), [-12, 0, 0, 4, 8, 12])


def test_an_irregular_grid_codes_its_rows_in_edge_length_bases(warped, coded):
    data, rep = coded
    assert data[4] == bitstream.FORMAT_VERSION
    geo = rep["rate_search"][0]["geometry"]
    assert geo["chosen"] == "edge_length" and geo["bytes"]["edge_length"] < geo["bytes"]["combinatorial"]
    assert parse(data).records[0].head["reserved1"] == bitstream.GEOMETRY_EDGE_LENGTH
    dec = decode_bytes(data)
    assert dec.complete and kg_error(warped.frames, dec.animation.frames) <= 0.2 * (1 + 1e-6)
    # smaller than the same file with the combinatorial bases only (the choice turned off)
    from meshlab_motion.codec import fragment_coder

    old = fragment_coder.GEOMETRY_MAX_WORK
    fragment_coder.GEOMETRY_MAX_WORK = 0.0
    try:
        plain = encode_animation(warped, PARAMS, EncodeOptions(target_kg=0.2))
    finally:
        fragment_coder.GEOMETRY_MAX_WORK = old
    assert parse(plain).records[0].head["reserved1"] == bitstream.GEOMETRY_COMBINATORIAL
    assert len(data) < len(plain)


def test_edge_length_fragments_decode_frames_and_prefixes(warped, coded):
    data, _ = coded
    full = decode_bytes(data).animation.frames
    assert_positions_close(decode_bytes(data, frames="3:7").animation.frames, full[3:7])
    errors = []
    for frac in (0.5, 0.7, 0.85, 0.95):  # cut inside the chunks: fewer planes, every frame still there
        part = decode_bytes(data, max_bytes=int(frac * len(data)))
        assert not part.complete and part.animation.frames.shape == full.shape
        assert np.isfinite(part.animation.frames).all()
        errors.append(kg_error(warped.frames, part.animation.frames))
    assert errors == sorted(errors, reverse=True) and errors[-1] < 10.0


def test_an_unknown_geometry_mode_is_refused(coded):
    f = parse(coded[0])
    f.records[0].head["reserved1"] = 2
    with pytest.raises(BitstreamError, match="unknown geometry mode 2"):
        decode_bytes(build(f))


def test_warped_golden_file_decodes_and_reencodes():
    golden = make_golden.GOLDEN_WARPED.read_bytes()
    assert golden[4] == bitstream.FORMAT_VERSION
    assert parse(golden).records[0].head["reserved1"] == bitstream.GEOMETRY_EDGE_LENGTH
    assert_positions_close(decode_bytes(golden).animation.frames, np.load(make_golden.EXPECTED_WARPED))
    new = make_golden.encode_golden_warped()
    modes = [[r.head["reserved1"] for r in parse(d).records] for d in (new, golden)]
    assert modes[0] == modes[1]
    assert abs(len(new) - len(golden)) <= 0.01 * len(golden)
    assert len(file_info(golden)["fragments"]) == 1
    shaped = make_golden.GOLDEN_WARPED_SHAPES.read_bytes()
    h = bitstream.unpack_sequence_header(bitstream.read_container(shaped)[bitstream.SECTION_HEADER].data)
    assert h.flags == bitstream.FLAG_SHAPES_EDGE_LENGTH and h.n_fragments == 3
    # both version-4 shape features in one file: edge-length shapes, weights along time in the DCT
    heads = fragment_heads(shaped)
    assert all(x.n_shapes and x.weights == bitstream.WEIGHTS_DCT for x in heads)
    assert_positions_close(decode_bytes(shaped).animation.frames, np.load(make_golden.EXPECTED_WARPED_SHAPES))
    new = make_golden.encode_golden_warped_shapes()
    assert abs(len(new) - len(shaped)) <= 0.01 * len(shaped)


def test_edge_length_bases_of_positions_perturbed_by_float_noise_agree(warped):
    # the decoder's positions come through the float path (another BLAS: ~1e-14 of the diagonal): the
    # bases' product with any coefficients moves by about that much over the smallest eigenvalue gap
    faces = warped.faces
    labels = np.arange(warped.n_vertices) * 2 // warped.n_vertices
    bases = gft.segment_bases(faces, labels, store=None)
    p = warped.frames[5]
    noise = np.random.default_rng(1).standard_normal(p.shape) * 1e-14 * np.ptp(p)
    G, Gp = gft.geometric_bases(faces, bases, p), gft.geometric_bases(faces, bases, p + noise)
    Y = np.random.default_rng(2).standard_normal((3, warped.n_vertices, 3))
    from meshlab_motion.codec.transform import inverse_spatial

    a, b = inverse_spatial(Y, G, warped.n_vertices), inverse_spatial(Y, Gp, warped.n_vertices)
    assert_positions_close(b, a, scale=float(np.abs(Y).max()))


def test_shared_shapes_code_shapes_after_the_first_in_edge_length_bases():
    anim = make_golden.warped_animation(frames=96)
    data, rep = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.2, fragment_frames=32),
                                 return_report=True)
    h = bitstream.unpack_sequence_header(bitstream.read_container(data)[bitstream.SECTION_HEADER].data)
    assert h.n_shapes > 1 and h.flags == bitstream.FLAG_SHAPES_EDGE_LENGTH
    dec = decode_bytes(data)
    assert dec.complete and kg_error(anim.frames, dec.animation.frames) <= 0.2 * (1 + 1e-6)
    assert_positions_close(decode_bytes(data, frames="40:50").animation.frames, dec.animation.frames[40:50])
    # an unknown flag, or the flag in a version-3 file, is refused (the header keeps its length)
    import dataclasses

    from meshlab_motion.codec.bitstream import pack_sequence_header, read_container, write_container

    sections = [(sid, sec.data) for sid, sec in read_container(data).items()]
    head = write_container(sections, bitstream.FORMAT_VERSION)
    assert data.startswith(head)

    def forged(version, flags):
        hs = [(sid, pack_sequence_header(dataclasses.replace(h, flags=flags)) if sid == 1 else d)
              for sid, d in sections]
        return write_container(hs, version) + data[len(head):]

    with pytest.raises(BitstreamError, match="flags 16"):  # no such flag
        decode_bytes(forged(bitstream.FORMAT_VERSION, 16))
    with pytest.raises(BitstreamError, match="motion section missing"):  # FLAG_MOTION without its section
        decode_bytes(forged(bitstream.FORMAT_VERSION, bitstream.FLAG_MOTION))
    with pytest.raises(BitstreamError, match="flags 1 in a version-3 file"):
        decode_bytes(forged(bitstream.VERSION_3, 1))


def test_the_check_decode_reuses_the_encoders_edge_length_bases(warped, monkeypatch):
    from meshlab_motion.codec import CodecCache

    calls = []
    real = gft.geometric_bases
    monkeypatch.setattr(gft, "geometric_bases", lambda *a, **k: calls.append(1) or real(*a, **k))
    cache = CodecCache()
    data = encode_animation(warped, PARAMS, EncodeOptions(target_kg=0.2), cache=cache)
    n = len(calls)
    assert n >= 1 and parse(data).records[0].head["reserved1"] == bitstream.GEOMETRY_EDGE_LENGTH
    decode_bytes(data, cache=cache)
    assert len(calls) == n  # the encoder's, by content
    decode_bytes(data)
    assert len(calls) == n + 1  # a fresh cache builds them once


def test_edge_length_bases_go_to_the_disk_store_and_decode_the_same(warped, coded, tmp_path, monkeypatch):
    data, _ = coded
    monkeypatch.setenv("MESHLAB_MOTION_CACHE", "off")
    ref = decode_bytes(data).animation.frames
    monkeypatch.setenv("MESHLAB_MOTION_CACHE", str(tmp_path))
    cold = decode_bytes(data).animation.frames  # builds and stores every basis (segments >= 128)
    stored = len(list(tmp_path.rglob("*.basis")))
    assert stored >= 2 and stored % 2 == 0  # every piece >= 128 vertices: its two bases
    warm = decode_bytes(data).animation.frames  # reads them
    assert len(list(tmp_path.rglob("*.basis"))) == stored
    assert_positions_close(cold, ref)
    assert_positions_close(warm, ref)


def test_cotangent_laplacian_of_a_right_triangle_is_invariant_to_scale_and_rotation():
    # a right isosceles triangle: the right angle at 0 (cot 0) is opposite edge (1, 2), the 45-degree
    # angles (cot 1) opposite edges (0, 2) and (0, 1): w = cot / 2
    p = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    T = np.array([[0, 1, 2]])
    L = gft.cotangent_laplacian(3, T, p)
    expected = np.array([[1.0, -0.5, -0.5], [-0.5, 0.5, 0.0], [-0.5, 0.0, 0.5]])
    np.testing.assert_allclose(L, expected, rtol=0, atol=1e-12)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(gft.cotangent_laplacian(3, T, 3.0 * p @ R.T + 1.0), L, rtol=0, atol=1e-12)
    # an obtuse angle gives a negative weight; the matrix stays symmetric with rows summing to 0
    q = np.array([[0.0, 0, 0], [2.0, 0, 0], [1.0, 0.2, 0], [1.0, -1.0, 0]])
    L2 = gft.cotangent_laplacian(4, np.array([[0, 1, 2], [0, 3, 1]]), q)
    assert L2[0, 1] > 0  # -w with w = (cot(obtuse at 2) + cot(90 degrees at 3)) / 2 < 0
    np.testing.assert_allclose(L2, L2.T)
    np.testing.assert_allclose(L2.sum(axis=1), 0.0, atol=1e-15)
    with pytest.raises(ParameterError, match="laplacian must be one of"):
        gft.geometric_bases(T, gft.segment_bases(T, np.zeros(3, dtype=int), store=None), p, laplacian="cot")


def test_shapes_in_cotangent_bases_decode_and_the_flag_is_checked(monkeypatch):
    import dataclasses

    from meshlab_motion.codec import fragment_coder as fcm
    from meshlab_motion.codec import shapes
    from meshlab_motion.codec.bitstream import pack_sequence_header, read_container, write_container

    # the warped grid keeps the edge-length bases by measurement: the cotangent ones forced here
    monkeypatch.setattr(shapes, "SHAPES_LAPLACIANS", ("cotangent",))
    monkeypatch.setattr(fcm, "GEOMETRY_MARGIN", -1.0)
    anim = make_golden.warped_animation(frames=96)
    data = encode_animation(anim, PARAMS, EncodeOptions(target_kg=0.2, fragment_frames=32))
    h = bitstream.unpack_sequence_header(read_container(data)[bitstream.SECTION_HEADER].data)
    assert h.flags == bitstream.FLAG_SHAPES_EDGE_LENGTH | bitstream.FLAG_SHAPES_COTANGENT and h.n_shapes > 1
    dec = decode_bytes(data)
    assert dec.complete and kg_error(anim.frames, dec.animation.frames) <= 0.2 * (1 + 1e-6)
    assert_positions_close(decode_bytes(data, frames="40:50").animation.frames, dec.animation.frames[40:50])
    # the same file read as edge-length shapes decodes to other positions: the flag is what is read
    sections = [(sid, sec.data) for sid, sec in read_container(data).items()]
    head = write_container(sections, bitstream.FORMAT_VERSION)

    def forged(version, flags):
        hs = [(sid, pack_sequence_header(dataclasses.replace(h, flags=flags)) if sid == 1 else d)
              for sid, d in sections]
        return write_container(hs, version) + data[len(head):]

    other = decode_bytes(forged(bitstream.FORMAT_VERSION, bitstream.FLAG_SHAPES_EDGE_LENGTH))
    assert np.abs(other.animation.frames - dec.animation.frames).max() > 1e-6
    with pytest.raises(BitstreamError, match="cotangent shapes without geometric bases"):
        decode_bytes(forged(bitstream.FORMAT_VERSION, bitstream.FLAG_SHAPES_COTANGENT))
    with pytest.raises(BitstreamError, match="flags 9 in a version-4 file"):
        decode_bytes(forged(bitstream.VERSION_4, 9))


def test_cotangent_shapes_golden_file():
    """The version-5 golden file of shapes in cotangent bases (header flag 8, with flag 1) decodes to its
    frames, whole and by frame range, and the encoder writes the same container again (within 1 % of its
    size: the search's float path may move a plane; the decoded positions are the check)."""
    golden = make_golden.GOLDEN_COTANGENT.read_bytes()
    assert golden[4:6] == bytes([bitstream.FORMAT_VERSION, 0])
    h = bitstream.unpack_sequence_header(read_container(golden)[bitstream.SECTION_HEADER].data)
    assert h.flags == bitstream.FLAG_SHAPES_EDGE_LENGTH | bitstream.FLAG_SHAPES_COTANGENT
    expected = np.load(make_golden.EXPECTED_COTANGENT)
    assert_positions_close(decode_bytes(golden).animation.frames, expected)
    assert_positions_close(decode_bytes(golden, frames="40:50").animation.frames, expected[40:50])
    new = make_golden.encode_golden_cotangent()
    assert list(read_container(new)) == list(read_container(golden))
    assert abs(len(new) - len(golden)) <= 0.01 * len(golden)
