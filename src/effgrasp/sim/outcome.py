"""What one grasp test measured: the result every engine's `run_grasp` returns.

Both worlds (pybullet's `SimWorld`, MuJoCo's `MujocoWorld`) return a `GraspOutcome`;
`effgrasp.sim.engines.verdict` turns it into the per-grasp fields of the results.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GraspOutcome"]


@dataclass
class GraspOutcome:
    """What one grasp test measured.

    Attributes:
        displacement: direction name -> displacement of the object's CoM during that
            direction, metres (NaN if the simulation failed before it).
        passed: direction name -> displacement < max_displacement.
        settle_displacement: CoM displacement during squeeze + settle, metres.
        link_frames: (L, 4, 4) world frames of the hand links at the grasp pose (before
            simulation), in `SimWorld.link_names` order.
        error: None, or why the simulation failed (NaN, explosion, exception).
    """

    displacement: dict[str, float]
    passed: dict[str, bool]
    settle_displacement: float
    link_frames: np.ndarray
    error: str | None = None
