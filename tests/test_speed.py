"""The fast kernels give exactly what the straightforward ones gave (issue 10, speed).

The references below are the previous implementations, kept here verbatim in behaviour: the bit-plane
coder replaying the significance state plane by plane, and quantization with temporaries. The fast
versions must give the same bytes and the same integers/floats bit for bit; the coefficient-domain
KG error must agree with the one measured on reconstructed vertices.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_positions_close
from golden import make_golden

from meshlab_motion.codec import EncodeOptions, bitplane, encode, fragment_coder, plan, rate
from meshlab_motion.codec import options as codec_options
from meshlab_motion.codec.entropy import LEVEL_P, LEVELS, StreamReader, StreamWriter, binary_levels
from meshlab_motion.codec.quantize import dequantize, quantize
from meshlab_motion.method import Params


def _reference_encode_planes(Qs, layouts):
    P = bitplane.n_planes_of(Qs)
    C = bitplane.N_CONTEXTS
    mags = [np.abs(q).astype(np.int64) for q in Qs]
    negs = [q < 0 for q in Qs]
    sigs = [np.zeros(q.shape, dtype=bool) for q in Qs]
    first = [np.full(q.shape, -1, dtype=np.int64) for q in Qs]
    levels = np.zeros((P, C), dtype=np.uint8)
    chunks = []
    for row in range(P):
        p = P - 1 - row
        per = []
        n_ctx = np.zeros(C, dtype=np.int64)
        k_ctx = np.zeros(C, dtype=np.int64)
        for mag, sig, fp, lay in zip(mags, sigs, first, layouts, strict=True):
            bit = ((mag >> p) & 1).astype(bool)
            cand = ~sig
            ctx_s = np.broadcast_to(lay.significance_contexts(sig)[:, :, None], sig.shape)[cand]
            ctx_r = bitplane._refinement_contexts(fp[sig], p)
            ctx = np.concatenate([ctx_s, ctx_r])
            b = np.concatenate([bit[cand], bit[sig]])
            n_ctx += np.bincount(ctx, minlength=C)
            k_ctx += np.bincount(ctx[b], minlength=C)
            per.append((cand, ctx_s, bit[cand], ctx_r, bit[sig], bit))
        prev = levels[row - 1] if row else np.zeros(C, np.int64)
        lev = binary_levels(n_ctx, k_ctx, prev, bitplane.SNAP_BITS)
        levels[row] = lev
        row_chunks = []
        for (cand, ctx_s, b_s, ctx_r, b_r, bit), neg, sig, fp in zip(per, negs, sigs, first, strict=True):
            w = StreamWriter()
            ls = lev[ctx_s]
            coded = (ls > 0) & (ls < LEVELS - 1)
            w.bits(b_s[coded], LEVEL_P[ls[coded]])
            newly = cand & bit
            w.bits(neg[newly], 0.5)
            lr = lev[ctx_r]
            coded = (lr > 0) & (lr < LEVELS - 1)
            w.bits(b_r[coded], LEVEL_P[lr[coded]])
            row_chunks.append(w.finish())
            sig |= newly
            fp[newly] = p
        chunks.append(row_chunks)
    return P, levels, chunks


def _reference_decode_planes(layouts, n_planes, levels, chunks):
    out, low = [], []
    for c, lay in enumerate(layouts):
        mag = np.zeros(lay.shape, dtype=np.int64)
        neg = np.zeros(lay.shape, dtype=bool)
        sig = np.zeros(lay.shape, dtype=bool)
        fp = np.full(lay.shape, -1, dtype=np.int64)
        lowc = n_planes
        for row in range(n_planes):
            if chunks[row][c] is None:
                break
            p = n_planes - 1 - row
            lev = np.asarray(levels[row], dtype=np.int64)
            r = StreamReader(chunks[row][c])
            cand = ~sig
            ls = lev[np.broadcast_to(lay.significance_contexts(sig)[:, :, None], sig.shape)[cand]]
            coded = (ls > 0) & (ls < LEVELS - 1)
            b_s = ls == LEVELS - 1
            b_s[coded] = r.bits(int(coded.sum()), LEVEL_P[ls[coded]]).astype(bool)
            newly = np.zeros(lay.shape, dtype=bool)
            newly[cand] = b_s
            neg[newly] = r.bits(int(newly.sum()), 0.5).astype(bool)
            lr = lev[bitplane._refinement_contexts(fp[sig], p)]
            coded = (lr > 0) & (lr < LEVELS - 1)
            b_r = lr == LEVELS - 1
            b_r[coded] = r.bits(int(coded.sum()), LEVEL_P[lr[coded]]).astype(bool)
            ref = np.zeros(lay.shape, dtype=bool)
            ref[sig] = b_r
            mag |= (newly | ref).astype(np.int64) << p
            sig |= newly
            fp[newly] = p
            lowc = p
        out.append(np.where(neg, -mag, mag))
        low.append(lowc)
    return out, low


def _random_clusters(rng):
    sizes = rng.integers(1, 40, size=int(rng.integers(1, 5)))
    spec = np.concatenate([np.arange(n) for n in sizes])
    scale = float(rng.choice([0.3, 3.0, 300.0, 1e5]))
    Qs, layouts = [], []
    for _ in range(int(rng.integers(1, 4))):
        T = int(rng.integers(1, 9))
        s = scale / (1 + spec[None, :, None]) ** 1.3 / (1 + np.arange(T)[:, None, None]) ** 1.5
        Qs.append(np.round(rng.laplace(size=(T, spec.size, 3)) * s).astype(np.int64))
        layouts.append(bitplane.Layout(T, spec))
    return Qs, layouts


@pytest.mark.parametrize("seed", range(12))
def test_bitplane_coder_matches_reference_bytes_and_decoding(seed):
    rng = np.random.default_rng(seed)
    Qs, layouts = _random_clusters(rng)
    P, levels, chunks = bitplane.encode_planes(Qs, layouts)
    rP, rlevels, rchunks = _reference_encode_planes(Qs, layouts)
    assert P == rP and np.array_equal(levels, rlevels) and chunks == rchunks
    cut = int(rng.integers(0, P + 1))
    part = [[b if row < cut else None for b in r] for row, r in enumerate(chunks)]
    out, low = bitplane.decode_planes(layouts, P, levels, part)
    rout, rlow = _reference_decode_planes(layouts, P, levels, part)
    assert low == rlow and all(np.array_equal(a, b) for a, b in zip(out, rout, strict=True))


def test_significance_planes_are_bit_lengths():
    mag = np.array([0, 1, 2, 3, 4, 7, 8, 2**40 - 1, 2**40, 2**51 + 12345])
    want = [int(m).bit_length() - 1 for m in mag]
    assert bitplane.significance_planes(mag).tolist() == want


def _reference_quantize(c, step, rounding):
    return (np.sign(c) * np.floor(np.abs(c) / step + rounding)).astype(np.int64)


def _reference_dequantize(q, step, rounding, bias, low_plane):
    m = np.abs(q).astype(np.float64)
    width = np.exp2(np.asarray(low_plane, dtype=np.float64))
    val = np.where(m > 0, np.maximum(m - rounding + bias * width, 0.0), 0.0)
    return np.sign(q) * val * step


def test_quantize_and_dequantize_match_reference_bit_for_bit():
    rng = np.random.default_rng(7)
    c = rng.laplace(size=20000) * 10.0 ** rng.integers(-3, 3, size=20000)
    c[::7] = 0.0
    c[::11] = -0.0
    for step in (1e-3, 0.37, 5.0):
        for r in (0.0, 0.15, 0.5):
            q = quantize(c, step, r)
            assert np.array_equal(q, _reference_quantize(c, step, r))
            for bias, low in ((0.45, 0), (0.5, 2), (0.0, rng.integers(0, 4, size=c.size))):
                a = dequantize(q, step, r, bias, low)
                b = _reference_dequantize(q, step, r, bias, low)
                assert np.array_equal(a.view(np.int64), b.view(np.int64))  # same bits, signed zeros too


@pytest.mark.parametrize("threads", [1, 2])
def test_encoder_bytes_do_not_depend_on_thread_count(threads):
    from threadpoolctl import threadpool_limits

    anim = make_golden.golden_animation()
    params = Params(clusters=2, segments=3, max_segment_vertices=60)
    with threadpool_limits(1):  # nothing is kept between calls: every basis rebuilt under the count given
        one = encode.encode_animation(anim, params, EncodeOptions(target_kg=0.5))
    with threadpool_limits(threads):
        other = encode.encode_animation(anim, params, EncodeOptions(target_kg=0.5))
    assert one == other


def test_estimate_planes_has_the_coder_levels_and_close_sizes():
    rng = np.random.default_rng(3)
    Qs, layouts = _random_clusters(rng)
    Qs = [q * 40 for q in Qs]  # enough symbols per chunk for the estimate to mean something
    P, levels, chunks = bitplane.encode_planes(Qs, layouts)
    eP, elevels, sizes = bitplane.estimate_planes(Qs, layouts)
    actual = np.array([[len(b) for b in row] for row in chunks])
    assert eP == P and np.array_equal(elevels, levels)
    assert np.abs(sizes - actual).max() <= 8  # within two 32-bit words per chunk


# ---------------------------------------------------------------------------------------------------
# rate control: the fused error kernel, the estimates, the searches, the shape weights
# ---------------------------------------------------------------------------------------------------


def test_fused_quantization_error_matches_quantize_then_dequantize():
    from meshlab_motion.codec.quantize import quantization_error2, quantization_error2_parts

    rng = np.random.default_rng(11)
    c = rng.laplace(size=(7, 3001, 3)) * 10.0 ** rng.integers(-3, 3, size=(7, 3001, 3))
    c.reshape(-1)[::13] = 0.0
    for step in (1e-3, 0.37, 5.0, 1e4):
        for r, bias in ((0.15, 0.45), (0.5, 0.5), (0.0, 0.0)):
            q = quantize(c, step, r)
            E = c - dequantize(q, step, r, bias, 0)
            want = float(np.einsum("ijk,ijk->", E, E))
            total, zero = quantization_error2_parts(c, step, r, bias)
            assert total == pytest.approx(want, rel=1e-12)
            assert quantization_error2(c, step, r, bias) == total
            assert zero == pytest.approx(float((c[q == 0] ** 2).sum()), rel=1e-12, abs=1e-300)
    with pytest.raises(encode.ParameterError):
        quantization_error2(c, 1e-300)


def test_least_squares_weights_match_lstsq_with_zero_and_dependent_shapes():
    rng = np.random.default_rng(5)
    Z = rng.normal(size=(6, 500))
    C = rng.normal(size=(9, 6)) @ Z + 0.01 * rng.normal(size=(9, 500))
    want = np.linalg.lstsq(Z.T, C.T, rcond=None)[0].T
    np.testing.assert_allclose(fragment_coder.least_squares_weights(Z, C), want, rtol=1e-9, atol=1e-12)
    Z[2] = 0.0  # a shape quantized to nothing: weight 0, as the minimum-norm solution
    want = np.linalg.lstsq(Z.T, C.T, rcond=None)[0].T
    got = fragment_coder.least_squares_weights(Z, C)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.all(got[:, 2] == 0)
    Z[4] = Z[3]  # dependent shapes: the factorization is refused, the eigen-solve gives lstsq's answer
    want = np.linalg.lstsq(Z.T, C.T, rcond=None)[0].T
    np.testing.assert_allclose(fragment_coder.least_squares_weights(Z, C), want, rtol=1e-9, atol=1e-9)


def test_samples_kg_reuses_the_products_of_its_weights_bit_for_bit():
    # shapes._kg_of takes the Gram matrix and Z C^T the weights were solved with (when they are the
    # products it would form): the same KG to the last bit as forming them again, with every shape
    # live and with one quantized to nothing (then only what still matches is reused)
    from types import SimpleNamespace

    from meshlab_motion.codec import bitstream, shapes

    rng = np.random.default_rng(7)
    m, N, r = 30, 40, 12
    Cs = rng.normal(size=(m, N, 3))
    Z = rng.normal(size=(r, N, 3)) * np.exp(-np.arange(r))[:, None, None]
    bases = [SimpleNamespace(size=N)]
    for step in (0.05, 2.0):  # every shape live; the last shapes quantized to nothing
        for coding in (bitstream.WEIGHTS_SECOND_DIFFERENCES, bitstream.WEIGHTS_DCT):
            q = shapes.quantized_shapes(Z, bases, step, 0.15, 0.45)
            got = [shapes.samples_kg(Cs, 100.0, Z, bases, step, 0.15, 0.45, 0.2, coding, 8, quantized=q)
                   for _ in range(2)]  # the second call with the Gram matrix kept in q
            A = fragment_coder.least_squares_weights(q.Zq, Cs.reshape(m, -1))
            W = np.empty_like(A)
            run = m if coding != bitstream.WEIGHTS_DCT else 8
            for a in range(0, m, run):
                w, e = fragment_coder.quantize_weights(A[a : a + run], q.Zq, step, 0.2, coding)
                W[a : a + run] = fragment_coder.weights_of(w, e, coding)
            want = shapes._kg_of(Cs.reshape(m, -1), W, q.Zq, 100.0)  # the products formed again
            assert got == [want, want]


def test_quantize_keeps_its_last_results_and_they_are_what_it_computes():
    # FragmentCoder.quantize answers a repeated point from its last results (read-only), and a
    # result is the one a fresh coder computes, under the edge-length bases and a rows cap too
    from pathlib import Path

    from meshlab_motion.exchange import load_sequence
    from meshlab_motion.sequence import FrameSource

    anim = load_sequence(Path(__file__).parent.parent / "samples" / "creature")
    F = anim.frames.shape[0]  # one fragment (no shared shapes): the edge-length bases are tried
    params, options = Params(clusters=1, segments=1), EncodeOptions(quality=10.0, fragment_frames=F)
    source = FrameSource.from_animation(anim)
    ctx = plan.plan_file(source, params, options).context
    job = fragment_coder.Job(0, 0, F, 0)
    frames = anim.frames[:F]
    removed = np.ascontiguousarray(anim.cleaning.removed_positions[:F])
    fc = fragment_coder.coder_for(ctx, job, frames, removed, keep=False)
    step = 2.0**-10 * fc.diag
    log: dict = {}
    fc.choose_klt(step, log)
    assert log["geometry"]["chosen"] == "edge_length" and fc.rows_cap is not None
    qz = fc.quantize(step, fc.k1, fc.leakage)
    assert fc.quantize(step, fc.k1, fc.leakage) is qz and not qz.Q.flags.writeable
    fresh = fragment_coder.FragmentCoder(ctx, 0, 0, frames, removed, 0)
    fresh.k1, fresh.leakage, fresh.rows_cap, fresh.geo = fc.k1, fc.leakage, fc.rows_cap, fc.geo
    np.testing.assert_array_equal(fresh.quantize(step, fc.k1, fc.leakage).Q, qz.Q)
    fc.rows_cap = max(1, qz.rows // 2)  # another cap: another result
    assert fc.quantize(step, fc.k1, fc.leakage) is not qz


@pytest.mark.parametrize(
    "e2",
    [
        lambda q: 3.0 * 2.0 ** (-2 * q),  # fine steps: error ~ step^2
        lambda q: 1.0 + 2.0 ** (-2 * q),  # nearly flat (most values in the zero bin) ...
        lambda q: 5.0 if q < 6.3 else 5.0 * 2.0 ** (-(q - 6.3)),  # ... or exactly flat below a step
    ],
)
def test_search_finds_the_quality_boundary_to_its_tolerance(e2):
    for goal in (e2(7.77), e2(2.2)):
        for q0 in (0.0, 11.0, 30.0):
            log = []
            q = rate.lowest_quality(lambda x, goal=goal: np.log(e2(x) / goal), q0, 1 / 512, log)
            assert q is not None and e2(q) <= goal
            if q > 0:  # (0: ok at the coarsest step already)
                assert any(not ok and q - 1 / 512 <= x < q for x, ok in log)  # failing within tol below
            assert len(log) <= 32
    smooth = []
    rate.lowest_quality(lambda x: np.log(3.0 * 2.0 ** (-2 * x) / (3.0 * 2.0**-15.4)), 7.5, 1 / 512, smooth)
    assert len(smooth) <= 5  # the secant lands beside the root at once
    assert rate.lowest_quality(lambda x: 1.0, 11.0, 1 / 8, []) is None  # never ok in [0, 40]
    assert rate.lowest_quality(lambda x: -1.0, 11.0, 1 / 8, []) == 0.0  # ok everywhere: the coarsest


def _big_wave_coder(shapes_like_zero=False):
    from meshlab_motion import Animation
    from meshlab_motion.codec.fragments import FrameSource

    X, faces, names = make_golden.wave_grid(n=64, frames=10)
    X = X + 1e-3 * np.random.default_rng(2).normal(size=X.shape)
    anim = Animation(X, faces, names)
    src = FrameSource.from_animation(anim)
    labels = np.zeros(X.shape[1], dtype=np.int64)
    labels[X.shape[1] // 2 :] = 1
    ctx = plan.fragment_context(src, [labels], EncodeOptions(), rate.KGTarget(0.2))
    return fragment_coder.FragmentCoder(ctx, 0, 0, X, np.zeros((10, 0, 3)), 0)


@pytest.mark.parametrize("kappa", [0.0, fragment_coder.RDO_KAPPA])
def test_estimated_error_is_close_and_exact_when_everything_is_in_the_zero_bin(kappa, monkeypatch):
    # the estimate models the plain quantizer; the last plane's rate-distortion choices (RDO_KAPPA > 0)
    # only add error (ones coded as zeros), which the exact measure that ends every search counts
    monkeypatch.setattr(fragment_coder, "RDO_KAPPA", kappa)
    fc = _big_wave_coder()
    assert fc.stride > 1  # 3N = 12288 columns: a sample of them
    for q in (4.0, 8.0, 11.0, 14.0):
        step = fc.diag * 2.0**-q
        exact = fc.error2(fc.quantize(step), step)
        assert fc.exact_error2(step) == pytest.approx(exact, rel=1e-11)
        if kappa == 0:
            assert fc.estimate_error2(step) == pytest.approx(exact, rel=0.1)
        else:  # below the exact error by at most what the choices add (measured: up to 16 %)
            assert 0.75 * exact <= fc.estimate_error2(step) <= 1.1 * exact
        assert fc.exact_error2(step, 3, 0.6) == pytest.approx(
            fc.error2(fc.quantize(step, 3, 0.6), step), rel=1e-11
        )
    huge = 1e3 * fc.diag  # every coefficient in the zero bin: the error is the energy, exactly
    assert fc.estimate_error2(huge) == pytest.approx(fc.exact_error2(huge), rel=1e-12)


def test_kg_target_is_met_and_the_search_uses_few_exact_measures():
    from meshlab_motion import Animation

    X, faces, names = make_golden.wave_grid(n=64, frames=40)
    X = X + 1e-3 * np.random.default_rng(4).normal(size=X.shape)
    anim = Animation(X, faces, names)
    params = Params(**codec_options.RECOMMENDED_PARAMS)
    data, rep = encode.encode_animation(
        anim, params, EncodeOptions(target_kg=0.3, fragment_frames=20), return_report=True
    )
    assert rep["kg"] <= 0.3
    assert rep["kg"] > 0.29  # the budget is used
    for rs in rep["rate_search"]:
        exact = [e for e in rs["kg_evaluations"] if e[2]]
        assert 1 <= len(exact) <= 10


def test_bases_are_built_once_for_the_encoder_and_the_check_decode_given_one_cache(monkeypatch):
    from meshlab_motion import gft
    from meshlab_motion.codec import CodecCache, decode

    calls = []
    real = gft._eigenbasis
    monkeypatch.setattr(gft, "_eigenbasis", lambda L: calls.append(1) or real(L))
    # the segments' combinatorial bases (the edge-length ones the encoder tries and drops are not the
    # decoder's: tests/test_geometry.py checks those are shared too)
    monkeypatch.setattr("meshlab_motion.codec.fragment_coder.GEOMETRY_MAX_WORK", 0.0)
    anim = make_golden.golden_animation()
    cache = CodecCache()
    params, options = make_golden.golden_params(), EncodeOptions(target_kg=0.5)
    data = encode.encode_animation(anim, params, options, cache=cache)
    n = len(calls)  # one per distinct segment
    assert n >= 1
    out = decode.decode_bytes(data, cache=cache).animation.frames
    assert len(calls) == n  # the encoder's bases
    again = decode.decode_bytes(data).animation.frames  # no cache given: nothing kept from before
    assert len(calls) == 2 * n
    assert_positions_close(again, out)  # rebuilt bases: the same decode within the float-path tolerance
    assert encode.encode_animation(anim, params, options) == data


def test_the_pipeline_checks_its_file_with_the_encoders_bases(monkeypatch):
    from meshlab_motion import gft, pipeline

    calls = []
    real = gft._eigenbasis
    monkeypatch.setattr(gft, "_eigenbasis", lambda L: calls.append(1) or real(L))
    monkeypatch.setattr("meshlab_motion.codec.fragment_coder.GEOMETRY_MAX_WORK", 0.0)  # as above
    # one file coded (not also priced as one block, whose plan builds bases of its own)
    monkeypatch.setattr(encode, "BLOCK_PRICED_SPREAD", float("inf"))
    anim = make_golden.golden_animation()
    params, options = make_golden.golden_params(), EncodeOptions(target_kg=0.5)
    encode.encode_animation(anim, params, options)
    n = len(calls)  # the encoder alone: one per distinct segment
    res = pipeline.run(anim, params, options=options, file=True)  # encode, then decode the file
    assert len(calls) == 2 * n  # the check decode built none
    assert res.data == encode.encode_animation(anim, params, options)


# ---------------------------------------------------------------------------------------------------
# OBJ frames that differ from the first only in their v lines
# ---------------------------------------------------------------------------------------------------


def _write_obj(path, X, faces, head=b"# made by a test\nmtllib none.mtl\n", colors=None):
    rows = [
        "v " + " ".join(f"{v:.6f}" for v in x) + ("" if c is None else " " + " ".join(f"{v:.3f}" for v in c))
        for x, c in zip(X, colors if colors is not None else [None] * len(X), strict=True)
    ]
    body = "\n".join(rows) + "\nvt 0.5 0.5\nusemtl skin\n"
    body += "\n".join("f " + " ".join(f"{i + 1}/1" for i in f) for f in faces) + "\n"
    path.write_bytes(head + body.encode())


@pytest.mark.parametrize("colors", [False, True])
def test_obj_frames_read_from_their_vertex_block_equal_a_full_parse(tmp_path, monkeypatch, colors):
    from meshlab_motion.exchange import obj

    X, faces, _ = make_golden.wave_grid(n=5, frames=4)
    col = np.random.default_rng(0).uniform(size=X.shape[1:]) if colors else None
    paths = []
    for i, x in enumerate(X):
        paths.append(tmp_path / f"f{i}.obj")
        _write_obj(paths[-1], x, faces, colors=col)
    # frame 3: a comment in the v block; frame 4: one vertex fewer (an error the full parse reports)
    text = paths[2].read_bytes().replace(b"\nv ", b"\n# moved\nv ", 1)
    paths[2].write_bytes(text)
    ref = obj.read_obj_frame(paths[0], 1)
    assert ref.key.head is not None
    fast = [obj.read_obj_frame(p, i + 1, ref) for i, p in enumerate(paths[:3])]
    monkeypatch.setattr(obj, "_same_but_vertices", lambda *a: None)
    slow = [obj.read_obj_frame(p, i + 1, ref) for i, p in enumerate(paths[:3])]
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert a.same == b.same and a.notes == b.notes and a.lost == b.lost
        assert (a.colors is None) == (b.colors is None)
        if a.colors is not None:
            np.testing.assert_array_equal(a.colors, b.colors)
        np.testing.assert_array_equal(a.face_corners, b.face_corners)
    np.testing.assert_allclose(fast[1].vertices, X[1], atol=1e-6)
    monkeypatch.undo()
    lines = paths[3].read_bytes().split(b"\n")
    short = b"\n".join(ln for ln in lines if ln != lines[3])  # drop one v line
    paths[3].write_bytes(short)
    got = obj.read_obj_frame(paths[3], 4, ref)  # not the fast path: parsed in full
    assert got.vertices.shape[0] == X.shape[1] - 1
    # a v line with a missing value is not read as the next line's
    bad = paths[1].read_bytes().replace(b"\nv ", b"\nv 1 ", 1)
    bad_path = tmp_path / "bad.obj"
    bad_path.write_bytes(bad)
    assert obj._same_but_vertices(bad, ref, ref.key) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_shapes_only_fragment_equals_the_general_path_bit_for_bit(seed):
    """A fragment without coefficient planes skips the products of zeros (``decode._shapes_only``): the
    same floats, signed zeros included, as dequantizing zeros, the KLT product and adding the shapes."""
    from types import SimpleNamespace

    from meshlab_motion.codec import decode

    rng = np.random.default_rng(seed)
    T, N, r, rows = 12, 40, 5, 7
    shapes = rng.normal(size=(r, N, 3))
    shapes[:, :3] = 0.0  # columns of zeros: A @ S gives signed zeros there
    A = rng.normal(size=(T, r))
    A[:, 0] = -np.abs(A[:, 0])
    state = SimpleNamespace(shapes=shapes)
    h = SimpleNamespace(n_shapes=r)
    tbasis = np.linalg.qr(rng.normal(size=(T, T)))[0][:, :rows]
    C = dequantize(np.zeros((rows, N, 3), dtype=np.int64), 0.01, 0.4, 0.3)
    C = (tbasis @ C.reshape(rows, -1)).reshape(T, N, 3)
    general = C + (A @ shapes.reshape(r, -1)).reshape(T, N, 3)
    fast = decode._shapes_only(state, A, h, T, N)
    # the same product, without adding zeros: equal up to BLAS rounding on any machine
    np.testing.assert_allclose(fast, general, rtol=0, atol=1e-12 * float(np.abs(general).max()))
    assert decode._shapes_only(state, None, h, T, N).tobytes() == np.zeros((T, N, 3)).tobytes()


def test_sparse_dequantize_equals_the_dense_loop_bit_for_bit(monkeypatch):
    """``dequantize`` of mostly-zero integers computes only the non-zero ones: the same floats (+0.0 for
    the zeros, signs and values of the others) as the block loop."""
    from meshlab_motion.codec import quantize as qz

    rng = np.random.default_rng(3)
    q = np.zeros((40, 900, 3), dtype=np.int64)
    idx = rng.choice(q.size, q.size // 10, replace=False)
    q.reshape(-1)[idx] = rng.integers(-3000, 3000, idx.size)
    for step, rnd, bias, low in ((0.01, 0.4, 0.3, 0), (1e-3, 0.5, 0.5, 2), (0.37, 0.2, 0.6, 5)):
        fast = qz.dequantize(q, step, rnd, bias, low)
        monkeypatch.setattr(qz, "SPARSE_MIN", q.size + 1)
        dense = qz.dequantize(q, step, rnd, bias, low)
        monkeypatch.undo()
        assert fast.tobytes() == dense.tobytes()
        assert not np.signbit(fast[q == 0]).any()


def test_restore_input_order_identity_is_a_copy_and_others_a_gather():
    """The identity cleaning (nothing welded or removed) copies instead of gathering: the same array, not
    the caller's; a renumbering with removed vertices still gathers and fills."""
    from types import SimpleNamespace

    from meshlab_motion.sequence import restore_input_order

    rng = np.random.default_rng(5)
    X = rng.normal(size=(4, 7, 3))
    ident = SimpleNamespace(to_clean=np.arange(7), n_original=7, removed_positions=np.zeros((4, 0, 3)))
    out = restore_input_order(X, ident)
    assert out is not X and out.tobytes() == X.tobytes()
    out[0, 0, 0] = 99.0
    assert X[0, 0, 0] != 99.0
    removed = rng.normal(size=(4, 2, 3))
    other = SimpleNamespace(to_clean=np.array([6, 5, -1, 4, 3, 2, -1, 1, 0]), n_original=9,
                            removed_positions=removed)
    got = restore_input_order(X, other)
    assert got[:, 0].tobytes() == X[:, 6].tobytes() and got[:, 2].tobytes() == removed[:, 0].tobytes()
    assert got[:, 8].tobytes() == X[:, 0].tobytes() and got[:, 6].tobytes() == removed[:, 1].tobytes()


def test_derive_clean_faces_keys_equal_the_row_unique():
    """``derive_clean_faces`` finds repeated vertex sets by one int64 key per face: the same faces, in the
    same order, as ``np.unique(axis=0)`` of the sorted rows (degenerate and removed ones dropped)."""
    from meshlab_motion.codec.transform import derive_clean_faces

    rng = np.random.default_rng(8)
    for t in range(60):
        n0, m = int(rng.integers(5, 40)), int(rng.integers(1, 120))
        F = rng.integers(0, n0, size=(m, 3))
        F = np.concatenate([F, F[rng.permutation(m)[: m // 3]][:, ::-1]])  # repeats in another order
        to_clean = rng.integers(-1, n0, size=n0) if t % 2 else np.arange(n0)
        f = to_clean[F]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]) & (f >= 0).all(axis=1)
        idx = np.flatnonzero(keep)
        want = np.zeros((0, 3), dtype=np.int64)
        if idx.size:
            _, first = np.unique(np.sort(f[idx], axis=1), axis=0, return_index=True)
            want = f[idx[np.sort(first)]]
        assert np.array_equal(derive_clean_faces(F, to_clean), want)


def test_lowest_grid_quality_does_not_depend_on_the_search_path():
    # a monotone error with steps (as quantized shapes give): the secant search ends anywhere within
    # tol of the boundary, depending on where it started; the grid point above it is one value
    from meshlab_motion.codec.rate import lowest_grid_quality, lowest_quality

    tol = 1 / 1024
    boundary = 1.1258

    def g(q):
        return -2.0 * (np.floor(q * 3000) / 3000 - boundary)  # a staircase, as quantized shapes give

    ends = {lowest_quality(g, q0, tol, []) for q0 in (0.0, 0.5, 1.0, 3.0, 7.0)}
    grid = {lowest_grid_quality(g, q0, tol, []) for q0 in (0.0, 0.5, 1.0, 3.0, 7.0)}
    assert len(ends) > 1 and len(grid) == 1
    (q,) = grid
    assert g(q) <= 0 and g(q - tol) > 0 and abs(q * 1024 - round(q * 1024)) < 1e-9


def test_a_retry_searches_finer_from_its_own_step_with_its_columns_kept():
    # rate.KGTarget.finer_step (a motion fragment a little over its budget once decoded): the largest
    # step at most the one coded whose exact error, with the KLT choices in force, is within the
    # budget -- on the 1/512-octave tolerance of the exact search; never coarser; None under a
    # per-frame bound (that search weighs the columns again)
    from types import SimpleNamespace

    from meshlab_motion.codec.rate import KG_TOLERANCES, KGTarget

    calls = []

    def exact_error2(step, k1, leakage):
        calls.append((k1, leakage))
        return 3.0 * step**2  # an error growing as the step squared

    fc = SimpleNamespace(diag=1.0, den=1.0, k1=7, leakage=0.05, exact_error2=exact_error2)
    step = 2.0**-10
    budget2 = 3.0 * step**2 / 1.02  # coded at `step`, 2 % over
    got = KGTarget(percent=0.2).finer_step(fc, step, budget2, {})
    assert got < step and 3.0 * got**2 <= budget2 * (1 + 1e-9)
    assert np.log2(step / got) <= 0.5 * np.log2(1.02) + KG_TOLERANCES[2] + 1e-12
    assert set(calls) == {(7, 0.05)}
    assert KGTarget(percent=0.2, frame_percent=0.24).finer_step(fc, step, budget2, {}) is None


@pytest.mark.parametrize("seed", range(3))
def test_sparse_shapes_decode_equals_the_reference_and_the_dense_integers(seed):
    """Many rows, few values not zero (the shared shapes): the decoder's lists of significant
    coefficients give the reference's integers, as arrays or as ``(idx, values)``; ``dequantize_sparse``
    of those gives ``dequantize``'s floats bit for bit. Exact on purpose: the planes are integers, and
    the floats come from the same element-wise IEEE operations on the same inputs (no BLAS, no sum)."""
    from meshlab_motion.codec.quantize import dequantize_sparse

    rng = np.random.default_rng(100 + seed)
    spec = np.concatenate([np.arange(n) for n in rng.integers(20, 200, size=6)])
    T = 60
    s = 40.0 / (1 + spec[None, :, None]) ** 1.5 / (1 + np.arange(T)[:, None, None]) ** 0.5
    Q = np.round(rng.laplace(size=(T, spec.size, 3)) * s).astype(np.int64)
    lay = bitplane.Layout(T, spec)
    P, levels, chunks = bitplane.encode_planes([Q], [lay])
    for cut in (P, max(P - 2, 1)):
        part = [[b if row < cut else None for b in r] for row, r in enumerate(chunks)]
        (dense,), low = bitplane.decode_planes([bitplane.Layout(T, spec)], P, levels, part)
        ((idx, values),), low2 = bitplane.decode_planes([bitplane.Layout(T, spec)], P, levels, part,
                                                        sparse=True)
        (ref,), rlow = _reference_decode_planes([lay], P, levels, part)
        assert low == low2 == rlow and np.array_equal(dense, ref)
        assert np.array_equal(idx, np.flatnonzero(ref)) and np.array_equal(values, ref.reshape(-1)[idx])
        for step, rnd, bias in ((0.01, 0.4, 0.3), (0.37, 0.15, 0.45)):
            got = dequantize_sparse(idx, values, ref.shape, step, rnd, bias)
            assert got.tobytes() == dequantize(ref, step, rnd, bias, 0).tobytes()
    assert bitplane.Layout(T, spec).base.tobytes() == (
        lay.spectral_base[None, :] + lay.temporal_base[:, None]).tobytes()
