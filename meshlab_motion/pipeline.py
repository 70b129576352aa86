"""The job, once: compress and decompress over sequences and files.

Every front end (the CLI, ``filters/``, the ``gui`` window, ``batch``) calls these and only prints what
they return; the orchestration — check the outputs, load, analyse, encode, decode, measure, write —
lives here and goes down the house one way: files -> ``Animation`` -> ``method`` -> ``codec`` ->
file -> ``exchange`` writers.

``compress(source, output=None, ...)``
    Without ``output``: the paper's experiment in memory (``method.run``: the ``factor`` percent
    smallest GFT coefficients zeroed). With ``output``: a real ``.mmc`` file (``codec.encode_stream``
    with rate control); every error figure and the ``reconstruct`` output are those of the decoded
    file, i.e. of what a user of the file gets.

    **Streaming.** With ``output``, frame files, one temporal cluster and one spatial segmentation
    (the file defaults) and no ``reconstruct``, nothing holds the sequence: the frames are parsed once
    into a temporary file on disk (``exchange.open_sequence``), coded fragment by fragment, the file
    written as the fragments come back; the error figures are those of every fragment as the encoder
    decodes it from the record it writes (``metrics.ErrorAccumulator``, merged over the fragments).
    Peak memory is set by the fragment length and the mesh, not by the number of frames. Otherwise
    (``reconstruct``, clusters or segments > 1, one-file formats, an ``Animation``) the sequence is
    held in memory; the file is the same either way.
``inspect`` / ``render`` / ``annotate`` / ``export_meshlab`` / ``inspect_errors``
    Where a compression hurts: the sequence, its reconstruction (computed, a folder of frames or an
    ``.mmc`` file) and every per-vertex field (``fields.inspection``); then heatmap images and the
    per-frame KG plot, quality-annotated PLY and MeshLab projects, MeshLab's Hausdorff distance. Each
    checks every output (and the optional package it needs) before anything is loaded.
``decompress(source, output=None, ...)``
    An ``.mmc`` file (or its bytes) back to frames, optionally written in the format ``output`` names.
    From a file to OBJ frames or a point cache, every fragment is written as it decodes (memory holds
    one fragment, whatever the number of frames); USD, Alembic and glTF outputs are written from the
    whole decoded animation.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import codec, exchange, extras, meshset, method, metrics, motion, parallel, summary
from .annotate import annotate_sequence, write_all_fields, write_recolor_scripts
from .errors import BitstreamError, DamagedFileWarning, ParameterError, RateWarning
from .exchange.outputs import side_path
from .fields import FIELD_NAMES, Inspection, inspection
from .sequence import Animation, FrameSource, Labels, restore_input_field, restore_input_order
from .validation import check_choice
from .vis.plots import per_frame_kg_plot
from .vis.render import RenderStats, parse_view, render_field, write_images

#: Stages ``compress`` reports to ``progress`` (in-memory method / file mode).
STAGES_METHOD = ("load", "motion", "temporal", "spatial", "bases", "transform", "metrics", "write")
STAGES_FILE = ("load", "motion", "temporal", "spatial", "encode", "metrics", "write")


@dataclass(frozen=True, eq=False)
class CompressResult:
    """What :func:`compress` returns.

    Attributes
    ----------
    anim : Animation
        The loaded (cleaned) input.
    frames : (F, N, 3) float64 array
        The reconstruction on ``anim``'s cleaned vertices: the decoded file with ``output``, the
        in-memory method's result without.
    analysis : sequence.Labels
        Frame and segment labels: a ``method.Analysis`` (with curvature and torsion) in memory, the
        codec's ``CodecAnalysis`` (with the fragments) when streamed.
    report : dict
        JSON-ready: input, names, counts, clusters, segment sizes, KG error, RMSE, max error,
        per-frame KG (over the input's vertices), the file's bytes/bpvf/sections, seconds per stage.
    data : bytes or None
        The ``.mmc`` file written (file mode).
    written : dict
        ``{"output": Path, "reconstruct": [Path, ...], "report": [Path, Path]}`` for what was written.
    """

    anim: Animation
    frames: np.ndarray
    analysis: Labels
    report: dict
    data: bytes | None = None
    written: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class DecompressResult:
    """What :func:`decompress` returns: the ``codec.Decoded`` value, what was written, seconds.

    ``animation`` is ``None`` when the frames were written as they decoded (an OBJ folder or a point
    cache from a file: ``decompress``'s docstring); ``n_frames`` counts the frames decoded either way.
    """

    decoded: object
    written: list
    seconds: float
    file_bytes: int

    @property
    def animation(self) -> Animation | None:
        return self.decoded.animation

    @property
    def n_frames(self) -> int:
        return int(len(self.decoded.frames))


def _stage(progress, name: str) -> None:
    if progress is not None:
        progress(name)


def source_paths(source, topology=None) -> list[Path]:
    """The files a source names (``exchange.input_files``: frames, their ``.mtl`` files, one animation
    file, the ``topology`` mesh), never to be written over; empty for in-memory input."""
    if isinstance(source, Animation):
        return []
    return exchange.input_files(source, topology=topology)


def report_plot(report) -> Path:
    """The per-frame KG plot written beside a report: ``r.json`` -> ``r.json.per_frame_kg.png``."""
    return side_path(report, "per_frame_kg.png")


def check_outputs(
    source, *, output=None, reconstruct=None, report=None, overwrite: bool = False, topology=None
) -> list[Path]:
    """``compress``'s outputs (the file, the reconstruction, the report and its plot) checked against its
    inputs and each other before any work (``exchange.check_outputs``); returns the input paths."""
    inputs = source_paths(source, topology)
    files, folders = exchange.sequence_outputs(reconstruct)
    files = [output, *files, report, None if report is None else report_plot(report)]
    exchange.check_outputs(files, folders, inputs=inputs, overwrite=overwrite)
    return inputs


def load(source, *, frames=None, max_vertices=None, **options) -> Animation:
    """``source`` as an ``Animation`` (an ``Animation`` is returned as it is)."""
    if isinstance(source, Animation):
        if frames is not None or max_vertices is not None or options:
            raise ParameterError("frames/max_vertices/format options apply to files, not to an Animation")
        return source
    return exchange.load_sequence(source, frames=frames, max_vertices=max_vertices, **options)


def _check_mode(options, file: bool) -> None:
    if options is not None and not file:
        raise ParameterError(
            "codec options (--step/--quality/--target-kg/--target-bpvf, fragments, ...) need an output "
            "file (-o)"
        )


def run(
    anim: Animation,
    params: method.Params | None = None,
    *,
    options: codec.EncodeOptions | None = None,
    file: bool = False,
    progress: Callable[[str], None] | None = None,
    fragment_progress: Callable[[int, int], None] | None = None,
) -> CompressResult:
    """The job in memory: no file is read or written (what ``compress`` and the ``gui`` share).

    ``file=False``: the method at ``params.factor`` (``method.run``). ``file=True``: the ``.mmc`` bytes
    (``codec.encode_animation`` with ``options``, default ``codec.EncodeOptions()``), decoded again;
    the errors and ``frames`` are those of the decoded file and ``data`` holds the bytes. Errors are
    measured over the input's vertices (cleaning undone), as everything written is.
    """
    if params is None:
        params = method.Params(**codec.RECOMMENDED_PARAMS) if file else method.Params()
    _check_mode(options, file)
    seconds: dict = {}
    data = None
    if file:
        options = options or codec.EncodeOptions()
        cache = codec.CodecCache()  # the pilot's, encoder's and check decode's bases
        choice = None
        if options.choose == "auto":  # before the analysis: it is the winner's
            t = time.perf_counter()
            source = FrameSource.from_animation(anim)
            params, choice = codec.choose_params(source, params, options, cache=cache)
            seconds["choice"] = time.perf_counter() - t
        analysis = method.analyse(anim, params, seconds=seconds, progress=progress)
        _stage(progress, "encode")
        file_report, frames_hat, data = _encode(
            anim, params, analysis, options, seconds, fragment_progress, cache
        )
        rep = _counts_report(anim, params, analysis)
        if choice is not None:
            file_report["choice"] = choice
        rep["file"] = file_report
    else:
        result = method.run(anim, params, progress=progress)
        analysis, frames_hat = result.analysis, result.frames
        rep = dict(result.report)
        seconds.update(rep.pop("seconds"))
    # Errors over the vertices as written: the input's order (identical when nothing was cleaned).
    _stage(progress, "metrics")
    t = time.perf_counter()
    cl = anim.cleaning
    if file or not cl.is_identity:
        rep.update(
            metrics.error_report(restore_input_order(anim.frames, cl), restore_input_order(frames_hat, cl))
        )
    seconds["metrics"] = seconds.get("metrics", 0.0) + time.perf_counter() - t
    _name_worst_frame(rep, anim.names)
    rep["errors_over"] = "input vertices" if not cl.is_identity else "input vertices (no cleaning)"
    rep["errors_of"] = "decoded file" if file else f"factor {params.factor:g}% in memory"
    rep["cleaning"] = dict(cl.counts)
    if anim.notices:
        rep["notices"] = list(anim.notices)
    rep["seconds"] = seconds
    return CompressResult(anim=anim, frames=frames_hat, analysis=analysis, report=rep, data=data)


def _name_worst_frame(rep: dict, names) -> None:
    """The worst frame's input file, by name, beside its index (``compress`` and the window print it)."""
    worst = rep.get("worst_frame")
    if worst is not None and worst["frame"] < len(names):
        worst["name"] = names[worst["frame"]]


def compress(
    source,
    output=None,
    *,
    params: method.Params | None = None,
    options: codec.EncodeOptions | None = None,
    reconstruct=None,
    report=None,
    frames=None,
    max_vertices=None,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
    load_options: dict | None = None,
    load_progress: Callable[[int, int], None] | None = None,
    fragment_progress: Callable[[int, int], None] | None = None,
) -> CompressResult:
    """Compress a sequence: to an ``.mmc`` file (``output``), or in memory at ``params.factor``.

    Parameters
    ----------
    source : folder, glob, file(s), one animation file, or Animation
    output : path, optional
        The ``.mmc`` file to write (refused if it exists, unless ``overwrite``).
    params : method.Params, optional
        Default: ``codec.RECOMMENDED_PARAMS`` with ``output``, ``method.Params()`` without.
    options : codec.EncodeOptions, optional
        How the file is coded (rate target, time transform, fragments, workers, ...; checked when
        built, so a bad value has failed before this call); file mode only, default
        ``codec.EncodeOptions()``.
    reconstruct : path, optional
        Write the reconstruction here, in the input's layout (a folder: OBJ frames; or a one-file
        format by its suffix).
    report : path, optional
        Write the JSON report here, and the per-frame KG plot beside it (``<report>.per_frame_kg.png``).
    frames, max_vertices, load_options
        Passed to ``exchange.load_sequence``.
    overwrite : bool
        Replace existing outputs.
    progress : callable, optional
        Called with each stage's name (``STAGES_FILE`` / ``STAGES_METHOD``).
    load_progress : callable, optional
        ``load_progress(done, total)`` as frame files are read.
    fragment_progress : callable, optional
        ``fragment_progress(done, total)`` as fragments are measured, coded and checked (file mode;
        each pass starts again from 0).

    Returns
    -------
    CompressResult
        When streamed (see the module docstring) ``anim`` is the ``FrameSource`` read, and ``frames``
        and ``data`` are None (the file is on disk).
    """
    t0 = time.perf_counter()
    file_mode = output is not None
    if params is None:
        params = method.Params(**codec.RECOMMENDED_PARAMS) if file_mode else method.Params()
    _check_mode(options, file_mode)  # bad calls fail before any work
    if file_mode and options is None:
        options = codec.EncodeOptions()
    inputs = check_outputs(source, output=output, reconstruct=reconstruct, report=report, overwrite=overwrite,
                           topology=(load_options or {}).get("topology"))
    sides = (output, report, None if report is None else report_plot(report))
    fresh = [Path(p) for p in sides if p is not None and not Path(p).exists()]
    seconds: dict = {}
    t = time.perf_counter()
    _stage(progress, "load")
    opts = {"frames": frames, "max_vertices": max_vertices, **(load_options or {})}
    if load_progress is not None and not isinstance(source, Animation):
        opts["progress"] = load_progress
    stream = (
        file_mode
        and reconstruct is None
        and params.clusters == 1
        and params.segments == 1
        and not isinstance(source, Animation)
        and exchange.load.streams_by_range(source)  # frame folders, PC2/MDD by offset
    )
    if stream:  # with workers, they parse and check the frame files (this process: frame 1), then code
        with parallel.Runner(options.workers, options.scheduler) as runner:
            anim = exchange.open_sequence(source, runner=runner, **opts)
            seconds["load"] = time.perf_counter() - t
            rep, analysis = _encode_streamed(anim, params, output, options, seconds, progress,
                                             fragment_progress, runner)
        frames_hat = data = None
    else:
        anim = load(source, **opts)
        seconds["load"] = time.perf_counter() - t
        res = run(anim, params, options=options, file=file_mode, progress=progress,
                  fragment_progress=fragment_progress)
        rep, frames_hat, analysis, data = dict(res.report), res.frames, res.analysis, res.data
        seconds.update(rep.pop("seconds"))
    if file_mode:
        if not stream:
            t = time.perf_counter()
            exchange.atomic_write_bytes(output, data)
            seconds["write_file"] = time.perf_counter() - t
        rep["file"]["path"] = str(output)
        if rep["file"]["target_out_of_reach"]:
            f = rep["file"]
            warnings.warn(
                f"{output}: the KG target is out of reach: even the coarsest step gives KG "
                f"{f['kg_error']:.4g} % ({f['bpvf']:.4g} bpvf), the file written",
                RateWarning, stacklevel=2,
            )
        over = kg_over_target(rep["file"], options)
        if over is not None:
            warnings.warn(f"{output}: {over}", RateWarning, stacklevel=2)
    written: dict = {}
    if file_mode:
        written["output"] = Path(output)
    try:
        if reconstruct is not None:
            _stage(progress, "write")
            t = time.perf_counter()
            written["reconstruct"] = exchange.write_sequence(
                reconstruct, anim, frames_hat, overwrite=overwrite, inputs=inputs
            )
            seconds["write"] = time.perf_counter() - t
        seconds["total"] = time.perf_counter() - t0
        rep = {
            "input": _describe(source),
            "names": list(anim.names),
            **rep,
            "seconds": {k: round(v, 4) for k, v in seconds.items()},
        }
        _name_worst_frame(rep, anim.names)
        if report is not None:
            written["report"] = write_report(
                report, rep, analysis.frame_labels, title=Path(_describe(source)).name
            )
    except BaseException:  # a job that fails leaves no file it created (the outputs were checked first)
        for p in fresh:
            p.unlink(missing_ok=True)
        raise
    return CompressResult(
        anim=anim, frames=frames_hat, analysis=analysis, report=rep, data=data, written=written
    )


def _name_worst_frame(rep: dict, names) -> None:
    """The report's ``worst_frame`` (when it has one) gains its input file's ``name``."""
    worst = rep.get("worst_frame")
    if worst is not None and worst["frame"] < len(names):
        worst["name"] = names[worst["frame"]]


def _describe(source) -> str:
    if isinstance(source, Animation):
        return source.names[0] if source.names else "<animation>"
    if isinstance(source, (list, tuple)):
        return str([str(s) for s in source]) if len(source) > 1 else str(source[0])
    return str(source)


def _counts_report(anim: Animation, params, analysis) -> dict:
    return {
        "frames": anim.n_frames,
        "vertices": anim.n_vertices,
        "faces": anim.n_faces,
        "clusters": analysis.clusters(),
        "segments": analysis.segment_sizes(),
        "params": params.to_dict(),
    }


def _fragment_counter(fragment_progress):
    """The codec's status strings (``"fragment 3/8"``, ``"measured 3/8"``) as ``(done, total)`` calls."""
    if fragment_progress is None:
        return None
    pattern = re.compile(r"^(?:measured|fragment|checked) (\d+)/(\d+)$")  # not "scan k/F" (frames)

    def status(text: str) -> None:
        m = pattern.search(str(text))
        if m:
            fragment_progress(int(m.group(1)), int(m.group(2)))

    return status


def _encode(anim, params, analysis, options, seconds: dict, fragment_progress=None, cache=None):
    """Encode, decode the bytes again: ``(file_report, decoded frames, data)``."""
    t = time.perf_counter()
    status = _fragment_counter(fragment_progress)
    cache = codec.CodecCache() if cache is None else cache  # the check decode reuses the encoder's bases
    data, rep = codec.encode_animation(
        anim, params, options, analysis=analysis, return_report=True, progress=status, cache=cache
    )
    seconds["encode"] = time.perf_counter() - t
    t = time.perf_counter()
    dec = codec.decode_bytes(data, cache=cache)
    seconds["decode"] = time.perf_counter() - t
    cl = anim.cleaning
    kg = metrics.kg_error(restore_input_order(anim.frames, cl), restore_input_order(dec.animation.frames, cl))
    return _file_report(rep, options, kg, anim.n_frames), dec.animation.frames, data


def _encode_streamed(source, params, output, options, seconds: dict, progress, fragment_progress,
                     runner=None):
    """Encode a ``FrameSource`` straight to ``output``: ``(report, analysis)`` (see the module docstring,
    "Streaming"). The error figures are those of the decoded fragments, which the encoder decodes from
    the records it writes (or, when it did not, of the file decoded again fragment by fragment)."""
    _stage(progress, "encode")
    t = time.perf_counter()
    status = _fragment_counter(fragment_progress)
    cache = codec.CodecCache()  # the check decode (when needed) reuses the encoder's bases
    rep = codec.encode_stream(source, params, output, options, progress=status, cache=cache, runner=runner)
    analysis = rep.pop("analysis")
    params = method.Params(**rep["params"])  # the automatic choice's winner (options.choose == "auto")
    seconds["encode"] = time.perf_counter() - t
    _stage(progress, "metrics")
    t = time.perf_counter()
    cl = source.cleaning
    errors = rep.pop("errors", None)  # every fragment was decoded and measured by the encoder
    if errors is None:
        acc = metrics.ErrorAccumulator()
        n = rep["n_fragments"]
        for k, (idx, Xhat) in enumerate(codec.iter_decode(output, cache=cache)):
            a, b = int(idx[0]), int(idx[-1]) + 1
            X = source.frames(a, b)
            removed = cl.removed_positions[a:b]
            acc.add(restore_input_order(X, cl, removed), restore_input_order(Xhat, cl, removed))
            if status is not None:
                status(f"checked {k + 1}/{n}")
        errors = acc.report()
    seconds["decode"] = time.perf_counter() - t
    file_report = _file_report(rep, options, errors["kg_error"], source.n_frames)
    if "choice" in rep:
        file_report["choice"] = rep["choice"]
        seconds["choice"] = rep["choice"]["seconds"]
    if "motion" in rep:
        file_report["motion"] = rep["motion"]
        seconds["motion"] = rep["motion"]["seconds"]
    out = {
        "frames": source.n_frames,
        "vertices": source.n_vertices,
        "faces": int(source.faces.shape[0]),
        "clusters": analysis.clusters(),
        "segments": analysis.segment_sizes(),
        "params": params.to_dict(),
        "file": file_report,
        **errors,
        "errors_over": "input vertices" if not cl.is_identity else "input vertices (no cleaning)",
        "errors_of": "decoded file",
        "cleaning": dict(cl.counts),
        "streamed": True,
    }
    if source.notices:
        out["notices"] = list(source.notices)
    return out, analysis


#: A file's decoded KG may pass its KG target by float rounding alone (the encoder's guarantee is
#: checked by decoding each fragment as a reader does); by more than this fraction it is an encoder
#: fault, which the user is told rather than left to find in the report.
KG_TARGET_SLACK = 1e-3


def kg_over_target(file_report: dict, options) -> str | None:
    """One line when the written file's measured KG error (``file_report["kg_error"]``, from decoding
    it) is over the ``--target-kg`` asked for by more than ``KG_TARGET_SLACK``; None otherwise (no KG
    target, not measured, or within it)."""
    rate = options.rate
    kg = file_report.get("kg_error")
    if rate.kind != "target_kg" or kg is None or kg <= rate.value * (1.0 + KG_TARGET_SLACK):
        return None
    return (f"the file decodes at KG {kg:.4g} %, over the --target-kg {rate.value:g} asked for (an encoder "
            "fault: please report it with the input)")


def _file_report(rep: dict, options, kg: float, n_frames: int) -> dict:
    file_report = {
        "path": None,
        "bytes": rep["bytes"],
        "bpvf": rep["bpvf"],
        "bytes_by_section": rep["bytes_by_section"],
        "step": rep["step"],
        "bit_planes": rep["planes"],
        "kg_error": kg,
        "max_frame_kg": options.frame_bound_for(n_frames),  # the bound in force (percent), None: none
        "options": options.as_dict(),
        "face_order": rep.get("choices", {}).get("face_order", {}),
        # the default fragments coded both ways (encode.priced_against_block): both sizes, the choice
        "block_pricing": rep.get("choices", {}).get("block_pricing"),
        "fragments": [
            {k: f[k] for k in ("frames", "bytes", "bpvf", "step", "kg", "worst_frame", "corrected_frames")
             if k in f}
            for f in rep.get("fragments", ())
        ],
        # a KG target above what the coarsest step gives: every fragment coded at the coarsest step
        "target_out_of_reach": bool(rep.get("fragments"))
        and all(f.get("at_coarsest") for f in rep["fragments"]),
    }
    return file_report


def write_report(path, report: dict, frame_labels, *, title: str) -> list[Path]:
    """The JSON report and, beside it, the per-frame KG plot (:func:`report_plot`)."""
    path = Path(path)
    written = [exchange.write_json(path, report)]
    plot = report_plot(path)
    per_frame_kg_plot(
        report["per_frame_kg"], frame_labels, plot, title=f"{title}: KG error {report['kg_error']:.3f} %"
    )
    written.append(plot)
    return written


def mmc_path(source) -> Path:
    """An ``.mmc`` path, checked to be a file."""
    p = Path(source)
    if p.is_dir():
        raise ParameterError(f"{source}: is a folder, expected an .mmc file")
    if not p.is_file():
        raise ParameterError(f"{source}: no such file")
    return p


def prefix_bytes(source, *, max_bytes=None, bpvf=None, name: str = "file") -> int | None:
    """The prefix length a ``max_bytes`` or ``bpvf`` request means (``source``: path or bytes); refuses
    one shorter than the header and side information (a prefix must hold everything before the
    coefficients)."""
    if max_bytes is not None and bpvf is not None:
        raise ParameterError("give max_bytes (--max-bytes) or bpvf (--bpvf), not both")
    if bpvf is not None and not bpvf > 0:
        raise ParameterError(f"--bpvf must be positive, got {bpvf}")
    if max_bytes is not None and max_bytes < 0:
        raise ParameterError(f"--max-bytes must be >= 0, got {max_bytes}")
    if max_bytes is None and bpvf is None:
        return None
    info = codec.file_info(source)
    h = info["header"]
    if bpvf is not None:
        max_bytes = int(bpvf * h["n_frames"] * h["n_original"] / 8)
    first = info["min_budget_bytes"] or info["side_info_bytes"]
    if max_bytes < first:
        raise ParameterError(
            f"{name}: a prefix of {max_bytes} bytes does not hold the {first} bytes of header, side "
            "information and every fragment's top bit-plane "
            f"({codec.bpvf(first, h['n_frames'], h['n_original']):.3f} bpvf); ask for more"
        )
    return int(max_bytes)


def decompress(
    source, output=None, *, frames=None, max_bytes=None, bpvf=None, overwrite: bool = False,
    partial: bool = False, fragment_progress: Callable[[int, int], None] | None = None,
) -> DecompressResult:
    """Decode an ``.mmc`` file (path or bytes); write it to ``output`` in the input's layout.

    ``max_bytes`` / ``bpvf`` decode a prefix of the progressive stream (a coarser animation);
    ``frames`` (``"a:b"``, 0-based) only those frames. ``output`` is a folder (OBJ frames) or a
    one-file format by its suffix. ``fragment_progress(done, total)`` after each fragment decoded
    (from a file).

    A file cut short (a broken download) whose complete bytes give less than the frames asked for
    (frames missing, or a fragment without its lower bit-planes) is refused with ``BitstreamError``
    (one line: the bytes present and expected, what they give) and nothing is written, unless
    ``partial``: then what they give is written and said in one ``DamagedFileWarning``. Damage that
    loses nothing (bytes after the end, a damaged fragment table or trailer, a table cut off after
    the last fragment) is a warning only.

    From a file to an OBJ folder or a point cache (``exchange.STREAMED_FORMATS``), every fragment's
    frames are written as they decode (``codec.decode_file(sink=...)``, ``exchange.SequenceStream``),
    so memory holds one fragment whatever the number of frames; the files appear only when all are
    written (an error, or the refusal above, leaves none, and no temporary). The result's
    ``animation`` is then ``None``. USD, Alembic and glTF outputs (one file written from every frame)
    and bytes in memory are decoded whole first.
    """
    t0 = time.perf_counter()
    in_memory = isinstance(source, (bytes, bytearray, memoryview))
    src = bytes(source) if in_memory else mmc_path(source)
    inputs = [] if in_memory else [src.resolve()]
    exchange.check_outputs(*exchange.sequence_outputs(output), inputs=inputs, overwrite=overwrite)
    name = "<bytes>" if in_memory else str(source)
    cut = prefix_bytes(src, max_bytes=max_bytes, bpvf=bpvf, name=name)
    streamed = (output is not None and not in_memory
                and exchange.output_format(output) in exchange.STREAMED_FORMATS)
    with contextlib.ExitStack() as stack:
        # to OBJ frames or a point cache, frames are written as their fragments decode (memory holds
        # one) and committed when the stack closes without an error: a refused file writes nothing
        out = (stack.enter_context(exchange.SequenceStream(output, overwrite=overwrite, inputs=inputs))
               if streamed else None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DamagedFileWarning)
            # from a file, only the fragments holding the frames asked for are read
            dec = codec.decode_bytes(src, max_bytes=cut, frames=frames, name=name) if in_memory else (
                codec.decode_file(src, max_bytes=cut, frames=frames, progress=fragment_progress,
                                  sink=None if out is None else out.write)
            )
        if cut is None and not dec.complete and dec.damage and not partial:
            raise BitstreamError(f"{dec.damage[0]}; nothing written (--partial writes what they give)")
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=2)
    written = [] if out is None else out.written
    if output is not None and not streamed:
        written = exchange.write_sequence(
            output, dec.animation, dec.animation.frames, overwrite=overwrite, inputs=inputs
        )
    size = len(src) if in_memory else src.stat().st_size
    return DecompressResult(
        decoded=dec, written=written, seconds=time.perf_counter() - t0, file_bytes=size
    )




# --------------------------------------------------------------------------------------------------
# Seeing where a compression hurts: inspect, render, annotate, export for MeshLab, inspect_errors
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ShownResult:
    """What :func:`render`, :func:`annotate`, :func:`export_meshlab` and :func:`inspect_errors` return.

    Attributes
    ----------
    inspection : fields.Inspection
        The sequence, its reconstruction, the fields and their scales, the KG errors.
    written : dict
        What was written, by kind (``"images"``, ``"plot"``, ``"report"``, ``"projects"``, ...): paths.
    report : dict
        JSON-ready: what the job wrote into its own report (``annotate.json``, ``errors.json``) or
        would print.
    stats : vis.render.RenderStats or None
        Frames, seconds and attempts of the renderer, when the job rendered.
    """

    inspection: Inspection
    written: dict
    report: dict
    stats: RenderStats | None = None


def _on_clean_vertices(frames: np.ndarray, anim, where: str) -> np.ndarray:
    """Reconstructed frames on the input's vertices or on the cleaned ones, as ``(F, N, 3)`` cleaned."""
    F, N = anim.n_frames, anim.n_vertices
    if frames.shape[0] != F:
        raise ParameterError(f"{where}: {frames.shape[0]} frames, the input has {F}")
    if frames.shape[1] == N:
        return frames
    cleaning = anim.cleaning
    if frames.shape[1] == cleaning.n_original:
        keep = np.flatnonzero(cleaning.to_clean >= 0)
        first = np.full(N, -1, dtype=np.int64)
        first[cleaning.to_clean[keep[::-1]]] = keep[::-1]  # lowest input index of each cleaned vertex
        return frames[:, first]
    raise ParameterError(
        f"{where}: {frames.shape[1]} vertices per frame, the input has {cleaning.n_original} "
        f"({N} after cleaning)"
    )


def load_reconstruction(anim: Animation, reconstruction, *, params=None, frames=None):
    """A reconstruction of a loaded sequence, read from a folder of frames or an ``.mmc`` file.

    Parameters
    ----------
    anim : Animation
        The original, as loaded with the same ``frames`` selection.
    reconstruction : folder of frames, or ``.mmc`` file
        A folder is read as frames with the same connectivity (in the input's vertex order or the
        cleaned one) and analysed with ``params``; an ``.mmc`` file is decoded with
        ``codec.decode_file``; its frame and segment labels are used, with curvature and torsion
        computed from the original.
    params : method.Params, optional
        Default ``method.Params()``.
    frames : None, int, slice or "start:stop:step"
        The selection ``anim`` was loaded with (applied to the reconstruction too).

    Returns
    -------
    recon : (F, N, 3) float64
        On ``anim``'s cleaned vertices.
    analysis : method.Analysis (the file's labels with the input's curvature and torsion for a ``.mmc``)
    where : str
        The reconstruction's path.
    """
    params = method.Params() if params is None else params
    path = Path(reconstruction)
    where = str(reconstruction)
    if path.suffix.lower() == ".mmc" and not path.is_dir():
        decoded = codec.decode_file(path)
        recon = np.asarray(decoded.animation.frames, dtype=np.float64)
        labels = np.asarray(decoded.analysis.frame_labels, dtype=np.int64)
        if frames is not None:  # the same selection on the decoded frames and the file's labels
            keep = np.asarray(exchange.select_frames(list(range(recon.shape[0])), frames), dtype=np.int64)
            recon, labels = recon[keep], labels[keep]
        # The file carries the labels; curvature and torsion are features of the original motion.
        kappa, tau = motion.motion_strength(anim.frames, rel_tol=params.motion_rel_tol)
        analysis = method.Analysis(labels, decoded.analysis.segment_labels, kappa, tau)
    else:
        rec = exchange.load_sequence(path, frames=frames, clean=False)
        if not np.array_equal(rec.faces, anim.cleaning.original_faces) and not np.array_equal(
                rec.faces, anim.faces):
            raise ParameterError(f"{where}: faces differ from the input's; not a reconstruction of it")
        recon = rec.frames
        analysis = method.analyse(anim, params)
    recon = _on_clean_vertices(np.asarray(recon, dtype=np.float64), anim, where)
    return recon, analysis, where


def inspect(source, reconstruction=None, *, params=None, frames=None, load_options=None) -> Inspection:
    """Load a sequence and its reconstruction and compute every field (``fields.inspection``).

    Parameters
    ----------
    source : folder, glob, list of frame files, or one animation file
        The original sequence (``exchange.load_sequence``).
    reconstruction : None, folder of frames, or ``.mmc`` file
        None runs ``method.run`` with ``params``; otherwise :func:`load_reconstruction`.
    params : method.Params, optional
        Default ``method.Params()``.
    frames : None, int, slice or "start:stop:step"
        Frame selection (applied to the input and to a reconstruction).
    load_options : dict, optional
        Options of one-file inputs (``prim``, ``topology``).
    """
    params = method.Params() if params is None else params
    anim = exchange.load_sequence(source, frames=frames, **(load_options or {}))
    if reconstruction is None:
        result = method.run(anim, params)
        recon, analysis, where = result.frames, result.analysis, "pipeline"
    else:
        recon, analysis, where = load_reconstruction(anim, reconstruction, params=params, frames=frames)
    return inspection(anim, recon, analysis, where)


def _shown_inputs(source, reconstruction, load_options) -> list[Path]:
    """Every file the job reads: the frames (their ``.mtl`` files) or the animation file, the
    ``--topology`` mesh and the reconstruction; no output may be one of them."""
    return exchange.input_files(source, reconstruction, topology=(load_options or {}).get("topology"))


def _title(source, ins: Inspection) -> str:
    first = source if isinstance(source, (str, os.PathLike)) else source[0]
    return f"{Path(str(first)).name}: KG error {ins.kg_error:.3f} %"


def render_plot_path(output) -> Path:
    """Where :func:`render` writes the per-frame KG plot, named after its output: ``horse.gif`` ->
    ``horse.gif.per_frame_kg.png`` beside it, a folder output -> ``per_frame_kg.png`` inside it."""
    return side_path(output, "per_frame_kg.png")


#: what :func:`render` writes: a GIF, an MP4, one still PNG, or a folder of PNGs (no suffix)
RENDER_SUFFIXES = ("", ".gif", ".mp4", ".png")


def render(
    source, output, reconstruction=None, *, params=None, frames=None, load_options=None,
    field: str = "error", show: str = "both", size=(800, 400), fps: float = 12.0, light: bool = True,
    camera: str = "auto", view="side", still: int | None = None, timeout: float = 15.0, plot: bool = True,
    overwrite: bool = False, announce: Callable[[str], None] | None = None,
) -> ShownResult:
    """Render original | reconstruction coloured by ``field`` to ``output``, and the per-frame KG plot.

    ``output`` ends in ``.gif``, ``.mp4`` (the ``mp4`` extra) or ``.png`` (frame ``still``, 1-based;
    default the middle one), or is a folder (one PNG per frame); the plot goes to
    :func:`render_plot_path` unless ``plot`` is False. Every output, the view direction and the
    renderer (the ``render`` extra) are checked before anything is loaded; ``announce`` is called with
    one line when the analysis starts. The images come from ``vis.render.render_field`` (``size`` of
    the 3-D view, ``show``, ``light``, ``camera``, ``view``, a watchdog of ``timeout`` seconds).
    """
    out = Path(output)
    suffix = out.suffix.lower()
    if suffix not in RENDER_SUFFIXES:
        raise ParameterError(f"{out}: output must end in .gif, .mp4 or .png (one still), or be a folder")
    plot_file = render_plot_path(out) if plot else None
    folder = not suffix  # a folder of PNGs
    exchange.check_outputs([None if folder else out, plot_file], [out] if folder else [],
                           inputs=_shown_inputs(source, reconstruction, load_options), overwrite=overwrite)
    view_dir = parse_view(view)  # a bad view fails before the analysis
    extras.check("open3d", "render")  # and a missing renderer
    if suffix == ".mp4":
        extras.check("imageio_ffmpeg", f"{out.name}: MP4 output")
    if announce is not None:
        announce(f"analysing {source}" + (f" against {reconstruction}" if reconstruction is not None
                                          else " (computing the reconstruction)"))
    ins = inspect(source, reconstruction, params=params, frames=frames, load_options=load_options)
    if suffix == ".png":
        still = ins.anim.n_frames // 2 + 1 if still is None else still
        if not 1 <= still <= ins.anim.n_frames:
            raise ParameterError(f"--still must be in 1..{ins.anim.n_frames}, got {still}")
    width, height = size
    stats = RenderStats()
    images = render_field(
        ins.anim.frames, None if show == "original" else ins.reconstructed, ins.anim.faces,
        ins.fields[field], ins.scales[field], names=ins.anim.names, per_frame_kg=ins.per_frame_kg,
        width=width, height=height, show=show, light=light, progress=True, stats=stats,
        frame_timeout=timeout, camera=camera, view=view_dir,
    )
    write_images(images[still - 1 : still] if suffix == ".png" else images, out, fps=fps,
                 names=ins.anim.names)
    written = {"images": out}
    if plot_file is not None:
        written["plot"] = per_frame_kg_plot(ins.per_frame_kg, ins.analysis.frame_labels, plot_file,
                                            title=_title(source, ins))
    report = {"frames": stats.frames, "seconds": stats.seconds, "attempts": stats.attempts}
    return ShownResult(inspection=ins, written=written, report=report, stats=stats)


def annotate(
    source, output, reconstruction=None, *, params=None, frames=None, load_options=None,
    fields=FIELD_NAMES, geometry: str = "original", overwrite: bool = False,
    announce: Callable[[str], None] | None = None,
) -> ShownResult:
    """Quality-annotated PLY files, MeshLab projects and filter scripts of every field in ``fields``
    (``annotate.annotate_sequence``), the per-frame KG plot and ``annotate.json``, in the folder
    ``output`` (empty unless ``overwrite``; checked before anything is loaded). ``geometry``:
    ``"original"`` or ``"reconstructed"`` positions. ``report`` is ``annotate.json``'s content."""
    names = list(fields)
    bad = [n for n in names if n not in FIELD_NAMES]
    if bad or not names:
        raise ParameterError(
            f"unknown field(s) {', '.join(bad) or '(none)'}; choose from {', '.join(FIELD_NAMES)}"
        )
    check_choice(geometry, "geometry", ("original", "reconstructed"))
    inputs = _shown_inputs(source, reconstruction, load_options)
    (out,) = exchange.check_outputs(folders=[output], inputs=inputs, overwrite=overwrite)
    if announce is not None:
        announce(f"analysing {source}" + (f" against {reconstruction}" if reconstruction is not None
                                          else " (computing the reconstruction)"))
    ins = inspect(source, reconstruction, params=params, frames=frames, load_options=load_options)
    summary = annotate_sequence(
        ins.anim, {n: ins.fields[n] for n in names}, output, scales=ins.scales,
        geometry=ins.reconstructed if geometry == "reconstructed" else None,
        overwrite=overwrite, inputs=inputs, progress=True,
    )
    plot = per_frame_kg_plot(ins.per_frame_kg, ins.analysis.frame_labels, out / "per_frame_kg.png",
                             title=_title(source, ins))
    summary.update(kg_error=ins.kg_error, reconstruction=ins.source, geometry=geometry,
                   plot="per_frame_kg.png")
    report = exchange.atomic_write_text(out / "annotate.json", json.dumps(summary, indent=2) + "\n")
    written = {"folder": out, "plot": plot, "report": report}
    return ShownResult(inspection=ins, written=written, report=summary)


def export_meshlab(
    source, output, reconstruction=None, *, params=None, frames=None, load_options=None,
    fields=FIELD_NAMES, geometry: str = "original", overwrite: bool = False,
) -> ShownResult:
    """Per field, a MeshLab project whose layers are the frames, coloured by MeshLab's own "Colorize by
    vertex Quality" on the field's fixed scale (``meshset.meshset_from_animation``, ``save_project``:
    ``output/<field>.mlp`` and ``output/<field>/<frame>.ply``); ``recolor_<field>.mlx``,
    ``recolor_by_quality.mlx`` and ``all_fields/<frame>.ply`` (every field a vertex property, quality
    = error) beside them. Needs the ``meshlab`` extra. ``report["fields"][name]``: ``project``,
    ``lo``, ``hi``."""
    names = list(fields)
    if not names or any(n not in FIELD_NAMES for n in names):
        raise ParameterError(f"fields must be among {', '.join(FIELD_NAMES)}, got {','.join(names)!r}")
    check_choice(geometry, "geometry", ("original", "reconstructed"))
    inputs = _shown_inputs(source, reconstruction, load_options)
    (out,) = exchange.check_outputs(folders=[output], inputs=inputs, overwrite=overwrite)
    extras.check("pymeshlab", "export for MeshLab")
    ins = inspect(source, reconstruction, params=params, frames=frames, load_options=load_options)
    anim = ins.anim
    positions = ins.reconstructed if geometry == "reconstructed" else None
    report: dict = {"fields": {}, "frames": anim.n_frames, "kg_error": ins.kg_error}
    for name in names:  # one MeshSet per field: MeshLab colours it, then it is saved as a project
        sc = ins.scales[name]
        ms = meshset.meshset_from_animation(anim, positions, field=ins.fields[name], scale=sc)
        meshset.save_project(ms, out / f"{name}.mlp", layer_folder=name, overwrite=True, inputs=inputs)
        report["fields"][name] = {"project": out / f"{name}.mlp", "lo": sc.lo, "hi": sc.hi}
    restored = {n: restore_input_field(ins.fields[n], anim.cleaning) for n in names}
    write_recolor_scripts(out, {n: ins.scales[n] for n in names})
    triangles, _ = anim.polygons.triangles()
    report["all_fields"] = write_all_fields(
        out / "all_fields", anim, triangles, restored, ins.scales,
        restore_input_order(anim.frames if positions is None else positions, anim.cleaning),
    )
    return ShownResult(inspection=ins, written={"folder": out}, report=report)


def inspect_errors(
    source, output, reconstruction=None, *, params=None, frames=None, load_options=None,
    field: str = "error", size=(800, 400), gif: bool = False, fps: float = 12.0, overwrite: bool = False,
) -> ShownResult:
    """Heatmaps of ``field`` (``output/<field>/<frame>.png``, and ``output/<field>.gif`` with ``gif``),
    the per-frame KG plot and ``output/errors.json``: the KG errors, the scale, and per frame MeshLab's
    Hausdorff distance from the reconstruction's vertices to the original surface
    (``meshset.hausdorff_per_frame``) beside our largest vertex error. Needs the ``render`` and
    ``meshlab`` extras. ``report`` is ``errors.json``'s content."""
    inputs = _shown_inputs(source, reconstruction, load_options)
    (out,) = exchange.check_outputs(folders=[output], inputs=inputs, overwrite=overwrite)  # before any work
    extras.check("open3d", "rendering the heatmaps")
    extras.check("pymeshlab", "MeshLab's Hausdorff distance")
    ins = inspect(source, reconstruction, params=params, frames=frames, load_options=load_options)
    scale = ins.scales[field]
    stats = RenderStats()
    width, height = size
    images = render_field(
        ins.anim.frames, ins.reconstructed, ins.anim.faces, ins.fields[field], scale,
        names=ins.anim.names, per_frame_kg=ins.per_frame_kg, width=width, height=height,
        progress=True, stats=stats,
    )
    hausdorff = meshset.hausdorff_per_frame(ins.anim, ins.reconstructed)
    written = {"images": write_images(images, out / field, names=ins.anim.names)}
    if gif:
        written["gif"] = write_images(images, out / f"{field}.gif", fps=fps)
    written["plot"] = per_frame_kg_plot(ins.per_frame_kg, ins.analysis.frame_labels, out / "per_frame_kg.png",
                                        title=_title(source, ins))
    ours = np.linalg.norm(ins.anim.frames - ins.reconstructed, axis=-1).max(axis=1)
    report = {
        "input": str(source),
        "reconstruction": ins.source,
        "kg_error": ins.kg_error,
        "per_frame_kg": ins.per_frame_kg.tolist(),
        "field": field,
        "scale": {"lo": scale.lo, "hi": scale.hi, "kind": scale.kind},
        "frame_labels": [int(x) for x in ins.analysis.frame_labels],
        "max_vertex_error": ours.tolist(),
        "meshlab_hausdorff": hausdorff,
        "render": {"frames": stats.frames, "seconds": round(stats.seconds, 3), "attempts": stats.attempts},
    }
    written["report"] = exchange.write_json(out / "errors.json", report)
    return ShownResult(inspection=ins, written=written, report=report, stats=stats)


# --------------------------------------------------------------------------------------------------
# Cleaning: the sequence written back cleaned (``validate --clean``-style ``clean``, filters/preprocess.py)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CleanResult:
    """What :func:`clean` returns: the loaded (cleaned) ``anim``, the ``output`` (resolved), the files
    ``written``, the ``report`` written beside them (or None) and its ``report_path``."""

    anim: Animation
    output: Path
    written: list
    report: dict | None = None
    report_path: Path | None = None


def clean(
    source, output, *, load_options=None, precision: int | None = None, overwrite: bool = False,
    report: bool = False, meshlab: bool = False,
) -> CleanResult:
    """Load ``source``, clean it identically in every frame (``exchange.load_sequence``) and write the
    cleaned vertices with the input's polygons to ``output`` (a folder: OBJ frames; or a one-file format
    by its suffix; ``exchange.write_sequence(layout="cleaned")``, ``precision`` significant digits).

    ``report``: also ``summary.json`` inside a folder output (``<output>.summary.json`` beside a file),
    ``summary.sequence_summary`` with the files written and, with ``meshlab`` (the ``meshlab`` extra),
    what MeshLab's own cleaning filters remove from frame 1 (``meshset.cleaning_counts``). Every output
    is checked before anything is read.
    """
    options = dict(load_options or {})
    inputs = source_paths(source, options.get("topology"))
    files, folders = exchange.sequence_outputs(output)
    side = side_path(output, "summary.json", folder=bool(folders)) if report else None
    out = exchange.check_outputs(files + [None if folders else side], folders, inputs=inputs,
                                 overwrite=overwrite)[0]
    if meshlab:
        extras.check("pymeshlab", "MeshLab's cleaning counts")
    anim = exchange.load_sequence(source, **options)  # read and cleaned identically in every frame
    counts = meshset.cleaning_counts(anim) if meshlab else None
    written = exchange.write_sequence(out, anim, layout="cleaned", overwrite=overwrite, inputs=inputs,
                                      precision=precision)
    if not report:
        return CleanResult(anim=anim, output=out, written=written)
    rep = summary.sequence_summary(anim, source)
    if counts is not None:
        rep["meshlab_frame1"] = counts
    rep["written"] = [str(p) for p in written]
    path = side_path(out, "summary.json", folder=bool(folders))
    exchange.write_json(path, rep)
    return CleanResult(anim=anim, output=out, written=written, report=rep, report_path=path)
