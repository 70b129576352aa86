"""Plots: cluster spans, the per-frame KG plot and RD curves write real PNGs; compress --report adds one."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import ParameterError
from meshlab_motion.vis.plots import cluster_spans, per_frame_kg_plot, rd_curve_plot

ROOT = Path(__file__).resolve().parents[1]


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_cluster_spans():
    assert cluster_spans(np.array([0, 0, 1, 1, 1, 0, 2])) == [(0, 2, 0), (2, 5, 1), (5, 6, 0), (6, 7, 2)]
    assert cluster_spans(np.array([3])) == [(0, 1, 3)]
    with pytest.raises(ParameterError):
        cluster_spans(np.array([]))


def test_per_frame_kg_plot_png(tmp_path):
    kg = 1 + 0.1 * np.sin(np.arange(30) / 3)
    labels = np.repeat([0, 1, 2], 10)
    p = per_frame_kg_plot(kg, labels, tmp_path / "sub" / "kg.png", title="t")
    assert png_size(p) == (800, 320)
    import imageio.v2 as imageio

    img = imageio.imread(p)[..., :3].astype(int)
    # shaded cluster spans: the plot area holds several distinct light background tints
    row = img[160, 100:700]
    assert len({tuple(c) for c in row[::10]}) >= 3
    with pytest.raises(ParameterError, match="must be"):
        per_frame_kg_plot(kg, labels[:5], tmp_path / "x.png")


def test_rd_curve_plot_png(tmp_path):
    p = rd_curve_plot({"ours": ([1, 2, 4], [3.0, 1.5, 0.7]), "draco": ([3, 6], [1.0, 0.2])},
                      tmp_path / "rd.png", log_distortion=True)
    assert png_size(p) == (600, 400)
    with pytest.raises(ParameterError, match="no rate"):
        rd_curve_plot({}, tmp_path / "x.png")
    with pytest.raises(ParameterError, match="curve 'a'"):
        rd_curve_plot({"a": ([1, 2], [1.0])}, tmp_path / "x.png")


def test_compress_report_writes_the_per_frame_plot(tmp_path):
    sample = ROOT / "samples" / "creature"
    if not sample.is_dir():
        pytest.skip("bundled sample not present")
    report = tmp_path / "r.json"
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "compress", str(sample), "--frames", "8",
                        "--report", str(report)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert report.exists()
    assert png_size(tmp_path / "r.json.per_frame_kg.png") == (800, 320)


def test_pareto_front_and_curves_from_points(tmp_path):
    from meshlab_motion.vis.plots import curves_from_points, pareto_front

    r, d = pareto_front(np.array([3.0, 1.0, 2.0, 2.5, 4.0]), np.array([0.5, 2.0, 1.0, 1.5, 0.5]))
    assert r.tolist() == [1.0, 2.0, 3.0] and d.tolist() == [2.0, 1.0, 0.5]
    pts = [{"codec": "a", "bpvf": 1, "kg": 2.0}, {"codec": "b", "bpvf": 2, "kg": 1.0},
           {"codec": "a", "bpvf": 3, "kg": 0.5}]
    curves = curves_from_points(pts)
    assert set(curves) == {"a", "b"} and curves["a"][0].tolist() == [1.0, 3.0]
    assert png_size(rd_curve_plot(curves, tmp_path / "rd.png", pareto=True)) == (600, 400)
    with pytest.raises(ParameterError, match="lacks"):
        curves_from_points([{"codec": "a", "kg": 1.0}])
