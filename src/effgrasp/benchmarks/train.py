"""Training-step speed of the `synthetic_small` recipe: before and after the encoder work.

A step is what Lightning runs per batch: the flow-matching loss of the small network on a
real batch of the embedded dataset, backward, Adam. Variants, timed interleaved (one step
of each in turn) so that a busy machine slows them alike:

- `before`: PointNet++'s plain pooling (the whole shared MLP, then `amax` over the
  group) and one point subset per grasp (`grasps_per_cloud=1`): the code that trained
  the shipped checkpoint;
- `pool`: the fast pooling alone (ReLU after `max`; same values and gradients);
- `g4` / `g8`: fast pooling and 4 or 8 grasps per cloud (the encoder runs once per group).

Batch loading (the DataModule's item construction and collation) is timed apart.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from typing import Iterator

import torch

__all__ = ["run"]


@contextlib.contextmanager
def _plain_pooling() -> Iterator[None]:
    """Swap in the reference set-abstraction forward (MLP over the group, then amax)."""
    from ..nets import pointnet

    fast = pointnet.SetAbstraction.forward

    def plain(self, xyz, feats, generator=None):
        idx = pointnet.farthest_point_sample(xyz, self.n_centroids) if self.sampling == "fps" \
            else pointnet.random_sample(xyz, self.n_centroids, generator)
        centres = pointnet.gather_points(xyz, idx)
        group = pointnet.knn_group(centres, xyz, self.k, self.radius)
        rel = pointnet.gather_points(xyz, group) - centres.unsqueeze(2)
        if self.radius is not None:
            rel = rel / self.radius
        grouped = rel if feats is None else torch.cat([rel, pointnet.gather_points(feats, group)], dim=-1)
        return centres, self.mlp(grouped).amax(dim=2)

    pointnet.SetAbstraction.forward = plain
    try:
        yield
    finally:
        pointnet.SetAbstraction.forward = fast


def _batches(grasps_per_cloud: int, n: int, batch_size: int, num_points: int) -> tuple[list[dict], float]:
    from data_modules.synthetic import SyntheticDataModule

    dm = SyntheticDataModule(num_points=num_points, batch_size=batch_size, grasps_per_cloud=grasps_per_cloud, seed=0)
    dm.setup()
    loader = dm.train_dataloader()
    loader.sampler.set_epoch(1)
    it = iter(loader)
    out, start = [], time.perf_counter()
    for _ in range(n):
        out.append(next(it))
    return out, (time.perf_counter() - start) / n


def run(device: str = "cpu", steps: int = 12, batch_size: int = 64, num_points: int = 256) -> dict:
    """Median ms per training step of each variant, and the speed-ups over `before`.

    Args:
        device: torch device.
        steps: timed steps per variant (after 2 warm-up steps each).
        batch_size, num_points: the `synthetic_small` recipe's (64 grasps, 256 points).

    Returns:
        {"ms_per_step": {variant: ms}, "steps_per_s": {...}, "speedup_vs_before": {...},
         "load_ms_per_batch": {"g1": ms, "g4": ms, "g8": ms}, "encoded_clouds_per_batch": {...}, ...}
    """
    from ..modules import FlowMatchingModule
    from ..nets import build_net

    variants = {"before": 1, "pool": 1, "g4": 4, "g8": 8}
    data, load_ms, clouds = {}, {}, {}
    for g in sorted(set(variants.values())):
        batches, seconds = _batches(g, steps + 2, batch_size, num_points)
        data[g] = [{k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in b.items()} for b in batches]
        load_ms[f"g{g}"] = 1000 * seconds
        clouds[f"g{g}"] = statistics.mean(len(torch.unique(b["cloud_group"])) for b in batches)
    models = {}
    for name in variants:
        torch.manual_seed(0)
        net = build_net("small", 33).to(device)
        models[name] = (FlowMatchingModule(net).to(device), torch.optim.Adam(net.parameters(), lr=1e-4))

    def step(name: str, i: int) -> float:
        module, opt = models[name]
        gen = torch.Generator(device=device).manual_seed(i)
        batch = data[variants[name]][i]
        ctx = _plain_pooling() if name == "before" else contextlib.nullcontext()
        start = time.perf_counter()
        with ctx:
            loss = module.loss(module.net, batch, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - start

    times: dict[str, list[float]] = {name: [] for name in variants}
    for i in range(steps + 2):
        for name in variants:
            t = step(name, i)
            if i >= 2:
                times[name].append(t)
    ms = {name: 1000 * statistics.median(v) for name, v in times.items()}
    return {
        "device": device,
        "batch_size": batch_size,
        "num_points": num_points,
        "steps": steps,
        "ms_per_step": ms,
        "steps_per_s": {name: 1000 / v for name, v in ms.items()},
        "speedup_vs_before": {name: ms["before"] / v for name, v in ms.items()},
        "load_ms_per_batch": load_ms,
        "encoded_clouds_per_batch": clouds,
    }
