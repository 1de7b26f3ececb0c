"""``validate_dataset``: check a built data set and describe it (JSON report, optional HTML).

Passes, cheapest first, one module each:

1. **Integrity** (:mod:`.integrity`, every garment, every shard): files, hashes, schemas, every
   row accounted for, finite values, splits, statistics. Its :class:`~.common.ValidationState`
   feeds the other passes.
2. **Patterns** (:mod:`.patterns`): the pattern tables.
3. **Content figures** (:mod:`.figures`): distributions from the manifest tables.
4. **Geometry and recovery** (:mod:`.geometry_checks`) on a seeded sample of ok garments.

The report's ``ok`` is True iff no integrity check failed (the CLI's exit code); geometry
and recovery problems are listed in ``failures`` and in the HTML report but do not make a
data set invalid on their own.
"""
from __future__ import annotations

import json
import math
import time

import numpy as np

from gp_data.analysis.report import write_html
from gp_data.analysis.validate.common import READ_ERRORS, ValidationState
from gp_data.analysis.validate.figures import content_figures
from gp_data.analysis.validate.geometry_checks import (
    alpha_region,
    check_geometry,
    garment_geometry,
    read_particles,
)
from gp_data.analysis.validate.integrity import check_integrity
from gp_data.analysis.validate.patterns import check_patterns
from gp_data.dataset.io import write_bytes
from gp_data.dataset.storage import local_dataset
from gp_data.errors import GPDataError

__all__ = ["READ_ERRORS", "ValidationState", "alpha_region", "check_geometry", "check_integrity", "content_figures",
           "garment_geometry", "read_particles", "validate_dataset"]


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None  # strict JSON has no NaN/inf
    return obj


def _worst(per: list[dict], k: int) -> list[int]:
    """Positions in ``per`` of the k worst garments: most problems first, then lowest IoU."""
    def key(j):
        x = per[j]
        r = x.get("recovery") or {}
        iou = r.get("iou_mean", -1.0) if "error" not in r else -1.0
        return (-len(x.get("problems") or []), iou if iou is not None else -1.0, x["garment"])

    return sorted(range(len(per)), key=key)[:k]


def validate_dataset(dataset_dir, sample: int = 20, seed: int = 0, html=None, json_path=None, source_root=None,
                     progress: bool = True, thumbnails: int = 8) -> dict:
    """Validate a built data set; optionally write the JSON and the self-contained HTML report.

    Parameters
    ----------
    dataset_dir : data-set folder (holding dataset.json)
    sample : garments for the geometry and recovery checks (seeded; 0 = every ok garment)
    seed : seed of the sample
    html : path of the HTML report to write, or None
    json_path : path of the JSON report to write, or None
    source_root : input root holding the garments' source folders; None = dataset.json's
        ``input_root`` (sources are optional: without them the geometry checks use the
        particles only and the surface check is skipped)
    progress : tqdm bars on stderr
    thumbnails : garments shown per thumbnail grid (random and worst) in the HTML report

    Returns
    -------
    dict ``{"ok", "dataset", "integrity", "figures", "geometry", "recovery", "failures",
    "timings", "garments"}``; ``ok`` is True iff every integrity check passed.
    """
    root = local_dataset(dataset_dir)  # a URL: a verified local copy (gp_data.dataset.storage)
    t0 = time.perf_counter()
    checks, failures, state = check_integrity(root, progress=progress)
    check_patterns(root, state, checks, failures, sample=sample, seed=seed)
    t_int = time.perf_counter() - t0
    figures = content_figures(state)
    t1 = time.perf_counter()
    geom, recovery, gfail, per = check_geometry(root, state, sample=sample, seed=seed, source_root=source_root,
                                                progress=progress)
    t_geo = time.perf_counter() - t1
    ok = all(c["ok"] for c in checks.values())
    m = state.manifest
    build_failures = []
    if m is not None:
        msg = m.table.column("message").to_pylist()
        cat = m.table.column("category").to_pylist()
        for i in np.flatnonzero(m.status != "ok").tolist():
            build_failures.append({"garment": str(m.garment[i]), "status": str(m.status[i]), "category": cat[i],
                                   "message": msg[i]})
    figures["build_failures"] = build_failures
    report = {
        "ok": bool(ok),
        "dataset": str(root.resolve()),
        "integrity": checks,
        "figures": figures,
        "geometry": geom,
        "recovery": recovery,
        "failures": failures + gfail,
        "garments": [{k: v for k, v in x.items()} for x in per],
        "timings": {"integrity_s": t_int, "geometry_s": t_geo,
                    "garments": int(m.n) if m is not None else 0},
    }
    report = _jsonable(report)
    if json_path is not None:
        write_bytes(json_path, (json.dumps(report, indent=1, allow_nan=False) + "\n").encode())
    if html is not None:
        # the sample is random already, but sample=0 is every garment in manifest order: draw again
        rng = np.random.default_rng(seed)
        rand = sorted(rng.choice(len(per), size=min(thumbnails, len(per)), replace=False).tolist()) if per else []
        shows = {"random": rand, "worst": _worst(per, thumbnails)}
        files: dict = {}
        panels = {}
        for tag, pos in shows.items():
            panels[tag] = []
            for j in pos:
                i = per[j]["index"]
                try:
                    parts = read_particles(root, m, i, files)
                except READ_ERRORS + (GPDataError,):  # already reported by the geometry pass
                    parts = None
                if parts is not None:
                    panels[tag].append((per[j], parts))
        write_html(report, html, panels)
    return report

