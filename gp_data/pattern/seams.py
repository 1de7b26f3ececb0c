"""Stitches of a recovered pattern (training-free recovery, step 3): which recovered edges are sewn together.

Two rules, chosen by the 3D side (docs/patterns.md):

* coincidence (a drape, or any 3D side where stitched edges meet): edge A is sewn to edge B when most of
  A's interior particles coincide in 3D with B's and vice versa;
* rigid placement (GarmentCode's box placement keeps panels apart, so nothing coincides): gp_data samples
  both edges of a stitch with the same number of segments, so edges are paired among those with equal
  segment counts, by the distance of their placed samples with z (the front/back separation) scaled down,
  in a global one-to-one assignment.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gp_data.pattern import curves
from gp_data.pattern.loops import Loops


def coincidence_pairs(lp: Loops, v: np.ndarray, edge_of: np.ndarray, segments: np.ndarray,
                      pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """(s, 2) int64 edge pairs whose interior particles coincide in 3D (mutual majority, mutual best).

    v : (L,) bool loop vertices; edge_of : (L,) int64; segments : (e,) int64 segments per edge;
    pa, pb : seam pairs of loop positions (:func:`gp_data.pattern.loops.seam_pairs`)
    """
    n_e = len(segments)
    inner = ~v[pa] & ~v[pb]
    ea, eb = edge_of[pa[inner]], edge_of[pb[inner]]
    ok = (ea >= 0) & (eb >= 0) & (ea != eb)
    if not ok.any():
        return np.zeros((0, 2), np.int64)
    codes, cnt = np.unique(ea[ok] * n_e + eb[ok], return_counts=True)
    a, c = codes // n_e, codes % n_e
    good = cnt >= 0.5 * np.maximum(segments[a] - 1, 1)
    a, c, cnt = a[good], c[good], cnt[good]
    if len(a) == 0:
        return np.zeros((0, 2), np.int64)
    order = np.lexsort((c, -cnt, a))  # per edge: most votes first, then the lower partner id
    a, c = a[order], c[order]
    first = np.r_[True, a[1:] != a[:-1]]
    best = np.full(n_e, -1, dtype=np.int64)
    best[a[first]] = c[first]
    e = np.flatnonzero(best >= 0)
    mutual = e[(best[best[e]] == e) & (e < best[e])]
    return np.stack([mutual, best[mutual]], axis=1).astype(np.int64)


def endpoint_pairs(first: np.ndarray, last: np.ndarray, loop: np.ndarray, segments: np.ndarray,
                   pa: np.ndarray, pb: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """(s, 2) int64 pairs of the edges left by :func:`coincidence_pairs` whose two ends coincide in 3D with
    the two ends of one edge of another loop, each the other's only such edge.

    A seam of one particle segment has no interior particle to vote with (a cuff's side seam, a collar's
    short end): only its ends meet. Both edges must be free (``taken`` (t,) int64 edges already paired: a
    cuff's front and back halves share their ends at the sleeve too, but each is sewn to the sleeve) and span
    one segment each: longer edges whose interior particles did not vote are no seam (an open hem's front and
    back halves share their ends; on GarmentCode's box meshes of the 300 gcd-specs, allowing them added 390
    wrong pairs and 1 right one).

    first, last : (e,) int64 loop positions of each edge's ends; loop, segments : (e,) int64;
    pa, pb : seam pairs of loop positions (:func:`gp_data.pattern.loops.seam_pairs`)
    """
    free = np.setdiff1d(np.flatnonzero(segments == 1), taken)
    if len(free) < 2 or len(pa) == 0:
        return np.zeros((0, 2), np.int64)
    n = int(max(first.max(), last.max(), pa.max(), pb.max())) + 1
    codes = np.unique(pa * n + pb)
    meet = lambda x, y: np.isin(x[:, None] * n + y[None, :], codes)  # (m, m) over the free one-segment edges
    s, t = first[free], last[free]
    ends = ((meet(s, t) & meet(t, s)) | (meet(s, s) & meet(t, t))) & (loop[free][:, None] != loop[free][None, :])
    one = ends.sum(axis=1) == 1
    i = np.flatnonzero(one)
    j = np.argmax(ends[i], axis=1)
    keep = one[j] & (i < j)
    return np.stack([free[i[keep]], free[j[keep]]], axis=1).astype(np.int64)


def loop_adjacency(loop: np.ndarray) -> np.ndarray:
    """(e, e) bool: edges consecutive on their loop (a loop's last edge and its first included).

    loop : (e,) int64, the loop of each edge, edges listed in loop order (loops contiguous)
    """
    idx = np.arange(len(loop))
    head = np.r_[True, loop[1:] != loop[:-1]]
    tail = np.r_[loop[1:] != loop[:-1], True]
    first = np.flatnonzero(head)[np.cumsum(head) - 1]
    nxt = np.where(tail, first, idx + 1)
    adj = np.zeros((len(loop), len(loop)), dtype=bool)
    adj[idx, nxt] = adj[nxt, idx] = True
    np.fill_diagonal(adj, False)
    return adj


def rigid_pairs(segments: np.ndarray, lengths: np.ndarray, samples: np.ndarray, outward: np.ndarray,
                loop: np.ndarray, adjacent: np.ndarray, z_weight: float = 0.3,
                dart_length: float = 0.02, ends: np.ndarray | None = None,
                seed: tuple | None = None, godets: bool = True,
                connected: bool = True, single: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Edge pairs for a rigidly placed garment, each edge in at most one stitch, and their orientations.

    GarmentCode's box placement puts a front and a back panel at about the same (x, y) with different z, and
    the other panels near where they attach (in x, y). The cost of a candidate pair is the mean distance of
    the two edges' aligned samples (best of both orientations) with z scaled by ``z_weight``. Candidates: edges
    of equal segment count (gp_data samples both sides of a seam with the same count, whatever their lengths:
    gathers), on different loops, or on one loop only as a dart (adjacent edges of equal length, relative
    difference under ``dart_length``, whose outward normals oppose and face each other across the gap: every
    same-panel stitch of the gcd-specs is one); not mirror images off the symmetry plane whose edges have
    front/back twins (:func:`_crossed_twins`), nor two panels' edges that would fold one onto the other
    (:func:`_vees`, :func:`_half_facing`). A notch that a wedge of another panel fills is a godet slit,
    sewn to the wedge (:func:`_godets`), not a dart. The assignment: scipy's ``linear_sum_assignment`` on the
    symmetric cost (an edge may stay single at the cost of a pair ``single`` cm apart), its mutual pairs first
    (coincident ones, then longer edges: a short edge has many partners at about the same cost, so a validity
    conflict refuses the short edge's pair), then the candidate pairs left, greedily
    by increasing cost (a symmetric assignment may return longer cycles); with ``ends``, a pair GarmentCode's
    mesher would refuse is passed over. Last, the pairing is changed until the garment is one piece
    (:func:`connect`). Measured on the true patterns of the 300 gcd-specs (``benchmarks/rigid_stitch_cues.py``):
    0.936 of the stitches with the validity step, 0.938 without (0.883 / 0.890 before the godets, the order,
    the pieces, the mirror, fold and single rules; 0.62 for the greedy placed-midpoint rule before them all, 0.74
    for the sample distance with z unscaled).

    segments : (e,) int64; lengths : (e,) float64 cm
    samples : (e, k, 3) float64 cm, each edge's placed points at k equal arc-length fractions, start to end
    outward : (e, 3) float64, each edge's outward in-plane unit normal in 3D (at its middle)
    loop : (e,) int64, the loop (panel) of each edge; adjacent : (e, e) bool, edges consecutive on a loop
    ends : (e, 2) int64 vertex ids (start, end) of each edge, optional: then a pair GarmentCode's box mesher
        would refuse (an edge collapsing to one vertex, two vertices of one panel joined, :class:`_VertexMerge`)
        is passed over, and a pair whose placed ends give an invalid orientation is joined the other way
    seed : (ends (q, 2, 2), loops (q, 2), same (q,)) of stitches already made (by coincidence), optional: the
        validity starts from what they join (GarmentCode joins all stitches at once)
    godets, connected : the godet rule and :func:`connect` (off only to measure them)
    single : cm, the assignment's cost of leaving an edge single (z scaled, as the pair costs)

    Returns
    -------
    pairs : (s, 2) int64, sorted; same : (s,) bool, each pair's edges joined start-to-start (run the same way)
    """
    e = len(segments)
    if e < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0, bool)
    cost, ok, dart, notch, rel = _candidates(segments, lengths, samples, outward, loop, adjacent, z_weight,
                                             dart_length)
    godet = _godets(dart, adjacent & ~notch, loop, segments, rel, cost, ok) if godets else []
    if godet:  # their edges are taken: out of the assignment, and their notches are no darts
        taken = np.zeros(e, dtype=bool)
        taken[np.asarray(godet).reshape(-1)] = True
        ok = ok & ~taken[:, None] & ~taken[None]
    c = np.where(ok, cost, 1e9)
    # an edge may stay single in the assignment at the cost of a pair ``single`` cm apart: unsewn edges (hems,
    # necklines) no longer crowd true pairs out, and the greedy fill below pairs what is left anyway
    np.fill_diagonal(c, single)
    r, s = linear_sum_assignment(c)
    keep = (r < s) & (s[s] == r) & ok[r, s]
    # coincident pairs first, then longer edges: their pair is the surer one (a short edge has many partners at
    # about the same cost), so a validity conflict refuses the short edge's pair (Stitch Acc on the true
    # patterns of every 3rd gcd-spec 0.880 -> 0.888, against 0.889 without the validity step; a collar's
    # centre seam was refused after a longer pair had joined its ends 19 times on the 300)
    first = godet + sorted(zip(r[keep].tolist(), s[keep].tolist()),
                           key=lambda q: (cost[q] > 0.05, -segments[q[0]], cost[q]))
    a, b = np.nonzero(np.triu(ok, k=1))
    rest = [(int(a[i]), int(b[i])) for i in np.argsort(cost[a, b], kind="stable").tolist()]
    seed = seed if seed is not None else (np.zeros((0, 2, 2), np.int64), np.zeros((0, 2), np.int64),
                                          np.zeros(0, bool))

    def join(order: list, greedy: bool):
        """The pairs of ``order`` joined in turn (an edge once; with ``ends``, what the mesher accepts): greedy,
        (pairs, orientations); else the orientations, or None as soon as one is refused."""
        merge = _VertexMerge.seeded(ends, loop, seed) if ends is not None else None
        used = np.zeros(e, dtype=bool)
        out, same = [], []
        for x, y in order:
            if used[x] or used[y]:
                continue
            geo = same_direction(samples[x], samples[y])
            if merge is not None:
                geo = merge.add(x, y, geo)
                if geo is None:
                    if not greedy:
                        return None
                    continue
            used[x] = used[y] = True
            out.append((x, y))
            same.append(geo)
        return (out, same) if greedy else same

    out, same = join(first + rest, greedy=True)  # the assignment's pairs, then greedy over the candidates left
    if connected:
        out, same = connect(out, same, cost, ok, loop, seed[1].reshape(-1, 2), lambda q: join(q, greedy=False))
    order = np.lexsort(np.asarray(out, dtype=np.int64).reshape(-1, 2).T[::-1])
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)[order], np.asarray(same, dtype=bool)[order]


def _candidates(segments, lengths, samples, outward, loop, adjacent, z_weight: float, dart_length: float):
    """The pair costs and candidate masks of :func:`rigid_pairs` (its parameters).

    Returns cost (e, e) float64 cm (inf where the segment counts differ), ok (e, e) bool the candidates,
    dart and notch (e, e) bool, rel (e, e) float64 the relative length differences.
    """
    e = len(segments)
    w = np.array([1.0, 1.0, z_weight])
    # sample distances only for the (ordered) pairs of equal segment count, the only candidates: an (e, e, k, 3)
    # difference array would be ~400 MB for a garment of 37 panels of 37 edges
    pairable = (segments[:, None] == segments[None]) & ~np.eye(e, dtype=bool)
    i, j = np.nonzero(pairable)
    cost = np.full((e, e), np.inf)
    cost[i, j] = np.minimum(np.linalg.norm((samples[i] - samples[j]) * w, axis=-1).mean(-1),
                            np.linalg.norm((samples[i] - samples[j][:, ::-1]) * w, axis=-1).mean(-1))
    rel = np.abs(lengths[:, None] - lengths[None]) / np.maximum(np.maximum(lengths[:, None], lengths[None]), 1e-9)
    # a dart is a notch: its sides' outward normals oppose and face each other across the gap (a narrow
    # convex wedge, a godet insert's tip, has opposing normals too, facing away)
    ai, aj = np.nonzero(adjacent & (outward @ outward.T < -0.5))
    notch = np.zeros((e, e), dtype=bool)
    notch[ai, aj] = _outer_side(samples, outward, ai, aj)
    notch &= notch.T
    dart = notch & (rel < dart_length)
    apart = loop[:, None] != loop[None]
    ok = pairable & (apart | dart) & ~_crossed_twins(samples, i, j) & ~(_vees(samples, i, j) & apart)
    ok &= ~(_half_facing(samples, outward, i, j) & apart)
    return cost, ok, dart, notch, rel


def connect(pairs: list, same: list, cost: np.ndarray, ok: np.ndarray, loop: np.ndarray, seed_loops: np.ndarray,
            replay, tries: int = 64) -> tuple[list, list]:
    """Change the rigid pairs until the panels they and the coincident stitches join are one piece.

    Every one of the 300 gcd-specs is one connected garment (its stitch graph over panels), while the
    cheapest pairing leaves 46 of them in pieces: a sleeve's front and back caps sewn to each other instead of
    to the torso's armholes, whose front and back are sewn to each other in turn (the front/back twins are as
    near as the true partners); a godet insert sewn to its twin. While there is more than one piece, the
    cheapest move (added cost) that joins two pieces is made, among: pairing two free edges of different pieces;
    re-pairing one end of a pair with a free edge of another piece (its old partner is freed); exchanging the
    partners of two pairs of different pieces (both ways). A move is taken only when it lowers the number of
    pieces and ``replay`` (the validity of the whole new list, in order) accepts it; of each round's moves the
    ``tries`` cheapest are tried. Python over rounds and tried moves; the moves themselves are numpy.

    pairs : list of (a, b) edge pairs; same : their orientations; cost, ok : (e, e) the pair costs and the
    candidate mask of :func:`rigid_pairs`; loop : (e,) int64 each edge's loop; seed_loops : (q, 2) the loops
    the coincident stitches join; replay : callable(list of pairs) -> list of orientations, or None when
    GarmentCode's mesher would refuse the list
    """
    present = np.unique(np.r_[loop, seed_loops.reshape(-1)])
    n = int(present.max()) + 1 if len(present) else 0
    while pairs:
        links = np.vstack([seed_loops, loop[np.asarray(pairs)]])
        comp = _components(links, n)
        pieces = len(np.unique(comp[present]))
        if pieces == 1:
            break
        for _, drop, add in _connecting_moves(pairs, cost, ok, comp[loop], tries):
            new = [p for i, p in enumerate(pairs) if i not in drop] + add
            if len(np.unique(_components(np.vstack([seed_loops, loop[np.asarray(new)]]), n)[present])) >= pieces:
                continue
            got = replay(new)
            if got is not None:
                pairs, same = new, got
                break
        else:
            break
    return pairs, same


def _components(links: np.ndarray, n: int) -> np.ndarray:
    """(n,) int component label of each loop joined by ``links`` (k, 2) loop pairs."""
    g = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def _connecting_moves(pairs: list, cost: np.ndarray, ok: np.ndarray, piece: np.ndarray, k: int) -> list:
    """The k cheapest moves joining two pieces: [(added cost, indices of the pairs dropped, pairs added)]."""
    p = np.asarray(pairs, dtype=np.int64)
    used = np.zeros(len(piece), dtype=bool)
    used[p.reshape(-1)] = True
    free = np.flatnonzero(~used)
    c = np.where(ok, cost, np.inf)
    old = c[p[:, 0], p[:, 1]]
    fixed = ~np.isfinite(old)  # pairs made outside the candidates (godets) stay as they are
    delta, kind, first, second = [], [], [], []

    def collect(d, m, code):  # candidate moves (i, j) where m holds
        i, j = np.nonzero(m & np.isfinite(d))
        delta.append(d[i, j])
        kind.append(np.full(len(i), code))
        first.append(i)
        second.append(j)

    # 0: two free edges of different pieces
    collect(c[np.ix_(free, free)], np.triu(ok[np.ix_(free, free)] & (piece[free][:, None] != piece[free][None]), k=1), 0)
    # 1: one end of a pair re-paired with a free edge of another piece (its partner freed)
    end = p.reshape(-1)
    with np.errstate(invalid="ignore"):  # inf - inf where a pair is fixed: left out by the mask
        collect(c[np.ix_(end, free)] - np.repeat(old, 2)[:, None],
                ok[np.ix_(end, free)] & (piece[end][:, None] != piece[free][None]) & ~np.repeat(fixed, 2)[:, None], 1)
    # 2, 3: the partners of two pairs of different pieces exchanged, (x_i, x_j) + (y_i, y_j) or (x_i, y_j) + (y_i, x_j)
    x, y = p[:, 0], p[:, 1]
    apart = np.triu((piece[x][:, None] != piece[x][None]) & ~fixed[:, None] & ~fixed[None], k=1)
    for code, (u, v) in ((2, (x, y)), (3, (y, x))):
        with np.errstate(invalid="ignore"):
            collect(c[np.ix_(x, u)] + c[np.ix_(y, v)] - old[:, None] - old[None], apart, code)
    delta, kind, first, second = map(np.concatenate, (delta, kind, first, second))
    out = []
    for t in np.argsort(delta, kind="stable")[:k].tolist():  # ties keep the order above
        a, b = int(first[t]), int(second[t])
        if kind[t] == 0:
            out.append((delta[t], (), [_sorted(free[a], free[b])]))
        elif kind[t] == 1:
            out.append((delta[t], (a // 2,), [_sorted(end[a], free[b])]))
        else:
            u, v = (x, y) if kind[t] == 2 else (y, x)
            out.append((delta[t], (a, b), [_sorted(x[a], u[b]), _sorted(y[a], v[b])]))
    return out


def _godets(dart: np.ndarray, convex: np.ndarray, loop: np.ndarray, segments: np.ndarray, rel: np.ndarray,
            cost: np.ndarray, ok: np.ndarray, tol: float = 1e-2) -> list:
    """Godet inserts: the notches (two adjacent equal edges of a panel whose outward normals oppose, a dart's
    shape) that a wedge of another panel fills, as edge pairs [(notch side, wedge side), ...].

    A wedge is two adjacent edges of another panel that are no notch (``convex``), with the notch sides'
    segment counts and lengths (relative difference under ``tol``; stitched sides of equal length are equal to
    rounding). On the true patterns of the 300 gcd-specs no dart has such a wedge at 1e-3 (1,404 darts; 8 at
    1e-2), and 173 of the 235 other notches do: GarmentCode's godet slits, whose inserts it lays out in a row
    wider than the skirt, so that the placed distance pairs an insert with its front/back twin and the slit's
    sides with each other. Notches are matched to wedges one-to-one by a linear assignment on the squared sum
    of the two sides' pair costs (the inserts' row keeps the slits' order; squared, the matching keeps it too).
    Python over notches and wedges (a few per garment).
    """
    na, nb = np.nonzero(np.triu(dart, k=1))
    if not len(na):
        return []
    wa, wb = np.nonzero(convex)  # both orders of each adjacent pair
    fill = []  # (notch k, wedge (c, d)) with c sewn to na[k], d to nb[k]
    for k, (a, b) in enumerate(zip(na.tolist(), nb.tolist())):
        m = ((loop[wa] != loop[a]) & (segments[wa] == segments[a]) & (segments[wb] == segments[b])
             & (rel[a, wa] < tol) & (rel[b, wb] < tol) & ok[a, wa] & ok[b, wb])
        fill += [(k, int(c), int(d)) for c, d in zip(wa[m].tolist(), wb[m].tolist())]
    if not fill:
        return []
    wedges = sorted({tuple(sorted((c, d))) for _, c, d in fill})
    col = {w: i for i, w in enumerate(wedges)}
    rows = sorted({k for k, _, _ in fill})
    row = {k: i for i, k in enumerate(rows)}
    big = 1e18
    m = np.full((len(rows), len(wedges)), big)
    side = {}
    for k, c, d in fill:
        i, j = row[k], col[tuple(sorted((c, d)))]
        v = (cost[na[k], c] + cost[nb[k], d]) ** 2
        if v < m[i, j]:
            m[i, j], side[(i, j)] = v, (c, d)
    r, q = linear_sum_assignment(m)
    out = []
    for i, j in zip(r.tolist(), q.tolist()):
        if m[i, j] < big:
            c, d = side[(i, j)]
            out += [_sorted(na[rows[i]], c), _sorted(nb[rows[i]], d)]
    return out


def _vees(samples: np.ndarray, i: np.ndarray, j: np.ndarray, tol: float = 0.02) -> np.ndarray:
    """Candidate pairs (i, j) of two panels that meet at one end only (within ``tol`` cm) and part (a V), or
    straight ones on one line that do not overlap.

    Sewing them would fold the two panels onto each other from the point they share (a dart across two panels):
    on the true patterns of the 300 gcd-specs no stitch is one (434 stitches meet at both ends, the centre seams
    of halves placed side by side; of the 1,179 pairs of equal segment counts that meet at one end, none is a
    stitch, and the rule without this test took 389 of them; of the 711 straight pairs on one line apart, none
    is a stitch, and the rule took 112 of them). Darts, on one panel, are left to the dart rule.

    samples : (e, k, 3) float64 cm placed edge samples; i, j : (c,) int64 the candidate pairs
    Returns (e, e) bool.
    """
    e = len(samples)
    ends = samples[:, [0, -1]]  # (e, 2, 3)
    d = np.linalg.norm(ends[i][:, :, None] - ends[j][:, None], axis=-1).reshape(-1, 4)  # (c, 4): ss, se, es, ee
    near = d.argmin(1)
    other = d[np.arange(len(d)), 3 - near]  # the distance of the two other ends
    out = np.zeros((e, e), dtype=bool)
    out[i, j] = (d.min(1) < tol) & (other > 5 * tol)
    # two straight edges on one line that do not overlap (stacked strips' sides): the same fold
    chord = ends[:, 1] - ends[:, 0]
    length = np.linalg.norm(chord, axis=1)
    t = chord / np.maximum(length, 1e-9)[:, None]
    rel = samples - ends[:, :1]
    straight = np.linalg.norm(rel - (rel @ t[:, :, None]) * t[:, None], axis=-1).max(1) < tol
    m = straight[i] & straight[j]
    a, b = i[m], j[m]
    rb = samples[b] - ends[a, :1]  # (c', k, 3) b's samples from a's start
    along = np.einsum("cki,ci->ck", rb, t[a])
    online = np.linalg.norm(rb - along[..., None] * t[a][:, None], axis=-1).max(1) < 2 * tol
    lo, hi = along[:, [0, -1]].min(1), along[:, [0, -1]].max(1)
    apart = (np.minimum(length[a], hi) - np.maximum(0.0, lo)) < -tol
    out[a, b] |= online & apart
    return out & out.T


def _outer_side(samples: np.ndarray, outward: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(c,) bool: edge b[k]'s middle lies on edge a[k]'s outer side (along a's outward normal)."""
    mid = samples[:, samples.shape[1] // 2]
    return ((mid[b] - mid[a]) * outward[a]).sum(1) > 0


def _half_facing(samples: np.ndarray, outward: np.ndarray, i: np.ndarray, j: np.ndarray,
                 tol: float = 0.05) -> np.ndarray:
    """Candidate pairs (i, j) of two panels in one plane, apart, of which only one edge has the other on its
    outer side: sewing them would fold one panel over. On the true patterns of the 300 gcd-specs none of these
    is a stitch (1,190 coplanar stitches: 434 coincide, 721 face each other both ways, 35 neither), and the rule
    took 42; without them Stitch Acc of the rule 0.9304 -> 0.9356.

    samples : (e, k, 3) float64 cm placed edge samples; outward : (e, 3) in-plane outward unit normals
    i, j : (c,) int64 the candidate pairs (both orders); tol : cm
    Returns (e, e) bool.
    """
    e = len(samples)
    mid = samples[:, samples.shape[1] // 2]
    normal = np.cross(outward, samples[:, -1] - samples[:, 0])  # the panel's normal, from the edge's own frame
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    d = mid[j] - mid[i]
    plane = (np.abs((normal[i] * normal[j]).sum(1)) > 0.999) & (np.abs((d * normal[i]).sum(1)) < tol)
    outer = np.zeros((e, e), dtype=bool)
    outer[i, j] = _outer_side(samples, outward, i, j)
    out = np.zeros((e, e), dtype=bool)
    out[i, j] = plane & (np.linalg.norm(d, axis=1) > tol)
    return out & out.T & (outer ^ outer.T)


def _crossed_twins(samples: np.ndarray, i: np.ndarray, j: np.ndarray, tol: float = 0.1) -> np.ndarray:
    """Candidate pairs (i, j) that a garment's symmetry rules out: mirror images off the symmetry plane whose
    edges both have front/back twins.

    GarmentCode builds left and right halves as mirror images (x -> 2 x0 - x, x0 the mean placed x) and front
    and back panels as twins (the same x, y, another z). Where two twin edges mirror two other twin edges
    (a pants leg's inner seams, front and back, beside the other leg's), the mirror pairs lie nearer than the
    twins but never are the stitch on the true patterns of the 300 gcd-specs (of such quads off the plane, 0
    sewn as mirrors, 465 as twins); mirror pairs on the plane (centre seams) are sewn, and are kept. Rigid
    rule on the true patterns, all 300: Stitch Acc 0.9147 -> 0.9181.

    samples : (e, k, 3) float64 cm placed edge samples; i, j : (c,) int64 the candidate pairs (both orders)
    tol : cm, the largest sample distance of a twin or mirror match (exact placements match to ~1e-6)
    Returns (e, e) bool.
    """
    e = len(samples)
    x0 = samples[..., 0].mean()
    refl = samples.copy()
    refl[..., 0] = 2 * x0 - refl[..., 0]

    def far(p, q):  # largest sample distance (per axis), best of both orientations: (c,)
        return np.minimum(np.abs(p - q).max(-1).max(-1), np.abs(p - q[:, ::-1]).max(-1).max(-1))

    twin = np.zeros((e, e), dtype=bool)
    twin[i, j] = (far(samples[i, :, :2], samples[j, :, :2]) < tol) & (
        np.abs(samples[i, :, 2].mean(-1) - samples[j, :, 2].mean(-1)) > 10 * tol)
    off = np.abs(samples[..., 0] - x0).mean(-1) > 5 * tol
    mirror = np.zeros((e, e), dtype=bool)
    mirror[i, j] = (far(samples[i], refl[j]) < tol) & off[i] & off[j]
    has = twin.any(1)
    return mirror & has[:, None] & has[None]


def _sorted(a, b) -> tuple:
    return (int(min(a, b)), int(max(a, b)))


def same_direction(pa: np.ndarray, pb: np.ndarray):
    """Whether placed edges pa, pb (..., k, 3) run the same way: start near start and end near end.
    bool for one pair, (...,) bool array for a stack of pairs."""
    sa, ea, sb, eb = pa[..., 0, :], pa[..., -1, :], pb[..., 0, :], pb[..., -1, :]
    d = lambda x, y: np.linalg.norm(x - y, axis=-1)
    out = d(sa, sb) + d(ea, eb) < d(sa, eb) + d(ea, sb)
    return bool(out) if out.ndim == 0 else out


class _VertexMerge:
    """The vertex identifications a set of stitches makes, as GarmentCode's box mesher makes them, to refuse a
    stitch it would reject (``StitchingError``): an edge whose two ends become one vertex, or two vertices of
    one panel joined other than by a dart's own stitch. A stitch joins its edges' ends in the orientation of
    their placed ends, or the other one when only that keeps the stitching valid (a short edge placed across
    its partner). Python over edges and their end vertices.

    ends : (e, 2) int64 vertex ids (start, end) of each edge; loop : (e,) int64
    """

    @classmethod
    def seeded(cls, ends: np.ndarray, loop: np.ndarray, seed: tuple) -> "_VertexMerge":
        """A merge of edges ``ends`` (e, 2) on ``loop`` (e,) that has joined the seed stitches (ends (q, 2, 2),
        loops (q, 2), same (q,)) first; the seed's edges get ids e, e + 1, ..."""
        q_ends, q_loop, q_same = seed
        e = len(ends)
        m = cls(np.vstack([ends, q_ends.reshape(-1, 2)]), np.r_[loop, q_loop.reshape(-1)])
        for i, sm in enumerate(q_same.tolist()):
            m.add(e + 2 * i, e + 2 * i + 1, bool(sm))
        return m

    def __init__(self, ends: np.ndarray, loop: np.ndarray):
        self.ends = ends
        self.loop_of = {}
        for (u, v), q in zip(ends.tolist(), loop.tolist()):
            self.loop_of[u] = self.loop_of[v] = q
        self.group = {u: frozenset([u]) for u in self.loop_of}  # vertex -> the vertices it is joined with
        self.darts: set = set()
        self.stitched: list = []

    def add(self, a: int, b: int, same: bool):
        """Join edges a and b, running the same way (``same``) or else the other way if only that is valid;
        returns the orientation used, or None (nothing joined) when neither is valid."""
        for s in (same, not same):
            if self._try(a, b, s):
                return s
        return None

    def _try(self, a: int, b: int, same: bool) -> bool:
        (ua, va), (ub, vb) = self.ends[a].tolist(), self.ends[b].tolist()
        group, darts = dict(self.group), set(self.darts)
        for u, v in ([(ua, ub), (va, vb)] if same else [(ua, vb), (va, ub)]):
            if self.loop_of[u] == self.loop_of[v] and u != v:
                darts.add(frozenset([u, v]))
            g = group[u] | group[v]
            for w in g:
                group[w] = g
        for x in self.stitched + [a, b]:  # no edge may collapse to one vertex
            u, v = self.ends[x].tolist()
            if v in group[u]:
                return False
        for g in {group[u] for u in (ua, va, ub, vb)}:  # two vertices of one panel: only a dart's ends
            by_loop: dict = {}
            for w in g:
                by_loop.setdefault(self.loop_of[w], []).append(w)
            if any(len(ws) > 2 or (len(ws) == 2 and frozenset(ws) not in darts) for ws in by_loop.values()):
                return False
        self.group, self.darts = group, darts
        self.stitched += [a, b]
        return True


def right_wrong(ends_a: np.ndarray, ends_b: np.ndarray, outward_a: bool, outward_b: bool,
                same: bool | None = None) -> bool:
    """GarmentCode's ``right_wrong`` flag of a stitch from its edges' placed ends.

    ends_a, ends_b : (2, 3) float64 cm, (start, end) of each edge in 3D. GarmentCode joins a stitch's
    edges start-to-end unless it is flagged (start-to-start); the export may reverse either loop to
    restore GarmentCode's winding (``outward_*`` = :func:`gp_data.pattern.tensor.faces_outward`), which
    flips that edge. Measured against the true flags of the stitches recovered correctly: 163/176 agree
    on the 12 drapes, 278/285 on 15 gcd-specs; GarmentCode's box mesher meshes 11/12 recovered drapes with
    this sense (5/12 with the opposite one).

    same : the orientation when it is known otherwise (:func:`rigid_pairs`' choice), else from the ends
    """
    if same is None:
        same = same_direction(np.asarray(ends_a), np.asarray(ends_b))
    return bool(same) ^ (not outward_a) ^ (not outward_b)


def chain_splits(lp: Loops, edge_of: np.ndarray, first: np.ndarray, segments: np.ndarray, xyz: np.ndarray,
                 free: np.ndarray, z_weight: float = 0.3, min_cover: float = 0.7,
                 min_parallel: float = 0.8, knn: int = 8) -> np.ndarray:
    """Loop positions where a rigidly placed edge should split because its stitch partner changes.

    A strip (a waistband, a cuff) is sewn along one side to several edges of other panels; that side is one
    tangent-continuous, evenly sampled run of particles, so neither corners nor spacing steps split it.
    Each interior particle of a free edge takes as partner the edge of the nearest free boundary particle
    on another loop (3D distance with z scaled by ``z_weight``, the cue of :func:`rigid_pairs`) among its
    ``knn`` nearest whose edge has no more segments than its own (none: no partner); when some
    of the partners' runs along the edge, in order, are two or more distinct edges whose segment counts add
    up exactly to the edge's (gp_data gives both sides of a seam the same count), each run lying in the
    stretch its count assigns it and covering more particles than any single partner of equal count, the
    edge is split after each of those partners' counts if

    * at least ``min_cover`` of its interior particles have their nearest particle on the *panel* of the
      partner whose stretch holds them (a panel's particles next to a corner are often nearest to the edge
      beside the partner, the side of a skirt panel below a waistband; before 2026-12-24: on the partner
      edge itself),
    * each stretch runs parallel to its partner's chord somewhere along it, ``|cos| >= min_parallel`` for one
      of its segments at least (:func:`_parallel`; a sleeve's or a cuff's end placed beside a torso's hem
      meets it at an angle; a waistband lies along its pieces, a circle skirt's waist arc touches the
      direction of a torso's straight hem), and
    * each partner sees this edge (or an edge beside it) as its own particles' nearest, for at least a
      quarter of them, the partners' own panels left out (:func:`_mutual`); partners of two segments are not
      asked (their one interior particle often sees the piece beside them) as long as another partner is.
    * no partner is a side of a dart or a slit (:func:`_dart_sides`): it is sewn to the dart's other side,
      never to a strip (a pants front's waist placed beside the back's dart).

    When the best chain fails these tests, one more is tried (:func:`_chain_beside`) in which a one-particle
    run at either end of the chain may stand for an edge beside its own on its loop (a strip's end particle by
    a partner's corner sees the edge round that corner), under the same tests.

    lp : the loops; edge_of : (L,) int64 edge of each loop position; first : (e,) int64 start position of
    each edge; segments : (e,) int64; xyz : (n, 3) float64 cm; free : (e,) bool, edges not yet stitched;
    min_cover : share of interior particles; min_parallel : |cos| of the angle between a stretch's segment
    and its partner's chord; knn : neighbours searched for a short enough partner

    Returns
    -------
    (q,) int64 loop positions to make vertices
    """
    pos = np.flatnonzero((edge_of >= 0) & free[np.maximum(edge_of, 0)])
    if len(pos) < 2:
        return np.zeros(0, np.int64)
    w = np.array([1.0, 1.0, z_weight])
    p = xyz[lp.idx[pos]] * w
    lo = lp.loop[pos]
    partner = np.full(len(lp.idx), -1, dtype=np.int64)
    partner_loop = np.full(len(lp.idx), -1, dtype=np.int64)
    own = segments[edge_of[pos]]
    for q in np.unique(lo).tolist():  # one tree per loop, of the other loops' particles (Python loop over panels)
        mine, rest = np.flatnonzero(lo == q), np.flatnonzero(lo != q)
        if len(rest):
            _, j = cKDTree(p[rest]).query(p[mine], k=min(knn, len(rest)))
            j = j.reshape(len(mine), -1)
            # the nearest of the k whose edge has no more segments than this particle's: a piece sewn to a stretch
            # of an edge has fewer (a sleeve's 21-segment side beside an 18-segment waistband's middle)
            ok = segments[edge_of[pos[rest[j]]]] <= own[mine][:, None]
            pick = np.argmax(ok, axis=1)
            has = ok[np.arange(len(mine)), pick]
            jj = rest[j[np.arange(len(mine)), pick]]
            partner[pos[mine[has]]] = edge_of[pos[jj[has]]]
            partner_loop[pos[mine[has]]] = lo[jj[has]]
    m = np.diff(lp.start)

    def lp_last(es: np.ndarray) -> np.ndarray:  # the end loop positions of edges es
        k = lp.loop[first[es]]
        return lp.start[k] + (first[es] - lp.start[k] + segments[es]) % m[k]

    def interior(e: int) -> np.ndarray:  # an edge's interior loop positions, in order (wrapping in its loop)
        k0 = lp.loop[first[e]]
        return lp.start[k0] + (first[e] - lp.start[k0] + np.arange(1, max(int(segments[e]), 2))) % m[k0]

    dart_side = _dart_sides(lp, edge_of, first, segments, xyz, lp_last)
    out = []
    for e in np.flatnonzero(free).tolist():  # Python loop over edges (their partner runs are short)
        n = int(segments[e])
        if n < 3:
            continue
        seq = partner[interior(e)]
        if (seq < 0).all():
            continue
        head = np.r_[True, seq[1:] != seq[:-1]]
        at = np.flatnonzero(head)
        runs, size = seq[head], np.diff(np.r_[at, len(seq)])
        mid = 1 + at + 0.5 * (size - 1)  # each run's middle, in segments from the edge's start
        seen = runs >= 0  # particles with no partner (none near enough is short enough) are gaps
        runs, size, mid = runs[seen], size[seen], mid[seen]
        x = interior(e)
        k0 = lp.loop[first[e]]

        def accepted(chain: np.ndarray) -> bool:  # chain: (r,) partner edges in order, counts adding up to n
            if dart_side[chain].any():  # a dart's side is sewn to its other side, never to a strip
                return False
            if _loop_cover(partner_loop[x], lp.loop[first[chain]], segments[chain]) < min_cover:
                return False
            along = lp.start[k0] + (first[e] - lp.start[k0] + np.arange(n + 1)) % m[k0]
            if _parallel(xyz[lp.idx[along]] * w, segments[chain],
                         xyz[lp.idx[np.c_[first[chain], lp_last(chain)]]] * w).min() < min_parallel:
                return False
            near = np.unique(edge_of[[lp.prv[first[e]], x[0], lp.nxt[x[-1]]]])  # e, and the edges beside it
            shares = _mutual(near, chain, interior, pos, p, lo, edge_of)
            asked = segments[chain] > 2  # a two-segment partner's one interior particle often sees the next piece
            return bool(asked.any() and (shares[asked] >= 0.25).all())  # each partner sees this edge too

        pick = _best_chain(runs, size, mid, segments, n) if len(runs) <= 8 else None
        chain = runs[pick] if pick is not None and len(pick) >= 2 else None
        if chain is None or not accepted(chain):
            # a one-particle run at either end of the chain may stand for an edge beside its own on its loop:
            # a strip's end particle by a partner's corner sees the next edge round it (a skirt panel's side,
            # the dart side beside a torso's outer piece)
            alt = np.stack([runs, edge_of[lp.prv[first[runs]]], edge_of[lp_last(runs)]], axis=1)
            alt[~free[alt] | (segments[alt] >= n) | (size[:, None] > 1)] = -1
            alt[:, 0] = runs
            chain = _chain_beside(alt, size, mid, segments, n) if len(runs) <= 12 else None
            if chain is None or not accepted(chain):
                continue
        cut = np.cumsum(segments[chain])[:-1]
        out.append(lp.start[k0] + (first[e] - lp.start[k0] + cut) % m[k0])
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, np.int64)


def _dart_sides(lp: Loops, edge_of: np.ndarray, first: np.ndarray, segments: np.ndarray, xyz: np.ndarray,
                lp_last) -> np.ndarray:
    """Edges that are one side of a dart or a slit: the next or the previous edge on its loop has the same
    segment count and the two leave their shared vertex (the tip) less than 60 degrees apart.

    edge_of : (L,) int64; first : (e,) int64 start loop positions; segments : (e,) int64; xyz : (n, 3) float64
    cm (a rigid placement keeps each panel's angles); lp_last : (q,) edges -> (q,) their end loop positions

    Returns
    -------
    (e,) bool
    """
    es = np.arange(len(first))
    nxt = edge_of[lp_last(es)]  # the edge starting where each edge ends
    tip = xyz[lp.idx[lp_last(es)]]
    a = xyz[lp.idx[first]] - tip  # back along the edge from the tip
    b = xyz[lp.idx[lp_last(nxt)]] - tip  # on along the next edge from the tip
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    pair = (segments[nxt] == segments) & (nxt != es) & (cos > 0.5)
    out = pair.copy()
    out[nxt[pair]] = True
    return out


def _parallel(points: np.ndarray, counts: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """How parallel each stretch of an edge runs to its partner: the largest |cos| of the angle between one of
    the stretch's segments and the partner edge's chord (a straight stretch: its chord's; an arc meets a
    straight partner somewhere along it: a circle skirt's waist, a quarter circle, over a torso's straight hem).

    points : (n + 1, 3) the edge's particles, in order; counts : (r,) int64 segments of each stretch (adding up
    to n); partner : (r, 2, 3) each partner edge's end points; all z-scaled, cm

    Returns
    -------
    (r,) float64 in [0, 1]
    """
    a = np.diff(points, axis=0)
    b = np.repeat(partner[:, 1] - partner[:, 0], counts, axis=0)
    den = np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    return np.maximum.reduceat(np.abs(np.einsum("ij,ij->i", a, b)) / den, np.r_[0, np.cumsum(counts)[:-1]])


def _loop_cover(seen: np.ndarray, loops: np.ndarray, counts: np.ndarray) -> float:
    """Share of an edge's interior particles whose nearest other-panel particle lies on the panel of the chain
    partner whose stretch holds them (either partner at a split point).

    seen : (n - 1,) int64 partner loop of each interior particle, in order; loops, counts : (r,) int64 loop and
    segment count of each chain partner, in order (counts add up to n)
    """
    at = np.arange(1, len(seen) + 1)
    cum = np.cumsum(counts)
    j = np.searchsorted(cum, at)  # the stretch holding each particle (the earlier one at a split point)
    ok = seen == loops[j]
    cut = np.flatnonzero(np.isin(at, cum[:-1]))
    ok[cut] |= seen[cut] == loops[j[cut] + 1]
    return float(ok.mean())


def _mutual(near: np.ndarray, chain: np.ndarray, interior, pos: np.ndarray, p: np.ndarray, lo: np.ndarray,
            edge_of: np.ndarray) -> np.ndarray:
    """Share of each chain partner's interior particles whose nearest free particle, the partners' own panels left
    out, lies on the edge or an edge beside it (a stretch's end is uncertain by about a particle on a rigid
    placement): the two halves of a split torso touch each other, and each would otherwise see the other first.

    near : the edge and its neighbours; chain : (r,) partner edges; interior : edge -> its interior loop
    positions; pos : (f,) sorted free loop positions, p : (f, 3) their z-scaled positions, lo : (f,) loops

    Returns
    -------
    (r,) float64 shares (0 when no particle is left to see)
    """
    inner = [interior(int(r)) for r in chain.tolist()]
    rest = np.flatnonzero(~np.isin(lo, lo[np.searchsorted(pos, [x[0] for x in inner])]))
    if not len(rest):
        return np.zeros(len(inner))
    tree = cKDTree(p[rest])
    out = np.zeros(len(inner))
    for i, x in enumerate(inner):
        _, j = tree.query(p[np.searchsorted(pos, x)])
        out[i] = np.mean(np.isin(edge_of[pos[rest[j]]], near))
    return out


def _chain_beside(alt: np.ndarray, size: np.ndarray, mid: np.ndarray, segments: np.ndarray, n: int):
    """As :func:`_best_chain`, the first or last run of the chain standing for its own edge or for one of the
    edges beside it on its loop: the distinct edges, in order, whose counts add up to ``n``, each run's middle
    inside its stretch, covering the most particles (then the fewest stand-ins); None when there is no such
    chain of two or more.

    alt : (r, 3) int64 each run's edge and the edges before and after it on its loop (-1: not a candidate);
    size, mid : (r,) run lengths and middles; dynamic programming over (run, segments so far): r x n x 3 steps

    Returns
    -------
    (q,) int64 partner edges, in order, or None
    """
    best = {0: (0, 0, ())}  # segments covered so far -> (particles, -stand-ins, chosen edges)
    for i in range(len(alt)):  # Python loop over runs and counts (at most 12 x n x 3)
        new = dict(best)
        for c, (cover, subs, path) in best.items():
            for k, ed in enumerate(alt[i].tolist()):
                if ed < 0 or ed in path or not (c < mid[i] < c + segments[ed] <= n):
                    continue
                if k > 0 and path and c + segments[ed] != n:
                    continue  # stand-ins at the chain's two ends only
                cand = (cover + int(size[i]), subs - (k > 0), path + (ed,))
                got = new.get(c + int(segments[ed]))
                if got is None or cand[:2] > got[:2]:
                    new[c + int(segments[ed])] = cand
        best = new
    got = best.get(n)
    return np.asarray(got[2], dtype=np.int64) if got is not None and len(got[2]) >= 2 else None


def _best_chain(runs: np.ndarray, size: np.ndarray, mid: np.ndarray, segments: np.ndarray, n: int):
    """Indices into ``runs`` (in order, distinct edges) whose segment counts add up to ``n`` and each of whose
    runs has its middle inside the stretch of the edge its count assigns it, covering the most particles;
    None when no such chain exists. One run alone (a single partner of equal count) is a chain too: then the
    edge is not split. A short run of another edge (a dart side next to the partners, seen from a gap) is left
    out this way. runs, size, mid : (r,) partner edge, run length and run middle (segments from the edge's
    start) of each run (r <= 8: at most 2^8 subsets)."""
    best, best_cover = None, -1
    for r in range(1, len(runs) + 1):
        for sub in itertools.combinations(range(len(runs)), r):
            idx = np.asarray(sub)
            cnt = segments[runs[idx]]
            if cnt.sum() != n or len(np.unique(runs[idx])) != r or size[idx].sum() <= best_cover:
                continue
            hi = np.cumsum(cnt)
            if ((mid[idx] > hi - cnt) & (mid[idx] < hi)).all():
                best, best_cover = idx, int(size[idx].sum())
    return best


def pattern_edges(pattern, spacing: float, k: int = 9) -> tuple:
    """A true pattern's edges as :func:`rigid_pairs` sees recovered ones, for measuring the rule on the truth.

    Each edge (flattened over panels, in panel and edge order) sampled at k equal arc-length fractions and
    placed rigidly (``Panel.place``: where gp_data's build puts a pattern-only garment's boundary particles),
    with the segment counts the build gives it at particle spacing ``spacing``
    (:func:`gp_data.stages.remesh.edge_segment_counts`).

    Returns
    -------
    segments (e,) int64; lengths (e,) float64 cm; samples (e, k, 3) float64 cm; outward (e, 3) float64 (outward
    in-plane unit normal at the edge's middle, in 3D); panel (e,) int64; stitched (s, 2) int64 edge ids of
    the pattern's stitches; ends (e, 2) int64 vertex ids (start, end), unique over the garment
    """
    from gp_data.stages.remesh import edge_segment_counts  # here: the stages import the pattern package

    segments = np.concatenate(edge_segment_counts(pattern, spacing)).astype(np.int64)
    lengths, samples, outward, panel, ends, index = [], [], [], [], [], {}
    offset = 0
    for j, p in enumerate(pattern.panels):
        r = p.rotation_matrix
        for i in range(len(p.edges)):  # Python loop over edges
            index[(p.name, i)] = len(lengths)
            q = curves.sample_edge(p, i, k - 1)
            t = curves.sample_edge(p, i, 2)[[0, 2]] if k < 3 else q[[k // 2 - 1, k // 2 + 1]]
            t = t[1] - t[0]
            o = r[:, :2] @ np.array([t[1], -t[0]])  # outward: parsed loops are counter-clockwise (spec.py)
            samples.append(p.place(q))
            lengths.append(curves.edge_length(p, i))
            outward.append(o / max(float(np.linalg.norm(o)), 1e-12))
            panel.append(j)
            ends.append((offset + p.edges[i].start, offset + p.edges[i].end))
        offset += len(p.vertices)
    stitched = [(index[(s.panel_a, s.edge_a)], index[(s.panel_b, s.edge_b)]) for s in pattern.stitches]
    return (segments, np.asarray(lengths), np.asarray(samples), np.asarray(outward), np.asarray(panel, np.int64),
            np.asarray(stitched, dtype=np.int64).reshape(-1, 2), np.asarray(ends, dtype=np.int64).reshape(-1, 2))
