"""Training-free energy-field guidance, paper Sec. 2.2 (Eqs. 6, 11-14).

At a state h_t with model velocity v = v_theta(h_t):

1. Predict (Eq. 11):        h1_hat = h_t + (1 - t) v
2. Explore (Eq. 12):        h1_k ~ N(h1_hat, sigma_local^2 I), k = 1..K
3. Evaluate (Eq. 13):       w_k = exp(-E(h1_k) / tau), one `energy_fn` call on (B, K, D)
4. Guide (Eq. 14):          g_t = 1/K sum_k (w_k / w_bar - 1) (h1_k - h_t) / (1 - t)

and the solver uses v_hat = v + s g_t (Eq. 6). **This object returns the unscaled g_t;
the solver multiplies by `guidance.scale`** (s, paper: 30).

Numerics:
- w_k / w_bar = K softmax(-E / tau)_k (log-sum-exp inside softmax): no overflow for any
  tau > 0 and finite energies, all-equal energies give weights 1 (g = 0). Proposals with
  E = +inf get weight 0; a row whose energies are all +inf gets weights 1 (no
  information, g = 0). NaN energies propagate into g, and the solver reports them.
- Since sum_k (w_k / w_bar - 1) = 0, Eq. 14 equals 1/K sum_k (w_k / w_bar - 1)
  (h1_k - h1_hat) / (1 - t); that form is computed (it avoids the cancellation of the
  large common term h1_hat - h_t = (1 - t) v). So g_t = (weighted mean of the
  proposals - their plain mean) / (1 - t).
- t -> 1: the denominator is (1 - t + eps) with eps = 1e-2 by default (Feng et al.);
  where it is 0 (eps = 0 and t = 1) g is 0. A weight `schedule(t)` multiplies g:
  "constant" (1, the paper) or "linear" (1 - t, Feng et al.'s decay) or any callable.
  g is 0 for t > `t_max`, and `max_norm` optionally caps |g| per sample.
  With Euler on a uniform grid of N steps the last evaluation is at t = 1 - 1/N, so
  1 - t >= 1/N; Heun also evaluates at t = 1, where eps keeps g finite.

Defaults K = 64, sigma_local = 0.05 (normalised units), chosen by measurement (Feng et
al. use K = 100, std 0.1). Toy: D = 33, data N(mu, 0.3^2 I) with its exact velocity,
E = |x - a|^2 / 2 with |a - mu| = 0.5, tau = 0.05, 256 samples (`_toy33` in
tests/test_guidance.py). Mean final energy (unguided: 1.54 at 100 Euler steps, 1.12 at
10; std of the samples 0.29):

    steps  sigma  K    s=10   s=30   s=50   s=100
    100    0.05   64   0.09   0.007  0.02   0.38
    100    0.10   64   0.04   3.6    77     394     (blows up: sample std 0.5 .. 4.9)
    100    0.10   256  -      0.22   -      377
    10     0.05   64   0.26   0.18   0.55   9.7
    10     0.10   64   0.61   31     230    1216

A larger sigma_local makes the weights degenerate (effective sample size -> 1 of K) and
the chosen proposal's noise, mostly orthogonal to the energy's descent direction and
amplified by 1/(1 - t), turns into a random walk; K = 64 is the smallest K for which
sigma 0.05 is stable at s = 30 and 50 on both 10 and 100 steps (K = 32 at 10 steps:
0.58; K = 8: 5.96), and the cost of guidance is K energy evaluations per sample per
step. Like the paper's Table (sensitivity to s), s = 100 degrades.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import torch

from ..errors import ConfigError
from .path import LinearPath

__all__ = [
    "SCHEDULES",
    "EnergyFieldGuidance",
    "Guidance",
    "GuidanceResult",
    "boltzmann_ratio",
    "resolve_schedule",
]

EnergyFn = Callable[[torch.Tensor], torch.Tensor]
Schedule = str | Callable[[torch.Tensor], torch.Tensor]
SCHEDULES = ("constant", "linear")


@dataclass
class GuidanceResult:
    """Output of a guidance call.

    Attributes:
        g: (B, D) guidance velocity before the scale s.
        stats: 0-d tensors (batch summaries) for logging; the solver converts to floats.
    """

    g: torch.Tensor
    stats: dict[str, torch.Tensor] = field(default_factory=dict)


class Guidance(Protocol):
    """What `sample_ode` needs from a guidance: `scale`, `needs_model_grad` and a call."""

    scale: float
    needs_model_grad: bool

    def __call__(self, x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor,
                 generator: torch.Generator | None = None) -> GuidanceResult: ...


def boltzmann_ratio(energy: torch.Tensor, tau: float) -> torch.Tensor:
    """w_k / w_bar for w_k = exp(-E_k / tau) over the last dim, computed stably.

    Args:
        energy: (..., K) energies.
        tau: temperature > 0.

    Returns:
        (..., K) ratios K softmax(-E / tau); they average to 1 over K.
    """
    k = energy.shape[-1]
    logw = -energy / tau
    dead = torch.isneginf(logw).all(dim=-1, keepdim=True)  # every proposal at E = +inf
    logw = torch.where(dead, torch.zeros_like(logw), logw)
    return k * torch.softmax(logw, dim=-1)


def resolve_schedule(schedule: Schedule) -> Callable[[torch.Tensor], torch.Tensor]:
    """"constant" -> 1, "linear" -> 1 - t, or a callable t (B,) -> (B,) unchanged."""
    if callable(schedule):
        return schedule
    if schedule == "constant":
        return torch.ones_like
    if schedule == "linear":
        return lambda t: 1.0 - t
    raise ConfigError(f"schedule must be one of {SCHEDULES} or a callable t -> weight, got {schedule!r}")


def _check_range(name: str, value: object, ok: bool | Callable[[float], bool], allowed: str) -> None:
    """Raise `ConfigError("<name> must be <allowed>, got <value>")` unless the value is in range.

    `ok` is either the outcome of the test, or a test `float(value) -> bool`; with a test,
    a value that is not a number (a string, None) fails it too instead of raising a bare
    TypeError / ValueError from `float`.
    """
    if callable(ok):
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            number = None
        ok = number is not None and not isinstance(value, bool) and bool(ok(number))
    if not ok:
        raise ConfigError(f"{name} must be {allowed}, got {value!r}")


def _finite_at_least(low: float) -> Callable[[float], bool]:
    return lambda x: low <= x < float("inf")


class EnergyFieldGuidance:
    """Local Monte Carlo energy-field guidance (paper Eqs. 11-14), gradient-free.

    Args:
        energy_fn: `E(x1 (B, K, D)) -> (B, K)` in the sampler's (normalised) space; called
            exactly once per guidance evaluation, without autograd.
        num_proposals: K >= 1 local proposals per sample.
        sigma_local: proposal std >= 0 (float), or a callable t (B,) -> (B,) std.
        tau: Boltzmann temperature > 0 (paper: 0.05).
        scale: guidance scale s >= 0 (paper: 30); applied by the solver.
        eps: >= 0, added to 1 - t in the denominator of Eq. 14 (Feng et al.: 1e-2).
        schedule: "constant" (paper), "linear" (1 - t), or a callable t (B,) -> (B,).
        t_max: in [0, 1]; g = 0 for t > t_max.
        max_norm: optional cap > 0 on the per-sample 2-norm of g.
        path: the probability path (for Eq. 11); default `LinearPath(1e-5)`.

    Raises:
        ConfigError: any argument outside its range (message names value and range); a
            ValueError subclass.
    """

    needs_model_grad = False

    def __init__(
        self,
        energy_fn: EnergyFn,
        num_proposals: int = 64,
        sigma_local: float | Callable[[torch.Tensor], torch.Tensor] = 0.05,
        tau: float = 0.05,
        scale: float = 30.0,
        eps: float = 1e-2,
        schedule: Schedule = "constant",
        t_max: float = 1.0,
        max_norm: float | None = None,
        path: LinearPath | None = None,
    ) -> None:
        _check_range("num_proposals (K)", num_proposals,
                     isinstance(num_proposals, numbers.Integral) and not isinstance(num_proposals, bool)
                     and num_proposals >= 1, "an integer >= 1")
        if not callable(sigma_local):
            _check_range("sigma_local", sigma_local, _finite_at_least(0.0), "finite and >= 0")
        _check_range("tau", tau, lambda x: 0.0 < x < float("inf"), "finite and > 0 (e.g. 0.01..1)")
        _check_range("scale", scale, _finite_at_least(0.0), "finite and >= 0 (paper sweep 0..100)")
        _check_range("eps", eps, _finite_at_least(0.0), "finite and >= 0")
        _check_range("t_max", t_max, lambda x: 0.0 <= x <= 1.0, "in [0, 1]")
        if max_norm is not None:
            _check_range("max_norm", max_norm, lambda x: 0.0 < x, "> 0 or None")
        self.energy_fn = energy_fn
        self.num_proposals = int(num_proposals)
        self.sigma_local = sigma_local if callable(sigma_local) else float(sigma_local)
        self.tau, self.scale, self.eps, self.t_max = float(tau), float(scale), float(eps), float(t_max)
        self.schedule = resolve_schedule(schedule)
        self.max_norm = None if max_norm is None else float(max_norm)
        self.path = path or LinearPath()

    def _sigma(self, t: torch.Tensor) -> torch.Tensor:
        sig = self.sigma_local(t) if callable(self.sigma_local) else torch.full_like(t, self.sigma_local)
        return sig.view(-1, 1, 1)

    def __call__(self, x_t: torch.Tensor, v: torch.Tensor, t: torch.Tensor,
                 generator: torch.Generator | None = None) -> GuidanceResult:
        """Guidance velocity g_t (Eq. 14).

        Args:
            x_t: (B, D) current states.
            v: (B, D) model velocity at (x_t, t).
            t: (B,) times in [0, 1].
            generator: randomness of the proposals (on x_t's device).

        Returns:
            `GuidanceResult` with g (B, D) (unscaled) and stats: energy_mean (over all
            proposals), energy_min (per-sample minimum, averaged), ess_fraction (effective
            sample size of the weights / K, averaged), g_norm_mean, g_norm_max.
        """
        if x_t.dim() != 2 or v.shape != x_t.shape or t.shape != x_t.shape[:1]:
            raise ValueError(f"expected x_t (B, D), v (B, D), t (B,), got {tuple(x_t.shape)}, "
                             f"{tuple(v.shape)}, {tuple(t.shape)}")
        b, d = x_t.shape
        k = self.num_proposals
        with torch.no_grad():
            h1 = self.path.predict_x1(x_t, v, t)  # Eq. 11
            noise = torch.randn((b, k, d), generator=generator, dtype=x_t.dtype, device=x_t.device)
            proposals = h1.unsqueeze(1) + self._sigma(t) * noise  # Eq. 12, (B, K, D)
            energy = self.energy_fn(proposals)  # Eq. 13, one call
            if energy.shape != (b, k):
                raise ValueError(f"energy_fn must return (B, K) = ({b}, {k}), got {tuple(energy.shape)}")
            ratio = boltzmann_ratio(energy.to(x_t.dtype), self.tau)  # w_k / w_bar
            # Eq. 14, in the equivalent form sum_k (w_k/w_bar - 1)(h1_k - h1_hat) (see module doc).
            shift = ((ratio - 1.0).unsqueeze(-1) * (proposals - h1.unsqueeze(1))).mean(dim=1)
            denom = (1.0 - t).clamp_min(0.0) + self.eps
            weight = self.schedule(t) * (t <= self.t_max).to(t.dtype)
            weight = torch.where(denom > 0, weight / torch.where(denom > 0, denom, torch.ones_like(denom)),
                                 torch.zeros_like(weight))
            g = shift * weight.unsqueeze(-1)
            norm = g.norm(dim=-1)
            if self.max_norm is not None:
                g = g * (self.max_norm / norm.clamp_min(self.max_norm)).unsqueeze(-1)
                norm = g.norm(dim=-1)
            p = ratio / k
            finite = torch.isfinite(energy)
            stats = {
                "energy_mean": torch.where(finite, energy, torch.zeros_like(energy)).sum()
                / finite.sum().clamp_min(1),
                "energy_min": energy.amin(dim=1).mean(),
                "ess_fraction": (1.0 / p.square().sum(dim=1)).mean() / k,
                "g_norm_mean": norm.mean(),
                "g_norm_max": norm.max(),
                "n_nonfinite_energy": (~finite).any(dim=1).sum(),
            }
        return GuidanceResult(g=g, stats=stats)
