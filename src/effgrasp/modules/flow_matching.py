"""FlowMatchingModule: the EFF-Grasp model (paper Sec. 2.1): a velocity U-Net trained with
the flow-matching MSE on the linear path, sampled by an ODE solver (Euler by default)."""

from __future__ import annotations

from typing import Callable

import torch

from ..errors import ConfigError
from ..flow import LinearPath, flow_matching_loss
from ..nets import ObjectConditionedNet
from ..sampling import sampler_method
from .base import GraspGenerationModule

__all__ = ["FlowMatchingModule"]


class FlowMatchingModule(GraspGenerationModule):
    """Flow matching on hand states (Eqs. 2-5; sigma_min = 1e-5, Adam 1e-4, 100 steps).

    Args:
        net: velocity network.
        sigma_min: minimal noise of the linear path (paper: 1e-5).
        loss_reduction: "sum" (Eq. 5's squared norm over D, batch mean) or "mean".
        **kwargs: see `GraspGenerationModule`.

    Raises:
        ConfigError: an unknown method or loss_reduction, or a base setting out of range.
    """

    kind = "flow"
    kind_for_sampler = "flow"

    def __init__(self, net: ObjectConditionedNet, sigma_min: float = 1e-5, loss_reduction: str = "sum",
                 optimizer: Callable | None = None, scheduler: Callable | None = None, ema_decay: float | None = None,
                 nfe: int = 100, method: str = "euler", clamp_joints: bool = True, seed: int = 0) -> None:
        super().__init__(net, optimizer=optimizer, scheduler=scheduler, ema_decay=ema_decay, nfe=nfe, method=method,
                         clamp_joints=clamp_joints, seed=seed)
        sampler_method("flow", method)  # an unknown solver fails here, not at the first validation sampling
        if loss_reduction not in ("sum", "mean"):
            raise ConfigError(f"loss_reduction must be 'sum' or 'mean', got {loss_reduction!r}")
        self.path = LinearPath(sigma_min)

    def loss(self, net: ObjectConditionedNet, batch: dict, generator: torch.Generator) -> torch.Tensor:
        context = self.encode_batch(net, batch)
        return flow_matching_loss(net.bind(context), batch["state"], generator, path=self.path,
                                  reduction=self.hparams.loss_reduction)

    def sampler_parts(self) -> dict:
        return {"path": self.path}
