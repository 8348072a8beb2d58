"""`effgrasp-train`: train a grasp generator from the Hydra config `conf/train.yaml`.

    effgrasp-train experiment=quickstart
    effgrasp-train data=multidex data.root=/data/MultiDex_UR trainer=gpu
    effgrasp-train ckpt_path=last            # resume the newest run of this task
    effgrasp-train -m experiment=synthetic_small,ddpm_baseline   # sweep; hydra/launcher=parallel for joblib

Problems found before training (missing data, unreadable or incompatible checkpoint,
bad option) end the run with one line on stderr and exit status 2.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from ..errors import ConfigError
from .config import CONF_DIR, find_last_checkpoint, project_fallback, register_resolvers
from .errors import USER_ERRORS, UserError, unwrap_instantiation_error
from .sweep import end_job, in_multirun

__all__ = ["main", "train", "resolve_checkpoint"]

register_resolvers()


def resolve_checkpoint(cfg: DictConfig, model) -> str | None:
    """`ckpt_path` as a checked path: "last" finds the newest; a path must be a
    readable effgrasp checkpoint of this model's kind and network, with epochs or steps
    left to train.

    Raises:
        UserError: with a one-line explanation.
    """
    ckpt = cfg.get("ckpt_path")
    if ckpt in (None, ""):
        return None
    if ckpt == "last":
        try:
            # A sweep job resumes the run made with its own overrides, not the newest of all.
            ckpt = find_last_checkpoint(cfg.paths.log_dir, cfg.task_name, _job_overrides() if in_multirun() else None)
        except FileNotFoundError as exc:
            raise UserError(str(exc)) from exc
    path = Path(str(ckpt)).expanduser()
    if not path.is_file():
        raise UserError(f"ckpt_path={path}: no such file (give a last.ckpt from logs/<task>/runs/.../checkpoints, "
                        f"or ckpt_path=last)")
    data = _checked_checkpoint(path, model, "ckpt_path")
    _check_left_to_train(cfg, path, data)
    return str(path)


def _checked_checkpoint(path: Path, model, option: str) -> dict:
    """The checkpoint at `path`, loaded, if it is an effgrasp checkpoint of `model`'s kind
    and network; else a UserError naming `option` (ckpt_path or init_from)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise UserError(f"{option}={path}: not a readable checkpoint ({exc.__class__.__name__})") from exc
    meta = data.get("effgrasp", {}) if isinstance(data, dict) else {}
    if not meta:
        raise UserError(f"{option}={path}: not an effgrasp checkpoint")
    if meta.get("kind") != model.kind:
        raise UserError(f"{option}={path} holds a '{meta.get('kind')}' model but model={model.kind}; "
                        f"use the matching model config (eff_fm for flow, ddpm for ddpm)")
    if meta.get("net_config") != model.net_config:
        raise UserError(f"{option}={path} was trained with another network config than model.net "
                        f"(e.g. a different preset or data.rotation); use the config it was trained with")
    return data


def _check_left_to_train(cfg: DictConfig, path: Path, data: dict) -> None:
    """Refuse to resume a run that the trainer's limits say is already finished.

    Lightning would raise deep in `fit` (a checkpoint past `max_epochs`) or train nothing
    and write no checkpoint (one at `max_epochs`), so say which limit to raise instead.
    """
    trainer = cfg.get("trainer") or {}
    # A checkpoint written at the end of an epoch (every one of ours) was saved before
    # Lightning counted that epoch as completed: its last batch tells.
    try:
        fit = data["loops"]["fit_loop"]
        epochs = int(fit["epoch_progress"]["current"]["completed"]) + int(
            bool(fit["epoch_loop.batch_progress"]["is_last_batch"]))
    except (KeyError, TypeError):
        epochs = int(data.get("epoch", -1)) + 1
    steps = int(data.get("global_step", 0))
    max_epochs, max_steps = trainer.get("max_epochs"), trainer.get("max_steps")
    if max_epochs is not None and 0 < int(max_epochs) <= epochs:
        raise UserError(f"ckpt_path={path} has finished {epochs} epochs and trainer.max_epochs={max_epochs}: "
                        f"nothing left to train; raise trainer.max_epochs to train further")
    if max_steps is not None and 0 < int(max_steps) <= steps:
        raise UserError(f"ckpt_path={path} has finished {steps} steps and trainer.max_steps={max_steps}: "
                        f"nothing left to train; raise trainer.max_steps to train further")


def _job_overrides() -> list[str]:
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task)


def initialise_from(cfg: DictConfig, model) -> str | None:
    """`init_from`: copy a compatible checkpoint's weights into the model (fine-tuning).

    Unlike `ckpt_path` (resume: epoch, optimiser and schedule continue), this starts a new
    run from those weights. A missing `init_from` file is an error, as is another model
    kind or network.
    """
    source = cfg.get("init_from")
    if not source:
        return None
    # A shipped checkpoints/... (experiment=quickstart) is found when run from elsewhere.
    path = project_fallback(Path(str(source)).expanduser(), Path(cfg.paths.root_dir))
    if not path.is_file():
        raise UserError(f"init_from={path}: no such file (give a checkpoint whose weights start the run)")
    state = _checked_checkpoint(path, model, "init_from")["state_dict"]
    weights = {k: v for k, v in state.items() if k.startswith(("net.", "ema."))}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    missing = [k for k in missing if k.startswith("net.")]
    if missing:
        raise UserError(f"init_from={path}: the checkpoint lacks {len(missing)} network tensors (e.g. {missing[0]})")
    if "lower" in state and "upper" in state:  # compared with the data's once setup has them
        model.init_bounds = (state["lower"].detach().cpu(), state["upper"].detach().cpu(), str(path))
    return str(path)


def _check_trainer_limits(cfg: DictConfig) -> None:
    """trainer.max_epochs / max_steps must be whole numbers (or null): Lightning takes
    `max_epochs=abc` and fails with a bare AssertionError inside the fit loop."""
    trainer = cfg.get("trainer") or {}
    for key in ("max_epochs", "max_steps", "check_val_every_n_epoch"):
        value = trainer.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
            raise UserError(f"trainer.{key} must be a whole number, got {value!r}")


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
    out = []
    for name, conf in (cfg.get("callbacks") or {}).items():
        if conf is not None and "_target_" in conf:
            out.append(hydra.utils.instantiate(conf))
    return out


def _loggers(cfg: DictConfig) -> list:
    return [hydra.utils.instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None and "_target_" in c]


def train(cfg: DictConfig) -> dict:
    """Build data, model, callbacks, loggers and trainer from `cfg`, then fit.

    Returns:
        The final metrics (floats) and the paths of the run's outputs.
    """
    import lightning as L

    L.seed_everything(cfg.seed, workers=True)
    try:
        datamodule = hydra.utils.instantiate(cfg.data)
        datamodule.check_files()
        _check_trainer_limits(cfg)
        model = hydra.utils.instantiate(cfg.model)
        _check_guidance(cfg, model)
        ckpt_path = resolve_checkpoint(cfg, model)
        init_path = None if ckpt_path else initialise_from(cfg, model)
        callbacks, loggers = _callbacks(cfg), _loggers(cfg)
        if str(cfg.trainer.get("accelerator")) in ("gpu", "cuda") and not torch.cuda.is_available():
            raise UserError(f"trainer.accelerator={cfg.trainer.accelerator}: torch sees no CUDA GPU here "
                            f"(torch {torch.__version__}, torch.cuda.is_available() is False); use trainer=cpu")
        trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    except Exception as exc:  # config and data problems: one clear line, not a traceback
        raise unwrap_instantiation_error(exc) from exc

    start = time.perf_counter()
    if cfg.get("train", True):
        try:
            trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
        except SystemExit:
            if trainer.interrupted:  # Lightning turns Ctrl-C into sys.exit(1) after its own shutdown
                print(interrupted_message(trainer), file=sys.stderr)
                raise SystemExit(130) from None
            raise
    if cfg.get("test", False):
        trainer.validate(model, datamodule=datamodule)
    out_dir = Path(cfg.paths.output_dir)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.as_tensor(v).numel() == 1}
    ckpt_cb = getattr(trainer, "checkpoint_callback", None)
    summary = {
        "task": cfg.task_name,
        "metrics": metrics,
        "epochs": int(trainer.current_epoch),
        "global_step": int(trainer.global_step),
        "seconds": time.perf_counter() - start,
        "run_dir": str(out_dir),
        "resumed_from": ckpt_path,
        "initialised_from": init_path,
        "last_checkpoint": str(Path(ckpt_cb.dirpath) / "last.ckpt") if ckpt_cb and ckpt_cb.dirpath else None,
        "best_checkpoint": (ckpt_cb.best_model_path or None) if ckpt_cb else None,
        "tensorboard": str(out_dir / "tensorboard") if (out_dir / "tensorboard").exists() else None,
        "rerun": " ".join(str(p) for p in sorted((out_dir / "rerun").glob("*.rrd"))) or None,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _print_summary(summary)
    return summary


def interrupted_message(trainer) -> str:
    """What an interrupted run kept, and how to go on from it."""
    where = f"epoch {trainer.current_epoch}, step {trainer.global_step}"
    ckpt_cb = getattr(trainer, "checkpoint_callback", None)
    last = Path(ckpt_cb.last_model_path) if ckpt_cb is not None and ckpt_cb.last_model_path else None
    if last is None or not last.is_file():
        return (f"effgrasp-train: interrupted at {where}; no checkpoint was written yet, so nothing of this run "
                f"can be resumed")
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
    for key in ("run_dir", "last_checkpoint", "best_checkpoint", "tensorboard", "rerun"):
        if summary.get(key):
            print(f"  {key:<28} {summary[key]}")


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def _hydra_main(cfg: DictConfig) -> float | None:
    try:
        summary = train(cfg)
    except USER_ERRORS as exc:
        end_job("effgrasp-train", exc, cfg.paths.output_dir)
        return None
    metric = cfg.get("optimized_metric")
    return summary["metrics"].get(metric) if metric else None


def main() -> None:
    """Console entry point."""
    _hydra_main()


if __name__ == "__main__":
    sys.exit(main())
