"""OBJ attributes, read and written: texture coordinates, normals, colours, corner forms, statements."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from meshlab_motion import exchange
from meshlab_motion.errors import DroppedDataWarning, SequenceError
from meshlab_motion.exchange.obj import read_obj_frame

SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_texture_coordinates_with_one_two_and_three_values(tmp_path):
    m = read_obj_frame(
        write(tmp_path / "a.obj", SQUARE + "vt 0.25\nvt 0.5 0.75\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3 4/4\n")
    )
    # 'vt u' means v = 0: the slow path (mixed counts) fills it
    np.testing.assert_array_equal(m.uv, [[0.25, 0], [0.5, 0.75], [1, 0], [0, 1]])
    np.testing.assert_array_equal(m.uv_index, [0, 1, 2, 3])
    m = read_obj_frame(
        write(tmp_path / "b.obj", SQUARE + "vt 0 0 0\nvt 1 0 0\nvt 1 1 0\nvt 0 1 0\nf 1/1 2/2 3/3 4/4\n")
    )
    assert m.lost == []  # w = 0 is the default: nothing lost
    m = read_obj_frame(
        write(tmp_path / "c.obj", SQUARE + "vt 0 0 0.5\nvt 1 0 0\nvt 1 1 0\nvt 0 1 0\nf 1/1 2/2 3/3 4/4\n")
    )
    assert m.lost == ["the third texture coordinate (w of 'vt u v w')"]
    with pytest.warns(DroppedDataWarning, match=r"not kept: the third texture coordinate .* \(first: c\.obj"):
        exchange.load_sequence(tmp_path / "c.obj")


def test_relative_indices_for_vertices_uvs_and_normals(tmp_path):
    text = SQUARE + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nf -4/-4/-1 -3/-3/-1 -2/-2/-1 -1/-1/-1\n"
    text += "v 2 0 0\nvt 2 0\nf 2/2/1 -1/-1/-1 3/3/1\n"
    m = read_obj_frame(write(tmp_path / "a.obj", text))
    np.testing.assert_array_equal(m.face_sizes, [4, 3])
    np.testing.assert_array_equal(m.face_corners, [0, 1, 2, 3, 1, 4, 2])
    np.testing.assert_array_equal(m.uv_index, [0, 1, 2, 3, 1, 4, 2])
    np.testing.assert_array_equal(m.normal_index, 0)
    # frames whose face lines are byte-identical but relative: parsed again (v lines may have moved)
    write(tmp_path / "b.obj", text)
    anim = exchange.load_sequence([tmp_path / "a.obj", tmp_path / "b.obj"])
    np.testing.assert_array_equal(anim.polygons.face_corners, m.face_corners)


@pytest.mark.parametrize(
    ("face", "match"),
    [
        (
            "f 1/1 2/5 3/3",
            r"face 1 \(line 10\) refers to texture coordinate 5 but the file has 4 texture coordinates",
        ),
        ("f 1//2 2//1 3//1", r"face 1 \(line 10\) refers to normal 2 but the file has 1 normals"),
        ("f 1/0 2/1 3/1", r"face 1 \(line 10\) uses texture coordinate index 0"),
        ("f 1/1 2 3/3", r"face 1 \(line 10\) mixes corner forms .*: 'f 1/1 2 3/3'"),
        ("f 1/1/1/1 2 3", r"cannot parse face 1 \(line 10\)"),
        ("f 1/x 2/1 3/1", r"cannot parse face 1 \(line 10\)"),
    ],
)
def test_bad_corner_indices_are_named(tmp_path, face, match):
    text = SQUARE + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n" + "vn 0 0 1\n" + face + "\n"
    with pytest.raises(SequenceError, match=r"^a\.obj \(frame 1\): " + match):
        exchange.load_sequence(write(tmp_path / "a.obj", text), frames=1)


def test_lines_without_values_are_errors(tmp_path):
    with pytest.raises(SequenceError, match=r"^a\.obj: 'vt' line without values \(line 5\)"):
        read_obj_frame(write(tmp_path / "a.obj", SQUARE + "vt\nf 1 2 3\n"))
    with pytest.raises(SequenceError, match=r"cannot parse normal 1 \(line 5\): 'vn 0 x 1'"):
        read_obj_frame(write(tmp_path / "b.obj", SQUARE + "vn 0 x 1\nf 1//1 2//1 3//1\n"))


def test_vertex_colours_round_trip(tmp_path):
    colors = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.25, 0.5, 0.125]])
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    text = "".join(
        f"v {x!r} {y!r} {z!r} {r!r} {g!r} {b!r}\n"
        for (x, y, z), (r, g, b) in zip(v.tolist(), colors.tolist(), strict=True)
    )
    for k in range(2):
        write(tmp_path / "in" / f"{k}.obj", text + "f 1 2 3 4\n")
    anim = exchange.load_sequence(tmp_path / "in")
    np.testing.assert_array_equal(anim.polygons.colors, colors)
    exchange.write_sequence(tmp_path / "out", anim)
    assert (tmp_path / "out" / "0.obj").read_text().splitlines()[3] == "v 0 1 0 0.25 0.5 0.125"
    back = exchange.load_sequence(tmp_path / "out")
    np.testing.assert_array_equal(back.polygons.colors, colors)
    # 0..255 colours are scaled (a notice); colours on some vertices only are dropped (a warning)
    write(tmp_path / "b" / "1.obj", "v 0 0 0 255 0 0\nv 1 0 0 0 255 0\nv 1 1 0 0 0 255\nf 1 2 3\n")
    anim = exchange.load_sequence(tmp_path / "b")
    np.testing.assert_array_equal(anim.polygons.colors, np.eye(3))
    assert anim.notices == ("vertex colours in 0..255 were scaled to [0, 1] (first: 1.obj (frame 1))",)
    write(tmp_path / "c" / "1.obj", "v 0 0 0 1 0 0\nv 1 0 0\nv 1 1 0 0 0 1\nf 1 2 3\n")
    with pytest.warns(DroppedDataWarning, match="vertex colours given for only some vertices"):
        anim = exchange.load_sequence(tmp_path / "c")
    assert anim.polygons.colors is None


def test_statements_and_their_face_positions(tmp_path):
    text = (
        SQUARE + "v 2 0 0\nv 2 1 0\n" + "o body part\ng left right\ns off\nusemtl red # trailing comment\n"
        "f 1 2 3 4\nusemtl blue\ns 2\nf 2 5 6 3\ng\n"
    )
    m = read_obj_frame(write(tmp_path / "a.obj", text))
    assert m.statements == (
        (0, "o", "body part"),
        (0, "g", "left right"),
        (0, "s", "off"),
        (0, "usemtl", "red"),
        (1, "usemtl", "blue"),
        (1, "s", "2"),
        (2, "g", ""),
    )
    assert m.extras["obj"]["statement_counts"][:2] == [[6, 0, 0], [6, 0, 0]]
    write(tmp_path / "b.obj", text)
    anim = exchange.load_sequence([tmp_path / "a.obj", tmp_path / "b.obj"])
    exchange.write_sequence(tmp_path / "out", anim)
    out = (tmp_path / "out" / "a.obj").read_text().splitlines()
    assert [x for x in out if x[:2] not in ("v ", "f ")] == [
        "o body part",
        "g left right",
        "s off",
        "usemtl red",
        "usemtl blue",
        "s 2",
        "g",
    ]
    assert out.index("usemtl blue") == out.index("f 1 2 3 4") + 1


def test_mtllib_with_several_names_and_a_name_with_spaces(tmp_path):
    (tmp_path / "my lib.mtl").write_bytes(b"newmtl a\n")
    (tmp_path / "x.mtl").write_bytes(b"newmtl b\r\nKd 1 1 1\r\n")
    (tmp_path / "y.mtl").write_bytes(b"newmtl c\n")
    write(tmp_path / "1.obj", "mtllib my lib.mtl\nmtllib x.mtl y.mtl\n" + SQUARE + "usemtl a\nf 1 2 3 4\n")
    anim = exchange.load_sequence(tmp_path / "1.obj")
    s = anim.polygons
    assert s.mtllib == (("my lib.mtl", "x.mtl", "y.mtl"),)
    assert s.materials == {
        "my lib.mtl": b"newmtl a\n",
        "x.mtl": b"newmtl b\r\nKd 1 1 1\r\n",
        "y.mtl": b"newmtl c\n",
    }
    written = exchange.write_sequence(tmp_path / "out", anim)
    assert sorted(p.name for p in written) == ["1.obj", "my lib.mtl", "x.mtl", "y.mtl"]
    assert (tmp_path / "out" / "x.mtl").read_bytes() == b"newmtl b\r\nKd 1 1 1\r\n"  # bytes as read
    assert (
        (tmp_path / "out" / "1.obj").read_text().startswith("mtllib my lib.mtl\nmtllib x.mtl\nmtllib y.mtl\n")
    )
    back = exchange.load_sequence(tmp_path / "out")
    assert back.polygons.materials == s.materials


def test_library_in_another_folder_is_written_beside_the_frames(tmp_path):
    (tmp_path / "mat").mkdir()
    (tmp_path / "mat" / "shared.mtl").write_bytes(b"newmtl m\n")
    (tmp_path / "seq").mkdir()
    for k in (1, 2):
        write(tmp_path / "seq" / f"{k}.obj", "mtllib ../mat/shared.mtl\n" + SQUARE + "usemtl m\nf 1 2 3 4\n")
    anim = exchange.load_sequence(tmp_path / "seq")
    assert anim.polygons.materials == {"../mat/shared.mtl": b"newmtl m\n"}
    written = exchange.write_sequence(tmp_path / "out", anim)
    assert sorted(p.name for p in written) == ["1.obj", "2.obj", "shared.mtl"]
    assert (tmp_path / "out" / "2.obj").read_text().startswith("mtllib shared.mtl\n")
    assert (tmp_path / "mat" / "shared.mtl").read_bytes() == b"newmtl m\n"  # the input is untouched


def test_normals_as_read_unless_moved(tmp_path):
    text = SQUARE + "vn 0 0 1\nvn 0.6 0 0.8\nf 1//1 2//2 3//1 4//2\n"
    for k in (1, 2):
        write(tmp_path / f"{k}.obj", text)
    anim = exchange.load_sequence(tmp_path)
    assert "normals_vary" not in anim.polygons.extras
    exchange.write_sequence(tmp_path / "out", anim)
    out = (tmp_path / "out" / "1.obj").read_text()
    assert "vn 0 0 1\nvn 0.6 0 0.8\nf 1//1 2//2 3//1 4//2\n" in out
    # moved (turned a quarter about z, lifted): normal 1 follows its face; normal 2, which no rule
    # reproduces (a custom normal, 36.9 degrees off the face), turns with the surface around it
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    exchange.write_sequence(tmp_path / "moved", anim, anim.frames @ turn.T + [0, 0, 1])
    m = read_obj_frame(tmp_path / "moved" / "1.obj")
    np.testing.assert_allclose(m.normals, [[0, 0, 1], [0, 0.6, 0.8]], atol=1e-7)


def test_normal_layout_is_split_where_a_later_frame_splits_it(tmp_path):
    """Frame 1 shares one normal between two flat quads (they are coplanar); frame 2 bends them apart:
    the layout kept gives each its own normal, so recomputed ones stay flat per face."""
    six = SQUARE + "v 2 0 0\nv 2 1 0\n"
    write(tmp_path / "1.obj", six + "vn 0 0 1\nf 1//1 2//1 3//1 4//1\nf 2//1 5//1 6//1 3//1\n")
    bent = six.replace("v 2 0 0\nv 2 1 0", "v 2 0 1\nv 2 1 1")
    write(
        tmp_path / "2.obj",
        bent + "vn 0 0 1\nvn -0.7071 0 0.7071\nf 1//1 2//1 3//1 4//1\nf 2//2 5//2 6//2 3//2\n",
    )
    anim = exchange.load_sequence(tmp_path)
    s = anim.polygons
    np.testing.assert_array_equal(s.normal_index, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(s.normals, [[0, 0, 1], [0, 0, 1]])  # frame 1's value for the new one
    assert s.extras["normals_vary"] is True
    exchange.write_sequence(tmp_path / "out", anim)
    m = read_obj_frame(tmp_path / "out" / "2.obj")
    np.testing.assert_allclose(m.normals, [[0, 0, 1], [-(0.5**0.5), 0, 0.5**0.5]], atol=1e-8)


def test_geometry_statements_are_dropped_with_one_warning(tmp_path):
    for k in (1, 2):
        write(tmp_path / f"{k}.obj", SQUARE + "f 1 2 3 4\nl 1 2\np 3\nl 2 3\ncstype bspline\nlod 2\n")
    with pytest.warns(DroppedDataWarning) as caught:
        anim = exchange.load_sequence(tmp_path)
    assert [str(w.message) for w in caught] == [
        "dropped: 'cstype' (2), 'l' (4), 'p' (2) statements in 2 frames (first: 1.obj (frame 1)): points, "
        "lines, curves and surfaces are not polygons"
    ]
    assert anim.polygons.extras["load"]["unknown_statements"] == {"lod": 2}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        exchange.write_sequence(tmp_path / "out", anim)  # writing them warns no more
