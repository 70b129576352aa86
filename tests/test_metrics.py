"""KG error and friends on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_motion import metrics
from meshlab_motion.errors import ParameterError


def hand_case():
    # One frame, three vertices at (0,0,0), (3,0,0), (0,3,0): centroid (1,1,0).
    A = np.array([[[0.0, 0, 0], [3, 0, 0], [0, 3, 0]]])
    B = A.copy()
    B[0, 1, 0] += 0.3  # one vertex off by 0.3 along x
    B[0, 2, 2] -= 0.4  # another off by 0.4 along z
    return A, B


def test_kg_error_matches_the_formula_by_hand():
    A, B = hand_case()
    # ||A - B|| = sqrt(0.09 + 0.16) = 0.5; ||A - E(A)||^2 = (1+1) + (4+1) + (1+4) = 12
    assert metrics.kg_error(A, B) == pytest.approx(100 * 0.5 / np.sqrt(12), rel=1e-12)
    np.testing.assert_allclose(metrics.vertex_error(A, B), [[0.0, 0.3, 0.4]], atol=1e-15)
    assert metrics.rmse(A, B) == pytest.approx(np.sqrt((0.09 + 0.16) / 3))
    assert metrics.max_error(A, B) == pytest.approx(0.4 / np.sqrt(18))


def test_per_frame_kg_and_report():
    A, B = hand_case()
    A2 = np.concatenate([A, 2 * A])
    B2 = np.concatenate([B, 2 * A])
    per = metrics.per_frame_kg(A2, B2)
    np.testing.assert_allclose(per, [100 * 0.5 / np.sqrt(12), 0.0])
    rep = metrics.error_report(A2, B2, with_vertex_error=True)
    # overall KG uses both frames: denominator 12 + 48
    assert rep["kg_error"] == pytest.approx(100 * 0.5 / np.sqrt(60))
    assert rep["per_frame_kg"] == pytest.approx(per.tolist())
    assert rep["vertex_error"].shape == (2, 3)
    assert rep["bbox_diagonal"] == pytest.approx(np.sqrt(36 + 36))


def test_identical_is_zero_and_translation_invariant_denominator():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((4, 10, 3))
    assert metrics.kg_error(A, A) == 0.0
    shift = A + np.array([5.0, -2, 7])[None, None, :]
    D = 0.01 * rng.standard_normal(A.shape)
    assert metrics.kg_error(shift, shift + D) == pytest.approx(metrics.kg_error(A, A + D), rel=1e-9)


def test_degenerate_reference_and_shape_errors():
    A = np.ones((2, 1, 3))
    assert metrics.kg_error(A, A) == 0.0
    assert metrics.kg_error(A, A + 1) == np.inf
    with pytest.raises(ParameterError, match="shapes"):
        metrics.kg_error(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))
    with pytest.raises(ParameterError, match=r"\(F, N, 3\)"):
        metrics.rmse(np.zeros((2, 3)), np.zeros((2, 3)))
