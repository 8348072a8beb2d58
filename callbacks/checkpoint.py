"""Checkpointing that can select on the evaluation callbacks' metrics.

`SimulationEvalCallback` logs `val/suc6` only on the epochs it runs (every N, and the
last). Lightning's `ModelCheckpoint(monitor="val/suc6")` raises on every other epoch,
ending the run; this one keeps its best-k on those epochs and still writes `last.ckpt`.

The evaluation callbacks take tens of seconds after an epoch's last batch, before
Lightning writes that epoch's `last.ckpt`; a Ctrl-C (or a cluster's SIGTERM) there lost the
whole epoch. This one writes `last.ckpt` when interrupted in that validation: the training epoch is complete,
so a resumed run starts the next epoch with the weights an uninterrupted run has (the
interrupted evaluation is not repeated). An interrupt inside a training epoch keeps the
previous `last.ckpt`, as resuming mid-epoch would not replay the same batches.
"""

from __future__ import annotations

from typing import Any

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint as _LightningModelCheckpoint
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn
from lightning.pytorch.utilities.exceptions import SIGTERMException

__all__ = ["ModelCheckpoint"]


class ModelCheckpoint(_LightningModelCheckpoint):
    """Lightning's `ModelCheckpoint`, except that an epoch without the monitored metric
    leaves the best-k checkpoints as they are instead of raising (every epoch's `last.ckpt`
    is written as before). A metric that was never logged in the whole run (a typo) is
    reported once training ends."""

    def _save_topk_checkpoint(self, trainer: L.Trainer, monitor_candidates: dict[str, Any]) -> None:
        if self.monitor is not None and self.monitor not in monitor_candidates:
            return  # not an evaluation epoch: nothing to rank
        super()._save_topk_checkpoint(trainer, monitor_candidates)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_train_end(trainer, pl_module)
        if self.monitor is not None and self.save_top_k != 0 and not self.best_model_path:
            rank_zero_warn(f"ModelCheckpoint(monitor={self.monitor!r}): the metric was never logged, so no best "
                           f"checkpoint was kept (only last.ckpt); metrics logged: "
                           f"{sorted(trainer.callback_metrics)}")

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        super().on_exception(trainer, pl_module, exception)
        if not isinstance(exception, (KeyboardInterrupt, SIGTERMException)) or not self.save_last or not self.dirpath:
            return
        epoch_done = trainer.fit_loop.epoch_loop.batch_progress.is_last_batch
        if (trainer.state.fn == "fit" and trainer.validating and not trainer.sanity_checking and epoch_done
                and trainer.global_step != self._last_global_step_saved):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))
            rank_zero_info(f"ModelCheckpoint: interrupted in the validation after epoch {trainer.current_epoch}: "
                           f"wrote {self.last_model_path} (step {trainer.global_step})")
