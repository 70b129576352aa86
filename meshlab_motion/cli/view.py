"""``meshlab-motion view | render | annotate``: see where a compression hurts.

All three take ``INPUT`` (the original frames) and optionally a reconstruction: a folder of OBJ frames
with the same connectivity, or an ``.mmc`` file. Without one, the reconstruction is computed with the
method's default parameters (or those given by the flags).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..fields import FIELD_NAMES
from ..vis.render import CAMERAS
from .args import add_format_arguments, add_shown_input_arguments, format_options
from .compress import add_method_arguments, params_from_args


def _common(p: argparse.ArgumentParser) -> None:
    add_shown_input_arguments(p)  # INPUT [RECONSTRUCTION] --frames: as filters/ take them
    add_format_arguments(p)  # --prim, --topology: as for compress
    add_method_arguments(p)


def _camera_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", choices=CAMERAS, default="auto",
                   help="fixed: frame the whole trajectory; follow: move with the model (smoothed, constant "
                        "zoom); auto (default): follow when the model travels more than its own size")
    p.add_argument("--view", default="side", metavar="DIR",
                   help="view direction: side (default, the largest face of the model's box), front, top, "
                        "or x,y,z (the camera sits on that side)")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 800x400, got {text!r}") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise argparse.ArgumentTypeError(f"size must be between 16x16 and 8192x8192, got {text!r}")
    return w, h


def _job(args) -> dict:
    """What every job of ``view`` / ``render`` / ``annotate`` takes from the command line."""
    return {"reconstruction": args.reconstruction, "params": params_from_args(args), "frames": args.frames,
            "load_options": format_options(args)}


def _announce(line: str) -> None:
    print(f"meshlab-motion: {line}", file=sys.stderr)


# The library is imported when a command runs, not when the parser is built (as in every command module):
# ``meshlab-motion --help`` and the other commands do not pay for the pipeline, the renderer, the viewer.
def run_render(args) -> int:
    from .. import pipeline

    res = pipeline.render(
        args.input, args.output, **_job(args), field=args.field, show=args.show, size=args.size, fps=args.fps,
        light=not args.flat, camera=args.camera, view=args.view, still=args.still, timeout=args.timeout,
        plot=not args.no_plot, overwrite=args.overwrite, announce=_announce,
    )
    stats = res.stats
    print(f"meshlab-motion: rendered {stats.frames} frames in {stats.seconds:.2f} s ({stats.fps:.1f} fps, "
          f"{stats.attempts} attempt{'s' if stats.attempts > 1 else ''}) -> {args.output}", file=sys.stderr)
    if "plot" in res.written:
        print(f"meshlab-motion: per-frame KG error plot -> {res.written['plot']}", file=sys.stderr)
    return 0


def run_annotate(args) -> int:
    from .. import pipeline

    t = time.perf_counter()
    names = args.fields.split(",") if args.fields else list(FIELD_NAMES)
    res = pipeline.annotate(args.input, args.output, **_job(args), fields=names, geometry=args.geometry,
                            overwrite=args.overwrite, announce=_announce)
    out = Path(args.output)
    print(f"meshlab-motion: wrote {len(names)} fields x {res.inspection.anim.n_frames} frames to {out} in "
          f"{time.perf_counter() - t:.1f} s (open {out / names[0]}.mlp in MeshLab)", file=sys.stderr)
    return 0


def run_view(args) -> int:
    from .. import pipeline
    from ..errors import NoDisplayError
    from ..extras import check
    from ..vis.render import parse_view
    from ..vis.viewer import has_display, no_display_message, view

    if not has_display():  # before any loading: fail in a second, not after the analysis
        raise NoDisplayError(no_display_message())
    view_dir = parse_view(args.view)  # a bad --view fails before the analysis too
    check("open3d", "view")
    job = _job(args)
    _announce(f"analysing {args.input}" + (f" against {args.reconstruction}" if args.reconstruction
                                           else " (computing the reconstruction)"))
    ins = pipeline.inspect(args.input, job["reconstruction"], params=job["params"], frames=job["frames"],
                           load_options=job["load_options"])
    width, height = args.size
    view(ins, field=args.field, show=args.show, fps=args.fps, width=width, height=height,
         exit_after=args.exit_after, screenshot_dir=args.screenshot_dir, camera=args.camera, view=view_dir)
    return 0


def register(subparsers) -> None:
    from ..vis.viewer import keys_help

    fmt = argparse.RawDescriptionHelpFormatter
    v = subparsers.add_parser(
        "view", help="play original and reconstruction in an open3d window with a heatmap",
        description="Play the animation in an open3d window: original and reconstruction side by side or "
                    "toggled, coloured by a per-vertex field on one scale fixed over the sequence.\n"
                    "Needs a display; without one, use `meshlab-motion render`.",
        epilog="keys:\n" + keys_help(), formatter_class=fmt,
    )
    _common(v)
    v.add_argument("--field", choices=FIELD_NAMES, default="error", help="field shown first (default error)")
    v.add_argument("--show", choices=("both", "original", "reconstructed"), default="both")
    v.add_argument("--fps", type=float, default=12.0, help="playback speed (default 12)")
    v.add_argument("--size", type=_size, default=(1280, 640), help="window size WxH (default 1280x640)")
    v.add_argument("--screenshot-dir", default=".", help="where S saves screenshots (default .)")
    _camera_arguments(v)
    v.add_argument("--exit-after", type=int, default=None, metavar="N",
                   help="debug: close after playing N frames, saving a screenshot")
    v.set_defaults(func=run_view)

    r = subparsers.add_parser(
        "render", help="render the heatmap headless to a GIF, an MP4 or PNG frames",
        description="Render original | reconstruction with a per-vertex field as colours, a camera "
                    "framing the whole sequence or following a travelling model (--camera), a colour "
                    "legend and text overlays, with no display "
                    "(a private Xvfb is started when DISPLAY is unset). Also writes the per-frame KG "
                    "error plot named after the output (horse.gif.per_frame_kg.png; inside a folder "
                    "output).", formatter_class=fmt,
    )
    _common(r)
    r.add_argument("-o", "--output", required=True,
                   help="out.gif, out.mp4, a folder for PNG frames, or still.png (one frame, see --still)")
    r.add_argument("--still", type=int, default=None, metavar="N",
                   help="frame written to a .png output (1-based; default the middle frame)")
    r.add_argument("--field", choices=FIELD_NAMES, default="error", help="field to colour by (default error)")
    r.add_argument("--show", choices=("both", "original", "reconstructed"), default="both")
    r.add_argument("--size", type=_size, default=(800, 400), help="3-D view size WxH (default 800x400)")
    r.add_argument("--fps", type=float, default=12.0, help="frames per second of the GIF/MP4 (default 12)")
    r.add_argument("--flat", action="store_true", help="no lighting: the exact field colours")
    _camera_arguments(r)
    r.add_argument("--timeout", type=float, default=15.0,
                   help="watchdog: seconds without a new frame before the renderer is restarted (default 15)")
    r.add_argument("--no-plot", action="store_true", help="do not write the per-frame KG error plot")
    r.add_argument("--overwrite", action="store_true",
                   help="replace an existing output (and its plot) / write into a non-empty folder")
    r.set_defaults(func=run_render)

    a = subparsers.add_parser(
        "annotate", help="write quality-annotated PLY files, MeshLab projects and filter scripts",
        description="For each field, OUTDIR/<field>/<frame>.ply (vertex quality = field, colours baked "
                    "with Turbo on the field's fixed scale) and OUTDIR/<field>.mlp (the sequence as MeshLab "
                    "layers); OUTDIR/recolor_<field>.mlx and recolor_by_quality.mlx (Colorize by vertex "
                    "Quality); OUTDIR/all_fields/<frame>.ply with every field as an extra vertex property; "
                    "per_frame_kg.png and annotate.json. Written in the input's vertex order and faces.",
        formatter_class=fmt,
    )
    _common(a)
    a.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    a.add_argument("--fields", default=None, help=f"comma-separated subset of {','.join(FIELD_NAMES)}")
    a.add_argument("--geometry", choices=("original", "reconstructed"), default="original",
                   help="vertex positions written (default original)")
    a.add_argument("--overwrite", action="store_true", help="write into a non-empty OUTDIR")
    a.set_defaults(func=run_annotate)
