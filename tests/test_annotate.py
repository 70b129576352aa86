"""Annotated exports: PLY quality/colours/extra properties, .mlp and .mlx, read back with pymeshlab."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import Animation, ParameterError
from meshlab_motion.annotate import annotate_sequence, mlp_text, mlx_text
from meshlab_motion.fields import field_scales
from meshlab_motion.sequence import restore_input_field, restore_input_order
from meshlab_motion.vis import colormap

pymeshlab = pytest.importorskip("pymeshlab")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def sample_dir() -> Path:
    path = ROOT / "samples" / "creature"
    if not path.is_dir():
        pytest.skip(f"bundled sample not present at {path}")
    return path


def read_ply_vertices(path: Path) -> np.ndarray:
    """The vertex element of a binary little-endian PLY as a numpy structured array (test reader)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert "format binary_little_endian 1.0" in header
    n = int(next(ln.split()[2] for ln in header if ln.startswith("element vertex")))
    types = {"double": "<f8", "float": "<f4", "uchar": "u1", "int": "<i4"}
    props, in_vertex = [], False
    for ln in header:
        if ln.startswith("element"):
            in_vertex = ln.startswith("element vertex")
        elif ln.startswith("property") and in_vertex:
            _, t, name = ln.split()
            props.append((name, types[t]))
    return np.frombuffer(data, dtype=np.dtype(props), count=n, offset=end)


def messy_animation():
    """Frames whose cleaning is not the identity: vertex 3 duplicates vertex 1, vertex 6 is unreferenced."""
    from meshlab_motion import clean

    rng = np.random.default_rng(3)
    base = rng.random((7, 3))
    base[3] = base[1]
    frames = np.stack([base + 0.05 * k for k in range(4)])
    faces = np.array([[0, 1, 2], [3, 4, 5], [0, 2, 4]])
    names = [f"f{k:02d}.obj" for k in range(4)]
    cf, cfaces, cleaning = clean.clean_sequence(frames, faces, names)
    return Animation(cf, cfaces, names, cleaning), frames, faces


def test_mlp_and_mlx_are_the_xml_meshlab_reads():
    root = ET.fromstring(mlp_text(["error/a.ply", "error/b & c.ply"], ["a", "b & c"]).split("\n", 1)[1])
    meshes = root.findall("MeshGroup/MLMesh")
    assert [m.get("filename") for m in meshes] == ["error/a.ply", "error/b & c.ply"]
    assert [m.get("label") for m in meshes] == ["a", "b & c"]
    assert all(len(m.find("MLMatrix44").text.split()) == 16 for m in meshes)
    f = ET.fromstring(mlx_text(lo=-2.0, hi=2.0, zero_symmetric=True).split("\n", 1)[1]).find("filter")
    assert f.get("name") == "Colorize by vertex Quality"
    params = {p.get("name"): p.get("value") for p in f.findall("Param")}
    assert params == {"minVal": "-2.0", "maxVal": "2.0", "perc": "0.0", "zeroSym": "true", "colorMap": "4"}
    with pytest.raises(ParameterError, match="colour map"):
        mlx_text(colormap_name="Jet")
    with pytest.raises(ParameterError, match="labels"):
        mlp_text(["a.ply"], [])


def test_annotate_round_trip_through_pymeshlab(tmp_path):
    anim, frames0, faces0 = messy_animation()
    assert not anim.cleaning.is_identity
    rng = np.random.default_rng(0)
    F, N = anim.n_frames, anim.n_vertices
    fields = {"error": rng.random((F, N)) * 0.01, "torsion": rng.normal(size=(F, N)),
              "segment": rng.integers(0, 3, size=(F, N)).astype(float)}
    scales = field_scales(fields)
    summary = annotate_sequence(anim, fields, tmp_path / "out")
    out = tmp_path / "out"
    assert summary["frames"] == F and set(summary["fields"]) == set(fields)
    for name, values in fields.items():
        restored = restore_input_field(values, anim.cleaning)  # (F, 7): input order
        ms = pymeshlab.MeshSet()
        ms.load_project(str(out / f"{name}.mlp"))
        assert ms.mesh_number() == F
        for i in range(F):
            ms.set_current_mesh(i)
            m = ms.current_mesh()
            assert m.vertex_number() == 7  # the input's vertices, unreferenced one included
            np.testing.assert_array_equal(m.face_matrix(), faces0)
            np.testing.assert_allclose(m.vertex_matrix(), frames0[i], atol=1e-12)
            q = m.vertex_scalar_array()
            np.testing.assert_array_equal(q, restored[i].astype(np.float32).astype(np.float64))
            baked = m.vertex_color_matrix()[:, :3]
            expect = colormap.to_uint8(scales[name].colors(restored[i])) / 255.0
            np.testing.assert_allclose(baked, expect, atol=1e-6)
        # the per-field filter script recolours from quality with the same fixed scale (MeshLab's Turbo)
        ms.set_current_mesh(1)
        ms.load_filter_script(str(out / f"recolor_{name}.mlx"))
        ms.apply_filter_script()
        recol = ms.current_mesh().vertex_color_matrix()[:, :3]
        if scales[name].kind == "sequential":
            # MeshLab's Turbo is a coarser table than ours: within 0.1 per channel
            assert np.abs(recol - colormap.to_uint8(scales[name].colors(restored[1])) / 255).max() < 0.1
        else:
            assert recol.shape == (7, 3)
    # the generic script runs on any mesh with quality
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(out / "torsion" / "f00.ply"))
    before = ms.current_mesh().vertex_color_matrix().copy()
    ms.load_filter_script(str(out / "recolor_by_quality.mlx"))
    ms.apply_filter_script()
    assert not np.allclose(ms.current_mesh().vertex_color_matrix(), before)
    # all_fields: every field as an extra float property, quality = error
    v = read_ply_vertices(out / "all_fields" / "f02.ply")
    for name, values in fields.items():
        expect = restore_input_field(values, anim.cleaning)[2].astype(np.float32)
        np.testing.assert_array_equal(v[name], expect)
    np.testing.assert_array_equal(v["quality"], v["error"])
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1), frames0[2])


def test_annotate_validates(tmp_path):
    anim, _, _ = messy_animation()
    with pytest.raises(ParameterError, match="shape"):
        annotate_sequence(anim, {"error": np.zeros((2, 2))}, tmp_path / "o")
    annotate_sequence(anim, {"error": np.zeros((anim.n_frames, anim.n_vertices))}, tmp_path / "o")
    with pytest.raises(ParameterError, match="not empty"):
        annotate_sequence(anim, {"error": np.zeros((anim.n_frames, anim.n_vertices))}, tmp_path / "o")


def test_annotate_geometry_reconstructed(tmp_path):
    anim, frames0, _ = messy_animation()
    recon = anim.frames + 0.5
    annotate_sequence(anim, {"error": np.ones((anim.n_frames, anim.n_vertices))}, tmp_path / "o",
                      geometry=recon)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(tmp_path / "o" / "error" / "f01.ply"))
    np.testing.assert_allclose(ms.current_mesh().vertex_matrix()[:6],
                               restore_input_order(recon, anim.cleaning)[1][:6])


def test_cli_annotate_on_the_sample(tmp_path, sample_dir):
    out = tmp_path / "ann"
    cmd = [sys.executable, "-m", "meshlab_motion", "annotate", str(sample_dir), "-o", str(out),
           "--frames", "6"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "annotate.json").read_text())
    assert set(summary["fields"]) == {"error", "curvature", "torsion", "segment", "cluster"}
    assert (out / "per_frame_kg.png").stat().st_size > 1000
    ms = pymeshlab.MeshSet()
    ms.load_project(str(out / "segment.mlp"))
    assert ms.mesh_number() == 6
    q = ms.current_mesh().vertex_scalar_array()
    assert np.allclose(q, np.rint(q)) and q.min() >= 0  # segment ids
    r2 = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r2.returncode == 2
    assert re.search(r"error: .*not empty", r2.stderr) and len(r2.stderr.strip().splitlines()) <= 2


def test_cli_annotate_and_render_take_a_point_cache_with_its_topology(tmp_path):
    """annotate/render/view take one-file inputs with --topology/--prim like compress (they refused
    --topology, so a point cache could not be inspected)."""
    cache = ROOT / "tests" / "data" / "blender-cache"
    out = tmp_path / "ann"
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "annotate", str(cache / "anim.pc2"),
                        "--topology", str(cache / "rest.obj"), "-o", str(out), "--fields", "error",
                        "--factor", "50"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ply = sorted((out / "error").glob("*.ply"))
    assert [p.name for p in ply] == [f"anim.{k:04d}.ply" for k in range(1, 11)]
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(ply[3]))
    assert ms.current_mesh().vertex_number() == 209
    r = subprocess.run([sys.executable, "-m", "meshlab_motion", "render", str(cache / "anim.pc2"), "-o",
                        str(tmp_path / "x.png")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--topology MESH" in r.stderr.strip().splitlines()[-1]
