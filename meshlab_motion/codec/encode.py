"""The encoder's entry points: frames -> temporal fragments -> coded records -> an ``.mmc`` file.

:func:`encode_stream` reads a sequence fragment by fragment and writes the file as the fragments are
coded; :func:`encode_animation` does it for an in-memory animation. How to code is one
:class:`~meshlab_motion.codec.options.EncodeOptions`, passed down untouched. The work is in the
modules named for it:

* ``plan.py`` -- :func:`~meshlab_motion.codec.plan.plan_file`: analysis, fragments, shared sections,
  the rate context, shapes, the jobs (before any fragment is coded);
* ``rate.py`` -- the rate control: the step every fragment takes, the global KG pass's budgets;
* ``fragment_coder.py`` -- one fragment: its transforms, the rate control's evaluations, its record;
* ``shapes.py`` -- the shared shapes and whether they pay off;
* ``shared.py`` -- what encoder and decoder compute identically (bases, shapes), and the call's cache.

Fragments are independent jobs: a ``parallel.Runner`` (one per call: its workers and what they keep
serve both passes) runs them here, in ``workers`` local processes or on a Dask cluster
(``scheduler``) with byte-identical output, results in order. When the source has a ``reader``
(frames in storage every worker sees, ``exchange.open_sequence`` with workers), a job carries only
its fragment's frame range: the worker reads its own frames (:func:`read_job_frames`) and returns its
record; this process ships no positions, and a fragment's second pass goes to the worker that ran
its first (``affinity``: the coder it kept is reused).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshlabMotionError, ParameterError
from ..exchange.atomic import atomic_open
from ..metrics import ErrorAccumulator, kg_error
from ..parallel import Runner
from ..sequence import Animation, FrameSource, checked_frames, restore_input_order
from . import fragments as fr
from .bitstream import (
    FLAG_MOTION,
    MAX_KLT_FRAMES,
    SECTION_NAMES_BY_ID,
    TABLE_ENTRY_SIZE,
    TRAILER_SIZE,
    ContainerWriter,
    unpack_fragment_head,
)
from .compensation import (
    MOTION_SHIFT_PRECISION,
    MotionModel,
    encode_motion_section,
    fit_motion,
    remove_motion,
    rigid_residual_ratio,
)
from .decode import decode_bytes, decode_file
from .entropy import write_blob
from .fragment_coder import EncodeMemo, FragmentContext, Job, curve_job, encode_job, limit_job
from .options import (
    DEFAULT_FRAGMENT_FRAMES,
    FREE_BASIS_WORK,
    KNOB_CLUSTERS,
    KNOB_MARGIN,
    KNOB_PIECES,
    MAX_BASIS_RATIO,
    PILOT_FRAMES,
    PILOT_MIN_FRAMES,
    EncodeOptions,
)
from .plan import (
    Plan,
    draft_plan,
    estimated_bytes,
    finished_plan,
    labels_bytes,
    pilot_contraction,
    pilot_cost,
    pilot_window,
    plan_file,
    planned_bytes,
    shapes_job,
)
from .rate import FRAME_LIMIT_ROUNDS, common_step_budgets, frame_limited
from .shared import CodecCache


def encode_stream(
    source,
    params,
    output=None,
    options: EncodeOptions | None = None,
    *,
    analysis=None,
    progress=None,
    cache: CodecCache | None = None,
    runner: Runner | None = None,
) -> dict:
    """Compress a sequence read fragment by fragment, writing the file as the fragments are coded.

    Parameters
    ----------
    source : FrameSource or Animation
        The frames (``FrameSource.read(start, stop)`` is called once per fragment, plus once over the
        whole sequence by the plan when the motion, the box or frame samples are needed, and once more
        per fragment by the global rate control's first pass). Its surface (polygons, UVs, ...) is
        stored in the ATTRIBUTES section.
    params : method.Params
        Method parameters (clusters, segments, seeds, segment sizes, ...).
    output : path, binary file object, or None
        Where the file goes: a path is written atomically (temporary file beside it, renamed when
        complete); a file object is written sequentially (a pipe works); None keeps the bytes in the
        report (``report["data"]``).
    options : EncodeOptions, optional
        How to code (rate target, time transform, fragments, shapes, workers, ...; checked when built);
        default ``EncodeOptions()``.
    analysis : Labels, optional
        Use its temporal clusters and spatial segments (each cluster's runs are split into fragments).
    progress : callable, optional
        Called with a short status string as work advances: "scan 64/200" (frames read by the plan),
        "measured 3/8" (the global rate pass), "fragment 3/8" (coded and written).
    cache : CodecCache, optional
        Bases to reuse and keep (e.g. for the decode that checks the file); default: this call's own.
    runner : parallel.Runner, optional
        Where the jobs run (workers the caller keeps, e.g. those that read the frames); default: one
        for this call from ``options.workers`` / ``options.scheduler``.

    Returns
    -------
    dict
        ``bytes``, ``bpvf``, ``bytes_by_section``, ``step`` (median over fragments), ``planes``,
        ``kg`` (of the decoded file over the input's vertices), ``fragments`` (per fragment: frames,
        bytes, bpvf, step, kg, KLT columns), ``errors`` (every fragment's figures, merged),
        ``analysis`` (the CodecAnalysis), ``options`` (``options.as_dict()``), ``seconds``; and
        ``data`` when ``output`` is None. With ``options.motion`` other than "off": ``motion``
        (:func:`choose_motion`'s log); when the model is used, ``kg`` and ``errors`` are measured by
        decoding the file (None when it went to a stream), while ``fragments`` keep the figures of the
        frames with the motion removed.
    """
    options = EncodeOptions() if options is None else options
    if not isinstance(options, EncodeOptions):
        raise ParameterError(f"options must be an EncodeOptions, got {type(options).__name__}")
    if isinstance(source, Animation):
        source = FrameSource.from_animation(source)
    if not isinstance(source, FrameSource):
        raise ParameterError(f"source must be a FrameSource or an Animation, got {type(source).__name__}")
    t0 = time.perf_counter()
    choice = None
    with contextlib.ExitStack() as stack:
        if runner is None:
            runner = stack.enter_context(Runner(options.workers, options.scheduler))
        remote = source.reader is not None and not runner.local  # the pilots run on a worker too
        motion, motion_log, source_x, asked, priced = None, None, source, options, None
        plan = None
        if remote and analysis is None:  # the pilots at once, on the workers
            cache = CodecCache() if cache is None else cache
            motion, motion_log, params, choice, plan = pilots_on_workers(
                source, params, options, runner, progress=progress, cache=cache
            )
        elif options.motion != "off":
            cache = CodecCache() if cache is None else cache
            motion, motion_log, priced = choose_motion(source, params, options, cache)
        if motion is not None:  # the frames with the motion removed (by the jobs, with workers)
            options = motion_options(options, motion_log, source.n_frames)
            source = motion_source(source, motion)
            if remote and analysis is None:  # the choice and the shapes again, of those frames
                _, _, params, choice, plan = pilots_on_workers(
                    source, params, options, runner, progress=progress, cache=cache, motion=motion,
                    priced=plan,  # the model's pricing planned these frames (on its worker)
                )
        if plan is None:
            priced_params = params
            if options.choose == "auto" and analysis is None:  # the pilot's bases serve the file too
                cache = CodecCache() if cache is None else cache
                params, choice = choose_params(source, params, options, cache=cache)
            if (priced is not None and analysis is None and options.fragment_frames == DEFAULT_FRAGMENT_FRAMES
                    and params.to_dict() == priced_params.to_dict()):
                plan = priced  # the motion pricing planned this very file (price_motion)
            else:
                plan = plan_file(source, params, options, analysis=analysis, progress=progress, cache=cache,
                                 runner=runner if remote else None, motion=motion)
        t_enc = time.perf_counter()
        if plan.context.rate.measures_first(options.rate_scope) and len(plan.jobs) > 1:
            measure_budgets(plan, source, options, progress, runner=runner)
        if block_worth_pricing(plan, source, options, analysis):
            plan, reports, size, data = priced_against_block(plan, source, params, output, options, progress,
                                                             cache=cache, runner=runner, motion=motion)
        else:
            reports, size, data = write_fragments(plan, source, output, options, progress, runner=runner)
    seconds = {**plan.seconds, "fragments": time.perf_counter() - t_enc, "encode": time.perf_counter() - t0}
    report = file_report(plan, reports, size, source, asked)  # the options asked for (not Y's target)
    report["seconds"] = seconds
    if choice is not None:
        report["choice"] = choice
        seconds["choice"] = choice["seconds"]
    report["params"] = params.to_dict()
    if motion_log is not None:
        report["motion"] = motion_log
    if motion is not None:  # the fragments' figures are of the frames with the motion removed
        measured = _measured_errors(data if output is None else output, source_x, cache)
        if measured is not None:
            report["kg"], report["errors"] = measured["kg_error"], measured
        else:  # the fragments' figures are not the file's: none (pipeline.compress decodes the file)
            report["kg"], report["errors"] = None, None
            motion_log["kg"] = "not measured: the file went to a stream"
    if output is None:
        report["data"] = data
    rate = options.rate
    if rate.kind == "target_bpvf" and report["bpvf"] > rate.value:  # pragma: no cover - budgets guarantee
        raise ParameterError(f"cannot reach {rate.value} bpvf")
    return report


#: The default fragments are priced against one block (:func:`block_worth_pricing`) when there are at
#: most this many: every default cut of a sequence one block can code (``MAX_KLT_FRAMES``; both files
#: are held in memory, the block's positions bounded by ``BLOCK_PRICED_BYTES``). It was 8 (512 frames)
#: until 2026-12-25: a 1,000-frame robot arm was then 8.7 % larger than one block at KG 0.1 %
#: (docs/codec.md, "Long sequences") ...
BLOCK_PRICED_FRAGMENTS = MAX_KLT_FRAMES // DEFAULT_FRAGMENT_FRAMES
#: ... and their KG at the global rate pass's common step differ by at least this ratio (max / min),
#: and the one block's positions (float64) take at most ``BLOCK_PRICED_BYTES``. 1: whenever the pass
#: ran (max / min >= 1). It was 1.5 (only fragments of unequal errors, where they cost up to 19 % more),
#: but fragments of even errors still pay their heads, table entries and weights: on the tuning corpus
#: (first 256 frames, KG 0.5 / 0.2 / 0.1 %) robot-arm +2.6 / +2.2 / +1.9 %, cloth-flag +0.9 % at 0.5
#: and +2.3 % at 0.1 over one block, none of them priced; priced always, the file is the smaller of the
#: two for +10 to +24 % of the encode's CPU (robot-arm, cloth-flag) on the sequences it adds.
BLOCK_PRICED_SPREAD = 1.0
BLOCK_PRICED_BYTES = 256 << 20

#: Frames of the motion model's pilot window where the plans price nothing (``price_motion``).
MOTION_PILOT_FRAMES = 64
#: The model is kept when the file's estimate with it is smaller by more than this fraction. The plans'
#: estimate (``plan.planned_bytes``) of on / off against the whole files' (tuning set, first 200 frames,
#: KG 0.5 / 0.2 / 0.1 %): robot-arm 0.80 / 0.60 / 0.49 against 0.78 / 0.58 / 0.47, quadruped-actions
#: 1.02 / 0.93 / 0.85 against 1.03 / 0.93 / 0.84, softbody-cube 1.08 / 1.11 / 1.01 against 1.06 / 0.93
#: / 1.03 (/work/lab/pilot17/REPORT.md); the window pilot this replaced needed 5 %.
MOTION_MARGIN = 0.02


class MotionRead:
    """``read(start, stop)`` of a source with the motion removed (``compensation.remove_motion``);
    picklable."""

    def __init__(self, read, model: MotionModel):
        self.read, self.model = read, model

    def __call__(self, start: int, stop: int) -> np.ndarray:
        X = np.asarray(self.read(start, stop), dtype=np.float64)
        return remove_motion(X, self.model, np.arange(start, stop))


def motion_source(source: FrameSource, model: MotionModel) -> FrameSource:
    """``source`` with the motion of ``model`` removed from every frame read (what the fragments
    code); a source whose jobs read their own frames (a ``reader``) keeps one, which removes the
    motion from what it reads."""
    reader = None if source.reader is None else MotionRead(source.reader, model)
    return dataclasses.replace(source, read=MotionRead(source.read, model), reader=reader)


def _input_den(source: FrameSource, X: np.ndarray, a: int) -> float:
    """KG denominator of frames ``X`` (from ``a``) over the input's vertices, as a fragment's coder
    computes it (``FragmentCoder.den``)."""
    removed = np.ascontiguousarray(source.cleaning.removed_positions[a : a + X.shape[0]])
    Xin = restore_input_order(X, source.cleaning, removed)
    C = Xin - Xin.mean(axis=1, keepdims=True)
    return float((C**2).sum())


def fit_motion_dens(source: FrameSource, options: EncodeOptions) -> tuple[MotionModel, float, float]:
    """``(model, den, den_removed)``: the motion model (``compensation.fit_motion``) and the KG
    denominators of the frames and of the frames with its motion removed, in the fit's one read of the
    frames (block by block: each block's motion is fitted before it is removed). Reading the frames
    once more for the denominators was 27 of the motion decision's 90 s on 1,000 x 50k (docs/scale.md)."""
    dens = [0.0, 0.0]

    def visit(a: int, X: np.ndarray, model: MotionModel) -> None:
        dens[0] += _input_den(source, X, a)
        dens[1] += _input_den(source, remove_motion(X, model, np.arange(a, a + X.shape[0])), a)

    step = motion_shift_step(source, options)
    model = fit_motion(source, options.motion_parts, shift_step=step, visit=visit)
    return model, dens[0], dens[1]


def motion_options(options: EncodeOptions, log: dict, n_frames: int) -> EncodeOptions:
    """``options`` for the frames with the motion removed: a KG target scaled by the denominators'
    ratio and over the error's measured contraction once the motion is put back (``log["contraction"]``,
    :func:`measured_contraction`; the model's linear parts are blends of rotations: an error is at most
    as large there), so that the coded squared error is the one the target allows for the input;
    without motion compensation (the frames have it removed already). The per-frame bound in force
    on the ``n_frames`` frames stays the input's (resolved against the target asked for, not the
    scaled one): the fragments keep it in the frames coded against the input's own frames' spread
    (``FragmentCoder._frame_dens``), and the error only shrinks on the way back."""
    changes = {"motion": "off", "max_frame_kg": options.frame_bound_for(n_frames)}
    if options.rate.kind == "target_kg":  # over the measured contraction too (measured_contraction)
        ratio = log["den"] / max(log["den_removed"], 1e-300) / log.get("contraction", 1.0)
        changes["target_kg"] = options.rate.value * float(np.sqrt(ratio))
    return options.replace(**changes)


#: The motion model's translation step in units of the error the rate target allows per coordinate
#: (RMS, ``motion_shift_step``): the fragments code its rounding, a finer step costs the MOTION
#: section more. Measured on robot-arm's first 128 frames (tuning set) at KG 0.5 / 0.2 / 0.1 %:
#: 0.5 -> 7692 / 8744 / 9557 B, 1 -> 7298 / 8361 / 9164, 2 -> 7049 / 8103 / 8923, 4 -> 7114 / 8213 /
#: 9015 (a fixed 2**-10 of the diagonal: 8157 B at 0.2 %).
MOTION_STEP_FACTOR = 2.0


def motion_shift_step(source: FrameSource, options: EncodeOptions) -> float | None:
    """The translation step of the motion model for ``options``' rate target: ``MOTION_STEP_FACTOR`` x
    the RMS error per coordinate it allows -- ``target_kg``: the KG times the RMS spread of the frames
    about their centroids (frames sampled over the sequence); ``step`` / ``quality``: the step over
    sqrt(12) (a uniform quantizer's error); None for ``target_bpvf`` (``MOTION_SHIFT_PRECISION``)."""
    rate = options.rate
    F = source.n_frames
    idx = np.unique(np.linspace(0, F - 1, min(F, 16)).astype(np.int64))
    X = np.stack([source.frames(int(i), int(i) + 1)[0] for i in idx])
    if rate.kind == "target_kg":
        spread = float(np.sqrt(((X - X.mean(axis=1, keepdims=True)) ** 2).mean()))
        return MOTION_STEP_FACTOR * rate.value / 100.0 * spread
    if rate.kind in ("step", "quality"):
        step = rate.value
        if rate.kind == "quality":
            flat = X.reshape(-1, 3)
            step = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) * 2.0 ** -rate.value
        return MOTION_STEP_FACTOR * step / np.sqrt(12.0)
    return None


#: The cheap test (:func:`motion_test`) leaves the mode off without a model or a pilot on fewer frames
#: than this (its ``MOTION_TEST_FRAMES`` distinct frames). Below ``MOTION_PILOT_FRAMES`` the pilot is the
#: whole sequence coded both ways. It was 64 (one default fragment, "the section is not carried"), which
#: turned the mode off on every short clip: tuning set, 48 frames (100..147), ``--motion on`` against off
#: at KG 0.5 / 0.2 / 0.1 %: robot-arm 0.85 / 0.71 / 0.61 x, quadruped-actions 1.02 / 0.97 / 0.90 x.
MOTION_MIN_FRAMES = 16
#: ... or where the rigid parts leave more than this fraction of the proxy's bits
#: (``compensation.rigid_residual_ratio``; tuning set, first 200 frames, at KG 0.5 / 0.2 / 0.1 %: the
#: wins robot-arm 0.25-0.29, quadruped-actions 0.52, face-rig 0.68, softbody-cube 0.71-0.77, cow
#: 0.81-0.84; the losses the sample creature 0.85, gait-trot 0.90, ocean and wave-pool 1.00,
#: cloth-flag, cloth-drape and deform-stack 1.5-2.2).
MOTION_TEST_RATIO = 0.87
#: Under a per-frame bound (``--max-frame-kg``) :func:`motion_test` says off on more than
#: ``MOTION_PILOT_FRAMES`` frames, where the plans price two pilot fragments and miss the one the bound
#: makes dearest: tuning set, frames 60..219 at KG 0.2 % with ``--max-frame-kg auto``, the model kept
#: made humanoid-actions 90,571 B against 74,217 without (its last fragment 21 kB with 10 corrected
#: frames, 1 kB unbounded; the plans estimated 69,912 with, 84,867 without), though it made robot-arm
#: 13,037 B against 25,399 and quadruped-actions 48,601 against 52,583. ``--motion on`` keeps the bound.
#: Frames of the cheap test, spread over the sequence (as ``motion_shift_step`` samples them).
MOTION_TEST_FRAMES = 16


def motion_test(source: FrameSource, options: EncodeOptions) -> dict:
    """The cheap test before any model or pilot of ``--motion auto``: ``{"chosen": "off" | "pilot",
    "summary", "reason", ...}``. Off at a ``target_bpvf`` (the pilot compares sizes at one error), under
    a per-frame bound on more than ``MOTION_PILOT_FRAMES`` frames (measured above ``MOTION_TEST_FRAMES``), on
    fewer than ``MOTION_MIN_FRAMES`` frames, or where the rigid parts of ``MOTION_TEST_FRAMES`` frames spread
    over the sequence leave a ``rigid_ratio`` of the proxy's bits (``compensation.rigid_residual_ratio``
    at the rate target's step, on a few GFT patches) above ``MOTION_TEST_RATIO``; otherwise the pilot
    decides. Measured: 0.12-0.30 s CPU on the tuning set (2.5-10k vertices)."""
    F = source.n_frames
    if F < MOTION_MIN_FRAMES:
        why = f"{F} frames are too few to carry a model (needs {MOTION_MIN_FRAMES})"
        return {"chosen": "off", "summary": why, "reason": f"motion off: {why}"}
    if options.rate.kind == "target_bpvf":
        why = "the pilot compares sizes at an error, not at a bpvf target"
        return {"chosen": "off", "summary": why, "reason": f"motion off: {why}"}
    if F > MOTION_PILOT_FRAMES and options.frame_bound_for(F) is not None:
        why = (f"the per-frame bound (--max-frame-kg) on more than {MOTION_PILOT_FRAMES} frames: the pricing "
               "does not see the fragments it makes dearest (--motion on keeps the bound)")
        return {"chosen": "off", "summary": why, "reason": f"motion off: {why}"}
    idx = np.unique(np.linspace(0, F - 1, min(F, MOTION_TEST_FRAMES)).astype(np.int64))
    sample = np.stack([source.frames(int(i), int(i) + 1)[0] for i in idx])
    step = _test_step(sample, options)
    ratio, labels = rigid_residual_ratio(sample, source.faces, options.motion_parts, step)
    parts = int(labels.max()) + 1
    go = ratio <= MOTION_TEST_RATIO
    summary = (f"{parts} rigid parts leave {ratio:.2f} of the motion's coded size in {idx.size} frames "
               f"(a pilot needs <= {MOTION_TEST_RATIO:g})")
    return {"chosen": "pilot" if go else "off", "rigid_ratio": float(ratio), "test_parts": parts,
            "summary": summary, "reason": f"motion {'tried' if go else 'off'}: {summary}"}


def _test_step(sample: np.ndarray, options: EncodeOptions) -> float:
    """The quantizer step of the cheap test at ``options``' rate target: a KG target's RMS error per
    coordinate times sqrt(12); a step as given; a quality's step of the sample's box (otherwise
    ``MOTION_SHIFT_PRECISION`` of the box's diagonal)."""
    rate = options.rate
    flat = sample.reshape(-1, 3)
    diag = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) or 1.0
    if rate.kind == "target_kg":
        spread = float(np.sqrt(((sample - sample.mean(axis=1, keepdims=True)) ** 2).mean()))
        return max(rate.value / 100.0 * spread * float(np.sqrt(12.0)), 1e-12 * diag)
    if rate.kind == "step":
        return float(rate.value)
    if rate.kind == "quality":
        return diag * 2.0 ** -rate.value
    return MOTION_SHIFT_PRECISION * diag


def choose_motion(source: FrameSource, params, options: EncodeOptions, cache: CodecCache):
    """``(model or None, log, plan or None)``: the motion model (``compensation.fit_motion``,
    ``options.motion_parts``) and, with ``options.motion == "auto"``, whether it is kept: first
    :func:`motion_test` (off there without a model: a bpvf target, too few frames, or the rigid
    parts explain too little), then both files priced as they will be written (:func:`price_motion`)
    and the model kept when the one with it is smaller by more than ``MOTION_MARGIN``. ``plan``: the
    winner's plan at the default fragment length (:func:`price_motion`; None without that pricing),
    which the file reuses when its options and parameters are those priced. ``log``: ``chosen``,
    ``parts``, ``section_bytes``, the estimates, ``den`` / ``den_removed`` (the KG denominators with and
    without the motion, where the model is fitted), ``seconds``."""
    t = time.perf_counter()
    model, log = fitted_motion(source, params, options, cache)
    if model is None or options.motion == "on":
        return model, {**log, "seconds": time.perf_counter() - t}, None
    keep, plan = price_motion(source, params, options, cache, model, log)
    return motion_decided(source, options, model, keep, plan, log, t)


def fitted_motion(source: FrameSource, params, options: EncodeOptions, cache: CodecCache):
    """:func:`choose_motion` up to the pricing: ``(model or None, log)`` -- None where
    :func:`motion_test` says off (``options.motion == "auto"``); the model fitted, its section's bytes,
    the KG denominators and its measured contraction otherwise (``log["chosen"]`` set for "on"; where
    the whole clip is the pilot, :func:`price_motion`'s pilot with the model measures it:
    :func:`contraction_deferred`)."""
    if options.motion == "auto":
        test = motion_test(source, options)
        if test["chosen"] == "off":
            return None, {"mode": "auto", **test}
    model, den, den_removed = fit_motion_dens(source, options)
    section = len(encode_motion_section(model))
    log = {"mode": options.motion, "parts": model.n_parts, "section_bytes": section}
    log["den"], log["den_removed"] = den, den_removed
    if not contraction_deferred(source, options):
        model = measured_contraction(source, params, options, cache, model, log)
    if options.motion == "on":
        log.update(chosen="on", reason="asked for (motion on)")
    else:
        log["test"] = test
    return model, log


def one_pricing_fragment(n_frames: int) -> bool:
    """Whether :func:`price_motion` sees one fragment at the default length (``pricing_options``; a
    motion cut does not change the count): its plans would price nothing, the window decides."""
    return n_frames <= DEFAULT_FRAGMENT_FRAMES


def contraction_deferred(source: FrameSource, options: EncodeOptions) -> bool:
    """Whether ``--motion auto`` prices the model before its contraction is measured: on a clip of at
    most ``MOTION_PILOT_FRAMES`` frames the pilot is the whole clip, and the contraction's own pilot
    (one more coding and decoding of it) would double what a model turned down costs; the file with
    it is priced at contraction 1 (at most the error the input sees: priced a little large), and that
    pilot, decoded, measures the contraction (``plan.pilot_cost`` with the model)."""
    # one default fragment (the window decides), the pilot's window the whole clip, and a KG target
    # (the only one the contraction scales: measured_contraction measures nothing at the others)
    F = source.n_frames
    return (options.motion == "auto" and one_pricing_fragment(F) and F <= MOTION_PILOT_FRAMES
            and options.rate.kind == "target_kg")


def motion_decided(source: FrameSource, options: EncodeOptions, model: MotionModel, keep: bool, plan,
                   log: dict, started: float):
    """:func:`choose_motion`'s result once :func:`price_motion` has decided ``keep`` (the contraction
    the pricing's pilot measured set then where it was deferred: :func:`contraction_deferred`)."""
    if not keep:
        del log["den"], log["den_removed"]
        if contraction_deferred(source, options):  # the pricing's measure of a model turned down
            log.pop("contraction", None)
    elif contraction_deferred(source, options):  # measured by the pricing's pilot with the model
        model = dataclasses.replace(model, contraction=log["contraction"])
    log["seconds"] = time.perf_counter() - started
    return (model if keep else None), log, plan


def measured_contraction(source: FrameSource, params, options: EncodeOptions, cache: CodecCache,
                         model: MotionModel, log: dict) -> MotionModel:
    """``model`` with its ``contraction`` measured at a KG target (``plan.pilot_contraction``: the middle
    ``MOTION_PILOT_FRAMES`` frames with the motion removed, coded and decoded), in ``log`` too: the
    fragments then aim at the error the input sees (``motion_options``; the check decode of every
    fragment measures it, ``fragment_coder.decoded_error2``). Measured on cow at KG 0.5 %: the file at
    KG 0.474 % without it (every fragment's error shrank by 0.88-0.95 where parts meet)."""
    if options.rate.kind != "target_kg":
        return model
    a, b = pilot_window(source.n_frames, MOTION_PILOT_FRAMES)
    Y = remove_motion(source.frames(a, b), model, np.arange(a, b))
    at = motion_options(pricing_options(options).replace(max_frame_kg=None), log, source.n_frames)  # a ratio
    c = pilot_contraction(motion_source(source, model), params, at, EncodeMemo(cache), Y, a, model)
    log["contraction"] = c
    return dataclasses.replace(model, contraction=c)


def pricing_options(options: EncodeOptions) -> EncodeOptions:
    """The options :func:`price_motion` prices both files with: ``options`` without motion
    compensation and at the default fragment length, so that the choice is the same for every
    fragment length asked for (one block included)."""
    return options.replace(motion="off", fragment_frames=DEFAULT_FRAGMENT_FRAMES)


def price_motion(source: FrameSource, params, options: EncodeOptions, cache: CodecCache, model: MotionModel,
                 log: dict, *, off=None, on=None):
    """``(keep, plan)``: whether the model ``model`` is kept, the file with it (its MOTION section,
    the frames with the motion removed at the target scaled by ``log``'s denominators) against the
    file without, each priced by its own plan at the default fragment length
    (:func:`pricing_options`, ``plan.planned_bytes``: the shared sections -- shapes included -- as
    they will be written plus each fragment at the shapes choice's pilot record); ``plan`` is the
    winner's, for the file to reuse. Where a plan prices nothing (a single fragment, several
    segments, no shapes), the middle ``MOTION_PILOT_FRAMES`` frames coded as one fragment both ways
    (``plan.pilot_cost``) and scaled to the sequence decide instead (``plan`` None). Fills ``log``.
    ``off`` / ``on``: those plans made already (:func:`pilots_on_workers`: on two workers at once)."""
    F = source.n_frames
    section = log["section_bytes"]
    quick = pricing_options(options)
    est = {"off": None}
    if not one_pricing_fragment(F):  # (one fragment: the plans would price nothing)
        plans = {"off": plan_file(source, params, quick, cache=cache) if off is None else off,
                 "on": priced_on_plan(source, params, options, cache, model, log) if on is None else on}
        est = {k: planned_bytes(p) for k, p in plans.items()}
    if None not in est.values():
        how = f"{len(plans['off'].jobs)} fragments planned"
        window = None
    else:  # no pilot in the plans: the middle window as one fragment both ways
        plans = None
        # without a per-frame bound: both ways alike, and its corrections were 15 of the 26 s of a
        # 48-frame, 10k-vertex clip's encode (humanoid-actions, tuning set); nothing priced is reused
        quick = quick.replace(max_frame_kg=None)
        a, b = window = pilot_window(F, MOTION_PILOT_FRAMES)
        X = source.frames(a, b)
        Y = remove_motion(X, model, np.arange(a, b))
        off = pilot_cost(source, params, quick, EncodeMemo(cache), X, a)
        # (on a clip of at most 64 frames these equal log's: fit_motion reads blocks of 64 frames)
        dx, dy = _input_den(source, X, a), _input_den(source, Y, a)
        window_opts = motion_options(quick, {"den": dx, "den_removed": dy,
                                             "contraction": log.get("contraction", 1.0)}, F)
        deferred = contraction_deferred(source, options)  # measured on this pilot: one coding less
        on = pilot_cost(motion_source(source, model), params, window_opts, EncodeMemo(cache), Y, a,
                        model=model if deferred else None)
        if deferred:
            log["contraction"] = on["contraction"]
        est = {"off": int(off["bytes"] * F / (b - a)), "on": int(on["bytes"] * F / (b - a) + section)}
        log.update(window=[a, b], pilot_bytes={"off": off["bytes"], "on": on["bytes"]})
        how = f"frames {a}..{b - 1} coded {off['bytes']} B without, {on['bytes']} B with"
    keep = est["on"] < (1.0 - MOTION_MARGIN) * est["off"]
    test = log["test"]
    log.update(
        chosen="on" if keep else "off", estimated_bytes=est, priced="plans" if window is None else "window",
        reason=(f"motion {'on' if keep else 'off'}: {test['summary']}; {how}, {model.n_parts} parts "
                f"({section} B of model): estimated {est['off']} B without, {est['on']} B with"),
    )
    return keep, (None if plans is None else plans["on" if keep else "off"])


def priced_on_plan(source: FrameSource, params, options: EncodeOptions, cache: CodecCache, model: MotionModel,
                   log: dict):
    """:func:`price_motion`'s plan of the file with ``model``: the frames with the motion removed at the
    default fragment length and the target ``log`` scales (:func:`motion_options`)."""
    on_opts = motion_options(pricing_options(options), log, source.n_frames)
    return plan_file(motion_source(source, model), params, on_opts, cache=cache, motion=model)


def _measured_errors(file, source: FrameSource, cache: CodecCache | None) -> dict | None:
    """The error figures (``ErrorAccumulator.report``) of a written file (bytes or a path; None for a
    stream) against ``source``, over the input's vertices, fragment by fragment as decoded."""
    if not isinstance(file, (bytes, bytearray, str, Path)):
        return None
    acc = ErrorAccumulator()
    done = [0]

    def sink(block, total):
        a = done[0]
        X = source.frames(a, a + block.frames.shape[0])
        removed = np.ascontiguousarray(source.cleaning.removed_positions[a : a + X.shape[0]])
        acc.add(restore_input_order(X, source.cleaning, removed),
                restore_input_order(block.frames, source.cleaning, removed))
        done[0] = a + X.shape[0]

    if isinstance(file, (bytes, bytearray)):
        anim = decode_bytes(bytes(file), cache=cache).animation
        for a in range(0, anim.n_frames, 64):
            sink(Animation(anim.frames[a : a + 64], anim.faces, anim.names[a : a + 64]), anim.n_frames)
    else:
        decode_file(file, cache=cache, sink=sink)
    return acc.report()


def choose_params(
    source: FrameSource,
    params,
    options: EncodeOptions,
    *,
    cache: CodecCache | None = None,
    pieces=KNOB_PIECES,
    clusters=KNOB_CLUSTERS,
    pilot_frames: int | None = None,
):
    """The method parameters to code ``source`` with, chosen by measured size at ``options``' rate target.

    The pilot is the middle ``pilot_frames`` frames (default ``PILOT_FRAMES``, ``plan.pilot_window``),
    coded as one fragment at each piece size of ``pieces`` (``max_segment_vertices``) in turn: the
    first is the fixed default, and the sizes after one that beat it are not tried
    (``plan.pilot_cost``: records only, no check decode, every KLT column sent). Every candidate
    ``(clusters, piece size)`` is priced over the whole sequence (``plan.estimated_bytes``) by what
    differs between candidates: the LABELS section and table entries of its own analysis
    (``fragments.analyse_source``), its piece size's record bytes per frame, and, when the
    candidates' fragment counts differ, the cost of a cut per fragment beyond the first (the default's
    window coded in two halves, less in one). Temporal clusters (one motion scan) are priced with the
    best piece size, and only where shared shapes do not apply (``options.shapes == 0`` or a single
    fragment): S > 1 codes without them, which the pilot does not measure -- elsewhere they are listed
    unpriced. The smallest wins -- the fixed default unless another is smaller by more than
    ``KNOB_MARGIN``. Within the time budget: no pilot on fewer than ``PILOT_MIN_FRAMES x pilot_frames``
    frames (the default kept), and a piece size whose bases take more than ``MAX_BASIS_RATIO`` times
    the default's work (sum of cubed piece sizes) and more than ``FREE_BASIS_WORK`` is not tried
    (listed with the ratio): the decoder rebuilds those bases too.

    Returns
    -------
    params : method.Params
        ``params`` with the winner's ``clusters`` and ``max_segment_vertices``.
    choice : dict
        ``chosen``, ``reason`` (one line), ``window`` ``[a, b)``, ``cut_bytes``, ``candidates`` (per
        candidate: ``name``, ``clusters``, ``segments``, ``max_segment_vertices``, ``n_fragments``,
        ``labels_bytes``, ``estimated_bytes`` and ``estimated_bpvf`` (records, labels and table:
        the sections every candidate shares are left out), the pilot's ``kg`` and ``step``
        at the target and its record ``pilot_bytes``), ``gain_percent`` (over the fixed default),
        ``seconds``.
    """
    t = time.perf_counter()
    F, N = source.n_frames, source.n_vertices
    for s in clusters:
        dataclasses.replace(params, clusters=s).check(F, N)  # before any frame is read
    P_max = PILOT_FRAMES if pilot_frames is None else pilot_frames
    base_m = pieces[0]
    if F < PILOT_MIN_FRAMES * P_max:  # a pilot would cost more than the time budget allows
        name = f"S={params.clusters} pieces<={params.max_segment_vertices}"
        reason = (f"kept the fixed default {name}: {F} frames are too few for a pilot within the time budget "
                  f"(it needs {PILOT_MIN_FRAMES * P_max})")
        return params, {"chosen": name, "reason": reason, "window": None, "cut_bytes": None,
                        "gain_percent": 0.0, "candidates": [], "seconds": time.perf_counter() - t}
    a, b = pilot_window(F, P_max)
    pilot = _Pilot(source, params, options, CodecCache() if cache is None else cache, (a, b))
    coded, skipped = pilot.code_piece_sizes(pieces)

    # shared shapes need one segmentation (plan.add_shapes): S > 1 codes without them, which a pilot
    # of one fragment does not measure -- then S > 1 is listed, not priced
    temporal = [s for s in dict.fromkeys(clusters) if s > 1]
    shapes_apply = options.shapes > 0 and pilot.analysis(1, base_m)[1].n_fragments > 1
    scanned = fr.scan(source, trajectories=True) if temporal and not shapes_apply else None
    m_best = min(coded, key=lambda k: coded[k]["bytes"] + labels_bytes(pilot.analysis(1, k)[1], source.faces))
    counts = {pilot.analysis(1, m)[1].n_fragments for m in coded}
    if scanned is not None:
        counts |= {pilot.analysis(s, m_best, scanned)[1].n_fragments for s in temporal}
    # a cut is priced only when the candidates' fragment counts differ
    cut = 0.0
    if b - a >= 2 and len(counts) > 1:
        cut = float(pilot.cost(base_m, 2)["bytes"] - coded[base_m]["bytes"])
    rows = [pilot.candidate(1, m, coded[m], cut) for m in coded]
    if scanned is not None:
        rows += [pilot.candidate(s, m_best, coded[m_best], cut) for s in temporal]
    unpriced = [] if scanned is not None else [
        {"name": f"S={s} pieces<={m_best}", "clusters": s, "segments": params.segments,
         "max_segment_vertices": m_best, "estimated_bytes": None,
         "note": "not priced: S > 1 codes without the shared shapes, which the pilot does not measure"}
        for s in temporal
    ]
    base, best, gain = _pick(rows)
    chosen = best["params"]
    for r in rows:
        r.pop("params")
    priced = f"a cut {cut:.0f} B" if len(counts) > 1 else "no cut priced (same fragment counts)"
    reason = _choice_reason(options, (a, b), priced, rows, unpriced, skipped, best, base, gain)
    return chosen, {
        "chosen": best["name"], "reason": reason, "window": [a, b], "cut_bytes": cut, "gain_percent": gain,
        "candidates": rows + skipped + unpriced, "seconds": time.perf_counter() - t,
    }


class _Pilot:
    """The pilot of :func:`choose_params`: frames ``window = [a, b)`` of ``source``, the analysis of
    every candidate ``(clusters, piece size)`` (made once), and the pilot coded at a piece size."""

    def __init__(self, source: FrameSource, params, options: EncodeOptions, cache: CodecCache, window):
        self.source, self.params, self.options, self.cache = source, params, options, cache
        self.a, self.b = window
        self.X = source.frames(self.a, self.b)
        # every KLT column sent: a third of the time, the same order on cow and generated sequences
        self.quick = options.replace(klt_search=False)
        self.analyses: dict = {}

    def analysis(self, s: int, m: int, scanned=None):
        """``(params, CodecAnalysis)`` of ``clusters = s``, ``max_segment_vertices = m``."""
        if (s, m) not in self.analyses:
            p = dataclasses.replace(self.params, clusters=s, max_segment_vertices=m)
            self.analyses[s, m] = p, fr.analyse_source(
                self.source, p, fragment_frames=self.options.fragment_frames,
                boundaries=self.options.boundaries, scanned=scanned,
            )
        return self.analyses[s, m]

    def basis_work(self, m: int) -> float:
        """Sum of cubed piece sizes: the eigenbases' work, encoder's and decoder's."""
        labels = self.analysis(1, m)[1].segment_labels
        return float(sum((np.bincount(g).astype(float) ** 3).sum() for g in labels))

    def cost(self, m: int, parts: int = 1) -> dict:
        """The pilot coded at piece size ``m`` in ``parts`` fragments (``plan.pilot_cost``)."""
        p = dataclasses.replace(self.params, max_segment_vertices=m)
        return pilot_cost(self.source, p, self.quick, EncodeMemo(self.cache), self.X, self.a, parts)

    def code_piece_sizes(self, pieces) -> tuple[dict, list]:
        """The pilot at each piece size in turn, the first the default, until one beats it:
        ``({m: pilot cost}, [rows of the sizes not tried])``."""
        N = self.source.n_vertices
        base_m = pieces[0]
        coded: dict = {}
        skipped = []
        w0 = self.basis_work(base_m)
        for m in pieces:
            if any(min(m, N) == min(k, N) for k in coded):  # pieces >= N: one piece, as a size before
                continue
            w = self.basis_work(m)
            if m != base_m and w > max(MAX_BASIS_RATIO * w0, FREE_BASIS_WORK):
                skipped.append({"name": f"S=1 pieces<={m}", "clusters": 1, "segments": self.params.segments,
                                "max_segment_vertices": m, "estimated_bytes": None,
                                "note": f"not tried: its bases take {w / w0:.1f}x the default's work (encode "
                                        "and decode time)"})
                continue
            coded[m] = self.cost(m)
            if min(coded, key=lambda k: coded[k]["bytes"]) != next(iter(coded)):
                break  # a size beat the default: the sizes beyond are not tried
        return coded, skipped

    def candidate(self, s: int, m: int, coded: dict, cut: float) -> dict:
        """The row of candidate ``(s, m)``: its side information and its pilot scaled to the sequence."""
        source = self.source
        F, P = source.n_frames, self.b - self.a
        p, ca = self.analysis(s, m)
        labels = labels_bytes(ca, source.faces)
        side = labels + TABLE_ENTRY_SIZE * ca.n_fragments
        est = estimated_bytes(side, coded["bytes"] / P, cut, F, ca.n_fragments)
        return {
            "name": f"S={s} pieces<={m}", "clusters": s, "segments": p.segments, "max_segment_vertices": m,
            "n_fragments": ca.n_fragments, "labels_bytes": labels, "estimated_bytes": int(round(est)),
            "estimated_bpvf": bpvf(est, F, source.cleaning.n_original), "kg": coded["kg"],
            "step": coded["step"], "pilot_bytes": coded["bytes"], "params": p,
        }


def _pick(rows: list[dict]) -> tuple[dict, dict, float]:
    """``(base, best, gain percent)``: the smallest estimate wins unless it is within ``KNOB_MARGIN`` of
    the fixed default's (``rows[0]``)."""
    base = rows[0]
    best = min(rows, key=lambda r: r["estimated_bytes"])
    if best is not base and best["estimated_bytes"] >= (1.0 - KNOB_MARGIN) * base["estimated_bytes"]:
        best = base
    return base, best, 100.0 * (1.0 - best["estimated_bytes"] / base["estimated_bytes"])


def _choice_reason(options, window, priced: str, rows, unpriced, skipped, best, base, gain: float) -> str:
    """:func:`choose_params`' one line: what was kept or chosen, and why."""
    a, b = window
    target = ", ".join(f"{k} {v:g}" for k, v in options.rate.as_dict().items())
    listed = "; ".join(f"{r['name']} {r['estimated_bytes']}" for r in rows)
    why = f"pilot frames {a + 1}-{b} at {target}, {priced}; pilot bytes scaled to the sequence: {listed}"
    if unpriced:
        why += f"; {', '.join(r['name'] for r in unpriced)} not priced (no shared shapes with S > 1)"
    for r in skipped:
        why += f"; {r['name']} {r['note']}"
    if best is base:
        return (f"kept the fixed default {base['name']}: no candidate smaller by more than "
                f"{100 * KNOB_MARGIN:g} % ({why})")
    return f"chose {best['name']}: {gain:.1f} % smaller than the fixed default {base['name']} ({why})"


@dataclass(frozen=True, eq=False)
class ReadingContext:
    """What a job that reads its own frames receives (picklable, sent once per worker): the fragment
    context, the source's ``reader`` and what checking its frames needs (``sequence.checked_frames``)."""

    context: FragmentContext
    reader: object
    n_vertices: int
    names: tuple


def call_job(fn, args: tuple):
    """``fn(*args)``: jobs of several functions in one ``Runner.run_ordered`` pass (run at once)."""
    return fn(*args)


def motion_job(source: FrameSource, params, options: EncodeOptions):
    """:func:`choose_motion` as a job (``parallel.Runner``; its bases go to the worker's own cache):
    ``(model or None, log, plan or None)``, the plan the file's when the model is kept."""
    model, log, plan = choose_motion(source, params, options, CodecCache())
    return model, log, (plan if model is not None else None)


def motion_on_job(source: FrameSource, params, options: EncodeOptions):
    """:func:`choose_motion` up to the plan of the file with the model (:func:`fitted_motion`, then
    :func:`priced_on_plan`, except on one pricing fragment, where the parent's window decides), as a
    job: ``(model or None, log, plan of the file with it or None)``; the file without it is planned
    beside it (``pilots_on_workers``), and the parent decides."""
    cache = CodecCache()
    model, log = fitted_motion(source, params, options, cache)
    if model is None or options.motion == "on" or one_pricing_fragment(source.n_frames):
        return model, log, None
    return model, log, priced_on_plan(source, params, options, cache, model, log)


def pilots_on_workers(source: FrameSource, params, options: EncodeOptions, runner: Runner, *,
                      progress=None, cache: CodecCache | None = None, motion=None, priced=None):
    """The encoder's pilots as jobs run at once on ``runner``'s workers, the frames read by the jobs:
    the parameter choice (:func:`choose_params`, ``options.choose == "auto"``), the shapes' choice of
    the plan with ``params`` (``plan.shapes_job``) and the motion decision (:func:`motion_job`,
    ``options.motion`` not "off"). Each used to wait for the one before, whose result it takes; they are
    started together on what the usual outcome is -- the motion model left out and ``params`` kept --
    and a pilot whose premise the results refute runs again after them: with the chosen parameters
    (the shapes' choice, ``plan.plan_file``), or with the model (the choice again on the frames with
    it removed, in a second call with ``motion`` and ``priced``). At the default fragment length the
    motion job plans only the file with the model (:func:`motion_on_job`) and the decision is made
    here, the plan drafted here being the file without it (:func:`price_motion`'s ``off``). The
    results are those of the pilots one after the other, so the file is the same bytes.
    ``(motion model or None, motion log, params, choice, plan or None)``;
    with the model kept, ``plan`` is the one its pricing made of the frames with the motion removed
    (:func:`price_motion`, on its worker; None without one), for the call that follows.
    ``motion``: the model already chosen (``source`` has it removed, ``options.motion`` is "off");
    ``priced``: that pricing's plan, the file's when the choice keeps ``params`` at the default
    fragment length (as without workers): its shapes' choice is not run again."""
    shipped = shipped_source(source)
    sent = options.replace(workers=None, scheduler=None)  # a Dask client does not travel (nor matters)
    drafts: list = []
    reuse = priced is not None and options.fragment_frames == DEFAULT_FRAGMENT_FRAMES
    # at the default fragment length the plan drafted here is the pricing's file without the model:
    # the motion job plans only the one with it, and the decision is made here
    split = options.motion == "auto" and options.fragment_frames == DEFAULT_FRAGMENT_FRAMES
    t = time.perf_counter()

    def jobs():  # consumed as the runner submits: the choice starts before the draft is made
        if options.choose == "auto":
            yield (choose_params, (shipped, params, sent))
        if reuse:
            return
        drafts.append(draft_plan(source, params, options, progress=progress, cache=cache, motion=motion))
        if drafts[0].shapes_input is not None:
            yield (shapes_job, drafts[0].shapes_job(source))
        if options.motion != "off":
            yield (motion_on_job if split else motion_job, (shipped, params, sent))

    results = list(runner.run_ordered(call_job, jobs()))
    chosen, choice = results.pop(0) if options.choose == "auto" else (params, None)
    shapes = results.pop(0) if not reuse and drafts[0].shapes_input is not None else None
    model, motion_log, plan = results.pop(0) if not reuse and options.motion != "off" else (None, None, None)
    drafted = None if reuse else finished_plan(drafts[0], shapes)
    if split and model is not None:  # priced here: the file without the model is the draft's
        keep, plan = price_motion(source, params, options, cache, model, motion_log, off=drafted, on=plan)
        model, motion_log, plan = motion_decided(source, options, model, keep, plan, motion_log, t)
    elif split and motion_log is not None:
        motion_log["seconds"] = time.perf_counter() - t
    if model is not None:  # the choice and the shapes were of the frames with the motion: again
        return model, motion_log, params, None, plan
    if chosen == params:
        return None, motion_log, chosen, choice, (priced if reuse else drafted)
    plan = plan_file(source, chosen, options, progress=progress, cache=cache, runner=runner, motion=motion)
    return None, motion_log, chosen, choice, plan


def shipped_source(source: FrameSource) -> FrameSource:
    """``source`` as a job on another process reads it: its frames through its ``reader``."""
    return dataclasses.replace(source, read=source.reader)


def read_job_frames(rc: ReadingContext, job: Job) -> np.ndarray:
    """Frames ``[job.start, job.stop)`` read by the job itself, checked; bad input is one line naming
    the fragment, the file and the frame."""
    try:
        X = rc.reader(job.start, job.stop)
        return checked_frames(X, job.start, job.stop, rc.n_vertices, rc.names)
    except MeshlabMotionError as e:
        raise type(e)(f"fragment {job.index + 1} (frames {job.start + 1}-{job.stop}): {e}") from None


def encode_reading_job(rc: ReadingContext, job: Job, removed):
    """:func:`~meshlab_motion.codec.fragment_coder.encode_job` on the frames the job reads itself."""
    return encode_job(rc.context, job, read_job_frames(rc, job), removed)


def curve_reading_job(rc: ReadingContext, job: Job, removed):
    """:func:`~meshlab_motion.codec.fragment_coder.curve_job` on the frames the job reads itself."""
    return curve_job(rc.context, job, read_job_frames(rc, job), removed)


def limit_reading_job(rc: ReadingContext, job: Job, removed):
    """:func:`~meshlab_motion.codec.fragment_coder.limit_job` on the frames the job reads itself."""
    return limit_job(rc.context, job, read_job_frames(rc, job), removed)


#: The job of every pass: (frames shipped, frames read by the job).
PASS_JOBS = {
    "curve": (curve_job, curve_reading_job),
    "limit": (limit_job, limit_reading_job),
    "encode": (encode_job, encode_reading_job),
}


def job_inputs(plan: Plan, source: FrameSource, jobs=None, *, positions: bool = True):
    """``(job, frames, removed positions)`` of every fragment (or of ``jobs``), read as they are asked
    for; ``(job, removed positions)`` without ``positions`` (the jobs read their own frames)."""
    removed = source.cleaning.removed_positions
    for job in plan.jobs if jobs is None else jobs:
        rem = np.ascontiguousarray(removed[job.start : job.stop])
        yield (job, source.frames(job.start, job.stop), rem) if positions else (job, rem)


def run_fragments(plan: Plan, source: FrameSource, runner: Runner, which: str, jobs=None):
    """Every fragment's (or ``jobs``') ``which`` pass (``PASS_JOBS``: ``"curve"`` the rate pass,
    ``"limit"`` the per-frame bound's exact points, ``"encode"`` the records), in order: jobs carrying
    their frames, or their frame range only when the source has a ``reader``; a fragment goes where
    its previous pass ran (``affinity``)."""
    shipped, reading = PASS_JOBS[which]
    if source.reader is None:
        return runner.run_ordered(shipped, job_inputs(plan, source, jobs), context=plan.context,
                                  affinity=lambda item: item[0].index, describe=describe_job)
    return runner.run_ordered(reading, job_inputs(plan, source, jobs, positions=False),
                              context=reading_context(plan, source), affinity=lambda item: item[0].index,
                              describe=describe_job)


def reading_context(plan: Plan, source: FrameSource) -> ReadingContext:
    """``plan``'s :class:`ReadingContext` for ``source`` (one object for every pass: sent once per
    worker)."""
    rc = plan.reading
    if rc is None or rc.context is not plan.context:
        rc = plan.reading = ReadingContext(plan.context, source.reader, source.n_vertices, source.names)
    return rc


def plans_job(contexts: tuple, which: str, k: int, *item):
    """One job of :func:`run_plans`: pass ``which`` of a fragment of plan ``k`` (``contexts[k]``)."""
    shipped, reading = PASS_JOBS[which]
    ctx = contexts[k]
    return (reading if isinstance(ctx, ReadingContext) else shipped)(ctx, *item)


def run_plans(plans: list, source: FrameSource, runner: Runner, which: str) -> list[list]:
    """:func:`run_fragments` of several plans of one source in one pass, their jobs in order (the
    first plan's first): with workers, one plan's fragments are coded while another's are, e.g. one
    block beside the default fragments it is priced against. Returns the results of each plan."""
    if source.reader is None:
        contexts = tuple(p.context for p in plans)
        inputs = ((which, k, *item) for k, p in enumerate(plans) for item in job_inputs(p, source))
    else:
        contexts = tuple(reading_context(p, source) for p in plans)
        inputs = ((which, k, *item) for k, p in enumerate(plans)
                  for item in job_inputs(p, source, positions=False))
    results = iter(runner.run_ordered(plans_job, inputs, context=contexts,
                                      affinity=lambda item: (item[1], item[2].index),
                                      describe=lambda item: describe_job(item[2:])))
    out = [[next(results) for _ in p.jobs] for p in plans]
    if next(results, None) is not None:  # pragma: no cover - one result per job
        raise RuntimeError("run_plans: more results than jobs")
    return out


def describe_job(item) -> str:
    """A fragment job's item as errors name it: ``fragment 3 (frames 129-192)`` (1-based, as the
    bad-input errors of :func:`read_job_frames`)."""
    job = item[0]
    return f"fragment {job.index + 1} (frames {job.start + 1}-{job.stop})"


def measure_budgets(plan: Plan, source: FrameSource, options: EncodeOptions, progress=None, *,
                    runner: Runner | None = None) -> None:
    """The global rate control's first pass: every fragment's error curve, then one common step and
    each fragment's error there as its budget (``plan.jobs`` updated, ``plan.log["global_rate"]``).
    ``runner``: the call's (default: one for this pass, from ``options``)."""
    t = time.perf_counter()
    curves = []
    limited: list = []
    with contextlib.ExitStack() as stack:
        if runner is None:
            runner = stack.enter_context(Runner(options.workers, options.scheduler))
        for curve in run_fragments(plan, source, runner, "curve"):
            curves.append(curve)
            if progress is not None:
                progress(f"measured {len(curves)}/{len(plan.jobs)}")
        s_star, budgets = common_step_budgets(curves, options.rate.value)
        for _ in range(FRAME_LIMIT_ROUNDS):  # the per-frame bound: its limited fragments measured exactly
            todo = frame_limited(curves, s_star)
            if not todo:
                break
            jobs = [plan.jobs[i]._replace(budget2=budgets[i]) for i in todo]
            points = run_fragments(plan, source, runner, "limit", jobs)
            for i, point in zip(todo, points, strict=True):
                curves[i]["limit_exact"] = point
            limited += todo
            s_star, budgets = common_step_budgets(curves, options.rate.value)
    plan.jobs = [job._replace(budget2=b) for job, b in zip(plan.jobs, budgets, strict=True)]
    plan.log["global_rate"] = {"common_step": s_star, "budgets": budgets, "dens": [c["den"] for c in curves]}
    if limited:
        plan.log["global_rate"]["frame_limited"] = sorted(limited)
    plan.seconds["rate_pass"] = time.perf_counter() - t


def fragment_kg_spread(plan: Plan) -> float:
    """max / min of the fragments' KG at the global rate pass's budgets (``plan.log["global_rate"]``):
    1 when every fragment reaches the same error, large when some hold much more of the error than
    others (an impact among near-still frames); 0 when there is no pass or a fragment has no budget."""
    budgets = plan.log.get("global_rate", {}).get("budgets")
    dens = plan.log.get("global_rate", {}).get("dens")
    if not budgets or dens is None or any(b is None for b in budgets) or min(dens) <= 0:
        return 0.0
    kg = np.sqrt(np.asarray(budgets, dtype=float) / np.asarray(dens, dtype=float))
    return float(kg.max() / kg.min()) if kg.min() > 0 else float("inf")


def block_worth_pricing(plan: Plan, source: FrameSource, options: EncodeOptions, analysis) -> bool:
    """Whether the default fragments are priced against one block (:func:`priced_against_block`): a KG
    target with the global rate pass, equal-length fragments of the default length
    ``DEFAULT_FRAGMENT_FRAMES`` (no analysis given; with a motion model both files carry it), at most
    ``BLOCK_PRICED_FRAGMENTS`` of them (one block of at most ``MAX_KLT_FRAMES`` frames and
    ``BLOCK_PRICED_BYTES``), and fragments whose errors at the common step differ by at least
    ``BLOCK_PRICED_SPREAD`` (:func:`fragment_kg_spread`; 1: any spread): one block is not always the
    smaller (humanoid-actions' fragments are 8-24 % smaller on the tuning set, soft bodies' up to 19 %
    larger), so both are coded."""
    n = len(plan.jobs)
    if options.rate.kind != "target_kg" or options.boundaries != "fixed":
        return False
    if options.fragment_frames != DEFAULT_FRAGMENT_FRAMES:  # a length asked for is a length kept
        return False
    if analysis is not None:
        return False
    if not 2 <= n <= BLOCK_PRICED_FRAGMENTS or source.n_frames > MAX_KLT_FRAMES:
        return False
    if 24 * source.n_frames * source.n_vertices > BLOCK_PRICED_BYTES:  # the block's frames in memory
        return False
    spread = fragment_kg_spread(plan)
    plan.log["block_pricing"] = {"kg_spread": spread, "threshold": BLOCK_PRICED_SPREAD}
    return spread >= BLOCK_PRICED_SPREAD


def priced_against_block(plan: Plan, source: FrameSource, params, output, options: EncodeOptions,
                         progress=None, *, cache=None, runner=None, motion=None):
    """Code the file both ways in memory -- ``plan``'s fragments and one block of every frame (its own
    plan, the same parameters and motion model: ``source`` then gives the frames with it removed) --
    and write the smaller: ``(plan, reports, size, data)`` of the one written (``data`` as
    :func:`write_fragments`). Both reach the KG target (each its own rate control); the choice and
    both sizes are in ``plan.log["block_pricing"]``. A one-block file is still read fragment by
    fragment by ``--frames`` (it has one)."""
    t = time.perf_counter()
    log = plan.log["block_pricing"]
    block_options = options.replace(fragment_frames=max(source.n_frames, 1))
    block = plan_file(source, params, block_options, cache=cache, motion=motion)
    with contextlib.ExitStack() as stack:
        if runner is None:
            runner = stack.enter_context(Runner(options.workers, options.scheduler))
        b_runs, d_runs = run_plans([block, plan], source, runner, "encode")  # the block's job first
        b_reports, b_size, b_data = write_fragments(block, source, None, block_options, runner=runner,
                                                    runs=b_runs)
        d_reports, d_size, d_data = write_fragments(plan, source, None, options, progress, runner=runner,
                                                    runs=d_runs)
    use_block = b_size < d_size
    log.update({"default_bytes": int(d_size), "one_block_bytes": int(b_size),
                "chosen": "one block" if use_block else "fragments", "seconds": time.perf_counter() - t})
    if use_block:
        block.log["block_pricing"] = log
        plan, reports, size, data = block, b_reports, b_size, b_data
    else:
        reports, size, data = d_reports, d_size, d_data
    if output is not None:
        if isinstance(output, (str, Path)):
            with atomic_open(output) as out:
                out.write(data)
        else:
            output.write(data)
        data = None
    return plan, reports, size, data


def write_fragments(plan: Plan, source: FrameSource, output, options: EncodeOptions, progress=None, *,
                    runner: Runner | None = None, runs=None):
    """Code every fragment (in order, possibly in parallel) and write the file as they come back:
    ``(fragment reports, file size, the bytes when output is None)``. ``runs``: the fragments'
    ``(record, report)`` already coded (:func:`run_plans`)."""
    if output is None:
        sink = contextlib.nullcontext(io.BytesIO())
    elif isinstance(output, (str, Path)):
        sink = atomic_open(output)  # appears at ``output`` only once complete
    else:
        sink = contextlib.nullcontext(output)
    reports = []
    with contextlib.ExitStack() as stack:
        if runner is None:
            runner = stack.enter_context(Runner(options.workers, options.scheduler))
        with sink as out:
            writer = ContainerWriter(out, plan.sections)  # FORMAT_VERSION (6)
            if runs is None:
                runs = run_fragments(plan, source, runner, "encode")
            motion = bool(plan.header.flags & FLAG_MOTION)
            for job, (rec, rep) in zip(plan.jobs, runs, strict=True):
                writer.add(job.start, job.stop - job.start, with_motion_block(rec, motion), job.segmentation)
                reports.append(rep)
                if progress is not None:
                    progress(f"fragment {len(reports)}/{len(plan.jobs)}")
            size = writer.finish()
            data = out.getvalue() if output is None else None
    plan.context.memory().coders.clear()  # the first pass's coders are of no use any more
    return reports, size, data


def with_motion_block(record: bytes, motion: bool) -> bytes:
    """``record`` (a fragment coder's: its chunks, then its per-frame corrections block if any) with
    version 5's motion block (an empty blob, ``FLAG_MOTION``) where the decoder reads it: right after the
    chunks, before the corrections."""
    if not motion:
        return record
    end = unpack_fragment_head(record, "fragment").length
    return record[:end] + write_blob(b"") + record[end:]


def file_report(plan: Plan, reports: list, size: int, source: FrameSource, options: EncodeOptions) -> dict:
    """The file's report from its fragments' (see :func:`encode_stream`); the fragments' ``errors``
    are merged into the file's figures when every fragment was decoded."""
    n_frames, n_original = source.n_frames, source.cleaning.n_original
    by_section = {SECTION_NAMES_BY_ID[sid]: len(p) for sid, p in plan.sections}
    for key in ("fragment heads", "weights", "temporal", "index", "coefficients"):
        by_section[key] = sum(r["sizes"][key] for r in reports)
    if plan.context.corrections:  # format version 5: every record's per-frame corrections block
        by_section["frame corrections"] = sum(r["sizes"].get("frame corrections", 0) for r in reports)
    by_section["fragment table"] = 4 + TABLE_ENTRY_SIZE * len(reports) + TRAILER_SIZE
    by_section["container"] = size - sum(by_section.values())
    err2 = sum(r["err2"] for r in reports)
    den = sum(r["den"] for r in reports)
    errors = None
    if all(r.get("errors") for r in reports):  # every fragment decoded and measured: the file's figures
        acc = ErrorAccumulator()
        for r in reports:
            acc.merge(r.pop("errors"))
        errors = acc.report()
    else:
        for r in reports:
            r.pop("errors", None)
    for r in reports:
        r["bpvf"] = bpvf(r["bytes"], r["frames"][1] - r["frames"][0], n_original)
    return {
        "bytes": size,
        "bpvf": bpvf(size, n_frames, n_original),
        "bytes_by_section": by_section,
        "step": float(np.median([r["step"] for r in reports])),
        "planes": max(r["planes"] for r in reports),
        "kg": 100.0 * np.sqrt(err2 / den) if den > 0 else (0.0 if err2 == 0 else float("inf")),
        "n_fragments": len(reports),
        "fragment_frames": options.fragment_frames,
        "boundaries": options.boundaries,
        "shapes": plan.header.n_shapes,
        "fragments": reports,
        "errors": errors,
        "choices": plan.log,
        "analysis": plan.analysis,
        "options": options.as_dict(),
    }


def encode_animation(
    anim: Animation,
    params,
    options: EncodeOptions | None = None,
    *,
    analysis=None,
    return_report: bool = False,
    progress=None,
    cache: CodecCache | None = None,
):
    """Compress an in-memory animation to the bytes of an ``.mmc`` file (format version 2).

    Parameters
    ----------
    anim : Animation
        ``frames (F, N, 3)``, ``faces (M, 3)``, names, cleaning record, surface (its polygons, UVs,
        normal layout, colours, statements and materials go to the ATTRIBUTES section, left out for a
        plain triangle mesh).
    params : method.Params
    options, analysis, progress, cache
        As :func:`encode_stream`.
    return_report : bool
        Also return the JSON-ready report: ``bytes``, ``bpvf``, ``bytes_by_section``, ``step``,
        ``kg`` (of the decoded file vs ``anim.frames``, over the input's vertices), ``fragments``,
        seconds, ``rate_search`` (per fragment).

    Returns
    -------
    bytes, or (bytes, dict) with ``return_report``
    """
    if not isinstance(anim, Animation):
        raise ParameterError(f"anim must be an Animation, got {type(anim).__name__}")
    source = FrameSource.from_animation(anim)
    rep = encode_stream(source, params, None, options, analysis=analysis, progress=progress, cache=cache)
    data = rep.pop("data")
    if not return_report:
        return data
    rep.pop("analysis")
    rep["seconds_encode"] = rep["seconds"]["encode"]
    rep["rate_search"] = [r.pop("rate_search") for r in rep["fragments"]]
    return data, rep


def input_kg(anim: Animation, frames: np.ndarray) -> float:
    """KG error (percent) of cleaned ``frames`` against ``anim``, over the vertices of the input files
    (``sequence.restore_input_order``: merged duplicates counted as often as the input lists them,
    removed vertices exact); the plain KG when nothing was cleaned."""
    cl = anim.cleaning
    if cl.is_identity:
        return kg_error(anim.frames, frames)
    return kg_error(restore_input_order(anim.frames, cl), restore_input_order(frames, cl))


def bpvf(n_bytes: int, n_frames: int, n_vertices: int) -> float:
    """Bits per vertex per frame of a file of ``n_bytes``."""
    return 8.0 * n_bytes / (n_frames * n_vertices)
