"""Messes found in the wild, each with its outcome: CRLF, comments, indented and continued lines, unknown
statements, gaps in frame numbering, missing .mtl files, attributes that change between frames."""

from __future__ import annotations

import json

import numpy as np
import pytest

from meshlab_motion import exchange
from meshlab_motion.cli import main

try:  # the tests folder is not a package (pytest puts it on sys.path)
    from meshes import obj_text, quad_grid
except ImportError:  # pragma: no cover
    from tests.meshes import obj_text, quad_grid


def grid_frames(n_frames=4, nx=4, ny=3):
    v, quads = quad_grid(nx, ny)
    frames = v[None] + 0.1 * np.arange(n_frames)[:, None, None] * np.array([0.0, 0.0, 1.0])
    frames[:, :, 2] += 0.05 * np.sin(v[:, 0])[None]
    uv = v[:, :2] / max(nx, ny)
    return frames, quads, uv


def write_seq(folder, frames, quads, uv=None, names=None, **kwargs):
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [f"{k + 1:04d}.obj" for k in range(len(frames))]
    for k, name in enumerate(names):
        text = obj_text(
            frames[k], quads.tolist(), uv=uv, uv_index=None if uv is None else quads.tolist(), **kwargs
        )
        (folder / name).write_text(text, newline="")
    return names


def test_crlf_comments_tabs_indented_and_continued_lines_read_like_plain_ones(tmp_path):
    frames, quads, uv = grid_frames()
    write_seq(tmp_path / "plain", frames, quads, uv, statements=[(0, "usemtl", "m")])
    plain = exchange.load_sequence(tmp_path / "plain")
    for name in sorted(p.name for p in (tmp_path / "plain").iterdir()):
        lines = (tmp_path / "plain" / name).read_text().splitlines()
        messy = ["# exported by hand", ""]
        for i, line in enumerate(lines):
            if line.startswith("f ") and i % 2:
                toks = line.split()
                line = "f " + toks[1] + " \\\n   " + " ".join(toks[2:])  # a continued line
            elif line.startswith("v ") and i % 3 == 0:
                line = "\t" + line.replace(" ", "\t") + "  # trailing comment"
            elif i % 5 == 0:
                line = "   " + line + " "
            messy.append(line)
        (tmp_path / "messy").mkdir(exist_ok=True)
        (tmp_path / "messy" / name).write_bytes(("\r\n".join(messy) + "\r\n").encode())
    anim = exchange.load_sequence(tmp_path / "messy")
    np.testing.assert_array_equal(anim.frames, plain.frames)
    for name in ("face_sizes", "face_corners", "uv", "uv_index"):
        np.testing.assert_array_equal(getattr(anim.polygons, name), getattr(plain.polygons, name))
    assert anim.polygons.statements == plain.polygons.statements
    assert anim.notices == ()


def test_unknown_statements_are_counted_by_keyword(tmp_path, capsys):
    frames, quads, _ = grid_frames()
    names = write_seq(tmp_path, frames, quads)
    for name in names:
        p = tmp_path / name
        p.write_text("lod 1\nmaplib a.map\nusemap b\n" + p.read_text() + "lod 2\n")
    assert main(["validate", str(tmp_path), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["statements"] == {"unknown_statements": {"lod": 8, "maplib": 4, "usemap": 4}}
    assert main(["validate", str(tmp_path)]) == 0
    assert "statements ignored: lod (8), maplib (4), usemap (4)" in capsys.readouterr().out


def test_gaps_in_frame_numbering_are_reported(tmp_path, capsys):
    frames, quads, _ = grid_frames(9)
    names = [f"anim_{k:04d}.obj" for k in range(1, 11) if k != 5]
    write_seq(tmp_path, frames, quads, names=names)
    assert main(["validate", str(tmp_path)]) == 0
    assert "frame numbers jump from 4 to 6" in capsys.readouterr().out
    assert main(["validate", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frame_number_gaps"] == [[4, 6]]
    assert main(["validate", str(tmp_path), "--frames", "::2", "--json"]) == 0  # 1, 3, 6, 8, 10: 3 -> 6
    assert json.loads(capsys.readouterr().out)["frame_number_gaps"] == [[3, 6]]


def test_missing_mtl_for_some_frames_is_one_notice(tmp_path, capsys):
    frames, quads, _ = grid_frames(5)
    names = [f"{k:04d}.obj" for k in range(1, 6)]
    for k, name in enumerate(names):
        lib = name.replace(".obj", ".mtl")
        text = obj_text(frames[k], quads.tolist(), mtllib=[lib], statements=[(0, "usemtl", "m")])
        (tmp_path / name).write_text(text)
        if k not in (1, 3):
            (tmp_path / lib).write_text("newmtl m\nKd 1 0 0\n")
    anim = exchange.load_sequence(tmp_path)
    assert anim.notices == (
        "material libraries missing for 2 of 5 frames: 0002.obj (0002.mtl), 0004.obj (0004.mtl); "
        "their mtllib lines are kept, the files cannot be written back",
    )
    assert main(["clean", str(tmp_path), "-o", str(tmp_path / "out")]) == 0
    assert "notice: material libraries missing for 2 of 5 frames" in capsys.readouterr().out
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert written == sorted(names + ["0001.mtl", "0003.mtl", "0005.mtl"])
    assert (tmp_path / "out" / "0002.obj").read_text().startswith("mtllib 0002.mtl\n")


@pytest.mark.parametrize(
    ("change", "notice"),
    [
        (
            lambda t: t.replace("vt 0.0 0.0", "vt 0.5 0.0", 1),
            "texture coordinates differ from frame 1 in 1 frames",
        ),
        (
            lambda t: t.replace("usemtl b", "usemtl c"),
            "o/g/s/usemtl statements differ from frame 1 in 1 frames",
        ),
    ],
)
def test_attributes_that_change_in_a_later_frame_are_named(tmp_path, change, notice):
    frames, quads, uv = grid_frames()
    names = write_seq(tmp_path, frames, quads, uv, statements=[(0, "usemtl", "a"), (3, "usemtl", "b")])
    p = tmp_path / names[2]
    p.write_text(change(p.read_text()))
    anim = exchange.load_sequence(tmp_path)
    assert anim.notices == (f"{notice} (first: 0003.obj (frame 3)); frame 1's are used for every frame",)
    assert anim.polygons.face_runs("usemtl")[0] == ("a", "b")


def test_a_mixed_folder_of_obj_ply_and_off_frames(tmp_path):
    """The same quads as OBJ, PLY (ours) and OFF (by hand): one sequence."""
    frames, quads, _ = grid_frames(3)
    (tmp_path / "1.obj").write_text(obj_text(frames[0], quads.tolist()))
    exchange.write_ply(tmp_path / "2.ply", frames[1], exchange.load_sequence(tmp_path / "1.obj").polygons)
    off = ["OFF", f"{len(frames[2])} {len(quads)} 0"] + [" ".join(map(repr, p)) for p in frames[2].tolist()]
    off += ["4 " + " ".join(map(str, q)) for q in quads.tolist()]
    (tmp_path / "3.off").write_text("\n".join(off) + "\n")
    anim = exchange.load_sequence(tmp_path)
    np.testing.assert_array_equal(anim.frames, frames)
    assert anim.polygons.size_counts() == {4: len(quads)} and anim.notices == ()
