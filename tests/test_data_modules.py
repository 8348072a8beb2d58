"""DataModules: a fixture in each of the five DGA formats is written, loaded and checked."""

from __future__ import annotations

import pickle
from pathlib import Path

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


def _file_factor(cls, scale: float) -> float:
    """What the dataset's files hold relative to the true object (the inverse of its convention)."""
    return {"multiply": 1.0 / scale, "divide": scale, "ignore": 1.0}[cls.point_scale]


def write_fixture(cls, root, per_object: int = 4, seed: int = 0, ignored_scale: float = 1.0) -> dict:
    """Write a small dataset in `cls`'s exact on-disk format; return the ground truth.

    Point clouds and meshes are written at the same base scale (the files' convention), the
    meshes as icospheres stretched to each object's ellipsoid. `ignored_scale` is the
    `scale` stored in the grasps of datasets that ignore it (DexGRAB; MultiDex has none).
    """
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
        scales = {k: ignored_scale for k in scales}
    true_clouds = {name: _true_cloud(i) for i, name in enumerate(train + test)}
    stored = {}
    for name, cloud in true_clouds.items():
        c = cloud.copy()
        c[:, :3] *= _file_factor(cls, scales[name])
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
    # Meshes at the files' base scale, like the clouds (DexGraspNet: unit scale, multiplied
    # by the grasp's scale; UniDexGrasp / RealDex: divided by it; DexGRAB / MultiDex: as is).
    import trimesh

    for i, name in enumerate(train + test):
        mesh = trimesh.creation.icosphere(subdivisions=3)
        mesh.apply_scale(np.array([0.03 + 0.01 * i, 0.04, 0.05]) * _file_factor(cls, scales[name]))
        path = module.mesh_path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        mesh.export(path)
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


@pytest.mark.parametrize("kwargs, message", [
    # the rotation first: "grasps_per_cloud=4 needs data.rotation=state" read as if 'foo' were a rotation
    ({"rotation": "foo", "grasps_per_cloud": 4}, "data.rotation='foo': expected one of state, object"),
    ({"batch_size": 0}, "data.batch_size=0: expected an integer >= 1"),
    ({"num_points": 0}, "data.num_points=0: expected an integer >= 1"),
    ({"num_points": 256.5}, "data.num_points=256.5: expected an integer >= 1"),
    ({"eval_batch_size": 0}, "data.eval_batch_size=0: expected an integer >= 1"),
    ({"num_workers": -1}, "data.num_workers=-1: expected an integer >= 0"),
    ({"grasps_per_cloud": 0}, "data.grasps_per_cloud=0: expected an integer >= 1"),
    ({"max_grasps_per_object": 0}, "data.max_grasps_per_object=0: expected an integer >= 1"),
    ({"bounds": "minmax"}, "data.bounds='minmax': expected one of hand, dga, data"),
    ({"val_split": "tset"}, "data.val_split='tset': expected one of train, val, test"),
    ({"hand_convention": "mjcf"}, "data.hand_convention='mjcf': expected one of dga_urdf, gymnasium_mjcf or null"),
])
def test_bad_settings_name_the_full_key_and_only_the_bad_value(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError) as error:
        DexGraspNetDataModule(root=".", **kwargs)
    assert str(error.value) == message


# ---------------------------------------------------------------- scale, mesh and split checks
def _edit_grasps(path, fn) -> None:
    data = torch.load(path, weights_only=False)
    fn(data["metadata"])
    torch.save(data, path)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_mesh_gets_the_transform_its_cloud_gets(tmp_path, name: str) -> None:
    """Per convention (multiply, divide, ignore with a stored scale != 1) the points fed to
    the network lie on the mesh that evaluation loads, at `ObjectEntry.scale`."""
    from effgrasp.io.grasps import load_object

    cls = MODULES[name]
    truth = write_fixture(cls, tmp_path / name, ignored_scale=0.5)
    dm = cls(root=tmp_path / name, num_points=256)
    dm.setup()
    for split in ("train", "test"):
        ds = dm.datasets[split]
        first = {}
        for i in range(len(ds)):
            first.setdefault(ds[i]["object_name"], ds[i]["points"])
        for entry in dm.objects(split):
            obj = load_object({"name": entry.name, "mesh_path": entry.mesh_path, "scale": entry.scale}, n_points=256)
            true_scale = truth["scales"][entry.name]
            if cls.point_scale != "ignore":
                assert entry.scale == pytest.approx(true_scale if cls.point_scale == "multiply" else 1 / true_scale)
            points, _ = dm.object_points(entry.name, entry.scale, n=256)
            for cloud in (first[entry.name], points):
                sdf = obj.sdf(cloud.double().to(obj.points.dtype)).abs().max().item()
                assert sdf < 1.5e-3, f"{name} {entry.name}: cloud off its mesh by {1e3 * sdf:.1f} mm"


@pytest.mark.parametrize("name", ["dexgraspnet", "unidexgrasp", "realdex", "dexgrab"])
def test_missing_scale_is_refused_where_the_convention_uses_it(tmp_path, name: str) -> None:
    cls = MODULES[name]
    write_fixture(cls, tmp_path)
    path = tmp_path / cls(root=tmp_path).grasp_relpath()
    _edit_grasps(path, lambda meta: meta[2].pop("scale"))
    if cls.point_scale == "ignore":  # DexGRAB: the scale is not used, 1.0 is harmless
        dm = cls(root=tmp_path)
        dm.setup()
        assert float(dm.records.scales[2]) == 1.0
    else:
        with pytest.raises(InputError, match=rf"{path.name}: grasp 2: missing field 'scale'"):
            cls(root=tmp_path).setup()


@pytest.mark.parametrize("name", ["dexgraspnet", "multidex"])
def test_non_orthonormal_rotation_with_det_one_is_refused(tmp_path, name: str) -> None:
    cls = MODULES[name]
    write_fixture(cls, tmp_path)
    path = tmp_path / cls(root=tmp_path).grasp_relpath()
    shear = torch.diag(torch.tensor([2.0, 0.5, 1.0]))  # det 1, R^T R != I

    def edit(meta):
        for i in (4, 7):
            if cls.grasp_layout == "multidex":
                meta[i] = (meta[i][0], meta[i][1] @ shear, *meta[i][2:])
            else:
                meta[i]["rotations"] = meta[i]["rotations"] @ shear

    _edit_grasps(path, edit)
    field = "object_rot_mat" if cls.grasp_layout == "multidex" else "rotations"
    with pytest.raises(InputError, match=rf"grasp 4: field '{field}' is not a rotation matrix: largest "
                                         rf"\|R\^T R - I\| entry 3, det 1\.0000 .*\(2 grasps in all\)"):
        cls(root=tmp_path).setup()


def test_relative_and_home_roots_become_absolute(tmp_path, monkeypatch) -> None:
    write_fixture(DexGraspNetDataModule, tmp_path / "ds")
    monkeypatch.chdir(tmp_path)
    dm = DexGraspNetDataModule(root="ds")
    assert dm.root == tmp_path / "ds"
    entries = dm.objects("test")
    monkeypatch.chdir("/")  # effgrasp-eval run from elsewhere still finds the meshes
    assert all(Path(e.mesh_path).is_absolute() and Path(e.mesh_path).is_file() for e in entries)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert DexGraspNetDataModule(root="~/ds").root == tmp_path / "ds"


def test_empty_evaluation_split_is_an_error(tmp_path) -> None:
    """Lightning only said "Total length of DataLoader is zero"; the split is refused where
    it is used, and the dataset can still be inspected and its other splits exported."""
    write_fixture(DexGraspNetDataModule, tmp_path)
    write_split_json(tmp_path / "grasp.json", {"train": ["obj_a", "obj_b"], "test": ["ghost_1", "ghost_2"]})
    dm = DexGraspNetDataModule(root=tmp_path)
    assert dm.describe()["splits"]["test"]["grasps"] == 0 and dm.describe()["splits"]["train"]["grasps"] > 0
    dm.train_dataloader()
    with pytest.raises(InputError, match=r"split 'test' \(validation and testing\) has no grasps: .*ghost_1, ghost_2"):
        dm.val_dataloader()
    with pytest.raises(InputError, match=r"split 'test' \(testing\) has no grasps"):
        dm.test_dataloader()
    write_split_json(tmp_path / "grasp.json", {"train": ["obj_a"], "val": ["ghost_3"], "test": ["obj_d"]})
    with pytest.raises(InputError, match=r"split 'val' \(validation\) has no grasps: .*ghost_3"):
        DexGraspNetDataModule(root=tmp_path).val_dataloader()


def test_split_list_problems_warn_once_each(tmp_path, caplog) -> None:
    write_fixture(DexGraspNetDataModule, tmp_path)
    # obj_c is on no list; ghost has no grasps; obj_b is on train and test.
    write_split_json(tmp_path / "grasp.json", {"train": ["obj_a", "obj_b", "ghost"], "test": ["obj_b", "obj_d",
                                                                                              "obj_e"]})
    with caplog.at_level("WARNING", logger="data_modules.base"):
        DexGraspNetDataModule(root=tmp_path).setup()
    messages = [r.getMessage() for r in caplog.records if r.name == "data_modules.base"]
    assert len(messages) == 3, messages
    assert "1 of the 3 objects on the 'train' list" in messages[0] and messages[0].endswith(": ghost")
    assert "4 grasps of 1 object" in messages[1] and messages[1].endswith("not used: obj_c")
    assert "on both the train and the test list" in messages[2] and messages[2].endswith(": obj_b")


def test_dexgrab_grasps_off_the_fixed_lists_are_reported(tmp_path, caplog) -> None:
    write_fixture(DexGRABDataModule, tmp_path)
    path = tmp_path / "DexGRAB_shadowhand_downsample.pt"
    moved = DexGRABDataModule.TRAIN[2]

    def rename(meta):
        for entry in meta:
            if entry["object_name"] == moved:
                entry["object_name"] = "bowl_large"

    _edit_grasps(path, rename)
    with open(tmp_path / "object_pcds_nors.pkl", "rb") as handle:
        clouds = pickle.load(handle)
    write_object_pcds(tmp_path / "object_pcds_nors.pkl", {**clouds, "bowl_large": clouds[moved]})
    with caplog.at_level("WARNING", logger="data_modules.base"):
        dm = DexGRABDataModule(root=tmp_path)
        dm.setup()
    assert any("4 grasps of 1 object" in r.getMessage() and r.getMessage().endswith("not used: bowl_large")
               for r in caplog.records)
    info = dm.describe()["splits"]  # `effgrasp-data inspect`: objects with grasps, not the list's length
    assert info["train"] == {"objects": 2, "listed": len(DexGRABDataModule.TRAIN), "grasps": 8}
    assert info["test"]["objects"] == 2


def test_missing_meshes_fail_in_check_files(tmp_path) -> None:
    write_fixture(DexGraspNetDataModule, tmp_path)
    (tmp_path / "obj_scale_urdf" / "obj_b.obj").unlink()
    (tmp_path / "obj_scale_urdf" / "obj_e.obj").unlink()
    with pytest.raises(InputError, match=r"2 mesh files of split objects with grasps missing: \S+obj_b\.obj, "
                                         r"\S+obj_e\.obj \(expected obj_scale_urdf/\{name\}\.obj"):
        DexGraspNetDataModule(root=tmp_path).check_files()


def test_unidexgrasp_meshes_under_dfcdata_are_found(tmp_path) -> None:
    write_fixture(UniDexGraspDataModule, tmp_path)
    (tmp_path / "DFCData").mkdir()
    (tmp_path / "obj_scale_urdf").rename(tmp_path / "DFCData" / "obj_scale_urdf")  # REFERENCE.md's layout
    dm = UniDexGraspDataModule(root=tmp_path)
    dm.check_files()
    assert dm.objects("test")[0].mesh_path == str(tmp_path / "DFCData" / "obj_scale_urdf" / "obj_d.obj")


def test_root_that_is_a_file_is_named_as_such(tmp_path) -> None:
    (tmp_path / "root.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"root\.txt is a file; a folder was expected"):
        DexGraspNetDataModule(root=tmp_path / "root.txt").setup()


def test_inspect_prints_objects_with_grasps(tmp_path, capsys) -> None:
    from effgrasp.cli.data import main as data_main

    write_fixture(MultiDexDataModule, tmp_path)
    assert data_main(["inspect", "--dataset", "multidex", str(tmp_path)]) == 0
    rows = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()[2:]}
    assert rows["train"] == ["3", "12", "48"] and rows["test"] == ["2", "8", "10"]


def test_an_object_at_several_scales_is_one_entry_per_scale_and_exports_on_each(tmp_path) -> None:
    """Bug: objects() gave each object its first grasp's scale, so an export of a split
    whose objects come at several scales (DexGraspNet's releases) put the other scales'
    grasps on a mesh of the wrong size."""
    from effgrasp.cli.data import export_dataset
    from effgrasp.io.grasps import load_grasps

    write_fixture(DexGraspNetDataModule, tmp_path)
    path = tmp_path / DexGraspNetDataModule(root=tmp_path).grasp_relpath()
    data = torch.load(path, weights_only=False)
    test_names = [m["object_name"] for m in data["metadata"] if m["object_name"] == "obj_d"]
    assert len(test_names) == 4
    for k, m in enumerate(m for m in data["metadata"] if m["object_name"] == "obj_d"):
        m["scale"] = (0.5, 2.0)[k % 2]  # obj_d at two scales, alternating
    torch.save(data, path)
    dm = DexGraspNetDataModule(root=tmp_path, num_points=128)
    entries, entry_of = dm.objects_of_grasps("test")
    names = [e.name for e in entries]
    assert "obj_d@0.5" in names and "obj_d@2" in names and "obj_d" not in names
    assert {e.name: e.scale for e in entries}["obj_d@2"] == 2.0
    assert len(entry_of) == len(dm.datasets["test"])
    # each entry's cloud is its own size, and object_points takes the entry's name
    small = dm.object_points("obj_d@0.5", 0.5, n=64)[0].abs().max()
    large = dm.object_points("obj_d@2", 2.0, n=64)[0].abs().max()
    assert torch.isclose(large / small, torch.tensor(4.0), rtol=0.3)
    # smallest scales first: the first entries are distinct objects
    first = [e.name.split("@")[0] for e in entries[: len({n.split('@')[0] for n in names})]]
    assert len(set(first)) == len(first)
    grasps = load_grasps(export_dataset(str(tmp_path), str(tmp_path / "gt.pt"), dataset="dexgraspnet"))
    by_entry = {o["name"]: o["scale"] for o in grasps["objects"]}
    rows = torch.load(path, weights_only=False)["metadata"]
    # every exported grasp of obj_d sits on the entry of its own stored scale
    exported = [grasps["objects"][int(i)] for i in grasps["object_index"]]
    stored = [m["scale"] for m in rows if m["object_name"] == "obj_d"]
    assert sorted(o["scale"] for o in exported if o["name"].startswith("obj_d@")) == sorted(stored)
    assert by_entry["obj_d@0.5"] == 0.5


def test_dga_bounds_hold_rotated_states_in_state_mode(tmp_path) -> None:
    """Bug: `bounds: dga` with `rotation: state` put DGA's object-frame translation box on
    the canonical t, which normalised to -2.9 .. 6.0 for rotated grasps."""
    from effgrasp.hand.normalization import DGA_TRANSLATION_LOWER, DGA_TRANSLATION_UPPER, normalize

    write_fixture(DexGraspNetDataModule, tmp_path)
    dm = DexGraspNetDataModule(root=tmp_path, bounds="dga")
    dm.setup()
    g = torch.Generator().manual_seed(0)
    lo, hi = torch.tensor(DGA_TRANSLATION_LOWER), torch.tensor(DGA_TRANSLATION_UPPER)
    t_obj = lo + (hi - lo) * torch.rand(2000, 3, generator=g)
    rot = random_rotation_matrix(2000, generator=g)
    t = torch.einsum("nij,nj->ni", rot, t_obj)  # canonical t with R^T t inside DGA's box
    x = normalize(torch.cat([t, torch.zeros(2000, 30)], 1), dm.lower, dm.upper)[:, :3]
    assert x.abs().max() <= 1.0 and x.abs().max() > 0.5
    obj = DexGraspNetDataModule(root=tmp_path, bounds="dga", rotation="object")
    obj.setup()
    assert torch.allclose(obj.lower[:3], lo) and torch.allclose(obj.upper[:3], hi)  # DGA's own mode: its box


def test_dga_states_are_labelled_with_their_hand_and_files_of_the_simulated_hand_can_say_so(tmp_path) -> None:
    """Bug: `effgrasp-data export` labelled DGA-convention states as the simulated MJCF
    hand's, so `effgrasp-eval` judged them on a hand they do not pose."""
    from effgrasp.cli.data import export_dataset
    from effgrasp.io.grasps import load_grasps
    from effgrasp.sim.evaluate import SIMULATED_HAND

    write_fixture(DexGraspNetDataModule, tmp_path)
    dga = load_grasps(export_dataset(str(tmp_path), str(tmp_path / "a.pt"), dataset="dexgraspnet"))
    assert dga["hand"]["name"] != SIMULATED_HAND and dga["hand"]["convention"] == "dga_urdf"
    assert DexGraspNetDataModule(root=tmp_path).hand_convention == "dga_urdf"
    mjcf = DexGraspNetDataModule(root=tmp_path, hand_convention="gymnasium_mjcf")
    assert mjcf.hand_convention == "gymnasium_mjcf"
    same = load_grasps(export_dataset(str(tmp_path), str(tmp_path / "b.pt"), dataset="dexgraspnet",
                                      hand_convention="gymnasium_mjcf"))  # effgrasp-data export --hand-convention
    assert same["hand"]["name"] == SIMULATED_HAND
    with pytest.raises(ConfigError, match="hand_convention"):
        DexGraspNetDataModule(root=tmp_path, hand_convention="urdf")


def test_scale_entry_names_never_read_as_another_object() -> None:
    """Bug: an object named `obj_d@2` beside `obj_d` at scale 2 gave two entries of one
    name, and both got one object's cloud."""
    from data_modules.entries import _scale_entry_name

    taken = {"obj_d", "obj_d@2"}
    assert _scale_entry_name("obj_d", 0.5, taken) == "obj_d@0.5"
    assert _scale_entry_name("obj_d", 2.0, taken) == "obj_d@2.0"
    assert _scale_entry_name("obj_d", 2.0000001, taken) == "obj_d@2.0000001"  # :g would say obj_d@2 again
    with pytest.raises(InputError, match="rename that object"):
        _scale_entry_name("obj_d", 2.0, taken)


def test_empty_train_split_with_data_bounds_names_the_split(tmp_path) -> None:
    """Bug: `bounds: data` took the min of no training states (an IndexError)."""
    write_fixture(DexGraspNetDataModule, tmp_path)
    write_split_json(tmp_path / "grasp.json", {"train": ["ghost"], "test": ["obj_d", "obj_e"]})
    with pytest.raises(InputError, match=r"split 'train' \(training\) has no grasps"):
        DexGraspNetDataModule(root=tmp_path, bounds="data").setup()


def test_states_of_the_simulated_hand_get_its_bounds_not_dgas(tmp_path) -> None:
    """Bug: data.hand_convention=gymnasium_mjcf with the default bounds: dga clamped every
    sample's last thumb joint into DGA's [0, 1] (the simulated hand's is [-1.571, 0])."""
    write_fixture(DexGraspNetDataModule, tmp_path)
    mjcf = DexGraspNetDataModule(root=tmp_path, hand_convention="gymnasium_mjcf")
    assert mjcf.bounds == "hand" and DexGraspNetDataModule(root=tmp_path).bounds == "dga"
    mjcf.setup()
    assert float(mjcf.lower[-1]) < -1.5 and float(mjcf.upper[-1]) <= 0.0
    with pytest.raises(ConfigError, match="data.bounds=dga holds DGA's URDF joint ranges"):
        DexGraspNetDataModule(root=tmp_path, hand_convention="gymnasium_mjcf", bounds="dga")


def test_inspect_reads_a_dataset_whose_other_split_lacks_a_mesh(tmp_path) -> None:
    """`check_files` (before training or sampling) checks every mesh; `setup` does not, so
    the diagnostic commands still read the dataset."""
    write_fixture(DexGraspNetDataModule, tmp_path)
    dm = DexGraspNetDataModule(root=tmp_path)
    dm.mesh_path("obj_d").unlink()
    assert dm.describe()["splits"]["train"]["grasps"] > 0
    with pytest.raises(InputError, match="mesh file"):
        DexGraspNetDataModule(root=tmp_path).check_files()
