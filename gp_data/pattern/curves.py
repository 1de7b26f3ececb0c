"""Exact evaluation of GarmentCode edge curves, arc length, and discretisation.

Every edge of a panel runs from vertex ``start`` to vertex ``end`` and is one of

* ``straight``  -- the segment s -> e;
* ``quadratic`` -- a quadratic Bezier s, c, e;
* ``cubic``     -- a cubic Bezier s, c1, c2, e;
* ``circle``    -- a circular arc of radius r from s to e (SVG large-arc and sweep flags).

Control points are stored absolute (panel-local cm) in :class:`gp_data.records.Edge`;
:mod:`gp_data.pattern.spec` converts GarmentCode's relative coordinates. Curve parameter
``t`` runs over [0, 1]; t = 0 and t = 1 give the exact vertices.
"""
from __future__ import annotations

import numpy as np

from gp_data.geometry import cross2
from gp_data.records import Edge, Panel

# Gauss-Legendre nodes on [0, 1] for arc length of Bezier edges: 24 panels x 8 nodes
# integrate the (smooth) speed of real GarmentCode curves to ~1e-10 relative.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_N_PANELS = 24
_GL_T = ((np.arange(_N_PANELS)[:, None] + (_GL_X[None, :] + 1) / 2) / _N_PANELS).ravel()
_GL_WT = np.tile(_GL_W / 2 / _N_PANELS, _N_PANELS)
# Fine grid used to invert arc length for equal-spacing sampling of Bezier edges.
_INV_GRID = 1025


def _endpoints(panel: Panel, edge: Edge) -> tuple[np.ndarray, np.ndarray]:
    return panel.vertices[edge.start], panel.vertices[edge.end]


def _edge_ends(panel: Panel) -> tuple[np.ndarray, np.ndarray]:
    """(e, 2) start and (e, 2) end vertices of every edge (cm), read-only, cached on the panel."""
    cache = _panel_cache(panel, "_edge_ends")
    if "all" not in cache:
        s = panel.vertices[[edge.start for edge in panel.edges]]
        e = panel.vertices[[edge.end for edge in panel.edges]]
        s.flags.writeable = e.flags.writeable = False
        cache["all"] = (s, e)
    return cache["all"]


def _bezier(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Bernstein evaluation. ctrl (k+1, 2), t (m,) -> (m, 2)."""
    k = ctrl.shape[0] - 1
    t = t[:, None]
    u = 1.0 - t
    if k == 2:
        return u * u * ctrl[0] + 2 * u * t * ctrl[1] + t * t * ctrl[2]
    if k == 3:
        return u**3 * ctrl[0] + 3 * u * u * t * ctrl[1] + 3 * u * t * t * ctrl[2] + t**3 * ctrl[3]
    return u * ctrl[0] + t * ctrl[1]


def _bezier_deriv(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    k = ctrl.shape[0] - 1
    d = k * np.diff(ctrl, axis=0)
    return _bezier(d, t) if k > 1 else np.broadcast_to(d[0], (t.shape[0], 2))


def arc_geometry(s: np.ndarray, e: np.ndarray, radius: float, large_arc: bool, right: bool):
    """Centre, radius, start angle and signed sweep of a circle edge.

    ``right`` is the SVG sweep flag read in the y-up pattern frame: True means the arc turns
    counter-clockwise (positive sweep) from s to e, so a minor arc bulges to the right of
    s -> e. (Checked on real garments: the other reading makes outlines self-intersect.)
    A radius below half the chord is raised to half the chord (a half circle), as SVG does.

    Returns
    -------
    centre : (2,) float64, cm
    radius : float, cm
    theta0 : float, rad
    sweep : float, rad (signed)
    """
    d = e - s
    chord = float(np.hypot(d[0], d[1]))
    r = max(float(radius), chord / 2)
    h = np.sqrt(max(r * r - chord * chord / 4, 0.0))
    left = np.array([-d[1], d[0]]) / chord
    ccw = bool(right)
    centre_left = ccw != bool(large_arc)
    c = (s + e) / 2 + (h if centre_left else -h) * left
    a0 = np.arctan2(s[1] - c[1], s[0] - c[0])
    a1 = np.arctan2(e[1] - c[1], e[0] - c[0])
    if ccw:
        sweep = (a1 - a0) % (2 * np.pi)
    else:
        sweep = -((a0 - a1) % (2 * np.pi))
    return c, r, float(a0), float(sweep)


def edge_points(panel: Panel, i: int, t) -> np.ndarray:
    """Exact points of edge ``i`` at curve parameters ``t``.

    Parameters
    ----------
    panel : Panel
    i : int, edge index
    t : (m,) float64 in [0, 1]

    Returns
    -------
    (m, 2) float64, cm, panel-local. t = 0 / 1 return the exact start / end vertex.
    """
    edge = panel.edges[i]
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    s, e = _endpoints(panel, edge)
    if edge.kind == "circle":
        c, r, a0, sweep = _edge_arc(panel, i)
        a = a0 + sweep * t
        pts = c + r * np.stack([np.cos(a), np.sin(a)], axis=1)
    elif edge.kind in ("quadratic", "cubic"):
        pts = _bezier(_controls(panel, i), t)
    else:
        pts = s + t[:, None] * (e - s)
    # Keep the exact vertices (trig and Bernstein round-off would move them by ~1e-14).
    pts[t == 0.0] = s
    pts[t == 1.0] = e
    return pts


def edge_length(panel: Panel, i: int) -> float:
    """Arc length of edge ``i`` (cm): exact for straight and circle edges, Gauss-Legendre for Beziers."""
    edge = panel.edges[i]
    s, e = _endpoints(panel, edge)
    if edge.kind == "circle":
        _, r, _, sweep = _edge_arc(panel, i)
        return float(r * abs(sweep))
    if edge.kind in ("quadratic", "cubic"):
        v = _bezier_deriv(_controls(panel, i), _GL_T)
        return float(np.hypot(v[:, 0], v[:, 1]) @ _GL_WT)
    return float(np.hypot(*(e - s)))


_GRID = np.linspace(0.0, 1.0, _INV_GRID)
_UNIT: dict[int, np.ndarray] = {}


def _unit_steps(n_segments: int) -> np.ndarray:
    """``np.linspace(0, 1, n_segments + 1)``, read-only, memoised (an outline asks for it per edge)."""
    u = _UNIT.get(n_segments)
    if u is None:
        u = np.linspace(0.0, 1.0, n_segments + 1)
        u.flags.writeable = False
        if len(_UNIT) < 4096:
            _UNIT[n_segments] = u
    return u


def _panel_cache(panel: Panel, what: str) -> dict:
    """A cache dict on the (immutable) panel: outlines, arc-length tables, edge lengths, area."""
    return panel.__dict__.setdefault(what, {})


def _controls(panel: Panel, i: int) -> np.ndarray:
    """(k + 1, 2) control polygon s, controls..., e of Bezier edge ``i`` (cached per edge)."""
    cache = _panel_cache(panel, "_controls")
    if i not in cache:
        edge = panel.edges[i]
        s, e = _endpoints(panel, edge)
        cache[i] = np.vstack([s, edge.controls, e])
        cache[i].flags.writeable = False  # shared by every later call
    return cache[i]


def _edge_arc(panel: Panel, i: int):
    """:func:`arc_geometry` of circle edge ``i`` (cached per edge)."""
    cache = _panel_cache(panel, "_arcs")
    if i not in cache:
        edge = panel.edges[i]
        cache[i] = arc_geometry(*_endpoints(panel, edge), *edge.circle)
    return cache[i]


def _arc_table(panel: Panel, i: int) -> np.ndarray:
    """Cumulative chord length (cm) of a Bezier edge over the ``_INV_GRID`` grid of t
    (cached per edge: every outline resolution inverts the same table)."""
    cache = _panel_cache(panel, "_arc_tables")
    if i not in cache:
        p = _bezier(_controls(panel, i), _GRID)
        cache[i] = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        cache[i].flags.writeable = False  # shared by every later call
    return cache[i]


def _arclength_params(panel: Panel, i: int, n_segments: int) -> np.ndarray:
    """Curve parameters of n_segments + 1 points equally spaced in arc length."""
    u = _unit_steps(n_segments)
    edge = panel.edges[i]
    if edge.kind not in ("quadratic", "cubic"):
        return u  # straight lines and arcs are arc-length parametrised already
    cum = _arc_table(panel, i)
    t = np.interp(u * cum[-1], cum, _GRID)
    t[0], t[-1] = 0.0, 1.0
    return t


def sample_edge(panel: Panel, i: int, n_segments: int) -> np.ndarray:
    """``n_segments + 1`` points along edge ``i``, equally spaced in arc length.

    Returns
    -------
    (n_segments + 1, 2) float64, cm; first and last rows are exactly the edge's vertices.
    """
    n_segments = max(int(n_segments), 1)
    return edge_points(panel, i, _arclength_params(panel, i, n_segments))


def n_segments_for(length: float, max_segment_cm: float) -> int:
    """Number of equal segments so that none is longer than ``max_segment_cm``."""
    return max(1, int(np.ceil(length / max_segment_cm - 1e-9)))


def edge_polyline(panel: Panel, i: int, max_segment_cm: float) -> np.ndarray:
    """Polyline of edge ``i`` with arc-length segments of at most ``max_segment_cm``.

    Returns
    -------
    (k + 1, 2) float64, cm, exact start and end vertex included.
    """
    return sample_edge(panel, i, n_segments_for(edge_length(panel, i), max_segment_cm))


def edge_order(panel: Panel) -> np.ndarray:
    """Edge indices in loop order, starting at edge 0 (edge k+1 starts where edge k ends).

    Equals ``range(n)`` for GarmentCode's own loops; differs for loops :mod:`gp_data.pattern.spec`
    reversed to make them counter-clockwise (edge indices are kept for the stitches).
    """
    nxt = {e.start: k for k, e in enumerate(panel.edges)}
    order, k = [], 0
    for _ in panel.edges:
        order.append(k)
        k = nxt[panel.edges[k].end]
    return np.asarray(order, dtype=np.int64)


def panel_outline(panel: Panel, max_segment_cm: float = 0.5, n_segments=None):
    """The closed outline of a panel as a polyline.

    Parameters
    ----------
    panel : Panel
    max_segment_cm : float
        Maximum segment length (arc length) per edge.
    n_segments : sequence of int indexed by edge, optional
        Segments per edge, overriding ``max_segment_cm`` (used to match seam counts).

    Returns
    -------
    points : (m, 2) float64, cm. Counter-clockwise (spec loops are normalised to CCW by
        :mod:`gp_data.pattern.spec`), first point not repeated; every panel vertex is included exactly.
    edge_id : (m,) int64. ``points[k] -> points[k+1]`` lies on edge ``edge_id[k]``;
        ``points[k]`` is the start vertex of that edge when it is the edge's first point.
    """
    # Every stage asks for outlines (spec checks, ingest, remesh, pack, filter): cache them on
    # the (immutable) panel; callers get copies, so none can corrupt the cache.
    key = (float(max_segment_cm), None if n_segments is None else tuple(int(n) for n in n_segments))
    cache = _panel_cache(panel, "_outline_cache")
    if key not in cache:
        order = edge_order(panel)
        if n_segments is None:
            counts = [n_segments_for(x, max_segment_cm) for x in edge_lengths(panel)]
        else:
            counts = [max(int(n), 1) for n in n_segments]
        cache[key] = _outline(panel, order, counts)
    return cache[key][0].copy(), cache[key][1].copy()


def _outline(panel: Panel, order: np.ndarray, counts: list) -> tuple[np.ndarray, np.ndarray]:
    """:func:`panel_outline`'s points and edge ids for ``counts[i]`` segments on edge i.

    Each edge gives :func:`sample_edge` without its end point. The straight edges (most of a
    GarmentCode panel) are evaluated all at once, with :func:`edge_points`' own arithmetic
    (s + t (e - s), t from ``np.linspace``, exact start vertex), so the points are the same bits.
    """
    n = np.array([counts[i] for i in order], dtype=np.int64)
    ids = np.repeat(order, n)
    start = np.cumsum(n) - n
    pts = np.empty((int(n.sum()), 2))
    straight = np.array([panel.edges[i].kind not in _CURVED for i in order], dtype=bool)
    if straight.any():
        rows = np.flatnonzero(np.repeat(straight, n))
        e_of = ids[rows]
        s, e = _edge_ends(panel)
        t = np.concatenate([_unit_steps(counts[i])[:-1] for i in order[straight]])
        pts[rows] = s[e_of] + t[:, None] * (e[e_of] - s[e_of])
        first = start[straight]
        pts[first] = s[order[straight]]  # t = 0: the exact vertex (as edge_points)
    for k in np.flatnonzero(~straight).tolist():
        i = int(order[k])
        pts[start[k]: start[k] + n[k]] = sample_edge(panel, i, counts[i])[:-1]
    return pts, ids


_CURVED = ("circle", "quadratic", "cubic")


def edge_lengths(panel: Panel) -> tuple[float, ...]:
    """:func:`edge_length` of every edge of ``panel`` (cm), cached on the panel."""
    cache = _panel_cache(panel, "_edge_lengths")
    if "all" not in cache:
        cache["all"] = tuple(edge_length(panel, i) for i in range(len(panel.edges)))
    return cache["all"]


def edge_area_term(panel: Panel, i: int) -> float:
    """Exact Green's-theorem term (1/2)∮ x dy − y dx of edge ``i`` (cm^2).

    Straight: the shoelace term. Bezier: Gauss-Legendre, exact for these polynomial
    integrands. Circle: (1/2) c × (e − s) + (1/2) r^2 Δθ.
    """
    edge = panel.edges[i]
    s, e = _endpoints(panel, edge)
    if edge.kind == "circle":
        c, r, _, sweep = arc_geometry(s, e, *edge.circle)
        return float(0.5 * cross2(c, e - s) + 0.5 * r * r * sweep)
    if edge.kind in ("quadratic", "cubic"):
        ctrl = np.vstack([s, edge.controls, e])
        t = (_GL_X + 1) / 2
        return float(0.5 * (cross2(_bezier(ctrl, t), _bezier_deriv(ctrl, t)) @ (_GL_W / 2)))
    return float(0.5 * cross2(s, e))


def signed_area(panel: Panel) -> float:
    """Exact signed area of the panel's curved outline (cm^2): positive when the loop runs
    counter-clockwise; cached on the panel."""
    cache = _panel_cache(panel, "_area")
    if "signed" not in cache:
        # straight edges' shoelace terms all at once (edge_area_term's arithmetic), summed in
        # edge order with the others, as ``sum`` of the per-edge terms would
        s, e = _edge_ends(panel)
        shoelace = (0.5 * (s[:, 0] * e[:, 1] - s[:, 1] * e[:, 0])).tolist()
        cache["signed"] = sum(shoelace[i] if edge.kind not in _CURVED else edge_area_term(panel, i)
                              for i, edge in enumerate(panel.edges))
    return cache["signed"]


def panel_area(panel: Panel) -> float:
    """Exact area enclosed by the panel's curved outline (cm^2), cached on the panel."""
    return abs(signed_area(panel))
