"""Training GPF on a built data set: :func:`train` (library) and :func:`main` (``python -m gp_data.train.train``).

Single process::

    train("data/gcd", TrainConfig.load("configs/tiny.json"), "runs/tiny")

Several processes (DistributedDataParallel; gloo on CPU, nccl on CUDA; initialised from the
``RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` environment that torchrun sets)::

    torchrun --standalone --nproc_per_node 2 -m gp_data.train.train DATASET --config FILE --out RUN_DIR

The loop, run folder, checkpoints and exact resume are the shared ones of
:mod:`gp_data.train.loop`; this module is GPF's :class:`GPFJob` (token-budget batches of garments,
the text condition, the flow loss, the fixed validation set). A config with a ``ppf`` section
trains PPF instead (:mod:`gp_data.train.ppf_train`). GPF's log lines add ``particles`` (padded
particles of the global batch) and, every ``val_every`` steps, ``val_loss`` (val split, fixed
noise); its checkpoints add the particle normaliser and the text dimension.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from gp_data.errors import ConfigError, GPDataError, command_line_message, os_error_line
from gp_data.train.batching import Key, TokenBudgetBatchSampler, pad_collate
from gp_data.train.checkpoint import CHECKPOINT_FORMAT, load_checkpoint
from gp_data.train.config import TrainConfig
from gp_data.train.data import GarmentDataset
from gp_data.train.flow import FlowNoise, bf16_autocast, flow_loss, use_autocast
from gp_data.train.image import get_image_encoder, image_frame, image_kind, model_image
from gp_data.train.loop import Job, run
from gp_data.train.models import build_model
from gp_data.train.ppf_config import PPFConfig, load_config
from gp_data.train.ppf_train import PPFJob
from gp_data.train.text import condition, get_encoder

__all__ = ["CHECKPOINT_FORMAT", "GPFJob", "as_config", "init_weights", "load_checkpoint", "main", "summary_line",
           "train"]

log = logging.getLogger(__name__)


def as_config(config) -> TrainConfig | PPFConfig:
    """A TrainConfig from a config, dict or file; a PPF config (``ppf`` section) stays a PPFConfig."""
    if isinstance(config, (TrainConfig, PPFConfig)):
        return config
    if config is None:
        return TrainConfig()
    if isinstance(config, dict):
        if "ppf" in config:
            return PPFConfig.from_dict(config["ppf"])
        return TrainConfig.from_dict(config.get("train", config))
    return load_config(config)


# ----------------------------------------------------------------------------- GPF job
class GPFJob(Job):
    """GPF's part of the shared loop: garments in token-budget batches, the flow loss conditioned on
    text and, with ``image_encoder`` set, on pictures rendered from each garment's particles."""

    kind = "gpf"

    def __init__(self, cfg: TrainConfig):
        self.cfg, self.tensorboard = cfg, cfg.tensorboard
        self.encoder = get_encoder(cfg.text_encoder, cfg)
        self.text_dim = 0 if cfg.text_encoder == "none" else self.encoder.dim
        self.image_kind, self.image_encoder = image_kind(cfg), get_image_encoder(cfg)
        self.image_dim = 0 if self.image_encoder is None else self.image_encoder.dim
        self.frame = None
        self.val_items: list[dict] = []
        self.dev, self.use_amp, self.sampler = torch.device("cpu"), False, None

    def _dataset(self, dataset_dir, split: str, noise: FlowNoise) -> GarmentDataset:
        cfg = self.cfg
        ds = GarmentDataset(dataset_dir, split=split, max_points=cfg.max_points, rowgroup_cache_mb=cfg.rowgroup_cache_mb,
                            noise=noise, cache_dir=cfg.cache_dir if split == cfg.split else None)
        ds.images = self.frame = image_frame(cfg, ds.normalizer)
        return ds

    def open_data(self, dataset_dir, rank, world, dev, ck):
        cfg = self.cfg
        if world > 1 and cfg.cache_dir:  # rank 0 builds the flat cache, the others then open it
            ds = self._dataset(dataset_dir, cfg.split, FlowNoise.from_config(cfg)) if rank == 0 else None
            dist.barrier()
            ds = ds or self._dataset(dataset_dir, cfg.split, FlowNoise.from_config(cfg))
        else:
            ds = self._dataset(dataset_dir, cfg.split, FlowNoise.from_config(cfg))
        if len(ds) < world:
            raise ConfigError(f"split {cfg.split!r} of {dataset_dir} has {len(ds)} usable garments, "
                              f"fewer than {world} processes")
        # repeat > 1: sampler indices j in [0, repeat · G) name garment j mod G with noise of its own.
        self.sampler = TokenBudgetBatchSampler(
            np.tile(ds.lengths, cfg.repeat), cfg.batch_particles, seed=cfg.seed, world_size=world, rank=rank,
            max_points=cfg.max_points, sort_window=cfg.sort_window, with_epoch=True,
            shuffle_block=cfg.shuffle_block, storage_key=np.tile(ds.storage_key, cfg.repeat))
        loader = torch.utils.data.DataLoader(ds, batch_sampler=self.sampler, collate_fn=pad_collate,
                                             num_workers=cfg.num_workers, pin_memory=dev.type == "cuda",
                                             persistent_workers=cfg.num_workers > 0)
        self.dev, self.use_amp, self.n_skipped = dev, use_autocast(dev, cfg.mixed_precision), ds.n_skipped
        self.val_items = self.validation_items(dataset_dir) if rank == 0 else []
        return ds, self.sampler, loader

    def build_model(self):
        model = build_model(self.cfg, text_dim=self.text_dim, image_kind=self.image_kind, image_dim=self.image_dim)
        if self.cfg.init_from:
            init_weights(model, self.cfg.init_from)
        return model

    def inputs(self, batch, dev):
        b = {k: batch[k].to(dev, non_blocking=k != "t") for k in ("particles", "x0", "t", "mask")}
        image = None
        if "image" in batch:
            image = model_image(self.image_encoder, batch["image"], batch["keep_image"], dev)
        return b, condition(self.encoder, self.cfg.null_mode, batch["caption"], batch["keep"], dev), image

    def loss(self, net, inputs):
        b, (tokens, tmask, keep), image = inputs
        return flow_loss(net, b, tokens, tmask, keep, image=image)

    def checkpoint_fields(self, ds):
        extra = {} if self.frame is None else {"image_kind": self.image_kind, "image_dim": self.image_dim,
                                               "image_frame": self.frame.to_dict()}
        return {"normalizer": ds.normalizer.to_dict(), "text_dim": self.text_dim, **extra}

    def validation_due(self, step, end):
        return self.cfg.val_every > 0 and (step % self.cfg.val_every == 0 or step == end)

    def log_fields(self, model, global_batch, due):
        rec = {"particles": int(self.sampler.lengths[global_batch].sum())}
        if due and self.val_items:
            rec["val_loss"] = self.validation_loss(model)
        return rec

    def describe(self, model, ds, world):
        return (f"GPF {self.cfg.dims}: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters, "
                f"{len(ds)} garments ({ds.n_skipped} skipped above max_points={self.cfg.max_points}), world {world}")

    # --- validation ----------------------------------------------------------------------
    def validation_items(self, dataset_dir) -> list[dict]:
        """Fixed validation items: up to ``val_garments`` garments of the ``val`` split (a seeded
        subset) with their flow noise, time and caption drawn once (epoch 0 of seed + 1, no caption
        or image dropout), so :meth:`validation_loss` measures the same problem at every step. []
        when the split is empty."""
        cfg = self.cfg
        if cfg.val_every <= 0:
            return []
        ds = self._dataset(dataset_dir, "val", FlowNoise.from_config(
            cfg.replace(seed=cfg.seed + 1, caption_dropout=0.0, image_dropout=0.0)))
        idx = np.arange(len(ds))
        if len(idx) > cfg.val_garments:
            idx = np.sort(np.random.default_rng(cfg.seed).choice(len(idx), cfg.val_garments, replace=False))
        return [ds[Key(int(i), 0)] for i in idx]

    @torch.no_grad()
    def validation_loss(self, model) -> float:
        """Mean per-garment flow loss of ``model`` on :meth:`validation_items`, in batches of
        ``batch_particles`` padded particles."""
        items, was_training = self.val_items, model.training
        model.eval()
        total, start = 0.0, 0
        while start < len(items):
            stop = start + 1
            while stop < len(items) and (stop + 1 - start) * max(len(it["particles"]) for it in items[start:stop + 1]) \
                    <= self.cfg.batch_particles:
                stop += 1
            with bf16_autocast(self.dev, self.use_amp):
                total += float(self.loss(model, self.inputs(pad_collate(items[start:stop]), self.dev)).sum())
            start = stop
        model.train(was_training)
        return total / max(1, len(items))


def init_weights(model: torch.nn.Module, source: str | Path) -> None:
    """Load the weights of a run folder or checkpoint ``source`` into ``model`` where names and
    shapes agree (the paper initialises its image model from the text model); the rest keep their
    initialisation. Raises when nothing matches."""
    p = Path(source)
    ck = load_checkpoint(p / "checkpoints" / "last.pt" if p.is_dir() else p)
    own = model.state_dict()
    take = {k: v for k, v in ck["model"].items() if k in own and own[k].shape == v.shape}
    if not take:
        raise ConfigError(f"init_from {source}: no parameter of that checkpoint fits this model")
    model.load_state_dict(take, strict=False)
    log.info("initialised %d of %d tensors from %s (%d new)", len(take), len(own), source, len(own) - len(take))


def train(dataset_dir: str | Path, config, out_dir: str | Path, resume: bool = False,
          stop_at: int | None = None, device: str = "auto") -> dict:
    """Train (or resume) a GPF run, or a PPF run for a PPF config (the config picks the model).

    Parameters
    ----------
    dataset_dir : a built data set (``gp_data/1``)
    config : TrainConfig or PPFConfig, dict, or path of a JSON/YAML file
    out_dir, resume, stop_at, device : as :func:`gp_data.train.loop.run`

    Returns
    -------
    dict: ``step``, ``loss`` (last logged), ``checkpoint``, ``log``, ``n_skipped`` (garments above
    max_points; 0 for PPF), ``world_size``, ``n_garments``
    """
    cfg = as_config(config)
    job = PPFJob(cfg) if isinstance(cfg, PPFConfig) else GPFJob(cfg)
    res = run(job, dataset_dir, out_dir, resume=resume, stop_at=stop_at, device=device)
    return {**res, "n_skipped": job.n_skipped}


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

    try:  # under torchrun too, a user's mistake is one line per rank, not a traceback
        cfg = load_config(a.config, steps=a.steps, quiet=True if a.quiet else None)  # GPF or PPF
        res = train(a.dataset, cfg, a.out, resume=a.resume, stop_at=a.stop_at, device=a.device)
    except GPDataError as exc:
        print(f"error: {command_line_message(str(exc))}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {os_error_line(exc, [a.out])}", file=sys.stderr)
        return 1
    if int(os.environ.get("RANK", "0")) == 0:
        print(summary_line(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
