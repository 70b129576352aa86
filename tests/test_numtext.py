"""``exchange.numtext``: vectorized ``%.17g`` text, the same bytes as Python's ``%`` operator."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_motion.exchange.numtext import g17_rows


def _python(prefix: str, values: np.ndarray) -> bytes:
    n, k = values.shape
    return (((prefix + " %.17g" * k + "\n") * n) % tuple(values.ravel().tolist())).encode("ascii")


def _same(values, prefix="v", k=3):
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[: v.size // k * k].reshape(-1, k)
    got, want = g17_rows(prefix, v), _python(prefix, v)
    bad = [(a, b) for a, b in zip(got.split(b"\n"), want.split(b"\n"), strict=True) if a != b]
    assert not bad, bad[:5]
    assert got == want


def test_random_positions_at_every_scale():
    rng = np.random.default_rng(7)
    _same(rng.normal(size=60000))
    _same(rng.normal(size=60000) * 10.0 ** rng.integers(-9, 21, size=60000))


def test_random_bit_patterns():
    bits = np.random.default_rng(8).integers(0, 2**63, size=120000, dtype=np.int64).view(np.float64)
    _same(np.where(np.random.default_rng(9).random(bits.size) < 0.5, bits, -bits))


def test_ties_round_half_to_even():
    # m / 2**18 (m odd, 26215..262143) has 18 significant digits ending in 5: an exact tie at 17
    m = np.arange(26215, 262144, 2, dtype=np.float64) / 262144.0
    _same(np.concatenate([m, -m]))
    assert g17_rows("v", np.array([[26215 / 262144.0]])) == b"v %.17g\n" % (26215 / 262144.0)


def test_powers_of_ten_and_their_neighbours():
    p = 10.0 ** np.arange(-8, 19)
    near = [p]
    for _ in range(30):
        near += [np.nextafter(near[-1], np.inf)]
    below = [np.nextafter(p, 0)]
    for _ in range(30):
        below += [np.nextafter(below[-1], 0)]
    v = np.concatenate(near + below)
    _same(np.concatenate([v, -v]))


@pytest.mark.parametrize("x", [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, 1.7976931348623157e308, 1e-4,
                               9.999999999999999e-5, 1e17, 99999999999999992.0, 1.0, -1.0, 0.1, 123456.0])
def test_special_values(x):
    _same(np.full(3, x))
    _same(np.array([x, 0.5, -x]))


def test_integers_and_short_decimals():
    rng = np.random.default_rng(10)
    _same(rng.integers(-10**6, 10**6, size=30000).astype(np.float64))
    _same(rng.integers(-1000, 1000, size=30000) / 8.0)
    _same(np.round(rng.normal(size=30000), 3))


def test_other_prefixes_and_widths_and_empty():
    rng = np.random.default_rng(11)
    _same(rng.normal(size=2000), prefix="vt", k=2)
    _same(rng.normal(size=2000), prefix="vn", k=1)
    assert g17_rows("v", np.zeros((0, 3))) == b""


def test_reads_back_exactly():
    """Exact on purpose: 17 significant digits identify every double (IEEE 754), and parsing is
    correctly rounded, so the text reads back bit for bit on any CPU (no BLAS is involved)."""
    v = np.random.default_rng(12).normal(size=(5000, 3))
    back = np.array(g17_rows("v", v).decode().replace("v ", " ").split(), dtype=np.float64)
    assert np.array_equal(back, v.ravel())
