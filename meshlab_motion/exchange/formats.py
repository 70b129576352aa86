"""The format registry: every format module's ``FORMAT`` declaration, and what is derived from them.

Each format module (``obj``, ``ply``, ``off``, ``usd``, ``alembic``, ``gltf``, ``pointcache``) declares
its suffixes, its reader, its writer and the optional module it needs as a ``frame.Format``; this is
the one list of them. Everything that knows formats reads it: ``paths`` (which files of a folder are
frames: :data:`FRAME_SUFFIXES`), ``load`` (which reader: :func:`frame_format`, :func:`one_file_format`),
``write`` (which writer, which are streamed), ``meshlab-motion formats`` (:func:`format_rows`: what is
installed and which extra enables the rest). A new format is a module with a ``FORMAT`` and a line here.
Importing the modules imports none of their optional packages (``extras.require`` runs inside their
readers and writers).
"""

from __future__ import annotations

from ..extras import extra_of, installed
from . import alembic, gltf, obj, off, ply, pointcache, usd
from .frame import Format

__all__ = [
    "FORMATS",
    "FRAME_SUFFIXES",
    "ONE_FILE_SUFFIXES",
    "by_name",
    "format_rows",
    "frame_format",
    "one_file_format",
]

#: every format, frame formats first (the order ``formats`` lists them in)
FORMATS: tuple[Format, ...] = (
    obj.FORMAT, off.FORMAT, ply.FORMAT, usd.FORMAT, alembic.FORMAT, gltf.FORMAT, pointcache.FORMAT,
)

_BY_SUFFIX = {s: f for f in FORMATS for s in f.suffixes}
if len(_BY_SUFFIX) != sum(len(f.suffixes) for f in FORMATS):  # pragma: no cover - a declaration error
    raise RuntimeError("two formats declare the same suffix")

#: suffixes of frame files (one file per frame, in a folder)
FRAME_SUFFIXES: tuple[str, ...] = tuple(s for f in FORMATS if f.frames for s in f.suffixes)
#: suffixes of files that hold a whole animation
ONE_FILE_SUFFIXES: tuple[str, ...] = tuple(s for f in FORMATS if not f.frames for s in f.suffixes)


def frame_format(suffix: str) -> Format | None:
    """The frame format of a file suffix (``".obj"``, case-insensitive), or None."""
    f = _BY_SUFFIX.get(suffix.lower())
    return f if f is not None and f.frames else None


def one_file_format(suffix: str) -> Format | None:
    """The one-file animation format of a file suffix (``".usdc"``, case-insensitive), or None."""
    f = _BY_SUFFIX.get(suffix.lower())
    return f if f is not None and not f.frames else None


def by_name(name: str) -> Format:
    """The format called ``name`` (``"usd"``)."""
    for f in FORMATS:
        if f.name == name:
            return f
    raise KeyError(f"no format {name!r} (formats: {', '.join(f.name for f in FORMATS)})")


def format_rows() -> list[dict]:
    """One row per format for ``meshlab-motion formats``: ``name``, ``title``, ``suffixes``, ``kind``
    (``"frames"`` / ``"one file"``), ``read``, ``write``, ``streamed`` (bools), ``installed`` (whether
    what it needs imports), ``extra`` (the extra that installs it, None for the core), ``package``
    and ``note``."""
    rows = []
    for f in FORMATS:
        extra = None if f.needs is None else extra_of(f.needs)
        rows.append({
            "name": f.name,
            "title": f.title,
            "suffixes": list(f.suffixes),
            "kind": "frames" if f.frames else "one file",
            "read": f.read is not None,
            "write": f.write is not None,
            "streamed": f.stream is not None,
            "installed": f.needs is None or installed(f.needs),
            "extra": None if extra is None else extra.name,
            "package": None if extra is None else extra.packages[0],
            "note": f.note,
        })
    return rows
