"""Inspect where a compression hurts: render error heatmap images (original | reconstruction) and the
per-frame KG error plot, with no display needed.

    python filters/inspect_errors.py INPUT [RECONSTRUCTION] -o OUTDIR [--field error] [--gif]
        [--frames SEL] [--size 800x400] [--factor 90]

RECONSTRUCTION is a folder of reconstructed OBJ frames or an .mmc file; without it the method runs with
default parameters (``--factor`` etc. change them). OUTDIR receives ``<field>/<frame>.png`` (one heatmap
per frame, fixed colour scale, legend, frame/field/KG error overlays), ``per_frame_kg.png`` (KG error per
frame, temporal clusters shaded), ``<field>.gif`` with ``--gif`` and ``errors.json`` (overall and
per-frame KG error, the scale used). Uses ``fields.inspect_sequence``, ``render.render_field``,
``render.write_images`` and ``plots.per_frame_kg_plot``.
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    from meshlab_motion.fields import FIELD_NAMES

    p = argparse.ArgumentParser(prog="python filters/inspect_errors.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("input", metavar="INPUT", help="folder of the original OBJ frames")
    p.add_argument("reconstruction", metavar="RECONSTRUCTION", nargs="?", default=None,
                   help="folder of reconstructed OBJ frames or .mmc file (default: run the method)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR")
    p.add_argument("--field", choices=FIELD_NAMES, default="error", help="field shown (default error)")
    p.add_argument("--frames", default=None, metavar="SEL", help="N (first N) or start:stop:step (0-based)")
    p.add_argument("--size", default="800x400", help="3-D view size WxH (default 800x400)")
    p.add_argument("--gif", action="store_true", help="also write OUTDIR/<field>.gif")
    p.add_argument("--fps", type=float, default=12.0, help="GIF frames per second (default 12)")
    p.add_argument("--factor", type=float, default=None,
                   help="percent of GFT coefficients zeroed (default 90)")
    args = p.parse_args(argv)

    from pathlib import Path

    from meshlab_motion import MeshlabMotionError, method
    from meshlab_motion.fields import inspect_sequence
    from meshlab_motion.plots import per_frame_kg_plot
    from meshlab_motion.render import RenderStats, render_field, write_images

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size must look like 800x400, got {args.size!r}")
    try:
        params = method.Params() if args.factor is None else method.Params(factor=args.factor)
        ins = inspect_sequence(args.input, args.reconstruction, params=params, frames=args.frames)
        out = Path(args.output)
        scale = ins.scales[args.field]
        stats = RenderStats()
        images = render_field(ins.anim.frames, ins.reconstructed, ins.anim.faces, ins.fields[args.field],
                              scale, names=ins.anim.names, per_frame_kg=ins.per_frame_kg, width=width,
                              height=height, progress=True, stats=stats)
        write_images(images, out / args.field, names=ins.anim.names)
        if args.gif:
            write_images(images, out / f"{args.field}.gif", fps=args.fps)
        per_frame_kg_plot(ins.per_frame_kg, ins.analysis.frame_labels, out / "per_frame_kg.png",
                          title=f"{Path(args.input).name}: KG error {ins.kg_error:.3f} %")
        (out / "errors.json").write_text(json.dumps({
            "input": str(args.input), "reconstruction": ins.source, "kg_error": ins.kg_error,
            "per_frame_kg": ins.per_frame_kg.tolist(), "field": args.field,
            "scale": {"lo": scale.lo, "hi": scale.hi, "kind": scale.kind},
            "frame_labels": [int(x) for x in ins.analysis.frame_labels],
            "render": {"frames": stats.frames, "seconds": round(stats.seconds, 3),
                       "attempts": stats.attempts},
        }, indent=2) + "\n")
    except (MeshlabMotionError, OSError) as exc:
        print(f"inspect_errors: error: {exc}", file=sys.stderr)
        return 2
    worst = int(ins.per_frame_kg.argmax())
    print(f"KG error {ins.kg_error:.4f} % (worst frame {worst + 1}: {ins.per_frame_kg[worst]:.4f} %); "
          f"{stats.frames} heatmaps in {out / args.field} ({stats.fps:.1f} fps), "
          f"plot {out / 'per_frame_kg.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
