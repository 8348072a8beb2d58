"""Encoder + U-Net in one module, so object context is computed once and reused."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from .config import NetConfig, net_config
from .pointnet import PointNetEncoder
from .unet import UNet

__all__ = ["ObjectConditionedNet", "build_net"]


class ObjectConditionedNet(nn.Module):
    """Object-conditioned velocity / noise network.

    Typical use: `ctx = net.encode(points, normals)` once per object (B_obj, T, C), then
    `net.repeat_context(ctx, n)` for n grasps per object, and `net.bind(ctx)` as the
    `velocity_fn(x, t)` of `effgrasp.flow.sample_ode` for all ODE steps.

    Args:
        config: `NetConfig` (see `effgrasp.nets.net_config` for presets).
    """

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = PointNetEncoder(config.encoder)
        self.unet = UNet(config.unet)

    @classmethod
    def from_preset(cls, preset: str = "small", d_x: int = 33, **unet_overrides: Any) -> ObjectConditionedNet:
        """Build from the "small" or "paper" preset with state size `d_x`."""
        return cls(net_config(preset, d_x, **unet_overrides))

    @property
    def d_x(self) -> int:
        return self.config.unet.d_x

    def encode(self, points: torch.Tensor, normals: torch.Tensor | None = None,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Object tokens: points (B, P, 3) [+ normals (B, P, 3)] -> (B, T, C)."""
        return self.encoder(points, normals, generator)

    @staticmethod
    def repeat_context(context: torch.Tensor, n: int) -> torch.Tensor:
        """(B_obj, T, C) -> (B_obj * n, T, C), each object's tokens repeated n times in a row."""
        return context.repeat_interleave(n, dim=0)

    def forward(self, x: torch.Tensor, t: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """x (B, D), t (B,) float, context (B or 1, T, C) -> (B, D). See `UNet.forward`."""
        return self.unet(x, t, context)

    def bind(self, context: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """A `velocity_fn(x, t)` with the context fixed (for samplers)."""
        return lambda x, t: self.unet(x, t, context)


def build_net(preset: str = "small", d_x: int = 33, **unet_overrides: Any) -> ObjectConditionedNet:
    """Hydra-friendly factory: `_target_: effgrasp.nets.build_net`, `preset: small`."""
    return ObjectConditionedNet.from_preset(preset, d_x, **unet_overrides)
