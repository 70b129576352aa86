"""Shared fixtures: the real sequences in ../shared/data (skipped when absent) and the bundled sample."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

# The on-disk basis cache (meshlab_motion.basis_store) of the test run lives in a folder of its own,
# never in the user's cache folder; child processes (CLI tests) inherit it.
os.environ.setdefault("MESHLAB_MOTION_CACHE", tempfile.mkdtemp(prefix="meshlab-motion-test-cache-"))
DATA = (ROOT / ".." / "shared" / "data").resolve()
SAMPLES = ROOT / "samples"


def shared_sequence(name: str) -> Path:
    """Path of a real sequence in ../shared/data, or skip the test with the reason."""
    path = DATA / name
    if not path.is_dir():
        pytest.skip(f"real data {name!r} not present at {path} (../shared/data is not part of the repo)")
    return path


@pytest.fixture
def horse_dir() -> Path:
    return shared_sequence("horse-gallop")


@pytest.fixture
def cow_dir() -> Path:
    return shared_sequence("cow")


@pytest.fixture
def camel_dir() -> Path:
    return shared_sequence("camel-remeshed")


# --------------------------------------------------------------------------------------------------
# comparing decoded positions computed along different floating-point paths
# --------------------------------------------------------------------------------------------------

#: Decoded positions that went through different floating-point paths -- another CPU's BLAS/LAPACK
#: kernels, other BLAS thread counts, a partial decode (only some frames through the inverse transforms,
#: so products of other shapes), a prefix of the bytes -- agree to within this fraction of the
#: positions' bounding-box diagonal.
#:
#: Why this value: after the integer streams (exact by construction: entropy decoding, dequantization
#: ``(m - r + b 2^p) step`` is one rounding) the decoder's floats pass through a QR of the quantized KLT
#: columns, two products along time and one per segment in space, and the GFT eigenvectors from LAPACK.
#: Different kernels (blocking, FMA, summation order) change each product by a few ulps: measured
#: differences are 2.2e-16 (partial vs full decode) and 1.9e-14 (the golden files on an AMD EPYC with
#: OpenBLAS 0.3.31 against this machine's build), relative to the diagonal. Eigenvectors move by about
#: eps / gap; eigenvalues closer than ``gft._EIG_TOL`` = 1e-8 (relative) are merged into one canonical
#: eigenspace; on the test fixtures the smallest gap between distinct eigenvalues is 0.04 (of eigenvalues
#: up to ~8, tests/test_float_paths.py), so that stays below 1e-13. 1e-9 leaves four orders of magnitude
#: above the worst measured difference and stays five orders below
#: the coarsest quantization step the tests use (2^-11 of the diagonal, ~4.9e-4): anything that is not
#: rounding -- one wrong coefficient, a wrong basis vector, a sign flip -- fails it.
FLOAT_PATH_RTOL = 1e-9


def bbox_diagonal(X) -> float:
    """Bounding-box diagonal of positions ``(..., 3)`` (1 for a single point)."""
    P = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] == 0:
        return 1.0
    d = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    return d if d > 0 else 1.0


def fragment_heads(data: bytes) -> list:
    """The ``bitstream.FragmentHead`` of every fragment of an ``.mmc`` file's bytes, in order."""
    from meshlab_motion.codec import bitstream, file_info

    return [bitstream.unpack_fragment_head(data[f["offset"]:], "f") for f in file_info(data)["fragments"]]


def assert_positions_close(actual, expected, *, rtol: float = FLOAT_PATH_RTOL, scale: float | None = None):
    """Assert two position arrays ``(F, N, 3)`` agree within ``rtol`` x the bounding-box diagonal of
    ``expected`` (or ``scale``): the tolerance for decodes along different floating-point paths
    (:data:`FLOAT_PATH_RTOL` says why). Shapes must match exactly."""
    a = np.asarray(actual, dtype=np.float64)
    b = np.asarray(expected, dtype=np.float64)
    assert a.shape == b.shape, f"shapes differ: {a.shape} vs {b.shape}"
    if a.size == 0:
        return
    assert np.isfinite(a).all() and np.isfinite(b).all(), "non-finite positions"
    tol = rtol * (bbox_diagonal(b) if scale is None else float(scale))
    worst = float(np.abs(a - b).max())
    assert worst <= tol, f"positions differ by up to {worst:.3g} (tolerance {tol:.3g} = {rtol:g} x scale)"
