"""The grasp state's rotation in numpy, for the simulators (torch's is effgrasp.hand.rotation).

A state's r is the 6D rotation [R[:,0], R[:,1]] (see DESIGN.md, "State layout"); the
engines need it as a matrix (MuJoCo, the probes) or as pybullet's (x, y, z, w) quaternion.
"""

from __future__ import annotations

import numpy as np

__all__ = ["matrix_to_quat_xyzw", "rot6d_to_matrix_np"]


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
