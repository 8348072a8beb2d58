"""Hand descriptions: a kinematic chain, joint order and limits, and per-link meshes.

A description is everything `HandModel` needs that comes from a file. Two sources:
- the gymnasium-robotics ShadowHand MJCF (the default, `from_gymnasium_mjcf`);
- a user's URDF (`from_urdf`), e.g. the `sr_grasp_description` ShadowHand used by DGA's
  datasets, whose joints are named one higher and whose root frame differs (see
  ../shared/REFERENCE.md): a state is only meaningful with the description it was made
  for, so `HandDescription.record()` is stored next to every saved state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh

from effgrasp.hand_names import GYMNASIUM_HAND

__all__ = ["HandDescription", "KeypointSpec", "from_gymnasium_mjcf", "from_urdf"]


@dataclass(frozen=True)
class KeypointSpec:
    """One keypoint: a fixed point in a link's frame.

    Attributes:
        link: link name.
        local: (3,) position in the link frame, metres.
        kind: "phalanx" (centre of a phalanx mesh) or "tip" (fingertip).
    """

    link: str
    local: tuple[float, float, float]
    kind: str


@dataclass
class HandDescription:
    """A hand model as read from its file.

    Attributes:
        name: short identifier stored with saved states.
        source: the file the description was read from.
        chain: pytorch-kinematics chain whose root frame is the hand root frame.
        joint_names: joint names in state order (J,).
        joint_limits: (J, 2) float32 radians.
        link_meshes: visual mesh of each link in its own frame (links without one omitted).
        keypoints: keypoint specification (one centre per phalanx plus fingertips).
        root: a sentence saying what the root frame is.
    """

    name: str
    source: Path
    chain: object
    joint_names: tuple[str, ...]
    joint_limits: np.ndarray
    link_meshes: dict[str, trimesh.Trimesh]
    keypoints: tuple[KeypointSpec, ...]
    root: str
    extra: dict = field(default_factory=dict)

    def record(self) -> dict:
        """A JSON-serialisable summary saved next to states (grasp files, datasets)."""
        return {
            "name": self.name,
            "source": str(self.source),
            "root": self.root,
            "joint_names": list(self.joint_names),
            "dim": 9 + len(self.joint_names),
        }


# Links that are phalanges, by the naming of both ShadowHand descriptions; the distal
# ones also carry a fingertip keypoint.
_PHALANX_WORDS = ("proximal", "middle", "distal")


def _is_phalanx(link: str) -> bool:
    return any(w in link for w in _PHALANX_WORDS)


def _default_keypoints(link_meshes: dict[str, trimesh.Trimesh], tip_axis: np.ndarray) -> tuple[KeypointSpec, ...]:
    """One keypoint at the centre of each phalanx mesh plus one at each fingertip.

    The fingertip is the distal mesh's vertex furthest along the link's long axis
    (`tip_axis`, +z in both ShadowHand descriptions), so it needs no per-model table.
    """
    specs = []
    for link, mesh in link_meshes.items():
        if not _is_phalanx(link):
            continue
        centre = mesh.bounds.mean(axis=0)
        specs.append(KeypointSpec(link, tuple(float(c) for c in centre), "phalanx"))
        if "distal" in link:
            # The tip on the finger's centre line, at the mesh's far end along the axis:
            # a rim vertex's lateral offset would bias the keypoint pair distances.
            reach = float((mesh.vertices @ tip_axis).max() - centre @ tip_axis)
            tip = centre + reach * tip_axis
            specs.append(KeypointSpec(link, tuple(float(c) for c in tip), "tip"))
    return tuple(specs)


def _chain_from_mjmodel(model, root_body: str, prefix: str):
    """Build a pytorch-kinematics chain from a compiled MuJoCo model.

    pytorch-kinematics 0.10's own `build_chain_from_mjcf` looks joint types up in a dict
    keyed by `mujoco.mjtJoint` members, which mujoco >= 3.3 no longer hashes like the
    int32 the model stores (KeyError(np.int32(3))). Building the frames here from the
    compiled model avoids that and lets the chain start at our hand root frame rather
    than at a body: the root frame is `root_body`'s frame with its own joint at zero.
    """
    import mujoco
    import pytorch_kinematics as pk
    import pytorch_kinematics.transforms as tf

    def strip(name: str) -> str:
        return name[len(prefix):] if name.startswith(prefix) else name

    root_id = model.body(root_body).id
    children: dict[int, list[int]] = {}
    for b in range(1, model.nbody):
        children.setdefault(int(model.body_parentid[b]), []).append(b)

    def joint_of(body_id: int, offset):
        n = int(model.body_jntnum[body_id])
        if n == 0:
            return pk.frame.Joint(strip(model.body(body_id).name) + "_fixed")
        if n > 1:
            raise ValueError(f"body {model.body(body_id).name} has {n} joints; one per body is supported")
        j = int(model.body_jntadr[body_id])
        if int(model.jnt_type[j]) != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"joint {model.joint(j).name}: only hinge joints are supported")
        if np.abs(model.jnt_pos[j]).max() > 1e-9:
            # pk rotates about the joint frame's origin; an off-origin pivot would need
            # T(p) R T(-p), which pk's joint offset cannot express.
            raise ValueError(f"joint {model.joint(j).name} has a non-zero pivot {model.jnt_pos[j]}")
        return pk.frame.Joint(
            strip(model.joint(j).name),
            offset=None,
            axis=tuple(float(a) for a in model.jnt_axis[j]),
            joint_type="revolute",
            limits=(float(model.jnt_range[j][0]), float(model.jnt_range[j][1])),
        )

    def build(body_id: int, link_offset) -> "pk.frame.Frame":
        name = strip(model.body(body_id).name)
        frame = pk.frame.Frame(name=name, link=pk.frame.Link(name, offset=link_offset), joint=joint_of(body_id, None))
        frame.children = [
            build(c, tf.Transform3d(rot=torch.tensor(model.body_quat[c], dtype=torch.float32),
                                     pos=torch.tensor(model.body_pos[c], dtype=torch.float32)))
            for c in children.get(body_id, [])
        ]
        return frame

    root = pk.frame.Frame(name="root", link=pk.frame.Link("root", offset=None), joint=pk.frame.Joint("root_fixed"))
    # The root body itself sits at the root frame (identity link offset).
    root.children = [build(root_id, None)]
    return pk.chain.Chain(root, dtype=torch.float32)


def from_gymnasium_mjcf() -> HandDescription:
    """The gymnasium-robotics ShadowHand (24 joints, MJCF order WRJ1 ... THJ0)."""
    import trimesh

    from .assets import PREFIX, ROOT_BODY, load_shadowhand_assets

    assets = load_shadowhand_assets()
    chain = _chain_from_mjmodel(assets.model, ROOT_BODY, PREFIX)
    link_meshes = {}
    for body in assets.bodies:
        if not body.visual:
            continue
        parts = [trimesh.Trimesh(v, f, process=False) for v, f in body.visual]
        link_meshes[body.name[len(PREFIX):]] = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    return HandDescription(
        name=GYMNASIUM_HAND,
        source=assets.mjcf_path,
        chain=chain,
        joint_names=assets.joint_names,
        joint_limits=assets.joint_limits.astype(np.float32),
        link_meshes=link_meshes,
        keypoints=_default_keypoints(link_meshes, np.array([0.0, 0.0, 1.0])),
        root="frame of body robot0:wrist with WRJ1 = 0 (forearm frame moved to the wrist joint)",
        extra={"mjcf_xml": assets.xml},
    )


_GYM_DESCRIPTION: HandDescription | None = None


def _cached_gymnasium_description() -> HandDescription:
    # Building the description compiles the MJCF and converts meshes (~0.3 s); hands
    # are created often (tests, workers), the description never changes in a process.
    global _GYM_DESCRIPTION
    if _GYM_DESCRIPTION is None:
        _GYM_DESCRIPTION = from_gymnasium_mjcf()
    return _GYM_DESCRIPTION


def from_urdf(path: str | Path, name: str | None = None, mesh_scale: float | None = None,
              tip_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> HandDescription:
    """A hand from a URDF file (e.g. DGA's `sr_grasp_description` ShadowHand).

    Mesh filenames are resolved relative to the URDF's folder (`package://` prefixes are
    stripped). The root frame is the URDF's root link.

    Args:
        path: the URDF file.
        name: identifier stored with states; defaults to the file stem.
        mesh_scale: overrides the scale given in the URDF's `<mesh scale=...>`.
        tip_axis: the distal links' long axis, used to place fingertip keypoints.

    Raises:
        FileNotFoundError: if the URDF or one of its meshes is missing.
        ValueError: if the file is not a URDF pytorch-kinematics can read.
    """
    import pytorch_kinematics as pk

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"hand URDF not found: {path}")
    try:
        chain = pk.build_chain_from_urdf(path.read_bytes())
    except Exception as exc:  # the parser raises assorted XML/key errors
        raise ValueError(f"{path}: not a readable URDF ({exc})") from exc
    chain = chain.to(dtype=torch.float32)
    joint_names = tuple(chain.get_joint_parameter_names())
    low, high = chain.get_joint_limits()
    limits = np.stack([np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32)], axis=1)

    link_meshes = {}
    for frame_name in chain.get_frame_names(exclude_fixed=False):
        frame = chain.find_frame(frame_name)
        parts = []
        for vis in frame.link.visuals:
            if vis.geom_type != "mesh":
                continue
            filename, scale = vis.geom_param
            rel = str(filename).split("://", 1)[-1]
            candidates = [path.parent / rel, path.parent / Path(rel).name]
            mesh_file = next((c for c in candidates if c.is_file()), None)
            if mesh_file is None:
                raise FileNotFoundError(f"{path}: mesh {filename} of link {frame.link.name} not found "
                                        f"(looked at {', '.join(map(str, candidates))})")
            mesh = trimesh.load(mesh_file, force="mesh", process=False)
            s = mesh_scale if mesh_scale is not None else (scale if scale is not None else 1.0)
            mesh.apply_scale(np.broadcast_to(np.asarray(s, dtype=np.float64), (3,))[0])
            mat = vis.offset.get_matrix()[0].double().numpy() if vis.offset is not None else np.eye(4)
            mesh.apply_transform(mat)
            parts.append(mesh)
        if parts:
            link_meshes[frame.link.name] = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    if not link_meshes:
        raise ValueError(f"{path}: no link has a visual mesh; surface points need meshes")
    return HandDescription(
        name=name or path.stem,
        source=path,
        chain=chain,
        joint_names=joint_names,
        joint_limits=limits,
        link_meshes=link_meshes,
        keypoints=_default_keypoints(link_meshes, np.asarray(tip_axis, dtype=np.float64)),
        root=f"root link of {path.name}",
    )
