"""Training PPF on a built data set: :func:`train_ppf`, reached through ``gpdata train`` and
``python -m gp_data.train.train`` (torchrun) whenever the config file holds a ``ppf`` section.

The run folder, checkpoint contents, atomic writes, exact resume, DDP gradient scaling and the
EMA are GPF's (:mod:`gp_data.train.train`, :mod:`gp_data.train.flow`): a checkpoint additionally
carries ``kind = "ppf"``, the pattern-tensor normaliser and the tensor shape. Resuming N/2 + N/2
steps gives the weights and losses of N straight steps on CPU: every draw (particle subset, input
noise, flow noise, time) is a pure function of (seed, epoch, index) and the sampler restarts at
the saved position.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import torch

from gp_data.dataset.io import write_text
from gp_data.errors import ConfigError
from gp_data.train.flow import EMA, interpolate, make_optimizer, make_scheduler
from gp_data.train.ppf import build_ppf
from gp_data.train.ppf_config import PPF_RESUMABLE_FIELDS, PPFConfig
from gp_data.train.ppf_data import PPFBatchSampler, PPFDataset, ppf_collate
from gp_data.train.train import (
    CHECKPOINT_FORMAT,
    init_distributed,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    truncate_log,
)

log = logging.getLogger(__name__)


def as_ppf_config(config) -> PPFConfig:
    if isinstance(config, PPFConfig):
        return config
    if isinstance(config, dict):
        return PPFConfig.from_dict(config.get("ppf", config))
    return PPFConfig.load(config)


def ppf_loss(model, batch: dict, objective: str = "flow") -> torch.Tensor:
    """Per-garment weighted MSE (B,) on a :func:`~gp_data.train.ppf_data.ppf_collate` batch.

    ``flow``: prediction v(X_t, t) against x1 − x0; ``regression``: prediction from zeros at t = 0
    against x1. Weights are the validity masks (:meth:`PatternNormalizer.weights`).
    """
    x1, w, P, Pm = batch["x1"], batch["weights"], batch["particles"], batch["particle_mask"]
    if objective == "regression":
        t = torch.zeros(x1.shape[0], device=x1.device)
        pred, target = model(torch.zeros_like(x1), t, P, Pm), x1
    else:
        t, x0 = batch["t"], batch["x0"]
        pred, target = model(interpolate(x0, x1, t), t, P, Pm), x1 - x0
    err = (pred.float() - target.float()).pow(2) * w
    return err.sum((1, 2, 3)) / w.sum((1, 2, 3)).clamp(min=1.0)


def train_ppf(dataset_dir: str | Path, config, out_dir: str | Path, resume: bool = False,
              stop_at: int | None = None, device: str = "auto") -> dict:
    """Train (or resume) a PPF run; arguments and return value as :func:`gp_data.train.train.train`
    (``n_skipped`` is always 0: patterns are fixed-size and particle subsets are drawn)."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel as DDP
    from tqdm import tqdm

    cfg = as_ppf_config(config)
    device_kind = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    rank, world, local_rank, we_init = init_distributed(device_kind)
    dev = torch.device(f"cuda:{local_rank}" if device_kind == "cuda" else "cpu")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    elif cfg.cpu_threads is not None:
        torch.set_num_threads(cfg.cpu_threads)
    use_amp = dev.type == "cuda" and cfg.mixed_precision in ("auto", "bf16")
    if cfg.mixed_precision == "bf16" and dev.type != "cuda":
        log.warning("mixed_precision='bf16' is CUDA-only; training in float32 on %s", dev)

    out = Path(out_dir)
    ckdir, log_path = out / "checkpoints", out / "log.jsonl"
    last = ckdir / "last.pt"
    if rank == 0:
        ckdir.mkdir(parents=True, exist_ok=True)
    if not resume and last.exists():
        raise ConfigError(f"{out} already holds a run (checkpoints/last.pt); pass resume=True or a new out_dir")

    ck = None
    if resume:
        if not last.exists():
            raise ConfigError(f"resume=True but {last} does not exist")
        ck = load_checkpoint(last)
        if ck.get("kind") != "ppf":
            raise ConfigError(f"{last} is not a PPF checkpoint")
    ds = PPFDataset(dataset_dir, cfg, split=cfg.split,
                    normalizer=None if ck is None else _normalizer(ck))
    if len(ds) * cfg.repeat < world:
        raise ConfigError(f"split {cfg.split!r} of {dataset_dir} has {len(ds)} garments, fewer than {world} processes")
    sampler = PPFBatchSampler(len(ds) * cfg.repeat, cfg.batch_size, seed=cfg.seed, world_size=world, rank=rank)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=ppf_collate,
                                         num_workers=cfg.num_workers, pin_memory=dev.type == "cuda",
                                         persistent_workers=cfg.num_workers > 0)

    torch.manual_seed(cfg.seed)
    model = build_ppf(cfg, ds.shape).to(dev)
    ema = EMA(model, cfg.ema_decay)
    opt = make_optimizer(model, cfg.lr, cfg.betas, cfg.weight_decay)
    sched = make_scheduler(opt, cfg.warmup_steps, cfg.steps, cfg.lr_schedule)
    step, epoch, position = 0, 0, 0
    if ck is not None:
        if ck["dataset_fingerprint"] != ds.fingerprint:
            raise ConfigError(f"{last} was trained on another data set (dataset.json sha256 "
                              f"{ck['dataset_fingerprint'][:12]}… != {ds.fingerprint[:12]}…)")
        bad = {k: v for k, v in PPFConfig.from_dict(ck["config"]).diff(cfg).items() if k not in PPF_RESUMABLE_FIELDS}
        if bad:
            raise ConfigError(f"resume with a different config: {bad} (only {sorted(PPF_RESUMABLE_FIELDS)} may change)")
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        step, epoch, position = int(ck["step"]), int(ck["epoch"]), int(ck["position"])
        set_rng_state(ck["rng"])
        if rank == 0:
            truncate_log(log_path, step)
        ck = None

    if rank == 0:
        write_text(out / "config.json", json.dumps(
            {"kind": "ppf", "ppf": cfg.to_dict(), "dataset": str(Path(dataset_dir).resolve()),
             "dataset_fingerprint": ds.fingerprint, "world_size": world}, indent=2))
        log.info("PPF %s (%s): %.2f M parameters, %d garments, world %d", cfg.dims, cfg.objective,
                 sum(p.numel() for p in model.parameters()) / 1e6, len(ds), world)
    net = DDP(model, device_ids=[dev.index] if dev.type == "cuda" else None) if world > 1 else model
    saved = {"step": step if resume else None}

    def checkpoint():
        saved["step"] = step
        if rank != 0:
            return
        obj = {"format": CHECKPOINT_FORMAT, "kind": "ppf", "step": step, "epoch": epoch, "position": position,
               "model": model.state_dict(), "ema": ema.state_dict(), "optimizer": opt.state_dict(),
               "scheduler": sched.state_dict(), "rng": rng_state(), "config": cfg.to_dict(),
               "dataset_fingerprint": ds.fingerprint, "pattern_normalizer": ds.normalizer.to_dict(),
               "normalizer": ds.particles.normalizer.to_dict(), "shape": list(ds.shape), "world_size": world,
               "text_dim": 0}
        save_checkpoint(obj, ckdir / f"step-{step:07d}.pt")
        save_checkpoint(obj, last)
        olds = sorted(ckdir.glob("step-*.pt"))
        for p in olds[: max(0, len(olds) - cfg.keep_checkpoints)]:
            p.unlink(missing_ok=True)

    end = cfg.steps if stop_at is None else min(cfg.steps, int(stop_at))
    bar = tqdm(total=end, initial=step, disable=cfg.quiet or rank != 0, desc="ppf", dynamic_ncols=True)
    t0 = time.perf_counter()
    last_loss = float("nan")
    try:
        while step < end:
            sampler.set_epoch(epoch, position)
            plan = sampler.global_batches(epoch)
            for batch in loader:
                n_global = len(plan[position])
                b = {k: v.to(dev, non_blocking=True) for k, v in batch.items() if torch.is_tensor(v)}
                with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=use_amp):
                    per = ppf_loss(net, b, cfg.objective)
                loss = per.sum() * (world / n_global)  # per-garment mean of the global batch (gp_data.train.flow)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                gn = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                lr = opt.param_groups[0]["lr"]
                opt.step()
                sched.step()
                ema.update(model)
                step += 1
                position += 1
                if step % cfg.log_every == 0 or step == end:
                    tot = per.detach().sum().float()
                    if world > 1:
                        dist.all_reduce(tot)
                    last_loss = float(tot) / n_global
                    if rank == 0:
                        rec = {"step": step, "epoch": epoch, "loss": last_loss, "grad_norm": float(gn), "lr": lr,
                               "garments": n_global, "elapsed_s": round(time.perf_counter() - t0, 3)}
                        with open(log_path, "a") as f:
                            f.write(json.dumps(rec) + "\n")
                        bar.set_postfix(loss=f"{last_loss:.4f}", epoch=epoch)
                bar.update(1)
                if step % cfg.ckpt_every == 0 or step == end:
                    checkpoint()
                if step >= end:
                    break
            else:
                epoch, position = epoch + 1, 0
                continue
            break
        if saved["step"] != step:
            checkpoint()
    finally:
        bar.close()
        if world > 1:
            dist.barrier()
        if we_init:
            dist.destroy_process_group()
    return {"step": step, "loss": last_loss, "checkpoint": str(last), "log": str(log_path), "n_skipped": 0,
            "world_size": world, "n_garments": len(ds)}


def _normalizer(ck: dict):
    from gp_data.train.ppf_data import PatternNormalizer

    return PatternNormalizer.from_dict(ck["pattern_normalizer"])

