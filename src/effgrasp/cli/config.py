"""Hydra plumbing shared by the Hydra CLIs: where `conf/` is, resolvers, run-dir helpers."""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import OmegaConf

from ..errors import ConfigError

__all__ = ["CONF_DIR", "conf_dir", "register_resolvers", "find_last_checkpoint"]


def conf_dir() -> Path:
    """The `conf/` folder: `$EFFGRASP_CONF`, else the repository's (editable install)."""
    env = os.environ.get("EFFGRASP_CONF")
    if env:
        return Path(env).resolve()
    return Path(__file__).resolve().parents[3] / "conf"


CONF_DIR = conf_dir()


def _state_dim(rotation: str) -> int:
    if rotation not in ("state", "object"):
        raise ConfigError(f"data.rotation must be 'state' or 'object', got {rotation!r}")
    return 33 if rotation == "state" else 27


def register_resolvers() -> None:
    """`${state_dim:${data.rotation}}` -> 33 or 27 (idempotent)."""
    if not OmegaConf.has_resolver("state_dim"):
        OmegaConf.register_new_resolver("state_dim", _state_dim)


register_resolvers()


def find_last_checkpoint(log_dir: str | Path, task_name: str) -> Path:
    """The newest `last.ckpt` under `log_dir/task_name` (runs and multiruns).

    Raises:
        FileNotFoundError: none exists (the message says where it looked).
    """
    base = Path(log_dir) / task_name
    found = sorted(base.glob("**/last.ckpt"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise FileNotFoundError(f"ckpt_path=last: no last.ckpt under {base}; train first or give a path")
    return found[-1]
