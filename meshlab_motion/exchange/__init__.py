"""Reading and writing mesh animations: one module per format, reader beside writer.

``formats``  the registry: every format module's ``FORMAT`` (suffixes, reader, writer, extra)
``paths``    which frame files a source names, every input file, natural order, frame selection
``outputs``  ``check_outputs``: every output checked against every input and the others, before any work
``obj``      Wavefront OBJ frames: numpy reader (polygons, vt/vn, colours, groups, materials), writer
``ply``      PLY frames: reader (plyfile: polygons, colours, texture coordinates, normals), writer
``off``      OFF frames: numpy reader (polygons)
``meshlab``  frames read through pymeshlab (OFF variants the numpy reader does not handle)
``frame``    ``FrameMesh``: one frame file as a reader returns it
``load``     ``load_sequence``: frames -> checked, cleaned ``Animation`` (flipped diagonals, renumbering);
           ``open_sequence``: the same checks, frames kept on disk (``FrameSource``, long sequences)
``store``    ``FrameStore``: frames in a temporary file, read back fragment by fragment
``write``    ``write_sequence``: an ``Animation`` -> the format its output path names; ``SequenceStream``:
           the same for frames that come block by block (OBJ frames, point caches)
``atomic``   the one atomic-write helper every writer uses
"""

from __future__ import annotations

from .atomic import AtomicFiles, atomic_write_bytes, atomic_write_text, write_json
from .formats import FORMATS, FRAME_SUFFIXES, ONE_FILE_SUFFIXES, format_rows
from .load import cap_vertices, load_sequence, open_sequence, read_frame, read_frame_mesh, require_frames
from .obj import write_obj, write_obj_sequence
from .outputs import check_outputs
from .paths import (
    input_files,
    natural_key,
    natural_sorted,
    resolve_frame_paths,
    select_frames,
)
from .ply import write_ply
from .write import STREAMED_FORMATS, SequenceStream, output_format, sequence_outputs, write_sequence

__all__ = [
    "FORMATS",
    "FRAME_SUFFIXES",
    "ONE_FILE_SUFFIXES",
    "format_rows",
    "STREAMED_FORMATS",
    "SequenceStream",
    "AtomicFiles",
    "atomic_write_bytes",
    "atomic_write_text",
    "cap_vertices",
    "check_outputs",
    "input_files",
    "load_sequence",
    "open_sequence",
    "natural_key",
    "output_format",
    "natural_sorted",
    "read_frame",
    "read_frame_mesh",
    "require_frames",
    "resolve_frame_paths",
    "select_frames",
    "sequence_outputs",
    "write_json",
    "write_obj",
    "write_obj_sequence",
    "write_ply",
    "write_sequence",
]
