"""ShadowHand kinematics, state layout, normalisation and hand point sets."""

from .assets import load_shadowhand_assets, shadowhand_mjcf_path
from .clusters import ClusterLayout
from .description import HandDescription, KeypointSpec, from_gymnasium_mjcf, from_urdf
from .model import HandModel, ShadowHand
from .normalization import DEFAULT_TRANSLATION_BOUNDS
from .points import HandPoints
from .rotation import axis_angle_to_matrix, matrix_to_rot6d, random_rotation_matrix, rot6d_to_matrix

__all__ = [
    "ClusterLayout",
    "DEFAULT_TRANSLATION_BOUNDS",
    "HandDescription",
    "HandModel",
    "HandPoints",
    "KeypointSpec",
    "ShadowHand",
    "axis_angle_to_matrix",
    "from_gymnasium_mjcf",
    "from_urdf",
    "load_shadowhand_assets",
    "matrix_to_rot6d",
    "random_rotation_matrix",
    "rot6d_to_matrix",
    "shadowhand_mjcf_path",
]
