"""effgrasp-train's (and effgrasp-sample's) refusals: settings that trained nothing or
failed inside `fit` are one line before training, a sweep still gets its table, and a
refused run leaves no run directory of its own behind."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import hydra
import lightning as L
import pytest
from test_config import _compose

from effgrasp.cli import config as run_dirs
from effgrasp.cli.errors import UserError
from effgrasp.cli.sweep import collect_rows
from effgrasp.cli.train import _summary, train
from effgrasp.errors import ConfigError

BIN = Path(sys.executable).parent
#: A run of the shipped synthetic data small enough to start in seconds.
TINY = ["experiment=quickstart", "init_from=null", "callbacks=fast", "logger=csv", "data.num_points=128",
        "data.batch_size=4", "data.grasps_per_cloud=1", "++trainer.limit_train_batches=2",
        "++trainer.limit_val_batches=1", "++trainer.num_sanity_val_steps=0", "++trainer.enable_progress_bar=false",
        "++trainer.enable_model_summary=false"]


@pytest.fixture(autouse=True)
def _own_launch_record():
    # note_launch / note_job_start keep what they saw in the module: each test its own.
    saved = dict(run_dirs._launch)
    yield
    run_dirs._launch.clear()
    run_dirs._launch.update(saved)


@pytest.mark.parametrize("override, match", [
    ("trainer.max_epochs=0", r"trainer.max_epochs=0: expected an integer >= 1, or -1"),
    ("++trainer.max_steps=0", r"trainer.max_steps=0: expected an integer >= 1, or -1"),
    ("++trainer.limit_train_batches=0", r"trainer.limit_train_batches=0: expected a number > 0"),
    ("++trainer.limit_train_batches=0.0", r"trainer.limit_train_batches=0.0: expected a number > 0"),
    ("++trainer.limit_train_batches=1.5", r"trainer.limit_train_batches=1.5: expected .* fraction of the epoch up"),
    ("trainer.check_val_every_n_epoch=0", r"trainer.check_val_every_n_epoch=0: expected an integer >= 1"),
    ("model.optimizer.lr=-1", r"^model.optimizer.lr=-1: expected a number > 0$"),
    ("data.num_workers=-1", r"data.num_workers=-1: expected an integer >= 0"),
    ("sampler.nfe=0", r"^sampler.nfe=0: expected an integer >= 1$"),
])
def test_a_setting_that_trains_nothing_or_fails_inside_fit_is_refused_before_training(tmp_path, override,
                                                                                         match) -> None:
    """Walkthrough: max_epochs=0 / limit_train_batches=0 trained nothing and exited 0; lr=-1,
    lr=abc and num_workers=-1 were tracebacks from inside trainer.fit."""
    cfg = _compose("train", [*TINY, override], tmp_path)
    with pytest.raises(UserError, match=match):
        train(cfg)
    assert not Path(cfg.paths.output_dir).exists()  # refused before the trainer wrote anything


@pytest.mark.parametrize("override, match", [
    ("model.optimizer.lr=abc", r"^model.optimizer.lr='abc': expected a number > 0$"),
    ("model.optimizer.lr=0", r"^model.optimizer.lr=0: expected a number > 0$"),
    ("model.optimizer.lr=1e-4", None),
    ("+model.optimizer.betas=[2,0.9]", r"^model.optimizer: Invalid beta parameter at index 0"),
    ("+model.scheduler._target_=torch.optim.lr_scheduler.StepLR", r"^model.scheduler: .*step_size"),
])
def test_the_optimizer_and_scheduler_are_checked_where_a_run_builds_them(tmp_path, override, match) -> None:
    cfg = _compose("train", [override, "+model.scheduler._partial_=true"] if "scheduler" in override else [override],
                   tmp_path)
    model = hydra.utils.instantiate(cfg.model)
    if match is None:
        model.check_optimizer("model.optimizer")
        return
    with pytest.raises(ConfigError, match=match):
        model.check_optimizer("model.optimizer")


def test_the_summary_names_no_checkpoint_that_was_not_written(tmp_path) -> None:
    """A run that trained nothing printed `last_checkpoint .../last.ckpt`, which did not exist."""
    cfg = _compose("train", TINY, tmp_path)
    empty = SimpleNamespace(dirpath=str(tmp_path / "checkpoints"), best_model_path="")
    trainer = SimpleNamespace(callback_metrics={}, checkpoint_callback=empty, current_epoch=0, global_step=0)
    summary = _summary(cfg, trainer, 0.0, None, None, None)
    assert summary["last_checkpoint"] is None and summary["best_checkpoint"] is None
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert _summary(cfg, trainer, 0.0, None, None, None)["last_checkpoint"] == str(tmp_path / "checkpoints/last.ckpt")


def _hydra_made(run_dir: Path, log: str = "t.log") -> None:
    """What Hydra makes for a job before it runs: `.hydra/` and an empty log."""
    (run_dir / ".hydra").mkdir(parents=True, exist_ok=True)
    for name in ("config.yaml", "hydra.yaml", "overrides.yaml"):
        (run_dir / ".hydra" / name).write_text("{}\n")
    (run_dir / log).touch()


def _refused(run_dir: Path, argv: list[str] = ()) -> bool:
    """Whether a job in `run_dir` that is refused at once gets its directory removed."""
    run_dirs.note_launch(list(argv))
    _hydra_made(run_dir)
    run_dirs.note_job_start(run_dir, "t.log")
    (run_dir / "t.log").write_text("[..][INFO] - Seed set to 0\n")
    return run_dirs.remove_refused_run_dir(run_dir, "t.log")


def test_a_refused_run_removes_only_a_run_directory_certainly_its_own(tmp_path) -> None:
    assert _refused(tmp_path / "new") and not (tmp_path / "new").exists()
    # A run directory named on the command line that existed before is the user's, even empty.
    (tmp_path / "mine").mkdir()
    assert not _refused(tmp_path / "mine", [f"hydra.run.dir={tmp_path / 'mine'}"]) and (tmp_path / "mine").is_dir()
    # One that held anything before, or a log with lines of an earlier run, stays.
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "notes.txt").write_text("mine")
    assert not _refused(tmp_path / "run") and (tmp_path / "run" / "notes.txt").is_file()
    _hydra_made(tmp_path / "earlier")
    (tmp_path / "earlier" / "t.log").write_text("an earlier refusal\n")
    assert not _refused(tmp_path / "earlier")
    # Files older than the process: not made by this invocation.
    _hydra_made(tmp_path / "old")
    past = time.time() - 3600
    for p in [*(tmp_path / "old").rglob("*"), tmp_path / "old"]:
        os.utime(p, (past, past))
    run_dirs.note_launch([])
    run_dirs.note_job_start(tmp_path / "old", "t.log")
    assert not run_dirs.remove_refused_run_dir(tmp_path / "old", "t.log") and (tmp_path / "old").is_dir()
    # What the run wrote before it was refused (a checkpoint, grasps) keeps the directory.
    run_dirs.note_launch([])
    _hydra_made(tmp_path / "wrote")
    run_dirs.note_job_start(tmp_path / "wrote", "t.log")
    (tmp_path / "wrote" / "grasps.pt").write_bytes(b"")
    assert not run_dirs.remove_refused_run_dir(tmp_path / "wrote", "t.log")


def test_a_kept_run_directory_has_the_refusal_in_its_log(tmp_path, capsys) -> None:
    run = tmp_path / "mine"
    run.mkdir()
    (run / "notes.txt").write_text("mine")  # a run directory the user pointed at an earlier run
    run_dirs.note_launch([f"hydra.run.dir={run}"])
    _hydra_made(run)
    handler = logging.FileHandler(run / "t.log")
    logging.getLogger().addHandler(handler)
    try:
        run_dirs.note_job_start(run, "t.log")
        with pytest.raises(SystemExit) as stop:
            run_dirs.end_refused_job("effgrasp-train", UserError("model.optimizer.lr=-1: expected a number > 0"), run,
                                     "t.log")
    finally:
        logging.getLogger().removeHandler(handler)
        handler.close()
    assert stop.value.code == 2 and (run / "notes.txt").is_file()
    assert capsys.readouterr().err == "effgrasp-train: error: model.optimizer.lr=-1: expected a number > 0\n"
    assert "effgrasp-train: error: model.optimizer.lr=-1: expected a number > 0" in (run / "t.log").read_text()


def _cli(tool: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    path = os.pathsep.join(p for p in (str(Path(__file__).parent), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": path}
    return subprocess.run([str(BIN / tool), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_a_refused_command_leaves_no_run_directory(tmp_path) -> None:
    """Walkthrough: every refused run left its run directory with `.hydra/` and a log saying
    "Seed set to 0". And `ckpt_path=last` in a hydra.run.dir of the user's resumed the
    newest run of logs/<task>, another run, with exit status 0."""
    other = tmp_path / "logs" / "quickstart" / "runs" / "other" / "checkpoints" / "last.ckpt"
    other.parent.mkdir(parents=True)
    other.write_bytes(b"another run's")
    proc = _cli("effgrasp-train", [*TINY, "ckpt_path=last", f"hydra.run.dir={tmp_path}/custom2"], tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1] == (
        f"effgrasp-train: error: ckpt_path=last: no last.ckpt in this run's directory (looked for "
        f"{tmp_path}/custom2/checkpoints/last.ckpt; a hydra.run.dir outside {tmp_path}/logs/quickstart resumes "
        f"only its own); pass ckpt_path=<file> to resume another run")
    assert not (tmp_path / "custom2").exists() and other.read_bytes() == b"another run's"


def test_a_refused_sample_leaves_no_run_directory(tmp_path, capsys) -> None:
    """Walkthrough: effgrasp-sample left logs/sample/runs/<date>/ too, even with out= given."""
    from effgrasp.cli.sample import _hydra_main

    run = tmp_path / "logs" / "sample" / "runs" / "now"
    cfg = _compose("sample", ["object=/nope.obj", f"out={tmp_path}/g.pt"], tmp_path)
    cfg.paths.output_dir = str(run)
    run_dirs.note_launch([])
    _hydra_made(run, "sample.log")
    with pytest.raises(SystemExit) as stop:
        _hydra_main.__wrapped__(cfg)  # the job Hydra runs, in this process
    assert stop.value.code == 2 and "object=/nope.obj: no such mesh file" in capsys.readouterr().err
    assert not run.exists() and run.parent.is_dir()


class _Boom(L.Callback):
    """A bug in a sweep job: raises as training starts."""

    def on_train_start(self, trainer, pl_module) -> None:
        raise RuntimeError("boom")


def test_a_sweep_with_a_refused_job_and_a_job_that_raised_still_writes_its_table(tmp_path) -> None:
    """Walkthrough: `-m model.optimizer.lr=-1,1e-4` ended the sweep on lr=-1's traceback,
    with no summary.csv / summary.md."""
    proc = _cli("effgrasp-train", ["-m", *TINY, "model.optimizer.lr=-1,1e-4",
                                   "+callbacks.boom._target_=test_train_refusals._Boom"], tmp_path)
    assert proc.returncode == 1, proc.stderr[-2000:]  # a job failed on a bug, not only on a user error
    (sweep,) = (tmp_path / "logs" / "quickstart" / "multiruns").iterdir()
    rows = {r["job"]: r for r in collect_rows(sweep)}
    assert rows[0]["status"] == "failed: model.optimizer.lr=-1: expected a number > 0"
    assert rows[1]["status"] == f"failed: RuntimeError: boom (traceback in {sweep / '1' / 'quickstart.log'})"
    assert (sweep / "summary.csv").is_file() and "failed: RuntimeError: boom" in (sweep / "summary.md").read_text()
    log = (sweep / "1" / "quickstart.log").read_text()
    assert "Traceback (most recent call last)" in log and 'raise RuntimeError("boom")' in log


def test_a_cloud_smaller_than_the_encoder_groups_is_refused_before_training(tmp_path) -> None:
    """Found by the config walkthrough: data.num_points=64 failed inside fit with the
    encoder's traceback (its first level groups 128 points)."""
    cfg = _compose("train", [*TINY, "data.num_points=64"], tmp_path)
    with pytest.raises(UserError, match=r"^data.num_points=64: expected an integer >= 128 "):
        train(cfg)
    assert not Path(cfg.paths.output_dir).exists()  # refused before the loggers wrote anything


def test_the_run_config_is_logged_as_hyperparameters(tmp_path) -> None:
    """Walkthrough: tensorboard/hparams.yaml was {}: no setting of the run reached the loggers."""
    from lightning.pytorch.loggers import CSVLogger

    from effgrasp.cli.train import _log_config

    cfg = _compose("train", TINY, tmp_path)
    logger = CSVLogger(tmp_path, name="csv", version="")
    _log_config([logger], cfg)
    text = (tmp_path / "csv" / "hparams.yaml").read_text()
    assert "guidance:" in text and "num_proposals: 64" in text and "batch_size: 4" in text
    assert "\npaths:" not in text and not text.startswith("paths:")  # the paths group names this machine


def test_files_dated_a_few_ms_before_the_launch_are_still_this_runs(tmp_path) -> None:
    """A CI run failed on it: the kernel dates files by a coarse clock, 2-5 ms behind
    time.time(), so a directory Hydra made just after the launch looked older than it."""
    run_dirs.note_launch([])
    _hydra_made(tmp_path / "new")
    just_before = run_dirs._launch["time"] - 0.01
    for p in [*(tmp_path / "new").rglob("*"), tmp_path / "new"]:
        os.utime(p, (just_before, just_before))
    run_dirs.note_job_start(tmp_path / "new", "t.log")
    assert run_dirs.remove_refused_run_dir(tmp_path / "new", "t.log") and not (tmp_path / "new").exists()
