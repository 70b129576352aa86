"""The ``gui --do`` mini-language: panel actions in order, for tests and bug reports.

    gui INPUT --do "set clusters=3 segments=8 factor=90; reconstruct; frame 20; field error;
                    screenshot shot.png; save-frames OUT; save-mmc out.mmc; quit"

Statements are separated by ``;`` (or new lines); each is an action name and its arguments, split like
a shell line (quote paths with spaces). Every action is a method of
:class:`~meshlab_motion.vis.gui.state.GuiState`, run by the window in order (so ``screenshot`` captures the
real window). An action that fails ends the script with its one-line error (exit 2), unless it is
written ``try ACTION``: then its error line is printed and the script goes on (the window survives a
bad input; tests use this). :func:`parse` checks the whole script before anything runs.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass

from ...errors import ParameterError

#: action -> (GuiState method, positional argument names, help). ``k=v`` words are keyword arguments.
ACTIONS = {
    "load": ("load", ("path",), "load PATH [frames=SEL] [max-vertices=K] [prim=PATH] [topology=MESH]: load a "
                                "sequence"),
    "read": ("load_reconstruction", ("path",), "read PATH: show a reconstruction (.mmc or folder)"),
    "set": ("set", (), "set NAME=VALUE ...: clusters (S), segments (K), alpha, factor, seed, temporal, "
                       "max-segment-vertices, codec, quality, target-kg, target-bpvf, choose, field, show, "
                       "fps, camera, view (a rate selects its mode: target-kg=0.2 codes a file as "
                       "compress -o --target-kg 0.2, factor=90 the in-memory experiment)"),
    "reconstruct": ("reconstruct", (), "reconstruct: run the method with the settings (waits for it)"),
    "frame": ("goto", ("n",), "frame N: go to frame N (1-based)"),
    "next": ("step", (), "next: next frame"),
    "previous": ("step", (), "previous: previous frame"),
    "play": ("play_frames", ("n",), "play N: play N frames in the window, each one drawn"),
    "field": ("set_field", ("name",), "field NAME: error, curvature, torsion, segment, cluster"),
    "show": ("set_show", ("which",), "show both|original|reconstructed"),
    "camera": ("set_camera", ("mode",), "camera fixed|follow|auto"),
    "view": ("set_view", ("view",), "view side|front|top|x,y,z"),
    "speed": ("set_fps", ("fps",), "speed FPS: playback speed"),
    "hottest": ("hottest", (), "hottest: locate the hottest vertex of the frame (marker)"),
    "choose": ("choose", ("number",), "choose N: show result #N of the list again"),
    "results": ("results_text", (), "results: print the list of results"),
    "candidates": ("candidates_text", (), "candidates: the automatic choice's candidates of the shown file "
                                          "(pilot bytes, estimated bpvf, KG, step; * the chosen)"),
    "screenshot": ("screenshot", ("path",), "screenshot PATH [overwrite]: the window as PNG"),
    "save-frames": ("save_frames", ("out",), "save-frames OUT [overwrite]: reconstructed frames"),
    "save-mmc": ("save_mmc", ("path",), "save-mmc PATH [overwrite]: the .mmc file"),
    "save-annotated": ("save_annotated", ("out",), "save-annotated OUT [overwrite]: the MeshLab export"),
    "command": ("command", (), "command: print the equivalent `meshlab-motion compress` command"),
    "defaults": ("defaults", (), "defaults: every method and codec field back to compress -o's defaults"),
    "tab": ("show_tab", ("name",), "tab NAME: show the panel's tab (Load, Method, Results, Rate, Save or "
                                   "Keys)"),
    "layout": ("layout", (), "layout: measure the panel and the view's text (what fits, what is clipped)"),
    "quit": ("quit", (), "quit: close the window (exit 0)"),
}
TRY_HELP = "try ACTION ...: run ACTION; on an error print its line and go on (instead of exit 2)"


#: ``NAME=VALUE`` options of the actions that take them.
OPTIONS = {"load": ("frames", "max-vertices", "prim", "topology"), "save-frames": ("overwrite",),
           "screenshot": ("overwrite",),
           "save-mmc": ("overwrite",), "save-annotated": ("overwrite",)}


@dataclass(frozen=True)
class Step:
    """One parsed statement: ``verb``, the state ``method``, ``args``, ``kwargs`` and its ``text``."""

    verb: str
    method: str
    args: tuple
    kwargs: dict
    text: str
    tolerant: bool = False  # ``try ACTION``: print its error line and go on


def help_text() -> str:
    """The actions, one per line (for ``--help``)."""
    return "\n".join(f"  {h}" for h in [*(h for _, _, h in ACTIONS.values()), TRY_HELP])


def parse(script: str) -> list[Step]:
    """Parse a ``--do`` script (raises ``ParameterError`` naming the bad statement)."""
    steps = []
    for raw in script.replace("\n", ";").split(";"):
        text = raw.strip()
        if not text:
            continue
        try:
            words = shlex.split(text)
        except ValueError as exc:
            raise ParameterError(f"--do: cannot parse {text!r}: {exc}") from None
        tolerant = words[0].lower() == "try"
        if tolerant:
            words = words[1:]
            if not words:
                raise ParameterError(f"--do: try needs an action, got {text!r}")
        verb, rest = words[0].lower(), words[1:]
        if verb not in ACTIONS:
            raise ParameterError(f"--do: unknown action {verb!r} in {text!r}; actions: {', '.join(ACTIONS)}")
        method, names, _ = ACTIONS[verb]
        args, kwargs = [], {}
        for w in rest:
            key, eq, value = w.partition("=")
            if verb == "set" and eq:
                if not key or value == "":
                    raise ParameterError(f"--do: {w!r} in {text!r} is not NAME=VALUE")
                kwargs[key] = value
            elif eq and key in OPTIONS.get(verb, ()):
                kwargs[key.replace("-", "_")] = value
            elif w == "overwrite" and "overwrite" in OPTIONS.get(verb, ()):
                kwargs["overwrite"] = "yes"
            else:
                args.append(w)
        if verb == "set" and (args or not kwargs):
            raise ParameterError(f"--do: set takes NAME=VALUE words, got {text!r}")
        if verb != "set" and len(args) != len(names):
            want = " ".join(n.upper() for n in names) or "no arguments"
            raise ParameterError(f"--do: {verb} takes {want}, got {text!r}")
        if verb in ("next", "previous"):
            args = [1 if verb == "next" else -1]
        if "overwrite" in kwargs:
            kwargs["overwrite"] = kwargs["overwrite"].lower() in ("1", "true", "yes")
        steps.append(Step(verb, method, tuple(args), kwargs, text, tolerant))
    return steps
