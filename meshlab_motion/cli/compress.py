"""``meshlab-motion compress INPUT [-o anim.mmc] [--reconstruct OUTDIR] [--report r.json]``

Runs the motion-aware method (Yang et al. 2019): motion strength -> temporal clusters -> spatial
segments -> per-segment graph Fourier transform. With -o it writes a real compressed file (quantized,
progressive bit-plane coded; rate control with --target-kg, --target-bpvf, --quality or --step) and
reports the error of the decoded file; without -o it zeroes the --factor percent smallest coefficients
in memory (the paper's experiment). --reconstruct writes the reconstructed OBJ frames (input names,
vertex order and connectivity); --report a JSON report (counts, clusters, segment sizes, KG error, RMSE,
max error, per-frame KG, bytes, seconds per stage) and a per-frame KG plot beside it.

The parts are reusable by other sub-commands that add outputs to this one: :func:`add_input_arguments`,
:func:`add_method_arguments`, :func:`params_from_args`, :func:`load_input`, :class:`StageProgress`.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from ..errors import ParameterError

#: ``compress -o`` defaults: the codec's ``RECOMMENDED_PARAMS`` (repeated so ``--help`` imports no codec).
FILE_DEFAULTS = {"clusters": 1, "segments": 1, "max_segment_vertices": 1000}


# --------------------------------------------------------------------------------------------------
# Arguments shared with other commands
# --------------------------------------------------------------------------------------------------
def add_input_arguments(p) -> None:
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="a folder of frames, a glob pattern (quoted), or frame files (natural-sorted)",
    )
    p.add_argument(
        "--frames",
        default=None,
        metavar="SEL",
        help="frame selection: N (the first N) or start:stop:step (0-based, like Python)",
    )
    p.add_argument(
        "--max-vertices",
        type=int,
        default=None,
        metavar="K",
        help="quick trials: keep the first K vertices and the faces entirely among them",
    )


def add_method_arguments(p) -> None:
    """The method's parameters (everything in ``method.Params``)."""
    from ..method import DEFAULT_MAX_SEGMENT_VERTICES, Params

    d = Params()
    g = p.add_argument_group("method")
    g.add_argument(
        "-S",
        "--clusters",
        type=int,
        default=None,
        help=f"temporal clusters (default {d.clusters}; {FILE_DEFAULTS['clusters']} with compress -o)",
    )
    g.add_argument(
        "-K",
        "--segments",
        type=int,
        default=None,
        help=f"spatial segments per cluster (default {d.segments}; "
        f"{FILE_DEFAULTS['segments']} with compress -o)",
    )
    g.add_argument(
        "--alpha", type=float, default=d.alpha, help=f"position weight in [0, 1] (default {d.alpha})"
    )
    g.add_argument(
        "--factor",
        type=float,
        default=d.factor,
        help=f"compression factor: percent of GFT coefficients zeroed, 0-99 (default {d.factor:g})",
    )
    g.add_argument("--seed", type=int, default=d.random_state, help="k-means seed (default 0)")
    g.add_argument(
        "--temporal",
        choices=("contiguous", "kmeans"),
        default="contiguous" if d.contiguous else "kmeans",
        help="temporal clusters as runs of consecutive frames (default) or plain k-means labels",
    )
    g.add_argument(
        "--scaling",
        choices=("log1p", "robust", "none"),
        default=d.scaling,
        help=f"curvature/torsion feature scaling (default {d.scaling})",
    )
    g.add_argument(
        "--max-segment-vertices",
        type=int,
        default=None,
        metavar="N",
        help=f"split segments larger than N vertices (default {DEFAULT_MAX_SEGMENT_VERTICES}; "
        f"{FILE_DEFAULTS['max_segment_vertices']} with compress -o)",
    )
    g.add_argument(
        "--shared-segments",
        action="store_true",
        help="one spatial segmentation from all frames for every cluster (bases built once)",
    )
    g.add_argument(
        "--truncation",
        choices=("cluster", "global"),
        default=d.truncation_scope,
        help="rank coefficients per temporal cluster (default) or over the whole animation",
    )


def params_from_args(args, defaults: dict | None = None):
    """``method.Params`` from parsed arguments (raises ``ParameterError``).

    ``-S``, ``-K`` and ``--max-segment-vertices`` left out on the command line take their value from
    ``defaults`` (``compress -o`` passes the codec's measured ``RECOMMENDED_PARAMS``), else from
    ``method.Params``.
    """
    from ..method import Params

    d = {**Params().to_dict(), **(defaults or {})}

    def pick(name):
        value = getattr(args, name, None)
        return d[name] if value is None else value

    return Params(
        clusters=pick("clusters"),
        segments=pick("segments"),
        alpha=args.alpha,
        factor=args.factor,
        contiguous=args.temporal == "contiguous",
        scaling=args.scaling,
        random_state=args.seed,
        max_segment_vertices=pick("max_segment_vertices"),
        truncation_scope=args.truncation,
        shared_segments=args.shared_segments,
    )


def input_source(args):
    return args.inputs[0] if len(args.inputs) == 1 else list(args.inputs)


def load_input(args):
    """The ``Animation`` named by the input arguments."""
    from .. import exchange

    return exchange.load_sequence(input_source(args), frames=args.frames, max_vertices=args.max_vertices)


class StageProgress:
    """A tqdm bar over named stages on stderr (hidden when stderr is not a terminal)."""

    def __init__(self, stages: list[str], *, enabled: bool | None = None):
        from tqdm import tqdm

        self.stages = list(stages)
        disable = (not sys.stderr.isatty()) if enabled is None else not enabled
        cols = shutil.get_terminal_size((80, 24)).columns  # falls back when the tty reports 0 columns
        self.bar = tqdm(
            total=len(self.stages),
            file=sys.stderr,
            disable=disable,
            leave=False,
            unit="stage",
            ncols=min(cols, 100),
            bar_format="{desc:<10} {bar} {n_fmt}/{total_fmt} stages [{elapsed}]",
        )
        self.done = 0

    def __call__(self, name: str) -> None:
        if name in self.stages:
            k = self.stages.index(name)
            if k > self.done:
                self.bar.update(k - self.done)
                self.done = k
        self.bar.set_description(name)

    def close(self) -> None:
        self.bar.update(len(self.stages) - self.done)
        self.bar.close()


STAGES = ["load", "motion", "temporal", "spatial", "bases", "transform", "metrics", "encode", "write"]


def write_json(path, payload: dict) -> None:
    """Write JSON atomically (temp file + rename); non-finite floats become null."""

    def clean(x):
        if isinstance(x, float) and not (x == x and abs(x) != float("inf")):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"{path}: report path is a folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(clean(payload), fh, indent=1, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    errors = (
        f"KG error {report['kg_error']:.4g}%, "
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


def compress_analysis(args, *, progress=None):
    """Load and run the method; returns ``(anim, result, seconds)``. Shared with file-writing commands."""
    from .. import method

    params = params_from_args(args)
    t = time.perf_counter()
    if progress is not None:
        progress("load")
    anim = load_input(args)
    load_s = time.perf_counter() - t
    result = method.run(anim, params, progress=progress)
    return anim, result, load_s


def add_rate_arguments(p) -> None:
    """Rate control of the compressed file (``-o``): at most one of the four."""
    from ..codec.encode import (
        DEFAULT_BOUNDARIES,
        DEFAULT_FRAGMENT_FRAMES,
        DEFAULT_QUALITY,
        DEFAULT_TEMPORAL,
        TEMPORAL_IDS,
    )
    from ..codec.fragments import BOUNDARIES

    g = p.add_argument_group("compressed file (-o)")
    r = g.add_mutually_exclusive_group()
    r.add_argument(
        "--target-kg",
        type=float,
        default=None,
        metavar="E",
        help="largest step whose decoded file has KG error <= E percent (closed loop)",
    )
    r.add_argument(
        "--target-bpvf",
        type=float,
        default=None,
        metavar="B",
        help="finest step whose file holds <= B bits per vertex per frame",
    )
    r.add_argument(
        "--step", type=float, default=None, metavar="S", help="quantization step (coordinate units)"
    )
    r.add_argument(
        "--quality",
        type=float,
        default=None,
        metavar="Q",
        help=f"step = bbox diagonal * 2^-Q (default {DEFAULT_QUALITY:g})",
    )
    g.add_argument(
        "--time-transform",
        choices=sorted(TEMPORAL_IDS),
        default=DEFAULT_TEMPORAL,
        help=f"transform along time inside a temporal cluster (default {DEFAULT_TEMPORAL})",
    )
    g.add_argument(
        "--fragment-frames",
        type=int,
        default=DEFAULT_FRAGMENT_FRAMES,
        metavar="N",
        help=f"longest temporal fragment, each decodable on its own (default {DEFAULT_FRAGMENT_FRAMES}; "
        ">= the frame count: one block)",
    )
    g.add_argument(
        "--fragment-boundaries",
        choices=BOUNDARIES,
        default=DEFAULT_BOUNDARIES,
        help=f"cut fragments where the motion changes or at equal lengths (default {DEFAULT_BOUNDARIES})",
    )
    g.add_argument(
        "--workers", type=int, default=None, metavar="N", help="code fragments in N local processes"
    )
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="code fragments on a Dask cluster (tcp://host:8786; needs the dask extra)",
    )


def write_compressed_file(args, anim, params, analysis, seconds: dict):
    """Encode ``anim`` to ``args.output`` (atomic) and decode the file again.

    Returns ``(file_report, decoded)``: the report fields of the file and the decoded frames
    ``(F, N, 3)`` (cleaned vertices), which are what a user of the file gets.
    """
    from .. import codec, metrics
    from ..exchange import atomic_write_bytes
    from ..sequence import restore_input_order

    t = time.perf_counter()
    data, rep = codec.encode_animation(
        anim,
        params,
        analysis=analysis,
        step=args.step,
        quality=args.quality,
        target_kg=args.target_kg,
        target_bpvf=args.target_bpvf,
        temporal=args.time_transform,
        fragment_frames=args.fragment_frames,
        boundaries=args.fragment_boundaries,
        workers=args.workers,
        scheduler=args.scheduler,
        return_report=True,
    )
    out = Path(args.output)
    if out.is_dir():
        raise ParameterError(f"{args.output}: is a folder, expected a file name")
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, data)
    seconds["encode"] = round(time.perf_counter() - t, 4)
    t = time.perf_counter()
    dec = codec.decode_bytes(data)
    seconds["decode"] = round(time.perf_counter() - t, 4)
    cl = anim.cleaning
    kg = metrics.kg_error(restore_input_order(anim.frames, cl), restore_input_order(dec.animation.frames, cl))
    rate = {
        k: v
        for k, v in (
            ("target_kg", args.target_kg),
            ("target_bpvf", args.target_bpvf),
            ("step", args.step),
            ("quality", args.quality),
        )
        if v is not None
    }
    return {
        "path": str(out),
        "bytes": rep["bytes"],
        "bpvf": rep["bpvf"],
        "bytes_by_section": rep["bytes_by_section"],
        "step": rep["step"],
        "bit_planes": rep["planes"],
        "kg_error": kg,
        "rate_control": rate or {"quality": codec.DEFAULT_QUALITY},
        "time_transform": args.time_transform,
        "fragments": [{k: f[k] for k in ("frames", "bytes", "bpvf", "step", "kg")} for f in rep["fragments"]],
    }, dec.animation.frames


def _file_mode_report(anim, params, analysis, seconds: dict) -> dict:
    """The report's counts and labels when the method's output is the coded file (no ``factor``)."""
    return {
        "frames": anim.n_frames,
        "vertices": anim.n_vertices,
        "faces": anim.n_faces,
        "clusters": analysis.clusters(),
        "segments": analysis.segment_sizes(),
        "params": params.to_dict(),
        "seconds": {k: round(v, 4) for k, v in seconds.items()},
    }


def run_compress(args) -> int:
    """``compress``: without ``-o``, the method in memory at ``--factor``; with ``-o``, a real file.

    With ``-o`` the reconstruction written by ``--reconstruct`` and every error figure of the report
    (``kg_error``, ``rmse``, ``max_error``, ``per_frame_kg``) are those of the *decoded file*, and
    ``--factor`` plays no part (the quantization step decides what is kept).
    """
    from .. import exchange, method, metrics
    from ..sequence import restore_input_order

    t0 = time.perf_counter()
    file_mode = getattr(args, "output", None) is not None
    params = params_from_args(args, FILE_DEFAULTS if file_mode else None)  # bad parameters fail first
    paths = exchange.resolve_frame_paths(input_source(args))
    if args.reconstruct is not None:
        exchange.check_output_dir(args.reconstruct, inputs=paths, overwrite=args.overwrite)
    if args.report is not None and Path(args.report).is_dir():
        raise ParameterError(f"{args.report}: report path is a folder")
    if file_mode:
        out = Path(args.output).resolve()
        if out.is_dir():
            raise ParameterError(f"{args.output}: is a folder, expected a file name")
        if any(out == Path(q).resolve() for q in paths):
            raise ParameterError(f"{args.output}: is one of the input frames; choose another file name")
        if out.exists() and not args.overwrite:
            raise ParameterError(f"{args.output}: file exists; pass --overwrite to replace it")
    stages = [s for s in STAGES if s not in (("bases", "transform") if file_mode else ("encode",))]
    bar = StageProgress(stages, enabled=False if args.quiet else None)
    try:
        if file_mode:
            bar("load")
            t = time.perf_counter()
            anim = load_input(args)
            sec = {"load": time.perf_counter() - t}
            analysis = method.analyse(anim, params, seconds=sec, progress=bar)
            report = _file_mode_report(anim, params, analysis, sec)
            seconds = report.pop("seconds")
            bar("encode")
            report["file"], frames_hat = write_compressed_file(args, anim, params, analysis, seconds)
        else:
            anim, result, load_s = compress_analysis(args, progress=bar)
            analysis, frames_hat = result.analysis, result.frames
            report = dict(result.report)
            seconds = {"load": round(load_s, 4), **report.pop("seconds")}
        # Errors over the vertices as written (the input's order; identical when nothing was cleaned).
        bar("metrics")
        cl = anim.cleaning
        t = time.perf_counter()
        if file_mode or not cl.is_identity:
            report.update(
                metrics.error_report(
                    restore_input_order(anim.frames, cl), restore_input_order(frames_hat, cl)
                )
            )
            seconds["metrics"] = round(seconds.get("metrics", 0.0) + time.perf_counter() - t, 4)
        report["errors_over"] = "input vertices" if not cl.is_identity else "input vertices (no cleaning)"
        report["errors_of"] = "decoded file" if file_mode else f"factor {params.factor:g}% in memory"
        report["cleaning"] = dict(cl.counts)
        if args.reconstruct is not None:
            t = time.perf_counter()
            bar("write")
            exchange.write_obj_sequence(
                args.reconstruct,
                restore_input_order(frames_hat, cl),
                cl.original_faces,
                anim.names,
                overwrite=args.overwrite,
                inputs=paths,
            )
            seconds["write"] = round(time.perf_counter() - t, 4)
    finally:
        bar.close()
    seconds["total"] = round(time.perf_counter() - t0, 4)
    report = {"input": str(input_source(args)), "names": list(anim.names), **report, "seconds": seconds}
    if args.report is not None:
        write_json(args.report, report)
        from ..plots import per_frame_kg_plot  # the per-frame KG error plot next to the JSON

        per_frame_kg_plot(
            report["per_frame_kg"],
            analysis.frame_labels,
            Path(args.report).with_suffix(".per_frame_kg.png"),
            title=f"{Path(str(input_source(args))).name}: KG error {report['kg_error']:.3f} %",
        )
    if not args.quiet:
        print(format_summary(report, str(input_source(args))))
        outs = []
        if args.reconstruct is not None:
            outs.append(f"wrote {anim.n_frames} frames to {args.reconstruct}")
        if args.report is not None:
            outs.append(f"report {args.report}")
        print(("; ".join(outs) + "; " if outs else "") + f"{seconds['total']:.2f} s")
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
    o.add_argument(
        "--overwrite", action="store_true", help="allow a non-empty output folder / replace an existing file"
    )
    o.add_argument("-q", "--quiet", action="store_true", help="print nothing (no summary, no progress bar)")
    p.set_defaults(func=run_compress)
