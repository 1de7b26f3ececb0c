"""Keep or filter a packed garment: padded overlap and the per-side bounding box.

``check_layout(pattern, layout, config) -> (status, category, message)``:

- ``("overlap", "overlap", msg)`` when padded panels of one side overlap (outlines closer than
  ``2 · config.padding_cm``), checked on the real packed outlines, not only ``Layout.overlap``;
- ``("out_of_bbox", "out_of_bbox", msg)`` when a side leaves ``config.bbox`` (per side: the back
  side is checked after removing ``Layout.side_offset_cm``), ``msg`` saying which side, which
  edge and by how far;
- ``("ok", None, None)`` otherwise.

The geometric helpers (:func:`packed_outlines`, :func:`packed_overlap`, :func:`padded_pairs`)
work on plain (m, 2) outlines, so validation can also run them on recovered patterns.
"""
from __future__ import annotations

import numpy as np
import shapely

from gp_data.config import DEFAULT, BuildConfig
from gp_data.pattern import curves
from gp_data.records import Layout, Pattern

DISTANCE_TOL_CM = 1e-6
"""Slack on the padded-distance test, for floating-point noise only (cm)."""


def packed_outlines(pattern: Pattern, layout: Layout, max_segment_cm: float | None = None) -> list[np.ndarray]:
    """Each panel's outline at its packed position.

    Returns
    -------
    list of (m_i, 2) float64, cm, in (u, v), the side offset included; ``max_segment_cm``
    defaults to ``DEFAULT.curve_max_segment_cm``.
    """
    seg = DEFAULT.curve_max_segment_cm if max_segment_cm is None else max_segment_cm
    if len(layout.placements) != len(pattern.panels):
        raise ValueError(f"layout has {len(layout.placements)} placements for {len(pattern.panels)} panels")
    return [pl.apply(curves.panel_outline(p, seg)[0]) for p, pl in zip(pattern.panels, layout.placements)]


def _polygons(polygons):
    return np.asarray([p if isinstance(p, shapely.Geometry) else shapely.Polygon(np.asarray(p, dtype=np.float64))
                       for p in polygons], dtype=object)


def packed_overlap(polygons, min_area_cm2: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Exact overlap of packed panel outlines, without padding.

    Parameters
    ----------
    polygons : sequence of (m, 2) arrays (closed loops, first point not repeated) or shapely Polygons
    min_area_cm2 : pairs whose intersection is smaller than this only touch (shared edge or corner)

    Returns
    -------
    pairs : (k, 2) int64, i < j, sorted, panels whose interiors overlap (containment included)
    areas : (k,) float64, cm^2, the intersection areas
    """
    g = _polygons(polygons)
    if len(g) < 2:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    a, b = shapely.STRtree(g).query(g, predicate="intersects")
    keep = a < b
    a, b = a[keep], b[keep]
    areas = shapely.area(shapely.intersection(g[a], g[b]))
    keep = areas > min_area_cm2
    pairs = np.stack([a[keep], b[keep]], axis=1).astype(np.int64)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order], areas[keep][order]


def padded_pairs(polygons, padding_cm: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of outlines closer than ``2 · padding_cm`` (each panel padded by ``padding_cm``).

    Returns
    -------
    pairs : (k, 2) int64, i < j, sorted
    distances : (k,) float64, cm, their outline distances (0 when they intersect)
    """
    g = _polygons(polygons)
    limit = 2.0 * padding_cm - DISTANCE_TOL_CM
    if len(g) < 2 or limit <= 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    a, b = shapely.STRtree(g).query(g, predicate="dwithin", distance=limit)
    keep = a < b
    a, b = a[keep], b[keep]
    dist = shapely.distance(g[a], g[b])
    keep = dist < limit
    pairs = np.stack([a[keep], b[keep]], axis=1).astype(np.int64)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order], dist[keep][order]


def side_extents(pattern: Pattern, layout: Layout, outlines=None) -> dict:
    """side -> (u_min, u_max, v_min, v_max) cm of that side's packed outlines, offset removed."""
    outlines = packed_outlines(pattern, layout) if outlines is None else outlines
    out = {}
    for side in ("front", "back"):
        idx = [i for i, pl in enumerate(layout.placements) if pl.side == side]
        if not idx:
            continue
        pts = np.concatenate([outlines[i] for i in idx])
        du = layout.side_offset_cm if side == "back" else 0.0
        out[side] = (float(pts[:, 0].min() - du), float(pts[:, 0].max() - du),
                     float(pts[:, 1].min()), float(pts[:, 1].max()))
    return out


def bbox_excess(extent, bbox) -> dict:
    """How far (cm, > 0) an extent passes each bbox edge: keys among u_min, u_max, v_min, v_max."""
    ex = {"u_min": bbox[0] - extent[0], "u_max": extent[1] - bbox[1],
          "v_min": bbox[2] - extent[2], "v_max": extent[3] - bbox[3]}
    return {k: float(v) for k, v in ex.items() if v > 0}


def check_layout(pattern: Pattern, layout: Layout, config: BuildConfig = DEFAULT):
    """Filter decision for a packed garment (see the module docstring).

    Returns
    -------
    (status, category, message): status in ``"ok"``, ``"overlap"``, ``"out_of_bbox"``;
    category is the :data:`gp_data.errors.CATEGORIES` entry of the same name (None when ok);
    message says why (None when ok).
    """
    outlines = packed_outlines(pattern, layout, config.curve_max_segment_cm)
    names = [p.name for p in pattern.panels]
    bad = []
    for side in ("front", "back"):
        idx = np.array([i for i, pl in enumerate(layout.placements) if pl.side == side], dtype=np.int64)
        if len(idx) >= 2:
            pairs, dist = padded_pairs([outlines[i] for i in idx], config.padding_cm)
            bad += [(names[idx[a]], names[idx[b]], d) for (a, b), d in zip(pairs, dist)]
    if layout.overlap or bad:
        shown = ", ".join(f"{a}/{b} ({d:.2f} cm)" for a, b, d in bad[:5]) or "flagged by the packer"
        more = f" (+{len(bad) - 5} more)" if len(bad) > 5 else ""
        message = (f"padded panels overlap after {layout.iterations} repulsion steps: outlines closer than "
                   f"2 x {config.padding_cm:g} cm: {shown}{more}")
        return ("overlap", "overlap", message)
    ext = side_extents(pattern, layout, outlines)
    worst = []
    for side, e in ext.items():
        for edge, by in bbox_excess(e, config.bbox).items():
            worst.append((by, side, edge, e))
    if worst:
        worst.sort(key=lambda w: (-w[0], w[1], w[2]))
        by, side, edge, e = worst[0]
        others = "".join(f"; {s} {k} by {b:.2f} cm" for b, s, k, _ in worst[1:])
        message = (f"{side} side leaves the bbox {tuple(config.bbox)} by {by:.2f} cm at {edge} "
                   f"(extent u [{e[0]:.2f}, {e[1]:.2f}], v [{e[2]:.2f}, {e[3]:.2f}]){others}")
        return ("out_of_bbox", "out_of_bbox", message)
    return ("ok", None, None)
