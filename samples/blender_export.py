"""Blender-made fixtures for meshlab-motion, and Blender's view of files for the interop tests.

Run with a Python that has Blender as a module (``bpy`` 5.0.1 installs on Python 3.11 only; keep it in its
own virtual environment, see docs/blender.md)::

    python3.11 -m venv /work/bpyenv && /work/bpyenv/bin/pip install bpy==5.0.1
    /work/bpyenv/bin/python samples/blender_export.py export                 # -> tests/data/blender-*/
    /work/bpyenv/bin/python samples/blender_export.py export --out DIR --frames 10
    /work/bpyenv/bin/python samples/blender_export.py probe obj FILE.obj ... --json OUT.json
    /work/bpyenv/bin/python samples/blender_export.py probe usd|abc|gltf FILE --json OUT.json
    /work/bpyenv/bin/python samples/blender_export.py probe cache REST.obj CACHE.pc2|.mdd --json OUT.json

``export`` builds one small animated creature in an empty Blender scene and writes it with Blender's own
exporters: a body of revolution (16 segments x 13 rings) whose sides are quads, closed by a fan of 16
triangles at the bottom and one 16-corner n-gon at the top; four UV islands cut by marked seams and
unwrapped by Blender; two materials ("Cloth" below the waist and on the bottom cap, "Skin" above, with an
image texture named in the .mtl); flat faces (both caps and a two-segment panel) among smooth ones; a
vertex group ``upper_body``; a colour attribute ``Col``. Three shape keys (TwistL, TwistR, Bend), keyed on
every frame, twist it one way, then the other, while it bends forward and back; the twist reverses the
shear of the side quads, so the diagonal Blender's "Triangulate Faces" picks for them (by its "Beauty"
rule, close to the shorter diagonal) flips between frames: all 192 quads by the last frame.

Everything is deterministic: no randomness, geometry from closed formulas, keyed weights on every frame.

Written (``--out``, default ``tests/data`` beside this repository's ``samples/``):

* ``blender-quads/``  OBJ sequence, File > Export > Wavefront OBJ with "Animation" ticked, defaults
  otherwise (quads and n-gons, ``vt``, ``vn``, ``usemtl``, one ``.mtl`` per frame);
* ``blender-tris/``   the same with "Triangulate Faces";
* ``blender-vcolor/`` the first 4 frames of ``blender-quads`` with "Colors" ticked (``v x y z r g b``);
* ``blender-usd/anim.usdc`` USD with time-sampled ``points`` (shape keys evaluated, not UsdSkel);
* ``blender-abc/anim.abc``  Alembic;
* ``blender-gltf/anim.glb`` glTF 2.0 with the shape keys as morph targets and their weight animation;
* ``blender-cache/anim.pc2``, ``anim.mdd`` and ``rest.obj``: point caches of Blender-evaluated positions.
  Blender 5.0.1 ships no PC2 or MDD exporter (the old add-ons became extensions); the two writers below
  are small numpy functions documented where they are defined. The caches are in the OBJ files'
  coordinates (Y up, -Z forward), so that ``rest.obj`` plus a cache gives the OBJ export's positions;
  they are read back into Blender with the Mesh Cache modifier before the script reports success;
* ``blender-manifest.json`` the ground truth the tests compare against, computed from Blender's own
  data (mesh, evaluated frames, bmesh triangulation), not by parsing the written files.

Every export is read back in this run (OBJ/USD/Alembic/glTF importers, Mesh Cache modifier) and its
positions compared with the evaluated frames; the largest differences go into the manifest.

``probe`` imports files with Blender's importers into an empty scene and writes what Blender sees (per
polygon corner counts, per-corner positions and UVs, per-polygon material names, per-frame vertex
positions) as JSON; tests/test_blender_interop.py runs it in a subprocess.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import struct
import sys
from pathlib import Path

import bpy  # first: importing bpy puts Blender's own modules (bmesh) on the path
import numpy as np

# isort: split
import bmesh

# ----------------------------------------------------------------------------------------------------
# the creature

SEGMENTS = 16  # around
RINGS = 13  # along the height
HEIGHT = 2.0
FPS = 24
FRAME_START = 1
OBJECT_NAME = "Creature"
MESH_NAME = "CreatureMesh"
FLAT_SEGMENTS = (6, 7)  # a flat-shaded panel of side quads
SEAM_SEGMENTS = (0, 8)  # two vertical seams: front and back UV islands
CLOTH_RINGS = 6  # side quads of rings 0..5 (and the bottom cap) get "Cloth", the rest "Skin"
TWIST_DEGREES = 50.0
BEND_DEGREES = 70.0
TEXTURE_NAME = "skin_diffuse.png"
FLAT_NORMAL_TOL = 0.03  # probe: a face is flat when its corner normals agree this well
VCOLOR_FRAMES = 4  # blender-vcolor holds only the first frames (the colours are static; keeps it small)

# OBJ defaults (forward -Z, up Y): Blender (x, y, z) is written as (x, z, -y)
OBJ_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def radius_profile(t):
    """Radius of the body at relative height t in [0, 1]: hips, waist, chest, neck, head."""
    return 0.32 + 0.08 * np.cos(2.0 * math.pi * 1.5 * t) + 0.05 * np.sin(2.0 * math.pi * t)


def rest_geometry():
    """Rest positions and faces of the creature.

    Returns
    -------
    V : (RINGS * SEGMENTS + 1, 3) float64
        Ring vertices ring by ring (z = 0 upwards), then the centre of the bottom cap.
    faces : list of tuple of int
        Side quads ring by ring, then the bottom triangle fan, then the top n-gon, all wound outwards.
    """
    t = np.linspace(0.0, 1.0, RINGS)
    a = 2.0 * math.pi * np.arange(SEGMENTS) / SEGMENTS
    r = radius_profile(t)[:, None]
    ring = np.stack(
        [r * np.cos(a)[None, :], r * np.sin(a)[None, :], np.repeat(HEIGHT * t[:, None], SEGMENTS, axis=1)],
        axis=-1,
    ).reshape(-1, 3)
    V = np.vstack([ring, [[0.0, 0.0, 0.0]]])
    centre = RINGS * SEGMENTS

    def vid(j, i):
        return j * SEGMENTS + (i % SEGMENTS)

    faces = []
    for j in range(RINGS - 1):
        for i in range(SEGMENTS):
            faces.append((vid(j, i), vid(j, i + 1), vid(j + 1, i + 1), vid(j + 1, i)))
    for i in range(SEGMENTS):
        faces.append((centre, vid(0, i + 1), vid(0, i)))
    faces.append(tuple(vid(RINGS - 1, i) for i in range(SEGMENTS)))
    return V, faces


def twist(V, degrees):
    """Rotate about the z axis by an angle growing linearly with height (degrees at the top)."""
    th = np.radians(degrees) * V[:, 2] / HEIGHT
    c, s = np.cos(th), np.sin(th)
    return np.stack([c * V[:, 0] - s * V[:, 1], s * V[:, 0] + c * V[:, 1], V[:, 2]], axis=1)


def bend(V, degrees):
    """Bend the column in the x-z plane along a circular arc of the given total angle."""
    beta = np.radians(degrees)
    rho = HEIGHT / beta
    ang = V[:, 2] / rho
    d = rho - V[:, 0]
    return np.stack([rho - d * np.cos(ang), V[:, 1], d * np.sin(ang)], axis=1)


def frame_weights(n_frames):
    """Shape-key weights per frame: twist one way, then the other (never zero), while bending.

    Returns
    -------
    dict of str to (n_frames,) float64
    """
    s = np.arange(n_frames) / max(n_frames - 1, 1)
    w = np.cos(math.pi * s)  # 1 .. -1; zero only at s = 1/2, which an even frame count never hits
    return {"TwistL": np.maximum(w, 0.0), "TwistR": np.maximum(-w, 0.0), "Bend": np.sin(math.pi * s)}


def reset_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.fps = FPS
    sc.render.fps_base = 1.0
    return sc


def make_material(name, rgba, texture=None):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = rgba
    bsdf.inputs["Roughness"].default_value = 0.6
    mat.diffuse_color = rgba
    if texture:
        img = bpy.data.images.new(texture, 4, 4)
        img.filepath = "//textures/" + texture
        img.source = "FILE"
        node = mat.node_tree.nodes.new("ShaderNodeTexImage")
        node.image = img
        mat.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def build_creature(n_frames):
    """Build the animated creature in the current (empty) scene and return its object."""
    V, faces = rest_geometry()
    me = bpy.data.meshes.new(MESH_NAME)
    me.from_pydata(V.tolist(), [], faces)
    me.validate(verbose=False)
    me.update()
    ob = bpy.data.objects.new(OBJECT_NAME, me)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)

    n_side = (RINGS - 1) * SEGMENTS
    side_ring = np.repeat(np.arange(RINGS - 1), SEGMENTS)
    side_seg = np.tile(np.arange(SEGMENTS), RINGS - 1)

    # materials: Cloth (slot 1) on the lower rings and the bottom cap, Skin (slot 0) elsewhere
    me.materials.append(make_material("Skin", (0.8, 0.55, 0.45, 1.0), texture=TEXTURE_NAME))
    me.materials.append(make_material("Cloth", (0.15, 0.25, 0.6, 1.0)))
    mat_index = np.zeros(len(faces), dtype=np.int32)
    mat_index[:n_side][side_ring < CLOTH_RINGS] = 1
    mat_index[n_side : n_side + SEGMENTS] = 1
    me.polygons.foreach_set("material_index", mat_index)

    # shading: caps and a side panel flat, the rest smooth
    smooth = np.ones(len(faces), dtype=bool)
    smooth[:n_side][np.isin(side_seg, FLAT_SEGMENTS)] = False
    smooth[n_side:] = False
    me.polygons.foreach_set("use_smooth", smooth)

    # seams: two vertical cuts and the rims of both caps
    bm = bmesh.new()
    bm.from_mesh(me)
    bm.verts.ensure_lookup_table()
    centre = RINGS * SEGMENTS
    for e in bm.edges:
        a, b = sorted(v.index for v in e.verts)
        if b == centre:
            continue
        ja, ia = divmod(a, SEGMENTS)
        jb, ib = divmod(b, SEGMENTS)
        vertical = ia == ib and jb == ja + 1
        rim = ja == jb and ja in (0, RINGS - 1)
        if (vertical and ia in SEAM_SEGMENTS) or rim:
            e.seam = True
    bm.to_mesh(me)
    bm.free()

    # UVs: Blender's own unwrap along the seams
    me.uv_layers.new(name="UVMap")
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.unwrap(method="ANGLE_BASED", margin=0.02)
    bpy.ops.object.mode_set(mode="OBJECT")

    # vertex group and colour attribute
    vg = ob.vertex_groups.new(name="upper_body")
    w = np.clip((V[:, 2] / HEIGHT - 0.4) / 0.6, 0.0, 1.0)
    for k in np.flatnonzero(w > 0):
        vg.add([int(k)], float(w[k]), "REPLACE")
    col = me.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
    t = V[:, 2] / HEIGHT
    ang = np.arctan2(V[:, 1], V[:, 0])
    rgba = np.stack([t, 0.5 + 0.5 * np.cos(ang), 1.0 - t, np.ones_like(t)], axis=1)
    col.data.foreach_set("color", rgba.astype(np.float32).ravel())
    me.color_attributes.active_color = col

    # shape keys keyed on every frame
    ob.shape_key_add(name="Basis", from_mix=False)
    targets = {
        "TwistL": twist(V, TWIST_DEGREES),
        "TwistR": twist(V, -TWIST_DEGREES),
        "Bend": bend(V, BEND_DEGREES),
    }
    for name, P in targets.items():
        kb = ob.shape_key_add(name=name, from_mix=False)
        kb.data.foreach_set("co", P.astype(np.float32).ravel())
    weights = frame_weights(n_frames)
    for k in range(n_frames):
        for name, wk in weights.items():
            kb = me.shape_keys.key_blocks[name]
            kb.value = float(wk[k])
            kb.keyframe_insert("value", frame=FRAME_START + k)
    sc = bpy.context.scene
    sc.frame_start = FRAME_START
    sc.frame_end = FRAME_START + n_frames - 1
    sc.frame_set(FRAME_START)
    return ob


# ----------------------------------------------------------------------------------------------------
# what Blender holds (used for the manifest and by probe)


def mesh_arrays(me):
    """Plain arrays of a bpy Mesh.

    Returns
    -------
    dict with ``co`` (N, 3) f32, ``loop_total`` (P,) i32, ``corner_verts`` (L,) i32, ``material_index``
    (P,) i32, ``use_smooth`` (P,) bool, ``uv`` (L, 2) f32 or None (active UV layer).
    """
    n, p, loops = len(me.vertices), len(me.polygons), len(me.loops)
    co = np.empty(3 * n, np.float32)
    me.vertices.foreach_get("co", co)
    loop_total = np.empty(p, np.int32)
    me.polygons.foreach_get("loop_total", loop_total)
    loop_start = np.empty(p, np.int32)
    me.polygons.foreach_get("loop_start", loop_start)
    corner_verts = np.empty(loops, np.int32)
    me.loops.foreach_get("vertex_index", corner_verts)
    mat = np.empty(p, np.int32)
    me.polygons.foreach_get("material_index", mat)
    smooth = np.empty(p, bool)
    me.polygons.foreach_get("use_smooth", smooth)
    uv = None
    if me.uv_layers.active is not None:
        uv = np.empty(2 * loops, np.float32)
        me.uv_layers.active.data.foreach_get("uv", uv)
        uv = uv.reshape(-1, 2)
    if not np.array_equal(loop_start, np.concatenate([[0], np.cumsum(loop_total)[:-1]]).astype(np.int32)):
        raise RuntimeError("polygon loops are not stored in polygon order")
    return {
        "co": co.reshape(-1, 3),
        "loop_total": loop_total,
        "corner_verts": corner_verts,
        "material_index": mat,
        "use_smooth": smooth,
        "uv": uv,
    }


def corner_histogram(loop_total):
    k, c = np.unique(loop_total, return_counts=True)
    return {str(int(a)): int(b) for a, b in zip(k, c, strict=True)}


def uv_islands(arr):
    """Number of UV islands: polygons connected through corners that share a vertex and a UV value."""
    lt, cv, uv = arr["loop_total"], arr["corner_verts"], arr["uv"]
    poly_of_loop = np.repeat(np.arange(len(lt)), lt)
    keys = {}
    parent = list(range(len(lt)))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for loop, (v, p) in enumerate(zip(cv.tolist(), poly_of_loop.tolist(), strict=True)):
        key = (v, float(uv[loop, 0]), float(uv[loop, 1]))
        if key in keys:
            ra, rb = find(keys[key]), find(p)
            if ra != rb:
                parent[ra] = rb
        else:
            keys[key] = p
    return len({find(p) for p in range(len(lt))})


def evaluated_positions(ob, n_frames):
    """(F, N, 3) float32 vertex positions of the evaluated object (Blender coordinates) per frame."""
    sc = bpy.context.scene
    out = []
    for k in range(n_frames):
        sc.frame_set(FRAME_START + k)
        dg = bpy.context.evaluated_depsgraph_get()
        ob_eval = ob.evaluated_get(dg)
        me = ob_eval.to_mesh()
        co = np.empty(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", co)
        mw = np.array(ob_eval.matrix_world, dtype=np.float64)
        ob_eval.to_mesh_clear()
        co = co.reshape(-1, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3]
        out.append(co.astype(np.float32))
    sc.frame_set(FRAME_START)
    return np.stack(out)


def obj_triangulation(ob, n_frames):
    """Per frame, the triangles Blender's OBJ exporter makes with "Triangulate Faces".

    Older exporters (3.x) called ``BM_mesh_triangulate(NGON_BEAUTY, QUAD_SHORTEDGE)``; what Blender 5.0.1's
    exporter writes is matched, frame by frame and triangle by triangle, by quads split with "Beauty" and
    n-gons with "Clip" (found by trying every method of the Triangulate node against the written files;
    ``check_exports`` repeats that comparison on every run). This applies
    ``bmesh.ops.triangulate(quad_method="BEAUTY", ngon_method="EAR_CLIP")`` to the evaluated mesh.

    Returns
    -------
    list (per frame) of list (per source polygon) of frozenset of sorted vertex triples
    """
    sc = bpy.context.scene
    frames = []
    for k in range(n_frames):
        sc.frame_set(FRAME_START + k)
        dg = bpy.context.evaluated_depsgraph_get()
        ob_eval = ob.evaluated_get(dg)
        me = ob_eval.to_mesh()
        bm = bmesh.new()
        bm.from_mesh(me)
        ob_eval.to_mesh_clear()
        bm.faces.ensure_lookup_table()
        src = {f: f.index for f in bm.faces}
        res = bmesh.ops.triangulate(bm, faces=list(bm.faces), quad_method="BEAUTY", ngon_method="EAR_CLIP")
        per_poly = [set() for _ in range(len(src))]
        face_map = res["face_map"]
        for f in bm.faces:
            origin = face_map.get(f, f)
            per_poly[src[origin]].add(tuple(sorted(v.index for v in f.verts)))
        bm.free()
        frames.append([frozenset(s) for s in per_poly])
    sc.frame_set(FRAME_START)
    return frames


# ----------------------------------------------------------------------------------------------------
# point caches (Blender 5.0.1 has no exporter for either)


def write_pc2(path, frames, start_frame, sampling=1.0):
    """Write a PC2 point cache (3ds Max / Blender Mesh Cache layout, little-endian).

    Layout: ``char[12] "POINTCACHE2\\0"``, ``int32 version = 1``, ``int32 points``, ``float32 start
    frame``, ``float32 sampling`` (frames between samples), ``int32 samples``, then ``samples x points x 3``
    float32 positions, sample by sample.

    Parameters
    ----------
    frames : (F, N, 3) float
    start_frame : float
        Scene frame of the first sample.
    sampling : float
        Frames between two samples.
    """
    frames = np.asarray(frames)
    head = struct.pack("<12siiffi", b"POINTCACHE2\0", 1, frames.shape[1], float(start_frame), float(sampling),
                       frames.shape[0])
    Path(path).write_bytes(head + np.ascontiguousarray(frames, dtype="<f4").tobytes())


def write_mdd(path, frames, fps):
    """Write an MDD point cache (LightWave Motion Designer layout, big-endian).

    Layout: ``int32 frames``, ``int32 points``, ``frames`` float32 times in seconds (here k / fps, the
    first frame at 0 as the old Blender add-on wrote), then ``frames x points x 3`` float32 positions.
    Unlike the old add-on this writes no extra rest block before the frames (Blender's Mesh Cache
    modifier reads block k as frame k, so such a block would shift the animation by one frame) and keeps
    the coordinates as given (the add-on swapped y and z).

    Parameters
    ----------
    frames : (F, N, 3) float
    fps : float
    """
    frames = np.asarray(frames)
    n_frames = frames.shape[0]
    head = struct.pack(">ii", n_frames, frames.shape[1])
    times = (np.arange(n_frames, dtype=np.float64) / float(fps)).astype(">f4").tobytes()
    Path(path).write_bytes(head + times + np.ascontiguousarray(frames, dtype=">f4").tobytes())


# ----------------------------------------------------------------------------------------------------
# reading files back with Blender (probe, and the checks of export)


def import_obj(path):
    """Import one OBJ into an empty scene; returns the mesh objects created (Blender's defaults)."""
    reset_scene()
    bpy.ops.wm.obj_import(filepath=str(path))
    return [o for o in bpy.context.scene.objects if o.type == "MESH"]


def describe_obj(path):
    obs = import_obj(path)
    if len(obs) != 1:
        return {"file": str(path), "objects": [o.name for o in obs], "error": "expected one mesh object"}
    ob = obs[0]
    arr = mesh_arrays(ob.data)
    slots = [s.material.name if s.material else None for s in ob.material_slots]
    co = arr["co"].astype(np.float64) @ np.array(ob.matrix_world)[:3, :3].T + np.array(ob.matrix_world)[:3, 3]
    materials = {}
    for s in ob.material_slots:
        m = s.material
        if m is None:
            continue
        nodes = m.node_tree.nodes if m.node_tree else []
        bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
        materials[m.name] = {
            "base_color": list(bsdf.inputs["Base Color"].default_value) if bsdf else list(m.diffuse_color),
            # relative to the OBJ's folder, so that a copy elsewhere compares equal
            "images": sorted(os.path.relpath(bpy.path.abspath(n.image.filepath), Path(path).resolve().parent)
                             for n in nodes if n.type == "TEX_IMAGE" and n.image),
        }
    colors = None
    if len(ob.data.color_attributes):
        ca = ob.data.color_attributes[0]
        c = np.empty(4 * len(ca.data), np.float32)
        ca.data.foreach_get("color_srgb", c)
        colors = {"name": ca.name, "domain": ca.domain, "srgb": c.reshape(-1, 4)[:, :3].tolist()}
    # Blender's OBJ importer marks every face smooth and keeps the file's vn as custom corner normals,
    # so a face written flat shows up as a face whose corner normals are all equal
    nrm = np.empty(3 * len(ob.data.loops), np.float32)
    ob.data.corner_normals.foreach_get("vector", nrm)
    nrm = nrm.reshape(-1, 3)
    poly_of_loop = np.repeat(np.arange(len(arr["loop_total"])), arr["loop_total"])
    first_corner = np.concatenate([[0], np.cumsum(arr["loop_total"])[:-1]])
    dev = np.abs(nrm - nrm[first_corner][poly_of_loop]).max(axis=1)
    flat = np.full(len(arr["loop_total"]), True)
    # corner normals of a flat face differ by up to 0.01 here (custom normals are stored compressed),
    # those of smooth faces by 0.1 or more
    np.logical_and.at(flat, poly_of_loop, dev <= FLAT_NORMAL_TOL)
    return {
        "file": str(path),
        "object": ob.name,
        "objects": [ob.name],
        "materials": materials,
        "corner_normals": nrm.tolist(),
        "flat": flat.tolist(),
        "colors": colors,
        "vertices": int(len(co)),
        "loop_total": arr["loop_total"].tolist(),
        "corner_verts": arr["corner_verts"].tolist(),
        "corner_positions": co[arr["corner_verts"]].tolist(),
        "positions": co.tolist(),
        "uv": None if arr["uv"] is None else arr["uv"].tolist(),
        "uv_layers": [u.name for u in ob.data.uv_layers],
        "material_slots": slots,
        "material_index": arr["material_index"].tolist(),
        "polygon_materials": [slots[i] if i < len(slots) else None for i in arr["material_index"].tolist()],
        "use_smooth": arr["use_smooth"].tolist(),
    }


def animated_frames(ob, first, last):
    """(F, N, 3) world positions of an imported, animated object for scene frames first..last."""
    sc = bpy.context.scene
    out = []
    for f in range(first, last + 1):
        sc.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        ob_eval = ob.evaluated_get(dg)
        me = ob_eval.to_mesh()
        co = np.empty(3 * len(me.vertices), np.float32)
        me.vertices.foreach_get("co", co)
        mw = np.array(ob_eval.matrix_world, dtype=np.float64)
        ob_eval.to_mesh_clear()
        out.append(co.reshape(-1, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3])
    return np.stack(out)


def only_mesh(kind, path):
    obs = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    if len(obs) != 1:
        raise RuntimeError(f"{path}: {kind} import made {len(obs)} mesh objects, expected one")
    return obs[0]


def describe_animation(kind, path, rest=None, frames=None):
    """Import an animated file (usd, abc, gltf) or a rest OBJ plus a point cache; evaluate every frame.

    Positions are in Blender's world coordinates (Z up) as the importer leaves them.
    """
    reset_scene()
    path = str(path)
    if kind == "usd":
        bpy.ops.wm.usd_import(filepath=path)
    elif kind == "abc":
        bpy.ops.wm.alembic_import(filepath=path)
    elif kind == "gltf":
        bpy.ops.import_scene.gltf(filepath=path, merge_vertices=True)
    elif kind == "cache":
        bpy.ops.wm.obj_import(filepath=str(rest))
    else:
        raise ValueError(kind)
    ob = only_mesh(kind, path)
    sc = bpy.context.scene
    info = {"file": path, "kind": kind, "object": ob.name}
    if kind == "cache":
        fmt, n_frames, header = read_cache_header(path)
        mod = ob.modifiers.new("MeshCache", "MESH_CACHE")
        mod.cache_format = fmt
        mod.filepath = path
        # The caches hold the OBJ file's coordinates, like the rest mesh. Blender's OBJ importer keeps
        # those as the object's local coordinates (the Y-up -> Z-up turn goes into the object's rotation),
        # and the modifier works in local coordinates, so its default axes (no conversion) are right.
        # In FRAME mode the modifier reads block (scene frame - frame_start): frame_start = 1 puts the
        # first block on scene frame 1 (the PC2 header's start frame is not used for that).
        mod.forward_axis = "POS_Y"
        mod.up_axis = "POS_Z"
        mod.time_mode = "FRAME"
        mod.frame_start = float(FRAME_START)
        first, last = FRAME_START, FRAME_START + n_frames - 1
        info["header"] = header
    elif kind == "gltf":
        # the glTF importer leaves the scene range alone; it keys the first sample (t = 0) on frame 1
        first, last = (int(round(f)) for f in ob.data.shape_keys.animation_data.action.frame_range)
    else:
        first, last = sc.frame_start, sc.frame_end
    if frames is not None:
        first, last = frames
    P = animated_frames(ob, first, last)
    arr = mesh_arrays(ob.data)
    info.update({
        "frame_range": [int(first), int(last)],
        "frames": int(last - first + 1),
        "vertices": int(P.shape[1]),
        "loop_total": arr["loop_total"].tolist(),
        "positions": P.tolist(),
        "fps": sc.render.fps / sc.render.fps_base,
    })
    return info


def material_view(m) -> dict:
    """A material's name, base colour (the Principled BSDF's, else the viewport colour) and images."""
    nodes = m.node_tree.nodes if m.node_tree else []
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    base = list(bsdf.inputs["Base Color"].default_value) if bsdf else list(m.diffuse_color)
    if bsdf and bsdf.inputs["Base Color"].is_linked:
        src = bsdf.inputs["Base Color"].links[0].from_node
        if src.type == "MIX":  # glTF's importer: vertex colour x factor, the factor in the free colour input
            free = [i for i in src.inputs if i.type == "RGBA" and not i.is_linked]
            if free:
                base = list(free[0].default_value)
    return {"name": m.name, "base_color": base,
            "images": sorted(Path(n.image.filepath).name for n in nodes if n.type == "TEX_IMAGE" and n.image)}


def describe_scene(kind, files, frames=None):
    """Every mesh object a file (usd, gltf, abc) or an OBJ frame sequence (one file per frame) gives in
    Blender: ``{"objects": {name: {"positions" (F, N, 3) world, "materials", "colors"}}, "frames"}``.

    OBJ frames are imported one by one (each import a new scene) and their objects' positions stacked.
    """
    def objects_now(P_of):
        out = {}
        for ob in sorted((o for o in bpy.context.scene.objects if o.type == "MESH"), key=lambda o: o.name):
            info = {"mesh": ob.data.name, "materials": [material_view(sl.material) if sl.material else None
                                                        for sl in ob.material_slots],
                    "polygons": len(ob.data.polygons), "colors": None}
            if len(ob.data.color_attributes):
                ca = ob.data.color_attributes.active_color or ob.data.color_attributes[0]
                c = np.empty(4 * len(ca.data), np.float32)
                ca.data.foreach_get("color", c)
                info["colors"] = {"name": ca.name, "domain": ca.domain, "data_type": ca.data_type,
                                  "linear": c.reshape(-1, 4).tolist()}
                if ca.domain == "CORNER":  # the vertex of every corner, to compare with point colours
                    cv = np.empty(len(ob.data.loops), np.int32)
                    ob.data.loops.foreach_get("vertex_index", cv)
                    info["colors"]["corner_verts"] = cv.tolist()
            info["positions"] = P_of(ob)
            out[ob.name] = info
        return out

    if kind == "obj":
        per_file = []
        for f in files:
            reset_scene()
            bpy.ops.wm.obj_import(filepath=str(f))
            per_file.append(objects_now(lambda ob: animated_frames(ob, 1, 1)[0].tolist()))
        objs = per_file[0]
        for name, info in objs.items():
            info["positions"] = [pf[name]["positions"] if name in pf else None for pf in per_file]
        return {"kind": kind, "files": [str(f) for f in files], "frames": len(files), "objects": objs}
    reset_scene()
    path = str(files[0])
    if kind == "usd":
        bpy.ops.wm.usd_import(filepath=path)
    elif kind == "abc":
        bpy.ops.wm.alembic_import(filepath=path)
    elif kind == "gltf":
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        raise ValueError(kind)
    sc = bpy.context.scene
    first, last = frames if frames is not None else (sc.frame_start, sc.frame_end)
    objs = objects_now(lambda ob: animated_frames(ob, first, last).tolist())
    return {"kind": kind, "files": [path], "frame_range": [int(first), int(last)],
            "frames": int(last - first + 1), "fps": sc.render.fps / sc.render.fps_base, "objects": objs}


def read_cache_header(path):
    data = Path(path).read_bytes()
    if data[:12] == b"POINTCACHE2\0":
        _, version, n, start, sampling, samples = struct.unpack("<12siiffi", data[:32])
        return "PC2", samples, {"version": version, "points": n, "start": start, "sampling": sampling,
                                "samples": samples}
    frames, n = struct.unpack(">ii", data[:8])
    times = np.frombuffer(data[8 : 8 + 4 * frames], ">f4")
    return "MDD", frames, {"frames": frames, "points": n, "times": times.astype(float).tolist()}


# ----------------------------------------------------------------------------------------------------
# reading what the OBJ exporter wrote (only to check the files against Blender's data)


def parse_obj_faces(path):
    """Vertex triples/tuples of the ``f`` lines (0-based), in file order."""
    out = []
    for line in Path(path).read_text().splitlines():
        if line.startswith("f "):
            out.append(tuple(int(c.split("/")[0]) - 1 for c in line.split()[1:]))
    return out


def obj_statements(path):
    counts = {}
    for line in Path(path).read_text().splitlines():
        key = line.split(" ", 1)[0] if line else ""
        counts[key] = counts.get(key, 0) + 1
    return counts


def parse_obj_vertices(path):
    rows = [line.split()[1:] for line in Path(path).read_text().splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def glb_json(path):
    data = Path(path).read_bytes()
    magic, _version, _length = struct.unpack("<4sII", data[:12])
    if magic != b"glTF":
        raise RuntimeError(f"{path}: not a GLB file")
    n, kind = struct.unpack("<I4s", data[12:20])
    return json.loads(data[20 : 20 + n].decode())


# ----------------------------------------------------------------------------------------------------
# export


def export_all(out: Path, n_frames: int) -> dict:
    reset_scene()
    ob = build_creature(n_frames)
    last = FRAME_START + n_frames - 1
    folders = {k: out / k for k in ("blender-quads", "blender-tris", "blender-vcolor", "blender-usd",
                                     "blender-abc", "blender-gltf", "blender-cache")}
    for d in folders.values():
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)

    arr = mesh_arrays(ob.data)
    slots = [m.name for m in ob.data.materials]
    P_blender = evaluated_positions(ob, n_frames)  # (F, N, 3) Blender coordinates
    P_obj = P_blender.astype(np.float64) @ OBJ_AXES.T  # the OBJ exporter's coordinates
    tri = obj_triangulation(ob, n_frames)

    obj_common = dict(export_animation=True, start_frame=FRAME_START, end_frame=last)
    options = {
        "blender-quads": dict(obj_common),
        "blender-tris": dict(obj_common, export_triangulated_mesh=True),
        "blender-vcolor": dict(obj_common, end_frame=FRAME_START + VCOLOR_FRAMES - 1, export_colors=True),
    }
    for key, opts in options.items():
        bpy.ops.wm.obj_export(filepath=str(folders[key] / "creature.obj"), **opts)
    # export_shapekeys=False: shape keys evaluated into time-sampled points (True writes UsdSkel blend
    # shapes with static points); export_textures_mode="KEEP": refer to the texture, copy nothing
    usd_opts = dict(export_animation=True, export_shapekeys=False, export_textures_mode="KEEP")
    bpy.ops.wm.usd_export(filepath=str(folders["blender-usd"] / "anim.usdc"), **usd_opts)
    abc_opts = dict(start=FRAME_START, end=last)
    bpy.ops.wm.alembic_export(filepath=str(folders["blender-abc"] / "anim.abc"), **abc_opts)
    gltf_opts = dict(export_format="GLB", export_morph=True, export_morph_animation=True,
                     export_animations=True, export_force_sampling=True)
    bpy.ops.export_scene.gltf(filepath=str(folders["blender-gltf"] / "anim.glb"), **gltf_opts)

    # point caches and the rest mesh (shape keys muted = the basis, same vertex order)
    write_pc2(folders["blender-cache"] / "anim.pc2", P_obj, start_frame=FRAME_START)
    write_mdd(folders["blender-cache"] / "anim.mdd", P_obj, fps=FPS)
    ob.data.shape_keys.use_relative = True
    ob.show_only_shape_key = True
    ob.active_shape_key_index = 0
    bpy.ops.wm.obj_export(filepath=str(folders["blender-cache"] / "rest.obj"), export_animation=False)
    ob.show_only_shape_key = False
    rest_blender = np.array([v.co for v in ob.data.shape_keys.key_blocks["Basis"].data], dtype=np.float64)

    # ------------------------------------------------------------------ ground truth from Blender
    lt = arr["loop_total"]
    mat_counts = {slots[i]: int(np.sum(arr["material_index"] == i)) for i in range(len(slots))}
    tri_mat_counts = {slots[i]: int(np.sum((lt - 2)[arr["material_index"] == i])) for i in range(len(slots))}
    uv_unique = int(len(np.unique(arr["uv"], axis=0)))
    frame_files = [f"creature{FRAME_START + k:04d}.obj" for k in range(n_frames)]
    mtl_files = [f"creature{FRAME_START + k:04d}.mtl" for k in range(n_frames)]
    bbox_lo, bbox_hi = P_obj.reshape(-1, 3).min(0), P_obj.reshape(-1, 3).max(0)
    common = {
        "object": OBJECT_NAME,
        "mesh": MESH_NAME,
        "frames": n_frames,
        "frame_start": FRAME_START,
        "fps": FPS,
        "vertices": int(len(arr["co"])),
        "material_slots": slots,
        "vertex_groups": [g.name for g in ob.vertex_groups],
        "shape_keys": [k.name for k in ob.data.shape_keys.key_blocks],
        "bbox_min": bbox_lo.tolist(),
        "bbox_max": bbox_hi.tolist(),
        "bbox_diagonal": float(np.linalg.norm(bbox_hi - bbox_lo)),
    }
    polygons = {
        "polygons": int(len(lt)),
        "polygons_by_corners": corner_histogram(lt),
        "corners": int(lt.sum()),
        "uv_coordinates": uv_unique,
        "uv_islands": uv_islands(arr),
        "materials": mat_counts,
        "flat_polygons": int(np.sum(~arr["use_smooth"])),
        "smooth_polygons": int(np.sum(arr["use_smooth"])),
    }
    changed_polys = [int(sum(a != b for a, b in zip(tri[0], tri[k], strict=True))) for k in range(n_frames)]
    changed_prev = [0] + [
        int(sum(a != b for a, b in zip(tri[k - 1], tri[k], strict=True))) for k in range(1, n_frames)
    ]
    changed_by_corners = []
    for k in range(n_frames):
        ch = np.array([a != b for a, b in zip(tri[0], tri[k], strict=True)])
        changed_by_corners.append(corner_histogram(lt[ch]) if ch.any() else {})
    triangles = {
        "polygons": int(np.sum(lt - 2)),
        "polygons_by_corners": {"3": int(np.sum(lt - 2))},
        "corners": int(3 * np.sum(lt - 2)),
        "uv_coordinates": uv_unique,
        "uv_islands": polygons["uv_islands"],
        "materials": tri_mat_counts,
        "flat_polygons": int(np.sum((lt - 2)[~arr["use_smooth"]])),
        "smooth_polygons": int(np.sum((lt - 2)[arr["use_smooth"]])),
        "source_polygons": polygons["polygons_by_corners"],
        "split_changes_vs_first_frame": changed_polys,
        "split_changes_by_corners": changed_by_corners,
        "split_changes_vs_previous_frame": changed_prev,
    }
    manifest = {
        "generator": f"samples/blender_export.py export --frames {n_frames}",
        "blender_version": bpy.app.version_string,
        "coordinates": "OBJ, PC2, MDD: the OBJ exporter's defaults (forward -Z, up Y): Blender (x, y, z) -> "
                       "(x, z, -y). USD: Blender's Z up. Alembic and glTF: Y up (their exporters convert).",
        "fixtures": {
            "blender-quads": {**common, **polygons, "files": frame_files, "mtl_files": mtl_files,
                              "export": {"operator": "bpy.ops.wm.obj_export", **options["blender-quads"]}},
            "blender-tris": {**common, **triangles, "files": frame_files, "mtl_files": mtl_files,
                             "export": {"operator": "bpy.ops.wm.obj_export", **options["blender-tris"]}},
            "blender-vcolor": {**common, **polygons, "frames": VCOLOR_FRAMES,
                               "files": frame_files[:VCOLOR_FRAMES],
                               "mtl_files": mtl_files[:VCOLOR_FRAMES],
                               "color_attribute": "Col", "color_domain": "POINT",
                               "export": {"operator": "bpy.ops.wm.obj_export", **options["blender-vcolor"]}},
            "blender-usd": {**common, **polygons, "files": ["anim.usdc"],
                            "export": {"operator": "bpy.ops.wm.usd_export", **usd_opts}},
            "blender-abc": {**common, **polygons, "files": ["anim.abc"],
                            "export": {"operator": "bpy.ops.wm.alembic_export", **abc_opts}},
            "blender-gltf": {**common, "files": ["anim.glb"], "morph_targets": ["TwistL", "TwistR", "Bend"],
                             "export": {"operator": "bpy.ops.export_scene.gltf", **gltf_opts}},
            "blender-cache": {**common, **polygons, "files": ["anim.pc2", "anim.mdd", "rest.obj"],
                              "rest": "rest.obj (the Basis shape, written by wm.obj_export with defaults)",
                              "pc2_header": {"start_frame": float(FRAME_START), "sampling": 1.0,
                                             "samples": n_frames},
                              "mdd_header": {"frames": n_frames,
                                             "times": (np.arange(n_frames) / FPS).tolist()},
                              "export": {"writer": "write_pc2 / write_mdd in samples/blender_export.py"}},
        },
    }
    # the colours (static): the attribute holds linear floats; the OBJ exporter writes them sRGB-encoded
    col = np.empty(4 * len(arr["co"]), np.float32)
    ob.data.color_attributes["Col"].data.foreach_get("color", col)
    srgb = np.empty(4 * len(arr["co"]), np.float32)
    ob.data.color_attributes["Col"].data.foreach_get("color_srgb", srgb)
    vc = manifest["fixtures"]["blender-vcolor"]
    lo, hi = P_obj[:VCOLOR_FRAMES].reshape(-1, 3).min(0), P_obj[:VCOLOR_FRAMES].reshape(-1, 3).max(0)
    vc.update(bbox_min=lo.tolist(), bbox_max=hi.tolist(), bbox_diagonal=float(np.linalg.norm(hi - lo)))
    vc["colors_linear"] = col.reshape(-1, 4)[:, :3].round(6).tolist()
    vc["colors_srgb"] = srgb.reshape(-1, 4)[:, :3].round(6).tolist()

    checks = check_exports(folders, frame_files, P_obj, P_blender, rest_blender, tri, arr, n_frames,
                           srgb.reshape(-1, 4)[:, :3])
    manifest["checks"] = checks
    (out / "blender-manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def check_exports(folders, frame_files, P_obj, P_blender, rest_blender, tri, arr, n_frames, colors_srgb):
    """Read every export back and compare with Blender's own data; raise when something disagrees."""
    checks = {}
    diag = float(np.linalg.norm(np.ptp(P_obj.reshape(-1, 3), axis=0)))

    # OBJ: vertex order and coordinates as evaluated (6 decimals), faces as the mesh's polygons
    worst = 0.0
    for key in ("blender-quads", "blender-tris", "blender-vcolor"):
        for k, name in enumerate(frame_files[: VCOLOR_FRAMES if key == "blender-vcolor" else None]):
            V = parse_obj_vertices(folders[key] / name)
            worst = max(worst, float(np.abs(V[:, :3] - P_obj[k]).max()))
    checks["obj_positions_max_abs_diff"] = worst
    if worst > 1e-5:
        raise RuntimeError(f"OBJ positions differ from the evaluated frames by {worst}")
    V = parse_obj_vertices(folders["blender-vcolor"] / frame_files[0])
    checks["vcolor_obj_columns"] = int(V.shape[1])
    checks["vcolor_obj_vs_srgb_max_abs_diff"] = float(np.abs(V[:, 3:6] - colors_srgb).max())
    if V.shape[1] != 6 or checks["vcolor_obj_vs_srgb_max_abs_diff"] > 6e-5:
        raise RuntimeError("blender-vcolor: v lines do not carry the sRGB colours")

    # the exporter writes the polygons grouped by material slot, in mesh order inside a slot
    polys = np.split(arr["corner_verts"], np.cumsum(arr["loop_total"])[:-1])
    order = np.argsort(arr["material_index"], kind="stable")
    quads = parse_obj_faces(folders["blender-quads"] / frame_files[0])
    if [tuple(polys[i].tolist()) for i in order] != quads:
        raise RuntimeError("blender-quads faces are not the mesh's polygons (stable-sorted by material)")
    checks["quads_faces_are_mesh_polygons_sorted_by_material"] = True
    checks["quads_face_order_equals_mesh_order"] = bool(np.array_equal(order, np.arange(len(order))))

    # tris: the file's triangles are the bmesh triangulation of the same frame; count flips in the files
    first = parse_obj_faces(folders["blender-tris"] / frame_files[0])
    rows_differing, match = [], True
    for k, name in enumerate(frame_files):
        faces = parse_obj_faces(folders["blender-tris"] / name)
        rows_differing.append(int(sum(a != b for a, b in zip(first, faces, strict=True))))
        expect = sorted(t for s in tri[k] for t in s)
        match &= sorted(tuple(sorted(f)) for f in faces) == expect
    checks["tris_match_bmesh_quad_beauty_ngon_clip"] = bool(match)
    checks["tris_face_rows_differing_vs_first_frame"] = rows_differing
    if not match:
        raise RuntimeError("the exporter's triangles differ from bmesh.ops.triangulate(BEAUTY, EAR_CLIP)")

    # statements per file
    checks["obj_statements_frame1"] = {k: obj_statements(folders[k] / frame_files[0])
                                       for k in ("blender-quads", "blender-tris", "blender-vcolor")}

    # OBJ importer: round trip of the quads file
    d = describe_obj(folders["blender-quads"] / frame_files[0])
    imp = np.array(d["positions"])
    checks["obj_import_vertex_order_kept"] = bool(
        imp.shape == P_blender[0].shape and np.abs(imp - P_blender[0]).max() < 1e-5)
    if not checks["obj_import_vertex_order_kept"]:
        raise RuntimeError("Blender's OBJ importer did not keep the vertex order")

    # USD, Alembic, glTF, caches: Blender's importers, every frame
    def compare(kind, path, rest=None, frames=None):
        info = describe_animation(kind, path, rest=rest, frames=frames)
        Q = np.array(info["positions"])
        res = {"frames": info["frames"], "vertices": info["vertices"], "frame_range": info["frame_range"]}
        if Q.shape == P_blender.shape:
            res["max_abs_diff"] = float(np.abs(Q - P_blender).max())
        else:  # vertices split or reordered (glTF): nearest rest vertex per imported vertex at frame 1
            idx = np.argmin(((Q[0][:, None, :] - P_blender[0][None, :, :]) ** 2).sum(-1), axis=1)
            same_f = Q.shape[0] == n_frames
            res["max_abs_diff"] = float(np.abs(Q - P_blender[:, idx]).max()) if same_f else None
            res["vertex_map"] = "nearest at the first frame"
        res["relative_to_diagonal"] = None if res["max_abs_diff"] is None else res["max_abs_diff"] / diag
        if "header" in info:
            res["header"] = info["header"]
        return res

    checks["usd_import"] = compare("usd", folders["blender-usd"] / "anim.usdc")
    checks["abc_import"] = compare("abc", folders["blender-abc"] / "anim.abc")
    checks["gltf_import"] = compare("gltf", folders["blender-gltf"] / "anim.glb")
    checks["pc2_mesh_cache"] = compare("cache", folders["blender-cache"] / "anim.pc2",
                                       rest=folders["blender-cache"] / "rest.obj")
    checks["mdd_mesh_cache"] = compare("cache", folders["blender-cache"] / "anim.mdd",
                                       rest=folders["blender-cache"] / "rest.obj")
    rest = parse_obj_vertices(folders["blender-cache"] / "rest.obj")
    checks["rest_obj_is_basis"] = float(np.abs(rest - rest_blender @ OBJ_AXES.T).max())
    for key in ("usd_import", "abc_import", "pc2_mesh_cache", "mdd_mesh_cache"):
        c = checks[key]
        if c["frames"] != n_frames or c["max_abs_diff"] is None or c["max_abs_diff"] > 1e-4:
            raise RuntimeError(f"{key}: read back into Blender does not match: {c}")

    g = glb_json(folders["blender-gltf"] / "anim.glb")
    prim = g["meshes"][0]["primitives"]
    checks["gltf_file"] = {
        "primitives": len(prim),
        "morph_targets_per_primitive": [len(p.get("targets", [])) for p in prim],
        "target_names": g["meshes"][0].get("extras", {}).get("targetNames"),
        "vertices_per_primitive": [g["accessors"][p["attributes"]["POSITION"]]["count"] for p in prim],
        "animations": [
            {"name": a.get("name"), "paths": sorted({c["target"]["path"] for c in a["channels"]}),
             "keyframes": [g["accessors"][s["input"]]["count"] for s in a["samplers"]]}
            for a in g.get("animations", [])
        ],
    }
    return checks


# ----------------------------------------------------------------------------------------------------
# issue 18: scenes as technical artists make them (rigs, shape keys, several objects, node transforms,
# custom normals, vertex colours), exported with every exporter at its defaults

SCENE_FRAMES = {"rig": 12, "face": 10, "panel": 8, "mover": 20}
TEXTURE_PNG = "metal.png"  # a 4 x 4 image texture on the prop, written beside the exports


def scene_material(name, rgba, metallic=0.0, roughness=0.5, image=None):
    """A Principled BSDF material; ``image``: an image file whose colour feeds the base colour."""
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    b = m.node_tree.nodes.get("Principled BSDF")
    b.inputs["Base Color"].default_value = rgba
    b.inputs["Metallic"].default_value = metallic
    b.inputs["Roughness"].default_value = roughness
    m.diffuse_color = rgba
    if image is not None:
        node = m.node_tree.nodes.new("ShaderNodeTexImage")
        node.image = image
        m.node_tree.links.new(node.outputs["Color"], b.inputs["Base Color"])
    return m


def new_object(name, mesh_name, V, F, smooth=True):
    me = bpy.data.meshes.new(mesh_name)
    me.from_pydata([tuple(map(float, v)) for v in V], [], F)
    me.validate(verbose=False)
    me.update()
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    me.polygons.foreach_set("use_smooth", np.full(len(me.polygons), bool(smooth)))
    return ob


def smart_unwrap(ob):
    """Blender's Smart UV Project on every face (UV map ``UVMap``)."""
    if not ob.data.uv_layers:
        ob.data.uv_layers.new(name="UVMap")
    bpy.ops.object.select_all(action="DESELECT")
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.smart_project(angle_limit=math.radians(66.0), island_margin=0.02)
    bpy.ops.object.mode_set(mode="OBJECT")


def tube(segments, rings, length, radius):
    """A tube along +x: ``rings`` rings of ``segments`` vertices, side quads, an n-gon at each end."""
    x = np.repeat(np.linspace(0.0, length, rings), segments)
    a = np.tile(2.0 * math.pi * np.arange(segments) / segments, rings)
    V = np.stack([x, radius * np.cos(a), radius * np.sin(a)], axis=1)
    F = []
    for j in range(rings - 1):
        for i in range(segments):
            p, q = j * segments + i, j * segments + (i + 1) % segments
            F.append((p, q, q + segments, p + segments))
    F.append(tuple(range(segments))[::-1])
    F.append(tuple((rings - 1) * segments + i for i in range(segments)))
    return V, F


def key_transform(ob, keys):
    """Keyframe ``location``, ``rotation_euler``, ``scale`` at ``{frame: (loc, rot, scale)}``."""
    for f, (loc, rot, scale) in keys.items():
        ob.location, ob.rotation_euler, ob.scale = loc, rot, scale
        for path in ("location", "rotation_euler", "scale"):
            ob.keyframe_insert(path, frame=f)


def build_rig_scene(folder: Path, n_frames: int):
    """An arm deformed by a two-bone armature (whose object also moves) beside a cube prop moved by its
    own transform; materials ``ArmSkin`` and ``PropMetal`` (with an image texture), UVs on both."""
    arm = bpy.data.armatures.new("RigData")
    rig = bpy.data.objects.new("Rig", arm)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    upper = arm.edit_bones.new("Upper")
    upper.head, upper.tail = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)
    lower = arm.edit_bones.new("Lower")
    lower.head, lower.tail = (1.0, 0.0, 0.0), (2.0, 0.0, 0.0)
    lower.parent, lower.use_connect = upper, True
    bpy.ops.object.mode_set(mode="OBJECT")
    V, F = tube(8, 9, 2.0, 0.2)
    ob = new_object("Arm", "ArmMesh", V, F)
    ob.data.materials.append(scene_material("ArmSkin", (0.9, 0.7, 0.6, 1.0)))
    smart_unwrap(ob)
    t = np.clip((V[:, 0] - 0.75) / 0.5, 0.0, 1.0)  # the elbow blends over x in 0.75..1.25
    g_up, g_lo = ob.vertex_groups.new(name="Upper"), ob.vertex_groups.new(name="Lower")
    for k in range(len(V)):
        if t[k] < 1:
            g_up.add([k], float(1.0 - t[k]), "REPLACE")
        if t[k] > 0:
            g_lo.add([k], float(t[k]), "REPLACE")
    ob.modifiers.new("Armature", "ARMATURE").object = rig
    ob.parent = rig
    pose = rig.pose.bones
    for name in ("Upper", "Lower"):
        pose[name].rotation_mode = "XYZ"
    mid = (n_frames + 1) // 2
    for f, (a, b) in {1: (0.0, 0.0), mid: (35.0, 75.0), n_frames: (-15.0, 25.0)}.items():
        pose["Upper"].rotation_euler = (0.0, 0.0, math.radians(a))
        pose["Lower"].rotation_euler = (math.radians(b), 0.0, 0.0)
        pose["Upper"].keyframe_insert("rotation_euler", frame=f)
        pose["Lower"].keyframe_insert("rotation_euler", frame=f)
    rig.location = (0.0, 0.0, 0.5)
    rig.keyframe_insert("location", frame=1)
    rig.location = (0.0, 0.5, 0.8)
    rig.keyframe_insert("location", frame=n_frames)
    # the prop: Blender's cube (its own UVs), a 4 x 4 texture feeding the base colour
    img = bpy.data.images.new("metal", 4, 4)
    px = np.linspace(0.3, 0.9, 64).reshape(16, 4).astype(np.float32)
    px[:, 3] = 1.0
    img.pixels.foreach_set(px.ravel())
    (folder / "textures").mkdir(parents=True, exist_ok=True)
    img.filepath_raw = str(folder / "textures" / TEXTURE_PNG)
    img.file_format = "PNG"
    img.save()
    img.filepath = "//textures/" + TEXTURE_PNG
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0.0, -1.5, 0.3))
    prop = bpy.context.active_object
    prop.name, prop.data.name = "Prop", "PropMesh"
    prop.data.materials.append(scene_material("PropMetal", (0.5, 0.55, 0.6, 1.0), 1.0, 0.3, image=img))
    key_transform(prop, {1: ((0.0, -1.5, 0.3), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
                         mid: ((1.0, -1.2, 0.8), (0.3, 0.5, 1.2), (1.3, 1.3, 1.3)),
                         n_frames: ((2.0, -1.5, 0.3), (0.0, 0.2, 2.5), (0.8, 0.8, 0.8))})


def build_face_scene(folder: Path, n_frames: int):
    """A smooth head (Blender's UV sphere) with two shape keys, ``Smile`` and ``Blink``, keyed on every
    frame; material ``FaceSkin`` (base colour 0.9, 0.7, 0.6)."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=1.0)
    ob = bpy.context.active_object
    ob.name, ob.data.name = "Face", "FaceMesh"
    ob.data.materials.append(scene_material("FaceSkin", (0.9, 0.7, 0.6, 1.0)))
    ob.data.polygons.foreach_set("use_smooth", np.ones(len(ob.data.polygons), dtype=bool))
    V = np.array([v.co for v in ob.data.vertices], dtype=np.float64)
    ob.shape_key_add(name="Basis", from_mix=False)
    smile = ob.shape_key_add(name="Smile", from_mix=False)
    blink = ob.shape_key_add(name="Blink", from_mix=False)
    P = V.copy()
    m = (V[:, 1] < -0.5) & (V[:, 2] < 0.0)
    P[m, 2] += 0.3 * np.abs(V[m, 0])
    smile.data.foreach_set("co", P.astype(np.float32).ravel())
    Q = V.copy()
    m = (V[:, 1] < -0.3) & (V[:, 2] > 0.2)
    Q[m, 2] -= 0.25 * V[m, 2]
    blink.data.foreach_set("co", Q.astype(np.float32).ravel())
    for f in range(1, n_frames + 1):
        s = (f - 1) / (n_frames - 1)
        smile.value = math.sin(math.pi * s)
        blink.value = max(0.0, math.sin(3.0 * math.pi * s))
        smile.keyframe_insert("value", frame=f)
        blink.keyframe_insert("value", frame=f)


def build_panel_scene(folder: Path, n_frames: int):
    """A thin octagonal panel (two 8-gons and 8 side quads) with a point colour attribute ``Col``,
    tapered by an animated Simple Deform modifier (its 8-gons stay planar, its sides tilt) and given
    custom normals by a Weighted Normal modifier after it, while the object turns; material
    ``PanelPaint``."""
    n = 8
    a = 2.0 * math.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), 0.6 * np.sin(a), np.zeros(n)], axis=1)
    V = np.vstack([ring, ring + [0.0, 0.0, 0.1]])
    F = [tuple(range(n))[::-1], tuple(range(n, 2 * n))]
    F += [(i, (i + 1) % n, (i + 1) % n + n, i + n) for i in range(n)]
    ob = new_object("Panel", "PanelMesh", V, F)
    ob.data.materials.append(scene_material("PanelPaint", (0.2, 0.6, 0.3, 1.0)))
    smart_unwrap(ob)
    col = ob.data.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
    k = np.arange(2 * n)
    rgba = np.stack([0.5 + 0.5 * np.cos(k), 0.5 + 0.5 * np.sin(k), k / (2.0 * n), np.ones(2 * n)], axis=1)
    col.data.foreach_set("color", rgba.astype(np.float32).ravel())
    ob.data.color_attributes.active_color = col
    taper = ob.modifiers.new("Taper", "SIMPLE_DEFORM")
    taper.deform_method, taper.deform_axis = "TAPER", "Z"
    ob.modifiers.new("WeightedNormal", "WEIGHTED_NORMAL")
    for f, factor, r in ((1, 0.0, 0.0), (n_frames, -4.0, 1.2)):
        taper.factor = factor
        taper.keyframe_insert("factor", frame=f)
        ob.rotation_euler = (0.3 * r, 0.0, r)
        ob.keyframe_insert("rotation_euler", frame=f)


def build_mover_scene(folder: Path, n_frames: int):
    """A torus moved only by its node transform (location, rotation, non-uniform scale keys) under an
    empty ``Pivot`` that turns; material ``MoverRed``."""
    piv = bpy.data.objects.new("Pivot", None)
    bpy.context.scene.collection.objects.link(piv)
    bpy.ops.mesh.primitive_torus_add(major_segments=12, minor_segments=4, major_radius=0.5, minor_radius=0.15)
    ob = bpy.context.active_object
    ob.name, ob.data.name = "Mover", "MoverMesh"
    ob.data.materials.append(scene_material("MoverRed", (0.8, 0.1, 0.1, 1.0)))
    ob.parent = piv
    mid = n_frames // 2
    key_transform(ob, {1: ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
                       mid: ((2.0, 0.0, 0.5), (1.0, 0.5, 0.0), (1.5, 1.0, 1.5)),
                       n_frames: ((1.5, 0.0, 1.0), (2.0, 0.0, 1.0), (0.7, 1.0, 0.7))})
    piv.location = (0.2, 0.1, 0.0)
    for f, r in ((1, 0.0), (n_frames, 3.0)):
        piv.rotation_euler = (0.0, 0.0, r)
        piv.keyframe_insert("rotation_euler", frame=f)


SCENES = {"rig": build_rig_scene, "face": build_face_scene, "panel": build_panel_scene,
          "mover": build_mover_scene}


def scene_truth(n_frames):
    """Blender's evaluated world-space meshes, per mesh object (sorted by name), per frame.

    Returns ``(arrays, objects)``: npz-ready arrays named ``<object>.<what>`` -- ``positions (F, N, 3)``,
    ``corner_normals (F, L, 3)`` (world space), ``loop_total (P,)``, ``corner_verts (L,)``,
    ``uv (L, 2)``, ``material_index (P,)``, ``colors (N, 4)`` (linear, when the mesh has a point
    colour attribute) -- and per object its names, materials and counts for the manifest.
    """
    sc = bpy.context.scene
    obs = sorted((o for o in sc.objects if o.type == "MESH"), key=lambda o: o.name)
    arrays, objects = {}, []
    for ob in obs:
        pos, nrm = [], []
        for k in range(n_frames):
            sc.frame_set(FRAME_START + k)
            dg = bpy.context.evaluated_depsgraph_get()
            ob_eval = ob.evaluated_get(dg)
            me = ob_eval.to_mesh()
            co = np.empty(3 * len(me.vertices), np.float32)
            me.vertices.foreach_get("co", co)
            cn = np.empty(3 * len(me.loops), np.float32)
            me.corner_normals.foreach_get("vector", cn)
            mw = np.array(ob_eval.matrix_world, dtype=np.float64)
            if k == 0:
                arr = mesh_arrays(me)
            ob_eval.to_mesh_clear()
            pos.append(co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3])
            n = cn.reshape(-1, 3) @ np.linalg.inv(mw[:3, :3])  # normals: the inverse transpose
            nrm.append(n / np.linalg.norm(n, axis=1, keepdims=True))
        sc.frame_set(FRAME_START)
        key = ob.name
        arrays[f"{key}.positions"] = np.stack(pos).astype(np.float32)
        arrays[f"{key}.corner_normals"] = np.stack(nrm).astype(np.float32)
        for name in ("loop_total", "corner_verts", "material_index"):
            arrays[f"{key}.{name}"] = arr[name]
        if arr["uv"] is not None:
            arrays[f"{key}.uv"] = arr["uv"]
        info = {"name": ob.name, "mesh": ob.data.name, "vertices": int(len(arr["co"])),
                "polygons": int(len(arr["loop_total"])),
                "polygons_by_corners": corner_histogram(arr["loop_total"]),
                "materials": [], "uv_layers": [u.name for u in ob.data.uv_layers],
                "shape_keys": [b.name for b in ob.data.shape_keys.key_blocks] if ob.data.shape_keys else [],
                "modifiers": [m.type for m in ob.modifiers],
                "parent": ob.parent.name if ob.parent else None}
        for m in ob.data.materials:
            bsdf = m.node_tree.nodes.get("Principled BSDF")
            images = [nd.image.filepath for nd in m.node_tree.nodes if nd.type == "TEX_IMAGE" and nd.image]
            info["materials"].append({
                "name": m.name,
                "base_color": [round(float(x), 6) for x in bsdf.inputs["Base Color"].default_value],
                "metallic": round(float(bsdf.inputs["Metallic"].default_value), 6),
                "roughness": round(float(bsdf.inputs["Roughness"].default_value), 6), "images": images})
        if ob.data.color_attributes:
            ca = ob.data.color_attributes.active_color
            c = np.empty(4 * len(ca.data), np.float32)
            ca.data.foreach_get("color", c)
            arrays[f"{key}.colors"] = c.reshape(-1, 4)
            info["color_attribute"] = {"name": ca.name, "domain": ca.domain, "data_type": ca.data_type}
        if ob.find_armature() is not None:
            info["armature"] = {"object": ob.find_armature().name,
                                "bones": [b.name for b in ob.find_armature().data.bones]}
        objects.append(info)
    return arrays, objects


def export_scene(name: str, folder: Path, n_frames: int) -> dict:
    """Build scene ``name``, export it with every exporter at its defaults (animation ticked), and
    write its ground truth (``truth.npz``); returns its manifest entry."""
    reset_scene()
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = FRAME_START, FRAME_START + n_frames - 1
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    SCENES[name](folder, n_frames)
    sc.frame_set(FRAME_START)
    exports = {
        f"{name}.usdc": ("bpy.ops.wm.usd_export", {"export_animation": True}),
        f"{name}.glb": ("bpy.ops.export_scene.gltf", {}),
        f"{name}.abc": ("bpy.ops.wm.alembic_export", {}),
        f"obj/{name}.obj": ("bpy.ops.wm.obj_export", {"export_animation": True, "start_frame": sc.frame_start,
                                                      "end_frame": sc.frame_end}),
    }
    (folder / "obj").mkdir()
    for file, (op, opts) in exports.items():
        mod, fn = op.split(".")[2:]
        getattr(getattr(bpy.ops, mod), fn)(filepath=str(folder / file), **opts)
    if (folder / "obj" / "textures").exists():
        shutil.rmtree(folder / "obj" / "textures")
    arrays, objects = scene_truth(n_frames)
    np.savez_compressed(folder / "truth.npz", **arrays)
    files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    return {
        "frames": n_frames, "frame_start": FRAME_START, "fps": FPS, "objects": objects, "files": files,
        "exports": {f: {"operator": op, **opts} for f, (op, opts) in exports.items()},
        "coordinates": "truth.npz: Blender world space (Z up); USD keeps it; glTF, Alembic and OBJ are Y up "
                       "(Blender (x, y, z) -> (x, z, -y))",
    }


def export_scenes(out: Path, names=None) -> dict:
    manifest = {"generator": "samples/blender_export.py scenes", "blender_version": bpy.app.version_string,
                "scenes": {}}
    for name in names or SCENES:
        manifest["scenes"][name] = export_scene(name, out / name, SCENE_FRAMES[name])
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def main(argv=None):
    here = Path(__file__).resolve().parent
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="build the creature and write the fixtures and the manifest")
    ex.add_argument("--out", type=Path, default=here.parent / "tests" / "data", help="fixture root folder")
    ex.add_argument("--frames", type=int, default=10, help="frames (default 10; an even count)")
    sc = sub.add_parser("scenes", help="build the issue-18 scenes, export them and write their ground truth")
    sc.add_argument("--out", type=Path, default=here.parent / "tests" / "data" / "blender-scenes",
                    help="output folder (one subfolder per scene)")
    sc.add_argument("names", nargs="*", choices=[[], *SCENES], help="scenes to make (default: all)")
    pr = sub.add_parser("probe", help="import files with Blender and write what it sees as JSON")
    pr.add_argument("kind", choices=["obj", "usd", "abc", "gltf", "cache", "scene"])
    pr.add_argument("--scene-kind", choices=["obj", "usd", "abc", "gltf"],
                    help="scene: the files' kind (every mesh object, per frame; OBJ: one file per frame)")
    pr.add_argument("files", nargs="+", type=Path, help="obj: frame files; cache: REST.obj CACHE; else FILE")
    pr.add_argument("--json", type=Path, required=True, help="where to write the result")
    pr.add_argument("--frames", type=int, nargs=2, metavar=("FIRST", "LAST"), help="scene frames to evaluate")
    args = ap.parse_args(argv)

    if args.command == "scenes":
        m = export_scenes(args.out, args.names or None)
        print(json.dumps({k: v["files"] for k, v in m["scenes"].items()}, indent=1))
        return 0
    if args.command == "export":
        if args.frames < 4 or args.frames % 2:
            ap.error("--frames must be an even number >= 4 (the twist must never pass through zero)")
        m = export_all(args.out, args.frames)
        print(json.dumps(m["checks"], indent=1))
        return 0
    if args.kind == "scene":
        if args.scene_kind is None:
            ap.error("probe scene needs --scene-kind")
        result = describe_scene(args.scene_kind, args.files, frames=args.frames)
    elif args.kind == "obj":
        result = {"blender_version": bpy.app.version_string, "files": [describe_obj(p) for p in args.files]}
    elif args.kind == "cache":
        if len(args.files) != 2:
            ap.error("probe cache takes REST.obj CACHE")
        result = describe_animation("cache", args.files[1], rest=args.files[0])
    else:
        if len(args.files) != 1:
            ap.error(f"probe {args.kind} takes one file")
        result = describe_animation(args.kind, args.files[0], frames=args.frames)
    result["blender_version"] = bpy.app.version_string
    args.json.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1 :]))
