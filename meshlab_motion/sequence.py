"""The Animation value: F frames of N vertices sharing one triangle list.

Everything downstream works on plain arrays: ``frames`` is ``(F, N, 3) float64`` with the time axis
first, ``faces`` is ``(M, 3) int64`` (0-based, into the cleaned vertices). ``cleaning`` records how the
cleaned vertices relate to the vertices of the input files, so every result can be written back in the
input's vertex order and connectivity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import SequenceError


@dataclass(frozen=True)
class Cleaning:
    """How cleaned vertices map to the vertices of the input files.

    Attributes
    ----------
    n_original : int
        Vertex count of the input files (after any ``max_vertices`` cap).
    to_clean : (n_original,) int64 array
        Cleaned index of every input vertex; ``-1`` for a removed (unreferenced) vertex.
        Merged duplicates share one cleaned index.
    original_faces : (M0, 3) int64 array
        Faces as they are in the input files (0-based, input vertex indices).
    removed_positions : (F, U, 3) float64 array
        Positions of the ``U`` removed unreferenced vertices, in input order, so the input's vertex
        order can be rebuilt exactly (``U`` is usually 0).
    counts : dict
        What was cleaned: ``{"merged_vertices": ..., "unreferenced_vertices": ...,
        "degenerate_faces": ..., "duplicate_faces": ...}``.
    """

    n_original: int
    to_clean: np.ndarray
    original_faces: np.ndarray
    removed_positions: np.ndarray
    counts: dict = field(default_factory=dict)

    @property
    def is_identity(self) -> bool:
        return (
            int(self.to_clean.shape[0]) == self.n_original
            and bool(np.array_equal(self.to_clean, np.arange(self.n_original)))
            and self.removed_positions.shape[1] == 0
        )


def identity_cleaning(n_frames: int, n_vertices: int, faces: np.ndarray) -> Cleaning:
    """The cleaning record of a sequence that needed no cleaning."""
    return Cleaning(
        n_original=int(n_vertices),
        to_clean=np.arange(n_vertices, dtype=np.int64),
        original_faces=np.asarray(faces, dtype=np.int64).copy(),
        removed_positions=np.zeros((n_frames, 0, 3)),
        counts={
            "merged_vertices": 0,
            "unreferenced_vertices": 0,
            "degenerate_faces": 0,
            "duplicate_faces": 0,
        },
    )


@dataclass(frozen=True)
class Animation:
    """A mesh animation: ``frames (F, N, 3) float64``, ``faces (M, 3) int64``, one name per frame.

    ``names`` are the input file names (basenames, e.g. ``"0001.obj"``), used when writing results;
    ``cleaning`` maps back to the input's vertex order (identity when nothing was cleaned).
    """

    frames: np.ndarray
    faces: np.ndarray
    names: tuple[str, ...]
    cleaning: Cleaning | None = None

    def __post_init__(self):
        frames = np.asarray(self.frames, dtype=np.float64)
        faces = np.asarray(self.faces, dtype=np.int64)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "names", tuple(self.names))
        validate_arrays(frames, faces, self.names)
        if self.cleaning is None:
            object.__setattr__(
                self, "cleaning", identity_cleaning(frames.shape[0], frames.shape[1], faces)
            )

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.frames.shape[1])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box ``(lo (3,), hi (3,))`` over every frame."""
        flat = self.frames.reshape(-1, 3)
        return flat.min(axis=0), flat.max(axis=0)

    def bbox_diagonal(self) -> float:
        lo, hi = self.bbox()
        return float(np.linalg.norm(hi - lo))


def validate_arrays(frames: np.ndarray, faces: np.ndarray, names=None) -> None:
    """Check shapes, finiteness and face indices of in-memory arrays; raise ``SequenceError``."""
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise SequenceError(f"frames must have shape (F, N, 3), got {frames.shape}")
    if frames.shape[0] < 1 or frames.shape[1] < 1:
        raise SequenceError(f"frames must hold at least one frame and one vertex, got {frames.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise SequenceError(f"faces must have shape (M, 3), got {faces.shape}")
    if names is not None and len(names) != frames.shape[0]:
        raise SequenceError(f"{len(names)} frame names for {frames.shape[0]} frames")
    bad = ~np.isfinite(frames).all(axis=(1, 2))
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        v = int(np.flatnonzero(~np.isfinite(frames[f]).all(axis=1))[0])
        where = f"{names[f]} (frame {f + 1})" if names is not None else f"frame {f + 1}"
        raise SequenceError(f"{where}: non-finite coordinate at vertex {v + 1}")
    if faces.size and (faces.min() < 0 or faces.max() >= frames.shape[1]):
        raise SequenceError(
            f"faces index vertices 0..{int(faces.max())} but there are only {frames.shape[1]} vertices"
        )


def restore_input_order(frames: np.ndarray, cleaning: Cleaning) -> np.ndarray:
    """Cleaned positions ``(F, N, 3)`` back in the input's vertex order: ``(F, n_original, 3)``."""
    frames = np.asarray(frames, dtype=np.float64)
    keep = cleaning.to_clean >= 0
    out = np.empty((frames.shape[0], cleaning.n_original, 3), dtype=np.float64)
    out[:, keep] = frames[:, cleaning.to_clean[keep]]
    if (~keep).any():
        out[:, ~keep] = cleaning.removed_positions
    return out


def restore_input_field(values: np.ndarray, cleaning: Cleaning, fill: float = 0.0) -> np.ndarray:
    """A per-vertex field ``(..., N)`` on cleaned vertices back on input vertices ``(..., n_original)``."""
    values = np.asarray(values)
    keep = cleaning.to_clean >= 0
    out = np.full(values.shape[:-1] + (cleaning.n_original,), fill, dtype=values.dtype)
    out[..., keep] = values[..., cleaning.to_clean[keep]]
    return out
