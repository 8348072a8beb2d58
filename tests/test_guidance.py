"""Energy-field guidance (paper Eqs. 6, 11-14) and gradient guidance on closed-form toys.

Toy: data N(mu, s^2 I) on the linear path h_t = alpha_t h0 + t h1 (alpha_t = 1 - (1 -
sigma_min) t). Then h_t ~ N(t mu, (alpha_t^2 + t^2 s^2) I) and the exact velocity is

    v(h_t) = E[u | h_t] = mu + (t s^2 - (1 - sigma_min) alpha_t) / (alpha_t^2 + t^2 s^2) (h_t - t mu),

the posterior of h1 given h_t is Gaussian with std s alpha_t / sqrt(alpha_t^2 + t^2 s^2).
With E(x) = |x - a|^2 / (2c), the tilted target p(h) exp(-E/tau) is N(m', s'^2 I) with
1/s'^2 = 1/s^2 + 1/(c tau) and m' = s'^2 (mu / s^2 + a / (c tau)).
"""

from __future__ import annotations

import math

import pytest
import torch

from effgrasp.flow import (
    EnergyFieldGuidance,
    GradientGuidance,
    LinearPath,
    NonFiniteSampleError,
    boltzmann_ratio,
    sample_ode,
)

SIGMA_MIN = 1e-5


def gaussian_velocity(mu: torch.Tensor, s: float):
    def v(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        tc = t.view(-1, 1)
        a = 1 - (1 - SIGMA_MIN) * tc
        return mu + (tc * s**2 - (1 - SIGMA_MIN) * a) / (a**2 + tc**2 * s**2) * (x - tc * mu)
    return v


def posterior_std(s: float):
    def f(t: torch.Tensor) -> torch.Tensor:
        a = 1 - (1 - SIGMA_MIN) * t
        return s * a / (a**2 + t**2 * s**2).sqrt()
    return f


def quadratic(a: torch.Tensor, c: float):
    return lambda x: (x - a).square().sum(-1) / (2 * c)


def tilted(mu: torch.Tensor, s: float, a: torch.Tensor, c: float, tau: float) -> tuple[torch.Tensor, float]:
    prec = 1 / s**2 + 1 / (c * tau)
    return (mu / s**2 + a / (c * tau)) / prec, prec**-0.5


class CountingEnergy:
    def __init__(self, fn) -> None:
        self.fn, self.shapes = fn, []

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        self.shapes.append(tuple(x.shape))
        assert not torch.is_grad_enabled()
        return self.fn(x)


# ---------------------------------------------------------------- closed-form toys


def test_exact_velocity_reproduces_the_gaussian() -> None:
    mu, s = torch.tensor([0.5, -1.0]), 0.5
    x0 = torch.randn(4000, 2, generator=torch.Generator().manual_seed(0))
    x1 = sample_ode(gaussian_velocity(mu, s), x0, 200).x1
    assert (x1.mean(0) - mu).abs().max() < 0.03
    assert (x1.std(0) - s).abs().max() < 0.03


def test_guidance_with_posterior_proposals_samples_the_tilted_target() -> None:
    # With proposals from the exact posterior p(h1 | h_t) and s = 1, Eq. 14 is the Monte
    # Carlo estimate of the optimal g_t (Eq. 8): the guided flow samples p' (Eq. 6-7).
    mu, s, a, c, tau = torch.zeros(2), 0.5, torch.tensor([2.0, 0.0]), 1.0, 0.5
    m, sd = tilted(mu, s, a, c, tau)  # (0.667, 0), 0.408
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(2000, 2, generator=g)
    guide = EnergyFieldGuidance(quadratic(a, c), num_proposals=256, sigma_local=posterior_std(s), tau=tau,
                                scale=1.0, eps=0.0)
    x1 = sample_ode(gaussian_velocity(mu, s), x0, 50, guidance=guide, generator=g).x1
    assert (x1.mean(0) - m).norm() < 0.05, x1.mean(0)
    assert (x1.std(0) - sd).abs().max() < 0.04, x1.std(0)
    unguided = sample_ode(gaussian_velocity(mu, s), x0, 50).x1
    assert (unguided.mean(0) - m).norm() > 0.6


def _toy33(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    d, s = 33, 0.3
    mu = 0.3 * torch.randn(d, generator=g)
    a = mu + 0.5 * torch.nn.functional.normalize(torch.randn(d, generator=g), dim=0)
    return mu, s, a


def test_paper_settings_move_samples_toward_the_tilted_target() -> None:
    # s = 30, tau = 0.05, default K and sigma_local, 100 Euler steps, D = 33.
    mu, s, a = _toy33()
    energy = quadratic(a, 1.0)
    m, _ = tilted(mu, s, a, 1.0, 0.05)
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(256, 33, generator=g)
    base = sample_ode(gaussian_velocity(mu, s), x0, 100).x1
    guided = sample_ode(gaussian_velocity(mu, s), x0, 100, guidance=EnergyFieldGuidance(energy), generator=g)
    x1 = guided.x1
    gap = float((base.mean(0) - m).norm())
    assert float((x1.mean(0) - m).norm()) < 0.7 * gap
    assert float(energy(x1[None]).mean()) < 0.1 * float(energy(base[None]).mean())
    assert len(guided.guidance_stats) == 100
    assert {"step", "t", "scale", "energy_mean", "energy_min", "ess_fraction", "g_norm_mean",
            "g_norm_max"} <= set(guided.guidance_stats[0])
    assert guided.guidance_stats[-1]["energy_mean"] < guided.guidance_stats[0]["energy_mean"]


def test_scale_zero_is_exactly_unguided() -> None:
    mu, s, a = _toy33()
    x0 = torch.randn(64, 33, generator=torch.Generator().manual_seed(0))
    energy = CountingEnergy(quadratic(a, 1.0))
    guided = sample_ode(gaussian_velocity(mu, s), x0, 20, guidance=EnergyFieldGuidance(energy, scale=0.0),
                        generator=torch.Generator().manual_seed(1), return_trajectory=True)
    plain = sample_ode(gaussian_velocity(mu, s), x0, 20, return_trajectory=True)
    assert torch.equal(guided.trajectory, plain.trajectory)
    assert len(energy.shapes) == 20


@pytest.mark.parametrize("method,evals", [("euler", 1), ("heun", 2)])
def test_energy_called_once_per_evaluation_on_b_k_d(method: str, evals: int) -> None:
    mu, s, a = _toy33()
    energy = CountingEnergy(quadratic(a, 1.0))
    guide = EnergyFieldGuidance(energy, num_proposals=7)
    res = sample_ode(gaussian_velocity(mu, s), torch.zeros(5, 33), 6, method=method, guidance=guide,
                     generator=torch.Generator().manual_seed(0))
    assert energy.shapes == [(5, 7, 33)] * (6 * evals)
    assert res.nfe_evaluations == 6 * evals and len(res.guidance_stats) == 6 * evals


def test_extreme_temperature_and_scale_stay_finite() -> None:
    # tau = 0.01, s = 100, energies far above 10: no NaN (the Boltzmann weights use softmax).
    mu, s, a = _toy33()
    energy = lambda x: 50.0 + 10.0 * (x - a).square().sum(-1)
    g = torch.Generator().manual_seed(0)
    for nfe in (10, 100):
        guide = EnergyFieldGuidance(energy, tau=0.01, scale=100.0)
        res = sample_ode(gaussian_velocity(mu, s), torch.randn(64, 33, generator=g), nfe, guidance=guide,
                         generator=g)
        assert torch.isfinite(res.x1).all()
        assert all(math.isfinite(v) for st in res.guidance_stats for v in st.values())


def test_deterministic_for_a_generator() -> None:
    mu, s, a = _toy33()
    guide = EnergyFieldGuidance(quadratic(a, 1.0))
    x0 = torch.randn(16, 33, generator=torch.Generator().manual_seed(0))
    run = lambda seed: sample_ode(gaussian_velocity(mu, s), x0, 10, guidance=guide,
                                  generator=torch.Generator().manual_seed(seed)).x1
    assert torch.equal(run(3), run(3))
    assert not torch.equal(run(3), run(4))


# ---------------------------------------------------------------- one guidance step


def test_guidance_step_matches_the_literal_eq14() -> None:
    g = torch.Generator().manual_seed(0)
    b, d, k = 6, 5, 9
    x_t = torch.randn(b, d, generator=g, dtype=torch.float64)
    v = torch.randn(b, d, generator=g, dtype=torch.float64)
    t = torch.rand(b, generator=g, dtype=torch.float64) * 0.9
    a = torch.randn(d, generator=g, dtype=torch.float64)
    energy = quadratic(a, 0.7)
    guide = EnergyFieldGuidance(energy, num_proposals=k, sigma_local=0.3, tau=0.2, eps=0.0)
    out = guide(x_t, v, t, torch.Generator().manual_seed(5))
    # literal Eqs. 11-14 with the same noise
    noise = torch.randn(b, k, d, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    h1 = x_t + (1 - t)[:, None] * v
    props = h1[:, None] + 0.3 * noise
    w = torch.exp(-energy(props) / 0.2)
    ratio = w / w.mean(1, keepdim=True)
    g_ref = ((ratio - 1)[..., None] * (props - x_t[:, None])).mean(1) / (1 - t)[:, None]
    assert torch.allclose(out.g, g_ref, atol=1e-10, rtol=1e-8)
    # eps adds to the denominator; "linear" schedule multiplies by (1 - t)
    eps_out = EnergyFieldGuidance(energy, num_proposals=k, sigma_local=0.3, tau=0.2, eps=0.1,
                                  schedule="linear")(x_t, v, t, torch.Generator().manual_seed(5))
    assert torch.allclose(eps_out.g, g_ref * ((1 - t) ** 2 / (1 - t + 0.1))[:, None], atol=1e-10)


def test_t_handling_near_one() -> None:
    x_t, v = torch.randn(4, 3), torch.randn(4, 3)
    energy = lambda x: x.square().sum(-1)
    t1 = torch.ones(4)
    g0 = EnergyFieldGuidance(energy, eps=0.0)(x_t, v, t1, torch.Generator().manual_seed(0)).g
    assert torch.equal(g0, torch.zeros_like(g0))  # defined as 0 where 1 - t + eps = 0
    g1 = EnergyFieldGuidance(energy, eps=1e-2)(x_t, v, t1, torch.Generator().manual_seed(0)).g
    assert torch.isfinite(g1).all() and g1.abs().max() > 0
    late = EnergyFieldGuidance(energy, t_max=0.5)(x_t, v, torch.full((4,), 0.6), torch.Generator()).g
    assert torch.equal(late, torch.zeros_like(late))
    capped = EnergyFieldGuidance(energy, sigma_local=1.0, max_norm=0.25)(x_t, v, torch.full((4,), 0.9),
                                                                         torch.Generator().manual_seed(0))
    assert capped.g.norm(dim=-1).max() <= 0.25 + 1e-6 and capped.stats["g_norm_max"] > 0.2


def test_boltzmann_ratio_is_stable() -> None:
    k = 16
    equal = torch.full((3, k), 7.0)
    assert torch.equal(boltzmann_ratio(equal, 0.01), torch.ones(3, k))
    g = torch.Generator().manual_seed(0)
    for tau in (0.01, 0.05, 1.0):
        for scale in (1.0, 10.0, 1e4):
            e = scale * torch.rand(3, k, generator=g)
            r = boltzmann_ratio(e, tau)
            assert torch.isfinite(r).all()
            assert torch.allclose(r.mean(-1), torch.ones(3))
            assert torch.equal(r.argmax(-1), e.argmin(-1))
    inf_rows = torch.tensor([[float("inf")] * 4, [1.0, float("inf"), 1.0, float("inf")]])
    r = boltzmann_ratio(inf_rows, 0.05)
    assert torch.equal(r, torch.tensor([[1.0, 1.0, 1.0, 1.0], [2.0, 0.0, 2.0, 0.0]]))


def test_nan_energy_is_reported() -> None:
    def energy(x: torch.Tensor) -> torch.Tensor:
        e = x.square().sum(-1)
        e[0, 0] = float("nan")
        return e

    with pytest.raises(NonFiniteSampleError, match=r"guidance at step 0.*1 of 3.*1 samples had non-finite"):
        sample_ode(lambda x, t: -x, torch.ones(3, 2), 5, guidance=EnergyFieldGuidance(energy),
                   generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("kwargs,match", [
    ({"tau": 0.0}, r"tau must be finite and > 0.*0\.0"),
    ({"tau": -1.0}, r"tau.*-1\.0"),
    ({"num_proposals": 0}, r"num_proposals \(K\) must be an integer >= 1.*0"),
    ({"sigma_local": -0.1}, r"sigma_local must be finite and >= 0.*-0\.1"),
    ({"scale": -1.0}, r"scale must be finite and >= 0.*-1\.0"),
    ({"eps": -1e-3}, r"eps.*-0\.001"),
    ({"t_max": 1.5}, r"t_max must be in \[0, 1\].*1\.5"),
    ({"max_norm": 0.0}, r"max_norm"),
    ({"schedule": "cosine"}, r"schedule must be one of.*'cosine'"),
])
def test_energy_guidance_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        EnergyFieldGuidance(lambda x: x.sum(-1), **kwargs)


def test_energy_fn_shape_is_checked() -> None:
    guide = EnergyFieldGuidance(lambda x: x.sum(-1).sum(-1), num_proposals=4)
    with pytest.raises(ValueError, match=r"\(B, K\) = \(2, 4\)"):
        guide(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(2), None)


# ---------------------------------------------------------------- gradient guidance


def test_gradient_direction_is_the_normalised_descent_direction() -> None:
    mu, s, a = _toy33()
    energy = quadratic(a, 1.0)
    path = LinearPath()
    g = torch.Generator().manual_seed(0)
    x_t = torch.randn(8, 33, generator=g)
    t = torch.full((8,), 0.5)
    v = gaussian_velocity(mu, s)(x_t, t)
    x1 = path.predict_x1(x_t, v, t)
    expected = -torch.nn.functional.normalize(x1 - a, dim=-1)
    plain = GradientGuidance(energy, through_model=False)
    out = plain(x_t, v, t)
    assert torch.allclose(out.g, math.sqrt(33) * 0.5 * expected, atol=1e-5)
    # through the (linear, isotropic) model: d x1 / d x_t is a positive multiple of I here
    with torch.enable_grad():
        x_req = x_t.clone().requires_grad_(True)
        v_req = gaussian_velocity(mu, s)(x_req, t)
        through = GradientGuidance(energy, through_model=True, schedule="constant")(x_req, v_req, t)
    assert torch.allclose(through.g, math.sqrt(33) * expected, atol=1e-5)


def test_gradient_guidance_lowers_the_energy_and_scale_zero_is_unguided() -> None:
    mu, s, a = _toy33()
    energy = quadratic(a, 1.0)
    x0 = torch.randn(128, 33, generator=torch.Generator().manual_seed(0))
    field = gaussian_velocity(mu, s)
    base = sample_ode(field, x0, 20).x1
    for through in (True, False):
        zero = sample_ode(field, x0, 20, guidance=GradientGuidance(energy, scale=0.0, through_model=through))
        assert torch.equal(zero.x1, base)
        guided = sample_ode(field, x0, 20, guidance=GradientGuidance(energy, scale=1.0, through_model=through))
        assert float(energy(guided.x1[None]).mean()) < 0.5 * float(energy(base[None]).mean())
        assert len(guided.guidance_stats) == 20 and guided.nfe_evaluations == 20
    with pytest.raises(ValueError, match="scale must be finite and >= 0"):
        GradientGuidance(energy, scale=-1.0)
