"""The method end to end on synthetic animations (and a subset of horse-gallop when present)."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import Animation, gft, method, metrics
from meshlab_motion.errors import ParameterError, SequenceError


def waving_sheet(F=24, nx=24, ny=18) -> Animation:
    V, faces = grid(nx, ny, unit=True)
    t = np.linspace(0, 2 * np.pi, F)[:, None]
    X = np.repeat(V[None], F, axis=0)
    X[..., 2] = 0.2 * np.sin(3 * V[None, :, 0] + t) * V[None, :, 1]
    X[..., 0] += 0.05 * np.cos(t) * V[None, :, 1]
    return Animation(X, faces, [f"{k:03d}.obj" for k in range(F)])


def test_factor_zero_reproduces_the_input():
    anim = waving_sheet()
    res = method.run(anim, method.Params(clusters=3, segments=4, factor=0.0, max_segment_vertices=150))
    np.testing.assert_allclose(res.frames, anim.frames, atol=1e-12)
    assert res.report["kg_error"] < 1e-9
    assert res.report["zeroed"] == 0


@pytest.mark.parametrize("scope", method.TRUNCATION_SCOPES)
@pytest.mark.parametrize("mode", method.TRUNCATION_MODES)
def test_factor_zeroes_exactly_that_share(scope, mode):
    anim = waving_sheet()
    p = method.Params(clusters=2, segments=3, factor=80.0, truncation_scope=scope, truncation_mode=mode)
    res = method.run(anim, p)
    per = 3 if mode == "scalar" else 1
    n = anim.n_frames * anim.n_vertices * per
    assert res.report["coefficients"] == n
    if scope == "global":
        assert res.report["zeroed"] == int(np.floor(0.8 * n + 1e-9))
    else:
        sizes = [len(c) * anim.n_vertices * per for c in res.report["clusters"]]
        assert res.report["zeroed"] == sum(int(np.floor(0.8 * s + 1e-9)) for s in sizes)
    # the zeroed coefficients are really zero in the reconstruction's transform
    bases = method.bases_for(anim.faces, res.analysis)
    coeffs = method.transform(res.frames, res.analysis, bases)
    flat = np.concatenate([c.ravel() for cl in coeffs for c in cl])
    assert np.sum(np.abs(flat) < 1e-12) >= res.report["zeroed"] * (3 if mode == "vector" else 1)


def test_error_grows_with_factor_and_report_is_consistent():
    anim = waving_sheet()
    kg = []
    for f in (50.0, 90.0, 99.0):
        res = method.run(anim, method.Params(clusters=2, segments=4, factor=f))
        rep = res.report
        assert rep["kg_error"] == pytest.approx(metrics.kg_error(anim.frames, res.frames))
        assert len(rep["per_frame_kg"]) == anim.n_frames
        assert sum(sum(s) for s in rep["segments"]) == anim.n_vertices * len(rep["clusters"])
        assert sorted(f for c in rep["clusters"] for f in c) == list(range(anim.n_frames))
        kg.append(rep["kg_error"])
    assert kg[0] < kg[1] < kg[2]


def test_same_seed_same_analysis_and_decoder_rebuilds_the_bases():
    anim = waving_sheet()
    p = method.Params(clusters=3, segments=5, contiguous=False, random_state=4)
    a1, a2 = method.analyse(anim, p), method.analyse(anim, p)
    np.testing.assert_array_equal(a1.frame_labels, a2.frame_labels)
    for x, y in zip(a1.segment_labels, a2.segment_labels, strict=True):
        np.testing.assert_array_equal(x, y)
    # decoder side: only faces + labels
    enc = method.bases_for(anim.faces, a1)
    dec = method.bases_for(anim.faces.copy(), [lab.copy() for lab in a1.segment_labels])
    for ce, cd in zip(enc, dec, strict=True):
        for be, bd in zip(ce, cd, strict=True):
            np.testing.assert_array_equal(be.U, bd.U)
            np.testing.assert_array_equal(be.vertices, bd.vertices)


def test_identical_segments_are_decomposed_once():
    anim = waving_sheet()
    a = method.analyse(anim, method.Params(clusters=3, segments=1, max_segment_vertices=500))
    cache: dict = {}
    bases = method.bases_for(anim.faces, a, cache=cache)
    assert len(cache) == 1 and bases[0][0] is bases[2][0]


def test_segment_cap_is_respected():
    anim = waving_sheet()
    a = method.analyse(anim, method.Params(clusters=2, segments=2, max_segment_vertices=60))
    assert max(max(s) for s in a.segment_sizes()) <= 60


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alpha": 1.5}, "alpha"),
        ({"alpha": -0.1}, "alpha"),
        ({"factor": 99.5}, "factor"),
        ({"factor": -1.0}, "factor"),
        ({"clusters": 0}, "clusters"),
        ({"segments": 0}, "segments"),
        ({"clusters": 2.5}, "integer"),
        ({"scaling": "cube"}, "scaling"),
        ({"truncation_scope": "frame"}, "truncation_scope"),
        ({"max_segment_vertices": 10**6}, "max_segment_vertices"),
        ({"alpha": "0.5"}, "alpha must be a number"),
        ({"factor": None}, "factor must be a number"),
        ({"contiguous": "yes"}, "contiguous"),
    ],
)
def test_bad_params_raise(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        method.Params(**kwargs)


def test_params_that_do_not_fit_the_data_raise():
    anim = waving_sheet(F=5, nx=4, ny=4)
    with pytest.raises(ParameterError, match="larger than the number of frames"):
        method.run(anim, method.Params(clusters=6, segments=2))
    with pytest.raises(ParameterError, match="larger than the number of vertices"):
        method.run(anim, method.Params(clusters=1, segments=17))


def test_two_frames_run_and_one_frame_is_refused():
    anim = waving_sheet(F=2)
    res = method.run(anim, method.Params(clusters=2, segments=3, factor=50.0))
    assert np.isfinite(res.frames).all()
    one = Animation(anim.frames[:1], anim.faces, anim.names[:1])
    with pytest.raises(SequenceError, match=r"^the sequence \(.*\) needs at least 2 frames .*, got 1$"):
        method.run(one, method.Params(clusters=1, segments=1))


def test_gft_bases_of_each_cluster_cover_all_vertices():
    anim = waving_sheet()
    res = method.run(anim, method.Params(clusters=2, segments=4))
    for bases in method.bases_for(anim.faces, res.analysis):
        verts = np.concatenate([b.vertices for b in bases])
        assert np.array_equal(np.sort(verts), np.arange(anim.n_vertices))
        assert all(isinstance(b, gft.SegmentBasis) for b in bases)


@pytest.mark.realdata
def test_horse_subset(horse_dir):
    from meshlab_motion import exchange

    anim = exchange.load_sequence(horse_dir, frames="0:48:4")
    res = method.run(anim, method.Params(clusters=2, segments=8, factor=90.0))
    assert 0.1 < res.report["kg_error"] < 10.0
    exact = method.run(anim, method.Params(clusters=2, segments=8, factor=0.0))
    assert exact.report["kg_error"] < 1e-9


def test_truncation_ties_are_taken_in_index_order():
    blocks = [np.array([[[1.0, 2.0, 1.0], [1.0, 5.0, 3.0]]])]  # magnitudes 1,2,1,1,5,3
    (out,), k = method.truncate([blocks], 50.0)
    assert k == 3
    np.testing.assert_array_equal(out[0], [[[0.0, 2.0, 0.0], [0.0, 5.0, 3.0]]])
    (out,), _ = method.truncate([blocks], 30.0)  # k = 1: only the first of the tied 1s
    np.testing.assert_array_equal(out[0], [[[0.0, 2.0, 1.0], [1.0, 5.0, 3.0]]])


def test_readme_method_python_example_runs(monkeypatch, capsys):
    """The Python snippet of docs/method.md runs as written (on the bundled sample)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / "samples" / "creature").is_dir():
        pytest.skip("bundled sample samples/creature is missing")
    text = (root / "docs" / "method.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "no python example in docs/method.md"
    monkeypatch.chdir(root)
    for code in blocks:
        exec(compile(code, "method.md", "exec"), {})
    out = capsys.readouterr().out.split()
    assert 0.1 < float(out[0]) < 20


def test_static_animation_is_finite_and_exact_at_factor_zero():
    anim = waving_sheet(F=6)
    still = Animation(np.repeat(anim.frames[:1], 6, axis=0), anim.faces, anim.names)
    res = method.run(still, method.Params(clusters=3, segments=4, factor=0.0))
    assert (res.analysis.kappa == 0).all() and (res.analysis.tau == 0).all()
    assert res.report["kg_error"] < 1e-9
    res = method.run(still, method.Params(clusters=3, segments=4, factor=95.0))
    assert np.isfinite(res.frames).all() and np.isfinite(res.report["kg_error"])


def test_shared_segments_reuse_one_segmentation_and_its_bases():
    anim = waving_sheet()
    p = method.Params(clusters=3, segments=4, shared_segments=True)
    a = method.analyse(anim, p)
    assert a.n_clusters == 3
    for lab in a.segment_labels[1:]:
        np.testing.assert_array_equal(lab, a.segment_labels[0])
    cache: dict = {}
    bases = method.bases_for(anim.faces, a, cache=cache)
    assert len(cache) == len(bases[0])
    assert all(x is y for x, y in zip(bases[0], bases[2], strict=True))
    res = method.run(anim, method.Params(clusters=3, segments=4, shared_segments=True, factor=0.0))
    assert res.report["kg_error"] < 1e-9
