"""Cold random access: ``decompress --frames a:a+10`` of a 2,000 x 50,412 file, each a fresh process
(issue 19 #2).

```
.venv/bin/python benchmarks/cold_start.py                     # make the file once, then time 3 x 2 runs
.venv/bin/python benchmarks/cold_start.py --repeats 5 --start 1500
.venv/bin/python benchmarks/cold_start.py --work /big/disk    # where the file and its basis store live
```

The file is made once (and kept in ``--work``, default ``$XDG_CACHE_HOME/meshlab-motion-bench``): the
generated creature of ``benchmarks/memory.py`` (``Generated(71)``: 50,412 vertices, frames computed on
demand, no OBJ folder), coded by ``codec.encode_stream`` with the options ``compress -o --target-kg 0.2``
uses (``RECOMMENDED_PARAMS``, KG 0.2 %, fragments of 64 frames), about 5-10 minutes on 2 cores. The
encode runs with ``MESHLAB_MOTION_CACHE=<work>/bases``, so that basis store is filled by the encode as a
user's own store is when the file is written on the machine that decodes it.

Then every run is one ``python -m meshlab_motion decompress FILE --frames A:A+10 -o DIR --overwrite -q``
process (Python's start, imports, reading the file's shared sections and one fragment, the bases,
decoding, writing 10 OBJ files of 50k vertices), alternating between the two meanings of "cold":

* ``store filled``: a fresh process, its basis store holding the mesh's bases (as filled by the encode);
* ``store empty``: a fresh process with an empty basis store (a new folder each run): every basis of
  the mesh is rebuilt (and stored).

The package's modules are byte-compiled once into ``<work>/pycache`` (``PYTHONPYCACHEPREFIX``), as an
installed package has them (``pip`` compiles on install); this environment sets
``PYTHONDONTWRITEBYTECODE=1``, so without it every process would compile the package's ~25,000 lines
again (about 0.13 CPU-s more per process, measured): ``--no-bytecode`` measures that.

Neither drops the operating system's page cache (the file and the store's entries were read recently;
a first read from a cold disk adds the store's ~270 MB at the disk's speed). Reported per run: wall
seconds, CPU seconds (user + system of the process, all threads) and peak RSS (``wait4``); the load
averages at start and end. Results: ``benchmarks/results/cold_start.json`` and ``cold_start.md``.
The goal (issue 19 #2): at most 2 s wall as a whole command.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

FRAMES = 2000
FREQ = 71  # 10 * 71^2 + 2 = 50,412 vertices
GOAL_S = 2.0


def default_work() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "meshlab-motion-bench"


def file_path(work: Path, frames: int, freq: int) -> Path:
    return work / f"cold-{frames}x{freq}.mmc"


def make_file(path: Path, frames: int, freq: int, store: Path) -> dict:
    """Code the generated sequence to ``path`` (in this process; the basis store is ``store``)."""
    os.environ["MESHLAB_MOTION_CACHE"] = str(store)
    from memory import Generated

    from meshlab_motion.codec import RECOMMENDED_PARAMS, EncodeOptions, FrameSource, encode_stream
    from meshlab_motion.method import Params

    gen = Generated(freq)
    src = FrameSource(gen, frames, gen.faces, tuple(f"{k + 1:05d}.obj" for k in range(frames)))
    tmp = path.with_suffix(".mmc.part")
    t = time.perf_counter()
    rep = encode_stream(src, Params(**RECOMMENDED_PARAMS), tmp, EncodeOptions(target_kg=0.2))
    os.replace(tmp, path)
    return {"encode_wall_s": time.perf_counter() - t, "bpvf": rep["bpvf"], "kg": rep["kg"],
            "fragments": rep["n_fragments"], "bytes": path.stat().st_size, "vertices": gen.n_vertices}


def timed(cmd: list[str], env: dict) -> dict:
    """Wall, CPU (user + system) seconds and peak RSS (MB) of one child process."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {err.strip()[-500:]}")
    return {"wall": wall, "cpu": ru.ru_utime + ru.ru_stime, "user": ru.ru_utime, "sys": ru.ru_stime,
            "peak_rss_mb": ru.ru_maxrss / 1024.0}


def markdown(res: dict) -> str:
    m = res["meta"]
    f = res["file"]
    lines = [
        "# Cold random access: `decompress --frames a:a+10`, each run a fresh process (issue 19 #2)",
        "",
        f"`{m['command']}` — {m['when']}, {m['machine']}, revision {m['revision']}; load average at "
        f"start {m['load_start']}, at end {m['load_end']}; package modules "
        f"{'byte-compiled once (as installed)' if m.get('bytecode') else 'compiled in every process'}.",
        "",
        f"File: {m['file']} ({f['bytes']:,} bytes, {m['frames']} frames x {f.get('vertices', '?')} "
        f"vertices, {f.get('fragments', '?')} fragments, {f.get('bpvf', float('nan')):.4f} bpvf, "
        f"KG {f.get('kg', float('nan')):.3f} %). Command: `python -m meshlab_motion decompress FILE "
        f"--frames {m['frames_asked']} -o DIR --overwrite -q`.",
        "",
        "| basis store | runs | wall s (median, min-max) | CPU s (median) | user / sys s | peak RSS MB |",
        "|---|---:|---|---:|---|---:|",
    ]
    for case, runs in res["runs"].items():
        w = [r["wall"] for r in runs]
        lines.append(
            f"| {case} | {len(runs)} | {statistics.median(w):.2f} ({min(w):.2f}-{max(w):.2f}) | "
            f"{statistics.median(r['cpu'] for r in runs):.2f} | "
            f"{statistics.median(r['user'] for r in runs):.2f} / "
            f"{statistics.median(r['sys'] for r in runs):.2f} | "
            f"{max(r['peak_rss_mb'] for r in runs):,.0f} |")
    filled = statistics.median(r["wall"] for r in res["runs"]["store filled"])
    lines += ["", f"Goal: at most {GOAL_S:.0f} s wall as a whole command, store filled: "
              f"{'met' if filled <= GOAL_S else 'NOT met'} ({filled:.2f} s median)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="folder of the file and its basis store")
    ap.add_argument("--frames", type=int, default=FRAMES, help="frames of the file made (default 2000)")
    ap.add_argument("--start", type=int, default=None, help="first frame decoded (default: the middle)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-empty", action="store_true", help="skip the runs with an empty basis store")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="keep PYTHONDONTWRITEBYTECODE: the modules compiled in every run")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--make-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    work = (args.work or default_work()).resolve()
    work.mkdir(parents=True, exist_ok=True)
    path = file_path(work, args.frames, FREQ)
    store = work / "bases"
    info_path = path.with_suffix(".json")
    if args.make_only:
        info_path.write_text(json.dumps(make_file(path, args.frames, FREQ, store)))
        return 0
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if not args.no_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "meshlab_motion")], env=env,
                       check=True, capture_output=True)
    if not path.exists():
        print(f"making {path} ({args.frames} x 50,412; once) ...", flush=True)
        subprocess.run([sys.executable, __file__, "--make-only", "--work", str(work), "--frames",
                        str(args.frames)], check=True, env=env)
    info = json.loads(info_path.read_text()) if info_path.exists() else {"bytes": path.stat().st_size}
    a = args.frames // 2 if args.start is None else args.start
    frames = f"{a}:{a + 10}"
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    meta = {"command": "benchmarks/cold_start.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "when": time.strftime("%Y-%m-%d %H:%M"), "revision": rev, "file": str(path),
            "frames": args.frames, "frames_asked": frames, "bytecode": not args.no_bytecode,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
            "load_start": " ".join(f"{x:.2f}" for x in os.getloadavg())}
    cases = ["store filled"] + ([] if args.no_empty else ["store empty"])
    runs = {c: [] for c in cases}
    out_dir = work / "out"
    for rep in range(args.repeats):
        for case in cases:
            with tempfile.TemporaryDirectory(dir=work) as empty:
                e = dict(env, MESHLAB_MOTION_CACHE=str(store if case == "store filled" else empty))
                cmd = [sys.executable, "-m", "meshlab_motion", "decompress", str(path), "--frames", frames,
                       "-o", str(out_dir), "--overwrite", "-q"]
                r = timed(cmd, e)
            runs[case].append(r)
            print(f"run {rep + 1}, {case}: wall {r['wall']:.2f} s, CPU {r['cpu']:.2f} s "
                  f"(user {r['user']:.2f}, sys {r['sys']:.2f}), peak RSS {r['peak_rss_mb']:.0f} MB",
                  flush=True)
    shutil.rmtree(out_dir, ignore_errors=True)
    meta["load_end"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    res = {"meta": meta, "file": info, "runs": runs}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cold_start.json").write_text(json.dumps(res, indent=1))
    (args.out / "cold_start.md").write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
