"""SceneDiffuser / DGA-style U-Net over a hand state, conditioned on time and object tokens.

Layout (SceneDiffuser's grasp `UNetModel`, written from its description): the state
(B, D) is projected to L state tokens of d_model; the time t goes through a sinusoidal
embedding and an MLP; then n_blocks x [residual block with time conditioning ->
transformer block (self-attention over the state tokens, cross-attention from the state
tokens to the object tokens, GEGLU feed-forward)]; then GroupNorm, SiLU and a linear
projection back to (B, D). The residual blocks' last layers and the transformer blocks'
output projections start at zero, so a fresh network is a small MLP of the state.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import UNetConfig

__all__ = ["ResBlock", "TransformerBlock", "UNet", "timestep_embedding"]


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding of float times (already scaled), (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float().unsqueeze(-1) * freqs
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


def _norm(norm: nn.GroupNorm, x: torch.Tensor) -> torch.Tensor:
    """GroupNorm over the channels of token-major x (B, L, C)."""
    return norm(x.transpose(1, 2)).transpose(1, 2)


def _zero(module: nn.Linear) -> nn.Linear:
    nn.init.zeros_(module.weight)
    nn.init.zeros_(module.bias)
    return module


class ResBlock(nn.Module):
    """GroupNorm-SiLU-Linear, plus the projected time embedding, GroupNorm-SiLU-Dropout-Linear(0)."""

    def __init__(self, channels: int, d_emb: int, dropout: float, n_groups: int) -> None:
        super().__init__()
        self.norm1 = nn.GroupNorm(n_groups, channels)
        self.lin1 = nn.Linear(channels, channels)
        self.emb = nn.Sequential(nn.SiLU(), nn.Linear(d_emb, channels))
        self.norm2 = nn.GroupNorm(n_groups, channels)
        self.drop = nn.Dropout(dropout)
        self.lin2 = _zero(nn.Linear(channels, channels))

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """x (B, L, C), emb (B, d_emb) -> (B, L, C)."""
        h = self.lin1(F.silu(_norm(self.norm1, x))) + self.emb(emb).unsqueeze(1)
        h = self.lin2(self.drop(F.silu(_norm(self.norm2, h))))
        return x + h


class _Attention(nn.Module):
    def __init__(self, d_query: int, d_context: int, n_heads: int, d_head: int, dropout: float) -> None:
        super().__init__()
        inner = n_heads * d_head
        self.n_heads, self.dropout = n_heads, dropout
        self.q = nn.Linear(d_query, inner, bias=False)
        self.k = nn.Linear(d_context, inner, bias=False)
        self.v = nn.Linear(d_context, inner, bias=False)
        self.out = nn.Sequential(nn.Linear(inner, d_query), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        b, lq, _ = x.shape
        lk = context.shape[1]
        q = self.q(x).view(b, lq, self.n_heads, -1).transpose(1, 2)
        k = self.k(context).view(b, lk, self.n_heads, -1).transpose(1, 2)
        v = self.v(context).view(b, lk, self.n_heads, -1).transpose(1, 2)
        o = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.out(o.transpose(1, 2).reshape(b, lq, -1))


class TransformerBlock(nn.Module):
    """SceneDiffuser's spatial transformer with depth 1: norm, project in, self-attention,
    cross-attention to the context, GEGLU feed-forward, project out (zero-initialised)."""

    def __init__(self, channels: int, d_context: int, n_heads: int, d_head: int, ff_mult: int,
                 dropout: float, n_groups: int) -> None:
        super().__init__()
        inner = n_heads * d_head
        self.norm = nn.GroupNorm(n_groups, channels)
        self.proj_in = nn.Linear(channels, inner)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(inner), nn.LayerNorm(inner), nn.LayerNorm(inner)
        self.self_attn = _Attention(inner, inner, n_heads, d_head, dropout)
        self.cross_attn = _Attention(inner, d_context, n_heads, d_head, dropout)
        self.ff_in = nn.Linear(inner, 2 * inner * ff_mult)  # GEGLU
        self.ff_out = nn.Sequential(nn.Dropout(dropout), nn.Linear(inner * ff_mult, inner))
        self.proj_out = _zero(nn.Linear(inner, channels))

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """x (B, L, C), context (B, T, C_ctx) -> (B, L, C)."""
        h = self.proj_in(_norm(self.norm, x))
        n1 = self.norm1(h)
        h = h + self.self_attn(n1, n1)
        h = h + self.cross_attn(self.norm2(h), context)
        a, gate = self.ff_in(self.norm3(h)).chunk(2, dim=-1)
        h = h + self.ff_out(a * F.gelu(gate))
        return x + self.proj_out(h)


class UNet(nn.Module):
    """Velocity (flow) or noise (DDPM) network: `net(x (B, D), t (B,), context (B, T, C)) -> (B, D)`.

    Time: a float t, multiplied by `config.time_scale` before the sinusoidal embedding.
    Flow matching passes t in [0, 1] (t = 1 is data); the DDPM passes n / T for integer
    step n in [0, T).

    Args:
        config: `UNetConfig`.
    """

    def __init__(self, config: UNetConfig) -> None:
        super().__init__()
        self.config = config
        c, L = config.d_model, config.n_state_tokens
        d_emb = c * config.time_embed_mult
        self.in_proj = nn.Linear(config.d_x, c * L)
        self.pos = nn.Parameter(torch.zeros(1, L, c)) if L > 1 else None
        if self.pos is not None:
            nn.init.normal_(self.pos, std=0.02)
        self.time_embed = nn.Sequential(nn.Linear(c, d_emb), nn.SiLU(), nn.Linear(d_emb, d_emb))
        self.res_blocks = nn.ModuleList(
            ResBlock(c, d_emb, config.dropout, config.n_groups) for _ in range(config.n_blocks))
        self.attn_blocks = nn.ModuleList(
            TransformerBlock(c, config.d_ctx, config.n_heads, config.d_head, config.ff_mult,
                             config.attn_dropout, config.n_groups) for _ in range(config.n_blocks))
        self.out_norm = nn.GroupNorm(config.n_groups, c)
        self.out_proj = nn.Linear(c * L, config.d_x)

    def check_inputs(self, x: torch.Tensor, t: torch.Tensor, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Validate shapes; broadcast a scalar t or a (1, T, C) context to the batch."""
        cfg = self.config
        if x.dim() != 2 or x.shape[1] != cfg.d_x:
            raise ValueError(
                f"state must be (B, {cfg.d_x}) for this network (d_x={cfg.d_x}), got {tuple(x.shape)} "
                f"(state size {x.shape[-1] if x.dim() else 'scalar'})")
        b = x.shape[0]
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device)
        if t.dim() == 0:
            t = t.expand(b)
        if t.shape != (b,):
            raise ValueError(f"t must be (B,) = ({b},) or a scalar, got {tuple(t.shape)}")
        if context.dim() != 3 or context.shape[2] != cfg.d_ctx:
            raise ValueError(f"context must be (B, T, {cfg.d_ctx}), got {tuple(context.shape)}")
        if context.shape[0] == 1 and b != 1:
            context = context.expand(b, -1, -1)
        elif context.shape[0] != b:
            raise ValueError(f"context batch ({context.shape[0]}) must be 1 or the state batch ({b})")
        return t, context

    def forward(self, x: torch.Tensor, t: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """Args:
            x: (B, D) states (normalised).
            t: (B,) float times (see class docstring) or a scalar.
            context: (B, T, C) object tokens, or (1, T, C) shared by the batch.

        Returns:
            (B, D) velocity or noise prediction.
        """
        t, context = self.check_inputs(x, t, context)
        cfg = self.config
        b = x.shape[0]
        h = self.in_proj(x).view(b, cfg.n_state_tokens, cfg.d_model)
        if self.pos is not None:
            h = h + self.pos
        emb = self.time_embed(timestep_embedding(t * cfg.time_scale, cfg.d_model))
        for res, attn in zip(self.res_blocks, self.attn_blocks):
            h = attn(res(h, emb), context)
        h = F.silu(_norm(self.out_norm, h))
        return self.out_proj(h.reshape(b, -1))
