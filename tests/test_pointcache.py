"""PC2 and MDD point caches: the byte layout against an independent struct writer, headers kept, frame
selection, topology checks, corrupt files, round trips through load_sequence / write_sequence."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from meshes import grid

from meshlab_motion import exchange
from meshlab_motion.errors import ParameterError, SequenceError
from meshlab_motion.exchange import pointcache
from meshlab_motion.exchange.load import read_raw
from meshlab_motion.exchange.write import write_sequence


def wave(n_frames=5, nx=4, ny=3):
    V, faces = grid(nx, ny)
    t = np.arange(n_frames)[:, None]
    frames = np.repeat(V[None], n_frames, axis=0)
    frames[:, :, 2] = np.sin(0.7 * t + V[None, :, 0]) * 0.25
    return frames.astype(np.float32).astype(np.float64), faces  # exactly representable in float32


def reference_pc2(frames, start, rate) -> bytes:
    """PC2 written value by value with struct (independent of the module's numpy code)."""
    F, N, _ = frames.shape
    out = [
        b"POINTCACHE2\x00",
        struct.pack("<i", 1),
        struct.pack("<i", N),
        struct.pack("<f", start),
        struct.pack("<f", rate),
        struct.pack("<i", F),
    ]
    for f in range(F):
        for v in range(N):
            out.append(struct.pack("<fff", *frames[f, v]))
    return b"".join(out)


def reference_mdd(frames, times, rest=False) -> bytes:
    F, N, _ = frames.shape
    out = [struct.pack(">i", F), struct.pack(">i", N)] + [struct.pack(">f", t) for t in times]
    blocks = [frames[0]] + list(frames) if rest else list(frames)
    for fr in blocks:
        for v in range(N):
            out.append(struct.pack(">fff", *fr[v]))
    return b"".join(out)


@pytest.fixture
def rest_obj(tmp_path):
    frames, faces = wave()
    path = tmp_path / "rest.obj"
    exchange.write_obj(path, frames[0], faces)
    return path


def test_pc2_bytes_match_the_reference_layout():
    frames, _ = wave()
    assert pointcache.pc2_bytes(frames, start_frame=3.0, sample_rate=0.5) == reference_pc2(frames, 3.0, 0.5)


def test_mdd_bytes_match_the_reference_layout():
    frames, _ = wave()
    times = np.arange(5) / 25.0
    assert pointcache.mdd_bytes(frames, times) == reference_mdd(frames, times)
    assert pointcache.mdd_bytes(frames, times, rest_frame=True) == reference_mdd(frames, times, rest=True)


def test_read_reference_pc2_with_topology(tmp_path, rest_obj):
    frames, faces = wave()
    (tmp_path / "a.pc2").write_bytes(reference_pc2(frames, 10.0, 1.0))
    anim = exchange.load_sequence(tmp_path / "a.pc2", topology=rest_obj, clean=False)
    np.testing.assert_array_equal(anim.frames, frames)
    np.testing.assert_array_equal(anim.faces, faces)
    assert anim.names == ("a.0001.obj", "a.0002.obj", "a.0003.obj", "a.0004.obj", "a.0005.obj")
    assert anim.surface.extras["pc2"] == {"start_frame": 10.0, "sample_rate": 1.0}
    assert anim.surface.extras["start_frame"] == 10.0


def test_frame_selection_and_start_frame(tmp_path, rest_obj):
    frames, _ = wave()
    (tmp_path / "a.pc2").write_bytes(reference_pc2(frames, 10.0, 2.0))
    raw = read_raw(tmp_path / "a.pc2", frames="1:5:2", topology=rest_obj)
    np.testing.assert_array_equal(raw.frames, frames[1:5:2])
    assert raw.numbers == (2, 4) and raw.names == ("a.0002.obj", "a.0004.obj")
    assert raw.surface.extras["start_frame"] == 12.0  # 10 + 2 * 1
    with pytest.raises(ParameterError, match="selects none"):
        read_raw(tmp_path / "a.pc2", frames="7:9", topology=rest_obj)


def test_read_reference_mdd_fps_and_rest_block(tmp_path, rest_obj):
    frames, _ = wave()
    times = (np.arange(5) + 1) / 30.0
    for rest in (False, True):
        p = tmp_path / f"m{int(rest)}.mdd"
        p.write_bytes(reference_mdd(frames, times, rest=rest))
        raw = read_raw(p, topology=rest_obj)
        np.testing.assert_array_equal(raw.frames, frames)
        assert raw.surface.extras["fps"] == 30.0
        assert raw.surface.extras["start_frame"] == 1.0
        assert raw.surface.extras["mdd"]["rest_frame"] is rest
        assert bool(raw.notices) is rest


def test_missing_topology_is_one_clear_line(tmp_path):
    frames, _ = wave()
    (tmp_path / "a.pc2").write_bytes(reference_pc2(frames, 1.0, 1.0))
    with pytest.raises(SequenceError, match=r"a\.pc2: a PC2 point cache holds positions.*--topology MESH"):
        exchange.load_sequence(tmp_path / "a.pc2")


def test_topology_vertex_count_must_match(tmp_path):
    frames, _ = wave()
    V, F = grid(3, 3)
    exchange.write_obj(tmp_path / "small.obj", V, F)
    (tmp_path / "a.mdd").write_bytes(reference_mdd(frames, np.arange(5) / 24))
    with pytest.raises(SequenceError, match="cache has 12 points but the topology small.obj has 9 vertices"):
        read_raw(tmp_path / "a.mdd", topology=tmp_path / "small.obj")


def test_corrupt_caches(tmp_path, rest_obj):
    frames, _ = wave()
    good = reference_pc2(frames, 1.0, 1.0)
    (tmp_path / "t.pc2").write_bytes(good[:-20])
    with pytest.raises(SequenceError, match=r"t\.pc2: truncated at frame 5 of 5"):
        read_raw(tmp_path / "t.pc2", topology=rest_obj)
    (tmp_path / "s.pc2").write_bytes(b"POINTCACHE3\0" + good[12:])
    with pytest.raises(SequenceError, match="not a PC2 file"):
        read_raw(tmp_path / "s.pc2", topology=rest_obj)
    (tmp_path / "e.pc2").write_bytes(b"")
    with pytest.raises(SequenceError, match="not a PC2 file"):
        read_raw(tmp_path / "e.pc2", topology=rest_obj)
    mdd = reference_mdd(frames, np.arange(5) / 24)
    (tmp_path / "t.mdd").write_bytes(mdd[: 8 + 20 + 12 * 12 * 2 + 7])
    with pytest.raises(SequenceError, match=r"t\.mdd: truncated at frame 3 of 5"):
        read_raw(tmp_path / "t.mdd", topology=rest_obj)
    (tmp_path / "x.mdd").write_bytes(mdd + b"\0" * 13)
    with pytest.raises(SequenceError, match="bytes after the 5 frames"):
        read_raw(tmp_path / "x.mdd", topology=rest_obj)
    (tmp_path / "h.mdd").write_bytes(struct.pack(">ii", -3, 12))
    with pytest.raises(SequenceError, match="not an MDD file"):
        read_raw(tmp_path / "h.mdd", topology=rest_obj)
    nan = frames.copy()
    nan[3, 7, 1] = np.nan
    (tmp_path / "n.pc2").write_bytes(reference_pc2(nan, 1.0, 1.0))
    with pytest.raises(SequenceError, match=r"^n\.pc2 \(frame 4\): non-finite coordinate at vertex 8"):
        exchange.load_sequence(tmp_path / "n.pc2", topology=rest_obj)


@pytest.mark.parametrize("suffix", [".pc2", ".mdd"])
def test_write_sequence_round_trip_keeps_the_header(tmp_path, rest_obj, suffix):
    frames, _ = wave()
    src = tmp_path / f"src{suffix}"
    if suffix == ".pc2":
        src.write_bytes(reference_pc2(frames, 7.0, 1.0))
    else:
        src.write_bytes(reference_mdd(frames, (np.arange(5) + 7) / 25.0, rest=True))
    anim = exchange.load_sequence(src, topology=rest_obj)
    out = tmp_path / f"out{suffix}"
    with pytest.warns(UserWarning, match="stores positions only"):
        written = write_sequence(out, anim, anim.frames + 0.5, inputs=[src])
    assert written == [out.resolve()]
    assert out.read_bytes() == (
        reference_pc2(frames + 0.5, 7.0, 1.0)
        if suffix == ".pc2"
        else reference_mdd(frames + 0.5, (np.arange(5) + 7) / 25.0, rest=True)
    )
    back = exchange.load_sequence(out, topology=rest_obj)
    np.testing.assert_array_equal(back.frames, (frames + 0.5).astype(np.float32))
    with pytest.raises(ParameterError, match="file exists"):
        write_sequence(out, anim)
    with pytest.raises(ParameterError, match="output is an input"):
        write_sequence(src, anim, overwrite=True, inputs=[src])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_sequence(out, anim, overwrite=True)
    np.testing.assert_array_equal(exchange.load_sequence(out, topology=rest_obj).frames, frames)


def test_obj_frames_to_mdd_use_default_fps(tmp_path):
    frames, faces = wave()
    exchange.write_obj_sequence(tmp_path / "objs", frames, faces, [f"{k:04d}.obj" for k in range(1, 6)])
    anim = exchange.load_sequence(tmp_path / "objs")
    with pytest.warns(UserWarning, match="frame names stay with the rest mesh"):
        write_sequence(tmp_path / "o.mdd", anim)
    _, head = pointcache.read_mdd(tmp_path / "o.mdd")
    np.testing.assert_allclose(head["times"], np.arange(5) / 24.0, rtol=1e-6)
    with pytest.warns(UserWarning):
        write_sequence(tmp_path / "o.pc2", anim)
    _, head = pointcache.read_pc2(tmp_path / "o.pc2")
    assert head["start_frame"] == 1.0 and head["sample_rate"] == 1.0 and head["samples"] == 5


def test_pc2_to_obj_folder_names(tmp_path, rest_obj):
    frames, _ = wave()
    (tmp_path / "walk.pc2").write_bytes(reference_pc2(frames, 1.0, 1.0))
    anim = exchange.load_sequence(tmp_path / "walk.pc2", topology=rest_obj)
    written = write_sequence(tmp_path / "objs", anim)
    assert [p.name for p in written] == [f"walk.{k:04d}.obj" for k in range(1, 6)]
    np.testing.assert_array_equal(exchange.load_sequence(tmp_path / "objs").frames, frames)
