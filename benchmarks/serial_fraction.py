"""Where a ``compress`` spends its CPU, stage by stage, in the parent and in each worker process (issue 19
item 1: the serial fraction of ``--workers N`` and its Amdahl bound).

One fresh process runs the CLI's ``compress SEQ -o F.mmc --target-kg 0.2 -q --workers N`` (it is the
parent) with marks at the stage boundaries: every ``parallel.Runner.run_ordered`` call (its start and
its last result: the check pass, the parameter choice, the shapes' choice, the rate pass, the coding)
and, with ``--workers 1`` (everything in this process), the same stages' functions
(``exchange.open_sequence``, ``encode.choose_params``, ``plan.add_shapes``, ``encode.measure_budgets``,
``encode.write_fragments``). At every mark it reads the wall clock, this process's CPU time (all its
threads) and every live child process's CPU time (``psutil``: the local worker processes), so each
interval between two marks has the CPU seconds of the parent and of each worker. Nothing polls in
between: the measuring costs a few ``/proc`` reads per stage.

    .venv/bin/python benchmarks/serial_fraction.py SEQ --workers 1
    .venv/bin/python benchmarks/serial_fraction.py SEQ --workers 2

Prints one table (stage, wall s, parent CPU s, each worker's CPU s) and writes it with the raw marks to
``--json``. A stage is *serial* when one process does its work while the other workers wait (the
pilots: one job each); its CPU seconds over its wall seconds say how many cores its threads used.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class Marks:
    """``(label, wall, parent CPU, {child pid: CPU})`` at every mark."""

    def __init__(self):
        import psutil

        self.me = psutil.Process()
        self.rows: list = []
        self.seen: dict = {}  # pid -> last CPU seen (a child that ended keeps its last reading)

    def __call__(self, label: str) -> None:
        kids = {}
        for p in self.me.children(recursive=True):
            try:
                t = p.cpu_times()
            except Exception:  # noqa: BLE001 - a child that just ended
                continue
            kids[p.pid] = t.user + t.system
        self.seen.update(kids)
        self.rows.append((label, time.perf_counter(), time.process_time(), dict(self.seen)))


def instrument(mark: Marks, workers: int) -> None:
    """Marks around the runner's calls and (one process) around the stages' functions."""
    from meshlab_motion import exchange, parallel
    from meshlab_motion.codec import encode, plan

    orig = parallel.Runner.run_ordered

    def run_ordered(self, fn, inputs, **kw):
        name = getattr(fn, "__name__", str(fn))
        mark(f"start {name}")
        k = 0
        for result in orig(self, fn, inputs, **kw):
            k += 1
            mark(f"result {name} {k}")
            yield result

    parallel.Runner.run_ordered = run_ordered
    if workers > 1:
        return

    def wrap(module, name):
        fn = getattr(module, name)

        @functools.wraps(fn)
        def inner(*a, **kw):
            mark(f"start {name}")
            try:
                return fn(*a, **kw)
            finally:
                mark(f"end {name}")

        setattr(module, name, inner)

    wrap(exchange, "open_sequence")
    wrap(encode, "choose_params")
    wrap(plan, "add_shapes")
    wrap(encode, "measure_budgets")
    wrap(encode, "write_fragments")


#: Stage names by the function a mark names.
STAGES = {
    "open_sequence": "load: parse + check frames", "_check_job": "load: check pass jobs",
    "_finite_job": "load: point cache check jobs", "choose_params": "pilot: parameter choice",
    "add_shapes": "pilot: shapes' choice", "shapes_job": "pilot: shapes' choice",
    "measure_budgets": "rate pass", "curve_reading_job": "rate pass jobs", "curve_job": "rate pass jobs",
    "limit_reading_job": "rate pass: frame limits", "limit_job": "rate pass: frame limits",
    "write_fragments": "coding + check decode", "encode_reading_job": "coding + check decode jobs",
    "encode_job": "coding + check decode jobs",
}


def intervals(rows: list) -> list[dict]:
    """Consecutive marks merged into stages: from a ``start X`` to the last mark of ``X``; what lies
    between stages is the parent's own work (``parent``)."""
    out = []
    pids = sorted({p for r in rows for p in r[3]})

    def span(label, a, b):
        ra, rb = rows[a], rows[b]
        out.append({
            "stage": label, "wall": rb[1] - ra[1], "parent_cpu": rb[2] - ra[2],
            "workers_cpu": [rb[3].get(p, 0.0) - ra[3].get(p, 0.0) for p in pids],
        })

    i = 0
    stack = []
    while i < len(rows):
        label = rows[i][0]
        if label.startswith("start "):
            name = label.split()[1]
            if stack:  # nested (one process: open_sequence runs its own jobs): the outer one keeps them
                stack.append(name)
                i += 1
                continue
            j = max(k for k in range(i, len(rows)) if rows[k][0].split()[1:2] == [name])
            if i > 0:
                span("parent (between stages)", i - 1, i)
            # nested marks inside [i, j] belong to this stage
            span(STAGES.get(name, name), i, j)
            i = j + 1
            continue
        i += 1
    return out


def merged(spans: list[dict]) -> list[dict]:
    """Adjacent spans of one stage summed (the rate pass's rounds, a stage's calls)."""
    out: list = []
    for s in spans:
        if out and out[-1]["stage"] == s["stage"]:
            o = out[-1]
            o["wall"] += s["wall"]
            o["parent_cpu"] += s["parent_cpu"]
            o["workers_cpu"] = [x + y for x, y in zip(o["workers_cpu"], s["workers_cpu"], strict=True)]
        else:
            out.append(dict(s))
    return out


def critical_path(spans: list[dict]) -> float:
    """Seconds the stages take when every process has a core of its own (a quiet machine): each stage
    lasts as long as its busiest process (the parent or a worker), and the stages follow one another.
    With ``--workers 1`` it is the job's CPU time; the Amdahl bound of ``--workers N`` is the one-process
    CPU time over this. (A stage whose process runs threads -- the bases' ``eigh`` -- can be shorter.)"""
    return sum(max([s["parent_cpu"], *s["workers_cpu"]]) for s in spans)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seq")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", help="the .mmc (default: a temporary file)")
    ap.add_argument("--json", help="where the marks and the table go")
    ap.add_argument("--tree", default=str(ROOT), help="the checkout whose package runs (default: this one)")
    ap.add_argument("extra", nargs="*", help="more compress arguments (after --)")
    args = ap.parse_args(argv)
    sys.path.insert(0, args.tree)
    t0, c0 = time.perf_counter(), time.process_time()
    from meshlab_motion.cli import main as cli

    mark = Marks()
    mark("imported")
    instrument(mark, args.workers)
    tmp = tempfile.TemporaryDirectory()
    out = args.out or os.path.join(tmp.name, "f.mmc")
    cmd = ["compress", args.seq, "-o", out, "--target-kg", "0.2", "-q", "--overwrite",
           "--workers", str(args.workers), *args.extra]
    rc = cli(cmd)
    mark("end")
    rows = mark.rows
    if args.json:
        Path(args.json).write_text(json.dumps({"marks": rows, "rc": rc}))
    spans = merged(intervals(rows))
    spans.insert(0, {"stage": "start: Python + imports", "wall": rows[0][1] - t0,
                     "parent_cpu": rows[0][2] - c0, "workers_cpu": [0.0] * len(spans[0]["workers_cpu"])})
    n_w = len(spans[0]["workers_cpu"])
    cols = " | ".join(f"worker {k + 1} CPU s" for k in range(n_w))
    head = f"| stage | wall s | parent CPU s | {cols} |"
    print(head)
    print("|---|" + "---:|" * (2 + n_w))
    for s in spans:
        ws = " | ".join(f"{x:.1f}" for x in s["workers_cpu"])
        print(f"| {s['stage']} | {s['wall']:.1f} | {s['parent_cpu']:.1f} | {ws}{' |' if n_w else ''}")
    tot_p = sum(s["parent_cpu"] for s in spans)
    tot_w = [sum(s["workers_cpu"][k] for s in spans) for k in range(n_w)]
    print(f"| total | {rows[-1][1] - t0:.1f} | {tot_p:.1f} | " + " | ".join(f"{x:.1f}" for x in tot_w) + " |")
    path = critical_path(spans)
    total = tot_p + sum(tot_w)
    print(f"critical path (one core per process): {path:.1f} s; "
          f"CPU of the whole job: {total:.1f} s; parent share {tot_p / max(total, 1e-9):.1%}")
    print(f"rc {rc}; load average {os.getloadavg()}; {Path(out).stat().st_size if rc == 0 else 0} bytes")
    if args.json:
        Path(args.json).write_text(json.dumps({"spans": spans, "marks": rows, "rc": rc,
                                               "load": os.getloadavg()}, indent=1))
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
