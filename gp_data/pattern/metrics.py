"""Sewing-pattern metrics (the seed paper's "Sewing Pattern Metrics", after AIpparel): Panel Acc, Edge Acc,
Stitch Acc, Panel IoU.

Both patterns are given in one common 2D frame per panel (for particles: the packed (u, v) frame, the
truth placed with its packing). Exact definitions, per garment:

* panels are matched one-to-one by a Hungarian assignment maximising IoU (pairs of IoU 0 are not matched);
  in pose-free (canonical) frames the cost adds 0.5 x the distance of the panels' placed 3D centroids / the
  garment's size, and each predicted panel may be mirrored in x and/or y (whichever overlaps best);
* **Panel Acc** = 1 if the predicted panel count equals the true one, else 0;
* **Panel IoU** = sum of the matched IoUs / max(#predicted, #true) (an unmatched panel counts 0);
* **Edge Acc** = share of matched panel pairs whose edge counts are equal;
* **Stitch Acc** = share of true stitches recovered: within each matched panel pair, edges are matched
  one-to-one by a Hungarian assignment on the distance between edge midpoints (in pose-free frames plus
  the distance of their placed 3D midpoints, over the four mirrorings); a true stitch (a, b) is
  recovered when both of its edges are matched and the prediction stitches their matches together.

Over a set of garments each metric is the mean over garments, except Edge Acc and Stitch Acc, which
are pooled (matched panel pairs / true stitches of all garments), as the paper's percentages are.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import shapely
from scipy.optimize import linear_sum_assignment
from tqdm import tqdm

from gp_data.errors import GarmentError, GPDataError
from gp_data.pattern.curves import edge_points, panel_outline
from gp_data.pattern.recover import iou_matrix
from gp_data.pattern.spec import load_pattern
from gp_data.pattern.table import read_patterns
from gp_data.pattern.tensor import decode_pattern
from gp_data.pattern.vectorize import read_source, recover_pattern
from gp_data.records import Pattern


@dataclass(frozen=True)
class PanelFrames:
    """A pattern's panels in the common frame.

    polygons : list of shapely Polygon, one per panel
    midpoints : list of (e, 2) float64 cm, each edge's midpoint, in edge order
    stitches : set of frozenset({(panel, edge), (panel, edge)})
    centers : (k, 3) float64 cm, each panel's placed 3D outline centroid (tells congruent panels apart)
    """
    polygons: list
    midpoints: list
    stitches: set
    centers: np.ndarray | None = None
    midpoints3d: list | None = None


def frames_of(pattern: Pattern, to_common, max_segment_cm: float = 0.25) -> PanelFrames:
    """Place a pattern's panels in the common frame.

    to_common : list (one per panel) of functions (k, 2) panel-local cm -> (k, 2) common-frame cm
    """
    polys, mids, centers, mids3 = [], [], [], []
    for panel, f in zip(pattern.panels, to_common):
        pts, _ = panel_outline(panel, max_segment_cm)
        centers.append(panel.place(pts).mean(axis=0))
        polys.append(shapely.make_valid(shapely.Polygon(f(pts))) if len(pts) >= 3 else shapely.Polygon())
        m = np.vstack([edge_points(panel, k, [0.5]) for k in range(len(panel.edges))])
        mids.append(np.asarray(f(m)))
        mids3.append(panel.place(m))
    idx = {p.name: i for i, p in enumerate(pattern.panels)}
    st = {frozenset([(idx[s.panel_a], s.edge_a), (idx[s.panel_b], s.edge_b)]) for s in pattern.stitches}
    return PanelFrames(polys, mids, st, np.asarray(centers, dtype=np.float64).reshape(-1, 3), mids3)


_FLIPS = ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))


def score_pattern(pred: PanelFrames, true: PanelFrames, flips: bool = False) -> dict:
    """The four metrics of one garment (see the module docstring) plus their counts.

    flips : also try each predicted panel mirrored in x and/or y about the frame origin, keeping
        the best (for canonical frames, whose axis signs are ambiguous for symmetric panels)
    """
    flip_set = _FLIPS if flips else _FLIPS[:1]
    ious = [iou_matrix([shapely.transform(g, lambda x, f=f: x * np.asarray(f)) for g in pred.polygons],
                       true.polygons) for f in flip_set]
    iou = np.max(ious, axis=0) if ious else np.zeros((0, 0))
    best_flip = np.argmax(ious, axis=0) if ious else np.zeros((0, 0), int)
    pairs = []
    if iou.size:
        cost = -iou
        if flips and pred.centers is not None and true.centers is not None and len(true.centers):
            # pose-free frames cannot tell congruent panels apart (left/right, front/back): the 3D
            # placement does; half an IoU point per garment-size of distance
            scale = max(float(np.ptp(true.centers, axis=0).max()), 1.0)
            cost = cost + 0.5 * np.linalg.norm(pred.centers[:, None] - true.centers[None], axis=2) / scale
        r, c = linear_sum_assignment(cost)
        pairs = [(int(a), int(b)) for a, b in zip(r, c) if iou[a, b] > 0]
    n_pred, n_true = len(pred.polygons), len(true.polygons)
    edge_ok = sum(len(pred.midpoints[a]) == len(true.midpoints[b]) for a, b in pairs)
    # edge matching inside matched panels
    emap = {}
    for a, b in pairs:
        if flips and pred.midpoints3d is not None and true.midpoints3d is not None:
            # symmetric panels overlap equally well mirrored: pick the mirroring whose edges also
            # agree in 3D (the edges' placed midpoints)
            d3 = np.linalg.norm(true.midpoints3d[b][:, None] - pred.midpoints3d[a][None], axis=2)
            best = None
            for f in flip_set:
                d = np.linalg.norm(true.midpoints[b][:, None] - (pred.midpoints[a] * np.asarray(f))[None], axis=2) + d3
                r, c = linear_sum_assignment(d)
                if best is None or d[r, c].sum() < best[0]:
                    best = (d[r, c].sum(), r, c)
            _, r, c = best
        else:
            f = np.asarray(flip_set[int(best_flip[a, b])])
            d = np.linalg.norm(true.midpoints[b][:, None] - (pred.midpoints[a] * f)[None], axis=2)
            r, c = linear_sum_assignment(d)
        for i, j in zip(r, c):
            emap[(b, int(i))] = (a, int(j))
    hit = 0
    for st in true.stitches:
        x, y = tuple(st) if len(st) == 2 else (next(iter(st)),) * 2
        if x in emap and y in emap and frozenset([emap[x], emap[y]]) in pred.stitches:
            hit += 1
    return {
        "panel_acc": float(n_pred == n_true),
        "panel_iou": float(sum(iou[a, b] for a, b in pairs) / max(n_pred, n_true, 1)),
        "edge_acc": edge_ok / len(pairs) if pairs else 0.0,
        "stitch_acc": hit / len(true.stitches) if true.stitches else float("nan"),
        "n_pred": n_pred, "n_true": n_true, "matched": len(pairs), "edges_ok": int(edge_ok),
        "stitches_true": len(true.stitches), "stitches_hit": hit, "stitches_pred": len(pred.stitches),
    }


def summarize_patterns(scores: list[dict]) -> dict:
    """Means over garments (Panel Acc, Panel IoU) and pooled shares (Edge Acc, Stitch Acc)."""
    n = len(scores)
    if n == 0:
        return {"garments": 0, "panel_acc": float("nan"), "edge_acc": float("nan"),
                "stitch_acc": float("nan"), "panel_iou": float("nan")}
    matched = sum(s["matched"] for s in scores)
    st = sum(s["stitches_true"] for s in scores)
    return {
        "garments": n,
        "panel_acc": float(np.mean([s["panel_acc"] for s in scores])),
        "edge_acc": sum(s["edges_ok"] for s in scores) / matched if matched else float("nan"),
        "stitch_acc": sum(s["stitches_hit"] for s in scores) / st if st else float("nan"),
        "panel_iou": float(np.mean([s["panel_iou"] for s in scores])),
    }


def _shifted(offset: np.ndarray):
    off = np.asarray(offset, dtype=np.float64)
    return lambda x: np.asarray(x, dtype=np.float64) + off


def offset_frames(offsets) -> list:
    """Frames of a recovered pattern in its packed (u, v) frame: local + offsets[k] (see vectorize.RecoveredPattern)."""
    return [_shifted(o) for o in offsets]


def canonical_frame(panel, max_segment_cm: float = 0.5):
    """A function panel-local (k, 2) cm -> a pose-free frame: the outline's centroid at the origin, its
    principal axes along x and y, each axis pointing to the side of positive third moment (so congruent
    panels, mirrored or not, land on each other). For patterns without a shared layout."""
    pts, _ = panel_outline(panel, max_segment_cm)
    seg = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
    w = seg / seg.sum()
    c = w @ pts
    q = pts - c
    cov = (q * w[:, None]).T @ q
    _, vec = np.linalg.eigh(cov)
    axes = vec[:, ::-1].T  # major axis first
    proj = q @ axes.T
    sign = np.where((w[:, None] * proj**3).sum(axis=0) < 0, -1.0, 1.0)
    axes = axes * sign[:, None]
    return lambda x: (np.asarray(x, dtype=np.float64) - c) @ axes.T


def score_patterns(pred: Pattern, true: Pattern) -> dict:
    """The four metrics of two patterns of one garment that share no layout (each panel in its canonical frame)."""
    fp = frames_of(pred, [canonical_frame(p) for p in pred.panels])
    ft = frames_of(true, [canonical_frame(p) for p in true.panels])
    return score_pattern(fp, ft, flips=True)


def _patterns_of(source, recover: bool, progress: bool = False) -> dict:
    """garment id -> Pattern: spec files (a folder of ``*_specification.json`` or one file), a data set's
    stored pattern tensors, or (``recover``) patterns recovered from a particle source."""
    src = Path(source)
    specs = sorted(src.rglob("*_specification.json")) if src.is_dir() else ([src] if src.suffix == ".json" else [])
    if specs:
        out = {}
        for f in specs:
            p = load_pattern(f)
            out[p.name] = p
        return out
    if not recover:
        d = read_patterns(src)
        return {g: decode_pattern(t, name=g, panel_names=n) for g, t, n in zip(d["garment"], d["tensor"],
                                                                            d["panel_names"])}

    if src.is_dir() and (src / "dataset.json").is_file():
        t = pq.read_table(src / "garments.parquet", columns=["garment", "status"])
        names = [g for g, s in zip(t.column("garment").to_pylist(), t.column("status").to_pylist()) if s == "ok"]
    else:
        path = src / "particles.parquet" if src.is_dir() else src
        try:
            col = pq.read_table(path, columns=["garment"]).column("garment").to_pylist()
        except (OSError, KeyError) as exc:
            raise GPDataError(f"{path}: not a particle file with a garment column ({exc})") from None
        names = list(dict.fromkeys(col))
    out = {}

    for g in tqdm(names, desc="recover", disable=not progress):
        _, a = read_source(src, g)
        try:
            out[g] = recover_pattern(a["uv"], a["xyz"], a["boundary"], name=g).pattern
        except GarmentError:
            out[g] = Pattern(g, (), ())  # nothing recovered: scores 0
    return out


def evaluate_patterns(generated, reference, progress: bool = False) -> dict:
    """``gpdata eval --patterns``: Panel Acc, Edge Acc, Stitch Acc, Panel IoU of generated patterns.

    generated : spec files (folder or file), or particles (a data set, a particle file) whose patterns
        are recovered training-free (:mod:`gp_data.pattern.vectorize`)
    reference : spec files, or a data set with pattern tables
    Garments are paired by id (spec ``<id>_specification.json``); every reference garment without a
    generated pattern counts as all wrong.

    Returns :func:`summarize_patterns` plus ``missing`` (reference garments without a generated one).
    """
    gen = _patterns_of(generated, recover=True, progress=progress)
    ref = _patterns_of(reference, recover=False)
    scores, missing = [], []
    for g, truth in ref.items():
        pred = gen.get(g)
        if pred is None:
            missing.append(g)
            pred = Pattern(g, (), ())
        scores.append(score_patterns(pred, truth))
    out = summarize_patterns(scores)
    out["missing"] = len(missing)
    return out
