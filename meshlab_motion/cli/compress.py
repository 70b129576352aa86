"""``meshlab-motion compress INPUT [-o anim.mmc] [--reconstruct OUT] [--report r.json]``

Runs the motion-aware method (Yang et al. 2019): motion strength -> temporal clusters -> spatial
segments -> per-segment graph Fourier transform. With -o it writes a real compressed file (quantized,
progressive bit-plane coded; rate control with --target-kg, --target-bpvf, --quality or --step) and
reports the error of the decoded file; without -o it zeroes the --factor percent smallest coefficients
in memory (the paper's experiment). --reconstruct writes the reconstructed frames (input names, vertex
order, polygons and attributes; a folder means OBJ frames); --report a JSON report (counts, clusters,
segment sizes, KG error, RMSE, max error, per-frame KG, bytes, seconds per stage) and a per-frame KG
plot beside it.

The work is ``pipeline.compress``; this module parses arguments and prints.
"""

from __future__ import annotations

from .args import (
    FILE_DEFAULTS,
    FrameProgress,
    StageProgress,
    add_input_arguments,
    add_method_arguments,
    add_parallel_arguments,
    add_rate_arguments,
    encode_options,
    input_source,
    load_options,
    params_from_args,
)

__all__ = [
    "add_input_arguments",
    "add_method_arguments",
    "add_rate_arguments",
    "format_summary",
    "params_from_args",
    "register",
    "run_compress",
]


def _ranges(frames: list[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"1-3, 6"`` (1-based)."""
    out, start, prev = [], None, None
    for f in frames:
        if start is None:
            start = prev = f
        elif f == prev + 1:
            prev = f
        else:
            out.append(f"{start + 1}-{prev + 1}" if prev > start else f"{start + 1}")
            start = prev = f
    if start is not None:
        out.append(f"{start + 1}-{prev + 1}" if prev > start else f"{start + 1}")
    return ", ".join(out)


def worst_frame_text(report: dict) -> str:
    """``"worst frame 0.591% (frame 3, 0003.obj; bound 0.6%), "``: the largest per-frame KG, which frame
    (1-based, and its input file), and the per-frame bound in force; empty without per-frame figures."""
    from ..codec.options import FRAME_KG_FACTOR  # as add_rate_arguments: --help imports no codec

    w = report.get("worst_frame")
    if w is None:
        return ""
    where = f"frame {w['frame'] + 1}" + (f", {w['name']}" if w.get("name") else "")
    f = report.get("file") or {}
    bound = f.get("max_frame_kg")
    target = (f.get("options") or {}).get("target_kg")
    if bound is not None:
        where += f"; bound {bound:.4g}%"
    elif target is not None and w["kg"] > FRAME_KG_FACTOR * target:  # how to bound it
        where += f"; --max-frame-kg auto bounds every frame at {FRAME_KG_FACTOR * target:.4g}%"
    return f"worst frame {w['kg']:.4g}% ({where}), "


def format_summary(report: dict, source: str) -> str:
    segs = report["segments"]
    sizes = [s for c in segs for s in c]
    lines = [
        f"{source}: {report['frames']} frames, {report['vertices']} vertices, {report['faces']} faces",
        f"temporal clusters: {len(report['clusters'])}  ("
        + "; ".join(f"frames {_ranges(c)}" for c in report["clusters"])
        + ")",
        f"spatial segments:  {', '.join(str(len(c)) for c in segs)} per cluster "
        f"(sizes {min(sizes)}-{max(sizes)} vertices)",
    ]
    errors = f"KG error {report['kg_error']:.4g}%, " + worst_frame_text(report)
    errors += (
        f"RMSE {report['rmse']:.4g} ({100 * report['rmse_rel']:.3g}% of bbox diagonal), "
        f"max error {100 * report['max_error']:.3g}% of bbox diagonal"
    )
    f = report.get("file")
    if f is None:
        lines.append(f"factor {report['params']['factor']:g}%: {errors}")
    else:
        lines.append(
            f"file {f['path']}: {f['bytes']} bytes, {f['bpvf']:.4g} bpvf (bits per vertex per frame)"
        )
        lines.append(f"decoded file: {errors}")
    return "\n".join(lines)


def face_order_line(report: dict) -> str | None:
    """What the file did with the face order, one line (None when there is nothing to say)."""
    fo = (report.get("file") or {}).get("face_order") or {}
    if fo.get("used") == "any":
        return "face order: the decoder's traversal order (--face-order keep keeps the input's)"
    if fo.get("asked") == "any":
        return f"face order: kept, --face-order any not applied ({fo.get('why')})"
    if fo.get("any_would_be") is not None and fo["any_would_be"] < fo["connectivity_bytes"]:
        return (
            f"face order: kept ({fo['connectivity_bytes']} bytes of connectivity; --face-order any: "
            f"{fo['any_would_be']}, faces in the decoder's order)"
        )
    return None


def block_pricing_line(report: dict) -> str | None:
    """Whether the default fragments or one block was written, with both sizes, one line (None when
    the file was not coded both ways: ``encode.block_worth_pricing``)."""
    bp = (report.get("file") or {}).get("block_pricing") or {}
    if "chosen" not in bp:
        return None
    n = len((report.get("file") or {}).get("fragments") or ())
    kept = "one block" if bp["chosen"] == "one block" else f"the {n} default fragments"
    return (f"fragments: coded both ways, {kept} written ({bp['default_bytes']:,} bytes in default "
            f"fragments, {bp['one_block_bytes']:,} in one block; --fragment-frames N keeps a length)")


def run_compress(args) -> int:
    """``compress``: ``pipeline.compress`` with the command line's settings; prints the summary."""
    from .. import pipeline

    file_mode = getattr(args, "output", None) is not None
    params = params_from_args(args, FILE_DEFAULTS if file_mode else None)  # bad values fail first
    options = encode_options(args, auto_default=True) if file_mode else None
    frames_bar = FrameProgress(enabled=False if args.quiet else None, desc="loading")
    fragments_bar = FrameProgress(enabled=False if args.quiet else None, desc="fragments", unit="fragment")
    bar = StageProgress(
        list(pipeline.STAGES_FILE if file_mode else pipeline.STAGES_METHOD),
        enabled=False if args.quiet else None,
    )
    try:
        res = pipeline.compress(
            input_source(args),
            args.output,
            params=params,
            options=options,
            reconstruct=args.reconstruct,
            report=args.report,
            overwrite=args.overwrite,
            progress=bar,
            load_options=load_options(args),
            load_progress=frames_bar,
            fragment_progress=fragments_bar if file_mode else None,
        )
    finally:
        frames_bar.close()
        fragments_bar.close()
        bar.close()
    if not args.quiet:
        report = res.report
        print(format_summary(report, str(input_source(args))))
        if face_order_line(report):
            print(face_order_line(report))
        choice = (report.get("file") or {}).get("choice")
        if choice is not None:
            print(f"method parameters: {choice['reason']}")
        priced = block_pricing_line(report)
        if priced:
            print(priced)
        motion = (report.get("file") or {}).get("motion")
        if motion is not None:
            print(f"motion compensation: {motion['reason']}")
        outs = []
        if args.reconstruct is not None:
            outs.append(f"wrote {res.anim.n_frames} frames to {args.reconstruct}")
        if args.report is not None:
            outs.append(f"report {args.report}")
        print(("; ".join(outs) + "; " if outs else "") + f"{report['seconds']['total']:.2f} s")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compress",
        help="compress to an .mmc file (-o), or reconstruct at a compression factor in memory",
        description=__doc__.split("\n\n")[1],
    )
    add_input_arguments(p)
    add_method_arguments(p)
    o = p.add_argument_group("outputs")
    o.add_argument(
        "--reconstruct", metavar="OUTDIR", default=None, help="write the reconstructed OBJ frames here"
    )
    o.add_argument(
        "-o", "--output", metavar="FILE.mmc", default=None, help="write the compressed file (see decompress)"
    )
    o.add_argument("--report", metavar="JSON", default=None, help="write the JSON report here")
    add_rate_arguments(p)
    add_parallel_arguments(p)
    o.add_argument(
        "--overwrite", action="store_true", help="allow a non-empty output folder / replace an existing file"
    )
    o.add_argument("-q", "--quiet", action="store_true", help="print nothing (no summary, no progress bar)")
    p.set_defaults(func=run_compress)
