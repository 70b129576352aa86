"""What a command may write: every output checked against every input, and against the others.

:func:`check_outputs` (``validation.check_outputs``, re-exported here) is the one check every command,
``filters/`` script, the window and every writer calls, with *all* the paths it is going to write (the
main output, ``--report``, side plots, a folder of frames) against *all* the files it reads, as
:func:`input_files` lists them: frames, their ``.mtl`` libraries, the ``--topology`` mesh, a
reconstruction, an ``.mmc``. It runs before any work, and refuses an output that is an input even with
``overwrite`` (see its docstring).

Side outputs are named after their own main output (:func:`side_path`), so two commands writing beside
the same name never write the same side file; names the program chooses itself (a screenshot key) never
replace a file (:func:`free_name`).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from ..validation import check_outputs
from .paths import FRAME_SUFFIXES, resolve_frame_paths

__all__ = ["check_outputs", "free_name", "input_files", "side_path"]

_PATH = (str, os.PathLike)
_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+([^\r\n]+?)[ \t]*\r?$", re.MULTILINE)


def side_path(output, what: str, *, folder: bool | None = None) -> Path:
    """The side file ``what`` of ``output``, named after it whole: ``horse.gif`` -> ``horse.gif.<what>``,
    a folder ``frames/`` -> ``frames/<what>`` (``folder``: whether ``output`` is one; default: it is when it
    exists as one or has no suffix). ``render -o horse.gif`` and ``compress --report horse.json`` thus
    never write the same plot."""
    out = Path(output)
    if folder or (folder is None and (not out.suffix or out.is_dir())):
        return out / what
    return out.with_name(f"{out.name}.{what}")


def free_name(path) -> Path:
    """``path``, or the first of ``<stem>-2<suffix>``, ``<stem>-3<suffix>``, ... that does not exist: for
    outputs named by the program, not the user (a screenshot key pressed twice), which never replace a
    file."""
    path = Path(path)
    k = 2
    out = path
    while out.exists() or out.is_symlink():
        out = path.with_name(f"{path.stem}-{k}{path.suffix}")
        k += 1
    return out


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
