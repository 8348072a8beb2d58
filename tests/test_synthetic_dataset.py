"""The committed synthetic dataset (data/synthetic): consistent, verified, loadable."""

from __future__ import annotations

import json
from collections import Counter

import pytest
import torch

from data_modules.synthetic import SyntheticDataModule, default_root
from effgrasp.io.dga import read_dga_grasps

ROOT = default_root()


@pytest.fixture(scope="module")
def manifest() -> dict:
    assert (ROOT / "manifest.json").is_file(), f"the shipped dataset is missing: {ROOT}"
    return json.loads((ROOT / "manifest.json").read_text())


def test_manifest_matches_the_grasp_file(manifest: dict) -> None:
    records = read_dga_grasps(ROOT / "synthetic_shadowhand.pt")
    assert len(records) == manifest["counts"]["grasps"]
    recipes = json.loads((ROOT / "objects.json").read_text())
    assert manifest["objects_planned"] == len(recipes) >= 300
    counts = Counter(records.object_names)
    assert len(counts) == manifest["objects_built"]
    short = []
    for name, n in counts.items():
        target = manifest["config"]["grasps_per_object"] if recipes[name]["split"] == "train" else \
            manifest["config"]["eval_grasps_per_object"]
        assert n <= target
        short += [name] if n < target else []
    assert manifest["yield"]["verified"] == len(records)
    # what `effgrasp-data inspect` reports: the objects re-verification left below target
    assert manifest["objects_below_target"] == sorted(short)


def test_every_grasp_was_verified_in_simulation(manifest: dict) -> None:
    data = torch.load(ROOT / "synthetic_shadowhand.pt", weights_only=False)
    require = manifest["config"]["require"]
    for i, entry in enumerate(data["metadata"]):
        assert entry[require] is True, f"grasp {i} did not pass {require}"
        assert entry["pen_mm"] < manifest["config"]["max_pen_mm"], f"grasp {i} penetrates {entry['pen_mm']} mm"


def test_splits_are_disjoint_by_object_and_the_module_loads(manifest: dict) -> None:
    dm = SyntheticDataModule(num_points=256, batch_size=4)
    dm.setup()
    train, val, test = (set(dm.splits[s]) for s in ("train", "val", "test"))
    assert not (train & val) and not (train & test) and not (val & test)
    assert len(dm.datasets["train"]) == manifest["counts"]["grasps_per_split"]["train"]
    batch = next(iter(dm.train_dataloader()))
    assert batch["state"].shape == (4, 33) and batch["points"].shape == (4, 256, 3)
    assert (batch["state"][:, 9:].abs() <= 1 + 1e-5).all(), "joints within the hand's limits"
    families = {dm.object_recipe(n)["family"] for n in train}
    assert len(families) >= 5


def test_family_filters_hold_families_out() -> None:
    from data_modules.synthetic import SyntheticDataModule
    from effgrasp.errors import ConfigError

    held = ["mug", "torus"]
    train = SyntheticDataModule(num_points=64, exclude_families=held)
    train.setup()
    recipes = train.recipes()
    seen = {recipes[n]["family"] for split in train.splits.values() for n in split}
    assert seen and not seen & set(held)
    test = SyntheticDataModule(num_points=64, families=held)
    test.setup()
    assert {recipes[o.name]["family"] for o in test.objects("test")} == set(held)
    everything = SyntheticDataModule(num_points=64)
    everything.setup()
    assert len(test.datasets["train"]) + len(train.datasets["train"]) == len(everything.datasets["train"])
    with pytest.raises(ConfigError, match="unknown family 'mugs'"):
        SyntheticDataModule(num_points=64, families=["mugs"]).setup()



def test_family_table_sums_to_the_grasps(manifest: dict) -> None:
    """`verify --apply` once left the per-family rows at the pre-apply counts (10,560 for
    9,698 grasps); fixed in the data by `effgrasp.synth.reverify.refresh_family_table`."""
    records = read_dga_grasps(ROOT / "synthetic_shadowhand.pt")
    recipes = json.loads((ROOT / "objects.json").read_text())
    by_family = Counter(recipes[n]["family"] for n in records.object_names)
    assert {f: r["verified"] for f, r in manifest["per_family"].items()} == dict(by_family)
    assert sum(r["verified"] for r in manifest["per_family"].values()) == manifest["yield"]["verified"]
