"""What the encoder holds while it chooses and codes the shared shapes (issue 19: ``--workers 1`` on
1,000 x 50k peaked at 2.87 GB, most of it ``(r, N, 3)`` int64 copies of the shapes' integers: 268 MB
each at 221 shapes). Peaks are measured with ``tracemalloc`` (numpy reports its buffers to it) in
multiples of one ``(r, N, 3)`` float64 array; the bytes must not change (compared here with the int64
path, and by ``benchmarks/same_bytes.py`` on whole files)."""

from __future__ import annotations

import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest

from meshlab_motion.codec import bitplane, shapes
from meshlab_motion.codec.quantize import compact_integers, dequantize, quantize
from meshlab_motion.codec.records import encode_planes_block
from meshlab_motion.codec.transform import layout_of

R, N = 40, 6000


def smooth_shapes(seed: int = 4) -> np.ndarray:
    """``(R, N, 3)`` coefficients as principal shapes have them: large first rows and low bands."""
    rng = np.random.default_rng(seed)
    scale = 50.0 / (1.0 + np.arange(R))[:, None, None] / (1.0 + np.arange(N) / 200.0)[None, :, None]
    return rng.normal(size=(R, N, 3)) * scale


def peak_bytes(fn, *args, **kwargs):
    """``(result, peak bytes traced during the call above what was traced before it)``."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        out = fn(*args, **kwargs)
        peak = tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()
    return out, peak


def test_compact_integers_keeps_the_values_in_the_narrowest_safe_type():
    q = np.array([[-32767, 0, 32767]], dtype=np.int64)
    assert compact_integers(q).dtype == np.int16 and np.array_equal(compact_integers(q), q)
    assert compact_integers(q - 1).dtype == np.int32  # -32768: |q| would overflow int16
    assert compact_integers(q * 100000).dtype == np.int64
    assert compact_integers(np.zeros((0, 3), dtype=np.int64)).dtype == np.int64
    # dequantize gives the same floats from the compact integers
    rng = np.random.default_rng(0)
    big = rng.integers(-3000, 3000, size=(7, 50, 3)) * (rng.random((7, 50, 3)) < 0.2)
    for low in (0, 2):
        np.testing.assert_array_equal(dequantize(compact_integers(big), 0.1, 0.3, 0.45, low),
                                      dequantize(big, 0.1, 0.3, 0.45, low))


def test_rdo_drop_ones_in_place_makes_no_copy_and_no_magnitude_array():
    Z = smooth_shapes()
    lay = layout_of([SimpleNamespace(size=N)], R)
    step = 0.8
    Q = quantize(Z, step, 0.2)
    want, extra = bitplane.rdo_drop_ones(Z, Q.copy(), step, lay, 0.2, 0.45, 0.2)
    assert extra > 0 and not np.array_equal(want, Q)  # some ones are dropped
    (got, extra2), peak = peak_bytes(bitplane.rdo_drop_ones, Z, Q, step, lay, 0.2, 0.45, 0.2, copy=False)
    assert got is Q and np.array_equal(got, want) and extra2 == extra
    # masks (1 byte per value) and per-position contexts (0.84 x here); before: |Q| and a copy (~2.9 x)
    assert peak < 1.2 * Q.nbytes, f"{peak / Q.nbytes:.2f} x the integers"


def test_the_shapes_section_is_the_int64_one_from_compact_integers_in_less_memory():
    Z = smooth_shapes()
    bases = [SimpleNamespace(size=N)]
    step = 0.8
    (section, Q), peak = peak_bytes(shapes.shapes_section, Z, bases, step, 0.2, 0.45)
    assert Q.dtype == np.int16  # magnitudes here stay below 2**15
    Q64 = shapes.quantize_shapes(Z, bases, step, 0.2, 0.45)
    assert Q64.dtype == np.int64 and np.array_equal(Q, Q64)
    P, index, chunks = encode_planes_block(Q64, layout_of(bases, R))
    assert section.endswith(index + chunks) and section[-len(index + chunks) - 1] == P
    # the quantizer's int64 integers once, then compact ones for the bit-plane coder: 4.1 x Z's bytes
    # here, most of it the coder's per-value work arrays; before, 5.6 x (|Q|, the last plane's copy, the
    # coder's int64 magnitudes)
    assert peak < 4.8 * Z.nbytes, f"{peak / Z.nbytes:.2f} x the shapes"


@pytest.mark.parametrize("rdo", [True, False])
def test_samples_kg_does_not_hold_the_integers_through_the_fit(rdo):
    Z = smooth_shapes()
    rng = np.random.default_rng(5)
    m = 24
    Cs = np.einsum("mr,rnk->mnk", rng.normal(size=(m, R)), Z) + rng.normal(size=(m, N, 3))
    bases = [SimpleNamespace(size=N)]
    kg, peak = peak_bytes(shapes.samples_kg, Cs, 1e6, Z, bases, 0.8, 0.2, 0.45, rdo=rdo)
    assert np.isfinite(kg) and kg > 0
    # the dequantized shapes and compact integers, no copy of the live shapes: 2.2 x (1.6 x without the
    # last plane's choices); before, 4.1 x (3.0 x)
    assert peak < 2.6 * Z.nbytes, f"{peak / Z.nbytes:.2f} x the shapes"
