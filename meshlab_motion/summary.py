"""What ``validate`` reports: mesh topology and a JSON-ready summary of a loaded sequence (counts, bbox,
cleaning, polygons by size, attributes, loader notices, ignored statements, gaps in frame numbering)."""

from __future__ import annotations

import re

import numpy as np

from .sequence import Animation, Surface, restore_input_order

_LAST_NUMBER = re.compile(r"^(.*?)(\d+)(\D*)$")


def mesh_topology(faces, n_vertices: int | None = None) -> dict:
    """Topology of a triangle list ``faces (M, 3) int`` (vectorized; connectivity only).

    Returns ``{"connected_components", "boundary_edges", "non_manifold_edges",
    "non_manifold_vertices", "euler_characteristic", "closed", "two_manifold"}``: an edge is a
    boundary edge with one face and non-manifold with more than two; a vertex is non-manifold when its
    faces form more than one edge-connected fan (a pinch point). Components are those of the vertex
    graph (what a graph Laplacian sees; a pinch point joins two parts), over referenced vertices.
    Boundary and non-manifold counts agree with pymeshlab's ``get_topological_measures`` (tested;
    pymeshlab counts face-connected components instead), which we do not call here because its
    non-manifold edge count varies between calls on non-manifold meshes (pymeshlab 2025.7).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    m = f.shape[0]
    n = int(f.max()) + 1 if n_vertices is None else int(n_vertices)
    # the 3 edges of every face, as (lo, hi), with their face and the corners at both ends
    ea, eb = f[:, [0, 1, 2]].ravel(), f[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
    corner_a = (np.arange(m)[:, None] * 3 + np.array([0, 1, 2])).ravel()
    corner_b = (np.arange(m)[:, None] * 3 + np.array([1, 2, 0])).ravel()
    edge_key = lo * n + hi
    order = np.argsort(edge_key, kind="stable")
    key_sorted = edge_key[order]
    counts = np.unique(key_sorted, return_counts=True)[1]
    # vertex graph -> components (referenced vertices only)
    used = np.unique(f)
    g = coo_matrix((np.ones(lo.size), (lo, hi)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    n_components = int(np.unique(labels[used]).size)
    # corner graph: link the two corners at each end of consecutive faces around every edge
    same = key_sorted[1:] == key_sorted[:-1]
    i1, i2 = order[:-1][same], order[1:][same]
    # for an edge (a, b) shared by faces, the corner of vertex lo in each face, and of vertex hi
    lo_corner = np.where(ea == lo, corner_a, corner_b)
    hi_corner = np.where(ea == lo, corner_b, corner_a)
    rows = np.concatenate([lo_corner[i1], hi_corner[i1]])
    cols = np.concatenate([lo_corner[i2], hi_corner[i2]])
    cg = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * m, 3 * m))
    _, fan = connected_components(cg, directed=False)
    vert_of_corner = f.ravel()
    pairs = np.unique(np.stack([vert_of_corner, fan], axis=1), axis=0)
    fans_per_vertex = np.bincount(pairs[:, 0], minlength=n)
    n_edges = int(counts.size)
    boundary = int((counts == 1).sum())
    nonman_e = int((counts > 2).sum())
    nonman_v = int((fans_per_vertex > 1).sum())
    return {
        "connected_components": n_components,
        "boundary_edges": boundary,
        "non_manifold_edges": nonman_e,
        "non_manifold_vertices": nonman_v,
        "euler_characteristic": int(used.size - n_edges + m),
        "closed": boundary == 0,
        "two_manifold": nonman_e == 0 and nonman_v == 0,
    }


def sequence_summary(anim: Animation, source=None, *, topology: bool = True) -> dict:
    """A JSON-ready summary of a loaded (cleaned) ``Animation``: counts, bbox, cleaning, frame order.

    With ``topology`` it also holds ``mesh_topology`` of the cleaned faces (the connectivity every
    frame shares).
    """
    c = anim.cleaning
    raw = restore_input_order(anim.frames, c)
    lo, hi = raw.reshape(-1, 3).min(axis=0), raw.reshape(-1, 3).max(axis=0)
    # merged groups as 1-based input indices
    kept = c.to_clean >= 0
    order = np.argsort(c.to_clean, kind="stable")
    order = order[kept[order]]
    tc = c.to_clean[order]
    starts = np.flatnonzero(np.r_[True, tc[1:] != tc[:-1]])
    groups = [g for g in np.split(order, starts[1:]) if g.size > 1] if order.size else []
    groups_1b = [[int(i) + 1 for i in g] for g in groups]
    # vertices that coincide in frame 1 but not in every frame: kept apart on purpose
    p0 = raw[0] + 0.0
    _, inv, cnt = np.unique(p0, axis=0, return_inverse=True, return_counts=True)
    touching = int((cnt[inv.ravel()] > 1).sum()) - sum(len(g) for g in groups)
    summary = {
        "source": [str(s) for s in source]
        if isinstance(source, (list, tuple))
        else (str(source) if source is not None else None),
        "frames": anim.n_frames,
        "vertices": int(c.n_original),
        "faces": int(c.original_faces.shape[0]),
        "polygon_count": anim.polygons.n_polygons,
        "bbox": {"min": lo.tolist(), "max": hi.tolist(), "diagonal": float(np.linalg.norm(hi - lo))},
        "cleaning": {
            **{k: int(v) for k, v in c.counts.items()},
            "merged_groups": groups_1b[:20],
            "n_merged_groups": len(groups_1b),
            "coincide_in_frame1_only": touching,
            "vertices_after": anim.n_vertices,
            "faces_after": anim.n_faces,
        },
        "frame_order": list(anim.names),
        "frame_number_gaps": frame_number_gaps(anim.names),
        "polygons": surface_summary(anim.polygons),
        "notices": list(anim.notices),
        "statements": {
            k: dict(v)
            for k, v in (anim.polygons.extras.get("load", {}) or {}).items()
            if k in ("unknown_statements", "dropped_statements")
        },
    }
    if topology:
        summary["topology"] = mesh_topology(anim.faces, anim.n_vertices)
    return summary


def frame_number_gaps(names) -> list[list[int]]:
    """Where the numbers in frame names jump: ``[[4, 6]]`` for ``0001 .. 0010`` without ``0005``.

    The number is the last run of digits in a name's stem, and every name must have one with the same text
    around it (``anim_0001.obj``, ``anim_0002.obj``, ...); numbers must increase. The regular step is the
    smallest difference between neighbours (so every second frame, ``0, 2, 4, ...``, has no gaps). Returns
    ``[]`` when the names carry no such numbering.
    """
    parts = [_LAST_NUMBER.match(str(n).rsplit(".", 1)[0]) for n in names]
    if len(parts) < 2 or not all(parts):
        return []
    if len({(m.group(1), m.group(3)) for m in parts}) != 1:
        return []
    nums = np.array([int(m.group(2)) for m in parts], dtype=np.int64)
    step = np.diff(nums)
    if (step <= 0).any():
        return []
    jumps = np.flatnonzero(step > step.min())
    return [[int(nums[i]), int(nums[i + 1])] for i in jumps]


def _uv_islands(surface: Surface) -> int:
    """Connected groups of texture coordinates joined by polygon edges (corners without one excluded)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    idx = surface.uv_index
    start = np.cumsum(surface.face_sizes) - surface.face_sizes
    nxt = np.arange(idx.size) + 1
    nxt[start + surface.face_sizes - 1] = start
    ok = (idx >= 0) & (idx[nxt] >= 0)
    t = surface.uv.shape[0]
    g = coo_matrix((np.ones(int(ok.sum())), (idx[ok], idx[nxt][ok])), shape=(t, t))
    _, labels = connected_components(g, directed=False)
    used = np.unique(idx[idx >= 0])
    return int(np.unique(labels[used]).size)


def surface_summary(surface: Surface) -> dict:
    """JSON-ready: polygons by size and what the input carries besides positions."""
    def names(kw):
        return list(dict.fromkeys(v for _, k, v in surface.statements if k == kw))

    libs = [name for frame in surface.mtllib for name in frame]
    uv = normals = None
    if surface.uv is not None:
        used = surface.uv_index >= 0
        uv = {
            "values": int(surface.uv.shape[0]),
            "corners_with": int(used.sum()),
            "islands": _uv_islands(surface),
        }
    if surface.normals is not None:
        normals = {
            "values": int(surface.normals.shape[0]),
            "corners_with": int((surface.normal_index >= 0).sum()),
            "vary_between_frames": bool(surface.extras.get("normals_vary", False)),
            # how they are rebuilt from moved positions (sequence.recompute_normals): count per rule
            "rules": _normal_rules(surface),
            "kept_per_frame": surface.normal_frames is not None,
        }
    return {
        "by_size": {str(k): v for k, v in surface.size_counts().items()},
        "uv": uv,
        "normals": normals,
        "colors": None if surface.colors is None else int(surface.colors.shape[1]),
        "materials": names("usemtl"),
        "objects": names("o"),
        "groups": names("g"),
        "smoothing": names("s"),
        "mtllib": {
            "names": list(dict.fromkeys(libs)),
            "frames_with": sum(1 for frame in surface.mtllib if frame),
            "read": sorted(n for n in dict.fromkeys(libs) if n in surface.materials),
        },
    }


def read_sequence_summary(source, *, frames=None, max_vertices=None, sort: bool = True) -> dict:
    """Load ``source`` and return its ``sequence_summary`` (the dict ``validate --json`` prints)."""
    from .exchange import load_sequence

    anim = load_sequence(source, frames=frames, max_vertices=max_vertices, clean=True, sort=sort)
    return sequence_summary(anim, source)




def _normal_rules(surface) -> dict[str, int]:
    """``{rule name: count}`` of ``surface.normal_rule`` (all ``"corner angle"`` when it is ``None``)."""
    from .sequence import RULE_ANGLE, RULE_NAMES

    rules = surface.normal_rule
    if rules is None:
        return {RULE_NAMES[RULE_ANGLE]: int(surface.normals.shape[0])}
    counts = np.bincount(rules, minlength=len(RULE_NAMES))
    return {RULE_NAMES[k]: int(c) for k, c in enumerate(counts) if c}
