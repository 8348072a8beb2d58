"""Per-dimension linear normalisation of states to [-1, 1], and DGA's fixed bounds."""

from __future__ import annotations

import torch

__all__ = ["normalize", "denormalize", "DGA_JOINT_LOWER", "DGA_JOINT_UPPER", "DGA_TRANSLATION_LOWER",
           "DGA_TRANSLATION_UPPER"]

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
