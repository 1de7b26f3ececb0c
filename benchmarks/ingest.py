"""Ingest throughput and peak memory on the real garments of ../shared/data.

Usage::

    python benchmarks/ingest.py [--data ../shared/data] [--repeat 3] [--prefer obj ply]

Two sets: the draped samples of ``garmentcode-sim/`` and the large box meshes of
``garmentcode-box/`` (up to ~65k welded vertices; the box mesh is the 3D side). Every
(set, format) runs in a fresh interpreter so that ``ru_maxrss`` (the process's peak
resident memory) belongs to that run alone. Timing runs without tracemalloc (it slows
allocation-heavy code); a separate pass records the tracemalloc peak of the single
largest ingest.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _garments(data: Path, which: str) -> list[Path]:
    from gp_data.stages import ingest

    folders = ingest.find_garments(data / ("garmentcode-sim" if which == "sim" else "garmentcode-box"))
    return [f for f in folders if (f / f"{f.name}_boxmesh.obj").is_file()]


def run_one(data: Path, which: str, prefer: str, repeat: int) -> dict:
    """Benchmark one set in this process; returns a JSON-able dict."""
    from gp_data.stages import ingest, labels

    folders = _garments(data, which)
    if not folders:
        return {"set": which, "prefer": prefer, "n": 0}
    ingest.load_garment(folders[0], prefer=prefer)  # warm-up: imports, schema compilation
    per = {}
    t_all = time.perf_counter()
    for _ in range(repeat):
        for f in folders:
            t = time.perf_counter()
            ingest.load_garment(f, prefer=prefer)
            per.setdefault(f.name, []).append(time.perf_counter() - t)
    wall = time.perf_counter() - t_all
    sizes = {f.name: labels.read_segmentation(f / f"{f.name}_sim_segmentation.txt").index.size for f in folders}
    biggest = max(folders, key=lambda f: sizes[f.name])
    tracemalloc.start()
    ingest.load_garment(biggest, prefer=prefer)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "set": which,
        "prefer": prefer,
        "n": len(folders),
        "garments_per_s": len(folders) * repeat / wall,
        "ms": {k: 1e3 * min(v) for k, v in per.items()},
        "welded_vertices": sizes,
        "tracemalloc_peak_mib": peak / 2**20,
        "tracemalloc_garment": biggest.name,
        "ru_maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--prefer", nargs="+", default=["obj", "ply"], choices=["obj", "ply"])
    ap.add_argument("--one", nargs=2, metavar=("SET", "PREFER"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.data, args.one[0], args.one[1], args.repeat)))
        return
    if not args.data.is_dir():
        sys.exit(f"no data at {args.data}")
    for which in ("sim", "box"):
        for prefer in args.prefer:
            out = subprocess.run(
                [sys.executable, __file__, "--data", str(args.data), "--repeat", str(args.repeat),
                 "--one", which, prefer], check=True, capture_output=True, text=True,
            ).stdout
            r = json.loads(out.strip().splitlines()[-1])
            if not r["n"]:
                print(f"{which:4s} {prefer}: no garments")
                continue
            ms = r["ms"]
            print(f"{which:4s} {prefer}: {r['n']} garments, {r['garments_per_s']:.1f} garments/s "
                  f"(best of {args.repeat}), tracemalloc peak {r['tracemalloc_peak_mib']:.1f} MiB "
                  f"({r['tracemalloc_garment']}), ru_maxrss {r['ru_maxrss_mib']:.0f} MiB")
            for name in sorted(ms, key=lambda k: r["welded_vertices"][k]):
                print(f"    {name}  {r['welded_vertices'][name]:6d} welded vertices  {ms[name]:7.1f} ms")


if __name__ == "__main__":
    main()
