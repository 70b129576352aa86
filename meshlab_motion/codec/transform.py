"""The transforms encoder and decoder share: coefficient layout, the GFT products, the time transform.

Coefficients of cluster ``c`` are one array ``(T_c, N, 3)``: the segments' GFT coefficients one after
the other (segment 0 first, each by ascending eigenvalue), then (optionally) an orthonormal DCT-II
along time. Both directions run with single-threaded BLAS (``gft.single_thread``) so the thread count
cannot change a bit of the result.
"""

from __future__ import annotations

import struct
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.fft

from .. import gft
from ..errors import BitstreamError
from .bitplane import Layout
from .bitstream import TEMPORAL_DCT, TEMPORAL_KLT, TEMPORAL_NONE
from .quantize import dequantize


def derive_clean_faces(original_faces: np.ndarray, to_clean: np.ndarray) -> np.ndarray:
    """Cleaned faces from the input faces and the cleaning map, as ``clean.clean_sequence`` builds them.

    Faces are mapped through ``to_clean``; faces with a repeated index (degenerate) are dropped, then
    repeated faces (same vertex set) keep their first occurrence; input order is kept.

    Parameters
    ----------
    original_faces : (M0, 3) int64 array
    to_clean : (N0,) int64 array

    Returns
    -------
    (M, 3) int64 array
    """
    f = np.asarray(to_clean, dtype=np.int64)[np.asarray(original_faces, dtype=np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]) & (f >= 0).all(axis=1)
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    rows = np.sort(f[idx], axis=1)
    n = int(rows[:, 2].max()) + 1
    if n < 2**21:  # one int64 key per vertex set (n**3 < 2**63): a stable argsort, not np.unique(axis=0)
        key = (rows[:, 0] * n + rows[:, 1]) * n + rows[:, 2]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        new = np.ones(ks.size, dtype=bool)
        np.not_equal(ks[1:], ks[:-1], out=new[1:])
        first = order[new]  # the first occurrence of every vertex set
    else:
        _, first = np.unique(rows, axis=0, return_index=True)
    return f[idx[np.sort(first)]]


def check_segments(segment_labels: list[np.ndarray]) -> None:
    """Refuse (as a corrupt file) a labelling whose segments are too big to rebuild densely."""
    for c, lab in enumerate(segment_labels):
        big = int(np.bincount(lab).max())
        if big > gft.MAX_DENSE_VERTICES:
            raise BitstreamError(
                f"labels section: cluster {c} has a segment of {big} vertices "
                f"(more than {gft.MAX_DENSE_VERTICES}, corrupt or forged file)"
            )


def layout_of(bases: list, n_times: int) -> Layout:
    spec = np.concatenate([np.arange(b.size, dtype=np.int64) for b in bases])
    return Layout(n_times, spec)


def forward_spatial(X: np.ndarray, bases: list) -> np.ndarray:
    """``(T, N, 3)`` positions -> ``(T, N, 3)`` GFT coefficients, segments one after the other."""
    T = X.shape[0]
    out = np.empty((T, sum(b.size for b in bases), 3))  # time-major (C order), what the coders read

    def one(k: int, start: int) -> None:
        b = bases[k]
        Xm = X[:, b.vertices, :].transpose(1, 0, 2).reshape(b.size, T * 3)
        out[:, start : start + b.size] = (b.U.T @ Xm).reshape(b.size, T, 3).transpose(1, 0, 2)

    _each_segment(one, bases, T * sum(b.size**2 for b in bases))
    return out


def _each_segment(fn, bases: list, work: int) -> None:
    """``fn(k, start)`` for every segment ``k`` (its first coefficient at ``start``), in threads when
    there is enough work: every product runs on single-threaded BLAS, so the bits are the same."""
    starts = np.concatenate([[0], np.cumsum([b.size for b in bases])[:-1]]).astype(int).tolist()
    n_workers = gft.default_workers()
    with gft.single_thread():
        if n_workers > 1 and len(bases) >= 2 and work >= 1 << 22:
            with ThreadPoolExecutor(max_workers=n_workers) as ex:
                list(ex.map(fn, range(len(bases)), starts))
        else:
            for k, start in enumerate(starts):
                fn(k, start)


def inverse_spatial(C: np.ndarray, bases: list, n_vertices: int) -> np.ndarray:
    T = C.shape[0]
    out = np.zeros((T, n_vertices, 3), dtype=np.float64)

    def one(k: int, start: int) -> None:
        b = bases[k]
        Cm = C[:, start : start + b.size, :].transpose(1, 0, 2).reshape(b.size, T * 3)
        out[:, b.vertices, :] = (b.U @ Cm).reshape(b.size, T, 3).transpose(1, 0, 2)

    _each_segment(one, bases, T * sum(b.size**2 for b in bases))
    return out


def forward_cluster(X: np.ndarray, bases: list, temporal: int) -> np.ndarray:
    """``(T, N, 3)`` positions of one cluster -> ``(T, N, 3)`` coefficients (DCT or none in time)."""
    C = forward_spatial(X, bases)
    if temporal == TEMPORAL_DCT:
        C = scipy.fft.dct(C, type=2, norm="ortho", axis=0, workers=1)
    return C


def inverse_cluster(
    C: np.ndarray, bases: list, temporal: int, n_vertices: int, tbasis: np.ndarray | None = None
) -> np.ndarray:
    """Inverse of :func:`forward_cluster`; for the KLT, ``C`` is ``(k, N, 3)`` and ``tbasis (T, k)``."""
    if temporal == TEMPORAL_DCT:
        C = scipy.fft.idct(C, type=2, norm="ortho", axis=0, workers=1)
    elif temporal == TEMPORAL_KLT:
        k = C.shape[0]
        with gft.single_thread():
            C = (tbasis @ C.reshape(k, -1)).reshape(tbasis.shape[0], C.shape[1], 3)
    elif temporal != TEMPORAL_NONE:
        raise BitstreamError(f"unknown temporal transform {temporal}")
    return inverse_spatial(C, bases, n_vertices)


# ---------------------------------------------------------------------------------------------------
# temporal KLT: basis from the data, sent quantized, re-orthonormalized identically on both sides
# ---------------------------------------------------------------------------------------------------

#: Leakage budget: quantizing a basis column may move at most this fraction of one component's
#: worth of quantization noise into the other components.
KLT_LEAKAGE = 0.1
KLT_MAX_BITS = 24


def klt_basis(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Temporal PCA of a cluster's coefficients ``(T, N, 3)``.

    Returns
    -------
    V : (T, T) float64, orthonormal columns by decreasing energy, largest entry of each positive
    energies : (T,) float64, ``||V[:, j] . C||^2``
    """
    T = C.shape[0]
    M = C.reshape(T, -1)
    with gft.single_thread():
        w, V = np.linalg.eigh(M @ M.T)
    w, V = w[::-1].copy(), V[:, ::-1].copy()
    j = np.argmax(np.abs(V), axis=0)
    V *= np.where(V[j, np.arange(T)] < 0, -1.0, 1.0)
    return V, np.maximum(w, 0.0)


def klt_bits(energies: np.ndarray, step: float, n_spatial: int, leakage: float | None = None) -> np.ndarray:
    """Bits per basis column (sign included) so that quantizing it leaks little energy."""
    T = energies.shape[0]
    e = np.maximum(energies, 1e-300)
    with np.errstate(over="ignore"):  # a column of (almost) no energy: dv2 = inf, the fewest bits
        dv2 = (KLT_LEAKAGE if leakage is None else leakage) * n_spatial * step**2 / (e * T)
    b = 1 + np.ceil(-0.5 * np.log2(dv2))
    return np.clip(b, 6, KLT_MAX_BITS).astype(np.int64)


def klt_quantize(V: np.ndarray, bits: np.ndarray) -> np.ndarray:
    """Integer basis ``round(V * 2**(bits-1))`` per column, ``(T, k) int64``.

    (Quantizing the columns' DCT instead costs 2 % more coefficient bytes on the horse, measured.)
    """
    return np.round(V * np.exp2(bits - 1)[None, :]).astype(np.int64)


def klt_from_quantized(q: np.ndarray, bits: np.ndarray) -> np.ndarray:
    """Orthonormal ``(T, k)`` basis from the quantized one (QR, positive diagonal of R)."""
    Vq = q.astype(np.float64) / np.exp2(np.asarray(bits, dtype=np.float64) - 1)[None, :]
    with gft.single_thread():
        Q, R = np.linalg.qr(Vq)
    d = np.sign(np.diag(R))
    d[d == 0] = 1.0
    return Q * d[None, :]


def complement_basis(Qk: np.ndarray, T: int) -> np.ndarray:
    """Orthonormal basis ``(T, T - k)`` of the complement of ``span(Qk)``, built from DCT-II columns.

    Pivoted Gram-Schmidt on the DCT basis projected off ``Qk``: each step takes the column of largest
    residual norm (ties: lowest frequency), so the result is well conditioned and depends only on
    ``Qk``; the chosen columns are returned in DCT frequency order.
    """
    k = Qk.shape[1]
    if k >= T:
        return np.zeros((T, 0))
    with gft.single_thread():
        D = scipy.fft.idct(np.eye(T), type=2, norm="ortho", axis=0, workers=1)  # columns: DCT atoms
        R = D - Qk @ (Qk.T @ D)
        R = R - Qk @ (Qk.T @ R)
        chosen, vecs = [], []
        avail = np.ones(T, dtype=bool)
        for _ in range(T - k):
            norms = np.where(avail, np.einsum("ij,ij->j", R, R), -1.0)
            top = norms.max()
            j = int(np.flatnonzero(norms >= top * (1.0 - 1e-9))[0])
            v = R[:, j] / np.sqrt(norms[j])
            chosen.append(j)
            vecs.append(v)
            avail[j] = False
            R -= np.outer(v, v @ R)
        B = np.stack(vecs, axis=1)
        # one more orthogonalization pass against Qk and among themselves (QR keeps the order)
        B = B - Qk @ (Qk.T @ B)
        B, Rr = np.linalg.qr(B)
        d = np.sign(np.diag(Rr))
        d[d == 0] = 1.0
        B = B * d[None, :]
    order = np.argsort(np.asarray(chosen), kind="stable")
    return B[:, order]


def full_temporal_basis(q: np.ndarray, bits: np.ndarray, T: int) -> np.ndarray:
    """The full ``(T, T)`` temporal basis of a KLT cluster: the ``k1`` sent columns ``q (T, k1)``
    orthonormalized, then the DCT complement -- a deterministic function of ``q``, ``bits`` and ``T``."""
    q = np.ascontiguousarray(q, dtype=np.int64)
    bits = np.ascontiguousarray(bits, dtype=np.int64)
    Qk = klt_from_quantized(q, bits) if q.shape[1] else np.zeros((T, 0))
    return np.concatenate([Qk, complement_basis(Qk, T)], axis=1)


def temporal_basis(q: np.ndarray, bits: np.ndarray, T: int, rows: int) -> np.ndarray:
    """The ``(T, rows)`` temporal basis of a KLT cluster: ``k1`` sent columns, then the complement
    (``shared.CodecCache.temporal_basis`` keeps the full basis for the next call)."""
    k1 = q.shape[1]
    if rows <= k1:
        Qk = klt_from_quantized(q, bits) if k1 else np.zeros((T, 0))
        return Qk[:, :rows]
    return np.ascontiguousarray(full_temporal_basis(q, bits, T)[:, :rows])


# ---------------------------------------------------------------------------------------------------
# format version 4: rows 1.. of a fragment in the edge-length Laplacian's bases (GEOMETRY_EDGE_LENGTH)
# ---------------------------------------------------------------------------------------------------

#: ``struct`` layout of the geometry block of a GEOMETRY_EDGE_LENGTH fragment's side information (after
#: its temporal block): row 0's step (f64) and the lowest of row 0's bit-planes the bases are built from.
GEOMETRY_BLOCK = struct.Struct("<dB")


def truncated_magnitudes(Q: np.ndarray, low_plane: int) -> np.ndarray:
    """``Q`` with the bits of its magnitudes below ``low_plane`` cleared (what the planes above hold)."""
    m = (np.abs(Q) >> int(low_plane)) << int(low_plane)
    return np.where(Q < 0, -m, m)


def geometry_positions(Q0: np.ndarray, step0: float, rounding: float, bias: float, low_plane: int,
                       bases: list, n_vertices: int) -> np.ndarray:
    """The shape ``(N, 3)`` the edge-length bases are built from: row 0's integers ``Q0 (N, 3)`` known
    down to ``low_plane``, dequantized at ``step0`` and through the combinatorial GFT (both sides run
    exactly this)."""
    C0 = dequantize(truncated_magnitudes(Q0, low_plane)[None], step0, rounding, bias, int(low_plane))
    return inverse_spatial(C0, bases, n_vertices)[0]


def geometry_plane(V0: np.ndarray, faces: np.ndarray, step0: float, precision: float, top: int) -> int:
    """The lowest plane of row 0 the edge-length bases are built from: the highest whose resolution
    ``2**p * step0`` is at most ``precision`` times the median edge length of row 0's shape ``V0 (N, 3)``
    (cut planes above it still leave the bases buildable), at most ``top``."""
    e = gft.mesh_edges(faces)
    if e.size == 0:
        return 0
    d = V0[e[:, 0]] - V0[e[:, 1]]
    med = float(np.median(np.sqrt(np.einsum("ij,ij->i", d, d))))
    if not med > 0:
        return 0
    p = int(np.floor(np.log2(max(precision * med / step0, 1.0))))
    return int(min(max(p, 0), max(int(top), 0)))


def change_of_basis(bases: list, gbases: list) -> list:
    """``G_k^T U_k`` per segment ``(n_k, n_k)``: combinatorial coefficients -> edge-length ones."""
    with gft.single_thread():
        return [g.U.T @ b.U for b, g in zip(bases, gbases, strict=True)]


def to_geometric(Y: np.ndarray, bases: list, M: list, transpose: bool = False) -> np.ndarray:
    """Coefficients ``(R, N, 3)`` in the combinatorial bases -> the same signals in the edge-length
    bases, ``M`` their :func:`change_of_basis` (``transpose``: the other way). Both bases are
    orthonormal, so a squared error is the same in both."""
    return segments_to_geometric(Y, bases, M, range(len(bases)), transpose)


def segments_to_geometric(Y: np.ndarray, bases: list, M: list, segments, transpose: bool = False
                          ) -> np.ndarray:
    """:func:`to_geometric` of the coefficients of ``segments`` (indices) alone, the same products bit
    for bit; the other segments' coefficients of the result are 0."""
    segments = list(segments)
    out = np.empty_like(Y) if len(segments) == len(bases) else np.zeros_like(Y)
    starts = np.concatenate([[0], np.cumsum([b.size for b in bases])]).astype(int)
    R = Y.shape[0]
    with gft.single_thread():
        for k in segments:
            b, m = bases[k], M[k]
            a, z = starts[k], starts[k + 1]
            Yk = Y[:, a:z].transpose(1, 0, 2).reshape(b.size, R * 3)
            out[:, a:z] = ((m.T if transpose else m) @ Yk).reshape(b.size, R, 3).transpose(1, 0, 2)
    return out
