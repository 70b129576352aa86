"""Normals of one-file animations move with the mesh: USD/Alembic per-corner normals and UVs are welded
per vertex, point caches' rest meshes lose the normals they share by coincidence, and every writer
recomputes the normals per frame when the input's positions move (found on held-out Blender exports: a
clean of Blender's USD/Alembic wrote frame 1's normals in every frame, flat-shaded everywhere, and a
PC2 + rest.obj wrote normals off by up to 1.6)."""

from __future__ import annotations

import dataclasses
import struct
import warnings

import numpy as np
import pytest
from meshes import obj_text, quad_grid

from meshlab_motion import exchange
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.onefile import split_pose_normals, weld_corner_values
from meshlab_motion.sequence import Surface, recompute_normals

NX, NY, F = 7, 3, 5


def bending_strip():
    """A quad strip lying flat in frame 1, bending upwards (and twisting a little) more in every later frame.

    Returns ``frames (F, N, 3)``, ``sizes (P,)``, ``corners (C,)``; quad 0 is the flat one.
    """
    V, quads = quad_grid(NX, NY)
    V[:, 0] /= NX - 1
    frames = np.repeat(V[None], F, axis=0)
    for k in range(F):
        frames[k, :, 2] = 0.6 * k * V[:, 0] ** 2 * (1.0 + 0.3 * V[:, 1])
    return frames, np.full(quads.shape[0], 4), quads.ravel()


def reference_layout(sizes, corners, n):
    """Smooth normals per vertex, except quad 0 which is flat (one normal of its own)."""
    idx = corners.copy()
    idx[: sizes[0]] = n
    return Surface(face_sizes=sizes, face_corners=corners, normals=np.zeros((n + 1, 3)), normal_index=idx)


def expected_corner_normals(frames, sizes, corners):
    ref = reference_layout(sizes, corners, frames.shape[1])
    return np.stack([recompute_normals(f, ref)[ref.normal_index] for f in frames])


def corner_normals_of_obj(path):
    """Per-corner ``vn`` values of an OBJ file, read line by line (not with meshlab_motion's reader)."""
    vn, out = [], []
    for line in path.read_text().splitlines():
        if line.startswith("vn "):
            vn.append([float(x) for x in line.split()[1:]])
        elif line.startswith("f "):
            out += [vn[int(tok.split("/")[2]) - 1] for tok in line.split()[1:]]
    return np.array(out)


def test_weld_corner_values_shares_equal_values_of_one_vertex_only():
    corners = np.array([0, 1, 2, 0, 2, 3])
    vals = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [5, 5]], float)
    v, idx = weld_corner_values(corners, vals, np.arange(6))
    np.testing.assert_array_equal(idx, [0, 1, 2, 0, 2, 3])
    np.testing.assert_array_equal(v, vals[[0, 1, 2, 5]])
    # equal values on different vertices stay apart; a seam (same vertex, other value) too
    vals2 = np.array([[0, 0], [0, 0], [1, 1], [0.5, 0], [1, 1], [0, 0]], float)
    v2, idx2 = weld_corner_values(corners, vals2, np.arange(6))
    np.testing.assert_array_equal(idx2, [0, 1, 2, 3, 2, 4])
    np.testing.assert_array_equal(v2[idx2], vals2)
    # an indexed layout (entries shared already) is the file's own: unchanged
    shared = np.array([0, 1, 2, 0, 2, 0])
    v3, idx3 = weld_corner_values(corners, vals, shared)
    assert idx3 is shared and v3 is vals


def test_split_pose_normals_separates_coincident_vertex_normals():
    frames, sizes, corners = bending_strip()
    # one normal per column of vertices (equal in the straight pose), one for the flat quad 0
    col = corners // NY
    idx = np.where(np.repeat(np.arange(sizes.size), sizes) == 0, NX, col)
    s = Surface(face_sizes=sizes, face_corners=corners, normals=np.tile([[0.0, 0.0, 1.0]], (NX + 1, 1)),
                normal_index=idx)
    out = split_pose_normals(s)
    # the flat quad keeps its one normal; every other normal serves one vertex
    assert np.unique(out.normal_index[:4]).size == 1
    rest = out.normal_index[4:]
    for n in np.unique(rest):
        assert np.unique(corners[4:][rest == n]).size == 1
    assert out.normals.shape[0] == 1 + np.unique(corners[4:]).size
    np.testing.assert_array_equal(out.normals[out.normal_index], s.normals[s.normal_index])
    # a layout without coincidences comes back as it is
    good = reference_layout(sizes, corners, frames.shape[1])
    assert split_pose_normals(good) is good
    # "s 1" marks faces smooth even when all their corners share a normal
    one = dataclasses.replace(s, normal_index=np.zeros_like(idx), statements=((0, "s", "1"),))
    assert np.unique(split_pose_normals(one).normal_index[:4]).size == 4
    flat = dataclasses.replace(one, statements=((0, "s", "off"),))
    assert np.unique(split_pose_normals(flat).normal_index[:4]).size == 1


def write_pc2(path, frames):
    head = struct.pack("<12siiffi", b"POINTCACHE2\0", 1, frames.shape[1], 1.0, 1.0, frames.shape[0])
    path.write_bytes(head + frames.astype("<f4").tobytes())


def test_point_cache_with_deduplicated_rest_normals(tmp_path):
    """The rest mesh shares normals as Blender's OBJ exporter does in a straight pose (by value)."""
    frames, sizes, corners = bending_strip()
    polys = corners.reshape(-1, 4).tolist()
    col = (corners // NY).reshape(-1, 4)
    n_idx = np.where(np.arange(len(polys))[:, None] == 0, NX, col).tolist()
    normals = [[0.0, 0.0, 1.0]] * NX + [[0.0, 0.0, 1.0]]
    (tmp_path / "rest.obj").write_text(obj_text(
        frames[0], polys, normals=normals, normal_index=n_idx,
        statements=[(0, "s", "0"), (1, "s", "1")],
    ))
    write_pc2(tmp_path / "a.pc2", frames)
    anim = exchange.load_sequence(tmp_path / "a.pc2", topology=tmp_path / "rest.obj")
    assert anim.surface.extras["normals_vary"]
    out = tmp_path / "clean"
    exchange.write_sequence(out, anim, layout="cleaned")
    want = expected_corner_normals(frames.astype(np.float32).astype(float), sizes, corners)
    for k in range(F):
        got = corner_normals_of_obj(out / f"a.{k + 1:04d}.obj")
        np.testing.assert_allclose(got, want[k], atol=2e-6)
    # before: the shared column normals were the average of the whole column's faces
    assert np.abs(want[-1][4:] - want[-1][4:].mean(axis=0)).max() > 0.3


def author_blender_like_usd(path, frames, sizes, corners):
    """Time-sampled points, non-indexed faceVarying ``st`` and ``normals``, as Blender 5 writes them."""
    pxr = pytest.importorskip("pxr", reason="usd-core not installed (pip install 'meshlab-motion[usd]')")
    from pxr import Sdf, Usd, UsdGeom, Vt

    del pxr
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24.0)
    mesh = UsdGeom.Mesh.Define(stage, "/root/Strip")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(sizes.tolist()))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(corners.tolist()))
    mesh.CreateSubdivisionSchemeAttr("none")
    nrm = expected_corner_normals(frames, sizes, corners)
    api = UsdGeom.PrimvarsAPI(mesh)
    st = api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, "faceVarying")
    uv = frames[0, corners, :2].copy()
    uv[:4] += 0.5  # quad 0 is an island of its own: a seam around it
    st.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    nv = api.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, "faceVarying")
    for k in range(F):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frames[k].astype(np.float32)), 1.0 + k)
        nv.Set(Vt.Vec3fArray.FromNumpy(nrm[k].astype(np.float32)), 1.0 + k)
    stage.GetRootLayer().Save()
    return uv


def test_usd_facevarying_normals_and_uvs_are_welded_and_move(tmp_path):
    frames, sizes, corners = bending_strip()
    frames = frames.astype(np.float32).astype(float)
    uv = author_blender_like_usd(tmp_path / "a.usda", frames, sizes, corners)
    raw = read_raw(tmp_path / "a.usda")
    s = raw.surface
    n = frames.shape[1]
    n_seam = np.intersect1d(corners[:4], corners[4:]).size  # on the island's rim: a UV on each side
    assert n_seam == 3 and s.uv.shape[0] == n + n_seam
    np.testing.assert_allclose(s.uv[s.uv_index], uv, atol=1e-7)
    # smooth corners share their vertex's normal; the flat quad's corners each keep theirs
    n_smooth = np.unique(corners[4:]).size
    assert s.normals.shape[0] == n_smooth + 4
    assert s.extras["normals_vary"]
    anim = exchange.load_sequence(tmp_path / "a.usda")
    want = expected_corner_normals(frames, sizes, corners)
    exchange.write_sequence(tmp_path / "clean", anim, layout="cleaned")
    for k in range(F):
        got = corner_normals_of_obj(tmp_path / "clean" / f"a.{k + 1:04d}.obj")
        np.testing.assert_allclose(got, want[k], atol=2e-6)
    # USD -> USD: time-sampled normals recomputed, not frame 1's repeated
    from pxr import Usd, UsdGeom

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exchange.write_sequence(tmp_path / "out.usda", anim, layout="cleaned")
    stage = Usd.Stage.Open(str(tmp_path / "out.usda"))  # kept alive while its prims are used
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/root/Strip"))
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    for k in (0, F - 1):
        got = np.asarray(pv.ComputeFlattened(1.0 + k))
        np.testing.assert_allclose(got, want[k], atol=2e-6)


def test_alembic_normals_are_welded_and_move(tmp_path):
    pytest.importorskip("alembic3d", reason="alembic3d not installed (pip install 'meshlab-motion[alembic]')")
    frames, sizes, corners = bending_strip()
    frames = frames.astype(np.float32).astype(float)
    author_blender_like_usd(tmp_path / "a.usda", frames, sizes, corners)
    anim = exchange.load_sequence(tmp_path / "a.usda")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exchange.write_sequence(tmp_path / "a.abc", anim, layout="cleaned")
    back = exchange.load_sequence(tmp_path / "a.abc")
    assert back.surface.normals.shape[0] == np.unique(corners[4:]).size + 4
    assert back.surface.extras["normals_vary"]
    want = expected_corner_normals(frames, sizes, corners)
    exchange.write_sequence(tmp_path / "clean", back, layout="cleaned")
    for k in range(F):
        got = corner_normals_of_obj(tmp_path / "clean" / f"a.{k + 1:04d}.obj")
        np.testing.assert_allclose(got, want[k], atol=2e-6)


def test_usd_vertex_normals_are_recomputed_when_positions_move(tmp_path):
    """``clean`` writes positions as read; the normals must still follow them in every frame."""
    pytest.importorskip("pxr", reason="usd-core not installed (pip install 'meshlab-motion[usd]')")
    from pxr import Sdf, Usd, UsdGeom, Vt

    frames, sizes, corners = bending_strip()
    frames = frames.astype(np.float32).astype(float)
    smooth = Surface(face_sizes=sizes, face_corners=corners, normals=np.zeros((frames.shape[1], 3)),
                     normal_index=corners)
    want = np.stack([recompute_normals(f, smooth) for f in frames])
    stage = Usd.Stage.CreateNew(str(tmp_path / "v.usda"))
    mesh = UsdGeom.Mesh.Define(stage, "/root/Strip")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(sizes.tolist()))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(corners.tolist()))
    nv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, "vertex")
    for k in range(F):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frames[k].astype(np.float32)), 1.0 + k)
        nv.Set(Vt.Vec3fArray.FromNumpy(want[k].astype(np.float32)), 1.0 + k)
    stage.GetRootLayer().Save()
    anim = exchange.load_sequence(tmp_path / "v.usda")
    assert anim.surface.extras["normals_vary"]
    exchange.write_sequence(tmp_path / "clean", anim, layout="cleaned")
    for k in range(F):
        got = corner_normals_of_obj(tmp_path / "clean" / f"v.{k + 1:04d}.obj")
        np.testing.assert_allclose(got, want[k][corners], atol=2e-6)
    assert np.abs(want[-1] - want[0]).max() > 0.3  # frame 1's normals would be far off
    for out in ("out.usda", "out.glb"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exchange.write_sequence(tmp_path / out, anim, layout="cleaned")
    st = Usd.Stage.Open(str(tmp_path / "out.usda"))  # kept alive while its prims are used
    pv = UsdGeom.PrimvarsAPI(UsdGeom.Mesh(st.GetPrimAtPath("/root/Strip"))).GetPrimvar("normals")
    for k in (0, F - 1):
        np.testing.assert_allclose(np.asarray(pv.ComputeFlattened(1.0 + k)), want[k][corners], atol=2e-6)
    if __import__("importlib").util.find_spec("pygltflib") is not None:
        back = exchange.load_sequence(tmp_path / "out.glb")
        exchange.write_sequence(tmp_path / "from_glb", back, layout="cleaned")
        got = corner_normals_of_obj(tmp_path / "from_glb" / f"v.{F:04d}.obj")
        np.testing.assert_allclose(got, want[-1][corners], atol=2e-6)
