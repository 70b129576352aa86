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

import zlib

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
        # the base context (sb * 17 + tb) * 5 of (t, i) is spectral_base[i] + temporal_base[t]
        self.spectral_base = _band(s, N_SPECTRAL_BANDS) * (N_TEMPORAL_BANDS * N_NEIGHBOUR)
        self.temporal_base = _half_band(np.arange(n_times), N_TEMPORAL_BANDS) * N_NEIGHBOUR
        self._base = None

    @property
    def base(self) -> np.ndarray:
        """Base (neighbourhood-free) context ``(T, N) int64`` of every position, built on first use (the
        decoder's sparse planes do without it: 89 MB for 221 shapes x 50k vertices)."""
        if self._base is None:
            self._base = np.empty((self.shape[0], self.shape[1]), dtype=np.int64)
            np.add(self.spectral_base[None, :], self.temporal_base[:, None], out=self._base)
        return self._base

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
    top = max((max(int(q.max()), -int(q.min())) if q.size else 0) for q in Qs)  # no |q| array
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
    flat = np.asarray(mag).reshape(-1)
    out = np.empty(flat.shape, dtype=np.int8)
    block = 1 << 14
    buf = np.empty(min(block, flat.size))
    for a in range(0, flat.size, block):  # block by block: the temporaries stay in cache
        m = buf[: min(block, flat.size - a)]
        m[:] = flat[a : a + block]
        e = np.frexp(m)[1]
        e -= 1
        out[a : a + block] = e
    return out.reshape(np.shape(mag))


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


#: A plane is handled sparsely (only the positions with a significant axis or neighbour, plus the
#: quiet positions of coded base contexts, sorted back into C order) while those are fewer than this
#: fraction of the positions; below, every position is scanned.
SPARSE_FRACTION = 0.25


class _BaseGroups:
    """Positions ``t * N + i`` grouped by their base (neighbourhood-free) context, each group in
    ascending order.

    The base context is ``(spectral band(i) * 17 + temporal band(t)) * 5`` (:class:`Layout`), so the
    group of a (spectral, temporal) band pair is the outer sum of the band's times and indices: no sort.
    """

    def __init__(self, layout: Layout):
        tband = layout.temporal_base // N_NEIGHBOUR
        sband = layout.spectral_base // (N_NEIGHBOUR * N_TEMPORAL_BANDS)
        self.n = layout.shape[1]
        self.times = [np.flatnonzero(tband == b) for b in range(N_TEMPORAL_BANDS)]
        self.index = [np.flatnonzero(sband == a) for a in range(N_SPECTRAL_BANDS)]
        sizes = np.zeros(N_CONTEXTS, dtype=np.int64)
        for a in range(N_SPECTRAL_BANDS):
            for b in range(N_TEMPORAL_BANDS):
                sizes[(a * N_TEMPORAL_BANDS + b) * N_NEIGHBOUR] = self.times[b].size * self.index[a].size
        self.sizes = sizes

    def size(self, ctx_mask: np.ndarray) -> int:
        """Number of positions whose base context is set in ``ctx_mask (N_CONTEXTS,) bool``."""
        return int(self.sizes[ctx_mask].sum())

    def positions(self, ctx_mask: np.ndarray) -> np.ndarray:
        """Positions whose base context is set in ``ctx_mask`` (grouped by context in ascending context
        order, each group in ascending order; not sorted). Built for the contexts asked only."""
        b = np.flatnonzero(ctx_mask & (self.sizes > 0))
        if b.size == 0:
            return np.zeros(0, dtype=np.intp)
        blocks = []
        for x in b.tolist():
            a, t = divmod(x // N_NEIGHBOUR, N_TEMPORAL_BANDS)
            blocks.append((self.times[t][:, None] * self.n + self.index[a][None, :]).ravel())
        return np.concatenate(blocks)


class _ClusterPlanes:
    """Per-plane symbols of one cluster, from its magnitudes alone (no state carried between planes).

    A coefficient is a significance candidate in plane ``p`` while ``f <= p`` (``f``: its
    :func:`significance_planes`), its significance bit is ``f == p`` and its sign is sent then; it is
    refined in every plane below ``f``. The significance context of a position ``(t, i)`` is ``base +
    (#axes with f > p) + (gs > p) + (gt > p)`` (a candidate's own axis is not significant): exactly
    :meth:`Layout.significance_contexts` of the state before plane ``p``, computed without replaying
    the planes above, once per position (the three axes share it). A position is *quiet* in plane
    ``p`` while ``max(f, gs, gt) <= p``: its context is its base and its three axes are candidates;
    high planes are mostly quiet and are handled from the few other positions (``SPARSE_FRACTION``).
    """

    def __init__(self, Q: np.ndarray, layout: Layout):
        mag = np.abs(Q)
        self.mag = mag.reshape(-1)
        self.neg = (Q < 0).reshape(-1)
        f = significance_planes(mag)
        self.f = f.reshape(-1)
        self.f3 = f.reshape(-1, 3)
        gs, gt = _position_thresholds(f, layout.has_prev)
        self.gs = gs.reshape(-1)
        self.gt = gt.reshape(-1)
        self.base = layout.base.reshape(-1).astype(np.intp, copy=False)  # no copy of the int64 contexts
        self.base4 = 4 * self.base
        self.n_pos = self.base.size
        self.top = int(f.max()) if f.size else -1
        self.base_counts = 3 * np.bincount(self.base, minlength=N_CONTEXTS)
        self.groups = _BaseGroups(layout)
        # m: the plane above which a position is not quiet (its axes' and its neighbours' f)
        f3 = self.f3
        m = np.maximum(np.maximum(np.maximum(f3[:, 0], f3[:, 1]), np.maximum(f3[:, 2], self.gs)), self.gt)
        self.m = m
        hist = np.bincount(m.astype(np.intp) + 1, minlength=64)
        self.n_above = np.cumsum(hist[::-1])[::-1]  # n_above[p + 2] = #positions with m > p

    def keys(self, p: int, q: np.ndarray | None = None) -> np.ndarray:
        """``4 * context + candidate axes`` in plane ``p`` of every position (or of positions ``q``)."""
        if q is None:
            f3, gs, gt, base4 = self.f3, self.gs, self.gt, self.base4
        else:
            f3, gs, gt, base4 = self.f3[q], self.gs[q], self.gt[q], self.base4[q]
        a = (f3[:, 0] > p).view(np.int8) + (f3[:, 1] > p).view(np.int8)
        a += (f3[:, 2] > p).view(np.int8)
        h = a + (gs > p).view(np.int8)
        h += (gt > p).view(np.int8)
        h *= 4
        h += 3
        h -= a  # 4 * (significant axes + neighbours) + candidate axes, < 32
        return base4 + h

    def _active(self, p: int) -> int:
        return int(self.n_above[p + 2]) if p + 2 < self.n_above.size else 0

    def count(self, p: int, n_ctx: np.ndarray, k_ctx: np.ndarray):
        """Add plane ``p``'s symbols per context to ``n_ctx`` / its ones to ``k_ctx``; return the state
        :meth:`emit` needs."""
        if self.top < p:  # nothing significant yet, nothing becomes significant: every position quiet
            n_ctx += self.base_counts
            return None, None, None, None
        k = self._active(p)
        if k <= SPARSE_FRACTION * self.n_pos:
            act = np.flatnonzero(self.m > p)
            keys = self.keys(p, act)
            n_ctx += 3 * (self.base_counts // 3 - np.bincount(self.base[act], minlength=N_CONTEXTS))
        else:
            act = None
            keys = self.keys(p)
        n_ctx += np.bincount(keys, minlength=4 * N_CONTEXTS).reshape(N_CONTEXTS, 4) @ np.arange(4)
        newly = np.flatnonzero(self.f == p)
        k_ctx += np.bincount(self.keys(p, newly // 3) >> 2, minlength=N_CONTEXTS)
        ref = np.flatnonzero(self.f > p)
        refine = None
        if ref.size:
            ctx_r = (N_SIG_CONTEXTS - 1) + np.minimum(self.f[ref] - p, N_REF_CONTEXTS).astype(np.intp)
            b_r = ((self.mag[ref] >> p) & 1).astype(bool)
            n_ctx += np.bincount(ctx_r, minlength=N_CONTEXTS)
            k_ctx += np.bincount(ctx_r[b_r], minlength=N_CONTEXTS)
            refine = (ctx_r, b_r)
        return act, keys, newly, refine

    def emit(self, p: int, state, coded_tab: np.ndarray, p_tab: np.ndarray) -> bytes:
        """The chunk of plane ``p``: coded significance bits, signs, coded refinement bits."""
        act, keys, newly, refine = state
        w = StreamWriter()
        sparse = keys is None or act is not None
        if sparse:  # the active positions with coded candidates, and the quiet ones of coded bases
            n_quiet = self.groups.size(coded_tab)
            sparse = n_quiet <= SPARSE_FRACTION * self.n_pos
        if sparse:
            q = self.groups.positions(coded_tab)
            parts = [q[self.m[q] <= p]]
            if keys is not None:
                parts.append(act[coded_tab[keys >> 2] & ((keys & 3) > 0)])
            pos = np.sort(np.concatenate(parts))
            kp = self.keys(p, pos)
        else:
            if act is not None or keys is None:
                keys = self.keys(p)
            pos = np.flatnonzero(coded_tab[keys >> 2] & ((keys & 3) > 0))  # positions, coded candidates
            kp = keys[pos]
        f = self.f3[pos]  # (m, 3): candidates in C order are the row-major True entries
        w.bits(f[f <= p] == p, np.repeat(p_tab[kp >> 2], kp & 3))
        if newly is not None:
            w.bits(self.neg[newly], 0.5)
        if refine is not None:
            ctx_r, b_r = refine
            coded = coded_tab[ctx_r]
            w.bits(b_r[coded], p_tab[ctx_r[coded]])
        return w.finish()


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
        n_ctx = np.zeros(N_CONTEXTS, dtype=np.int64)
        k_ctx = np.zeros(N_CONTEXTS, dtype=np.int64)
        states = [cl.count(p, n_ctx, k_ctx) for cl in clusters]
        lev = binary_levels(
            n_ctx, k_ctx, levels[row - 1] if row else np.zeros(N_CONTEXTS, np.int64), SNAP_BITS
        )
        levels[row] = lev
        coded_tab = (lev > 0) & (lev < LEVELS - 1)
        p_tab = LEVEL_P[lev]
        chunks.append([cl.emit(p, st, coded_tab, p_tab) for cl, st in zip(clusters, states, strict=True)])
    return P, levels, chunks


def decode_planes(
    layouts: list[Layout],
    n_planes: int,
    levels: np.ndarray,
    chunks: list[list[bytes | None]],
    clusters: list[int] | None = None,
    *,
    sparse: bool = False,
) -> tuple[list, list[int]]:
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
    sparse : bool
        Each cluster as ``(idx, values)`` instead: the flat indices (ascending) into its ``(T_c, N, 3)``
        array of the values not zero, and those values (int64).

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
        rows = [chunks[row][c] for row in range(n_planes)]
        n_rows = next((i for i, d in enumerate(rows) if d is None), n_planes)
        out[c] = _decode_cluster(layouts[c], n_planes, levels, rows[:n_rows], c, sparse)
        if n_rows:
            low[c] = n_planes - n_rows
    return out, low


def _decode_cluster(lay: Layout, n_planes: int, levels: np.ndarray, rows: list[bytes], c: int,
                    sparse: bool = False):
    """Signed magnitudes ``(T, N, 3)`` of one cluster from its first ``len(rows)`` plane chunks (``sparse``:
    ``(idx, values)`` of those not zero)."""
    dec = _ClusterDecoder(lay)
    for row, data in enumerate(rows):
        p = n_planes - 1 - row
        r = StreamReader(data, what=f"coefficient chunk (plane {p}, cluster {c})")
        dec.read_plane(p, np.asarray(levels[row], dtype=np.int64), r)
    return dec.signed_sparse() if sparse else dec.signed()


class _ClusterDecoder:
    """The decoder's state of one cluster between planes (the mirror of :class:`_ClusterPlanes`).

    The state before each plane gives every position's context (:meth:`Layout.significance_contexts`);
    positions with no significant axis and no significant neighbour (*quiet*) have their base context,
    so while few positions are not quiet a plane is decoded from those and from the quiet positions of
    the base contexts that carry symbols (``SPARSE_FRACTION``), else from a scan of all positions.

    Per position it keeps the significant axes (a count and a bit mask) and whether it is quiet; the
    significant coefficients are a list (ascending flat indices) with their magnitudes, signs and planes
    of significance beside them: no array of the cluster's coefficients until :meth:`signed` (the shared
    shapes of a file, 221 x 50k x 3 coefficients of which 0.3 % are not zero, decode in lists of that
    size: :meth:`signed_sparse`).
    """

    def __init__(self, lay: Layout):
        T, N, _ = lay.shape
        self.N = N
        self.n_pos = n_pos = T * N
        self.shape = lay.shape
        self.layout = lay
        self.ax = np.zeros(n_pos, dtype=np.int8)  # significant axes of each position
        self.axm = np.zeros(n_pos, dtype=np.uint8)  # which: bit a for axis a
        self.act = np.zeros(n_pos, dtype=bool)  # a significant axis or neighbour: not quiet
        self.active = np.zeros(0, dtype=np.intp)  # the positions of act, ascending
        self.hp = np.asarray(lay.has_prev, dtype=bool)  # (t, i - 1) is a spectral neighbour
        self.hn = np.zeros(N, dtype=bool)  # (t, i + 1) is one
        self.hn[:-1] = self.hp[1:]
        self._dense = None  # (base, has-prev, has-next) per position, for planes scanned whole
        self.groups: _BaseGroups | None = None  # built the first time a plane may be sparse
        self.old = np.zeros(0, dtype=np.intp)  # the significant coefficients, ascending (refined next)
        self.mag = np.zeros(0, dtype=np.int64)  # their magnitudes decoded so far
        self.neg = np.zeros(0, dtype=bool)  # their signs
        self.fp1 = np.zeros(0, dtype=np.int8)  # 1 + the plane in which each became significant

    def contexts(self, q: np.ndarray) -> np.ndarray:
        """Context of positions ``q`` in the current state."""
        N, ax = self.N, self.ax
        t, i = np.divmod(q, N)
        h = ax[q].copy()
        nb = np.zeros(q.size, dtype=bool)
        m = self.hp[i]
        nb[m] = ax[q[m] - 1] > 0
        m = self.hn[i]
        nb[m] |= ax[q[m] + 1] > 0
        h += nb.view(np.int8)
        nb[:] = False
        m = q >= N
        nb[m] = ax[q[m] - N] > 0
        m = q < self.n_pos - N
        nb[m] |= ax[q[m] + N] > 0
        h += nb.view(np.int8)
        return self.layout.temporal_base[t] + self.layout.spectral_base[i] + h

    def all_contexts(self) -> np.ndarray:
        """Context of every position: the neighbours by shifted slices of the flat ``(T*N,)`` arrays."""
        if self._dense is None:
            T = self.shape[0]
            base = self.layout.base.reshape(-1).astype(np.intp, copy=False)
            self._dense = (base, np.tile(self.hp, T), np.tile(self.hn, T))
        base, hp_prev, hp_next = self._dense
        N, ax = self.N, self.ax
        anys = ax > 0
        h = ax.copy()
        nb = np.zeros(self.n_pos, dtype=bool)
        nb[1:] = anys[:-1] & hp_prev[1:]
        nb[:-1] |= anys[1:] & hp_next[:-1]
        h += nb.view(np.int8)
        nb[:] = False
        nb[N:] = anys[:-N]
        nb[:-N] |= anys[N:]
        h += nb.view(np.int8)
        return base + h

    def candidate_positions(self, some_tab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (ascending) with candidates in contexts ``some_tab`` marks, and their contexts."""
        act, ax = self.act, self.ax
        sparse = self.active.size <= SPARSE_FRACTION * self.n_pos
        if sparse:
            self.groups = self.groups or _BaseGroups(self.layout)
            sparse = self.groups.size(some_tab) <= SPARSE_FRACTION * self.n_pos
        if sparse:
            A = self.active
            ctx_a = self.contexts(A)
            q = self.groups.positions(some_tab)
            pos = np.sort(np.concatenate([q[~act[q]], A[some_tab[ctx_a] & (ax[A] < 3)]]))
            return pos, self.contexts(pos)
        ctx = self.all_contexts()
        pos = np.flatnonzero(some_tab[ctx] & (ax < 3))
        return pos, ctx[pos]

    def read_plane(self, p: int, lev: np.ndarray, r: StreamReader) -> None:
        """Read plane ``p``'s chunk from ``r`` under levels ``lev (N_CONTEXTS,) int64``: significance
        bits, signs of the newly significant, refinement bits; then update the state."""
        coded_tab = (lev > 0) & (lev < LEVELS - 1)
        ones_tab = lev == LEVELS - 1
        some_tab = lev > 0  # contexts whose candidates are coded or all ones
        p_tab = LEVEL_P[lev]
        pos, ctx = self.candidate_positions(some_tab)
        # (m, 3): candidates (axes not significant) in C order are the row-major True entries
        cand = (self.axm[pos][:, None] & _AXIS_BITS) == 0
        cctx = np.repeat(ctx, 3 - self.ax[pos])
        coded = coded_tab[cctx]
        bits = ones_tab[cctx]
        bits[coded] = r.bits(int(np.count_nonzero(coded)), p_tab[cctx[coded]]).astype(bool)
        hit = np.zeros(cand.shape, dtype=bool)
        hit[cand] = bits
        f = np.flatnonzero(hit)  # (position slot, axis) of the newly significant, ascending
        new_idx = 3 * pos[f // 3] + f % 3
        neg = r.bits(new_idx.size, 0.5).astype(bool)
        bit = np.int64(1) << p
        if self.old.size:  # refined: significant before this plane
            ctx_r = (N_SIG_CONTEXTS - 1) + np.minimum(self.fp1 - (p + 1), N_REF_CONTEXTS).astype(np.intp)
            lr = lev[ctx_r]
            coded = (lr > 0) & (lr < LEVELS - 1)
            b_r = lr == LEVELS - 1
            b_r[coded] = r.bits(int(coded.sum()), p_tab[ctx_r[coded]]).astype(bool)
            self.mag[b_r] |= bit
        r.end()
        if new_idx.size:
            self.mark_significant(new_idx, neg, p)

    def mark_significant(self, new_idx: np.ndarray, neg: np.ndarray, p: int) -> None:
        """Coefficients ``new_idx`` (ascending flat indices, signs ``neg``) became significant in plane
        ``p``."""
        N, n_pos, act = self.N, self.n_pos, self.act
        # merged into the ascending list of significant coefficients (as np.flatnonzero of a dense
        # significance array would give it)
        at = np.searchsorted(self.old, new_idx)
        self.old = np.insert(self.old, at, new_idx)
        self.mag = np.insert(self.mag, at, np.int64(1) << p)
        self.neg = np.insert(self.neg, at, neg)
        self.fp1 = np.insert(self.fp1, at, np.int8(p + 1))
        q, axis = np.divmod(new_idx, 3)  # q ascending: runs of one position
        first = np.flatnonzero(np.concatenate([[True], q[1:] != q[:-1]]))
        u = q[first]
        self.ax[u] += np.diff(np.append(first, q.size)).astype(np.int8)
        self.axm[u] |= np.bitwise_or.reduceat(_AXIS_BITS[axis], first)
        i = u % N
        near = np.concatenate([u, u[self.hp[i]] - 1, u[self.hn[i]] + 1, u[u >= N] - N, u[u < n_pos - N] + N])
        near = near[~act[near]]  # not active before: the positions to add (a position can come twice)
        near.sort()
        near = near[np.concatenate([[True], near[1:] != near[:-1]])] if near.size else near
        act[near] = True
        self.active = np.insert(self.active, np.searchsorted(self.active, near), near)

    def signed(self) -> np.ndarray:
        """The signed magnitudes ``(T, N, 3)`` int64 decoded so far (unknown low bits zero)."""
        out = np.zeros(self.shape, dtype=np.int64)
        idx, values = self.signed_sparse()
        out.reshape(-1)[idx] = values
        return out

    def signed_sparse(self) -> tuple[np.ndarray, np.ndarray]:
        """``(idx, values)``: the flat indices (ascending) of the coefficients known not to be zero and
        their signed magnitudes (int64): :meth:`signed` without its zeros."""
        return self.old, np.where(self.neg, -self.mag, self.mag)


#: Bit of each axis in ``_ClusterDecoder.axm``.
_AXIS_BITS = np.array([1, 2, 4], dtype=np.uint8)


def pack_levels(levels: np.ndarray) -> bytes:
    """The level table as row-to-row differences modulo LEVELS (row -1 = zeros), zlib."""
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


def estimate_planes(Qs: list[np.ndarray], layouts: list[Layout]) -> tuple[int, np.ndarray, np.ndarray]:
    """What :func:`encode_planes` would choose and roughly write, without entropy coding.

    The levels are exactly those :func:`encode_planes` chooses; each chunk's size is its information
    content under those levels (signs 1 bit each) in 32-bit words plus one word of coder state. Used
    to compare candidate quantizations quickly (an ANS stream comes within a few words of this).

    Returns
    -------
    n_planes : int
    levels : (n_planes, N_CONTEXTS) uint8 array
    chunk_bytes : (n_planes, S) int64 array, estimated byte length of every chunk
    """
    P = n_planes_of(Qs)
    clusters = [_ClusterPlanes(q, lay) for q, lay in zip(Qs, layouts, strict=True)]
    levels = np.zeros((P, N_CONTEXTS), dtype=np.uint8)
    sizes = np.zeros((P, len(Qs)), dtype=np.int64)
    lp1 = np.concatenate([[0.0], -np.log2(LEVEL_P[1:-1]), [0.0]])
    lp0 = np.concatenate([[0.0], -np.log2(1.0 - LEVEL_P[1:-1]), [0.0]])
    for row in range(P):
        p = P - 1 - row
        per = []
        for cl in clusters:
            n_c = np.zeros(N_CONTEXTS, dtype=np.int64)
            k_c = np.zeros(N_CONTEXTS, dtype=np.int64)
            _, _, newly, _ = cl.count(p, n_c, k_c)
            per.append((n_c, k_c, 0 if newly is None else newly.size))
        n_ctx = sum(x[0] for x in per)
        k_ctx = sum(x[1] for x in per)
        lev = binary_levels(
            n_ctx, k_ctx, levels[row - 1] if row else np.zeros(N_CONTEXTS, np.int64), SNAP_BITS
        )
        levels[row] = lev
        for c, (n_c, k_c, n_new) in enumerate(per):
            bits = float(k_c @ lp1[lev] + (n_c - k_c) @ lp0[lev]) + n_new
            sizes[row, c] = 4 * (int(np.ceil(bits / 32.0)) + 1) if bits > 0 else 0
    return P, levels, sizes


def plane0_contexts(mag: np.ndarray, layout: Layout) -> np.ndarray:
    """Significance context ``(T, N)`` of every position in plane 0, from magnitudes ``(T, N, 3)``.

    Plane 0's contexts depend only on which magnitudes are ``>= 2`` (significant before plane 0), so
    they do not change when magnitudes of 1 are set to 0: exactly :meth:`Layout.significance_contexts`
    of the state the coder reaches before plane 0.
    """
    return _plane0(np.asarray(mag) >= 2, layout)[0]


def _plane0(big: np.ndarray, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Plane-0 contexts ``(T, N)`` and significant axes per position ``(T, N)`` from ``big (T, N, 3)``."""
    b8 = big.view(np.int8)
    ax = b8[:, :, 0] + b8[:, :, 1]
    ax += b8[:, :, 2]
    g = ax > 0
    nb_s = np.zeros(g.shape, dtype=bool)
    hp = layout.has_prev[1:]
    nb_s[:, 1:] |= g[:, :-1] & hp
    nb_s[:, :-1] |= g[:, 1:] & hp
    nb_t = np.zeros(g.shape, dtype=bool)
    nb_t[1:] |= g[:-1]
    nb_t[:-1] |= g[1:]
    h = np.minimum(ax, 2)
    h += nb_s.view(np.int8)
    h += nb_t.view(np.int8)
    return layout.base + h, ax


def rdo_drop_ones(
    Y: np.ndarray, Q: np.ndarray, step: float, layout: Layout, rounding: float, bias: float, kappa: float,
    *, copy: bool = True,
) -> tuple[np.ndarray, float]:
    """Rate-distortion optimised quantization of the last plane (encoder only; the decoder is unchanged).

    A coefficient quantized to magnitude 1 costs its plane-0 significance bit ``-log2 p`` and a sign,
    where leaving it at 0 costs ``-log2 (1 - p)`` (``p``: the share of ones among the plane-0
    candidates of its context); it is set to 0 when the squared error that saves,
    ``y**2 - (|y| - (1 - r + bias) step)**2``, is below ``kappa * step**2`` per bit saved. Plane-0
    contexts do not depend on these decisions (:func:`plane0_contexts`), so they are exact; ``p`` is
    re-estimated after each round of decisions (three rounds; a coefficient once dropped stays 0).

    Parameters
    ----------
    Y : (T, N, 3) float array, the coefficients ``Q`` quantizes
    Q : (T, N, 3) int64 array, ``quantize(Y, step, rounding)``
    step, rounding, bias : float
    layout : Layout of ``T`` rows
    kappa : float >= 0, the rate-distortion slope in units of ``step**2`` per bit (0: nothing dropped)
    copy : bool
        False: the magnitudes are set to 0 in ``Q`` itself (a caller that made ``Q`` for this and keeps
        no other use of it: no second ``(T, N, 3)`` array).

    Returns
    -------
    Q : (T, N, 3) int64 array, a copy with some magnitudes 1 set to 0 (``Q`` itself when none is, or
        with ``copy=False``)
    extra_error2 : float, the squared error added
    """
    if kappa <= 0:
        return Q, 0.0
    # |Q| == 1 and |Q| >= 2 as masks: no (T, N, 3) int64 array of magnitudes (quantize keeps |Q| < 2**52)
    mask = Q == 1
    mask |= Q == -1
    one_idx = np.flatnonzero(mask)
    if one_idx.size == 0:
        return Q, 0.0
    np.greater_equal(Q, 2, out=mask)
    mask |= Q <= -2
    ctx, ax = _plane0(mask, layout)
    del mask
    ctx = ctx.reshape(-1)
    # plane-0 candidates: the axes of a position not significant before plane 0
    n_cand = np.bincount(ctx, weights=(3 - ax).reshape(-1), minlength=N_CONTEXTS)
    c_one = ctx[one_idx // 3]
    y = np.abs(np.asarray(Y, dtype=np.float64).reshape(-1)[one_idx])
    gain = y * y - (y - (1.0 - rounding + bias) * step) ** 2  # error saved by keeping the 1
    keep = np.ones(y.size, dtype=bool)
    for _ in range(3):
        k = np.bincount(c_one[keep], minlength=N_CONTEXTS).astype(np.float64)
        p = (k + 0.5) / (n_cand + 1.0)
        bits = np.log2((1.0 - p) / p) + 1.0  # the 1's significance and sign against a 0
        new = keep & (gain >= kappa * step * step * bits[c_one])
        if np.array_equal(new, keep):
            break
        keep = new
    if keep.all():
        return Q, 0.0
    out = Q.copy() if copy else Q
    out.reshape(-1)[one_idx[~keep]] = 0
    return out, float(gain[~keep].sum())
