"""``meshlab-motion decompress anim.mmc -o OUTPUT`` and ``meshlab-motion info anim.mmc``.

``decompress`` rebuilds the frames from the file alone -- an OBJ folder, or one USD, Alembic, glTF or
PC2/MDD file -- with the input's names, vertex order and connectivity; ``--max-bytes N`` / ``--bpvf B``
decode only a prefix of the progressive stream (a coarser animation), ``--frames a:b`` only the frames
a..b-1 (0-based, like Python) and the temporal clusters that hold them. A file cut short (a broken
download) is refused with one line saying the bytes present and expected and what its complete bytes
give; ``--partial`` writes that, with a warning.

``info`` prints the header, the sections with their sizes and CRCs, and the bytes per bit-plane;
``--json`` prints the same as JSON.
"""

from __future__ import annotations

import json
import sys


def run_decompress(args) -> int:
    """``decompress``: ``pipeline.decompress`` with the command line's settings; prints one line."""
    from .. import codec, pipeline
    from .args import FrameProgress

    bar = FrameProgress(enabled=False if args.quiet else None, desc="decoding", unit="fragment")
    try:
        res = pipeline.decompress(
            args.file, args.output, frames=args.frames, max_bytes=args.max_bytes, bpvf=args.bpvf,
            overwrite=args.overwrite, partial=args.partial, fragment_progress=bar,
        )
    finally:
        bar.close()
    if not args.quiet:
        dec, h = res.decoded, res.decoded.header
        planes = [p for p in dec.planes_decoded if p is not None]
        read = getattr(dec, "bytes_read", res.file_bytes)
        read_note = f"; read {read} bytes" if read < res.file_bytes else ""
        print(
            f"{args.file}: decoded {res.n_frames} of {h.n_frames} frames from {dec.bytes_used} of "
            f"{res.file_bytes} bytes ({codec.bpvf(dec.bytes_used, h.n_frames, h.n_original):.3f} bpvf"
            f"{read_note}), bit-planes {min(planes)}-{max(planes)} "
            f"of {dec.n_planes}"
            f"{'' if dec.complete else ' (file cut short)' if dec.damage else ' (progressive prefix)'}; "
            f"wrote {args.output} in {res.seconds:.2f} s"
        )
    return 0


def format_info(info: dict) -> str:
    h = info["header"]
    lines = [
        f"meshlab-motion file, format version {info['format_version']}: {info['bytes']} bytes, "
        f"{info['bpvf']:.4f} bpvf",
        f"  frames {h['n_frames']}, vertices {h['n_vertices']} (input {h['n_original']}), "
        f"faces {h['n_faces']} "
        f"(input {h['n_original_faces']}), "
        + (
            f"temporal clusters {h['n_clusters']}"
            if "n_clusters" in h
            else f"fragments {h['n_fragments']}, segmentations {h['n_segmentations']}, shapes {h['n_shapes']}"
        ),
        (
            f"  step {h['step']:.6g}, rounding {h['rounding']:.4g}, bias {h['bias']:.4g}, "
            f"bit-planes {h['n_planes']}, "
            f"temporal transform {h['temporal']}, basis {h['basis']}, coder {h['coder']}"
            if "step" in h
            else f"  basis {h['basis']}, coder {h['coder']}, longest fragment {h['max_fragment']} frames"
            + (
                f", shapes 1.. in the {'cotangent' if h.get('flags', 0) & 8 else 'edge-length'} bases"
                " of shape 0"
                if h.get("flags", 0) & 1
                else ""
            )
        ),
        "  sections:",
    ]
    for s in info["sections"]:
        lines.append(
            f"    {s['name']:<13} offset {s['offset']:>9}  length {s['length']:>9}  crc32 {s['crc32']}"
            + ("  TRUNCATED" if s["truncated"] else "")
        )
    if "plane_bytes" in info:
        lines.append(
            "  coefficient bytes per bit-plane (top first): " + " ".join(map(str, info["plane_bytes"]))
        )
    c = info.get("connectivity")
    if c:
        order = "the input's order" if c["face_order"] == "input" else "the decoder's traversal order"
        lines.append(f"  connectivity: mode {c['mode']}, {c['bytes']} bytes, faces in {order}")
    a = info.get("attributes")
    if a and not a["empty"]:
        parts = ", ".join(f"{k} {v}" for k, v in a["bytes"].items() if v)
        sizes = " ".join(f"{k}:{n}" for k, n in a["polygon_sizes"].items())
        lines.append(f"  attributes: {a['total']} bytes ({parts}); polygons by corners {sizes}")
    if info.get("fragments"):
        lines.append(
            f"  fragments: {len(info['fragments'])}" + ("  (file cut short)" if info.get("truncated") else "")
        )
        for f in info["fragments"]:
            a, b = f["frames"]
            lines.append(
                f"    {f['index']:>4}  frames {a:>6}..{b - 1:<6} {f['bytes']:>9} bytes  "
                f"{f['bpvf']:8.4f} bpvf  step {f['step']:.4g}  planes {f['planes']}"
                + ("  rows 1.. in edge-length bases" if f.get("geometry") == "edge_length" else "")
            )
    return "\n".join(lines)


def run_info(args) -> int:
    from .. import codec
    from ..pipeline import mmc_path

    info = codec.file_info(mmc_path(args.file))
    try:
        if args.json:
            json.dump(info, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            print(format_info(info))
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. `meshlab-motion info f.mmc | head -1`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def register(subparsers) -> None:
    doc, info_doc = __doc__.split("\n\n")[1:3]
    p = subparsers.add_parser(
        "decompress", help="rebuild the frames of an .mmc file (OBJ folder or a one-file cache)",
        description=doc,
    )
    p.add_argument("file", metavar="FILE", help="an .mmc file written by compress -o")
    p.add_argument(
        "-o", "--output", required=True, metavar="OUTPUT",
        help="a folder for OBJ frames, or one file: .usd/.usda/.usdc, .abc, .glb/.gltf, .pc2/.mdd "
             "(`meshlab-motion formats`)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--max-bytes", type=int, default=None, metavar="N", help="decode only the first N bytes")
    g.add_argument(
        "--bpvf", type=float, default=None, metavar="B", help="decode only B bits per vertex per frame"
    )
    p.add_argument("--frames", default=None, metavar="a:b", help="decode frames a..b-1 only (0-based)")
    p.add_argument(
        "--partial",
        action="store_true",
        help="a file cut short (a broken download): write what its complete bytes give (the frames "
        "before the cut, the cut fragment from its whole bit-planes) with a warning, instead of refusing it",
    )
    p.add_argument("--overwrite", action="store_true", help="allow a non-empty output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=run_decompress)

    q = subparsers.add_parser(
        "info", help="print the header and sections of an .mmc file", description=info_doc.strip()
    )
    q.add_argument("file", metavar="FILE", help="an .mmc file")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=run_info)
