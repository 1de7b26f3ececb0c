"""Where a garment task's CPU time goes: inclusive CPU ms of its steps, median over the garments.

    python benchmarks/task_split.py [FOLDER] [--repeat 5]

FOLDER defaults to ../shared/data/garmentcode-sim. Each garment's whole worker task
(:func:`gp_data.dataset.build.garment_task`) runs ``--repeat`` times; the fastest run's step
times are kept (CPU time of this process, BLAS on one thread). Steps are timed by wrapping the
functions the task calls (a wrapper costs ~1 us a call), so nested steps are included in their
callers: ``load_garment`` holds ``load_pattern`` ... ``check_outlines``.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.config import DEFAULT  # noqa: E402
from gp_data.dataset import staging  # noqa: E402
from gp_data.pattern import spec  # noqa: E402
from gp_data.stages import flatmesh, ingest, labels, layout_check, lift, meshio, pack, particles, remesh  # noqa: E402

# (module, function, label), in the order the task meets them
STEPS = [
    (staging, "process_garment", "process_garment"), (particles, "hash_inputs", "hash inputs"),
    (particles, "caption_from_file", "caption"), (particles.ingest, "load_garment", "load_garment"),
    (spec, "load_pattern", "  spec (parse, checks)"), (meshio, "read_mesh", "  read meshes"),
    (ingest, "_check_drape_area", "  drape area check"), (labels, "read_segmentation", "  segmentation"),
    (flatmesh, "assign_panels", "  assign panels"), (flatmesh, "_panel_mesh", "  flat panel meshes"),
    (flatmesh, "_check_outlines", "  outline check"), (remesh, "remesh_garment", "remesh"),
    (lift, "lift_samples", "lift"), (pack, "pack_garment", "pack"), (layout_check, "check_layout", "layout check"),
    (staging, "garment_row", "garment row"), (staging, "pattern_entry", "pattern tensor"),
]


def _wrap(acc: Counter, mod, name: str, label: str) -> None:
    f = getattr(mod, name)

    def timed(*a, **k):
        c0 = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.process_time() - c0

    setattr(mod, name, timed)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", type=Path, default=ROOT.parent / "shared" / "data" / "garmentcode-sim")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    acc: Counter = Counter()
    for mod, name, label in STEPS:
        _wrap(acc, mod, name, label)
    rows = []
    for f in sorted(p for p in a.folder.iterdir() if p.is_dir()):
        best = None
        for _ in range(a.repeat):
            acc.clear()
            c0 = time.process_time()
            staging.garment_task(f.name, f.name, str(a.folder), DEFAULT)
            acc["task"] = time.process_time() - c0
            if best is None or acc["task"] < best["task"]:
                best = dict(acc)
        rows.append(best)
    print(f"{len(rows)} garments, CPU ms, median (max) of the fastest of {a.repeat} runs each")
    for label in ["task"] + [s[2] for s in STEPS]:
        v = np.array([r.get(label, 0.0) for r in rows]) * 1e3
        print(f"{label:>22}: {np.median(v):6.2f} ({v.max():6.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
