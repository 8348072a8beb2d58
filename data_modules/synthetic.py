"""The embedded synthetic dataset (`data/synthetic/`, built by `effgrasp-data synth`).

Same files and loader path as DGA's datasets (grasps `.pt`, `grasp.json`, point clouds),
plus `objects.json` recipes: meshes and the 10240-point clouds are rebuilt from the
recipes into the cache dir on first use (they would not fit the repository), never into
the dataset folder. Hand: the gymnasium-robotics ShadowHand; states in its root frame.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from effgrasp.io.dga import read_split_json, write_object_pcds

from .base import GraspDataModule

__all__ = ["SyntheticDataModule", "default_root", "build_point_clouds"]

N_CLOUD_POINTS = 10240


def default_root() -> Path:
    """The dataset shipped in the repository: `<repo>/data/synthetic`."""
    return Path(__file__).resolve().parents[1] / "data" / "synthetic"


def build_point_clouds(recipes: dict[str, dict], path: Path, n_points: int = N_CLOUD_POINTS,
                       progress: bool = True) -> None:
    """Sample (n, 6) xyz + normal clouds of every recipe's mesh and write them to `path`."""
    from tqdm.auto import tqdm

    from effgrasp.objects.shapes import make_shape
    from effgrasp.objects.surface import sample_surface

    clouds = {}
    for name, recipe in tqdm(recipes.items(), desc="object point clouds", unit="obj", disable=not progress):
        mesh = make_shape(recipe["family"], int(recipe["seed"]))
        points, normals = sample_surface(mesh, n_points, seed=int(recipe["seed"]))
        clouds[name] = np.concatenate([points, normals], axis=1).astype(np.float32)
    write_object_pcds(path, clouds)


class SyntheticDataModule(GraspDataModule):
    """effgrasp's own procedural objects and simulation-verified grasps.

    Args:
        root: the dataset folder (default: the shipped `data/synthetic`).
        cache_dir: where the point clouds are built (default `$EFFGRASP_CACHE` or
            `~/.cache/effgrasp`).
        families: keep only objects of these shape families (None: all).
        exclude_families: drop objects of these families (held-out-family studies).
        **kwargs: see `GraspDataModule` (bounds default to "hand", validation to "val").
    """

    name = "synthetic"
    source_hint = "Rebuild it with `effgrasp-data synth --out DIR` (or `git checkout data/synthetic`)."
    point_scale = "multiply"
    default_bounds = "hand"
    hand_convention = "gymnasium_mjcf"  # made on the simulated hand (effgrasp.synth)

    def __init__(self, root: str | Path | None = None, cache_dir: str | Path | None = None, val_split: str = "val",
                 families: list[str] | None = None, exclude_families: list[str] | None = None, **kwargs) -> None:
        super().__init__(root=root if root is not None else default_root(), val_split=val_split, **kwargs)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._recipes: dict[str, dict] | None = None
        self.families = list(families) if families is not None else None
        self.exclude_families = list(exclude_families or [])
        self._filtered_out: set[str] = set()

    def grasp_relpath(self) -> str:
        from effgrasp.synth.build import GRASP_FILE

        return GRASP_FILE

    def expected_relpaths(self) -> list[str]:
        return [self.grasp_relpath(), "grasp.json", "objects.json"]

    def recipes(self) -> dict[str, dict]:
        """`objects.json`: name -> {"family", "seed", "scale", "split"} (read once)."""
        if self._recipes is None:
            self._recipes = json.loads((self.root / "objects.json").read_text())
        return self._recipes

    def pcd_path(self) -> Path:
        from effgrasp.objects.sdf import default_cache_dir

        recipes = self.recipes()
        digest = hashlib.sha1(json.dumps(recipes, sort_keys=True).encode()).hexdigest()[:16]
        cache = self.cache_dir or default_cache_dir()
        path = Path(cache) / "synthetic" / f"pcds_{digest}_{N_CLOUD_POINTS}.pkl"
        if not path.is_file():
            build_point_clouds(recipes, path)
        return path

    def split_objects(self) -> dict[str, list[str]]:
        """The splits' objects, restricted to `families` and without `exclude_families`
        (generalisation to held-out shape families: train without them, test on them).

        Raises:
            ConfigError: a family name the dataset does not have.
        """
        splits = read_split_json(self.root / "grasp.json")
        if self.families is None and not self.exclude_families:
            return splits
        from effgrasp.errors import ConfigError

        recipes = self.recipes()
        known = sorted({r["family"] for r in recipes.values()})
        for name in (self.families or []) + self.exclude_families:
            if name not in known:
                raise ConfigError(f"data.families / data.exclude_families: unknown family {name!r}; "
                                  f"{self.root} has {', '.join(known)}")
        keep = set(self.families if self.families is not None else known) - set(self.exclude_families)
        self._filtered_out = {n for n, r in recipes.items() if r["family"] not in keep}
        return {k: [n for n in v if recipes[n]["family"] in keep] for k, v in splits.items()}

    def unlisted_ok(self) -> set[str]:
        """The objects the family filter leaves out: unused on purpose, no warning."""
        return self._filtered_out

    def mesh_path(self, name: str) -> None:
        return None

    def object_recipe(self, name: str) -> dict:
        recipe = self.recipes()[name]
        return {"family": recipe["family"], "seed": int(recipe["seed"])}
