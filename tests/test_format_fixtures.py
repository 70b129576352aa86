"""The one-file readers on Blender 5.0.1's own exports (tests/data/blender-*, made by
samples/blender_export.py on h-bpy): frame count, vertex count and positions against the same
animation's OBJ export (its ``v`` lines parsed here), polygons against the OBJ's ``f`` lines, and each
file written back in its own format."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import exchange
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.write import write_sequence

DATA = Path(__file__).resolve().parent / "data"


def fixture(name: str) -> Path:
    path = DATA / name
    if not path.exists():
        pytest.skip(f"Blender fixture {name} not present")
    return path


@pytest.fixture(scope="module")
def obj_truth():
    """``(positions (F, N, 3), sorted polygons)`` of the Blender OBJ export (Y up)."""
    folder = fixture("blender-quads")
    files = sorted(folder.glob("*.obj"))
    pos = np.stack(
        [
            np.array([ln.split()[1:4] for ln in f.read_text().splitlines() if ln.startswith("v ")], float)
            for f in files
        ]
    )
    faces = [ln.split()[1:] for ln in files[0].read_text().splitlines() if ln.startswith("f ")]
    polys = sorted(tuple(int(c.split("/")[0]) - 1 for c in f) for f in faces)
    return pos, polys


def manifest(name):
    return json.loads(fixture("blender-manifest.json").read_text())["fixtures"][name]


def polygons(surface):
    start = np.concatenate([[0], np.cumsum(surface.face_sizes)])
    return sorted(
        tuple(surface.face_corners[start[i] : start[i + 1]].tolist()) for i in range(surface.n_polygons)
    )


def z_up_to_y_up(p):
    """Blender (x, y, z) -> the OBJ exporter's (x, z, -y)."""
    return p[..., [0, 2, 1]] * [1, 1, -1]


def test_blender_usd(tmp_path, obj_truth):
    pytest.importorskip("pxr")
    pos, polys = obj_truth
    m = manifest("blender-usd")
    raw = read_raw(fixture("blender-usd") / "anim.usdc")
    assert raw.frames.shape == (m["frames"], m["vertices"], 3)
    np.testing.assert_allclose(z_up_to_y_up(raw.frames), pos, atol=2e-6)
    assert polygons(raw.surface) == polys
    assert raw.surface.size_counts() == {int(k): v for k, v in m["polygons_by_corners"].items()}
    assert raw.surface.extras["fps"] == m["fps"] and raw.surface.extras["start_frame"] == m["frame_start"]
    assert raw.surface.uv is not None and raw.surface.uv_index.size == m["corners"]
    _, per_face = raw.surface.face_runs("usemtl")
    values, _ = raw.surface.face_runs("usemtl")
    assert {v: int((per_face == i).sum()) for i, v in enumerate(values)} == m["materials"]
    anim = exchange.load_sequence(fixture("blender-usd") / "anim.usdc")
    write_sequence(tmp_path / "back.usdc", anim, anim.frames)
    back = read_raw(tmp_path / "back.usdc")
    np.testing.assert_allclose(back.frames, raw.frames, atol=1e-6)
    assert (
        polygons(back.surface) == polys
        and back.surface.extras["usd"]["prim"] == raw.surface.extras["usd"]["prim"]
    )


def test_blender_gltf(tmp_path, obj_truth):
    pytest.importorskip("pygltflib")
    from scipy.spatial import cKDTree

    pos, _ = obj_truth
    m = manifest("blender-gltf")
    anim = exchange.load_sequence(fixture("blender-gltf") / "anim.glb")
    assert anim.n_frames == m["frames"] and anim.n_vertices == m["vertices"]  # seam copies merged by cleaning
    dist, match = cKDTree(pos[0]).query(anim.frames[0])
    assert dist.max() < 2e-6 and np.unique(match).size == m["vertices"]
    np.testing.assert_allclose(anim.frames, pos[:, match], atol=2e-6)
    assert anim.surface.extras["fps"] == m["fps"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_sequence(tmp_path / "back.glb", anim, anim.frames)
    back = exchange.load_sequence(tmp_path / "back.glb")
    np.testing.assert_allclose(back.frames, anim.frames, atol=1e-6)


@pytest.mark.parametrize("name", ["anim.pc2", "anim.mdd"])
def test_blender_point_caches(tmp_path, obj_truth, name):
    pos, _ = obj_truth
    m = manifest("blender-cache")
    from meshlab_motion.exchange import pointcache

    frames, head = (pointcache.read_pc2 if name.endswith("pc2") else pointcache.read_mdd)(
        fixture("blender-cache") / name
    )
    assert frames.shape == (m["frames"], m["vertices"], 3)
    np.testing.assert_allclose(frames, pos, atol=2e-6)
    if name.endswith("pc2"):
        assert (head["start_frame"], head["sample_rate"]) == (
            m["pc2_header"]["start_frame"],
            m["pc2_header"]["sampling"],
        )
    else:
        np.testing.assert_allclose(head["times"], m["mdd_header"]["times"], rtol=1e-6)
    import importlib.util

    if importlib.util.find_spec("pxr"):  # Blender's USD of the same mesh has the same vertices: a topology
        anim = exchange.load_sequence(
            fixture("blender-cache") / name, topology=fixture("blender-usd") / "anim.usdc"
        )
        np.testing.assert_allclose(anim.frames, pos, atol=2e-6)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            write_sequence(tmp_path / f"usd-{name}", anim)
        assert (tmp_path / f"usd-{name}").read_bytes() == (fixture("blender-cache") / name).read_bytes()
    # with the rest mesh's polygons (a quad OBJ)
    raw = read_raw(fixture("blender-cache") / name, topology=fixture("blender-cache") / "rest.obj")
    assert len(raw.surface.mtllib) == raw.frames.shape[0]  # the rest mesh's library serves every frame
    np.testing.assert_allclose(raw.frames, pos, atol=2e-6)
    anim = exchange.load_sequence(
        fixture("blender-cache") / name, topology=fixture("blender-cache") / "rest.obj"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_sequence(tmp_path / name, anim)
    assert (tmp_path / name).read_bytes() == (fixture("blender-cache") / name).read_bytes()


def test_blender_alembic(tmp_path, obj_truth):
    pytest.importorskip("alembic3d")
    pos, polys = obj_truth
    m = manifest("blender-abc")
    raw = read_raw(fixture("blender-abc") / "anim.abc")
    assert raw.frames.shape == (m["frames"], m["vertices"], 3)
    np.testing.assert_allclose(raw.frames, pos, atol=2e-6)
    assert polygons(raw.surface) == polys
    assert raw.surface.extras["fps"] == m["fps"] and raw.surface.extras["start_frame"] == m["frame_start"]
    assert raw.surface.uv_index.size == m["corners"]
    anim = exchange.load_sequence(fixture("blender-abc") / "anim.abc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_sequence(tmp_path / "back.abc", anim, anim.frames)
    back = read_raw(tmp_path / "back.abc")
    np.testing.assert_allclose(back.frames, raw.frames, atol=1e-6)
    assert polygons(back.surface) == polys
