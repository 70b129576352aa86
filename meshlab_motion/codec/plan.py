"""What the encoder decides before any fragment is coded: :func:`plan_file` -> :class:`Plan`.

1. **What to read first** (:func:`scan_for`): one pass over the frames when the bounding box
   (``quality``), the motion (motion boundaries, ``clusters > 1``) or frame samples (shapes,
   ``segments > 1``) are needed; only the samples when that is all; nothing otherwise.
2. **The analysis** (``fragments.analyse_source``): temporal clusters, spatial segmentations and the
   fragments cut from them.
3. **The shared sections** (:func:`shared_sections`, :func:`sequence_header`): names, connectivity,
   cleaning map, labels, attributes (:func:`attributes_section`), the header.
4. **The rate context** (:func:`fragment_context`): the file's rate target as a fragment rate
   (``rate.fragment_rate``, fitted to the bytes the side information leaves) and everything a fragment
   job needs besides its frames.
5. **Shapes** (:func:`add_shapes`, ``shapes.choose_shapes``) when worth it, and the **jobs** (one per
   fragment; the global rate control fills their budgets in a first pass, ``encode.py``).

Method parameters that do not fit the sequence are refused before any frame is read.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from . import attributes
from . import fragments as fr
from .bitstream import (
    BASIS_GFT_COMBINATORIAL,
    CODER_BITPLANE_CONTEXT,
    FLAG_FRAME_CORRECTIONS,
    FLAG_MOTION,
    FLAG_SHAPES_COTANGENT,
    FLAG_SHAPES_EDGE_LENGTH,
    MAX_KLT_FRAMES,
    SECTION_ATTRIBUTES,
    SECTION_CLEANING,
    SECTION_CONNECTIVITY,
    SECTION_HEADER,
    SECTION_LABELS,
    SECTION_MOTION,
    SECTION_NAMES,
    SECTION_SHAPES,
    TABLE_ENTRY_SIZE,
    TEMPORAL_KLT,
    TRAILER_SIZE,
    SequenceHeader,
    pack_sequence_header,
    write_container,
)
from .compensation import encode_motion_section
from .connectivity import encode_connectivity, encode_faces
from .decode import decode_fragment
from .entropy import write_uvarints
from .fragment_coder import (
    EncodeMemo,
    FragmentContext,
    Job,
    context_token,
    decoded_error2,
    decoded_pilot,
    derived_context,
    encode_fragment,
    input_error2,
    weight_leakage,
)
from .options import EncodeOptions
from .rate import FragmentRate, fragment_rate
from .records import encode_cleaning, encode_names, encode_segmentations
from .shapes import choose_shapes, edge_length_shapes, sample_shapes
from .shared import CodecCache
from .transform import derive_clean_faces


@dataclass
class Plan:
    """What the encoder decided before coding a fragment.

    Attributes
    ----------
    analysis : fragments.CodecAnalysis
        Frame and segment labels, the fragments' boundaries.
    sections : list of (section ID, bytes)
        The shared sections, header first.
    header : bitstream.SequenceHeader
    context : fragment_coder.FragmentContext
        What every fragment job receives (its rate, the shapes).
    jobs : list of fragment_coder.Job
        One per fragment, in order.
    seconds, log : dict
        Time per stage; the choices made (shapes trials, the global rate pass).
    reading : encode.ReadingContext or None
        What the jobs receive when they read their own frames (made once, for both passes).
    """

    analysis: fr.CodecAnalysis
    sections: list
    header: SequenceHeader
    context: FragmentContext
    jobs: list
    seconds: dict = field(default_factory=dict)
    log: dict = field(default_factory=dict)
    reading: object = field(default=None, repr=False)


def plan_file(
    source: fr.FrameSource,
    params,
    options: EncodeOptions,
    *,
    analysis=None,
    progress=None,
    cache: CodecCache | None = None,
    runner=None,
    motion=None,
) -> Plan:
    """The plan of a file: analysis, shared sections, rate context, shapes, jobs (module docstring).

    Parameters
    ----------
    source : FrameSource
    params : method.Params
    options : EncodeOptions
    analysis : Labels, optional
        Frame and segment labels to use (each cluster's runs are split into fragments).
    progress : callable, optional
        ``progress("scan k/F")`` as the frames are scanned.
    cache : CodecCache, optional
        Where the bases come from (and stay, for the caller's next call).
    motion : compensation.MotionModel, optional
        The file's motion model (``source`` then gives the frames with the motion removed,
        ``encode.motion_source``): the MOTION section and the header's ``FLAG_MOTION``.
    runner : parallel.Runner, optional
        Where the shapes' choice runs (:func:`add_shapes` as one job, ``shapes_job``: the source then
        needs a ``reader``); default: here.
    """
    draft = draft_plan(source, params, options, analysis=analysis, progress=progress, cache=cache,
                       motion=motion)
    shapes = None
    if draft.shapes_input is not None:
        if runner is None:
            shapes = shapes_job(source, *draft.shapes_input)
        else:  # on a worker, which reads the samples and the pilot itself
            shapes = next(runner.run_ordered(shapes_job, [draft.shapes_job(source)]))
    return finished_plan(draft, shapes)


@dataclass
class PlanDraft:
    """A plan before its shared shapes (:func:`draft_plan`): what :func:`shapes_job` needs and what
    :func:`finished_plan` completes. ``shapes_input``: ``(r, sections, header, context, fragments)``
    of the shapes' choice, None when the file takes no shapes."""

    analysis: fr.CodecAnalysis
    sections: list
    header: SequenceHeader
    context: FragmentContext
    frags: list
    seconds: dict
    log: dict
    shapes_input: tuple | None
    started: float

    def shapes_job(self, source: fr.FrameSource) -> tuple:
        """The arguments of :func:`shapes_job` run elsewhere: ``source`` read through its ``reader``."""
        return (dataclasses.replace(source, read=source.reader), *self.shapes_input)


def draft_plan(
    source: fr.FrameSource,
    params,
    options: EncodeOptions,
    *,
    analysis=None,
    progress=None,
    cache: CodecCache | None = None,
    motion=None,
) -> PlanDraft:
    """:func:`plan_file` up to the shapes' choice (the analysis, the shared sections, the rate context):
    the part that runs where the plan is made, whatever runs the shapes' choice."""
    fr.check_fits(source, params, analysis)  # before any frame is read
    encode_names(source.names)  # a name the file cannot store fails now too
    if options.temporal_id == TEMPORAL_KLT and min(options.fragment_frames, source.n_frames) > MAX_KLT_FRAMES:
        raise ParameterError(
            f"temporal='klt' codes fragments of at most {MAX_KLT_FRAMES} frames (its basis is T x T), got "
            f"fragment_frames={options.fragment_frames}: use fewer, or temporal='dct'"
        )
    t = time.perf_counter()
    scanned = scan_for(source, params, options, analysis, progress)
    ca = fr.analyse_source(
        source,
        params,
        fragment_frames=options.fragment_frames,
        boundaries=options.boundaries,
        analysis=analysis,
        scanned=scanned,
        progress=progress,
    )
    seconds = {**ca.seconds, "analysis": time.perf_counter() - t}
    t = time.perf_counter()
    frags = ca.fragments()
    header = sequence_header(source, ca)
    frame_bound = options.frame_bound_for(source.n_frames)
    if frame_bound is not None and options.frame_corrections:  # format version 5
        header = dataclasses.replace(header, flags=header.flags | FLAG_FRAME_CORRECTIONS)
    if motion is not None:
        header = dataclasses.replace(header, flags=header.flags | FLAG_MOTION)
    surface = attributes_section(source, exact=options.exact_attributes)
    log: dict = {}
    code, faces = kept_file_faces(source, options.face_order, surface, log, cache)
    sections = [
        (SECTION_HEADER, pack_sequence_header(header)),
        *shared_sections(source, ca, surface, code=code, faces=faces),
    ]
    if motion is not None:
        sections.append((SECTION_MOTION, encode_motion_section(dataclasses.replace(motion, faces=faces))))
    rate = fragment_rate(options.rate, None if scanned is None else scanned.diagonal, frame_bound,
                         options.frame_corrections)
    rate = rate.fitted(outside_bytes(sections, len(frags)), source.n_frames, source.cleaning.n_original)
    memo = EncodeMemo(cache or CodecCache())
    ctx = fragment_context(source, ca.segment_labels, options, rate, memo, faces=faces, motion=motion)
    shapes_input = None
    if options.shapes > 0 and len(ca.segment_labels) == 1 and len(frags) > 1:
        shapes_input = (options.shapes, sections, header, ctx, frags)
    return PlanDraft(ca, sections, header, ctx, frags, seconds, log, shapes_input, t)


def finished_plan(draft: PlanDraft, shapes: tuple | None) -> Plan:
    """The :class:`Plan` of ``draft`` with :func:`shapes_job`'s result ``shapes`` (None: no shapes'
    choice was made)."""
    sections, header, ctx, log = draft.sections, draft.header, draft.context, draft.log
    if shapes is not None:
        sections, header, ctx, shapes_log = shapes
        log.update(shapes_log)
    seconds = {**draft.seconds, "side_info": time.perf_counter() - draft.started}
    jobs = [Job(k, a, b, g) for k, (a, b, g) in enumerate(draft.frags)]
    return Plan(draft.analysis, sections, header, ctx, jobs, seconds, log)


def scan_for(source: fr.FrameSource, params, options: EncodeOptions, analysis, progress) -> fr.Scan | None:
    """The one pass over the frames the plan needs (see the module docstring), or None."""
    F, L = source.n_frames, options.fragment_frames
    need_motion = (analysis is None and params.clusters > 1) or (options.boundaries == "motion" and F > L)
    need_samples = analysis is None and params.segments > 1  # the shapes read their own (add_shapes)
    if need_motion or options.rate.kind == "quality":  # the motion, or the box of every frame
        return fr.scan(source, trajectories=need_motion, samples=need_samples, progress=progress)
    if need_samples:  # equal-length fragments: the samples alone, no pass over the frames
        return fr.sample(source)
    return None


def attributes_section(source, *, exact: bool = False) -> bytes | None:
    """The ATTRIBUTES section of ``source.surface`` (an Animation or a FrameSource; None for a plain
    triangle mesh): polygons, UVs (bit-exact with ``exact``, else within 1/8192 of their range),
    normal layout, colours, statements, materials."""
    surface = source.surface
    if surface is None or surface.is_plain:
        return None
    cl = source.cleaning
    return attributes.encode_surface(
        surface, cl.n_original, exact=exact, original_faces=cl.original_faces, n_frames=source.n_frames
    )


def sequence_header(source: fr.FrameSource, ca: fr.CodecAnalysis, n_shapes: int = 0) -> SequenceHeader:
    """The HEADER section's counts."""
    cl, frags = source.cleaning, ca.fragments()
    return SequenceHeader(
        n_frames=source.n_frames,
        n_vertices=source.n_vertices,
        n_original=cl.n_original,
        n_faces=int(source.faces.shape[0]),
        n_original_faces=int(cl.original_faces.shape[0]),
        n_fragments=len(frags),
        n_segmentations=len(ca.segment_labels),
        basis=BASIS_GFT_COMBINATORIAL,
        coder=CODER_BITPLANE_CONTEXT,
        max_segment=max(int(np.bincount(s).max()) for s in ca.segment_labels),
        max_fragment=max(b - a for a, b, _ in frags),
        n_shapes=int(n_shapes),
    )


def kept_file_faces(source: fr.FrameSource, face_order: str, attributes: bytes | None, log: dict,
                    cache: CodecCache | None):
    """:func:`file_faces`, kept in ``cache`` by the digest of the faces, cleaning and ATTRIBUTES section
    it codes (a sequence priced against one block is planned twice: its connectivity coded once)."""
    if cache is None:
        return file_faces(source, face_order, attributes, log)
    cl = source.cleaning
    h = hashlib.blake2b(f"file_faces {face_order} {cl.n_original}".encode(), digest_size=20)
    for a in (cl.original_faces, cl.to_clean, source.faces):
        a = np.ascontiguousarray(a)
        h.update(f"{a.shape} {a.dtype}".encode())
        h.update(a.tobytes())
    h.update(b"attributes" + attributes if attributes is not None else b"no attributes")

    def build():
        sub: dict = {}
        code, faces = file_faces(source, face_order, attributes, sub)
        return code, faces, sub

    code, faces, sub = cache.kept(h.digest(), build)
    log.update(copy.deepcopy(sub))
    return code, faces


def file_faces(source: fr.FrameSource, face_order: str, attributes: bytes | None, log: dict):
    """``(code, faces)``: the connectivity code of the input's faces (``connectivity.ConnectivityCode``)
    and the cleaned faces in the order the decoder derives them (``source.faces`` unless the faces come
    back in the traversal's order). ``face_order="any"`` is not applied to a file with an ATTRIBUTES
    section (polygons, UVs, materials ... are tied to the input's face order); ``log["face_order"]``
    records what was asked and used, the connectivity bytes, and what ``"any"`` would give."""
    cl = source.cleaning
    used = "keep" if attributes and face_order == "any" else face_order
    code = encode_connectivity(cl.original_faces, cl.n_original, face_order=used)
    rec = {"asked": face_order, "used": used, "connectivity_bytes": len(code.data)}
    if used != face_order:
        rec["why"] = "the faces carry polygons or attributes tied to the input's face order"
    if used == "keep" and code.unordered_bytes is not None:
        rec["any_would_be"] = int(code.unordered_bytes)
    log["face_order"] = rec
    faces = source.faces
    if not code.kept and np.array_equal(derive_clean_faces(cl.original_faces, cl.to_clean), source.faces):
        faces = derive_clean_faces(code.apply(cl.original_faces), cl.to_clean)
    return code, faces


def shared_sections(
    source: fr.FrameSource, ca: fr.CodecAnalysis, attributes: bytes | None, *, code=None, faces=None
) -> list:
    """``[(section ID, bytes)]`` of names, connectivity, cleaning map (+ the cleaned faces when the
    decoder cannot derive them), labels and attributes (when given). ``code``, ``faces``: of
    :func:`file_faces` (default: the input's faces in their order)."""
    cl = source.cleaning
    if code is None:
        code = encode_connectivity(cl.original_faces, cl.n_original)
        faces = source.faces
    sections = [
        (SECTION_NAMES, encode_names(source.names)),
        (SECTION_CONNECTIVITY, code.data),
    ]
    record = encode_cleaning(cl.to_clean, cl.removed_positions, cl.is_identity)
    cleaning = write_uvarints([len(record)]) + record
    if np.array_equal(derive_clean_faces(cl.original_faces, cl.to_clean), source.faces):
        cleaning += b"\x00"
    else:  # cleaned faces not derivable from the input faces: store them too (in their order)
        cleaning += b"\x01" + encode_faces(source.faces, source.n_vertices)
    sections.append((SECTION_CLEANING, cleaning))
    sections.append((SECTION_LABELS, encode_segmentations(ca.segment_labels, faces)))
    if attributes:
        sections.append((SECTION_ATTRIBUTES, bytes(attributes)))
    return sections


def outside_bytes(sections: list, n_fragments: int) -> int:
    """Bytes of a file outside its fragment records: prefix, directory and sections, table, trailer."""
    return len(write_container(sections)) + 4 + TABLE_ENTRY_SIZE * n_fragments + TRAILER_SIZE


def fragment_context(
    source: fr.FrameSource,
    segment_labels: list,
    options: EncodeOptions,
    rate: FragmentRate,
    memo: EncodeMemo | None = None,
    faces=None,
    motion=None,
) -> FragmentContext:
    """What every fragment job receives besides its frames (no shapes yet); ``memo``: the call's
    (default: a new one, with its own cache); ``faces``: the cleaned faces in the decoder's order
    (default ``source.faces``); ``motion``: the file's motion model (``source`` gives the frames with it
    removed; the fragments' checks measure their errors with it put back)."""
    cl = source.cleaning
    to_clean = np.asarray(cl.to_clean, dtype=np.int64)
    faces = source.faces if faces is None else faces
    return FragmentContext(
        token=context_token(faces, *segment_labels, to_clean, options.temporal_id, options.rounding,
                            options.bias, rate,
                            *(() if motion is None else (motion.labels, motion.q, motion.contraction))),
        n_vertices=source.n_vertices,
        faces=faces,
        segment_labels=tuple(segment_labels),
        to_clean=to_clean,
        n_original=cl.n_original,
        temporal=options.temporal_id,
        rounding=options.rounding,
        bias=options.bias,
        rate=rate,
        klt_search=options.klt_search,
        n_frames=source.n_frames,
        corrections=rate.corrects(),
        motion=motion,
        memo=EncodeMemo(CodecCache()) if memo is None else memo,
    )


def fragment_spreads(Xs: np.ndarray, index: np.ndarray, frags) -> np.ndarray:
    """How much every fragment's sampled frames ``Xs (m, N, 3)`` (frame numbers ``index``) vary about
    their mean, ``(n_fragments,)``: about what a file without shapes pays for it."""
    spread = np.zeros(len(frags))
    for k, (a, b, _g) in enumerate(frags):
        sel = (index >= a) & (index < b)
        if sel.sum() > 1:
            X = Xs[sel]
            spread[k] = float(((X - X.mean(axis=0)) ** 2).sum()) * (b - a) / sel.sum()
    return spread


def typical_fragment(spread: np.ndarray, other: int) -> int:
    """The fragment but ``other`` whose spread (:func:`fragment_spreads`) is nearest the mean."""
    d = np.abs(spread - spread.mean())
    d[other] = np.inf
    return int(np.argmin(d))


def add_shapes(source, r: int, sections: list, header, ctx: FragmentContext, frags, log):
    """``(sections, header, context)`` with at most ``r`` shared shapes, if the measured choice keeps
    them (``shapes.choose_shapes``, the middle fragment as the pilot: the first is often a rest pose,
    cheaper than the others); unchanged otherwise. The shapes are those of
    ``fragments.shape_sample_count`` evenly spaced frames."""
    F = source.n_frames
    longest = max(b - a for a, b, _ in frags)  # read no more frames at a time than a fragment
    Xs = fr.read_frames_at(
        source, fr.sample_frames(F, fr.shape_sample_count(F, source.n_vertices)), min(fr.SCAN_CHUNK, longest)
    )
    Z, Cs = sample_shapes(Xs, ctx.memory().state(ctx).bases_of(0), r)
    den_s = float(((Xs - Xs.mean(axis=1, keepdims=True)) ** 2).sum())
    spread = fragment_spreads(Xs, fr.sample_frames(F, Xs.shape[0]), frags)
    del Xs

    def pilot_of(k: int):
        a, b, g = frags[k]
        removed = np.ascontiguousarray(source.cleaning.removed_positions[a:b])
        return (Job(k, a, b, g), source.frames(a, b), removed)

    k = len(frags) // 2
    pilot = pilot_of(k)
    extra = [pilot_of(typical_fragment(spread, k))] if len(frags) > 1 else []
    leak = weight_leakage(F, source.n_vertices)
    trial_ctx = derived_context(ctx, weight_leakage=leak)
    chosen = choose_shapes(trial_ctx, Z, (Cs, den_s), pilot, len(frags), F, log, extra)
    if chosen is None:
        return sections, header, ctx
    low = step1 = None
    laplacian = "edge-length"
    edge = edge_length_shapes(ctx, ctx.memory().state(ctx).bases_of(0), chosen, log)
    if edge is not None:  # format version 4: shapes 1.. in the edge-length bases of shape 0
        chosen, low, step1, laplacian = edge
        flags = FLAG_SHAPES_EDGE_LENGTH | (FLAG_SHAPES_COTANGENT if laplacian == "cotangent" else 0)
        header = dataclasses.replace(header, flags=header.flags | flags)
    header = dataclasses.replace(header, n_shapes=int(chosen.Q.shape[0]))
    sections = [(SECTION_HEADER, pack_sequence_header(header)), *sections[1:]]
    sections.append((SECTION_SHAPES, chosen.section))
    # the shapes take their share of a byte budget
    rate = ctx.rate.fitted(outside_bytes(sections, len(frags)), F, source.cleaning.n_original)
    ctx = dataclasses.replace(
        ctx, shapes_q=chosen.Q, shapes_step=chosen.step, rate=rate, weights_coding=chosen.coding,
        weight_leakage=leak, shapes_low_plane=low, shapes_step1=step1, shapes_laplacian=laplacian,
    )
    token = context_token(ctx.token, chosen.Q, chosen.step, rate, chosen.coding, leak, low, step1, laplacian)
    return sections, header, dataclasses.replace(ctx, token=token)


def shapes_job(source, r: int, sections: list, header, ctx: FragmentContext, frags):
    """:func:`add_shapes` as a job (``parallel.Runner``): ``(sections, header, context, log)``."""
    log: dict = {}
    sections, header, ctx = add_shapes(source, r, sections, header, ctx, frags, log)
    return sections, header, ctx, log


# ---------------------------------------------------------------------------------------------------
# the automatic choice of the method parameters (``EncodeOptions(choose="auto")``, ``encode.choose_params``)
# ---------------------------------------------------------------------------------------------------


def pilot_window(n_frames: int, pilot_frames: int) -> tuple[int, int]:
    """Frames ``[a, b)`` of the pilot: the middle ``min(n_frames, pilot_frames)`` frames."""
    n = min(n_frames, pilot_frames)
    a = (n_frames - n) // 2
    return a, a + n


def pilot_cost(
    source: fr.FrameSource,
    params,
    options: EncodeOptions,
    memo: EncodeMemo,
    window: np.ndarray,
    first: int,
    parts: int = 1,
    model=None,
) -> dict:
    """Frames ``first .. first + len(window) - 1`` (``window``, as read) coded as ``parts`` equal
    fragments with the segmentation of ``params`` (one temporal cluster) at ``options``' rate target,
    each fragment on its own target (quality: the window's own box), without the decoding check, and
    no shared section coded: ``{"bytes", "kg", "step"}`` of the records. With the motion ``model``
    the window has removed, the records are decoded too and ``"contraction"`` is
    :func:`pilot_contraction`'s measure on them (the error through the model over the coded one).

    ``memo``: this pilot's own (a memo keeps one segmentation's bases); its cache carries the bases
    by content, so the file coded next reuses those of the winner."""
    ctx = pilot_context(source, params, options, memo, window)
    cuts = np.linspace(0, window.shape[0], parts + 1).round().astype(int)
    removed = source.cleaning.removed_positions
    n = err2 = den = coded = seen = 0.0
    steps = []
    for k, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
        job = Job(k, first + int(a), first + int(b), 0)
        rem = np.ascontiguousarray(removed[job.start : job.stop])
        rec, rep = encode_fragment(ctx, job, window[a:b], rem, verify=False)
        n, err2, den = n + len(rec), err2 + rep["err2"], den + rep["den"]
        steps.append(rep["step"])
        if model is not None:
            Xhat = decode_fragment(ctx.memory().state(ctx), rec, f"pilot fragment {k}")[0]
            coded += input_error2(ctx, window[a:b], Xhat)
            seen += decoded_error2(dataclasses.replace(ctx, motion=model), job, window[a:b], Xhat)
    kg = 100.0 * np.sqrt(err2 / den) if den > 0 else 0.0
    out = {"bytes": int(n), "kg": float(kg), "step": float(np.median(steps))}
    if model is not None:
        out["contraction"] = float(min(1.0, seen / coded)) if coded > 0 else 1.0
    return out


def pilot_context(source: fr.FrameSource, params, options: EncodeOptions, memo: EncodeMemo,
                  window: np.ndarray, motion=None) -> FragmentContext:
    """The context a pilot codes ``window`` (frames as read) with: the segmentation of ``params`` (one
    temporal cluster), ``options``' rate target (quality: the window's own box)."""
    p = dataclasses.replace(params, clusters=1)
    ca = fr.analyse_source(source, p, fragment_frames=source.n_frames, boundaries="fixed")
    flat = window.reshape(-1, 3)
    diagonal = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0)))
    rate = fragment_rate(options.rate, diagonal, options.frame_bound_for(source.n_frames),
                         options.frame_corrections)
    return fragment_context(source, ca.segment_labels, options, rate, memo, motion=motion)


def pilot_contraction(source: fr.FrameSource, params, options: EncodeOptions, memo: EncodeMemo,
                      window: np.ndarray, first: int, model) -> float:
    """How much a coding error of the frames with the motion removed shrinks once the decoder puts the
    motion of ``model`` back: ``window`` (frames ``first ..``, the motion removed, as ``source``
    reads them) coded as one fragment at ``options``' target and decoded, the squared error through
    the model's linear parts (``compensation.linear_motion``) over the coded one, over the input's
    vertices -- at most 1 (the blends of rotations where parts meet shrink it), 1 without an error."""
    ctx = pilot_context(source, params, options, memo, window)
    job = Job(0, first, first + window.shape[0], 0)
    removed = np.ascontiguousarray(source.cleaning.removed_positions[job.start : job.stop])
    Xhat = decoded_pilot(ctx, job, window, removed)
    coded = input_error2(ctx, window, Xhat)
    seen = decoded_error2(dataclasses.replace(ctx, motion=model), job, window, Xhat)
    return float(min(1.0, seen / coded)) if coded > 0 else 1.0


def planned_bytes(plan: Plan) -> int | None:
    """A file's bytes as its plan prices them, None where the plan coded no pilot (no shared shapes
    tried: one fragment, several segments, ``shapes=0``): the bytes outside the fragment records (the
    shared sections as they will be written, the shapes included) plus, per fragment, the shapes
    choice's pilot record (``shapes.choose_shapes``: the middle and a typical fragment without shapes
    or the best trial's with them; its ``score`` less the shapes' share)."""
    shapes = plan.log.get("shapes")
    if not shapes or not shapes.get("tried"):
        return None
    n = len(plan.jobs)
    kept = plan.header.n_shapes > 0
    tried = [t for t in shapes["tried"] if (t["k"] is not None) == kept]
    if not tried:
        return None
    best = min(tried, key=lambda t: t["score"])
    record = best["score"] - best["shapes_bytes"] / n
    return int(round(outside_bytes(plan.sections, n) + n * record))


def estimated_bytes(side: int, per_frame: float, cut: float, n_frames: int, n_fragments: int) -> float:
    """A file's bytes from a pilot's: ``side`` (sections, table) once, ``per_frame`` record
    bytes for each of ``n_frames`` frames and ``cut`` bytes for each fragment beyond the first."""
    return side + per_frame * n_frames + cut * (n_fragments - 1)


def labels_bytes(ca: fr.CodecAnalysis, faces: np.ndarray) -> int:
    """Bytes of the LABELS section of analysis ``ca``."""
    return len(encode_segmentations(ca.segment_labels, faces))
