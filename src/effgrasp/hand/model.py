"""The batched hand model, `HandModel`, and the default hand, `ShadowHand`.

State layout (DESIGN.md): `h = [t (3, m), r (6, first two columns of R), q (J joints, rad)]`,
D = 9 + J (33 for ShadowHand). (t, R) place the description's root frame in the object
frame. Every method accepts any leading shape `(..., D)`.

`HandModel` ties a description to the pieces in its sibling modules: the surface
sample (`surface`), its culling clusters (`clusters`), the keypoint pairs (`keypoints`),
the normalisation bounds (`normalization`), the state layout (`state`), forward
kinematics (`kinematics`) and the posing of point sets (`points`).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
import trimesh

from .clusters import SPHERE_POINTS, SUBSPHERE_POINTS, ClusterLayout, build_cluster_layout, build_clusters
from .description import HandDescription, _cached_gymnasium_description, from_urdf
from .keypoints import self_collision_pairs
from .kinematics import chain_frames, frames_in_object, transforms_in_object
from .normalization import DEFAULT_TRANSLATION_BOUNDS, check_bounds, denormalize, normalize, state_bounds
from .points import HandPoints, pose_link_points
from .state import check_state, make_state, rest_state, split_state
from .surface import sample_link_surfaces

# HandPoints, ClusterLayout and DEFAULT_TRANSLATION_BOUNDS live in the modules above and
# stay importable from here, where they were first defined.
__all__ = ["ClusterLayout", "HandModel", "HandPoints", "ShadowHand", "DEFAULT_TRANSLATION_BOUNDS"]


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
        surfaces = sample_link_surfaces([self.description.link_meshes[n] for n in self._links], n_points, seed,
                                        self.device)
        self.n_surface_points = sum(surfaces.counts)
        self._surface_counts = surfaces.counts
        # (3, n_link) per link, the layout the per-link GEMM wants.
        self._surface_local_t, self._normal_local_t = surfaces.points_t, surfaces.normals_t
        #: (N,) index into `surface_links` of the link that owns each surface point.
        self.surface_link_index = surfaces.link_index
        # Homogeneous local points (n_link, 4) = [x, y, z, 1]: one GEMM poses them.
        self._surface_local_h, self._normal_local_h = surfaces.points_h, surfaces.normals_h

    def _build_spheres(self) -> None:
        """The two levels of culling spheres over the surface points (`clusters.build_clusters`);
        each attribute set here is documented on `clusters.SurfaceClusters`."""
        clusters = build_clusters(self._surface_local_t, self.n_surface_points, self.dtype, self.device,
                                  max_points=SPHERE_POINTS, sub_points=SUBSPHERE_POINTS)
        self.sphere_radius = clusters.sphere_radius
        self.sphere_members = clusters.sphere_members
        self.sphere_counts = clusters.sphere_counts
        self.surface_sphere_index = clusters.surface_sphere_index
        self.subsphere_radius = clusters.subsphere_radius
        self.subsphere_members = clusters.subsphere_members
        self.subsphere_member_offset = clusters.subsphere_member_offset
        self.sphere_children = clusters.sphere_children
        # Homogeneous link-frame centres per link, posed like the surface points.
        self._sphere_local_h = clusters.sphere_local_h
        self._subsphere_local_h = clusters.subsphere_local_h

    def _build_keypoints(self) -> None:
        specs = [k for k in self.description.keypoints if k.link in self._frame_index]
        self.keypoint_specs = tuple(specs)
        self._kp_frames = torch.tensor([self._frame_index[k.link] for k in specs], device=self.device)
        self._kp_local = torch.tensor([k.local for k in specs], dtype=self.dtype, device=self.device)
        names = sorted({k.link for k in specs}, key=[k.link for k in specs].index)
        #: (M,) index of each keypoint's link in `keypoint_links` (pairs on one link are rigid).
        self.keypoint_link_index = torch.tensor([names.index(k.link) for k in specs], device=self.device)
        self.keypoint_links = tuple(names)
        self.keypoint_pair_mask = self_collision_pairs(self.chain, self._frame_index, names,
                                                       [k.link for k in specs]).to(self.device)
        # The palm centre (centre of the palm mesh's bounds) anchors the hand centre of the
        # surface pulling energy; descriptions without a "palm" link use the first link.
        palm = "palm" if "palm" in self.description.link_meshes else self._links[0]
        self.palm_link = palm
        self._palm_frame = torch.tensor([self._frame_index[palm]], device=self.device)
        self._palm_local = torch.tensor(self.description.link_meshes[palm].bounds.mean(axis=0),
                                        dtype=self.dtype, device=self.device)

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
            ValueError: if a bound has the wrong shape or lower >= upper somewhere; the
                bounds in use are then left as they were.
        """
        lower, upper = state_bounds(self.joint_limits, translation_bounds, joint_bounds)
        check_bounds(lower, upper)
        self.lower, self.upper = lower, upper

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
        return check_state(h, self.n_joints, self.device, self.dtype, allow_nan=allow_nan)

    def split_state(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(..., D) -> translation (..., 3), rotation matrix (..., 3, 3), joints (..., J)."""
        return split_state(h)

    def make_state(self, translation: torch.Tensor, rotation: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """Assemble states from translation (..., 3), rotation (..., 3, 3), joints (..., J)."""
        return make_state(translation, rotation, joints)

    def rest_state(self, n: int = 1) -> torch.Tensor:
        """(n, D) states at the origin, identity rotation, joints at zero clamped into
        their limits (an open, flat hand)."""
        return rest_state(self.joint_limits, n)

    # ------------------------------------------------------------------ kinematics
    def _frames(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Base rotation (N,3,3), base translation (N,3), chain frames (F,N,4,4) for flat h."""
        return chain_frames(self.chain, self._chain_perm, h)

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
        world = transforms_in_object(*self._frames(flat))  # (F, N, 4, 4)
        return {name: world[i].reshape(*lead, 4, 4) for name, i in self._frame_index.items()}

    def _world_rigid(self, flat: torch.Tensor, frame_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotations (L,N,3,3) and translations (L,N,3) of the selected frames, base folded in."""
        rot, t, frames = self._frames(flat)
        return frames_in_object(rot, t, frames[frame_ids])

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
        points = pose_link_points(r_w, t_w, self._surface_local_h).reshape(*lead, self.n_surface_points, 3)
        if not return_normals:
            return points
        nrm = pose_link_points(r_w, None, self._normal_local_h)
        return points, nrm.reshape(*lead, self.n_surface_points, 3)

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
        frames_r, frames_t = frames_in_object(*self._frames(flat))  # (F, N, 3, 3), (F, N, 3)
        r_s, t_s = frames_r[self._link_frames], frames_t[self._link_frames]
        points = pose_link_points(r_s, t_s, self._surface_local_h) if surface else None
        kp = torch.einsum("mnij,mj->mni", frames_r[self._kp_frames], self._kp_local) + frames_t[self._kp_frames]
        palm = torch.einsum("nij,j->ni", frames_r[self._palm_frame[0]], self._palm_local) + frames_t[self._palm_frame[0]]
        centres = sub = None
        if spheres:
            centres = pose_link_points(r_s, t_s, self._sphere_local_h)
            centres = centres.reshape(*lead, centres.shape[-2], 3)
            sub = pose_link_points(r_s, t_s, self._subsphere_local_h)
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
            self._cluster_layout = build_cluster_layout(
                self._surface_local_h, self._sphere_local_h, self._subsphere_local_h, self.sphere_radius,
                self.sphere_children, self.subsphere_radius, self.subsphere_members, self.subsphere_member_offset)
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
