"""`ResumableCSVLogger`: Lightning's CSV logger, without deleting a resumed run's rows.

Lightning's writer removes an existing ``metrics.csv`` when it opens a log directory that
is not empty ("Previous log files in this directory will be deleted"), so resuming a run
in its own directory (`effgrasp-train ckpt_path=last hydra.run.dir=...`) threw away every
row logged before the interruption. This writer reads the file's header instead and
appends below it; rows the old run logged after its last checkpoint stay, and the
resumed run logs those steps again (as TensorBoard's event files have them twice).
"""

from __future__ import annotations

import csv

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter

__all__ = ["ResumableCSVLogger"]


class _KeepingWriter(ExperimentWriter):
    """An ExperimentWriter that continues an existing metrics.csv rather than deleting it."""

    def _check_log_dir_exists(self) -> None:
        if self._fs.isfile(self.metrics_file_path):
            with self._fs.open(self.metrics_file_path, "r", newline="") as file:
                # The writer appends rows with these columns and rewrites the file (old rows
                # included) when a new key appears: it must know the old header.
                self.metrics_keys = sorted(next(csv.reader(file), []))


class ResumableCSVLogger(CSVLogger):
    """`lightning.pytorch.loggers.CSVLogger` whose writer keeps an existing metrics.csv."""

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        """The writer, created on first use (as CSVLogger's)."""
        if self._experiment is not None:
            return self._experiment
        self._fs.makedirs(self.root_dir, exist_ok=True)
        self._experiment = _KeepingWriter(log_dir=self.log_dir)
        return self._experiment
