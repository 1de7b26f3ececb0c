"""Lift panel-local particles to 3D: ``Samples`` -> ``Samples`` with ``xyz``.

Meshed garments (``garment.meshes`` given): every particle is located in its panel's flat
mesh (``PanelMesh.local`` / ``faces``, panel-local cm) and its 3D position is the
barycentric interpolation of the draped positions (``PanelMesh.xyz``) over the containing
triangle, so it lies exactly on the draped triangle mesh.

* Point location (:func:`locate_points`): triangles are bucketed on a uniform grid by their
  bounding boxes (:func:`gp_data.geometry.grid_buckets`), so a point's cell lists every
  triangle that can contain it; barycentric coordinates of all candidates are computed at
  once and, of those containing the point (all barycentrics >= -:data:`BARY_EPS`), the one
  with the nearest centroid wins. No candidate contains it: "outside" is proven.
* Points outside the flat mesh: outline particles may lie up to the flat mesh's outline
  distance (``PanelMesh.outline_hausdorff_cm``, ~0.02 cm on real garments) outside it,
  where the 1 cm box mesh cuts a convex curve by a chord. They are snapped to the closest
  point of the flat mesh (exact projection on the candidate triangles' edges, so it is a
  point of the mesh boundary) and interpolated there, along that edge.
  :func:`lift_with_report` reports how many were snapped and the largest snap distance; a snap beyond ``config.outline_tol_cm`` is ``lift_failed``.

Rigid garments (``garment.meshes is None``): xyz = R·(x, y, 0) + T (``Panel.place``), exact.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gp_data import geometry
from gp_data.config import DEFAULT, BuildConfig
from gp_data.errors import GarmentError
from gp_data.geometry import cross2
from gp_data.grid import GroupGrid, first_per_group
from gp_data.records import Garment, PanelMesh, Samples, freeze

BARY_EPS = 1e-9
"""Barycentric slack for "inside a triangle" (dimensionless; absorbs round-off on shared edges)."""


@dataclass(frozen=True)
class LiftReport:
    """How the particles were lifted.

    n_snapped : int, particles outside their flat mesh, snapped to its boundary
    max_snap_cm : float, largest snap distance (cm), 0 when none
    snapped_per_panel : tuple of int, aligned with ``pattern.panels``
    max_snap_per_panel_cm : tuple of float
    """

    n_snapped: int
    max_snap_cm: float
    snapped_per_panel: tuple[int, ...]
    max_snap_per_panel_cm: tuple[float, ...]


def locate_points(local: np.ndarray, faces: np.ndarray, points: np.ndarray, eps: float = BARY_EPS,
                  point_group: np.ndarray | None = None, face_group: np.ndarray | None = None,
                  n_groups: int = 1):
    """Closest point of a flat triangle mesh to each point: its triangle and barycentrics.

    A point inside the mesh gets its containing triangle (distance 0; of several, the one
    with the nearest centroid); a point outside gets the closest point of the mesh, which
    lies on a boundary edge (distance > 0).

    Parameters
    ----------
    local : (v, 2) float64, mesh vertices
    faces : (f, 3) int, counter-clockwise triangles
    points : (n, 2) float64
    eps : barycentric slack for "inside"
    point_group, face_group : (n,), (f,) int in [0, n_groups): several meshes in one call
        (the panels of a garment, each point located in its own group's triangles); None:
        one mesh. Every group with points must have triangles.

    Returns
    -------
    face : (n,) int64, triangle of the closest point
    bary : (n, 3) float64, barycentric coordinates of the closest point in ``face``
        (>= 0, summing to 1: the interpolated point lies on the triangle)
    dist : (n,) float64, distance from the point to the mesh (0 inside)
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = points.shape[0]
    face, bary, dist = np.zeros(n, dtype=np.int64), np.zeros((n, 3)), np.full(n, np.inf)
    if n == 0:
        return face, bary, dist
    pg = np.zeros(n, dtype=np.int64) if point_group is None else np.asarray(point_group, dtype=np.int64)
    fg = np.zeros(faces.shape[0], dtype=np.int64) if face_group is None else np.asarray(face_group, dtype=np.int64)
    if not np.isin(pg, fg).all():
        raise ValueError("empty mesh")
    corners = local[faces[:, 0]], local[faces[:, 1]], local[faces[:, 2]]
    grid, pi, fj = _candidates(corners, points, eps, pg, fg, n_groups)
    _containing(points, corners, pi, fj, eps, face, bary, dist)
    out = np.isinf(dist)
    if out.any():
        _snap_to_mesh(points, corners, grid, pi, fj, out, face, bary, dist)
    return face, bary, dist


def _candidates(corners, points: np.ndarray, eps: float, pg: np.ndarray, fg: np.ndarray, n_groups: int):
    """(point, triangle) candidate pairs: triangles are listed on a uniform grid per group
    under their bounding boxes grown by the barycentric slack, and a point is paired with the
    triangles of its cell, so every triangle that can contain it is among them.

    Returns ``(grid, buckets, pg, fg)``, then pi, fj : (k,) int64 pairs.
    """
    va, vb, vc = corners
    lo, hi = np.minimum(np.minimum(va, vb), vc), np.maximum(np.maximum(va, vb), vc)
    ext = hi - lo
    pad = (4.0 * eps * np.maximum(ext[:, 0], ext[:, 1]) + 1e-12)[:, None]  # a barycentric -eps is this far out
    lo, hi = lo - pad, hi + pad
    cell = 2.0 * float(np.sqrt(np.mean((hi[:, 0] - lo[:, 0]) * (hi[:, 1] - lo[:, 1]))))
    g = GroupGrid.cover(lo, hi, fg, n_groups, cell, border=1)
    buckets = g.buckets(lo, hi, fg)
    return (g, buckets, pg, fg), *g.pairs(points, pg, *buckets)


def _containing(points, corners, pi, fj, eps, face, bary, dist) -> None:
    """Fill ``face``, ``bary`` and ``dist`` (= 0) of the points inside a candidate triangle
    (barycentrics >= -eps); of several, the one with the nearest centroid."""
    q, a, b, c = points[pi], corners[0][fj], corners[1][fj], corners[2][fj]
    e1, e2, qa = b - a, c - a, q - a
    det = cross2(e1, e2)
    l1 = cross2(qa, e2) / det
    l2 = cross2(e1, qa) / det
    l0 = 1.0 - l1 - l2
    inside = np.flatnonzero((l0 >= -eps) & (l1 >= -eps) & (l2 >= -eps))
    off = q[inside] - (a[inside] + b[inside] + c[inside]) / 3.0  # from the centroid
    r = inside[first_per_group(pi[inside], off[:, 0] ** 2 + off[:, 1] ** 2, fj[inside], points.shape[0])]
    lam = np.maximum(np.stack([l0[r], l1[r], l2[r]], axis=1), 0.0)
    idx = pi[r]
    face[idx] = fj[r]
    bary[idx] = lam / lam.sum(axis=1, keepdims=True)
    dist[idx] = 0.0


def _edge_projection(q: np.ndarray, corners, tri: np.ndarray):
    """Closest points of the three edges of triangles ``tri`` to points q (k, 2): t, d (k, 3);
    edge e runs from corner e to corner (e + 1) % 3."""
    a, b, c = corners[0][tri], corners[1][tri], corners[2][tri]
    t_ab, d_ab = geometry.segment_projection(q, a, b)
    t_bc, d_bc = geometry.segment_projection(q, b, c)
    t_ca, d_ca = geometry.segment_projection(q, c, a)
    return np.stack([t_ab, t_bc, t_ca], axis=-1), np.stack([d_ab, d_bc, d_ca], axis=-1)


def _snap_to_mesh(points, corners, grid, pi, fj, out, face, bary, dist) -> None:
    """Fill ``face``, ``bary`` and ``dist`` of the points outside every triangle (``out``).

    The closest point on the edges of the candidate triangles (``pi``, ``fj``: those of the
    point's grid cell) is the closest point of the mesh when it is nearer than the cell's
    border (every triangle reaching that near overlaps the cell). Points not settled so try
    the triangles of the 3 x 3 cells around them (settled when nearer than that block's
    border), then all triangles of their group (in blocks of ~1M edge distances).
    """
    g, buckets, pg, fg = grid
    n = points.shape[0]
    keep = out[pi]
    _nearest_edge_point(points, corners, pi[keep], fj[keep], n, face, bary, dist)
    todo = np.flatnonzero(out & ~(dist <= g.margin(points, pg, 0)))
    if todo.size:
        qi, tri = g.pairs(points[todo], pg[todo], *buckets, ring=1)
        _nearest_edge_point(points, corners, todo[qi], tri, n, face, bary, dist)
        todo = todo[~(dist[todo] <= g.margin(points[todo], pg[todo], 1))]
    for grp in np.unique(pg[todo]).tolist():
        tris = np.flatnonzero(fg == grp)
        pts = todo[pg[todo] == grp]
        block = max(1, 2**20 // (3 * tris.size))
        for s in range(0, pts.size, block):
            idx = pts[s: s + block]
            t, d = _edge_projection(points[idx][:, None, :], corners, tris[None, :])  # (b, f, 3)
            flat = np.argmin(d.reshape(idx.size, -1), axis=1)  # first minimum: smallest triangle, edge
            r = np.arange(idx.size)
            _set_edge_point(idx, tris[flat // 3], flat % 3, t.reshape(idx.size, -1)[r, flat],
                            d.reshape(idx.size, -1)[r, flat], face, bary, dist)


def _nearest_edge_point(points, corners, qi, tri, n, face, bary, dist) -> None:
    """For each point of ``qi`` (pairs with triangles ``tri``): the nearest point on the edges
    of its candidate triangles, recorded where nearer than what ``dist`` holds."""
    if qi.size == 0:
        return
    t, d = _edge_projection(points[qi], corners, tri)
    e = np.where(d[:, 1] < d[:, 0], 1, 0)  # each pair's nearest edge (first minimum)
    r = np.arange(e.size)
    e = np.where(d[:, 2] < d[r, e], 2, e)
    best = first_per_group(qi, d[r, e], tri * 3 + e, n)
    best = best[d[best, e[best]] < dist[qi[best]]]
    _set_edge_point(qi[best], tri[best], e[best], t[best, e[best]], d[best, e[best]], face, bary, dist)


def _set_edge_point(idx, tri, edge, t, d, face, bary, dist) -> None:
    """Record the closest point a + t (b - a) of edge ``edge`` (corner e to e + 1) of ``tri``."""
    lam = np.zeros((idx.size, 3))
    rr = np.arange(idx.size)
    lam[rr, edge] = 1.0 - t
    lam[rr, (edge + 1) % 3] = t
    face[idx] = tri
    bary[idx] = lam
    dist[idx] = d


def lift_panel(mesh: PanelMesh, points: np.ndarray):
    """3D positions of panel-local points on one panel's draped mesh.

    Parameters
    ----------
    mesh : PanelMesh
    points : (n, 2) float64, cm, panel-local

    Returns
    -------
    xyz : (n, 3) float64, cm, on the draped triangle mesh
    snap_cm : (n,) float64, distance from the point to the flat mesh (> 0: the point was
        outside it and was lifted at the closest point of the mesh boundary)
    """
    return _lift_meshes((mesh,), points, np.zeros(points.shape[0], dtype=np.int64))


def _lift_meshes(meshes, points: np.ndarray, panel: np.ndarray):
    """:func:`lift_panel` for the points of several panels at once (``panel`` (n,) indexes
    ``meshes``): xyz (n, 3), snap_cm (n,)."""
    sizes = np.array([m.local.shape[0] for m in meshes])
    vbase = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    faces = np.concatenate([np.asarray(m.faces, dtype=np.int64) + vbase[i] for i, m in enumerate(meshes)])
    fgroup = np.repeat(np.arange(len(meshes)), [m.faces.shape[0] for m in meshes])
    local = np.concatenate([m.local for m in meshes])
    face, bary, snap = locate_points(local, faces, points, point_group=panel, face_group=fgroup,
                                     n_groups=len(meshes))
    corner = np.concatenate([m.xyz for m in meshes])[faces[face]]  # (n, 3, 3)
    # Three weighted corners summed in a fixed order: bit-identical across runs.
    xyz = bary[:, 0:1] * corner[:, 0] + bary[:, 1:2] * corner[:, 1] + bary[:, 2:3] * corner[:, 2]
    return xyz, snap


def lift_with_report(garment: Garment, samples: Samples, config: BuildConfig = DEFAULT):
    """:func:`lift_samples` plus a :class:`LiftReport`.

    Returns
    -------
    samples : Samples with ``xyz`` (n, 3) float64 cm
    report : LiftReport
    """
    pattern = garment.pattern
    n_panels = len(pattern.panels)
    panel = np.asarray(samples.panel)
    if samples.local.shape[0] != panel.shape[0] or (panel.size and not 0 <= panel.min() <= panel.max() < n_panels):
        raise GarmentError("lift_failed", "samples do not match the garment's panels", file=pattern.source)
    if garment.meshes is not None and len(garment.meshes) != n_panels:
        raise GarmentError("lift_failed", f"{len(garment.meshes)} panel meshes for {n_panels} panels",
                           file=pattern.source)
    if garment.meshes is None:
        xyz = np.empty((panel.shape[0], 3))
        for i, p in enumerate(pattern.panels):
            sel = np.flatnonzero(panel == i)
            xyz[sel] = p.place(samples.local[sel])
        snap = np.zeros(panel.shape[0])
    else:  # every panel in one call: the per-call cost of numpy is paid once per garment
        xyz, snap = _lift_meshes(garment.meshes, samples.local, panel)
    n_snap = np.bincount(panel[snap > 0], minlength=n_panels)
    max_snap = np.zeros(n_panels)
    np.maximum.at(max_snap, panel, snap)
    bad = np.flatnonzero(~(max_snap <= config.outline_tol_cm))
    if bad.size:
        i = int(bad[0])
        sel = np.flatnonzero(panel == i)
        k = sel[int(np.argmax(snap[sel]))]
        x, y = samples.local[k]
        raise GarmentError(
            "lift_failed",
            f"particle at ({x:.3f}, {y:.3f}) cm is {max_snap[i]:.3g} cm outside the flat "
            f"panel mesh (outline_tol_cm={config.outline_tol_cm})",
            file=garment.files[1] if len(garment.files) > 1 else pattern.source, field=pattern.panels[i].name,
        )
    if not np.isfinite(xyz).all():
        raise GarmentError("lift_failed", "non-finite lifted positions", file=pattern.source)
    freeze(xyz)
    out = Samples(local=samples.local, panel=samples.panel, boundary=samples.boundary, xyz=xyz,
                  density_cm2=samples.density_cm2)
    report = LiftReport(int(n_snap.sum()), float(max_snap.max(initial=0.0)), tuple(int(v) for v in n_snap),
                        tuple(float(v) for v in max_snap))
    return out, report


def lift_samples(garment: Garment, samples: Samples, config: BuildConfig = DEFAULT) -> Samples:
    """3D positions of the particles.

    Parameters
    ----------
    garment : Garment; meshed (exact barycentric lift on the draped / box mesh) or rigid
        (``meshes is None``: xyz = R·(x, y, 0) + T)
    samples : Samples from :func:`gp_data.stages.remesh.remesh_garment`
    config : ``outline_tol_cm`` bounds the snap distance of particles outside the flat mesh

    Returns
    -------
    Samples, same particles, with ``xyz`` (n, 3) float64 cm.

    Raises
    ------
    GarmentError
        ``lift_failed`` when a particle lies farther than ``outline_tol_cm`` outside its
        flat panel mesh, or samples and garment disagree.
    """
    return lift_with_report(garment, samples, config)[0]
