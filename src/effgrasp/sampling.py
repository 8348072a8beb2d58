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
from .errors import ConfigError, InputError
from .flow import METHODS, GaussianDiffusion, LinearPath, check_ddpm_guidance, sample_ode
from .hand.normalization import denormalize, normalize
from .hand.rotation import matrix_to_rot6d, random_rotation_matrix, rot6d_to_matrix

__all__ = ["GraspSamples", "GraspSampler", "KINDS", "SAMPLER_METHODS", "check_count", "orthonormal_states",
           "sampler_method"]

KINDS = ("flow", "ddpm")
SAMPLER_METHODS = {"flow": METHODS, "ddpm": ("ancestral",)}  # the first is the kind's default
GuidanceFactory = Callable[[Callable[[torch.Tensor], torch.Tensor]], object]


@dataclass
class GraspSamples:
    """Grasps sampled for one object.

    Attributes:
        states: (n, 33) de-normalised canonical-frame states (what grasp files store),
            joints clamped, 6D rotation orthonormal.
        x1: (n, D) final states in the network's space (joints clamped).
        trajectory: (S + 1, n, D) network-space states on the solver's grid, the last
            one before the joint clamp, or None; `GraspSampler.trajectory_states` gives
            the frames to record, which end on `states`.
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


def sampler_method(kind: str, method: str | None, subject: str | None = None) -> str:
    """The method a sampler of `kind` runs: `method`, or the kind's own when None.

    A flow integrates an ODE ("euler" default, or "heun"); a DDPM takes ancestral
    steps ("ancestral", its only method). `method` is refused rather than ignored for a
    DDPM: a user asking for method=heun expects second-order steps, and a grasp file
    that said "heun" (or "euler") would misdescribe how its grasps were drawn.

    Args:
        kind: "flow" or "ddpm".
        method: the requested method, or None for the kind's default.
        subject: how the message names the model (default "a '<kind>' model").

    Returns:
        The method name to record and run.

    Raises:
        ConfigError: an unknown kind, or a method the kind does not have.
    """
    if kind not in KINDS:
        raise ConfigError(f"sampler kind must be one of {KINDS}, got {kind!r}")
    allowed = SAMPLER_METHODS[kind]
    if method is None:
        return allowed[0]
    who = subject or f"a {kind!r} model"
    if kind == "ddpm" and method in METHODS:
        raise ConfigError(f"method={method}: {who} samples by ancestral DDPM steps, not with an ODE solver "
                          f"({', '.join(METHODS)} are the flow model's); leave method unset (method=null) or give "
                          f"method=ancestral")
    if method not in allowed:
        raise ConfigError(f"method must be one of {allowed} for {who}, got {method!r}")
    return method


def check_count(name: str, value: object) -> int:
    """`value` as an int >= 1, else a ConfigError naming the setting (ints only: 2.5 or
    "3" grasps are a mistake, not a request; `int()` would truncate or raise a TypeError)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_guidance_factory(factory: Callable | None, key: str = "guidance") -> None:
    """Build a guidance factory once with a stand-in energy, so that a setting out of range
    (guidance.tau=0), unknown or missing fails before any sampling (the sampler builds it
    again with each object's energy). effgrasp-sample and the training callbacks call it.

    Args:
        factory: what the `guidance` config built (a functools.partial of a guidance), or None.
        key: the config key, for the message.

    Raises:
        ConfigError: not callable, or a bad, unknown or missing guidance setting, as one
            line starting with the key (`guidance.tau must be finite and > 0 ...`).
    """
    if factory is None:
        return
    if not callable(factory):
        raise ConfigError(f"{key}={factory!r}: expected a guidance factory (a config with _partial_: true) or null")
    try:
        factory(lambda x: x.new_zeros(x.shape[:-1]))
    except InputError as exc:  # the guidances' messages start with the argument's name: make it the key
        raise ConfigError(f"{key}.{' '.join(str(exc).split())}") from exc
    except TypeError as exc:  # an unknown or missing argument, e.g. +guidance.foo=1
        raise ConfigError(f"{key}: {' '.join(str(exc).split())}") from exc


def orthonormal_states(states: torch.Tensor) -> torch.Tensor:
    """States (..., 33) with their 6D rotation replaced by the orthonormal one it encodes.

    DESIGN.md's r holds the first two columns of a rotation R; a network output is only
    near that. Gram-Schmidt (`rot6d_to_matrix`, as the hand, the energies and the
    simulators read r) gives the R every reader already uses, so the rewrite changes
    no verdict, only what the file says.
    """
    out = states.clone()
    out[..., 3:9] = matrix_to_rot6d(rot6d_to_matrix(states[..., 3:9]))
    return out


class GraspSampler:
    """Sample hand states for an object with a trained network.

    Args:
        net: object-conditioned network (`encode`, `forward(x, t, context)`).
        lower, upper: (D,) normalisation bounds the network was trained with.
        rotation: "state" (D = 33) or "object" (D = 27, random object rotation per grasp).
        kind: "flow" (velocity network, ODE) or "ddpm" (noise network, ancestral).
        path: flow path (flow kind).
        diffusion: DDPM schedule (ddpm kind).
        nfe: default ODE steps (flow) or respaced steps (ddpm, at most its num_steps); paper: 100.
        method: "euler" (default) or "heun" for a flow; "ancestral" (the only one, the
            default) for a DDPM. See `sampler_method`.
        joint_limits: (J, 2) radians; final joints are clamped into them (None: no clamp).

    Attributes:
        method: the method the sampler runs (what grasp files record).

    Raises:
        ConfigError: a bad kind, rotation, nfe or method, or bounds that do not fit the network.
    """

    def __init__(self, net, lower: torch.Tensor, upper: torch.Tensor, rotation: str = "state", kind: str = "flow",
                 path: LinearPath | None = None, diffusion: GaussianDiffusion | None = None, nfe: int = 100,
                 method: str | None = None, joint_limits: torch.Tensor | None = None) -> None:
        method = sampler_method(kind, method)
        if rotation not in ("state", "object"):
            raise ConfigError(f"rotation must be 'state' or 'object', got {rotation!r}")
        dim = 33 if rotation == "state" else 27
        if net.d_x != dim or lower.shape != (dim,) or upper.shape != (dim,):
            raise ConfigError(f"rotation={rotation!r} needs D = {dim}; the network has D = {net.d_x} and the bounds "
                             f"{tuple(lower.shape)}")
        self.net, self.lower, self.upper = net, lower, upper
        self.rotation, self.kind = rotation, kind
        self.path = path or LinearPath()
        self.diffusion = diffusion or GaussianDiffusion()
        self.nfe, self.method = self._check_nfe(nfe), method
        self.joint_limits = joint_limits

    @property
    def dim(self) -> int:
        return 33 if self.rotation == "state" else 27

    def _check_nfe(self, nfe: object) -> int:
        steps = check_count("nfe", nfe)
        if self.kind == "ddpm" and steps > self.diffusion.num_steps:
            raise ConfigError(f"nfe must be an integer in [1, {self.diffusion.num_steps}] for a DDPM of "
                              f"num_steps={self.diffusion.num_steps} (respaced steps), got {nfe!r}")
        return steps

    def _clamp_fn(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        if self.joint_limits is None:
            return None
        first = 9 if self.rotation == "state" else 3
        lo = normalize(self.joint_limits[:, 0], self.lower[first:], self.upper[first:])
        hi = normalize(self.joint_limits[:, 1], self.lower[first:], self.upper[first:])

        def clamp(x: torch.Tensor) -> torch.Tensor:
            # Final projection: joints into their limits (the network may overshoot them).
            x = x.clone()
            x[..., first:] = torch.maximum(torch.minimum(x[..., first:], hi.to(x)), lo.to(x))
            return x

        return clamp

    def _states(self, x: torch.Tensor, rot: torch.Tensor | None) -> torch.Tensor:
        """Network-space states (n, ..., D) -> (n, ..., 33) saved states: de-normalised, in
        the object's frame, with an orthonormal 6D rotation (both kinds, both rotation modes)."""
        raw = denormalize(x, self.lower.to(x.device), self.upper.to(x.device))
        return orthonormal_states(to_canonical_states(raw, self.rotation, rot))

    @torch.no_grad()
    def sample(self, points: torch.Tensor, normals: torch.Tensor | None, n: int,
               guidance: GuidanceFactory | None = None, hand=None, obj=None, energy: PhysicsEnergy | None = None,
               generator: torch.Generator | None = None, nfe: int | None = None, method: str | None = None,
               return_trajectory: bool = False) -> GraspSamples:
        """Sample n grasps for one object.

        Args:
            points: (P, 3) object points (object frame, metres); any float dtype, cast
                to the network's.
            normals: (P, 3) normals or None (cast like the points).
            n: number of grasps, an integer >= 1.
            guidance: factory `energy_fn -> guidance` (e.g. a partial of
                `EnergyFieldGuidance` or `GradientGuidance`); None samples unguided.
            hand, obj, energy: the hand model, object model and energy for guidance.
            generator: randomness (noise, rotations, proposals) for reproducible samples.
            nfe, method: override the defaults (checked as in the constructor).
            return_trajectory: keep the states of every step (for rerun).

        Returns:
            GraspSamples.

        Raises:
            ConfigError: n or nfe not an integer >= 1, a method the kind does not have, or
                a guidance a DDPM cannot follow.
            ValueError: a guidance without hand/obj, points or normals not (P, 3).
        """
        n = check_count("n (grasps)", n)
        if points.dim() != 2 or points.shape[-1] != 3:
            raise ValueError(f"points must be (P, 3), got {tuple(points.shape)}")
        if normals is not None and normals.shape != points.shape:
            raise ValueError(f"normals must be (P, 3) like the points = {tuple(points.shape)}, "
                             f"got {tuple(normals.shape)}")
        if guidance is not None and (hand is None or obj is None):
            raise ValueError("guided sampling needs the hand and the object model (hand=..., obj=...)")
        steps = self.nfe if nfe is None else self._check_nfe(nfe)
        method = self.method if method is None else sampler_method(self.kind, method)
        if self.kind == "ddpm":
            check_ddpm_guidance(guidance)  # before the encoder runs (GaussianDiffusion.sample checks it too)
        weight = next(self.net.parameters())
        # The encoder's linear layers need inputs of their own dtype (a float64 cloud from
        # numpy / trimesh would stop at the first matmul).
        device, dtype = weight.device, weight.dtype
        points = points.to(device=device, dtype=dtype)
        normals = normals.to(device=device, dtype=dtype) if normals is not None else None
        start = time.perf_counter()
        rot = None
        if self.rotation == "object":
            # DGA's protocol: every sample sees the object under its own random rotation.
            rot = random_rotation_matrix(n, generator=_cpu(generator), dtype=dtype).to(device)
            pts = torch.einsum("nij,pj->npi", rot, points)
            nrm = torch.einsum("nij,pj->npi", rot, normals) if normals is not None else None
            context = self.net.encode(pts, nrm)
        else:
            context = self.net.encode(points.unsqueeze(0), normals.unsqueeze(0) if normals is not None else None)
        x_init = torch.randn(n, self.dim, generator=generator, device=device, dtype=dtype)
        guide = None
        if guidance is not None:
            energy_fn = SamplerSpaceEnergy(hand, obj, energy or PhysicsEnergy(), self.lower.to(device),
                                           self.upper.to(device), self.rotation, rot)
            guide = guidance(energy_fn)
        if self.kind == "flow":
            res = sample_ode(self.net.bind(context), x_init, steps, method=method, guidance=guide,
                             generator=generator, return_trajectory=return_trajectory, final_transform=self._clamp_fn())
            x1, traj = res.x1, res.trajectory
        else:
            res = self.diffusion.sample(self.net.bind(context), x_init, steps=steps, guidance=guide,
                                        generator=generator, return_trajectory=return_trajectory,
                                        final_transform=self._clamp_fn())
            x1, traj = res.x0, res.trajectory
        states = self._states(x1, rot)
        return GraspSamples(states=states, x1=x1, trajectory=traj, object_rotation=rot,
                            nfe_evaluations=res.nfe_evaluations, guidance_stats=res.guidance_stats,
                            seconds=time.perf_counter() - start)

    def trajectory_states(self, samples: GraspSamples) -> torch.Tensor:
        """(S + 1, n, 33) canonical de-normalised states along the trajectory (for rerun).

        Every frame is converted as the final states are (orthonormal 6D rotation); the
        last frame is exactly `samples.states`, the saved grasps (after the final joint
        clamp, which the solver's own last state precedes), so a recording, and the
        energies computed along it, end on the grasp that was written and evaluated.

        Raises:
            ValueError: the samples were drawn without return_trajectory=True.
        """
        if samples.trajectory is None:
            raise ValueError("the samples were drawn without return_trajectory=True")
        traj = samples.trajectory
        if self.rotation == "object":
            frames = self._states(traj.transpose(0, 1), samples.object_rotation).transpose(0, 1)
        else:
            frames = self._states(traj, None)
        frames[-1] = samples.states.to(frames)
        return frames


def _cpu(generator: torch.Generator | None) -> torch.Generator | None:
    """Rotations are drawn on the CPU; a CUDA generator seeds a CPU one from its state."""
    if generator is None or generator.device.type == "cpu":
        return generator
    return torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device)))
