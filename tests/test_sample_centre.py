"""effgrasp-sample samples a user's mesh at its centre of mass and saves the grasps in
the file's frame (bug: a can 10 cm off its file's origin held 0 % of its vanilla grasps
against 25 % at the origin, with no message)."""

from __future__ import annotations

import pytest
import torch
import trimesh

from effgrasp.cli.sample import sample
from effgrasp.study.runner import _compose

OFFSET = (0.1, -0.05, 0.02)


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    root = tmp_path_factory.mktemp("centre")
    can = trimesh.creation.cylinder(radius=0.033, height=0.12, sections=48)
    can.export(root / "can.obj")
    can.apply_translation(OFFSET)
    can.export(root / "can_moved.obj")
    return root


def _run(root, name: str, *extra: str) -> tuple[dict, dict]:
    out = root / f"{name}{len(extra)}.pt"
    summary = sample(_compose([f"object={root / name}.obj", "n=4", "nfe=3", "guidance=none", f"out={out}", *extra]))
    return summary, torch.load(out, weights_only=False)


def test_grasps_of_a_moved_mesh_are_the_same_grasps_moved(meshes) -> None:
    s0, at_origin = _run(meshes, "can")
    s1, moved = _run(meshes, "can_moved")
    shift = torch.tensor(OFFSET)
    assert torch.allclose(moved["states"][:, :3] - at_origin["states"][:, :3], shift.expand(4, 3), atol=1e-6)
    assert torch.allclose(moved["states"][:, 3:], at_origin["states"][:, 3:], atol=1e-5)
    assert moved["meta"]["sampled_at_centre"]["can_moved"] == pytest.approx(list(OFFSET), abs=1e-6)
    for term in ("erf", "spf", "srf"):  # the energies are of the same grasps on the same object
        assert s1["energy"][term]["mean"] == pytest.approx(s0["energy"][term]["mean"], abs=1e-5)


def test_centring_can_be_turned_off_and_is_checked(meshes) -> None:
    _, at_origin = _run(meshes, "can")
    _, raw = _run(meshes, "can_moved", "centre_objects=false")
    # in the file's frame the network sees a cloud away from the origin: other grasps
    assert not torch.allclose(raw["states"][:, :3] - at_origin["states"][:, :3], torch.tensor(OFFSET), atol=1e-3)
    assert raw["meta"]["centre_objects"] is False and "sampled_at_centre" not in raw["meta"]
    from effgrasp.errors import ConfigError

    with pytest.raises(ConfigError, match="centre_objects must be true or false"):
        _run(meshes, "can", "centre_objects=maybe")


def test_sdf_resolution_is_set_from_the_cli_and_kept_for_the_evaluator(meshes) -> None:
    """The thin-object warning says to use a finer sdf_resolution: effgrasp-sample takes
    it, and the grasp file keeps it, so effgrasp-eval's Pen reads the same grid."""
    from effgrasp.errors import ConfigError
    from effgrasp.io.grasps import load_object

    _, data = _run(meshes, "can", "sdf_resolution=[32,32,48]")
    entry = data["objects"][0]
    assert entry["sdf_resolution"] == [32, 32, 48]
    assert load_object(entry, n_points=256).sdf_grid.resolution == (32, 32, 48)
    assert load_object(entry, n_points=256, sdf_resolution=40).sdf_grid.resolution == (40, 40, 40)
    for bad in ("1", "[64,64]", "true"):
        with pytest.raises(ConfigError, match="sdf_resolution must be an int >= 2 or three"):
            _run(meshes, "can", f"sdf_resolution={bad}")


def test_sdf_resolution_is_refused_for_dataset_objects() -> None:
    from effgrasp.errors import ConfigError

    with pytest.raises(ConfigError, match="sdf_resolution applies to object= / objects_file= meshes"):
        sample(_compose(["data=synthetic", "max_objects=1", "n=2", "nfe=2", "guidance=none", "sdf_resolution=96"]))


def test_the_recording_ends_on_the_saved_grasps_in_the_files_frame(meshes, monkeypatch) -> None:
    from effgrasp import viz

    seen = {}
    real = viz.write_trajectory_recording

    def spy(path, mesh, hand, traj, energies, *args, **kwargs):
        seen.update(traj=traj.clone(), bounds=mesh.bounds.copy(), erf=energies["erf"].clone())
        return real(path, mesh, hand, traj, energies, *args, **kwargs)

    monkeypatch.setattr(viz, "write_trajectory_recording", spy)
    _, data = _run(meshes, "can_moved", f"rerun={meshes / 'moved.rrd'}", "rerun_grasps=2")
    assert torch.allclose(seen["traj"][-1], data["states"][:2], atol=1e-6)  # hands and mesh in the file's frame
    assert seen["bounds"][0] == pytest.approx([OFFSET[0] - 0.033, OFFSET[1] - 0.033, OFFSET[2] - 0.06], abs=2e-3)
    assert torch.isfinite(seen["erf"]).all()
