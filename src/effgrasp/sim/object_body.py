"""The object as a rigid body, the same numbers in both engines.

Mass = density x mesh volume, centre of mass and diagonal inertia from the mesh, and the
radius about the centre of mass; pybullet's `SimWorld` and MuJoCo's `MujocoWorld` build
their object bodies from one `ObjectBody`, so the engines simulate the same body.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ObjectBody"]


@dataclass(frozen=True)
class ObjectBody:
    """Mass properties of an object of uniform density.

    Attributes:
        center: (3,) centre of mass in the object frame, m.
        mass: kg.
        inertia: (3,) diagonal of the inertia tensor about the CoM, object frame, kg m^2,
            each at least 1e-12.
        radius: largest distance of a mesh vertex from the CoM, m.
    """

    center: np.ndarray
    mass: float
    inertia: np.ndarray
    radius: float

    @classmethod
    def from_mesh(cls, mesh: Any, density: float) -> ObjectBody:
        """The body of `mesh` at `density`.

        Args:
            mesh: watertight trimesh.Trimesh, metres, object frame.
            density: kg/m^3 (`SimProtocol.object_density`).
        """
        center = np.asarray(mesh.center_mass, dtype=np.float64)
        mass = density * float(mesh.volume)
        # Diagonal of the inertia tensor about the CoM in the object frame (the off-
        # diagonal terms are dropped: with angular damping 100 rotations barely matter).
        inertia = density * np.diag(np.asarray(mesh.moment_inertia, dtype=np.float64))
        # Radius of the object about its CoM: bounds how far a rotation moves its surface.
        radius = float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max())
        return cls(center, mass, np.maximum(inertia, 1e-12), radius)
