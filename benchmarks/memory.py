"""Peak memory and time of encoding as the number of frames doubles (frames read lazily).

Every run is a fresh process (``--child``) that codes a generated sequence with
``codec.encode_stream``: the frames are computed on demand, fragment by fragment (nothing holds the
whole sequence), the file is written as the fragments come back, and the process reports its wall
time and peak resident memory (``resource.getrusage``: ``ru_maxrss`` of itself and, with
``--workers``, of its largest worker process). Then it decodes 10 frames from the middle of the file
with ``codec.decode_file`` (time and bytes read).

The sequence: the sample creature of ``samples/make_sample.py`` (``10 freq^2 + 2`` vertices; freq 32:
10,242, freq 71: 50,412) trotting with a 48-frame gait cycle, under a breathing swell, a back bend and
a slow turn of periods 173.3, 311.7 and 997 frames, so no two fragments are alike. Frame ``i`` is
computed from the 48-frame cycle and ``i`` alone (see :class:`Generated`).

    .venv/bin/python benchmarks/memory.py                         # 10k vertices: 250, 500, 1000 frames
    .venv/bin/python benchmarks/memory.py --freq 71 --frames 250 500 1000
    .venv/bin/python benchmarks/memory.py --freq 71 --frames 500 --workers 2

Results are appended to ``benchmarks/results/memory.json`` and the table ``memory.md`` is rewritten
from all runs kept there. Times are wall clock on the shared 2-core machine (noisy; ratios within one
series are what matter).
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "samples"))

RESULTS = ROOT / "benchmarks" / "results"
CYCLE = 48


class Generated:
    """Frames of the generated sequence computed on demand: ``read(start, stop) -> (n, N, 3)``."""

    def __init__(self, freq: int, seed: int = 7):
        import make_sample

        sphere, self.faces = make_sample.geodesic_sphere(freq)
        rest, limbs = make_sample.rest_shape(sphere, seed)
        self.cycle = make_sample.animate(rest, limbs, CYCLE, cycles=1.0)  # (48, N, 3)
        self.n_vertices = self.cycle.shape[1]

    def __call__(self, start: int, stop: int) -> np.ndarray:
        i = np.arange(start, stop)
        X = self.cycle[i % CYCLE].copy()
        x = X[:, :, 0]
        swell = 1.0 + 0.04 * np.sin(2 * np.pi * i / 173.3)[:, None] * np.exp(-(x**2))
        X[:, :, 1] *= swell
        X[:, :, 2] *= swell
        X[:, :, 1] += 0.08 * np.sin(2 * np.pi * i / 311.7)[:, None] * (0.6 - 0.35 * x**2)
        a = 0.3 * np.sin(2 * np.pi * i / 997.0)[:, None]
        x0, z0 = X[:, :, 0].copy(), X[:, :, 2].copy()
        X[:, :, 0] = np.cos(a) * x0 + np.sin(a) * z0
        X[:, :, 2] = -np.sin(a) * x0 + np.cos(a) * z0
        return X


def child(args) -> dict:
    from meshlab_motion.codec import EncodeOptions, FrameSource, decode_file, encode_stream
    from meshlab_motion.method import Params

    t0 = time.perf_counter()
    gen = Generated(args.freq)
    F = args.frames[0]
    src = FrameSource(gen, F, gen.faces, tuple(f"{k + 1:05d}.obj" for k in range(F)))
    params = Params(clusters=1, segments=1, max_segment_vertices=1000)
    rate = {"target_kg": args.kg} if args.kg else {"quality": args.quality}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "seq.mmc"
        t = time.perf_counter()
        options = EncodeOptions(fragment_frames=args.fragment_frames, workers=args.workers, **rate)
        rep = encode_stream(src, params, out, options)
        enc = time.perf_counter() - t
        rss_encode = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        mid = F // 2
        t = time.perf_counter()
        dec = decode_file(out, frames=f"{mid}:{mid + 10}")
        dec_s = time.perf_counter() - t
        size = out.stat().st_size
    return {
        "frames": F,
        "vertices": gen.n_vertices,
        "vertex_frames": F * gen.n_vertices,
        "fragment_frames": args.fragment_frames,
        "workers": args.workers or 1,
        "rate": rate,
        "bytes": size,
        "bpvf": rep["bpvf"],
        "kg": rep["kg"],
        "fragments": rep["n_fragments"],
        "shapes": rep["shapes"],
        "encode_s": enc,
        "process_s": time.perf_counter() - t0,
        "vertex_frames_per_s": F * gen.n_vertices / enc,
        "peak_rss_mb": rss_encode,
        "peak_rss_workers_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
        "decode10_s": dec_s,
        "decode10_bytes_read": dec.bytes_read,
        "seconds": {k: round(v, 3) for k, v in rep["seconds"].items()},
    }


def markdown(runs: list[dict]) -> str:
    out = [
        "# Encoding memory and time as frames double (frames read lazily)",
        "",
        "`python benchmarks/memory.py --freq F --frames ...`: one fresh process per row, target KG as "
        "given, fragments of at most `fragment_frames` frames, the file written as it is coded. "
        "Peak RSS = `ru_maxrss` of the process (with workers: also of its largest worker). "
        "`decode 10` = `decode_file(path, frames=mid:mid+10)` in the same process. "
        "Wall clock on the shared 2-core machine.",
        "",
        "| vertices | frames | workers | fragments | shapes | bpvf | KG % | encode s | vertex-frames/s | "
        "peak RSS MB | worker RSS MB | x time | x RSS | decode 10 frames s | bytes read |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    prev = {}
    for r in sorted(runs, key=lambda r: (r["vertices"], r["workers"], r["frames"])):
        key = (r["vertices"], r["workers"], r["fragment_frames"], json.dumps(r["rate"]))
        p = prev.get(key)
        xt = f"{r['encode_s'] / p['encode_s']:.2f}" if p else ""
        xm = f"{r['peak_rss_mb'] / p['peak_rss_mb']:.2f}" if p else ""
        prev[key] = r
        out.append(
            f"| {r['vertices']:,} | {r['frames']:,} | {r['workers']} | {r['fragments']} | {r['shapes']} | "
            f"{r['bpvf']:.4f} | {r['kg']:.4f} | {r['encode_s']:.0f} | {r['vertex_frames_per_s']:,.0f} | "
            f"{r['peak_rss_mb']:,.0f} | {r['peak_rss_workers_mb']:,.0f} | {xt} | {xm} | "
            f"{r['decode10_s']:.2f} | {r['decode10_bytes_read']:,} |"
        )
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--freq", type=int, default=32, help="10 freq^2 + 2 vertices (32: 10,242; 71: 50,412)")
    ap.add_argument("--frames", type=int, nargs="+", default=[250, 500, 1000])
    ap.add_argument("--fragment-frames", type=int, default=None)
    ap.add_argument("--kg", type=float, default=0.2, help="target KG percent (0: use --quality)")
    ap.add_argument("--quality", type=float, default=11.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.fragment_frames is None:
        from meshlab_motion.codec import DEFAULT_FRAGMENT_FRAMES

        args.fragment_frames = DEFAULT_FRAGMENT_FRAMES
    if args.child:
        print(json.dumps(child(args)))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "memory.json"
    runs = json.loads(store.read_text())["runs"] if store.exists() else []
    for F in args.frames:
        cmd = [sys.executable, __file__, "--child", "--freq", str(args.freq), "--frames", str(F)]
        cmd += [
            "--fragment-frames",
            str(args.fragment_frames),
            "--kg",
            str(args.kg),
            "--quality",
            str(args.quality),
        ]
        if args.workers:
            cmd += ["--workers", str(args.workers)]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        r = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if r.returncode != 0:
            print(r.stderr, file=sys.stderr)
            return 1
        res = json.loads(r.stdout.strip().splitlines()[-1])
        res["command"] = " ".join(["benchmarks/memory.py", *cmd[3:]])
        print(
            f"{res['vertices']} vertices x {F} frames: {res['encode_s']:.0f} s, "
            f"peak RSS {res['peak_rss_mb']:.0f} MB (workers {res['peak_rss_workers_mb']:.0f} MB), "
            f"{res['bpvf']:.4f} bpvf, KG {res['kg']:.4f}, "
            f"10 frames decoded in {res['decode10_s']:.2f} s",
            flush=True,
        )
        runs = [
            x
            for x in runs
            if not (
                x["vertices"] == res["vertices"]
                and x["frames"] == F
                and x["workers"] == res["workers"]
                and x["fragment_frames"] == res["fragment_frames"]
                and x["rate"] == res["rate"]
            )
        ]
        runs.append(res)
        store.write_text(json.dumps({"runs": runs}, indent=1))
        (args.out / "memory.md").write_text(markdown(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
