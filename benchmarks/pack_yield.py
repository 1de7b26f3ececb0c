"""Packing yield on real patterns: how many garments pack with no overlap and inside the bbox.

    python benchmarks/pack_yield.py [SPECS_DIR] [--limit N] [--padding CM] [--steps N] [--show DIR]

SPECS_DIR defaults to ../shared/data/gcd-specs beside the repository (the 300 GarmentCodeData v2
patterns, with the rigid drape as the 3D side). Prints the yield, the failures by reason (with
the garments and the message), the repulsion steps used, and milliseconds per garment for
``pack_garment`` alone, wall clock and CPU time (the load and the filter check are timed
separately). ``--show DIR``
draws each failed garment (outline points as particles) with :func:`gp_data.analysis.show.draw_garment`.
"""
from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gp_data.config import DEFAULT
from gp_data.errors import GarmentError
from gp_data.pattern import curves, spec
from gp_data.stages import layout_check as gfilter
from gp_data.stages import pack


def _draw(pattern, layout, path, title):
    from gp_data.analysis.show import draw_garment

    uv, xyz, panel = [], [], []
    for i, (p, pl) in enumerate(zip(pattern.panels, layout.placements)):
        local = curves.panel_outline(p, 1.0)[0]
        uv.append(pl.apply(local))
        xyz.append(p.place(local))
        panel.append(np.full(len(local), i))
    uv = np.vstack(uv)
    draw_garment(uv, np.vstack(xyz), np.ones(len(uv), bool), np.concatenate(panel), path, title=title)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="?", default=str(REPO.parent / "shared" / "data" / "gcd-specs"))
    ap.add_argument("--limit", type=int, default=None, help="only the first N garments (sorted by name)")
    ap.add_argument("--padding", type=float, default=None, help="override config.padding_cm")
    ap.add_argument("--steps", type=int, default=None, help="override config.pack_steps")
    ap.add_argument("--show", default=None, help="folder for pictures of the failed garments")
    args = ap.parse_args(argv)

    cfg = DEFAULT
    if args.padding is not None:
        cfg = cfg.replace(padding_cm=args.padding)
    if args.steps is not None:
        cfg = cfg.replace(pack_steps=args.steps)
    root = Path(args.specs)
    folders = sorted(p for p in root.iterdir() if p.is_dir() and (p / f"{p.name}_specification.json").is_file())
    if args.limit:
        folders = folders[: args.limit]
    if not folders:
        print(f"no garment folders under {root}", file=sys.stderr)
        return 2

    reasons = collections.defaultdict(list)
    steps, t_pack, c_pack, t_load, t_check, n_panels, shifted = [], [], [], [], [], [], 0
    for folder in folders:
        t0 = time.perf_counter()
        try:
            pat = spec.load_pattern(folder / f"{folder.name}_specification.json")
        except GarmentError as exc:
            reasons[f"failed: {exc.category}"].append((folder.name, str(exc)))
            continue
        t1, c1 = time.perf_counter(), time.process_time()
        layout = pack.pack_garment(pat, cfg)
        t2, c2 = time.perf_counter(), time.process_time()
        c_pack.append(c2 - c1)
        status, category, message = gfilter.check_layout(pat, layout, cfg)
        t3 = time.perf_counter()
        t_load.append(t1 - t0)
        t_pack.append(t2 - t1)
        t_check.append(t3 - t2)
        steps.append(layout.iterations)
        n_panels.append(len(pat.panels))
        shifted += any("shifted" in w for w in layout.warnings)
        if status != "ok":
            reasons[category].append((folder.name, message))
            if args.show:
                _draw(pat, layout, Path(args.show) / f"{folder.name}.png", f"{folder.name}: {category}")

    n = len(folders)
    n_ok = len(steps) - sum(len(v) for k, v in reasons.items() if not k.startswith("failed"))
    print(f"garments: {n} from {root}")
    print(f"config: padding {cfg.padding_cm} cm, pack_steps {cfg.pack_steps}, bbox {cfg.bbox} per side, "
          f"side offset {pack.default_side_offset(cfg) if cfg.side_offset_cm == 0 else cfg.side_offset_cm} cm")
    print(f"yield: {n_ok}/{n} = {100.0 * n_ok / n:.2f}% pack with no overlap and inside the bbox")
    print(f"sides shifted into the bbox: {shifted}")
    print("failures by reason:" + ("" if reasons else " none"))
    for k in sorted(reasons):
        print(f"  {k}: {len(reasons[k])}")
        for name, msg in reasons[k]:
            print(f"    {name}: {msg}")
    if steps:
        s = np.asarray(steps)
        print(f"repulsion steps per garment: mean {s.mean():.1f}, median {np.median(s):.0f}, p90 "
              f"{np.percentile(s, 90):.0f}, max {s.max()} (limit {cfg.pack_steps} per phase)")
        tp = np.asarray(t_pack) * 1e3
        print(f"pack_garment ms/garment: mean {tp.mean():.1f}, median {np.median(tp):.1f}, p90 "
              f"{np.percentile(tp, 90):.1f}, max {tp.max():.1f} (panels: median {np.median(n_panels):.0f}, "
              f"max {max(n_panels)})")
        cp = np.asarray(c_pack) * 1e3
        print(f"pack_garment CPU ms/garment (what a shared machine does not inflate): mean {cp.mean():.1f}, "
              f"median {np.median(cp):.1f}, p90 {np.percentile(cp, 90):.1f}, max {cp.max():.1f}")
        print(f"load_pattern ms/garment: mean {np.mean(t_load) * 1e3:.1f}; check_layout ms/garment: mean "
              f"{np.mean(t_check) * 1e3:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
