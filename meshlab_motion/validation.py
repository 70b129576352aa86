"""Every check of a call's values, in one place (scikit-learn's ``utils/validation.py`` is the model).

Each check takes the value and the ``name`` the caller knows it by, returns the value as the library
uses it (a float, an int, indices) and raises :class:`~meshlab_motion.errors.ParameterError` whose
text starts with that name and says what was expected and what arrived::

    check_positive(-1, "target_kg")  ->  ParameterError("target_kg must be a positive number, got -1")

The error's ``option`` is that name, so a front end can say it the way its user typed it
(``err.renamed("--target-kg")``). Values checked here: numbers (positive, in a range, integers),
flags, choices, at most one of several, worker counts and schedulers, fragment plans, frame
selections and frame counts; and a command's output paths against its inputs (:func:`check_outputs`).
A value is refused, never clipped or dropped: a check that cannot parse its value fails.

This module imports only the errors, numpy and the standard library, so every layer may use it.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import ParameterError, SequenceError
from .extras import require


def _fail(name: str, what: str, value) -> ParameterError:
    shown = f"{value:g}" if isinstance(value, float) else repr(value) if isinstance(value, str) else value
    return ParameterError(f"{name} {what}, got {shown}", option=name)


def is_number(value) -> bool:
    """A real number (int or float, numpy's included), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_integer(value) -> bool:
    """An integer (numpy's included), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def check_positive(value, name: str) -> float:
    """``value`` as a float, refused unless it is a finite number > 0."""
    if not (is_number(value) and np.isfinite(value) and value > 0):
        raise _fail(name, "must be a positive number", value)
    return float(value)


def check_max_frame_kg(value, rate_kind: str):
    """``max_frame_kg``: ``"auto"``, ``"short"``, None, or a positive number, the last only with a KG
    target (``rate_kind == "target_kg"``: the per-frame bound is a KG target's)."""
    if value is None or (isinstance(value, str) and value in ("auto", "short")):
        return value
    if isinstance(value, str):
        raise _fail("max_frame_kg", "must be a positive number, 'auto', 'short' or None", value)
    value = check_positive(value, "max_frame_kg")
    if rate_kind != "target_kg":
        raise ParameterError(
            f"max_frame_kg bounds each frame's KG under a KG target only (target_kg, --target-kg), "
            f"not {rate_kind}",
            option="max_frame_kg",
        )
    return value


def check_in_range(value, name: str, lo: float, hi: float) -> float:
    """``value`` as a float, refused unless it is a finite number in ``[lo, hi]``."""
    if not (is_number(value) and np.isfinite(value) and lo <= value <= hi):
        raise _fail(name, f"must be in [{lo:g}, {hi:g}]", value)
    return float(value)


def check_integer(value, name: str, *, min_val: int | None = None, max_val: int | None = None) -> int:
    """``value`` as an int, refused unless it is an integer within the bounds given (inclusive)."""
    if not is_integer(value):
        raise _fail(name, "must be an integer", value)
    if min_val is not None and max_val is not None and not min_val <= value <= max_val:
        raise _fail(name, f"must be an integer in [{min_val}, {max_val}]", value)
    if min_val is not None and value < min_val:
        raise _fail(name, f"must be >= {min_val}", int(value))
    if max_val is not None and value > max_val:
        raise _fail(name, f"must be <= {max_val}", int(value))
    return int(value)


def check_bool(value, name: str) -> bool:
    """``value`` refused unless it is True or False (numpy's included)."""
    if not isinstance(value, (bool, np.bool_)):
        raise _fail(name, "must be True or False", value)
    return bool(value)


def check_choice(value, name: str, choices: Sequence):
    """``value`` refused unless it is one of ``choices``."""
    if isinstance(value, (list, dict, set, np.ndarray)) or value not in tuple(choices):
        raise _fail(name, f"must be one of {tuple(choices)}", value)
    return value


def check_at_most_one(values: dict) -> tuple[str, object] | None:
    """The one ``(name, value)`` of ``values`` that is not None (None if none is); several refused."""
    given = [k for k, v in values.items() if v is not None]
    if len(given) > 1:
        raise ParameterError(f"give at most one of {', '.join(values)} (got {given})")
    return (given[0], values[given[0]]) if given else None


def check_workers(workers, scheduler=None) -> int | None:
    """``workers`` (local processes, None or an int >= 1) and ``scheduler`` (a Dask scheduler's address
    or a ``distributed`` client/cluster): not both; returns ``workers``.

    A scheduler object other than an address needs Dask (``MissingDependencyError`` naming the extra).
    """
    if workers is not None:
        if not is_integer(workers) or workers < 1:
            raise _fail("workers", "must be an integer >= 1", workers)
        workers = int(workers)
    if scheduler is not None and workers not in (None, 1):
        raise ParameterError("give workers (local processes) or scheduler (a Dask cluster), not both")
    if scheduler is not None and not isinstance(scheduler, str):
        distributed = require("distributed", "a Dask scheduler (--scheduler)")
        if not isinstance(scheduler, (distributed.Client, distributed.SpecCluster)):
            got = type(scheduler).__name__
            what = f"scheduler must be an address, a distributed.Client or a cluster, got {got}"
            raise ParameterError(what, option="scheduler")
    return workers


def check_fragment_plan(fragment_frames, boundaries, choices: Sequence) -> int:
    """The longest fragment (an int >= 1) and where boundaries go (one of ``choices``)."""
    check_choice(boundaries, "boundaries", choices)
    return check_integer(fragment_frames, "fragment_frames", min_val=1)


def frame_indices(frames, n_frames: int) -> np.ndarray:
    """The frames a selection picks out of ``n_frames``: ``(k,) int64`` indices, in order.

    ``frames`` is None (all), an int ``n`` (the first ``n``), a slice, a ``(start, stop)`` pair, or a
    string ``"start:stop:step"`` (Python slice syntax, 0-based, e.g. ``"0:48:2"``; a plain ``"10"``
    means the first 10). A selection of no frame is refused.
    """
    everything = range(int(n_frames))
    if frames is None:
        return np.arange(int(n_frames), dtype=np.int64)
    if isinstance(frames, tuple) and len(frames) == 2:
        frames = slice(*frames)
    if isinstance(frames, (bool, np.bool_)):
        raise ParameterError(f"frames must be an int, a slice or 'start:stop:step', got {frames!r}")
    if is_integer(frames):
        if frames < 1:
            raise ParameterError(f"frames must be at least 1, got {int(frames)}")
        sel = slice(0, int(frames))
    elif isinstance(frames, slice):
        sel = frames
    elif isinstance(frames, str):
        text = frames.strip()
        try:
            if ":" not in text:
                return frame_indices(int(text), n_frames)
            parts = text.split(":")
            if len(parts) > 3:
                raise ValueError
            sel = slice(*[int(p) if p.strip() else None for p in parts])
        except ValueError:
            raise ParameterError(f"frame selection {frames!r} is not N or start:stop:step") from None
    else:
        raise ParameterError(f"frames must be an int, a slice or 'start:stop:step', got {frames!r}")
    if sel.step is not None and sel.step <= 0:
        raise ParameterError(f"frame selection step must be positive, got {sel.step}")
    chosen = everything[sel]
    if not chosen:
        raise ParameterError(f"frame selection {frames!r} selects none of the {len(everything)} frames")
    return np.asarray(chosen, dtype=np.int64)


def require_frames(anim, n: int, why: str) -> None:
    """Raise ``SequenceError`` unless ``anim`` (an Animation or an ``(F, ...)`` array) has at least ``n``
    frames; ``why`` completes the message: ``require_frames(anim, 3, "for torsion")`` ->
    ``"the sequence needs at least 3 frames for torsion, got 2"``."""
    is_anim = hasattr(anim, "n_frames") and hasattr(anim, "names")
    got = int(anim.n_frames) if is_anim else int(np.asarray(anim).shape[0])
    if got < n:
        first = f" ({anim.names[0]} ...)" if is_anim and anim.names else ""
        raise SequenceError(
            f"the sequence{first} needs at least {n} frames {why}, got {got}".replace("  ", " ")
        )


# ------------------------------------------------------------------------------------------ outputs
def _inode(p: Path):
    try:
        st = p.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _writable_folder(p: Path) -> Path | None:
    """The nearest existing folder at or above ``p`` when it cannot be written, else None."""
    q = p
    while not q.exists():
        if q.parent == q:
            return None
        q = q.parent
    if q.is_dir() and not os.access(q, os.W_OK | os.X_OK):
        return q
    return None


def check_outputs(files=(), folders=(), *, inputs=(), overwrite: bool = False) -> list[Path]:
    """Refuse, before any work, outputs that would replace an input or an existing file.

    An output that is an input, an input's folder or a folder holding an input is refused **even with
    ``overwrite``**; so is an output named twice (``--report`` equal to ``-o``), a file output that is
    a folder (a folder output that is a file), an existing file or non-empty folder without
    ``overwrite``, and an output whose folder cannot be written (read-only, not ours) -- so a command
    that would fail on its last file fails before writing its first. Paths are compared resolved
    (symlinks followed, ``..`` removed) and, for files that exist, by device and inode (hard links).

    Parameters
    ----------
    files : sequence of path or None
        Files the command writes (``None`` entries are skipped: an option not given).
    folders : sequence of path or None
        Folders the command writes files into (created if missing); refused when not empty unless
        ``overwrite``.
    inputs : sequence of path
        What the command reads, as ``exchange.input_files`` lists it (a folder given here protects itself
        and every file in it).
    overwrite : bool
        Replace existing outputs (never an input).

    Returns
    -------
    list of Path, the resolved outputs: ``files`` then ``folders`` (``None`` entries left out).

    Raises
    ------
    ParameterError
        One line naming the output as given (and the input it would replace).
    """
    folders_in = [Path(q).expanduser().resolve() for q in inputs if Path(q).is_dir()]
    protected = [c.resolve() for d in folders_in for c in d.iterdir() if c.is_file()]  # a folder: all in it
    protected += [Path(q).expanduser().resolve() for q in inputs if not Path(q).is_dir()]
    by_path = {p: p for p in protected}
    by_inode = {k: p for p in protected if (k := _inode(p)) is not None}
    input_folders = {p.parent for p in protected} | set(folders_in)
    named: dict[Path, str] = {}
    done: list[Path] = []

    def common(given, out: Path) -> None:
        if out in named:
            also = "" if named[out] == str(given) else f" (also as {named[out]})"
            raise ParameterError(f"{given}: named twice as an output{also}; give each output its own name")
        named[out] = str(given)
        ro = _writable_folder(out.parent if not out.is_dir() else out)
        if ro is not None:
            raise ParameterError(f"{given}: cannot write into {ro} (permission denied or read-only)")

    for given in files:
        if given is None:
            continue
        out = Path(given).expanduser().resolve()
        hit = by_path.get(out) or by_inode.get(_inode(out))
        if hit is not None:
            also = "" if hit == out and Path(given).expanduser().absolute() == out else f" ({hit})"
            raise ParameterError(f"{given}: output is an input file{also}; choose another file name")
        if out.is_dir():
            raise ParameterError(f"{given}: is a folder, expected a file name")
        common(given, out)
        if out.exists() and not overwrite:
            raise ParameterError(f"{given}: file exists; pass --overwrite to replace it")
        done.append(out)
    for given in folders:
        if given is None:
            continue
        out = Path(given).expanduser().resolve()
        if out.exists() and not out.is_dir():
            raise ParameterError(f"{given}: output exists and is not a folder")
        if out in input_folders or out in by_path:
            raise ParameterError(f"{given}: output folder is the input folder; choose another one")
        inside = next((p for p in protected if out in p.parents), None)
        if inside is not None:
            raise ParameterError(f"{given}: output folder holds the input {inside}; choose another one")
        common(given, out)
        if out.is_dir() and any(out.iterdir()) and not overwrite:
            raise ParameterError(f"{given}: output folder is not empty (use --overwrite to replace files)")
        done.append(out)
    return done
