"""Penetration depth between a posed hand and an object (the Pen metric), in numpy.

Pen of one grasp is the larger of two depths (REFERENCE.md: "per grasp the largest
signed depth"):

- hand surface points (sampled by area on each link's visual meshes, `n_hand_points`
  in all) against the object's SDF: max(0, -sdf(p));
- object surface points (`ObjectModel.points`) against the hand's geometry: the depth
  inside the collision shapes the simulator uses, i.e. the convex hull of each link's
  visual meshes ("hulls", exact for a convex polytope: min over faces of the distance
  to the face plane) or the MJCF capsules and boxes ("capsules").

Link frames come from the simulator (`SimWorld.link_frames`), so Pen measures the same
hand the simulation tested.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HandGeometry"]


def _capsule_depth(local: np.ndarray, radius: float, half: float) -> np.ndarray:
    z = np.clip(local[:, 2], -half, half)
    return radius - np.sqrt(
        local[:, 0] ** 2 + local[:, 1] ** 2 + (local[:, 2] - z) ** 2
    )


def _box_depth(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return -(outside + np.minimum(q.max(axis=1), 0.0))


class HandGeometry:
    """Per-link hand geometry for penetration depths, in link frames.

    Args:
        link_names: URDF link names (e.g. `SimWorld.link_names`), prefix-free.
        collision: "hulls" or "capsules", as the simulator's collision model.
        n_hand_points: surface points sampled over all links by area.
        seed: sampling seed.
    """

    def __init__(
        self,
        link_names: tuple[str, ...],
        collision: str = "hulls",
        n_hand_points: int = 1536,
        seed: int = 0,
    ):
        import trimesh
        from scipy.spatial import ConvexHull

        from effgrasp.hand.assets import _quat_to_matrix, load_shadowhand_assets

        bodies = {
            bg.name.removeprefix("robot0:"): bg
            for bg in load_shadowhand_assets().bodies
        }
        self.link_names = tuple(link_names)
        self.collision = collision
        meshes, self._planes, self._prims = [], [], []
        for i, name in enumerate(self.link_names):
            bg = bodies[name]
            if bg.visual:
                offsets = np.cumsum([0] + [len(v) for v, _ in bg.visual[:-1]])
                verts = np.concatenate([v for v, _ in bg.visual])
                faces = np.concatenate([f + o for (_, f), o in zip(bg.visual, offsets)])
                meshes.append((i, trimesh.Trimesh(verts, faces, process=False)))
                if collision == "hulls":
                    eq = ConvexHull(verts).equations  # n . x + d <= 0 inside, n unit
                    # Triangulated facets repeat their plane: keep one copy of each.
                    eq = np.unique(np.round(eq, 9), axis=0)
                    centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
                    radius = float(np.linalg.norm(verts - centre, axis=1).max())
                    self._planes.append(
                        (i, eq[:, :3].copy(), eq[:, 3].copy(), centre, radius,
                         verts.min(axis=0), verts.max(axis=0))
                    )
            if collision == "capsules":
                for c in bg.collision:
                    rot = _quat_to_matrix(c["quat"])
                    self._prims.append(
                        (i, c["type"], rot, np.asarray(c["pos"]), np.asarray(c["size"]))
                    )
        areas = np.array([m.area for _, m in meshes])
        counts = np.floor(n_hand_points * areas / areas.sum()).astype(int)
        counts[np.argsort(-areas)[: n_hand_points - counts.sum()]] += 1
        rng_seed = int(seed)
        pts, owner = [], []
        for (i, m), k in zip(meshes, counts):
            if k == 0:
                continue
            p, _ = trimesh.sample.sample_surface(m, int(k), seed=rng_seed + i)
            pts.append(np.asarray(p))
            owner.append(np.full(int(k), i))
        self._local_points = np.concatenate(pts)
        self._owner = np.concatenate(owner)

    def surface_points(self, frames: np.ndarray) -> np.ndarray:
        """Hand surface points in the world.

        Args:
            frames: (L, 4, 4) link frames, `link_names` order.

        Returns:
            (N, 3) points.
        """
        rot = frames[self._owner, :3, :3]
        return (
            np.einsum("nij,nj->ni", rot, self._local_points)
            + frames[self._owner, :3, 3]
        )

    def _sphere_candidates(self, points: np.ndarray, frames: np.ndarray) -> list[np.ndarray]:
        """For each hull of `_planes`, the indices of the points in its bounding sphere.

        Args:
            points: (M, 3) world points.
            frames: (L, 4, 4) link frames.

        Returns:
            One int array per hull, ascending.
        """
        if not self._planes:
            return []
        links = np.array([p[0] for p in self._planes])
        centres = np.stack([p[3] for p in self._planes])  # (H, 3), link frames
        radii = np.array([p[4] for p in self._planes])
        world = np.einsum("hij,hj->hi", frames[links, :3, :3], centres) + frames[links, :3, 3]
        # |p - c|^2 = |p|^2 - 2 p.c + |c|^2, one (M, H) product for all hulls; the
        # sphere is grown by 1 mm so that rounding cannot drop a point on its boundary.
        d2 = (
            np.einsum("mi,mi->m", points, points)[:, None]
            - 2.0 * points @ world.T
            + np.einsum("hi,hi->h", world, world)[None, :]
        )
        inside = d2 < (radii + 1e-3)[None, :] ** 2
        return [np.flatnonzero(inside[:, h]) for h in range(len(self._planes))]

    def inside_depth(
        self, points: np.ndarray, frames: np.ndarray, links: set[int] | None = None,
        inside_only: bool = False,
    ) -> np.ndarray:
        """How deep each point lies inside the hand's collision geometry.

        Args:
            points: (M, 3) world points.
            frames: (L, 4, 4) link frames.
            links: only these link indices (default: all).
            inside_only: only the positive depths are wanted (Pen): each hull looks
                only at the points in its bounding sphere (found for all hulls at once)
                and, of those, in its bounding box.

        Returns:
            (M,) depth, metres: positive inside some link, <= 0 outside (for hulls the
            outside value is a lower bound of minus the distance, or -inf beyond the
            hull's bounding sphere, or its box when `inside_only`).
        """
        depth = np.full(len(points), -np.inf)
        # Pen (`inside_only`) transforms only the points in each hull's bounding sphere,
        # found with one distance matrix for all hulls: most links of a grasp hold none of
        # the object's points (Pen 15.5 -> 9.6 ms a grasp on the benchmark's mix).
        candidates = self._sphere_candidates(points, frames) if inside_only else None
        everything = np.arange(len(points))
        for h, (i, normals, offsets, centre, radius, lo, hi) in enumerate(self._planes):
            if links is not None and i not in links:
                continue
            subset = everything if candidates is None else candidates[h]
            if len(subset) == 0:
                continue
            local = (points[subset] - frames[i, :3, 3]) @ frames[i, :3, :3]
            # Only points inside the hull's bounding sphere (box) can be inside the hull.
            if inside_only:
                near = np.flatnonzero(np.all((local > lo) & (local < hi), axis=1))
            else:
                near = np.flatnonzero(np.sum((local - centre) ** 2, axis=1) < radius * radius)
            if len(near) == 0:
                continue
            # Inside a convex polytope, the depth is the distance to the nearest face plane.
            d = -(local[near] @ normals.T + offsets).max(axis=1)
            target = subset[near]
            depth[target] = np.maximum(depth[target], d)
        for i, kind, rot, pos, size in self._prims:
            if links is not None and i not in links:
                continue
            local = (points - frames[i, :3, 3]) @ frames[i, :3, :3]
            local = (local - pos) @ rot
            if kind == "capsule":
                d = _capsule_depth(local, float(size[0]), float(size[1]))
            elif kind == "box":
                d = _box_depth(local, size[:3])
            elif kind == "sphere":
                d = float(size[0]) - np.linalg.norm(local, axis=1)
            else:
                continue
            np.maximum(depth, d, out=depth)
        return depth

    def penetration(
        self, frames: np.ndarray, object_points: np.ndarray, object_sdf
    ) -> dict[str, float]:
        """Pen of one grasp.

        Args:
            frames: (L, 4, 4) link frames in the object frame.
            object_points: (M, 3) object surface points.
            object_sdf: callable (K, 3) numpy -> (K,) signed distance, negative inside.

        Returns:
            {"pen_m", "hand_in_object_m", "object_in_hand_m"}, all >= 0.
        """
        hand_points = self.surface_points(frames)
        hand_in_object = float(max(0.0, -float(np.min(object_sdf(hand_points)))))
        object_in_hand = float(
            max(0.0, float(np.max(self.inside_depth(object_points, frames, inside_only=True))))
        )
        return {
            "pen_m": max(hand_in_object, object_in_hand),
            "hand_in_object_m": hand_in_object,
            "object_in_hand_m": object_in_hand,
        }
