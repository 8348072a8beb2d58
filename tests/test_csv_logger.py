"""The CSV logger keeps a resumed run's rows."""

from __future__ import annotations

import csv

from lightning.pytorch.loggers import CSVLogger

from effgrasp.modules.csv_logger import ResumableCSVLogger


def _rows(path) -> list[dict]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def test_a_run_resumed_in_its_directory_keeps_the_rows_logged_before(tmp_path) -> None:
    """Found by the training walkthrough: with `version: ""` Lightning's CSVLogger deleted
    metrics.csv when a run resumed in its own directory (ckpt_path=last hydra.run.dir=...)."""
    first = ResumableCSVLogger(tmp_path, name="csv", version="")
    first.log_metrics({"train/loss": 2.0}, step=0)
    first.log_metrics({"train/loss": 1.5, "val/loss": 1.7}, step=1)
    first.save()
    resumed = ResumableCSVLogger(tmp_path, name="csv", version="")
    resumed.log_metrics({"train/loss": 1.2}, step=2)
    resumed.save()
    resumed.log_metrics({"train/loss": 1.0, "val/suc6": 40.0}, step=3)  # a key the file has not seen
    resumed.save()
    rows = _rows(tmp_path / "csv" / "metrics.csv")
    assert [r["step"] for r in rows] == ["0", "1", "2", "3"]
    assert [r["train/loss"] for r in rows] == ["2.0", "1.5", "1.2", "1.0"]
    assert rows[1]["val/loss"] == "1.7" and rows[3]["val/suc6"] == "40.0" and rows[0]["val/suc6"] == ""


def test_lightnings_own_logger_loses_them_which_is_why() -> None:
    """The reason for the class: the stock logger's writer deletes the file (if a Lightning
    release stops doing so, this fails and the class can go)."""
    import tempfile

    with tempfile.TemporaryDirectory() as root:
        first = CSVLogger(root, name="csv", version="")
        first.log_metrics({"train/loss": 2.0}, step=0)
        first.save()
        again = CSVLogger(root, name="csv", version="")
        again.log_metrics({"train/loss": 1.2}, step=1)
        again.save()
        assert [r["step"] for r in _rows(f"{root}/csv/metrics.csv")] == ["1"]
