"""DGA's physics losses with one object point cloud per grasp (training batches).

`PhysicsEnergy` evaluates many grasps on one object (sampling); a training batch pairs
every grasp with its own object. These are DGA's original forms with per-item clouds:
penetration signed by the nearest object point's normal (max over hand points),
thresholded surface pulling, and the keypoint pair sum.
"""

from __future__ import annotations

import torch

__all__ = ["batched_original_terms"]


def batched_original_terms(hand_points: torch.Tensor, keypoints: torch.Tensor, object_points: torch.Tensor,
                           object_normals: torch.Tensor, spf_threshold: float = 0.02,
                           tau_self: float = 0.02) -> dict[str, torch.Tensor]:
    """DGA's three losses for grasp b on object b.

    Args:
        hand_points: (B, N, 3) hand surface points.
        keypoints: (B, M, 3) hand keypoints.
        object_points: (B, P, 3) each grasp's object points.
        object_normals: (B, P, 3) their outward normals.
        spf_threshold: distances under this count for surface pulling, metres.
        tau_self: self-penetration distance, metres.

    Returns:
        {"erf", "spf", "srf"}: each (B,), differentiable w.r.t. the hand points.
    """
    d = torch.cdist(hand_points, object_points)  # (B, N, P); P is a small training subset
    nearest, idx = d.min(dim=-1)
    gather = idx.unsqueeze(-1).expand(*idx.shape, 3)
    obj_p, obj_n = torch.gather(object_points, 1, gather), torch.gather(object_normals, 1, gather)
    signed = ((hand_points - obj_p) * obj_n).sum(-1)
    erf = torch.relu(-signed).amax(dim=-1)
    close = (nearest < spf_threshold).to(nearest.dtype)
    spf = (nearest * close).sum(-1) / (close.sum(-1) + 1e-5)
    kd = torch.cdist(keypoints, keypoints)
    m = keypoints.shape[-2]
    off_diagonal = ~torch.eye(m, dtype=torch.bool, device=keypoints.device)
    srf = (torch.relu(tau_self - kd) * off_diagonal).sum(dim=(-2, -1))
    return {"erf": erf, "spf": spf, "srf": srf}
