"""Physics-energy throughput at the guidance's shape: (grasps, proposals) per call."""

from __future__ import annotations

import torch

from ..energy import PhysicsEnergy
from ..hand import ShadowHand, random_rotation_matrix
from ..objects.shapes import make_object
from .timing import median_seconds

__all__ = ["run"]


def run(n_grasps: int = 32, n_proposals: int = 100, n_surface_points: int = 2048, device: str = "cpu",
        repeats: int = 5) -> dict:
    """Time one `PhysicsEnergy` call on (n_grasps, n_proposals) states of a mug.

    Returns:
        JSON-serialisable dict with the call time and states per second, per variant.
    """
    hand = ShadowHand(device=device, n_surface_points=n_surface_points)
    obj = make_object("mug", seed=0).to(device)
    n = n_grasps * n_proposals
    g = torch.Generator().manual_seed(0)
    lo, hi = hand.joint_limits[:, 0].cpu(), hand.joint_limits[:, 1].cpu()
    q = lo + (hi - lo) * torch.rand(n, hand.n_joints, generator=g)
    h = hand.make_state(0.08 * torch.randn(n, 3, generator=g), random_rotation_matrix(n, generator=g), q)
    h = h.reshape(n_grasps, n_proposals, hand.dim).to(device)
    obj.sdf(h[0, :1, :3])  # build the SDF grid outside the timing
    out = {"n_grasps": n_grasps, "n_proposals": n_proposals, "n_surface_points": hand.n_surface_points,
           "n_object_points": int(obj.points.shape[0]), "device": device}
    with torch.no_grad():
        for variant in ("eff", "original"):
            energy = PhysicsEnergy(variant=variant)
            sec = median_seconds(lambda: energy(hand, obj, h), repeats, warmup=1)
            out[f"{variant}_call_ms"] = 1e3 * sec
            out[f"{variant}_states_per_s"] = n / sec
    return out
