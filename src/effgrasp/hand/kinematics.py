"""Batched forward kinematics of a hand state: the chain's frames placed in the object frame.

`HandModel` poses its point sets from these: the base (t, R) of each state composed with
every chain frame that pytorch-kinematics computes from the joints.
"""

from __future__ import annotations

import torch

from .state import split_state

__all__ = ["chain_frames", "frames_in_object", "transforms_in_object"]


def chain_frames(chain, chain_perm: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Base rotation (N, 3, 3), base translation (N, 3) and chain frames (F, N, 4, 4).

    Args:
        chain: the pytorch-kinematics chain.
        chain_perm: (J,) state joint index of each chain joint, in chain order.
        h: (N, D) flat states.
    """
    t, rot, q = split_state(h)
    frames = chain.forward_kinematics_tensor(q[:, chain_perm])
    return rot, t, frames


def frames_in_object(rot: torch.Tensor, t: torch.Tensor, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotations (L, N, 3, 3) and translations (L, N, 3) of chain frames (L, N, 4, 4) in
    the object frame, the base rotation (N, 3, 3) and translation (N, 3) folded in."""
    # einsum, not broadcasting `@`: torch's CPU matmul over broadcast batches of 3x3
    # matrices materialises the expansion and measured ~10x slower here.
    r_w = torch.einsum("nij,lnjk->lnik", rot, frames[..., :3, :3])
    t_w = torch.einsum("nij,lnj->lni", rot, frames[..., :3, 3]) + t.unsqueeze(0)
    return r_w, t_w


def transforms_in_object(rot: torch.Tensor, t: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """Homogeneous transforms (F, N, 4, 4) of chain frames (F, N, 4, 4) in the object
    frame, under the base rotation (N, 3, 3) and translation (N, 3)."""
    base = torch.eye(4, dtype=rot.dtype, device=rot.device).repeat(rot.shape[0], 1, 1)
    base[:, :3, :3], base[:, :3, 3] = rot, t
    return torch.einsum("nij,fnjk->fnik", base, frames)
