"""PPF noise ablation (the seed paper's supplementary tables "Ablation Study on Particle-to-Pattern
Module" and "Effect of Boundary Flag"), on the val split of a data set built here.

    python benchmarks/ppf_noise.py [--source ../shared/data/gcd-specs] [--max-panels 6] [--max-garments 120]
                                   [--steps 800] [--levels 0,0.01,0.02,0.05,0.1] [--mesher]

1. picks the garment folders of ``--source`` with at most ``--max-panels`` panels (the first
   ``--max-garments``, sorted by name), builds a data set of them (``gpdata build``: train / val split);
2. trains, on its train split, PPF variants from configs/ppf-tiny.json: ``flow`` (the paper's PPF),
   ``flow-nob`` (no boundary flag in the input), ``regression`` (same network, MSE, one step) and
   ``regression-nob``;
3. scores, on the val split, at each noise level (Gaussian noise on (u, v), std = level × the larger
   side of the garment's (u, v) bounding box, as benchmarks/recover_noise.py), the patterns of each
   variant and of the training-free recovery (gp_data.pattern.vectorize) against the true patterns:
   Panel Acc, Edge Acc, Stitch Acc, Panel IoU (gp_data.pattern.metrics, pose-free frames);
4. with ``--mesher``, runs GarmentCode's box mesher (../shared/tools/gc-boxmesh) on the clean-input
   flow patterns of the val and train garments: the share it accepts (simulation readiness without
   draping; the paper's SSR also drapes, which needs GarmentCode's simulator).

Runs are kept in ``--work`` (a rerun resumes training and reuses the data set). Everything runs on
this box's CPU; it is shared, so the timings printed are upper bounds.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
VARIANTS = {"flow": {"objective": "flow"}, "flow-nob": {"objective": "flow", "use_boundary": False},
            "regression": {"objective": "regression"},
            "regression-nob": {"objective": "regression", "use_boundary": False}}


def select(source: Path, max_panels: int, max_garments: int) -> list[Path]:
    out = []
    for f in sorted(p for p in source.iterdir() if p.is_dir()):
        specs = list(f.glob("*_specification.json"))
        if specs and len(json.loads(specs[0].read_text())["pattern"]["panels"]) <= max_panels:
            out.append(f)
        if len(out) >= max_garments:
            break
    return out


def noisy(p: np.ndarray, level: float, seed: int) -> np.ndarray:
    """(u, v) + N(0, (level · E)²), E the larger side of the garment's (u, v) bounding box."""
    q = np.array(p, dtype=np.float64)
    if level > 0:
        e = float(np.ptp(q[:, :2], axis=0).max())
        q[:, :2] += level * e * np.random.default_rng(seed).standard_normal((len(q), 2))
    return q


def score_all(preds: list, truths: list) -> dict:
    from gp_data.pattern.metrics import score_patterns, summarize_patterns

    return summarize_patterns([score_patterns(p, t) for p, t in zip(preds, truths)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=ROOT.parent / "shared" / "data" / "gcd-specs")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gp_ppf_noise"))
    ap.add_argument("--max-panels", type=int, default=6)
    ap.add_argument("--max-garments", type=int, default=120)
    ap.add_argument("--steps", type=int, default=800)
    ap.add_argument("--levels", default="0,0.01,0.02,0.05,0.1")
    ap.add_argument("--variants", default="flow,flow-nob,regression,regression-nob")
    ap.add_argument("--eval-steps", type=int, default=20, help="Euler steps of the flow at evaluation")
    ap.add_argument("--mesher", action="store_true", help="run ../shared/tools/gc-boxmesh on the flow outputs")
    a = ap.parse_args()

    import torch

    torch.set_num_threads(1)  # a shared 2-core box: one thread is faster than two (docs/ppf.md)
    from gp_data.dataset.build import build_dataset
    from gp_data.errors import GarmentError
    from gp_data.pattern.tensor import decode_pattern, write_specification
    from gp_data.pattern.vectorize import recover_pattern
    from gp_data.records import Pattern
    from gp_data.train.data import GarmentDataset
    from gp_data.train.ppf_config import PPFConfig
    from gp_data.train.ppf_data import pattern_tensors
    from gp_data.train.ppf_sample import generate, load_ppf_run, repair_tensor
    from gp_data.train.ppf_train import train_ppf

    work = a.work
    work.mkdir(parents=True, exist_ok=True)
    ds = work / "ds"
    t0 = time.perf_counter()
    if not (ds / "dataset.json").exists():
        raw = work / "raw"
        shutil.rmtree(raw, ignore_errors=True)
        raw.mkdir()
        for f in select(a.source, a.max_panels, a.max_garments):
            shutil.copytree(f, raw / f.name)
        build_dataset(raw, ds, jobs=1, progress=False)
    train_names = GarmentDataset(ds, "train", normalize=False).names
    val = GarmentDataset(ds, "val", normalize=False)
    print(f"data set {ds}: {len(train_names)} train / {len(val)} val garments (<= {a.max_panels} panels), "
          f"{time.perf_counter() - t0:.0f} s")
    if not len(val):
        print("no val garments: raise --max-garments")
        return 1
    parts = [val.read(i).astype(np.float64) for i in range(len(val))]
    tt = pattern_tensors(ds, val.names)
    truths = [decode_pattern(t, name=n) for t, n in zip(tt, val.names)]

    base = json.loads((ROOT / "configs" / "ppf-tiny.json").read_text())["ppf"]
    runs = {}
    for v in a.variants.split(","):
        cfg = PPFConfig.from_dict({**base, **VARIANTS[v], "steps": a.steps, "quiet": True, "ckpt_every": 200})
        out = work / f"run-{v}"
        t = time.perf_counter()
        last = out / "checkpoints" / "last.pt"
        if not last.exists() or torch.load(last, weights_only=True)["step"] < a.steps:
            r = train_ppf(ds, cfg, out, resume=last.exists())
            print(f"trained {v}: {r['step']} steps, loss {r['loss']:.4f}, {time.perf_counter() - t:.0f} s", flush=True)
        runs[v] = load_ppf_run(out)

    levels = [float(x) for x in a.levels.split(",")]
    table: dict = {}
    for lv in levels:
        for v, run in runs.items():
            t = time.perf_counter()
            T = generate(run, parts, steps=a.eval_steps, seed=1, noise=lv)
            preds = [decode_pattern(repair_tensor(x)[0], name=n) for x, n in zip(T, val.names)]
            table[(lv, v)] = {**score_all(preds, truths), "s_per_garment": (time.perf_counter() - t) / len(parts)}
        t = time.perf_counter()
        preds = []
        for k, p in enumerate(parts):
            q = noisy(p, lv, seed=1000 + k)
            try:
                preds.append(recover_pattern(q[:, :2], q[:, 2:5], q[:, 5] >= 0.5, name=val.names[k]).pattern)
            except GarmentError:  # nothing recovered scores 0, as the metric's own reader does
                preds.append(Pattern(val.names[k], (), ()))
        table[(lv, "training-free")] = {**score_all(preds, truths),
                                        "s_per_garment": (time.perf_counter() - t) / len(parts)}
        print(f"scored noise {lv:.0%}", flush=True)

    def row(name, s):
        return (f"| {name:<22} | {s['panel_acc']:.4f} | {s['edge_acc']:.4f} | {s['stitch_acc']:.4f} | "
                f"{s['panel_iou']:.4f} | {s['s_per_garment']:.2f} |")

    head = "| Method                 | Panel Acc | Edge Acc | Stitch Acc | Panel IoU | s/garment |\n|---|---|---|---|---|---|"
    print(f"\nPPF ablation on {len(val)} val garments ({len(train_names)} train, {a.steps} steps, tiny model)\n")
    print(head)
    order = ["training-free"] + [v for v in ("regression", "flow") if v in runs]
    for lv in levels:
        print(f"| *+{lv:.0%} noise* | | | | | |")
        for v in order:
            print(row(v, table[(lv, v)]))
    print("\nBoundary flag (clean input)\n")
    print(head)
    for v in ("flow-nob", "flow", "regression-nob", "regression"):
        if v in runs:
            print(row(v, table[(levels[0], v)]))

    if a.mesher:
        tool = ROOT.parent / "shared" / "tools" / "gc-boxmesh"
        for split, names, ps in (("val", val.names, parts),):
            out = work / f"specs-{split}"
            out.mkdir(exist_ok=True)
            T = generate(runs["flow"], ps, steps=a.eval_steps, seed=1)
            files = [str(write_specification(decode_pattern(repair_tensor(x)[0], name=n), out / f"{n}_specification.json"))
                     for x, n in zip(T, names)]
            res = [json.loads(x) for x in subprocess.run([str(tool), *files], capture_output=True, text=True,
                                                          check=False).stdout.splitlines() if x.startswith("{")]
            ok = sum(r["status"] == "ok" for r in res)
            errs = sorted({r.get("error_type") for r in res if r["status"] != "ok"} - {None})
            print(f"\ngc-boxmesh accepts {ok}/{len(files)} flow patterns of the {split} split ({errs})")
    (work / "results.json").write_text(json.dumps({f"{lv}:{v}": s for (lv, v), s in table.items()}, indent=1))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s (shared 2-core box: upper bounds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
