"""Lightning callbacks: guided sampling, simulation evaluation, rerun trajectories, checkpoints."""

from .checkpoint import ModelCheckpoint
from .guided_sampling import GuidedSamplingCallback
from .rerun_trajectory import RerunTrajectoryCallback
from .sim_eval import SimulationEvalCallback

__all__ = ["GuidedSamplingCallback", "ModelCheckpoint", "RerunTrajectoryCallback", "SimulationEvalCallback"]
