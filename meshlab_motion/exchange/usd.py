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

import functools
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from ..sequence import Surface, recompute_normals
from .atomic import atomic_write_bytes
from .onefile import (
    check_output_file,
    chosen_samples,
    fps_and_start,
    frame_times,
    names_from_file,
    normals_move,
    require,
    warn_dropped,
    weld_corner_values,
)

CUSTOM_KEY = "meshlab_motion"
MATERIAL_FAMILY = "materialBind"


def _pxr(what: str):
    require("pxr", "usd", what)
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    return Usd, UsdGeom, UsdShade, Sdf, Vt, Gf


def _one_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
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


def _find_mesh(stage, path: Path, prim):
    _, UsdGeom, *_ = _pxr("reading USD")
    if prim is not None:
        p = stage.GetPrimAtPath(str(prim))
        if not p or not p.IsValid():
            raise SequenceError(f"{path.name}: no prim at {prim}")
        if not p.IsA(UsdGeom.Mesh):
            raise SequenceError(
                f"{path.name}: prim {prim} is a {p.GetTypeName() or 'typeless prim'}, not a Mesh"
            )
        return UsdGeom.Mesh(p)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise SequenceError(f"{path.name}: no Mesh prim in the stage")
    if len(meshes) > 1:
        shown = ", ".join(str(p.GetPath()) for p in meshes[:8]) + (", ..." if len(meshes) > 8 else "")
        raise SequenceError(
            f"{path.name}: {len(meshes)} Mesh prims ({shown}); pick one with --prim PATH (prim=)"
        )
    return UsdGeom.Mesh(meshes[0])


def _time_codes(mesh) -> list:
    """The frames' time codes: the samples of ``points`` (else of the transforms above), else default."""
    Usd, UsdGeom, *_ = _pxr("reading USD")
    times = list(mesh.GetPointsAttr().GetTimeSamples())
    if not times:
        p = mesh.GetPrim()
        found = set()
        while p and not p.IsPseudoRoot():
            if p.IsA(UsdGeom.Xformable):
                found.update(UsdGeom.Xformable(p).GetTimeSamples())
            p = p.GetParent()
        times = sorted(found)
    return times or [Usd.TimeCode.Default()]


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


def _material_runs(mesh, n_faces: int, where: str):
    """``(statements, materials {name: path})`` from the ``materialBind`` face subsets."""
    _, UsdGeom, UsdShade, *_ = _pxr("reading USD")
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, "face", MATERIAL_FAMILY)
    if not subsets:
        return (), {}
    label = np.full(n_faces, -1, dtype=np.int64)
    names: list[str] = []
    paths: dict[str, str] = {}
    for sub in subsets:
        rel = UsdShade.MaterialBindingAPI(sub.GetPrim()).GetDirectBinding()
        mpath = rel.GetMaterialPath()
        name = mpath.name if mpath and not mpath.isEmpty else sub.GetPrim().GetName()
        if name not in names:
            names.append(name)
            paths[name] = str(mpath) if mpath and not mpath.isEmpty else ""
        idx = np.asarray(sub.GetIndicesAttr().Get() or [], dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n_faces):
            raise SequenceError(
                f"{where}: GeomSubset {sub.GetPath()} indexes face {int(idx.max()) + 1} of {n_faces}"
            )
        label[idx] = names.index(name)
    starts = np.flatnonzero(np.diff(np.concatenate([[-2], label])) != 0)
    statements = tuple((int(s), "usemtl", names[label[s]]) for s in starts if label[s] >= 0)
    return statements, paths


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
        for what, values in (("UV", raw.surface.uv), ("normal", raw.surface.normals)):
            if values is not None and not np.isfinite(values).all():
                raise SequenceError(f"{Path(path).name}: non-finite {what} values (a damaged file?)")
        return raw

    return wrapped


@_stage_errors
def read_sequence(path: Path, *, frames=None, prim=None, **options):
    """Read one ``Mesh`` prim of a USD stage into a ``load.RawSequence`` (see the module docstring).

    Parameters
    ----------
    path : Path
    frames : None, int, slice or "start:stop:step"
        Time samples to keep (``paths.select_frames`` over the sorted time codes).
    prim : str, optional
        Path of the Mesh prim (required when the stage holds several).
    """
    from .load import RawSequence

    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to USD")
    _, UsdGeom, *_ = _pxr(f"reading {path.suffix}")
    stage = _open(path)
    mesh = _find_mesh(stage, path, prim)
    mprim = mesh.GetPrim()
    ppath = str(mprim.GetPath())
    base = f"{path.name} {ppath}"
    times = _time_codes(mesh)
    chosen = chosen_samples(path, len(times), frames)
    t0 = times[chosen[0]]

    def tc(t):
        return f"time code {t:g}" if isinstance(t, float) else "default time"

    counts_attr, index_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    sizes = _array(counts_attr.Get(t0), base, "faceVertexCounts").astype(np.int64)
    corners = _array(index_attr.Get(t0), base, "faceVertexIndices").astype(np.int64)
    if counts_attr.GetNumTimeSamples() > 1 or index_attr.GetNumTimeSamples() > 1:
        for k in chosen[1:]:
            t = times[k]
            if not (
                np.array_equal(np.asarray(counts_attr.Get(t)), sizes)
                and np.array_equal(np.asarray(index_attr.Get(t)), corners)
            ):
                raise SequenceError(
                    f"{base} ({tc(t)}, frame {k + 1}): connectivity differs from frame {chosen[0] + 1}"
                )
    if sizes.size == 0:
        raise SequenceError(f"{base}: no faces")
    if sizes.min() < 3:
        raise SequenceError(f"{base}: face {int(np.flatnonzero(sizes < 3)[0]) + 1} has fewer than 3 corners")
    if int(sizes.sum()) != corners.size:
        raise SequenceError(
            f"{base}: faceVertexCounts sum to {int(sizes.sum())}, faceVertexIndices has {corners.size}"
        )

    points_attr = mesh.GetPointsAttr()
    cache = UsdGeom.XformCache()
    out = None
    moved_by_xform = False
    for j, k in enumerate(chosen):
        t = times[k]
        pts = _array(points_attr.Get(t), f"{base} ({tc(t)}, frame {k + 1})", "points", (3,)).astype(
            np.float64
        )
        if out is None:
            n = pts.shape[0]
            if corners.size and (corners.min() < 0 or corners.max() >= n):
                raise SequenceError(
                    f"{base}: faceVertexIndices refer to point {int(corners.max()) + 1} of {n}"
                )
            out = np.empty((len(chosen), n, 3))
        elif pts.shape[0] != out.shape[1]:
            raise SequenceError(
                f"{base} ({tc(t)}, frame {k + 1}): {pts.shape[0]} points, "
                f"frame {chosen[0] + 1} has {out.shape[1]}"
            )
        cache.SetTime(t)
        m = np.asarray(cache.GetLocalToWorldTransform(mprim), dtype=np.float64)
        if not np.array_equal(m, np.eye(4)):
            moved_by_xform = True
            pts = pts @ m[:3, :3] + m[3, :3]
        out[j] = pts

    notices = []
    if moved_by_xform:
        notices.append(f"{base}: points taken to world space (the prim's transform applied)")
    uv = uv_index = normals = normal_index = colors = None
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
        later = []  # time-sampled normals: corners are welded only where they agree at every time
        if nattr.GetNumTimeSamples() > 1:
            later = [np.asarray(nattr.Get(times[k]), dtype=np.float64).reshape(-1, 3) for k in chosen[1:]]
        normals, normal_index = weld_corner_values(corners, *got, more=later)
    dc = mesh.GetDisplayColorPrimvar()
    extras_usd = {}
    if dc and dc.HasValue():
        vals = np.asarray(dc.Get(t0), dtype=np.float64).reshape(-1, 3)
        if (
            dc.GetInterpolation() in ("vertex", "varying")
            and not dc.IsIndexed()
            and vals.shape[0] == out.shape[1]
        ):
            colors = np.clip(vals, 0.0, 1.0)
        elif dc.GetInterpolation() == "constant" and vals.shape[0] >= 1:
            extras_usd["displayColor"] = vals[0].tolist()
        else:
            notices.append(f"{base}: displayColor with {dc.GetInterpolation()} interpolation not carried")
    statements, mat_paths = _material_runs(mesh, sizes.size, base)
    custom = {}
    raw_custom = mprim.GetCustomDataByKey(CUSTOM_KEY)
    if isinstance(raw_custom, str):
        try:
            custom = json.loads(raw_custom)
        except ValueError:
            custom = {}
    mtllib, materials = (), {}
    stored = custom.get("statements")
    if isinstance(stored, list):  # written by this module: the input's own statements (groups, order)
        ok = all(isinstance(s, list) and len(s) == 3 for s in stored)
        if ok:
            statements = tuple((int(n), str(kw), str(v)) for n, kw, v in stored)
    if isinstance(custom.get("mtllib"), list) and len(custom["mtllib"]) == len(times):
        mtllib = tuple(tuple(custom["mtllib"][k]) for k in chosen)
    if isinstance(custom.get("materials"), dict):
        materials = {str(k): str(v).encode("utf-8") for k, v in custom["materials"].items()}
    tcps = float(stage.GetTimeCodesPerSecond())
    fps = float(stage.GetFramesPerSecond())
    sel_times = [float(times[k]) if isinstance(times[k], float) else 0.0 for k in chosen]
    extras_usd.update(
        {
            "prim": ppath,
            "timeCodesPerSecond": tcps,
            "framesPerSecond": fps,
            "time_codes": sel_times,
            "upAxis": str(UsdGeom.GetStageUpAxis(stage)),
            "orientation": str(mesh.GetOrientationAttr().Get()),
            "subdivisionScheme": str(mesh.GetSubdivisionSchemeAttr().Get()),
        }
    )
    if stage.HasAuthoredMetadata("metersPerUnit"):
        extras_usd["metersPerUnit"] = float(UsdGeom.GetStageMetersPerUnit(stage))
    if mat_paths:
        extras_usd["materials"] = mat_paths
    extras = {"fps": tcps, "start_frame": sel_times[0], "usd": extras_usd}
    for k, v in (custom.get("extras") or {}).items():  # other formats' headers carried through USD
        extras.setdefault(k, v)
    surface = Surface(
        face_sizes=sizes,
        face_corners=corners,
        uv=uv,
        uv_index=uv_index,
        normals=normals,
        normal_index=normal_index,
        colors=colors,
        statements=statements,
        mtllib=mtllib,
        materials=materials,
        extras=extras,
    )
    names = names_from_file(custom.get("frame_names"), path, chosen, len(times))
    return RawSequence(out, surface, names, tuple(k + 1 for k in chosen), tuple(notices))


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


def _mesh_path(extras: dict) -> str:
    p = (extras.get("usd") or {}).get("prim")
    if isinstance(p, str) and p.startswith("/") and p.count("/") >= 2:
        from pxr import Sdf

        if Sdf.Path.IsValidPathString(p):
            return p
    return "/Root/mesh"


def stage_for_sequence(frames, surface: Surface, names, *, moved: bool = True):
    """An in-memory ``Usd.Stage`` holding the animation (what :func:`write_sequence` exports).

    Parameters
    ----------
    frames : (F, N0, 3) float array
        Positions of the input vertices in every frame.
    surface : Surface
    names : sequence of F str
    moved : bool
        Recompute the normals from ``frames`` (the positions differ from the input's); so are they
        when the input's normals moved with the mesh (``extras["normals_vary"]``).
    """
    Usd, UsdGeom, UsdShade, Sdf, Vt, Gf = _pxr("writing USD")
    f = np.asarray(frames, dtype=np.float64)
    n_frames = f.shape[0]
    extras = surface.extras or {}
    usd_x = extras.get("usd") or {}
    fps, start = fps_and_start(extras, 1.0)
    tcps = float(usd_x.get("timeCodesPerSecond", fps))
    codes = frame_times(extras, "usd.time_codes", n_frames)
    if codes is None or len(set(codes)) != n_frames:
        codes = [start + k for k in range(n_frames)]
    stage = Usd.Stage.CreateInMemory()
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetFramesPerSecond(float(usd_x.get("framesPerSecond", tcps)))
    stage.SetStartTimeCode(codes[0])
    stage.SetEndTimeCode(codes[-1])
    UsdGeom.SetStageUpAxis(stage, "Z" if usd_x.get("upAxis") == "Z" else "Y")
    mpu = usd_x.get("metersPerUnit")
    # authored always: USD's fallback is centimetres, which Blender's importer scales by 0.01
    UsdGeom.SetStageMetersPerUnit(stage, float(mpu) if isinstance(mpu, (int, float)) and mpu > 0 else 1.0)
    mpath = Sdf.Path(_mesh_path(extras))
    for anc in reversed(mpath.GetParentPath().GetPrefixes()):
        UsdGeom.Xform.Define(stage, anc)
    root = stage.GetPrimAtPath(mpath.GetPrefixes()[0])
    stage.SetDefaultPrim(root)
    mesh = UsdGeom.Mesh.Define(stage, mpath)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(surface.face_sizes.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(surface.face_corners.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(str(usd_x.get("subdivisionScheme", "none")))
    if usd_x.get("orientation") == "leftHanded":
        mesh.CreateOrientationAttr("leftHanded")
    pts = mesh.CreatePointsAttr()
    ext = mesh.CreateExtentAttr()
    f32 = f.astype(np.float32)
    for k, t in enumerate(codes):
        pts.Set(Vt.Vec3fArray.FromNumpy(f32[k]), t)
        ext.Set(Vt.Vec3fArray.FromNumpy(np.stack([f32[k].min(axis=0), f32[k].max(axis=0)])), t)
    pv_api = UsdGeom.PrimvarsAPI(mesh)
    dropped = []
    if surface.uv is not None:
        st = pv_api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        uv, idx = surface.uv, surface.uv_index
        if (idx < 0).any():  # corners without a UV: USD has no "none", give them an extra (0, 0)
            uv = np.concatenate([uv, [[0.0, 0.0]]])
            idx = np.where(idx < 0, uv.shape[0] - 1, idx)
            dropped.append("'no UV' on some corners (written as (0, 0))")
        st.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
        st.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    if surface.normals is not None:
        nv = pv_api.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying)
        idx = surface.normal_index
        if (idx < 0).any():
            idx = np.where(idx < 0, 0, idx)
            dropped.append("'no normal' on some corners")
        nv.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
        if normals_move(surface, moved):
            for k, t in enumerate(codes):
                nv.Set(Vt.Vec3fArray.FromNumpy(recompute_normals(f[k], surface).astype(np.float32)), t)
        else:
            nv.Set(Vt.Vec3fArray.FromNumpy(surface.normals.astype(np.float32)))
    if surface.colors is not None:
        dc = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
        dc.Set(Vt.Vec3fArray.FromNumpy(surface.colors[:, :3].astype(np.float32)))
        if surface.colors.shape[1] == 4:
            op = mesh.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.vertex)
            op.Set(Vt.FloatArray.FromNumpy(surface.colors[:, 3].astype(np.float32)))
    elif isinstance(usd_x.get("displayColor"), list) and len(usd_x["displayColor"]) == 3:
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(
            Vt.Vec3fArray([Gf.Vec3f(*usd_x["displayColor"])])
        )
    values, per_face = surface.face_runs("usemtl")
    if values:
        looks = mpath.GetPrefixes()[0].AppendChild("Looks")
        UsdGeom.Scope.Define(stage, looks)
        used: set = set()
        known = usd_x.get("materials") or {}
        for j, name in enumerate(values):
            faces_j = np.flatnonzero(per_face == j).astype(np.int32)
            mat_path = known.get(name)
            if not (
                isinstance(mat_path, str)
                and Sdf.Path.IsValidPathString(mat_path)
                and mat_path.startswith("/")
            ):
                mat_path = looks.AppendChild(_safe_name(name, used))
            mat = UsdShade.Material.Define(stage, Sdf.Path(str(mat_path)))
            sub = UsdGeom.Subset.CreateUniqueGeomSubset(
                mesh, _safe_name(f"{name}", set()), "face", Vt.IntArray.FromNumpy(faces_j), MATERIAL_FAMILY
            )
            UsdShade.MaterialBindingAPI.Apply(sub.GetPrim()).Bind(mat)
        UsdGeom.Subset.SetFamilyType(mesh, MATERIAL_FAMILY, UsdGeom.Tokens.nonOverlapping)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    if surface.materials:
        libs = sorted(surface.materials)  # Blender writes one per frame: name a few, not hundreds
        shown = ", ".join(libs)
        if len(libs) > 3:
            shown = f"{len(libs)} files: {libs[0]}, {libs[1]}, ..., {libs[-1]}"
        dropped.append(f".mtl definitions ({shown}) as USD shading (kept as text in customData)")
    custom = {"frame_names": [str(n) for n in names]}
    if surface.statements:
        custom["statements"] = [[int(n), kw, v] for n, kw, v in surface.statements]
    if surface.mtllib:
        custom["mtllib"] = [list(m) for m in surface.mtllib] if len(surface.mtllib) == n_frames else []
    if surface.materials:
        custom["materials"] = {k: v.decode("utf-8", "replace") for k, v in surface.materials.items()}
    others = {k: v for k, v in extras.items() if k not in ("usd", "fps", "start_frame")}
    if others:
        custom["extras"] = others
    mesh.GetPrim().SetCustomDataByKey(CUSTOM_KEY, json.dumps(custom, separators=(",", ":")))
    return stage, dropped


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
    with tempfile.TemporaryDirectory(prefix=".usd-", dir=out.parent if out.parent.is_dir() else None) as tmp:
        tmp_file = os.path.join(tmp, "stage" + out.suffix.lower())
        if not stage.GetRootLayer().Export(tmp_file):
            raise SequenceError(f"{out.name}: usd-core could not export the stage")
        payload = Path(tmp_file).read_bytes()
    return [atomic_write_bytes(out, payload)]
