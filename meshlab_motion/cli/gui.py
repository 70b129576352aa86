"""``meshlab-motion gui [INPUT [RECONSTRUCTION]]``: the interactive window (control panel + 3-D view).

Argument parsing and printing only: the panel's actions are :class:`meshlab_motion.vis.gui.state.GuiState`
methods, the window is :mod:`meshlab_motion.vis.gui.window` (polyscope, the ``gui`` extra).
"""

from __future__ import annotations

import argparse
import sys


def _size(text: str) -> tuple[int, int]:
    from ..vis.gui.window import MIN_SIZE  # the smallest window the panel's layout fits (measured)

    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1440x820, got {text!r}") from None
    if w < MIN_SIZE[0] or h < MIN_SIZE[1] or w > 8192 or h > 8192:
        raise argparse.ArgumentTypeError(f"size must be between {MIN_SIZE[0]}x{MIN_SIZE[1]} and 8192x8192, "
                                         f"got {text!r}")
    return w, h


def run_gui(args) -> int:
    from ..extras import check
    from ..fields import FIELD_NAMES  # noqa: F401 - choices checked by argparse
    from ..vis.gui.script import parse
    from ..vis.gui.state import GuiState
    from ..vis.gui.window import run_gui as open_window
    from .args import format_options

    steps = parse(args.do) if args.do is not None else None  # a bad script fails before the window
    check("polyscope", "gui")  # and a missing window toolkit, before anything is loaded
    state = GuiState(fps=args.fps, camera=args.camera, view=args.view)
    settings = {k: v for k, v in (("clusters", args.clusters), ("segments", args.segments),
                                  ("alpha", args.alpha), ("factor", args.factor), ("seed", args.seed),
                                  ("temporal", args.temporal),
                                  ("max_segment_vertices", args.max_segment_vertices)) if v is not None}
    for name in ("quality", "target_kg", "target_bpvf", "choose"):  # a rate selects its mode, as in set
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    if settings:
        state.set(**settings)  # bad values: one line, exit 2 (before the window)
    scripted = steps is not None
    if args.input is not None:
        line = state.do("load", args.input, frames=args.frames, max_vertices=args.max_vertices,
                        **format_options(args))
        if line is None and scripted:
            print(state.error, file=sys.stderr)
            return 2
        if line is not None:
            print(line, flush=True)
        if line is not None and args.reconstruction is not None:
            line = state.do("load_reconstruction", args.reconstruction)
            if line is None and scripted:
                print(state.error, file=sys.stderr)
                return 2
            if line is not None:
                print(line, flush=True)
    elif args.reconstruction is not None:
        print("meshlab-motion: error: RECONSTRUCTION needs INPUT", file=sys.stderr)
        return 2
    if state.error and not scripted:
        print(state.error, file=sys.stderr)  # also shown in the panel; the window opens regardless
    state.set_field(args.field)
    if args.show != "both" and state.current is not None:
        state.set_show(args.show)
    return open_window(state, steps=steps, size=args.size, timeout=args.timeout)


def register(subparsers) -> None:
    from ..fields import FIELD_NAMES
    from ..vis.gui.script import help_text
    from ..vis.gui.window import keys_help
    from ..vis.render import CAMERAS
    from .args import add_format_arguments

    g = subparsers.add_parser(
        "gui", help="the interactive window: load, set S/K/alpha/factor, reconstruct, compare, inspect, save",
        description="One window: a control panel (load; the method's parameters and the codec; "
                    "Reconstruct in the background with progress and cancel; the last results listed "
                    "with KG error, RMSE, max error, bpvf and time; the per-frame KG plot with the "
                    "temporal clusters; playback; field, colour legend and hottest vertex; save frames, "
                    ".mmc, MeshLab export, screenshot and the equivalent `compress` command) beside the "
                    "3-D view (orbit: drag; zoom: scroll). Needs a display; with --do and no display it "
                    "runs on EGL. Needs the gui extra: pip install 'meshlab-motion[gui]'.",
        epilog="keys:\n" + keys_help() + "\n\n--do actions (separated by ;):\n" + help_text()
               + "\n\nexample:\n  meshlab-motion gui ../shared/data/horse-gallop --do "
                 "\"set clusters=3 segments=8 factor=90; reconstruct; frame 20; field error;\n"
                 "      screenshot shot.png; save-frames OUT; save-mmc out.mmc; quit\"",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g.add_argument("input", metavar="INPUT", nargs="?", default=None,
                   help="folder (or glob) of the frames to load at start (or type it in the panel)")
    g.add_argument("reconstruction", metavar="RECONSTRUCTION", nargs="?", default=None,
                   help="an .mmc file or a folder of reconstructed frames to show at start")
    g.add_argument("--frames", default=None, metavar="SEL",
                   help="frame selection: N (the first N) or start:stop:step (0-based)")
    g.add_argument("--max-vertices", type=int, default=None, metavar="K", help="vertex cap for quick trials")
    add_format_arguments(g)
    m = g.add_argument_group("method (the panel's initial values)")
    m.add_argument("-S", "--clusters", type=int, default=None,
                   help="temporal clusters (default: as compress, or compress -o with a file's rate)")
    m.add_argument("-K", "--segments", type=int, default=None,
                   help="spatial segments per cluster (default: as compress / compress -o)")
    m.add_argument("--alpha", type=float, default=None,
                   help="position weight in [0, 1] (default 0.5)")
    m.add_argument("--factor", type=float, default=None,
                   help="the in-memory experiment (compress without -o): percent of GFT coefficients zeroed")
    m.add_argument("--seed", type=int, default=None, help="k-means seed (default 0)")
    m.add_argument("--temporal", choices=("contiguous", "kmeans"), default=None)
    m.add_argument("--max-segment-vertices", type=int, default=None, metavar="N",
                   help="split segments larger than N vertices (default: as compress / compress -o)")
    m.add_argument("--choose", choices=("auto", "fixed"), default=None,
                   help="a file's method parameters chosen by a pilot (auto: compress -o's default "
                        "unless -S/-K/--max-segment-vertices or --target-bpvf is given) or fixed")
    r = m.add_mutually_exclusive_group()
    r.add_argument("--quality", type=float, default=None,
                   help="code a real .mmc file at this quality (the window's default: compress -o's)")
    r.add_argument("--target-kg", type=float, default=None, metavar="E", help="code a file with KG <= E %%")
    r.add_argument("--target-bpvf", type=float, default=None, metavar="B", help="code a file of <= B bpvf")
    v = g.add_argument_group("view")
    v.add_argument("--field", choices=FIELD_NAMES, default="error", help="field shown first (default error)")
    v.add_argument("--show", choices=("both", "original", "reconstructed"), default="both")
    v.add_argument("--fps", type=float, default=12.0, help="playback speed (default 12)")
    v.add_argument("--camera", choices=CAMERAS, default="auto",
                   help="fixed, follow, or auto (default: follow a model that travels more than its size)")
    v.add_argument("--view", default="side", metavar="DIR", help="side (default), front, top or x,y,z")
    v.add_argument("--size", type=_size, default=(1440, 820), help="window size WxH (default 1440x820)")
    s = g.add_argument_group("scripted mode")
    s.add_argument("--do", default=None, metavar="SCRIPT",
                   help="run these panel actions in the window, print each result line, exit 0 "
                        "(or 2 with the panel's error line)")
    s.add_argument("--timeout", type=float, default=600.0, help="--do: give up after this many seconds")
    g.set_defaults(func=run_gui)
