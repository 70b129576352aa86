"""The traversal connectivity coder (MODE_TRAVERSAL): Edgebreaker structure, vertex labels and face order
relative to the traversal, permutations; round trips on awkward meshes, costs, corruption."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshlab_motion.codec import connectivity as cn
from meshlab_motion.codec import edgebreaker as eb
from meshlab_motion.codec import permutation as pm
from meshlab_motion.errors import BitstreamError, ParameterError
from meshlab_motion.sequence import fan_triangulate


def torus(n: int, m: int) -> np.ndarray:
    """Triangles of an ``n x m`` torus (genus 1: the traversal meets a handle)."""
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")

    def v(a, b):
        return (a % n) * m + (b % m)

    a, b, c, d = v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])


def sheet(n: int, m: int) -> np.ndarray:
    """Triangles of an ``n x m`` vertex grid (one boundary loop)."""
    i, j = np.meshgrid(np.arange(n - 1), np.arange(m - 1), indexing="ij")
    a = i * m + j
    b, c, d = a + m, a + m + 1, a + 1
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])


def mobius(n: int) -> np.ndarray:
    """A Moebius strip: non-orientable, its last edge joins faces of opposite orientation."""
    f = []
    for k in range(n):
        a, b = 2 * k, 2 * k + 1
        c, d = (2 * k + 2, 2 * k + 3) if k < n - 1 else (1, 0)
        f += [[a, b, d], [a, d, c]]
    return np.array(f)


def lfact(n: int) -> float:
    return sum(math.log2(k) for k in range(2, n + 1))


def rolled(faces: np.ndarray, shift: np.ndarray) -> np.ndarray:
    return faces[np.arange(len(faces))[:, None], (np.arange(3)[None, :] + shift[:, None]) % 3]


CASES = {
    "triangle": (np.array([[0, 1, 2]]), None),
    "tetrahedron": (np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), None),
    "torus": (torus(7, 5), None),
    "sheet": (sheet(6, 7), None),
    "moebius": (mobius(9), None),
    "two components": (np.concatenate([torus(4, 5), sheet(4, 4) + 20]), None),
    "repeated": (np.array([[0, 1, 2], [0, 1, 2], [2, 1, 0], [0, 1, 2]]), None),
    "degenerate": (np.array([[0, 0, 1], [0, 1, 2], [2, 2, 2], [1, 3, 2], [3, 1, 1]]), None),
    "unused vertices": (np.array([[0, 1, 5], [5, 1, 7]]), 12),
    "non-manifold vertex": (np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [0, 4, 5], [0, 5, 6]]), None),
    "non-manifold edge": (np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5]]), None),
    "quads and an n-gon": (
        fan_triangulate(
            np.array([4, 4, 4, 6]), np.array([0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 4, 5, 6, 7, 9, 8])
        )[0],
        None,
    ),
}


def _check_round_trip(faces, n_vertices, face_order):
    M = faces.shape[0]
    N = n_vertices if n_vertices is not None else int(faces.max()) + 1
    code = cn.encode_connectivity(faces, N, face_order=face_order, modes=[cn.MODE_TRAVERSAL])
    assert code.data[0] == cn.MODE_TRAVERSAL
    out = cn.decode_faces(code.data, M, N)
    np.testing.assert_array_equal(out, rolled(faces[code.order], code.shift))
    if face_order == "keep":
        assert code.kept
        np.testing.assert_array_equal(out, faces)
    else:  # the same oriented triangles, each once
        assert np.array_equal(np.sort(code.order), np.arange(M))
    return code


def assert_bit_flips_raise_or_stay_in_range(data: bytes, M: int, N: int, rng, *, first: int) -> None:
    """300 single-bit flips of ``data`` (from byte ``first`` on): each decode raises BitstreamError or
    gives ``M`` faces with indices in range, and more than half of them raise."""
    flips = 0
    for _ in range(300):
        b = bytearray(data)
        i = int(rng.integers(first, len(b)))
        b[i] ^= 1 << int(rng.integers(0, 8))
        try:
            out = cn.decode_faces(bytes(b), M, N)
        except BitstreamError:
            flips += 1
            continue
        assert out.shape == (M, 3) and out.min() >= 0 and out.max() < N
    assert flips > 150


@pytest.mark.parametrize("face_order", cn.FACE_ORDERS)
@pytest.mark.parametrize("name", sorted(CASES))
def test_traversal_round_trip(name, face_order):
    faces, n = CASES[name]
    _check_round_trip(faces, n, face_order)
    rng = np.random.default_rng(7)  # shuffled, corners rotated
    g = rolled(faces[rng.permutation(len(faces))], rng.integers(0, 3, len(faces)))
    _check_round_trip(g, n, face_order)


@pytest.mark.parametrize("seed", range(40))
def test_traversal_round_trip_random_meshes(seed):
    rng = np.random.default_rng(seed)
    kind = seed % 4
    if kind == 0:  # a triangle soup: every kind of non-manifold edge and vertex
        faces = rng.integers(0, rng.integers(3, 25), size=(rng.integers(1, 60), 3))
    elif kind == 1:  # a torus with holes
        faces = torus(rng.integers(3, 8), rng.integers(3, 8))
        faces = faces[rng.random(len(faces)) > 0.25]
    elif kind == 2:  # some faces flipped
        faces = torus(rng.integers(3, 8), rng.integers(3, 8))
        flip = rng.random(len(faces)) < 0.15
        faces[flip] = faces[flip][:, ::-1]
    else:  # vertices pinched together
        faces = sheet(rng.integers(3, 8), rng.integers(3, 8))
        n = int(faces.max()) + 1
        to = np.where(rng.random(n) < 0.8, np.arange(n), rng.integers(0, n, n))
        faces = to[faces]
    if len(faces) == 0:
        faces = np.array([[0, 1, 2]])
    faces = faces[rng.permutation(len(faces))]
    for face_order in cn.FACE_ORDERS:
        _check_round_trip(faces, None, face_order)


def test_traversal_on_real_meshes(horse_dir, cow_dir):
    from meshlab_motion import exchange

    for folder in (horse_dir, cow_dir):
        cl = exchange.load_sequence(folder, frames="0:1").cleaning
        keep = _check_round_trip(cl.original_faces, cl.n_original, "keep")
        anyo = _check_round_trip(cl.original_faces, cl.n_original, "any")
        assert len(anyo.data) < len(keep.data) < 8 * lfact(len(cl.original_faces)) / 8
        assert len(cn.encode_faces(cl.original_faces, cl.n_original)) <= len(keep.data)


def test_shuffled_faces_cost_their_log2_factorial_and_ordered_ones_little():
    faces = torus(60, 40)
    M, N = len(faces), int(faces.max()) + 1
    tr = [cn.MODE_TRAVERSAL]
    any_ = cn.encode_connectivity(faces, N, face_order="any", modes=tr)
    # an input in the traversal's own order (what an ordered export looks like to the coder)
    ordered = cn.decode_faces(any_.data, M, N)
    kept = cn.encode_connectivity(ordered, N, face_order="keep", modes=tr)
    assert (len(kept.data) - len(any_.data)) * 8 < 0.15 * M
    rng = np.random.default_rng(3)
    shuffled = faces[rng.permutation(M)]

    def order_bits(g):
        keep = cn.encode_faces(g, N, modes=tr)
        return 8 * (len(keep) - len(cn.encode_faces(g, N, face_order="any", modes=tr)))

    extra = order_bits(shuffled)
    assert 0.95 * lfact(M) < extra < lfact(M) + 0.6 * M  # the order, and the corner shifts relative to it
    extra = order_bits(rolled(shuffled, rng.integers(0, 3, M)))  # random rotations: log2(3) bits a face
    assert lfact(M) + 1.5 * M < extra < lfact(M) + 1.85 * M


def test_any_order_keeps_vertex_labels_and_is_smaller():
    faces = np.concatenate([torus(30, 20), sheet(10, 10) + 600])
    rng = np.random.default_rng(0)
    faces = faces[rng.permutation(len(faces))]
    N = int(faces.max()) + 5
    code = cn.encode_connectivity(faces, N, face_order="any")
    assert not code.kept and code.data[0] == cn.MODE_TRAVERSAL
    assert len(code.data) < len(cn.encode_faces(faces, N)) / 4
    out = cn.decode_faces(code.data, len(faces), N)
    key = np.sort(faces, axis=1)
    assert {tuple(r) for r in np.sort(out, axis=1)} == {tuple(r) for r in key}


def test_modes_restrict_encoder_and_decoder():
    faces = torus(10, 8)
    data = cn.encode_faces(faces, face_order="any", modes=[cn.MODE_TRAVERSAL])
    with pytest.raises(BitstreamError, match="connectivity section: unknown coding mode 3"):
        cn.decode_faces(data, len(faces), 80, modes=cn.MODES_V2)
    v2 = cn.encode_connectivity(faces, face_order="any", modes=cn.MODES_V2)
    assert v2.kept and v2.data[0] in cn.MODES_V2
    with pytest.raises(ParameterError, match="face_order"):
        cn.encode_faces(faces, face_order="random")
    with pytest.raises(ParameterError, match="modes"):
        cn.encode_faces(faces, modes=[9])


@pytest.mark.parametrize("face_order", cn.FACE_ORDERS)
def test_corrupt_traversal_streams_raise_bitstream_error(face_order):
    rng = np.random.default_rng(11)
    faces = np.concatenate([torus(8, 7), sheet(5, 5) + 60, [[0, 0, 1]]])
    faces = faces[rng.permutation(len(faces))]
    M, N = len(faces), int(faces.max()) + 1
    data = cn.encode_faces(faces, N, face_order=face_order, modes=[cn.MODE_TRAVERSAL])
    for cut in (1, 2, len(data) // 3, len(data) - 1):
        with pytest.raises(BitstreamError, match="connectivity section"):
            cn.decode_faces(data[:cut], M, N)
    with pytest.raises(BitstreamError, match="connectivity section"):
        cn.decode_faces(data + b"\x00", M, N)
    with pytest.raises(BitstreamError, match="connectivity section"):
        cn.decode_faces(data, M + 1, N)
    assert_bit_flips_raise_or_stay_in_range(data, M, N, rng, first=1)


def test_edgebreaker_structure_of_a_torus_glues_its_handles_explicitly():
    faces = torus(9, 6)
    st = eb.encode_structure(faces)
    assert st.n_components == 1 and st.symbols.size == len(faces) - 1
    assert st.explicit.shape[0] >= 2  # genus 1: two handle edges
    w, partner, n_cls, classes = eb.decode_structure(st.symbols, 1, st.explicit)
    assert n_cls == st.n_classes and np.array_equal(classes, st.classes)
    with pytest.raises(BitstreamError, match="components"):
        eb.wrap(st.symbols[:-1], 1)


@pytest.mark.parametrize("n", [0, 1, 2, 7, 64, 65, 300, 5000])
def test_permutation_round_trip_and_cost(n):
    rng = np.random.default_rng(n)
    p = rng.permutation(n)
    buf = pm.encode_permutation(p)
    np.testing.assert_array_equal(pm.decode_permutation(buf, n), p)
    if n >= 300:
        assert 8 * len(buf) < lfact(n) + 0.1 * n + 64  # + mode byte, block length, ANS flush
    assert pm.encode_permutation(np.arange(n)) == bytes([pm.PERM_IDENTITY])
    runs = np.concatenate([np.arange(n // 2, n), np.arange(n // 2)])  # two increasing runs
    assert len(pm.encode_permutation(runs)) <= 12 + n // 4  # (12: with a stream sentinel word, version 6)
    np.testing.assert_array_equal(pm.decode_permutation(pm.encode_permutation(runs), n), runs)


def test_permutation_decoder_rejects_what_is_not_a_permutation():
    buf = pm.encode_permutation(np.array([3, 0, 2, 1, 4]))
    with pytest.raises(BitstreamError, match="permutation"):
        pm.decode_permutation(bytes([pm.PERM_DELTA]) + b"\x00" * 8, 5)
    with pytest.raises(BitstreamError, match="permutation"):
        pm.decode_permutation(bytes([9]) + buf[1:], 5)
    with pytest.raises(BitstreamError, match="permutation"):
        pm.decode_permutation(b"", 5)


def test_connectivity_parts_add_up():
    faces = torus(12, 9)[np.random.default_rng(2).permutation(216)]
    for face_order in cn.FACE_ORDERS:
        data = cn.encode_faces(faces, face_order=face_order, modes=[cn.MODE_TRAVERSAL])
        parts = cn.connectivity_parts(data)
        assert parts["mode"] == cn.MODE_TRAVERSAL and parts["bytes"] == len(data)
        assert ("face order" in parts) == (face_order == "keep")
        assert sum(v for k, v in parts.items() if k not in ("mode", "bytes", "shift model")) == len(data)
    lz = cn.encode_faces(faces, modes=[cn.MODE_LZMA])
    assert cn.connectivity_parts(lz) == {"mode": cn.MODE_LZMA, "bytes": len(lz)}


def test_face_order_is_an_encode_option_checked_when_built():
    from meshlab_motion.codec import EncodeOptions

    assert EncodeOptions().face_order == "keep" and EncodeOptions(face_order="any").face_order == "any"
    assert EncodeOptions(face_order="any").as_dict()["face_order"] == "any"
    with pytest.raises(ParameterError, match="face_order"):
        EncodeOptions(face_order="random")
    assert EncodeOptions.flag("face_order") == "--face-order"


# ---------------------------------------------------------------------------------------------------
# orders that follow a pattern: strided vertex labels (CHAINS_STRIDES), keyed face orders (FLAG_FACE_KEY)
# ---------------------------------------------------------------------------------------------------


def grid_items(W: int, H: int):
    """Vertices of a ``W x H`` grid as items in a sweep order (by diagonal, like a traversal front) and
    their grid neighbours as candidates, latest item first: ``(row, col, cand)``."""
    r, c = np.divmod(np.arange(W * H), W)
    items = np.lexsort((r, r + c))  # item -> vertex
    item_of = np.empty(W * H, dtype=np.int64)
    item_of[items] = np.arange(W * H)
    r, c = r[items], c[items]
    nb = []
    for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        rr, cc = r + dr, c + dc
        ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        nb.append(np.where(ok, item_of[np.clip(rr, 0, H - 1) * W + np.clip(cc, 0, W - 1)], -1))
    return r, c, -np.sort(-np.stack(nb, axis=1), axis=1)


def chains_model(buf: bytes) -> int:
    _, pos = pm.read_uvarints(buf, 1, 0)
    return buf[pos]


def test_strided_chains_round_trip_grid_orders_and_cost_no_more():
    W, H = 40, 30
    n = W * H
    r, c, cand = grid_items(W, H)
    rng = np.random.default_rng(5)
    x = c + 0.37 * r + 0.01 * rng.random(n)  # a spatial sort (the sample's order: by a coordinate)
    targets = {
        "row-major": r * W + c,
        "column-major": c * H + r,
        "spatial sort": np.argsort(np.argsort(x)),
        "random": rng.permutation(n),
    }
    sizes = {}
    for name, t in targets.items():
        old = pm.encode_chains(t, cand)
        new = pm.encode_chains(t, cand, strides=True)
        np.testing.assert_array_equal(pm.decode_chains(new, cand), t)
        assert len(new) <= len(old), name  # the encoder keeps the smaller code: never bigger
        sizes[name] = (len(old), len(new), chains_model(new))
    for name in ("row-major", "column-major"):
        assert 8 * sizes[name][1] < 0.5 * n, sizes  # a grid order: a fraction of a bit per vertex
    old, new, model = sizes["spatial sort"]
    assert model == pm.CHAINS_STRIDES and new < 0.5 * old, sizes
    assert sizes["random"][1] == sizes["random"][0]  # random: strides do not pay, old code kept
    assert 8 * sizes["random"][1] < lfact(n) + 0.3 * n


def test_strided_code_forced_round_trips_and_rejects_forgeries():
    W, H = 12, 9
    r, c, cand = grid_items(W, H)
    for t in (c * H + r, np.random.default_rng(1).permutation(W * H)):
        buf = pm._encode_strides(t, cand)
        assert chains_model(buf) == pm.CHAINS_STRIDES
        np.testing.assert_array_equal(pm.decode_chains(buf, cand), t)
    K, pos = pm.read_uvarints(buf, 1, 0)
    head, body = buf[: pos + 1], buf[pos + 2 :]  # the stride count is one varint byte here
    for k in (0, pm.MAX_STRIDES + 1, 127):
        with pytest.raises(BitstreamError, match="strides"):
            pm.decode_chains(head + bytes([k]) + body, cand)
    with pytest.raises(BitstreamError, match="residual items"):
        pm.decode_chains(pm.write_uvarints([int(K[0]) + 1]) + buf[pos:], cand)
    with pytest.raises(BitstreamError):
        pm.decode_chains(buf[:-3], cand)
    with pytest.raises(BitstreamError):  # the same code read with other candidates: not a permutation
        pm.decode_chains(buf, np.roll(cand, 1, axis=0))


def relabelled_sheet(n: int, m: int, key) -> np.ndarray:
    """:func:`sheet` with its vertices renumbered in the order of ``key(row, col)``."""
    faces = sheet(n, m)
    i, j = np.divmod(np.arange(n * m), m)
    rank = np.empty(n * m, dtype=np.int64)
    rank[np.lexsort((j, i, key(i, j)))] = np.arange(n * m)
    return rank[faces]


def traversal_block(data: bytes, name: str) -> bytes:
    parts = cn.connectivity_parts(data)
    pos = parts["head"]
    for block in cn.TRAVERSAL_BLOCKS:
        b, nxt = pm.read_blob(data, pos, "test")
        if block == name:
            return b
        pos = nxt
    raise KeyError(name)


def test_spatially_sorted_vertex_labels_cost_less_and_round_trip(monkeypatch):
    faces = relabelled_sheet(40, 40, lambda i, j: j + 0.43 * i)  # sorted by a coordinate, as the sample
    code = _check_round_trip(faces, None, "any")
    labels = traversal_block(code.data, "labels")
    assert chains_model(labels) == pm.CHAINS_STRIDES
    with monkeypatch.context() as m:  # what the stride-1 chains alone give
        m.setattr(cn, "encode_chains", lambda t, c, strides=False: pm.encode_chains(t, c))
        old = traversal_block(cn.encode_faces(faces, face_order="any", modes=[cn.MODE_TRAVERSAL]), "labels")
    assert chains_model(old) != pm.CHAINS_STRIDES and len(labels) < 0.8 * len(old)  # measured 0.73


@pytest.mark.parametrize("key", ["ascending", "descending", "corners"])
def test_face_orders_sorted_by_vertex_labels_cost_little(key, monkeypatch):
    faces = relabelled_sheet(25, 20, lambda i, j: i)  # row-major vertices, as Blender numbers a grid
    rng = np.random.default_rng(4)
    faces = rolled(faces, rng.integers(0, 3, len(faces)))  # any corner rotation ...
    s = np.sort(faces, axis=1)
    order = {  # ... and the faces in an order the decoder can rebuild from the vertex labels
        "ascending": np.lexsort((s[:, 2], s[:, 1], s[:, 0])),
        "descending": np.lexsort((s[:, 0], s[:, 1], s[:, 2])),
        "corners": np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0])),
    }[key]
    faces = faces[order]
    M = len(faces)
    code = _check_round_trip(faces, None, "keep")
    assert code.data[1] == cn.FLAG_ORDER_KEPT | cn.FLAG_FACE_KEY
    block = traversal_block(code.data, "face order")
    assert 8 * len(block) < (math.log2(3) + 0.3) * M  # the random rotations, and the order nearly free
    with monkeypatch.context() as m:  # without the keys: chains over neighbouring faces only
        m.setattr(cn, "FACE_KEYS", ())
        old = traversal_block(cn.encode_faces(faces, modes=[cn.MODE_TRAVERSAL]), "face order")
        shuffled = faces[rng.permutation(M)]  # no pattern: the key does not help, nothing is lost
        before = cn.encode_faces(shuffled, modes=[cn.MODE_TRAVERSAL])
    assert len(block) < 0.7 * len(old)
    after = cn.encode_faces(shuffled, modes=[cn.MODE_TRAVERSAL])
    assert len(after) <= len(before)


def test_corrupt_strided_and_keyed_streams_raise_bitstream_error():
    faces = relabelled_sheet(20, 20, lambda i, j: j + 0.05 * i)
    s = np.sort(faces, axis=1)
    faces = faces[np.lexsort((s[:, 2], s[:, 1], s[:, 0]))]
    M, N = len(faces), int(faces.max()) + 1
    data = cn.encode_faces(faces, N, modes=[cn.MODE_TRAVERSAL])
    assert data[1] == cn.FLAG_ORDER_KEPT | cn.FLAG_FACE_KEY
    assert chains_model(traversal_block(data, "labels")) == pm.CHAINS_STRIDES
    for cut in (3, len(data) // 2, len(data) - 1):
        with pytest.raises(BitstreamError, match="connectivity section"):
            cn.decode_faces(data[:cut], M, N)
    with pytest.raises(BitstreamError, match="unknown flags"):
        cn.decode_faces(data[:1] + bytes([cn.FLAG_FACE_KEY]) + data[2:], M, N)
    assert_bit_flips_raise_or_stay_in_range(data, M, N, np.random.default_rng(12), first=2)


def fan_quads(n: int, m: int, seed: int) -> np.ndarray:
    """An ``n x m`` quad torus with row-major vertex labels, fan-triangulated as the OBJ reader does,
    the quads in a seeded random order, each starting at its greatest label (a pattern of the labels'
    ranks, as Blender's subdivided meshes have), one in five at a random corner."""
    rng = np.random.default_rng(seed)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")

    def v(a, b):
        return (a % n) * m + (b % m)

    quads = np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)], -1).reshape(-1, 4)
    start = np.where(rng.random(len(quads)) < 0.2, rng.integers(0, 4, len(quads)), np.argmax(quads, axis=1))
    quads = quads[np.arange(len(quads))[:, None], (np.arange(4)[None, :] + start[:, None]) % 4]
    quads = quads[rng.permutation(len(quads))]
    return fan_triangulate(np.full(len(quads), 4), quads.ravel())[0]


def face_order_block(faces: np.ndarray) -> bytes:
    return traversal_block(cn.encode_faces(faces, modes=[cn.MODE_TRAVERSAL]), "face order")


@pytest.mark.parametrize("model", cn.SHIFT_MODELS)
@pytest.mark.parametrize("name", ["torus", "two components", "degenerate", "quads and an n-gon", "fan quads"])
def test_every_corner_shift_model_round_trips(name, model, monkeypatch):
    faces, n = (fan_quads(6, 5, 1), None) if name == "fan quads" else CASES[name]
    faces = rolled(faces, np.random.default_rng(3).integers(0, 3, len(faces)))
    N = n if n is not None else int(faces.max()) + 1
    with monkeypatch.context() as m:  # the encoder may only use ``model``; the decoder reads them all
        m.setattr(cn, "SHIFT_MODELS", (model,))
        data = cn.encode_faces(faces, N, modes=[cn.MODE_TRAVERSAL])
    assert traversal_block(data, "face order")[0] == model
    np.testing.assert_array_equal(cn.decode_faces(data, len(faces), N), faces)


def forced_shift_code(model: int, monkeypatch):
    """``(faces, M, N, data)``: a fan-quad torus coded with the corner shift ``model`` only."""
    faces = fan_quads(12, 10, 5)
    M, N = len(faces), int(faces.max()) + 1
    with monkeypatch.context() as m:
        m.setattr(cn, "SHIFT_MODELS", (model,))
        data = cn.encode_faces(faces, N, modes=[cn.MODE_TRAVERSAL])
    return faces, M, N, data


def test_batched_corner_shifts_reject_bad_levels(monkeypatch):
    faces, M, N, data = forced_shift_code(cn.SHIFT_BATCHED, monkeypatch)
    np.testing.assert_array_equal(cn.decode_faces(data, M, N), faces)
    block = traversal_block(data, "face order")
    at = data.index(block)
    assert data[at] == cn.SHIFT_BATCHED and 1 <= data[at + 1] <= cn.SHIFT_MAX_LEVELS
    for levels in (0, cn.SHIFT_MAX_LEVELS + 1):
        with pytest.raises(BitstreamError, match="bad corner shift levels"):
            cn.decode_faces(data[: at + 1] + bytes([levels]) + data[at + 2 :], M, N)


def test_corner_shifts_in_context_cost_less_on_fan_triangulated_quads(monkeypatch):
    faces = fan_quads(40, 30, 7)  # 2,400 quads: a shift model of ranks and traversal symbols pays
    block = face_order_block(faces)
    assert block[0] in (cn.SHIFT_BY_RANKS, cn.SHIFT_BY_RANKS_AND_SYMBOL, cn.SHIFT_BATCHED)
    with monkeypatch.context() as m:  # the two context-free models of format version 3
        m.setattr(cn, "SHIFT_MODELS", (cn.SHIFT_DECODED, cn.SHIFT_BY_LABEL))
        old = face_order_block(faces)
    assert len(block) < len(old) - 0.4 * len(faces) / 8  # measured: 0.59 bit per face less (seed 7)


def test_corrupt_corner_shift_contexts_raise_bitstream_error(monkeypatch):
    faces, M, N, data = forced_shift_code(cn.SHIFT_BY_RANKS_AND_SYMBOL, monkeypatch)
    block = traversal_block(data, "face order")
    at = data.index(block)
    for model in (cn.SHIFT_DECODED, cn.SHIFT_BY_RANKS, cn.SHIFT_BATCHED, len(cn.SHIFT_MODELS)):  # others
        forged = data[:at] + bytes([model]) + data[at + 1 :]
        with pytest.raises(BitstreamError, match="connectivity section: "):
            cn.decode_faces(forged, M, N)
    with pytest.raises(BitstreamError, match="bad corner shift model"):  # not in a version-4 file
        cn.decode_faces(data, M, N, contexts=False)
    assert_bit_flips_raise_or_stay_in_range(data, M, N, np.random.default_rng(21), first=at)


def test_hinted_chains_round_trip_and_need_their_hint():
    W, H = 40, 30
    r, c, cand = grid_items(W, H)
    rng = np.random.default_rng(2)
    t = rng.permutation(W * H)
    sym = pm.chain_symbols(t, cand)
    hint = (sym == 0).astype(np.int64)  # a hint that knows the symbol: the chains cost their roots only
    buf = pm.encode_chains(t, cand, hint=hint, n_hints=2)
    assert chains_model(buf) in (pm.CHAINS_BY_HINT, pm.CHAINS_BY_HINT_AND_CANDIDATES)
    assert len(buf) < len(pm.encode_chains(t, cand))
    np.testing.assert_array_equal(pm.decode_chains(buf, cand, hint=hint, n_hints=2), t)
    with pytest.raises(BitstreamError, match="unknown chain model"):  # a reader without the hint
        pm.decode_chains(buf, cand)
    with pytest.raises(BitstreamError):  # another hint: the counts do not fit its rows, or no permutation
        pm.decode_chains(buf, cand, hint=1 - hint, n_hints=2)


def test_fan_hint_makes_the_kept_order_of_fan_triangulated_quads_cheaper(monkeypatch):
    faces = fan_quads(40, 30, 7)
    block = face_order_block(faces)
    with monkeypatch.context() as m:  # without the hint (format version 4's chain models)
        m.setattr(cn, "_fan_hint", lambda rolled, cand: None)
        old = face_order_block(faces)
    assert len(block) < len(old) - 0.5 * len(faces) / 8  # measured: 0.70 bit per face less (seed 7)
    np.testing.assert_array_equal(cn.decode_faces(cn.encode_faces(faces), len(faces), int(faces.max()) + 1),
                                  faces)


def test_chain_order_relative_to_a_root_key_round_trips():
    W, H = 40, 30
    r, c, cand = grid_items(W, H)
    col = np.random.default_rng(5).permutation(W)[c]
    t = col * H + r  # chains up the columns, the columns in a shuffled order ...
    key = col  # ... which this key gives: with it the chains' order is the identity
    for root_key in (None, key, np.random.default_rng(3).permutation(W * H)):
        buf = pm.encode_chains(t, cand, root_key=root_key)
        np.testing.assert_array_equal(pm.decode_chains(buf, cand, root_key=root_key), t)
    assert len(pm.encode_chains(t, cand, root_key=key)) < len(pm.encode_chains(t, cand))
    # read without its key, the code gives the chains in another order
    assert not np.array_equal(pm.decode_chains(pm.encode_chains(t, cand, root_key=key), cand), t)


def test_kept_face_order_codes_its_chains_order_relative_to_the_key(monkeypatch):
    faces = fan_quads(40, 30, 9)
    quad_max = faces.reshape(-1, 2, 3).max(axis=(1, 2))  # the quads listed by their greatest label
    faces = faces.reshape(-1, 2, 3)[np.argsort(quad_max, kind="stable")].reshape(-1, 3)
    M, N = len(faces), int(faces.max()) + 1
    data = cn.encode_faces(faces, N, modes=[cn.MODE_TRAVERSAL])
    block = traversal_block(data, "face order")
    assert data[1] == cn.FLAG_ORDER_KEPT | cn.FLAG_FACE_KEY
    _, p = pm.read_blob(block, 1, "test")
    _, p = pm.read_blob(block, p, "test")
    assert block[p] == cn.KEY_DESCENDING and block[p + 1] in (cn.KEYED_ROOTS, cn.KEYED_CHAINS_ROOTS)
    np.testing.assert_array_equal(cn.decode_faces(data, M, N), faces)
    with monkeypatch.context() as m:  # a version-4 shift model: the key coding is what a v4 reader refuses
        m.setattr(cn, "SHIFT_MODELS", (cn.SHIFT_DECODED,))
        v4_shifts = cn.encode_faces(faces, N, modes=[cn.MODE_TRAVERSAL])
    with pytest.raises(BitstreamError, match="bad face order key"):
        cn.decode_faces(v4_shifts, M, N, contexts=False)
    with monkeypatch.context() as m:  # what the keyed codings of version 4 give
        m.setattr(cn, "KEYED_ROOT_ORDERS", False)
        old = traversal_block(cn.encode_faces(faces, N, modes=[cn.MODE_TRAVERSAL]), "face order")
    assert len(block) < 0.9 * len(old)  # measured: 0.83 (587 / 705 bytes)


def alternating_jumps(n_blocks: int, seed: int) -> np.ndarray:
    """A permutation of blocks of 4 whose deltas alternate: three steps of +1, then a jump of a random
    size -- deltas whose classes are predictable from their neighbours', not from their frequencies."""
    rng = np.random.default_rng(seed)
    starts = rng.permutation(n_blocks) * 4
    return (starts[:, None] + np.arange(4)[None, :]).ravel()


def test_permutation_deltas_coded_in_context_round_trip_and_cost_less():
    p = alternating_jumps(500, 1)
    buf = pm.encode_permutation(p)
    assert buf[0] == pm.PERM_DELTA_CONTEXT
    np.testing.assert_array_equal(pm.decode_permutation(buf, p.size), p)
    plain = bytes([pm.PERM_DELTA]) + pm.encode_uints(pm.zigzag(np.diff(p, prepend=-1) - 1))
    assert len(buf) < 0.9 * len(plain)  # measured: 0.83 (796 / 957 bytes)
    for levels in range(1, pm.PERM_MAX_LEVELS + 1):  # every level count the decoder may read
        d = pm.zigzag(np.diff(p, prepend=-1) - 1)
        forced = pm._encode_delta_context(d, levels)
        np.testing.assert_array_equal(pm.decode_permutation(forced, p.size), p)
    with pytest.raises(BitstreamError, match="unknown permutation mode 3"):  # not in version 4
        pm.decode_permutation(buf, p.size, contexts=False)
    for forged in (buf[:1] + bytes([0]) + buf[2:], buf[:1] + bytes([pm.PERM_MAX_LEVELS + 1]) + buf[2:],
                   buf[: len(buf) // 2]):
        with pytest.raises(BitstreamError):
            pm.decode_permutation(forged, p.size)
    rng = np.random.default_rng(4)
    for _ in range(200):  # bit flips: an error or some permutation, never anything else
        b = bytearray(buf)
        b[int(rng.integers(1, len(b)))] ^= 1 << int(rng.integers(0, 8))
        try:
            q = pm.decode_permutation(bytes(b), p.size)
        except BitstreamError:
            continue
        assert np.array_equal(np.sort(q), np.arange(p.size))


@pytest.mark.parametrize("kind", ["random", "runs", "jumps"])
def test_permutation_estimate_is_close_to_the_code(kind):
    n = 3000
    p = {"random": np.random.default_rng(6).permutation(n),
         "runs": np.concatenate([np.arange(n // 2, n), np.arange(n // 2)]),
         "jumps": alternating_jumps(n // 4, 2)}[kind]
    size = len(pm.encode_permutation(p))
    assert abs(pm.permutation_estimate(p) - size) <= 0.05 * size + 16  # what the encoder ranks by
