"""The fast kernels give exactly what the straightforward ones gave (issue 10, speed).

The references below are the previous implementations, kept here verbatim in behaviour: the bit-plane
coder replaying the significance state plane by plane, and quantization with temporaries. The fast
versions must give the same bytes and the same integers/floats bit for bit; the coefficient-domain
KG error must agree with the one measured on reconstructed vertices.
"""

from __future__ import annotations

import numpy as np
import pytest
from golden import make_golden

from meshlab_motion.codec import bitplane, encode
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

    from meshlab_motion import gft

    anim = make_golden.golden_animation()
    params = Params(clusters=2, segments=3, max_segment_vertices=60)
    gft.clear_recent_bases()
    with threadpool_limits(1):
        one = encode.encode_animation(anim, params, target_kg=0.5)
    gft.clear_recent_bases()
    with threadpool_limits(threads):
        other = encode.encode_animation(anim, params, target_kg=0.5)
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
