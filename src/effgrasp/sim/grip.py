"""The grip's joint targets, the part both engines share (`SimProtocol.grip`).

Each engine finds the hand points near the object its own way (pybullet's closest
points, MuJoCo's geom distances) and hands them here, so both turn the same contacts
into the same targets:

- "torque" (the bounded grip): `closing_targets`, every finger with a point within
  `squeeze_distance` of the object closes `grip_angle` past its pose along `grip_closing`;
- "depth" (the old squeeze): `squeeze_step`, one damped-least-squares step in the finger
  joints that pushes every near point `squeeze_depth` inward.

`FINGER_PREFIXES`, `finger_columns` and `finger_of_link` say which finger a joint or a
link belongs to (the palm and the wrist belong to none).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from effgrasp.sim.protocol import SimProtocol

__all__ = ["FINGER_PREFIXES", "closing_targets", "finger_columns", "finger_of_link", "squeeze_step"]

#: The fingers, as the joint names start (FFJ3, ..., THJ0) and the link names, upper-cased.
FINGER_PREFIXES = ("FF", "MF", "RF", "LF", "TH")

#: Damping of the squeeze's least-squares step, m^2: keeps the step small where the
#: Jacobian is near-singular.
SQUEEZE_DAMPING = 1e-4


def finger_columns(joint_names: Sequence[str]) -> dict[int, str]:
    """State column of each finger joint -> its finger ("FF" ... "TH"); the wrist's are left out.

    Args:
        joint_names: the 24 joint names in state order (WRJ1, WRJ0, FFJ3, ...).
    """
    return {k: n[:2] for k, n in enumerate(joint_names) if n.startswith(FINGER_PREFIXES)}


def finger_of_link(name: str) -> str | None:
    """The finger ("FF" ... "TH") of a hand link or body name ("ffdistal"), None for the palm and wrist."""
    finger = name[:2].upper()
    return finger if finger in FINGER_PREFIXES else None


def closing_targets(q: np.ndarray, touching: set[str], finger_of_col: dict[int, str], protocol: SimProtocol,
                    lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The bounded grip's joint targets: the touching fingers close, the other joints hold q.

    Args:
        q: (24,) the grasp's joint angles, rad.
        touching: the fingers with a point within `squeeze_distance` of the object.
        finger_of_col: `finger_columns(joint_names)`.
        protocol: `grip_angle` and `grip_closing` (+1, -1, 0 per joint).
        lower, upper: (24,) joint limits, rad.

    Returns:
        (24,) targets, `grip_angle` past q along `grip_closing` in the touching fingers'
        joints, clipped to the limits.
    """
    closing = np.asarray(protocol.grip_closing, dtype=np.float64)
    dq = np.zeros_like(q)
    for k, finger in finger_of_col.items():
        if finger in touching:
            dq[k] = protocol.grip_angle * closing[k]
    return np.clip(q + dq, lower, upper)


def squeeze_step(q: np.ndarray, rows: list[np.ndarray], pushes: list[np.ndarray], protocol: SimProtocol,
                 lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The "depth" squeeze's joint targets: one damped-least-squares step toward the pushes.

    Args:
        q: (24,) the grasp's joint angles, rad.
        rows: per near point, its (3, 24) Jacobian in the finger joints (zero elsewhere).
        pushes: per near point, its (3,) push, `squeeze_depth` along the inward normal, m.
        protocol: `squeeze_max_angle`, the cap on each joint's offset.
        lower, upper: (24,) joint limits, rad.

    Returns:
        (24,) targets clipped to the limits; a copy of q when there is no point.
    """
    if not rows:
        return q.copy()
    jac = np.concatenate(rows)  # (3K, 24)
    push = np.concatenate(pushes)  # (3K,)
    dq = jac.T @ np.linalg.solve(jac @ jac.T + SQUEEZE_DAMPING * np.eye(len(push)), push)
    dq = np.clip(dq, -protocol.squeeze_max_angle, protocol.squeeze_max_angle)
    return np.clip(q + dq, lower, upper)
