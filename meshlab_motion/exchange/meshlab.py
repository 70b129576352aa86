"""Frames read through pymeshlab (imported only when such a file is read): the fallback for OFF variants
the numpy reader does not handle (``OFF BINARY``, ...). pymeshlab splits polygons into triangles on load;
``_read_with_pymeshlab`` says when it did, so the caller can name the loss."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import SequenceError
from ..extras import require
from .frame import where as _where


def _read_with_pymeshlab(path: Path, frame: int | None, ms=None):
    """Read an OFF/PLY (or any pymeshlab-readable) file; return ``(vertices, triangles, split)``.

    ``split`` is True when the header declares fewer faces than pymeshlab made triangles (it split
    polygons)."""
    where = _where(path, frame)
    pymeshlab = require("pymeshlab", f"{where}: reading this {path.suffix.lstrip('.').upper()} variant")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    if size == 0:
        raise SequenceError(f"{where}: empty file")
    ms = ms if ms is not None else pymeshlab.MeshSet()
    cwd = os.getcwd()
    try:
        ms.load_new_mesh(str(path.resolve()))
    except Exception as exc:  # pymeshlab raises its own PyMeshLabException
        msg = str(exc).strip().splitlines()
        raise SequenceError(
            f"{where}: cannot read the file: {msg[0] if msg else type(exc).__name__}"
        ) from None
    finally:
        if os.getcwd() != cwd:  # pymeshlab changes the working directory while loading
            os.chdir(cwd)
    m = ms.current_mesh()
    verts = np.array(m.vertex_matrix(), dtype=np.float64)
    faces = np.array(m.face_matrix(), dtype=np.int64).reshape(-1, 3)
    ms.clear()
    if verts.shape[0] == 0:
        raise SequenceError(f"{where}: no vertices in the file")
    if faces.shape[0] == 0:
        raise SequenceError(f"{where}: no faces in the file")
    declared = _declared_face_count(path)
    return verts, faces, declared is not None and faces.shape[0] > declared


def _declared_face_count(path: Path) -> int | None:
    """The face count an OFF or PLY header declares (``None`` when it cannot be told)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8192)
    except OSError:
        return None
    suffix = path.suffix.lower()
    if suffix == ".ply":
        m = re.search(rb"^element\s+face\s+(\d+)\s*$", head.split(b"end_header")[0], re.M)
        return int(m.group(1)) if m else None
    if suffix == ".off":
        text = b"\n".join(line.split(b"#")[0] for line in head.splitlines()[:20])
        toks = text.split()
        if not toks or not toks[0].endswith(b"OFF") or b"BINARY" in toks[:2]:
            return None
        try:
            return int(toks[2])
        except (IndexError, ValueError):
            return None
    return None


