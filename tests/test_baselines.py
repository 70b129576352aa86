"""Fast tests of the benchmark's baseline codecs (Draco per frame, PCA) on a small synthetic animation."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("DracoPy")

ROOT = Path(__file__).resolve().parents[1]


def _load_baselines():
    name = "benchmarks_baselines"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / "baselines.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


bl = _load_baselines()


def grid_animation(n=14, n_frames=12, seed=0):
    """A bending, waving grid: ``frames (F, n*n, 3)``, ``faces (2(n-1)^2, 3)``; vertices shuffled."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    u, v = u.ravel(), v.ravel()
    t = np.linspace(0, 1, n_frames)[:, None]
    x = np.broadcast_to(u, (n_frames, u.size))
    y = v + 0.1 * np.sin(2 * np.pi * (u + t))
    z = 0.3 * np.sin(np.pi * u) * np.cos(2 * np.pi * t) + 0.05 * np.cos(3 * np.pi * v + t)
    frames = np.stack([x + 0.2 * t, y, z], axis=-1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    faces = np.concatenate([np.stack([a, a + n, a + 1], 1), np.stack([a + 1, a + n, a + n + 1], 1)])
    perm = np.random.default_rng(seed).permutation(n * n)  # file order unlike any traversal
    inv = np.argsort(perm)
    return frames[:, perm], inv[faces]


@pytest.fixture(scope="module")
def anim():
    return grid_animation()


def test_kg_independent_matches_definition():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 20, 3)) + np.array([5.0, -2.0, 1.0])
    b = a + 0.01 * rng.normal(size=a.shape)
    centered = a - a.mean(axis=1, keepdims=True)
    expected = 100 * np.sqrt(((a - b) ** 2).sum() / (centered**2).sum())
    assert bl.kg_independent(a, b) == pytest.approx(expected, rel=1e-12)
    assert bl.kg_independent(a, a) == 0.0
    # translation of a whole frame is an error; a per-frame mean is not part of the denominator
    assert bl.kg_independent(a, a + 1.0) > 100.0
    with pytest.raises(ValueError, match="shapes differ"):
        bl.kg_independent(a, b[:, :10])


def test_kg_independent_agrees_with_package_metric(anim):
    metrics = pytest.importorskip("meshlab_motion.metrics")
    frames, _ = anim
    noisy = frames + 1e-3 * np.random.default_rng(2).normal(size=frames.shape)
    assert bl.kg_independent(frames, noisy) == pytest.approx(metrics.kg_error(frames, noisy), rel=1e-9)


def test_match_rows_recovers_permutation_and_rejects_mismatch():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 50, size=(40, 3)).astype(float)
    p = rng.permutation(40)
    assert np.array_equal(a[bl.match_rows(a, a[p])], a[p])
    b = a[p].copy()
    b[5, 1] += 0.5
    with pytest.raises(ValueError, match="rows differ"):
        bl.match_rows(a, b)


def test_draco_counts_real_bytes_and_error_falls_with_bits(anim):
    import DracoPy

    frames, faces = anim
    runs = [bl.draco_run(frames, faces, q) for q in (8, 11, 14)]
    for r in runs:
        assert r.frame_bytes.shape == (frames.shape[0],)
        assert r.decoded.shape == frames.shape
    # the counted bytes are those of a normal encode of each frame
    one = DracoPy.encode(frames[3], faces.astype(np.uint32), quantization_bits=11, compression_level=10)
    assert runs[1].frame_bytes[3] == len(one)
    errors = [bl.kg_independent(frames, r.decoded) for r in runs]
    sizes = [r.n_bytes for r in runs]
    assert errors[0] > errors[1] > errors[2] > 0
    assert sizes[0] < sizes[1] < sizes[2]
    # 14-bit quantization of the per-frame box: error at most half a step per axis
    extent = np.ptp(frames, axis=1).max(axis=1)
    assert (np.abs(runs[2].decoded - frames).max(axis=(1, 2)) <= 0.5 * extent / (2**14 - 1) * 1.01).all()


def test_draco_orders_quantize_identically(anim):
    frames, faces = anim
    for q in (8, 12):
        check = bl.draco_order_check(frames[0], faces, q)
        assert check["exact_match"] and check["same_faces"]
        assert check["max_abs_diff"] == 0.0 and check["max_nn_distance"] == 0.0
        assert check["bytes_normal"] < check["bytes_preserve_order"]


def test_neighbour_prediction_round_trips():
    frames, faces = grid_animation(n=9, n_frames=2)
    nb = bl._earlier_neighbours(faces, frames.shape[1])
    q = np.random.default_rng(4).integers(-300, 300, size=(frames.shape[1], 5))
    r = bl._predict_residuals(q, nb)
    assert np.array_equal(bl._rebuild_from_residuals(r, nb), q)


def _pca_error(frames, enc):
    dec, _ = bl.pca_decode(enc.data)
    out = np.empty_like(dec)
    out[:, enc.order] = dec
    return bl.kg_independent(frames, out)


def test_pca_round_trip_from_bytes(anim):
    frames, faces = anim
    enc = bl.pca_encode(frames, faces, k=frames.shape[0], bits=16, weight_bits=16)
    assert len(enc.data) == sum(enc.sections.values())
    dec, dec_faces = bl.pca_decode(enc.data)
    assert dec.shape == frames.shape and dec_faces.shape == faces.shape
    assert np.array_equal(np.sort(enc.order), np.arange(frames.shape[1]))
    # lossless limit: every component, fine steps
    assert _pca_error(frames, enc) < 0.01
    # decoded triangles are the input triangles in the decoded vertex order
    assert bl._same_triangles(enc.order[dec_faces], faces)


def test_pca_error_falls_as_quality_rises(anim):
    frames, faces = anim
    by_k = [bl.pca_encode(frames, faces, k=k, bits=12, weight_bits=12) for k in (1, 3, 6)]
    errors = [_pca_error(frames, e) for e in by_k]
    sizes = [len(e.data) for e in by_k]
    assert errors[0] > errors[1] > errors[2]
    assert sizes[0] < sizes[1] < sizes[2]
    by_bits = [bl.pca_encode(frames, faces, k=6, bits=b, weight_bits=12) for b in (7, 10, 13)]
    errors = [_pca_error(frames, e) for e in by_bits]
    assert errors[0] > errors[1] > errors[2]
    assert len(by_bits[0].data) < len(by_bits[2].data)


def test_pca_rejects_bad_files(anim):
    frames, faces = anim
    data = bl.pca_encode(frames, faces, k=2, bits=10, weight_bits=10).data
    with pytest.raises(ValueError, match="magic"):
        bl.pca_decode(b"XXXX" + data[4:])
    with pytest.raises(ValueError, match="sections say"):
        bl.pca_decode(data[:-3])
    with pytest.raises(ValueError, match="too short"):
        bl.pca_decode(data[:10])


def _load_rd():
    name = "benchmarks_rd"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / "rd.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _pt(codec, bpvf, kg):
    return {"codec": codec, "bpvf": bpvf, "kg": kg}


def test_pareto_front_keeps_only_undominated_points():
    rd = _load_rd()
    pts = [_pt("x", 1.0, 1.0), _pt("x", 2.0, 0.5), _pt("x", 1.5, 2.0), _pt("x", 3.0, 0.5),
           _pt("x", 0.5, 3.0), _pt("x", 4.0, 0.1)]
    front = rd.pareto_front(pts)
    assert [(p["bpvf"], p["kg"]) for p in front] == [(0.5, 3.0), (1.0, 1.0), (2.0, 0.5), (4.0, 0.1)]


def test_bpvf_at_kg_interpolates_in_log_log():
    rd = _load_rd()
    # a power law kg = 2 * bpvf**-1.5 is a straight line in log-log: interpolation is exact
    front = [_pt("x", b, 2.0 * b**-1.5) for b in (0.5, 1.0, 4.0, 10.0)]
    for kg in (0.1, 0.3, 1.0, 2.0):
        assert rd.bpvf_at_kg(front, kg) == pytest.approx((kg / 2.0) ** (-1 / 1.5), rel=1e-12)
    assert rd.bpvf_at_kg(front, 10.0) is None  # coarser than the sweep
    assert rd.bpvf_at_kg(front, 1e-3) is None  # finer than the sweep
    assert rd.bpvf_at_kg([], 0.1) is None


def test_compare_ratios_and_pass_fail():
    rd = _load_rd()
    pts = [_pt("draco", b, 10.0 / b) for b in (5.0, 200.0)]
    pts += [_pt("pca", b, 1.0 / b) for b in (0.5, 20.0)]
    pts += [_pt("ours", b, 0.4 / b) for b in (0.2, 8.0)]
    rows = {r["kg"]: r for r in rd.compare(pts)}
    r = rows[0.2]
    assert r["draco"] == pytest.approx(50.0) and r["pca"] == pytest.approx(5.0)
    assert r["ours"] == pytest.approx(2.0)
    assert r["ours/draco"] == pytest.approx(0.04) and r["ours/draco pass"] is True
    assert r["ours/pca"] == pytest.approx(0.4) and r["ours/pca pass"] is True
    target = rd.absolute_target("horse", pts)  # KG <= 0.2 at <= 1.5 bpvf: ours needs 2.0
    assert target["pass"] is False and target["ours_bpvf_at_kg_max"] == pytest.approx(2.0)
