"""Training-free particles -> pattern recovery (the seed paper's "Delaunay" baseline) and its scores.

The paper (supplementary, ablation of the Particles-to-Pattern Flow): "the garment particles are
first clustered into panels using DBSCAN based on their layout [in the pattern domain]. Then,
each cluster is triangulated with a Delaunay triangulation to obtain a convex hull of each
panel. Finally, the boundary for each panel is recovered by removing triangles whose three
vertices have all three boundary flags set". It reports, on clean particles, Panel Acc 0.9912
and Panel IoU 0.9034.

Implementation (all vectorised; Python loops only over the few clusters):

1. particle spacing ``s`` = median distance to the nearest other particle (cKDTree);
2. clustering = connected components of the radius graph ``|p_i - p_j| <= cluster_factor·s``
   (``cKDTree.query_pairs`` + ``scipy.sparse.csgraph.connected_components``): DBSCAN with
   ``min_samples = 1`` (every particle is a core point), clusters under ``min_points`` dropped.
   The default 3 s sits between the largest gap inside a panel and the smallest gap between
   panels measured on the real garments (docs/measurements.md);
3. one Delaunay triangulation of all particles; a triangle is kept when its three vertices
   share a cluster (inside a cluster's hull this is that cluster's own Delaunay triangulation;
   it only differs where another panel sits inside a cluster's hull, where the per-cluster
   triangles would be dropped anyway), its longest edge is ``<= max_edge_factor·s``, its area
   is not zero, and it passes the boundary rule:

   * ``"paper"``: drop every all-boundary triangle (the paper's rule). It also erases the
     legitimate all-boundary triangles at convex corners and every panel too narrow for
     interior particles (collars, cuffs, waistbands, small skirt panels);
   * ``"long"``: drop all-boundary triangles whose longest edge exceeds
     ``boundary_edge_factor·s``; keeps corners and thin strips but fills darts;
   * ``"outline"`` (default): drop an all-boundary triangle when it shares an outline segment
     (a boundary particle and one of its two nearest boundary particles) with a triangle
     holding an interior particle: the material is on that segment's other side. Darts,
     concave corners and concave hems open up, corners and strips stay;
   * ``"material"`` (the full recovery's, :mod:`gp_data.pattern.vectorize`): drop an
     all-boundary triangle whose centroid lies on the outer side of most of its vertices'
     material directions (:func:`_outside_material`): also opens darts and slits narrower than
     the spacing, and keeps acute corner tips that ``"outline"`` cuts off;
4. a panel's region = union of its kept triangles (``shapely.coverage_union_all``).

Panel Acc / IoU of each boundary rule on the real garments: docs/measurements.md.

Scores (:func:`score_recovery`) follow the "Sewing Pattern Metrics" of the paper: Panel Acc is
whether the recovered panel count equals the ground truth's (averaged over garments); Panel
IoU matches recovered to true panels one-to-one by a Hungarian assignment maximising IoU, and
averages over ``max(#recovered, #true)`` panels, an unmatched panel counting IoU 0.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError, cKDTree

from gp_data.config import DEFAULT
from gp_data.dataset.io import atomic_write
from gp_data.dataset.reader import read_table
from gp_data.errors import GarmentError
from gp_data.pattern.curves import panel_outline
from gp_data.stages.particles import garment_particles

BOUNDARY_RULES = ("outline", "long", "paper", "material")


@dataclass(frozen=True)
class RecoverConfig:
    """Parameters of :func:`recover_panels` (lengths in units of the particle spacing ``s``).

    cluster_factor : radius of the clustering graph, × s. Must exceed the largest gap inside
        a panel (measured: <= 2.14 s) and stay below the gap between packed panels (>= 4.14 s).
    max_edge_factor : triangles with an edge longer than this × s are dropped.
    boundary_rule : "outline" (default), "long", "paper" or "material" (see the module docstring).
    boundary_edge_factor : with ``boundary_rule="long"``, an all-boundary triangle whose
        longest edge exceeds this × s is dropped.
    min_points : clusters with fewer particles are dropped (DBSCAN noise).
    mutual_outline : with ``"outline"``, a segment needs each end among the other's two
        nearest boundary particles (stricter; measured slightly worse on real data).
    """
    cluster_factor: float = 3.0
    max_edge_factor: float = 3.0
    boundary_rule: str = "outline"
    boundary_edge_factor: float = 2.2
    min_points: int = 3
    mutual_outline: bool = False

    def __post_init__(self):
        if self.boundary_rule not in BOUNDARY_RULES:
            raise ValueError(f"boundary_rule must be one of {BOUNDARY_RULES}, got {self.boundary_rule!r}")
        if not (self.cluster_factor > 0 and self.max_edge_factor > 0 and self.boundary_edge_factor > 0):
            raise ValueError("cluster_factor, max_edge_factor and boundary_edge_factor must be > 0")


DEFAULT_RECOVER = RecoverConfig()


def nearest_distances(uv: np.ndarray) -> np.ndarray:
    """(m,) float64 each distinct particle's distance to its nearest other one (same unit as ``uv``, cm;
    coincident particles, e.g. a seam sampled twice, say nothing about the spacing); empty for fewer than 2."""
    uv = np.unique(np.asarray(uv, dtype=np.float64).reshape(-1, 2), axis=0)
    if len(uv) < 2:
        return np.zeros(0)
    return cKDTree(uv).query(uv, k=2)[0][:, 1]


def estimate_spacing(uv: np.ndarray) -> float:
    """Median nearest-neighbour distance of the particles (same unit as ``uv``, cm)."""
    d = nearest_distances(uv)
    return float(np.median(d)) if len(d) else 0.0


def cluster_particles(uv: np.ndarray, radius: float, min_points: int = 1) -> np.ndarray:
    """Connected components of the radius graph.

    Parameters
    ----------
    uv : (n, 2) float, cm
    radius : link particles closer than this (cm)
    min_points : components with fewer particles get label -1

    Returns
    -------
    (n,) int64 labels 0..k-1 numbered in order of each component's first particle; -1 = noise.
    """
    uv = np.asarray(uv, dtype=np.float64)
    n = len(uv)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(uv).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    # renumber by first occurrence so labels follow the particle order (deterministic, and
    # panel order when the table stores panels contiguously)
    _, first = np.unique(comp, return_index=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[comp].astype(np.int64)
    sizes = np.bincount(labels)
    keep = sizes >= max(1, int(min_points))
    remap = np.full(len(sizes), -1, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    return remap[labels]


def _check_inputs(uv, boundary):
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must be (n, 2), got {uv.shape}")
    b = np.asarray(boundary).reshape(-1).astype(bool)
    if len(b) != len(uv):
        raise ValueError(f"boundary has {len(b)} entries for {len(uv)} particles")
    if not np.isfinite(uv).all():
        raise GarmentError("non_finite", "uv holds NaN or inf", field="uv")
    return uv, b


def recover_triangles(uv, boundary, spacing: float | None = None, config: RecoverConfig = DEFAULT_RECOVER):
    """The kept Delaunay triangles and the cluster of every particle.

    Returns
    -------
    tris : (t, 3) int64, particle indices of the kept triangles
    tri_cluster : (t,) int64, their cluster
    labels : (n,) int64, cluster of each particle (-1 = noise)
    spacing : float, the spacing used (cm)
    """
    uv, b = _check_inputs(uv, boundary)
    s = estimate_spacing(uv) if spacing is None else float(spacing)
    empty = np.zeros((0, 3), dtype=np.int64)
    if len(uv) < 3 or s <= 0:
        return empty, np.zeros(0, dtype=np.int64), np.full(len(uv), -1, dtype=np.int64), s
    r = config.cluster_factor * s
    labels = cluster_particles(uv, r, config.min_points)
    try:
        # QJ would jitter points (non-deterministic across Qhull builds); Qbb/Qc are the defaults
        dt = Delaunay(uv)
    except QhullError:  # all particles collinear: no area to recover
        return empty, np.zeros(0, dtype=np.int64), labels, s
    tri = dt.simplices.astype(np.int64)
    lab = labels[tri]
    same = (lab[:, 0] == lab[:, 1]) & (lab[:, 1] == lab[:, 2]) & (lab[:, 0] >= 0)
    p = uv[tri]
    edges = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2)
    longest = edges.max(axis=1)
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    # Qhull keeps slivers over collinear outline samples; zero-area triangles break the
    # coverage union and add nothing
    keep = same & (longest <= config.max_edge_factor * s) & (area > 1e-9 * s * s)
    allb = b[tri].all(axis=1)
    if config.boundary_rule == "paper":
        keep &= ~allb
    elif config.boundary_rule == "long":
        keep &= ~(allb & (longest > config.boundary_edge_factor * s))
    elif config.boundary_rule == "material":
        keep &= ~_outside_material(uv, b, tri, keep & ~allb, keep & allb)
    else:
        keep &= ~_outside_outline(uv, b, tri, dt.neighbors, keep & ~allb, keep & allb, config.mutual_outline)
    return tri[keep], lab[keep, 0], labels, s


def _outline_edges(uv: np.ndarray, b: np.ndarray, mutual: bool = False) -> np.ndarray:
    """Sorted int64 codes ``i * n + j`` (i < j) of likely outline segments.

    Outline samples are spaced evenly along each outline, so a boundary particle's two nearest
    boundary particles are its predecessor and successor on the outline (except where two
    outline parts come closer than the spacing, e.g. at a dart's tip or across a strip
    narrower than the spacing). ``mutual``: keep a pair only when each is among the other's
    two nearest.
    """
    n = len(uv)
    bi = np.flatnonzero(b)
    if len(bi) < 3:
        return np.zeros(0, dtype=np.int64)
    _, nn = cKDTree(uv[bi]).query(uv[bi], k=3)
    i = np.repeat(bi, 2)
    j = bi[nn[:, 1:].reshape(-1)]
    codes = np.minimum(i, j) * n + np.maximum(i, j)
    if not mutual:
        return np.unique(codes)
    u, cnt = np.unique(codes, return_counts=True)
    return u[cnt >= 2]


def _outside_material(uv, b, tri, material, candidate) -> np.ndarray:
    """(t,) bool: candidate (all-boundary) triangles on the outer side of their vertices' material.

    A boundary particle's material direction is the mean direction from it to the centroids of its
    incident ``material`` triangles (those holding an interior particle). A candidate lies outside when
    its centroid is on the outer side of most of its vertices that have a material direction: the fill
    of a dart or slit narrower than the spacing, whose two sides face away from each other (the
    outline rule misses it: across such a slit a particle's nearest boundary particles are on the other
    side). Convex corners (the candidate's centroid is on every vertex's material side) and strips
    without interior particles (no material direction) stay.
    """
    n = len(uv)
    out = np.zeros(len(tri), dtype=bool)
    mt = tri[material]
    if len(mt) == 0 or not candidate.any():
        return out
    cen = uv[mt].mean(axis=1)  # (m, 2)
    direction = np.zeros((n, 2))
    for k in range(3):
        np.add.at(direction, mt[:, k], cen - uv[mt[:, k]])
    t = tri[candidate]
    side = ((uv[t].mean(axis=1)[:, None] - uv[t]) * direction[t]).sum(axis=2)  # (c, 3), > 0: material side
    known = np.abs(side) > 1e-12
    vote = (np.sign(side) * known).sum(axis=1)
    out[np.flatnonzero(candidate)[vote < 0]] = True
    return out


def _outside_outline(uv, b, tri, neighbors, material, candidate, mutual: bool = False) -> np.ndarray:
    """(t,) bool: candidate (all-boundary) triangles lying outside the panel.

    An outline segment has panel material on exactly one side, so a candidate sharing an
    outline segment with a ``material`` triangle (one with an interior particle) lies on the
    other side: outside (the fill of a dart, a concave corner, a concave hem). Candidates at
    convex corners and in strips too narrow for interior particles touch material only across
    chords (or nothing across their outline segments) and stay.

    (Spreading "outside" from these seeds through chord-adjacent candidates, which is exact
    when every outline segment is recognised, was tried and rejected: one misrecognised
    segment at an acute corner erased whole narrow panels of real garments.)
    """
    n = len(uv)
    codes = _outline_edges(uv, b, mutual)
    out = np.zeros(len(tri), dtype=bool)
    cand = np.flatnonzero(candidate)
    if len(cand) == 0 or len(codes) == 0:
        return out
    t = tri[cand]
    seed = np.zeros(len(cand), dtype=bool)
    for k in range(3):  # neighbors[:, k] lies across the edge opposite vertex k
        a, c = t[:, (k + 1) % 3], t[:, (k + 2) % 3]
        on_outline = np.isin(np.minimum(a, c) * n + np.maximum(a, c), codes)
        nb = neighbors[cand, k]
        seed |= on_outline & (nb >= 0) & material[np.maximum(nb, 0)]
    out[cand[seed]] = True
    return out


def recover_panels(uv, boundary, spacing: float | None = None, config: RecoverConfig = DEFAULT_RECOVER) -> list:
    """Recover panel regions from particles in pattern space.

    Parameters
    ----------
    uv : (n, 2) float, cm, packed pattern positions
    boundary : (n,) bool, on a panel outline
    spacing : particle spacing in cm; None = median nearest-neighbour distance
    config : RecoverConfig

    Returns
    -------
    list of shapely Polygon or MultiPolygon (a panel whose kept triangles fall apart), one per
    cluster (= recovered panel), in order of each cluster's first particle. A cluster whose
    triangles were all removed gives an empty Polygon: it still counts as a panel (the
    paper's Panel Acc counts clusters) and scores IoU 0.
    """
    uv = np.asarray(uv, dtype=np.float64)
    tris, tcl, labels, _ = recover_triangles(uv, boundary, spacing, config)
    n_clusters = int(labels.max()) + 1 if len(labels) else 0
    if n_clusters == 0:
        return []
    coords = uv[tris]  # (t, 3, 2)
    ring = np.concatenate([coords, coords[:, :1]], axis=1)  # closed rings (t, 4, 2)
    polys = shapely.polygons(ring)
    order = np.argsort(tcl, kind="stable")
    starts = np.searchsorted(tcl[order], np.arange(n_clusters + 1))
    out = []
    for c in range(n_clusters):
        group = order[starts[c]:starts[c + 1]]
        if len(group) == 0:  # every triangle removed: the panel was found but has no area
            out.append(shapely.Polygon())
            continue
        # Delaunay triangles form a coverage (edge-to-edge, no overlaps): the fast exact union
        out.append(shapely.make_valid(shapely.coverage_union_all(polys[group])))
    return out


# ----------------------------------------------------------------------------- scoring
def iou_matrix(recovered: list, truth: list) -> np.ndarray:
    """(k, m) float64 IoU of every recovered / true panel pair (0 where bboxes miss)."""
    # an invalid input (e.g. a real outline that self-intersects at fine sampling) makes GEOS
    # throw; make_valid keeps the area of a valid polygon unchanged
    a = shapely.make_valid(np.asarray(recovered, dtype=object))
    t = shapely.make_valid(np.asarray(truth, dtype=object))
    out = np.zeros((len(a), len(t)), dtype=np.float64)
    if len(a) == 0 or len(t) == 0:
        return out
    tree = shapely.STRtree(t)
    ia, it = tree.query(a, predicate="intersects")
    if len(ia) == 0:
        return out
    try:
        inter = shapely.area(shapely.intersection(a[ia], t[it]))
    except shapely.errors.GEOSException:  # rare near-coincident edges: snap to a 1e-6 cm grid
        inter = shapely.area(shapely.intersection(a[ia], t[it], grid_size=1e-6))
    union = shapely.area(a[ia]) + shapely.area(t[it]) - inter
    out[ia, it] = np.where(union > 0, inter / np.maximum(union, 1e-300), 0.0)
    return out


def score_recovery(recovered: list, truth: list) -> dict:
    """Compare recovered panels with the ground truth of one garment.

    Parameters
    ----------
    recovered, truth : lists of shapely (Multi)Polygons in the same frame (cm)

    Returns
    -------
    dict with
        panel_count_ok : bool, ``len(recovered) == len(truth)`` (the paper's Panel Acc per garment)
        n_recovered, n_truth : int
        iou_mean : float, sum of matched IoUs / max(n_recovered, n_truth) (unmatched = 0);
            1.0 when both are empty
        ious : (n_truth,) float64, IoU of each true panel with its match (0 when unmatched)
        match : (n_truth,) int64, index of the matched recovered panel or -1
    """
    k, m = len(recovered), len(truth)
    ious = np.zeros(m, dtype=np.float64)
    match = np.full(m, -1, dtype=np.int64)
    if k and m:
        iou = iou_matrix(recovered, truth)
        ri, ti = linear_sum_assignment(iou, maximize=True)
        ok = iou[ri, ti] > 0  # a zero-IoU "match" is no match
        ious[ti[ok]] = iou[ri[ok], ti[ok]]
        match[ti[ok]] = ri[ok]
    denom = max(k, m)
    return {
        "panel_count_ok": bool(k == m),
        "n_recovered": int(k),
        "n_truth": int(m),
        "iou_mean": float(ious.sum() / denom) if denom else 1.0,
        "ious": ious,
        "match": match,
    }


def summarize(scores: list[dict]) -> dict:
    """Data-set level numbers from per-garment :func:`score_recovery` dicts.

    panel_acc : fraction of garments with the right panel count (the paper's Panel Acc)
    panel_iou : mean over garments of ``iou_mean`` (the paper's Panel IoU)
    panel_iou_per_panel : matched IoU summed over all garments / panels counted
    """
    if not scores:
        return {"garments": 0, "panel_acc": float("nan"), "panel_iou": float("nan"),
                "panel_iou_per_panel": float("nan")}
    acc = np.mean([s["panel_count_ok"] for s in scores])
    iou = np.mean([s["iou_mean"] for s in scores])
    tot = sum(float(np.sum(s["ious"])) for s in scores)
    cnt = sum(max(s["n_recovered"], s["n_truth"]) for s in scores)
    return {"garments": len(scores), "panel_acc": float(acc), "panel_iou": float(iou),
            "panel_iou_per_panel": tot / cnt if cnt else float("nan")}


def truth_polygons(pattern, layout, max_segment_cm: float = 0.25) -> list:
    """Ground-truth panel regions in pattern space: each panel's exact outline, packed.

    Parameters
    ----------
    pattern : records.Pattern
    layout : records.Layout (placements aligned with ``pattern.panels``)
    max_segment_cm : chord length used to discretise the exact curves

    Returns
    -------
    list of shapely Polygon, aligned with ``pattern.panels``.
    """
    out = []
    for panel, pl in zip(pattern.panels, layout.placements):
        pts, _ = panel_outline(panel, max_segment_cm)
        out.append(shapely.make_valid(shapely.Polygon(pl.apply(pts))))
    return out


def evaluate_garment(folder, config=None, recover_config: RecoverConfig = DEFAULT_RECOVER) -> dict:
    """Run the particle pipeline on one garment folder, recover its panels, score them.

    Returns the :func:`score_recovery` dict plus ``garment``, ``n_particles`` and ``spacing``.
    Raises what :func:`gp_data.stages.particles.garment_particles` raises.
    """
    garment, _, layout, parts = garment_particles(folder, config or DEFAULT)
    uv = parts.uv.astype(np.float64)
    rec = recover_panels(uv, parts.boundary, config=recover_config)
    sc = score_recovery(rec, truth_polygons(garment.pattern, layout))
    sc.update(garment=garment.name, n_particles=len(parts), spacing=estimate_spacing(uv))
    return sc


# ----------------------------------------------------------------------------- tables
def _columns(path_or_table) -> dict:
    """Columns u, v, boundary (+ garment) of a particle table as numpy arrays."""
    t = path_or_table
    if isinstance(t, (str, Path)):
        t = read_table(t, columns=["garment", "u", "v", "boundary"])
    if hasattr(t, "uv") and hasattr(t, "boundary") and hasattr(t, "garment"):  # a Particles record
        uv = np.asarray(t.uv, dtype=np.float64)
        return {"u": uv[:, 0], "v": uv[:, 1], "boundary": np.asarray(t.boundary, bool),
                "garment": np.full(len(uv), t.garment, dtype=object)}
    if hasattr(t, "column_names"):  # pyarrow Table
        names = list(t.column_names)

        def get(c):
            return t.column(c).to_numpy()
    elif isinstance(t, dict) or hasattr(t, "columns"):  # dict of columns, pandas, polars
        names = list(t) if isinstance(t, dict) else list(t.columns)

        def get(c):
            return np.asarray(t[c])
    else:
        raise TypeError("expected a parquet path, a data-set folder, a table, a dict of columns or Particles")
    for c in ("u", "v", "boundary"):
        if c not in names:
            raise GarmentError("schema_violation", f"particle table lacks column {c!r}", field=c)
    out = {c: get(c) for c in ("u", "v", "boundary")}
    out["garment"] = get("garment") if "garment" in names else np.full(len(out["u"]), "", dtype=object)
    return out


def recover_from_table(path_or_table, png: str | Path | None = None,
                       config: RecoverConfig = DEFAULT_RECOVER) -> dict:
    """Recover the panels of every garment of a particle table.

    Parameters
    ----------
    path_or_table : a particle shard (``.parquet``), a data-set folder (all its shards), a
        pyarrow Table / pandas or polars DataFrame / dict with columns ``u, v, boundary``
        (and ``garment``; without it the whole table is one garment named ''), or a
        :class:`~gp_data.records.Particles`.
    png : optional output. With one garment, a PNG file path; with several, a folder that
        receives ``<garment>.png`` per garment. Each figure shows the particles (boundary in
        black) over the recovered panel regions.
    config : RecoverConfig

    Returns
    -------
    dict garment name -> list of recovered (Multi)Polygons (cm), in table order.
    """
    cols = _columns(path_or_table)
    g = np.asarray(cols["garment"]).astype(str)
    uv = np.stack([np.asarray(cols["u"], np.float64), np.asarray(cols["v"], np.float64)], axis=1)
    b = np.asarray(cols["boundary"]).astype(bool)
    # garments are contiguous runs in a shard; group by run start so order is kept
    if len(g):
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    else:
        starts = np.zeros(0, dtype=np.int64)
    bounds = np.r_[starts, len(g)]
    runs = list(itertools.pairwise(bounds.tolist()))
    out: dict = {}
    for a, z in runs:
        name = str(g[a])
        if name in out:
            raise GarmentError("schema_violation", f"garment {name!r} is not contiguous in the table",
                               field="garment")
        out[name] = recover_panels(uv[a:z], b[a:z], config=config)
    if png is not None:
        png = Path(png)
        if len(out) == 1:
            (name,) = out
            plot_recovery(uv, b, out[name], png, title=name)
        else:
            png.mkdir(parents=True, exist_ok=True)
            for (a, z), name in zip(runs, out):
                plot_recovery(uv[a:z], b[a:z], out[name], png / f"{name}.png", title=name)
    return out


def plot_recovery(uv, boundary, panels: list, path: str | Path, title: str = "", truth: list | None = None):
    """Write a PNG: recovered panel regions (coloured), particles (boundary black), truth outlines."""
    import matplotlib  # optional (the plot extra), imported only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    uv = np.asarray(uv, dtype=np.float64)
    b = np.asarray(boundary, bool)
    fig, ax = plt.subplots(figsize=(10, 10 * max(np.ptp(uv[:, 1]), 1) / max(np.ptp(uv[:, 0]), 1) + 0.5)
                           if len(uv) else (6, 6))
    cmap = plt.get_cmap("tab20")
    for i, geom in enumerate(panels):
        for poly in getattr(geom, "geoms", [geom]):
            if poly.is_empty or poly.geom_type != "Polygon":
                continue
            x, y = np.asarray(poly.exterior.coords).T
            ax.fill(x, y, color=cmap(i % 20), alpha=0.5, lw=0)
            for hole in poly.interiors:
                hx, hy = np.asarray(hole.coords).T
                ax.fill(hx, hy, color="white", lw=0)
    if truth is not None:
        for geom in truth:
            for line in shapely.get_parts(shapely.boundary(geom)):
                x, y = np.asarray(line.coords).T
                ax.plot(x, y, "r-", lw=0.6)
    ax.scatter(uv[~b, 0], uv[~b, 1], s=0.5, c="0.5")
    ax.scatter(uv[b, 0], uv[b, 1], s=0.8, c="k")
    ax.set_aspect("equal")
    ax.set_title(f"{title}  ({len(panels)} panels)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_write(path) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
    finally:
        plt.close(fig)
    return path
