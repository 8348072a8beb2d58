"""One pybullet world holding the ShadowHand and testing grasps on objects, one at a time.

A `SimWorld` owns a DIRECT pybullet client, loads the generated hand URDF (fixed base;
reloaded only after a grasp in which it slept, see `_load_hand`) and keeps one collision
shape per object. A grasp test:

1. places the hand base at the grasp's (t, R) and the joints at q (clipped to the
   limits), and holds them with position drives;
2. creates the object as a fresh dynamic body (so no contact cache survives from the
   previous grasp: results do not depend on which grasps a worker ran before);
3. grips (default "torque" grip): every finger with a point within `squeeze_distance`
   of the object gets flexion targets `grip_angle` past its pose, and every joint is
   capped at its torque limit, so a touching finger keeps pressing, with a bounded
   torque, for the whole test (the "depth" grip of old: the near points pushed
   `squeeze_depth` inward by a damped-least-squares step in the finger joints, one
   10 N m cap); then `settle_steps` steps;
4. applies the force along each direction in turn and measures the displacement of the
   object's centre of mass during each.

Phases in which the object cannot reach the hand run with the hand asleep (see
`_sleep_hand_if_far`, effgrasp.sim.hand_sleep): same result, a sixth of the cost.

Built from (all in effgrasp.sim): `pybullet_client` (the silent import, the bound client),
`pybullet_hand` (the hand's joint and link indices), `grip` (the grip's targets, shared
with MuJoCo), `object_body` (the object's mass properties), `outcome` (`GraspOutcome`).

Object bodies are built with their collision frame shifted by -centre-of-mass, so the
body frame *is* the centre-of-mass frame that `getBasePositionAndOrientation` returns.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

import numpy as np

from effgrasp.sim.decomposition import convex_parts_file
from effgrasp.sim.grip import FINGER_PREFIXES  # noqa: F401 - re-exported
from effgrasp.sim.grip import closing_targets, finger_columns, squeeze_step
from effgrasp.sim.hand_sleep import HandSleepMixin
from effgrasp.sim.object_body import ObjectBody
from effgrasp.sim.outcome import GraspOutcome
from effgrasp.sim.protocol import DIRECTIONS, SimProtocol
from effgrasp.sim.pybullet_client import BoundClient, import_pybullet, quiet_stdout
from effgrasp.sim.pybullet_hand import HandTree
from effgrasp.sim.rotation import matrix_to_quat_xyzw, rot6d_to_matrix_np
from effgrasp.sim.urdf import HandURDF, hand_urdf

# GraspOutcome, import_pybullet, quiet_stdout, the rotations and FINGER_PREFIXES live in
# their own modules (outcome, pybullet_client, rotation, grip); importable from here still.
__all__ = [
    "GraspOutcome",
    "SimWorld",
    "matrix_to_quat_xyzw",
    "import_pybullet",
    "quiet_stdout",
    "rot6d_to_matrix_np",
]


class SimWorld(HandSleepMixin):
    """A pybullet DIRECT world with the hand loaded once.

    The hand's sleeping through phases the object cannot reach (`_sleep_hand_if_far`,
    `FAR_MARGIN`, ...) comes from `HandSleepMixin` (effgrasp.sim.hand_sleep).

    Args:
        protocol: the simulation constants.
        urdf: the hand URDF (default: generated / cached for `protocol.collision`).
    """

    def __init__(
        self, protocol: SimProtocol | None = None, urdf: HandURDF | None = None
    ) -> None:
        pybullet = import_pybullet()
        with quiet_stdout():  # "argv[0]=" on connect
            self.client = BoundClient(pybullet)
        self.protocol = protocol or SimProtocol()
        self.urdf = urdf or hand_urdf(self.protocol.collision)
        self.pb = pybullet
        c, pr = self.client, self.protocol
        c.setGravity(*pr.gravity)
        c.setTimeStep(pr.dt)
        c.setPhysicsEngineParameter(
            numSolverIterations=int(pr.solver_iterations),
            numSubSteps=int(pr.substeps),
            deterministicOverlappingPairs=1,
        )
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        if pr.self_collision:
            flags |= (
                pybullet.URDF_USE_SELF_COLLISION
                | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
            )
        self._flags = flags
        self._load_hand()
        self._tree = HandTree.read(c, pybullet, self.hand, self.urdf)
        self.joint_indices = self._tree.joint_indices
        self.link_names = self.urdf.link_names
        self.link_indices = self._tree.link_indices
        # state column -> finger ("FF" ... "TH"; the wrist's columns: none)
        self._finger_of_col = finger_columns(self.urdf.joint_names)
        from effgrasp.hand.assets import load_shadowhand_assets

        limits = load_shadowhand_assets().joint_limits.astype(np.float64)
        self.lower, self.upper = limits[:, 0], limits[:, 1]
        # key -> (collision shape, the object's mass properties)
        self._shapes: dict[str, tuple[int, ObjectBody]] = {}
        self._object: int | None = None
        self._key: str | None = None
        self._torques = [float(t) for t in self.protocol.torque_limits()]
        self._step_travel = self._hand_step_travel()

    def _load_hand(self) -> None:
        """(Re)load the hand URDF and set its friction.

        Reloading restores Bullet's creation-order state (constraint order, broadphase
        trees) that putting the hand to sleep permutes; without it a grasp run after a
        sleeping one differs from the same grasp in a fresh world by ~1e-5 m.
        """
        c, pr = self.client, self.protocol
        if getattr(self, "hand", None) is not None:
            c.removeBody(self.hand)
        self.hand = c.loadURDF(
            str(self.urdf.path), useFixedBase=True, flags=self._flags
        )
        mu = math.sqrt(pr.friction)  # Bullet multiplies the two coefficients
        for j in [-1, *range(c.getNumJoints(self.hand))]:
            c.changeDynamics(
                self.hand,
                j,
                lateralFriction=mu,
                spinningFriction=0.0,
                rollingFriction=0.0,
            )
        self._slept = False

    # -- objects ------------------------------------------------------------------
    def register_object(self, key: str, mesh: Any) -> None:
        """Build (once) the collision shape of an object mesh and remember it by `key`.

        Args:
            key: any string naming the object within this world.
            mesh: watertight trimesh.Trimesh, metres, object frame.
        """
        if key in self._shapes:
            return
        path, _ = convex_parts_file(mesh)
        body = ObjectBody.from_mesh(mesh, self.protocol.object_density)
        shape = self.client.createCollisionShape(
            self.pb.GEOM_MESH,
            fileName=str(path),
            collisionFramePosition=(-body.center).tolist(),
        )
        if shape < 0:
            raise RuntimeError(
                f"pybullet could not build a collision shape from {path} (object {key})"
            )
        self._shapes[key] = (shape, body)

    def _spawn_object(self, key: str) -> int:
        """Create registered object `key` as a fresh dynamic body; its pybullet id."""
        shape, ob = self._shapes[key]
        c, pr = self.client, self.protocol
        body = c.createMultiBody(
            baseMass=ob.mass, baseCollisionShapeIndex=shape, basePosition=ob.center.tolist()
        )
        c.changeDynamics(
            body,
            -1,
            lateralFriction=math.sqrt(pr.friction),
            spinningFriction=0.0,
            rollingFriction=0.0,
            linearDamping=pr.linear_damping,
            angularDamping=pr.angular_damping,
            localInertiaDiagonal=ob.inertia.tolist(),
        )
        return body

    def _remove_object(self) -> None:
        """Remove the current object body, if any."""
        if self._object is not None:
            self.client.removeBody(self._object)
            self._object = None

    # -- hand ----------------------------------------------------------------------
    def _set_hand(self, t: np.ndarray, rot: np.ndarray, q: np.ndarray) -> None:
        """Place the hand base at (t (3,), rot (3, 3)) and its joints at q (24,), at rest."""
        c = self.client
        c.resetBasePositionAndOrientation(
            self.hand, t.tolist(), matrix_to_quat_xyzw(rot).tolist()
        )
        for j, value in zip(self.joint_indices, q):
            c.resetJointState(self.hand, j, float(value), 0.0)

    def _drive(self, targets: np.ndarray) -> None:
        """Hold the joints at `targets` (24,) with position drives capped at the torque limits."""
        pr, n = self.protocol, len(self.joint_indices)
        self.client.setJointMotorControlArray(
            self.hand,
            self.joint_indices,
            self.pb.POSITION_CONTROL,
            targetPositions=targets.tolist(),
            targetVelocities=[0.0] * n,
            positionGains=[pr.joint_position_gain] * n,
            velocityGains=[pr.joint_velocity_gain] * n,
            forces=self._torques,
        )

    def link_frames(self) -> np.ndarray:
        """(L, 4, 4) world frames of the hand links (URDF link frames), `link_names` order."""
        states = self.client.getLinkStates(
            self.hand, self.link_indices, computeForwardKinematics=True
        )
        frames = np.tile(np.eye(4), (len(states), 1, 1))
        for i, s in enumerate(states):
            frames[i, :3, :3] = np.asarray(
                self.client.getMatrixFromQuaternion(s[5])
            ).reshape(3, 3)
            frames[i, :3, 3] = s[4]
        return frames

    def _targets(self, q: np.ndarray) -> np.ndarray:
        """The joint targets of the test, for the hand at q next to the object."""
        if not self.protocol.squeeze:
            return q
        if self.protocol.grip == "torque":
            return self._grip_targets(q)
        return self._squeeze_targets(q)

    def _squeeze_targets(self, q: np.ndarray) -> np.ndarray:
        """Joint targets that push the near-contact hand points into the object.

        Damped least squares on the analytic revolute Jacobian: for a point p on link L,
        column k (a joint on L's chain, axis a_k through o_k) is a_k x (p - o_k).
        """
        pr, c = self.protocol, self.client
        points = c.getClosestPoints(
            self.hand, self._object, distance=pr.squeeze_distance
        )
        rows, pushes = [], []
        if not points:
            return q.copy()
        origins, axes = self._tree.world_axes(c, self.hand)
        # Bullet's order of the points depends on its broadphase tree, which depends on
        # earlier grasps; sort them so the least-squares sums run in a fixed order.
        points = sorted(
            points,
            key=lambda pt: (int(pt[3]), int(pt[4]), tuple(round(x, 9) for x in pt[5])),
        )
        for pt in points:
            link = int(pt[3])
            if link < 0:
                continue
            p_world = np.asarray(pt[5])
            # contactNormalOnB points from the object to the hand.
            inward = -np.asarray(pt[7])
            row = self._tree.point_jacobian(link, p_world, origins, axes, self._finger_of_col, len(q))
            if np.any(row):
                rows.append(row)
                pushes.append(inward * pr.squeeze_depth)
        return squeeze_step(q, rows, pushes, pr, self.lower, self.upper)

    def _grip_targets(self, q: np.ndarray) -> np.ndarray:
        """The bounded grip's joint targets: every finger with a point within
        `squeeze_distance` of the object closes by `grip_angle` along `grip_closing`;
        the other joints hold q. A finger blocked by the object short of its target
        keeps pressing for the whole test (Bullet's velocity drive acts as a soft
        spring there, well under the torque limits of `_drive`)."""
        pr, c = self.protocol, self.client
        points = c.getClosestPoints(self.hand, self._object, distance=pr.squeeze_distance)
        fingers = {self._tree.finger_of_link.get(int(pt[3])) for pt in points} - {None}
        return closing_targets(q, fingers, self._finger_of_col, pr, self.lower, self.upper)

    # -- the test --------------------------------------------------------------------
    def _com(self) -> tuple[np.ndarray, float]:
        """The object's CoM position (3,) and speed, m and m/s."""
        c = self.client
        pos = np.asarray(c.getBasePositionAndOrientation(self._object)[0])
        lin, _ = c.getBaseVelocity(self._object)
        return pos, float(np.linalg.norm(lin))

    def _check(self, pos: np.ndarray, speed: float) -> str | None:
        """Why the simulation failed (a non-finite pose, an explosion), or None."""
        if not np.all(np.isfinite(pos)) or not math.isfinite(speed):
            return "pybullet returned a non-finite object pose"
        if speed > self.protocol.explosion_speed:
            return f"object speed {speed:.3g} m/s > explosion_speed {self.protocol.explosion_speed} (solver blew up)"
        return None

    def run_grasp(self, state: np.ndarray, key: str) -> GraspOutcome:
        """Test one grasp on the registered object `key`.

        Args:
            state: (33,) [t, r6, q] in the object frame, metres / radians.
            key: a key given to `register_object`.

        Returns:
            The per-direction displacements and verdicts.
        """
        pr, c = self.protocol, self.client
        state = np.asarray(state, dtype=np.float64)
        q = np.clip(state[9:], self.lower, self.upper)
        # Wake the hand before moving it: Bullet does not refresh a sleeping body's
        # bounding boxes, and stale ones would make the closest-point queries below
        # (and so the results) depend on the grasp run before.
        if self._slept:
            self._load_hand()
        self._set_sleep(False)
        self._set_hand(state[:3], rot6d_to_matrix_np(state[3:9]), q)
        frames = self.link_frames()
        names = list(pr.directions)
        disp = {n: float("nan") for n in names}
        passed = {n: False for n in names}
        self._remove_object()
        self._object = self._spawn_object(key)
        self._key = key
        # Refresh the bounding boxes of the moved hand (Bullet updates them only when it
        # steps), so the closest-point queries see this grasp's pose, not the last one's.
        c.performCollisionDetection()
        saved = None
        try:
            start, _ = self._com()
            targets = self._targets(q)
            self._drive(targets)
            self._sleep_hand_if_far(pr.settle_steps, forced=False)
            for _ in range(pr.settle_steps):
                c.stepSimulation()
            pos, speed = self._com()
            err = self._check(pos, speed)
            settle = float(np.linalg.norm(pos - start))
            if err:
                return GraspOutcome(disp, passed, settle, frames, err)
            if pr.reset_between_directions:
                saved = c.saveState()
            force_mag = pr.force_density * (self._shapes[key][1].mass / pr.object_density)
            vectors = dict(DIRECTIONS)
            for n in names:
                if saved is not None:
                    c.restoreState(stateId=saved)
                    # A saved state holds the bodies' state; re-apply the drives in any case.
                    self._drive(targets)
                p0, _ = self._com()
                self._sleep_hand_if_far(pr.force_steps, forced=True)
                force = (np.asarray(vectors[n]) * force_mag).tolist()
                for _ in range(pr.force_steps):
                    com = c.getBasePositionAndOrientation(self._object)[0]
                    c.applyExternalForce(
                        self._object, -1, force, com, self.pb.WORLD_FRAME
                    )
                    c.stepSimulation()
                pos, speed = self._com()
                err = self._check(pos, speed)
                if err:
                    return GraspOutcome(
                        disp, passed, settle, frames, f"direction {n}: {err}"
                    )
                disp[n] = float(np.linalg.norm(pos - p0))
                passed[n] = disp[n] < pr.max_displacement
            return GraspOutcome(disp, passed, settle, frames, None)
        finally:
            if saved is not None:
                c.removeState(saved)
            self._remove_object()

    def close(self) -> None:
        """Disconnect the pybullet client."""
        with contextlib.suppress(self.pb.error):  # already disconnected
            self.client.disconnect()
        self.client._client = -1
