"""glTF 2.0 scene evaluation in numpy: animation samplers, node transforms over the hierarchy, skins.

What a glTF player does to show a frame, as the specification (glTF 2.0, sections 3.7 "Concepts:
Transformations", 3.11 "Animations", Appendix C "Interpolation") defines it, vectorized over the
times asked for:

* :func:`sample` -- one animation sampler at times ``t (K,)``: ``STEP`` (the key at or before
  ``t``), ``LINEAR`` (component-wise; rotations by spherical linear interpolation along the shorter
  arc) and ``CUBICSPLINE`` (the cubic Hermite spline through the keys with their in- and
  out-tangents, each tangent scaled by the key interval; rotations normalized afterwards); times
  before the first key or after the last take the end values;
* :func:`trs_matrices` -- ``T @ R @ S`` per time (column vectors, as glTF);
* :func:`world_matrices` -- every node's world matrix per time, parents before children;
* :func:`skin_points` -- linear-blend skinning: ``sum_i w_i (W(joint_i) @ IBM_i) @ v`` per vertex
  and time (the skinned mesh's own node transform is not applied, as the specification says), with
  normals transformed by the blended matrices' cofactors.

The readers pass plain arrays (``exchange.gltf`` parses the file with pygltflib); nothing here opens
a file.
"""

from __future__ import annotations

import numpy as np

from ..errors import SequenceError

#: relative tolerance for "times on a regular grid" (float32 key times)
GRID_TOL = 1e-4


def _normalize(q: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    return np.divide(q, n, out=np.zeros_like(q), where=n > 0)


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions ``(K, 4)`` (x, y, z, w) at ``s (K,)``, along
    the shorter arc; nearly equal quaternions are interpolated linearly and normalized."""
    q0, q1 = _normalize(q0), _normalize(q1)
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(d[:, None] < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-6
    safe = np.where(near, 1.0, sin)
    a = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    b = np.where(near, s, np.sin(s * theta) / safe)
    return _normalize(a[:, None] * q0 + b[:, None] * q1)


def sample(times, values, interpolation: str, t, *, rotation: bool = False) -> np.ndarray:
    """The value of one animation sampler at times ``t``.

    Parameters
    ----------
    times : (T,) float array
        Key times, strictly increasing (the sampler's ``input``).
    values : (T, C) or (3 T, C) float array
        Key values (the sampler's ``output``); for ``CUBICSPLINE`` every key holds in-tangent, value,
        out-tangent, in that order.
    interpolation : {"STEP", "LINEAR", "CUBICSPLINE"}
    t : (K,) float array
    rotation : bool
        Values are unit quaternions (x, y, z, w): ``LINEAR`` is a slerp, results are normalized.

    Returns
    -------
    (K, C) float64 array
    """
    times = np.asarray(times, dtype=np.float64).ravel()
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(v.shape[0], -1)
    t = np.asarray(t, dtype=np.float64).ravel()
    n = times.size
    cubic = interpolation == "CUBICSPLINE"
    if n == 0:
        raise SequenceError("animation sampler without keys")
    if v.shape[0] != (3 * n if cubic else n):
        raise SequenceError(f"animation sampler with {n} keys has {v.shape[0]} values ({interpolation})")
    if n > 1 and not (np.diff(times) > 0).all():
        raise SequenceError("animation sampler key times are not increasing")
    if cubic:
        a, vals, b = v[0::3], v[1::3], v[2::3]
    else:
        vals = v
    # segment k: times[k] <= t < times[k+1]; clamped at both ends
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, max(n - 2, 0))
    if n == 1:
        out = np.repeat(vals[:1], t.size, axis=0)
        return _normalize(out) if rotation else out
    t0, t1 = times[k], times[k + 1]
    dt = t1 - t0
    s = np.clip((t - t0) / dt, 0.0, 1.0)
    if interpolation == "STEP":
        out = np.where((t >= t1)[:, None], vals[k + 1], vals[k])
    elif interpolation == "LINEAR" or interpolation is None:
        if rotation:
            out = slerp(vals[k], vals[k + 1], s)
        else:
            out = (1.0 - s)[:, None] * vals[k] + s[:, None] * vals[k + 1]
    elif cubic:
        s2, s3 = s * s, s * s * s
        h00, h10 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s
        h01, h11 = -2 * s3 + 3 * s2, s3 - s2
        out = (h00[:, None] * vals[k] + (h10 * dt)[:, None] * b[k] + h01[:, None] * vals[k + 1]
               + (h11 * dt)[:, None] * a[k + 1])
    else:
        raise SequenceError(f"unknown animation interpolation {interpolation!r}")
    return _normalize(out) if rotation else out


def quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(K, 3, 3)`` of unit quaternions ``(K, 4)`` (x, y, z, w)."""
    x, y, z, w = _normalize(np.asarray(q, dtype=np.float64)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def trs_matrices(translation, rotation, scale) -> np.ndarray:
    """``T @ R @ S`` as ``(K, 4, 4)`` matrices (column vectors) from ``(K, 3)``, ``(K, 4)``, ``(K, 3)``."""
    t = np.asarray(translation, dtype=np.float64)
    r = quaternion_matrices(rotation)
    s = np.asarray(scale, dtype=np.float64)
    m = np.zeros((t.shape[0], 4, 4))
    m[:, :3, :3] = r * s[:, None, :]
    m[:, :3, 3] = t
    m[:, 3, 3] = 1.0
    return m


def frame_times(key_times: list) -> tuple[np.ndarray, float | None]:
    """The times to evaluate an animation at, and its frame rate when its keys lie on a regular grid.

    Exporters such as Blender's sample every frame, so the key times of all channels are multiples of
    one interval ``1 / fps`` (within float32 rounding): the frames are then every grid time from the
    first key to the last one (channels with fewer keys, e.g. two ``STEP`` keys of a constant value,
    are evaluated in between). Otherwise the frames are the distinct key times.

    Returns
    -------
    times : (K,) float64 array
    fps : float or None
    """
    if not key_times:
        return np.zeros(0), None
    allt = np.unique(np.concatenate([np.asarray(k, dtype=np.float64).ravel() for k in key_times]))
    if allt.size < 2:
        return allt, None
    dt = float(np.diff(allt).min())
    span = allt[-1] - allt[0]
    if dt <= 0 or span / dt > 10_000_000:
        return allt, None
    steps = (allt - allt[0]) / dt
    tol = GRID_TOL * max(1.0, float(steps.max()))
    if np.abs(steps - np.rint(steps)).max() > tol:
        return allt, None
    n = int(np.rint(steps.max())) + 1
    step = span / (n - 1)
    fps = 1.0 / step
    if abs(fps - round(fps)) < 1e-3 * fps:  # float32 key times: 23.99998 fps is 24
        fps = float(round(fps))
    return allt[0] + step * np.arange(n), fps


def world_matrices(parents: np.ndarray, local: np.ndarray) -> np.ndarray:
    """World matrices ``(n_nodes, K, 4, 4)`` from local ones and each node's parent (``-1``: a root).

    ``parents`` must describe a forest (no node is its own ancestor): a cycle is a ``SequenceError``.
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = parents.size
    world = np.empty_like(local)
    done = np.zeros(n, dtype=bool)
    roots = np.flatnonzero(parents < 0)
    world[roots] = local[roots]
    done[roots] = True
    frontier = roots
    children = [[] for _ in range(n)]
    for c, p in enumerate(parents.tolist()):  # nodes, not vertices: a short loop
        if p >= 0:
            children[p].append(c)
    while frontier.size:
        nxt = np.array([c for p in frontier.tolist() for c in children[p]], dtype=np.int64)
        if nxt.size:
            world[nxt] = world[parents[nxt]] @ local[nxt]
            done[nxt] = True
        frontier = nxt
    if not done.all():
        raise SequenceError(f"node {int(np.flatnonzero(~done)[0])} is in a cycle of the node hierarchy")
    return world


def cofactors(m: np.ndarray) -> np.ndarray:
    """The cofactor matrices of ``(..., 3, 3)`` matrices (``det(m) * inv(m).T``, defined for singular
    ones): what transforms normals, up to length and the sign of the determinant."""
    c0, c1, c2 = m[..., :, 0], m[..., :, 1], m[..., :, 2]
    return np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=-1)


def transform_normals(m: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Unit normals ``(..., N, 3)`` transformed by ``(..., N, 3, 3)`` (or broadcast) linear maps."""
    c = cofactors(m)
    det = np.einsum("...i,...i->...", m[..., :, 0], np.cross(m[..., :, 1], m[..., :, 2]))
    n = np.einsum("...ij,...j->...i", c, normals) * np.where(det < 0, -1.0, 1.0)[..., None]
    return _normalize(n)


def skin_points(points, joints, weights, joint_matrices, normals=None, chunk: int = 32):
    """Linear-blend skinning of ``points`` at every time.

    Parameters
    ----------
    points : (N, 3) or (K, N, 3) float array
        Bind-pose positions (``(K, N, 3)`` when morph targets already moved them per time).
    joints : (N, I) int array
        Skin joint (index into ``joint_matrices``) of each of a vertex's ``I`` influences.
    weights : (N, I) float array
    joint_matrices : (K, J, 4, 4) float array
        ``world(joint) @ inverseBindMatrix`` per time.
    normals : (N, 3) or (K, N, 3) float array, optional
    chunk : int
        Times evaluated at once (memory: ``chunk * N * 12`` doubles).

    Returns
    -------
    points (K, N, 3), normals (K, N, 3) or None
    """
    jm = np.asarray(joint_matrices, dtype=np.float64)
    K = jm.shape[0]
    p = np.asarray(points, dtype=np.float64)
    N = p.shape[-2]
    j = np.asarray(joints, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    if j.shape != w.shape or j.shape[0] != N:
        raise SequenceError(f"skin: {j.shape} joints and {w.shape} weights for {N} vertices")
    if j.size and (j.min() < 0 or j.max() >= jm.shape[1]):
        raise SequenceError(f"skin: joint index {int(j.max())} out of range 0..{jm.shape[1] - 1}")
    out = np.empty((K, N, 3))
    nout = None if normals is None else np.empty((K, N, 3))
    for a in range(0, K, chunk):  # a chunk of times at once: vectorized over vertices and influences
        b = min(K, a + chunk)
        m = np.einsum("ni,knirc->knrc", w, jm[a:b][:, j, :3, :])  # (k, N, 3, 4) blended matrices
        pk = np.broadcast_to(p if p.ndim == 2 else p[a:b], (b - a, N, 3))
        out[a:b] = np.einsum("knrc,knc->knr", m[..., :3], pk) + m[..., 3]
        if normals is not None:
            nk = np.asarray(normals, dtype=np.float64)
            nk = nk if nk.ndim == 2 else nk[a:b]
            nout[a:b] = transform_normals(m[..., :3], np.broadcast_to(nk, out[a:b].shape))
    return out, nout
