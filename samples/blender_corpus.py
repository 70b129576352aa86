"""A tuning corpus of varied motion, made with Blender: rigs, cloth, soft bodies, waves, shape keys.

Our defaults were once tuned on ``samples/make_sample.py`` alone, whose single procedural gait does not
look like real captures (issue 17). This script builds scenes procedurally in an empty Blender scene (no
downloaded assets), evaluates every frame through the depsgraph (the evaluated, world-space mesh: rig
deformation, simulation caches and modifier stacks applied) and writes each scene as an OBJ frame folder
``NAME/0001.obj ...`` with the same polygons in every frame. Run it with a Python that has Blender as a
module (``bpy`` 5.0.1, see docs/blender.md)::

    /work/bpyenv/bin/python samples/blender_corpus.py --list
    /work/bpyenv/bin/python samples/blender_corpus.py --out /work/lab/corpus
    /work/bpyenv/bin/python samples/blender_corpus.py --set heldout --out /work/lab/corpus-heldout
    /work/bpyenv/bin/python samples/blender_corpus.py --out /tmp/c --scenes cloth-drape,ocean \
        --frames 40 --scale 0.3

Two sets of the same scenes: ``tuning`` (the default) is for choosing defaults and parameters; ``heldout``
changes every seed, action order, proportion and simulation parameter and is for reporting only, beside the
real captures (horse-gallop, cow). Nobody tunes on ``heldout`` and nobody reports ``tuning`` as a result.
The output folder gets a ``manifest.json`` (per sequence: frames, vertices, faces, description, the
command that makes it again, CPU and wall seconds, a SHA-256 of its files) and refuses to mix sets.

Written files: ``v x y z`` with 6 decimals in the OBJ exporter's axes (Blender's ``(x, y, z)`` is written
``(x, z, -y)``: Y up, -Z forward) and ``f`` lines of Blender's polygons (quads, triangles, n-gons) as they
are, 1-based, the same in every frame. One scene (``deform-stack``) is written by Blender's own OBJ
exporter instead (``vt``/``vn``/``s`` statements, frames renamed to ``0001.obj ...``). Deterministic:
every random choice comes from ``numpy.random.default_rng(seed)``; two runs give identical files (the
manifest's ``sha256``). ``--scale`` multiplies the vertex count (approximately: grid resolutions, voxel
sizes and subdivision levels follow it); ``--frames`` replaces every selected scene's frame count.

Scenes (the same names in both sets; what differs in ``heldout`` is said in brackets):

* ``humanoid-actions``: a humanoid body made from a skin-modifier skeleton, voxel-remeshed and decimated
  into one closed irregular triangle mesh (about 10k vertices), deformed by a 17-bone armature with
  automatic (bone-heat) weights. One clip of 600 frames changes character: walk, slow to a stop, idle
  breathing, a crouch-and-jump with a landing, a stepping turn on the spot, then a raised-arm wave; the
  body travels and turns in the world. [heldout: a taller, slimmer body as skin + subdivision quads, 500
  frames: wave, walk, turn, run, jump, crouch.]
* ``quadruped-actions``: a four-legged animal (body, neck, head, tail, four three-bone legs) from a skin
  skeleton with subdivision-surface quads (about 11k vertices), bone-heat weights, 500 frames: a four-beat
  walk, a trot, a stop, sitting down on its hind legs with the chest raised, a head shake while sitting,
  standing up and walking off. [heldout: longer neck and legs, voxel-remeshed triangles, 400 frames:
  gallop, stop, lie down, tail wag, stand, trot.]
* ``cloth-drape``: a 64 x 64 cloth grid (4,096 vertices) dropped from 1.2 m onto a sphere resting on a
  floor, Blender's cloth simulation (cotton-like, collisions with both), baked to its point cache before
  the frames are read; 200 frames of falling, wrapping, sliding and settling. [heldout: a 72 x 56 silk-like
  sheet, rotated, falling onto a box and a cylinder, 180 frames.]
* ``cloth-flag``: a 96 x 48 flag (4,608 vertices) pinned along its pole edge, blown by a wind field with
  noise and a turbulence field, 300 frames of travelling ripples and flapping. [heldout: 84 x 56, the wind
  turning and gusting (keyed strength), silkier cloth, 280 frames.]
* ``softbody-cube``: a subdivided cube (3,176 vertices, 22 cuts per edge) as a soft body without goal,
  thrown tumbling onto a floor: impact squash, bounces, wobble and rest, 250 frames. [heldout: a soft
  torus (96 x 36 = 3,456 vertices) dropped onto a tilted plane, sliding off, 220 frames.]
* ``ocean``: Blender's Ocean modifier generating a 98 x 98 grid (9,604 vertices) with choppy Phillips-
  spectrum waves (horizontal as well as vertical displacement), 400 frames of its time running at 1 s per
  24 frames. [heldout: JONSWAP spectrum, other seed, wind and choppiness, 86 x 86, 300 frames.]
* ``face-rig``: a head-like blob (an icosphere of 10,242 vertices shaped into a skull, jaw, nose and neck)
  with five analytic shape keys (jaw open, smile, brow raise, cheek puff, squint) driven by smooth random
  curves and bursts of "talking", while a two-bone neck/head armature nods, turns and tilts it; 500 frames.
  [heldout: a UV-sphere blob (128 x 64), other curves and proportions, 400 frames.]
* ``humanoid-long``: the long and large one: a voxel-remeshed humanoid of about 40k vertices (quads),
  1,200 frames cycling a seeded random sequence of walk, run, jump, turn, wave, crouch and idle with
  cross-fades; bone-heat weights. [heldout: other seed and proportions, about 35k vertices, 1,000 frames.]
* ``robot-arm``: rigid parts (base, turntable, shoulder, two links, wrist, hand, two fingers: subdivided
  boxes, cylinders and spheres, about 5k vertices, 10 connected components) joined into one mesh, each
  part bound with weight 1 to one bone, so everything moves by rigid transforms; sparse keyframes with
  Blender's Bezier interpolation, 480 frames of pick-and-place moves with the gripper opening and
  closing. [heldout: longer links, another key sequence, 400 frames.]
* ``deform-stack``: a tube (96 segments x 100 rings, n-gon caps: 9,600 vertices) under a stack of
  Simple Deform modifiers (twist, bend, taper) whose angles follow keyed curves, 300 frames, written by
  Blender's own OBJ exporter (``vn`` and ``s`` lines beside ``v`` and ``f``). [heldout: a square bar 64 x 120
  with stretch and twist, 250 frames.]
* ``wave-pool``: a 100 x 100 grid (10,000 vertices) with three Wave modifiers (ripples from different
  centres starting at different times, damped) and a Displace modifier whose cloud texture is read
  through a moving empty, like a flowing surface; 300 frames. [heldout: 90 x 110, two ripples, Voronoi
  texture, another path, 260 frames.]
* ``gait-trot``: ``samples/make_sample.py`` (the procedural gait, no Blender) with another seed and mesh
  than the bundled sample: 400 frames, seed 11, ``--freq 18`` (3,242 vertices), a gait cycle per 25
  frames. [heldout: ``gait-travel``'s heldout counterpart only.]
* ``gait-travel``: ``samples/make_sample.py``, 800 frames walking 12 body lengths, seed 23, ``--freq 20``
  (4,002 vertices). [heldout: 600 frames, 6 lengths, 30 cycles, seed 101, ``--freq 22`` (4,842 vertices).]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
FPS = 24
FRAME_START = 1
SETS = ("tuning", "heldout")
# Blender (x, y, z) -> OBJ exporter defaults (forward -Z, up Y): (x, z, -y)
OBJ_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

bpy = None  # Blender's modules, imported by load_blender() only when a Blender scene is built
bmesh = None


def load_blender():
    """Import bpy and bmesh (only in a Python that has Blender as a module)."""
    global bpy, bmesh
    if bpy is None:
        try:
            import bpy as _bpy  # first: importing bpy puts Blender's own modules (bmesh) on the path

            _bmesh = importlib.import_module("bmesh")
        except ImportError as exc:
            raise SystemExit(
                f"blender_corpus.py: this scene needs Blender as a module (bpy 5.0.1), "
                f"which {sys.executable} "
                f"cannot import ({exc}); run it with /work/bpyenv/bin/python (docs/blender.md)"
            ) from None
        bpy, bmesh = _bpy, _bmesh


# ----------------------------------------------------------------------------------------------------
# the scene table


@dataclass(frozen=True)
class Scene:
    """One corpus sequence: its builder and the parameters of each set (``frames``, ``seed``, ...)."""

    name: str
    build: str  # name of the builder function (``build_<...>``) or "make_sample"
    tuning: dict = field(default_factory=dict)
    heldout: dict = field(default_factory=dict)


SCENES = [
    Scene(
        "humanoid-actions",
        "build_humanoid",
        tuning=dict(
            frames=600,
            vertices=10000,
            seed=1,
            body="voxel-tris",
            build_seed=3,
            actions=[("walk", 110), ("idle", 70), ("jump", 70), ("turn", 90), ("wave", 120), ("idle", 140)],
        ),
        heldout=dict(
            frames=500,
            vertices=12000,
            seed=101,
            body="skin-quads",
            build_seed=103,
            tall=1.12,
            actions=[("wave", 90), ("walk", 90), ("turn", 70), ("run", 80), ("jump", 70), ("crouch", 100)],
        ),
    ),
    Scene(
        "quadruped-actions",
        "build_quadruped",
        tuning=dict(
            frames=500,
            vertices=11000,
            seed=2,
            body="skin-quads",
            legs=1.0,
            neck=1.0,
            actions=[
                ("walk", 100),
                ("trot", 90),
                ("stand", 40),
                ("sit", 60),
                ("shake", 70),
                ("stand", 50),
                ("walk", 90),
            ],
        ),
        heldout=dict(
            frames=400,
            vertices=9000,
            seed=102,
            body="voxel-tris",
            legs=1.2,
            neck=1.5,
            actions=[("gallop", 90), ("stand", 40), ("lie", 110), ("wag", 50), ("stand", 40), ("trot", 70)],
        ),
    ),
    Scene(
        "cloth-drape",
        "build_cloth_drape",
        tuning=dict(frames=200, grid=(64, 64), seed=3, obstacle="sphere", cloth="cotton", tilt=0.0),
        heldout=dict(frames=180, grid=(72, 56), seed=103, obstacle="box+cylinder", cloth="silk", tilt=0.35),
    ),
    Scene(
        "cloth-flag",
        "build_cloth_flag",
        tuning=dict(frames=300, grid=(96, 48), seed=4, wind=2500.0, gusts=False, cloth="cotton"),
        heldout=dict(frames=280, grid=(84, 56), seed=104, wind=2000.0, gusts=True, cloth="silk"),
    ),
    Scene(
        "softbody-cube",
        "build_softbody",
        tuning=dict(frames=250, seed=5, shape="cube", cuts=22, floor_tilt=0.0),
        heldout=dict(frames=220, seed=105, shape="torus", segments=(96, 36), floor_tilt=0.3),
    ),
    Scene(
        "ocean",
        "build_ocean",
        tuning=dict(frames=400, resolution=16, seed=6, spectrum="PHILLIPS", wind=30.0, chop=1.2, size=60.0),
        heldout=dict(frames=300, resolution=14, seed=106, spectrum="JONSWAP", wind=18.0, chop=0.7, size=40.0),
    ),
    Scene(
        "face-rig",
        "build_face",
        tuning=dict(frames=500, seed=7, sphere="ico", subdiv=6, jaw=1.0),
        heldout=dict(frames=400, seed=107, sphere="uv", uv=(128, 64), jaw=1.3),
    ),
    Scene(
        "humanoid-long",
        "build_humanoid",
        tuning=dict(
            frames=1200, vertices=40000, seed=8, body="voxel-quads", build_seed=8, random_actions=True
        ),
        heldout=dict(
            frames=1000,
            vertices=35000,
            seed=108,
            body="voxel-quads",
            build_seed=108,
            tall=0.94,
            random_actions=True,
        ),
    ),
    Scene(
        "robot-arm",
        "build_robot",
        tuning=dict(frames=480, seed=9, links=(0.9, 0.75), moves=8),
        heldout=dict(frames=400, seed=109, links=(1.1, 0.85), moves=7),
    ),
    Scene(
        "deform-stack",
        "build_deform_stack",
        tuning=dict(frames=300, seed=10, section="round", grid=(96, 100)),
        heldout=dict(frames=250, seed=110, section="square", grid=(64, 120)),
    ),
    Scene(
        "wave-pool",
        "build_wave_pool",
        tuning=dict(frames=300, seed=11, grid=(100, 100), waves=3, texture="CLOUDS"),
        heldout=dict(frames=260, seed=111, grid=(90, 110), waves=2, texture="VORONOI"),
    ),
    Scene(
        "gait-trot",
        "make_sample",
        tuning=dict(frames=400, seed=11, freq=18, travel=0.0, cycles=None),
        heldout={},
    ),
    Scene(
        "gait-travel",
        "make_sample",
        tuning=dict(frames=800, seed=23, freq=20, travel=12.0, cycles=None),
        heldout=dict(frames=600, seed=101, freq=22, travel=6.0, cycles=30.0),
    ),
]
BY_NAME = {s.name: s for s in SCENES}


def scene_descriptions(doc: str = __doc__) -> dict:
    """``{name: paragraph}`` from the module docstring's scene list (the one place they are written)."""
    out = {}
    for m in re.finditer(r"^\* ``([a-z0-9-]+)``: (.*?)(?=^\* ``|\Z)", doc, flags=re.M | re.S):
        out[m.group(1)] = " ".join(m.group(2).split())
    return out


def description_for(name: str, set_name: str) -> str:
    """The docstring paragraph for this set: the bracket is the held-out variant, the rest the tuning one."""
    text = scene_descriptions()[name]
    m = re.search(r"\s*\[heldout: (.*)\]\s*$", text)
    base = text[: m.start()] if m else text
    if set_name == "heldout" and m:
        return f"{base} Held-out variant: {m.group(1)}"
    return base


# ----------------------------------------------------------------------------------------------------
# numpy helpers (no Blender)


def smoothstep(e0, e1, x):
    t = np.clip((np.asarray(x, dtype=np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def smooth_noise(rng, n, n_terms=4, f_lo=0.05, f_hi=0.4):
    """(n,) float64 smooth random curve in about [-1, 1]: a sum of sines (frequencies in Hz at FPS)."""
    t = np.arange(n) / FPS
    f = rng.uniform(f_lo, f_hi, n_terms)
    ph = rng.uniform(0.0, 2.0 * math.pi, n_terms)
    a = rng.uniform(0.5, 1.0, n_terms)
    y = (a[:, None] * np.sin(2.0 * math.pi * f[:, None] * t[None, :] + ph[:, None])).sum(0)
    return y / a.sum() * 1.6


def quat_mul(a, b):
    """Hamilton product of (..., 4) w-first quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_from_euler_zyx(e):
    """(F, 4) quaternions of (F, 3) angles (x, y, z) applied Z first, then Y, then X (about fixed axes).

    So the X rotation comes last: a leg or arm lowered by its Y or Z angle still swings forward and back
    about the (fixed) X axis."""
    h = 0.5 * np.asarray(e, dtype=np.float64)
    c, s = np.cos(h), np.sin(h)
    z0 = np.zeros(len(h))
    qx = np.stack([c[:, 0], s[:, 0], z0, z0], axis=1)
    qy = np.stack([c[:, 1], z0, s[:, 1], z0], axis=1)
    qz = np.stack([c[:, 2], z0, z0, s[:, 2]], axis=1)
    return quat_mul(qx, quat_mul(qy, qz))


def obj_face_block(loop_total, corner_verts) -> str:
    """The ``f`` lines of a polygon mesh (1-based), one string, made once per sequence."""
    starts = np.concatenate([[0], np.cumsum(loop_total)[:-1]])
    cv = (np.asarray(corner_verts) + 1).tolist()
    return "".join(
        "f " + " ".join(map(str, cv[s : s + k])) + "\n"
        for s, k in zip(starts.tolist(), np.asarray(loop_total).tolist(), strict=True)
    )


def obj_vertex_block(P) -> str:
    """``v`` lines with 6 decimals of (N, 3) positions in OBJ axes."""
    return ("v %.6f %.6f %.6f\n" * len(P)) % tuple(np.asarray(P, dtype=np.float64).ravel().tolist())


# ----------------------------------------------------------------------------------------------------
# Blender helpers


def reset_scene(n_frames):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.fps = FPS
    sc.render.fps_base = 1.0
    sc.frame_start = FRAME_START
    sc.frame_end = FRAME_START + n_frames - 1
    return sc


def link(ob):
    bpy.context.scene.collection.objects.link(ob)
    return ob


def object_from_arrays(name, V, faces=(), edges=()):
    me = bpy.data.meshes.new(name)
    me.from_pydata(np.asarray(V, dtype=np.float64).tolist(), list(edges), [list(map(int, f)) for f in faces])
    me.validate(verbose=False)
    me.update()
    return link(bpy.data.objects.new(name, me))


def object_from_bmesh(name, bm):
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    me.update()
    return link(bpy.data.objects.new(name, me))


def apply_modifiers(ob):
    """Replace the object's mesh by its evaluated mesh (all modifiers applied) and drop the modifiers."""
    dg = bpy.context.evaluated_depsgraph_get()
    me = bpy.data.meshes.new_from_object(ob.evaluated_get(dg))
    old = ob.data
    ob.modifiers.clear()
    ob.data = me
    bpy.data.meshes.remove(old)
    return ob


def vertex_array(me):
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def key_curve(id_data, data_path, values, index=-1, frames=None):
    """Key ``values`` (one per frame from FRAME_START, or at ``frames``) on one F-curve of ``id_data``."""
    values = np.asarray(values, dtype=np.float64)
    frames = FRAME_START + np.arange(len(values)) if frames is None else np.asarray(frames, dtype=np.float64)
    ad = id_data.animation_data_create()
    if ad.action is None:
        ad.action = bpy.data.actions.new(f"{id_data.name}Action")
    fc = ad.action.fcurve_ensure_for_datablock(id_data, data_path, index=index)
    fc.keyframe_points.add(len(values))
    co = np.empty(2 * len(values))
    co[0::2], co[1::2] = frames, values
    fc.keyframe_points.foreach_set("co", co)
    fc.update()
    return fc


def key_vector(id_data, data_path, values):
    """Key an (F, k) array on the k channels of a vector property, one key per frame."""
    values = np.asarray(values, dtype=np.float64)
    for i in range(values.shape[1]):
        key_curve(id_data, data_path, values[:, i], index=i)


class quiet_stdout:
    """Silence Blender's C-level prints (the bake prints a line per frame) inside a ``with``."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)

    def __exit__(self, *exc):
        sys.stdout.flush()
        os.dup2(self.saved, 1)
        os.close(self.saved)


def bake(point_cache, n_frames):
    """Bake a simulation's point cache over the scene range (cloth, soft body)."""
    point_cache.frame_start = FRAME_START
    point_cache.frame_end = FRAME_START + n_frames - 1
    sc = bpy.context.scene
    with quiet_stdout(), bpy.context.temp_override(scene=sc, point_cache=point_cache):
        result = bpy.ops.ptcache.bake(bake=True)
    if "FINISHED" not in result or not point_cache.is_baked:
        raise RuntimeError(f"baking the point cache failed: {result}")


def add_collision(ob, friction=0.5):
    """Make ``ob`` an obstacle for cloth and soft bodies, its face normals pointing outwards."""
    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces[:])
    bm.to_mesh(ob.data)
    bm.free()
    ob.modifiers.new("Collision", "COLLISION")
    ob.collision.use_culling = False
    ob.collision.thickness_outer = 0.03
    ob.collision.cloth_friction = 10.0 * friction
    ob.collision.friction_factor = friction
    return ob


def floor(size=12.0, tilt=0.0, z=0.0):
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=size / 2)
    ob = object_from_bmesh("Floor", bm)
    ob.location = (0.0, 0.0, z)
    ob.rotation_euler = (tilt, 0.0, 0.0)
    return add_collision(ob)


# ----------------------------------------------------------------------------------------------------
# bodies from skin skeletons


def skin_body(name, nodes, edges, radii, root, body, target, seed):
    """A closed body mesh around a skeleton of points and edges (Skin modifier), at about ``target`` vertices.

    ``body``: "skin-quads" (skin + Catmull-Clark subdivision, level chosen by ``target``: structured quads),
    "voxel-quads" (then voxel-remeshed: a closed grid-like quad mesh) or "voxel-tris" (voxel-remeshed at
    twice the target and decimated: an irregular triangle mesh like a scanned one). ``seed`` jitters the
    skin radii by up to 4 % so that two bodies of one skeleton differ.
    """
    names = list(nodes)
    idx = {n: i for i, n in enumerate(names)}
    ob = object_from_arrays(name, [nodes[n] for n in names], edges=[(idx[a], idx[b]) for a, b in edges])
    ob.modifiers.new("Skin", "SKIN")
    rng = np.random.default_rng(seed)
    skin = ob.data.skin_vertices[0].data
    for i, n in enumerate(names):
        skin[i].radius = tuple(float(r) * rng.uniform(0.96, 1.04) for r in radii[n])
        skin[i].use_root = n == root
    if body == "skin-quads":
        sub = ob.modifiers.new("Subdivision", "SUBSURF")
        sub.levels = 1
        apply_modifiers(ob)
        n1 = len(ob.data.vertices)
        level = max(0, int(round(math.log(max(target / n1, 1.0), 4.0))))
        if level:
            sub = ob.modifiers.new("Subdivision", "SUBSURF")
            sub.levels = level
            apply_modifiers(ob)
        return ob
    sub = ob.modifiers.new("Subdivision", "SUBSURF")
    sub.levels = 2
    apply_modifiers(ob)
    area = sum(p.area for p in ob.data.polygons)
    want = target * (2 if body == "voxel-tris" else 1)
    voxel = math.sqrt(1.3 * area / want)
    for _ in range(2):  # one correction of the voxel size from the count it gave
        rm = ob.modifiers.new("Remesh", "REMESH")
        rm.mode = "VOXEL"
        rm.voxel_size = voxel
        rm.adaptivity = 0.0
        dg = bpy.context.evaluated_depsgraph_get()
        n = len(ob.evaluated_get(dg).data.vertices)
        ob.modifiers.clear()
        voxel *= math.sqrt(n / want)
    rm = ob.modifiers.new("Remesh", "REMESH")
    rm.mode = "VOXEL"
    rm.voxel_size = voxel
    rm.adaptivity = 0.0
    if body == "voxel-tris":
        dec = ob.modifiers.new("Decimate", "DECIMATE")
        dec.decimate_type = "COLLAPSE"
        dec.ratio = 0.5
        dec.use_collapse_triangulate = True
    apply_modifiers(ob)
    return ob


def build_armature(name, bones):
    """An armature from ``[(bone, head, tail, parent or None, connected)]`` (armature = world space)."""
    arm = bpy.data.armatures.new(name)
    rig = link(bpy.data.objects.new(name, arm))
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    for bname, head, tail, parent, connected in bones:
        eb = arm.edit_bones.new(bname)
        eb.head, eb.tail = head, tail
        eb.roll = 0.0
        if parent:
            eb.parent = arm.edit_bones[parent]
            eb.use_connect = connected
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in rig.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return rig


def bind_automatic(body, rig):
    """Parent ``body`` to ``rig`` with automatic (bone-heat) weights; any vertex left without weight goes
    to its nearest bone (so nothing stays behind when the heat solve misses a part)."""
    bpy.ops.object.select_all(action="DESELECT")
    body.select_set(True)
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    with quiet_stdout():
        bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    n = len(body.data.vertices)
    total = np.zeros(n)
    for v in body.data.vertices:
        for g in v.groups:
            total[v.index] += g.weight
    orphan = np.flatnonzero(total < 1e-6)
    if orphan.size:
        P = vertex_array(body.data)[orphan]
        heads = np.array([b.head_local for b in rig.data.bones])
        tails = np.array([b.tail_local for b in rig.data.bones])
        d = tails - heads
        t = np.clip(np.einsum("nbk,bk->nb", P[:, None] - heads[None], d) / np.einsum("bk,bk->b", d, d), 0, 1)
        dist = np.linalg.norm(P[:, None] - (heads[None] + t[..., None] * d[None]), axis=2)
        near = dist.argmin(1)
        for b_i, bone in enumerate(rig.data.bones):
            members = orphan[near == b_i]
            if members.size:
                body.vertex_groups[bone.name].add(members.tolist(), 1.0, "REPLACE")
    return int(orphan.size)


def key_pose(rig, rotations, root_offset, location, yaw):
    """Key a rig: per-bone (F, 3) rotations (degrees converted by ``rot``; Z, then Y, then X) about the
    armature's rest axes carried by the parent bone, about each bone's head; an (F, 3)
    offset of the root bone, and the object's (F, 3) location and (F,) heading about +Z."""
    for bname, e in rotations.items():
        bone = rig.data.bones[bname]
        r = np.array(bone.matrix_local.to_quaternion(), dtype=np.float64)
        r_inv = r * np.array([1.0, -1.0, -1.0, -1.0])
        q = quat_mul(quat_mul(r_inv[None], quat_from_euler_zyx(e)), r[None])
        q *= np.where(q[:, :1] < 0, -1.0, 1.0)  # one hemisphere: no flips between frames
        key_vector(rig, f'pose.bones["{bname}"].rotation_quaternion', q)
    root = rig.data.bones[0]
    R = np.array(root.matrix_local.to_3x3(), dtype=np.float64)
    key_vector(rig, f'pose.bones["{root.name}"].location', np.asarray(root_offset) @ R)  # R^T d per frame
    key_vector(rig, "location", location)
    key_curve(rig, "rotation_euler", yaw, index=2)


# ----------------------------------------------------------------------------------------------------
# motion: actions as functions of time, cross-faded into one clip


def blend_actions(timeline, n_frames, fns, rng, blend=14):
    """Cross-fade actions ``[(name, frames)]`` into per-frame channels.

    ``fns[name](t, dur, rng)`` returns ``{channel: (F,) or (F, 3)}`` over the whole clip for local time
    ``t`` (seconds since the action's start, negative before it) and its duration ``dur`` (s). Weights ramp
    over ``blend`` frames around each boundary (smoothstep; they sum to 1). Channels missing in an action
    count as zero.
    """
    frames = np.arange(n_frames, dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum([d for _, d in timeline])[:-1]]).astype(np.float64)
    ends = starts + [d for _, d in timeline]
    ends[-1] = max(ends[-1], n_frames)
    out = {}
    for k, (name, _) in enumerate(timeline):
        w_in = (
            np.ones(n_frames) if k == 0 else smoothstep(starts[k] - blend / 2, starts[k] + blend / 2, frames)
        )
        last = k == len(timeline) - 1
        w_out = (
            np.ones(n_frames) if last else 1.0 - smoothstep(ends[k] - blend / 2, ends[k] + blend / 2, frames)
        )
        w = w_in * w_out
        if not w.any():
            continue
        ch = fns[name]((frames - starts[k]) / FPS, (ends[k] - starts[k]) / FPS, rng)
        for key, val in ch.items():
            val = np.asarray(val, dtype=np.float64)
            wk = w if val.ndim == 1 else w[:, None]
            out[key] = out.get(key, 0.0) + wk * val
    return out


def locomotion(speed, yaw_rate, start=(0.0, 0.0)):
    """Object location (F, 3) and heading (F,) from forward speed (m/s) and yaw rate (rad/s) per frame;
    the body faces -Y at heading 0."""
    yaw = np.cumsum(yaw_rate) / FPS
    fwd = np.stack([np.sin(yaw), -np.cos(yaw)], axis=1)
    xy = np.asarray(start) + np.cumsum(speed[:, None] * fwd, axis=0) / FPS
    return np.column_stack([xy, np.zeros(len(yaw))]), yaw


def rot(n, x=0.0, y=0.0, z=0.0):
    """(n, 3) Euler angles in degrees -> radians, broadcasting arrays."""
    return np.radians(np.stack(np.broadcast_arrays(x, y, z, np.zeros(n))[:3], axis=1))


# humanoid: facing -Y, Z up, T pose. Conventions (armature axes, carried by the parent): +X rotation of a
# downward leg bone swings its foot backwards (+Y), of the spine leans it forward (-Y); +Y rotation lowers
# the left arm (+X) and raises the right arm (-X); for a lowered arm, -Z (left) / +Z (right) bends the
# elbow forward and X swings it.


def humanoid_skeleton(tall=1.0):
    s = tall
    nodes = {
        "pelvis": (0, 0, 1.0 * s),
        "spine": (0, 0, 1.22 * s),
        "chest": (0, 0, 1.42 * s),
        "neck": (0, 0, 1.58 * s),
        "head": (0, -0.01, 1.7 * s),
        "top": (0, -0.01, 1.92 * s),
    }
    for side, sx in (("L", 1.0), ("R", -1.0)):
        nodes |= {
            f"hip{side}": (0.1 * sx, 0, 0.97 * s),
            f"knee{side}": (0.11 * sx, -0.01, 0.54 * s),
            f"ankle{side}": (0.12 * sx, 0.01, 0.09 * s),
            f"toe{side}": (0.12 * sx, -0.15, 0.03 * s),
            f"shoulder{side}": (0.19 * sx, 0, 1.46 * s),
            f"elbow{side}": (0.45 * sx, 0.01, 1.46 * s),
            f"wrist{side}": (0.7 * sx, 0, 1.46 * s),
            f"hand{side}": (0.82 * sx, 0, 1.46 * s),
        }
    edges = [("pelvis", "spine"), ("spine", "chest"), ("chest", "neck"), ("neck", "head"), ("head", "top")]
    radii = {
        "pelvis": (0.16, 0.11),
        "spine": (0.14, 0.1),
        "chest": (0.17, 0.11),
        "neck": (0.05, 0.05),
        "head": (0.1, 0.115),
        "top": (0.055, 0.065),
    }
    bones = [
        ("root", nodes["pelvis"], nodes["spine"], None, False),
        ("spine", nodes["spine"], nodes["chest"], "root", True),
        ("chest", nodes["chest"], nodes["neck"], "spine", True),
        ("neck", nodes["neck"], nodes["head"], "chest", True),
        ("head", nodes["head"], nodes["top"], "neck", True),
    ]
    for side in "LR":
        edges += [
            ("pelvis", f"hip{side}"),
            (f"hip{side}", f"knee{side}"),
            (f"knee{side}", f"ankle{side}"),
            (f"ankle{side}", f"toe{side}"),
            ("chest", f"shoulder{side}"),
            (f"shoulder{side}", f"elbow{side}"),
            (f"elbow{side}", f"wrist{side}"),
            (f"wrist{side}", f"hand{side}"),
        ]
        radii |= {
            f"hip{side}": (0.085, 0.085),
            f"knee{side}": (0.055, 0.055),
            f"ankle{side}": (0.04, 0.04),
            f"toe{side}": (0.035, 0.02),
            f"shoulder{side}": (0.055, 0.055),
            f"elbow{side}": (0.04, 0.04),
            f"wrist{side}": (0.03, 0.03),
            f"hand{side}": (0.04, 0.015),
        }
        bones += [
            (f"thigh.{side}", nodes[f"hip{side}"], nodes[f"knee{side}"], "root", False),
            (f"shin.{side}", nodes[f"knee{side}"], nodes[f"ankle{side}"], f"thigh.{side}", True),
            (f"foot.{side}", nodes[f"ankle{side}"], nodes[f"toe{side}"], f"shin.{side}", True),
            (f"upperarm.{side}", nodes[f"shoulder{side}"], nodes[f"elbow{side}"], "chest", False),
            (f"forearm.{side}", nodes[f"elbow{side}"], nodes[f"wrist{side}"], f"upperarm.{side}", True),
            (f"hand.{side}", nodes[f"wrist{side}"], nodes[f"hand{side}"], f"forearm.{side}", True),
        ]
    return nodes, edges, radii, bones


def _human_base(t):
    """Standing relaxed: arms down by the sides, slight breathing."""
    n = len(t)
    br = np.sin(2 * math.pi * 0.25 * t)
    return {
        "upperarm.L": rot(n, 2, 78, -4),
        "upperarm.R": rot(n, 2, -78, 4),
        "forearm.L": rot(n, 0, 0, -12),
        "forearm.R": rot(n, 0, 0, 12),
        "spine": rot(n, 1.5 * br),
        "chest": rot(n, 1.0 * br),
        "neck": rot(n, -2 * br),
        "root_offset": np.zeros((n, 3)),
        "speed": np.zeros(n),
        "yaw_rate": np.zeros(n),
    }


def _human_gait(t, freq, stride, knee, arm, bob, lean, speed):
    n = len(t)
    ch = _human_base(t)
    ph = 2 * math.pi * freq * t
    for side, off in (("L", 0.0), ("R", math.pi)):
        p = ph + off
        ch[f"thigh.{side}"] = rot(n, -stride * np.sin(p) - 0.3 * lean)
        ch[f"shin.{side}"] = rot(n, knee * (0.15 + 0.85 * np.clip(np.sin(p + 0.6 * math.pi), 0, 1) ** 1.5))
        ch[f"foot.{side}"] = rot(n, -0.35 * stride * np.cos(p))
        sgn = 1.0 if side == "L" else -1.0
        ch[f"upperarm.{side}"] = ch[f"upperarm.{side}"] + rot(n, arm * np.sin(p))
        ch[f"forearm.{side}"] = rot(n, 0, 0, -sgn * (15 + 0.6 * arm * (1 - np.sin(p)) + 0.8 * lean))
    ch["root"] = rot(n, 0.4 * lean, 0, 5 * np.sin(ph))
    ch["spine"] = ch["spine"] + rot(n, 0.4 * lean, 0, -4 * np.sin(ph))
    ch["chest"] = ch["chest"] + rot(n, 0, 0, -5 * np.sin(ph))
    ch["root_offset"] = np.column_stack([np.zeros(n), np.zeros(n), bob * (np.cos(2 * ph) - 1)])
    ch["speed"] = np.full(n, speed)
    return ch


def human_walk(t, dur, rng):
    return _human_gait(t, 0.95, 24, 55, 16, 0.025, 3, 1.3)


def human_run(t, dur, rng):
    return _human_gait(t, 1.45, 38, 95, 40, 0.05, 14, 3.2)


def human_idle(t, dur, rng):
    ch = _human_base(t)
    n = len(t)
    sway = np.sin(2 * math.pi * 0.13 * t)
    ch["root"] = rot(n, 0, 2 * sway, 3 * np.sin(2 * math.pi * 0.07 * t))
    ch["head"] = rot(n, 4 * np.sin(2 * math.pi * 0.09 * t), 0, 10 * np.sin(2 * math.pi * 0.05 * t + 1))
    return ch


def human_turn(t, dur, rng):
    """Stepping on the spot while the heading turns by 120 degrees over the action."""
    ch = _human_gait(t, 1.1, 9, 35, 6, 0.015, 0, 0.0)
    angle = math.radians(120.0)
    w = np.where((t >= 0) & (t <= dur), np.sin(math.pi * np.clip(t / dur, 0, 1)) ** 2, 0.0)
    ch["yaw_rate"] = w * angle / (0.5 * dur)
    return ch


def human_wave(t, dur, rng):
    ch = human_idle(t, dur, rng)
    n = len(t)
    w = 2 * math.pi * 1.6 * t
    ch["upperarm.R"] = rot(n, -10, 55, 10)
    ch["forearm.R"] = rot(n, 0, 40 + 25 * np.sin(w), 8 * np.sin(w + 0.5))
    ch["hand.R"] = rot(n, 0, 15 * np.sin(w + 0.8))
    ch["head"] = rot(n, -5, 0, -12)
    return ch


def human_crouch(t, dur, rng):
    ch = _human_base(t)
    n = len(t)
    d = (
        smoothstep(0, 0.8, t)
        * (1 - smoothstep(dur - 0.8, dur, t))
        * (0.8 + 0.2 * np.sin(2 * math.pi * 0.5 * t))
    )
    for side in "LR":
        ch[f"thigh.{side}"] = rot(n, -95 * d)
        ch[f"shin.{side}"] = rot(n, 130 * d)
        ch[f"foot.{side}"] = rot(n, -35 * d)
    ch["root"] = rot(n, 25 * d)
    ch["spine"] = ch["spine"] + rot(n, 15 * d)
    ch["upperarm.L"] = rot(n, -75 * d, 78, 0)
    ch["upperarm.R"] = rot(n, -75 * d, -78, 0)
    ch["root_offset"] = np.column_stack([np.zeros(n), 0.08 * d, -0.45 * d])
    return ch


def human_jump(t, dur, rng):
    """Crouch (0-35 %), push off, airborne (35-65 %, legs tucked), land into a crouch, stand up."""
    ch = _human_base(t)
    n = len(t)
    u = np.clip(t / dur, 0, 1)
    crouch = smoothstep(0.0, 0.3, u) * (1 - smoothstep(0.3, 0.38, u)) + smoothstep(0.62, 0.68, u) * (
        1 - smoothstep(0.72, 0.95, u)
    )
    air = np.clip((u - 0.35) / 0.3, 0, 1)
    height = np.where((u > 0.35) & (u < 0.65), 4 * air * (1 - air), 0.0) * 0.45
    tuck = np.sin(math.pi * air) * ((u > 0.35) & (u < 0.65))
    for side in "LR":
        ch[f"thigh.{side}"] = rot(n, -70 * crouch - 50 * tuck)
        ch[f"shin.{side}"] = rot(n, 100 * crouch + 80 * tuck)
        ch[f"foot.{side}"] = rot(n, -30 * crouch + 25 * tuck)
    ch["root"] = rot(n, 20 * crouch)
    swing = smoothstep(0.25, 0.4, u) * (1 - smoothstep(0.6, 0.8, u))
    ch["upperarm.L"] = rot(n, 40 * crouch - 150 * swing, 78, 0)
    ch["upperarm.R"] = rot(n, 40 * crouch - 150 * swing, -78, 0)
    ch["root_offset"] = np.column_stack([np.zeros(n), 0.05 * crouch, -0.3 * crouch + height])
    ch["speed"] = 1.2 * ((u > 0.3) & (u < 0.7))
    return ch


HUMAN_ACTIONS = {
    "walk": human_walk,
    "run": human_run,
    "idle": human_idle,
    "turn": human_turn,
    "wave": human_wave,
    "crouch": human_crouch,
    "jump": human_jump,
}


def random_timeline(rng, n_frames, names, lo=50, hi=130):
    """A seeded random sequence of actions (no action twice in a row) covering n_frames."""
    out, total, last = [], 0, None
    while total < n_frames:
        name = rng.choice([a for a in names if a != last])
        d = int(rng.integers(lo, hi))
        out.append((str(name), d))
        total += d
        last = name
    return out


def build_humanoid(p):
    """A rigged humanoid doing a sequence of actions (see humanoid-actions / humanoid-long)."""
    rng = np.random.default_rng(p["seed"])
    nodes, edges, radii, bones = humanoid_skeleton(p.get("tall", 1.0))
    body = skin_body("Body", nodes, edges, radii, "pelvis", p["body"], p["vertices"], p["build_seed"])
    rig = build_armature("Rig", bones)
    p["unweighted_vertices"] = bind_automatic(body, rig)
    n = p["frames"]
    if p.get("random_actions"):
        timeline = random_timeline(rng, n, sorted(HUMAN_ACTIONS))
    else:
        timeline = [tuple(a) for a in p["actions"]]
    p["timeline"] = timeline
    ch = blend_actions(timeline, n, HUMAN_ACTIONS, rng)
    loc, yaw = locomotion(ch.pop("speed"), ch.pop("yaw_rate"))
    key_pose(rig, {b: v for b, v in ch.items() if b != "root_offset"}, ch["root_offset"], loc, yaw)
    return body


# quadruped: facing -Y; legs point down; +X rotation of a leg bone swings it backwards, -X rotation of the
# root bone (hips -> middle, pointing -Y) raises the chest.


def quadruped_skeleton(legs=1.0, neck=1.0):
    L, N = legs, neck
    h = 0.72 * L
    nodes = {
        "hips": (0, 0.45, h),
        "mid": (0, 0.0, h + 0.03),
        "chest": (0, -0.42, h + 0.05),
        "neckbase": (0, -0.55, h + 0.12),
        "head": (0, -0.55 - 0.2 * N, h + 0.12 + 0.3 * N),
        "nose": (0, -0.8 - 0.2 * N, h + 0.05 + 0.3 * N),
        "tail1": (0, 0.6, h + 0.03),
        "tail2": (0, 0.85, h - 0.02),
        "tail3": (0, 1.05, h - 0.15),
        "tail4": (0, 1.18, h - 0.3),
    }
    edges = [
        ("hips", "mid"),
        ("mid", "chest"),
        ("chest", "neckbase"),
        ("neckbase", "head"),
        ("head", "nose"),
        ("hips", "tail1"),
        ("tail1", "tail2"),
        ("tail2", "tail3"),
        ("tail3", "tail4"),
    ]
    radii = {
        "hips": (0.17, 0.19),
        "mid": (0.16, 0.18),
        "chest": (0.18, 0.2),
        "neckbase": (0.1, 0.11),
        "head": (0.09, 0.1),
        "nose": (0.045, 0.05),
        "tail1": (0.045, 0.045),
        "tail2": (0.035, 0.035),
        "tail3": (0.025, 0.025),
        "tail4": (0.015, 0.015),
    }
    bones = [
        ("root", nodes["hips"], nodes["mid"], None, False),
        ("spine", nodes["mid"], nodes["chest"], "root", True),
        ("neck", nodes["neckbase"], nodes["head"], "spine", False),
        ("head", nodes["head"], nodes["nose"], "neck", True),
        ("tail1", nodes["tail1"], nodes["tail2"], "root", False),
        ("tail2", nodes["tail2"], nodes["tail3"], "tail1", True),
        ("tail3", nodes["tail3"], nodes["tail4"], "tail2", True),
    ]
    for side, sx in (("L", 1.0), ("R", -1.0)):
        for end, y0, base in (("F", -0.42, "chest"), ("H", 0.45, "hips")):
            k = f"{end}{side}"
            bend = -1.0 if end == "F" else 1.0
            nodes |= {
                f"top{k}": (0.14 * sx, y0, h - 0.05),
                f"knee{k}": (0.15 * sx, y0 - 0.08 * bend, 0.42 * L),
                f"ankle{k}": (0.15 * sx, y0 + 0.05 * bend, 0.14 * L),
                f"paw{k}": (0.15 * sx, y0 - 0.05, 0.03),
            }
            edges += [
                (base, f"top{k}"),
                (f"top{k}", f"knee{k}"),
                (f"knee{k}", f"ankle{k}"),
                (f"ankle{k}", f"paw{k}"),
            ]
            radii |= {
                f"top{k}": (0.075, 0.09),
                f"knee{k}": (0.045, 0.05),
                f"ankle{k}": (0.032, 0.032),
                f"paw{k}": (0.04, 0.045),
            }
            parent = "spine" if end == "F" else "root"
            bones += [
                (f"upper.{k}", nodes[f"top{k}"], nodes[f"knee{k}"], parent, False),
                (f"lower.{k}", nodes[f"knee{k}"], nodes[f"ankle{k}"], f"upper.{k}", True),
                (f"foot.{k}", nodes[f"ankle{k}"], nodes[f"paw{k}"], f"lower.{k}", True),
            ]
    return nodes, edges, radii, bones


LEGS = ("FL", "FR", "HL", "HR")


def _quad_base(t):
    n = len(t)
    br = np.sin(2 * math.pi * 0.3 * t)
    ch = {
        "root": rot(n, br),
        "neck": rot(n, -2 * br),
        "tail1": rot(n, 10, 0, 8 * np.sin(2 * math.pi * 0.4 * t)),
        "tail2": rot(n, 8),
        "root_offset": np.zeros((n, 3)),
        "speed": np.zeros(n),
        "yaw_rate": np.zeros(n),
    }
    return ch


def _quad_gait(t, freq, phases, swing, lift, speed, bob, nod):
    n = len(t)
    ch = _quad_base(t)
    ph = 2 * math.pi * freq * t
    for leg, off in zip(LEGS, phases, strict=True):
        p = ph + 2 * math.pi * off
        front = leg[0] == "F"
        ch[f"upper.{leg}"] = rot(n, -swing * np.sin(p))
        bend = lift * np.clip(np.sin(p + 0.5 * math.pi), 0, 1) ** 1.5
        ch[f"lower.{leg}"] = rot(n, (-1 if front else 1) * bend)
        ch[f"foot.{leg}"] = rot(n, (1 if front else -1) * 0.6 * bend)
    ch["root_offset"] = np.column_stack([np.zeros(n), np.zeros(n), bob * (np.cos(2 * ph) - 1)])
    ch["neck"] = rot(n, nod * np.sin(2 * ph))
    ch["spine"] = rot(n, 0.3 * nod * np.sin(2 * ph + 1), 0, 3 * np.sin(ph))
    ch["tail1"] = rot(n, 15, 0, 12 * np.sin(ph))
    ch["speed"] = np.full(n, speed)
    return ch


def quad_walk(t, dur, rng):
    return _quad_gait(t, 0.9, (0.25, 0.75, 0.0, 0.5), 20, 40, 0.9, 0.01, 4)


def quad_trot(t, dur, rng):
    return _quad_gait(t, 1.5, (0.5, 0.0, 0.0, 0.5), 28, 60, 2.0, 0.025, 5)


def quad_gallop(t, dur, rng):
    ch = _quad_gait(t, 2.2, (0.0, 0.1, 0.5, 0.6), 40, 75, 5.0, 0.04, 8)
    n = len(t)
    ch["spine"] = ch["spine"] + rot(n, 8 * np.sin(2 * math.pi * 2.2 * t))
    return ch


def quad_stand(t, dur, rng):
    ch = _quad_base(t)
    n = len(t)
    ch["head"] = rot(n, 6 * np.sin(2 * math.pi * 0.2 * t), 0, 15 * np.sin(2 * math.pi * 0.11 * t))
    return ch


def quad_sit(t, dur, rng, amount=None):
    ch = quad_stand(t, dur, rng)
    n = len(t)
    d = smoothstep(0.0, 1.2, t) if amount is None else amount
    ch["root"] = rot(n, -32 * d)
    for leg in ("HL", "HR"):
        ch[f"upper.{leg}"] = rot(n, -55 * d)
        ch[f"lower.{leg}"] = rot(n, 120 * d)
        ch[f"foot.{leg}"] = rot(n, -60 * d)
    for leg in ("FL", "FR"):
        ch[f"upper.{leg}"] = rot(n, 32 * d)
    ch["neck"] = rot(n, 25 * d)
    ch["tail1"] = rot(n, 10 + 40 * d)
    ch["root_offset"] = np.column_stack([np.zeros(n), 0.1 * d, -0.32 * d])
    return ch


def quad_shake(t, dur, rng):
    """Sitting (continued from ``sit``), shaking the head."""
    ch = quad_sit(t, dur, rng, amount=np.ones(len(t)))
    n = len(t)
    ch["neck"] = ch["neck"] + rot(
        n, 0, 0, 25 * np.sin(2 * math.pi * 2.5 * t) * np.sin(math.pi * np.clip(t / dur, 0, 1))
    )
    ch["head"] = rot(n, 0, 20 * np.sin(2 * math.pi * 2.5 * t + 0.5))
    return ch


def quad_lie(t, dur, rng):
    ch = quad_stand(t, dur, rng)
    n = len(t)
    d = smoothstep(0.0, 1.5, t) * (1 - smoothstep(dur - 1.0, dur + 0.5, t))
    for leg in LEGS:
        front = leg[0] == "F"
        ch[f"upper.{leg}"] = rot(n, (-75 if front else -60) * d)
        ch[f"lower.{leg}"] = rot(n, (20 if front else 130) * d)
        ch[f"foot.{leg}"] = rot(n, (50 if front else -70) * d)
    ch["root_offset"] = np.column_stack([np.zeros(n), np.zeros(n), -0.5 * d])
    ch["neck"] = rot(n, 15 * d * np.sin(2 * math.pi * 0.15 * t), 0, 20 * d * np.sin(2 * math.pi * 0.1 * t))
    return ch


def quad_wag(t, dur, rng):
    ch = quad_stand(t, dur, rng)
    n = len(t)
    for k, b in enumerate(("tail1", "tail2", "tail3")):
        ch[b] = rot(n, 25 - 5 * k, 0, (30 + 10 * k) * np.sin(2 * math.pi * 3.0 * t - 0.7 * k))
    ch["root"] = rot(n, 0, 0, 3 * np.sin(2 * math.pi * 3.0 * t))
    return ch


QUAD_ACTIONS = {
    "walk": quad_walk,
    "trot": quad_trot,
    "gallop": quad_gallop,
    "stand": quad_stand,
    "sit": quad_sit,
    "shake": quad_shake,
    "lie": quad_lie,
    "wag": quad_wag,
}


def build_quadruped(p):
    rng = np.random.default_rng(p["seed"])
    nodes, edges, radii, bones = quadruped_skeleton(p["legs"], p["neck"])
    body = skin_body("Animal", nodes, edges, radii, "hips", p["body"], p["vertices"], p["seed"])
    rig = build_armature("Rig", bones)
    p["unweighted_vertices"] = bind_automatic(body, rig)
    n = p["frames"]
    timeline = [tuple(a) for a in p["actions"]]
    ch = blend_actions(timeline, n, QUAD_ACTIONS, rng, blend=18)
    yaw_rate = 0.35 * smooth_noise(rng, n, 3, 0.02, 0.08) * np.clip(ch["speed"] / 2.0, 0, 1)
    loc, yaw = locomotion(ch.pop("speed"), yaw_rate + ch.pop("yaw_rate"))
    key_pose(rig, {b: v for b, v in ch.items() if b != "root_offset"}, ch["root_offset"], loc, yaw)
    return body


# ----------------------------------------------------------------------------------------------------
# simulations and modifier stacks


CLOTH = {  # Blender's presets, roughly: mass (kg), tension/compression/shear, bending, air damping
    "cotton": dict(mass=0.3, tension=15.0, shear=15.0, bending=0.5, air=1.0),
    "silk": dict(mass=0.15, tension=5.0, shear=5.0, bending=0.05, air=1.0),
}


def cloth_on(ob, kind, quality=5, pin_group=None):
    mod = ob.modifiers.new("Cloth", "CLOTH")
    s = mod.settings
    c = CLOTH[kind]
    s.quality = quality
    s.mass = c["mass"]
    s.tension_stiffness = s.compression_stiffness = c["tension"]
    s.shear_stiffness = c["shear"]
    s.bending_stiffness = c["bending"]
    s.air_damping = c["air"]
    if pin_group:
        s.vertex_group_mass = pin_group
    mod.collision_settings.use_collision = True
    mod.collision_settings.use_self_collision = False
    mod.collision_settings.distance_min = 0.015
    mod.collision_settings.collision_quality = 3
    return mod


def grid_object(name, nx, ny, sx, sy):
    """A flat nx x ny vertex grid of size sx x sy in the XY plane centred at the origin (quads)."""
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=nx - 1, y_segments=ny - 1, size=1.0)
    bmesh.ops.scale(bm, vec=(sx / 2, sy / 2, 1.0), verts=bm.verts)
    return object_from_bmesh(name, bm)


def build_cloth_drape(p):
    rng = np.random.default_rng(p["seed"])
    nx, ny = p["grid"]
    cloth = grid_object("Cloth", nx, ny, 2.2, 2.2 * ny / nx)
    cloth.location = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 2.0)
    cloth.rotation_euler = (p["tilt"], 0.5 * p["tilt"], rng.uniform(0, 0.5))
    floor()
    if p["obstacle"] == "sphere":
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=48, v_segments=24, radius=0.65)
        add_collision(object_from_bmesh("Sphere", bm)).location = (0, 0, 0.65)
    else:
        bm = bmesh.new()
        bmesh.ops.create_cube(bm, size=0.8)
        add_collision(object_from_bmesh("Box", bm)).location = (-0.35, 0.1, 0.4)
        bm = bmesh.new()
        bmesh.ops.create_cone(bm, cap_ends=True, segments=48, radius1=0.25, radius2=0.25, depth=1.3)
        add_collision(object_from_bmesh("Cylinder", bm)).location = (0.55, -0.2, 0.65)
    mod = cloth_on(cloth, p["cloth"])
    bake(mod.point_cache, p["frames"])
    return cloth


def effector(kind):
    """A force-field empty (an empty's ``field`` exists only once the operator made it one)."""
    bpy.ops.object.effector_add(type=kind)
    return bpy.context.active_object


def build_cloth_flag(p):
    rng = np.random.default_rng(p["seed"])
    nx, ny = p["grid"]
    flag = grid_object("Flag", nx, ny, 3.0, 3.0 * ny / nx)
    flag.rotation_euler = (math.pi / 2, 0.0, 0.0)  # vertical, in the XZ plane
    flag.location = (1.5, 0.0, 3.0)
    V = vertex_array(flag.data)
    pin = flag.vertex_groups.new(name="pin")
    pin.add(np.flatnonzero(V[:, 0] < V[:, 0].min() + 1e-6).tolist(), 1.0, "REPLACE")
    mod = cloth_on(flag, p["cloth"], quality=6, pin_group="pin")
    mod.settings.effector_weights.gravity = 1.0
    wind = effector("WIND")
    wind.field.strength = p["wind"]
    wind.field.noise = 1.5
    wind.field.seed = int(rng.integers(1, 100))
    wind.field.flow = 0.3
    wind.location = (-1.0, 0.0, 2.5)
    # blows along +X, a little up and 30 degrees across the flag (wind along a plane would not touch it)
    wind.rotation_euler = (0.0, math.pi / 2 - 0.15, 0.5 + rng.uniform(-0.1, 0.1))
    turb = effector("TURBULENCE")
    turb.field.strength = 0.35 * p["wind"]
    turb.field.size = 0.8
    turb.field.seed = int(rng.integers(1, 100))
    turb.location = (1.5, 0.0, 2.5)
    n = p["frames"]
    if p["gusts"]:
        gust = 1.0 + 0.45 * smooth_noise(rng, n, 3, 0.05, 0.2)
        key_curve(wind, "field.strength", p["wind"] * np.clip(gust, 0.3, None))
        key_curve(wind, "rotation_euler", 0.5 * smooth_noise(rng, n, 2, 0.02, 0.06), index=2)
    bake(mod.point_cache, n)
    return flag


def build_softbody(p):
    rng = np.random.default_rng(p["seed"])
    if p["shape"] == "cube":
        bm = bmesh.new()
        bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=p["cuts"], use_grid_fill=True)
        ob = object_from_bmesh("Soft", bm)
        ob.location = (0.0, 0.0, p.get("height", 2.2))
    else:
        a, b = p["segments"]  # torus: a around the ring, b around the tube
        u, v = np.meshgrid(np.arange(a) * 2 * math.pi / a, np.arange(b) * 2 * math.pi / b, indexing="ij")
        R, r = 0.6, 0.25
        P = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1)
        ob = object_from_arrays("Soft", P.reshape(-1, 3), torus_faces(a, b))
        ob.location = (0.0, 0.0, 2.6)
    ob.rotation_euler = tuple(rng.uniform(-0.6, 0.6, 3))
    floor(tilt=p["floor_tilt"])
    sb = ob.modifiers.new("Softbody", "SOFT_BODY")
    s = ob.soft_body
    s.use_goal = False
    s.use_edges = True
    s.pull = s.push = p.get("stiffness", 0.95)
    s.damping = p.get("damping", 2.0)
    s.bend = p.get("bend", 6.0)
    s.mass = 1.0
    s.friction = 0.8
    s.use_stiff_quads = False  # stiff quads cost 7x the CPU time (measured on 728 vertices)
    bake(sb.point_cache, p["frames"])
    return ob


def torus_faces(a, b):
    i, j = np.meshgrid(np.arange(a), np.arange(b), indexing="ij")
    v00 = i * b + j
    v10 = ((i + 1) % a) * b + j
    v11 = ((i + 1) % a) * b + (j + 1) % b
    v01 = i * b + (j + 1) % b
    return np.stack([v00, v10, v11, v01], -1).reshape(-1, 4)


def build_ocean(p):
    n = p["frames"]
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=1.0)
    ob = object_from_bmesh("Ocean", bm)
    m = ob.modifiers.new("Ocean", "OCEAN")
    m.geometry_mode = "GENERATE"
    m.resolution = p["resolution"]
    m.spatial_size = int(p["size"])
    m.size = 1.0
    m.repeat_x = m.repeat_y = 1
    m.spectrum = p["spectrum"]
    m.wind_velocity = p["wind"]
    m.choppiness = p["chop"]
    m.wave_scale = 1.0
    m.wave_alignment = 0.3
    m.wave_direction = 0.4
    m.damping = 0.5
    m.depth = 200.0
    m.random_seed = p["seed"]
    m.use_normals = False
    key_curve(ob, 'modifiers["Ocean"].time', np.arange(n) / FPS)
    return ob


def build_face(p):
    rng = np.random.default_rng(p["seed"])
    bm = bmesh.new()
    if p["sphere"] == "ico":
        bmesh.ops.create_icosphere(bm, subdivisions=p["subdiv"], radius=1.0)
    else:
        bmesh.ops.create_uvsphere(bm, u_segments=p["uv"][0], v_segments=p["uv"][1], radius=1.0)
    ob = object_from_bmesh("Head", bm)
    S = vertex_array(ob.data)  # unit sphere
    x, y, z = S.T
    # head shape (faces -Y): skull, narrower jaw, a nose bump, a neck stalk below
    P = S * np.array([0.78, 0.9, 1.05])
    jaw = smoothstep(0.0, -0.6, z)
    P[:, 0] *= 1 - 0.25 * jaw
    P[:, 1] *= 1 - 0.1 * jaw
    nose = np.exp(-((x / 0.12) ** 2 + ((z + 0.05) / 0.2) ** 2)) * (y < 0)
    P[:, 1] -= 0.22 * nose
    neck = smoothstep(-0.75, -0.98, z)
    P[:, 0] = P[:, 0] * (1 - neck) + 0.38 * x / np.maximum(np.hypot(x, y), 1e-3) * neck * 0.9
    P[:, 1] = P[:, 1] * (1 - neck) + 0.38 * y / np.maximum(np.hypot(x, y), 1e-3) * neck * 0.9
    P[:, 2] = P[:, 2] - 0.5 * neck
    P[:, 2] += 1.9  # stand on the neck base near z = 0
    ob.data.vertices.foreach_set("co", P.astype(np.float32).ravel())
    ob.data.update()
    front = smoothstep(0.1, 0.5, -y)
    mouth_z = 1.9 - 0.45
    keys = {}
    # jaw open: rotate the lower front face about a hinge behind the mouth
    lower = smoothstep(mouth_z + 0.05, mouth_z - 0.1, P[:, 2]) * (1 - neck) * smoothstep(-0.2, 0.3, -y)
    hinge = np.array([0.0, 0.15, mouth_z + 0.1])
    ang = -math.radians(22.0) * p["jaw"] * lower
    d = P - hinge
    J = P.copy()
    J[:, 1] = hinge[1] + d[:, 1] * np.cos(ang) - d[:, 2] * np.sin(ang)
    J[:, 2] = hinge[2] + d[:, 1] * np.sin(ang) + d[:, 2] * np.cos(ang)
    keys["JawOpen"] = J
    corner = np.exp(-(((np.abs(P[:, 0]) - 0.28) / 0.12) ** 2 + ((P[:, 2] - mouth_z) / 0.1) ** 2)) * front
    keys["Smile"] = P + np.column_stack([0.06 * np.sign(P[:, 0]) * corner, 0.02 * corner, 0.09 * corner])
    brow = np.exp(-(((P[:, 2] - 2.25) / 0.1) ** 2) - ((np.abs(P[:, 0]) - 0.25) / 0.2) ** 2) * front
    keys["BrowUp"] = P + np.column_stack([np.zeros(len(P)), -0.01 * brow, 0.08 * brow])
    cheek = np.exp(-(((np.abs(P[:, 0]) - 0.45) / 0.18) ** 2 + ((P[:, 2] - 1.62) / 0.15) ** 2)) * (1 - neck)
    nrm = (P - np.array([0, 0, 1.8])) / np.linalg.norm(P - np.array([0, 0, 1.8]), axis=1, keepdims=True)
    keys["CheekPuff"] = P + 0.08 * cheek[:, None] * nrm
    eye = np.exp(-(((np.abs(P[:, 0]) - 0.27) / 0.1) ** 2 + ((P[:, 2] - 2.07) / 0.07) ** 2)) * front
    keys["Squint"] = P + np.column_stack(
        [np.zeros(len(P)), 0.04 * eye, -0.05 * eye * np.sign(P[:, 2] - 2.07)]
    )
    ob.shape_key_add(name="Basis", from_mix=False)
    for name, Q in keys.items():
        kb = ob.shape_key_add(name=name, from_mix=False)
        kb.data.foreach_set("co", Q.astype(np.float32).ravel())
    n = p["frames"]
    t = np.arange(n) / FPS
    talk = np.clip(smooth_noise(rng, n, 3, 0.05, 0.15), 0, None) > 0.25
    talk = np.convolve(talk.astype(float), np.ones(9) / 9, mode="same")
    curves = {
        "JawOpen": talk
        * np.abs(np.sin(2 * math.pi * rng.uniform(3.5, 4.5) * t + smooth_noise(rng, n, 2, 0.3, 0.8))),
        "Smile": np.clip(0.5 + 0.7 * smooth_noise(rng, n, 3, 0.03, 0.12), 0, 1),
        "BrowUp": np.clip(smooth_noise(rng, n, 4, 0.1, 0.4), 0, 1),
        "CheekPuff": np.clip(1.5 * smooth_noise(rng, n, 2, 0.02, 0.08) - 0.5, 0, 1),
        "Squint": np.clip(smooth_noise(rng, n, 3, 0.08, 0.3) - 0.2, 0, 1),
    }
    key = ob.data.shape_keys
    for name, w in curves.items():
        key_curve(key, f'key_blocks["{name}"].value', w)
    rig = build_armature(
        "NeckRig",
        [
            ("neck", (0, 0.05, 0.4), (0, 0.05, 1.1), None, False),
            ("head", (0, 0.05, 1.1), (0, 0.0, 2.4), "neck", True),
        ],
    )
    wh = smoothstep(0.8, 1.3, P[:, 2])
    for name, w in (("neck", 1 - wh), ("head", wh)):
        vg = ob.vertex_groups.new(name=name)
        for val in np.unique(np.round(w, 3)):
            members = np.flatnonzero(np.round(w, 3) == val)
            if val > 0:
                vg.add(members.tolist(), float(val), "REPLACE")
    arm = ob.modifiers.new("Armature", "ARMATURE")  # after the shape keys, which Blender applies first
    arm.object = rig
    nod, turn, tilt = (smooth_noise(rng, n, 3, 0.05, 0.3) for _ in range(3))
    key_pose(
        rig,
        {"head": rot(n, 14 * nod, 8 * tilt, 30 * turn), "neck": rot(n, 5 * nod, 3 * tilt, 8 * turn)},
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        np.zeros(n),
    )
    return ob


def rigid_parts_robot(links, detail=1.0):
    """Parts of a robot arm as (name, bone, vertices (k, 3), faces) in rest pose, arm pointing up."""
    import mathutils

    l1, l2 = links
    d = detail
    parts = []

    def add(name, bone, bm, loc=(0, 0, 0), turn_y=0.0):
        if turn_y:
            bmesh.ops.rotate(bm, verts=bm.verts, matrix=mathutils.Matrix.Rotation(turn_y, 3, "Y"))
        bmesh.ops.translate(bm, vec=loc, verts=bm.verts)
        V = np.array([v.co for v in bm.verts])
        F = [[v.index for v in f.verts] for f in bm.faces]
        bm.free()
        parts.append((name, bone, V, F))

    def box(sx, sy, sz, cuts):
        bm = bmesh.new()
        bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)
        bmesh.ops.scale(bm, vec=(sx, sy, sz), verts=bm.verts)
        return bm

    def cylinder(r, depth, seg, rings):
        bm = bmesh.new()
        bmesh.ops.create_cone(
            bm, cap_ends=True, cap_tris=False, segments=seg, radius1=r, radius2=r, depth=depth
        )
        side = [e for e in bm.edges if abs(e.verts[0].co.z - e.verts[1].co.z) > 1e-6]
        if rings:
            bmesh.ops.subdivide_edges(bm, edges=side, cuts=rings, use_grid_fill=False)
        return bm

    def sphere(r, u, v):
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=u, v_segments=v, radius=r)
        return bm

    def k(x, lo=1):
        return max(lo, int(round(x * d)))

    add("base", "base", cylinder(0.35, 0.12, k(64, 8), k(3, 0)), (0, 0, 0.06))
    add("turntable", "yaw", cylinder(0.22, 0.2, k(64, 8), k(4, 0)), (0, 0, 0.22))
    add("shoulder", "shoulder", sphere(0.14, k(48, 8), k(24, 4)), (0, 0, 0.4))
    add("link1", "shoulder", box(0.14, 0.14, l1 - 0.06, k(10)), (0, 0, 0.4 + l1 / 2))
    add("elbow", "elbow", cylinder(0.1, 0.2, k(48, 8), k(3, 0)), (0, 0, 0.4 + l1), turn_y=math.pi / 2)
    add("link2", "elbow", box(0.11, 0.11, l2 - 0.06, k(10)), (0, 0, 0.4 + l1 + l2 / 2))
    add("wrist", "wrist", sphere(0.075, k(32, 8), k(16, 4)), (0, 0, 0.4 + l1 + l2))
    add("hand", "wrist", box(0.2, 0.08, 0.06, k(6)), (0, 0, 0.4 + l1 + l2 + 0.08))
    add("finger.L", "finger.L", box(0.03, 0.06, 0.14, k(5)), (0.08, 0, 0.4 + l1 + l2 + 0.18))
    add("finger.R", "finger.R", box(0.03, 0.06, 0.14, k(5)), (-0.08, 0, 0.4 + l1 + l2 + 0.18))
    top = 0.4 + l1 + l2
    bones = [
        ("base", (0, 0, 0), (0, 0, 0.12), None, False),
        ("yaw", (0, 0, 0.12), (0, 0, 0.4), "base", True),
        ("shoulder", (0, 0, 0.4), (0, 0, 0.4 + l1), "yaw", True),
        ("elbow", (0, 0, 0.4 + l1), (0, 0, top), "shoulder", True),
        ("wrist", (0, 0, top), (0, 0, top + 0.1), "elbow", True),
        ("finger.L", (0.08, 0, top + 0.11), (0.08, 0, top + 0.25), "wrist", False),
        ("finger.R", (-0.08, 0, top + 0.11), (-0.08, 0, top + 0.25), "wrist", False),
    ]
    return parts, bones


def build_robot(p):
    rng = np.random.default_rng(p["seed"])
    parts, bones = rigid_parts_robot(p["links"], p.get("detail", 1.0))
    V, F, groups, off = [], [], {}, 0
    for _, bone, Vp, Fp in parts:
        V.append(Vp)
        F += [[i + off for i in f] for f in Fp]
        groups.setdefault(bone, []).extend(range(off, off + len(Vp)))
        off += len(Vp)
    ob = object_from_arrays("Robot", np.vstack(V), F)
    rig = build_armature("RobotRig", bones)
    for bone, members in groups.items():
        ob.vertex_groups.new(name=bone).add(members, 1.0, "REPLACE")
    mod = ob.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    mod.use_deform_preserve_volume = False
    # sparse keys: reach, grip, lift, swing, place, release, home; Blender interpolates (Bezier)
    n = p["frames"]
    moves = p["moves"]
    key_frames = np.linspace(FRAME_START, FRAME_START + n - 1, 2 * moves + 1).round()
    poses = [
        dict(
            yaw=rng.uniform(-150, 150),
            shoulder=rng.uniform(-70, 35),
            elbow=rng.uniform(30, 120) * (1 if rng.random() < 0.8 else -0.5),
            wrist=rng.uniform(-60, 60),
            twist=rng.uniform(-90, 90),
        )
        for _ in key_frames
    ]
    poses[0] = poses[-1] = dict(yaw=0, shoulder=0, elbow=0, wrist=0, twist=0)
    # at every pose between home and home the gripper closes (or opens) and holds the pose for 10 frames
    grip, closed = 0.045, False
    frames, table = [], []
    for j, (f, pose) in enumerate(zip(key_frames, poses, strict=True)):
        frames.append(f)
        table.append(dict(pose, grip=grip * closed))
        if 0 < j < len(key_frames) - 1:
            closed = not closed
            frames.append(f + 10)
            table.append(dict(pose, grip=grip * closed))
    for pb in rig.pose.bones:
        pb.rotation_mode = "XYZ"
    for f, pose in zip(frames, table, strict=True):
        rb = rig.pose.bones
        rb["yaw"].rotation_euler = (0, math.radians(pose["yaw"]), 0)  # bones point up: local Y is world Z
        rb["shoulder"].rotation_euler = (math.radians(pose["shoulder"]), 0, 0)
        rb["elbow"].rotation_euler = (math.radians(pose["elbow"]), 0, 0)
        rb["wrist"].rotation_euler = (math.radians(pose["wrist"]), math.radians(pose["twist"]), 0)
        rb["finger.L"].location = (-pose["grip"], 0, 0)  # an upward bone with roll 0: local X is world X
        rb["finger.R"].location = (pose["grip"], 0, 0)
        for name in ("yaw", "shoulder", "elbow", "wrist"):
            rb[name].keyframe_insert("rotation_euler", frame=f)
        for name in ("finger.L", "finger.R"):
            rb[name].keyframe_insert("location", frame=f)
    return ob


def tube(seg, rings, height, radius, square):
    """A tube of ``rings`` rings of ``seg`` vertices closed by two n-gon caps (Z axis, base at z = 0)."""
    a = np.arange(seg) * 2 * math.pi / seg
    c, s = np.cos(a), np.sin(a)
    if square:  # a square section: project the circle onto the square
        m = np.maximum(np.abs(c), np.abs(s))
        c, s = c / m * 0.8, s / m * 0.8
    z = np.linspace(0.0, height, rings)
    V = np.stack([np.tile(radius * c, rings), np.tile(radius * s, rings), np.repeat(z, seg)], axis=1)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(seg), indexing="ij")
    quads = np.stack(
        [i * seg + j, i * seg + (j + 1) % seg, (i + 1) * seg + (j + 1) % seg, (i + 1) * seg + j], -1
    )
    faces = quads.reshape(-1, 4).tolist()
    faces.append(list(range(seg))[::-1])
    faces.append(list(range((rings - 1) * seg, rings * seg)))
    return V, faces


def build_deform_stack(p):
    rng = np.random.default_rng(p["seed"])
    seg, rings = p["grid"]
    V, F = tube(seg, rings, 3.0, 0.3, p["section"] == "square")
    ob = object_from_arrays("Column", V, F)
    n = p["frames"]
    stack = [
        ("Twist", "TWIST", math.radians(300)),
        ("Bend", "BEND", math.radians(120)),
        ("Taper", "TAPER", 0.8),
    ]
    if p["section"] == "square":
        stack = [
            ("Stretch", "STRETCH", 0.5),
            ("Twist", "TWIST", math.radians(360)),
            ("Bend", "BEND", math.radians(90)),
        ]
    for name, mode, amp in stack:
        m = ob.modifiers.new(name, "SIMPLE_DEFORM")
        m.deform_method = mode
        m.deform_axis = "Z" if mode != "BEND" else "X"
        value = amp * smooth_noise(rng, n, 3, 0.05, 0.35)
        key_curve(ob, f'modifiers["{name}"].{"angle" if mode in ("TWIST", "BEND") else "factor"}', value)
    key_curve(ob, "rotation_euler", 0.8 * smooth_noise(rng, n, 2, 0.02, 0.06), index=2)
    return ob


def build_wave_pool(p):
    rng = np.random.default_rng(p["seed"])
    nx, ny = p["grid"]
    ob = grid_object("Pool", nx, ny, 8.0, 8.0 * ny / nx)
    n = p["frames"]
    for k in range(p["waves"]):
        w = ob.modifiers.new(f"Wave{k}", "WAVE")
        w.start_position_x, w.start_position_y = rng.uniform(-3, 3, 2)
        w.height = rng.uniform(0.15, 0.3)
        w.width = rng.uniform(0.6, 1.2)
        w.narrowness = rng.uniform(1.0, 2.0)
        w.speed = rng.uniform(0.15, 0.3)
        w.time_offset = -float(k * n / (p["waves"] + 1))
        w.damping_time = float(n)
        w.falloff_radius = 0.0
    tex = bpy.data.textures.new("Flow", p["texture"])
    tex.noise_scale = 1.2
    mover = link(bpy.data.objects.new("Flow", None))
    path = np.cumsum(
        np.column_stack([np.full(n, 0.02), 0.015 * smooth_noise(rng, n, 2, 0.02, 0.1), np.full(n, 0.004)]),
        axis=0,
    )
    key_vector(mover, "location", path)
    d = ob.modifiers.new("Flow", "DISPLACE")
    d.texture = tex
    d.texture_coords = "OBJECT"
    d.texture_coords_object = mover
    d.strength = 0.35
    d.mid_level = 0.5
    return ob


BUILDERS = {
    "build_humanoid": build_humanoid,
    "build_quadruped": build_quadruped,
    "build_cloth_drape": build_cloth_drape,
    "build_cloth_flag": build_cloth_flag,
    "build_softbody": build_softbody,
    "build_ocean": build_ocean,
    "build_face": build_face,
    "build_robot": build_robot,
    "build_deform_stack": build_deform_stack,
    "build_wave_pool": build_wave_pool,
}
BLENDER_EXPORTER = {"deform-stack"}  # written by bpy.ops.wm.obj_export rather than by numpy


# ----------------------------------------------------------------------------------------------------
# writing


def scaled(p, scale):
    """Apply the vertex-count multiplier to a scene's parameters (grids by sqrt, targets linearly)."""
    p = dict(p)
    r = math.sqrt(scale)
    p["detail"] = r
    if "vertices" in p:
        p["vertices"] = max(500, int(round(p["vertices"] * scale)))
    if "grid" in p:
        p["grid"] = tuple(max(4, int(round(g * r))) for g in p["grid"])
    if "resolution" in p:
        p["resolution"] = max(2, int(round(p["resolution"] * r)))
    if "cuts" in p:
        p["cuts"] = max(2, int(round((p["cuts"] + 1) * r)) - 1)
    if "segments" in p:
        p["segments"] = tuple(max(6, int(round(s * r))) for s in p["segments"])
    if "subdiv" in p and scale != 1.0:
        p["subdiv"] = max(2, p["subdiv"] + int(round(math.log(scale, 4))))
    if "uv" in p:
        p["uv"] = tuple(max(8, int(round(s * r))) for s in p["uv"])
    return p


def evaluated_mesh(ob):
    """(positions (N, 3) in world space, loop_total, corner_verts) of the evaluated object now."""
    dg = bpy.context.evaluated_depsgraph_get()
    ob_eval = ob.evaluated_get(dg)
    me = ob_eval.to_mesh()
    co = vertex_array(me)
    lt = np.empty(len(me.polygons), np.int32)
    me.polygons.foreach_get("loop_total", lt)
    cv = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", cv)
    mw = np.array(ob_eval.matrix_world, dtype=np.float64)
    ob_eval.to_mesh_clear()
    return co @ mw[:3, :3].T + mw[:3, 3], lt, cv


def write_frames_numpy(ob, out, n_frames):
    """Evaluate every frame and write ``out/0001.obj ...``; returns stats and the files' SHA-256."""
    sc = bpy.context.scene
    digest = hashlib.sha256()
    width = max(4, len(str(n_frames)))
    face_block = ref = None
    for k in range(n_frames):
        sc.frame_set(FRAME_START + k)
        P, lt, cv = evaluated_mesh(ob)
        if ref is None:
            ref = (len(P), lt, cv)
            face_block = obj_face_block(lt, cv)
        elif len(P) != ref[0] or not (np.array_equal(lt, ref[1]) and np.array_equal(cv, ref[2])):
            raise RuntimeError(
                f"{out.name}: frame {k + 1} has other polygons than frame 1 (the scene must "
                "keep one connectivity)"
            )
        text = (obj_vertex_block(P @ OBJ_AXES.T) + face_block).encode()
        digest.update(text)
        (out / f"{k + 1:0{width}d}.obj").write_bytes(text)
    return {
        "vertices": ref[0],
        "faces": int(len(ref[1])),
        "corners": corner_counts(ref[1]),
        "sha256": digest.hexdigest(),
    }


def write_frames_blender(ob, out, n_frames):
    """Blender's own OBJ exporter (Animation ticked, no materials), frames renamed to 0001.obj ..."""
    bpy.ops.object.select_all(action="DESELECT")
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    with quiet_stdout():
        bpy.ops.wm.obj_export(
            filepath=str(out / "frame.obj"),
            export_animation=True,
            start_frame=FRAME_START,
            end_frame=FRAME_START + n_frames - 1,
            export_selected_objects=True,
            export_materials=False,
            export_uv=False,
        )
    width = max(4, len(str(n_frames)))
    digest = hashlib.sha256()
    for k in range(n_frames):
        src = out / f"frame{FRAME_START + k:04d}.obj"
        dst = out / f"{k + 1:0{width}d}.obj"
        src.rename(dst)
        digest.update(dst.read_bytes())
    bpy.context.scene.frame_set(FRAME_START)
    _, lt, _ = evaluated_mesh(ob)
    return {
        "vertices": len(ob.data.vertices),
        "faces": int(len(lt)),
        "corners": corner_counts(lt),
        "sha256": digest.hexdigest(),
    }


def corner_counts(loop_total):
    k, c = np.unique(loop_total, return_counts=True)
    return {str(int(a)): int(b) for a, b in zip(k, c, strict=True)}


def make_blender_scene(scene, p, out):
    load_blender()
    reset_scene(p["frames"])
    ob = BUILDERS[scene.build](p)
    writer = write_frames_blender if scene.name in BLENDER_EXPORTER else write_frames_numpy
    stats = writer(ob, out, p["frames"])
    stats["writer"] = "blender obj_export" if scene.name in BLENDER_EXPORTER else "numpy (v, f)"
    stats["blender_version"] = bpy.app.version_string
    return stats


def project_python():
    """The project's interpreter (make_sample.py writes through meshlab_motion): .venv beside the repo."""
    venv = ROOT / ".venv" / "bin" / "python"
    return str(venv) if venv.is_file() else sys.executable


def make_sample_command(p, out):
    cmd = [
        project_python(),
        str(HERE / "make_sample.py"),
        "--out",
        str(out),
        "--frames",
        str(p["frames"]),
        "--freq",
        str(p["freq"]),
        "--seed",
        str(p["seed"]),
    ]
    if p.get("travel"):
        cmd += ["--travel", str(p["travel"])]
    if p.get("cycles") is not None:
        cmd += ["--cycles", str(p["cycles"])]
    return cmd


def make_gait(p, out):
    cmd = make_sample_command(p, out)
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    faces = None
    digest = hashlib.sha256()
    files = sorted(out.glob("*.obj"))
    for f in files:
        digest.update(f.read_bytes())
    text = files[0].read_text()
    faces = sum(1 for line in text.splitlines() if line.startswith("f "))
    verts = sum(1 for line in text.splitlines() if line.startswith("v "))
    return {
        "vertices": verts,
        "faces": faces,
        "corners": {"3": faces},
        "sha256": digest.hexdigest(),
        "writer": "samples/make_sample.py",
        "make_sample": " ".join(cmd[1:]),
    }


def own_command(name, set_name, out_root, frames, scale):
    cmd = [sys.executable, "samples/blender_corpus.py", "--out", str(out_root), "--scenes", name]
    if set_name != "tuning":
        cmd += ["--set", set_name]
    if frames:
        cmd += ["--frames", str(frames)]
    if scale != 1.0:
        cmd += ["--scale", str(scale)]
    return " ".join(cmd)


def read_manifest(path, set_name):
    if not path.exists():
        return {"set": set_name, "sequences": {}}
    m = json.loads(path.read_text())
    if m.get("set") != set_name:
        raise SystemExit(
            f"blender_corpus.py: {path} belongs to the {m.get('set')!r} set; refusing to write "
            f"{set_name!r} sequences beside it (keep tuning and held-out data apart)"
        )
    return m


NOTE = {
    "tuning": "TUNING set: choose defaults and parameters on these; never report them as results.",
    "heldout": "HELD-OUT set: report on these beside horse-gallop and cow; never tune on them.",
}


def generate(names, set_name, out_root, frames=None, scale=1.0, vary=None):
    out_root.mkdir(parents=True, exist_ok=True)
    path = out_root / "manifest.json"
    manifest = read_manifest(path, set_name)
    manifest["note"] = NOTE[set_name]
    (out_root / "README.txt").write_text(
        NOTE[set_name] + "\nMade by samples/blender_corpus.py; see manifest.json.\n"
    )
    for name in names:
        scene = BY_NAME[name]
        params = getattr(scene, set_name)
        if not params:
            print(f"{name}: no {set_name} variant, skipped", flush=True)
            continue
        p = scaled(params, scale)
        if frames:
            p["frames"] = int(frames)
        name = scene.name
        if vary:
            p.update(vary)
            name += "".join(f"-{k}-{v}" for k, v in vary.items())
        out = out_root / name
        tmp = out_root / f"{name}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        t0, w0, c0 = time.process_time(), time.time(), os.times()
        if scene.build == "make_sample":
            stats = make_gait(p, tmp)
            c1 = os.times()
            cpu = (
                time.process_time()
                - t0
                + c1.children_user
                - c0.children_user
                + c1.children_system
                - c0.children_system
            )
        else:
            stats = make_blender_scene(scene, p, tmp)
            cpu = time.process_time() - t0
        wall = time.time() - w0
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
        size = sum(f.stat().st_size for f in out.iterdir())
        entry = {
            "set": set_name,
            "frames": p["frames"],
            **stats,
            "bytes": size,
            "description": description_for(scene.name, set_name),
            "command": own_command(scene.name, set_name, out_root, frames, scale)
            + "".join(f" --vary {k}={v}" for k, v in (vary or {}).items()),
            "cpu_seconds": round(cpu, 1),
            "wall_seconds": round(wall, 1),
            "params": {k: v for k, v in p.items() if k != "frames"},
        }
        manifest["sequences"][name] = entry
        path.write_text(json.dumps(manifest, indent=1, default=str) + "\n")
        print(
            f"{name}: {p['frames']} frames x {stats['vertices']} vertices, {stats['faces']} faces, "
            f"{size / 1e6:.0f} MB, {cpu:.0f} CPU s ({wall:.0f} s wall)",
            flush=True,
        )
    return manifest


def list_scenes(set_name):
    lines = []
    for s in SCENES:
        p = getattr(s, set_name)
        if not p:
            continue
        size = f"{p['frames']} frames"
        lines.append(f"{s.name}  ({set_name}: {size})\n    {description_for(s.name, set_name)}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--list", action="store_true", help="list the scenes of the set and exit (needs no bpy)")
    ap.add_argument("--out", type=Path, help="corpus folder (one subfolder per sequence and manifest.json)")
    ap.add_argument("--set", choices=SETS, default="tuning", help="tuning (default) or heldout parameters")
    ap.add_argument("--scenes", default=None, help="comma-separated scene names (default: all)")
    ap.add_argument(
        "--frames", type=int, default=None, help="frames for every selected scene (default: its own)"
    )
    ap.add_argument("--scale", type=float, default=1.0, help="vertex-count multiplier (default 1)")
    ap.add_argument(
        "--vary", action="append", default=[], metavar="KEY=VALUE",
        help="tuning set only: a variant of the selected scenes with this parameter changed (e.g. seed=12, "
        "height=3.5, damping=0.5, bend=2, stiffness=0.8 for softbody-cube); written as NAME-KEY-VALUE...",
    )
    args = ap.parse_args(argv)
    if args.list:
        print(list_scenes(args.set))
        return 0
    if args.out is None:
        ap.error("--out is required (the corpus is large: keep it outside the repository)")
    names = [s.name for s in SCENES] if not args.scenes else [n.strip() for n in args.scenes.split(",")]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        ap.error(f"unknown scene(s) {', '.join(unknown)}; --list shows them")
    if args.frames is not None and args.frames < 2:
        ap.error("--frames must be at least 2")
    if not args.scale > 0:
        ap.error("--scale must be positive")
    vary = parse_variant(args.vary, args.set, ap.error)
    generate(names, args.set, args.out, args.frames, args.scale, vary)
    return 0


def parse_variant(items, set_name, error):
    """``{key: value}`` of ``--vary KEY=VALUE`` (numbers as numbers); tuning set only, so that no held-out
    parameter is ever coded as tuning material."""
    if items and set_name != "tuning":
        error("--vary makes tuning variants only")
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            error(f"--vary takes KEY=VALUE, got {item!r}")
        try:
            out[key] = int(value)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1 :]))
