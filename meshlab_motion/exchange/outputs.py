"""What a command may write: every output checked against every input, and against the others.

:func:`check_outputs` is the one check every command, ``filters/`` script, the window and every writer
calls, with *all* the paths it is going to write (the main output, ``--report``, side plots, a folder of
frames) and *all* the files it reads (:func:`input_files`: frames, their ``.mtl`` libraries, the
``--topology`` mesh, a reconstruction, an ``.mmc``). It runs before any work, compares resolved paths
(symlinks followed, ``..`` removed) and, for files that exist, device and inode (hard links), and refuses
with one line naming the user's path:

* an output that is an input, an input's folder, or a folder holding an input -- **even with
  ``overwrite``**: no flag lets a command replace what it reads;
* an output named twice (``--report`` equal to ``-o``, a plot equal to the report);
* an existing file, or a non-empty output folder, without ``overwrite``;
* a file output that is a folder, a folder output that is a file;
* an output whose folder cannot be written (read-only, or not ours), so that a command that would fail
  on its last file fails before writing its first.

Side outputs are named after their own main output (:func:`side_path`), so two commands writing beside
the same name never write the same side file.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from ..errors import ParameterError
from .paths import FRAME_SUFFIXES, resolve_frame_paths

__all__ = ["check_outputs", "input_files", "side_path"]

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
    """Refuse, before any work, outputs that would replace an input or an existing file (module docstring).

    Parameters
    ----------
    files : sequence of path or None
        Files the command writes (``None`` entries are skipped: an option not given).
    folders : sequence of path or None
        Folders the command writes files into (created if missing); refused when not empty unless
        ``overwrite``.
    inputs : sequence of path
        What the command reads, as :func:`input_files` lists it (folders are expanded the same way).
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
    protected = input_files(*[q for q in inputs if Path(q).is_dir()])
    protected += [Path(q).expanduser().resolve() for q in inputs if not Path(q).is_dir()]
    by_path = {p: p for p in protected}
    by_inode = {k: p for p in protected if (k := _inode(p)) is not None}
    input_folders = {p.parent for p in protected} | {Path(q).expanduser().resolve() for q in inputs
                                                    if Path(q).is_dir()}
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
