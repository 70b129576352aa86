"""``meshlab-motion validate INPUT...`` and ``meshlab-motion clean INPUT... -o OUTDIR``.

``validate`` loads the frame set, checks it (shared connectivity, finite coordinates, face indices,
triangles only) and prints frames, vertices, faces, bounding box and what cleaning would change;
``--json`` prints the same as JSON. ``clean`` applies the cleaning and writes one OBJ per frame with
the input's file names (``.off``/``.ply`` become ``.obj``).
"""

from __future__ import annotations

import json
import os
import sys

from .args import add_input_arguments  # the same INPUT, --frames, --max-vertices, --prim, --topology


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="check a frame set and print what cleaning would change",
        description=__doc__.split("\n\n")[1],
    )
    add_input_arguments(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run_validate)

    c = subparsers.add_parser(
        "clean", help="clean a frame set identically in every frame and write OBJ frames"
    )
    add_input_arguments(c)
    c.add_argument(
        "-o", "--output", required=True, metavar="OUTPUT",
        help="output folder (OBJ frames) or one file (.usdc, .pc2, .glb, .abc, ...)",
    )
    c.add_argument("--overwrite", action="store_true", help="allow a non-empty output folder")
    c.add_argument(
        "--precision",
        type=int,
        default=None,
        metavar="DIGITS",
        help="significant digits of written coordinates (default 17: exact)",
    )
    c.set_defaults(func=run_clean)


def _source(args):
    return args.inputs[0] if len(args.inputs) == 1 else list(args.inputs)


def format_summary(s: dict) -> str:
    """The human-readable form of ``summary.sequence_summary``."""
    c = s["cleaning"]
    lo = ", ".join(f"{x:.6g}" for x in s["bbox"]["min"])
    hi = ", ".join(f"{x:.6g}" for x in s["bbox"]["max"])
    names = s["frame_order"]
    order = ", ".join(names[:4]) + (f", ..., {names[-1]}" if len(names) > 4 else "")
    lines = [
        f"frames:   {s['frames']}  ({order})",
        f"vertices: {s['vertices']}",
        f"faces:    {s['faces']}",
        f"bbox:     min ({lo})  max ({hi})  diagonal {s['bbox']['diagonal']:.6g}",
        "cleaning: "
        + ", ".join(
            f"{c[k]} {k.replace('_', ' ')}"
            for k in ("merged_vertices", "unreferenced_vertices", "degenerate_faces", "duplicate_faces")
        ),
    ]
    for g in c["merged_groups"][:10]:
        lines.append(f"          coincide in every frame (merged): vertices {', '.join(map(str, g))}")
    if c["n_merged_groups"] > 10:
        lines.append(f"          ... {c['n_merged_groups'] - 10} more merged groups")
    if c["coincide_in_frame1_only"]:
        lines.append(
            f"          {c['coincide_in_frame1_only']} vertices coincide in frame 1 but separate later "
            "(kept apart)"
        )
    lines.append(f"after cleaning: {c['vertices_after']} vertices, {c['faces_after']} faces")
    t = s.get("topology")
    if t:
        lines.append(
            f"topology: {t['connected_components']} component(s), {t['boundary_edges']} boundary edges, "
            f"{t['non_manifold_edges']} non-manifold edges, "
            f"{t['non_manifold_vertices']} non-manifold vertices"
        )
    return "\n".join(lines)


def _emit(text: str) -> None:
    """Print ``text``; a closed pipe (``validate --json | head``) is not an error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail too


def run_validate(args) -> int:
    from .. import exchange, summary
    from .args import format_options, load_options

    if format_options(args):  # one-file formats' options (--prim, --topology)
        anim = exchange.load_sequence(_source(args), **load_options(args))
        summary = summary.sequence_summary(anim, _source(args))
    else:
        summary = summary.read_sequence_summary(
            _source(args), frames=args.frames, max_vertices=args.max_vertices
        )
    _emit(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def run_clean(args) -> int:
    from .. import exchange
    from ..exchange.write import write_sequence
    from .args import check_sequence_output, format_options, input_paths, load_options

    source = _source(args)
    paths = input_paths(source, format_options(args))
    # refuse a bad output before the (possibly long) load
    check_sequence_output(args.output, inputs=paths, overwrite=args.overwrite)
    anim = exchange.load_sequence(source, **load_options(args))
    written = write_sequence(
        args.output, anim, layout="cleaned", overwrite=args.overwrite, inputs=paths, precision=args.precision
    )
    c = anim.cleaning.counts
    print("cleaned: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c.items()))
    what = f"{len(written)} files" if len(written) != 1 else "1 file"
    print(
        f"wrote {anim.n_frames} frames ({anim.n_vertices} vertices, {anim.n_faces} faces) "
        f"to {args.output} ({what})"
    )
    return 0
