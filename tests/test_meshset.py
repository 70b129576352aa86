"""pymeshlab MeshSets in and out: layers are frames (connectivity checked like files), quality = field,
colours from MeshLab's Colorize filter on one fixed scale, polygons, projects MeshLab opens."""

from __future__ import annotations

import os

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import exchange
from meshlab_motion.errors import ParameterError, SequenceError
from meshlab_motion.exchange.load import RawSequence, finish_sequence
from meshlab_motion.sequence import Surface

pymeshlab = pytest.importorskip("pymeshlab")
from meshlab_motion import meshset  # noqa: E402


def wave(F=4, nx=5, ny=4):
    V, faces = grid(nx, ny)
    frames = np.repeat(V[None], F, axis=0)
    frames[:, :, 2] = np.sin(np.arange(F)[:, None] * 0.6 + V[None, :, 0])
    return frames, faces


def meshset_of(frames, faces, labels=None):
    ms = pymeshlab.MeshSet()
    for k, fr in enumerate(frames):
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=fr, face_matrix=faces), labels[k] if labels else f"pose{k}")
    return ms


def test_animation_from_meshset_layers_are_frames():
    frames, faces = wave()
    anim = meshset.animation_from_meshset(meshset_of(frames, faces))
    np.testing.assert_array_equal(anim.frames, frames)
    np.testing.assert_array_equal(anim.faces, faces)
    assert anim.names == ("pose0.obj", "pose1.obj", "pose2.obj", "pose3.obj")
    assert anim.surface.is_triangles
    named = meshset.animation_from_meshset(meshset_of(frames, faces), names=list("abcd"))
    assert named.names == tuple("abcd")


def test_meshset_connectivity_checked_like_files():
    frames, faces = wave()
    ms = meshset_of(frames[:2], faces)
    bad = faces.copy()
    bad[5] = bad[5, [1, 0, 2]]
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=frames[2], face_matrix=bad), "odd")
    with pytest.raises(
        SequenceError, match=r"layer 3 \(odd\): connectivity differs from layer 1 \(pose0\): face 6 is"
    ):
        meshset.animation_from_meshset(ms)
    ms = meshset_of(frames[:1], faces)
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.vstack([frames[1], [[9, 9, 9]]]), face_matrix=faces), "long")
    with pytest.raises(SequenceError, match=r"layer 2 \(long\): connectivity differs .*21 vertices vs 20"):
        meshset.animation_from_meshset(ms)
    nan = frames.copy()
    nan[1, 3, 0] = np.nan
    with pytest.raises(SequenceError, match=r"pose1\.obj \(frame 2\): non-finite coordinate at vertex 4"):
        meshset.animation_from_meshset(meshset_of(nan, faces))
    with pytest.raises(SequenceError, match="no layer"):
        meshset.animation_from_meshset(pymeshlab.MeshSet())


def test_cleaning_runs_as_for_files():
    frames, faces = wave()
    dup = np.concatenate([frames, frames[:, :1]], axis=1)  # vertex 21 coincides with vertex 1 in every frame
    f2 = np.concatenate([faces, [[20, 1, 5]]])
    anim = meshset.animation_from_meshset(meshset_of(dup, f2))
    assert anim.cleaning.counts["merged_vertices"] == 1 and anim.n_vertices == 20
    ref = exchange.load.finish_sequence(
        RawSequence(dup, Surface(np.full(len(f2), 3), f2.ravel()), tuple("abcd"), (1, 2, 3, 4))
    )
    np.testing.assert_array_equal(anim.faces, ref.faces)


def test_meshset_from_animation_quality_and_fixed_scale_colours():
    frames, faces = wave()
    anim = meshset.animation_from_meshset(
        meshset_of(frames, faces), names=[f"{k:04d}.obj" for k in range(1, 5)]
    )
    field = np.tile(np.arange(anim.n_vertices) / 8.0, (4, 1))  # exact binary fractions
    field[1] += 3 / 8
    ms = meshset.meshset_from_animation(anim, field=field, scale=(0.0, 1.5))
    assert ms.mesh_number() == 4
    colours, labels = [], []
    for k in range(4):
        ms.set_current_mesh(k)
        m = ms.current_mesh()
        labels.append(m.label())
        np.testing.assert_array_equal(m.vertex_scalar_array(), field[k])
        np.testing.assert_array_equal(m.vertex_matrix(), frames[k])
        colours.append(m.vertex_color_matrix())
    assert labels == ["0001", "0002", "0003", "0004"]
    # one scale for the sequence: the same value has the same colour in every layer (field[1, i] ==
    # field[0, i + 3]), though each layer's own range differs ...
    np.testing.assert_array_equal(colours[1][:-3], colours[0][3:])
    assert len({tuple(c) for c in colours[0][:13]}) == 13
    # ... and values above hi saturate to hi's colour, as MeshLab's filter does with these bounds
    top = field[0] >= 1.5
    assert (colours[0][top] == colours[0][top][0]).all() and (colours[0][~top] != colours[0][top][0]).any(
        axis=1
    ).all()
    ref = pymeshlab.MeshSet()
    ref.add_mesh(pymeshlab.Mesh(vertex_matrix=frames[1], face_matrix=faces, v_scalar_array=field[1]), "ref")
    ref.compute_color_from_scalar_per_vertex(minval=0.0, maxval=1.5, colormap="Turbo")
    np.testing.assert_array_equal(colours[1], ref.current_mesh().vertex_color_matrix())


def test_default_scale_and_bad_fields():
    frames, faces = wave()
    anim = meshset.animation_from_meshset(meshset_of(frames, faces))
    field = np.abs(frames[..., 2])
    ms = meshset.meshset_from_animation(
        anim, field=field
    )  # fields.field_scale: 0 .. p99.5 of the whole field
    from meshlab_motion.fields import field_scale

    s = field_scale("field", field)
    ms.set_current_mesh(2)
    ref = pymeshlab.MeshSet()
    ref.add_mesh(pymeshlab.Mesh(vertex_matrix=frames[2], face_matrix=faces, v_scalar_array=field[2]), "ref")
    ref.compute_color_from_scalar_per_vertex(minval=s.lo, maxval=s.hi, colormap="Turbo")
    np.testing.assert_array_equal(
        ms.current_mesh().vertex_color_matrix(), ref.current_mesh().vertex_color_matrix()
    )
    with pytest.raises(ParameterError, match="field has shape"):
        meshset.meshset_from_animation(anim, field=field[:, :3])
    with pytest.raises(ParameterError, match="lo < hi"):
        meshset.meshset_from_animation(anim, field=field, scale=(1, 1))
    with pytest.raises(ParameterError, match="positions have shape"):
        meshset.meshset_from_animation(anim, frames[:2])


def test_field_on_cleaned_vertices_restored_to_input_vertices():
    frames, faces = wave()
    dup = np.concatenate([frames, frames[:, :1]], axis=1)
    f2 = np.concatenate([faces, [[20, 1, 5]]])
    anim = meshset.animation_from_meshset(meshset_of(dup, f2))
    field = np.arange(anim.n_vertices, dtype=float)[None].repeat(4, axis=0)
    ms = meshset.meshset_from_animation(anim, field=field, scale=(0, 20))
    q = ms.current_mesh().vertex_scalar_array()
    assert q.shape == (21,) and q[20] == q[0] == 0.0 and q[5] == 5.0
    np.testing.assert_array_equal(ms.current_mesh().face_matrix(), f2)


def test_polygons_into_meshlab_and_back():
    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0], [3, 0.5, 0]], float)
    sizes, corners = np.array([4, 4, 3]), np.array([0, 1, 4, 3, 1, 2, 5, 4, 2, 6, 5])
    frames = np.repeat(P[None], 3, axis=0) + np.arange(3)[:, None, None] * [0, 0, 0.1]
    anim = finish_sequence(
        RawSequence(frames, Surface(sizes, corners), ("a.obj", "b.obj", "c.obj"), (1, 2, 3))
    )
    ms = meshset.meshset_from_animation(anim)
    polys = [p.tolist() for p in ms.current_mesh().polygonal_face_list()]

    def canon(p):
        k = p.index(min(p))
        return tuple(p[k:] + p[:k])

    assert sorted(map(canon, polys)) == sorted([canon([0, 1, 4, 3]), canon([1, 2, 5, 4]), canon([2, 6, 5])])
    back = meshset.animation_from_meshset(ms)
    assert back.surface.size_counts() == {3: 1, 4: 2}
    np.testing.assert_allclose(back.frames, frames, rtol=1e-7, atol=0)  # pymeshlab's polygon path: float32
    tri = meshset.animation_from_meshset(meshset.meshset_from_animation(anim, polygons=False))
    assert tri.surface.is_triangles and tri.n_faces == 5
    np.testing.assert_array_equal(tri.frames, frames)  # exact


def test_uvs_reach_meshlab():
    frames, faces = wave(2)
    uv = frames[0, :, :2] / 5
    s = Surface(np.full(len(faces), 3), faces.ravel(), uv=uv, uv_index=faces.ravel())
    anim = finish_sequence(RawSequence(frames, s, ("a.obj", "b.obj"), (1, 2)))
    ms = meshset.meshset_from_animation(anim)
    assert ms.current_mesh().has_vertex_tex_coord()
    np.testing.assert_allclose(ms.current_mesh().vertex_tex_coord_matrix(), uv)
    back = meshset.animation_from_meshset(ms)
    np.testing.assert_allclose(back.surface.uv[back.surface.uv_index], uv[faces.ravel()])


def test_save_project_opens_in_pymeshlab_and_keeps_cwd(tmp_path):
    frames, faces = wave()
    anim = meshset.animation_from_meshset(
        meshset_of(frames, faces), names=[f"{k:04d}.obj" for k in range(1, 5)]
    )
    field = np.abs(frames[..., 2])
    ms = meshset.meshset_from_animation(anim, field=field, scale=(0, 1))
    cwd = os.getcwd()
    written = meshset.save_project(ms, tmp_path / "out" / "error.mlp")
    assert [p.name for p in written] == ["0001.ply", "0002.ply", "0003.ply", "0004.ply", "error.mlp"]
    assert os.getcwd() == cwd
    with pytest.raises(ParameterError, match="file exists"):
        meshset.save_project(ms, tmp_path / "out" / "error.mlp")
    loaded = pymeshlab.MeshSet()
    loaded.load_project(str(tmp_path / "out" / "error.mlp"))
    os.chdir(cwd)
    assert loaded.mesh_number() == 4
    for k in range(4):
        loaded.set_current_mesh(k)
        np.testing.assert_allclose(loaded.current_mesh().vertex_scalar_array(), field[k], rtol=1e-6)
    again = meshset.animation_from_meshset(loaded)
    np.testing.assert_allclose(again.frames, frames, atol=1e-12)


def test_docs_formats_example_runs(tmp_path, monkeypatch):
    """The pymeshlab example in docs/formats.md, run as written (in a folder holding the sample)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "formats.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    if not (root / "samples" / "creature").is_dir():
        pytest.skip("bundled sample not present")
    (tmp_path / "samples").symlink_to(root / "samples")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/formats.md", "exec"), {})
    assert (
        len(list((tmp_path / "annotated").glob("*.ply"))) == 8
        and (tmp_path / "annotated" / "error.mlp").is_file()
    )
    loaded = pymeshlab.MeshSet()
    loaded.load_project(str(tmp_path / "annotated" / "error.mlp"))
    assert loaded.mesh_number() == 8 and loaded.current_mesh().has_vertex_scalar()


def test_uvs_with_an_unreferenced_vertex():
    frames, faces = wave(2)
    frames = np.concatenate([frames, np.full((2, 1, 3), 5.0)], axis=1)  # vertex 21: in no face
    uv = frames[0, :, :2] / 5
    s = Surface(np.full(len(faces), 3), faces.ravel(), uv=uv, uv_index=faces.ravel())
    anim = finish_sequence(RawSequence(frames, s, ("a.obj", "b.obj"), (1, 2)))
    ms = meshset.meshset_from_animation(anim)
    assert ms.current_mesh().vertex_number() == 21
    np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), frames[1])
