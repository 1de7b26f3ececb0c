"""Geometry on plain numpy arrays, one definition each: polygon and triangle areas, mesh
boundary edges, point-segment and point-triangle distances, polyline Hausdorff distance,
point-to-mesh distance. The stages and validation use these; nothing here knows a garment.

Units are whatever the inputs are in (cm throughout gp_data). Everything is vectorised.
"""
from __future__ import annotations

import numpy as np

from gp_data.grid import GroupGrid, first_per_group


def cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2D vectors (broadcast over leading axes)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def turn_angle(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(...,) unsigned angle (radians, 0..pi) by which direction u turns into direction w (2D vectors,
    broadcast over leading axes): the turning of a polyline at a point with incoming u, outgoing w."""
    return np.abs(np.arctan2(cross2(u, w), (u * w).sum(axis=-1)))


def polygon_area(points: np.ndarray) -> float:
    """Shoelace area of a closed polygon (n, 2), first point not repeated: positive when
    counter-clockwise."""
    x, y = points[:, 0], points[:, 1]
    # np.concatenate rather than np.roll: the same values, without roll's ~4 us of generality
    return float(0.5 * (np.dot(x, np.concatenate((y[1:], y[:1]))) - np.dot(y, np.concatenate((x[1:], x[:1])))))


def triangle_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) signed areas of the triangles ``faces`` (f, 3) over 2D ``points`` (v, 2), positive
    for counter-clockwise faces."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    u, v = b - a, c - a
    return 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])


def surface_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) float64 areas (cm^2 for cm) of the triangles ``faces`` (f, 3) over 3D ``points`` (v, 3);
    computed in float64, so float32 coordinates near 1e38 do not square to inf."""
    v = np.asarray(points, dtype=np.float64)
    a = v[faces[:, 0]]
    u, w = v[faces[:, 1]] - a, v[faces[:, 2]] - a
    # np.cross and np.linalg.norm spelt out on (f,) columns: the same operations in the same
    # order (so the same bits), without their (f, 3) temporaries (3x faster)
    cx = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
    cy = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
    cz = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


def boundary_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(e, 2) int64 vertex pairs of the edges used by exactly one face, in face winding order."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    key = np.minimum(e[:, 0], e[:, 1]) * n_vertices + np.maximum(e[:, 0], e[:, 1])
    # a key equal to neither sorted neighbour occurs once (np.unique's counts, without its passes)
    order = np.argsort(key)
    ks = key[order]
    differs = ks[1:] != ks[:-1]
    once = np.empty(key.size, dtype=bool)
    once[order] = np.concatenate([[True], differs]) & np.concatenate([differs, [True]])
    return e[once]


def connected_components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of the undirected graph on ``n`` nodes with edges a[i] -- b[i].

    Hooking and pointer jumping on arrays (a few passes over the edges; no scipy on the build
    path). Labels are numbered in the order of each component's smallest node, the
    numbering of ``scipy.sparse.csgraph.connected_components``.

    Returns
    -------
    (n,) int64 component label of every node, 0 .. n_components - 1.
    """
    a = np.asarray(a, dtype=np.int64).ravel()
    b = np.asarray(b, dtype=np.int64).ravel()
    root = np.arange(n, dtype=np.int64)  # root[i] <= i; a root points to itself
    while True:
        ra, rb = root[a], root[b]
        diff = np.flatnonzero(ra != rb)
        if not diff.size:
            break
        # only the edges across two trees: later passes touch few edges
        a, b, ra, rb = a[diff], b[diff], ra[diff], rb[diff]
        np.minimum.at(root, np.maximum(ra, rb), np.minimum(ra, rb))  # hook the larger root under the smaller
        while True:  # pointer jumping until every node points at its root
            nxt = root[root]
            if np.array_equal(nxt, root):
                break
            root = nxt
    # every root is its component's smallest node: number the roots in node order (no sort)
    return (np.cumsum(root == np.arange(n)) - 1)[root].astype(np.int64)


def densify(a: np.ndarray, b: np.ndarray, step: float, group: np.ndarray | None = None):
    """Points along segments a[i] -> b[i] at spacing <= step, endpoints included: (m, 2); with
    ``group`` (one per segment), also each point's group: ``(points, groups)``."""
    length = np.hypot(*(b - a).T)
    n = np.maximum(np.ceil(length / step).astype(np.int64), 1)
    seg = np.repeat(np.arange(a.shape[0]), n)
    # Parameter of every sample: 0, 1/n, ..., (n-1)/n on each segment; the end point of a
    # segment is the start of the next one in a loop, and it is added explicitly anyway.
    t = (np.arange(seg.size) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    pts = np.concatenate([a[seg] + t[:, None] * (b[seg] - a[seg]), b])
    return pts if group is None else (pts, np.concatenate([group[seg], group]))


def nearest_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray, p_group: np.ndarray | None = None,
                     s_group: np.ndarray | None = None, n_groups: int = 1):
    """Exact nearest of the segments a[j] -> b[j] to every point (of the same group).

    Each segment is listed on a uniform grid (:class:`gp_data.grid.GroupGrid`, one per group,
    cells of side 2 h) under its bounding box grown by ``h``; a point is measured against the
    segments of its cell. Every segment within ``h`` of the point is among them, so a nearest
    distance <= h is exact. h is half the median segment length, then, for the points farther
    than that from every candidate, the median length; the few points left are measured against
    all segments of their group (in blocks of ~1M pairs). Ties go to the smaller segment index.
    (Any h gives the same results: it only decides which segments are candidates.)

    Parameters
    ----------
    p : (n, 2) float64; a, b : (m, 2) float64
    p_group, s_group : (n,), (m,) int64 in [0, n_groups): independent problems in one call
        (the panels of a garment); None: one group

    Returns
    -------
    seg : (n,) int64, index of the nearest segment (0 when its group has none)
    t : (n,) float64 in [0, 1], the closest point is a + t (b - a)
    dist : (n,) float64, its distance (inf when its group has no segment)
    """
    return _nearest(p, a, b, p_group, s_group, n_groups, True)


def _nearest(p, a, b, p_group, s_group, n_groups: int, with_segment: bool):
    """:func:`nearest_segments`; without ``with_segment``, only ``dist`` is computed (seg and t
    are None): the minimum over the candidates, with no tie-breaking to do."""
    p, a, b = (np.asarray(x, dtype=np.float64) for x in (p, a, b))
    n, m = p.shape[0], a.shape[0]
    pg = np.zeros(n, dtype=np.int64) if p_group is None else np.asarray(p_group, dtype=np.int64)
    sg = np.zeros(m, dtype=np.int64) if s_group is None else np.asarray(s_group, dtype=np.int64)
    seg, t, dist = np.zeros(n, dtype=np.int64), np.zeros(n), np.full(n, np.inf)
    if n == 0 or m == 0:
        return (seg, t, dist) if with_segment else (None, None, dist)
    d, box = b - a, (np.minimum(a, b), np.maximum(a, b))
    # per segment once, gathered per pair: the terms segment_projection computes per pair
    den = np.maximum(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1], 1e-300)
    med = float(np.sqrt(np.partition(den, m // 2)[m // 2]))  # the median length (a partition)
    med = med if med > 1e-150 else 1.0
    # Two grids: one for h = half the median length first (~40 % fewer candidates than the
    # median; the polylines compared on the build path are ~0.03 cm apart), then one for the
    # median length for the points it did not settle, then all segments of their group.
    todo = np.arange(n)
    for h in (0.5 * med, med):
        h = _grid_pass(p, todo, a, d, den, box, (pg, sg, n_groups), h, with_segment, (seg, t, dist))
        todo = todo[~(dist[todo] <= h)]
        if not todo.size:
            break
    for grp in np.unique(pg[todo]).tolist():  # not settled by the grids: every segment of the group
        segs = np.flatnonzero(sg == grp)
        pts = todo[pg[todo] == grp]
        if segs.size == 0:
            continue
        block = max(1, 2**20 // segs.size)
        for s in range(0, pts.size, block):
            idx = pts[s: s + block]
            tt, dd = segment_projection(p[idx][:, None, :], a[segs][None], b[segs][None])
            j = np.argmin(dd, axis=1)  # first minimum: the smaller index
            r = np.arange(idx.size)
            seg[idx], t[idx], dist[idx] = segs[j], tt[r, j], dd[r, j]
    return (seg, t, dist) if with_segment else (None, None, dist)


def _grid_pass(p, idx, a, d, den, box, groups, h: float, with_segment: bool, out) -> float:
    """Nearest segment of each point ``p[idx]`` among those of its cell on a grid for distance
    ``h`` (segment boxes ``box`` = (lo, hi) grown by h, cells of 2 h): exact where the distance
    is <= h. ``groups`` = (point groups, segment groups, n_groups). Writes ``out`` = (seg, t,
    dist) at ``idx`` (dist inf without a candidate); returns the h used (larger when the grid's
    cell limit coarsened it)."""
    seg, t, dist = out
    (lo, hi), (pg, sg, n_groups) = box, groups
    g = GroupGrid.cover(lo - h, hi + h, sg, n_groups, 2 * h)
    h = max(h, g.cell / 2)
    qi, sj = g.pairs(p[idx], pg[idx], *g.buckets(lo - h, hi + h, sg))  # same group by construction
    pi = idx[qi]
    tt, dd = _project(p[pi], a[sj], d[sj], den[sj])
    dist[idx] = np.inf
    if with_segment:
        best = first_per_group(qi, dd, sj, idx.size)
        seg[pi[best]], t[pi[best]], dist[pi[best]] = sj[best], tt[best], dd[best]
    else:
        np.minimum.at(dist, pi, dd)
    return h


def points_to_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact distance (n,) float64 from every point p (n, 2) to the nearest of the segments
    a[j] -> b[j] ((m, 2) each; inf when m = 0). See :func:`nearest_segments`."""
    return _nearest(p, a, b, None, None, 1, False)[2]


def hausdorff_polylines(a0, a1, b0, b1, step: float, a_group=None, b_group=None, n_groups: int = 1):
    """Symmetric Hausdorff distance (cm) between two sets of segments (a0->a1) and (b0->b1).

    Each set is sampled at ``step`` and measured against the other's exact segments. With
    ``a_group`` / ``b_group`` ((n_a,), (n_b,) int64 in [0, n_groups)), one distance per group
    ((n_groups,) float64: the panels of a garment in one call); otherwise a float.
    """
    if a_group is None:
        d_ab = points_to_segments(densify(a0, a1, step), b0, b1).max()
        d_ba = points_to_segments(densify(b0, b1, step), a0, a1).max()
        return float(max(d_ab, d_ba))
    a_group, b_group = np.asarray(a_group, dtype=np.int64), np.asarray(b_group, dtype=np.int64)
    out = np.zeros(n_groups)
    for (p0, p1, pg), (s0, s1, sg) in (((a0, a1, a_group), (b0, b1, b_group)), ((b0, b1, b_group),
                                                                              (a0, a1, a_group))):
        pts, grp = densify(p0, p1, step, pg)
        np.maximum.at(out, grp, _nearest(pts, s0, s1, grp, sg, n_groups, False)[2])
    return out


def _project(q: np.ndarray, a: np.ndarray, d: np.ndarray, den: np.ndarray):
    """:func:`segment_projection` with the segment's d = b - a and max(|d|^2, 1e-300) given
    (the same operations on the same values, so the same bits)."""
    w = q - a
    t = np.clip((w[:, 0] * d[:, 0] + w[:, 1] * d[:, 1]) / den, 0.0, 1.0)
    r = q - (a + t[:, None] * d)
    return t, np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])


def segment_projection(q: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Closest points of segments a -> b to q (broadcast, (..., 2)): parameter t (...), distance (...)."""
    d = b - a
    w = q - a
    # explicit sums of the two terms: a numpy reduction over an axis of length 2 is slow
    dot = w[..., 0] * d[..., 0] + w[..., 1] * d[..., 1]
    t = np.clip(dot / np.maximum(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1], 1e-300), 0.0, 1.0)
    r = q - (a + t[..., None] * d)
    return t, np.sqrt(r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1])


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact distance from points to triangles, row by row: (n, 3) each -> (n,) (same unit).

    Closest point by Voronoi region of the triangle (vertex, edge or face), vectorised.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        q = a + ab * v[:, None] + ac * w[:, None]  # face region
        # edge regions
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    r_a = (d1 <= 0) & (d2 <= 0)
    r_b = (d3 >= 0) & (d4 <= d3)
    r_c = (d6 >= 0) & (d5 <= d6)
    r_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    r_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    r_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    q = np.where(r_bc[:, None], b + (c - b) * t_bc[:, None], q)
    q = np.where(r_ac[:, None], a + ac * t_ac[:, None], q)
    q = np.where(r_ab[:, None], a + ab * t_ab[:, None], q)
    q = np.where(r_c[:, None], c, q)
    q = np.where(r_b[:, None], b, q)
    q = np.where(r_a[:, None], a, q)
    return np.linalg.norm(p - q, axis=1)


def surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 16) -> np.ndarray:
    """Distance (cm) of each point to a triangle mesh.

    Candidate triangles are the ``k`` whose centroids are nearest (cKDTree); the exact
    point-triangle distance is taken over them. This is an upper bound of the true distance
    that equals it whenever the closest triangle is among the candidates (always the case
    for a point lying on the mesh).

    Parameters
    ----------
    points : (n, 3) cm; vertices : (v, 3) cm; faces : (f, 3) int
    Returns (n,) float64 cm.
    """
    points = np.asarray(points, dtype=np.float64)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]  # (f, 3, 3)
    if len(points) == 0 or len(tri) == 0:
        return np.full(len(points), np.inf)
    # scipy.spatial imported here, not at the top: it costs a fresh process ~0.4 s and the
    # build path (everything else in this module) never needs it (docs/scale.md).
    from scipy.spatial import cKDTree

    k = int(min(k, len(tri)))
    _, cand = cKDTree(tri.mean(axis=1)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    best = np.full(len(points), np.inf)
    for j in range(k):  # k passes over all points, each vectorised
        t = tri[cand[:, j]]
        best = np.minimum(best, point_triangle_distance(points, t[:, 0], t[:, 1], t[:, 2]))
    return best
