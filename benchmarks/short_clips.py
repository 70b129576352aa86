"""Short clips (16-64 frames) as ``compress -o --target-kg`` codes them: this tree against another revision.

Until commit 5cc8884 the motion model was left out of every clip under 64 frames and of every sequence
under a per-frame bound, which ``compress -o`` puts on clips of at most 64 frames; now it is priced on the
whole clip and keeps the bound. This script measures what that changed, as a user runs it: one whole
``meshlab-motion compress CLIP -o F.mmc --report F.json --target-kg E`` process per cell and revision (the
revision's package from a clean ``git archive``), the file's bytes, its decoded KG and worst frame (the
report's), and the process's CPU seconds (``os.wait4``; ``--jobs`` processes run at once, so compare CPU
seconds, not wall)::

    .venv/bin/python benchmarks/short_clips.py                    # against a56ebcc, every set present
    .venv/bin/python benchmarks/short_clips.py --sets report --kg 0.2 --jobs 1

Sets (each skipped with a note when its folder is absent): ``tuning`` and ``held-out``, 48 frames (100..147)
of the Blender corpus (``samples/blender_corpus.py --out /work/lab/corpus`` and ``--set heldout --out
/work/lab/corpus-heldout``: pass other folders with ``--corpus`` / ``--heldout``); ``report``, the first 48
frames of horse-gallop and cow (``../shared/data``) and the bundled 50-frame sample. Writes
``benchmarks/results/short_clips.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"
RESULTS = ROOT / "benchmarks" / "results"
SCENES = ("robot-arm", "quadruped-actions", "humanoid-actions", "face-rig", "softbody-cube")
WINDOW = "100:148"


def clip_sets(corpus: Path, heldout: Path) -> dict[str, list[tuple[str, Path, str]]]:
    """``{set: [(name, folder, --frames), ...]}`` of the sets whose folders are present."""
    sets = {
        "tuning": [(s, corpus / s, WINDOW) for s in SCENES],
        "held-out": [(s, heldout / s, WINDOW) for s in SCENES],
        "report": [("horse-gallop", DATA / "horse-gallop", "0:48"), ("cow", DATA / "cow", "0:48"),
                   ("creature (sample)", ROOT / "samples" / "creature", "0:50")],
    }
    out = {}
    for name, clips in sets.items():
        present = [c for c in clips if c[1].is_dir()]
        if len(present) < len(clips):
            missing = ", ".join(str(c[1]) for c in clips if not c[1].is_dir())
            print(f"{name}: skipped {missing} (absent)", file=sys.stderr)
        if present:
            out[name] = present
    return out


def archive(rev: str, into: Path) -> Path:
    """A clean copy of ``meshlab_motion/`` at ``rev`` under ``into`` (the folder to put on PYTHONPATH)."""
    blob = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "meshlab_motion"], check=True,
                          capture_output=True).stdout
    into.mkdir(parents=True, exist_ok=True)
    tar = into / "pkg.tar"
    tar.write_bytes(blob)
    with tarfile.open(tar) as t:
        t.extractall(into, filter="data")
    return into


def run_one(package: Path, clip: tuple[str, Path, str], kg: float, work: Path, index: int) -> dict:
    """One ``compress`` process of ``package``: bytes, KG, worst frame, CPU seconds, its motion line."""
    name, folder, sel = clip
    mmc, rep, log = (work / f"{index}{ext}" for ext in (".mmc", ".json", ".log"))
    cmd = [sys.executable, "-m", "meshlab_motion", "compress", str(folder), "--frames", sel, "-o", str(mmc),
           "--report", str(rep), "--target-kg", str(kg), "--overwrite"]
    env = {**os.environ, "PYTHONPATH": str(package), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    with open(log, "w") as out:
        p = subprocess.Popen(cmd, cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(p.pid, 0)  # reaped here, with its own CPU time
    p.returncode = os.waitstatus_to_exitcode(status)
    text = log.read_text()
    if p.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed: {text.strip()[-500:]}")
    r = json.loads(rep.read_text())
    motion = next((line for line in text.splitlines() if line.startswith("motion compensation:")), "")
    return {"bytes": r["file"]["bytes"], "kg": r["file"]["kg_error"],
            "worst_frame": (r.get("worst_frame") or {}).get("kg"), "cpu": usage.ru_utime + usage.ru_stime,
            "motion": motion}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="a56ebcc", help="the revision to compare with (default a56ebcc)")
    ap.add_argument("--kg", type=float, nargs="+", default=[0.5, 0.2, 0.1])
    ap.add_argument("--sets", nargs="+", default=["tuning", "held-out", "report"])
    ap.add_argument("--corpus", type=Path, default=Path("/work/lab/corpus"))
    ap.add_argument("--heldout", type=Path, default=Path("/work/lab/corpus-heldout"))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    sets = {k: v for k, v in clip_sets(args.corpus, args.heldout).items() if k in args.sets}
    if not sets:
        print("no clips present", file=sys.stderr)
        return 2
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        base = archive(args.rev, Path(tmp) / "base")
        work = Path(tmp) / "work"
        work.mkdir()
        cells = [(s, clip, kg, which) for s, clips in sets.items() for clip in clips for kg in args.kg
                 for which in ("before", "after")]
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            def one(ic):
                i, (_, clip, kg, which) = ic
                return run_one(base if which == "before" else ROOT, clip, kg, work, i)

            runs = list(pool.map(one, enumerate(cells)))
    results = [{"set": s, "clip": clip[0], "frames": clip[2], "kg_target": kg, "which": which, **r}
               for (s, clip, kg, which), r in zip(cells, runs, strict=True)]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "short_clips.json").write_text(json.dumps(
        {"rev": args.rev, "head": head, "results": results}, indent=1) + "\n")
    (RESULTS / "short_clips.md").write_text(report(results, args, head, time.time() - t0))
    print((RESULTS / "short_clips.md").read_text())
    return 0


def report(results: list[dict], args, head: str, seconds: float) -> str:
    by = {(r["set"], r["clip"], r["kg_target"], r["which"]): r for r in results}
    kgs = args.kg
    lines = ["# Short clips: `compress -o --target-kg` of this tree against another revision", "",
             f"Command: `.venv/bin/python benchmarks/short_clips.py --rev {args.rev}` ({seconds:.0f} s, "
             f"--jobs {args.jobs}, on {platform.machine()}); this tree at {head}. One whole process per "
             "cell; CPU = user + system seconds of that process.", ""]
    for s in dict.fromkeys(r["set"] for r in results):
        lines += [f"## {s}", "",
                  "| clip | frames | " + " | ".join(f"KG {k:g} %: bytes before → after" for k in kgs)
                  + " | after / before | worst frame after | CPU s before → after |",
                  "|---|---|" + "---:|" * len(kgs) + "---:|---:|---:|"]
        for clip in dict.fromkeys(r["clip"] for r in results if r["set"] == s):
            cells, ratios, worst, cpu = [], [], [], []
            for k in kgs:
                b, a = by[s, clip, k, "before"], by[s, clip, k, "after"]
                cells.append(f"{b['bytes']:,} → {a['bytes']:,}")
                ratios.append(f"{a['bytes'] / b['bytes']:.3f}")
                worst.append(f"{a['worst_frame']:.3f}" if a["worst_frame"] is not None else "—")
                cpu.append(f"{b['cpu']:.1f} → {a['cpu']:.1f}")
            frames = next(r["frames"] for r in results if r["set"] == s and r["clip"] == clip)
            lines.append(f"| {clip} | {frames} | " + " | ".join(cells) + f" | {' / '.join(ratios)} | "
                         f"{' / '.join(worst)} | {' / '.join(cpu)} |")
        lines.append("")
    lines += ["The worst frame is each decoded frame's own KG against its own spread, under `compress -o`'s "
              "per-frame bound on clips of at most 64 frames (1.2 x the target). What the motion pricing "
              "said, per cell, is in `short_clips.json` (`motion`).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
