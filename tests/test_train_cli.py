"""effgrasp-train's run bookkeeping: sweeps that go on past a failed job, `ckpt_path=last`
per sweep job and per chosen run directory, finished runs, checkpoints on evaluation
metrics, the last evaluation, interrupts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import hydra
import lightning as L
import pytest
import torch
from lightning.pytorch.demos.boring_classes import BoringModel
from omegaconf import OmegaConf, open_dict
from test_config import _compose

from callbacks import ModelCheckpoint
from callbacks.common import due
from effgrasp.cli.config import find_last_checkpoint, run_identity
from effgrasp.cli.errors import UserError
from effgrasp.cli.sweep import FAILURE_FILE, collect_rows
from effgrasp.cli.train import _check_guidance, _check_left_to_train, interrupted_message, train

BIN = Path(sys.executable).parent


def test_train_sweep_runs_every_job_and_ends_with_status_2_if_one_failed(tmp_path) -> None:
    # No paths.log_dir: the sweep dir must resolve from where the command started.
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([str(BIN / "effgrasp-train"), "-m", "data=dexgrab,synthetic", "debug=fdr",
                           "data.batch_size=4", "data.num_points=128"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "1 of 2 jobs failed (jobs 0)" in proc.stderr
    (sweep,) = (tmp_path / "logs" / "debug" / "multiruns").iterdir()
    rows = {r["job"]: r for r in collect_rows(sweep)}
    assert rows[0]["status"].startswith("failed: dexgrab: no data root is set") and rows[1]["status"] == "ok"
    assert (sweep / "0" / FAILURE_FILE).is_file() and (sweep / "1" / "train_summary.json").is_file()
    assert "failed: dexgrab" in (sweep / "summary.md").read_text()


def _run(root: Path, name: str, overrides: list[str], mtime: float) -> Path:
    (root / name / ".hydra").mkdir(parents=True)
    (root / name / ".hydra" / "overrides.yaml").write_text(OmegaConf.to_yaml(overrides))
    ckpt = root / name / "checkpoints" / "last.ckpt"
    ckpt.parent.mkdir()
    ckpt.write_bytes(b"")
    os.utime(ckpt, (mtime, mtime))
    return ckpt


def test_last_checkpoint_of_a_sweep_job_is_its_own_run(tmp_path) -> None:
    task = tmp_path / "logs" / "t" / "multiruns"
    seed0 = _run(task / "a", "0", ["seed=0", "ckpt_path=last"], 100)
    seed1 = _run(task / "a", "1", ["seed=1", "+trainer.max_steps=5"], 200)
    _run(task / "b", "0", ["seed=1", "model=ddpm"], 300)  # newest, but another job
    # Where the run wrote and how long it trained do not tell runs apart.
    assert run_identity(["seed=1", "paths.log_dir=/x", "trainer.max_epochs=9", "ckpt_path=last"]) == ("seed=1",)
    assert find_last_checkpoint(tmp_path / "logs", "t", ["seed=0", "trainer.max_epochs=4"]) == seed0
    assert find_last_checkpoint(tmp_path / "logs", "t", ["ckpt_path=last", "seed=1"]) == seed1
    assert find_last_checkpoint(tmp_path / "logs", "t").parent.parent.name == "0"  # no sweep: the newest
    with pytest.raises(FileNotFoundError, match="from a run with this job's overrides \\(seed=2\\)"):
        find_last_checkpoint(tmp_path / "logs", "t", ["seed=2"])


def test_last_checkpoint_of_a_run_in_a_chosen_directory_is_its_own(tmp_path) -> None:
    """Walkthrough: `ckpt_path=last hydra.run.dir=custom2` resumed logs/<task>/runs/<date>/,
    another run, with exit status 0 and an INFO line."""
    logs = tmp_path / "logs"
    newest = _run(logs / "t" / "runs", "newest", ["seed=0"], 300)
    own = _run(tmp_path, "custom1", ["seed=0"], 100)
    # Its own last.ckpt, not the task's newest: the same command again goes on in place.
    assert find_last_checkpoint(logs, "t", run_dir=tmp_path / "custom1", chosen=True) == own
    assert find_last_checkpoint(logs, "t", run_dir=tmp_path / "custom1", chosen=False) == own
    with pytest.raises(FileNotFoundError, match=f"no last.ckpt in this run's directory \\(looked for "
                                                f"{tmp_path}/custom2/checkpoints/last.ckpt.*pass ckpt_path=<file>"):
        find_last_checkpoint(logs, "t", run_dir=tmp_path / "custom2", chosen=True)
    # The default run directories (a new one under logs/<task>/runs): the task's newest, as before.
    assert find_last_checkpoint(logs, "t", run_dir=logs / "t" / "runs" / "new", chosen=False) == newest
    # Without Hydra (the Python API, tests) no directory counts as chosen.
    from effgrasp.cli.config import chosen_run_dir

    assert not chosen_run_dir(tmp_path / "custom2", logs, "t")


def _checkpoint(completed: int, last_batch: bool, steps: int) -> dict:
    fit = {"epoch_progress": {"current": {"completed": completed}},
           "epoch_loop.batch_progress": {"is_last_batch": last_batch}}
    return {"loops": {"fit_loop": fit}, "epoch": completed, "global_step": steps}


def test_resuming_a_finished_run_is_refused_with_the_limit_to_raise(tmp_path) -> None:
    path = tmp_path / "last.ckpt"
    # Saved at the end of the 4th epoch (Lightning counts it completed only after saving).
    end_of_4 = _checkpoint(3, True, 80)
    for limits in ({"max_epochs": 4}, {"max_epochs": 2}):
        with pytest.raises(UserError, match="finished 4 epochs and trainer.max_epochs=.*raise trainer.max_epochs"):
            _check_left_to_train(OmegaConf.create({"trainer": limits}), path, end_of_4)
    with pytest.raises(UserError, match="finished 80 steps and trainer.max_steps=80"):
        _check_left_to_train(OmegaConf.create({"trainer": {"max_epochs": 9, "max_steps": 80}}), path, end_of_4)
    _check_left_to_train(OmegaConf.create({"trainer": {"max_epochs": 5, "max_steps": -1}}), path, end_of_4)
    # Saved within the 4th epoch: it still has batches to run at max_epochs=4.
    _check_left_to_train(OmegaConf.create({"trainer": {"max_epochs": 4}}), path, _checkpoint(3, False, 70))


def test_ddpm_with_the_energy_field_guidance_is_refused_before_training(tmp_path) -> None:
    cfg = _compose("train", ["model=ddpm"], tmp_path)
    model = hydra.utils.instantiate(cfg.model)
    with pytest.raises(UserError, match="model=ddpm samples with guidance=gradient"):
        _check_guidance(cfg, model)
    _check_guidance(_compose("train", ["model=ddpm", "guidance=gradient"], tmp_path), model)
    _check_guidance(_compose("train", ["model=ddpm", "callbacks=none"], tmp_path), model)  # nothing samples
    _check_guidance(cfg, hydra.utils.instantiate(_compose("train", [], tmp_path).model))  # flow: fine


class _EveryOtherEpoch(L.Callback):
    """Logs `val/x` on odd epochs only, as the simulation callback logs `val/suc6`."""

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch % 2 == 1:
            pl_module.log("val/x", float(trainer.current_epoch))


def test_checkpoint_on_an_evaluation_metric_keeps_training_between_evaluations(tmp_path) -> None:
    ckpt = ModelCheckpoint(dirpath=tmp_path, monitor="val/x", mode="max", save_last=True, save_top_k=1,
                           filename="e{epoch}", auto_insert_metric_name=False)
    trainer = L.Trainer(max_epochs=4, limit_train_batches=2, limit_val_batches=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        callbacks=[_EveryOtherEpoch(), ckpt], default_root_dir=tmp_path)
    trainer.fit(BoringModel())
    assert trainer.current_epoch == 4 and (tmp_path / "last.ckpt").is_file()
    assert Path(ckpt.best_model_path).name == "e3.ckpt" and float(ckpt.best_model_score) == 3.0
    assert torch.load(tmp_path / "last.ckpt", weights_only=False)["epoch"] == 3


def test_the_last_evaluation_runs_when_max_steps_ends_the_run() -> None:
    def trainer(epoch: int, step: int, max_epochs: int = 1000, max_steps: int = -1):
        return SimpleNamespace(sanity_checking=False, current_epoch=epoch, global_step=step,
                               max_epochs=max_epochs, max_steps=max_steps)

    assert not due(trainer(1, 10), 5)
    assert due(trainer(4, 50), 5)  # the 5th epoch
    assert due(trainer(1, 10, max_steps=10), 5)  # max_steps reached: the last validation
    assert not due(trainer(1, 10, max_steps=11), 5)
    assert due(trainer(1, 10, max_epochs=2), 5)


def test_the_shipped_init_from_checkpoint_is_found_from_another_folder(tmp_path) -> None:
    from omegaconf import open_dict

    from effgrasp.cli.config import CONF_DIR
    from effgrasp.cli.train import initialise_from

    cfg = _compose("train", ["experiment=quickstart"], tmp_path)
    with open_dict(cfg):
        cfg.paths.root_dir = str(tmp_path)  # started in a folder with no checkpoints/
    model = hydra.utils.instantiate(cfg.model)
    assert initialise_from(cfg, model) == str(CONF_DIR.parent / cfg.init_from)
    with open_dict(cfg):
        cfg.init_from = "checkpoints/none.ckpt"
    with pytest.raises(UserError, match=f"init_from={tmp_path}/checkpoints/none.ckpt: no such file"):
        initialise_from(cfg, model)


class _CtrlC(L.Callback):
    """Presses Ctrl-C in epoch `epoch`: in its validation (as a user does during the
    evaluation callbacks' tens of seconds) or at its training batch `batch`."""

    def __init__(self, epoch: int, batch: int | None = None) -> None:
        self.epoch, self.batch = epoch, batch

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.current_epoch == self.epoch and batch_idx == self.batch:
            raise KeyboardInterrupt

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch == self.epoch and self.batch is None:
            raise KeyboardInterrupt


def _interrupted(tmp_path: Path, ctrl_c: _CtrlC, max_epochs: int = 4) -> L.Trainer:
    trainer = L.Trainer(max_epochs=max_epochs, limit_train_batches=2, limit_val_batches=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        callbacks=[ctrl_c, ModelCheckpoint(dirpath=tmp_path, save_last=True)],
                        default_root_dir=tmp_path)
    with pytest.raises(SystemExit) as stop:
        trainer.fit(BoringModel())
    assert stop.value.code == 1 and trainer.interrupted
    return trainer


def test_an_interrupted_run_says_which_checkpoint_it_keeps(tmp_path) -> None:
    """Bug: Ctrl-C ended effgrasp-train with Lightning's "attempting graceful shutdown" and
    no word on what was kept; and in the evaluation after an epoch it lost that epoch."""
    in_validation = _interrupted(tmp_path / "a", _CtrlC(1))
    message = interrupted_message(in_validation)
    assert "epoch 1, step 4" in message and str(tmp_path / "a" / "last.ckpt") in message
    assert "not in it" not in message  # the epoch just trained is kept
    assert torch.load(tmp_path / "a" / "last.ckpt", weights_only=False)["global_step"] == 4

    in_training = _interrupted(tmp_path / "b", _CtrlC(1, batch=1))
    message = interrupted_message(in_training)
    assert "epoch 1, step 3" in message and "step 2: the 1 step since is not in it" in message
    assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=False)["global_step"] == 2

    assert "no checkpoint was written yet" in interrupted_message(_interrupted(tmp_path / "c", _CtrlC(0, batch=1)))


def test_a_sigterm_in_the_validation_after_an_epoch_keeps_that_epoch(tmp_path) -> None:
    """A cluster's SIGTERM (Lightning's SIGTERMException) during the evaluation callbacks
    lost the epoch just trained: only Ctrl-C wrote its last.ckpt."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    class Sigterm(L.Callback):
        def on_validation_epoch_end(self, trainer, pl_module) -> None:
            if trainer.current_epoch == 1:
                raise SIGTERMException

    trainer = L.Trainer(max_epochs=4, limit_train_batches=2, limit_val_batches=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        callbacks=[Sigterm(), ModelCheckpoint(dirpath=tmp_path, save_last=True)],
                        default_root_dir=tmp_path)
    with pytest.raises(SIGTERMException):
        trainer.fit(BoringModel())
    assert torch.load(tmp_path / "last.ckpt", weights_only=False)["global_step"] == 4


class _SigtermInLastValidation(L.Callback):
    """Sends this process SIGTERM in the validation after the last epoch (as `timeout` or a
    job scheduler does while the evaluation callbacks run)."""

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking and trainer.current_epoch + 1 == trainer.max_epochs:
            os.kill(os.getpid(), signal.SIGTERM)


def test_an_interrupt_in_the_last_validation_says_training_had_finished(tmp_path) -> None:
    """Walkthrough: SIGTERM in the last validation of a 1-epoch run advised `ckpt_path=last`,
    which was then refused: "has finished 1 epochs ... nothing left to train"."""
    message = interrupted_message(_interrupted(tmp_path / "a", _CtrlC(1), max_epochs=2))
    assert "after training had finished (2 epochs and trainer.max_epochs=2)" in message
    assert "only the final validation was cut" in message and "raise trainer.max_epochs" in message
    trainer = L.Trainer(max_epochs=1, limit_train_batches=2, limit_val_batches=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        callbacks=[_SigtermInLastValidation(), ModelCheckpoint(dirpath=tmp_path / "b", save_last=True)],
                        default_root_dir=tmp_path)
    with pytest.raises(SystemExit):
        trainer.fit(BoringModel())
    assert trainer.interrupted and "after training had finished (1 epoch and" in interrupted_message(trainer)


def test_a_run_interrupted_after_training_writes_its_summary_and_resumes_in_place_as_advised(tmp_path,
                                                                                             capsys) -> None:
    """The walkthrough's run: SIGTERM in the last validation wrote no train_summary.json; and
    `ckpt_path=last` in a chosen run directory resumed another run (here the newest of logs/)."""
    from test_train_refusals import TINY

    run = tmp_path / "custom1"
    other = tmp_path / "logs" / "quickstart" / "runs" / "other" / "checkpoints" / "last.ckpt"
    other.parent.mkdir(parents=True)
    other.write_bytes(b"another run's, newer")
    cfg = _compose("train", [*TINY, "+callbacks.sigterm._target_=test_train_cli._SigtermInLastValidation"], tmp_path)
    with open_dict(cfg):
        cfg.paths.output_dir = str(run)
    with pytest.raises(SystemExit) as stop:
        train(cfg)
    assert stop.value.code == 130
    err = capsys.readouterr().err
    assert f"after training had finished (1 epoch and trainer.max_epochs=1): {run}/checkpoints/last.ckpt" in err
    summary = json.loads((run / "train_summary.json").read_text())
    assert summary["global_step"] == 2 and summary["last_checkpoint"] == str(run / "checkpoints" / "last.ckpt")
    assert "final validation" in summary["interrupted"]
    # The advice: raise trainer.max_epochs and pass ckpt_path=last.
    cfg = _compose("train", [*TINY, "trainer.max_epochs=2", "ckpt_path=last"], tmp_path)
    with open_dict(cfg):
        cfg.paths.output_dir = str(run)
    summary = train(cfg)
    out = capsys.readouterr().out
    assert summary["resumed_from"] == str(run / "checkpoints" / "last.ckpt") and summary["global_step"] == 4
    assert f"effgrasp-train: resuming from {run}/checkpoints/last.ckpt (trained 1 epoch, 2 steps)" in out
    assert f"resumed_from                 {run}/checkpoints/last.ckpt" in out


def test_a_network_mismatch_names_the_keys_that_differ(tmp_path) -> None:
    """Walkthrough: resuming with another network said only "another network config than
    model.net", not what the checkpoint has."""
    from effgrasp.cli.config import CONF_DIR
    from effgrasp.cli.resume import _checked_checkpoint

    cfg = _compose("train", ["experiment=quickstart", "model/net=paper"], tmp_path)
    model = hydra.utils.instantiate(cfg.model)
    with pytest.raises(UserError) as info:
        _checked_checkpoint(CONF_DIR.parent / "checkpoints" / "synthetic_small.ckpt", model, "ckpt_path")
    message = str(info.value)
    assert "another network config than model.net (model.net." in message
    assert "model.net.encoder.n_points: checkpoint 512, config 2048" in message
    assert message.count("model.net.") == 3 and "; and 6 more;" in message  # three keys named, then the count
