"""The MJCF of the MuJoCo grasp test: the hand, the object and the scene around them.

`scene_mjcf` assembles the model `MujocoWorld` compiles per object from `hand_mjcf` (the
compiled gymnasium-robotics hand under a mocap root, with pybullet's convex hulls or the
MJCF's capsules as collision geoms) and `object_mjcf` (a free body with one mesh geom per
convex part of `object_parts`). Why the hand and the contacts are modelled so:
effgrasp.sim.mujoco_world. Strings only: nothing here compiles or simulates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from effgrasp.sim.mujoco_settings import MujocoSettings
from effgrasp.sim.object_body import ObjectBody
from effgrasp.sim.protocol import SimProtocol

__all__ = ["PREFIX", "hand_mjcf", "object_mjcf", "object_parts", "scene_mjcf"]

#: Prefix of the gymnasium-robotics body and joint names (effgrasp.hand.assets.PREFIX;
#: not imported from there at module level: importing effgrasp.hand imports torch).
PREFIX = "robot0:"


def _f(values: Any) -> str:
    """Numbers as MJCF writes them: space-separated, 10 significant digits."""
    return " ".join(f"{float(x):.10g}" for x in np.ravel(values))


def hand_mjcf(protocol: SimProtocol, settings: MujocoSettings) -> tuple[str, list[str], list[str]]:
    """MJCF fragments of the hand: (asset lines, worldbody lines, actuator lines).

    The hand's bodies, inertias, joints and limits come from the compiled gymnasium-
    robotics model (`load_shadowhand_assets`), under a mocap body `hand_root` (the hand
    root frame, see effgrasp.hand.assets); the collision geoms are the hulls of the
    pybullet URDF or the MJCF's capsules (`protocol.collision`).
    """
    from effgrasp.hand.assets import load_shadowhand_assets
    from effgrasp.sim.urdf import hand_urdf

    assets = load_shadowhand_assets()
    model = assets.model
    by_name = {bg.name: bg for bg in assets.bodies}
    urdf_dir = Path(hand_urdf("hulls").path).parent if protocol.collision == "hulls" else None
    asset_lines: list[str] = []
    body_lines: dict[int, list[str]] = {}
    children: dict[int, list[int]] = {}
    hand_ids = [b for b in range(model.nbody) if model.body(b).name in by_name]
    armature = settings.armature
    for b in hand_ids:
        name = model.body(b).name
        link = name.removeprefix(PREFIX)
        parent = int(model.body_parentid[b])
        if name == PREFIX + "wrist":
            pos, parent = np.zeros(3), -1  # the root frame sits at the wrist offset
        else:
            pos = np.asarray(model.body_pos[b], dtype=np.float64)
        children.setdefault(parent, []).append(b)
        mass = max(float(model.body_mass[b]), 1e-4)
        inertia = np.maximum(np.asarray(model.body_inertia[b], dtype=np.float64), 1e-8)
        lines = [
            f'<body name="{link}" pos="{_f(pos)}" quat="{_f(model.body_quat[b])}">',
            f'<inertial pos="{_f(model.body_ipos[b])}" quat="{_f(model.body_iquat[b])}" mass="{mass:.9g}" '
            f'diaginertia="{_f(inertia)}"/>',
        ]
        for j in range(model.njnt):
            if int(model.jnt_bodyid[j]) != b:
                continue
            lo, hi = (float(x) for x in model.jnt_range[j])
            arm = float(model.dof_armature[model.jnt_dofadr[j]]) if armature == "mjcf" else float(armature)
            lines.append(
                f'<joint name="{model.joint(j).name.removeprefix(PREFIX)}" type="hinge" axis="{_f(model.jnt_axis[j])}" '
                f'range="{lo:.9g} {hi:.9g}" limited="true" armature="{arm:.9g}" damping="0"/>'
            )
        if urdf_dir is not None:
            hull = urdf_dir / f"{link}_hull.obj"
            if hull.is_file():
                asset_lines.append(f'<mesh name="hull_{link}" file="{hull}"/>')
                lines.append(f'<geom name="c_{link}" class="hand" type="mesh" mesh="hull_{link}"/>')
        else:
            for c in by_name[name].collision:
                gtype = c["type"]
                if gtype not in ("capsule", "box", "sphere"):
                    raise ValueError(f"collision geom {c['name']} of type {gtype} is not supported")
                size = np.asarray(c["size"], dtype=np.float64)
                size = size[:1] if gtype == "sphere" else size[:2] if gtype == "capsule" else size[:3]
                lines.append(
                    f'<geom class="hand" type="{gtype}" size="{_f(size)}" pos="{_f(c["pos"])}" quat="{_f(c["quat"])}"/>'
                )
        body_lines[b] = lines

    def emit(b: int) -> list[str]:
        out = list(body_lines[b])
        for child in children.get(b, []):
            out += emit(child)
        out.append("</body>")
        return out

    world = ['<body name="hand_root" mocap="true">']
    for root in children.get(-1, []):
        world += emit(root)
    world.append("</body>")
    actuators = [
        f'<position name="a_{n}" joint="{n}" kp="0" kv="0" forcerange="-1 1" forcelimited="true"/>'
        for n in assets.joint_names
    ]
    return "\n".join(asset_lines), world, actuators


def object_parts(mesh: Any) -> list[np.ndarray]:
    """The vertices of each convex part of `mesh`: the parts of the OBJ pybullet loads
    (`effgrasp.sim.decomposition.convex_parts_file`), one array per part, one MuJoCo mesh
    geom each (`decomposition.read_parts_file` says why the file is not read by trimesh)."""
    from effgrasp.sim.decomposition import convex_parts_file, read_parts_file

    path, _ = convex_parts_file(mesh)
    return read_parts_file(path)


def object_mjcf(parts: list[np.ndarray], body: ObjectBody) -> tuple[str, list[str]]:
    """MJCF fragments of the object: (asset lines, worldbody lines).

    One free body `object` with its frame at the centre of mass, the diagonal inertia of
    `body`, and one mesh geom per convex part (vertices moved to the CoM frame).

    Args:
        parts: `object_parts(mesh)`, vertices in the object frame, m.
        body: the object's mass properties.
    """
    center, mass, inertia = body.center, body.mass, body.inertia
    assets, lines = [], [
        f'<body name="object" pos="{_f(center)}">',
        '<freejoint name="object_free"/>',
        f'<inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{_f(inertia)}"/>',
    ]
    for i, part in enumerate(parts):
        verts = np.asarray(part, dtype=np.float64) - center
        assets.append(f'<mesh name="object_part{i}" vertex="{_f(verts)}"/>')
        lines.append(f'<geom name="object_part{i}" class="object" type="mesh" mesh="object_part{i}"/>')
    lines.append("</body>")
    return "\n".join(assets), lines


def scene_mjcf(protocol: SimProtocol, settings: MujocoSettings, hand: tuple[str, list[str], list[str]],
               object_assets: str, object_body: list[str]) -> str:
    """The MJCF of the whole grasp test: options, contact defaults, the hand and one object.

    Args:
        protocol: dt, gravity, friction.
        settings: MuJoCo's solver and contact constants.
        hand: `hand_mjcf(protocol, settings)`.
        object_assets, object_body: `object_mjcf(parts, body)`.
    """
    pr, s = protocol, settings
    hand_assets, hand_body, actuators = hand
    solimp = _f(s.solimp)
    flags = ""
    return "\n".join(
        [
            '<mujoco model="effgrasp_grasp_test">',
            '<compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            f'<option timestep="{pr.dt / int(s.substeps):.12g}" gravity="{_f(pr.gravity)}" integrator="{s.integrator}" '
            f'cone="{s.cone}" impratio="{s.impratio:.9g}" noslip_iterations="{int(s.noslip_iterations)}" '
            f'solver="{s.solver}" iterations="{int(s.iterations)}" tolerance="{s.tolerance:.3g}">{flags}</option>',
            "<default>",
            # Hand: contype 1 / conaffinity 2, object: 2 / 1, so hand-hand pairs never collide
            # (no self-collision, as in pybullet) and every hand-object pair does.
            f'<default class="hand"><geom contype="1" conaffinity="2" condim="{s.condim}" '
            f'friction="{pr.friction:.9g} 0 0" solref="{_f(s.solref)}" solimp="{solimp}" margin="{s.margin:.9g}" '
            'density="0"/></default>',
            f'<default class="object"><geom contype="2" conaffinity="1" condim="{s.condim}" '
            f'friction="{pr.friction:.9g} 0 0" solref="{_f(s.solref)}" solimp="{solimp}" margin="{s.margin:.9g}" '
            'density="0"/></default>',
            "</default>",
            "<asset>",
            hand_assets,
            object_assets,
            "</asset>",
            "<worldbody>",
            *hand_body,
            *object_body,
            "</worldbody>",
            "<actuator>",
            *actuators,
            "</actuator>",
            "</mujoco>",
        ]
    )
