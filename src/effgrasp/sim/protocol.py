"""The simulation protocol: every constant of the grasp test in one dataclass.

Defaults mirror DGA's Isaac Gym protocol (REFERENCE.md, "Evaluation protocol") as far as
pybullet allows; where the two engines differ the field's comment says how the value
maps. The protocol is written into every metrics file (`SimProtocol.to_dict`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from effgrasp.errors import ConfigError
from effgrasp.typed_fields import check_type, field_types, parse_field_value, parse_overrides

__all__ = [
    "DIRECTIONS",
    "CLOSING_DIRECTIONS",
    "GRIPS",
    "LEGACY_GRIP",
    "SHADOWHAND_JOINT_TORQUES",
    "SimProtocol",
    "parse_field_value",
    "parse_overrides",
]

#: The six force directions, in the order they are applied (object frame = world).
DIRECTIONS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("+x", (1.0, 0.0, 0.0)),
    ("-x", (-1.0, 0.0, 0.0)),
    ("+y", (0.0, 1.0, 0.0)),
    ("-y", (0.0, -1.0, 0.0)),
    ("+z", (0.0, 0.0, 1.0)),
    ("-z", (0.0, 0.0, -1.0)),
)


#: Torque limit of each hand joint, N m, in the hand's state order (WRJ1 ... THJ0, the
#: joint order of `effgrasp.hand.assets` and of every grasp file).
#:
#: Source: the actuators of the gymnasium-robotics ShadowHand MJCF that this project
#: simulates (gymnasium_robotics/envs/assets/hand/shared.xml, `<actuator>`: position
#: actuators, gear 1, so `forcerange` is the joint torque): A_WRJ1 4.785, A_WRJ0 2.175;
#: A_{FF,MF,RF,LF}J3 and A_{FF,MF,RF}J2, A_LFJ2, A_LFJ4 0.9; A_{FF,MF,RF,LF}J1 0.7245;
#: A_THJ4 2.3722, A_THJ3 1.45, A_THJ2 0.99, A_THJ1 0.99, A_THJ0 0.81. The distal joints
#: J0 of the four fingers have no actuator in the MJCF: on the real hand one tendon pair
#: drives J1 and J0 together (the MJCF couples them by the fixed tendon T_xxJ1c), so J0
#: gets J1's limit. As a check against the hand's size (Shadow's technical
#: specification: finger length from the tip to the middle of the knuckle 100 mm), 0.9 N m
#: at the knuckle is ~9 N at the tip of a straight finger and 0.7245 N m at the middle
#: joint ~13 N at the tip (55 mm lever), ~100x the test's load (500 N/m^3 x volume:
#: 0.125 N on a 5 x 5 x 10 cm box). (Shadow's specification pages read for this gave
#: dimensions, not joint torques or a fingertip force; the MJCF is the source.)
SHADOWHAND_JOINT_TORQUES: tuple[float, ...] = (
    4.785, 2.175,  # WRJ1, WRJ0
    0.9, 0.9, 0.7245, 0.7245,  # FFJ3, FFJ2, FFJ1, FFJ0
    0.9, 0.9, 0.7245, 0.7245,  # MFJ3 ... MFJ0
    0.9, 0.9, 0.7245, 0.7245,  # RFJ3 ... RFJ0
    0.9, 0.9, 0.9, 0.7245, 0.7245,  # LFJ4, LFJ3 ... LFJ0
    2.3722, 1.45, 0.99, 0.99, 0.81,  # THJ4 ... THJ0
)

#: The closing direction of each joint, hand state order: the flexion joints that curl a
#: finger onto the object, +1 / -1 where flexing raises / lowers the joint: the
#: fingers' J2, J1, J0 (0 straight, 1.57 bent) and the thumb's THJ1 and THJ0 (the
#: MJCF's THJ1: -0.52..0.52, THJ0: -1.57..0, bent to -1.57). 0 for the joints that
#: place a finger rather than close it, which hold their pose: the wrist, the spread
#: J3, the little finger's palm curl LFJ4, the thumb's rotation THJ4, abduction THJ3
#: and hub THJ2 (gripping with THJ4 / THJ3 as well swings the thumb across the palm and
#: pushed the object out of 1 in 8 box wraps, docs/sim_validation.md).
CLOSING_DIRECTIONS: tuple[float, ...] = (
    0.0, 0.0,  # WRJ1, WRJ0
    0.0, 1.0, 1.0, 1.0,  # FFJ3, FFJ2, FFJ1, FFJ0
    0.0, 1.0, 1.0, 1.0,  # MF
    0.0, 1.0, 1.0, 1.0,  # RF
    0.0, 0.0, 1.0, 1.0, 1.0,  # LFJ4, LFJ3 ... LFJ0
    0.0, 0.0, 0.0, 1.0, -1.0,  # THJ4 ... THJ0
)

#: How the fingers are driven before and during the test (field `grip`).
GRIPS = ("torque", "depth")

#: The protocol before the bounded grip, as changes to the defaults
#: (`SimProtocol().replace(**LEGACY_GRIP)`); `from_dict` fills these in for a protocol
#: written before it (no `grip` field), so an old metrics file's protocol reruns as it
#: was run.
LEGACY_GRIP: dict = {"grip": "depth", "joint_position_gain": 0.3}


@dataclass(frozen=True)
class SimProtocol:
    """Constants of the pybullet grasp test (SI units).

    Attributes:
        dt: physics time step, s (DGA: 1/60).
        solver_iterations: pybullet constraint-solver iterations per step.
        substeps: pybullet sub-steps per step (0: none).
        gravity: gravity, m/s^2 (DGA: off).
        friction: combined Coulomb friction of a hand-object contact (DGA: 2.0). Bullet
            multiplies the two bodies' coefficients, so each body gets sqrt(friction).
        object_density: kg/m^3 (mass = density * mesh volume).
        linear_damping, angular_damping: object damping (DGA: 10 / 100). Bullet's
            multibody damping is a force -c * m * v (plus a small quadratic term), the
            same form as PhysX's, so the values carry over.
        joint_position_gain, joint_velocity_gain: pybullet position drives holding the
            joints at their targets (DGA: stiffness 400, damping 400). Bullet's drive is
            a velocity constraint, not a spring: each step it asks for the joint speed
            that removes `joint_position_gain` of the position error, up to the joint's
            torque limit. Measured (docs/sim_validation.md, "The bounded grip"): a
            finger blocked by the object short of its target does not reach its limit;
            its torque settles at a few % of it (0.01-0.04 N m with the defaults),
            growing with the gain, the remaining error and the solver iterations (the
            solver's sequential passes add a bounded impulse per iteration), so the
            drive acts as a soft spring toward the target. Gain 0.05 (0.3 before the
            bounded grip): a gripping finger closes at 0.05 x grip_angle / dt = 0.6
            rad/s at most; with 0.3 (3.6 rad/s) some wraps were flung out (wrap probes
            88 % instead of 100 %). Velocity gain 1.0.
        grip: how the fingers hold the object.
            "torque" (default, the bounded grip): every finger (FF, MF, RF, LF, TH) with
            a point within `squeeze_distance` of the object closes: its flexion joints
            get targets `grip_angle` past the grasp's pose along `grip_closing`, so a
            touching finger keeps pressing for the whole test (2.8-5.1 N of normal
            force in all on the 5 x 5 x 10 cm box wraps after settling, measured),
            instead of reaching its target once the object yields. Every joint is
            capped at its torque limit (`joint_torques` x `torque_scale`): an upper
            bound that the grip does not reach in this test (verdicts identical for
            torque_scale 0.25-2), which bounds what a jammed, penetrating finger can
            push with. Penetration adds no grip: neither the targets nor the caps
            depend on it. Fingers farther away, and the placing joints, hold their
            pose (up to the same limits).
            "depth" (the protocol before issue 11, `LEGACY_GRIP`): the near points are
            pushed `squeeze_depth` (1 mm) inward by one damped-least-squares step in
            the finger joints, and one cap `joint_max_force` (10 N m) holds every
            joint. A finger reaches its target as soon as the object yields ~1 mm and
            then presses with almost nothing (0.1-0.4 N in all on a touching box
            grasp, measured), so touching grasps failed unless they penetrated
            (docs/sim_validation.md).
        grip_angle: "torque" grip: how far past the grasp's pose the gripping joints'
            targets lie, rad (0.2: wrap and power probes hold for 0.2 and 0.4, fewer
            for 0.05 and 0.1; 0.4 lets the lone index finger of the one_finger probe
            hook 2 of 8 objects).
        grip_closing: "torque" grip: closing direction of each joint (+1, -1, 0), hand
            state order (default `CLOSING_DIRECTIONS`: the flexion joints).
        joint_torques: torque limit of each joint, N m, hand state order (default
            `SHADOWHAND_JOINT_TORQUES`: the MJCF actuators' forcerange), "torque" grip.
        torque_scale: "torque" grip: factor on every torque limit (for sweeps).
        joint_max_force: "depth" grip: the torque cap of every joint, N m.
        collision: hand collision model, "hulls" (convex hull of each link's visual
            meshes) or "capsules" (the MJCF's capsules and boxes).
        self_collision: collide hand links with each other (off: grasp datasets and the
            generator do not model self-contact, and the MJCF's capsules overlap at the
            joints).
        squeeze: grip / squeeze before the test (off: every joint holds the grasp's
            pose, with the grip's torque limits).
        squeeze_distance: hand points closer than this to the object count as in
            contact, m (DGA: 5 mm): "torque": their fingers grip; "depth": they are
            pushed.
        squeeze_depth: "depth" grip: how far each near point is pushed along the
            inward normal, m (1 mm: with 3 mm the drives squeezed a flat box 16 cm out
            of a good grasp).
        squeeze_max_angle: "depth" grip: cap on each joint's squeeze offset, rad.
        settle_steps: steps after setting the squeeze targets (DGA: 200).
        force_density: external force per object volume, N/m^3 (DGA: 500).
        force_steps: steps per direction (DGA: 50).
        directions: names of the directions tested, in order (see DIRECTIONS).
        reset_between_directions: restore the settled state before every direction
            (DGA: no reset; the object's pose carries over from one direction to the
            next). With a reset each direction is an independent test.
        max_displacement: a direction passes if the object's centre of mass moves less
            than this during it, m (DGA: 2 cm).
        explosion_speed: an object faster than this (m/s) or a NaN pose marks the grasp
            as a simulation failure (reported in `error`).
        n_hand_points: hand surface points for the penetration depth (DGA: 1536).
        n_object_points: object surface points for the penetration depth (DGA: 4096).
    """

    dt: float = 1.0 / 60.0
    solver_iterations: int = 50
    substeps: int = 0
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction: float = 2.0
    object_density: float = 1000.0
    linear_damping: float = 10.0
    angular_damping: float = 100.0
    joint_position_gain: float = 0.05
    joint_velocity_gain: float = 1.0
    joint_max_force: float = 10.0
    grip: str = "torque"
    grip_angle: float = 0.2
    grip_closing: tuple[float, ...] = CLOSING_DIRECTIONS
    joint_torques: tuple[float, ...] = SHADOWHAND_JOINT_TORQUES
    torque_scale: float = 1.0
    collision: str = "hulls"
    self_collision: bool = False
    squeeze: bool = True
    squeeze_distance: float = 0.005
    squeeze_depth: float = 0.001
    squeeze_max_angle: float = 0.05
    settle_steps: int = 200
    force_density: float = 500.0
    force_steps: int = 50
    directions: tuple[str, ...] = field(
        default_factory=lambda: tuple(name for name, _ in DIRECTIONS)
    )
    reset_between_directions: bool = False
    max_displacement: float = 0.02
    explosion_speed: float = 5.0
    n_hand_points: int = 1536
    n_object_points: int = 4096

    def __post_init__(self) -> None:
        # Lists (JSON, `--set` literals) become tuples, so the protocol stays hashable
        # and compares equal to its round trip.
        for name in ("gravity", "directions", "joint_torques", "grip_closing"):
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        # Types first: a string or a bool where a number belongs would otherwise fail
        # deep inside the engines (math.sqrt, comparisons) with a message naming nothing.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            # A flag written as 0/1 (old `--set squeeze=0`, numpy bools) means what it says;
            # a string such as "false" does not (it was truthy) and is refused below.
            if field_types(type(self))[f.name] is bool and not isinstance(value, bool) and (
                isinstance(value, (numbers.Integral, np.bool_))
            ) and value in (0, 1):
                object.__setattr__(self, f.name, bool(value))
            check_type(type(self).__name__, f.name, getattr(self, f.name), field_types(type(self))[f.name])
        if self.grip not in GRIPS:
            raise ConfigError(f"SimProtocol.grip must be one of {GRIPS}, got {self.grip!r}")
        if len(self.joint_torques) != len(SHADOWHAND_JOINT_TORQUES) or not all(
            math.isfinite(t) and t > 0 for t in self.joint_torques
        ):
            raise ConfigError(
                f"SimProtocol.joint_torques must be {len(SHADOWHAND_JOINT_TORQUES)} positive "
                f"torques (N m, hand joint order), got {self.joint_torques!r}"
            )
        if len(self.grip_closing) != len(CLOSING_DIRECTIONS) or not all(c in (-1, 0, 1) for c in self.grip_closing):
            raise ConfigError(
                f"SimProtocol.grip_closing must be {len(CLOSING_DIRECTIONS)} values of -1, 0 or +1 "
                f"(hand joint order), got {self.grip_closing!r}"
            )
        if not all(math.isfinite(g) for g in self.gravity):
            raise ConfigError(f"SimProtocol.gravity must be 3 finite numbers (m/s^2), got {self.gravity!r}")
        known = {name for name, _ in DIRECTIONS}
        bad = [d for d in self.directions if d not in known]
        if bad:
            raise ConfigError(
                f"SimProtocol.directions: unknown {bad}; known: {sorted(known)}"
            )
        # No direction would make every grasp pass Suc.6 (all() of nothing is True).
        if not self.directions or len(set(self.directions)) != len(self.directions):
            raise ConfigError(
                f"SimProtocol.directions must name at least one direction, each once, got {self.directions!r}"
            )
        if self.collision not in ("hulls", "capsules"):
            raise ConfigError(
                f"SimProtocol.collision must be 'hulls' or 'capsules', got {self.collision!r}"
            )
        for name, (low, strict) in _RANGES.items():
            value = getattr(self, name)
            # `not (value > low)` also refuses NaN; infinities are refused for floats.
            inside = value > low if strict else value >= low
            bound = f"{'>' if strict else '>='} {low:g}"
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"SimProtocol.{name} must be a finite number {bound}, got {value!r}")
            if not inside:
                raise ConfigError(f"SimProtocol.{name} must be {bound}, got {value!r}")

    def torque_limits(self) -> tuple[float, ...]:
        """The torque cap of each joint, N m, hand state order, as the grip applies it."""
        if self.grip == "depth":
            return (float(self.joint_max_force),) * len(self.joint_torques)
        return tuple(float(t) * float(self.torque_scale) for t in self.joint_torques)

    def to_dict(self) -> dict:
        """JSON-serialisable copy (tuples become lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, values: dict) -> SimProtocol:
        """Inverse of `to_dict`; unknown keys raise ConfigError (a ValueError) naming them.

        A complete protocol written before the bounded grip (it has `squeeze_depth` but
        no `grip`) loads as the protocol it was: `LEGACY_GRIP` fills the missing
        fields. Any other missing field takes its default.
        """
        if "grip" not in values and "squeeze_depth" in values:
            values = {**LEGACY_GRIP, **values}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(
                f"SimProtocol: unknown fields {unknown}; known: {sorted(names)}"
            )
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**kwargs)

    @classmethod
    def from_overrides(cls, overrides: Iterable[str], base: SimProtocol | None = None) -> SimProtocol:
        """`base` (default: the defaults) with `FIELD=VALUE` strings applied, as `--set` gives them.

        Each value is parsed by its field's declared type (`parse_field_value`), then the
        protocol's range checks run.

        Args:
            overrides: strings such as ``"dt=0.008333"``, ``"squeeze=no"``, ``"directions=+x,-x"``.
            base: the protocol to change.

        Raises:
            ConfigError: no ``=``, an unknown field, a value of the wrong type or out of range
                (the message names the field and what it accepts).
        """
        base = base or cls()
        changes = parse_overrides(cls, overrides)
        return dataclasses.replace(base, **changes) if changes else base

    def replace(self, **changes) -> SimProtocol:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


#: Lower bounds of the numeric fields: (bound, strict). Where a bound is 0 and not
#: strict, 0 is meaningful (no damping, no force, no substeps, squeeze off).
_RANGES: dict[str, tuple[float, bool]] = {
    "dt": (0.0, True),
    "solver_iterations": (0, False),
    "substeps": (0, False),
    "friction": (0.0, False),  # pybullet gets sqrt(friction) per body
    "object_density": (0.0, True),
    "linear_damping": (0.0, False),
    "angular_damping": (0.0, False),
    "joint_position_gain": (0.0, False),
    "joint_velocity_gain": (0.0, False),
    "joint_max_force": (0.0, True),
    "grip_angle": (0.0, False),
    "torque_scale": (0.0, True),
    "squeeze_distance": (0.0, False),
    "squeeze_depth": (0.0, False),
    "squeeze_max_angle": (0.0, False),
    "settle_steps": (0, False),
    "force_density": (0.0, False),
    "force_steps": (0, False),
    "max_displacement": (0.0, True),
    "explosion_speed": (0.0, True),
    "n_hand_points": (1, False),
    "n_object_points": (1, False),
}
