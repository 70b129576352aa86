"""Polygons in and out: quads and n-gons with UV islands, normals and materials; flipped diagonals;
renumbered frames; cleaning that keeps the polygons; PLY/OFF polygons; round trips."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshlab_motion import clean, exchange, summary
from meshlab_motion.cli import main
from meshlab_motion.errors import SequenceError
from meshlab_motion.exchange.obj import read_obj_frame
from meshlab_motion.sequence import Animation, fan_triangulate, polygons_from_fan

try:  # the tests folder is not a package (pytest puts it on sys.path)
    from meshes import obj_text, quad_grid
except ImportError:  # pragma: no cover
    from tests.meshes import obj_text, quad_grid

MTL = b"# materials\nnewmtl Skin\nKd 0.8 0.6 0.5\nmap_Kd textures/skin.png\n\nnewmtl Cloth\nKd 0.1 0.2 0.7\n"


def textured_grid(nx=7, ny=5, n_frames=4, seams=(2, 4)):
    """A quad grid with 3 UV islands (cut at vertex columns ``seams``), smooth per-vertex normals,
    two materials in three runs, an object, a group and smoothing statements, one .mtl per frame."""
    V, quads = quad_grid(nx, ny)
    Q = quads.shape[0]
    col = quads // ny  # vertex column of every corner
    island = np.searchsorted(np.asarray(seams), col.min(axis=1), side="right")  # per quad
    keys = np.stack([np.repeat(island, 4), quads.ravel()], axis=1)
    pairs, uv_index = np.unique(keys, axis=0, return_inverse=True)
    uv = np.stack([pairs[:, 1] // ny / (nx - 1) + 0.25 * pairs[:, 0], pairs[:, 1] % ny / (ny - 1)], axis=1)
    uv = np.round(uv * 4096) / 4096  # values with short decimal forms are not needed; exact binary ones
    t = np.arange(n_frames)[:, None]
    frames = np.repeat(V[None], n_frames, axis=0)
    frames[:, :, 2] = 0.3 * np.sin(0.8 * V[:, 0][None] + 0.5 * t) * np.cos(0.6 * V[:, 1][None])
    frames[:, :, 0] += 0.05 * t
    statements = [
        (0, "o", "Grid"),
        (0, "s", "1"),
        (0, "usemtl", "Skin"),
        (Q // 3, "usemtl", "Cloth"),
        (Q // 2, "g", "lower part"),
        (2 * Q // 3, "usemtl", "Skin"),
    ]
    return dict(frames=frames, quads=quads, uv=uv, uv_index=uv_index.reshape(Q, 4), statements=statements)


def write_textured(folder, g, *, normals=True, mtl=True, newline="\n", names=None):
    folder.mkdir(parents=True, exist_ok=True)
    F = g["frames"].shape[0]
    names = names or [f"grid_{k + 1:04d}.obj" for k in range(F)]
    for k, name in enumerate(names):
        stem = name.rsplit(".", 1)[0]
        nrm = None
        if normals:  # one normal per vertex, moving with the mesh (values differ per frame)
            nrm = np.tile([0.0, 0.0, 1.0], (g["frames"].shape[1], 1)) + 0.01 * k * g["frames"][k]
        text = obj_text(
            g["frames"][k],
            g["quads"].tolist(),
            uv=g["uv"],
            uv_index=g["uv_index"].tolist(),
            normals=nrm,
            normal_index=g["quads"].tolist() if normals else None,
            statements=g["statements"],
            mtllib=[f"{stem}.mtl"],
            header=["fixture"],
            newline=newline,
        )
        (folder / name).write_text(text, newline="")
        if mtl:
            (folder / f"{stem}.mtl").write_bytes(MTL)
    return names


def skeleton(text: str) -> list[str]:
    """The order of an OBJ file's parts: statements as they are, runs of v/vt/vn/f lines as one word."""
    out = []
    for line in text.splitlines():
        kw = line.split(" ", 1)[0]
        if not line or kw == "#":
            continue
        item = kw if kw in ("v", "vt", "vn", "f") else line
        if not out or out[-1] != item or item not in ("v", "vt", "vn", "f"):
            out.append(item)
    return out


@pytest.fixture
def grid_seq(tmp_path):
    g = textured_grid()
    names = write_textured(tmp_path / "grid", g)
    return tmp_path / "grid", g, names


# ------------------------------------------------------------------------------------------------
# reading
# ------------------------------------------------------------------------------------------------
def test_quad_sequence_loads_with_its_polygons_and_attributes(grid_seq):
    folder, g, names = grid_seq
    anim = exchange.load_sequence(folder)
    s = anim.polygons
    Q = g["quads"].shape[0]
    assert s.size_counts() == {4: Q}
    np.testing.assert_array_equal(s.face_corners, g["quads"].ravel())
    np.testing.assert_array_equal(s.uv, g["uv"])  # exact: repr() written, fromstring read
    np.testing.assert_array_equal(s.uv_index, g["uv_index"].ravel())
    np.testing.assert_array_equal(s.normal_index, g["quads"].ravel())
    assert s.statements == tuple(g["statements"])
    assert s.mtllib == tuple((n.replace(".obj", ".mtl"),) for n in names)
    assert set(s.materials) == {n.replace(".obj", ".mtl") for n in names}
    assert all(v == MTL for v in s.materials.values())
    assert s.extras["normals_vary"] is True  # the fixture's normals move with the mesh
    assert anim.notices == ()
    np.testing.assert_array_equal(anim.faces, fan_triangulate(s.face_sizes, s.face_corners)[0])
    np.testing.assert_array_equal(anim.frames, g["frames"])
    values, index = s.face_runs("usemtl")
    assert values == ("Skin", "Cloth")
    np.testing.assert_array_equal(np.bincount(index), [Q // 3 + Q - 2 * Q // 3, 2 * Q // 3 - Q // 3])


def test_validate_reports_polygons_and_attributes(grid_seq, capsys):
    folder, g, _ = grid_seq
    assert main(["validate", str(folder), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    Q = g["quads"].shape[0]
    p = got["polygons"]
    assert p["by_size"] == {"4": Q} and got["polygon_count"] == Q and got["faces"] == 2 * Q
    assert p["uv"] == {"values": g["uv"].shape[0], "corners_with": 4 * Q, "islands": 3}
    assert p["normals"]["vary_between_frames"] is True
    assert p["materials"] == ["Skin", "Cloth"] and p["objects"] == ["Grid"] and p["groups"] == ["lower part"]
    assert p["mtllib"]["frames_with"] == 4 and len(p["mtllib"]["read"]) == 4
    assert main(["validate", str(folder)]) == 0
    text = capsys.readouterr().out
    assert f"faces:    {Q} polygons ({Q} quads); {2 * Q} triangles in the fixed triangulation" in text
    assert "3 UV island(s)" in text and "materials: Skin, Cloth" in text


def test_ngons_of_every_size_keep_sizes_and_corner_order(tmp_path):
    # a hexagon, a pentagon, a quad and two triangles tiling part of the plane
    v = np.array(
        [
            [0, 0, 0],
            [2, 0, 0],
            [3, 1, 0],
            [2, 2, 0],
            [0, 2, 0],
            [-1, 1, 0],
            [4, 2, 0],
            [3, 3, 0],
            [1, 3, 0],
            [4, 0, 0],
        ],
        dtype=float,
    )
    polys = [[0, 1, 2, 3, 4, 5], [3, 2, 6, 7, 8], [1, 9, 6, 2], [4, 3, 8], [9, 1, 0]]
    for k in range(3):
        (tmp_path / f"{k}.obj").write_text(obj_text(v + 0.1 * k, polys))
    anim = exchange.load_sequence(tmp_path)
    s = anim.polygons
    assert s.size_counts() == {3: 2, 4: 1, 5: 1, 6: 1}
    np.testing.assert_array_equal(s.face_corners, np.concatenate(polys))
    assert anim.n_faces == sum(len(p) - 2 for p in polys)
    np.testing.assert_array_equal(polygons_from_fan(anim.faces, s.face_sizes), s.face_corners)
    exchange.write_sequence(tmp_path / "out", anim)
    back = exchange.load_sequence(tmp_path / "out")
    np.testing.assert_array_equal(back.polygons.face_sizes, s.face_sizes)
    np.testing.assert_array_equal(back.polygons.face_corners, s.face_corners)
    np.testing.assert_array_equal(back.frames, anim.frames)


# ------------------------------------------------------------------------------------------------
# writing: round trips
# ------------------------------------------------------------------------------------------------
def test_read_write_read_keeps_polygons_uvs_statements_and_mtl_bytes(grid_seq, tmp_path):
    folder, g, names = grid_seq
    anim = exchange.load_sequence(folder)
    out = tmp_path / "out"
    written = exchange.write_sequence(out, anim)
    assert sorted(p.name for p in written) == sorted(names + [n.replace(".obj", ".mtl") for n in names])
    back = exchange.load_sequence(out)
    a, b = anim.polygons, back.polygons
    for name in ("face_sizes", "face_corners", "uv", "uv_index", "normal_index"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    assert b.statements == a.statements and b.mtllib == a.mtllib
    assert b.materials == a.materials
    assert all((out / n.replace(".obj", ".mtl")).read_bytes() == MTL for n in names)
    np.testing.assert_array_equal(back.frames, anim.frames)
    np.testing.assert_array_equal(back.faces, anim.faces)
    # the v/vt/vn/f blocks and the statements come in the input's order
    assert skeleton((out / names[0]).read_text()) == skeleton((folder / names[0]).read_text())
    # a second write of what was read back is byte-identical (nothing drifts)
    exchange.write_sequence(tmp_path / "again", back)
    for n in names:
        assert (tmp_path / "again" / n).read_bytes() == (out / n).read_bytes()


def test_blocks_of_several_objects_stay_in_place(tmp_path):
    """Blender writes o, v, vt, vn, s, usemtl, f per object: the writer keeps that order."""
    a = "o A\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\ns 0\nusemtl red\n"
    a += "f 1/1/1 2/2/1 3/3/1\n"
    b = "o B\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvt 0 1\nvn 0 0 -1\ns 1\nusemtl blue\n"
    b += "f 4/4/2 5/4/2 6/4/2 7/4/2\n"
    for k in (1, 2):
        (tmp_path / "in").mkdir(exist_ok=True)
        (tmp_path / "in" / f"{k}.obj").write_text("# two objects\nmtllib m.mtl\n" + a + b)
    (tmp_path / "in" / "m.mtl").write_text("newmtl red\nnewmtl blue\n")
    anim = exchange.load_sequence(tmp_path / "in")
    assert anim.polygons.statements == (
        (0, "o", "A"),
        (0, "s", "0"),
        (0, "usemtl", "red"),
        (1, "o", "B"),
        (1, "s", "1"),
        (1, "usemtl", "blue"),
    )
    exchange.write_sequence(tmp_path / "out", anim)
    text = (tmp_path / "out" / "1.obj").read_text()
    assert skeleton(text) == skeleton((tmp_path / "in" / "1.obj").read_text())
    assert text == "mtllib m.mtl\n" + a + b


def test_index_forms_are_written_as_the_input_used_them(tmp_path):
    v, quads = quad_grid(3, 3)
    polys = quads.tolist()
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    nrm = np.array([[0, 0, 1.0]])
    forms = {  # face -> (uv indices, normal indices)
        0: (None, None),
        1: ([0, 1, 2, 3], None),
        2: (None, [0, 0, 0, 0]),
        3: ([3, 2, 1, 0], [0, 0, 0, 0]),
    }
    uvi = [forms[f][0] or [None] * 4 for f in range(4)]
    nri = [forms[f][1] or [None] * 4 for f in range(4)]
    text = obj_text(v, polys, uv=uv, uv_index=uvi, normals=nrm, normal_index=nri)
    (tmp_path / "a.obj").write_text(text)
    (tmp_path / "b.obj").write_text(text)
    anim = exchange.load_sequence(tmp_path)
    exchange.write_sequence(tmp_path / "out", anim)
    f_lines = [x for x in (tmp_path / "out" / "a.obj").read_text().splitlines() if x.startswith("f ")]
    assert f_lines == ["f 1 4 5 2", "f 2/1 5/2 6/3 3/4", "f 4//1 7//1 8//1 5//1", "f 5/4/1 8/3/1 9/2/1 6/1/1"]


def test_moved_positions_get_normals_recomputed_in_the_input_layout(tmp_path):
    """A flat grid rotated about x by theta: every recomputed normal is (0, -sin theta, cos theta)."""
    v, quads = quad_grid(4, 3)
    nrm = np.array([[0, 0, 1.0]])  # flat: one normal shared by every corner
    text = obj_text(v, quads.tolist(), normals=nrm, normal_index=[[0] * 4] * len(quads))
    for k in range(3):
        (tmp_path / "in" / "").mkdir(exist_ok=True)
        (tmp_path / "in" / f"{k}.obj").write_text(text)
    anim = exchange.load_sequence(tmp_path / "in")
    thetas = np.array([0.3, 1.1, 2.0])
    c, s = np.cos(thetas), np.sin(thetas)
    R = np.stack(
        [np.stack([np.ones(3), 0 * c, 0 * c], 1), np.stack([0 * c, c, -s], 1), np.stack([0 * c, s, c], 1)],
        axis=1,
    )  # (3 frames, 3, 3)
    moved = np.einsum("fij,nj->fni", R, anim.frames[0])
    exchange.write_sequence(tmp_path / "out", anim, moved)
    for k in range(3):
        m = read_obj_frame(tmp_path / "out" / f"{k}.obj")
        np.testing.assert_allclose(m.normals, [[0, -s[k], c[k]]], atol=1e-7)
        np.testing.assert_array_equal(m.normal_index, 0)
        np.testing.assert_allclose(m.vertices, moved[k], rtol=0, atol=1e-15)
    # not moved: the normals are written as read
    exchange.write_sequence(tmp_path / "same", anim)
    assert "vn 0 0 1\n" in (tmp_path / "same" / "0.obj").read_text()


def test_writing_a_quad_sequence_is_fast(tmp_path):
    """60 frames x 10k vertices of quads with UVs and normals: a few seconds at most (0.1 s/frame)."""
    import time

    v, quads = quad_grid(100, 100)
    F = 60
    frames = v[None] + 0.01 * np.arange(F)[:, None, None]
    lines = obj_text(
        v,
        quads.tolist(),
        uv=v[:, :2] / 100,
        uv_index=quads.tolist(),
        normals=np.eye(3)[[2]],
        normal_index=[[0] * 4] * len(quads),
        statements=[(0, "usemtl", "m")],
    )
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "1.obj").write_text(lines)
    (tmp_path / "in" / "2.obj").write_text(lines)
    two = exchange.load_sequence(tmp_path / "in")
    anim = Animation(frames, two.faces, [f"{k}.obj" for k in range(F)], surface=two.surface)
    t = time.perf_counter()
    exchange.write_sequence(tmp_path / "out", anim)
    dt = time.perf_counter() - t
    assert len(list((tmp_path / "out").iterdir())) == F
    assert dt < 12.0, f"writing took {dt:.1f} s"


# ------------------------------------------------------------------------------------------------
# flipped diagonals
# ------------------------------------------------------------------------------------------------
def shorter_diagonal_frames(nx=6, ny=5, n_frames=5):
    """A quad grid sheared back and forth; every frame split along each quad's shorter diagonal (what
    Blender's "Triangulate Faces" does per frame)."""
    v, quads = quad_grid(nx, ny)
    shear = 0.6 * np.sin(np.arange(n_frames) * 1.3 + 0.4)
    frames = np.repeat(v[None], n_frames, axis=0)
    frames[:, :, 0] += shear[:, None] * (v[:, 1] * np.cos(0.9 * v[:, 0]))[None]  # more here, less there
    tris = []
    for k in range(n_frames):
        a, b, c, d = quads.T
        p = frames[k]
        ac = np.linalg.norm(p[a] - p[c], axis=1)
        bd = np.linalg.norm(p[b] - p[d], axis=1)
        use_ac = (ac <= bd)[:, None, None]
        t = np.where(
            use_ac,
            np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1),
            np.stack([np.stack([a, b, d], 1), np.stack([b, c, d], 1)], 1),
        )
        tris.append(t.reshape(-1, 3))
    return frames, tris


def test_flipped_diagonals_are_made_consistent_with_one_notice(tmp_path, capsys):
    frames, tris = shorter_diagonal_frames()
    n_diff = [int((t != tris[0]).any(axis=1).sum()) for t in tris]
    assert n_diff[0] == 0 and sum(n > 0 for n in n_diff) >= 2  # the fixture really flips
    for k, t in enumerate(tris):
        (tmp_path / f"{k + 1:04d}.obj").write_text(obj_text(frames[k], t.tolist()))
    anim = exchange.load_sequence(tmp_path)
    rows = np.unique(np.concatenate([np.flatnonzero((t != tris[0]).any(axis=1)) for t in tris]))
    n_frames = sum(n > 0 for n in n_diff)
    first = 1 + next(k for k, n in enumerate(n_diff) if n)
    assert anim.notices == (
        f"{rows.size} faces in {n_frames} frames (first: {first:04d}.obj (frame {first})) differ from "
        "frame 1 only in how quads/polygons are split into triangles; frame 1's split is used for "
        "every frame",
    )
    np.testing.assert_array_equal(anim.faces, tris[0])
    np.testing.assert_array_equal(anim.frames, frames)
    assert main(["validate", str(tmp_path)]) == 0
    assert "notice:   " + anim.notices[0] in capsys.readouterr().out
    # clean writes the one split everywhere
    assert main(["clean", str(tmp_path), "-o", str(tmp_path / "c")]) == 0
    for k in range(len(tris)):
        assert (
            read_obj_frame(tmp_path / "c" / f"{k + 1:04d}.obj").face_corners.tolist()
            == tris[0].ravel().tolist()
        )


def test_a_real_difference_among_flips_is_still_an_error(tmp_path):
    frames, tris = shorter_diagonal_frames()
    k = next(k for k, t in enumerate(tris) if (t != tris[0]).any() and (t == tris[0]).all(axis=1).any())
    bad = tris[k].copy()
    same = np.flatnonzero((bad == tris[0]).all(axis=1))
    r = int(same[-1])  # an unchanged triangle, reversed: not a re-split
    bad[r] = bad[r, ::-1]
    tris[k] = bad
    for j, t in enumerate(tris):
        (tmp_path / f"{j + 1}.obj").write_text(obj_text(frames[j], t.tolist()))
    exp = ", ".join(str(x + 1) for x in tris[0][r])
    got = ", ".join(str(x + 1) for x in bad[r])
    with pytest.raises(
        SequenceError,
        match=re.escape(
            f"{k + 1}.obj (frame {k + 1}): connectivity differs from 1.obj (frame 1): "
            f"face {r + 1} is ({got}), expected ({exp})"
        ),
    ):
        exchange.load_sequence(tmp_path)


def test_triangles_trading_places_are_not_a_re_split():
    ref = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 2]])
    swapped = ref[[0, 2, 1]]
    rows, bad = exchange.load.split_difference(swapped, ref, 5)
    assert rows.tolist() == [1, 2] and bad == 1
    rotated = ref.copy()
    rotated[1] = [1, 3, 2]  # the same triangle started at another corner
    assert exchange.load.split_difference(rotated, ref, 5)[1] is None
    quad_flip = np.array([[0, 1, 3], [1, 2, 3]])  # quad (0, 1, 2, 3) split the other way
    assert exchange.load.split_difference(quad_flip, np.array([[0, 1, 2], [0, 2, 3]]), 4)[1] is None
    other_quad = np.array([[0, 1, 4], [1, 2, 4]])  # vertex 3 replaced by 4: not a re-split
    assert exchange.load.split_difference(other_quad, np.array([[0, 1, 2], [0, 2, 3]]), 5)[1] == 0


def test_camel_remeshed_still_fails(camel_dir):
    with pytest.raises(SequenceError, match=r"connectivity differs from camel-gallop-01\.off \(frame 1\)"):
        exchange.load_sequence(camel_dir)


# ------------------------------------------------------------------------------------------------
# renumbered frames
# ------------------------------------------------------------------------------------------------
def test_renumbered_frames_are_reindexed_from_the_corners(grid_seq, tmp_path):
    folder, g, names = grid_seq
    rng = np.random.default_rng(5)
    n = g["frames"].shape[1]
    perm = rng.permutation(n)  # frame 3 writes vertex perm[i] where frame 1 writes vertex i
    inv = np.argsort(perm)
    p3 = g["frames"][2][inv]  # position of new vertex j is that of old vertex inv[j]
    text = obj_text(
        p3,
        perm[g["quads"]].tolist(),
        uv=g["uv"],
        uv_index=g["uv_index"].tolist(),
        statements=g["statements"],
        mtllib=["grid_0003.mtl"],
    )
    (folder / names[2]).write_text(text)
    anim = exchange.load_sequence(folder)
    np.testing.assert_array_equal(anim.frames, g["frames"])
    assert anim.notices[0].startswith(
        "1 frames (first: grid_0003.obj (frame 3)) number their vertices differently from frame 1 but their "
        "faces correspond one to one"
    )
    # a corner map that is not one to one: the ordinary error
    quads = perm[g["quads"]]
    quads[0, 0], quads[0, 1] = quads[0, 1], quads[0, 0]
    (folder / names[2]).write_text(obj_text(p3, quads.tolist()))
    with pytest.raises(
        SequenceError,
        match=r"^grid_0003\.obj \(frame 3\): connectivity differs from "
        r"grid_0001\.obj \(frame 1\): face 1 is ",
    ):
        exchange.load_sequence(folder)


# ------------------------------------------------------------------------------------------------
# cleaning keeps the polygons
# ------------------------------------------------------------------------------------------------
def test_clean_writes_polygons_uvs_normals_and_materials(grid_seq, tmp_path, capsys):
    folder, g, names = grid_seq
    # duplicate vertex 0 (coincident in every frame) and use it in the first quad: it is merged
    Q = g["quads"].shape[0]
    n = g["frames"].shape[1]
    frames = np.concatenate([g["frames"], g["frames"][:, :1]], axis=1)
    quads = g["quads"].copy()
    quads[0, 0] = n
    # collapse quad 5's edge: its corner 1 becomes a copy of corner 0 (a vertex coinciding with it)
    frames = np.concatenate([frames, frames[:, quads[5, 0]][:, None]], axis=1)
    quads[5, 1] = n + 1
    for k, name in enumerate(names):
        (folder / name).write_text(
            obj_text(
                frames[k],
                quads.tolist(),
                uv=g["uv"],
                uv_index=g["uv_index"].tolist(),
                statements=g["statements"],
                mtllib=[name.replace(".obj", ".mtl")],
            )
        )
    assert main(["clean", str(folder), "-o", str(tmp_path / "c")]) == 0
    assert "cleaned: 2 merged vertices" in capsys.readouterr().out
    back = exchange.load_sequence(tmp_path / "c")
    s = back.polygons
    assert s.size_counts() == {3: 1, 4: Q - 1}
    assert back.cleaning.is_identity and not any(back.cleaning.counts.values())
    np.testing.assert_array_equal(s.face_corners[: 4 * 5], g["quads"][:5].ravel())  # vertex 0 again
    tri = s.face_corners[20:23]
    np.testing.assert_array_equal(tri, g["quads"][5, [0, 2, 3]])
    np.testing.assert_array_equal(s.uv_index[20:23], g["uv_index"][5, [0, 2, 3]])
    np.testing.assert_array_equal(s.uv, g["uv"])
    # statements after quad 5 moved by nothing (it is kept, as a triangle); materials written
    assert s.statements == tuple(g["statements"])
    assert (tmp_path / "c" / names[0].replace(".obj", ".mtl")).read_bytes() == MTL
    np.testing.assert_array_equal(back.frames, g["frames"])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_merge=st.integers(1, 6))
def test_cleaned_surface_triangulates_to_the_cleaned_faces(seed, n_merge):
    """Whatever merges do to polygons, the fan triangulation of cleaned_surface is anim.faces."""
    rng = np.random.default_rng(seed)
    v, quads = quad_grid(5, 4)
    polys = [list(q) for q in quads] + [[0, 1, 2, 7, 6, 5]]  # and a hexagon over the first quads
    sizes = np.array([len(p) for p in polys])
    corners = np.concatenate(polys)
    frames = v[None] + rng.normal(scale=0.1, size=(3,) + v.shape)
    # copies of random vertices (coincident in every frame) replace random corners
    src = rng.integers(0, v.shape[0], size=n_merge)
    frames = np.concatenate([frames, frames[:, src]], axis=1)
    for k, s_ in enumerate(src):
        where = np.flatnonzero(corners == s_)
        if where.size:
            corners[where[rng.integers(0, where.size)]] = v.shape[0] + k
    # and some corners replaced by a neighbour's vertex (collapsed edges)
    c = int(rng.integers(0, corners.size - 1))
    corners[c + 1] = corners[c]
    from meshlab_motion.sequence import Surface

    surface = Surface(face_sizes=sizes, face_corners=corners)
    raw = exchange.load.RawSequence(frames, surface, ("a", "b", "c"), (1, 2, 3))
    try:
        anim = exchange.load.finish_sequence(raw)
    except SequenceError:  # everything degenerate: nothing to check
        return
    cs = clean.cleaned_surface(anim)
    np.testing.assert_array_equal(cs.triangles()[0], anim.faces)
    assert cs.face_corners.max() < anim.n_vertices


# ------------------------------------------------------------------------------------------------
# PLY and OFF polygons; annotate's PLY
# ------------------------------------------------------------------------------------------------
def test_ply_polygons_and_uvs_round_trip(tmp_path):
    from meshlab_motion.exchange.ply import read_ply_frame
    from meshlab_motion.sequence import Surface

    v, quads = quad_grid(5, 4)
    # quads with one texture coordinate per vertex: written per vertex (texture_u, texture_v)
    s = Surface(
        face_sizes=np.full(len(quads), 4), face_corners=quads.ravel(), uv=v[:, :2] / 5, uv_index=quads.ravel()
    )
    frames = v[None] + 0.1 * np.arange(2)[:, None, None]
    for k in range(2):
        exchange.write_ply(tmp_path / f"{k}.ply", frames[k], s, quality=np.arange(len(v), dtype=float))
    m = read_ply_frame(tmp_path / "0.ply")
    np.testing.assert_array_equal(m.face_sizes, s.face_sizes)
    np.testing.assert_array_equal(m.face_corners, s.face_corners)
    np.testing.assert_allclose(m.uv[m.uv_index], s.uv[s.uv_index], rtol=0, atol=1e-7)  # float32
    assert m.lost == ["PLY vertex properties quality"]
    with pytest.warns(UserWarning, match="not kept: PLY vertex properties quality"):
        back = exchange.load_sequence(tmp_path)
    assert back.polygons.size_counts() == {4: len(quads)}
    np.testing.assert_array_equal(back.frames, frames)
    # triangles with seams: MeshLab's per-corner texcoord lists
    tri, _ = s.triangles()
    uv_seams = np.concatenate([s.uv, s.uv + 1])
    t = Surface(
        face_sizes=np.full(len(tri), 3),
        face_corners=tri.ravel(),
        uv=uv_seams,
        uv_index=tri.ravel() + len(v) * (np.arange(tri.size) // 3 % 2),
    )
    exchange.write_ply(tmp_path / "t.ply", frames[0], t)
    m = read_ply_frame(tmp_path / "t.ply")
    np.testing.assert_allclose(m.uv[m.uv_index], t.uv[t.uv_index], rtol=0, atol=1e-6)
    pymeshlab = pytest.importorskip("pymeshlab")
    for name, n_faces in (("0.ply", 2 * len(quads)), ("t.ply", len(tri))):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(tmp_path / name))  # MeshLab reads them (and triangulates the quads)
        assert ms.current_mesh().face_number() == n_faces
        np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), frames[0])
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(tmp_path / "t.ply"))
    np.testing.assert_allclose(ms.current_mesh().wedge_tex_coord_matrix(), t.uv[t.uv_index], atol=1e-6)
    # polygons with seams cannot be written for MeshLab: one warning, no texture coordinates
    seams = Surface(
        face_sizes=s.face_sizes,
        face_corners=s.face_corners,
        uv=uv_seams,
        uv_index=s.face_corners + len(v) * (np.arange(s.face_corners.size) // 4 % 2),
    )
    with pytest.warns(UserWarning, match="texture coordinates with seams"):
        exchange.write_ply(tmp_path / "s.ply", frames[0], seams)
    assert read_ply_frame(tmp_path / "s.ply").uv is None


def test_ply_with_mixed_polygon_sizes_and_ascii(tmp_path):
    from meshlab_motion.exchange.ply import read_ply_frame

    text = (
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 10 20 30\n2 0 0 1 2 3\n4 0 1 2 3\n3 1 4 2\n"
    )
    (tmp_path / "a.ply").write_text(text)
    m = read_ply_frame(tmp_path / "a.ply")
    assert m.face_sizes.tolist() == [4, 3] and m.face_corners.tolist() == [0, 1, 2, 3, 1, 4, 2]
    np.testing.assert_allclose(m.colors[3], np.array([10, 20, 30]) / 255)
    exchange.write_ply(tmp_path / "b.ply", m.vertices, exchange.load_sequence(tmp_path).polygons)
    m2 = read_ply_frame(tmp_path / "b.ply")
    assert m2.face_sizes.tolist() == [4, 3] and m2.face_corners.tolist() == [0, 1, 2, 3, 1, 4, 2]


def test_off_polygons_colours_and_face_colours_warning(tmp_path):
    text = (
        "COFF\n# a comment\n5 2 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n1 1 0 0 0 255 255\n"
        "0 1 0 9 9 9 255\n2 0 0 1 2 3 255\n4 0 1 2 3\n3 1 4 2 200 0 0\n"
    )
    (tmp_path / "a.off").write_text(text)
    with pytest.warns(UserWarning, match="not kept: OFF face colours"):
        anim = exchange.load_sequence(tmp_path)
    s = anim.polygons
    assert s.face_sizes.tolist() == [4, 3] and s.face_corners.tolist() == [0, 1, 2, 3, 1, 4, 2]
    np.testing.assert_allclose(s.colors[:, :3][1], [0, 1, 0])


def test_annotate_ply_carries_the_input_polygons(grid_seq, tmp_path):
    import plyfile

    from meshlab_motion.annotate import annotate_sequence

    folder, g, names = grid_seq
    anim = exchange.load_sequence(folder)
    fields = {"error": np.tile(np.linspace(0, 1, anim.n_vertices), (anim.n_frames, 1))}
    with pytest.warns(UserWarning) as caught:
        annotate_sequence(anim, fields, tmp_path / "ann")
    assert [str(w.message) for w in caught] == [  # one line
        "annotate's PLY files keep the input's polygons, not its texture coordinates (seams on polygons), "
        "normals, groups, materials"
    ]
    ply = plyfile.PlyData.read(str(tmp_path / "ann" / "error" / names[0].replace(".obj", ".ply")))
    lists = ply["face"].data["vertex_indices"]
    assert [len(x) for x in lists] == [4] * g["quads"].shape[0]
    np.testing.assert_array_equal(np.concatenate(list(lists)), g["quads"].ravel())
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(tmp_path / "ann" / "error" / names[0].replace(".obj", ".ply")))
    assert ms.current_mesh().face_number() == anim.n_faces and ms.current_mesh().has_vertex_scalar()


def test_summary_frame_number_gaps():
    names = [f"{k:04d}.obj" for k in range(1, 11) if k != 5]
    assert summary.frame_number_gaps(names) == [[4, 6]]
    assert summary.frame_number_gaps([f"f{k}.obj" for k in (0, 2, 4, 6)]) == []  # every 2nd frame
    assert summary.frame_number_gaps([f"f{k}.obj" for k in (0, 2, 4, 8)]) == [[4, 8]]
    assert summary.frame_number_gaps(["a.obj", "b.obj"]) == []
    assert summary.frame_number_gaps(["a1.obj", "b2.obj"]) == []  # not one numbering
