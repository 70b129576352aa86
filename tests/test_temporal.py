"""Temporal clustering: contiguity, optimality of the fragments, seeds, feature scaling."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from meshlab_motion import temporal
from meshlab_motion.errors import ParameterError


def regimes(lengths, n_vertices=20, seed=0):
    """kappa/tau (F, N) made of runs with distinct levels plus a little noise."""
    rng = np.random.default_rng(seed)
    k, t = [], []
    for r, n in enumerate(lengths):
        level = rng.uniform(0.5, 5.0, size=n_vertices) * (r + 1)
        k.append(level + 0.01 * rng.standard_normal((n, n_vertices)))
        t.append(-level / 2 + 0.01 * rng.standard_normal((n, n_vertices)))
    return np.concatenate(k), np.concatenate(t)


def sse(rows, labels):
    return sum(float(((rows[labels == c] - rows[labels == c].mean(0)) ** 2).sum()) for c in np.unique(labels))


def test_contiguous_recovers_runs():
    kappa, tau = regimes([7, 3, 10])
    labels = temporal.cluster_frames(kappa, tau, 3)
    np.testing.assert_array_equal(labels, [0] * 7 + [1] * 3 + [2] * 10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_contiguous_segmentation_is_optimal(seed):
    rows = np.random.default_rng(seed).standard_normal((9, 4))
    labels = temporal.contiguous_segmentation(rows, 3)
    best = min(
        sse(rows, np.repeat([0, 1, 2], [a, b - a, 9 - b])) for a, b in itertools.combinations(range(1, 9), 2)
    )
    assert sse(rows, labels) == pytest.approx(best, rel=1e-9)
    assert (np.diff(labels) >= 0).all() and set(labels.tolist()) == {0, 1, 2}


def test_contiguous_labels_are_contiguous_on_random_data():
    rng = np.random.default_rng(5)
    kappa, tau = np.abs(rng.standard_normal((40, 30))), rng.standard_normal((40, 30))
    for S in (1, 2, 5, 40):
        labels = temporal.cluster_frames(kappa, tau, S)
        assert labels[0] == 0 and (np.diff(labels) >= 0).all() and (np.diff(labels) <= 1).all()
        assert labels.max() == S - 1


def test_kmeans_same_seed_same_labels_and_first_frame_order():
    kappa, tau = regimes([5, 5, 5, 5], seed=3)
    # alternate regimes so clusters are not contiguous: A B A B
    idx = np.r_[0:5, 5:10, 0:5, 5:10]
    kappa, tau = kappa[idx] + 0.001 * np.arange(20)[:, None], tau[idx]
    a = temporal.cluster_frames(kappa, tau, 2, contiguous=False, random_state=7)
    b = temporal.cluster_frames(kappa, tau, 2, contiguous=False, random_state=7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, [0] * 5 + [1] * 5 + [0] * 5 + [1] * 5)


def test_bad_cluster_counts_raise():
    kappa, tau = regimes([3, 3])
    with pytest.raises(ParameterError, match="between 1 and the number of frames"):
        temporal.cluster_frames(kappa, tau, 7)
    with pytest.raises(ParameterError):
        temporal.cluster_frames(kappa, tau, 0)
    with pytest.raises(ParameterError, match="scaling"):
        temporal.cluster_frames(kappa, tau, 2, scaling="bogus")


def test_static_rows_still_give_s_fragments():
    z = np.zeros((6, 10))
    labels = temporal.cluster_frames(z, z, 3)
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 2, 2])  # no information: even fragments
    labels = temporal.cluster_frames(z, z, 3, contiguous=False)
    assert (labels == 0).all()  # k-means finds one distinct row: empty clusters dropped


@pytest.mark.parametrize("scaling", temporal.SCALINGS)
def test_scalings_finite_and_log1p_unit_free(scaling):
    rng = np.random.default_rng(6)
    kappa = np.abs(rng.standard_cauchy((10, 8)))
    tau = rng.standard_cauchy((10, 8))
    ks, ts = temporal.scale_motion(kappa, tau, scaling)
    assert np.isfinite(ks).all() and np.isfinite(ts).all()
    if scaling == "log1p":
        ks2, ts2 = temporal.scale_motion(kappa / 1000, tau / 1000, scaling)
        np.testing.assert_allclose(ks2, ks, rtol=1e-12)
        np.testing.assert_allclose(ts2, ts, rtol=1e-12)
        assert (np.sign(ts) == np.sign(tau)).all()


def test_frame_features_interleave():
    kappa = np.array([[1.0, 2.0]])
    tau = np.array([[3.0, 4.0]])
    np.testing.assert_array_equal(temporal.frame_features(kappa, tau, "none"), [[1, 3, 2, 4]])


def test_relabel_by_first_occurrence():
    np.testing.assert_array_equal(temporal.relabel_by_first_occurrence([4, 4, 1, 7, 1]), [0, 0, 1, 2, 1])
