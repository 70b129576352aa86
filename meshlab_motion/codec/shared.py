"""What encoder and decoder must compute identically (Draco's ``*_shared.h``), and the cache of a call.

Every fragment of a version-2 file is decoded with the same side information: the faces, the spatial
segmentations, the GFT basis of every segment (rebuilt from faces + labels, never sent) and the shared
shapes (dequantized from the SHAPES section). The encoder builds that state with the functions here
and so does the decoder, so both hold the same bits: :class:`SharedState` (bases built on first use),
:func:`segmentation_bases`, :func:`dequantized_shapes`, and :func:`input_multiplicity` (how many input
vertices each cleaned vertex stands for: the KG over the input's vertices counts merged duplicates
that often). What only the encoder keeps (its coders, their transforms) is in ``fragment_coder.py``.

:class:`CodecCache` is the one cache a call carries: GFT bases by content (``gft.BasisCache``), the
parsed shared part of the last files decoded, the last full temporal bases. Every encode and decode
call makes its own unless given one; pass the same object to several calls to share their work (a
player decoding several frame ranges of one file, an encode and the decode that checks its file).
Nothing in it changes a result -- every entry is a deterministic function of its key -- and no cache
lives at module level, so a result never depends on what the process did before.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from .. import gft
from .quantize import dequantize
from .transform import (
    change_of_basis,
    full_temporal_basis,
    geometry_positions,
    temporal_basis,
    to_geometric,
)

#: Parsed shared parts of files a :class:`CodecCache` keeps (a player alternating between two files).
FILES_KEPT = 2
#: Full temporal bases a :class:`CodecCache` keeps: the encoder asks for the same basis twice in a row
#: (all ``T`` rows to quantize, then the rows its check decode needs).
TEMPORAL_KEPT = 4
#: Edge-length bases (format version 4) a :class:`CodecCache` keeps: the encoder's, for the decode that
#: checks the fragment.
GEOMETRIC_KEPT = 2


class CodecCache:
    """What codec calls may reuse: bases by content, parsed shared sections, temporal bases.

    Parameters
    ----------
    max_bytes : int, optional
        Bytes of GFT basis matrices kept (``gft.DEFAULT_CACHE_BYTES`` by default); the oldest go first.

    Examples
    --------
    >>> cache = CodecCache()                                    # doctest: +SKIP
    >>> for a in range(0, 200, 10):                             # doctest: +SKIP
    ...     decode_file("cow.mmc", frames=f"{a}:{a + 10}", cache=cache)   # bases built once
    """

    def __init__(self, max_bytes: int | None = None):
        self.bases = gft.BasisCache(max_bytes)
        self._files: dict = {}
        self._temporal: dict = {}
        self._geometric: dict = {}
        self._kept: dict = {}

    def kept(self, key: bytes, build):
        """``build()``, kept by ``key`` (a digest of everything it depends on; the last
        ``GEOMETRIC_KEPT``): what two plans of one sequence compute alike (its faces' connectivity
        code, for a file priced against one block)."""
        got = self._kept.get(key)
        if got is None:
            got = build()
            while len(self._kept) >= GEOMETRIC_KEPT:
                del self._kept[next(iter(self._kept))]
            self._kept[key] = got
        return got

    def geometric_bases(
        self, faces: np.ndarray, bases: list, positions: np.ndarray, laplacian: str = "edge-length"
    ) -> list:
        """``gft.geometric_bases(faces, bases, positions, laplacian=...)``, kept by the digest of its
        arguments."""
        h = hashlib.blake2b(laplacian.encode(), digest_size=20)
        for a in (faces, positions, *(b.vertices for b in bases)):
            a = np.ascontiguousarray(a)
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        key = h.digest()
        got = self._geometric.get(key)
        if got is None:
            got = gft.geometric_bases(faces, bases, positions, laplacian=laplacian)
            while len(self._geometric) >= GEOMETRIC_KEPT:
                del self._geometric[next(iter(self._geometric))]
            self._geometric[key] = got
        return got

    def shared_part(self, key: tuple, parse):
        """``parse()`` of a file's shared sections, kept by ``key`` (their IDs, lengths and CRCs)."""
        part = self._files.get(key)
        if part is None:
            part = parse()
            while len(self._files) >= FILES_KEPT:
                self._files.pop(next(iter(self._files)))
            self._files[key] = part
        return part

    def temporal_basis(self, q: np.ndarray, bits: np.ndarray, T: int, rows: int) -> np.ndarray:
        """``transform.temporal_basis(q, bits, T, rows)``, its full basis kept by ``(T, q, bits)``."""
        if rows <= q.shape[1]:
            return temporal_basis(q, bits, T, rows)
        q = np.ascontiguousarray(q, dtype=np.int64)
        bits = np.ascontiguousarray(bits, dtype=np.int64)
        key = (int(T), q.shape, q.tobytes(), bits.tobytes())  # the full basis depends only on these
        full = self._temporal.get(key)
        if full is None:
            full = full_temporal_basis(q, bits, T)
            full.setflags(write=False)
            while len(self._temporal) >= TEMPORAL_KEPT:
                del self._temporal[next(iter(self._temporal))]
            self._temporal[key] = full
        return np.ascontiguousarray(full[:, :rows])


def segmentation_bases(faces: np.ndarray, labels: np.ndarray, cache: gft.BasisCache | None = None) -> list:
    """The GFT basis of every segment of one segmentation: ``(N,)`` labels -> list of SegmentBasis
    (``gft.labelling_bases``, single-threaded BLAS: the same bits on every machine)."""
    with gft.single_thread():
        return gft.labelling_bases(faces, [labels], cache=cache)[0]


def dequantized_shapes(
    Q: np.ndarray, step: float, rounding: float, bias: float, low_plane: int | None = None, *,
    step1: float | None = None, faces=None, bases=None, cache: CodecCache | None = None,
    laplacian: str = "edge-length",
) -> np.ndarray:
    """The shared shapes ``(r, N, 3)`` (GFT domain of segmentation 0) from their integers ``Q (r, N, 3)``,
    as both sides use them (``rounding``/``bias`` as the SHAPES section stores them).

    ``low_plane`` (format version 4, ``FLAG_SHAPES_EDGE_LENGTH``): shapes 1.. are coded at ``step1`` in
    the edge-length bases (``gft.geometric_bases``) of shape 0 known down to that plane, and come back
    in the combinatorial ones (``faces``, ``bases`` of segmentation 0, ``cache`` for the bases);
    ``laplacian="cotangent"`` (``FLAG_SHAPES_COTANGENT``): in the cotangent bases instead."""
    Z = dequantize(Q, step, rounding, bias, 0)
    if low_plane is None or Q.shape[0] < 2:
        return Z
    Z[1:] = dequantize(Q[1:], step if step1 is None else step1, rounding, bias, 0)
    positions = geometry_positions(Q[0], step, rounding, bias, low_plane, bases, Q.shape[1])
    cache = CodecCache() if cache is None else cache
    G = cache.geometric_bases(faces, bases, positions, laplacian)
    Z[1:] = to_geometric(Z[1:], bases, change_of_basis(bases, G), transpose=True)
    return Z


def input_multiplicity(to_clean: np.ndarray, n_vertices: int) -> np.ndarray:
    """Input vertices per cleaned vertex, ``(N,) int64`` (merged duplicates count more than once, removed
    input vertices not at all), from the cleaning map ``to_clean (n_original,)``."""
    to_clean = np.asarray(to_clean, dtype=np.int64)
    return np.bincount(to_clean[to_clean >= 0], minlength=int(n_vertices))


@dataclass(eq=False)
class SharedState:
    """What every fragment of a file needs: faces, segmentations, their bases, the shared shapes.

    Attributes
    ----------
    n_vertices : int
    faces : (M, 3) int64 array
        Cleaned faces.
    segment_labels : list of (N,) int64 arrays
        One spatial segmentation per temporal cluster.
    shapes : (r, N, 3) float64 array or None
        Dequantized shapes (:func:`dequantized_shapes`), GFT domain of segmentation 0.
    cache : CodecCache
        Where the bases come from (and the temporal bases of the fragments decoded).
    bases : dict
        Segmentation -> its bases (:func:`segmentation_bases`), filled on first use; states of one
        call may share one dict.
    n_frames : int
        Frames of the file (what ``WEIGHTS_ATOMS`` weights are built over).
    corrections : bool
        The file's fragment records end with per-frame corrections (format version 5).
    motion : compensation.MotionModel or None
        The MOTION section's model (version 5, ``FLAG_MOTION``): every fragment's decoded frames go
        through ``compensation.apply_motion``. None in the encoder's own state (its fragments code and check
        the frames with the motion removed).
    """

    n_vertices: int
    faces: np.ndarray
    segment_labels: list
    shapes: np.ndarray | None = None
    cache: CodecCache = field(default_factory=CodecCache)
    bases: dict = field(default_factory=dict)
    n_frames: int = 0
    corrections: bool = False  # fragment records end with per-frame corrections (FLAG_FRAME_CORRECTIONS)
    motion: object = None

    def bases_of(self, g: int) -> list:
        """The bases of segmentation ``g``, built once."""
        if g not in self.bases:
            self.bases[g] = segmentation_bases(self.faces, self.segment_labels[g], self.cache.bases)
        return self.bases[g]
