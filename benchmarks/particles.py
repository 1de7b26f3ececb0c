"""Per-stage time and peak memory of the per-garment pipeline on real garments.

    python benchmarks/particles.py [FOLDER ...] [--repeat 3] [--json out.json]

FOLDER defaults to ../shared/data/garmentcode-sim and ../shared/data/garmentcode-box
(relative to the repository root); every garment folder below them is measured. Stages:
ingest (``ingest.load_garment``), remesh (``remesh.remesh_garment``), lift
(``lift.lift_samples``) and pack (``pack.pack_garment``, when gp_data/pack.py exists).

Times are the best of ``--repeat`` runs per stage, as CPU time of this process on one
core (BLAS / OpenMP thread pools are pinned to 1 thread before numpy loads), which is
robust to other load on a shared machine; wall-clock times are in the JSON rows. Peak memory is measured in a separate,
untimed run with :mod:`tracemalloc` (numpy reports its buffers to it): the peak of traced
allocations during each stage, in MiB. Garments that fail print their error category.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import importlib.util
import json
import resource
import sys
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.config import DEFAULT
from gp_data.dataset.io import write_text
from gp_data.errors import GarmentError
from gp_data.stages import ingest, lift, remesh

HAS_PACK = importlib.util.find_spec("gp_data.stages.pack") is not None
STAGES = ("ingest", "remesh", "lift") + (("pack",) if HAS_PACK else ())


def run_stages(folder: Path, config, on_stage=None):
    """Run every stage once; ``on_stage(name, fn)`` wraps each call. Returns the stage outputs."""
    wrap = on_stage or (lambda name, fn: fn())
    out = {}
    out["ingest"] = g = wrap("ingest", lambda: ingest.load_garment(folder, config))
    out["remesh"] = s = wrap("remesh", lambda: remesh.remesh_garment(g, config))
    out["lift"] = wrap("lift", lambda: lift.lift_with_report(g, s, config))
    if HAS_PACK:
        from gp_data.stages import pack

        out["pack"] = wrap("pack", lambda: pack.pack_garment(g.pattern, config))
    return out


def measure(folder: Path, config, repeat: int) -> dict:
    best = {k: float("inf") for k in STAGES}  # CPU seconds of this process
    wall = {k: float("inf") for k in STAGES}

    def timed(name, fn):
        t0, c0 = time.perf_counter(), time.process_time()
        r = fn()
        best[name] = min(best[name], time.process_time() - c0)
        wall[name] = min(wall[name], time.perf_counter() - t0)
        return r

    for _ in range(repeat):
        out = run_stages(folder, config, timed)
    peak = {}
    total = [0.0]

    def traced(name, fn):
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        r = fn()
        top = tracemalloc.get_traced_memory()[1]
        peak[name] = (top - base) / 2**20  # the stage's own transient + retained allocations
        total[0] = max(total[0], top / 2**20)  # everything alive since the garment started
        return r

    tracemalloc.start()
    try:
        run_stages(folder, config, traced)
    finally:
        tracemalloc.stop()
    total_peak = total[0]
    g, s = out["ingest"], out["remesh"]
    _, report = out["lift"]
    return {
        "garment": folder.name,
        "kind": g.source_kind,
        "panels": len(g.pattern.panels),
        "mesh_vertices": int(sum(m.local.shape[0] for m in g.meshes)) if g.meshes else 0,
        "particles": int(s.local.shape[0]),
        "boundary": int(s.boundary.sum()),
        "density_cm2": float(s.density_cm2),
        "snapped": report.n_snapped,
        "max_snap_cm": report.max_snap_cm,
        "ms": {k: 1000 * v for k, v in best.items()},
        "wall_ms": {k: 1000 * v for k, v in wall.items()},
        "total_ms": 1000 * sum(best.values()),
        "peak_mib": peak,
        "total_peak_mib": total_peak,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    shared = ROOT.parent / "shared" / "data"
    ap.add_argument("folders", nargs="*", type=Path,
                    default=[shared / "garmentcode-sim", shared / "garmentcode-box"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    args = ap.parse_args(argv)

    garments = [g for f in args.folders if f.is_dir() for g in ingest.find_garments(f)]
    if not garments:
        print("no garment folders found under", ", ".join(map(str, args.folders)), file=sys.stderr)
        return 1
    # Warm up imports (triangle, scipy.spatial, ...) so the first garment is not charged for them.
    try:
        run_stages(garments[0], DEFAULT)
    except GarmentError:
        pass

    cols = " ".join(f"{k + ' ms':>10}" for k in STAGES)
    print(f"{'garment':<16} {'kind':<5} {'mesh v':>7} {'parts':>6} {'d cm2':>6} {'snap':>5} {'snap cm':>7} "
          f"{cols} {'total ms':>9} {'peak MiB':>9}  per-stage peak MiB")
    rows = []
    for folder in garments:
        try:
            r = measure(folder, DEFAULT, args.repeat)
        except GarmentError as exc:
            print(f"{folder.name:<16} failed: {exc.category}: {exc.message}")
            rows.append({"garment": folder.name, "error": exc.to_dict()})
            continue
        rows.append(r)
        times = " ".join(f"{r['ms'][k]:>10.1f}" for k in STAGES)
        peaks = " ".join(f"{k}={r['peak_mib'][k]:.1f}" for k in STAGES)
        print(f"{r['garment']:<16} {r['kind']:<5} {r['mesh_vertices']:>7} {r['particles']:>6} "
              f"{r['density_cm2']:>6.2f} {r['snapped']:>5} {r['max_snap_cm']:>7.4f} {times} "
              f"{r['total_ms']:>9.1f} {r['total_peak_mib']:>9.1f}  {peaks}")
    ok = [r for r in rows if "error" not in r]
    if ok:
        for k in STAGES:
            v = sorted(r["ms"][k] for r in ok)
            print(f"{k:>8}: median {v[len(v) // 2]:.1f} ms, max {v[-1]:.1f} ms")
    print(f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    if args.json is not None:
        write_text(args.json, json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
