"""Preprocess a messy OBJ frame set: validate it, clean every frame the same way, write the cleaned
sequence and a JSON summary of what was found and changed.

    python filters/preprocess.py INPUT -o OUTDIR [--frames SEL] [--max-vertices K] [--overwrite]

INPUT is a folder (or quoted glob) of frames sharing one connectivity. Cleaning (pymeshlab reading,
merged duplicate vertices, removed unreferenced vertices, degenerate and duplicate faces) is
``meshlab_motion.exchange.load_sequence(..., clean=True)``; OUTDIR receives one OBJ per frame with the
input's file names (``exchange.write_obj_sequence``) and ``summary.json`` (``summary.sequence_summary``).
A frame set that cannot be used (missing frame, connectivity not shared, NaN) is reported in one line,
exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python filters/preprocess.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    p.add_argument("input", metavar="INPUT", help="folder or quoted glob of OBJ frames")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="folder for the cleaned frames")
    p.add_argument("--frames", default=None, metavar="SEL", help="N (first N) or start:stop:step (0-based)")
    p.add_argument("--max-vertices", type=int, default=None, metavar="K", help="keep the first K vertices")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty OUTDIR")
    args = p.parse_args(argv)

    from meshlab_motion import MeshlabMotionError, exchange, summary

    try:
        paths = exchange.resolve_frame_paths(args.input)
        out = exchange.check_output_dir(args.output, inputs=paths, overwrite=args.overwrite)
        anim = exchange.load_sequence(
            args.input, frames=args.frames, max_vertices=args.max_vertices, clean=True
        )
        exchange.write_obj_sequence(
            out, anim.frames, anim.faces, anim.names, overwrite=args.overwrite, inputs=paths
        )
        summary = summary.sequence_summary(anim, args.input)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    except (MeshlabMotionError, OSError) as exc:
        print(f"preprocess: error: {exc}", file=sys.stderr)
        return 2
    c = summary["cleaning"]
    print(
        f"{anim.n_frames} frames, {summary['vertices']} -> {c['vertices_after']} vertices, "
        f"{summary['faces']} -> {c['faces_after']} faces "
        f"(merged {c.get('merged_vertices', 0)}, unreferenced {c.get('unreferenced_vertices', 0)}, "
        f"degenerate {c.get('degenerate_faces', 0)}, duplicate faces {c.get('duplicate_faces', 0)}); "
        f"wrote {Path(out)}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
