"""The training-step benchmark runs every variant on real batches (structure, not speed)."""

from __future__ import annotations

from effgrasp.benchmarks import train


def test_train_benchmark_reports_each_variant() -> None:
    out = train.run(steps=1, batch_size=16, num_points=256)
    assert set(out["ms_per_step"]) == {"before", "pool", "g4", "g8"}
    assert all(v > 0 for v in out["ms_per_step"].values())
    assert out["speedup_vs_before"]["before"] == 1.0
    # grouping is what the speed-up comes from: fewer clouds encoded per batch
    clouds = out["encoded_clouds_per_batch"]
    assert clouds["g1"] == 16 and clouds["g8"] < clouds["g4"] < clouds["g1"]
