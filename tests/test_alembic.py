"""Alembic through alembic3d (PyAlembic wheels): archives written here with the library itself are read
back, the writer's output is checked with the library, and the missing-extra error is one line."""

from __future__ import annotations

import gc
import sys
import warnings

import numpy as np
import pytest

from meshlab_motion import exchange
from meshlab_motion.errors import MissingDependencyError, ParameterError, SequenceError
from meshlab_motion.exchange import alembic
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.write import write_sequence
from meshlab_motion.sequence import Surface


def test_reverse_winding():
    sizes = np.array([3, 4])
    assert alembic.reverse_winding(sizes, np.array([0, 1, 2, 3, 4, 5, 6])).tolist() == [2, 1, 0, 6, 5, 4, 3]


def test_missing_library_names_the_extra_and_the_alternative(tmp_path, monkeypatch):
    (tmp_path / "a.abc").write_bytes(b"\0" * 64)
    monkeypatch.setitem(sys.modules, "alembic3d", None)
    with pytest.raises(
        MissingDependencyError,
        match=r"needs the optional package alembic3d: pip install "
        r"'meshlab-motion\[alembic\]'.*convert the file with Blender",
    ):
        read_raw(tmp_path / "a.abc")


abc = pytest.importorskip(
    "alembic3d", reason="alembic3d not installed (pip install 'meshlab-motion[alembic]')"
)


def author_archive(path, frames, sizes, cw_corners, *, fps=25.0, start=1.0, two=False):
    """An archive written with PyAlembic directly (clockwise winding, as Alembic stores polygons)."""
    import imath
    from alembic3d import Abc, AbcCoreAbstract, AbcGeom

    def write():
        archive = Abc.OArchive(str(path))
        ti = archive.addTimeSampling(AbcCoreAbstract.TimeSampling(1.0 / fps, start / fps))
        for name in ("A", "B") if two else ("A",):
            xf = AbcGeom.OXform(archive.getTop(), name)
            schema = AbcGeom.OPolyMesh(xf, f"{name}Shape", ti).getSchema()
            for k in range(frames.shape[0]):
                schema.set(
                    AbcGeom.OPolyMeshSchemaSample(
                        imath.V3fArrayFromBuffer(frames[k].astype(np.float32)),
                        imath.IntArrayFromBuffer(cw_corners.astype(np.int32)),
                        imath.IntArrayFromBuffer(sizes.astype(np.int32)),
                    )
                )
            fs = schema.createFaceSet("metal")
            fs.getSchema().set(
                AbcGeom.OFaceSetSchemaSample(imath.IntArrayFromBuffer(np.array([1], np.int32)))
            )

    write()
    gc.collect()
    return path


def strip(n_frames=4):
    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    frames = np.repeat(P[None], n_frames, axis=0)
    frames[:, :, 2] = 0.25 * np.arange(n_frames)[:, None] * P[None, :, 0]
    sizes = np.array([4, 4])
    ccw = np.array([0, 1, 4, 3, 1, 2, 5, 4])
    return frames, sizes, ccw


def test_read_archive_written_with_pyalembic(tmp_path):
    frames, sizes, ccw = strip()
    cw = alembic.reverse_winding(sizes, ccw)
    path = author_archive(tmp_path / "a.abc", frames, sizes, cw)
    raw = read_raw(path)
    np.testing.assert_allclose(raw.frames, frames, atol=1e-7)
    np.testing.assert_array_equal(raw.surface.face_corners, ccw)
    assert raw.surface.statements == ((0, "o", "A"), (1, "usemtl", "metal"))  # the Xform names the object
    assert raw.surface.extras["fps"] == 25.0 and raw.surface.extras["start_frame"] == 1.0
    assert raw.names == ("a.0001.obj", "a.0002.obj", "a.0003.obj", "a.0004.obj")
    sel = read_raw(path, frames="1:4:2")
    np.testing.assert_allclose(sel.frames, frames[1:4:2], atol=1e-7)
    assert sel.numbers == (2, 4) and sel.surface.extras["start_frame"] == 2.0


def test_several_polymeshes_are_one_sequence_and_bad_files(tmp_path):
    frames, sizes, ccw = strip()
    path = author_archive(tmp_path / "two.abc", frames, sizes, alembic.reverse_winding(sizes, ccw), two=True)
    raw = read_raw(path)
    assert raw.frames.shape == (4, 12, 3)
    assert [st for st in raw.surface.statements if st[1] == "o"] == [(0, "o", "A"), (2, "o", "B")]
    assert [o["prim"] for o in raw.surface.extras["objects"]] == ["/A/AShape", "/B/BShape"]
    assert read_raw(path, prim="/B/BShape").frames.shape == (4, 6, 3)
    assert read_raw(path, prim="B").frames.shape == (4, 6, 3)  # by object name
    with pytest.raises(SequenceError, match="no PolyMesh at /C"):
        read_raw(path, prim="/C")
    (tmp_path / "junk.abc").write_bytes(b"not an archive" * 10)
    with pytest.raises(SequenceError, match=r"junk\.abc: cannot open as Alembic"):
        read_raw(tmp_path / "junk.abc")


def test_writer_round_trip_checked_with_pyalembic(tmp_path):
    from alembic3d import Abc, AbcGeom

    frames, sizes, ccw = strip()
    uv = np.random.default_rng(1).random((8, 2))
    surface = Surface(
        sizes,
        ccw,
        uv=uv,
        uv_index=np.arange(8),
        extras={"fps": 30.0, "start_frame": 5.0},
        statements=((0, "usemtl", "wood"), (1, "usemtl", "metal")),
    )
    names = [f"{k}.obj" for k in range(4)]
    with pytest.warns(UserWarning, match="not stored in Alembic: frame names"):
        (out,) = alembic.write_sequence(tmp_path / "o.abc", frames, surface, names)
    archive = Abc.IArchive(str(out))
    obj = archive.getTop().children[0].children[0]
    schema = AbcGeom.IPolyMesh(obj, Abc.WrapExistingFlag.kWrapExisting).getSchema()
    ts = schema.getTimeSampling()
    assert schema.getNumSamples() == 4
    np.testing.assert_allclose([ts.getSampleTime(i) for i in range(4)], (5.0 + np.arange(4)) / 30.0)
    sample = schema.getValue(
        Abc.ISampleSelector(ts.getSampleTime(2), Abc.ISampleSelector.TimeIndexType.kNearIndex)
    )
    np.testing.assert_allclose(np.array(memoryview(sample.getPositions())), frames[2], atol=1e-7)
    assert list(sample.getFaceIndices()) == alembic.reverse_winding(sizes, ccw).tolist()
    names_fs = schema.getFaceSetNames()
    assert sorted(names_fs[i] for i in range(len(names_fs))) == ["metal", "wood"]
    back = read_raw(out)
    np.testing.assert_allclose(back.frames, frames, atol=1e-7)
    np.testing.assert_array_equal(back.surface.face_corners, ccw)
    np.testing.assert_allclose(back.surface.uv[back.surface.uv_index], uv, atol=1e-7)
    assert back.surface.statements == ((0, "o", "mesh"),) + surface.statements  # the object, named
    with pytest.raises(ParameterError, match="file exists"):
        alembic.write_sequence(out, frames, surface, names)


def test_obj_frames_to_abc_through_write_sequence(tmp_path):
    from meshes import grid

    V, faces = grid(4, 4)
    frames = np.repeat(V[None], 3, axis=0) + np.arange(3)[:, None, None] * 0.1
    exchange.write_obj_sequence(tmp_path / "objs", frames, faces, ["a.obj", "b.obj", "c.obj"])
    anim = exchange.load_sequence(tmp_path / "objs")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_sequence(tmp_path / "x.abc", anim)
    back = exchange.load_sequence(tmp_path / "x.abc")
    np.testing.assert_allclose(back.frames, frames, atol=1e-6)
    np.testing.assert_array_equal(back.faces, faces)
