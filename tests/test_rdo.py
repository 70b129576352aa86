"""The encoder's rate-distortion choices: the last plane's ones dropped, the rows coded (no format change)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import Animation, metrics
from meshlab_motion.codec import EncodeOptions, bitplane, decode_bytes, encode_animation
from meshlab_motion.codec import fragment_coder as fc
from meshlab_motion.codec.options import DEFAULT_BIAS, DEFAULT_ROUNDING
from meshlab_motion.codec.quantize import dequantize, quantize
from meshlab_motion.method import Params

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
import make_sample  # noqa: E402

R, B = DEFAULT_ROUNDING, DEFAULT_BIAS


def _block(seed: int = 4, T: int = 12, N: int = 150):
    """Laplacian coefficients decaying along time and frequency, three segments of 50."""
    rng = np.random.default_rng(seed)
    scale = 4.0 / (1.0 + np.arange(T))[:, None, None] / (1.0 + 0.1 * (np.arange(N) % 50))[None, :, None]
    Y = rng.laplace(0.0, 1.0, size=(T, N, 3)) * scale
    return Y, bitplane.Layout(T, np.arange(N) % 50)


def _error2(Y, Q, step):
    return float(((Y - dequantize(Q, step, R, B, 0)) ** 2).sum())


def test_plane0_contexts_are_the_coders_state_before_plane_0():
    Y, lay = _block()
    mag = np.abs(quantize(Y, 0.5, R))
    np.testing.assert_array_equal(bitplane.plane0_contexts(mag, lay), lay.significance_contexts(mag >= 2))


def test_dropped_ones_are_ones_and_their_error_is_reported():
    Y, lay = _block()
    step = 0.5
    Q = quantize(Y, step, R)
    Q2, extra = bitplane.rdo_drop_ones(Y, Q, step, lay, R, B, 0.2)
    changed = Q2 != Q
    assert changed.sum() > 0
    assert (np.abs(Q[changed]) == 1).all() and (Q2[changed] == 0).all()
    assert extra == pytest.approx(_error2(Y, Q2, step) - _error2(Y, Q, step), rel=1e-9)
    # fewer bits: the estimated chunks of the block shrink
    before = bitplane.estimate_planes([Q], [lay])[2].sum()
    after = bitplane.estimate_planes([Q2], [lay])[2].sum()
    assert after < before


def test_a_larger_slope_drops_more_and_zero_drops_nothing():
    Y, lay = _block(seed=9)
    step = 0.4
    Q = quantize(Y, step, R)
    same, extra = bitplane.rdo_drop_ones(Y, Q, step, lay, R, B, 0.0)
    assert same is Q and extra == 0.0
    prev = np.zeros(Q.shape, dtype=bool)
    for kappa in (0.05, 0.2, 0.5, 2.0):
        dropped = bitplane.rdo_drop_ones(Y, Q, step, lay, R, B, kappa)[0] != Q
        assert (dropped | ~prev).all()  # a superset of the smaller slope's
        prev = dropped
    assert prev.sum() < (np.abs(Q) == 1).sum()  # an expensive error is still worth a bit somewhere


def _trot(n_frames: int = 64, period: float = 32.0, freq: int = 8) -> Animation:
    sphere, faces = make_sample.geodesic_sphere(freq)
    rest, limbs = make_sample.rest_shape(sphere, 3)
    X = make_sample.animate(rest, limbs, n_frames, cycles=n_frames / period)
    return Animation(X, faces, tuple(f"{i + 1:04d}.obj" for i in range(n_frames)))


#: ``_trot()`` at KG 0.3 % (642 vertices, 64 frames; the whole file): 8,064 bytes without the
#: rate-distortion choices, 7,865 with them (measured when they were added).
TROT_BYTES = 7865


def test_round_trip_meets_the_target_with_fewer_bytes(monkeypatch):
    anim = _trot()
    params = Params(clusters=1, segments=1, max_segment_vertices=200)
    data, rep = encode_animation(anim, params, EncodeOptions(target_kg=0.3), return_report=True)
    kg = metrics.kg_error(anim.frames, decode_bytes(data).animation.frames)
    assert kg <= 0.3
    assert kg == pytest.approx(rep["kg"], rel=1e-6)  # the encoder decoded what it wrote
    assert len(data) <= 1.01 * TROT_BYTES
    monkeypatch.setattr(fc, "RDO_KAPPA", 0.0)
    plain = encode_animation(anim, params, EncodeOptions(target_kg=0.3))
    assert len(data) < len(plain)
    # a fixed step: the same decoder reads it, with fewer bytes and a little more error
    monkeypatch.setattr(fc, "RDO_KAPPA", 0.2)
    fine = encode_animation(anim, params, EncodeOptions(step=2e-3))
    monkeypatch.setattr(fc, "RDO_KAPPA", 0.0)
    fine0 = encode_animation(anim, params, EncodeOptions(step=2e-3))
    e, e0 = (metrics.kg_error(anim.frames, decode_bytes(d).animation.frames) for d in (fine, fine0))
    assert len(fine) < len(fine0) and e0 <= e <= 1.2 * e0
