"""Per-garment cost of a build: in-process median, first call in a fresh process, per-stage split, build rate.

    python benchmarks/per_garment.py [FOLDER ...] [--repeat 3] [--fresh 3] [--build RAW --jobs 2] [--json OUT]

FOLDER defaults to ../shared/data/garmentcode-sim. Figures:

- ``garment``: CPU time of one garment's whole worker task (:func:`gp_data.dataset.build.garment_task`:
  ingest, remesh, lift, pack, checks, captions, pattern tensor), best of ``--repeat``, then the
  median and max over the garments (CPU time of this process, BLAS pinned to one thread: robust
  to other load on a shared machine).
- ``stages``: the per-stage split of :mod:`benchmarks.particles` (ingest, remesh, lift, pack).
- ``fresh``: wall time of ``python -c`` importing gp_data's build module and processing the
  first garment, minus an empty interpreter's start (best of ``--fresh`` runs).
- ``--build RAW``: ``build_dataset(RAW, tmp, jobs=--jobs)``: garments/s of the processing phase
  and overall, bytes per particle, peak RSS per worker.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset, discover, garment_task


def garment_times(folders: list[Path], repeat: int) -> dict:
    out = {}
    for f in folders:
        best = float("inf")
        for _ in range(repeat):
            c0 = time.process_time()
            garment_task(f.name, f.name, str(f.parent), DEFAULT)
            best = min(best, time.process_time() - c0)
        out[f.name] = best * 1e3
    return out


def fresh_call(folder: Path, runs: int) -> dict:
    code = ("import time; t0 = time.perf_counter()\n"
            "from gp_data.dataset.build import garment_task; from gp_data.config import DEFAULT\n"
            "t1 = time.perf_counter(); c1 = time.process_time()\n"
            f"garment_task({folder.name!r}, {folder.name!r}, {str(folder.parent)!r}, DEFAULT)\n"
            "t2 = time.perf_counter(); print(t1 - t0, t2 - t1, c1, time.process_time())")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    best = {"import_ms": float("inf"), "first_garment_ms": float("inf"), "total_ms": float("inf"),
            "import_cpu_ms": float("inf"), "first_garment_cpu_ms": float("inf")}
    for _ in range(runs):
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        imp, first, c1, c2 = map(float, r.stdout.split())
        best["import_cpu_ms"] = min(best["import_cpu_ms"], c1 * 1e3)  # includes the interpreter's start
        best["first_garment_cpu_ms"] = min(best["first_garment_cpu_ms"], (c2 - c1) * 1e3)
        best["import_ms"] = min(best["import_ms"], imp * 1e3)
        best["first_garment_ms"] = min(best["first_garment_ms"], first * 1e3)
        best["total_ms"] = min(best["total_ms"], (imp + first) * 1e3)
    return best


def build_rate(raw: Path, jobs: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        s = build_dataset(raw, Path(tmp) / "ds", jobs=jobs, progress=False)
    return {"garments": s.garments, "jobs": jobs, "process_s": round(s.process_seconds, 2),
            "wall_s": round(s.seconds, 2), "garments_per_s": round(s.garments_per_s, 1),
            "garments_per_s_overall": round(s.garments / s.seconds, 1), "particles": s.particles,
            "bytes": s.bytes, "bytes_per_particle": round(s.bytes_per_particle, 2),
            "worker_peak_rss_mb": sorted(round(v) for v in s.worker_peak_rss_mb.values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fresh", type=int, default=3)
    ap.add_argument("--build", type=Path, default=None, help="also build this input root")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-stages", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    roots = a.folders or [ROOT.parent / "shared" / "data" / "garmentcode-sim"]
    folders = [f for r in roots for f in discover(r)]
    res: dict = {}
    if folders:
        t = garment_times(folders, a.repeat)
        v = np.array(list(t.values()))
        res["garment_ms"] = {"n": len(v), "median": round(float(np.median(v)), 1), "min": round(float(v.min()), 1),
                             "max": round(float(v.max()), 1), "per_garment": {k: round(x, 1) for k, x in t.items()}}
        print(f"garment task (CPU ms, best of {a.repeat}): median {np.median(v):.1f}, min {v.min():.1f}, "
              f"max {v.max():.1f} over {len(v)} garments")
        res["fresh"] = fresh_call(folders[0], a.fresh)
        print("fresh process (best of {}): import {import_ms:.0f} ms wall ({import_cpu_ms:.0f} CPU, with the "
              "interpreter), first garment {first_garment_ms:.0f} ms wall ({first_garment_cpu_ms:.0f} CPU), "
              "total {total_ms:.0f} ms wall".format(a.fresh, **res["fresh"]))
        if not a.no_stages:
            import particles as stage_bench

            rows = [stage_bench.measure(f, DEFAULT, a.repeat) for f in folders]
            split = {}
            for k in stage_bench.STAGES:
                xs = [r["ms"][k] for r in rows if k in r.get("ms", {})]
                if xs:
                    split[k] = {"median": round(float(np.median(xs)), 1), "max": round(float(np.max(xs)), 1)}
                    print(f"  {k:>7}: median {np.median(xs):6.1f} ms, max {np.max(xs):6.1f} ms")
            res["stages_ms"] = split
    if a.build is not None:
        res["build"] = build_rate(a.build, a.jobs)
        b = res["build"]
        print(f"build {a.build}: {b['garments']} garments, --jobs {b['jobs']}: {b['garments_per_s']} garments/s "
              f"(processing), {b['garments_per_s_overall']} overall; {b['bytes_per_particle']} B/particle; "
              f"worker peak RSS {b['worker_peak_rss_mb']} MB")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
