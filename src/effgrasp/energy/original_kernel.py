"""A compiled CPU path for DGA's original ERF and SPF (issue 12, item 3).

DGA's forms need every hand point's nearest object-cloud point: its distance (SPF) and
its normal, whose sign says whether the point is inside (ERF). Through SciPy's k-d tree
that search was the whole cost of the `original` variant, 18-25x the paper variant's.
This kernel gives the same nearest points (exact, ties aside) and skips, exactly, the
points that cannot change either term:

- **the compiled k-d tree** of `effgrasp.objects.kdtree`, searched point by point
  within a grasp and started from the previous point's nearest point (a hand's
  consecutive surface points lie millimetres apart, so the first guess prunes most of
  the tree);
- **two cell fields**: a near one (48^3 cells over the cloud's box padded by 5 cm,
  ~4 mm cells on a 10 cm object) and a far one (32^3 over the box padded by 25 cm).
  Per cell V (centre c, half-extents e, half-diagonal h, s the cloud point nearest to
  c, d_min = |c - s|) they store:
  - a lower bound on the cloud distance of every point of V: d_min - h;
  - the cloud points that can be nearest to some point of V: |x - c| <= d_min + 2 h
    (triangle inequality) and V not wholly on s's side of the bisector of x and s
    (a linear test over the cell's box). The lists drop, with the same test, every
    point that the cloud point nearest to one of V's eight corners rules out (the
    nearest point of any point is never ruled out by any other cloud point): 6.8
    points on average near the mug instead of 10.6. The near field keeps a list of
    at most `MAX_CANDIDATES` points, the far one of at most `FAR_CANDIDATES`: a point
    in such a cell scans only its list;
  - whether every candidate of the first two tests has V on the outer side of its
    tangent plane (min over V of (p - x) . n_x >= 0): then DGA's penetration is 0 in V.

  A point in a cell whose bound is >= the SPF threshold counts in no SPF, and one in a
  sign-safe cell has no ERF: a point in a cell that is both is not searched at all
  (one read of `CloudIndex.cell_codes`). Points outside both fields, or in a cell without a
  list, are searched in the tree.

Without autograd (`original_terms`) the kernel poses each hand's surface points itself
from the link poses, as `kernels.posed_extremes` does; `nearest_or_skip` (for callers
that differentiate) reads posed points.

Every bound is exact (no tolerance): the terms equal the search over every point to
float64 rounding; only a tie between two equally near cloud points can pick the other.
Building the index costs ~1 s per cloud on 2 cores (then cached, like the tree), so
`PhysicsEnergy` takes it once a cloud has been searched enough to repay that
(`index_when_worth_it`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..objects import kdtree
from . import kernels

__all__ = ["BUILD_AFTER_QUERIES", "CellField", "CloudIndex", "cloud_index", "index_when_worth_it",
           "nearest_or_skip", "original_terms"]

#: a cloud gets its index once this many hand points have been searched against it (in
#: the plain compiled tree until then): about the index's build time in tree searches on
#: 2 cores (~1 s at ~0.2 us each), so a cloud that is searched little never pays more
#: than twice what the better choice made in advance would have cost.
BUILD_AFTER_QUERIES = 1 << 22
#: cell fields: cells per axis, and padding around the cloud's box, metres. The near
#: field's cells (~4 mm on a 10 cm object) keep candidate lists of up to `MAX_CANDIDATES`
#: points, the far field's (~1.5 cm) of up to `FAR_CANDIDATES`: on random hands around
#: the mug, 9 % of the points lie in far cells that are not sign-safe, and their tree
#: searches (~165 ns each, the search ball centimetres wide) were half the kernel's time.
NEAR_CELLS, NEAR_PADDING = 48, 0.05
FAR_CELLS, FAR_PADDING = 32, 0.25
MAX_CANDIDATES = 48
#: most cells (per axis) beyond its centre's cell that a hand sub-sphere may reach and
#: still be skipped whole (`CloudIndex.ball_skips`; the ShadowHand's reach 1-4 near cells).
BALL_REACH = 4
#: `CloudIndex.cell_codes` of a cell whose points are skipped, and of one without a list.
SKIP, SEARCH = -1, -2
FAR_CANDIDATES = 64

numba = kernels.numba


@dataclass(frozen=True)
class CellField:
    """One grid of cells over a box around the cloud, with what each cell allows.

    Attributes:
        lo: (3,) lower corner, m; size: (3,) cell size, m.
        bound: (C, C, C) lower bound of the cloud distance of every point in the cell, m.
        sign_safe: (C, C, C) bool: DGA's penetration is 0 for every point in the cell.
        offsets: (C^3 + 1,) int32 start of each cell's candidate list in `candidates`;
            an empty list means "search the tree".
        candidates: (L,) leaf-order cloud points (uint16 for clouds of up to 65,535
            points, else int32) that can be nearest to a point of the cell (every one of
            them: the list is exact).
    """

    lo: np.ndarray
    size: np.ndarray
    bound: np.ndarray
    sign_safe: np.ndarray
    offsets: np.ndarray
    candidates: np.ndarray


@dataclass(frozen=True)
class CloudIndex:
    """A cloud's k-d tree and two cell fields, as the kernels read them (float64, C order).

    Attributes:
        tree: the cloud's `kdtree.KDTree` (its points in leaf order).
        normals: (P, 3) the points' outward unit normals, in the same order.
        near: the fine field over the cloud's box padded by `NEAR_PADDING`, with
            candidate lists.
        far: the coarse field over the box padded by `FAR_PADDING`, with candidate
            lists of up to `FAR_CANDIDATES` points.
    """

    tree: kdtree.KDTree
    normals: np.ndarray
    near: CellField
    far: CellField

    def ball_skips(self, threshold: float, erf: bool, spf: bool) -> tuple[np.ndarray, np.ndarray]:
        """(BALL_REACH + 1, C^3) bool per field (near, far): row k says that every cell
        within k cells (along each axis) of this one allows a skip (`cell_codes`), so that a
        ball reaching at most k cells beyond its centre's cell changes neither term.
        Kept per setting."""
        from scipy.ndimage import minimum_filter

        cache = vars(self).setdefault("_ball_skips", {})
        key = (float(threshold), bool(erf), bool(spf))
        if key not in cache:
            # Cells beyond the field count as not skippable: a ball leaving it is searched.
            cache[key] = tuple(np.ascontiguousarray(np.stack([
                minimum_filter(code == SKIP, size=2 * k + 1, mode="constant", cval=False).ravel()
                for k in range(BALL_REACH + 1)])) for code in self.cell_codes(threshold, erf, spf))
        return cache[key]

    def cell_codes(self, threshold: float, erf: bool, spf: bool) -> tuple[np.ndarray, np.ndarray]:
        """(C, C, C) int32 per field (near, far), what the kernels do with a point of the
        cell, in one read: `SKIP` (-1: its points change neither term computed, their
        bound being >= `threshold` when the SPF is, the cell sign-safe when the ERF
        is), `SEARCH` (-2: no list, the tree), else start << 8 | length of its list in
        `candidates`. Kept per setting (a few hundred kB)."""
        cache = vars(self).setdefault("_codes", {})
        key = (float(threshold), bool(erf), bool(spf))
        if key not in cache:
            out = []
            for f in (self.near, self.far):
                skip = (f.bound >= threshold if spf else np.ones(f.bound.shape, bool)) & (f.sign_safe if erf else True)
                start, length = f.offsets[:-1].astype(np.int64), np.diff(f.offsets).astype(np.int64)
                if start.max(initial=0) >= 1 << 23 or length.max(initial=0) > 255:
                    raise ValueError("cell lists too long for the kernels' codes (at most 2^23 entries, 255 per cell)")
                code = np.where(length > 0, (start << 8) | length, SEARCH)
                out.append(np.ascontiguousarray(np.where(skip.ravel(), SKIP, code).astype(np.int32).reshape(skip.shape)))
            cache[key] = tuple(out)
        return cache[key]


if kernels.available():

    @numba.njit(cache=True, inline="always")
    def _cell(qx, qy, qz, lo, size, cells):
        """Flat index of the cell holding the point, or -1 outside the field. (A point
        within float rounding of a cell's face may land in the neighbour: every bound and
        list holds for its closed cell, so that moves a term by rounding at most.)"""
        fx = (qx - lo[0]) * (1.0 / size[0])
        if not 0.0 <= fx < cells:  # each axis tested as it comes: most far points fail the first
            return -1
        fy = (qy - lo[1]) * (1.0 / size[1])
        if not 0.0 <= fy < cells:
            return -1
        fz = (qz - lo[2]) * (1.0 / size[2])
        if not 0.0 <= fz < cells:
            return -1
        return (int(fx) * cells + int(fy)) * cells + int(fz)

    @numba.njit(cache=True, inline="always")
    def _search(qx, qy, qz, guess, pts, lo, hi, left, right, start, end, stack, stack_d,
                near_lo, near_size, near_cells, near_code, near_candidates,
                far_lo, far_size, far_cells, far_code, far_candidates):
        """Nearest cloud point (leaf order) of q and its squared distance, or (-1, inf)
        where q's cell shows it changes neither term (`CloudIndex.cell_codes`)."""
        code, listed = SEARCH, near_candidates  # outside both fields: the tree
        c = _cell(qx, qy, qz, near_lo, near_size, near_cells)
        if c >= 0:
            code = near_code[c]
        else:
            c = _cell(qx, qy, qz, far_lo, far_size, far_cells)
            if c >= 0:
                code, listed = far_code[c], far_candidates
        if code == SKIP:
            return -1, np.inf
        first, last = (code >> 8, (code >> 8) + (code & 255)) if code >= 0 else (0, 0)
        if last > first:  # every point that can be nearest is in the cell's list
            at, d2 = -1, np.inf
            for k in range(first, last):
                i = listed[k]
                dx, dy, dz = pts[i, 0] - qx, pts[i, 1] - qy, pts[i, 2] - qz
                d = dx * dx + dy * dy + dz * dz
                if d < d2:
                    at, d2 = i, d
            return at, d2
        return kdtree.nearest_one(qx, qy, qz, guess, pts, lo, hi, left, right, start, end, stack, stack_d)

    @numba.njit(cache=True, inline="always")
    def _contribution(qx, qy, qz, at, d2, pts, nrm, threshold):
        """What hand point q with nearest cloud point `at` (squared distance d2) adds to
        DGA's terms: its penetration -(q - x) . n (the ERF takes the max) and its
        distance with a count of 1 when under `threshold` (the SPF's mean), else 0, 0."""
        signed = (qx - pts[at, 0]) * nrm[at, 0] + (qy - pts[at, 1]) * nrm[at, 1] + (qz - pts[at, 2]) * nrm[at, 2]
        d = np.sqrt(d2)
        return -signed, (d, 1.0) if d < threshold else (0.0, 0.0)

    @numba.njit(parallel=True, cache=True)
    def _terms(points, pts, nrm, lo, hi, left, right, start, end,
               near_lo, near_size, near_code, near_candidates,
               far_lo, far_size, far_code, far_candidates,
               threshold, want_erf, want_spf, want_index):  # pragma: no cover - compiled
        # points: (N, B, 3) point-major, as HandModel poses them; blocks of grasps keep the
        # reads in memory order while each grasp walks its points in order (warm start).
        n, b = points.shape[0], points.shape[1]
        near_cells, far_cells = near_code.shape[0], far_code.shape[0]
        ns, fs = near_code.ravel(), far_code.ravel()
        erf = np.zeros(b, dtype=np.float64)
        total = np.zeros(b, dtype=np.float64)
        count = np.zeros(b, dtype=np.float64)
        index = np.full((b, n) if want_index else (1, 1), -1, dtype=np.int64)
        block = 16
        for blk in numba.prange((b + block - 1) // block):
            g0, g1 = blk * block, min(b, (blk + 1) * block)
            guess = np.zeros(g1 - g0, dtype=np.int64)
            stack = np.empty(128, dtype=np.int64)
            stack_d = np.empty(128, dtype=np.float64)
            for j in range(n):
                for g in range(g0, g1):
                    qx, qy, qz = float(points[j, g, 0]), float(points[j, g, 1]), float(points[j, g, 2])
                    at, d2 = _search(qx, qy, qz, guess[g - g0], pts, lo, hi, left, right, start, end, stack, stack_d,
                                     near_lo, near_size, near_cells, ns, near_candidates,
                                     far_lo, far_size, far_cells, fs, far_candidates)
                    if at < 0:
                        continue
                    guess[g - g0] = at
                    if want_index:
                        index[g, j] = at
                    depth, (d, counted) = _contribution(qx, qy, qz, at, d2, pts, nrm, threshold)
                    if want_erf and depth > erf[g]:
                        erf[g] = depth
                    if want_spf:
                        total[g] += d
                        count[g] += counted
        return erf, total, count, index

    @numba.njit(parallel=True, cache=True)
    def _posed_terms(pose, local, sub_c, sub_l, sub_m, near_k, far_k, near_ball, far_ball, pts, nrm, lo, hi, left,
                     right, start, end, near_lo, near_size, near_code, near_candidates,
                     far_lo, far_size, far_code, far_candidates,
                     threshold, want_erf, want_spf):  # pragma: no cover - compiled
        # `_terms` with each grasp's points posed here from its link poses (B, L, 12) and
        # the link-frame points (N, 3), grasp by grasp (no posed-point buffer to write and
        # read back), sub-sphere by sub-sphere (`ClusterLayout`): a sub-sphere whose ball
        # reaches near_k[t] (far_k[t]) cells beyond its centre's cell, -1 for too far, is
        # skipped whole where near_ball[k] (far_ball[k]) says that every cell that close
        # allows a skip (`CloudIndex.ball_skips`).
        b, n_sub, n = pose.shape[0], sub_c.shape[0], local.shape[0]
        near_cells, far_cells = near_code.shape[0], far_code.shape[0]
        ns, fs = near_code.ravel(), far_code.ravel()
        erf = np.zeros(b, dtype=np.float64)
        total = np.zeros(b, dtype=np.float64)
        count = np.zeros(b, dtype=np.float64)
        for g in numba.prange(b):
            stack = np.empty(128, dtype=np.int64)
            stack_d = np.empty(128, dtype=np.float64)
            guess, e, tot, cnt = 0, 0.0, 0.0, 0.0
            for t in range(n_sub):
                link = sub_l[t]
                cx, cy, cz = kernels._pose(pose, g, link, sub_c[t, 0], sub_c[t, 1], sub_c[t, 2])
                c = _cell(cx, cy, cz, near_lo, near_size, near_cells)
                if c >= 0:
                    if near_k[t] >= 0 and near_ball[near_k[t], c]:
                        continue
                else:
                    c = _cell(cx, cy, cz, far_lo, far_size, far_cells)
                    if c >= 0 and far_k[t] >= 0 and far_ball[far_k[t], c]:
                        continue
                for m in range(sub_m.shape[1]):
                    j = sub_m[t, m]
                    if j >= n:
                        break
                    qx, qy, qz = kernels._pose(pose, g, link, local[j, 0], local[j, 1], local[j, 2])
                    at, d2 = _search(qx, qy, qz, guess, pts, lo, hi, left, right, start, end, stack, stack_d,
                                     near_lo, near_size, near_cells, ns, near_candidates,
                                     far_lo, far_size, far_cells, fs, far_candidates)
                    if at < 0:
                        continue
                    guess = at
                    depth, (d, counted) = _contribution(qx, qy, qz, at, d2, pts, nrm, threshold)
                    if want_erf and depth > e:
                        e = depth
                    if want_spf:
                        tot += d
                        cnt += counted
            erf[g], total[g], count[g] = e, tot, cnt
        return erf, total, count

    @numba.njit(cache=True, inline="always")
    def _may_be_nearest(i, X, Y, Z, SQ, cx, cy, cz, reach2, sx, sy, sz, s2, e0, e1, e2):
        """Whether cloud point i can be the nearest of some point of the cell (centre c,
        half-extents e), given s, the cloud point nearest to c (branch-free: vectorises)."""
        dx, dy, dz = X[i] - cx, Y[i] - cy, Z[i] - cz
        # Farther from every point of the cell than s is (triangle inequality) ...
        near = dx * dx + dy * dy + dz * dz <= reach2
        # ... or the whole cell on s's side of the bisector of x and s: |p - x|^2 <=
        # |p - s|^2 iff 2 p . (s - x) <= |s|^2 - |x|^2, whose minimum over the cell is at
        # its centre less the half-extents times |s - x| per axis.
        u0, u1, u2 = sx - X[i], sy - Y[i], sz - Z[i]
        lowest = cx * u0 + cy * u1 + cz * u2 - (e0 * abs(u0) + e1 * abs(u1) + e2 * abs(u2))
        return near & (lowest <= 0.5 * (s2 - SQ[i]) + 1e-12)

    @numba.njit(parallel=True, cache=True)
    def _field(X, Y, Z, NX, NY, NZ, SQ, ids, lo, size, cells, nearest, nearest_at, corner_at, cap):  # pragma: no cover
        # X..SQ: the cloud as columns sorted by x (SQ = |x|^2), ids: each one's leaf-order
        # index; nearest, nearest_at: (C^3,) distance from each cell centre to the cloud
        # and the sorted position of the point there (flat x-major order). Returns per
        # cell the distance bound, the sign flag, and the number of candidates with the
        # first `cap` of them (leaf order).
        e0, e1, e2 = 0.5 * size[0], 0.5 * size[1], 0.5 * size[2]
        h = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        total = cells * cells * cells
        bound = np.empty(total, dtype=np.float64)
        safe = np.zeros(total, dtype=np.bool_)
        found = np.zeros(total, dtype=np.int64)
        listed = np.empty((total if cap > 0 else 1, max(cap, 1)), dtype=np.int64)
        for c in numba.prange(total):
            ix, rest = c // (cells * cells), c % (cells * cells)
            iy, iz = rest // cells, rest % cells
            cx = lo[0] + (ix + 0.5) * size[0]
            cy = lo[1] + (iy + 0.5) * size[1]
            cz = lo[2] + (iz + 0.5) * size[2]
            dmin = nearest[c]
            bound[c] = dmin - h
            reach = dmin + 2.0 * h
            reach2 = reach * reach
            s = nearest_at[c]
            sx, sy, sz, s2 = X[s], Y[s], Z[s], SQ[s]
            count, bad = 0, 0
            # Over every point, branch-free, so that it vectorises (a loop over the x-range
            # within reach, found by bisection, measured 2.7x slower on far cells).
            for i in range(X.shape[0]):
                may = _may_be_nearest(i, X, Y, Z, SQ, cx, cy, cz, reach2, sx, sy, sz, s2, e0, e1, e2)
                # min over the cell of (p - x) . n < 0: DGA's sign may call a point inside
                dx, dy, dz = X[i] - cx, Y[i] - cy, Z[i] - cz
                behind = -(dx * NX[i] + dy * NY[i] + dz * NZ[i]) - (
                    e0 * abs(NX[i]) + e1 * abs(NY[i]) + e2 * abs(NZ[i])) < 0.0
                count += may
                bad += may & behind
            safe[c] = dmin - h > 0.0 and bad == 0  # a cell touching the cloud is never safe
            found[c] = count
            if cap > 0 and count <= 4 * cap:  # the corner sites below may bring the list under cap
                m, over = 0, False
                # few candidates: only the x-range within reach is read (widened by a
                # rounding margin, and the count taken from what was written, so that a
                # list never holds an unwritten slot)
                slack = 1e-9 * (1.0 + abs(cx) + reach)
                first = np.searchsorted(X, cx - reach - slack)
                last = np.searchsorted(X, cx + reach + slack, side="right")
                for i in range(first, last):
                    if _may_be_nearest(i, X, Y, Z, SQ, cx, cy, cz, reach2, sx, sy, sz, s2, e0, e1, e2):
                        # The cloud points nearest to the cell's eight corners are sites too:
                        # a point is dropped when the whole cell is nearer to one of them.
                        keep = True
                        for corner in range(8):
                            q = corner_at[((ix + (corner >> 2)) * (cells + 1) + iy + ((corner >> 1) & 1)) * (cells + 1)
                                          + iz + (corner & 1)]
                            if not _may_be_nearest(i, X, Y, Z, SQ, cx, cy, cz, np.inf, X[q], Y[q], Z[q], SQ[q],
                                                   e0, e1, e2):
                                keep = False
                                break
                        if keep:
                            if m == cap:
                                over = True
                                break
                            listed[c, m] = ids[i]
                            m += 1
                found[c] = cap + 1 if over else m
        return bound, safe, found, listed


def _cell_field(points: np.ndarray, normals: np.ndarray, padding: float, cells: int, cap: int) -> CellField:
    """The field over `points`' box padded by `padding`, `cells` per axis, lists up to `cap`."""
    from scipy.spatial import cKDTree

    lo = points.min(axis=0) - padding
    size = (points.max(axis=0) + padding - lo) / cells
    axis = [lo[a] + (np.arange(cells) + 0.5) * size[a] for a in range(3)]
    centres = np.stack(np.meshgrid(*axis, indexing="ij"), axis=-1).reshape(-1, 3)
    by_x = np.argsort(points[:, 0], kind="stable")
    sorted_points, sorted_normals = points[by_x], normals[by_x]
    search = cKDTree(sorted_points)
    nearest, at = search.query(centres, k=1, workers=-1)
    edges = [lo[a] + np.arange(cells + 1) * size[a] for a in range(3)]
    _, corner_at = search.query(np.stack(np.meshgrid(*edges, indexing="ij"), axis=-1).reshape(-1, 3), k=1, workers=-1)
    columns = [np.ascontiguousarray(a) for a in (*sorted_points.T, *sorted_normals.T)]
    bound, safe, found, listed = _field(*columns, np.einsum("ij,ij->i", sorted_points, sorted_points),
                                        by_x.astype(np.int64), lo, size, cells, np.ascontiguousarray(nearest),
                                        np.ascontiguousarray(at, dtype=np.int64),
                                        np.ascontiguousarray(corner_at, dtype=np.int64), cap)
    counts = np.where(found <= cap, found, 0) if cap > 0 else np.zeros_like(found)
    offsets = np.zeros(found.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    candidates = listed[np.arange(max(cap, 1))[None, :] < counts[:, None]] if cap > 0 else np.zeros(0, np.int64)
    shape = (cells, cells, cells)
    # Compact (uint16 points where the cloud allows, int32 offsets): the near field's lists
    # are read once per hand point near the object, and at 2.5 MB they missed the L2 cache.
    index_type = np.uint16 if len(points) <= np.iinfo(np.uint16).max else np.int32
    return CellField(lo, size, bound.reshape(shape), safe.reshape(shape), offsets.astype(np.int32),
                     np.ascontiguousarray(candidates, dtype=index_type))


def _build(points: np.ndarray, normals: np.ndarray) -> CloudIndex:
    tree = kdtree.build(points)
    # Fields over the leaf-ordered cloud, so candidate lists index the kernels' arrays.
    nrm = np.ascontiguousarray(normals[tree.order])
    near = _cell_field(tree.points, nrm, NEAR_PADDING, NEAR_CELLS, MAX_CANDIDATES)
    far = _cell_field(tree.points, nrm, FAR_PADDING, FAR_CELLS, FAR_CANDIDATES)
    return CloudIndex(tree, nrm, near, far)


_INDEXES: dict[tuple, tuple[torch.Tensor, torch.Tensor, CloudIndex]] = {}
_SEARCHED: dict[tuple, tuple[torch.Tensor, torch.Tensor, int]] = {}


def _key(points: torch.Tensor, normals: torch.Tensor) -> tuple:
    return tuple((t.data_ptr(), t._version, tuple(t.shape), str(t.dtype), str(t.device)) for t in (points, normals))


def index_when_worth_it(points: torch.Tensor, normals: torch.Tensor, n_queries: int) -> CloudIndex | None:
    """The cloud's index if it has one or has now earned one, else None (search every
    point in the plain tree).

    Counts the hand points searched against each cloud; at `BUILD_AFTER_QUERIES` the
    index is built (~1 s), and every later call takes it.

    Args:
        points: (P, 3) object cloud; normals: (P, 3) its outward unit normals.
        n_queries: hand points this call searches.
    """
    key = _key(points, normals)
    if key in _INDEXES:
        return _INDEXES[key][2]
    seen = _SEARCHED.get(key, (points, normals, 0))[2] + int(n_queries)
    if seen < BUILD_AFTER_QUERIES:
        if key not in _SEARCHED and len(_SEARCHED) >= 64:
            _SEARCHED.pop(next(iter(_SEARCHED)))
        _SEARCHED[key] = (points, normals, seen)  # holds the tensors: their storage is not reused
        return None
    _SEARCHED.pop(key, None)
    return cloud_index(points, normals)


def cloud_index(points: torch.Tensor, normals: torch.Tensor) -> CloudIndex:
    """The index of a cloud, built once and kept for the guidance's many calls on it.

    Keyed like `objects.surface`'s k-d trees: both tensors' storage, version counter and
    shape; the entry holds the tensors, so their storage cannot be reused by another cloud
    while it lives.

    Args:
        points: (P, 3) object cloud; normals: (P, 3) its outward unit normals.
    """
    if not kernels.available():
        raise RuntimeError("effgrasp.energy.original_kernel needs numba")
    key = _key(points, normals)
    entry = _INDEXES.get(key)
    if entry is None:
        if len(_INDEXES) >= 8:
            _INDEXES.pop(next(iter(_INDEXES)))
        cloud = points.detach().double().cpu().numpy()
        unit = normals.detach().double().cpu().numpy()
        entry = _INDEXES[key] = (points, normals, _build(cloud, unit))
    return entry[2]


def _run(surface: torch.Tensor, index: CloudIndex, threshold: float, erf: bool, spf: bool, want_index: bool):
    lead, n = surface.shape[:-2], surface.shape[-2]
    flat = surface.detach().reshape(-1, n, 3)
    kdtree.set_threads(torch.get_num_threads())
    array = flat.transpose(0, 1).numpy()  # (N, B, 3): the posed points' own layout
    t, near, far = index.tree, index.near, index.far
    near_code, far_code = index.cell_codes(float(threshold), erf, spf)
    return lead, _terms(array, t.points, index.normals, t.node_lo, t.node_hi, t.left, t.right, t.start, t.end,
                        near.lo, near.size, near_code, near.candidates,
                        far.lo, far.size, far_code, far.candidates, float(threshold), erf, spf, want_index)


def original_terms(layout, rotations: torch.Tensor, translations: torch.Tensor, index: CloudIndex,
                   threshold: float, erf: bool = True, spf: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """DGA's ERF and SPF of posed hands, without autograd (`terms.erf_original`, `spf_original`).

    The kernel poses each hand's surface points itself, as `kernels.posed_extremes` does.

    Args:
        layout: the hand's `ClusterLayout` (`HandModel.cluster_layout()`).
        rotations: (L, B, 3, 3) link rotations on the CPU (`HandPoints.link_rotations`).
        translations: (L, B, 3) link translations (`HandPoints.link_translations`), metres.
        index: the object cloud's `cloud_index`.
        threshold: the SPF's distance threshold, m (DGA: 0.02).
        erf, spf: which terms to compute (the other is returned as zeros).

    Returns:
        erf (B,) = max_j ReLU(-(p_j - x_j) . n_j) and spf (B,) = mean distance of the
        points nearer than `threshold` (sum / (count + 1e-5)), in the rotations' dtype.
    """
    kdtree.set_threads(torch.get_num_threads())
    pose = kernels.link_pose_array(rotations, translations)
    t, near, far = index.tree, index.near, index.far
    near_code, far_code = index.cell_codes(float(threshold), erf, spf)
    near_ball, far_ball = index.ball_skips(float(threshold), erf, spf)

    def reach(field: CellField) -> np.ndarray:  # cells beyond its centre's that each sub-sphere reaches
        k = np.ceil(layout.sub_radius / field.size.min()).astype(np.int64)
        return np.where(k <= BALL_REACH, k, -1)

    e, total, count = _posed_terms(pose, layout.points, layout.sub_centres, layout.sub_link, layout.sub_members,
                                   reach(near), reach(far), near_ball, far_ball, t.points, index.normals, t.node_lo,
                                   t.node_hi, t.left, t.right, t.start, t.end, near.lo, near.size, near_code,
                                   near.candidates, far.lo, far.size, far_code, far.candidates,
                                   float(threshold), erf, spf)
    as_out = lambda a: torch.from_numpy(a).to(rotations.dtype)  # noqa: E731
    return as_out(e), as_out(total / (count + 1e-5))


def nearest_or_skip(surface: torch.Tensor, index: CloudIndex, threshold: float, erf: bool = True,
                    spf: bool = True) -> torch.Tensor:
    """Each hand point's nearest cloud point, or -1 where it cannot change the terms.

    For callers that differentiate the terms: recomputing them in torch from these
    indices over the points >= 0 gives the same values and gradients as the search over
    every point (a skipped point has zero ERF and no SPF weight).

    Args:
        surface: (..., N, 3) hand surface points on the CPU.
        index: the object cloud's `cloud_index`.
        threshold, erf, spf: as in `original_terms`.

    Returns:
        (..., N) int64 index into the cloud (its original order), -1 for skipped points.
    """
    lead, (_, _, _, found) = _run(surface, index, threshold, erf, spf, True)
    out = torch.from_numpy(found)
    kept = out >= 0
    out[kept] = torch.from_numpy(index.tree.order)[out[kept]]
    return out.reshape(*lead, surface.shape[-2])
