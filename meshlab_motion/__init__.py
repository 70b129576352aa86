"""meshlab-motion: motion-aware compression of mesh animation sequences.

Importing the package is cheap: it pulls in numpy only. pymeshlab is imported when frames are read,
open3d only by the viewer and the renderer.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .clean import clean_sequence
from .errors import (  # noqa: E402
    BitstreamError,
    MeshlabMotionError,
    ParameterError,
    SequenceError,
    UnsupportedVersionError,
)
from .exchange import load_sequence, require_frames, write_obj_sequence, write_ply  # noqa: E402
from .sequence import Animation, Cleaning, Labels, restore_input_field, restore_input_order  # noqa: E402

__all__ = [
    "Animation",
    "BitstreamError",
    "Cleaning",
    "Labels",
    "MeshlabMotionError",
    "ParameterError",
    "SequenceError",
    "UnsupportedVersionError",
    "clean_sequence",
    "load_sequence",
    "require_frames",
    "write_obj_sequence",
    "write_ply",
    "restore_input_field",
    "restore_input_order",
]
