"""The compiled loops of DGA's original ERF and SPF over a `CloudIndex`.

Per hand point: the cell it falls in (near field first, then far) says in one read
whether it can change either term (`CloudIndex.cell_codes`); if it can, its nearest
cloud point comes from the cell's candidate list or, without one, from the k-d tree,
started from the previous point's nearest point (a hand's consecutive surface points
lie millimetres apart, so the first guess prunes most of the tree). `point_terms` reads
posed points; `posed_terms` poses each grasp's points itself from its link poses and
skips whole hand sub-spheres. The Python entry points are in
`effgrasp.energy.original_kernel`.
"""

from __future__ import annotations

import numpy as np

from ..objects import kdtree
from . import kernels
from .nearest_index import SEARCH, SKIP

__all__ = ["point_terms", "posed_terms"]

numba = kernels.numba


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
    def point_terms(points, pts, nrm, lo, hi, left, right, start, end,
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
    def posed_terms(pose, local, sub_c, sub_l, sub_m, near_k, far_k, near_ball, far_ball, pts, nrm, lo, hi, left,
                     right, start, end, near_lo, near_size, near_code, near_candidates,
                     far_lo, far_size, far_code, far_candidates,
                     threshold, want_erf, want_spf):  # pragma: no cover - compiled
        # `point_terms` with each grasp's points posed here from its link poses (B, L, 12) and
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
