"""DataModules: a fixture in each of the five DGA formats is written, loaded and checked."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from data_modules.base import DatasetError
from data_modules.dexgrab import DexGRABDataModule
from data_modules.dexgraspnet import DexGraspNetDataModule
from data_modules.multidex import MultiDexDataModule
from data_modules.realdex import RealDexDataModule
from data_modules.unidexgrasp import UniDexGraspDataModule
from effgrasp.errors import ConfigError, InputError
from effgrasp.hand import matrix_to_rot6d, random_rotation_matrix, rot6d_to_matrix
from effgrasp.io.dga import write_dga_grasps, write_object_pcds, write_split_json

MODULES = {
    "dexgraspnet": DexGraspNetDataModule,
    "unidexgrasp": UniDexGraspDataModule,
    "realdex": RealDexDataModule,
    "dexgrab": DexGRABDataModule,
    "multidex": MultiDexDataModule,
}


def _objects(cls) -> tuple[list[str], list[str]]:
    if cls in (DexGRABDataModule, MultiDexDataModule):
        return list(cls.TRAIN[:3]), list(cls.TEST[:2])
    return ["obj_a", "obj_b", "obj_c"], ["obj_d", "obj_e"]


def _true_cloud(i: int, n: int = 600) -> np.ndarray:
    """An ellipsoid-ish cloud per object (metres) with outward normals."""
    g = np.random.default_rng(i)
    d = g.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    radii = np.array([0.03 + 0.01 * i, 0.04, 0.05])
    pts = d * radii
    nrm = d / radii
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.concatenate([pts, nrm], axis=1).astype(np.float32)


def _nearest(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact nearest distances (cdist's matmul form loses ~1e-5 m in float32)."""
    return (a[:, None, :].double() - b[None, :, :].double()).norm(dim=-1).min(dim=1).values


def write_fixture(cls, root, per_object: int = 4, seed: int = 0) -> dict:
    """Write a small dataset in `cls`'s exact on-disk format; return the ground truth."""
    train, test = _objects(cls)
    names = [n for n in train + test for _ in range(per_object)]
    n = len(names)
    g = torch.Generator().manual_seed(seed)
    rot = random_rotation_matrix(n, generator=g)
    t = 0.1 * torch.randn(n, 3, generator=g)
    q = torch.rand(n, 24, generator=g)
    states = torch.cat([t, matrix_to_rot6d(rot), q], dim=1)
    scales = {name: 0.5 + 0.25 * i for i, name in enumerate(train + test)}
    if cls.point_scale == "ignore":
        scales = {k: 1.0 for k in scales}
    true_clouds = {name: _true_cloud(i) for i, name in enumerate(train + test)}
    stored = {}
    for name, cloud in true_clouds.items():
        c = cloud.copy()
        if cls.point_scale == "multiply":
            c[:, :3] /= scales[name]
        elif cls.point_scale == "divide":
            c[:, :3] *= scales[name]
        stored[name] = c
    root.mkdir(parents=True, exist_ok=True)
    module = cls(root=root)
    grasp_path = root / module.grasp_relpath()
    if cls.grasp_layout == "multidex":
        grasp_path.parent.mkdir(parents=True, exist_ok=True)
        metadata = []
        for i in range(n):
            obj_rot = rot[i].T  # canonical R = R_o^T
            qpos = torch.cat([obj_rot @ t[i], matrix_to_rot6d(torch.eye(3)), q[i]])
            metadata.append((qpos, obj_rot, names[i], "extra"))
        torch.save({"info": {"num_per_object": {}}, "metadata": metadata}, grasp_path)
    else:
        write_dga_grasps(grasp_path, states, names, [scales[nm] for nm in names])
    write_object_pcds(root / "object_pcds_nors.pkl", stored)
    if cls is DexGraspNetDataModule:
        # Meshes as DexGraspNet ships them: unit scale, multiplied by the grasp's scale.
        import trimesh

        (root / "obj_scale_urdf").mkdir(exist_ok=True)
        for i, name in enumerate(train + test):
            mesh = trimesh.creation.icosphere(subdivisions=3)
            mesh.apply_scale(np.array([0.03 + 0.01 * i, 0.04, 0.05]) / scales[name])
            mesh.export(root / "obj_scale_urdf" / f"{name}.obj")
    if cls.split_file:
        write_split_json(root / cls.split_file, {"train": train, "test": test})
    return {"states": states, "names": names, "clouds": true_clouds, "scales": scales, "train": train, "test": test}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_each_format_loads_with_shapes_splits_and_scale(tmp_path, name: str) -> None:
    cls = MODULES[name]
    truth = write_fixture(cls, tmp_path / name)
    dm = cls(root=tmp_path / name, num_points=256, batch_size=5)
    dm.setup()
    assert len(dm.datasets["train"]) == 4 * len(truth["train"])
    assert len(dm.datasets["test"]) == 4 * len(truth["test"])
    batch = next(iter(dm.train_dataloader()))
    assert batch["state"].shape == (5, 33) and batch["raw_state"].shape == (5, 33)
    assert batch["points"].shape == (5, 256, 3) and batch["normals"].shape == (5, 256, 3)
    assert len(batch["object_name"]) == 5 and set(batch["object_name"]) <= set(truth["train"])
    # States round-trip: file -> canonical state -> normalised -> de-normalised.
    for split in ("train", "test"):
        ds = dm.datasets[split]
        for i in range(len(ds)):
            item = ds[i]
            gi = int(ds.indices[i])
            assert torch.allclose(item["raw_state"], truth["states"][gi], atol=1e-5), (name, gi)
            assert torch.allclose(dm.denormalize(item["state"]), truth["states"][gi], atol=1e-5)
            # Scale handling: the points are the true (scaled) object's points.
            cloud = torch.from_numpy(truth["clouds"][item["object_name"]][:, :3])
            d = _nearest(item["points"], cloud)
            assert d.max() < 1e-5, f"{name}: points off the true object by {d.max():.2e} m"


@pytest.mark.parametrize("name", ["dexgraspnet", "multidex"])
def test_object_rotation_mode(tmp_path, name: str) -> None:
    cls = MODULES[name]
    truth = write_fixture(cls, tmp_path / name)
    dm = cls(root=tmp_path / name, num_points=128, rotation="object")
    dm.setup()
    item = dm.datasets["test"][0]
    gi = int(dm.datasets["test"].indices[0])
    state = truth["states"][gi]
    rot = rot6d_to_matrix(state[3:9])
    assert item["state"].shape == (27,)
    x = dm.denormalize(item["state"])
    assert torch.allclose(x[:3], rot.T @ state[:3], atol=1e-5)
    assert torch.allclose(x[3:], state[9:], atol=1e-5)
    cloud = torch.from_numpy(truth["clouds"][item["object_name"]][:, :3]) @ rot  # R^T p
    assert _nearest(item["points"], cloud).max() < 1e-5


def test_point_subsets_fixed_in_evaluation_and_per_epoch_in_training(tmp_path) -> None:
    write_fixture(DexGraspNetDataModule, tmp_path)
    dm = DexGraspNetDataModule(root=tmp_path, num_points=64)
    dm.setup()
    assert torch.equal(dm.datasets["test"][0]["points"], dm.datasets["test"][0]["points"])
    train = dm.datasets["train"]
    # Index e * len + i is item i in epoch e (EpochSampler): reproducible, new each epoch.
    assert torch.equal(train[0]["points"], train[0]["points"])
    assert not torch.equal(train[0]["points"], train[len(train)]["points"])
    assert torch.equal(train[0]["raw_state"], train[len(train)]["raw_state"])


def test_epoch_sampler_orders_are_seeded_per_epoch() -> None:
    from data_modules.base import EpochSampler

    a, b = EpochSampler(10, seed=3), EpochSampler(10, seed=3)
    first = list(a)
    a.set_epoch(1)
    second = list(a)
    b.set_epoch(1)
    assert sorted(first) == list(range(10)) and sorted(second) == list(range(10, 20))
    assert second == list(b) and [i - 10 for i in second] != first


def test_grouped_sampler_keeps_every_grasp_once_in_object_groups() -> None:
    from data_modules.base import EpochSampler

    objects = torch.tensor([0] * 7 + [1] * 5 + [2] * 1 + [3] * 11)
    sampler = EpochSampler(len(objects), seed=2, grasps_per_cloud=4, objects=objects)
    sampler.set_epoch(3)
    out = list(sampler)
    codes = [c - 3 * len(objects) for c, _ in out]
    assert sorted(codes) == list(range(len(objects)))  # every grasp once per epoch
    leaders = [leader for _, leader in out]
    groups: dict[int, list[int]] = {}
    for i, leader in zip(codes, leaders):
        groups.setdefault(leader, []).append(i)
    for leader, members in groups.items():
        assert leader in members and len(members) <= 4
        assert len({int(objects[m]) for m in members}) == 1  # one object per group
        pos = [codes.index(m) for m in members]
        assert max(pos) - min(pos) == len(pos) - 1  # a group comes in a row
    # ceil(n_o / 4) groups per object: 2 + 2 + 1 + 3
    assert len(groups) == 8
    assert out == list(sampler)  # seeded per epoch
    sampler.set_epoch(4)
    assert [c - 4 * len(objects) for c, _ in sampler] != codes
    with pytest.raises(ValueError, match="grasps_per_cloud must be >= 1"):
        EpochSampler(4, grasps_per_cloud=0)


def test_grasps_per_cloud_batches_share_clouds_and_encode_once(tmp_path) -> None:
    from effgrasp.errors import ConfigError
    from effgrasp.modules import FlowMatchingModule
    from effgrasp.nets import build_net

    write_fixture(DexGraspNetDataModule, tmp_path)
    dm = DexGraspNetDataModule(root=tmp_path, num_points=128, batch_size=8, grasps_per_cloud=4)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    group = batch["cloud_group"]
    assert len(torch.unique(group)) < len(group)
    for i in range(len(group)):
        for j in range(len(group)):
            if group[i] == group[j]:
                assert torch.equal(batch["points"][i], batch["points"][j])
                assert batch["object_name"][i] == batch["object_name"][j]
    torch.manual_seed(0)
    net = build_net("small").eval()
    with torch.no_grad():
        once = FlowMatchingModule.encode_batch(net, batch)
        every = net.encode(batch["points"], batch["normals"])
    assert torch.allclose(once, every, atol=1e-6)
    # evaluation items keep their own clouds
    test = next(iter(dm.test_dataloader()))
    assert len(torch.unique(test["cloud_group"])) == len(test["cloud_group"])
    with pytest.raises(ConfigError, match="grasps_per_cloud=4 needs data.rotation=state"):
        DexGraspNetDataModule(root=tmp_path, rotation="object", grasps_per_cloud=4)


def test_missing_root_names_path_and_files(tmp_path) -> None:
    dm = DexGraspNetDataModule(root=tmp_path / "nowhere")
    with pytest.raises(DatasetError, match=r"nowhere.*dexgraspnet_shadowhand_downsample\.pt.*grasp\.json"):
        dm.setup()


def test_missing_file_is_named(tmp_path) -> None:
    write_fixture(RealDexDataModule, tmp_path)
    (tmp_path / "grasp.json").unlink()
    with pytest.raises(DatasetError, match="missing under .*grasp.json"):
        RealDexDataModule(root=tmp_path).setup()


def test_corrupted_grasp_names_index_and_field(tmp_path) -> None:
    write_fixture(DexGraspNetDataModule, tmp_path)
    path = tmp_path / "dexgraspnet_shadowhand_downsample.pt"
    data = torch.load(path, weights_only=False)
    data["metadata"][3]["joint_positions"] = torch.full((24,), float("nan"))
    torch.save(data, path)
    # InputError: effgrasp-train reports it as one line with exit status 2, not a traceback.
    with pytest.raises(InputError, match=r"grasp 3: field 'joint_positions' contains NaN"):
        DexGraspNetDataModule(root=tmp_path).setup()
    data["metadata"][3]["joint_positions"] = torch.zeros(24)
    data["metadata"][5]["rotations"] = torch.zeros(3, 4)
    torch.save(data, path)
    with pytest.raises(InputError, match=r"grasp 5: field 'rotations' has shape \(3, 4\)"):
        DexGraspNetDataModule(root=tmp_path).setup()


def test_bad_point_cloud_file(tmp_path) -> None:
    write_fixture(UniDexGraspDataModule, tmp_path)
    with open(tmp_path / "object_pcds_nors.pkl", "wb") as handle:
        pickle.dump({"obj_a": np.zeros((10, 4))}, handle)
    with pytest.raises(InputError, match=r"obj_a.*\(N, 6\)"):
        UniDexGraspDataModule(root=tmp_path).setup()


def test_bad_options_raise() -> None:
    with pytest.raises(ConfigError, match="rotation"):
        DexGraspNetDataModule(root=".", rotation="quaternion")
    with pytest.raises(ConfigError, match="bounds"):
        DexGraspNetDataModule(root=".", bounds="minmax")
