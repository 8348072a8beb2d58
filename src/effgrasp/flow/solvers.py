"""ODE samplers for the flow (paper Eq. 1), with optional guidance (Eq. 6).

Uniform time grid t_i = i / N, i = 0..N, from noise (t = 0) to data (t = 1).
- Euler: x_{i+1} = x_i + dt v_hat(x_i, t_i); N network evaluations.
- Heun (explicit trapezoid): predictor x' = x_i + dt v_hat(x_i, t_i), corrector
  x_{i+1} = x_i + dt (v_hat(x_i, t_i) + v_hat(x', t_{i+1})) / 2; 2N evaluations (the
  last one at t = 1).
Guidance is applied at every evaluation: v_hat = v + s g_t (Eq. 6), s = guidance.scale.

Sampling runs without autograd, except the network call of a guidance with
`needs_model_grad` (gradient guidance through the model). Values are checked after
every evaluation: a NaN / inf from the network, the guidance or the state raises
`NonFiniteSampleError` with the step index and the number of affected samples.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from ..errors import ConfigError
from .errors import NonFiniteSampleError
from .guidance import Guidance

__all__ = ["METHODS", "ODEResult", "check_finite", "check_output_shape", "sample_ode"]

METHODS = ("euler", "heun")
VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class ODEResult:
    """Result of `sample_ode`.

    Attributes:
        x1: (B, D) final states (after `final_transform`, if any).
        trajectory: (N + 1, B, D) states on the time grid (x0 first, x1 before
            `final_transform` last), or None when not asked for.
        times: (N + 1,) the time grid.
        nfe_evaluations: network evaluations done.
        guidance_stats: one dict per guided evaluation: {"step", "t", "scale", and the
            guidance's own stats as floats}; empty without guidance.
    """

    x1: torch.Tensor
    trajectory: torch.Tensor | None
    times: torch.Tensor
    nfe_evaluations: int
    guidance_stats: list[dict[str, float]] = field(default_factory=list)


def check_finite(x: torch.Tensor, step: int, t: float, source: str, detail: str = "") -> None:
    """Raise `NonFiniteSampleError` if any entry of x (B, ...) is NaN or inf."""
    bad = ~torch.isfinite(x).reshape(x.shape[0], -1).all(dim=1)
    n_bad = int(bad.sum())
    if n_bad:
        raise NonFiniteSampleError(step, n_bad, x.shape[0], source, t, detail)


def check_output_shape(out: torch.Tensor, x: torch.Tensor, name: str) -> None:
    """Raise ValueError unless a model's output `out` is shaped like its input x (B, D).

    Without it a (B, 5) output for (B, D) input ends in a bare broadcasting error, and
    a (D,) or (1, D) one broadcasts silently into every sample's update.
    """
    if tuple(out.shape) != tuple(x.shape):
        raise ValueError(f"{name} must return (B, D) = {tuple(x.shape)}, the shape of its input x, "
                         f"got {tuple(out.shape)}")


def _validate(x0: torch.Tensor, nfe: int, method: str) -> None:
    if isinstance(nfe, bool) or not isinstance(nfe, numbers.Integral) or nfe < 1:
        raise ConfigError(f"nfe must be an integer >= 1 (steps on the [0, 1] grid), got {nfe!r}")
    if method not in METHODS:
        raise ConfigError(f"method must be one of {METHODS}, got {method!r}")
    if x0.dim() != 2:
        raise ValueError(f"x0 must be (B, D), got {tuple(x0.shape)}")


def sample_ode(
    velocity_fn: VelocityFn,
    x0: torch.Tensor,
    nfe: int,
    method: str = "euler",
    guidance: Guidance | None = None,
    generator: torch.Generator | None = None,
    return_trajectory: bool = False,
    final_transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> ODEResult:
    """Integrate dx/dt = v(x, t) (+ s g_t) from t = 0 to 1.

    Args:
        velocity_fn: `(x (B, D), t (B,)) -> (B, D)`, e.g. `ObjectConditionedNet.bind(ctx)`.
        x0: (B, D) initial noise (draw it with the same generator for reproducibility).
        nfe: N, steps of the uniform grid (= network evaluations for Euler, 2N for Heun).
        method: "euler" (default) or "heun".
        guidance: `EnergyFieldGuidance`, `GradientGuidance` or anything with the
            `Guidance` interface; None samples the plain flow.
        generator: randomness for the guidance's proposals; same generator state ->
            same samples.
        return_trajectory: also return the (N + 1, B, D) states.
        final_transform: applied to the final states (e.g. joint clamping by the
            caller's hand model), not to the trajectory.

    Returns:
        `ODEResult`.

    Raises:
        ConfigError: nfe not an integer >= 1 or an unknown method (before any evaluation).
        ValueError: x0 not (B, D) (before any evaluation), or the first velocity_fn
            output not shaped (B, D) like its input.
        NonFiniteSampleError: NaN / inf produced during sampling.
    """
    _validate(x0, nfe, method)
    nfe = int(nfe)
    b = x0.shape[0]
    times = torch.linspace(0.0, 1.0, nfe + 1, dtype=torch.float64)
    n_eval = 0
    stats: list[dict[str, float]] = []
    pending: list[tuple[int, float, dict[str, torch.Tensor]]] = []

    def velocity(x: torch.Tensor, t_val: float, step: int) -> torch.Tensor:
        nonlocal n_eval
        t = torch.full((b,), t_val, dtype=x.dtype, device=x.device)
        if guidance is not None and guidance.needs_model_grad:
            with torch.enable_grad():
                x_req = x.detach().requires_grad_(True)
                v = velocity_fn(x_req, t)
                n_eval += 1
                if n_eval == 1:
                    check_output_shape(v, x, "velocity_fn")
                check_finite(v.detach(), step, t_val, "velocity network")
                res = guidance(x_req, v, t, generator)
            v = v.detach()
        else:
            v = velocity_fn(x, t)
            n_eval += 1
            if n_eval == 1:  # a well-formed function keeps its shape: one check is enough
                check_output_shape(v, x, "velocity_fn")
            check_finite(v, step, t_val, "velocity network")
            if guidance is None:
                return v
            res = guidance(x, v, t, generator)
        g = res.g.detach()
        bad = res.stats.get("n_nonfinite_energy")
        check_finite(g, step, t_val, "guidance",
                     "" if bad is None else f"{int(bad)} samples had non-finite proposal energies")
        pending.append((step, t_val, res.stats))
        return v + guidance.scale * g  # Eq. 6

    traj = [x0] if return_trajectory else None
    x = x0
    with torch.no_grad():
        for i in range(nfe):
            t0, t1 = float(times[i]), float(times[i + 1])
            dt = t1 - t0
            v0 = velocity(x, t0, i)
            if method == "euler":
                x_next = x + dt * v0
            else:
                x_pred = x + dt * v0
                check_finite(x_pred, i, t1, "state")
                x_next = x + 0.5 * dt * (v0 + velocity(x_pred, t1, i))
            check_finite(x_next, i, t1, "state")
            x = x_next
            if traj is not None:
                traj.append(x)
        x_final = final_transform(x) if final_transform is not None else x
    for step, t_val, s in pending:
        stats.append({"step": step, "t": t_val, "scale": guidance.scale,
                      **{k: float(v) for k, v in s.items()}})
    return ODEResult(
        x1=x_final,
        trajectory=torch.stack(traj) if traj is not None else None,
        times=times.to(x0.dtype),
        nfe_evaluations=n_eval,
        guidance_stats=stats,
    )
