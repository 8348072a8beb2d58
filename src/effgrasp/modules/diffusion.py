"""DiffusionModule: the DDPM baseline as in DGA (100 steps, linear beta 1e-4..1e-2, noise
prediction with the same U-Net, L1 loss), sampled by ancestral steps (respaced)."""

from __future__ import annotations

from typing import Callable

import torch

from ..flow import GaussianDiffusion
from ..nets import ObjectConditionedNet
from .base import GraspGenerationModule

__all__ = ["DiffusionModule"]


class DiffusionModule(GraspGenerationModule):
    """DDPM on hand states.

    Args:
        net: noise-prediction network (same architecture as the flow model).
        num_steps: T (DGA: 100).
        beta_start, beta_end: linear schedule (DGA: 1e-4, 1e-2).
        loss_type: "l1" (DGA) or "l2".
        **kwargs: see `GraspGenerationModule` (`nfe` = respaced sampling steps).
    """

    kind = "ddpm"
    kind_for_sampler = "ddpm"

    def __init__(self, net: ObjectConditionedNet, num_steps: int = 100, beta_start: float = 1e-4,
                 beta_end: float = 1e-2, loss_type: str = "l1", optimizer: Callable | None = None,
                 scheduler: Callable | None = None, ema_decay: float | None = None, nfe: int = 100,
                 method: str = "euler", clamp_joints: bool = True, seed: int = 0) -> None:
        super().__init__(net, optimizer=optimizer, scheduler=scheduler, ema_decay=ema_decay, nfe=min(nfe, num_steps),
                         method=method, clamp_joints=clamp_joints, seed=seed)
        self.diffusion = GaussianDiffusion(num_steps, beta_start, beta_end, loss_type)

    def loss(self, net: ObjectConditionedNet, batch: dict, generator: torch.Generator) -> torch.Tensor:
        context = net.encode(batch["points"], batch.get("normals"))
        return self.diffusion.loss(net.bind(context), batch["state"], generator)

    def sampler_parts(self) -> dict:
        return {"diffusion": self.diffusion}
