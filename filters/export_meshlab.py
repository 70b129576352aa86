"""Export quality-annotated meshes for MeshLab: per field, one PLY per frame whose vertex quality is the
field (colours baked with Turbo on one fixed scale), a MeshLab project opening the sequence as layers,
and filter scripts that recolour from quality.

    python filters/export_meshlab.py INPUT [RECONSTRUCTION] -o OUTDIR [--fields error,torsion]
        [--geometry original|reconstructed] [--frames SEL] [--factor 90] [--overwrite]

Writes ``OUTDIR/<field>/<frame>.ply``, ``OUTDIR/<field>.mlp``, ``OUTDIR/recolor_<field>.mlx``,
``OUTDIR/recolor_by_quality.mlx`` and ``OUTDIR/all_fields/<frame>.ply`` (every field as an extra vertex
property), in the input's vertex order and faces (``annotate.annotate_sequence``). Open
``OUTDIR/error.mlp`` in MeshLab, or in pymeshlab with ``MeshSet.load_project``.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from meshlab_motion.fields import FIELD_NAMES

    p = argparse.ArgumentParser(prog="python filters/export_meshlab.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("input", metavar="INPUT", help="folder of the original OBJ frames")
    p.add_argument("reconstruction", metavar="RECONSTRUCTION", nargs="?", default=None,
                   help="folder of reconstructed OBJ frames or .mmc file (default: run the method)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR")
    p.add_argument("--fields", default=",".join(FIELD_NAMES), help="comma-separated fields (default all)")
    p.add_argument("--geometry", choices=("original", "reconstructed"), default="original")
    p.add_argument("--frames", default=None, metavar="SEL", help="N (first N) or start:stop:step (0-based)")
    p.add_argument("--factor", type=float, default=None,
                   help="percent of GFT coefficients zeroed (default 90)")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)

    from meshlab_motion import MeshlabMotionError, ParameterError, exchange, method
    from meshlab_motion.annotate import annotate_sequence
    from meshlab_motion.fields import inspect_sequence

    try:
        names = [n.strip() for n in args.fields.split(",") if n.strip()]
        bad = [n for n in names if n not in FIELD_NAMES]
        if bad or not names:
            raise ParameterError(f"fields must be among {', '.join(FIELD_NAMES)}, got {args.fields!r}")
        exchange.check_output_dir(args.output, inputs=[args.input], overwrite=args.overwrite)
        params = method.Params() if args.factor is None else method.Params(factor=args.factor)
        ins = inspect_sequence(args.input, args.reconstruction, params=params, frames=args.frames)
        summary = annotate_sequence(
            ins.anim, {n: ins.fields[n] for n in names}, args.output, scales=ins.scales,
            geometry=ins.reconstructed if args.geometry == "reconstructed" else None,
            overwrite=args.overwrite, inputs=[args.input], progress=True,
        )
    except (MeshlabMotionError, OSError) as exc:
        print(f"export_meshlab: error: {exc}", file=sys.stderr)
        return 2
    for name, info in summary["fields"].items():
        print(f"{name:>9}: {ins.anim.n_frames} PLY in {args.output}/{info['folder']}/, project "
              f"{info['project']}, scale {info['lo']:.4g} .. {info['hi']:.4g}")
    print(f"KG error {ins.kg_error:.4f} %; all fields as PLY properties in {args.output}/all_fields/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
