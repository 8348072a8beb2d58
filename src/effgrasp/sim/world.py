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
`_sleep_hand_if_far`): same result, a sixth of the cost.

Object bodies are built with their collision frame shifted by -centre-of-mass, so the
body frame *is* the centre-of-mass frame that `getBasePositionAndOrientation` returns.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import math
import os
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from effgrasp.sim.decomposition import convex_parts_file
from effgrasp.sim.protocol import DIRECTIONS, SimProtocol
from effgrasp.sim.urdf import HandURDF, hand_urdf

__all__ = [
    "GraspOutcome",
    "SimWorld",
    "matrix_to_quat_xyzw",
    "import_pybullet",
    "quiet_stdout",
    "rot6d_to_matrix_np",
]

FINGER_PREFIXES = ("FF", "MF", "RF", "LF", "TH")


class _Client:
    """pybullet's functions bound to one physics client, looked up once each.

    `pybullet_utils.bullet_client.BulletClient` builds a new partial (and runs
    `inspect.isbuiltin`) on every attribute access: ~1.7 us a call, and a grasp test
    makes ~1,250 calls. Here the first access caches the bound function on the instance.
    """

    def __init__(self, pb: Any) -> None:
        self._pb = pb
        self._pid = os.getpid()
        self._client = pb.connect(pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("pybullet could not open a DIRECT physics client")

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._pb, name)
        if inspect.isbuiltin(attr):
            attr = functools.partial(attr, physicsClientId=self._client)
        self.__dict__[name] = attr
        return attr

    def __del__(self) -> None:
        # A forked child must not close its parent's client.
        if getattr(self, "_client", -1) >= 0 and self._pid == os.getpid():
            with contextlib.suppress(Exception):
                self._pb.disconnect(physicsClientId=self._client)
            self._client = -1


@contextlib.contextmanager
def quiet_stdout():
    """Send C-level stdout to /dev/null for a while.

    pybullet's C code prints "pybullet build time ..." on import and "argv[0]=" on
    connect straight to file descriptor 1, which would corrupt JSON written to stdout
    (effgrasp-bench) and clutter the progress bar.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def import_pybullet():
    """The pybullet module, its first import with C-level stdout and stderr sent to /dev/null.

    Its C code prints "pybullet build time ..." on import, on stderr with this build
    (`quiet_stdout` silences stdout only), so a CLI whose contract is one line on stderr
    (`prog: error: ...`) would print two. Later imports are cached and silent.
    """
    if "pybullet" not in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = {fd: os.dup(fd) for fd in (1, 2)}
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in saved:
                os.dup2(devnull, fd)
            import pybullet  # noqa: F401
        finally:
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            os.close(devnull)
    return sys.modules["pybullet"]


def rot6d_to_matrix_np(r: np.ndarray) -> np.ndarray:
    """(6,) [R[:,0], R[:,1]] -> (3, 3) rotation by Gram-Schmidt (as effgrasp.hand.rotation)."""
    a1, a2 = np.asarray(r[:3], dtype=np.float64), np.asarray(r[3:6], dtype=np.float64)
    b1 = a1 / max(np.linalg.norm(a1), 1e-8)
    a2 = a2 - b1 * (b1 @ a2)
    b2 = a2 / max(np.linalg.norm(a2), 1e-8)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=1)


def matrix_to_quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) quaternion in pybullet's (x, y, z, w) order."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rot).as_quat()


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


class SimWorld:
    """A pybullet DIRECT world with the hand loaded once.

    Args:
        protocol: the simulation constants.
        urdf: the hand URDF (default: generated / cached for `protocol.collision`).
    """

    #: Clearance (m) kept on top of the object's possible travel before the hand may
    #: sleep through a phase (covers rotation of the object and contact margins).
    FAR_MARGIN = 0.03
    #: Bound (m) on how far a hand link moves in one step: the drives move a joint by at
    #: most gain x its target offset per step, i.e. a fingertip by ~1.5 mm ("depth":
    #: 0.05 rad x gain 0.3 x 10 cm lever) or ~1 mm ("torque": 0.2 rad x gain 0.05);
    #: `_step_travel` raises it for larger angles or gains.
    HAND_STEP_TRAVEL = 0.01
    #: Longest lever (m) from a finger joint to a point of its finger (LFJ4 and THJ4 to
    #: the finger tips are ~13 cm).
    FINGER_LEVER = 0.15

    def __init__(
        self, protocol: SimProtocol | None = None, urdf: HandURDF | None = None
    ) -> None:
        pybullet = import_pybullet()
        with quiet_stdout():  # "argv[0]=" on connect
            self.client = _Client(pybullet)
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
        joint_index, link_index, self._parent, self._axis = {}, {}, {}, {}
        for j in range(c.getNumJoints(self.hand)):
            info = c.getJointInfo(self.hand, j)
            link_index[info[12].decode()] = j
            self._parent[j] = int(info[16])
            self._axis[j] = np.asarray(info[13], dtype=np.float64)
            if info[2] == pybullet.JOINT_REVOLUTE:
                joint_index[info[1].decode()] = j
        missing = [n for n in self.urdf.joint_names if n not in joint_index]
        if missing:
            raise RuntimeError(
                f"{self.urdf.path}: joints {missing} are missing from the URDF"
            )
        self.joint_indices = [joint_index[n] for n in self.urdf.joint_names]
        self.link_names = self.urdf.link_names
        self.link_indices = [link_index[n] for n in self.link_names]
        self._joint_of_link = {
            j: k for k, j in enumerate(self.joint_indices)
        }  # link j's joint -> state column
        self._finger_cols = [
            k
            for k, n in enumerate(self.urdf.joint_names)
            if n.startswith(FINGER_PREFIXES)
        ]
        from effgrasp.hand.assets import load_shadowhand_assets

        limits = load_shadowhand_assets().joint_limits.astype(np.float64)
        self.lower, self.upper = limits[:, 0], limits[:, 1]
        # key -> (collision shape, CoM, mass, inertia diagonal, radius about the CoM)
        self._shapes: dict[str, tuple[int, np.ndarray, float, np.ndarray, float]] = {}
        self._object: int | None = None
        self._key: str | None = None
        self._torques = [float(t) for t in self.protocol.torque_limits()]
        self._finger_of_col = {
            k: n[:2] for k, n in enumerate(self.urdf.joint_names) if n.startswith(FINGER_PREFIXES)
        }
        # pybullet link index -> finger ("FF" ... "TH"; the palm and wrist: none)
        self._finger_of_link = {}
        for name, j in link_index.items():
            finger = name[:2].upper()
            if finger in FINGER_PREFIXES:
                self._finger_of_link[j] = finger
        offset = (
            self.protocol.grip_angle
            if self.protocol.grip == "torque"
            else self.protocol.squeeze_max_angle
        )
        self._step_travel = max(
            self.HAND_STEP_TRAVEL,
            1.2 * offset * self.protocol.joint_position_gain * self.FINGER_LEVER,
        )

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
    def register_object(self, key: str, mesh) -> None:
        """Build (once) the collision shape of an object mesh and remember it by `key`.

        Args:
            key: any string naming the object within this world.
            mesh: watertight trimesh.Trimesh, metres, object frame.
        """
        if key in self._shapes:
            return
        path, _ = convex_parts_file(mesh)
        center = np.asarray(mesh.center_mass, dtype=np.float64)
        shape = self.client.createCollisionShape(
            self.pb.GEOM_MESH,
            fileName=str(path),
            collisionFramePosition=(-center).tolist(),
        )
        if shape < 0:
            raise RuntimeError(
                f"pybullet could not build a collision shape from {path} (object {key})"
            )
        mass = self.protocol.object_density * float(mesh.volume)
        # Diagonal of the inertia tensor about the CoM in the object frame (the off-
        # diagonal terms are dropped: with angular damping 100 rotations barely matter).
        inertia = self.protocol.object_density * np.diag(
            np.asarray(mesh.moment_inertia, dtype=np.float64)
        )
        # Radius of the object about its CoM: bounds how far a rotation moves its surface.
        radius = float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max())
        self._shapes[key] = (shape, center, mass, np.maximum(inertia, 1e-12), radius)

    def _spawn_object(self, key: str) -> int:
        shape, center, mass, inertia, _ = self._shapes[key]
        c, pr = self.client, self.protocol
        body = c.createMultiBody(
            baseMass=mass, baseCollisionShapeIndex=shape, basePosition=center.tolist()
        )
        c.changeDynamics(
            body,
            -1,
            lateralFriction=math.sqrt(pr.friction),
            spinningFriction=0.0,
            rollingFriction=0.0,
            linearDamping=pr.linear_damping,
            angularDamping=pr.angular_damping,
            localInertiaDiagonal=inertia.tolist(),
        )
        return body

    def _remove_object(self) -> None:
        if self._object is not None:
            self.client.removeBody(self._object)
            self._object = None

    # -- hand ----------------------------------------------------------------------
    def _set_hand(self, t: np.ndarray, rot: np.ndarray, q: np.ndarray) -> None:
        c = self.client
        c.resetBasePositionAndOrientation(
            self.hand, t.tolist(), matrix_to_quat_xyzw(rot).tolist()
        )
        for j, value in zip(self.joint_indices, q):
            c.resetJointState(self.hand, j, float(value), 0.0)

    def _drive(self, targets: np.ndarray) -> None:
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
        all_links = list(range(c.getNumJoints(self.hand)))
        states = c.getLinkStates(self.hand, all_links, computeForwardKinematics=True)
        origins = {j: np.asarray(states[j][4]) for j in all_links}
        axes = {
            j: np.asarray(c.getMatrixFromQuaternion(states[j][5])).reshape(3, 3)
            @ self._axis[j]
            for j in all_links
        }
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
            row = np.zeros((3, len(q)))
            j = link
            while j >= 0:
                col = self._joint_of_link.get(j)
                if col is not None and col in self._finger_cols:
                    row[:, col] = np.cross(axes[j], p_world - origins[j])
                j = self._parent[j]
            if np.any(row):
                rows.append(row)
                pushes.append(inward * pr.squeeze_depth)
        if not rows:
            return q.copy()
        jac = np.concatenate(rows)  # (3K, 24)
        push = np.concatenate(pushes)  # (3K,)
        damping = 1e-4  # m^2: keeps the step small where the Jacobian is near-singular
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(len(push)), push)
        dq = np.clip(dq, -pr.squeeze_max_angle, pr.squeeze_max_angle)
        return np.clip(q + dq, self.lower, self.upper)

    def _grip_targets(self, q: np.ndarray) -> np.ndarray:
        """The bounded grip's joint targets: every finger with a point within
        `squeeze_distance` of the object closes by `grip_angle` along `grip_closing`;
        the other joints hold q. A finger blocked by the object short of its target
        keeps pressing for the whole test (Bullet's velocity drive acts as a soft
        spring there, well under the torque limits of `_drive`)."""
        pr, c = self.protocol, self.client
        points = c.getClosestPoints(self.hand, self._object, distance=pr.squeeze_distance)
        fingers = {self._finger_of_link.get(int(pt[3])) for pt in points} - {None}
        closing = np.asarray(pr.grip_closing, dtype=np.float64)
        dq = np.zeros_like(q)
        for k, finger in self._finger_of_col.items():
            if finger in fingers:
                dq[k] = pr.grip_angle * closing[k]
        return np.clip(q + dq, self.lower, self.upper)

    def _reach(self, steps: int, forced: bool) -> float:
        """Upper bound on how far the object can travel in a phase of `steps` steps, m.

        Under a force of a = force_density / density per unit mass and damping -c v, a
        body starting at speed v0 travels at most a T / c + v0 / c in time T (without
        damping: v0 T + a T^2 / 2). Bullet's multibody damping adds a quadratic term,
        which only shortens the travel.
        """
        pr = self.protocol
        _, v0 = self._com()
        a = pr.force_density / pr.object_density if forced else 0.0
        t = steps * pr.dt
        c = pr.linear_damping
        return (a * t + v0) / c if c > 0 else v0 * t + 0.5 * a * t * t

    def _sleep_hand_if_far(self, steps: int, forced: bool) -> None:
        """Put the hand to sleep for a phase in which the object cannot reach it.

        Stepping the 24 position drives costs ~85 % of a contact-free step. With no hand
        point within `FAR_MARGIN` + the object's possible travel (`_reach`), the hand
        cannot be touched during the phase, and its sleeping changes nothing but the
        cost (a contact would wake it anyway).
        """
        margin = self.FAR_MARGIN + self._reach(steps, forced)
        self._set_sleep(not self._within(margin))

    def _within(self, margin: float) -> bool:
        """Whether some hand point lies within `margin` of the object.

        A held object answers from the contact manifold that the last collision pass
        left (a list read, ~100x cheaper than `getClosestPoints`' distance queries over
        every nearby link pair): a contact point at distance d proves the answer when
        d plus how far both bodies can have moved since that pass (one step: the
        object's speed times dt, plus `HAND_STEP_TRAVEL`) is still under `margin`.
        Otherwise the exact query decides.
        """
        c, pr = self.client, self.protocol
        contacts = c.getContactPoints(self.hand, self._object)
        if contacts:
            lin, ang = c.getBaseVelocity(self._object)
            radius = self._shapes[self._key][4]
            travel = (np.linalg.norm(lin) + np.linalg.norm(ang) * radius) * pr.dt + self._step_travel
            if min(pt[8] for pt in contacts) + travel < margin:
                return True
        return bool(c.getClosestPoints(self.hand, self._object, distance=margin))

    def _set_sleep(self, sleep: bool) -> None:
        # Set every time (no cached state): Bullet may wake the hand by itself.
        self._slept = self._slept or sleep
        pb = self.pb
        mode = (
            pb.ACTIVATION_STATE_ENABLE_SLEEPING
            if sleep
            else pb.ACTIVATION_STATE_DISABLE_SLEEPING
        )
        self.client.changeDynamics(self.hand, -1, activationState=mode)
        state = pb.ACTIVATION_STATE_SLEEP if sleep else pb.ACTIVATION_STATE_WAKE_UP
        self.client.changeDynamics(self.hand, -1, activationState=state)

    # -- the test --------------------------------------------------------------------
    def _com(self) -> tuple[np.ndarray, float]:
        c = self.client
        pos = np.asarray(c.getBasePositionAndOrientation(self._object)[0])
        lin, _ = c.getBaseVelocity(self._object)
        return pos, float(np.linalg.norm(lin))

    def _check(self, pos: np.ndarray, speed: float) -> str | None:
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
            force_mag = pr.force_density * (self._shapes[key][2] / pr.object_density)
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
