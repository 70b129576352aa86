"""USD through usd-core: stages authored here with pxr are read back; what the writer writes is checked
with pxr itself; round trips OBJ -> USD -> .mmc -> USD -> OBJ."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import exchange
from meshlab_motion.codec import EncodeOptions
from meshlab_motion.errors import MissingDependencyError, ParameterError, SequenceError
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.write import write_sequence
from meshlab_motion.sequence import Surface

pxr = pytest.importorskip("pxr", reason="usd-core not installed (pip install 'meshlab-motion[usd]')")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt  # noqa: E402


def quad_strip(n_frames=4):
    """Two quads and a triangle, with faceVarying UVs and two materials, moving over time."""
    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0], [3, 0.5, 0]], float)
    sizes = np.array([4, 4, 3])
    corners = np.array([0, 1, 4, 3, 1, 2, 5, 4, 2, 6, 5])
    t = np.arange(n_frames)[:, None]
    frames = np.repeat(P[None], n_frames, axis=0)
    frames[:, :, 2] = 0.1 * t * P[None, :, 0]
    return frames, sizes, corners


def author_stage(
    path,
    frames,
    sizes,
    corners,
    *,
    st="faceVarying",
    extra_mesh=False,
    xform=None,
    time_codes=None,
    tcps=30.0,
):
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(tcps)
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.Xform.Define(stage, "/World")
    x = UsdGeom.Xform.Define(stage, "/World/Obj")
    if xform is not None:
        x.AddTranslateOp().Set(Gf.Vec3d(*xform))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Obj/Shape")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(sizes.tolist()))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(corners.tolist()))
    codes = time_codes if time_codes is not None else [101.0 + k for k in range(frames.shape[0])]
    for k, tc in enumerate(codes):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frames[k].astype(np.float32)), tc)
    api = UsdGeom.PrimvarsAPI(mesh)
    if st == "faceVarying":
        pv = api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, "faceVarying")
        pv.Set(Vt.Vec2fArray.FromNumpy((np.arange(22).reshape(11, 2) / 22).astype(np.float32)))
    elif st == "vertex":
        pv = api.CreatePrimvar("UVMap", Sdf.ValueTypeNames.TexCoord2fArray, "vertex")
        pv.Set(Vt.Vec2fArray.FromNumpy(frames[0, :, :2].astype(np.float32) / 3))
    dc = mesh.CreateDisplayColorPrimvar("vertex")
    dc.Set(Vt.Vec3fArray.FromNumpy(np.linspace(0, 1, 21).reshape(7, 3).astype(np.float32)))
    for name, faces in (("wood", [0, 2]), ("steel", [1])):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
        sub = UsdGeom.Subset.CreateGeomSubset(mesh, f"sub_{name}", "face", Vt.IntArray(faces), "materialBind")
        UsdShade.MaterialBindingAPI.Apply(sub.GetPrim()).Bind(mat)
    if extra_mesh:
        other = UsdGeom.Mesh.Define(stage, "/World/Other")
        other.CreateFaceVertexCountsAttr(Vt.IntArray([3]))
        other.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2]))
        other.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.eye(3, dtype=np.float32)))
    stage.GetRootLayer().Save()
    return path


def test_read_authored_stage(tmp_path):
    frames, sizes, corners = quad_strip()
    path = author_stage(tmp_path / "anim.usda", frames, sizes, corners)
    anim = exchange.load_sequence(path, clean=False)
    np.testing.assert_allclose(anim.frames, frames, atol=1e-7)
    s = anim.surface
    np.testing.assert_array_equal(s.face_sizes, sizes)
    np.testing.assert_array_equal(s.face_corners, corners)
    np.testing.assert_allclose(s.uv[s.uv_index], np.arange(22).reshape(11, 2) / 22, atol=1e-7)
    np.testing.assert_allclose(s.colors, np.linspace(0, 1, 21).reshape(7, 3), atol=1e-7)
    assert s.statements == ((0, "o", "Obj"), (0, "usemtl", "wood"), (1, "usemtl", "steel"),
                            (2, "usemtl", "wood"))
    assert s.mtllib == (("anim.mtl",),) * 4 and b"newmtl wood" in s.materials["anim.mtl"]  # written for OBJ
    assert s.extras["objects"] == [{"name": "Obj", "mesh": "Shape", "prim": "/World/Obj/Shape",
                                    "orientation": "rightHanded", "subdivisionScheme": "catmullClark",
                                    "color_primvar": "displayColor"}]
    assert s.extras["fps"] == 30.0 and s.extras["start_frame"] == 101.0
    assert s.extras["usd"]["prim"] == "/World/Obj/Shape" and s.extras["usd"]["upAxis"] == "Z"
    assert s.extras["usd"]["materials"] == {"wood": "/World/Looks/wood", "steel": "/World/Looks/steel"}
    assert anim.names == ("anim.0001.obj", "anim.0002.obj", "anim.0003.obj", "anim.0004.obj")
    assert anim.faces.shape == (5, 3)  # fan triangles of 4 + 4 + 3


def test_vertex_uvs_world_transform_and_frame_selection(tmp_path):
    frames, sizes, corners = quad_strip(6)
    path = author_stage(tmp_path / "a.usdc", frames, sizes, corners, st="vertex", xform=(0, 0, 5))
    raw = read_raw(path, frames="1:6:2")
    np.testing.assert_allclose(raw.frames, frames[1:6:2] + [0, 0, 5], atol=1e-6)
    assert raw.numbers == (2, 4, 6) and raw.surface.extras["usd"]["time_codes"] == [102.0, 104.0, 106.0]
    assert any("world space" in n for n in raw.notices)
    np.testing.assert_array_equal(raw.surface.uv_index, corners)
    np.testing.assert_allclose(raw.surface.uv, frames[0, :, :2] / 3, atol=1e-7)


def test_several_meshes_are_one_sequence(tmp_path):
    frames, sizes, corners = quad_strip()
    path = author_stage(tmp_path / "two.usda", frames, sizes, corners, extra_mesh=True)
    raw = read_raw(path)
    assert raw.frames.shape == (4, 10, 3)  # the static mesh repeats in every frame
    np.testing.assert_allclose(raw.frames[:, 7:], np.repeat(np.eye(3)[None], 4, axis=0), atol=1e-7)
    assert [st for st in raw.surface.statements if st[1] == "o"] == [(0, "o", "Obj"), (3, "o", "Other")]
    assert read_raw(path, prim="/World/Obj/Shape").frames.shape == (4, 7, 3)
    assert read_raw(path, prim="Obj").frames.shape == (4, 7, 3)  # the object's name
    assert read_raw(path, prim="/World/Other").frames.shape == (1, 3, 3)  # static: one frame
    nope = r"no prim at /World/Nope \(meshes: /World/Obj/Shape, /World/Other\)"
    with pytest.raises(SequenceError, match=nope):
        read_raw(path, prim="/World/Nope")
    with pytest.raises(SequenceError, match="is a Xform, not a Mesh"):
        read_raw(path, prim="/World/Obj")


def test_bad_stages(tmp_path):
    (tmp_path / "junk.usda").write_text("this is not usd\n")
    with pytest.raises(SequenceError, match=r"junk\.usda: cannot open as USD"):
        read_raw(tmp_path / "junk.usda")
    stage = Usd.Stage.CreateNew(str(tmp_path / "grow.usda"))
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2]))
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.eye(3, dtype=np.float32)), 1.0)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.eye(4, 3, dtype=np.float32)), 2.0)
    stage.GetRootLayer().Save()
    with pytest.raises(
        SequenceError, match=r"grow\.usda /M \(time code 2, frame 2\): 4 points, frame 1 has 3"
    ):
        read_raw(tmp_path / "grow.usda")
    empty = Usd.Stage.CreateNew(str(tmp_path / "empty.usda"))
    UsdGeom.Xform.Define(empty, "/X")
    empty.GetRootLayer().Save()
    with pytest.raises(SequenceError, match="no Mesh prim"):
        read_raw(tmp_path / "empty.usda")
    with pytest.raises(SequenceError, match="no such file"):
        read_raw(tmp_path / "missing.usdc")


def test_missing_usd_core_names_the_extra(tmp_path, monkeypatch):
    frames, sizes, corners = quad_strip()
    path = author_stage(tmp_path / "a.usda", frames, sizes, corners)
    monkeypatch.setitem(sys.modules, "pxr", None)  # import pxr -> ImportError
    with pytest.raises(
        MissingDependencyError,
        match=r"reading \.usda needs the optional package usd-core: pip install 'meshlab-motion\[usd\]'$",
    ):
        read_raw(path)


def test_writer_output_read_by_usd_core(tmp_path):
    frames, sizes, corners = quad_strip()
    uv = np.random.default_rng(0).random((8, 2))
    uvi = np.array([0, 1, 2, 3, 1, 4, 5, 2, 4, 6, 7])
    surface = Surface(
        sizes,
        corners,
        uv=uv,
        uv_index=uvi,
        extras={"fps": 25.0, "start_frame": 10.0},
        statements=((0, "g", "body"), (0, "usemtl", "skin"), (2, "usemtl", "metal")),
    )
    from meshlab_motion.exchange import usd

    names = ["f1.obj", "f2.obj", "f3.obj", "f4.obj"]
    (out,) = usd.write_sequence(tmp_path / "o.usdc", frames, surface, names, moved=True)
    stage = Usd.Stage.Open(str(out))
    assert stage.GetTimeCodesPerSecond() == 25.0 and stage.GetFramesPerSecond() == 25.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (10.0, 13.0)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/root/mesh/mesh"))  # one object, named by default
    assert mesh.GetPointsAttr().GetTimeSamples() == [10.0, 11.0, 12.0, 13.0]
    for k in range(4):
        np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get(10.0 + k)), frames[k], atol=1e-6)
    assert list(mesh.GetFaceVertexCountsAttr().Get()) == [4, 4, 3]
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying"
    np.testing.assert_allclose(np.asarray(st.ComputeFlattened()), uv[uvi], atol=1e-6)
    subsets = {
        s.GetPrim().GetName(): list(s.GetIndicesAttr().Get())
        for s in UsdGeom.Subset.GetGeomSubsets(mesh, "face", "materialBind")
    }
    assert subsets == {"skin": [0, 1], "metal": [2]}
    sub = UsdGeom.Subset.GetGeomSubsets(mesh, "face", "materialBind")[1]
    bound = UsdShade.MaterialBindingAPI(sub.GetPrim()).ComputeBoundMaterial(
        materialPurpose=UsdShade.Tokens.allPurpose
    )[0]
    assert str(bound.GetPath()) == "/root/_materials/metal"
    # and the reader gives back what USD cannot hold natively (names, groups)
    raw = read_raw(out)
    assert raw.names == tuple(names) and raw.surface.statements == surface.statements


def test_write_refuses_overwrite_and_inputs(tmp_path):
    frames, sizes, corners = quad_strip()
    src = author_stage(tmp_path / "in.usda", frames, sizes, corners)
    anim = exchange.load_sequence(src)
    write_sequence(tmp_path / "out.usda", anim)
    with pytest.raises(ParameterError, match="file exists"):
        write_sequence(tmp_path / "out.usda", anim)
    with pytest.raises(ParameterError, match="output is an input"):
        write_sequence(src, anim, overwrite=True, inputs=[src])
    (tmp_path / "dir.usdc").mkdir()
    with pytest.raises(ParameterError):
        write_sequence(tmp_path / "dir.usdc", anim)


def test_usd_to_usd_keeps_timing_prim_and_materials(tmp_path):
    frames, sizes, corners = quad_strip()
    src = author_stage(tmp_path / "in.usda", frames, sizes, corners)
    anim = exchange.load_sequence(src)
    write_sequence(tmp_path / "out.usdc", anim, anim.frames * 2)
    back = exchange.load_sequence(tmp_path / "out.usdc", clean=False)
    np.testing.assert_allclose(back.frames, frames * 2, atol=1e-6)
    x = back.surface.extras
    assert x["fps"] == 30.0 and x["usd"]["time_codes"] == [101.0, 102.0, 103.0, 104.0]
    assert x["usd"]["prim"] == "/World/Obj/Shape" and x["usd"]["upAxis"] == "Z"
    assert back.surface.statements == anim.surface.statements
    assert x["usd"]["materials"] == {"wood": "/World/Looks/wood", "steel": "/World/Looks/steel"}
    np.testing.assert_allclose(back.surface.colors, anim.surface.colors, atol=1e-7)
    assert back.names == anim.names


def test_obj_usd_mmc_usd_obj_triangles(tmp_path):
    """Triangle OBJ frames -> USD -> .mmc -> USD -> OBJ: names and faces kept, positions within the error."""
    from meshlab_motion import codec, method

    V, faces = grid(6, 5)
    F = 6
    frames = np.repeat(V[None], F, axis=0)
    frames[:, :, 2] = np.sin(np.arange(F)[:, None] * 0.5 + V[None, :, 0])
    names = [f"pose_{k:02d}.obj" for k in range(F)]
    exchange.write_obj_sequence(tmp_path / "objs", frames, faces, names)
    anim = exchange.load_sequence(tmp_path / "objs")
    write_sequence(tmp_path / "a.usdc", anim)
    a2 = exchange.load_sequence(tmp_path / "a.usdc")
    assert a2.names == tuple(names)
    data = codec.encode_animation(a2, method.Params(clusters=1, segments=1), EncodeOptions(quality=12))
    dec = codec.decode_bytes(data).animation
    assert dec.names == tuple(names)
    write_sequence(tmp_path / "b.usda", dec)
    a3 = exchange.load_sequence(tmp_path / "b.usda")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_sequence(tmp_path / "back", a3)
    out = exchange.load_sequence(tmp_path / "back", clean=False)
    assert out.names == tuple(names)
    np.testing.assert_array_equal(out.faces, faces)
    assert np.abs(out.frames - frames).max() < 0.01 * np.ptp(frames.reshape(-1, 3), axis=0).max()


def test_obj_usd_mmc_usd_obj_polygons_and_uvs(tmp_path):
    from meshlab_motion import codec, method

    frames, sizes, corners = quad_strip(5)
    objs = tmp_path / "objs"
    objs.mkdir()
    uv_lines = "".join(f"vt {u:.6g} {v:.6g}\n" for u, v in frames[0, :, :2] / 3)
    face_lines = "usemtl wood\nf 1/1 2/2 5/5 4/4\nusemtl steel\nf 2/2 3/3 6/6 5/5\nf 3/3 7/7 6/6\n"
    for k in range(5):
        v = "".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in frames[k])
        (objs / f"s{k + 1}.obj").write_text("g strip\n" + v + uv_lines + face_lines)
    anim = exchange.load_sequence(objs)
    write_sequence(tmp_path / "a.usda", anim)
    a2 = exchange.load_sequence(tmp_path / "a.usda")
    dec = codec.decode_bytes(codec.encode_animation(a2, method.Params(clusters=1, segments=1))).animation
    write_sequence(tmp_path / "b.usdc", dec)
    a3 = exchange.load_sequence(tmp_path / "b.usdc")
    write_sequence(tmp_path / "back", a3)
    back = exchange.load_sequence(tmp_path / "back", clean=False)
    assert back.names == anim.names
    np.testing.assert_array_equal(back.surface.face_sizes, sizes)
    np.testing.assert_array_equal(back.surface.face_corners, corners)
    uv_range = np.ptp(anim.surface.uv, axis=0).max()  # the .mmc keeps UVs within 1/8192 of their range
    np.testing.assert_allclose(
        back.surface.uv[back.surface.uv_index], anim.surface.uv[anim.surface.uv_index], atol=uv_range / 8192
    )
    assert [s for s in back.surface.statements] == [s for s in anim.surface.statements]


def test_mtl_materials_become_preview_surfaces(tmp_path):
    """.mtl definitions become UsdPreviewSurface shaders (base colour, roughness, metallic, texture);
    one material on a whole object is bound to the mesh, as Blender binds it."""
    from meshlab_motion.exchange import usd

    frames, sizes, corners = quad_strip(4)
    mtl = b"newmtl m\nKd 0.9 0.7 0.6\nPr 0.25\nPm 1\nmap_Kd tex/a b.png\nd 0.5\n"
    surface = Surface(sizes, corners, statements=((0, "usemtl", "m"),), materials={"x.mtl": mtl},
                      mtllib=(("x.mtl",),) * 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing is dropped
        usd.write_sequence(tmp_path / "m.usda", frames, surface, [f"{k}.obj" for k in range(4)])
    stage = Usd.Stage.Open(str(tmp_path / "m.usda"))
    mesh = stage.GetPrimAtPath("/root/mesh/mesh")
    mat = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()[0]
    assert str(mat.GetPath()) == "/root/_materials/m"
    shader = mat.ComputeSurfaceSource()[0]
    assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
    assert shader.GetInput("roughness").Get() == 0.25 and shader.GetInput("metallic").Get() == 1.0
    assert shader.GetInput("opacity").Get() == 0.5
    tex = shader.GetInput("diffuseColor").GetConnectedSources()[0][0].source
    assert tex.GetPrim().GetAttribute("inputs:file").Get().path == "tex/a b.png"
    back = read_raw(tmp_path / "m.usda")
    assert back.surface.materials == {"x.mtl": mtl} and back.surface.mtllib == surface.mtllib
