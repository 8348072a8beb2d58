"""The sim_eval callback: what it logs (only what the metrics measured) and the settings it refuses."""

from __future__ import annotations

import pytest

from callbacks.sim_eval import SimulationEvalCallback, _loggable
from effgrasp.errors import ConfigError


def test_div_is_not_logged_where_no_object_has_two_successful_grasps() -> None:
    """Walkthrough: with no object holding two Suc.6 grasps, val/div was logged as 0.000,
    a false drop in TensorBoard's curve, where effgrasp-eval prints "-"."""
    metrics = {"suc6": 12.5, "suc1": 50.0, "pen_mm": 7.1, "div": 0.0, "div_objects": 0, "valid": None}
    assert _loggable(metrics) == {"suc6": 12.5, "suc1": 50.0, "pen_mm": 7.1}
    measured = {**metrics, "div": 0.21, "div_objects": 2, "valid": 3.0}
    assert _loggable(measured) == {"suc6": 12.5, "suc1": 50.0, "pen_mm": 7.1, "div": 0.21, "valid": 3.0}


@pytest.mark.parametrize("kwargs, message", [
    ({"engine": "bullet"}, "callbacks.sim_eval.engine='bullet': expected one of pybullet, mujoco, both"),
    ({"primary": "guidd"}, "callbacks.sim_eval.primary='guidd': expected one of vanilla, guided"),
    ({"workers": 0}, "callbacks.sim_eval.workers=0: expected an integer >= 1"),
    ({"protocol": {"frction": 2.0}}, "callbacks.sim_eval.protocol: SimProtocol: unknown fields ['frction']"),
    ({"engine_settings": {"timestepp": 0.01}}, "callbacks.sim_eval.engine_settings: MujocoSettings: unknown fields"),
])
def test_bad_settings_are_refused_when_the_callback_is_built(kwargs, message) -> None:
    """An unknown protocol field failed only at the first evaluation, epochs into a run."""
    with pytest.raises(ConfigError) as info:
        SimulationEvalCallback(**kwargs)
    assert message in str(info.value)
