"""SDF grid build time, query throughput and accuracy on a procedural mug."""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from ..objects import make_object
from ..objects.sdf import exact_signed_distance
from .timing import median_seconds

__all__ = ["run"]


def run(
    n_queries: int = 2_000_000,
    device: str = "cpu",
    resolution: int = 64,
    repeats: int = 5,
    builds: int = 3,
    n_accuracy: int = 20_000,
) -> dict:
    """Time grid builds and batched queries of ``ObjectModel.sdf`` on mug 0.

    Args:
        n_queries: points per timed query call, uniform over the grid's box grown by 20%
            on each side (so some take the outside-the-box branch).
        device: torch device of the queries.
        resolution: grid nodes per axis.
        repeats: timed query calls (median reported), after 2 warm-up calls.
        builds: timed grid builds from scratch (median reported; no disk cache).
        n_accuracy: points within 1 cm of the surface compared with exact distances.

    Returns:
        JSON-serialisable dict; ``sdf_queries_per_s`` is points per second without
        autograd, ``sdf_grad_queries_per_s`` with a backward pass to the points.
    """
    build_times = []
    for _ in range(builds):
        obj = make_object("mug", 0, sdf_resolution=resolution, disk_cache=False)
        start = time.perf_counter()
        grid = obj.sdf_grid
        build_times.append(time.perf_counter() - start)
    obj.to(device)

    gen = torch.Generator().manual_seed(0)
    lower, upper = torch.as_tensor(grid.lower), torch.as_tensor(grid.upper)
    span = upper - lower
    queries = (lower - 0.2 * span + 1.4 * span * torch.rand(n_queries, 3, generator=gen, dtype=torch.float64))
    queries = queries.to(device=device, dtype=torch.float32)
    with torch.no_grad():
        query_s = median_seconds(lambda: obj.sdf(queries), repeats)

    grad_queries = queries.clone().requires_grad_(True)

    def forward_backward() -> None:
        obj.sdf(grad_queries).sum().backward()
        grad_queries.grad = None

    grad_s = median_seconds(forward_backward, repeats)

    # Accuracy where it matters: near the surface, against the exact distances.
    idx = torch.randint(0, obj.points.shape[0], (n_accuracy,), generator=gen)
    jitter = 0.01 * (2 * torch.rand(n_accuracy, 3, generator=gen, dtype=torch.float64) - 1)
    near = obj.points.cpu()[idx].double() + jitter
    exact = exact_signed_distance(obj.mesh, near.numpy())
    with torch.no_grad():
        approx = obj.sdf(near.to(device=device, dtype=torch.float32)).double().cpu().numpy()
    err_mm = 1e3 * np.abs(approx - exact)
    sign_agree = float(np.mean(np.sign(approx[np.abs(exact) > 1e-3]) == np.sign(exact[np.abs(exact) > 1e-3])))

    return {
        "object": obj.name,
        "n_faces": int(len(obj.mesh.faces)),
        "grid_resolution": list(grid.resolution),
        "grid_spacing_mm": (1e3 * grid.spacing).round(3).tolist(),
        "sdf_build_s": statistics.median(build_times),
        "n_queries": n_queries,
        "device": device,
        "sdf_query_s": query_s,
        "sdf_queries_per_s": n_queries / query_s,
        "sdf_grad_queries_per_s": n_queries / grad_s,
        "near_surface_abs_err_mm_median": float(np.median(err_mm)),
        "near_surface_abs_err_mm_p99": float(np.percentile(err_mm, 99)),
        "near_surface_abs_err_mm_max": float(err_mm.max()),
        "near_surface_sign_agreement": sign_agree,
    }


if __name__ == "__main__":  # python -m effgrasp.benchmarks.sdf
    import json

    print(json.dumps(run(), indent=2))
