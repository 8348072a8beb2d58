"""`effgrasp-train`: train a grasp generator from the Hydra config `conf/train.yaml`.

    effgrasp-train experiment=quickstart
    effgrasp-train data=multidex data.root=/data/MultiDex_UR trainer=gpu
    effgrasp-train ckpt_path=last            # resume the newest run of this task
    effgrasp-train ckpt_path=last hydra.run.dir=runs/a   # resume runs/a's own checkpoint
    effgrasp-train -m experiment=synthetic_small,ddpm_baseline   # sweep; hydra/launcher=parallel for joblib

Problems found before training (missing data, unreadable or incompatible checkpoint,
bad option) end the run with one line on stderr and exit status 2, removing the run
directory Hydra made for it where it holds nothing else. In a sweep every job runs: a
refused one, or one that raised, is a `failed:` row of the sweep's summary table.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from ..errors import ConfigError
from .config import CONF_DIR, end_failed_sweep_job, end_refused_job, note_job_start, note_launch, register_resolvers
from .errors import USER_ERRORS, UserError, unwrap_instantiation_error
from .resume import (_check_left_to_train, _limit_reached, _resume_point, _trained_so_far, initialise_from,
                     resolve_checkpoint)
from .sweep import in_multirun

__all__ = ["main", "train", "resolve_checkpoint"]

register_resolvers()


def _whole(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


#: Settings Lightning or the DataLoader take and then fail on deep inside `fit`
#: (`max_epochs=abc`: a bare AssertionError; `data.num_workers=-1`: a DataLoader
#: traceback) or train nothing with, ending with status 0 (`max_epochs=0`,
#: `limit_train_batches=0`): (kind, whether a value is fine, what is expected).
_LIMITS = {
    "trainer.max_epochs": (int, lambda v: v == -1 or v >= 1, "an integer >= 1, or -1 (no limit)"),
    "trainer.max_steps": (int, lambda v: v == -1 or v >= 1, "an integer >= 1, or -1 (no limit)"),
    "trainer.check_val_every_n_epoch": (int, lambda v: v >= 1, "an integer >= 1, or null"),
    "trainer.limit_train_batches": (float, lambda v: v > 0 and (_whole(v) or v <= 1),
                                    "a number > 0 (a whole number of batches, or a fraction of the epoch up to 1.0)"),
    # The module checks its `nfe` too, but knows it by that bare name only.
    "sampler.nfe": (int, lambda v: v >= 1, "an integer >= 1"),
}


def _check_trainer_limits(cfg: DictConfig) -> None:
    """Refuse, before anything is built, a `_LIMITS` setting out of its range."""
    for key, (kind, fine, expected) in _LIMITS.items():
        value = OmegaConf.select(cfg, key, default=None)
        if value is None:
            continue
        if not (_whole(value) or kind is float and isinstance(value, float)):
            raise UserError(f"{key} must be {'a whole number' if kind is int else 'a number'}, got {value!r}")
        if not fine(value):
            raise UserError(f"{key}={value!r}: expected {expected}")


def _check_guidance(cfg: DictConfig, model) -> None:
    """Refuse, before training, a guidance the model's evaluation sampler cannot use: a
    DDPM follows gradients (DGA), it has no velocity for the energy field to steer. The
    check is `effgrasp.flow.check_ddpm_guidance`, the one effgrasp-sample and the DDPM
    sampler make."""
    from effgrasp.flow import check_ddpm_guidance

    sampling = (cfg.get("callbacks") or {}).get("guided_sampling")
    target = str(((sampling or {}).get("guidance") or {}).get("_target_", ""))
    if getattr(model, "kind", None) != "ddpm" or not target:
        return
    try:
        guidance_class = hydra.utils.get_class(target)
    except Exception:  # an unknown _target_: building the callback reports it
        return
    try:
        check_ddpm_guidance(guidance_class, subject="model=ddpm")
    except ConfigError as exc:
        raise UserError(str(exc)) from exc


def _callbacks(cfg: DictConfig) -> list:
    return [hydra.utils.instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None and "_target_" in c]


def _loggers(cfg: DictConfig) -> list:
    return [hydra.utils.instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None and "_target_" in c]


def train(cfg: DictConfig) -> dict:
    """Build data, model, callbacks, loggers and trainer from `cfg`, then fit. Settings are
    checked before callbacks and loggers are built, so that a refusal leaves nothing behind.

    Returns:
        The final metrics (floats) and the paths of the run's outputs.
    """
    import lightning as L

    L.seed_everything(cfg.seed, workers=True)
    try:
        _check_trainer_limits(cfg)
        datamodule = hydra.utils.instantiate(cfg.data)
        datamodule.check_files()
        model = hydra.utils.instantiate(cfg.model)
        model.check_optimizer("model.optimizer")
        model.check_cloud_size(datamodule.num_points)
        _check_guidance(cfg, model)
        if str(cfg.trainer.get("accelerator")) in ("gpu", "cuda") and not torch.cuda.is_available():
            raise UserError(f"trainer.accelerator={cfg.trainer.accelerator}: torch sees no CUDA GPU here "
                            f"(torch {torch.__version__}, torch.cuda.is_available() is False); use trainer=cpu")
        resume = _resume_point(cfg, model)
        ckpt_path = resume[0] if resume else None
        init_path = None if ckpt_path else initialise_from(cfg, model)
        callbacks, loggers = _callbacks(cfg), _loggers(cfg)
        trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    except Exception as exc:  # config and data problems: one clear line, not a traceback
        raise unwrap_instantiation_error(exc) from exc

    _log_config(loggers, cfg)
    if resume:
        print(f"effgrasp-train: resuming from {resume[0]} (trained {resume[1]} epoch{'s' * (resume[1] != 1)}, "
              f"{resume[2]} steps)", flush=True)
    start = time.perf_counter()
    finished = None  # (epochs, steps) of a run interrupted once training had finished
    if cfg.get("train", True):
        try:
            trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
        except SystemExit:
            if not trainer.interrupted:
                raise
            # Lightning ends Ctrl-C (and SIGTERM) in a SystemExit after its own shutdown.
            print(interrupted_message(trainer), file=sys.stderr, flush=True)
            finished = _finished_training(trainer)
            if finished is None:
                raise SystemExit(130) from None
    if cfg.get("test", False) and finished is None:
        trainer.validate(model, datamodule=datamodule)
    summary = _summary(cfg, trainer, time.perf_counter() - start, ckpt_path, init_path, finished)
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _print_summary(summary)
    if finished is not None:
        raise SystemExit(130)
    return summary


def _log_config(loggers: list, cfg: DictConfig) -> None:
    """The run's resolved config as the loggers' hyperparameters (TensorBoard's HPARAMS tab,
    the CSV logger's hparams.yaml): the module keeps its own out of them (`logger=False`),
    and they were empty. The `paths` group is left out: it names this machine, not the experiment."""
    if not loggers:
        return
    config = OmegaConf.to_container(cfg, resolve=True)
    config.pop("paths", None)
    for logger in loggers:
        logger.log_hyperparams(config)


def _summary(cfg: DictConfig, trainer, seconds: float, ckpt_path: str | None, init_path: str | None,
             finished: tuple[int, int] | None) -> dict:
    """The run's train_summary.json: metrics, counts and the outputs that exist."""
    out_dir = Path(cfg.paths.output_dir)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.as_tensor(v).numel() == 1}
    ckpt_cb = getattr(trainer, "checkpoint_callback", None)
    # Only files that are there: a run that trained nothing named a last.ckpt it never wrote.
    last = Path(ckpt_cb.dirpath) / "last.ckpt" if ckpt_cb and ckpt_cb.dirpath else None
    best = Path(ckpt_cb.best_model_path) if ckpt_cb and ckpt_cb.best_model_path else None
    epochs, steps = finished or (int(trainer.current_epoch), int(trainer.global_step))
    return {
        "task": cfg.task_name,
        "metrics": metrics,
        "epochs": epochs,
        "global_step": steps,
        "seconds": seconds,
        "run_dir": str(out_dir),
        "resumed_from": ckpt_path,
        "initialised_from": init_path,
        "last_checkpoint": str(last) if last is not None and last.is_file() else None,
        "best_checkpoint": str(best) if best is not None and best.is_file() else None,
        "tensorboard": str(out_dir / "tensorboard") if (out_dir / "tensorboard").exists() else None,
        "rerun": " ".join(str(p) for p in sorted((out_dir / "rerun").glob("*.rrd"))) or None,
        **({"interrupted": "in the final validation, after training had finished"} if finished else {}),
    }


def _finished_training(trainer) -> tuple[int, int] | None:
    """(epochs, steps) of an interrupted run's last.ckpt where it has nothing left to train
    (Ctrl-C or SIGTERM in the last validation), else None: `_check_left_to_train`'s count,
    so that what is said of it is what a resume does."""
    ckpt_cb = getattr(trainer, "checkpoint_callback", None)
    last = Path(ckpt_cb.last_model_path) if ckpt_cb is not None and ckpt_cb.last_model_path else None
    if last is None or not last.is_file():
        return None
    try:
        epochs, steps = _trained_so_far(torch.load(last, map_location="cpu", weights_only=False))
    except Exception:  # noqa: BLE001 - a checkpoint cut off by the interrupt: not finished
        return None
    return (epochs, steps) if _limit_reached(epochs, steps, trainer.max_epochs, trainer.max_steps) else None


def interrupted_message(trainer) -> str:
    """What an interrupted run kept, and how to go on from it."""
    where = f"epoch {trainer.current_epoch}, step {trainer.global_step}"
    ckpt_cb = getattr(trainer, "checkpoint_callback", None)
    last = Path(ckpt_cb.last_model_path) if ckpt_cb is not None and ckpt_cb.last_model_path else None
    if last is None or not last.is_file():
        return (f"effgrasp-train: interrupted at {where}; no checkpoint was written yet, so nothing of this run "
                f"can be resumed")
    finished = _finished_training(trainer)
    if finished is not None:
        limit = _limit_reached(*finished, trainer.max_epochs, trainer.max_steps)
        return (f"effgrasp-train: interrupted at {where}, after training had finished ({limit[1]}): {last} is "
                f"complete, only the final validation was cut (its metrics may be missing); the summary is "
                f"written; to train further, raise {limit[0]} and pass ckpt_path=last")
    saved = getattr(ckpt_cb, "_last_global_step_saved", None)
    n = trainer.global_step - saved if saved is not None else 0
    lost = f" (step {saved}: the {n} step{'s' if n != 1 else ''} since {'are' if n != 1 else 'is'} not in it)" if n else ""
    return (f"effgrasp-train: interrupted at {where}; the run keeps {last}{lost}; "
            f"the same command with ckpt_path=last goes on from there")


def _variant_table(metrics: dict) -> list[str]:
    """Vanilla vs guided sampling results of the last evaluation, as table lines."""
    variants = sorted({k.split("/")[1] for k in metrics if k.count("/") == 2 and k.startswith("val/")
                       and k.endswith(("/suc6", "/ms_per_grasp"))}, key=lambda v: (v != "vanilla", v))
    if not variants:
        return []
    cols = [("suc6", "Suc.6 %", "{:8.1f}"), ("suc1", "Suc.1 %", "{:8.1f}"), ("pen_mm", "Pen mm", "{:8.2f}"),
            ("div", "Div rad", "{:8.3f}"), ("ms_per_grasp", "ms/grasp", "{:9.1f}"), ("total", "energy", "{:8.3f}")]
    # With engine=both: each engine's Suc.6 side by side (the unprefixed one is pybullet's),
    # their agreement, and the strict valid rate (Suc.6 and Pen < 5 mm).
    optional = [("suc6_mujoco", "MJ Suc.6", "{:8.1f}"), ("agreement", "agree %", "{:8.1f}"),
                ("valid", "valid %", "{:8.1f}")]
    cols += [c for c in optional if any(f"val/{v}/{c[0]}" in metrics for v in variants)]
    lines = ["  " + f"{'sampling':<10}" + "".join(f"{h:>9}" for _, h, _ in cols)]
    for v in variants:
        cells = []
        for key, _, fmt in cols:
            value = metrics.get(f"val/{v}/{key}")
            cells.append(f"{'-':>9}" if value is None else fmt.format(value).rjust(9))
        lines.append("  " + f"{v:<10}" + "".join(cells))
    return lines


def _print_summary(summary: dict) -> None:
    print(f"\n== effgrasp-train: {summary['task']} — {summary['epochs']} epochs, {summary['global_step']} steps, "
          f"{summary['seconds']:.0f} s")
    table = _variant_table(summary["metrics"])
    if table:
        print("\n".join(table))
    for key, value in sorted(summary["metrics"].items()):
        if not table or key.count("/") < 2:
            print(f"  {key:<28} {value:10.4f}")
    for key in ("run_dir", "resumed_from", "initialised_from", "last_checkpoint", "best_checkpoint", "tensorboard",
                "rerun", "interrupted"):
        if summary.get(key):
            print(f"  {key:<28} {summary[key]}")


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def _hydra_main(cfg: DictConfig) -> float | None:
    log_name = f"{cfg.task_name}.log"  # conf/hydra/default.yaml: ${hydra.runtime.output_dir}/${task_name}.log
    note_job_start(cfg.paths.output_dir, log_name)
    try:
        summary = train(cfg)
    except USER_ERRORS as exc:
        end_refused_job("effgrasp-train", exc, cfg.paths.output_dir, log_name)
        return None
    except Exception as exc:
        if not in_multirun():
            raise
        end_failed_sweep_job("effgrasp-train", exc, cfg.paths.output_dir, log_name)  # the sweep goes on
        return None
    metric = cfg.get("optimized_metric")
    return summary["metrics"].get(metric) if metric else None


def main() -> None:
    """Console entry point."""
    note_launch(sys.argv[1:])
    _hydra_main()


if __name__ == "__main__":
    sys.exit(main())
