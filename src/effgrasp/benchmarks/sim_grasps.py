"""The grasp sets of the simulation benchmark and the evaluator's sweep.

- `probe_file(path)`: one probe grasp of each `effgrasp.sim.probes.PROBE_KINDS` kind
  (good, bad and borderline) on each procedural object of `DEFAULT_OBJECTS`;
- `power_file(path)`: the 32 closed-finger power grasps of issue 11, touching, pushed
  1 cm in and moved 5 cm away (`POWER_VARIANTS`);
- `merged_grasps(files)`: several such files as one grasp dict, their `meta.kinds` joined.

Both files record each grasp's kind in `meta.kinds`, which `sim_sweep.validate` and
`effgrasp.benchmarks.validation` score per kind.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["DEFAULT_OBJECTS", "POWER_VARIANTS", "merged_grasps", "power_file", "probe_file"]

#: Procedural objects of the probe set: (family, seed).
DEFAULT_OBJECTS = (
    ("cylinder", 0),
    ("box", 0),
    ("sphere", 0),
    ("capsule", 0),
    ("ellipsoid", 0),
    ("convex_hull", 0),
    ("mug", 0),
    ("torus", 0),
)


def probe_file(
    path: str | os.PathLike[str], objects=DEFAULT_OBJECTS, kinds=None
) -> tuple[Path, list[str]]:
    """Write a grasp file holding one probe grasp of each kind on each object.

    Args:
        path: grasp file to write.
        objects: (family, seed) pairs.
        kinds: probe kinds (default: all of `effgrasp.sim.probes.PROBE_KINDS`).

    Returns:
        (path, kinds per grasp in file order).
    """
    from effgrasp.io import load_object
    from effgrasp.objects import default_cache_dir
    from effgrasp.sim.penetration import HandGeometry
    from effgrasp.sim.probes import PROBE_KINDS, probe_grasp
    from effgrasp.sim.world import SimWorld

    kinds = list(kinds or PROBE_KINDS)
    world = SimWorld()
    geom = HandGeometry(world.link_names, "hulls", n_hand_points=6000)
    entries = [
        {"name": f"{f}_{s}", "recipe": {"family": f, "seed": int(s)}, "scale": 1.0}
        for f, s in objects
    ]
    states, index, labels = [], [], []
    for k, entry in enumerate(entries):
        obj = load_object(entry, cache_dir=default_cache_dir())
        points = obj.points.numpy().astype(np.float64)
        sdf = obj.sdf_numpy

        for kind in kinds:
            states.append(probe_grasp(kind, world, geom, points, sdf))
            index.append(k)
            labels.append(kind)
    world.close()
    return _save_labelled(path, states, index, entries, "effgrasp.sim.probes", labels)


#: Variants of the power grasps (`power_file`): kind -> distance moved along the palm
#: normal (m, > 0 into the object), on top of closing the palm's gap for "pushed".
POWER_VARIANTS: dict[str, float] = {
    "power": 0.0,  # fingers touching, no penetration: should hold
    "power_pushed_1cm": 0.01,  # the palm moved to the object, then 1 cm in (Pen ~ 10 mm)
    "power_away_5cm": -0.05,  # 5 cm back from the object: should fail
}


def power_file(
    path: str | os.PathLike[str],
    variants=tuple(POWER_VARIANTS),
    angles: int = 8,
    palm_gap: float = 0.003,
) -> tuple[Path, list[str]]:
    """Write the closed-finger power grasps of issue 11 to a grasp file.

    Four objects (`effgrasp.sim.probes.POWER_SHAPES`: 5 x 5 x 10 cm box, capsule 5 cm
    thick and 13 cm long, 6 x 12 cm cylinder, 7 cm sphere; meshes written beside the
    file, `<stem>_meshes/`), each wrapped from `angles` approach angles about its long
    axis: the palm `palm_gap` from the object, each finger closed until it touches
    (`wrap_grasp(contact_depth=0)`: no penetration), then moved per `POWER_VARIANTS`
    ("power_pushed_1cm" by palm_gap + 1 cm, so the palm sits 1 cm deep).

    Returns:
        (path, kind of each grasp in file order).
    """
    from effgrasp.io import load_object
    from effgrasp.sim.penetration import HandGeometry
    from effgrasp.sim.probes import (
        POWER_SHAPES,
        approach_rotation,
        moved_grasp,
        power_mesh,
        wrap_grasp,
    )
    from effgrasp.sim.world import SimWorld

    path = Path(path)
    mesh_dir = path.parent / f"{path.stem}_meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    world = SimWorld()
    geom = HandGeometry(world.link_names, "hulls", n_hand_points=6000)
    entries, states, index, labels = [], [], [], []
    for k, name in enumerate(POWER_SHAPES):
        mesh_path = mesh_dir / f"{name}.obj"
        power_mesh(name).export(mesh_path)
        entry = {"name": name, "mesh_path": str(mesh_path), "scale": 1.0}
        entries.append(entry)
        obj = load_object(entry)
        points = obj.points.numpy().astype(np.float64)
        sdf = obj.sdf_numpy

        for a in range(angles):
            rot = approach_rotation(a * 2 * np.pi / angles)
            state = wrap_grasp(
                world, geom, points, sdf, rot=rot, palm_gap=palm_gap, contact_depth=0.0
            )
            for kind in variants:
                move = POWER_VARIANTS[kind] + (palm_gap if kind == "power_pushed_1cm" else 0.0)
                states.append(moved_grasp(state, move))
                index.append(k)
                labels.append(kind)
    world.close()
    return _save_labelled(path, states, index, entries, "effgrasp.benchmarks.sim.power_file", labels)


def _save_labelled(path: str | os.PathLike[str], states: list[np.ndarray], index: list[int], entries: list[dict],
                   sampler: str, labels: list[str]) -> tuple[Path, list[str]]:
    """Write the (33,) `states` with each one's kind in `meta.kinds`; returns (path, labels)."""
    from effgrasp.io import save_grasps

    save_grasps(path, np.asarray(states), index, entries, sampler=sampler, kinds=labels)
    return Path(path), labels


def merged_grasps(files) -> dict:
    """One grasp dict from several grasp files (objects and kinds concatenated)."""
    import torch

    from effgrasp.io import load_grasps

    parts = [load_grasps(f) for f in files]
    objects, states, index, kinds = [], [], [], []
    for d in parts:
        index.append(d["object_index"] + len(objects))
        objects += [dict(o) for o in d["objects"]]
        states.append(d["states"])
        kinds += list(d["meta"]["kinds"])
    out = dict(parts[0])
    out.update(
        states=torch.cat(states),
        object_index=torch.cat(index),
        objects=objects,
        meta={"kinds": kinds},
    )
    return out
