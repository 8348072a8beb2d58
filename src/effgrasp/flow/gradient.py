"""Gradient-based guidance in DGA's style (the paper's baseline), for flow and DDPM.

DGA takes the gradient of the weighted energy at the predicted clean sample with
respect to x_t, normalises it to a step length, and mixes it into the update. Here:

    d = -grad_{x_t} E(x_pred(x_t)) / |grad|          (unit direction per sample)

- Flow (`__call__`, used by `sample_ode`): x_pred = h_t + (1 - t) v (Eq. 11) and
  g = sqrt(D) w(t) d, so the solver's v_hat = v + s g moves a sample by s sqrt(D) w(t) dt
  per step; w(t) = 1 - t by default (the flow's noise level alpha_t ~ 1 - t plays the
  role of the DDPM's sigma_t).
- DDPM (`direction`, used by `GaussianDiffusion.sample`): the posterior mean is
  shifted by s sqrt(D) sigma_n d, sigma_n the step's posterior std.

With `through_model=True` (DGA) the gradient flows through the network's prediction
(the solver evaluates the network with autograd on); with False it is the gradient at
the prediction, treating d x_pred / d x_t as the identity (one energy backward only).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from .guidance import GuidanceResult, Schedule, _check_range, _finite_at_least, resolve_schedule
from .path import LinearPath

__all__ = ["GradientGuidance"]


class GradientGuidance:
    """Normalised energy-gradient guidance.

    Args:
        energy_fn: differentiable `E(x (B, K, D)) -> (B, K)` (called with K = 1).
        scale: s >= 0; the solver / diffusion sampler multiplies the step by it.
        through_model: differentiate through the network (True, DGA) or not.
        schedule: flow only: weight w(t) of the step length, "linear" (1 - t, default),
            "constant" or a callable t (B,) -> (B,).
        path: flow path for Eq. 11 (default `LinearPath(1e-5)`).

    Raises:
        ConfigError: scale < 0 or not finite, or an unknown schedule (ValueError subclasses).
    """

    def __init__(self, energy_fn: Callable[[torch.Tensor], torch.Tensor], scale: float = 1.0,
                 through_model: bool = True, schedule: Schedule = "linear", path: LinearPath | None = None) -> None:
        _check_range("scale", scale, _finite_at_least(0.0), "finite and >= 0")
        self.energy_fn = energy_fn
        self.scale = float(scale)
        self.needs_model_grad = bool(through_model)
        self.schedule = resolve_schedule(schedule)
        self.path = path or LinearPath()

    def direction(self, x_ref: torch.Tensor, x_pred: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Unit descent direction of E at x_pred, with respect to x_ref.

        Args:
            x_ref: (B, D) the state x_t; must require grad and be upstream of x_pred
                when `through_model`; ignored otherwise.
            x_pred: (B, D) the predicted clean sample.

        Returns:
            (B, D) unit directions (0 where the gradient is 0) and stats
            (energy_mean, grad_norm_mean).
        """
        with torch.enable_grad():
            if not self.needs_model_grad or not x_ref.requires_grad:
                x_pred = x_pred.detach().requires_grad_(True)
                x_ref = x_pred
            energy = self.energy_fn(x_pred.unsqueeze(1))
            if energy.shape != (x_pred.shape[0], 1):
                raise ValueError(f"energy_fn must return (B, 1) = ({x_pred.shape[0]}, 1) here, "
                                 f"got {tuple(energy.shape)}")
            (grad,) = torch.autograd.grad(energy.sum(), x_ref)
        grad = grad.detach()
        norm = grad.norm(dim=-1, keepdim=True)
        d = torch.where(norm > 0, -grad / norm.clamp_min(torch.finfo(grad.dtype).tiny), torch.zeros_like(grad))
        return d, {"energy_mean": energy.detach().mean(), "grad_norm_mean": norm.mean()}

    def __call__(self, x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor,
                 generator: torch.Generator | None = None) -> GuidanceResult:
        """Flow guidance g (B, D) = sqrt(D) w(t) d (unscaled; the solver applies s)."""
        x1 = self.path.predict_x1(x_t, v, t)  # Eq. 11
        d, stats = self.direction(x_t, x1)
        g = math.sqrt(x_t.shape[-1]) * self.schedule(t).unsqueeze(-1) * d
        stats["g_norm_mean"] = g.norm(dim=-1).mean()
        return GuidanceResult(g=g, stats=stats)
