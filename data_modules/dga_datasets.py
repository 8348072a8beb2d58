"""The five benchmark datasets, as DexGrasp-Anything (DGA) distributes them.

Users bring the files; each module reads one dataset's layout from `root`
(../shared/REFERENCE.md). Conventions each module converts:

| dataset | grasp file | split | point clouds vs. `scale` | meshes |
|---|---|---|---|---|
| DexGraspNet | dexgraspnet_shadowhand_downsample.pt | grasp.json | multiplied | obj_scale_urdf/{name}.obj |
| UniDexGrasp | unidexgrasp_shadowhand[_downsample].pt | grasp.json | divided | obj_scale_urdf/{name}.obj or DFCData/obj_scale_urdf/{name}.obj |
| RealDex | realdex_shadowhand[_downsample].pt | grasp.json | divided (x 1/scale) | meshdata/{name}.obj |
| DexGRAB | DexGRAB_shadowhand_downsample.pt | fixed lists | ignored | contact_meshes/{name}.ply |
| MultiDex | shadowhand/shadowhand[_downsample].pt | fixed 48/10 lists | ignored | object/{set}/{obj}/{obj}.stl |

Meshes are assumed to be at the same base scale as the point-cloud file: the mesh of an
object gets exactly the factor its cloud gets (`base.scale_factor`: scale, 1 / scale or
1), so `ObjectEntry.scale` is that factor, not the stored `scale`. A `scale` field is
required in every grasp of the datasets that apply it (DexGraspNet, UniDexGrasp,
RealDex). Layouts in full: docs/datasets.md.

States are meaningful with DGA's ShadowHand URDF (`sr_grasp_description`), whose last
thumb joint and root frame differ from the gymnasium-robotics MJCF (`hand_convention =
"dga_urdf"`): pass its URDF to the hand (`ShadowHand(urdf_path=...)`) for guidance. The
simulators run the MJCF hand only, so these grasps are not simulated (docs/datasets.md,
"Hand convention").
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from .base import GraspDataModule

__all__ = [
    "DexGraspNetDataModule",
    "UniDexGraspDataModule",
    "RealDexDataModule",
    "DexGRABDataModule",
    "MultiDexDataModule",
]

_DGA_HINT = ("The files are distributed with DexGrasp-Anything (DGA); download them yourself and point "
             "data.root at the folder (effgrasp never downloads datasets).")


class DexGraspNetDataModule(GraspDataModule):
    """DexGraspNet (DGA's ShadowHand release)."""

    name = "dexgraspnet"
    source_hint = _DGA_HINT
    point_scale = "multiply"
    mesh_pattern = "obj_scale_urdf/{name}.obj"

    def grasp_relpath(self) -> str:
        return "dexgraspnet_shadowhand_downsample.pt"

    def mesh_path(self, name: str) -> Path:
        return self.root / "obj_scale_urdf" / f"{name}.obj"


class UniDexGraspDataModule(GraspDataModule):
    """UniDexGrasp (DGA's ShadowHand release).

    Meshes: `<root>/obj_scale_urdf/{name}.obj`, or where DGA's release keeps them,
    `<root>/DFCData/obj_scale_urdf/{name}.obj` (the first that has the file).
    """

    name = "unidexgrasp"
    source_hint = _DGA_HINT
    point_scale = "divide"
    mesh_pattern = "obj_scale_urdf/{name}.obj or DFCData/obj_scale_urdf/{name}.obj"

    def grasp_relpath(self) -> str:
        return "unidexgrasp_shadowhand_downsample.pt" if self.downsample else "unidexgrasp_shadowhand.pt"

    def mesh_path(self, name: str) -> Path:
        direct = self.root / "obj_scale_urdf" / f"{name}.obj"
        nested = self.root / "DFCData" / "obj_scale_urdf" / f"{name}.obj"
        return nested if not direct.is_file() and nested.is_file() else direct


class RealDexDataModule(GraspDataModule):
    """RealDex (DGA's ShadowHand release)."""

    name = "realdex"
    source_hint = _DGA_HINT
    point_scale = "divide"
    mesh_pattern = "meshdata/{name}.obj"

    def grasp_relpath(self) -> str:
        return "realdex_shadowhand_downsample.pt" if self.downsample else "realdex_shadowhand.pt"

    def mesh_path(self, name: str) -> Path:
        return self.root / "meshdata" / f"{name}.obj"


class DexGRABDataModule(GraspDataModule):
    """DexGRAB: splits are fixed object lists (as in DGA's loader); the scale is ignored."""

    name = "dexgrab"
    source_hint = _DGA_HINT
    point_scale = "ignore"
    mesh_pattern = "contact_meshes/{name}.ply"
    split_file = None
    TRAIN: ClassVar[tuple[str, ...]] = (
        "fryingpan", "binoculars", "mug", "bowl", "phone", "hand", "doorknob", "spheresmall", "pyramidlarge",
        "cylindersmall", "spheremedium", "piggybank", "alarmclock", "scissors", "wineglass", "knife", "headphones",
        "flashlight", "cubelarge", "elephant", "watch", "cubesmall", "stanfordbunny", "toruslarge", "teapot",
        "airplane", "flute", "train", "banana", "apple", "toothbrush", "mouse", "spherelarge", "stapler", "stamp",
        "toothpaste", "lightbulb", "hammer", "cubemedium", "waterbottle", "cup",
    )
    TEST: ClassVar[tuple[str, ...]] = (
        "torusmedium", "cylinderlarge", "eyeglasses", "cylindermedium", "camera", "pyramidmedium", "gamecontroller",
        "duck", "pyramidsmall", "torussmall", "table", "wristwatch", "coffeemug", "rubberduck", "cubemiddle",
    )

    def grasp_relpath(self) -> str:
        return "DexGRAB_shadowhand_downsample.pt"

    def split_objects(self) -> dict[str, list[str]]:
        return {"train": list(self.TRAIN), "test": list(self.TEST), "all": list(self.TRAIN + self.TEST)}

    def mesh_path(self, name: str) -> Path:
        return self.root / "contact_meshes" / f"{name}.ply"


class MultiDexDataModule(GraspDataModule):
    """MultiDex (MultiDex_UR): per-grasp tuples with the object's rotation; fixed 48/10 lists."""

    name = "multidex"
    source_hint = _DGA_HINT
    point_scale = "ignore"
    grasp_layout = "multidex"
    mesh_pattern = "object/{set}/{obj}/{obj}.stl (name '{set}+{obj}')"
    split_file = None
    TRAIN: ClassVar[tuple[str, ...]] = tuple(
        [f"contactdb+{n}" for n in (
            "alarm_clock", "banana", "binoculars", "cell_phone", "cube_large", "cube_medium", "cube_small",
            "cylinder_large", "cylinder_small", "elephant", "flashlight", "hammer", "light_bulb", "mouse",
            "piggy_bank", "ps_controller", "pyramid_large", "pyramid_medium", "pyramid_small", "stanford_bunny",
            "stapler", "toothpaste", "torus_large", "torus_medium", "torus_small", "train")]
        + [f"ycb+{n}" for n in (
            "bleach_cleanser", "cracker_box", "foam_brick", "gelatin_box", "hammer", "lemon", "master_chef_can",
            "mini_soccer_ball", "mustard_bottle", "orange", "peach", "pitcher_base", "plum", "power_drill",
            "pudding_box", "rubiks_cube", "sponge", "strawberry", "sugar_box", "toy_airplane", "tuna_fish_can",
            "wood_block")]
    )
    TEST: ClassVar[tuple[str, ...]] = (
        "contactdb+apple", "contactdb+camera", "contactdb+cylinder_medium", "contactdb+rubber_duck",
        "contactdb+door_knob", "contactdb+water_bottle", "ycb+baseball", "ycb+pear", "ycb+potted_meat_can",
        "ycb+tomato_soup_can",
    )

    def grasp_relpath(self) -> str:
        return "shadowhand/shadowhand_downsample.pt" if self.downsample else "shadowhand/shadowhand.pt"

    def split_objects(self) -> dict[str, list[str]]:
        return {"train": list(self.TRAIN), "test": list(self.TEST), "all": list(self.TRAIN + self.TEST)}

    def mesh_path(self, name: str) -> Path:
        dataset, _, obj = name.partition("+")
        return self.root / "object" / dataset / obj / f"{obj}.stl"
