"""Suc.6, Suc.1, Pen, Div and the strict `valid` rate from per-grasp simulation results.

`valid`: the percentage of grasps that pass all six directions (Suc.6) *and* penetrate
the object by less than `VALID_PEN_MM` (5 mm of Pen). DexGraspNet keeps a grasp only if
both hold; Suc.6 alone can be bought with penetration (a hand pushed 1 cm into the
object can be held by its own overlap). Why 5 mm: a touching grasp reads 0-1 mm (the
wrap probes 0.5 mm, docs/sim_validation.md), the geometric noise of Pen is a few mm (the
hand's collision hulls exceed the visual mesh by 3.5 mm at the 95th percentile, and the 4096
object points lie ~3 mm apart on a 10 cm object), while a hand pushed 1 cm in
reads ~10 mm: 5 mm sits above the noise and at half the jam. The embedded synthetic
dataset was filtered with the same threshold (Suc.6 and Pen < 5 mm).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["VALID_PEN_MM", "aggregate", "diversity"]

#: Pen threshold of the strict `valid` rate, mm (see the module docstring).
VALID_PEN_MM = 5.0


def diversity(
    joint_angles: np.ndarray, object_index: np.ndarray, success: np.ndarray
) -> tuple[float, int]:
    """Div: per object, the std of each joint angle over its Suc.6 grasps, averaged over
    joints, then over objects (radians).

    The std is the unbiased one (torch.std's default, as DGA's script computes it), so an
    object needs at least two successful grasps to count.

    Args:
        joint_angles: (N, 24) q of every grasp, as in the grasp file.
        object_index: (N,) object of each grasp.
        success: (N,) bool, Suc.6 per grasp.

    Returns:
        (div, n_objects): the average, 0.0 when no object has two successes, and how
        many objects it averages.
    """
    values = []
    for k in np.unique(object_index):
        q = joint_angles[(object_index == k) & success]
        if len(q) >= 2:
            values.append(float(np.std(q, axis=0, ddof=1).mean()))
    return (float(np.mean(values)) if values else 0.0), len(values)


def _summary(rows: Sequence[dict], q: np.ndarray, idx: np.ndarray, valid_pen_mm: float) -> dict:
    suc6 = np.array([r["suc6"] for r in rows], dtype=bool)
    suc1 = np.array([r["suc1"] for r in rows], dtype=bool)
    pen = np.array([np.nan if r["pen_mm"] is None else r["pen_mm"] for r in rows], dtype=np.float64)
    # A grasp whose Pen is unknown (NaN) is not valid.
    valid = suc6 & (np.nan_to_num(pen, nan=np.inf) < valid_pen_mm)
    div, n_div = diversity(q, idx, suc6)
    return {
        "n": len(rows),
        "suc6": 100.0 * float(suc6.mean()) if len(rows) else 0.0,
        "suc1": 100.0 * float(suc1.mean()) if len(rows) else 0.0,
        "valid": 100.0 * float(valid.mean()) if len(rows) else 0.0,
        # NaN marks a grasp whose Pen could not be computed (its error says why).
        "pen_mm": float(np.nanmean(pen)) if np.isfinite(pen).any() else None,
        "div": div,
        "div_objects": n_div,
        "errors": int(sum(1 for r in rows if r.get("error"))),
    }


def aggregate(
    rows: Sequence[dict],
    states: np.ndarray,
    object_index: np.ndarray,
    objects: Sequence[dict],
    valid_pen_mm: float = VALID_PEN_MM,
) -> dict:
    """Metrics of an evaluation.

    Args:
        rows: per-grasp results in file order (keys suc6, suc1, pen_mm, error, ...).
        states: (N, 33) the file's states.
        object_index: (N,) object of each grasp.
        objects: the file's object entries.

    Returns:
        {"suc6", "suc1" (percent), "pen_mm", "div" (rad), "div_objects", "n", "errors",
        "objects": [per-object rows with the same keys plus "name", "index", "repair"
        (the mesh repair report: status closed/merged/remeshed, steps, hausdorff_mm, ...)
        and "load_error" (why the object could not be loaded, from the rows'
        "object_error"; None if it loaded)], "failed_objects": [{"name", "index",
        "mesh_path", "n", "error"} of each object with a load_error]}.
    """
    q = np.asarray(states, dtype=np.float64)[:, 9:]
    idx = np.asarray(object_index)
    out = _summary(rows, q, idx, valid_pen_mm)
    out["valid_pen_mm"] = float(valid_pen_mm)
    per_object = []
    for k, entry in enumerate(objects):
        sel = np.flatnonzero(idx == k)
        if len(sel) == 0:
            continue
        row = {"name": entry["name"], "index": k}
        row.update(_summary([rows[i] for i in sel], q[sel], idx[sel], valid_pen_mm))
        # How the object's mesh was made watertight (None when it failed to load).
        row["repair"] = next((rows[i]["object_repair"] for i in sel if rows[i].get("object_repair")), None)
        # Why the object could not be loaded (then every one of its grasps failed), else None.
        row["load_error"] = next((rows[i]["object_error"] for i in sel if rows[i].get("object_error")), None)
        per_object.append(row)
    out["objects"] = per_object
    out["failed_objects"] = [
        {"name": row["name"], "index": row["index"], "mesh_path": objects[row["index"]].get("mesh_path"),
         "n": row["n"], "error": row["load_error"]}
        for row in per_object if row["load_error"] is not None
    ]
    return out
