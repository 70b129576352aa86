"""Interop with Blender, the real client: what our commands write, imported by Blender's own importers.

Blender (``bpy`` 5.0.1, Python 3.11 only, about 0.8 GB) lives in its own virtual environment, because bpy
pins ``numpy<2`` and is far too heavy for the dev install. These tests therefore drive it in a
subprocess, ``samples/blender_export.py probe ...``, with the interpreter named by the environment
variable ``MESHLAB_MOTION_BPY_PYTHON`` (or the running interpreter, when it imports bpy itself); without
either they are skipped with that reason. See docs/blender.md.

Inputs are the Blender-exported fixtures under ``tests/data/blender-*`` (made by
``samples/blender_export.py export``); ``tests/data/blender-manifest.json`` is their ground truth,
computed from Blender's own data rather than from the files.

Issue 8 (polygons, UVs, materials, flipped diagonals) is what the first group checks: each command's
output, imported by ``bpy.ops.wm.obj_import``, has the input's polygons, UV layer (within 1/8192 of the
UV range), material slots with the same faces, and positions within the error. These fail until issue 8
is merged. Issue 11 (USD, point caches, glTF) is the second group, marked xfail until it is merged.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import struct
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
PROBE = ROOT / "samples" / "blender_export.py"
MANIFEST = json.loads((DATA / "blender-manifest.json").read_text())
ENV_VAR = "MESHLAB_MOTION_BPY_PYTHON"

UV_STEPS = 8192  # UVs may move by at most 1/8192 of the UV range (issue 8)
LOSSY = 0.01  # lossy outputs: positions within 1 % of the bounding-box diagonal
PRINT_TOL = 1e-6  # lossless outputs: the inputs carry 6 decimals; both sides are parsed to float32
COLOR_TOL = 0.5 / 255  # vertex colours: half an 8-bit step
NORMAL_TOL = 2e-4  # lossless outputs: Blender writes vn with 4 decimals (and normalizes on import)

pytestmark = pytest.mark.slow



def blender_python() -> str:
    """The interpreter that runs Blender, or skip with the reason."""
    exe = os.environ.get(ENV_VAR)
    if not exe:
        if importlib.util.find_spec("bpy") is not None:
            return sys.executable
        pytest.skip(f"Blender not available: set {ENV_VAR} to a Python with bpy 5.0.1 (docs/blender.md)")
    if not Path(exe).is_file():
        pytest.skip(f"{ENV_VAR}={exe} does not exist")
    return exe


@cache
def blender_version(exe: str) -> str:
    out = subprocess.run([exe, "-c", "import bpy; print(bpy.app.version_string)"], capture_output=True,
                         text=True, timeout=120)
    if out.returncode != 0:
        pytest.fail(f"{ENV_VAR}={exe} does not import bpy: {out.stderr.strip().splitlines()[-1:]}")
    return out.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def bpy_python() -> str:
    exe = blender_python()
    version = blender_version(exe)
    if version != MANIFEST["blender_version"]:
        pytest.skip(f"Blender {version} found; the fixtures and checks are for {MANIFEST['blender_version']}")
    return exe


def probe(exe: str, kind: str, files, out_json: Path, *, frames=None) -> dict:
    """What Blender's importer sees in ``files`` (see ``samples/blender_export.py probe``)."""
    cmd = [exe, str(PROBE), "probe", kind, *map(str, files), "--json", str(out_json)]
    if frames is not None:
        cmd += ["--frames", str(frames[0]), str(frames[1])]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise AssertionError(f"Blender probe failed ({' '.join(cmd)}):\n{res.stderr[-3000:]}")
    return json.loads(out_json.read_text())


def cli(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    """Run ``python -m meshlab_motion ARGS`` on this checkout; fail with its stderr if it fails."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    res = subprocess.run([sys.executable, "-m", "meshlab_motion", *map(str, args)], capture_output=True,
                         text=True, cwd=cwd, env=env, timeout=900)
    if res.returncode != 0:
        raise AssertionError(f"meshlab-motion {' '.join(map(str, args))} exited {res.returncode}: "
                             f"{res.stderr.strip()[-2000:]}")
    return res


def obj_files(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() == ".obj")


# ----------------------------------------------------------------------------------------------------
# Blender's view of the inputs (once per module)

_input_views: dict[str, list[dict]] = {}


def input_view(exe: str, fixture: str, tmp_dir: Path) -> list[dict]:
    if fixture not in _input_views:
        files = [DATA / fixture / f for f in MANIFEST["fixtures"][fixture]["files"]]
        _input_views[fixture] = probe(exe, "obj", files, tmp_dir / f"input-{fixture}.json")["files"]
    return _input_views[fixture]


@pytest.fixture(scope="module")
def module_tmp(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("blender-interop")


def test_manifest_describes_blender_inputs(bpy_python, module_tmp):
    """The fixtures as Blender reads them agree with the manifest (sanity of the ground truth itself)."""
    for fixture in ("blender-quads", "blender-tris", "blender-vcolor"):
        truth = MANIFEST["fixtures"][fixture]
        view = input_view(bpy_python, fixture, module_tmp)
        assert len(view) == truth["frames"]
        for v in view:
            assert v["objects"] == [truth["object"]]
            assert v["vertices"] == truth["vertices"]
            assert corner_histogram(v["loop_total"]) == truth["polygons_by_corners"]
            assert material_counts(v) == truth["materials"]
            assert v["material_slots"] == truth["material_slots"]
            assert len({tuple(u) for u in v["uv"]}) == truth["uv_coordinates"]
            assert sum(v["flat"]) == truth["flat_polygons"]


# ----------------------------------------------------------------------------------------------------
# comparisons


def corner_histogram(loop_total) -> dict[str, int]:
    k, c = np.unique(np.asarray(loop_total), return_counts=True)
    return {str(int(a)): int(b) for a, b in zip(k, c, strict=True)}


def material_counts(view: dict) -> dict[str, int]:
    names, counts = np.unique([str(m) for m in view["polygon_materials"]], return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts, strict=True)}


def polygons(view: dict) -> list[tuple[int, ...]]:
    cv = np.asarray(view["corner_verts"])
    return [tuple(p.tolist()) for p in np.split(cv, np.cumsum(view["loop_total"])[:-1])]


def uv_tolerance(view: dict) -> float:
    uv = np.asarray(view["uv"])
    return float(np.ptp(uv, axis=0).max()) / UV_STEPS


def check_counts(got: dict, truth: dict, where: str):
    """Object, vertex, polygon and per-material face counts against the manifest."""
    assert got["objects"] == [truth["object"]], f"{where}: objects {got['objects']}"
    assert got["vertices"] == truth["vertices"], f"{where}: {got['vertices']} vertices"
    hist = corner_histogram(got["loop_total"])
    assert hist == truth["polygons_by_corners"], f"{where}: polygons by corners {hist}"
    slots = got["material_slots"]
    assert slots == truth["material_slots"], f"{where}: material slots {slots}"
    counts = material_counts(got)
    assert counts == truth["materials"], f"{where}: faces per material {counts}"


def check_same_polygons(got: dict, ref: dict, where: str):
    """Quads/n-gons: the same polygons in the same order, corners in the same order."""
    assert got["objects"] == ref["objects"], f"{where}: objects {got['objects']} != {ref['objects']}"
    assert corner_histogram(got["loop_total"]) == corner_histogram(ref["loop_total"]), where
    assert got["loop_total"] == ref["loop_total"], f"{where}: polygon sizes or order differ"
    assert got["corner_verts"] == ref["corner_verts"], f"{where}: polygon corners differ"


def check_same_attributes(got: dict, ref: dict, where: str):
    """Per-corner UVs within 1/8192 of the UV range, material slots with the same faces, .mtl content."""
    assert got["uv"] is not None, f"{where}: no UV layer"
    du = np.abs(np.asarray(got["uv"]) - np.asarray(ref["uv"])).max()
    assert du <= uv_tolerance(ref), f"{where}: UVs moved by {du:.3g} > {uv_tolerance(ref):.3g}"
    assert got["material_slots"] == ref["material_slots"], f"{where}: material slots differ"
    assert got["polygon_materials"] == ref["polygon_materials"], f"{where}: faces changed material"
    assert got["materials"] == ref["materials"], f"{where}: .mtl content (colours, texture names) differs"


def check_positions(got: dict, ref: dict, tol: float, where: str):
    d = np.abs(np.asarray(got["positions"]) - np.asarray(ref["positions"])).max()
    assert d <= tol, f"{where}: positions off by {d:.3g} > {tol:.3g}"
    return float(d)


# ----------------------------------------------------------------------------------------------------
# issue 8: OBJ outputs of our commands, imported by Blender


def run_command(mode: str, fixture: str, tmp: Path) -> tuple[Path, float]:
    """Run one of our commands on a fixture; return (output folder, allowed position error)."""
    src = DATA / fixture
    out = tmp / f"{mode}-{fixture}"
    diag = MANIFEST["fixtures"][fixture]["bbox_diagonal"]
    if mode == "clean":
        cli("clean", src, "-o", out)
        return out, PRINT_TOL
    report = tmp / f"{mode}-{fixture}.json"
    if mode == "decompress":
        mmc = tmp / f"{fixture}.mmc"
        cli("compress", src, "-o", mmc, "--report", report, "-q")
        cli("decompress", mmc, "-o", out, "-q")
    elif mode == "reconstruct":
        # in memory; factor 30 (not the default 90) keeps a 209-vertex mesh inside the 1 % bound
        cli("compress", src, "--factor", "30", "--reconstruct", out, "--report", report, "-q")
    else:
        raise ValueError(mode)
    rep = json.loads(report.read_text())
    reported = rep["max_error"] * rep["bbox_diagonal"]  # the report gives it as a fraction of the diagonal
    assert reported <= LOSSY * diag, f"{mode}: the tool itself reports {reported:.3g} > 1 % of the diagonal"
    return out, min(LOSSY * diag, reported + PRINT_TOL)


MODES = ["clean", "decompress", "reconstruct"]


def check_polygon_output(got: list[dict], ref: list[dict], truth: dict, tol: float, what: str) -> None:
    """Blender's view of a written polygon sequence against its view of the input, frame by frame."""
    assert len(got) == len(ref) == truth["frames"], f"{what}: {len(got)} frames, expected {truth['frames']}"
    for k, (g, r) in enumerate(zip(got, ref, strict=True)):
        where = f"{what} frame {k + 1}"
        check_counts(g, truth, where)
        check_same_polygons(g, r, where)
        check_same_attributes(g, r, where)
        assert g["flat"] == r["flat"], f"{where}: flat/smooth shading differs"
        check_positions(g, r, tol, where)
        if tol <= PRINT_TOL:  # lossless: the input's normals themselves (vn carry 4 decimals)
            dn = np.abs(np.asarray(g["corner_normals"]) - np.asarray(r["corner_normals"])).max()
            assert dn <= NORMAL_TOL, f"{where}: normals changed by {dn:.3g}"
        if r["colors"] is not None:
            assert g["colors"] is not None, f"{where}: vertex colours lost"
            dc = np.abs(np.asarray(g["colors"]["srgb"]) - np.asarray(r["colors"]["srgb"])).max()
            assert dc <= COLOR_TOL, f"{where}: vertex colours off by {dc:.3g}"


def check_consistent_split_output(got: list[dict], ref: list[dict], truth: dict, tol: float, what: str):
    """A triangulated sequence whose diagonals flipped, written back with one split for every frame.

    Each written triangle must be one the input had in some frame, with that triangle's material and
    corner UVs; the split must be the same in every frame; counts as in the manifest.
    """
    assert len(got) == len(ref) == truth["frames"], f"{what}: {len(got)} frames, expected {truth['frames']}"
    seen: dict[frozenset, tuple[str, dict[int, tuple[float, float]], bool]] = {}
    for r in ref:
        uv = np.asarray(r["uv"])
        for t, (tri, mat) in enumerate(zip(polygons(r), r["polygon_materials"], strict=True)):
            seen[frozenset(tri)] = (mat, {v: tuple(uv[3 * t + c]) for c, v in enumerate(tri)}, r["flat"][t])
    tol_uv = uv_tolerance(ref[0])
    first = [frozenset(t) for t in polygons(got[0])]
    for k, (g, r) in enumerate(zip(got, ref, strict=True)):
        where = f"{what} frame {k + 1}"
        check_counts(g, truth, where)
        assert g["materials"] == r["materials"], f"{where}: .mtl content differs"
        tris = [frozenset(t) for t in polygons(g)]
        assert tris == first, f"{where}: the split is not the same in every frame"
        assert g["uv"] is not None, f"{where}: no UV layer"
        uv = np.asarray(g["uv"])
        for t, (tri, mat) in enumerate(zip(polygons(g), g["polygon_materials"], strict=True)):
            key = frozenset(tri)
            assert key in seen, f"{where}: triangle {tri} is in no input frame"
            assert mat == seen[key][0], f"{where}: triangle {tri} changed material"
            assert g["flat"][t] == seen[key][2], f"{where}: triangle {tri} changed flat/smooth shading"
            for c, v in enumerate(tri):
                du = np.abs(uv[3 * t + c] - np.asarray(seen[key][1][v])).max()
                assert du <= tol_uv, f"{where}: UV of vertex {v} in {tri} moved by {du:.3g}"
        check_positions(g, r, tol, where)


def written_frames(out: Path, truth: dict) -> list[Path]:
    written = obj_files(out)
    assert [p.name for p in written] == truth["files"], "frame files (names and count) differ"
    assert sorted(p.name for p in out.glob("*.mtl")) == truth["mtl_files"], "per-frame .mtl files differ"
    return written


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("fixture", ["blender-quads", "blender-vcolor"])
def test_polygon_sequence_back_into_blender(bpy_python, module_tmp, tmp_path, fixture, mode):
    """Quads, triangles and an n-gon with UVs, two materials and flat/smooth faces survive each command."""
    truth = MANIFEST["fixtures"][fixture]
    ref = input_view(bpy_python, fixture, module_tmp)
    out, tol = run_command(mode, fixture, tmp_path)
    got = probe(bpy_python, "obj", written_frames(out, truth), tmp_path / "out.json")["files"]
    check_polygon_output(got, ref, truth, tol, f"{mode} {fixture}")


@pytest.mark.parametrize("mode", MODES)
def test_flipped_diagonals_back_into_blender(bpy_python, module_tmp, tmp_path, mode):
    """Triangulated frames whose quad diagonals flip: one consistent split, taken from the input's own."""
    fixture = "blender-tris"
    truth = MANIFEST["fixtures"][fixture]
    assert max(truth["split_changes_vs_first_frame"]) > 0, "the fixture is meant to have flipped diagonals"
    ref = input_view(bpy_python, fixture, module_tmp)
    out, tol = run_command(mode, fixture, tmp_path)
    got = probe(bpy_python, "obj", written_frames(out, truth), tmp_path / "out.json")["files"]
    check_consistent_split_output(got, ref, truth, tol, f"{mode} {fixture}")


# The checks above, tried on outputs made by hand: what a correct tool writes passes, and each kind of
# loss is caught. These need Blender but not issue 8, so they pass today.


def copy_fixture(fixture: str, dst: Path, edit=None) -> Path:
    """Copy a fixture folder; ``edit(k, name, text) -> text`` may change each OBJ (k = 0-based frame)."""
    dst.mkdir(parents=True)
    files = sorted((DATA / fixture).iterdir())
    objs = [p for p in files if p.suffix == ".obj"]
    for p in files:
        text = p.read_text()
        if edit is not None and p in objs:
            text = edit(objs.index(p), p.name, text)
        if text is not None:
            (dst / p.name).write_text(text)
    return dst


def shift_first_vt(k, name, text, by):
    lines = text.split("\n")
    i = next(i for i, line in enumerate(lines) if line.startswith("vt "))
    u, v = map(float, lines[i].split()[1:3])
    lines[i] = f"vt {u + by:.6f} {v:.6f}"
    return "\n".join(lines)


def drop_uvs(k, name, text):
    lines = [line for line in text.split("\n") if not line.startswith("vt ")]
    return "\n".join(re.sub(r"(\d+)/\d+/(\d+)", r"\1//\2", line) if line.startswith("f ") else line
                     for line in lines)


def smooth_everything(k, name, text):
    """Drop the normals and mark every face smooth: Blender then shades the flat panel smooth."""
    lines = [line for line in text.split("\n") if not line.startswith("vn ")]
    lines = ["s 1" if line.startswith("s ") else line for line in lines]
    return "\n".join(re.sub(r"(\d+)/(\d+)/\d+", r"\1/\2", line) if line.startswith("f ") else line
                     for line in lines)


def swap_materials(k, name, text):
    return text.replace("usemtl Skin", "usemtl TMP").replace("usemtl Cloth", "usemtl Skin").replace(
        "usemtl TMP", "usemtl Cloth")


def nudge_vertices(k, name, text, by):
    out = []
    for line in text.split("\n"):
        if line.startswith("v "):
            x, *rest = line.split()[1:]
            line = " ".join(["v", f"{float(x) + by:.6f}", *rest])
        out.append(line)
    return "\n".join(out)


@pytest.mark.parametrize("fixture", ["blender-quads", "blender-vcolor"])
def test_polygon_checks_accept_the_input_and_catch_losses(bpy_python, module_tmp, tmp_path, fixture):
    truth = MANIFEST["fixtures"][fixture]
    ref = input_view(bpy_python, fixture, module_tmp)
    step = uv_tolerance(ref[0])

    def view(folder):
        return probe(bpy_python, "obj", written_frames(folder, truth), folder.with_suffix(".json"))["files"]

    check_polygon_output(view(copy_fixture(fixture, tmp_path / "same")), ref, truth, PRINT_TOL, "copy")
    lossy = copy_fixture(fixture, tmp_path / "nudged", lambda k, n, t: nudge_vertices(k, n, t, 0.001))
    check_polygon_output(view(lossy), ref, truth, 0.0011, "nudged copy")
    with pytest.raises(AssertionError, match="positions off"):
        check_polygon_output(view(lossy), ref, truth, PRINT_TOL, "nudged copy")
    moved = copy_fixture(fixture, tmp_path / "uv", lambda k, n, t: shift_first_vt(k, n, t, 3 * step))
    with pytest.raises(AssertionError, match="UVs moved"):
        check_polygon_output(view(moved), ref, truth, PRINT_TOL, "UV moved")
    swapped = copy_fixture(fixture, tmp_path / "mat", swap_materials)
    with pytest.raises(AssertionError, match="material"):
        check_polygon_output(view(swapped), ref, truth, PRINT_TOL, "materials swapped")
    no_uv = copy_fixture(fixture, tmp_path / "nouv", drop_uvs)
    with pytest.raises(AssertionError, match="UV"):
        check_polygon_output(view(no_uv), ref, truth, PRINT_TOL, "UVs dropped")
    all_smooth = copy_fixture(fixture, tmp_path / "smooth", smooth_everything)
    with pytest.raises(AssertionError, match="flat/smooth"):
        check_polygon_output(view(all_smooth), ref, truth, 0.0011, "flat faces made smooth")
    tris = DATA / "blender-tris"
    triangulated = copy_fixture(fixture, tmp_path / "tri", lambda k, n, t: (tris / n).read_text())
    with pytest.raises(AssertionError, match="polygons by corners"):
        check_polygon_output(view(triangulated), ref, truth, PRINT_TOL, "triangulated")


def test_split_checks_accept_one_consistent_split_and_catch_flips(bpy_python, module_tmp, tmp_path):
    fixture = "blender-tris"
    truth = MANIFEST["fixtures"][fixture]
    ref = input_view(bpy_python, fixture, module_tmp)
    first = (DATA / fixture / truth["files"][0]).read_text().split("\n")
    keep = [line for line in first if not line.startswith("v ")]  # frame 1's faces, UVs, normals, materials

    def consistent(k, name, text):  # what clean should write: each frame's positions, frame 1's split
        vs = [line for line in text.split("\n") if line.startswith("v ")]
        head = [line for line in keep if line.startswith(("#", "mtllib", "o "))]
        return "\n".join(head + vs + [line for line in keep if not line.startswith(("#", "mtllib", "o "))])

    def view(folder):
        return probe(bpy_python, "obj", written_frames(folder, truth), folder.with_suffix(".json"))["files"]

    check_consistent_split_output(view(copy_fixture(fixture, tmp_path / "ok", consistent)), ref, truth,
                                  PRINT_TOL, "consistent split")
    with pytest.raises(AssertionError, match="not the same in every frame"):
        check_consistent_split_output(view(copy_fixture(fixture, tmp_path / "raw")), ref, truth, PRINT_TOL,
                                      "input as is")
    swapped = copy_fixture(fixture, tmp_path / "mat",
                           lambda k, n, t: swap_materials(k, n, consistent(k, n, t)))
    with pytest.raises(AssertionError, match="material"):
        check_consistent_split_output(view(swapped), ref, truth, PRINT_TOL, "materials swapped")


# ----------------------------------------------------------------------------------------------------
# issue 11: USD, point caches and glTF written by us, read by Blender


def animation_error(got: dict, ref: dict, tol: float, what: str, *, by_nearest: bool = False) -> float:
    assert got["frames"] == ref["frames"], f"{what}: {got['frames']} frames, expected {ref['frames']}"
    P, Q = np.asarray(got["positions"]), np.asarray(ref["positions"])
    if by_nearest:  # glTF: vertices split at seams and reordered; match them at the first frame
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(Q[0]).query(P[0])
        assert dist.max() <= tol, f"{what}: first frame off by {dist.max():.3g}"
        Q = Q[:, idx]
    else:
        assert P.shape == Q.shape, f"{what}: shape {P.shape}, expected {Q.shape}"
    d = float(np.abs(P - Q).max())
    assert d <= tol, f"{what}: positions off by {d:.3g} > {tol:.3g}"
    return d


def compress_decompress(src, out: Path, tmp: Path, *extra) -> Path:
    mmc = tmp / "x.mmc"
    cli("compress", src, *extra, "-o", mmc, "-q")
    cli("decompress", mmc, "-o", out, "-q")
    return out


@pytest.mark.parametrize("suffix", [".usdc", ".usda"])
def test_usd_written_by_us_into_blender(bpy_python, tmp_path, suffix):
    truth = MANIFEST["fixtures"]["blender-usd"]
    src = DATA / "blender-usd" / "anim.usdc"
    ref = probe(bpy_python, "usd", [src], tmp_path / "ref.json")
    diag = truth["bbox_diagonal"]
    out = compress_decompress(src, tmp_path / f"out{suffix}", tmp_path)
    got = probe(bpy_python, "usd", [out], tmp_path / "got.json")
    assert got["vertices"] == truth["vertices"]
    assert corner_histogram(got["loop_total"]) == truth["polygons_by_corners"]
    assert got["fps"] == ref["fps"]
    animation_error(got, ref, LOSSY * diag, f"decompress -o out{suffix}")
    cli("clean", src, "-o", tmp_path / f"clean{suffix}")
    clean = probe(bpy_python, "usd", [tmp_path / f"clean{suffix}"], tmp_path / "clean.json")
    animation_error(clean, ref, PRINT_TOL, f"clean -o clean{suffix}")


def cache_header(path: Path) -> dict:
    data = path.read_bytes()
    if data[:12] == b"POINTCACHE2\0":
        _, _version, n, start, sampling, samples = struct.unpack("<12siiffi", data[:32])
        return {"points": n, "start": start, "sampling": sampling, "frames": samples}
    frames, n = struct.unpack(">ii", data[:8])
    return {"points": n, "frames": frames, "times": np.frombuffer(data[8 : 8 + 4 * frames], ">f4").tolist()}


@pytest.mark.parametrize("cache_name", ["anim.pc2", "anim.mdd"])
def test_point_cache_written_by_us_into_blender_mesh_cache(bpy_python, tmp_path, cache_name):
    truth = MANIFEST["fixtures"]["blender-cache"]
    rest = DATA / "blender-cache" / "rest.obj"
    src = DATA / "blender-cache" / cache_name
    ref = probe(bpy_python, "cache", [rest, src], tmp_path / "ref.json")
    out = compress_decompress(src, tmp_path / f"out{Path(cache_name).suffix}", tmp_path, "--topology", rest)
    assert cache_header(out) == cache_header(src), "cache header (frames, start, sampling/times) not kept"
    got = probe(bpy_python, "cache", [rest, out], tmp_path / "got.json")
    assert got["vertices"] == truth["vertices"]
    animation_error(got, ref, LOSSY * truth["bbox_diagonal"], f"decompress -o {out.name}")


def test_gltf_morph_targets_written_by_us_into_blender(bpy_python, module_tmp, tmp_path):
    truth = MANIFEST["fixtures"]["blender-quads"]
    ref_frames = input_view(bpy_python, "blender-quads", module_tmp)
    ref = {"frames": len(ref_frames), "positions": [r["positions"] for r in ref_frames]}
    out = compress_decompress(DATA / "blender-quads", tmp_path / "out.glb", tmp_path)
    got = probe(bpy_python, "gltf", [out], tmp_path / "got.json")
    distinct = len({tuple(np.round(p, 6)) for p in np.asarray(got["positions"][0])})
    assert distinct == truth["vertices"], f"{distinct} distinct positions, expected {truth['vertices']}"
    animation_error(got, ref, LOSSY * truth["bbox_diagonal"], "decompress -o out.glb", by_nearest=True)


def test_obj_usd_mmc_usd_obj_round_trip_keeps_polygons_uvs_names(bpy_python, module_tmp, tmp_path):
    """OBJ -> USD -> .mmc -> USD -> OBJ: names, polygons and UVs as Blender sees them."""
    fixture = "blender-quads"
    truth = MANIFEST["fixtures"][fixture]
    ref = input_view(bpy_python, fixture, module_tmp)
    cli("clean", DATA / fixture, "-o", tmp_path / "a.usdc")
    compress_decompress(tmp_path / "a.usdc", tmp_path / "b.usdc", tmp_path)
    cli("clean", tmp_path / "b.usdc", "-o", tmp_path / "objs")
    got = probe(bpy_python, "obj", obj_files(tmp_path / "objs"), tmp_path / "got.json")["files"]
    assert len(got) == truth["frames"]
    for k, (g, r) in enumerate(zip(got, ref, strict=True)):
        where = f"OBJ->USD->mmc->USD->OBJ frame {k + 1}"
        check_same_polygons(g, r, where)
        du = np.abs(np.asarray(g["uv"]) - np.asarray(r["uv"])).max()
        assert du <= uv_tolerance(r), f"{where}: UVs moved by {du:.3g}"
        assert g["polygon_materials"] == r["polygon_materials"], where
        check_positions(g, r, LOSSY * truth["bbox_diagonal"], where)


def test_animation_checks_accept_blenders_own_files(bpy_python, module_tmp, tmp_path):
    """The issue-11 checks, fed with Blender's own exports in place of ours: they pass, and catch a shift."""
    quads = input_view(bpy_python, "blender-quads", module_tmp)
    obj_ref = {"frames": len(quads), "positions": [r["positions"] for r in quads]}
    diag = MANIFEST["fixtures"]["blender-quads"]["bbox_diagonal"]
    usd = probe(bpy_python, "usd", [DATA / "blender-usd" / "anim.usdc"], tmp_path / "usd.json")
    abc = probe(bpy_python, "abc", [DATA / "blender-abc" / "anim.abc"], tmp_path / "abc.json")
    rest = DATA / "blender-cache" / "rest.obj"
    pc2 = probe(bpy_python, "cache", [rest, DATA / "blender-cache" / "anim.pc2"], tmp_path / "pc2.json")
    mdd = probe(bpy_python, "cache", [rest, DATA / "blender-cache" / "anim.mdd"], tmp_path / "mdd.json")
    glb = probe(bpy_python, "gltf", [DATA / "blender-gltf" / "anim.glb"], tmp_path / "glb.json")
    # every route gives the OBJ export's animation in Blender's world coordinates (Z up)
    for name, got in [("usd", usd), ("abc", abc), ("pc2", pc2), ("mdd", mdd)]:
        assert got["vertices"] == MANIFEST["fixtures"]["blender-quads"]["vertices"], name
        animation_error(got, obj_ref, 1e-5, name)
    animation_error(glb, obj_ref, 1e-5, "glb", by_nearest=True)
    truth = MANIFEST["fixtures"]["blender-cache"]
    head = truth["pc2_header"]
    assert cache_header(DATA / "blender-cache" / "anim.pc2") == {
        "points": truth["vertices"], "start": head["start_frame"], "sampling": head["sampling"],
        "frames": head["samples"]}
    shifted = {"frames": pc2["frames"], "positions": (np.asarray(pc2["positions"]) + 0.02 * diag).tolist()}
    with pytest.raises(AssertionError, match="positions off"):
        animation_error(shifted, obj_ref, LOSSY * diag, "shifted")
    one_short = {"frames": pc2["frames"] - 1, "positions": pc2["positions"][:-1]}
    with pytest.raises(AssertionError, match="frames"):
        animation_error(one_short, obj_ref, LOSSY * diag, "one frame short")


# ----------------------------------------------------------------------------------------------------
# issue 18: Blender's scenes (rigs, shape keys, several objects, custom normals, colours) through our
# commands and back into Blender, compared with Blender's own evaluated meshes (tests/data/blender-scenes)

SCENES = DATA / "blender-scenes"
SCENE_MANIFEST = json.loads((SCENES / "manifest.json").read_text())
SCENE_TOL = 1e-5  # lossless outputs: every frame within 1e-5 of the scene's bounding-box diagonal
PROBE_KIND = {".usdc": "usd", ".glb": "gltf", "": "obj"}


def scene_probe(exe: str, out: Path, n_frames: int, json_path: Path) -> dict:
    kind = PROBE_KIND[out.suffix]
    files = obj_files(out) if kind == "obj" else [out]
    cmd = [exe, str(PROBE), "probe", "scene", *map(str, files), "--scene-kind", kind,
           "--json", str(json_path)]
    if kind != "obj":  # glTF's importer leaves the scene's range alone: the frames written, from 1
        cmd += ["--frames", "1", str(n_frames)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise AssertionError(f"Blender probe failed ({' '.join(cmd)}):\n{res.stderr[-3000:]}")
    return json.loads(json_path.read_text())


def scene_truth(scene: str) -> tuple[dict, float]:
    """Blender's evaluated world-space positions ``{object: (F, N, 3)}`` and the scene's diagonal."""
    t = np.load(SCENES / scene / "truth.npz")
    pos = {o["name"]: t[f"{o['name']}.positions"].astype(np.float64)
           for o in SCENE_MANIFEST["scenes"][scene]["objects"]}
    allp = np.concatenate([p.reshape(-1, 3) for p in pos.values()])
    return pos, float(np.linalg.norm(allp.max(0) - allp.min(0)))


def nearest_trajectories(P: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Blender's vertex of ``T (F, N, 3)`` nearest to each of ``P (F, n, 3)`` over all frames; every
    one of ``T``'s must be hit (importers split vertices at seams, so counts differ)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(T.transpose(1, 0, 2).reshape(T.shape[1], -1))
    _, idx = tree.query(P.transpose(1, 0, 2).reshape(P.shape[1], -1))
    assert np.unique(idx).size == T.shape[1], "vertices of Blender's mesh with no counterpart"
    return idx


def check_scene(got: dict, scene: str, tol_rel: float, where: str) -> dict:
    """Objects (by name: Blender's USD importer names them after their Mesh prims, as for its own files),
    frames, positions, material names and base colours, vertex colours. Returns per object its
    positions in Blender and the matched truth, ``{name: (P, T)}``, both ``(F, n, 3)``."""
    want = SCENE_MANIFEST["scenes"][scene]
    pos, diag = scene_truth(scene)
    by_mesh = {o["mesh"]: o for o in want["objects"]}
    by_name = {o["name"]: o for o in want["objects"]}
    assert got["frames"] == want["frames"], f"{where}: {got['frames']} frames"
    assert len(got["objects"]) == len(want["objects"]), f"{where}: objects {list(got['objects'])}"
    out = {}
    t = np.load(SCENES / scene / "truth.npz")
    for name, o in got["objects"].items():
        ref = by_name.get(name) or by_mesh.get(name)
        assert ref is not None, f"{where}: object {name} is none of {list(by_name)}"
        P, T = np.asarray(o["positions"], dtype=np.float64), pos[ref["name"]]
        idx = nearest_trajectories(P, T)
        err = float(np.linalg.norm(P - T[:, idx], axis=2).max())
        assert err <= tol_rel * diag, f"{where}: {name} off by {err / diag:.3g} of the diagonal"
        out[ref["name"]] = (P, T[:, idx])
        assert [m["name"] for m in o["materials"]] == [m["name"] for m in ref["materials"]], where
        for m, r in zip(o["materials"], ref["materials"], strict=True):
            if not r["images"]:  # a textured base colour is the texture's business
                np.testing.assert_allclose(m["base_color"][:3], r["base_color"][:3], atol=1e-5, err_msg=where)
        if "color_attribute" in ref:
            assert o["colors"] is not None, f"{where}: {name} lost its colours"
            c = np.asarray(o["colors"]["linear"])[:, :3]
            verts = np.asarray(o["colors"].get("corner_verts", np.arange(c.shape[0])))
            truth_c = t[f"{ref['name']}.colors"][idx[verts], :3]
            # Blender keeps imported glTF colours as bytes (sRGB): half a step there is 0.0045 in linear
            tol = 0.0045 if o["colors"]["data_type"] == "BYTE_COLOR" else 1e-5
            np.testing.assert_allclose(c, truth_c, atol=tol, err_msg=where)
    return out


@pytest.mark.parametrize("out", ["x.usdc", "x.glb", "obj"])
@pytest.mark.parametrize("scene", sorted(SCENE_MANIFEST["scenes"]))
def test_scene_cleaned_by_us_into_blender(bpy_python, tmp_path, scene, out):
    """Blender's USD (UsdSkel rig, blend shapes, transforms, colours) -> ``clean`` -> USD, glTF, OBJ:
    Blender imports every object with its name, material and colours, every frame where Blender
    evaluated it (the glTF and OBJ outputs are Y up, which Blender's importers turn back)."""
    want = SCENE_MANIFEST["scenes"][scene]
    cli("clean", SCENES / scene / f"{scene}.usdc", "-o", tmp_path / out)
    got = scene_probe(bpy_python, tmp_path / out, want["frames"], tmp_path / "got.json")
    check_scene(got, scene, SCENE_TOL, f"{scene}.usdc -> clean -> {out}")


@pytest.mark.parametrize("scene", sorted(SCENE_MANIFEST["scenes"]))
def test_scene_compressed_into_blender(bpy_python, tmp_path, scene):
    """Blender's USD -> ``compress --target-kg 0.5 --max-frame-kg auto`` -> ``decompress`` -> USD:
    objects, materials and colours as Blender made them; positions within 1 % of the diagonal, sequence
    KG <= 0.5 % and every frame's KG <= 0.6 % against Blender's evaluated meshes (issue 18)."""
    want = SCENE_MANIFEST["scenes"][scene]
    out = compress_decompress(SCENES / scene / f"{scene}.usdc", tmp_path / "x.usdc", tmp_path,
                              "--target-kg", "0.5", "--max-frame-kg", "auto")
    got = scene_probe(bpy_python, out, want["frames"], tmp_path / "got.json")
    pairs = check_scene(got, scene, LOSSY, f"{scene}.usdc -> mmc -> x.usdc").values()
    P = np.concatenate([p for p, _ in pairs], axis=1)
    T = np.concatenate([t for _, t in pairs], axis=1)
    kg = 100 * np.linalg.norm(P - T) / np.linalg.norm(T - T.mean(axis=1, keepdims=True))
    assert kg <= 0.5 * (1 + 1e-4), f"{scene}: KG {kg:.3f} %"
    C = T - T.mean(axis=1, keepdims=True)
    per_frame = 100 * np.linalg.norm(P - T, axis=(1, 2)) / np.linalg.norm(C, axis=(1, 2))
    assert per_frame.max() <= 0.6, f"{scene}: frame {per_frame.argmax() + 1} at KG {per_frame.max():.3f} %"
