"""Benchmark ``gpdata validate``: seconds per 1,000 garments for each pass.

Usage::

    python benchmarks/validate.py DATASET [--sample N] [--repeat R] [--source-root DIR]
    python benchmarks/validate.py --build RAW_DIR --out DATASET      # build first (once)

Prints one JSON object: the integrity pass (every garment and shard: sha256, schema, run-length
check of the garment column, finite / boundary / panel checks, manifest counts and boxes) per
1,000 garments and per million particles, and the geometry + recovery sample per 1,000 sampled
garments, with the sources (exact outlines, re-ingested meshes) and without them (particle
alpha shapes). Best of ``--repeat`` runs (warm file cache), single process.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _best(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", nargs="?", help="a built data set")
    ap.add_argument("--build", help="build this raw folder into --out first")
    ap.add_argument("--out", help="output data set of --build")
    ap.add_argument("--sample", type=int, default=20, help="geometry sample size (0 = all ok garments)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--source-root", default=None)
    args = ap.parse_args(argv)

    from gp_data.analysis import validate

    ds = Path(args.dataset or args.out or "")
    if args.build:
        from gp_data.dataset.build import build_dataset

        if not args.out:
            ap.error("--build needs --out")
        build_dataset(args.build, args.out, progress=True, resume=True)
        ds = Path(args.out)
    if not (ds / "dataset.json").is_file():
        ap.error(f"{ds} is not a built data set")

    t_int, (checks, _, state) = _best(lambda: validate.check_integrity(ds), args.repeat)
    m = state.manifest
    n_garments = int(m.n)
    n_particles = int(m.n_particles[m.with_rows()].sum())
    assert all(c["ok"] for c in checks.values()), {k: c for k, c in checks.items() if not c["ok"]}
    t_fig, _ = _best(lambda: validate.content_figures(state), args.repeat)

    def geo(source_root):
        return validate.check_geometry(ds, state, sample=args.sample, seed=0, source_root=source_root)

    t_src, (g_src, r_src, _, per) = _best(lambda: geo(args.source_root), 1)
    by_kind: dict = {}
    for x in per:  # per-garment seconds by how the 3D side was checked (mesh re-ingest is the cost)
        by_kind.setdefault(str(x.get("surface")), []).append(x["seconds"])
    t_nos, (g_nos, _, _, _) = _best(lambda: geo(Path("/nonexistent-gp-data-sources")), 1)
    n_s = max(g_src["garments"], 1)
    out = {
        "dataset": str(ds),
        "garments": n_garments,
        "particles": n_particles,
        "shards": len(state.info["shards"]),
        "integrity_s": round(t_int, 4),
        "integrity_s_per_1000_garments": round(1000 * t_int / max(n_garments, 1), 4),
        "integrity_s_per_million_particles": round(1e6 * t_int / max(n_particles, 1), 4),
        "figures_s": round(t_fig, 4),
        "geometry_sample": g_src["garments"],
        "geometry_with_sources_s_per_1000_garments": round(1000 * t_src / n_s, 2),
        "geometry_with_sources_outlines": g_src["outlines"],
        "geometry_with_sources_surface": g_src["surface"],
        "geometry_with_sources_s_per_1000_garments_by_surface": {
            k: round(1000 * sum(v) / len(v), 2) for k, v in sorted(by_kind.items())},
        "geometry_particles_only_s_per_1000_garments": round(1000 * t_nos / max(g_nos["garments"], 1), 2),
        "recovery_panel_acc": r_src["panel_acc"],
        "recovery_panel_iou": r_src["panel_iou"],
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
