"""Seconds per stage of ``meshlab-motion compress`` and of the dense eigendecomposition.

* For each sequence: runs the ``compress`` command in-process ``--repeat`` times (default 3) with
  ``--reconstruct`` into a temporary folder and reports the median seconds of every stage (load,
  motion, temporal, spatial, bases, transform, metrics, write, total) from the JSON report, plus the
  wall time of a fresh ``meshlab-motion`` process (imports included).
* ``eigh``: single-thread seconds of the deterministic basis (``gft.laplacian_basis``) of a connected
  sub-mesh of horse-gallop with n = 250, 500, 1000, 2000 vertices — the cost that bounds segment sizes.

Run from the project root (real data in ../shared/data)::

    .venv/bin/python benchmarks/stage_times.py
    .venv/bin/python benchmarks/stage_times.py --sequences horse-gallop -S 3 -K 8 --factor 90

Prints markdown tables, writes ``benchmarks/results/stage_times.json``. Timings depend on the machine
and its load; the numbers in docs/method.md were taken on the 2-core project machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_motion import exchange, gft, spatial  # noqa: E402
from meshlab_motion.cli import main as cli_main  # noqa: E402

DATA = ROOT / ".." / "shared" / "data"
RESULTS = ROOT / "benchmarks" / "results"
STAGES = ["load", "motion", "temporal", "spatial", "bases", "transform", "metrics", "write", "total"]


def compress_times(path: Path, S: int, K: int, factor: float, repeat: int) -> dict:
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            rep = Path(tmp) / "r.json"
            argv = ["compress", str(path), "-S", str(S), "-K", str(K), "--factor", str(factor)]
            argv += ["--reconstruct", str(Path(tmp) / "out"), "--overwrite", "--report", str(rep), "-q"]
            if cli_main(argv) != 0:
                raise SystemExit(f"compress failed on {path}")
            runs.append(json.loads(rep.read_text()))
        exe = Path(sys.executable).with_name("meshlab-motion")
        cmd = [
            str(exe) if exe.exists() else sys.executable,
            *([] if exe.exists() else ["-m", "meshlab_motion"]),
        ]
        cmd += ["compress", str(path), "-S", str(S), "-K", str(K), "--factor", str(factor)]
        cmd += ["--reconstruct", str(Path(tmp) / "out"), "--overwrite", "--report", str(Path(tmp) / "p.json")]
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        wall = time.perf_counter() - t
    med = {s: float(np.median([r["seconds"].get(s, 0.0) for r in runs])) for s in STAGES}
    return {
        "S": S,
        "K": K,
        "factor": factor,
        "frames": runs[0]["frames"],
        "vertices": runs[0]["vertices"],
        "segments": sum(len(c) for c in runs[0]["segments"]),
        "kg_error": runs[0]["kg_error"],
        "median_seconds": med,
        "process_wall_seconds": round(wall, 3),
    }


def eigh_times(repeat: int) -> list[dict]:
    anim = exchange.load_sequence(DATA / "horse-gallop", frames=1)
    out = []
    for n in (250, 500, 1000, 2000):
        # a connected piece of about n vertices: split the whole mesh with cap n, take the largest part
        whole = np.zeros(anim.n_vertices, dtype=np.int64)
        lab = spatial.connected_segments(whole, anim.faces, max_vertices=n)
        verts = np.flatnonzero(lab == int(np.argmax(np.bincount(lab))))
        E = gft.mesh_edges(anim.faces)
        E = E[np.isin(E, verts).all(axis=1)]
        L = gft.laplacian(verts.size, np.searchsorted(verts, E))
        ts = []
        for _ in range(repeat):
            t = time.perf_counter()
            gft.laplacian_basis(L)
            ts.append(time.perf_counter() - t)
        out.append({"n": int(verts.size), "seconds": float(np.median(ts))})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["horse-gallop", "cow"])
    ap.add_argument("-S", type=int, default=3)
    ap.add_argument("-K", type=int, default=8)
    ap.add_argument("--factor", type=float, default=90.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-eigh", action="store_true", help="skip the eigh size table")
    args = ap.parse_args(argv)
    res = {"cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()), "sequences": {}}
    for name in args.sequences:
        path = DATA / name
        if not path.is_dir():
            sys.exit(f"real data {name!r} not found at {path} (run from the project root)")
        res["sequences"][name] = compress_times(path, args.S, args.K, args.factor, args.repeat)
    print(f"\n### compress, S={args.S}, K={args.K}, factor {args.factor:g}: median seconds per stage\n")
    print("| sequence | " + " | ".join(STAGES) + " | process wall |")
    print("|---|" + "---|" * (len(STAGES) + 1))
    for name, r in res["sequences"].items():
        m = r["median_seconds"]
        print(
            f"| {name} ({r['frames']}x{r['vertices']}, {r['segments']} segments) | "
            + " | ".join(f"{m[s]:.2f}" for s in STAGES)
            + f" | {r['process_wall_seconds']:.2f} |"
        )
    if not args.no_eigh:
        res["eigh"] = eigh_times(args.repeat)
        print("\n### deterministic basis of one segment (single thread)\n")
        print("| n vertices | seconds |")
        print("|---|---|")
        for r in res["eigh"]:
            print(f"| {r['n']} | {r['seconds']:.3f} |")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "stage_times.json").write_text(json.dumps(res, indent=1))
    print(f"\nwrote benchmarks/results/stage_times.json (load average {res['load_average'][0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
