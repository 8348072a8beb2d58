"""The ShadowHand description shipped by `gymnasium-robotics` (Apache-2.0 MJCF + STL files).

The package's `robot.xml` is a fragment: it relies on `shared.xml` (defaults, tendons,
actuators) and `shared_asset.xml` (meshes in millimetres, scaled 0.001), which the env
XMLs pull in with `<include>`. We wrap the three files in a minimal model, compile it
with MuJoCo, and read every geometric fact (body offsets, joint axes and limits, mesh
vertices) from the *compiled* model, so that MuJoCo's own mesh re-centring and unit
scaling are applied exactly once.

Hand root frame (the frame that a state's translation and rotation place in the object
frame): the frame of body `robot0:wrist` with WRJ1 at zero, i.e. the forearm frame moved
to the wrist joint centre. It sits ~0.1 m behind the palm centre, far closer than the
forearm base (0.35 m), which keeps rotations of the state from swinging the fingers
through large arcs.
"""

from __future__ import annotations

import functools
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ROOT_BODY",
    "PREFIX",
    "ShadowHandAssets",
    "gymnasium_robotics_assets_dir",
    "shadowhand_mjcf_path",
    "load_shadowhand_assets",
]

PREFIX = "robot0:"
#: Body whose parent frame (plus this body's offset) is the hand root frame.
ROOT_BODY = PREFIX + "wrist"
#: Bodies that are not part of the hand proper (no surface points, no collision).
EXCLUDED_BODIES = ("world", PREFIX + "hand mount", PREFIX + "forearm")


def gymnasium_robotics_assets_dir() -> Path:
    """Folder `gymnasium_robotics/envs/assets` of the installed package.

    Found through the import system without importing the package (its import prints
    warnings and pulls in gymnasium).

    Raises:
        FileNotFoundError: if gymnasium-robotics is not installed.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "the ShadowHand model comes from the 'gymnasium-robotics' package, which is not "
            "installed: run `make setup` (or `pip install gymnasium-robotics`)"
        )
    root = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets"
    if not (root / "hand" / "robot.xml").is_file():
        raise FileNotFoundError(f"gymnasium-robotics is installed but {root / 'hand' / 'robot.xml'} is missing")
    return root


def shadowhand_mjcf_path() -> Path:
    """Path of the ShadowHand MJCF body file (`hand/robot.xml`) in gymnasium-robotics."""
    return gymnasium_robotics_assets_dir() / "hand" / "robot.xml"


def _wrapper_xml(assets: Path) -> str:
    hand = assets / "hand"
    return f"""<mujoco model="effgrasp_shadowhand">
  <compiler angle="radian" coordinate="local" meshdir="{assets / 'stls' / 'hand'}"
            texturedir="{assets / 'textures'}"/>
  <include file="{hand / 'shared.xml'}"/>
  <asset><include file="{hand / 'shared_asset.xml'}"/></asset>
  <worldbody><include file="{hand / 'robot.xml'}"/></worldbody>
</mujoco>"""


@dataclass(frozen=True)
class BodyGeometry:
    """Visual and collision geometry of one body, in that body's frame (metres).

    Attributes:
        name: MuJoCo body name (with the `robot0:` prefix).
        visual: list of (vertices (V, 3) float64, faces (F, 3) int64) visual meshes.
        collision: list of dicts {type: "capsule"|"box"|"sphere"|"mesh", pos (3,),
            quat (4,) wxyz, size (3,), and for meshes vertices/faces}.
    """

    name: str
    visual: list[tuple[np.ndarray, np.ndarray]]
    collision: list[dict]


@dataclass(frozen=True)
class ShadowHandAssets:
    """A compiled ShadowHand model and what effgrasp reads from it.

    Attributes:
        mjcf_path: the package's robot.xml.
        xml: the wrapper MJCF string that was compiled.
        model: the compiled `mujoco.MjModel`.
        joint_names: the 24 joint names without prefix, in MJCF order.
        joint_limits: (24, 2) float32 radians.
        bodies: geometry of every hand body (forearm excluded), in MJCF order.
    """

    mjcf_path: Path
    xml: str
    model: object
    joint_names: tuple[str, ...]
    joint_limits: np.ndarray
    bodies: tuple[BodyGeometry, ...]


def _primitive_mesh(gtype: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import mujoco
    import trimesh

    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        m = trimesh.creation.box(extents=2 * size[:3])
    elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        m = trimesh.creation.capsule(radius=size[0], height=2 * size[1], count=[16, 16])
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        m = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        m = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    else:
        raise ValueError(f"unsupported MuJoCo geom type {gtype} in the ShadowHand model")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _mesh_of_geom(model, g: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of geom g in its body's frame."""
    import mujoco

    gtype = int(model.geom_type[g])
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        verts = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float64)
        faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.int64)
    else:
        verts, faces = _primitive_mesh(gtype, np.asarray(model.geom_size[g], dtype=np.float64))
    rot = _quat_to_matrix(np.asarray(model.geom_quat[g], dtype=np.float64))
    verts = verts @ rot.T + np.asarray(model.geom_pos[g], dtype=np.float64)
    return verts, faces


@functools.lru_cache(maxsize=1)
def load_shadowhand_assets() -> ShadowHandAssets:
    """Compile the gymnasium-robotics ShadowHand and extract joints and geometry.

    Visual geoms are the `robot0:D_Vizual` class (group 1, no contacts) plus the two
    primitive visual boxes of the thumb base and hub; collision geoms are those with a
    non-zero contype (capsules and boxes). Cached: the model is compiled once a process.

    Returns:
        The compiled assets.
    """
    import mujoco

    assets = gymnasium_robotics_assets_dir()
    xml = _wrapper_xml(assets)
    model = mujoco.MjSpec.from_string(xml).compile()
    prefix_len = len(PREFIX)
    joint_names = tuple(model.joint(j).name[prefix_len:] for j in range(model.njnt))
    limits = np.asarray(model.jnt_range, dtype=np.float32).copy()

    bodies = []
    for b in range(model.nbody):
        name = model.body(b).name
        if name in EXCLUDED_BODIES:
            continue
        visual, collision = [], []
        for g in range(model.ngeom):
            if int(model.geom_bodyid[g]) != b:
                continue
            gname = model.geom(g).name
            if gname.startswith(PREFIX + "V_"):
                visual.append(_mesh_of_geom(model, g))
            if int(model.geom_contype[g]) != 0 or int(model.geom_conaffinity[g]) != 0:
                entry = {
                    "name": gname,
                    "type": mujoco.mjtGeom(int(model.geom_type[g])).name.removeprefix("mjGEOM_").lower(),
                    "pos": np.asarray(model.geom_pos[g], dtype=np.float64).copy(),
                    "quat": np.asarray(model.geom_quat[g], dtype=np.float64).copy(),
                    "size": np.asarray(model.geom_size[g], dtype=np.float64).copy(),
                }
                if entry["type"] == "mesh":
                    entry["vertices"], entry["faces"] = _mesh_of_geom(model, g)
                collision.append(entry)
        bodies.append(BodyGeometry(name=name, visual=visual, collision=collision))
    return ShadowHandAssets(
        mjcf_path=assets / "hand" / "robot.xml",
        xml=xml,
        model=model,
        joint_names=joint_names,
        joint_limits=limits,
        bodies=tuple(bodies),
    )
