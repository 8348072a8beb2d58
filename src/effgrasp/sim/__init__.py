"""pybullet grasp test (Suc.6 / Suc.1), penetration depth (Pen) and diversity (Div).

`evaluate(grasps)` runs DGA's protocol (`SimProtocol`) on every grasp of a grasp file;
`effgrasp-eval GRASPS.pt --out metrics.json` is the same from the shell.
"""

from effgrasp.sim.evaluate import (
    GraspEvaluator,
    SimulationWorkerError,
    default_workers,
    evaluate,
    iter_rows,
    write_json,
)
from effgrasp.sim.metrics import aggregate, diversity
from effgrasp.sim.protocol import DIRECTIONS, SimProtocol

__all__ = [
    "DIRECTIONS",
    "GraspEvaluator",
    "SimProtocol",
    "SimulationWorkerError",
    "aggregate",
    "default_workers",
    "diversity",
    "evaluate",
    "iter_rows",
    "write_json",
]
