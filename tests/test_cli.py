"""The command-line tools as a user runs them: train, resume, sample, sweep, data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import open_dict
from test_config import _compose
from test_data_modules import write_fixture

from data_modules.dexgraspnet import DexGraspNetDataModule
from data_modules.synthetic import SyntheticDataModule
from effgrasp.cli.data import main as data_main
from effgrasp.cli.errors import UserError
from effgrasp.cli.sample import sample
from effgrasp.cli.train import train
from effgrasp.io.grasps import load_grasps
from effgrasp.objects.shapes import make_shape

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("dexgraspnet")
    write_fixture(DexGraspNetDataModule, root)
    return root


def _train_cfg(tmp_path, data_root, *extra: str):
    return _compose("train", ["data=dexgraspnet", f"data.root={data_root}", "data.num_points=256", "data.batch_size=8",
                              "callbacks=fast", "logger=csv", "trainer.max_epochs=1", "+trainer.enable_progress_bar=false",
                              "sampler.nfe=4", *extra], tmp_path)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, data_root) -> dict:
    tmp = tmp_path_factory.mktemp("train")
    cfg = _train_cfg(tmp, data_root)
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp / "logs" / "train" / "runs" / "first")  # where Hydra would put it
    return train(cfg)


def test_train_writes_checkpoint_summary_and_logs(trained) -> None:
    assert Path(trained["last_checkpoint"]).is_file() and trained["global_step"] == 2
    run = Path(trained["run_dir"])
    assert json.loads((run / "train_summary.json").read_text())["metrics"]["val/loss"] > 0
    assert (run / "csv" / "metrics.csv").is_file()


def test_resume_with_ckpt_path_last(tmp_path, data_root, trained) -> None:
    cfg = _train_cfg(tmp_path, data_root, "trainer.max_epochs=2", "ckpt_path=last")
    with open_dict(cfg):
        cfg.paths.log_dir = str(Path(trained["run_dir"]).parents[2])  # the first run's logs/
    summary = train(cfg)
    assert summary["resumed_from"] == trained["last_checkpoint"] and summary["global_step"] == 4


@pytest.mark.parametrize(
    "extra, match",
    [(("data.root=/does/not/exist",), "data root /does/not/exist does not exist"),
     (("ckpt_path=/no/such.ckpt",), "no such file"),
     (("ckpt_path=last",), "no last.ckpt under"),
     (("model=ddpm", "sampler=ddpm", "init_from=CKPT"), "init_from=.* holds a 'flow' model but model=ddpm"),
     (("init_from=/no/such.ckpt",), "init_from=/no/such.ckpt: no such file"),
     (("trainer.max_epochs=abc",), "trainer.max_epochs must be a whole number, got 'abc'"),
     *([(("trainer=gpu",), "torch sees no CUDA GPU here.*use trainer=cpu")] if not torch.cuda.is_available() else [])],
)
def test_train_problems_are_one_clear_error(tmp_path, data_root, trained, extra, match) -> None:
    extra = tuple(e.replace("CKPT", trained["last_checkpoint"]) for e in extra)
    with pytest.raises(UserError, match=match):
        train(_train_cfg(tmp_path, data_root, *extra))


def test_sample_for_a_mesh_with_rerun(tmp_path, trained) -> None:
    mesh = tmp_path / "mug.obj"
    make_shape("mug", 1).export(mesh)
    cfg = _compose("sample", [f"ckpt_path={trained['last_checkpoint']}", f"object={mesh}", "n=3", "nfe=4",
                              "guidance.num_proposals=4", f"out={tmp_path}/g.pt", f"rerun={tmp_path}/t.rrd",
                              "rerun_grasps=2"], tmp_path)
    summary = sample(cfg)
    grasps = load_grasps(tmp_path / "g.pt")
    assert grasps["states"].shape == (3, 33) and grasps["objects"][0]["mesh_path"] == str(mesh.resolve())
    assert (tmp_path / "t.rrd").is_file() and summary["energy"]["total"]["mean"] >= 0
    assert json.loads((tmp_path / "g.json").read_text())["n"] == 3
    # The network is fed clouds of the size it was trained on (data.num_points=256)...
    assert summary["object_points"] == 256 == torch.load(trained["last_checkpoint"], weights_only=False)["effgrasp"]["num_points"]
    # ...unless told otherwise.
    other = sample(_compose("sample", [f"ckpt_path={trained['last_checkpoint']}", f"object={mesh}", "n=1", "nfe=2",
                                       "guidance=none", "object_points=300", f"out={tmp_path}/h.pt"], tmp_path))
    assert other["object_points"] == 300
    with pytest.raises(UserError, match="no such mesh"):
        sample(_compose("sample", [f"ckpt_path={trained['last_checkpoint']}", "object=/nope.obj"], tmp_path))
    with pytest.raises(UserError, match="checkpoint not found: .*missing.ckpt"):
        sample(_compose("sample", [f"ckpt_path={tmp_path}/missing.ckpt", f"object={mesh}"], tmp_path))


def test_sample_sweep_ends_with_a_summary_table(tmp_path, trained) -> None:
    mesh = tmp_path / "box.obj"
    make_shape("box", 0).export(mesh)
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([str(BIN / "effgrasp-sample"), "-m", "guidance.scale=0,30", f"ckpt_path={trained['last_checkpoint']}",
                           f"object={mesh}", "n=2", "nfe=3", "guidance.num_proposals=4"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    tables = list((tmp_path / "logs" / "sample" / "multiruns").glob("*/summary.md"))
    assert len(tables) == 1
    text = tables[0].read_text()
    assert "guidance.scale" in text and text.count("| ok |") == 2


def test_data_synth_mini_inspect_export_and_resume(tmp_path, capsys) -> None:
    out = tmp_path / "mini"
    assert data_main(["synth", "--out", str(out), "--preset", "mini", "--no-progress"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["counts"]["grasps"] >= 1
    assert manifest["yield"]["verified"] == manifest["counts"]["grasps"]
    shards = {p.name: p.stat().st_mtime for p in (out / "shards").glob("*.pt")}
    assert data_main(["synth", "--out", str(out), "--preset", "mini", "--no-progress"]) == 0  # resume: nothing to do
    assert {p.name: p.stat().st_mtime for p in (out / "shards").glob("*.pt")} == shards
    assert data_main(["inspect", str(out)]) == 0
    assert "yield" in capsys.readouterr().out
    assert data_main(["export", str(out), "--split", "train", "--out", str(tmp_path / "gt.pt")]) == 0
    gt = load_grasps(tmp_path / "gt.pt")
    assert gt["states"].shape[0] == manifest["counts"]["grasps_per_split"]["train"]
    assert all("recipe" in o for o in gt["objects"])
    dm = SyntheticDataModule(root=out, num_points=128, batch_size=2)
    batch = next(iter(dm.train_dataloader()))
    assert batch["state"].shape == (2, 33) and torch.isfinite(batch["points"]).all()
    assert data_main(["synth", "--out", str(out), "--objects", "5", "--no-progress"]) == 2  # other settings: refused


def test_sample_an_open_textured_mesh_records_the_source(tmp_path, trained, monkeypatch) -> None:
    """pybullet_data's cube.obj is open as shipped (UV seams): it samples, and rerun gets
    the mesh as the file has it (24 split vertices), not the merged proxy (8)."""
    import pybullet_data

    import effgrasp.viz as viz

    recorded = {}
    real = viz.write_trajectory_recording

    def spy(path, object_mesh, *args, **kwargs):
        recorded["vertices"] = len(object_mesh.vertices)
        return real(path, object_mesh, *args, **kwargs)

    monkeypatch.setattr(viz, "write_trajectory_recording", spy)
    cube = Path(pybullet_data.getDataPath()) / "cube.obj"
    summary = sample(_compose("sample", [f"ckpt_path={trained['last_checkpoint']}", f"object={cube}",
                                         "object_scale=0.05", "n=2", "nfe=3", "guidance.num_proposals=4",
                                         f"out={tmp_path}/g.pt", f"rerun={tmp_path}/t.rrd", "rerun_grasps=1"],
                                tmp_path))
    assert summary["n"] == 2 and (tmp_path / "t.rrd").is_file()
    assert recorded["vertices"] == 24


def test_sample_warms_the_kernel_only_for_the_guidance_that_calls_it() -> None:
    """effgrasp-sample loads the compiled SDF kernel ahead only where sampling will call
    it: energy-field guidance of the fused paper energy on the CPU."""
    import functools

    from effgrasp.cli.sample_parts import calls_kernel
    from effgrasp.energy import PhysicsEnergy
    from effgrasp.flow import EnergyFieldGuidance, GradientGuidance

    eff = functools.partial(EnergyFieldGuidance)
    assert calls_kernel(eff, PhysicsEnergy(), "cpu")
    assert not calls_kernel(eff, PhysicsEnergy(), "cuda")
    assert not calls_kernel(eff, PhysicsEnergy(variant="original"), "cpu")
    assert not calls_kernel(eff, PhysicsEnergy(fused=False), "cpu")
    assert not calls_kernel(functools.partial(GradientGuidance), PhysicsEnergy(), "cpu")
    assert not calls_kernel(None, PhysicsEnergy(), "cpu")
