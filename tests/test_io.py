"""Loading, validation, cleaning and writers of meshlab_motion.exchange, on synthetic messy sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import clean, exchange, summary
from meshlab_motion.errors import ParameterError, SequenceError
from meshlab_motion.sequence import Animation, restore_input_field, restore_input_order


# ------------------------------------------------------------------------------------------------
# fixtures: a small closed mesh (octahedron) animated over frames
# ------------------------------------------------------------------------------------------------
def octahedron():
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
        dtype=np.int64,
    )
    return v, f


def animate(v, n_frames=5, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n_frames)[:, None, None]
    wobble = rng.normal(scale=0.05, size=(1,) + v.shape)
    return v[None] * (1 + 0.2 * t) + np.sin(3 * t) * wobble


def write_frames(folder: Path, frames, faces, names=None, fmt="{:d}.obj"):
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [fmt.format(k + 1) for k in range(len(frames))]
    for name, v in zip(names, frames, strict=True):
        lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces.tolist()]
        (folder / name).write_text("\n".join(lines) + "\n")
    return [folder / n for n in names]


@pytest.fixture
def seq(tmp_path):
    v, f = octahedron()
    frames = animate(v, 5)
    write_frames(tmp_path / "seq", frames, f)
    return tmp_path / "seq", frames, f


# ------------------------------------------------------------------------------------------------
# natural sort and selection
# ------------------------------------------------------------------------------------------------
def test_natural_sort_orders_numbers_by_value():
    names = ["10.obj", "2.obj", "1.obj", "frame_100.obj", "frame_20.obj", "frame_3.obj", "0001.obj"]
    assert exchange.natural_sorted(["10.obj", "2.obj", "1.obj"]) == ["1.obj", "2.obj", "10.obj"]
    got = exchange.natural_sorted(names)
    assert got[:4] == ["0001.obj", "1.obj", "2.obj", "10.obj"]
    assert got[4:] == ["frame_3.obj", "frame_20.obj", "frame_100.obj"]


def test_folder_is_loaded_in_natural_order(tmp_path):
    v, f = octahedron()
    frames = animate(v, 12)
    write_frames(tmp_path / "s", frames, f)
    anim = exchange.load_sequence(tmp_path / "s")
    assert anim.names[:3] == ("1.obj", "2.obj", "3.obj") and anim.names[-1] == "12.obj"
    np.testing.assert_array_equal(anim.frames, frames)
    np.testing.assert_array_equal(anim.faces, f)


def test_glob_and_list_sources(seq):
    folder, frames, f = seq
    a = exchange.load_sequence(str(folder / "*.obj"))
    b = exchange.load_sequence([folder / "3.obj", folder / "1.obj", folder / "2.obj"])
    assert a.n_frames == 5 and b.names == ("1.obj", "2.obj", "3.obj")
    c = exchange.load_sequence([folder / "3.obj", folder / "1.obj"], sort=False)
    assert c.names == ("3.obj", "1.obj")
    np.testing.assert_array_equal(c.frames[0], frames[2])


@pytest.mark.parametrize(
    ("sel", "expected"),
    [(2, ["1.obj", "2.obj"]), ("3", ["1.obj", "2.obj", "3.obj"]), ("1:5:2", ["2.obj", "4.obj"]),
     (slice(3, None), ["4.obj", "5.obj"]), ("::2", ["1.obj", "3.obj", "5.obj"])],
)
def test_frame_selection(seq, sel, expected):
    folder, frames, _ = seq
    anim = exchange.load_sequence(folder, frames=sel)
    assert list(anim.names) == expected
    idx = [int(n.split(".")[0]) - 1 for n in expected]
    np.testing.assert_array_equal(anim.frames, frames[idx])


@pytest.mark.parametrize("sel", [0, -1, "a:b", "1:2:3:4", "7:9", "::0", 2.5])
def test_bad_frame_selection(seq, sel):
    with pytest.raises(ParameterError):
        exchange.load_sequence(seq[0], frames=sel)


def test_max_vertices_keeps_first_vertices_and_their_faces(seq):
    folder, frames, f = seq
    anim = exchange.load_sequence(folder, max_vertices=5, clean=False)
    keep = (f < 5).all(axis=1)
    assert anim.n_vertices == 5
    np.testing.assert_array_equal(anim.faces, f[keep])
    np.testing.assert_array_equal(anim.frames, frames[:, :5])


# ------------------------------------------------------------------------------------------------
# OBJ dialects
# ------------------------------------------------------------------------------------------------
def test_obj_slashes_negative_indices_comments_and_extras(tmp_path):
    v, f = octahedron()
    lines = ["# comment", "mtllib x.mtl", "o thing"]
    for k, (x, y, z) in enumerate(v.tolist()):
        lines.append(f"v {x} {y} {z}")
        lines.append(f"vt 0.{k} 0.5")
        lines.append("vn 0 0 1")
    lines.append("g body")
    for n, (a, b, c) in enumerate(f.tolist()):
        if n % 3 == 0:
            lines.append(f"f {a + 1}/{a + 1}/{a + 1} {b + 1}/{b + 1}/{b + 1} {c + 1}/{c + 1}/{c + 1}")
        elif n % 3 == 1:
            lines.append(f"f {a - 6}//1 {b - 6}//1 {c - 6}//1")  # relative: -6 is the first vertex
        else:
            lines.append(f"f  {a + 1}/1\t{b + 1}/2 {c + 1}/3 ")
    (tmp_path / "a.obj").write_text("\r\n".join(lines) + "\r\n")
    verts, faces = exchange.read_frame(tmp_path / "a.obj")
    np.testing.assert_array_equal(verts, v)
    np.testing.assert_array_equal(faces, f)


def test_obj_trailing_comments(tmp_path):
    v, f = octahedron()
    lines = ["# header"] + [f"v {x} {y} {z} # vertex" for x, y, z in v.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}  # face" for a, b, c in f.tolist()]
    (tmp_path / "c.obj").write_text("\n".join(lines))
    verts, faces = exchange.read_frame(tmp_path / "c.obj")
    np.testing.assert_array_equal(verts, v)
    np.testing.assert_array_equal(faces, f)


def test_obj_vertex_colors_are_ignored(tmp_path):
    v, f = octahedron()
    lines = [f"v {x} {y} {z} 0.5 0.5 0.5" for x, y, z in v.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f.tolist()]
    (tmp_path / "c.obj").write_text("\n".join(lines))
    verts, faces = exchange.read_frame(tmp_path / "c.obj")
    np.testing.assert_array_equal(verts, v)
    np.testing.assert_array_equal(faces, f)


# ------------------------------------------------------------------------------------------------
# planted problems -> SequenceError naming file and frame
# ------------------------------------------------------------------------------------------------
def corrupt(folder: Path, name: str, edit):
    p = folder / name
    p.write_text(edit(p.read_text()))


def test_missing_folder(tmp_path):
    with pytest.raises(SequenceError, match=r"nope: no such folder or file"):
        exchange.load_sequence(tmp_path / "nope")


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(SequenceError, match=r"empty: folder holds no frame files"):
        exchange.load_sequence(tmp_path / "empty")


def test_glob_matching_nothing(tmp_path):
    with pytest.raises(SequenceError, match=r"pattern matches no frame files"):
        exchange.load_sequence(str(tmp_path / "*.obj"))


def test_empty_file(seq):
    folder = seq[0]
    (folder / "3.obj").write_text("")
    with pytest.raises(SequenceError, match=r"^3\.obj \(frame 3\): empty file$"):
        exchange.load_sequence(folder)


def test_garbled_vertex(seq):
    folder = seq[0]
    text = (folder / "2.obj").read_text().splitlines()
    text[3] = "v 0.5 abc 1"
    (folder / "2.obj").write_text("\n".join(text))
    msg = r"^2\.obj \(frame 2\): cannot parse vertex 4 \(line 4\): 'v 0.5 abc 1'$"
    with pytest.raises(SequenceError, match=msg):
        exchange.load_sequence(folder)


def test_binary_garbage(seq):
    folder = seq[0]
    (folder / "4.obj").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(SequenceError, match=r"^4\.obj \(frame 4\): "):
        exchange.load_sequence(folder)


def test_garbled_face(seq):
    folder = seq[0]
    corrupt(folder, "2.obj", lambda t: t.replace("f 3 2 5", "f 3 two 5"))
    msg = r"^2\.obj \(frame 2\): cannot parse face 2 \(line 8\): 'f 3 two 5'$"
    with pytest.raises(SequenceError, match=msg):
        exchange.load_sequence(folder)


def test_nan_coordinate(seq):
    folder = seq[0]
    text = (folder / "4.obj").read_text().splitlines()
    text[2] = "v 0.0 nan 1.0"
    (folder / "4.obj").write_text("\n".join(text))
    with pytest.raises(SequenceError, match=r"^4\.obj \(frame 4\): non-finite coordinate at vertex 3$"):
        exchange.load_sequence(folder)


def test_vertex_count_differs(seq):
    folder = seq[0]
    corrupt(folder, "3.obj", lambda t: "v 9 9 9\n" + t)
    with pytest.raises(
        SequenceError,
        match=r"^3\.obj \(frame 3\): connectivity differs from 1\.obj \(frame 1\): 7 vertices vs 6$",
    ):
        exchange.load_sequence(folder)


def test_faces_differ(seq):
    folder = seq[0]
    corrupt(folder, "5.obj", lambda t: t.replace("f 4 2 6", "f 4 6 2"))
    with pytest.raises(
        SequenceError,
        match=r"^5\.obj \(frame 5\): connectivity differs from 1\.obj \(frame 1\): "
        r"face 7 is \(4, 6, 2\), expected \(4, 2, 6\)$",
    ):
        exchange.load_sequence(folder)


def test_face_count_differs(seq):
    folder = seq[0]
    corrupt(folder, "2.obj", lambda t: t + "f 1 2 3\n")
    with pytest.raises(SequenceError, match=r"^2\.obj \(frame 2\): connectivity differs .*: 9 faces vs 8$"):
        exchange.load_sequence(folder)


def test_index_out_of_range(seq):
    folder = seq[0]
    corrupt(folder, "1.obj", lambda t: t.replace("f 3 2 5", "f 3 2 7"))
    with pytest.raises(
        SequenceError,
        match=r"^1\.obj \(frame 1\): face 2 \(line 8\) refers to vertex 7 but the file has 6 vertices$",
    ):
        exchange.load_sequence(folder)


def test_index_zero(seq):
    folder = seq[0]
    corrupt(folder, "1.obj", lambda t: t.replace("f 3 2 5", "f 3 0 5"))
    with pytest.raises(SequenceError, match=r"uses vertex index 0 \(OBJ indices start at 1\)"):
        exchange.load_sequence(folder)


def test_quads_are_accepted_and_a_changed_polygon_is_named(seq):
    folder, frames, _ = seq
    for k in range(1, 6):  # faces 2 and 3 of the octahedron, (3, 2, 5) and (2, 4, 5), joined into a quad
        corrupt(folder, f"{k}.obj", lambda t: t.replace("f 3 2 5\nf 2 4 5\n", "f 3 2 4 5\n"))
    anim = exchange.load_sequence(folder)
    assert anim.polygons.size_counts() == {3: 6, 4: 1}
    np.testing.assert_array_equal(anim.faces[1:3], [[2, 1, 3], [2, 3, 4]])  # the quad's fan triangles
    np.testing.assert_array_equal(anim.frames, frames)
    corrupt(folder, "4.obj", lambda t: t.replace("f 3 2 4 5\n", "f 3 2 4\n"))
    with pytest.raises(
        SequenceError,
        match=r"^4\.obj \(frame 4\): connectivity differs from 1\.obj \(frame 1\): face 2 has 3 corners, "
        r"expected 4$",
    ):
        exchange.load_sequence(folder)


def test_no_faces(seq):
    folder = seq[0]
    corrupt(folder, "1.obj", lambda t: "\n".join(x for x in t.splitlines() if not x.startswith("f")))
    with pytest.raises(SequenceError, match=r"^1\.obj \(frame 1\): no faces"):
        exchange.load_sequence(folder)


def test_duplicate_names_in_list(seq, tmp_path):
    folder = seq[0]
    other = tmp_path / "other"
    other.mkdir()
    (other / "1.obj").write_text((folder / "1.obj").read_text())
    with pytest.raises(SequenceError, match=r"two frames are named '1\.obj'"):
        exchange.load_sequence([folder / "1.obj", other / "1.obj"])


def test_require_frames():
    v, f = octahedron()
    anim = Animation(animate(v, 2), f, ["a.obj", "b.obj"])
    exchange.require_frames(anim, 2, "for curvature")
    with pytest.raises(SequenceError, match=r"needs at least 3 frames for torsion, got 2$"):
        exchange.require_frames(anim, 3, "for torsion")


# ------------------------------------------------------------------------------------------------
# cleaning
# ------------------------------------------------------------------------------------------------
def messy():
    """Octahedron + a duplicate of vertex 0 (coincides always), a duplicate of vertex 2 that separates in
    frame 3, an unreferenced vertex, a duplicate face and a face made degenerate by the merge."""
    v, f = octahedron()
    frames = animate(v, 5)
    dup0 = frames[:, 0:1]  # vertex 6: always equal to vertex 0
    touch2 = frames[:, 2:3].copy()  # vertex 7: equal to vertex 2 except in frame 3
    touch2[3] += 0.01
    lonely = frames[:, 5:6] + 3.0  # vertex 8: unreferenced
    frames = np.concatenate([frames, dup0, touch2, lonely], axis=1)
    faces = np.concatenate(
        [
            f,
            [[6, 3, 5]],  # uses the duplicate of 0: after merge equals face 7 (0,3,5) -> duplicate
            [[0, 6, 4]],  # degenerate after the merge
            [[7, 1, 4]],  # uses the touching vertex: stays
            [[4, 2, 0]],  # same vertex set as face 0 (0,2,4), other orientation -> duplicate
        ]
    )
    return frames, faces


def test_cleaning_merges_only_what_coincides_in_every_frame():
    frames, faces = messy()
    cf, cfaces, c = clean.clean_sequence(frames, faces)
    assert c.counts == {"merged_vertices": 1, "unreferenced_vertices": 1, "degenerate_faces": 1,
                        "duplicate_faces": 2}
    assert cf.shape == (5, 7, 3) and cfaces.shape == (9, 3)
    assert c.to_clean[6] == c.to_clean[0]  # merged
    assert c.to_clean[7] not in (c.to_clean[2], -1)  # touches vertex 2 in 4 frames: kept apart
    assert c.to_clean[8] == -1
    # the same map on every frame: cleaned positions are the input positions
    for k in range(5):
        np.testing.assert_array_equal(cf[k][c.to_clean[c.to_clean >= 0]], frames[k][c.to_clean >= 0])
    # round trip to the input order
    np.testing.assert_array_equal(restore_input_order(cf, c), frames)
    field = restore_input_field(np.arange(7.0), c, fill=-1)
    assert field[6] == field[0] and field[8] == -1


def test_per_frame_cleaning_would_break_connectivity_but_ours_does_not():
    frames, faces = messy()
    # vertex 7 coincides with vertex 2 in frames 0,1,2,4 only: per-frame welding would drop it there
    for k in (0, 1, 2, 4):
        assert np.array_equal(frames[k, 7], frames[k, 2])
    cf, cfaces, c = clean.clean_sequence(frames, faces)
    assert cf.shape[1] == 7  # one vertex count for all frames


def test_negative_zero_equals_zero():
    v, f = octahedron()
    frames = animate(v, 3)
    frames = np.concatenate([frames, frames[:, :1]], axis=1)
    frames[:, 6] = 0.0
    frames[:, 0] = -0.0
    cf, cfaces, c = clean.clean_sequence(frames, np.concatenate([f, [[6, 2, 4]]]))
    assert c.counts["merged_vertices"] == 1


def test_clean_identity_on_clean_mesh(seq):
    folder, frames, f = seq
    anim = exchange.load_sequence(folder)
    assert anim.cleaning.is_identity
    assert anim.cleaning.counts == {"merged_vertices": 0, "unreferenced_vertices": 0, "degenerate_faces": 0,
                                    "duplicate_faces": 0}


def test_load_cleans_from_disk(tmp_path):
    frames, faces = messy()
    write_frames(tmp_path / "m", frames, faces)
    anim = exchange.load_sequence(tmp_path / "m")
    raw = exchange.load_sequence(tmp_path / "m", clean=False)
    assert anim.n_vertices == 7 and raw.n_vertices == 9
    np.testing.assert_array_equal(restore_input_order(anim.frames, anim.cleaning), raw.frames)
    s = summary.sequence_summary(anim)
    assert s["vertices"] == 9 and s["faces"] == 12 and s["frames"] == 5
    assert s["cleaning"]["merged_groups"] == [[1, 7]]
    assert s["cleaning"]["coincide_in_frame1_only"] == 2
    assert s["frame_order"] == ["1.obj", "2.obj", "3.obj", "4.obj", "5.obj"]


# ------------------------------------------------------------------------------------------------
# writers
# ------------------------------------------------------------------------------------------------
def test_obj_sequence_round_trip_is_exact(seq, tmp_path):
    folder, frames, f = seq
    anim = exchange.load_sequence(folder)
    out = tmp_path / "out"
    written = exchange.write_obj_sequence(out, anim.frames, anim.faces, anim.names)
    assert [p.name for p in written] == list(anim.names)
    back = exchange.load_sequence(out)
    np.testing.assert_array_equal(back.frames, anim.frames)
    np.testing.assert_array_equal(back.faces, anim.faces)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_obj_precision(tmp_path):
    v, f = octahedron()
    frames = animate(v, 2) + 1e-9
    exchange.write_obj_sequence(tmp_path / "p", frames, f, ["a.obj", "b.off"], precision=6)
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["a.obj", "b.obj"]
    back = exchange.load_sequence(tmp_path / "p")
    np.testing.assert_allclose(back.frames, frames, rtol=1e-5, atol=1e-6)


def test_write_refuses_input_folder_and_non_empty(seq, tmp_path):
    folder, frames, f = seq
    paths = exchange.resolve_frame_paths(folder)
    with pytest.raises(ParameterError, match="output folder is the input folder"):
        exchange.write_obj_sequence(folder, frames, f, [p.name for p in paths], inputs=paths, overwrite=True)
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(ParameterError, match="not empty"):
        exchange.write_obj_sequence(out, frames, f, [p.name for p in paths])
    exchange.write_obj_sequence(out, frames, f, [p.name for p in paths], overwrite=True)
    assert (out / "keep.txt").read_text() == "x" and (out / "5.obj").exists()


def test_write_leaves_nothing_on_error(tmp_path, monkeypatch):
    v, f = octahedron()
    frames = animate(v, 4)
    calls = {"n": 0}
    from meshlab_motion.exchange import obj as obj_module

    real = obj_module._frame_bytes

    def failing(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        return real(*a, **k)

    monkeypatch.setattr(obj_module, "_frame_bytes", failing)
    with pytest.raises(OSError, match="disk full"):
        exchange.write_obj_sequence(tmp_path / "w", frames, f, ["1.obj", "2.obj", "3.obj", "4.obj"])
    assert not (tmp_path / "w").exists()  # not a file, not even the folder it created


def test_write_rejects_bad_arrays(tmp_path):
    v, f = octahedron()
    frames = animate(v, 2)
    frames[1, 0, 0] = np.nan
    with pytest.raises(SequenceError, match="non-finite"):
        exchange.write_obj_sequence(tmp_path / "x", frames, f, ["a.obj", "b.obj"])
    with pytest.raises(ParameterError, match="plain file name"):
        exchange.write_obj_sequence(tmp_path / "x", animate(v, 2), f, ["a.obj", "../b.obj"])
    assert not (tmp_path / "x").exists()


def test_obj_indented_lines_anywhere(tmp_path):
    v, f = octahedron()
    lines = [f"v {x} {y} {z}" for x, y, z in v.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f.tolist()]
    lines = [("   " + x if k > 9 else x) for k, x in enumerate(lines)]
    (tmp_path / "i.obj").write_text("\n".join(lines))
    verts, faces = exchange.read_frame(tmp_path / "i.obj")
    np.testing.assert_array_equal(faces, f)


# ------------------------------------------------------------------------------------------------
# property: cleaning invariants on random messy sequences
# ------------------------------------------------------------------------------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_frames=st.integers(1, 5),
    n_dups=st.integers(0, 4),
    n_touch=st.integers(0, 3),
    n_extra_faces=st.integers(0, 6),
)
def test_cleaning_invariants(seed, n_frames, n_dups, n_touch, n_extra_faces):
    rng = np.random.default_rng(seed)
    v, f = octahedron()
    frames = animate(v, n_frames, seed=seed % 1000)
    n = frames.shape[1]
    # duplicates that coincide in every frame, and "touching" copies that separate in the last frame
    src = rng.integers(0, n, size=n_dups + n_touch)
    extra = frames[:, src].copy()
    if n_frames > 1:
        extra[-1, n_dups:] += 0.5
    frames = np.concatenate([frames, extra], axis=1)
    total = frames.shape[1]
    faces = np.concatenate([f, rng.integers(0, total, size=(n_extra_faces, 3))])
    cf, cfaces, c = clean.clean_sequence(frames, faces)
    # exact restoration of the input vertex order
    np.testing.assert_array_equal(restore_input_order(cf, c), frames)
    # every kept face is a triangle of distinct vertices, no two share a vertex set
    assert (cfaces[:, 0] != cfaces[:, 1]).all() and (cfaces[:, 1] != cfaces[:, 2]).all()
    assert (cfaces[:, 0] != cfaces[:, 2]).all()
    assert len({tuple(sorted(t)) for t in cfaces.tolist()}) == len(cfaces)
    # every cleaned vertex is referenced; counts add up
    assert np.array_equal(np.unique(cfaces), np.arange(cf.shape[1]))
    k = c.counts
    assert cf.shape[1] == total - k["merged_vertices"] - k["unreferenced_vertices"]
    assert cfaces.shape[0] == faces.shape[0] - k["degenerate_faces"] - k["duplicate_faces"]
    # merged vertices coincide in every frame; vertices kept apart differ in some frame
    kept = c.to_clean >= 0
    np.testing.assert_array_equal(cf[:, c.to_clean[kept]], frames[:, kept])
    if n_frames > 1 and n_touch:
        touch = np.arange(n + n_dups, total)
        t, s = c.to_clean[touch], c.to_clean[src[n_dups:]]
        assert ((t != s) | (t == -1)).all()
    # idempotent
    cf2, cfaces2, c2 = clean.clean_sequence(cf, cfaces)
    assert c2.is_identity and np.array_equal(cfaces2, cfaces)


def test_written_files_have_ordinary_permissions(tmp_path):
    """The atomic writer's temporary files (mkstemp: 0600) end up with the umask's permissions."""
    import os
    import stat

    from meshlab_motion.exchange import atomic

    mask = os.umask(0o022)
    try:
        p = atomic.atomic_write_text(tmp_path / "a.txt", "x")
        with atomic.AtomicFiles(tmp_path / "many") as files:
            files.write("b.obj", b"v 0 0 0\n")
    finally:
        os.umask(mask)
    for f in (p, tmp_path / "many" / "b.obj"):
        assert stat.S_IMODE(f.stat().st_mode) == 0o644
