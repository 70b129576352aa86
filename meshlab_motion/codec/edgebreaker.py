"""Edgebreaker for any triangle list: the structure of a mesh as one symbol per triangle.

The encoder (:func:`encode_structure`) turns a list of non-degenerate triangles into a *closed*
surface it can traverse (:func:`closed_surface`):

* two triangles are glued along an edge when that edge has exactly two half-edges, in opposite
  directions (every other edge -- boundary, non-manifold, or joining faces of opposite orientation --
  is left open);
* a vertex is split into one *class* per fan of corners joined through glued edges (a non-manifold
  vertex becomes several classes; the labels say they are one vertex);
* every boundary loop is closed by a cone of triangles to a new apex class (Rossignac's dummy vertex;
  the decoder drops every triangle of an apex).

It then runs the Edgebreaker traversal of Rossignac ("Edgebreaker on a corner table", 2001), one
component after the other from a root triangle, writing per triangle but the roots one of
``C L E R S``. The only sequential loop of the module is that traversal (about 1 microsecond per
triangle; ``benchmarks/connectivity.py``).

The decoder (:func:`decode_structure`) is vectorized, a "wrap and zip" (Rossignac & Szymczak 1999) in
array form:

* *wrap*: the triangle tree. Triangle ``i + 1`` hangs on the right edge of triangle ``i`` after
  ``C L S``, on its left edge after ``R``; after an ``E`` it hangs on the left edge of the ``S`` whose
  right subtree the ``E`` closes -- parentheses matched with one prefix sum (``S`` = +1, ``E`` = -1);
* the edges of the tree polygon that no tree edge glues (*tokens*, two per root, one per ``C L R``,
  two per ``E``) are listed in the order of a walk around its boundary (sorted keys computed from the
  subtree extents), each typed ``+1`` (the left edge of a ``C`` and the root's edges: first seen) or
  ``-1``;
* *zip*: tokens are glued in pairs by parenthesis matching on that walk: the tokens that cross one
  level of the prefix sum pair up in walk order. For a surface of genus 0 this is the whole gluing.
  A handle shows as an ``S`` whose left branch was reached through the handle before the traversal
  came back to it (the encoder then writes ``L`` for it); the two tokens of every such edge are glued
  explicitly, which cuts and rejoins the boundary walk into cycles (a pointer rewiring, then list
  ranking), and each cycle is matched as above;
* corners joined across glued edges are one vertex: connected components of the corner graph
  (scipy), numbered by first appearance (triangle order, corner order).

The encoder runs the same decoder on what it wrote and compares; any edge the matching gets wrong is
added to the explicit pairs (a few rounds), so the structure is always exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import BitstreamError
from .entropy import (
    StreamReader,
    StreamWriter,
    batch_table_size,
    decode_uints,
    read_batches,
    read_uvarints,
    smallest_batches,
    write_batches,
    write_uvarints,
)

# Frozen on-disk symbol IDs. DO NOT CHANGE.
SYM_C, SYM_L, SYM_E, SYM_R, SYM_S = 0, 1, 2, 3, 4
N_SYMBOLS = 5
#: Rounds of "glue the wrongly matched edges explicitly" before the encoder gives up the mode.
EXPLICIT_ROUNDS = 4


def next_corner(c: np.ndarray) -> np.ndarray:
    """Next corner in its triangle (corners ``3t, 3t+1, 3t+2``)."""
    return c - c % 3 + (c % 3 + 1) % 3


def prev_corner(c: np.ndarray) -> np.ndarray:
    """Previous corner in its triangle."""
    return c - c % 3 + (c % 3 + 2) % 3


def _components(n: int, a: np.ndarray, b: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of ``n`` nodes joined by the pairs ``(a, b)``."""
    g = sp.csr_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)


def sorted_unique(x: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D integer array by sorting (numpy's hashing path is slow on large arrays)."""
    x = np.sort(np.asarray(x).ravel())
    return x[np.r_[True, x[1:] != x[:-1]]] if x.size else x


def _first_appearance(labels: np.ndarray) -> tuple[int, np.ndarray]:
    """Relabel non-negative ``labels`` so that classes are numbered in order of their first element."""
    labels = np.asarray(labels, dtype=np.int64)
    if labels.size == 0:
        return 0, labels
    n = int(labels.max()) + 1
    first = np.full(n, labels.size, dtype=np.int64)
    first[labels[::-1]] = np.arange(labels.size - 1, -1, -1)
    present = first < labels.size
    order = np.argsort(first, kind="stable")[: int(present.sum())]
    rank = np.full(n, -1, dtype=np.int64)
    rank[order] = np.arange(order.size)
    return int(order.size), rank[labels]


def _glue_classes(n_corners: int, x: np.ndarray, y: np.ndarray) -> tuple[int, np.ndarray]:
    """Vertex classes of corners when the edges opposite corners ``x`` and ``y`` are glued (pairwise):
    ``next(x) ~ prev(y)`` and ``prev(x) ~ next(y)``."""
    a = np.concatenate([next_corner(x), prev_corner(x)])
    b = np.concatenate([prev_corner(y), next_corner(y)])
    _, lab = _components(n_corners, a, b)
    return _first_appearance(lab)


# ---------------------------------------------------------------------------------------------------
# encoder: the closed surface and its traversal
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ClosedSurface:
    """A corner table with every edge glued.

    Attributes
    ----------
    opposite : (3T,) int64 array
        The corner across the edge opposite every corner (``T`` triangles, corners ``3t + j``).
    vertex : (3T,) int64 array
        Class of every corner.
    n_classes : int
    n_input : int
        Triangles ``0 .. n_input - 1`` are the input's (same order and corners); the others are cones.
    class_vertex : (n_classes,) int64 array
        Input vertex of every class, ``-1`` for a cone apex.
    """

    opposite: np.ndarray
    vertex: np.ndarray
    n_classes: int
    n_input: int
    class_vertex: np.ndarray


def closed_surface(triangles: np.ndarray) -> ClosedSurface:
    """The closed surface of non-degenerate triangles ``(T, 3) int`` (see the module docstring)."""
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    T = tri.shape[0]
    c = np.arange(3 * T, dtype=np.int64)
    f = tri.ravel()
    # edge keys lo * n + hi: vertex ids made dense first when that product could overflow
    g = f if int(f.max(initial=0)) < 1 << 31 else np.unique(f, return_inverse=True)[1].ravel()
    a, b = g[next_corner(c)], g[prev_corner(c)]  # the half-edge a -> b opposite corner c
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(g.max(initial=0)) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if T else np.zeros(0, dtype=np.int64)
    count = np.diff(np.r_[start, ks.size])
    two = start[count == 2]
    x, y = order[two], order[two + 1]
    ok = a[x] == b[y]
    x, y = x[ok], y[ok]
    opposite = np.full(3 * T, -1, dtype=np.int64)
    opposite[x], opposite[y] = y, x
    n_cls, cls = _glue_classes(3 * T, np.r_[x, y], np.r_[y, x])
    class_vertex = np.empty(n_cls, dtype=np.int64)
    class_vertex[cls] = f
    bnd = np.flatnonzero(opposite < 0)
    if bnd.size == 0:
        return ClosedSurface(opposite, cls, n_cls, T, class_vertex)
    # every class has at most one outgoing boundary half-edge (its fan is open at most once)
    out = np.full(n_cls, -1, dtype=np.int64)
    out[cls[next_corner(bnd)]] = bnd
    following = out[cls[prev_corner(bnd)]]  # the boundary half-edge after each one
    k = np.arange(bnd.size, dtype=np.int64)
    where = np.empty(3 * T, dtype=np.int64)
    where[bnd] = k
    nk = where[following]
    n_loops, loop = _components(bnd.size, k, nk)
    # cone triangle T + k over boundary corner bnd[k] (half-edge u -> w): corners (w, u, apex)
    cone = T + k
    opp = np.full(3 * (T + bnd.size), -1, dtype=np.int64)
    opp[: 3 * T] = opposite
    opp[bnd] = 3 * cone + 2
    opp[3 * cone + 2] = bnd
    opp[3 * cone + 1] = 3 * (T + nk)
    opp[3 * (T + nk)] = 3 * cone + 1
    vertex = np.empty(3 * (T + bnd.size), dtype=np.int64)
    vertex[: 3 * T] = cls
    vertex[3 * cone] = cls[prev_corner(bnd)]
    vertex[3 * cone + 1] = cls[next_corner(bnd)]
    vertex[3 * cone + 2] = n_cls + loop
    return ClosedSurface(
        opp, vertex, n_cls + n_loops, T, np.r_[class_vertex, np.full(n_loops, -1, dtype=np.int64)]
    )


@dataclass(frozen=True, eq=False)
class Traversal:
    """What the Edgebreaker traversal wrote.

    Attributes
    ----------
    tips : (T,) int64 array
        Per position of the traversal, the surface corner its triangle was entered by (its *tip*);
        decoded corner ``3p + j`` of position ``p`` is ``tip``, ``next(tip)``, ``prev(tip)`` for
        ``j = 0, 1, 2``.
    symbols : (T - K,) int64 array
        One of ``C L E R S`` per position that is not a root.
    n_components : int
        ``K``: roots (the first position of every component).
    handles : (H,) int64 array
        Symbol indices of the ``S`` written as ``L`` (their left branch was reached through a handle).
    """

    tips: np.ndarray
    symbols: np.ndarray
    n_components: int
    handles: np.ndarray


def edgebreaker(surface: ClosedSurface, roots) -> Traversal:
    """Edgebreaker traversal of ``surface`` from the root corners ``roots`` (in order; a root whose
    triangle was already visited is skipped, and every triangle left unvisited becomes a root).

    Sequential: one Python step per triangle over lists (the vectorized parts are outside).
    """
    opp = surface.opposite
    corners = np.arange(opp.size, dtype=np.int64)
    O = opp.tolist()
    RT = opp[next_corner(corners)].tolist()  # tip of the right triangle of every corner
    LT = opp[prev_corner(corners)].tolist()  # tip of the left triangle
    V = surface.vertex.tolist()
    T = len(O) // 3
    tvis = bytearray(T)
    vvis = bytearray(surface.n_classes)
    tips: list = []
    sym: list = []
    handles: list = []
    tip_add, sym_add = tips.append, sym.append
    K = 0
    pending = [int(r) for r in roots]
    while True:
        for r in pending:
            if tvis[r // 3]:
                continue
            K += 1
            tvis[r // 3] = 1
            b = r - r % 3
            vvis[V[b]] = vvis[V[b + 1]] = vvis[V[b + 2]] = 1
            tip_add(r)
            c = O[r]  # enter the triangle across the root's edge opposite its corner r
            stack = []
            while True:
                tvis[c // 3] = 1
                tip_add(c)
                v = V[c]
                if not vvis[v]:
                    vvis[v] = 1
                    sym_add(SYM_C)
                    c = RT[c]
                    continue
                cr = RT[c]
                cl = LT[c]
                if tvis[cr // 3]:
                    if not tvis[cl // 3]:
                        sym_add(SYM_R)
                        c = cl
                        continue
                    sym_add(SYM_E)
                    c = -1
                    while stack:  # back to the last S whose left branch is still unvisited
                        j, cj = stack.pop()
                        cl = LT[cj]
                        if not tvis[cl // 3]:
                            c = cl
                            break
                        sym[j] = SYM_L  # its left branch came through a handle
                        handles.append(j)
                    if c < 0:
                        break
                elif tvis[cl // 3]:
                    sym_add(SYM_L)
                    c = cr
                else:
                    stack.append((len(sym), c))
                    sym_add(SYM_S)
                    c = cr
        left = [3 * t for t in range(T) if not tvis[t]] if len(tips) < T else []
        if not left:
            break
        pending = left[:1]  # pragma: no cover - Edgebreaker visits every triangle of a closed surface
    return Traversal(
        np.array(tips, dtype=np.int64),
        np.array(sym, dtype=np.int64),
        K,
        np.array(sorted(handles), dtype=np.int64),
    )


# ---------------------------------------------------------------------------------------------------
# decoder: wrap and zip
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Wrapped:
    """The triangle tree of a symbol string and the boundary walk of its polygon.

    Attributes
    ----------
    n_triangles : int
    roots : (K,) int64 array
        Position of every component's root.
    tree : (2, T - K) int64 array
        Glued corner pairs of the tree: the parent's corner opposite the shared edge, the child's tip.
    corner : (F,) int64 array
        Tokens (the unglued edges of the polygon), in walk order, each as the decoded corner opposite it.
    kind : (F,) int64 array
        ``+1`` or ``-1`` per token.
    component : (F,) int64 array
    symbol_position : (T - K,) int64 array
        Position of every symbol's triangle.
    """

    n_triangles: int
    roots: np.ndarray
    tree: np.ndarray
    corner: np.ndarray
    kind: np.ndarray
    component: np.ndarray
    symbol_position: np.ndarray


def wrap(symbols: np.ndarray, n_components: int, *, what: str = "connectivity section") -> Wrapped:
    """The triangle tree and boundary tokens of an Edgebreaker string (``K`` components, roots not
    written). Raises ``BitstreamError`` when the string does not describe ``K`` whole components."""
    s = np.asarray(symbols, dtype=np.int64)
    K = int(n_components)
    n = s.size
    if (K == 0) != (n == 0) or (n and (s.min() < 0 or s.max() >= N_SYMBOLS)):
        raise BitstreamError(f"{what}: {n} traversal symbols for {K} components")
    if n == 0:
        z = np.zeros(0, dtype=np.int64)
        return Wrapped(0, z, np.zeros((2, 0), dtype=np.int64), z, z, z, z)
    step = np.where(s == SYM_S, 1, np.where(s == SYM_E, -1, 0))
    D = np.cumsum(step)
    # component k ends where the depth first reaches -(k + 1)
    low = np.minimum.accumulate(D)
    ends = np.flatnonzero(D < np.r_[0, low[:-1]])
    if ends.size != K or ends[-1] != n - 1:
        raise BitstreamError(f"{what}: the traversal symbols describe {ends.size} components, not {K}")
    idx = np.arange(n, dtype=np.int64)
    comp = np.searchsorted(ends, idx, side="left")
    pos = idx + comp + 1
    starts = np.r_[0, ends[:-1] + 1]
    roots = starts + np.arange(K, dtype=np.int64)
    # end of the subtree of every symbol: the first E at or after it reaching one level below
    Dprev = np.r_[0, D[:-1]]
    e_idx = np.flatnonzero(s == SYM_E)
    lo = int(D.min()) - 1
    key = (D[e_idx] - lo) * (n + 1) + e_idx
    so = np.argsort(key, kind="stable")
    key, e_sorted = key[so], e_idx[so]
    j = np.searchsorted(key, (Dprev - 1 - lo) * (n + 1) + idx)
    end = e_sorted[np.minimum(j, e_sorted.size - 1)]
    if (j >= e_sorted.size).any() or (D[end] != Dprev - 1).any():  # pragma: no cover - implied by ends
        raise BitstreamError(f"{what}: unbalanced traversal symbols")
    right = (s == SYM_C) | (s == SYM_L) | (s == SYM_S)
    sS = idx[s == SYM_S]
    left_child = end[sS + 1] + 1
    tree = np.stack(
        [
            np.concatenate([3 * roots, 3 * pos[right] + 1, 3 * pos[s == SYM_R] + 2, 3 * pos[sS] + 2]),
            np.concatenate(
                [3 * pos[starts], 3 * pos[idx[right] + 1], 3 * pos[idx[s == SYM_R] + 1], 3 * pos[left_child]]
            ),
        ]
    )
    # tokens with their walk keys (anchor position, -emitter position, slot)
    pr = pos[(s == SYM_R) | (s == SYM_E)]
    lf = (s == SYM_C) | (s == SYM_L)
    pl = pos[lf]
    pe = pos[s == SYM_E]
    anchor = np.concatenate([roots, roots, pr, pos[end[idx[lf] + 1]], pe])
    emitter = np.concatenate([roots, roots, pr, pl, pe])
    slot = np.concatenate([np.zeros(K), np.ones(K), np.zeros(pr.size), np.ones(pl.size), np.ones(pe.size)])
    corner = np.concatenate([3 * roots + 1, 3 * roots + 2, 3 * pr + 1, 3 * pl + 2, 3 * pe + 2])
    kind = np.concatenate(
        [np.ones(2 * K), -np.ones(pr.size), np.where(s[lf] == SYM_C, 1, -1), -np.ones(pe.size)]
    ).astype(np.int64)
    o = np.lexsort((slot, -emitter, anchor))
    component = np.searchsorted(roots, anchor[o], side="right") - 1
    return Wrapped(n + K, roots, tree, corner[o], kind[o], component, pos)


def zip_tokens(w: Wrapped, explicit: np.ndarray, *, what: str = "connectivity section") -> np.ndarray:
    """Partner of every token (index into the walk): the ``explicit (P, 2)`` pairs, the others matched
    (module docstring). Raises ``BitstreamError`` when they cannot be matched."""
    F = w.kind.size
    partner = np.full(F, -1, dtype=np.int64)
    explicit = np.asarray(explicit, dtype=np.int64).reshape(-1, 2)
    if explicit.size:
        x, y = explicit[:, 0], explicit[:, 1]
        if x.min() < 0 or y.min() < 0 or max(x.max(), y.max()) >= F or (x == y).any():
            raise BitstreamError(f"{what}: explicit edge pair out of range")
        if np.bincount(np.r_[x, y], minlength=F).max() > 1:
            raise BitstreamError(f"{what}: an edge in two explicit pairs")
        partner[x], partner[y] = y, x
    keep = partner < 0
    idx = np.arange(F, dtype=np.int64)
    # the walk of every component is a cycle; explicit pairs cut and rejoin it
    first = np.searchsorted(w.component, w.component, side="left")
    last = np.searchsorted(w.component, w.component, side="right") - 1
    nxt = np.where(idx == last, first, idx + 1)
    if explicit.size:
        g = np.where(keep, idx, nxt[np.maximum(partner, 0)])
        for _ in range(F.bit_length() + 2):
            g2 = g[g]
            if np.array_equal(g2, g):
                break
            g = g2
        nxt = g[nxt]  # explicit tokens glued to each other in a row close up on their own
        if not keep[nxt[keep]].all():
            raise BitstreamError(f"{what}: explicit edge pairs leave a loop without an edge")
    ki = idx[keep]
    if ki.size == 0:
        return partner
    succ = nxt[ki]
    if np.bincount(succ, minlength=F)[ki].max() != 1:  # pragma: no cover - a permutation by construction
        raise BitstreamError(f"{what}: inconsistent boundary walk")
    # cycles of the kept tokens, each started at its lowest token; rank along the cycle
    _, cyc = _components(F, ki, succ)
    n_cyc, cyc = _first_appearance(cyc[ki])
    start = np.full(n_cyc, F, dtype=np.int64)
    np.minimum.at(start, cyc, ki)
    is_start = np.zeros(F, dtype=bool)
    is_start[start] = True
    # list ranking towards the start: distance from the start along nxt, by pointer jumping on the
    # inverse walk (each kept token points to its predecessor; a start points to itself)
    pred = np.arange(F, dtype=np.int64)
    pred[succ] = ki
    pred[start] = start
    dist = np.where(is_start, 0, 1).astype(np.int64)
    ptr = pred.copy()
    for _ in range(F.bit_length() + 2):
        if is_start[ptr[ki]].all():
            break
        dist = dist + dist[ptr]
        ptr = ptr[ptr]
    rank = dist[ki]
    t = w.kind[ki]
    order = np.lexsort((rank, cyc))
    t_o = t[order]
    cyc_o = cyc[order]
    cs = np.cumsum(t_o)
    base = np.r_[0, cs][np.searchsorted(cyc_o, cyc_o, side="left")]
    pre = cs - base
    level = np.where(t_o > 0, pre, pre + 1)
    m = np.lexsort((np.arange(ki.size), level, cyc_o))
    if m.size % 2:
        raise BitstreamError(f"{what}: odd number of edges to zip")
    a, b = m[0::2], m[1::2]
    if (level[a] != level[b]).any() or (cyc_o[a] != cyc_o[b]).any() or (t_o[a] == t_o[b]).any():
        raise BitstreamError(f"{what}: edges cannot be zipped")
    ta, tb = ki[order[a]], ki[order[b]]
    partner[ta], partner[tb] = tb, ta
    return partner


def decode_structure(
    symbols: np.ndarray, n_components: int, explicit: np.ndarray, *, what: str = "connectivity section"
) -> tuple[Wrapped, np.ndarray, int, np.ndarray]:
    """Rebuild the closed surface of an Edgebreaker string.

    Returns
    -------
    wrapped : Wrapped
    partner : (F,) int64 array
        Token gluing.
    n_classes : int
    classes : (3T,) int64 array
        Vertex class of every decoded corner (``3p + j``), numbered by first appearance.
    """
    w = wrap(symbols, n_components, what=what)
    partner = zip_tokens(w, explicit, what=what)
    half = np.flatnonzero(np.arange(partner.size) < partner)
    x = np.concatenate([w.tree[0], w.corner[half]])
    y = np.concatenate([w.tree[1], w.corner[partner[half]]])
    n_cls, cls = _glue_classes(3 * w.n_triangles, x, y)
    return w, partner, n_cls, cls


def glued_opposite(w: Wrapped, partner: np.ndarray) -> np.ndarray:
    """Opposite corner of every decoded corner (``(3T,)``; every edge of the closed surface is glued)."""
    half = np.flatnonzero(np.arange(partner.size) < partner)
    x = np.concatenate([w.tree[0], w.corner[half]])
    y = np.concatenate([w.tree[1], w.corner[partner[half]]])
    opp = np.full(3 * w.n_triangles, -1, dtype=np.int64)
    opp[x], opp[y] = y, x
    return opp


# ---------------------------------------------------------------------------------------------------
# the encoder's side, end to end
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Structure:
    """What :func:`encode_structure` found: the symbols and what the decoder will rebuild.

    ``classes`` are the decoder's vertex classes of its corners and ``class_vertex`` their input
    vertex (``-1``: cone apex); ``surface_corner`` maps every decoded corner to the surface's;
    ``symbol_position`` is the traversal position of every symbol (``Wrapped.symbol_position``).
    """

    symbols: np.ndarray
    n_components: int
    explicit: np.ndarray
    n_classes: int
    classes: np.ndarray
    class_vertex: np.ndarray
    surface_corner: np.ndarray
    opposite: np.ndarray
    n_input: int
    symbol_position: np.ndarray


def encode_structure(triangles: np.ndarray) -> Structure | None:
    """Traverse non-degenerate ``triangles (T, 3)``; ``None`` if the decoder would not rebuild them
    (never seen: the explicit pairs catch what the matching misses)."""
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    surface = closed_surface(tri)
    T = surface.opposite.size // 3
    if T == 0:
        z = np.zeros(0, dtype=np.int64)
        return Structure(z, 0, np.zeros((0, 2), dtype=np.int64), 0, z, z, z, z, 0, z)
    # a root per component: its first input triangle, entered by corner 0 (the decoded corner order of
    # a root is its input order)
    tri_of = np.arange(3 * T, dtype=np.int64) // 3
    _, comp = _components(T, tri_of, surface.opposite // 3)
    first = np.full(int(comp.max()) + 1, T, dtype=np.int64)
    np.minimum.at(first, comp, np.arange(T))
    trav = edgebreaker(surface, 3 * np.sort(first))
    tips = trav.tips
    w = wrap(trav.symbols, trav.n_components)
    dc = np.arange(3 * w.n_triangles, dtype=np.int64)
    tip = tips[dc // 3]
    j = dc % 3
    surface_corner = np.where(j == 0, tip, np.where(j == 1, next_corner(tip), prev_corner(tip)))
    where = np.empty(3 * T, dtype=np.int64)
    where[surface_corner] = dc
    # the true partner of every token
    token_of = np.full(3 * T, -1, dtype=np.int64)
    token_of[w.corner] = np.arange(w.corner.size)
    true = token_of[where[surface.opposite[surface_corner[w.corner]]]]
    if (true < 0).any():  # pragma: no cover - tree edges are never tokens
        return None
    handle_tokens = token_of[3 * w.symbol_position[trav.handles] + 2]
    mark = np.zeros(true.size, dtype=bool)
    mark[handle_tokens] = True
    mark |= mark[true]
    for _ in range(EXPLICIT_ROUNDS):
        xs = np.flatnonzero(mark & (np.arange(true.size) < true))
        explicit = np.stack([xs, true[xs]], axis=1)
        try:
            partner = zip_tokens(w, explicit)
        except BitstreamError:
            partner = None
        if partner is not None and np.array_equal(partner, true):
            break
        wrong = np.ones(true.size, dtype=bool) if partner is None else partner != true
        mark |= wrong | wrong[true]
    else:
        return None
    half = np.flatnonzero(np.arange(true.size) < true)
    x = np.concatenate([w.tree[0], w.corner[half]])
    y = np.concatenate([w.tree[1], w.corner[true[half]]])
    # the decoder glues the tree and the tokens exactly as the surface: its classes are the surface's
    # (decode_structure's components), numbered by first appearance
    sv = surface.vertex[surface_corner]
    n_cls, cls = _first_appearance(sv)
    class_vertex = np.empty(n_cls, dtype=np.int64)
    class_vertex[cls] = surface.class_vertex[sv]
    opp = np.full(3 * w.n_triangles, -1, dtype=np.int64)
    opp[x], opp[y] = y, x
    return Structure(
        trav.symbols, trav.n_components, explicit, n_cls, cls, class_vertex, surface_corner, opp,
        surface.n_input, w.symbol_position,
    )


# ---------------------------------------------------------------------------------------------------
# the symbols: static models with contexts the decoder knows before each batch
# ---------------------------------------------------------------------------------------------------

#: Most dyadic levels of the symbol model (see :func:`encode_symbols`).
MAX_SYMBOL_LEVELS = 6


def encode_symbols(symbols: np.ndarray) -> bytes:
    """Edgebreaker symbols, entropy-coded: byte ``levels``, §11 integers of the count tables (one row
    of 5 for the first batch, then per level 30 rows of 5: context = symbols ``2^j`` before and after;
    ``entropy.batch_counts``), the ANS stream of the batches in order. The encoder keeps the number of
    levels that codes smallest."""
    s = np.asarray(symbols, dtype=np.int64)
    n = s.size
    zero = np.zeros(n, dtype=np.int64)
    levels, tab, batches = smallest_batches(
        s, zero, 1, N_SYMBOLS, N_SYMBOLS, range(0, min(MAX_SYMBOL_LEVELS, max(n - 1, 0).bit_length()) + 1)
    )
    w = StreamWriter()
    write_batches(w, s, batches)
    return bytes([levels]) + write_uvarints([len(tab)]) + tab + w.finish()


def decode_symbols(buf: bytes, n: int, *, what: str = "connectivity section") -> np.ndarray:
    """Inverse of :func:`encode_symbols` for ``n`` symbols."""
    if not buf:
        raise BitstreamError(f"{what}: empty symbol block")
    levels = buf[0]
    if levels > MAX_SYMBOL_LEVELS:
        raise BitstreamError(f"{what}: {levels} symbol levels")
    (tl,), pos = read_uvarints(buf, 1, 1, what=what)
    if pos + tl > len(buf):
        raise BitstreamError(f"{what}: truncated symbol tables")
    size = batch_table_size(n, 1, N_SYMBOLS, N_SYMBOLS, levels)
    tables = decode_uints(buf[pos : pos + tl], size, what=what)
    r = StreamReader(buf[pos + tl :], what=what)
    sym = read_batches(r, tables, n, np.zeros(n, dtype=np.int64), 1, N_SYMBOLS, N_SYMBOLS, levels, what)
    r.end()
    return sym
