"""Decoding in bounded memory: ``decompress`` writes OBJ frames and point caches as fragments decode.

The streamed files are byte for byte those of the whole-animation path (``exchange.write_sequence`` of
``codec.decode_file``), an error half-way leaves no output and no temporary, and ``frames`` still reads
only the fragments holding them.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_positions_close
from golden import make_golden
from meshes import write_wave

from meshlab_motion import codec, exchange, pipeline
from meshlab_motion.codec import EncodeOptions
from meshlab_motion.errors import ParameterError
from meshlab_motion.exchange import obj, pointcache

GOLDEN = Path(make_golden.__file__).parent


@pytest.fixture(scope="module")
def fragmented(tmp_path_factory) -> Path:
    """A 20-frame wave coded in four fragments of five frames."""
    tmp = tmp_path_factory.mktemp("frag")
    src = write_wave(tmp / "wave", n_frames=20)
    mmc = tmp / "w.mmc"
    pipeline.compress(src, mmc, options=EncodeOptions(target_kg=0.5, fragment_frames=5))
    assert len(codec.file_info(mmc)["fragments"]) == 4
    return mmc


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _whole(mmc: Path, out: Path, frames=None) -> list[str]:
    """Today's path: every frame decoded, then written; the names written, in order."""
    dec = codec.decode_file(mmc, frames=frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [p.name for p in exchange.write_sequence(out, dec.animation, dec.animation.frames)]


@pytest.mark.parametrize("name", [*sorted(p.name for p in GOLDEN.glob("*.mmc")), "fragmented"])
def test_streamed_obj_frames_are_the_bytes_of_the_whole_path(name, fragmented, tmp_path):
    mmc = fragmented if name == "fragmented" else GOLDEN / name
    names = _whole(mmc, tmp_path / "whole")
    res = pipeline.decompress(mmc, tmp_path / "streamed")
    assert res.animation is None and res.n_frames == len(list((tmp_path / "whole").glob("*.obj")))
    assert _files(tmp_path / "streamed") == _files(tmp_path / "whole")
    assert [p.name for p in res.written] == names


@pytest.mark.parametrize("suffix", [".pc2", ".mdd"])
def test_streamed_point_cache_is_the_bytes_of_the_whole_path(suffix, fragmented, tmp_path):
    _whole(fragmented, tmp_path / f"whole{suffix}", frames="3:17")
    with pytest.warns(UserWarning, match="stores positions only \\(14 frames"):
        pipeline.decompress(fragmented, tmp_path / f"streamed{suffix}", frames="3:17")
    assert (tmp_path / f"streamed{suffix}").read_bytes() == (tmp_path / f"whole{suffix}").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"streamed{suffix}", f"whole{suffix}"])


def test_decode_file_hands_a_sink_one_fragment_at_a_time(fragmented):
    blocks = []
    dec = codec.decode_file(fragmented, frames="3:17", sink=lambda b, total: blocks.append((b, total)))
    whole = codec.decode_file(fragmented, frames="3:17").animation
    assert dec.animation is None and [b.n_frames for b, _ in blocks] == [2, 5, 5, 2]
    assert {t for _, t in blocks} == {14}
    assert_positions_close(np.concatenate([b.frames for b, _ in blocks]), whole.frames)
    assert sum((b.names for b, _ in blocks), ()) == whole.names
    np.testing.assert_array_equal(np.concatenate([b.cleaning.removed_positions for b, _ in blocks]),
                                  whole.cleaning.removed_positions)


def _fail_on_call(monkeypatch, module, name, n):
    real, calls = getattr(module, name), []

    def failing(*args, **kw):
        calls.append(1)
        if len(calls) == n:
            raise OSError(28, "No space left on device")
        return real(*args, **kw)

    monkeypatch.setattr(module, name, failing)


def test_a_writer_error_mid_stream_leaves_no_output_and_no_temporary(fragmented, tmp_path, monkeypatch):
    _fail_on_call(monkeypatch, obj, "_frame_bytes", 12)  # in the third fragment
    out = tmp_path / "out"
    with pytest.raises(OSError, match="No space left"):
        pipeline.decompress(fragmented, out)
    assert not out.exists() or list(out.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) in (["out"], [])


def test_a_failure_mid_stream_leaves_an_existing_output_as_it_was(fragmented, tmp_path, monkeypatch):
    out = tmp_path / "out"
    pipeline.decompress(fragmented, out, frames="0:3")
    before = _files(out)
    _fail_on_call(monkeypatch, obj, "_frame_bytes", 12)
    with pytest.raises(OSError, match="No space left"):
        pipeline.decompress(fragmented, out, overwrite=True)
    assert _files(out) == before


def test_a_point_cache_error_mid_stream_leaves_no_file(fragmented, tmp_path, monkeypatch):
    real, calls = pointcache._as_frames, []

    def failing(frames):
        calls.append(1)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(frames)

    monkeypatch.setattr(pointcache, "_as_frames", failing)
    with pytest.raises(OSError, match="No space left"):
        pipeline.decompress(fragmented, tmp_path / "o.pc2")
    assert list(tmp_path.iterdir()) == []


def test_an_existing_output_is_not_replaced_without_overwrite(fragmented, tmp_path):
    (tmp_path / "o.pc2").write_bytes(b"old")
    with pytest.raises(ParameterError, match="file exists"):
        pipeline.decompress(fragmented, tmp_path / "o.pc2")
    assert (tmp_path / "o.pc2").read_bytes() == b"old"


def test_frames_still_read_only_their_fragments(fragmented, tmp_path):
    calls = []
    res = pipeline.decompress(fragmented, tmp_path / "part", frames="6:9",
                              fragment_progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 1)] and res.n_frames == 3
    assert res.decoded.bytes_read < res.file_bytes
    one = codec.file_info(fragmented)["fragments"][1]["bytes"]
    assert res.decoded.bytes_read < res.file_bytes - 2 * one
    _whole(fragmented, tmp_path / "whole", frames="6:9")
    assert _files(tmp_path / "part") == _files(tmp_path / "whole")


def test_removed_vertices_come_back_per_fragment(tmp_path):
    # an unreferenced vertex moving on its own: cleaning removes it, the file keeps its positions per
    # frame, and each streamed fragment puts back its own rows of them
    from meshes import grid

    V, faces = grid(8, 6, unit=True)
    n_frames = 15
    t = np.linspace(0, 2 * np.pi, n_frames)[:, None]
    X = np.repeat(np.vstack([V, [[0.5, 0.5, 0.0]]])[None], n_frames, axis=0)
    X[:, :-1, 2] = 0.2 * np.sin(3 * V[None, :, 0] + t) * V[None, :, 1]
    X[:, -1, 2] = np.linspace(0.0, 1.0, n_frames)
    exchange.write_obj_sequence(tmp_path / "in", X, faces, [f"{k + 1}.obj" for k in range(n_frames)])
    mmc = tmp_path / "a.mmc"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipeline.compress(tmp_path / "in", mmc, options=EncodeOptions(target_kg=0.5, fragment_frames=4))
    whole = codec.decode_file(mmc)
    assert whole.animation.cleaning.removed_positions.shape == (n_frames, 1, 3)
    _whole(mmc, tmp_path / "whole", frames="2:13")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipeline.decompress(mmc, tmp_path / "streamed", frames="2:13")
    assert _files(tmp_path / "streamed") == _files(tmp_path / "whole")
    vertices, _ = exchange.read_frame(tmp_path / "streamed" / "13.obj")
    np.testing.assert_allclose(vertices[-1], X[12, -1])  # the removed vertex, frame 13's own position


def test_the_input_is_never_an_output_of_a_streamed_decode(fragmented, tmp_path):
    mmc = tmp_path / "w.mmc"
    mmc.write_bytes(fragmented.read_bytes())
    with pytest.raises(ParameterError, match="output folder is the input folder"):
        pipeline.decompress(mmc, tmp_path, overwrite=True)
    (tmp_path / "w.pc2").symlink_to(mmc)
    with pytest.raises(ParameterError, match="output is an input file"):
        pipeline.decompress(mmc, tmp_path / "w.pc2", overwrite=True)
    assert mmc.read_bytes() == fragmented.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.mmc", "w.pc2"]
