"""Garment Particles Flow (GPF): a rectified-flow diffusion transformer trained on gp_data shards.

Needs the ``train`` extra (torch)::

    pip install gp_data[train]

Modules
-------
config  : :class:`TrainConfig` (frozen, stored in every checkpoint)
data    : :class:`GarmentDataset`, :class:`TokenBudgetBatchSampler`, :func:`pad_collate`, :class:`Normalizer`
models  : :class:`GPF` (DiT over unordered particle sets), :func:`count_parameters`
text    : text-encoder registry (``hash``, ``minilm``, ``clip``, ``none``)
flow    : rectified-flow noise, loss, EMA, optimiser/schedule, Euler sampler
train   : :func:`train` (library entry point), ``python -m gp_data.train.train`` (torchrun-ready)
sample  : :func:`sample`, :func:`interpolate`, :func:`chamfer_distance`
"""
from __future__ import annotations

try:
    import torch  # noqa: F401
except ImportError as e:  # pragma: no cover - exercised only without torch
    raise ImportError(
        "gp_data.train needs PyTorch: install the training extra with `pip install gp_data[train]`"
    ) from e

from gp_data.train.config import MODEL_PRESETS, TrainConfig

__all__ = ["MODEL_PRESETS", "TrainConfig"]
