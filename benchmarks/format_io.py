"""Write and read speed, file size and exactness of every one-file animation format on a real sequence.

    .venv/bin/python benchmarks/format_io.py                       # horse-gallop (48 x 8431)
    .venv/bin/python benchmarks/format_io.py ../shared/data/cow --repeat 3

For each format (OBJ folder as the reference, USD crate and text, glTF binary, PC2, MDD, Alembic) it
writes the sequence with ``exchange.write.write_sequence``, reads it back with ``load_sequence``
(point caches with ``topology=`` the first OBJ frame), and prints a Markdown table: bytes, best-of-
``--repeat`` write and read seconds (wall clock, noisy on a shared machine: compare within one run), and
the largest coordinate difference after the round trip relative to the bounding-box diagonal (float32
formats give about 1e-8).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from meshlab_motion import exchange  # noqa: E402
from meshlab_motion.exchange.write import write_sequence  # noqa: E402

FORMATS = ["objs", "a.usdc", "a.usda", "a.glb", "a.pc2", "a.mdd", "a.abc"]


def size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() else path.stat().st_size


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("source", nargs="?", default=str(ROOT / ".." / "shared" / "data" / "horse-gallop"))
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    anim = exchange.load_sequence(args.source)
    first = exchange.resolve_frame_paths(args.source)[0]
    diag = anim.bbox_diagonal()
    name = Path(args.source).name
    print(f"{name}: {anim.n_frames} frames x {anim.n_vertices} vertices, {anim.n_faces} faces\n")
    print("| output | bytes | write s | read s | max error / diagonal |")
    print("|---|---:|---:|---:|---:|")
    for fmt in FORMATS:
        opts = {"topology": first} if fmt.endswith((".pc2", ".mdd")) else {}
        w = r = float("inf")
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / fmt
            try:
                for _ in range(args.repeat):
                    if out.exists():
                        shutil.rmtree(out) if out.is_dir() else out.unlink()
                    t = time.perf_counter()
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        write_sequence(out, anim)
                    w = min(w, time.perf_counter() - t)
                    t = time.perf_counter()
                    back = exchange.load_sequence(out, **opts)
                    r = min(r, time.perf_counter() - t)
            except exchange.load.SequenceError as exc:  # an optional extra missing
                print(f"| {fmt} | - | - | - | {exc} |")
                continue
            err = float(np.abs(back.frames - anim.frames).max()) / diag
            print(f"| {fmt} | {size(out)} | {w:.3f} | {r:.3f} | {err:.2e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
