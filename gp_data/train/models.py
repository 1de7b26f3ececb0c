"""GPF: a diffusion transformer (DiT) over unordered sets of garment particles.

Architecture (per block, pre-norm, DiT adaLN-Zero time conditioning; cross-attention as in TRELLIS)::

    c = MLP(sinusoidal(time_scale · t))                  # (B, W) time embedding
    shift1, scale1, gate1, shift2, scale2, gate2 = Linear(SiLU(c))     # zero-initialised
    x = x + gate1 · SelfAttn(N(x) · (1 + scale1) + shift1, key mask = particle mask)
    x = x + CrossAttn(N'(x), text tokens, key mask = text mask)        # N' has affine weights
    x = x + gate2 · MLP(N(x) · (1 + scale2) + shift2)

The defaults are the paper's LightningDiT block: N = RMSNorm, a SwiGLU MLP of hidden size
⌊2/3 · mlp_ratio · W⌋, and t ∈ [0, 1] embedded as is (``time_scale`` 1). ``norm="layer"``,
``swiglu=False`` and ``time_scale=1000`` give the original DiT block (GELU MLP, LayerNorm, DiT's
1000 · t), which checkpoints of format ``gp_data.train/1`` were trained with.

Input is a linear map 6 -> W, output an adaLN-modulated linear map W -> 6 initialised to zero (the
untrained model predicts v = 0). There is **no positional encoding**: the network is permutation
equivariant, and padding never reaches a real particle (attention masks exclude padded keys; every
other layer acts per token). With ``null_token`` (the default for the hash and MiniLM encoders) the
text context is prefixed by a learned null token, so a dropped or empty caption attends to that
token alone (classifier-free guidance) and a row of the cross-attention is never fully masked;
without it (the paper's CLIP scheme) a dropped caption is the encoding of the empty caption, and
the encoder returns its full 77 tokens, all attended.

Attention uses ``torch.nn.functional.scaled_dot_product_attention`` with a boolean mask (True =
attend), which dispatches to fused kernels on CUDA and to the flash CPU kernel on CPU.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from gp_data.train.config import MODEL_PRESETS
from gp_data.train.text import encoder_dim


def timestep_embedding(t: torch.Tensor, dim: int = 256, max_period: float = 10_000.0,
                       scale: float = 1.0) -> torch.Tensor:
    """Sinusoidal embedding of ``scale · t`` for t in [0, 1]: (B,) -> (B, dim) float32."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = (scale * t.float())[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class TimestepEmbedder(nn.Module):
    def __init__(self, width: int, freq_dim: int = 256, scale: float = 1.0):
        super().__init__()
        self.freq_dim, self.scale = freq_dim, float(scale)
        self.mlp = nn.Sequential(nn.Linear(freq_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(timestep_embedding(t, self.freq_dim, scale=self.scale).to(self.mlp[0].weight.dtype))


def make_norm(kind: str, width: int, affine: bool = False) -> nn.Module:
    """RMSNorm (the paper's LightningDiT) or LayerNorm over the last dimension, eps 1e-6."""
    if kind == "rms":
        return nn.RMSNorm(width, eps=1e-6, elementwise_affine=affine)
    if kind == "layer":
        return nn.LayerNorm(width, eps=1e-6, elementwise_affine=affine)
    raise ValueError(f"norm must be 'rms' or 'layer', got {kind!r}")


class Attention(nn.Module):
    """Multi-head attention; self-attention when ``context`` is None. Optional per-head RMS qk-norm."""

    def __init__(self, width: int, heads: int, qk_norm: bool = True, context_dim: int | None = None):
        super().__init__()
        self.heads, self.head_dim = heads, width // heads
        self.cross = context_dim is not None
        if self.cross:
            self.q = nn.Linear(width, width)
            self.kv = nn.Linear(context_dim, 2 * width)
        else:
            self.qkv = nn.Linear(width, 3 * width)
        self.q_norm = nn.RMSNorm(self.head_dim, eps=1e-6) if qk_norm else nn.Identity()
        self.k_norm = nn.RMSNorm(self.head_dim, eps=1e-6) if qk_norm else nn.Identity()
        self.proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, L, W); key_mask (B, Lk) bool (True = attend); context (B, Lk, Dc) for cross-attention."""
        B, L, W = x.shape
        H, D = self.heads, self.head_dim
        if self.cross:
            q = self.q(x).view(B, L, H, D)
            k, v = self.kv(context).view(B, context.shape[1], 2, H, D).unbind(2)
        else:
            q, k, v = self.qkv(x).view(B, L, 3, H, D).unbind(2)
        q, k = self.q_norm(q), self.k_norm(k)
        q, k, v = (a.transpose(1, 2) for a in (q, k, v))  # (B, H, L, D)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask[:, None, None, :])
        return self.proj(o.transpose(1, 2).reshape(B, L, W))


class MLP(nn.Module):
    def __init__(self, width: int, ratio: float, swiglu: bool):
        super().__init__()
        self.swiglu = swiglu
        if swiglu:  # LightningDiT's SwiGLU: hidden ⌊2/3 · ratio · width⌋ (same parameters as the GELU MLP)
            hidden = int(2 / 3 * ratio * width)
            self.fc1 = nn.Linear(width, 2 * hidden)
        else:
            hidden = int(ratio * width)
            self.fc1 = nn.Linear(width, hidden)
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x):
        h = self.fc1(x)
        if self.swiglu:
            a, b = h.chunk(2, dim=-1)
            h = F.silu(a) * b
        else:
            h = F.gelu(h, approximate="tanh")
        return self.fc2(h)


def modulate(x, shift, scale):
    return x * (1 + scale[:, None]) + shift[:, None]


class Block(nn.Module):
    """A LightningDiT block: adaLN-modulated self-attention, cross-attention to the condition
    (``cross``), optionally a second cross-attention to image tokens (``image_cross``: the paper's
    IP-adapter-style extension, its output projection zero-initialised so that a text model it is
    added to starts unchanged), and the MLP."""

    def __init__(self, width: int, heads: int, mlp_ratio: float, swiglu: bool, qk_norm: bool, cross: bool,
                 norm: str = "rms", image_cross: bool = False):
        super().__init__()
        self.norm1 = make_norm(norm, width)
        self.attn = Attention(width, heads, qk_norm)
        self.cross = cross
        if cross:
            self.norm_c = make_norm(norm, width, affine=True)
            self.cross_attn = Attention(width, heads, qk_norm, context_dim=width)
        self.image_cross = image_cross
        if image_cross:
            self.norm_i = make_norm(norm, width, affine=True)
            self.image_attn = Attention(width, heads, qk_norm, context_dim=width)
        self.norm2 = make_norm(norm, width)
        self.mlp = MLP(width, mlp_ratio, swiglu)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))

    def forward(self, x, c, mask, ctx, ctx_mask, img=None, img_mask=None):
        s1, sc1, g1, s2, sc2, g2 = self.ada(c).chunk(6, dim=-1)
        x = x + g1[:, None] * self.attn(modulate(self.norm1(x), s1, sc1), mask)
        if self.cross:
            x = x + self.cross_attn(self.norm_c(x), ctx_mask, ctx)
        if self.image_cross:
            x = x + self.image_attn(self.norm_i(x), img_mask, img)
        x = x + g2[:, None] * self.mlp(modulate(self.norm2(x), s2, sc2))
        return x


class PatchCNN(nn.Module):
    """The small trainable image encoder: three stride-2 convolutions turn an (N, R, R) picture into
    (R/8)² tokens of ``width`` with a learned position embedding (64 tokens at R = 64)."""

    def __init__(self, width: int, resolution: int):
        super().__init__()
        if resolution % 8:
            raise ValueError(f"image resolution must be a multiple of 8, got {resolution}")
        self.net = nn.Sequential(nn.Conv2d(1, 32, 4, 2, 1), nn.GELU(), nn.Conv2d(32, 64, 4, 2, 1), nn.GELU(),
                                 nn.Conv2d(64, width, 4, 2, 1))
        self.pos = nn.Parameter(torch.zeros(1, (resolution // 8) ** 2, width))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(N, R, R) in [0, 1] -> (N, T, width)."""
        h = self.net(images[:, None] * 2.0 - 1.0)
        return h.flatten(2).transpose(1, 2) + self.pos


class ImageTokens(nn.Module):
    """The image condition as context tokens (B, 1 + T, width): a learned null token, then the
    tokens of the views averaged over views (the paper's multiview GPF averages its front and back
    DINOv2 features). ``kind`` ``cnn``: pixels through :class:`PatchCNN`; ``vision``: a frozen
    vision model's features (B, V, T, D) through a linear projection."""

    def __init__(self, width: int, kind: str, feature_dim: int = 0, resolution: int = 64):
        super().__init__()
        self.kind, self.width, self.resolution, self.feature_dim = kind, width, resolution, feature_dim
        self.encoder = PatchCNN(width, resolution) if kind == "cnn" else nn.Linear(feature_dim, width)
        self.null = nn.Parameter(torch.zeros(1, 1, width))

    def blank(self, batch: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        """A dropped image for ``batch`` rows (what the model sees without an image condition)."""
        shape = (batch, 1, self.resolution, self.resolution) if self.kind == "cnn" else (batch, 1, 1, self.feature_dim)
        return torch.zeros(shape, device=device), torch.zeros(batch, dtype=torch.bool, device=device)

    def forward(self, image: torch.Tensor, keep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image (B, V, R, R) pixels or (B, V, T, D) features; keep (B,) bool (False: the image is
        dropped and only the null token is visible). Returns (tokens (B, 1 + T, W), mask (B, 1 + T))."""
        B, V = image.shape[:2]
        tok = self.encoder(image.flatten(0, 1).to(self.null.dtype))
        tok = tok.view(B, V, tok.shape[1], self.width).mean(1)
        ones = torch.ones(B, 1, dtype=torch.bool, device=tok.device)
        m = keep.to(tok.device)[:, None].expand(B, tok.shape[1])
        return torch.cat([self.null.expand(B, 1, self.width), tok], 1), torch.cat([ones, m], 1)


class FinalLayer(nn.Module):
    def __init__(self, width: int, out_dim: int, norm: str = "rms"):
        super().__init__()
        self.norm = make_norm(norm, width)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.linear = nn.Linear(width, out_dim)

    def forward(self, x, c):
        shift, scale = self.ada(c).chunk(2, dim=-1)
        return self.linear(modulate(self.norm(x), shift, scale))


def init_dit_weights(model: nn.Module) -> None:
    """DiT initialisation shared by GPF and PPF: Xavier linears with zero bias, N(0, 0.02) time
    embedding, and adaLN-Zero (every block's modulation and the final layer start at zero, so each
    residual branch starts closed). ``model`` has ``t_embed``, ``blocks`` and ``final``."""
    for m in model.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    for lin in (model.t_embed.mlp[0], model.t_embed.mlp[2]):
        nn.init.normal_(lin.weight, std=0.02)
    for b in model.blocks:
        nn.init.zeros_(b.ada[-1].weight)
        nn.init.zeros_(b.ada[-1].bias)
    for p in (model.final.ada[-1].weight, model.final.ada[-1].bias, model.final.linear.weight,
              model.final.linear.bias):
        nn.init.zeros_(p)


class GPF(nn.Module):
    """Velocity field v_θ(X_t, t; caption) over padded particle sets.

    Parameters
    ----------
    width, depth, heads : transformer size; mlp_ratio, swiglu, qk_norm : block options
    norm : ``rms`` (the paper) or ``layer``; time_scale : t is embedded as ``time_scale · t``
    text_dim : size of the text encoder's tokens (projected to ``width``); 0 disables cross-attention
    null_token : prefix a learned null token to the text context (see the module notes)
    in_dim : particle channels (6: u, v, x, y, z, boundary)
    image : None, or the image condition: ``kind`` (``cnn`` / ``vision``), ``feature_dim`` (vision),
        ``resolution`` (cnn), ``attention`` (``extra``: a second cross-attention per block, the
        paper's; ``shared``: image tokens join the text tokens in the one cross-attention)
    """

    def __init__(self, width: int = 64, depth: int = 2, heads: int = 4, mlp_ratio: float = 4.0,
                 swiglu: bool = True, qk_norm: bool = True, text_dim: int = 0, in_dim: int = 6,
                 norm: str = "rms", time_scale: float = 1.0, null_token: bool = True, image: dict | None = None):
        super().__init__()
        self.in_dim, self.width, self.text_dim = in_dim, width, text_dim
        self.x_embed = nn.Linear(in_dim, width)
        self.t_embed = TimestepEmbedder(width, scale=time_scale)
        self.text = text_dim > 0
        self.null_token = bool(null_token)
        if self.text:
            self.text_proj = nn.Linear(text_dim, width)
            if self.null_token:
                self.null_context = nn.Parameter(torch.zeros(1, 1, width))
        self.image_attention = None if image is None else image.get("attention", "extra")
        if image is not None:
            self.image_tokens = ImageTokens(width, image["kind"], image.get("feature_dim", 0),
                                            image.get("resolution", 64))
        self.cross = self.text or self.image_attention == "shared"
        self.blocks = nn.ModuleList(Block(width, heads, mlp_ratio, swiglu, qk_norm, self.cross, norm,
                                          image_cross=self.image_attention == "extra") for _ in range(depth))
        self.final = FinalLayer(width, in_dim, norm)
        self.reset_parameters()

    def reset_parameters(self):
        init_dit_weights(self)
        if self.text and self.null_token:
            nn.init.normal_(self.null_context, std=0.02)
        if self.image_attention is not None:
            nn.init.normal_(self.image_tokens.null, std=0.02)
            for b in self.blocks:
                if b.image_cross:
                    nn.init.zeros_(b.image_attn.proj.weight)
                    nn.init.zeros_(b.image_attn.proj.bias)

    def context(self, tokens, token_mask, keep, batch: int, device, dtype):
        """Projected text context, with the null token prefixed when the model has one:
        ((B, 1 + T, W), (B, 1 + T) bool), else ((B, T, W), (B, T) bool) and ``keep`` is ignored
        (a dropped caption is then the empty caption's encoding, chosen by the caller)."""
        if not self.null_token:
            if tokens is None or tokens.shape[1] == 0:
                raise ValueError("a model without a null token needs text tokens (the empty caption's at least)")
            return self.text_proj(tokens.to(dtype)), token_mask.to(device)
        null = self.null_context.to(dtype).expand(batch, 1, self.width)
        if tokens is None or tokens.shape[1] == 0:
            # A masked dummy token keeps text_proj in the graph (DDP wants every parameter used).
            tokens = torch.zeros(batch, 1, self.text_dim, device=device, dtype=dtype)
            token_mask = torch.zeros(batch, 1, dtype=torch.bool, device=device)
        ctx = self.text_proj(tokens.to(dtype))
        m = token_mask.to(device)
        if keep is not None:  # dropped captions: only the null token stays visible
            m = m & keep.to(device)[:, None]
        ones = torch.ones(batch, 1, dtype=torch.bool, device=device)
        return torch.cat([null, ctx], dim=1), torch.cat([ones, m], dim=1)

    def _image_context(self, image: tuple | None, batch: int, device):
        """Image tokens and mask; without an image, a blank one marked dropped (only the null token shows)."""
        if image is None:
            image = self.image_tokens.blank(batch, device)
        return self.image_tokens(image[0].to(device), image[1])

    def forward(self, x: torch.Tensor, t: torch.Tensor, mask: torch.Tensor, tokens: torch.Tensor | None = None,
                token_mask: torch.Tensor | None = None, keep: torch.Tensor | None = None,
                image: tuple | None = None) -> torch.Tensor:
        """x (B, L, 6) at time t (B,), mask (B, L) bool; tokens (B, T, text_dim), token_mask (B, T) bool,
        keep (B,) bool (False = drop the caption); image (pixels or features (B, V, ...), keep (B,)
        bool) for a model with an image condition (None: the image is dropped). Returns the
        velocity (B, L, 6), zero in padding."""
        B = x.shape[0]
        h = self.x_embed(x)
        c = self.t_embed(t)
        ctx = ctx_mask = img = img_mask = None
        if self.text:
            ctx, ctx_mask = self.context(tokens, token_mask, keep, B, x.device, h.dtype)
        if self.image_attention is not None:
            img, img_mask = self._image_context(image, B, x.device)
            if self.image_attention == "shared":
                ctx, ctx_mask = (img, img_mask) if ctx is None else (torch.cat([ctx, img], 1),
                                                                    torch.cat([ctx_mask, img_mask], 1))
        for blk in self.blocks:
            h = blk(h, c, mask, ctx, ctx_mask, img, img_mask)
        out = self.final(h, c)
        return out.masked_fill(~mask[..., None], 0.0)


def build_model(config, text_dim: int | None = None, image_kind: str = "none", image_dim: int = 0) -> GPF:
    """A :class:`GPF` sized by a :class:`~gp_data.train.config.TrainConfig`.

    image_kind : ``none``, ``cnn`` or ``vision`` (config.image_encoder resolved,
        :func:`gp_data.train.image.image_kind`); image_dim : the vision model's feature size
    """
    depth, width, heads = config.dims
    if text_dim is None:
        text_dim = 0 if config.text_encoder == "none" else encoder_dim(config.text_encoder, config)
    image = None if image_kind == "none" else {"kind": image_kind, "feature_dim": image_dim,
                                               "resolution": config.image_resolution,
                                               "attention": config.image_attention}
    return GPF(width=width, depth=depth, heads=heads, mlp_ratio=config.mlp_ratio, swiglu=config.swiglu,
               qk_norm=config.qk_norm, text_dim=text_dim, norm=config.norm, time_scale=config.time_scale,
               null_token=config.null_mode == "learned", image=image)


def count_parameters(config=None, text_dim: int = 768, **kw) -> int:
    """Parameters of a model, built on the meta device (no memory, instant even for XL).

    Either a TrainConfig or GPF keyword arguments (width, depth, heads, ...).
    """
    with torch.device("meta"):
        m = GPF(text_dim=text_dim, **kw) if config is None else build_model(config, text_dim=text_dim)
    return sum(p.numel() for p in m.parameters())


def parameter_table(text_dim: int = 768, swiglu: bool = True) -> list[tuple[str, int, int, int, int]]:
    """(preset, depth, width, heads, parameters) for every preset (text tokens of ``text_dim``, CLIP-L size)."""
    return [(name, d, w, h, count_parameters(None, text_dim=text_dim, depth=d, width=w, heads=h, swiglu=swiglu))
            for name, (d, w, h) in MODEL_PRESETS.items()]


if __name__ == "__main__":  # python -m gp_data.train.models: print the parameter counts
    for name, d, w, h, n in parameter_table():
        print(f"{name:6s} depth {d:3d} width {w:5d} heads {h:3d}  {n / 1e6:9.2f} M parameters (text 768-d)")
