"""Optional dependencies and the format registry: the extras table (``extras.EXTRAS``) is
``pyproject.toml``'s, every import of the package is declared, a missing extra is one line naming it
(simulated by blocking the import), and every suffix is known once (``exchange.formats``)."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import extras
from meshlab_motion.cli import main
from meshlab_motion.errors import MissingDependencyError
from meshlab_motion.exchange import formats, load_sequence, write_sequence

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
DATA = ROOT / "tests" / "data"

#: import name -> distribution, where they differ
DISTRIBUTION = {"sklearn": "scikit-learn", "PIL": "pillow", "pxr": "usd-core", "imath": "alembic3d",
                "distributed": "dask", "imageio_ffmpeg": "imageio-ffmpeg"}


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower()


def test_the_extras_table_is_pyprojects():
    declared = PROJECT["optional-dependencies"]
    for e in extras.EXTRAS.values():
        assert sorted(declared[e.name]) == sorted(e.requirements), e.name
    everything = {r for e in extras.EXTRAS.values() for r in e.requirements}
    assert everything <= set(declared["all"])  # the design card's set-up: every extra but blender
    assert everything <= set(declared["dev"])  # scripts/bootstrap.sh installs .[dev]: the tests need them
    core = {_name(r) for r in PROJECT["dependencies"]}
    assert not core & {_name(r) for r in everything}, "a package is both core and an extra"


def _third_party_imports(folder: Path):
    std = set(sys.stdlib_module_names)
    for path in folder.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            elif (isinstance(node, ast.Call) and getattr(node.func, "id", None) in ("require", "check")
                  and node.args and isinstance(node.args[0], ast.Constant)):
                names = [node.args[0].value]  # extras.require("pxr", ...)
            else:
                continue
            for n in names:
                top = n.split(".")[0]
                if top not in std and top != "meshlab_motion":
                    yield path.relative_to(ROOT), node.lineno, top


def test_every_import_of_the_package_is_declared():
    core = {_name(r) for r in PROJECT["dependencies"]}
    optional = {_name(r) for e in extras.EXTRAS.values() for r in e.requirements}
    undeclared = []
    for path, line, top in _third_party_imports(ROOT / "meshlab_motion"):
        dist = DISTRIBUTION.get(top, top).lower()
        if dist not in core | optional:
            undeclared.append(f"{path}:{line} imports {top} ({dist}), declared nowhere in pyproject.toml")
        elif dist in optional and top != "imath":  # imath comes with alembic3d, imported after it
            extra = extras.extra_of(top)
            assert top in extra.modules, f"{path}:{line}: {top} must be required through extras.require"
    assert not undeclared, "\n".join(undeclared)


@pytest.mark.parametrize("module", sorted({m for e in extras.EXTRAS.values() for m in e.modules}))
def test_a_missing_extra_is_one_line_naming_it(module, monkeypatch):
    monkeypatch.setitem(sys.modules, module, None)  # import module -> ImportError
    extra = extras.extra_of(module)
    want = (f"the job needs the optional package {extra.packages[0]}: "
            f"pip install 'meshlab-motion[{extra.name}]'")
    with pytest.raises(MissingDependencyError) as err:
        extras.require(module, "the job")
    assert str(err.value) == want and err.value.extra == extra.name
    assert isinstance(err.value, ImportError)  # except ImportError around an optional feature still works
    with pytest.raises(MissingDependencyError, match=re.escape(want)):
        extras.check(module, "the job")  # the check before the work, without importing


def test_commands_without_an_extra_fail_in_one_line_before_any_work(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "pxr", None)
    out = tmp_path / "a.mmc"
    assert main(["compress", str(DATA / "blender-usd" / "anim.usdc"), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["meshlab-motion: error: reading .usdc needs the optional package usd-core: "
                   "pip install 'meshlab-motion[usd]'"]
    assert not out.exists()
    monkeypatch.setitem(sys.modules, "open3d", None)
    gif = tmp_path / "a.gif"
    assert main(["render", str(DATA / "blender-quads"), "-o", str(gif)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == ("meshlab-motion: error: render needs the optional package open3d: "
                       "pip install 'meshlab-motion[render]'")
    assert not any(line.startswith("meshlab-motion: analysing") for line in err)  # refused before the work
    assert not gif.exists()
    monkeypatch.setitem(sys.modules, "polyscope", None)
    assert main(["gui", str(DATA / "blender-quads")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "meshlab-motion: error: gui needs the optional package polyscope: pip install 'meshlab-motion[gui]'"]


def test_formats_lists_every_format_and_what_enables_the_missing(monkeypatch, capsys):
    assert main(["formats"]) == 0
    text = capsys.readouterr().out
    for f in formats.FORMATS:
        assert all(s in text for s in f.suffixes)
    monkeypatch.setitem(sys.modules, "pygltflib", None)
    assert main(["formats"]) == 0
    text = capsys.readouterr().out
    gltf = next(line for line in text.splitlines() if line.startswith("gltf "))
    assert "no: pip install 'meshlab-motion[gltf]' (pygltflib)" in gltf
    assert "install the rest: pip install 'meshlab-motion[gltf]'" in text
    row = next(r for r in formats.format_rows() if r["name"] == "gltf")
    assert not row["installed"] and row["extra"] == "gltf" and row["read"] and row["write"]


def test_the_registry_knows_each_suffix_once_and_drives_the_readers_and_writers(tmp_path):
    suffixes = [s for f in formats.FORMATS for s in f.suffixes]
    assert len(suffixes) == len(set(suffixes))
    assert set(formats.FRAME_SUFFIXES) == {".obj", ".off", ".ply"}
    assert set(formats.FRAME_SUFFIXES).isdisjoint(formats.ONE_FILE_SUFFIXES)
    for f in formats.FORMATS:
        assert f.read is not None
        assert (f.needs is None) or f.needs in extras.extra_of(f.needs).modules
        for s in f.suffixes:
            assert (formats.frame_format(s.upper()) if f.frames else formats.one_file_format(s)) is f
    anim = load_sequence(DATA / "blender-quads")
    for f in formats.FORMATS:  # every writer the registry names, and its reader, on the same frames
        if f.write is None or f.frames or (f.needs and not extras.installed(f.needs)):
            continue
        out = tmp_path / f"anim{f.suffixes[0]}"
        write_sequence(out, anim)
        opts = {"topology": DATA / "blender-quads" / "creature0001.obj"} if f.name == "pointcache" else {}
        back = load_sequence(out, **opts)
        np.testing.assert_allclose(back.frames, anim.frames, atol=1e-5 * np.ptp(anim.frames))


def test_the_meshlab_jobs_refuse_a_missing_extra_before_reading_a_frame(monkeypatch, tmp_path):
    from meshlab_motion import exchange, pipeline

    def no_reading(*args, **kwargs):
        raise AssertionError("a frame was read before the missing extra was named")

    monkeypatch.setattr(exchange, "load_sequence", no_reading)
    monkeypatch.setitem(sys.modules, "pymeshlab", None)
    source = DATA / "blender-quads"
    with pytest.raises(MissingDependencyError, match=r"pip install 'meshlab-motion\[meshlab\]'$"):
        pipeline.export_meshlab(source, tmp_path / "exp")
    with pytest.raises(MissingDependencyError, match=r"pip install 'meshlab-motion\[meshlab\]'$"):
        pipeline.inspect_errors(source, tmp_path / "ins")
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(MissingDependencyError, match=r"a\.mp4: MP4 output needs .*meshlab-motion\[mp4\]'$"):
        pipeline.render(source, tmp_path / "a.mp4")
    assert not any(tmp_path.iterdir())  # nothing written either


def test_importing_the_jobs_and_the_registry_imports_no_optional_package():
    import subprocess

    optional = sorted({m for e in extras.EXTRAS.values() for m in e.modules})
    code = ("import sys, meshlab_motion.pipeline, meshlab_motion.meshset, meshlab_motion.vis.viewer, "
            "meshlab_motion.cli, meshlab_motion.exchange.formats; "
            f"print([m for m in {optional!r} if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert r.stdout.strip() == "[]"
