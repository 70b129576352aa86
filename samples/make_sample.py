"""Generate ``samples/creature``: a procedurally animated four-legged creature, one OBJ per frame.

The creature is ONE closed, connected triangle mesh: a geodesic sphere (icosahedron, every edge split
into ``--freq`` parts: ``10 * freq**2 + 2`` vertices) shaped into an ellipsoid body with four legs, a
neck with a head and a tail pulled out of it. Every frame uses the same triangles; only the vertex
positions move:

* articulated motion: legs swing in a trot (diagonal pairs in phase), the neck nods, the tail wags,
  each a rotation about its joint blended by smooth skinning weights;
* non-rigid motion: the body breathes (its cross-section swells and shrinks), the spine bends up and
  down and the tail curls (its bend angle grows towards the tip); the whole body bobs.

Deterministic: the only randomness (a small fixed "fur" roughness of the rest shape) comes from
``numpy.random.default_rng(seed)``. Coordinates are written with 6 significant digits.

    python samples/make_sample.py                # writes samples/creature/0001.obj ... 0050.obj
    python samples/make_sample.py --preview samples/creature-preview.png
    python samples/make_sample.py --out /tmp/c --frames 80 --freq 20
    python samples/make_sample.py --out /tmp/walk --frames 400 --travel 12   # walks across its scene
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


# --------------------------------------------------------------------------------------------------
# Rest mesh
# --------------------------------------------------------------------------------------------------
def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """The unit icosahedron: ``(12, 3)`` vertices, ``(20, 3)`` outward-oriented faces."""
    t = (1 + 5**0.5) / 2
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
         [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def geodesic_sphere(freq: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit geodesic sphere: every icosahedron edge split into ``freq`` parts (vectorized).

    Returns ``(10 freq^2 + 2, 3)`` float64 vertices (no duplicates) and ``(20 freq^2, 3)`` int64
    faces, oriented outwards.
    """
    v, f = icosahedron()
    n = int(freq)
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    ok = ii + jj <= n
    ii, jj = ii[ok], jj[ok]  # barycentric grid of one face, P points
    local = -np.ones((n + 1, n + 1), dtype=np.int64)
    local[ii, jj] = np.arange(ii.size)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]  # (20, 3)
    wb, wc = (ii / n)[None, :, None], (jj / n)[None, :, None]
    pts = a[:, None] + (b - a)[:, None] * wb + (c - a)[:, None] * wc
    pts = pts.reshape(-1, 3)
    # grid triangles of one face: "up" (i,j),(i+1,j),(i,j+1) and "down" (i+1,j),(i+1,j+1),(i,j+1)
    ui, uj = np.nonzero(np.add.outer(np.arange(n + 1), np.arange(n + 1)) < n)
    up = np.stack([local[ui, uj], local[ui + 1, uj], local[ui, uj + 1]], axis=1)
    di, dj = np.nonzero(np.add.outer(np.arange(n + 1), np.arange(n + 1)) < n - 1)
    down = np.stack([local[di + 1, dj], local[di + 1, dj + 1], local[di, dj + 1]], axis=1)
    tri = np.concatenate([up, down])
    faces = (tri[None] + (np.arange(20) * ii.size)[:, None, None]).reshape(-1, 3)
    # weld the points shared by neighbouring icosahedron faces
    key = np.round(pts * 1e9).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    verts = pts[first]
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    return verts, inv.ravel()[faces]


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def unit(x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


# Limbs: direction of the cap on the unit sphere, cosine of the cap radius, world direction of the
# limb, length, radius at the base, swing axis, amplitude (rad), phase (cycles), curl (non-rigid bend).
LIMBS = {
    "leg_fl": (unit([0.62, -0.66, 0.44]), 0.94, unit([0.12, -1.0, 0.12]), 1.1, 0.15, "z", 0.45, 0.0, 0.0),
    "leg_fr": (unit([0.62, -0.66, -0.44]), 0.94, unit([0.12, -1.0, -0.12]), 1.1, 0.15, "z", 0.45, 0.5, 0.0),
    "leg_bl": (unit([-0.62, -0.66, 0.44]), 0.94, unit([-0.12, -1.0, 0.12]), 1.1, 0.16, "z", 0.45, 0.5, 0.0),
    "leg_br": (unit([-0.62, -0.66, -0.44]), 0.94, unit([-0.12, -1.0, -0.12]), 1.1, 0.16, "z", 0.45, 0.0, 0.0),
    "neck": (unit([0.80, 0.60, 0.0]), 0.88, unit([0.75, 0.66, 0.0]), 0.95, 0.27, "z", 0.22, 0.25, 0.0),
    "tail": (unit([-0.97, 0.24, 0.0]), 0.965, unit([-0.9, 0.43, 0.0]), 1.10, 0.10, "y", 0.30, 0.0, 0.3),
}
BODY_SCALE = np.array([1.35, 0.62, 0.58])


def rest_shape(sphere: np.ndarray, seed: int) -> tuple[np.ndarray, dict]:
    """Shape the unit sphere into the creature; return rest vertices and per-limb (s, joint, axis)."""
    body = sphere * BODY_SCALE
    rest = body.copy()
    limb_data = {}
    for name, (d, c, D, length, r0, *_rest) in LIMBS.items():
        s = np.clip((sphere @ d - c) / (1 - c), 0.0, 1.0)  # 0 at the cap border, 1 at its centre
        base = d * BODY_SCALE * 0.92  # joint, slightly inside the body surface
        # a frame perpendicular to the limb: carry each vertex's angular position around d over
        perp = sphere - np.outer(sphere @ d, d)
        perp -= np.outer(perp @ D, D)
        norm = np.linalg.norm(perp, axis=1, keepdims=True)
        perp = np.divide(perp, norm, out=np.zeros_like(perp), where=norm > 1e-12)
        along = length * s
        # tube that tapers and closes with a round tip (radius -> 0 as s -> 1)
        tip = 0.85
        taper = 1.0 - 0.35 * s
        cap = np.sqrt(np.clip(1 - ((s - tip) / (1 - tip)) ** 2, 0.0, 1.0))
        radius = r0 * taper * np.where(s > tip, cap, 1.0)
        limb = base + np.outer(along, D) + perp * radius[:, None]
        blend = smoothstep(0.0, 0.25, s)[:, None]
        inside = s > 0
        rest[inside] = (1 - blend[inside]) * rest[inside] + blend[inside] * limb[inside]
        limb_data[name] = (s, base, D)
    # head: swell the end of the neck into a head
    s_neck, base_neck, d_neck = limb_data["neck"]
    head = smoothstep(0.55, 0.85, s_neck) * (1 - smoothstep(0.92, 1.0, s_neck) * 0.5)
    centre = base_neck + d_neck * LIMBS["neck"][3] * s_neck[:, None]
    rest += (rest - centre) * (0.9 * head)[:, None]
    # a fixed small roughness so the shape is not perfectly symmetric
    rng = np.random.default_rng(seed)
    normal = unit(rest - rest.mean(axis=0))
    rest += normal * rng.normal(scale=0.002, size=(rest.shape[0], 1))
    return rest, limb_data


def rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about a coordinate axis."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    if axis == "x":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def animate(rest: np.ndarray, limb_data: dict, n_frames: int, cycles: float = 2.0, frames=None) -> np.ndarray:
    """Frames ``(F, N, 3)``: skinned limb swings plus non-rigid breathing, spine bend, tail curl.

    ``frames``: only these frame indices of the ``n_frames`` clip (``(f, N, 3)``; a long clip is made a
    chunk at a time)."""
    idx = np.arange(n_frames) if frames is None else np.asarray(frames)
    t = idx / n_frames  # [0, 1)
    phase = 2 * np.pi * cycles * t
    out = np.repeat(rest[None], idx.size, axis=0)
    body_w = np.ones(rest.shape[0])
    for name, (s, base, _D) in limb_data.items():
        axis, amp, ph, curl = LIMBS[name][5:]
        w = smoothstep(0.05, 0.5, s) if name != "tail" else smoothstep(0.0, 0.7, s)  # bone weight
        body_w -= w
        ang = amp * np.sin(phase + 2 * np.pi * ph)  # (F,)
        if curl:  # non-rigid: the bend grows towards the tip (angle per vertex and frame)
            ang_v = ang[:, None] * (1 + curl * s[None])
        else:
            ang_v = np.repeat(ang[:, None], rest.shape[0], axis=1)
        R = rotation(axis, ang_v)  # (F, N, 3, 3)
        local = rest - base
        moved = np.einsum("fnij,nj->fni", R, local) + base
        out += w[None, :, None] * (moved - rest[None])
    body_w = np.clip(body_w, 0, 1)
    # breathing: the body's cross-section swells (y, z), strongest mid-body
    breath = 0.06 * np.sin(2 * np.pi * 3 * t)[:, None]  # 3 breaths over the clip
    mid = np.exp(-((rest[:, 0] / 1.0) ** 2))[None]
    out[:, :, 1] += body_w[None] * mid * breath * rest[None, :, 1]
    out[:, :, 2] += body_w[None] * mid * breath * rest[None, :, 2]
    # spine bend: arch the back up and down (a quadratic in x), and a small twist
    bend = 0.12 * np.sin(phase * 0.5)[:, None]
    out[:, :, 1] += bend * (0.6 - 0.35 * out[:, :, 0] ** 2)
    twist = 0.10 * np.sin(phase)[:, None] * out[:, :, 0]
    y, z = out[:, :, 1].copy(), out[:, :, 2].copy()
    out[:, :, 1] = np.cos(twist) * y - np.sin(twist) * z
    out[:, :, 2] = np.sin(twist) * y + np.cos(twist) * z
    # bobbing with the trot (twice per gait cycle)
    out[:, :, 1] += 0.04 * np.sin(2 * phase)[:, None]
    return out


#: Frames per gait cycle when ``--cycles`` is not given (the bundled 50-frame sample trots twice).
FRAMES_PER_CYCLE = 25
#: Frames computed at a time when a clip is written (memory: about 30 x N x 24 bytes per frame).
CHUNK = 32


def make_creature(n_frames: int = 50, freq: int = 17, seed: int = 7, travel: float = 0.0, cycles=None):
    """The sample: ``frames (F, N, 3) float64`` and ``faces (M, 3) int64``.

    ``travel``: the creature walks this many of its own lengths along +x over the clip (0: on the spot).
    ``cycles``: gait cycles over the clip (default ``n_frames / FRAMES_PER_CYCLE``).
    """
    faces, chunk = creature_frames(n_frames, freq, seed, travel, cycles)
    return chunk(0, n_frames), faces


def creature_frames(n_frames: int, freq: int = 17, seed: int = 7, travel: float = 0.0, cycles=None):
    """``(faces, chunk)``: ``chunk(a, b)`` computes frames ``a..b-1`` of the clip on demand."""
    sphere, faces = geodesic_sphere(freq)
    rest, limbs = rest_shape(sphere, seed)
    cycles = n_frames / FRAMES_PER_CYCLE if cycles is None else float(cycles)
    length = float(np.ptp(rest[:, 0]))

    def chunk(a: int, b: int) -> np.ndarray:
        idx = np.arange(a, b)
        X = animate(rest, limbs, n_frames, cycles, frames=idx)
        if travel:
            X[:, :, 0] += (travel * length * idx / max(n_frames - 1, 1))[:, None]
        return X

    return faces, chunk


def write_frames(out: Path, frames, faces: np.ndarray, digits: int = 6, n_frames=None) -> None:
    """One OBJ per frame, ``0001.obj ...``, written to a temporary folder and then moved into place.

    ``frames``: an ``(F, N, 3)`` array, or ``chunk(a, b)`` with ``n_frames`` (written ``CHUNK`` frames
    at a time, so a long clip never sits in memory)."""
    sys.path.insert(0, str(HERE.parent))
    from meshlab_motion.exchange import write_obj_sequence

    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    if not callable(frames):
        arr, n_frames = frames, frames.shape[0]
        frames = lambda a, b: arr[a:b]  # noqa: E731
    width = max(4, len(str(n_frames)))
    for a in range(0, n_frames, CHUNK):
        b = min(a + CHUNK, n_frames)
        names = [f"{k + 1:0{width}d}.obj" for k in range(a, b)]
        write_obj_sequence(tmp, frames(a, b), faces, names, precision=digits, overwrite=True)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)


def save_preview(path: Path, frames: np.ndarray, faces: np.ndarray, picks=(0, 6, 12, 18)) -> None:
    """A strip of flat-shaded side views of some frames (matplotlib, headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(4 * len(picks), 3.4))
    light = unit([0.3, -0.5, 0.8])
    for i, k in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), i + 1, projection="3d")
        tri = frames[k][:, [0, 2, 1]][faces]  # y up
        n = unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) + 1e-15)
        shade = 0.25 + 0.75 * np.clip(n @ light, 0, 1)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=plt.cm.copper(shade), edgecolor="none"))
        ax.set_xlim(-2, 2)
        ax.set_ylim(-2, 2)
        ax.set_zlim(-1.6, 1.6)
        ax.view_init(12, -65)
        ax.set_axis_off()
        ax.set_title(f"frame {k + 1}")
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "creature")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--freq", type=int, default=17, help="edge subdivisions: 10*freq^2+2 vertices")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--travel", type=float, default=0.0, metavar="L",
                    help="walk L creature lengths along +x over the clip (default 0: on the spot)")
    ap.add_argument("--cycles", type=float, default=None, metavar="C",
                    help=f"gait cycles over the clip (default: one per {FRAMES_PER_CYCLE} frames)")
    ap.add_argument("--preview", type=Path, default=None, metavar="PNG", help="also save a picture strip")
    args = ap.parse_args(argv)
    faces, chunk = creature_frames(args.frames, args.freq, args.seed, args.travel, args.cycles)
    write_frames(args.out, chunk, faces, n_frames=args.frames)  # a chunk at a time: any length fits
    if args.preview:
        save_preview(args.preview, chunk(0, min(args.frames, 19)), faces)
    size = sum(p.stat().st_size for p in args.out.iterdir())
    n = chunk(0, 1).shape[1]
    print(f"wrote {args.frames} frames x {n} vertices x {faces.shape[0]} faces "
          f"to {args.out} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
