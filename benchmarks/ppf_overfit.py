"""PPF overfit check (issue 13's first "done" item): configs/ppf-tiny.json trained on 4 real garments,
patterns sampled from their own clean particles, scored against the true patterns and meshed by
GarmentCode's box mesher.

    python benchmarks/ppf_overfit.py [--config configs/ppf-tiny.json] [--set '{"steps": 800}']
                                     [--work /tmp/gp_ppf_overfit] [--eval-at 400,800]

1. builds (``gpdata build``) the draped fixtures ``rand_0NZAEEONY5``, ``rand_LFTCUPK1PE``,
   ``rand_OOBCHDEW8C``, ``rand_R88D5W5AG0`` of tests/data/sim (4, 11, 4, 8 panels; one with darts);
2. trains the config (``--set`` overrides fields of its ``ppf`` section) on all four;
3. at each ``--eval-at`` step (and at the end) samples each garment's pattern from its own clean
   particles (EMA weights, 50 Euler steps), repairs and decodes it, and prints Panel Acc, Edge Acc,
   Stitch Acc, Panel IoU (gp_data.pattern.metrics) and how many of the four specs
   ``../shared/tools/gc-boxmesh`` accepts (with the first error of each rejected one).

Training time is wall time on this shared box: an upper bound. Exit status 0 when the last
evaluation has Panel Acc 1.0, Stitch Acc >= 0.9 and all four specs meshed.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
GARMENTS = ("rand_0NZAEEONY5", "rand_LFTCUPK1PE", "rand_OOBCHDEW8C", "rand_R88D5W5AG0")


def evaluate(run_dir: Path, ds: Path, out: Path, checkpoint: str | None = None, steps: int = 50) -> dict:
    """Metrics and box-mesher share of the patterns a run samples from the garments' own particles."""
    from gp_data.analysis.simready import mesher_share
    from gp_data.pattern.metrics import score_patterns, summarize_patterns
    from gp_data.pattern.tensor import decode_pattern
    from gp_data.train.ppf_data import pattern_tensors
    from gp_data.train.ppf_sample import load_ppf_run, patterns_from_particles

    run = load_ppf_run(run_dir, checkpoint=checkpoint)
    t = time.perf_counter()
    r = patterns_from_particles(run_dir, ds, out, steps=steps, seed=0, picture=False, run=run)
    s_per = (time.perf_counter() - t) / len(r["garments"])
    truth = pattern_tensors(ds, [g["garment"] for g in r["garments"]])
    from gp_data.pattern.spec import load_pattern

    scores = [score_patterns(load_pattern(g["specification"], check_geometry=False), decode_pattern(x, name=g["garment"]))
              for g, x in zip(r["garments"], truth)]
    res = {"step": run.step, **summarize_patterns(scores), "s_per_garment": s_per,
           **mesher_share([Path(g["specification"]) for g in r["garments"]])}
    res["repairs"] = {g["garment"]: {k: g[k] for k in g if k not in ("garment", "specification")} for g in r["garments"]}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "ppf-tiny.json")
    ap.add_argument("--set", default="{}", help="JSON object of ppf-section fields to override")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gp_ppf_overfit"))
    ap.add_argument("--eval-at", default="", help="comma-separated steps to evaluate at besides the last")
    ap.add_argument("--fresh", action="store_true", help="delete an earlier run in --work first")
    a = ap.parse_args()

    from gp_data.dataset.build import build_dataset
    from gp_data.train.ppf_config import PPFConfig
    from gp_data.train.ppf_train import train_ppf

    work = a.work
    ds, run_dir = work / "ds", work / "run"
    if not (ds / "dataset.json").exists():
        raw = work / "raw"
        shutil.rmtree(raw, ignore_errors=True)
        raw.mkdir(parents=True)
        for g in GARMENTS:
            shutil.copytree(ROOT / "tests" / "data" / "sim" / g, raw / g)
        build_dataset(raw, ds, jobs=1, progress=False)
    if a.fresh:
        shutil.rmtree(run_dir, ignore_errors=True)
    base = json.loads(a.config.read_text())["ppf"]
    cfg = PPFConfig.from_dict({**base, **json.loads(a.set), "quiet": True})
    stops = sorted({int(s) for s in a.eval_at.split(",") if s} | {cfg.steps})
    train_s, res = 0.0, {}
    for stop in stops:
        last = run_dir / "checkpoints" / "last.pt"
        t = time.perf_counter()
        r = train_ppf(ds, cfg, run_dir, resume=last.exists(), stop_at=stop)
        train_s += time.perf_counter() - t
        res = evaluate(run_dir, ds, work / f"specs-{stop}")
        print(f"step {r['step']:>5}  train {train_s:6.0f} s  loss {r['loss']:.4f}  Panel Acc {res['panel_acc']:.4f}  "
              f"Edge Acc {res['edge_acc']:.4f}  Stitch Acc {res['stitch_acc']:.4f}  IoU {res['panel_iou']:.4f}  "
              f"gc-boxmesh {res.get('boxmesh_ok', float('nan')) * len(GARMENTS):.0f}/{len(GARMENTS)} "
              f"{res.get('boxmesh_errors', {})}", flush=True)
    (work / "result.json").write_text(json.dumps({"config": cfg.to_dict(), "train_s": train_s, **res}, indent=1))
    ok = res["panel_acc"] == 1.0 and res["stitch_acc"] >= 0.9 and res.get("boxmesh_ok") == 1.0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
