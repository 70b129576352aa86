"""Bad inputs that gave tracebacks or silently wrong results (issue 15): each is one line naming the
file (and frame), exit status 2 from the CLI, nothing left behind."""

from __future__ import annotations

import json
import os
import struct
import warnings
from pathlib import Path

import forge
import numpy as np
import pytest
from golden import make_golden

from meshlab_motion.cli import main
from meshlab_motion.codec import bitstream, decode_bytes
from meshlab_motion.codec.records import encode_names
from meshlab_motion.errors import BitstreamError, SequenceError
from meshlab_motion.exchange.load import load_sequence, read_raw
from meshlab_motion.sequence import MAX_COORDINATE, coordinate_problem

DATA = Path(__file__).resolve().parent / "data"


def one_error_line(capsys, argv) -> str:
    """Run the CLI; assert exit 2 and exactly one stderr line, which is returned."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a numpy warning fails the test
        assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("meshlab-motion: error: "), err
    return err[0].removeprefix("meshlab-motion: error: ")


# ------------------------------------------------------------------ stored frame names


@pytest.mark.parametrize("bad", ["00\x0004.obj", "../0004.obj", "a/0004.obj", "..", ""])
def test_a_stored_frame_name_that_is_no_plain_file_name_is_refused(tmp_path, capsys, bad):
    f = forge.parse(make_golden.GOLDEN.read_bytes())
    names = [f"{k:04d}.obj" for k in range(1, 13)]
    names[3] = bad
    f.section(bitstream.SECTION_NAMES)[:] = encode_names(names, files=False)  # forged
    data = forge.build(f)
    with pytest.raises(BitstreamError, match=r"^x\.mmc: names section: frame 3's name .* not a plain file"):
        decode_bytes(data, name="x.mmc")
    src = tmp_path / "forged.mmc"
    src.write_bytes(data)
    out = tmp_path / "out"
    msg = one_error_line(capsys, ["decompress", str(src), "-o", str(out)])
    assert msg.startswith(f"{src}: names section: frame 3's name")
    assert not out.exists()  # no empty output folder left


def test_a_frame_file_name_that_is_not_utf8_is_refused_before_any_work(tmp_path, capsys):
    src = tmp_path / "frames"
    src.mkdir()
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 {z}\nf 1 2 3\nf 2 4 3\n"
    for k, name in enumerate([b"a0001.obj", b"a\xff0002.obj", b"a0003.obj"]):
        with open(os.fsencode(src) + b"/" + name, "w") as fh:
            fh.write(tri.format(z=0.1 * k))
    out = tmp_path / "x.mmc"
    msg = one_error_line(capsys, ["compress", str(src), "-o", str(out)])
    assert msg.startswith("a\\xff0002.obj (frame 3): the file name is not UTF-8")  # sorted after a0003
    assert not out.exists()
    with pytest.raises(SequenceError, match="not UTF-8"):
        encode_names(["a.obj", "b\udcff.obj"])


# ------------------------------------------------------------------ glTF accessors


def _glb_variant(tmp_path, name, change) -> Path:
    data = (DATA / "blender-gltf" / "anim.glb").read_bytes()
    (jlen,) = struct.unpack_from("<I", data, 12)
    doc, rest = json.loads(data[20 : 20 + jlen]), data[20 + jlen :]
    change(doc, doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]])
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + rest
    path = tmp_path / name
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def _long_view(doc, acc):
    doc["bufferViews"][acc["bufferView"]]["byteLength"] = 2 * doc["buffers"][0]["byteLength"]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d, a: a.update(bufferView=99), "accessor 0: buffer view 99 is missing or malformed"),
        (lambda d, a: a.update(bufferView=-1), "accessor 0: buffer view -1 is missing or malformed"),
        (lambda d, a: a.update(type="SCALAR"), "accessor 0: of type SCALAR, expected VEC3"),
        (lambda d, a: a.update(count=0), r"accessor 0: count 0 \(glTF requires at least 1\)"),
        (_long_view, r"accessor 0: buffer view 0 \(bytes 0\.\.[0-9]+\) runs past the end of its buffer"),
        (lambda d, a: a.update(byteOffset=10**9), "accessor 0: runs past the end of its buffer view"),
    ],
)
def test_bad_gltf_accessors_are_one_line(tmp_path, capsys, change, match):
    pytest.importorskip("pygltflib")
    path = _glb_variant(tmp_path, "bad.glb", change)
    with pytest.raises(SequenceError, match=f"^bad.glb: {match}"):
        read_raw(path)
    assert one_error_line(capsys, ["validate", str(path)]).startswith("bad.glb: accessor 0: ")


def test_non_finite_gltf_values_are_one_line_without_numpy_warnings(tmp_path, capsys):
    pytest.importorskip("pygltflib")
    data = bytearray((DATA / "blender-gltf" / "anim.glb").read_bytes())
    (jlen,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + jlen])
    index = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    at = 20 + jlen + 8 + view.get("byteOffset", 0) + acc.get("byteOffset", 0) + 12 * 5  # vertex 6's x
    data[at : at + 4] = b"\xff\xff\xff\xff"  # a float32 NaN
    path = tmp_path / "nan.glb"
    path.write_bytes(bytes(data))
    msg = one_error_line(capsys, ["validate", str(path)])
    assert msg == f"nan.glb: accessor {index}: non-finite values (a damaged file?)"


# ------------------------------------------------------------------ Alembic


def test_a_damaged_alembic_archive_is_one_line(tmp_path, capsys):
    pytest.importorskip("alembic3d")
    data = bytearray((DATA / "blender-abc" / "anim.abc").read_bytes())
    data[138922] ^= 0xFF  # a child offset of the positions' group: now found by ogawa.check_ogawa
    path = tmp_path / "damaged.abc"
    path.write_bytes(bytes(data))
    with pytest.raises(SequenceError, match=r"^damaged\.abc: damaged Alembic archive: group at byte 138768: "
                       r"data offset 16706439 is outside the file \(140772 bytes\)"):
        read_raw(path)
    msg = one_error_line(capsys, ["validate", str(path)])
    assert msg.startswith("damaged.abc: damaged Alembic archive") and "ERROR" not in msg


def test_non_finite_normals_of_a_damaged_alembic_archive_are_one_line(tmp_path, capsys):
    pytest.importorskip("alembic3d")
    data = bytearray((DATA / "blender-abc" / "anim.abc").read_bytes())
    data[112504 : 112504 + 32] = b"\xff" * 32  # NaN floats inside frame 8's normals
    path = tmp_path / "nan.abc"
    path.write_bytes(bytes(data))
    msg = one_error_line(capsys, ["validate", str(path)])  # and no numpy warning about the cast
    assert msg == "nan.abc /Creature/CreatureMesh (frame 8): non-finite normal values (a damaged archive?)"


def test_a_damaged_usd_file_is_one_line(tmp_path):
    pytest.importorskip("pxr")
    data = bytearray((DATA / "blender-usd" / "anim.usdc").read_bytes())
    data[136589] = 0o147  # one byte of a crate value: pxr raises Tf.ErrorException
    path = tmp_path / "damaged.usdc"
    path.write_bytes(bytes(data))
    with pytest.raises(SequenceError, match=r"^damaged\.usdc: damaged USD file: .*Corrupt asset"):
        read_raw(path)


def test_nan_positions_of_a_point_cache_are_one_line_without_numpy_warnings(tmp_path, capsys):
    data = bytearray((DATA / "blender-cache" / "anim.pc2").read_bytes())
    header, n = 32, 209  # pc2: 32-byte header, then float32 xyz per point per frame
    at = header + 12 * (2 * n + 5)  # frame 3, vertex 6
    data[at : at + 4] = b"\xff\xff\xff\xff"  # NaN
    path = tmp_path / "nan.pc2"
    path.write_bytes(bytes(data))
    rest = DATA / "blender-cache" / "rest.obj"
    msg = one_error_line(capsys, ["validate", str(path), "--topology", str(rest)])
    assert msg == "nan.pc2 (frame 3): non-finite coordinate at vertex 6"  # the file, not a sample name


def test_an_alembic_transform_scaled_to_zero_reads(tmp_path):
    """A parent Xform whose matrix is singular (zeroed here; a scale of 0 hides an object) gave
    LinAlgError from the normals' inverse transpose; its normals have no direction (pinv)."""
    pytest.importorskip("alembic3d")
    data = bytearray((DATA / "blender-scenes" / "mover" / "mover.abc").read_bytes())
    data[10717 : 10717 + 43] = bytes(43)  # one sample of the parent Xform's matrix
    path = tmp_path / "zero.abc"
    path.write_bytes(bytes(data))
    anim = load_sequence(path)
    assert anim.n_frames == 20 and np.isfinite(anim.frames).all()


# ------------------------------------------------------------------ OBJ and coordinates


def _frames(tmp_path, lines_of_frame_2: str) -> Path:
    src = tmp_path / "frames"
    src.mkdir()
    base = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 {z}\n"
    for k in range(1, 4):
        body = lines_of_frame_2 if k == 2 else base.format(z=0.1 * k) + "f 1 2 3\nf 2 4 3\n"
        (src / f"m{k:04d}.obj").write_text(body)
    return src


@pytest.mark.parametrize("face", ["f 1 2 99999999999999999999", "f 1/1 2/2 99999999999999999999/3"])
def test_an_obj_index_beyond_64_bits_is_one_line(tmp_path, capsys, face):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nvt 0 0\nvt 1 0\nvt 0 1\nf 1 2 3\n" + face + "\n"
    src = _frames(tmp_path, text)
    with pytest.raises(SequenceError, match=r"^m0002\.obj \(frame 2\): .*face 2 \(line 9\)"):
        load_sequence(src)
    assert one_error_line(capsys, ["validate", str(src)]).startswith("m0002.obj (frame 2): ")


def test_a_coordinate_too_large_for_the_maths_is_one_line_without_numpy_warnings(tmp_path, capsys):
    src = _frames(tmp_path, "v 0 0 0\nv 1e308 0 0\nv 0 1 0\nv 1 1 0.2\nf 1 2 3\nf 2 4 3\n")
    for cmd in (["validate", str(src)], ["compress", str(src), "-o", str(tmp_path / "x.mmc")]):
        msg = one_error_line(capsys, cmd)
        assert msg.startswith("m0002.obj (frame 2): coordinate 1e+308 at vertex 2 is beyond 1e+30")
    assert not (tmp_path / "x.mmc").exists()


def test_coordinate_problem_finds_the_first_bad_value():
    X = np.zeros((4, 5, 3))
    assert coordinate_problem(X) is None
    X[2, 3, 1] = -2 * MAX_COORDINATE
    X[3, 0, 0] = np.nan
    assert coordinate_problem(X)[:2] == (2, 3)
    X[2, 3, 1] = MAX_COORDINATE  # the limit itself is allowed
    assert coordinate_problem(X) == (3, 0, "non-finite coordinate at vertex 1")
    X[3, 0, 0] = np.inf
    assert coordinate_problem(X)[:2] == (3, 0)


def test_stored_frame_names_that_are_no_file_names_fall_back_to_sample_names():
    """A glTF/USD file's stored frame names are kept only if ``decompress`` can write them as files
    (what the encoder and decoder require of names)."""
    from meshlab_motion.exchange.onefile import names_from_file

    assert names_from_file(["a.obj", "b.obj"], Path("w.glb"), [1], 2) == ("b.obj",)
    for bad in (["a/b.obj", "c.obj"], ["a.obj", "..",], ["a\0.obj", "c.obj"]):
        assert names_from_file(bad, Path("w.glb"), [0, 1], 2) == ("w.0001.obj", "w.0002.obj")


def test_normals_under_a_transform_scaled_to_zero_have_no_direction_there():
    from meshlab_motion.exchange.onefile import world_normals  # the USD and Alembic readers' one rule

    m = np.diag([0.0, 2.0, 1.0, 1.0])  # x scaled to zero
    n = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(world_normals(n, m), [[0, 0, 0], [0, 1, 0]])
