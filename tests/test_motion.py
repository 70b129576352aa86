"""Curvature and torsion of vertex trajectories: analytic fixtures and degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_motion import motion
from meshlab_motion.errors import SequenceError


def helix(a: float, b: float, n_frames: int, step: float) -> np.ndarray:
    t = np.arange(n_frames) * step
    return np.stack([a * np.cos(t), a * np.sin(t), b * t], axis=1)[:, None, :]  # (F, 1, 3)


@pytest.mark.parametrize(("a", "b", "step"), [(2.0, 0.5, 0.05), (1.0, 1.0, 0.1), (0.3, 2.0, 0.02)])
def test_helix_curvature_and_torsion(a, b, step):
    X = helix(a, b, 200, step)
    kappa, tau = motion.motion_strength(X)
    inner = slice(6, -6)
    # Truncation error of the repeated central differences is O(step^2) relative.
    rtol = 5 * step**2 + 1e-9
    np.testing.assert_allclose(kappa[inner, 0], a / (a * a + b * b), rtol=rtol)
    np.testing.assert_allclose(tau[inner, 0], b / (a * a + b * b), rtol=rtol)
    assert np.isfinite(kappa).all() and np.isfinite(tau).all()


def test_helix_reversed_handedness_negates_torsion():
    X = helix(1.0, 0.5, 100, 0.05)
    X[..., 2] *= -1
    _, tau = motion.motion_strength(X)
    np.testing.assert_allclose(tau[10:-10, 0], -0.5 / 1.25, rtol=1e-2)


def test_circle_has_curvature_one_over_radius_and_no_torsion():
    t = np.arange(120) * 0.05
    X = np.stack([3 * np.cos(t), 3 * np.sin(t), np.zeros_like(t)], axis=1)[:, None, :]
    kappa, tau = motion.motion_strength(X)
    np.testing.assert_allclose(kappa[5:-5, 0], 1 / 3, rtol=1e-2)
    np.testing.assert_allclose(tau[:, 0], 0.0, atol=1e-9)


def test_derivatives_of_a_quadratic_are_exact():
    t = np.arange(10.0)
    X = np.zeros((10, 1, 3))
    X[:, 0, 0] = 0.5 * t**2 - t
    d1, d2, d3 = motion.trajectory_derivatives(X)
    np.testing.assert_allclose(d1[:, 0, 0], t - 1, atol=1e-12)  # edge_order=2: exact on quadratics
    np.testing.assert_allclose(d2[:, 0, 0], 1.0, atol=1e-12)
    np.testing.assert_allclose(d3[:, 0, 0], 0.0, atol=1e-12)


def test_static_sequence_gives_zeros():
    X = np.tile(np.random.default_rng(0).standard_normal((1, 50, 3)), (8, 1, 1))
    kappa, tau = motion.motion_strength(X)
    assert (kappa == 0).all() and (tau == 0).all()


def test_straight_lines_give_zeros_and_static_vertices_mixed_in():
    rng = np.random.default_rng(1)
    F, N = 12, 40
    t = np.arange(F, dtype=float)[:, None, None]
    start = rng.standard_normal((1, N, 3))
    direction = rng.standard_normal((1, N, 3))
    X = start + direction * (t + 0.1 * t**2)  # accelerating, but along a straight line
    X[:, :5] = X[:1, :5]  # some vertices do not move at all
    kappa, tau = motion.motion_strength(X)
    assert np.isfinite(kappa).all() and np.isfinite(tau).all()
    np.testing.assert_allclose(kappa, 0.0, atol=1e-6)
    np.testing.assert_allclose(tau, 0.0, atol=1e-6)


@pytest.mark.parametrize("n_frames", [2, 3])
def test_few_frames_are_finite(n_frames):
    X = np.random.default_rng(2).standard_normal((n_frames, 30, 3))
    kappa, tau = motion.motion_strength(X)
    assert kappa.shape == (n_frames, 30)
    assert np.isfinite(kappa).all() and np.isfinite(tau).all()
    # r''' cannot be estimated from fewer than 4 frames: no torsion.
    assert (tau == 0).all()
    if n_frames == 2:
        assert (kappa == 0).all()  # nor r'' from 2


def test_one_frame_is_a_clear_error():
    with pytest.raises(SequenceError, match="at least 2 frames"):
        motion.motion_strength(np.zeros((1, 4, 3)))


def test_unit_of_length_only_scales_the_results():
    rng = np.random.default_rng(3)
    X = np.cumsum(rng.standard_normal((20, 25, 3)), axis=0)
    k1, t1 = motion.motion_strength(X)
    k2, t2 = motion.motion_strength(1000.0 * X)
    np.testing.assert_allclose(k2, k1 / 1000.0, rtol=1e-9)
    np.testing.assert_allclose(t2, t1 / 1000.0, rtol=1e-9)
    assert ((k1 == 0) == (k2 == 0)).all()


def test_nearly_static_vertex_is_thresholded_not_infinite():
    rng = np.random.default_rng(4)
    X = np.cumsum(rng.standard_normal((10, 3, 3)), axis=0)
    X[:, 0] = 1e-14 * rng.standard_normal((10, 3))  # jitter at rounding level
    kappa, tau = motion.motion_strength(X)
    assert (kappa[:, 0] == 0).all() and (tau[:, 0] == 0).all()
    assert np.isfinite(kappa).all() and np.isfinite(tau).all()
    assert (kappa[:, 1:] > 0).any()


def test_curvature_and_torsion_wrappers_match():
    X = helix(1.0, 0.3, 50, 0.1)
    k, t = motion.motion_strength(X)
    np.testing.assert_array_equal(motion.trajectory_curvature(X), k)
    np.testing.assert_array_equal(motion.trajectory_torsion(X), t)
