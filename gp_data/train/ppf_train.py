"""Training PPF on a built data set: :class:`PPFJob` (PPF's part of the shared loop
:mod:`gp_data.train.loop`) and :func:`train_ppf`, reached through ``gpdata train`` and
``python -m gp_data.train.train`` (torchrun) whenever the config file holds a ``ppf`` section.

The run folder, checkpoint contents, atomic writes, exact resume, DDP gradient scaling and the
EMA are the loop's: a PPF checkpoint carries ``kind = "ppf"``, the pattern-tensor normaliser, the
particle normaliser and the tensor shape. Resuming N/2 + N/2 steps gives the weights and losses of
N straight steps on CPU: every draw (particle subset, input noise, flow noise, time) is a pure
function of (seed, epoch, index) and the sampler restarts at the saved position.
"""
from __future__ import annotations

from pathlib import Path

import torch

from gp_data.errors import ConfigError
from gp_data.train.flow import interpolate
from gp_data.train.loop import Job, run
from gp_data.train.ppf import build_ppf
from gp_data.train.ppf_config import PPFConfig
from gp_data.train.ppf_data import (
    PatternNormalizer,
    PPFBatchSampler,
    PPFDataset,
    ppf_collate,
)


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


class PPFJob(Job):
    """PPF's part of the shared loop: fixed-size pattern tensors conditioned on particle subsets."""

    kind = "ppf"

    def __init__(self, cfg: PPFConfig):
        self.cfg, self.shape = cfg, None

    def open_data(self, dataset_dir, rank, world, dev, ck):
        cfg = self.cfg
        # a resumed run keeps the pattern normaliser it was trained with
        ds = PPFDataset(dataset_dir, cfg, split=cfg.split,
                        normalizer=None if ck is None else PatternNormalizer.from_dict(ck["pattern_normalizer"]))
        if len(ds) * cfg.repeat < world:
            raise ConfigError(f"split {cfg.split!r} of {dataset_dir} has {len(ds)} garments, "
                              f"fewer than {world} processes")
        sampler = PPFBatchSampler(len(ds) * cfg.repeat, cfg.batch_size, seed=cfg.seed, world_size=world, rank=rank)
        loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=ppf_collate,
                                             num_workers=cfg.num_workers, pin_memory=dev.type == "cuda",
                                             persistent_workers=cfg.num_workers > 0)
        self.shape = ds.shape
        return ds, sampler, loader

    def build_model(self):
        return build_ppf(self.cfg, self.shape)

    def inputs(self, batch, dev):
        return {k: v.to(dev, non_blocking=True) for k, v in batch.items() if torch.is_tensor(v)}

    def loss(self, net, inputs):
        return ppf_loss(net, inputs, self.cfg.objective)

    def checkpoint_fields(self, ds):
        return {"pattern_normalizer": ds.normalizer.to_dict(), "normalizer": ds.particles.normalizer.to_dict(),
                "shape": list(ds.shape), "text_dim": 0}

    def describe(self, model, ds, world):
        return f"PPF ({self.cfg.objective}) " + super().describe(model, ds, world)[4:]


def train_ppf(dataset_dir: str | Path, config, out_dir: str | Path, resume: bool = False,
              stop_at: int | None = None, device: str = "auto") -> dict:
    """Train (or resume) a PPF run; arguments and return value as :func:`gp_data.train.train.train`
    (``n_skipped`` is always 0: patterns are fixed-size and particle subsets are drawn)."""
    res = run(PPFJob(as_ppf_config(config)), dataset_dir, out_dir, resume=resume, stop_at=stop_at, device=device)
    return {**res, "n_skipped": 0}
