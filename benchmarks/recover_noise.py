"""Pattern recovery from particles: the paper's noise ablation, and speed.

    python benchmarks/recover_noise.py [FOLDER ...] [--every K] [--levels 0,0.01,0.02,0.05,0.1]
        [--mesher gc-boxmesh] [--out DIR]

For every garment folder (default: ../shared/data/gcd-specs and ../shared/data/garmentcode-sim), makes
clean particles with gp_data's pipeline, adds Gaussian noise to (u, v) with standard deviation
``level x E``, E = the larger side of the garment's packed (u, v) bounding box (the pattern extent),
and scores, against the exact packed panels of the spec (gp_data.pattern.metrics, packed frame):

* ``delaunay``: today's Delaunay baseline (boundary rule "outline"), Panel Acc and Panel IoU;
* ``paper``: the paper's literal rule (drop every all-boundary triangle), Panel Acc and Panel IoU;
* ``full``: the training-free full recovery (gp_data.pattern.vectorize): all four metrics.

Also prints the full recovery's time per garment and the export time (one core; this box is shared,
so they are upper bounds), and with ``--mesher`` runs GarmentCode's box mesher on the specs recovered
from clean particles of the garments whose original it meshes.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from pattern_common import garment_folders, mesh_pairs

from gp_data.errors import GarmentError
from gp_data.pattern.metrics import (
    frames_of,
    offset_frames,
    score_pattern,
    summarize_patterns,
)
from gp_data.pattern.recover import (
    RecoverConfig,
    recover_panels,
    score_recovery,
    summarize,
    truth_polygons,
)
from gp_data.pattern.tensor import write_specification
from gp_data.pattern.vectorize import recover_pattern
from gp_data.stages.particles import garment_particles


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="*")
    ap.add_argument("--every", type=int, default=1, help="every K-th garment (default all)")
    ap.add_argument("--levels", default="0,0.01,0.02,0.05,0.1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mesher", default=None, help="gc-boxmesh path: mesh the specs recovered from clean particles")
    ap.add_argument("--json", default=None, help="write the per-level figures as JSON here")
    ap.add_argument("--out", default=None, help="keep the specs recovered from clean particles in this folder "
                                                 "(default: a temporary folder, removed at the end)")
    a = ap.parse_args()
    folders = [Path(f) for f in a.folders] if a.folders else garment_folders()
    folders = folders[:: a.every]
    levels = [float(x) for x in a.levels.split(",")]
    rng = np.random.default_rng(a.seed)
    res = {lv: {"delaunay": [], "paper": [], "full": []} for lv in levels}
    t_rec, t_exp, n_rec, fails, worst, cpu = 0.0, 0.0, 0, {}, (0.0, ""), []
    tmp = None if a.out else tempfile.TemporaryDirectory(prefix="gp_recover_")  # removed when the run ends
    out_dir = Path(a.out) if a.out else Path(tmp.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    specs = []
    for f in folders:
        g, _, layout, parts = garment_particles(f)
        uv0 = parts.uv.astype(np.float64)
        xyz = parts.xyz.astype(np.float64)
        b = parts.boundary
        truth = truth_polygons(g.pattern, layout)
        tframes = frames_of(g.pattern, [pl.apply for pl in layout.placements])
        extent = float(np.ptp(uv0, axis=0).max())
        for lv in levels:
            uv = uv0 + rng.normal(0.0, lv * extent, uv0.shape) if lv > 0 else uv0
            res[lv]["delaunay"].append(score_recovery(recover_panels(uv, b), truth))
            res[lv]["paper"].append(score_recovery(recover_panels(uv, b, config=RecoverConfig(boundary_rule="paper")),
                                                   truth))
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                rp = recover_pattern(uv, xyz, b, name=g.name)
            except GarmentError as exc:
                fails[exc.category] = fails.get(exc.category, 0) + 1
                res[lv]["full"].append(score_pattern(frames_of(type(g.pattern)(g.name, (), ()), []), tframes))
                continue
            t1, c1 = time.perf_counter(), time.process_time()
            pframes = frames_of(rp.pattern, offset_frames(rp.offsets))
            res[lv]["full"].append(score_pattern(pframes, tframes))
            if lv == 0:
                t2, c2 = time.perf_counter(), time.process_time()
                specs.append((f, write_specification(rp.pattern, out_dir / f"{g.name}_specification.json")))
                cpu.append(c1 - c0 + time.process_time() - c2)  # recovery + export, CPU seconds
                t_exp += time.perf_counter() - t2
                t_rec += t1 - t0
                worst = max(worst, (time.perf_counter() - t2 + t1 - t0, f"{g.name}, {len(uv)} particles"))
                n_rec += 1
    table = {}
    print(f"{len(folders)} garments; noise sigma = level x the larger side of the packed (u, v) bounding box")
    print("level   delaunay acc/IoU   paper acc/IoU     full: Panel Acc  Edge Acc  Stitch Acc  Panel IoU")
    for lv in levels:
        d, p, fu = summarize(res[lv]["delaunay"]), summarize(res[lv]["paper"]), summarize_patterns(res[lv]["full"])
        table[lv] = {"delaunay": d, "paper": p, "full": fu}
        print(f"{lv:5.0%}   {d['panel_acc']:.4f} / {d['panel_iou']:.4f}    {p['panel_acc']:.4f} / {p['panel_iou']:.4f}"
              f"    {fu['panel_acc']:.4f}     {fu['edge_acc']:.4f}    {fu['stitch_acc']:.4f}      {fu['panel_iou']:.4f}")
    if fails:
        print("recovery errors:", fails)
    if n_rec:
        print(f"full recovery {1e3 * t_rec / n_rec:.0f} ms/garment, export {1e3 * t_exp / n_rec:.1f} ms/garment, "
              f"worst recovery + export {1e3 * worst[0]:.0f} ms ({worst[1]}) (clean particles, wall clock on the shared "
              f"box: upper bounds); CPU time recovery + export: median {1e3 * np.median(cpu):.0f} ms, worst "
              f"{1e3 * max(cpu):.0f} ms (run with OMP_NUM_THREADS=1 for one core)")
    if a.mesher and specs:
        print(mesh_pairs(a.mesher, [(f / f"{f.name}_specification.json", o) for f, o in specs], "recovered"))
    if a.json:
        Path(a.json).write_text(json.dumps({str(k): v for k, v in table.items()}, indent=1))


if __name__ == "__main__":
    main()
