"""Workers that read their own frames (issue 19 item 1): the parent's CPU and peak RSS against the whole
job's, ``--workers 1`` against ``--workers 2`` and a Dask ``LocalCluster`` with 2 worker processes.

One command (makes the sequence when the folder does not exist, then one ``compress`` per mode):

    .venv/bin/python benchmarks/workers.py /tmp/long1000 --make "--frames 1000 --freq 71 --travel 6 --seed 4"

Each mode is one fresh process running ``meshlab-motion compress SEQ -o F.mmc --target-kg 0.2 -q``
(the CLI's ``main`` in that process: it is the parent) that reports its own rusage (the parent: CPU
seconds less the RSS watcher thread's own, peak RSS) and its reaped children's (the local worker
processes, or the Dask nannies and workers it started: CPU summed, the largest peak RSS from
``VmHWM``). The files of every mode must be byte-identical
(checked). The load average (1 min) is recorded before and after every run: the machine is shared, so
CPU seconds are the figures to compare; wall seconds are upper bounds.

Results: ``benchmarks/results/workers.json`` (kept per sequence) and ``workers.md``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MODES = ("workers=1", "workers=2", "dask=2")


def watch_children(peaks: dict, stop: threading.Event) -> None:
    """Every descendant's peak RSS (``VmHWM``, which starts afresh at ``exec``; ``ru_maxrss`` of a
    spawned child includes the parent's pages it was forked with), polled every 0.5 s; the thread's own
    CPU time goes to ``peaks["watcher_cpu"]`` (taken off the parent's figure)."""
    import psutil

    me = psutil.Process()
    while not stop.wait(0.5):
        for p in me.children(recursive=True):
            try:
                with open(f"/proc/{p.pid}/status") as f:
                    hwm = next(int(line.split()[1]) for line in f if line.startswith("VmHWM"))
            except (OSError, StopIteration):
                continue
            peaks[p.pid] = max(peaks.get(p.pid, 0), hwm)
    peaks["watcher_cpu"] = time.thread_time()  # this thread's CPU: not the parent's work


def child(argv: list[str]) -> None:
    """In the measured process: run one compress as the CLI does, print rusage as JSON (last line)."""
    mode, seq, out, *rest = argv
    sys.path.insert(0, str(ROOT))
    from meshlab_motion.cli import main

    peaks: dict = {}
    stop = threading.Event()
    watcher = threading.Thread(target=watch_children, args=(peaks, stop), daemon=True)
    watcher.start()

    report = out + ".json"
    cmd = ["compress", seq, "-o", out, "--target-kg", "0.2", "-q", "--overwrite", "--report", report, *rest]
    t = time.perf_counter()
    if mode.startswith("dask"):
        from distributed import LocalCluster

        with LocalCluster(n_workers=int(mode.split("=")[1]), threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            t_up = time.perf_counter() - t
            rc = main([*cmd, "--scheduler", cluster.scheduler_address])
    else:
        t_up = 0.0
        rc = main([*cmd, "--workers", mode.split("=")[1]])
    wall = time.perf_counter() - t
    stop.set()
    watcher.join()
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    watcher_cpu = peaks.pop("watcher_cpu", 0.0)
    seconds = json.loads(Path(report).read_text()).get("seconds", {}) if rc == 0 else {}
    print(json.dumps({
        "rc": rc, "seconds": seconds, "wall": wall, "cluster_start": t_up,
        "parent_cpu": me.ru_utime + me.ru_stime - watcher_cpu, "watcher_cpu": watcher_cpu,
        "parent_rss_mb": me.ru_maxrss / 1024,
        "children_cpu": kids.ru_utime + kids.ru_stime,
        "children_rss_mb": max(peaks.values(), default=0) / 1024, "children": len(peaks),
    }))


def measure(mode: str, seq: Path, out: Path, extra: list[str]) -> dict:
    load0 = os.getloadavg()[0]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as cold:  # every mode builds its bases: no mode reads another's
        env.setdefault("MESHLAB_MOTION_CACHE", cold)
        proc = subprocess.run([sys.executable, __file__, "--child", mode, str(seq), str(out), *extra],
                              capture_output=True, text=True, cwd=ROOT, env=env)
    if proc.returncode != 0:
        err = proc.stderr.strip().splitlines()
        raise SystemExit(f"{mode}: {err[-1] if err else proc.returncode}")
    rec = json.loads(proc.stdout.strip().splitlines()[-1])
    rec["load_before"], rec["load_after"] = load0, os.getloadavg()[0]
    rec["total_cpu"] = rec["parent_cpu"] + rec["children_cpu"]
    rec["parent_share"] = rec["parent_cpu"] / rec["total_cpu"] if rec["total_cpu"] else 0.0
    rec["bytes"] = out.stat().st_size
    rec["sha1"] = hashlib.sha1(out.read_bytes()).hexdigest()
    return rec


def table(key: str, rows: dict, frames: int, vertices: int) -> str:
    lines = [
        f"### {key}",
        "",
        "| mode | wall s | parent CPU s | workers CPU s | parent share | parent peak RSS "
        "| largest worker RSS | vertex-frames/s (wall) | load avg before/after |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for mode, r in rows.items():
        vf = frames * vertices / r["wall"]
        lines.append(
            f"| {mode} | {r['wall']:.1f} | {r['parent_cpu']:.1f} | {r['children_cpu']:.1f} "
            f"| {100 * r['parent_share']:.1f} % | {r['parent_rss_mb']:.0f} MB "
            f"| {r['children_rss_mb']:.0f} MB "
            f"| {vf:,.0f} | {r['load_before']:.1f} / {r['load_after']:.1f} |"
        )
    if "workers=1" in rows and "workers=2" in rows:
        a, b = rows["workers=1"], rows["workers=2"]
        lines.append("")
        lines.append(f"2 workers against 1: {a['wall'] / b['wall']:.2f}x in wall time; CPU of the whole job "
                     f"{a['total_cpu']:.0f} s (1) and {b['total_cpu']:.0f} s (2).")
    same = len({r["sha1"] for r in rows.values()}) == 1
    size = next(iter(rows.values()))["bytes"]
    lines.append(f"Files byte-identical across modes: {'yes' if same else 'NO'} ({size:,} B).")
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq", type=Path, help="an OBJ frame folder (made with --make when missing)")
    ap.add_argument("--make", default=None, help="samples/make_sample.py options to make the folder")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--frames", default=None, help="compress --frames a:b")
    args = ap.parse_args()
    if not args.seq.exists():
        if args.make is None:
            raise SystemExit(f"{args.seq} does not exist (give --make)")
        subprocess.run([sys.executable, str(ROOT / "samples" / "make_sample.py"), "--out", str(args.seq),
                        *shlex.split(args.make)], check=True)
    files = sorted(p for p in args.seq.iterdir() if p.suffix == ".obj")
    with open(files[0]) as f:
        vertices = sum(1 for line in f if line.startswith("v "))
    extra = [] if args.frames is None else ["--frames", args.frames]
    frames = len(files)
    if args.frames is not None:
        a, b = (int(x) for x in args.frames.split(":"))
        frames = b - a
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in args.modes:
            rows[mode] = measure(mode, args.seq, Path(tmp) / f"{mode.replace('=', '')}.mmc", extra)
            print(mode, json.dumps(rows[mode]), flush=True)
    part = "" if args.frames is None else " --frames " + args.frames
    key = f"{args.seq.name}{part} ({frames} x {vertices})"
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / "workers.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    saved[key] = {"frames": frames, "vertices": vertices, "cpus": os.cpu_count(), "modes": rows}
    path.write_text(json.dumps(saved, indent=1) + "\n")
    md = ["# Workers that read their own frames (benchmarks/workers.py)", ""]
    for k, v in saved.items():
        md += [table(k, v["modes"], v["frames"], v["vertices"]), ""]
    (RESULTS / "workers.md").write_text("\n".join(md))
    print(table(key, rows, frames, vertices))


if __name__ == "__main__":
    main()
