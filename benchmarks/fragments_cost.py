"""Issue 17 item 1 as a user measures it: `compress -o` with the default fragments against one block.

For every sequence given (an OBJ folder or any input `compress` reads) and every KG target, two whole
`compress` commands run, each a fresh process, exactly as a user types them::

    python -m meshlab_motion compress SEQ -o default.mmc --target-kg T --report r.json
    python -m meshlab_motion compress SEQ -o block.mmc --target-kg T --fragment-frames 1000000 \\
        --report r.json

and the table gives both files' bytes, the decoded KG each reached (the report's, over the input's
vertices), the difference and the CPU seconds of each process. The goal (issue 17 item 1): the default
within 2 % of one block at KG 0.5, 0.2 and 0.1 % on every sequence of 100-2,000 frames. Which sequences
were used for tuning is the caller's to say (`--set`)::

    .venv/bin/python benchmarks/fragments_cost.py /work/lab/corpus-heldout/* ../shared/data/cow \\
        --set report --out benchmarks/results/fragments_cost_cli

Extra `compress` options for both runs go after `--` (e.g. `-- --motion auto`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ONE_BLOCK = ["--fragment-frames", "1000000"]


def compress(seq: Path, target: float, extra: list[str], work: Path, tag: str) -> dict:
    """One `compress` process; its file's bytes, the reported KG and the process's CPU seconds."""
    out, report = work / f"{tag}.mmc", work / f"{tag}.json"
    cmd = [sys.executable, "-m", "meshlab_motion", "compress", str(seq), "-o", str(out),
           "--target-kg", str(target), "--report", str(report), "--overwrite", "-q", *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    rep = json.loads(report.read_text())
    return {
        "bytes": out.stat().st_size,
        "kg": rep["kg_error"],
        "frames": rep["frames"],
        "vertices": rep["vertices"],
        "fragments": len(rep["file"].get("fragments") or [1]),
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "wall_s": wall,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sequences", nargs="+", type=Path)
    ap.add_argument("--kg", type=float, nargs="+", default=[0.5, 0.2, 0.1])
    ap.add_argument("--set", default="report", help="what the sequences are: tuning or report (a label)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fragments_cost_cli")
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []  # options for both compress runs
    args = ap.parse_args(argv[: len(argv) - len(extra) - (1 if "--" in argv else 0)])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for seq in args.sequences:
            for target in args.kg:
                d = compress(seq, target, extra, work, "default")
                b = compress(seq, target, extra + ONE_BLOCK, work, "block")
                row = {"sequence": seq.name, "path": str(seq), "set": args.set, "target_kg": target,
                       "default": d, "one_block": b, "difference": d["bytes"] / b["bytes"] - 1.0}
                rows.append(row)
                print(f"{seq.name} KG {target}: default {d['bytes']} B (KG {d['kg']:.4f}, "
                      f"{d['fragments']} fragments, {d['cpu_s']:.1f} CPU-s), one block {b['bytes']} B "
                      f"(KG {b['kg']:.4f}, {b['cpu_s']:.1f} CPU-s): {100 * row['difference']:+.2f} %",
                      flush=True)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                         text=True).stdout.strip()
    meta = {"command": " ".join(["benchmarks/fragments_cost.py", *argv]), "commit": rev,
            "load": os.getloadavg()[0], "extra": extra}
    args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    lines = [
        "# Default fragments against one block, as `compress -o` codes them (issue 17, item 1)",
        "",
        f"Command: `.venv/bin/python {meta['command']}` (commit {rev}, load {meta['load']:.1f} on 2 CPUs).",
        "Each cell is a whole `compress` process; KG is the decoded file's, over the input's vertices;",
        "CPU seconds are the process's (user + system). Goal: the default within 2 % of one block.",
        "",
        "| set | sequence | frames × vertices | KG % | default B | KG reached | fragments | one block B "
        "| KG reached | default vs one block | CPU-s default / one block |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        d, b = r["default"], r["one_block"]
        flag = "" if r["difference"] <= 0.02 else " **over 2 %**"
        lines.append(
            f"| {r['set']} | {r['sequence']} | {d['frames']} × {d['vertices']:,} | {r['target_kg']} | "
            f"{d['bytes']:,} | {d['kg']:.4f} | {d['fragments']} | {b['bytes']:,} | {b['kg']:.4f} | "
            f"{100 * r['difference']:+.2f} %{flag} | {d['cpu_s']:.1f} / {b['cpu_s']:.1f} |")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
