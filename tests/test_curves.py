"""Exact curves: endpoints kept, lengths, equal spacing, arcs on their circle, areas."""
import numpy as np
import pytest
import shapely
from conftest import SIM_FIXTURES, SPEC_FIXTURES, spec_file

from gp_data.geometry import polygon_area
from gp_data.pattern import curves, spec
from gp_data.records import Edge, Panel

PATTERNS = [spec.load_pattern(spec_file(f)) for f in SIM_FIXTURES + SPEC_FIXTURES]
EDGES = [(p, i) for pat in PATTERNS for p in pat.panels for i in range(len(p.edges))]


def test_fixtures_cover_every_curve_kind():
    kinds = {p.edges[i].kind for p, i in EDGES}
    assert kinds == {"straight", "quadratic", "cubic", "circle"}


@pytest.mark.parametrize("max_seg", [0.25, 2.0])
def test_polyline_keeps_vertices_and_length(max_seg):
    for p, i in EDGES:
        e = p.edges[i]
        poly = curves.edge_polyline(p, i, max_seg)
        assert np.array_equal(poly[0], p.vertices[e.start]) and np.array_equal(poly[-1], p.vertices[e.end])
        seg = np.hypot(*np.diff(poly, axis=0).T)
        length = curves.edge_length(p, i)
        # chords are never longer than the arc, and a fine polyline converges to the arc length
        assert seg.max() <= max_seg * (1 + 1e-9) + 1e-12
        assert seg.sum() <= length * (1 + 1e-9)
        fine = np.hypot(*np.diff(curves.sample_edge(p, i, 4000), axis=0).T).sum()
        assert fine == pytest.approx(length, rel=1e-6)


def test_sample_edge_is_equally_spaced_in_arc_length():
    for p, i in EDGES:
        pts = curves.sample_edge(p, i, 20)
        # arc length between consecutive samples, measured on a fine sub-sampling of each piece
        t = curves._arclength_params(p, i, 20)
        fine = [curves.edge_points(p, i, np.linspace(a, b, 50)) for a, b in zip(t[:-1], t[1:])]
        arcs = np.array([np.hypot(*np.diff(f, axis=0).T).sum() for f in fine])
        assert np.allclose(pts[[0, -1]], p.vertices[[p.edges[i].start, p.edges[i].end]])
        assert arcs.std() / arcs.mean() < 2e-3


def test_circle_points_lie_on_their_circle():
    n = 0
    for p, i in EDGES:
        e = p.edges[i]
        if e.kind != "circle":
            continue
        c, r, _, sweep = curves.arc_geometry(p.vertices[e.start], p.vertices[e.end], *e.circle)
        pts = curves.sample_edge(p, i, 33)
        assert np.allclose(np.hypot(*(pts - c).T), r, atol=1e-9)
        assert curves.edge_length(p, i) == pytest.approx(r * abs(sweep))
        n += 1
    assert n > 10


def test_quarter_circle_and_known_bezier():
    verts = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    arc = Edge(0, 1, "circle", np.zeros((0, 2)), (1.0, False, True))
    p = Panel("t", verts, (arc, Edge(1, 2, "straight", np.zeros((0, 2))), Edge(2, 0, "straight", np.zeros((0, 2)))),
              np.zeros(3), np.zeros(3))
    assert curves.edge_length(p, 0) == pytest.approx(np.pi / 2)
    mid = curves.edge_points(p, 0, [0.5])[0]
    assert np.allclose(mid, [np.sqrt(0.5), np.sqrt(0.5)])  # counter-clockwise about the origin
    assert curves.panel_area(p) == pytest.approx(np.pi / 4, rel=1e-5)
    # quadratic Bezier (0,0) (1,2) (2,0): area under it = 4/3
    q = Edge(0, 1, "quadratic", np.array([[1.0, 2.0]]))
    verts = np.array([[2.0, 0.0], [0.0, 0.0]])
    p2 = Panel("q", verts, (Edge(1, 0, "straight", np.zeros((0, 2))), Edge(0, 1, "quadratic", np.array([[1.0, 2.0]]))),
               np.zeros(3), np.zeros(3))
    assert curves.panel_area(p2) == pytest.approx(4 / 3, rel=1e-5)
    assert q.kind == "quadratic"


def test_outline_is_ccw_simple_and_matches_area():
    for pat in PATTERNS:
        for p in pat.panels:
            pts, ids = curves.panel_outline(p, 0.5)
            assert polygon_area(pts) > 0
            assert shapely.LinearRing(pts).is_simple
            # the outline visits the edges in loop order and starts each edge at its exact vertex
            starts = np.flatnonzero(np.r_[True, np.diff(ids) != 0])
            assert np.array_equal(pts[starts], p.vertices[[p.edges[k].start for k in ids[starts]]])
            assert curves.panel_area(p) == pytest.approx(shapely.Polygon(pts).area, rel=2e-3)
