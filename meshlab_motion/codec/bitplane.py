"""Embedded bit-plane coder of quantized (temporal x spectral x axis) coefficients.

Each temporal cluster ``c`` contributes an integer array ``Q_c (T_c, N, 3)``: axis 0 is the temporal
frequency (or frame) index inside the cluster, axis 1 runs over the cluster's segments one after the
other, each in ascending graph frequency, axis 2 is x, y, z. Magnitudes are coded from the most
significant bit-plane ``P-1`` down to plane 0, SPIHT-style:

* **significance pass**: for every coefficient not yet significant, one bit "becomes significant in
  this plane"; a newly significant coefficient then sends its sign (p = 1/2);
* **refinement pass**: every coefficient significant before this plane sends its bit of this plane.

Probabilities come from contexts that depend only on previously coded planes, so a whole plane of a
cluster is coded in one vectorized ANS call:

* significance: spectral band (``0, 1, 2-3, 4-7, ...`` of the index inside the segment, 12 bands) x
  temporal band (half octaves of the row index t: 0, then the bit length of t**2, capped at 16: 17
  bands; the KLT keeps a hundred rows on the cow: these bands instead of 6 octaves up to 16+ make its
  file 7 % smaller) x neighbourhood (0..4: significant other axes of the same coefficient, capped at
  2, + any significant spectral neighbour ``j +- 1`` in the same segment + any significant temporal
  neighbour ``t +- 1``) -> 1020 contexts;
* refinement: planes since the coefficient became significant (1, 2, 3+) -> 3 contexts.

The encoder counts, per plane, every context over *all* clusters and chooses a quantized probability
level (``entropy.LEVELS``), keeping the previous plane's level when a new one would save less than
``SNAP_BITS``; the ``(P, C)`` level table travels in the index (as differences from the previous
plane, modulo ``LEVELS``, zlib-compressed) before any coefficient chunk, so every chunk
(plane, cluster) decodes on its own given the previous planes of its cluster.
Levels 0 and ``LEVELS-1`` mean "all 0" / "all 1": those bits are not coded at all.
"""

from __future__ import annotations

import numpy as np

from ..errors import BitstreamError
from .entropy import LEVEL_P, LEVELS, StreamReader, StreamWriter, binary_levels

N_SPECTRAL_BANDS = 12
N_TEMPORAL_BANDS = 17
N_NEIGHBOUR = 5
N_SIG_CONTEXTS = N_SPECTRAL_BANDS * N_TEMPORAL_BANDS * N_NEIGHBOUR
N_REF_CONTEXTS = 3
N_CONTEXTS = N_SIG_CONTEXTS + N_REF_CONTEXTS
#: A context keeps the previous plane's level unless a new one saves more than this many bits.
SNAP_BITS = 8.0


def _band(idx: np.ndarray, n_bands: int) -> np.ndarray:
    """0 for index 0, else 1 + floor(log2(idx)), capped at ``n_bands - 1``."""
    idx = np.asarray(idx, dtype=np.int64)
    b = np.zeros(idx.shape, dtype=np.int64)
    nz = idx > 0
    # exact bit length of positive ints (floats are exact below 2**53)
    b[nz] = np.frexp(idx[nz].astype(np.float64))[1]
    return np.minimum(b, n_bands - 1)


def _half_band(idx: np.ndarray, n_bands: int) -> np.ndarray:
    """Half-octave bands: 0 for index 0, else the bit length of ``idx**2`` (= 1 + floor(2 log2 idx)),
    capped at ``n_bands - 1`` (exact integer arithmetic)."""
    idx = np.asarray(idx, dtype=np.int64)
    b = np.zeros(idx.shape, dtype=np.int64)
    nz = idx > 0
    b[nz] = np.frexp((idx[nz] * idx[nz]).astype(np.float64))[1]
    return np.minimum(b, n_bands - 1)


class Layout:
    """Context geometry of one cluster: shape and the position of every coefficient in its segment.

    Parameters
    ----------
    n_times : int
        T, the length of the temporal axis.
    spectral_index : (N,) int64 array
        Index of each coefficient inside its segment's spectrum (0 = lowest frequency); a segment
        starts wherever the index is 0.
    """

    def __init__(self, n_times: int, spectral_index: np.ndarray):
        s = np.asarray(spectral_index, dtype=np.int64)
        self.shape = (int(n_times), int(s.shape[0]), 3)
        self.has_prev = s > 0  # position i-1 is in the same segment
        sb = _band(s, N_SPECTRAL_BANDS)
        tb = _half_band(np.arange(n_times), N_TEMPORAL_BANDS)
        self.base = (sb[None, :] * N_TEMPORAL_BANDS + tb[:, None]) * N_NEIGHBOUR  # (T, N)

    def significance_contexts(self, sig: np.ndarray) -> np.ndarray:
        """Context ``(T, N)`` of the not-yet-significant coefficients at every position."""
        ax = sig.sum(axis=2)
        anys = ax > 0
        nb_s = np.zeros(anys.shape, dtype=bool)
        hp = self.has_prev[1:]
        nb_s[:, 1:] |= anys[:, :-1] & hp
        nb_s[:, :-1] |= anys[:, 1:] & hp
        nb_t = np.zeros(anys.shape, dtype=bool)
        nb_t[1:] |= anys[:-1]
        nb_t[:-1] |= anys[1:]
        return self.base + np.minimum(ax, 2) + nb_s + nb_t


def n_planes_of(Qs: list[np.ndarray]) -> int:
    """Bit-planes needed for the largest magnitude (0 when everything is zero)."""
    top = max((int(np.abs(q).max()) if q.size else 0) for q in Qs)
    return int(top).bit_length()


def _refinement_contexts(first_plane: np.ndarray, p: int) -> np.ndarray:
    age = first_plane - p  # >= 1
    return N_SIG_CONTEXTS + np.minimum(age, N_REF_CONTEXTS) - 1


def significance_planes(mag: np.ndarray) -> np.ndarray:
    """Plane in which every magnitude becomes significant: ``bit_length(mag) - 1`` (-1 for 0), int8.

    Parameters
    ----------
    mag : (...) int64 array, 0 <= mag < 2**52
    """
    # frexp is exact on integers below 2**53: mag = m * 2**e with 0.5 <= m < 1, so e = bit_length
    return (np.frexp(mag.astype(np.float64))[1] - 1).astype(np.int8)


def _position_thresholds(f: np.ndarray, has_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planes above which a spectral / temporal neighbour of each position is significant.

    With ``g = f.max(axis=2)`` (a position is significant before plane ``p`` when ``g > p``), the
    spectral neighbour flag of :meth:`Layout.significance_contexts` at plane ``p`` is ``gs > p`` and the
    temporal one ``gt > p``. Returns ``gs, gt`` as ``(T, N)`` int8 arrays (-1: never).
    """
    g = np.maximum(np.maximum(f[:, :, 0], f[:, :, 1]), f[:, :, 2])
    gs = np.full(g.shape, -1, dtype=np.int8)
    hp = has_prev[1:]
    np.maximum(gs[:, 1:], np.where(hp, g[:, :-1], -1), out=gs[:, 1:])
    np.maximum(gs[:, :-1], np.where(hp, g[:, 1:], -1), out=gs[:, :-1])
    gt = np.full(g.shape, -1, dtype=np.int8)
    np.maximum(gt[1:], g[:-1], out=gt[1:])
    np.maximum(gt[:-1], g[1:], out=gt[:-1])
    return gs, gt


class _ClusterPlanes:
    """Per-plane symbols of one cluster, from its magnitudes alone (no state carried between planes).

    A coefficient is a significance candidate in plane ``p`` while ``f <= p`` (``f``: its
    :func:`significance_planes`), its significance bit is ``f == p`` and its sign is sent then; it is
    refined in every plane below ``f``. Its significance context is ``base + (#other axes with
    f > p) + (gs > p) + (gt > p)``: exactly :meth:`Layout.significance_contexts` of the state before
    plane ``p``, computed without replaying the planes above.
    """

    def __init__(self, Q: np.ndarray, layout: Layout):
        T, N, _ = Q.shape
        mag = np.abs(Q)
        self.mag = mag.reshape(-1)
        self.neg = (Q < 0).reshape(-1)
        f = significance_planes(mag)
        self.f = f.reshape(-1)
        self.f_pos = f.reshape(T * N, 3)
        gs, gt = _position_thresholds(f, layout.has_prev)
        self.gs = gs.reshape(-1)
        self.gt = gt.reshape(-1)
        self.base = layout.base.reshape(-1).astype(np.int16)
        self.top = int(f.max()) if f.size else -1

    def plane(self, p: int):
        """``(ctx_s, b_s, newly, ctx_r, b_r)`` of plane ``p`` (C order over ``(T, N, 3)``)."""
        f = self.f
        # position context = base + significant axes (a candidate's own axis is not) + neighbours
        fp = self.f_pos
        h = (fp[:, 0] > p).view(np.int8) + (fp[:, 1] > p).view(np.int8)
        h += (fp[:, 2] > p).view(np.int8)
        h += (self.gs > p).view(np.int8)
        h += (self.gt > p).view(np.int8)
        ctx_pos = self.base + h
        if self.top < p:  # nothing significant yet, nothing becomes significant here
            n = f.size
            return np.repeat(ctx_pos, 3), np.zeros(n, dtype=bool), None, None, None
        cand = f <= p
        ctx_s = np.repeat(ctx_pos, 3)[cand]
        newly = f == p
        b_s = newly[cand]
        ref = f > p
        if ref.any():
            ctx_r = (N_SIG_CONTEXTS - 1) + np.minimum(f[ref] - p, N_REF_CONTEXTS).astype(np.int16)
            b_r = ((self.mag[ref] >> p) & 1).astype(bool)
        else:
            ctx_r = b_r = None
        return ctx_s, b_s, newly, ctx_r, b_r


def encode_planes(Qs: list[np.ndarray], layouts: list[Layout]) -> tuple[int, np.ndarray, list[list[bytes]]]:
    """Code the clusters' quantized coefficients plane by plane.

    Parameters
    ----------
    Qs : list of (T_c, N, 3) int64 arrays
    layouts : list of Layout, one per cluster

    Returns
    -------
    n_planes : int
    levels : (n_planes, N_CONTEXTS) uint8 array
        Probability level of every context in every plane (row 0 = plane ``n_planes - 1``).
    chunks : list (per plane, top first) of list (per cluster) of bytes
    """
    P = n_planes_of(Qs)
    clusters = [_ClusterPlanes(q, lay) for q, lay in zip(Qs, layouts, strict=True)]
    levels = np.zeros((P, N_CONTEXTS), dtype=np.uint8)
    chunks: list[list[bytes]] = []
    for row in range(P):
        p = P - 1 - row
        per = [cl.plane(p) for cl in clusters]
        n_ctx = np.zeros(N_CONTEXTS, dtype=np.int64)
        k_ctx = np.zeros(N_CONTEXTS, dtype=np.int64)
        for ctx_s, b_s, _, ctx_r, b_r in per:
            n_ctx += np.bincount(ctx_s, minlength=N_CONTEXTS)
            if ctx_r is not None:
                n_ctx += np.bincount(ctx_r, minlength=N_CONTEXTS)
            if b_s.any():
                k_ctx += np.bincount(ctx_s[b_s], minlength=N_CONTEXTS)
            if ctx_r is not None:
                k_ctx += np.bincount(ctx_r[b_r], minlength=N_CONTEXTS)
        lev = binary_levels(
            n_ctx, k_ctx, levels[row - 1] if row else np.zeros(N_CONTEXTS, np.int64), SNAP_BITS
        )
        levels[row] = lev
        coded_tab = (lev > 0) & (lev < LEVELS - 1)
        p_tab = LEVEL_P[lev]
        row_chunks = []
        for (ctx_s, b_s, newly, ctx_r, b_r), cl in zip(per, clusters, strict=True):
            w = StreamWriter()
            coded = coded_tab[ctx_s]
            cs = ctx_s[coded]
            w.bits(b_s[coded], p_tab[cs])
            if newly is not None:
                w.bits(cl.neg[newly], 0.5)
            if ctx_r is not None:
                coded = coded_tab[ctx_r]
                w.bits(b_r[coded], p_tab[ctx_r[coded]])
            row_chunks.append(w.finish())
        chunks.append(row_chunks)
    return P, levels, chunks


def decode_planes(
    layouts: list[Layout],
    n_planes: int,
    levels: np.ndarray,
    chunks: list[list[bytes | None]],
    clusters: list[int] | None = None,
) -> tuple[list[np.ndarray | None], list[int]]:
    """Decode the chunks present, cluster by cluster.

    Parameters
    ----------
    layouts : list of Layout, one per cluster
    n_planes : int
    levels : (n_planes, N_CONTEXTS) int array
    chunks : list (per plane, top first) of list (per cluster) of bytes or None
        ``None`` marks a chunk that is not available (cut off): that cluster stops at the plane
        before it.
    clusters : list of int, optional
        Clusters to decode (default all); the others are returned as ``None``.

    Returns
    -------
    Q : list of (T_c, N, 3) int64 arrays (signed magnitudes, unknown low bits zero) or None
    low_plane : list of int
        Lowest plane decoded per cluster (``n_planes`` when none).
    """
    S = len(layouts)
    todo = range(S) if clusters is None else clusters
    out: list[np.ndarray | None] = [None] * S
    low = [n_planes] * S
    for c in todo:
        lay = layouts[c]
        T, N, _ = lay.shape
        n = T * N * 3
        mag = np.zeros(n, dtype=np.int64)
        neg = np.zeros(n, dtype=bool)
        sig = np.zeros(n, dtype=bool)
        fp = np.full(n, -1, dtype=np.int8)  # plane in which a coefficient became significant
        ax = np.zeros((T, N), dtype=np.int8)  # significant axes of each position
        base = lay.base.astype(np.int16)
        hp = lay.has_prev[1:]
        for row in range(n_planes):
            data = chunks[row][c]
            if data is None:
                break
            p = n_planes - 1 - row
            lev = np.asarray(levels[row], dtype=np.int64)
            coded_tab = (lev > 0) & (lev < LEVELS - 1)
            ones_tab = lev == LEVELS - 1
            p_tab = LEVEL_P[lev]
            what = f"coefficient chunk (plane {p}, cluster {c})"
            r = StreamReader(data, what=what)
            # the state before this plane: Layout.significance_contexts(sig), in small integers
            anys = ax > 0
            h = ax.copy()
            nb = np.zeros((T, N), dtype=bool)
            nb[:, 1:] |= anys[:, :-1] & hp
            nb[:, :-1] |= anys[:, 1:] & hp
            h += nb.view(np.int8)
            nb[:] = False
            nb[1:] |= anys[:-1]
            nb[:-1] |= anys[1:]
            h += nb.view(np.int8)
            cand = ~sig
            ctx_s = np.repeat((base + h).reshape(-1), 3)[cand]
            coded = coded_tab[ctx_s]
            b_s = ones_tab[ctx_s]
            b_s[coded] = r.bits(int(coded.sum()), p_tab[ctx_s[coded]]).astype(bool)
            newly = np.zeros(n, dtype=bool)
            newly[cand] = b_s
            n_new = int(b_s.sum())
            neg[newly] = r.bits(n_new, 0.5).astype(bool)
            if sig.any():
                ctx_r = (N_SIG_CONTEXTS - 1) + np.minimum(fp[sig] - p, N_REF_CONTEXTS).astype(np.int16)
                coded = coded_tab[ctx_r]
                b_r = ones_tab[ctx_r]
                b_r[coded] = r.bits(int(coded.sum()), p_tab[ctx_r[coded]]).astype(bool)
                ref = np.zeros(n, dtype=bool)
                ref[sig] = b_r
                mag[newly | ref] |= np.int64(1) << p
            elif n_new:
                mag[newly] |= np.int64(1) << p
            if n_new:
                sig |= newly
                fp[newly] = p
                nv = newly.reshape(T, N, 3).view(np.int8)
                ax += nv[:, :, 0]
                ax += nv[:, :, 1]
                ax += nv[:, :, 2]
            low[c] = p
        mag = mag.reshape(lay.shape)
        out[c] = np.where(neg.reshape(lay.shape), -mag, mag)
    return out, low


def pack_levels(levels: np.ndarray) -> bytes:
    """The level table as row-to-row differences modulo LEVELS (row -1 = zeros), zlib."""
    import zlib

    L = np.asarray(levels, dtype=np.int64)
    prev = np.vstack([np.zeros((1, L.shape[1]), np.int64), L[:-1]]) if L.size else L
    return zlib.compress(((L - prev) % LEVELS).astype(np.uint8).tobytes(), 9)


def unpack_levels(raw: bytes, P: int, C: int) -> np.ndarray:
    D = np.frombuffer(raw, dtype=np.uint8).reshape(P, C).astype(np.int64)
    if D.size and int(D.max()) >= LEVELS:
        raise BitstreamError(f"index section: probability level difference {int(D.max())} out of range")
    return np.cumsum(D, axis=0) % LEVELS


def check_levels(levels: np.ndarray) -> None:
    if levels.size and int(levels.max()) >= LEVELS:
        raise BitstreamError(f"index section: probability level {int(levels.max())} out of range")
