"""Hydra plumbing shared by the Hydra CLIs: where `conf/` is, resolvers, run-dir helpers."""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import OmegaConf

from ..errors import ConfigError

__all__ = ["CONF_DIR", "conf_dir", "find_last_checkpoint", "project_fallback", "register_resolvers", "run_identity"]


def conf_dir() -> Path:
    """The `conf/` folder: `$EFFGRASP_CONF`, else the repository's (editable install)."""
    env = os.environ.get("EFFGRASP_CONF")
    if env:
        return Path(env).resolve()
    return Path(__file__).resolve().parents[3] / "conf"


CONF_DIR = conf_dir()


def project_fallback(path: Path, base: Path | None = None) -> Path:
    """A relative `path` (under `base`, default the current folder) or, where nothing is
    there, the project's file of that name: the configs' defaults such as
    `checkpoints/synthetic_small.ckpt` are relative to the project, and a command run
    from another folder should still find them.

    Returns:
        The path to use (unchanged when absolute, present, or absent from the project too).
    """
    here = path if base is None or path.is_absolute() else base / path
    shipped = CONF_DIR.parent / path
    if not path.is_absolute() and not here.exists() and shipped.is_file():
        return shipped
    return here


def _state_dim(rotation: str) -> int:
    if rotation not in ("state", "object"):
        raise ConfigError(f"data.rotation must be 'state' or 'object', got {rotation!r}")
    return 33 if rotation == "state" else 27


def _launch_dir() -> str:
    """The directory effgrasp-* was started in.

    Hydra's `${hydra:runtime.cwd}` says the same, but only once a job runs: a multirun
    resolves `hydra.sweep.dir` before that, where the interpolation fails.
    """
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():  # a job with hydra.job.chdir=true has moved since
        return str(HydraConfig.get().runtime.cwd)
    return os.getcwd()


def register_resolvers() -> None:
    """`${state_dim:${data.rotation}}` -> 33 or 27, `${launch_dir:}` -> where the command
    was started (idempotent)."""
    if not OmegaConf.has_resolver("state_dim"):
        OmegaConf.register_new_resolver("state_dim", _state_dim)
    if not OmegaConf.has_resolver("launch_dir"):
        OmegaConf.register_new_resolver("launch_dir", _launch_dir)


register_resolvers()


#: Overrides that do not tell runs apart when `ckpt_path=last` looks for a sweep job's
#: own run: where to write and how long to train (raised to train further).
_RESUME_NEUTRAL = ("ckpt_path", "hydra.", "hydra/", "paths.", "trainer.max_epochs", "trainer.max_steps")


def run_identity(overrides: list[str]) -> tuple[str, ...]:
    """The overrides of a run that say which run it is (sorted), for matching a sweep job
    to its earlier run; `+key=v` and `key=v` count alike."""
    kept = (o.lstrip("+~") for o in overrides)
    return tuple(sorted(o for o in kept if not o.startswith(_RESUME_NEUTRAL)))


def find_last_checkpoint(log_dir: str | Path, task_name: str, overrides: list[str] | None = None) -> Path:
    """The newest `last.ckpt` under `log_dir/task_name` (runs and multiruns).

    Args:
        log_dir, task_name: where the task's runs are.
        overrides: a sweep job's command-line overrides. Then only runs made with the same
            overrides (`run_identity`: paths, `ckpt_path` and the trainer's max epochs or
            steps aside) count, so each job resumes its own run, not the newest of another.

    Raises:
        FileNotFoundError: none exists (the message says where it looked).
    """
    base = Path(log_dir) / task_name
    found = sorted(base.glob("**/last.ckpt"), key=lambda p: p.stat().st_mtime)
    if overrides is not None:
        want = run_identity(overrides)

        def same_run(ckpt: Path) -> bool:
            saved = ckpt.parent.parent / ".hydra" / "overrides.yaml"  # <run>/checkpoints/last.ckpt
            return saved.is_file() and run_identity([str(o) for o in OmegaConf.load(saved)]) == want

        found = [p for p in found if same_run(p)]
        if not found:
            raise FileNotFoundError(f"ckpt_path=last: no last.ckpt under {base} from a run with this job's "
                                    f"overrides ({' '.join(want) or 'none'}); give a path for this job")
    if not found:
        raise FileNotFoundError(f"ckpt_path=last: no last.ckpt under {base}; train first or give a path")
    return found[-1]
