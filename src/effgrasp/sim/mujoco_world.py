"""The second grasp-test engine: the same protocol as `SimWorld`, simulated in MuJoCo.

`MujocoWorld` has the interface of the pybullet `SimWorld` that `GraspEvaluator` uses
(`link_names`, `register_object(key, mesh)`, `run_grasp(state, key) -> GraspOutcome`,
`close()`), so `effgrasp.sim.evaluate(..., engine="mujoco")` runs the same test with an
independent solver and contact model. What is shared with pybullet and what is not:

Shared (the protocol, `SimProtocol`): gravity, dt, the settle and force step counts, the
six directions one after another without reset (or with, `reset_between_directions`),
the 2 cm threshold, friction 2.0, object density 1000 kg/m^3 with mass = density x mesh
volume and the diagonal mesh inertia, the object's convex parts (the very OBJ pybullet
loads, `effgrasp.sim.decomposition.convex_parts_file`, one mesh geom per part: see
`object_parts`), and the grip
(`SimProtocol.grip`: by default the bounded grip, every finger within `squeeze_distance`
of the object closing `grip_angle` past its pose under the ShadowHand's joint torque
limits; `grip="depth"`, the old millimetre squeeze with the one cap `joint_max_force`).

Hand geometry: **the same convex hulls as pybullet** (the `{link}_hull.obj` files of
`effgrasp.sim.urdf.hand_urdf("hulls")`: the convex hull of each link's visual meshes), not
the MJCF's capsules. Three reasons: (1) a disagreement between the engines should come
from the engines (solver, contact model), not from a different hand surface; (2) Pen is
measured against the hulls, so a grasp's Pen and both engines' verdicts concern one
surface; (3) the MJCF capsules miss 16 % of the visual palm by more than 2 mm (p95 7.9 mm,
docs/sim_validation.md, "Collision model"), so a palm pushed 1 cm into an object would
be only a few mm deep for the capsules. `SimProtocol(collision="capsules")` selects the
MJCF's own capsules and boxes in both engines.

Hand dynamics: the compiled MJCF's link masses, inertias, joint axes and limits (the same
numbers the URDF carries) and the MJCF's joint armature (1e-3 kg m^2 per finger joint,
5e-3 for the wrist: the motor inertia the URDF cannot hold; it keeps the stiff drives
stable at dt = 1/60). The MJCF's tendons, passive joint damping and friction loss are
left out: pybullet's hand has none, the drives below provide the damping, and the state
space has 24 independent joints. The hand root is a mocap body at the grasp's (t, R).

Joint drives (the grip): one position actuator per joint, force = kp (target - q) -
kv qdot, clipped to the joint's torque limit (`SimProtocol.torque_limits()`: the
ShadowHand actuators' limits with the bounded grip), with the grip's targets
(`SimProtocol.grip`, the same construction as pybullet's: `grip_angle` past the pose
along `grip_closing` for every finger within `squeeze_distance` of the object).
pybullet's drive is a velocity constraint that presses with the full limit whenever a
blocked joint is short of its target; a spring reproduces that when it saturates at the
limit over a small error: kp = limit / `saturation_angle` (0.05 rad, a quarter of the
grip angle), with critical damping kv = 2 sqrt(kp armature). A saturated drive is an
explicit constant torque: at dt = 1/60 a finger (armature 1e-3 kg m^2) would gain
limit x dt / armature = 15 rad/s in one step and the drives chatter between +-limit, so
MuJoCo takes `substeps` = 4 steps of dt / 4 per protocol step (travel per sub-step under
the limit torque, limit (dt/4)^2 / armature = 0.003 rad, is well under the saturation
angle). The protocol's step count and dt, and so the test's duration, are unchanged.

Contacts and solver (`MujocoSettings`; MuJoCo's documentation recommends the first three
for grasping, where frictional contacts otherwise creep):
- elliptic friction cones (`cone="elliptic"`);
- `impratio` 10: frictional constraints 10x harder than normal ones;
- `noslip_iterations` 10: a post-pass of the solver that removes residual slip;
- contact stiffness: `solref` (0.0334, 1) = the stiffest time constant MuJoCo accepts at
  dt = 1/60 (2 dt), critically damped, and `solimp` (0.99, 0.999, 0.001): impedance
  0.99-0.999 from the first 0.1 mm of depth on. MuJoCo's default (0.02 s, solimp
  0.9-0.95) is soft: a palm pushed 1 cm into an object stays 1 cm deep, the penetration
  becomes a spring that clamps the object, and such a jammed grasp passes (the issue's
  100 %). With the stiff setting the penetration is resolved within a few steps, the
  object is expelled, and a jammed palm alone does not hold (tests/test_sim_mujoco.py);
- implicit-in-velocity integration (`integrator="implicitfast"`), so the damping of the
  drives and of the object is integrated stably at dt = 1/60; Newton solver.

Object damping, as in pybullet's multibody (the force Bullet applies to a free base):
force -c m v (1 + |v|) and torque -c_a I w (1 + |w|) (I the diagonal inertia in the body
frame, w in the body frame), c = `linear_damping`, c_a = `angular_damping`, as MuJoCo's
per-dof damping of the object's free joint, updated to the current speed before every
step, so that MuJoCo integrates it implicitly (stable at dt = 1/60; Bullet's explicit
form, at c_a dt = 1.7, is not).

Per grasp the MjData is reset (`mj_resetData`: positions, velocities, warm starts,
applied forces), so a verdict does not depend on the grasps run before it or on the
worker. One MjModel is compiled per object (hand + that object), once per worker.

Built from (all in effgrasp.sim): `mujoco_settings` (`MujocoSettings`), `mujoco_mjcf`
(the MJCF of the hand, the object and the scene), `mujoco_scene` (one compiled model and
its drives), `grip` (the grip's targets, shared with pybullet), `object_body`, `outcome`.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from effgrasp.sim.grip import FINGER_PREFIXES  # noqa: F401 - re-exported
from effgrasp.sim.grip import closing_targets, finger_columns, squeeze_step
from effgrasp.sim.mujoco_mjcf import PREFIX, hand_mjcf, object_mjcf, object_parts, scene_mjcf
from effgrasp.sim.mujoco_scene import MujocoScene, torque_limits  # noqa: F401 - torque_limits re-exported
from effgrasp.sim.mujoco_settings import MujocoSettings
from effgrasp.sim.object_body import ObjectBody
from effgrasp.sim.outcome import GraspOutcome
from effgrasp.sim.protocol import DIRECTIONS, SimProtocol
from effgrasp.sim.rotation import rot6d_to_matrix_np

# MujocoSettings (mujoco_settings), hand_mjcf and object_parts (mujoco_mjcf) and
# torque_limits (mujoco_scene) live in their own modules; importable from here still.
__all__ = ["MujocoSettings", "MujocoWorld", "hand_mjcf", "object_parts"]


_LOG = logging.getLogger("effgrasp.sim.mujoco")


def _route_warnings(mujoco: Any) -> None:
    """Send MuJoCo's warnings to the `effgrasp.sim.mujoco` logger. Its default handler
    appends them to MUJOCO_LOG.TXT in the working directory, a file in the user's project
    for a grasp the evaluator reports anyway (a bad acceleration is an errored grasp)."""
    if getattr(_route_warnings, "done", False):
        return
    mujoco.set_mju_user_warning(lambda msg: _LOG.debug("MuJoCo: %s", msg.strip()))
    _route_warnings.done = True


class MujocoWorld:
    """The grasp test in MuJoCo, one compiled model per registered object.

    Args:
        protocol: the shared simulation constants.
        settings: MuJoCo's own constants (default `MujocoSettings()`).
    """

    def __init__(self, protocol: SimProtocol | None = None, settings: MujocoSettings | dict | None = None) -> None:
        import mujoco

        from effgrasp.hand.assets import load_shadowhand_assets

        _route_warnings(mujoco)
        self.mj = mujoco
        self.protocol = protocol or SimProtocol()
        if settings is None or isinstance(settings, dict):
            settings = MujocoSettings.from_dict(settings)
        self.settings = settings
        assets = load_shadowhand_assets()
        self.joint_names = tuple(assets.joint_names)
        self.link_names = tuple(bg.name.removeprefix(PREFIX) for bg in assets.bodies)
        limits = assets.joint_limits.astype(np.float64)
        self.lower, self.upper = limits[:, 0], limits[:, 1]
        # state column -> finger ("FF" ... "TH"; the wrist's columns: none)
        self._finger_of_col = finger_columns(self.joint_names)
        self._finger_cols = np.array(list(self._finger_of_col))
        self._hand = hand_mjcf(self.protocol, settings)  # (assets, worldbody, actuators)
        self._models: dict[str, MujocoScene] = {}
        self.description = {
            "engine": "mujoco",
            "mujoco_version": mujoco.__version__,
            "settings": settings.to_dict(),
            "collision": self.protocol.collision,
        }

    # -- model --------------------------------------------------------------------
    def register_object(self, key: str, mesh: Any) -> None:
        """Compile (once) the model of the hand with object `mesh`, remembered by `key`.

        Args:
            key: any string naming the object within this world.
            mesh: watertight trimesh.Trimesh, metres, object frame.
        """
        if key in self._models:
            return
        if self.protocol.self_collision:
            raise ValueError("the MuJoCo engine does not model hand self-collision (SimProtocol.self_collision)")
        parts = object_parts(mesh)
        body = ObjectBody.from_mesh(mesh, self.protocol.object_density)
        assets, lines = object_mjcf(parts, body)
        xml = scene_mjcf(self.protocol, self.settings, self._hand, assets, lines)
        self._models[key] = MujocoScene(xml, body, self.protocol, self.settings, self.joint_names, self.link_names)

    # -- one grasp --------------------------------------------------------------------
    def _reset(self, om: MujocoScene, t: np.ndarray, rot: np.ndarray, q: np.ndarray) -> None:
        """Reset `om`'s MjData, the hand root at (t, rot), the joints and their targets at q."""
        mj, m, d = self.mj, om.model, om.data
        mj.mj_resetData(m, d)
        quat = np.empty(4)
        mj.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
        d.mocap_pos[om.mocap] = t
        d.mocap_quat[om.mocap] = quat
        d.qpos[om.hand_qpos] = q
        d.qpos[om.obj_qpos : om.obj_qpos + 3] = om.center
        d.qpos[om.obj_qpos + 3 : om.obj_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
        d.ctrl[om.act] = q
        mj.mj_forward(m, d)

    def link_frames_of(self, om: MujocoScene) -> np.ndarray:
        """(L, 4, 4) world frames of the hand links, `link_names` order."""
        d = om.data
        frames = np.tile(np.eye(4), (len(om.link_bodies), 1, 1))
        frames[:, :3, :3] = d.xmat[om.link_bodies].reshape(-1, 3, 3)
        frames[:, :3, 3] = d.xpos[om.link_bodies]
        return frames

    def _squeeze_targets(self, om: MujocoScene, q: np.ndarray) -> np.ndarray:
        """Joint targets pushing the near-contact hand points `squeeze_depth` inward.

        pybullet's construction (`SimWorld._squeeze_targets`) with MuJoCo's distance
        query: for every hand geom and object part within `squeeze_distance`, the hand's
        closest point p and the inward normal; damped least squares on the finger
        columns of the point Jacobians.
        """
        mj, m, d, pr = self.mj, om.model, om.data, self.protocol
        fromto = np.zeros(6)
        jacp = np.zeros((3, m.nv))
        rows, pushes = [], []
        obj_pos = d.xpos[om.obj_body]
        reach = om.radius + pr.squeeze_distance
        for g in om.hand_geoms:
            # Bounding-sphere cull before the exact distance query.
            if np.linalg.norm(d.geom_xpos[g] - obj_pos) > reach + m.geom_rbound[g]:
                continue
            for h in om.obj_geoms:
                dist = mj.mj_geomDistance(m, d, g, h, pr.squeeze_distance, fromto)
                if dist >= pr.squeeze_distance:
                    continue
                p_hand, p_obj = fromto[:3].copy(), fromto[3:].copy()
                gap = p_obj - p_hand
                if np.linalg.norm(gap) < 1e-9 or abs(dist) < 1e-9:
                    continue
                inward = gap / dist  # toward the object, whether apart (dist > 0) or overlapping
                inward /= np.linalg.norm(inward)
                mj.mj_jac(m, d, jacp, None, p_hand, int(m.geom_bodyid[g]))
                row = np.zeros((3, len(q)))
                row[:, self._finger_cols] = jacp[:, om.hand_dof[self._finger_cols]]
                if np.any(row):
                    rows.append(row)
                    pushes.append(inward * pr.squeeze_depth)
        return squeeze_step(q, rows, pushes, pr, self.lower, self.upper)

    def _grip_targets(self, om: MujocoScene, q: np.ndarray) -> np.ndarray:
        """The bounded grip's targets, as pybullet's (`SimWorld._grip_targets`): every
        finger with a point within `squeeze_distance` of the object closes by
        `grip_angle` along `grip_closing`; the other joints hold q."""
        mj, m, d, pr = self.mj, om.model, om.data, self.protocol
        fromto = np.zeros(6)
        obj_pos = d.xpos[om.obj_body]
        reach = om.radius + pr.squeeze_distance
        fingers = set()
        for g in om.hand_geoms:
            finger = om.finger_of_geom.get(g)
            if finger is None or finger in fingers:
                continue
            if np.linalg.norm(d.geom_xpos[g] - obj_pos) > reach + m.geom_rbound[g]:
                continue
            if any(mj.mj_geomDistance(m, d, g, h, pr.squeeze_distance, fromto) < pr.squeeze_distance
                   for h in om.obj_geoms):
                fingers.add(finger)
        return closing_targets(q, fingers, self._finger_of_col, pr, self.lower, self.upper)

    def _steps(self, om: MujocoScene, n: int, force: np.ndarray | None, ramp: tuple | None = None) -> None:
        """n protocol steps with the constant external force (world frame, at the CoM).

        Before each step the object's per-dof damping is set to Bullet's law at the
        current speed, c m (1 + |v|) and c_a I (1 + |w|), so MuJoCo integrates all of
        it implicitly (an explicit quadratic term blows up at dt = 1/60 with c_a = 100
        once |w| exceeds ~1 rad/s). With `ramp` = (q0, target) the drives' reference
        follows pybullet's unobstructed closing, target + (q0 - target) (1 - gain)^k
        after k steps, instead of jumping to the target.
        """
        mj, m, d, pr = self.mj, om.model, om.data, self.protocol
        d.xfrc_applied[om.obj_body, :3] = 0.0 if force is None else force
        a = om.obj_dof
        c_lin, c_ang = pr.linear_damping * om.mass, pr.angular_damping * om.inertia
        damping, qvel, ctrl = m.dof_damping, d.qvel, d.ctrl
        sub = int(self.settings.substeps)
        keep = 1.0 - pr.joint_position_gain
        for k in range(n):
            if ramp is not None:
                q0, target = ramp
                ctrl[om.act] = target + (q0 - target) * keep ** (k + 1)
            v = qvel[a : a + 3]
            w = qvel[a + 3 : a + 6]
            damping[a : a + 3] = c_lin * (1.0 + math.sqrt(v @ v))
            damping[a + 3 : a + 6] = c_ang * (1.0 + math.sqrt(w @ w))
            mj.mj_step(m, d, sub)
        if ramp is not None:
            ctrl[om.act] = ramp[1]

    def _com(self, om: MujocoScene) -> tuple[np.ndarray, float]:
        """The object's CoM position (3,) and speed, m and m/s."""
        d = om.data
        a = om.obj_dof
        return d.qpos[om.obj_qpos : om.obj_qpos + 3].copy(), float(np.linalg.norm(d.qvel[a : a + 3]))

    def _check(self, om: MujocoScene, pos: np.ndarray, speed: float) -> str | None:
        """Why the simulation failed (a bad acceleration, a non-finite pose, an explosion), or None."""
        d = om.data
        if d.warning[self.mj.mjtWarning.mjWARN_BADQACC].number > 0:
            return "MuJoCo reported a bad acceleration (simulation unstable)"
        if not np.all(np.isfinite(pos)) or not math.isfinite(speed):
            return "MuJoCo returned a non-finite object pose"
        if speed > self.protocol.explosion_speed:
            return f"object speed {speed:.3g} m/s > explosion_speed {self.protocol.explosion_speed} (solver blew up)"
        return None

    def run_grasp(self, state: np.ndarray, key: str) -> GraspOutcome:
        """Test one grasp on the registered object `key` (see `SimWorld.run_grasp`).

        Args:
            state: (33,) [t, r6, q] in the object frame, metres / radians.
            key: a key given to `register_object`.

        Returns:
            The per-direction displacements and verdicts.
        """
        pr, om = self.protocol, self._models[key]
        state = np.asarray(state, dtype=np.float64)
        q = np.clip(state[9:], self.lower, self.upper)
        self._reset(om, state[:3], rot6d_to_matrix_np(state[3:9]), q)
        frames = self.link_frames_of(om)
        names = list(pr.directions)
        disp = {n: float("nan") for n in names}
        passed = {n: False for n in names}
        start, _ = self._com(om)
        if not pr.squeeze:
            targets = q
        elif getattr(pr, "grip", "depth") == "torque":
            targets = self._grip_targets(om, q)
        else:
            targets = self._squeeze_targets(om, q)
        self._steps(om, pr.settle_steps, None, ramp=(q, targets))
        pos, speed = self._com(om)
        settle = float(np.linalg.norm(pos - start))
        err = self._check(om, pos, speed)
        if err:
            return GraspOutcome(disp, passed, settle, frames, err)
        saved = None
        if pr.reset_between_directions:
            saved = self._save(om)
        force_mag = pr.force_density * om.mass / pr.object_density
        vectors = dict(DIRECTIONS)
        for n in names:
            if saved is not None:
                self._restore(om, saved)
            p0, _ = self._com(om)
            self._steps(om, pr.force_steps, np.asarray(vectors[n]) * force_mag)
            pos, speed = self._com(om)
            err = self._check(om, pos, speed)
            if err:
                return GraspOutcome(disp, passed, settle, frames, f"direction {n}: {err}")
            disp[n] = float(np.linalg.norm(pos - p0))
            passed[n] = disp[n] < pr.max_displacement
        return GraspOutcome(disp, passed, settle, frames, None)

    def _save(self, om: MujocoScene) -> np.ndarray:
        """`om`'s integration state (to restore before each direction)."""
        mj = self.mj
        spec = mj.mjtState.mjSTATE_INTEGRATION
        out = np.empty(mj.mj_stateSize(om.model, spec))
        mj.mj_getState(om.model, om.data, out, spec)
        return out

    def _restore(self, om: MujocoScene, saved: np.ndarray) -> None:
        """Restore a `_save`d state."""
        mj = self.mj
        mj.mj_setState(om.model, om.data, saved, mj.mjtState.mjSTATE_INTEGRATION)
        mj.mj_forward(om.model, om.data)

    def close(self) -> None:
        """Drop the compiled models."""
        self._models.clear()

