"""DDPM baseline as in DGA: 100 steps, linear beta 1e-4..1e-2, epsilon prediction.

Convention (DDPM's own, opposite to the flow): step n = 0 is (nearly) data, n = T - 1
is noise; x_n = sqrt(abar_n) x_0 + sqrt(1 - abar_n) eps. The network is the same
`net(x, t, context)` as the flow's; it receives the float t = n / T (see
`effgrasp.nets.UNetConfig.time_scale`).

Sampling is ancestral on a respaced schedule (Nichol & Dhariwal): for S kept steps
n_1 < ... < n_S out of T, beta'_i = 1 - abar_{n_i} / abar_{n_{i-1}} (abar before the
first = 1); S = T is plain DDPM.

Note on DGA's schedule: sum(beta) ~ 0.5, so abar_{T-1} = 0.6025, i.e. x_T still holds
sqrt(0.6) = 0.78 of the data. Sampling starts from N(0, I) as DGA does, which is not
the true marginal N(0.78 x0, 0.4 I); on a Gaussian toy this shrinks the sample mean by
about 12 % (tests/test_diffusion.py). A longer schedule or a larger beta_end avoids it. Optional DGA-style gradient guidance shifts the
posterior mean by s sqrt(D) sigma_i d (see `GradientGuidance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from ..errors import ConfigError
from .gradient import GradientGuidance
from .solvers import check_finite, check_output_shape

__all__ = ["LOSS_TYPES", "DiffusionResult", "GaussianDiffusion", "check_ddpm_guidance", "respaced_timesteps"]

LOSS_TYPES = ("l1", "l2")
NoiseFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class DiffusionResult:
    """Result of `GaussianDiffusion.sample`.

    Attributes:
        x0: (B, D) final samples (after `final_transform`).
        trajectory: (S + 1, B, D) from x_T to x_0, or None.
        timesteps: (S,) kept steps, descending (the order they were visited).
        nfe_evaluations: network evaluations.
        guidance_stats: per guided step {"step", "n", stats...}.
    """

    x0: torch.Tensor
    trajectory: torch.Tensor | None
    timesteps: torch.Tensor
    nfe_evaluations: int
    guidance_stats: list[dict[str, float]] = field(default_factory=list)


def check_ddpm_guidance(guidance: object, subject: str = "a 'ddpm' model") -> None:
    """Refuse a guidance the DDPM sampler cannot follow, with the fix.

    The DDPM's ancestral steps shift the posterior mean along a guidance's unit
    `direction` (DGA, `GradientGuidance`); the energy-field guidance steers a velocity,
    which a DDPM does not have. One check for the library (`GaussianDiffusion.sample`)
    and the CLIs (effgrasp-train before training, effgrasp-sample once the checkpoint's
    kind is read), so that all say the same.

    Args:
        guidance: None (unguided: fine), a guidance class, a partial of one (what a
            Hydra `_partial_: true` config builds) or a built guidance. A factory that is
            not a class cannot be judged before it is called and passes.
        subject: how the message names the model, e.g. "model=ddpm" or
            "ckpt_path=x.ckpt (a 'ddpm' model)".

    Raises:
        ConfigError: a guidance without `.direction`, naming it and the settings that work.
    """
    if guidance is None:
        return
    func = getattr(guidance, "func", guidance)  # functools.partial -> what it builds
    if isinstance(func, type):
        ok, name = hasattr(func, "direction"), func.__name__
    elif func is guidance:  # a built guidance object
        ok, name = hasattr(guidance, "direction"), type(guidance).__name__
    else:  # a factory function: its product is checked when it is built
        return
    if not ok:
        raise ConfigError(f"{subject} samples with guidance=gradient (DGA's gradient guidance, a GradientGuidance "
                          f"with .direction) or guidance=none, not {name} (the flow model's energy-field guidance "
                          f"steers a velocity, which a DDPM has not); give guidance=gradient or guidance=none")


def respaced_timesteps(num_steps: int, steps: int) -> torch.Tensor:
    """`steps` evenly spaced indices of 0..num_steps-1 (both ends kept), ascending (S,) long."""
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= num_steps:
        raise ConfigError(f"steps must be an integer in [1, {num_steps}], got {steps!r}")
    if steps == 1:
        return torch.tensor([num_steps - 1])
    return torch.linspace(0, num_steps - 1, steps, dtype=torch.float64).round().long()


class GaussianDiffusion:
    """DDPM with a linear beta schedule (DGA: T = 100, beta 1e-4..1e-2, L1 noise loss).

    Args:
        num_steps: T >= 1.
        beta_start, beta_end: linear schedule ends, 0 < beta_start <= beta_end < 1.
        loss_type: "l1" (DGA, default) or "l2" on the predicted noise.

    Raises:
        ValueError: arguments out of range.
    """

    def __init__(self, num_steps: int = 100, beta_start: float = 1e-4, beta_end: float = 1e-2,
                 loss_type: str = "l1") -> None:
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1:
            raise ConfigError(f"num_steps must be an integer >= 1, got {num_steps!r}")
        if not 0.0 < beta_start <= beta_end < 1.0:
            raise ConfigError(f"need 0 < beta_start <= beta_end < 1, got {beta_start}, {beta_end}")
        if loss_type not in LOSS_TYPES:
            raise ConfigError(f"loss_type must be one of {LOSS_TYPES}, got {loss_type!r}")
        self.num_steps, self.loss_type = num_steps, loss_type
        self.betas = torch.linspace(beta_start, beta_end, num_steps, dtype=torch.float64)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)

    def _abar(self, n: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return self.alphas_cumprod.to(like.device)[n].to(like.dtype).view(-1, 1)

    def time_input(self, n: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Network time input t = n / T for integer steps n (B,)."""
        return n.to(dtype) / self.num_steps

    def q_sample(self, x0: torch.Tensor, n: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_n = sqrt(abar_n) x0 + sqrt(1 - abar_n) noise; x0, noise (B, D), n (B,) long."""
        abar = self._abar(n, x0)
        return abar.sqrt() * x0 + (1.0 - abar).sqrt() * noise

    def predict_x0(self, x_n: torch.Tensor, eps: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """x0_hat = (x_n - sqrt(1 - abar_n) eps) / sqrt(abar_n)."""
        abar = self._abar(n, x_n)
        return (x_n - (1.0 - abar).sqrt() * eps) / abar.sqrt()

    def loss(self, noise_fn: NoiseFn, x0: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Noise-prediction loss at uniform random steps (mean over B and D).

        Args:
            noise_fn: `(x (B, D), t (B,) float = n / T) -> eps (B, D)`.
            x0: (B, D) normalised data.
            generator: randomness for n and the noise.
        """
        if x0.dim() != 2:
            raise ValueError(f"x0 must be (B, D), got {tuple(x0.shape)}")
        b = x0.shape[0]
        n = torch.randint(0, self.num_steps, (b,), generator=generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device)
        pred = noise_fn(self.q_sample(x0, n, noise), self.time_input(n, x0.dtype))
        return F.l1_loss(pred, noise) if self.loss_type == "l1" else F.mse_loss(pred, noise)

    def sample(
        self,
        noise_fn: NoiseFn,
        x_T: torch.Tensor,
        steps: int | None = None,
        guidance: GradientGuidance | None = None,
        generator: torch.Generator | None = None,
        return_trajectory: bool = False,
        clip_x0: float | None = None,
        final_transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> DiffusionResult:
        """Ancestral sampling from x_T (B, D) on `steps` respaced steps (default T).

        Args:
            noise_fn: `(x (B, D), t (B,)) -> eps (B, D)`.
            x_T: (B, D) initial noise.
            steps: kept steps S in [1, T]; None = T.
            guidance: optional `GradientGuidance` (its `direction` and `scale` are used).
            generator: randomness of the ancestral noise.
            return_trajectory: also return the (S + 1, B, D) states.
            clip_x0: clamp x0_hat to [-clip_x0, clip_x0] (None: no clamp, DGA).
            final_transform: applied to the final samples.

        Raises:
            ConfigError: bad steps, or a guidance without `.direction` (before any evaluation).
            ValueError: x_T not (B, D), or a noise_fn output not shaped like x_T.
            NonFiniteSampleError: NaN / inf during sampling.
        """
        if x_T.dim() != 2:
            raise ValueError(f"x_T must be (B, D), got {tuple(x_T.shape)}")
        check_ddpm_guidance(guidance)
        ts = respaced_timesteps(self.num_steps, self.num_steps if steps is None else steps)
        abar = self.alphas_cumprod[ts]
        abar_prev = torch.cat([torch.ones(1, dtype=abar.dtype), abar[:-1]])
        betas = 1.0 - abar / abar_prev
        post_var = betas * (1.0 - abar_prev) / (1.0 - abar)  # beta tilde
        b, d = x_T.shape
        x = x_T
        traj = [x] if return_trajectory else None
        stats: list[dict[str, float]] = []
        n_eval = 0
        needs_grad = guidance is not None and guidance.needs_model_grad
        for j, i in enumerate(range(len(ts) - 1, -1, -1)):
            n = torch.full((b,), int(ts[i]), dtype=torch.long, device=x.device)
            t_in = self.time_input(n, x.dtype)
            with torch.set_grad_enabled(needs_grad):
                x_in = x.detach().requires_grad_(needs_grad)
                eps = noise_fn(x_in, t_in)
                n_eval += 1
                if j == 0:  # a well-formed network keeps its shape: one check is enough
                    check_output_shape(eps, x_in, "noise_fn")
                check_finite(eps.detach(), j, float(t_in[0]), "noise network")
                x0_hat = self.predict_x0(x_in, eps, n)
                if clip_x0 is not None:
                    x0_hat = x0_hat.clamp(-clip_x0, clip_x0)
            a_t, a_p, beta = float(abar[i]), float(abar_prev[i]), float(betas[i])
            with torch.no_grad():
                x0_d = x0_hat.detach()
                # posterior mean of q(x_{i-1} | x_i, x0_hat)
                mean = (math.sqrt(a_p) * beta / (1.0 - a_t)) * x0_d \
                    + (math.sqrt(1.0 - beta) * (1.0 - a_p) / (1.0 - a_t)) * x
                sigma = math.sqrt(float(post_var[i]))
            if guidance is not None and sigma > 0:
                direction, s = guidance.direction(x_in, x0_hat)
                check_finite(direction, j, float(t_in[0]), "guidance")
                mean = mean + guidance.scale * math.sqrt(d) * sigma * direction
                stats.append({"step": j, "n": int(ts[i]), **{k: float(v) for k, v in s.items()}})
            with torch.no_grad():
                if sigma > 0:
                    z = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
                    x = mean + sigma * z
                else:
                    x = mean
                check_finite(x, j, float(t_in[0]), "state")
            if traj is not None:
                traj.append(x)
        x_final = final_transform(x) if final_transform is not None else x
        return DiffusionResult(
            x0=x_final,
            trajectory=torch.stack(traj) if traj is not None else None,
            timesteps=ts.flip(0),
            nfe_evaluations=n_eval,
            guidance_stats=stats,
        )

