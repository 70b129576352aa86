"""The bundled sample: what the generator makes is what is committed, and it is a clean closed mesh."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import exchange

ROOT = Path(__file__).resolve().parents[1]
CREATURE = ROOT / "samples" / "creature"


def load_generator():
    spec = importlib.util.spec_from_file_location("make_sample", ROOT / "samples" / "make_sample.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def creature():
    return exchange.load_sequence(CREATURE)


def test_sample_size_and_order(creature):
    assert 40 <= creature.n_frames <= 120
    assert 2000 <= creature.n_vertices <= 10000
    assert creature.names[0] == "0001.obj" and creature.names[-1] == f"{creature.n_frames:04d}.obj"
    assert creature.cleaning.is_identity  # nothing to clean: no duplicate vertices or faces
    assert sum(p.stat().st_size for p in CREATURE.iterdir()) < 10e6


def test_committed_frames_are_what_the_generator_makes(creature):
    gen = load_generator()
    frames, faces = gen.make_creature()
    np.testing.assert_array_equal(creature.faces, faces)
    # written with 6 significant digits
    np.testing.assert_allclose(creature.frames, frames, rtol=1e-5, atol=1e-5)
    again, _ = gen.make_creature()
    np.testing.assert_array_equal(frames, again)  # deterministic


def test_geodesic_sphere_counts():
    gen = load_generator()
    for freq in (1, 2, 5):
        v, f = gen.geodesic_sphere(freq)
        assert v.shape == (10 * freq**2 + 2, 3) and f.shape == (20 * freq**2, 3)
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
        # outward orientation: signed volume of the closed surface is positive
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0


def test_sample_is_one_closed_manifold_mesh_for_pymeshlab(creature):
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(CREATURE / creature.names[0]))
    t = ms.get_topological_measures()
    assert t["boundary_edges"] == 0
    assert t["connected_components_number"] == 1
    assert t["is_mesh_two_manifold"]
    assert t["genus"] == 0
    ms.meshing_remove_duplicate_vertices()
    assert ms.current_mesh().vertex_number() == creature.n_vertices
    for k in (0, creature.n_frames // 3, 2 * creature.n_frames // 3):
        ms.add_mesh(pymeshlab.Mesh(creature.frames[k], creature.faces.astype(np.int32)))
        ms.compute_selection_by_self_intersections_per_face()
        assert ms.current_mesh().selected_face_number() == 0, f"frame {k + 1} self-intersects"


def rigid_residual(A, B):
    """RMS distance left after the best rigid motion of A onto B (Kabsch)."""
    a, b = A - A.mean(0), B - B.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt))
    r = u @ np.diag([1, 1, d]) @ vt
    return float(np.sqrt(((a @ r - b) ** 2).sum(1).mean()))


def test_sample_motion_is_articulated_and_non_rigid(creature):
    X = creature.frames
    diag = creature.bbox_diagonal()
    # not a rigid motion: frames differ by much more than any rigid transform explains
    assert max(rigid_residual(X[0], X[k]) for k in range(1, creature.n_frames)) > 0.01 * diag
    # articulated: the feet (lowest vertices) travel much more than the middle of the back
    travel = np.linalg.norm(X - X.mean(axis=0), axis=2).max(axis=0)  # (N,)
    feet = X[0, :, 1] < np.quantile(X[0, :, 1], 0.02)
    back = (np.abs(X[0, :, 0]) < 0.2) & (X[0, :, 1] > np.quantile(X[0, :, 1], 0.6))
    assert travel[feet].mean() > 2.5 * travel[back].mean()
    # non-rigid body: the body's cross-section changes over time (breathing)
    mid = np.abs(X[0, :, 0]) < 0.3
    width = X[:, mid, 2].max(axis=1) - X[:, mid, 2].min(axis=1)
    assert width.max() / width.min() > 1.03


def test_readme_fragment_python_example_runs(monkeypatch):
    fragment = ROOT / "docs" / "loading.md"
    (block,) = re.findall(r"```python\n(.*?)```", fragment.read_text(), re.S)
    monkeypatch.chdir(ROOT)
    exec(compile(block, str(fragment), "exec"), {})
