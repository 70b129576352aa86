"""Loading speed of frame sets: our numpy OBJ reader against pymeshlab's ``load_new_mesh``.

    .venv/bin/python benchmarks/load_speed.py                      # horse-gallop, cow, bundled sample
    .venv/bin/python benchmarks/load_speed.py ../shared/data/cow --repeat 5

For each sequence it times (best of ``--repeat`` runs, wall clock, after one warm-up read):

* ``load_sequence``            the library call: numpy OBJ parsing, connectivity checks, cleaning;
* ``load_sequence clean=False`` the same without cleaning;
* ``pymeshlab 1 MeshSet``      ``load_new_mesh`` of every file into one MeshSet (cleared per frame),
  plus copying the vertex and face matrices out: the fastest pymeshlab path we found;
* ``pymeshlab 2 processes``    the same split over a pool of 2 worker processes.

Prints a Markdown table (ms per frame and total seconds). Targets: horse-gallop (48 x 8431) < 5 s,
cow (204 x 2904) < 15 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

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
    args = ap.parse_args(argv)
    seqs = args.sequences or [p for p in DEFAULT if p.is_dir()]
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
        for name, fn in methods:
            t = best_of(fn, args.repeat)
            print(f"| {seq.name} | {size} | {name} | {t:.2f} | {1000 * t / anim.n_frames:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
