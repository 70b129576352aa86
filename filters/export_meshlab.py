"""Export quality-annotated meshes for MeshLab: per field, a MeshLab project whose layers are the frames,
each with the field as vertex quality and colours from MeshLab's own "Colorize by vertex Quality" on one
fixed scale for the whole sequence, plus filter scripts that recolour from quality.

    python filters/export_meshlab.py INPUT... -o OUTDIR [-r RECONSTRUCTION] [--fields error,torsion]
        [--geometry original|reconstructed] [--frames SEL] [--prim PATH] [--topology MESH]
        [--overwrite] [method options]

The sequence and its fields (meshlab_motion.fields.inspect_sequence: the method runs with the method
options unless RECONSTRUCTION, a folder of frames or an .mmc file, is given) go to a pymeshlab MeshSet
per field (meshlab_motion.meshset.meshset_from_animation), in the input's vertex order and polygons;
MeshLab colours each layer (compute_color_from_scalar_per_vertex with the field's fixed scale) and the
set is saved as OUTDIR/<field>.mlp with OUTDIR/<field>/<frame>.ply. Also written:
OUTDIR/recolor_<field>.mlx (the same filter with that scale, to re-apply in MeshLab),
OUTDIR/recolor_by_quality.mlx (MeshLab's automatic range) and OUTDIR/all_fields/<frame>.ply (every
field as an extra vertex property, quality = error). Open OUTDIR/error.mlp in MeshLab, or in pymeshlab
with MeshSet.load_project.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    from meshlab_motion.cli.args import add_method_arguments, filter_parser
    from meshlab_motion.fields import FIELD_NAMES

    p = filter_parser("export_meshlab.py", __doc__)
    p.add_argument(
        "-r",
        "--reconstruction",
        default=None,
        metavar="RECONSTRUCTION",
        help="folder of reconstructed frames or .mmc file (default: run the method)",
    )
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
    import numpy as np

    from meshlab_motion import meshset
    from meshlab_motion.annotate import mlx_text
    from meshlab_motion.cli.args import format_options, input_paths, input_source, params_from_args
    from meshlab_motion.errors import ParameterError
    from meshlab_motion.exchange import AtomicFiles, check_outputs, input_files, write_ply
    from meshlab_motion.fields import FIELD_NAMES, inspect_sequence
    from meshlab_motion.sequence import restore_input_field, restore_input_order

    names = [n.strip() for n in args.fields.split(",") if n.strip()]
    if not names or any(n not in FIELD_NAMES for n in names):
        raise ParameterError(f"fields must be among {', '.join(FIELD_NAMES)}, got {args.fields!r}")
    source = input_source(args)
    inputs = input_paths(source, format_options(args)) + input_files(args.reconstruction)
    (out,) = check_outputs(folders=[args.output], inputs=inputs, overwrite=args.overwrite)
    ins = inspect_sequence(
        source, args.reconstruction, params=params_from_args(args), frames=args.frames, **format_options(args)
    )
    anim = ins.anim
    geometry = ins.reconstructed if args.geometry == "reconstructed" else None
    for name in names:  # one MeshSet per field: MeshLab colours it, then it is saved as a project
        ms = meshset.meshset_from_animation(anim, geometry, field=ins.fields[name], scale=ins.scales[name])
        meshset.save_project(ms, out / f"{name}.mlp", layer_folder=name, overwrite=True, inputs=inputs)
        sc = ins.scales[name]
        print(
            f"{name:>9}: {anim.n_frames} layers in {out / (name + '.mlp')}, scale {sc.lo:.4g} .. {sc.hi:.4g}"
        )
    positions = restore_input_order(anim.frames if geometry is None else geometry, anim.cleaning)
    triangles, _ = anim.polygons.triangles()
    restored = {n: restore_input_field(ins.fields[n], anim.cleaning) for n in names}
    main_field = "error" if "error" in names else names[0]
    colors = ins.scales[main_field].colors(restored[main_field])
    with AtomicFiles(out) as files:
        for n in names:
            sc = ins.scales[n]
            files.write(
                f"recolor_{n}.mlx", mlx_text(lo=sc.lo, hi=sc.hi, zero_symmetric=sc.kind == "diverging")
            )
        files.write("recolor_by_quality.mlx", mlx_text())
    for k, frame_name in enumerate(anim.names):
        write_ply(
            out / "all_fields" / f"{Path(frame_name).stem}.ply",
            positions[k],
            triangles,
            quality=restored[main_field][k],
            colors=np.asarray(colors[k]),
            extra={n: restored[n][k] for n in names},
        )
    print(f"KG error {ins.kg_error:.4f} %; every field as PLY properties in {out / 'all_fields'}")
    return 0


def main(argv=None) -> int:
    from meshlab_motion.cli.args import run_script

    return run_script("export_meshlab", parser(), run, argv)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
    sys.exit(main())
