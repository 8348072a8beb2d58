"""The three physics energies, in the paper's forms (EFF) and DGA's original forms.

All functions take point sets of posed hands with any leading shape `(...)` (e.g.
(B, K) grasps x proposals) and return one value per hand, shaped `(...)`, in metres
(distances) or sums of metres. They are differentiable and loop over nothing but
fixed, small dimensions.

Paper references (../shared/paper/eff-grasp.tex, Sec. 2.2):
- Eq. 7  ERF = max_j ReLU(-SDF(p_j, O)).
- Eq. 8  SPF = ||c_hand - c_obj|| + (1/K) sum_{Top-K} ||p_k - NN(p_k, P_obj)||.
- Eq. 9  SRF = sum_{(i,j) in Pairs} max(0, tau_self - d_ij).
"""

from __future__ import annotations

import torch

from ..objects.surface import nearest_points

__all__ = [
    "erf_eff",
    "spf_eff",
    "srf_eff",
    "erf_original",
    "spf_original",
    "srf_original",
    "nearest_point_distance",
]


def nearest_point_distance(query: torch.Tensor, cloud: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance from each query point to its nearest cloud point, and that point's index.

    Delegates to `effgrasp.objects.surface.nearest_points` (a k-d tree on the CPU, where
    it measured ~70x faster than chunked cdist, and chunked cdist on GPUs); the distance
    is recomputed from the chosen point, so it is exact and differentiable.

    Args:
        query: (..., Q, 3) points.
        cloud: (P, 3) points (the object's point cloud).

    Returns:
        distance (..., Q) and index (..., Q) into `cloud`.
    """
    return nearest_points(query, cloud)


def erf_eff(hand_sdf: torch.Tensor) -> torch.Tensor:
    """External-penetration repulsion, paper Eq. 7: the deepest hand point's depth.

    Args:
        hand_sdf: (..., N) object SDF at the hand surface points (negative inside).

    Returns:
        (...) max_j ReLU(-SDF(p_j)), metres.
    """
    return torch.relu(-hand_sdf).amax(dim=-1)


def spf_eff(
    hand_points: torch.Tensor,
    hand_sdf: torch.Tensor,
    hand_centre: torch.Tensor,
    object_points: torch.Tensor,
    object_centre: torch.Tensor,
    top_k: int,
    index: torch.Tensor | None = None,
) -> torch.Tensor:
    """Surface pulling, paper Eq. 8: global centre attraction plus Top-K contact refinement.

    The Top-K hand points closest to the object are chosen by |SDF| (already computed
    for the ERF, and equal to the point-cloud distance up to the cloud's spacing); only
    those K points then get the exact nearest-neighbour distance to the object points
    of Eq. 8, which keeps the cost at K (not N) distance rows per hand.

    Args:
        hand_points: (..., N, 3) hand surface points.
        hand_sdf: (..., N) object SDF at those points.
        hand_centre: (..., 3) c_hand.
        object_points: (P, 3) object point cloud.
        object_centre: (3,) c_obj.
        top_k: K.
        index: (..., W) when `hand_sdf` holds W candidates (`effgrasp.energy.cull`) rather
            than all N points: each column's index into the N hand points.

    Returns:
        (...) energy, metres.
    """
    k = min(top_k, hand_points.shape[-2], hand_sdf.shape[-1])
    idx = hand_sdf.abs().topk(k, dim=-1, largest=False).indices  # (..., K)
    if index is not None:
        idx = torch.gather(index, -1, idx)
    chosen = torch.gather(hand_points, -2, idx.unsqueeze(-1).expand(*idx.shape, 3))
    nn_dist, _ = nearest_point_distance(chosen, object_points)
    return (hand_centre - object_centre).norm(dim=-1) + nn_dist.mean(dim=-1)


def srf_eff(keypoints: torch.Tensor, pair_mask: torch.Tensor, tau_self: float) -> torch.Tensor:
    """Self-penetration repulsion, paper Eq. 9.

    Args:
        keypoints: (..., M, 3) hand keypoints.
        pair_mask: (M, M) bool, True for the pairs that count (i < j, not rigid/adjacent).
        tau_self: safety distance, metres.

    Returns:
        (...) sum over pairs of max(0, tau_self - d_ij), metres.
    """
    d = torch.cdist(keypoints, keypoints)  # (..., M, M)
    return (torch.relu(tau_self - d) * pair_mask).sum(dim=(-2, -1))


def erf_original(
    hand_points: torch.Tensor, object_points: torch.Tensor, object_normals: torch.Tensor,
    nearest: torch.Tensor | None = None,
) -> torch.Tensor:
    """DGA's penetration: sign of each hand point from its nearest object point's normal.

    Args:
        hand_points: (..., N, 3).
        object_points: (P, 3).
        object_normals: (P, 3) outward unit normals.
        nearest: (..., N) each hand point's nearest object point, when already searched.

    Returns:
        (...) max over hand points of the signed penetration, ReLU'd, metres (DGA then
        averages over the batch; we return the per-grasp value).
    """
    idx = nearest if nearest is not None else nearest_point_distance(hand_points, object_points)[1]
    nearest, normal = object_points[idx], object_normals[idx]
    signed = ((hand_points - nearest) * normal).sum(-1)  # negative: behind the surface
    return torch.relu(-signed).amax(dim=-1)


def spf_original(hand_points: torch.Tensor, object_points: torch.Tensor, threshold: float = 0.02,
                 distance: torch.Tensor | None = None) -> torch.Tensor:
    """DGA's thresholded surface pulling: mean distance of the hand points within `threshold`.

    Args:
        hand_points: (..., N, 3).
        object_points: (P, 3).
        threshold: only distances under this count, metres (0.02 in DGA).
        distance: (..., N) nearest-point distances, when already searched.

    Returns:
        (...) sum of the counted distances / (count + 1e-5), metres.
    """
    dist = distance if distance is not None else nearest_point_distance(hand_points, object_points)[0]
    close = (dist < threshold).to(dist.dtype)
    return (dist * close).sum(-1) / (close.sum(-1) + 1e-5)


def srf_original(keypoints: torch.Tensor, tau_self: float = 0.02) -> torch.Tensor:
    """DGA's self-penetration: relu(tau - d_ij) summed over all ordered pairs i != j.

    Args:
        keypoints: (..., M, 3).
        tau_self: metres (0.02 in DGA).

    Returns:
        (...) the sum (each unordered pair counted twice, as DGA does), metres.
    """
    d = torch.cdist(keypoints, keypoints)
    m = keypoints.shape[-2]
    off_diagonal = ~torch.eye(m, dtype=torch.bool, device=keypoints.device)
    return (torch.relu(tau_self - d) * off_diagonal).sum(dim=(-2, -1))
