"""What `evaluate`'s results become: the per-grasp list, the summary table, the JSON file.

`per_grasp_rows` is the `per_grasp` list of the metrics (file order, JSON-safe),
`iter_rows` the table `effgrasp-eval` prints, `write_json` the metrics file. Torch-free,
like `effgrasp.sim.evaluate`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["iter_rows", "per_grasp_rows", "write_json"]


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


def _mm(value: float | None) -> str:
    return f"{value:>8.2f}" if value is not None else f"{'-':>8}"


def _div(row: dict) -> str:
    # Div needs two Suc.6 grasps of one object; with none such the JSON's 0.0 is not a
    # measured spread, so the table shows "-" as it does for an unknown Pen.
    return f"{row['div']:>8.3f}" if row.get("div_objects", 1) else f"{'-':>8}"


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
