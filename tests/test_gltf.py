"""glTF morph-target animations: the writer's output read by pygltflib and decoded here independently
(GLB chunks + accessors by hand), spec constraints, round trips, foreign files (built with pygltflib)."""

from __future__ import annotations

import dataclasses
import json
import struct
import sys
import warnings

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import exchange
from meshlab_motion.errors import MissingDependencyError, ParameterError, SequenceError
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.write import write_sequence
from meshlab_motion.sequence import Surface, recompute_normals

pygltflib = pytest.importorskip(
    "pygltflib", reason="pygltflib not installed (pip install 'meshlab-motion[gltf]')"
)


def quad_anim(n_frames=5):
    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0], [3, 0.5, 0]], float)
    sizes = np.array([4, 4, 3])
    corners = np.array([0, 1, 4, 3, 1, 2, 5, 4, 2, 6, 5])
    frames = np.repeat(P[None], n_frames, axis=0)
    frames[:, :, 2] = 0.1 * np.arange(n_frames)[:, None] * P[None, :, 0]
    # a UV seam: vertex 1 and 4 have different UVs in the first and second quad
    uv = np.array([[0, 0], [0.5, 0], [0, 1], [0.5, 1], [0.6, 0], [1, 0], [1, 1], [0.6, 1], [1, 0.5]], float)
    uvi = np.array([0, 1, 3, 2, 4, 5, 6, 7, 5, 8, 6])
    surface = Surface(
        sizes,
        corners,
        uv=uv,
        uv_index=uvi,
        extras={"fps": 12.0},
        statements=((0, "usemtl", "skin"), (1, "usemtl", "cloth"), (2, "usemtl", "skin")),
        materials={"m.mtl": b"newmtl skin\nKd 0.8 0.6 0.5\nnewmtl cloth\nKd 0 0 1\n"},
    )
    return frames, surface


def parse_glb(data: bytes):
    """(json dict, bin chunk) of a GLB, by the spec's layout (independent of pygltflib)."""
    magic, version, length = struct.unpack_from("<4sII", data)
    assert magic == b"glTF" and version == 2 and length == len(data)
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A
    doc = json.loads(data[20 : 20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942 and (20 + jlen + 8) % 4 == 0
    return doc, data[28 + jlen : 28 + jlen + blen]


def accessor(doc, blob, i):
    a = doc["accessors"][i]
    v = doc["bufferViews"][a["bufferView"]]
    n = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[a["type"]]
    dt = {5126: "<f4", 5125: "<u4"}[a["componentType"]]
    off = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    assert off % 4 == 0 and "byteStride" not in v
    return np.frombuffer(blob, dtype=dt, count=a["count"] * n, offset=off).reshape(a["count"], n)


def test_glb_layout_and_playback_by_hand(tmp_path):
    frames, surface = quad_anim()
    from meshlab_motion.exchange import gltf

    names = [f"f{k}.obj" for k in range(5)]
    with pytest.warns(UserWarning, match=r"3 polygons are stored as fan triangles"):
        (out,) = gltf.write_sequence(tmp_path / "a.glb", frames, surface, names, moved=False)
    doc, blob = parse_glb(out.read_bytes())
    assert doc["asset"]["version"] == "2.0"
    (mesh,) = doc["meshes"]
    assert mesh["extras"]["targetNames"] == names[1:]
    assert [p["material"] for p in mesh["primitives"]] == [0, 1]
    assert [m["name"] for m in doc["materials"]] == ["skin", "cloth"]
    assert doc["materials"][1]["pbrMetallicRoughness"]["baseColorFactor"] == [0.0, 0.0, 1.0, 1.0]
    pbr = doc["materials"][0]["pbrMetallicRoughness"]
    np.testing.assert_allclose(pbr["baseColorFactor"], [0.8, 0.6, 0.5, 1])
    assert [n["name"] for n in doc["nodes"]] == ["mesh"]  # no o statement: one object, named by default
    prim = mesh["primitives"][0]
    pos = accessor(doc, blob, prim["attributes"]["POSITION"])
    acc = doc["accessors"][prim["attributes"]["POSITION"]]
    np.testing.assert_allclose(acc["min"], pos.min(axis=0)) and np.testing.assert_allclose(
        acc["max"], pos.max(axis=0)
    )
    assert pos.shape[0] == 9  # 7 vertices, 2 of them split at the UV seam
    assert len(prim["targets"]) == 4 and all(p["targets"] == prim["targets"] for p in mesh["primitives"])
    for t in prim["targets"]:
        ta = doc["accessors"][t["POSITION"]]
        assert "min" in ta and "max" in ta
    (anim,) = doc["animations"]
    s = anim["samplers"][0]
    assert s["interpolation"] == "LINEAR" and anim["channels"][0]["target"] == {"node": 0, "path": "weights"}
    times = accessor(doc, blob, s["input"]).ravel()
    np.testing.assert_allclose(times, (1 + np.arange(5)) / 12.0, rtol=1e-6)  # Blender's frame = t * fps
    w = accessor(doc, blob, s["output"]).reshape(5, 4)
    # what a player shows at key k: base + sum_j w_kj * target_j, then through the triangles
    targets = np.stack([accessor(doc, blob, t["POSITION"]) for t in prim["targets"]])
    shown = pos[None] + np.einsum("kt,tnd->knd", w, targets)
    idx = np.concatenate([accessor(doc, blob, p["indices"]).ravel() for p in mesh["primitives"]])
    tri_pos = shown[:, idx]
    uv = accessor(doc, blob, prim["attributes"]["TEXCOORD_0"])
    from meshlab_motion.sequence import fan_triangulate

    ref_tri, _ = fan_triangulate(surface.face_sizes, surface.face_corners)
    ref_uv_tri, _ = fan_triangulate(surface.face_sizes, surface.uv_index)
    order = np.array([0, 1, 4, 2, 3])  # skin triangles (quad 1, triangle) then cloth (quad 2)
    np.testing.assert_allclose(tri_pos, frames[:, ref_tri[order].ravel()], atol=1e-6)
    np.testing.assert_allclose(uv[idx] * [1, -1] + [0, 1], surface.uv[ref_uv_tri[order].ravel()], atol=1e-7)


def test_round_trip_restores_polygons_uvs_names(tmp_path):
    frames, surface = quad_anim()
    from meshlab_motion.exchange import gltf

    names = [f"f{k}.obj" for k in range(5)]
    for suffix in (".glb", ".gltf"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gltf.write_sequence(tmp_path / f"a{suffix}", frames, surface, names, moved=False)
        raw = read_raw(tmp_path / f"a{suffix}")
        np.testing.assert_allclose(raw.frames, frames, atol=1e-6)
        s = raw.surface
        np.testing.assert_array_equal(s.face_sizes, surface.face_sizes)
        np.testing.assert_array_equal(s.face_corners, surface.face_corners)
        np.testing.assert_allclose(s.uv[s.uv_index], surface.uv[surface.uv_index], atol=1e-7)
        assert s.statements == surface.statements and s.materials == surface.materials
        assert raw.names == tuple(names) and s.extras["fps"] == 12.0
    sel = read_raw(tmp_path / "a.glb", frames="2:5")
    np.testing.assert_allclose(sel.frames, frames[2:5], atol=1e-6)
    assert sel.names == tuple(names[2:5]) and sel.numbers == (3, 4, 5)


def test_pygltflib_reads_the_gltf_text_file(tmp_path):
    frames, surface = quad_anim()
    from meshlab_motion.exchange import gltf

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gltf.write_sequence(tmp_path / "a.gltf", frames, surface, list("abcde"), moved=True)
    doc = pygltflib.GLTF2().load(str(tmp_path / "a.gltf"))
    assert doc.buffers[0].uri.startswith("data:application/octet-stream;base64,")
    assert (
        len(doc.meshes[0].primitives[0].targets) == 4
        and doc.animations[0].channels[0].target.path == "weights"
    )


def foreign_glb(path, *, with_animation=True, cubic=False, two_meshes=False, second_node=False):
    """A glTF as another tool would write it: a triangle, two morph targets, a weights animation
    (``two_meshes``: a second mesh, shown by a second node ``Other`` at x = 5 with ``second_node``)."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    T = np.array([[[0, 0, 1], [0, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 2], [0, 0, 0]]], np.float32)
    idx = np.array([0, 1, 2], np.uint16)
    times = np.array([0.0, 0.5, 1.0], np.float32)
    w = np.array([[0, 0], [1, 0], [0.5, 0.5]], np.float32)
    if cubic:
        w = np.stack([np.zeros_like(w), w, np.zeros_like(w)], axis=1)
    parts = [
        V.tobytes(),
        T[0].tobytes(),
        T[1].tobytes(),
        idx.tobytes() + b"\0\0",
        times.tobytes(),
        w.tobytes(),
    ]
    offs = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).tolist()
    blob = b"".join(parts)
    g = pygltflib
    views = [g.BufferView(buffer=0, byteOffset=offs[i], byteLength=len(parts[i])) for i in range(6)]
    acc = [
        g.Accessor(bufferView=0, componentType=5126, count=3, type="VEC3", min=[0, 0, 0], max=[1, 1, 0]),
        g.Accessor(bufferView=1, componentType=5126, count=3, type="VEC3", min=[0, 0, 0], max=[0, 0, 1]),
        g.Accessor(bufferView=2, componentType=5126, count=3, type="VEC3", min=[0, 0, 0], max=[0, 0, 2]),
        g.Accessor(bufferView=3, componentType=5123, count=3, type="SCALAR"),
        g.Accessor(bufferView=4, componentType=5126, count=3, type="SCALAR", min=[0], max=[1]),
        g.Accessor(bufferView=5, componentType=5126, count=w.size, type="SCALAR"),
    ]
    prim = g.Primitive(
        attributes=g.Attributes(POSITION=0),
        indices=3,
        targets=[g.Attributes(POSITION=1), g.Attributes(POSITION=2)],
    )
    meshes = [g.Mesh(name="Tri", primitives=[prim])]
    if two_meshes:
        meshes.append(
            g.Mesh(name="Other", primitives=[g.Primitive(attributes=g.Attributes(POSITION=0), indices=3)])
        )
    anims = []
    if with_animation:
        anims = [
            g.Animation(
                samplers=[
                    g.AnimationSampler(input=4, output=5, interpolation="CUBICSPLINE" if cubic else "LINEAR")
                ],
                channels=[
                    g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))
                ],
            )
        ]
    nodes = [g.Node(mesh=0)]
    if second_node:
        nodes.append(g.Node(name="Other", mesh=1, translation=[5, 0, 0]))
    doc = g.GLTF2(
        scene=0,
        scenes=[g.Scene(nodes=list(range(len(nodes))))],
        nodes=nodes,
        meshes=meshes,
        accessors=acc,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
        animations=anims,
    )
    doc.set_binary_blob(blob)
    doc.save(str(path))
    return V.astype(float), T.astype(float)


@pytest.mark.parametrize("cubic", [False, True])
def test_foreign_morph_animation(tmp_path, cubic):
    V, T = foreign_glb(tmp_path / "f.glb", cubic=cubic)
    w = np.array([[0, 0], [1, 0], [0.5, 0.5]])
    raw = read_raw(tmp_path / "f.glb")
    np.testing.assert_allclose(raw.frames, V[None] + np.einsum("kt,tnd->knd", w, T), atol=1e-7)
    assert raw.names == ("f.0001.obj", "f.0002.obj", "f.0003.obj")
    assert raw.surface.extras["fps"] == 2.0 and raw.surface.extras["gltf"]["mesh"] == "Tri"
    np.testing.assert_array_equal(raw.surface.face_corners, [0, 1, 2])


def test_foreign_without_animation_and_several_meshes(tmp_path):
    V, T = foreign_glb(tmp_path / "s.glb", with_animation=False)
    raw = read_raw(tmp_path / "s.glb")
    np.testing.assert_allclose(raw.frames, np.stack([V, V + T[0], V + T[1]]), atol=1e-7)
    assert any("no weights animation" in n for n in raw.notices)
    # a second mesh no node shows is not read; a second node makes it a second object
    foreign_glb(tmp_path / "lib.glb", two_meshes=True)
    assert read_raw(tmp_path / "lib.glb").frames.shape == (3, 3, 3)
    foreign_glb(tmp_path / "two.glb", two_meshes=True, second_node=True)
    raw = read_raw(tmp_path / "two.glb")
    assert raw.frames.shape == (3, 6, 3)
    assert [st for st in raw.surface.statements if st[1] == "o"] == [(0, "o", "Tri"), (1, "o", "Other")]
    np.testing.assert_allclose(raw.frames[:, 3:], np.repeat(V[None] + [5, 0, 0], 3, axis=0), atol=1e-6)
    assert read_raw(tmp_path / "two.glb", prim="Tri").frames.shape == (3, 3, 3)
    assert read_raw(tmp_path / "two.glb", prim="Other").frames.shape == (1, 3, 3)  # by node name: static
    with pytest.raises(SequenceError, match=r"no node or mesh named Nope \(objects: Tri, Other\)"):
        read_raw(tmp_path / "two.glb", prim="Nope")


def rotation_z(deg):
    a = np.radians(deg) / 2
    return np.stack([np.zeros_like(a), np.zeros_like(a), np.sin(a), np.cos(a)], axis=-1)


def rig_glb(path, interpolation="LINEAR"):
    """A skinned bar (two joints: the second a child of the first, 1 unit along x, turning about z)
    under a translated root node, its root also moved by a translation channel; keys at 0, 0.5, 1 s.

    Returns ``(rest (4, 3), weight of each joint per vertex (4, 2), key times, joint-2 angles at the
    keys (deg), root translations at the keys)``.
    """
    g = pygltflib
    rest = np.array([[0, 0, 0], [0.5, 0, 0], [1.5, 0, 0], [2, 0, 0]], np.float32)
    joints = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]], np.uint8)
    weights = np.array([[1, 0, 0, 0], [0.5, 0.5, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]], np.float32)
    ibm = np.stack([np.eye(4), np.eye(4)]).astype(np.float32)
    ibm[1, 3, 0] = -1.0  # column-major: the inverse of "translate by x = 1" (joint 2's bind pose)
    idx = np.array([0, 1, 1, 0, 1, 2, 2, 1, 3], np.uint16)  # degenerate on purpose: 3 "triangles"
    times = np.array([0.0, 0.5, 1.0], np.float32)
    angles = np.array([0.0, 90.0, 45.0])
    q = rotation_z(angles).astype(np.float32)
    tr = np.array([[0, 0, 0], [0, 1, 0], [0, 1, 2]], np.float32)
    if interpolation == "CUBICSPLINE":  # zero tangents: in-tangent, value, out-tangent per key
        q = np.stack([np.zeros_like(q), q, np.zeros_like(q)], axis=1).reshape(-1, 4)
        tr = np.stack([np.zeros_like(tr), tr, np.zeros_like(tr)], axis=1).reshape(-1, 3)
    parts = [rest.tobytes(), joints.tobytes(), weights.tobytes(), ibm.tobytes(), idx.tobytes() + b"\0\0",
             times.tobytes(), q.tobytes(), tr.tobytes()]
    offs = np.concatenate([[0], np.cumsum([len(x) for x in parts])]).tolist()
    views = [g.BufferView(buffer=0, byteOffset=offs[i], byteLength=len(parts[i])) for i in range(len(parts))]
    acc = [
        g.Accessor(bufferView=0, componentType=5126, count=4, type="VEC3", min=[0, 0, 0], max=[2, 0, 0]),
        g.Accessor(bufferView=1, componentType=5121, count=4, type="VEC4"),
        g.Accessor(bufferView=2, componentType=5126, count=4, type="VEC4"),
        g.Accessor(bufferView=3, componentType=5126, count=2, type="MAT4"),
        g.Accessor(bufferView=4, componentType=5123, count=9, type="SCALAR"),
        g.Accessor(bufferView=5, componentType=5126, count=3, type="SCALAR", min=[0], max=[1]),
        g.Accessor(bufferView=6, componentType=5126, count=len(q), type="VEC4"),
        g.Accessor(bufferView=7, componentType=5126, count=len(tr), type="VEC3"),
    ]
    prim = g.Primitive(attributes=g.Attributes(POSITION=0, JOINTS_0=1, WEIGHTS_0=2), indices=4)
    nodes = [g.Node(name="Top", children=[1], translation=[10, 0, 0]),
             g.Node(name="Root", children=[2, 4], translation=[7, 7, 7]),  # replaced by its channel
             g.Node(name="J1", children=[3]), g.Node(name="J2", translation=[1, 0, 0]),
             g.Node(name="Bar", mesh=0, skin=0, translation=[100, 0, 0])]  # ignored: skinned
    anim = g.Animation(name="Bend", samplers=[
        g.AnimationSampler(input=5, output=6, interpolation=interpolation),
        g.AnimationSampler(input=5, output=7, interpolation=interpolation)], channels=[
        g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=3, path="rotation")),
        g.AnimationChannel(sampler=1, target=g.AnimationChannelTarget(node=1, path="translation"))])
    doc = g.GLTF2(scene=0, scenes=[g.Scene(nodes=[0])], nodes=nodes,
                  skins=[g.Skin(joints=[2, 3], inverseBindMatrices=3, name="Arm")],
                  meshes=[g.Mesh(name="BarMesh", primitives=[prim])], accessors=acc, bufferViews=views,
                  buffers=[g.Buffer(byteLength=offs[-1])], animations=[anim])
    doc.set_binary_blob(b"".join(parts))
    doc.save(str(path))
    per_joint = np.zeros((4, 2))
    np.add.at(per_joint, (np.repeat(np.arange(4), 4), joints.ravel()), weights.ravel())
    return rest.astype(float), per_joint, times.astype(float), angles, tr.astype(float)


def skinned_by_hand(rest, weights, angle, root):
    """The bar at one time: vertex = sum_j w_j world_j inv(bind_j) rest, by plain trigonometry."""
    a = np.radians(angle)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    j1 = rest  # joint 1 at the origin, never turned
    j2 = (rest - [1, 0, 0]) @ rot.T + [1, 0, 0]
    return weights[:, :1] * j1 + weights[:, 1:2] * j2 + [10, 0, 0] + root


@pytest.mark.parametrize("interpolation", ["LINEAR", "STEP", "CUBICSPLINE"])
def test_skinned_and_node_animated_glb(tmp_path, interpolation):
    """Skins, node animation over the hierarchy, world space, each interpolation; the skinned node's
    own transform is not applied (the specification's rule)."""
    rest, w, times, angles, tr = rig_glb(tmp_path / "rig.glb", interpolation)
    raw = read_raw(tmp_path / "rig.glb")
    assert raw.frames.shape == (3, 4, 3)  # keys every 0.5 s: sparse, so the frames are the keys
    roots = tr[1::3] if interpolation == "CUBICSPLINE" else tr
    for k in range(3):
        np.testing.assert_allclose(raw.frames[k], skinned_by_hand(rest, w, angles[k], roots[k]), atol=1e-6)
    assert raw.surface.extras["fps"] == 2.0
    (notice,) = raw.notices
    assert notice == ("rig.glb: evaluated 1 object (Bar); skin Arm (2 joints); node rotation/translation "
                      "animation (Bend) in world space: 3 frames at 2 fps")


def test_samplers_between_keys():
    """What a player shows between keys: slerp for rotations (not a normalized lerp), STEP holds,
    CUBICSPLINE is the Hermite spline with tangents scaled by the key interval, ends are held."""
    from meshlab_motion.exchange import gltf_scene

    q = rotation_z(np.array([0.0, 90.0]))
    mid = gltf_scene.sample([0, 1], q, "LINEAR", [0.25], rotation=True)
    np.testing.assert_allclose(mid, rotation_z(np.array([22.5])), atol=1e-12)
    np.testing.assert_allclose(gltf_scene.sample([0, 1], q, "STEP", [0.99, 1.0]), q, atol=1e-12)
    cubic = np.array([[0.0], [0.0], [2.0], [2.0], [1.0], [0.0]])  # in, value, out per key
    # p(1/2) = h00 * 0 + h10 * dt * 2 + h01 * 1 + h11 * dt * 2, dt = 2: 0.125*4 + 0.5 - 0.125*4
    np.testing.assert_allclose(gltf_scene.sample([0, 2], cubic, "CUBICSPLINE", [1.0]), [[0.5]])
    np.testing.assert_allclose(gltf_scene.sample([0, 1], q, "LINEAR", [-1.0, 2.0], rotation=True), q)
    with pytest.raises(SequenceError, match="4 values"):
        gltf_scene.sample([0, 1], cubic[:4], "CUBICSPLINE", [0.5])


def test_dense_keys_are_frames_on_their_grid():
    from meshlab_motion.exchange.gltf_scene import frame_times

    t, fps = frame_times([np.arange(1, 13) / 24, np.array([1, 12]) / 24])  # LINEAR 12 keys, STEP 2
    np.testing.assert_allclose(t, np.arange(1, 13) / 24)
    assert fps == 24.0
    t, fps = frame_times([np.array([1, 2, 12], np.float32) / np.float32(24)])  # a gap: filled
    assert t.size == 12 and fps == 24.0
    t, fps = frame_times([np.array([0.0, 0.3, 1.0])])  # irregular: the keys
    np.testing.assert_allclose(t, [0.0, 0.3, 1.0])
    assert fps is None


def seam_glb(path):
    """A foreign glb: a 3 x 2 triangle strip whose middle column is split into two copies with other UVs
    (a seam, as every exporter writes it), smooth normals, frames as one-hot morph targets bending it.

    Returns ``(frames (F, 6, 3), faces (4, 3))`` of the strip without the copies.
    """
    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    faces = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    frames = np.repeat(P[None], 4, axis=0)
    frames[:, :, 2] = 0.4 * np.arange(4)[:, None] * (P[None, :, 0] - 1.0) ** 2
    copy_of = np.array([0, 1, 3, 4, 1, 2, 4, 5])  # glTF vertex -> strip vertex; 4, 6 copy 1, 4
    tri = np.array([[0, 1, 3], [0, 3, 2], [4, 5, 7], [4, 7, 6]], np.uint16)
    uv = np.array([[0, 0], [0.4, 0], [0, 1], [0.4, 1], [0.6, 0], [1, 0], [0.6, 1], [1, 1]], np.float32)
    G = frames[:, copy_of].astype(np.float32)
    nrm = np.tile(np.float32([0, 0, 1]), (8, 1))
    times = np.arange(4, dtype=np.float32) / 24
    w = np.eye(4, dtype=np.float32)[:, 1:]  # key k: target k - 1 (frame k) one-hot; key 0 the base
    parts = [G[0].tobytes(), nrm.tobytes(), uv.tobytes(), tri.tobytes()] + [
        (G[k] - G[0]).tobytes() for k in (1, 2, 3)
    ] + [times.tobytes(), w.tobytes()]
    offs = np.concatenate([[0], np.cumsum([len(x) for x in parts])]).tolist()
    g = pygltflib
    views = [g.BufferView(buffer=0, byteOffset=offs[i], byteLength=len(parts[i])) for i in range(len(parts))]
    lo, hi = G.reshape(-1, 3).min(0).tolist(), G.reshape(-1, 3).max(0).tolist()
    acc = [
        g.Accessor(bufferView=0, componentType=5126, count=8, type="VEC3", min=lo, max=hi),
        g.Accessor(bufferView=1, componentType=5126, count=8, type="VEC3"),
        g.Accessor(bufferView=2, componentType=5126, count=8, type="VEC2"),
        g.Accessor(bufferView=3, componentType=5123, count=12, type="SCALAR"),
    ]
    acc += [g.Accessor(bufferView=4 + j, componentType=5126, count=8, type="VEC3") for j in range(3)]
    acc += [
        g.Accessor(bufferView=7, componentType=5126, count=4, type="SCALAR", min=[0], max=[float(times[-1])]),
        g.Accessor(bufferView=8, componentType=5126, count=12, type="SCALAR"),
    ]
    prim = g.Primitive(attributes=g.Attributes(POSITION=0, NORMAL=1, TEXCOORD_0=2), indices=3,
                       targets=[g.Attributes(POSITION=4 + j) for j in range(3)])
    anim = g.Animation(samplers=[g.AnimationSampler(input=7, output=8)],
                       channels=[g.AnimationChannel(sampler=0,
                                                    target=g.AnimationChannelTarget(node=0, path="weights"))])
    doc = g.GLTF2(scene=0, scenes=[g.Scene(nodes=[0])], nodes=[g.Node(mesh=0)],
                  meshes=[g.Mesh(name="Strip", primitives=[prim])], accessors=acc, bufferViews=views,
                  buffers=[g.Buffer(byteLength=offs[-1])], animations=[anim])
    doc.set_binary_blob(b"".join(parts))
    doc.save(str(path))
    return frames.astype(np.float32).astype(float), faces


def test_foreign_seam_copies_share_their_normal(tmp_path):
    """Copies of a vertex split at a UV seam share one normal: recomputed from the faces on both sides
    (before, each side's copy got its own side's average: a shading crease along every seam)."""
    frames, faces = seam_glb(tmp_path / "seam.glb")
    raw = read_raw(tmp_path / "seam.glb")
    np.testing.assert_allclose(raw.frames[:, [0, 1, 5, 2, 3, 7]], frames, atol=1e-6)
    s = raw.surface
    assert s.normals.shape[0] == 6 and s.uv.shape[0] == 8  # 2 copies share a normal, not a UV
    anim = exchange.load_sequence(tmp_path / "seam.glb")
    assert anim.n_vertices == 6
    smooth = Surface(np.full(4, 3), faces.ravel(), normals=np.zeros((6, 3)), normal_index=faces.ravel())
    exchange.write_sequence(tmp_path / "clean", anim, layout="cleaned")
    back = exchange.load_sequence(tmp_path / "clean", clean=False)
    for k in range(4):
        text = (tmp_path / "clean" / back.names[k]).read_text().splitlines()
        vn = np.array([[float(x) for x in line.split()[1:]] for line in text if line.startswith("vn ")])
        rows = [line.split()[1:] for line in text if line.startswith("f ")]
        v_of = [[int(t.split("/")[0]) - 1 for t in r] for r in rows]
        n_of = [[int(t.split("/")[2]) - 1 for t in r] for r in rows]
        want = recompute_normals(back.frames[k], dataclasses.replace(
            smooth, face_corners=np.array(v_of).ravel(), normal_index=np.array(v_of).ravel()))
        np.testing.assert_allclose(vn[np.array(n_of).ravel()], want[np.array(v_of).ravel()], atol=1e-6)


def test_bad_files_and_missing_library(tmp_path, monkeypatch):
    (tmp_path / "junk.glb").write_bytes(b"glTF\x02\0\0\0garbage")
    with pytest.raises(SequenceError, match=r"junk\.glb: cannot read as glTF"):
        read_raw(tmp_path / "junk.glb")
    foreign_glb(tmp_path / "ok.glb")
    monkeypatch.setitem(sys.modules, "pygltflib", None)
    with pytest.raises(MissingDependencyError, match=r"optional package pygltflib.*meshlab-motion\[gltf\]"):
        read_raw(tmp_path / "ok.glb")


def test_obj_frames_to_glb_and_back_through_write_sequence(tmp_path):
    V, faces = grid(5, 4)
    F = 4
    frames = np.repeat(V[None], F, axis=0)
    frames[:, :, 2] = np.cos(np.arange(F)[:, None] + V[None, :, 1])
    exchange.write_obj_sequence(tmp_path / "objs", frames, faces, [f"{k:04d}.obj" for k in range(1, F + 1)])
    anim = exchange.load_sequence(tmp_path / "objs")
    written = write_sequence(tmp_path / "a.glb", anim, anim.frames * 2, inputs=[tmp_path / "objs"])
    assert written == [(tmp_path / "a.glb").resolve()]
    back = exchange.load_sequence(tmp_path / "a.glb")
    np.testing.assert_allclose(back.frames, frames * 2, atol=1e-5)
    np.testing.assert_array_equal(back.faces, faces)
    assert back.names == anim.names
    with pytest.raises(ParameterError, match="file exists"):
        write_sequence(tmp_path / "a.glb", anim)


def test_unreferenced_vertices_survive(tmp_path):
    from meshlab_motion.exchange import gltf

    frames, surface = quad_anim()
    frames = np.concatenate([frames, np.full((5, 1, 3), 7.0)], axis=1)  # vertex 8: in no face
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gltf.write_sequence(tmp_path / "u.glb", frames, surface, list("abcde"), moved=False)
    raw = read_raw(tmp_path / "u.glb")
    np.testing.assert_allclose(raw.frames, frames, atol=1e-6)
