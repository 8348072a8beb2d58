"""A URDF of the ShadowHand generated from the compiled MuJoCo model, cached on disk.

Why not `pybullet.loadMJCF`: it ignores `<include>` (the gymnasium-robotics hand is split
over three included files) and tendons, so no hand joints come out. We write the URDF
from the *compiled* `mujoco.MjModel` instead: one link per MuJoCo hand body, one revolute
joint per hinge (axis, limits), MuJoCo's masses and inertias, visual OBJs from its
meshes, and one of two collision models:

- ``"hulls"`` (default): the convex hull of each link's visual meshes. The MJCF capsules
  are thinner than the visual fingers (see docs/sim_validation.md), and the generator's
  energies and the penetration metric work on the visual surface, so the simulator
  should collide with (nearly) the same surface.
- ``"capsules"``: the MJCF's own capsules and boxes.

The URDF's base link is the hand root frame (DESIGN.md): the frame of `robot0:wrist` with
WRJ1 at zero, so a state's (t, R) is exactly the pose of the base link. The base link's
inertial frame is the identity, so pybullet's base centre-of-mass frame equals the link
frame (`getBasePositionAndOrientation` returns the former).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from effgrasp.hand_names import GYMNASIUM_HAND

__all__ = ["COLLISION_MODELS", "ROOT_LINK", "HandURDF", "cache_dir", "hand_urdf"]

#: Bump when the generated files change, so stale caches are not reused.
GENERATOR_VERSION = "3"
ROOT_LINK = "hand_root"
COLLISION_MODELS = ("hulls", "capsules")


def cache_dir() -> Path:
    """effgrasp's on-disk cache: `$EFFGRASP_CACHE`, else `~/.cache/effgrasp`."""
    env = os.environ.get("EFFGRASP_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "effgrasp"


@dataclass(frozen=True)
class HandURDF:
    """A generated hand URDF on disk.

    Attributes:
        path: the `.urdf` file.
        joint_names: the 24 movable joints in MJCF order (without the `robot0:` prefix);
            pybullet joint indices follow URDF order, map them by name.
        link_names: URDF link names of the hand bodies (prefix removed), MJCF order.
        collision: the collision model, one of COLLISION_MODELS.
        description: JSON-serialisable summary written into metrics files.
    """

    path: Path
    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]
    collision: str
    description: dict


def _rpy(quat_wxyz: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = quat_wxyz
    # URDF rpy is fixed-axis X then Y then Z, i.e. scipy's extrinsic "xyz".
    return Rotation.from_quat([x, y, z, w]).as_euler("xyz")


def _fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.ravel(v))


def _origin(pos, quat_wxyz) -> str:
    return f'<origin xyz="{_fmt(pos)}" rpy="{_fmt(_rpy(np.asarray(quat_wxyz, dtype=np.float64)))}"/>'


def _write_obj(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _hull(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    hull = trimesh.Trimesh(verts, process=False).convex_hull
    return np.asarray(hull.vertices), np.asarray(hull.faces)


def _cache_key(assets, collision: str) -> str:
    import mujoco

    h = hashlib.sha256()
    h.update(f"{GENERATOR_VERSION}|{collision}|{mujoco.__version__}|".encode())
    h.update(assets.xml.encode())
    for bg in assets.bodies:
        for verts, _ in bg.visual:
            h.update(np.ascontiguousarray(verts, dtype=np.float64).tobytes()[:4096])
    return h.hexdigest()[:16]


def _urdf_text(
    assets, collision: str, mesh_files: dict[str, tuple[str | None, str | None]]
) -> str:
    import mujoco

    model = assets.model
    root_body = model.body("robot0:wrist")
    # Hand root frame relative to the wrist body's parent (the forearm): the wrist offset.
    root_pos = np.asarray(root_body.pos, dtype=np.float64)
    hand_bodies = {bg.name for bg in assets.bodies}
    by_name = {bg.name: bg for bg in assets.bodies}
    prefix = "robot0:"
    out = ['<?xml version="1.0"?>', '<robot name="effgrasp_shadowhand">']
    # Base link: tiny inertia at the identity (fixed base; keeps the CoM frame = link frame).
    out.append(
        f'  <link name="{ROOT_LINK}"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/>'
        '<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial></link>'
    )
    for b in range(model.nbody):
        name = model.body(b).name
        if name not in hand_bodies:
            continue
        link = name.removeprefix(prefix)
        parent_id = int(model.body_parentid[b])
        parent_name = model.body(parent_id).name
        pos = np.asarray(model.body_pos[b], dtype=np.float64).copy()
        quat = np.asarray(model.body_quat[b], dtype=np.float64).copy()
        if parent_name in hand_bodies:
            parent_link = parent_name.removeprefix(prefix)
        else:
            if name != "robot0:wrist":
                raise ValueError(
                    f"ShadowHand body {name} hangs off non-hand body {parent_name}"
                )
            parent_link = ROOT_LINK
            pos = (
                pos - root_pos
            )  # the root frame sits at the wrist offset, same rotation
        mass = max(float(model.body_mass[b]), 1e-4)
        inertia = np.maximum(np.asarray(model.body_inertia[b], dtype=np.float64), 1e-8)
        parts = [f'  <link name="{link}">']
        parts.append(
            f'    <inertial>{_origin(model.body_ipos[b], model.body_iquat[b])}<mass value="{mass:.9g}"/>'
            f'<inertia ixx="{inertia[0]:.9g}" ixy="0" ixz="0" iyy="{inertia[1]:.9g}" iyz="0" izz="{inertia[2]:.9g}"/>'
            "</inertial>"
        )
        visual_file, hull_file = mesh_files[name]
        if visual_file:
            parts.append(
                f'    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename={quoteattr(visual_file)}/>'
                "</geometry></visual>"
            )
        if collision == "hulls":
            if hull_file:
                parts.append(
                    f'    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename={quoteattr(hull_file)}/>'
                    "</geometry></collision>"
                )
        else:
            for c in by_name[name].collision:
                size = c["size"]
                if c["type"] == "capsule":
                    geom = (
                        f'<capsule radius="{size[0]:.9g}" length="{2 * size[1]:.9g}"/>'
                    )
                elif c["type"] == "box":
                    geom = f'<box size="{_fmt(2 * size[:3])}"/>'
                elif c["type"] == "sphere":
                    geom = f'<sphere radius="{size[0]:.9g}"/>'
                else:
                    raise ValueError(
                        f"collision geom {c['name']} of type {c['type']} is not supported"
                    )
                parts.append(
                    f"    <collision>{_origin(c['pos'], c['quat'])}<geometry>{geom}</geometry></collision>"
                )
        parts.append("  </link>")
        out.extend(parts)
        joints = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) == b]
        if len(joints) > 1:
            raise ValueError(
                f"body {name} has {len(joints)} joints; the URDF writer expects at most one"
            )
        if joints:
            j = joints[0]
            if int(model.jnt_type[j]) != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"joint {model.joint(j).name} is not a hinge")
            if np.abs(model.jnt_pos[j]).max() > 1e-12:
                # A hinge off the body origin would need an extra link; the hand has none.
                raise ValueError(
                    f"joint {model.joint(j).name} is not at its body's origin"
                )
            lo, hi = (float(x) for x in model.jnt_range[j])
            jname = model.joint(j).name.removeprefix(prefix)
            out.append(
                f'  <joint name="{jname}" type="revolute"><parent link="{parent_link}"/><child link="{link}"/>'
                f'{_origin(pos, quat)}<axis xyz="{_fmt(model.jnt_axis[j])}"/>'
                f'<limit lower="{lo:.9g}" upper="{hi:.9g}" effort="100" velocity="10"/></joint>'
            )
        else:
            out.append(
                f'  <joint name="{link}_fixed" type="fixed"><parent link="{parent_link}"/><child link="{link}"/>'
                f"{_origin(pos, quat)}</joint>"
            )
    out.append("</robot>")
    return "\n".join(out) + "\n"


def hand_urdf(collision: str = "hulls", cache: Path | None = None) -> HandURDF:
    """Generate (or reuse from the cache) the ShadowHand URDF and its OBJ meshes.

    The files are written into a temporary folder that is renamed into place, so
    concurrent workers never read a half-written cache entry.

    Args:
        collision: "hulls" (convex hull of each link's visual meshes) or "capsules"
            (the MJCF's collision capsules and boxes).
        cache: cache root (default: `cache_dir()`).

    Returns:
        The URDF's path and names.
    """
    from effgrasp.hand.assets import load_shadowhand_assets

    if collision not in COLLISION_MODELS:
        raise ValueError(
            f"collision must be one of {COLLISION_MODELS}, got {collision!r}"
        )
    assets = load_shadowhand_assets()
    key = _cache_key(assets, collision)
    root = (cache or cache_dir()) / "urdf"
    final = root / f"shadowhand_{collision}_{key}"
    urdf_path = final / "shadowhand.urdf"
    if not urdf_path.is_file():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp_", dir=root))
        try:
            mesh_files: dict[str, tuple[str | None, str | None]] = {}
            for bg in assets.bodies:
                link = bg.name.removeprefix("robot0:")
                visual_file = hull_file = None
                if bg.visual:
                    offsets = np.cumsum([0] + [len(v) for v, _ in bg.visual[:-1]])
                    verts = np.concatenate([v for v, _ in bg.visual])
                    faces = np.concatenate(
                        [f + o for (_, f), o in zip(bg.visual, offsets)]
                    )
                    _write_obj(tmp / f"{link}_visual.obj", verts, faces)
                    visual_file = str(final / f"{link}_visual.obj")
                    hv, hf = _hull(verts)
                    _write_obj(tmp / f"{link}_hull.obj", hv, hf)
                    hull_file = str(final / f"{link}_hull.obj")
                mesh_files[bg.name] = (visual_file, hull_file)
            (tmp / "shadowhand.urdf").write_text(
                _urdf_text(assets, collision, mesh_files)
            )
            try:
                os.rename(tmp, final)
            except OSError:
                if not urdf_path.is_file():  # not a lost race: a real error
                    raise
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    link_names = tuple(bg.name.removeprefix("robot0:") for bg in assets.bodies)
    description = {
        "name": GYMNASIUM_HAND,
        "mjcf": str(assets.mjcf_path),
        "urdf": str(urdf_path),
        "collision": collision,
        "root_frame": "robot0:wrist frame at WRJ1 = 0",
    }
    return HandURDF(
        path=urdf_path,
        joint_names=tuple(assets.joint_names),
        link_names=link_names,
        collision=collision,
        description=description,
    )
