"""effgrasp-train's config as a user meets it: Trainer options set without `+`, settings
refused before training with one line naming the key, and debug presets that do what
their comments say."""

from __future__ import annotations

import inspect
from pathlib import Path

import lightning as L
import pytest
from omegaconf import OmegaConf, open_dict
from test_config import _compose

from effgrasp.cli.errors import UserError
from effgrasp.cli.train import train

# The options conf/trainer/cpu.yaml sets to values of ours; every other Trainer argument
# it declares must keep Lightning's default, so declaring it changes nothing.
OURS = {"_target_", "default_root_dir", "accelerator", "devices", "min_epochs", "max_epochs",
        "check_val_every_n_epoch", "log_every_n_steps", "gradient_clip_val", "deterministic"}
COMMON = ["trainer.limit_train_batches=3", "trainer.limit_val_batches=1", "trainer.precision=bf16-mixed",
          "trainer.log_every_n_steps=5", "trainer.val_check_interval=0.5", "trainer.num_sanity_val_steps=0",
          "trainer.max_steps=7", "trainer.accumulate_grad_batches=2", "trainer.enable_progress_bar=false"]


@pytest.mark.parametrize("preset", ["cpu", "gpu", "ddp"])
def test_common_trainer_options_are_set_without_a_plus(tmp_path, preset: str) -> None:
    cfg = _compose("train", [f"trainer={preset}", *COMMON], tmp_path)
    for override in COMMON:
        key, value = override.removeprefix("trainer.").split("=")
        assert str(cfg.trainer[key]).lower() == value, key


def test_declared_trainer_options_keep_lightnings_defaults(tmp_path) -> None:
    defaults = {k: p.default for k, p in inspect.signature(L.Trainer.__init__).parameters.items()}
    declared = OmegaConf.to_container(_compose("train", [], tmp_path).trainer, resolve=True)
    assert {"limit_val_batches", "precision", "val_check_interval", "num_sanity_val_steps"} <= set(declared)
    for key, value in declared.items():
        if key not in OURS:
            assert key in defaults, f"trainer.{key} is no Trainer argument"
            assert value == defaults[key], f"trainer.{key}: {value!r}, Lightning's default is {defaults[key]!r}"
    # An experiment that sets one still composes, and +trainer.X still works where the default is null.
    assert _compose("train", ["experiment=quickstart", "+trainer.limit_val_batches=1"], tmp_path
                    ).trainer.limit_train_batches == 60


QUICKSTART = ["experiment=quickstart", "init_from=null"]


@pytest.mark.parametrize("override, message", [
    ("callbacks.guided_sampling.split=tset",
     "callbacks.guided_sampling.split='tset': expected one of train, val, test"),
    ("callbacks.guided_sampling.nfe=0", "callbacks.guided_sampling.nfe=0: expected an integer >= 1"),
    ("callbacks.rerun_trajectory.mode=mesh3d",
     "callbacks.rerun_trajectory.mode='mesh3d': expected one of mesh, points"),
    ("guidance.scale=-1", "guidance.scale must be finite and >= 0 (paper sweep 0..100), got -1"),
    # quickstart has grasps_per_cloud=4: the rotation is checked before what needs it
    ("data.rotation=foo", "data.rotation='foo': expected one of state, object"),
    ("data.batch_size=0", "data.batch_size=0: expected an integer >= 1"),
])
def test_bad_settings_end_the_run_before_training_with_one_line_naming_the_key(tmp_path, override: str,
                                                                               message: str) -> None:
    with pytest.raises(UserError) as error:
        train(_compose("train", [*QUICKSTART, override], tmp_path))
    assert str(error.value) == message
    assert not (tmp_path / "run").exists(), "nothing was trained or written"


def test_fdr_writes_csv_logs_and_the_summary_only(tmp_path) -> None:
    cfg = _compose("train", ["debug=fdr", "data.num_points=128", "data.batch_size=4"], tmp_path)
    summary = train(cfg)
    run = Path(summary["run_dir"])
    assert summary["global_step"] == 1
    metrics = (run / "csv" / "metrics.csv").read_text()
    assert "train/loss_step" in metrics and "val/loss" in metrics
    assert (run / "train_summary.json").is_file() and not (run / "checkpoints").exists()


@pytest.mark.parametrize("experiment", [None, "quickstart", "synthetic_small"])
def test_limit_is_a_short_run_that_still_runs_every_callback(tmp_path, experiment: str | None) -> None:
    cfg = _compose("train", ["debug=limit", *([f"experiment={experiment}"] if experiment else [])], tmp_path)
    assert cfg.data.num_points <= 256 and cfg.data.batch_size <= 16
    assert cfg.trainer.max_epochs == 2 and cfg.trainer.limit_train_batches <= 4
    sampling = cfg.callbacks.guided_sampling
    assert sampling.max_objects * sampling.grasps_per_object <= 2 and sampling.nfe <= 5 and cfg.sampler.nfe <= 5
    assert cfg.callbacks.sim_eval.workers == 1 and cfg.callbacks.rerun_trajectory.object_index == 0
    assert all(cfg.callbacks[name] is not None for name in ("guided_sampling", "sim_eval", "rerun_trajectory"))
    # validated every epoch (synthetic_small validates every 5th) and evaluated once, on the last
    assert cfg.trainer.check_val_every_n_epoch == 1 and sampling.every_n_epochs == cfg.trainer.max_epochs


@pytest.mark.slow
def test_limit_runs_every_callback_once(tmp_path) -> None:
    cfg = _compose("train", ["debug=limit", "logger=csv"], tmp_path)
    with open_dict(cfg):
        cfg.trainer.enable_progress_bar = False
    summary = train(cfg)
    run = Path(summary["run_dir"])
    assert summary["global_step"] == 8
    assert sorted(p.name for p in (run / "samples").glob("*.pt")) == ["epoch001_guided.pt", "epoch001_vanilla.pt"]
    assert (run / "samples" / "epoch001_guided.metrics.json").is_file()
    assert len(list((run / "rerun").glob("epoch001_*.rrd"))) == 2
    assert "val/suc6" in summary["metrics"]
