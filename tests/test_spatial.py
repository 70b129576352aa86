"""Spatial segmentation: connected segments, islands, size caps, alpha, seeds."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from meshes import grid
from scipy.sparse import csgraph

from meshlab_motion import gft, motion, spatial
from meshlab_motion.errors import ParameterError


def two_motions(nx=20, ny=12, F=16):
    """Bottom half (y < ny/2) moves on helices, top half on straight lines.

    The grid is longer in x, so a position-only split cuts it across x, a motion-only split across y.
    """
    V, faces = grid(nx, ny)
    t = 0.3 * np.arange(F)[:, None]
    X = np.repeat(V[None], F, axis=0)
    low = V[:, 1] < ny / 2
    X[:, low, 0] += np.cos(t)
    X[:, low, 1] += np.sin(t)
    X[:, low, 2] += 0.2 * t
    X[:, ~low, 2] += 0.5 * t
    return X, faces, low


def assert_connected(labels, faces):
    E = gft.mesh_edges(faces)
    for k in np.unique(labels):
        verts = np.flatnonzero(labels == k)
        keep = (labels[E[:, 0]] == k) & (labels[E[:, 1]] == k)
        loc = np.searchsorted(verts, E[keep])
        A = sp.coo_matrix((np.ones(loc.shape[0]), (loc[:, 0], loc[:, 1])), shape=(verts.size,) * 2)
        assert csgraph.connected_components(A, directed=False)[0] == 1, f"segment {k} is not connected"


def test_alpha_zero_segments_by_motion_and_one_by_position():
    X, faces, low = two_motions()
    kappa, tau = motion.motion_strength(X)
    lab = spatial.segment_vertices(X, kappa, tau, faces, 2, alpha=0.0)
    assert len(np.unique(lab)) == 2
    assert len(np.unique(lab[low])) == 1 and len(np.unique(lab[~low])) == 1  # the motion split
    # alpha = 1: positions only -> the mean shape is cut across its long (x) axis instead
    lab1 = spatial.segment_vertices(X, kappa, tau, faces, 2, alpha=1.0)
    xbar = X.mean(axis=0)[:, 0]
    assert len(np.unique(lab1)) == 2
    assert xbar[lab1 == lab1[np.argmin(xbar)]].max() < xbar[lab1 == lab1[np.argmax(xbar)]].min()
    assert_connected(lab1, faces)


def test_alpha_is_the_variance_share_of_position():
    X, faces, _ = two_motions()
    kappa, tau = motion.motion_strength(X)
    for alpha in (0.2, 0.5, 0.9):
        R = spatial.vertex_features(X, kappa, tau, alpha=alpha)
        var = R.var(axis=0)
        assert var[:3].sum() == pytest.approx(alpha, rel=1e-9)
        assert var[3::2].sum() == pytest.approx((1 - alpha) / 2, rel=1e-9)
        assert var[4::2].sum() == pytest.approx((1 - alpha) / 2, rel=1e-9)


def test_islands_are_split_and_tiny_ones_merged():
    _, faces = grid(10, 10)
    labels = np.zeros(100, dtype=np.int64)
    labels[:20] = 1  # rows 0-1
    labels[80:] = 1  # rows 8-9: a second island of label 1
    labels[55] = 1  # a one-vertex island inside label 0
    out = spatial.connected_segments(labels, faces, min_vertices=1)
    assert len(np.unique(out)) == 4
    assert_connected(out, faces)
    merged = spatial.connected_segments(labels, faces, min_vertices=5)
    assert len(np.unique(merged)) == 3
    assert merged[55] == merged[54]  # absorbed by the surrounding segment
    assert_connected(merged, faces)


def test_max_vertices_splits_into_connected_compact_parts():
    _, faces = grid(30, 30)
    out = spatial.connected_segments(np.zeros(900, dtype=np.int64), faces, max_vertices=100)
    sizes = np.bincount(out)
    assert sizes.max() <= 100 and sizes.sum() == 900 and len(sizes) >= 9
    assert_connected(out, faces)
    again = spatial.connected_segments(np.zeros(900, dtype=np.int64), faces, max_vertices=100)
    np.testing.assert_array_equal(out, again)


def test_same_seed_same_labels_and_lowest_vertex_numbering():
    X, faces, _ = two_motions()
    kappa, tau = motion.motion_strength(X)
    a = spatial.segment_vertices(X, kappa, tau, faces, 5, random_state=3)
    b = spatial.segment_vertices(X, kappa, tau, faces, 5, random_state=3)
    np.testing.assert_array_equal(a, b)
    first = [int(np.flatnonzero(a == k)[0]) for k in range(a.max() + 1)]
    assert first == sorted(first)
    assert_connected(a, faces)


def test_vertex_in_no_face_is_its_own_segment():
    X, faces, _ = two_motions(6, 6, 8)
    X = np.concatenate([X, X[:, :1] + 10.0], axis=1)  # vertex 36 is in no face
    kappa, tau = motion.motion_strength(X)
    lab = spatial.segment_vertices(X, kappa, tau, faces, 3, min_fraction=0.5)
    assert (lab == lab[36]).sum() == 1


def test_bad_parameters_raise():
    X, faces, _ = two_motions(4, 4, 5)
    kappa, tau = motion.motion_strength(X)
    with pytest.raises(ParameterError, match="segments must be between 1 and the number of vertices"):
        spatial.segment_vertices(X, kappa, tau, faces, 17)
    with pytest.raises(ParameterError, match="alpha"):
        spatial.segment_vertices(X, kappa, tau, faces, 2, alpha=1.5)


@pytest.mark.realdata
def test_horse_segments_connected_and_capped(horse_dir):
    from meshlab_motion import exchange

    anim = exchange.load_sequence(horse_dir, frames="0:48:6")
    kappa, tau = motion.motion_strength(anim.frames)
    lab = spatial.segment_vertices(anim.frames, kappa, tau, anim.faces, 20, max_vertices=500)
    sizes = np.bincount(lab)
    assert sizes.max() <= 500 and sizes.sum() == anim.n_vertices
    assert sizes.min() >= int(0.1 * anim.n_vertices / 20)  # tiny islands were merged
    assert_connected(lab, anim.faces)
