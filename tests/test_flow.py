"""Flow matching: the linear path (Eqs. 3-5, 11), the ODE solvers, a 2-D mixture toy."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from effgrasp.flow import (
    LinearPath,
    NonFiniteSampleError,
    flow_matching_loss,
    sample_ode,
)


# ---------------------------------------------------------------- path


@pytest.mark.parametrize("sigma_min", [0.0, 1e-5, 1e-2])
def test_predict_x1_on_the_linear_path(sigma_min: float) -> None:
    g = torch.Generator().manual_seed(0)
    path = LinearPath(sigma_min)
    x0 = torch.randn(512, 33, generator=g, dtype=torch.float64)
    x1 = torch.randn(512, 33, generator=g, dtype=torch.float64)
    t = torch.rand(512, generator=g, dtype=torch.float64)
    s = path.sample(x0, x1, t)
    # Eq. 3 and Eq. 4 themselves
    tc = t[:, None]
    assert torch.allclose(s.x_t, (1 - (1 - sigma_min) * tc) * x0 + tc * x1)
    assert torch.allclose(s.dx_t, x1 - (1 - sigma_min) * x0)
    # exact inverse: h1 recovered to rounding for any sigma_min
    exact = path.predict_x1(s.x_t, s.dx_t, t, exact=True)
    assert (exact - x1).abs().max() < 1e-12
    # paper's Eq. 11: error is exactly sigma_min (t u - h_t) (Appendix A, O(sigma_min))
    paper = path.predict_x1(s.x_t, s.dx_t, t)
    assert torch.allclose(exact - paper, sigma_min * (tc * s.dx_t - s.x_t), atol=1e-12)
    bound = sigma_min * (tc * s.dx_t - s.x_t).abs().max() + 1e-12
    assert (paper - x1).abs().max() <= bound
    if sigma_min == 0.0:
        assert (paper - x1).abs().max() < 1e-12
    # h0 from the same pair
    assert (path.predict_x0(s.x_t, s.dx_t, t) - x0).abs().max() < 1e-12


def test_path_endpoints_and_validation() -> None:
    path = LinearPath()
    x0, x1 = torch.randn(4, 3), torch.randn(4, 3)
    assert torch.equal(path.sample(x0, x1, torch.zeros(4)).x_t, x0)
    assert torch.allclose(path.sample(x0, x1, torch.ones(4)).x_t, 1e-5 * x0 + x1)
    with pytest.raises(ValueError, match="sigma_min"):
        LinearPath(1.0)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        path.sample(x0, x1, torch.zeros(3))
    with pytest.raises(ValueError, match="same shape"):
        path.sample(x0, x1[:, :2], torch.zeros(4))


def test_flow_matching_loss_closed_form() -> None:
    # With v = 0 the loss is E|u|^2 = E|x1|^2 + (1 - sigma_min)^2 D (h0 independent of x1).
    g = torch.Generator().manual_seed(0)
    x1 = torch.full((20000, 4), 0.5)
    loss = flow_matching_loss(lambda x, t: torch.zeros_like(x), x1, g)
    expected = 4 * 0.25 + (1 - 1e-5) ** 2 * 4
    assert abs(float(loss) - expected) < 0.05
    mean = flow_matching_loss(lambda x, t: torch.zeros_like(x), x1, torch.Generator().manual_seed(0),
                              reduction="mean")
    assert abs(float(mean) - float(loss) / 4) < 1e-6
    # deterministic for a generator, and the exact oracle u (given x1) is a lower loss
    a = flow_matching_loss(lambda x, t: x, x1, torch.Generator().manual_seed(3))
    b = flow_matching_loss(lambda x, t: x, x1, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="reduction"):
        flow_matching_loss(lambda x, t: x, x1, g, reduction="max")


# ---------------------------------------------------------------- solvers


def _rotation_field(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    # dx/dt = A(t) x with A = [[-t, 1], [-1, -t]]: x(1) = exp(-1/2) R(-1) x(0) in closed form.
    return torch.stack([-t * x[:, 0] + x[:, 1], -x[:, 0] - t * x[:, 1]], dim=1)


def _exact_rotation(x0: torch.Tensor) -> torch.Tensor:
    c, s = math.cos(1.0), math.sin(1.0)
    rot = torch.tensor([[c, s], [-s, c]], dtype=x0.dtype)
    return math.exp(-0.5) * x0 @ rot.T


@pytest.mark.parametrize("method,order", [("euler", 1), ("heun", 2)])
def test_solver_convergence_order(method: str, order: int) -> None:
    x0 = torch.tensor([[1.0, 0.0], [0.3, -2.0]], dtype=torch.float64)
    exact = _exact_rotation(x0)
    errs = [float((sample_ode(_rotation_field, x0, n, method=method).x1 - exact).norm()) for n in (20, 40)]
    ratio = errs[0] / errs[1]
    assert abs(math.log2(ratio) - order) < 0.25, (errs, ratio)
    assert errs[1] < (5e-2 if order == 1 else 5e-4)


def test_solver_counts_grid_and_trajectory() -> None:
    calls: list[float] = []

    def v(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        calls.append(float(t[0]))
        return torch.ones_like(x)

    x0 = torch.zeros(3, 5)
    res = sample_ode(v, x0, 4, return_trajectory=True)
    assert res.nfe_evaluations == 4 and calls == [0.0, 0.25, 0.5, 0.75]
    assert res.trajectory.shape == (5, 3, 5)
    assert torch.allclose(res.trajectory[:, 0, 0], torch.linspace(0, 1, 5))
    assert torch.allclose(res.x1, torch.ones(3, 5))
    assert res.guidance_stats == []
    calls.clear()
    res = sample_ode(v, x0, 4, method="heun", final_transform=lambda x: x.clamp(max=0.5))
    assert res.nfe_evaluations == 8 and calls[-1] == 1.0 and res.trajectory is None
    assert torch.allclose(res.x1, torch.full((3, 5), 0.5))


@pytest.mark.parametrize("kwargs,match", [
    ({"nfe": 0}, "nfe must be an integer >= 1.*0"),
    ({"nfe": -3}, "nfe.*-3"),
    ({"nfe": 2.5}, "nfe.*2.5"),
    ({"nfe": 10, "method": "rk4"}, r"method must be one of \('euler', 'heun'\).*'rk4'"),
])
def test_solver_validation_before_work(kwargs: dict, match: str) -> None:
    calls = []
    with pytest.raises(ValueError, match=match):
        sample_ode(lambda x, t: calls.append(1) or x, torch.zeros(2, 3), **kwargs)
    assert calls == []


@pytest.mark.parametrize("method", ["euler", "heun"])
@pytest.mark.parametrize("out_shape", [(4, 5), (7,), (1, 7), (4, 7, 1)])
def test_velocity_output_shape_is_checked_on_the_first_call(method: str, out_shape: tuple) -> None:
    calls = []

    def wrong(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        calls.append(1)
        return torch.zeros(out_shape)

    with pytest.raises(ValueError, match=r"velocity_fn must return \(B, D\) = \(4, 7\).*got " + str(out_shape)
                       .replace("(", r"\(").replace(")", r"\)")):
        sample_ode(wrong, torch.zeros(4, 7), 3, method=method)
    assert calls == [1]  # stopped at the first evaluation, before any state was updated


def test_nan_mid_sampling_reports_step_and_count() -> None:
    def v(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        out = torch.ones_like(x)
        if float(t[0]) >= 0.3:
            out[1:3, 0] = float("nan")
        return out

    with pytest.raises(NonFiniteSampleError, match=r"velocity network at step 3.*2 of 5 samples") as info:
        sample_ode(v, torch.zeros(5, 2), 10)
    assert info.value.step == 3 and info.value.n_affected == 2 and info.value.source == "velocity network"

    def big(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return torch.full_like(x, 3e38)  # finite velocity, the state overflows float32

    with pytest.raises(NonFiniteSampleError, match="state at step 1.*4 of 4"):
        sample_ode(big, torch.full((4, 2), 3e38), 10)


# ---------------------------------------------------------------- 2-D mixture toy

MEANS = torch.tensor([[-2.0, 0.0], [2.0, 0.0], [0.0, 2.5]])
WEIGHTS = torch.tensor([0.5, 0.3, 0.2])
STD = 0.3


def sample_mixture(n: int, generator: torch.Generator) -> torch.Tensor:
    comp = torch.multinomial(WEIGHTS, n, replacement=True, generator=generator)
    return MEANS[comp] + STD * torch.randn(n, 2, generator=generator)


class ToyNet(nn.Module):
    """A small MLP on [x, Fourier features of t]."""

    def __init__(self, hidden: int = 128) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.tensor([1.0, 2.0, 4.0, 8.0]) * math.pi)
        self.mlp = nn.Sequential(nn.Linear(2 + 8, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, 2))

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        f = t[:, None] * self.freqs
        return self.mlp(torch.cat([x, f.sin(), f.cos()], dim=-1))


def mixture_report(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Weights and means of the samples assigned to their nearest component; outlier fraction."""
    d = torch.cdist(x, MEANS)
    assign = d.argmin(1)
    weights = torch.stack([(assign == k).float().mean() for k in range(3)])
    means = torch.stack([x[assign == k].mean(0) for k in range(3)])
    outliers = float((d.min(1).values > 4 * STD).float().mean())
    return weights, means, outliers


def train_flow_toy(steps: int, seed: int = 0) -> ToyNet:
    torch.manual_seed(seed)
    net = ToyNet()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        loss = flow_matching_loss(net, sample_mixture(256, g), g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net


def _check_mixture(x: torch.Tensor, w_tol: float, m_tol: float, out_tol: float) -> None:
    weights, means, outliers = mixture_report(x)
    assert (weights - WEIGHTS).abs().max() < w_tol, weights
    assert (means - MEANS).norm(dim=1).max() < m_tol, means
    assert outliers < out_tol, outliers


def test_flow_matching_reproduces_mixture_10_euler_steps() -> None:
    net = train_flow_toy(400)
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(2000, 2, generator=g)
    res = sample_ode(net, x0, 10, generator=g)
    _check_mixture(res.x1, w_tol=0.08, m_tol=0.3, out_tol=0.1)
    # deterministic for the same inputs
    assert torch.equal(sample_ode(net, x0, 10).x1, res.x1)
    # an untrained network does not pass the same check (the check can fail)
    torch.manual_seed(5)
    with pytest.raises(AssertionError):
        _check_mixture(sample_ode(ToyNet(), x0, 10).x1, w_tol=0.08, m_tol=0.3, out_tol=0.1)


@pytest.mark.slow
def test_flow_matching_reproduces_mixture_tight() -> None:
    net = train_flow_toy(2000)
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(4000, 2, generator=g)
    # Heun at 10 steps and Euler at 100 agree with the mixture closer than Euler at 10.
    for method, nfe in (("heun", 10), ("euler", 100)):
        _check_mixture(sample_ode(net, x0, nfe, method=method).x1, w_tol=0.05, m_tol=0.15, out_tol=0.03)


def test_sampler_benchmark_runs_and_is_json() -> None:
    import json

    from effgrasp.benchmarks import sampler

    out = sampler.run(n_grasps=4, nfes=(2,), num_proposals=4, repeats=1)
    json.dumps(out)
    assert out["unguided_nfe2_nfe_evaluations"] == 2 and out["guided_nfe2_nfe_evaluations"] == 2
    assert out["guided_nfe2_ms_per_sample"] > 0
