"""The hand state layout: `h = [t (3, m), r (6, first two columns of R), q (J, rad)]`, D = 9 + J.

Checks, splits and assembles states; `HandModel` exposes these as methods bound to its
joint count, device and dtype.
"""

from __future__ import annotations

import torch

from .rotation import matrix_to_rot6d, rot6d_to_matrix

__all__ = ["check_state", "make_state", "rest_state", "split_state"]


def check_state(h: torch.Tensor, n_joints: int, device: torch.device, dtype: torch.dtype,
                allow_nan: bool = False) -> torch.Tensor:
    """Validate a state tensor and move it to `device` and `dtype`.

    Args:
        h: (..., D) states, D = 9 + n_joints (any array-like).
        n_joints: J.
        device, dtype: where and as what the states are returned.
        allow_nan: accept NaN/inf entries.

    Returns:
        (..., D) tensor.

    Raises:
        ValueError: if the last dimension is not D, or (unless allowed) h has NaN/inf.
    """
    dim = 9 + n_joints
    if not isinstance(h, torch.Tensor):
        h = torch.as_tensor(h)
    if h.ndim == 0 or h.shape[-1] != dim:
        raise ValueError(f"hand state must be shaped (..., {dim}) "
                         f"[t(3), rot6d(6), q({n_joints})], got {tuple(h.shape)}")
    h = h.to(device=device, dtype=dtype)
    if not allow_nan and not bool(torch.isfinite(h).all()):
        rows = torch.nonzero(~torch.isfinite(h.reshape(-1, dim)).all(-1)).flatten()[:10].tolist()
        raise ValueError(f"hand state has NaN/inf values (flattened rows {rows})")
    return h


def split_state(h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., D) -> translation (..., 3), rotation matrix (..., 3, 3), joints (..., J)."""
    return h[..., :3], rot6d_to_matrix(h[..., 3:9]), h[..., 9:]


def make_state(translation: torch.Tensor, rotation: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """Assemble states from translation (..., 3), rotation (..., 3, 3), joints (..., J)."""
    return torch.cat([translation, matrix_to_rot6d(rotation), joints], dim=-1)


def rest_state(joint_limits: torch.Tensor, n: int = 1) -> torch.Tensor:
    """(n, D) states at the origin, identity rotation, joints at zero clamped into
    `joint_limits` (J, 2) (an open, flat hand), in the limits' dtype and device."""
    dtype, device = joint_limits.dtype, joint_limits.device
    q = torch.zeros(n, joint_limits.shape[0], dtype=dtype, device=device)
    q = torch.maximum(torch.minimum(q, joint_limits[:, 1]), joint_limits[:, 0])
    rot = torch.eye(3, dtype=dtype, device=device).expand(n, 3, 3)
    return make_state(torch.zeros(n, 3, dtype=dtype, device=device), rot, q)
