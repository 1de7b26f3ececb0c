"""Objective-guided editing on CPU: time per edit against the particle count, the opt_n trade-off
between fidelity and diversity, and the Sinkhorn EMD against the exact one.

Data: the 5 draped fixtures of tests/data/sim built by ``gp_data.dataset.build.build_dataset`` with at most
``--max-points`` particles; a tiny GPF is trained on them for ``--train-steps`` steps (or ``--run``
reuses a run folder). The observation of every edit is a real garment (the dress rand_R88D5W5AG0):

1. ``time``: seconds per edit (``pointcloud``: EMD on x, y, z, the ``auto`` solver — exact
   assignment up to 256 points, warm-started Sinkhorn above; ``complete``: one-sided Chamfer to the
   upper half of the dress) for N in ``--sizes``, T = ``--sample-steps``, stop_t 0.8, the loss's
   default opt_n / lr; with the unguided sampling time and the share spent in the objective.
2. ``opt_n``: for opt_n in {1, 2, 4} (EMD, N = ``--trade-points``), the final objective and the
   diversity of ``--samples`` samples (mean pairwise symmetric Chamfer distance between them, cm²),
   against unguided sampling from the same seeds.
3. ``emd``: Sinkhorn (torch, float32, this module's defaults and a sweep of rel_eps) against the exact
   assignment (scipy) on two real garments resampled to N points: relative error and seconds, and the
   iterations of a warm restart after moving the points by 0.5 cm.

    python benchmarks/edit.py --out /tmp/gpf_edit

Prints the tables and writes ``OUT/edit.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def build_and_train(work: Path, max_points: int, steps: int) -> tuple[Path, Path]:
    from gp_data.config import BuildConfig
    from gp_data.dataset.build import build_dataset
    from gp_data.train.config import TrainConfig
    from gp_data.train.train import train

    ds = work / "ds"
    if not (ds / "dataset.json").exists():
        build_dataset(REPO / "tests" / "data" / "sim", ds, config=BuildConfig(max_particles=max_points), jobs=1,
                      progress=False)
    run = work / "run"
    if not (run / "checkpoints" / "last.pt").exists():
        cfg = TrainConfig(model="tiny", max_points=max_points, batch_particles=5 * max_points, steps=steps,
                          warmup_steps=20, lr=3e-3, ema_decay=0.95, caption_dropout=0.2, split="all",
                          ckpt_every=10**9, quiet=True, seed=0)
        t = time.perf_counter()
        train(ds, cfg, run, device="cpu")
        print(f"trained {steps} steps in {time.perf_counter() - t:.0f} s", flush=True)
    return ds, run


def garments(ds: Path) -> dict[str, np.ndarray]:
    from gp_data.train.data import GarmentDataset

    d = GarmentDataset(ds, split="all", normalize=False)
    return {n: d.read(i).astype(np.float64) for i, n in enumerate(d.names)}


def bench_time(run, dress: np.ndarray, sizes, steps: int, seed: int) -> list[dict]:
    from gp_data.train import edit as E

    xyz = dress[:, 2:5]
    rows = []
    for n in sizes:
        for task, obs in (("pointcloud", xyz), ("complete", xyz[xyz[:, 1] > np.median(xyz[:, 1])])):
            obj = E.make_objective(task, obs, seed=seed)
            g = E.guided_sample(run, obj, n_points=n, stop_t=0.8, steps=steps, seed=seed)
            u = E.guided_sample(run, obj, n_points=n, stop_t=-1.0, steps=steps, seed=seed)
            row = {"task": task, "n_points": n, "loss": obj.loss,
                   "method": obj.emd_method(n) if obj.loss == "emd" else "nearest",
                   "seconds": g["seconds"], "objective_seconds": g["objective_seconds"],
                   "unguided_seconds": u["seconds"], "objective": g["objective"][0],
                   "objective_unguided": u["objective"][0]}
            st = obj._states.get(0)
            if st is not None and st.history:
                row["sinkhorn_iterations_mean"] = float(np.mean(st.history))
            rows.append(row)
            print(f"  {task:10s} N={n:5d} {row['method']:9s} {row['seconds']:7.2f} s/edit "
                  f"(objective {row['objective_seconds']:6.2f} s, unguided {row['unguided_seconds']:5.2f} s) "
                  f"L {row['objective']:.3f} vs {row['objective_unguided']:.3f}"
                  + (f"  sinkhorn it/call {row['sinkhorn_iterations_mean']:.0f}" if "sinkhorn_iterations_mean" in row
                     else ""), flush=True)
    return rows


def bench_opt_n(run, dress: np.ndarray, n: int, samples: int, steps: int, seed: int) -> list[dict]:
    from gp_data.analysis import metrics
    from gp_data.train import edit as E

    obj = E.make_objective("pointcloud", dress[:, 2:5], seed=seed)
    rows = []
    for opt_n in (0, 1, 2, 4):
        r = E.guided_sample(run, obj, n_points=n, stop_t=0.8 if opt_n else -1.0, opt_n=opt_n, steps=steps,
                            seed=seed, n_samples=samples)
        d = metrics.pairwise_chamfer([p for p in r["xyz"]])
        div = float(d[np.triu_indices(samples, 1)].mean())
        row = {"opt_n": opt_n, "objective_mean": float(np.mean(r["objective"])),
               "objective": r["objective"], "diversity_cm2": div, "seconds": r["seconds"]}
        rows.append(row)
        print(f"  opt_n {opt_n} {'(unguided)' if not opt_n else '          '} EMD {row['objective_mean']:6.3f} cm  "
              f"diversity {div:8.2f} cm²  ({r['seconds']:.1f} s)", flush=True)
    return rows


def bench_emd(gs: dict[str, np.ndarray], sizes, seed: int) -> list[dict]:
    import torch

    from gp_data.analysis import metrics
    from gp_data.analysis import metrics_torch as MT

    names = sorted(gs)
    rng = np.random.default_rng(seed)
    rows = []
    for n in sizes:
        a = metrics.resample(gs[names[0]][:, 2:5], n, rng)
        b = metrics.resample(gs[names[-1]][:, 2:5], n, rng)
        ta, tb = torch.from_numpy(a).float(), torch.from_numpy(b).float()
        t = time.perf_counter()
        exact = float(MT.emd_exact(ta, tb))
        t_exact = time.perf_counter() - t
        for rel in (1e-3, 2e-3, 5e-3, 1e-2):
            st = MT.SinkhornState()
            t = time.perf_counter()
            v = float(MT.emd_sinkhorn(ta, tb, rel_eps=rel, state=st))
            t_sk = time.perf_counter() - t
            it_cold = st.iterations
            t = time.perf_counter()
            MT.emd_sinkhorn(ta + 0.5, tb, state=st)
            t_warm = time.perf_counter() - t
            row = {"n_points": n, "rel_eps": rel, "exact_cm": exact, "exact_seconds": t_exact, "sinkhorn_cm": v,
                   "rel_error": v / exact - 1, "sinkhorn_seconds": t_sk, "iterations": it_cold,
                   "warm_iterations": st.iterations, "warm_seconds": t_warm}
            rows.append(row)
            print(f"  N={n:5d} exact {exact:7.3f} cm {t_exact:6.3f} s | rel_eps {rel:.0e}: {v:7.3f} cm "
                  f"({100 * row['rel_error']:+.2f} %) {t_sk:6.3f} s, {it_cold} it; warm {st.iterations} it "
                  f"{t_warm:.3f} s", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--run", type=Path, default=None, help="use this run folder instead of training one")
    ap.add_argument("--dataset", type=Path, default=None, help="with --run: the data set it was trained on")
    ap.add_argument("--max-points", type=int, default=2048)
    ap.add_argument("--train-steps", type=int, default=300)
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024, 2048])
    ap.add_argument("--sample-steps", type=int, default=100, help="T (the paper: 250-1000; time scales with it)")
    ap.add_argument("--trade-points", type=int, default=512)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (oversubscribed cores are much slower)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["time", "opt_n", "emd"])
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    work = a.out or Path(tempfile.mkdtemp(prefix="gpf_edit_"))
    work.mkdir(parents=True, exist_ok=True)
    if a.run is not None:
        run_dir, ds = a.run, a.dataset
        if ds is None:
            ds = Path(json.loads((a.run / "config.json").read_text())["dataset"])
    else:
        ds, run_dir = build_and_train(work, a.max_points, a.train_steps)
    from gp_data.train.sample import load_run

    run = load_run(run_dir)
    gs = garments(ds)
    dress = gs.get("rand_R88D5W5AG0", next(iter(gs.values())))
    res = {"device": "cpu", "threads": a.threads, "torch": torch.__version__, "sample_steps": a.sample_steps,
           "train_steps": a.train_steps if a.run is None else None, "dress_particles": len(dress)}
    if "time" not in a.skip:
        print(f"seconds per edit (T = {a.sample_steps}, stop_t 0.8, default opt_n / lr):")
        res["time"] = bench_time(run, dress, [n for n in a.sizes if n <= run.config.max_points], a.sample_steps,
                                 a.seed)
    if "opt_n" not in a.skip:
        print(f"opt_n trade-off (pointcloud EMD, N = {a.trade_points}, {a.samples} seeds):")
        res["opt_n"] = bench_opt_n(run, dress, a.trade_points, a.samples, a.sample_steps, a.seed)
    if "emd" not in a.skip:
        print("Sinkhorn vs exact EMD (two real garments):")
        res["emd"] = bench_emd(gs, a.sizes, a.seed)
    (work / "edit.json").write_text(json.dumps(res, indent=2))
    print(f"-> {work / 'edit.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
