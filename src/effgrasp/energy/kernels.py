"""A fused CPU kernel for the paper energy's SDF part, for gradient-free callers.

Energy-field guidance evaluates the energy of B x K proposals without autograd, and on a
CPU its time went to SDF lookups and the sphere culling's bookkeeping (issue 12): each
grid lookup costs ~50 ns through `grid_sample` plus as much again in the tensors around
it. This kernel (numba, parallel over grasps) keeps, per grasp, only what the ERF and
the SPF need:

- the deepest penetration, max_j ReLU(-sdf(p_j)) (paper Eq. 7);
- the K points of smallest |sdf| (the SPF's Top-K, Eq. 8), with their positions.

It takes the link poses, not the posed points: it poses each point it reads from the
hand's link-frame tables (`HandModel.cluster_layout`), and it reads only the points that
`effgrasp.energy.cull`'s sphere bounds cannot rule out (a quarter of them on grasps
touching the mug, a twelfth on random states). Reading 2048 posed points of 1024
states (25 MB, point-major) from memory grasp by grasp was itself slower than these
lookups, and it had cost the kinematics their writing.

The field is `SDFGrid.__call__`'s: trilinear interpolation of the node values at the
box point nearest to p (align_corners=True, border padding) plus the distance from p to
the box. The arithmetic runs in float64, so positions and values agree with the float32
kinematics and `grid_sample` to ~1e-8 m; only a near-tie in the Top-K can pick another
point, which moves the SPF by at most that point's distance difference / K (far under
the 0.1 mm budget; tested).

Without numba (it is a dependency, but may fail to import on exotic platforms),
`available()` is False and `PhysicsEnergy` uses the culled torch path.
"""

from __future__ import annotations

import threading

import numpy as np
import torch

from ..objects import kdtree
from .cull import SLACK, Candidates, cell_error

__all__ = ["available", "link_pose_array", "posed_extremes", "warm_up", "warm_up_in_background"]

try:  # numba compiles on first use (cached on disk afterwards)
    import numba

    _NUMBA = True
except Exception:  # noqa: BLE001 - any import failure means: use the torch path
    numba = None
    _NUMBA = False


def available() -> bool:
    """Whether the compiled kernel can run here."""
    return _NUMBA


#: A one-point tree that stands in for "no cloud" (the kernel's arguments keep one type).
_NO_CLOUD = kdtree.build(np.zeros((1, 3)))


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
    def _field(px, py, pz, values, lower, upper, scale):
        """`SDFGrid.__call__`'s field at p: the interpolation plus the distance to the box."""
        d = _box_distance(px, py, pz, lower, upper)
        v = _interpolate(px, py, pz, values, lower, scale)
        return v + d if d > 0.0 else v

    @numba.njit(cache=True, inline="always")
    def _widening(cx, cy, cz, r, lower, upper, lip, err, slack):
        """`cull._widening` of the ball (c, r): how far the field can move from c within r."""
        inside = (cx - r >= lower[0] and cx + r <= upper[0] and cy - r >= lower[1] and cy + r <= upper[1]
                  and cz - r >= lower[2] and cz + r <= upper[2])
        w = lip * r
        if inside and r + 2.0 * err < w:
            w = r + 2.0 * err
        return w + slack

    @numba.njit(cache=True, inline="always")
    def _pose(pose, g, l, x, y, z):
        """Link l's pose of grasp g ((B, L, 12): R row-major, then t) applied to (x, y, z)."""
        return (pose[g, l, 0] * x + pose[g, l, 1] * y + pose[g, l, 2] * z + pose[g, l, 9],
                pose[g, l, 3] * x + pose[g, l, 4] * y + pose[g, l, 5] * z + pose[g, l, 10],
                pose[g, l, 6] * x + pose[g, l, 7] * y + pose[g, l, 8] * z + pose[g, l, 11])

    @numba.njit(parallel=True, cache=True)
    def _posed(pose, points, sph_c, sph_l, sph_r, children, sub_c, sub_l, sub_r, sub_m, sub_o,
               values, lower, upper, scale, lip, err, slack, k, want_top, want_depth,
               cloud, node_lo, node_hi, left, right, start, end, b_lo, b_size, b_dims, b_start, b_pts,
               want_near):  # pragma: no cover - compiled
        # One grasp per iteration, its points posed from the link poses as they are needed
        # (the link-frame tables are a few tens of kB and stay in cache). The culling is
        # cull.culled_surface_sdf's, in one pass per grasp: a ball of widening w around a
        # value v holds values in [v - w, v + w], so a sphere, a sub-sphere or a member is
        # skipped when its |field| lower bound is >= the Top-K's current K-th value
        # (`worst`, which only falls) and its field lower bound is >= minus the depth
        # found so far (which only rises); a ball wholly inside raises the depth bound
        # without a lookup. Pass 1 (the first C iterations) takes the spheres of smallest
        # |field| upper bound until the Top-K is full (without a Top-K: the one of lowest
        # field), so that `worst` starts small; pass 2 visits the rest in order.
        b, n_sph, n_sub, n = pose.shape[0], sph_c.shape[0], sub_c.shape[0], points.shape[0]
        depth = np.zeros(b, dtype=np.float64)
        top_val = np.full((b, k), np.inf, dtype=np.float64)
        top_idx = np.zeros((b, k), dtype=np.int64)
        top_pt = np.zeros((b, k, 3), dtype=np.float64)
        read = np.zeros(b, dtype=np.int64)  # points looked up, per grasp
        near = np.zeros(b, dtype=np.float64)  # mean distance of the Top-K to the cloud
        for g in numba.prange(b):
            low = np.empty(n_sph)  # field lower bound over each sphere
            low_abs = np.empty(n_sph)  # |field| lower bound
            high_abs = np.empty(n_sph)  # |field| upper bound
            done = np.zeros(n_sph, dtype=np.bool_)
            dep, filled, worst, worst_at = 0.0, 0, np.inf, 0
            for s in range(n_sph):
                cx, cy, cz = _pose(pose, g, sph_l[s], sph_c[s, 0], sph_c[s, 1], sph_c[s, 2])
                v = _field(cx, cy, cz, values, lower, upper, scale)
                w = _widening(cx, cy, cz, sph_r[s], lower, upper, lip, err, slack)
                low[s] = v - w
                low_abs[s] = max(abs(v) - w, 0.0)
                high_abs[s] = abs(v) + w
                if want_depth and -(v + w) > dep:
                    dep = -(v + w)
            for o in range(2 * n_sph):
                if o < n_sph:  # pass 1
                    if (want_top and filled == k) or (not want_top and o > 0):
                        continue
                    s, best = -1, np.inf
                    for u in range(n_sph):
                        key = high_abs[u] if want_top else low[u]
                        if not done[u] and key < best:
                            s, best = u, key
                    if s < 0:
                        continue
                    done[s] = True
                else:  # pass 2
                    s = o - n_sph
                    if done[s]:
                        continue
                full = not want_top or filled == k
                if full and (not want_top or low_abs[s] >= worst) and (not want_depth or low[s] >= -dep):
                    continue
                for q in range(children.shape[1]):
                    t = children[s, q]
                    if t >= n_sub:
                        break
                    link = sub_l[t]
                    tx, ty, tz = _pose(pose, g, link, sub_c[t, 0], sub_c[t, 1], sub_c[t, 2])
                    vt = _field(tx, ty, tz, values, lower, upper, scale)
                    wt = _widening(tx, ty, tz, sub_r[t], lower, upper, lip, err, slack)
                    full = not want_top or filled == k
                    if full and (not want_top or abs(vt) - wt >= worst) and (not want_depth or vt - wt >= -dep):
                        continue
                    if want_depth and -(vt + wt) > dep:
                        dep = -(vt + wt)
                    # The members' balls (radius <= the sub-sphere's) lie in the box when its ball does.
                    in_box = (tx - sub_r[t] >= lower[0] and tx + sub_r[t] <= upper[0] and ty - sub_r[t] >= lower[1]
                              and ty + sub_r[t] <= upper[1] and tz - sub_r[t] >= lower[2] and tz + sub_r[t] <= upper[2])
                    for m in range(sub_m.shape[1]):
                        j = sub_m[t, m]
                        if j >= n:
                            break
                        # Each member by its own fixed distance to the sub-sphere's centre.
                        off = sub_o[t, m]
                        wm = (min(lip * off, off + 2.0 * err) if in_box else lip * off) + slack
                        full = not want_top or filled == k
                        if full and (not want_top or abs(vt) - wm >= worst) and (not want_depth or vt - wm >= -dep):
                            continue
                        px, py, pz = _pose(pose, g, link, points[j, 0], points[j, 1], points[j, 2])
                        v = _field(px, py, pz, values, lower, upper, scale)
                        read[g] += 1
                        if -v > dep:
                            dep = -v
                        a = abs(v)
                        if want_top and (filled < k or a < worst):
                            at = filled if filled < k else worst_at
                            top_val[g, at], top_idx[g, at] = a, j
                            top_pt[g, at, 0], top_pt[g, at, 1], top_pt[g, at, 2] = px, py, pz
                            if filled < k:
                                filled += 1
                            if filled == k:  # the new K-th value
                                worst = -1.0
                                for u in range(k):
                                    if top_val[g, u] > worst:
                                        worst, worst_at = top_val[g, u], u
            depth[g] = dep if want_depth else 0.0
            if want_near and want_top:  # the SPF's exact cloud distances, each search from the last answer
                stack = np.empty(128, dtype=np.int64)
                stack_d = np.empty(128, dtype=np.float64)
                guess, total = 0, 0.0
                for u in range(k):
                    qx, qy, qz = top_pt[g, u, 0], top_pt[g, u, 1], top_pt[g, u, 2]
                    exact = False
                    if top_val[g, u] < b_size:  # near the surface: the cloud's cubes around it first
                        d2, exact = kdtree.nearest_in_buckets(qx, qy, qz, b_lo, b_size, b_dims, b_start, b_pts)
                    if not exact:
                        guess, d2 = kdtree.nearest_one(qx, qy, qz, guess, cloud, node_lo, node_hi, left, right,
                                                       start, end, stack, stack_d)
                    total += np.sqrt(d2)
                near[g] = total / k
        return depth, top_val, top_idx, top_pt, read, near


def link_pose_array(rotations: torch.Tensor, translations: torch.Tensor) -> np.ndarray:
    """(L, B, 3, 3) rotations and (L, B, 3) translations -> the (B, L, 12) float64 array
    the kernels read: [R row-major, t] per grasp and link, a grasp's links contiguous."""
    n_links, b = rotations.shape[:2]
    pose = torch.cat([rotations.detach().reshape(n_links, b, 9), translations.detach()], dim=-1)
    return pose.transpose(0, 1).to(torch.float64).contiguous().numpy()


def posed_extremes(layout, rotations: torch.Tensor, translations: torch.Tensor, grid, top_k: int | None,
                   erf: bool = True, cloud=None, counts: bool = False):
    """ERF depth and the SPF's Top-K of posed hands, posing and culling the points in the kernel.

    Args:
        layout: the hand's `ClusterLayout` (`HandModel.cluster_layout()`).
        rotations: (L, B, 3, 3) link rotations on the CPU (`HandPoints.link_rotations`).
        translations: (L, B, 3) link translations (`HandPoints.link_translations`), metres.
        grid: the object's `SDFGrid`.
        top_k: K of the SPF (None: no Top-K).
        erf: the deepest point is wanted (False: `depth` is zeros and the culling
            keeps only what the Top-K needs).
        cloud: the object's cloud as a compiled `kdtree.KDTree`
            (`objects.surface.cloud_tree`): the Top-K's mean distance to it (the SPF's
            Eq. 8 term) is searched in the kernel too. None: not searched.
        counts: also return how many points were looked up per grasp.

    Returns:
        depth (B,) = max_j ReLU(-sdf(p_j)) in the rotations' dtype (zeros without `erf`),
        and the K points of smallest |sdf| as `cull.Candidates` (values (B, K) = their
        |sdf|, index (B, K) into the N surface points, points (B, K, 3) where the kernel
        posed them, and with `cloud` near (B,), the mean over the K of each point's
        distance to its nearest cloud point), which `terms.spf_eff` takes as hand
        points and values; None without `top_k`. With `counts`, a third value: (B,)
        int64, the points whose grid value was read (the rest were culled).

    Raises:
        RuntimeError: numba is not available (check `available()` first).
    """
    if not _NUMBA:
        raise RuntimeError("effgrasp.energy.kernels needs numba")
    n = layout.points.shape[0]
    k = min(int(top_k), n) if top_k is not None else 1
    pose = link_pose_array(rotations, translations)
    values = grid.values.detach().cpu().numpy()
    lower = np.asarray(grid.lower, dtype=np.float64)
    upper = np.asarray(grid.upper, dtype=np.float64)
    res = np.array([values.shape[2], values.shape[1], values.shape[0]], dtype=np.float64)  # x, y, z
    scale = (res - 1.0) / np.maximum(upper - lower, 1e-12)
    kdtree.set_threads(torch.get_num_threads())
    tree = cloud if cloud is not None else _NO_CLOUD
    depth, top_val, top_idx, top_pt, read, near = _posed(
        pose, layout.points, layout.sphere_centres, layout.sphere_link, layout.sphere_radius,
        layout.sphere_children, layout.sub_centres, layout.sub_link, layout.sub_radius, layout.sub_members,
        layout.sub_offsets, values, lower, upper, scale, float(grid.lipschitz), cell_error(grid), SLACK,
        k, top_k is not None, bool(erf), *_cloud_arrays(tree), cloud is not None)
    dtype = rotations.dtype
    out = (torch.from_numpy(depth).to(dtype),
           None if top_k is None else Candidates(torch.from_numpy(top_val).to(dtype), torch.from_numpy(top_idx),
                                                 torch.from_numpy(top_pt).to(dtype),
                                                 torch.from_numpy(near).to(dtype) if cloud is not None else None))
    return (*out, torch.from_numpy(read)) if counts else out


def warm_up() -> None:
    """Load (or compile) the kernel for the argument types the guidance passes.

    The first call in a process loads numba's cached machine code and starts its thread
    pool: ~0.3-0.5 s on the 2-core CPU, a third of a 16-grasp guided `effgrasp-sample`
    at NFE 20 when it falls inside the sampling. A no-op without numba.
    """
    if not _NUMBA:
        return
    f64, i64 = np.zeros((1, 3)), np.zeros(1, dtype=np.int64)
    box = np.zeros(3), np.ones(3), np.ones(3)
    # The types `posed_extremes` passes: C-contiguous float64 tables and poses, int64
    # links and paddings, the grid's float32 values.
    _posed(np.zeros((1, 1, 12)), f64, f64, i64, np.zeros(1), np.zeros((1, 1), dtype=np.int64), f64, i64,
           np.zeros(1), np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1)), np.zeros((2, 2, 2), dtype=np.float32),
           *box, 1.0, 0.0, 0.0, 1, True, True, *_cloud_arrays(_NO_CLOUD), True)


def _cloud_arrays(tree) -> tuple:
    b = tree.buckets
    return (tree.points, tree.node_lo, tree.node_hi, tree.left, tree.right, tree.start, tree.end,
            b.lo, float(b.size), b.dims, b.start, b.points)


def warm_up_in_background() -> threading.Thread:
    """Start `warm_up` in a daemon thread, for callers with other set-up to do meanwhile
    (loading a checkpoint and an object); returns the thread (join it before timing)."""
    thread = threading.Thread(target=warm_up, name="effgrasp-kernel-warm-up", daemon=True)
    thread.start()
    return thread
