"""What a command may write: every output checked against every input, and against the others.

:func:`check_outputs` (``validation.check_outputs``, re-exported here) is the one check every command,
``filters/`` script, the window and every writer calls, with *all* the paths it is going to write (the
main output, ``--report``, side plots, a folder of frames) against *all* the files it reads, as
``paths.input_files`` lists them: frames, their ``.mtl`` libraries, the ``--topology`` mesh, a
reconstruction, an ``.mmc``. It runs before any work, and refuses an output that is an input even with
``overwrite`` (see its docstring).

Side outputs are named after their own main output (:func:`side_path`), so two commands writing beside
the same name never write the same side file; names the program chooses itself (a screenshot key) never
replace a file (:func:`free_name`).
"""

from __future__ import annotations

from pathlib import Path

from ..validation import check_outputs

__all__ = ["check_outputs", "free_name", "side_path"]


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
