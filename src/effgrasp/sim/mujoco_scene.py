"""A compiled MuJoCo grasp-test scene: the hand and one object, with the joint drives set.

`MujocoWorld` compiles one `MujocoScene` per registered object (once per worker) from
the MJCF of effgrasp.sim.mujoco_mjcf, then resets and steps its MjData per grasp. The
scene finds the addresses the test reads and writes (the object's free joint, the hand's
joints, actuators, links and geoms) and sets each joint's position drive from its torque
limit (`torque_limits`): kp = limit / `saturation_angle`, critically damped by default.
"""

from __future__ import annotations

import numpy as np

from effgrasp.sim.grip import finger_of_link
from effgrasp.sim.mujoco_settings import MujocoSettings
from effgrasp.sim.object_body import ObjectBody
from effgrasp.sim.protocol import SimProtocol

__all__ = ["MujocoScene", "torque_limits"]


def torque_limits(protocol: SimProtocol) -> np.ndarray:
    """(24,) the torque cap of each joint, N m, as the pybullet grip applies it.

    Args:
        protocol: `SimProtocol.torque_limits()`; a protocol object without that method
            (written before the bounded grip) caps every joint at `joint_max_force`.
    """
    if hasattr(protocol, "torque_limits"):
        return np.asarray(protocol.torque_limits(), dtype=np.float64)
    return np.full(24, float(protocol.joint_max_force))  # a protocol without the bounded grip


class MujocoScene:
    """One compiled MjModel (hand + one object) and its MjData.

    Args:
        xml: `scene_mjcf(...)` of the hand and the object.
        body: the object's mass properties (kept as `mass`, `inertia`, `center`, `radius`).
        protocol: the torque limits of the drives.
        settings: the drives' saturation angle and damping.
        joint_names: the 24 hand joints in state order.
        link_names: the hand links in `MujocoWorld.link_names` order.

    Attributes:
        model, data: the MjModel and its MjData.
        obj_body, obj_qpos, obj_dof: the object's body id and its free joint's qpos / dof address.
        hand_qpos, hand_dof, act: (24,) qpos address, dof address and actuator of each joint.
        link_bodies: (L,) body id of each link.
        hand_geoms, obj_geoms: geom ids of the hand and of the object's parts.
        mocap: mocap index of the hand root.
        finger_of_geom: hand geom -> finger ("FF" ... "TH"; palm and wrist geoms: none).
    """

    def __init__(self, xml: str, body: ObjectBody, protocol: SimProtocol, settings: MujocoSettings,
                 joint_names: tuple[str, ...], link_names: tuple[str, ...]) -> None:
        import mujoco

        self.model = mujoco.MjModel.from_xml_string(xml)
        m = self.model
        self.data = mujoco.MjData(m)
        self.mass, self.center, self.radius = body.mass, body.center, body.radius
        self.obj_body = m.body("object").id
        jnt = m.joint("object_free").id
        self.obj_qpos = int(m.jnt_qposadr[jnt])
        self.obj_dof = int(m.jnt_dofadr[jnt])
        self.inertia = body.inertia
        self.hand_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in joint_names])
        self.hand_dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in joint_names])
        self.act = np.array([m.actuator("a_" + n).id for n in joint_names])
        # Position drives (see effgrasp.sim.mujoco_world, "Joint drives"): saturate at the
        # torque limit once `saturation_angle` short of the target, critically damped.
        limits = torque_limits(protocol)
        kp = limits / settings.saturation_angle
        if settings.drive_damping == "critical":
            kv = 2.0 * np.sqrt(kp * m.dof_armature[self.hand_dof])
        else:
            kv = np.full_like(kp, float(settings.drive_damping))
        m.actuator_gainprm[self.act, 0] = kp
        m.actuator_biasprm[self.act, 1] = -kp
        m.actuator_biasprm[self.act, 2] = -kv
        m.actuator_forcerange[self.act, 0] = -limits
        m.actuator_forcerange[self.act, 1] = limits
        self.link_bodies = np.array([m.body(n).id for n in link_names])
        self.hand_geoms = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) != self.obj_body]
        self.obj_geoms = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == self.obj_body]
        self.mocap = int(m.body_mocapid[m.body("hand_root").id])
        # hand geom -> finger ("FF" ... "TH" from the link name; palm and wrist: none)
        self.finger_of_geom = {}
        for g in self.hand_geoms:
            finger = finger_of_link(m.body(int(m.geom_bodyid[g])).name)
            if finger is not None:
                self.finger_of_geom[g] = finger
