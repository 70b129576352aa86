"""Loading speed of frame sets: our numpy OBJ reader against pymeshlab's ``load_new_mesh``.

    .venv/bin/python benchmarks/load_speed.py                      # horse-gallop, cow, bundled sample
    .venv/bin/python benchmarks/load_speed.py ../shared/data/cow --repeat 5
    .venv/bin/python benchmarks/load_speed.py --quads              # + generated quad sequences, writing

For each sequence it times (best of ``--repeat`` runs, wall clock, after one warm-up read):

* ``load_sequence``            the library call: numpy OBJ parsing, connectivity checks, cleaning;
* ``load_sequence clean=False`` the same without cleaning;
* ``pymeshlab 1 MeshSet``      ``load_new_mesh`` of every file into one MeshSet (cleared per frame),
  plus copying the vertex and face matrices out: the fastest pymeshlab path we found;
* ``pymeshlab 2 processes``    the same split over a pool of 2 worker processes.

Prints a Markdown table (ms per frame and total seconds). Targets: horse-gallop (48 x 8431) < 5 s,
cow (204 x 2904) < 15 s.

``--quads`` adds two generated polygon sequences of horse-gallop's size (48 frames, a 92 x 92 grid:
8464 vertices, 8281 quads = 16562 triangles; horse has 16843): ``quads plain`` (``v`` and ``f`` lines
only) and ``quads blender-like`` (as Blender's exporter writes an animated mesh: ``mtllib`` and one
``.mtl`` per frame, ``o``, ``vt`` with seams, per-frame ``vn``, ``s``, two ``usemtl`` runs, ``f a/b/c``),
and times writing (``exchange.write_sequence``) horse-gallop and both quad sequences back as OBJ.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_motion import exchange  # noqa: E402

DEFAULT = [ROOT / ".." / "shared" / "data" / "horse-gallop", ROOT / ".." / "shared" / "data" / "cow",
           ROOT / "samples" / "creature"]


def _pymeshlab_read(paths: list[str]) -> int:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    n = 0
    for p in paths:
        ms.load_new_mesh(p)
        m = ms.current_mesh()
        n += m.vertex_matrix().shape[0] + m.face_matrix().shape[0]
        ms.clear()
    return n


def _pymeshlab_pool(paths: list[str], workers: int = 2) -> int:
    chunks = [paths[i::workers] for i in range(workers)]
    with ProcessPoolExecutor(workers) as pool:
        return sum(pool.map(_pymeshlab_read, chunks))


def write_quad_sequence(folder: Path, *, blender_like: bool, n_frames: int = 48, n: int = 92) -> None:
    """A waving n x n grid of quads as OBJ frames (see the module docstring)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    idx = (i * n + j).ravel()
    q = np.stack([i[:-1, :-1] * n + j[:-1, :-1], i[1:, :-1] * n + j[1:, :-1], i[1:, 1:] * n + j[1:, 1:],
                  i[:-1, 1:] * n + j[:-1, 1:]], axis=-1).reshape(-1, 4)
    base = np.stack([i.ravel(), j.ravel(), 0 * idx], 1) / n
    # texture coordinates: one per vertex, and a seam down the middle column (its vertices twice: the
    # quads right of it use the second copy)
    mid = n // 2
    on_seam = (q // n == mid) & ((q // n).max(axis=1, keepdims=True) > mid)
    uv_index = np.where(on_seam, n * n + q % n, q)
    uv_full = np.concatenate([base[:, :2], base[mid * n : (mid + 1) * n, :2] + [0.01, 0.0]])
    half = len(q) // 2
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n_frames):
        t = k / n_frames
        p = base.copy()
        p[:, 2] = 0.05 * np.sin(6 * p[:, 0] + 2 * np.pi * t) * np.cos(4 * p[:, 1])
        parts = []
        if blender_like:
            parts.append(f"# Blender 5.0.1\n# www.blender.org\nmtllib grid{k + 1:04d}.mtl\no Grid\n")
        parts.append(("v %.6f %.6f %.6f\n" * len(p)) % tuple(p.ravel().tolist()))
        if blender_like:
            nrm = np.stack([-0.3 * np.cos(6 * p[:, 0]), 0.2 * np.sin(4 * p[:, 1]), np.ones(len(p))], 1)
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            parts.append(("vt %.6f %.6f\n" * len(uv_full)) % tuple(uv_full.ravel().tolist()))
            parts.append(("vn %.4f %.4f %.4f\n" * len(nrm)) % tuple(nrm.ravel().tolist()))
            corners = np.stack([q + 1, uv_index + 1, q + 1], axis=-1).reshape(len(q), -1)
            fmt = "f " + " ".join(["%d/%d/%d"] * 4) + "\n"
            parts.append("s 1\nusemtl Skin\n")
            parts.append((fmt * half) % tuple(corners[:half].ravel().tolist()))
            parts.append("usemtl Cloth\n")
            parts.append((fmt * (len(q) - half)) % tuple(corners[half:].ravel().tolist()))
            mtl = "newmtl Skin\nKd 0.8 0.6 0.5\nnewmtl Cloth\nKd 0.1 0.2 0.7\n"
            (folder / f"grid{k + 1:04d}.mtl").write_text(mtl)
        else:
            parts.append(("f %d %d %d %d\n" * len(q)) % tuple((q + 1).ravel().tolist()))
        (folder / f"grid{k + 1:04d}.obj").write_text("".join(parts))


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequences", nargs="*", type=Path, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-pymeshlab", action="store_true", help="time only our loader")
    ap.add_argument("--quads", action="store_true", help="also generated quad sequences, and writing")
    args = ap.parse_args(argv)
    seqs = args.sequences or [p for p in DEFAULT if p.is_dir()]
    tmp = Path(tempfile.mkdtemp(prefix="load-speed-")) if args.quads else None
    outs: list[Path] = []
    if tmp is not None:
        write_quad_sequence(tmp / "quads plain", blender_like=False)
        write_quad_sequence(tmp / "quads blender-like", blender_like=True)
        seqs = seqs + [tmp / "quads plain", tmp / "quads blender-like"]
    if not seqs:
        print("no sequences found (../shared/data absent?)", file=sys.stderr)
        return 1
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, {platform.machine()}, "
          f"best of {args.repeat}\n")
    print("| sequence | frames x vertices | method | total s | ms/frame |")
    print("|---|---|---|---:|---:|")
    for seq in seqs:
        seq = seq.resolve()
        paths = [str(p) for p in exchange.resolve_frame_paths(seq)]
        anim = exchange.load_sequence(seq, clean=False)  # warm-up (file cache), and the sizes
        size = f"{anim.n_frames} x {anim.n_vertices}"
        methods = [
            ("load_sequence", lambda seq=seq: exchange.load_sequence(seq)),
            ("load_sequence clean=False", lambda seq=seq: exchange.load_sequence(seq, clean=False)),
        ]
        if not args.no_pymeshlab:
            methods += [
                ("pymeshlab 1 MeshSet", lambda paths=paths: _pymeshlab_read(paths)),
                ("pymeshlab 2 processes", lambda paths=paths: _pymeshlab_pool(paths)),
            ]
        if args.quads and (seq.name.startswith("quads") or seq.name == "horse-gallop"):
            loaded = exchange.load_sequence(seq)
            out = Path(tempfile.mkdtemp(prefix="write-speed-"))
            outs.append(out)

            def write(loaded=loaded, out=out):
                exchange.write_sequence(out, loaded, overwrite=True)

            methods.append(("exchange.write_sequence (OBJ)", write))
        for name, fn in methods:
            t = best_of(fn, args.repeat)
            print(f"| {seq.name} | {size} | {name} | {t:.2f} | {1000 * t / anim.n_frames:.1f} |", flush=True)
    for folder in [tmp, *outs]:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
