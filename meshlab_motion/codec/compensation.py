"""Per-part rigid motion compensation (format version 5: ``SECTION_MOTION`` = 12, header flag
``FLAG_MOTION`` = 2; docs/bitstream.md "Version 5: motion compensation", docs/codec.md).

The vertices are split into ``P`` *parts* that move nearly rigidly (k-means on their trajectories,
seeded). Every part has, per frame, a rotation and a translation (fitted by Kabsch from the first
frame, quantized); a vertex's transform is the blend of its parts' transforms with *weights* the
decoder derives from the part labels and the connectivity (the one-hot labels smoothed ``smoothing``
times over the mesh: a seam costs no high frequency). The encoder codes, instead of the frames ``X``,
``Y = L^-1 (X - b)`` (``L``, ``b``: each vertex's blended linear part and shift), which is nearly
static where the model fits; the decoder rebuilds ``X = L Y + b`` from the decoded ``Y``. The
quantized parameters are what both sides use, so their precision moves no error into the file: only
how static ``Y`` is. ``L`` is a blend of rotations (a contraction), so an error of ``Y`` is at most
as large in ``X``.

Everything of the model is in the MOTION section (shared, before the fragments): labels, smoothing,
steps, every frame's integers. A fragment is decoded from the shared sections and its own bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from ..errors import BitstreamError
from ..gft import single_thread
from .entropy import (
    decode_uints,
    encode_uints,
    read_blob,
    read_uvarints,
    unzigzag,
    write_blob,
    write_uvarints,
    zigzag,
)
from .records import decode_segmentations, encode_segmentations

#: Coding of the MOTION section's model (its first byte).
MOTION_RIGID_BLEND = 0
#: k-means parts before the split into connected pieces and the merge (robot-arm, tuning set, first 128
#: frames: 8 -> 7 parts, 0.60 of the file without motion at KG 0.2 %; 16 -> 8 parts, 0.68); the
#: smoothing passes of the weights (the sample creature: none 1.39 x the file without, 16 1.07 x).
MOTION_PARTS = 8
MOTION_SMOOTHING = 16
#: Quantization of the parameters where the rate target gives no error scale (``target_bpvf``):
#: translations in units of ``MOTION_SHIFT_PRECISION`` x the first frame's bounding-box diagonal
#: (``encode.motion_shift_step`` otherwise).
MOTION_SHIFT_PRECISION = 2.0**-10
MOTION_MAX_PARTS = 255
#: Blend weights below this are 0 (a vertex then blends about 2.4 parts instead of 5.5 on cow with 9
#: parts: the decoder's blend costs in proportion).
MOTION_WEIGHT_FLOOR = 1e-3
#: Parts whose union moves rigidly within this fraction of the diagonal (RMS) are merged.
MOTION_MERGE_TOLERANCE = 1e-4
_STEPS = struct.Struct("<dd")


@dataclass(frozen=True, eq=False)
class MotionModel:
    """A file's motion model: ``labels (N,) int64`` (part of every vertex), ``q (F, P, 6) int64`` (per
    frame and part: rotation vector then translation, in units of ``rot_step`` / ``shift_step``),
    ``smoothing`` (passes of the weights). ``weights (N, P)`` and the transforms are derived."""

    labels: np.ndarray
    q: np.ndarray
    rot_step: float
    shift_step: float
    smoothing: int
    faces: np.ndarray = field(repr=False)
    #: the encoder's measured ratio of a coded error once the motion is put back to that error (at
    #: most 1: blends of rotations shrink it; ``encode.measured_contraction``); not in the file
    contraction: float = 1.0

    @property
    def n_parts(self) -> int:
        return int(self.q.shape[1])

    def weights(self) -> np.ndarray:
        w = self.__dict__.get("_weights")
        if w is None:
            w = part_weights(self.labels, self.faces, self.n_parts, self.smoothing)
            object.__setattr__(self, "_weights", w)
        return w

    def sparse_weights(self):
        """:meth:`weights` as a CSR matrix (most vertices weigh one part or two)."""
        ws = self.__dict__.get("_sparse_weights")
        if ws is None:
            ws = sp.csr_matrix(self.weights())
            object.__setattr__(self, "_sparse_weights", ws)
        return ws

    def transforms(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``R (T, P, 3, 3)``, ``t (T, P, 3)`` of the file's frames ``frames``."""
        q = self.q[np.asarray(frames, dtype=np.int64)]
        return rotation_matrices(q[..., :3] * self.rot_step), q[..., 3:] * self.shift_step


def part_weights(labels: np.ndarray, faces: np.ndarray, n_parts: int, smoothing: int) -> np.ndarray:
    """Blend weights ``(N, P)`` float64 of part ``labels (N,)``: the one-hot labels averaged
    ``smoothing`` times with the mean of their mesh neighbours (``w <- (w + A w / deg) / 2``), rows
    divided by their sums, weights under ``MOTION_WEIGHT_FLOOR`` set to 0 and the rows divided by their
    sums again. Encoder and decoder compute them identically from the labels and the faces."""
    N = labels.shape[0]
    W = np.zeros((N, n_parts))
    W[np.arange(N), labels] = 1.0
    if smoothing <= 0:
        return W
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    A = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(N, N))
    A.sum_duplicates()
    A.data[:] = 1.0
    A.sort_indices()
    deg = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1.0)
    for _ in range(int(smoothing)):
        W = 0.5 * W + 0.5 * (A @ W) / deg[:, None]
    W = W / W.sum(axis=1, keepdims=True)
    W[W < MOTION_WEIGHT_FLOOR] = 0.0  # a row keeps its largest weight (>= 1 / P)
    return W / W.sum(axis=1, keepdims=True)


def rotation_matrices(rv: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices ``(..., 3, 3)`` of rotation vectors ``rv (..., 3)`` (radians)."""
    th = np.sqrt(np.einsum("...i,...i->...", rv, rv))
    small = th < 1e-12
    k = rv / np.where(small, 1.0, th)[..., None]
    K = np.zeros((*rv.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    s, c = np.sin(th)[..., None, None], (1.0 - np.cos(th))[..., None, None]
    return np.eye(3) + s * K + c * (K @ K)


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of rotation matrices ``R (..., 3, 3)`` (angles in [0, pi])."""
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(tr)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(th)
    scale = np.where(s > 1e-9, th / (2.0 * np.where(s > 1e-9, s, 1.0)), 0.5)
    out = v * scale[..., None]
    near_pi = th > np.pi - 1e-6  # axis from the symmetric part
    if near_pi.any():
        B = (R[near_pi] + np.swapaxes(R[near_pi], -1, -2)) / 2.0 - np.eye(3) * tr[near_pi][:, None, None]
        ax = B[np.arange(B.shape[0]), np.argmax(np.abs(np.diagonal(B, axis1=1, axis2=2)), axis=1)]
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        out[near_pi] = ax * th[near_pi][:, None]
    return out


def kmeans_labels(feat: np.ndarray, k: int, random_state: int = 0, iterations: int = 30) -> np.ndarray:
    """Labels ``(n,) int64`` of Lloyd's k-means on rows ``feat (n, d)`` from a seeded k-means++ start
    (numpy only: importing scikit-learn costs the codec seconds; the encoder alone runs it, the labels
    are sent)."""
    rng = np.random.default_rng(random_state)
    n = feat.shape[0]
    k = int(min(k, n))
    sq = np.einsum("ij,ij->i", feat, feat)
    centres = [feat[int(rng.integers(n))]]
    d2 = np.maximum(sq - 2 * feat @ centres[0] + centres[0] @ centres[0], 0.0)
    for _ in range(1, k):
        total = d2.sum()
        i = int(rng.choice(n, p=d2 / total)) if total > 0 else int(rng.integers(n))
        centres.append(feat[i])
        d2 = np.minimum(d2, np.maximum(sq - 2 * feat @ feat[i] + feat[i] @ feat[i], 0.0))
    C = np.array(centres)
    lab = np.zeros(n, dtype=np.int64)
    for it in range(iterations):
        dist = sq[:, None] - 2 * feat @ C.T + np.einsum("ij,ij->i", C, C)[None, :]
        new = np.argmin(dist, axis=1)
        if it and np.array_equal(new, lab):
            break
        lab = new
        counts = np.bincount(lab, minlength=k)
        sums = sp.csr_matrix((np.ones(n), (lab, np.arange(n))), shape=(k, n)) @ feat
        live = counts > 0
        C[live] = sums[live] / counts[live, None]
    return lab


def motion_parts(sample: np.ndarray, n_parts: int, random_state: int = 0) -> np.ndarray:
    """Part labels ``(N,) int64`` of the vertices from frames ``sample (S, N, 3)`` (first frame first):
    k-means (:func:`kmeans_labels`, seeded) on each vertex's displacement from the first frame plus
    half its position, the labels renumbered by first vertex (no empty part)."""
    S, N, _ = sample.shape
    feat = np.concatenate([(sample - sample[:1]).transpose(1, 0, 2).reshape(N, -1), 0.5 * sample[0]], 1)
    k = int(min(n_parts, N, MOTION_MAX_PARTS))
    return first_vertex_order(kmeans_labels(feat, k, random_state))


def fit_parts(reference: np.ndarray, frames: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Float parameters ``(T, P, 6)`` (rotation vector, translation) of every part's rigid motion
    from ``reference (N, 3)`` to ``frames (T, N, 3)`` (Kabsch, least squares over the part)."""
    T = frames.shape[0]
    P = int(labels.max()) + 1
    out = np.zeros((T, P, 6))
    for p in range(P):
        v = np.flatnonzero(labels == p)
        A, B = reference[v], frames[:, v]
        ca, cb = A.mean(0), B.mean(1)
        H = np.einsum("ni,fnj->fij", A - ca, B - cb[:, None])
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(U @ Vt))
        D = np.ones((T, 3))
        D[:, 2] = np.where(d == 0, 1.0, d)
        R = np.einsum("fji,fj,fkj->fik", Vt, D, U)
        out[:, p, :3] = rotation_vectors(R)
        out[:, p, 3:] = cb - np.einsum("fij,j->fi", R, ca)
    return out


def quantize_parts(params: np.ndarray, rot_step: float, shift_step: float) -> np.ndarray:
    """Integers ``(T, P, 6)`` of float parameters ``(T, P, 6)``."""
    steps = np.array([rot_step] * 3 + [shift_step] * 3)
    return np.round(params / steps).astype(np.int64)


def _vertex_transforms(model: MotionModel, frames: np.ndarray):
    """Every vertex's blended linear part ``L (T, N, 3, 3)`` and shift ``b (T, N, 3)`` at ``frames``:
    one sparse product of the weights with the parts' ``(R, t)``."""
    R, t = model.transforms(frames)
    T, P = R.shape[:2]
    N = model.labels.shape[0]
    Rt = np.concatenate([R.reshape(T, P, 9), t], axis=2).transpose(1, 0, 2).reshape(P, T * 12)
    Lb = (model.sparse_weights() @ Rt).reshape(N, T, 12).transpose(1, 0, 2)
    return Lb[..., :9].reshape(T, N, 3, 3), Lb[..., 9:]


#: Frames whose per-vertex transforms are built at once (memory: 96 bytes x vertices per frame).
_CHUNK = 16


def apply_motion(Y: np.ndarray, model: MotionModel, frames: np.ndarray) -> np.ndarray:
    """``X_f(v) = sum_p W[v, p] (R_pf Y_f(v) + t_pf)`` of coded frames ``Y (T, N, 3)`` at the file's
    frames ``frames (T,)`` (as ``L Y + b``, :func:`_vertex_transforms`, ``_CHUNK`` frames at a time)."""
    frames = np.asarray(frames, dtype=np.int64)
    X = np.empty_like(Y)
    for a in range(0, frames.size, _CHUNK):
        L, b = _vertex_transforms(model, frames[a : a + _CHUNK])
        X[a : a + _CHUNK] = np.einsum("tnij,tnj->tni", L, Y[a : a + _CHUNK]) + b
    return X


def linear_motion(D: np.ndarray, model: MotionModel, frames: np.ndarray) -> np.ndarray:
    """``L D``: differences ``D (T, N, 3)`` of coded frames at ``frames (T,)`` as they come out once
    the motion is put back (the shifts cancel): a coding error as the input sees it, at most as large
    (the linear parts are blends of rotations)."""
    frames = np.asarray(frames, dtype=np.int64)
    out = np.empty_like(D)
    for a in range(0, frames.size, _CHUNK):
        L, _ = _vertex_transforms(model, frames[a : a + _CHUNK])
        out[a : a + _CHUNK] = np.einsum("tnij,tnj->tni", L, D[a : a + _CHUNK])
    return out


#: ``|det L|`` at or under which :func:`solve3` takes the least-squares solution.
SINGULAR_DET = 1e-12


def solve3(L: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``L^-1 r`` of 3 x 3 matrices ``L (..., 3, 3)`` and vectors ``r (..., 3)`` by the adjugate
    (``np.linalg.solve`` calls LAPACK once per matrix: 2.3x slower on 16 x 50k blended rotations, the
    two within 4e-15 there). The encoder's only solve: the decoder puts the motion back as ``L Y + b``.
    A (near) singular ``L`` -- ``|det L| <= SINGULAR_DET``: two parts' rotations about half a turn
    apart, blended about half and half -- gets the least-squares solution of least norm
    (``np.linalg.pinv``, singular values under 1e-9 of the largest dropped) instead of values of the
    order of ``1 / det``: its vertex then decodes to the part of ``r`` that ``L`` reaches, an error the rate
    control sees. The blends' entries are at most 1 in size, so the bound is absolute."""
    (a, b, c), (d, e, f), (g, h, i) = np.moveaxis(L, (-2, -1), (0, 1))
    x, y, z = np.moveaxis(r, -1, 0)
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    bad = ~(np.abs(det) > SINGULAR_DET)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = 1.0 / det
        out = np.empty_like(r)
        out[..., 0] = (A * x + (c * h - b * i) * y + (b * f - c * e) * z) * inv_det
        out[..., 1] = (B * x + (a * i - c * g) * y + (c * d - a * f) * z) * inv_det
        out[..., 2] = (C * x + (b * g - a * h) * y + (a * e - b * d) * z) * inv_det
    if bad.any():
        out[bad] = np.einsum("nij,nj->ni", np.linalg.pinv(L[bad], rcond=1e-9), r[bad])
    return out


def remove_motion(X: np.ndarray, model: MotionModel, frames: np.ndarray) -> np.ndarray:
    """``Y = L^-1 (X - b)`` (what the encoder codes) of frames ``X (T, N, 3)`` at ``frames (T,)``."""
    frames = np.asarray(frames, dtype=np.int64)
    Y = np.empty_like(X)
    for a in range(0, frames.size, _CHUNK):
        L, b = _vertex_transforms(model, frames[a : a + _CHUNK])
        Y[a : a + _CHUNK] = solve3(L, X[a : a + _CHUNK] - b)
    return Y


def first_vertex_order(labels: np.ndarray) -> np.ndarray:
    """``labels`` renumbered 0.. in the order of their first vertex (no gap)."""
    uniq, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(uniq.size, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(uniq.size)
    return rank[inv.ravel()]


def connected_parts(labels: np.ndarray, faces: np.ndarray, min_size: int) -> np.ndarray:
    """Every label split into its connected pieces on the mesh (a label's pieces may move apart: a
    robot's links); pieces under ``min_size`` vertices go back to their label's largest piece."""
    N = labels.shape[0]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[labels[e[:, 0]] == labels[e[:, 1]]]
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(N, N))
    _, comp = csgraph.connected_components(A, directed=False)
    sizes = np.bincount(comp)
    C = sizes.size
    comp_label = np.zeros(C, dtype=np.int64)
    comp_label[comp] = labels
    order = np.lexsort((-sizes, comp_label))  # by label, largest piece first
    biggest = np.zeros(int(labels.max()) + 1, dtype=np.int64)
    biggest[comp_label[order[::-1]]] = order[::-1]  # the last write per label is its largest piece
    target = np.where(sizes >= min_size, np.arange(C), biggest[comp_label])
    return first_vertex_order(target[comp])


def fit_motion(source, n_parts: int, smoothing: int = MOTION_SMOOTHING, faces=None, random_state: int = 0,
               shift_step: float | None = None, block: int = 64, visit=None) -> MotionModel:
    """The motion model of ``source`` (a ``FrameSource``: frames read ``block`` at a time): ``n_parts``
    k-means parts from up to 40 frames spread over the sequence (:func:`motion_parts`), split into
    connected pieces (:func:`connected_parts`, pieces of at least 1 % of the vertices) and the pieces
    that move as one merged again (:func:`merge_parts`, within 1e-4 of the diagonal); every frame's
    part motion from frame 0, translations quantized at ``shift_step`` (default
    ``MOTION_SHIFT_PRECISION`` x the first frame's diagonal), rotations at ``2 shift_step / diagonal``
    radians (a rotation's rounding moves a vertex half a diagonal from the axis as far as a
    translation's). ``visit(a, X, model)``: called with every block of frames ``X`` (from frame ``a``)
    once its motion is fitted, ``model`` final for frames ``< a + len(X)`` (one read of the frames for
    what else needs them with the model: ``encode.fitted_motion``'s KG denominators)."""
    F, N = source.n_frames, source.n_vertices
    faces = source.faces if faces is None else np.asarray(faces, dtype=np.int64)
    idx = np.unique(np.linspace(0, F - 1, min(F, 40)).astype(np.int64))
    sample = np.stack([source.frames(int(i), int(i) + 1)[0] for i in idx])
    ref = sample[0]
    diag = float(np.linalg.norm(ref.max(0) - ref.min(0))) or 1.0
    labels = motion_parts(sample, n_parts, random_state)
    labels = connected_parts(labels, faces, max(16, N // 100))
    labels = merge_parts(sample, labels, MOTION_MERGE_TOLERANCE * diag)
    shift_step = MOTION_SHIFT_PRECISION * diag if shift_step is None else float(shift_step)
    rot_step = 2.0 * shift_step / diag
    q = np.zeros((F, int(labels.max()) + 1, 6), dtype=np.int64)
    model = MotionModel(labels, q, rot_step, shift_step, int(smoothing), faces)
    for a in range(0, F, block):
        X = source.frames(a, min(a + block, F))
        q[a : a + X.shape[0]] = quantize_parts(fit_parts(ref, X, labels), rot_step, shift_step)
        if visit is not None:
            visit(a, X, model)
    return model


# ---------------------------------------------------------------------------------------------------
# the MOTION section
# ---------------------------------------------------------------------------------------------------


def _second_differences(q: np.ndarray) -> np.ndarray:
    """The inverse of :func:`_undo_second_differences` (two cumulative sums along time), whatever
    ``q[0]``: ``d[0] = q[0]``, ``d[1] = q[1] - 2 q[0]``, then ``q[k] - 2 q[k-1] + q[k-2]``. A fit from
    frame 0 has ``q[0] = 0``, where this is the plain second difference (until 2026-12-25 the encoder
    wrote ``q[1] - q[0]`` for ``d[1]``, which the decoder reads back only when ``q[0] = 0``)."""
    first = np.diff(q, axis=0, prepend=np.zeros_like(q[:1]))
    return np.diff(first, axis=0, prepend=np.zeros_like(q[:1]))


def _undo_second_differences(d: np.ndarray) -> np.ndarray:
    return np.cumsum(np.cumsum(d, axis=0), axis=0)


def encode_motion_section(model: MotionModel) -> bytes:
    """The MOTION section: ``u8 coding`` (``MOTION_RIGID_BLEND``), ``u8 smoothing``, ``varint P``,
    ``f64 rot_step``, ``f64 shift_step``, ``blob`` part labels (as the LABELS section codes one
    labelling), ``blob`` the ``F x P x 6`` integers (second differences along time, zigzag, one
    ``encode_uints`` stream per component: 3 rotation, 3 translation)."""
    F, P, _ = model.q.shape
    d = _second_differences(model.q)
    streams = b"".join(write_blob(encode_uints(zigzag(d[:, :, c].T.ravel()))) for c in range(6))
    return (
        bytes([MOTION_RIGID_BLEND, int(model.smoothing)])
        + write_uvarints([P])
        + _STEPS.pack(model.rot_step, model.shift_step)
        + write_blob(encode_segmentations([model.labels], model.faces))
        + write_blob(streams)
    )


def decode_motion_section(buf: bytes, n_vertices: int, n_frames: int, faces: np.ndarray) -> MotionModel:
    """Inverse of :func:`encode_motion_section` (BitstreamError on anything implausible)."""
    what = "motion section"
    if len(buf) < 2:
        raise BitstreamError(f"{what}: truncated ({len(buf)} bytes)")
    if buf[0] != MOTION_RIGID_BLEND:
        raise BitstreamError(f"{what}: unknown model coding {buf[0]}")
    smoothing = int(buf[1])
    (P,), pos = read_uvarints(buf, 1, 2, what=what)
    P = int(P)
    if not 1 <= P <= min(MOTION_MAX_PARTS, n_vertices):
        raise BitstreamError(f"{what}: {P} parts for {n_vertices} vertices")
    if pos + _STEPS.size > len(buf):
        raise BitstreamError(f"{what}: truncated steps")
    rot_step, shift_step = _STEPS.unpack_from(buf, pos)
    pos += _STEPS.size
    if not (0 < rot_step < 1 and 0 < shift_step < float("inf")):
        raise BitstreamError(f"{what}: implausible steps {rot_step:g}, {shift_step:g}")
    lab_buf, pos = read_blob(buf, pos, what)
    labels = decode_segmentations(lab_buf, 1, n_vertices, faces)[0]
    if int(labels.max()) + 1 != P:
        raise BitstreamError(f"{what}: labels of {int(labels.max()) + 1} parts, section says {P}")
    streams, pos = read_blob(buf, pos, what)
    if pos != len(buf):
        raise BitstreamError(f"{what}: {len(buf) - pos} trailing bytes")
    d = np.empty((n_frames, P, 6), dtype=np.int64)
    sp_ = 0
    for c in range(6):
        s, sp_ = read_blob(streams, sp_, what)
        d[:, :, c] = unzigzag(decode_uints(s, n_frames * P, what=what)).reshape(P, n_frames).T
    if sp_ != len(streams):
        raise BitstreamError(f"{what}: {len(streams) - sp_} trailing bytes of parameters")
    q = _undo_second_differences(d)
    if np.abs(q[..., :3]).max(initial=0) * rot_step > 4 * np.pi:
        raise BitstreamError(f"{what}: implausible rotation")
    faces = np.asarray(faces, dtype=np.int64)
    return MotionModel(labels, q, float(rot_step), float(shift_step), smoothing, faces)


def read_tail(record: bytes, pos: int, what: str) -> int:
    """Position after the motion block (an empty blob in version 5) of a record whose chunks end at
    ``pos``; BitstreamError when it holds anything."""
    block, end = read_blob(record, pos, f"{what} motion block")
    if block:
        raise BitstreamError(f"{what}: motion block of {len(block)} bytes (version 5 defines it empty)")
    return end


def merge_parts(sample: np.ndarray, labels: np.ndarray, tolerance: float) -> np.ndarray:
    """Parts that move as one (``sample (S, N, 3)``, first frame first): part by part (largest first),
    merged into the first group whose rigid fit over the union leaves an RMS residual at most
    ``tolerance``; labels renumbered by first vertex."""
    P = int(labels.max()) + 1
    sizes = np.bincount(labels, minlength=P)
    groups: list[list[int]] = []
    for p in np.argsort(-sizes, kind="stable"):
        for g in groups:
            v = np.flatnonzero(np.isin(labels, g + [int(p)]))
            prm = fit_parts(sample[0, v], sample[:, v], np.zeros(v.size, dtype=np.int64))
            R = rotation_matrices(prm[:, 0, :3])
            fit = np.einsum("fij,nj->fni", R, sample[0, v]) + prm[:, 0, None, 3:]
            if np.sqrt(((fit - sample[:, v]) ** 2).mean()) <= tolerance:
                g.append(int(p))
                break
        else:
            groups.append([int(p)])
    out = np.empty_like(labels)
    for k, g in enumerate(groups):
        out[np.isin(labels, g)] = k
    return first_vertex_order(out)


# ---------------------------------------------------------------------------------------------------
# the cheap test before any pilot (``encode.choose_motion``)
# ---------------------------------------------------------------------------------------------------

#: Patches of the cheap test: ``MOTION_TEST_PATCHES`` breadth-first patches of ``MOTION_TEST_PATCH``
#: vertices from seeded random vertices, each with its own GFT basis (the codec's pieces, smaller).
MOTION_TEST_PATCHES = 4
MOTION_TEST_PATCH = 256


def probe_patches(faces: np.ndarray, n_vertices: int, n_patches: int = MOTION_TEST_PATCHES,
                 size: int = MOTION_TEST_PATCH, random_state: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(vertices (n,) int64, basis (n, n) float64)]``: breadth-first patches of ``size`` vertices
    grown from ``n_patches`` seeded random vertices, each with the eigenvectors of its combinatorial
    Laplacian (a GFT basis as the codec's pieces have)."""
    N = int(n_vertices)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(N, N))
    A = ((A + A.T) > 0).astype(np.float64).tocsr()
    rng = np.random.default_rng(random_state)
    out = []
    for s in rng.choice(N, min(n_patches, N), replace=False):
        order = csgraph.breadth_first_order(A, int(s), directed=False, return_predecessors=False)[:size]
        sub = A[order][:, order]
        lap = (sp.diags(np.asarray(sub.sum(axis=1)).ravel()) - sub).toarray()
        out.append((order, np.linalg.eigh(lap)[1]))
    return out


def coded_size_proxy(Z: np.ndarray, patches, step: float) -> float:
    """A proxy of the bits that code frames ``Z (S, N, 3)`` on ``patches`` (:func:`probe_patches`):
    per patch the GFT of every frame, a KLT over the frames (SVD), and ``sum log2(1 + |c| / step)``
    over the coefficients (what a bit-plane coder spends grows with each coefficient's magnitude in
    steps)."""
    total = 0.0
    S = Z.shape[0]
    for order, U in patches:
        G = (Z[:, order].transpose(0, 2, 1) @ U).reshape(S, -1)  # (S, 3 n): the GFT of every frame
        _, s, vt = np.linalg.svd(G, full_matrices=False)
        total += float(np.log2(1.0 + np.abs(s[:, None] * vt) / step).sum())
    return total


def rigid_residual_ratio(sample: np.ndarray, faces: np.ndarray, n_parts: int, step: float,
                         random_state: int = 0) -> tuple[float, np.ndarray]:
    """``(ratio, labels)``: how much smaller the frames ``sample (S, N, 3)`` (spread over the sequence,
    first frame first) code with the rigid motion of their parts removed, by :func:`coded_size_proxy`
    at ``step`` on :func:`probe_patches` (with / without: robot-arm 0.3, a cloth 1.5-2; a blend of
    unquantized Kabsch fits of the parts :func:`fit_motion` finds before its merge, which would cost
    the test 0.4 s of its 0.55 on robot-arm)."""
    with single_thread():  # small products: BLAS threads would only spin (0.44 s against 0.01 s per eigh)
        return _rigid_residual_ratio(sample, faces, n_parts, step, random_state)


def _rigid_residual_ratio(sample, faces, n_parts, step, random_state):
    S, N, _ = sample.shape
    ref = sample[0]
    labels = motion_parts(sample, n_parts, random_state)
    labels = connected_parts(labels, faces, max(16, N // 100))  # not merged: pieces of one body fit alike
    P = int(labels.max()) + 1
    prm = fit_parts(ref, sample, labels)
    W = sp.csr_matrix(part_weights(labels, faces, P, MOTION_SMOOTHING))
    Rt = np.concatenate([rotation_matrices(prm[..., :3]).reshape(S, P, 9), prm[..., 3:]], axis=2)
    Lb = (W @ Rt.transpose(1, 0, 2).reshape(P, S * 12)).reshape(N, S, 12).transpose(1, 0, 2)
    Y = np.linalg.solve(Lb[..., :9].reshape(S, N, 3, 3), (sample - Lb[..., 9:])[..., None])[..., 0]
    patches = probe_patches(faces, N, random_state=random_state)
    off = coded_size_proxy(sample, patches, step)
    return (coded_size_proxy(Y, patches, step) / off if off > 0 else 1.0), labels


__all__ = [
    "MOTION_PARTS",
    "MOTION_RIGID_BLEND",
    "MOTION_SMOOTHING",
    "MotionModel",
    "apply_motion",
    "decode_motion_section",
    "encode_motion_section",
    "fit_motion",
    "connected_parts",
    "coded_size_proxy",
    "first_vertex_order",
    "fit_parts",
    "kmeans_labels",
    "merge_parts",
    "motion_parts",
    "part_weights",
    "read_tail",
    "remove_motion",
    "rigid_residual_ratio",
    "rotation_matrices",
    "rotation_vectors",
    "probe_patches",
]

