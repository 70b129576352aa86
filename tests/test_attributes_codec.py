"""The ATTRIBUTES section (codec/attributes.py): round trips, precision, corruption, sizes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshlab_motion.codec import attributes as A
from meshlab_motion.codec.attributes import decode_surface, encode_surface, surface_info
from meshlab_motion.errors import BitstreamError, ParameterError
from meshlab_motion.sequence import Surface, recompute_normals, triangle_surface

ROOT = Path(__file__).resolve().parents[1]
BLENDER = ROOT / "tests" / "data"


# ----------------------------------------------------------------------------------------------------
# analytic surfaces
# ----------------------------------------------------------------------------------------------------


def quad_grid(nx: int, ny: int, islands: int = 3, slit: bool = True, warp: float = 0.03):
    """A quad grid ``nx x ny`` vertices with UVs in ``islands`` bands of face columns (seams between
    them) and, in the first band, a slit (a seam that does not cut the island off).

    UV indices are numbered in first-use order (as OBJ exporters write them); each band's UVs are an
    affine map of the vertex grid (rotated and scaled differently per band) plus a smooth warp.
    Returns ``(positions (N, 3), Surface)``.
    """
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    v = lambda a, b: a * ny + b  # noqa: E731
    quads = np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)], axis=-1).reshape(-1, 4)
    P = quads.shape[0]
    fx = np.repeat(np.arange(nx - 1), ny - 1)
    fy = np.tile(np.arange(ny - 1), nx - 1)
    band = np.minimum(fx * islands // (nx - 1), islands - 1)
    corners = quads.ravel()
    cband = np.repeat(band, 4)
    # a slit: corners of band-0 faces above the middle row get their own UVs along column 1..nx/6
    side = np.zeros(corners.size, dtype=np.int64)
    if slit:
        cfy = np.repeat(fy, 4)
        cvx = corners // ny
        slit_x = max(1, (nx - 1) // (2 * islands))
        side = ((cband == 0) & (cfy >= (ny - 1) // 2) & (cvx <= slit_x)).astype(np.int64)
    key = (corners * islands + cband) * 2 + side
    uniq, first, inv = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    uv_index = rank[inv]
    k = uniq[order]
    vert, rest = np.divmod(k, islands * 2)
    b, s = np.divmod(rest, 2)
    x, y = np.divmod(vert, ny)
    x, y = x / (nx - 1), y / (ny - 1)
    ang = 0.4 * b
    u = np.cos(ang) * x - np.sin(ang) * y + warp * np.sin(3 * y) + 1.3 * b + 0.02 * s
    w = np.sin(ang) * x + np.cos(ang) * y + warp * np.cos(2 * x)
    uv = np.stack([u, 0.7 * w], axis=1)
    gx, gy = np.divmod(np.arange(nx * ny), ny)
    pos = np.stack([gx, gy, np.sin(gx / (nx - 1) * 3) * np.cos(gy / (ny - 1) * 2)], axis=1).astype(float)
    return pos, Surface(face_sizes=np.full(P, 4), face_corners=corners, uv=uv, uv_index=uv_index)


def ngon_mesh():
    """Triangles, quads, a pentagon, a hexagon and a 16-gon around a cylinder cap, with flat and smooth
    normals, UVs missing on some corners, unused UVs, vertex colours with alpha, statements, materials,
    per-frame mtllib names and extras."""
    ring = 16
    n = 3 * ring + 1
    ang = 2 * np.pi * np.arange(ring) / ring
    pos = np.concatenate(
        [np.stack([np.cos(ang), np.sin(ang), np.full(ring, z)], 1) for z in (0.0, 1.0, 2.0)] + [[[0, 0, 2.5]]]
    )
    polys = []
    for r in range(2):  # two rings of quads
        for a in range(ring):
            b = (a + 1) % ring
            polys.append([r * ring + a, r * ring + b, (r + 1) * ring + b, (r + 1) * ring + a])
    polys.append(list(range(ring))[::-1])  # the bottom cap: one 16-gon
    top, apex = 2 * ring, n - 1
    for a in range(9):  # the top: 9 triangles to the apex, a pentagon, a hexagon
        polys.append([top + a, top + a + 1, apex])
    polys.append([top + 9, top + 10, top + 11, top + 12, apex])
    polys.append([top + 12, top + 13, top + 14, top + 15, top, apex])
    sizes = np.array([len(p) for p in polys])
    corners = np.concatenate(polys)
    C = corners.size
    rng = np.random.default_rng(7)
    # UVs: one per (vertex, quad ring) pair, the rest per corner; some corners without; 5 unused at the end
    group = np.minimum(np.repeat(np.arange(sizes.size), sizes) // ring, 2)
    _, uv_index = np.unique(corners * 3 + group, return_inverse=True)
    T = int(uv_index.max()) + 1 + 5
    uv = np.round(rng.random((T, 2)), 6)
    uv_index = uv_index.copy()
    uv_index[np.arange(C) % 11 == 3] = -1
    # normals: flat for the quads of ring 0 (one per polygon), smooth elsewhere (one per vertex)
    pol = np.repeat(np.arange(sizes.size), sizes)
    normal_index = np.where(pol < ring, pol, ring + corners)
    Q = ring + n
    normals = rng.normal(size=(Q, 3))
    colors = np.concatenate([rng.integers(0, 256, (n, 3)) / 255.0, rng.random((n, 1))], axis=1)
    statements = (
        (0, "o", "Creature"),
        (0, "g", "body"),
        (0, "s", "0"),
        (0, "usemtl", "Cloth"),
        (ring, "s", "1"),
        (2 * ring, "usemtl", "Skin"),
        (2 * ring + 1, "g", "cap top"),
        (sizes.size, "shade", "smooth"),
    )
    mtl = b"newmtl Cloth\nKd 0.1 0.2 0.6\n\nnewmtl Skin\nmap_Kd textures/skin.png\n"
    F = 12
    mtllib = tuple((f"{f + 1:04d}.mtl",) for f in range(F))
    materials = {f"{f + 1:04d}.mtl": mtl for f in range(F)}
    materials["0007.mtl"] = mtl + b"# frame 7 differs\n"
    surf = Surface(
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
        extras={"fps": 24, "prim": "/World/Creature", "start": 1, "names": ["a", "é"]},
    )
    return pos, surf, F


def roundtrip(surface, n_original, n_frames=1, **kw):
    buf = encode_surface(surface, n_original, **kw)
    return buf, decode_surface(buf, surface.triangles()[0], n_original, n_frames)


def uv_error(a, b):
    """Largest UV change per axis, as a fraction of the axis' range."""
    rng = a.max(axis=0) - a.min(axis=0)
    return (np.abs(a - b).max(axis=0) / rng).max()


# ----------------------------------------------------------------------------------------------------
# plain meshes: nothing stored
# ----------------------------------------------------------------------------------------------------


def test_plain_triangle_mesh_is_an_empty_section():
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    assert encode_surface(None, 4) == b""
    assert encode_surface(triangle_surface(faces), 4) == b""
    assert decode_surface(b"", faces, 4, 3) is None
    parts = ("sizes", "uv", "uv_index", "normal_index", "normal_rules", "colors", "text")
    assert surface_info(b"") == {"total": 0, "empty": True, "bytes": dict.fromkeys(parts, 0)}


def test_triangles_with_extras_only_store_the_text():
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    s = Surface(face_sizes=[3, 3], face_corners=faces.ravel(), extras={"fps": 30})
    buf, d = roundtrip(s, 4)
    assert 0 < len(buf) < 40
    assert d.extras == {"fps": 30} and d.is_triangles and np.array_equal(d.face_corners, faces.ravel())
    assert surface_info(buf)["bytes"]["sizes"] == 0


# ----------------------------------------------------------------------------------------------------
# round trips
# ----------------------------------------------------------------------------------------------------


def test_quad_grid_with_seams_and_islands_round_trips_within_the_uv_precision():
    pos, s = quad_grid(30, 24)
    buf, d = roundtrip(s, pos.shape[0])
    assert np.array_equal(d.face_sizes, s.face_sizes) and np.array_equal(d.face_corners, s.face_corners)
    assert np.array_equal(d.uv_index, s.uv_index)
    assert d.uv.shape == s.uv.shape
    err = uv_error(s.uv, d.uv)
    assert 0 < err <= (1 / 8192) * (1 + 1e-9)
    assert d.normals is None and d.colors is None and d.statements == () and d.mtllib == ()
    info = surface_info(buf)
    assert info["uv_mode"] == "quantized" and info["uv_levels"] == 4096 and info["uv_count"] == s.uv.shape[0]
    assert sum(info["bytes"].values()) < info["total"]


def test_three_islands_and_a_slit_are_what_the_fixture_says():
    _, s = quad_grid(30, 24)
    sched = A.uv_schedule(s.face_sizes, s.uv_index, s.uv.shape[0])
    # three seed triangles of 3 UVs each (one per island): the slit does not cut band 0 off
    assert sched["chain"].size == 9
    n_vertices = 30 * 24
    assert s.uv.shape[0] > n_vertices + 2 * 23  # seams between bands and the slit duplicate UVs


@pytest.mark.parametrize("precision", [2, 1000, 8192, 100000])
def test_uv_precision_bounds_the_error(precision):
    pos, s = quad_grid(20, 17)
    _, d = roundtrip(s, pos.shape[0], uv_precision=precision)
    assert uv_error(s.uv, d.uv) <= (1 / precision) * (1 + 1e-9)


def test_exact_uvs_are_bit_exact_float32_for_arbitrary_values():
    pos, s = quad_grid(20, 17)
    buf, d = roundtrip(s, pos.shape[0], exact=True)
    assert surface_info(buf)["uv_mode"] == "float32"
    assert np.array_equal(d.uv, s.uv.astype(np.float32).astype(np.float64))
    assert np.array_equal(d.uv_index, s.uv_index)


def test_exact_uvs_of_decimal_text_are_bit_exact_float64_negative_zero_included():
    pos, s0 = quad_grid(20, 17)
    uv = np.round(s0.uv, 6)
    uv[3] = [-0.0, 0.0]
    uv[5] = [0.0, -0.0]
    s = Surface(s0.face_sizes, s0.face_corners, uv=uv, uv_index=s0.uv_index)
    buf, d = roundtrip(s, pos.shape[0], exact=True)
    assert surface_info(buf)["uv_mode"] == "decimal"
    assert np.array_equal(d.uv.view(np.int64), uv.view(np.int64))  # bits, so -0.0 counts


def test_non_finite_uvs_are_kept_exactly_even_when_quantizing():
    pos, s0 = quad_grid(12, 9)
    uv = s0.uv.copy()
    uv[2] = [np.nan, np.inf]
    s = Surface(s0.face_sizes, s0.face_corners, uv=uv, uv_index=s0.uv_index)
    buf, d = roundtrip(s, pos.shape[0])
    assert surface_info(buf)["uv_mode"] == "float32"
    assert np.array_equal(d.uv.astype(np.float32).view(np.int32), uv.astype(np.float32).view(np.int32))


def test_ngons_mixed_sizes_missing_uvs_normals_colours_statements_materials_extras():
    pos, s, F = ngon_mesh()
    assert set(s.size_counts()) == {3, 4, 5, 6, 16}
    buf, d = roundtrip(s, pos.shape[0], n_frames=F)
    assert np.array_equal(d.face_sizes, s.face_sizes) and np.array_equal(d.face_corners, s.face_corners)
    assert np.array_equal(d.uv_index, s.uv_index) and (d.uv_index == -1).any()
    assert uv_error(s.uv, d.uv) <= 1 / 8192 * (1 + 1e-9)
    assert d.uv.shape == s.uv.shape  # unused UVs kept
    assert np.array_equal(d.normal_index, s.normal_index)
    assert d.normals.shape == s.normals.shape and not d.normals.any()  # values are recomputed, not stored
    assert np.allclose(recompute_normals(pos, d), recompute_normals(pos, s))
    # colours are always kept: 8-bit RGB beside a float alpha are stored as float32 values
    assert np.abs(d.colors - s.colors).max() <= 1e-7
    assert d.statements == s.statements and d.mtllib == s.mtllib and d.extras == s.extras
    assert d.materials == s.materials and list(d.materials) == list(s.materials)
    info = surface_info(buf)
    assert info["statements"] == len(s.statements) and info["materials"] == 12 and info["mtllib_frames"] == F
    assert info["color_channels"] == 4 and info["normal_count"] == s.normals.shape[0]
    assert info["polygon_sizes"] == s.size_counts()
    # identical .mtl contents are stored once: 12 frames cost little more than 2 distinct libraries
    two = Surface(**{**_fields(s), "mtllib": s.mtllib[:1], "materials": dict(list(s.materials.items())[:1])})
    one_frame = len(encode_surface(two, pos.shape[0]))
    assert len(buf) - one_frame < 60


def _fields(s: Surface) -> dict:
    return {k: getattr(s, k) for k in s.__dataclass_fields__}


def test_exact_colours_and_out_of_range_colours_are_lossless():
    pos, s, F = ngon_mesh()
    _, d = roundtrip(s, pos.shape[0], n_frames=F, exact=True)
    assert np.array_equal(d.colors, s.colors.astype(np.float32).astype(np.float64)) or np.array_equal(
        d.colors, s.colors
    )
    wild = s.colors.copy()
    wild[0, 0] = 1.5
    s2 = Surface(**{**_fields(s), "colors": wild})
    buf, d2 = roundtrip(s2, pos.shape[0], n_frames=F)
    assert surface_info(buf)["color_mode"] in ("decimal", "float32")
    assert np.array_equal(d2.colors.astype(np.float32), wild.astype(np.float32))


@pytest.mark.parametrize("layout", ["per_vertex", "permuted", "shared_mtllib", "mtllib_lists"])
def test_index_layouts_and_mtllib_modes(layout):
    pos, s, F = ngon_mesh()
    kw = _fields(s)
    n = pos.shape[0]
    if layout == "per_vertex":  # uv index = vertex index (how some exporters number vt)
        kw.update(uv=np.round(np.random.default_rng(1).random((n, 2)), 4), uv_index=s.face_corners)
    elif layout == "permuted":
        perm = np.random.default_rng(2).permutation(s.uv.shape[0])
        kw.update(uv=s.uv[np.argsort(perm)], uv_index=np.where(s.uv_index >= 0, perm[s.uv_index], -1))
    elif layout == "shared_mtllib":
        kw.update(mtllib=(("anim.mtl", "extra.mtl"),) * F)
    else:
        kw.update(mtllib=tuple((f"a{f}.mtl",) * (f % 3) for f in range(F)))
    s2 = Surface(**kw)
    buf, d = roundtrip(s2, n, n_frames=F)
    assert np.array_equal(d.uv_index, s2.uv_index) and d.mtllib == s2.mtllib
    assert uv_error(s2.uv, d.uv) <= 1 / 8192 * (1 + 1e-9)


@pytest.mark.parametrize(
    "case", ["no_polygons", "no_uv_values", "one_uv", "normals_unused", "empty_mtllib", "colours_only"]
)
def test_degenerate_surfaces_round_trip(case):
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(3)
    colors = rng.integers(0, 256, (4, 3)) / 255.0
    none = np.zeros(0, dtype=np.int64)
    s, faces, F = {
        "no_polygons": (Surface(none, none, colors=colors, statements=((0, "o", "x"),)), np.zeros((0, 3)), 1),
        "no_uv_values": (Surface([3, 3], tri.ravel(), uv=np.zeros((0, 2)), uv_index=np.full(6, -1)), tri, 1),
        "one_uv": (Surface([3, 3], tri.ravel(), uv=[[0.25, 0.5]], uv_index=np.zeros(6)), tri, 1),
        "normals_unused": (
            Surface([3, 3], tri.ravel(), normals=np.ones((2, 3)), normal_index=np.full(6, -1)),
            tri,
            1,
        ),
        "empty_mtllib": (Surface([3, 3], tri.ravel(), mtllib=((),) * 5), tri, 5),
        "colours_only": (Surface([3, 3], tri.ravel(), colors=colors), tri, 1),
    }[case]
    for exact in (False, True):
        buf = encode_surface(s, 4, exact=exact)
        d = decode_surface(buf, faces, 4, F)
        assert np.array_equal(d.face_corners, s.face_corners) and np.array_equal(d.face_sizes, s.face_sizes)
        for name in ("uv", "uv_index", "normal_index", "colors"):
            a, b = getattr(s, name), getattr(d, name)
            assert (a is None and b is None) or np.array_equal(a, b), name
        assert d.statements == s.statements and d.mtllib == s.mtllib


def test_encoding_is_deterministic():
    pos, s, F = ngon_mesh()
    a = encode_surface(s, pos.shape[0])
    b = encode_surface(Surface(**_fields(s)), pos.shape[0])
    assert a == b == encode_surface(s, pos.shape[0])
    pos, g = quad_grid(25, 21)
    assert encode_surface(g, pos.shape[0], exact=True) == encode_surface(g, pos.shape[0], exact=True)


def test_uv_schedule_predicts_every_uv_from_earlier_ones_only():
    pos, s = quad_grid(18, 15)
    T = s.uv.shape[0]
    sched = A.uv_schedule(s.face_sizes, s.uv_index, T)
    when = np.full(T, -1)
    when[sched["chain"]] = 0
    for L, layer in enumerate(sched["layers"], start=1):
        assert (when[layer["c"]] == -1).all()
        for key in ("a", "b", "o"):
            assert (when[layer[key]] >= 0).all() and (when[layer[key]] < L).all()
        assert (when[layer["ma"]] >= 0).all() and (when[layer["mb"]] >= 0).all()
        when[layer["c"]] = L
    assert (when >= 0).all()


# ----------------------------------------------------------------------------------------------------
# bad calls and bad bytes
# ----------------------------------------------------------------------------------------------------


def test_bad_calls_raise_parameter_error():
    pos, s, F = ngon_mesh()
    n = pos.shape[0]
    with pytest.raises(ParameterError, match="uv_precision"):
        encode_surface(s, n, uv_precision=1)
    with pytest.raises(ParameterError, match="colors must have shape"):
        encode_surface(s, n + 1)
    with pytest.raises(ParameterError, match="extras are not JSON"):
        encode_surface(Surface(**{**_fields(s), "extras": {"x": object()}}), n)
    with pytest.raises(ParameterError, match="statement"):
        encode_surface(Surface(**{**_fields(s), "statements": ((10**6, "g", "x"),)}), n)
    with pytest.raises(ParameterError, match="corners index vertices"):
        encode_surface(Surface(**{**_fields(s), "colors": None}), n - 1)
    tri = s.triangles()[0]
    assert encode_surface(s, n, original_faces=tri, n_frames=F) == encode_surface(s, n)
    with pytest.raises(ParameterError, match="do not fan-triangulate"):
        encode_surface(s, n, original_faces=tri[::-1])
    with pytest.raises(ParameterError, match="mtllib has 12 entries for 11 frames"):
        encode_surface(s, n, n_frames=F - 1)


def test_counts_that_do_not_match_the_header_raise():
    pos, s, F = ngon_mesh()
    n = pos.shape[0]
    buf = encode_surface(s, n)
    tri = s.triangles()[0]
    with pytest.raises(BitstreamError, match="fan triangles"):
        decode_surface(buf, tri[:-1], n, F)
    with pytest.raises(BitstreamError, match="mtllib names for 12 frames"):
        decode_surface(buf, tri, n, F + 1)
    with pytest.raises(BitstreamError, match="colours for"):
        decode_surface(buf, np.minimum(tri, n), n + 1, F)


def _sections():
    pos, s, F = ngon_mesh()
    pg, g = quad_grid(14, 11)
    return [
        (encode_surface(s, pos.shape[0]), s.triangles()[0], pos.shape[0], F),
        (encode_surface(g, pg.shape[0], exact=True), g.triangles()[0], pg.shape[0], 1),
    ]


def test_every_truncation_raises_bitstream_error():
    for buf, tri, n, F in _sections():
        for cut in range(len(buf)):
            with pytest.raises(BitstreamError, match="attributes section"):
                decode_surface(buf[:cut] or b"\x01", tri, n, F)
        with pytest.raises(BitstreamError, match="trailing bytes"):
            decode_surface(buf + b"\x00", tri, n, F)


def test_bit_flips_raise_bitstream_error_or_decode_never_crash():
    rng = np.random.default_rng(0)
    raised = 0
    for buf, tri, n, F in _sections():
        positions = np.unique(np.r_[np.arange(min(len(buf), 64)), rng.integers(0, len(buf), 300)])
        for p in positions:
            bad = bytearray(buf)
            bad[p] ^= 1 << int(rng.integers(8))
            try:
                out = decode_surface(bytes(bad), tri, n, F)
            except BitstreamError as exc:
                assert str(exc).startswith("attributes section")
                raised += 1
            else:
                assert isinstance(out, Surface)
    assert raised > 50


def test_forged_counts_are_checked_before_allocating():
    pos, s = quad_grid(8, 6)
    buf = bytearray(encode_surface(s, pos.shape[0]))
    parts_at = 1 + len(A.write_uvarints([s.n_polygons, s.face_corners.size]))
    forged = bytes(buf[:parts_at]) + bytes([9])  # 9 parts: more than there are part ids
    with pytest.raises(BitstreamError, match="implausible part count"):
        decode_surface(forged + bytes(buf[parts_at + 1 :]), s.triangles()[0], pos.shape[0], 1)
    big = A._varint(A.MAX_VALUES + 1)
    body = bytes([A.LAYOUT_1]) + A._varint(s.n_polygons, s.face_corners.size, 3)
    body += bytes([A.PART_SIZES]) + A._blob(A._encode_sizes(s.face_sizes))
    body += bytes([A.PART_UV_INDEX]) + A._blob(big)
    body += bytes([A.PART_UV]) + A._blob(big)
    with pytest.raises(BitstreamError, match="implausible UV count"):
        decode_surface(body, s.triangles()[0], pos.shape[0], 1)


# ----------------------------------------------------------------------------------------------------
# sizes
# ----------------------------------------------------------------------------------------------------


def test_bytes_on_a_10k_vertex_quad_grid():
    """A 100 x 100 vertex quad grid with 3 UV islands, seams and a slit: measured bytes per vertex.

    Measured on h-attrs 272c5c7: 0.31 bytes/vertex for the 10217 UVs quantized to 1/8192 of the range,
    0.03 for the UV indices, 10 bytes for the polygon sizes; exact (float32) UVs 2.09 bytes/vertex, and
    1.03 when they are 6-digit decimals (decimal mode, bit-exact float64).
    """
    pos, s = quad_grid(100, 100)
    N = pos.shape[0]
    q = surface_info(encode_surface(s, N))
    e = surface_info(encode_surface(s, N, exact=True))
    assert q["bytes"]["uv"] / N < 0.6
    assert q["bytes"]["uv_index"] / N < 0.05
    assert q["bytes"]["sizes"] < 16
    assert e["bytes"]["uv"] / N < 3.0
    assert q["bytes"]["uv"] < 0.35 * e["bytes"]["uv"]
    s6 = Surface(s.face_sizes, s.face_corners, uv=np.round(s.uv, 6), uv_index=s.uv_index)
    d = surface_info(encode_surface(s6, N, exact=True))
    assert d["uv_mode"] == "decimal" and d["bytes"]["uv"] < 0.7 * e["bytes"]["uv"]


# ----------------------------------------------------------------------------------------------------
# Blender's exports (committed by the fixtures branch: tests/data/blender-*)
# ----------------------------------------------------------------------------------------------------


def obj_surface(path: Path) -> tuple[np.ndarray, Surface]:
    """A minimal reader of one OBJ frame's ``v``/``vt``/``vn``/``f``/``o``/``g``/``s``/``usemtl`` lines
    (for these tests only; the project's loader is ``exchange.obj``)."""
    v, vt, vn, col, sizes, cv, ct, cn, st, mtl = [], [], [], [], [], [], [], [], [], []
    for line in path.read_text(encoding="utf-8").splitlines():
        p = line.split()
        if not p or p[0].startswith("#"):
            continue
        if p[0] == "v":
            v.append([float(x) for x in p[1:4]])
            if len(p) > 4:
                col.append([float(x) for x in p[4:]])
        elif p[0] == "vt":
            vt.append([float(x) for x in p[1:3]])
        elif p[0] == "vn":
            vn.append([float(x) for x in p[1:4]])
        elif p[0] == "f":
            sizes.append(len(p) - 1)
            for tok in p[1:]:
                a = (tok.split("/") + ["", ""])[:3]
                cv.append(int(a[0]) - 1)
                ct.append(int(a[1]) - 1 if a[1] else -1)
                cn.append(int(a[2]) - 1 if a[2] else -1)
        elif p[0] in ("o", "g", "s", "usemtl"):
            st.append((len(sizes), p[0], " ".join(p[1:])))
        elif p[0] == "mtllib":
            mtl.append(" ".join(p[1:]))
    surf = Surface(
        face_sizes=sizes,
        face_corners=cv,
        uv=np.asarray(vt).reshape(-1, 2) if vt else None,
        uv_index=ct if vt else None,
        normals=np.asarray(vn).reshape(-1, 3) if vn else None,
        normal_index=cn if vn else None,
        colors=np.asarray(col) if col else None,
        statements=tuple(st),
        mtllib=(tuple(mtl),),
    )
    return np.asarray(v), surf


@pytest.mark.parametrize("fixture", ["blender-quads", "blender-tris", "blender-vcolor"])
def test_blender_exports_round_trip(fixture):
    folder = BLENDER / fixture
    if not folder.is_dir():
        pytest.skip(f"Blender fixtures not present at {folder} (committed on the fixtures branch)")
    pos, s = obj_surface(sorted(folder.glob("*.obj"))[0])
    n = pos.shape[0]
    for exact in (False, True):
        buf, d = roundtrip(s, n, exact=exact)
        assert np.array_equal(d.face_corners, s.face_corners) and np.array_equal(d.face_sizes, s.face_sizes)
        assert np.array_equal(d.uv_index, s.uv_index) and np.array_equal(d.normal_index, s.normal_index)
        assert d.statements == s.statements and d.mtllib == s.mtllib
        if exact:
            assert np.array_equal(d.uv, s.uv)  # Blender writes 6-digit decimals: bit-exact float64
            if s.colors is not None:
                assert np.array_equal(d.colors, s.colors)
        else:
            assert uv_error(s.uv, d.uv) <= 1 / 8192 * (1 + 1e-9)
