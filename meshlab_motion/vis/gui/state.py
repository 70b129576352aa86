"""The gui's window state and the panel's actions, as plain methods: no toolkit is imported here.

:class:`GuiState` holds what the window shows (the loaded sequence, the panel's settings, the results
of the last reconstructions, playback, field, camera) and every action of the panel is one method that
returns the line the panel (and ``--do``) prints, or raises a ``MeshlabMotionError`` whose text is the
one-line error (:func:`error_line` formats it as the CLI does). Tests drive it directly; the window
(:mod:`.window`) only draws it and calls these methods.

The library calls that do the work are in one place, :func:`compute` (and :func:`load` /
:func:`reconstruction_from_path`), so the job can move to ``pipeline.compress`` without touching the
panel.
"""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from ... import metrics
from ...codec.options import DEFAULT_QUALITY, FILE_DEFAULTS, RECOMMENDED_PARAMS, EncodeOptions
from ...errors import MeshlabMotionError, ParameterError
from ...fields import FIELD_NAMES
from ...method import Params

CODECS = ("off", "quality", "target-kg", "target-bpvf")
TEMPORAL = ("contiguous", "kmeans")
SHOWS = ("both", "original", "reconstructed")
#: The panel's tabs (playback, field and view are below them, always shown).
TABS = ("Load", "Method", "Results", "Rate", "Save", "Keys")
HISTORY = 8  # results kept for comparison

#: Stages reported by a reconstruction, in order (``progress`` fractions are positions in this list).
STAGES_FACTOR = ["load", "motion", "temporal", "spatial", "bases", "transform", "metrics"]
STAGES_FILE = ["load", "motion", "temporal", "spatial", "encode", "decode", "metrics"]


def error_line(exc: BaseException) -> str:
    """The one line the CLI prints for an error (``meshlab-motion: error: ...``)."""
    if isinstance(exc, OSError) and getattr(exc, "filename", None):
        return f"meshlab-motion: error: {exc.filename}: {exc.strerror or exc}"
    return f"meshlab-motion: error: {exc}"


# ------------------------------------------------------------------------------------------ settings
#: The method's defaults (``compress`` without ``-o``, the paper's experiment) and the knobs whose
#: default depends on the mode: ``None`` in :class:`Settings` means "as the CLI would" --
#: ``method.Params()``'s value in memory, ``codec.RECOMMENDED_PARAMS``' for a file, where the
#: automatic choice (``EncodeOptions(choose="auto")``) picks them unless one is given, as ``compress -o``.
_METHOD = Params()
KNOBS = ("clusters", "segments", "max_segment_vertices")
#: Rate targets of a file, by codec name (the panel's and ``set``'s spelling) -> field.
RATES = {"quality": "quality", "target-kg": "target_kg", "target-bpvf": "target_bpvf"}
CHOOSES = ("auto", "fixed")


def _panel_name(name: str) -> str:
    return name.replace("_", "-")


@dataclass(frozen=True)
class Settings:
    """The panel's method and codec fields (what ``set`` changes).

    ``codec`` is ``"off"`` (the paper's experiment: zero ``factor`` percent of the GFT coefficients in
    memory, as ``compress`` without ``-o``) or the rate control of a real ``.mmc`` file (as
    ``compress -o``): ``quality`` (step = bbox diagonal * 2^-quality), ``target-kg`` or ``target-bpvf``;
    the reconstruction is then the decoded file, and ``factor`` plays no part. The default is
    ``compress -o``'s: a file at ``EncodeOptions()``' rate (``DEFAULT_QUALITY``).

    ``clusters``, ``segments``, ``max_segment_vertices`` left ``None`` take the mode's default, as the
    CLI does (:meth:`knob`); ``choose`` ``None`` is ``compress -o``'s rule (``cli.args.file_choose``:
    ``auto`` unless a knob is given or the rate is a bpvf target).
    """

    clusters: int | None = None
    segments: int | None = None
    alpha: float = _METHOD.alpha
    factor: float = _METHOD.factor
    seed: int = _METHOD.random_state
    temporal: str = "contiguous" if _METHOD.contiguous else "kmeans"
    max_segment_vertices: int | None = None
    codec: str = "quality"
    quality: float = DEFAULT_QUALITY
    target_kg: float = 0.5
    target_bpvf: float = 4.0
    choose: str | None = None

    @property
    def file(self) -> bool:
        """A real ``.mmc`` file (``compress -o``) rather than the in-memory experiment."""
        return self.codec != "off"

    def knob(self, name: str) -> int:
        """The value ``clusters`` / ``segments`` / ``max_segment_vertices`` takes in this mode."""
        value = getattr(self, name)
        if value is not None:
            return value
        return RECOMMENDED_PARAMS[name] if self.file else getattr(_METHOD, name)

    def given(self) -> list[str]:
        """The knobs given (not left to the mode's default), as ``set`` spells them."""
        return [_panel_name(k) for k in KNOBS if getattr(self, k) is not None]

    def chosen(self) -> str | None:
        """How a file's method parameters are chosen: ``"auto"``, ``"fixed"`` or None (the options'
        default, fixed): ``compress -o``'s rule (raises ``ParameterError`` for auto beside a knob)."""
        from ...cli.args import file_choose

        if self.choose is not None and self.choose not in CHOOSES:
            raise ParameterError(f"choose must be one of {', '.join(CHOOSES)}, got {self.choose!r}")
        if not self.file:
            return None
        return file_choose(self.choose, self.given(), RATES[self.codec], option="choose",
                           knobs="clusters and max-segment-vertices", fixed="choose=fixed")

    @property
    def auto(self) -> bool:
        """The automatic choice picks the method parameters of the file."""
        return self.chosen() == "auto"

    def params(self):
        """``method.Params`` of these settings (raises ``ParameterError``)."""
        if self.temporal not in TEMPORAL:
            raise ParameterError(f"temporal must be one of {', '.join(TEMPORAL)}, got {self.temporal!r}")
        return Params(clusters=self.knob("clusters"), segments=self.knob("segments"), alpha=self.alpha,
                      factor=self.factor, random_state=self.seed, contiguous=self.temporal == "contiguous",
                      max_segment_vertices=self.knob("max_segment_vertices"))

    def options(self):
        """The file's ``codec.EncodeOptions`` (built and checked here; ``None`` when ``codec`` is off):
        ``compress -o``'s: ``codec.options.FILE_DEFAULTS`` with the rate target and ``choose`` of
        :meth:`chosen`."""
        if self.codec not in CODECS:
            raise ParameterError(f"codec must be one of {', '.join(CODECS)}, got {self.codec!r}")
        if self.codec == "off":
            return None
        key = RATES[self.codec]
        choose = self.chosen()
        try:
            return EncodeOptions(**{key: float(getattr(self, key))}, **FILE_DEFAULTS,
                                 **({} if choose is None else {"choose": choose}))
        except ParameterError as exc:  # named as the panel names it ("target-kg")
            raise exc.renamed(self.codec if exc.option == key else _panel_name(exc.option or "")) from None

    def rate(self) -> dict | None:
        """The file's rate target as ``{kind: value}`` (``None`` when ``codec`` is off)."""
        options = self.options()
        return None if options is None else options.rate.as_dict()

    def check(self) -> None:
        self.params()
        self.options()


#: ``set`` names (the panel's fields), with the short forms the CLI uses.
SET_NAMES = {
    "clusters": "clusters", "s": "clusters", "segments": "segments", "k": "segments", "alpha": "alpha",
    "factor": "factor", "seed": "seed", "temporal": "temporal",
    "max-segment-vertices": "max_segment_vertices",
    "max_segment_vertices": "max_segment_vertices", "codec": "codec", "quality": "quality",
    "target-kg": "target_kg", "target_kg": "target_kg", "target-bpvf": "target_bpvf",
    "target_bpvf": "target_bpvf", "choose": "choose",
}
#: The type of every setting (``None`` for a knob: ``set S=default`` gives it back to the mode).
SET_TYPES = {"clusters": int, "segments": int, "alpha": float, "factor": float, "seed": int, "temporal": str,
             "max_segment_vertices": int, "codec": str, "quality": float, "target_kg": float,
             "target_bpvf": float, "choose": str}


def rate_mode(changes: dict) -> str | None:
    """The codec a ``set`` selects with its rate values (``quality``, ``target_kg``, ``target_bpvf``: that
    file mode; ``factor``: the in-memory experiment), None when it gives none; two are refused in one
    line, as the command line refuses ``--target-kg`` with ``--target-bpvf``."""
    given = [codec for codec, key in RATES.items() if key in changes]
    if len(given) > 1:
        raise ParameterError(f"{given[1]}: not allowed with {given[0]} (one rate target: "
                             f"{', '.join(RATES)})")
    if given and "factor" in changes:
        raise ParameterError(f"factor (the in-memory experiment) not allowed with {given[0]} (a file's "
                             "rate target): give one")
    mode = given[0] if given else ("off" if "factor" in changes else None)
    codec = changes.get("codec")
    if codec is not None and mode is not None and codec != mode:
        what = "factor" if mode == "off" else mode
        raise ParameterError(f"codec={codec} not allowed with {what}={changes[RATES.get(mode, 'factor')]:g}"
                             f" (which selects codec={mode}): give one")
    return mode


VIEW_NAMES = ("field", "show", "fps", "camera", "view")


def ranges(n_frames: int | None, n_vertices: int | None) -> dict:
    """Valid range of every numeric setting for a sequence of this size (the panel's sliders)."""
    from ...gft import MAX_DENSE_VERTICES

    return {
        "clusters": (1, max(1, n_frames or 1)), "segments": (1, max(1, min(n_vertices or 1, 256))),
        "alpha": (0.0, 1.0), "factor": (0.0, 99.0), "seed": (0, 2**31 - 1),
        "max_segment_vertices": (1, MAX_DENSE_VERTICES), "quality": (0.0, 40.0),
        "target_kg": (1e-4, 100.0), "target_bpvf": (0.01, 200.0),
    }


def _exact(value: float) -> str:
    """A number as the command line must get it to rebuild the same value (``0.2``, ``11``)."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _shown(value) -> str:
    if value is None:
        return "default"
    return f"{value:g}" if isinstance(value, float) else str(value)


# ------------------------------------------------------------------------------------------- results
@dataclass(eq=False)
class Result:
    """One reconstruction (a row of the comparison list).

    ``frames_hat (F, N, 3)`` on the cleaned vertices; ``analysis`` (frame and segment labels, kappa,
    tau); ``report`` as ``compress`` builds it (``kg_error``, ``rmse``, ``max_error``, ``per_frame_kg``,
    ``clusters``, ``segments``, ``params``, and ``file`` with bytes and bpvf for a coded file);
    ``data`` the ``.mmc`` bytes (coded results only); ``settings`` that produced it; ``seconds`` wall
    time; ``source`` ``"method"``, ``"file"`` or the path it was read from.
    """

    frames_hat: np.ndarray
    analysis: object
    report: dict
    settings: Settings | None
    seconds: float
    source: str
    data: bytes | None = None
    number: int = 0
    anim: object = field(default=None, repr=False)

    @property
    def kg_error(self) -> float:
        return float(self.report["kg_error"])

    @property
    def per_frame_kg(self) -> np.ndarray:
        return np.asarray(self.report["per_frame_kg"], dtype=np.float64)

    @property
    def bpvf(self) -> float | None:
        f = self.report.get("file")
        return None if f is None else float(f["bpvf"])

    @property
    def n_bytes(self) -> int | None:
        f = self.report.get("file")
        return None if f is None else int(f["bytes"])

    @cached_property
    def fields(self) -> dict:
        from ...fields import vertex_fields

        return vertex_fields(self.anim, self.analysis, self.frames_hat)

    @cached_property
    def scales(self) -> dict:
        from ...fields import field_scales

        return field_scales(self.fields)

    def line(self, source: str) -> str:
        """The error lines as ``compress`` prints them (``format_summary``'s last lines), one line."""
        from ...cli.compress import format_summary

        lines = format_summary(self.report, source).splitlines()[3:]
        if self.settings is None and self.report.get("file") is None:  # a folder read back: no factor
            lines = [lines[0].split(": ", 1)[1]]
        return "; ".join(lines)

    def short(self) -> str:
        """The comparison list's row as the panel shows it (about 45 characters; :meth:`describe` is
        its tooltip)."""
        s = self.settings
        if s is None:
            what = "read " + Path(self.source).name[:18]
        elif s.codec == "off":
            what = f"factor {s.factor:g}%"
        else:
            what = f"{s.codec} {next(iter(s.rate().values())):g}"
        rate = "" if self.bpvf is None else f", {self.bpvf:.3g} bpvf"
        return f"#{self.number} {what}: KG {self.kg_error:.3g}%{rate}"

    def describe(self) -> str:
        """One row of the comparison list (the method parameters the file used: the automatic
        choice's when it chose them)."""
        s = self.settings
        if s is None:
            what = "read " + Path(self.source).name
        else:
            p = self.report.get("params") or s.params().to_dict()
            value = None if s.codec == "off" else next(iter(s.rate().values()))
            rate = f"factor {s.factor:g}%" if value is None else f"{s.codec} {value:g}"
            auto = " (auto)" if s.file and s.auto else ""
            what = (f"S={p['clusters']} K={p['segments']} pieces<={p['max_segment_vertices']}{auto} "
                    f"a={s.alpha:g} {rate}")
        rate = "" if self.bpvf is None else f"  {self.bpvf:.3g} bpvf ({self.n_bytes} B)"
        return (f"#{self.number} {what}: KG {self.kg_error:.4g}%  RMSE {self.report['rmse']:.3g}  "
                f"max {100 * self.report['max_error']:.3g}%{rate}  {self.seconds:.1f} s")


# --------------------------------------------------------------------------------- the library calls
def load(source, *, frames=None, max_vertices=None, **options):
    """The loaded ``Animation`` (``exchange.load_sequence``; ``options``: ``prim``, ``topology``)."""
    from ... import exchange

    return exchange.load_sequence(source, frames=frames, max_vertices=max_vertices, **options)


def _errors_over_input(anim, frames_hat) -> dict:
    from ...sequence import restore_input_order

    cl = anim.cleaning
    return metrics.error_report(restore_input_order(anim.frames, cl), restore_input_order(frames_hat, cl))


def compute(anim, settings: Settings, progress=None) -> Result:
    """Reconstruct ``anim`` with the panel's settings: THE place where the gui calls the method.

    ``pipeline.run``, the job ``compress`` runs: ``codec`` off, the method at ``factor`` (``compress``
    without ``-o``); otherwise the ``.mmc`` file decoded again (``compress -o``), its bytes kept for
    "save .mmc". Errors are those ``compress`` reports (over the input's vertices).
    ``progress(stage)`` is called at each stage.
    """
    from ... import pipeline

    options = settings.options()
    t0 = time.perf_counter()
    res = pipeline.run(anim, settings.params(), options=options, file=options is not None, progress=progress)
    report = dict(res.report)
    report.pop("seconds", None)
    if options is not None:
        report["file"] = {**report["file"], "path": "(not saved)"}
    frames_hat, analysis, data = res.frames, res.analysis, res.data
    source = "method" if options is None else "file"
    return Result(frames_hat=frames_hat, analysis=analysis, report=report, settings=settings,
                  seconds=time.perf_counter() - t0, source=source, data=data, anim=anim)


def reconstruction_from_path(anim, path, settings: Settings, frames=None) -> Result:
    """A reconstruction read from a folder of frames or an ``.mmc`` file (``gui INPUT RECONSTRUCTION``)."""
    from ...pipeline import load_reconstruction

    t0 = time.perf_counter()
    recon, analysis, where = load_reconstruction(anim, path, params=settings.params(), frames=frames)
    report = {"frames": anim.n_frames, "vertices": anim.n_vertices, "faces": anim.n_faces,
              "clusters": analysis.clusters(), "segments": analysis.segment_sizes(),
              "params": settings.params().to_dict(), **_errors_over_input(anim, recon)}
    p = Path(path)
    if p.suffix.lower() == ".mmc" and p.is_file():
        data = p.read_bytes()
        from ...codec.encode import bpvf

        report["file"] = {"path": str(p), "bytes": len(data), "bpvf": bpvf(len(data), anim.n_frames,
                                                                           anim.n_vertices)}
    else:
        data = None
    return Result(frames_hat=recon, analysis=analysis, report=report, settings=None,
                  seconds=time.perf_counter() - t0, source=where, data=data, anim=anim)


# ------------------------------------------------------------------------------------------- the state
class GuiState:
    """Everything the window shows, and the panel's actions.

    Parameters
    ----------
    fps : float
        Playback speed.
    camera, view :
        Camera mode (``fixed``, ``follow``, ``auto``) and view direction (``side``, ``front``, ``top``,
        ``x,y,z``), as for ``render``.
    """

    def __init__(self, *, fps: float = 12.0, camera: str = "auto", view: str = "side"):
        from ..render import CAMERAS, parse_view

        if camera not in CAMERAS:
            raise ParameterError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
        parse_view(view)
        self.source = None            # what was loaded (path as given)
        self.load_options = {}        # its one-file format options (prim, topology)
        self.frames_sel = None        # frame selection as given
        self.max_vertices = None
        self.anim = None
        self.loaded = ""              # the load line (what was loaded, what cleaning changed)
        self.settings = Settings()
        self.results: list[Result] = []   # newest last, at most HISTORY
        self.current: Result | None = None
        self.counter = 0
        self.frame = 0
        self.playing = False
        self.fps = float(fps)
        self.field = "error"
        self.show = "both"
        self.camera = camera
        self.view = view
        self.marker: tuple[int, int] | None = None  # (frame, vertex) of the located hottest vertex
        self.error = ""               # the last error line ("" when the last action succeeded)
        self.load_error = ""          # the last load's error line (shown in the Load section)
        self.log: list[str] = []      # every result line, in order
        self.screenshot_hook = None   # set by the window: path -> None
        self.layout_hook = None       # set by the window: () -> the measured layout line
        self.tab = TABS[0]            # the panel's tab to show (the window selects it once)
        self.tab_version = 0          # bumped by show_tab
        self.version = 0              # bumped when what the 3-D view shows changes (geometry/colours)
        self._elapsed = 0.0

    # -------------------------------------------------------------------------------- running actions
    def do(self, action: str, *args, **kwargs) -> str | None:
        """Run one action; its line goes to ``log``, an error to ``error`` (returned as ``None``)."""
        try:
            line = getattr(self, action)(*args, **kwargs)
        except (MeshlabMotionError, OSError) as exc:
            self.error = error_line(exc)
            self.log.append(self.error)
            if action in ("load", "load_reconstruction"):
                self.load_error = self.error  # stays in the Load section until the next load
            return None
        self.error = ""
        if action in ("load", "load_reconstruction"):
            self.load_error = ""
        if line:
            self.log.append(line)
        return line

    def _need_anim(self):
        if self.anim is None:
            raise ParameterError("nothing loaded: give a sequence (folder of frames) and press Load")
        return self.anim

    def _need_result(self) -> Result:
        self._need_anim()
        if self.current is None:
            raise ParameterError("no reconstruction yet: press Reconstruct")
        return self.current

    # ----------------------------------------------------------------------------------------- load
    def load(self, source, frames=None, max_vertices=None, **options) -> str:
        """Load a sequence; on failure the previous one stays (the error is the CLI's line).

        ``options`` are the one-file formats' (``prim=`` USD/Alembic/glTF, ``topology=`` point caches);
        loading the same path again without any reuses the last ones (the panel has no field for them).
        """
        if source is None or not str(source).strip():
            raise ParameterError("no input given: type a folder of frames (or a glob) in the path field")
        if frames is not None and str(frames).strip() == "":
            frames = None
        if max_vertices is not None:
            if isinstance(max_vertices, str):
                if not max_vertices.strip():
                    max_vertices = None
                else:
                    try:
                        max_vertices = int(max_vertices)
                    except ValueError:
                        raise ParameterError(f"vertex cap must be an integer, got {max_vertices!r}") from None
            if max_vertices is not None and max_vertices < 3:
                raise ParameterError(f"vertex cap must be at least 3, got {max_vertices}")
        source = str(source).strip()
        options = {k: v for k, v in options.items() if v is not None and str(v).strip()}
        if not options and source == self.source:
            options = dict(self.load_options)
        anim = load(source, frames=frames, max_vertices=max_vertices, **options)
        self.anim, self.source, self.frames_sel, self.max_vertices = anim, source, frames, max_vertices
        self.load_options = options
        self.results, self.current, self.frame, self.marker = [], None, 0, None
        self.show = "original"
        self.version += 1
        c = anim.cleaning.counts
        changed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c.items() if v)
        clean = f"cleaning: {changed}" if changed else "cleaning: nothing to change"
        raw_v, raw_f = anim.cleaning.n_original, anim.cleaning.original_faces.shape[0]
        sizes = f"{anim.n_frames} frames, {raw_v} vertices, {raw_f} faces"
        if (raw_v, raw_f) != (anim.n_vertices, anim.n_faces):
            sizes += f" ({anim.n_vertices} vertices, {anim.n_faces} faces after cleaning)"
        notes = "".join(f"; {n}" for n in anim.notices)
        self.loaded = f"loaded {source}: {sizes}; {clean}{notes}"
        return self.loaded

    def load_reconstruction(self, path) -> str:
        """Show a reconstruction read from a folder of frames or an ``.mmc`` file."""
        anim = self._need_anim()
        res = reconstruction_from_path(anim, path, self.settings, frames=self.frames_sel)
        self._add(res)
        return f"read {path}: " + res.line(self.source)

    # ------------------------------------------------------------------------------------ settings
    def set(self, **values) -> str:
        """Change panel fields: ``clusters, segments, alpha, factor, seed, temporal,
        max_segment_vertices, codec, quality, target_kg, target_bpvf, choose`` (short: ``S``, ``K``)
        and the view's ``field, show, fps, camera, view``. All or nothing: a bad value changes none.

        A rate selects its mode as the command line does: ``quality``, ``target-kg`` or ``target-bpvf``
        codes a file at that target (``compress -o --target-kg``), ``factor`` the in-memory experiment
        (``compress --factor``); two rate targets at once are refused. ``S=default`` (``K``,
        ``max-segment-vertices`` too) gives a knob back to the mode's default (``compress -o``: the
        automatic choice)."""
        changes, view_changes = {}, {}
        for key, value in values.items():
            k = key.lower()
            if k in VIEW_NAMES:
                view_changes[k] = value
                continue
            name = SET_NAMES.get(k)
            if name is None:
                known = ", ".join(sorted({*SET_NAMES.values(), *VIEW_NAMES}))
                raise ParameterError(f"unknown setting {key!r}; settings are {known}")
            kind = SET_TYPES[name]
            if value is None or (name in (*KNOBS, "choose") and str(value).lower() == "default"):
                if name not in (*KNOBS, "choose"):
                    raise ParameterError(f"{_panel_name(name)} has no default to go back to")
                changes[name] = None
                continue
            try:
                changes[name] = kind(value) if kind is not int else int(str(value))
            except (TypeError, ValueError):
                want = {int: "an integer", float: "a number"}.get(kind, "text")
                raise ParameterError(f"{name} must be {want}, got {value!r}") from None
        mode = rate_mode(changes)
        if mode is not None and "codec" not in changes and mode != self.settings.codec:
            changes["codec"] = mode  # said in the line: the rate chose the mode
        new = replace(self.settings, **changes)
        new.check()
        if self.anim is not None:
            new.params().check(self.anim.n_frames, self.anim.n_vertices)
        for k, v in view_changes.items():
            {"field": self.set_field, "show": self.set_show, "fps": self.set_fps, "camera": self.set_camera,
             "view": self.set_view}[k](v)
        self.settings = new
        shown = {**{k: getattr(new, k) for k in changes}, **view_changes}
        return "set " + " ".join(f"{_panel_name(k)}={_shown(v)}" for k, v in shown.items())

    def set_field(self, name) -> str:
        if name not in FIELD_NAMES:
            raise ParameterError(f"field must be one of {', '.join(FIELD_NAMES)}, got {name!r}")
        self.field = name
        self.version += 1
        if self.current is None:
            return f"field {name} (shown after a reconstruction)"
        return "field " + self.current.scales[name].describe()

    def set_show(self, which) -> str:
        if which not in SHOWS:
            raise ParameterError(f"show must be one of {', '.join(SHOWS)}, got {which!r}")
        if which != "original":
            self._need_result()
        self.show = which
        self.version += 1
        return f"show {which}"

    def set_fps(self, fps) -> str:
        try:
            fps = float(fps)
        except (TypeError, ValueError):
            raise ParameterError(f"speed must be a number of frames per second, got {fps!r}") from None
        if not 0.25 <= fps <= 240:
            raise ParameterError(f"speed must be in [0.25, 240] frames per second, got {fps:g}")
        self.fps = fps
        return f"speed {fps:g} fps"

    def set_camera(self, mode) -> str:
        from ..render import CAMERAS, choose_camera

        if mode not in CAMERAS:
            raise ParameterError(f"camera must be one of {', '.join(CAMERAS)}, got {mode!r}")
        self.camera = mode
        self.version += 1
        if self.anim is None:
            return f"camera {mode}"
        return f"camera {mode} ({choose_camera(self.anim.frames, mode)})"

    def set_view(self, view) -> str:
        from ..render import parse_view

        parse_view(view)
        self.view = view
        self.version += 1
        return f"view {view}"

    # -------------------------------------------------------------------------------- reconstruct
    def reconstruct(self, progress=None) -> str:
        """Reconstruct with the panel's settings, here and now (the window uses :meth:`start`)."""
        anim = self._need_anim()
        self.settings.params().check(anim.n_frames, anim.n_vertices)
        res = compute(anim, self.settings, progress=progress)
        return self.finish(res)

    def finish(self, res: Result) -> str:
        """Make a finished reconstruction the shown one and list it; returns its ``compress`` line."""
        self._add(res)
        return res.line(self.source)

    def _add(self, res: Result) -> None:
        self.counter += 1
        res.number = self.counter
        res.anim = self.anim
        self.results = (self.results + [res])[-HISTORY:]
        self.current = res
        if self.show == "original":
            self.show = "both"
        self.marker = None
        self.version += 1

    def choose(self, number: int) -> str:
        """Show an earlier result of the list again (by its number), its settings back in the panel."""
        for r in self.results:
            if r.number == int(number):
                self.current = r
                if r.settings is not None:  # the panel shows the settings of what is shown
                    self.settings = r.settings
                self.marker = None
                self.version += 1
                return "showing " + r.describe()
        raise ParameterError(f"no result #{number} in the list (results: "
                             f"{', '.join('#' + str(r.number) for r in self.results) or 'none'})")

    # ------------------------------------------------------------------------------------ playback
    @property
    def n_frames(self) -> int:
        return 0 if self.anim is None else self.anim.n_frames

    def goto(self, n) -> str:
        """Go to frame ``n`` (1-based) and pause."""
        anim = self._need_anim()
        try:
            n = int(n)
        except (TypeError, ValueError):
            raise ParameterError(f"frame must be an integer 1..{anim.n_frames}, got {n!r}") from None
        if not 1 <= n <= anim.n_frames:
            raise ParameterError(f"frame must be in 1..{anim.n_frames}, got {n}")
        self.frame = n - 1
        self.playing = False
        self.version += 1
        return self.frame_line()

    def step(self, delta: int = 1) -> str:
        anim = self._need_anim()
        self.frame = (self.frame + int(delta)) % anim.n_frames
        self.playing = False
        self.version += 1
        return self.frame_line()

    def play(self, on: bool | None = None) -> str:
        self._need_anim()
        self.playing = (not self.playing) if on is None else bool(on)
        self._elapsed = 0.0
        return "playing" if self.playing else "paused at " + self.frame_line()

    def tick(self, elapsed: float) -> bool:
        """Advance playback by ``elapsed`` seconds (whole frames); True when the frame changed."""
        if not self.playing or self.anim is None:
            return False
        self._elapsed += elapsed
        steps = int(self._elapsed * self.fps)
        if steps <= 0:
            return False
        self._elapsed -= steps / self.fps
        self.frame = (self.frame + steps) % self.anim.n_frames
        self.version += 1
        return True

    def frame_line(self) -> str:
        anim = self._need_anim()
        text = f"frame {self.frame + 1}/{anim.n_frames} ({anim.names[self.frame]})"
        if self.current is not None:
            text += f": KG error {self.current.per_frame_kg[self.frame]:.4g} %"
        return text

    def hottest(self) -> str:
        """Locate the vertex with the largest value of the shown field in this frame (marker)."""
        res = self._need_result()
        values = res.fields[self.field][self.frame]
        v = int(np.argmax(values))
        self.marker = (self.frame, v)
        self.version += 1
        inputs = np.flatnonzero(self.anim.cleaning.to_clean == v)
        where = res.frames_hat[self.frame, v]
        first = int(inputs[0]) + 1 if inputs.size else "-"
        return (f"frame {self.frame + 1}: hottest vertex {v + 1} (input vertex {first}) "
                f"{self.field} {values[v]:.4g} at ({where[0]:.4g}, {where[1]:.4g}, {where[2]:.4g})")

    # ------------------------------------------------------------------------------------ saving
    def _input_paths(self) -> list[Path]:
        """What the window read, which no save may replace (``pipeline.source_paths``)."""
        from ...pipeline import source_paths

        return source_paths(self.source, self.load_options.get("topology"))

    def save_frames(self, out, overwrite: bool = False) -> str:
        """Write the shown reconstruction as frames (the input's names, order and faces)."""
        from ...exchange.write import write_sequence

        res = self._need_result()
        paths = self._input_paths()  # frame files (and .mtl), or the one animation file (and topology)
        written = write_sequence(out, self.anim, res.frames_hat, overwrite=overwrite, inputs=paths)
        return f"wrote {len(written)} files to {out} (KG error {res.kg_error:.4g}% against the input)"

    def save_mmc(self, path, overwrite: bool = False) -> str:
        """Write the ``.mmc`` file: the shown result's bytes, or, for an in-memory (factor) result, the
        file coded now with the result's method settings and the panel's codec (default quality)."""
        from ... import exchange

        res = self._need_result()
        p = Path(path)
        exchange.check_outputs([p], inputs=self._input_paths(), overwrite=overwrite)
        data, note = res.data, ""
        if data is None:
            s = res.settings or self.settings
            if s.codec == "off":
                s = replace(s, codec="quality")
            coded = compute(self.anim, s)
            data = coded.data
            note = (f"; coded now with {s.codec} {s.rate()[s.codec.replace('-', '_')]:g}: decoded KG error "
                    f"{coded.kg_error:.4g}% (the shown result is factor {res.settings.factor:g}% in memory)"
                    if res.settings else "")
        else:
            note = f"; decoded KG error {res.kg_error:.4g}%"
        exchange.atomic_write_bytes(p, data)
        from ...codec.encode import bpvf

        rate = bpvf(len(data), self.anim.n_frames, self.anim.n_vertices)
        return f"wrote {path}: {len(data)} bytes, {rate:.4g} bpvf{note}"

    def save_annotated(self, out, overwrite: bool = False) -> str:
        """The MeshLab export of ``annotate``: per-field PLY files, .mlp projects, .mlx scripts."""
        from ... import exchange
        from ...annotate import annotate_sequence
        from ..plots import per_frame_kg_plot

        res = self._need_result()
        paths = self._input_paths()
        exchange.check_outputs(folders=[out], inputs=paths, overwrite=overwrite)
        annotate_sequence(self.anim, res.fields, out, scales=res.scales, overwrite=overwrite, inputs=paths)
        per_frame_kg_plot(res.per_frame_kg, res.analysis.frame_labels, Path(out) / "per_frame_kg.png",
                          title=f"{Path(self.source).name}: KG error {res.kg_error:.3f} %")
        return (f"wrote {len(res.fields)} fields x {self.anim.n_frames} frames to {out} "
                f"(open {Path(out) / 'error.mlp'} in MeshLab)")

    def screenshot(self, path, overwrite: bool = False) -> str:
        """Save the window as the PNG ``path`` (an existing file only with ``overwrite``, never an input)."""
        from ... import exchange

        if self.screenshot_hook is None:
            raise ParameterError("screenshot needs the window (gui), not just its state")
        exchange.check_outputs([path], inputs=self._input_paths() if self.source else (), overwrite=overwrite)
        self.screenshot_hook(Path(path))
        return f"saved screenshot {path}"

    def show_tab(self, name) -> str:
        """Show a tab of the panel: Load, Method, Results, Rate (the rate-error plot), Save, Keys."""
        match = [t for t in TABS if t.lower() == str(name).lower()]
        if not match:
            raise ParameterError(f"tab must be one of {', '.join(TABS)}, got {name!r}")
        self.tab = match[0]
        self.tab_version += 1
        return f"tab {self.tab}"

    def layout(self) -> str:
        """Measure the window's layout (every tab, the playback rows, the text over the view): one line
        saying what fits and what is clipped or needs scrolling, with the pixels."""
        if self.layout_hook is None:
            raise ParameterError("layout needs the window (gui), not just its state")
        return self.layout_hook()

    def defaults(self) -> str:
        """Every method and codec field back to its default: ``compress -o``'s (the codec's options,
        the automatic choice, the method's parameters)."""
        self.settings = Settings()
        return f"settings: compress -o's defaults ({self.settings.codec} {self.settings.quality:g}, " \
               "method parameters chosen by the pilot)"

    def command_line(self, output=None) -> str:
        """The ``meshlab-motion compress`` command that reproduces the shown result (or the panel):
        only the knobs the panel gave (the others are the CLI's defaults too, so the automatic choice
        runs in both or in neither)."""
        s = self.current.settings if self.current is not None and self.current.settings else self.settings
        src = self.source if self.source is not None else "INPUT"
        cmd = ["meshlab-motion", "compress", src]
        if self.frames_sel is not None:
            cmd += ["--frames", str(self.frames_sel)]
        if self.max_vertices is not None:
            cmd += ["--max-vertices", str(self.max_vertices)]
        for key, value in self.load_options.items():
            cmd += [f"--{key}", str(value)]
        for name in KNOBS:
            if getattr(s, name) is not None:
                cmd += [f"--{_panel_name(name)}", str(getattr(s, name))]
        cmd += ["--alpha", _exact(s.alpha)]
        if s.codec == "off":
            cmd += ["--factor", _exact(s.factor)]
        cmd += ["--seed", str(s.seed), "--temporal", s.temporal]
        if s.codec != "off":
            (key, value), = s.rate().items()
            cmd += ["-o", str(output or "out.mmc"), f"--{key.replace('_', '-')}", _exact(value)]
            if s.choose is not None:
                cmd += ["--choose", s.choose]
        return shlex.join(cmd)

    def command(self) -> str:
        return self.command_line()

    # ------------------------------------------------------------------- the automatic choice
    def candidates(self, result: Result | None = None) -> dict | None:
        """The rate-error points of the automatic choice behind a file (the shown result by default):
        None when its method parameters were not chosen (in memory, ``choose`` fixed, read from disk).

        Returns ``{"reason": the choice's line, "window": [a, b) pilot frames or None, "file": (bpvf,
        KG %) of the file written, "points": [...]}``, a point per candidate of ``file.choice``
        (``codec.choose_params``) in its order: ``name``, ``clusters``, ``max_segment_vertices``,
        ``bpvf`` (the pilot's estimate over the whole sequence: records, labels and table, the
        sections every candidate shares left out; None when not priced), ``kg`` and ``step`` of its
        pilot at the target, ``pilot_bytes``, ``chosen`` (the one the file used), ``note`` (why it was
        not tried or priced), ``file_bpvf`` (``bpvf`` scaled by the file's bpvf over the chosen one's
        estimate: where the file would have been with this candidate, if the pilot's ratios hold).
        """
        res = self._need_result() if result is None else result
        choice = (res.report.get("file") or {}).get("choice")
        if choice is None:
            return None
        points = []
        for c in choice["candidates"]:
            est = c.get("estimated_bpvf")
            points.append({
                "name": c["name"], "clusters": c["clusters"],
                "max_segment_vertices": c["max_segment_vertices"],
                "bpvf": None if est is None or c.get("estimated_bytes") is None else float(est),
                "kg": None if c.get("kg") is None else float(c["kg"]),
                "step": None if c.get("step") is None else float(c["step"]),
                "pilot_bytes": c.get("pilot_bytes"), "chosen": c["name"] == choice["chosen"],
                "note": c.get("note", ""),
            })
        # the pilot prices one fragment without what the file shares (shapes, sections): its estimates
        # rank the candidates but sit above the file's rate; scaled by the chosen one's ratio they
        # are put where the file would have been with each candidate (the plot's x)
        chosen = next((pt for pt in points if pt["chosen"] and pt["bpvf"]), None)
        for pt in points:
            pt["file_bpvf"] = (None if chosen is None or pt["bpvf"] is None or res.bpvf is None
                               else res.bpvf * pt["bpvf"] / chosen["bpvf"])
        return {"reason": choice["reason"], "window": choice.get("window"), "chosen": choice["chosen"],
                "file": (res.bpvf, res.kg_error), "points": points}

    def candidates_text(self) -> str:
        """The automatic choice's candidates of the shown file, one per line (``candidates`` in ``--do``)."""
        res = self._need_result()
        got = self.candidates(res)
        if got is None:
            why = ("an in-memory result (no file)" if res.settings is not None and not res.settings.file
                   else "its method parameters were fixed" if res.settings is not None
                   else "a reconstruction read from disk")
            return f"#{res.number}: no automatic choice ({why})"
        lines = [f"#{res.number} file: {got['file'][0]:.4g} bpvf, KG {got['file'][1]:.4g}%; method "
                 f"parameters: {got['reason']}"]
        if not got["points"]:
            lines.append("  no candidates measured")
        for pt in got["points"]:
            mark = "*" if pt["chosen"] else " "
            if pt["bpvf"] is None:
                lines.append(f"{mark} {pt['name']}: {pt['note']}")
            else:
                scaled = "" if pt["file_bpvf"] is None else f" (as a file: {pt['file_bpvf']:.4g})"
                lines.append(f"{mark} {pt['name']}: pilot {pt['pilot_bytes']} B, estimated "
                             f"{pt['bpvf']:.4g} bpvf{scaled}, KG {pt['kg']:.4g}%, step {pt['step']:.4g}")
        return "\n".join(lines)

    def results_text(self) -> str:
        """The comparison list, one result per line (newest last; ``*`` marks the shown one)."""
        if not self.results:
            return "no results yet"
        return "\n".join(("* " if r is self.current else "  ") + r.describe() for r in self.results)

    def play_count(self, n) -> int:
        """Check the frame count of ``play N``."""
        self._need_anim()
        try:
            n = int(n)
        except (TypeError, ValueError):
            raise ParameterError(f"play takes a number of frames, got {n!r}") from None
        if n < 1:
            raise ParameterError(f"play takes a positive number of frames, got {n}")
        return n

    def play_frames(self, n) -> str:
        """Advance ``n`` frames as playback would (the window draws each one)."""
        anim = self._need_anim()
        n = self.play_count(n)
        self.frame = (self.frame + n) % anim.n_frames
        self.version += 1
        return f"played {n} frames; " + self.frame_line()

    def settings_dict(self) -> dict:
        return {f.name: getattr(self.settings, f.name) for f in fields(Settings)}
