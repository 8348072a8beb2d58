"""Sampler throughput: `sample_ode` with the `small` network, unguided and guided.

The guided runs use a cheap synthetic energy (a quadratic pull plus a hinge, evaluated on
the (B, K, D) proposals in one call), so the figures measure the sampler and the network,
not the physics energy (see the `energy` benchmark for that, at the same (B, K) shape).
"""

from __future__ import annotations

import torch

from ..flow import EnergyFieldGuidance, sample_ode
from ..nets import build_net
from .timing import median_seconds

__all__ = ["run", "synthetic_energy"]


def synthetic_energy(x: torch.Tensor) -> torch.Tensor:
    """Cheap stand-in for the physics energy: (B, K, D) -> (B, K)."""
    return 0.5 * (x - 0.2).square().mean(-1) + torch.relu(x.abs() - 1.0).sum(-1)


def run(device: str = "cpu", n_grasps: int = 32, d_x: int = 33, nfes: tuple[int, ...] = (10, 100),
        num_proposals: int = 64, method: str = "euler", repeats: int = 3, seed: int = 0) -> dict:
    """Time sampling of `n_grasps` states for one object.

    Args:
        device: torch device.
        n_grasps: samples per call (B).
        d_x: state size D.
        nfes: ODE step counts to time.
        num_proposals: K of the guided runs.
        method: "euler" or "heun".
        repeats: timed calls per setting (median reported; 1 for NFE >= 100).
        seed: seeds the network, the cloud and the noise.

    Returns:
        JSON-serialisable dict: per setting `{unguided,guided}_nfe{N}_ms` (whole call),
        `..._ms_per_sample`, `..._nfe_evaluations`, plus `encode_ms` (context, once per object).
    """
    torch.manual_seed(seed)
    net = build_net("small", d_x=d_x).to(device).eval()
    g = torch.Generator(device=device).manual_seed(seed)
    n_points = net.config.encoder.n_points
    pts = 0.05 * torch.randn(1, n_points, 3, generator=g, device=device)
    nrm = torch.nn.functional.normalize(pts, dim=-1)
    out: dict = {"device": device, "n_grasps": n_grasps, "d_x": d_x, "num_proposals": num_proposals,
                 "method": method, "preset": "small",
                 "n_parameters": sum(p.numel() for p in net.parameters())}
    with torch.no_grad():
        out["encode_ms"] = 1e3 * median_seconds(lambda: net.encode(pts, nrm), repeats, warmup=1)
        ctx = net.encode(pts, nrm)
    velocity = net.bind(ctx)
    x0 = torch.randn(n_grasps, d_x, generator=g, device=device)
    for nfe in nfes:
        reps = 1 if nfe >= 100 else repeats
        for name, guidance in (("unguided", None),
                               ("guided", EnergyFieldGuidance(synthetic_energy, num_proposals=num_proposals))):
            result: dict = {}

            def call(nfe: int = nfe, guidance: EnergyFieldGuidance | None = guidance, result: dict = result) -> None:
                result["r"] = sample_ode(velocity, x0, nfe, method=method, guidance=guidance, generator=g)

            sec = median_seconds(call, reps, warmup=1)
            key = f"{name}_nfe{nfe}"
            out[f"{key}_ms"] = 1e3 * sec
            out[f"{key}_ms_per_sample"] = 1e3 * sec / n_grasps
            out[f"{key}_nfe_evaluations"] = result["r"].nfe_evaluations
            if guidance is not None:
                out[f"{key}_final_mean_energy"] = result["r"].guidance_stats[-1]["energy_mean"]
    return out


if __name__ == "__main__":  # python -m effgrasp.benchmarks.sampler
    import json

    print(json.dumps(run(), indent=2))
