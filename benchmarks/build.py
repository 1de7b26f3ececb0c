"""Build throughput: garments/s, particles/s, peak RSS per worker, bytes per particle.

Runs ``build_dataset`` with jobs = 1 and 2 on ../shared/data/garmentcode-sim and gcd-specs
(or the roots given), each into a fresh temporary folder, and checks that the outputs of
all job counts are byte-identical.

    python benchmarks/build.py [--raw DIR ...] [--jobs 1 2] [--limit N] [--backend loky]
                               [--density 5.4 0.8]

``--density`` runs each setting (cm^2 per particle): the default 5.4 gives the shared draped
garments ~300-1000 particles; 0.8 gives them the ~2-7k of the throughput target.

Targets (2-core machine): >= 20 garments/s for garments of ~4-8k particles, <= 14 bytes per
particle on disk.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset

SHARED = ROOT.parent / "shared" / "data"


def tree(d: Path) -> dict[str, bytes]:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--raw", action="append", type=Path)
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--backend", default="loky")
    ap.add_argument("--chunk-size", type=int, default=None)
    ap.add_argument("--density", type=float, nargs="+", default=[DEFAULT.density_cm2])
    a = ap.parse_args(argv)
    raws = a.raw or [p for p in (SHARED / "garmentcode-sim", SHARED / "gcd-specs") if p.is_dir()] \
        or [ROOT / "tests" / "data"]
    print(f"{'input':<18} {'cm2/p':>5} {'jobs':>4} {'garments':>8} {'ok':>4} {'fail':>4} {'particles':>9} {'per garm':>8} "
          f"{'garm/s':>7} {'part/s':>9} {'total s':>7} {'asm s':>6} {'B/part':>6} {'peak RSS MB/worker'}")
    for raw, density in [(r, d) for r in raws for d in a.density]:
        first = None
        for jobs in a.jobs:
            with tempfile.TemporaryDirectory() as tmpd:
                out = Path(tmpd) / "ds"
                s = build_dataset(raw, out, DEFAULT.replace(density_cm2=density), jobs=jobs, backend=a.backend,
                                  limit=a.limit, progress=False, chunk_size=a.chunk_size)
                files = tree(out)
            if first is None:
                first = files
            same = "same bytes" if files == first else "DIFFERENT BYTES"
            rss = ", ".join(f"{v:.0f}" for v in sorted(s.worker_peak_rss_mb.values()))
            ok = s.status.get("ok", 0)
            print(f"{raw.name:<18} {density:>5.1f} {jobs:>4} {s.garments:>8} {ok:>4} {s.status.get('failed', 0):>4} "
                  f"{s.particles:>9} {s.particles / max(1, ok):>8.0f} {s.garments_per_s:>7.1f} "
                  f"{s.particles_per_s:>9.0f} {s.seconds:>7.2f} {s.assemble_seconds:>6.2f} "
                  f"{s.bytes_per_particle:>6.2f} {rss}  [{same}]", flush=True)
            if s.failed:
                cats = ", ".join(f"{k}={v}" for k, v in s.category.items())
                print(f"{'':<18} categories: {cats}")


if __name__ == "__main__":
    main()
