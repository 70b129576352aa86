"""The on-disk basis store: bit-identical entries, checked, bounded, safe under concurrent writers."""

from __future__ import annotations

import multiprocessing as mp
import os
import stat
import time

import numpy as np
import pytest
from conftest import assert_positions_close
from meshes import grid

from meshlab_motion import basis_store, gft
from meshlab_motion.basis_store import BasisStore
from meshlab_motion.errors import CacheWarning


def _basis(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    w, U = np.linalg.eigh(A + A.T)
    return w, U


def test_an_entry_comes_back_bit_identical(tmp_path):
    store = BasisStore(tmp_path)
    w, U = _basis(40)
    store.put(b"k" * 20, w, U)
    got = store.get(b"k" * 20, 40)
    assert got is not None
    assert got[0].tobytes() == w.tobytes() and got[1].tobytes() == U.tobytes()
    assert got[1].dtype == np.float64 and got[1].flags.f_contiguous  # the layout eigh gives
    # mapped from the page cache on Linux (read-only), read into a new array elsewhere
    assert got[1].flags.writeable == (not basis_store._may_map())
    assert store.get(b"x" * 20, 40) is None  # absent
    assert store.get(b"k" * 20, 41) is None  # another size under the same key: not used
    assert (store.hits, store.misses) == (1, 2)


def test_a_damaged_entry_is_refused_and_removed(tmp_path):
    store = BasisStore(tmp_path)
    w, U = _basis(30)
    store.put(b"d" * 20, w, U)
    path = store._path(b"d" * 20)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    path.write_bytes(bytes(raw))
    assert store.get(b"d" * 20, 30) is None
    assert not path.exists()
    store.put(b"t" * 20, w, U)
    store._path(b"t" * 20).write_bytes(store._path(b"t" * 20).read_bytes()[:-8])  # cut short
    assert store.get(b"t" * 20, 30) is None


def test_the_store_stays_under_its_bound_dropping_the_least_recently_used(tmp_path):
    w, U = _basis(50)
    entry = 16 + 8 * (50 + 50 * 50)
    store = BasisStore(tmp_path, max_bytes=3 * entry)
    for i in range(3):
        store.put(bytes([i]) * 20, w, U)
        os.utime(store._path(bytes([i]) * 20), (1000 + i, 1000 + i))
    assert store.get(bytes([0]) * 20, 50) is not None  # refreshes entry 0: entry 1 is now the oldest
    store.put(bytes([9]) * 20, w, U)
    assert store.size() <= 3 * entry
    assert store.get(bytes([1]) * 20, 50) is None
    assert store.get(bytes([0]) * 20, 50) is not None and store.get(bytes([9]) * 20, 50) is not None


def test_a_killed_writers_temporary_is_removed_once_stale(tmp_path):
    store = BasisStore(tmp_path)
    w, U = _basis(10)
    store.put(b"a" * 20, w, U)
    old = store._dir / ".tmp-123-456-dead.basis"
    young = store._dir / ".tmp-124-457-alive.basis"
    old.write_bytes(b"partial")
    young.write_bytes(b"partial")
    past = time.time() - basis_store.STALE_TEMP_SECONDS - 10
    os.utime(old, (past, past))
    store.evict()
    assert not old.exists() and young.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_folder_that_cannot_be_written_is_one_warning_and_no_store(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        store = BasisStore(folder / "bases")
        w, U = _basis(10)
        with pytest.warns(CacheWarning, match="cannot write"):
            store.put(b"a" * 20, w, U)
        store.put(b"b" * 20, w, U)  # quiet from then on (pytest would fail on a second, unexpected warning)
        assert store.get(b"a" * 20, 10) is None
    finally:
        folder.chmod(stat.S_IRWXU)


def test_a_read_only_folder_as_root_is_simulated_by_a_file_in_the_way(tmp_path):
    (tmp_path / "blocked").write_text("not a folder")
    store = BasisStore(tmp_path / "blocked")
    w, U = _basis(10)
    with pytest.warns(CacheWarning, match="blocked"):
        store.put(b"a" * 20, w, U)


def _writer(folder: str, seed: int) -> None:
    store = BasisStore(folder)
    w, U = _basis(120, seed=0)  # every process writes the same entry (the same content), many times
    for _ in range(20):
        store.put(b"same" * 5, w, U)
        got = store.get(b"same" * 5, 120)
        assert got is not None and got[1].tobytes() == U.tobytes()


def test_two_processes_filling_the_same_entry_never_see_half_of_it(tmp_path):
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(tmp_path), s)) for s in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    store = BasisStore(tmp_path)
    assert store.get(b"same" * 5, 120) is not None
    assert not [p for p in store._dir.iterdir() if p.name.startswith(".tmp-")]


def test_the_environment_chooses_the_folder_or_turns_it_off(tmp_path, monkeypatch):
    monkeypatch.setenv("MESHLAB_MOTION_CACHE", "off")
    assert BasisStore.from_environment() is None
    monkeypatch.setenv("MESHLAB_MOTION_CACHE", str(tmp_path))
    monkeypatch.setenv("MESHLAB_MOTION_CACHE_BYTES", "12345")
    store = BasisStore.from_environment()
    assert store.folder == tmp_path and store.max_bytes == 12345
    assert store._dir.parent == tmp_path and store._dir.name == basis_store.machine_tag()


def test_bases_read_from_the_store_are_the_bases_a_rebuild_gives(tmp_path, monkeypatch):
    V, F = grid(30, 22)
    labels = (V[:, 0] > np.median(V[:, 0])).astype(np.int64)  # two segments of 330 vertices: both stored
    store = BasisStore(tmp_path)
    built = gft.segment_bases(F, labels, store=store)
    assert store.misses == 2 and store.hits == 0 and len(list(store._dir.glob("*.basis"))) == 2

    def no_eigh(*_a, **_k):
        raise AssertionError("decomposed although the store holds the basis")

    monkeypatch.setattr(gft, "_eigenbasis", no_eigh)
    again = gft.segment_bases(F, labels, store=BasisStore(tmp_path))  # no cache: nothing kept in memory
    for a, b in zip(built, again, strict=True):
        assert a.U.tobytes() == b.U.tobytes() and a.eigenvalues.tobytes() == b.eigenvalues.tobytes()
        assert np.array_equal(a.vertices, b.vertices) and not b.U.flags.writeable
        # the same memory layout too: the products with U take the same BLAS path (same last bits)
        assert a.U.strides == b.U.strides and a.U.flags.f_contiguous


def test_files_and_decodes_do_not_depend_on_the_store(tmp_path, monkeypatch):
    from golden import make_golden

    from meshlab_motion.codec import EncodeOptions, decode_bytes, encode_animation
    from meshlab_motion.method import Params
    from meshlab_motion.sequence import Animation

    X, faces, names = make_golden.wave_grid(n=12, frames=12)  # one segment of 144 vertices: stored
    anim = Animation(X + 1e-3 * np.random.default_rng(4).normal(size=X.shape), faces, names)
    # (with OpenBLAS's SkylakeX kernel a basis read back row by row changed this file's bytes)
    params, options = Params(clusters=1, segments=1), EncodeOptions(target_kg=0.5, fragment_frames=6)
    # the combinatorial basis alone (the edge-length ones go to the store too: tests/test_geometry.py)
    monkeypatch.setattr("meshlab_motion.codec.fragment_coder.GEOMETRY_MAX_WORK", 0.0)
    monkeypatch.setenv("MESHLAB_MOTION_CACHE", "off")
    data = encode_animation(anim, params, options)
    frames = decode_bytes(data).animation.frames
    monkeypatch.setenv("MESHLAB_MOTION_CACHE", str(tmp_path))
    cold = encode_animation(anim, params, options)  # writes the basis
    assert len(list(tmp_path.rglob("*.basis"))) == 1
    warm_frames = decode_bytes(data).animation.frames  # reads it
    assert cold == data and encode_animation(anim, params, options) == data
    # the file's bytes are exact (above); its decoded floats go through BLAS products: within the
    # float-path tolerance (conftest.FLOAT_PATH_RTOL)
    assert_positions_close(warm_frames, frames)


def test_a_mapped_entry_survives_its_file_being_evicted_or_truncated(tmp_path):
    """A basis read from the store stays valid when the file goes (eviction by another process), and a
    file cut short is a miss, removed, not a crash."""
    store = BasisStore(tmp_path)
    w, U = _basis(30)
    store.put(b"m" * 20, w, U)
    got = store.get(b"m" * 20, 30)
    path = store._path(b"m" * 20)
    path.unlink()
    assert got[1].tobytes() == U.tobytes() and got[0].tobytes() == w.tobytes()
    store.put(b"m" * 20, w, U)
    path.write_bytes(path.read_bytes()[:100])
    assert store.get(b"m" * 20, 30) is None and not path.exists()
    path.write_bytes(b"")
    assert store.get(b"m" * 20, 30) is None and not path.exists()


def test_entries_are_read_instead_of_mapped_past_the_descriptor_budget(tmp_path, monkeypatch):
    """Every mapping holds a file descriptor: past ``MAP_FD_SHARE`` of the limit the entry is read into
    a new (writeable) array, with the same values."""
    store = BasisStore(tmp_path)
    w, U = _basis(25)
    store.put(b"f" * 20, w, U)
    if os.path.isdir("/proc/self/fd"):
        assert basis_store._may_map()
    monkeypatch.setattr(basis_store, "MAP_FD_SHARE", 0.0)
    assert not basis_store._may_map()
    got = store.get(b"f" * 20, 25)
    assert got[1].flags.writeable and got[1].tobytes() == U.tobytes() and got[0].tobytes() == w.tobytes()
