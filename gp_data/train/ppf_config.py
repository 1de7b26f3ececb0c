"""The configuration of a PPF run, and the one dispatch between GPF and PPF configs.

Torch-free (like :mod:`gp_data.train.config`), so the CLI can read and check a config file
without the training extra.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gp_data.config import read_config_file
from gp_data.errors import ConfigError
from gp_data.train.config import RunConfig, TrainConfig

OBJECTIVES = ("flow", "regression")


@dataclass(frozen=True)
class PPFConfig(RunConfig):
    """Everything a PPF run depends on besides :class:`gp_data.train.config.RunConfig` (transformer
    size, time law, optimiser, schedule, EMA, bookkeeping: the fields GPF has too); stored in every
    checkpoint."""

    # --- model -------------------------------------------------------------------------
    encoder_depth: int = 1
    """Self-attention blocks of the particle encoder (0 = the official code's single linear layer)."""
    swiglu: bool = False
    objective: str = "flow"
    """``flow`` (rectified flow) or ``regression`` (same network, MSE on x1, one step)."""
    use_boundary: bool = True
    """Feed the boundary flag to the encoder (False zeroes it: the boundary-flag ablation)."""

    # --- conditioning particles and augmentation ------------------------------------------
    n_context: int = 1024
    """Particles per garment fed to the encoder: a random subset each draw (all when fewer)."""
    noise_max: float = 0.1
    """Training noise on (u, v): per draw, std s · E with s ~ U(0, noise_max), E the larger side of the
    garment's (u, v) bounding box (0.1 = the paper's "10 % noise"); 0 trains on clean particles."""
    noise_prob: float = 0.8
    """Probability that a draw is noised at all (the rest stay clean, so clean inputs stay in-distribution)."""

    # --- batches ---------------------------------------------------------------------------
    batch_size: int = 8
    """Garments per global optimiser step (patterns are fixed-size; split across ranks)."""

    _section = "ppf"

    def __post_init__(self):
        super().__post_init__()
        if self.encoder_depth < 0:
            raise ConfigError("encoder_depth must be >= 0")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.n_context < 1:
            raise ConfigError("n_context must be >= 1")
        if self.noise_max < 0 or not 0.0 <= self.noise_prob <= 1.0:
            raise ConfigError("noise_max must be >= 0 and noise_prob in [0, 1]")
        if self.batch_size < 1:
            raise ConfigError("batch_size must be >= 1")


def config_kind(path: str | Path | None) -> str:
    """``"ppf"`` when a config file holds a ``ppf`` section (or ``"kind": "ppf"``), else ``"gpf"``."""
    if path is None:
        return "gpf"
    d = read_config_file(path)
    return "ppf" if isinstance(d, dict) and (d.get("kind") == "ppf" or "ppf" in d) else "gpf"


def load_config(path: str | Path | None, **overrides) -> TrainConfig | PPFConfig:
    """The TrainConfig (GPF) or PPFConfig a file holds, overrides applied (None ones ignored).

    The one dispatch of ``gpdata train`` / ``python -m gp_data.train.train`` between the two models:
    :func:`gp_data.train.train.train` hands a PPFConfig to :func:`gp_data.train.ppf_train.train_ppf`.
    """
    return (PPFConfig if config_kind(path) == "ppf" else TrainConfig).load(path, **overrides)

