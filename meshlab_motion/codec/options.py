"""How a file is coded: one :class:`EncodeOptions` value, checked when it is built.

Every front end builds it once (the CLI's ``compress`` and ``batch`` from their flags, the gui window
from its panel, Python callers directly) and the pipeline and the encoder pass it down untouched::

    options = EncodeOptions(target_kg=0.2, fragment_frames=32, workers=2)
    codec.encode_animation(anim, params, options)

A bad value fails when the value is built, before any file is read, with a ``ParameterError`` naming
the option as Python spells it (``target_kg must be a positive number, got -1``); the CLI builds it
with :func:`options_from_flags`, which names the flag instead (``--target-kg must be ...``). Every
field's flag is in its metadata (``FLAG``); the report echoes :meth:`EncodeOptions.as_dict`.

The defaults live here, each with the measurement that chose it (``docs/codec.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from ..errors import ParameterError
from ..validation import (
    check_at_most_one,
    check_bool,
    check_choice,
    check_fragment_plan,
    check_in_range,
    check_integer,
    check_max_frame_kg,
    check_positive,
    check_workers,
)
from .bitstream import TEMPORAL_DCT, TEMPORAL_KLT, TEMPORAL_NONE, header_fraction
from .connectivity import FACE_ORDERS

#: Method parameters ``compress -o`` uses unless given: one temporal cluster (one temporal KLT per
#: fragment compacts the motion better than three clusters), one k-means segment split into connected
#: pieces of at most 1000 vertices. Measured with benchmarks/rd.py (version 1, one block): horse-gallop
#: 1.485 bpvf at KG 0.2 %, cow 1.866 bpvf at KG 0.5 %, against 2.119 and 2.138 with the method's defaults.
RECOMMENDED_PARAMS = {"clusters": 1, "segments": 1, "max_segment_vertices": 1000}

#: How the method parameters of a file are chosen: "fixed" (the caller's, ``RECOMMENDED_PARAMS`` by
#: default) or "auto" (the candidates ``KNOB_PIECES`` x ``KNOB_CLUSTERS`` measured on a pilot window at
#: the file's rate target, the smallest kept: ``encode.choose_params``).
CHOOSE = ("fixed", "auto")
DEFAULT_CHOOSE = "fixed"
#: The automatic choice's candidates: spatial pieces of at most this many vertices, coded on the pilot
#: window in this order (the fixed default first: it wins ties; the sizes after one that beats it are
#: not tried), and temporal clusters (with ``segments = 1``: fragment cuts where the motion changes),
#: priced from their analysis with the pilot's cost of a cut.
KNOB_PIECES = (1000, 2000, 500)
KNOB_CLUSTERS = (1, 2)
#: A candidate replaces the fixed default only when its pilot is smaller by more than this fraction
#: (the pilot's estimate of the whole file is not exact).
KNOB_MARGIN = 0.01
#: Frames of the pilot window (the middle of the sequence), coded once per candidate.
PILOT_FRAMES = 16
#: No pilot on fewer than this many windows of frames (horse-gallop, 48 frames: the pilot took 5x the
#: encode); the fixed default is kept and the report says why.
PILOT_MIN_FRAMES = 4
#: A piece size is not tried when its bases (sum of cubed piece sizes) take more than this many times
#: the default's work and more than ``FREE_BASIS_WORK`` (about 0.3 s): encode and decode would slow.
MAX_BASIS_RATIO = 2.5
FREE_BASIS_WORK = 4e9

#: ``step = bbox diagonal * 2**-quality`` when no rate target is given.
DEFAULT_QUALITY = 11.0
#: Longest fragment (frames). Measured in benchmarks/fragments.py: see docs/codec.md.
DEFAULT_FRAGMENT_FRAMES = 64
#: Where fragment boundaries go: "motion" (curvature/torsion) or "fixed" (equal lengths).
BOUNDARIES = ("motion", "fixed")
#: Equal lengths measured as small or smaller on the tuning sequences and need no pass over the frames
#: before coding.
DEFAULT_BOUNDARIES = "fixed"
#: Most shared shapes (0: none); whether they are used and their precision is chosen by measured size
#: on a pilot fragment (shapes.choose_shapes); at most as many as frames sampled (a shape per frame of
#: a short clip, which is what one block's temporal KLT rows hold). 256 (was 32): cow at KG 0.1 needs
#: about every mode (128 shapes: +4.3 % over one block, 200: +1.2 %); see docs/codec.md.
DEFAULT_SHAPES = 256
MAX_SHAPES = 256
#: ``target_kg`` over the whole file with a common step ("global", two passes) or per fragment.
RATE_SCOPES = ("global", "fragment")
DEFAULT_RATE_SCOPE = "global"
#: ``target_kg`` may bound every frame too: each frame's own KG (``metrics.per_frame_kg``: the frame
#: against its own spread) at most ``max_frame_kg`` percent; "auto" is ``FRAME_KG_FACTOR`` times the
#: target, None no bound (the sequence's KG only). Not the default: measured at KG 0.5 % (docs/codec.md,
#: "Per-frame bound", "Per-frame corrections"), "auto" with the version-5 corrections costs 0 % on the
#: Blender scenes and horse-gallop but +18 % on the tuning corpus (up to +52 %) and +23 % on cow (the
#: version-4 bound, refining fragments only: +23 % and +41 %), where the sequence's target leaves whole
#: hard fragments at 1.1-1.5 x the target.
FRAME_KG_FACTOR = 1.2
DEFAULT_MAX_FRAME_KG = None
#: "short": "auto" on a sequence of at most ``SHORT_FRAMES`` frames (one default fragment: no allocation
#: between fragments to lose, and few frames to concentrate the error on), none on longer ones, whatever
#: ``fragment_frames`` is (one block of 200 frames pays what a long sequence pays). ``compress -o``'s
#: default (``DEFAULT_FILE_MAX_FRAME_KG``): measured at KG 0.5 % (docs/codec.md, "Per-frame bound") the
#: bound costs +0.1 to +1.6 % on the Blender scenes (8-20 frames, every frame then within 1.2 x the
#: target) against +20 % over the tuning corpus's sequences of 200-600 frames, which it leaves unchanged.
FRAME_BOUND_SHORT = "short"
SHORT_FRAMES = DEFAULT_FRAGMENT_FRAMES
DEFAULT_FILE_MAX_FRAME_KG = FRAME_BOUND_SHORT
#: Under a per-frame bound, frames still over it get their own correction (``codec/correction.py``).
DEFAULT_FRAME_CORRECTIONS = True
#: The quantizer's rounding offset and reconstruction point (``quantize``), as the header stores them.
DEFAULT_ROUNDING = header_fraction(0.15)
DEFAULT_BIAS = header_fraction(0.45)
#: Transforms along time inside a fragment, by name, and their on-disk IDs.
TEMPORAL_IDS = {"klt": TEMPORAL_KLT, "dct": TEMPORAL_DCT, "none": TEMPORAL_NONE}
DEFAULT_TEMPORAL = "klt"

#: What the decoder returns of the face order (``FACE_ORDERS``): "keep" the input's faces in their
#: order and corner order; "any" the same oriented triangles in its traversal order (smaller; the
#: vertex order is kept either way; a file with polygons or attributes keeps the order). Measured
#: (docs/codec.md, "Face order"): any saves 3-18 % of horse, cow and the sample's files, but whether a
#: face order matters (per-face data kept beside the mesh) cannot be read from the mesh, so the order
#: is dropped only when asked.
DEFAULT_FACE_ORDER = "keep"
#: Per-part motion compensation (format version 5, ``codec/compensation.py``): "off", "on", or "auto" (a
#: cheap test of a few frames, then where it may win a pilot window coded with and without it,
#: ``encode.choose_motion``). ``EncodeOptions``' default is "off" (a call codes what it asks for);
#: ``compress -o``'s is "auto" (``DEFAULT_FILE_MOTION``): measured (docs/codec.md, "Motion
#: compensation") it pays on rigid parts (robot-arm 0.47-0.77 x) and costs 6-400 % on skinned or
#: deforming bodies, which the test leaves off within a few per cent of the encode time.
MOTION_MODES = ("off", "on", "auto")
DEFAULT_MOTION = "off"
DEFAULT_FILE_MOTION = "auto"
DEFAULT_MOTION_PARTS = 8  # compensation.MOTION_PARTS
#: What ``compress -o`` and the window's file use where the user gave nothing (``EncodeOptions()``
#: itself codes what a call asks for): the measured file defaults above.
FILE_DEFAULTS = {"motion": DEFAULT_FILE_MOTION, "max_frame_kg": DEFAULT_FILE_MAX_FRAME_KG}

#: The rate target's kinds, as the keywords and flags that give them.
RATE_KINDS = ("step", "quality", "target_kg", "target_bpvf")
#: ``quality`` range (``step = diag * 2**-quality``).
QUALITY_RANGE = (0.0, 40.0)


@dataclass(frozen=True)
class RateTarget:
    """What the rate control aims at: one value of one kind.

    Attributes
    ----------
    kind : {"step", "quality", "target_kg", "target_bpvf"}
        ``step``: the quantization step of every fragment (coordinate units of the orthonormal
        transform domain); ``quality``: ``step = bbox diagonal * 2**-quality`` (the box of every
        frame); ``target_kg``: the decoded file's KG error (percent, over the input's vertices) at most
        this; ``target_bpvf``: the whole file at most this many bits per vertex per frame.
    value : float
    """

    kind: str
    value: float

    def __post_init__(self):
        check_choice(self.kind, "rate kind", RATE_KINDS)
        if self.kind == "quality":
            value = check_in_range(self.value, "quality", *QUALITY_RANGE)
        else:
            value = check_positive(self.value, self.kind)
        object.__setattr__(self, "value", value)

    def as_dict(self) -> dict:
        """``{kind: value}``, e.g. ``{"target_kg": 0.2}``."""
        return {self.kind: self.value}


def _flag(name: str) -> dict:
    return {"flag": name}


@dataclass(frozen=True, init=False)
class EncodeOptions:
    """Everything that decides how a sequence is coded, checked when built.

    Build it with keywords (all optional): at most one of ``step``, ``quality``, ``target_kg``,
    ``target_bpvf`` (or ``rate=RateTarget(...)``), and the fields below.

    Attributes
    ----------
    rate : RateTarget
        Default ``quality=DEFAULT_QUALITY``.
    temporal : {"klt", "dct", "none"}
        Transform along time inside each fragment.
    rounding, bias : float
        Quantizer rounding offset in [0, 0.5] and reconstruction point in [0, 1] (``quantize``), kept as
        the header stores them (multiples of 2**-16).
    fragment_frames : int
        Longest fragment (>= 1); ``>= F`` gives one fragment (one temporal block, as version 1 coded).
    boundaries : {"motion", "fixed"}
        Fragment boundaries where the motion changes (curvature/torsion, ``fragments.motion_cuts``) or
        at equal lengths.
    shapes : int
        Most shared shapes, 0..256 (0: none).
    exact_attributes : bool
        Store UVs bit-exact in the ATTRIBUTES section (default: within 1/8192 of their range).
    klt_search : bool
        Choose the KLT columns and their precision by coded size (True) or send them all.
    rate_scope : {"global", "fragment"}
        ``target_kg`` over the whole file with (nearly) one common step -- a first pass measures every
        fragment's error curve, so the frames are read twice -- or over every fragment on its own.
    choose : {"fixed", "auto"}
        Method parameters as given ("fixed") or chosen among ``KNOB_PIECES`` x ``KNOB_CLUSTERS`` by
        the coded size of a pilot window at the rate target ("auto", ``encode.choose_params``; not
        with ``target_bpvf``).
    workers : int or None
        Local processes coding fragments (None / 1: this process).
    scheduler : str, distributed.Client or cluster, or None
        Code the fragments on a Dask cluster (needs the ``dask`` extra). Files do not depend on
        ``workers`` or ``scheduler``.
    face_order : {"keep", "any"}
        See ``FACE_ORDERS`` (format version 3).
    max_frame_kg : float, "auto", "short" or None
        With ``target_kg``: every decoded frame's own KG (percent) at most this too ("auto":
        ``FRAME_KG_FACTOR`` x the target; "short": "auto" on sequences of at most ``SHORT_FRAMES`` (64)
        frames, none on longer ones; None, the default: only the sequence's KG is bounded). The bound in
        force on ``n`` frames is :meth:`frame_bound_for`.
    frame_corrections : bool
        Under a per-frame bound, a frame still over it once its fragment is coded may get its own
        correction (format version 5; the smaller of that and a finer fragment is kept); False: the
        bound refines the fragments' steps only (as before version 5).
    motion : {"off", "on", "auto"}
        Per-part motion compensation (``MOTION_MODES``); a per-frame bound is kept with it ("auto"
        leaves it off under a bound on more than ``encode.MOTION_PILOT_FRAMES`` frames).
    motion_parts : int
        k-means parts of the motion model before the split into connected pieces and the merge
        (1..255, ``compensation.MOTION_PARTS`` by default).
    """

    rate: RateTarget = field(metadata=_flag("--step/--quality/--target-kg/--target-bpvf"))
    temporal: str = field(metadata=_flag("--time-transform"))
    rounding: float = field(metadata=_flag(""))
    bias: float = field(metadata=_flag(""))
    fragment_frames: int = field(metadata=_flag("--fragment-frames"))
    boundaries: str = field(metadata=_flag("--fragment-boundaries"))
    shapes: int = field(metadata=_flag(""))
    exact_attributes: bool = field(metadata=_flag("--exact-attributes"))
    klt_search: bool = field(metadata=_flag(""))
    rate_scope: str = field(metadata=_flag(""))
    choose: str = field(metadata=_flag("--choose"))
    workers: int | None = field(metadata=_flag("--workers"))
    scheduler: object = field(metadata=_flag("--scheduler"))
    face_order: str = field(metadata=_flag("--face-order"))
    max_frame_kg: float | str | None = field(metadata=_flag("--max-frame-kg"))
    frame_corrections: bool = field(metadata=_flag("--frame-corrections"))
    motion: str = field(metadata=_flag("--motion"))
    motion_parts: int = field(metadata=_flag("--motion-parts"))

    def __init__(
        self,
        *,
        rate: RateTarget | None = None,
        step: float | None = None,
        quality: float | None = None,
        target_kg: float | None = None,
        target_bpvf: float | None = None,
        temporal: str = DEFAULT_TEMPORAL,
        rounding: float = DEFAULT_ROUNDING,
        bias: float = DEFAULT_BIAS,
        fragment_frames: int = DEFAULT_FRAGMENT_FRAMES,
        boundaries: str = DEFAULT_BOUNDARIES,
        shapes: int = DEFAULT_SHAPES,
        exact_attributes: bool = False,
        klt_search: bool = True,
        rate_scope: str = DEFAULT_RATE_SCOPE,
        choose: str = DEFAULT_CHOOSE,
        workers: int | None = None,
        scheduler=None,
        face_order: str = DEFAULT_FACE_ORDER,
        max_frame_kg: float | str | None = DEFAULT_MAX_FRAME_KG,
        frame_corrections: bool = DEFAULT_FRAME_CORRECTIONS,
        motion: str = DEFAULT_MOTION,
        motion_parts: int = DEFAULT_MOTION_PARTS,
    ):
        kinds = {"step": step, "quality": quality, "target_kg": target_kg, "target_bpvf": target_bpvf}
        given = check_at_most_one({"rate": rate, **kinds})
        if given is None:
            rate = RateTarget("quality", DEFAULT_QUALITY)
        elif given[0] != "rate":
            rate = RateTarget(*given)
        elif not isinstance(rate, RateTarget):
            raise ParameterError(f"rate must be a RateTarget, got {type(rate).__name__}", option="rate")
        values = {
            "rate": rate,
            "temporal": check_choice(temporal, "temporal", tuple(TEMPORAL_IDS)),
            "rounding": header_fraction(check_in_range(rounding, "rounding", 0.0, 0.5)),
            "bias": header_fraction(check_in_range(bias, "bias", 0.0, 1.0)),
            "fragment_frames": check_fragment_plan(fragment_frames, boundaries, BOUNDARIES),
            "boundaries": boundaries,
            "shapes": check_integer(shapes, "shapes", min_val=0, max_val=MAX_SHAPES),
            "exact_attributes": check_bool(exact_attributes, "exact_attributes"),
            "klt_search": check_bool(klt_search, "klt_search"),
            "rate_scope": check_choice(rate_scope, "rate_scope", RATE_SCOPES),
            "choose": check_choice(choose, "choose", CHOOSE),
            "workers": check_workers(workers, scheduler),
            "scheduler": scheduler,
            "face_order": check_choice(face_order, "face_order", FACE_ORDERS),
            "max_frame_kg": check_max_frame_kg(max_frame_kg, rate.kind),
            "frame_corrections": check_bool(frame_corrections, "frame_corrections"),
            "motion": check_choice(motion, "motion", MOTION_MODES),
            "motion_parts": check_integer(motion_parts, "motion_parts", min_val=1, max_val=255),
        }
        if values["choose"] == "auto" and rate.kind == "target_bpvf":
            raise ParameterError(
                "choose auto measures the candidates at a KG, step or quality target, not at a bpvf target",
                option="choose",
            )
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def frame_bound_for(self, n_frames: int) -> float | None:
        """The per-frame KG bound in force on a sequence of ``n_frames`` frames (percent; None: none):
        ``max_frame_kg`` resolved ("short" bounds only sequences of at most ``SHORT_FRAMES`` frames)."""
        bound = self.max_frame_kg
        if bound == FRAME_BOUND_SHORT:
            bound = "auto" if n_frames <= SHORT_FRAMES else None
        if self.rate.kind != "target_kg" or bound is None:
            return None
        if bound == "auto":
            return FRAME_KG_FACTOR * self.rate.value
        return float(bound)

    @property
    def temporal_id(self) -> int:
        """The on-disk ID of :attr:`temporal`."""
        return TEMPORAL_IDS[self.temporal]

    def replace(self, **changes) -> EncodeOptions:
        """A copy with ``changes`` (checked); a rate keyword replaces the rate target."""
        if any(k in changes for k in RATE_KINDS) and "rate" not in changes:
            changes["rate"] = None
        current = {f.name: getattr(self, f.name) for f in fields(self)}
        return EncodeOptions(**{**current, **changes})

    def as_dict(self) -> dict:
        """JSON-ready: the rate target as ``{kind: value}`` beside every other field (a scheduler
        object as its text); ``EncodeOptions(**d)`` builds the same options back."""
        out = self.rate.as_dict()
        for f in fields(self):
            if f.name != "rate":
                value = getattr(self, f.name)
                out[f.name] = value if value is None or isinstance(value, (str, int, float)) else str(value)
        return out

    @classmethod
    def flag(cls, option: str) -> str | None:
        """The command-line flag of an option (``target_kg`` -> ``--target-kg``), None when it has none."""
        if option in RATE_KINDS:
            return "--" + option.replace("_", "-")
        for f in fields(cls):
            if f.name == option:
                return f.metadata["flag"] or None
        return None


def options_from_flags(**values) -> EncodeOptions:
    """:class:`EncodeOptions` from values given on the command line: an error names the flag the user
    typed (``--target-kg must be a positive number, got -1``)."""
    try:
        return EncodeOptions(**values)
    except ParameterError as exc:
        flag = EncodeOptions.flag(exc.option) if exc.option else None
        if flag:
            raise exc.renamed(flag) from None
        raise


__all__ = [
    "BOUNDARIES",
    "CHOOSE",
    "DEFAULT_CHOOSE",
    "FREE_BASIS_WORK",
    "KNOB_CLUSTERS",
    "KNOB_MARGIN",
    "KNOB_PIECES",
    "MAX_BASIS_RATIO",
    "PILOT_FRAMES",
    "PILOT_MIN_FRAMES",
    "DEFAULT_BIAS",
    "DEFAULT_BOUNDARIES",
    "DEFAULT_FACE_ORDER",
    "DEFAULT_FRAGMENT_FRAMES",
    "DEFAULT_FRAME_CORRECTIONS",
    "DEFAULT_MAX_FRAME_KG",
    "DEFAULT_FILE_MOTION",
    "DEFAULT_FILE_MAX_FRAME_KG",
    "FILE_DEFAULTS",
    "FRAME_BOUND_SHORT",
    "DEFAULT_MOTION",
    "DEFAULT_MOTION_PARTS",
    "MOTION_MODES",
    "DEFAULT_QUALITY",
    "DEFAULT_RATE_SCOPE",
    "DEFAULT_ROUNDING",
    "DEFAULT_SHAPES",
    "DEFAULT_TEMPORAL",
    "RATE_KINDS",
    "RATE_SCOPES",
    "RECOMMENDED_PARAMS",
    "TEMPORAL_IDS",
    "EncodeOptions",
    "FACE_ORDERS",
    "FRAME_KG_FACTOR",
    "RateTarget",
    "options_from_flags",
]
