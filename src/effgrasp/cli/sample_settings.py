"""`effgrasp-sample`'s plain settings and output paths, checked before any work.

A setting read only at the end of a run (eval_engine, rerun_mode, ...) or an output path
that collides with an input must fail here, before the model is loaded and the grasps
sampled: found after the sampling it would cost its time, and the grasp file would
already be replaced.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from ..errors import ConfigError
from .errors import UserError, check_output

__all__ = ["check_settings", "output_paths"]


def _count(cfg: DictConfig, key: str) -> int:
    """`cfg[key]` as an integer >= 1, else a ConfigError naming the setting."""
    from effgrasp.sampling import check_count

    return check_count(key, cfg.get(key))


def _optional_count(cfg: DictConfig, key: str) -> int | None:
    """`cfg[key]` as None or an integer >= 1, else a ConfigError naming the setting."""
    if cfg.get(key) is None:
        return None
    return _count(cfg, key)


def _choice(cfg: DictConfig, key: str, choices: tuple[str, ...]) -> str:
    """`cfg[key]`, one of `choices`, else a ConfigError naming the setting and the choices."""
    value = cfg.get(key)
    if value not in choices:
        raise ConfigError(f"{key} must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


def check_settings(cfg: DictConfig) -> None:
    """Check every plain setting before any work (model load, sampling, simulation).

    The settings read only at the end (eval_engine, rerun_mode, ...) must fail here: found
    after the sampling they cost its time, and the grasp file was already replaced.

    Raises:
        ConfigError: a setting out of its range, naming it and what was expected.
        UserError: device=cuda without a CUDA device.
    """
    from effgrasp.objects.units import SIZE_CHECKS
    from effgrasp.sampling import SAMPLER_METHODS
    from effgrasp.viz.recording import MODES

    for key in ("n", "nfe", "n_surface_points", "rerun_grasps"):
        _count(cfg, key)
    for key in ("object_points", "max_objects", "eval_workers"):
        _optional_count(cfg, key)
    seed = cfg.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"seed must be an integer, got {seed!r}")
    if cfg.get("method") is not None:  # which of them the checkpoint's kind has is checked once it is read
        _choice(cfg, "method", tuple(m for methods in SAMPLER_METHODS.values() for m in methods))
    _choice(cfg, "size_check", SIZE_CHECKS)
    _choice(cfg, "rerun_mode", MODES)
    _choice(cfg, "eval_engine", ("pybullet", "mujoco", "both"))
    if not isinstance(cfg.get("evaluate", False), bool):
        raise ConfigError(f"evaluate must be true or false, got {cfg.get('evaluate')!r}")
    device = str(cfg.device)
    if device != "cpu" and not device.startswith("cuda"):
        raise ConfigError(f"device must be cpu or cuda (cuda:N), got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("device=cuda but no CUDA device is available; use device=cpu")


def output_paths(cfg: DictConfig, inputs: list[str]) -> dict[str, Path | None]:
    """The files this run writes, checked before any work.

    The summary goes to `out` with its suffix replaced by `.json` and, with evaluate=true,
    the metrics by `.metrics.json` (the names effgrasp-sample -m sweeps and the studies
    read): an `out` ending in `.json` would have its grasps overwritten by the summary.

    Args:
        cfg: the sample config (`out`, `rerun`, `evaluate`).
        inputs: files the run reads (checkpoint, meshes, objects file): never written.

    Returns:
        {"out", "summary", "metrics" (None without evaluate), "rerun" (None without rerun)}.

    Raises:
        UserError: a path that is a directory, under a file, an input, one of the other
            outputs, an `out` ending in `.json` or in anything but `.pt`, or a `rerun` not
            ending in `.rrd`.
    """
    out = Path(str(cfg.out)).expanduser()
    if out.suffix.lower() == ".json":
        raise UserError(f"out={out}: a grasp file must not end in .json: the summary is written to out with its "
                        f"suffix replaced by .json ({out.with_suffix('.json').name}), which would overwrite the "
                        f"grasps; use e.g. out={out.with_suffix('.pt')}")
    paths: dict[str, Path | None] = {
        "out": out, "summary": out.with_suffix(".json"),
        "metrics": out.with_suffix(".metrics.json") if cfg.get("evaluate", False) else None,
        "rerun": None if cfg.get("rerun") is None else Path(str(cfg.rerun)).expanduser()}
    labels = {"out": "out=", "summary": f"out={out}: its summary ", "metrics": f"out={out}: its metrics ",
              "rerun": "rerun="}
    for key, path in paths.items():
        if path is None:
            continue
        check_output(path, labels[key], inputs)
    rerun = paths["rerun"]
    if rerun is not None:
        for key, what in (("out", "the grasp file"), ("summary", "the summary"), ("metrics", "the metrics")):
            other = paths[key]
            if other is not None and rerun.absolute() == other.absolute():
                raise UserError(f"rerun={rerun}: is also {what} of out={out}; give the trajectories their own "
                                f"file, e.g. rerun={out.with_suffix('.rrd')}")
    # What is written is a torch file and a rerun recording, whatever the name says: a
    # grasp file named o.stl would pass for a mesh, and `rerun r.txt` plays nothing.
    _check_suffix(out, "out", ".pt", "a grasp file (a torch file)")
    if rerun is not None:
        _check_suffix(rerun, "rerun", ".rrd", "a rerun recording")
    return paths


def _check_suffix(path: Path, option: str, suffix: str, what: str) -> None:
    """`path` ends in `suffix` (any case), else a UserError naming the option and the suffix."""
    if path.suffix.lower() != suffix:
        given = f", not {path.suffix}" if path.suffix else ""
        raise UserError(f"{option}={path}: {what} must end in {suffix}{given}; use e.g. "
                        f"{option}={path.with_suffix(suffix)}")
