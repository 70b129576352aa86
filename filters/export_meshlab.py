"""Export quality-annotated meshes for MeshLab: per field, a MeshLab project whose layers are the frames,
each with the field as vertex quality and colours from MeshLab's own "Colorize by vertex Quality" on one
fixed scale for the whole sequence, plus filter scripts that recolour from quality.

    python filters/export_meshlab.py INPUT [RECONSTRUCTION] -o OUTDIR [--fields error,torsion]
        [--geometry original|reconstructed] [--frames SEL] [--prim PATH] [--topology MESH]
        [--overwrite] [method options]

The sequence and its fields (meshlab_motion.pipeline.inspect: the method runs with the method
options unless RECONSTRUCTION, a folder of frames or an .mmc file, is given) go to a pymeshlab MeshSet
per field (meshlab_motion.meshset.meshset_from_animation), in the input's vertex order and polygons;
MeshLab colours each layer (compute_color_from_scalar_per_vertex with the field's fixed scale) and the
set is saved as OUTDIR/<field>.mlp with OUTDIR/<field>/<frame>.ply. Also written:
OUTDIR/recolor_<field>.mlx (the same filter with that scale, to re-apply in MeshLab),
OUTDIR/recolor_by_quality.mlx (MeshLab's automatic range) and OUTDIR/all_fields/<frame>.ply (every
field as an extra vertex property, quality = error). Open OUTDIR/error.mlp in MeshLab, or in pymeshlab
with MeshSet.load_project. The job is meshlab_motion.pipeline.export_meshlab; this script parses and
prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    from meshlab_motion.cli.args import add_method_arguments, filter_parser
    from meshlab_motion.fields import FIELD_NAMES

    p = filter_parser("export_meshlab.py", __doc__, reconstruction=True)  # INPUT [RECONSTRUCTION]
    p.add_argument("--fields", default=",".join(FIELD_NAMES), help="comma-separated fields (default all)")
    p.add_argument(
        "--geometry",
        choices=("original", "reconstructed"),
        default="original",
        help="positions of the exported meshes (default original)",
    )
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty OUTDIR")
    add_method_arguments(p)
    return p


def run(args) -> int:
    from meshlab_motion import pipeline
    from meshlab_motion.cli.args import format_options, input_source, params_from_args

    res = pipeline.export_meshlab(
        input_source(args), args.output, args.reconstruction, params=params_from_args(args),
        frames=args.frames,
        load_options=format_options(args), fields=[n.strip() for n in args.fields.split(",") if n.strip()],
        geometry=args.geometry, overwrite=args.overwrite,
    )
    rep = res.report
    for name, f in rep["fields"].items():
        print(f"{name:>9}: {rep['frames']} layers in {f['project']}, scale {f['lo']:.4g} .. {f['hi']:.4g}")
    print(f"KG error {rep['kg_error']:.4f} %; every field as PLY properties in {rep['all_fields']}")
    return 0


def main(argv=None) -> int:
    from meshlab_motion.cli.args import run_script

    return run_script("export_meshlab", parser(), run, argv)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
    sys.exit(main())
