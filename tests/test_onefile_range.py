"""USD and Alembic read by frame range and written by fragment (issue 19 items 1 and 3, one-file formats).

The range readers (``usd.UsdFrames``, ``alembic.AbcFrames``, through ``Format.open``) give the whole
readers' positions exactly (both read the stored float32 values and apply the same transforms in
float64), surface, names and notices; ``compress`` on such a file takes the streaming path and writes
the bytes of the whole-read path. The streamed writers (``FrameStream``) give the whole writers' file
when read back, and an error half-way leaves nothing.
"""

from __future__ import annotations

import dataclasses
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
from meshes import write_wave

from meshlab_motion import codec, exchange, pipeline
from meshlab_motion.codec import EncodeOptions
from meshlab_motion.errors import ParameterError, SequenceError
from meshlab_motion.exchange import alembic, load, usd
from meshlab_motion.sequence import FrameSource

pytest.importorskip("pxr")
pytest.importorskip("alembic3d")

DATA = Path(__file__).parent / "data"
SCENES = DATA / "blender-scenes"
FIXTURES = [DATA / "blender-usd" / "anim.usdc", DATA / "blender-abc" / "anim.abc",
            *sorted(SCENES.glob("*/*.usdc")), *sorted(SCENES.glob("*/*.abc"))]
#: read whole: UsdSkel skinning or blend shapes (``UsdSkel.BakeSkinning`` evaluates the whole stage)
SKINNED = {"face.usdc", "rig.usdc"}


def _module(path: Path):
    return alembic if path.suffix == ".abc" else usd


def _same_surface(a, b) -> list[str]:
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        same = np.array_equal(x, y) if isinstance(x, np.ndarray) or isinstance(y, np.ndarray) else x == y
        if not same:
            out.append(f.name)
    return out


@pytest.mark.parametrize("path", FIXTURES, ids=lambda p: p.name)
def test_the_range_reader_gives_the_whole_readers_frames(path):
    mod = _module(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = mod.read_sequence(path)
        opened = mod.open_range(path, normal_frames_budget=load.CUSTOM_NORMALS_BUDGET)
    if path.name in SKINNED:
        assert opened is None
        return
    reader, surface, names, numbers, notices = opened
    reader = pickle.loads(pickle.dumps(reader))  # what a worker receives
    F = reader.n_frames
    assert (F, reader.n_points) == raw.frames.shape[:2]
    # the stored float32 values, taken to float64 the same way: exactly equal
    np.testing.assert_array_equal(reader(0, F), raw.frames)
    np.testing.assert_array_equal(reader(F // 3, F - 1), raw.frames[F // 3:F - 1])
    assert (names, numbers, notices) == (raw.names, raw.numbers, raw.notices)
    assert _same_surface(surface, raw.surface) == []


@pytest.mark.parametrize("path", [FIXTURES[0], FIXTURES[1]], ids=lambda p: p.name)
def test_a_frame_selection_reads_by_range_too(path):
    mod = _module(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = mod.read_sequence(path, frames="2:9:3")
        reader, surface, names, numbers, _ = mod.open_range(path, frames="2:9:3")
    np.testing.assert_array_equal(reader(0, reader.n_frames), raw.frames)
    assert numbers == raw.numbers == (3, 6, 9) and names == raw.names
    assert _same_surface(surface, raw.surface) == []


@pytest.mark.parametrize("path", FIXTURES, ids=lambda p: p.name)
def test_open_sequence_reads_by_range_and_compress_writes_the_whole_paths_bytes(path, tmp_path, monkeypatch):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src = exchange.open_sequence(path)
        anim = exchange.load_sequence(path)
        assert isinstance(src, FrameSource)
        assert (src.reader is None) == (path.name in SKINNED)  # a skinned stage loads whole
        np.testing.assert_array_equal(src.frames(0, src.n_frames), anim.frames)
        assert _same_surface(src.surface, anim.surface) == []
        opts = EncodeOptions(target_kg=0.5)
        pipeline.compress(path, tmp_path / "range.mmc", options=opts)
        monkeypatch.setattr(exchange.load, "streams_by_range", lambda source: False)  # the whole read
        pipeline.compress(path, tmp_path / "whole.mmc", options=opts)
    assert (tmp_path / "range.mmc").read_bytes() == (tmp_path / "whole.mmc").read_bytes()


def test_workers_read_their_own_samples_and_write_the_same_file(tmp_path):
    path = DATA / "blender-usd" / "anim.usdc"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for w in (1, 2):
            pipeline.compress(path, tmp_path / f"w{w}.mmc", options=EncodeOptions(target_kg=0.5, workers=w,
                                                                                 fragment_frames=4))
    assert (tmp_path / "w1.mmc").read_bytes() == (tmp_path / "w2.mmc").read_bytes()


def test_a_bad_sample_is_named_by_the_range_reader(tmp_path):
    """A non-finite point found by the check pass names the file and the frame, as the whole read does."""
    from pxr import Usd, UsdGeom, Vt

    bad = tmp_path / "bad.usdc"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        anim = exchange.load_sequence(DATA / "blender-scenes" / "panel" / "panel.usdc")
        exchange.write_sequence(bad, anim)
    stage = Usd.Stage.Open(str(bad))
    mesh = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    t = sorted(mesh.GetPointsAttr().GetTimeSamples())[5]
    pts = np.array(mesh.GetPointsAttr().Get(t))
    pts[3, 1] = np.nan
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)), t)
    stage.GetRootLayer().Save()
    message = r"^bad\.usdc \(frame 6\): non-finite coordinate at vertex 4"  # the file, not the stored name
    with pytest.raises(SequenceError, match=message):
        exchange.open_sequence(bad)
    with pytest.raises(SequenceError, match=message):
        exchange.load_sequence(bad)


# --------------------------------------------------------------------------------------------------
# Writers by fragment
# --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fragmented(tmp_path_factory) -> Path:
    """The Blender USD creature (UVs, normals, materials, colours, Z up) coded in four fragments."""
    tmp = tmp_path_factory.mktemp("frag")
    mmc = tmp / "c.mmc"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipeline.compress(DATA / "blender-usd" / "anim.usdc", mmc,
                          options=EncodeOptions(target_kg=0.5, fragment_frames=3))
    assert len(codec.file_info(mmc)["fragments"]) == 4
    return mmc


@pytest.fixture(scope="module")
def wave(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wave")
    src = write_wave(tmp / "wave", n_frames=20)
    mmc = tmp / "w.mmc"
    pipeline.compress(src, mmc, options=EncodeOptions(target_kg=0.5, fragment_frames=5))
    return mmc


@pytest.mark.parametrize("suffix", [".usdc", ".usda", ".usd", ".abc"])
@pytest.mark.parametrize("which", ["fragmented", "wave"])
def test_the_streamed_writer_gives_the_whole_writers_file_read_back(suffix, which, request, tmp_path):
    mmc = request.getfixturevalue(which)
    with warnings.catch_warnings(record=True) as whole_warnings:
        warnings.simplefilter("always")
        dec = codec.decode_file(mmc)
        exchange.write_sequence(tmp_path / f"whole{suffix}", dec.animation, dec.animation.frames)
    with warnings.catch_warnings(record=True) as streamed_warnings:
        warnings.simplefilter("always")
        res = pipeline.decompress(mmc, tmp_path / f"streamed{suffix}")
    assert res.animation is None  # streamed: no whole animation held
    assert sorted(str(w.message).replace("whole", "streamed") for w in whole_warnings) == sorted(
        str(w.message) for w in streamed_warnings)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = load.read_raw(tmp_path / f"whole{suffix}")
        b = load.read_raw(tmp_path / f"streamed{suffix}")
    np.testing.assert_array_equal(a.frames, b.frames)  # float32 in both files: exactly the same values
    assert tuple(n.replace("whole", "streamed") for n in a.names) == b.names and a.numbers == b.numbers
    assert [n for n in _same_surface(a.surface, b.surface) if n != "extras"] == []
    ea, eb = dict(a.surface.extras), dict(b.surface.extras)
    assert ea.pop("source", None) in (None, f"whole{suffix}")
    assert eb.pop("source", None) in (None, f"streamed{suffix}")
    assert ea == eb
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"whole{suffix}", f"streamed{suffix}"])


@pytest.mark.parametrize("suffix", [".usdc", ".usda", ".abc"])
def test_an_error_half_way_leaves_no_file_and_an_existing_one_as_it_was(suffix, fragmented, tmp_path,
                                                                        monkeypatch):
    out = tmp_path / f"o{suffix}"
    module = alembic if suffix == ".abc" else usd
    real, calls = module.FrameStream.write, []

    def failing(self, frames, names, mtllib=()):
        calls.append(1)
        if len(calls) == 3:  # the third fragment
            raise OSError(28, "No space left on device")
        return real(self, frames, names, mtllib)

    monkeypatch.setattr(module.FrameStream, "write", failing)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(OSError, match="No space left"):
            pipeline.decompress(fragmented, out)
        assert list(tmp_path.iterdir()) == []
        out.write_bytes(b"old")
        calls.clear()
        with pytest.raises(OSError, match="No space left"):
            pipeline.decompress(fragmented, out, overwrite=True)
    assert out.read_bytes() == b"old" and list(tmp_path.iterdir()) == [out]


def test_a_stream_given_too_few_frames_keeps_nothing(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        anim = exchange.load_sequence(DATA / "blender-scenes" / "panel" / "panel.usdc")
    for mod, suffix in ((usd, ".usdc"), (alembic, ".abc")):
        out = tmp_path / f"short{suffix}"
        with pytest.raises(ParameterError, match="3 of 8 frames written"):
            with mod.FrameStream(out, anim.polygons, anim.frames.shape[1], 8) as s:
                s.write(anim.frames[:3], anim.names[:3])
        assert list(tmp_path.iterdir()) == []
