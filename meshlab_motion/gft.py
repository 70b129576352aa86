"""Graph Fourier transform on mesh segments: Laplacians, deterministic eigenbases, transforms.

A segment is a set of vertices (one label of a spatial segmentation). Its graph has the mesh edges
whose two ends are both in the segment; its combinatorial Laplacian is ``L = D - A``. The eigenvectors
of ``L`` (columns ordered by ascending eigenvalue) are the segment's basis; coefficients are
``U.T @ x`` per axis and frame, the inverse is ``U @ coefficients``.

The basis depends only on the faces and the labels, so a decoder rebuilds it with this same code
(the encoder and the decoder both call :func:`segment_bases`). To make that rebuild bit-stable:

* ``eigh`` (and the transforms) run with BLAS limited to one thread (``threadpoolctl``) so the thread
  count cannot change bits;
* eigenvalues closer than a tolerance form one eigenspace, whose basis is replaced by a canonical one
  computed from the projector ``Q Q^T`` only (greedy pivoted Gram-Schmidt on its rows, ties broken by
  the lowest vertex index), so a symmetric segment rebuilds the same basis whatever LAPACK returned;
* each eigenvector's sign is fixed: its entry of largest magnitude is positive (ties within a relative
  ``1e-8`` broken by the lowest index).

The whole mesh is never decomposed densely: callers cap segment sizes (``spatial.split_large``), and
:func:`segment_bases` refuses segments larger than ``max_vertices``.
"""

from __future__ import annotations

import hashlib
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from threadpoolctl import ThreadpoolController

from .basis_store import BasisStore
from .errors import ParameterError
from .validation import check_integer

#: Default largest segment :func:`segment_bases` will decompose densely (eigh costs ~n^3).
MAX_DENSE_VERTICES = 4000

_EIG_TOL = 1e-8  # relative tolerance that makes two eigenvalues "equal"
_TIE_TOL = 1e-8  # relative tolerance for ties in sign / pivot choices


_CONTROLLER: ThreadpoolController | None = None
_N_MODULES = 0


def single_thread():
    """Context manager limiting BLAS/OpenMP to one thread (the same bits on every machine).

    The thread-pool controller is created once: discovering the loaded libraries is the slow part.
    """
    global _CONTROLLER, _N_MODULES
    if _CONTROLLER is None or len(sys.modules) != _N_MODULES:  # new libraries may have been loaded
        _CONTROLLER = ThreadpoolController()
        _N_MODULES = len(sys.modules)
    return _CONTROLLER.limit(limits=1)


@dataclass(frozen=True, eq=False)
class SegmentBasis:
    """The GFT basis of one segment.

    Attributes
    ----------
    vertices : (n,) int64 array
        Sorted mesh vertex indices of the segment.
    U : (n, n) float64 array
        Orthonormal eigenvectors of the segment Laplacian, one per column, by ascending eigenvalue.
    eigenvalues : (n,) float64 array
        The matching eigenvalues (>= 0 up to rounding).
    """

    vertices: np.ndarray
    U: np.ndarray
    eigenvalues: np.ndarray

    @property
    def size(self) -> int:
        return int(self.vertices.shape[0])


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges of a triangle list.

    Parameters
    ----------
    faces : (M, 3) int array

    Returns
    -------
    (E, 2) int64 array
        Edges ``(a, b)`` with ``a < b``, sorted lexicographically; degenerate edges dropped.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    u = faces.ravel()
    v = faces[:, [1, 2, 0]].ravel()
    a, b = np.minimum(u, v), np.maximum(u, v)
    keep = a != b
    a, b = a[keep], b[keep]
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # unique rows through one int64 key per edge (a * n + b keeps the lexicographic order): several
    # times faster than sorting the pairs and np.unique(axis=0), and the same array
    # (np.sort and a mask of changes: the same sorted keys as np.unique, whose hash-based path in
    # numpy 2.3+ took ten times longer on a 100k-face mesh)
    n = int(b.max()) + 1
    key = np.sort(a * n + b)
    first = np.ones(key.size, dtype=bool)
    np.not_equal(key[1:], key[:-1], out=first[1:])
    key = key[first]
    return np.stack([key // n, key % n], axis=1)


def laplacian(n: int, edges: np.ndarray) -> sp.csr_matrix:
    """Combinatorial Laplacian ``L = D - A`` of a graph.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int array
        Unique undirected edges, 0-based local indices (no self loops).

    Returns
    -------
    (n, n) float64 scipy.sparse CSR matrix
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    A = sp.csr_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(n, n))
    A.data[:] = 1.0  # in case of duplicates
    deg = np.asarray(A.sum(axis=1)).ravel()
    return (sp.diags(deg) - A).tocsr()


def _canonical_eigenspace(Q: np.ndarray) -> np.ndarray:
    """An orthonormal basis of span(Q) that depends only on the projector ``Q Q^T``.

    Rows ``w_j = Q[j, :]`` have Gram matrix ``Q Q^T``; a greedy pivoted Gram-Schmidt over them picks
    vertices by largest residual norm (ties: lowest index). The projector's columns at those pivots
    are then orthonormalized (QR with a positive diagonal).
    """
    n, m = Q.shape
    W = Q.copy()  # residual rows, (n, m)
    piv = []
    for _ in range(m):
        norms = np.einsum("ij,ij->i", W, W)
        top = norms.max()
        j = int(np.flatnonzero(norms >= top * (1.0 - _TIE_TOL))[0])
        piv.append(j)
        q = W[j] / np.sqrt(norms[j])
        W -= np.outer(W @ q, q)
    B = Q @ Q[piv, :].T  # (n, m) = P[:, piv]
    Qc, R = np.linalg.qr(B)
    s = np.sign(np.diag(R))
    s[s == 0] = 1.0
    return Qc * s


def _fix_signs(U: np.ndarray) -> np.ndarray:
    """Make each column's entry of largest magnitude positive (ties: lowest row index)."""
    A = np.abs(U)
    top = A.max(axis=0, keepdims=True)
    first = np.argmax(A >= top * (1.0 - _TIE_TOL), axis=0)
    s = np.sign(U[first, np.arange(U.shape[1])])
    s[s == 0] = 1.0
    return U * s


def _eigenbasis(Ld: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`laplacian_basis` of a dense array; the caller limits BLAS threads."""
    n = Ld.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros((0, 0))
    if n == 1:
        return np.zeros(1), np.ones((1, 1))
    w, U = scipy.linalg.eigh(Ld, driver="evd", check_finite=False)
    # Eigenspaces of (numerically) repeated eigenvalues: replace by a canonical basis.
    tol = _EIG_TOL * max(1.0, float(abs(w[-1])))
    breaks = np.flatnonzero(np.diff(w) > tol) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [n]])
    for a, b in zip(starts, ends, strict=True):
        if b - a > 1:
            U[:, a:b] = _canonical_eigenspace(U[:, a:b])
            w[a:b] = w[a:b].mean()
    return w, _fix_signs(U)


def laplacian_basis(L) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic eigendecomposition of a (small) graph Laplacian.

    Parameters
    ----------
    L : (n, n) array or sparse matrix, symmetric

    Returns
    -------
    eigenvalues : (n,) float64, ascending
    U : (n, n) float64, orthonormal columns, canonical inside repeated eigenvalues, signs fixed.
    """
    Ld = L.toarray() if sp.issparse(L) else np.asarray(L, dtype=np.float64)
    with single_thread():
        return _eigenbasis(Ld)


def default_workers() -> int:
    """Threads used to build bases: the usable cores, at most 4 (LAPACK releases the GIL)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def _segment_key(vertices: np.ndarray, edges: np.ndarray) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    h.update(np.int64(vertices.shape[0]).tobytes())
    h.update(np.ascontiguousarray(vertices, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(edges, dtype=np.int64).tobytes())
    return h.digest()


def segment_graphs(
    faces: np.ndarray,
    labels: np.ndarray,
    *,
    max_vertices: int = MAX_DENSE_VERTICES,
    edges: np.ndarray | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The sub-graph of every segment: ``(vertices (n,) int64 sorted, local edges (e, 2) int64)``.

    Validates ``labels`` (see :func:`segment_bases`) and returns one pair per label, ordered by label.
    """
    labels = np.asarray(labels)
    if labels.ndim != 1 or labels.size == 0:
        raise ParameterError(f"labels must be a non-empty 1-D array, got shape {labels.shape}")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ParameterError(f"labels must be integers, got {labels.dtype}")
    labels = labels.astype(np.int64)
    K = int(labels.max()) + 1
    if labels.min() < 0:
        raise ParameterError("labels must be >= 0")
    counts = np.bincount(labels, minlength=K)
    if (counts == 0).any():
        raise ParameterError(f"segment label {int(np.flatnonzero(counts == 0)[0])} has no vertex")
    if counts.max() > max_vertices:
        raise ParameterError(
            f"segment {int(np.argmax(counts))} has {int(counts.max())} vertices, more than "
            f"max_vertices={max_vertices} (split large segments first)"
        )
    N = labels.shape[0]
    E = mesh_edges(faces) if edges is None else np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if E.size and E.max() >= N:
        raise ParameterError(f"faces index vertex {int(E.max())} but labels has only {N} entries")
    # local index of every vertex inside its segment (vertices sorted inside each label)
    order = np.argsort(labels, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])
    local = np.empty(N, dtype=np.int64)
    local[order] = np.arange(N) - starts[labels[order]]
    # intra-segment edges grouped by label
    Ei = E[labels[E[:, 0]] == labels[E[:, 1]]]
    elab = labels[Ei[:, 0]]
    eorder = np.argsort(elab, kind="stable")
    Ei, elab = Ei[eorder], elab[eorder]
    estarts = np.searchsorted(elab, np.arange(K + 1))
    return [
        (order[starts[k] : starts[k + 1]].copy(), local[Ei[estarts[k] : estarts[k + 1]]]) for k in range(K)
    ]


class BasisCache:
    """Segment bases by content (a digest of the segment's vertices and edges), up to ``max_bytes``.

    Create one and pass it (``cache=``) to the calls that may share bases: the encoder and the decode
    that checks the file it wrote (``pipeline`` does, through a ``codec.CodecCache``), a player decoding
    several frame ranges of one file. Nothing else in the process keeps bases between calls (the disk store,
    :mod:`~meshlab_motion.basis_store`, holds bit-identical copies), so a result never depends on what
    the process did before; an entry is a deterministic function of its key, so reusing it changes no
    bit. When the bases held pass ``max_bytes`` (their ``U`` matrices), the oldest go first.

    Parameters
    ----------
    max_bytes : int, optional
        Bytes of basis matrices kept (default ``DEFAULT_CACHE_BYTES``; 0 keeps only the newest basis).
    """

    def __init__(self, max_bytes: int | None = None):
        if max_bytes is not None:
            max_bytes = check_integer(max_bytes, "max_bytes", min_val=0)
        self.max_bytes = DEFAULT_CACHE_BYTES if max_bytes is None else max_bytes
        self._bases: dict[bytes, SegmentBasis] = {}
        self.nbytes = 0

    def __len__(self) -> int:
        return len(self._bases)

    def __contains__(self, key: bytes) -> bool:
        return key in self._bases

    def __getitem__(self, key: bytes) -> SegmentBasis:
        return self._bases[key]

    def __setitem__(self, key: bytes, basis: SegmentBasis) -> None:
        if key in self._bases:
            return
        self._bases[key] = basis
        self.nbytes += basis.U.nbytes
        while self.nbytes > self.max_bytes and len(self._bases) > 1:
            old = self._bases.pop(next(iter(self._bases)))
            self.nbytes -= old.U.nbytes


#: Bytes of basis matrices a :class:`BasisCache` keeps by default (a 50,000-vertex mesh in segments of
#: 1000 vertices: about 400 MB).
DEFAULT_CACHE_BYTES = 512 * 2**20


def build_bases(
    graphs: list[tuple[np.ndarray, np.ndarray]],
    *,
    cache: BasisCache | dict | None = None,
    workers: int | None = None,
    store: BasisStore | str | None = "environment",
) -> list[SegmentBasis]:
    """Bases of many segment graphs; identical graphs are decomposed once.

    Parameters
    ----------
    graphs : list of (vertices (n,) int64, local edges (e, 2) int64)
        As returned by :func:`segment_graphs` (possibly concatenated over several labellings).
    cache : BasisCache or dict, optional
        Bases already built (and where the new ones go), by digest of vertices and edges.
    workers : int, optional
        Threads decomposing segments in parallel (default :func:`default_workers`). Every ``eigh``
        runs with single-threaded BLAS, so the result is bit-identical for any ``workers``.
    store : BasisStore, "environment" or None
        Bases kept on disk between processes (:mod:`~meshlab_motion.basis_store`): read instead of
        decomposed when present, written when built (segments of at least ``STORE_MIN_VERTICES``).
        ``"environment"`` (default): the store ``MESHLAB_MOTION_CACHE`` names, the user's cache
        folder unless it says ``off``. A stored basis is bit-identical to a rebuilt one on the same
        machine, so the result does not depend on it.

    Returns
    -------
    list of SegmentBasis, one per graph, in order.
    """
    keys = [_segment_key(v, e) for v, e in graphs]
    have = {k: cache[k] for k in set(keys) if cache is not None and k in cache}
    todo: dict[bytes, int] = {}
    for i, key in enumerate(keys):
        if key not in have and key not in todo:
            todo[key] = i

    disk = BasisStore.from_environment() if store == "environment" else store

    def one(i: int) -> SegmentBasis:
        verts, e_loc = graphs[i]
        n = verts.shape[0]
        found = disk.get(keys[i], n) if disk is not None and n > 1 else None
        if found is None:
            w, U = _eigenbasis(laplacian(n, e_loc).toarray())
            if disk is not None and n >= STORE_MIN_VERTICES:
                disk.put(keys[i], w, U)
        else:
            w, U = found
        verts = np.array(verts, dtype=np.int64)
        for arr in (verts, U, w):
            arr.setflags(write=False)
        return SegmentBasis(vertices=verts, U=U, eigenvalues=w)

    idx = list(todo.values())
    n_workers = default_workers() if workers is None else max(1, int(workers))
    with single_thread():
        if n_workers > 1 and len(idx) >= 4:
            # biggest first, so the threads finish together
            idx.sort(key=lambda i: -graphs[i][0].shape[0])
            with ThreadPoolExecutor(max_workers=n_workers) as ex:
                built = dict(zip(idx, ex.map(one, idx), strict=True))
        else:
            built = {i: one(i) for i in idx}
    for key, i in todo.items():
        have[key] = built[i]
        if cache is not None:
            cache[key] = built[i]
    return [have[k] for k in keys]


def labelling_bases(
    faces: np.ndarray, labellings: list, *, cache: BasisCache | dict | None = None, workers: int | None = None
) -> list[list[SegmentBasis]]:
    """The bases of every segment of several labellings of one mesh (the one basis builder of the method,
    the encoder and the decoder); a segment found in several labellings is decomposed once.

    Parameters
    ----------
    faces : (M, 3) int array
    labellings : list of (N,) int arrays
        One segment label per vertex, per labelling (e.g. per temporal cluster).
    cache, workers
        As :func:`build_bases`.

    Returns
    -------
    list (per labelling) of list (per segment, by label) of SegmentBasis
    """
    edges = mesh_edges(faces)
    graphs = [segment_graphs(faces, lab, edges=edges) for lab in labellings]
    flat = build_bases([g for gs in graphs for g in gs], cache=cache, workers=workers)
    out, pos = [], 0
    for gs in graphs:
        out.append(flat[pos : pos + len(gs)])
        pos += len(gs)
    return out


#: Smallest segment whose basis goes to the disk store: below it a decomposition costs less than
#: reading the file (a 100-vertex ``eigh`` takes ~1 ms).
STORE_MIN_VERTICES = 128


def segment_bases(
    faces: np.ndarray,
    labels: np.ndarray,
    *,
    cache: BasisCache | dict | None = None,
    max_vertices: int = MAX_DENSE_VERTICES,
    edges: np.ndarray | None = None,
    workers: int | None = None,
    store: BasisStore | str | None = "environment",
) -> list[SegmentBasis]:
    """The GFT basis of every segment of a labelling.

    Parameters
    ----------
    faces : (M, 3) int array
        Mesh triangles (0-based).
    labels : (N,) int array
        Segment label of every vertex, ``0..K-1`` (every label used). Vertices that are in no face are
        isolated nodes of their segment's graph and still get basis vectors.
    cache : BasisCache or dict, optional
        Shared between calls (e.g. across temporal clusters) so a segment with the same vertex set and
        edges is decomposed once. Keys are digests of the vertex set and its edges.
    max_vertices : int
        Largest segment decomposed densely; a larger one raises ``ParameterError``.
    edges : (E, 2) int array, optional
        ``mesh_edges(faces)`` if already computed.
    workers : int, optional
        Threads (see :func:`build_bases`); the result does not depend on it.
    store : BasisStore, "environment" or None
        Bases on disk (see :func:`build_bases`).

    Returns
    -------
    list of SegmentBasis
        One per label, ordered by label.
    """
    graphs = segment_graphs(faces, labels, max_vertices=max_vertices, edges=edges)
    return build_bases(graphs, cache=cache, workers=workers, store=store)


#: Edge lengths below this fraction of the median edge length count as this fraction in
#: :func:`geometric_bases` (coincident vertices would otherwise give unbounded weights).
MIN_EDGE_FRACTION = 1e-3
#: Significant bits the weights of :func:`edge_length_laplacian` are rounded to (a weight within
#: float noise of a rounding boundary is the only way two machines can build different matrices: about
#: 1e-8 per edge for positions 1e-14 apart).
WEIGHT_BITS = 8


def edge_length_laplacian(n: int, edges: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Dense Laplacian ``L = D - W`` of a graph with weights ``w_ij = 1 / |p_i - p_j|``.

    Parameters
    ----------
    n : int
    edges : (E, 2) int array
        Unique undirected edges, 0-based local indices.
    positions : (n, 3) float array
        Node positions; lengths below ``MIN_EDGE_FRACTION`` of the median count as that fraction, and
        the weights are rounded to ``WEIGHT_BITS`` significant bits.

    Returns
    -------
    (n, n) float64 array, symmetric, rows summing to 0
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    L = np.zeros((n, n))
    if edges.shape[0] == 0:
        return L
    d = positions[edges[:, 0]] - positions[edges[:, 1]]
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    floor = MIN_EDGE_FRACTION * float(np.median(length))
    w = 1.0 / np.maximum(length, floor if floor > 0 else 1.0)
    # weights rounded to WEIGHT_BITS significant bits: positions that went through another machine's
    # float path (~1e-14 apart) give the same matrix, so the eigenvectors differ only as LAPACK's do
    return _weighted_laplacian(L, edges[:, 0], edges[:, 1], _rounded_weights(w))


def _weighted_laplacian(L: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``L`` (zeros, ``(n, n)``) with ``-w`` at the edges ``(a, b)`` both ways and the rows' sums negated
    on the diagonal: the Laplacian of those edge weights."""
    L[a, b] = -w
    L[b, a] = -w
    L[np.arange(L.shape[0]), np.arange(L.shape[0])] = -L.sum(axis=1)
    return L


def _rounded_weights(w: np.ndarray) -> np.ndarray:
    """``w`` rounded to ``WEIGHT_BITS`` significant bits (sign kept)."""
    m, e = np.frexp(w)
    return np.ldexp(np.round(m * 2.0**WEIGHT_BITS) / 2.0**WEIGHT_BITS, e)


#: Triangles whose doubled area is below this fraction of the median count as this fraction in
#: :func:`cotangent_laplacian` (a sliver's cotangents would otherwise be unbounded).
MIN_AREA_FRACTION = 1e-3


def cotangent_laplacian(n: int, triangles: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Dense cotangent Laplacian ``L = D - W`` of a triangle mesh, ``w_ij = (cot a_ij + cot b_ij) / 2``
    over the angles opposite edge ``ij`` (the discrete Laplace-Beltrami operator without the mass
    matrix; obtuse angles give negative weights, the matrix stays symmetric).

    Parameters
    ----------
    n : int
    triangles : (M, 3) int array
        0-based local indices.
    positions : (n, 3) float array
        Node positions; doubled areas below ``MIN_AREA_FRACTION`` of the median count as that fraction,
        and every triangle's half cotangents and every edge's weight are rounded to ``WEIGHT_BITS``
        significant bits (as :func:`edge_length_laplacian`'s).

    Returns
    -------
    (n, n) float64 array, symmetric, rows summing to 0
    """
    T = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    L = np.zeros((n, n))
    if T.shape[0] == 0:
        return L
    P = np.asarray(positions, dtype=np.float64)
    doubled = np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
    floor = MIN_AREA_FRACTION * float(np.median(doubled))
    doubled = np.maximum(doubled, floor if floor > 0 else 1.0)
    rows, cols, vals = [], [], []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):  # edge (a, b), the angle at c
        u, v = P[T[:, a]] - P[T[:, c]], P[T[:, b]] - P[T[:, c]]
        rows.append(T[:, a])
        cols.append(T[:, b])
        vals.append(_rounded_weights(0.5 * np.einsum("ij,ij->i", u, v) / doubled))
    i, j, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    keep = lo != hi
    lo, hi, w = lo[keep], hi[keep], w[keep]
    key = lo * n + hi
    order = np.lexsort((w, key))  # a fixed summation order per edge
    key, w = key[order], w[order]
    edges, first = np.unique(key, return_index=True)
    total = _rounded_weights(np.add.reduceat(w, first)) if w.size else w
    return _weighted_laplacian(L, edges // n, edges % n, total)


#: The Laplacians :func:`geometric_bases` builds (the SHAPES section's, ``FLAG_SHAPES_COTANGENT``).
LAPLACIANS = ("edge-length", "cotangent")


def geometric_bases(
    faces: np.ndarray,
    bases: list[SegmentBasis],
    positions: np.ndarray,
    *,
    workers: int | None = None,
    store: BasisStore | str | None = "environment",
    laplacian: str = "edge-length",
) -> list[SegmentBasis]:
    """The bases of the same segments for the Laplacian weighted by inverse edge lengths of ``positions``.

    On an irregular mesh the combinatorial Laplacian's low frequencies are not smooth in space; the
    weights ``1 / |p_i - p_j|`` of a shape close to the coded one make them so (format version 4's
    ``codec.bitstream.GEOMETRY_EDGE_LENGTH``: the basis of a fragment's KLT rows after the first, built
    from the decoded first row). Deterministic as :func:`laplacian_basis` (single-threaded BLAS,
    canonical repeated eigenspaces, fixed signs): the decoder rebuilds it from the same positions.

    Parameters
    ----------
    faces : (M, 3) int array
    bases : list of SegmentBasis
        The segments (their ``vertices``), e.g. :func:`segment_bases`' result.
    positions : (N, 3) float array
    workers : int, optional
        Threads (default :func:`default_workers`); the result does not depend on it.
    laplacian : {"edge-length", "cotangent"}
        :func:`edge_length_laplacian` of the segment's edges, or :func:`cotangent_laplacian` of its
        triangles (those with every corner in the segment).
    store : BasisStore, "environment" or None
        As :func:`build_bases`, keyed by the segment's vertices, edges and (rounded) weights: the
        decode of a file this machine coded or decoded before reads its bases instead of decomposing.

    Returns
    -------
    list of SegmentBasis, one per segment of ``bases``, same vertices
    """
    if laplacian not in LAPLACIANS:
        raise ParameterError(f"laplacian must be one of {LAPLACIANS}, got {laplacian!r}")
    positions = np.asarray(positions, dtype=np.float64)
    N = positions.shape[0]
    E = mesh_edges(faces)
    seg = np.full(N, -1, dtype=np.int64)
    local = np.zeros(N, dtype=np.int64)
    for k, b in enumerate(bases):
        seg[b.vertices] = k
        local[b.vertices] = np.arange(b.size)
    inside = (seg[E[:, 0]] == seg[E[:, 1]]) & (seg[E[:, 0]] >= 0) if E.size else np.zeros(0, dtype=bool)
    Ei = E[inside]
    elab = seg[Ei[:, 0]]
    order = np.argsort(elab, kind="stable")
    Ei, elab = Ei[order], elab[order]
    starts = np.searchsorted(elab, np.arange(len(bases) + 1))
    if laplacian == "cotangent":
        T = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        st = seg[T]
        inside_t = (st[:, 0] >= 0) & (st[:, 0] == st[:, 1]) & (st[:, 0] == st[:, 2])
        Ti = T[inside_t]
        tlab = seg[Ti[:, 0]] if Ti.size else np.zeros(0, dtype=np.int64)
        torder = np.argsort(tlab, kind="stable")
        Ti, tlab = Ti[torder], tlab[torder]
        tstarts = np.searchsorted(tlab, np.arange(len(bases) + 1))

    disk = BasisStore.from_environment() if store == "environment" else store

    def one(k: int) -> SegmentBasis:
        b = bases[k]
        e = local[Ei[starts[k] : starts[k + 1]]]
        if laplacian == "cotangent":
            L = cotangent_laplacian(b.size, local[Ti[tstarts[k] : tstarts[k + 1]]], positions[b.vertices])
        else:
            L = edge_length_laplacian(b.size, e, positions[b.vertices])
        h = hashlib.blake2b(laplacian.encode(), digest_size=20)
        for a in (b.vertices, e, L[e[:, 0], e[:, 1]] if e.size else np.zeros(0)):
            h.update(np.ascontiguousarray(a).tobytes())
        key = h.digest()
        found = disk.get(key, b.size) if disk is not None and b.size >= STORE_MIN_VERTICES else None
        if found is None:
            w, U = _eigenbasis(L)
            if disk is not None and b.size >= STORE_MIN_VERTICES:
                disk.put(key, w, U)
        else:
            w, U = found
        for arr in (U, w):
            arr.setflags(write=False)
        return SegmentBasis(vertices=b.vertices, U=U, eigenvalues=w)

    n_workers = default_workers() if workers is None else max(1, int(workers))
    with single_thread():  # every eigh on one BLAS thread: the same bits for any number of workers
        if n_workers > 1 and len(bases) >= 2:
            order = sorted(range(len(bases)), key=lambda k: -bases[k].size)  # biggest first
            with ThreadPoolExecutor(max_workers=n_workers) as ex:
                built = dict(zip(order, ex.map(one, order), strict=True))
            return [built[k] for k in range(len(bases))]
        return [one(k) for k in range(len(bases))]


def forward(X: np.ndarray, bases: list[SegmentBasis]) -> list[np.ndarray]:
    """GFT coefficients of every segment.

    Parameters
    ----------
    X : (F, N, 3) float array
        Vertex positions of the frames of one temporal cluster.
    bases : list of SegmentBasis
        Covering the N vertices (as returned by :func:`segment_bases`).

    Returns
    -------
    list of (F, n_k, 3) float64 arrays
        ``coeffs[k][f, :, a] = U_k.T @ X[f, vertices_k, a]``.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise ParameterError(f"X must have shape (F, N, 3), got {X.shape}")
    F = X.shape[0]
    Xt = np.ascontiguousarray(X.transpose(1, 0, 2)).reshape(X.shape[1], F * 3)  # (N, F*3)
    out = []
    with single_thread():
        for b in bases:
            c = b.U.T @ Xt[b.vertices]  # (n, F*3)
            out.append(np.ascontiguousarray(c.reshape(b.size, F, 3).transpose(1, 0, 2)))
    return out


def inverse(coeffs: list[np.ndarray], bases: list[SegmentBasis], n_vertices: int) -> np.ndarray:
    """Positions from GFT coefficients (the inverse of :func:`forward`).

    Parameters
    ----------
    coeffs : list of (F, n_k, 3) float arrays
    bases : list of SegmentBasis
    n_vertices : int
        N, the vertex count of the mesh.

    Returns
    -------
    (F, N, 3) float64 array
        Vertices covered by no basis are 0.
    """
    if len(coeffs) != len(bases):
        raise ParameterError(f"{len(coeffs)} coefficient blocks for {len(bases)} bases")
    if not coeffs:
        raise ParameterError("no coefficient blocks")
    F = int(np.asarray(coeffs[0]).shape[0])
    out = np.zeros((int(n_vertices), F * 3), dtype=np.float64)  # vertex-major while filling
    for c, b in zip(coeffs, bases, strict=True):
        c = np.asarray(c, dtype=np.float64)
        if c.shape != (F, b.size, 3):
            raise ParameterError(f"coefficient block of shape {c.shape}, expected {(F, b.size, 3)}")
        with single_thread():
            out[b.vertices] = b.U @ c.transpose(1, 0, 2).reshape(b.size, F * 3)
    return np.ascontiguousarray(out.reshape(int(n_vertices), F, 3).transpose(1, 0, 2))
