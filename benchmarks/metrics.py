"""Timing of the generation metrics on real garment point sets (tests/data/sim draped vertices).

    python benchmarks/metrics.py [--pairs 50] [--points 2048] [--workers 1]

Prints seconds for one Chamfer distance at 2,048 and 8,192 points per set (the paper samples
8,192), for the 50 x 50 pairwise Chamfer matrix (plus the two 50 x 50 self matrices that 1-NNA
needs), and for EMD (exact and Sinkhorn) at a few sizes.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.analysis import metrics as M


def garment_vertices() -> list[np.ndarray]:
    """Welded draped vertices (cm) of the shipped draped garments."""
    out = []
    for folder in sorted((ROOT / "tests" / "data" / "sim").iterdir()):
        obj = folder / f"{folder.name}_sim.obj"
        if obj.is_file():
            with open(obj) as f:
                rows = [ln.split()[1:4] for ln in f if ln.startswith("v ")]
            out.append(np.asarray(rows, dtype=np.float64))
    return out


def timed(fn, *args, repeat=3, **kw):
    """(best wall seconds over ``repeat`` calls, the last value) of ``fn(*args, **kw)``."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        val = fn(*args, **kw)
        best = min(best, time.perf_counter() - t)
    return best, val


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=50, help="sets per side of the pairwise matrix")
    ap.add_argument("--points", type=int, default=2048, help="points per set in the pairwise matrix")
    ap.add_argument("--workers", type=int, default=1, help="cKDTree query threads (-1: all)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    verts = garment_vertices()
    print(f"{len(verts)} garments, {[len(v) for v in verts]} welded vertices; workers={args.workers}")

    for n in (2048, 8192):
        a, b = M.resample(verts[0], n, rng), M.resample(verts[-1], n, rng)
        t, cd = timed(M.chamfer, a, b, workers=args.workers)
        print(f"chamfer  {n:5d} x {n:5d} points: {t * 1e3:8.2f} ms   (CD = {cd:.3f} cm^2)")

    k, n = args.pairs, args.points
    gen = [M.resample(verts[i % len(verts)], n, rng) for i in range(k)]
    ref = [M.resample(verts[(i + 1) % len(verts)], n, rng) for i in range(k)]
    t0 = time.perf_counter()
    d_gr = M.pairwise_chamfer(gen, ref, workers=args.workers)
    t1 = time.perf_counter()
    d_gg = M.pairwise_chamfer(gen, workers=args.workers)
    d_rr = M.pairwise_chamfer(ref, workers=args.workers)
    t2 = time.perf_counter()
    print(f"pairwise {k} x {k} sets of {n} points: {t1 - t0:8.2f} s  ({(t1 - t0) / (k * k) * 1e3:.2f} ms/pair); "
          f"two self matrices (upper triangles): {t2 - t1:.2f} s")
    print(f"  COV {M.coverage(d_gr):.1f} %  MMD {M.mmd(d_gr):.3f} cm^2  1-NNA {M.one_nna(d_gr, d_gg, d_rr):.1f} %")

    for n in (256, 1024):
        a, b = M.resample(verts[0], n, rng), M.resample(verts[-1], n, rng)
        te, ex = timed(M.emd_exact, a, b, repeat=1)
        ts, (sk, info) = timed(M.emd_sinkhorn, a, b, return_info=True, repeat=1)
        print(f"emd {n:5d}: exact {ex:.3f} cm in {te:.2f} s; sinkhorn {sk:.3f} cm ({(sk / ex - 1) * 100:+.2f} %) "
              f"in {ts:.2f} s, {info['iterations']} iterations")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
