"""The index of an object cloud behind the compiled nearest-point search of DGA's forms.

`CloudIndex` holds the cloud's compiled k-d tree (`effgrasp.objects.kdtree`) and **two
cell fields**: a near one (48^3 cells over the cloud's box padded by 5 cm, ~4 mm cells
on a 10 cm object) and a far one (32^3 over the box padded by 25 cm). Per cell V (centre
c, half-extents e, half-diagonal h, s the cloud point nearest to c, d_min = |c - s|)
they store:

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

Every bound is exact (no tolerance). `build_cloud_index` builds one (~1 s per cloud on
2 cores); `effgrasp.energy.original_kernel` caches them per cloud and searches them
(`effgrasp.energy.original_search`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..objects import kdtree
from . import kernels

__all__ = ["BALL_REACH", "FAR_CANDIDATES", "FAR_CELLS", "FAR_PADDING", "MAX_CANDIDATES", "NEAR_CELLS",
           "NEAR_PADDING", "SEARCH", "SKIP", "CellField", "CloudIndex", "build_cloud_index"]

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


def build_cloud_index(points: np.ndarray, normals: np.ndarray) -> CloudIndex:
    """The k-d tree and both cell fields of a cloud (needs numba; ~1 s on 2 cores).

    Args:
        points: (P, 3) float64 object cloud; normals: (P, 3) its outward unit normals.

    Returns:
        CloudIndex, its arrays in the tree's leaf order.
    """
    tree = kdtree.build(points)
    # Fields over the leaf-ordered cloud, so candidate lists index the kernels' arrays.
    nrm = np.ascontiguousarray(normals[tree.order])
    near = _cell_field(tree.points, nrm, NEAR_PADDING, NEAR_CELLS, MAX_CANDIDATES)
    far = _cell_field(tree.points, nrm, FAR_PADDING, FAR_CELLS, FAR_CANDIDATES)
    return CloudIndex(tree, nrm, near, far)
