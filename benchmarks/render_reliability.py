"""Reliability and speed of the headless renderer: the same rendering N times, each in a fresh worker.

    .venv/bin/python benchmarks/render_reliability.py ../shared/data/horse-gallop --runs 20 \
        --json benchmarks/results/render_reliability.json

The reconstruction is computed once with the method's default parameters; every run then renders the
error heatmap of every frame (original | reconstruction, overlays included) through
``render.render_field``: a new Xvfb server (when DISPLAY is unset) and a new open3d worker process,
under the watchdog. Before each run pymeshlab processes a frame in this (parent) process, the
condition under which open3d's OffscreenRenderer stalled. Reported per run: success, attempts (2 means
the watchdog restarted the worker once), seconds, start-up seconds (launch to first frame), frames per
second with and without start-up, and whether the images equal those of run 1 (max abs difference).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("input", help="folder of OBJ frames (e.g. ../shared/data/horse-gallop)")
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--size", default="800x400", help="3-D view WxH (default 800x400)")
    p.add_argument("--frames", default=None, help="frame selection (default all)")
    p.add_argument("--timeout", type=float, default=15.0, help="watchdog seconds per frame")
    p.add_argument("--no-pymeshlab", action="store_true", help="skip the pymeshlab work between runs")
    p.add_argument("--backend", choices=("auto", "xvfb", "egl"), default="auto",
                   help="auto: private Xvfb when DISPLAY is unset (the default path); xvfb: always a "
                        "private Xvfb; egl: no X server at all (open3d's EGL offscreen fallback)")
    p.add_argument("--json", default=None, help="write the per-run results here")
    args = p.parse_args(argv)

    from meshlab_motion import exchange, method
    from meshlab_motion.errors import RenderError
    from meshlab_motion.pipeline import inspect as inspect_sequence
    from meshlab_motion.vis.render import RenderStats, render_field

    w, h = (int(x) for x in args.size.split("x"))
    use_xvfb = {"auto": None, "xvfb": True, "egl": False}[args.backend]
    if args.backend == "egl":
        import os

        os.environ.pop("DISPLAY", None)
    ins = inspect_sequence(args.input, params=method.Params(), frames=args.frames)
    first_path = sorted(exchange.resolve_frame_paths(args.input))[0]
    runs, reference = [], None
    for k in range(args.runs):
        if not args.no_pymeshlab:
            import pymeshlab

            ms = pymeshlab.MeshSet()
            ms.load_new_mesh(str(first_path))
            ms.compute_selection_by_small_disconnected_components_per_face()
            ms.meshing_remove_duplicate_vertices()
        stats = RenderStats()
        t = time.perf_counter()
        row = {"run": k + 1}
        try:
            images = render_field(
                ins.anim.frames, ins.reconstructed, ins.anim.faces, ins.fields["error"], ins.scales["error"],
                names=ins.anim.names, per_frame_kg=ins.per_frame_kg, width=w, height=h, stats=stats,
                frame_timeout=args.timeout, use_xvfb=use_xvfb,
            )
            row.update(ok=True, blank=bool(images.min() == images.max()))
            if reference is None:
                reference = images
            diff = np.abs(images.astype(np.int16) - reference.astype(np.int16))
            row.update(identical=bool(diff.max() == 0), max_abs_diff=int(diff.max()),
                       differing_pixels=int((diff.max(axis=-1) > 0).sum()))
        except RenderError as exc:
            row.update(ok=False, error=str(exc))
        row.update(displays=stats.displays, attempts=stats.attempts,
                   seconds=round(time.perf_counter() - t, 3),
                   startup=round(stats.startup, 3), frames=stats.frames,
                   fps=round(stats.fps, 2), drawing_fps=round(stats.drawing_fps, 2))
        runs.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    ok = [r for r in runs if r["ok"]]
    summary = {
        "input": str(args.input), "frames": ins.anim.n_frames, "vertices_per_copy": ins.anim.n_vertices,
        "size": args.size, "backend": args.backend, "runs": args.runs, "succeeded": len(ok),
        "succeeded_first_attempt": sum(r["attempts"] == 1 for r in ok),
        "identical_to_run_1": sum(r.get("identical", False) for r in ok),
        "median_seconds": float(np.median([r["seconds"] for r in ok])) if ok else None,
        "median_startup": float(np.median([r["startup"] for r in ok])) if ok else None,
        "median_fps": float(np.median([r["fps"] for r in ok])) if ok else None,
        "median_drawing_fps": float(np.median([r["drawing_fps"] for r in ok])) if ok else None,
        "max_seconds": max(r["seconds"] for r in runs),
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"summary": summary, "runs": runs}, indent=2) + "\n")
    return 0 if len(ok) == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
