"""USD (``.usd``, ``.usda``, ``.usdc``) through OpenUSD's ``usd-core`` (optional extra ``usd``).

Reading
    One ``Mesh`` prim (``prim=`` / ``--prim PATH`` picks one when the stage holds several) with
    time-sampled ``points``: every time sample of ``points`` is a frame (a static mesh is one frame).
    ``faceVertexCounts``/``faceVertexIndices`` are the polygons (they must not change over time);
    ``primvars:st`` (or the first texture-coordinate primvar) gives UVs — ``faceVarying`` (indexed or
    not), ``vertex``/``varying`` or ``uniform``; ``normals`` / ``primvars:normals`` (first frame read;
    non-indexed per-corner UVs and normals are welded per vertex, ``onefile.weld_corner_values``)
    give normals; ``primvars:displayColor`` with ``vertex`` interpolation gives vertex colours; face
    ``GeomSubset``\\ s of the ``materialBind`` family become ``usemtl`` runs named after their bound
    material. Points are taken to world space (the prim's local-to-world transform at each time code),
    as a viewer shows them. Kept in ``extras["usd"]``: prim path, ``timeCodesPerSecond``,
    ``framesPerSecond``, the time codes read, ``upAxis``, ``metersPerUnit``, ``orientation``,
    ``subdivisionScheme``, material paths; ``extras["fps"]``/``["start_frame"]`` for other writers.
Writing
    ``/<Root>/<Mesh>`` (the prim path read, else ``/Root/mesh``; ``metersPerUnit`` as read, else 1:
    USD's fallback is centimetres, which Blender scales by 0.01) with ``points`` time-sampled at the
    input's time codes (else ``start_frame + k``) and frame rate (24 fps by default), ``extent`` per
    frame, the polygons, ``primvars:st`` (faceVarying, indexed), normals (recomputed per frame when the
    positions moved), ``displayColor``, and one ``GeomSubset`` + ``Material`` per ``usemtl`` name.
    What USD has no place for (frame names, OBJ groups and statement order, ``.mtl`` texts) is stored in
    the mesh prim's ``customData["meshlab_motion"]`` (JSON) and given back by this reader, so OBJ ->
    USD -> OBJ keeps it. ``.mtl`` definitions are not converted into USD shading networks (one warning).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from ..extras import require
from ..sequence import Surface, frame_normals
from .atomic import atomic_path
from .frame import Format, RawSequence
from .materials import material, parse_mtl
from .onefile import (
    ObjectPart,
    check_output_file,
    chosen_samples,
    combine_parts,
    distinct_arrays,
    fps_and_start,
    frame_times,
    linear_colors,
    names_from_file,
    normals_move,
    split_objects,
    stream_block,
    warn_dropped,
    weld_corner_values,
    world_normal_frames,
)

CUSTOM_KEY = "meshlab_motion"
MATERIAL_FAMILY = "materialBind"


def _pxr(what: str):
    require("pxr", what)
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    return Usd, UsdGeom, UsdShade, Sdf, Vt, Gf


def _one_line(exc: Exception) -> str:
    try:
        text = " ".join(str(exc).split())
    except UnicodeDecodeError:  # pxr's message quotes bytes of the file that are not UTF-8
        return "the file holds bytes that are not UTF-8 (USD's own message cannot be shown)"
    return text.split("Error in ")[-1][:200] if text else type(exc).__name__


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------
def _open(path: Path):
    Usd, *_ = _pxr(f"reading {path.suffix}")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr.Tf.ErrorException
        raise SequenceError(f"{path.name}: cannot open as USD: {_one_line(exc)}") from None
    if stage is None:
        raise SequenceError(f"{path.name}: cannot open as USD")
    return stage


def _bake_skinning(stage, path: Path) -> str | None:
    """Evaluate UsdSkel skinning and blend shapes into the stage's session layer (the file is not
    touched) with usd-core's own ``UsdSkel.BakeSkinning``; returns what was evaluated, or ``None``
    when the stage binds no skeleton."""
    from pxr import Usd, UsdSkel

    roots = [UsdSkel.Root(p) for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Root)]
    if not roots:
        return None
    cache = UsdSkel.Cache()
    skels, shapes, anims, targets = [], set(), [], 0
    for root in roots:
        cache.Populate(root, Usd.PrimDefaultPredicate)
        for b in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
            sq = cache.GetSkelQuery(b.GetSkeleton())
            joints = [j for j in sq.GetJointOrder() if j]
            real = len(joints) > 1 or any(q.HasJointInfluences() and q.GetNumInfluencesPerComponent() > 1
                                          for q in b.GetSkinningTargets())
            aq = sq.GetAnimQuery()
            if aq:
                anims.append(aq.GetPrim().GetName())
                if aq.GetJointTransformTimeSamples():
                    real = True
            if real:
                skels.append(f"{b.GetSkeleton().GetPrim().GetName()} ({len(joints)} joints)")
            for q in b.GetSkinningTargets():
                targets += 1
                if q.HasBlendShapes():
                    shapes.update(q.GetBlendShapeOrder())
    stage.SetEditTarget(stage.GetSessionLayer())
    try:
        ok = UsdSkel.BakeSkinning(stage.Traverse(Usd.TraverseInstanceProxies()))
    except Exception as exc:  # pxr.Tf.ErrorException
        raise SequenceError(
            f"{path.name}: UsdSkel could not evaluate the skinning: {_one_line(exc)}"
        ) from None
    if not ok:
        raise SequenceError(f"{path.name}: UsdSkel could not evaluate the skinning (BakeSkinning failed)")
    what = []
    if skels:
        what.append("skeleton " + ", ".join(skels))
    if shapes:
        plural = "s" if len(shapes) != 1 else ""
        what.append(f"{len(shapes)} blend shape{plural} ({', '.join(sorted(shapes))})")
    if anims:
        what.append(f"animation {', '.join(dict.fromkeys(anims))}")
    return "; ".join(what) if what else f"{targets} skinned mesh{'es' if targets != 1 else ''}"


def _mesh_prims(stage, path: Path, prim) -> list:
    """The ``Mesh`` prims read: every one in the stage, or the one ``prim`` names (its path, or the
    object name of :func:`_object_name`)."""
    from pxr import Usd

    _, UsdGeom, *_ = _pxr("reading USD")
    meshes = [p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Mesh)]
    if prim is not None:
        p = stage.GetPrimAtPath(str(prim)) if str(prim).startswith("/") else None
        if p and p.IsValid():
            if not p.IsA(UsdGeom.Mesh):
                raise SequenceError(
                    f"{path.name}: prim {prim} is a {p.GetTypeName() or 'typeless prim'}, not a Mesh"
                )
            return [p]
        named = [m for m in meshes if _object_name(m) == str(prim)]
        if named:
            return named
        shown = ", ".join(str(m.GetPath()) for m in meshes[:8]) + (", ..." if len(meshes) > 8 else "")
        raise SequenceError(f"{path.name}: no prim at {prim} (meshes: {shown or 'none'})")
    if not meshes:
        raise SequenceError(f"{path.name}: no Mesh prim in the stage")
    return meshes


def _object_name(mesh_prim) -> str:
    """The name of the object a ``Mesh`` prim belongs to: Blender's ``userProperties:blender:
    object_name`` on it or its parent, else its parent ``Xform`` when that holds this mesh alone
    (Blender's ``/root/Object/ObjectMesh``, Maya's ``/Object/ObjectShape``), else the prim's name."""
    from pxr import UsdGeom

    for p in (mesh_prim.GetParent(), mesh_prim):
        usable = p and p.IsValid() and not p.IsPseudoRoot()  # "/" has no attributes (USD warns)
        a = p.GetAttribute("userProperties:blender:object_name") if usable else None
        if a and a.HasValue():
            return str(a.Get())
    parent = mesh_prim.GetParent()
    if parent and not parent.IsPseudoRoot() and parent.IsA(UsdGeom.Xformable) and parent.GetParent() \
            and not parent.GetParent().IsPseudoRoot():
        kids = [c for c in parent.GetChildren() if c.IsA(UsdGeom.Imageable)]
        if len(kids) == 1:
            return parent.GetName()
    return mesh_prim.GetName()


def _time_codes(meshes) -> list:
    """The frames' time codes: every time sample of the meshes' points (and normals) and of the
    transforms above them; the default time for a static stage."""
    Usd, UsdGeom, *_ = _pxr("reading USD")
    found = set()
    for m in meshes:
        mesh = UsdGeom.Mesh(m)
        found.update(mesh.GetPointsAttr().GetTimeSamples())
        p = m
        while p and not p.IsPseudoRoot():
            if p.IsA(UsdGeom.Xformable):
                found.update(UsdGeom.Xformable(p).GetTimeSamples())
            p = p.GetParent()
    return sorted(found) or [Usd.TimeCode.Default()]


def _array(value, where: str, what: str, shape_tail=()) -> np.ndarray:
    if value is None:
        raise SequenceError(f"{where}: no {what}")
    a = np.asarray(value)
    if shape_tail and (a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail):
        raise SequenceError(f"{where}: {what} has shape {a.shape}")
    return a


def _uv_primvar(mesh):
    _, UsdGeom, _, Sdf, *_ = _pxr("reading USD")
    api = UsdGeom.PrimvarsAPI(mesh)
    st = api.GetPrimvar("st")
    if st and st.HasValue():
        return st
    for pv in api.GetPrimvars():
        tn = pv.GetTypeName()
        if pv.HasValue() and (tn.role == "TextureCoordinate" or tn in (Sdf.ValueTypeNames.Float2Array,)):
            return pv
    return None


def _color_primvar(mesh):
    """The colour primvar kept: the first colour-role one that is not ``displayColor`` (Blender's
    ``Col``), else ``displayColor``; and the names of the other colour primvars."""
    _, UsdGeom, *_ = _pxr("reading USD")
    api = UsdGeom.PrimvarsAPI(mesh)
    colors = [pv for pv in api.GetPrimvars() if pv.HasValue() and pv.GetTypeName().role == "Color"
              and pv.GetTypeName().isArray]
    named = [pv for pv in colors if pv.GetPrimvarName() != "displayColor"]
    pick = named[0] if named else next(iter(colors), None)
    others = [pv.GetPrimvarName() for pv in colors if pick is not None and pv.GetPrimvarName() !=
              pick.GetPrimvarName() and pv.GetPrimvarName() != "displayColor"]
    return pick, others


def _corner_values(pv, values, sizes, corners, where: str, time):
    """``(values, index (C,))`` of a primvar in per-corner layout (``None`` if the interpolation has none)."""
    interp = pv.GetInterpolation()
    c = corners.size
    if pv.IsIndexed():
        idx = np.asarray(pv.GetIndices(time), dtype=np.int64)
    else:
        idx = None
    n_vals = values.shape[0]
    if interp == "faceVarying":
        base = np.arange(c, dtype=np.int64)
        out = base if idx is None else idx
        if out.size != c:
            raise SequenceError(
                f"{where}: faceVarying primvar {pv.GetName()} has {out.size} entries for {c} corners"
            )
    elif interp in ("vertex", "varying"):
        out = corners if idx is None else idx[corners]
    elif interp == "uniform":
        face = np.repeat(np.arange(sizes.size, dtype=np.int64), sizes)
        out = face if idx is None else idx[face]
    elif interp == "constant":
        out = np.zeros(c, dtype=np.int64) if idx is None else np.full(c, idx[0], dtype=np.int64)
    else:
        return None
    if out.size and (out.min() < 0 or out.max() >= n_vals):
        raise SequenceError(
            f"{where}: primvar {pv.GetName()} indexes {int(out.max()) + 1} values, it has {n_vals}"
        )
    return values, out


def _material_of(prim):
    """The material bound to a prim (directly or inherited), as ``(name, path)`` or ``None``."""
    _, _, UsdShade, *_ = _pxr("reading USD")
    mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not mat:
        return None
    return mat.GetPrim().GetName(), str(mat.GetPath())


def _material_runs(mesh, n_faces: int, where: str):
    """``(statements, materials {name: path})`` from the ``materialBind`` face subsets and the mesh's
    own binding (for the faces no subset covers)."""
    _, UsdGeom, UsdShade, *_ = _pxr("reading USD")
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, "face", MATERIAL_FAMILY)
    label = np.full(n_faces, -1, dtype=np.int64)
    names: list[str] = []
    paths: dict[str, str] = {}
    for sub in subsets:
        bound = _material_of(sub.GetPrim())
        name, mpath = bound if bound else (sub.GetPrim().GetName(), "")
        if name not in names:
            names.append(name)
            paths[name] = mpath
        idx = np.asarray(sub.GetIndicesAttr().Get() or [], dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n_faces):
            raise SequenceError(
                f"{where}: GeomSubset {sub.GetPath()} indexes face {int(idx.max()) + 1} of {n_faces}"
            )
        label[idx] = names.index(name)
    whole = _material_of(mesh.GetPrim())
    if whole is not None and (label < 0).any():
        if whole[0] not in names:
            names.append(whole[0])
            paths[whole[0]] = whole[1]
        label[label < 0] = names.index(whole[0])
    if not names:
        return (), {}
    starts = np.flatnonzero(np.diff(np.concatenate([[-2], label])) != 0)
    statements = tuple((int(s), "usemtl", names[label[s]]) for s in starts if label[s] >= 0)
    return statements, paths


def _material_description(stage, name: str, mpath: str) -> dict:
    """The ``materials.material`` of a USD material: its UsdPreviewSurface's diffuseColor (or the
    file of the UsdUVTexture feeding it), metallic, roughness, opacity, emissiveColor."""
    _, _, UsdShade, *_ = _pxr("reading USD")
    desc = {"base_color": [0.18, 0.18, 0.18, 1.0], "metallic": 0.0, "roughness": 0.5,
            "emissive": [0.0, 0.0, 0.0], "base_color_texture": None}
    prim = stage.GetPrimAtPath(mpath) if mpath else None
    mat = UsdShade.Material(prim) if prim else None
    shader = None
    if mat:
        src = mat.ComputeSurfaceSource()
        shader = src[0] if src and src[0] else None
    if shader and shader.GetIdAttr().Get() == "UsdPreviewSurface":
        def value(input_name):
            inp = shader.GetInput(input_name)
            if not inp:
                return None, None
            if inp.HasConnectedSource():
                src = inp.GetConnectedSources()[0]
                up = UsdShade.Shader(src[0].source.GetPrim()) if src else None
                return None, up
            return inp.Get(), None

        dc, tex = value("diffuseColor")
        if dc is not None:
            desc["base_color"][:3] = [float(x) for x in dc]
        if tex is not None:
            f = tex.GetInput("file")
            asset = f.Get() if f else None
            if asset is not None:
                desc["base_color_texture"] = asset.path
                desc["base_color"][:3] = [1.0, 1.0, 1.0]
        for key, inp in (("metallic", "metallic"), ("roughness", "roughness")):
            v, _ = value(inp)
            if v is not None:
                desc[key] = float(v)
        op, _ = value("opacity")
        if op is not None:
            desc["base_color"][3] = float(op)
        em, _ = value("emissiveColor")
        if em is not None:
            desc["emissive"] = [float(x) for x in em]
    return material(name, desc["base_color"], metallic=desc["metallic"], roughness=desc["roughness"],
                    emissive=desc["emissive"], base_color_texture=desc["base_color_texture"])


def _tc(t) -> str:
    return f"time code {t:g}" if isinstance(t, float) else "default time"


def _positions(mprim, times, chosen, rows, base: str, cache) -> np.ndarray:
    """World-space points ``(len(rows), n, 3)`` float64 of the time codes ``times[chosen[j]]`` for ``j``
    in ``rows``, checked against the time ``chosen[0]`` (point count; connectivity, when it is
    time-sampled): what the whole reader and :class:`UsdFrames` share."""
    _, UsdGeom, *_ = _pxr("reading USD")
    mesh = UsdGeom.Mesh(mprim)
    t0 = times[chosen[0]]
    counts_attr, index_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    if counts_attr.GetNumTimeSamples() > 1 or index_attr.GetNumTimeSamples() > 1:
        sizes, corners = np.asarray(counts_attr.Get(t0)), np.asarray(index_attr.Get(t0))
        for j in rows:
            t = times[chosen[j]]
            if j and not (np.array_equal(np.asarray(counts_attr.Get(t)), sizes)
                          and np.array_equal(np.asarray(index_attr.Get(t)), corners)):
                raise SequenceError(f"{base} ({_tc(t)}, frame {chosen[j] + 1}): connectivity differs "
                                    f"from frame {chosen[0] + 1}")
    points_attr = mesh.GetPointsAttr()
    n = _array(points_attr.Get(t0), f"{base} ({_tc(t0)}, frame {chosen[0] + 1})", "points", (3,)).shape[0]
    out = np.empty((len(rows), n, 3))
    for i, j in enumerate(rows):
        k = chosen[j]
        t = times[k]
        pts = _array(points_attr.Get(t), f"{base} ({_tc(t)}, frame {k + 1})", "points", (3,))
        pts = pts.astype(np.float64)
        if pts.shape[0] != n:
            raise SequenceError(f"{base} ({_tc(t)}, frame {k + 1}): {pts.shape[0]} points, "
                                f"frame {chosen[0] + 1} has {n}")
        cache.SetTime(t)
        m = np.asarray(cache.GetLocalToWorldTransform(mprim), dtype=np.float64)
        out[i] = pts if np.array_equal(m, np.eye(4)) else pts @ m[:3, :3] + m[3, :3]
    return out


def _read_mesh(mprim, times, chosen, path: Path, cache, lost: list, positions: bool = True):
    """One ``Mesh`` prim at the chosen time codes: an ``onefile.ObjectPart`` in world space, and its
    material paths (``positions`` false: its ``frames`` are ``(0, n, 3)``, read later by frame range,
    :class:`UsdFrames`)."""
    _, UsdGeom, *_ = _pxr("reading USD")
    mesh = UsdGeom.Mesh(mprim)
    ppath = str(mprim.GetPath())
    base = f"{path.name} {ppath}"
    t0 = times[chosen[0]]
    counts_attr, index_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    sizes = _array(counts_attr.Get(t0), base, "faceVertexCounts").astype(np.int64)
    corners = _array(index_attr.Get(t0), base, "faceVertexIndices").astype(np.int64)
    if sizes.size == 0:
        raise SequenceError(f"{base}: no faces")
    if sizes.min() < 3:
        raise SequenceError(f"{base}: face {int(np.flatnonzero(sizes < 3)[0]) + 1} has fewer than 3 corners")
    if int(sizes.sum()) != corners.size:
        raise SequenceError(
            f"{base}: faceVertexCounts sum to {int(sizes.sum())}, faceVertexIndices has {corners.size}"
        )
    n = _array(mesh.GetPointsAttr().Get(t0), f"{base} ({_tc(t0)}, frame {chosen[0] + 1})", "points",
               (3,)).shape[0]
    if corners.size and (corners.min() < 0 or corners.max() >= n):
        raise SequenceError(f"{base}: faceVertexIndices refer to point {int(corners.max()) + 1} of {n}")
    if positions:
        out = _positions(mprim, times, chosen, range(len(chosen)), base, cache)
    else:
        out = np.empty((0, n, 3))
    mats = []
    for k in chosen:
        cache.SetTime(times[k])
        mats.append(np.asarray(cache.GetLocalToWorldTransform(mprim), dtype=np.float64))
    moved_by_xform = any(not np.array_equal(m, np.eye(4)) for m in mats)
    uv = uv_index = normals = normal_index = colors = nframes = None
    st = _uv_primvar(mesh)
    if st is not None:
        vals = np.asarray(st.Get(t0), dtype=np.float64)
        got = _corner_values(st, vals.reshape(-1, 2), sizes, corners, base, t0)
        if got is not None:
            uv, uv_index = weld_corner_values(corners, *got)
    napi = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    nattr = mesh.GetNormalsAttr()
    if napi and napi.HasValue():
        got = _corner_values(
            napi, np.asarray(napi.Get(t0), dtype=np.float64).reshape(-1, 3), sizes, corners, base, t0
        )
        nattr = napi.GetAttr()
    elif nattr.HasValue():
        vals = np.asarray(nattr.Get(t0), dtype=np.float64).reshape(-1, 3)
        interp = mesh.GetNormalsInterpolation()
        got = (
            vals,
            {"faceVarying": np.arange(corners.size), "uniform": np.repeat(np.arange(sizes.size), sizes)}.get(
                interp, corners
            ),
        )
        if got[1].size and got[1].max() >= vals.shape[0]:
            got = None
    else:
        got = None
    if got is not None:
        per_time = [got[0]]
        if nattr.GetNumTimeSamples() > 1:
            for k in chosen[1:]:
                v = np.asarray(nattr.Get(times[k]), dtype=np.float64).reshape(-1, 3)
                per_time.append(v if v.shape == got[0].shape else got[0])
        else:
            per_time *= len(chosen)
        world = world_normal_frames(per_time, mats) if moved_by_xform else per_time
        # time-sampled normals: corners are welded only where they agree at every time
        normals, normal_index = weld_corner_values(corners, world[0], got[1], more=distinct_arrays(world[1:]))
        skinned = bool(mprim.GetRelationship("skel:skeleton"))
        if nattr.GetNumTimeSamples() > 1 and not skinned:  # the file's own normals of every frame
            ok = normal_index >= 0
            rep = np.zeros(normals.shape[0], dtype=np.int64)
            rep[normal_index[ok][::-1]] = np.flatnonzero(ok)[::-1]  # the first corner of every entry
            nframes = np.stack([w[got[1][rep]] for w in world])
    pv, others = _color_primvar(mesh)
    if pv is not None:
        vals = np.asarray(pv.Get(t0), dtype=np.float64)
        vals = vals.reshape(vals.shape[0], -1)
        if pv.GetPrimvarName() == "displayColor":
            op = mesh.GetDisplayOpacityPrimvar()
            if op and op.HasValue() and op.GetInterpolation() == pv.GetInterpolation():
                ov = np.asarray(op.Get(t0), dtype=np.float64).reshape(-1, 1)
                if ov.shape[0] == vals.shape[0]:
                    vals = np.concatenate([vals, ov], axis=1)
        interp = pv.GetInterpolation()
        if interp == "constant" and pv.GetPrimvarName() == "displayColor":
            lost.append(f"the constant displayColor of {ppath} (kept for USD output)")
        else:
            got = _corner_values(pv, vals, sizes, corners, base, t0)
            if got is None:
                lost.append(f"primvars:{pv.GetPrimvarName()} of {ppath} ({interp} interpolation)")
            else:
                per_corner = got[0][got[1]]
                colors = np.ones((out.shape[1], vals.shape[1]))
                np.add.at(colors, corners, 0.0)
                acc = np.zeros((out.shape[1], vals.shape[1]))
                cnt = np.zeros(out.shape[1])
                np.add.at(acc, corners, per_corner)
                np.add.at(cnt, corners, 1.0)
                has = cnt > 0
                colors[has] = acc[has] / cnt[has, None]
                if np.abs(per_corner - colors[corners]).max(initial=0.0) > 1e-6:
                    lost.append(f"primvars:{pv.GetPrimvarName()} of {ppath} differs between the corners of "
                                "a vertex (averaged per vertex)")
                colors = np.clip(colors, 0.0, 1.0)
    if others:
        lost.append(f"colour primvars {', '.join(others)} of {ppath}")
    statements, mat_paths = _material_runs(mesh, sizes.size, base)
    skip = {"st", "normals", "displayColor", "displayOpacity"}
    extra = [p.GetPrimvarName() for p in UsdGeom.PrimvarsAPI(mesh).GetPrimvars()
             if p.HasValue() and p.GetPrimvarName() not in skip and not p.GetPrimvarName().startswith("skel:")
             and (pv is None or p.GetPrimvarName() != pv.GetPrimvarName())
             and (st is None or p.GetPrimvarName() != st.GetPrimvarName())]
    if extra:
        lost.append(f"primvars {', '.join(extra)} of {ppath}")
    surface = Surface(
        face_sizes=sizes, face_corners=corners, uv=uv, uv_index=uv_index, normals=normals,
        normal_index=normal_index, colors=colors, statements=statements, normal_frames=nframes,
    )
    info = {"mesh": mprim.GetName(), "prim": ppath,
            "orientation": str(mesh.GetOrientationAttr().Get()),
            "subdivisionScheme": str(mesh.GetSubdivisionSchemeAttr().Get())}
    if pv is not None:
        info["color_primvar"] = pv.GetPrimvarName()
        if pv.GetPrimvarName() == "displayColor" and pv.GetInterpolation() == "constant":
            info["displayColor"] = np.asarray(pv.Get(t0), dtype=float).reshape(-1)[:3].tolist()
    return ObjectPart(_object_name(mprim), out, surface, info), mat_paths, moved_by_xform


def _stage_errors(read):
    """``read(path, ...)`` with the USD library's errors of a damaged file (``pxr.Tf.ErrorException``)
    as one ``SequenceError`` line naming the file, and its NaN values read without numpy's cast
    warnings (positions are checked by the loader; UVs and normals here)."""

    @functools.wraps(read)
    def wrapped(path, *args, **kwargs):
        try:
            with np.errstate(invalid="ignore"):
                raw = read(path, *args, **kwargs)
        except Exception as exc:
            if type(exc).__name__ != "ErrorException":
                raise
            raise SequenceError(f"{Path(path).name}: damaged USD file: {_one_line(exc)}") from None
        surface = raw.surface if isinstance(raw, RawSequence) else raw[1] if isinstance(raw, tuple) else None
        for what, values in (() if surface is None else (("UV", surface.uv), ("normal", surface.normals))):
            if values is not None and not np.isfinite(values).all():
                raise SequenceError(f"{Path(path).name}: non-finite {what} values (a damaged file?)")
        return raw

    return wrapped


@_stage_errors
def read_sequence(path: Path, *, frames=None, prim=None, **options):
    """Read the ``Mesh`` prims of a USD stage into a ``frame.RawSequence`` (see the module docstring).

    Parameters
    ----------
    path : Path
    frames : None, int, slice or "start:stop:step"
        Time samples to keep (``paths.select_frames`` over the sorted time codes).
    prim : str, optional
        Path of one Mesh prim (or its object's name) to read alone.
    """
    frames_out, surface, names, numbers, notices, _ = _read(path, frames, prim, options, positions=True)
    return RawSequence(frames_out, surface, names, numbers, notices, source=Path(path).name)


@_stage_errors
def open_range(path: Path, *, frames=None, prim=None, normal_frames_budget: int | None = None, **options):
    """:func:`read_sequence` without the points: ``(UsdFrames, surface, names, numbers, notices)``, the
    same surface, names, notices and checks of the stage's layout, the points then read by frame range
    by whichever process calls the :class:`UsdFrames` (``load.open_sequence``). ``None`` (read whole)
    when the stage binds a skeleton (``UsdSkel.BakeSkinning`` evaluates the whole stage), or when it
    stores its normals per time and the frames' positions would take more than
    ``normal_frames_budget`` bytes as float64 (see ``docs/scale.md``)."""
    got = _read(path, frames, prim, options, positions=False, budget=normal_frames_budget)
    if got is None:
        return None
    _, surface, names, numbers, notices, reader = got
    return reader, surface, names, numbers, notices


def _skinned(stage) -> bool:
    """Whether the stage has a ``UsdSkel.Root`` (what :func:`_bake_skinning` evaluates)."""
    from pxr import Usd, UsdSkel

    return any(p.IsA(UsdSkel.Root) for p in stage.Traverse(Usd.TraverseInstanceProxies()))


def _read(path: Path, frames, prim, options, *, positions: bool, budget: int | None = None):
    """What :func:`read_sequence` and :func:`open_range` share: ``(frames or None, surface, names,
    numbers, notices, UsdFrames or None)``; ``None`` when the stage cannot be read by range."""
    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to USD")
    _, UsdGeom, *_ = _pxr(f"reading {path.suffix}")
    stage = _open(path)
    if not positions and _skinned(stage):
        return None  # UsdSkel's bake evaluates the whole stage: read whole
    skinned = _bake_skinning(stage, path)
    meshes = _mesh_prims(stage, path, prim)
    times = _time_codes(meshes)
    chosen = chosen_samples(path, len(times), frames)
    cache = UsdGeom.XformCache()
    parts, mat_paths, lost, moved = [], {}, [], False
    for m in meshes:
        part, paths, by_xform = _read_mesh(m, times, chosen, path, cache, lost, positions)
        parts.append(part)
        moved |= by_xform
        for k, v in paths.items():
            mat_paths.setdefault(k, v)
    tcps = float(stage.GetTimeCodesPerSecond())
    fps = float(stage.GetFramesPerSecond())
    sel_times = [float(times[k]) if isinstance(times[k], float) else 0.0 for k in chosen]
    extras_usd = {
        "timeCodesPerSecond": tcps,
        "framesPerSecond": fps,
        "time_codes": sel_times,
        "upAxis": str(UsdGeom.GetStageUpAxis(stage)),
    }
    if len(parts) == 1:
        extras_usd.update({k: parts[0].info[k] for k in ("prim", "orientation", "subdivisionScheme")})
        if "displayColor" in parts[0].info:
            extras_usd["displayColor"] = parts[0].info["displayColor"]
    if stage.HasAuthoredMetadata("metersPerUnit"):
        extras_usd["metersPerUnit"] = float(UsdGeom.GetStageMetersPerUnit(stage))
    if mat_paths:
        extras_usd["materials"] = mat_paths
    extras = {"fps": tcps, "start_frame": sel_times[0], "usd": extras_usd, "color_space": "linear",
              "source": path.name}
    descs = [_material_description(stage, name, p) for name, p in mat_paths.items()]
    frames_out, surface = combine_parts(parts, extras, materials=descs, mtl_name=f"{path.stem}.mtl",
                                        n_frames=len(chosen))
    custom = _custom_data(meshes)
    vmap = _vertex_map(custom, frames_out.shape[1], path)
    frames_out, surface = _our_layout(frames_out, surface, parts, custom, path, len(times), chosen)
    n_all = frames_out.shape[1]
    if not positions and surface.normal_frames is not None and budget is not None \
            and len(chosen) * n_all * 24 > budget:
        return None  # the file's normals of every frame: read whole (see open_range)
    notices = []
    if skinned:
        rate = f" at {tcps:g} fps" if tcps > 0 else ""
        notices.append(f"{path.name}: UsdSkel evaluated by usd-core (BakeSkinning): {skinned}; "
                       f"{len(chosen)} frames{rate}")
    if moved:
        notices.append(f"{path.name}: points taken to world space (the prims' transforms applied)")
    if lost:
        warn_dropped(f"{path.name}: not kept: {'; '.join(dict.fromkeys(lost))}")
    names = names_from_file(custom[0].get("frame_names") if custom else None, path, chosen, len(times))
    reader = None
    if not positions:
        codes = tuple(float(t) if isinstance(t, float) else None for t in times)
        reader = UsdFrames(str(path), tuple(str(m.GetPath()) for m in meshes), codes, tuple(chosen),
                           tuple(p.frames.shape[1] for p in parts), None if vmap is None else vmap[0], n_all)
        frames_out = None
    return frames_out, surface, names, tuple(k + 1 for k in chosen), tuple(notices), reader




@dataclass(frozen=True)
class UsdFrames:
    """Frames of a USD stage read by time code (picklable: any process that sees the file reads a range
    itself): ``reader(a, b)`` -> ``(b - a, N, 3)`` float64, the world-space points of the ``a``-th to
    ``b-1``-th chosen time codes of every Mesh prim read, side by side (in the input's vertex order for a
    stage this module wrote), as :func:`read_sequence` gives them, with the same checks and messages.
    Each call opens the stage and reads those time samples only (``attr.Get(time)``)."""

    path: str
    prims: tuple  # paths of the Mesh prims read, in order
    times: tuple  # every time code of the frames (None: the default time of a static stage)
    chosen: tuple  # index into ``times`` of every frame
    points: tuple  # points of every prim
    vertex_of: np.ndarray | None  # input vertex of every point read (a stage this module wrote)
    n_points: int  # vertices of a frame as returned

    @property
    def n_frames(self) -> int:
        return len(self.chosen)

    def __call__(self, start: int, stop: int) -> np.ndarray:
        return _read_range(Path(self.path), self, int(start), int(stop))


@_stage_errors
def _read_range(path: Path, frames: UsdFrames, start: int, stop: int) -> np.ndarray:
    Usd, UsdGeom, *_ = _pxr(f"reading {path.suffix}")
    stage = _open(path)
    times = [Usd.TimeCode.Default() if t is None else t for t in frames.times]
    cache = UsdGeom.XformCache()
    parts = []
    for ppath, n in zip(frames.prims, frames.points, strict=True):
        mprim = stage.GetPrimAtPath(ppath)
        if not mprim or not mprim.IsA(UsdGeom.Mesh):
            raise SequenceError(f"{path.name}: no Mesh at {ppath} any more (the file changed while read)")
        X = _positions(mprim, times, frames.chosen, range(start, stop), f"{path.name} {ppath}", cache)
        if X.shape[1] != n:
            raise SequenceError(f"{path.name} {ppath}: {X.shape[1]} points, {n} when the file was opened")
        parts.append(X)
    X = np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]
    if frames.vertex_of is None:
        return X
    out = np.zeros((stop - start, frames.n_points, 3))
    out[:, frames.vertex_of] = X
    return out


def _custom_data(meshes) -> list[dict]:
    """The ``customData["meshlab_motion"]`` of every mesh prim written by this module (``[]`` unless
    every prim read has one)."""
    out = []
    for m in meshes:
        raw = m.GetCustomDataByKey(CUSTOM_KEY)
        try:
            custom = json.loads(raw) if isinstance(raw, str) else None
        except ValueError:
            custom = None
        if not isinstance(custom, dict):
            return []
        out.append(custom)
    return out


def _vertex_map(custom: list, n_points: int, path: Path):
    """``(vertex_of, n0)``: the input vertex of each of the ``n_points`` points read and the input's
    vertex count, from the ``customData`` of a stage this module wrote; ``None`` without one."""
    if not custom:
        return None
    n0 = custom[0].get("n_vertices")
    if not (isinstance(n0, int) and all("vertex_of" in c for c in custom)):
        return None
    try:
        vertex_of = np.concatenate([_vertex_ids(c["vertex_of"]) for c in custom])
    except (TypeError, ValueError):
        raise SequenceError(f"{path.name}: broken meshlab_motion customData (vertex map)") from None
    bad = vertex_of.size and (vertex_of.min() < 0 or vertex_of.max() >= n0)
    if vertex_of.size != n_points or bad:
        raise SequenceError(f"{path.name}: broken meshlab_motion customData (vertex map)")
    return vertex_of, n0


def _our_layout(frames, surface: Surface, parts, custom: list, path: Path, n_times: int, chosen):
    """A stage this module wrote: the input's vertex order, statements, ``.mtl`` texts and extras,
    from the prims' ``customData`` (the first prim holds what the sequence shares)."""
    if not custom:
        return frames, surface
    glob = custom[0]
    vmap = _vertex_map(custom, frames.shape[1], path)
    if vmap is not None:
        vertex_of, n0 = vmap
        out = np.zeros((frames.shape[0], n0, 3))
        out[:, vertex_of] = frames
        colors = None
        if surface.colors is not None:
            colors = np.zeros((n0, surface.colors.shape[1]))
            colors[vertex_of] = surface.colors
        surface = dataclasses.replace(surface, face_corners=vertex_of[surface.face_corners], colors=colors)
        frames = out
    changes = {}
    stored = glob.get("statements")
    if isinstance(stored, list) and all(isinstance(s, list) and len(s) == 3 for s in stored):
        changes["statements"] = tuple((int(n), str(kw), str(v)) for n, kw, v in stored)
    if isinstance(glob.get("mtllib"), list) and len(glob["mtllib"]) == n_times:
        changes["mtllib"] = tuple(tuple(glob["mtllib"][k]) for k in chosen)
    elif "materials" in glob:
        changes["mtllib"] = ()
    if isinstance(glob.get("materials"), dict):
        changes["materials"] = {str(k): str(v).encode("utf-8") for k, v in glob["materials"].items()}
    ex = dict(surface.extras)
    for k, v in (glob.get("extras") or {}).items():  # other formats' headers carried through USD
        ex.setdefault(k, v)
    if "color_space" in glob:
        ex["color_space"] = glob["color_space"]
    changes["extras"] = ex
    return frames, dataclasses.replace(surface, **changes)


def _vertex_ids(stored) -> np.ndarray:
    """``[start, stop]`` (a range) or an explicit list of input vertex ids."""
    if isinstance(stored, dict):
        return np.arange(int(stored["start"]), int(stored["stop"]), dtype=np.int64)
    return np.asarray(stored, dtype=np.int64).reshape(-1)


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------
def _safe_name(name: str, used: set) -> str:
    from pxr import Tf

    base = Tf.MakeValidIdentifier(str(name)) or "material"
    out, k = base, 1
    while out in used:
        k += 1
        out = f"{base}_{k}"
    used.add(out)
    return out


def _mesh_paths(objects, extras: dict) -> list[str]:
    """The prim path of every object's mesh: the path read (when the input was USD and the paths are
    valid and distinct), else ``/root/<object>/<object>`` (Blender's layout: an ``Xform`` named after
    the object holding its mesh; Blender's importer names the object after the mesh prim)."""
    from pxr import Sdf

    single = (extras.get("usd") or {}).get("prim")
    out, used = [], set()
    for k, obj in enumerate(objects):
        p = obj.info.get("prim") or (single if len(objects) == 1 else None)
        if not (isinstance(p, str) and p.startswith("/") and p.count("/") >= 2
                and Sdf.Path.IsValidPathString(p) and p not in used):
            name = _safe_name(obj.name, set())
            p = f"/root/{name}/{name}"
            while p in used:
                name = _safe_name(f"{obj.name}_{k}", set())
                p = f"/root/{name}/{name}"
        used.add(p)
        out.append(p)
    return out


def _define_material(stage, path: str, desc: dict | None):
    """A ``Material`` at ``path`` with a UsdPreviewSurface made from a ``materials.material`` description
    (its diffuseColor fed by a UsdUVTexture reading ``st`` when the material has a base colour texture)."""
    _, _, UsdShade, Sdf, _, Gf = _pxr("writing USD")
    mat = UsdShade.Material.Define(stage, path)
    if desc is None:
        return mat
    sh = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    sh.CreateIdAttr("UsdPreviewSurface")
    r, g, b, a = desc["base_color"]
    diffuse = sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    diffuse.Set(Gf.Vec3f(r, g, b))
    sh.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(desc["metallic"]))
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(desc["roughness"]))
    sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(a))
    if any(desc["emissive"]):
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*desc["emissive"]))
    if desc.get("base_color_texture"):
        reader = UsdShade.Shader.Define(stage, f"{path}/uvmap")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(stage, f"{path}/Image_Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(desc["base_color_texture"]))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def stage_for_sequence(frames, surface: Surface, names, *, moved: bool = True):
    """An in-memory ``Usd.Stage`` holding the animation (what :func:`write_sequence` exports), and the
    one-line list of what USD could not keep.

    One ``Mesh`` prim per object (``o`` statements, ``onefile.split_objects``) under an ``Xform``
    carrying Blender's ``userProperties:blender:object_name``.

    Parameters
    ----------
    frames : (F, N0, 3) float array
        Positions of the input vertices in every frame.
    surface : Surface
    names : sequence of F str
    moved : bool
        Recompute the normals from ``frames`` (the positions differ from the input's); so are they
        when the input's normals moved with the mesh (``extras["normals_vary"]``) or follow a rule
        of their own.
    """
    Usd, *_ = _pxr("writing USD")
    f = np.asarray(frames, dtype=np.float64)
    stage = Usd.Stage.CreateInMemory()
    writer = _StageWriter(stage, surface, f.shape[1], f.shape[0], moved)
    writer.frames(f)
    writer.finish(names)
    return stage, writer.dropped


class _StageWriter:
    """A stage's animation authored frame block by frame block: the constructor defines every prim
    and what does not change (polygons, UVs, colours, materials); :meth:`frames` sets the next frames'
    time samples (points, extent, normals recomputed per frame); :meth:`finish` adds the
    ``customData`` record (frame names). ``dropped``: what USD could not keep, short phrases."""

    def __init__(self, stage, surface: Surface, n0: int, n_frames: int, moved: bool):
        Usd, UsdGeom, UsdShade, Sdf, Vt, Gf = _pxr("writing USD")
        self.Vt, self.surface, self.moved, self.n_frames, self.n0 = Vt, surface, moved, n_frames, n0
        extras = surface.extras or {}
        usd_x = extras.get("usd") or {}
        fps, start = fps_and_start(extras, 1.0)
        tcps = float(usd_x.get("timeCodesPerSecond", fps))
        codes = frame_times(extras, "usd.time_codes", n_frames)
        if codes is None or len(set(codes)) != n_frames:
            codes = [start + k for k in range(n_frames)]
        self.codes, self.extras, self.meshes, self.k = codes, extras, [], 0
        stage.SetTimeCodesPerSecond(tcps)
        stage.SetFramesPerSecond(float(usd_x.get("framesPerSecond", tcps)))
        stage.SetStartTimeCode(codes[0])
        stage.SetEndTimeCode(codes[-1])
        UsdGeom.SetStageUpAxis(stage, "Z" if usd_x.get("upAxis") == "Z" else "Y")
        mpu = usd_x.get("metersPerUnit")
        # authored always: USD's fallback is centimetres, which Blender's importer scales by 0.01
        UsdGeom.SetStageMetersPerUnit(stage, float(mpu) if isinstance(mpu, (int, float)) and mpu > 0 else 1.0)
        objects = split_objects(surface, n0)
        paths = _mesh_paths(objects, extras)
        root = Sdf.Path(paths[0]).GetPrefixes()[0]
        self.vary = bool(extras.get("normals_vary"))
        recompute = normals_move(surface, moved) or surface.normal_rule is not None
        colors = linear_colors(surface)
        descs = parse_mtl(surface.materials.values())
        material_prims: dict = {}
        known = usd_x.get("materials") or {}
        dropped = []
        for obj, p in zip(objects, paths, strict=True):
            mpath = Sdf.Path(p)
            for anc in reversed(mpath.GetParentPath().GetPrefixes()):
                UsdGeom.Xform.Define(stage, anc)
            parent = stage.GetPrimAtPath(mpath.GetParentPath())
            if parent and parent.GetPath() != root:
                parent.CreateAttribute("userProperties:blender:object_name", Sdf.ValueTypeNames.String,
                                       custom=True).Set(str(obj.name))
            s = obj.surface
            verts = obj.vertices
            mesh = UsdGeom.Mesh.Define(stage, mpath)
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(s.face_sizes.astype(np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(s.face_corners.astype(np.int32)))
            mesh.CreateSubdivisionSchemeAttr(str(obj.info.get("subdivisionScheme")
                                                 or usd_x.get("subdivisionScheme", "none")))
            if (obj.info.get("orientation") or usd_x.get("orientation")) == "leftHanded":
                mesh.CreateOrientationAttr("leftHanded")
            pts = mesh.CreatePointsAttr()
            ext = mesh.CreateExtentAttr()
            per_time = None  # (normals primvar, rows) written per frame
            pv_api = UsdGeom.PrimvarsAPI(mesh)
            if s.uv is not None:
                st = pv_api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                          UsdGeom.Tokens.faceVarying)
                uv, idx = s.uv, s.uv_index
                if (idx < 0).any():  # corners without a UV: USD has no "none", give them an extra (0, 0)
                    uv = np.concatenate([uv, [[0.0, 0.0]]])
                    idx = np.where(idx < 0, uv.shape[0] - 1, idx)
                    dropped.append("'no UV' on some corners (written as (0, 0))")
                st.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
                st.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
            if s.normals is not None:
                nv = pv_api.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                          UsdGeom.Tokens.faceVarying)
                gidx = surface.normal_index[_corner_slice(surface, obj.polygons)]
                keep = np.unique(gidx[gidx >= 0])
                idx = s.normal_index
                if (idx < 0).any():
                    idx = np.where(idx < 0, 0, idx)
                    dropped.append("'no normal' on some corners")
                nv.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
                if recompute or surface.normal_frames is not None:
                    per_time = (nv, keep)
                else:
                    nv.Set(Vt.Vec3fArray.FromNumpy(surface.normals[keep].astype(np.float32)))
            pvname = obj.info.get("color_primvar") or "displayColor"
            if colors is not None:
                c = colors[verts].astype(np.float32)
                if pvname == "displayColor":
                    dc = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
                    dc.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(c[:, :3])))
                    if c.shape[1] == 4:
                        op = mesh.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.vertex)
                        op.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(c[:, 3])))
                else:
                    four = c.shape[1] == 4
                    pv = pv_api.CreatePrimvar(pvname, Sdf.ValueTypeNames.Color4fArray if four
                                              else Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
                    pv.Set((Vt.Vec4fArray if four else Vt.Vec3fArray).FromNumpy(np.ascontiguousarray(c)))
            else:
                const = obj.info.get("displayColor") or usd_x.get("displayColor")
                if isinstance(const, list) and len(const) == 3:
                    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*const)]))
            values, per_face = s.face_runs("usemtl")
            if values:
                used: set = set()
                mats = []
                for name in values:
                    if name not in material_prims:
                        mat_path = known.get(name)
                        if not (isinstance(mat_path, str) and Sdf.Path.IsValidPathString(mat_path)
                                and mat_path.startswith("/")):
                            mat_path = str(root.AppendChild("_materials").AppendChild(
                                _safe_name(name, set(p.rsplit("/", 1)[-1] for p in material_prims.values()))))
                        if not stage.GetPrimAtPath(str(Sdf.Path(mat_path).GetParentPath())):
                            UsdGeom.Scope.Define(stage, Sdf.Path(mat_path).GetParentPath())
                        _define_material(stage, mat_path, descs.get(name))
                        material_prims[name] = mat_path
                    mats.append(UsdShade.Material(stage.GetPrimAtPath(material_prims[name])))
                if len(values) == 1 and (per_face == 0).all():  # one material on the whole mesh (Blender)
                    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mats[0])
                else:
                    for j, name in enumerate(values):
                        faces_j = np.flatnonzero(per_face == j).astype(np.int32)
                        sub = UsdGeom.Subset.CreateUniqueGeomSubset(
                            mesh, _safe_name(name, used), "face", Vt.IntArray.FromNumpy(faces_j),
                            MATERIAL_FAMILY
                        )
                        UsdShade.MaterialBindingAPI.Apply(sub.GetPrim()).Bind(mats[j])
                    UsdGeom.Subset.SetFamilyType(mesh, MATERIAL_FAMILY, UsdGeom.Tokens.nonOverlapping)
                    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
            self.meshes.append((obj, mesh, pts, ext, per_time))
        stage.SetDefaultPrim(stage.GetPrimAtPath(root))
        unknown = sorted(set(surface.face_runs("usemtl")[0]) - set(descs))
        if surface.materials and unknown:
            dropped.append(f"materials {', '.join(unknown)} have no definition in the .mtl texts "
                           "(bound by name)")
        self.dropped = list(dict.fromkeys(dropped))



    def frames(self, f: np.ndarray) -> None:
        """Time samples of the next ``f.shape[0]`` frames, ``f (n, N0, 3)`` float64, object by object."""
        Vt, surface = self.Vt, self.surface
        normals = None
        if any(per_time is not None for *_, per_time in self.meshes):
            normals = [frame_normals(surface, f[j], self.k + j, self.moved, self.vary)
                       for j in range(f.shape[0])]
        f32 = f.astype(np.float32)
        for obj, _, pts, ext, per_time in self.meshes:
            for j in range(f.shape[0]):
                t = self.codes[self.k + j]
                fk = f32[j][obj.vertices]
                pts.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(fk)), t)
                ext.Set(Vt.Vec3fArray.FromNumpy(np.stack([fk.min(axis=0), fk.max(axis=0)])), t)
            if per_time is not None:
                nv, keep = per_time
                for j in range(f.shape[0]):
                    values = Vt.Vec3fArray.FromNumpy(normals[j][keep].astype(np.float32))
                    nv.Set(values, self.codes[self.k + j])
        self.k += f.shape[0]

    def finish(self, names) -> None:
        """The ``customData`` record of every mesh prim (the first one's holds the frame names)."""
        for obj, mesh, *_ in self.meshes:
            custom = {"vertex_of": _vertex_record(obj.vertices)}
            if obj is self.meshes[0][0]:
                custom.update(_sequence_record(self.surface, names, self.n_frames, self.n0, self.extras))
            mesh.GetPrim().SetCustomDataByKey(CUSTOM_KEY, json.dumps(custom, separators=(",", ":")))


def _corner_slice(surface: Surface, polygons: range) -> slice:
    start = np.concatenate([[0], np.cumsum(surface.face_sizes)])
    return slice(int(start[polygons.start]), int(start[polygons.stop]))


def _vertex_record(verts: np.ndarray):
    """An object's input vertices for ``customData``: a range when they are one, else the list."""
    if verts.size and np.array_equal(verts, np.arange(verts[0], verts[0] + verts.size)):
        return {"start": int(verts[0]), "stop": int(verts[0] + verts.size)}
    return [int(v) for v in verts]


def _sequence_record(surface: Surface, names, n_frames: int, n0: int, extras: dict) -> dict:
    """What USD has no place for, kept in the first mesh prim's ``customData`` for this reader."""
    custom = {"n_vertices": int(n0), "frame_names": [str(n) for n in names]}
    if surface.statements:
        custom["statements"] = [[int(n), kw, v] for n, kw, v in surface.statements]
    if surface.mtllib:
        custom["mtllib"] = [list(m) for m in surface.mtllib] if len(surface.mtllib) == n_frames else []
    if surface.materials:
        custom["materials"] = {k: v.decode("utf-8", "replace") for k, v in surface.materials.items()}
    if extras.get("color_space"):
        custom["color_space"] = "linear"
    others = {k: v for k, v in extras.items() if k not in ("usd", "fps", "start_frame", "color_space")}
    if others:
        custom["extras"] = others
    return custom


def write_sequence(
    output, frames, surface, names, *, moved=True, overwrite=False, inputs=None, precision=None
) -> list[Path]:
    """The USD writer ``write.write_sequence`` dispatches to (``.usd``/``.usdc`` crate, ``.usda`` text)."""
    out = check_output_file(output, inputs=inputs, overwrite=overwrite)
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3 or f.shape[2] != 3 or f.shape[0] != len(names):
        raise ParameterError(f"frames must have shape (F, N, 3) with one name per frame, got {f.shape}")
    stage, dropped = stage_for_sequence(f, surface, names, moved=moved)
    if dropped:
        warn_dropped(f"{out.name}: not stored in USD: {'; '.join(dropped)}")
    with atomic_path(out) as tmp:  # ends in out's suffix, which picks the crate or text format
        if not stage.GetRootLayer().Export(str(tmp)):
            raise SequenceError(f"{out.name}: usd-core could not export the stage")
    return [out]


class FrameStream:
    """A USD stage written as its frames come, all-or-nothing: the streaming form of
    :func:`write_sequence` (the same stage when read back). The stage is created on a temporary file
    beside ``output`` (``atomic.atomic_path``) with every prim and what does not change; each
    ``write(frames (f, N0, 3), names)`` authors those frames' time samples and, for a crate file
    (``.usdc``, ``.usd``), saves the layer: the crate appends the new samples to the file and keeps
    them there rather than in memory, so memory holds one block (measured in ``docs/scale.md``). A
    ``.usda`` text layer is written once, at the end (its samples stay in memory until then). The file
    is renamed to ``output`` when the ``with`` block ends without an error after exactly ``n_frames``
    frames (the ``customData`` record with the frame names added first); otherwise the temporary is
    removed and an existing ``output`` is left as it was."""

    def __init__(self, output, surface, n_points: int, n_frames: int, *, overwrite: bool = False,
                 inputs=None, precision: int | None = None):
        self.out = check_output_file(output, inputs=inputs, overwrite=overwrite)
        _pxr("writing USD")
        self.surface, self.n, self.n_frames = surface, int(n_points), int(n_frames)
        self.names: list[str] = []
        self.written: list[Path] = []
        self._ctx = atomic_path(self.out)
        self._stage = self._writer = None
        self._incremental = self.out.suffix.lower() != ".usda"
        self._mtllib: list = []

    def __enter__(self) -> FrameStream:
        Usd, *_ = _pxr("writing USD")
        tmp = self._ctx.__enter__()
        try:
            self._stage = Usd.Stage.CreateNew(str(tmp))
            if self._stage is None:
                raise SequenceError(f"{self.out.name}: usd-core could not create the stage")
            self._writer = _StageWriter(self._stage, self.surface, self.n, self.n_frames, True)
        except BaseException as exc:
            self._release()
            self._ctx.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def write(self, frames, names, mtllib=()) -> None:
        """Author a block of frames' time samples (``mtllib``: the block's material library names,
        one tuple per frame, kept in the ``customData`` record as the whole writer keeps them)."""
        f = stream_block(self.out, frames, names, len(self.names), self.n_frames, self.n)
        self._writer.frames(f)
        self.names += list(names)
        self._mtllib += list(mtllib)
        if self._incremental and not self._stage.GetRootLayer().Save():
            raise SequenceError(f"{self.out.name}: usd-core could not save the stage")

    def _release(self) -> None:
        self._writer = self._stage = None

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None and len(self.names) != self.n_frames:
            exc = ParameterError(f"{self.out.name}: {len(self.names)} of {self.n_frames} frames written")
            self._release()
            self._ctx.__exit__(type(exc), exc, None)  # removes the temporary
            raise exc
        if exc_type is not None:
            self._release()
            return bool(self._ctx.__exit__(exc_type, exc, tb))
        try:
            if len(self._mtllib) == self.n_frames:  # every frame's, as the whole writer has them
                self._writer.surface = dataclasses.replace(self.surface, mtllib=tuple(self._mtllib))
            self._writer.finish(self.names)
            if not self._stage.GetRootLayer().Save():
                raise SequenceError(f"{self.out.name}: usd-core could not save the stage")
            dropped = self._writer.dropped
        except BaseException as e:
            self._release()
            self._ctx.__exit__(type(e), e, e.__traceback__)
            raise
        self._release()
        self._ctx.__exit__(None, None, None)
        if dropped:
            warn_dropped(f"{self.out.name}: not stored in USD: {'; '.join(dropped)}")
        self.written = [self.out]
        return False


FORMAT = Format("usd", "USD stage", (".usd", ".usda", ".usdc"), frames=False, read=read_sequence,
                write=write_sequence, stream=FrameStream, open=open_range, needs="pxr")
