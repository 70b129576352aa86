"""Peak memory of `compress X.usdc/.abc -o F.mmc` and `decompress F.mmc -o X.usdc/.abc` as frames double
(issue 19 items 1 and 3 for the one-file formats).

Results of the runs in docs/scale.md: ``benchmarks/results/onefile_memory.jsonl`` (one JSON row per command).

Make the inputs (the generated 50,412-vertex creature of ``benchmarks/memory.py``, ``Generated(71)``,
written whole by ``exchange.write_sequence``), then time the commands, each one fresh process measured
with ``os.wait4`` (its own peak RSS and CPU seconds):

    .venv/bin/python benchmarks/onefile_memory.py make DIR --frames 200 400
    .venv/bin/python benchmarks/onefile_memory.py run DIR --frames 200 400 [--tree /work/main]

``run`` compresses ``DIR/gN.usdc`` and ``DIR/gN.abc`` to ``DIR/out-TAG/gN.{usdc,abc}.mmc``, then
decompresses ``gN.usdc.mmc`` to ``gN.usdc`` and ``gN.abc.mmc`` to ``gN.abc`` in the same folder, with the
package of ``--tree`` (default: this tree) on ``PYTHONPATH``; ``cmp`` the ``.mmc`` of two trees to check
that the bytes did not change. Wall clock on the shared 2-core machine is noisy; CPU and RSS are the
measure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make(args) -> None:
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from memory import Generated

    from meshlab_motion.exchange import write_sequence
    from meshlab_motion.sequence import Animation

    gen = Generated(71)
    args.dir.mkdir(parents=True, exist_ok=True)
    for F in args.frames:
        X = gen(0, F)
        anim = Animation(X, gen.faces, tuple(f"g{F}.{k + 1:04d}.obj" for k in range(F)))
        for suffix in args.suffixes:
            out = args.dir / f"g{F}{suffix}"
            if not out.exists():
                write_sequence(out, anim)
                print(out, out.stat().st_size, flush=True)


def measure(cmd: list[str], tree: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, 1)
        os.chdir(tree)
        os.execvpe(cmd[0], cmd, env)
    _, status, ru = os.wait4(pid, 0)
    return {"cmd": " ".join(cmd[2:]), "status": os.waitstatus_to_exitcode(status),
            "wall_s": round(time.perf_counter() - t, 1), "cpu_s": round(ru.ru_utime + ru.ru_stime, 1),
            "peak_rss_mb": round(ru.ru_maxrss / 1024.0, 1)}


def run(args) -> None:
    tree = args.tree.resolve()
    out = args.dir / f"out-{args.tag}"
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    rows = []
    for F in args.frames:
        for suffix in args.suffixes:
            src = args.dir / f"g{F}{suffix}"
            mmc = out / f"g{F}{suffix}.mmc"
            steps = []
            if "compress" in args.steps:
                steps.append([py, "-m", "meshlab_motion", "compress", str(src), "-o", str(mmc),
                              "--target-kg", "0.2", "-q", "--overwrite", *args.extra])
            if "decompress" in args.steps:
                steps.append([py, "-m", "meshlab_motion", "decompress", str(mmc), "-o",
                              str(out / f"g{F}{suffix}"), "-q", "--overwrite"])
            for cmd in steps:
                row = {"frames": F, "format": suffix, "tree": str(tree), **measure(cmd, tree)}
                print(json.dumps(row), flush=True)
                rows.append(row)
    with open(out / "runs.jsonl", "a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=["make", "run"])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--frames", type=int, nargs="+", default=[200, 400])
    ap.add_argument("--suffixes", nargs="+", default=[".usdc", ".abc"])
    ap.add_argument("--steps", nargs="+", default=["compress", "decompress"])
    ap.add_argument("--tree", type=Path, default=ROOT)
    ap.add_argument("--tag", default="this")
    ap.add_argument("--extra", nargs="*", default=[])
    args = ap.parse_args(argv)
    make(args) if args.what == "make" else run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
