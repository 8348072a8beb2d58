"""A fused CPU kernel for the paper energy's SDF part, for gradient-free callers.

Energy-field guidance evaluates the energy of B x K proposals without autograd, and on a
CPU its time went to SDF lookups and the sphere culling's bookkeeping (issue 12): each
grid lookup costs ~50 ns through `grid_sample` plus as much again in the tensors around
it. This kernel (numba, parallel over grasps) reads the grid of every hand point once
and keeps, per grasp, only what the ERF and the SPF need:

- the deepest penetration, max_j ReLU(-sdf(p_j)) (paper Eq. 7);
- the indices of the K points of smallest |sdf| (the SPF's Top-K, Eq. 8).

The field is `SDFGrid.__call__`'s: trilinear interpolation of the node values at the
box point nearest to p (align_corners=True, border padding) plus the distance from p to
the box. The arithmetic runs in float64, so values agree with `grid_sample`'s float32
to ~1e-8 m; only a near-tie in the Top-K can pick another point, which moves the SPF by
at most that point's distance difference / K (far under the 0.1 mm budget; tested).

Without numba (it is a dependency, but may fail to import on exotic platforms),
`available()` is False and `PhysicsEnergy` uses the culled torch path.
"""

from __future__ import annotations

import threading

import numpy as np
import torch

from ..objects import kdtree
from .cull import Candidates

__all__ = ["available", "sdf_extremes", "warm_up", "warm_up_in_background"]

try:  # numba compiles on first use (cached on disk afterwards)
    import numba

    _NUMBA = True
except Exception:  # noqa: BLE001 - any import failure means: use the torch path
    numba = None
    _NUMBA = False


def available() -> bool:
    """Whether the compiled kernel can run here."""
    return _NUMBA


if _NUMBA:

    @numba.njit(cache=True, inline="always")
    def _axis(p: float, lo: float, scale: float, n: int) -> tuple[int, float]:
        f = (p - lo) * scale
        if f < 0.0:
            f = 0.0
        top = n - 1.0
        if f > top:
            f = top
        i = int(f)
        if i > n - 2:
            i = max(n - 2, 0)
        return i, f - i

    @numba.njit(cache=True, inline="always")
    def _interpolate(px, py, pz, values, lower, scale):
        """Trilinear value at the box point nearest to p (align_corners, border padding)."""
        nz, ny, nx = values.shape
        ix, tx = _axis(px, lower[0], scale[0], nx)
        iy, ty = _axis(py, lower[1], scale[1], ny)
        iz, tz = _axis(pz, lower[2], scale[2], nz)
        jx, jy, jz = min(ix + 1, nx - 1), min(iy + 1, ny - 1), min(iz + 1, nz - 1)
        c00 = values[iz, iy, ix] * (1.0 - tx) + values[iz, iy, jx] * tx
        c01 = values[iz, jy, ix] * (1.0 - tx) + values[iz, jy, jx] * tx
        c10 = values[jz, iy, ix] * (1.0 - tx) + values[jz, iy, jx] * tx
        c11 = values[jz, jy, ix] * (1.0 - tx) + values[jz, jy, jx] * tx
        return (c00 * (1.0 - ty) + c01 * ty) * (1.0 - tz) + (c10 * (1.0 - ty) + c11 * ty) * tz

    @numba.njit(cache=True, inline="always")
    def _box_distance(px, py, pz, lower, upper):
        """Distance from p to the grid's box (0 inside)."""
        dx = max(lower[0] - px, 0.0, px - upper[0])
        dy = max(lower[1] - py, 0.0, py - upper[1])
        dz = max(lower[2] - pz, 0.0, pz - upper[2])
        if dx > 0.0 or dy > 0.0 or dz > 0.0:
            return np.sqrt(dx * dx + dy * dy + dz * dz)
        return 0.0

    @numba.njit(cache=True, inline="always")
    def _keep(g, j, a, top_val, top_idx, filled, worst, worst_at, k):
        """Offer point j with |sdf| = a to grasp g's Top-K (slots, fill count, worst slot)."""
        if filled[g] < k:
            top_val[g, filled[g]] = a
            top_idx[g, filled[g]] = j
            filled[g] += 1
            if filled[g] < k:
                return
        elif a < worst[g]:
            top_val[g, worst_at[g]] = a
            top_idx[g, worst_at[g]] = j
        else:
            return
        w, at = -1.0, 0
        for s in range(k):
            if top_val[g, s] > w:
                w, at = top_val[g, s], s
        worst[g], worst_at[g] = w, at

    @numba.njit(parallel=True, cache=True)
    def _extremes(points, values, lower, upper, scale, k, want_top, skip_outside):  # pragma: no cover - compiled
        # points: (N, B, 3), how HandModel poses them (point-major). The loops follow that
        # memory order: a grasp's points lie B * 3 floats apart, and reading them grasp by
        # grasp missed the cache.
        # skip_outside (the grid's boundary nodes are all >= 0): a point outside the box at
        # distance d has sdf = (boundary interpolation >= 0) + d >= d > 0, so it cannot be
        # the deepest, and once the Top-K is full it cannot enter it when d >= the K-th
        # value: its 8-node read is skipped (a third of a near grasp's points, most of a
        # random one's), with identical results.
        n, b = points.shape[0], points.shape[1]
        depth = np.zeros(b, dtype=np.float64)
        top_val = np.full((b, k), np.inf, dtype=np.float64)
        top_idx = np.zeros((b, k), dtype=np.int64)
        filled = np.zeros(b, dtype=np.int64)
        worst = np.full(b, np.inf, dtype=np.float64)
        worst_at = np.zeros(b, dtype=np.int64)
        block = 32
        for blk in numba.prange((b + block - 1) // block):
            g0, g1 = blk * block, min(b, (blk + 1) * block)
            for j in range(n):
                for g in range(g0, g1):
                    px, py, pz = float(points[j, g, 0]), float(points[j, g, 1]), float(points[j, g, 2])
                    # SDFGrid.__call__'s field: the interpolation plus the distance to the box.
                    d = _box_distance(px, py, pz, lower, upper)
                    if skip_outside and d > 0.0 and (not want_top or (filled[g] == k and d >= worst[g])):
                        continue
                    v = _interpolate(px, py, pz, values, lower, scale)
                    if d > 0.0:
                        v += d
                    if -v > depth[g]:
                        depth[g] = -v
                    if want_top and (filled[g] < k or abs(v) < worst[g]):
                        _keep(g, j, abs(v), top_val, top_idx, filled, worst, worst_at, k)
        return depth, top_val, top_idx


def _boundary_nonnegative(values: np.ndarray) -> bool:
    """Whether every node on the grid's six faces is >= 0 (the padded box lies outside the
    object), which `_extremes`' skip of outside points relies on (six face minima: a few
    microseconds on a 64^3 grid)."""
    faces = (values[0], values[-1], values[:, 0], values[:, -1], values[:, :, 0], values[:, :, -1])
    return bool(min(float(f.min()) for f in faces) >= 0.0)


def sdf_extremes(points: torch.Tensor, grid, top_k: int | None) -> tuple[torch.Tensor, Candidates | None]:
    """ERF depth and the Top-K points of hand points in one pass over the grid.

    Args:
        points: (..., N, 3) hand surface points on the CPU (any strides), metres.
        grid: the object's `SDFGrid`.
        top_k: K of the SPF (None: no Top-K).

    Returns:
        depth (...) = max_j ReLU(-sdf(p_j)) in the points' dtype, and the K points of
        smallest |sdf| as `cull.Candidates` (values (..., K) = their |sdf|, index (..., K)
        into N), which `terms.spf_eff` takes as it takes the culled candidates (None
        without `top_k`).

    Raises:
        RuntimeError: numba is not available (check `available()` first).
    """
    if not _NUMBA:
        raise RuntimeError("effgrasp.energy.kernels needs numba")
    lead, n = points.shape[:-2], points.shape[-2]
    flat = points.reshape(-1, n, 3)
    k = min(int(top_k), n) if top_k is not None else 1
    values = grid.values.detach().cpu().numpy()
    lower = np.asarray(grid.lower, dtype=np.float64)
    upper = np.asarray(grid.upper, dtype=np.float64)
    res = np.array([values.shape[2], values.shape[1], values.shape[0]], dtype=np.float64)  # x, y, z
    scale = (res - 1.0) / np.maximum(upper - lower, 1e-12)
    kdtree.set_threads(torch.get_num_threads())
    # (N, B, 3) view: the posed points' own layout (a view of other layouts is read strided)
    array = flat.detach().transpose(0, 1).numpy()
    depth, top_val, idx = _extremes(array, values, lower, upper, scale, k, top_k is not None,
                                    _boundary_nonnegative(values))
    out_depth = torch.from_numpy(depth).to(points.dtype).reshape(lead)
    if top_k is None:
        return out_depth, None
    return out_depth, Candidates(torch.from_numpy(top_val).to(points.dtype).reshape(*lead, k),
                                 torch.from_numpy(idx).reshape(*lead, k))


def warm_up() -> None:
    """Load (or compile) the kernel for the argument types the guidance passes.

    The first call in a process loads numba's cached machine code and starts its thread
    pool: ~0.3-0.5 s on the 2-core CPU, a third of a 16-grasp guided `effgrasp-sample`
    at NFE 20 when it falls inside the sampling. A no-op without numba.
    """
    if not _NUMBA:
        return
    values = np.zeros((2, 2, 2), dtype=np.float32)
    lower, upper = np.zeros(3), np.ones(3)
    scale = np.ones(3)
    # The guidance's float32 points, posed point-major: `sdf_extremes` passes them as a
    # C-contiguous (N, B, 3) array (other dtypes and layouts load on first use).
    points = np.zeros((4, 2, 3), dtype=np.float32)
    _extremes(points, values, lower, upper, scale, 1, True, True)


def warm_up_in_background() -> threading.Thread:
    """Start `warm_up` in a daemon thread, for callers with other set-up to do meanwhile
    (loading a checkpoint and an object); returns the thread (join it before timing)."""
    thread = threading.Thread(target=warm_up, name="effgrasp-kernel-warm-up", daemon=True)
    thread.start()
    return thread
