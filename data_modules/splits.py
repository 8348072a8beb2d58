"""Which grasps each split holds: the dataset's split lists (`split_lists`) and the grasps
of the objects on each (`split_indices`).

A dataset without a validation list validates on another split's list (`val_split`, or
"test"); `GraspDataModule.val_from` records which. The lists' problems (objects without
grasps, grasps on no list, objects on two lists) are `data_modules.checks`' concern.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .checks import SPLITS

__all__ = ["split_indices", "split_lists"]


def split_lists(splits: dict[str, list[str]], val_split: str) -> tuple[dict[str, list[str]], str]:
    """The train, val and test lists of a dataset, validation standing in where it has none.

    Args:
        splits: the dataset's lists ({"train": [...], "test": [...], ("val": [...])}
            object names; other keys are dropped).
        val_split: the split validation uses where there is no "val" list ("val" reads
            as "test" then).

    Returns:
        {"train", "val", "test"} lists (val: the list of the split it stands in for), and
        the split the val list comes from ("val" or that split).
    """
    lists = {k: v for k, v in splits.items() if k in SPLITS}
    val_from = "val"
    if "val" not in lists:
        val_from = val_split if val_split != "val" else "test"
        lists["val"] = lists[val_from]
    return lists, val_from


def split_indices(object_names: Sequence[str], lists: dict[str, list[str]],
                  max_grasps_per_object: int | None) -> dict[str, np.ndarray]:
    """The grasps of each split: those of the objects on its list.

    Args:
        object_names: (N,) the object of each grasp of the file, in file order.
        lists: split -> object names (`split_lists`).
        max_grasps_per_object: keep at most the first this many grasps of each object
            (None: all).

    Returns:
        split -> (M,) int indices into the file's grasps, in file order.
    """
    names = np.asarray(object_names)
    keep = np.ones(len(names), dtype=bool)
    if max_grasps_per_object is not None:
        seen: dict[str, int] = {}
        for i, n in enumerate(names):
            seen[n] = seen.get(n, 0) + 1
            keep[i] = seen[n] <= max_grasps_per_object
    return {k: np.nonzero(np.isin(names, v) & keep)[0] for k, v in lists.items()}
