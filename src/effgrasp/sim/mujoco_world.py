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
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from effgrasp.errors import ConfigError
from effgrasp.sim.protocol import DIRECTIONS, SimProtocol
from effgrasp.sim.world import GraspOutcome, rot6d_to_matrix_np

__all__ = ["MujocoSettings", "MujocoWorld", "hand_mjcf", "object_parts"]

FINGER_PREFIXES = ("FF", "MF", "RF", "LF", "TH")
PREFIX = "robot0:"


@dataclass(frozen=True)
class MujocoSettings:
    """MuJoCo-only constants of the grasp test (the shared ones are in `SimProtocol`).

    Attributes:
        cone: friction cone, "elliptic" or "pyramidal".
        impratio: ratio of frictional to normal constraint impedance.
        noslip_iterations: iterations of the no-slip post-solver (0: off).
        solver: "Newton", "CG" or "PGS".
        iterations: main solver iterations per step (MuJoCo stops earlier at tolerance).
        tolerance: solver tolerance.
        integrator: "implicitfast", "implicit", "Euler" or "RK4".
        solref: contact (timeconst s, damping ratio); MuJoCo raises timeconst to 2 dt.
        solimp: contact impedance (dmin, dmax, width m, midpoint, power).
        condim: contact dimensionality (3: sliding friction only, as pybullet's contacts
            with spinning and rolling friction 0).
        margin: contact margin, m.
        saturation_angle: position error (rad) at which a joint's drive reaches its torque
            limit: kp = limit / saturation_angle.
        drive_damping: drive kv, N m s/rad, or "critical" (2 sqrt(kp armature)).
        substeps: MuJoCo steps per protocol step (MuJoCo's timestep is dt / substeps).
        armature: joint armature: "mjcf" (the MJCF's own) or a number, kg m^2.
    """

    cone: str = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 10
    solver: str = "Newton"
    iterations: int = 50
    tolerance: float = 1e-8
    integrator: str = "implicitfast"
    solref: tuple[float, float] = (0.0084, 1.0)
    solimp: tuple[float, ...] = (0.99, 0.999, 0.001, 0.5, 2.0)
    condim: int = 3
    margin: float = 0.0
    saturation_angle: float = 0.05
    drive_damping: str | float = "critical"
    substeps: int = 4
    armature: str | float = "mjcf"

    def __post_init__(self) -> None:
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"MujocoSettings.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if self.solver not in ("Newton", "CG", "PGS"):
            raise ValueError(f"MujocoSettings.solver must be Newton, CG or PGS, got {self.solver!r}")
        if self.integrator not in ("implicitfast", "implicit", "Euler", "RK4"):
            raise ValueError(f"MujocoSettings.integrator: unknown {self.integrator!r}")
        if len(self.solref) != 2 or len(self.solimp) not in (3, 5):
            raise ValueError("MujocoSettings.solref needs 2 numbers and solimp 3 or 5")
        if int(self.substeps) < 1:
            raise ValueError(f"MujocoSettings.substeps must be >= 1, got {self.substeps}")
        if not self.saturation_angle > 0:
            raise ValueError(f"MujocoSettings.saturation_angle must be > 0, got {self.saturation_angle}")
        # MuJoCo takes most of these without a word and then misbehaves (a negative
        # impratio, zero iterations: contacts that never resolve), so refuse them here.
        for name, low, strict in (("impratio", 0.0, True), ("noslip_iterations", 0, False),
                                  ("iterations", 1, False), ("tolerance", 0.0, False), ("margin", 0.0, False)):
            value = getattr(self, name)
            if not (value > low if strict else value >= low):
                raise ConfigError(f"MujocoSettings.{name} must be {'>' if strict else '>='} {low:g}, got {value!r}")
        if self.condim not in (1, 3, 4, 6):
            raise ConfigError(f"MujocoSettings.condim must be 1, 3, 4 or 6 (MuJoCo's contact dimensions), "
                              f"got {self.condim!r}")
        for name, word in (("drive_damping", "critical"), ("armature", "mjcf")):
            value = getattr(self, name)
            if value != word and (isinstance(value, str) or not value >= 0):
                raise ConfigError(f"MujocoSettings.{name} must be {word!r} or a number >= 0, got {value!r}")

    def to_dict(self) -> dict:
        """JSON-serialisable copy (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict | None) -> MujocoSettings:
        """Inverse of `to_dict`; unknown keys raise ValueError naming them."""
        values = dict(values or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"MujocoSettings: unknown fields {unknown}; known: {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def replace(self, **changes) -> MujocoSettings:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def _f(values) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.ravel(values))


def hand_mjcf(protocol: SimProtocol, settings: MujocoSettings) -> tuple[str, list[str], list[str]]:
    """MJCF fragments of the hand: (asset lines, worldbody lines, actuator lines).

    The hand's bodies, inertias, joints and limits come from the compiled gymnasium-
    robotics model (`load_shadowhand_assets`), under a mocap body `hand_root` (the hand
    root frame, see effgrasp.hand.assets); the collision geoms are the hulls of the
    pybullet URDF or the MJCF's capsules (`protocol.collision`).
    """
    from effgrasp.hand.assets import load_shadowhand_assets
    from effgrasp.sim.urdf import hand_urdf

    assets = load_shadowhand_assets()
    model = assets.model
    by_name = {bg.name: bg for bg in assets.bodies}
    urdf_dir = Path(hand_urdf("hulls").path).parent if protocol.collision == "hulls" else None
    asset_lines: list[str] = []
    body_lines: dict[int, list[str]] = {}
    children: dict[int, list[int]] = {}
    hand_ids = [b for b in range(model.nbody) if model.body(b).name in by_name]
    armature = settings.armature
    for b in hand_ids:
        name = model.body(b).name
        link = name.removeprefix(PREFIX)
        parent = int(model.body_parentid[b])
        if name == PREFIX + "wrist":
            pos, parent = np.zeros(3), -1  # the root frame sits at the wrist offset
        else:
            pos = np.asarray(model.body_pos[b], dtype=np.float64)
        children.setdefault(parent, []).append(b)
        mass = max(float(model.body_mass[b]), 1e-4)
        inertia = np.maximum(np.asarray(model.body_inertia[b], dtype=np.float64), 1e-8)
        lines = [
            f'<body name="{link}" pos="{_f(pos)}" quat="{_f(model.body_quat[b])}">',
            f'<inertial pos="{_f(model.body_ipos[b])}" quat="{_f(model.body_iquat[b])}" mass="{mass:.9g}" '
            f'diaginertia="{_f(inertia)}"/>',
        ]
        for j in range(model.njnt):
            if int(model.jnt_bodyid[j]) != b:
                continue
            lo, hi = (float(x) for x in model.jnt_range[j])
            arm = float(model.dof_armature[model.jnt_dofadr[j]]) if armature == "mjcf" else float(armature)
            lines.append(
                f'<joint name="{model.joint(j).name.removeprefix(PREFIX)}" type="hinge" axis="{_f(model.jnt_axis[j])}" '
                f'range="{lo:.9g} {hi:.9g}" limited="true" armature="{arm:.9g}" damping="0"/>'
            )
        if urdf_dir is not None:
            hull = urdf_dir / f"{link}_hull.obj"
            if hull.is_file():
                asset_lines.append(f'<mesh name="hull_{link}" file="{hull}"/>')
                lines.append(f'<geom name="c_{link}" class="hand" type="mesh" mesh="hull_{link}"/>')
        else:
            for c in by_name[name].collision:
                gtype = c["type"]
                if gtype not in ("capsule", "box", "sphere"):
                    raise ValueError(f"collision geom {c['name']} of type {gtype} is not supported")
                size = np.asarray(c["size"], dtype=np.float64)
                size = size[:1] if gtype == "sphere" else size[:2] if gtype == "capsule" else size[:3]
                lines.append(
                    f'<geom class="hand" type="{gtype}" size="{_f(size)}" pos="{_f(c["pos"])}" quat="{_f(c["quat"])}"/>'
                )
        body_lines[b] = lines

    def emit(b: int) -> list[str]:
        out = list(body_lines[b])
        for child in children.get(b, []):
            out += emit(child)
        out.append("</body>")
        return out

    world = ['<body name="hand_root" mocap="true">']
    for root in children.get(-1, []):
        world += emit(root)
    world.append("</body>")
    actuators = [
        f'<position name="a_{n}" joint="{n}" kp="0" kv="0" forcerange="-1 1" forcelimited="true"/>'
        for n in assets.joint_names
    ]
    return "\n".join(asset_lines), world, actuators


def object_parts(mesh) -> list[np.ndarray]:
    """The vertices of each convex part of `mesh`: the parts of the OBJ pybullet loads
    (`effgrasp.sim.decomposition.convex_parts_file`), one array per part, one MuJoCo mesh
    geom each (`decomposition.read_parts_file` says why the file is not read by trimesh)."""
    from effgrasp.sim.decomposition import convex_parts_file, read_parts_file

    path, _ = convex_parts_file(mesh)
    return read_parts_file(path)


def _object_mjcf(parts: list, center: np.ndarray, mass: float, inertia: np.ndarray) -> tuple[str, list[str]]:
    assets, body = [], [
        f'<body name="object" pos="{_f(center)}">',
        '<freejoint name="object_free"/>',
        f'<inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{_f(inertia)}"/>',
    ]
    for i, part in enumerate(parts):
        verts = np.asarray(part, dtype=np.float64) - center
        assets.append(f'<mesh name="object_part{i}" vertex="{_f(verts)}"/>')
        body.append(f'<geom name="object_part{i}" class="object" type="mesh" mesh="object_part{i}"/>')
    body.append("</body>")
    return "\n".join(assets), body


def torque_limits(protocol: SimProtocol) -> np.ndarray:
    """(24,) the torque cap of each joint, N m, as the pybullet grip applies it."""
    if hasattr(protocol, "torque_limits"):
        return np.asarray(protocol.torque_limits(), dtype=np.float64)
    return np.full(24, float(protocol.joint_max_force))  # a protocol without the bounded grip


class _ObjectModel:
    """One compiled MjModel (hand + one object) and its MjData."""

    def __init__(self, xml: str, mass: float, inertia: np.ndarray, center: np.ndarray, radius: float,
                 protocol: SimProtocol, settings: MujocoSettings, joint_names: tuple[str, ...],
                 link_names: tuple[str, ...]) -> None:
        import mujoco

        self.model = mujoco.MjModel.from_xml_string(xml)
        m = self.model
        self.data = mujoco.MjData(m)
        self.mass, self.center, self.radius = mass, center, radius
        self.obj_body = m.body("object").id
        jnt = m.joint("object_free").id
        self.obj_qpos = int(m.jnt_qposadr[jnt])
        self.obj_dof = int(m.jnt_dofadr[jnt])
        self.inertia = inertia
        self.hand_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in joint_names])
        self.hand_dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in joint_names])
        self.act = np.array([m.actuator("a_" + n).id for n in joint_names])
        # Position drives (see the module docstring): saturate at the torque limit once
        # `saturation_angle` short of the target, critically damped.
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
            finger = m.body(int(m.geom_bodyid[g])).name[:2].upper()
            if finger in FINGER_PREFIXES:
                self.finger_of_geom[g] = finger


_LOG = logging.getLogger("effgrasp.sim.mujoco")


def _route_warnings(mujoco) -> None:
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
        self._finger_cols = np.array([k for k, n in enumerate(self.joint_names) if n.startswith(FINGER_PREFIXES)])
        self._finger_groups = [
            np.array([k for k, n in enumerate(self.joint_names) if n.startswith(f)]) for f in FINGER_PREFIXES
        ]
        self._hand_assets, self._hand_body, self._actuators = hand_mjcf(self.protocol, settings)
        self._models: dict[str, _ObjectModel] = {}
        self.description = {
            "engine": "mujoco",
            "mujoco_version": mujoco.__version__,
            "settings": settings.to_dict(),
            "collision": self.protocol.collision,
        }

    # -- model --------------------------------------------------------------------
    def _xml(self, object_assets: str, object_body: list[str]) -> str:
        pr, s = self.protocol, self.settings
        solimp = _f(s.solimp)
        flags = ""
        return "\n".join(
            [
                '<mujoco model="effgrasp_grasp_test">',
                '<compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
                f'<option timestep="{pr.dt / int(s.substeps):.12g}" gravity="{_f(pr.gravity)}" integrator="{s.integrator}" '
                f'cone="{s.cone}" impratio="{s.impratio:.9g}" noslip_iterations="{int(s.noslip_iterations)}" '
                f'solver="{s.solver}" iterations="{int(s.iterations)}" tolerance="{s.tolerance:.3g}">{flags}</option>',
                "<default>",
                # Hand: contype 1 / conaffinity 2, object: 2 / 1, so hand-hand pairs never collide
                # (no self-collision, as in pybullet) and every hand-object pair does.
                f'<default class="hand"><geom contype="1" conaffinity="2" condim="{s.condim}" '
                f'friction="{pr.friction:.9g} 0 0" solref="{_f(s.solref)}" solimp="{solimp}" margin="{s.margin:.9g}" '
                'density="0"/></default>',
                f'<default class="object"><geom contype="2" conaffinity="1" condim="{s.condim}" '
                f'friction="{pr.friction:.9g} 0 0" solref="{_f(s.solref)}" solimp="{solimp}" margin="{s.margin:.9g}" '
                'density="0"/></default>',
                "</default>",
                "<asset>",
                self._hand_assets,
                object_assets,
                "</asset>",
                "<worldbody>",
                *self._hand_body,
                *object_body,
                "</worldbody>",
                "<actuator>",
                *self._actuators,
                "</actuator>",
                "</mujoco>",
            ]
        )

    def register_object(self, key: str, mesh) -> None:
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
        center = np.asarray(mesh.center_mass, dtype=np.float64)
        mass = self.protocol.object_density * float(mesh.volume)
        inertia = np.maximum(
            self.protocol.object_density * np.diag(np.asarray(mesh.moment_inertia, dtype=np.float64)), 1e-12
        )
        radius = float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max())
        assets, body = _object_mjcf(parts, center, mass, inertia)
        self._models[key] = _ObjectModel(self._xml(assets, body), mass, inertia, center, radius, self.protocol,
                                         self.settings, self.joint_names, self.link_names)

    # -- one grasp --------------------------------------------------------------------
    def _reset(self, om: _ObjectModel, t: np.ndarray, rot: np.ndarray, q: np.ndarray) -> None:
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

    def link_frames_of(self, om: _ObjectModel) -> np.ndarray:
        """(L, 4, 4) world frames of the hand links, `link_names` order."""
        d = om.data
        frames = np.tile(np.eye(4), (len(om.link_bodies), 1, 1))
        frames[:, :3, :3] = d.xmat[om.link_bodies].reshape(-1, 3, 3)
        frames[:, :3, 3] = d.xpos[om.link_bodies]
        return frames

    def _squeeze_targets(self, om: _ObjectModel, q: np.ndarray) -> np.ndarray:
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
        if not rows:
            return q.copy()
        jac = np.concatenate(rows)
        push = np.concatenate(pushes)
        damping = 1e-4
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(len(push)), push)
        dq = np.clip(dq, -pr.squeeze_max_angle, pr.squeeze_max_angle)
        return np.clip(q + dq, self.lower, self.upper)

    def _grip_targets(self, om: _ObjectModel, q: np.ndarray) -> np.ndarray:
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
        closing = np.asarray(pr.grip_closing, dtype=np.float64)
        dq = np.zeros_like(q)
        for finger, cols in zip(FINGER_PREFIXES, self._finger_groups):
            if finger in fingers:
                dq[cols] = pr.grip_angle * closing[cols]
        return np.clip(q + dq, self.lower, self.upper)

    def _steps(self, om: _ObjectModel, n: int, force: np.ndarray | None, ramp: tuple | None = None) -> None:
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

    def _com(self, om: _ObjectModel) -> tuple[np.ndarray, float]:
        d = om.data
        a = om.obj_dof
        return d.qpos[om.obj_qpos : om.obj_qpos + 3].copy(), float(np.linalg.norm(d.qvel[a : a + 3]))

    def _check(self, om: _ObjectModel, pos: np.ndarray, speed: float) -> str | None:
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

    def _save(self, om: _ObjectModel) -> np.ndarray:
        mj = self.mj
        spec = mj.mjtState.mjSTATE_INTEGRATION
        out = np.empty(mj.mj_stateSize(om.model, spec))
        mj.mj_getState(om.model, om.data, out, spec)
        return out

    def _restore(self, om: _ObjectModel, saved: np.ndarray) -> None:
        mj = self.mj
        mj.mj_setState(om.model, om.data, saved, mj.mjtState.mjSTATE_INTEGRATION)
        mj.mj_forward(om.model, om.data)

    def close(self) -> None:
        """Drop the compiled models."""
        self._models.clear()

