"""What a reader returns, and what a format module declares.

``FrameMesh``    one frame file as a frame reader returns it, before the loader checks it against frame 1
``RawSequence``  a sequence as read, before capping and cleaning (what ``load.read_raw`` and every
                 one-file reader return)
``Format``       a format module's declaration (its ``FORMAT``): suffixes, reader, writer, the extra
                 that enables it; ``formats.py`` collects them
``where``        how messages name a frame file
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..sequence import Surface


def where(path, frame: int | None) -> str:
    """``"0007.obj (frame 7)"``: how error messages name a frame file."""
    return f"{Path(path).name} (frame {frame})" if frame is not None else Path(path).name


@dataclass(frozen=True)
class Format:
    """What a format module declares as its ``FORMAT`` (``formats.FORMATS`` lists them).

    Attributes
    ----------
    name : str
        The module's name (``"obj"``, ``"usd"``, ...), as ``write.output_format`` returns it.
    title : str
        For people (``meshlab-motion formats``).
    suffixes : tuple of str
        Lower-case, with the dot.
    frames : bool
        True: one file per frame, in a folder (``read`` is a frame reader); False: one file holds the
        animation (``read`` is a sequence reader).
    read : callable or None
        A frame reader ``read(path, frame, ref, normals) -> FrameMesh`` (``frame``: 1-based number for
        messages; ``ref``: an earlier frame of the same format whose identical parts may be skipped;
        ``normals``: parse an OBJ's ``vn`` values even when they differ from ``ref``'s), or a sequence
        reader ``read(path, *, frames, **options) -> RawSequence``.
    write : callable or None
        ``write(output, frames, surface, names, *, moved, overwrite, inputs, precision) -> [Path]``
        (a folder of frames when ``frames``, else one file); None: not written.
    stream : class or None
        ``FrameStream(output, surface, n_vertices[, n_frames], *, overwrite, inputs, precision)``,
        written block by block as the frames come (``write.SequenceStream``); None: written whole.
    open : callable or None
        A one-file format read by frame range: ``open(path, *, frames, normal_frames_budget, **options)
        -> (reader, surface, names, numbers, notices)``, what ``read`` gives but the positions, which
        ``reader(a, b)`` (picklable, with ``n_frames`` and ``n_points``) reads for frames ``a..b-1``
        in any process that sees the file; or ``None`` when this file must be read whole.
        ``load.open_sequence`` uses it; None: the format is always read whole.
    needs : str or None
        The optional module it needs (``"pxr"``); ``extras.extra_of`` names the extra. None: the core.
    note : str
        What else to know, in a few words (``"binary variants: [meshlab]"``).
    """

    name: str
    title: str
    suffixes: tuple
    frames: bool
    read: Callable | None
    write: Callable | None = None
    stream: type | None = None
    open: Callable | None = None
    needs: str | None = None
    note: str = ""


@dataclass(frozen=True, eq=False)
class RawSequence:
    """A sequence as read, before capping and cleaning: what every reader returns.

    Attributes
    ----------
    frames : (F, N0, 3) float64 array
        Positions of the input vertices in every frame.
    surface : Surface
        The input's polygons and static attributes (input vertex indices).
    names : tuple of F str
        Frame names (file basenames for frame folders; ``"<stem>.<frame>"``-style names for one-file
        formats, as their reader documents).
    numbers : tuple of F int
        1-based frame numbers used in messages (position in the ordered listing / time samples).
    notices : tuple of str
        One-line remarks the reader made (what it repaired or ignored).
    source : str, optional
        The one-file input's name (``walk.pc2``): messages about a frame name it, not the frame's
        ``names`` entry, which is only what the frame is called when written out.
    """

    frames: np.ndarray
    surface: Surface
    names: tuple
    numbers: tuple
    notices: tuple = ()
    source: str | None = None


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
