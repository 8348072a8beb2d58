"""Forward-kinematics throughput of the ShadowHand model."""

from __future__ import annotations

import torch

from ..hand import ShadowHand, random_rotation_matrix
from .timing import median_seconds

__all__ = ["run"]


def run(batch: int = 1024, n_surface_points: int = 2048, device: str = "cpu", repeats: int = 10) -> dict:
    """Time FK alone, FK + surface points, and FK + keypoints at one batch size.

    Args:
        batch: hand states per call.
        n_surface_points: surface points per hand.
        device: torch device.
        repeats: timed calls (median reported).

    Returns:
        JSON-serialisable dict; `*_states_per_s` are hand states per second.
    """
    hand = ShadowHand(device=device, n_surface_points=n_surface_points)
    g = torch.Generator().manual_seed(0)
    lo, hi = hand.joint_limits[:, 0].cpu(), hand.joint_limits[:, 1].cpu()
    q = lo + (hi - lo) * torch.rand(batch, hand.n_joints, generator=g)
    h = hand.make_state(0.1 * torch.randn(batch, 3, generator=g), random_rotation_matrix(batch, generator=g), q)
    h = h.to(device)
    with torch.no_grad():
        fk = median_seconds(lambda: hand.link_transforms(h), repeats)
        surf = median_seconds(lambda: hand.surface_points(h), repeats)
        kp = median_seconds(lambda: hand.keypoints(h), repeats)
    return {
        "batch": batch,
        "n_surface_points": hand.n_surface_points,
        "device": device,
        "fk_ms": 1e3 * fk,
        "fk_states_per_s": batch / fk,
        "surface_points_ms": 1e3 * surf,
        "surface_points_states_per_s": batch / surf,
        "keypoints_ms": 1e3 * kp,
        "keypoints_states_per_s": batch / kp,
    }
