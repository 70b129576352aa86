"""Frame files: which files a source names (frames, and every input file: :func:`input_files`), their
natural order, frame selection (outputs: ``outputs.py``). Which suffixes are frames: ``formats.py``."""

from __future__ import annotations

import glob as _glob
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from ..errors import ParameterError, SequenceError
from ..validation import frame_indices
from .formats import FRAME_SUFFIXES
from .frame import where  # noqa: F401 (paths.where, as before)

_GLOB_CHARS = re.compile(r"[*?\[]")
_DIGITS = re.compile(r"(\d+)")
_PATH = (str, os.PathLike)
_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+([^\r\n]+?)[ \t]*\r?$", re.MULTILINE)


def natural_key(name: str) -> tuple:
    """Sort key that orders digit runs by value: ``1.obj < 2.obj < 10.obj``.

    Case-insensitive; the name itself breaks ties so the order is total.
    """
    parts = _DIGITS.split(str(name).lower())
    key = tuple((0, int(p), "") if i % 2 else (1, 0, p) for i, p in enumerate(parts) if p != "")
    return key, str(name)


def natural_sorted(items: Iterable) -> list:
    """``items`` (strings or paths) in natural order of their file names, then of their full paths."""
    return sorted(items, key=lambda p: (natural_key(os.path.basename(str(p))), natural_key(str(p))))


def resolve_frame_paths(source, *, sort: bool = True) -> list[Path]:
    """The frame files named by ``source``, as absolute paths in natural order.

    Parameters
    ----------
    source : str or os.PathLike or sequence of them
        A folder (its ``.obj``/``.off``/``.ply`` files, hidden files skipped), a glob pattern
        (``"run/*.obj"``), one file, or a list of files (or of folders/globs, concatenated).
    sort : bool
        Natural-sort the files by name (default). With ``False`` a list keeps the given order.

    Raises
    ------
    SequenceError
        Missing folder or file, empty folder, glob matching nothing, unsupported file type, or two
        frames with the same file name (the names are used when writing results).
    """
    if isinstance(source, (str, os.PathLike)):
        items = [source]
        single = True
    elif isinstance(source, Sequence) and not isinstance(source, bytes):
        items = list(source)
        single = False
        if not items:
            raise SequenceError("no input frames given (empty list)")
    else:
        raise ParameterError(
            f"source must be a folder, a glob or a list of files, got {type(source).__name__}"
        )

    paths: list[Path] = []
    for item in items:
        text = os.fspath(item)
        p = Path(text)
        if p.is_dir():
            found = [
                c
                for c in p.iterdir()
                if c.is_file() and not c.name.startswith(".") and c.suffix.lower() in FRAME_SUFFIXES
            ]
            if not found:
                raise SequenceError(f"{text}: folder holds no frame files ({', '.join(FRAME_SUFFIXES)})")
            paths.extend(natural_sorted(found))
        elif p.is_file():
            if p.suffix.lower() not in FRAME_SUFFIXES:
                raise SequenceError(
                    f"{text}: unsupported frame file type (expected {', '.join(FRAME_SUFFIXES)})"
                )
            paths.append(p)
        elif _GLOB_CHARS.search(text):
            found = [Path(c) for c in _glob.glob(text) if Path(c).is_file()]
            found = [c for c in found if c.suffix.lower() in FRAME_SUFFIXES]
            if not found:
                raise SequenceError(f"{text}: pattern matches no frame files")
            paths.extend(natural_sorted(found))
        else:
            raise SequenceError(f"{text}: no such folder or file")
    paths = [p.resolve() for p in paths]
    if sort and not single:
        paths = natural_sorted(paths)
    names = [p.name for p in paths]
    if len(set(names)) != len(names):
        seen: set[str] = set()
        dup = next(n for n in names if n in seen or seen.add(n))
        raise SequenceError(f"two frames are named {dup!r}; frame file names must be unique")
    return paths


def select_frames(items: Sequence, frames=None) -> list:
    """Apply a frame selection to the ordered frame list (``validation.frame_indices``).

    ``frames`` is ``None`` (all), an int ``n`` (the first ``n``), a slice, or a string
    ``"start:stop:step"`` (Python slice syntax, 0-based, e.g. ``"0:48:2"``; a plain ``"10"`` means
    the first 10).
    """
    items = list(items)
    return [items[i] for i in frame_indices(frames, len(items))]


def _mtl_libraries(obj: Path) -> list[Path]:
    """The ``.mtl`` files an OBJ frame's ``mtllib`` lines name (resolved beside it; the whole rest of the
    line when that is a file, else each word)."""
    try:
        data = obj.read_bytes()
    except OSError:
        return []
    out = []
    for m in _MTLLIB.finditer(data):
        rest = m.group(1).decode("utf-8", "replace")
        names = [rest] if (obj.parent / rest).is_file() else rest.split()
        out += [(obj.parent / n).resolve() for n in names]
    return out


def input_files(*sources, topology=None) -> list[Path]:
    """Every file the inputs name, resolved: the frame files of a folder, glob or list (and the ``.mtl``
    files beside them and those the first OBJ frame of each folder names), one animation file, a
    ``--topology`` mesh, an ``.mmc`` file. ``None`` sources are skipped; so are in-memory ones (not a path
    or a list of paths)."""
    out: list[Path] = []
    for source in (*sources, topology):
        if source is None:
            continue
        if isinstance(source, _PATH):
            p = Path(source).expanduser()
            if p.is_file() and p.suffix.lower() not in FRAME_SUFFIXES:  # an animation, .mmc or rest mesh
                out.append(p.resolve())
                continue
        elif not isinstance(source, (list, tuple)) or not all(isinstance(s, _PATH) for s in source):
            continue  # in memory
        frames = resolve_frame_paths(source)
        out += frames
        first_obj: dict[Path, Path] = {}
        for f in frames:
            if f.suffix.lower() == ".obj":
                first_obj.setdefault(f.parent, f)
        for folder in {f.parent for f in frames}:
            out += sorted(c.resolve() for c in folder.iterdir() if c.suffix.lower() == ".mtl" and c.is_file())
        for obj in first_obj.values():
            out += _mtl_libraries(obj)
    seen: set[Path] = set()
    return [p for p in out if not (p in seen or seen.add(p))]
