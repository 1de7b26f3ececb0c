"""Rectified flow for garment particles: noise, loss, optimisation helpers and the Euler sampler.

Convention (the paper's): t = 0 is noise, t = 1 is data,

    X_t = t · X_1 + (1 − t) · X_0,   X_0 ~ N(0, I),   target v = X_1 − X_0,

with t logit-normal, t = sigmoid(m + s · N(0, 1)). The loss of one garment is the mean squared error
over its real particles and 6 channels; a batch loss is the mean over garments (a garment counts
once, whatever its particle count).

Gradient averaging under DistributedDataParallel
------------------------------------------------
DDP averages gradients over ranks: g = (1/W) Σ_r ∇L_r. Each rank therefore uses
L_r = (W / G) Σ_{garments k on rank r} ℓ_k, where G is the number of garments in the *global*
batch — known to every rank from the sampler's deterministic global plan, so no communication is
needed. Then g = (1/G) Σ_k ∇ℓ_k: exactly the gradient of the
per-garment mean over the global batch, however unevenly the garments are split across ranks.
Together with the rank-independent global batches of :class:`~gp_data.train.data.TokenBudgetBatchSampler`
and the per-garment noise of :class:`FlowNoise`, a run on W ranks follows the 1-rank run up to
floating-point summation order.
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import threading
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from gp_data.stages.captions import sample_caption
from gp_data.train.config import PAIRINGS, T_SAMPLERS, SampleConfig

# ----------------------------------------------------------------------------- noise
OT_MAX_POINTS = 2048
"""Largest garment for ``pairing="ot"`` (an exact n × n assignment per garment and step, O(n³))."""


@dataclass(frozen=True)
class FlowNoise:
    """Per-garment flow randomness as a pure function of (seed, epoch, garment index).

    Drawn in the data workers: independent of rank, worker, batch composition and resumption.

    ``pairing="independent"`` (the paper's rectified flow) pairs noise particle i with data particle
    i. ``pairing="ot"`` re-orders the noise particles by an exact minimum-squared-distance
    assignment to the garment's particles (per-garment optimal-transport coupling). A permutation
    of i.i.d. N(0, I) rows is still N(0, I), so sampling from noise stays correct, while each
    particle's target becomes a deterministic function of the whole noise set: straighter paths
    and much faster fitting of small data (benchmarks/overfit.py), at O(n³) per garment.
    """

    seed: int = 0
    t_mean: float = 0.0
    t_std: float = 1.0
    caption_dropout: float = 0.0
    pairing: str = "independent"
    ot_jitter: float = 0.0
    t_sampler: str = "random"
    caption_subsets: bool = False
    image_dropout: float = 0.0

    def __post_init__(self):
        if self.pairing not in PAIRINGS or self.t_sampler not in T_SAMPLERS:
            raise ValueError(f"unknown pairing {self.pairing!r} or t_sampler {self.t_sampler!r}")

    @classmethod
    def from_config(cls, cfg) -> FlowNoise:
        """The noise of a config: its fields of the same names (those it lacks keep their defaults)."""
        return cls(**{f.name: getattr(cfg, f.name, f.default) for f in dataclasses.fields(cls)})

    def caption(self, epoch: int, index: int, caption: str) -> str:
        """The caption a garment is trained with at (epoch, index).

        With ``caption_subsets`` a random subset of its keyword phrases in random order
        (:func:`gp_data.stages.captions.sample_caption`, the paper's supplementary A.3), drawn
        from its own stream of (seed, epoch, index); otherwise the caption unchanged.
        """
        if not self.caption_subsets or not caption:
            return caption
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, index, 0xCA]))
        return sample_caption(caption, rng)

    def keep_image(self, epoch: int, index: int) -> bool:
        """Whether the garment's image condition is kept at (epoch, index): dropped with probability
        ``image_dropout``, from a stream of its own (the caption's draw is unchanged by it)."""
        if self.image_dropout <= 0:
            return True
        return bool(np.random.default_rng(np.random.SeedSequence([self.seed, epoch, index, 0x1A])).random()
                    >= self.image_dropout)

    def draw(self, epoch: int, index: int, n: int, x1: np.ndarray | None = None) -> tuple[np.ndarray, float, bool]:
        """Returns x0 (n, 6) float32 ~ N(0, I), t in (0, 1) logit-normal, keep-caption flag.

        ``x1`` (n, 6), the model-space garment, is needed for ``pairing="ot"``.

        The stream is a torch CPU generator seeded from ``SeedSequence([seed, epoch, index])``:
        its Gaussian sampler is ~3.5x faster than numpy's float32 ziggurat on this machine (noise
        was half of the loader's time per particle, benchmarks/loader.py).
        """
        g = seeded_generator(np.random.SeedSequence([self.seed, epoch, index]).generate_state(2, np.uint32))
        x0 = torch.randn((n, 6), generator=g, dtype=torch.float32).numpy()
        z, u_keep = torch.randn(1, generator=g, dtype=torch.float64), torch.rand(1, generator=g, dtype=torch.float64)
        if self.t_sampler == "stratified":
            # Low-discrepancy times: u = frac(u0 + φ·index + ψ·epoch) with irrational φ, ψ is
            # uniform over garments and epochs, but any run of consecutive indices (a batch, or the
            # repeats of a garment) and any garment's successive epochs cover (0, 1) evenly, as VDM's
            # low-discrepancy sampler (no measurable gain on benchmarks/overfit.py, docs/training.md).
            u0 = np.random.SeedSequence([self.seed, 0x7E]).generate_state(1, np.uint32)[0] / 2.0**32
            u = (u0 + _PHI * index + _PSI * epoch) % 1.0
            z = _NORMAL.inv_cdf(min(max(u, 1e-9), 1.0 - 1e-9))
        t = float(1.0 / (1.0 + math.exp(-(self.t_mean + self.t_std * float(z)))))
        keep = bool(float(u_keep) >= self.caption_dropout)  # independent of t in both samplers
        if self.pairing == "ot":
            if x1 is None or len(x1) != n:
                raise ValueError("pairing='ot' needs the garment's particles")
            if n > OT_MAX_POINTS:
                raise ValueError(f"pairing='ot' supports at most {OT_MAX_POINTS} particles, got {n}")
            _, col = linear_sum_assignment(cdist(x1, x0, "sqeuclidean"))  # rows come back as arange(n)
            x0 = np.ascontiguousarray(x0[col])
            if self.ot_jitter > 0:
                # Soften the coupling: (x0_ot + s·e) / sqrt(1 + s²) with fresh e ~ N(0, I) is still
                # N(0, I) (x0_ot is a permutation of i.i.d. normals), so the flow stays exact, while
                # training points now lie up to ~s·(1 − t) off the straight OT paths and the target
                # x1 − x0 leads them back (meant against sampling drift; no gain measured on
                # benchmarks/overfit.py for s = 0.2, 0.5).
                e = torch.randn((n, 6), generator=g, dtype=torch.float32).numpy()
                x0 = ((x0 + self.ot_jitter * e) / np.float32(math.sqrt(1.0 + self.ot_jitter ** 2))).astype(np.float32)
        return x0, t, keep


_PHI = (math.sqrt(5.0) - 1.0) / 2.0  # golden-ratio conjugate
_PSI = math.sqrt(2.0) - 1.0
_NORMAL = statistics.NormalDist()
_LOCAL = threading.local()


def seeded_generator(state: np.ndarray) -> torch.Generator:
    """This thread's reusable CPU generator, re-seeded with the 64 bits of ``state`` (2 uint32).

    Re-seeding is cheap and creating a generator is not; a forked DataLoader worker gets its own
    copy of the object, so no state is ever shared.
    """
    g = getattr(_LOCAL, "generator", None)
    if g is None:
        g = _LOCAL.generator = torch.Generator()
    g.manual_seed((int(state[0]) << 32 | int(state[1])) & ((1 << 63) - 1))
    return g


def logit_normal(n: int, mean: float = 0.0, std: float = 1.0, generator: torch.Generator | None = None,
                 device=None) -> torch.Tensor:
    """(n,) float32 times t = sigmoid(mean + std · N(0, 1))."""
    z = torch.randn(n, generator=generator, device=device)
    return torch.sigmoid(mean + std * z)


def interpolate(x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """X_t = t · X_1 + (1 − t) · X_0 for (B, L, C) tensors and (B,) times."""
    t = t.to(x1.dtype).view(-1, *([1] * (x1.dim() - 1)))
    return t * x1 + (1 - t) * x0


def per_garment_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked MSE per garment.

    pred, target : (B, L, C); mask : (B, L) bool. Returns (B,) float32: mean over real particles and
    C channels of each garment.
    """
    err = (pred.float() - target.float()).pow(2).sum(-1)  # (B, L)
    err = torch.where(mask, err, torch.zeros((), dtype=err.dtype, device=err.device))
    n = mask.sum(-1).clamp(min=1).to(err.dtype) * pred.shape[-1]
    return err.sum(-1) / n


def flow_loss(model, batch: dict, context=None, context_mask=None, keep=None, image=None) -> torch.Tensor:
    """Per-garment rectified-flow loss (B,) on a :func:`~gp_data.train.batching.pad_collate` batch
    with noise; ``image`` is the model's image condition (:func:`gp_data.train.image.model_image`)."""
    x1, x0, t, mask = batch["particles"], batch["x0"], batch["t"], batch["mask"]
    xt = interpolate(x0, x1, t)
    pred = model(xt, t, mask, context, context_mask, keep) if image is None else \
        model(xt, t, mask, context, context_mask, keep, image=image)
    return per_garment_loss(pred, x1 - x0, mask)


# ----------------------------------------------------------------------------- optimisation
def make_optimizer(model: torch.nn.Module, lr: float, betas=(0.9, 0.999), weight_decay: float = 0.0):
    """AdamW; weight decay only on matrices (not on biases, norms, embeddings of size 1 × width)."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (decay if p.dim() >= 2 and "null_context" not in name else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=tuple(betas), foreach=True)


def lr_factor(step: int, warmup_steps: int, total_steps: int, schedule: str = "constant") -> float:
    """Multiplier of the base learning rate at optimiser step ``step`` (0-based): linear warm-up, then
    constant or cosine decay to 0 at ``total_steps``."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    if schedule == "cosine" and total_steps > warmup_steps:
        p = min(1.0, (step - warmup_steps) / (total_steps - warmup_steps))
        return 0.5 * (1.0 + math.cos(math.pi * p))
    return 1.0


def make_scheduler(optimizer, warmup_steps: int, total_steps: int, schedule: str = "constant"):
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, warmup_steps, total_steps, schedule))


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers (fp32 shadow).

    The effective decay warms up as min(decay, (1 + n) / (10 + n)) so early averages are not dominated
    by the random initialisation.
    """

    def __init__(self, model: torch.nn.Module, decay: float = 0.9999):
        self.decay = float(decay)
        self.num_updates = 0
        self.shadow = {k: v.detach().clone().float() for k, v in model.state_dict().items()
                       if v.dtype.is_floating_point}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.num_updates += 1
        d = min(self.decay, (1 + self.num_updates) / (10 + self.num_updates))
        sd = model.state_dict()
        keys = list(self.shadow)
        torch._foreach_lerp_([self.shadow[k] for k in keys], [sd[k].detach().float() for k in keys], 1.0 - d)

    def state_dict(self) -> dict:
        return {"decay": self.decay, "num_updates": self.num_updates, "shadow": self.shadow}

    def load_state_dict(self, d: dict) -> None:
        self.decay, self.num_updates = float(d["decay"]), int(d["num_updates"])
        self.shadow = {k: v.clone().float() for k, v in d["shadow"].items()}

    def copy_to(self, model: torch.nn.Module) -> None:
        sd = model.state_dict()
        with torch.no_grad():
            for k, v in self.shadow.items():
                sd[k].copy_(v.to(sd[k].dtype))


def restore_model(model: torch.nn.Module, ck: dict, use_ema: bool, device) -> torch.device:
    """Load a checkpoint's weights into ``model`` (the EMA weights if ``use_ema``), move it to
    ``device`` in eval mode; returns the torch device. Shared by GPF and PPF sampling."""
    model.load_state_dict(ck["model"])
    if use_ema:
        ema = EMA(model)
        ema.load_state_dict(ck["ema"])
        ema.copy_to(model)
    dev = torch.device(device)
    model.to(dev).eval()
    return dev


# ----------------------------------------------------------------------------- sampling
DEFAULT_STEPS = SampleConfig.steps
"""Euler steps of the official sampler: 250 (``gpdata sample`` / ``edit`` defaults)."""
DEFAULT_SHIFT = SampleConfig.shift
"""The official sampler's time shift 0.3 in this module's parametrisation, 1 / 0.3 (see :func:`time_grid`)."""


def use_autocast(device, mixed_precision: str = "auto") -> bool:
    """The one bf16-autocast rule of training, sampling and editing: CUDA and ``auto`` / ``bf16``."""
    return torch.device(device).type == "cuda" and mixed_precision in ("auto", "bf16")


def bf16_autocast(device, enabled: bool):
    """The bf16 autocast context on ``device``, active when ``enabled`` (:func:`use_autocast`)."""
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=enabled)


def time_grid(steps: int, shift: float = 1.0) -> np.ndarray:
    """(steps + 1,) float64 times from 0 (noise) to 1 (data).

    ``shift`` > 1 spends more steps near the noise end (SD3-style): with noise level σ = 1 − t,
    σ' = shift · σ / (1 + (shift − 1) · σ). In terms of t this is t' = s·t / (1 + (s − 1)·t) with
    s = 1 / shift — the official GarmentParticles sampler's ``timestep_shift`` s — so its s = 0.3
    is ``shift = 1 / 0.3`` (:data:`DEFAULT_SHIFT`; the algebra is checked in tests/test_flow.py).
    """
    if steps < 1:
        raise ValueError("steps must be >= 1")
    if shift <= 0:
        raise ValueError("shift must be > 0")
    sigma = 1.0 - np.linspace(0.0, 1.0, steps + 1)
    sigma = shift * sigma / (1.0 + (shift - 1.0) * sigma)
    return 1.0 - sigma


@torch.no_grad()
def guided_velocity(model, x: torch.Tensor, t, mask: torch.Tensor, context=None, context_mask=None,
                    keep: torch.Tensor | None = None, cfg_scale: float = 1.0, autocast: bool = False,
                    uncond: tuple | None = None, image: tuple | None = None) -> torch.Tensor:
    """v_θ(X, t; c) with classifier-free guidance v = v_u + s · (v_c − v_u): the one velocity of
    sampling and editing (float32, (B, L, C)).

    Parameters
    ----------
    x : (B, L, C); t : float or (B,) times; mask : (B, L) bool
    context, context_mask : condition tokens (B, T, D) / (B, T) bool, or None (unconditional)
    keep : (B,) bool, False makes that row unconditional; default all True
    cfg_scale : guidance scale s; 1 skips the unconditional pass
    autocast : bf16 autocast (:func:`use_autocast`)
    uncond : (tokens, mask) of the unconditional pass, e.g. the empty caption's encoding for a
        model without a null token; default: the same tokens with ``keep`` False (the null token)
    image : (pixels or features (B, V, ...), keep (B,) bool) of a model with an image condition;
        the unconditional pass drops it (keep False) together with the caption
    """
    B = x.shape[0]
    tt = t if isinstance(t, torch.Tensor) else torch.full((B,), float(t), device=x.device, dtype=torch.float32)
    keep_c = torch.ones(B, dtype=torch.bool, device=x.device) if keep is None else keep.to(x.device)
    img = {} if image is None else {"image": image}
    has_cond = (context is not None and bool(keep_c.any())) or (image is not None and bool(image[1].any()))
    use_cfg = cfg_scale != 1.0 and has_cond
    with bf16_autocast(x.device, autocast):
        if not use_cfg:
            return model(x, tt, mask, context, context_mask, keep_c, **img).float()
        img_u = {} if image is None else {"image": (image[0], torch.zeros_like(image[1]))}
        if context is None:
            ctx_u, cmask_u, keep_u = None, None, keep_c
        elif uncond is None:
            ctx_u, cmask_u, keep_u = context, context_mask, torch.zeros_like(keep_c)
        else:
            ctx_u, cmask_u, keep_u = uncond[0], uncond[1], torch.ones_like(keep_c)
        if context is not None and ctx_u.shape[1] == context.shape[1]:  # one batched pass
            two = {} if image is None else {"image": (torch.cat([image[0], image[0]]),
                                                      torch.cat([image[1], img_u["image"][1]]))}
            v = model(torch.cat([x, x]), torch.cat([tt, tt]), torch.cat([mask, mask]), torch.cat([context, ctx_u]),
                      torch.cat([context_mask, cmask_u]), torch.cat([keep_c, keep_u]), **two).float()
            v_c, v_u = v[:B], v[B:]
        else:
            v_c = model(x, tt, mask, context, context_mask, keep_c, **img).float()
            v_u = model(x, tt, mask, ctx_u, cmask_u, keep_u, **img_u).float()
    return v_u + cfg_scale * (v_c - v_u)


@torch.no_grad()
def euler_sample(model, x0: torch.Tensor, mask: torch.Tensor, context=None, context_mask=None,
                 steps: int = 100, shift: float = 1.0, cfg_scale: float = 1.0, record: tuple[int, ...] = (),
                 autocast: bool = False, keep: torch.Tensor | None = None, uncond: tuple | None = None, on_step=None,
                 image: tuple | None = None):
    """Integrate dX/dt = v(X, t) from t = 0 (x0, noise) to t = 1 with Euler steps.

    Generic over the state's shape: (B, L, C) with a (B, L) mask, any conditioning the model takes.
    The user-facing defaults (``gpdata sample``) are :data:`DEFAULT_STEPS` / :data:`DEFAULT_SHIFT`.

    Parameters
    ----------
    x0 : (B, L, C) noise; mask : (B, L) bool
    context, context_mask, keep, cfg_scale, autocast, uncond, image : as :func:`guided_velocity`
    record : step indices (0..steps) whose states are also returned (for particle assignment)
    on_step : called with no argument after each Euler step (progress bars), or None

    Returns
    -------
    x1 : (B, L, C) final state; states : list of (B, L, C) for ``record`` (in that order)
    """
    ts = time_grid(steps, shift)
    x = x0.clone()
    states = {}
    if 0 in record:
        states[0] = x.clone()
    for i in range(steps):
        v = guided_velocity(model, x, float(ts[i]), mask, context, context_mask, keep, cfg_scale, autocast, uncond,
                            image)
        x = x + float(ts[i + 1] - ts[i]) * v
        if i + 1 in record:
            states[i + 1] = x.clone()
        if on_step is not None:
            on_step()
    return x, [states[r] for r in record]
