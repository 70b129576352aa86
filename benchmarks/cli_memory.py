"""Peak memory and time of the whole `compress` command as the frames double (issue 10, bounded memory).

Each run is a fresh `meshlab-motion compress SEQ --frames 0:F -o F.mmc --target-kg 0.2 --quiet`
process (OBJ parsing, the streaming encoder, the check decode and the report included), measured with
``os.wait4`` (its own peak RSS, wall and CPU seconds); then `decompress F.mmc --frames a:a+10` from
the middle of the file, as its own process too.

Make the sequence first (frames written 32 at a time; 2,000 x 50,412 vertices is 6.9 GB of OBJ):

    .venv/bin/python samples/make_sample.py --out /tmp/long2000 --frames 2000 --freq 71 --travel 6 --seed 4
    .venv/bin/python benchmarks/cli_memory.py /tmp/long2000 --frames 500 1000 2000

Results go to ``benchmarks/results/cli_memory.json`` (kept per sequence and frame count) and
``cli_memory.md``. Wall clock on the shared 2-core machine: ratios within one series are what matter.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def run(cmd: list[str]) -> dict:
    """``cmd`` in a child whose rusage is its own (``wait4`` on the pid, not a shared RUSAGE_CHILDREN)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # child: exec the command with stdout/stderr to /dev/null
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.chdir(ROOT)
        os.execvpe(cmd[0], cmd, env)
    _, status, ru = os.wait4(pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (status {status}); run it by hand to see why")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss_mb": ru.ru_maxrss / 1024.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence", type=Path)
    ap.add_argument("--frames", type=int, nargs="+", required=True, help="first F frames of the sequence")
    ap.add_argument("--kg", type=float, default=0.2)
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more compress arguments")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    py = sys.executable
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "cli_memory.json"
    runs = json.loads(store.read_text())["runs"] if store.exists() else []
    with tempfile.TemporaryDirectory() as tmp:
        for F in args.frames:
            mmc = Path(tmp) / f"seq{F}.mmc"
            cmd = [py, "-m", "meshlab_motion", "compress", str(args.sequence), "--frames", f"0:{F}", "-o",
                   str(mmc), "--target-kg", str(args.kg), "--quiet", "--report", str(Path(tmp) / "r.json"),
                   *args.extra]
            enc = run(cmd)
            rep = json.loads((Path(tmp) / "r.json").read_text())
            mid = F // 2
            dec = run([py, "-m", "meshlab_motion", "decompress", str(mmc), "--frames", f"{mid}:{mid + 10}",
                       "-o", str(Path(tmp) / f"d{F}"), "--quiet"])
            n = rep["vertices"]
            res = {
                "sequence": str(args.sequence),
                "frames": F,
                "vertices": n,
                "command": " ".join(["meshlab-motion", *cmd[3:]]).replace(tmp, "$TMP"),
                "bytes": rep["file"]["bytes"],
                "bpvf": rep["file"]["bpvf"],
                "kg": rep["kg_error"],
                "fragments": len(rep["file"]["fragments"]),
                "streamed": bool(rep.get("streamed")),
                "encode": enc,
                "vertex_frames_per_s": F * n / enc["wall_s"],
                "decode10": dec,
                "seconds": rep["seconds"],
            }
            print(
                f"{n} vertices x {F} frames: {enc['wall_s']:.0f} s wall ({enc['cpu_s']:.0f} s CPU), peak RSS "
                f"{enc['peak_rss_mb']:.0f} MB, {res['bpvf']:.4f} bpvf, KG {res['kg']:.4f}; decompress 10 "
                f"frames {dec['wall_s']:.2f} s, {dec['peak_rss_mb']:.0f} MB",
                flush=True,
            )
            runs = [r for r in runs if not (r["sequence"] == res["sequence"] and r["frames"] == F)]
            runs.append(res)
            store.write_text(json.dumps({"runs": runs}, indent=1))
    (args.out / "cli_memory.md").write_text(markdown(runs))
    return 0


def markdown(runs: list[dict]) -> str:
    out = [
        "# `compress` as the frames double (whole process, streaming)",
        "",
        "`python benchmarks/cli_memory.py SEQ --frames ...`: one fresh process per row, "
        "`compress SEQ --frames 0:F -o F.mmc --target-kg 0.2`, peak RSS from `wait4`; then "
        "`decompress --frames mid:mid+10` as its own process. Wall clock on the shared 2-core machine.",
        "",
        "| sequence | vertices | frames | fragments | bpvf | KG % | wall s | CPU s | vertex-frames/s | "
        "peak RSS MB | x time | x RSS | decompress 10 frames s | its RSS MB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    prev: dict = {}
    for r in sorted(runs, key=lambda r: (r["sequence"], r["frames"])):
        p = prev.get(r["sequence"])
        e = r["encode"]
        xt = f"{e['wall_s'] / p['encode']['wall_s']:.2f}" if p else ""
        xm = f"{e['peak_rss_mb'] / p['encode']['peak_rss_mb']:.2f}" if p else ""
        prev[r["sequence"]] = r
        out.append(
            f"| {Path(r['sequence']).name} | {r['vertices']:,} | {r['frames']:,} | {r['fragments']} | "
            f"{r['bpvf']:.4f} | {r['kg']:.4f} | {e['wall_s']:.0f} | {e['cpu_s']:.0f} | "
            f"{r['vertex_frames_per_s']:,.0f} | {e['peak_rss_mb']:,.0f} | {xt} | {xm} | "
            f"{r['decode10']['wall_s']:.2f} | {r['decode10']['peak_rss_mb']:,.0f} |"
        )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
