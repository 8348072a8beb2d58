"""Per-dimension linear normalisation of states to [-1, 1]: the bounds, the maps, DGA's bounds."""

from __future__ import annotations

import torch

__all__ = ["normalize", "denormalize", "state_bounds", "check_bounds", "DEFAULT_TRANSLATION_BOUNDS",
           "DGA_JOINT_LOWER", "DGA_JOINT_UPPER", "DGA_TRANSLATION_LOWER", "DGA_TRANSLATION_UPPER"]

#: Default translation bounds (metres, per axis) for normalisation when no dataset
#: bounds are given: the root frame sits ~8 cm behind the palm centre and objects are
#: up to ~20 cm across, so +-0.3 m covers every grasp with margin.
DEFAULT_TRANSLATION_BOUNDS = (-0.3, 0.3)

# DGA's bounds (../shared/REFERENCE.md): joint limits of its sr_grasp_description URDF and
# the translation range of its datasets (in its own root frame).
DGA_JOINT_LOWER = (-0.5235988, -0.7853982, -0.43633232, 0.0, 0.0, 0.0, -0.43633232, 0.0, 0.0, 0.0, -0.43633232,
                   0.0, 0.0, 0.0, 0.0, -0.43633232, 0.0, 0.0, 0.0, -1.047, 0.0, -0.2618, -0.5237, 0.0)
DGA_JOINT_UPPER = (0.17453292, 0.61086524, 0.43633232, 1.5707964, 1.5707964, 1.5707964, 0.43633232, 1.5707964,
                   1.5707964, 1.5707964, 0.43633232, 1.5707964, 1.5707964, 1.5707964, 0.6981317, 0.43633232,
                   1.5707964, 1.5707964, 1.5707964, 1.047, 1.309, 0.2618, 0.5237, 1.0)
DGA_TRANSLATION_LOWER = (-0.13128923, -0.10665303, -0.45753425)
DGA_TRANSLATION_UPPER = (0.12772022, 0.22954416, -0.21764427)


def normalize(h: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Map `h (..., D)` linearly so that `lower (D,)` -> -1 and `upper (D,)` -> +1."""
    return 2.0 * (h - lower) / (upper - lower) - 1.0


def denormalize(x: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Inverse of `normalize`: `x (..., D)` -> states."""
    return (x + 1.0) * 0.5 * (upper - lower) + lower


def state_bounds(joint_limits: torch.Tensor, translation_bounds=None,
                 joint_bounds=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The per-dimension bounds of a state that `normalize` maps to [-1, 1].

    The rotation's six numbers keep [-1, 1] (they are unit-column entries already).

    Args:
        joint_limits: (J, 2) joint limits; the bounds take its dtype and device.
        translation_bounds: (lo, hi) scalars for all axes, or a (2, 3) array-like
            [[lo_x, lo_y, lo_z], [hi_x, hi_y, hi_z]]. None: `DEFAULT_TRANSLATION_BOUNDS`.
        joint_bounds: (J, 2) array-like [lower, upper] per joint. None: `joint_limits`.

    Returns:
        lower (D,), upper (D,) with D = 9 + J (`check_bounds` checks their order).

    Raises:
        ValueError: if a bound has the wrong shape.
    """
    dtype, device, n_joints = joint_limits.dtype, joint_limits.device, joint_limits.shape[0]
    tb = torch.as_tensor(DEFAULT_TRANSLATION_BOUNDS if translation_bounds is None else translation_bounds,
                         dtype=dtype, device=device)
    if tb.shape == (2,):
        tb = tb[:, None].expand(2, 3)
    if tb.shape != (2, 3):
        raise ValueError(f"translation_bounds must be (lo, hi) or shaped (2, 3), got {tuple(tb.shape)}")
    jb = joint_limits if joint_bounds is None else torch.as_tensor(joint_bounds, dtype=dtype, device=device)
    if jb.shape != (n_joints, 2):
        raise ValueError(f"joint_bounds must be shaped ({n_joints}, 2), got {tuple(jb.shape)}")
    ones = torch.ones(6, dtype=dtype, device=device)
    return torch.cat([tb[0], -ones, jb[:, 0]]), torch.cat([tb[1], ones, jb[:, 1]])


def check_bounds(lower: torch.Tensor, upper: torch.Tensor) -> None:
    """Raise ValueError naming the state dims where `lower (D,)` >= `upper (D,)`."""
    if not bool((upper > lower).all()):
        bad = torch.nonzero(upper <= lower).flatten().tolist()
        raise ValueError(f"normalisation bounds have lower >= upper at state dims {bad}")
