"""Stitches of a recovered pattern (training-free recovery, step 3): which recovered edges are sewn together.

Two rules, chosen by the 3D side (docs/patterns.md):

* coincidence (a drape, or any 3D side where stitched edges meet): edge A is sewn to edge B when most of
  A's interior particles coincide in 3D with B's and vice versa;
* rigid placement (GarmentCode's box placement keeps panels apart, so nothing coincides): gp_data samples
  both edges of a stitch with the same number of segments, so edges are paired among those with equal
  segment counts and similar lengths, nearest placed midpoints first (a greedy global assignment).
"""
from __future__ import annotations

import numpy as np

from gp_data.pattern.loops import Loops


def coincidence_pairs(lp: Loops, v: np.ndarray, edge_of: np.ndarray, segments: np.ndarray,
                      pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """(s, 2) int64 edge pairs whose interior particles coincide in 3D (mutual majority, mutual best).

    v : (L,) bool loop vertices; edge_of : (L,) int64; segments : (e,) int64 segments per edge;
    pa, pb : seam pairs of loop positions (:func:`gp_data.pattern.loops.seam_pairs`)
    """
    n_e = len(segments)
    inner = ~v[pa] & ~v[pb]
    ea, eb = edge_of[pa[inner]], edge_of[pb[inner]]
    ok = (ea >= 0) & (eb >= 0) & (ea != eb)
    if not ok.any():
        return np.zeros((0, 2), np.int64)
    codes, cnt = np.unique(ea[ok] * n_e + eb[ok], return_counts=True)
    a, c = codes // n_e, codes % n_e
    good = cnt >= 0.5 * np.maximum(segments[a] - 1, 1)
    a, c, cnt = a[good], c[good], cnt[good]
    if len(a) == 0:
        return np.zeros((0, 2), np.int64)
    order = np.lexsort((c, -cnt, a))  # per edge: most votes first, then the lower partner id
    a, c = a[order], c[order]
    first = np.r_[True, a[1:] != a[:-1]]
    best = np.full(n_e, -1, dtype=np.int64)
    best[a[first]] = c[first]
    e = np.flatnonzero(best >= 0)
    mutual = e[(best[best[e]] == e) & (e < best[e])]
    return np.stack([mutual, best[mutual]], axis=1).astype(np.int64)


def rigid_pairs(segments: np.ndarray, lengths: np.ndarray, mid3: np.ndarray,
                max_length_ratio: float = 0.5) -> np.ndarray:
    """(s, 2) int64 edge pairs for a rigidly placed garment: among edges of equal segment counts and a
    relative length difference under ``max_length_ratio``, pairs are taken by increasing placed-midpoint
    distance x (1 + length difference), each edge in at most one stitch.

    segments : (e,) int64; lengths : (e,) float64 cm; mid3 : (e, 3) float64 cm, placed edge midpoints
    """
    a, c = np.triu_indices(len(segments), k=1)
    rel = np.abs(lengths[a] - lengths[c]) / np.maximum(np.maximum(lengths[a], lengths[c]), 1e-9)
    ok = (segments[a] == segments[c]) & (rel < max_length_ratio)
    a, c = a[ok], c[ok]
    cost = np.linalg.norm(mid3[a] - mid3[c], axis=1) * (1.0 + rel[ok])
    order = np.argsort(cost, kind="stable")
    used = np.zeros(len(segments), dtype=bool)
    out = []
    for i in order.tolist():  # greedy over candidate edge pairs (edges, not particles)
        x, y = a[i], c[i]
        if not (used[x] or used[y]):
            used[x] = used[y] = True
            out.append((x, y))
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def right_wrong(ends_a: np.ndarray, ends_b: np.ndarray, outward_a: bool, outward_b: bool) -> bool:
    """GarmentCode's ``right_wrong`` flag of a stitch from its edges' placed ends.

    ends_a, ends_b : (2, 3) float64 cm, (start, end) of each edge in 3D. GarmentCode joins a stitch's
    edges start-to-end unless it is flagged (start-to-start); the export may reverse either loop to
    restore GarmentCode's winding (``outward_*`` = :func:`gp_data.pattern.tensor.faces_outward`), which
    flips that edge. Measured against the true flags of the stitches recovered correctly: 163/176 agree
    on the 12 drapes, 278/285 on 15 gcd-specs; GarmentCode's box mesher meshes 11/12 recovered drapes with
    this sense (5/12 with the opposite one).
    """
    (sa, ea), (sb, eb) = ends_a, ends_b
    same = np.linalg.norm(sa - sb) + np.linalg.norm(ea - eb) < np.linalg.norm(sa - eb) + np.linalg.norm(ea - sb)
    return bool(same) ^ (not outward_a) ^ (not outward_b)
