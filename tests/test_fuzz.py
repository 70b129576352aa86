"""Fuzzing the decoder (seeded, bounded): random byte flips, cuts and insertions of the golden files,
and structure-aware forgeries with every CRC recomputed (``tests/forge.py``), so that mutations reach
the checks behind the CRCs. A file either decodes (perhaps with one ``DamagedFileWarning``) or raises
``BitstreamError``: never IndexError, ValueError from numpy, MemoryError, OverflowError, a numpy
warning, or anything else; ``file_info`` (the ``info`` command) likewise."""

from __future__ import annotations

import dataclasses
import struct
import tracemalloc
import warnings

import forge
import numpy as np
import pytest
from golden import make_golden

from meshlab_motion.codec import bitstream as B
from meshlab_motion.codec import decode_bytes, file_info
from meshlab_motion.errors import BitstreamError, DamagedFileWarning

GOLDEN = make_golden.GOLDEN.read_bytes()
GOLDEN_V1 = make_golden.GOLDEN_V1.read_bytes()


def outcome(data: bytes) -> str:
    """``"decoded"``, ``"damaged"`` (decoded with a DamagedFileWarning) or ``"refused"``
    (BitstreamError); anything else propagates and fails the test, with the input kept by the caller."""
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("error")  # numpy's RuntimeWarnings and any other warning raise ...
        warnings.simplefilter("always", DamagedFileWarning)  # ... except the one the decoder gives
        try:
            file_info(data)
        except BitstreamError as exc:
            assert "\n" not in str(exc), exc
        try:
            decode_bytes(data, name="fuzz.mmc")
        except BitstreamError as exc:
            assert "\n" not in str(exc) and str(exc).startswith("fuzz.mmc: "), exc
            return "refused"
    assert all(issubclass(w.category, DamagedFileWarning) for w in got)
    return "damaged" if got else "decoded"


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One random change of the raw bytes: bit flips, a cut, an insertion, a deletion or random bytes."""
    b = bytearray(data)
    kind = int(rng.integers(5))
    at = int(rng.integers(len(b)))
    if kind == 0:
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        del b[at:]
    elif kind == 2:
        b[at:at] = rng.integers(0, 256, int(rng.integers(1, 9))).astype(np.uint8).tobytes()
    elif kind == 3:
        del b[at : at + int(rng.integers(1, 9))]
    else:
        n = int(rng.integers(1, 9))
        b[at : at + n] = rng.integers(0, 256, len(b[at : at + n])).astype(np.uint8).tobytes()
    return bytes(b)


def run(cases, label):
    seen = {"decoded": 0, "damaged": 0, "refused": 0}
    for k, data in enumerate(cases):
        try:
            seen[outcome(data)] += 1
        except Exception as exc:  # a traceback type: which case, and its bytes to reproduce it
            what = f"{label} case {k}: {type(exc).__name__}: {exc}"
            raise AssertionError(f"{what}; bytes {data.hex()}") from exc
    return seen


@pytest.mark.parametrize("golden", ["v2", "v1"])
def test_random_flips_cuts_and_insertions_give_only_bitstream_errors_or_damage_warnings(golden):
    data = GOLDEN if golden == "v2" else GOLDEN_V1
    rng = np.random.default_rng(15)
    seen = run((mutate(data, rng) for _ in range(300)), f"raw {golden}")
    assert seen["refused"] > 100 and seen["decoded"] + seen["damaged"] > 0, seen


# ----------------------------------------------------------------------------------------------------
# structure-aware: mutations with CRCs recomputed


def _flip_part(f: forge.File, rng) -> None:
    """Flip bits in a shared section, a side block or chunks of one fragment."""
    parts = [p for _, p in f.sections if len(p)]
    parts += [r.side for r in f.records] + [r.chunks for r in f.records if len(r.chunks)]
    part = parts[int(rng.integers(len(parts)))]
    if rng.integers(2):
        forge.flip(part, rng, int(rng.integers(1, 4)))
    else:  # a varint-sized field: one random byte
        part[int(rng.integers(len(part)))] = int(rng.integers(256))


def _forge_header(f: forge.File, rng) -> None:
    names = [x.name for x in dataclasses.fields(B.SequenceHeader)]
    field = names[int(rng.integers(len(names)))]
    value = int(rng.choice([0, 1, 2, 3, 2**16, 2**24, 2**31 - 1, 2**32 - 1]))
    width = {"n_segmentations": 16, "basis": 8, "coder": 8, "n_shapes": 16, "flags": 16}.get(field, 32)
    f.set_header(**{field: value % (1 << width)})


def _forge_head(f: forge.File, rng) -> None:
    k = int(rng.integers(len(f.records)))
    field = ["first_frame", "n_frames", "n_planes", "temporal", "segmentation", "n_shapes", "rounding",
             "bias", "index", "side_length", "coeff_length"][int(rng.integers(11))]
    width = {"n_planes": 8, "temporal": 8, "segmentation": 16, "n_shapes": 16, "rounding": 16, "bias": 16}
    value = int(rng.choice([0, 1, 2, 5, 255, 2**15, 2**20, 2**31])) % (1 << width.get(field, 32))
    f.set_head(k, **{field: value})
    if field in ("first_frame", "n_frames", "segmentation") and rng.integers(2):
        f.set_entry(k, **{field: value})  # the table agrees with the forged head


def _forge_table(f: forge.File, rng) -> None:
    k = int(rng.integers(len(f.table)))
    field = ["first_frame", "n_frames", "offset", "length", "segmentation"][int(rng.integers(5))]
    f.set_entry(k, **{field: int(rng.choice([0, 1, 3, 2**16, 2**31]))})


def _forge_trailer(f: forge.File, rng) -> None:
    if rng.integers(2):
        f.table_count = int(rng.choice([0, 1, 2**20, 2**32 - 1]))
    else:
        f.trailer = {"offset": int(rng.choice([0, 8, 2**40])), "length": int(rng.choice([0, 4, 2**31]))}


FORGERIES = [_flip_part, _flip_part, _flip_part, _forge_header, _forge_head, _forge_table, _forge_trailer]


def forgeries(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        f = forge.parse(GOLDEN)
        for _ in range(int(rng.integers(1, 3))):
            FORGERIES[int(rng.integers(len(FORGERIES)))](f, rng)
        try:
            yield forge.build(f)
        except struct.error:  # a forged value that does not fit its field: not a file
            continue


def test_structure_aware_forgeries_with_valid_crcs_give_only_bitstream_errors_or_damage_warnings():
    seen = run(forgeries(400, seed=2026), "forged")
    assert seen["refused"] > 150, seen


@pytest.mark.slow
def test_more_structure_aware_forgeries():
    seen = run(forgeries(3000, seed=7), "forged (slow)")
    assert seen["refused"] > 1000, seen


# ----------------------------------------------------------------------------------------------------
# forged counts, in bounded memory

#: Peak memory a forgery of a small file may take (tracemalloc, which numpy reports its arrays to): the
#: decoder holds at most ``decode.VALUES_FLOOR`` values (64 MiB of float64) for a file this small
#: (``check_values``), and its working arrays a few times that; every other count is checked against
#: the bytes that carry it before anything is allocated from it. The issue's bound ("a file under 1 MB
#: never takes more than ~256 MB") for files of a few kB.
MEMORY_BOUND = 256 * 2**20
#: The golden files forged: the version written and the last one before it (any file may declare version
#: 5 and be decoded without the streams' sentinels, so that path is forged too).
GOLDEN_FORGED = sorted(make_golden.HERE.glob(f"*-v{B.FORMAT_VERSION}.mmc")) + sorted(
    make_golden.HERE.glob(f"*-v{B.FORMAT_VERSION - 1}.mmc")
)


def _forge_varint(f: forge.File, rng) -> None:
    parts = [p for i, p in f.sections if len(p) and i != B.SECTION_HEADER]  # (fixed fields, no varints)
    parts += [r.side for r in f.records] + [r.tail for r in f.records if len(r.tail)]
    forge.splice_varint(parts[int(rng.integers(len(parts)))], rng)


def _forge_counts(f: forge.File, rng) -> None:
    """The header's counts set together (as a forger keeping them consistent would)."""
    combo = [("n_vertices", "n_original"), ("n_faces", "n_original_faces"), ("n_original",),
             ("n_frames", "max_fragment"), ("max_segment",), ("n_vertices", "n_original", "max_segment")]
    fields = combo[int(rng.integers(len(combo)))]
    f.set_header(**{name: 2 ** int(rng.integers(10, 27)) for name in fields})


def _stretch(f: forge.File, rng) -> None:
    forge.stretch_fragment(f, int(rng.integers(len(f.records))), 2 ** int(rng.integers(6, 23)))


COUNT_FORGERIES = [_forge_varint, _forge_varint, _forge_counts, _stretch, *FORGERIES]


def count_forgeries(n: int, seed: int):
    """``(file name, bytes)`` of ``n`` forgeries of :data:`GOLDEN_FORGED`, CRCs recomputed."""
    from meshlab_motion.codec.entropy import stream_sentinels

    rng = np.random.default_rng(seed)
    datas = [p.read_bytes() for p in GOLDEN_FORGED]
    for _ in range(n):
        j = int(rng.integers(len(datas)))
        with stream_sentinels(datas[j][4] >= B.VERSION_6):  # (forge parses the side blocks' streams)
            f = forge.parse(datas[j])
        try:
            for _ in range(int(rng.integers(1, 3))):
                COUNT_FORGERIES[int(rng.integers(len(COUNT_FORGERIES)))](f, rng)
            data = forge.build(f)
        except struct.error:  # a forged value that does not fit its field: not a file
            continue
        yield GOLDEN_FORGED[j].name, data


def run_bounded(cases, label) -> dict:
    """:func:`run`, and each case's traced peak below :data:`MEMORY_BOUND`; returns the outcomes and
    ``peak`` (the largest, bytes)."""
    seen = {"decoded": 0, "damaged": 0, "refused": 0, "peak": 0}
    for k, (name, data) in enumerate(cases):
        tracemalloc.start()
        try:
            seen[outcome(data)] += 1
        except Exception as exc:  # a traceback type: which case, and its bytes to reproduce it
            what = f"{label} case {k} ({name}): {type(exc).__name__}: {exc}"
            raise AssertionError(f"{what}; bytes {data.hex()}") from exc
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        assert peak < MEMORY_BOUND, f"{label} case {k} ({name}): peak {peak / 2**20:.0f} MiB; {data.hex()}"
        seen["peak"] = max(seen["peak"], peak)
    return seen


def test_forged_counts_are_refused_in_bounded_memory():
    """Header counts, fragment lengths, table entries and any varint of a section, side block or tail
    forged (CRCs recomputed) over every golden file of versions 6 and 5: decoded or one
    BitstreamError naming the file, and never more than MEMORY_BOUND (a few seconds; the slow test runs
    1,500)."""
    seen = run_bounded(count_forgeries(60, seed=15), "counts")
    assert seen["refused"] > 30, seen


@pytest.mark.slow
def test_more_forged_counts_are_refused_in_bounded_memory():
    seen = run_bounded(count_forgeries(1500, seed=1515), "counts (slow)")
    assert seen["refused"] > 800, seen
