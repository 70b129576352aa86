"""Segment GFT bases: orthonormal, eigen-equation, deterministic (signs, repeated eigenvalues), transforms."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import gft
from meshlab_motion.errors import ParameterError


def ring(n: int) -> np.ndarray:
    """A triangle fan around a centre vertex n: its rim is a cycle (repeated Laplacian eigenvalues)."""
    k = np.arange(n)
    return np.stack([k, (k + 1) % n, np.full(n, n)], axis=1)


def dense_laplacian(faces, verts):
    L = gft.laplacian(verts.shape[0], np.zeros((0, 2), dtype=np.int64)).toarray()
    pos = {int(v): i for i, v in enumerate(verts)}
    for a, b in gft.mesh_edges(faces):
        if int(a) in pos and int(b) in pos:
            i, j = pos[int(a)], pos[int(b)]
            L[i, j] = L[j, i] = -1
    L[np.diag_indices_from(L)] = -L.sum(axis=1)
    return L


def test_mesh_edges_unique_sorted():
    e = gft.mesh_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    np.testing.assert_array_equal(e, [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]])


def test_bases_orthonormal_and_solve_the_eigen_equation():
    V, faces = grid(12, 9)
    labels = (V[:, 0] >= 5).astype(np.int64) + 2 * (V[:, 1] >= 4)
    bases = gft.segment_bases(faces, labels)
    assert len(bases) == 4
    covered = np.concatenate([b.vertices for b in bases])
    assert sorted(covered.tolist()) == list(range(V.shape[0]))
    for k, b in enumerate(bases):
        np.testing.assert_array_equal(b.vertices, np.flatnonzero(labels == k))
        n = b.size
        np.testing.assert_allclose(b.U.T @ b.U, np.eye(n), atol=1e-12)
        L = dense_laplacian(faces, b.vertices)
        np.testing.assert_allclose(L @ b.U, b.U * b.eigenvalues, atol=1e-10)
        assert (np.diff(b.eigenvalues) >= -1e-12).all()
        assert abs(b.eigenvalues[0]) < 1e-10
        # connected segment: the first eigenvector is the positive constant
        np.testing.assert_allclose(b.U[:, 0], 1 / np.sqrt(n), atol=1e-12)


def test_rebuild_is_bitwise_identical_and_cache_reuses():
    V, faces = grid(15, 15)
    labels = (np.hypot(V[:, 0] - 7, V[:, 1] - 7) > 4).astype(np.int64)  # symmetric segments
    b1 = gft.segment_bases(faces, labels)
    cache = gft.BasisCache()
    b2 = gft.segment_bases(faces, labels, cache=cache)
    b3 = gft.segment_bases(faces, labels, cache=cache)
    for x, y, z in zip(b1, b2, b3, strict=True):
        assert x is not y
        np.testing.assert_array_equal(x.U, y.U)
        np.testing.assert_array_equal(x.eigenvalues, y.eigenvalues)
        assert y is z  # second call came from the cache
    assert len(cache) == 2


def test_no_call_reuses_bases_unless_given_the_same_cache():
    V, faces = grid(12, 12)
    labels = (V[:, 0] > 5).astype(np.int64)
    b1 = gft.segment_bases(faces, labels)
    b2 = gft.segment_bases(faces, labels)  # nothing kept between calls: built again, the same bits
    # eigenvectors (entries <= 1) from LAPACK: within 1e-12, far above rounding (~1e-15), far below a
    # wrong basis
    assert all(x is not y and np.allclose(x.U, y.U, rtol=0, atol=1e-12) for x, y in zip(b1, b2, strict=True))
    cache = gft.BasisCache()
    b3 = gft.segment_bases(faces, labels, cache=cache)  # e.g. the CLI decoding the file it just wrote
    b4 = gft.segment_bases(faces, labels, cache=cache)
    assert all(x is y for x, y in zip(b3, b4, strict=True))
    other = gft.segment_bases(faces, (V[:, 1] > 5).astype(np.int64), cache=cache)
    assert not any(x is y for x, y in zip(b3, other, strict=True)) and len(cache) == 4


def test_symmetric_graph_has_canonical_eigenspaces():
    """A cycle has double eigenvalues: any rotation LAPACK returns must canonicalize to one basis."""
    n = 12
    faces = ring(n)
    labels = np.zeros(n + 1, dtype=np.int64)
    (b,) = gft.segment_bases(faces, labels)
    w = b.eigenvalues
    rng = np.random.default_rng(0)
    # pairs of equal eigenvalues exist (the fan's rim is a cycle)
    groups = np.split(np.arange(n + 1), np.flatnonzero(np.diff(w) > 1e-8) + 1)
    assert any(len(g) == 2 for g in groups)
    U = b.U.copy()
    for g in groups:
        if len(g) > 1:
            Q, _ = np.linalg.qr(rng.standard_normal((len(g), len(g))))
            U[:, g] = U[:, g] @ Q  # another valid eigenbasis of the same eigenspace
            C = gft._fix_signs(gft._canonical_eigenspace(U[:, g]))
            np.testing.assert_allclose(C, b.U[:, g], atol=1e-10)


def test_sign_rule_largest_entry_positive_ties_lowest_index():
    M = np.array([[-0.5, 0.6], [0.5, -0.8]])  # column 0: tie between rows 0 and 1
    S = gft._fix_signs(M)
    np.testing.assert_array_equal(S, [[0.5, -0.6], [-0.5, 0.8]])
    np.testing.assert_array_equal(gft._fix_signs(-M), S)


def test_forward_inverse_round_trip_and_energy():
    V, faces = grid(10, 10)
    labels = np.repeat(np.arange(4), 25)
    bases = gft.segment_bases(faces, labels)
    X = np.random.default_rng(1).standard_normal((5, 100, 3))
    C = gft.forward(X, bases)
    assert [c.shape for c in C] == [(5, 25, 3)] * 4
    np.testing.assert_allclose(gft.inverse(C, bases, 100), X, atol=1e-12)
    energy = sum(float(np.sum(c * c)) for c in C)
    assert energy == pytest.approx(float(np.sum(X * X)), rel=1e-12)


def test_cycle_spectrum_matches_theory():
    n = 10
    edges = np.stack([np.arange(n), (np.arange(n) + 1) % n], 1)
    w, U = gft.laplacian_basis(gft.laplacian(n, edges))
    np.testing.assert_allclose(w, np.sort(2 - 2 * np.cos(2 * np.pi * np.arange(n) / n)), atol=1e-12)
    np.testing.assert_allclose(U.T @ U, np.eye(n), atol=1e-12)


def test_single_vertex_and_isolated_vertices():
    faces = np.array([[0, 1, 2]])
    labels = np.array([0, 0, 0, 1, 2, 2])  # vertex 3 alone; 4 and 5 in no face (isolated pair)
    bases = gft.segment_bases(faces, labels)
    np.testing.assert_array_equal(bases[1].U, [[1.0]])
    b = bases[2]
    np.testing.assert_allclose(b.U.T @ b.U, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(b.eigenvalues, 0.0, atol=1e-12)
    X = np.random.default_rng(2).standard_normal((3, 6, 3))
    np.testing.assert_allclose(gft.inverse(gft.forward(X, bases), bases, 6), X, atol=1e-12)


def test_bad_labels_and_oversized_segments_raise():
    _, faces = grid(5, 5)
    with pytest.raises(ParameterError, match="has no vertex"):
        gft.segment_bases(faces, np.where(np.arange(25) < 10, 0, 2))
    with pytest.raises(ParameterError, match="max_vertices"):
        gft.segment_bases(faces, np.zeros(25, dtype=np.int64), max_vertices=10)
    with pytest.raises(ParameterError, match="integers"):
        gft.segment_bases(faces, np.zeros(25))
    with pytest.raises(ParameterError, match="only 5 entries"):
        gft.segment_bases(faces, np.zeros(5, dtype=np.int64))
    bases = gft.segment_bases(faces, np.zeros(25, dtype=np.int64))
    with pytest.raises(ParameterError, match="expected"):
        gft.inverse([np.zeros((2, 24, 3))], bases, 25)


def test_parallel_build_is_bitwise_identical_to_serial():
    V, faces = grid(30, 20)
    labels = (V[:, 0] // 5).astype(np.int64) + 6 * (V[:, 1] // 10).astype(np.int64)
    serial = gft.segment_bases(faces, labels, workers=1)
    parallel = gft.segment_bases(faces, labels, workers=3)
    assert parallel[0] is not serial[0]
    assert len(serial) == 12
    for a, b in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(a.U, b.U)
        np.testing.assert_array_equal(a.eigenvalues, b.eigenvalues)
        np.testing.assert_array_equal(a.vertices, b.vertices)


def test_cache_keeps_at_most_its_bytes_newest_first():
    V, faces = grid(10, 10)
    labels = (V[:, 0] > 4).astype(np.int64)
    b1 = gft.segment_bases(faces, labels)
    cache = gft.BasisCache(max_bytes=b1[1].U.nbytes + 1)  # room for one of the two
    b2 = gft.segment_bases(faces, labels, cache=cache)
    assert len(cache) == 1 and cache.nbytes <= cache.max_bytes
    b3 = gft.segment_bases(faces, labels, cache=cache)
    assert b3[1] is b2[1] and b3[0] is not b2[0]  # the newest kept, the oldest built again
    assert all(np.allclose(x.U, y.U, rtol=0, atol=1e-12) for x, y in zip(b1, b3, strict=True))
    with pytest.raises(ParameterError, match="max_bytes must be >= 0"):
        gft.BasisCache(max_bytes=-1)
