"""A compiled CPU path for DGA's original ERF and SPF (issue 12, item 3).

DGA's forms need every hand point's nearest object-cloud point: its distance (SPF) and
its normal, whose sign says whether the point is inside (ERF). Through SciPy's k-d tree
that search was the whole cost of the `original` variant, 18-25x the paper variant's.
This kernel gives the same nearest points (exact, ties aside) and skips, exactly, the
points that cannot change either term, with a per-cloud `CloudIndex`
(`effgrasp.energy.nearest_index`, which says what it holds):

- **the compiled k-d tree** of `effgrasp.objects.kdtree`, searched point by point
  within a grasp and started from the previous point's nearest point (a hand's
  consecutive surface points lie millimetres apart, so the first guess prunes most of
  the tree);
- **two cell fields** (near and far) whose cells bound the cloud distance of their
  points, say whether DGA's penetration is 0 in them (sign-safe), and list the cloud
  points that can be nearest to them.

  A point in a cell whose bound is >= the SPF threshold counts in no SPF, and one in a
  sign-safe cell has no ERF: a point in a cell that is both is not searched at all
  (one read of `CloudIndex.cell_codes`). Points outside both fields, or in a cell without a
  list, are searched in the tree.

The compiled loops are in `effgrasp.energy.original_search`; this module keeps the
indexes per cloud and converts the tensors. Without autograd (`original_terms`) the
kernel poses each hand's surface points itself from the link poses, as
`kernels.posed_extremes` does; `nearest_or_skip` (for callers that differentiate) reads
posed points.

Every bound is exact (no tolerance): the terms equal the search over every point to
float64 rounding; only a tie between two equally near cloud points can pick the other.
Building the index costs ~1 s per cloud on 2 cores (then cached, like the tree), so
`PhysicsEnergy` takes it once a cloud has been searched enough to repay that
(`index_when_worth_it`).
"""

from __future__ import annotations

import numpy as np
import torch

from ..objects import kdtree
from . import kernels
from . import original_search  # the compiled loops (defined where numba is), looked up at call time
# The index's types and constants are re-exported: they were defined here first.
from .nearest_index import (BALL_REACH, FAR_CANDIDATES, FAR_CELLS, FAR_PADDING, MAX_CANDIDATES,  # noqa: F401
                            NEAR_CELLS, NEAR_PADDING, SEARCH, SKIP, CellField, CloudIndex, build_cloud_index)

__all__ = ["BUILD_AFTER_QUERIES", "CellField", "CloudIndex", "cloud_index", "index_when_worth_it",
           "nearest_or_skip", "original_terms"]

#: a cloud gets its index once this many hand points have been searched against it (in
#: the plain compiled tree until then): about the index's build time in tree searches on
#: 2 cores (~1 s at ~0.2 us each), so a cloud that is searched little never pays more
#: than twice what the better choice made in advance would have cost.
BUILD_AFTER_QUERIES = 1 << 22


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
        entry = _INDEXES[key] = (points, normals, build_cloud_index(cloud, unit))
    return entry[2]


def _run(surface: torch.Tensor, index: CloudIndex, threshold: float, erf: bool, spf: bool, want_index: bool):
    lead, n = surface.shape[:-2], surface.shape[-2]
    flat = surface.detach().reshape(-1, n, 3)
    kdtree.set_threads(torch.get_num_threads())
    array = flat.transpose(0, 1).numpy()  # (N, B, 3): the posed points' own layout
    t, near, far = index.tree, index.near, index.far
    near_code, far_code = index.cell_codes(float(threshold), erf, spf)
    return lead, original_search.point_terms(
        array, t.points, index.normals, t.node_lo, t.node_hi, t.left, t.right, t.start, t.end,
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

    e, total, count = original_search.posed_terms(
        pose, layout.points, layout.sub_centres, layout.sub_link, layout.sub_members,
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
