"""The objects of a split as callbacks and evaluators need them: one `ObjectEntry` (name,
mesh, scale) per object and scale (`object_entries`).

An object whose grasps come at several scales (DexGraspNet's releases hold each object at
several) is one entry per scale, named ``{name}@{factor:g}``, since its grasps hold on that
size only; the name never reads as another object's (`_scale_entry_name`). The factor is
`data_modules.dataset.scale_factor` of the dataset's convention and the stored scale: the
very factor the object's point cloud gets, so the mesh gets it too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from effgrasp.errors import InputError
from effgrasp.io.dga import GraspRecords

from .dataset import scale_factor

__all__ = ["ObjectEntry", "object_entries"]


@dataclass(frozen=True)
class ObjectEntry:
    """One object of a split, as callbacks and evaluators need it.

    Attributes:
        name: object name as in the grasp file, or ``{name}@{factor:g}`` for one of the
            scales of an object whose grasps come at several.
        mesh_path: its mesh (None for datasets without mesh files).
        scale: factor that multiplies the mesh file's vertices: `scale_factor` of the
            dataset's convention and the grasps' stored scale, i.e. the very factor
            their point cloud gets (`object_points` takes it too).
        recipe: for procedural objects, {"family", "seed"} (None otherwise).
    """

    name: str
    mesh_path: str | None
    scale: float
    recipe: dict | None = None


def _scale_entry_name(name: str, factor: float, taken: set[str]) -> str:
    """``{name}@{factor:g}``, or with every digit of the factor where that short name is
    an object's own or another entry's (``obj@2`` beside an object named so); `taken`
    gains the name.

    Raises:
        InputError: even the full name is taken.
    """
    for candidate in (f"{name}@{factor:g}", f"{name}@{factor!r}"):
        if candidate not in taken:
            taken.add(candidate)
            return candidate
    raise InputError(f"object {name!r} at scale {factor!r}: its entry name {name}@{factor!r} is an object's "
                     f"name in the grasp file too; rename that object")


def object_entries(records: GraspRecords, indices: np.ndarray, point_scale: str,
                   mesh_path: Callable[[str], Path | None], object_recipe: Callable[[str], dict | None],
                   entry_objects: dict[str, str]) -> tuple[list[ObjectEntry], np.ndarray]:
    """The entries of the objects of some grasps, and each grasp's entry.

    Entries come by scale rank, then name: every object at its smallest scale first, so
    the first k entries are k distinct objects.

    Args:
        records: all grasps of the file.
        indices: (M,) indices of the split's grasps in `records`.
        point_scale: the dataset's convention (`data_modules.dataset.POINT_SCALES`).
        mesh_path: object name -> its mesh file (None without mesh files).
        object_recipe: object name -> its procedural recipe (None for meshes).
        entry_objects: gains `ObjectEntry.name` -> the dataset's object name, per entry.

    Returns:
        entries, and for each grasp of `indices` the index of its entry: (M,) int64.
    """
    names = records.object_names
    # Keyed by the factor rounded to 1e-9, so float noise in a stored scale does not
    # split one size into two entries.
    keys = [(names[int(gi)], round(scale_factor(point_scale, float(records.scales[int(gi)])), 9))
            for gi in indices]
    scales: dict[str, list[float]] = {}
    for name, factor in keys:
        scales.setdefault(name, [])
        if factor not in scales[name]:
            scales[name].append(factor)
    order = sorted(((rank, name, factor) for name, fs in scales.items() for rank, factor in enumerate(sorted(fs))))
    out, index_of = [], {}
    taken = set(records.object_names)  # an entry name never reads as another object's
    for _, name, factor in order:
        entry_name = name if len(scales[name]) == 1 else _scale_entry_name(name, factor, taken)
        entry_objects[entry_name] = name
        index_of[(name, factor)] = len(out)
        mesh = mesh_path(name)
        out.append(ObjectEntry(name=entry_name, mesh_path=str(mesh) if mesh is not None else None,
                               scale=factor, recipe=object_recipe(name)))
    return out, np.asarray([index_of[k] for k in keys], dtype=np.int64)
