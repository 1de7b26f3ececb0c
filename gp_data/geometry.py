"""Geometry on plain numpy arrays, one definition each: polygon and triangle areas, mesh
boundary edges, point-segment and point-triangle distances, polyline Hausdorff distance,
point-to-mesh distance. The stages and validation use these; nothing here knows a garment.

Units are whatever the inputs are in (cm throughout gp_data). Everything is vectorised.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2D vectors (broadcast over leading axes)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def polygon_area(points: np.ndarray) -> float:
    """Shoelace area of a closed polygon (n, 2), first point not repeated: positive when
    counter-clockwise."""
    x, y = points[:, 0], points[:, 1]
    return float(0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def triangle_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) signed areas of the triangles ``faces`` (f, 3) over 2D ``points`` (v, 2), positive
    for counter-clockwise faces."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    u, v = b - a, c - a
    return 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])


def boundary_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(e, 2) int64 vertex pairs of the edges used by exactly one face, in face winding order."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n_vertices + np.maximum(e[:, 0], e[:, 1])
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    return e[cnt[inv] == 1]


def densify(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """Points along segments a[i] -> b[i] at spacing <= step, endpoints included: (m, 2)."""
    length = np.hypot(*(b - a).T)
    n = np.maximum(np.ceil(length / step).astype(np.int64), 1)
    seg = np.repeat(np.arange(a.shape[0]), n)
    # Parameter of every sample: 0, 1/n, ..., (n-1)/n on each segment; the end point of a
    # segment is the start of the next one in a loop, and it is added explicitly anyway.
    t = (np.arange(seg.size) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    pts = a[seg] + t[:, None] * (b[seg] - a[seg])
    return np.concatenate([pts, b])


def points_to_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray, k: int = 4) -> np.ndarray:
    """Exact distance from every point to the nearest of the segments a[j] -> b[j].

    Candidates are the segments with the k nearest midpoints (cKDTree); a point whose
    candidate set provably might miss the nearest segment (k-th midpoint closer than
    best distance + half the longest segment) is re-queried with twice as many.

    Parameters
    ----------
    p : (n, 2) float64; a, b : (m, 2) float64

    Returns
    -------
    (n,) float64 distances.
    """
    mid = 0.5 * (a + b)
    half = 0.5 * float(np.hypot(*(b - a).T).max()) if a.shape[0] else 0.0
    tree = cKDTree(mid)
    out = np.empty(p.shape[0])
    todo = np.arange(p.shape[0])
    kk = min(k, a.shape[0])
    while todo.size:
        dmid, j = tree.query(p[todo], k=kk)
        j = j.reshape(todo.size, kk)
        dmid = dmid.reshape(todo.size, kk)
        q = p[todo][:, None, :]
        sa, sb = a[j], b[j]
        d = sb - sa
        t = np.clip(((q - sa) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0.0, 1.0)
        dist = np.hypot(*(q - (sa + t[..., None] * d)).transpose(2, 0, 1)).min(axis=1)
        out[todo] = dist
        if kk == a.shape[0]:
            break
        unsure = dmid[:, -1] < dist + half
        todo = todo[unsure]
        kk = min(2 * kk, a.shape[0])
    return out


def hausdorff_polylines(a0, a1, b0, b1, step: float) -> float:
    """Symmetric Hausdorff distance (cm) between two sets of segments (a0->a1) and (b0->b1).

    Each set is sampled at ``step`` and measured against the other's exact segments.
    """
    d_ab = points_to_segments(densify(a0, a1, step), b0, b1).max()
    d_ba = points_to_segments(densify(b0, b1, step), a0, a1).max()
    return float(max(d_ab, d_ba))


def segment_projection(q: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Closest points of segments a -> b to q (broadcast, (..., 2)): parameter t (...), distance (...)."""
    d = b - a
    t = np.clip(((q - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0.0, 1.0)
    r = q - (a + t[..., None] * d)
    return t, np.sqrt((r * r).sum(-1))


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
    k = int(min(k, len(tri)))
    _, cand = cKDTree(tri.mean(axis=1)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    best = np.full(len(points), np.inf)
    for j in range(k):  # k passes over all points, each vectorised
        t = tri[cand[:, j]]
        best = np.minimum(best, point_triangle_distance(points, t[:, 0], t[:, 1], t[:, 2]))
    return best
