"""Lifting remeshed particles to 3D on real draped garments (and rigid ones)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely
import trimesh
from conftest import SIM_FIXTURES, SPEC_FIXTURES, shared_dir
from scipy.spatial import cKDTree
from test_remesh import check_samples, curve_distance, near_curve

from gp_data.config import DEFAULT
from gp_data.errors import GarmentError
from gp_data.stages import ingest, lift, remesh

SURFACE_TOL_CM = 1e-4
SEAM_TOL_CM = 0.5


def surface_distance(mesh, xyz: np.ndarray, k: int = 32) -> np.ndarray:
    """Upper bound on each point's distance to the panel's draped triangles.

    Exact point-triangle distance (trimesh) to the k triangles with the nearest centroids:
    the true distance is at most this, so a bound below the tolerance proves the point lies
    on the surface.
    """
    tri = mesh.xyz[mesh.faces]  # (f, 3, 3)
    k = min(k, tri.shape[0])
    _, cand = cKDTree(tri.mean(axis=1)).query(xyz, k=k)
    cand = cand.reshape(xyz.shape[0], k)
    closest = trimesh.triangles.closest_point(tri[cand.ravel()], np.repeat(xyz, k, axis=0))
    return np.linalg.norm(closest - np.repeat(xyz, k, axis=0), axis=1).reshape(-1, k).min(axis=1)


def seam_gaps(pattern, s) -> np.ndarray:
    """Per stitch: max 3D distance between the two edges' boundary particles, matched in order along the edges."""
    gaps = []
    for st in pattern.stitches:
        sides = []
        for name, e in ((st.panel_a, st.edge_a), (st.panel_b, st.edge_b)):
            i = pattern.panel_index(name)
            sel = np.flatnonzero((s.panel == i) & s.boundary)
            idx = sel[near_curve(pattern.panels[i], e, s.local[sel])]
            _, t = curve_distance(pattern.panels[i], e, s.local[idx])
            sides.append(s.xyz[idx[np.argsort(t)]])
        a, b = sides
        assert a.shape == b.shape and a.shape[0] >= 2, st
        # the seam may run in opposite directions on its two panels
        gaps.append(min(np.linalg.norm(a - b, axis=1).max(), np.linalg.norm(a - b[::-1], axis=1).max()))
    return np.array(gaps)


def check_lifted(garment, s, report):
    pattern = garment.pattern
    assert s.xyz.shape == (s.local.shape[0], 3) and s.xyz.dtype == np.float64
    assert np.isfinite(s.xyz).all()
    snapped_total = 0
    for i, mesh in enumerate(garment.meshes):
        sel = s.panel == i
        d = surface_distance(mesh, s.xyz[sel])
        assert d.max() <= SURFACE_TOL_CM, (mesh.name, d.max())
        # only outline particles can be outside the flat mesh, by at most ~0.1 cm
        _, snap = lift.lift_panel(mesh, s.local[sel])
        assert not (snap[~s.boundary[sel]] > 0).any(), mesh.name
        assert snap.max() <= 0.1, (mesh.name, snap.max())
        assert report.snapped_per_panel[i] == int((snap > 0).sum())
        assert report.max_snap_per_panel_cm[i] == pytest.approx(float(snap.max()), abs=0)
        snapped_total += report.snapped_per_panel[i]
    assert report.n_snapped == snapped_total
    gaps = seam_gaps(pattern, s)
    assert gaps.size == 0 or gaps.max() <= SEAM_TOL_CM, gaps.max()
    return gaps


def lifted(folder, config=DEFAULT):
    g = ingest.load_garment(folder, config)
    s0 = remesh.remesh_garment(g, config)
    s, report = lift.lift_with_report(g, s0, config)
    return g, s0, s, report


# ----------------------------------------------------------------------------- real fixtures
@pytest.mark.parametrize("folder", SIM_FIXTURES, ids=lambda p: p.name)
def test_lift_draped_fixture(folder):
    g, s0, s, report = lifted(folder)
    assert g.draped and g.meshes is not None
    # lifting keeps the particles and adds xyz only
    assert s.local is s0.local and s.panel is s0.panel and s.boundary is s0.boundary
    assert s.density_cm2 == s0.density_cm2
    check_lifted(g, s, report)
    # bit-identical when repeated
    s2 = lift.lift_samples(g, remesh.remesh_garment(g))
    assert np.array_equal(s2.xyz, s.xyz) and np.array_equal(s2.local, s.local)


def test_lifting_mesh_vertices_returns_their_positions():
    g = ingest.load_garment(SIM_FIXTURES[0])
    for mesh in g.meshes:
        xyz, snap = lift.lift_panel(mesh, mesh.local)
        assert not (snap > 0).any()
        assert np.abs(xyz - mesh.xyz).max() < 1e-9


def test_locate_points_matches_brute_force():
    """Containment and distance to the flat mesh agree with shapely on random points near and outside it."""
    g = ingest.load_garment(SIM_FIXTURES[2])
    mesh = g.meshes[0]
    rng = np.random.default_rng(0)
    lo, hi = mesh.local.min(axis=0) - 2.0, mesh.local.max(axis=0) + 2.0
    pts = rng.uniform(lo, hi, size=(3000, 2))
    face, bary, dist = lift.locate_points(mesh.local, mesh.faces, pts)
    region = shapely.union_all(shapely.polygons(mesh.local[mesh.faces]))
    expect = shapely.distance(region, shapely.points(pts))
    assert np.allclose(dist, expect, atol=1e-9)
    assert (dist == 0).sum() > 500 and (dist > 0).sum() > 500
    # the barycentric point lies in the returned face and, inside, is the query point itself
    corners = mesh.local[mesh.faces[face]]
    at = (bary[:, :, None] * corners).sum(axis=1)
    assert (bary >= 0).all() and np.allclose(bary.sum(axis=1), 1.0)
    assert np.allclose(np.linalg.norm(at - pts, axis=1), dist, atol=1e-9)


def test_particles_outside_the_flat_mesh_fail_with_category():
    g = ingest.load_garment(SIM_FIXTURES[3])
    s = remesh.remesh_garment(g)
    m = g.meshes[1]
    shifted = replace(m, local=m.local + np.array([3.0, 0.0]))  # the flat mesh no longer covers the panel
    g_bad = replace(g, meshes=g.meshes[:1] + (shifted,) + g.meshes[2:])
    with pytest.raises(GarmentError) as e:
        lift.lift_samples(g_bad, s)
    assert e.value.category == "lift_failed" and e.value.field == m.name
    # a looser tolerance accepts it, and reports the snaps
    _, report = lift.lift_with_report(g_bad, s, DEFAULT.replace(outline_tol_cm=5.0))
    assert report.snapped_per_panel[1] > 0 and 2.0 < report.max_snap_per_panel_cm[1] <= 3.0 + 1e-9


def test_mismatched_samples_fail():
    g = ingest.load_garment(SIM_FIXTURES[3])
    s = remesh.remesh_garment(g)
    bad = replace(s, panel=np.full_like(s.panel, len(g.pattern.panels)))
    with pytest.raises(GarmentError) as e:
        lift.lift_samples(g, bad)
    assert e.value.category == "lift_failed"


@pytest.mark.parametrize("folder", SPEC_FIXTURES, ids=lambda p: p.name)
def test_rigid_lift_is_the_panel_placement(folder):
    g = ingest.load_garment(folder)
    assert g.meshes is None
    s = lift.lift_samples(g, remesh.remesh_garment(g))
    check_samples(g.pattern, replace(s, xyz=None))
    for i, p in enumerate(g.pattern.panels):
        sel = s.panel == i
        loc, xyz = s.local[sel], s.xyz[sel]
        r, t = p.rotation_matrix, p.translation
        expect = loc[:, :1] * r[:, 0] + loc[:, 1:] * r[:, 1] + t
        assert np.abs(xyz - expect).max() < 1e-9
        # rigid: every pairwise distance is preserved
        j = np.random.default_rng(i).integers(0, loc.shape[0], size=(200, 2))
        d2 = np.linalg.norm(loc[j[:, 0]] - loc[j[:, 1]], axis=1)
        d3 = np.linalg.norm(xyz[j[:, 0]] - xyz[j[:, 1]], axis=1)
        assert np.abs(d2 - d3).max() < 1e-9


# ----------------------------------------------------------------------------- shared real data
def test_shared_draped_garments():
    root = shared_dir("garmentcode-sim")
    worst = 0.0
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        g, _, s, report = lifted(folder)
        gaps = check_lifted(g, s, report)
        worst = max(worst, float(gaps.max(initial=0.0)))
    assert worst < 0.1  # measured 0.047 cm on the 12 draped samples


def test_shared_large_box_meshes_with_cap():
    root = shared_dir("garmentcode-box")
    for name in ("rand_09VB18V7T2", "rand_I13BINJB2M", "rand_F0VMJHGYWN"):
        g, _, s, report = lifted(root / name)
        assert g.source_kind == "box" and len(s.panel) <= DEFAULT.max_particles
        check_lifted(g, s, report)


def test_locate_points_grouped_equals_one_mesh_at_a_time():
    """All panels in one call (lift_samples' way) give the same triangles, barycentrics and
    distances as each panel alone, for points inside, near and far outside."""
    g = ingest.load_garment(SIM_FIXTURES[2])
    rng = np.random.default_rng(1)
    pts, grp, alone = [], [], []
    for i, m in enumerate(g.meshes):
        lo, hi = m.local.min(axis=0) - 3.0, m.local.max(axis=0) + 3.0
        p = rng.uniform(lo, hi, size=(400, 2))
        pts.append(p)
        grp.append(np.full(len(p), i))
        alone.append(lift.locate_points(m.local, m.faces, p))
    base = np.cumsum([0] + [m.local.shape[0] for m in g.meshes])
    fbase = np.cumsum([0] + [m.faces.shape[0] for m in g.meshes])
    faces = np.concatenate([np.asarray(m.faces, np.int64) + base[i] for i, m in enumerate(g.meshes)])
    fgroup = np.repeat(np.arange(len(g.meshes)), np.diff(fbase))
    face, bary, dist = lift.locate_points(np.concatenate([m.local for m in g.meshes]), faces, np.concatenate(pts),
                                          point_group=np.concatenate(grp), face_group=fgroup,
                                          n_groups=len(g.meshes))
    off = np.cumsum([0] + [len(p) for p in pts])
    for i, (f1, b1, d1) in enumerate(alone):
        s = slice(off[i], off[i + 1])
        assert np.array_equal(face[s] - fbase[i], f1)
        assert np.array_equal(bary[s], b1) and np.array_equal(dist[s], d1)
