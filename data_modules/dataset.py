"""The items of one split (`GraspDataset`), the epoch-seeded sampler that orders them
(`EpochSampler`), their collation, and the scale convention (`scale_factor`).

See `data_modules.base` for the batch layout and the scale conventions; the DataModule
builds one `GraspDataset` per split.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from effgrasp.errors import ConfigError
from effgrasp.hand.normalization import normalize
from effgrasp.hand.rotation import rot6d_to_matrix
from effgrasp.io.dga import GraspRecords

__all__ = ["POINT_SCALES", "EpochSampler", "GraspDataset", "collate_grasps", "scale_factor"]

POINT_SCALES = ("multiply", "divide", "ignore")


def scale_factor(point_scale: str, scale: float) -> float:
    """The factor that takes a dataset's files (cloud and mesh alike) to the grasp's object.

    Args:
        point_scale: the dataset's convention, one of `POINT_SCALES`.
        scale: the grasp's stored `scale`.

    Returns:
        scale ("multiply"), 1 / scale ("divide") or 1.0 ("ignore").
    """
    if point_scale == "multiply":
        return float(scale)
    if point_scale == "divide":
        return 1.0 / float(scale)
    if point_scale == "ignore":
        return 1.0
    raise ValueError(f"point_scale must be one of {POINT_SCALES}, got {point_scale!r}")


class GraspDataset(Dataset):
    """(object point cloud, grasp) items of one split.

    Args:
        records: all grasps of the file.
        indices: (M,) indices of this split's grasps in `records`.
        clouds: object name -> (N, 6) float32 xyz + normal at unit scale of the file's convention.
        point_scale: "multiply", "divide" or "ignore": how the per-grasp scale applies to clouds.
        num_points: P points sampled per item.
        train: random point subsets (else fixed per item, from `seed` and the item index).
        rotation: "state" or "object" (see module docstring).
        lower, upper: (D,) normalisation bounds of the yielded state.
        seed: seed of the fixed subsets.
        object_index: object name -> index.
    """

    def __init__(self, records: GraspRecords, indices: np.ndarray, clouds: dict[str, np.ndarray], point_scale: str,
                 num_points: int, train: bool, rotation: str, lower: torch.Tensor, upper: torch.Tensor, seed: int,
                 object_index: dict[str, int]) -> None:
        self.records = records
        self.indices = np.asarray(indices, dtype=np.int64)
        self.clouds = {k: torch.from_numpy(v) for k, v in clouds.items()}
        self.point_scale = point_scale
        self.num_points = num_points
        self.train = train
        self.rotation = rotation
        self.lower, self.upper = lower, upper
        self.seed = seed
        self.object_index = object_index
        self._last_pick: tuple[tuple[int, int], torch.Tensor] | None = None

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def _scaled_cloud(self, name: str, scale: float) -> torch.Tensor:
        """(N, 3|6) cloud of `name` for a grasp whose stored scale is `scale`."""
        return self._cloud_times(name, scale_factor(self.point_scale, scale))

    def _cloud_times(self, name: str, factor: float) -> torch.Tensor:
        """(N, 3|6) cloud of `name` with its points multiplied by `factor` (normals kept)."""
        cloud = self.clouds[name]
        if factor == 1.0:
            return cloud
        return torch.cat([cloud[:, :3] * factor, cloud[:, 3:]], dim=1)

    def __getitem__(self, i: int | tuple[int, int]) -> dict:
        # `EpochSampler` encodes the epoch into the index (epoch * len + i) so that the
        # training subsets are reproducible per epoch, in worker processes too. With
        # grasps_per_cloud > 1 it yields (code, leader): the item draws the point subset
        # of grasp `leader` (same object), so a group of grasps shares one cloud.
        code, leader = (i, None) if isinstance(i, int) else (int(i[0]), int(i[1]))
        epoch, i = divmod(int(code), len(self))
        gi = int(self.indices[i])
        name = self.records.object_names[gi]
        scale = float(self.records.scales[gi])
        raw = self.records.states[gi]
        cloud = self._scaled_cloud(name, scale)
        group = i if leader is None else leader
        # Training sees a fresh subset each epoch (DGA); evaluation a fixed one per item so
        # validation numbers do not move between epochs. Both are seeded, so a resumed
        # run sees exactly what an uninterrupted one does.
        item_seed = self.seed * 1_000_003 + int(self.indices[group])
        gen = torch.Generator().manual_seed(item_seed + 7_777_777 * (epoch + 1) if self.train else item_seed)
        n = cloud.shape[0]
        key = (epoch if self.train else -1, group)
        if self._last_pick is not None and self._last_pick[0] == key:
            pick = self._last_pick[1]  # a group's items come in a row: draw its subset once
        elif n >= self.num_points:
            pick = torch.randperm(n, generator=gen)[: self.num_points]
        else:
            pick = torch.randint(n, (self.num_points,), generator=gen)
        self._last_pick = (key, pick)
        sub = cloud[pick]
        points = sub[:, :3]
        normals = sub[:, 3:6] if sub.shape[1] >= 6 else torch.zeros_like(points)
        if self.rotation == "object":
            # DGA's 27-D mode: rotate the object by R^T so the hand is unrotated.
            rot = rot6d_to_matrix(raw[3:9])
            points, normals = points @ rot, normals @ rot  # rows: (R^T p)^T = p^T R
            state = torch.cat([rot.T @ raw[:3], raw[9:]])
        else:
            rot = torch.eye(3)
            state = raw
        return {
            "state": normalize(state, self.lower, self.upper),
            "raw_state": raw,
            "points": points.contiguous(),
            "normals": normals.contiguous(),
            "rotation": rot,
            "object_name": name,
            "object_index": self.object_index[name],
            "scale": torch.tensor(scale),
            "cloud_group": int(group),
        }

    def item_objects(self) -> torch.Tensor:
        """(M,) long object index of each item, for `EpochSampler`'s grouping."""
        names = self.records.object_names
        return torch.tensor([self.object_index[names[int(g)]] for g in self.indices], dtype=torch.long)


class EpochSampler(Sampler):
    """Shuffles with a permutation seeded by (seed, epoch) and yields `epoch * n + i`.

    Lightning calls `set_epoch` on samplers that have it, so epoch e of a run resumed from
    a checkpoint gets the same order, and (through the encoded index) the same point
    subsets, as epoch e of an uninterrupted run.

    With `grasps_per_cloud = g > 1` (and `objects`, the (n,) object index of each item),
    each object's grasps are shuffled and cut into groups of g, the groups are shuffled,
    and every item is yielded as `(epoch * n + i, leader)`, the leader being its group's
    first item: the dataset then gives the group one point subset, and the training step
    encodes it once for g grasps. Every grasp is still seen once per epoch.

    Args:
        n: items.
        seed: seed of the per-epoch orders.
        shuffle: False yields 0..n-1 in order (no grouping).
        grasps_per_cloud: group size g >= 1.
        objects: (n,) long object index per item; required when g > 1.
    """

    def __init__(self, n: int, seed: int = 0, shuffle: bool = True, grasps_per_cloud: int = 1,
                 objects: torch.Tensor | None = None) -> None:
        if int(grasps_per_cloud) < 1:
            raise ConfigError(f"data.grasps_per_cloud must be >= 1, got {grasps_per_cloud}")
        if grasps_per_cloud > 1 and (objects is None or len(objects) != n):
            raise ValueError(f"grouping {grasps_per_cloud} grasps per cloud needs the object index of all {n} items")
        self.n, self.seed, self.shuffle, self.epoch = n, seed, shuffle, 0
        self.grasps_per_cloud = int(grasps_per_cloud)
        self.objects = objects

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        gen = torch.Generator().manual_seed(self.seed * 10_007 + self.epoch)
        order = torch.randperm(self.n, generator=gen) if self.shuffle else torch.arange(self.n)
        base = self.epoch * self.n
        if self.grasps_per_cloud == 1 or not self.shuffle:
            return iter((base + order).tolist())
        order, leaders = self._grouped(order, gen)
        return iter(zip((base + order).tolist(), leaders.tolist()))

    def _grouped(self, order: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(n,) shuffled items -> the same items in shuffled groups of one object, and their leaders."""
        g = self.grasps_per_cloud
        by_object = order[torch.sort(self.objects[order], stable=True).indices]  # shuffled within each object
        obj = self.objects[by_object]
        starts = torch.ones_like(obj, dtype=torch.bool)
        starts[1:] = obj[1:] != obj[:-1]
        pos = torch.arange(self.n)
        rank = pos - torch.cummax(torch.where(starts, pos, torch.zeros_like(pos)), dim=0).values  # within object
        opens = rank % g == 0  # the first item of each group (every object start included)
        group = torch.cumsum(opens, dim=0) - 1  # (n,) group id
        n_groups = int(group[-1]) + 1
        group_rank = torch.empty(n_groups, dtype=torch.long)
        group_rank[torch.randperm(n_groups, generator=gen)] = torch.arange(n_groups)
        out = torch.sort(group_rank[group] * g + rank % g).indices  # shuffled groups, kept whole
        leader_pos = torch.cummax(torch.where(opens, pos, torch.zeros_like(pos)), dim=0).values
        return by_object[out], by_object[leader_pos][out]


def collate_grasps(items: list[dict]) -> dict:
    """Stack tensors, keep names as a list."""
    out = {}
    for key in items[0]:
        values = [it[key] for it in items]
        if isinstance(values[0], torch.Tensor):
            out[key] = torch.stack(values)
        elif isinstance(values[0], int):
            out[key] = torch.tensor(values)
        else:
            out[key] = values
    return out
