"""Hand surface points: points sampled by area on each link's mesh, in the link's frame.

`HandModel` samples them once at construction and poses them per state
(`effgrasp.hand.points.pose_link_points`); the clusters that cull them are built from
them (`effgrasp.hand.clusters`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

__all__ = ["LinkSurfaces", "sample_link_surfaces"]

_MIN_POINTS_PER_LINK = 8


def _allocate_by_area(areas: np.ndarray, total: int, minimum: int) -> np.ndarray:
    """Split `total` points among meshes proportionally to area, at least `minimum` each."""
    n = len(areas)
    if total < n * minimum:
        raise ValueError(f"n_surface_points={total} is too few for {n} links (need >= {n * minimum})")
    spare = total - n * minimum
    exact = spare * areas / areas.sum()
    counts = np.floor(exact).astype(int)
    # Hand the rounding remainder to the largest fractional parts so the sum is exact.
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: spare - counts.sum()]] += 1
    return counts + minimum


@dataclass(frozen=True)
class LinkSurfaces:
    """Surface points and normals of every link, in link coordinates (float32).

    Attributes:
        counts: points on each link (L,), summing to N.
        points_t: per link, (3, n_link) points, transposed: the layout the per-link
            GEMM wants.
        normals_t: per link, (3, n_link) outward unit normals at those points.
        link_index: (N,) index of the link that owns each point, in point order.
        points_h: per link, (n_link, 4) homogeneous points [x, y, z, 1]: one GEMM poses them.
        normals_h: per link, (n_link, 4) homogeneous normals [x, y, z, 0] (rotated only).
    """

    counts: list[int]
    points_t: list[torch.Tensor]
    normals_t: list[torch.Tensor]
    link_index: torch.Tensor
    points_h: list[torch.Tensor]
    normals_h: list[torch.Tensor]


def sample_link_surfaces(meshes: list[trimesh.Trimesh], n_points: int, seed: int,
                         device: torch.device) -> LinkSurfaces:
    """Sample `n_points` over the link meshes, split by area (at least 8 per link).

    Args:
        meshes: each link's mesh in its own frame, in link order.
        n_points: total points N.
        seed: link i samples with seed `seed + i` (same points every run for a seed).
        device: torch device of the returned tensors.

    Returns:
        LinkSurfaces of the L links.

    Raises:
        ValueError: if `n_points` leaves fewer than 8 points for some link.
    """
    counts = _allocate_by_area(np.array([m.area for m in meshes]), n_points, _MIN_POINTS_PER_LINK)
    pts, nrm, owner = [], [], []
    for i, (mesh, count) in enumerate(zip(meshes, counts)):
        p, face = trimesh.sample.sample_surface(mesh, int(count), seed=seed + i)
        pts.append(np.asarray(p, dtype=np.float32))
        nrm.append(np.asarray(mesh.face_normals[face], dtype=np.float32))
        owner.append(np.full(int(count), i))
    points_t = [torch.from_numpy(p.T.copy()).to(device) for p in pts]
    normals_t = [torch.from_numpy(n.T.copy()).to(device) for n in nrm]
    return LinkSurfaces(
        counts=[int(c) for c in counts],
        points_t=points_t,
        normals_t=normals_t,
        link_index=torch.from_numpy(np.concatenate(owner)).to(device),
        points_h=[torch.cat([p.T, torch.ones(p.shape[1], 1, dtype=p.dtype, device=p.device)], dim=1)
                  for p in points_t],
        normals_h=[torch.cat([n.T, torch.zeros(n.shape[1], 1, dtype=n.dtype, device=n.device)], dim=1)
                   for n in normals_t],
    )
