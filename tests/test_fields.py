"""Colour maps, field scales and per-vertex fields (analytic fixtures and invariants)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from meshlab_motion import Animation, ParameterError
from meshlab_motion.fields import FIELD_NAMES, field_scale, vertex_fields
from meshlab_motion.vis import colormap


@pytest.fixture
def sample_dir() -> Path:
    path = Path(__file__).resolve().parents[1] / "samples" / "creature"
    if not path.is_dir():
        pytest.skip(f"bundled sample not present at {path}")
    return path


def test_turbo_matches_matplotlib_turbo():
    matplotlib = pytest.importorskip("matplotlib")
    t = np.linspace(0, 1, 256)
    ref = matplotlib.colormaps["turbo"](t)[:, :3]
    assert np.abs(colormap.turbo(t) - ref).max() < 0.03  # 33 samples of a 256-entry table


def test_coolwarm_matches_matplotlib_coolwarm():
    matplotlib = pytest.importorskip("matplotlib")
    t = np.linspace(0, 1, 257)
    ref = matplotlib.colormaps["coolwarm"](t)[:, :3]
    assert np.abs(colormap.coolwarm(t) - ref).max() < 0.02


def test_turbo_ends_and_clipping():
    lo, hi = colormap.turbo(np.array([-5.0, 0.0])), colormap.turbo(np.array([1.0, 7.0]))
    np.testing.assert_array_equal(lo[0], lo[1])
    np.testing.assert_array_equal(hi[0], hi[1])
    assert hi[0, 0] > 0.4 and hi[0, 0] > 5 * hi[0, 1] and hi[0, 0] > 5 * hi[0, 2]  # hot end: dark red
    assert lo[0, 2] > lo[0, 0]  # cold end: dark blue-violet
    out = colormap.apply(np.zeros((4, 5)), 0, 1)
    assert out.shape == (4, 5, 3) and out.min() >= 0 and out.max() <= 1


def test_categorical_neighbours_differ_and_cycle():
    c = colormap.categorical(np.arange(40))
    assert np.all(np.abs(np.diff(c[:20], axis=0)).sum(axis=1) > 0.2)
    np.testing.assert_array_equal(c[:20], c[20:])


def test_apply_rejects_unknown_kind():
    with pytest.raises(ParameterError, match="kind"):
        colormap.apply(np.zeros(3), 0, 1, "rainbow")


def test_field_scale_kinds():
    rng = np.random.default_rng(0)
    err = rng.random((10, 100)) * 2.0
    sc = field_scale("error", err)
    assert sc.kind == "sequential" and sc.lo == 0.0
    assert sc.hi == pytest.approx(np.percentile(err, 99.5))
    tau = rng.normal(size=(10, 100)) + 0.3
    st = field_scale("torsion", tau)
    assert st.kind == "diverging" and st.lo == -st.hi
    assert st.hi == pytest.approx(np.percentile(np.abs(tau), 99.5))
    seg = rng.integers(2, 9, size=(10, 100)).astype(float)
    ss = field_scale("segment", seg)
    assert (ss.kind, ss.lo, ss.hi) == ("categorical", 2.0, 8.0)
    const = field_scale("curvature", np.full((3, 4), 5.0))
    assert const.hi > const.lo
    with pytest.raises(ParameterError, match="percentile"):
        field_scale("error", err, percentile=20)


def test_scale_is_fixed_over_the_sequence():
    """One frame's colours do not depend on the other frames' values beyond the fixed range."""
    err = np.linspace(0, 1, 60).reshape(6, 10)
    sc = field_scale("error", err)
    np.testing.assert_array_equal(sc.colors(err[2]), sc.colors(err)[2])
    assert sc.colors(np.array([sc.hi * 10]))[0].tolist() == sc.colors(np.array([sc.hi]))[0].tolist()


def _toy():
    rng = np.random.default_rng(1)
    F, N = 5, 6
    A = rng.random((F, N, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]])
    anim = Animation(A, faces, [f"{i}.obj" for i in range(F)])
    B = A + rng.normal(scale=0.01, size=A.shape)
    analysis = SimpleNamespace(
        frame_labels=np.array([0, 0, 1, 1, 1]),
        segment_labels=[np.array([0, 0, 0, 1, 1, 1]), np.array([0, 1, 1, 2, 2, 2])],
        kappa=rng.random((F, N)),
        tau=rng.normal(size=(F, N)),
    )
    return anim, analysis, B


def test_vertex_fields_values():
    anim, analysis, B = _toy()
    f = vertex_fields(anim, analysis, B)
    assert tuple(f) == FIELD_NAMES
    for v in f.values():
        assert v.shape == (5, 6) and v.dtype == np.float64
    np.testing.assert_allclose(f["error"], np.sqrt(((anim.frames - B) ** 2).sum(-1)))
    np.testing.assert_array_equal(f["segment"][1], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(f["segment"][3], [0, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(f["cluster"][:, 0], [0, 0, 1, 1, 1])
    assert (f["cluster"] == f["cluster"][:, :1]).all()
    np.testing.assert_array_equal(f["torsion"], analysis.tau)


def test_vertex_fields_rejects_mismatches():
    anim, analysis, B = _toy()
    with pytest.raises(ParameterError, match="reconstruction has shape"):
        vertex_fields(anim, analysis, B[:3])
    bad = SimpleNamespace(**{**vars(analysis), "frame_labels": np.array([0, 0, 1, 2, 1])})
    with pytest.raises(ParameterError, match="segmentations"):
        vertex_fields(anim, bad, B)
    bad = SimpleNamespace(**{**vars(analysis), "kappa": analysis.kappa[:, :3]})
    with pytest.raises(ParameterError, match="kappa"):
        vertex_fields(anim, bad, B)


def test_inspect_sequence_pipeline_and_folder_agree(tmp_path, sample_dir):
    """A reconstruction written as OBJ frames (input order) gives the same fields as the pipeline's."""
    from meshlab_motion import exchange, metrics
    from meshlab_motion.pipeline import inspect as inspect_sequence
    from meshlab_motion.sequence import restore_input_order

    ins = inspect_sequence(sample_dir, frames=8)
    np.testing.assert_allclose(ins.fields["error"], metrics.vertex_error(ins.anim.frames, ins.reconstructed))
    assert ins.kg_error == pytest.approx(metrics.kg_error(ins.anim.frames, ins.reconstructed))
    cl = ins.anim.cleaning
    exchange.write_obj_sequence(
        tmp_path / "rec", restore_input_order(ins.reconstructed, cl), cl.original_faces, ins.anim.names
    )
    again = inspect_sequence(sample_dir, tmp_path / "rec", frames=8)
    np.testing.assert_allclose(again.reconstructed, ins.reconstructed, atol=1e-6)
    np.testing.assert_array_equal(again.fields["segment"], ins.fields["segment"])
    exchange.write_obj_sequence(
        tmp_path / "short",
        restore_input_order(ins.reconstructed[:4], cl),
        cl.original_faces,
        ins.anim.names[:4],
    )
    with pytest.raises(ParameterError, match="4 frames, the input has 8"):
        inspect_sequence(sample_dir, tmp_path / "short", frames=8)


def test_inspect_sequence_reads_an_mmc_file(tmp_path, sample_dir):
    import subprocess
    import sys

    mmc = tmp_path / "a.mmc"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "meshlab_motion",
            "compress",
            str(sample_dir),
            "--frames",
            "8",
            "-o",
            str(mmc),
            "-q",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    from meshlab_motion.codec import decode_bytes
    from meshlab_motion.pipeline import inspect as inspect_sequence

    dec = decode_bytes(mmc.read_bytes())
    ins = inspect_sequence(sample_dir, mmc, frames=8)
    np.testing.assert_array_equal(ins.reconstructed, dec.animation.frames)
    np.testing.assert_array_equal(ins.analysis.frame_labels, dec.analysis.frame_labels)
    labels = np.asarray(dec.analysis.frame_labels)
    np.testing.assert_array_equal(ins.fields["cluster"][:, 0], labels)
    part = inspect_sequence(sample_dir, mmc, frames="2:6")
    np.testing.assert_array_equal(part.reconstructed, dec.animation.frames[2:6])
    np.testing.assert_array_equal(part.fields["segment"], ins.fields["segment"][2:6])
    with pytest.raises(ParameterError, match="8 frames, the input has 50"):
        inspect_sequence(sample_dir, mmc)
