"""Baseline codecs for the rate–distortion benchmark: Google Draco per frame, and a PCA codec.

Both baselines produce real byte strings; every byte is counted by the benchmark.

* **Draco per frame** (``draco_run``): every frame is coded on its own with DracoPy, connectivity
  included in every frame, as a user of Draco would do. The bytes counted are those of the normal
  encoding (``preserve_order=False``), which reorders vertices. The error is measured in the input's
  vertex order from a ``preserve_order=True`` encode at the same quantization: the positions of the
  same vertices quantize identically in both encodings (``draco_order_check`` verifies this on a frame
  by exact matching of the decoded positions).
* **PCA codec** (``pca_encode`` / ``pca_decode``), in the style of Alexa–Müller (2000) and
  Karni–Gotsman (2004): per-frame centroids are removed and sent; the mean shape and the connectivity
  are coded once with Draco (Edgebreaker connectivity, parallelogram-predicted positions); the residual
  trajectories ``Z (F, 3N)`` are factored by SVD, ``Z ≈ W B`` with ``k`` components. The basis rows,
  scaled by their singular values, are quantized with one uniform step (the high-rate optimal
  allocation), predicted from already-decoded mesh neighbours in Draco's vertex order and
  LZMA-coded; the weights are refitted by least squares onto the dequantized basis, quantized,
  delta-coded over time and LZMA-coded. The decoder rebuilds the frames from the bytes alone; they come
  out in Draco's vertex order, and ``PcaEncoded.order`` maps them back to the input's order (like
  Draco, the baseline does not pay for keeping the input's vertex order).
"""

from __future__ import annotations

import lzma
import struct
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

LZMA_PRESET = 9 | lzma.PRESET_EXTREME
PCA_MAGIC = b"PCA1"
# magic, n_frames, n_vertices, k, bits, weight_bits, int16 flags, basis step, weight step
_PCA_HEADER = struct.Struct("<4sIIIBBBdd")
_PCA_SECTIONS = ("mesh", "centroids", "weights", "basis")


def kg_independent(original: np.ndarray, decoded: np.ndarray) -> float:
    """Karni–Gotsman error in percent, written independently of ``meshlab_motion.metrics``.

    Parameters
    ----------
    original, decoded : (F, N, 3) float arrays, same vertex order.

    Returns
    -------
    float
        ``100 * ||A - B||_F / ||A - E(A)||_F`` with ``E(A)`` the per-frame, per-axis mean of ``A``.
    """
    a = np.asarray(original, dtype=np.float64)
    b = np.asarray(decoded, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: original {a.shape}, decoded {b.shape}")
    return float(100.0 * np.linalg.norm(a - b) / np.linalg.norm(a - a.mean(axis=1, keepdims=True)))


def match_rows(reference: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """Permutation ``p`` with ``reference[p] == moved`` exactly (row by row).

    Parameters
    ----------
    reference, moved : (N, D) arrays holding the same rows in two orders.

    Returns
    -------
    (N,) int64 array
        ``p[i]`` is the row of ``reference`` equal to row ``i`` of ``moved``.

    Raises
    ------
    ValueError
        If the two arrays do not hold the same multiset of rows.
    """
    if reference.shape != moved.shape:
        raise ValueError(f"cannot match rows: shapes {reference.shape} and {moved.shape}")
    ia = np.lexsort(reference.T[::-1])
    ib = np.lexsort(moved.T[::-1])
    if not np.array_equal(reference[ia], moved[ib]):
        n_bad = int(np.count_nonzero((reference[ia] != moved[ib]).any(axis=1)))
        raise ValueError(f"rows do not match exactly: {n_bad} of {len(ia)} rows differ after sorting")
    perm = np.empty(len(ib), dtype=np.int64)
    perm[ib] = ia
    return perm


def _canonical_faces(faces: np.ndarray) -> np.ndarray:
    """Faces rotated so the smallest index comes first (orientation kept), rows sorted."""
    faces = np.asarray(faces, dtype=np.int64)
    rot = (np.argmin(faces, axis=1)[:, None] + np.arange(3)) % 3
    g = np.take_along_axis(faces, rot, axis=1)
    return g[np.lexsort(g.T[::-1])]


def _same_triangles(a: np.ndarray, b: np.ndarray) -> bool:
    """Same triangle multisets: oriented for proper triangles, unordered for degenerate ones."""
    def split(f):
        deg = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
        d = np.sort(f[deg], axis=1)
        return _canonical_faces(f[~deg]), d[np.lexsort(d.T[::-1])]
    (pa, da), (pb, db) = split(a), split(b)
    return bool(np.array_equal(pa, pb) and np.array_equal(da, db))


# ----------------------------------------------------------------------------------------- Draco


def _draco():
    try:
        import DracoPy
    except ImportError as exc:  # optional dependency of the benchmark only
        raise ImportError("the Draco baseline needs DracoPy: pip install DracoPy") from exc
    return DracoPy


@dataclass(frozen=True)
class DracoRun:
    """One Draco setting over a whole sequence.

    Attributes
    ----------
    quantization_bits, compression_level : int
    frame_bytes : (F,) int64 array
        Size of each frame's normal (``preserve_order=False``) encoding.
    decoded : (F, N, 3) float64 array
        Decoded positions in the input's vertex order (from the ``preserve_order=True`` encoding).
    encode_s, decode_s : float
        Wall-clock time of encoding / decoding all frames with the normal encoding.
    """

    quantization_bits: int
    compression_level: int
    frame_bytes: np.ndarray
    decoded: np.ndarray
    encode_s: float
    decode_s: float

    @property
    def n_bytes(self) -> int:
        return int(self.frame_bytes.sum())


def draco_run(frames: np.ndarray, faces: np.ndarray, quantization_bits: int,
              compression_level: int = 10) -> DracoRun:
    """Code every frame separately with Draco; count the normal encoding, measure in input order.

    Parameters
    ----------
    frames : (F, N, 3) float array
    faces : (M, 3) int array
    quantization_bits : int
        Draco position quantization (1..30; the benchmark uses 8..14).
    compression_level : int
        Draco compression level 0..10 (10 is Draco's smallest output).
    """
    draco = _draco()
    frames = np.asarray(frames, dtype=np.float64)
    faces32 = np.ascontiguousarray(faces, dtype=np.uint32)
    kw = dict(quantization_bits=int(quantization_bits), compression_level=int(compression_level))
    t0 = time.perf_counter()
    blobs = [draco.encode(x, faces32, preserve_order=False, **kw) for x in frames]
    t1 = time.perf_counter()
    for b in blobs:
        draco.decode(b).points  # noqa: B018 -- decoding is what is timed
    t2 = time.perf_counter()
    decoded = np.stack(
        [np.asarray(draco.decode(draco.encode(x, faces32, preserve_order=True, **kw)).points,
                    dtype=np.float64) for x in frames]
    )
    if decoded.shape != frames.shape:
        raise ValueError(f"Draco preserve_order decode has shape {decoded.shape}, expected {frames.shape}")
    return DracoRun(int(quantization_bits), int(compression_level),
                    np.array([len(b) for b in blobs], dtype=np.int64), decoded, t1 - t0, t2 - t1)


def draco_order_check(vertices: np.ndarray, faces: np.ndarray, quantization_bits: int,
                      compression_level: int = 10) -> dict:
    """Check that the normal and the ``preserve_order`` Draco decodes hold the same quantized vertices.

    Parameters
    ----------
    vertices : (N, 3) float array
    faces : (M, 3) int array

    Returns
    -------
    dict
        ``exact_match`` (every vertex of the normal decode equals one vertex of the ``preserve_order``
        decode, bijectively), ``same_faces`` (the normal decode's triangles, mapped through that
        matching, are the input triangles, orientation kept), ``max_abs_diff`` after matching,
        ``max_nn_distance`` (nearest-neighbour distance from each normal-decode vertex to the
        ``preserve_order`` decode), ``coincident_quantized_vertices`` (vertices that quantize onto
        another vertex's position; triangles are compared by quantized positions so that such pairs
        may match either way; triangles made degenerate by quantization are compared unoriented), and
        the byte sizes of both encodings.
    """
    from scipy.spatial import cKDTree

    draco = _draco()
    faces32 = np.ascontiguousarray(faces, dtype=np.uint32)
    kw = dict(quantization_bits=int(quantization_bits), compression_level=int(compression_level))
    normal = draco.encode(vertices, faces32, preserve_order=False, **kw)
    ordered = draco.encode(vertices, faces32, preserve_order=True, **kw)
    dn, do = draco.decode(normal), draco.decode(ordered)
    pn = np.asarray(dn.points, dtype=np.float64)
    po = np.asarray(do.points, dtype=np.float64)
    nn = float(cKDTree(po).query(pn)[0].max()) if len(pn) and len(po) else float("nan")
    out = {
        "quantization_bits": int(quantization_bits),
        "n_vertices": int(len(vertices)),
        "n_vertices_normal_decode": int(len(pn)),
        "bytes_normal": len(normal),
        "bytes_preserve_order": len(ordered),
        "max_nn_distance": nn,
    }
    try:
        perm = match_rows(po, pn)
    except ValueError:
        out.update(exact_match=False, same_faces=False, max_abs_diff=float("nan"))
        return out
    # vertices that quantize to one position can be matched either way: compare triangles by the
    # identity of their quantized positions
    _, pos_id = np.unique(po, axis=0, return_inverse=True)
    pos_id = pos_id.ravel().astype(np.int64)
    mapped = pos_id[perm[np.asarray(dn.faces, dtype=np.int64)]]
    out.update(
        exact_match=True,
        max_abs_diff=float(np.abs(po[perm] - pn).max()),
        coincident_quantized_vertices=int(len(po) - pos_id.max() - 1),
        same_faces=_same_triangles(mapped, pos_id[np.asarray(faces, dtype=np.int64)]),
        max_quantization_error=float(np.abs(po - vertices).max()),
    )
    return out


# ------------------------------------------------------------------------------------------- PCA


@dataclass(frozen=True)
class PcaPrepared:
    """What a PCA encode at one ``bits`` needs, shared by every ``k`` and ``weight_bits``.

    Attributes
    ----------
    bits : int
    mesh_bytes : bytes
        Draco encoding of the mean shape and the connectivity.
    order : (N,) int64 array
        Input vertex index of each vertex in Draco's order.
    centroids : (F, 3) float32 array
    residual : (F, 3N) float64 array
        Centered trajectories minus the decoded mean shape, in Draco's vertex order.
    singular_values : (r,) float64 array
    basis : (r, 3N) float64 array
        Right singular vectors scaled by ``singular_values / sqrt(F)``.
    step : float
        Quantization step of the basis entries.
    neighbours : (N, N) int64 CSR matrix
        ``neighbours[i, j] = 1`` when ``j < i`` share an edge (Draco order), the prediction graph.
    """

    bits: int
    mesh_bytes: bytes
    order: np.ndarray
    centroids: np.ndarray
    residual: np.ndarray
    singular_values: np.ndarray
    basis: np.ndarray
    step: float
    neighbours: sp.csr_matrix


@dataclass(frozen=True)
class PcaEncoded:
    """A PCA file and what the benchmark needs to judge it.

    ``data`` is the whole file; ``sections`` the byte count of each part; ``order[i]`` is the input
    index of decoded vertex ``i``.
    """

    data: bytes
    sections: dict
    order: np.ndarray


def _earlier_neighbours(faces: np.ndarray, n: int) -> sp.csr_matrix:
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    e = e[e[:, 1] < e[:, 0]]
    a = sp.coo_matrix((np.ones(len(e), dtype=np.int64), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a.data[:] = 1  # duplicate edges summed by tocsr
    return a


def _predict_residuals(q: np.ndarray, nb: sp.csr_matrix) -> np.ndarray:
    """Residuals of integer rows ``q (N, C)`` against the rounded mean of earlier neighbours.

    A vertex without an earlier neighbour is predicted by the previous vertex (0 for the first).
    Integer arithmetic only, so the decoder's sequential rebuild is exact.
    """
    deg = np.diff(nb.indptr)
    sums = nb @ q
    pred = np.floor_divide(2 * sums + deg[:, None], 2 * np.maximum(deg, 1)[:, None])
    prev = np.vstack([np.zeros((1, q.shape[1]), dtype=np.int64), q[:-1]])
    pred = np.where(deg[:, None] > 0, pred, prev)
    return q - pred


def _rebuild_from_residuals(r: np.ndarray, nb: sp.csr_matrix) -> np.ndarray:
    """Inverse of ``_predict_residuals`` (sequential over vertices, vectorized over columns)."""
    q = np.empty_like(r)
    indptr, indices = nb.indptr, nb.indices
    zero = np.zeros(r.shape[1], dtype=np.int64)
    for i in range(r.shape[0]):
        lo, hi = indptr[i], indptr[i + 1]
        if hi > lo:
            d = hi - lo
            pred = np.floor_divide(2 * q[indices[lo:hi]].sum(axis=0) + d, 2 * d)
        else:
            pred = q[i - 1] if i else zero
        q[i] = r[i] + pred
    return q


def _pack_ints(a: np.ndarray) -> tuple[bytes, bool]:
    a = np.asarray(a, dtype=np.int64)
    small = a.size == 0 or (a.min() >= -(2**15) and a.max() < 2**15)
    return lzma.compress(a.astype("<i2" if small else "<i4").tobytes(), preset=LZMA_PRESET), bool(small)


def _unpack_ints(data: bytes, small: bool, count: int) -> np.ndarray:
    raw = lzma.decompress(data)
    a = np.frombuffer(raw, dtype="<i2" if small else "<i4").astype(np.int64)
    if a.size != count:
        raise ValueError(f"PCA section holds {a.size} integers, header says {count}")
    return a


def pca_prepare(frames: np.ndarray, faces: np.ndarray, bits: int) -> PcaPrepared:
    """Mean shape and connectivity through Draco at ``bits``, then the SVD of what is left.

    Parameters
    ----------
    frames : (F, N, 3) float array
    faces : (M, 3) int array
    bits : int
        Draco quantization of the mean shape; the basis step is the mean shape's largest extent
        divided by ``2**bits``.
    """
    draco = _draco()
    frames = np.asarray(frames, dtype=np.float64)
    n_frames, n = frames.shape[:2]
    faces32 = np.ascontiguousarray(faces, dtype=np.uint32)
    centroids = frames.mean(axis=1).astype(np.float32)
    centered = frames - centroids.astype(np.float64)[:, None, :]
    mean = centered.mean(axis=0)
    kw = dict(quantization_bits=int(bits), compression_level=10)
    mesh_bytes = draco.encode(mean, faces32, preserve_order=False, **kw)
    dec = draco.decode(mesh_bytes)
    mean_hat = np.asarray(dec.points, dtype=np.float64)
    ref = np.asarray(draco.decode(draco.encode(mean, faces32, preserve_order=True, **kw)).points,
                     dtype=np.float64)
    order = match_rows(ref, mean_hat)
    residual = (centered[:, order] - mean_hat[None]).reshape(n_frames, -1)
    _, s, vt = np.linalg.svd(residual, full_matrices=False)
    step = float(np.ptp(mean, axis=0).max()) / 2.0 ** int(bits)
    return PcaPrepared(
        bits=int(bits), mesh_bytes=mesh_bytes, order=order, centroids=centroids, residual=residual,
        singular_values=s, basis=(s[:, None] / np.sqrt(n_frames)) * vt, step=step,
        neighbours=_earlier_neighbours(np.asarray(dec.faces, dtype=np.int64), n),
    )


def pca_useful_components(prepared: PcaPrepared) -> int:
    """Number of leading components whose quantized basis rows are not all zero (more add nothing)."""
    q = np.abs(prepared.basis) >= 0.5 * prepared.step
    nz = np.flatnonzero(q.any(axis=1))
    return int(nz[-1] + 1) if nz.size else 0


def pca_encode(frames: np.ndarray, faces: np.ndarray, k: int, bits: int, weight_bits: int, *,
               prepared: PcaPrepared | None = None) -> PcaEncoded:
    """Encode an animation with the PCA baseline.

    Parameters
    ----------
    frames : (F, N, 3) float array
    faces : (M, 3) int array
    k : int
        Number of principal components kept (0..F).
    bits : int
        Quantization of the mean shape (Draco bits) and of the basis (step = extent / 2**bits).
    weight_bits : int
        The weights have unit RMS per component; their step is ``2**-weight_bits``.
    prepared : PcaPrepared, optional
        ``pca_prepare(frames, faces, bits)``, to share the Draco pass and the SVD across settings.

    Returns
    -------
    PcaEncoded
    """
    frames = np.asarray(frames, dtype=np.float64)
    n_frames, n = frames.shape[:2]
    if prepared is None:
        prepared = pca_prepare(frames, faces, bits)
    if prepared.bits != bits:
        raise ValueError(f"prepared for bits={prepared.bits}, asked for bits={bits}")
    k = int(min(max(k, 0), len(prepared.singular_values)))
    q_basis = np.round(prepared.basis[:k] / prepared.step).astype(np.int64)  # (k, 3N)
    b_hat = q_basis * prepared.step
    if k:
        w = np.linalg.lstsq(b_hat.T, prepared.residual.T, rcond=None)[0].T  # (F, k), refitted
    else:
        w = np.zeros((n_frames, 0))
    w_step = 2.0 ** -int(weight_bits)
    q_w = np.round(w / w_step).astype(np.int64)
    # basis: columns are (component, axis) signals over vertices, predicted over the mesh; stored
    # column-major (one signal after the other: 5-9 % smaller under LZMA than vertex-major)
    cols = q_basis.reshape(k, n, 3).transpose(1, 0, 2).reshape(n, 3 * k)
    basis_data, basis_small = _pack_ints(_predict_residuals(cols, prepared.neighbours).T)
    weights_data, weights_small = _pack_ints(np.diff(q_w, axis=0, prepend=0))
    centroids_data = prepared.centroids.astype("<f4").tobytes()
    sections = {
        "mesh": prepared.mesh_bytes, "centroids": centroids_data,
        "weights": weights_data, "basis": basis_data,
    }
    flags = int(basis_small) | (int(weights_small) << 1)
    header = _PCA_HEADER.pack(PCA_MAGIC, n_frames, n, k, int(bits), int(weight_bits), flags,
                              prepared.step, w_step)
    lengths = struct.pack("<4I", *(len(sections[s]) for s in _PCA_SECTIONS))
    data = header + lengths + b"".join(sections[s] for s in _PCA_SECTIONS)
    sizes = {"header": len(header) + len(lengths)} | {s: len(v) for s, v in sections.items()}
    return PcaEncoded(data=data, sections=sizes, order=prepared.order)


def pca_decode(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Decode a PCA file from its bytes alone.

    Returns
    -------
    frames : (F, N, 3) float64 array, in the file's (Draco) vertex order
    faces : (M, 3) int64 array
    """
    draco = _draco()
    head = _PCA_HEADER.size + 16
    if len(data) < head:
        raise ValueError(f"PCA file too short: {len(data)} bytes")
    magic, n_frames, n, k, bits, _wb, flags, step, w_step = _PCA_HEADER.unpack_from(data, 0)
    if magic != PCA_MAGIC:
        raise ValueError(f"not a PCA baseline file (magic {magic!r})")
    lengths = struct.unpack_from("<4I", data, _PCA_HEADER.size)
    if head + sum(lengths) != len(data):
        raise ValueError(f"PCA file holds {len(data)} bytes, sections say {head + sum(lengths)}")
    parts, pos = {}, head
    for name, length in zip(_PCA_SECTIONS, lengths, strict=True):
        parts[name] = data[pos:pos + length]
        pos += length
    mesh = draco.decode(parts["mesh"])
    mean_hat = np.asarray(mesh.points, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if mean_hat.shape != (n, 3):
        raise ValueError(f"PCA mesh section holds {mean_hat.shape[0]} vertices, header says {n}")
    centroids = np.frombuffer(parts["centroids"], dtype="<f4").astype(np.float64).reshape(n_frames, 3)
    q_w = np.cumsum(_unpack_ints(parts["weights"], bool(flags & 2), n_frames * k).reshape(n_frames, k),
                    axis=0)
    r = _unpack_ints(parts["basis"], bool(flags & 1), n * 3 * k).reshape(3 * k, n).T
    cols = _rebuild_from_residuals(r, _earlier_neighbours(faces, n))
    b_hat = cols.reshape(n, k, 3).transpose(1, 0, 2).reshape(k, 3 * n) * step
    z = (q_w * w_step) @ b_hat
    frames = z.reshape(n_frames, n, 3) + mean_hat[None] + centroids[:, None, :]
    return frames, faces
