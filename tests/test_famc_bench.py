"""benchmarks/famc.py (the FAMC wrapper) and rd.py's FAMC column: partition, formats, skip, ratios.

The end-to-end test runs only where the openFAMC binaries are built (``$MESHLAB_MOTION_FAMC``).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(stem):
    sys.path.insert(0, str(ROOT / "benchmarks"))  # famc.py and rd.py import their neighbours
    name = f"benchmarks_{stem}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{stem}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


famc = _load("famc")


def two_part_motion(n=60, n_frames=9, seed=3):
    """Points in two halves, one rotating about z, the other translating and shearing: (F, n, 3)."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n, 3))
    half = np.arange(n) % 2  # interleaved, so the labels cannot come from the vertex order
    frames = np.empty((n_frames, n, 3))
    for f in range(n_frames):
        a = 0.3 * f
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        shear = np.array([[1, 0.1 * f, 0], [0, 1, 0], [0, 0, 1 + 0.05 * f]])
        frames[f] = np.where(half[:, None] == 0, rest @ rot.T, rest @ shear.T + [0.5 * f, 0, -0.2 * f])
    return frames, half


def test_motion_partition_recovers_affine_parts():
    frames, half = two_part_motion()
    labels = famc.motion_partition(frames, k=2, seed=1)
    assert labels.shape == half.shape and set(labels) == {0, 1}
    # the same split up to the names of the two clusters
    assert np.array_equal(labels, half) or np.array_equal(labels, 1 - half)


def test_motion_partition_uses_every_label():
    frames, _ = two_part_motion(n=30)
    labels = famc.motion_partition(frames, k=7)
    assert np.array_equal(np.unique(labels), np.arange(7))
    compact = famc._compact_labels(np.array([0, 0, 0, 1, 1]), 3, np.array([0.0, 5.0, 1.0, 0.0, 0.0]))
    assert np.array_equal(compact, [0, 2, 0, 1, 1])  # the costliest vertex of a cluster that can spare it


def test_vrml_round_trip(tmp_path):
    frames, _ = two_part_motion(n=20, n_frames=5)
    faces = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    path = tmp_path / "seq.wrl"
    famc.write_vrml(path, frames[0], faces, frames[1:])
    text = path.read_text()
    assert text.startswith("#VRML V2.0 utf8") and "CoordinateInterpolator" in text
    back = famc.read_vrml_interpolator(path, frames.shape[1])
    np.testing.assert_allclose(back, frames[1:], rtol=1e-8, atol=1e-12)
    with pytest.raises(RuntimeError, match="not whole frames"):
        famc.read_vrml_interpolator(path, frames.shape[1] + 1)
    famc.write_vrml(tmp_path / "static.wrl", frames[0], faces, np.empty((0, 20, 3)))
    with pytest.raises(RuntimeError, match="no CoordinateInterpolator"):
        famc.read_vrml_interpolator(tmp_path / "static.wrl", 20)


def test_binaries_missing_say_why(tmp_path, monkeypatch):
    monkeypatch.delenv(famc.ENV, raising=False)
    with pytest.raises(famc.FamcUnavailable, match=famc.ENV):
        famc.famc_binaries()
    (tmp_path / "FAMCEncoder").write_text("")
    with pytest.raises(famc.FamcUnavailable, match="FAMCDecoder, test_o3dgc"):
        famc.famc_binaries(tmp_path)
    rd = _load("rd")
    assert "FAMCEncoder" in rd.famc_binaries_or_reason(tmp_path)  # not executable: a reason, no raise


def _pt(codec, bpvf, kg):
    return {"codec": codec, "bpvf": bpvf, "kg": kg}


def test_rd_famc_ratio_judged_at_its_levels_only():
    rd = _load("rd")
    pts = [_pt("draco", b, 10.0 / b) for b in (5.0, 200.0)]
    pts += [_pt("pca", b, 1.0 / b) for b in (0.5, 20.0)]
    pts += [_pt("ours", b, 0.4 / b) for b in (0.2, 8.0)]
    no_famc = rd.comparison_table(rd.compare(pts))
    assert "FAMC" not in no_famc
    pts += [_pt("famc", b, 0.5 / b) for b in (0.25, 10.0)]
    rows = {r["kg"]: r for r in rd.compare(pts)}
    assert rows[0.2]["famc"] == pytest.approx(2.5)
    assert rows[0.2]["ours/famc"] == pytest.approx(0.8) and rows[0.2]["ours/famc pass"] is False
    assert rows[0.5]["ours/famc pass"] is False
    assert rows[0.1]["ours/famc"] == pytest.approx(0.8) and rows[0.1]["ours/famc pass"] is None
    table = rd.comparison_table(rd.compare(pts))
    assert "FAMC bpvf" in table and "ours/famc (≤ 0.667)" in table
    assert "| 0.1 |" in table and "0.800 FAIL" in table
    line_01 = next(line for line in table.splitlines() if line.startswith("| 0.1 |"))
    assert "| 0.800 |" in line_01 and "0.800 FAIL" not in line_01  # shown, without a verdict


def test_ratio_rows_of_famc_report():
    pts = [_pt("ours", b, 0.4 / b) for b in (0.2, 8.0)] + [_pt("famc", b, 0.9 / b) for b in (0.5, 20.0)]
    rows = {r["kg"]: r for r in famc.ratio_rows(pts)}
    assert rows[0.2]["ours/famc"] == pytest.approx(0.4 / 0.9) and rows[0.2]["pass"] is True
    assert rows[0.1]["ours/famc"] == pytest.approx(0.4 / 0.9) and rows[0.1]["pass"] is None  # no goal


@pytest.mark.skipif(not os.environ.get(famc.ENV), reason=f"{famc.ENV} not set (FAMC not built)")
def test_famc_round_trip_on_a_small_grid(tmp_path):
    bins = famc.famc_binaries()
    n, n_frames = 12, 8
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    t = np.linspace(0, 1, n_frames)[:, None]
    frames = np.stack([np.broadcast_to(u.ravel(), (n_frames, n * n)) + 0.2 * t,
                       v.ravel() + 0.1 * np.sin(2 * np.pi * (u.ravel() + t)),
                       0.3 * np.sin(np.pi * u.ravel()) * np.cos(2 * np.pi * t)], axis=-1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    faces = np.r_[np.c_[a, a + n, a + 1], np.c_[a + 1, a + n, a + n + 1]]
    part = famc.motion_partition(frames, k=4)
    coarse = famc.famc_run(bins, frames, faces, part, transform=1, q_coord=3, q_at=12, first_bits=10,
                           ratio_weights=1.0, work=tmp_path / "coarse")
    fine = famc.famc_run(bins, frames, faces, part, transform=1, q_coord=8, q_at=12, first_bits=14,
                         ratio_weights=1.0, work=tmp_path / "fine")
    bl = _load("baselines")
    assert coarse.decoded.shape == fine.decoded.shape == frames.shape
    assert coarse.n_bytes < fine.n_bytes
    assert bl.kg_independent(frames, fine.decoded) < bl.kg_independent(frames, coarse.decoded) < 5.0
