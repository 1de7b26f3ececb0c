"""Round trip spec -> pattern tensor -> spec on real GarmentCode specifications, and GarmentCode's box mesher.

    python benchmarks/pattern_roundtrip.py [SPEC_ROOT ...] [--mesher ../shared/tools/gc-boxmesh] [--limit N]

Prints, over every ``*_specification.json`` under the roots (default ../shared/data/gcd-specs and
../shared/data/garmentcode-sim): the worst placed-outline error after tensor -> Pattern and after
tensor -> Pattern -> written file -> parsed again (cm), how many garments keep every edge kind, edge
label, panel label and stitch, and the encode / decode / write times. With ``--mesher``, runs
GarmentCode's box mesher on each original and each round-tripped file and prints both ok counts
(a few seconds per spec).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pattern_common import SPEC_ROOTS, mesh_pairs

from gp_data.pattern.spec import load_pattern
from gp_data.pattern.tensor import (
    decode_pattern,
    encode_pattern,
    pattern_difference,
    write_specification,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("roots", nargs="*", default=[str(r) for r in SPEC_ROOTS])
    ap.add_argument("--mesher", default=None, help="path of gc-boxmesh (GarmentCode's box mesher)")
    ap.add_argument("--limit", type=int, default=0, help="first N specs only")
    ap.add_argument("--out", default=None, help="folder for the round-tripped specs (default: a temp folder)")
    a = ap.parse_args()
    files = [f for r in a.roots for f in sorted(Path(r).rglob("*_specification.json"))]
    if a.limit:
        files = files[: a.limit]
    out = Path(a.out or tempfile.mkdtemp(prefix="gp_rt_"))
    out.mkdir(parents=True, exist_ok=True)
    worst_dec = worst_file = 0.0
    same = {"kinds": 0, "labels": 0, "panel_labels": 0, "stitches": 0}
    t_enc = t_dec = t_write = 0.0
    pairs = []
    for f in files:
        p = load_pattern(f)
        t0 = time.perf_counter()
        pt = encode_pattern(p)
        t1 = time.perf_counter()
        q = decode_pattern(pt, name=p.name)
        t2 = time.perf_counter()
        o = write_specification(q, out / f"{p.name}_specification.json")
        t3 = time.perf_counter()
        t_enc, t_dec, t_write = t_enc + t1 - t0, t_dec + t2 - t1, t_write + t3 - t2
        d1 = pattern_difference(p, q)
        d2 = pattern_difference(p, load_pattern(o))
        worst_dec, worst_file = max(worst_dec, d1["outline_cm"]), max(worst_file, d2["outline_cm"])
        for k in same:
            same[k] += bool(d1[k] and d2[k])
        pairs.append((f, o))
    n = len(files)
    print(f"{n} specs; worst placed-outline error: decoded {worst_dec:.2e} cm, through the file {worst_file:.2e} cm")
    print("garments keeping every " + ", ".join(f"{k} {v}/{n}" for k, v in same.items()))
    print(f"per garment: encode {1e3 * t_enc / n:.2f} ms, decode {1e3 * t_dec / n:.2f} ms, "
          f"write {1e3 * t_write / n:.2f} ms (shared 2-core box: upper bounds)")
    if a.mesher:
        print(mesh_pairs(a.mesher, pairs, "round-tripped"))


if __name__ == "__main__":
    main()
