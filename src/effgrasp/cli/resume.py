"""Where `effgrasp-train` starts from: `ckpt_path` (resume) and `init_from` (fine-tune).

`resolve_checkpoint` / `_resume_point` turn `ckpt_path` (a file or "last") into a checked
checkpoint with training left; `initialise_from` copies a compatible checkpoint's weights
into a new run; `_trained_so_far` and `_limit_reached` are the counts both the resume
check and the interrupt message use, so that the advice given is what a resume will do.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from .config import find_last_checkpoint, project_fallback
from .errors import UserError
from .sweep import in_multirun

__all__ = ["initialise_from", "resolve_checkpoint"]


def resolve_checkpoint(cfg: DictConfig, model) -> str | None:
    """`ckpt_path` as a checked path (`_resume_point`), or None when not resuming."""
    point = _resume_point(cfg, model)
    return None if point is None else point[0]


def _resume_point(cfg: DictConfig, model) -> tuple[str, int, int] | None:
    """`ckpt_path` as (path, epochs done, steps done). "last" (`find_last_checkpoint`) is a
    sweep job's own earlier run; a single run's own last.ckpt, else the task's newest, which
    a hydra.run.dir chosen outside logs/<task> refuses (it is another run). The file must be
    an effgrasp checkpoint of this model's kind and network, with training left.

    Raises:
        UserError: with a one-line explanation.
    """
    ckpt = cfg.get("ckpt_path")
    if ckpt in (None, ""):
        return None
    if ckpt == "last":
        ckpt_dir = OmegaConf.select(cfg, "callbacks.model_checkpoint.dirpath", default=None)
        single = {} if in_multirun() else {"run_dir": cfg.paths.output_dir, "ckpt_dir": ckpt_dir and str(ckpt_dir)}
        try:
            ckpt = find_last_checkpoint(cfg.paths.log_dir, cfg.task_name, _job_overrides() if in_multirun() else None,
                                        **single)
        except FileNotFoundError as exc:
            raise UserError(str(exc)) from exc
    path = Path(str(ckpt)).expanduser()
    if not path.is_file():
        raise UserError(f"ckpt_path={path}: no such file (give a last.ckpt from logs/<task>/runs/.../checkpoints, "
                        f"or ckpt_path=last)")
    data = _checked_checkpoint(path, model, "ckpt_path")
    epochs, steps = _check_left_to_train(cfg, path, data)
    return str(path), epochs, steps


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
                        f"({_config_difference(meta.get('net_config'), model.net_config)}; e.g. a different "
                        f"preset or data.rotation); use the config it was trained with")
    return data


def _config_difference(saved, wanted, prefix: str = "model.net.", shown: int = 3) -> str:
    """The first `shown` keys where two nested network configs differ, as
    `model.net.unet.d_model: checkpoint 128, config 256`."""
    def flat(config, keys=()) -> dict:
        if not isinstance(config, dict):
            return {keys: config}
        return {k: v for key, value in config.items() for k, v in flat(value, (*keys, str(key))).items()}

    old, new = flat(saved or {}), flat(wanted or {})
    keys = sorted(set(old) | set(new), key=lambda k: ".".join(k))
    differ = [k for k in keys if old.get(k) != new.get(k)]
    text = "; ".join(f"{prefix}{'.'.join(k)}: checkpoint {old.get(k)!r}, config {new.get(k)!r}" for k in differ[:shown])
    return text + (f"; and {len(differ) - shown} more" if len(differ) > shown else "")


def _trained_so_far(data: dict) -> tuple[int, int]:
    """(epochs, steps) a loaded checkpoint has trained. One written at the end of an epoch
    (every one of ours) was saved before Lightning counted that epoch: its last batch tells."""
    try:
        fit = data["loops"]["fit_loop"]
        epochs = int(fit["epoch_progress"]["current"]["completed"]) + int(
            bool(fit["epoch_loop.batch_progress"]["is_last_batch"]))
    except (KeyError, TypeError):
        epochs = int(data.get("epoch", -1)) + 1
    return epochs, int(data.get("global_step", 0))


def _limit_reached(epochs: int, steps: int, max_epochs, max_steps) -> tuple[str, str] | None:
    """(limit, "N epochs and trainer.max_epochs=M") where nothing is left to train, else None."""
    if max_epochs is not None and 0 < int(max_epochs) <= epochs:
        return "trainer.max_epochs", f"{epochs} epoch{'s' * (epochs != 1)} and trainer.max_epochs={max_epochs}"
    if max_steps is not None and 0 < int(max_steps) <= steps:
        return "trainer.max_steps", f"{steps} step{'s' * (steps != 1)} and trainer.max_steps={max_steps}"
    return None


def _check_left_to_train(cfg: DictConfig, path: Path, data: dict) -> tuple[int, int]:
    """Refuse to resume a run that the trainer's limits say is already finished.

    Lightning would raise deep in `fit` (a checkpoint past `max_epochs`) or train nothing
    and write no checkpoint (one at `max_epochs`), so say which limit to raise instead.

    Returns:
        The epochs and steps the checkpoint has trained.
    """
    trainer = cfg.get("trainer") or {}
    epochs, steps = _trained_so_far(data)
    reached = _limit_reached(epochs, steps, trainer.get("max_epochs"), trainer.get("max_steps"))
    if reached:
        raise UserError(f"ckpt_path={path} has finished {reached[1]}: nothing left to train; "
                        f"raise {reached[0]} to train further")
    return epochs, steps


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
