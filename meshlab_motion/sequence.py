"""The values everything passes: the Animation (F frames of N vertices sharing one triangle list, and
what the input carried), the Labels of an analysis, the FrameSource an encoder reads.

Everything downstream works on plain arrays: ``frames`` is ``(F, N, 3) float64`` with the time axis
first, ``faces`` is ``(M, 3) int64`` (0-based, into the cleaned vertices). ``cleaning`` records how the
cleaned vertices relate to the vertices of the input files, so every result can be written back in the
input's vertex order and connectivity. ``surface`` (a :class:`Surface`) holds what the input carried
besides moving positions — its own polygons, UVs, normals, groups, materials, colours — in the input's
layout, so writers give the mesh back as it was.

Polygons
    The core stages work on one triangulation fixed for the whole sequence and derived from the polygons
    alone (connectivity, never geometry), so a decoder rebuilds it: :func:`fan_triangulate` splits a
    polygon ``(c0, c1, ..., ck-1)`` into ``(c0, ci, ci+1)``, i = 1..k-2, in face order. For a triangle
    mesh it is the identity. ``Cleaning.original_faces`` holds these triangles (input vertex indices);
    :func:`polygons_from_fan` inverts it given the corner counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError, SequenceError


@dataclass(frozen=True)
class Cleaning:
    """How cleaned vertices map to the vertices of the input files.

    Attributes
    ----------
    n_original : int
        Vertex count of the input files (after any ``max_vertices`` cap).
    to_clean : (n_original,) int64 array
        Cleaned index of every input vertex; ``-1`` for a removed (unreferenced) vertex.
        Merged duplicates share one cleaned index.
    original_faces : (M0, 3) int64 array
        Faces as they are in the input files (0-based, input vertex indices).
    removed_positions : (F, U, 3) float64 array
        Positions of the ``U`` removed unreferenced vertices, in input order, so the input's vertex
        order can be rebuilt exactly (``U`` is usually 0).
    counts : dict
        What was cleaned: ``{"merged_vertices": ..., "unreferenced_vertices": ...,
        "degenerate_faces": ..., "duplicate_faces": ...}``.
    """

    n_original: int
    to_clean: np.ndarray
    original_faces: np.ndarray
    removed_positions: np.ndarray
    counts: dict = field(default_factory=dict)

    @property
    def is_identity(self) -> bool:
        return (
            int(self.to_clean.shape[0]) == self.n_original
            and bool(np.array_equal(self.to_clean, np.arange(self.n_original)))
            and self.removed_positions.shape[1] == 0
        )


def identity_cleaning(n_frames: int, n_vertices: int, faces: np.ndarray) -> Cleaning:
    """The cleaning record of a sequence that needed no cleaning."""
    return Cleaning(
        n_original=int(n_vertices),
        to_clean=np.arange(n_vertices, dtype=np.int64),
        original_faces=np.asarray(faces, dtype=np.int64).copy(),
        removed_positions=np.zeros((n_frames, 0, 3)),
        counts={
            "merged_vertices": 0,
            "unreferenced_vertices": 0,
            "degenerate_faces": 0,
            "duplicate_faces": 0,
        },
    )


def fan_triangulate(face_sizes, face_corners) -> tuple[np.ndarray, np.ndarray]:
    """One fixed triangulation of polygons, from connectivity alone.

    Parameters
    ----------
    face_sizes : (P,) int array
        Corners of every polygon (>= 3).
    face_corners : (C,) int array
        Vertex of every corner, polygon after polygon (``C = face_sizes.sum()``).

    Returns
    -------
    triangles : (M, 3) int64 array
        ``(c0, ci, ci+1)`` for i = 1..k-2 of every polygon, in polygon order (``M = sum(k - 2)``).
    polygon_of_triangle : (M,) int64 array
        The polygon each triangle comes from.
    """
    k = np.asarray(face_sizes, dtype=np.int64)
    c = np.asarray(face_corners, dtype=np.int64)
    if k.size == 0 and c.size == 0:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    if k.ndim != 1 or c.ndim != 1 or int(k.sum()) != c.size:
        raise SequenceError(f"face sizes sum to {int(k.sum())} but there are {c.size} corners")
    if k.size and k.min() < 3:
        raise SequenceError(f"polygon {int(np.flatnonzero(k < 3)[0]) + 1} has fewer than 3 corners")
    start = np.concatenate([[0], np.cumsum(k)[:-1]])
    n_tri = k - 2
    poly = np.repeat(np.arange(k.size, dtype=np.int64), n_tri)
    # i = 1..k-2 inside each polygon
    i = np.arange(poly.size, dtype=np.int64) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    s0 = start[poly]
    tri = np.stack([c[s0], c[s0 + i], c[s0 + i + 1]], axis=1)
    return tri, poly


def polygons_from_fan(triangles, face_sizes) -> np.ndarray:
    """Polygon corners ``(C,) int64`` from their fan triangles (the inverse of :func:`fan_triangulate`)."""
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    k = np.asarray(face_sizes, dtype=np.int64).reshape(-1)
    if k.size == 0:
        return np.zeros(0, dtype=np.int64)
    n_tri = k - 2
    if int(n_tri.sum()) != t.shape[0]:
        raise SequenceError(f"{t.shape[0]} triangles for polygons that need {int(n_tri.sum())}")
    first = np.cumsum(n_tri) - n_tri  # first triangle of each polygon
    out = np.empty(int(k.sum()), dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(k)[:-1]])
    out[start] = t[first, 0]
    out[start + 1] = t[first, 1]
    # corner i+1 (i >= 1) is the third corner of the polygon's triangle i-1
    poly = np.repeat(np.arange(k.size), n_tri)
    j = np.arange(t.shape[0]) - first[poly]
    out[start[poly] + j + 2] = t[:, 2]
    return out


@dataclass(frozen=True, eq=False)
class Surface:
    """What a mesh carries besides its moving positions, in the input's layout (the same in every frame).

    Indices are 0-based and refer to the *input* vertices (before cleaning), like
    ``Cleaning.original_faces``. Every field but the polygons is optional (``None``: the input had none).

    Attributes
    ----------
    face_sizes : (P,) int64 array
        Corners of every input polygon, in the input's face order.
    face_corners : (C,) int64 array
        Input vertex of every corner, polygon after polygon, in the input's corner order.
    uv : (T, 2) float64 array or None
        Texture coordinates (OBJ ``vt`` u, v; a third ``w`` value is not kept: readers say so).
    uv_index : (C,) int64 array or None
        Texture coordinate of every corner; ``-1`` where a corner has none.
    normals : (Q, 3) float64 array or None
        Normals as the input stored them (OBJ ``vn``). They move with the mesh: writers of moved
        positions recompute them (see :func:`recompute_normals`) in the same layout.
    normal_index : (C,) int64 array or None
        Normal of every corner; ``-1`` where a corner has none.
    colors : (N0, 3) or (N0, 4) float64 array in [0, 1], or None
        Per-vertex colours (OBJ ``v x y z r g b``, PLY ``red green blue [alpha]``).
    statements : tuple of (int, str, str)
        OBJ state statements in file order: ``(faces_before, keyword, rest_of_line)`` for ``o``, ``g``,
        ``s``, ``usemtl`` (and ``mtllib``, kept per frame in ``mtllib``); ``faces_before`` is the number of
        faces that precede the statement, so a writer puts each back where it was.
    mtllib : tuple of tuple of str
        Per frame, the material library file names its ``mtllib`` lines name (Blender writes one ``.mtl``
        per frame; a shared library repeats the same name).
    materials : dict of str -> bytes
        The contents of every material library file read, by file name (texture file names inside are
        left as they are).
    extras : dict
        Format-specific data a writer of the same format can put back (e.g. USD prim path and frame rate,
        point-cache header fields); JSON-ready values.
    normal_rule : (Q,) int64 array or None
        How each normal is rebuilt from moved positions (:func:`recompute_normals`): ``0`` the
        corner-angle-weighted mean of its polygons' normals (Blender's own rule), ``1`` the
        area-weighted mean (Blender's Weighted Normal modifier at its defaults), ``2`` weighted by
        area times corner angle, ``3`` a custom normal kept in the local frame of its reference corner
        (``normal_local``), so that it moves with the mesh. ``None``: every normal follows rule 0.
    normal_local : (Q, 3) float64 array or None
        For rule-3 normals, their coefficients in their reference corner's frame
        (:func:`normal_reference_corners`, :func:`local_normals`); NaN rows for the others.
    normal_frames : (F, Q, 3) float64 array or None
        The input's own normal values in every frame when it stores them per frame (time-sampled USD
        normals, Alembic normal samples, every OBJ frame's ``vn``) and some follow no rule 0, kept so
        that a writer of unchanged positions (``clean``) writes them exactly (:func:`frame_normals`).
        Not stored in compressed files (they keep ``normal_rule`` and ``normal_local``).
    """

    face_sizes: np.ndarray
    face_corners: np.ndarray
    uv: np.ndarray | None = None
    uv_index: np.ndarray | None = None
    normals: np.ndarray | None = None
    normal_index: np.ndarray | None = None
    colors: np.ndarray | None = None
    statements: tuple = ()
    mtllib: tuple = ()
    materials: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)
    normal_rule: np.ndarray | None = None
    normal_local: np.ndarray | None = None
    normal_frames: np.ndarray | None = None

    def __post_init__(self):
        for name in ("face_sizes", "face_corners", "uv_index", "normal_index", "normal_rule"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, np.asarray(v, dtype=np.int64))
        for name in ("uv", "normals", "colors", "normal_local", "normal_frames"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, np.asarray(v, dtype=np.float64))
        c = int(self.face_corners.size)
        if int(self.face_sizes.sum()) != c:
            raise SequenceError(f"face sizes sum to {int(self.face_sizes.sum())} but there are {c} corners")
        for vals, idx, what in ((self.uv, self.uv_index, "uv"), (self.normals, self.normal_index, "normal")):
            if (vals is None) != (idx is None):
                raise SequenceError(f"{what} values and {what} indices must be given together")
            if idx is not None:
                if idx.shape != (c,):
                    raise SequenceError(f"{what} indices: one per corner ({c}) expected, got {idx.shape}")
                if idx.size and (idx.min() < -1 or idx.max() >= vals.shape[0]):
                    raise SequenceError(f"{what} index out of range 0..{vals.shape[0] - 1}")
        q = None if self.normals is None else self.normals.shape[0]
        for name, want, ndim in (("normal_rule", "(Q,)", 1), ("normal_local", "(Q, 3)", 2),
                                 ("normal_frames", "(F, Q, 3)", 3)):
            v = getattr(self, name)
            if v is None:
                continue
            tail = (q,) if ndim == 1 else (q, 3)
            if q is None or v.ndim != ndim or v.shape[ndim - len(tail):] != tail:
                raise SequenceError(f"{name} must have shape {want} for the {q} normals, got {v.shape}")
        if self.normal_rule is not None:
            r = self.normal_rule
            if r.size and (r.min() < 0 or r.max() > RULE_LOCAL):
                raise SequenceError(f"normal_rule values must lie in 0..{RULE_LOCAL}")
            if (r == RULE_LOCAL).any() and (
                self.normal_local is None or not np.isfinite(self.normal_local[r == RULE_LOCAL]).all()
            ):
                raise SequenceError("normals of rule 3 (local frame) need finite normal_local rows")
        object.__setattr__(self, "statements", tuple(tuple(s) for s in self.statements))
        object.__setattr__(self, "mtllib", tuple(tuple(m) for m in self.mtllib))

    @property
    def n_polygons(self) -> int:
        return int(self.face_sizes.size)

    @property
    def is_triangles(self) -> bool:
        return bool((self.face_sizes == 3).all())

    @property
    def is_plain(self) -> bool:
        """Triangles and nothing else: writing ``v``/``f`` lines loses nothing."""
        return (
            self.is_triangles
            and self.uv is None
            and self.normals is None
            and self.colors is None
            and not self.statements
            and not self.mtllib
            and not self.materials
        )

    def size_counts(self) -> dict[int, int]:
        """``{corners: number of polygons}``, e.g. ``{3: 120, 4: 3800, 5: 2}``."""
        sizes, counts = np.unique(self.face_sizes, return_counts=True)
        return {int(s): int(n) for s, n in zip(sizes, counts, strict=True)}

    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """The fixed fan triangulation ``(M, 3)`` and the polygon of each triangle ``(M,)``."""
        return fan_triangulate(self.face_sizes, self.face_corners)

    def face_runs(self, keyword: str) -> tuple[tuple[str, ...], np.ndarray]:
        """Per polygon, which ``keyword`` statement (``"usemtl"``, ``"g"``, ``"o"``, ``"s"``) applies.

        Returns ``(values, index (P,) int64)``: ``values[index[p]]`` is the statement's text in force at
        polygon ``p`` (``index`` is ``-1`` before the first such statement).
        """
        pos = [(n, v) for n, k, v in self.statements if k == keyword]
        values = tuple(dict.fromkeys(v for _, v in pos))
        index = np.full(self.n_polygons, -1, dtype=np.int64)
        for n, v in pos:  # statements, not faces: a short loop
            index[n:] = values.index(v)
        return values, index


def triangle_surface(faces) -> Surface:
    """The :class:`Surface` of a plain triangle mesh ``faces (M, 3)`` (input vertex indices)."""
    f = np.asarray(faces, dtype=np.int64)
    return Surface(face_sizes=np.full(f.shape[0], 3, dtype=np.int64), face_corners=f.reshape(-1))


#: ``Surface.normal_rule`` values. DO NOT CHANGE: they are stored in compressed files.
RULE_ANGLE = 0  # corner-angle-weighted mean of the polygons' normals (Blender)
RULE_AREA = 1  # area-weighted mean (Blender's Weighted Normal modifier, default settings)
RULE_AREA_ANGLE = 2  # weighted by area x corner angle
RULE_LOCAL = 3  # a custom normal in its reference corner's local frame
RULE_NAMES = {RULE_ANGLE: "corner angle", RULE_AREA: "face area", RULE_AREA_ANGLE: "face area x angle",
              RULE_LOCAL: "local frame"}


def _polygon_geometry(p: np.ndarray, surface: Surface):
    """Unit polygon normals ``(P, 3)``, polygon areas ``(P,)`` and corner angles ``(C,)`` at ``p``."""
    tri, poly = surface.triangles()
    tn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    pn = np.zeros((surface.n_polygons, 3))
    np.add.at(pn, poly, tn)
    plen = np.linalg.norm(pn, axis=1)
    unit = np.divide(pn, plen[:, None], out=np.zeros_like(pn), where=plen[:, None] > 0)
    sizes, c = surface.face_sizes, surface.face_corners
    start = np.cumsum(sizes) - sizes
    nxt = np.arange(c.size) + 1
    nxt[start + sizes - 1] = start
    prv = np.arange(c.size) - 1
    prv[start] = start + sizes - 1
    e1, e2 = p[c[nxt]] - p[c], p[c[prv]] - p[c]
    l1, l2 = np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1)
    ok_len = (l1 > 0) & (l2 > 0)
    cos = np.einsum("ij,ij->i", e1, e2) / np.where(ok_len, l1 * l2, 1.0)
    angle = np.where(ok_len, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    return unit, 0.5 * plen, angle


def _rule_normals(p: np.ndarray, surface: Surface, rule: int) -> np.ndarray:
    """Every normal of the layout by one weighting rule (``RULE_ANGLE``, ``RULE_AREA``,
    ``RULE_AREA_ANGLE``); unused or degenerate normals keep ``surface.normals``' value."""
    unit, area, angle = _polygon_geometry(p, surface)
    corner_poly = np.repeat(np.arange(surface.n_polygons), surface.face_sizes)
    w = {RULE_ANGLE: angle, RULE_AREA: area[corner_poly], RULE_AREA_ANGLE: area[corner_poly] * angle}[rule]
    idx = surface.normal_index
    ok = idx >= 0
    out = np.zeros_like(surface.normals)
    if rule == RULE_AREA:  # each polygon once per normal, whatever its corners using it
        key = np.unique(np.stack([idx[ok], corner_poly[ok]], axis=1), axis=0)
        np.add.at(out, key[:, 0], unit[key[:, 1]] * area[key[:, 1], None])
    else:
        np.add.at(out, idx[ok], unit[corner_poly[ok]] * w[ok, None])
    length = np.linalg.norm(out, axis=1)
    used = np.zeros(out.shape[0], dtype=bool)
    used[idx[ok]] = True
    good = used & (length > 0)
    out[good] /= length[good, None]
    out[~good] = surface.normals[~good]
    return out


@dataclass(frozen=True, eq=False)
class Labels:
    """The labels of an analysis: the temporal cluster of every frame and the spatial segments of
    every cluster -- what the method decides, the codec codes, the decoder returns, the fields colour
    and the window shows (``method.Analysis`` adds the motion they came from, the codec's analysis
    the fragments cut from them).

    Attributes
    ----------
    frame_labels : (F,) int64 array
        Temporal cluster of every frame, ``0..S-1`` (in a file: the segmentation its fragment uses).
    segment_labels : list of (N,) int64 arrays
        For every cluster, the segment of every vertex (``0..K_c-1``).
    """

    frame_labels: np.ndarray
    segment_labels: list

    def __post_init__(self):
        object.__setattr__(self, "frame_labels", np.asarray(self.frame_labels, dtype=np.int64))
        segments = [np.asarray(s, dtype=np.int64) for s in self.segment_labels]
        object.__setattr__(self, "segment_labels", segments)

    @property
    def n_clusters(self) -> int:
        return len(self.segment_labels)

    def cluster_frames(self, c: int) -> np.ndarray:
        """Frame indices ``(Fc,) int64`` of cluster ``c``."""
        return np.flatnonzero(self.frame_labels == c)

    def clusters(self) -> list[list[int]]:
        """Frame indices of every cluster (JSON-ready)."""
        return [self.cluster_frames(c).tolist() for c in range(self.n_clusters)]

    def segment_sizes(self) -> list[list[int]]:
        """Vertex count of every segment of every cluster (JSON-ready)."""
        return [np.bincount(lab).tolist() for lab in self.segment_labels]


def recompute_normals(positions, surface: Surface) -> np.ndarray | None:
    """Normals ``(Q, 3)`` in ``surface``'s layout for moved input-vertex ``positions (N0, 3)``.

    The rule (``Surface.normal_rule``, 0 when it is ``None``): a normal becomes the normalized sum,
    over the polygon corners that use it, of the corner's polygon normal weighted by the corner's
    angle (rule 0, the rule Blender uses for its vertex and corner normals; on Blender-exported
    sequences it reproduces the exported ``vn`` to their 4 printed decimals, where area weights are
    off by up to 0.06), by its polygon's area (rule 1: Blender's Weighted Normal modifier at its
    defaults, within 0.015 degrees on our fixture) or by both (rule 2); a custom normal (rule 3) is
    rebuilt from its coefficients in its reference corner's frame (``normal_local``), so it turns
    with the surface there. A face exported flat has its own normal used by all its corners, so it
    gets its face normal; a smooth one shares a normal with its neighbours, so it gets their average.
    Polygon normals are the normalized sums of their fan triangles' (Newell's method for planar
    polygons). Normals no corner uses keep their input value. ``None`` when the surface has no
    normals.
    """
    if surface.normals is None:
        return None
    p = np.asarray(positions, dtype=np.float64)
    rules = surface.normal_rule
    out = _rule_normals(p, surface, RULE_ANGLE)
    if rules is None:
        return out
    for rule in (RULE_AREA, RULE_AREA_ANGLE):
        rows = rules == rule
        if rows.any():
            out[rows] = _rule_normals(p, surface, rule)[rows]
    rows = np.flatnonzero(rules == RULE_LOCAL)
    if rows.size:
        rebuilt = _from_local(p, surface, rows)
        ok = np.isfinite(rebuilt).all(axis=1)  # a degenerate reference corner: rule 0's value
        out[rows[ok]] = rebuilt[ok]
    return out


def normal_reference_corners(surface: Surface) -> np.ndarray:
    """The reference corner of every normal ``(Q,) int64``: the first corner (corner order) using it,
    ``-1`` for a normal no corner uses. It depends on the layout alone, so a decoder rebuilds it."""
    q = surface.normals.shape[0]
    idx = surface.normal_index
    ref = np.full(q, -1, dtype=np.int64)
    ok = np.flatnonzero(idx >= 0)
    ref[idx[ok[::-1]]] = ok[::-1]
    return ref


def _corner_frames(positions, surface: Surface, corners) -> np.ndarray:
    """Orthonormal frames ``(n, 3, 3)`` (rows: tangent, bitangent, normal) at ``corners``: the normal is
    the corner's polygon normal, the tangent its edge to the next corner, projected; NaN where either
    is degenerate."""
    p = np.asarray(positions, dtype=np.float64)
    sizes, c = surface.face_sizes, surface.face_corners
    start = np.cumsum(sizes) - sizes
    poly = np.searchsorted(start, corners, side="right") - 1
    tri, tpoly = surface.triangles()
    tn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    pn = np.zeros((surface.n_polygons, 3))
    np.add.at(pn, tpoly, tn)
    n = pn[poly]
    nxt = np.where(corners + 1 < start[poly] + sizes[poly], corners + 1, start[poly])
    e = p[c[nxt]] - p[c[corners]]
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        t = e - np.einsum("ij,ij->i", e, n)[:, None] * n
        t = t / np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    return np.stack([t, b, n], axis=1)


def local_normals(positions, surface: Surface, normals=None) -> np.ndarray:
    """Normals ``(Q, 3)`` (default: ``surface.normals``) in the local frames of their reference corners
    at ``positions (N0, 3)``: the coefficients rule 3 rebuilds them from. NaN rows: normals no corner
    uses, or whose reference corner is degenerate."""
    values = surface.normals if normals is None else np.asarray(normals, dtype=np.float64)
    ref = normal_reference_corners(surface)
    out = np.full(values.shape, np.nan)
    used = np.flatnonzero(ref >= 0)
    if used.size:
        frames = _corner_frames(positions, surface, ref[used])
        out[used] = np.einsum("nij,nj->ni", frames, values[used])
    return out


def _from_local(positions, surface: Surface, rows) -> np.ndarray:
    """Normals ``rows`` rebuilt from ``surface.normal_local`` at ``positions`` (NaN where degenerate)."""
    ref = normal_reference_corners(surface)[rows]
    out = np.full((rows.size, 3), np.nan)
    ok = ref >= 0
    if ok.any():
        frames = _corner_frames(positions, surface, ref[ok])
        v = np.einsum("nji,nj->ni", frames, surface.normal_local[rows[ok]])
        with np.errstate(invalid="ignore", divide="ignore"):
            out[ok] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return out


#: a normal a rule does not reproduce within this angle follows another rule or is custom
CUSTOM_NORMAL_DEGREES = 0.5


def normal_angles(a, b) -> np.ndarray:
    """Angles in degrees between rows of ``a`` and ``b`` (``(..., 3)``; NaN where either is zero)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("...i,...i->...", a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def with_custom_normals(frames, surface: Surface) -> Surface:
    """``surface`` with the rule of every normal found (``normal_rule``, ``normal_local``).

    Each normal gets the first of rules 0, 1, 2 (see :func:`recompute_normals`) that reproduces the
    input's values within :data:`CUSTOM_NORMAL_DEGREES` in every frame that has values -- the frames
    of ``surface.normal_frames`` when the input stores its normals per frame, else frame 1 alone
    (``surface.normals``: a file's static normals are one pose's, and a rule, not those, follows the
    mesh in the other frames). A normal no rule reproduces so becomes a custom one (rule 3, its local
    coefficients the mean over those frames, normalized) unless one of rules 0, 1, 2 misses its
    values by less in the worst frame (a normal that turns against its reference corner: glTF
    triangles of non-planar quads). When every normal follows rule 0 the result has no
    ``normal_rule``, ``normal_local`` or ``normal_frames``.
    """
    import dataclasses

    empty = dataclasses.replace(surface, normal_rule=None, normal_local=None, normal_frames=None)
    if surface.normals is None or surface.normal_index is None:
        return empty
    f = np.asarray(frames, dtype=np.float64)
    given = surface.normal_frames
    if given is not None and given.shape[0] != f.shape[0]:
        given = None
    ks = list(range(f.shape[0])) if given is not None else [0]
    values = [given[k] for k in ks] if given is not None else [surface.normals]
    used = normal_reference_corners(surface) >= 0

    def worst(rebuild) -> np.ndarray:
        """The largest angle over the frames between the values and ``rebuild(k)`` (NaN: 0)."""
        out = np.zeros(surface.normals.shape[0])
        for k, v in zip(ks, values, strict=True):  # frames, not vertices
            out = np.maximum(out, np.nan_to_num(normal_angles(v, rebuild(k)), nan=0.0))
        return out

    rules = (RULE_ANGLE, RULE_AREA, RULE_AREA_ANGLE)
    errors = [worst(lambda k, r=r: _rule_normals(f[k], empty, r)) for r in rules]
    rule = np.full(surface.normals.shape[0], -1, dtype=np.int64)
    rule[~used] = RULE_ANGLE
    for r, err in zip(rules, errors, strict=True):
        rule[(rule < 0) & (err <= CUSTOM_NORMAL_DEGREES)] = r
    custom = rule < 0
    local = np.full(surface.normals.shape, np.nan)
    if custom.any():
        acc = sum(np.nan_to_num(local_normals(f[k], surface, v)) for k, v in zip(ks, values, strict=True))
        norm = np.linalg.norm(acc, axis=1)
        good = custom & (norm > 0)
        local[good] = acc[good] / norm[good, None]
        rows = np.flatnonzero(good)
        trial = dataclasses.replace(empty, normal_local=np.where(good[:, None], local, 0.0))
        err3 = np.zeros(surface.normals.shape[0])
        for k, v in zip(ks, values, strict=True):
            ang = np.nan_to_num(normal_angles(v[rows], _from_local(f[k], trial, rows)), nan=180.0)
            err3[rows] = np.maximum(err3[rows], ang)
        best = np.argmin(np.stack([*errors, np.where(good, err3, np.inf)]), axis=0)
        rule[custom] = np.array([RULE_ANGLE, RULE_AREA, RULE_AREA_ANGLE, RULE_LOCAL])[best[custom]]
        local[rule != RULE_LOCAL] = np.nan
    if (rule == RULE_ANGLE).all():
        return empty
    return dataclasses.replace(surface, normal_rule=rule, normal_local=local if (rule == RULE_LOCAL).any()
                               else None, normal_frames=given)


def frame_normals(surface: Surface, positions, k: int, moved: bool, vary: bool = False) -> np.ndarray | None:
    """The normals a writer writes for frame ``k`` at ``positions (N0, 3)``.

    Unchanged positions (``moved`` false) with the input's per-frame values (``normal_frames``): those,
    exactly. Otherwise, when the positions moved, the normals move with the mesh (``vary``) or follow
    a rule of their own (``normal_rule``), they are recomputed (:func:`recompute_normals`); else the
    input's values as read. ``None`` without normals.
    """
    if surface.normals is None:
        return None
    nf = surface.normal_frames
    if not moved and nf is not None and 0 <= k < nf.shape[0]:
        return nf[k]
    if moved or vary or surface.normal_rule is not None:
        return recompute_normals(positions, surface)
    return surface.normals


@dataclass(frozen=True)
class Animation:
    """A mesh animation: ``frames (F, N, 3) float64``, ``faces (M, 3) int64``, one name per frame.

    ``names`` are the input file names (basenames, e.g. ``"0001.obj"``), used when writing results;
    ``cleaning`` maps back to the input's vertex order (identity when nothing was cleaned); ``surface``
    is what the input carried besides positions (``None``: a plain triangle mesh, see :class:`Surface`);
    ``notices`` are one-line remarks the loader made (e.g. flipped quad diagonals it made consistent).
    """

    frames: np.ndarray
    faces: np.ndarray
    names: tuple[str, ...]
    cleaning: Cleaning | None = None
    surface: Surface | None = None
    notices: tuple[str, ...] = ()

    def __post_init__(self):
        frames = np.asarray(self.frames, dtype=np.float64)
        faces = np.asarray(self.faces, dtype=np.int64)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "names", tuple(self.names))
        validate_arrays(frames, faces, self.names)
        if self.cleaning is None:
            object.__setattr__(
                self, "cleaning", identity_cleaning(frames.shape[0], frames.shape[1], faces)
            )
        object.__setattr__(self, "notices", tuple(self.notices))

    @property
    def polygons(self) -> Surface:
        """The input's polygons (and attributes): ``surface``, or the triangles when there is none."""
        return self.surface if self.surface is not None else triangle_surface(self.cleaning.original_faces)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.frames.shape[1])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box ``(lo (3,), hi (3,))`` over every frame."""
        flat = self.frames.reshape(-1, 3)
        return flat.min(axis=0), flat.max(axis=0)

    def bbox_diagonal(self) -> float:
        lo, hi = self.bbox()
        return float(np.linalg.norm(hi - lo))


#: Largest coordinate magnitude accepted: the analysis takes squares, cross products and cubed norms
#: of positions and of their differences (curvature, torsion, KG error, Laplacian energies), which
#: overflow float64 (and print numpy warnings) for coordinates beyond about 1e75; 1e30 leaves room for
#: sums over billions of vertices and frames and is larger than any mesh's unit asks for.
MAX_COORDINATE = 1e30


def coordinate_problem(frames: np.ndarray) -> tuple[int, int, str] | None:
    """``(frame, vertex, what)`` (0-based) of the first non-finite coordinate, or of one beyond
    ``MAX_COORDINATE`` in magnitude, of ``frames (F, N, 3)``; ``None`` when every coordinate is usable.
    Reductions per frame only (no array of the frames' size is made)."""
    frames = np.asarray(frames)
    if frames.size == 0:
        return None
    hi, lo = frames.max(axis=(1, 2)), frames.min(axis=(1, 2))  # NaN propagates: compares False
    ok = (hi <= MAX_COORDINATE) & (lo >= -MAX_COORDINATE)
    if ok.all():
        return None
    f = int(np.flatnonzero(~ok)[0])
    row = frames[f]
    bad_v = ~((row <= MAX_COORDINATE) & (row >= -MAX_COORDINATE)).all(axis=1)
    v = int(np.flatnonzero(bad_v)[0])
    x = row[v][~((row[v] <= MAX_COORDINATE) & (row[v] >= -MAX_COORDINATE))][0]
    if not np.isfinite(x):
        return f, v, f"non-finite coordinate at vertex {v + 1}"
    return f, v, (
        f"coordinate {x:g} at vertex {v + 1} is beyond {MAX_COORDINATE:g} in magnitude (the analysis "
        "squares and cubes positions); rescale the mesh"
    )


def validate_arrays(frames: np.ndarray, faces: np.ndarray, names=None) -> None:
    """Check shapes, finiteness and face indices of in-memory arrays; raise ``SequenceError``."""
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise SequenceError(f"frames must have shape (F, N, 3), got {frames.shape}")
    if frames.shape[0] < 1 or frames.shape[1] < 1:
        raise SequenceError(f"frames must hold at least one frame and one vertex, got {frames.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise SequenceError(f"faces must have shape (M, 3), got {faces.shape}")
    if names is not None and len(names) != frames.shape[0]:
        raise SequenceError(f"{len(names)} frame names for {frames.shape[0]} frames")
    bad = coordinate_problem(frames)
    if bad is not None:
        f, _, what = bad
        where = f"{names[f]} (frame {f + 1})" if names is not None else f"frame {f + 1}"
        raise SequenceError(f"{where}: {what}")
    if faces.size and (faces.min() < 0 or faces.max() >= frames.shape[1]):
        raise SequenceError(
            f"faces index vertices 0..{int(faces.max())} but there are only {frames.shape[1]} vertices"
        )


def restore_input_order(frames: np.ndarray, cleaning: Cleaning, removed=None) -> np.ndarray:
    """Cleaned positions ``(F, N, 3)`` back in the input's vertex order: ``(F, n_original, 3)``.

    ``removed (F, U, 3)``: the removed vertices' positions in these frames (default: the cleaning's,
    for every frame; give the rows of a block of frames). ``cleaning`` needs only ``to_clean`` and
    ``n_original`` when ``removed`` is given (the encoder's fragment context has them)."""
    frames = np.asarray(frames, dtype=np.float64)
    to_clean = np.asarray(cleaning.to_clean)
    if frames.shape[1] == cleaning.n_original == to_clean.size and np.array_equal(
        to_clean, np.arange(to_clean.size)
    ):  # nothing welded, removed or renumbered: a copy (not a gather)
        return np.array(frames, dtype=np.float64, order="C", copy=True)
    keep = to_clean >= 0
    out = np.empty((frames.shape[0], cleaning.n_original, 3), dtype=np.float64)
    out[:, keep] = frames[:, to_clean[keep]]
    if (~keep).any():
        out[:, ~keep] = cleaning.removed_positions if removed is None else removed
    return out


def restore_input_field(values: np.ndarray, cleaning: Cleaning, fill: float = 0.0) -> np.ndarray:
    """A per-vertex field ``(..., N)`` on cleaned vertices back on input vertices ``(..., n_original)``."""
    values = np.asarray(values)
    keep = cleaning.to_clean >= 0
    out = np.full(values.shape[:-1] + (cleaning.n_original,), fill, dtype=values.dtype)
    out[..., keep] = values[..., cleaning.to_clean[keep]]
    return out


@dataclass(frozen=True, eq=False)
class FrameSource:
    """A sequence whose frames are read on demand.

    Attributes
    ----------
    read : callable ``(start, stop) -> (stop - start, N, 3) float array``
        Cleaned vertex positions of frames ``start..stop-1``. Called with increasing, possibly
        overlapping ranges; must return the same values for the same frame every time.
    n_frames : int
    faces : (M, 3) int64 array
        Cleaned faces (the fixed triangulation of every frame).
    names : tuple of str
        One name per frame.
    cleaning : Cleaning
        Map back to the input's vertices; ``removed_positions`` is ``(F, U, 3)``.
    surface : Surface or None
        What the input carried besides positions (stored once, see ``codec/attributes.py``).
    n_vertices : int
        Cleaned vertices (default: from the cleaning map or the faces).
    notices : tuple of str
        The loader's one-line remarks (as ``Animation.notices``).
    reader : picklable callable ``(start, stop) -> frames``, or None
        The same frames as ``read``, readable by another process that sees the input's storage (a
        worker job reads its own frames through it, ``exchange.load.StoredFrames``); None: only this
        process can read them (the frames are shipped to the jobs).
    """

    read: object
    n_frames: int
    faces: np.ndarray
    names: tuple
    cleaning: Cleaning | None = None
    surface: object = None
    n_vertices: int = field(default=0)
    notices: tuple = ()
    reader: object = None

    def __post_init__(self):
        faces = np.asarray(self.faces, dtype=np.int64)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "notices", tuple(self.notices))
        object.__setattr__(self, "names", tuple(self.names))
        F = int(self.n_frames)
        object.__setattr__(self, "n_frames", F)
        if F < 1:
            raise ParameterError(f"a frame source needs at least one frame, got {F}")
        if len(self.names) != F:
            raise SequenceError(f"{len(self.names)} frame names for {F} frames")
        if not self.n_vertices:
            n = int(faces.max()) + 1 if faces.size else 0
            if self.cleaning is not None:
                n = int(self.cleaning.to_clean.max()) + 1
            object.__setattr__(self, "n_vertices", n)
        if self.cleaning is None:
            object.__setattr__(self, "cleaning", identity_cleaning(F, self.n_vertices, faces))

    @classmethod
    def from_animation(cls, anim: Animation) -> FrameSource:
        """The frames of an in-memory animation (views, no copy)."""
        frames = anim.frames

        def read(start: int, stop: int) -> np.ndarray:
            return frames[start:stop]

        return cls(
            read, anim.n_frames, anim.faces, anim.names, anim.cleaning, anim.surface, anim.n_vertices,
            anim.notices,
        )

    @property
    def polygons(self) -> Surface:
        """The input's polygons (and attributes), as ``Animation.polygons``."""
        return self.surface if self.surface is not None else triangle_surface(self.cleaning.original_faces)

    def frames(self, start: int, stop: int) -> np.ndarray:
        """``read(start, stop)`` checked: shape ``(stop - start, N, 3)``, finite, float64."""
        return checked_frames(self.read(int(start), int(stop)), start, stop, self.n_vertices, self.names)


def checked_frames(X, start: int, stop: int, n_vertices: int, names) -> np.ndarray:
    """``X`` (frames ``start .. stop-1`` as read) as float64, checked: shape ``(stop - start, N, 3)``,
    finite (a ``SequenceError`` naming the frame otherwise); what ``FrameSource.frames`` and a worker
    reading its own frames (``FrameSource.reader``) check."""
    X = np.asarray(X, dtype=np.float64)
    if X.shape != (stop - start, n_vertices, 3):
        raise SequenceError(
            f"frame source returned shape {X.shape} for frames {start}..{stop - 1}, "
            f"expected {(stop - start, n_vertices, 3)}"
        )
    bad = coordinate_problem(X)
    if bad is not None:
        f = start + bad[0]
        raise SequenceError(f"{names[f]} (frame {f + 1}): {bad[2]}")
    return X
