"""Inspect where a compression hurts: error heatmap images (original | reconstruction), the per-frame KG
error plot, and MeshLab's own Hausdorff distance between original and reconstruction as a cross-check.

    python filters/inspect_errors.py INPUT [RECONSTRUCTION] -o OUTDIR [--field error] [--gif]
        [--frames SEL] [--size 800x400] [--prim PATH] [--topology MESH] [method options]

RECONSTRUCTION is a folder of reconstructed frames or an .mmc file; without it the method runs with the
method options (-S, -K, --factor, ... as in `meshlab-motion compress`). OUTDIR (never an input's
folder; empty unless --overwrite) receives <field>/<frame>.png (one heatmap per frame on a fixed colour
scale), per_frame_kg.png, <field>.gif with --gif, and errors.json: overall and per-frame KG error, the
scale, and per frame MeshLab's "Hausdorff Distance" from the reconstruction's vertices to the original
surface (a pymeshlab MeshSet of both, meshlab_motion.meshset), whose maximum never exceeds our
largest vertex error. The job is meshlab_motion.pipeline.inspect_errors; this script parses and prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    from meshlab_motion.cli.args import add_method_arguments, filter_parser
    from meshlab_motion.fields import FIELD_NAMES

    p = filter_parser("inspect_errors.py", __doc__, reconstruction=True)  # INPUT [RECONSTRUCTION]
    p.add_argument("--field", choices=FIELD_NAMES, default="error", help="field shown (default error)")
    p.add_argument("--size", default="800x400", help="3-D view size WxH (default 800x400)")
    p.add_argument("--gif", action="store_true", help="also write OUTDIR/<field>.gif")
    p.add_argument("--fps", type=float, default=12.0, help="GIF frames per second (default 12)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty OUTDIR")
    add_method_arguments(p)
    return p


def run(args) -> int:
    from meshlab_motion import pipeline
    from meshlab_motion.cli.args import format_options, input_source, params_from_args
    from meshlab_motion.errors import ParameterError

    try:
        size = tuple(int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ParameterError(f"--size must look like 800x400, got {args.size!r}") from None
    res = pipeline.inspect_errors(
        input_source(args), args.output, args.reconstruction, params=params_from_args(args),
        frames=args.frames,
        load_options=format_options(args), field=args.field, size=size, gif=args.gif, fps=args.fps,
        overwrite=args.overwrite,
    )
    rep, stats, out = res.report, res.stats, res.written["images"]
    worst = int(res.inspection.per_frame_kg.argmax())
    print(
        f"KG error {rep['kg_error']:.4f} % (worst frame {worst + 1}: {rep['per_frame_kg'][worst]:.4f} %); "
        f"MeshLab Hausdorff max {max(h['max'] for h in rep['meshlab_hausdorff']):.4g} (largest vertex error "
        f"{max(rep['max_vertex_error']):.4g}); {stats.frames} heatmaps in {out} ({stats.fps:.1f} fps), "
        f"plot {res.written['plot']}"
    )
    return 0


def main(argv=None) -> int:
    from meshlab_motion.cli.args import run_script

    return run_script("inspect_errors", parser(), run, argv)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
    sys.exit(main())
