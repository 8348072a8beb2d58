"""Flow matching: linear path, ODE solvers, energy-field guidance; plus the DDPM baseline."""

from .diffusion import (
    LOSS_TYPES,
    DiffusionResult,
    GaussianDiffusion,
    check_ddpm_guidance,
    respaced_timesteps,
)
from .errors import NonFiniteSampleError
from .gradient import GradientGuidance
from .guidance import (
    SCHEDULES,
    EnergyFieldGuidance,
    Guidance,
    GuidanceResult,
    boltzmann_ratio,
)
from .path import LinearPath, PathSample, flow_matching_loss
from .solvers import METHODS, ODEResult, sample_ode

__all__ = [
    "LOSS_TYPES",
    "METHODS",
    "SCHEDULES",
    "DiffusionResult",
    "EnergyFieldGuidance",
    "GaussianDiffusion",
    "GradientGuidance",
    "Guidance",
    "GuidanceResult",
    "LinearPath",
    "NonFiniteSampleError",
    "ODEResult",
    "PathSample",
    "boltzmann_ratio",
    "check_ddpm_guidance",
    "flow_matching_loss",
    "respaced_timesteps",
    "sample_ode",
]
