"""Arguments and checks shared by every front end: the CLI's commands, ``filters/`` and ``gui``.

One place defines INPUT / ``--frames`` / ``--max-vertices``, the method's parameters (everything in
``method.Params``) and the compressed file's rate control, and turns parsed arguments into the library's
values (:func:`params_from_args`, :func:`encode_options`, :func:`load_options`) once, so the front ends
cannot drift apart.

One-file inputs and outputs
    :func:`add_format_arguments` (part of :func:`add_input_arguments`) adds ``--prim PATH`` and
    ``--topology MESH``; :func:`format_options` gives just those (the pipeline's jobs list the files an
    input names, ``exchange.input_files``, and check their outputs against them before any work);
    :func:`run_script` gives ``filters/`` scripts the command line's one-line errors and warnings.
"""

from __future__ import annotations

import argparse
import shutil
import sys

from ..errors import ParameterError

#: ``compress -o`` defaults: the codec's ``RECOMMENDED_PARAMS`` (repeated so ``--help`` imports no codec).
FILE_DEFAULTS = {"clusters": 1, "segments": 1, "max_segment_vertices": 1000}


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, like every other error of the command
    (``compress: error: argument --target-kg: invalid float value: 'abc' (see ... --help)``), not the
    usage block; its sub-command parsers are of the same class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def filter_parser(
    script: str,
    doc: str,
    *,
    output_metavar: str = "OUTDIR",
    output_help: str | None = None,
    reconstruction: bool = False,
):
    """The parser of a ``filters/`` script: ``prog`` ``python filters/<script>``, the module docstring's
    first paragraph as description and the rest as epilog, the input arguments of the CLI, and
    ``-o OUTPUT``.

    ``reconstruction``: the script compares INPUT with a reconstruction, which it takes as
    ``meshlab-motion view | render | annotate`` do (:func:`add_shown_input_arguments`: ``INPUT
    [RECONSTRUCTION]``); the former ``-r RECONSTRUCTION`` is kept as a hidden alias that prints one
    deprecation line (:func:`run_script`)."""
    p = OneLineParser(
        prog=f"python filters/{script}",
        description=doc.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=doc.split("\n\n", 1)[1],
    )
    if reconstruction:
        add_shown_input_arguments(p)
        add_max_vertices_argument(p)
        add_format_arguments(p)
        p.add_argument("-r", "--reconstruction", dest="deprecated_reconstruction", default=None,
                       metavar="RECONSTRUCTION", help=argparse.SUPPRESS)
    else:
        add_input_arguments(p)
    p.add_argument("-o", "--output", required=True, metavar=output_metavar, help=output_help)
    return p


def add_shown_input_arguments(p) -> None:
    """``INPUT [RECONSTRUCTION]`` and ``--frames``: what the commands that show a compression's error take
    (``view``, ``render``, ``annotate``, ``filters/inspect_errors.py``, ``filters/export_meshlab.py``)."""
    p.add_argument("input", metavar="INPUT",
                   help="folder (or glob) of the original frames, or one animation file (USD, glTF, ...)")
    p.add_argument("reconstruction", metavar="RECONSTRUCTION", nargs="?", default=None,
                   help="anim.mmc file or folder of reconstructed OBJ frames (default: run the method)")
    add_frames_argument(p)


def add_frames_argument(p) -> None:
    p.add_argument(
        "--frames",
        default=None,
        metavar="SEL",
        help="frame selection: N (the first N) or start:stop:step (0-based, like Python)",
    )


def add_max_vertices_argument(p) -> None:
    p.add_argument(
        "--max-vertices",
        type=int,
        default=None,
        metavar="K",
        help="quick trials: keep the first K vertices and the faces entirely among them",
    )


def deprecated_reconstruction(args, prog: str, parser) -> None:
    """Move a ``filters/`` script's deprecated ``-r RECONSTRUCTION`` to ``args.reconstruction`` with one
    deprecation line on stderr; both forms at once is a one-line usage error."""
    given = getattr(args, "deprecated_reconstruction", None)
    if given is None:
        return
    if args.reconstruction is not None:
        parser.error(f"RECONSTRUCTION given twice ({args.reconstruction!r} and -r {given!r}): give it once, "
                     "as the second argument")
    print(f"{prog}: warning: -r RECONSTRUCTION is deprecated: give it as the second argument "
          f"(INPUT RECONSTRUCTION, as meshlab-motion view takes it)", file=sys.stderr)
    args.reconstruction = given


def add_input_arguments(p) -> None:
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="a folder of frames, a glob pattern (quoted), or frame files (natural-sorted)",
    )
    add_frames_argument(p)
    add_max_vertices_argument(p)
    add_format_arguments(p)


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
    """The input of a command: ``INPUT...`` (one path, or the list) or the single ``INPUT`` of
    :func:`add_shown_input_arguments`."""
    inputs = getattr(args, "inputs", None)
    if inputs is None:
        return args.input
    return inputs[0] if len(inputs) == 1 else list(inputs)


class StageProgress:
    """A tqdm bar over named stages on stderr (hidden when stderr is not a terminal)."""

    def __init__(self, stages: list[str], *, enabled: bool | None = None):
        self.stages = list(stages)
        self.done = 0
        self.bar = None
        if not (sys.stderr.isatty() if enabled is None else enabled):
            return  # no bar: tqdm is not even imported
        from tqdm import tqdm

        cols = shutil.get_terminal_size((80, 24)).columns  # falls back when the tty reports 0 columns
        self.bar = tqdm(
            total=len(self.stages),
            file=sys.stderr,
            leave=False,
            unit="stage",
            ncols=min(cols, 100),
            bar_format="{desc:<10} {bar} {n_fmt}/{total_fmt} stages [{elapsed}]",
        )

    def __call__(self, name: str) -> None:
        if self.bar is None:
            return
        if name in self.stages:
            k = self.stages.index(name)
            if k > self.done:
                self.bar.update(k - self.done)
                self.done = k
        self.bar.set_description(name)

    def close(self) -> None:
        if self.bar is None:
            return
        self.bar.update(len(self.stages) - self.done)
        self.bar.close()


class FrameProgress:
    """A tqdm bar of frames read (or fragments coded and decoded: ``unit="fragment"``, sequences of a
    ``batch``: ``unit="sequence"``), on stderr, shown only on a terminal unless ``enabled`` says (a
    ``progress(done, total)`` callback; ``--quiet`` passes ``enabled=False``)."""

    def __init__(self, *, enabled: bool | None = None, desc: str = "frames", unit: str = "frame"):
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.desc = desc
        self.unit = unit
        self.bar = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            from tqdm import tqdm

            cols = shutil.get_terminal_size((80, 24)).columns
            self.bar = tqdm(
                total=total, file=sys.stderr, leave=False, unit=self.unit, desc=self.desc,
                ncols=min(cols, 100),
            )
        if total != self.bar.total or done < self.bar.n:  # a new pass (measuring, then coding)
            self.bar.reset(total=total)
        self.bar.update(done - self.bar.n)

    def note(self, text: str) -> None:
        """Show ``text`` after the bar (e.g. the sequence that just finished)."""
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def frame_bound_arg(text: str):
    """``--max-frame-kg``: a number, ``auto`` or ``none`` (``"none"`` kept as text: the options' None)."""
    word = text.strip().lower()
    if word in ("auto", "short", "none"):
        return word
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number, 'auto', 'short' or 'none', got {text!r}") from None


def add_rate_arguments(p) -> None:
    """Rate control of the compressed file (``-o``): at most one of the four."""
    from ..codec.options import (
        BOUNDARIES,
        CHOOSE,
        DEFAULT_BOUNDARIES,
        DEFAULT_FACE_ORDER,
        DEFAULT_FILE_MOTION,
        DEFAULT_FRAGMENT_FRAMES,
        DEFAULT_MOTION,
        DEFAULT_MOTION_PARTS,
        DEFAULT_QUALITY,
        DEFAULT_TEMPORAL,
        FACE_ORDERS,
        FRAME_KG_FACTOR,
        MOTION_MODES,
        TEMPORAL_IDS,
    )

    g = p.add_argument_group("compressed file (-o)")
    r = g.add_mutually_exclusive_group()
    r.add_argument(
        "--target-kg",
        type=float,
        default=None,
        metavar="E",
        help="largest step whose decoded file has KG error <= E percent (closed loop)",
    )
    g.add_argument(
        "--max-frame-kg",
        type=frame_bound_arg,
        default=None,
        metavar="E",
        help=f"with --target-kg: every decoded frame's own KG (the frame against its own spread) <= E "
        f"percent too; 'auto' is {FRAME_KG_FACTOR:g} x the target; 'none': only the sequence's KG; default "
        "for compress -o and the window: short ('auto' on sequences of at most 64 frames, "
        "+0.1-1.6 %% bytes on the Blender scenes; none on longer ones, where the bound costs +20 %% on the "
        "tuning corpus and +25 %% on cow: docs/codec.md)",
    )
    g.add_argument(
        "--frame-corrections",
        choices=("on", "off"),
        default=None,
        help="under --max-frame-kg: a frame still over the bound may get its own correction in its fragment "
        "(format version 5; kept where smaller than a finer fragment), default on; off: finer fragments only",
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
        default=None,
        metavar="N",
        help=f"longest temporal fragment, each decodable on its own (default {DEFAULT_FRAGMENT_FRAMES}; "
        ">= the frame count: one block)",
    )
    g.add_argument(
        "--fragment-boundaries",
        choices=BOUNDARIES,
        default=None,
        help=f"cut fragments where the motion changes or at equal lengths (default {DEFAULT_BOUNDARIES})",
    )
    g.add_argument(
        "--choose",
        choices=CHOOSE,
        default=None,
        help="method parameters (-S, --max-segment-vertices) chosen by the coded size of a pilot window "
        "at the rate target (auto; compress -o's default unless -S/-K/--max-segment-vertices or "
        "--target-bpvf is given) or fixed",
    )
    g.add_argument(
        "--face-order",
        choices=FACE_ORDERS,
        default=None,
        help="keep: faces come back in the input's order and corner order; any: the same triangles in "
        "the decoder's traversal order, smaller (the vertex order is kept either way; polygons, UVs and "
        f"materials keep the order) (default {DEFAULT_FACE_ORDER})",
    )
    g.add_argument(
        "--motion",
        choices=MOTION_MODES,
        default=None,
        help="per-part rigid motion compensation (format version 5): on, off, or auto (a cheap test of "
        "16 frames first, then, where it may win, a pilot of up to 64 frames coded with and without it; "
        f"pays on rigid parts, e.g. a robot; keeps --max-frame-kg) (default: {DEFAULT_FILE_MOTION} for "
        f"compress -o, {DEFAULT_MOTION} for batch and the Python API)",
    )
    g.add_argument(
        "--motion-parts",
        type=int,
        default=None,
        metavar="P",
        help="k-means parts of the motion model before the split into connected pieces and the merge "
        f"of pieces that move as one (default {DEFAULT_MOTION_PARTS})",
    )
    g.add_argument(
        "--exact-attributes",
        action="store_true",
        help="store UVs bit-exact (default: quantized to 1/8192 of their range, half a texel at 4K)",
    )


#: The flags that fix the method parameters the automatic choice (``--choose auto``) would pick.
KNOB_FLAGS = {"clusters": "-S", "segments": "-K", "max_segment_vertices": "--max-segment-vertices"}


def file_choose(choose, given: list[str], rate_kind: str | None, *, auto_default: bool = True,
                option: str = "--choose", knobs: str = "-S and --max-segment-vertices",
                fixed: str = "--choose fixed") -> str | None:
    """The ``compress -o`` rule for the method parameters, once for every front end: ``choose`` as
    given, else ``"auto"`` with ``auto_default`` unless a knob was given (``given``: the names of the
    knobs given, as the front end spells them) or the rate is ``target_bpvf`` (then None: the options'
    default, fixed). ``auto`` beside a given knob is refused (``ParameterError``; ``option``, ``knobs``
    and ``fixed`` are how the front end spells the option, the knobs it picks and its fixed value)."""
    if choose == "auto" and given:
        raise ParameterError(f"{option} auto picks {knobs} itself: drop {given[0]} or give {fixed}")
    if choose is None and auto_default and not given and rate_kind != "target_bpvf":
        return "auto"
    return choose


def choose_from_args(args, auto_default: bool) -> str | None:
    """``--choose`` of the command line (:func:`file_choose` over the flags of ``KNOB_FLAGS`` given)."""
    given = [flag for name, flag in KNOB_FLAGS.items() if getattr(args, name, None) is not None]
    kind = "target_bpvf" if getattr(args, "target_bpvf", None) is not None else None
    return file_choose(getattr(args, "choose", None), given, kind, auto_default=auto_default)


def encode_options(args, *, parallel: bool = True, auto_default: bool = False):
    """The ``codec.EncodeOptions`` of the command line's codec flags (rate target, ``--time-transform``,
    ``--fragment-frames``, ``--fragment-boundaries``, ``--face-order``, ``--max-frame-kg``, ``--choose``
    (:func:`choose_from_args`), ``--exact-attributes`` and, with ``parallel``, ``--workers``/``--scheduler``),
    built and checked once; an error names the flag (``--target-kg must be a positive number, got -1``)."""
    from ..codec.options import FILE_DEFAULTS, RATE_KINDS, options_from_flags

    names = {"time_transform": "temporal", "fragment_frames": "fragment_frames",
             "fragment_boundaries": "boundaries", "exact_attributes": "exact_attributes",
             "face_order": "face_order", "motion": "motion", "motion_parts": "motion_parts"}
    if parallel:
        names.update(workers="workers", scheduler="scheduler")
    values = {k: getattr(args, k, None) for k in RATE_KINDS}
    values.update({option: getattr(args, arg, None) for arg, option in names.items()})
    values["choose"] = choose_from_args(args, auto_default)
    values = {k: v for k, v in values.items() if v is not None}
    bound = getattr(args, "max_frame_kg", None)
    if bound is not None:
        values["max_frame_kg"] = None if bound == "none" else bound
    if auto_default:  # compress -o: the file defaults (motion chosen, short sequences bounded per frame)
        for key, value in FILE_DEFAULTS.items():
            values.setdefault(key, value)
    fix = getattr(args, "frame_corrections", None)
    if fix is not None:
        values["frame_corrections"] = fix == "on"
    return options_from_flags(**values)


def add_parallel_arguments(p, what: str = "fragments") -> None:
    """``--workers N`` and ``--scheduler ADDRESS``: where independent jobs run (files do not change)."""
    g = p.add_argument_group("parallel")
    g.add_argument("--workers", type=int, default=None, metavar="N", help=f"code {what} in N local processes")
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help=f"code {what} on a Dask cluster (tcp://host:8786); needs pip install 'meshlab-motion[dask]'",
    )


def load_options(args) -> dict:
    """``frames``/``max_vertices`` (and one-file format options) for ``exchange.load_sequence``."""
    out = {"frames": getattr(args, "frames", None), "max_vertices": getattr(args, "max_vertices", None)}
    for name in ("prim", "topology"):
        if getattr(args, name, None) is not None:
            out[name] = getattr(args, name)
    return out


def require_positive(name: str, value) -> None:
    if value is not None and not value > 0:
        raise ParameterError(f"{name} must be positive, got {value}")


def add_format_arguments(p) -> None:
    """``--prim PATH`` (USD prim / glTF mesh / Alembic object) and ``--topology MESH`` (point caches)."""
    p.add_argument(
        "--prim",
        default=None,
        metavar="PATH",
        help="one-file inputs with several meshes: the USD Mesh prim, Alembic object or glTF mesh to read",
    )
    p.add_argument(
        "--topology",
        default=None,
        metavar="MESH",
        help="point caches (.pc2/.mdd): the rest mesh (OBJ/PLY/USD) whose polygons the positions move",
    )


def format_options(args) -> dict:
    """Only the one-file format options (``prim``, ``topology``) given on the command line."""
    return {k: getattr(args, k) for k in ("prim", "topology") if getattr(args, k, None) is not None}


def run_script(prog: str, parser, run, argv=None) -> int:
    """Parse ``argv`` with ``parser``, call ``run(args)``; what the package raises on purpose and file
    errors become one line ``"<prog>: error: ..."`` (exit status 2), each warning one line
    ``"<prog>: warning: ..."`` — the command line's behaviour, for ``filters/`` scripts."""
    import sys
    import warnings

    from ..errors import MeshlabMotionError

    args = parser.parse_args(argv)
    deprecated_reconstruction(args, prog, parser)

    from ..errors import LoadNotice, WriteNotice

    def show(message, category, filename, lineno, file=None, line=None):
        kind = "note" if issubclass(category, (LoadNotice, WriteNotice)) else "warning"
        print(f"{prog}: {kind}: {message}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        try:
            return int(run(args) or 0)
        except (MeshlabMotionError, OSError) as exc:
            name = getattr(exc, "filename", None)
            text = f"{name}: {exc.strerror or exc}" if isinstance(exc, OSError) and name else str(exc)
            print(f"{prog}: error: {text}", file=sys.stderr)
            return 2
