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
    assert out["original_index_build_ms"] > 0 and out["near"]["original_unskipped_call_ms"] > 0
    assert abs(out["near"]["scipy_search_over_original"]
               - out["near"]["scipy_search_ms"] / out["near"]["original_call_ms"]) < 1e-9


def test_sampler_benchmark_splits_guided_time_into_parts() -> None:
    from effgrasp.benchmarks import sampler

    out = sampler.run(batches=(2,), nfes=(2,), num_proposals=4, n_surface_points=512, repeats=1)
    json.dumps(out)
    key = "guided_b2_nfe2"
    assert out[f"{key}_energy_calls"] == 2 and out["unguided_nfe2_nfe_evaluations"] == 2
    parts = [out[f"{key}_{p}_ms"] for p in ("network", "kinematics", "sdf")]
    assert all(p > 0 for p in parts) and sum(parts) <= out[f"{key}_ms"]
    assert out[f"{key}_rest_ms"] > 0 and "unguided_b2_nfe2_network_ms" not in out


def test_part_timers_keep_the_fused_kernel_and_restore_what_was_there(monkeypatch) -> None:
    """The timers once shadowed `obj.sdf` on the object, which `PhysicsEnergy` reads as a
    user's own field: guidance then left the fused kernel and the benchmark timed the
    slower torch path. Wrapped on the class, the kernel still runs, and is timed."""
    import torch

    from effgrasp.benchmarks.energy import near_states
    from effgrasp.benchmarks.sampler import PartTimers
    from effgrasp.energy import PhysicsEnergy, kernels
    from effgrasp.hand import ShadowHand
    from effgrasp.objects import ObjectModel
    from effgrasp.objects.shapes import make_object

    assert kernels.available(), "numba is a dependency; the fused kernel should import"
    hand = ShadowHand(n_surface_points=256)
    obj = make_object("box", seed=0)
    h = near_states(hand, obj, 2, 4)
    calls = []
    real = kernels.posed_extremes
    monkeypatch.setattr(kernels, "posed_extremes", lambda *a, **k: calls.append(1) or real(*a, **k))
    counted = kernels.posed_extremes
    had_own = "sdf" in vars(ObjectModel)
    timers = PartTimers()
    timers.wrap("sdf", type(obj), "sdf")
    timers.wrap("sdf", kernels, "posed_extremes")
    with torch.no_grad(), timers.active():
        PhysicsEnergy()(hand, obj, h)
    assert calls and timers.seconds["sdf"] > 0 and timers.calls["sdf"] >= 1
    timers.unwrap()
    assert kernels.posed_extremes is counted and ("sdf" in vars(ObjectModel)) == had_own
    assert "sdf" not in vars(obj)
