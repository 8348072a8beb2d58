"""Checks of a grasp dataset's split lists and mesh files, run before any training.

`check_meshes`: every split object with grasps has its mesh file (a stat each), so a
missing mesh fails before training rather than at the first evaluation, epochs later.
`check_splits`: one warning each for listed objects without grasps, grasps of objects on
no split list (unused), and objects on both the train list and an evaluation list. An
empty split is refused where it is used (`GraspDataModule`'s loaders), so that
`effgrasp-data inspect` and `export` still read a dataset one split of which is empty.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

from effgrasp.errors import InputError
from effgrasp.io.dga import GraspRecords

if TYPE_CHECKING:
    from .base import GraspDataModule

__all__ = ["check_meshes", "check_splits", "empty_split_error"]

# Through logging (as effgrasp.objects' size warnings): one line on stderr from the CLIs,
# and into the run's log file under Hydra.
log = logging.getLogger("data_modules.base")

SPLITS = ("train", "val", "test")
_SHOW = 5  # object names shown in a message before "... (N in all)"
_ROLES = {"train": "training", "val": "validation", "test": "testing"}


def _names(names: list[str] | set[str]) -> str:
    """The first few names of a list and, when cut, how many there are."""
    names = sorted(names)
    shown = ", ".join(names[:_SHOW])
    return shown + (f", ... ({len(names)} in all)" if len(names) > _SHOW else "")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def check_meshes(dm: "GraspDataModule") -> None:
    """Raise `InputError` if a mesh of a split object with grasps is missing (a stat each)."""
    with_grasps = set(dm._records_once().object_names)
    listed = {n for k, v in dm.split_objects().items() if k in SPLITS for n in v}
    missing = []
    for name in sorted(listed & with_grasps):
        path = dm.mesh_path(name)
        if path is not None and not Path(path).is_file():
            missing.append(path)
    if missing:
        shown = ", ".join(str(p) for p in missing[:_SHOW])
        where = f" (expected {dm.mesh_pattern} under {dm.root})" if dm.mesh_pattern else ""
        raise InputError(f"{dm.name}: {_count(len(missing), 'mesh file')} of split objects with grasps "
                         f"missing: {shown}{' ...' if len(missing) > _SHOW else ''}{where}; guidance and "
                         f"evaluation need every object's mesh")


def check_splits(dm: "GraspDataModule", records: GraspRecords, val_from: str) -> None:
    """Warn once for each split-list problem (an empty split is refused where it is used,
    `empty_split_error`).

    Args:
        dm: the DataModule, its `splits` set.
        records: the grasps read.
        val_from: the split validation uses ("val", or the one it stands in for).
    """
    source = records.source or dm.grasp_file()
    with_grasps = set(records.object_names)
    lists = _lists(dm)
    for split in ("train", "val", "test"):
        if split == "val" and val_from != "val":
            continue  # the same list as `val_from`, checked under that name
        listed = dm.splits[split]
        absent = set(listed) - with_grasps
        if absent:
            verb = "has" if len(absent) == 1 else "have"
            log.warning("%s: %d of the %s on the '%s' list in %s %s no grasps in %s: %s", dm.name, len(absent),
                        _count(len(listed), "object"), split, lists, verb, source, _names(absent))
    listed_all = {n for k in SPLITS for n in dm.splits[k]}
    unlisted = with_grasps - listed_all - dm.unlisted_ok()
    if unlisted:
        n_grasps = sum(1 for n in records.object_names if n in unlisted)
        log.warning("%s: %s of %s in %s %s on no split list (%s), so not used: %s", dm.name,
                    _count(n_grasps, "grasp"), _count(len(unlisted), "object"), source,
                    "is" if n_grasps == 1 else "are", lists, _names(unlisted))
    train = set(dm.splits["train"])
    for split in ("val", "test"):
        if split == "val" and val_from != "val":
            continue
        both = train & set(dm.splits[split]) & with_grasps
        if both:
            log.warning("%s: %s with grasps %s on both the train and the %s list in %s, so %s numbers are "
                        "not on unseen objects: %s", dm.name, _count(len(both), "object"),
                        "is" if len(both) == 1 else "are", split, lists, split, _names(both))


def _lists(dm: "GraspDataModule") -> str:
    return f"the fixed {dm.name} lists" if dm.split_file is None else str(dm.root / dm.split_file)


def empty_split_error(dm: "GraspDataModule", split: str) -> InputError:
    """The error for a split that training, validation or testing needs and that holds no
    grasp: it names the split, what it is used for and the objects its list names."""
    role = _ROLES[split]
    if split == "val" and dm.val_from != "val":  # validation runs on another split's list
        split, role = dm.val_from, f"validation and {_ROLES[dm.val_from]}"
    listed = dm.splits.get(split, [])
    source = (dm.records.source if dm.records is not None else None) or dm.grasp_file()
    return InputError(f"{source}: split '{split}' ({role}) has no grasps: none of the "
                      f"{_count(len(listed), 'object')} on its list in {_lists(dm)} ({_names(listed) or 'none'}) "
                      f"has a grasp in the file")
