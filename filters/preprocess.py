"""Preprocess a messy sequence: load it, clean every frame the same way, cross-check the cleaning with
MeshLab's own filters on frame 1, write the cleaned sequence and a JSON summary.

    python filters/preprocess.py INPUT... -o OUTPUT [--frames SEL] [--max-vertices K]
        [--prim PATH] [--topology MESH] [--precision DIGITS] [--overwrite]

INPUT is a folder, glob or list of frames sharing one connectivity, or one animation file (.usd/.usdc,
.abc, .glb, .pc2/.mdd with --topology). OUTPUT is a folder (one OBJ per frame, the input's names) or
one file whose suffix picks the format (.usdc, .glb, .abc, .pc2, ...). Cleaning is meshlab_motion's
(vertices merged only where they coincide in every frame, degenerate and duplicate faces and
unreferenced vertices removed); the frames also go to a pymeshlab MeshSet
(meshlab_motion.meshset) where MeshLab's "Remove Duplicate Vertices", "Remove Duplicate Faces",
"Remove Zero Area Faces" and "Remove Unreferenced Vertices" run on frame 1: their counts are an upper
bound of ours (MeshLab merges vertices that touch in frame 1 even if they separate later) and are
reported beside them. summary.json goes into the OUTPUT folder (or beside an OUTPUT file, named after
it: clean.usdc.summary.json). A sequence that cannot be used (missing frame, connectivity not shared,
NaN) is reported in one line, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    from meshlab_motion.cli.args import filter_parser

    p = filter_parser(
        "preprocess.py", __doc__, output_metavar="OUTPUT", output_help="folder or one animation file"
    )
    p.add_argument("--precision", type=int, default=None, metavar="DIGITS", help="OBJ significant digits")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty folder / replace a file")
    return p


def run(args) -> int:
    from meshlab_motion import pipeline
    from meshlab_motion.cli.args import input_source, load_options

    res = pipeline.clean(input_source(args), args.output, load_options=load_options(args),
                         precision=args.precision, overwrite=args.overwrite, report=True, meshlab=True)
    report, meshlab = res.report, res.report["meshlab_frame1"]
    c = report["cleaning"]
    print(
        f"{res.anim.n_frames} frames, {report['vertices']} -> {c['vertices_after']} vertices, "
        f"{report['faces']} -> {c['faces_after']} faces (merged {c.get('merged_vertices', 0)}, unreferenced "
        f"{c.get('unreferenced_vertices', 0)}, degenerate {c.get('degenerate_faces', 0)}, duplicate faces "
        f"{c.get('duplicate_faces', 0)}; MeshLab on frame 1: {meshlab['duplicate_vertices']} duplicate "
        f"vertices, {meshlab['duplicate_faces'] + meshlab['zero_area_faces']} faces); "
        f"wrote {res.output}, {res.report_path.name}"
    )
    return 0


def main(argv=None) -> int:
    from meshlab_motion.cli.args import run_script

    return run_script("preprocess", parser(), run, argv)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
    sys.exit(main())
