"""Run a study's cells, resumably, and keep one CSV + JSON table of them.

Each cell runs `effgrasp.cli.sample.sample` (the `effgrasp-sample` job) with the cell's
overrides, into `<logs>/<study>/<cell>-<key>/` (grasps, metrics JSON, summary). Its
record, `cell.json`, is written last and atomically: a cell with a record is finished
and is never recomputed; an interrupted one starts again from scratch. A cell whose
job, as Hydra composes it, is one that already ran under another name (the sensitivity
study's defaults, s = 30 and tau = 0.05 and every weight 0.4; the main study's vanilla
flow row and the ablation's line a) takes that record (`same_run_as`). After every
cell the study's table `<results>/<study>_cells.csv` and `.json` are rewritten from the
records, each row with its command, seed, commit and machine.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import subprocess
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from ..atomic import atomic_write_bytes, atomic_write_json
from ..errors import ConfigError
from .cells import Cell, StudyOptions, cells_of, file_digest

__all__ = ["cell_dir", "load_records", "run_digest", "run_study", "table_records", "write_table", "TABLE_COLUMNS",
           "TABLE_SETTINGS"]

REPO = Path(__file__).resolve().parents[3]

#: Columns of the CSV table, in order (the JSON holds the whole records).
TABLE_COLUMNS = (
    "study", "cell", "label", "model", "params", "n", "objects", "suc6_pybullet", "suc6_mujoco", "suc1_pybullet",
    "suc1_mujoco", "valid_pybullet", "valid_mujoco", "pen_mm", "div", "agreement", "ms_per_grasp", "seconds",
    "seed", "commit", "machine", "command",
)


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _machine() -> str:
    import os

    import torch

    return f"{platform.machine()} {os.cpu_count()} cpu, torch {torch.__version__} ({torch.get_num_threads()} threads)"


def cell_dir(logs: Path, cell: Cell, options: StudyOptions) -> Path:
    """Where a cell's files go: the settings' hash keeps different runs apart. A cell
    finished under its older key (`Cell.legacy_key`, which hashed how the checkpoint
    paths were spelled) is found there, so that logs of earlier releases are not rerun,
    except the real-mesh cells, which sample differently now."""
    study = Path(logs) / cell.study
    here = study / f"{cell.name}-{cell.key(options)}"
    # Not for the real meshes: cells of the older key sampled them in their files' frames,
    # before effgrasp-sample moved each to its centre of mass (346671f), so they must rerun.
    if cell.objects != "real" and not (here / "cell.json").is_file():
        old = study / f"{cell.name}-{cell.legacy_key(options)}"
        if (old / "cell.json").is_file():
            return old
    return here


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from ..cli.config import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name="effgrasp-study"):
        return compose(config_name="sample", overrides=overrides)


def _numbers_as_floats(value: Any) -> Any:
    """`guidance.scale=30` composes an int where the default is 30.0: the same job."""
    if isinstance(value, dict):
        return {k: _numbers_as_floats(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numbers_as_floats(v) for v in value]
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def run_digest(cell: Cell, options: StudyOptions) -> str:
    """A hash of the `effgrasp-sample` job a cell runs, as Hydra composes it (`out=`
    aside), with the checkpoint's content: cells that set a parameter to its default
    (`guidance.scale=30` and `guidance.tau=0.05` in the sensitivity study) run the very
    same job, and share one run."""
    import hashlib

    from omegaconf import OmegaConf

    # unresolved: `out` and the run directory interpolate Hydra's runtime, which a compose lacks
    cfg = OmegaConf.to_container(_compose(cell.sample_overrides(options)), resolve=False)
    cfg.pop("out", None)
    cfg.pop("hydra", None)
    cfg.pop("ckpt_path", None)  # the weights' digest below: not how the path is spelled
    blob = json.dumps({"job": _numbers_as_floats(cfg), "weights": file_digest(options.checkpoint(cell.model)),
                       "objects": cell.objects}, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


def _finished_runs(logs: Path, options: StudyOptions) -> dict[str, Cell]:
    """{run digest: cell} of every finished cell of every study under `options` (one
    compose per finished cell, ~0.2 s each)."""
    from .cells import STUDIES

    out: dict[str, Cell] = {}
    for study in STUDIES:
        for cell in cells_of(study):
            if (cell_dir(logs, cell, options) / "cell.json").is_file():
                out.setdefault(run_digest(cell, options), cell)
    return out


def _reused(cell: Cell, options: StudyOptions, source: dict) -> dict:
    """`source`'s record (a finished cell that ran the same job) under `cell`'s name."""
    return {**source, "study": cell.study, "cell": cell.name, "label": cell.label, "model": cell.model,
            "params": cell.params, "overrides": list(cell.overrides), "key": cell.key(options),
            "same_run_as": source.get("same_run_as") or f"{source['study']}/{source['cell']}"}


def _row(record: dict) -> dict[str, Any]:
    sim = record.get("sim", {})
    row = {"study": record["study"], "cell": record["cell"], "label": record["label"], "model": record["model"],
           "params": json.dumps(record.get("params", {}), sort_keys=True), "n": sim.get("n"),
           "objects": record.get("objects"), "pen_mm": sim.get("pen_mm"), "div": sim.get("div"),
           "agreement": sim.get("agreement"), "ms_per_grasp": record.get("ms_per_grasp"),
           "seconds": record.get("seconds"), "seed": record["options"]["seed"], "commit": record["commit"],
           "machine": record["machine"], "command": record["command"]}
    for metric in ("suc6", "suc1", "valid"):
        for engine in ("pybullet", "mujoco"):
            value = sim.get(f"{metric}_{engine}")
            if value is None and sim.get("engine") == engine:
                value = sim.get(metric)
            row[f"{metric}_{engine}"] = value
    return row


def load_records(logs: Path, study: str, options: StudyOptions) -> list[dict]:
    """The finished cells of `study` under the current options, in the study's order."""
    out = []
    for cell in cells_of(study):
        path = cell_dir(logs, cell, options) / "cell.json"
        if path.is_file():
            out.append(json.loads(path.read_text()))
    return out


#: The settings that make a study's table; a table of other settings is another table.
TABLE_SETTINGS = ("split", "objects", "grasps", "nfe", "seed", "engine")


def table_records(results: Path, study: str, records: list[dict]) -> list[dict]:
    """`records` (the finished cells under --logs) with the rows of the table already in
    `results` that they lack, at the same settings, in the study's order: a run of one
    cell (`--only`), or from a fresh clone whose logs hold none of the published cells,
    replaces that cell's row, not the table."""
    table = Path(results) / f"{study}_cells.json"
    try:
        old = json.loads(table.read_text()) if table.is_file() else []
    except ValueError:
        old = []
    if not isinstance(old, list) or not records:
        return records
    mine = records[0].get("options", {})
    have = {r["cell"] for r in records}
    kept = [r for r in old if isinstance(r, dict) and r.get("cell") not in have
            and all((r.get("options") or {}).get(k) == mine.get(k) for k in TABLE_SETTINGS)]
    order = {c.name: i for i, c in enumerate(cells_of(study))}
    return sorted(records + kept, key=lambda r: order.get(r["cell"], len(order)))


def write_table(results: Path, study: str, records: list[dict]) -> tuple[Path, Path]:
    """`<results>/<study>_cells.csv` and `.json` from the records (atomic)."""
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(TABLE_COLUMNS))
    writer.writeheader()
    for record in records:
        writer.writerow(_row(record))
    csv_path, json_path = results / f"{study}_cells.csv", results / f"{study}_cells.json"
    atomic_write_bytes(csv_path, buf.getvalue().encode())
    atomic_write_json(json_path, records)
    return csv_path, json_path


def _run_cell(cell: Cell, options: StudyOptions, directory: Path) -> dict:
    from ..cli.sample import sample

    directory.mkdir(parents=True, exist_ok=True)
    overrides = cell.sample_overrides(options) + [f"out={directory / 'grasps.pt'}"]
    cfg = _compose(overrides)
    start = time.perf_counter()
    summary = sample(cfg)
    metrics = json.loads((directory / "grasps.metrics.json").read_text())
    per_object = [{k: o.get(k) for k in ("name", "n", "suc6", "suc1", "valid", "pen_mm", "suc6_pybullet",
                                          "suc6_mujoco", "suc1_pybullet", "suc1_mujoco", "valid_pybullet",
                                          "valid_mujoco")} for o in metrics.get("objects", [])]
    return {
        "study": cell.study, "cell": cell.name, "label": cell.label, "model": cell.model, "params": cell.params,
        "overrides": list(cell.overrides), "options": asdict(options), "key": cell.key(options),
        "command": "effgrasp-sample " + " ".join(overrides), "grasps": summary["grasps"],
        "objects": summary["objects"], "ms_per_grasp": summary["ms_per_grasp"], "seconds": summary["seconds"],
        "wall_seconds": time.perf_counter() - start, "sim": summary.get("sim", {}), "energy": summary["energy"],
        "per_object": per_object, "commit": _commit(), "machine": _machine(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def run_study(study: str, options: StudyOptions, logs: Path, results: Path, only: list[str] | None = None,
              dry_run: bool = False, progress: bool = True) -> list[dict]:
    """Run every unfinished cell of `study`; returns the records of all finished cells.

    Args:
        study: a name of `effgrasp.study.cells.STUDIES`.
        options: the shared settings.
        logs: where the cells' files go.
        results: where the study's CSV / JSON table goes.
        only: run only these cell names (the table still lists every finished cell).
        dry_run: print what would run, run nothing.
        progress: a progress bar over the cells.

    Raises:
        FileNotFoundError: a checkpoint a cell needs is missing (before any cell runs).
    """
    from tqdm.auto import tqdm

    if options.real_objects_file is None:
        # beside the cells: a run with --logs elsewhere leaves nothing in logs/studies
        options = replace(options, real_objects_file=str(Path(logs) / "real_objects.json"))
    cells = cells_of(study)
    if only:
        unknown = sorted(set(only) - {c.name for c in cells})
        if unknown:
            raise ConfigError(f"{study}: no cell named {', '.join(unknown)}; cells: {', '.join(c.name for c in cells)}")
        cells = [c for c in cells if c.name in only]
    todo = [c for c in cells if not (cell_dir(logs, c, options) / "cell.json").is_file()]
    print(f"[effgrasp-study] {study}: {len(cells) - len(todo)} of {len(cells)} cells finished, {len(todo)} to run "
          f"({options.objects} objects x {options.grasps} grasps, NFE {options.nfe}, engine {options.engine})",
          flush=True)
    if dry_run:
        ran = _finished_runs(logs, options)
        for cell in todo:
            digest = run_digest(cell, options)
            if digest in ran:
                print(f"  {cell.name}: the same job as {ran[digest].study}/{ran[digest].name}, whose result it takes")
            else:
                print(f"  {cell.name}: effgrasp-sample {' '.join(cell.sample_overrides(options))}")
                ran[digest] = cell
        return load_records(logs, study, options)
    for model in sorted({c.model for c in todo}):
        ckpt = Path(options.checkpoint(model))
        if not ckpt.is_file():
            raise FileNotFoundError(f"{study}: the {model} checkpoint {ckpt} does not exist (cells "
                                    f"{', '.join(c.name for c in todo if c.model == model)}); "
                                    f"train it (README) or pass --{model}-ckpt")
    if any(c.objects == "real" for c in todo):
        from .objects import write_objects_file

        write_objects_file(options.real_objects_file)
    ran = _finished_runs(logs, options) if todo else {}
    for cell in tqdm(todo, desc=study, unit="cell", disable=not progress):
        directory = cell_dir(logs, cell, options)
        digest = run_digest(cell, options)
        if digest in ran:  # the same job already ran under another name: its result, not a rerun
            source = cell_dir(logs, ran[digest], options) / "cell.json"
            record = _reused(cell, options, json.loads(source.read_text()))
            directory.mkdir(parents=True, exist_ok=True)
        else:
            record = _run_cell(cell, options, directory)
        atomic_write_json(directory / "cell.json", record)
        ran.setdefault(digest, cell)
        write_table(results, study, table_records(results, study, load_records(logs, study, options)))
    records = load_records(logs, study, options)
    write_table(results, study, table_records(results, study, records))
    return records
