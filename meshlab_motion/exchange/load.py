"""Loading a frame set: read every frame, check shared connectivity, cap, clean -> ``Animation``.

A mesh animation on disk is a folder (or glob, or list) of frame files that share one polygon list.
``load_sequence`` reads them in natural order, checks that every frame has the same connectivity as
the first one, cleans the mesh identically in every frame and returns an ``Animation``.

Reading
    OBJ frames are parsed with numpy (``exchange.obj``: polygons of any size, ``vt``/``vn`` with their
    per-corner indices, colours, ``o``/``g``/``s``/``usemtl``, ``mtllib`` and the ``.mtl`` files), PLY
    frames with ``plyfile`` (``exchange.ply``: polygons, colours, texture coordinates, normals) and OFF
    frames with numpy (``exchange.off``; pymeshlab only for OFF variants it does not read). Frame 1's
    polygons and attributes become the sequence's ``Surface``; later frames are checked against it, and
    parts byte-identical to frame 1's are not parsed again.
Connectivity checks (``_read_frames``)
    Every frame must have frame 1's vertex count and polygons. Two differences are repaired, each with
    one notice (``Animation.notices``), see docs/polygons.md:

    * **flipped diagonals**: triangulated frames whose triangles differ from frame 1's only in how
      polygons were split (the differing triangles form groups with the same vertices and the same
      oriented boundary in both frames, :func:`split_difference`): frame 1's split is used for every frame;
    * **renumbered vertices**: frames whose faces correspond one to one, corner by corner, to frame 1's
      but name other vertex numbers, through a consistent one-to-one map (:func:`renumbering`): their
      positions are re-indexed to frame 1's numbering.

    Anything else is a ``SequenceError`` naming the frame and the first differing face. Texture
    coordinates, statements and colours that differ from frame 1's are named in one notice (frame 1's
    are kept); normals move with the mesh, so differing ``vn`` values are expected: the layout kept is
    the finest one every frame agrees with, and writers recompute the values.
Cleaning (``clean.clean_sequence``)
    Vertices are merged only when their coordinates are *exactly* equal in *every* frame (``-0.0``
    equals ``0.0``), so two vertices that touch in some frames and separate in others stay apart and the
    connectivity stays shared. Then faces that became degenerate (a repeated vertex index) and duplicate
    faces (the same vertex set, whatever the orientation; the first one is kept) are removed, and
    finally vertices no face references. It runs on the fixed fan triangulation of the polygons
    (``sequence.fan_triangulate``); one map is applied to every frame; ``Cleaning`` records it.
Vertex cap (``max_vertices=K``)
    Keeps the first ``K`` vertices in file order and the polygons whose corners are all among them;
    cleaning then runs on that sub-mesh (vertices left without faces count as unreferenced). The cap is
    for quick trials only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..clean import clean_sequence, clean_store
from ..errors import DroppedDataWarning, LoadNotice, MeshlabMotionError, ParameterError, SequenceError
from ..parallel import Runner
from ..sequence import (
    Animation,
    FrameSource,
    Surface,
    coordinate_problem,
    fan_triangulate,
    with_custom_normals,
)
from ..validation import require_frames  # noqa: F401 (exchange.require_frames)
from . import formats
from .frame import Format, FrameMesh, RawSequence
from .frame import where as _where
from .onefile import mark_moving_normals
from .paths import resolve_frame_paths, select_frames
from .store import FrameStore


def read_frame_mesh(
    path, frame: int | None = None, ref: FrameMesh | None = None, *, normals: bool = False
) -> FrameMesh:
    """Read one frame file (OBJ, PLY or OFF) with its polygons and attributes (see ``frame.FrameMesh``).

    ``ref``, an earlier frame of the same format, lets the reader skip parts identical to it;
    ``normals``: parse an OBJ's ``vn`` values even when they differ from ``ref``'s.
    """
    path = Path(path)
    fmt = formats.frame_format(path.suffix)
    if fmt is None:
        raise SequenceError(f"{_where(path, frame)}: unsupported frame file type {path.suffix.lower()!r}")
    return fmt.read(path, frame, ref, normals)


def read_frame(path, frame: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read one frame file.

    Returns
    -------
    vertices : (N, 3) float64 array
    faces : (M, 3) int64 array, 0-based: the polygons' fan triangles (``sequence.fan_triangulate``)

    Raises ``SequenceError`` naming the file (and ``frame``, 1-based, when given).
    """
    m = read_frame_mesh(path, frame)
    return m.vertices, fan_triangulate(m.face_sizes, m.face_corners)[0]


def _face_text(sizes: np.ndarray, corners: np.ndarray, start: np.ndarray, i: int) -> str:
    c = corners[start[i] : start[i] + sizes[i]]
    return "(" + ", ".join(str(int(x) + 1) for x in c) + ")"


def _first_difference(sizes, corners, ref_corners, row: int | None = None) -> str:
    """``"face 7 is (4, 6, 2), expected (4, 2, 6)"`` for the first differing face (or face ``row``)."""
    start = np.cumsum(sizes) - sizes
    if row is None:
        c = int(np.flatnonzero(corners != ref_corners)[0])
        row = int(np.searchsorted(start, c, side="right") - 1)
    got = _face_text(sizes, corners, start, row)
    exp = _face_text(sizes, ref_corners, start, row)
    return f"face {row + 1} is {got}, expected {exp}"


def split_difference(tri, ref, n_vertices: int) -> tuple[np.ndarray, int | None]:
    """Do triangles ``tri (M, 3)`` differ from ``ref (M, 3)`` only in how polygons are split?

    The rows that differ are grouped, in each frame separately, into the connected sets of triangles
    joined across edges that the other frame's differing triangles do not have (the diagonals that
    changed). The split alone differs when the groups of the two frames pair up one to one with the same
    oriented boundary (the boundary chain: edges not cancelled by their reverse inside the group) and the
    same vertices, in the same rows (a re-split stays in place). A re-started (rotated) triangle is a
    group of one that pairs with itself; a reversed one does not (its boundary runs the other way), nor do
    triangles that trade places. Vectorized: ``np.unique``, ``searchsorted``
    and scipy's connected components over the differing rows only.

    Returns
    -------
    rows : (D,) int64 array
        The differing rows (empty: identical).
    bad : int or None
        ``None`` when the difference is only in the split; else the first row of a group that is not a
        re-split.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    tri = np.asarray(tri, dtype=np.int64)
    ref = np.asarray(ref, dtype=np.int64)
    rows = np.flatnonzero((tri != ref).any(axis=1))
    m = rows.size
    if m == 0:
        return rows, None
    n = np.int64(n_vertices)
    a, b = ref[rows], tri[rows]
    tri_of = np.repeat(np.arange(m), 3)

    def edges(t):
        u, v = t.ravel(), t[:, [1, 2, 0]].ravel()
        return u, v, np.minimum(u, v) * n + np.maximum(u, v)

    ua, va, ka = edges(a)
    ub, vb, kb = edges(b)

    def groups(k, other):
        changed = ~np.isin(k, other)
        kk, tt = k[changed], tri_of[changed]
        o = np.argsort(kk, kind="stable")
        kk, tt = kk[o], tt[o]
        same = kk[1:] == kk[:-1]
        g = coo_matrix((np.ones(int(same.sum())), (tt[:-1][same], tt[1:][same])), shape=(m, m))
        return connected_components(g, directed=False)[1]

    la, lb = groups(ka, kb), groups(kb, ka)

    def boundary(lab, u, v, k):
        # the boundary chain of every group: sum of +-1 per undirected edge, zeros dropped
        comp = lab[tri_of]
        sign = np.where(u < v, 1, -1)
        order = np.lexsort((k, comp))
        comp, k, sign = comp[order], k[order], sign[order]
        start = np.flatnonzero(np.r_[True, (comp[1:] != comp[:-1]) | (k[1:] != k[:-1])])
        coeff = np.add.reduceat(sign, start)
        keep = coeff != 0
        return comp[start][keep], k[start][keep], coeff[keep]

    ca, ea, sa = boundary(la, ua, va, ka)
    cb, eb, sb = boundary(lb, ub, vb, kb)
    na, nb = int(la.max()) + 1, int(lb.max()) + 1
    bad_a = np.zeros(na, dtype=bool)
    bad_b = np.zeros(nb, dtype=bool)
    big = np.abs(sa) >= 8
    bad_a[ca[big]] = True
    bad_b[cb[np.abs(sb) >= 8]] = True
    key_a = ea * 16 + np.clip(sa, -7, 7) + 8
    key_b = eb * 16 + np.clip(sb, -7, 7) + 8
    ob = np.argsort(key_b, kind="stable")
    kbs = key_b[ob]
    dup_b = np.zeros(kbs.size, dtype=bool)
    dup_b[1:] = kbs[1:] == kbs[:-1]
    dup_b[:-1] |= dup_b[1:]
    bad_b[cb[ob][dup_b]] = True  # ambiguous (non-manifold): not proven
    pos = np.clip(np.searchsorted(kbs, key_a), 0, max(kbs.size - 1, 0))
    found = kbs.size > 0
    found = (kbs[pos] == key_a) if found else np.zeros(key_a.size, dtype=bool)
    bad_a[ca[~found]] = True
    partner = np.where(found, cb[ob][pos] if kbs.size else -1, -1)
    # every group of a pairs with exactly one group of b, and the other way round
    pairs = np.unique(np.stack([ca[found], partner[found]], axis=1), axis=0)
    for col, bad, other_bad in ((0, bad_a, bad_b), (1, bad_b, bad_a)):
        ids, cnt = np.unique(pairs[:, col], return_counts=True)
        multi = ids[cnt > 1]
        bad[multi] = True
        other_bad[pairs[np.isin(pairs[:, col], multi), 1 - col]] = True
    mapped = np.full(na, -1, dtype=np.int64)
    mapped[pairs[:, 0]] = pairs[:, 1]
    hit_b = np.zeros(nb, dtype=bool)
    hit_b[pairs[:, 1]] = True
    bad_a[mapped < 0] = True  # no boundary, or not found
    bad_b[~hit_b] = True
    # same number of boundary entries in paired groups
    cnt_a = np.bincount(ca, minlength=na)
    cnt_b = np.bincount(cb, minlength=nb)
    ok_map = mapped >= 0
    bad_a[ok_map & (cnt_a != cnt_b[np.maximum(mapped, 0)])] = True
    # the same vertices
    corner_a = la[tri_of]
    use = mapped[corner_a] >= 0  # (unpaired groups are bad already)
    va_key = np.unique(mapped[corner_a[use]] * n + a.ravel()[use])
    vb_key = np.unique(lb[tri_of] * n + b.ravel())
    only_a = np.setdiff1d(va_key, vb_key, assume_unique=True)
    only_b = np.setdiff1d(vb_key, va_key, assume_unique=True)
    bad_b[(np.concatenate([only_a, only_b]) // n).astype(np.int64)] = True
    inv = np.full(nb, -1, dtype=np.int64)
    inv[mapped[ok_map]] = np.flatnonzero(ok_map)
    bad_a[inv[bad_b & (inv >= 0)]] = True
    # a re-split stays in place: the partner of every row's group is the group of the same row
    bad_a[la[mapped[la] != lb]] = True
    bad_rows = bad_a[la] | bad_b[lb]
    if bad_rows.any():
        return rows, int(rows[np.flatnonzero(bad_rows)[0]])
    return rows, None


def renumbering(corners, ref_corners, n_vertices: int) -> np.ndarray | None:
    """The vertex map of a frame whose corners correspond one to one to frame 1's, or ``None``.

    ``corners[c]`` (this frame's vertex at corner ``c``) must map to ``ref_corners[c]`` through one
    consistent bijection: no vertex of either frame may pair with two different vertices of the other.
    Vertices no corner uses (in both frames) are paired in file order.

    Returns ``perm (n_vertices,) int64`` with ``positions_in_frame1_numbering = positions[perm]``.
    """
    c = np.asarray(corners, dtype=np.int64)
    r = np.asarray(ref_corners, dtype=np.int64)
    n = int(n_vertices)
    perm = np.full(n, -1, dtype=np.int64)  # frame-1 vertex -> this frame's vertex
    perm[r] = c
    back = np.full(n, -1, dtype=np.int64)
    back[c] = r
    if not (np.array_equal(perm[r], c) and np.array_equal(back[c], r)):
        return None
    free_ref, free = np.flatnonzero(perm < 0), np.flatnonzero(back < 0)
    if free_ref.size != free.size:  # pragma: no cover - both equal n minus the corners' vertices
        return None
    perm[free_ref] = free
    return perm


class _Differences:
    """What later frames do differently from frame 1 (one notice per kind, naming the first frame)."""

    def __init__(self):
        self.frames: dict[str, list[str]] = {}

    def add(self, kind: str, where: str) -> None:
        self.frames.setdefault(kind, []).append(where)

    def count(self, kind: str) -> int:
        return len(self.frames.get(kind, ()))

    def first(self, kind: str) -> str:
        return self.frames[kind][0]

    def fact(self, kind: str) -> dict:
        return {"frames": self.count(kind), "first": self.first(kind)}


def _refine(label: np.ndarray, other: np.ndarray) -> np.ndarray:
    """The partition of corners by ``(label, other)`` pairs, as labels (corners with label -1 stay -1)."""
    ok = label >= 0
    out = np.full(label.shape, -1, dtype=np.int64)
    pair = np.stack([label[ok], other[ok]], axis=1)
    out[ok] = np.unique(pair, axis=0, return_inverse=True)[1].ravel()
    return out


def _ignore_corners(label: np.ndarray, other: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``other`` with the values at ``corners`` replaced so that refining ``label`` by it splits no group
    there: each takes the value of the first other corner of its group (or one shared value)."""
    out = other.copy()
    excl = np.zeros(other.size, dtype=bool)
    excl[corners] = True
    rep = np.full(int(label.max()) + 2, np.iinfo(np.int64).min, dtype=np.int64)
    free = np.flatnonzero(~excl & (label >= 0))
    labs, first = np.unique(label[free], return_index=True)
    rep[labs] = other[free[first]]
    out[excl] = rep[label[excl]]
    return out


def _normal_layout(normals, normal_index, label) -> tuple[np.ndarray, np.ndarray]:
    """Frame 1's normals split where later frames split them: corners sharing a label share a normal.

    Each frame-1 normal keeps its index for the group of its first corner; the other groups get new
    normals (frame 1's value) appended in order of their first corner.
    """
    ok = normal_index >= 0
    labs, first = np.unique(np.where(ok, label, np.iinfo(np.int64).max), return_index=True)
    if labs.size and labs[-1] == np.iinfo(np.int64).max:
        labs, first = labs[:-1], first[:-1]
    q = normal_index[first]  # frame-1 normal of every group
    order = np.lexsort((first, q))
    q_sorted = q[order]
    keeps = np.r_[True, q_sorted[1:] != q_sorted[:-1]]
    new_index = np.empty(labs.size, dtype=np.int64)
    new_index[order[keeps]] = q_sorted[keeps]
    extra = order[~keeps]
    extra = extra[np.argsort(first[extra], kind="stable")]
    new_index[extra] = normals.shape[0] + np.arange(extra.size)
    out = np.full(normal_index.shape, -1, dtype=np.int64)
    out[ok] = new_index[np.searchsorted(labs, label[ok])]
    values = np.concatenate([normals, normals[q[extra]]]) if extra.size else normals
    return values, out


class _FrameCheck:
    """How a later frame is read and checked against frame 1 (picklable: a worker reads its own frames).

    ``frame(k)`` parses frame file ``k`` (0-based, ``k >= 1``), checks its connectivity against frame 1
    (repairing flipped diagonals and renumbered vertices, one-line ``SequenceError`` otherwise) and
    returns ``(positions (N, 3) in frame 1's numbering, record)``: the record is what
    :class:`_FrameFacts` needs to say what the frame does differently (no positions in it)."""

    def __init__(self, paths: list, numbers: list, first: FrameMesh, custom_normals: bool):
        self.paths, self.numbers, self.first = list(paths), list(numbers), first
        self.custom_normals = custom_normals
        self.all_tri = bool((first.face_sizes == 3).all())

    def where(self, k: int) -> str:
        return _where(self.paths[k], self.numbers[k])

    def frame(self, k: int, custom_normals: bool | None = None):
        first, p = self.first, self.paths[k]
        n, sizes0, corners0 = first.n_vertices, first.face_sizes, first.face_corners
        cn = self.custom_normals if custom_normals is None else custom_normals
        where, w0 = self.where(k), self.where(0)
        same_format = p.suffix.lower() == self.paths[0].suffix.lower()
        m = read_frame_mesh(p, self.numbers[k], first if same_format else None, normals=cn)
        if m.n_vertices != n:
            raise SequenceError(f"{where}: connectivity differs from {w0}: {m.n_vertices} vertices vs {n}")
        positions, colors = m.vertices, m.colors
        split = None  # differing rows when only the split differs
        renumbered = False
        same_faces = "faces" in m.same or m.face_corners is corners0
        if not same_faces and not np.array_equal(m.face_corners, corners0):
            if m.face_sizes.size != sizes0.size:
                raise SequenceError(
                    f"{where}: connectivity differs from {w0}: {m.face_sizes.size} faces vs {sizes0.size}"
                )
            if not np.array_equal(m.face_sizes, sizes0):
                row = int(np.flatnonzero(m.face_sizes != sizes0)[0])
                raise SequenceError(
                    f"{where}: connectivity differs from {w0}: face {row + 1} has {int(m.face_sizes[row])} "
                    f"corners, expected {int(sizes0[row])}"
                )
            bad = None
            if self.all_tri:
                rows, bad = split_difference(m.face_corners.reshape(-1, 3), corners0.reshape(-1, 3), n)
                if bad is None:
                    split = rows
            if split is None:
                perm = renumbering(m.face_corners, corners0, n)
                if perm is None:
                    raise SequenceError(
                        f"{where}: connectivity differs from {w0}: "
                        f"{_first_difference(sizes0, m.face_corners, corners0, bad)}"
                    )
                positions = positions[perm]
                colors = None if colors is None else colors[perm]
                renumbered = True
        corner = None
        if cn and split is None and not renumbered and m.normals is not None and m.normal_index is not None:
            corner = _per_corner(m.normals, m.normal_index)
        nk = vary = None
        if first.normals is not None:
            vary = "normals" not in m.same and (
                m.normals is None or not _same_array(m.normals, first.normals)
            )
            if first.normal_index is not None and not same_faces and m.normal_index is not None:
                nk = m.normal_index
                if split is None and np.array_equal(nk, first.normal_index):
                    nk = None  # refines nothing
        rec = {
            "where": where, "split": split, "renumbered": renumbered, "corner_normals": corner,
            "uv": not ("uv" in m.same and same_faces) and not _same_corner_values(m, first, split),
            "statements": "statements" not in m.same and m.statements != first.statements,
            "colors": not _same_array(colors, first.colors), "vary": vary, "nk": nk,
            "normals_added": first.normals is None and m.normal_index is not None and bool(m.n_normals),
            "mtllib": m.mtllib, "materials": m.materials, "missing_mtl": m.missing_mtl,
            "dropped": m.dropped, "unknown": m.unknown, "notes": m.notes, "lost": m.lost,
        }
        return positions, rec

    def positions(self, k: int) -> np.ndarray:
        """Frame ``k``'s positions (checked as :meth:`frame` checks them, finite included)."""
        x = self.first.vertices if k == 0 else self.frame(k)[0]
        _check_finite(x[None], [self.paths[k].name], [self.numbers[k]])
        return x


class _FrameFacts:
    """What later frames do differently from frame 1, gathered from :meth:`_FrameCheck.frame`'s records
    in frame order (one process, or the records the workers return): the sequence's ``Surface`` and
    notices (:meth:`finish`)."""

    def __init__(self, first: FrameMesh, paths: list, numbers: list, custom: list | None):
        self.first, self.paths = first, paths
        w0 = _where(paths[0], numbers[0])
        self.diff = _Differences()
        self.split_rows: list = []
        self.label = first.normal_index.copy() if first.normal_index is not None else None
        self.vary = False
        self.mtllib = [first.mtllib]
        self.materials = dict(first.materials)
        self.missing = [(paths[0].name, first.missing_mtl)] if first.missing_mtl else []
        self.unknown, self.dropped = dict(first.unknown), dict(first.dropped)
        self.dropped_in = [w0] if first.dropped else []
        self.notes = {x: w0 for x in first.notes}
        self.lost = {x: w0 for x in first.lost}
        self.corner_normals = custom  # custom normals: every frame's values, for clean
        self.count = 1

    def add(self, k: int, rec: dict) -> None:
        first, where, split = self.first, rec["where"], rec["split"]
        self.count += 1
        if split is not None:
            self.split_rows.append(split)
            self.diff.add("split", where)
        if rec["renumbered"]:
            self.diff.add("renumbered", where)
        if self.corner_normals is not None:
            if rec["corner_normals"] is not None:
                self.corner_normals.append(rec["corner_normals"])
            else:  # renumbered or re-split frames: their corners are not frame 1's
                self.corner_normals = None
        for kind in ("uv", "statements", "colors"):
            if rec[kind]:
                self.diff.add(kind, where)
        if first.normals is not None:
            self.vary = self.vary or bool(rec["vary"])
            nk = rec["nk"]
            if nk is not None and self.label is not None:
                if split is not None:  # rows split differently say nothing about frame 1's corners
                    nk = _ignore_corners(self.label, nk, (split[:, None] * 3 + np.arange(3)).ravel())
                if not np.array_equal(nk, first.normal_index):
                    self.label = _refine(self.label, nk)
        elif rec["normals_added"]:
            self.diff.add("normals added", where)
        self.mtllib.append(rec["mtllib"])
        for name, payload in rec["materials"].items():
            self.materials.setdefault(name, payload)
        if rec["missing_mtl"]:
            self.missing.append((self.paths[k].name, rec["missing_mtl"]))
        if rec["dropped"]:
            self.dropped_in.append(where)
        for total, part in ((self.unknown, rec["unknown"]), (self.dropped, rec["dropped"])):
            for kw, c in part.items():
                total[kw] = total.get(kw, 0) + c
        for x in rec["notes"]:
            self.notes.setdefault(x, where)
        for x in rec["lost"]:
            self.lost.setdefault(x, where)

    def finish(self) -> tuple[Surface, tuple[str, ...]]:
        first, paths, diff = self.first, self.paths, self.diff
        label, missing, dropped, lost = self.label, self.missing, self.dropped, self.lost
        normals, normal_index = first.normals, first.normal_index
        if label is not None and normals is not None and not np.array_equal(label, first.normal_index):
            normals, normal_index = _normal_layout(first.normals, first.normal_index, label)
        normal_frames = None
        corner_normals = self.corner_normals
        if corner_normals is not None and normals is not None and len(corner_normals) == len(paths):
            ok = np.flatnonzero(normal_index >= 0)
            rep = np.zeros(normals.shape[0], dtype=np.int64)
            rep[normal_index[ok[::-1]]] = ok[::-1]  # the first corner of every normal
            normal_frames = np.stack([c[rep] for c in corner_normals]).astype(np.float64)
        extras = dict(first.extras)
        facts: dict = {}
        if self.vary:
            extras["normals_vary"] = True
        notices = []
        if self.split_rows:
            n_faces = int(np.unique(np.concatenate(self.split_rows)).size)
            notices.append(
                f"{n_faces} faces in {diff.count('split')} frames (first: {diff.first('split')}) differ from "
                "frame 1 only in how quads/polygons are split into triangles; frame 1's split is used for "
                "every frame"
            )
            facts["split_differs"] = {"faces": n_faces, **diff.fact("split")}
        if diff.count("renumbered"):
            notices.append(
                f"{diff.count('renumbered')} frames (first: {diff.first('renumbered')}) number their "
                "vertices differently from frame 1 but their faces correspond one to one; their positions "
                "were re-indexed to frame 1's numbering"
            )
            facts["renumbered"] = diff.fact("renumbered")
        for kind, what in (("uv", "texture coordinates"), ("statements", "o/g/s/usemtl statements"),
                           ("colors", "vertex colours"), ("normals added", "normals")):
            if diff.count(kind):
                notices.append(
                    f"{what} differ from frame 1 in {diff.count(kind)} frames (first: {diff.first(kind)}); "
                    "frame 1's are used for every frame"
                )
                facts.setdefault("attributes_differ", {})[kind] = diff.fact(kind)
        if missing:
            shown = ", ".join(f"{name} ({', '.join(libs)})" for name, libs in missing[:3])
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            notices.append(
                f"material libraries missing for {len(missing)} of {len(paths)} frames: {shown}{more}; "
                "their mtllib lines are kept, the files cannot be written back"
            )
            facts["missing_mtl"] = [[name, list(libs)] for name, libs in missing]
        for x, where in self.notes.items():
            notices.append(f"{x} (first: {where})")
        if self.unknown:
            facts["unknown_statements"] = dict(sorted(self.unknown.items()))
        if dropped:
            facts["dropped_statements"] = dict(sorted(dropped.items()))
            listed = ", ".join(f"'{kw}' ({c})" for kw, c in sorted(dropped.items()))
            warnings.warn(
                f"dropped: {listed} statements in {len(self.dropped_in)} frames "
                f"(first: {self.dropped_in[0]}): points, lines, curves and surfaces are not polygons",
                DroppedDataWarning, stacklevel=4,
            )
        if lost:
            listed = "; ".join(f"{x} (first: {where})" for x, where in lost.items())
            warnings.warn(f"not kept: {listed}", DroppedDataWarning, stacklevel=4)
            facts["not_kept"] = list(lost)
        if facts:
            extras["load"] = facts
        mtllib = self.mtllib
        surface = Surface(
            face_sizes=first.face_sizes, face_corners=first.face_corners, uv=first.uv,
            uv_index=first.uv_index,
            normals=normals, normal_index=normal_index, colors=first.colors, statements=first.statements,
            mtllib=tuple(mtllib) if any(mtllib) else (), materials=self.materials, extras=extras,
            normal_frames=normal_frames,
        )
        return surface, tuple(notices)


def _read_frames(
    paths: list[Path], numbers: list[int], progress=None, lazy: bool = False
) -> tuple[np.ndarray, Surface, tuple[str, ...]]:
    """Read every frame; check shared connectivity; return ``(frames (F, N, 3), surface, notices)``.

    ``progress(done, total)`` is called after each frame (for a progress bar). ``lazy``: the frames
    go to a ``store.FrameStore`` on disk as they are read (returned instead of the array), each
    checked to be finite."""
    first = read_frame_mesh(paths[0], numbers[0])
    if progress is not None:
        progress(1, len(paths))
    n = first.n_vertices
    if lazy:
        out = FrameStore(len(paths), n)

        def put(k, x):
            _check_finite(x[None], [paths[k].name], [numbers[k]])
            out.append(x)
    else:
        out = np.empty((len(paths), n, 3), dtype=np.float64)

        def put(k, x):
            out[k] = x

    put(0, first.vertices)
    custom = _custom_corner_normals(first, len(paths))
    check = _FrameCheck(paths, numbers, first, custom is not None)
    facts = _FrameFacts(first, paths, numbers, custom)
    for k in range(1, len(paths)):
        positions, rec = check.frame(k, custom_normals=facts.corner_normals is not None)
        put(k, positions)
        facts.add(k, rec)
        if progress is not None:
            progress(k + 1, len(paths))
    surface, notices = facts.finish()
    return out, surface, notices


#: per-frame custom normals are kept up to this many bytes (float64 per corner and frame: as read)
CUSTOM_NORMALS_BUDGET = 256 * 2**20


def _per_corner(normals: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``(C, 3) float64``: every corner's normal (NaN for corners without one)."""
    out = np.full((index.size, 3), np.nan)
    ok = index >= 0
    out[ok] = normals[index[ok]]
    return out


def _custom_corner_normals(first: FrameMesh, n_frames: int) -> list | None:
    """``[frame 1's per-corner normals]`` when frame 1's normals follow no rule 0 (custom normals,
    ``sequence.with_custom_normals``) and every frame's fit in :data:`CUSTOM_NORMALS_BUDGET`; else
    ``None`` (later frames' ``vn`` are then not parsed: they move with the mesh)."""
    if first.normals is None or first.normal_index is None or not (first.normal_index >= 0).any():
        return None
    if n_frames * first.normal_index.size * 24 > CUSTOM_NORMALS_BUDGET:
        return None
    s = Surface(face_sizes=first.face_sizes, face_corners=first.face_corners, normals=first.normals,
                normal_index=first.normal_index)
    if with_custom_normals(first.vertices[None], s).normal_rule is None:
        return None
    return [_per_corner(first.normals, first.normal_index)]


def _custom_normals_of_store(store: FrameStore, surface: Surface) -> Surface:
    """``sequence.with_custom_normals`` for frames on disk: with every frame when the input keeps
    its normals per frame and the positions fit in :data:`CUSTOM_NORMALS_BUDGET`, else with frame 1
    (its normals then follow their rules in every frame; no per-frame values are kept)."""
    if surface.normals is None:
        return surface
    F, N = store.shape[0], store.shape[1]
    if surface.normal_frames is not None and F * N * 24 <= CUSTOM_NORMALS_BUDGET:
        return with_custom_normals(store.read(0, F), surface)
    return with_custom_normals(store.read(0, 1), dataclasses.replace(surface, normal_frames=None))


def _same_array(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None:
        return False
    return a.shape == b.shape and bool(np.array_equal(a, b))


def _same_corner_values(m: FrameMesh, first: FrameMesh, split) -> bool:
    """The texture coordinate of every corner equals frame 1's (whatever the ``vt`` numbering: Blender
    lists them in another order when its per-frame triangulation changes); on rows split differently,
    the same (vertex, texture coordinate) pairs."""
    if (m.uv is None) != (first.uv is None):
        return False
    if m.uv is None:
        return True

    def per_corner(f: FrameMesh):
        return np.where((f.uv_index >= 0)[:, None], f.uv[np.maximum(f.uv_index, 0)], np.nan)

    a, b = per_corner(m), per_corner(first)
    if split is None:
        return bool(np.array_equal(a, b, equal_nan=True))
    corner = (split[:, None] * 3 + np.arange(3)).ravel()
    keep = np.ones(a.shape[0], dtype=bool)
    keep[corner] = False
    if not np.array_equal(a[keep], b[keep], equal_nan=True):
        return False
    pa = np.unique(np.column_stack([m.face_corners[corner], np.nan_to_num(a[corner], nan=-1.0)]), axis=0)
    pb = np.unique(np.column_stack([first.face_corners[corner], np.nan_to_num(b[corner], nan=-1.0)]), axis=0)
    return pa.shape == pb.shape and bool(np.array_equal(pa, pb))


def sequence_format(source) -> Format | None:
    """The one-file format that reads ``source`` (``None``: a frame folder, glob or list)."""
    if isinstance(source, (str, os.PathLike)):
        return formats.one_file_format(Path(source).suffix)
    return None


def streams_by_range(source) -> bool:
    """Whether :func:`open_sequence` may keep ``source``'s frames out of memory, read by frame range:
    frame files (folder, glob, list), point caches (PC2, MDD: by offset), Alembic archives and USD
    stages (by time sample: ``Format.open``); glTF loads. A USD stage that binds a skeleton, or a USD
    or Alembic file with normals stored per frame beyond :data:`CUSTOM_NORMALS_BUDGET`, is still read
    whole by :func:`open_sequence` (its format's ``open`` says so when it opens the file)."""
    fmt = sequence_format(source)
    return fmt is None or fmt.open is not None


def read_raw(source, *, frames=None, sort: bool = True, progress=None, **options) -> RawSequence:
    """Read ``source`` (frame files, or one animation file) without capping or cleaning."""
    fmt = sequence_format(source)
    if fmt is not None:
        if not Path(source).is_file():
            raise SequenceError(f"{source}: no such file")
        raw = fmt.read(Path(source), frames=frames, **options)
        # the file's normals are those of one time: they move with the mesh (writers recompute them)
        return dataclasses.replace(raw, surface=mark_moving_normals(raw.frames, raw.surface))
    if options:
        raise ParameterError(
            f"option(s) {', '.join('--' + k.replace('_', '-') for k in options)} apply to one-file formats "
            f"({', '.join(sorted(formats.ONE_FILE_SUFFIXES))}), not to frame files"
        )
    paths, numbers = _frame_files(source, frames, sort)
    data, surface, notices = _read_frames(paths, numbers, progress)
    return RawSequence(data, surface, tuple(p.name for p in paths), tuple(numbers), notices)


def _frame_files(source, frames, sort: bool) -> tuple[list[Path], list[int]]:
    all_paths = resolve_frame_paths(source, sort=sort)
    chosen = select_frames(range(len(all_paths)), frames)
    return [all_paths[i] for i in chosen], [i + 1 for i in chosen]


def open_sequence(source, *, frames=None, max_vertices: int | None = None, sort: bool = True,
                  progress=None, workers: int | None = None, scheduler=None, runner=None,
                  **options) -> FrameSource:
    """:func:`load_sequence` for sequences too long to hold: a ``FrameSource`` whose frames stay on disk.

    Frame files are parsed once and checked exactly as ``load_sequence`` checks them (connectivity,
    flipped diagonals, renumbering, attributes, finite coordinates); their positions go to a
    temporary ``store.FrameStore`` (``F x N x 24`` bytes of disk, not memory), and the cleaning is
    computed from it (frame 1 and the weld candidates' trajectories). ``source.frames(a, b)`` then
    reads cleaned frames back, so memory holds what the caller asks for at a time. The store is
    deleted with the returned object. One-file formats and ``max_vertices`` load the sequence in
    memory (``FrameSource.from_animation``), except the formats read by frame range (``Format.open``):
    point caches (PC2, MDD) by offset (``pointcache.CacheFrames``), Alembic archives and USD stages
    by time sample (``alembic.AbcFrames``, ``usd.UsdFrames``; not a skinned USD stage, nor normals
    stored per frame beyond :data:`CUSTOM_NORMALS_BUDGET`: those load). Their frames are read from the
    file itself (the source's ``reader``), checked once by jobs of :data:`CHECK_FRAMES` frames (finite
    coordinates, and each format's own per-sample checks) and cleaned as frame folders are. Same
    parameters and errors as :func:`load_sequence`.

    With ``workers`` > 1 or a Dask ``scheduler`` (``parallel.run_ordered``), this process parses
    frame 1 only: jobs of :data:`CHECK_FRAMES` frames each parse and check their own frame files and
    write the positions into a shared store (a named file in ``$MESHLAB_MOTION_TMPDIR``, which every
    worker must see), returning what their frames do differently from frame 1 (no positions); this
    process gathers those facts in frame order, so the sequence (surface, notices, cleaning) is the
    one a single process reads. The source's ``reader`` (a ``store.StoreFile`` view with the cleaning's
    kept vertices) lets the codec's jobs read their own frames from the store. ``runner``: a
    ``parallel.Runner`` to run the jobs on instead (the caller keeps its workers for the encode).
    """
    fmt = sequence_format(source)
    if fmt is not None and fmt.open is not None and max_vertices is None:
        src = _open_by_range(Path(source), fmt, frames, progress, workers, scheduler, runner, options)
        if src is not None:
            return src
    if fmt is not None or max_vertices is not None:
        anim = load_sequence(source, frames=frames, max_vertices=max_vertices, sort=sort, progress=progress,
                             **options)
        return FrameSource.from_animation(anim)
    if options:
        read_raw(source, frames=frames, sort=sort, **options)  # the same refusal as load_sequence
    paths, numbers = _frame_files(source, frames, sort)
    if runner is None and ((workers is not None and workers > 1) or scheduler is not None):
        runner = Runner(workers, scheduler)
        with runner:
            store, surface, notices = _check_frames_in_workers(paths, numbers, progress, runner)
    elif runner is not None and not runner.local:
        store, surface, notices = _check_frames_in_workers(paths, numbers, progress, runner)
    else:
        store, surface, notices = _read_frames(paths, numbers, progress, lazy=True)
    for notice in notices:
        warnings.warn(notice, LoadNotice, stacklevel=2)
    surface = _custom_normals_of_store(store, surface)
    triangles, _ = surface.triangles()
    where = paths[0].name if len(paths) == 1 else f"frames {paths[0].name} .. {paths[-1].name}"
    kept, faces, cleaning = clean_store(store, triangles, where)
    every = kept.size == store.n_vertices
    reader = None if store.path is None else StoredFrames(store.handle(), None if every else kept)

    def read(start: int, stop: int) -> np.ndarray:
        X = store.read(start, stop)
        return X if every else np.ascontiguousarray(X[:, kept])

    return FrameSource(read, len(paths), faces, tuple(p.name for p in paths), cleaning, surface,
                       int(kept.size), notices, reader=reader)


class _ReaderStore:
    """A ``FrameStore``'s reading side over a frame reader (``reader(a, b)`` -> raw frames), for
    ``clean.clean_store`` and ``_custom_normals_of_store``."""

    path = None

    def __init__(self, reader, n_frames: int, n_vertices: int):
        self.reader, self.n_vertices = reader, int(n_vertices)
        self.shape = (int(n_frames), self.n_vertices, 3)

    def read(self, start: int, stop: int) -> np.ndarray:
        return self.reader(start, stop)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.reader(i, i + 1)[0]

    def columns(self, index, chunk: int = 16) -> np.ndarray:
        index = np.asarray(index, dtype=np.int64)
        out = np.empty((self.shape[0], index.size, 3))
        if index.size:
            for a in range(0, self.shape[0], chunk):
                b = min(a + chunk, self.shape[0])
                out[a:b] = self.reader(a, b)[:, index]
        return out


def _finite_job(ctx, a: int, b: int) -> bool:
    """Frames ``a .. b-1`` of a file read by range checked finite, read by the job (one line naming the
    frame); whether any of them differs from frame 1 (``onefile.mark_moving_normals``)."""
    reader, names, numbers, first, source = ctx
    X = reader(a, b)
    _check_finite(X, names[a:b], numbers[a:b], source)
    return first is not None and not bool((X == first).all())


def _open_by_range(path: Path, fmt, frames, progress, workers, scheduler, runner, options):
    """:func:`open_sequence` of a one-file format read by frame range (``fmt.open``: PC2/MDD by offset,
    Alembic and USD by time sample); ``None`` when the format reads this file whole."""
    if not path.is_file():
        raise SequenceError(f"{path}: no such file")
    opened = fmt.open(path, frames=frames, normal_frames_budget=CUSTOM_NORMALS_BUDGET, **options)
    if opened is None:
        return None
    reader, surface, names, numbers, notices = opened
    for notice in notices:
        warnings.warn(notice, LoadNotice, stacklevel=3)
    F, N = reader.n_frames, reader.n_points
    step = CHECK_FRAMES
    jobs = [(a, min(F, a + step)) for a in range(0, F, step)]
    # the whole reader marks normals that move with the frames (``load.read_raw``); a point cache's
    # rest mesh keeps its own (as before: its frames are not compared)
    first = None
    if fmt.name != "pointcache" and surface.normals is not None and not surface.extras.get("normals_vary"):
        first = reader(0, 1)
    moved = False
    with contextlib.ExitStack() as stack:
        if runner is None:
            runner = stack.enter_context(Runner(workers, scheduler))
        checks = runner.run_ordered(_finite_job, jobs, context=(reader, names, numbers, first, path.name),
                                    describe=lambda job: f"{path}: frames {job[0] + 1}-{job[1]}")
        for (_, b), differs in zip(jobs, checks, strict=True):
            moved |= bool(differs)
            if progress is not None:
                progress(b, F)
    if moved and F >= 2:
        surface = dataclasses.replace(surface, extras={**surface.extras, "normals_vary": True})
    store = _ReaderStore(reader, F, N)
    surface = _custom_normals_of_store(store, surface)
    triangles, _ = surface.triangles()
    kept, faces, cleaning = clean_store(store, triangles, path.name)
    every = kept.size == N
    reader = StoredFrames(reader, None if every else kept)
    return FrameSource(reader, F, faces, names, cleaning, surface, int(kept.size), notices, reader=reader)


#: Frames each worker job of :func:`open_sequence` parses and checks at a time (at most).
CHECK_FRAMES = 64


@dataclass(frozen=True)
class StoredFrames:
    """Cleaned frames from a shared frame store, as any process reads them (picklable): ``reader(a, b)``
    -> ``(b - a, N, 3)`` float64, the kept vertices (``kept``; None: every vertex) of frames a..b-1."""

    store: object  # store.StoreFile, or a format's range reader (``Format.open``): ``read(a, b)``, ``(a, b)``
    kept: np.ndarray | None

    def __call__(self, start: int, stop: int) -> np.ndarray:
        read = getattr(self.store, "read", self.store)
        X = read(start, stop)
        return X if self.kept is None else np.ascontiguousarray(X[:, self.kept])


def _check_job(ctx, k: int, a: int, b: int, n_jobs: int):
    """Worker job of :func:`_check_frames_in_workers`: frames ``a .. b-1`` parsed, checked, written to
    the shared store; their records (what they do differently from frame 1), or the bad input's
    error with the job and frames named."""
    check, handle = ctx
    cn = check.custom_normals
    X = np.empty((b - a, check.first.n_vertices, 3))
    records = []
    try:
        for i in range(a, b):
            if i == 0:
                X[0] = check.positions(0)
                records.append(None)
                continue
            x, rec = check.frame(i, custom_normals=cn)
            _check_finite(x[None], [check.paths[i].name], [check.numbers[i]])
            cn = cn and rec["corner_normals"] is not None
            X[i - a] = x
            records.append(rec)
    except MeshlabMotionError as e:
        raise type(e)(f"{e} (worker job {k + 1} of {n_jobs}: frames {a + 1}-{b})") from None
    handle.write(a, X)
    return records


def _check_job_name(job) -> str:
    """A :func:`_check_job` item as its errors name it."""
    k, a, b, n_jobs = job
    return f"worker job {k + 1} of {n_jobs}: frames {a + 1}-{b}"


def _check_frames_in_workers(paths, numbers, progress, runner: Runner):
    """``(store, surface, notices)`` as ``_read_frames(..., lazy=True)`` returns them, the frames parsed by
    worker jobs into a shared store (:func:`open_sequence`)."""
    first = read_frame_mesh(paths[0], numbers[0])
    F = len(paths)
    store = FrameStore(F, first.n_vertices, shared=True)
    custom = _custom_corner_normals(first, F)
    check = _FrameCheck(paths, numbers, first, custom is not None)
    facts = _FrameFacts(first, paths, numbers, custom)
    n_workers = 2 if runner.scheduler is not None else int(runner.workers)
    step = int(max(1, min(CHECK_FRAMES, -(-F // (4 * n_workers)))))
    cuts = list(range(0, F, step)) + [F]
    jobs = [(k, a, b, len(cuts) - 1) for k, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True))]
    runs = runner.run_ordered(_check_job, jobs, context=(check, store.handle()), describe=_check_job_name)
    for (_, a, b, _), records in zip(jobs, runs, strict=True):
        for i, rec in zip(range(a, b), records, strict=True):
            if rec is not None:
                facts.add(i, rec)
        if progress is not None:
            progress(b, F)
    store.filled()
    surface, notices = facts.finish()
    return store, surface, notices


# --------------------------------------------------------------------------------------------------
# Loading, cleaning
# --------------------------------------------------------------------------------------------------
def load_sequence(
    source,
    *,
    frames=None,
    max_vertices: int | None = None,
    clean: bool = True,
    sort: bool = True,
    progress=None,
    **options,
) -> Animation:
    """Read a frame set (or one animation file) into an ``Animation``.

    Parameters
    ----------
    source : folder, glob pattern, file, or list of files
        See ``resolve_frame_paths``. Frames are ordered by natural sort of their file names. One file
        of a one-file format (``formats.ONE_FILE_SUFFIXES``: USD, point caches, ...) holds the whole
        animation.
    frames : None, int, slice or "start:stop:step"
        Which frames to read (see ``select_frames``); only the selected files are opened.
    max_vertices : int, optional
        Keep the first ``max_vertices`` vertices (file order) and the faces entirely among them.
    clean : bool
        Clean the mesh in every frame the same way (see ``clean.clean_sequence``). The returned arrays
        are then the cleaned ones and ``anim.cleaning`` maps back to the input vertices.
    sort : bool
        Natural-sort a list of files (default); ``False`` keeps a list's order.
    progress : callable, optional
        ``progress(done, total)`` after each frame file is read (frame folders).
    **options
        Options of one-file formats (``prim=`` for USD, ``topology=`` for point caches).

    Returns
    -------
    Animation
        ``frames (F, N, 3) float64``, ``faces (M, 3) int64`` (the fixed triangulation of the input's
        polygons, cleaned), ``names``, ``cleaning``, ``surface`` (the input's polygons and attributes),
        ``notices``.

    Raises
    ------
    SequenceError
        One line naming the file and 1-based frame number (position in the ordered listing) and
        what is wrong.
    ParameterError
        A bad ``frames`` or ``max_vertices``.
    """
    return finish_sequence(
        read_raw(source, frames=frames, sort=sort, progress=progress, **options),
        max_vertices=max_vertices,
        clean=clean,
    )


def finish_sequence(raw: RawSequence, *, max_vertices: int | None = None, clean: bool = True) -> Animation:
    """Cap, check and clean a :class:`RawSequence` into an ``Animation`` (what every reader shares).

    Each of the reader's notices is also issued as a ``errors.LoadNotice`` warning, so every front end
    shows it in one line without asking for it."""
    for notice in raw.notices:
        warnings.warn(notice, LoadNotice, stacklevel=3)
    data, surface = raw.frames, raw.surface
    if max_vertices is not None:
        data, surface = cap_vertices(data, surface, max_vertices)
    _check_finite(data, raw.names, raw.numbers, raw.source)
    surface = with_custom_normals(data, surface)
    triangles, _ = surface.triangles()
    if not clean:
        return Animation(data, triangles, raw.names, surface=surface, notices=raw.notices)
    cframes, cfaces, cleaning = clean_sequence(data, triangles, raw.names)
    return Animation(cframes, cfaces, raw.names, cleaning, surface=surface, notices=raw.notices)


def cap_vertices(frames: np.ndarray, surface: Surface, max_vertices: int) -> tuple[np.ndarray, Surface]:
    """The first ``max_vertices`` vertices ``(F, K, 3)`` and the polygons entirely among them."""
    if isinstance(max_vertices, bool) or not isinstance(max_vertices, (int, np.integer)) or max_vertices < 3:
        raise ParameterError(f"max_vertices must be an int >= 3, got {max_vertices!r}")
    k = int(max_vertices)
    if k >= frames.shape[1]:
        return frames, surface
    sizes = surface.face_sizes
    poly_of_corner = np.repeat(np.arange(sizes.size), sizes)
    outside = np.zeros(sizes.size, dtype=bool)
    outside[poly_of_corner[surface.face_corners >= k]] = True
    keep = ~outside
    if not keep.any():
        raise ParameterError(f"max_vertices={k} keeps no face: the first {k} vertices form no polygon")
    corner_keep = keep[poly_of_corner]
    before = np.concatenate([[0], np.cumsum(keep)])  # kept polygons before polygon i
    sub = lambda a: None if a is None else a[corner_keep]  # noqa: E731
    capped = dataclasses.replace(
        surface,
        face_sizes=sizes[keep],
        face_corners=surface.face_corners[corner_keep],
        uv_index=sub(surface.uv_index),
        normal_index=sub(surface.normal_index),
        colors=None if surface.colors is None else surface.colors[:k],
        statements=tuple((int(before[min(n, sizes.size)]), kw, v) for n, kw, v in surface.statements),
    )
    return np.ascontiguousarray(frames[:, :k]), capped


def _check_finite(frames: np.ndarray, names, numbers, source: str | None = None) -> None:
    """Every coordinate finite and within ``sequence.MAX_COORDINATE``, else one line naming the frame
    (in the one-file input ``source`` when given, else by its name)."""
    bad = coordinate_problem(frames)
    if bad is not None:
        shown = names[bad[0]] if source is None else source
        raise SequenceError(f"{shown} (frame {numbers[bad[0]]}): {bad[2]}")
