"""Culling clusters of the hand surface points: bounding spheres in two levels.

Each link's surface points are split into small clusters (spheres) and each sphere into
sub-spheres (`build_clusters`); the energies cull with them (`effgrasp.energy.cull`).
`ClusterLayout` is the same geometry as CPU float64 arrays for the compiled kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["ClusterLayout", "SUBSPHERE_POINTS", "SPHERE_POINTS", "SurfaceClusters", "build_cluster_layout",
           "build_clusters"]

#: Most surface points per culling sphere (`HandModel.sphere_radius`): 2048 points on the
#: ShadowHand give 100 spheres of median radius 13 mm, split in 378 sub-spheres of at most
#: `SUBSPHERE_POINTS` (median radius 7 mm).
SPHERE_POINTS = 32
SUBSPHERE_POINTS = 8


@dataclass(frozen=True)
class ClusterLayout:
    """The surface points and their culling clusters in link coordinates, as CPU float64
    arrays: what a compiled kernel needs to pose and cull the points itself
    (`effgrasp.energy.kernels.posed_extremes`). Rows follow `HandModel`'s orders.

    Attributes:
        points: (N, 3) surface points in their link's frame (`surface_link_index`
            gives each one's link).
        sphere_centres: (C, 3) link-frame centres of the clusters, sphere_link (C,),
            sphere_radius (C,), sphere_children (C, S) their sub-spheres padded with C2.
        sub_centres: (C2, 3), sub_link (C2,), sub_radius (C2,): the sub-spheres;
            sub_members (C2, G2) their points padded with N, sub_offsets (C2, G2) each
            member's distance to its sub-sphere's centre (0 in padding).
    """

    points: np.ndarray
    sphere_centres: np.ndarray
    sphere_link: np.ndarray
    sphere_radius: np.ndarray
    sphere_children: np.ndarray
    sub_centres: np.ndarray
    sub_link: np.ndarray
    sub_radius: np.ndarray
    sub_members: np.ndarray
    sub_offsets: np.ndarray


@dataclass(frozen=True)
class SurfaceClusters:
    """The two levels of clusters, as `HandModel` keeps them (its attributes of the same names).

    Attributes:
        sphere_radius: (C,) radius (metres) of each surface-point cluster's bounding sphere.
        sphere_members: (C, G) indices of each cluster's surface points, padded with N.
        sphere_counts: (C,) number of surface points in each cluster.
        surface_sphere_index: (N,) index of the cluster (sphere) that holds each surface point.
        subsphere_radius: (C2,) radius of each sub-sphere.
        subsphere_members: (C2, G2) its members, padded with N.
        subsphere_member_offset: (C2, G2) distance (metres) of each member to its
            sub-sphere's centre (0 in padding): both lie on one link, so it is the same in
            every pose, and the culling bounds each member's SDF with it rather than with
            the whole radius.
        sphere_children: (C, S) the sub-spheres of each sphere, padded with C2.
        sphere_local_h: per link, (c_link, 4) homogeneous link-frame centres of its
            spheres (spheres are link-sorted, so the posed rows come out in sphere order).
        subsphere_local_h: the same for the sub-spheres.
    """

    sphere_radius: torch.Tensor
    sphere_members: torch.Tensor
    sphere_counts: torch.Tensor
    surface_sphere_index: torch.Tensor
    subsphere_radius: torch.Tensor
    subsphere_members: torch.Tensor
    subsphere_member_offset: torch.Tensor
    sphere_children: torch.Tensor
    sphere_local_h: list[torch.Tensor]
    subsphere_local_h: list[torch.Tensor]


def _split(pts: np.ndarray, group: np.ndarray, most: int) -> list[np.ndarray]:
    """Recursive bisection of `group` (indices into pts) along the longest side of its
    bounding box until each part holds at most `most` points."""
    out, stack = [], [group]
    while stack:
        g = stack.pop()
        if len(g) <= most:
            out.append(g)
            continue
        sub = pts[g]
        axis = int(np.argmax(np.ptp(sub, axis=0)))
        order = g[np.argsort(sub[:, axis], kind="stable")]
        half = len(order) // 2
        stack += [order[half:], order[:half]]
    return out


def _sphere(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Bounding-box centre of the points and the largest distance from it to one of them."""
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
    return centre, float(np.linalg.norm(pts - centre, axis=1).max())


def build_clusters(surface_local_t: list[torch.Tensor], n_points: int, dtype: torch.dtype, device: torch.device,
                   max_points: int = SPHERE_POINTS, sub_points: int = SUBSPHERE_POINTS) -> SurfaceClusters:
    """Bounding spheres of small clusters of each link's surface points, in two levels.

    Each link's points are split by recursive bisection along the longest side of
    their bounding box until a cluster holds at most `max_points` (a sphere), and
    each sphere's points again until at most `sub_points` (its sub-spheres). A
    sphere is the cluster's bounding-box centre and the largest distance from it to
    a member. The energies cull with them (`effgrasp.energy.cull`): a field that is
    L-Lipschitz changes by at most L * radius over a sphere, so one lookup at the
    centre bounds every member.

    Args:
        surface_local_t: per link, (3, n_link) link-frame surface points
            (`LinkSurfaces.points_t`), in point order.
        n_points: N, their total (the padding index of the member tables).
        dtype: dtype of the float tensors returned; device: their device.
        max_points: most points per sphere; sub_points: most per sub-sphere.

    Returns:
        SurfaceClusters.
    """
    levels = {1: ([], [], [], []), 2: ([], [], [], [])}  # centre, radius, link, global members
    parent, offset, locals_ = [], 0, []
    for li, local_t in enumerate(surface_local_t):
        pts = local_t.T.double().cpu().numpy()
        locals_.append(pts)
        for group in _split(pts, np.arange(len(pts)), max_points):
            for lvl, g in [(1, group)] + [(2, s) for s in _split(pts, group, sub_points)]:
                c, r = _sphere(pts[g])
                levels[lvl][0].append(c)
                levels[lvl][1].append(r)
                levels[lvl][2].append(li)
                levels[lvl][3].append(g + offset)
                if lvl == 2:
                    parent.append(len(levels[1][0]) - 1)
        offset += len(pts)

    def members_table(groups: list[np.ndarray]) -> torch.Tensor:
        table = torch.full((len(groups), max(len(g) for g in groups)), n_points, dtype=torch.long)
        for i, g in enumerate(groups):
            table[i, : len(g)] = torch.from_numpy(np.sort(g))
        return table.to(device)

    def local_h(level) -> list[torch.Tensor]:
        centres, links = np.array(level[0]), np.array(level[2])
        return [torch.from_numpy(np.concatenate([centres[links == li], np.ones(((links == li).sum(), 1))], 1))
                .to(dtype).to(device) for li in range(len(surface_local_t))]

    one, two = levels[1], levels[2]
    all_local = np.concatenate(locals_)  # (N, 3) link-frame points, in global point order
    sphere_members = members_table(one[3])
    index = np.empty(n_points, dtype=np.int64)
    for i, g in enumerate(one[3]):
        index[g] = i
    subsphere_members = members_table(two[3])
    offsets = torch.zeros(subsphere_members.shape, dtype=torch.float64)
    for i, (c, g) in enumerate(zip(two[0], two[3])):
        g = np.sort(g)
        offsets[i, : len(g)] = torch.from_numpy(np.linalg.norm(all_local[g] - c, axis=1))
    parent_t = torch.tensor(parent)
    width = int(torch.bincount(parent_t).max())
    children = torch.full((len(one[1]), width), len(two[1]), dtype=torch.long)
    for c in range(len(one[1])):
        kids = torch.nonzero(parent_t == c).flatten()
        children[c, : len(kids)] = kids
    return SurfaceClusters(
        sphere_radius=torch.tensor(one[1], dtype=dtype, device=device),
        sphere_members=sphere_members,
        sphere_counts=(sphere_members < n_points).sum(1),
        surface_sphere_index=torch.from_numpy(index).to(device),
        subsphere_radius=torch.tensor(two[1], dtype=dtype, device=device),
        subsphere_members=subsphere_members,
        subsphere_member_offset=offsets.to(dtype).to(device),
        sphere_children=children.to(device),
        sphere_local_h=local_h(one),
        subsphere_local_h=local_h(two),
    )


def build_cluster_layout(surface_local_h: list[torch.Tensor], sphere_local_h: list[torch.Tensor],
                         subsphere_local_h: list[torch.Tensor], sphere_radius: torch.Tensor,
                         sphere_children: torch.Tensor, subsphere_radius: torch.Tensor,
                         subsphere_members: torch.Tensor, subsphere_member_offset: torch.Tensor) -> ClusterLayout:
    """The `ClusterLayout` of a hand's surface points and clusters (`HandModel.cluster_layout`).

    Args:
        surface_local_h: per link, (n_link, 4) homogeneous link-frame surface points.
        sphere_local_h, subsphere_local_h: per link, (c_link, 4) homogeneous centres.
        sphere_radius (C,), sphere_children (C, S), subsphere_radius (C2,),
            subsphere_members (C2, G2), subsphere_member_offset (C2, G2): as in
            `SurfaceClusters`, on any device.

    Returns:
        ClusterLayout, C-contiguous CPU arrays.
    """
    def cat(local: list[torch.Tensor]) -> tuple[np.ndarray, np.ndarray]:
        rows = np.concatenate([p[:, :3].detach().double().cpu().numpy() for p in local])
        links = np.concatenate([np.full(int(p.shape[0]), i, dtype=np.int64) for i, p in enumerate(local)])
        return np.ascontiguousarray(rows), links

    def arr(x: torch.Tensor, dtype) -> np.ndarray:
        return np.ascontiguousarray(x.detach().cpu().numpy().astype(dtype))

    points, _ = cat(surface_local_h)
    spheres, sphere_link = cat(sphere_local_h)
    subs, sub_link = cat(subsphere_local_h)
    return ClusterLayout(
        points=points,
        sphere_centres=spheres, sphere_link=sphere_link,
        sphere_radius=arr(sphere_radius, np.float64),
        sphere_children=arr(sphere_children, np.int64),
        sub_centres=subs, sub_link=sub_link,
        sub_radius=arr(subsphere_radius, np.float64),
        sub_members=arr(subsphere_members, np.int64),
        sub_offsets=arr(subsphere_member_offset, np.float64))
