"""Lightning callbacks: guided sampling, simulation evaluation, rerun trajectories."""

from .guided_sampling import GuidedSamplingCallback
from .rerun_trajectory import RerunTrajectoryCallback
from .sim_eval import SimulationEvalCallback

__all__ = ["GuidedSamplingCallback", "RerunTrajectoryCallback", "SimulationEvalCallback"]
