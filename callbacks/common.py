"""Shared helpers of the evaluation callbacks: scheduling, failure isolation, object cache."""

from __future__ import annotations

import functools
import traceback
from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_warn

__all__ = ["due", "guarded", "run_dir"]


def due(trainer: L.Trainer, every_n_epochs: int) -> bool:
    """Whether an every-N-epochs evaluation runs at the end of this validation.

    Runs on epochs N, 2N, ... (1-based) and on the last epoch, never in the sanity check.
    """
    if trainer.sanity_checking or every_n_epochs <= 0:
        return False
    epoch = trainer.current_epoch + 1
    last = trainer.max_epochs is not None and trainer.max_epochs > 0 and epoch >= trainer.max_epochs
    return epoch % every_n_epochs == 0 or last


def run_dir(trainer: L.Trainer) -> Path:
    """Where a callback writes: the trainer's default_root_dir (the Hydra run dir)."""
    return Path(trainer.default_root_dir)


def guarded(name: str):
    """Decorator: an exception in an evaluation hook is logged and training goes on."""

    def wrap(fn):
        @functools.wraps(fn)
        def inner(self, trainer, pl_module, *args, **kwargs):
            try:
                return fn(self, trainer, pl_module, *args, **kwargs)
            except Exception as exc:  # evaluation must never end a training run
                rank_zero_warn(f"{name} failed at epoch {trainer.current_epoch}: {exc!r}; training continues.\n"
                               f"{traceback.format_exc(limit=3)}")
                self.failures = getattr(self, "failures", 0) + 1
                if pl_module._current_fx_name is not None:
                    pl_module.log(f"val/{name}_failed", 1.0)
                return None

        return inner

    return wrap
