"""The configuration of a PPF run, and the one dispatch between GPF and PPF configs.

Torch-free (like :mod:`gp_data.train.config`), so the CLI can read and check a config file
without the training extra.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from gp_data.config import ConfigFile
from gp_data.errors import ConfigError
from gp_data.train.config import MODEL_PRESETS, RESUMABLE_FIELDS, TrainConfig

OBJECTIVES = ("flow", "regression")


@dataclass(frozen=True)
class PPFConfig(ConfigFile):
    """Everything a PPF run depends on; stored in every checkpoint. Field meanings follow
    :class:`gp_data.train.config.TrainConfig` where the names agree."""

    # --- model -------------------------------------------------------------------------
    model: str = "tiny"
    depth: int | None = None
    width: int | None = None
    heads: int | None = None
    encoder_depth: int = 1
    """Self-attention blocks of the particle encoder (0 = the official code's single linear layer)."""
    mlp_ratio: float = 4.0
    swiglu: bool = False
    qk_norm: bool = True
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

    # --- rectified flow (as GPF) ---------------------------------------------------------
    t_mean: float = 0.0
    t_std: float = 1.0

    # --- optimisation --------------------------------------------------------------------
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    warmup_steps: int = 1000
    lr_schedule: str = "constant"
    grad_clip: float = 1.0
    ema_decay: float = 0.9999
    steps: int = 1000
    batch_size: int = 8
    """Garments per global optimiser step (patterns are fixed-size; split across ranks)."""
    split: str = "train"
    repeat: int = 1
    seed: int = 0
    num_workers: int = 0
    mixed_precision: str = "auto"
    cpu_threads: int | None = None
    """torch threads when training on CPU (None keeps torch's default). On a shared, loaded box one
    thread was ~10x faster per step than two (oversubscription), hence 1 in configs/ppf-tiny.json."""

    # --- bookkeeping -----------------------------------------------------------------------
    log_every: int = 1
    ckpt_every: int = 500
    keep_checkpoints: int = 3
    quiet: bool = False

    _section = "ppf"
    _tuples = ("betas",)

    def __post_init__(self):
        if self.model not in MODEL_PRESETS:
            raise ConfigError(f"model must be one of {sorted(MODEL_PRESETS)}, got {self.model!r}")
        depth, width, heads = self.dims
        if depth < 1 or width < 8 or heads < 1 or width % heads:
            raise ConfigError("depth and heads must be >= 1, width >= 8 and divisible by heads")
        if self.encoder_depth < 0 or self.mlp_ratio <= 0:
            raise ConfigError("encoder_depth must be >= 0 and mlp_ratio > 0")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.n_context < 1:
            raise ConfigError("n_context must be >= 1")
        if self.noise_max < 0 or not 0.0 <= self.noise_prob <= 1.0:
            raise ConfigError("noise_max must be >= 0 and noise_prob in [0, 1]")
        if self.t_std <= 0 or self.lr <= 0 or self.grad_clip <= 0 or self.weight_decay < 0:
            raise ConfigError("t_std, lr and grad_clip must be > 0, weight_decay >= 0")
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ConfigError("betas must be two numbers in [0, 1)")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError("lr_schedule must be 'constant' or 'cosine'")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError("ema_decay must lie in [0, 1)")
        if self.steps < 0 or self.warmup_steps < 0 or self.batch_size < 1 or self.repeat < 1:
            raise ConfigError("steps, warmup_steps must be >= 0, batch_size and repeat >= 1")
        if self.split not in ("train", "val", "all"):
            raise ConfigError("split must be 'train', 'val' or 'all'")
        if self.num_workers < 0 or (self.cpu_threads is not None and self.cpu_threads < 1):
            raise ConfigError("num_workers must be >= 0 and cpu_threads >= 1")
        if self.mixed_precision not in ("auto", "bf16", "no"):
            raise ConfigError("mixed_precision must be 'auto', 'bf16' or 'no'")
        if self.log_every < 1 or self.ckpt_every < 1 or self.keep_checkpoints < 0:
            raise ConfigError("log_every and ckpt_every must be >= 1, keep_checkpoints >= 0")

    @property
    def dims(self) -> tuple[int, int, int]:
        d, w, h = MODEL_PRESETS.get(self.model, (0, 0, 0))
        return (d if self.depth is None else int(self.depth), w if self.width is None else int(self.width),
                h if self.heads is None else int(self.heads))

    def replace(self, **kw) -> PPFConfig:
        return dataclasses.replace(self, **kw)

    def diff(self, other: PPFConfig) -> dict[str, tuple]:
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


PPF_RESUMABLE_FIELDS = (RESUMABLE_FIELDS | {"cpu_threads"}) & {f.name for f in dataclasses.fields(PPFConfig)}


def config_kind(path: str | Path | None) -> str:
    """``"ppf"`` when a config file holds a ``ppf`` section (or ``"kind": "ppf"``), else ``"gpf"``."""
    if path is None:
        return "gpf"
    p = Path(path)
    try:
        text = p.read_text()
        if p.suffix in (".yaml", ".yml"):
            import yaml

            try:
                d = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ValueError(str(exc)) from None
        else:
            d = json.loads(text)
    except (OSError, ValueError) as exc:  # unreadable file, bad JSON / YAML
        raise ConfigError(f"cannot read config {p}: {exc}") from None
    return "ppf" if isinstance(d, dict) and (d.get("kind") == "ppf" or "ppf" in d) else "gpf"


def load_config(path: str | Path | None, **overrides) -> TrainConfig | PPFConfig:
    """The TrainConfig (GPF) or PPFConfig a file holds, overrides applied (None ones ignored).

    The one dispatch of ``gpdata train`` / ``python -m gp_data.train.train`` between the two models:
    :func:`gp_data.train.train.train` hands a PPFConfig to :func:`gp_data.train.ppf_train.train_ppf`.
    """
    return (PPFConfig if config_kind(path) == "ppf" else TrainConfig).load(path, **overrides)

