"""The simulation protocol: every constant of the grasp test in one dataclass.

Defaults mirror DGA's Isaac Gym protocol (REFERENCE.md, "Evaluation protocol") as far as
pybullet allows; where the two engines differ the field's comment says how the value
maps. The protocol is written into every metrics file (`SimProtocol.to_dict`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

__all__ = ["DIRECTIONS", "SimProtocol"]

#: The six force directions, in the order they are applied (object frame = world).
DIRECTIONS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("+x", (1.0, 0.0, 0.0)),
    ("-x", (-1.0, 0.0, 0.0)),
    ("+y", (0.0, 1.0, 0.0)),
    ("-y", (0.0, -1.0, 0.0)),
    ("+z", (0.0, 0.0, 1.0)),
    ("-z", (0.0, 0.0, -1.0)),
)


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
        joint_position_gain, joint_velocity_gain, joint_max_force: pybullet position
            drives holding the joints at their targets (DGA: stiffness 400, damping 400).
            Bullet's drive is a velocity constraint: the gain is the fraction of the
            position error removed per step, and max_force (N m) caps the torque; a gain
            of 0.3 with 10 N m is far stiffer than any force in this test needs, as the
            400/400 PhysX drive is.
        collision: hand collision model, "hulls" (convex hull of each link's visual
            meshes) or "capsules" (the MJCF's capsules and boxes).
        self_collision: collide hand links with each other (off: grasp datasets and the
            generator do not model self-contact, and the MJCF's capsules overlap at the
            joints).
        squeeze: squeeze the fingers before the test.
        squeeze_distance: hand points closer than this to the object are pushed, m
            (DGA: 5 mm).
        squeeze_depth: how far each such point is pushed along the inward normal, m
            (1 mm: with 3 mm the drives squeezed a flat box 16 cm out of a good grasp,
            see docs/sim_validation.md).
        squeeze_max_angle: cap on each joint's squeeze offset, rad.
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
    joint_position_gain: float = 0.3
    joint_velocity_gain: float = 1.0
    joint_max_force: float = 10.0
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
        known = {name for name, _ in DIRECTIONS}
        bad = [d for d in self.directions if d not in known]
        if bad:
            raise ValueError(
                f"SimProtocol.directions: unknown {bad}; known: {sorted(known)}"
            )
        if not self.dt > 0:
            raise ValueError(f"SimProtocol.dt must be > 0, got {self.dt}")
        if self.collision not in ("hulls", "capsules"):
            raise ValueError(
                f"SimProtocol.collision must be 'hulls' or 'capsules', got {self.collision!r}"
            )
        for name in ("solver_iterations", "settle_steps", "force_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(
                    f"SimProtocol.{name} must be >= 0, got {getattr(self, name)}"
                )

    def to_dict(self) -> dict:
        """JSON-serialisable copy (tuples become lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, values: dict) -> SimProtocol:
        """Inverse of `to_dict`; unknown keys raise ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(
                f"SimProtocol: unknown fields {unknown}; known: {sorted(names)}"
            )
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**kwargs)

    def replace(self, **changes) -> SimProtocol:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)
