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
import dataclasses
import re
from pathlib import Path

import numpy as np

from ..errors import ParameterError, SequenceError
from ..extras import require
from ..sequence import Surface, fan_triangulate, frame_normals, polygons_from_fan
from .atomic import atomic_write_bytes
from .frame import Format, RawSequence
from .gltf_scene import frame_times, sample, skin_points, transform_normals, trs_matrices, world_matrices
from .materials import material, parse_mtl
from .onefile import (
    ObjectPart,
    check_output_file,
    chosen_samples,
    combine_parts,
    fps_and_start,
    linear_colors,
    names_from_file,
    normals_move,
    split_objects,
    warn_dropped,
)

EXTRAS_KEY = "meshlab_motion"
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_FLOAT, _UINT = 5126, 5125


def _lib(what: str):
    return require("pygltflib", what)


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
    if out.dtype.kind != "f":
        return out.astype(np.int64)
    with np.errstate(invalid="ignore"):  # NaN of a damaged file: refused below, without numpy's warning
        out = out.astype(np.float64)
    if not np.isfinite(out).all():
        raise SequenceError(f"{where}: non-finite values (a damaged file?)")
    return out


#: unit normals of a vertex's glTF copies are one normal when equal to this many decimals (0.0006 deg)
NORMAL_DECIMALS = 5


def _shared_across_copies(frames: np.ndarray, values: np.ndarray, decimals: int | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """``(values (V', D), index (N,))``: one entry for glTF vertices that coincide in every frame and
    carry equal values (equal once rounded to ``decimals``, if given: Blender's morph-target normals of
    one vertex's copies differ by float noise, 1.5e-6 degrees; the first copy's values are kept).

    glTF splits a vertex wherever its UV, normal or material differs (Blender's glb: 353 vertices for
    209), and the loader's cleaning merges the copies again; their attributes must then be shared too,
    or a smooth normal at a UV seam is recomputed from the faces on one side of the seam only (a
    shading crease along every seam once the mesh moves).
    """
    n = frames.shape[1]
    compared = values if decimals is None else np.round(values, decimals)
    key = np.concatenate([frames.transpose(1, 0, 2).reshape(n, -1), compared], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(order.size, dtype=np.int64)
    rank[order] = np.arange(order.size)
    return values[first[order]], rank[inverse.ravel()]


def _node_name(gltf, i: int) -> str:
    n = gltf.nodes[i]
    if n.name:
        return str(n.name)
    m = gltf.meshes[n.mesh] if n.mesh is not None and n.mesh < len(gltf.meshes or []) else None
    return str(m.name) if m is not None and m.name else f"node{i}"


def _scene_nodes(gltf, path: Path) -> tuple[np.ndarray, list[int]]:
    """``(parents (n_nodes,), nodes of the displayed scene in depth-first order)``."""
    nodes = gltf.nodes or []
    parents = np.full(len(nodes), -1, dtype=np.int64)
    for i, n in enumerate(nodes):
        for c in n.children or []:
            if not isinstance(c, int) or not 0 <= c < len(nodes):
                raise SequenceError(f"{path.name}: node {i} has a child {c} that is not a node")
            if parents[c] >= 0 or c == i:
                raise SequenceError(f"{path.name}: node {c} has two parents (the node tree is not a tree)")
            parents[c] = i
    scenes = gltf.scenes or []
    if scenes:
        s = gltf.scene if isinstance(gltf.scene, int) and 0 <= gltf.scene < len(scenes) else 0
        roots = list(scenes[s].nodes or [])
    else:
        roots = [i for i in range(len(nodes)) if parents[i] < 0]
    order, seen, stack = [], set(), list(reversed(roots))
    while stack:  # nodes, not vertices
        i = stack.pop()
        if not isinstance(i, int) or not 0 <= i < len(nodes):
            raise SequenceError(f"{path.name}: scene node {i} is not a node")
        if i in seen:
            raise SequenceError(f"{path.name}: node {i} appears twice in the scene (a cycle)")
        seen.add(i)
        order.append(i)
        stack.extend(reversed(nodes[i].children or []))
    return parents, order


def _instances(gltf, order, path: Path, prim) -> list[int]:
    """The nodes with a mesh that are read (``prim``: a node name, a mesh name or ``#mesh index``)."""
    nodes = gltf.nodes or []
    inst = [i for i in order if nodes[i].mesh is not None]
    for i in inst:
        if not 0 <= nodes[i].mesh < len(gltf.meshes or []):
            raise SequenceError(f"{path.name}: node {i} refers to mesh {nodes[i].mesh}, which does not exist")
    if not inst:
        if gltf.meshes:  # meshes no node shows (a library file): read them as they are
            return [-1 - m for m in range(len(gltf.meshes))][: 1 if prim is None else None]
        raise SequenceError(f"{path.name}: no mesh in the file")
    if prim is None:
        return inst
    key = str(prim).lstrip("/")
    picked = [i for i in inst if _node_name(gltf, i) == key]
    if not picked:
        picked = [i for i in inst if (gltf.meshes[nodes[i].mesh].name or "") == key]
    if not picked and key.lstrip("#").isdigit():
        m = int(key.lstrip("#"))
        picked = [i for i in inst if nodes[i].mesh == m]
    if not picked:
        shown = ", ".join(dict.fromkeys(_node_name(gltf, i) for i in inst))
        raise SequenceError(f"{path.name}: no node or mesh named {prim} (objects: {shown})")
    return picked


_TRS = {"translation": 3, "rotation": 4, "scale": 3}


def _tracks(gltf, bufs, path: Path):
    """``({(node, path): (times, values, interpolation)}, animation names, notes)`` of every channel."""
    tracks, names, notes = {}, [], []
    for ai, anim in enumerate(gltf.animations or []):
        aname = anim.name or f"animation{ai}"
        for ch in anim.channels or []:
            tgt = ch.target
            if tgt is None or tgt.node is None or tgt.path not in (*_TRS, "weights"):
                notes.append(f"channel of {aname!r} targeting {getattr(tgt, 'path', None)!r}")
                continue
            key = (int(tgt.node), tgt.path)
            if key in tracks:
                notes.append(f"{aname!r} animates {tgt.path} of node {tgt.node} again (the first is used)")
                continue
            try:
                s = anim.samplers[ch.sampler]
            except (IndexError, TypeError):
                raise SequenceError(f"{path.name}: animation {aname!r} names sampler {ch.sampler}") from None
            times = _accessor(gltf, bufs, s.input).ravel().astype(np.float64)
            values = _accessor(gltf, bufs, s.output).astype(np.float64)
            tracks[key] = (times, values, s.interpolation or "LINEAR", aname)
            if aname not in names:
                names.append(aname)
    return tracks, names, notes


def _local_matrices(gltf, tracks, t: np.ndarray, path: Path) -> np.ndarray:
    """Every node's local matrix at times ``t``: ``(n_nodes, K, 4, 4)``."""
    nodes = gltf.nodes or []
    K = t.size
    out = np.empty((len(nodes), K, 4, 4))
    for i, n in enumerate(nodes):  # nodes, not vertices
        if n.matrix is not None and not any((i, p) in tracks for p in _TRS):
            m = np.asarray(n.matrix, dtype=np.float64)
            if m.size != 16:
                raise SequenceError(f"{path.name}: node {i} has a matrix of {m.size} values")
            out[i] = m.reshape(4, 4).T  # column-major
            continue
        trs = {
            "translation": np.asarray(n.translation if n.translation is not None else [0, 0, 0], float),
            "rotation": np.asarray(n.rotation if n.rotation is not None else [0, 0, 0, 1], float),
            "scale": np.asarray(n.scale if n.scale is not None else [1, 1, 1], float),
        }
        vals = {}
        for p, width in _TRS.items():
            if (i, p) in tracks:
                times, values, interp, aname = tracks[(i, p)]
                try:
                    vals[p] = sample(times, values.reshape(-1, width), interp, t, rotation=p == "rotation")
                except (SequenceError, ValueError) as exc:
                    raise SequenceError(f"{path.name}: animation {aname!r}, node {i} {p}: {exc}") from None
            else:
                vals[p] = np.broadcast_to(trs[p], (K, width))
        out[i] = trs_matrices(vals["translation"], vals["rotation"], vals["scale"])
    return out


def _mesh_data(gltf, bufs, mi: int, path: Path) -> dict:
    """One mesh's triangle primitives on one vertex set: positions, morph targets, triangles,
    attributes, skin influences, and what is not kept (``lost``)."""
    mesh = gltf.meshes[mi]
    label = mesh.name or f"#{mi}"
    lost = []
    prims = []
    for p in mesh.primitives or []:
        mode = p.mode if p.mode is not None else 4
        if mode in (4, 5, 6):
            prims.append(p)
        else:
            lost.append(f"{'points' if mode == 0 else 'lines'} of mesh {label}")
    if not prims:
        raise SequenceError(f"{path.name}: mesh {label} has no triangle primitive")
    n_targets = len(prims[0].targets or [])
    if any(len(p.targets or []) != n_targets for p in prims):
        raise SequenceError(f"{path.name}: primitives of mesh {label} have different morph target counts")
    pos_ids = list(dict.fromkeys(p.attributes.POSITION for p in prims))
    if None in pos_ids:
        raise SequenceError(f"{path.name}: a primitive of mesh {label} has no POSITION")
    base_parts, offsets, off = [], {}, 0
    for a in pos_ids:
        v = _accessor(gltf, bufs, a, "VEC3")
        offsets[a] = off
        off += v.shape[0]
        base_parts.append(v)
    base = np.concatenate(base_parts)
    first_prim = {p.attributes.POSITION: p for p in reversed(prims)}

    def target(name: str):
        out = None
        for a, p in first_prim.items():
            for j, t in enumerate(p.targets or []):
                tp = t.get(name) if isinstance(t, dict) else getattr(t, name, None)
                if tp is not None:
                    if out is None:
                        out = np.zeros((n_targets, base.shape[0], 3))
                    d = _accessor(gltf, bufs, tp, "VEC3")
                    n_base = base_parts[pos_ids.index(a)].shape[0]
                    if d.shape[0] != n_base:
                        raise SequenceError(
                            f"{path.name}: morph target {j} {name} (accessor {tp}) has {d.shape[0]} values "
                            f"for {n_base} vertices"
                        )
                    out[j, offsets[a] : offsets[a] + n_base] = d
        return out

    targets = target("POSITION")
    if targets is None:
        targets = np.zeros((n_targets, base.shape[0], 3))
    tri_parts, tri_prim = [], []
    for k, p in enumerate(prims):
        n = _accessor(gltf, bufs, p.attributes.POSITION).shape[0]
        if p.indices is None:
            idx = np.arange(n)
        else:
            idx = _accessor(gltf, bufs, p.indices, "SCALAR").ravel().astype(np.int64)
        mode = p.mode if p.mode is not None else 4
        if mode == 5 and idx.size >= 3:  # strip: (i, i+1, i+2), every other one turned round
            i = np.arange(idx.size - 2)
            t = np.stack([idx[i], idx[i + 1 + (i % 2)], idx[i + 2 - (i % 2)]], axis=1)
        elif mode == 6 and idx.size >= 3:  # fan
            i = np.arange(1, idx.size - 1)
            t = np.stack([np.full(i.size, idx[0]), idx[i], idx[i + 1]], axis=1)
        elif mode == 4:
            if idx.size % 3:
                raise SequenceError(f"{path.name}: primitive {k} of mesh {label} has {idx.size} indices, "
                                    "not a multiple of 3")
            t = idx.reshape(-1, 3)
        else:
            t = np.zeros((0, 3), dtype=np.int64)
        t = t + offsets[p.attributes.POSITION]
        if t.size and (t.min() < 0 or t.max() >= base.shape[0]):
            raise SequenceError(
                f"{path.name}: primitive {k} of mesh {label} indexes vertex {int(t.max()) + 1} "
                f"of {base.shape[0]}"
            )
        tri_parts.append(t)
        tri_prim.append(np.full(t.shape[0], k))

    def vertex_attribute(name: str, width: int | None = None):
        parts = []
        for a in pos_ids:
            ids = {getattr(p.attributes, name, None) for p in prims if p.attributes.POSITION == a}
            if len(ids) != 1 or None in ids:
                return None
            v = _accessor(gltf, bufs, ids.pop())
            if v.shape[0] != base_parts[pos_ids.index(a)].shape[0]:
                return None
            parts.append(v if width is None else v[:, :width])
        return np.concatenate(parts)

    data = {"label": label, "base": base, "targets": targets, "normal_targets": target("NORMAL"),
            "tris": np.concatenate(tri_parts), "tri_prim": np.concatenate(tri_prim), "prims": prims,
            "lost": lost, "n_targets": n_targets}
    uv = vertex_attribute("TEXCOORD_0", 2)
    data["uv"] = None if uv is None else uv * [1.0, -1.0] + [0.0, 1.0]
    if uv is None and any(p.attributes.TEXCOORD_0 is not None for p in prims):
        lost.append(f"TEXCOORD_0 of mesh {label} (not on every vertex set)")
    data["normal"] = vertex_attribute("NORMAL", 3)
    colors, kept = [], None
    for name in ("COLOR_0", "COLOR_1", "COLOR_2", "COLOR_3"):
        c = vertex_attribute(name)
        if c is None:
            continue
        c = c if c.shape[1] == 4 else np.concatenate([c[:, :3], np.ones((c.shape[0], 1))], axis=1)
        if np.all(c == 1.0):  # constant white: what a missing colour means anyway
            continue
        if kept is None:
            kept = c
        else:
            colors.append(name)
    data["color"] = kept
    if colors:
        lost.append(f"{', '.join(colors)} of mesh {label} (one colour set is kept)")
    j, w = [], []
    for k in range(8):
        jk, wk = vertex_attribute(f"JOINTS_{k}"), vertex_attribute(f"WEIGHTS_{k}")
        if jk is None or wk is None:
            break
        j.append(jk.astype(np.int64))
        w.append(wk.astype(np.float64))
    data["joints"] = np.concatenate(j, axis=1) if j else None
    data["weights"] = np.concatenate(w, axis=1) if w else None
    extra = sorted({a for p in prims for a, v in vars(p.attributes).items() if v is not None and (
        a.startswith("_") or a.startswith("TEXCOORD_") and a != "TEXCOORD_0" or a == "TANGENT")})
    if extra:
        lost.append(f"{', '.join(extra)} of mesh {label}")
    return data


def _materials_of(gltf, lost: list) -> list[dict | None]:
    """Per glTF material, its description (``materials.material``); texture references kept by URI, or
    by image name for images embedded in the file (whose pixels are named in ``lost``)."""
    out, embedded, other_tex = [], [], set()
    for i, m in enumerate(gltf.materials or []):
        pbr = m.pbrMetallicRoughness
        bc = (pbr.baseColorFactor if pbr is not None and pbr.baseColorFactor is not None else [1, 1, 1, 1])
        tex = None
        if pbr is not None and pbr.baseColorTexture is not None:
            tex = _texture_ref(gltf, pbr.baseColorTexture.index, embedded)
        for what, info in (("normal", m.normalTexture), ("occlusion", m.occlusionTexture),
                           ("emissive", m.emissiveTexture),
                           ("metallic-roughness", pbr.metallicRoughnessTexture if pbr is not None else None)):
            if info is not None:
                other_tex.add(what)
        out.append(material(
            m.name or f"material{i}", bc,
            metallic=pbr.metallicFactor if pbr is not None and pbr.metallicFactor is not None else 1.0,
            roughness=pbr.roughnessFactor if pbr is not None and pbr.roughnessFactor is not None else 1.0,
            emissive=m.emissiveFactor or [0, 0, 0], base_color_texture=tex,
        ))
    if embedded:
        lost.append(f"the pixels of embedded texture images ({', '.join(dict.fromkeys(embedded))}: "
                    "referenced by name)")
    if other_tex:
        lost.append(f"{', '.join(sorted(other_tex))} textures")
    return out


def _texture_ref(gltf, index, embedded: list) -> str | None:
    try:
        src = gltf.textures[index].source
        img = gltf.images[src]
    except (IndexError, TypeError, AttributeError):
        return None
    uri = img.uri
    if uri and not uri.startswith("data:"):
        from urllib.parse import unquote

        return unquote(uri)
    ext = {"image/png": ".png", "image/jpeg": ".jpg", "image/webp": ".webp"}.get(img.mimeType or "", "")
    name = (img.name or f"image{src}") + ext
    embedded.append(name)
    return name


def _check_glb_header(path: Path) -> None:
    """A binary glTF's 12-byte header: magic ``glTF`` and version 2 (pygltflib only warns about another
    version, in a line that names no file, and reads on)."""
    try:
        with open(path, "rb") as f:
            head = f.read(12)
    except OSError as exc:
        raise SequenceError(f"{path.name}: cannot read file: {exc.strerror or exc}") from None
    lead = f"{path.name}: cannot read as glTF"
    if head[:4] != b"glTF":
        if path.suffix.lower() == ".glb":
            raise SequenceError(f"{lead}: not a binary glTF file (no 'glTF' magic)")
        return  # a .gltf is JSON
    if len(head) < 12:
        raise SequenceError(f"{lead}: {len(head)} bytes, shorter than a GLB header")
    version = int.from_bytes(head[4:8], "little")
    if version != 2:
        raise SequenceError(f"{lead}: binary glTF version {version}, only 2 is read")


def read_sequence(path: Path, *, frames=None, prim=None, **options):
    """Read a glTF scene into a ``frame.RawSequence`` (see the module docstring)."""

    if options:
        raise ParameterError(f"{path.name}: option(s) {', '.join(options)} do not apply to glTF")
    pygltflib = _lib(f"reading {path.suffix}")
    _check_glb_header(path)
    try:
        gltf = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises json/struct/key errors on broken files
        raise SequenceError(f"{path.name}: cannot read as glTF: {' '.join(str(exc).split())[:160]}") from None
    if gltf is None:
        raise SequenceError(f"{path.name}: cannot read as glTF")
    bufs = _Buffers(gltf, path)
    parents, order = _scene_nodes(gltf, path)
    inst = _instances(gltf, order, path, prim)
    nodes = gltf.nodes or []
    tracks, anim_names, notes = _tracks(gltf, bufs, path)
    mesh_of = {i: (nodes[i].mesh if i >= 0 else -1 - i) for i in inst}
    cache = {m: _mesh_data(gltf, bufs, m, path) for m in dict.fromkeys(mesh_of.values())}
    # the nodes whose motion reaches the meshes read: their ancestors, and their skins' joints' ones
    relevant = set()

    def up(i):
        while i >= 0 and i not in relevant:
            relevant.add(i)
            i = int(parents[i])

    skins = {}
    for i in inst:
        if i < 0:
            continue
        up(i)
        s = nodes[i].skin
        if s is not None:
            if not 0 <= s < len(gltf.skins or []):
                raise SequenceError(f"{path.name}: node {i} refers to skin {s}, which does not exist")
            for j in gltf.skins[s].joints or []:
                if not 0 <= j < len(nodes):
                    raise SequenceError(f"{path.name}: skin {s} names joint {j}, which is not a node")
                up(j)
            skins[i] = s
    used = {k: v for k, v in tracks.items() if (k[1] != "weights" and k[0] in relevant) or
            (k[1] == "weights" and k[0] in inst)}
    times, fps = frame_times([v[0] for v in used.values()])
    morph_frames = False
    if times.size == 0:
        n_t = sum(cache[mesh_of[i]]["n_targets"] for i in inst)
        morph_frames = len(inst) == 1 and n_t > 0 and not tracks  # a morph library: base and targets
        times = np.arange(1 + n_t, dtype=np.float64) if morph_frames else np.zeros(1)
    elif fps is None and times.size > 1:
        fps = float(np.round(1.0 / np.median(np.diff(times)), 3))
    chosen = chosen_samples(path, times.size, frames)
    t = times[chosen]
    world = world_matrices(parents, _local_matrices(gltf, used, t, path)) if nodes else None
    lost = [x for m in cache.values() for x in m["lost"]]
    mats = _materials_of(gltf, lost)
    evaluated, skin_notes, n_morph = [], [], 0
    for i in inst:
        d = cache[mesh_of[i]]
        nt = d["n_targets"]
        if morph_frames:
            W = np.vstack([np.zeros((1, nt)), np.eye(nt)])[chosen]
        elif i >= 0 and (i, "weights") in used:
            tm, vals, interp, aname = used[(i, "weights")]
            try:
                W = sample(tm, vals.reshape(-1, max(nt, 1)), interp, t)[:, :nt]
            except (SequenceError, ValueError) as exc:
                raise SequenceError(f"{path.name}: weights animation {aname!r}: {exc}") from None
        else:
            static = ((getattr(nodes[i], "weights", None) if i >= 0 else None)
                      or gltf.meshes[mesh_of[i]].weights or [0.0] * nt)
            W = np.broadcast_to(np.asarray(static, dtype=np.float64)[:nt], (t.size, nt))
        n_morph += nt
        P = d["base"][None] + np.einsum("kt,tnd->knd", W, d["targets"])
        N = None
        if d["normal"] is not None:
            N = d["normal"][None] + (0.0 if d["normal_targets"] is None
                                     else np.einsum("kt,tnd->knd", W, d["normal_targets"]))
        if i in skins:
            sk = gltf.skins[skins[i]]
            joints = list(sk.joints or [])
            if d["joints"] is None:
                raise SequenceError(f"{path.name}: node {_node_name(gltf, i)} has a skin but its mesh has no "
                                    "JOINTS_0/WEIGHTS_0")
            if sk.inverseBindMatrices is not None:
                ibm = _accessor(gltf, bufs, sk.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
                if ibm.shape[0] != len(joints):
                    raise SequenceError(f"{path.name}: skin {skins[i]} has {ibm.shape[0]} inverse bind "
                                        f"matrices for {len(joints)} joints")
            else:
                ibm = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
            jm = np.einsum("jkab,jbc->kjac", world[joints], ibm)
            try:
                P, N = skin_points(P, d["joints"], d["weights"], jm, N)
            except SequenceError as exc:
                raise SequenceError(f"{path.name}: node {_node_name(gltf, i)}: {exc}") from None
            skin_notes.append(f"{sk.name or 'skin'} ({len(joints)} joints)")
        elif i >= 0:
            M = world[i]
            P = np.einsum("kij,knj->kni", M[:, :3, :3], P) + M[:, None, :3, 3]
            if N is not None:
                N = transform_normals(M[:, None, :3, :3], np.broadcast_to(N, P.shape))
        evaluated.append((i, d, P, None if N is None else np.broadcast_to(N, P.shape)))
    ours = [(d["label"], gltf.meshes[mesh_of[i]].extras) for i, d, _, _ in evaluated]
    ours = [x.get(EXTRAS_KEY) if isinstance(x, dict) else None for _, x in ours]
    extras = {}
    if fps is not None:
        extras["fps"] = float(fps)
        if not morph_frames:
            extras["start_frame"] = float(np.round(t[0] * fps, 6))
    gx = {"mesh": ", ".join(dict.fromkeys(d["label"] for _, d, _, _ in evaluated)),
          "animation": ", ".join(anim_names) or None, "times": None if morph_frames else t.tolist()}
    notices = []
    if all(o is not None for o in ours) and any("n_vertices" in o for o in ours):
        out, surface, stored_names = _our_sequence(gltf, bufs, evaluated, ours, path, extras)
    else:
        out, surface = _foreign_sequence(gltf, evaluated, mats, path, extras)
        stored_names = None
        if morph_frames:
            notices.append(f"{path.name}: no weights animation; frames are the base and each morph target")
        what = [f"{len(evaluated)} object{'s' if len(evaluated) != 1 else ''} "
                f"({', '.join(_node_name(gltf, i) if i >= 0 else d['label'] for i, d, _, _ in evaluated[:6])}"
                f"{', ...' if len(evaluated) > 6 else ''})"]
        if skin_notes:
            what.append("skin " + ", ".join(dict.fromkeys(skin_notes)))
        if n_morph:
            what.append(f"{n_morph} morph target{'s' if n_morph != 1 else ''}")
        moving = sorted({k[1] for k in used if k[1] != "weights"})
        if moving:
            what.append(f"node {'/'.join(moving)} animation ({', '.join(anim_names)})")
        rate = f" at {fps:g} fps" if fps else ""
        if tracks or skin_notes:
            notices.append(f"{path.name}: evaluated {'; '.join(what)} in world space: {t.size} frames{rate}")
    if notes:
        lost.append("; ".join(dict.fromkeys(notes)))
    if lost:
        warn_dropped(f"{path.name}: not kept: {'; '.join(dict.fromkeys(lost))}")
    ex = dict(surface.extras)
    ex["gltf"] = gx
    surface = dataclasses.replace(surface, extras=ex)
    names = names_from_file(stored_names, path, chosen, times.size)
    numbers = tuple(k + 1 for k in chosen)
    return RawSequence(np.ascontiguousarray(out), surface, names, numbers, tuple(notices), source=path.name)


def _foreign_sequence(gltf, evaluated, mats, path: Path, extras: dict):
    """Frames and surface of another tool's glTF: one object per mesh node, its triangles on its own
    vertices (seam copies share their UV and normal where equal, so the loader's cleaning welds them),
    each primitive's material as a ``usemtl`` run."""
    parts, used_mats = [], {}
    for i, d, P, N in evaluated:
        tris = d["tris"]
        stmts, prev = [], object()
        for k, p in enumerate(d["prims"]):
            rows = np.flatnonzero(d["tri_prim"] == k)
            name = None
            if p.material is not None and 0 <= p.material < len(mats):
                name = mats[p.material]["name"]
                used_mats.setdefault(name, mats[p.material])
            if rows.size and name is not None and name != prev:
                stmts.append((int(rows[0]), "usemtl", name))
            if rows.size:
                prev = name
        corners = tris.ravel()
        uv = uv_index = nrm = nrm_index = nf = None
        if d["uv"] is not None:
            uv, per_vertex = _shared_across_copies(P, d["uv"])
            uv_index = per_vertex[corners]
        if N is not None:
            K = N.shape[0]
            key = np.ascontiguousarray(N.transpose(1, 0, 2)).reshape(N.shape[1], -1)
            vals, per_vertex = _shared_across_copies(P, key, NORMAL_DECIMALS)
            nrm = vals[:, :3]
            if d["normal_targets"] is not None and d["joints"] is None:  # morph normals: per frame
                nf = vals.reshape(-1, K, 3).transpose(1, 0, 2)
            nrm_index = per_vertex[corners]
        surface = Surface(
            face_sizes=np.full(tris.shape[0], 3), face_corners=corners, uv=uv, uv_index=uv_index,
            normals=nrm, normal_index=nrm_index,
            colors=None if d["color"] is None else np.clip(d["color"], 0.0, 1.0),
            statements=tuple(stmts), normal_frames=nf,
        )
        name = _node_name(gltf, i) if i >= 0 else d["label"]
        parts.append(ObjectPart(name, P, surface, {"mesh": d["label"]}))
    ex = {**extras, "color_space": "linear", "source": path.name}
    mtl = f"{path.stem}.mtl" if used_mats else None
    return combine_parts(parts, ex, materials=list(used_mats.values()), mtl_name=mtl,
                         n_frames=evaluated[0][2].shape[0])


def _our_sequence(gltf, bufs, evaluated, ours, path: Path, extras: dict):
    """A file this module wrote: the input's vertices, polygons, UVs and names back (see the writer)."""
    glob = next(o for o in ours if "n_vertices" in o)
    try:
        n0 = int(glob["n_vertices"])
        g0, sizes_all, corner_all, vof_all = 0, [], [], []
        for (_, d, _, _), o in zip(evaluated, ours, strict=True):
            vertex_of = _accessor(gltf, bufs, int(o["vertex_of"])).ravel().astype(np.int64)
            sizes = np.repeat(np.array([s for s, _ in o["face_sizes"]], dtype=np.int64),
                              np.array([c for _, c in o["face_sizes"]], dtype=np.int64))
            tris = d["tris"]
            if o.get("triangle_order") is not None:
                order = _accessor(gltf, bufs, int(o["triangle_order"])).ravel().astype(np.int64)
                restored = np.empty_like(tris)
                restored[order] = tris
                tris = restored
            corner_all.append(polygons_from_fan(tris, sizes) + g0)
            sizes_all.append(sizes)
            vof_all.append(vertex_of)
            g0 += d["base"].shape[0]
        corner_g = np.concatenate(corner_all)
        vertex_of = np.concatenate(vof_all)
        sizes = np.concatenate(sizes_all)
    except (KeyError, TypeError, ValueError, SequenceError) as exc:
        raise SequenceError(f"{path.name}: broken meshlab_motion extras: {exc}") from None
    if vertex_of.size and (vertex_of.min() < 0 or vertex_of.max() >= n0):
        raise SequenceError(f"{path.name}: broken meshlab_motion extras: vertex map out of range")
    P = np.concatenate([e[2] for e in evaluated], axis=1)
    out = np.zeros((P.shape[0], n0, 3))
    out[:, vertex_of] = P

    def cat(key):
        vals = [e[1][key] for e in evaluated]
        return None if any(v is None for v in vals) else np.concatenate(vals)

    uv, nrm, col = cat("uv"), cat("normal"), cat("color")
    nrm_index = None
    if nrm is not None:  # copies of one input vertex with one normal share it (the input's layout)
        nrm, per_vertex = _shared_across_copies(P, nrm)
        nrm_index = per_vertex[corner_g]
    colors = None
    if col is not None:
        colors = np.zeros((n0, col.shape[1]))
        colors[vertex_of] = np.clip(col, 0, 1)
        width = int(glob.get("color_channels") or colors.shape[1])
        colors = colors[:, :width]
    ex = dict(glob.get("extras") or {})
    ex.update({k: v for k, v in extras.items() if k not in ex})
    surface = Surface(
        face_sizes=sizes,
        face_corners=vertex_of[corner_g],
        uv=uv,
        uv_index=None if uv is None else corner_g,
        normals=nrm,
        normal_index=nrm_index,
        colors=colors,
        statements=tuple((int(n), str(k), str(v)) for n, k, v in glob.get("statements") or ()),
        mtllib=tuple(tuple(m) for m in glob.get("mtllib") or ()),
        materials={k: v.encode("utf-8") for k, v in (glob.get("materials") or {}).items()},
        extras=ex,
    )
    return out, surface, glob.get("frame_names")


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


def _gltf_materials(lib, surface: Surface, names):
    """glTF materials (and their textures and images) for the ``usemtl`` names, from the ``.mtl``
    texts: base colour and alpha (``Kd``, ``d``), metallic and roughness (``Pm``, ``Pr``/``Ns``),
    emission (``Ke``), the base colour texture (``map_Kd``) referred to by its URI."""
    from urllib.parse import quote

    known = parse_mtl(surface.materials.values())
    materials, textures, images = [], [], []
    for name in names:
        m = known.get(name)
        if m is None:
            materials.append(lib.Material(name=name, doubleSided=True))
            continue
        tex = None
        if m["base_color_texture"]:
            images.append(lib.Image(uri=quote(m["base_color_texture"].replace("\\", "/"))))
            textures.append(lib.Texture(source=len(images) - 1))
            tex = lib.TextureInfo(index=len(textures) - 1)
        pbr = lib.PbrMetallicRoughness(
            baseColorFactor=[float(x) for x in m["base_color"]], metallicFactor=float(m["metallic"]),
            roughnessFactor=float(m["roughness"]), baseColorTexture=tex,
        )
        materials.append(lib.Material(
            name=name, pbrMetallicRoughness=pbr, doubleSided=True,
            emissiveFactor=[float(x) for x in m["emissive"]] if any(m["emissive"]) else None,
            alphaMode="BLEND" if m["base_color"][3] < 1 else None,
        ))
    return materials, textures, images


def gltf_for_sequence(frames, surface: Surface, names, *, moved: bool = True):
    """The ``pygltflib.GLTF2`` document of an animation (what :func:`write_sequence` saves).

    One node and one mesh per object (``o`` statements, ``onefile.split_objects``): the node is named
    after the object, the mesh after its mesh data when the input named one; every mesh's morph
    targets are its frames and one ``weights`` animation plays them all.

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
    extras = surface.extras or {}
    values, _ = surface.face_runs("usemtl")
    materials, textures, images = _gltf_materials(lib, surface, values)
    recompute = normals_move(surface, moved)
    per_frame = None
    if surface.normals is not None:
        per_frame = [frame_normals(surface, f[k], k, moved, recompute) for k in range(n_frames)]
    colors = linear_colors(surface)
    blob = _Blob(lib)
    meshes, nodes, notes = [], [], []
    fps, start = fps_and_start(extras, 1.0)
    times = ((start + np.arange(n_frames)) / fps).astype(np.float32)  # Blender: frame = t * fps
    for obj in split_objects(surface, n0):
        s = obj.surface
        C = s.face_corners.size
        cols = [obj.vertices[s.face_corners]]
        if s.uv is not None:
            cols.append(surface.uv_index[_corner_range(surface, obj.polygons)])
        if s.normals is not None:
            cols.append(surface.normal_index[_corner_range(surface, obj.polygons)])
        key = np.stack(cols, axis=1)
        uniq, corner_g = np.unique(key, axis=0, return_inverse=True)
        corner_g = corner_g.reshape(C)
        unused = np.setdiff1d(obj.vertices, uniq[:, 0])  # vertices no face uses: kept, referenced by none
        if unused.size:
            pad = np.full((unused.size, uniq.shape[1]), -1, dtype=np.int64)
            pad[:, 0] = unused
            uniq = np.concatenate([uniq, pad])
        vertex_of = uniq[:, 0]
        tri, poly = fan_triangulate(s.face_sizes, corner_g)
        vals_o, per_poly = s.face_runs("usemtl")
        tri_mat = per_poly[poly]
        groups = list(dict.fromkeys(tri_mat.tolist()))
        order = np.concatenate([np.flatnonzero(tri_mat == g) for g in groups])
        P = f[:, vertex_of].astype(np.float32)
        attrs = {"POSITION": blob.add(P[0], "VEC3", _FLOAT, target=34962, minmax=True)}
        col = 1
        if s.uv is not None:
            uvi = uniq[:, col]
            col += 1
            uv = surface.uv[np.maximum(uvi, 0)]
            uv = np.where(uvi[:, None] >= 0, uv, 0.0) * [1.0, -1.0] + [0.0, 1.0]
            attrs["TEXCOORD_0"] = blob.add(uv.astype(np.float32), "VEC2", _FLOAT, target=34962)
        normals = None
        if s.normals is not None:
            nidx = uniq[:, col]
            normals = np.stack(
                [np.where(nidx[:, None] >= 0, nk[np.maximum(nidx, 0)], [0.0, 0.0, 1.0]) for nk in per_frame]
            ).astype(np.float32)
            attrs["NORMAL"] = blob.add(normals[0], "VEC3", _FLOAT, target=34962)
        if colors is not None:
            c = colors[vertex_of].astype(np.float32)
            attrs["COLOR_0"] = blob.add(c, "VEC3" if c.shape[1] == 3 else "VEC4", _FLOAT, target=34962)
        targets = []
        for k in range(1, n_frames):
            t = {"POSITION": blob.add(P[k] - P[0], "VEC3", _FLOAT, target=34962, minmax=True)}
            if normals is not None:
                t["NORMAL"] = blob.add(normals[k] - normals[0], "VEC3", _FLOAT, target=34962)
            targets.append(lib.Attributes(**t))
        primitives = []
        for g in groups:
            idx = tri[tri_mat == g].ravel().astype(np.uint32)
            ia = blob.add(idx, "SCALAR", _UINT, target=34963)
            mat = values.index(vals_o[g]) if g >= 0 else None
            primitives.append(
                lib.Primitive(attributes=lib.Attributes(**attrs), indices=ia, material=mat,
                              targets=list(targets), mode=4)
            )
        ours = {
            "object": obj.name,
            "vertex_of": blob.add(vertex_of.astype(np.uint32), "SCALAR", _UINT),
            "face_sizes": _rle(s.face_sizes),
            "triangle_order": None
            if np.array_equal(order, np.arange(order.size))
            else blob.add(order.astype(np.uint32), "SCALAR", _UINT),
        }
        if not meshes:  # what the whole sequence shares: with the first mesh
            ours.update({
                "n_vertices": int(n0),
                "frame_names": [str(n) for n in names],
                "statements": [[int(n), k, v] for n, k, v in surface.statements],
                "mtllib": [list(m) for m in surface.mtllib] if len(surface.mtllib) == n_frames else [],
                "materials": {k: v.decode("utf-8", "replace") for k, v in surface.materials.items()},
                "extras": {k: v for k, v in extras.items() if k != "gltf"},
                "color_channels": None if colors is None else int(colors.shape[1]),
            })
        mesh_name = obj.info.get("mesh") or (extras.get("gltf") or {}).get("mesh") or obj.name
        if len(meshes) and mesh_name == meshes[0].name:
            mesh_name = obj.name
        meshes.append(lib.Mesh(
            name=str(mesh_name), primitives=primitives, weights=[0.0] * len(targets),
            extras={"targetNames": [str(n) for n in names[1:]], EXTRAS_KEY: ours},
        ))
        nodes.append(lib.Node(name=str(obj.name), mesh=len(meshes) - 1))
    animations = []
    if n_frames > 1:
        w = np.zeros((n_frames, n_frames - 1), dtype=np.float32)
        w[np.arange(1, n_frames), np.arange(n_frames - 1)] = 1.0
        ti = blob.add(times.reshape(-1, 1), "SCALAR", _FLOAT, minmax=True)
        wi = blob.add(w.reshape(-1, 1), "SCALAR", _FLOAT)
        animations.append(
            lib.Animation(
                name=(extras.get("gltf") or {}).get("animation") or "frames",
                samplers=[lib.AnimationSampler(input=ti, output=wi, interpolation="LINEAR")],
                channels=[
                    lib.AnimationChannel(sampler=0, target=lib.AnimationChannelTarget(node=k, path="weights"))
                    for k in range(len(nodes))
                ],
            )
        )
    data = blob.bytes()
    doc = lib.GLTF2(
        asset=lib.Asset(version="2.0", generator="meshlab-motion"),
        scene=0,
        scenes=[lib.Scene(nodes=list(range(len(nodes))))],
        nodes=nodes,
        meshes=meshes,
        materials=materials,
        textures=textures,
        images=images,
        samplers=[],
        animations=animations,
        accessors=blob.accessors,
        bufferViews=blob.views,
        buffers=[lib.Buffer(byteLength=len(data))],
    )
    if not surface.is_triangles:
        notes.append(
            f"{surface.n_polygons} polygons are stored as fan triangles (glTF has triangles only; "
            "this reader restores the polygons)"
        )
    return doc, data, notes


def _corner_range(surface: Surface, polygons: range) -> slice:
    start = np.concatenate([[0], np.cumsum(surface.face_sizes)])
    return slice(int(start[polygons.start]), int(start[polygons.stop]))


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


FORMAT = Format("gltf", "glTF morph targets", (".glb", ".gltf"), frames=False, read=read_sequence,
                write=write_sequence, needs="pygltflib")
