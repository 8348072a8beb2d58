"""The shared grasp DataModule: DGA-layout files in, normalised (object, grasp) batches out.
(The items and their sampler: `data_modules.dataset`; the split and mesh checks:
`data_modules.checks`; the split lists: `data_modules.splits`; the normalisation bounds:
`data_modules.bounds`; the objects of a split: `data_modules.entries`.)

Every dataset module subclasses `GraspDataModule` and says only what differs: file names,
how its point clouds relate to the per-grasp scale, where its splits and meshes are.

Batch (dict), for batch size B, P object points, D = 33 (`rotation: state`) or 27
(`rotation: object`):
- `state` (B, D): normalised hand state the network sees;
- `raw_state` (B, 33): de-normalised canonical-frame state `[t, rot6d(R), q]`;
- `points`, `normals` (B, P, 3): object points and normals in the frame of `state`;
- `rotation` (B, 3, 3): the rotation applied to the object (identity in state mode);
- `object_name` (list of B str), `object_index` (B,), `scale` (B,);
- `cloud_group` (B,) long: items with the same value carry the very same `points` and
  `normals` (training with `grasps_per_cloud > 1`), so a module encodes each cloud once.

Scale. Each grasp stores its object's `scale`; a dataset says how it applies
(`point_scale`): "multiply" (DexGraspNet: geometry = file x scale), "divide"
(UniDexGrasp, RealDex: geometry = file / scale) or "ignore" (DexGRAB, MultiDex: the files
are the object). Assumption: a dataset's mesh files and its point-cloud file are at the
same base scale, so the mesh must get exactly the transform the cloud gets.
`scale_factor` is the one place that turns (convention, stored scale) into that factor;
the clouds of the batches, `object_points` and `ObjectEntry.scale` (which multiplies
the mesh's vertices wherever a mesh is loaded) all come from it.

Checks before any work (`check_files`): the root is a folder, the grasp, point-cloud and
split files exist, and so does the mesh of every split object with grasps. `setup` logs
one warning for each of: listed objects without grasps, grasps of objects on no split
list (unused), objects on both the train list and an evaluation list (`checks`). A
loader of an empty split (training, validation or testing) raises `InputError`, naming
the split and the objects its list names.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import ClassVar

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader

from effgrasp.errors import ConfigError, InputError
from effgrasp.hand.normalization import denormalize, normalize
from effgrasp.io.dga import GraspRecords, read_dga_grasps, read_object_pcds, read_split_json
from effgrasp.io.grasps import HAND_CONVENTIONS

from .bounds import BOUNDS, bounds_states, normalization_bounds, resolve_bounds
from .checks import SPLITS, check_meshes, check_splits, empty_split_error
from .dataset import POINT_SCALES, EpochSampler, GraspDataset, collate_grasps, scale_factor
from .entries import ObjectEntry, object_entries
from .settings import check_choice, check_int, setting_error
from .splits import split_indices, split_lists

__all__ = ["GraspDataModule", "GraspDataset", "EpochSampler", "DatasetError", "ObjectEntry", "ROTATION_MODES",
           "BOUNDS", "HAND_CONVENTIONS", "POINT_SCALES", "scale_factor"]

ROTATION_MODES = ("state", "object")


class DatasetError(FileNotFoundError):
    """A dataset root or file is missing; the message says what was expected and from where."""


class GraspDataModule(L.LightningDataModule):
    """Base of every grasp dataset: reads DGA-layout files under `root`.

    Subclasses set the class variables and may override `grasp_file`, `split_objects`,
    `mesh_path`, `read_records` and `unlisted_ok`.

    Args:
        root: dataset folder (the user's; nothing is written into it). `~` is expanded and
            a relative path made absolute here, so grasp files written from this module
            name meshes that other folders can find.
        num_points: object points per item (DGA: 2048).
        rotation: "state" (33-D, the paper) or "object" (27-D, DGA: object rotated by R^T).
        bounds: normalisation bounds: "hand" (ShadowHand joint limits, +-0.3 m),
            "dga" (DGA's fixed bounds; with `rotation: state` the translation's are
            +-0.53 m, the reach of DGA's object-frame box under any rotation), or "data"
            (the training states' range + 5 %).
        batch_size: training batch size (DGA: 128).
        eval_batch_size: validation/test batch size (default: batch_size).
        num_workers: DataLoader workers.
        seed: seed of the fixed evaluation point subsets.
        val_split: which split validation uses ("val" where the dataset has one, else "test").
        downsample: read the `_downsample` grasp file where the dataset has both.
        max_grasps_per_object: keep at most this many grasps per object (None: all).
        grasps_per_cloud: training batches hold groups of this many grasps of one object
            that share one point subset, so the encoder (most of a training step's time)
            runs once per group (1: every grasp its own subset, DGA's way). Needs
            `rotation: state`: object mode rotates each grasp's cloud differently.
        hand_convention: whose hand the states pose (`HAND_CONVENTIONS`; None: the
            dataset's, `hand_convention` below): "gymnasium_mjcf" for files in a DGA
            layout that were made on the simulated hand.
    """

    name: ClassVar[str] = "base"
    #: Where the files come from, for error messages.
    source_hint: ClassVar[str] = ""
    #: How the per-grasp `scale` applies to the stored point clouds and meshes (`scale_factor`).
    point_scale: ClassVar[str] = "multiply"
    #: Where the meshes are, relative to root, for messages ("" for datasets without mesh files).
    mesh_pattern: ClassVar[str] = ""
    grasp_layout: ClassVar[str] = "dict"
    pcd_file: ClassVar[str] = "object_pcds_nors.pkl"
    split_file: ClassVar[str | None] = "grasp.json"
    default_bounds: ClassVar[str] = "dga"
    #: Whose hand the states pose: "dga_urdf" (DGA's ShadowHand URDF, the five benchmark
    #: datasets: the last thumb joint has the other sign and the root frame differs) or
    #: "gymnasium_mjcf" (the simulated hand; the synthetic dataset). Callbacks warn and
    #: exports label their grasps by it (docs/datasets.md, "Hand convention").
    hand_convention: ClassVar[str] = "dga_urdf"

    def __init__(self, root: str | Path, num_points: int = 2048, rotation: str = "state", bounds: str | None = None,
                 batch_size: int = 128, eval_batch_size: int | None = None, num_workers: int = 0, seed: int = 0,
                 val_split: str = "test", downsample: bool = True, max_grasps_per_object: int | None = None,
                 grasps_per_cloud: int = 1, hand_convention: str | None = None) -> None:
        super().__init__()
        if hand_convention is not None:
            if hand_convention not in HAND_CONVENTIONS:
                raise setting_error("data.hand_convention", hand_convention,
                                    f"one of {', '.join(HAND_CONVENTIONS)} or null")
            self.hand_convention = hand_convention  # files in this layout made on another hand
        # The rotation first: the grasps_per_cloud message below reads as if it were valid.
        check_choice("data.rotation", rotation, ROTATION_MODES)
        check_int("data.grasps_per_cloud", grasps_per_cloud, 1)
        if grasps_per_cloud > 1 and rotation != "state":
            raise ConfigError(f"data.grasps_per_cloud={grasps_per_cloud} needs data.rotation=state: with "
                              f"rotation={rotation!r} each grasp's cloud is rotated differently and cannot be shared")
        bounds = resolve_bounds(bounds, self.default_bounds, self.hand_convention)
        check_choice("data.val_split", val_split, SPLITS)
        check_int("data.num_points", num_points, 1)
        check_int("data.batch_size", batch_size, 1)
        if eval_batch_size is not None:  # 0 would read as "unset" below
            check_int("data.eval_batch_size", eval_batch_size, 1)
        check_int("data.num_workers", num_workers, 0)
        if max_grasps_per_object is not None:
            check_int("data.max_grasps_per_object", max_grasps_per_object, 1)
        # Absolute (not resolved: a symlinked dataset folder keeps the name the user gave).
        self.root = Path(os.path.abspath(Path(root).expanduser())) if root is not None else None
        self.num_points = int(num_points)
        self.rotation = rotation
        self.bounds = bounds
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size or batch_size)
        self.num_workers = int(num_workers)
        self.seed = int(seed)
        self.val_split = val_split
        self.downsample = bool(downsample)
        self.max_grasps_per_object = max_grasps_per_object
        self.grasps_per_cloud = int(grasps_per_cloud)
        self.records: GraspRecords | None = None
        self._read: GraspRecords | None = None  # the grasp file, read once by check_files or setup
        self.splits: dict[str, list[str]] = {}
        self.val_from = "val"  # the split list validation uses (set by setup)
        self._entry_objects: dict[str, str] = {}  # ObjectEntry.name -> the dataset's object name
        self.datasets: dict[str, GraspDataset] = {}

    # ---------------------------------------------------------------- dataset-specific hooks
    def grasp_relpath(self) -> str:
        """The grasp `.pt`, relative to root."""
        raise NotImplementedError

    def grasp_file(self) -> Path:
        return self.root / self.grasp_relpath()

    def expected_relpaths(self) -> list[str]:
        """Files that must exist under root, relative to it (for checks and messages)."""
        files = [self.grasp_relpath(), self.pcd_file]
        if self.split_file:
            files.append(self.split_file)
        return files

    def pcd_path(self) -> Path:
        """The object point-cloud pickle (xyz + normals per object)."""
        return self.root / self.pcd_file

    def split_objects(self) -> dict[str, list[str]]:
        """{"train": [...], "test": [...], ("val": [...])} object names."""
        return read_split_json(self.root / self.split_file)

    def mesh_path(self, name: str) -> Path:
        """The mesh file of object `name` under root."""
        raise NotImplementedError

    def object_recipe(self, name: str) -> dict | None:
        """A procedural recipe for objects without mesh files (synthetic dataset)."""
        return None

    def read_records(self) -> GraspRecords:
        # A missing scale may default to 1 only where the convention ignores it.
        return read_dga_grasps(self.grasp_file(), layout=self.grasp_layout,
                               require_scale=self.point_scale != "ignore")

    def unlisted_ok(self) -> set[str]:
        """Objects with grasps left off the split lists on purpose (no warning for them)."""
        return set()

    def _records_once(self) -> GraspRecords:
        if self._read is None:
            self._read = self.read_records()
        return self._read

    # ---------------------------------------------------------------- set-up
    @property
    def state_dim(self) -> int:
        return 33 if self.rotation == "state" else 27

    def check_files(self, meshes: bool = True) -> None:
        """Check, before any training, everything the run will read from root.

        The grasp file is read here (once; `setup` reuses it) to know which objects have
        grasps; then every mesh of a split object with grasps is stat'ed, so a missing mesh
        fails now rather than at the first evaluation, epochs later.

        Args:
            meshes: also check the meshes (effgrasp-train and effgrasp-sample do; `setup`
                does not, so `effgrasp-data inspect` and `export` of a split still read a
                dataset another split's mesh of which is missing).

        Raises:
            DatasetError: no root, a root that is not a folder, a missing dataset file;
                the message names what was expected and where the dataset comes from.
            InputError: a malformed grasp file, or missing mesh files (the first few and
                how many).
        """
        hint = f" {self.source_hint}" if self.source_hint else ""
        expected = ", ".join(self.expected_relpaths())
        env = f"EFFGRASP_{self.name.upper()}_ROOT"
        if self.root is None:
            raise DatasetError(f"{self.name}: no data root is set; expected a folder with {expected}. "
                               f"Set data.root=/path/to/{self.name} (or the environment variable {env}).{hint}")
        if self.root.is_file():
            raise DatasetError(f"{self.name}: data root {self.root} is a file; a folder was expected, with "
                               f"{expected}. Set data.root=/path/to/{self.name}.{hint}")
        if not self.root.is_dir():
            raise DatasetError(f"{self.name}: data root {self.root} does not exist; expected a folder with "
                               f"{expected}. Set data.root=/path/to/{self.name}.{hint}")
        missing = [r for r in self.expected_relpaths() if not (self.root / r).exists()]
        if missing:
            raise DatasetError(f"{self.name}: missing under {self.root}: {', '.join(missing)} "
                               f"(expected {expected}).{hint}")
        if meshes:
            self._check_meshes()

    def _check_meshes(self) -> None:
        check_meshes(self)

    def setup(self, stage: str | None = None) -> None:
        """Read the files once and build the split datasets."""
        if self.datasets:
            return
        self.check_files(meshes=False)  # the CLIs that need the meshes checked them before
        records = self._records_once()
        pcd_path = self.pcd_path()
        clouds = read_object_pcds(pcd_path)
        splits = self.split_objects()
        missing_clouds = sorted(set(records.object_names) - set(clouds))
        if missing_clouds:
            raise InputError(f"{pcd_path}: no point cloud for objects {missing_clouds[:5]}"
                             f"{' ...' if len(missing_clouds) > 5 else ''} used by {records.source}")
        self.records = records
        self.splits, self.val_from = split_lists(splits, self.val_split)
        check_splits(self, records, self.val_from)
        object_names = sorted(set(records.object_names))
        self.object_index = {n: i for i, n in enumerate(object_names)}
        index_of = split_indices(records.object_names, self.splits, self.max_grasps_per_object)
        train_states = bounds_states(records.states[index_of["train"]], self.rotation)
        if self.bounds == "data" and not len(train_states):  # the data bounds come from the training grasps
            raise empty_split_error(self, "train")
        self.lower, self.upper = normalization_bounds(self.bounds, self.rotation, train_states)
        for split, idx in index_of.items():
            self.datasets[split] = GraspDataset(records, idx, clouds, self.point_scale, self.num_points,
                                                train=(split == "train"), rotation=self.rotation, lower=self.lower,
                                                upper=self.upper, seed=self.seed, object_index=self.object_index)

    # ---------------------------------------------------------------- loaders and helpers
    def _loader(self, split: str, shuffle: bool, batch_size: int) -> DataLoader:
        if not self.datasets:
            self.setup()
        dataset = self.datasets[split]
        if len(dataset) == 0:  # Lightning would only say "Total length of DataLoader is zero"
            raise empty_split_error(self, split)
        sampler = None
        if shuffle:
            g = self.grasps_per_cloud
            sampler = EpochSampler(len(dataset), self.seed, grasps_per_cloud=g,
                                   objects=dataset.item_objects() if g > 1 else None)
        return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=self.num_workers,
                          collate_fn=collate_grasps, persistent_workers=self.num_workers > 0, drop_last=False)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", True, self.batch_size)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", False, self.eval_batch_size)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False, self.eval_batch_size)

    def normalize(self, state: torch.Tensor) -> torch.Tensor:
        """(..., D) network-space state from a de-normalised one in this module's layout."""
        return normalize(state, self.lower.to(state.device), self.upper.to(state.device))

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """(..., D) de-normalised state from the network's space."""
        return denormalize(x, self.lower.to(x.device), self.upper.to(x.device))

    def objects(self, split: str = "test") -> list[ObjectEntry]:
        """The objects of a split (name, mesh path, scale), one per object and scale.

        An object whose grasps come at several scales (DexGraspNet's releases hold each
        object at several) is one entry per scale, named ``{name}@{factor:g}``, since its
        grasps hold on that size only. Entries come by scale rank, then name: every object
        at its smallest scale first, so the first k entries are k distinct objects.
        """
        return self.objects_of_grasps(split)[0]

    def objects_of_grasps(self, split: str = "test") -> tuple[list[ObjectEntry], np.ndarray]:
        """`objects(split)` and, for each grasp of the split (`datasets[split].indices`
        order), the index of its entry: (len(split),) int."""
        if not self.datasets:
            self.setup()
        return object_entries(self.records, self.datasets[split].indices, self.point_scale, self.mesh_path,
                              self.object_recipe, self._entry_objects)

    def object_points(self, name: str, scale: float, n: int | None = None, seed: int = 0) -> tuple[torch.Tensor,
                                                                                                 torch.Tensor]:
        """A fixed (n, 3) point / normal subset of one object (for sampling).

        Args:
            name: object name, or an `ObjectEntry.name` (``{name}@{factor:g}``).
            scale: the factor that multiplies the file's points: `ObjectEntry.scale`, the
                same one its mesh gets (not the grasp's stored scale).
            n: points (default `num_points`).
            seed: seed of the subset.

        Returns:
            points, normals: (n, 3) each.
        """
        if not self.datasets:
            self.setup()
        ds = self.datasets["train"]
        if name not in self._entry_objects and "@" in name:
            self.objects("train"), self.objects("val"), self.objects("test")  # entry names of every split
        cloud = ds._cloud_times(self._entry_objects.get(name, name), float(scale))
        n = n or self.num_points
        gen = torch.Generator().manual_seed(seed)
        pick = torch.randperm(cloud.shape[0], generator=gen)[:n] if cloud.shape[0] >= n else \
            torch.randint(cloud.shape[0], (n,), generator=gen)
        sub = cloud[pick]
        return sub[:, :3].contiguous(), (sub[:, 3:6] if sub.shape[1] >= 6 else torch.zeros_like(sub[:, :3])).contiguous()

    def describe(self) -> dict:
        """Counts per split, for logs and `effgrasp-data inspect`.

        Returns:
            {"name", "root", "rotation", "bounds", "state_dim", "splits": {split:
            {"objects": objects with grasps, "listed": objects on its list, "grasps": n}}}.
        """
        if not self.datasets:
            self.setup()
        splits = {}
        for k, ds in self.datasets.items():
            names = self.records.object_names
            splits[k] = {"objects": len({names[int(g)] for g in ds.indices}), "listed": len(self.splits[k]),
                         "grasps": len(ds)}
        return {"name": self.name, "root": str(self.root), "rotation": self.rotation, "bounds": self.bounds,
                "state_dim": self.state_dim, "splits": splits}
