"""The linear (conditional optimal-transport) probability path, paper Eqs. 2-5.

Convention: t = 0 is noise h0 ~ N(0, I), t = 1 is data h1.

    h_t = (1 - (1 - sigma_min) t) h0 + t h1          (Eq. 3)
    u_t = h1 - (1 - sigma_min) h0                     (Eq. 4)

Predicting h1 from (h_t, v) (Appendix A). With alpha_t = 1 - (1 - sigma_min) t the
exact inverse of the path is

    h1 = alpha_t v + (1 - sigma_min) h_t              (exact, any sigma_min)

and the paper's Eq. 11 drops the sigma_min terms:

    h1_hat = h_t + (1 - t) v                          (Eq. 11)

Their difference is exact - paper = sigma_min (t v - h_t), i.e. O(sigma_min) = 1e-5 per
unit of |t v - h_t| (both coincide for sigma_min = 0). The guidance uses the paper's
Eq. 11 (`exact=False`, the default), as the paper requires; `exact=True` gives the
exact inverse for anything that needs it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..errors import ConfigError

__all__ = ["LinearPath", "PathSample", "flow_matching_loss"]


@dataclass(frozen=True)
class PathSample:
    """A point on the path.

    Attributes:
        x_t: (B, D) state at time t.
        dx_t: (B, D) target velocity u_t (Eq. 4).
        t: (B,) times.
        x0: (B, D) noise.
        x1: (B, D) data.
    """

    x_t: torch.Tensor
    dx_t: torch.Tensor
    t: torch.Tensor
    x0: torch.Tensor
    x1: torch.Tensor


def _time_column(t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(B,) or scalar t -> (B, 1) broadcastable against x (B, D)."""
    t = torch.as_tensor(t, dtype=x.dtype, device=x.device)
    if t.dim() == 0:
        t = t.expand(x.shape[0])
    if t.shape != x.shape[:1]:
        raise ValueError(f"t must be a scalar or ({x.shape[0]},) for x {tuple(x.shape)}, got {tuple(t.shape)}")
    return t.view(-1, *([1] * (x.dim() - 1)))


class LinearPath:
    """Linear path with minimal noise `sigma_min` (paper: 1e-5).

    Args:
        sigma_min: noise left at t = 1, in [0, 1).

    Raises:
        ValueError: sigma_min outside [0, 1).
    """

    def __init__(self, sigma_min: float = 1e-5) -> None:
        if not 0.0 <= sigma_min < 1.0:
            raise ConfigError(f"sigma_min must be in [0, 1), got {sigma_min}")
        self.sigma_min = float(sigma_min)

    def alpha(self, t: torch.Tensor) -> torch.Tensor:
        """Noise coefficient alpha_t = 1 - (1 - sigma_min) t."""
        return 1.0 - (1.0 - self.sigma_min) * t

    def sample(self, x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> PathSample:
        """h_t and u_t for noise x0 (B, D), data x1 (B, D), times t (B,) (Eqs. 3-4)."""
        if x0.shape != x1.shape:
            raise ValueError(f"x0 {tuple(x0.shape)} and x1 {tuple(x1.shape)} must have the same shape")
        tc = _time_column(t, x1)
        x_t = self.alpha(tc) * x0 + tc * x1  # Eq. 3
        dx_t = x1 - (1.0 - self.sigma_min) * x0  # Eq. 4
        return PathSample(x_t=x_t, dx_t=dx_t, t=tc.view(-1), x0=x0, x1=x1)

    def predict_x1(self, x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """Clean-sample prediction from the velocity.

        Args:
            x_t: (B, D) or (B, ..., D) state.
            v: velocity shaped like x_t.
            t: (B,) times or a scalar.
            exact: False: the paper's Eq. 11, h_t + (1 - t) v (error sigma_min (t v - h_t));
                True: the exact inverse alpha_t v + (1 - sigma_min) h_t.

        Returns:
            h1 prediction shaped like x_t.
        """
        tc = _time_column(t, x_t)
        if exact:
            return self.alpha(tc) * v + (1.0 - self.sigma_min) * x_t
        return x_t + (1.0 - tc) * v  # Eq. 11

    def predict_x0(self, x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Exact noise prediction h0 = h_t - t v (from Eqs. 3-4, any sigma_min)."""
        return x_t - _time_column(t, x_t) * v

    def loss(self, velocity_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x1: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """Flow-matching MSE, Eq. 5; see `flow_matching_loss`."""
        return flow_matching_loss(velocity_fn, x1, generator, path=self)


def flow_matching_loss(
    velocity_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    x1: torch.Tensor,
    generator: torch.Generator | None = None,
    path: LinearPath | None = None,
    reduction: str = "sum",
) -> torch.Tensor:
    """L_FM = E ||v(h_t, t) - u_t||^2 (Eq. 5), one Monte Carlo sample per data point.

    h0 ~ N(0, I) and t ~ U(0, 1) are drawn from `generator` (on x1's device).

    Args:
        velocity_fn: `(x (B, D), t (B,)) -> (B, D)` (bind the object context first).
        x1: (B, D) normalised data states.
        generator: randomness; None uses torch's global generator.
        path: the path (default `LinearPath(1e-5)`).
        reduction: "sum": squared error summed over D (Eq. 5's squared 2-norm), averaged
            over the batch; "mean": averaged over B and D (`F.mse_loss`, = "sum" / D).

    Returns:
        Scalar loss.
    """
    if x1.dim() != 2:
        raise ValueError(f"x1 must be (B, D), got {tuple(x1.shape)}")
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction must be 'sum' or 'mean', got {reduction!r}")
    path = path or LinearPath()
    x0 = torch.randn(x1.shape, generator=generator, dtype=x1.dtype, device=x1.device)
    t = torch.rand(x1.shape[0], generator=generator, dtype=x1.dtype, device=x1.device)
    s = path.sample(x0, x1, t)
    err = (velocity_fn(s.x_t, s.t) - s.dx_t).square()
    return err.sum(-1).mean() if reduction == "sum" else err.mean()
