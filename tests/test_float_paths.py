"""The decoder's result does not depend on the floating-point path (issue 15): BLAS thread counts,
inputs perturbed by ~1e-12, the partial and the full decode paths all agree within the tolerance of
``conftest.FLOAT_PATH_RTOL`` -- including the eigenvector sign rule and the canonical bases of repeated
eigenvalues that make a decoder on another machine rebuild the encoder's GFT bases.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FLOAT_PATH_RTOL, assert_positions_close
from golden import make_golden
from threadpoolctl import threadpool_limits

from meshlab_motion import gft
from meshlab_motion.codec import EncodeOptions, decode_bytes, encode_animation, file_info, iter_decode
from meshlab_motion.method import Params

PARAMS = Params(clusters=1, segments=1, max_segment_vertices=60)
PERTURBATION = 1e-12


def ring(n: int) -> np.ndarray:
    """A triangle fan around a centre vertex n: its rim is a cycle (pairs of repeated eigenvalues)."""
    k = np.arange(n)
    return np.stack([k, (k + 1) % n, np.full(n, n)], axis=1)


def symmetric_noise(n: int, seed: int) -> np.ndarray:
    E = np.random.default_rng(seed).standard_normal((n, n))
    return (E + E.T) / 2


def eigen_groups(w: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges of the eigenspaces ``gft`` merges (relative gap below its tolerance)."""
    tol = gft._EIG_TOL * max(1.0, float(abs(w[-1])))
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(w) > tol) + 1, [w.size]])
    return list(zip(cuts[:-1].tolist(), cuts[1:].tolist(), strict=True))


def lattice_edges(n: int) -> np.ndarray:
    """Edges of the n x n 4-neighbour lattice (the edges of a quad grid): 4-fold symmetric."""
    idx = np.arange(n * n).reshape(n, n)
    return np.concatenate(
        [np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
         np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)]
    )


LAPLACIANS = {
    "fan of 12": lambda: gft.laplacian(13, gft.mesh_edges(ring(12))),
    "quad lattice 6x6": lambda: gft.laplacian(36, lattice_edges(6)),
    "quad lattice 9x9": lambda: gft.laplacian(81, lattice_edges(9)),
}


@pytest.mark.parametrize("name", sorted(LAPLACIANS))
def test_bases_of_perturbed_laplacians_agree_within_the_gap_bound(name):
    L = LAPLACIANS[name]().toarray()
    w, U = gft.laplacian_basis(L)
    groups = eigen_groups(w)
    assert any(b - a > 1 for a, b in groups), "the fixture must have repeated eigenvalues"
    # distinct eigenvalues: eigenvectors move by about |dL| / gap (Davis-Kahan); merged eigenspaces are
    # replaced by a basis computed from their projector, which moves by the same bound
    centres = np.array([w[a:b].mean() for a, b in groups])
    gap = float(np.diff(centres).min())
    for seed in range(3):
        dL = PERTURBATION * symmetric_noise(L.shape[0], seed)
        w2, U2 = gft.laplacian_basis(L + dL)
        assert eigen_groups(w2) == groups
        bound = 10 * np.linalg.norm(dL, 2) / gap
        assert bound < 1e-8
        # same columns, same signs: the sign rule and the canonical eigenspaces held
        assert np.abs(U2 - U).max() <= bound, name
    # the transform of a signal agrees to the same bound
    x = np.random.default_rng(9).standard_normal((L.shape[0], 3))
    np.testing.assert_allclose(U2 @ (U2.T @ x), x, atol=1e-12)


def test_a_rotated_eigenspace_from_lapack_gives_the_same_canonical_basis():
    # what another LAPACK may return inside a repeated eigenvalue: any orthonormal basis of it
    L = LAPLACIANS["fan of 12"]().toarray()
    w, U = gft.laplacian_basis(L)
    a, b = next((a, b) for a, b in eigen_groups(w) if b - a > 1)
    theta = 0.7
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    rotated = U[:, a:b] @ R[: b - a, : b - a] * -1.0  # rotated and sign-flipped
    np.testing.assert_allclose(gft._canonical_eigenspace(rotated), U[:, a:b], atol=1e-12)
    np.testing.assert_allclose(gft._fix_signs(-U), U, atol=0)


@pytest.fixture(scope="module")
def wave():
    return make_golden.golden_animation()


@pytest.fixture(scope="module")
def coded(wave):
    return encode_animation(wave, PARAMS, EncodeOptions(step=1e-3, fragment_frames=4))


@pytest.mark.parametrize("threads", [1, 2, 4])
def test_decode_agrees_across_blas_thread_counts(coded, threads):
    with threadpool_limits(1):
        ref = decode_bytes(coded).animation.frames
    with threadpool_limits(threads):
        out = decode_bytes(coded).animation.frames
        part = decode_bytes(coded, frames="5:9").animation.frames
    assert_positions_close(out, ref)
    assert_positions_close(part, ref[5:9])


def test_partial_and_full_decode_paths_agree(coded, wave):
    full = decode_bytes(coded).animation.frames
    for sel, idx in (("3:4", [3]), ("0:12:5", [0, 5, 10]), ("7:12", list(range(7, 12)))):
        assert_positions_close(decode_bytes(coded, frames=sel).animation.frames, full[idx])
    items = list(iter_decode(coded, frames="2:11"))
    assert_positions_close(np.concatenate([x for _, x in items]), full[2:11])
    # a prefix budget decodes the same frames whichever are asked for (a file of several bit-planes per
    # fragment: ``coded`` has one, and a budget must leave every fragment a whole bit-plane)
    planes = encode_animation(wave, make_golden.golden_params(), EncodeOptions(step=2e-3, fragment_frames=4))
    info = file_info(planes)
    side = info["side_info_bytes"]
    n = side + (len(planes) - side) // 2
    assert info["min_budget_bytes"] <= n < len(planes)
    assert_positions_close(
        decode_bytes(planes, max_bytes=n, frames="4:8").animation.frames,
        decode_bytes(planes, max_bytes=n).animation.frames[4:8],
    )


def test_inputs_perturbed_by_1e_12_decode_to_the_same_positions(wave):
    """At a fixed step the quantized integers only change where a coefficient lies within ~1e-12 of a
    quantization threshold, which moves a decoded position by at most one step. That holds where the
    encoder's discrete choices are the same; a choice made by comparing coded sizes can flip at a near
    tie, and on this fixture the shared shapes' search does (their count and step octave; format
    version 6: its sentinel bytes moved the candidates' sizes; every position then differs by up to a
    step). So the strict check is made
    with the shapes off, and with them (the default) both files must code their own input alike: sizes
    within 3 %, the same error within 10 %."""
    from meshlab_motion import Animation
    from meshlab_motion.metrics import kg_error

    step = 1e-3
    noise = np.random.default_rng(3).standard_normal(wave.frames.shape)
    moved = Animation(wave.frames + PERTURBATION * noise, wave.faces, wave.names)
    options = EncodeOptions(step=step, fragment_frames=4, shapes=0)
    a = decode_bytes(encode_animation(wave, PARAMS, options)).animation.frames
    b = decode_bytes(encode_animation(moved, PARAMS, options)).animation.frames
    diff = np.abs(a - b)
    assert diff.max() <= step
    close = diff <= FLOAT_PATH_RTOL * 10 + PERTURBATION * 10
    assert close.mean() >= 0.99
    options = EncodeOptions(step=step, fragment_frames=4)
    da, db = encode_animation(wave, PARAMS, options), encode_animation(moved, PARAMS, options)
    assert abs(len(da) - len(db)) <= 0.03 * len(da)
    ka = kg_error(wave.frames, decode_bytes(da).animation.frames)
    kb = kg_error(moved.frames, decode_bytes(db).animation.frames)
    assert abs(ka - kb) <= 0.1 * ka
