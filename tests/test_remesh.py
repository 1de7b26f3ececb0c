"""Area-constrained remeshing on real patterns: exact boundaries, counts, seams, cap, target."""
from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest
import shapely
from conftest import SIM_FIXTURES, SPEC_FIXTURES, shared_dir, spec_file
from scipy.spatial import cKDTree

from gp_data.config import DEFAULT
from gp_data.errors import GarmentError
from gp_data.geometry import polygon_area
from gp_data.pattern import curves, spec
from gp_data.stages import remesh

# Panels whose outline holds at most this share of area/density particles must be within
# 10% of area/density (on all real data the worst such panel is at 1.07; misses start at
# B / (A/d) = 0.77, where the fixed-spacing outline crowds the panel).
AREA_DOMINATED = 0.75


# ----------------------------------------------------------------------------- exact geometry
GRID = np.linspace(0.0, 1.0, 4097)


def curve_distance(panel, i: int, pts: np.ndarray):
    """Distance from points to edge i's exact curve, and the curve parameter of the closest point.

    Straight edges: exact projection. Curves: nearest of 4097 curve samples, then 40
    golden-section steps on the parameter bracket around it (bracket ~1e-12 in t), using
    :func:`gp_data.pattern.curves.edge_points` only: independent of the remesher's sampling.
    """
    pts = np.asarray(pts, dtype=np.float64)
    edge = panel.edges[i]
    if edge.kind == "straight":
        a, b = panel.vertices[edge.start], panel.vertices[edge.end]
        d = b - a
        t = np.clip((pts - a) @ d / (d @ d), 0.0, 1.0)
        return np.hypot(*(a + t[:, None] * d - pts).T), t
    _, j = cKDTree(curves.edge_points(panel, i, GRID)).query(pts)
    lo = GRID[np.maximum(j - 1, 0)]
    hi = GRID[np.minimum(j + 1, GRID.size - 1)]
    g = (np.sqrt(5.0) - 1.0) / 2.0

    def f(t):
        return ((curves.edge_points(panel, i, t) - pts) ** 2).sum(1)

    m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(m1), f(m2)
    for _ in range(40):  # classic golden section: one new evaluation per step
        left = f1 < f2
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
        new = np.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
        fn = f(new)
        m1, m2, f1, f2 = (np.where(left, new, m2), np.where(left, m1, new),
                          np.where(left, fn, f2), np.where(left, f1, fn))
    t = 0.5 * (lo + hi)
    # the end parameters are the exact vertices: try them too
    cands = np.stack([t, np.zeros_like(t), np.ones_like(t)], axis=1)
    d = np.stack([np.sqrt(f(cands[:, k])) for k in range(3)], axis=1)
    k = np.argmin(d, axis=1)
    return d[np.arange(len(t)), k], cands[np.arange(len(t)), k]


def near_curve(panel, i: int, pts: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """(n,) bool: the point lies within ``tol`` of edge i's exact curve."""
    samples = curves.edge_points(panel, i, GRID)
    d0, _ = cKDTree(samples).query(pts)
    # A point of the curve is within one sample spacing of its nearest sample.
    spacing = float(np.hypot(*np.diff(samples, axis=0).T).max())
    out = np.zeros(pts.shape[0], dtype=bool)
    cand = np.flatnonzero(d0 <= spacing + tol)
    if cand.size:
        out[cand] = curve_distance(panel, i, pts[cand])[0] < tol
    return out


def check_boundary_on_curves(panel, counts: np.ndarray, bpts: np.ndarray) -> None:
    """The outline particles are the exact curves, edge by edge, in order, vertices exact."""
    order = curves.edge_order(panel)  # loop order, from edge 0
    offsets = np.concatenate([[0], np.cumsum(counts[order])])
    assert offsets[-1] == bpts.shape[0]
    for k, e in enumerate(order):
        idx = np.arange(offsets[k], offsets[k + 1] + 1) % bpts.shape[0]
        d, t = curve_distance(panel, e, bpts[idx])
        assert d.max() < 1e-6, (panel.name, e, d.max())
        assert (np.diff(t) > 0).all(), (panel.name, e)  # in order along the edge
        # the edge's end points are its exact vertices
        assert np.array_equal(bpts[idx[0]], panel.vertices[panel.edges[e].start])
        assert np.array_equal(bpts[idx[-1]], panel.vertices[panel.edges[e].end])


def check_samples(pattern, s, density_expected=None):
    """Every invariant of remeshed samples that does not need 3D."""
    n = s.local.shape[0]
    assert s.local.shape == (n, 2) and s.local.dtype == np.float64
    assert s.panel.shape == (n,) and s.panel.dtype == np.int16
    assert s.boundary.shape == (n,) and s.boundary.dtype == bool
    assert s.xyz is None and np.isfinite(s.local).all()
    if density_expected is not None:
        assert s.density_cm2 == density_expected
    h = remesh.spacing_for_density(s.density_cm2)
    # panel by panel, every panel present, outline points first within each panel
    assert (np.diff(s.panel) >= 0).all()
    assert np.array_equal(np.unique(s.panel), np.arange(len(pattern.panels)))
    counts = remesh.edge_segment_counts(pattern, h)
    for i, p in enumerate(pattern.panels):
        sel = np.flatnonzero(s.panel == i)
        b = s.boundary[sel]
        nb = int(b.sum())
        assert b[:nb].all() and not b[nb:].any(), p.name
        loc = s.local[sel]
        bpts, ipts = loc[:nb], loc[nb:]
        # boundary particles: exactly on the outline curves, h-spaced counts per edge ...
        check_boundary_on_curves(p, counts[i], bpts)
        # ... forming a counter-clockwise simple polygon close to the panel's area
        area = curves.panel_area(p)
        assert abs(polygon_area(bpts) - area) < 0.05 * area, p.name
        assert shapely.LinearRing(bpts).is_simple, p.name
        # interior particles are strictly inside, at least 0.1 h from the outline
        if ipts.shape[0]:
            dense, _ = curves.panel_outline(p, 0.02)
            poly = shapely.Polygon(dense)
            shapely.prepare(poly)
            assert shapely.contains_xy(poly, ipts[:, 0], ipts[:, 1]).all(), p.name
            # nearest dense outline sample: the true distance is at most 0.01 cm smaller
            d_i, _ = cKDTree(dense).query(ipts)
            assert d_i.min() - 0.01 > 0.1 * h, (p.name, d_i.min() / h)
        assert np.unique(loc, axis=0).shape[0] == loc.shape[0], p.name
        # count: within 10% of area / density where the outline leaves room for it
        target = area / s.density_cm2
        if nb <= AREA_DOMINATED * target:
            assert abs(sel.size / target - 1.0) <= 0.10, (p.name, sel.size, target)
        else:  # boundary-dominated: the interior holds at most what the angle bound needs
            assert sel.size - nb <= 0.75 * target, (p.name, sel.size, nb, target)


def check_seams(pattern, s):
    """Both edges of every stitch carry the same number of boundary particles (on their exact curves)."""
    for st in pattern.stitches:
        ns = []
        for name, e in ((st.panel_a, st.edge_a), (st.panel_b, st.edge_b)):
            i = pattern.panel_index(name)
            sel = (s.panel == i) & s.boundary
            ns.append(int(near_curve(pattern.panels[i], e, s.local[sel]).sum()))
        assert ns[0] == ns[1] >= 2, (st, ns)


def digest(s) -> str:
    h = hashlib.sha256()
    for a in (s.local, s.panel, s.boundary):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr(s.density_cm2).encode())
    return h.hexdigest()


# ----------------------------------------------------------------------------- the mesher
def square(n: int = 10, size: float = 10.0) -> np.ndarray:
    t = np.arange(n) / n * size
    return np.concatenate([
        np.stack([t, np.zeros(n)], 1), np.stack([np.full(n, size), t], 1),
        np.stack([size - t, np.full(n, size)], 1), np.stack([np.zeros(n), size - t], 1),
    ])


def test_triangulate_outline_keeps_outline_and_is_a_disk():
    pts = square()
    for max_area in (None, 2.0, 0.5):
        v, t = remesh.triangulate_outline(pts, max_area, 25.0)
        b = pts.shape[0]
        assert np.array_equal(v[:b], pts)
        assert t.dtype == np.int32 and t.shape[0] == 2 * (v.shape[0] - b) + b - 2
        e1, e2 = v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]
        area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        assert (area > 0).all() and area.sum() == pytest.approx(100.0)
        if max_area is not None:
            assert area.max() <= max_area * (1 + 1e-9)
        # Steiner points are strictly interior
        assert (v[b:] > 0).all() and (v[b:] < 10).all()
    v1, _ = remesh.triangulate_outline(pts, 0.5, 25.0)
    v2, _ = remesh.triangulate_outline(pts, 2.0, 25.0)
    assert v1.shape[0] > v2.shape[0] > pts.shape[0]


def test_triangulate_outline_rejects_bad_outlines():
    bowtie = np.array([[0, 0], [4, 4], [4, 0], [0, 4.0]])
    with pytest.raises(GarmentError) as e:
        remesh.triangulate_outline(bowtie, 1.0, 25.0)
    assert e.value.category == "remesh_failed"
    dup = np.concatenate([square()[:5], square()[4:]])
    with pytest.raises(GarmentError) as e:
        remesh.triangulate_outline(dup, 1.0, 25.0)
    assert e.value.category == "remesh_failed"
    for bad in (np.array([[0, 0], [1, 0.0]]), np.array([[0, 0], [1, 0], [np.nan, 1]])):
        with pytest.raises(GarmentError) as e:
            remesh.triangulate_outline(bad, 1.0, 25.0)
        assert e.value.category == "remesh_failed"


def test_crossing_outline_is_remesh_failed_with_file_and_field():
    """A panel whose discretised outline crosses itself fails, naming the spec file and the panel."""
    from dataclasses import replace

    pat = spec.load_pattern(spec_file(SIM_FIXTURES[3]))  # skirt: straight 4-edge panels
    p = pat.panels[0]
    assert len(p.vertices) == 4 and all(e.kind == "straight" for e in p.edges)
    # Swap two vertices: the loop stays closed but becomes a bow-tie.
    bad = replace(p, vertices=p.vertices[[0, 2, 1, 3]])
    pat = replace(pat, panels=(bad,) + pat.panels[1:])
    with pytest.raises(GarmentError) as e:
        remesh.remesh_pattern(pat)
    assert e.value.category == "remesh_failed"
    assert e.value.file == pat.source and e.value.field == f"$.pattern.panels.{p.name}"
    v = np.array([[0, 0], [10, 0], [10, 10], [5, -1], [0, 10.0]])  # vertex 3 below edge 0
    with pytest.raises(GarmentError) as e:
        remesh.triangulate_outline(v, 5.0, 25.0)
    assert e.value.category == "remesh_failed"


# ----------------------------------------------------------------------------- real fixtures
@pytest.mark.parametrize("folder", SIM_FIXTURES + SPEC_FIXTURES, ids=lambda p: p.name)
def test_fixture_invariants(folder):
    pat = spec.load_pattern(spec_file(folder))
    s = remesh.remesh_pattern(pat)
    check_samples(pat, s, density_expected=DEFAULT.density_cm2)
    check_seams(pat, s)


def test_edge_counts_follow_spacing_and_match_on_seams():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[3]))
    h = 2.5
    counts = remesh.edge_segment_counts(pat, h)
    lengths = remesh.edge_lengths(pat)
    stitched = {(st.panel_a, st.edge_a) for st in pat.stitches} | {(st.panel_b, st.edge_b) for st in pat.stitches}
    for p, c, length in zip(pat.panels, counts, lengths):
        assert c.shape == (len(p.edges),) and (c >= 1).all()
        for e in range(len(p.edges)):
            if (p.name, e) not in stitched:
                assert c[e] == max(1, round(length[e] / h))
    uses = {}
    for st in pat.stitches:
        for key in ((st.panel_a, st.edge_a), (st.panel_b, st.edge_b)):
            uses[key] = uses.get(key, 0) + 1
    for st in pat.stitches:
        ia, ib = pat.panel_index(st.panel_a), pat.panel_index(st.panel_b)
        assert counts[ia][st.edge_a] == counts[ib][st.edge_b]
        if uses[(st.panel_a, st.edge_a)] == uses[(st.panel_b, st.edge_b)] == 1:  # not a chained seam
            mean = 0.5 * (lengths[ia][st.edge_a] + lengths[ib][st.edge_b]) / h
            assert counts[ia][st.edge_a] == max(1, round(mean))


def test_deterministic_in_process_and_across_processes():
    folder = SIM_FIXTURES[4]
    pat = spec.load_pattern(spec_file(folder))
    a = remesh.remesh_pattern(pat)
    # other work in between must not change the result (the mesher keeps no state)
    remesh.remesh_pattern(spec.load_pattern(spec_file(SIM_FIXTURES[1])))
    b = remesh.remesh_pattern(pat)
    assert digest(a) == digest(b)
    code = (
        "import hashlib, numpy as np, sys; sys.path.insert(0, 'tests');"
        "from gp_data.stages import remesh; from gp_data.pattern import spec; from test_remesh import digest;"
        f"print(digest(remesh.remesh_pattern(spec.load_pattern({str(spec_file(folder))!r}))))"
    )
    root = spec_file(folder).parents[4]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == digest(a)


def test_density_controls_the_count():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[3]))
    fine = remesh.remesh_pattern(pat, DEFAULT.replace(density_cm2=2.7))
    base = remesh.remesh_pattern(pat)
    check_samples(pat, fine, density_expected=2.7)
    area = sum(curves.panel_area(p) for p in pat.panels)
    assert abs(len(fine.panel) / (area / 2.7) - 1) < 0.1
    assert 1.7 < len(fine.panel) / len(base.panel) < 2.1


def test_cap_coarsens_the_density_never_drops():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[4]))  # ~780 particles at 5.4 cm^2
    base = remesh.remesh_pattern(pat)
    cap = 300
    s = remesh.remesh_pattern(pat, DEFAULT.replace(max_particles=cap))
    assert (1 - remesh.CAP_BAND) * cap <= len(s.panel) <= cap < len(base.panel)
    assert s.density_cm2 > DEFAULT.density_cm2
    check_samples(pat, s)  # still a complete, exact remesh at the recorded density
    check_seams(pat, s)
    assert digest(s) == digest(remesh.remesh_pattern(pat, DEFAULT.replace(max_particles=cap)))
    # a cap that is not reached changes nothing
    assert digest(remesh.remesh_pattern(pat, DEFAULT.replace(max_particles=len(base.panel)))) == digest(base)


@pytest.mark.parametrize("target", [250, 600, 2000])
def test_target_count_mode(target):
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[4]))
    cfg = DEFAULT.replace(target_particles=target)
    s = remesh.remesh_pattern(pat, cfg)
    tol = remesh.target_tolerance(target)
    assert tol == max(2, int(np.ceil(0.01 * target)))
    assert abs(len(s.panel) - target) <= tol
    check_samples(pat, s)
    assert digest(s) == digest(remesh.remesh_pattern(pat, cfg))


def test_min_angle_beyond_triangles_guarantee_is_a_config_error():
    from gp_data.errors import ConfigError

    pat = spec.load_pattern(spec_file(SIM_FIXTURES[3]))
    with pytest.raises(ConfigError):
        remesh.remesh_pattern(pat, DEFAULT.replace(min_angle_deg=40.0))


def test_unreachable_target_is_remesh_failed():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[1]))  # 12 panels, > 60 corners
    with pytest.raises(GarmentError) as e:
        remesh.remesh_pattern(pat, DEFAULT.replace(target_particles=16))
    assert e.value.category == "remesh_failed" and e.value.file == pat.source


# ----------------------------------------------------------------------------- shared real data
def test_shared_patterns_invariants():
    """All draped samples and every 15th GarmentCodeData pattern (20 of 300)."""
    sim = sorted(p for p in shared_dir("garmentcode-sim").iterdir() if p.is_dir())
    gcd = sorted(p for p in shared_dir("gcd-specs").iterdir() if p.is_dir())[::15]
    for folder in sim + gcd:
        pat = spec.load_pattern(spec_file(folder))
        s = remesh.remesh_pattern(pat)
        check_samples(pat, s, density_expected=DEFAULT.density_cm2)
        check_seams(pat, s)


def test_shared_cap_on_the_largest_garment():
    folder = shared_dir("garmentcode-box") / "rand_09VB18V7T2"
    pat = spec.load_pattern(spec_file(folder))
    s = remesh.remesh_pattern(pat)  # ~10k particles at 5.4 cm^2: capped at 8192
    assert (1 - remesh.CAP_BAND) * DEFAULT.max_particles <= len(s.panel) <= DEFAULT.max_particles
    assert s.density_cm2 > DEFAULT.density_cm2
    check_samples(pat, s)
