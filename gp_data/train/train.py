"""Training GPF on a built data set: :func:`train` (library) and :func:`main` (``python -m gp_data.train.train``).

Single process::

    train("data/gcd", TrainConfig.load("configs/tiny.json"), "runs/tiny")

Several processes (DistributedDataParallel; gloo on CPU, nccl on CUDA; initialised from the
``RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` environment that torchrun sets)::

    torchrun --standalone --nproc_per_node 2 -m gp_data.train.train DATASET --config FILE --out RUN_DIR

Run folder
----------
``config.json``                 the TrainConfig and data-set fingerprint of the run
``log.jsonl``                   one line per logged step: step, epoch, loss (per-garment mean over the
                                global batch), grad_norm, lr, garments, particles, elapsed_s; every
                                ``val_every`` steps also ``val_loss`` (val split, fixed noise)
``tensorboard/``                the same curves for TensorBoard (when ``tensorboard`` is installed)
``checkpoints/last.pt``         latest checkpoint; ``step-NNNNNNN.pt`` the last ``keep_checkpoints``

A checkpoint holds model, EMA, optimizer, scheduler, step, sampler epoch/position, RNG states,
the TrainConfig, the normaliser and the data-set fingerprint (sha256 of dataset.json); it is written
to a temporary file and moved into place with ``os.replace``. ``resume=True`` continues the same run
exactly: the flow noise is a pure function of (seed, epoch, garment) and the sampler restarts at the
saved position, so N steps straight and N/2 + resume + N/2 give bit-identical losses and weights on CPU.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gp_data.dataset.io import append_line, atomic_write, remove_temps, write_text
from gp_data.errors import ConfigError, GPDataError, os_error_line
from gp_data.train.config import RESUMABLE_FIELDS, TrainConfig
from gp_data.train.data import GarmentDataset, Key, TokenBudgetBatchSampler, pad_collate
from gp_data.train.flow import (
    EMA,
    FlowNoise,
    flow_loss,
    make_optimizer,
    make_scheduler,
    use_autocast,
)
from gp_data.train.models import build_model
from gp_data.train.text import condition, get_encoder

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "gp_data.train/2"
LEGACY_FORMATS = {"gp_data.train/1": {"norm": "layer", "time_scale": 1000.0, "swiglu": False,
                                      "null_caption": "learned", "pad_tokens": "batch", "caption_subsets": False}}
"""Older checkpoint formats and the values their configs had implicitly (format 1 predates RMSNorm,
t in [0, 1], SwiGLU by default, caption subsets and the empty-caption scheme)."""
# What every reader of a checkpoint needs, and the type each must have.
CHECKPOINT_KEYS = {"step": int, "model": dict, "config": dict, "normalizer": dict, "text_dim": int}


# ----------------------------------------------------------------------------- helpers
def as_config(config) -> TrainConfig:
    """A TrainConfig from a config, dict or file; a PPF config (``ppf`` section) stays a PPFConfig."""
    from gp_data.train.ppf_config import PPFConfig, load_config

    if isinstance(config, (TrainConfig, PPFConfig)):
        return config
    if config is None:
        return TrainConfig()
    if isinstance(config, dict):
        if "ppf" in config:
            return PPFConfig.from_dict(config["ppf"])
        return TrainConfig.from_dict(config.get("train", config))
    return load_config(config)


def save_checkpoint(obj: dict, path: Path) -> None:
    """torch.save, atomically (:func:`gp_data.dataset.io.atomic_write`: never a half-written file)."""
    with atomic_write(path) as tmp:
        torch.save(obj, tmp)


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"no checkpoint at {path}")
    import pickle

    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError,
            KeyError, IndexError, UnicodeDecodeError) as exc:
        # weights_only refuses code; whatever else torch says (its advice to load with
        # weights_only=False included) must not reach the user as the way out
        raise ConfigError(f"{path} is not a readable {CHECKPOINT_FORMAT} checkpoint ({type(exc).__name__}; "
                          "corrupt, truncated, or not written by gp_data)") from None
    fmt = ck.get("format") if isinstance(ck, dict) else None
    if fmt in LEGACY_FORMATS and isinstance(ck.get("config"), dict):  # what the old config left implicit
        ck["config"] = {**LEGACY_FORMATS[fmt], **ck["config"]}
    elif fmt != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    bad = [f"{k} ({'missing' if k not in ck else type(ck[k]).__name__})" for k, t in CHECKPOINT_KEYS.items()
           if not isinstance(ck.get(k), t)]
    if bad:
        raise ConfigError(f"{path} is a damaged {CHECKPOINT_FORMAT} checkpoint: wrong or missing {', '.join(bad)}")
    return ck


def rng_state() -> dict:
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    st = {"torch": torch.get_rng_state(), "python": random.getstate(),
          "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss))}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict) -> None:
    torch.set_rng_state(st["torch"])
    random.setstate(tuple(x if not isinstance(x, list) else tuple(x) for x in st["python"]))
    kind, keys, pos, has_gauss, gauss = st["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def init_distributed(device_kind: str):
    """(rank, world_size, local_rank, we_initialised) from torchrun's environment (1 process otherwise)."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0, False
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), False
    backend = "nccl" if device_kind == "cuda" else "gloo"
    dist.init_process_group(backend=backend, init_method="env://")
    return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), True


def _remove_partial_writes(out: Path, ckdir: Path) -> None:
    """Delete the temporary files of writes a killed run left (:func:`gp_data.dataset.io.temp_path` names)."""
    remove_temps(out)
    remove_temps(ckdir)


def _resume_checkpoint(ckdir: Path, last: Path) -> dict:
    """The checkpoint to resume from: ``last.pt``, or, when a kill came before the first
    ``last.pt`` was in place (or it is damaged), the newest complete ``step-*.pt``."""
    tried = []
    for p in [last, *sorted(ckdir.glob("step-*.pt"), reverse=True)]:
        if not p.exists():
            continue
        try:
            ck = load_checkpoint(p)
        except ConfigError as exc:
            tried.append(str(exc))
            continue
        if p != last:
            log.warning("resuming from %s (%s)", p, "; ".join(tried) or f"{last.name} is missing")
        return ck
    raise ConfigError(f"resume=True but {ckdir} holds no usable checkpoint" + (f": {'; '.join(tried)}" if tried else ""))


def _last_logged_loss(path: Path, step: int) -> float:
    """The loss logged at ``step`` or before (what a resumed, already finished run reports)."""
    loss = float("nan")
    if path.exists():
        for ln in path.read_text().splitlines():
            try:
                rec = json.loads(ln)
            except ValueError:
                continue
            if rec.get("step", step + 1) <= step:
                loss = float(rec["loss"])
    return loss


def truncate_log(path: Path, step: int) -> None:
    """Keep only the log lines up to ``step`` (a crash may have logged past the last checkpoint)."""
    if not path.exists():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
    write_text(path, "".join(ln + "\n" for ln in keep))


# ----------------------------------------------------------------------------- validation
def validation_items(dataset_dir, cfg: TrainConfig) -> list[dict]:
    """Fixed validation items: up to ``val_garments`` garments of the ``val`` split (a seeded subset)
    with their flow noise, time and caption drawn once (epoch 0 of seed + 1, no caption dropout), so
    :func:`validation_loss` measures the same problem at every step. [] when the split is empty."""
    if cfg.val_every <= 0:
        return []
    noise = FlowNoise.from_config(cfg.replace(seed=cfg.seed + 1, caption_dropout=0.0))
    ds = GarmentDataset(dataset_dir, split="val", max_points=cfg.max_points, rowgroup_cache_mb=cfg.rowgroup_cache_mb,
                        noise=noise)
    idx = np.arange(len(ds))
    if len(idx) > cfg.val_garments:
        idx = np.sort(np.random.default_rng(cfg.seed).choice(len(idx), cfg.val_garments, replace=False))
    return [ds[Key(int(i), 0)] for i in idx]


@torch.no_grad()
def validation_loss(model, items: list[dict], encoder, cfg: TrainConfig, dev, use_amp: bool) -> float:
    """Mean per-garment flow loss of ``model`` on :func:`validation_items`, in batches of
    ``batch_particles`` padded particles."""
    was_training = model.training
    model.eval()
    total, start = 0.0, 0
    while start < len(items):
        stop = start + 1
        while stop < len(items) and (stop + 1 - start) * max(len(it["particles"]) for it in items[start:stop + 1]) \
                <= cfg.batch_particles:
            stop += 1
        batch = pad_collate(items[start:stop])
        b = {k: batch[k].to(dev) for k in ("particles", "x0", "t", "mask")}
        tokens, tmask, keep = condition(encoder, cfg.null_mode, batch["caption"], batch["keep"], dev)
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=use_amp):
            total += float(flow_loss(model, b, tokens, tmask, keep).sum())
        start = stop
    model.train(was_training)
    return total / max(1, len(items))


def _tensorboard(out: Path, enabled: bool):
    """A SummaryWriter in ``out/tensorboard``, or None (disabled, or the package is not installed)."""
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # torch's writer needs the separate `tensorboard` package
        log.info("tensorboard is not installed: curves only in log.jsonl (pip install tensorboard)")
        return None
    return SummaryWriter(str(out / "tensorboard"))


# ----------------------------------------------------------------------------- train
@dataclass
class _State:
    """What a checkpoint holds besides the configuration: the model, its EMA, the optimiser and
    the loop's position (step, sampler epoch and position)."""

    model: torch.nn.Module
    ema: EMA
    opt: torch.optim.Optimizer
    sched: object
    step: int = 0
    epoch: int = 0
    position: int = 0


def _devices(cfg: TrainConfig, device: str):
    """(dev, rank, world, we_initialised, use_amp) for ``device`` (``auto``, ``cpu``, ``cuda``)."""
    kind = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    rank, world, local_rank, we_init = init_distributed(kind)
    dev = torch.device(f"cuda:{local_rank}" if kind == "cuda" else "cpu")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if cfg.mixed_precision == "bf16" and dev.type != "cuda":
        log.warning("mixed_precision='bf16' is CUDA-only; training in float32 on %s", dev)
    return dev, rank, world, we_init, use_autocast(dev, cfg.mixed_precision)


def _data(dataset_dir, cfg: TrainConfig, rank: int, world: int, dev):
    """(dataset, sampler, loader) of the training split."""
    import torch.distributed as dist

    def open_dataset():
        return GarmentDataset(dataset_dir, split=cfg.split, max_points=cfg.max_points, cache_dir=cfg.cache_dir,
                              rowgroup_cache_mb=cfg.rowgroup_cache_mb, noise=FlowNoise.from_config(cfg))

    if world > 1 and cfg.cache_dir:  # rank 0 builds the flat cache, the others then open it
        ds = open_dataset() if rank == 0 else None
        dist.barrier()
        if ds is None:
            ds = open_dataset()
    else:
        ds = open_dataset()
    if len(ds) < world:
        raise ConfigError(f"split {cfg.split!r} of {dataset_dir} has {len(ds)} usable garments, "
                          f"fewer than {world} processes")
    # repeat > 1: sampler indices j in [0, repeat · G) name garment j mod G with noise of its own (GarmentDataset).
    sampler = TokenBudgetBatchSampler(np.tile(ds.lengths, cfg.repeat), cfg.batch_particles, seed=cfg.seed,
                                      world_size=world, rank=rank, max_points=cfg.max_points,
                                      sort_window=cfg.sort_window, with_epoch=True, shuffle_block=cfg.shuffle_block,
                                      storage_key=np.tile(ds.storage_key, cfg.repeat))
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=pad_collate,
                                         num_workers=cfg.num_workers, pin_memory=dev.type == "cuda",
                                         persistent_workers=cfg.num_workers > 0)
    return ds, sampler, loader


def _restore(st: _State, ck: dict, cfg: TrainConfig, fingerprint: str, last: Path) -> None:
    """Load a resume checkpoint into ``st`` after checking its data set and config."""
    if ck["dataset_fingerprint"] != fingerprint:
        raise ConfigError(f"{last} was trained on another data set (dataset.json sha256 "
                          f"{ck['dataset_fingerprint'][:12]}… != {fingerprint[:12]}…)")
    saved = TrainConfig.from_dict(ck["config"])
    bad = {k: v for k, v in saved.diff(cfg).items() if k not in RESUMABLE_FIELDS}
    if bad:
        raise ConfigError(f"resume with a different config: {bad} (only {sorted(RESUMABLE_FIELDS)} may change)")
    st.model.load_state_dict(ck["model"])
    st.ema.load_state_dict(ck["ema"])
    st.opt.load_state_dict(ck["optimizer"])
    st.sched.load_state_dict(ck["scheduler"])
    st.step, st.epoch, st.position = int(ck["step"]), int(ck["epoch"]), int(ck["position"])
    set_rng_state(ck["rng"])


def _checkpoint(st: _State, cfg: TrainConfig, ds, text_dim: int, world: int, ckdir: Path, last: Path) -> None:
    """``step-NNNNNNN.pt`` and ``last.pt`` (atomic), pruned to ``keep_checkpoints`` step files."""
    obj = {
        "format": CHECKPOINT_FORMAT, "step": st.step, "epoch": st.epoch, "position": st.position,
        "model": st.model.state_dict(), "ema": st.ema.state_dict(), "optimizer": st.opt.state_dict(),
        "scheduler": st.sched.state_dict(), "rng": rng_state(), "config": cfg.to_dict(),
        "dataset_fingerprint": ds.fingerprint, "normalizer": ds.normalizer.to_dict(),
        "text_dim": text_dim, "world_size": world,
    }
    save_checkpoint(obj, ckdir / f"step-{st.step:07d}.pt")
    # last.pt is a second atomic copy rather than a link: survives pruning and copying the folder.
    save_checkpoint(obj, last)
    olds = sorted(ckdir.glob("step-*.pt"))
    for p in olds[: max(0, len(olds) - cfg.keep_checkpoints)]:
        p.unlink(missing_ok=True)


def _log(log_path: Path, board, rec: dict) -> None:
    """One log.jsonl line (fsynced per line: survives a crash) and the TensorBoard scalars."""
    append_line(log_path, json.dumps(rec))
    if board is not None:
        for k in ("loss", "val_loss", "grad_norm", "lr"):
            if k in rec:
                board.add_scalar("val/loss" if k == "val_loss" else f"train/{k}", rec[k], rec["step"])


def train(dataset_dir: str | Path, config, out_dir: str | Path, resume: bool = False,
          stop_at: int | None = None, device: str = "auto") -> dict:
    """Train (or resume) a GPF run.

    Parameters
    ----------
    dataset_dir : a built data set (``gp_data/1``)
    config : TrainConfig, dict, or path of a JSON/YAML file
    out_dir : run folder (created); refuses to overwrite an existing run unless ``resume``
    resume : continue from ``out_dir/checkpoints/last.pt`` (same config except RESUMABLE_FIELDS,
        same data set)
    stop_at : stop (with a checkpoint) after this global step, before ``config.steps`` — for
        time-boxed jobs; resuming later continues the identical run
    device : ``auto`` (CUDA when available), ``cpu`` or ``cuda``

    Returns
    -------
    dict: ``step``, ``loss`` (last logged), ``checkpoint``, ``log``, ``n_skipped`` (garments above
    max_points), ``world_size``, ``n_garments``
    """
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel as DDP
    from tqdm import tqdm

    cfg = as_config(config)
    if not isinstance(cfg, TrainConfig):  # the model kind of the config: PPF (gp_data.train.ppf_train)
        from gp_data.train.ppf_train import train_ppf

        return train_ppf(dataset_dir, cfg, out_dir, resume=resume, stop_at=stop_at, device=device)
    dev, rank, world, we_init, use_amp = _devices(cfg, device)
    out = Path(out_dir)
    ckdir, log_path = out / "checkpoints", out / "log.jsonl"
    last = ckdir / "last.pt"
    if rank == 0:
        ckdir.mkdir(parents=True, exist_ok=True)
        _remove_partial_writes(out, ckdir)
    if not resume and (last.exists() or any(ckdir.glob("step-*.pt"))):
        raise ConfigError(f"{out} already holds a run (checkpoints/); pass resume=True (--resume) "
                          "to continue it, or a new out_dir (--out)")
    ds, sampler, loader = _data(dataset_dir, cfg, rank, world, dev)
    encoder = get_encoder(cfg.text_encoder, cfg)
    text_dim = 0 if cfg.text_encoder == "none" else encoder.dim

    torch.manual_seed(cfg.seed)
    model = build_model(cfg, text_dim=text_dim).to(dev)
    opt = make_optimizer(model, cfg.lr, cfg.betas, cfg.weight_decay)
    st = _State(model, EMA(model, cfg.ema_decay), opt, make_scheduler(opt, cfg.warmup_steps, cfg.steps,
                                                                        cfg.lr_schedule))
    if resume:
        _restore(st, _resume_checkpoint(ckdir, last), cfg, ds.fingerprint, last)
        if rank == 0:
            truncate_log(log_path, st.step)
    val_items = validation_items(dataset_dir, cfg) if rank == 0 else []
    board = _tensorboard(out, cfg.tensorboard) if rank == 0 else None
    if rank == 0:
        write_text(out / "config.json", json.dumps(
            {"train": cfg.to_dict(),
             "dataset": str(dataset_dir) if "://" in str(dataset_dir) else str(Path(dataset_dir).resolve()),
             "dataset_fingerprint": ds.fingerprint, "world_size": world}, indent=2))
        log.info("GPF %s: %.2f M parameters, %d garments (%d skipped above max_points=%d), world %d",
                 cfg.dims, sum(p.numel() for p in model.parameters()) / 1e6, len(ds), ds.n_skipped,
                 cfg.max_points, world)
    net = DDP(model, device_ids=[dev.index] if dev.type == "cuda" else None) if world > 1 else model
    saved_step = st.step if resume else None

    def checkpoint():
        nonlocal saved_step
        saved_step = st.step
        if rank == 0:
            _checkpoint(st, cfg, ds, text_dim, world, ckdir, last)

    end = cfg.steps if stop_at is None else min(cfg.steps, int(stop_at))
    bar = tqdm(total=end, initial=st.step, disable=cfg.quiet or rank != 0, desc="gpf", dynamic_ncols=True)
    t0 = time.perf_counter()
    last_loss = _last_logged_loss(log_path, st.step) if resume else float("nan")  # a finished run resumed
    try:
        while st.step < end:
            sampler.set_epoch(st.epoch, st.position)
            plan = sampler.global_batches(st.epoch)
            for batch in loader:
                gb = plan[st.position]
                per, gn, lr = _optimiser_step(st, net, batch, encoder, cfg, dev, use_amp, world / len(gb))
                st.step += 1
                st.position += 1
                val_due = bool(val_items) and (st.step % cfg.val_every == 0 or st.step == end)
                if st.step % cfg.log_every == 0 or st.step == end or val_due:
                    tot = per.detach().sum().float()
                    if world > 1:
                        dist.all_reduce(tot)
                    last_loss = float(tot) / len(gb)
                    if rank == 0:
                        rec = {"step": st.step, "epoch": st.epoch, "loss": last_loss, "grad_norm": float(gn),
                               "lr": lr, "garments": len(gb), "particles": int(sampler.lengths[gb].sum()),
                               "elapsed_s": round(time.perf_counter() - t0, 3)}
                        if val_due:
                            rec["val_loss"] = validation_loss(model, val_items, encoder, cfg, dev, use_amp)
                        _log(log_path, board, rec)
                        bar.set_postfix(loss=f"{last_loss:.4f}", epoch=st.epoch)
                bar.update(1)
                if st.step % cfg.ckpt_every == 0 or st.step == end:
                    checkpoint()
                if st.step >= end:
                    break
            else:  # epoch exhausted
                st.epoch, st.position = st.epoch + 1, 0
                continue
            break
        if saved_step != st.step:  # e.g. steps=0: an initialised run to sample baselines from
            checkpoint()
    finally:
        bar.close()
        if board is not None:
            board.close()
        if world > 1:
            dist.barrier()
        if we_init:
            dist.destroy_process_group()
    return {"step": st.step, "loss": last_loss, "checkpoint": str(last), "log": str(log_path),
            "n_skipped": ds.n_skipped, "world_size": world, "n_garments": len(ds)}


def _optimiser_step(st: _State, net, batch: dict, encoder, cfg: TrainConfig, dev, use_amp: bool, scale: float):
    """One optimiser step on a local batch: returns (per-garment losses (B_local,), grad norm, lr used).

    ``scale`` = world / n_global: DDP averages gradients over ranks, and scaling the summed
    per-garment losses by it turns that average into the per-garment mean over the whole global
    batch (see gp_data.train.flow).
    """
    b = {"particles": batch["particles"].to(dev, non_blocking=True), "x0": batch["x0"].to(dev, non_blocking=True),
         "t": batch["t"].to(dev), "mask": batch["mask"].to(dev, non_blocking=True)}
    tokens, tmask, keep = condition(encoder, cfg.null_mode, batch["caption"], batch["keep"], dev)
    with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=use_amp):
        per = flow_loss(net, b, tokens, tmask, keep)  # (B_local,) float32
    st.opt.zero_grad(set_to_none=True)
    (per.sum() * scale).backward()
    gn = torch.nn.utils.clip_grad_norm_(st.model.parameters(), cfg.grad_clip)
    lr = st.opt.param_groups[0]["lr"]
    st.opt.step()
    st.sched.step()
    st.ema.update(st.model)
    return per, gn, lr


def summary_line(result: dict) -> str:
    """The one-line summary of a :func:`train` result (``gpdata train`` and torchrun print it)."""
    return (f"step {result['step']}, loss {result['loss']:.4f}, {result['n_garments']} garments "
            f"({result['n_skipped']} skipped above max_points), {result.get('world_size', 1)} process(es) "
            f"-> {result['checkpoint']}")


# ----------------------------------------------------------------------------- CLI (torchrun)
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gp_data.train.train",
                                description="Train GPF (or PPF, for a config with a 'ppf' section) on a built data set.")
    p.add_argument("dataset", help="data-set folder (holds dataset.json)")
    p.add_argument("--config", help="TrainConfig JSON/YAML file")
    p.add_argument("--out", default="run", help="run folder (default: ./run)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--stop-at", type=int, default=None, help="stop after this step (resumable)")
    p.add_argument("--steps", type=int, default=None, help="override config.steps")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from gp_data.train.ppf_config import load_config

    try:  # under torchrun too, a user's mistake is one line per rank, not a traceback
        cfg = load_config(a.config, steps=a.steps, quiet=True if a.quiet else None)  # GPF or PPF
        res = train(a.dataset, cfg, a.out, resume=a.resume, stop_at=a.stop_at, device=a.device)
    except GPDataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {os_error_line(exc, [a.out])}", file=sys.stderr)
        return 1
    if int(os.environ.get("RANK", "0")) == 0:
        print(summary_line(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
