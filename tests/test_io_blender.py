"""Blender-exported sequences (tests/data/blender-quads, blender-tris; made by samples/blender_export.py with
bpy 5.0.1) read, validated and cleaned, against tests/data/blender-manifest.json: ground truth computed
from Blender's own data, not from the files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import exchange, summary
from meshlab_motion.cli import main
from meshlab_motion.exchange.obj import read_obj_frame

DATA = Path(__file__).resolve().parent / "data"
MANIFEST_PATH = DATA / "blender-manifest.json"


@pytest.fixture(scope="module")
def manifest() -> dict:
    if not MANIFEST_PATH.is_file():
        pytest.skip(f"Blender fixtures not present at {DATA}")
    return json.loads(MANIFEST_PATH.read_text())["fixtures"]


def material_faces(surface) -> dict[str, int]:
    values, index = surface.face_runs("usemtl")
    return {v: int((index == i).sum()) for i, v in enumerate(values)}


def flat_faces(surface) -> int:
    """Faces under ``s 0`` / ``s off``: what Blender's exporter writes for flat-shaded faces."""
    values, index = surface.face_runs("s")
    flat = [i for i, v in enumerate(values) if v in ("0", "off")]
    return int(np.isin(index, flat).sum())


@pytest.mark.parametrize("fixture", ["blender-quads", "blender-tris"])
def test_blender_sequence_reads_as_blender_built_it(manifest, fixture):
    truth = manifest[fixture]
    anim = exchange.load_sequence(DATA / fixture)
    s = anim.polygons
    assert anim.n_frames == truth["frames"] and anim.cleaning.n_original == truth["vertices"]
    assert {str(k): v for k, v in s.size_counts().items()} == truth["polygons_by_corners"]
    assert int(s.face_sizes.sum()) == truth["corners"]
    assert len({tuple(u) for u in s.uv[s.uv_index].tolist()}) == truth["uv_coordinates"]
    assert summary.surface_summary(s)["uv"]["islands"] == truth["uv_islands"]
    assert material_faces(s) == truth["materials"]
    assert flat_faces(s) == truth["flat_polygons"]
    assert [v for _, k, v in s.statements if k == "o"] == [truth["object"]]
    assert [names[0] for names in s.mtllib] == truth["mtl_files"]
    assert all(s.materials[n] == (DATA / fixture / n).read_bytes() for n in truth["mtl_files"])
    lo, hi = anim.bbox()
    np.testing.assert_allclose(lo, truth["bbox_min"], atol=5e-7)  # the files carry 6 decimals
    np.testing.assert_allclose(hi, truth["bbox_max"], atol=5e-7)


def test_blender_flipped_diagonals_are_one_notice(manifest, capsys):
    truth = manifest["blender-tris"]
    anim = exchange.load_sequence(DATA / "blender-tris")
    changes = truth["split_changes_vs_first_frame"]  # quads split otherwise than in frame 1, per frame
    n_frames = sum(1 for c in changes if c)
    first = 1 + next(k for k, c in enumerate(changes) if c)
    # every re-split quad is two triangle rows; by the last frame every quad has flipped once
    assert anim.notices == (
        f"{2 * max(changes)} faces in {n_frames} frames (first: creature{first:04d}.obj (frame {first})) "
        "differ from frame 1 only in how quads/polygons are split into triangles; frame 1's split is used "
        "for every frame",
    )
    first_file = read_obj_frame(DATA / "blender-tris" / "creature0001.obj")
    np.testing.assert_array_equal(anim.faces, first_file.face_corners.reshape(-1, 3))
    assert main(["validate", str(DATA / "blender-tris"), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["notices"] == list(anim.notices)
    assert got["polygons"]["by_size"] == truth["polygons_by_corners"]


def test_blender_quads_clean_gives_the_files_back(tmp_path):
    """clean of a clean Blender sequence: the same f/vt/statement lines, .mtl bytes, positions; normals
    (which move with the mesh) recomputed within the 4 decimals Blender printed."""
    src = DATA / "blender-quads"
    assert main(["clean", str(src), "-o", str(tmp_path)]) == 0
    for k in range(1, 11):
        name = f"creature{k:04d}.obj"
        a = (src / name).read_text().splitlines()
        b = (tmp_path / name).read_text().splitlines()
        assert [x for x in b if x[:2] == "f "] == [x for x in a if x[:2] == "f "]
        # positions with as few digits as read back exactly: no line longer than Blender's %.6f
        vb, va = [x for x in b if x[:2] == "v "], [y for y in a if y[:2] == "v "]
        assert all(len(x) <= len(y) for x, y in zip(vb, va, strict=True))
        keep = ("o ", "s ", "us", "mt", "g ")
        assert [x for x in b if x[:2] in keep] == [x for x in a if x[:2] in keep]
        assert (tmp_path / name.replace(".obj", ".mtl")).read_bytes() == (
            src / name.replace(".obj", ".mtl")
        ).read_bytes()
        ma, mb = read_obj_frame(src / name), read_obj_frame(tmp_path / name)
        np.testing.assert_array_equal(mb.vertices, ma.vertices)
        np.testing.assert_array_equal(mb.uv, ma.uv)
        np.testing.assert_allclose(
            mb.normals[mb.normal_index], ma.normals[ma.normal_index], rtol=0, atol=1.0001e-4
        )


def test_blender_tris_clean_writes_one_split(tmp_path):
    src = DATA / "blender-tris"
    assert main(["clean", str(src), "-o", str(tmp_path)]) == 0
    ref = read_obj_frame(src / "creature0001.obj")
    for k in range(1, 11):
        m = read_obj_frame(tmp_path / f"creature{k:04d}.obj")
        np.testing.assert_array_equal(m.face_corners, ref.face_corners)
        # each corner keeps the texture coordinate it had in frame 1
        np.testing.assert_array_equal(m.uv[m.uv_index], ref.uv[ref.uv_index])
        np.testing.assert_array_equal(m.vertices, read_obj_frame(src / f"creature{k:04d}.obj").vertices)
    back = exchange.load_sequence(tmp_path)
    assert back.notices == ()  # consistent now
