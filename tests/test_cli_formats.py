"""The command line with one-file formats: INPUT may be a file, the output path picks the format,
--prim / --topology reach the readers, outputs over inputs are refused in one line."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from meshlab_motion import exchange
from meshlab_motion.cli import main
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.write import Z_TO_Y_UP

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture
def usd_anim(tmp_path) -> Path:
    pytest.importorskip("pxr")
    src = DATA / "blender-usd" / "anim.usdc"
    if not src.exists():
        pytest.skip("Blender USD fixture not present")
    return Path(shutil.copy(src, tmp_path / "anim.usdc"))


def run(capsys, *argv):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_compress_usd_and_decompress_to_every_format(tmp_path, capsys, usd_anim):
    pytest.importorskip("pygltflib")
    rc, out, err = run(
        capsys, "compress", usd_anim, "-o", tmp_path / "a.mmc", "--reconstruct", tmp_path / "r.usda", "-q"
    )
    assert rc == 0, err
    src = read_raw(usd_anim)
    rec = read_raw(tmp_path / "r.usda")
    assert rec.frames.shape == src.frames.shape and rec.names == src.names
    assert rec.surface.extras["usd"]["prim"] == src.surface.extras["usd"]["prim"]
    outputs = ["o.usdc", "o.glb", "o.pc2", "o.mdd", "objs"]
    try:
        import alembic3d  # noqa: F401

        outputs.append("o.abc")
    except ImportError:
        pass
    for name in outputs:
        rc, out, err = run(capsys, "decompress", tmp_path / "a.mmc", "-o", tmp_path / name)
        assert rc == 0, err
        opts = {"topology": usd_anim} if name.endswith((".pc2", ".mdd")) else {}
        back = exchange.load_sequence(tmp_path / name, clean=False, **opts)
        assert back.n_frames == 10 and back.frames.shape[1] == 209, name
        # Y-up formats get the Z-up stage's coordinates turned, as Blender's exporters do
        want = rec.frames if name.endswith(".usdc") else rec.frames @ Z_TO_Y_UP.T
        np.testing.assert_allclose(back.frames, want, atol=1e-5, err_msg=name)
    rc, _, err = run(capsys, "decompress", tmp_path / "a.mmc", "-o", tmp_path / "o.usdc")
    assert rc == 2 and err.strip().endswith("file exists; pass --overwrite to replace it")
    rc, _, err = run(capsys, "decompress", tmp_path / "a.mmc", "-o", tmp_path / "a.mmc", "--overwrite")
    assert rc == 2 and len(err.strip().splitlines()) == 1


def test_clean_and_validate_one_file_inputs(tmp_path, capsys, usd_anim):
    rc, out, err = run(capsys, "validate", usd_anim, "--frames", "3")
    assert rc == 0 and "frames:   3" in out and "vertices: 209" in out
    rc, out, err = run(capsys, "clean", usd_anim, "-o", tmp_path / "c.usda")
    assert rc == 0 and "wrote 10 frames" in out, err
    rc, _, err = run(capsys, "clean", usd_anim, "-o", usd_anim, "--overwrite")
    assert rc == 2 and "output is an input" in err
    rc, _, err = run(capsys, "clean", usd_anim, "-o", tmp_path / "x.pc2")
    assert rc == 0, err
    rc, _, err = run(capsys, "validate", tmp_path / "x.pc2")
    assert rc == 2 and "--topology MESH" in err and len(err.strip().splitlines()) == 1
    rc, out, err = run(capsys, "validate", tmp_path / "x.pc2", "--topology", usd_anim)
    assert rc == 0 and "frames:   10" in out, err
    rc, _, err = run(capsys, "validate", usd_anim, "--prim", "/nowhere")
    assert rc == 2 and "no prim at /nowhere" in err
    frames_dir = tmp_path / "objs"
    rc, _, err = run(capsys, "clean", usd_anim, "-o", frames_dir)
    assert rc == 0, err
    rc, _, err = run(capsys, "validate", frames_dir, "--prim", "/x")
    assert rc == 2 and "apply to one-file formats" in err
