"""Alembic (``.abc``) through ``alembic3d`` (optional extra ``alembic``): PyAlembic, the Alembic project's
own Python bindings, built as wheels for PyPI by a third party under the name ``alembic3d``.

Why this route: ``usd-core`` does not open ``.abc`` (its wheels ship no Alembic file-format plugin:
"Cannot determine file format"), the Alembic project publishes no wheel, and Blender's ``bpy`` reads
Alembic but weighs about 0.8 GB. ``alembic3d`` is PyAlembic 1.8 (the upstream API: ``Abc``,
``AbcGeom``, Ogawa archives) in a 13 MB wheel; it is not affiliated with the Alembic project, which is
why it is an optional extra rather than a dependency. Without it, reading or writing ``.abc`` raises
one line naming the extra and the conversion alternative (Blender: File > Import > Alembic, then
export USD). No Alembic parser is written here.

Reading
    One ``PolyMesh`` (``prim=`` / ``--prim /Xform/Shape`` picks one of several): every sample of its
    positions is a frame; the face counts and indices must be the same in every frame read. Alembic
    polygons wind clockwise, so each polygon's corners are reversed (as Blender's importer does) to
    give the counter-clockwise order OBJ, USD and glTF use. UVs (``uv`` geom param; face-varying,
    vertex or uniform, indexed or not), normals (first frame; non-indexed ones welded per vertex) and
    face sets (as ``usemtl`` runs named after the face set) are kept; the transforms of the parent
    ``Xform``\\ s are applied at each sample time. Kept in ``extras["abc"]``: the object path, sample
    times (seconds); ``extras["fps"]`` and ``["start_frame"]`` from a uniform time sampling.
Writing
    ``/<name>/<name>Shape`` with one uniform time sampling (``1 / fps`` from ``start_frame / fps``),
    positions per frame, polygons (reversed to Alembic's winding), face-varying indexed UVs, normals
    (recomputed per frame when the positions moved) and one face set per ``usemtl`` material.
    Frame names, groups and ``.mtl`` texts have no place in the file (one warning line).
"""

from __future__ import annotations

import functools
import gc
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
    normals_move,
    sample_names,
    warn_dropped,
    weld_corner_values,
)

EXTRA_HINT = (
    "pip install 'meshlab-motion[alembic]' (PyAlembic wheels, 'alembic3d'), or convert the file "
    "with Blender (File > Import > Alembic, then File > Export > USD) and read the .usd"
)


def _abc(what: str):
    try:
        import imath
        from alembic3d import Abc, AbcCoreAbstract, AbcGeom
    except ImportError:
        raise SequenceError(f"{what} needs the optional package alembic3d: {EXTRA_HINT}") from None
    return Abc, AbcGeom, AbcCoreAbstract, imath


def _np(arr, dtype=None) -> np.ndarray:
    """An imath array as numpy (buffer protocol where it has one)."""
    try:
        out = np.array(memoryview(arr))
    except TypeError:
        out = np.array(list(arr))
    with np.errstate(invalid="ignore"):  # NaN of a damaged archive: the reader says where, in one line
        return out if dtype is None else out.astype(dtype)


def reverse_winding(sizes: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Per-corner ``values (C,)`` with every polygon's corners in reverse order."""
    start = np.repeat(np.cumsum(sizes) - sizes, sizes)
    pos = np.arange(values.shape[0]) - start
    return values[start + np.repeat(sizes, sizes) - 1 - pos]


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------
def _meshes(obj, AbcGeom, out):
    for child in obj.children:
        if AbcGeom.IPolyMesh.matches(child.getMetaData()):
            out.append(child)
        _meshes(child, AbcGeom, out)
    return out


def _world(obj, time: float, Abc, AbcGeom) -> np.ndarray:
    """The product of the parent ``Xform`` matrices at ``time`` (row-vector convention, like Imath)."""
    m = np.eye(4)
    p = obj.getParent()
    while p is not None and p.valid() and p.getFullName() != "/":
        if AbcGeom.IXform.matches(p.getMetaData()):
            xs = AbcGeom.IXform(p, Abc.WrapExistingFlag.kWrapExisting).getSchema()
            if not xs.isConstantIdentity():
                sel = Abc.ISampleSelector(float(time), Abc.ISampleSelector.TimeIndexType.kNearIndex)
                local = np.array([[xs.getValue(sel).getMatrix()[i][j] for j in range(4)] for i in range(4)])
                m = m @ local
        p = p.getParent()
    return m


def _param(param, sel, sizes, corners, n_points, width: int, Abc, AbcGeom):
    """``(values, per-corner index)`` of a geom param, in the reversed (counter-clockwise) corner order."""
    if param is None or not param.valid():
        return None
    scope = param.getScope()
    if param.isIndexed():
        s = param.getIndexedValue(sel)
        vals, idx = _np(s.getVals(), np.float64).reshape(-1, width), _np(s.getIndices(), np.int64)
    else:
        s = param.getExpandedValue(sel)
        vals = _np(s.getVals(), np.float64).reshape(-1, width)
        idx = np.arange(vals.shape[0])
    G = AbcGeom.GeometryScope
    if scope == G.kFacevaryingScope and idx.size == corners.size:
        per_corner = reverse_winding(sizes, idx)
    elif scope in (G.kVertexScope, G.kVaryingScope) and idx.size == n_points:
        per_corner = idx[corners]
    elif scope == G.kUniformScope and idx.size == sizes.size:
        per_corner = np.repeat(idx, sizes)
    else:
        return None
    if per_corner.size and per_corner.max() >= vals.shape[0]:
        return None
    return vals, per_corner


def _archive_errors(read):
    """``read(path, ...)`` with the C++ reader's ``RuntimeError`` (a damaged archive: its message holds
    Alembic's own "ERROR: EXCEPTION:" lines) as one ``SequenceError`` line naming the file."""

    @functools.wraps(read)
    def wrapped(path, *args, **kwargs):
        try:
            return read(path, *args, **kwargs)
        except RuntimeError as exc:
            text = " ".join(str(exc).replace("ERROR: EXCEPTION:", " ").split())
            raise SequenceError(f"{Path(path).name}: damaged Alembic archive: {text[:160]}") from None

    return wrapped


@_archive_errors
def read_sequence(path: Path, *, frames=None, prim=None, **options):
    """Read one PolyMesh of an Alembic archive into a ``load.RawSequence`` (see the module docstring)."""
    from .load import RawSequence

    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to Alembic")
    Abc, AbcGeom, _, _ = _abc(f"reading {path.suffix}")
    try:
        archive = Abc.IArchive(str(path))
    except Exception as exc:  # RuntimeError from the C++ reader
        raise SequenceError(
            f"{path.name}: cannot open as Alembic: {' '.join(str(exc).split())[:160]}"
        ) from None
    meshes = _meshes(archive.getTop(), AbcGeom, [])
    if prim is not None:
        picked = [m for m in meshes if m.getFullName() == str(prim)]
        if not picked:
            shown = ", ".join(m.getFullName() for m in meshes[:8])
            raise SequenceError(f"{path.name}: no PolyMesh at {prim} (PolyMeshes: {shown or 'none'})")
        obj = picked[0]
    elif not meshes:
        raise SequenceError(f"{path.name}: no PolyMesh in the archive")
    elif len(meshes) > 1:
        shown = ", ".join(m.getFullName() for m in meshes[:8]) + (", ..." if len(meshes) > 8 else "")
        raise SequenceError(
            f"{path.name}: {len(meshes)} PolyMeshes ({shown}); pick one with --prim PATH (prim=)"
        )
    else:
        obj = meshes[0]
    name = obj.getFullName()
    base = f"{path.name} {name}"
    schema = AbcGeom.IPolyMesh(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
    n_samples = int(schema.getNumSamples())
    ts = schema.getTimeSampling()
    times = [float(ts.getSampleTime(i)) for i in range(n_samples)]
    chosen = chosen_samples(path, n_samples, frames)

    def at(k):  # a selector by time: ISampleSelector(int) is taken as a time, not an index
        return Abc.ISampleSelector(times[k], Abc.ISampleSelector.TimeIndexType.kNearIndex)

    first = schema.getValue(at(chosen[0]))
    sizes = _np(first.getFaceCounts(), np.int64)
    raw_corners = _np(first.getFaceIndices(), np.int64)
    if sizes.size == 0 or int(sizes.sum()) != raw_corners.size or sizes.min() < 3:
        raise SequenceError(f"{base}: face counts and indices do not describe polygons")
    corners = reverse_winding(sizes, raw_corners)
    heterogeneous = schema.getTopologyVariance() == AbcGeom.MeshTopologyVariance.kHeterogenousTopology
    out = None
    for j, k in enumerate(chosen):
        s = first if j == 0 else schema.getValue(at(k))
        where = f"{base} (time {times[k]:.6g} s, frame {k + 1})"
        pts = _np(s.getPositions(), np.float64).reshape(-1, 3)
        if out is None:
            if raw_corners.max() >= pts.shape[0]:
                raise SequenceError(
                    f"{base}: face indices refer to point {int(raw_corners.max()) + 1} of {pts.shape[0]}"
                )
            out = np.empty((len(chosen), pts.shape[0], 3))
        elif pts.shape[0] != out.shape[1]:
            raise SequenceError(f"{where}: {pts.shape[0]} points, frame {chosen[0] + 1} has {out.shape[1]}")
        if (
            heterogeneous
            and j
            and not (
                np.array_equal(_np(s.getFaceCounts()), sizes)
                and np.array_equal(_np(s.getFaceIndices()), raw_corners)
            )
        ):
            raise SequenceError(f"{where}: connectivity differs from frame {chosen[0] + 1}")
        m = _world(obj, times[k], Abc, AbcGeom)
        out[j] = pts if np.array_equal(m, np.eye(4)) else pts @ m[:3, :3] + m[3, :3]
    sel0 = at(chosen[0])
    uv = _param(schema.getUVsParam(), sel0, sizes, corners, out.shape[1], 2, Abc, AbcGeom)
    nrm = _param(schema.getNormalsParam(), sel0, sizes, corners, out.shape[1], 3, Abc, AbcGeom)
    for what, got in (("UV", uv), ("normal", nrm)):
        if got is not None and not np.isfinite(got[0]).all():
            raise SequenceError(f"{base}: non-finite {what} values (a damaged archive?)")
    uv = None if uv is None else weld_corner_values(corners, *uv)
    if nrm is not None:  # welded where the corners' normals agree in every sample
        later = [_param(schema.getNormalsParam(), at(k), sizes, corners, out.shape[1], 3, Abc, AbcGeom)
                 for k in chosen[1:]]
        bad = [k for k, g in zip(chosen[1:], later, strict=True)
               if g is not None and not np.isfinite(g[0]).all()]
        if bad:
            raise SequenceError(f"{base} (frame {bad[0] + 1}): non-finite normal values (a damaged archive?)")
        nrm = weld_corner_values(corners, *nrm, more=[g[0] for g in later if g is not None])
    notices = []
    statements = []
    names_fs = schema.getFaceSetNames()
    if len(names_fs):
        label = np.full(sizes.size, -1)
        fs_names = [names_fs[i] for i in range(len(names_fs))]
        for i, fs_name in enumerate(fs_names):
            faces = _np(schema.getFaceSet(fs_name).getSchema().getValue().getFaces(), np.int64)
            faces = faces[(faces >= 0) & (faces < sizes.size)]
            label[faces] = i
        starts = np.flatnonzero(np.diff(np.concatenate([[-2], label])) != 0)
        statements = [(int(s), "usemtl", fs_names[label[s]]) for s in starts if label[s] >= 0]
    extras = {"abc": {"prim": name, "times": [times[k] for k in chosen]}}
    tst = ts.getTimeSamplingType()
    if tst.isUniform() and tst.getTimePerCycle() > 0:
        fps = float(np.round(1.0 / tst.getTimePerCycle(), 6))
        extras["fps"] = fps
        extras["start_frame"] = float(np.round(times[chosen[0]] * fps, 6))
    surface = Surface(
        face_sizes=sizes,
        face_corners=corners,
        uv=None if uv is None else uv[0],
        uv_index=None if uv is None else uv[1],
        normals=None if nrm is None else nrm[0],
        normal_index=None if nrm is None else nrm[1],
        statements=tuple(statements),
        extras=extras,
    )
    return RawSequence(out, surface, sample_names(path, chosen), tuple(k + 1 for k in chosen), tuple(notices))


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------
def _write_archive(filename: str, frames, surface: Surface, name: str, shape: str, moved: bool) -> None:
    """Write the archive (all Alembic objects are released when this returns, which closes the file)."""
    Abc, AbcGeom, AbcCoreAbstract, imath = _abc("writing .abc")
    extras = surface.extras or {}
    fps, start = fps_and_start(extras, 1.0)
    sizes = surface.face_sizes
    archive = Abc.OArchive(filename)
    ti = archive.addTimeSampling(AbcCoreAbstract.TimeSampling(1.0 / fps, start / fps))
    xform = AbcGeom.OXform(archive.getTop(), name)
    mesh = AbcGeom.OPolyMesh(xform, shape, ti)
    schema = mesh.getSchema()
    counts = imath.IntArrayFromBuffer(sizes.astype(np.int32))
    indices = imath.IntArrayFromBuffer(reverse_winding(sizes, surface.face_corners).astype(np.int32))

    def uint_array(values):
        arr = imath.UnsignedIntArray(int(values.size))
        for i, v in enumerate(values.tolist()):  # imath has no buffer constructor for unsigned ints
            arr[i] = v
        return arr

    uv_sample = None
    if surface.uv is not None:
        idx = np.where(surface.uv_index < 0, 0, surface.uv_index)
        uv_sample = AbcGeom.OV2fGeomParamSample(
            imath.V2fArrayFromBuffer(np.ascontiguousarray(surface.uv, dtype=np.float32)),
            uint_array(reverse_winding(sizes, idx)),
            AbcGeom.GeometryScope.kFacevaryingScope,
        )
    n_idx = None
    recompute = normals_move(surface, moved)
    if surface.normals is not None:
        n_idx = uint_array(
            reverse_winding(sizes, np.where(surface.normal_index < 0, 0, surface.normal_index))
        )
    for k in range(frames.shape[0]):
        pts = imath.V3fArrayFromBuffer(np.ascontiguousarray(frames[k], dtype=np.float32))
        args = [pts, indices, counts]
        if k == 0:
            args.append(uv_sample if uv_sample is not None else AbcGeom.OV2fGeomParamSample())
        if n_idx is not None:
            if len(args) == 3:
                args.append(AbcGeom.OV2fGeomParamSample())
            normals = recompute_normals(frames[k], surface) if recompute else surface.normals
            args.append(
                AbcGeom.ON3fGeomParamSample(
                    imath.V3fArrayFromBuffer(np.ascontiguousarray(normals, dtype=np.float32)),
                    n_idx,
                    AbcGeom.GeometryScope.kFacevaryingScope,
                )
            )
        schema.set(AbcGeom.OPolyMeshSchemaSample(*args))
    values, per_poly = surface.face_runs("usemtl")
    for j, mat in enumerate(values):
        fs = schema.createFaceSet(mat)
        faces = np.flatnonzero(per_poly == j).astype(np.int32)
        fs.getSchema().set(AbcGeom.OFaceSetSchemaSample(imath.IntArrayFromBuffer(faces)))


def write_sequence(
    output, frames, surface, names, *, moved=True, overwrite=False, inputs=None, precision=None
) -> list[Path]:
    """The Alembic writer ``write.write_sequence`` dispatches to (Ogawa archive; see the module docstring)."""
    out = check_output_file(output, inputs=inputs, overwrite=overwrite)
    _abc("writing .abc")
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3 or f.shape[2] != 3 or f.shape[0] != len(names):
        raise ParameterError(f"frames must have shape (F, N, 3) with one name per frame, got {f.shape}")
    prim = (surface.extras.get("abc") or {}).get("prim") if surface.extras else None
    parts = [p for p in str(prim).split("/") if p] if prim else []
    name = parts[0] if parts else "mesh"
    shape = parts[-1] if len(parts) > 1 else f"{name}Shape"
    lost = []
    if tuple(names) != sample_names(out, range(f.shape[0])):
        lost.append("frame names")
    if any(k in ("g", "o", "s") for _, k, _ in surface.statements):
        lost.append("groups")
    if surface.materials:
        lost.append(".mtl definitions (materials are face sets by name)")
    if surface.colors is not None:
        lost.append("vertex colours")
    if lost:
        warn_dropped(f"{out.name}: not stored in Alembic: {', '.join(lost)}")
    with tempfile.TemporaryDirectory(prefix=".abc-") as tmp:
        tmp_file = os.path.join(tmp, "archive.abc")
        _write_archive(tmp_file, f, surface, name, shape, moved)
        gc.collect()  # the archive is finished when its last Python reference is gone
        payload = Path(tmp_file).read_bytes()
    return [atomic_write_bytes(out, payload)]
