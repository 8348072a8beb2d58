"""What `evaluate`'s results become: the per-grasp list, the summary table, the JSON file.

`per_grasp_rows` is the `per_grasp` list of the metrics (file order, JSON-safe),
`iter_rows` the table `effgrasp-eval` prints, `write_json` the metrics file. The
effgrasp-sample summary shares the rest with effgrasp-eval's output: `sim_summary` (the
figures it keeps), `engines_of` (whose verdicts they are), `pen_text` and `div_text`
("-" where undefined) and `engine_rows` (each engine's line). Torch-free, like
`effgrasp.sim.evaluate`.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["div_measured", "div_text", "engine_rows", "engines_of", "iter_rows", "object_warnings", "pen_text",
           "per_grasp_rows", "resample_advice", "sim_summary", "write_json"]


def per_grasp_rows(rows: Sequence[dict], index: np.ndarray, objects: Sequence[dict]) -> list[dict]:
    """The `per_grasp` list of the metrics: each grasp's result in file order, JSON-safe.

    Args:
        rows: per-grasp results (`GraspEvaluator.run`), file order.
        index: (N,) object of each grasp.
        objects: the grasp file's object entries.

    Returns:
        One dict a grasp: `index`, `object` (its name) and its result without
        `object_repair` (the per-object rows hold it), NaN as None.
    """
    return [
        {"index": i, "object": objects[int(index[i])]["name"],
         **_clean({k: v for k, v in r.items() if k != "object_repair"})}
        for i, r in enumerate(rows)
    ]


def _clean(result: dict) -> dict:
    """JSON-safe copy of a per-grasp result (NaN -> None)."""
    out = {}
    for k, v in result.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def resample_advice(message: str) -> str:
    """An object's warning or error with the fix that is true for a grasp file: its
    grasps were sampled for the object at the file's scale and SDF grid, so the fixes
    the loader suggests (`object_scale=`, a finer `sdf_resolution`) mean sampling again."""
    message = re.sub(r"\btry object_scale=", "sample again with effgrasp-sample object_scale=", message)
    return message.replace("build the object with a finer sdf_resolution",
                           "sample again with a finer effgrasp-sample sdf_resolution=")


def object_warnings(metrics: dict) -> list[str]:
    """Each object's size and SDF-grid warnings (its `repair` report), once, with the
    fix for a grasp file (:func:`resample_advice`)."""
    out = []
    for row in metrics.get("objects", []):
        repair = row.get("repair") or {}
        out += [resample_advice(repair[k]) for k in ("size_warning", "sdf_warning") if repair.get(k)]
    return out


def pen_text(value: float | None) -> str:
    """Pen (mm) as the tables show it: "1.23", or "-" where no grasp's Pen could be computed."""
    return "-" if value is None else f"{value:.2f}"


def div_measured(metrics: dict) -> bool:
    """Whether a metrics dict's (or row's, or summary's) `div` is a measured spread. Div
    needs two Suc.6 grasps of one object; with none such (`div_objects` 0) the JSON's 0.0
    is not one. Dicts without `div_objects` (older files) count as measured."""
    return bool(metrics.get("div_objects", 1))


def div_text(metrics: dict) -> str:
    """Div (rad) of a metrics dict or row as the tables show it: "0.210", or "-" where
    undefined (:func:`div_measured`)."""
    return f"{metrics['div']:.3f}" if div_measured(metrics) else "-"


def engines_of(metrics: dict) -> list[str]:
    """The engines whose verdicts `metrics` holds, primary first (the one of `suc6`, `suc1`,
    `valid`, `div` and `errors`): those of its `engines`, else those its `engine` runs."""
    names = list(metrics.get("engines") or ())
    if not names:
        from effgrasp.sim.engines import engine_names

        names = list(engine_names(metrics.get("engine", "pybullet")))
    return names


def engine_rows(metrics: dict) -> list[str]:
    """With more than one engine, a line an engine: its Suc.6, Suc.1, valid and (where the
    dict has them: a summary need not) errors."""
    names = engines_of(metrics)
    if len(names) < 2:
        return []
    return [f"  {name:<9} Suc.6 {metrics[f'suc6_{name}']:5.1f} %  Suc.1 {metrics[f'suc1_{name}']:5.1f} %  "
            f"valid {metrics[f'valid_{name}']:5.1f} %"
            + (f"  errors {metrics[f'errors_{name}']}" if f"errors_{name}" in metrics else "")
            for name in names]


def sim_summary(metrics: dict) -> dict:
    """The figures of `evaluate`'s metrics that a run's summary keeps (effgrasp-sample's `sim`).

    Returns:
        `n`, `engine`, `engines` (names, primary first), `pen_mm`, `valid_pen_mm`, the
        primary engine's `suc6`, `suc1`, `valid`, `div`, `div_objects`, `errors`, each
        engine's `*_<engine>` with several, and `agreement` (Suc.6, percent) with two.
    """
    keep = ("suc6", "suc1", "valid", "div", "errors")
    out = {k: metrics[k] for k in metrics if k.split("_")[0] in keep or k in ("pen_mm", "n", "engine")}
    out["engines"] = engines_of(metrics)
    if "agreement" in metrics:
        out["agreement"] = metrics["agreement"]["agreement"]
    return out


def _mm(value: float | None) -> str:
    return f"{pen_text(value):>8}"


def _div(row: dict) -> str:
    return f"{div_text(row):>8}"


def iter_rows(metrics: dict) -> Iterable[str]:
    """Lines of the human-readable summary table printed by `effgrasp-eval`."""
    yield f"{'object':<28} {'n':>6} {'Suc.6 %':>8} {'Suc.1 %':>8} {'Pen mm':>8} {'Div rad':>8} {'errors':>6}"
    for row in metrics["objects"]:
        yield (
            f"{row['name'][:28]:<28} {row['n']:>6d} {row['suc6']:>8.1f} {row['suc1']:>8.1f} "
            f"{_mm(row['pen_mm'])} {_div(row)} {row['errors']:>6d}"
        )
    yield (
        f"{'ALL':<28} {metrics['n']:>6d} {metrics['suc6']:>8.1f} {metrics['suc1']:>8.1f} "
        f"{_mm(metrics['pen_mm'])} {_div(metrics)} {metrics['errors']:>6d}"
    )


def write_json(metrics: dict, path: str | os.PathLike[str]) -> Path:
    """Write metrics as JSON atomically (a temp file, removed if the write fails, then a rename)."""
    import json

    from effgrasp.atomic import atomic_write_bytes

    path = Path(path)
    # Serialise first: a metrics dict that cannot be written leaves nothing behind.
    atomic_write_bytes(path, json.dumps(metrics, indent=2, allow_nan=False).encode())
    return path
