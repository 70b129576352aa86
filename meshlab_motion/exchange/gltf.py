"""glTF 2.0 (``.glb``, ``.gltf``) morph-target animations through ``pygltflib`` (optional extra ``gltf``).

Writing
    One mesh whose base positions are frame 1 and whose morph targets are frames 2..F (target ``k``
    holds ``frame k+1 - frame 1``, float32), driven by a ``weights`` animation with a ``LINEAR`` sampler
    whose key ``k`` (at ``(start_frame + k) / fps`` seconds: Blender's importer shows time ``t`` at
    frame ``t * fps``, so frame numbers survive; ``start_frame`` 1 and 24 fps by default) is one-hot on
    target ``k``: three.js, Blender and every player show frame ``k`` exactly at its time and blend two
    neighbouring frames linearly in between.
    ``mesh.extras.targetNames`` names the targets after the frames (Blender's shape keys, three.js'
    ``morphTargetDictionary``).
    glTF has per-vertex attributes and triangles only: a vertex is written once per distinct
    (position, UV, normal) it carries — split at UV/normal seams — and polygons are fan triangles (one
    warning line says so); each ``usemtl`` material becomes a primitive of its own (sharing the vertex
    and target accessors) with a glTF material of that name (base colour from the ``.mtl``'s ``Kd`` when
    there is one). UVs are stored with glTF's ``v`` axis (``1 - v``). Normals, when the input has some,
    are recomputed per frame and stored as base + target normals.
    ``mesh.extras["meshlab_motion"]`` keeps what lets this reader give the input back exactly: the input
    vertex of every glTF vertex, the polygon sizes, triangle order, frame names, OBJ statements and
    ``.mtl`` texts, timing.
Reading
    The one mesh (``prim=`` name or index picks one of several): positions of all its triangle
    primitives, and frames from its ``weights`` animation (``base + sum_j w_j(t) target_j`` at every key
    time; ``CUBICSPLINE`` values taken at the keys). Without an animation, the base and then one frame
    per morph target. A file written by this module comes back with the input's vertices, polygons,
    UVs and names; another glTF as triangles on its own vertices (coincident seam vertices are merged
    by ``load.finish_sequence``'s cleaning, and share their UV and normal entries where equal), with
    ``TEXCOORD_0``, ``NORMAL`` and ``COLOR_0`` kept and each primitive's material as a ``usemtl`` run.
    Node transforms are not applied (mesh space), nor skinning: a skinned or node-animated mesh is
    read in its bind pose, with one warning line.
"""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from ..sequence import Surface, fan_triangulate, polygons_from_fan, recompute_normals
from .atomic import atomic_write_bytes
from .onefile import (
    check_output_file,
    chosen_samples,
    fps_and_start,
    names_from_file,
    normals_move,
    require,
    warn_dropped,
)

EXTRAS_KEY = "meshlab_motion"
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_FLOAT, _UINT = 5126, 5125


def _lib(what: str):
    return require("pygltflib", "gltf", what)


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------
class _Buffers:
    """The bytes of every buffer of a loaded glTF (GLB chunk, data URIs or files beside it)."""

    def __init__(self, gltf, path: Path):
        self.gltf, self.path, self.cache = gltf, path, {}

    def __getitem__(self, i: int) -> bytes:
        if i not in self.cache:
            buf = self.gltf.buffers[i]
            uri = buf.uri
            if uri is None:
                data = self.gltf.binary_blob()
            elif uri.startswith("data:"):
                data = base64.b64decode(uri.split(",", 1)[1])
            else:
                try:
                    data = (self.path.parent / uri).read_bytes()
                except OSError as exc:
                    raise SequenceError(
                        f"{self.path.name}: buffer {i} ({uri}): {exc.strerror or exc}"
                    ) from None
            if data is None or len(data) < (buf.byteLength or 0):
                raise SequenceError(f"{self.path.name}: buffer {i} is shorter than its byteLength")
            self.cache[i] = data
        return self.cache[i]


def _index(i) -> int:
    """A glTF index: a non-negative integer (a negative one would count from the end of a list)."""
    if isinstance(i, bool) or not isinstance(i, int) or i < 0:
        raise IndexError(i)
    return i


def _view(gltf, bufs: _Buffers, index, where: str) -> tuple[bytes, int, int]:
    """``(buffer bytes, start, length)`` of buffer view ``index``, checked to lie inside its buffer."""
    try:
        view = gltf.bufferViews[_index(index)]
        data = bufs[_index(view.buffer)]
        start, length = int(view.byteOffset or 0), int(view.byteLength)
    except (IndexError, TypeError, ValueError):
        raise SequenceError(f"{where}: buffer view {index} is missing or malformed") from None
    if start < 0 or length < 0 or start + length > len(data):
        raise SequenceError(
            f"{where}: buffer view {index} (bytes {start}..{start + length}) runs past the end of its "
            f"buffer ({len(data)} bytes)"
        )
    return data, start, length


def _accessor(gltf, bufs: _Buffers, index: int, expect: str | None = None) -> np.ndarray:
    """Accessor ``index`` as a ``(count, ncomp)`` array (floats for normalized integers), sparse applied;
    checked inside its buffer view (and that inside its buffer), ``count >= 1`` as glTF requires, and of
    type ``expect`` (``"VEC3"``, ``"SCALAR"``) when given."""
    where = f"{bufs.path.name}: accessor {index}"
    try:
        acc = gltf.accessors[_index(index)]
        dtype = np.dtype(_DTYPES[acc.componentType]).newbyteorder("<")
        ncomp = _NCOMP[acc.type]
        count = int(acc.count)
        offset = int(acc.byteOffset or 0)
    except (IndexError, KeyError, TypeError, ValueError):
        raise SequenceError(f"{where}: missing or of an unknown type") from None
    if expect is not None and acc.type != expect:
        raise SequenceError(f"{where}: of type {acc.type}, expected {expect}")
    if count < 1:
        raise SequenceError(f"{where}: count {count} (glTF requires at least 1)")
    if offset < 0:
        raise SequenceError(f"{where}: negative byte offset {offset}")
    if acc.bufferView is None:
        out = np.zeros((count, ncomp), dtype=dtype)
    else:
        data, vstart, vlength = _view(gltf, bufs, acc.bufferView, where)
        start = vstart + offset
        item = dtype.itemsize * ncomp
        stride = int(gltf.bufferViews[acc.bufferView].byteStride or item)
        end = start + stride * (count - 1) + item
        if stride < item or end > vstart + vlength:
            raise SequenceError(f"{where}: runs past the end of its buffer view")
        raw = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
        if stride == item:
            out = raw.view(dtype).reshape(count, ncomp).copy()
        else:
            rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
            out = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)
    if acc.sparse is not None and acc.sparse.count:
        sp = acc.sparse
        n = int(sp.count)
        try:
            idt = np.dtype(_DTYPES[sp.indices.componentType]).newbyteorder("<")
        except (KeyError, TypeError):
            raise SequenceError(f"{where}: sparse indices of an unknown type") from None
        parts = []
        for part, dt, size in ((sp.indices, idt, n), (sp.values, dtype, n * ncomp)):
            data, vstart, vlength = _view(gltf, bufs, part.bufferView, where)
            start = vstart + int(part.byteOffset or 0)
            if n < 0 or start < vstart or start + dt.itemsize * size > vstart + vlength:
                raise SequenceError(f"{where}: sparse part runs past the end of its buffer view")
            parts.append(np.frombuffer(data, dtype=dt, count=size, offset=start))
        idx = parts[0].astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= count):
            raise SequenceError(f"{where}: sparse index {int(idx.max())} outside its {count} elements")
        out = out.copy()
        out[idx] = parts[1].reshape(n, ncomp)
    if np.issubdtype(out.dtype, np.integer) and acc.normalized:
        info = np.iinfo(out.dtype)
        return np.maximum(out.astype(np.float64) / info.max, -1.0)
    return out.astype(np.float64) if out.dtype.kind == "f" else out.astype(np.int64)


def _pick_mesh(gltf, path: Path, prim) -> int:
    meshes = gltf.meshes or []
    if not meshes:
        raise SequenceError(f"{path.name}: no mesh in the file")
    names = [m.name or f"#{i}" for i, m in enumerate(meshes)]
    if prim is not None:
        key = str(prim).lstrip("/")
        if key in names:
            return names.index(key)
        if key.lstrip("#").isdigit() and int(key.lstrip("#")) < len(meshes):
            return int(key.lstrip("#"))
        raise SequenceError(f"{path.name}: no mesh named {prim} (meshes: {', '.join(names)})")
    if len(meshes) > 1:
        raise SequenceError(
            f"{path.name}: {len(meshes)} meshes ({', '.join(names[:8])}); pick one with --prim NAME (prim=)"
        )
    return 0


def _weights_track(gltf, bufs, mesh_index: int, n_targets: int, path: Path):
    """``(times (K,), weights (K, T))`` of the animation driving the mesh's node weights, or ``None``."""
    nodes = [i for i, n in enumerate(gltf.nodes or []) if n.mesh == mesh_index]
    for anim in gltf.animations or []:
        for ch in anim.channels:
            if ch.target.path == "weights" and ch.target.node in nodes:
                s = anim.samplers[ch.sampler]
                times = _accessor(gltf, bufs, s.input).ravel().astype(np.float64)
                w = _accessor(gltf, bufs, s.output).ravel().astype(np.float64)
                per = 3 if s.interpolation == "CUBICSPLINE" else 1
                if w.size != times.size * n_targets * per:
                    raise SequenceError(
                        f"{path.name}: weights animation has {w.size} values for {times.size} keys and "
                        f"{n_targets} morph targets"
                    )
                w = w.reshape(times.size, per, n_targets)[:, per // 2]
                return times, w, anim.name
    return None


def _shared_across_copies(frames: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(values (V', D), index (N,))``: one entry for glTF vertices that coincide in every frame and
    carry equal values.

    glTF splits a vertex wherever its UV, normal or material differs (Blender's glb: 353 vertices for
    209), and the loader's cleaning merges the copies again; their attributes must then be shared too,
    or a smooth normal at a UV seam is recomputed from the faces on one side of the seam only (a
    shading crease along every seam once the mesh moves).
    """
    n = frames.shape[1]
    key = np.concatenate([frames.transpose(1, 0, 2).reshape(n, -1), values], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(order.size, dtype=np.int64)
    rank[order] = np.arange(order.size)
    return values[first[order]], rank[inverse.ravel()]


def _unapplied_motion(gltf, mesh_index: int) -> list[str]:
    """What moves the mesh that this reader does not apply: its skin, node (TRS) animations."""
    nodes = [n for n in gltf.nodes or [] if n.mesh == mesh_index]
    out = []
    skins = {n.skin for n in nodes if n.skin is not None}
    if skins:
        joints = sum(len(gltf.skins[s].joints or []) for s in skins if s < len(gltf.skins or []))
        out.append(f"skinning ({joints} joints)")
    moving = [
        a for a in gltf.animations or []
        if any(ch.target.path in ("translation", "rotation", "scale") for ch in a.channels)
    ]
    if moving:
        names = ", ".join(repr(a.name or f"#{i}") for i, a in enumerate(moving[:3]))
        out.append(f"node animation ({names})")
    return out


def read_sequence(path: Path, *, frames=None, prim=None, **options):
    """Read a glTF morph-target animation into a ``load.RawSequence`` (see the module docstring)."""
    from .load import RawSequence

    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to glTF")
    pygltflib = _lib(f"reading {path.suffix}")
    try:
        gltf = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises json/struct/key errors on broken files
        raise SequenceError(f"{path.name}: cannot read as glTF: {' '.join(str(exc).split())[:160]}") from None
    if gltf is None:
        raise SequenceError(f"{path.name}: cannot read as glTF")
    bufs = _Buffers(gltf, path)
    mi = _pick_mesh(gltf, path, prim)
    mesh = gltf.meshes[mi]
    prims = [p for p in mesh.primitives if (p.mode if p.mode is not None else 4) == 4]
    if not prims:
        raise SequenceError(f"{path.name}: mesh {mesh.name or mi} has no triangle primitive")
    if len(prims) < len(mesh.primitives):
        raise SequenceError(
            f"{path.name}: mesh {mesh.name or mi} has points/lines primitives (not triangles)"
        )
    n_targets = len(prims[0].targets or [])
    if any(len(p.targets or []) != n_targets for p in prims):
        raise SequenceError(
            f"{path.name}: primitives of mesh {mesh.name or mi} have different morph target counts"
        )
    # one vertex set per distinct POSITION accessor, concatenated
    pos_ids = list(dict.fromkeys(p.attributes.POSITION for p in prims))
    if None in pos_ids:
        raise SequenceError(f"{path.name}: a primitive has no POSITION")
    base_parts, offsets, off = [], {}, 0
    for a in pos_ids:
        v = _accessor(gltf, bufs, a, "VEC3")
        offsets[a] = off
        off += v.shape[0]
        base_parts.append(v)
    base = np.concatenate(base_parts)
    targets = np.zeros((n_targets, base.shape[0], 3))
    first_prim = {p.attributes.POSITION: p for p in reversed(prims)}
    for a, p in first_prim.items():
        for j, t in enumerate(p.targets or []):
            tp = t.POSITION if not isinstance(t, dict) else t.get("POSITION")
            if tp is not None:
                d = _accessor(gltf, bufs, tp, "VEC3")
                n_base = base_parts[pos_ids.index(a)].shape[0]
                if d.shape[0] != n_base:
                    raise SequenceError(
                        f"{path.name}: morph target {j} (accessor {tp}) has {d.shape[0]} positions for "
                        f"{n_base} vertices"
                    )
                targets[j, offsets[a] : offsets[a] + n_base] = d
    tri_parts, tri_prim = [], []
    for k, p in enumerate(prims):
        n = _accessor(gltf, bufs, p.attributes.POSITION).shape[0] if p.indices is None else None
        idx = np.arange(n) if p.indices is None else _accessor(gltf, bufs, p.indices, "SCALAR").ravel()
        if idx.size % 3:
            raise SequenceError(f"{path.name}: primitive {k} has {idx.size} indices, not a multiple of 3")
        idx = idx.astype(np.int64) + offsets[p.attributes.POSITION]
        if idx.size and idx.max() >= base.shape[0]:
            raise SequenceError(
                f"{path.name}: primitive {k} indexes vertex {int(idx.max()) + 1} of {base.shape[0]}"
            )
        tri_parts.append(idx.reshape(-1, 3))
        tri_prim.append(np.full(idx.size // 3, k))
    tris = np.concatenate(tri_parts)
    tri_prim = np.concatenate(tri_prim)
    track = _weights_track(gltf, bufs, mi, n_targets, path)
    notices = []
    unapplied = _unapplied_motion(gltf, mi)
    if unapplied:
        warn_dropped(
            f"{path.name}: {' and '.join(unapplied)} not applied: mesh {mesh.name or mi} is read in its "
            "own space and bind pose, morph targets only; export the deformation as shape keys / morph "
            "targets, USD, Alembic or a point cache to read it"
        )
    if track is not None:
        times, weights, anim_name = track
        order = np.argsort(times, kind="stable")
        times, weights = times[order], weights[order]
    else:
        weights = np.vstack([np.zeros((1, n_targets)), np.eye(n_targets)])
        times, anim_name = None, None
        if n_targets:
            notices.append(f"{path.name}: no weights animation; frames are the base and each morph target")
    chosen = chosen_samples(path, weights.shape[0], frames)
    out = base[None] + np.einsum("kt,tnd->knd", weights[chosen], targets)

    ours = (mesh.extras or {}).get(EXTRAS_KEY) if isinstance(mesh.extras, dict) else None

    def vertex_attribute(name: str, width: int):
        """Attribute ``name`` over the concatenated vertex sets (``None`` unless every set has it)."""
        parts = []
        for a in pos_ids:
            ids = {getattr(p.attributes, name) for p in prims if p.attributes.POSITION == a}
            if len(ids) != 1 or None in ids:
                return None
            v = _accessor(gltf, bufs, ids.pop())
            if v.shape[0] != base_parts[pos_ids.index(a)].shape[0]:
                return None
            parts.append(v[:, :width])
        return np.concatenate(parts)

    uv = vertex_attribute("TEXCOORD_0", 2)
    if uv is not None:
        uv = uv * [1.0, -1.0] + [0.0, 1.0]
    nrm = vertex_attribute("NORMAL", 3)
    col = vertex_attribute("COLOR_0", 4)
    if uv is None and any(p.attributes.TEXCOORD_0 is not None for p in prims):
        notices.append(f"{path.name}: TEXCOORD_0 not on every vertex set: UVs not carried")
    mat_names = [
        (gltf.materials[p.material].name or f"material_{p.material}") if p.material is not None else None
        for p in prims
    ]
    extras = {}
    if times is not None and times.size > 1 and (np.diff(times) > 0).all():
        extras["fps"] = float(np.round(1.0 / np.median(np.diff(times)), 3))  # float32 times
    gx = {
        "mesh": mesh.name or str(mi),
        "animation": anim_name,
        "times": None if times is None else times[chosen].tolist(),
    }
    stored_names = None
    if isinstance(ours, dict):
        surface, stored_names, extras = _our_surface(gltf, bufs, ours, tris, uv, nrm, col, path, extras)
        out = _to_input(out, ours, gltf, bufs)
    else:
        corners = tris.ravel()
        sizes = np.full(tris.shape[0], 3)
        stmts = []
        prev = object()
        for k in range(len(prims)):  # primitives are contiguous triangle runs: one usemtl each
            first = int(np.flatnonzero(tri_prim == k)[0]) if (tri_prim == k).any() else None
            if first is not None and mat_names[k] is not None and mat_names[k] != prev:
                stmts.append((first, "usemtl", mat_names[k]))
            prev = mat_names[k]
        uv_index = nrm_index = None
        if uv is not None:
            uv, per_vertex = _shared_across_copies(out, uv)
            uv_index = per_vertex[corners]
        if nrm is not None:
            nrm, per_vertex = _shared_across_copies(out, nrm)
            nrm_index = per_vertex[corners]
        surface = Surface(
            face_sizes=sizes,
            face_corners=corners,
            uv=uv,
            uv_index=uv_index,
            normals=nrm,
            normal_index=nrm_index,
            colors=None if col is None else np.clip(col[:, :4], 0, 1),
            statements=tuple(stmts),
            extras=extras,
        )
    extras = dict(surface.extras)
    extras["gltf"] = gx
    if times is not None and "start_frame" not in extras and "fps" in extras:
        extras["start_frame"] = float(np.round(times[chosen[0]] * extras["fps"], 6))
    surface = _with_extras(surface, extras)
    names = names_from_file(stored_names, path, chosen, weights.shape[0])
    return RawSequence(
        np.ascontiguousarray(out), surface, names, tuple(k + 1 for k in chosen), tuple(notices)
    )


def _with_extras(surface: Surface, extras: dict) -> Surface:
    import dataclasses

    return dataclasses.replace(surface, extras=extras)


def _to_input(out: np.ndarray, ours: dict, gltf, bufs) -> np.ndarray:
    """Frames on glTF vertices ``(F, G, 3)`` -> on the input's vertices ``(F, N0, 3)``."""
    vertex_of = _accessor(gltf, bufs, int(ours["vertex_of"])).ravel()
    n0 = int(ours["n_vertices"])
    res = np.zeros((out.shape[0], n0, 3))
    res[:, vertex_of] = out
    return res


def _our_surface(gltf, bufs, ours: dict, tris, uv, nrm, col, path: Path, extras: dict):
    """The input's surface from a file this module wrote (vertex map, polygon sizes, statements)."""
    try:
        vertex_of = _accessor(gltf, bufs, int(ours["vertex_of"])).ravel().astype(np.int64)
        n0 = int(ours["n_vertices"])
        sizes = np.repeat(
            np.array([s for s, _ in ours["face_sizes"]], dtype=np.int64),
            np.array([c for _, c in ours["face_sizes"]], dtype=np.int64),
        )
        if ours.get("triangle_order") is not None:
            order = _accessor(gltf, bufs, int(ours["triangle_order"])).ravel().astype(np.int64)
            restored = np.empty_like(tris)
            restored[order] = tris
            tris = restored
        corner_g = polygons_from_fan(tris, sizes)
    except (KeyError, TypeError, ValueError, SequenceError) as exc:
        raise SequenceError(f"{path.name}: broken meshlab_motion extras: {exc}") from None
    colors = None
    if col is not None:
        colors = np.zeros((n0, col.shape[1]))
        colors[vertex_of] = np.clip(col, 0, 1)
    ex = dict(ours.get("extras") or {})
    ex.update({k: v for k, v in extras.items() if k not in ex})
    mtllib = tuple(tuple(m) for m in ours.get("mtllib") or ())
    surface = Surface(
        face_sizes=sizes,
        face_corners=vertex_of[corner_g],
        uv=uv,
        uv_index=None if uv is None else corner_g,
        normals=nrm,
        normal_index=None if nrm is None else corner_g,
        colors=colors,
        statements=tuple((int(n), str(k), str(v)) for n, k, v in ours.get("statements") or ()),
        mtllib=mtllib,
        materials={k: v.encode("utf-8") for k, v in (ours.get("materials") or {}).items()},
        extras=ex,
    )
    return surface, ours.get("frame_names"), ex


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------
def _rle(values: np.ndarray) -> list:
    v = np.asarray(values)
    if v.size == 0:
        return []
    starts = np.flatnonzero(np.concatenate([[True], v[1:] != v[:-1]]))
    counts = np.diff(np.concatenate([starts, [v.size]]))
    return [[int(v[s]), int(c)] for s, c in zip(starts, counts, strict=True)]


def _kd(materials: dict, name: str):
    """The ``Kd r g b`` of material ``name`` in the ``.mtl`` texts, or ``None``."""
    for text in materials.values():
        block = re.split(rb"^\s*newmtl\s+", text, flags=re.M)
        for b in block[1:]:
            head, _, body = b.partition(b"\n")
            if head.strip().decode("utf-8", "replace") == name:
                m = re.search(rb"^\s*Kd\s+(\S+)\s+(\S+)\s+(\S+)", body, re.M)
                if m:
                    try:
                        return [min(max(float(x), 0.0), 1.0) for x in m.groups()]
                    except ValueError:
                        return None
    return None


class _Blob:
    """Accumulates buffer views and accessors into one binary buffer (4-byte aligned)."""

    def __init__(self, lib):
        self.lib, self.parts, self.size = lib, [], 0
        self.views, self.accessors = [], []

    def add(self, array: np.ndarray, gltf_type: str, component: int, *, target=None, minmax=False) -> int:
        a = np.ascontiguousarray(array)
        data = a.astype("<f4" if component == _FLOAT else "<u4").tobytes()
        pad = (-self.size) % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        self.views.append(
            self.lib.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data), target=target)
        )
        self.parts.append(data)
        self.size += len(data)
        flat = a.reshape(a.shape[0], -1)
        acc = self.lib.Accessor(
            bufferView=len(self.views) - 1,
            componentType=component,
            count=int(a.shape[0]),
            type=gltf_type,
            max=flat.max(axis=0).astype(float).tolist() if minmax else None,
            min=flat.min(axis=0).astype(float).tolist() if minmax else None,
        )
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def gltf_for_sequence(frames, surface: Surface, names, *, moved: bool = True):
    """The ``pygltflib.GLTF2`` document of an animation (what :func:`write_sequence` saves).

    Parameters
    ----------
    frames : (F, N0, 3) float array
        Positions of the input vertices in every frame.
    surface : Surface
    names : sequence of F str
    moved : bool
        Recompute the normals (when the surface has some) from ``frames``; so are they when the
        input's normals moved with the mesh (``extras["normals_vary"]``).

    Returns
    -------
    (GLTF2, blob bytes, notes list of str)
    """
    lib = _lib("writing glTF")
    f = np.asarray(frames, dtype=np.float64)
    n_frames, n0 = f.shape[:2]
    C = surface.face_corners.size
    cols = [surface.face_corners]
    if surface.uv is not None:
        cols.append(surface.uv_index)
    if surface.normals is not None:
        cols.append(surface.normal_index)
    key = np.stack(cols, axis=1)
    uniq, corner_g = np.unique(key, axis=0, return_inverse=True)
    corner_g = corner_g.reshape(C)
    unused = np.setdiff1d(np.arange(n0), uniq[:, 0])  # vertices no face uses: kept, referenced by none
    if unused.size:
        pad = np.full((unused.size, uniq.shape[1]), -1, dtype=np.int64)
        pad[:, 0] = unused
        uniq = np.concatenate([uniq, pad])
    vertex_of = uniq[:, 0]
    tri, poly = fan_triangulate(surface.face_sizes, corner_g)
    values, per_poly = surface.face_runs("usemtl")
    tri_mat = per_poly[poly]
    groups = list(dict.fromkeys(tri_mat.tolist()))
    order = np.concatenate([np.flatnonzero(tri_mat == g) for g in groups])
    blob = _Blob(lib)
    P = f[:, vertex_of].astype(np.float32)
    attrs = {"POSITION": blob.add(P[0], "VEC3", _FLOAT, target=34962, minmax=True)}
    if surface.uv is not None:
        uv = surface.uv[np.maximum(uniq[:, 1], 0)]
        uv = np.where(uniq[:, 1:2] >= 0, uv, 0.0) * [1.0, -1.0] + [0.0, 1.0]
        attrs["TEXCOORD_0"] = blob.add(uv.astype(np.float32), "VEC2", _FLOAT, target=34962)
    normals = None
    if surface.normals is not None:
        ncol = 2 if surface.uv is not None else 1
        nidx = uniq[:, ncol]
        recompute = normals_move(surface, moved)
        per_frame = [
            recompute_normals(f[k], surface) if recompute else surface.normals for k in range(n_frames)
        ]
        normals = np.stack(
            [np.where(nidx[:, None] >= 0, nk[np.maximum(nidx, 0)], [0.0, 0.0, 1.0]) for nk in per_frame]
        )
        normals = normals.astype(np.float32)
        attrs["NORMAL"] = blob.add(normals[0], "VEC3", _FLOAT, target=34962)
    if surface.colors is not None:
        c = surface.colors[vertex_of].astype(np.float32)
        attrs["COLOR_0"] = blob.add(c, "VEC3" if c.shape[1] == 3 else "VEC4", _FLOAT, target=34962)
    targets = []
    for k in range(1, n_frames):
        t = {"POSITION": blob.add(P[k] - P[0], "VEC3", _FLOAT, target=34962, minmax=True)}
        if normals is not None:
            t["NORMAL"] = blob.add(normals[k] - normals[0], "VEC3", _FLOAT, target=34962)
        targets.append(lib.Attributes(**t))
    materials, primitives = [], []
    for g in groups:
        idx = tri[tri_mat == g].ravel().astype(np.uint32)
        ia = blob.add(idx, "SCALAR", _UINT, target=34963)
        mat = None
        if g >= 0:
            kd = _kd(surface.materials, values[g])
            pbr = lib.PbrMetallicRoughness(baseColorFactor=[*kd, 1.0], metallicFactor=0.0) if kd else None
            materials.append(lib.Material(name=values[g], pbrMetallicRoughness=pbr, doubleSided=True))
            mat = len(materials) - 1
        primitives.append(
            lib.Primitive(
                attributes=lib.Attributes(**attrs), indices=ia, material=mat, targets=list(targets), mode=4
            )
        )
    extras = surface.extras or {}
    fps, start = fps_and_start(extras, 1.0)
    ours = {
        "n_vertices": int(n0),
        "vertex_of": blob.add(vertex_of.astype(np.uint32), "SCALAR", _UINT),
        "face_sizes": _rle(surface.face_sizes),
        "triangle_order": None
        if np.array_equal(order, np.arange(order.size))
        else blob.add(order.astype(np.uint32), "SCALAR", _UINT),
        "frame_names": [str(n) for n in names],
        "statements": [[int(n), k, v] for n, k, v in surface.statements],
        "mtllib": [list(m) for m in surface.mtllib] if len(surface.mtllib) == n_frames else [],
        "materials": {k: v.decode("utf-8", "replace") for k, v in surface.materials.items()},
        "extras": {k: v for k, v in extras.items() if k != "gltf"},
    }
    mesh_extras = {"targetNames": [str(n) for n in names[1:]], EXTRAS_KEY: ours}
    mesh_name = (extras.get("gltf") or {}).get("mesh") or "animation"
    mesh = lib.Mesh(
        name=str(mesh_name), primitives=primitives, weights=[0.0] * len(targets), extras=mesh_extras
    )
    node = lib.Node(name=str(mesh_name), mesh=0)
    animations = []
    if targets:
        times = ((start + np.arange(n_frames)) / fps).astype(np.float32)  # Blender: frame = t * fps
        w = np.zeros((n_frames, len(targets)), dtype=np.float32)
        w[np.arange(1, n_frames), np.arange(len(targets))] = 1.0
        ti = blob.add(times.reshape(-1, 1), "SCALAR", _FLOAT, minmax=True)
        wi = blob.add(w.reshape(-1, 1), "SCALAR", _FLOAT)
        animations.append(
            lib.Animation(
                name=(extras.get("gltf") or {}).get("animation") or "frames",
                samplers=[lib.AnimationSampler(input=ti, output=wi, interpolation="LINEAR")],
                channels=[
                    lib.AnimationChannel(sampler=0, target=lib.AnimationChannelTarget(node=0, path="weights"))
                ],
            )
        )
    data = blob.bytes()
    doc = lib.GLTF2(
        asset=lib.Asset(version="2.0", generator="meshlab-motion"),
        scene=0,
        scenes=[lib.Scene(nodes=[0])],
        nodes=[node],
        meshes=[mesh],
        materials=materials,
        animations=animations,
        accessors=blob.accessors,
        bufferViews=blob.views,
        buffers=[lib.Buffer(byteLength=len(data))],
    )
    notes = []
    if not surface.is_triangles:
        notes.append(
            f"{surface.n_polygons} polygons are stored as fan triangles (glTF has triangles only; "
            "this reader restores the polygons)"
        )
    if len(values) > 0:
        notes.append(
            f"materials {', '.join(values)} mapped to one primitive each (glTF materials carry "
            "the name and the .mtl's Kd only)"
        )
    return doc, data, notes


def write_sequence(
    output, frames, surface, names, *, moved=True, overwrite=False, inputs=None, precision=None
) -> list[Path]:
    """The glTF writer ``write.write_sequence`` dispatches to (``.glb`` binary, ``.gltf`` with the data
    embedded as a base64 URI). See the module docstring."""
    out = check_output_file(output, inputs=inputs, overwrite=overwrite)
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3 or f.shape[2] != 3 or f.shape[0] != len(names):
        raise ParameterError(f"frames must have shape (F, N, 3) with one name per frame, got {f.shape}")
    doc, data, notes = gltf_for_sequence(f, surface, names, moved=moved)
    if notes:
        warn_dropped(f"{out.name}: {'; '.join(notes)}")
    if out.suffix.lower() == ".glb":
        doc.set_binary_blob(data)
        payload = b"".join(doc.save_to_bytes())
    else:
        doc.buffers[0].uri = "data:application/octet-stream;base64," + base64.b64encode(data).decode("ascii")
        payload = (doc.to_json(separators=(",", ":")) + "\n").encode("utf-8")
    return [atomic_write_bytes(out, payload)]
