"""Which cue identifies a stitch partner on a rigid placement? Measured on the TRUE patterns.

    python benchmarks/rigid_stitch_cues.py [FOLDER ...] [--every K] [--spacing H]

GarmentCode's box placement (the pattern-only gcd-specs) keeps panels apart: stitched edges do not coincide
in 3D. For every stitched edge of every garment (default: all of ../shared/data/gcd-specs) this scores cues
between its placed polyline and every other edge's, and prints

* ``best``: the share of stitched edges whose true partner is the cheapest candidate (over all other edges;
  ``=seg``: among the edges of equal segment count only, as gp_data samples both sides of a seam with the
  same count, :func:`gp_data.stages.remesh.edge_segment_counts`);
* ``greedy`` / ``lsa``: the share of true stitches recovered by a one-to-one assignment over the candidate
  pairs of equal segment count (greedy by increasing cost, or scipy's ``linear_sum_assignment`` on the
  symmetric cost matrix, pairs kept where the assignment is mutual), and the share of assigned pairs that
  are true stitches (precision; unstitched edges are paired too unless a cost cap leaves them out);
* ``rule``: :func:`gp_data.pattern.seams.rigid_pairs` itself (the recovery's rule: the ``z*`` cue, darts only
  between adjacent edges of one panel, the assignment then a greedy fill) in the ``lsa`` columns; ``valid``:
  also passing over pairs GarmentCode's mesher would refuse (the edges' end vertices, as the recovery does).

The placed polylines are the spec's edges sampled at K equal arc-length points and placed rigidly
(``Panel.place``: R (x, y, 0) + T), which is exactly where gp_data's build puts a pattern-only garment's
boundary particles. Cues (a, b = the two edges, p_i their K aligned points, best of both orientations):

* ``mid3``: placed-midpoint distance (the rule in ``seams.rigid_pairs`` before this benchmark);
* ``midxy``: the same with z dropped (front and back panels differ mostly in z);
* ``pts3`` / ``ptsxy``: mean distance of aligned points, in 3D / with z dropped;
* ``ends3``: mean distance of the aligned end points;
* ``z*L``: ``pts3`` with z scaled by L (L = 1 is ``pts3``);
* ``plane``: ``pts3`` after projecting each point difference onto the plane of a's panel and onto b's, mean of
  the two (drops the offset along the panel normals: the axis along which parallel panels are separated);
* ``xlen``: any cue x (1 + relative length difference).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from pattern_common import SHARED
from scipy.optimize import linear_sum_assignment

from gp_data.config import DEFAULT
from gp_data.pattern.seams import loop_adjacency, pattern_edges, rigid_pairs
from gp_data.pattern.spec import load_pattern
from gp_data.stages.remesh import spacing_for_density

K = 9  # aligned sample points per edge


def edge_table(pattern, spacing: float):
    """Per edge of the garment (:func:`gp_data.pattern.seams.pattern_edges`): placed samples (e, K, 3) cm,
    lengths (e,) cm, segment counts (e,), panel index (e,), panel unit normals (e, 3), outward in-plane unit
    normals (e, 3), the true partner sets (list of sets) and each edge's end vertex ids (e, 2)."""
    seg, lens, pts, out, panel, stitched, ends = pattern_edges(pattern, spacing, K)
    normal = np.array([pattern.panels[j].rotation_matrix[:, 2] for j in panel.tolist()]).reshape(-1, 3)
    partners = [set() for _ in lens]
    for a, b in stitched.tolist():
        partners[a].add(b)
        partners[b].add(a)
    return pts, lens, seg, panel, normal, out, partners, ends


def cue_matrices(pts, lens, normal) -> dict:
    """{cue name: (e, e) float64 cost}: every cue of the module docstring (e is tens of edges per garment)."""
    fwd = pts[:, None] - pts[None]  # (e, e, K, 3): a's point i vs b's point i
    rev = pts[:, None] - pts[None][:, :, ::-1]  # ... vs b's point K-1-i
    best = lambda f: np.minimum(f(fwd), f(rev))
    xy = lambda d: d[..., :2]
    mid = K // 2
    na = normal[:, None, None, :]  # (e, 1, 1, 3)
    nb = normal[None, :, None, :]

    def plane(d):
        pa = d - (d * na).sum(-1, keepdims=True) * na
        pb = d - (d * nb).sum(-1, keepdims=True) * nb
        return 0.5 * (np.linalg.norm(pa, axis=-1) + np.linalg.norm(pb, axis=-1)).mean(-1)

    rel = np.abs(lens[:, None] - lens[None]) / np.maximum(np.maximum(lens[:, None], lens[None]), 1e-9)
    out = {
        "mid3": np.linalg.norm(fwd[:, :, mid], axis=-1),
        "midxy": np.linalg.norm(xy(fwd[:, :, mid]), axis=-1),
        "pts3": best(lambda d: np.linalg.norm(d, axis=-1).mean(-1)),
        "ptsxy": best(lambda d: np.linalg.norm(xy(d), axis=-1).mean(-1)),
        "ends3": best(lambda d: 0.5 * (np.linalg.norm(d[:, :, 0], axis=-1) + np.linalg.norm(d[:, :, -1], axis=-1))),
        "plane": best(plane),
    }
    for lam in (0.1, 0.2, 0.3, 0.5):
        w = np.array([1.0, 1.0, lam])
        out[f"z*{lam}"] = best(lambda d: np.linalg.norm(d * w, axis=-1).mean(-1))
    for k in list(out):
        out[k + " xlen"] = out[k] * (1.0 + rel)
    return out


def assign(cost: np.ndarray, allowed: np.ndarray, how: str, cap: float = np.inf) -> set:
    """One-to-one edge pairs {(a, b), a < b} over the allowed candidate pairs with cost under ``cap``."""
    ok = np.triu(allowed & (cost < cap), k=1)
    if how == "greedy":
        a, b = np.nonzero(ok)
        used, out = set(), set()
        for i in np.argsort(cost[a, b], kind="stable").tolist():
            x, y = int(a[i]), int(b[i])
            if x not in used and y not in used:
                used |= {x, y}
                out.add((x, y))
        return out
    big = 1e9
    sym = ok | ok.T
    c = np.where(sym, cost, big)
    np.fill_diagonal(c, cap if np.isfinite(cap) else big / 2)  # assigning an edge to itself = unmatched
    r, s = linear_sum_assignment(c)
    return {(int(x), int(y)) for x, y in zip(r, s) if x < y and s[y] == x and sym[x, y]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="*")
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--spacing", type=float, default=spacing_for_density(DEFAULT.density_cm2),
                    help="particle spacing h (cm) that sets the segment counts (default: the build's)")
    a = ap.parse_args()
    folders = [Path(f) for f in a.folders] if a.folders else sorted(p for p in (SHARED / "gcd-specs").iterdir()
                                                                   if p.is_dir())
    folders = folders[:: a.every]
    t0 = time.perf_counter()
    hits: dict = {}
    n_edges = n_stitch = 0
    for f in folders:
        pat = load_pattern(f / f"{f.name}_specification.json")
        pts, lens, seg, panel, normal, outward, partners, ends = edge_table(pat, a.spacing)
        e = len(lens)
        eq = seg[:, None] == seg[None]
        not_self = ~np.eye(e, dtype=bool)
        true = {(min(x, y), max(x, y)) for x in range(e) for y in partners[x]}
        stitched = [x for x in range(e) if partners[x]]
        n_edges += len(stitched)
        n_stitch += len(true)
        for name, cost in cue_matrices(pts, lens, normal).items():
            h = hits.setdefault(name, np.zeros(6))
            for x in stitched:
                for col, mask in ((0, not_self[x]), (1, not_self[x] & eq[x])):
                    c = np.where(mask, cost[x], np.inf)
                    h[col] += int(np.argmin(c)) in partners[x]
            for col, how in ((2, "greedy"), (4, "lsa")):
                got = assign(cost, eq & not_self, how)
                h[col] += len(got & true)
                h[col + 1] += len(got)
        for name, z, v in (("rule, z*1", 1.0, None), ("rule, z*0.3", 0.3, None), ("rule, valid", 0.3, ends)):
            h = hits.setdefault(name, np.full(6, np.nan))  # seams.rigid_pairs itself
            got = rigid_pairs(seg, lens, pts, outward, panel, loop_adjacency(panel), z, ends=v)[0]
            got = {tuple(p) for p in got.tolist()}
            h[4:] = np.nan_to_num(h[4:]) + [len(got & true), len(got)]
    print(f"{len(folders)} garments, {n_edges} stitched edges, {n_stitch} stitches "
          f"(spacing {a.spacing:.3f} cm, {time.perf_counter() - t0:.1f} s)")
    print(f"{'cue':14s} {'best':>7s} {'best =seg':>10s} {'greedy':>8s} {'(prec)':>7s} {'lsa':>7s} {'(prec)':>7s}")
    for name, h in hits.items():
        print(f"{name:14s} {h[0] / n_edges:7.3f} {h[1] / n_edges:10.3f} {h[2] / n_stitch:8.3f} "
              f"{h[2] / max(h[3], 1):7.3f} {h[4] / n_stitch:7.3f} {h[4] / max(h[5], 1):7.3f}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
