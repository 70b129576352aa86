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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from ..extras import require
from ..sequence import Surface, frame_normals
from .atomic import atomic_path
from .frame import Format, RawSequence
from .isolated import run_isolated
from .ogawa import check_ogawa
from .onefile import (
    ObjectPart,
    check_output_file,
    chosen_samples,
    combine_parts,
    distinct_arrays,
    fps_and_start,
    normals_move,
    sample_names,
    split_objects,
    stream_block,
    warn_dropped,
    weld_corner_values,
    world_normal_frames,
)


def _abc(what: str):
    require("alembic3d", what, hint="or convert the file with Blender (File > Import > Alembic, then "
            "File > Export > USD) and read the .usd")
    import imath  # installed with alembic3d
    from alembic3d import Abc, AbcCoreAbstract, AbcGeom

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


def _xform_times(obj, Abc, AbcGeom) -> list[float]:
    """Sample times of the ``Xform``\\ s above ``obj`` (they move it too)."""
    out = []
    p = obj.getParent()
    while p is not None and p.valid() and p.getFullName() != "/":
        if AbcGeom.IXform.matches(p.getMetaData()):
            xs = AbcGeom.IXform(p, Abc.WrapExistingFlag.kWrapExisting).getSchema()
            ts = xs.getTimeSampling()
            out += [float(ts.getSampleTime(i)) for i in range(int(xs.getNumSamples()))]
        p = p.getParent()
    return out


def _object_name(obj, AbcGeom) -> str:
    """The object a PolyMesh belongs to: its parent ``Xform`` (Blender's ``/Object/ObjectMesh``), else
    the PolyMesh's own name."""
    p = obj.getParent()
    if p is not None and p.valid() and p.getFullName() != "/" and AbcGeom.IXform.matches(p.getMetaData()):
        return p.getName()
    return obj.getName()


def _read_polymesh(obj, times, chosen, path: Path, lost: list, Abc, AbcGeom, positions: bool = True):
    """One PolyMesh at the chosen times: an ``onefile.ObjectPart`` in world space (``positions`` false:
    its ``frames`` are ``(0, n, 3)``, read later by frame range, :class:`AbcFrames`)."""
    name = obj.getFullName()
    base = f"{path.name} {name}"
    schema = AbcGeom.IPolyMesh(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()

    def at(k):  # a selector by time: ISampleSelector(int) is taken as a time, not an index
        return Abc.ISampleSelector(times[k], Abc.ISampleSelector.TimeIndexType.kNearIndex)

    first = schema.getValue(at(chosen[0]))
    sizes = _np(first.getFaceCounts(), np.int64)
    raw_corners = _np(first.getFaceIndices(), np.int64)
    if sizes.size == 0 or int(sizes.sum()) != raw_corners.size or sizes.min() < 3:
        raise SequenceError(f"{base}: face counts and indices do not describe polygons")
    corners = reverse_winding(sizes, raw_corners)
    n_points = int(_np(first.getPositions()).size // 3)
    if raw_corners.max() >= n_points:
        raise SequenceError(f"{base}: face indices refer to point {int(raw_corners.max()) + 1} of {n_points}")
    mats = [_world(obj, times[k], Abc, AbcGeom) for k in chosen]
    if positions:
        out = _positions(obj, schema, times, chosen, range(len(chosen)), base, Abc, AbcGeom)
    else:  # read later by frame range (AbcFrames): the first sample's point count only
        out = np.empty((0, n_points, 3))
    moved = any(not np.array_equal(m, np.eye(4)) for m in mats)
    sel0 = at(chosen[0])
    uv = _param(schema.getUVsParam(), sel0, sizes, corners, out.shape[1], 2, Abc, AbcGeom)
    nrm = _param(schema.getNormalsParam(), sel0, sizes, corners, out.shape[1], 3, Abc, AbcGeom)
    for what, got in (("UV", uv), ("normal", nrm)):
        if got is not None and not np.isfinite(got[0]).all():
            raise SequenceError(f"{base}: non-finite {what} values (a damaged archive?)")
    uv = None if uv is None else weld_corner_values(corners, *uv)
    normals = normal_index = nframes = None
    if nrm is not None:  # welded where the corners' normals agree in every sample
        sampled = schema.getNormalsParam().getNumSamples() > 1
        vals = [nrm[0]]
        for k in chosen[1:] if sampled else ():  # static normals: one sample, the same in every frame
            g = _param(schema.getNormalsParam(), at(k), sizes, corners, out.shape[1], 3, Abc, AbcGeom)
            if g is not None and not np.isfinite(g[0]).all():
                raise SequenceError(f"{base} (frame {k + 1}): non-finite normal values (a damaged archive?)")
            vals.append(g[0] if g is not None and g[0].shape == nrm[0].shape else nrm[0])
        if not sampled:
            vals = vals * len(chosen)  # references, no copies
        if moved:
            vals = world_normal_frames(vals, mats)
        normals, normal_index = weld_corner_values(corners, vals[0], nrm[1], more=distinct_arrays(vals[1:]))
        if sampled:  # the file's own normals of every frame
            ok = normal_index >= 0
            rep = np.zeros(normals.shape[0], dtype=np.int64)
            rep[normal_index[ok][::-1]] = np.flatnonzero(ok)[::-1]
            nframes = np.stack([v[nrm[1][rep]] for v in vals])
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
    arb = schema.getArbGeomParams()
    if arb.valid() and arb.getNumProperties():
        shown = ", ".join(arb.getPropertyHeader(i).getName() for i in range(arb.getNumProperties()))
        lost.append(f"arbGeomParams {shown} of {name}")
    surface = Surface(
        face_sizes=sizes,
        face_corners=corners,
        uv=None if uv is None else uv[0],
        uv_index=None if uv is None else uv[1],
        normals=normals,
        normal_index=normal_index,
        statements=tuple(statements),
        normal_frames=nframes,
    )
    return ObjectPart(_object_name(obj, AbcGeom), out, surface, {"mesh": obj.getName(), "prim": name}), schema


def _positions(obj, schema, times, chosen, rows, base: str, Abc, AbcGeom) -> np.ndarray:
    """World-space positions ``(len(rows), n, 3)`` float64 of the samples ``chosen[j]`` for ``j`` in
    ``rows``, checked against the sample ``chosen[0]`` (point count; connectivity, when the mesh's
    topology may change): what the whole reader and :class:`AbcFrames` share."""

    def at(k):
        return Abc.ISampleSelector(times[k], Abc.ISampleSelector.TimeIndexType.kNearIndex)

    first = schema.getValue(at(chosen[0]))
    n = int(_np(first.getPositions()).size // 3)
    heterogeneous = schema.getTopologyVariance() == AbcGeom.MeshTopologyVariance.kHeterogenousTopology
    counts = indices = None
    out = np.empty((len(rows), n, 3))
    for i, j in enumerate(rows):
        k = chosen[j]
        s = first if j == 0 else schema.getValue(at(k))
        where = f"{base} (time {times[k]:.6g} s, frame {k + 1})"
        pts = _np(s.getPositions(), np.float64).reshape(-1, 3)
        if pts.shape[0] != n:
            raise SequenceError(f"{where}: {pts.shape[0]} points, frame {chosen[0] + 1} has {n}")
        if heterogeneous and j:
            if counts is None:
                counts, indices = _np(first.getFaceCounts()), _np(first.getFaceIndices())
            if not (np.array_equal(_np(s.getFaceCounts()), counts)
                    and np.array_equal(_np(s.getFaceIndices()), indices)):
                raise SequenceError(f"{where}: connectivity differs from frame {chosen[0] + 1}")
        m = _world(obj, times[k], Abc, AbcGeom)
        out[i] = pts if np.array_equal(m, np.eye(4)) else pts @ m[:3, :3] + m[3, :3]
    return out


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


def _check_container(path: Path) -> None:
    """``ogawa.check_ogawa`` over the file, mapped read-only (not read into memory)."""
    if path.stat().st_size == 0:
        check_ogawa(b"", path.name)
        return
    check_ogawa(np.memmap(path, dtype=np.uint8, mode="r"), path.name)


@_archive_errors
def read_sequence(path: Path, *, frames=None, prim=None, **options):
    """Read the PolyMeshes of an Alembic archive into a ``frame.RawSequence`` (see the module docstring).

    The container is checked first (``ogawa.check_ogawa``), then the archive is read in a forked child
    process (``isolated.run_isolated``): damage that the check cannot see and that crashes the C++
    library is one error line, and Alembic's own stderr lines never reach the user."""
    path = Path(path)
    frames_out, surface, names, numbers, _ = _isolated(path, frames, prim, options, positions=True)
    return RawSequence(frames_out, surface, names, numbers, (), source=path.name)


@_archive_errors
def open_range(path: Path, *, frames=None, prim=None, normal_frames_budget: int | None = None, **options):
    """:func:`read_sequence` without the positions: ``(AbcFrames, surface, names, numbers, notices)``, the
    same surface, names and checks of the archive's layout, the positions then read by frame range by
    whichever process calls the :class:`AbcFrames` (``load.open_sequence``). ``None`` when a PolyMesh
    stores its normals per sample and the frames' positions would take more than
    ``normal_frames_budget`` bytes as float64 (the whole reader is used then: see ``docs/scale.md``).
    Checked and read in a child process as :func:`read_sequence` is."""
    path = Path(path)
    got = _isolated(path, frames, prim, options, positions=False, budget=normal_frames_budget)
    if got is None:
        return None
    _, surface, names, numbers, reader = got
    return reader, surface, names, numbers, ()


def _isolated(path: Path, frames, prim, options: dict, **kwargs):
    """:func:`_read` after the options' and the container's checks, in a forked child (``isolated``)."""
    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to Alembic")
    _abc(f"reading {path.suffix}")
    _check_container(path)
    return run_isolated(_read, path, frames, prim, options, name=path.name, what="damaged Alembic archive",
                        library="the Alembic library", **kwargs)


def _open_meshes(path: Path, prim, Abc, AbcGeom):
    """``(archive, PolyMeshes read)`` of ``path`` (``prim``: the one to read alone)."""
    try:
        archive = Abc.IArchive(str(path))
    except Exception as exc:  # RuntimeError from the C++ reader
        raise SequenceError(
            f"{path.name}: cannot open as Alembic: {' '.join(str(exc).split())[:160]}"
        ) from None
    meshes = _meshes(archive.getTop(), AbcGeom, [])
    if prim is not None:
        picked = [m for m in meshes if m.getFullName() == str(prim)] or [
            m for m in meshes if _object_name(m, AbcGeom) == str(prim)]
        if not picked:
            shown = ", ".join(m.getFullName() for m in meshes[:8])
            raise SequenceError(f"{path.name}: no PolyMesh at {prim} (PolyMeshes: {shown or 'none'})")
        meshes = picked[:1]
    elif not meshes:
        raise SequenceError(f"{path.name}: no PolyMesh in the archive")
    return archive, meshes


def _read(path: Path, frames, prim, options, *, positions: bool, budget: int | None = None):
    """What :func:`read_sequence` and :func:`open_range` share: ``(frames or None, surface, names,
    numbers, AbcFrames)``; ``None`` when ``budget`` refuses a reading by range (:func:`open_range`)."""
    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to Alembic")
    Abc, AbcGeom, _, _ = _abc(f"reading {path.suffix}")
    archive, meshes = _open_meshes(path, prim, Abc, AbcGeom)
    found = set()
    for obj in meshes:
        schema = AbcGeom.IPolyMesh(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
        ts = schema.getTimeSampling()
        found.update(float(ts.getSampleTime(i)) for i in range(int(schema.getNumSamples())))
        found.update(_xform_times(obj, Abc, AbcGeom))
    times = sorted(found) or [0.0]
    chosen = chosen_samples(path, len(times), frames)
    if not positions and budget is not None:
        schemas = [AbcGeom.IPolyMesh(o, Abc.WrapExistingFlag.kWrapExisting).getSchema() for o in meshes]
        sampled = any(sc.getNormalsParam().valid() and sc.getNormalsParam().getNumSamples() > 1
                      for sc in schemas)
        sel = Abc.ISampleSelector(times[chosen[0]], Abc.ISampleSelector.TimeIndexType.kNearIndex)
        n_all = sum(int(_np(sc.getValue(sel).getPositions()).size // 3) for sc in schemas)
        if sampled and len(chosen) * n_all * 24 > budget:
            return None
    parts, lost, first_schema = [], [], None
    for obj in meshes:
        part, schema = _read_polymesh(obj, times, chosen, path, lost, Abc, AbcGeom, positions=positions)
        parts.append(part)
        first_schema = first_schema or schema
    extras = {"abc": {"times": [times[k] for k in chosen]}}
    if len(parts) == 1:
        extras["abc"]["prim"] = parts[0].info["prim"]
    if len(times) > 1:
        step = float(np.median(np.diff(times)))
        regular = np.allclose(np.diff(times), step, rtol=1e-6, atol=1e-9)
        tst = first_schema.getTimeSampling().getTimeSamplingType()
        if regular and step > 0:
            fps = float(np.round(1.0 / step, 6))
        elif tst.isUniform() and tst.getTimePerCycle() > 0:
            fps = float(np.round(1.0 / tst.getTimePerCycle(), 6))
        else:
            fps = None
        if fps:
            extras["fps"] = fps
            extras["start_frame"] = float(np.round(times[chosen[0]] * fps, 6))
    else:
        tst = first_schema.getTimeSampling().getTimeSamplingType()
        if tst.isUniform() and tst.getTimePerCycle() > 0:
            fps = float(np.round(1.0 / tst.getTimePerCycle(), 6))
            extras["fps"] = fps
            extras["start_frame"] = float(np.round(times[chosen[0]] * fps, 6))
    frames_out, surface = combine_parts(parts, extras, n_frames=len(chosen))
    if lost:
        warn_dropped(f"{path.name}: not kept: {'; '.join(dict.fromkeys(lost))}")
    reader = None
    if not positions:
        reader = AbcFrames(str(path), tuple(m.getFullName() for m in meshes), tuple(times), tuple(chosen),
                           tuple(p.frames.shape[1] for p in parts))
        frames_out = None
    del archive
    return frames_out, surface, sample_names(path, chosen), tuple(k + 1 for k in chosen), reader


@dataclass(frozen=True)
class AbcFrames:
    """Frames of an Alembic archive read by sample (picklable: any process that sees the file reads a
    range itself): ``reader(a, b)`` -> ``(b - a, N, 3)`` float64, the world-space positions of the
    ``a``-th to ``b-1``-th chosen samples of every PolyMesh read, side by side, as
    :func:`read_sequence` gives them (the same checks and messages per sample). Each call opens the
    archive and reads those samples only (``ISampleSelector``)."""

    path: str
    meshes: tuple  # full names of the PolyMeshes read, in order
    times: tuple  # every sample time of the archive's meshes and transforms (seconds), sorted
    chosen: tuple  # index into ``times`` of every frame
    points: tuple  # points of every PolyMesh

    @property
    def n_frames(self) -> int:
        return len(self.chosen)

    @property
    def n_points(self) -> int:
        return int(sum(self.points))

    def __call__(self, start: int, stop: int) -> np.ndarray:
        path = Path(self.path)
        return run_isolated(_read_range, path, self, int(start), int(stop), name=path.name,
                            what="damaged Alembic archive", library="the Alembic library")


@_archive_errors
def _read_range(path: Path, frames: AbcFrames, start: int, stop: int) -> np.ndarray:
    Abc, AbcGeom, _, _ = _abc(f"reading {path.suffix}")
    archive, meshes = _open_meshes(path, None, Abc, AbcGeom)
    by_name = {m.getFullName(): m for m in meshes}
    out = np.empty((stop - start, frames.n_points, 3))
    v0 = 0
    for name, n in zip(frames.meshes, frames.points, strict=True):
        obj = by_name.get(name)
        if obj is None:
            raise SequenceError(f"{path.name}: no PolyMesh at {name} any more (the file changed while read)")
        schema = AbcGeom.IPolyMesh(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
        X = _positions(obj, schema, frames.times, frames.chosen, range(start, stop), f"{path.name} {name}",
                       Abc, AbcGeom)
        if X.shape[1] != n:
            raise SequenceError(f"{path.name} {name}: {X.shape[1]} points, {n} when the file was opened")
        out[:, v0:v0 + n] = X
        v0 += n
    del archive
    return out


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------
class _ArchiveWriter:
    """An Ogawa archive written sample by sample: one ``Xform`` + ``PolyMesh`` per object, created when
    the writer is; :meth:`frame` appends every object's sample of one frame (positions, normals); Alembic
    writes each sample to the file as it is set, so memory holds one frame. :meth:`close` adds the face
    sets and releases every Alembic object, which finishes the file."""

    def __init__(self, filename: str, surface: Surface, n_vertices: int, moved: bool):
        Abc, AbcGeom, AbcCoreAbstract, imath = _abc("writing .abc")
        self.AbcGeom, self.imath = AbcGeom, imath
        extras = surface.extras or {}
        fps, start = fps_and_start(extras, 1.0)
        self.surface, self.moved = surface, moved
        self.vary = bool(extras.get("normals_vary")) or normals_move(surface, moved)
        self.archive = Abc.OArchive(filename)
        ti = self.archive.addTimeSampling(AbcCoreAbstract.TimeSampling(1.0 / fps, start / fps))
        single = (extras.get("abc") or {}).get("prim")
        self.objects = split_objects(surface, n_vertices)
        self.meshes = []  # (object, xform, schema, counts, indices, uv sample, normal index, normal rows)
        used = set()
        for obj in self.objects:
            prim = obj.info.get("prim") or (single if len(self.objects) == 1 else None)
            parts = [p for p in str(prim).split("/") if p] if prim else []
            name = obj.name if obj.name and "/" not in obj.name else (parts[0] if parts else "mesh")
            while name in used:
                name = f"{name}_"
            used.add(name)
            shape = obj.info.get("mesh") or (parts[-1] if len(parts) > 1 else f"{name}Shape")
            s = obj.surface
            sizes = s.face_sizes
            xform = AbcGeom.OXform(self.archive.getTop(), name)
            mesh = AbcGeom.OPolyMesh(xform, str(shape).replace("/", "_"), ti)
            counts = imath.IntArrayFromBuffer(sizes.astype(np.int32))
            indices = imath.IntArrayFromBuffer(reverse_winding(sizes, s.face_corners).astype(np.int32))
            uv_sample = None
            if s.uv is not None:
                idx = np.where(s.uv_index < 0, 0, s.uv_index)
                uv_sample = AbcGeom.OV2fGeomParamSample(
                    imath.V2fArrayFromBuffer(np.ascontiguousarray(s.uv, dtype=np.float32)),
                    _uint_array(imath, reverse_winding(sizes, idx)),
                    AbcGeom.GeometryScope.kFacevaryingScope,
                )
            n_idx = keep = None
            if s.normals is not None:
                idx = np.where(s.normal_index < 0, 0, s.normal_index)
                n_idx = _uint_array(imath, reverse_winding(sizes, idx))
                gidx = surface.normal_index[_corner_slice(surface, obj.polygons)]
                keep = np.unique(gidx[gidx >= 0])
            self.meshes.append((obj, xform, mesh, counts, indices, uv_sample, n_idx, keep))
        self.k = 0

    def frame(self, positions: np.ndarray) -> None:
        """Append frame ``self.k``: ``positions (N0, 3)`` of the input vertices."""
        AbcGeom, imath, k = self.AbcGeom, self.imath, self.k
        normals = None
        if self.surface.normals is not None:
            normals = frame_normals(self.surface, positions, k, self.moved, self.vary)
        for obj, _, mesh, counts, indices, uv_sample, n_idx, keep in self.meshes:
            pts = imath.V3fArrayFromBuffer(np.ascontiguousarray(positions[obj.vertices], dtype=np.float32))
            args = [pts, indices, counts]
            if k == 0:
                args.append(uv_sample if uv_sample is not None else AbcGeom.OV2fGeomParamSample())
            if n_idx is not None:
                if len(args) == 3:
                    args.append(AbcGeom.OV2fGeomParamSample())
                args.append(
                    AbcGeom.ON3fGeomParamSample(
                        imath.V3fArrayFromBuffer(np.ascontiguousarray(normals[keep], dtype=np.float32)),
                        n_idx,
                        AbcGeom.GeometryScope.kFacevaryingScope,
                    )
                )
            mesh.getSchema().set(AbcGeom.OPolyMeshSchemaSample(*args))
        self.k += 1

    def close(self, finish: bool = True) -> None:
        """Add the face sets (``finish``) and release the archive (the file is complete once gone)."""
        AbcGeom, imath = self.AbcGeom, self.imath
        try:
            if finish:
                for obj, _, mesh, *_ in self.meshes:
                    schema = mesh.getSchema()
                    values, per_poly = obj.surface.face_runs("usemtl")
                    for j, mat in enumerate(values):
                        fs = schema.createFaceSet(mat)
                        faces = np.flatnonzero(per_poly == j).astype(np.int32)
                        fs.getSchema().set(AbcGeom.OFaceSetSchemaSample(imath.IntArrayFromBuffer(faces)))
        finally:
            self.meshes = []
            self.archive = None
            gc.collect()  # the archive is finished when its last Python reference is gone


def _uint_array(imath, values):
    arr = imath.UnsignedIntArray(int(values.size))
    for i, v in enumerate(values.tolist()):  # imath has no buffer constructor for unsigned ints
        arr[i] = v
    return arr


def _corner_slice(surface: Surface, polygons: range) -> slice:
    start = np.concatenate([[0], np.cumsum(surface.face_sizes)])
    return slice(int(start[polygons.start]), int(start[polygons.stop]))


def _dropped(out: Path, surface: Surface, names, n_frames: int) -> None:
    """The one warning line for what Alembic has no place for."""
    lost = []
    if tuple(names) != sample_names(out, range(n_frames)):
        lost.append("frame names")
    if any(k == "g" for _, k, _ in surface.statements):
        lost.append("groups")
    if any(k == "s" for _, k, _ in surface.statements):
        lost.append("smoothing groups")
    if surface.materials:
        lost.append(".mtl definitions (materials are face sets by name)")
    if surface.colors is not None:
        lost.append("vertex colours")
    if lost:
        warn_dropped(f"{out.name}: not stored in Alembic: {', '.join(lost)}")


def write_sequence(
    output, frames, surface, names, *, moved=True, overwrite=False, inputs=None, precision=None
) -> list[Path]:
    """The Alembic writer ``write.write_sequence`` dispatches to (Ogawa archive; see the module docstring)."""
    out = check_output_file(output, inputs=inputs, overwrite=overwrite)
    _abc("writing .abc")
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3 or f.shape[2] != 3 or f.shape[0] != len(names):
        raise ParameterError(f"frames must have shape (F, N, 3) with one name per frame, got {f.shape}")
    _dropped(out, surface, names, f.shape[0])
    with atomic_path(out) as tmp:
        writer = _ArchiveWriter(str(tmp), surface, f.shape[1], moved)
        try:
            for k in range(f.shape[0]):
                writer.frame(f[k])
        except BaseException:
            writer.close(finish=False)
            raise
        writer.close()
    return [out]


class FrameStream:
    """An Alembic archive written as its frames come, all-or-nothing: the streaming form of
    :func:`write_sequence` (the same archive when read back; the bytes differ only by the archive's
    date metadata). ``write(frames (f, N0, 3), names)`` appends every object's samples of those frames
    to a temporary archive beside ``output`` (``atomic.atomic_path``), finished and renamed to
    ``output`` when the ``with`` block ends without an error after exactly ``n_frames`` frames;
    otherwise it is removed and an existing ``output`` is left as it was. Memory holds one block."""

    def __init__(self, output, surface, n_points: int, n_frames: int, *, overwrite: bool = False,
                 inputs=None, precision: int | None = None):
        self.out = check_output_file(output, inputs=inputs, overwrite=overwrite)
        _abc("writing .abc")
        self.surface, self.n, self.n_frames = surface, int(n_points), int(n_frames)
        self.names: list[str] = []
        self.written: list[Path] = []
        self._ctx = atomic_path(self.out)
        self._writer = None

    def __enter__(self) -> FrameStream:
        tmp = self._ctx.__enter__()
        try:
            self._writer = _ArchiveWriter(str(tmp), self.surface, self.n, True)
        except BaseException as exc:
            self._ctx.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def write(self, frames, names, mtllib=()) -> None:
        """Append a block of frames (``mtllib`` is not kept: Alembic has no material libraries)."""
        f = stream_block(self.out, frames, names, len(self.names), self.n_frames, self.n)
        for x in f:
            self._writer.frame(x)
        self.names += list(names)

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None and len(self.names) != self.n_frames:
            exc = ParameterError(f"{self.out.name}: {len(self.names)} of {self.n_frames} frames written")
            exc_type, tb = type(exc), None
            self._writer.close(finish=False)
            self._ctx.__exit__(exc_type, exc, tb)  # removes the temporary
            raise exc
        if exc_type is not None:
            self._writer.close(finish=False)
            return bool(self._ctx.__exit__(exc_type, exc, tb))
        try:
            self._writer.close()
        except BaseException as e:  # the archive could not be finished: nothing is kept
            self._ctx.__exit__(type(e), e, e.__traceback__)
            raise
        self._ctx.__exit__(None, None, None)
        _dropped(self.out, self.surface, self.names, self.n_frames)
        self.written = [self.out]
        return False


FORMAT = Format("alembic", "Alembic archive", (".abc",), frames=False, read=read_sequence,
                write=write_sequence, stream=FrameStream, open=open_range, needs="alembic3d")
