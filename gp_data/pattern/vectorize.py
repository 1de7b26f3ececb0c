"""Training-free recovery of a full sewing pattern (edges, curves, stitches, placement) from particles.

Beyond the paper's Delaunay baseline (:mod:`gp_data.pattern.recover`, panel regions only), in steps
(docs/patterns.md gives the rules and their figures):

1. panels: the baseline's clusters and regions (boundary rule "material"); each panel's outline loop
   is the region's exterior ring completed with the boundary particles it missed
   (:mod:`gp_data.pattern.loops`);
2. edges: loops split at corners, at spacing steps (gp_data samples each edge evenly) and where
   the seam partner changes; each piece fitted as a line, quadratic, circle arc or cubic
   (:mod:`gp_data.pattern.fitting`);
3. stitches: by 3D coincidence, or for a rigid placement by segment counts and the distance of the
   edges' placed samples with z scaled down, in a global assignment that passes over stitches GarmentCode's
   mesher would refuse (:mod:`gp_data.pattern.seams`);
4. placement: a rigid fit (Kabsch) of each panel's local 2D particles, (x, y, 0), to their 3D positions.

The panel-local frame is the packed (u, v) frame shifted to the loop start, so recovered outlines
can be compared with the packed truth directly (``offsets``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from gp_data.dataset.reader import is_dataset, read_table, select_garment
from gp_data.errors import GarmentError, GPDataError
from gp_data.pattern import loops as L
from gp_data.pattern.fitting import euler_xyz, fit_edge, kabsch
from gp_data.pattern.recover import (
    DEFAULT_RECOVER,
    nearest_distances,
    recover_panels,
    recover_triangles,
)
from gp_data.pattern.seams import (
    chain_splits,
    coincidence_pairs,
    endpoint_pairs,
    loop_adjacency,
    right_wrong,
    rigid_pairs,
    same_direction,
)
from gp_data.pattern.tensor import faces_outward, write_specification
from gp_data.records import Edge, Panel, Pattern, Stitch, freeze

__all__ = [
    "DEFAULT_VECTORIZE",
    "RecoveredPattern",
    "VectorizeConfig",
    "denoise_uv",
    "fit_edge",
    "read_source",
    "recover_pattern",
    "recover_spec",
]


@dataclass(frozen=True)
class VectorizeConfig:
    """Parameters of :func:`recover_pattern` (lengths x the particle spacing s).

    corner_deg : a loop particle whose turning angle exceeds this is a corner (local maxima only)
    spike_deg : ... or whose turning angle exceeds its neighbours' mean by this
    step_tol, step_ratio, step_sure : spacing steps (clean particles, see
        :func:`gp_data.pattern.loops.geometric_vertices`): a relative chord change above ``step_sure``,
        or above ``step_tol`` and ``step_ratio`` x its neighbours' changes, is a vertex
    step_steady, step_curve : ... the latter only where the neighbours' changes are under ``step_steady`` or
        the arc lengths change by more than ``step_curve`` (Bezier curves change their chords with the curvature)
    curve_deg : on a tight curve (both neighbours turn by more than this, degrees) a turning corner under
        twice its neighbours' mean needs a spacing step too
    straight_deg : ... and on a straight run (turning under this, degrees) a corner neighbour's change is not
        compared with
    straight_corner_deg : a turning above this (degrees) between two straight runs is a corner (clean particles)
    beside_deg : a turning corner under this (degrees) beside a spacing step, itself without one, is no vertex
    coincide : boundary particles closer than this x s in 3D are on the same seam point
    seam_coincide : an edge's interior particle closer than this x s in 3D to another panel's votes for a stitch
        with that panel's edge (looser than ``coincide``: on GarmentCode's box meshes both sides of a curved
        seam are sampled evenly in (u, v) but meet the welded seam up to 0.2 s apart)
    rigid_share, flat_tol : the 3D side is taken as a rigid placement, and the edges nothing coincides with
        are paired by segment counts and placed samples (:func:`gp_data.pattern.seams.rigid_pairs`), when every
        panel's particles lie in a plane (smallest over largest singular value of its centred 3D points under
        ``flat_tol``; measured: gcd-specs <= 2e-7, drape panels >= 0.05) or below ``rigid_share`` of the loop
        particles lie on seams (gcd-specs mostly <= 0.18, but up to 0.245 where halves are placed side by
        side; drapes >= 0.25)
    fit_tol : a curve model is accepted when its worst deviation is under this x s
    denoise : "auto" (denoise (u, v) when it is noisy, see :func:`denoise_uv`), "on" or "off"
    denoise_k : 3D neighbours of the local affine fits
    min_panel_points : after denoising, clusters of fewer particles are dropped as noise
    """

    corner_deg: float = 35.0
    spike_deg: float = 8.0
    step_tol: float = 1e-4
    step_ratio: float = 3.0
    step_sure: float = 2e-2
    step_steady: float = 1e-3
    step_curve: float = 1e-2
    curve_deg: float = 12.0
    beside_deg: float = 45.0
    straight_deg: float = 1.0
    straight_corner_deg: float = 3.0
    coincide: float = 0.05
    seam_coincide: float = 0.15
    rigid_share: float = 0.22
    flat_tol: float = 1e-4
    fit_tol: float = 0.03
    denoise: str = "auto"
    denoise_k: int = 48
    min_panel_points: int = 12


DEFAULT_VECTORIZE = VectorizeConfig()


@dataclass(frozen=True)
class RecoveredPattern:
    """The result of :func:`recover_pattern`.

    pattern : records.Pattern (panels ``panel_<k>_<side>``; loops counter-clockwise)
    offsets : (k, 2) float64, cm: packed (u, v) = panel-local + offsets[k]
    regions : list of shapely geometries, the baseline's panel regions (packed frame)
    spacing : float, cm
    """

    pattern: Pattern
    offsets: np.ndarray
    regions: list
    spacing: float


# ----------------------------------------------------------------------------- denoising
def denoise_uv(uv: np.ndarray, xyz: np.ndarray, k: int = 48, rounds: int = 2):
    """Estimate clean (u, v) from noisy (u, v) and clean 3D positions.

    The pattern map is locally affine (exactly so for a rigid placement, nearly so for a drape): each
    particle's (u, v) is replaced by an affine function of xyz fitted to its ``k`` nearest 3D neighbours
    that belong to the same panel. Neighbours across a seam (adjacent in 3D, far apart in the pattern)
    are excluded: a neighbour counts when its pattern distance exceeds its 3D distance by less than
    3 robust standard deviations (+ 1 cm) of that excess. Two rounds (the second on the first's output).

    Returns
    -------
    uv_hat : (n, 2) float64 cm
    residual : float, median |uv - uv_hat| of the input (cm; ~0 for clean particles)
    """
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    k = int(min(k, len(uv) - 1))
    d3, nb = cKDTree(xyz).query(xyz, k=k + 1)
    x = xyz[nb] - xyz[:, None]  # (n, k+1, 3), centred on the particle
    design = np.concatenate([x, np.ones(x.shape[:2] + (1,))], axis=2)  # (n, k+1, 4)
    cur = uv
    residual = 0.0
    for r in range(rounds):
        excess = np.linalg.norm(cur[nb] - cur[:, None], axis=2) - d3
        e = excess[:, 1:]
        med = np.median(e)
        mad = 1.4826 * np.median(np.abs(e - med))
        w = (excess <= med + 3 * mad + 1.0).astype(np.float64)
        w[:, 0] = 1.0
        a = np.einsum("nki,nk,nkj->nij", design, w, design) + 1e-6 * np.eye(4)
        rhs = np.einsum("nki,nk,nkj->nij", design, w, uv[nb])
        coef = np.linalg.solve(a, rhs)  # (n, 4, 2)
        new = coef[:, 3]  # the fit at the particle itself (x = 0)
        few = w.sum(axis=1) < 8  # too few same-panel neighbours for a stable fit: keep the input
        new[few] = cur[few]
        if r == 0:
            residual = float(np.median(np.linalg.norm(uv - new, axis=1)))
        cur = new
    return cur, residual


# ----------------------------------------------------------------------------- main
def _check(uv, xyz, boundary):
    """The particles as float64 arrays and a bool boundary mask, or a categorised error (bad shapes,
    NaN/inf, fewer than 10 particles, no boundary flags)."""
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    b = np.asarray(boundary)
    if uv.ndim != 2 or uv.shape[1] != 2 or xyz.shape != (len(uv), 3) or b.shape != (len(uv),):
        raise GarmentError("bad_particles", f"expected uv (n, 2), xyz (n, 3), boundary (n,); got {uv.shape}, "
                           f"{xyz.shape}, {b.shape}")
    if not (np.isfinite(uv).all() and np.isfinite(xyz).all()):
        raise GarmentError("non_finite", "particles hold NaN or inf", field="u, v, x, y, z")
    b = b.astype(bool)
    if len(uv) < 10:
        raise GarmentError("bad_particles", f"{len(uv)} particles: too few to recover a pattern")
    if not b.any() or b.all():
        raise GarmentError("bad_particles", "no boundary flags (every particle has the same boundary value): the "
                           "outline cannot be recovered", field="boundary")
    return uv, xyz, b


def _flat_panels(xyz: np.ndarray, labels: np.ndarray, tol: float) -> bool:
    """Whether every panel (particles of one label, labels (n,) with -1 for none) lies in a plane in 3D:
    a rigid placement's panels do exactly (to float32 rounding), a drape's never. Python over panels."""
    for k in np.unique(labels[labels >= 0]):
        x = xyz[labels == k]
        if len(x) < 3:
            continue
        sv = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
        if sv[2] > tol * sv[0]:
            return False
    return True


def _is_noisy(uv, xyz) -> bool:
    """Whether (u, v) is noisy: it fails to fit small local affine maps of xyz (12 neighbours; clean particles
    do to a small fraction of the spacing) and its nearest-neighbour distances are irregular.

    The second test keeps GarmentCode's box meshes clean: their boundary particles sit on the welded seams,
    halfway to the next panel, so a narrow panel's particles fit no affine map of xyz (rand_LFTCUPK1PE's
    residual is 0.54 s). gp_data samples (u, v) evenly: the median absolute deviation of the nearest-neighbour
    distance over their median is 0.04-0.09 on clean particles (drapes, box meshes, rigid placements) and
    >= 0.24 with Gaussian noise of 0.2% of the pattern extent (measured in docs/patterns.md)."""
    d = nearest_distances(uv)
    m = float(np.median(d)) if len(d) else 0.0  # the spacing, as recover.estimate_spacing
    if denoise_uv(uv, xyz, 12, rounds=1)[1] <= 0.2 * m:
        return False
    return bool(np.median(np.abs(d - m)) > 0.15 * m)


def _panels(uv, xyz, b, config: VectorizeConfig):
    """Denoise (u, v) when noisy, then the baseline's clusters and regions.

    Returns (uv used, labels (n,), regions, spacing cm, noisy)."""
    noisy = False
    if config.denoise != "off":
        noisy = config.denoise == "on" or _is_noisy(uv, xyz)
        if noisy:
            uv = denoise_uv(uv, xyz, config.denoise_k)[0]
    rc = dataclasses.replace(DEFAULT_RECOVER, boundary_rule="material")
    if noisy:  # what noise leaves after denoising: stray particles forming tiny clusters; drop them
        rc = dataclasses.replace(rc, min_points=max(rc.min_points, config.min_panel_points))
    _, _, labels, s = recover_triangles(uv, b, config=rc)
    regions = recover_panels(uv, b, spacing=s, config=rc)
    if len(regions) < 2:
        raise GarmentError("bad_particles", f"{len(regions)} panel found: a garment needs at least two panels")
    return uv, labels, regions, s, noisy


@dataclass(frozen=True)
class _Edges:
    """Recovered edges of all loops (e edges), in loop order.

    first, last : (e,) int64 loop positions of each edge's start and end vertex
    loop : (e,) int64; segments : (e,) int64 particle segments; edge_of : (L,) int64 (loops.edge_ids)
    """

    first: np.ndarray
    last: np.ndarray
    loop: np.ndarray
    segments: np.ndarray
    edge_of: np.ndarray


def _edges(lp: L.Loops, v: np.ndarray) -> _Edges:
    edge_of, first = L.edge_ids(lp, v)
    loop = lp.loop[first]
    nxt = np.r_[first[1:], 0]
    wrap = np.r_[loop[1:] != loop[:-1], True]  # a loop's last edge ends at its first vertex
    head = np.r_[True, loop[1:] != loop[:-1]]
    first_of_loop = first[head][np.cumsum(head) - 1]
    last = np.where(wrap, first_of_loop, nxt)
    m = np.diff(lp.start)[loop]
    segments = (last - first) % np.maximum(m, 1)
    segments = np.where(segments == 0, m, segments)
    return _Edges(first, last, loop, segments, edge_of)


def _positions(lp: L.Loops, a: int, seg: int) -> np.ndarray:
    """Loop positions from a (inclusive) over seg segments, wrapping inside a's loop."""
    k = lp.loop[a]
    s0, m = lp.start[k], lp.start[k + 1] - lp.start[k]
    return s0 + (a - s0 + np.arange(seg + 1)) % m


def _build_panels(lp, ed: _Edges, uv, xyz, labels, s, config: VectorizeConfig):
    """Panels (fitted edges, rigid placement, side), their frame offsets and each loop's panel index."""
    n_loops = len(lp.start) - 1
    cen = np.array([uv[lp.idx[lp.start[k]:lp.start[k + 1]]].mean(axis=0) if lp.start[k + 1] > lp.start[k]
                    else [np.nan, np.nan] for k in range(n_loops)])
    order_u = np.sort(cen[:, 0][np.isfinite(cen[:, 0])])
    cut = None
    if len(order_u) > 1:  # the packer lays the back panels out shifted in u: the widest gap splits the sides
        g = int(np.argmax(np.diff(order_u)))
        cut = 0.5 * (order_u[g] + order_u[g + 1])
    panels, offsets, panel_of = [], [], np.full(n_loops, -1, dtype=np.int64)
    for k in range(n_loops):
        mine = np.flatnonzero(ed.loop == k)
        if len(mine) < 2:
            continue
        origin = uv[lp.idx[ed.first[mine[0]]]]
        verts, edges = [], []
        for q, e in enumerate(mine):
            pts = uv[lp.idx[_positions(lp, ed.first[e], ed.segments[e])]] - origin
            kind, ctrl, circ, _ = fit_edge(pts, config.fit_tol * s)
            verts.append(pts[0])
            edges.append(Edge(q, (q + 1) % len(mine), kind, ctrl, circ, None))
        ids = np.flatnonzero(labels == k)
        r, t = kabsch(uv[ids] - origin, xyz[ids])
        side = "f" if cut is None or cen[k, 0] < cut else "b"
        vv, rot = np.asarray(verts), euler_xyz(r)
        freeze(vv, rot, t, *(e.controls for e in edges))
        panel_of[k] = len(panels)
        panels.append(Panel(f"panel_{len(panels)}_{side}", vv, tuple(edges), rot, t, None))
        offsets.append(origin)
    return panels, offsets, panel_of


def _lengths(lp: L.Loops, ed: _Edges, uv: np.ndarray, edges: np.ndarray):
    """(lengths (m,) cm as chord sums, loop positions of each edge) of the given edges."""
    spans = [_positions(lp, a, sg) for a, sg in zip(ed.first[edges].tolist(), ed.segments[edges].tolist())]
    p = uv[lp.idx]
    ch = np.linalg.norm(p[lp.nxt] - p, axis=1)
    return np.array([ch[x[:-1]].sum() for x in spans]).reshape(-1), spans


def _rigid_inputs(lp: L.Loops, ed: _Edges, uv, xyz, edges: np.ndarray, k: int = 9):
    """What :func:`gp_data.pattern.seams.rigid_pairs` needs of the given edges.

    Returns lengths (m,) cm (chord sums), samples (m, k, 3) cm (placed points at k equal arc-length fractions:
    gp_data samples each edge evenly, so a position's index along the edge is its arc-length fraction) and
    outward (m, 3) (the outward in-plane normal at the edge's middle, loops being counter-clockwise in (u, v),
    mapped to 3D by the loop's least-squares linear map (u, v) -> xyz: exact for a rigid placement).
    """
    length, spans = _lengths(lp, ed, uv, edges)
    n_loops = len(lp.start) - 1
    maps = np.zeros((n_loops, 2, 3))
    for q in np.unique(ed.loop[edges]).tolist():  # one small least-squares fit per loop
        ids = lp.idx[lp.start[q]:lp.start[q + 1]]
        a, c = uv[ids] - uv[ids].mean(axis=0), xyz[ids] - xyz[ids].mean(axis=0)
        maps[q] = np.linalg.lstsq(a, c, rcond=None)[0]
    samples, outward = np.zeros((len(edges), k, 3)), np.zeros((len(edges), 3))
    t = np.linspace(0.0, 1.0, k)
    for j, (e, x) in enumerate(zip(edges.tolist(), spans)):
        p3 = xyz[lp.idx[x]]
        f = t * (len(x) - 1)
        samples[j] = np.stack([np.interp(f, np.arange(len(x)), p3[:, c]) for c in range(3)], axis=1)
        m = (len(x) - 1) / 2
        tan = uv[lp.idx[x[int(np.ceil(m + 0.5))]]] - uv[lp.idx[x[int(np.floor(m - 0.5))]]]
        o = np.array([tan[1], -tan[0]]) @ maps[ed.loop[e]]
        outward[j] = o / max(np.linalg.norm(o), 1e-12)
    return length, samples, outward


def _touching(lp, v, ed: _Edges, pa, pb, votes) -> np.ndarray:
    """(q, 2) int64 edge pairs that meet in 3D: by their interior particles (seam pairs ``votes``, at the
    looser ``seam_coincide``), then by their two ends alone (``pa``, ``pb``)."""
    inner = coincidence_pairs(lp, v, ed.edge_of, ed.segments, *votes)
    ends = endpoint_pairs(ed.first, ed.last, ed.loop, ed.segments, pa, pb, inner.reshape(-1))
    return np.vstack([inner, ends])


def _edge_pairs(lp, ed: _Edges, pairs, uv, xyz, rigid: bool):
    """Stitched edge pairs: the coincident ones (``pairs`` (q, 2), :func:`coincidence_pairs`), then (rigid
    placement) the rigid rule on the edges left.

    Returns (pairs (s, 2) int64, {(a, c): start-to-start} for the rigid pairs: their orientation, chosen so that
    GarmentCode's mesher can join them)."""
    same: dict = {}
    if rigid:
        free = np.setdiff1d(np.arange(len(ed.first)), pairs.reshape(-1))
        length, samples, outward = _rigid_inputs(lp, ed, uv, xyz, free)
        adj = loop_adjacency(ed.loop)[np.ix_(free, free)]
        ends = np.stack([ed.first[free], ed.last[free]], axis=1)
        ends_c = np.stack([ed.first[pairs], ed.last[pairs]], axis=2)  # (q, 2, 2) the coincident pairs' ends
        placed = xyz[lp.idx[ends_c]]  # (q, 2, 2, 3)
        same_c = same_direction(placed[:, 0], placed[:, 1])
        got, s = rigid_pairs(ed.segments[free], length, samples, outward, ed.loop[free], adj, ends=ends,
                             seed=(ends_c, ed.loop[pairs], same_c))
        got = free[got].reshape(-1, 2)
        same = {(int(a), int(c)): bool(x) for (a, c), x in zip(got.tolist(), s.tolist())}
        pairs = np.vstack([pairs, got])
    return pairs, same


def _stitches(lp, ed: _Edges, pairs, same: dict, xyz, panels, panel_of):
    """Stitch records of the stitched edge pairs (panel names, edge indices, right_wrong)."""
    # edge index inside its panel: rank among the loop's edges
    head = np.r_[True, ed.loop[1:] != ed.loop[:-1]]
    rank = np.arange(len(ed.loop)) - np.flatnonzero(head)[np.cumsum(head) - 1]
    out = []
    for a, c in pairs.tolist():
        pa_, pc_ = panel_of[ed.loop[a]], panel_of[ed.loop[c]]
        if pa_ < 0 or pc_ < 0:
            continue
        ends = lambda e: xyz[lp.idx[[ed.first[e], ed.last[e]]]]
        rw = right_wrong(ends(a), ends(c), faces_outward(panels[pa_]), faces_outward(panels[pc_]), same.get((a, c)))
        out.append(Stitch(panels[pa_].name, int(rank[a]), panels[pc_].name, int(rank[c]), rw))
    out.sort(key=lambda st: ([p.name for p in panels].index(st.panel_a), st.edge_a))
    return tuple(out)


def recover_pattern(uv, xyz, boundary, name: str = "recovered",
                    config: VectorizeConfig = DEFAULT_VECTORIZE) -> RecoveredPattern:
    """Recover a full GarmentCode-style pattern from one garment's particles.

    Parameters
    ----------
    uv : (n, 2) float, cm, packed pattern position
    xyz : (n, 3) float, cm, 3D position
    boundary : (n,) bool
    name : the pattern's name

    Returns
    -------
    RecoveredPattern

    Raises
    ------
    GarmentError ``non_finite`` (NaN/inf), ``bad_particles`` (no boundary flags, too few
    particles, fewer than two panels).
    """
    uv, xyz, b = _check(uv, xyz, boundary)
    uv, labels, regions, s, noisy = _panels(uv, xyz, b, config)
    lp = L.panel_loops(regions, uv, b, labels, s)
    v, pa, pb = L.loop_vertices(lp, uv, xyz, s, config, clean=not noisy)
    ed = _edges(lp, v)
    # a rigid placement (panels apart, a few touching): the edges nothing coincides with are paired by segment
    # counts and placed samples
    rigid = len(np.unique(pa)) < config.rigid_share * len(lp.idx) or _flat_panels(xyz, labels, config.flat_tol)
    votes = L.seam_pairs(lp, uv, xyz, config.seam_coincide * s, s)
    touching = _touching(lp, v, ed, pa, pb, votes)
    if rigid:  # strips sewn to several edges split where their partner changes (collinear, equal spacing)
        free = np.ones(len(ed.first), dtype=bool)
        free[touching.reshape(-1)] = False
        cuts = chain_splits(lp, ed.edge_of, ed.first, ed.segments, xyz, free)
        if len(cuts):
            v = v.copy()
            v[cuts] = True
            ed = _edges(lp, v)
            touching = _touching(lp, v, ed, pa, pb, votes)  # of the re-split edges
    pairs, same = _edge_pairs(lp, ed, touching, uv, xyz, rigid)
    panels, offsets, panel_of = _build_panels(lp, ed, uv, xyz, labels, s, config)
    stitches = _stitches(lp, ed, pairs, same, xyz, panels, panel_of)
    pat = Pattern(name, tuple(panels), stitches, "", 100.0)
    return RecoveredPattern(pat, np.asarray(offsets, dtype=np.float64).reshape(-1, 2), regions, float(s))


def read_source(source, garment: str | None = None) -> tuple[str, dict]:
    """(garment name, {"uv", "xyz", "boundary"}) of one garment of a particle source.

    source : a ``gpdata particles`` output folder, a particle Parquet file, or a data-set folder
        (then ``garment`` is required); without ``garment`` a file's first garment
    """
    src = Path(source)
    if is_dataset(src) and garment is None:
        raise GPDataError(f"{src} is a data set: name the garment with --garment")
    t = read_table(src, garment)
    if garment is None and "garment" in t.column_names and t.num_rows:
        garment = t.column("garment")[0].as_py()
        t = select_garment(t, garment, src)
    missing = [c for c in ("u", "v", "x", "y", "z", "boundary") if c not in t.column_names]
    if missing:
        raise GarmentError("bad_particles", f"particle table lacks column(s) {', '.join(missing)}"
                           + (" (no boundary flags: the outline cannot be recovered)" if "boundary" in missing else ""),
                           file=str(src), field=missing[0])
    col = lambda c: np.asarray(t.column(c).to_numpy(zero_copy_only=False), dtype=np.float64)
    arrays = {"uv": np.stack([col("u"), col("v")], 1), "xyz": np.stack([col("x"), col("y"), col("z")], 1),
              "boundary": col("boundary") > 0.5}
    return str(garment or src.stem), arrays


def recover_spec(source, out=None, garment: str | None = None,
                 config: VectorizeConfig = DEFAULT_VECTORIZE) -> RecoveredPattern:
    """``gpdata recover --spec``: recover one garment's pattern from a particle source and write it as a
    GarmentCode specification ``out`` (when given). See :func:`read_source` for ``source``."""
    name, a = read_source(source, garment)
    rp = recover_pattern(a["uv"], a["xyz"], a["boundary"], name=name, config=config)
    if out is not None:
        write_specification(rp.pattern, out)
    return rp
