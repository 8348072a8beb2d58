"""Grasp files: round trip, atomic writes, and clear errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from effgrasp.io import FORMAT, load_grasps, load_object, save_grasps


def _good(n: int = 3) -> dict:
    states = np.zeros((n, 33), dtype=np.float32)
    states[:, 3] = states[:, 7] = 1.0  # identity rotation
    return {
        "states": states,
        "object_index": [0] * (n - 1) + [1],
        "objects": [
            {"name": "box_0", "recipe": {"family": "box", "seed": 0}, "scale": 1.0},
            {"name": "mug", "mesh_path": "/data/mug.obj", "scale": 0.5},
        ],
    }


def test_round_trip(tmp_path):
    g = _good()
    path = save_grasps(
        tmp_path / "sub" / "g.pt",
        g["states"],
        g["object_index"],
        g["objects"],
        nfe=8,
        guidance="eff",
    )
    data = load_grasps(path)
    assert data["format"] == FORMAT
    assert data["states"].dtype == torch.float32 and data["states"].shape == (3, 33)
    assert data["object_index"].dtype == torch.int64 and data[
        "object_index"
    ].tolist() == [0, 0, 1]
    assert data["objects"][0]["recipe"] == {"family": "box", "seed": 0}
    assert data["objects"][1]["scale"] == 0.5
    assert data["meta"] == {"nfe": 8, "guidance": "eff"}
    assert data["hand"]["name"] == "shadowhand_gymnasium_robotics"
    assert not [
        p for p in path.parent.iterdir() if p.name.endswith(".tmp")
    ]  # no temp file left


def test_recipe_object_loads():
    obj = load_object(
        {"name": "box_0", "recipe": {"family": "box", "seed": 0}, "scale": 1.0},
        n_points=256,
    )
    assert obj.name == "box_0" and obj.points.shape == (256, 3) and obj.volume > 0


def test_object_model_entry_keeps_its_recipe(tmp_path):
    from effgrasp.objects import make_object

    obj = make_object("sphere", 3, n_points=64)
    path = save_grasps(tmp_path / "g.pt", _good(1)["states"], [0], [obj])
    assert load_grasps(path)["objects"][0]["recipe"] == {"family": "sphere", "seed": 3}


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("format", "effgrasp.grasps/0", "field 'format'"),
        ("states", torch.zeros(3, 32), r"field 'states' must be a \(N, 33\)"),
        ("states", torch.full((3, 33), float("nan")), "NaN"),
        ("object_index", torch.tensor([0, 0, 5]), r"outside \[0, 1\]"),
        ("object_index", torch.tensor([0, 0]), "field 'object_index' must be a"),
        ("objects", [{"name": "x"}], "neither 'mesh_path' nor 'recipe'"),
    ],
)
def test_bad_files_name_file_and_field(tmp_path, field, value, message):
    g = _good()
    path = save_grasps(tmp_path / "g.pt", g["states"], g["object_index"], g["objects"])
    data = torch.load(path, weights_only=True)
    if field == "objects":
        data["object_index"] = torch.zeros(3, dtype=torch.int64)
    data[field] = value
    bad = tmp_path / "bad.pt"
    torch.save(data, bad)
    with pytest.raises(ValueError, match=message) as info:
        load_grasps(bad)
    assert str(bad) in str(info.value)


def test_missing_and_non_torch_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_grasps(tmp_path / "nope.pt")
    junk = tmp_path / "junk.pt"
    junk.write_text("not a torch file")
    with pytest.raises(ValueError, match="junk.pt"):
        load_grasps(junk)


def test_save_refuses_bad_input(tmp_path):
    g = _good()
    with pytest.raises(ValueError, match="states"):
        save_grasps(
            tmp_path / "g.pt", g["states"][:, :30], g["object_index"], g["objects"]
        )
    assert not (tmp_path / "g.pt").exists()


def test_a_grasp_file_pins_its_mesh_file(tmp_path) -> None:
    from effgrasp.errors import MeshError
    from effgrasp.io.grasps import load_object, mesh_digest
    from effgrasp.objects.shapes import make_shape

    mesh = tmp_path / "obj.obj"
    make_shape("box", 0).export(mesh)
    path = save_grasps(tmp_path / "g.pt", torch.zeros(1, 33), [0], [{"name": "box", "mesh_path": str(mesh)}])
    (entry,) = load_grasps(path)["objects"]
    assert entry["mesh_sha256"] == mesh_digest(mesh)
    assert load_object(entry, n_points=64).name == "box"
    make_shape("sphere", 0).export(mesh)  # another object under the same name
    with pytest.raises(MeshError, match="obj.obj: the mesh file has changed since the grasps of object 'box'"):
        load_object(entry, n_points=64)
    load_object({k: v for k, v in entry.items() if k != "mesh_sha256"}, n_points=64)  # the way out it names


def test_a_mesh_is_not_a_grasp_file(tmp_path) -> None:
    """Walkthrough: a mesh given as a grasp file got torch's advice to load it with
    weights_only=False (which would run the code a file holds)."""
    from effgrasp.objects.shapes import make_shape

    mesh = tmp_path / "can.stl"
    make_shape("box", 0).export(mesh)
    with pytest.raises(ValueError, match=r"can.stl: not a grasp file: expected a torch file written by "
                                         r"effgrasp-sample or effgrasp-data export; this is not a torch file") as info:
        load_grasps(mesh)
    assert "weights_only" not in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ValueError, match="is a folder, not a grasp file"):
        load_grasps(tmp_path)


def _gltf(folder: Path, size: float) -> Path:
    """A box as a .gltf with its geometry in external .bin buffers (trimesh's layout)."""
    import trimesh
    from trimesh.exchange.gltf import export_gltf

    folder.mkdir(exist_ok=True)
    for name, data in export_gltf(trimesh.Scene(trimesh.creation.box((size, size, size)))).items():
        (folder / name).write_bytes(data)
    return folder / "model.gltf"


def test_a_gltf_pin_covers_its_external_buffers(tmp_path) -> None:
    """Walkthrough: rewriting a .gltf's .bin buffers changed the shape while its
    mesh_sha256 still held (it was of the .gltf's JSON alone)."""
    import hashlib

    from effgrasp.errors import MeshError
    from effgrasp.io.grasps import mesh_digest

    gltf = _gltf(tmp_path / "box", 0.05)
    path = save_grasps(tmp_path / "g.pt", torch.zeros(1, 33), [0], [{"name": "box", "mesh_path": str(gltf)}])
    (entry,) = load_grasps(path)["objects"]
    assert load_object(entry, n_points=64).name == "box"
    json_bytes = gltf.read_bytes()
    bigger = _gltf(tmp_path / "bigger", 0.08)  # the same JSON but for its bounds, other buffers
    for buffer in bigger.parent.glob("*.bin"):
        (gltf.parent / buffer.name).write_bytes(buffer.read_bytes())
    assert gltf.read_bytes() == json_bytes
    with pytest.raises(MeshError, match="model.gltf: the mesh file or a buffer it names has changed since the grasps"):
        load_object(entry, n_points=64)
    # A pin an older effgrasp wrote (of the .gltf's bytes alone) still holds for the file.
    legacy = {**entry, "mesh_sha256": hashlib.sha256(json_bytes).hexdigest()}
    assert load_object(legacy, n_points=64).name == "box"
    (gltf.parent / "gltf_buffer_0.bin").unlink()
    with pytest.raises(MeshError, match=r"model.gltf: buffer 0 \(gltf_buffer_0.bin\) is not there"):
        mesh_digest(gltf)


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb", ".off"])
def test_other_mesh_digests_are_of_the_files_bytes_as_before(tmp_path, suffix) -> None:
    """Older grasp files pinned these formats by their bytes: they must still verify."""
    import hashlib

    from effgrasp.io.grasps import mesh_digest
    from effgrasp.objects.shapes import make_shape

    mesh = tmp_path / f"box{suffix}"
    make_shape("box", 0).export(mesh)
    assert mesh_digest(mesh) == hashlib.sha256(mesh.read_bytes()).hexdigest()


# ---------------------------------------------------------------- DGA-layout grasp files
def _dga_file(tmp_path: Path, scale_values: list) -> Path:
    from effgrasp.io.dga import write_dga_grasps

    n = len(scale_values)
    states = torch.zeros(n, 33)
    states[:, 3] = states[:, 7] = 1.0
    path = tmp_path / "dga.pt"
    write_dga_grasps(path, states, ["obj"] * n, [1.0] * n)
    data = torch.load(path, weights_only=False)
    for entry, value in zip(data["metadata"], scale_values):
        if value is None:
            entry.pop("scale")
        else:
            entry["scale"] = value
    torch.save(data, path)
    return path


def test_dga_scales_keep_the_files_values(tmp_path):
    from effgrasp.io.dga import read_dga_grasps

    path = _dga_file(tmp_path, [torch.tensor(0.12), np.float32(0.08), 0.1, torch.tensor([1.5], dtype=torch.float64)])
    scales = read_dga_grasps(path).scales
    assert scales.dtype == torch.float64
    assert [float(s) for s in scales] == [0.12, 0.08, 0.1, 1.5]  # not 0.11999999731779099


@pytest.mark.parametrize(
    "value, require, message",
    [
        (None, True, r"grasp 1: missing field 'scale'"),
        (0.0, False, r"grasp 1: field 'scale' is 0.0, expected a number > 0"),
        (torch.ones(3), False, r"grasp 1: field 'scale' has shape \(3,\), expected one number"),
    ],
)
def test_dga_bad_scale_names_file_grasp_and_field(tmp_path, value, require, message):
    from effgrasp.errors import InputError
    from effgrasp.io.dga import read_dga_grasps

    path = _dga_file(tmp_path, [1.0, value, 1.0])
    with pytest.raises(InputError, match=message) as info:
        read_dga_grasps(path, require_scale=require)
    assert str(path) in str(info.value)
    if value is None:
        assert float(read_dga_grasps(path).scales[1]) == 1.0  # not required: the default


def test_hand_record_labels_dga_states_posed_on_the_simulated_hand() -> None:
    """Bug: grasps sampled for a DGA dataset (or from a model trained on one) without
    hand_urdf were labelled as the simulated hand's, so effgrasp-eval judged them."""
    from types import SimpleNamespace

    from effgrasp.io.grasps import default_hand, hand_record

    assert hand_record(None, "gymnasium_mjcf") == default_hand() == hand_record(None, None)
    assert hand_record(None, "dga_urdf")["name"] == "shadowhand_dga_urdf"
    urdf = SimpleNamespace(record=lambda: {"name": "shadowhand", "urdf": "dga.urdf"})
    assert hand_record(urdf, "dga_urdf") == {"name": "shadowhand", "urdf": "dga.urdf"}  # the hand given is the truth


def test_the_simulated_hand_is_the_default_hands_name() -> None:
    from effgrasp.hand import ShadowHand
    from effgrasp.io.grasps import GYMNASIUM_HAND, default_hand
    from effgrasp.sim.evaluate import SIMULATED_HAND
    from effgrasp.sim.urdf import hand_urdf

    assert default_hand()["name"] == GYMNASIUM_HAND == SIMULATED_HAND
    # the records every tool writes: the kinematics' and the simulated URDF's
    assert ShadowHand(n_surface_points=256).record()["name"] == GYMNASIUM_HAND
    assert hand_urdf().description["name"] == GYMNASIUM_HAND
