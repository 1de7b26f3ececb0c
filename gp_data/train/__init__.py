"""Garment Particles Flow (GPF): a rectified-flow diffusion transformer trained on gp_data shards.

Needs the ``train`` extra (torch)::

    pip install gp_data[train]

Modules
-------
config  : :class:`RunConfig` (what every training run has), :class:`TrainConfig` (frozen, stored in every
          checkpoint), :class:`SampleConfig`, :class:`EditConfig`
data    : :class:`GarmentDataset`, :class:`Normalizer`; batching: :class:`TokenBudgetBatchSampler`, :func:`pad_collate`
models  : :class:`GPF` (DiT over unordered particle sets), :func:`count_parameters`
text    : text-encoder registry (``hash``, ``minilm``, ``clip``, ``none``)
flow    : the one diffusion module: rectified-flow noise, loss, EMA, optimiser/schedule, the guided
          velocity (classifier-free guidance), the autocast rule, the Euler sampler
loop    : the one training loop of GPF and PPF (a :class:`Job` per model kind); checkpoint: its file format
train   : :func:`train` (library entry point, GPF's job), ``python -m gp_data.train.train`` (torchrun-ready)
sample  : :func:`sample`, :func:`interpolate`
edit    : objective-guided editing (Algorithm 1); objectives: its projections and losses
evaluate: generation metrics (``gpdata eval``)
"""
from __future__ import annotations

try:
    import torch  # noqa: F401
except ImportError as e:  # pragma: no cover - exercised only without torch
    raise ImportError(
        "gp_data.train needs PyTorch: install the training extra with `pip install gp_data[train]`"
    ) from e

from gp_data.train.config import MODEL_PRESETS, EditConfig, SampleConfig, TrainConfig

__all__ = ["MODEL_PRESETS", "EditConfig", "SampleConfig", "TrainConfig"]
