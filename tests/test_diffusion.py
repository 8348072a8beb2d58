"""DDPM baseline (DGA): schedule, respacing, loss, ancestral sampling, gradient guidance."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from effgrasp.errors import ConfigError
from effgrasp.flow import (
    EnergyFieldGuidance,
    GaussianDiffusion,
    GradientGuidance,
    NonFiniteSampleError,
    check_ddpm_guidance,
    respaced_timesteps,
)

sys.path.insert(0, str(Path(__file__).parent))
from test_flow import MEANS, ToyNet, _check_mixture, sample_mixture


def test_schedule_is_dga() -> None:
    ddpm = GaussianDiffusion()
    assert ddpm.num_steps == 100 and ddpm.loss_type == "l1"
    assert math.isclose(float(ddpm.betas[0]), 1e-4) and math.isclose(float(ddpm.betas[-1]), 1e-2)
    assert torch.allclose(ddpm.betas[1:] - ddpm.betas[:-1], torch.full((99,), (1e-2 - 1e-4) / 99, dtype=torch.float64))
    assert torch.allclose(ddpm.alphas_cumprod, torch.cumprod(1 - ddpm.betas, 0))


def test_q_sample_and_predict_x0_invert() -> None:
    ddpm = GaussianDiffusion()
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(50, 33, generator=g, dtype=torch.float64), torch.randn(50, 33, generator=g, dtype=torch.float64)
    n = torch.randint(0, 100, (50,), generator=g)
    x_n = ddpm.q_sample(x0, n, eps)
    abar = ddpm.alphas_cumprod[n][:, None]
    assert torch.allclose(x_n, abar.sqrt() * x0 + (1 - abar).sqrt() * eps)
    assert torch.allclose(ddpm.predict_x0(x_n, eps, n), x0, atol=1e-10)


def test_respacing() -> None:
    assert torch.equal(respaced_timesteps(100, 100), torch.arange(100))
    ts = respaced_timesteps(100, 10)
    assert ts[0] == 0 and ts[-1] == 99 and len(ts.unique()) == 10
    for bad in (0, 101, 2.5):
        with pytest.raises(ValueError, match=r"steps must be an integer in \[1, 100\]"):
            respaced_timesteps(100, bad)


def test_loss_types_and_validation() -> None:
    x0 = torch.zeros(4000, 3)
    # an oracle that predicts zero noise: L1 = E|eps| = sqrt(2/pi), L2 = E eps^2 = 1
    zero = lambda x, t: torch.zeros_like(x)
    l1 = GaussianDiffusion().loss(zero, x0, torch.Generator().manual_seed(0))
    l2 = GaussianDiffusion(loss_type="l2").loss(zero, x0, torch.Generator().manual_seed(0))
    assert abs(float(l1) - math.sqrt(2 / math.pi)) < 0.02 and abs(float(l2) - 1.0) < 0.03
    # the network gets t = n / T in [0, 1)
    seen = []
    GaussianDiffusion().loss(lambda x, t: seen.append(t) or torch.zeros_like(x), x0, torch.Generator())
    assert seen[0].min() >= 0 and seen[0].max() <= 0.99
    with pytest.raises(ValueError, match="loss_type"):
        GaussianDiffusion(loss_type="huber")
    with pytest.raises(ValueError, match="num_steps"):
        GaussianDiffusion(num_steps=0)
    with pytest.raises(ValueError, match="beta"):
        GaussianDiffusion(beta_start=0.0)


def test_sampling_with_an_exact_gaussian_denoiser() -> None:
    # Data N(mu, s^2 I): the exact noise prediction is E[eps | x_n] in closed form.
    mu, s = torch.tensor([1.0, -0.5]), 0.3
    ddpm = GaussianDiffusion()

    def eps_fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        n = (t * 100).round().long()
        abar = ddpm.alphas_cumprod[n].float()[:, None]
        var = abar * s**2 + 1 - abar
        return (1 - abar).sqrt() / var * (x - abar.sqrt() * mu)

    g = torch.Generator().manual_seed(0)
    a_T = float(ddpm.alphas_cumprod[-1])
    for steps, sd_tol in ((100, 0.015), (20, 0.04)):
        z = torch.randn(8000, 2, generator=g)
        # started from the true marginal q(x_T) the sampler recovers the data distribution
        x_T = a_T**0.5 * mu + (a_T * s**2 + 1 - a_T) ** 0.5 * z
        res = ddpm.sample(eps_fn, x_T, steps=steps, generator=g, return_trajectory=True)
        assert res.trajectory.shape == (steps + 1, 8000, 2) and res.nfe_evaluations == steps
        assert torch.equal(res.trajectory[0], x_T) and torch.equal(res.trajectory[-1], res.x0)
        assert (res.x0.mean(0) - mu).abs().max() < 0.02
        assert (res.x0.std(0) - s).abs().max() < sd_tol
        # from N(0, I), as DGA samples, abar_T = 0.6 leaves a bias toward 0 (about 12 % here)
        shrunk = ddpm.sample(eps_fn, z, steps=steps, generator=g).x0.mean(0)
        assert 0.05 < float((mu - shrunk).norm()) < 0.25
    x_T = z
    run = lambda seed: ddpm.sample(eps_fn, x_T, steps=10, generator=torch.Generator().manual_seed(seed)).x0
    assert torch.equal(run(1), run(1)) and not torch.equal(run(1), run(2))


def test_ddpm_reproduces_mixture() -> None:
    # DGA's schedule ends at abar_T = 0.6025 (sum of betas ~ 0.5): x_T ~ N(0, I) is not the
    # true marginal, so the toy is run at the scale of normalised states ([-1, 1]).
    ddpm = GaussianDiffusion()
    assert abs(float(ddpm.alphas_cumprod[-1]) - 0.6025) < 1e-3
    scale = 0.35
    torch.manual_seed(0)
    net = ToyNet()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(600):
        loss = ddpm.loss(net, scale * sample_mixture(256, g), g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        x = ddpm.sample(net, torch.randn(2000, 2, generator=g), generator=g).x0
    _check_mixture(x / scale, w_tol=0.08, m_tol=0.35, out_tol=0.15)


def test_gradient_guidance_in_ddpm_and_nan_report() -> None:
    ddpm = GaussianDiffusion()
    target = MEANS[1]
    energy = lambda x: (x - target).square().sum(-1)
    eps_fn = lambda x, t: 0.5 * x
    x_T = torch.randn(256, 2, generator=torch.Generator().manual_seed(0))
    base = ddpm.sample(eps_fn, x_T, steps=20, generator=torch.Generator().manual_seed(1)).x0
    zero = ddpm.sample(eps_fn, x_T, steps=20, generator=torch.Generator().manual_seed(1),
                       guidance=GradientGuidance(energy, scale=0.0))
    assert torch.equal(zero.x0, base)
    for through in (True, False):
        res = ddpm.sample(eps_fn, x_T, steps=20, generator=torch.Generator().manual_seed(1),
                          guidance=GradientGuidance(energy, scale=0.3, through_model=through))
        assert float(energy(res.x0).mean()) < 0.5 * float(energy(base).mean())
        assert len(res.guidance_stats) == 19  # the last step has no noise and no guidance
    with pytest.raises(NonFiniteSampleError, match="noise network at step 0"):
        ddpm.sample(lambda x, t: x * float("nan"), x_T, steps=5)


def test_energy_field_guidance_in_ddpm_is_a_config_error_naming_the_fix() -> None:
    from functools import partial

    ddpm = GaussianDiffusion(num_steps=10)
    energy = lambda x: x.square().sum(-1)  # noqa: E731
    calls = []
    eps_fn = lambda x, t: calls.append(1) or 0.5 * x  # noqa: E731
    with pytest.raises(ConfigError, match=r"a 'ddpm' model samples with guidance=gradient .* or guidance=none, "
                                          r"not EnergyFieldGuidance") as info:
        ddpm.sample(eps_fn, torch.zeros(3, 2), guidance=EnergyFieldGuidance(energy))
    assert "\n" not in str(info.value) and calls == []  # refused before any evaluation
    # The same check takes what the CLIs hold: a class, a Hydra partial or nothing.
    for refused in (EnergyFieldGuidance, partial(EnergyFieldGuidance, tau=0.05)):
        with pytest.raises(ConfigError, match="model=ddpm samples with guidance=gradient"):
            check_ddpm_guidance(refused, subject="model=ddpm")
    for fine in (None, GradientGuidance, partial(GradientGuidance, scale=1.0), GradientGuidance(energy)):
        check_ddpm_guidance(fine)


def test_noise_output_shape_is_checked() -> None:
    ddpm = GaussianDiffusion(num_steps=10)
    with pytest.raises(ValueError, match=r"noise_fn must return \(B, D\) = \(3, 2\).*got \(2,\)"):
        ddpm.sample(lambda x, t: x[0], torch.zeros(3, 2), steps=4)
