"""A compiled k-d tree for nearest-cloud-point queries on the CPU (numba).

SciPy's `cKDTree.query` costs ~0.3-0.6 us per query against a 4,096-point object cloud
on the 2-core CPU, most of it per-query overhead; the energies' searches are many small
ones (the SPF's Top-K points, every hand point for DGA's forms). This tree (median
splits on the longest axis, tight node boxes, leaves of 8 points, nearer child first)
answers the same queries exactly in ~0.1-0.2 us, and faster still when each query
starts from a nearby query's answer: consecutive hand surface points lie millimetres
apart, so `query` starts each from the previous one's nearest point, which prunes most
of the tree.

`available()` is False without numba; `effgrasp.objects.surface.nearest_points` then
keeps SciPy's tree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Buckets", "KDTree", "available", "build", "query", "set_threads"]

try:  # numba compiles on first use (cached on disk afterwards)
    import numba

    _NUMBA = True
except Exception:  # noqa: BLE001 - any import failure means: use SciPy
    numba = None
    _NUMBA = False

#: points per leaf (4-16 measured within 15 % of each other; 8 fastest on near-surface hands)
LEAF_SIZE = 8


def available() -> bool:
    """Whether the compiled tree can run here."""
    return _NUMBA


def set_threads(threads: int) -> None:
    """Run numba's parallel loops (this tree's and the energy kernels') on `threads`
    threads, within numba's pool (callers pass torch's thread count, so the compiled
    parts use the cores torch was told to). A no-op without numba."""
    if _NUMBA:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


@dataclass(frozen=True)
class KDTree:
    """A cloud's k-d tree as the compiled search reads it (float64 / int64, C order).

    Attributes:
        points: (P, 3) cloud points in leaf order.
        order: (P,) original index of each leaf-ordered point.
        node_lo, node_hi: (M, 3) tight box of each node.
        left, right: (M,) child nodes (-1 at a leaf).
        start, end: (M,) a leaf's range in `points`.
        buckets: the same points binned in a uniform grid (`Buckets`), for queries near
            the cloud (`nearest_in_buckets`).
    """

    points: np.ndarray
    order: np.ndarray
    node_lo: np.ndarray
    node_hi: np.ndarray
    left: np.ndarray
    right: np.ndarray
    start: np.ndarray
    end: np.ndarray
    buckets: "Buckets"


@dataclass(frozen=True)
class Buckets:
    """A cloud's points binned in cubes of side `size` over its box, for exact queries
    near the cloud: the 27 cubes around a query hold every point within `size` of it.

    Attributes:
        lo: (3,) the grid's lowest corner, m; size: the cubes' side, m (twice the
            cloud's median spacing); dims: (3,) int64 cubes per axis (x, y, z).
        start: (prod(dims) + 1,) int64 each cube's first point in `points` (x-major).
        points: (P, 3) the cloud's points, cube by cube.
    """

    lo: np.ndarray
    size: float
    dims: np.ndarray
    start: np.ndarray
    points: np.ndarray


def _buckets(points: np.ndarray) -> Buckets:
    """Bin a (P, 3) cloud; the cube side is twice the median nearest-neighbour spacing of
    up to 256 of its points (so a query on the surface usually finds its nearest point
    within one cube)."""
    pick = points[np.linspace(0, len(points) - 1, min(256, len(points))).astype(np.int64)]
    if len(points) > 1:
        d2 = ((pick[:, None, :] - points[None, :, :]) ** 2).sum(-1)
        d2[d2 == 0.0] = np.inf  # the point itself (and exact duplicates)
        spacing = float(np.median(np.sqrt(d2.min(axis=1))))
    else:
        spacing = 0.0
    extent = float((points.max(axis=0) - points.min(axis=0)).max())
    if not np.isfinite(spacing) or spacing <= 0.0:
        spacing = max(extent, 1e-3)
    size = max(2.0 * spacing, extent / 256.0, 1e-6)  # at most 256 cubes per axis
    lo = points.min(axis=0)
    dims = np.maximum(np.floor((points.max(axis=0) - lo) / size).astype(np.int64) + 1, 1)
    cell = np.minimum(np.floor((points - lo) / size).astype(np.int64), dims - 1)
    flat = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(flat, kind="stable")
    start = np.zeros(int(dims.prod()) + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=int(dims.prod())), out=start[1:])
    return Buckets(lo, size, dims, start, np.ascontiguousarray(points[order]))


def build(points: np.ndarray, leaf_size: int = LEAF_SIZE) -> KDTree:
    """Build the tree of a (P, 3) cloud (P >= 1): ~10 ms for 4,096 points."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points must have shape (P, 3) with P >= 1, got {points.shape}")
    lo, hi, left, right, start, end, leaves = [], [], [], [], [], [], []

    def node(idx: np.ndarray) -> int:
        at = len(lo)
        sub = points[idx]
        lo.append(sub.min(axis=0))
        hi.append(sub.max(axis=0))
        left.append(-1)
        right.append(-1)
        start.append(len(leaves))
        end.append(len(leaves))
        if len(idx) <= leaf_size:
            leaves.extend(idx.tolist())
            end[at] = len(leaves)
            return at
        axis = int(np.argmax(hi[at] - lo[at]))
        split = np.argsort(sub[:, axis], kind="stable")
        half = len(idx) // 2
        left[at] = node(idx[split[:half]])
        right[at] = node(idx[split[half:]])
        return at

    node(np.arange(points.shape[0]))
    order = np.asarray(leaves, dtype=np.int64)
    as_int = lambda v: np.asarray(v, dtype=np.int64)  # noqa: E731
    return KDTree(np.ascontiguousarray(points[order]), order, np.asarray(lo), np.asarray(hi), as_int(left),
                  as_int(right), as_int(start), as_int(end), _buckets(points))


if _NUMBA:
    # Plain compiled functions, not inlined into their callers' numba IR: inlined, the
    # searches made the energy kernel's first compile 29 s instead of 22 s, for the same
    # run time (measured on the 2-core CPU).

    @numba.njit(cache=True)
    def _box_distance2(qx, qy, qz, lo, hi, n):
        d = 0.0
        t = max(lo[n, 0] - qx, qx - hi[n, 0], 0.0)
        d += t * t
        t = max(lo[n, 1] - qy, qy - hi[n, 1], 0.0)
        d += t * t
        t = max(lo[n, 2] - qz, qz - hi[n, 2], 0.0)
        d += t * t
        return d

    @numba.njit(cache=True)
    def nearest_in_buckets(qx, qy, qz, lo, size, dims, start, pts):
        """Squared distance from q to its nearest cloud point among the 27 cubes around
        q's (`Buckets`), and whether that is exact: it is when that distance is <= the
        cube side, since every point outside the 27 cubes lies farther than that."""
        fx, fy, fz = (qx - lo[0]) / size, (qy - lo[1]) / size, (qz - lo[2]) / size
        if not (0.0 <= fx < dims[0] and 0.0 <= fy < dims[1] and 0.0 <= fz < dims[2]):
            return np.inf, False
        ix, iy, iz = int(fx), int(fy), int(fz)
        best = np.inf
        for a in range(max(ix - 1, 0), min(ix + 2, dims[0])):
            for b in range(max(iy - 1, 0), min(iy + 2, dims[1])):
                row = (a * dims[1] + b) * dims[2]
                for i in range(start[row + max(iz - 1, 0)], start[row + min(iz + 2, dims[2])]):
                    dx, dy, dz = pts[i, 0] - qx, pts[i, 1] - qy, pts[i, 2] - qz
                    d = dx * dx + dy * dy + dz * dz
                    if d < best:
                        best = d
        return best, best <= size * size

    @numba.njit(cache=True)
    def nearest_one(qx, qy, qz, guess, pts, lo, hi, left, right, start, end, stack, stack_d):
        """Exact nearest cloud point (leaf order) of q and its squared distance, searched
        from `guess` (any leaf-order point: the nearer, the fewer nodes are opened).
        `stack`, `stack_d`: scratch arrays of >= 2 x the tree's depth."""
        dx, dy, dz = pts[guess, 0] - qx, pts[guess, 1] - qy, pts[guess, 2] - qz
        best, at = dx * dx + dy * dy + dz * dz, guess
        stack[0], stack_d[0], top = 0, 0.0, 1
        while top > 0:
            top -= 1
            node = stack[top]
            if stack_d[top] >= best:
                continue
            a = left[node]
            if a < 0:
                for i in range(start[node], end[node]):
                    dx, dy, dz = pts[i, 0] - qx, pts[i, 1] - qy, pts[i, 2] - qz
                    d = dx * dx + dy * dy + dz * dz
                    if d < best:
                        best, at = d, i
                continue
            b = right[node]
            da = _box_distance2(qx, qy, qz, lo, hi, a)
            db = _box_distance2(qx, qy, qz, lo, hi, b)
            if da > db:  # push the farther child first: the nearer one is searched first
                a, b, da, db = b, a, db, da
            if db < best:
                stack[top], stack_d[top] = b, db
                top += 1
            if da < best:
                stack[top], stack_d[top] = a, da
                top += 1
        return at, best

    @numba.njit(parallel=True, cache=True)
    def _query(queries, pts, lo, hi, left, right, start, end, order):  # pragma: no cover - compiled
        m = queries.shape[0]
        out = np.empty(m, dtype=np.int64)
        chunk = 256  # each chunk's queries in order, each from the previous one's answer
        for c in numba.prange((m + chunk - 1) // chunk):
            stack = np.empty(128, dtype=np.int64)
            stack_d = np.empty(128, dtype=np.float64)
            guess = 0
            for q in range(c * chunk, min(m, (c + 1) * chunk)):
                guess, _ = nearest_one(queries[q, 0], queries[q, 1], queries[q, 2], guess, pts, lo, hi, left, right,
                                       start, end, stack, stack_d)
                out[q] = order[guess]
        return out


def query(tree: KDTree, queries: np.ndarray, threads: int | None = None) -> np.ndarray:
    """Index (original order) of each query's nearest cloud point; exact (a tie may pick
    either point).

    Args:
        tree: from `build`.
        queries: (M, 3) points.
        threads: numba threads (default: numba's own setting).

    Returns:
        (M,) int64.
    """
    if not _NUMBA:
        raise RuntimeError("effgrasp.objects.kdtree needs numba")
    queries = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    if threads is not None:
        set_threads(threads)
    return _query(queries, tree.points, tree.node_lo, tree.node_hi, tree.left, tree.right, tree.start, tree.end,
                  tree.order)
