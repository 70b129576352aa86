"""One frame file as a reader returns it, before the loader checks it against frame 1."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class FrameMesh:
    """A frame file's positions, polygons and attributes, as the file stores them.

    Every frame reader (``obj.read_obj_frame``, ``ply.read_ply_frame``, ``off.read_off_frame``) returns
    one; ``load._read_frames`` compares later frames with frame 1 and builds the sequence's
    :class:`~meshlab_motion.sequence.Surface` from frame 1.

    Attributes
    ----------
    vertices : (N, 3) float64 array
    face_sizes : (P,) int64 array
    face_corners : (C,) int64 array
        0-based vertex of every corner, polygon after polygon.
    uv, uv_index : (T, 2) float64 array and (C,) int64 array (``-1``: no texture coordinate), or None
    normals : (Q, 3) float64 array or None
        ``None`` also for a later frame whose normals the reader knows differ from the reference's but
        did not parse (they move with the mesh; only frame 1's are kept); ``n_normals`` is their count.
    normal_index : (C,) int64 array or None
    colors : (N, 3|4) float64 array in [0, 1] or None
    statements : tuple of (faces_before, keyword, rest)
        ``o``/``g``/``s``/``usemtl`` statements in file order.
    mtllib : tuple of str
        Material library names this frame's ``mtllib`` lines give.
    materials : dict of str -> bytes
        Contents of those libraries found beside the frame.
    missing_mtl : tuple of str
        Libraries named but not found.
    unknown : dict of str -> int
        Statements the reader does not know (ignored), by keyword.
    dropped : dict of str -> int
        Statements that describe geometry the reader cannot keep (OBJ ``l``, ``p``, curves, surfaces).
    notes : list of str
        One-line remarks about this frame (e.g. colours scaled from 0..255).
    lost : list of str
        What this frame carries that cannot be kept, one line each (e.g. texture ``w`` values): the loader
        names them in a ``DroppedDataWarning``.
    same : set of str
        Parts the reader found byte-identical to the reference frame it was given (``"faces"``,
        ``"uv"``, ``"normals"``, ``"statements"``, ``"colors"``); the loader then skips comparing them.
    extras : dict
        Format-specific layout a writer of the same format can use (JSON-ready).
    key : object
        Format-private data the reader of the next frame compares against (``ref=`` argument).
    """

    vertices: np.ndarray
    face_sizes: np.ndarray
    face_corners: np.ndarray
    uv: np.ndarray | None = None
    uv_index: np.ndarray | None = None
    normals: np.ndarray | None = None
    normal_index: np.ndarray | None = None
    n_normals: int = 0
    colors: np.ndarray | None = None
    statements: tuple = ()
    mtllib: tuple = ()
    materials: dict = field(default_factory=dict)
    missing_mtl: tuple = ()
    unknown: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    lost: list = field(default_factory=list)
    same: set = field(default_factory=set)
    extras: dict = field(default_factory=dict)
    key: object = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])
