"""What the one-file animation formats share (USD, PC2/MDD, glTF, Alembic): output checks, frame
selection over time samples, frame names, optional dependencies, the one-line "dropped" warning.

Frame names
    A one-file animation has no file per frame, so its frames are named ``"<stem>.<k>.obj"`` (``k`` the
    1-based sample number in the file, zero-padded to 4 digits): written to a folder they become OBJ
    files of those names, and a writer that can store names (USD, glTF) stores the input's own names
    and its reader gives them back.
Timing (``Surface.extras``)
    Readers put what they know of the timing into ``extras``: ``"fps"`` (frames per second) and
    ``"start_frame"`` (frame number of the first frame, in the source's own time code), plus a
    sub-dictionary per format (``extras["usd"]``, ``extras["pc2"]``, ...) with its header fields.
    Writers of another format use ``fps``/``start_frame`` when they have no header of their own
    (defaults: 24 fps, the format's usual first frame).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from .. import errors
from ..errors import SequenceError
from ..validation import frame_indices
from .outputs import check_outputs

#: fps written when the input carried none (USD's and Blender's default).
DEFAULT_FPS = 24.0


def check_output_file(output, *, inputs=None, overwrite: bool = False) -> Path:
    """The one-file writers' form of ``outputs.check_outputs``: ``output`` as one file; returns its
    absolute path. Raises ``ParameterError``."""
    return check_outputs(files=[output], inputs=inputs or (), overwrite=overwrite)[0]


def chosen_samples(path: Path, n_total: int, frames) -> list[int]:
    """0-based indices of the samples ``frames`` selects (``validation.frame_indices``, as
    ``paths.select_frames`` selects frame files)."""
    if n_total < 1:
        raise SequenceError(f"{path.name}: the file holds no frames")
    return [int(i) for i in frame_indices(frames, n_total)]


def sample_names(path: Path, chosen) -> tuple[str, ...]:
    """``("walk.0001.obj", ...)``: the names of samples ``chosen`` (0-based) of the file ``path``."""
    return tuple(f"{Path(path).stem}.{k + 1:04d}.obj" for k in chosen)


def names_from_file(stored, path: Path, chosen, n_total: int) -> tuple[str, ...]:
    """The stored names of the ``chosen`` samples if there is one per sample, else :func:`sample_names`."""
    plain = stored is not None and all(
        isinstance(n, str) and n not in ("", ".", "..") and "/" not in n and "\0" not in n for n in stored
    )  # names decompress can write as files (``codec.records.decode_names`` checks them too)
    if plain and len(stored) == n_total and len(set(stored)) == n_total:
        return tuple(str(stored[k]) for k in chosen)
    return sample_names(path, chosen)


def warn_dropped(message: str) -> None:
    """One warning line for something a writer cannot keep (``errors.DroppedDataWarning``)."""
    category = getattr(errors, "DroppedDataWarning", UserWarning)
    warnings.warn(message, category, stacklevel=3)


def fps_and_start(extras: dict, default_start: float) -> tuple[float, float]:
    """``(fps, start_frame)`` from ``Surface.extras`` (defaults :data:`DEFAULT_FPS`, ``default_start``)."""
    fps = extras.get("fps")
    fps = float(fps) if isinstance(fps, (int, float)) and fps > 0 else DEFAULT_FPS
    start = extras.get("start_frame")
    start = float(start) if isinstance(start, (int, float)) else float(default_start)
    return fps, start


def frame_times(extras: dict, key: str, n: int):
    """``extras[fmt][key]`` when it is a list of ``n`` numbers (one per frame written), else ``None``."""
    fmt, _, name = key.partition(".")
    values = (extras.get(fmt) or {}).get(name)
    if isinstance(values, (list, tuple)) and len(values) == n:
        try:
            return [float(v) for v in values]
        except (TypeError, ValueError):
            return None
    return None


def _to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


def linear_colors(surface) -> np.ndarray | None:
    """The surface's vertex colours as linear values (alpha unchanged), whatever space they were read
    in (``extras["color_space"]``: ``"linear"`` from USD and glTF, whose colours are linear; OBJ and PLY
    colours are sRGB-encoded, as Blender writes and reads them)."""
    if surface.colors is None:
        return None
    c = surface.colors.copy()
    if (surface.extras or {}).get("color_space") != "linear":
        c[:, :3] = _to_linear(c[:, :3])
    return c


def srgb_colors(surface) -> np.ndarray | None:
    """The surface's vertex colours sRGB-encoded (OBJ's ``v x y z r g b``), alpha unchanged."""
    if surface.colors is None:
        return None
    if (surface.extras or {}).get("color_space") != "linear":
        return surface.colors
    c = surface.colors.copy()
    c[:, :3] = _to_srgb(c[:, :3])
    return c


def describe_dropped(surface, *, polygons: bool = True) -> list[str]:
    """What of ``surface`` a positions-only (or triangles-only) format loses, as short phrases."""
    lost = []
    if polygons and surface.n_polygons:
        lost.append("polygons")
    for name, label in (("uv", "UVs"), ("normals", "normals"), ("colors", "vertex colours")):
        if getattr(surface, name) is not None:
            lost.append(label)
    if any(k in ("g", "o") for _, k, _ in surface.statements):
        lost.append("groups")
    if any(k == "usemtl" for _, k, _ in surface.statements) or surface.materials:
        lost.append("materials")
    return lost


def mark_moving_normals(frames, surface):
    """``surface`` with ``extras["normals_vary"]`` set when it has normals and ``frames (F, N, 3)`` move.

    A one-file animation stores (or its reader keeps) the normals of one time only, while its positions
    change from frame to frame; the normals move with the mesh, so writers recompute them per frame
    (``normals_move``) even when the positions are written unchanged (``clean``), as the OBJ frames
    reader arranges for sequences whose ``vn`` differ between frames.
    """
    if surface.normals is None or surface.extras.get("normals_vary"):
        return surface
    f = np.asarray(frames)
    if f.shape[0] < 2 or bool((f == f[:1]).all()):
        return surface
    return dataclasses.replace(surface, extras={**surface.extras, "normals_vary": True})


def normals_move(surface, moved: bool) -> bool:
    """Whether a writer recomputes ``surface``'s normals per frame: positions ``moved``, or the input's
    normals moved with the mesh (``extras["normals_vary"]``)."""
    return surface.normals is not None and (bool(moved) or bool(surface.extras.get("normals_vary")))


def weld_corner_values(face_corners, values, index, more=()):
    """Share per-corner values: corners of one vertex with identical values get one entry.

    USD's non-indexed ``faceVarying`` primvars (what Blender writes for ``st`` and ``normals``) and
    Alembic's non-indexed normals give every corner an entry of its own, so a UV seam cannot be told
    from a shared UV, nor a smooth normal (shared by the corners of a vertex, recomputed from their
    faces when the mesh moves) from a flat one (recomputed from its own face alone): without this,
    every face would come out flat-shaded once the positions move. Only a layout where no two corners
    share an entry is welded; an indexed layout is the file's own and is kept as it is. Values of
    other times (``more``: time-sampled normals) must agree too: a flat face lying in the plane of its
    smooth neighbours in one frame only is not welded to them.

    Parameters
    ----------
    face_corners : (C,) int array
        Vertex of every corner.
    values : (V, D) float array
    index : (C,) int array
        Entry of every corner (``-1``: none).
    more : sequence of (V, D) float arrays
        The same entries at other times (ignored when their shape differs from ``values``').

    Returns
    -------
    (values (V', D), index (C,)): entries in the order of their first corner.
    """
    idx = np.asarray(index, dtype=np.int64)
    ok = idx >= 0
    if not ok.any() or np.unique(idx[ok]).size != int(ok.sum()):
        return values, index
    vals = np.asarray(values)
    cols = [np.asarray(face_corners, dtype=np.float64)[ok, None], vals[idx[ok]]]
    cols += [np.asarray(m)[idx[ok]] for m in more if np.shape(m) == vals.shape]
    key = np.concatenate(cols, axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # groups by first corner
    rank = np.empty(order.size, dtype=np.int64)
    rank[order] = np.arange(order.size)
    out = np.full(idx.shape, -1, dtype=np.int64)
    out[ok] = rank[inverse.ravel()]
    return vals[idx[ok][first[order]]], out


def split_pose_normals(surface):
    """``surface`` with normals shared across vertices by coincidence split apart.

    A mesh file of one pose (a point cache's ``--topology`` rest mesh) may share one normal among
    corners of different vertices only because their values were equal in that pose: Blender's OBJ
    exporter de-duplicates ``vn`` by value, so on a straight body every vertex of a line along it uses
    one normal. When the cache moves those vertices apart, one shared normal cannot follow them all
    (``sequence.recompute_normals`` would give them the average of all their faces). So a normal keeps
    only the corners of one vertex, or of one flat face: a face whose corners all use one normal (and
    that no ``s`` statement marks smooth: ``s 0``/``s off`` or none) keeps that normal as its face
    normal. Each normal keeps its index for its first group of corners; the others get new normals
    (the same value) appended, so a layout without such sharing comes back unchanged.
    """
    from .load import _normal_layout, _refine

    idx = surface.normal_index
    if surface.normals is None or idx is None:
        return surface
    sizes = surface.face_sizes
    ok = idx >= 0
    if not ok.any():
        return surface
    start = np.cumsum(sizes) - sizes
    safe = np.where(ok, idx, -1)
    one_normal = (np.minimum.reduceat(safe, start) == np.maximum.reduceat(safe, start)) & (
        np.minimum.reduceat(safe, start) >= 0
    )
    values, per_poly = surface.face_runs("s")
    if values:
        smooth_value = np.array([v.strip().lower() not in ("0", "off") for v in values] + [False])
        one_normal &= ~smooth_value[per_poly]  # per_poly -1 (before any s) picks the False
    corner_face = np.repeat(np.arange(sizes.size), sizes)
    key = np.where(one_normal[corner_face], -1 - corner_face, surface.face_corners)
    label = _refine(idx, key)
    if np.unique(label[ok]).size == np.unique(idx[ok]).size:
        return surface
    normals, normal_index = _normal_layout(surface.normals, idx, label)
    return dataclasses.replace(surface, normals=normals, normal_index=normal_index)


# --------------------------------------------------------------------------------------------------
# Several objects in one file: one sequence (as an OBJ frame with several ``o`` groups holds them)
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass(eq=False)
class ObjectPart:
    """One object of a one-file scene as its reader found it.

    Attributes
    ----------
    name : str
        The object's name (Blender's object name: USD ``userProperties:blender:object_name`` or the
        parent ``Xform``, glTF node, Alembic ``Xform``).
    frames : (F, n, 3) float64 array
        World-space positions of its vertices in every frame.
    surface : Surface
        Its polygons and attributes on its own vertices (0..n-1); ``statements`` hold its ``usemtl``
        runs (no ``o``); ``extras`` are ignored.
    info : dict
        What the object's writer can put back (JSON-ready): ``mesh`` (the mesh data's name), ``prim``
        (its path in the file), ...
    """

    name: str
    frames: np.ndarray
    surface: object
    info: dict = dataclasses.field(default_factory=dict)


def combine_parts(parts, extras: dict, *, materials=(), mtl_name: str | None = None, n_frames: int):
    """One sequence of several objects: ``(frames (F, N0, 3), Surface)``.

    Vertices, polygons, UVs and normals are concatenated in the order of ``parts``; every object's
    polygons start with an ``o <name>`` statement (then its ``usemtl`` runs), as in an OBJ file with
    several objects; vertex colours of objects without any are white (glTF's and USD's meaning of
    no colour). ``materials`` (dicts of ``materials.material``) become one ``.mtl`` library
    ``mtl_name`` named by every frame. ``extras["objects"]`` lists each object's ``name`` and ``info``.
    """
    from ..sequence import Surface
    from .materials import mtl_text

    F = int(n_frames)
    frames = np.concatenate([p.frames for p in parts], axis=1) if parts else np.zeros((F, 0, 3))
    sizes, corners, statements = [], [], []
    uv, uv_idx, nrm, nrm_idx, nloc, nfr, nrule, cols = [], [], [], [], [], [], [], []
    have_uv = any(p.surface.uv is not None for p in parts)
    have_n = any(p.surface.normals is not None for p in parts)
    have_c = any(p.surface.colors is not None for p in parts)
    have_loc = any(p.surface.normal_local is not None for p in parts)
    have_rule = any(p.surface.normal_rule is not None for p in parts)
    have_nf = any(p.surface.normal_frames is not None for p in parts)
    width = max((p.surface.colors.shape[1] for p in parts if p.surface.colors is not None), default=3)
    v0 = p0 = t0 = q0 = 0
    for p in parts:
        s = p.surface
        n = p.frames.shape[1]
        sizes.append(s.face_sizes)
        corners.append(s.face_corners + v0)
        statements.append((p0, "o", p.name))
        statements.extend((p0 + int(k), kw, v) for k, kw, v in s.statements if kw != "o")
        c = s.face_corners.size
        if have_uv:
            if s.uv is None:
                uv_idx.append(np.full(c, -1, dtype=np.int64))
            else:
                uv.append(s.uv)
                uv_idx.append(np.where(s.uv_index >= 0, s.uv_index + t0, -1))
                t0 += s.uv.shape[0]
        if have_n:
            if s.normals is None:
                nrm_idx.append(np.full(c, -1, dtype=np.int64))
            else:
                q = s.normals.shape[0]
                nrm.append(s.normals)
                nrm_idx.append(np.where(s.normal_index >= 0, s.normal_index + q0, -1))
                nloc.append(s.normal_local if s.normal_local is not None else np.full((q, 3), np.nan))
                nrule.append(s.normal_rule if s.normal_rule is not None else np.zeros(q, dtype=np.int64))
                nfr.append(s.normal_frames if s.normal_frames is not None
                           else np.broadcast_to(s.normals, (F, q, 3)))
                q0 += q
        if have_c:
            cc = np.ones((n, width)) if s.colors is None else s.colors
            if cc.shape[1] < width:
                cc = np.concatenate([cc, np.ones((n, width - cc.shape[1]))], axis=1)
            cols.append(cc)
        v0 += n
        p0 += s.n_polygons
    ex = dict(extras)
    ex["objects"] = [{"name": p.name, **p.info} for p in parts]
    mats = {}
    mtllib = ()
    if materials:
        name = mtl_name or "materials.mtl"
        mats = {name: mtl_text(materials, source=str(extras.get("source", "")))}
        mtllib = ((name,),) * F
    cat = np.concatenate
    surface = Surface(
        face_sizes=cat(sizes) if sizes else np.zeros(0, np.int64),
        face_corners=cat(corners) if corners else np.zeros(0, np.int64),
        uv=cat(uv) if have_uv and uv else (np.zeros((0, 2)) if have_uv else None),
        uv_index=cat(uv_idx) if have_uv else None,
        normals=cat(nrm) if have_n and nrm else (np.zeros((0, 3)) if have_n else None),
        normal_index=cat(nrm_idx) if have_n else None,
        colors=cat(cols) if have_c else None,
        statements=tuple(statements),
        mtllib=mtllib,
        materials=mats,
        extras=ex,
        normal_rule=cat(nrule) if have_n and have_rule and nrule else None,
        normal_local=cat(nloc) if have_n and have_loc and nloc else None,
        normal_frames=cat(nfr, axis=1) if have_n and have_nf and nfr else None,
    )
    return np.ascontiguousarray(frames), surface


@dataclasses.dataclass(eq=False)
class SplitObject:
    """One object of a sequence, for writers that keep objects apart (USD prims, glTF nodes, Alembic
    ``Xform``\\ s): ``vertices`` (input vertex ids, ascending), its polygons ``polygons`` (a range of the
    sequence's), ``surface`` on its own vertices, and the ``info`` its reader recorded."""

    name: str
    vertices: np.ndarray
    polygons: range
    surface: object
    info: dict


def object_runs(surface) -> list[tuple[str, int, int]]:
    """``[(name, first polygon, end polygon)]``: the objects of a sequence, from its ``o`` statements
    (polygons before the first one, or a sequence without any, form one object named after
    ``extras["objects"][0]`` or ``"mesh"``). Objects without polygons are left out."""
    P = surface.n_polygons
    marks = [(int(n), v) for n, kw, v in surface.statements if kw == "o"]
    known = [o.get("name") for o in (surface.extras or {}).get("objects") or [] if isinstance(o, dict)]
    first = known[0] if known and known[0] else "mesh"
    if not marks:
        marks = [(0, first)]
    elif marks[0][0] > 0:
        marks = [(0, "mesh")] + marks
    runs = []
    for i, (n, name) in enumerate(marks):
        end = marks[i + 1][0] if i + 1 < len(marks) else P
        if end > n:
            runs.append((name or "mesh", n, end))
    return runs


def split_objects(surface, n_vertices: int) -> list[SplitObject]:
    """The objects of a sequence (:func:`object_runs`) on their own vertices.

    Every vertex goes with the first object whose polygons use it (a vertex used by several objects,
    possible in OBJ, is written in each); a vertex no polygon uses goes with the object of the
    nearest lower used vertex. Statements other than ``o`` are kept, shifted; UVs, normals (with
    ``normal_rule``/``normal_local``/``normal_frames``) and colours are restricted to the object.
    """
    from ..sequence import Surface

    runs = object_runs(surface)
    sizes, corners = surface.face_sizes, surface.face_corners
    start = np.concatenate([[0], np.cumsum(sizes)])
    N = int(n_vertices)
    owner = np.full(N, -1, dtype=np.int64)
    for j, (_, a, b) in reversed(list(enumerate(runs))):
        owner[corners[start[a]:start[b]]] = j
    used = np.flatnonzero(owner >= 0)
    if used.size and (owner < 0).any():  # unused vertices: the object of the nearest lower used one
        pos = np.searchsorted(used, np.flatnonzero(owner < 0), side="right") - 1
        owner[owner < 0] = owner[used[np.maximum(pos, 0)]]
    owner[owner < 0] = 0
    info = [o for o in (surface.extras or {}).get("objects") or [] if isinstance(o, dict)]
    out = []
    for j, (name, a, b) in enumerate(runs):
        c = corners[start[a]:start[b]]
        verts = np.union1d(np.flatnonzero(owner == j), c)
        local = np.searchsorted(verts, c)

        def sub(values, index, lo=int(start[a]), hi=int(start[b])):
            if values is None:
                return None, None, None
            idx = index[lo:hi]
            keep = np.unique(idx[idx >= 0])
            if keep.size == 0:  # this object has none (another one has)
                return None, None, None
            return values[keep], np.where(idx >= 0, np.searchsorted(keep, idx), -1), keep

        uv, uv_index, _ = sub(surface.uv, surface.uv_index)
        normals, normal_index, qk = sub(surface.normals, surface.normal_index)
        st = tuple((n - a, kw, v) for n, kw, v in surface.statements if a <= n < b and kw != "o")
        st += tuple((b - a, kw, v) for n, kw, v in surface.statements if n == b == surface.n_polygons
                    and kw != "o" and j == len(runs) - 1)
        meta = next((o for o in info if o.get("name") == name), {})
        part = Surface(
            face_sizes=sizes[a:b], face_corners=local, uv=uv, uv_index=uv_index, normals=normals,
            normal_index=normal_index, colors=None if surface.colors is None else surface.colors[verts],
            statements=st, extras=surface.extras,
            normal_rule=None if surface.normal_rule is None or qk is None else surface.normal_rule[qk],
            normal_local=None if surface.normal_local is None or qk is None else surface.normal_local[qk],
            normal_frames=None if surface.normal_frames is None or qk is None
            else surface.normal_frames[:, qk],
        )
        info_j = {k: v for k, v in meta.items() if k != "name"}
        out.append(SplitObject(name, verts, range(a, b), part, info_j))
    return out


def world_normals(normals: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Normals ``(n, 3)`` under the row-vector transform ``m (4, 4)`` (USD's convention): the inverse
    transpose of its linear part, then unit length."""
    lin = m[:3, :3]
    try:
        inv = np.linalg.inv(lin)
    except np.linalg.LinAlgError:  # a transform scaled to zero (an object hidden so): no normal direction
        inv = np.linalg.pinv(lin)
    n = normals @ inv.T
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def world_normal_frames(vals: list, mats: list) -> list:
    """``world_normals`` of every frame's ``(normals, transform)``, computed once per distinct pair (the
    same object for repeats, which :func:`distinct_arrays` then drops)."""
    done, out = {}, []
    for v, m in zip(vals, mats, strict=True):
        key = (id(v), m.tobytes())
        if key not in done:
            done[key] = world_normals(v, m)
        out.append(done[key])
    return out


def distinct_arrays(arrays: list) -> list:
    """``arrays`` without repeats of one object: the values ``weld_corner_values`` must agree on (a
    repeated column of its key changes nothing, and costs a copy of the corners per frame)."""
    seen, out = set(), []
    for a in arrays:
        if id(a) not in seen:
            seen.add(id(a))
            out.append(a)
    return out


def stream_block(out: Path, frames, names, n_written: int, n_frames: int, n_points: int) -> np.ndarray:
    """A one-file writer's next block of frames ``(f, n_points, 3)`` float64 (``FrameStream.write`` of
    USD and Alembic), checked against the frames already written and the ``n_frames`` announced."""
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3 or f.shape[1:] != (n_points, 3) or n_written + f.shape[0] > n_frames \
            or len(names) != f.shape[0]:
        raise errors.ParameterError(
            f"{out.name}: a block of shape {f.shape} ({len(names)} names) after "
            f"{n_written} of {n_frames} frames x {n_points} points"
        )
    return f
