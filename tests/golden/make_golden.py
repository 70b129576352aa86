"""Regenerate the golden .mmc files of this folder: ``python tests/golden/make_golden.py``.

The animation is analytic (a waving 9 x 9 grid, 12 frames), the parameters fixed, so re-encoding it
must give the committed bytes exactly while the format version stays the same. Regenerate only on a
deliberate format change (and bump ``FORMAT_VERSION`` in ``meshlab_motion/codec/bitstream.py``).

What this script writes (format version 6): ``wave-grid-v6.mmc`` (two temporal clusters, four
fragments), ``quad-grid-v6.mmc`` (the grid as quads with UVs and materials), the grid with its
triangles shuffled and their corners rotated (seeded; 17 x 17 vertices), coded with the traversal
connectivity mode: ``shuffled-grid-keep-v6.mmc`` (the face order kept) and ``shuffled-grid-any-v6.mmc``
(``face_order="any"``: the faces come back in the decoder's traversal order), ``fan-grid-keep-v6.mmc``
(the 17 x 17 grid's quads fan-triangulated, in a seeded order: the kept face order's corner shifts
coded in context, shift model 2 or 3), ``delta-context-permutation-v6.bin`` (not a file: one permutation
code of mode ``PERM_DELTA_CONTEXT``, as the face order's chains hold it), ``creature-connectivity-v6.bin``
(not a file either: the connectivity section of ``samples/creature``'s first frame, its corner shifts
in dyadic batches, ``SHIFT_BATCHED``), and ``warped-grid-v6.mmc``
(an irregularly spaced grid whose fragment codes its KLT rows after the first in the edge-length
bases, ``GEOMETRY_EDGE_LENGTH``; decodes to ``warped-grid-v6.decoded.npy``) and
``warped-grid-shapes-v6.mmc`` (96 frames of it in three fragments on shared shapes coded in the
edge-length bases of shape 0, ``FLAG_SHAPES_EDGE_LENGTH``), and ``wave-grid-shapes-v6.mmc`` (the grid
over 24 frames, one temporal cluster, three fragments of 8 frames on shared shapes: their weights coded
in the DCT domain, ``WEIGHTS_DCT``; decodes to ``wave-grid-shapes-v6.decoded.npy``), and
``jitter-grid-atoms-v6.mmc`` (every vertex of the grid on its own smooth path: three fragments on the
shared DCT atoms, no weights sent, ``WEIGHTS_ATOMS``; decodes to ``jitter-grid-atoms-v6.decoded.npy``), and
``hard-frame-corrected-v6.mmc`` (a 16 x 16 sheet over 32 frames, one fragment, whose frame 12 is
shrunk about its centre: coded at ``target_kg=0.5, max_frame_kg="auto"``, that frame carries a
per-frame correction, ``FLAG_FRAME_CORRECTIONS``; decodes to ``hard-frame-corrected-v6.decoded.npy``), and
``rigid-parts-motion-v6.mmc`` (three separate slabs moving rigidly, 24 frames in three fragments, coded
with motion compensation: the MOTION section and ``FLAG_MOTION``; decodes to
``rigid-parts-motion-v6.decoded.npy``).

Frozen, never regenerated, checked to still decode: ``wave-grid-v1.mmc`` (the version-1 encoder, one
temporal block, commit 416b61c; decodes to ``wave-grid-v1.decoded.npy``), ``wave-grid-v2.mmc`` and
``quad-grid-v2.mmc`` (the version-2 encoder, commit c2c62d0; ``wave-grid-v2.decoded.npy``), and the
version-3 files ``wave-grid-v3.mmc``, ``quad-grid-v3.mmc``, ``shuffled-grid-{keep,any}-v3.mmc`` (the
version-3 encoder, commit 6e2d9ab; ``wave-grid-v3.decoded.npy``), and the version-4 files ``*-v4.mmc``
(the version-4 encoder, commit 13a3482; their ``*-v4.decoded.npy``), and the version-5 files
``*-v5.mmc`` with ``delta-context-permutation-v5.bin`` and ``creature-connectivity-v5.bin`` (the version-5
encoder, commit 5756b5d: the same coding as version 6 without the streams' sentinels; their
``*-v5.decoded.npy``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "wave-grid-v6.mmc"
EXPECTED = HERE / "wave-grid-v6.decoded.npy"
GOLDEN_QUADS = HERE / "quad-grid-v6.mmc"  # the grid as quads with UVs, materials, an object name
GOLDEN_SHUFFLED = {order: HERE / f"shuffled-grid-{order}-v6.mmc" for order in ("keep", "any")}
GOLDEN_FANS = HERE / "fan-grid-keep-v6.mmc"  # fan-triangulated quads, corner shifts in context
GOLDEN_PERMUTATION = HERE / "delta-context-permutation-v6.bin"  # a PERM_DELTA_CONTEXT permutation code
GOLDEN_CREATURE_FACES = HERE / "creature-connectivity-v6.bin"  # the sample's connectivity section
GOLDEN_WARPED = HERE / "warped-grid-v6.mmc"  # an irregular grid: rows in the edge-length bases
EXPECTED_WARPED = HERE / "warped-grid-v6.decoded.npy"
GOLDEN_WARPED_SHAPES = HERE / "warped-grid-shapes-v6.mmc"  # 96 frames, 3 fragments, edge-length shapes
EXPECTED_WARPED_SHAPES = HERE / "warped-grid-shapes-v6.decoded.npy"
GOLDEN_COTANGENT = HERE / "warped-grid-cotangent-v6.mmc"  # the same, shapes in cotangent bases (flag 8)
EXPECTED_COTANGENT = HERE / "warped-grid-cotangent-v6.decoded.npy"


def _frozen(version: int, names: dict) -> dict:
    """``name -> (file, its decoded frames or None)`` of the frozen golden files of ``version``."""
    return {n: (HERE / f"{n}-v{version}.mmc", HERE / f"{n}-v{version}.decoded.npy" if d else None)
            for n, d in names.items()}


GOLDEN_V4 = _frozen(4, {  # frozen (the version-4 encoder, commit 13a3482)
    "wave-grid": True, "quad-grid": False, "shuffled-grid-keep": False, "shuffled-grid-any": False,
    "warped-grid": True, "warped-grid-shapes": True, "wave-grid-shapes": True,
})
GOLDEN_V5 = _frozen(5, {  # frozen (the version-5 encoder, commit 5756b5d)
    "wave-grid": True, "quad-grid": False, "shuffled-grid-keep": False, "shuffled-grid-any": False,
    "fan-grid-keep": False, "warped-grid": True, "warped-grid-shapes": True, "warped-grid-cotangent": True,
    "wave-grid-shapes": True, "jitter-grid-atoms": True, "hard-frame-corrected": True,
    "rigid-parts-motion": True,
})
#: frozen version-5 integer streams (no sentinels): a permutation code and a connectivity section
GOLDEN_PERMUTATION_V5 = HERE / "delta-context-permutation-v5.bin"
GOLDEN_CREATURE_FACES_V5 = HERE / "creature-connectivity-v5.bin"
GOLDEN_CORRECTED = HERE / "hard-frame-corrected-v6.mmc"  # one fragment, frame 12 corrected (version 6)
EXPECTED_CORRECTED = HERE / "hard-frame-corrected-v6.decoded.npy"
HARD_FRAME = 12
GOLDEN_V3 = HERE / "wave-grid-v3.mmc"  # frozen (the version-3 encoder, commit 6e2d9ab)
EXPECTED_V3 = HERE / "wave-grid-v3.decoded.npy"
GOLDEN_QUADS_V3 = HERE / "quad-grid-v3.mmc"  # frozen
GOLDEN_SHUFFLED_V3 = {order: HERE / f"shuffled-grid-{order}-v3.mmc" for order in ("keep", "any")}  # frozen
GOLDEN_SHAPES = HERE / "wave-grid-shapes-v6.mmc"  # shared shapes, weights WEIGHTS_DCT (version 6)
EXPECTED_SHAPES = HERE / "wave-grid-shapes-v6.decoded.npy"
GOLDEN_ATOMS = HERE / "jitter-grid-atoms-v6.mmc"  # full-rank motion: DCT atoms as shapes, WEIGHTS_ATOMS
EXPECTED_ATOMS = HERE / "jitter-grid-atoms-v6.decoded.npy"
GOLDEN_MOTION = HERE / "rigid-parts-motion-v6.mmc"  # three rigid slabs, motion compensation (version 6)
EXPECTED_MOTION = HERE / "rigid-parts-motion-v6.decoded.npy"
GOLDEN_V1 = HERE / "wave-grid-v1.mmc"  # frozen (see the module docstring)
EXPECTED_V1 = HERE / "wave-grid-v1.decoded.npy"
GOLDEN_V2 = HERE / "wave-grid-v2.mmc"  # frozen
EXPECTED_V2 = HERE / "wave-grid-v2.decoded.npy"
GOLDEN_QUADS_V2 = HERE / "quad-grid-v2.mmc"  # frozen
STEP = 1e-3
FRAGMENT_FRAMES = 4


def grid_faces(n: int) -> np.ndarray:
    """Triangles of an ``n x n`` vertex grid, ``(2 (n-1)^2, 3) int64``, row by row."""
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    b, c, d = a + 1, a + n, a + n + 1
    return np.stack([np.stack([a, b, d], 1), np.stack([a, d, c], 1)], 1).reshape(-1, 3).astype(np.int64)


def wave_grid(n: int = 9, frames: int = 12) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """A grid waving in z then bending: frames ``(F, n*n, 3)``, faces, names ``0001.obj...``."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    t = np.linspace(0, 1, frames)[:, None, None]
    x = np.broadcast_to(u, (frames, n, n))
    y = np.broadcast_to(v, (frames, n, n))
    z = 0.2 * np.sin(2 * np.pi * (u + t)) * np.where(t < 0.5, 1.0, 0.3) + 0.4 * (t - 0.5) ** 2 * v
    X = np.stack([x, y, z], -1).reshape(frames, n * n, 3)
    return X, grid_faces(n), tuple(f"{k + 1:04d}.obj" for k in range(frames))


def golden_animation():
    from meshlab_motion import Animation

    X, faces, names = wave_grid()
    return Animation(X, faces, names)


def shuffled_animation():
    """The wave grid (17 x 17: big enough for the traversal mode to win) with its triangles in a seeded
    random order, corners rotated at random."""
    from meshlab_motion import Animation

    X, faces, names = wave_grid(17)
    rng = np.random.default_rng(17)
    f = faces[rng.permutation(len(faces))]
    f = f[np.arange(len(f))[:, None], (np.arange(3)[None, :] + rng.integers(0, 3, len(f))[:, None]) % 3]
    return Animation(X, f, names)


def fan_animation():
    """The wave grid (17 x 17) as its 256 quads fan-triangulated, each from its greatest vertex label
    (one in five from a seeded random corner), the quads in a seeded random order and the vertices
    numbered at random (which the traversal mode codes best): the kept face order
    codes its corner shifts in context (shift model 2 or 3, format version 5)."""
    from meshlab_motion import Animation
    from meshlab_motion.sequence import fan_triangulate

    n = 17
    X, _, names = wave_grid(n)
    rng = np.random.default_rng(23)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    label = rng.permutation(n * n)  # vertex k of the grid is vertex label[k] of the file
    X = X[:, np.argsort(label)]
    quads = label[np.stack([a, a + n, a + n + 1, a + 1], 1)]
    start = np.where(rng.random(len(quads)) < 0.2, rng.integers(0, 4, len(quads)), np.argmax(quads, axis=1))
    quads = quads[np.arange(len(quads))[:, None], (np.arange(4)[None, :] + start[:, None]) % 4]
    quads = quads[rng.permutation(len(quads))]
    return Animation(X, fan_triangulate(np.full(len(quads), 4), quads.ravel())[0], names)


def quad_animation():
    """The wave grid as 64 quads with per-vertex UVs (u, v), materials ``top``/``bottom``, object ``grid``."""
    from meshlab_motion import Animation
    from meshlab_motion.sequence import Surface

    X, _, names = wave_grid()
    n = 9
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    quads = np.stack([a, a + n, a + n + 1, a + 1], 1)
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    surface = Surface(
        face_sizes=np.full(len(quads), 4),
        face_corners=quads.ravel(),
        uv=np.stack([u.ravel(), v.ravel()], 1),
        uv_index=quads.ravel(),
        statements=((0, "o", "grid"), (0, "usemtl", "top"), (32, "usemtl", "bottom")),
    )
    triangles, _ = surface.triangles()
    return Animation(X, triangles, names, surface=surface)


def warped_animation(frames: int = 12):
    """A 17 x 17 grid spaced as ``u**2, v**3`` (irregular edge lengths), waving for ``frames`` frames."""
    from meshlab_motion import Animation

    n = 17
    u, v = np.meshgrid(np.linspace(0, 1, n) ** 2, np.linspace(0, 1, n) ** 3, indexing="ij")
    t = np.linspace(0, 1, frames)[:, None, None]
    z = 0.2 * np.sin(2 * np.pi * (u + t)) + 0.1 * np.cos(3 * np.pi * v) * t
    X = np.stack([np.broadcast_to(u, z.shape), np.broadcast_to(v, z.shape), z], -1).reshape(frames, n * n, 3)
    return Animation(X, grid_faces(n), tuple(f"{k + 1:04d}.obj" for k in range(frames)))


def encode_golden_warped() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.method import Params

    params = Params(clusters=1, segments=1, max_segment_vertices=150)
    return encode_animation(warped_animation(), params, EncodeOptions(target_kg=0.2))


def encode_golden_warped_shapes() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.method import Params

    params = Params(clusters=1, segments=1, max_segment_vertices=150)
    return encode_animation(warped_animation(96), params, EncodeOptions(target_kg=0.2, fragment_frames=32))


def encode_golden_cotangent() -> bytes:
    """:func:`encode_golden_warped_shapes` with shapes 1.. in the cotangent bases of shape 0 (header flag
    8): the warped grid keeps the edge-length bases by measurement, so the choice is forced here."""
    from meshlab_motion.codec import fragment_coder, shapes

    kept = shapes.SHAPES_LAPLACIANS, fragment_coder.GEOMETRY_MARGIN
    shapes.SHAPES_LAPLACIANS, fragment_coder.GEOMETRY_MARGIN = ("cotangent",), -1.0
    try:
        return encode_golden_warped_shapes()
    finally:
        shapes.SHAPES_LAPLACIANS, fragment_coder.GEOMETRY_MARGIN = kept


def golden_params():
    from meshlab_motion.method import Params

    return Params(clusters=2, segments=2, max_segment_vertices=60)


def encode_golden() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation

    options = EncodeOptions(step=STEP, fragment_frames=FRAGMENT_FRAMES, boundaries="motion")
    return encode_animation(golden_animation(), golden_params(), options)


def encode_golden_quads() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation

    options = EncodeOptions(step=STEP, fragment_frames=FRAGMENT_FRAMES)
    return encode_animation(quad_animation(), golden_params(), options)


def encode_golden_shuffled(face_order: str) -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation

    options = EncodeOptions(step=STEP, fragment_frames=FRAGMENT_FRAMES, face_order=face_order)
    return encode_animation(shuffled_animation(), golden_params(), options)


def encode_golden_fans() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation

    options = EncodeOptions(step=STEP, fragment_frames=FRAGMENT_FRAMES)
    return encode_animation(fan_animation(), golden_params(), options)


def golden_permutation() -> np.ndarray:
    """2,000 items in 500 blocks of 4 consecutive ones, the blocks in a seeded order: deltas of +1 three
    times, then a jump (the pattern ``permutation.PERM_DELTA_CONTEXT`` codes in context)."""
    starts = np.random.default_rng(1).permutation(500) * 4
    return (starts[:, None] + np.arange(4)[None, :]).ravel()


def encode_golden_permutation() -> bytes:
    from meshlab_motion.codec.permutation import encode_permutation

    return encode_permutation(golden_permutation())


def creature_faces() -> tuple[np.ndarray, int]:
    """The triangles and vertex count of ``samples/creature/0001.obj`` (as the reader gives them)."""
    from meshlab_motion import exchange

    anim = exchange.load_sequence(HERE.parents[1] / "samples" / "creature" / "0001.obj")
    return anim.cleaning.original_faces, int(anim.cleaning.n_original)


def encode_golden_creature_faces() -> bytes:
    from meshlab_motion.codec.connectivity import encode_faces

    faces, n = creature_faces()
    return encode_faces(faces, n)


def shapes_animation():
    """The wave grid over 24 frames (coded as three fragments on shared shapes)."""
    from meshlab_motion import Animation

    X, faces, names = wave_grid(frames=24)
    return Animation(X, faces, names)


def encode_golden_shapes() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.method import Params

    options = EncodeOptions(step=STEP, fragment_frames=8)
    params = Params(clusters=1, segments=1, max_segment_vertices=60)
    return encode_animation(shapes_animation(), params, options)


def atoms_animation(n: int = 9, frames: int = 24):
    """The wave grid with every vertex on its own smooth seeded path in z (a 7-frame moving average of
    normal noise): a motion of full rank, which the low DCT rows along time hold and no few principal
    shapes do, so its three fragments share the DCT atoms and send no weights."""
    from meshlab_motion import Animation

    X, faces, names = wave_grid(n=n, frames=frames)
    z = np.random.default_rng(3).normal(0, 1, (frames, n * n))
    kernel = np.ones(7) / 7
    z = np.stack([np.convolve(z[:, i], kernel, mode="same") for i in range(n * n)], 1)
    X = X.copy()
    X[:, :, 2] += 0.1 * z / z.std()
    return Animation(X, faces, names)


def encode_golden_atoms() -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.method import Params

    options = EncodeOptions(step=STEP, fragment_frames=8)
    params = Params(clusters=1, segments=1, max_segment_vertices=60)
    return encode_animation(atoms_animation(), params, options)


def hard_frame_animation(n_frames: int = 32, hard: int = HARD_FRAME, scale: float = 0.5):
    """A 16 x 16 unit sheet bulging over ``n_frames`` frames with a faint travelling ripple, frame ``hard``
    shrunk by ``scale`` about its centre: a frame of small spread (its own KG about 4 x the others' at
    one step), the only one over a per-frame bound of 1.2 x the sequence's KG target."""
    from meshlab_motion import Animation

    n = 16
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    x, y = u.ravel()[None], v.ravel()[None]
    t = np.arange(n_frames)[:, None]
    z = 0.3 * np.sin(2 * np.pi * t / 32) * np.sin(np.pi * x) * np.sin(np.pi * y)
    z = z + 0.005 * np.sin(3 * np.pi * x + t / 5) * np.cos(2 * np.pi * y - t / 7)
    X = np.stack([np.broadcast_to(x, z.shape), np.broadcast_to(y, z.shape), z], -1)
    c = X[hard].mean(axis=0)
    X[hard] = c + scale * (X[hard] - c)
    return Animation(X, grid_faces(n), tuple(f"{k + 1:04d}.obj" for k in range(n_frames)))


def encode_golden_corrected(**options) -> bytes:
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.method import Params

    params = Params(clusters=1, segments=1, max_segment_vertices=1000)
    options = EncodeOptions(**{"target_kg": 0.5, "max_frame_kg": "auto", **options})
    return encode_animation(hard_frame_animation(), params, options)


def slab(n: int, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """A ``n x n`` grid of two layers 0.1 apart (a slab), vertices ``(2 n^2, 3)`` and faces."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 0.5, n), indexing="ij")
    top = np.stack([u.ravel() + offset, v.ravel(), np.full(n * n, 0.1)], 1)
    bottom = top - [0, 0, 0.1]
    f = grid_faces(n)
    return np.concatenate([top, bottom]), np.concatenate([f, f[:, ::-1] + n * n]).astype(np.int64)


def rigid_parts(frames: int = 40, n: int = 8):
    """Three separate slabs, slab ``p`` turning about its own centre by ``w_p t`` about axis ``a_p``
    and sliding by ``s_p t``: ``(Animation, part of every vertex (N,), the analytic rotation vectors
    and translations (F, 3, 6))`` -- every frame an exact rigid motion of the first per part."""
    from meshlab_motion import Animation
    from meshlab_motion.codec.compensation import rotation_matrices

    verts, faces, labels = [], [], []
    for p in range(3):
        v, f = slab(n, 1.5 * p)
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        labels.append(np.full(len(v), p))
    V0, faces, labels = np.concatenate(verts), np.concatenate(faces), np.concatenate(labels)
    t = np.linspace(0.0, 1.0, frames)
    axes = np.array([[0, 0, 1.0], [1.0, 0, 0], [0.6, 0.8, 0]])
    speed = np.array([1.2, -0.8, 0.5])
    slide = np.array([[0.0, 0.3, 0], [0.2, 0, 0.1], [0, -0.2, 0.3]])
    X = np.empty((frames, len(V0), 3))
    truth = np.zeros((frames, 3, 6))
    for p in range(3):
        m = labels == p
        c = V0[m].mean(0)
        rv = (speed[p] * t)[:, None] * axes[p]
        R = rotation_matrices(rv)
        X[:, m] = np.einsum("fij,nj->fni", R, V0[m] - c) + c + (t[:, None] * slide[p])[:, None]
        truth[:, p, :3] = rv
        truth[:, p, 3:] = c + t[:, None] * slide[p] - np.einsum("fij,j->fi", R, c)
    names = tuple(f"{i + 1:04d}.obj" for i in range(frames))
    return Animation(X, faces, names), labels, truth


def encode_golden_motion() -> bytes:
    """The three slabs (24 frames, 6 x 6 grids) with motion compensation, three fragments."""
    from meshlab_motion.codec import EncodeOptions, encode_animation
    from meshlab_motion.method import Params

    options = EncodeOptions(step=STEP, fragment_frames=8, shapes=0, motion="on")
    return encode_animation(rigid_parts(24, 6)[0], Params(clusters=1, segments=1), options)


def main() -> None:
    from meshlab_motion.codec import decode_bytes

    written = [  # (encoder, golden file, its decoded frames or None)
        (encode_golden, GOLDEN, EXPECTED),
        (encode_golden_quads, GOLDEN_QUADS, None),
        *((lambda o=order: encode_golden_shuffled(o), path, None) for order, path in GOLDEN_SHUFFLED.items()),
        (encode_golden_fans, GOLDEN_FANS, None),
        (encode_golden_permutation, GOLDEN_PERMUTATION, None),
        (encode_golden_creature_faces, GOLDEN_CREATURE_FACES, None),
        (encode_golden_warped, GOLDEN_WARPED, EXPECTED_WARPED),
        (encode_golden_warped_shapes, GOLDEN_WARPED_SHAPES, EXPECTED_WARPED_SHAPES),
        (encode_golden_cotangent, GOLDEN_COTANGENT, EXPECTED_COTANGENT),
        (encode_golden_shapes, GOLDEN_SHAPES, EXPECTED_SHAPES),
        (encode_golden_atoms, GOLDEN_ATOMS, EXPECTED_ATOMS),
        (encode_golden_corrected, GOLDEN_CORRECTED, EXPECTED_CORRECTED),
        (encode_golden_motion, GOLDEN_MOTION, EXPECTED_MOTION),
    ]
    for encode, golden, expected in written:
        data = encode()
        golden.write_bytes(data)
        if expected is not None:
            np.save(expected, decode_bytes(data).animation.frames)
        print(f"wrote {golden.name} ({len(data)} bytes){f' and {expected.name}' if expected else ''}")


if __name__ == "__main__":
    main()
