"""The hand's multibody as pybullet numbers it: joint and link indices, the kinematic tree.

pybullet numbers a URDF's joints (and the link each one moves) in URDF order, not in the
state's MJCF order, and says what a joint is only through the positional tuple of
`getJointInfo`. `HandTree` reads that once per world and answers the questions
`SimWorld` asks: which pybullet joint drives each state column, which link is each of
`HandURDF.link_names`, which finger a link belongs to, and, for the "depth" squeeze,
the revolute Jacobian of a point on a link.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from effgrasp.sim.grip import finger_of_link
from effgrasp.sim.urdf import HandURDF

__all__ = ["HandTree"]


@dataclass(frozen=True)
class HandTree:
    """The loaded hand's joint and link indices and its kinematic tree.

    A pybullet link index is also the index of the joint that moves that link.

    Attributes:
        joint_indices: pybullet joint index of each state column (`urdf.joint_names` order).
        link_indices: pybullet link index of each of `urdf.link_names`.
        parent: link index -> parent link index (-1: the base).
        axis: link index -> its joint's axis in the link frame.
        joint_of_link: link index -> state column of its joint (the 24 revolute joints).
        finger_of_link: link index -> finger ("FF" ... "TH"; the palm and wrist: none).
    """

    joint_indices: list[int]
    link_indices: list[int]
    parent: dict[int, int]
    axis: dict[int, np.ndarray]
    joint_of_link: dict[int, int]
    finger_of_link: dict[int, str]

    @classmethod
    def read(cls, client: Any, pb: Any, hand: int, urdf: HandURDF) -> HandTree:
        """The tree of body `hand`, loaded from `urdf`.

        Args:
            client: a `BoundClient` (or anything with pybullet's functions bound to the client).
            pb: the pybullet module.
            hand: the hand's body id.
            urdf: the URDF it was loaded from.

        Raises:
            RuntimeError: a joint of `urdf.joint_names` is not a revolute joint of the body.
        """
        joint_index, link_index, parent, axis = {}, {}, {}, {}
        for j in range(client.getNumJoints(hand)):
            info = client.getJointInfo(hand, j)
            link_index[info[12].decode()] = j
            parent[j] = int(info[16])
            axis[j] = np.asarray(info[13], dtype=np.float64)
            if info[2] == pb.JOINT_REVOLUTE:
                joint_index[info[1].decode()] = j
        missing = [n for n in urdf.joint_names if n not in joint_index]
        if missing:
            raise RuntimeError(
                f"{urdf.path}: joints {missing} are missing from the URDF"
            )
        joint_indices = [joint_index[n] for n in urdf.joint_names]
        return cls(
            joint_indices=joint_indices,
            link_indices=[link_index[n] for n in urdf.link_names],
            parent=parent,
            axis=axis,
            joint_of_link={j: k for k, j in enumerate(joint_indices)},
            finger_of_link={
                j: finger for name, j in link_index.items() if (finger := finger_of_link(name)) is not None
            },
        )

    def world_axes(self, client: Any, hand: int) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
        """Every joint's origin and axis in the world at the hand's current pose.

        Returns:
            (origins, axes): link index -> (3,) point on the joint axis / (3,) unit axis.
        """
        all_links = list(range(client.getNumJoints(hand)))
        states = client.getLinkStates(hand, all_links, computeForwardKinematics=True)
        origins = {j: np.asarray(states[j][4]) for j in all_links}
        axes = {
            j: np.asarray(client.getMatrixFromQuaternion(states[j][5])).reshape(3, 3)
            @ self.axis[j]
            for j in all_links
        }
        return origins, axes

    def point_jacobian(self, link: int, p_world: np.ndarray, origins: dict[int, np.ndarray],
                       axes: dict[int, np.ndarray], columns: dict[int, Any] | set[int], n: int) -> np.ndarray:
        """(3, n) analytic revolute Jacobian of point `p_world` on `link` in the state columns `columns`.

        Column k (a joint on the link's chain, axis a_k through o_k) is a_k x (p - o_k);
        the columns of the other joints, and of the joints not in `columns`, are zero.

        Args:
            link: pybullet link index of the link the point is on.
            p_world: (3,) the point, world frame.
            origins, axes: `world_axes(...)`.
            columns: the state columns that may move the point (e.g. the finger joints').
            n: number of state columns (24).
        """
        row = np.zeros((3, n))
        j = link
        while j >= 0:
            col = self.joint_of_link.get(j)
            if col is not None and col in columns:
                row[:, col] = np.cross(axes[j], p_world - origins[j])
            j = self.parent[j]
        return row
