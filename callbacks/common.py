"""Shared helpers of the evaluation callbacks: scheduling, failure isolation, and the one
object through which they pass results.

The three evaluation callbacks read each other's results through `EvalResults`
(`shared_results(trainer)`, one per trainer), never by importing each other, so the
imports point one way only: every callback module imports `common`, none imports another
callback module. Within an epoch the data flows
GuidedSamplingCallback -> SimulationEvalCallback -> RerunTrajectoryCallback.

The callbacks check their settings when they are built (and, where the data or model
tells, in `setup`), raising `ConfigError` with one line naming the config key
(`setting_error`, the DataModules' message form): an evaluation runs epochs into
training and its failures are only warned about (`guarded`), so a typo found there
cost the run's first N epochs.
"""

from __future__ import annotations

import functools
import logging
import traceback
import weakref
from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_only, rank_zero_warn

# One message form for every key (`key=value: expected ...`), the DataModules' too.
from data_modules.settings import check_choice, check_int, setting_error

__all__ = ["VARIANTS", "EvalResults", "announce", "check_choice", "check_int", "due", "guarded", "run_dir",
           "setting_error", "shared_results"]

_log = logging.getLogger("callbacks")

#: The sampled variants: without guidance, and with the configured one.
VARIANTS = ("vanilla", "guided")


@rank_zero_only
def announce(message: str) -> None:
    """Say what an evaluation is doing, once (rank zero), through the logging tree: Hydra's
    handler prints it and writes it to the run's log. (Lightning's `rank_zero_info` is also
    echoed by Lightning's own console handler, so under Hydra every line came twice.)"""
    _log.info(message)


class EvalResults:
    """What the evaluation callbacks of one trainer share.

    Attributes:
        samples: written by GuidedSamplingCallback at the end of a validation epoch:
            {"epoch", "objects", "files" {variant: grasp file}, "trajectories", "sampler",
            "hand", "energy"}, or None.
        simulations: written by SimulationEvalCallback: {"epoch", "engine", "metrics"
            {variant: metrics dict}}, or None.
        want_trajectories: set by RerunTrajectoryCallback (at setup) so that the sampler
            keeps the ODE trajectories it records.
        plan: set by GuidedSamplingCallback at setup: what each evaluation will sample
            {"objects": at most this many}, so that the callbacks reading its samples can
            check their settings before training; or None.
    """

    def __init__(self) -> None:
        self.plan: dict | None = None
        self.samples: dict | None = None
        self.simulations: dict | None = None
        self.want_trajectories = False

    def samples_of(self, epoch: int) -> dict | None:
        """The samples of `epoch`, or None if that epoch sampled nothing."""
        return self.samples if self.samples is not None and self.samples["epoch"] == epoch else None

    def simulations_of(self, epoch: int) -> dict | None:
        """The simulation results of `epoch`, or None."""
        return self.simulations if self.simulations is not None and self.simulations["epoch"] == epoch else None


_SHARED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def shared_results(trainer: L.Trainer) -> EvalResults:
    """The `EvalResults` of `trainer` (created on first use; freed with the trainer)."""
    if trainer not in _SHARED:
        _SHARED[trainer] = EvalResults()
    return _SHARED[trainer]


def due(trainer: L.Trainer, every_n_epochs: int) -> bool:
    """Whether an every-N-epochs evaluation runs at the end of this validation.

    Runs on epochs N, 2N, ... (1-based) and on the last epoch, whether `max_epochs` or
    `max_steps` ends the run; never in the sanity check.
    """
    if trainer.sanity_checking or every_n_epochs <= 0:
        return False
    epoch = trainer.current_epoch + 1
    last = trainer.max_epochs is not None and trainer.max_epochs > 0 and epoch >= trainer.max_epochs
    last = last or (trainer.max_steps is not None and trainer.max_steps > 0 and trainer.global_step >= trainer.max_steps)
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
