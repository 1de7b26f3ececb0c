"""The geometry and recovery pass, on a seeded sample of ok garments.

With the sources reachable (``source_root`` or ``dataset.json``'s ``input_root`` +
``garments.source``): each panel's exact outline is placed with the stored placement; placed
outlines must not overlap (the layout check's :func:`~gp_data.stages.layout_check.packed_overlap`),
every particle must lie inside its own panel's outline, and the lifted 3D points must lie on
the panel's draped triangles (re-ingested) or, rigid garments, on the rigid placement. Without
the sources, panel regions are rebuilt from the particles (alpha shape) and no particle may fall
inside another panel's region. Recovery: :func:`gp_data.pattern.recover.recover_panels` on
(u, v, boundary), scored against the placed outlines.
"""
from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import Delaunay, QhullError, cKDTree
from tqdm import tqdm

from gp_data.analysis.validate.common import (
    ALPHA_FACTOR,
    GEOM_TOL_CM,
    OVERLAP_TOL_CM2,
    Manifest,
    PanelIndex,
    ValidationState,
    column,
    distribution,
)
from gp_data.config import BuildConfig
from gp_data.dataset.reader import read_garment_rows, to_particles
from gp_data.errors import GPDataError
from gp_data.geometry import surface_distance
from gp_data.pattern import curves, recover, spec
from gp_data.records import Particles, Placement
from gp_data.stages.ingest import garment_files, load_garment
from gp_data.stages.layout_check import packed_overlap
from gp_data.stages.remesh import spacing_for_density


def alpha_region(uv: np.ndarray, spacing: float):
    """Region covered by a panel's particles: union of the Delaunay triangles whose edges are
    all <= ``ALPHA_FACTOR * spacing`` (cm). Returns a shapely geometry (maybe empty)."""
    uv = np.asarray(uv, dtype=np.float64)
    if len(uv) < 3:
        return shapely.Polygon()
    try:
        tri = Delaunay(uv).simplices
    except (QhullError, ValueError):  # collinear / degenerate panel: no area
        return shapely.Polygon()
    p = uv[tri]
    e = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).max(axis=1)
    p = p[e <= ALPHA_FACTOR * spacing]
    if len(p) == 0:
        return shapely.Polygon()
    return shapely.coverage_union_all(shapely.polygons(np.concatenate([p, p[:, :1]], axis=1)))


def _spacing(density_cm2: float, uv: np.ndarray) -> float:
    """Particle spacing (cm): the equilateral-lattice edge of the garment's density, else the
    median nearest-neighbour distance."""
    if density_cm2 and density_cm2 > 0:
        return float(spacing_for_density(density_cm2))
    d, _ = cKDTree(uv).query(uv, k=2)
    return float(np.median(d[:, 1]))


def _placements(prow: list[dict]):
    return [Placement(r["side"], float(r["angle"]), float(r["tx"]), float(r["ty"]), bool(r["mirror"]),
                      r["tree_path"], bool(r.get("fallback", False))) for r in prow]


def _source_folder(info: dict, source: str | None, source_root) -> Path | None:
    root = source_root if source_root is not None else info.get("input_root")
    if root is None or source is None:
        return None
    folder = Path(root) / source
    return folder if folder.is_dir() else None


def garment_geometry(uv, xyz, boundary, panel, panel_rows: list[dict], config: BuildConfig,
                     folder: Path | None, density_cm2: float = 0.0, recovery: bool = True) -> dict:
    """Geometry and recovery checks of one garment.

    Parameters
    ----------
    uv : (n, 2) float cm; xyz : (n, 3) float cm; boundary : (n,) bool; panel : (n,) int
    panel_rows : panels.parquet rows of the garment, sorted by panel index
    config : the data set's BuildConfig (``curve_max_segment_cm``)
    folder : the garment's source folder, or None when the sources are not reachable
    density_cm2 : area per particle used (for the particle-only fallback)
    recovery : also run recover.recover_panels / score_recovery

    Returns
    -------
    dict: ``outlines`` ("spec" | "particles"), ``overlap_pairs`` [[i, j, area_cm2]],
    ``overlap_particles``, ``outside`` (particles outside their panel's outline, spec only),
    ``outside_max_cm``, ``surface`` ("mesh" | "rigid" | None), ``surface_max_cm``,
    ``surface_bad``, ``recovery`` (score dict or {"error"}), ``problems`` [str].
    """
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    panel = np.asarray(panel, dtype=np.int64)
    boundary = np.asarray(boundary, dtype=bool)
    places = _placements(panel_rows)
    out = {"outlines": "particles", "overlap_pairs": [], "overlap_particles": 0, "outside": None,
           "outside_max_cm": None, "surface": None, "surface_max_cm": None, "surface_bad": None,
           "recovery": None, "problems": [], "max_overlap_cm2": 0.0}
    pattern = _source_pattern(folder, len(panel_rows), out["problems"])
    # panel regions in the packed plane: the exact outlines when the sources are there
    if pattern is not None:
        out["outlines"] = "spec"
        local_outlines = [curves.panel_outline(p, config.curve_max_segment_cm)[0] for p in pattern.panels]
        local_polys = [shapely.make_valid(shapely.Polygon(o)) for o in local_outlines]
        regions = [shapely.make_valid(shapely.Polygon(pl.apply(o))) for pl, o in zip(places, local_outlines)]
    else:
        spacing = _spacing(density_cm2, uv)
        regions = [alpha_region(uv[panel == i], spacing) for i in range(len(panel_rows))]
    _check_overlap(out, uv, panel, np.asarray(regions, dtype=object), panel_rows)
    if pattern is not None:
        _check_outside(out, uv, panel, places, local_polys)
        _check_surface(out, uv, xyz, panel, places, pattern, folder, config)
    if recovery:
        try:
            rec = recover.recover_panels(uv, boundary)
            sc = recover.score_recovery(rec, list(regions))
            out["recovery"] = {"panel_count_ok": bool(sc["panel_count_ok"]), "iou_mean": float(sc["iou_mean"]),
                               "ious": [float(x) for x in np.asarray(sc["ious"])],
                               "n_recovered": int(sc.get("n_recovered", len(rec))), "n_truth": len(panel_rows)}
        except Exception as exc:  # noqa: BLE001 - a recovery bug is reported per garment
            out["recovery"] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


def _source_pattern(folder: Path | None, n_pan: int, problems: list):
    """The garment's parsed spec when its source folder is reachable and agrees with panels.parquet."""
    if folder is None:
        return None
    try:
        pattern = spec.load_pattern(garment_files(folder)["spec"])
    except GPDataError as exc:
        problems.append(f"source pattern unreadable: {exc}")
        return None
    if len(pattern.panels) != n_pan:
        problems.append(f"source pattern has {len(pattern.panels)} panels, panels.parquet {n_pan}")
        return None
    return pattern


def _check_overlap(out: dict, uv, panel, regions: np.ndarray, panel_rows: list[dict]) -> None:
    """Packed panel regions do not overlap, and no particle lies inside another panel's region."""
    n_pan = len(regions)
    if n_pan < 2:
        return
    # the layout check's own overlap test; min area 0 keeps every intersecting pair for the maximum
    pairs, areas = packed_overlap(regions, min_area_cm2=0.0)
    for (i, j), ar in zip(pairs.tolist(), areas.tolist()):
        if ar > OVERLAP_TOL_CM2:
            out["overlap_pairs"].append([i, j, float(ar)])
    if len(areas):
        out["max_overlap_cm2"] = float(areas.max())
    # particles of one panel strictly inside another panel's region (more than the
    # tolerance from its boundary, so a particle on a touching outline is not counted)
    inside_other = 0
    for i in range(n_pan):  # loop over panels; particles are handled vectorised
        reg = regions[i]
        if reg.is_empty:
            continue
        x0, y0, x1, y1 = reg.bounds
        cand = np.flatnonzero((panel != i) & (uv[:, 0] >= x0) & (uv[:, 0] <= x1)
                              & (uv[:, 1] >= y0) & (uv[:, 1] <= y1))
        if len(cand):
            shapely.prepare(reg)
            inside = shapely.contains_xy(reg, uv[cand, 0], uv[cand, 1])
            if inside.any():
                d = shapely.distance(reg.boundary, shapely.points(uv[cand[inside]]))
                inside_other += int((d > GEOM_TOL_CM).sum())
    out["overlap_particles"] = inside_other
    if out["overlap_pairs"]:
        desc = ", ".join(f"{panel_rows[i]['name']}/{panel_rows[j]['name']} {ar:.2f} cm2"
                         for i, j, ar in out["overlap_pairs"][:4])
        out["problems"].append(f"{len(out['overlap_pairs'])} overlapping panel pairs ({desc})")
    if inside_other:
        out["problems"].append(f"{inside_other} particles lie inside another panel")


def _check_outside(out: dict, uv, panel, places, local_polys) -> None:
    """Every particle lies inside its own panel's outline (placement undone, panel-local)."""
    n_out, worst = 0, 0.0
    for i, poly in enumerate(local_polys):
        sel = np.flatnonzero(panel == i)
        if not len(sel):
            continue
        local = places[i].invert(uv[sel])
        shapely.prepare(poly)
        inside = shapely.contains_xy(poly, local[:, 0], local[:, 1])
        if not inside.all():
            d = shapely.distance(poly, shapely.points(local[~inside]))
            n_out += int((d > GEOM_TOL_CM).sum())
            worst = max(worst, float(d.max()))
    out["outside"], out["outside_max_cm"] = n_out, worst
    if n_out:
        out["problems"].append(f"{n_out} particles outside their panel outline (up to {worst:.3f} cm)")


def _check_surface(out: dict, uv, xyz, panel, places, pattern, folder: Path | None, config: BuildConfig) -> None:
    """Lifted points lie on the draped panel meshes (or, rigid garments, on the rigid placement)."""
    try:
        dist = np.full(len(uv), np.nan)
        meshes = None
        if folder is not None and any(Path(folder).glob("*_boxmesh.*")):
            meshes = load_garment(folder, config).meshes
        if meshes is not None:
            out["surface"] = "mesh"
            for i, pm in enumerate(meshes):
                sel = np.flatnonzero(panel == i)
                if len(sel):
                    dist[sel] = surface_distance(xyz[sel], pm.xyz, pm.faces)
        else:
            out["surface"] = "rigid"
            for i, p in enumerate(pattern.panels):
                sel = np.flatnonzero(panel == i)
                if len(sel):
                    dist[sel] = np.linalg.norm(p.place(places[i].invert(uv[sel])) - xyz[sel], axis=1)
        fin = np.isfinite(dist)
        out["surface_max_cm"] = float(dist[fin].max()) if fin.any() else None
        out["surface_bad"] = int((~fin | (dist > GEOM_TOL_CM)).sum())
        if out["surface_bad"]:
            out["problems"].append(f"{out['surface_bad']} lifted points off the {out['surface']} surface "
                                   f"(up to {out['surface_max_cm']:.3f} cm)")
    except Exception as exc:  # noqa: BLE001 - a failing re-ingest is reported, never fatal
        out["problems"].append(f"surface check failed: {type(exc).__name__}: {exc}")


def _sample_indices(m: Manifest, sample: int, seed: int) -> np.ndarray:
    """Seeded sample of ok garments with rows (sorted by manifest order); sample=0: all."""
    has_shard = np.array([s is not None for s in m.shard], dtype=bool)  # dtype: an empty list is float64
    cand = np.flatnonzero((m.status == "ok") & (m.n_particles > 0) & has_shard)
    if sample and sample < len(cand):
        rng = np.random.default_rng(seed)
        cand = np.sort(rng.choice(cand, size=int(sample), replace=False))
    return cand


def read_particles(dataset_dir, m: Manifest, i: int, files: dict) -> Particles:
    """Particles of manifest row ``i`` (:func:`gp_data.dataset.reader.read_garment_rows`)."""
    t = read_garment_rows(dataset_dir, m.shard[i], int(m.row_offset[i]), int(m.n_particles[i]), files=files)
    draped = bool(m.table.column("draped")[int(i)].as_py()) if "draped" in m.table.column_names else True
    return to_particles(t, str(m.garment[i]), draped)


def check_geometry(dataset_dir, state: ValidationState, sample: int = 20, seed: int = 0, source_root=None,
                   progress: bool = False) -> tuple[dict, dict, list, list[dict]]:
    """Geometry checks and round-trip recovery on a seeded sample of ok garments.

    Returns
    -------
    geometry : summary (garments checked, outlines source, counts of problems, worst values)
    recovery : {"garments", "panel_acc", "panel_iou", "errors"}
    failures : [{"kind": "geometry" | "recovery", "garment", "message"}]
    per_garment : [{"garment", "index", ...garment_geometry dict}]
    """
    m, pt, info, config = state.manifest, state.panels, state.info or {}, state.config
    if m is None or pt is None:
        return {"garments": 0, "skipped": "manifest unreadable"}, {"garments": 0}, [], []
    pidx = PanelIndex(pt, m)
    pcols = {c: pt.column(c).to_pylist() for c in pt.column_names}
    sources = m.table.column("source").to_pylist() if "source" in m.table.column_names else [None] * m.n
    dens = column(m.table.column("density_cm2")).astype(np.float64) if "density_cm2" in m.table.column_names \
        else np.zeros(m.n)
    idx = _sample_indices(m, sample, seed)
    files: dict = {}
    per, failures = [], []
    t0 = time.perf_counter()
    for i in tqdm(idx.tolist(), desc="validate geometry", unit="garment", disable=not progress):
        g = str(m.garment[i])
        rec = {"garment": g, "index": int(i)}
        tg = time.perf_counter()
        try:
            parts = read_particles(dataset_dir, m, i, files)
            if pidx.start[i] < 0:
                raise ValueError("no panels.parquet rows")
            rows = pidx.order[pidx.start[i]:pidx.start[i] + pidx.count[i]]
            prow = [{c: pcols[c][r] for c in pcols} for r in rows]
            folder = _source_folder(info, sources[i], source_root)
            rec.update(garment_geometry(parts.uv, parts.xyz, parts.boundary, parts.panel, prow, config,
                                        folder, float(dens[i])))
        except Exception as exc:  # noqa: BLE001 - one unreadable garment must not stop the report
            rec.update({"problems": [f"cannot check: {type(exc).__name__}: {exc}"], "recovery": None,
                        "outlines": None})
        rec["seconds"] = time.perf_counter() - tg
        for p in rec["problems"]:
            failures.append({"kind": "geometry", "check": "geometry", "garment": g, "message": p})
        r = rec.get("recovery")
        if r and "error" in r:
            failures.append({"kind": "recovery", "check": "recovery", "garment": g, "message": r["error"]})
        per.append(rec)
    seconds = time.perf_counter() - t0
    return _geometry_summary(per, sample, seed, seconds), _recovery_summary(per), failures, per


def _geometry_summary(per: list[dict], sample: int, seed: int, seconds: float) -> dict:
    """The report's ``geometry``: garments checked, outline / surface sources, problem totals, worst values."""
    def total(key):
        return int(sum(x.get(key) or 0 for x in per))

    def worst(key):
        vals = [x.get(key) for x in per if x.get(key) is not None]
        return float(max(vals)) if vals else None

    return {
        "garments": len(per),
        "sample": int(sample),
        "seed": int(seed),
        "outlines": dict(Counter(str(x.get("outlines")) for x in per)),
        "surface": dict(Counter(str(x.get("surface")) for x in per)),
        "garments_with_problems": int(sum(bool(x["problems"]) for x in per)),
        "overlap_pairs": int(sum(len(x.get("overlap_pairs") or []) for x in per)),
        "overlap_particles": total("overlap_particles"),
        "max_overlap_cm2": worst("max_overlap_cm2"),
        "outside": total("outside"),
        "outside_max_cm": worst("outside_max_cm"),
        "surface_bad": total("surface_bad"),
        "surface_max_cm": worst("surface_max_cm"),
        "tolerance_cm": GEOM_TOL_CM,
        "seconds": seconds,
    }


def _recovery_summary(per: list[dict]) -> dict:
    """The report's ``recovery``: round-trip panel accuracy and IoU over the garments that recovered."""
    scores = [x["recovery"] for x in per if x.get("recovery") and "error" not in x["recovery"]]
    return {
        "garments": len(scores),
        "panel_acc": float(np.mean([s["panel_count_ok"] for s in scores])) if scores else None,
        "panel_iou": float(np.mean([s["iou_mean"] for s in scores])) if scores else None,
        "errors": int(sum(1 for x in per if x.get("recovery") and "error" in x["recovery"])),
        "iou": distribution([s["iou_mean"] for s in scores], bins=20),
    }


