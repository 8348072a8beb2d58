"""MuJoCo's own constants of the grasp test, checked when made (the shared ones: `SimProtocol`).

`MujocoSettings` is what `evaluate(..., engine="mujoco", engine_settings=...)`,
`effgrasp-eval --engine mujoco` and the metrics JSON carry (`to_dict` / `from_dict`).
Why the defaults are what they are (elliptic cones, impratio, no-slip iterations, the
stiff contacts, the drives' saturation angle and sub-steps): effgrasp.sim.mujoco_world.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from effgrasp.errors import ConfigError

__all__ = ["MujocoSettings"]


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

    Raises:
        ValueError, ConfigError: a field MuJoCo does not know or would misbehave with.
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable copy (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> MujocoSettings:
        """Inverse of `to_dict`; unknown keys raise ValueError naming them."""
        values = dict(values or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"MujocoSettings: unknown fields {unknown}; known: {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def replace(self, **changes: Any) -> MujocoSettings:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)
