"""``meshlab-motion validate INPUT...`` and ``meshlab-motion clean INPUT... -o OUTDIR``.

``validate`` loads the frame set, checks it (shared connectivity, finite coordinates, face indices) and
prints frames, vertices, polygons by size, attributes, bounding box, what cleaning would change and what
the loader repaired or ignored; ``--json`` prints the same as JSON. ``clean`` applies the cleaning and
writes one OBJ per frame with the input's file names (``.off``/``.ply`` become ``.obj``), polygons, UVs,
normals, groups and materials.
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


_SIZE_NAMES = {3: "triangle", 4: "quad"}


def _polygon_line(by_size: dict) -> str:
    """``"120 triangles, 3800 quads, 2 5-gons"``."""
    parts = [f"{n} {_SIZE_NAMES.get(int(k), f'{k}-gon')}{'s' if n != 1 else ''}" for k, n in by_size.items()]
    return ", ".join(parts)


def _attribute_lines(p: dict) -> list[str]:
    """The attributes part of ``format_summary``."""
    out = []
    if p["uv"]:
        u = p["uv"]
        out.append(
            f"{u['values']} texture coordinates on {u['corners_with']} corners, {u['islands']} UV island(s)"
        )
    if p["normals"]:
        nrm = p["normals"]
        vary = ", moving with the mesh (recomputed when written)" if nrm["vary_between_frames"] else ""
        rules = nrm.get("rules") or {}
        if set(rules) - {"corner angle"}:  # custom ones: say how they are rebuilt, and that clean keeps them
            how = ", ".join(f"{c} by {name}" for name, c in rules.items())
            kept = "; every frame's values kept for unmoved output" if nrm.get("kept_per_frame") else ""
            vary = f", rebuilt from moved positions: {how}{kept}"
        out.append(f"{nrm['values']} normals on {nrm['corners_with']} corners{vary}")
    if p["colors"]:
        out.append("vertex colours (" + ("RGBA" if p["colors"] == 4 else "RGB") + ")")
    for key, what in (("materials", "materials"), ("objects", "objects"), ("groups", "groups"),
                      ("smoothing", "smoothing groups")):
        if p[key]:
            shown = ", ".join(p[key][:6]) + (f", ... ({len(p[key])})" if len(p[key]) > 6 else "")
            out.append(f"{what}: {shown}")
    m = p["mtllib"]
    if m["names"]:
        out.append(
            f"material libraries: {len(m['names'])} named by {m['frames_with']} frames, {len(m['read'])} read"
        )
    return out


def format_summary(s: dict) -> str:
    """The human-readable form of ``summary.sequence_summary``."""
    c = s["cleaning"]
    lo = ", ".join(f"{x:.6g}" for x in s["bbox"]["min"])
    hi = ", ".join(f"{x:.6g}" for x in s["bbox"]["max"])
    names = s["frame_order"]
    order = ", ".join(names[:4]) + (f", ..., {names[-1]}" if len(names) > 4 else "")
    p = s.get("polygons")
    lines = [
        f"frames:   {s['frames']}  ({order})",
        f"vertices: {s['vertices']}",
    ]
    if p and set(p["by_size"]) != {"3"}:
        lines.append(
            f"faces:    {s['polygon_count']} polygons ({_polygon_line(p['by_size'])}); "
            f"{s['faces']} triangles in the fixed triangulation"
        )
    else:
        lines.append(f"faces:    {s['faces']}")
    for gap in s.get("frame_number_gaps", []):
        lines.append(f"          frame numbers jump from {gap[0]} to {gap[1]}")
    if p:
        attrs = _attribute_lines(p)
        if attrs:
            lines.append("carries:  " + attrs[0])
            lines += ["          " + a for a in attrs[1:]]
    lines += [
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
    kind = "faces" if not p or set(p["by_size"]) == {"3"} else "triangles"
    lines.append(f"after cleaning: {c['vertices_after']} vertices, {c['faces_after']} {kind}")
    t = s.get("topology")
    if t:
        lines.append(
            f"topology: {t['connected_components']} component(s), {t['boundary_edges']} boundary edges, "
            f"{t['non_manifold_edges']} non-manifold edges, "
            f"{t['non_manifold_vertices']} non-manifold vertices"
        )
    for notice in s.get("notices", []):
        lines.append(f"notice:   {notice}")
    st = s.get("statements", {})
    for key, what in (("unknown_statements", "ignored"), ("dropped_statements", "dropped (not polygons)")):
        if st.get(key):
            counts = ", ".join(f"{kw} ({n})" for kw, n in st[key].items())
            lines.append(f"statements {what}: {counts}")
    return "\n".join(lines)


def _emit(text: str) -> None:
    """Print ``text``; a closed pipe (``validate --json | head``) is not an error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail too


def _notices_in_report() -> None:
    """validate and clean print the loader's notices in their report: not again as warnings."""
    import warnings

    from ..errors import LoadNotice

    warnings.simplefilter("ignore", LoadNotice)


def run_validate(args) -> int:
    from .. import exchange, summary
    from .args import format_options, load_options

    _notices_in_report()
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
    from .. import clean, pipeline
    from .args import load_options

    _notices_in_report()
    res = pipeline.clean(_source(args), args.output, load_options=load_options(args),
                         precision=args.precision, overwrite=args.overwrite)
    anim, written = res.anim, res.written
    for notice in anim.notices:
        print(f"notice: {notice}")
    c = anim.cleaning.counts
    n_frames = sum(1 for p in written if p.suffix.lower() == ".obj")
    extra = len(written) - n_frames
    libs = f" and {extra} material librar{'y' if extra == 1 else 'ies'}" if extra else ""
    print("cleaned: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c.items()))
    surface = anim.polygons
    if surface.is_triangles:
        shape = f"{anim.n_vertices} vertices, {anim.n_faces} faces"
    else:
        shape = f"{anim.n_vertices} vertices, {clean.cleaned_surface(anim).n_polygons} polygons"
    what = f"{len(written)} files" if len(written) != 1 else "1 file"
    print(f"wrote {anim.n_frames} frames ({shape}){libs} to {args.output} ({what})")
    return 0
