"""Rotation helpers for the 6D rotation representation of the hand state.

The state stores the first two columns of the rotation matrix R (Zhou et al., 2019):
`r = [R[:, 0], R[:, 1]]`, six numbers. Any 6-vector maps back to a rotation by
Gram-Schmidt, so a network output or a Gaussian proposal always decodes to a valid R.
"""

from __future__ import annotations

import torch

__all__ = ["rot6d_to_matrix", "matrix_to_rot6d", "random_rotation_matrix", "axis_angle_to_matrix"]


def rot6d_to_matrix(r: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Decode 6D rotations into rotation matrices by Gram-Schmidt.

    Args:
        r: (..., 6) tensor, `[a1, a2]` with a1 = first column, a2 = second column.
        eps: floor on norms, so a degenerate input gives a finite (if arbitrary) R.

    Returns:
        (..., 3, 3) rotation matrices with columns [b1, b2, b1 x b2].

    Raises:
        ValueError: if the last dimension is not 6.
    """
    if r.shape[-1] != 6:
        raise ValueError(f"rot6d_to_matrix expects (..., 6), got shape {tuple(r.shape)}")
    a1, a2 = r[..., 0:3], r[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def matrix_to_rot6d(rot: torch.Tensor) -> torch.Tensor:
    """Encode rotation matrices as their first two columns.

    Args:
        rot: (..., 3, 3) rotation matrices.

    Returns:
        (..., 6) tensor `[R[:, 0], R[:, 1]]`.
    """
    if rot.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_rot6d expects (..., 3, 3), got shape {tuple(rot.shape)}")
    return torch.cat((rot[..., :, 0], rot[..., :, 1]), dim=-1)


def random_rotation_matrix(
    n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Rotations uniform on SO(3) (normalised Gaussian quaternions).

    Args:
        n: number of rotations.
        generator: torch random generator, for reproducibility.
        dtype: output dtype.

    Returns:
        (n, 3, 3) rotation matrices.
    """
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rot = torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(n, 3, 3)
    return rot.to(dtype)


def axis_angle_to_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula.

    Args:
        axis: (..., 3) rotation axes (normalised here).
        angle: (...) angles in radians.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), dim=-1).reshape(*axis.shape[:-1], 3, 3)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device).expand_as(k)
    return eye + s * k + (1 - c) * (k @ k)
