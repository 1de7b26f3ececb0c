"""Where ``gpdata eval`` puts real data: the check that its default convention is the paper's scale.

On a built data set (``--dataset``; default: ``../shared/data/gcd-specs`` built into a temporary
folder) the paper-convention metrics (gp_data.train.evaluate, 8,192 points, metres) of

1. the held-out split against itself (every garment's twin is in the other set: COV 100 %,
   MMD 0, 1-NNA 0 % — the identities);
2. the held-out split against a shuffled copy of itself (the garments in another order, each
   garment's particles permuted: the same figures, so nothing depends on order);
3. the held-out split against as many train-split garments (real against real: different
   garments of the same distribution, the floor a generator is compared with);
4. the same in the ``cm`` convention (MMD 10⁴ × larger, COV and 1-NNA equal).

Table 1 of the paper prints MMD ×10³ between 4.64 (GPF) and 8.90 for generators against the
test set; real-vs-real on the same scale must sit at or below that order of magnitude.

    python benchmarks/eval_scale.py [--dataset DS] [--max-sets 40]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=None)
    ap.add_argument("--max-sets", type=int, default=40, help="garments per side (seeded subset)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    from gp_data.train.evaluate import evaluate_sets, load_sets

    ds = a.dataset
    if ds is None:
        from gp_data.dataset.build import build_dataset

        ds = Path(tempfile.mkdtemp(prefix="gp_eval_")) / "ds"
        build_dataset(REPO.parent / "shared" / "data" / "gcd-specs", ds, jobs=1, progress=False)
    val = load_sets(ds, split="val", max_sets=a.max_sets, seed=a.seed)
    train = load_sets(ds, split="train", max_sets=len(val), seed=a.seed + 1)
    rng = np.random.default_rng(a.seed)
    shuffled = [(f"copy_{n}", p[rng.permutation(len(p))]) for n, p in (val[i] for i in rng.permutation(len(val)))]
    rows = [("val vs itself", val, val, "paper"), ("val vs shuffled copy", val, shuffled, "paper"),
            ("train vs val (real vs real)", train, val, "paper"), ("train vs val, cm", train, val, "cm")]
    print(f"{ds}: {len(val)} val garments, {len(train)} train garments; paper: 8192 points, metres", flush=True)
    for name, gen, ref, conv in rows:
        r = evaluate_sets(gen, ref, seed=a.seed, progress=False, pattern=False, convention=conv,
                          n_points=8192)
        mmd = f"MMD x10^3 {r['mmd_x1e3']:8.3f}" if conv == "paper" else f"MMD {r['mmd']:9.2f} cm^2"
        print(f"  {name:30s} COV {r['cov']:5.1f} %  {mmd}  1-NNA {r['one_nna']:5.1f} %  ({r['seconds']:.0f} s)",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
