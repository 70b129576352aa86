"""Blender 5.0.1 scenes as a technical artist exports them (issue 18), read by every reader and compared
with Blender's own evaluated world-space meshes.

``tests/data/blender-scenes/`` is made by ``samples/blender_export.py scenes`` (Blender's USD, glTF,
Alembic and OBJ exporters at their defaults, animation ticked): ``rig`` (an arm skinned to a two-bone
armature whose object moves, beside a cube prop moved by its transform; UsdSkel in USD, a skin in
glTF), ``face`` (two animated shape keys: UsdSkel blend shapes, glTF morph targets), ``panel`` (n-gons,
a point colour attribute, a Simple Deform and a Weighted Normal modifier: custom normals) and ``mover``
(a torus moved only by its node transform under a turning parent). Each scene's ``truth.npz`` holds
Blender's evaluated mesh per object and frame (``depsgraph`` positions in world space, corner normals,
colours), taken from Blender's data, not from the files.

Not compared: ``panel.glb``. Blender's glTF exporter at its defaults does not apply modifiers ("Apply
Modifiers" off), so the file holds the undeformed panel and its rotation only; it is read as such.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from meshlab_motion import exchange
from meshlab_motion.errors import DroppedDataWarning, LoadNotice
from meshlab_motion.exchange.materials import parse_mtl
from meshlab_motion.exchange.onefile import object_runs, split_objects
from meshlab_motion.exchange.write import Z_TO_Y_UP
from meshlab_motion.sequence import normal_angles, recompute_normals

DATA = Path(__file__).resolve().parent / "data" / "blender-scenes"
MANIFEST = json.loads((DATA / "manifest.json").read_text())
TOL = 1e-5  # positions: within 1e-5 of the scene's bounding-box diagonal, every frame
YUP = Z_TO_Y_UP  # Blender (x, y, z) -> (x, z, -y): the glTF, Alembic and OBJ exporters' coordinates
FORMATS = ("usdc", "glb", "abc", "obj")
CASES = [(s, f) for s in MANIFEST["scenes"] for f in FORMATS if (s, f) != ("panel", "glb")]


def source(scene: str, fmt: str) -> Path:
    return DATA / scene / ("obj" if fmt == "obj" else f"{scene}.{fmt}")


def truth(scene: str, fmt: str) -> dict:
    """``{object: (F, N, 3) positions}`` in the file's coordinates (USD keeps Blender's Z up)."""
    t = np.load(DATA / scene / "truth.npz")
    out = {}
    for o in MANIFEST["scenes"][scene]["objects"]:
        p = t[f"{o['name']}.positions"].astype(np.float64)
        out[o["name"]] = p if fmt == "usdc" else p @ YUP.T
    return out


def load(path: Path, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        anim = exchange.load_sequence(path, clean=False, **kw)
    return anim, caught


def matched(X: np.ndarray, T: np.ndarray) -> np.ndarray:
    """For each of our vertices ``X (F, n, 3)`` the Blender vertex of ``T (F, N, 3)`` with the nearest
    trajectory (glTF splits vertices at seams, so counts differ); every Blender vertex must be hit."""
    tree = cKDTree(T.transpose(1, 0, 2).reshape(T.shape[1], -1))
    _, idx = tree.query(X.transpose(1, 0, 2).reshape(X.shape[1], -1))
    assert np.unique(idx).size == T.shape[1], "some of Blender's vertices have no counterpart"
    return idx


def scene_diagonal(tr: dict) -> float:
    allp = np.concatenate([p.reshape(-1, 3) for p in tr.values()])
    return float(np.linalg.norm(allp.max(0) - allp.min(0)))


@pytest.mark.parametrize(("scene", "fmt"), CASES)
def test_every_frame_matches_blenders_evaluated_mesh(scene, fmt):
    anim, caught = load(source(scene, fmt))
    tr = truth(scene, fmt)
    want = MANIFEST["scenes"][scene]
    assert anim.n_frames == want["frames"]
    diag = scene_diagonal(tr)
    objects = split_objects(anim.surface, anim.frames.shape[1])
    assert sorted(o.name for o in objects) == sorted(tr)  # every object, by its Blender name
    for o in objects:
        X, T = anim.frames[:, o.vertices], tr[o.name]
        err = np.linalg.norm(X - T[:, matched(X, T)], axis=2).max(axis=1)  # per frame
        assert err.max() <= TOL * diag, f"{o.name}: {err.max() / diag:.2e} of the diagonal"
    # what was evaluated is said in one notice
    notices = [str(w.message) for w in caught if issubclass(w.category, LoadNotice)]
    if fmt == "usdc" and scene == "rig":
        assert any("UsdSkel" in n and "2 joints" in n and "12 frames at 24 fps" in n for n in notices)
    if fmt == "usdc" and scene == "face":
        assert any("2 blend shapes (Blink, Smile)" in n and "10 frames at 24 fps" in n for n in notices)
    if fmt == "glb" and scene in ("rig", "mover"):
        assert any("world space" in n and f"{want['frames']} frames at 24 fps" in n for n in notices)
    if fmt == "glb" and scene == "rig":
        assert any("skin Rig (2 joints)" in n for n in notices)


@pytest.mark.parametrize(("scene", "fmt"), [c for c in CASES if c[1] != "abc"])
def test_materials_and_names_per_object(scene, fmt):
    """Each object's material by name, and its base colour (what Blender's exporter wrote: a textured
    base colour is white in USD and glTF, Blender's 0.8 grey in its .mtl)."""
    anim, _ = load(source(scene, fmt))
    s = anim.surface
    mats = parse_mtl(s.materials.values())
    runs = object_runs(s)
    usemtl = [(int(n), v) for n, kw, v in s.statements if kw == "usemtl"]
    for o in MANIFEST["scenes"][scene]["objects"]:
        name, a, b = next(r for r in runs if r[0] == o["name"])
        used = {v for n, v in usemtl if a <= n < b} | {v for n, v in usemtl if n <= a}
        want = o["materials"][0]
        assert want["name"] in used
        if not want["images"]:
            np.testing.assert_allclose(mats[want["name"]]["base_color"], want["base_color"], atol=1e-6)


def test_usd_vertex_colours_are_blenders():
    anim, _ = load(source("panel", "usdc"))
    t = np.load(DATA / "panel" / "truth.npz")
    T = truth("panel", "usdc")["Panel"]
    idx = matched(anim.frames, T)
    assert anim.surface.extras["color_space"] == "linear"
    np.testing.assert_allclose(anim.surface.colors, t["Panel.colors"][idx], atol=1e-6)


@pytest.mark.parametrize("fmt", ["usdc", "abc", "obj"])
def test_custom_normals_are_blenders_in_every_frame(fmt):
    """The Weighted Normal modifier's normals: found as area-weighted, rebuilt from every frame's
    positions within 0.5 degrees of Blender's corner normals (and exactly as read when written back
    unmoved, see test_custom_normals)."""
    anim, _ = load(source("panel", fmt))
    s = anim.surface
    assert s.normal_rule is not None
    t = np.load(DATA / "panel" / "truth.npz")
    T = truth("panel", fmt)["Panel"]
    idx = matched(anim.frames, T)
    rot = np.eye(3) if fmt == "usdc" else YUP
    # Blender's corners keyed by (polygon's vertex set, vertex)
    sizes, verts = t["Panel.loop_total"], t["Panel.corner_verts"]
    poly = np.repeat(np.arange(sizes.size), sizes)
    keys = {}
    for c, (p, v) in enumerate(zip(poly.tolist(), verts.tolist(), strict=True)):  # 48 corners
        keys[(frozenset(verts[poly == p].tolist()), v)] = c
    ours_poly = np.repeat(np.arange(s.n_polygons), s.face_sizes)
    tv = idx[s.face_corners]
    corner = np.array([keys[(frozenset(tv[ours_poly == p].tolist()), v)]
                       for p, v in zip(ours_poly.tolist(), tv.tolist(), strict=True)])
    for k in range(anim.n_frames):
        ours = recompute_normals(anim.frames[k], s)[s.normal_index]
        blender = t["Panel.corner_normals"][k][corner] @ rot.T
        assert normal_angles(ours, blender).max() < 0.5


def test_two_objects_written_back_per_object(tmp_path):
    """USD in, USD/glTF/OBJ out: both objects with their names and materials, one prim/node/o each."""
    anim, _ = load(source("rig", "usdc"))
    for out in ("back.usdc", "back.glb", "obj"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DroppedDataWarning)
            exchange.write_sequence(tmp_path / out, anim)
        back, _ = load(tmp_path / out)
        assert [r[0] for r in object_runs(back.surface)] == ["Prop", "Arm"]
        assert [v for _, kw, v in back.surface.statements if kw == "usemtl"] == ["PropMetal", "ArmSkin"]
        want = anim.frames if out.endswith(".usdc") else anim.frames @ Z_TO_Y_UP.T  # Y up as Blender's
        np.testing.assert_allclose(back.frames, want, atol=1e-6)
    text = sorted((tmp_path / "obj").glob("*.obj"))[0].read_text()
    assert "o Prop\n" in text and "o Arm\n" in text and "mtllib " in text
    mtl = next((tmp_path / "obj").glob("*.mtl")).read_text()
    assert "newmtl ArmSkin\n" in mtl and "Kd 0.900000 0.700000 0.600000" in mtl
    # --prim still picks one object
    one, _ = load(source("rig", "usdc"), prim="/root/Rig/Arm/ArmMesh")
    assert [r[0] for r in object_runs(one.surface)] == ["Arm"] and one.frames.shape[1] == 72


def test_frames_on_disk_find_the_same_normal_rules():
    """``open_sequence`` (what ``compress`` reads OBJ folders with) finds the rules ``load_sequence``
    finds: without them the panel's decoded normals were 52 to 89 degrees off Blender's."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LoadNotice)
        src = exchange.open_sequence(source("panel", "obj"))
    anim, _ = load(source("panel", "obj"))
    np.testing.assert_array_equal(src.surface.normal_rule, anim.surface.normal_rule)
    np.testing.assert_array_equal(src.surface.normal_frames, anim.surface.normal_frames)
