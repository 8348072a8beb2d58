"""Posed hand point sets: the `HandPoints` result and the GEMM that poses link-frame points.

`HandModel.point_sets` fills `HandPoints` from one forward-kinematics pass;
`pose_link_points` turns per-link homogeneous points into object-frame points for a
batch of link poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["HandPoints", "pose_link_points"]


@dataclass(frozen=True)
class HandPoints:
    """Point sets of posed hands (object frame, metres).

    Attributes:
        surface: (..., N, 3) surface points (None when `point_sets(h, surface=False)`).
        keypoints: (..., M, 3) keypoints.
        palm: (..., 3) palm centre.
        spheres: (..., C, 3) centres of the surface-point clusters (`HandModel.sphere_radius`,
            `HandModel.sphere_members`), when asked for; else None.
        subspheres: (..., C2, 3) centres of their sub-clusters (`HandModel.subsphere_radius`),
            when asked for; else None.
        link_rotations: (L, B, 3, 3) rotation of each surface link (`surface_links`
            order) for the B = prod(...) flattened states, object frame; the surface
            points of link l are `link_rotations[l] @ local + link_translations[l]`.
        link_translations: (L, B, 3) their translations, metres.
    """

    surface: torch.Tensor | None
    keypoints: torch.Tensor
    palm: torch.Tensor
    spheres: torch.Tensor | None = None
    subspheres: torch.Tensor | None = None
    link_rotations: torch.Tensor | None = None
    link_translations: torch.Tensor | None = None


def pose_link_points(r_w: torch.Tensor, t_w: torch.Tensor | None, local_h: list[torch.Tensor]) -> torch.Tensor:
    """Per-link homogeneous local points (n_link, 4) -> (B, sum n_link, 3) under rotations
    r_w (L, B, 3, 3) and translations t_w (L, B, 3) (None: rotate only, for normals).

    One GEMM per link, (n_link, 4) @ (4, B*3), whose right factor stacks every state's
    [R^T; t]: the translation rides in the GEMM, and each product is a contiguous
    row block of one point-major (N, B, 3) buffer, written in place when no graph is
    needed (autograd: one cat of the blocks). The result is the (B, N, 3) transposed
    view of that buffer. Measured on the 2-core CPU, 1024 states x 2048 points: the
    former (B*3, 3) @ (3, n_link) GEMMs, bias add, cat along points and the copy the
    SDF query made of their transposed result cost ~2.5x this.
    """
    n_links, b = r_w.shape[0], r_w.shape[1]
    # (L, 4, B*3): rows k = 0..2 hold R[:, :, i, k] at column b*3 + i, row 3 the translation.
    rows = r_w.permute(0, 3, 1, 2).reshape(n_links, 3, b * 3)
    last = t_w.reshape(n_links, 1, b * 3) if t_w is not None else rows.new_zeros(n_links, 1, b * 3)
    right = torch.cat([rows, last], dim=1)
    if torch.is_grad_enabled() and right.requires_grad:
        out = torch.cat([local_h[i] @ right[i] for i in range(n_links)], dim=0)
    else:
        out = right.new_empty(sum(int(p.shape[0]) for p in local_h), b * 3)
        start = 0
        for i in range(n_links):
            stop = start + int(local_h[i].shape[0])
            torch.mm(local_h[i], right[i], out=out[start:stop])
            start = stop
    return out.view(-1, b, 3).transpose(0, 1)
