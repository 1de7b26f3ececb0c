"""PPF noise ablation (the seed paper's supplementary tables "Ablation Study on Particle-to-Pattern
Module" and "Effect of Boundary Flag"), on the val split of a data set built here.

    python benchmarks/ppf_noise.py [--source ../shared/data/gcd-specs] [--max-panels 6] [--max-garments 120]
                                   [--steps 1500] [--set '{"lr": 0.003}'] [--levels 0,0.01,0.02,0.05,0.1] [--mesher]

1. picks the garment folders of ``--source`` with at most ``--max-panels`` panels (the first
   ``--max-garments``, sorted by name), builds a data set of them (``gpdata build``: train / val split);
2. trains, on its train split, PPF variants from configs/ppf-tiny.json (``--steps``, ``--set``
   overrides): ``flow`` (the paper's PPF), ``flow-nob`` (no boundary flag in the input: the paper's
   boundary-flag ablation), ``regression`` (same network, MSE, one step); ``regression-nob`` on request;
3. scores, on the val split, at each noise level (Gaussian noise on (u, v), std = level × the larger
   side of the garment's (u, v) bounding box, as benchmarks/recover_noise.py), the patterns of each
   variant and of the training-free recovery (gp_data.pattern.vectorize) against the true patterns:
   Panel Acc, Edge Acc, Stitch Acc, Panel IoU (gp_data.pattern.metrics, pose-free frames);
4. with ``--mesher``, the share of the clean-input val patterns of each variant that GarmentCode's
   box mesher accepts (gp_data.analysis.simready: simulation readiness without draping; the paper's
   SSR also drapes, which needs GarmentCode's simulator).

Runs are kept in ``--work`` (a rerun resumes training and reuses the data set). Everything runs on
this box's CPU; it is shared, so the timings printed are upper bounds.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
VARIANTS = {"flow": {"objective": "flow"}, "flow-nob": {"objective": "flow", "use_boundary": False},
            "regression": {"objective": "regression"},
            "regression-nob": {"objective": "regression", "use_boundary": False}}
HEAD = ("| Method                 | Panel Acc | Edge Acc | Stitch Acc | Panel IoU | s/garment |\n"
        "|---|---|---|---|---|---|")


def select(source: Path, max_panels: int, max_garments: int) -> list[Path]:
    """The first ``max_garments`` garment folders of ``source`` (by name) with <= ``max_panels`` panels."""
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


def build_set(a) -> Path:
    """The benchmark's data set (built once into ``--work``/ds)."""
    from gp_data.dataset.build import build_dataset

    ds = a.work / "ds"
    if not (ds / "dataset.json").exists():
        raw = a.work / "raw"
        shutil.rmtree(raw, ignore_errors=True)
        raw.mkdir(parents=True)
        for f in select(a.source, a.max_panels, a.max_garments):
            shutil.copytree(f, raw / f.name)
        build_dataset(raw, ds, jobs=1, progress=False)
    return ds


def train_variants(a, ds: Path) -> dict:
    """variant -> loaded PPF run, trained (or resumed) to ``--steps`` on the train split."""
    import torch

    from gp_data.train.ppf_config import PPFConfig
    from gp_data.train.ppf_sample import load_ppf_run
    from gp_data.train.ppf_train import train_ppf

    base = {**json.loads((ROOT / "configs" / "ppf-tiny.json").read_text())["ppf"], **json.loads(a.set)}
    runs = {}
    for v in a.variants.split(","):
        cfg = PPFConfig.from_dict({**base, **VARIANTS[v], "steps": a.steps, "quiet": True, "ckpt_every": 250})
        out = a.work / f"run-{v}"
        last = out / "checkpoints" / "last.pt"
        if not last.exists() or torch.load(last, weights_only=True)["step"] < a.steps:
            t = time.perf_counter()
            r = train_ppf(ds, cfg, out, resume=last.exists())
            print(f"trained {v}: {r['step']} steps, loss {r['loss']:.4f}, {time.perf_counter() - t:.0f} s", flush=True)
        runs[v] = load_ppf_run(out)
    return runs


def training_free(parts: list, names: list, level: float) -> list:
    """Patterns recovered without training (gp_data.pattern.vectorize) from noised particles."""
    from gp_data.errors import GarmentError
    from gp_data.pattern.vectorize import recover_pattern
    from gp_data.records import Pattern

    preds = []
    for k, p in enumerate(parts):  # a loop over garments
        q = noisy(p, level, seed=1000 + k)
        try:
            preds.append(recover_pattern(q[:, :2], q[:, 2:5], q[:, 5] >= 0.5, name=names[k]).pattern)
        except GarmentError:  # nothing recovered scores 0, as the metric's own reader does
            preds.append(Pattern(names[k], (), ()))
    return preds


def score_table(a, runs: dict, parts: list, names: list, truths: list) -> dict:
    """(level, method) -> metrics and seconds per garment."""
    from gp_data.pattern.tensor import decode_pattern
    from gp_data.train.ppf_sample import generate, repair_tensor

    table = {}
    for lv in [float(x) for x in a.levels.split(",")]:
        for v, run in runs.items():
            t = time.perf_counter()
            T = generate(run, parts, steps=a.eval_steps, seed=1, noise=lv)
            preds = [decode_pattern(repair_tensor(x)[0], name=n) for x, n in zip(T, names)]
            table[(lv, v)] = {**score_all(preds, truths), "s_per_garment": (time.perf_counter() - t) / len(parts)}
        t = time.perf_counter()
        preds = training_free(parts, names, lv)
        table[(lv, "training-free")] = {**score_all(preds, truths), "s_per_garment": (time.perf_counter() - t) / len(parts)}
        print(f"scored noise {lv:.0%}", flush=True)
    return table


def print_tables(table: dict, runs: dict, levels: list) -> None:
    def row(name, s):
        return (f"| {name:<22} | {s['panel_acc']:.4f} | {s['edge_acc']:.4f} | {s['stitch_acc']:.4f} | "
                f"{s['panel_iou']:.4f} | {s['s_per_garment']:.2f} |")

    print(HEAD)
    for lv in levels:
        print(f"| *+{lv:.0%} noise* | | | | | |")
        for v in ["training-free"] + [v for v in ("regression", "flow") if v in runs]:
            print(row(v, table[(lv, v)]))
    print("\nBoundary flag (clean input)\n")
    print(HEAD)
    for v in ("flow-nob", "flow", "regression-nob", "regression"):
        if v in runs:
            print(row(v, table[(levels[0], v)]))


def mesher_check(a, runs: dict, parts: list, names: list) -> dict:
    """variant -> share of its clean-input val patterns GarmentCode's box mesher accepts."""
    from gp_data.analysis.simready import mesher_share
    from gp_data.pattern.tensor import decode_pattern, write_specification
    from gp_data.train.ppf_sample import generate, repair_tensor

    out = {}
    for v, run in runs.items():
        folder = a.work / f"specs-{v}"
        folder.mkdir(exist_ok=True)
        T = generate(run, parts, steps=a.eval_steps, seed=1)
        files = [write_specification(decode_pattern(repair_tensor(x)[0], name=n), folder / f"{n}_specification.json")
                 for x, n in zip(T, names)]
        out[v] = mesher_share(files)
        if out[v]:
            print(f"gc-boxmesh accepts {out[v]['boxmesh_ok'] * len(files):.0f}/{len(files)} {v} patterns of the val split "
                  f"{out[v]['boxmesh_errors']}", flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=ROOT.parent / "shared" / "data" / "gcd-specs")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gp_ppf_noise"))
    ap.add_argument("--max-panels", type=int, default=6)
    ap.add_argument("--max-garments", type=int, default=120)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--set", default="{}", help="JSON object of ppf-section fields to override (all variants)")
    ap.add_argument("--levels", default="0,0.01,0.02,0.05,0.1")
    ap.add_argument("--variants", default="flow,flow-nob,regression")
    ap.add_argument("--eval-steps", type=int, default=20, help="Euler steps of the flow at evaluation")
    ap.add_argument("--mesher", action="store_true", help="run GarmentCode's box mesher on the clean-input outputs")
    a = ap.parse_args()

    import torch

    torch.set_num_threads(1)  # a shared 2-core box: one thread is faster than two (docs/ppf.md)
    from gp_data.pattern.tensor import decode_pattern
    from gp_data.train.data import GarmentDataset
    from gp_data.train.ppf_data import pattern_tensors

    a.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ds = build_set(a)
    n_train = len(GarmentDataset(ds, "train", normalize=False).names)
    val = GarmentDataset(ds, "val", normalize=False)
    print(f"data set {ds}: {n_train} train / {len(val)} val garments (<= {a.max_panels} panels), "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    if not len(val):
        print("no val garments: raise --max-garments")
        return 1
    parts = [val.read(i).astype(np.float64) for i in range(len(val))]
    truths = [decode_pattern(t, name=n) for t, n in zip(pattern_tensors(ds, val.names), val.names)]
    runs = train_variants(a, ds)
    levels = [float(x) for x in a.levels.split(",")]
    table = score_table(a, runs, parts, val.names, truths)
    print(f"\nPPF ablation on {len(val)} val garments ({n_train} train, {a.steps} steps, tiny model)\n")
    print_tables(table, runs, levels)
    mesh = mesher_check(a, runs, parts, val.names) if a.mesher else {}
    (a.work / "results.json").write_text(json.dumps({"table": {f"{lv}:{v}": s for (lv, v), s in table.items()},
                                                     "boxmesh": mesh, "n_train": n_train, "n_val": len(val),
                                                     "steps": a.steps, "set": json.loads(a.set)}, indent=1))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s (shared 2-core box: upper bounds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
