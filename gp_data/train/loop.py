"""The one training loop of gp_data, shared by GPF and PPF: devices and torchrun/DDP, the AdamW
optimiser, warm-up schedule and EMA of a :class:`gp_data.train.config.RunConfig`, atomic
checkpoints holding the config and data-set fingerprint, exact resume, logging.

A model kind supplies a :class:`Job` (GPF: :class:`gp_data.train.train.GPFJob`; PPF:
:class:`gp_data.train.ppf_train.PPFJob`): its data set, sampler and loader, its model, the
per-garment loss of a batch and what its checkpoint adds. :func:`run` does the rest.

Run folder
----------
``config.json``           the run's config, model kind and data-set fingerprint
``log.jsonl``             one fsynced line per logged step: step, epoch, loss (per-garment mean over
                          the global batch), grad_norm, lr, garments, elapsed_s, and the job's fields
``tensorboard/``          the same curves (when ``tensorboard`` is installed and the config asks)
``checkpoints/last.pt``   latest checkpoint; ``step-NNNNNNN.pt`` the last ``keep_checkpoints``

``resume=True`` continues the same run exactly: every draw of the data (noise, times, subsets) is a
pure function of (seed, epoch, index) and the sampler restarts at the saved position, so N steps
straight and N/2 + resume + N/2 give bit-identical losses and weights on CPU.
"""
from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from gp_data.dataset.io import append_line, write_text
from gp_data.errors import ConfigError
from gp_data.train.checkpoint import (
    CHECKPOINT_FORMAT,
    last_logged_loss,
    remove_partial_writes,
    resume_checkpoint,
    rng_state,
    set_rng_state,
    truncate_log,
    write_checkpoints,
)
from gp_data.train.config import RunConfig
from gp_data.train.flow import (
    EMA,
    bf16_autocast,
    make_optimizer,
    make_scheduler,
    use_autocast,
)

log = logging.getLogger(__name__)


class Job:
    """What one model kind adds to :func:`run`. Subclasses set ``kind`` and ``cfg`` and implement
    the methods that raise here."""

    kind = ""
    cfg: RunConfig
    tensorboard = False
    n_skipped = 0
    """Garments the data set leaves out (GPF: above max_points), set by :meth:`open_data`."""

    def open_data(self, dataset_dir, rank: int, world: int, dev: torch.device, ck: dict | None):
        """(dataset, sampler, loader): ``dataset.fingerprint`` is the data set's hash; the sampler has
        ``set_epoch(epoch, position)`` and ``global_batches(epoch)`` (rank-independent); ``ck`` is the
        resume checkpoint (None on a fresh run)."""
        raise NotImplementedError

    def build_model(self) -> torch.nn.Module:
        raise NotImplementedError

    def inputs(self, batch: dict, dev: torch.device):
        """A loader batch on ``dev``, in the form :meth:`loss` takes (outside autocast)."""
        raise NotImplementedError

    def loss(self, net, inputs) -> torch.Tensor:
        """Per-garment losses (B_local,) float32 of ``net`` on :meth:`inputs`' result."""
        raise NotImplementedError

    def checkpoint_fields(self, ds) -> dict:
        """What this kind's checkpoints carry besides the loop's (normalisers, dimensions)."""
        return {}

    def log_fields(self, model, global_batch, due: bool) -> dict:
        """Extra fields of a log line for ``global_batch`` (indices); ``due`` on validation steps."""
        return {}

    def validation_due(self, step: int, end: int) -> bool:
        """Whether ``step`` logs a validation figure (the same answer on every rank)."""
        return False

    def describe(self, model, ds, world: int) -> str:
        n = sum(p.numel() for p in model.parameters()) / 1e6
        return f"{self.kind.upper()} {self.cfg.dims}: {n:.2f} M parameters, {len(ds)} garments, world {world}"


@dataclass
class RunState:
    """What a checkpoint holds besides the configuration: the model, its EMA, the optimiser and
    the loop's position (step, sampler epoch and position)."""

    model: torch.nn.Module
    ema: EMA
    opt: torch.optim.Optimizer
    sched: object
    step: int = 0
    epoch: int = 0
    position: int = 0

    @classmethod
    def fresh(cls, model: torch.nn.Module, cfg: RunConfig) -> RunState:
        """The optimiser (AdamW), schedule (warm-up, then constant or cosine) and EMA of ``cfg``."""
        opt = make_optimizer(model, cfg.lr, cfg.betas, cfg.weight_decay)
        return cls(model, EMA(model, cfg.ema_decay), opt,
                   make_scheduler(opt, cfg.warmup_steps, cfg.steps, cfg.lr_schedule))

    def to_dict(self) -> dict:
        return {"step": self.step, "epoch": self.epoch, "position": self.position,
                "model": self.model.state_dict(), "ema": self.ema.state_dict(), "optimizer": self.opt.state_dict(),
                "scheduler": self.sched.state_dict(), "rng": rng_state()}

    def load(self, ck: dict) -> None:
        self.model.load_state_dict(ck["model"])
        self.ema.load_state_dict(ck["ema"])
        self.opt.load_state_dict(ck["optimizer"])
        self.sched.load_state_dict(ck["scheduler"])
        self.step, self.epoch, self.position = int(ck["step"]), int(ck["epoch"]), int(ck["position"])
        set_rng_state(ck["rng"])


@dataclass
class _Run:
    """One process's view of a run: where it writes, its device and rank, data, state."""

    job: Job
    out: Path
    dev: torch.device
    rank: int
    world: int
    we_init: bool
    use_amp: bool
    ds: object = None
    sampler: object = None
    loader: object = None
    st: RunState | None = None
    net: torch.nn.Module | None = None
    board: object = None

    @property
    def ckdir(self) -> Path:
        return self.out / "checkpoints"

    @property
    def log_path(self) -> Path:
        return self.out / "log.jsonl"


# ----------------------------------------------------------------------------- setup
def init_distributed(device_kind: str):
    """(rank, world_size, local_rank, we_initialised) from torchrun's environment (1 process otherwise)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0, False
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), False
    dist.init_process_group(backend="nccl" if device_kind == "cuda" else "gloo", init_method="env://")
    return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), True


def _start(job: Job, out: Path, device: str) -> _Run:
    """Devices, ranks and CPU threads for ``device`` (``auto``, ``cpu``, ``cuda``)."""
    cfg = job.cfg
    kind = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    rank, world, local_rank, we_init = init_distributed(kind)
    dev = torch.device(f"cuda:{local_rank}" if kind == "cuda" else "cpu")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    elif cfg.cpu_threads is not None:
        torch.set_num_threads(cfg.cpu_threads)
    if cfg.mixed_precision == "bf16" and dev.type != "cuda":
        log.warning("mixed_precision='bf16' is CUDA-only; training in float32 on %s", dev)
    return _Run(job, out, dev, rank, world, we_init, use_autocast(dev, cfg.mixed_precision))


def _restore(r: _Run, ck: dict) -> None:
    """Load a resume checkpoint into the run after checking its data set and config."""
    if ck["dataset_fingerprint"] != r.ds.fingerprint:
        raise ConfigError(f"{r.ckdir / 'last.pt'} was trained on another data set (dataset.json sha256 "
                          f"{ck['dataset_fingerprint'][:12]}… != {r.ds.fingerprint[:12]}…)")
    bad = r.job.cfg.resume_conflicts(ck["config"])
    if bad:
        raise ConfigError(f"resume with a different config: {bad} "
                          f"(only {sorted(r.job.cfg._resumable)} may change)")
    r.st.load(ck)
    if r.rank == 0:
        truncate_log(r.log_path, r.st.step)


def _open(job: Job, dataset_dir, out: Path, resume: bool, device: str) -> _Run:
    """Everything before the first step: folders, data, model, optimiser, restored state, config.json.

    A start refused before the first step (no train garments, a run already there, a bad resume)
    leaves no empty ``out``/``checkpoints`` folder that it created itself."""
    r = _start(job, out, device)
    made = [p for p in (out, r.ckdir) if not p.exists()]
    try:
        return _open_started(r, job, dataset_dir, out, resume)
    except BaseException:
        if r.rank == 0:
            for p in reversed(made):
                try:
                    p.rmdir()  # only when still empty
                except OSError:
                    pass
        raise


def _open_started(r: _Run, job: Job, dataset_dir, out: Path, resume: bool) -> _Run:
    """:func:`_open` once devices and ranks are set: folders, data, model, restored state, config.json."""
    if r.rank == 0:
        r.ckdir.mkdir(parents=True, exist_ok=True)
        remove_partial_writes(out, r.ckdir)
    if not resume and ((r.ckdir / "last.pt").exists() or any(r.ckdir.glob("step-*.pt"))):
        raise ConfigError(f"{out} already holds a run (checkpoints/); pass resume=True (--resume) "
                          "to continue it, or a new out_dir (--out)")
    ck = resume_checkpoint(r.ckdir, job.kind) if resume else None
    r.ds, r.sampler, r.loader = job.open_data(dataset_dir, r.rank, r.world, r.dev, ck)
    torch.manual_seed(job.cfg.seed)
    r.st = RunState.fresh(job.build_model().to(r.dev), job.cfg)
    if ck is not None:
        _restore(r, ck)
    if r.rank == 0:
        where = str(dataset_dir) if "://" in str(dataset_dir) else str(Path(dataset_dir).resolve())
        write_text(out / "config.json", json.dumps(
            {"kind": job.kind, job.cfg._section: job.cfg.to_dict(), "dataset": where,
             "dataset_fingerprint": r.ds.fingerprint, "world_size": r.world}, indent=2))
        log.info("%s", job.describe(r.st.model, r.ds, r.world))
        r.board = _tensorboard(out, job.tensorboard)
    r.net = (DistributedDataParallel(r.st.model, device_ids=[r.dev.index] if r.dev.type == "cuda" else None)
             if r.world > 1 else r.st.model)
    return r


def _tensorboard(out: Path, enabled: bool):
    """A SummaryWriter in ``out/tensorboard``, or None (disabled, or the package is not installed)."""
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import (
            SummaryWriter,  # needs the separate, optional `tensorboard`
        )
    except ImportError:
        log.info("tensorboard is not installed: curves only in log.jsonl (pip install tensorboard)")
        return None
    return SummaryWriter(str(out / "tensorboard"))


# ----------------------------------------------------------------------------- steps
def _optimiser_step(r: _Run, batch: dict, scale: float):
    """One optimiser step on a local batch: (per-garment losses (B_local,), grad norm, lr used).

    ``scale`` = world / n_global: DDP averages gradients over ranks, and scaling the summed
    per-garment losses by it turns that average into the per-garment mean over the whole global
    batch (see gp_data.train.flow).
    """
    st, cfg = r.st, r.job.cfg
    inputs = r.job.inputs(batch, r.dev)
    with bf16_autocast(r.dev, r.use_amp):
        per = r.job.loss(r.net, inputs)
    st.opt.zero_grad(set_to_none=True)
    (per.sum() * scale).backward()
    gn = torch.nn.utils.clip_grad_norm_(st.model.parameters(), cfg.grad_clip)
    lr = st.opt.param_groups[0]["lr"]
    st.opt.step()
    st.sched.step()
    st.ema.update(st.model)
    return per, gn, lr


def _log_step(r: _Run, per, gn, lr, gb, end: int, t0: float) -> float | None:
    """The global-batch loss on a logged step (all ranks reduce), its log line on rank 0; None otherwise."""
    st, cfg = r.st, r.job.cfg
    due = r.job.validation_due(st.step, end)
    if not (st.step % cfg.log_every == 0 or st.step == end or due):
        return None
    tot = per.detach().sum().float()
    if r.world > 1:
        dist.all_reduce(tot)
    loss = float(tot) / len(gb)
    if r.rank == 0:
        rec = {"step": st.step, "epoch": st.epoch, "loss": loss, "grad_norm": float(gn), "lr": lr,
               "garments": len(gb), **r.job.log_fields(st.model, gb, due),
               "elapsed_s": round(time.perf_counter() - t0, 3)}
        append_line(r.log_path, json.dumps(rec))  # fsynced per line: survives a crash
        if r.board is not None:
            for k in ("loss", "val_loss", "grad_norm", "lr"):
                if k in rec:
                    r.board.add_scalar("val/loss" if k == "val_loss" else f"train/{k}", rec[k], rec["step"])
    return loss


def _checkpoint(r: _Run) -> None:
    if r.rank == 0:
        obj = {"format": CHECKPOINT_FORMAT, "kind": r.job.kind, **r.st.to_dict(), "config": r.job.cfg.to_dict(),
               "dataset_fingerprint": r.ds.fingerprint, "world_size": r.world, **r.job.checkpoint_fields(r.ds)}
        write_checkpoints(obj, r.ckdir, r.job.cfg.keep_checkpoints)


def _steps(r: _Run, end: int, resume: bool) -> float:
    """Optimiser steps until ``end``, checkpointing on schedule and at the end; the last logged loss."""
    st, cfg = r.st, r.job.cfg
    saved_step = st.step if resume else None
    last_loss = last_logged_loss(r.log_path, st.step) if resume else math.nan  # a finished run resumed
    bar = tqdm(total=end, initial=st.step, disable=cfg.quiet or r.rank != 0, desc=r.job.kind, dynamic_ncols=True)
    t0 = time.perf_counter()
    try:
        while st.step < end:
            r.sampler.set_epoch(st.epoch, st.position)
            plan = r.sampler.global_batches(st.epoch)
            for batch in r.loader:
                gb = plan[st.position]
                per, gn, lr = _optimiser_step(r, batch, r.world / len(gb))
                st.step += 1
                st.position += 1
                loss = _log_step(r, per, gn, lr, gb, end, t0)
                if loss is not None:
                    last_loss = loss
                    bar.set_postfix(loss=f"{loss:.4f}", epoch=st.epoch)
                bar.update(1)
                if st.step % cfg.ckpt_every == 0 or st.step == end:
                    _checkpoint(r)
                    saved_step = st.step
                if st.step >= end:
                    break
            else:  # epoch exhausted
                st.epoch, st.position = st.epoch + 1, 0
                continue
            break
        if saved_step != st.step:  # e.g. steps=0: an initialised run to sample baselines from
            _checkpoint(r)
    finally:
        bar.close()
    return last_loss


def run(job: Job, dataset_dir: str | Path, out_dir: str | Path, resume: bool = False,
        stop_at: int | None = None, device: str = "auto") -> dict:
    """Train (or resume) the run of ``job``.

    Parameters
    ----------
    job : the model kind's part (:class:`Job`)
    dataset_dir : a built data set (``gp_data/1``)
    out_dir : run folder (created); refuses to overwrite an existing run unless ``resume``
    resume : continue from ``out_dir/checkpoints/last.pt`` (or the newest complete step file;
        same config except the config's resumable fields, same data set, same model kind)
    stop_at : stop (with a checkpoint) after this global step, before ``config.steps`` — for
        time-boxed jobs; resuming later continues the identical run
    device : ``auto`` (CUDA when available), ``cpu`` or ``cuda``

    Returns
    -------
    dict: ``step``, ``loss`` (last logged), ``checkpoint``, ``log``, ``world_size``, ``n_garments``
    """
    out = Path(out_dir)
    r = _open(job, dataset_dir, out, resume, device)
    end = job.cfg.steps if stop_at is None else min(job.cfg.steps, int(stop_at))
    try:
        last_loss = _steps(r, end, resume)
    finally:
        if r.board is not None:
            r.board.close()
        if r.world > 1:
            dist.barrier()
        if r.we_init:
            dist.destroy_process_group()
    return {"step": r.st.step, "loss": last_loss, "checkpoint": str(r.ckdir / "last.pt"), "log": str(r.log_path),
            "world_size": r.world, "n_garments": len(r.ds)}
