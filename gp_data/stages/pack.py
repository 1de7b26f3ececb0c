"""Pack a sewing pattern in the plane: one 2D rigid placement per panel.

``pack_garment(pattern, config) -> Layout``. Steps:

1. **Side.** ``spec.panel_side(name, tz)``: from the name, else from the sign of the 3D
   translation z (``skirt_panel_<k>``, hoods).
2. **Initial placement = the rigid part of the front view.** A panel-local point p is draped at
   ``X = R3·(p, 0) + T``. Front panels are seen from +z: ``(u, v) = (X_x, X_y)``; back panels are
   seen from behind (from −z): ``(u, v) = (−X_x, X_y)``, so that the back layout reads as if one
   looked at the back of the garment. With ``V = I`` (front) or ``diag(−1, 1)`` (back) the view is
   the affine map ``p -> A·p + V·T_xy``, ``A = V·R3[:2, :2]``. ``A`` is foreshortened for panels
   rotated out of the view plane (sleeves, side panels of a many-panel skirt, hoods), so it is
   replaced by the nearest rigid map ``Q = R(angle)·S`` (2D orthogonal Procrustes, closed form),
   scale 1:

   - ``mirror`` (``S = diag(−1, 1)``) iff ``det A < 0``. For a rotation matrix
     ``det R3[:2, :2] = R3[2, 2]``, the z part of the panel normal ``R3·ẑ``, so a panel is mirrored
     exactly when its local +z side faces away from the viewer: front panels with R3 = I are not
     mirrored, back panels with R3 = I are. Edge-on panels (``|det A| < 1e-9``, e.g. hoods rotated
     by ±90° about y) are not mirrored; left/right mirror-image panels then stay mirror images.
   - ``angle`` = the rotation closest to ``A·S`` (Frobenius), i.e. the in-plane angle that best
     matches the projected local x and y axes.
   - the translation puts the panel's area centroid where the view puts it:
     ``t = V·T_xy + A·c − Q·c``, so foreshortened panels start centred on their projection.

   **Orientation.** :func:`gp_data.pattern.curves.panel_outline` is counter-clockwise in panel-local
   coordinates, so its packed image is counter-clockwise when ``mirror`` is False and clockwise
   (consistently mirrored) when it is True; in both cases one sees the panel from the side that
   faces the viewer of its garment side, never inside-out relative to the 3D drape.
3. **Repulsion over the semantic tree** (:mod:`gp_data.stages.tree`, per side): the forest of panels is
   visited children before parents; at each node, first the child subtrees (siblings) are pushed
   apart, then the children are pushed away from the node's own panel, which stays fixed. A push
   moves a whole subtree (every panel below the child) by one translation, so what was resolved
   lower down stays resolved. "Overlap" means the padded panels intersect: outlines closer than
   ``2 · config.padding_cm`` (each panel padded by ``padding_cm``).

   One step visits the overlapping unit pairs in a fixed order (Gauss-Seidel: each push sees the
   previous ones). A pair is pushed apart along the direction between the centres (area-weighted
   centroids) of its panels that overlap, as in the paper. The push length is the smallest one
   that clears the pair, found by bisection with vectorised shapely ``dwithin`` (never short of
   clearing, within ``BISECT_TOL_CM``), plus ``PUSH_SLACK_CM``. The centre direction is the
   preferred one, not the only one: the centre direction turned by multiples of 45° is also tried
   and a turn by θ costs ``1 + TURN_PENALTY·(1 − cos θ)`` per cm, so long thin tiers stacked
   almost level are separated vertically instead of being slid past each other sideways.
   Siblings move half the push each; a child moves the whole push away from a fixed parent.

   A phase stops when nothing overlaps or after ``config.pack_steps`` steps;
   ``Layout.iterations`` is the total number of steps over all phases and ``Layout.overlap``
   says whether padded panels of one side still overlap at the end. The geometry is a proxy:
   the outline at ``config.curve_max_segment_cm`` simplified (Douglas-Peucker) to within
   ``PACK_SIMPLIFY_CM``; the packer keeps proxies ``2·padding + 2·PACK_SIMPLIFY_CM`` apart, so
   the real outlines are at least ``2·padding`` apart. Polygons are moved with
   translated copies of their coordinates, never rebuilt from the pattern.

   A side that then leaves ``config.bbox`` but fits in it is translated by the smallest shift
   that brings it inside (:func:`fit_shift`, with a warning): the layout is unchanged, only
   placed a few cm differently. A side too large for the bbox is left where it is (and filtered).
4. **Side offset.** The back layout is shifted in u by ``Layout.side_offset_cm`` (included in the
   back placements' ``tx``). Decision: a *fixed* offset, the same for every garment, so that a
   given back panel always lands in the same region of the plane (semantic consistency for
   learning). ``config.side_offset_cm == 0`` selects the default
   ``(bbox u_max − u_min) + 2·padding`` (310 cm with the default config): two sides that each
   fit the bbox can then never come within ``2·padding`` of each other. Only a garment whose side
   leaves the bbox can need more; the offset is then enlarged just enough (with a warning), and
   the garment is filtered as ``out_of_bbox`` anyway. ``config.bbox`` is per side: the filter
   checks each side after removing its offset.

Everything is deterministic (no randomness; shapely/GEOS predicates are exact and ordered).
"""
from __future__ import annotations

import math

import numpy as np
import shapely

from gp_data.config import DEFAULT, BuildConfig
from gp_data.pattern import curves, spec
from gp_data.records import Layout, Pattern, Placement
from gp_data.stages import tree

PACK_SIMPLIFY_CM = 0.1
"""Douglas-Peucker tolerance of the packing proxy polygons (cm)."""
BISECT_TOL_CM = 0.05
"""Bisection stops when the clearing push is known to this precision (cm); it never under-pushes."""
PUSH_SLACK_CM = 0.25
"""Extra push beyond the clearing distance: stops chains of siblings from trading tiny overlaps."""
FIT_MARGIN_CM = 0.01
"""A side shifted into the bbox ends this far inside its edge (when there is room)."""
EDGE_ON_DET = 1e-9
"""|det A| below this: the panel is seen edge-on and the mirror flag is taken as False."""

N_DIRECTIONS = 8
"""Candidate push directions: the centre direction rotated by multiples of 360°/N_DIRECTIONS."""
TURN_PENALTY = 3.0
"""A push turned by θ from the centre direction costs (1 + TURN_PENALTY·(1 − cos θ)) per cm."""


_TURN = np.arange(N_DIRECTIONS) * (2.0 * math.pi / N_DIRECTIONS)
_COS, _SIN = np.cos(_TURN), np.sin(_TURN)
_WEIGHTS = 1.0 + TURN_PENALTY * (1.0 - _COS)


def _candidates(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) unit directions, the centre direction first, and their (K,) cost weights."""
    c, s = _COS, _SIN
    dirs = np.stack([c * direction[0] - s * direction[1], s * direction[0] + c * direction[1]], axis=1)
    return dirs, _WEIGHTS.copy()


# ----------------------------------------------------------------------------- initial placement
def side_flip_matrix(side: str) -> np.ndarray:
    """(2, 2): the 2D view of a side. Front: identity; back: seen from behind, u = −x."""
    return np.eye(2) if side == "front" else np.diag([-1.0, 1.0])


def rigid_fit(a: np.ndarray) -> tuple[float, bool]:
    """Nearest rigid map ``R(angle)·S`` to a 2x2 linear map ``a`` (closed-form Procrustes).

    Returns
    -------
    angle : float, radians
    mirror : bool, ``S = diag(−1, 1)`` (chosen iff ``det a < −EDGE_ON_DET``)
    """
    a = np.asarray(a, dtype=np.float64)
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    mirror = bool(det < -EDGE_ON_DET)
    if mirror:  # fit a rotation to a·S = [[-a00, a01], [-a10, a11]]
        angle = math.atan2(-a[1, 0] - a[0, 1], a[1, 1] - a[0, 0])
    else:
        angle = math.atan2(a[1, 0] - a[0, 1], a[0, 0] + a[1, 1])
    return angle + 0.0, mirror  # + 0.0 turns atan2's -0.0 into 0.0


def rigid_matrix(angle: float, mirror: bool) -> np.ndarray:
    """(2, 2) ``R(angle)·S``: the linear part of a :class:`Placement`."""
    c, s = math.cos(angle), math.sin(angle)
    q = np.array([[c, -s], [s, c]])
    return q * np.array([-1.0, 1.0]) if mirror else q


def polygon_centroid(points: np.ndarray) -> np.ndarray:
    """Area centroid (2,) of a closed polygon (m, 2) (shoelace; orientation-independent)."""
    x, y = points[:, 0], points[:, 1]
    xn, yn = np.concatenate((x[1:], x[:1])), np.concatenate((y[1:], y[:1]))  # np.roll(., -1), cheaper
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return points.mean(axis=0)
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def view_placement(panel, side: str, center_local: np.ndarray) -> tuple[float, bool, np.ndarray]:
    """The rigid initial placement of a panel in its side's view (see the module docstring).

    Parameters
    ----------
    panel : Panel
    side : "front" | "back"
    center_local : (2,) cm, the panel's area centroid in panel-local coordinates

    Returns
    -------
    angle : radians, mirror : bool, t : (2,) cm, such that (u, v) = R(angle)·S·p + t.
    """
    v = side_flip_matrix(side)
    a = v @ panel.rotation_matrix[:2, :2]
    angle, mirror = rigid_fit(a)
    q = rigid_matrix(angle, mirror)
    c = np.asarray(center_local, dtype=np.float64)
    t = v @ panel.translation[:2] + a @ c - q @ c
    return angle, mirror, t


# ----------------------------------------------------------------------------- repulsion
class _Packer:
    """Translations of the packing proxies of one garment; polygons moved by translating their coordinates."""

    def __init__(self, proxies, clearance: float, max_steps: int):
        self.shapely = shapely
        self.base = proxies  # (n,) Polygon at the initial placement
        self.n = len(proxies)
        self.clearance = float(clearance)
        self.max_steps = int(max_steps)
        self.counts = shapely.get_num_coordinates(proxies)
        self.coords = shapely.get_coordinates(proxies)  # (sum counts, 2), closing points included
        self.start = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        self.area = shapely.area(proxies)
        self.centroid0 = shapely.get_coordinates(shapely.centroid(proxies))
        self.offset = np.zeros((self.n, 2))
        self.steps = 0
        # proxies at the offsets they were last built for (NaN: never): a panel is rebuilt only
        # after it moved (building a geometry costs more than the GEOS predicates on it)
        self._at = np.full((self.n, 2), np.nan)
        self._geom = self.base.copy()

    # -- geometry at the current offsets
    def moved(self, idx: np.ndarray, off: np.ndarray):
        """Proxies ``idx`` (k,) translated by ``off`` (k, 2) cm: new polygons with the base
        coordinates plus the offsets (the arithmetic of ``shapely.transform``, without its
        per-call checks)."""
        xy = self.coords[self.coord_index(idx)] + np.repeat(off, self.counts[idx], axis=0)
        return self.shapely.set_coordinates(self.base[idx], xy)

    def geoms(self, idx: np.ndarray):
        """Proxies ``idx`` (k,) at their current offsets (built again only for panels that moved)."""
        stale = (self._at[idx] != self.offset[idx]).any(axis=1)
        if stale.any():
            todo = np.unique(idx[stale])
            self._geom[todo] = self.moved(todo, self.offset[todo])
            self._at[todo] = self.offset[todo]
        return self._geom[idx]

    def coord_index(self, members: np.ndarray) -> np.ndarray:
        """Rows of ``self.coords`` holding the coordinates of panels ``members``, in order."""
        cnt = self.counts[members]
        first = np.repeat(self.start[members] - (np.cumsum(cnt) - cnt), cnt)
        return first + np.arange(cnt.sum())

    def centre(self, members: np.ndarray) -> np.ndarray:
        w = self.area[members]
        return ((self.centroid0[members] + self.offset[members]) * w[:, None]).sum(0) / w.sum()

    def violations(self, members: np.ndarray, unit_of: np.ndarray) -> np.ndarray:
        """(k, 2) panel pairs (i < j) of different units whose proxies are closer than the clearance."""
        if len(members) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        g = self.geoms(members)
        tree = self.shapely.STRtree(g)
        a, b = tree.query(g, predicate="dwithin", distance=self.clearance)
        keep = a < b
        pa, pb = members[a[keep]], members[b[keep]]
        keep = unit_of[pa] != unit_of[pb]
        pairs = np.stack([pa[keep], pb[keep]], axis=1)
        key = np.unique(np.minimum(pairs[:, 0], pairs[:, 1]) * self.n + np.maximum(pairs[:, 0], pairs[:, 1]))
        return np.stack([key // self.n, key % self.n], axis=1)  # sorted as (lo, hi) rows

    def separation(self, ua: np.ndarray, ub: np.ndarray, dirs: np.ndarray, weights: np.ndarray):
        """Cheapest push of unit ``ub`` away from unit ``ua`` over candidate directions.

        For each unit direction ``dirs[k]`` (K, 2) the smallest push t_k >= 0 (found by bisection to
        BISECT_TOL_CM, never less) that leaves no proxy of ``ub`` within the clearance of one of
        ``ua``; the direction minimising ``weights[k] * t_k`` wins. All directions are bisected
        together, one vectorised ``dwithin`` per bisection step; a direction whose lower bound
        already costs more than another's feasible push is dropped.

        Returns
        -------
        (direction (2,), t) ; t == 0.0 when the units are already clear.
        """
        c, n_dirs = self.clearance, len(dirs)
        (amax, wamin, wamax), (bmin, wbmin, wbmax) = self.extents(ua, dirs, np.maximum), self.extents(ub, dirs, np.minimum)
        # panel pairs that can meet while ub slides along dirs[k]: their perpendicular bands overlap
        band = (wamin[:, None, :] - c <= wbmax[None, :, :]) & (wbmin[None, :, :] <= wamax[:, None, :] + c)
        ia, ib, kk = np.nonzero(band)
        if len(ia) == 0:
            return dirs[0], 0.0
        # distances now, per panel pair: clear already? Else, as an outline distance changes by at
        # most |t| when one outline moves by t, no push shorter than c - min distance can clear.
        key = ia * len(ub) + ib  # non-decreasing (np.nonzero's order): its distinct values are sorted
        ukey = key[np.concatenate([[True], key[1:] != key[:-1]])]
        d0 = self.shapely.distance(self.geoms(ua[ukey // len(ub)]), self.geoms(ub[ukey % len(ub)]))
        if (d0 > c).all():
            return dirs[0], 0.0
        lo0 = max(c - float(d0.min()) - 1e-9, 0.0)
        # past t_hi every such pair is separated along its direction by more than the clearance
        t_hi = np.zeros(n_dirs)
        np.maximum.at(t_hi, kk, amax[ia, kk] - bmin[ib, kk])
        t_hi = np.maximum(t_hi + c + 1e-6, lo0 + BISECT_TOL_CM)
        ga, pb = self.geoms(ua[ia]), ub[ib]
        xy_b = self.coords[self.coord_index(pb)]  # each pair's moving proxy, at offset 0
        pair_row = np.repeat(np.arange(len(pb)), self.counts[pb])
        off0, dk = self.offset[pb], dirs[kk]

        def blocked(t_k: np.ndarray) -> np.ndarray:
            """(K,) bool: some pair of direction k still within the clearance after pushing by t_k[k]."""
            gb = self.shapely.set_coordinates(self.base[pb], xy_b + (off0 + dk * t_k[kk, None])[pair_row])
            hit = self.shapely.dwithin(ga, gb, c)
            return np.bincount(kk, weights=hit, minlength=n_dirs) > 0

        return _bisect(dirs, weights, lo0, t_hi, blocked)

    def extents(self, unit: np.ndarray, dirs: np.ndarray, along):
        """Per panel of ``unit`` and direction (|unit|, K): ``along`` (np.maximum / np.minimum) of
        the projections on ``dirs`` (K, 2), and the min and max of the projections on their normals."""
        xy = self.coords[self.coord_index(unit)] + np.repeat(self.offset[unit], self.counts[unit], axis=0)
        cuts = np.concatenate([[0], np.cumsum(self.counts[unit])[:-1]])
        w = xy @ np.stack([-dirs[:, 1], dirs[:, 0]], axis=1).T
        return along.reduceat(xy @ dirs.T, cuts), np.minimum.reduceat(w, cuts), np.maximum.reduceat(w, cuts)

    def resolve(self, units: list[np.ndarray], fixed: int | None) -> bool:
        """Push ``units`` (each an array of panel indices, moved as one) apart; unit ``fixed``
        (or none) never moves. Returns True when no two units overlap any more."""
        members = np.concatenate(units)
        unit_of = np.full(self.n, -1, dtype=np.int64)
        for k, u in enumerate(units):
            unit_of[u] = k
        for step in range(self.max_steps + 1):
            pairs = self.violations(members, unit_of)
            if len(pairs) == 0:
                return True
            if step == self.max_steps:
                return False
            self.steps += 1
            pu = unit_of[pairs]
            swap = pu[:, 0] > pu[:, 1]  # orient every panel pair as (lower unit, higher unit)
            pairs = np.where(swap[:, None], pairs[:, ::-1], pairs)
            pu = np.sort(pu, axis=1)
            ukey = np.unique(pu[:, 0] * len(units) + pu[:, 1])
            for ka, kb in zip((ukey // len(units)).tolist(), (ukey % len(units)).tolist()):  # Gauss-Seidel: each push sees the previous ones
                ua, ub = units[ka], units[kb]
                # the direction between the centres of the panels that overlap (not of the whole units)
                sel = (pu[:, 0] == ka) & (pu[:, 1] == kb)
                d = self.centre(np.unique(pairs[sel, 1])) - self.centre(np.unique(pairs[sel, 0]))
                norm = math.hypot(d[0], d[1])
                if norm > 1e-9:
                    dirs, weights = _candidates(d / norm)
                else:  # coincident centres: no preferred direction
                    dirs, weights = _candidates(np.array([1.0, 0.0]))
                    weights = np.ones_like(weights)
                direction, t = self.separation(ua, ub, dirs, weights)
                if t == 0.0:
                    continue
                t += PUSH_SLACK_CM
                if fixed == ka:
                    self.offset[ub] += t * direction
                elif fixed == kb:
                    self.offset[ua] -= t * direction
                else:
                    self.offset[ua] -= 0.5 * t * direction
                    self.offset[ub] += 0.5 * t * direction
        return False


def _bisect(dirs: np.ndarray, weights: np.ndarray, lo0: float, t_hi: np.ndarray, blocked):
    """The cheapest clearing push over directions ``dirs`` (K, 2), bisected together.

    ``blocked(t)`` (K,) -> (K,) bool says which directions are still blocked at pushes ``t``;
    every direction starts in [lo0, t_hi[k]] (t_hi clears). A direction whose lower bound already
    costs more (``weights`` (K,)) than another's feasible push is dropped. Returns
    (direction (2,), push cm), the push never short of clearing, within BISECT_TOL_CM.
    """
    lo, hi = np.full(len(dirs), lo0), t_hi
    alive = np.ones(len(dirs), dtype=bool)
    # first probe just past the lower bound: a push along the contact normal clears there
    probe = np.minimum(lo0 + 0.5 * BISECT_TOL_CM, hi)
    while True:
        best = np.min(np.where(alive, hi * weights, np.inf))
        alive &= lo * weights <= best  # cannot beat the best feasible push any more
        open_ = alive & (hi - lo > BISECT_TOL_CM)
        if not open_.any():
            break
        mid = 0.5 * (lo + hi) if probe is None else probe
        probe = None
        b = blocked(mid)
        lo = np.where(open_ & b, mid, lo)
        hi = np.where(open_ & ~b, mid, hi)
    k = int(np.argmin(np.where(alive, hi * weights, np.inf)))
    return dirs[k], float(hi[k])


# ----------------------------------------------------------------------------- entry point
def fit_shift(extent, bbox) -> tuple[float, float]:
    """Smallest translation (du, dv) that brings a side's extent inside the bbox, per axis.

    extent, bbox : (u_min, u_max, v_min, v_max) cm. An axis already inside, or too long to fit,
    is left alone (0.0), so a garment keeps its projected position unless a shift rescues it.
    """
    out = []
    for lo, hi, b_lo, b_hi in ((extent[0], extent[1], bbox[0], bbox[1]), (extent[2], extent[3], bbox[2], bbox[3])):
        slack = (b_hi - b_lo) - (hi - lo)
        if (lo >= b_lo and hi <= b_hi) or slack < 0:
            out.append(0.0)
        elif lo < b_lo:
            out.append(float(b_lo - lo + min(FIT_MARGIN_CM, slack / 2)))
        else:
            out.append(float(b_hi - hi - min(FIT_MARGIN_CM, slack / 2)))
    return out[0], out[1]


def _overflow(extent, bbox) -> float:
    """How far (cm) an extent (u_min, u_max, v_min, v_max) leaves the bbox; <= 0 when inside."""
    return float(max(bbox[0] - extent[0], extent[1] - bbox[1], bbox[2] - extent[2], extent[3] - bbox[3]))


def _repel_side(packer: _Packer, forest, root: int) -> None:
    """Repulsion over one side's forest: children before parents; siblings, then against the parent."""
    for node in forest.postorder(root):
        kids = forest.children(node)
        if not kids:
            continue
        units = [forest.subtree_panels(k) for k in kids]
        if len(units) >= 2:
            packer.resolve(units, fixed=None)  # siblings first
        own = int(forest.panel[node])
        if own >= 0:
            packer.resolve([np.array([own])] + units, fixed=0)  # then children against the parent


def default_side_offset(config: BuildConfig) -> float:
    """The fixed back-layout shift in u used when ``config.side_offset_cm == 0`` (cm)."""
    return (config.bbox[1] - config.bbox[0]) + 2.0 * config.padding_cm


def pack_garment(pattern: Pattern, config: BuildConfig = DEFAULT) -> Layout:
    """Pack the panels of ``pattern`` in the plane (see the module docstring).

    Parameters
    ----------
    pattern : Pattern
    config : BuildConfig (``padding_cm``, ``pack_steps``, ``side_offset_cm``, ``bbox``,
        ``curve_max_segment_cm``)

    Returns
    -------
    Layout, one :class:`Placement` per panel of ``pattern.panels`` (same order), the back
    offset included in the back placements' ``tx``.
    """
    panels = pattern.panels
    sides, nodes, paths, fallback, warnings = _tree_places(pattern)
    outlines = [curves.panel_outline(p, config.curve_max_segment_cm)[0] for p in panels]
    init = [view_placement(p, s, polygon_centroid(o)) for p, s, o in zip(panels, sides, outlines)]
    placed = [o @ rigid_matrix(a, m).T + t for o, (a, m, t) in zip(outlines, init)]  # (m_i, 2) each
    packer = _Packer(_proxies(placed), 2.0 * config.padding_cm + 2.0 * PACK_SIMPLIFY_CM, config.pack_steps)
    forest = tree.panel_forest(pattern, sides, nodes, packer.centroid0)
    overlap, ext = False, {}
    for s in tree.SIDES:
        idx = np.array([i for i in range(len(panels)) if sides[i] == s], dtype=np.int64)
        if len(idx) == 0:
            continue
        _repel_side(packer, forest, forest.roots[s])
        pts = np.concatenate([placed[i] + packer.offset[i] for i in idx])
        e = (pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max())
        du, dv = fit_shift(e, config.bbox)
        if du or dv:
            packer.offset[idx] += (du, dv)
            e = (e[0] + du, e[1] + du, e[2] + dv, e[3] + dv)
            warnings.append(f"{s} layout shifted by ({du:.3f}, {dv:.3f}) cm to fit the bbox")
        ext[s] = e
        if len(packer.violations(idx, np.arange(len(panels)))):
            overlap = True
    offset = _side_offset(ext, config, warnings)
    overflow = max([_overflow(e, config.bbox) for e in ext.values()] + [0.0])
    placements = []
    for i, (angle, mirror, t) in enumerate(init):
        tx, ty = t + packer.offset[i]
        if sides[i] == "back":
            tx = tx + offset
        placements.append(Placement(sides[i], float(angle), float(tx), float(ty), bool(mirror), paths[i], fallback[i]))
    return Layout(tuple(placements), bool(overlap), int(packer.steps), float(offset), float(max(overflow, 0.0)),
                  tuple(warnings))


def _tree_places(pattern: Pattern):
    """Side, panel-tree node, tree path and fallback flag of every panel, plus the warnings
    for panels no rule of the panel tree matches."""
    ptree = tree.load_tree()
    sides, nodes, paths, fallback, warnings = [], [], [], [], []
    for p in pattern.panels:
        side = spec.panel_side(p.name, float(p.translation[2]))
        path, fb = ptree.tree_path(p.name, side)
        if fb:
            warnings.append(f"panel {p.name!r} matches no rule of the panel tree; attached to {path}")
        sides.append(side)
        nodes.append(ptree.node_of(p.name))
        paths.append(path)
        fallback.append(fb)
    return sides, nodes, paths, fallback, warnings


def _proxies(placed: list[np.ndarray]):
    """The packing proxies of the placed outlines: polygons simplified by PACK_SIMPLIFY_CM
    (topology-preserving where the fast simplification breaks a ring, exact where both do)."""
    exact = shapely.polygons([shapely.linearrings(q) for q in placed])
    proxies = shapely.simplify(exact, PACK_SIMPLIFY_CM, preserve_topology=False)
    bad = ~shapely.is_valid(proxies) | (shapely.area(proxies) <= 0)  # rare: DP crossed or collapsed a ring
    if bad.any():
        proxies[bad] = shapely.simplify(exact[bad], PACK_SIMPLIFY_CM, preserve_topology=True)
        bad = ~shapely.is_valid(proxies) | (shapely.area(proxies) <= 0)
        proxies[bad] = exact[bad]
    return proxies


def _side_offset(ext: dict, config: BuildConfig, warnings: list) -> float:
    """The u offset (cm) of the back layout: the configured (or default) one, enlarged so the
    back layout clears the front one (``ext``: side -> (u0, u1, v0, v1) extent)."""
    offset = config.side_offset_cm if config.side_offset_cm != 0 else default_side_offset(config)
    if "front" in ext and "back" in ext:
        gap = 2.0 * config.padding_cm + FIT_MARGIN_CM
        if offset > 0:
            need = ext["front"][1] - ext["back"][0] + gap
            enlarge = need > offset
        else:
            need = ext["front"][0] - ext["back"][1] - gap
            enlarge = need < offset
        if enlarge:
            warnings.append(f"side offset enlarged from {offset:.3f} to {need:.3f} cm to keep the back layout "
                            "clear of the front")
            offset = need
    return offset
