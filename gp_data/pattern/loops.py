"""Outline loops of recovered panels and where they split into edges (training-free recovery, step 2).

All panels' loops are handled at once as one concatenated array of loop positions (:class:`Loops`);
every step is vectorised over positions (Python loops run over panels or connected pieces only).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gp_data.geometry import turn_angle
from gp_data.pattern.strands import strand_cycle


@dataclass(frozen=True)
class Loops:
    """Every panel's outline loop, counter-clockwise, concatenated.

    idx : (L,) int64, particle index at each loop position
    loop : (L,) int64, the loop (recovered panel) of each position
    start : (k + 1,) int64, loop k holds positions ``start[k]:start[k + 1]``
    """

    idx: np.ndarray
    loop: np.ndarray
    start: np.ndarray

    @property
    def nxt(self) -> np.ndarray:
        """(L,) int64, the next position on the same loop (wrapping)."""
        nx = np.arange(len(self.idx)) + 1
        ends = self.start[1:][self.loop] == nx
        nx[ends] = self.start[:-1][self.loop[ends]]
        return nx

    @property
    def prv(self) -> np.ndarray:
        """(L,) int64, the previous position on the same loop (wrapping)."""
        pv = np.arange(len(self.idx)) - 1
        first = self.start[:-1][self.loop] == pv + 1
        pv[first] = self.start[1:][self.loop[first]] - 1
        return pv


def ring_loop(region, uv: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Particle indices along the region's largest exterior ring, counter-clockwise (int64)."""
    geoms = [g for g in getattr(region, "geoms", [region]) if g.geom_type == "Polygon" and not g.is_empty]
    if not geoms:
        return np.zeros(0, dtype=np.int64)
    ring = shapely.orient_polygons(max(geoms, key=lambda g: g.area)).exterior
    _, idx = tree.query(np.asarray(ring.coords)[:-1])
    idx = idx[np.r_[True, idx[1:] != idx[:-1]]]  # a ring may touch itself at a pinch point
    if len(idx) > 1 and idx[0] == idx[-1]:
        idx = idx[:-1]
    return idx.astype(np.int64)


def _insertion(ring_xy: np.ndarray, pts: np.ndarray, spacing: float):
    """Where a connected piece of off-ring outline particles enters the ring and in which order.

    The piece hangs from the ring segment (a, b) nearest to it (cheapest insertion of its nearest
    particle); inside it, a small piece (a cut-off corner, a short dart) takes the straightest path from a
    to b (:func:`_straightest_path`); a larger one (a long dart or slit) takes it through spread-out
    anchors, and each other particle its place along the path segment nearest to it.

    Returns (ring position after which it is inserted, (m,) order of ``pts``).
    """
    m = len(ring_xy)
    d, r = cKDTree(ring_xy).query(pts)
    j = int(np.argmin(d))
    q = pts[j]
    cost = []
    for i in ((r[j] - 1) % m, r[j]):
        a, b = ring_xy[i], ring_xy[(i + 1) % m]
        cost.append(np.linalg.norm(a - q) + np.linalg.norm(q - b) - np.linalg.norm(a - b))
    at = int((r[j] - 1) % m) if cost[0] < cost[1] else int(r[j])
    a, b = ring_xy[at], ring_xy[(at + 1) % m]
    a0, b1 = ring_xy[(at - 1) % m], ring_xy[(at + 2) % m]
    if len(pts) <= _MAX_EXACT:
        return at, _straightest_path(a0, a, b, b1, pts, spacing)
    # a larger piece: the straightest path through _MAX_EXACT spread-out anchors, the other particles in order
    # along the segment of that path nearest to them
    anchors = [int(np.argmax(np.linalg.norm(pts - 0.5 * (a + b), axis=1)))]
    dist = np.linalg.norm(pts - pts[anchors[0]], axis=1)
    for _ in range(_MAX_EXACT - 1):  # farthest-point sampling (over anchors, not particles)
        anchors.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(pts - pts[anchors[-1]], axis=1))
    anchors = np.asarray(anchors)
    path = np.vstack([a, pts[anchors[_straightest_path(a0, a, b, b1, pts[anchors], spacing)]], b])
    s0, d = path[:-1], np.diff(path, axis=0)  # (k, 2) segments
    t = np.clip(((pts[:, None] - s0[None]) * d[None]).sum(axis=2) / np.maximum((d * d).sum(axis=1), 1e-12), 0, 1)
    gap = np.linalg.norm(pts[:, None] - (s0[None] + t[..., None] * d[None]), axis=2)  # (m, k)
    seg = np.argmin(gap, axis=1)
    return at, np.lexsort((t[np.arange(len(pts)), seg], seg))


_MAX_EXACT = 8


@lru_cache(maxsize=_MAX_EXACT)
def _permutations(n: int) -> np.ndarray:
    return np.array(list(itertools.permutations(range(n))), dtype=np.int64).reshape(-1, n)


def path_costs(q: np.ndarray, spacing: float) -> np.ndarray:
    """(...,) cost of polylines q (..., k, 2): their total turning (radians) plus 0.1 x their length in
    spacings (to break ties). An outline runs straight along its edges and turns at a few corners; a wrong
    order zigzags, turns back or jumps, and costs more."""
    d = np.diff(q, axis=-2)
    u, w = d[..., :-1, :], d[..., 1:, :]
    turn = turn_angle(u, w).sum(axis=-1)
    return turn + 0.1 * np.linalg.norm(d, axis=-1).sum(axis=-1) / spacing


def order_costs(nodes: np.ndarray, seq: np.ndarray, spacing: float) -> np.ndarray:
    """(W, P) :func:`path_costs` of the polylines ``nodes[:, seq]``: W sets of n points (W, n, 2), P orders of
    indices into them (P, k). The turnings of all n^3 triples and the lengths of all n^2 pairs are computed
    once per set and looked up per order (the same values, summed in the same order, as :func:`path_costs`:
    bitwise equal), which for many orders of few points takes a fraction of the arctangents."""
    d = nodes[:, None, :] - nodes[:, :, None]  # (W, n, n, 2): d[w, x, y] = nodes[w, y] - nodes[w, x]
    turn = turn_angle(d[:, :, :, None], d[:, None])  # (W, n, n, n): at y, from x -> y into y -> z
    length = np.linalg.norm(d, axis=-1)
    # contiguous before the sums: numpy sums a strided axis in another order (the last bits differ)
    t = np.ascontiguousarray(turn[:, seq[:, :-2], seq[:, 1:-1], seq[:, 2:]])
    ln = np.ascontiguousarray(length[:, seq[:, :-1], seq[:, 1:]])
    return t.sum(axis=-1) + 0.1 * ln.sum(axis=-1) / spacing


def _straightest_path(a0, a, b, b1, pts: np.ndarray, spacing: float) -> np.ndarray:
    """(m,) order of pts on the path a0 -> a -> pts -> b -> b1 of least :func:`path_costs`, exact over all
    orders (m <= _MAX_EXACT; 8 particles: 14 ms with :func:`order_costs`, 56 ms on the polylines)."""
    m = len(pts)
    perm = _permutations(m)
    nodes = np.concatenate([np.stack([a0, a]), pts, np.stack([b, b1])])  # (m + 4, 2)
    seq = np.concatenate([np.broadcast_to([0, 1], (len(perm), 2)), perm + 2,
                          np.broadcast_to([m + 2, m + 3], (len(perm), 2))], axis=1)  # (P, m + 4)
    return perm[int(np.argmin(order_costs(nodes[None], seq, spacing)[0]))]


def complete_loop(ring: np.ndarray, missing: np.ndarray, uv: np.ndarray, spacing: float) -> np.ndarray:
    """Insert the panel's boundary particles that its region's ring missed (dart and slit sides, acute
    corner tips the region cut off) into the ring, keeping its orientation.

    ring : (m,) int64 particle indices; missing : (q,) int64 particle indices
    Returns (m + q,) int64 particle indices.
    """
    if len(missing) == 0 or len(ring) < 3:
        return ring
    pts = uv[missing]
    pairs = cKDTree(pts).query_pairs(1.6 * spacing, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    _, comp = connected_components(graph, directed=False)
    ring_xy = uv[ring]
    key_pos = [np.arange(len(ring), dtype=np.float64)]
    key_rank, members = [np.zeros(len(ring))], [ring]
    for c in np.unique(comp):  # one connected piece (a dart, a corner) at a time
        sel = np.flatnonzero(comp == c)
        at, order = _insertion(ring_xy, pts[sel], spacing)
        members.append(missing[sel[order]])
        key_pos.append(np.full(len(sel), float(at)))
        key_rank.append(1.0 + np.arange(len(sel)))
    order = np.lexsort((np.concatenate(key_rank), np.concatenate(key_pos)))
    return np.concatenate(members)[order]


def untangle(lp: Loops, uv: np.ndarray, rounds: int = 3) -> Loops:
    """Swap two neighbouring loop positions wherever that shortens the loop (a thin acute tip whose region
    ring visits a particle of the far side first); non-overlapping swaps at once, a few rounds."""
    idx = lp.idx.copy()
    for _ in range(rounds):
        prv, nxt = lp.prv, lp.nxt
        n2 = nxt[nxt]
        p = uv[idx]
        i = np.arange(len(idx))
        d_pi, d_nn, d_pn, d_in = (np.linalg.norm(p[x] - p[y], axis=1) for x, y in
                                  ((prv, i), (nxt, n2), (prv, nxt), (i, n2)))
        gain = d_pi + d_nn - d_pn - d_in  # (prv, i, nxt, n2) -> (prv, nxt, i, n2)
        swap = gain > 1e-6 * np.maximum(np.linalg.norm(p[nxt] - p, axis=1), 1e-9)
        swap &= np.diff(lp.start)[lp.loop] >= 4
        swap &= ~swap[prv]  # a swap moves i and nxt: keep the first of overlapping ones
        swap &= ~swap[prv[prv]] & ~swap[nxt]
        if not swap.any():
            break
        a = np.flatnonzero(swap)
        b = nxt[a]
        idx[a], idx[b] = idx[b], idx[a].copy()
    return Loops(idx, lp.loop, lp.start)


# Local re-ordering (:func:`reorder`): the window of loop positions re-solved around a suspect position, the
# turning angle (degrees) and the link length (x spacing) that make a position suspect, the rounds, and the
# share of suspect positions above which a loop is left as it is.
REORDER_WINDOW = 14
SUSPECT_TURN_DEG = 30.0
SUSPECT_LINK = 1.3
REORDER_ROUNDS = 6
MAX_SUSPECT_SHARE = 0.25


@lru_cache(maxsize=2)
def _block_moves(w: int) -> np.ndarray:
    """(n, w) int64 orders of a window of w loop positions: the identity first, then every exchange of two
    adjacent blocks B = [i, j), C = [j, k) (C before B), each block kept or reversed; an empty C with B
    reversed is a plain reversal (2-opt), a one-position C a move (or-opt)."""
    ar = np.arange(w)
    out = [ar]
    for i, j, k in itertools.combinations_with_replacement(range(w + 1), 3):
        if j == i:
            continue
        b, c = ar[i:j], ar[j:k]
        for rb, rc in itertools.product((False, True), repeat=2):
            if (k == j and (rc or not rb)) or (rc and k - j == 1):
                continue
            out.append(np.concatenate([ar[:i], c[::-1] if rc else c, b[::-1] if rb else b, ar[k:]]))
    moves = np.unique(np.asarray(out[1:]), axis=0)
    return np.vstack([ar, moves[(moves != ar).any(axis=1)]])


def reorder(lp: Loops, uv: np.ndarray, spacing: float, window: int = REORDER_WINDOW,
            rounds: int = REORDER_ROUNDS, loops: np.ndarray | None = None) -> Loops:
    """Re-solve each loop locally where its order is suspect: around every position that turns by more than
    ``SUSPECT_TURN_DEG`` or links to the next by more than ``SUSPECT_LINK`` x spacing, the window of
    ``window`` positions takes the block exchange (:func:`_block_moves`) of least :func:`path_costs`, with two
    fixed positions on each side. Non-overlapping improvements at once, then per loop the best move of one
    suspect position anywhere in its loop (:func:`_relocate`), a few rounds. Loops shorter than the
    window plus four, and loops suspect at more than ``MAX_SUSPECT_SHARE`` of their positions, are left as
    they are. ``loops``: only these loops (default all).

    Where a panel is thinner than about the spacing (a dart near its tip, a strap, a slit) the region's ring
    interleaves the two sides or runs a piece backwards; the block exchanges undo that (measured in
    docs/patterns.md).
    """
    idx = lp.idx.copy()
    mv = _block_moves(window)
    size = np.diff(lp.start)
    todo = np.ones(len(idx), dtype=bool) if loops is None else np.isin(lp.loop, loops)
    for _ in range(rounds):
        cur = Loops(idx, lp.loop, lp.start)
        p = uv[idx]
        prv, nxt = cur.prv, cur.nxt
        ang = turning(p, prv, nxt)
        link = np.linalg.norm(p[nxt] - p, axis=1)
        steady = np.abs(link - link[prv]) <= 0.05 * np.maximum(link, link[prv])  # chords agree at a position
        clean = steady[prv] & steady[nxt] & (ang[prv] < 10) & (ang[nxt] < 10)  # a corner between two regular runs
        sus = (((ang > SUSPECT_TURN_DEG) & ~clean) | (link > SUSPECT_LINK * spacing)) & todo
        sus &= size[lp.loop] >= window + 4
        # a loop suspect almost everywhere is wrong as a whole (long slits the ring crosses): local exchanges
        # would only churn through it, at a cost that grows with its length
        share = np.bincount(lp.loop, weights=sus, minlength=len(size)) / np.maximum(size, 1)
        sus &= share[lp.loop] <= MAX_SUSPECT_SHARE
        t = np.flatnonzero(sus)
        if not len(t):
            break
        pos = _around(lp, t, np.arange(-2, window + 2) - window // 2)  # (W, window + 4), centred on each
        best, gain = _best_moves(uv[idx[pos]], mv, spacing)
        used = np.zeros(len(idx), dtype=bool)
        todo[:] = False
        for wi in np.argsort(-gain, kind="stable"):
            if gain[wi] <= 1e-6:
                break
            inner = pos[wi, 2:-2]
            if used[pos[wi]].any():
                continue
            idx[inner] = idx[inner][mv[best[wi]]]
            used[pos[wi]] = True
            todo[_around(lp, inner[:1], np.arange(-window, 2 * window))] = True  # look again around what changed
        moved = _relocate(idx, lp, uv, spacing, sus & ~used)
        todo |= np.isin(lp.loop, lp.loop[moved])  # one move a loop a round: its other suspects wait for the next
        if not used.any() and not moved.any():
            break
    return Loops(idx, lp.loop, lp.start)


def _turn(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(...,) turning (radians) at b of the polylines a -> b -> c (points (..., 2))."""
    return turn_angle(b - a, c - b)


def _relocate(idx: np.ndarray, lp: Loops, uv: np.ndarray, spacing: float, sus: np.ndarray) -> np.ndarray:
    """Move single suspect positions anywhere in their loop where that lowers :func:`path_costs` (a dart tip
    the ring took to a nearby edge it does not belong to, far along the loop from its own sides): per loop the
    best such move, ``idx`` changed in place. Returns (L,) bool, the positions around each move."""
    out = np.zeros(len(idx), dtype=bool)
    wl = 0.1 / spacing
    for k in np.unique(lp.loop[sus]).tolist():  # Python loop over loops with a suspect position
        a, c = int(lp.start[k]), int(lp.start[k + 1])
        m = c - a
        if m < 6:
            continue
        p = uv[idx[a:c]]
        r = np.arange(m)
        best = (-1e-6, -1, -1)
        for i in np.flatnonzero(sus[a:c]).tolist():
            pp, pv, nx, nn = p[(i - 2) % m], p[(i - 1) % m], p[(i + 1) % m], p[(i + 2) % m]
            gain_out = (_turn(pp, pv, p[i]) + _turn(pv, p[i], nx) + _turn(p[i], nx, nn)
                        + wl * (np.linalg.norm(p[i] - pv) + np.linalg.norm(nx - p[i]))
                        - _turn(pp, pv, nx) - _turn(pv, nx, nn) - wl * np.linalg.norm(nx - pv))
            # gaps (j, j + 1) whose cost terms do not share a turning with the removal's: j = i + 2 .. i - 3
            j = r[((r - i) % m >= 2) & ((r - i) % m <= m - 3)]
            q0, q1, q2, q3 = p[(j - 1) % m], p[j], p[(j + 1) % m], p[(j + 2) % m]
            x = np.broadcast_to(p[i], q1.shape)
            cost_in = (_turn(q0, q1, x) + _turn(q1, x, q2) + _turn(x, q2, q3)
                       + wl * (np.linalg.norm(x - q1, axis=1) + np.linalg.norm(q2 - x, axis=1))
                       - _turn(q0, q1, q2) - _turn(q1, q2, q3) - wl * np.linalg.norm(q2 - q1, axis=1))
            t = int(np.argmin(cost_in))
            if cost_in[t] - gain_out < best[0]:
                best = (cost_in[t] - gain_out, i, int(j[t]))
        if best[1] < 0:
            continue
        _, i, j = best
        order = np.delete(r, i)
        at = int(np.flatnonzero(order == j)[0]) + 1
        idx[a:c] = idx[a:c][np.insert(order, at, i)]
        out[a + ((np.r_[i, at][:, None] + np.arange(-3, 4)) % m).ravel()] = True
    return out


def _around(lp: Loops, at: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(len(at), k) loop positions at + offsets (offsets (k,) or (len(at), k)), wrapping inside the loop of
    each position ``at``."""
    s0 = lp.start[lp.loop[at]][:, None]
    m = np.diff(lp.start)[lp.loop[at]][:, None]
    return s0 + (at[:, None] - s0 + offsets) % m


def _best_moves(q: np.ndarray, mv: np.ndarray, spacing: float, chunk: int = 24):
    """For windows q (W, w + 4, 2): the index into ``mv`` of each window's cheapest order and its gain over
    the identity (:func:`order_costs`, in chunks of windows)."""
    w = q.shape[1] - 4
    seq = np.concatenate([np.broadcast_to([0, 1], (len(mv), 2)), mv + 2,
                          np.broadcast_to([w + 2, w + 3], (len(mv), 2))], axis=1)  # (n, w + 4)
    best, gain = np.zeros(len(q), dtype=np.int64), np.zeros(len(q))
    for c in range(0, len(q), chunk):
        cost = order_costs(q[c:c + chunk], seq, spacing)
        best[c:c + chunk] = np.argmin(cost, axis=1)
        gain[c:c + chunk] = cost[:, 0] - cost[np.arange(len(cost)), best[c:c + chunk]]
    return best, gain


def cycle_cost(q: np.ndarray, spacing: float) -> float:
    """:func:`path_costs` of the closed outline q (m, 2): turning at every point, every link once."""
    ext = np.vstack([q[-1:], q, q[:1]])
    return float(path_costs(ext, spacing) - 0.1 * np.linalg.norm(q[0] - q[-1]) / spacing)


def prefer_strands(lp: Loops, uv: np.ndarray, spacing: float) -> Loops:
    """Each loop in the order of :func:`gp_data.pattern.strands.strand_cycle` where that order exists and
    costs less (:func:`cycle_cost`), started at the loop's own first particle. A loop that crosses itself is
    compared as :func:`uncross` would leave it (it is wrong somewhere, however cheap): a simple strand cycle
    cheaper than that is taken (a thin dart whose sides the re-ordering joined to the curve above it)."""
    idx = lp.idx.copy()
    for k in range(len(lp.start) - 1):  # Python loop over loops
        ids = idx[lp.start[k]:lp.start[k + 1]]
        order = strand_cycle(uv[ids], spacing)
        if order is None:
            continue
        cand = ids[order]
        cost = cycle_cost(uv[cand], spacing)
        better = cost < cycle_cost(uv[ids], spacing) - 1e-6
        if not better and shapely.LinearRing(uv[cand]).is_simple and not shapely.LinearRing(uv[ids]).is_simple:
            alone = Loops(ids, np.zeros(len(ids), dtype=np.int64), np.array([0, len(ids)]))
            better = cost < cycle_cost(uv[uncross(alone, uv).idx], spacing) - 1e-6
        if better:
            idx[lp.start[k]:lp.start[k + 1]] = np.roll(cand, -int(np.flatnonzero(order == 0)[0]))
    return Loops(idx, lp.loop, lp.start)


def uncross(lp: Loops, uv: np.ndarray, rounds: int = 32) -> Loops:
    """Each loop made simple: while two of its links cross, the stretch between them is reversed (a 2-opt
    move: it shortens the loop, so it ends). A loop that crosses itself is wrong somewhere in any case, and
    its panel would be refused by our spec parser and GarmentCode's mesher alike."""
    idx = lp.idx.copy()
    for k in range(len(lp.start) - 1):  # Python loop over loops, then over crossings
        a, c = int(lp.start[k]), int(lp.start[k + 1])
        m = c - a
        for _ in range(rounds if m >= 4 else 0):
            q = uv[idx[a:c]]
            if shapely.LinearRing(q).is_simple:
                break
            links = shapely.linestrings(np.stack([q, np.roll(q, -1, axis=0)], axis=1))
            i, j = shapely.STRtree(links).query(links, predicate="intersects")
            apart = (i < j) & ((j - i) % m > 1) & ((i - j) % m > 1)
            if not apart.any():
                break
            x, y = int(i[apart][0]), int(j[apart][0])
            idx[a + x + 1:a + y + 1] = idx[a + x + 1:a + y + 1][::-1]
    return Loops(idx, lp.loop, lp.start)


def panel_loops(regions: list, uv: np.ndarray, b: np.ndarray, labels: np.ndarray, spacing: float) -> Loops:
    """The outline loop of every recovered panel: its region's exterior ring (boundary particles only: where the
    region lost a thin dart's triangles the ring can pass an interior particle) completed with the
    panel's boundary particles the ring missed (:func:`complete_loop`), then :func:`untangle`,
    :func:`reorder`, :func:`prefer_strands` and :func:`uncross` (the loops it changed re-ordered once more)."""
    tree = cKDTree(uv)
    loops = []
    for k, r in enumerate(regions):
        ring = ring_loop(r, uv, tree)
        ring = ring[b[ring]]  # the ring can pass an interior particle where the region lost a thin wedge's triangles
        missing = np.setdiff1d(np.flatnonzero(b & (labels == k)), ring)
        loops.append(complete_loop(ring, missing, uv, spacing))
    sizes = np.array([len(x) for x in loops], dtype=np.int64)
    lp = Loops(np.concatenate(loops).astype(np.int64) if loops else np.zeros(0, np.int64),
               np.repeat(np.arange(len(loops)), sizes), np.r_[0, np.cumsum(sizes)])
    lp = prefer_strands(reorder(untangle(lp, uv), uv, spacing), uv, spacing)
    simple = uncross(lp, uv)
    changed = np.unique(lp.loop[simple.idx != lp.idx])  # a 2-opt reversal can leave a point astray: polish those
    return uncross(reorder(simple, uv, spacing, loops=changed), uv) if len(changed) else simple


def turning(p: np.ndarray, prv: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """(L,) turning angle (degrees) at each loop position."""
    return np.degrees(turn_angle(p - p[prv], p[nxt] - p))


def geometric_vertices(lp: Loops, uv: np.ndarray, config, spacing_steps: bool = True) -> np.ndarray:
    """(L,) bool: loop positions that are pattern vertices by geometry alone.

    * a corner: the turning angle is a spike above its neighbours' mean by ``spike_deg``, or above
      ``corner_deg`` and a local maximum;
    * on clean particles, a turning above ``straight_corner_deg`` between two straight runs (both neighbours
      turning under ``straight_deg``; lines are exact there) is a corner too (a 7.5 degree bend of a skirt's
      side, under ``spike_deg``);
    * a spacing step (``spacing_steps``, clean particles): gp_data samples every edge at equal arc
      length, ``round(L / h)`` segments, so the chord to the next particle changes at a vertex:
      a relative change of the arc lengths (:func:`_arc_factor`) above ``step_sure``, or of the chords
      above ``step_tol`` (1e-4: a step of 2.8e-4 is common, float32 chords are exact to ~1e-5) and
      ``step_ratio`` x the changes at both neighbours. That small step counts only
      where the chords are otherwise steady (both neighbours' changes under ``step_steady``: lines and
      circle arcs, exact to ~1e-5) or where the arcs change by more than ``step_curve``: on a Bezier
      curve the chords change with the curvature, by ~1e-3 to 1e-2 a step, and a local maximum of that
      change is no vertex. On a straight run (turning under ``straight_deg``) a corner neighbour's change is
      left out of the comparison (it is that corner's own step: a vertex one segment from a corner). The arc
      correction leaves out the turning of sharp corners only (over ``corner_deg``, or between straight runs):
      a spike under ``corner_deg`` on a curve is curvature that varies (a hood's S-curve at 4 segments turns
      34, 0, 34 degrees), and leaving it out made its own 2% chord shrink a step;
    * on a tight curve (clean particles; both neighbours turn by more than ``curve_deg``) a corner by
      turning alone is ambiguous: a curve sampled at 20-40 degrees a step turns unevenly where its
      curvature varies (hood tips, U-turns), enough for the spike and local-maximum tests. There a
      corner that turns less than twice its neighbours' mean must be a spacing step as well;
    * a corner by turning alone (clean particles) that turns less than ``beside_deg`` beside a spacing step is
      that vertex seen twice: a curve meeting a corner turns most at the particle before it (on the 300
      gcd-specs 6 such false vertices and no true one; a one-segment edge between right-angle corners, common,
      turns more).

    config : :class:`gp_data.pattern.vectorize.VectorizeConfig` (the thresholds named above)
    """
    prv, nxt = lp.prv, lp.nxt
    p = uv[lp.idx]
    ang = turning(p, prv, nxt)
    spike = ang - 0.5 * (ang[prv] + ang[nxt]) > config.spike_deg
    corner = ((ang >= ang[prv]) & (ang >= ang[nxt])) | spike
    sharp = corner & (ang > config.corner_deg)
    corner = sharp | spike
    if not spacing_steps:
        return corner
    # between two straight runs (exact on clean particles) a small turning is a corner already
    straight = ang < config.straight_deg
    bend = (ang > config.straight_corner_deg) & straight[prv] & straight[nxt]
    corner |= bend
    ch = np.linalg.norm(p[nxt] - p, axis=1)
    jump = _change(ch, prv)
    # a large change is measured on the arcs (curvature shrinks chords); a small one against its neighbours.
    # Only sharp corners' turning is no curvature: a smaller spike on a curve is (see the docstring)
    arc = _change(ch * _arc_factor(ang, sharp | bend, nxt), prv)
    # on a straight run a corner beside it changes the chord by its own step: compare with the other side only
    near = np.maximum(np.where(corner[prv] & straight, 0.0, jump[prv]),
                      np.where(corner[nxt] & straight, 0.0, jump[nxt]))
    step = arc > config.step_sure
    step |= ((jump > config.step_tol) & (jump > config.step_ratio * near)
             & ((near < config.step_steady) | (arc > config.step_curve)))
    tight = (np.minimum(ang[prv], ang[nxt]) > config.curve_deg) & (ang < ang[prv] + ang[nxt])
    corner &= step | ~tight
    # a curve's own turning beside the corner where the spacing steps: the same corner seen twice
    corner &= step | (ang >= config.beside_deg) | ~(step[prv] | step[nxt])
    return corner | step


def _change(x: np.ndarray, prv: np.ndarray) -> np.ndarray:
    """(L,) relative change of a per-segment length at each position (from the segment before to the one after)."""
    return np.abs(x[prv] - x) / np.maximum(np.maximum(x[prv], x), 1e-12)


def _arc_factor(ang: np.ndarray, corner: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """(L,) arc length / chord of each loop segment (position -> next) on a curve sampled at equal arc length.

    A circle sampled at equal arcs turns by the arcs' central angle phi at every sample and its chords are
    2 R sin(phi / 2) for arcs R phi: on tight curves (hoods, crotches) chords shrink with the curvature by
    about phi^2 / 24 (1% at 30 degrees a step), enough to look like a spacing step. phi of a segment is the
    mean turning of its two ends, a corner's turning left out (it is not curvature; the caller says which
    positions are corners for this)."""
    a = np.radians(np.where(corner, 0.0, ang))
    n = (~corner).astype(np.float64) + (~corner[nxt])
    half = np.maximum(0.5 * (a + a[nxt]) / np.maximum(n, 1.0), 1e-9)
    return half / np.sin(half)


def seam_pairs(lp: Loops, uv: np.ndarray, xyz: np.ndarray, tol: float, spacing: float):
    """Loop positions of different panels (or far apart on one loop) coinciding in 3D (both directions).

    Returns (pa, pb) : (q,) int64 loop positions; pa[i] lies on a seam with pb[i].
    """
    pairs = cKDTree(xyz[lp.idx]).query_pairs(tol, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    a, c = pairs[:, 0], pairs[:, 1]
    far = np.linalg.norm(uv[lp.idx[a]] - uv[lp.idx[c]], axis=1) > 2 * tol  # dart sides: apart in the pattern
    keep = (lp.loop[a] != lp.loop[c]) | far
    a, c = a[keep], c[keep]
    return np.r_[a, c].astype(np.int64), np.r_[c, a].astype(np.int64)


def seam_vertices(lp: Loops, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """(L,) bool: where a loop's seam partner (the other panel) changes: a stitch starts or ends there."""
    n, k = len(lp.idx), len(lp.start) - 1
    prv, nxt = lp.prv, lp.nxt
    lab = np.full(n, k, dtype=np.int64)
    np.minimum.at(lab, pa, lp.loop[pb])
    lab[lab == k] = -1
    lone = (lab != lab[prv]) & (lab[prv] == lab[nxt])  # one unmatched particle inside a seam
    lab[lone] = lab[prv][lone]
    codes = np.unique(pa * (k + 1) + lp.loop[pb])
    has = lambda pos, loop: np.isin(pos * (k + 1) + loop, codes)
    a, c = lab[prv], lab
    change = np.flatnonzero(a != c)
    out = np.zeros(n, dtype=bool)
    ac, cc, pos = a[change], c[change], change
    out[prv[pos[(ac >= 0) & (cc < 0)]]] = True  # a seam ends: its last particle
    out[pos[(ac < 0) & (cc >= 0)]] = True  # a seam starts
    both = (ac >= 0) & (cc >= 0)  # seam to seam: the particle that meets both partner panels
    here = both & has(pos, ac) & has(pos, cc)
    out[pos[here]] = True
    out[prv[pos[both & ~here]]] = True
    return out


def transfer(v: np.ndarray, pa: np.ndarray, pb: np.ndarray, rounds: int = 3) -> np.ndarray:
    """A vertex on one side of a seam is a vertex on the other side too (GarmentCode stitches whole edges)."""
    v = v.copy()
    for _ in range(rounds):
        new = v.copy()
        new[pb[v[pa]]] = True
        if (new == v).all():
            break
        v = new
    return v


def seam_runs(lp: Loops, pa: np.ndarray, pb: np.ndarray):
    """The seam pairs that belong to a seam rather than a touch: a pair is kept when a neighbour of each of
    its positions also meets the other's loop (a draped corner resting on another panel is one point)."""
    k = len(lp.start) - 1
    codes = np.unique(pa * (k + 1) + lp.loop[pb])
    has = lambda pos, loop: np.isin(pos * (k + 1) + loop, codes)
    la, lb = lp.loop[pa], lp.loop[pb]
    keep = (has(lp.prv[pa], lb) | has(lp.nxt[pa], lb)) & (has(lp.prv[pb], la) | has(lp.nxt[pb], la))
    return pa[keep], pb[keep]


def loop_vertices(lp: Loops, uv: np.ndarray, xyz: np.ndarray, spacing: float, config, clean: bool):
    """(L,) bool vertices of every loop and the seam pairs ``(pa, pb)`` (:func:`seam_pairs`).

    Clean particles: the geometric vertices, transferred across seams (a stitch starts where its partner
    edge has a corner or a spacing step). Noisy particles: also where the seam partner changes
    (:func:`seam_vertices`), since the spacing steps are lost.
    """
    geo = geometric_vertices(lp, uv, config, spacing_steps=clean)
    pa, pb = seam_pairs(lp, uv, xyz, config.coincide * spacing, spacing)
    sa, sb = seam_runs(lp, pa, pb)
    v = transfer(geo, sa, sb)
    if not clean:
        prv, nxt = lp.prv, lp.nxt
        seam = transfer(seam_vertices(lp, pa, pb), pa, pb) & ~v
        seam &= ~(v[prv] | v[nxt])  # one vertex seen twice (off by one particle): geometry wins
        seam &= ~seam[prv]
        v = v | seam
    for k in range(len(lp.start) - 1):  # a smooth closed loop: split at its start and its farthest point
        a, c = lp.start[k], lp.start[k + 1]
        if c - a >= 3 and v[a:c].sum() < 2:
            p = uv[lp.idx[a:c]]
            first = a + (int(np.argmax(v[a:c])) if v[a:c].any() else 0)
            v[first] = True
            v[a + int(np.argmax(np.linalg.norm(p - uv[lp.idx[first]], axis=1)))] = True
    return v, pa, pb


def edge_ids(lp: Loops, v: np.ndarray):
    """Edges between consecutive vertices of each loop.

    Returns
    -------
    edge_of : (L,) int64, the edge a position starts or lies inside (-1 on loops without edges)
    first : (e,) int64, each edge's start vertex position; the loop's edges are consecutive, in loop order
    """
    per = np.bincount(lp.loop[v], minlength=len(lp.start) - 1)
    off = np.r_[0, np.cumsum(per)]
    local = np.cumsum(v) - off[lp.loop] - 1  # -1 before the loop's first vertex: the loop's last edge
    local = np.where(local < 0, per[lp.loop] - 1, local)
    edge_of = np.where(per[lp.loop] > 0, off[lp.loop] + local, -1)
    return edge_of, np.flatnonzero(v)
