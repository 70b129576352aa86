"""PLY writer proven by reading back with pymeshlab; OFF/PLY frame sets read through pymeshlab."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_motion import clean, exchange, summary
from meshlab_motion.errors import ParameterError, SequenceError

try:  # the tests folder is not a package (pytest puts it on sys.path)
    from test_io import animate, octahedron
except ImportError:  # pragma: no cover - if tests/ becomes a package
    from tests.test_io import animate, octahedron

pymeshlab = pytest.importorskip("pymeshlab")


def read_ply_with_pymeshlab(path):
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    return ms, ms.current_mesh()  # the MeshSet must outlive the mesh


def read_ply_properties(path):
    """A tiny independent reader of our binary PLY vertex block (name -> array)."""
    data = path.read_bytes()
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode().splitlines()
    assert lines[1] == "format binary_little_endian 1.0"
    n = int(next(x for x in lines if x.startswith("element vertex")).split()[-1])
    types = {"double": "<f8", "float": "<f4", "uchar": "u1"}
    props = []
    for x in lines:
        if x.startswith("element face"):
            break
        if x.startswith("property "):
            _, t, name = x.split()
            props.append((name, types[t]))
    return np.frombuffer(body, dtype=props, count=n)


def test_ply_quality_colors_and_extra_round_trip(tmp_path):
    v, f = octahedron()
    v = v * 1.123456789 + 0.1
    q = np.linspace(-1.5, 2.5, 6)
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30], [1, 2, 3], [200, 100, 50]])
    path = tmp_path / "frame.ply"
    extra = {"torsion": q * 2, "seg": q * 0}
    exchange.write_ply(path, v, f, quality=q, colors=colors.astype(np.uint8), extra=extra)
    _ms, m = read_ply_with_pymeshlab(path)
    np.testing.assert_array_equal(m.vertex_matrix(), v)  # doubles: exact
    np.testing.assert_array_equal(m.face_matrix(), f)
    assert m.has_vertex_scalar() and m.has_vertex_color()
    np.testing.assert_allclose(m.vertex_scalar_array(), q, rtol=1e-6)
    np.testing.assert_array_equal(np.rint(m.vertex_color_matrix()[:, :3] * 255), colors)
    props = read_ply_properties(path)
    np.testing.assert_allclose(props["torsion"], q * 2, rtol=1e-6)
    np.testing.assert_array_equal(props["seg"], 0)
    assert not [p for p in tmp_path.iterdir() if p.name != "frame.ply"]


def test_ply_float_colors_and_geometry_only(tmp_path):
    v, f = octahedron()
    exchange.write_ply(tmp_path / "a.ply", v, f, colors=np.full((6, 4), 0.5))
    _ms, m = read_ply_with_pymeshlab(tmp_path / "a.ply")
    np.testing.assert_allclose(m.vertex_color_matrix(), 128 / 255, atol=1e-6)
    exchange.write_ply(tmp_path / "b.ply", v, f)
    _ms, m = read_ply_with_pymeshlab(tmp_path / "b.ply")
    assert m.vertex_number() == 6 and m.face_number() == 8


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"quality": np.zeros(5)}, r"quality must have shape \(6,\)"),
        ({"colors": np.zeros((6, 2))}, "colors must have shape"),
        ({"colors": np.full((6, 3), 2.0)}, r"float colors must lie in \[0, 1\]"),
        ({"colors": np.full((6, 3), 300)}, "integer colors must lie in 0..255"),
        ({"extra": {"quality": np.zeros(6)}}, "not a valid, free PLY property name"),
        ({"extra": {"bad name": np.zeros(6)}}, "not a valid, free PLY property name"),
        ({"extra": {"k": np.zeros(4)}}, r"extra property 'k' must have shape \(6,\)"),
    ],
)
def test_ply_rejects_bad_fields(tmp_path, kwargs, match):
    v, f = octahedron()
    with pytest.raises(ParameterError, match=match):
        exchange.write_ply(tmp_path / "x.ply", v, f, **kwargs)
    assert not list(tmp_path.iterdir())


def test_ply_frame_set_loads_through_pymeshlab(tmp_path):
    v, f = octahedron()
    frames = animate(v, 4)
    for k in range(4):
        exchange.write_ply(tmp_path / f"f{k + 1}.ply", frames[k], f)
    anim = exchange.load_sequence(tmp_path)
    assert anim.names == ("f1.ply", "f2.ply", "f3.ply", "f4.ply")
    np.testing.assert_array_equal(anim.frames, frames)
    np.testing.assert_array_equal(anim.faces, f)


def write_off(path, v, f):
    lines = ["OFF", f"{len(v)} {len(f)} 0"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"3 {a} {b} {c}" for a, b, c in f.tolist()]
    path.write_text("\n".join(lines) + "\n")


def test_off_frame_set_and_connectivity_check(tmp_path):
    v, f = octahedron()
    frames = animate(v, 3)
    for k in range(3):
        write_off(tmp_path / f"p-{k + 1:02d}.off", frames[k], f)
    anim = exchange.load_sequence(tmp_path)
    np.testing.assert_allclose(anim.frames, frames)
    np.testing.assert_array_equal(anim.faces, f)
    g = f.copy()
    g[[2, 3]] = g[[3, 2]]
    write_off(tmp_path / "p-02.off", frames[1], g)
    with pytest.raises(SequenceError, match=r"^p-02\.off \(frame 2\): connectivity differs from p-01\.off"):
        exchange.load_sequence(tmp_path)


def test_garbled_and_empty_off(tmp_path):
    v, f = octahedron()
    write_off(tmp_path / "1.off", v, f)
    (tmp_path / "2.off").write_text("OFF\nthis is not a mesh\n")
    with pytest.raises(SequenceError, match=r"^2\.off \(frame 2\): "):
        exchange.load_sequence(tmp_path)
    (tmp_path / "2.off").write_text("")
    with pytest.raises(SequenceError, match=r"^2\.off \(frame 2\): empty file$"):
        exchange.load_sequence(tmp_path)


def test_off_quad_is_read_as_a_polygon(tmp_path):
    v, f = octahedron()
    write_off(tmp_path / "1.off", v, f)
    text = (tmp_path / "1.off").read_text().replace("3 0 2 4\n", "4 0 2 4 1\n")
    (tmp_path / "1.off").write_text(text)
    anim = exchange.load_sequence(tmp_path)
    assert anim.polygons.size_counts() == {3: 7, 4: 1}
    np.testing.assert_array_equal(anim.polygons.face_corners[:4], [0, 2, 4, 1])
    _ms, m = read_ply_with_pymeshlab(tmp_path / "1.off")  # pymeshlab triangulates the quad: 9 triangles
    assert m.face_number() == anim.n_faces == 9
    np.testing.assert_array_equal(m.vertex_matrix(), anim.frames[0])


def test_our_cleaning_agrees_with_pymeshlab_filters_on_a_static_mesh(tmp_path):
    """When every frame is the same, welding in all frames equals pymeshlab's per-mesh cleaning."""
    try:
        from test_io import messy
    except ImportError:  # pragma: no cover
        from tests.test_io import messy
    frames, faces = messy()
    static = np.repeat(frames[:1], 3, axis=0)
    static[:, 7] = static[:, 2]  # now vertex 7 coincides with vertex 2 in every frame too
    cf, cfaces, c = clean.clean_sequence(static, faces)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(static[0], faces.astype(np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    assert (m.vertex_number(), m.face_number()) == (cf.shape[1], cfaces.shape[0])
    ours = {tuple(sorted(map(tuple, np.round(cf[0][t], 9).tolist()))) for t in cfaces}
    theirs = {tuple(sorted(map(tuple, np.round(m.vertex_matrix()[t], 9).tolist()))) for t in m.face_matrix()}
    assert ours == theirs


def test_mesh_topology_pinch_and_agreement_with_pymeshlab():
    v, f = octahedron()
    t = summary.mesh_topology(f)
    assert t == {"connected_components": 1, "boundary_edges": 0, "non_manifold_edges": 0,
                 "non_manifold_vertices": 0, "euler_characteristic": 2, "closed": True, "two_manifold": True}
    # two octahedra sharing one vertex: a pinch point; a third face on an edge: a non-manifold edge
    g = np.concatenate([f, f + 5])  # vertex 5 of the first is vertex 0 of the second
    t = summary.mesh_topology(g)
    assert t["non_manifold_vertices"] == 1 and t["connected_components"] == 1 and t["closed"]
    h = np.concatenate([f, [[0, 2, 6]]])
    t = summary.mesh_topology(h, 7)
    assert t["non_manifold_edges"] == 1 and t["boundary_edges"] == 2
    ms = pymeshlab.MeshSet()
    verts = np.concatenate([v, v[1:] + [0, 0, -2]])  # 11 vertices: the second shares vertex 5
    ms.add_mesh(pymeshlab.Mesh(verts, g.astype(np.int32)))
    pm = ms.get_topological_measures()
    assert pm["non_two_manifold_vertices"] == 1  # (pymeshlab counts face-connected components: 2)
    assert pm["boundary_edges"] == 0
