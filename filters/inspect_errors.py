"""Inspect where a compression hurts: error heatmap images (original | reconstruction), the per-frame KG
error plot, and MeshLab's own Hausdorff distance between original and reconstruction as a cross-check.

    python filters/inspect_errors.py INPUT... -o OUTDIR [-r RECONSTRUCTION] [--field error] [--gif]
        [--frames SEL] [--size 800x400] [--prim PATH] [--topology MESH] [method options]

RECONSTRUCTION is a folder of reconstructed frames or an .mmc file; without it the method runs with the
method options (-S, -K, --factor, ... as in `meshlab-motion compress`). OUTDIR (never an input's
folder; empty unless --overwrite) receives <field>/<frame>.png (one heatmap per frame on a fixed colour
scale), per_frame_kg.png, <field>.gif with --gif, and errors.json: overall and per-frame KG error, the
scale, and per frame MeshLab's "Hausdorff Distance" from the reconstruction's vertices to the original
surface (a pymeshlab MeshSet of both, meshlab_motion.meshset), whose maximum never exceeds our
largest vertex error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    from meshlab_motion.cli.args import add_method_arguments, filter_parser
    from meshlab_motion.fields import FIELD_NAMES

    p = filter_parser("inspect_errors.py", __doc__)
    p.add_argument(
        "-r",
        "--reconstruction",
        default=None,
        metavar="RECONSTRUCTION",
        help="folder of reconstructed frames or .mmc file (default: run the method)",
    )
    p.add_argument("--field", choices=FIELD_NAMES, default="error", help="field shown (default error)")
    p.add_argument("--size", default="800x400", help="3-D view size WxH (default 800x400)")
    p.add_argument("--gif", action="store_true", help="also write OUTDIR/<field>.gif")
    p.add_argument("--fps", type=float, default=12.0, help="GIF frames per second (default 12)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty OUTDIR")
    add_method_arguments(p)
    return p


def meshlab_hausdorff(ins) -> list[dict]:
    """Per frame, MeshLab's Hausdorff distance from the reconstruction's vertices to the original."""
    from meshlab_motion import meshset

    out = []
    for k in range(ins.anim.n_frames):
        ms = meshset.meshset_from_animation(ins.anim, polygons=False, layers=[k])
        rec = meshset.meshset_from_animation(ins.anim, ins.reconstructed, polygons=False, layers=[k])
        ms.add_mesh(rec.current_mesh(), "reconstruction")
        d = ms.get_hausdorff_distance(
            sampledmesh=1,
            targetmesh=0,
            samplevert=True,
            sampleface=False,
            samplenum=rec.current_mesh().vertex_number(),
        )
        out.append({"max": float(d["max"]), "mean": float(d["mean"]), "rms": float(d["RMS"])})
    return out


def run(args) -> int:
    import numpy as np

    from meshlab_motion.cli.args import format_options, input_paths, input_source, params_from_args
    from meshlab_motion.errors import ParameterError
    from meshlab_motion.exchange import check_outputs, input_files, write_json
    from meshlab_motion.fields import inspect_sequence
    from meshlab_motion.vis.plots import per_frame_kg_plot
    from meshlab_motion.vis.render import RenderStats, render_field, write_images

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ParameterError(f"--size must look like 800x400, got {args.size!r}") from None
    source = input_source(args)
    inputs = input_paths(source, format_options(args)) + input_files(args.reconstruction)
    (out,) = check_outputs(folders=[args.output], inputs=inputs, overwrite=args.overwrite)  # before any work
    params = params_from_args(args)
    ins = inspect_sequence(
        source, args.reconstruction, params=params, frames=args.frames, **format_options(args)
    )
    scale = ins.scales[args.field]
    stats = RenderStats()
    images = render_field(
        ins.anim.frames,
        ins.reconstructed,
        ins.anim.faces,
        ins.fields[args.field],
        scale,
        names=ins.anim.names,
        per_frame_kg=ins.per_frame_kg,
        width=width,
        height=height,
        progress=True,
        stats=stats,
    )
    hausdorff = meshlab_hausdorff(ins)
    write_images(images, out / args.field, names=ins.anim.names)
    if args.gif:
        write_images(images, out / f"{args.field}.gif", fps=args.fps)
    title = (
        f"{Path(str(source if isinstance(source, str) else source[0])).name}: KG error {ins.kg_error:.3f} %"
    )
    per_frame_kg_plot(ins.per_frame_kg, ins.analysis.frame_labels, out / "per_frame_kg.png", title=title)
    ours = np.linalg.norm(ins.anim.frames - ins.reconstructed, axis=-1).max(axis=1)
    write_json(
        out / "errors.json",
        {
            "input": str(source),
            "reconstruction": ins.source,
            "kg_error": ins.kg_error,
            "per_frame_kg": ins.per_frame_kg.tolist(),
            "field": args.field,
            "scale": {"lo": scale.lo, "hi": scale.hi, "kind": scale.kind},
            "frame_labels": [int(x) for x in ins.analysis.frame_labels],
            "max_vertex_error": ours.tolist(),
            "meshlab_hausdorff": hausdorff,
            "render": {
                "frames": stats.frames,
                "seconds": round(stats.seconds, 3),
                "attempts": stats.attempts,
            },
        },
    )
    worst = int(ins.per_frame_kg.argmax())
    print(
        f"KG error {ins.kg_error:.4f} % (worst frame {worst + 1}: {ins.per_frame_kg[worst]:.4f} %); MeshLab "
        f"Hausdorff max {max(h['max'] for h in hausdorff):.4g} (largest vertex error {ours.max():.4g}); "
        f"{stats.frames} heatmaps in {out / args.field} ({stats.fps:.1f} fps), "
        f"plot {out / 'per_frame_kg.png'}"
    )
    return 0


def main(argv=None) -> int:
    from meshlab_motion.cli.args import run_script

    return run_script("inspect_errors", parser(), run, argv)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
    sys.exit(main())
