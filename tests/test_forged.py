"""Forged and corrupt ``.mmc`` files: counts checked before anything is allocated, entropy-coded
streams read exactly to their end, one error naming the file (``tests/forge.py`` recomputes the CRCs,
so every forgery reaches the checks behind them)."""

from __future__ import annotations

import subprocess
import sys

import forge
import numpy as np
import pytest
from golden import make_golden

from meshlab_motion.codec import decode_bytes
from meshlab_motion.codec.entropy import (
    StreamReader,
    StreamWriter,
    decode_uints,
    encode_uints,
    read_uvarints,
    stream_sentinels,
    write_uvarints,
)
from meshlab_motion.errors import BitstreamError, SequenceError

GOLDEN = make_golden.GOLDEN.read_bytes()


@pytest.fixture
def inner_checks(monkeypatch):
    """The bound of decoded values by the file's bytes (``decode.check_values``, which refuses most
    forged counts of a small file first) lifted, so that the checks behind it are reached: each must
    hold on its own (a large file leaves them to do the work)."""
    from meshlab_motion.codec import decode

    monkeypatch.setattr(decode, "VALUES_FLOOR", 1 << 40)


def test_forge_rebuilds_the_golden_file_byte_for_byte():
    assert forge.build(forge.parse(GOLDEN)) == GOLDEN


def _half_read() -> StreamReader:
    """A stream of 40 symbols of which 20 are read."""
    w = StreamWriter()
    w.categorical(np.arange(40) % 5, np.full(5, 0.2))
    r = StreamReader(w.finish(), what="s")
    r.categorical(20, np.full(5, 0.2))
    return r


def test_a_stream_read_short_of_its_end_raises():
    with pytest.raises(BitstreamError, match="^s: the entropy-coded stream was not read exactly to its end"):
        _half_read().end()
    with stream_sentinels(False):  # version 5: words left over
        r = _half_read()
        with pytest.raises(BitstreamError, match="^s: [0-9]+ bits of the entropy-coded stream are left"):
            r.end()
        r.categorical(20, np.full(5, 0.2))
        r.end()


def test_integers_whose_classes_contradict_their_counts_raise():
    buf = encode_uints(np.array([0, 1, 2, 3, 7, 100, 5, 0]))
    (C,), pos = read_uvarints(buf, 1)
    counts, pos = read_uvarints(buf, int(C), pos)
    np.testing.assert_array_equal(decode_uints(buf, 8), [0, 1, 2, 3, 7, 100, 5, 0])
    moved = counts.copy()
    moved[0], moved[1] = counts[0] + 1, counts[1] - 1  # the same total, another distribution
    forged = write_uvarints([C]) + write_uvarints(moved) + buf[pos:]
    with pytest.raises(BitstreamError, match="^x: the decoded classes do not match their counts"):
        decode_uints(forged, 8, what="x")


def _forged(**header) -> bytes:
    f = forge.parse(GOLDEN)
    f.set_header(**header)
    return forge.build(f)


@pytest.mark.parametrize(
    ("header", "match"),
    [
        ({"n_frames": 2**24, "n_vertices": 2**24, "n_original": 2**24}, "fragments cover 12 of 16777216"),
        ({"n_vertices": 10**6, "n_original": 10**6}, "2 segments cannot hold 1000000 vertices"),
        ({"n_vertices": 2**25, "n_original": 2**25}, "implausible vertex count"),
        ({"n_faces": 2**26 - 1, "n_original_faces": 2**26 - 1}, "connectivity section"),
        ({"n_segmentations": 4096}, "2 segmentations, header says 4096"),
    ],
)
def test_forged_header_counts_fail_before_allocating(header, match, inner_checks):
    with pytest.raises(BitstreamError, match=f"^g.mmc: .*{match}"):
        decode_bytes(_forged(**header), name="g.mmc")


def test_a_header_claiming_2_24_frames_and_vertices_fails_fast_in_bounded_memory(tmp_path):
    """The issue's case: a small file whose header says 2^24 frames and vertices (it peaked at 3.4 GB
    for 31 s): one line naming the file, exit 2, well under a second, < 100 MB above the baseline."""
    bad = tmp_path / "big.mmc"
    bad.write_bytes(_forged(n_frames=2**24, n_vertices=2**24, n_original=2**24, max_fragment=2**24 // 8))
    code = (
        "import resource, sys, time\n"
        "from meshlab_motion.cli import main\n"
        "main(['info', sys.argv[2]])  # imports done: what is timed is the file's\n"
        "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "t = time.perf_counter()\n"
        "try:\n"
        "    rc = main(['info', sys.argv[1]])\n"
        "except SystemExit as e:\n"
        "    rc = e.code\n"
        "dt = time.perf_counter() - t\n"
        "extra = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024\n"
        "print(rc, dt, extra)\n"
    )
    argv = [sys.executable, "-c", code, str(bad), str(make_golden.GOLDEN)]
    r = subprocess.run(argv, capture_output=True, text=True, check=True)
    rc, dt, extra = r.stdout.splitlines()[-1].split()
    assert rc == "2" and float(dt) < 0.5 and float(extra) < 100
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"meshlab-motion: error: {bad}: header section")


def _with_segment_counts(data: bytes, k: int, **header) -> bytes:
    """``data`` with every segmentation's segment count set to ``k`` in the labels section."""
    from meshlab_motion.codec import bitstream as B

    f = forge.parse(data)
    f.set_header(**header)
    lab = f.section(B.SECTION_LABELS)
    (G,), pos = read_uvarints(bytes(lab), 1)
    _, rest = read_uvarints(bytes(lab), int(G), pos)
    lab[:] = write_uvarints([G]) + write_uvarints([k] * int(G)) + bytes(lab[rest:])
    return forge.build(f)


def test_the_vertex_count_is_bounded_by_the_labels_bytes(inner_checks):
    """A header saying 16M vertices with segment counts to match (4000 each) took 2.1 GB and 8 s in the
    spanning forest before the labels failed: the segment counts are bounded by the bytes that follow,
    N by the largest segment times the counts."""
    bad = _with_segment_counts(GOLDEN, 4000, n_vertices=16_000_000, n_original=16_000_000)
    with pytest.raises(BitstreamError, match="^g.mmc: labels section: 8000 segments need more than the"):
        decode_bytes(bad, name="g.mmc")
    h = forge.parse(GOLDEN).header
    bad = _forged(n_vertices=h["n_vertices"] * 2, n_original=h["n_vertices"] * 2)  # 41 per segment at most
    n = 2 * h["n_vertices"]
    with pytest.raises(BitstreamError, match=f"segments cannot hold {n} vertices .at most 41 each"):
        decode_bytes(bad)
    with pytest.raises(BitstreamError, match="2 segments cannot hold 81 vertices .at most 40 each"):
        decode_bytes(_forged(max_segment=40))
    from meshlab_motion.codec.records import decode_segmentations, encode_segmentations

    faces = make_golden.grid_faces(9)
    labels = np.repeat([0, 1, 2], [50, 10, 21])
    buf = encode_segmentations([labels], faces)
    np.testing.assert_array_equal(decode_segmentations(buf, 1, 81, faces, max_segment=50)[0], labels)
    with pytest.raises(BitstreamError, match=r"\(segmentation 0\): a segment of 50 vertices, .* at most 40"):
        decode_segmentations(buf, 1, 81, faces, max_segment=40)


def test_a_klt_fragment_longer_than_its_limit_is_refused_before_its_t_by_t_basis(tmp_path):
    """A forged fragment of 1.1M frames (T x N x 3 within the per-fragment limit for 81 vertices) asked
    numpy for an 8.9 TiB T x T basis (MemoryError); the encoder refuses such fragments too."""
    from meshlab_motion import Animation
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.codec import bitstream as B
    from meshlab_motion.errors import ParameterError

    f = forge.parse(GOLDEN)
    assert f.records[0].head["temporal"] == B.TEMPORAL_KLT
    T = B.MAX_KLT_FRAMES + 1
    shift = T - f.records[0].head["n_frames"]
    f.set_head(0, n_frames=T)
    f.set_entry(0, n_frames=T)
    for k, r in enumerate(f.records[1:], 1):
        f.set_head(k, first_frame=r.head["first_frame"] + shift)
        f.set_entry(k, first_frame=r.head["first_frame"])
    f.set_header(n_frames=f.header["n_frames"] + shift, max_fragment=T)
    with pytest.raises(BitstreamError, match=f"implausible KLT fragment of {T} frames .at most 1024"):
        decode_bytes(forge.build(f))
    wave = make_golden.golden_animation()
    long = Animation(np.repeat(wave.frames[:1], T, axis=0), wave.faces, [f"{k}.obj" for k in range(T)])
    with pytest.raises(ParameterError, match="temporal='klt' codes fragments of at most 1024 frames"):
        encode_animation(long, make_golden.golden_params(), EncodeOptions(fragment_frames=T))


def test_decoded_positions_larger_than_the_machine_are_refused_before_allocating(monkeypatch):
    from meshlab_motion.codec import decode

    monkeypatch.setattr(decode, "_physical_memory", lambda: 20_000)  # the golden's 12 x 81 x 3 doubles: 23 kB
    with pytest.raises(BitstreamError, match=r"^g.mmc: decoding 12 frames of 81 vertices needs 0.02333 MB"):
        decode_bytes(GOLDEN, name="g.mmc")
    assert decode_bytes(GOLDEN, frames="0:9").animation.frames.shape == (9, 81, 3)  # 17.5 kB


def test_pattern_names_are_made_when_asked_for():
    from meshlab_motion.codec.records import decode_names, encode_names

    names = decode_names(encode_names([f"f{k:03d}.obj" for k in range(7)]), 2**24)
    assert len(names) == 2**24 and names[5] == "f005.obj" and names[-1] == "f16777215.obj"
    assert names[2:4] == ("f002.obj", "f003.obj") and list(names[:2]) == ["f000.obj", "f001.obj"]
    with pytest.raises(IndexError):
        names[2**24]
    libs = ["lib/a1.mtl", "lib/a2.mtl"]  # mtllib names may hold folders, frame file names may not
    assert list(decode_names(encode_names(libs, files=False), 2, files=False)) == libs
    with pytest.raises(BitstreamError, match="not a plain file name"):
        decode_names(encode_names(libs, files=False), 2)
    with pytest.raises(SequenceError, match="frame 1's name 'lib/a1.mtl' is not a plain file name"):
        encode_names(libs)


def _traced_peak(fn) -> int:
    """Peak bytes tracemalloc (which numpy reports its arrays to) sees while ``fn()`` runs."""
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak


def _refused(data: bytes, match: str):
    def go():
        with pytest.raises(BitstreamError, match=f"^g.mmc: {match}"):
            decode_bytes(data, name="g.mmc")
    return go


def _stretched(T: int) -> bytes:
    f = forge.parse(GOLDEN)
    forge.stretch_fragment(f, 0, T)
    return forge.build(f)


def _label_set_forged() -> bytes:
    f = forge.parse(make_golden.GOLDEN_SHUFFLED["keep"].read_bytes())
    f.set_header(n_original=2**24)
    return forge.build(f)


@pytest.mark.parametrize(
    ("make", "match", "before"),
    [
        # the header (2^24 frames and vertices) and labels (16M vertices in 8000 segments: 8 GiB)
        (lambda: _forged(n_frames=2**24, n_vertices=2**24, n_original=2**24, max_fragment=2**21),
         "header section: implausible fragment", 0),
        (lambda: _with_segment_counts(GOLDEN, 4000, n_vertices=16_000_000, n_original=16_000_000),
         "labels section: 8000 segments need more", 0),
        # found by the fuzz of forged counts: a label set of 2^24 vertices (144 MiB), 2^24 LZMA-coded
        # faces (64 MiB); and a fragment of 2^20 frames (1961 MiB for the output before its head was
        # read) is refused by the bound of the header's values alone (below)
        (_label_set_forged, "connectivity section: 289 vertices in the traversal, 16777216 labels", 144),
        (lambda: _forged(n_faces=2**24, n_original_faces=2**24),
         "connectivity section: 50331648 values of 2 bytes, more than its 33-byte LZMA block can carry", 64),
    ],
    ids=["header-2^24", "labels-16M", "label-set-2^24", "lzma-2^24-faces"],
)
def test_forged_counts_are_refused_within_32_mib(make, match, before, inner_checks):
    """Each refused (one line naming the file) with a traced peak under 32 MiB (``before``: the MiB
    the decoder took for it before its count was checked against the bytes that carry it), by its
    own check (``inner_checks``: the bound of the decoded values lifted)."""
    data = make()
    assert _traced_peak(_refused(data, match)) < 32 * 2**20


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: _with_segment_counts(GOLDEN, 4000, n_vertices=16_000_000, n_original=16_000_000),
         "3 frames of 16000000 vertices are 144000000 values"),
        (lambda: _stretched(2**20), "1048576 frames of 81 vertices are 254803968 values"),
        (_label_set_forged, "3 frames of 16777216 vertices are 150994944 values"),
    ],
    ids=["labels-16M", "fragment-2^20-frames", "label-set-2^24"],
)
def test_the_values_a_header_describes_are_bounded_by_the_file_bytes(make, match):
    """The longest fragment's T x N0 x 3 against the file's bytes, before the shared sections allocate
    anything per frame or vertex: nothing is allocated (the traced peak stays under 1 MiB)."""
    refused = _refused(make(), rf"header section \(longest fragment\): {match}, more than a file of")
    assert _traced_peak(refused) < 2**20


def test_decoded_values_are_bounded_by_the_file_bytes(monkeypatch):
    """``check_values``: ``max(VALUES_FLOOR, VALUES_PER_BYTE * bytes)`` values, F x N0 x 3 of the
    header; every golden file is far inside it."""
    from meshlab_motion.codec import decode

    decode.check_values(2**20, 2, 3312, "x")  # 6.3M values: within the floor
    with pytest.raises(BitstreamError, match="^x: 4 frames of 2796203 vertices are 33554436 values, more"):
        decode.check_values(4, 2796203, 3312, "x")
    decode.check_values(4, 2796203, 2**15 + 1, "x")  # 1024 per byte of a 32 kB file (a fragment)
    decode.check_values(4, 2796203, 2**9 + 1, "x", decode.SEQUENCE_VALUES_PER_BYTE)  # the whole: 2^16
    monkeypatch.setattr(decode, "VALUES_FLOOR", 900)  # the golden's 12 x 81 x 3 = 2916 values (3 x 81 x 3
    monkeypatch.setattr(decode, "SEQUENCE_VALUES_PER_BYTE", 0)  # in its longest fragment: within the floor)
    with pytest.raises(BitstreamError, match="^g.mmc: header section: 12 frames of 81 vertices"):
        decode_bytes(GOLDEN, name="g.mmc")
    monkeypatch.setattr(decode, "SEQUENCE_VALUES_PER_BYTE", 1)  # 3312 bytes: 3312 values allowed
    assert decode_bytes(GOLDEN).animation.frames.shape == (12, 81, 3)


@pytest.mark.slow
def test_a_still_sequence_carrying_more_than_1024_values_per_byte_decodes():
    """A legitimate file may describe far more values per byte than a fragment does: 1,500 frames of a
    still 45 x 45 grid code in a few kB (the 2,000 x 50k file of benchmarks/cold_start.py is 2,273 values
    per byte). The per-byte bound of a fragment applied to the whole sequence refused such files."""
    from meshlab_motion import Animation
    from meshlab_motion.codec import RECOMMENDED_PARAMS, EncodeOptions, decode, encode_animation
    from meshlab_motion.method import Params

    n, T = 45, 1500
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    grid = np.stack([x.ravel(), y.ravel(), 0.1 * np.sin(3 * x.ravel()) * np.cos(2 * y.ravel())], 1)
    q = np.arange(n * n).reshape(n, n)
    a, b, c, d = q[:-1, :-1].ravel(), q[:-1, 1:].ravel(), q[1:, :-1].ravel(), q[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    frames = np.repeat(grid[None], T, axis=0)
    anim = Animation(frames, faces, [f"{k:04d}.obj" for k in range(T)])
    data = encode_animation(anim, Params(**RECOMMENDED_PARAMS), EncodeOptions(target_kg=0.5))
    values = 3 * T * n * n
    assert values > max(decode.VALUES_FLOOR, decode.VALUES_PER_BYTE * len(data))  # refused before
    out = decode_bytes(data).animation.frames
    assert out.shape == frames.shape
    # the target's error: KG 0.5 % of the bounding-box diagonal (sqrt(2) here) bounds every coordinate loosely
    assert np.abs(out - frames).max() < 0.05


def test_an_entropy_stream_decoded_past_its_end_raises():
    """Version 6: every stream ends with a sentinel (``entropy.SENTINEL``), so a read past its last
    symbol fails at ``end()`` whatever the models (constriction's leaky models give no symbol
    probability 1): checked on 600 seeded streams of skewed, uniform and categorical symbols read 1 to 3
    symbols too far. An empty stream refuses any read. Version 5 had no sentinel: constriction's stack
    decoder, once its state is back at 0, returns symbol 0 at no cost, exactly as the encoder stores
    trailing zero symbols for free, so a read past the end was a valid stream with zeros after it and
    only the counts around a stream caught it (below: the integers' class counts, cut streams)."""
    w = StreamWriter()
    w.categorical(np.array([3, 1, 4, 1]), np.full(5, 0.2))
    data = w.finish()
    r = StreamReader(data, what="s")
    r.categorical(6, np.full(5, 0.2))
    with pytest.raises(BitstreamError, match="^s: the entropy-coded stream was not read exactly to its end"):
        r.end()
    with stream_sentinels(False):  # the version-5 semantics, kept for older files
        w = StreamWriter()
        w.categorical(np.array([3, 1, 4, 1]), np.full(5, 0.2))
        r = StreamReader(w.finish(), what="s")
        np.testing.assert_array_equal(r.categorical(6, np.full(5, 0.2)), [3, 1, 4, 1, 0, 0])  # symbols
        r.end()  # (cannot say the last two were past the end)
    with pytest.raises(BitstreamError, match="^e: 3 symbols read from an empty entropy-coded stream"):
        StreamReader(b"", what="e").bits(3, 0.5)
    rng = np.random.default_rng(6)
    for trial in range(600):
        n = int(rng.integers(1, 80))
        w = StreamWriter()
        kind = trial % 3
        if kind == 0:  # skewed bits: p(1) from 1e-5 to 0.5
            p = 10 ** rng.uniform(-5, -0.3)
            w.bits((rng.random(n) < p).astype(np.int64), p)
        elif kind == 1:
            w.bits(rng.integers(0, 2, n), 0.5)
        else:
            k = int(rng.integers(2, 9))
            probs = rng.dirichlet(np.full(k, 0.3)) + 1e-6
            probs /= probs.sum()
            w.categorical(rng.choice(k, n, p=probs), probs)
        data = w.finish()
        extra = int(rng.integers(1, 4))
        r = StreamReader(data, what="t")
        if kind == 2:
            r.categorical(n + extra, probs)
        else:
            r.bits(n + extra, p if kind == 0 else 0.5)
        with pytest.raises(BitstreamError, match="not read exactly to its end"):
            r.end()


def test_integer_streams_cut_or_miscounted_raise():
    """The counts around a stream (every version): the integers' class counts, and cut streams."""
    values = np.array([0, 1, 2, 3, 7, 100, 5, 9])
    buf = encode_uints(values)
    (C,), pos = read_uvarints(buf, 1)
    counts, pos = read_uvarints(buf, int(C), pos)
    more = counts.copy()
    more[0] += 2  # two more values announced: read past the end of the stream
    forged = write_uvarints([C]) + write_uvarints(more) + buf[pos:]
    with pytest.raises(BitstreamError, match="^x: the decoded classes do not match their counts"):
        decode_uints(forged, 10, what="x")
    rng = np.random.default_rng(15)
    raised = 0
    for _ in range(100):  # streams cut by whole words, at the bottom (read last) or the top (read first)
        v = rng.integers(0, 50, int(rng.integers(20, 200)))
        buf = encode_uints(v)
        (C,), pos = read_uvarints(buf, 1)
        _, pos = read_uvarints(buf, int(C), pos)
        cut = 4 * int(rng.integers(1, (len(buf) - pos) // 4))
        for bad in (buf[:pos] + buf[pos + cut :], buf[: len(buf) - cut]):
            try:
                decode_uints(bad, v.size, what="x")
            except BitstreamError:
                raised += 1
    assert raised >= 198, raised
