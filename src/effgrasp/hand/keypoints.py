"""Keypoint pairs that can self-collide, from the kinematic chain's link tree.

`HandModel.keypoint_pair_mask` comes from here; the self-penetration terms (the SRF,
`effgrasp.energy.terms.srf_eff`, and the synthesis filters) count only the pairs it marks.
"""

from __future__ import annotations

import torch

__all__ = ["self_collision_pairs"]


def self_collision_pairs(chain, frame_index: dict[str, int], links: list[str],
                         keypoint_links: list[str]) -> torch.Tensor:
    """(M, M) bool, True for keypoint pairs i < j that can collide.

    Pairs on one link are rigid, and pairs on adjacent phalanges (a link and its
    nearest keypoint-carrying ancestor) sit within a few centimetres of each other by
    construction whenever the joint between them flexes: neither says anything about
    self-penetration, so both are excluded.

    Args:
        chain: the pytorch-kinematics chain (its `parents_indices` give each frame's path).
        frame_index: chain frame name -> frame index.
        links: the distinct links that carry keypoints.
        keypoint_links: (M,) the link of each keypoint, in keypoint order.

    Returns:
        (M, M) bool mask on the CPU.
    """
    idx_to_frame = {i: n for n, i in frame_index.items()}
    nearest_parent = {}
    for link in links:
        path = chain.parents_indices[frame_index[link]].tolist()[:-1]
        ancestors = [idx_to_frame[i] for i in reversed(path) if idx_to_frame[i] in links]
        nearest_parent[link] = ancestors[0] if ancestors else None
    m = len(keypoint_links)
    mask = torch.zeros(m, m, dtype=torch.bool)
    for i in range(m):
        for j in range(i + 1, m):
            a, b = keypoint_links[i], keypoint_links[j]
            mask[i, j] = a != b and nearest_parent[a] != b and nearest_parent[b] != a
    return mask
