"""Sampling grasps for one object from a trained network: the wiring DESIGN.md asks for.

`GraspSampler` joins a network (`effgrasp.nets.ObjectConditionedNet`), its state bounds
and rotation mode, and a flow (`effgrasp.flow.sample_ode`) or diffusion
(`effgrasp.flow.GaussianDiffusion`) sampler; with a guidance factory it builds the
physics energy in the sampler's space (`effgrasp.energy.SamplerSpaceEnergy`) for that
object and passes the guidance to the solver. Nothing here imports Lightning: the
LightningModules, the CLIs and the callbacks all call this.
"""

from __future__ import annotations

import numbers
import time
from dataclasses import dataclass, field
from typing import Callable

import torch

from .energy import PhysicsEnergy, SamplerSpaceEnergy, to_canonical_states
from .errors import ConfigError
from .flow import METHODS, GaussianDiffusion, LinearPath, sample_ode
from .hand.normalization import denormalize, normalize
from .hand.rotation import random_rotation_matrix

__all__ = ["GraspSamples", "GraspSampler", "KINDS"]

KINDS = ("flow", "ddpm")
GuidanceFactory = Callable[[Callable[[torch.Tensor], torch.Tensor]], object]


@dataclass
class GraspSamples:
    """Grasps sampled for one object.

    Attributes:
        states: (n, 33) de-normalised canonical-frame states (what grasp files store).
        x1: (n, D) final states in the network's space.
        trajectory: (S + 1, n, D) network-space states on the solver's grid, or None.
        object_rotation: (n, 3, 3) random object rotations (rotation: object), or None.
        nfe_evaluations: network evaluations spent.
        guidance_stats: per guided evaluation, the guidance's statistics.
        seconds: wall time of the sampling.
    """

    states: torch.Tensor
    x1: torch.Tensor
    trajectory: torch.Tensor | None
    object_rotation: torch.Tensor | None
    nfe_evaluations: int
    guidance_stats: list[dict] = field(default_factory=list)
    seconds: float = 0.0


class GraspSampler:
    """Sample hand states for an object with a trained network.

    Args:
        net: object-conditioned network (`encode`, `forward(x, t, context)`).
        lower, upper: (D,) normalisation bounds the network was trained with.
        rotation: "state" (D = 33) or "object" (D = 27, random object rotation per grasp).
        kind: "flow" (velocity network, ODE) or "ddpm" (noise network, ancestral).
        path: flow path (flow kind).
        diffusion: DDPM schedule (ddpm kind).
        nfe: default ODE steps (flow) or respaced steps (ddpm); paper: 100.
        method: ODE solver, "euler" or "heun" (flow).
        joint_limits: (J, 2) radians; final joints are clamped into them (None: no clamp).
    """

    def __init__(self, net, lower: torch.Tensor, upper: torch.Tensor, rotation: str = "state", kind: str = "flow",
                 path: LinearPath | None = None, diffusion: GaussianDiffusion | None = None, nfe: int = 100,
                 method: str = "euler", joint_limits: torch.Tensor | None = None) -> None:
        if kind not in KINDS:
            raise ConfigError(f"sampler kind must be one of {KINDS}, got {kind!r}")
        if rotation not in ("state", "object"):
            raise ConfigError(f"rotation must be 'state' or 'object', got {rotation!r}")
        if isinstance(nfe, bool) or not isinstance(nfe, numbers.Real) or int(nfe) != nfe or nfe < 1:
            raise ConfigError(f"nfe must be an integer >= 1, got {nfe!r}")
        if kind == "flow" and method not in METHODS:
            raise ConfigError(f"method must be one of {METHODS} for a flow model, got {method!r}")
        dim = 33 if rotation == "state" else 27
        if net.d_x != dim or lower.shape != (dim,) or upper.shape != (dim,):
            raise ConfigError(f"rotation={rotation!r} needs D = {dim}; the network has D = {net.d_x} and the bounds "
                             f"{tuple(lower.shape)}")
        self.net, self.lower, self.upper = net, lower, upper
        self.rotation, self.kind = rotation, kind
        self.path = path or LinearPath()
        self.diffusion = diffusion or GaussianDiffusion()
        self.nfe, self.method = int(nfe), method
        self.joint_limits = joint_limits

    @property
    def dim(self) -> int:
        return 33 if self.rotation == "state" else 27

    def _clamp_fn(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        if self.joint_limits is None:
            return None
        first = 9 if self.rotation == "state" else 3
        lo = normalize(self.joint_limits[:, 0], self.lower[first:], self.upper[first:])
        hi = normalize(self.joint_limits[:, 1], self.lower[first:], self.upper[first:])

        def clamp(x: torch.Tensor) -> torch.Tensor:
            # Final projection: joints into their limits (the network may overshoot them).
            x = x.clone()
            x[..., first:] = torch.maximum(torch.minimum(x[..., first:], hi.to(x.device)), lo.to(x.device))
            return x

        return clamp

    @torch.no_grad()
    def sample(self, points: torch.Tensor, normals: torch.Tensor | None, n: int,
               guidance: GuidanceFactory | None = None, hand=None, obj=None, energy: PhysicsEnergy | None = None,
               generator: torch.Generator | None = None, nfe: int | None = None, method: str | None = None,
               return_trajectory: bool = False) -> GraspSamples:
        """Sample n grasps for one object.

        Args:
            points: (P, 3) object points (object frame, metres).
            normals: (P, 3) normals or None.
            n: number of grasps.
            guidance: factory `energy_fn -> guidance` (e.g. a partial of
                `EnergyFieldGuidance` or `GradientGuidance`); None samples unguided.
            hand, obj, energy: the hand model, object model and energy for guidance.
            generator: randomness (noise, rotations, proposals) for reproducible samples.
            nfe, method: override the defaults.
            return_trajectory: keep the states of every step (for rerun).

        Returns:
            GraspSamples.

        Raises:
            ValueError: bad n / nfe, a guidance without hand/obj, points not (P, 3).
        """
        if int(n) < 1:
            raise ConfigError(f"n (grasps) must be >= 1, got {n}")
        if points.dim() != 2 or points.shape[-1] != 3:
            raise ValueError(f"points must be (P, 3), got {tuple(points.shape)}")
        if guidance is not None and (hand is None or obj is None):
            raise ValueError("guided sampling needs the hand and the object model (hand=..., obj=...)")
        steps = int(nfe if nfe is not None else self.nfe)
        if steps < 1:
            raise ConfigError(f"nfe must be >= 1, got {steps}")
        device = next(self.net.parameters()).device
        points = points.to(device)
        normals = normals.to(device) if normals is not None else None
        start = time.perf_counter()
        rot = None
        if self.rotation == "object":
            # DGA's protocol: every sample sees the object under its own random rotation.
            rot = random_rotation_matrix(n, generator=_cpu(generator)).to(device)
            pts = torch.einsum("nij,pj->npi", rot, points)
            nrm = torch.einsum("nij,pj->npi", rot, normals) if normals is not None else None
            context = self.net.encode(pts, nrm)
        else:
            context = self.net.encode(points.unsqueeze(0), normals.unsqueeze(0) if normals is not None else None)
        x_init = torch.randn(n, self.dim, generator=generator, device=device)
        guide = None
        if guidance is not None:
            energy_fn = SamplerSpaceEnergy(hand, obj, energy or PhysicsEnergy(), self.lower.to(device),
                                           self.upper.to(device), self.rotation, rot)
            guide = guidance(energy_fn)
        if self.kind == "flow":
            res = sample_ode(self.net.bind(context), x_init, steps, method=method or self.method, guidance=guide,
                             generator=generator, return_trajectory=return_trajectory, final_transform=self._clamp_fn())
            x1, traj = res.x1, res.trajectory
        else:
            res = self.diffusion.sample(self.net.bind(context), x_init, steps=steps, guidance=guide,
                                        generator=generator, return_trajectory=return_trajectory,
                                        final_transform=self._clamp_fn())
            x1, traj = res.x0, res.trajectory
        raw = denormalize(x1, self.lower.to(device), self.upper.to(device))
        states = to_canonical_states(raw, self.rotation, rot)
        return GraspSamples(states=states, x1=x1, trajectory=traj, object_rotation=rot,
                            nfe_evaluations=res.nfe_evaluations, guidance_stats=res.guidance_stats,
                            seconds=time.perf_counter() - start)

    def trajectory_states(self, samples: GraspSamples) -> torch.Tensor:
        """(S + 1, n, 33) canonical de-normalised states along the trajectory (for rerun)."""
        if samples.trajectory is None:
            raise ValueError("the samples were drawn without return_trajectory=True")
        traj = samples.trajectory
        raw = denormalize(traj, self.lower.to(traj.device), self.upper.to(traj.device))
        if self.rotation == "object":
            flat = to_canonical_states(raw.transpose(0, 1), "object", samples.object_rotation)
            return flat.transpose(0, 1)
        return raw


def _cpu(generator: torch.Generator | None) -> torch.Generator | None:
    """Rotations are drawn on the CPU; a CUDA generator seeds a CPU one from its state."""
    if generator is None or generator.device.type == "cpu":
        return generator
    return torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device)))
