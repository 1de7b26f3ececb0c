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

NORMS = ("rms", "layer")
IMAGE_ENCODERS = ("none", "cnn", "vision", "auto")
IMAGE_ATTENTION = ("extra", "shared")
IMAGE_MODES = ("silhouette", "depth", "sketch")
"""Renders of gp_data.train.views.render_views."""
NULL_CAPTIONS = ("auto", "learned", "empty")
PAD_TOKENS = ("auto", "batch", "max")


@dataclass(frozen=True)
class RunConfig(ConfigFile):
    """What every training run of gp_data (GPF and PPF) has: the transformer's size, the
    rectified-flow time law, the optimiser, its schedule and EMA, and the loop's bookkeeping
    (gp_data.train.loop reads exactly these). :class:`TrainConfig` and
    :class:`gp_data.train.ppf_config.PPFConfig` add their model's own fields."""

    # --- transformer size --------------------------------------------------------------
    model: str = "tiny"
    """Size preset (``tiny``, ``small``, ``base``, ``large``, ``xl``); depth/width/heads override it."""
    depth: int | None = None
    width: int | None = None
    heads: int | None = None
    mlp_ratio: float = 4.0
    qk_norm: bool = True
    """RMS-normalise queries and keys per head (stabilises attention logits at large width)."""

    # --- rectified flow ----------------------------------------------------------------
    t_mean: float = 0.0
    t_std: float = 1.0
    """t = sigmoid(t_mean + t_std · N(0, 1)) (logit-normal)."""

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
    split: str = "train"
    """Split to train on: ``train``, ``val`` or ``all``."""
    repeat: int = 1
    """Draws of every garment per epoch, each with its own noise and time: more signal per optimiser
    step on a small data set (an epoch is then ``repeat`` passes)."""
    seed: int = 0
    num_workers: int = 0
    mixed_precision: str = "auto"
    """``auto`` (bf16 autocast on CUDA, fp32 on CPU), ``bf16`` (CUDA only) or ``no``."""
    cpu_threads: int | None = None
    """torch threads when training on CPU (None keeps torch's default). On a shared, loaded box one
    thread was ~10x faster per step than two (oversubscription), hence 1 in configs/ppf-tiny.json."""

    # --- bookkeeping -------------------------------------------------------------------
    log_every: int = 1
    ckpt_every: int = 500
    keep_checkpoints: int = 3
    """Step checkpoints kept besides ``last.pt`` (0 keeps only ``last.pt``)."""
    quiet: bool = False

    _tuples = ("betas",)
    _resumable = frozenset({"steps", "num_workers", "cpu_threads", "quiet", "log_every", "ckpt_every",
                            "keep_checkpoints"})
    """Fields that may change between a run and its resumption: they steer the process, not the maths
    (except ``steps`` under lr_schedule="cosine", where a new total re-shapes the remaining decay)."""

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
        if self.t_std <= 0:
            raise ConfigError("t_std must be > 0")
        if self.lr <= 0 or self.weight_decay < 0 or self.grad_clip <= 0:
            raise ConfigError("lr and grad_clip must be > 0, weight_decay >= 0")
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ConfigError("betas must be two numbers in [0, 1)")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError("lr_schedule must be 'constant' or 'cosine'")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError("ema_decay must lie in [0, 1)")
        if self.steps < 0 or self.warmup_steps < 0:
            raise ConfigError("steps and warmup_steps must be >= 0")
        if self.split not in ("train", "val", "all"):
            raise ConfigError("split must be 'train', 'val' or 'all'")
        if self.repeat < 1:
            raise ConfigError("repeat must be >= 1")
        if self.num_workers < 0 or (self.cpu_threads is not None and self.cpu_threads < 1):
            raise ConfigError("num_workers must be >= 0 and cpu_threads >= 1")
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

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)

    def diff(self, other) -> dict[str, tuple]:
        """Fields whose values differ: name -> (self value, other value)."""
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}

    def resume_conflicts(self, saved: dict) -> dict[str, tuple]:
        """The non-resumable fields in which this config differs from a checkpoint's ``saved`` dict."""
        return {k: v for k, v in type(self).from_dict(saved).diff(self).items() if k not in self._resumable}


@dataclass(frozen=True)
class TrainConfig(RunConfig):
    """Everything a GPF run depends on (besides :class:`RunConfig`); stored in every checkpoint."""

    # --- model -------------------------------------------------------------------------
    swiglu: bool = True
    """SwiGLU MLP of hidden ⌊2/3 · mlp_ratio · width⌋ (the paper's LightningDiT); False: GELU (DiT)."""
    norm: str = "rms"
    """Block normalisation: ``rms`` (RMSNorm, the paper's LightningDiT) or ``layer`` (LayerNorm, DiT)."""
    time_scale: float = 1.0
    """The time embedding sees ``time_scale · t``: 1 (t in [0, 1], the official code) or 1000 (DiT)."""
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
    """Probability of dropping a caption (classifier-free guidance), see ``null_caption``."""
    caption_subsets: bool = True
    """Train on a random subset of each caption's keyword phrases, drawn per (seed, epoch, garment)
    (gp_data.stages.captions.sample_caption; the paper's supplementary A.3); False: full captions."""
    null_caption: str = "auto"
    """What a dropped caption becomes: ``learned`` (a learned null token the context is always
    prefixed with), ``empty`` (the encoding of the empty caption, the paper's CLIP scheme) or
    ``auto`` (``empty`` with CLIP, ``learned`` otherwise)."""
    pad_tokens: str = "auto"
    """Text tokens: ``max`` (always ``text_max_tokens`` tokens, all attended: CLIP's 77), ``batch``
    (padded to the batch's longest, padding masked) or ``auto`` (``max`` with CLIP, else ``batch``)."""

    # --- image / sketch conditioning ------------------------------------------------------
    image_encoder: str = "none"
    """Image condition: ``none``; ``cnn`` (a small trainable CNN, part of the model); ``vision`` (a
    frozen local CLIP / DINOv2-style vision model in transformers format at ``image_model_path``,
    its tokens projected); ``auto`` (``vision`` when that folder exists, else ``cnn``). The images
    are rendered from each garment's own particles (gp_data.train.views)."""
    image_model_path: str | None = None
    """Local folder of the vision model (or GP_DATA_VISION_PATH)."""
    image_mode: str = "depth"
    """What the images show: ``depth`` (shaded render), ``silhouette`` (mask) or ``sketch`` (outline
    and visible seams/hems), gp_data.train.views.render_views."""
    image_views: tuple = ("front", "back")
    """Views rendered (names or azimuths); their tokens are averaged (the paper's multiview GPF)."""
    image_resolution: int = 64
    """Pixels per side of the rendered views (a multiple of 8; the vision model resizes to its own)."""
    image_attention: str = "extra"
    """``extra``: a second cross-attention per block for the image tokens (the paper, after
    IP-adapter; output zero-initialised); ``shared``: image tokens join the text tokens in the one
    cross-attention."""
    image_dropout: float = 0.1
    """Probability of dropping the image (classifier-free guidance), drawn independently of the caption's."""
    init_from: str | None = None
    """A run folder or checkpoint whose weights initialise the model (the paper fine-tunes its image
    model from the text model); parameters it lacks (the image parts) keep their initialisation."""

    # --- rectified flow ----------------------------------------------------------------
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

    # --- batches and data ----------------------------------------------------------------
    batch_particles: int = 65536
    """Global budget of padded particles (garments × longest garment) per optimiser step."""
    sort_window: int = 32
    """Garments are sorted by length within windows of this many batches' worth (less padding)."""
    cache_dir: str | None = None
    """Folder for the decoded flat particle cache (see GarmentDataset); None reads the shards directly."""
    shuffle_block: int = 32
    """Block shuffle with locality: blocks of about this many batches' worth of storage-consecutive
    garments, visited in random order and shuffled inside (TokenBudgetBatchSampler); 0 shuffles the
    whole epoch at once (then direct Parquet reads decode about one row group per garment)."""
    rowgroup_cache_mb: float = 128.0
    """Per-process budget of decoded row groups kept (LRU) when reading the shards directly."""
    val_every: int = 500
    """Every this many steps (and at the end) log the flow loss on the ``val`` split (fixed noise and
    times, so the numbers are comparable across steps) as ``val_loss`` in log.jsonl; 0 disables."""
    val_garments: int = 64
    """Validation garments used (a fixed seeded subset when the split has more)."""
    tensorboard: bool = True
    """Also write the loss curves to ``RUN/tensorboard`` when the ``tensorboard`` package is importable."""

    _section = "train"
    _tuples = ("betas", "image_views")
    _resumable = RunConfig._resumable | {"cache_dir", "rowgroup_cache_mb", "val_every", "val_garments",
                                         "tensorboard"}

    def __post_init__(self):
        super().__post_init__()
        if self.max_points < 1:
            raise ConfigError("max_points must be >= 1")
        if self.norm not in NORMS:
            raise ConfigError(f"norm must be one of {NORMS}, got {self.norm!r}")
        if self.time_scale <= 0:
            raise ConfigError("time_scale must be > 0")
        if self.null_caption not in NULL_CAPTIONS or self.pad_tokens not in PAD_TOKENS:
            raise ConfigError(f"null_caption must be one of {NULL_CAPTIONS} and pad_tokens one of {PAD_TOKENS}")
        if self.val_every < 0 or self.val_garments < 1:
            raise ConfigError("val_every must be >= 0 and val_garments >= 1")
        if self.text_encoder not in TEXT_ENCODERS:
            raise ConfigError(f"text_encoder must be one of {TEXT_ENCODERS}, got {self.text_encoder!r}")
        if self.text_max_tokens < 1 or self.hash_dim < 1:
            raise ConfigError("text_max_tokens and hash_dim must be >= 1")
        if not 0.0 <= self.caption_dropout <= 1.0:
            raise ConfigError("caption_dropout must lie in [0, 1]")
        if self.image_encoder not in IMAGE_ENCODERS or self.image_attention not in IMAGE_ATTENTION:
            raise ConfigError(f"image_encoder must be one of {IMAGE_ENCODERS} and image_attention one of "
                              f"{IMAGE_ATTENTION}")
        if self.image_mode not in IMAGE_MODES or not self.image_views:
            raise ConfigError(f"image_mode must be one of {IMAGE_MODES}, image_views not empty")
        if self.image_resolution < 8 or self.image_resolution % 8 or not 0.0 <= self.image_dropout <= 1.0:
            raise ConfigError("image_resolution must be a multiple of 8 (>= 8), image_dropout in [0, 1]")
        if self.pairing not in PAIRINGS:
            raise ConfigError(f"pairing must be one of {PAIRINGS}, got {self.pairing!r}")
        if self.t_sampler not in T_SAMPLERS:
            raise ConfigError(f"t_sampler must be one of {T_SAMPLERS}, got {self.t_sampler!r}")
        if self.ot_jitter < 0:
            raise ConfigError("ot_jitter must be >= 0")
        if self.pairing == "ot" and self.max_points > 2048:
            raise ConfigError("pairing='ot' needs max_points <= 2048 (an exact assignment per garment and step)")
        if self.batch_particles < self.max_points:
            raise ConfigError(
                f"batch_particles ({self.batch_particles}) must be >= max_points ({self.max_points}): "
                "otherwise the largest garments could never be batched"
            )
        if self.sort_window < 1:
            raise ConfigError("sort_window must be >= 1")
        if self.shuffle_block < 0 or self.rowgroup_cache_mb < 0:
            raise ConfigError("shuffle_block and rowgroup_cache_mb must be >= 0")

    @property
    def null_mode(self) -> str:
        """``learned`` or ``empty``: :attr:`null_caption` with ``auto`` resolved by the encoder."""
        if self.null_caption != "auto":
            return self.null_caption
        return "empty" if self.text_encoder == "clip" else "learned"

    @property
    def pad_mode(self) -> str:
        """``max`` or ``batch``: :attr:`pad_tokens` with ``auto`` resolved by the encoder."""
        if self.pad_tokens != "auto":
            return self.pad_tokens
        return "max" if self.text_encoder == "clip" else "batch"


@dataclass(frozen=True)
class SampleConfig:
    """How a trained GPF is integrated: shared by ``sample``, ``interpolate`` and ``edit``.

    The defaults are the official sampler's: 250 Euler steps and time shift 0.3 in its
    parametrisation, ``1 / 0.3`` in ours (gp_data.train.flow.time_grid).
    """

    steps: int = 250
    shift: float = 1.0 / 0.3
    cfg_scale: float = 1.0
    """Classifier-free guidance scale (1 = plain conditional, no unconditional pass)."""
    seed: int = 0
    """Noise seed; noise is drawn on the CPU so results do not depend on the device."""
    caption: str | None = None
    """Text condition (None = unconditional)."""
    n_samples: int = 1
    use_ema: bool = True
    checkpoint: str | None = None
    """Checkpoint file (name in RUN/checkpoints or a path); None = last.pt."""
    device: str = "cpu"
    image: tuple | None = None
    """Image condition of an image-conditioned run: one picture file per view of the run (PNG; a
    silhouette or sketch for runs trained on those), or one particle file / data set whose garment
    is rendered in the run's frame (gp_data.train.sample.condition_pictures). None: no image."""

    def __post_init__(self):
        if self.steps < 1 or self.shift <= 0 or self.n_samples < 1:
            raise ConfigError("steps and n_samples must be >= 1, shift > 0")

    def replace(self, **kw) -> SampleConfig:
        return dataclasses.replace(self, **kw)


EDIT_UPDATES = ("paper", "adam")


@dataclass(frozen=True)
class EditConfig:
    """Every setting of an objective-guided edit (gp_data.train.edit, the paper's Algorithm 1).

    ``opt_n`` / ``lr`` None take the defaults of the update and loss (gp_data.train.edit.LOSS_DEFAULTS;
    for ``paper`` the supplementary A.5 ranges). ``update``: ``paper`` is Algorithm 1's step
    X̂_1 <- X̂_1 − η ∇L on the per-point sum, in units of the data set's length scale of the
    projected columns; ``adam`` (the default: it converged best on every task measured,
    docs/editing.md) is the official code's variant (Adam of rate ``lr`` on X̂_1 in model space,
    the result blended (1 − t) · X̂_1' + t · X̂_1, no re-noising).
    """

    task: str = "complete"
    n_points: int = 1024
    stop_t: float = 0.8
    """Guide while t <= stop_t (t = 0 is noise); < 0 disables guidance."""
    opt_n: int | None = None
    lr: float | None = None
    update: str = "adam"
    emd_p: int = 2
    """EMD guidance cost |a − b|^p: 2 (squared, the official code) or 1."""
    loss: str | None = None
    """Override the task's loss (``emd``, ``chamfer``, ``one_sided_chamfer``)."""
    method: str = "auto"
    """EMD solver: ``auto``, ``exact`` or ``sinkhorn``."""
    view: object = None
    """Silhouette view (a view name, an azimuth in degrees or a (3, 2) matrix); None = the PNG's or front."""
    bounds: tuple | None = None
    """Silhouette PNG extent (left, right, bottom, top) cm; None = its gp_data:bounds chunk."""
    garment: str | None = None
    """Garment of a multi-garment Parquet observation (default: the first)."""
    scale: float | None = None
    """Length unit s (cm) of the ``paper`` step; None = the projection's scale from the run's stats."""
    baseline: bool = True
    """Also draw the unguided samples of the same seeds (for the ratio)."""
    sampler: SampleConfig = SampleConfig(shift=1.0)
    """Steps, shift, guidance scale, caption, seed, sample count and checkpoint. The shift defaults
    to 1, Algorithm 1's uniform grid t = δ / T (measured better for guidance than the sampler's
    shifted grid, docs/editing.md)."""

    def __post_init__(self):
        if self.n_points < 1:
            raise ConfigError("n_points must be >= 1")
        if (self.opt_n is not None and self.opt_n < 0) or (self.lr is not None and self.lr < 0):
            raise ConfigError("opt_n and lr must be >= 0")
        if self.update not in EDIT_UPDATES:
            raise ConfigError(f"update must be one of {EDIT_UPDATES}, got {self.update!r}")
        if self.emd_p not in (1, 2):
            raise ConfigError("emd_p must be 1 or 2")
        if isinstance(self.sampler, dict):
            object.__setattr__(self, "sampler", SampleConfig(**self.sampler))

    def replace(self, **kw) -> EditConfig:
        """A copy with fields replaced; SampleConfig fields (steps, seed, caption ...) go to ``sampler``."""
        inner = {k: kw.pop(k) for k in list(kw) if k in SAMPLE_FIELDS}
        sampler = kw.pop("sampler", self.sampler)
        return dataclasses.replace(self, sampler=sampler.replace(**inner) if inner else sampler, **kw)


SAMPLE_FIELDS = frozenset(f.name for f in dataclasses.fields(SampleConfig))
