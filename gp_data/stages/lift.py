"""Lift panel-local particles to 3D: ``Samples`` -> ``Samples`` with ``xyz``.

Meshed garments (``garment.meshes`` given): every particle is located in its panel's flat
mesh (``PanelMesh.local`` / ``faces``, panel-local cm) and its 3D position is the
barycentric interpolation of the draped positions (``PanelMesh.xyz``) over the containing
triangle, so it lies exactly on the draped triangle mesh.

* Point location (:func:`locate_points`): a cKDTree over triangle centroids gives k
  candidate triangles per point; barycentric coordinates of all candidates are computed
  at once and the nearest candidate containing the point (all barycentrics >=
  -:data:`BARY_EPS`) wins. Every triangle lies within ``reach`` (largest centroid-to-corner
  distance) of its centroid, so a point whose k-th candidate centroid is still closer
  than best distance + reach is re-queried with 4k candidates: "outside" is proven.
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

from gp_data.config import DEFAULT, BuildConfig
from gp_data.errors import GarmentError
from gp_data.geometry import cross2, segment_projection
from gp_data.records import Garment, PanelMesh, Samples, freeze

BARY_EPS = 1e-9
"""Barycentric slack for "inside a triangle" (dimensionless; absorbs round-off on shared edges)."""
K_START = 8
"""Initial number of candidate triangles / segments per point."""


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


def locate_points(local: np.ndarray, faces: np.ndarray, points: np.ndarray, eps: float = BARY_EPS):
    """Closest point of a flat triangle mesh to each point: its triangle and barycentrics.

    A point inside the mesh gets its containing triangle (distance 0); a point outside gets
    the closest point of the mesh, which lies on a boundary edge (distance > 0).

    Candidates are the triangles with the k nearest centroids (cKDTree). Every triangle
    lies within ``reach`` (the largest centroid-to-corner distance) of its centroid, so a
    point is resolved once it is inside a candidate, or once the k-th candidate centroid is
    farther than best distance + reach; unresolved points are re-queried with 4k candidates.

    Parameters
    ----------
    local : (v, 2) float64, mesh vertices
    faces : (f, 3) int, counter-clockwise triangles
    points : (n, 2) float64
    eps : barycentric slack for "inside"

    Returns
    -------
    face : (n,) int64, triangle of the closest point
    bary : (n, 3) float64, barycentric coordinates of the closest point in ``face``
        (>= 0, summing to 1: the interpolated point lies on the triangle)
    dist : (n,) float64, distance from the point to the mesh (0 inside)
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n, nf = points.shape[0], faces.shape[0]
    face = np.zeros(n, dtype=np.int64)
    bary = np.zeros((n, 3))
    dist = np.full(n, np.inf)
    if n == 0:
        return face, bary, dist
    if nf == 0:
        raise ValueError("empty mesh")
    va, vb, vc = local[faces[:, 0]], local[faces[:, 1]], local[faces[:, 2]]
    centroid = (va + vb + vc) / 3.0
    r2 = np.maximum(np.maximum(((va - centroid) ** 2).sum(1), ((vb - centroid) ** 2).sum(1)),
                    ((vc - centroid) ** 2).sum(1))
    reach = float(np.sqrt(r2.max()))
    # Unbalanced, non-compact trees build ~2x faster and query as fast on mesh centroids.
    tree = cKDTree(centroid, balanced_tree=False, compact_nodes=False)
    todo = np.arange(n)
    k = min(K_START, nf)
    while todo.size:
        cdist, cand = tree.query(points[todo], k=k)
        cdist = cdist.reshape(todo.size, k)
        cand = cand.reshape(todo.size, k)
        q = points[todo][:, None, :]
        a, b, c = va[cand], vb[cand], vc[cand]  # (m, k, 2)
        e1, e2, qa = b - a, c - a, q - a
        det = cross2(e1, e2)
        l1 = cross2(qa, e2) / det
        l2 = cross2(e1, qa) / det
        l0 = 1.0 - l1 - l2
        inside = (l0 >= -eps) & (l1 >= -eps) & (l2 >= -eps)
        hit = inside.any(axis=1)
        r = np.flatnonzero(hit)
        j = np.argmax(inside[r], axis=1)  # nearest containing candidate
        lam = np.maximum(np.stack([l0[r, j], l1[r, j], l2[r, j]], axis=1), 0.0)
        idx = todo[r]
        face[idx] = cand[r, j]
        bary[idx] = lam / lam.sum(axis=1, keepdims=True)
        dist[idx] = 0.0
        # Outside every candidate: closest point on the candidates' edges.
        m = np.flatnonzero(~hit)
        if m.size:
            qm = q[m]
            t_ab, d_ab = segment_projection(qm, a[m], b[m])
            t_bc, d_bc = segment_projection(qm, b[m], c[m])
            t_ca, d_ca = segment_projection(qm, c[m], a[m])
            dd = np.stack([d_ab, d_bc, d_ca], axis=-1)  # (m, k, 3)
            flat = np.argmin(dd.reshape(m.size, -1), axis=1)  # first minimum: deterministic
            jj, ee = flat // 3, flat % 3
            rr = np.arange(m.size)
            best = dd[rr, jj, ee]
            tt = np.stack([t_ab, t_bc, t_ca], axis=-1)[rr, jj, ee]
            lam = np.zeros((m.size, 3))
            # edge e runs from corner e to corner (e + 1) % 3
            lam[rr, ee] = 1.0 - tt
            lam[rr, (ee + 1) % 3] = tt
            better = best < dist[todo[m]]
            idx = todo[m][better]
            face[idx] = cand[m, jj][better]
            bary[idx] = lam[better]
            dist[idx] = best[better]
        if k == nf:
            break
        # Unresolved: outside all candidates, and an untried triangle could be closer.
        unsure = ~hit & (cdist[:, -1] < dist[todo] + reach)
        todo = todo[unsure]
        k = min(4 * k, nf)
    return face, bary, dist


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
    faces = np.asarray(mesh.faces, dtype=np.int64)
    face, bary, snap = locate_points(mesh.local, faces, points)
    corner = mesh.xyz[faces[face]]  # (n, 3, 3)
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
    xyz = np.empty((panel.shape[0], 3))
    n_snap = [0] * n_panels
    max_snap = [0.0] * n_panels
    order = np.argsort(panel, kind="stable")
    bounds = np.searchsorted(panel[order], np.arange(n_panels + 1))
    for i, p in enumerate(pattern.panels):
        sel = order[bounds[i]: bounds[i + 1]]
        if sel.size == 0:
            continue
        pts = samples.local[sel]
        if garment.meshes is None:
            xyz[sel] = p.place(pts)
            continue
        x, snap = lift_panel(garment.meshes[i], pts)
        xyz[sel] = x
        n_snap[i] = int((snap > 0).sum())
        max_snap[i] = float(snap.max())
        if not max_snap[i] <= config.outline_tol_cm:
            k = int(np.argmax(snap))
            raise GarmentError(
                "lift_failed",
                f"particle at ({pts[k, 0]:.3f}, {pts[k, 1]:.3f}) cm is {max_snap[i]:.3g} cm outside the flat "
                f"panel mesh (outline_tol_cm={config.outline_tol_cm})",
                file=garment.files[1] if len(garment.files) > 1 else pattern.source, field=p.name,
            )
    if not np.isfinite(xyz).all():
        raise GarmentError("lift_failed", "non-finite lifted positions", file=pattern.source)
    freeze(xyz)
    out = Samples(local=samples.local, panel=samples.panel, boundary=samples.boundary, xyz=xyz,
                  density_cm2=samples.density_cm2)
    report = LiftReport(int(sum(n_snap)), float(max(max_snap, default=0.0)), tuple(n_snap), tuple(max_snap))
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
