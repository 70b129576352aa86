"""``meshlab-motion decompress anim.mmc -o OUTDIR`` and ``meshlab-motion info anim.mmc``.

``decompress`` rebuilds the OBJ frames from the file alone, with the input's names, vertex order and
connectivity; ``--max-bytes N`` / ``--bpvf B`` decode only a prefix of the progressive stream (a
coarser animation), ``--frames a:b`` only the frames a..b-1 (0-based, like Python): only the fragments
that hold them are read from disk and decoded. ``info`` prints the header, the sections with their
sizes and CRCs, and the fragments (frames, bytes, bpvf); ``--json`` prints the same as JSON.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import ParameterError


def run_decompress(args) -> int:
    import time

    from .. import codec, exchange
    from ..sequence import restore_input_order

    t0 = time.perf_counter()
    if args.max_bytes is not None and args.bpvf is not None:
        raise ParameterError("give --max-bytes or --bpvf, not both")
    path = Path(args.file)
    if path.is_dir():
        raise ParameterError(f"{args.file}: is a folder, expected an .mmc file")
    exchange.check_output_dir(args.output, inputs=[args.file], overwrite=args.overwrite)
    max_bytes = args.max_bytes
    if args.bpvf is not None and not args.bpvf > 0:
        raise ParameterError(f"--bpvf must be positive, got {args.bpvf}")
    if max_bytes is not None and max_bytes < 0:
        raise ParameterError(f"--max-bytes must be >= 0, got {max_bytes}")
    if max_bytes is not None or args.bpvf is not None:
        info = codec.file_info(path)
        h = info["header"]
        if args.bpvf is not None:
            max_bytes = int(args.bpvf * h["n_frames"] * h["n_original"] / 8)
        first = info["side_info_bytes"]
        if max_bytes < first:
            raise ParameterError(
                f"{args.file}: a prefix of {max_bytes} bytes does not hold the {first} bytes of header and "
                f"side information ({codec.bpvf(first, h['n_frames'], h['n_original']):.3f} bpvf); "
                "ask for more"
            )
    dec = codec.decode_file(path, max_bytes=max_bytes, frames=args.frames)
    anim = dec.animation
    cl = anim.cleaning
    exchange.write_obj_sequence(
        args.output,
        restore_input_order(anim.frames, cl),
        cl.original_faces,
        anim.names,
        overwrite=args.overwrite,
    )
    if not args.quiet:
        used = dec.bytes_used
        h = dec.header
        size = path.stat().st_size
        planes = [p for p in dec.planes_decoded if p is not None]
        print(
            f"{args.file}: decoded {anim.n_frames} of {h.n_frames} frames from {used} of {size} bytes "
            f"({codec.bpvf(used, h.n_frames, h.n_original):.3f} bpvf; read {dec.bytes_read}), "
            f"bit-planes {min(planes)}-{max(planes)} "
            f"of {dec.n_planes}{'' if dec.complete else ' (progressive prefix)'}; wrote {args.output} "
            f"in {time.perf_counter() - t0:.2f} s"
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
    if info.get("fragments"):
        lines.append(
            f"  fragments: {len(info['fragments'])}" + ("  (file cut short)" if info.get("truncated") else "")
        )
        for f in info["fragments"]:
            a, b = f["frames"]
            lines.append(
                f"    {f['index']:>4}  frames {a:>6}..{b - 1:<6} {f['bytes']:>9} bytes  "
                f"{f['bpvf']:8.4f} bpvf  step {f['step']:.4g}  planes {f['planes']}"
            )
    return "\n".join(lines)


def run_info(args) -> int:
    from .. import codec

    if Path(args.file).is_dir():
        raise ParameterError(f"{args.file}: is a folder, expected an .mmc file")
    info = codec.file_info(Path(args.file))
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
    doc = __doc__.split("\n\n")[1]
    p = subparsers.add_parser("decompress", help="rebuild OBJ frames from an .mmc file", description=doc)
    p.add_argument("file", metavar="FILE", help="an .mmc file written by compress -o")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="folder for the OBJ frames")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--max-bytes", type=int, default=None, metavar="N", help="decode only the first N bytes")
    g.add_argument(
        "--bpvf", type=float, default=None, metavar="B", help="decode only B bits per vertex per frame"
    )
    p.add_argument("--frames", default=None, metavar="a:b", help="decode frames a..b-1 only (0-based)")
    p.add_argument("--overwrite", action="store_true", help="allow a non-empty output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=run_decompress)

    q = subparsers.add_parser("info", help="print the header and sections of an .mmc file", description=doc)
    q.add_argument("file", metavar="FILE", help="an .mmc file")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=run_info)
