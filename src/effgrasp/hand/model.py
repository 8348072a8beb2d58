"""Batched hand model: state layout, normalisation, forward kinematics, point sets.

State layout (DESIGN.md): `h = [t (3, m), r (6, first two columns of R), q (J joints, rad)]`,
D = 9 + J (33 for ShadowHand). (t, R) place the description's root frame in the object
frame. Every method accepts any leading shape `(..., D)`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh

from .description import HandDescription, from_gymnasium_mjcf, from_urdf
from .normalization import denormalize, normalize
from .rotation import matrix_to_rot6d, rot6d_to_matrix

__all__ = ["ClusterLayout", "HandModel", "HandPoints", "ShadowHand", "DEFAULT_TRANSLATION_BOUNDS"]

#: Default translation bounds (metres, per axis) for normalisation when no dataset
#: bounds are given: the root frame sits ~8 cm behind the palm centre and objects are
#: up to ~20 cm across, so +-0.3 m covers every grasp with margin.
DEFAULT_TRANSLATION_BOUNDS = (-0.3, 0.3)
_MIN_POINTS_PER_LINK = 8
#: Most surface points per culling sphere (`HandModel.sphere_radius`): 2048 points on the
#: ShadowHand give 100 spheres of median radius 13 mm, split in 378 sub-spheres of at most
#: `SUBSPHERE_POINTS` (median radius 7 mm).
SPHERE_POINTS = 32
SUBSPHERE_POINTS = 8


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


class HandModel:
    """A hand description made batched and differentiable in torch.

    Args:
        description: where joints, limits and meshes come from.
        device: torch device of every tensor the model returns.
        n_surface_points: points sampled by area over all link meshes.
        seed: seed of the surface sampling (same points every run for a seed).
        translation_bounds: normalisation bounds of t: a (lo, hi) pair for every axis, or
            two 3-sequences. Defaults to `DEFAULT_TRANSLATION_BOUNDS`.
        joint_bounds: (J, 2) normalisation bounds of q; defaults to the joint limits.
    """

    def __init__(
        self,
        description: HandDescription,
        device: str | torch.device = "cpu",
        n_surface_points: int = 2048,
        seed: int = 0,
        translation_bounds=None,
        joint_bounds=None,
    ) -> None:
        self.description = description
        self.device = torch.device(device)
        self.dtype = torch.float32
        self.joint_names: tuple[str, ...] = tuple(description.joint_names)
        self.n_joints = len(self.joint_names)
        self.dim = 9 + self.n_joints
        # pk's Chain.to works in place; a copy keeps the shared (cached) description intact.
        self.chain = copy.deepcopy(description.chain).to(dtype=self.dtype, device=self.device)
        self.joint_limits = torch.as_tensor(description.joint_limits, dtype=self.dtype, device=self.device)

        chain_order = list(self.chain.get_joint_parameter_names())
        missing = set(self.joint_names) ^ set(chain_order)
        if missing:
            raise ValueError(f"{description.source}: chain joints and description joints differ: {sorted(missing)}")
        # State order -> chain order (identical for both ShadowHand files; kept general).
        self._chain_perm = torch.tensor([self.joint_names.index(n) for n in chain_order], device=self.device)
        self._frame_index = dict(self.chain.frame_to_idx)

        self._links = [name for name in description.link_meshes if name in self._frame_index]
        self._link_frames = torch.tensor([self._frame_index[n] for n in self._links], device=self.device)
        self._sample_surface(n_surface_points, seed)
        self._cluster_layout: ClusterLayout | None = None
        self._build_spheres()
        self._build_keypoints()
        self.set_bounds(translation_bounds, joint_bounds)

    # ------------------------------------------------------------------ construction
    def _sample_surface(self, n_points: int, seed: int) -> None:
        meshes = [self.description.link_meshes[n] for n in self._links]
        counts = _allocate_by_area(np.array([m.area for m in meshes]), n_points, _MIN_POINTS_PER_LINK)
        pts, nrm, owner = [], [], []
        for i, (mesh, count) in enumerate(zip(meshes, counts)):
            p, face = trimesh.sample.sample_surface(mesh, int(count), seed=seed + i)
            pts.append(np.asarray(p, dtype=np.float32))
            nrm.append(np.asarray(mesh.face_normals[face], dtype=np.float32))
            owner.append(np.full(int(count), i))
        self.n_surface_points = int(counts.sum())
        self._surface_counts = [int(c) for c in counts]
        # Stored transposed, (3, n_link), the layout the per-link GEMM wants.
        self._surface_local_t = [torch.from_numpy(p.T.copy()).to(self.device) for p in pts]
        self._normal_local_t = [torch.from_numpy(n.T.copy()).to(self.device) for n in nrm]
        #: (N,) index into `surface_links` of the link that owns each surface point.
        self.surface_link_index = torch.from_numpy(np.concatenate(owner)).to(self.device)
        # Homogeneous local points (n_link, 4) = [x, y, z, 1]: one GEMM poses them.
        self._surface_local_h = [torch.cat([p.T, torch.ones(p.shape[1], 1, dtype=p.dtype, device=p.device)], dim=1)
                                 for p in self._surface_local_t]
        self._normal_local_h = [torch.cat([n.T, torch.zeros(n.shape[1], 1, dtype=n.dtype, device=n.device)], dim=1)
                                for n in self._normal_local_t]

    def _build_spheres(self, max_points: int = SPHERE_POINTS, sub_points: int = SUBSPHERE_POINTS) -> None:
        """Bounding spheres of small clusters of each link's surface points, in two levels.

        Each link's points are split by recursive bisection along the longest side of
        their bounding box until a cluster holds at most `max_points` (a sphere), and
        each sphere's points again until at most `sub_points` (its sub-spheres). A
        sphere is the cluster's bounding-box centre and the largest distance from it to
        a member. The energies cull with them (`effgrasp.energy.cull`): a field that is
        L-Lipschitz changes by at most L * radius over a sphere, so one lookup at the
        centre bounds every member.
        """

        def split(pts: np.ndarray, group: np.ndarray, most: int) -> list[np.ndarray]:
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

        def sphere(pts: np.ndarray) -> tuple[np.ndarray, float]:
            centre = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
            return centre, float(np.linalg.norm(pts - centre, axis=1).max())

        levels = {1: ([], [], [], []), 2: ([], [], [], [])}  # centre, radius, link, global members
        parent, offset, locals_ = [], 0, []
        for li, local_t in enumerate(self._surface_local_t):
            pts = local_t.T.double().cpu().numpy()
            locals_.append(pts)
            for group in split(pts, np.arange(len(pts)), max_points):
                for lvl, g in [(1, group)] + [(2, s) for s in split(pts, group, sub_points)]:
                    c, r = sphere(pts[g])
                    levels[lvl][0].append(c)
                    levels[lvl][1].append(r)
                    levels[lvl][2].append(li)
                    levels[lvl][3].append(g + offset)
                    if lvl == 2:
                        parent.append(len(levels[1][0]) - 1)
            offset += len(pts)

        def members_table(groups: list[np.ndarray]) -> torch.Tensor:
            table = torch.full((len(groups), max(len(g) for g in groups)), self.n_surface_points, dtype=torch.long)
            for i, g in enumerate(groups):
                table[i, : len(g)] = torch.from_numpy(np.sort(g))
            return table.to(self.device)

        def local_h(level) -> list[torch.Tensor]:
            centres, links = np.array(level[0]), np.array(level[2])
            return [torch.from_numpy(np.concatenate([centres[links == li], np.ones(((links == li).sum(), 1))], 1))
                    .to(self.dtype).to(self.device) for li in range(len(self._links))]

        one, two = levels[1], levels[2]
        all_local = np.concatenate(locals_)  # (N, 3) link-frame points, in global point order
        #: (C,) radius (metres) of each surface-point cluster's bounding sphere.
        self.sphere_radius = torch.tensor(one[1], dtype=self.dtype, device=self.device)
        #: (C, G) indices of each cluster's surface points, padded with N.
        self.sphere_members = members_table(one[3])
        #: (C,) number of surface points in each cluster.
        self.sphere_counts = (self.sphere_members < self.n_surface_points).sum(1)
        #: (N,) index of the cluster (sphere) that holds each surface point.
        index = np.empty(self.n_surface_points, dtype=np.int64)
        for i, g in enumerate(one[3]):
            index[g] = i
        self.surface_sphere_index = torch.from_numpy(index).to(self.device)
        #: (C2,) radius of each sub-sphere; (C2, G2) its members, padded with N.
        self.subsphere_radius = torch.tensor(two[1], dtype=self.dtype, device=self.device)
        self.subsphere_members = members_table(two[3])
        #: (C2, G2) distance (metres) of each member to its sub-sphere's centre (0 in
        #: padding): both lie on one link, so it is the same in every pose, and the
        #: culling bounds each member's SDF with it rather than with the whole radius.
        offsets = torch.zeros(self.subsphere_members.shape, dtype=torch.float64)
        for i, (c, g) in enumerate(zip(two[0], two[3])):
            g = np.sort(g)
            offsets[i, : len(g)] = torch.from_numpy(np.linalg.norm(all_local[g] - c, axis=1))
        self.subsphere_member_offset = offsets.to(self.dtype).to(self.device)
        #: (C, S) the sub-spheres of each sphere, padded with C2.
        parent_t = torch.tensor(parent)
        width = int(torch.bincount(parent_t).max())
        children = torch.full((len(one[1]), width), len(two[1]), dtype=torch.long)
        for c in range(len(one[1])):
            kids = torch.nonzero(parent_t == c).flatten()
            children[c, : len(kids)] = kids
        self.sphere_children = children.to(self.device)
        # Homogeneous local centres per link (spheres are link-sorted, so the posed rows
        # come out in sphere order).
        self._sphere_local_h = local_h(one)
        self._subsphere_local_h = local_h(two)

    def _build_keypoints(self) -> None:
        specs = [k for k in self.description.keypoints if k.link in self._frame_index]
        self.keypoint_specs = tuple(specs)
        self._kp_frames = torch.tensor([self._frame_index[k.link] for k in specs], device=self.device)
        self._kp_local = torch.tensor([k.local for k in specs], dtype=self.dtype, device=self.device)
        names = sorted({k.link for k in specs}, key=[k.link for k in specs].index)
        #: (M,) index of each keypoint's link in `keypoint_links` (pairs on one link are rigid).
        self.keypoint_link_index = torch.tensor([names.index(k.link) for k in specs], device=self.device)
        self.keypoint_links = tuple(names)
        self.keypoint_pair_mask = self._self_collision_pairs(names)
        # The palm centre (centre of the palm mesh's bounds) anchors the hand centre of the
        # surface pulling energy; descriptions without a "palm" link use the first link.
        palm = "palm" if "palm" in self.description.link_meshes else self._links[0]
        self.palm_link = palm
        self._palm_frame = torch.tensor([self._frame_index[palm]], device=self.device)
        self._palm_local = torch.tensor(self.description.link_meshes[palm].bounds.mean(axis=0),
                                        dtype=self.dtype, device=self.device)

    def _self_collision_pairs(self, links: list[str]) -> torch.Tensor:
        """(M, M) bool, True for keypoint pairs i < j that can collide.

        Pairs on one link are rigid, and pairs on adjacent phalanges (a link and its
        nearest keypoint-carrying ancestor) sit within a few centimetres of each other by
        construction whenever the joint between them flexes: neither says anything about
        self-penetration, so both are excluded.
        """
        idx_to_frame = {i: n for n, i in self._frame_index.items()}
        nearest_parent = {}
        for link in links:
            path = self.chain.parents_indices[self._frame_index[link]].tolist()[:-1]
            ancestors = [idx_to_frame[i] for i in reversed(path) if idx_to_frame[i] in links]
            nearest_parent[link] = ancestors[0] if ancestors else None
        kp_links = [k.link for k in self.keypoint_specs]
        m = len(kp_links)
        mask = torch.zeros(m, m, dtype=torch.bool)
        for i in range(m):
            for j in range(i + 1, m):
                a, b = kp_links[i], kp_links[j]
                mask[i, j] = a != b and nearest_parent[a] != b and nearest_parent[b] != a
        return mask.to(self.device)

    # ------------------------------------------------------------------ properties
    @property
    def surface_links(self) -> tuple[str, ...]:
        """Names of the links that carry surface points, in point order."""
        return tuple(self._links)

    @property
    def mjcf_path(self) -> Path:
        """The description file in use (the MJCF for the default ShadowHand)."""
        return Path(self.description.source)

    @property
    def n_keypoints(self) -> int:
        return len(self.keypoint_specs)

    def record(self) -> dict:
        """The hand description summary to store next to states."""
        return self.description.record()

    def to(self, device: str | torch.device) -> "HandModel":
        """Move every tensor of the model to `device` (returns self)."""
        self.device = torch.device(device)
        self.chain = self.chain.to(device=self.device)
        for name in ("joint_limits", "_chain_perm", "_link_frames", "surface_link_index", "_kp_frames",
                     "_kp_local", "keypoint_link_index", "keypoint_pair_mask", "_palm_frame", "_palm_local",
                     "lower", "upper", "sphere_radius", "surface_sphere_index", "sphere_counts", "sphere_members",
                     "subsphere_radius", "subsphere_members", "subsphere_member_offset", "sphere_children"):
            setattr(self, name, getattr(self, name).to(self.device))
        for name in ("_surface_local_t", "_normal_local_t", "_surface_local_h", "_normal_local_h",
                     "_sphere_local_h", "_subsphere_local_h"):
            setattr(self, name, [p.to(self.device) for p in getattr(self, name)])
        return self

    # ------------------------------------------------------------------ normalisation
    def set_bounds(self, translation_bounds=None, joint_bounds=None) -> None:
        """Set the per-dimension bounds that `normalize` maps to [-1, 1].

        Args:
            translation_bounds: (lo, hi) scalars for all axes, or a (2, 3) array-like
                [[lo_x, lo_y, lo_z], [hi_x, hi_y, hi_z]]. None: `DEFAULT_TRANSLATION_BOUNDS`.
            joint_bounds: (J, 2) array-like [lower, upper] per joint. None: joint limits.

        Raises:
            ValueError: if a bound has the wrong shape or lower >= upper somewhere.
        """
        tb = torch.as_tensor(DEFAULT_TRANSLATION_BOUNDS if translation_bounds is None else translation_bounds,
                             dtype=self.dtype, device=self.device)
        if tb.shape == (2,):
            tb = tb[:, None].expand(2, 3)
        if tb.shape != (2, 3):
            raise ValueError(f"translation_bounds must be (lo, hi) or shaped (2, 3), got {tuple(tb.shape)}")
        jb = self.joint_limits if joint_bounds is None else torch.as_tensor(joint_bounds, dtype=self.dtype,
                                                                              device=self.device)
        if jb.shape != (self.n_joints, 2):
            raise ValueError(f"joint_bounds must be shaped ({self.n_joints}, 2), got {tuple(jb.shape)}")
        ones = torch.ones(6, dtype=self.dtype, device=self.device)
        self.lower = torch.cat([tb[0], -ones, jb[:, 0]])
        self.upper = torch.cat([tb[1], ones, jb[:, 1]])
        if not bool((self.upper > self.lower).all()):
            bad = torch.nonzero(self.upper <= self.lower).flatten().tolist()
            raise ValueError(f"normalisation bounds have lower >= upper at state dims {bad}")

    def normalize(self, h: torch.Tensor) -> torch.Tensor:
        """Map states to the network's space: t and q linearly to [-1, 1], r unchanged.

        Args:
            h: (..., D) de-normalised states.

        Returns:
            (..., D) normalised states.
        """
        return normalize(self.check_state(h, allow_nan=True), self.lower, self.upper)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of `normalize`: (..., D) -> (..., D)."""
        return denormalize(self.check_state(x, allow_nan=True), self.lower, self.upper)

    # ------------------------------------------------------------------ state helpers
    def check_state(self, h: torch.Tensor, allow_nan: bool = False) -> torch.Tensor:
        """Validate a state tensor and move it to the model's device and dtype.

        Raises:
            ValueError: if the last dimension is not D, or (unless allowed) h has NaN/inf.
        """
        if not isinstance(h, torch.Tensor):
            h = torch.as_tensor(h)
        if h.ndim == 0 or h.shape[-1] != self.dim:
            raise ValueError(f"hand state must be shaped (..., {self.dim}) "
                             f"[t(3), rot6d(6), q({self.n_joints})], got {tuple(h.shape)}")
        h = h.to(device=self.device, dtype=self.dtype)
        if not allow_nan and not bool(torch.isfinite(h).all()):
            rows = torch.nonzero(~torch.isfinite(h.reshape(-1, self.dim)).all(-1)).flatten()[:10].tolist()
            raise ValueError(f"hand state has NaN/inf values (flattened rows {rows})")
        return h

    def split_state(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(..., D) -> translation (..., 3), rotation matrix (..., 3, 3), joints (..., J)."""
        return h[..., :3], rot6d_to_matrix(h[..., 3:9]), h[..., 9:]

    def make_state(self, translation: torch.Tensor, rotation: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """Assemble states from translation (..., 3), rotation (..., 3, 3), joints (..., J)."""
        return torch.cat([translation, matrix_to_rot6d(rotation), joints], dim=-1)

    def rest_state(self, n: int = 1) -> torch.Tensor:
        """(n, D) states at the origin, identity rotation, joints at zero clamped into
        their limits (an open, flat hand)."""
        q = torch.zeros(n, self.n_joints, dtype=self.dtype, device=self.device)
        q = torch.maximum(torch.minimum(q, self.joint_limits[:, 1]), self.joint_limits[:, 0])
        rot = torch.eye(3, dtype=self.dtype, device=self.device).expand(n, 3, 3)
        return self.make_state(torch.zeros(n, 3, dtype=self.dtype, device=self.device), rot, q)

    # ------------------------------------------------------------------ kinematics
    def _frames(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Base rotation (N,3,3), base translation (N,3), chain frames (F,N,4,4) for flat h."""
        t, rot, q = self.split_state(h)
        frames = self.chain.forward_kinematics_tensor(q[:, self._chain_perm])
        return rot, t, frames

    def _flat(self, h: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...]]:
        h = self.check_state(h)
        lead = tuple(h.shape[:-1])
        return h.reshape(-1, self.dim), lead

    def link_transforms(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        """Pose of every frame of the chain in the object frame.

        Args:
            h: (..., D) states.

        Returns:
            dict link name -> (..., 4, 4) homogeneous transforms.
        """
        flat, lead = self._flat(h)
        rot, t, frames = self._frames(flat)
        base = torch.eye(4, dtype=self.dtype, device=self.device).repeat(flat.shape[0], 1, 1)
        base[:, :3, :3], base[:, :3, 3] = rot, t
        world = torch.einsum("nij,fnjk->fnik", base, frames)  # (F, N, 4, 4)
        return {name: world[i].reshape(*lead, 4, 4) for name, i in self._frame_index.items()}

    def _world_rigid(self, flat: torch.Tensor, frame_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotations (L,N,3,3) and translations (L,N,3) of the selected frames, base folded in."""
        rot, t, frames = self._frames(flat)
        sel = frames[frame_ids]  # (L, N, 4, 4)
        # einsum, not broadcasting `@`: torch's CPU matmul over broadcast batches of 3x3
        # matrices materialises the expansion and measured ~10x slower here.
        r_w = torch.einsum("nij,lnjk->lnik", rot, sel[..., :3, :3])
        t_w = torch.einsum("nij,lnj->lni", rot, sel[..., :3, 3]) + t.unsqueeze(0)
        return r_w, t_w

    def surface_points(self, h: torch.Tensor, return_normals: bool = False):
        """Hand surface points (sampled by area on the link meshes) in the object frame.

        Args:
            h: (..., D) states.
            return_normals: also return the outward normals at those points.

        Returns:
            (..., N, 3) points, and (..., N, 3) unit normals when asked. For a batch the
            points may be a transposed view of a point-major (N, batch, 3) buffer;
            `.contiguous()` where a layout matters.
        """
        flat, lead = self._flat(h)
        r_w, t_w = self._world_rigid(flat, self._link_frames)
        points = self._pose_link_points(r_w, t_w, self._surface_local_h).reshape(*lead, self.n_surface_points, 3)
        if not return_normals:
            return points
        nrm = self._pose_link_points(r_w, None, self._normal_local_h)
        return points, nrm.reshape(*lead, self.n_surface_points, 3)

    def _pose_link_points(self, r_w: torch.Tensor, t_w: torch.Tensor | None,
                          local_h: list[torch.Tensor]) -> torch.Tensor:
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

    def keypoints(self, h: torch.Tensor) -> torch.Tensor:
        """Keypoints (a centre per phalanx plus fingertips) in the object frame.

        Args:
            h: (..., D) states.

        Returns:
            (..., M, 3) keypoints, M = `n_keypoints` (20 for ShadowHand).
        """
        flat, lead = self._flat(h)
        r_w, t_w = self._world_rigid(flat, self._kp_frames)  # (M, N, 3, 3), (M, N, 3)
        kp = torch.einsum("mnij,mj->mni", r_w, self._kp_local) + t_w  # (M, N, 3)
        return kp.transpose(0, 1).reshape(*lead, self.n_keypoints, 3)

    def point_sets(self, h: torch.Tensor, spheres: bool = False, surface: bool = True) -> "HandPoints":
        """Surface points, keypoints and palm centre from one forward-kinematics pass.

        The energies need all three for every proposal of every guidance step; one FK
        pass instead of three.

        Args:
            h: (..., D) states.
            spheres: also pose the centres of the culling spheres and sub-spheres
                (`sphere_radius`, `subsphere_radius`).
            surface: pose the N surface points. False: `surface` is None, for callers
                that pose the points they need from the link poses themselves (the
                compiled energy kernel: 1024 states x 2048 points are 25 MB to write
                and read back).

        Returns:
            HandPoints with surface (..., N, 3) (see `surface_points` on its layout),
            keypoints (..., M, 3), palm (..., 3), the link poses and, when asked, spheres
            (..., C, 3) and subspheres (..., C2, 3).
        """
        flat, lead = self._flat(h)
        rot, t, frames = self._frames(flat)
        frames_r = torch.einsum("nij,fnjk->fnik", rot, frames[..., :3, :3])
        frames_t = torch.einsum("nij,fnj->fni", rot, frames[..., :3, 3]) + t.unsqueeze(0)
        r_s, t_s = frames_r[self._link_frames], frames_t[self._link_frames]
        points = self._pose_link_points(r_s, t_s, self._surface_local_h) if surface else None
        kp = torch.einsum("mnij,mj->mni", frames_r[self._kp_frames], self._kp_local) + frames_t[self._kp_frames]
        palm = torch.einsum("nij,j->ni", frames_r[self._palm_frame[0]], self._palm_local) + frames_t[self._palm_frame[0]]
        centres = sub = None
        if spheres:
            centres = self._pose_link_points(r_s, t_s, self._sphere_local_h)
            centres = centres.reshape(*lead, centres.shape[-2], 3)
            sub = self._pose_link_points(r_s, t_s, self._subsphere_local_h)
            sub = sub.reshape(*lead, sub.shape[-2], 3)
        return HandPoints(
            surface=points.reshape(*lead, self.n_surface_points, 3) if points is not None else None,
            keypoints=kp.transpose(0, 1).reshape(*lead, self.n_keypoints, 3),
            palm=palm.reshape(*lead, 3),
            spheres=centres,
            subspheres=sub,
            link_rotations=r_s,
            link_translations=t_s,
        )

    def cluster_layout(self) -> ClusterLayout:
        """The surface points and culling clusters in link coordinates (`ClusterLayout`),
        built once per model (a few hundred rows; the model's geometry never changes)."""
        if self._cluster_layout is None:
            def cat(local: list[torch.Tensor]) -> tuple[np.ndarray, np.ndarray]:
                rows = np.concatenate([p[:, :3].detach().double().cpu().numpy() for p in local])
                links = np.concatenate([np.full(int(p.shape[0]), i, dtype=np.int64) for i, p in enumerate(local)])
                return np.ascontiguousarray(rows), links

            def arr(x: torch.Tensor, dtype) -> np.ndarray:
                return np.ascontiguousarray(x.detach().cpu().numpy().astype(dtype))

            points, _ = cat(self._surface_local_h)
            spheres, sphere_link = cat(self._sphere_local_h)
            subs, sub_link = cat(self._subsphere_local_h)
            self._cluster_layout = ClusterLayout(
                points=points,
                sphere_centres=spheres, sphere_link=sphere_link,
                sphere_radius=arr(self.sphere_radius, np.float64),
                sphere_children=arr(self.sphere_children, np.int64),
                sub_centres=subs, sub_link=sub_link,
                sub_radius=arr(self.subsphere_radius, np.float64),
                sub_members=arr(self.subsphere_members, np.int64),
                sub_offsets=arr(self.subsphere_member_offset, np.float64))
        return self._cluster_layout

    def mesh(self, h: torch.Tensor) -> trimesh.Trimesh:
        """The posed visual mesh of one hand.

        Args:
            h: (D,) or (1, D) state.

        Returns:
            A trimesh of all link meshes in the object frame.
        """
        h = self.check_state(h)
        if h.reshape(-1, self.dim).shape[0] != 1:
            raise ValueError(f"mesh() takes one state, got shape {tuple(h.shape)}")
        flat = h.reshape(1, self.dim)
        r_w, t_w = self._world_rigid(flat, self._link_frames)
        parts = []
        for i, name in enumerate(self._links):
            mat = np.eye(4)
            mat[:3, :3] = r_w[i, 0].detach().cpu().double().numpy()
            mat[:3, 3] = t_w[i, 0].detach().cpu().double().numpy()
            parts.append(self.description.link_meshes[name].copy().apply_transform(mat))
        return trimesh.util.concatenate(parts)


class ShadowHand(HandModel):
    """The ShadowHand of gymnasium-robotics (default) or of a user's URDF.

    Args:
        device: torch device.
        n_surface_points: surface points sampled by area over the links (forearm excluded).
        seed: surface sampling seed.
        urdf_path: load this URDF instead of the gymnasium-robotics MJCF (e.g. DGA's
            `sr_grasp_description`); its joints then keep the URDF's names and order.
        translation_bounds: see `HandModel.set_bounds`.
        joint_bounds: see `HandModel.set_bounds`.
    """

    def __init__(
        self,
        device: str | torch.device = "cpu",
        n_surface_points: int = 2048,
        seed: int = 0,
        urdf_path: str | Path | None = None,
        translation_bounds=None,
        joint_bounds=None,
    ) -> None:
        description = from_urdf(urdf_path) if urdf_path is not None else _cached_gymnasium_description()
        super().__init__(description, device=device, n_surface_points=n_surface_points, seed=seed,
                         translation_bounds=translation_bounds, joint_bounds=joint_bounds)


_GYM_DESCRIPTION: HandDescription | None = None


def _cached_gymnasium_description() -> HandDescription:
    # Building the description compiles the MJCF and converts meshes (~0.3 s); hands
    # are created often (tests, workers), the description never changes in a process.
    global _GYM_DESCRIPTION
    if _GYM_DESCRIPTION is None:
        _GYM_DESCRIPTION = from_gymnasium_mjcf()
    return _GYM_DESCRIPTION
