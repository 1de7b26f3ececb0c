"""The content pass: distributions and counts from the manifest tables (no particle reads)."""
from __future__ import annotations

from collections import Counter

import numpy as np

from gp_data.analysis.validate.common import (
    Manifest,
    ValidationState,
    column,
    distribution,
)
from gp_data.config import BuildConfig
from gp_data.stages.pack import default_side_offset


def content_figures(state: ValidationState) -> dict:
    """Distributions and counts from the manifest tables (and the shard pass' per-panel boxes).

    Returns a JSON-able dict: ``garments`` (total, by status, by category, by split,
    draped), ``distributions`` (each ``{"summary", "hist"}``: particles, boundary fraction,
    panels per garment, per-panel density in particles/cm^2, u/v/x/y/z extents in cm),
    ``bbox`` (data-set wide min/max of each column), ``fallback_panels`` and
    ``near_bbox`` (garments within ``padding_cm`` of the per-side pattern bbox).
    """
    m = state.manifest
    if m is None:
        return {}
    config = state.config
    gt = m.table
    ok = m.status == "ok"
    cat = gt.column("category").to_pylist()
    split = gt.column("split").to_pylist() if "split" in gt.column_names else [None] * m.n
    draped = column(gt.column("draped")).astype(bool) if "draped" in gt.column_names else np.zeros(m.n, bool)
    by_cat: dict = {}
    for s, c in zip(m.status.tolist(), cat):
        if c is not None:
            by_cat.setdefault(c, Counter())[s] += 1
    fig: dict = {
        "garments": {
            "total": int(m.n),
            "status": dict(sorted(Counter(m.status.tolist()).items())),
            "category": {k: dict(v) for k, v in sorted(by_cat.items())},
            "split_ok": dict(sorted(Counter(s for s, o in zip(split, ok) if o).items())),
            "draped_ok": int((draped & ok).sum()),
            "particles_ok": int(m.n_particles[ok].sum()),
        }
    }
    npart = m.n_particles[ok].astype(np.float64)
    dist = {
        "particles": distribution(npart),
        "boundary_fraction": distribution(m.n_boundary[ok] / np.maximum(npart, 1)),
        "panels": distribution(m.n_panels[ok], integer=True),
    }
    box = {}
    for c in "uvxyz":
        lo, hi = m.bbox[f"{c}_min"][ok], m.bbox[f"{c}_max"][ok]
        dist[f"{c}_extent_cm"] = distribution(hi - lo)
        box[c] = [float(np.nanmin(lo)) if len(lo) else None, float(np.nanmax(hi)) if len(hi) else None]
    fig["bbox"] = box

    pt = state.panels
    fig["fallback_panels"] = {"count": 0, "garments": 0, "names": {}}
    fig["near_bbox"] = {"margin_cm": float(config.padding_cm), "bbox": list(config.bbox), "count": 0, "garments": []}
    if pt is not None and pt.num_rows:
        area = column(pt.column("area_cm2")).astype(np.float64)
        pn = column(pt.column("n_particles")).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            dens = np.where(area > 0, pn / area, np.nan)
        dist["panel_density_per_cm2"] = distribution(dens)
        dist["panel_area_cm2"] = distribution(area)
        names = np.asarray(pt.column("name").to_pylist(), dtype=object)
        pg = np.asarray(pt.column("garment").to_pylist(), dtype=object)
        if "fallback" in pt.column_names:
            fb = column(pt.column("fallback")).astype(bool)
            how = "panels.parquet fallback column"
        else:
            # gp_data.stages.tree: a name no rule matches is attached to its side root, "root/<side>"
            tp = pt.column("tree_path").to_pylist()
            fb = np.array([p.count("/") <= 1 for p in tp], dtype=bool)
            how = "tree_path is a bare side root"
        fig["fallback_panels"] = {"count": int(fb.sum()), "garments": len(set(pg[fb].tolist())),
                                  "names": dict(Counter(names[fb].tolist()).most_common(50)), "source": how,
                                  "examples": [[g, n] for g, n in zip(pg[fb][:50].tolist(), names[fb][:50].tolist())]}
        fig["near_bbox"] = _near_bbox(state, m, pt, config)
    fig["distributions"] = dist
    return fig


def _near_bbox(state: ValidationState, m: Manifest, pt, config: BuildConfig) -> dict:
    """Ok garments whose pattern comes within ``padding_cm`` of the per-side bbox.

    ``config.bbox`` holds per side (gp_data.stages.pack): the back layout is shifted in u by the side
    offset, so the back panels' u extent is taken after removing it.
    """
    out = {"margin_cm": float(config.padding_cm), "bbox": list(config.bbox), "count": 0, "garments": []}
    pbox = state.panel_box
    if pbox is None or len(pbox) != pt.num_rows:
        return out
    offset = config.side_offset_cm if config.side_offset_cm != 0 else default_side_offset(config)
    back = np.asarray([s == "back" for s in pt.column("side").to_pylist()], dtype=bool)
    box = pbox.copy()
    box[back, :2] -= offset
    gid = np.array([m.index.get(g, -1) for g in pt.column("garment").to_pylist()], dtype=np.int64)
    valid = (gid >= 0) & np.isfinite(box).all(axis=1)
    b = config.bbox
    # slack to each bbox side per panel; per garment the smallest
    slack = np.stack([box[:, 0] - b[0], b[1] - box[:, 1], box[:, 2] - b[2], b[3] - box[:, 3]], axis=1).min(axis=1)
    g_slack = np.full(m.n, np.inf)
    np.minimum.at(g_slack, gid[valid], slack[valid])
    near = np.flatnonzero((m.status == "ok") & (g_slack < config.padding_cm))
    order = near[np.argsort(g_slack[near], kind="stable")]
    out["count"] = len(near)
    out["garments"] = [{"garment": str(m.garment[i]), "slack_cm": float(g_slack[i])} for i in order[:100]]
    fin = g_slack[(m.status == "ok") & np.isfinite(g_slack)]
    out["slack_cm"] = distribution(fin)
    return out


