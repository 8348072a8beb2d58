"""A Hydra callback that ends every multirun with one table across its jobs.

Each job of `effgrasp-train` / `effgrasp-sample` writes a JSON summary into its job
directory; at the end of the sweep this collects them with the job's overrides and
writes `summary.csv` and `summary.md` into the multirun directory (and prints the
Markdown), so a sensitivity study is one command, e.g.

    effgrasp-sample -m guidance.scale=0,10,30,100 object=mug.obj evaluate=true
"""

from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

__all__ = ["FAILURE_FILE", "SweepSummary", "collect_rows", "end_job", "in_multirun", "write_tables"]

SUMMARY_FILES = ("train_summary.json", "grasps.json", "summary.json")
#: What a sweep job that stopped on a user error leaves in its directory: {"error": message}.
FAILURE_FILE = "failed.json"


def in_multirun() -> bool:
    """Whether this process runs a job of a Hydra multirun (`-m`)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def end_job(prog: str, exc: BaseException | str, job_dir: str | Path, bug: bool = False) -> None:
    """End a job on a user error (bad settings or data): one line on stderr, exit 2.

    In a sweep the other jobs still run: the error is printed, recorded in the job's
    `FAILURE_FILE` for the summary table, and the sweep ends once every job has run
    (`SweepSummary`): with status 2, or 1 where a job failed on a bug (`bug`: it raised
    something other than a user error), as a single run's traceback ends.
    """
    from ..atomic import atomic_write_json
    from .errors import fail, one_line, report

    if not in_multirun():
        fail(prog, exc)
    report(prog, exc)
    atomic_write_json(Path(job_dir) / FAILURE_FILE, {"error": one_line(exc), "bug": bool(bug)})


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        elif isinstance(value, (int, float, str, bool)) or value is None:
            out[name] = value
    return out


def collect_rows(sweep_dir: Path) -> list[dict[str, Any]]:
    """One row per job directory under `sweep_dir`: its overrides and summary values."""
    rows = []
    jobs = sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))
    for job in jobs:
        row: dict[str, Any] = {"job": int(job.name)}
        overrides = job / ".hydra" / "overrides.yaml"
        if overrides.is_file():
            for item in OmegaConf.load(overrides):
                key, _, value = str(item).partition("=")
                row[key.lstrip("+~")] = value
        summary = next((job / f for f in SUMMARY_FILES if (job / f).is_file()), None)
        if (job / FAILURE_FILE).is_file():
            row["status"] = "failed: " + json.loads((job / FAILURE_FILE).read_text())["error"]
        elif summary is None:
            row["status"] = "no summary (failed?)"
        else:
            data = json.loads(summary.read_text())
            keep = {k: v for k, v in data.items() if k in ("metrics", "energy", "sim", "ms_per_grasp", "seconds",
                                                            "global_step")}
            row.update(_flatten(keep))
            row["status"] = "ok"
        rows.append(row)
    return rows


def write_tables(rows: list[dict[str, Any]], sweep_dir: Path) -> str:
    """Write summary.csv and summary.md into `sweep_dir`; returns the Markdown."""
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    (sweep_dir / "summary.csv").write_text(buf.getvalue())

    def fmt(v: Any) -> str:
        return f"{v:.4g}" if isinstance(v, float) else ("" if v is None else str(v))

    # The Markdown keeps what tells jobs apart: overrides that vary, and the results.
    shown = [c for c in columns
             if not c.endswith(".median") and (len(rows) < 2 or c in ("job", "status") or "." in c and c.split(".")[0]
                                               in ("metrics", "energy", "sim") or c in ("ms_per_grasp", "seconds")
                                               or len({str(r.get(c)) for r in rows}) > 1)]
    lines = ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in shown) + " |" for r in rows]
    md = "\n".join(lines) + "\n"
    (sweep_dir / "summary.md").write_text(md)
    return md


class SweepSummary(Callback):
    """Hydra callback: `on_multirun_end` writes the cross-job tables, and ends the sweep
    with exit status 2 if a job stopped on a user error (`end_job`)."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if not sweep_dir.is_dir():
            return
        rows = collect_rows(sweep_dir)
        if rows:
            md = write_tables(rows, sweep_dir)
            print(f"\n== sweep summary ({len(rows)} jobs): {sweep_dir / 'summary.md'}\n{md}")
        failed = [r["job"] for r in rows if str(r["status"]).startswith("failed")]
        if failed:
            print(f"{len(failed)} of {len(rows)} jobs failed (jobs {', '.join(map(str, failed))}); "
                  f"their errors are above and in the table", file=sys.stderr, flush=True)
            raise SystemExit(1 if any(_failed_on_a_bug(sweep_dir / str(job)) for job in failed) else 2)


def _failed_on_a_bug(job_dir: Path) -> bool:
    """Whether a failed job raised something other than a user error (`end_job(bug=True)`)."""
    try:
        return bool(json.loads((job_dir / FAILURE_FILE).read_text()).get("bug"))
    except (OSError, ValueError):
        return False
