"""An outline order of one panel's boundary particles built from the sampling itself (training-free recovery).

gp_data samples every edge at equal arc length, so inside an edge each boundary particle lies midway, in
chord, between its two outline neighbours, and turns little there: exactly so on straight edges and circle
arcs, to ~1e-3 on Béziers. Those *regular triples* name most outline links outright, also where a panel
is thinner than the spacing and the region's ring cannot tell its two sides apart (a side dart beside a
hem, a strap). The paths they form are joined end to end, nearest ends first, into one cycle.
:func:`gp_data.pattern.loops.panel_loops` keeps this order for a loop when it costs less than the ring's.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, depth_first_order
from scipy.spatial import cKDTree

from gp_data.geometry import polygon_area, turn_angle

# A regular triple: chords equal to this relative tolerance, turning below this (degrees), candidate
# neighbours within this radius (x spacing), at most this many of them; at most this many path ends.
CHORD_TOL = 2e-3
MAX_TURN_DEG = 50.0
RADIUS = 1.6
NEIGHBOURS = 8
MAX_ENDS = 120


def strand_cycle(p: np.ndarray, spacing: float) -> np.ndarray | None:
    """(m,) counter-clockwise order of the points p (m, 2) cm of one panel's boundary, or None when the
    regular triples do not make one cycle (a closed sub-loop, a particle claimed three times, too many ends).

    Each particle's links are those of its regular triple of least turning (a straight run beats the
    zigzag across a narrow slit, whose chords can be equal too); a link is kept when it is in the triple
    of each end that has one, and a particle without a triple (a corner) claimed by more than two is left
    out of all its claimed links.
    """
    m = len(p)
    if m < 4:
        return None
    links = _triple_links(p, spacing)
    deg = np.bincount(links.ravel(), minlength=m)
    over = deg > 2
    links = links[~(over[links[:, 0]] | over[links[:, 1]])]
    deg = np.bincount(links.ravel(), minlength=m)
    nc, comp = connected_components(_graph(links, m), directed=False)
    if len(links) > m - nc and not (nc == 1 and len(links) == m):
        return None  # a closed sub-loop (early: the final check would refuse it too)
    links = _join_ends(p, links, deg, comp, nc)
    if links is None or len(links) != m or (np.bincount(links.ravel(), minlength=m) != 2).any():
        return None
    g = _graph(links, m)
    if connected_components(g, directed=False)[0] != 1:
        return None
    order = depth_first_order(g, 0, directed=False, return_predecessors=False)  # along the cycle
    return order if polygon_area(p[order]) > 0 else np.r_[order[:1], order[1:][::-1]]


def _graph(links: np.ndarray, m: int):
    return coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(m, m)).tocsr()


def _triple_links(p: np.ndarray, spacing: float) -> np.ndarray:
    """(l, 2) int64 sorted unique links named by the particles' regular triples (see :func:`strand_cycle`)."""
    m = len(p)
    k = min(NEIGHBOURS + 1, m)
    d, nb = cKDTree(p).query(p, k=k, distance_upper_bound=RADIUS * spacing)
    d, nb = d[:, 1:], nb[:, 1:]
    a, b = np.triu_indices(k - 1, 1)
    ia, ib = nb[:, a], nb[:, b]  # (m, T) candidate triples (ia, particle, ib)
    ok = (ia < m) & (ib < m)
    ia0, ib0 = np.where(ok, ia, 0), np.where(ok, ib, 0)
    da, db = np.where(ok, d[:, a], 1.0), np.where(ok, d[:, b], 1.0)
    u, w = p[:, None] - p[ia0], p[ib0] - p[:, None]
    turn = np.degrees(turn_angle(u, w))
    regular = ok & (np.abs(da - db) <= CHORD_TOL * np.maximum(da, db)) & (turn < MAX_TURN_DEG)
    regular &= np.minimum(da, db) > 0.2 * spacing
    score = np.where(regular, turn, np.inf)
    best = np.argmin(score, axis=1)
    j = np.flatnonzero(np.isfinite(score[np.arange(m), best]))
    own = np.full((m, 2), -1, dtype=np.int64)
    own[j, 0], own[j, 1] = ia[j, best[j]], ib[j, best[j]]
    links = np.unique(np.sort(np.r_[np.c_[j, own[j, 0]], np.c_[j, own[j, 1]]], axis=1), axis=0)
    x, y = links[:, 0], links[:, 1]
    agree = ((own[x, 0] < 0) | (own[x] == y[:, None]).any(axis=1)) & ((own[y, 0] < 0) | (own[y] == x[:, None]).any(axis=1))
    return links[agree]


def _join_ends(p, links, deg, comp, nc):
    """The links plus joins of path ends, nearest pairs first, never closing a cycle before the last join
    (union-find over the paths: a Python loop over end pairs, not particles); None with too many ends."""
    ends = np.flatnonzero(deg < 2)
    if len(ends) > MAX_ENDS:
        return None
    if nc == 1 and len(ends) == 0:
        return links
    parent = np.arange(nc)

    def root(c: int) -> int:
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    iu, ju = np.triu_indices(len(ends), 1)
    dist = np.linalg.norm(p[ends[iu]] - p[ends[ju]], axis=1)
    dg, joins = deg.copy(), []
    for t in np.argsort(dist, kind="stable").tolist():
        x, y = int(ends[iu[t]]), int(ends[ju[t]])
        if dg[x] >= 2 or dg[y] >= 2:
            continue
        cx, cy = root(comp[x]), root(comp[y])
        if cx == cy and len(joins) < nc - 1:
            continue  # would close a loop before every path is in it
        parent[cx] = cy
        dg[x] += 1
        dg[y] += 1
        joins.append((x, y))
        if len(joins) == nc:
            break
    return np.vstack([links, np.asarray(joins, dtype=np.int64).reshape(-1, 2)])
