"""The energy and sampler benchmarks (issue 12): they run, give JSON, and time the parts."""

from __future__ import annotations

import json


def test_energy_benchmark_reports_ratios_on_the_same_states() -> None:
    from effgrasp.benchmarks import energy

    out = energy.run(n_grasps=2, n_proposals=8, n_surface_points=512, repeats=1)
    json.dumps(out)
    for name in ("random", "near"):
        row = out[name]
        assert row["kinematics_ms"] > 0 and row["eff_call_ms"] > 0 and row["original_call_ms"] > 0
        assert abs(row["eff_over_kinematics"] - row["eff_call_ms"] / row["kinematics_ms"]) < 1e-9
    assert out["eff_call_ms"] == out["random"]["eff_call_ms"]


def test_sampler_benchmark_splits_guided_time_into_parts() -> None:
    from effgrasp.benchmarks import sampler

    out = sampler.run(batches=(2,), nfes=(2,), num_proposals=4, n_surface_points=512, repeats=1)
    json.dumps(out)
    key = "guided_b2_nfe2"
    assert out[f"{key}_energy_calls"] == 2 and out["unguided_nfe2_nfe_evaluations"] == 2
    parts = [out[f"{key}_{p}_ms"] for p in ("network", "kinematics", "sdf")]
    assert all(p > 0 for p in parts) and sum(parts) <= out[f"{key}_ms"]
    assert out[f"{key}_rest_ms"] > 0 and "unguided_b2_nfe2_network_ms" not in out
