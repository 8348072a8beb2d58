"""What the sim_eval callback logs: only what the metrics measured."""

from __future__ import annotations

from callbacks.sim_eval import _loggable


def test_div_is_not_logged_where_no_object_has_two_successful_grasps() -> None:
    """Walkthrough: with no object holding two Suc.6 grasps, val/div was logged as 0.000,
    a false drop in TensorBoard's curve, where effgrasp-eval prints "-"."""
    metrics = {"suc6": 12.5, "suc1": 50.0, "pen_mm": 7.1, "div": 0.0, "div_objects": 0, "valid": None}
    assert _loggable(metrics) == {"suc6": 12.5, "suc1": 50.0, "pen_mm": 7.1}
    measured = {**metrics, "div": 0.21, "div_objects": 2, "valid": 3.0}
    assert _loggable(measured) == {"suc6": 12.5, "suc1": 50.0, "pen_mm": 7.1, "div": 0.21, "valid": 3.0}
