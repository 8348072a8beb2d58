"""Rerun recordings: the file holds the object, every hand at every step and the energies."""

from __future__ import annotations

import pytest
import torch
from rerun.chunk import RrdReader

from effgrasp.hand import ShadowHand
from effgrasp.objects.shapes import make_shape
from effgrasp.viz import write_trajectory_recording


@pytest.fixture(scope="module")
def hand() -> ShadowHand:
    return ShadowHand(n_surface_points=256)


@pytest.mark.parametrize("mode", ["points", "mesh"])
def test_recording_holds_object_hands_steps_and_energies(tmp_path, hand: ShadowHand, mode: str) -> None:
    steps, n = 4, 2
    traj = hand.rest_state(steps * n).reshape(steps, n, 33).clone()
    traj[..., 1] = torch.linspace(0.3, 0.05, steps)[:, None]  # hands approach along y
    energies = {"total": torch.rand(steps, n), "erf": torch.zeros(steps, n)}
    sim = [{"suc6": True, "suc1": True, "pen_mm": 1.5}, {"suc6": False, "suc1": False, "pen_mm": 0.0}]
    path = write_trajectory_recording(tmp_path / "traj.rrd", make_shape("mug", 0), hand, traj, energies, sim,
                                      mode=mode, times=torch.linspace(0, 1, steps), object_name="mug_0")
    assert path.is_file() and not list(tmp_path.glob(".*.tmp"))
    summary = RrdReader(path).store().summary()
    entities = RrdReader(path).store().schema().entity_paths()
    assert "/object" in entities and "/grasps/0/hand" in entities and "/grasps/1/hand" in entities
    assert "/energy/total/1" in entities and "/sim/0" in entities and "/object/name" in entities
    # One summary line per chunk; the batcher may split an entity's rows into several
    # chunks (it flushes on a timer, so a busy machine gets more of them).
    lines = [ln for ln in summary.splitlines() if ln.startswith("/grasps/1/hand ") and "static=True" not in ln]
    rows = sum(int(ln.split("rows=", 1)[1].split()[0]) for ln in lines)
    assert rows == steps and all("flow_step" in ln for ln in lines), lines


def test_recordings_of_one_name_stay_apart_and_mesh_topology_is_logged_once(tmp_path, hand: ShadowHand) -> None:
    """Bugs: every run's epoch000_guided.rrd had the recording id "epoch000_guided", so the
    viewer merged two runs into one; mesh mode re-logged the triangles at every step."""
    steps, n = 6, 2
    traj = hand.rest_state(steps * n).reshape(steps, n, 33).clone()
    paths = [write_trajectory_recording(tmp_path / run / "epoch000_guided.rrd", make_shape("box", 0), hand, traj,
                                        mode="mesh") for run in ("a", "b")]
    ids = {entry.recording_id for p in paths for entry in RrdReader(p).recordings()}
    assert len(ids) == 2, ids
    lines = [ln for ln in RrdReader(paths[0]).store().summary().splitlines() if ln.startswith("/grasps/0/hand ")]
    static = [ln for ln in lines if "static=True" in ln]
    per_step = [ln for ln in lines if "static=True" not in ln]
    assert len(static) == 1 and "triangle_indices" in static[0], lines
    assert per_step and all("vertex_positions" in ln and "triangle_indices" not in ln for ln in per_step), lines
    assert sum(int(ln.split("rows=", 1)[1].split()[0]) for ln in per_step) == steps


def test_sim_text_names_each_engine_when_they_disagree() -> None:
    from effgrasp.viz import sim_text

    assert sim_text(0, {"suc6": True, "suc1": True, "pen_mm": 1.25}) == "grasp 0: holds (Suc.6), pen 1.2 mm"
    both = {"suc6": True, "suc1": True, "pen_mm": 2.0,
            "engines": {"pybullet": {"suc6": True, "suc1": True}, "mujoco": {"suc6": False, "suc1": False}}}
    assert sim_text(3, both) == "grasp 3: pybullet: holds (Suc.6); mujoco: fails, pen 2.0 mm"


def test_bad_arguments(tmp_path, hand: ShadowHand) -> None:
    with pytest.raises(ValueError, match="mode"):
        write_trajectory_recording(tmp_path / "x.rrd", make_shape("box", 0), hand, hand.rest_state(2)[None], mode="video")
    with pytest.raises(ValueError, match="trajectory"):
        write_trajectory_recording(tmp_path / "x.rrd", make_shape("box", 0), hand, hand.rest_state(2))


def test_training_curves_read_tensorboard_and_plot(tmp_path) -> None:
    from torch.utils.tensorboard import SummaryWriter

    from effgrasp.viz.curves import plot_runs, read_scalars

    run = tmp_path / "run" / "tensorboard"
    writer = SummaryWriter(str(run))
    for step, value in ((10, 3.0), (20, 2.0), (30, 1.5)):
        writer.add_scalar("train/loss_epoch", value, step)
    writer.add_scalar("val/loss", 2.5, 20)
    writer.close()
    series = read_scalars(tmp_path / "run", ("train/loss_epoch", "val/loss", "val/guided/suc6"))
    assert series["train/loss_epoch"] == [(10, 3.0), (20, 2.0), (30, 1.5)] and series["val/loss"] == [(20, 2.5)]
    assert series["val/guided/suc6"] == []
    png = plot_runs([("a", tmp_path / "run"), ("b", tmp_path / "run")], tmp_path / "c.png")
    assert png.stat().st_size > 1000
    with pytest.raises(FileNotFoundError, match="no TensorBoard event file"):
        read_scalars(tmp_path / "empty", ("val/loss",))


def test_a_failed_recording_keeps_the_old_file_and_leaves_no_temp_file(tmp_path, hand: ShadowHand) -> None:
    old = tmp_path / "traj.rrd"
    old.write_bytes(b"the previous recording")

    class Broken:  # a hand whose meshes fail half-way through the recording
        dim, device = hand.dim, hand.device

        def mesh(self, state):
            raise RuntimeError("mesh failed")

    with pytest.raises(RuntimeError, match="mesh failed"):
        write_trajectory_recording(old, make_shape("box", 0), Broken(), hand.rest_state(2)[None], mode="mesh")
    assert old.read_bytes() == b"the previous recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["traj.rrd"]
