"""The training configuration of a GPF run.

A :class:`TrainConfig` is frozen, JSON-serialisable, and stored verbatim in every checkpoint so
that a run says exactly how it was made. It deliberately does not import torch: the CLI can read
and validate a config file without the training extra installed.

Batch size is a *global* particle budget (``batch_particles``): one optimiser step consumes one
global batch of garments whose padded particle count is at most that budget, whatever the number
of processes. Under torchrun each rank receives a disjoint share of that same global batch (see
:mod:`gp_data.train.data`), so changing the number of processes does not change which garments an
optimiser step sees.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from gp_data.config import ConfigFile
from gp_data.errors import ConfigError

# (depth, width, heads). small/base/large/xl follow DiT; xl is the paper's LightningDiT-XL size.
MODEL_PRESETS: dict[str, tuple[int, int, int]] = {
    "tiny": (2, 64, 4),
    "small": (12, 384, 6),
    "base": (12, 768, 12),
    "large": (24, 1024, 16),
    "xl": (28, 1152, 16),
}

TEXT_ENCODERS = ("none", "hash", "minilm", "clip")
PAIRINGS = ("independent", "ot")
"""Noise couplings of gp_data.train.flow.FlowNoise."""
T_SAMPLERS = ("random", "stratified")
"""Time samplers of gp_data.train.flow.FlowNoise."""

# Fields that may change between a run and its resumption: they steer the process, not the maths
# (except ``steps`` under lr_schedule="cosine", where a new total re-shapes the remaining decay).
RESUMABLE_FIELDS = frozenset(
    {"steps", "num_workers", "cache_dir", "rowgroup_cache_mb", "quiet", "log_every", "ckpt_every", "keep_checkpoints"})


@dataclass(frozen=True)
class TrainConfig(ConfigFile):
    # --- model -------------------------------------------------------------------------
    model: str = "tiny"
    """Size preset (``tiny``, ``small``, ``base``, ``large``, ``xl``); depth/width/heads override it."""
    depth: int | None = None
    width: int | None = None
    heads: int | None = None
    mlp_ratio: float = 4.0
    swiglu: bool = False
    """SwiGLU MLP (hidden = 2/3 · mlp_ratio · width, rounded up to a multiple of 8) instead of GELU."""
    qk_norm: bool = True
    """RMS-normalise queries and keys per head (stabilises attention logits at large width)."""
    max_points: int = 8192
    """Largest garment the model is trained on; bigger garments are skipped (counted), never truncated."""

    # --- text conditioning -------------------------------------------------------------
    text_encoder: str = "hash"
    """``none``, ``hash`` (deterministic word hashing, for tests), ``minilm`` or ``clip``."""
    text_max_tokens: int = 77
    hash_dim: int = 64
    """Token dimension of the hash encoder (the others have their own)."""
    clip_path: str | None = None
    """Local folder with CLIP text weights (``transformers`` format) for ``text_encoder="clip"``."""
    caption_dropout: float = 0.1
    """Probability of replacing a caption by the learned null context (classifier-free guidance)."""

    # --- rectified flow ----------------------------------------------------------------
    t_mean: float = 0.0
    t_std: float = 1.0
    """t = sigmoid(t_mean + t_std · N(0, 1)) (logit-normal)."""
    t_sampler: str = "random"
    """``random`` (i.i.d. per garment and epoch) or ``stratified`` (low-discrepancy over garment
    index and epoch, same logit-normal marginal; gp_data.train.flow.FlowNoise)."""
    pairing: str = "independent"
    """Noise-to-particle coupling: ``independent`` (the paper) or ``ot`` (per-garment exact assignment,
    max_points <= 2048; see gp_data.train.flow.FlowNoise)."""
    ot_jitter: float = 0.0
    """With ``pairing="ot"``: blend fresh noise into the paired noise, (x0 + s·e) / sqrt(1 + s²),
    which keeps X_0 ~ N(0, I) and trains on points off the straight paths (FlowNoise; no gain
    measured on benchmarks/overfit.py)."""

    # --- optimisation ------------------------------------------------------------------
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    warmup_steps: int = 1000
    lr_schedule: str = "constant"
    """``constant`` after warm-up, or ``cosine`` decay to 0 at ``steps``."""
    grad_clip: float = 1.0
    ema_decay: float = 0.9999
    steps: int = 1000
    batch_particles: int = 65536
    """Global budget of padded particles (garments × longest garment) per optimiser step."""
    sort_window: int = 32
    """Garments are sorted by length within windows of this many batches' worth (less padding)."""
    split: str = "train"
    """Split to train on: ``train``, ``val`` or ``all``."""
    repeat: int = 1
    """Draws of every garment per epoch, each with its own noise and time: more signal per optimiser
    step on a small data set (an epoch is then ``repeat`` passes)."""
    seed: int = 0
    num_workers: int = 0
    cache_dir: str | None = None
    """Folder for the decoded flat particle cache (see GarmentDataset); None reads the shards directly."""
    shuffle_block: int = 32
    """Block shuffle with locality: blocks of about this many batches' worth of storage-consecutive
    garments, visited in random order and shuffled inside (TokenBudgetBatchSampler); 0 shuffles the
    whole epoch at once (then direct Parquet reads decode about one row group per garment)."""
    rowgroup_cache_mb: float = 128.0
    """Per-process budget of decoded row groups kept (LRU) when reading the shards directly."""
    mixed_precision: str = "auto"
    """``auto`` (bf16 autocast on CUDA, fp32 on CPU), ``bf16`` (CUDA only) or ``no``."""

    # --- bookkeeping -------------------------------------------------------------------
    log_every: int = 1
    ckpt_every: int = 500
    keep_checkpoints: int = 3
    """Step checkpoints kept besides ``last.pt`` (0 keeps only ``last.pt``)."""
    quiet: bool = False

    def __post_init__(self):
        if self.model not in MODEL_PRESETS:
            raise ConfigError(f"model must be one of {sorted(MODEL_PRESETS)}, got {self.model!r}")
        depth, width, heads = self.dims
        if depth < 1 or width < 8 or heads < 1:
            raise ConfigError("depth, width and heads must be positive (width >= 8)")
        if width % heads:
            raise ConfigError(f"width {width} must be divisible by heads {heads}")
        if self.mlp_ratio <= 0:
            raise ConfigError("mlp_ratio must be > 0")
        if self.max_points < 1:
            raise ConfigError("max_points must be >= 1")
        if self.text_encoder not in TEXT_ENCODERS:
            raise ConfigError(f"text_encoder must be one of {TEXT_ENCODERS}, got {self.text_encoder!r}")
        if self.text_max_tokens < 1 or self.hash_dim < 1:
            raise ConfigError("text_max_tokens and hash_dim must be >= 1")
        if not 0.0 <= self.caption_dropout <= 1.0:
            raise ConfigError("caption_dropout must lie in [0, 1]")
        if self.t_std <= 0:
            raise ConfigError("t_std must be > 0")
        if self.pairing not in PAIRINGS:
            raise ConfigError(f"pairing must be one of {PAIRINGS}, got {self.pairing!r}")
        if self.t_sampler not in T_SAMPLERS:
            raise ConfigError(f"t_sampler must be one of {T_SAMPLERS}, got {self.t_sampler!r}")
        if self.ot_jitter < 0:
            raise ConfigError("ot_jitter must be >= 0")
        if self.pairing == "ot" and self.max_points > 2048:
            raise ConfigError("pairing='ot' needs max_points <= 2048 (an exact assignment per garment and step)")
        if self.lr <= 0 or self.weight_decay < 0 or self.grad_clip <= 0:
            raise ConfigError("lr and grad_clip must be > 0, weight_decay >= 0")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ConfigError("betas must be two numbers in [0, 1)")
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError("lr_schedule must be 'constant' or 'cosine'")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError("ema_decay must lie in [0, 1)")
        if self.steps < 0 or self.warmup_steps < 0:
            raise ConfigError("steps and warmup_steps must be >= 0")
        if self.batch_particles < self.max_points:
            raise ConfigError(
                f"batch_particles ({self.batch_particles}) must be >= max_points ({self.max_points}): "
                "otherwise the largest garments could never be batched"
            )
        if self.sort_window < 1:
            raise ConfigError("sort_window must be >= 1")
        if self.split not in ("train", "val", "all"):
            raise ConfigError("split must be 'train', 'val' or 'all'")
        if self.repeat < 1:
            raise ConfigError("repeat must be >= 1")
        if self.num_workers < 0:
            raise ConfigError("num_workers must be >= 0")
        if self.shuffle_block < 0 or self.rowgroup_cache_mb < 0:
            raise ConfigError("shuffle_block and rowgroup_cache_mb must be >= 0")
        if self.mixed_precision not in ("auto", "bf16", "no"):
            raise ConfigError("mixed_precision must be 'auto', 'bf16' or 'no'")
        if self.log_every < 1 or self.ckpt_every < 1 or self.keep_checkpoints < 0:
            raise ConfigError("log_every and ckpt_every must be >= 1, keep_checkpoints >= 0")

    @property
    def dims(self) -> tuple[int, int, int]:
        """(depth, width, heads) after applying the explicit overrides to the preset."""
        d, w, h = MODEL_PRESETS.get(self.model, (0, 0, 0))
        return (
            d if self.depth is None else int(self.depth),
            w if self.width is None else int(self.width),
            h if self.heads is None else int(self.heads),
        )

    # --- (de)serialisation: gp_data.config.ConfigFile (to_dict / from_dict / load) ---------
    _section = "train"
    _tuples = ("betas",)

    def replace(self, **kw) -> TrainConfig:
        return dataclasses.replace(self, **kw)

    def diff(self, other: TrainConfig) -> dict[str, tuple]:
        """Fields whose values differ: name -> (self value, other value)."""
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}
