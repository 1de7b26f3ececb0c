"""PPF, the Particles-to-Pattern Flow: a conditional rectified flow over the pattern tensor.

A pattern is the ``M_MAX × (E_MAX + 1) × D`` tensor of :mod:`gp_data.pattern.tensor` (37 × 38 × 15):
row 0 of each panel is its pose, rows 1.. its ordered edges. PPF generates that tensor conditioned
on a garment's particles (the paper's "Recovering Sewing Patterns from Garment Particles")::

    tokens = Flatten(Linear(P_t) + W_panel ⊕ W_edge)               # (B, 37·38, W), ordered tokens
    ctx    = SetTransformer(Linear(particles))                     # (B, N, W), no positional encoding
    v      = DiT(tokens, t; cross-attention to ctx)                # GPF's blocks (gp_data.train.models)

Unlike GPF (an unordered set, no positional encoding), a pattern is ordered: learned panel and
edge embeddings, added as an outer sum, tell the tokens apart. The particle encoder is GPF's
permutation-equivariant block stack (self-attention only; a learned constant replaces the time
embedding), with the boundary flag as one of its six input channels (``use_boundary=False`` zeroes
it: the paper's boundary-flag ablation). The official code projects the particles with one linear
layer; the issue asks for a set-transformer encoding, which ``encoder_depth`` sets (0 = linear).
The paper also adds RoPE over the flattened tokens; the learned 2D embeddings already order them
and we leave RoPE out.

Two objectives share the network (the paper's ablation): ``flow`` (rectified flow, velocity
target x1 − x0, logit-normal t as GPF) and ``regression`` (input zeros at t = 0, target x1, MSE,
one forward pass at inference).

:class:`~gp_data.train.ppf_config.PPFConfig` (the ``ppf`` section of a config file,
``configs/ppf-tiny.json``) sizes it.
"""
from __future__ import annotations

import torch
from torch import nn

from gp_data.train.models import Block, FinalLayer, TimestepEmbedder, init_dit_weights
from gp_data.train.ppf_config import PPFConfig


# ----------------------------------------------------------------------------- network
class PPF(nn.Module):
    """Velocity (or, for ``regression``, pattern) field over the pattern tensor.

    Parameters
    ----------
    n_panels, n_rows, channels : the tensor's M_MAX, E_MAX + 1, D
    width, depth, heads, encoder_depth, mlp_ratio, swiglu, qk_norm : sizes and block options
    in_dim : particle channels (6: u, v, x, y, z, boundary, in GPF's model space)
    """

    def __init__(self, n_panels: int, n_rows: int, channels: int, width: int = 64, depth: int = 2,
                 heads: int = 4, encoder_depth: int = 1, mlp_ratio: float = 4.0, swiglu: bool = False,
                 qk_norm: bool = True, in_dim: int = 6):
        super().__init__()
        self.n_panels, self.n_rows, self.channels, self.width = n_panels, n_rows, channels, width
        self.x_embed = nn.Linear(channels, width)
        self.panel_embed = nn.Parameter(torch.zeros(n_panels, width))
        self.edge_embed = nn.Parameter(torch.zeros(n_rows, width))
        self.t_embed = TimestepEmbedder(width)
        self.p_embed = nn.Linear(in_dim, width)
        # The encoder reuses GPF's block without time: its adaLN input is a learned constant.
        self.enc_c = nn.Parameter(torch.zeros(1, width))
        self.encoder = nn.ModuleList(Block(width, heads, mlp_ratio, swiglu, qk_norm, cross=False)
                                     for _ in range(encoder_depth))
        self.enc_norm = nn.LayerNorm(width, eps=1e-6)
        self.blocks = nn.ModuleList(Block(width, heads, mlp_ratio, swiglu, qk_norm, cross=True) for _ in range(depth))
        self.final = FinalLayer(width, channels)
        self.reset_parameters()

    def reset_parameters(self):
        # GPF's DiT init (adaLN-Zero on the decoder blocks; encoder blocks keep a small random
        # modulation). The zero fills draw no random numbers, so the order matches the original.
        init_dit_weights(self)
        nn.init.normal_(self.panel_embed, std=0.02)
        nn.init.normal_(self.edge_embed, std=0.02)
        nn.init.normal_(self.enc_c, std=0.02)

    def encode(self, particles: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, N, 6) model-space particles, (B, N) bool -> (B, N, W) context tokens (permutation equivariant)."""
        h = self.p_embed(particles.to(self.p_embed.weight.dtype))
        c = self.enc_c.to(h.dtype).expand(h.shape[0], -1)
        for blk in self.encoder:
            h = blk(h, c, mask, None, None)
        return self.enc_norm(h)

    def velocity(self, x: torch.Tensor, t: torch.Tensor, ctx: torch.Tensor, ctx_mask: torch.Tensor) -> torch.Tensor:
        """x (B, M, R, D) at time t (B,), encoded context (B, N, W) / (B, N) -> (B, M, R, D)."""
        B, M, R, D = x.shape
        h = self.x_embed(x) + (self.panel_embed[:, None, :] + self.edge_embed[None, :, :])
        h = h.reshape(B, M * R, self.width)
        c = self.t_embed(t)
        mask = torch.ones(B, M * R, dtype=torch.bool, device=x.device)
        for blk in self.blocks:
            h = blk(h, c, mask, ctx, ctx_mask)
        return self.final(h, c).reshape(B, M, R, D)

    def forward(self, x, t, particles, particle_mask):
        """x (B, M, R, D), t (B,), particles (B, N, 6), particle_mask (B, N) bool -> (B, M, R, D)."""
        return self.velocity(x, t, self.encode(particles, particle_mask), particle_mask)


def build_ppf(config: PPFConfig, shape: tuple[int, int, int]) -> PPF:
    """A :class:`PPF` for tensors of ``shape`` = (M_MAX, E_MAX + 1, D), sized by ``config``."""
    depth, width, heads = config.dims
    return PPF(*shape, width=width, depth=depth, heads=heads, encoder_depth=config.encoder_depth,
               mlp_ratio=config.mlp_ratio, swiglu=config.swiglu, qk_norm=config.qk_norm)
