"""Overfitting check of GPF on CPU: a small model memorises a handful of real garments.

Data: the draped fixtures of tests/data/sim, built by ``gp_data.dataset.build.build_dataset`` at
``--max-points`` particles each at most (4 of the 5 fit 128), with their captions (hash encoder).
Every ``--eval-every`` steps, each training caption is sampled with its garment's particle count
(100 Euler steps). The script measures the symmetric Chamfer distance of each sample to the nearest
training garment: xyz in cm after un-normalisation, plain (not squared) distances, mean of both
directions. The untrained (step 0) model samples un-normalised noise; that is the baseline.

    python benchmarks/overfit.py --out /tmp/gpf_overfit          # the default run, ~25 min here
    python benchmarks/overfit.py --depth 4 --repeat 1 --steps 4000   # a 3-minute look: ~5x

It prints the curve (step, loss, Chamfer of the EMA and the raw weights, squared-distance Chamfer)
and writes it to ``OUT/overfit.csv``. The exit status is 0 when the final Chamfer distance is at
least 10× below the untrained one.

Defaults: 128 particles per garment, depth 2 / width 64 / 4 heads, the paper's block (RMSNorm, SwiGLU,
t in [0, 1]) and keyword-subset captions, ``repeat=4`` (every step trains on 4 draws of each garment,
each with its own noise and time), ``pairing="ot"``, AdamW lr 6e-3, 100 warm-up steps, cosine decay
over ``--steps``, EMA 0.995, no caption dropout, 1 torch thread. The measured curves are in
docs/training.md ("The overfitting check").
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))


SQUARED = {}  # (run, ema) -> mean squared-distance Chamfer (cm^2) of the last evaluation
SHIFT = [1.0]  # the sampler's time shift (--shift)


def evaluate(run_dir: Path, garments: list[dict], steps: int, use_ema: bool, seed: int = 0) -> float:
    """Mean over training captions of the Chamfer distance (cm) of a sample to its nearest training garment.

    Also records the squared-distance Chamfer (cm^2; :func:`gp_data.analysis.metrics.chamfer`, the
    convention of the generation metrics) of the same nearest garment in ``SQUARED``.
    """
    from gp_data.analysis.metrics import chamfer
    from gp_data.train.sample import load_run, sample

    run = load_run(run_dir, use_ema=use_ema)
    cds, sq = [], []
    for k, g in enumerate(garments):  # loop over a handful of garments
        out = sample(run_dir, n_points=len(g["xyz"]), caption=g["caption"], steps=steps, shift=SHIFT[0],
                     seed=seed + k, write=False, run=run)
        # plain distances, half the sum of the two means: this benchmark's historical figure
        d = [0.5 * chamfer(out["xyz"][0], h["xyz"], squared=False) for h in garments]
        j = int(np.argmin(d))
        cds.append(d[j])
        sq.append(chamfer(out["xyz"][0], garments[j]["xyz"], squared=True))
    SQUARED[use_ema] = float(np.mean(sq))
    return float(np.mean(cds))


def main(argv=None) -> int:
    from gp_data.train.config import PAIRINGS, T_SAMPLERS  # torch-free

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--steps", type=int, default=16000, help="optimiser steps (cosine schedule to 0)")
    ap.add_argument("--minutes", type=float, default=60.0, help="stop early past this training time (wall clock)")
    ap.add_argument("--max-points", type=int, default=128)
    ap.add_argument("--eval-every", type=int, default=2000)
    ap.add_argument("--sample-steps", type=int, default=100)
    ap.add_argument("--shift", type=float, default=1.0, help="sampler time shift (1/0.3 is the official sampler's)")
    ap.add_argument("--arch", default="paper", choices=["paper", "dit"],
                    help="paper: RMSNorm, SwiGLU, t in [0, 1] (the defaults); dit: LayerNorm, GELU, 1000 t")
    ap.add_argument("--full-captions", action="store_true", help="train on full captions (no keyword subsets)")
    ap.add_argument("--depth", type=int, default=2)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--lr", type=float, default=6e-3)
    ap.add_argument("--t-mean", type=float, default=0.0, help="logit-normal mean of t (> 0: more time near data)")
    ap.add_argument("--t-std", type=float, default=1.0)
    ap.add_argument("--ot-jitter", type=float, default=0.0, help="softened OT coupling (TrainConfig.ot_jitter)")
    ap.add_argument("--t-sampler", default="random", choices=T_SAMPLERS)
    ap.add_argument("--repeat", type=int, default=4, help="draws of each garment per step (own noise and t each)")
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--ema", type=float, default=0.995)
    ap.add_argument("--pairing", default="ot", choices=PAIRINGS,
                    help="noise coupling (ot: per-garment exact assignment; independent: the paper)")
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers (OT pairing runs there)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (2 threads on a loaded 2-core box "
                    "were 15x slower than 1)")
    a = ap.parse_args(argv)

    import torch

    torch.set_num_threads(a.threads)
    from conftest_train import make_dataset

    from gp_data.train.config import TrainConfig
    from gp_data.train.data import GarmentDataset
    from gp_data.train.train import train

    out = a.out or Path(tempfile.mkdtemp(prefix="gpf_overfit_"))
    out.mkdir(parents=True, exist_ok=True)
    ds_dir = out / "data"
    if not (ds_dir / "dataset.json").exists():
        ds_dir = make_dataset(ds_dir, max_points=a.max_points)
    ds = GarmentDataset(ds_dir, split="all", normalize=False)
    garments = [{"name": n, "caption": c, "xyz": ds.read(i)[:, 2:5]} for i, (n, c) in
                enumerate(zip(ds.names, ds.captions))]
    print(f"data: {ds_dir} (gpdata build), "
          f"{len(ds)} garments, particles {ds.lengths.tolist()}")
    print("captions:", [g["caption"] for g in garments])

    budget = a.repeat * len(ds) * a.max_points  # the whole (repeated) set in one batch
    cfg = TrainConfig(model="tiny", depth=a.depth, width=a.width, heads=4, max_points=a.max_points,
                      batch_particles=budget, steps=a.steps, warmup_steps=a.warmup, lr=a.lr, lr_schedule="cosine",
                      ema_decay=a.ema, repeat=a.repeat, num_workers=a.workers, ot_jitter=a.ot_jitter, t_sampler=a.t_sampler,
                      t_mean=a.t_mean, t_std=a.t_std, pairing=a.pairing,
                      caption_dropout=0.0, split="all", seed=0, ckpt_every=10**6, keep_checkpoints=0, quiet=True,
                      caption_subsets=not a.full_captions, val_every=0,
                      **({} if a.arch == "paper" else {"norm": "layer", "swiglu": False, "time_scale": 1000.0}))
    SHIFT[0] = a.shift
    run = out / "run"
    if run.exists():
        import shutil

        shutil.rmtree(run)
    train(ds_dir, cfg, run, stop_at=0)  # step-0 checkpoint: the untrained model
    rows = []
    cd0 = evaluate(run, garments, a.sample_steps, use_ema=True)
    sq0 = SQUARED[True]
    rows.append({"step": 0, "loss": float("nan"), "chamfer_ema_cm": cd0, "chamfer_raw_cm": cd0,
                 "chamfer2_ema_cm2": sq0, "train_s": 0.0})
    print(f"{'step':>6} {'loss':>8} {'chamfer_ema_cm':>15} {'chamfer_raw_cm':>15} {'chamfer2_ema_cm2':>17} "
          f"{'train_s':>8}")
    print(f"{0:6d} {'':>8} {cd0:15.3f} {cd0:15.3f} {sq0:17.3f} {0.0:8.1f}")
    step, train_s = 0, 0.0
    while step < a.steps and train_s < a.minutes * 60:
        t = time.perf_counter()
        res = train(ds_dir, cfg, run, resume=True, stop_at=min(a.steps, step + a.eval_every))
        train_s += time.perf_counter() - t
        step = res["step"]
        log = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
        loss = float(np.mean([r["loss"] for r in log[-min(a.eval_every, 100):]]))  # recent steps
        cd_ema = evaluate(run, garments, a.sample_steps, use_ema=True)
        sq_ema = SQUARED[True]
        cd_raw = evaluate(run, garments, a.sample_steps, use_ema=False)
        rows.append({"step": step, "loss": loss, "chamfer_ema_cm": cd_ema, "chamfer_raw_cm": cd_raw,
                     "chamfer2_ema_cm2": sq_ema, "train_s": round(train_s, 1)})
        print(f"{step:6d} {loss:8.4f} {cd_ema:15.3f} {cd_raw:15.3f} {sq_ema:17.3f} {train_s:8.1f}", flush=True)
    with open(out / "overfit.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    best = min(rows[-1]["chamfer_ema_cm"], rows[-1]["chamfer_raw_cm"])
    ratio = cd0 / max(best, 1e-12)
    print(f"untrained {cd0:.3f} cm -> final {best:.3f} cm: {ratio:.1f}x lower ({out / 'overfit.csv'})")
    print(f"squared-distance Chamfer (EMA): {sq0:.2f} cm^2 -> {rows[-1]['chamfer2_ema_cm2']:.2f} cm^2: "
          f"{sq0 / max(rows[-1]['chamfer2_ema_cm2'], 1e-12):.1f}x lower")
    return 0 if ratio >= 10 else 1


if __name__ == "__main__":
    sys.exit(main())
