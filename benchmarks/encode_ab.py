"""Library encode time of this tree against another revision's package, alternating, in one run.

Issue 17 limits encode time to 1.25x an earlier codec's. Machines here are noisy (the same command's
CPU time moves 20-30 % between runs, and this VM's speed itself drifts), so the two packages run one
after the other, ``--rounds`` times, each encode in a fresh process (imports and the mesh's bases
included; the disk basis store off), and the medians of the same run are compared:

    .venv/bin/python benchmarks/encode_ab.py                 # against 6e2d9ab (format version 3)
    .venv/bin/python benchmarks/encode_ab.py --rev 13a3482 --sequences cow --rounds 5

Each encode is ``encode_animation(anim, Params(**RECOMMENDED_PARAMS), EncodeOptions(quality=11))``
(``--target-kg E`` instead of the quality if given); CPU seconds are ``time.process_time`` around
that call alone (the OBJ reading is not counted). The revision's package comes from a clean
``git archive`` into a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"
SEQUENCES = {"horse": "horse-gallop", "cow": "cow"}

ONE = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from meshlab_motion.exchange import load_sequence
from meshlab_motion.codec import RECOMMENDED_PARAMS, EncodeOptions, encode_animation
from meshlab_motion.method import Params
anim = load_sequence(Path(sys.argv[2]))
kg = float(sys.argv[3])
options = EncodeOptions(target_kg=kg) if kg > 0 else EncodeOptions(quality=11.0)
t = time.process_time()
data = encode_animation(anim, Params(**RECOMMENDED_PARAMS), options)
print(time.process_time() - t, len(data))
"""


def encode_once(tree: Path, path: Path, kg: float) -> tuple[float, int]:
    env = {**os.environ, "MESHLAB_MOTION_CACHE": "off"}
    out = subprocess.run([sys.executable, "-c", ONE, str(tree), str(path), str(kg)], env=env,
                         capture_output=True, text=True, check=True, cwd=tree).stdout.split()
    return float(out[0]), int(out[1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="6e2d9ab", help="revision to compare with (default: format version 3)")
    ap.add_argument("--sequences", nargs="*", default=list(SEQUENCES), choices=list(SEQUENCES))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--target-kg", type=float, default=0.0, help="instead of quality 11")
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="mm-ab-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.rev, "meshlab_motion"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
    times: dict = {}
    for name in args.sequences:
        path = args.data / SEQUENCES[name]
        if not path.exists():
            print(f"{name}: {path} not present, skipped")
            continue
        for _ in range(args.rounds):
            for side, tree in ((args.rev, tmp), ("this tree", ROOT)):
                cpu, size = encode_once(tree, path, args.target_kg)
                times.setdefault((name, side), []).append((cpu, size))
    setting = f"target_kg={args.target_kg:g}" if args.target_kg else "quality 11"
    print(f"library encode CPU s, {setting}, disk basis store off, medians of {args.rounds} alternating "
          f"rounds; load average {os.getloadavg()[0]:.1f}")
    print(f"| sequence | {args.rev} | this tree | ratio | bytes {args.rev} -> this tree |")
    print("|---|---:|---:|---:|---|")
    for name in args.sequences:
        if (name, "this tree") not in times:
            continue
        old, new = (statistics.median(c for c, _ in times[name, s]) for s in (args.rev, "this tree"))
        sizes = f"{times[name, args.rev][0][1]:,} -> {times[name, 'this tree'][0][1]:,}"
        print(f"| {name} | {old:.2f} | {new:.2f} | {new / old:.2f} | {sizes} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
