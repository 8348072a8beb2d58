"""Exact culling of the SDF lookups behind the ERF and the SPF's Top-K (paper Eqs. 7-8).

The ERF needs the deepest hand point and the SPF the K hand points of smallest |SDF|;
neither needs the SDF of a hand point that is provably neither. The hand's surface
points are grouped in small clusters with bounding spheres (`HandModel.sphere_radius`,
centre c, radius r), and the SDF field the object answers with is L-Lipschitz
everywhere (`SDFGrid.lipschitz`, sqrt(3) for an exact grid; this includes the
extension outside the grid's box), so for every member p of a cluster

    sdf(c) - L r  <=  sdf(p)  <=  sdf(c) + L r.

One lookup per cluster centre then bounds all of its members:

1. Pass 1, per grasp: the clusters in increasing order of their |SDF| upper bound
   until they hold K points. Their points are looked up; the K-th smallest |SDF| among
   them, T, is an upper bound of the true K-th smallest, and their deepest point's
   depth a lower bound of the ERF.
2. Pass 2: every other cluster whose |SDF| lower bound is <= T (it may hold a Top-K
   point), or whose SDF lower bound is below minus the ERF found so far (it may hold a
   deeper point), is refined the same way through its sub-spheres (at most 8 points,
   `HandModel.subsphere_radius`); the points of the sub-spheres that pass are looked
   up, and those that turn out to be Top-K candidates (|SDF| <= T) or deeper than the
   ERF so far are returned.

Points of the remaining clusters are provably not in the Top-K (their |SDF| > T) and
not deeper than the deepest point found: the ERF's max and the SPF's Top-K over the
candidates equal those over all points, with the same lookups (the grid is
interpolated at exactly the same coordinates, so the values agree bit for bit with
`obj.sdf(surface)`). Issue 12 tightened the bounds: within the grid's box a ball's
widening is min(L r, r + 2 e) (`_widening`), members are bounded by their own fixed
distance to their sub-sphere's centre before any lookup, and spheres or sub-spheres
wholly inside the object bound the ERF from below. A
far-away hand is no special case: pass 1 always covers K points, wherever the hand is.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Candidates", "cell_error", "culled_surface_sdf", "grid_error", "SLACK"]

#: Metres added to every Lipschitz bound, far above the float32 rounding of the posed
#: points (~1e-8 m) and of the interpolation, far below the energies' 1e-4 m tolerance.
SLACK = 1e-5


def _lipschitz(obj) -> float:
    grid = getattr(obj, "sdf_grid", None)
    value = getattr(grid, "lipschitz", None)
    if value is None:
        raise TypeError(f"{type(obj).__name__} has no sdf_grid.lipschitz; culling needs a Lipschitz bound")
    return float(value)


@dataclass(frozen=True)
class Candidates:
    """SDF values of the hand points that can decide the ERF or the SPF's Top-K.

    Attributes:
        values: (..., W) SDF at the candidates, +inf in padding columns.
        index: (..., W) each candidate's index into the N surface points (0 in padding).
        points: (..., W, 3) the candidates' positions, where the producer posed them
            itself (`kernels.posed_extremes`); else None.
        near: (...) the candidates' mean distance to the object's cloud, where the
            producer searched it (`kernels.posed_extremes` with a cloud); else None.
    """

    values: torch.Tensor
    index: torch.Tensor
    points: torch.Tensor | None = None
    near: torch.Tensor | None = None


def _rows(buf_t: torch.Tensor | None, pts: torch.Tensor, rows: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """pts[rows, idx] (M, 3): a row gather from the point-major buffer when there is one."""
    if buf_t is not None:
        return buf_t.view(-1, 3).index_select(0, idx * pts.shape[0] + rows)
    return pts[rows, idx]


def _box(obj, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The grid box's (3,) lower and upper corners in `like`'s dtype and device."""
    grid = obj.sdf_grid
    return (torch.as_tensor(grid.lower, dtype=like.dtype, device=like.device),
            torch.as_tensor(grid.upper, dtype=like.dtype, device=like.device))


def _in_box(centres: torch.Tensor, radius: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """(...) the ball of `radius` (...) around `centres` (..., 3) lies in the grid's box."""
    return torch.minimum(centres - lower, upper - centres).amin(dim=-1) >= radius


def _widening(in_box: torch.Tensor, radius: torch.Tensor, lip: float, err: float) -> torch.Tensor:
    """How far (metres) the grid SDF can move from a ball's centre to any point within `radius`.

    Everywhere, |grid(p) - grid(c)| <= L |p - c| (`SDFGrid.lipschitz`, sqrt(3) for an
    exact grid). When the ball lies in the grid's box there is a second bound: there
    |grid - d| <= e for the exact distance d (`grid_error`, half a cell diagonal) and d
    is 1-Lipschitz, so |grid(p) - grid(c)| <= |p - c| + 2 e, the tighter one beyond
    r = 2 e / (L - 1) (~6 mm on a 64^3 grid of a mug). Both plus `SLACK`.

    Args:
        in_box: (...) bool, the ball lies in the box (`_in_box`).
        radius: (...) radius, metres (broadcast with in_box).
        lip, err: the grid's Lipschitz constant and error bound.

    Returns:
        (...) the widening, metres.
    """
    lipr = radius * lip
    return torch.where(in_box, torch.minimum(lipr, radius + 2.0 * err), lipr) + SLACK


def culled_surface_sdf(obj, hand, points, top_k: int | None, erf: bool = True) -> Candidates:
    """The object's SDF at the hand points that can decide the ERF or the SPF's Top-K.

    Three levels of bounds (`_widening`), each a cheap lookup or none at all:

    1. spheres: their centres are looked up (B, C); the clusters that first hold K
       points by |SDF| upper bound are looked up whole (pass 1: the Top-K bound T
       and a first depth); a sphere wholly inside the object bounds the ERF from below
       (every member is at least -(sdf(c) + w) deep) without any point lookup.
    2. sub-spheres of the spheres that may hold a Top-K point (|SDF| lower bound <= T)
       or a point deeper than the depth found so far: their centres are looked up, and
       they tighten the depth bound the same way.
    3. members of the sub-spheres that pass: each member's distance to its sub-sphere
       centre is fixed on its link (`HandModel.subsphere_member_offset`), so each
       member is bounded on its own, without a lookup; only the members that pass are
       looked up (pass 2), and of those only the Top-K candidates (|SDF| <= T) and the
       deepest points are returned.

    Args:
        obj: object with `.sdf(points)` and `.sdf_grid` (`lipschitz`, box, spacing).
        hand: the `HandModel` the points come from.
        points: `HandPoints` with spheres (`hand.point_sets(h, spheres=True)`): surface
            (..., N, 3), spheres (..., C, 3), subspheres (..., C2, 3).
        top_k: K of the SPF's Top-K, or None when no SPF is computed.
        erf: the ERF is computed (its deepest point must be found).

    Returns:
        `Candidates` (..., W): every point that is in the Top-K or deeper than all the
        others is among them, with the grid's value (that of `obj.sdf(surface)` at the
        same coordinates); differentiable w.r.t. the surface points.
    """
    surface = points.surface
    lead, n = surface.shape[:-2], surface.shape[-2]
    pts = surface.reshape(-1, n, 3)
    b = pts.shape[0]
    dev = pts.device
    if b == 0:
        return Candidates(surface.new_zeros(*lead, 1), torch.zeros(*lead, 1, dtype=torch.long, device=dev))
    cen1 = points.spheres.reshape(b, -1, 3)
    cen2 = points.subspheres.reshape(b, -1, 3)
    c1, c2 = cen1.shape[1], cen2.shape[1]
    buf_t = pts.transpose(0, 1)
    buf_t = buf_t if buf_t.is_contiguous() else None  # point-major (N, B, 3), as point_sets poses
    inf = float("inf")
    lip, err = _lipschitz(obj), grid_error(obj)
    parts_v, parts_i = [], []
    with torch.no_grad():
        lower, upper = _box(obj, pts)
        s1 = obj.sdf(cen1)  # (B, C)
        r1 = hand.sphere_radius.to(s1)
        w1 = _widening(_in_box(cen1, r1, lower, upper), r1, lip, err)  # (B, C)
        # Depth lower bound from spheres wholly inside: no lookup of their points.
        depth = torch.relu(-(s1 + w1)).amax(dim=-1) if erf else None  # (B,)
        first = None
        if top_k is not None:
            k = min(int(top_k), n)
            counts = hand.sphere_counts.to(dev)
            order = (s1.abs() + w1).sort(dim=-1).indices  # by |SDF| upper bound
            cnt = counts[order]
            take = (cnt.cumsum(dim=-1) - cnt) < k  # the clusters that first hold K points
            m1 = int(take.sum(dim=-1).max())
            slots, valid = order[:, :m1], take[:, :m1]
            first = torch.zeros(b, c1, dtype=torch.bool, device=dev).scatter_(1, slots, valid)
            idx1 = hand.sphere_members.to(dev)[slots]  # (B, m1, G), padded with n
            pad1 = ~valid.unsqueeze(-1) | (idx1 >= n)
            idx1 = idx1.masked_fill(pad1, 0).reshape(b, -1)
            pad1 = pad1.reshape(b, -1)
    # Pass 1: a fixed-width gather of a few clusters per grasp.
    if top_k is not None:
        v1 = obj.sdf(torch.gather(pts, 1, idx1.unsqueeze(-1).expand(-1, -1, 3)))  # (B, m1 * G)
        v1 = v1.masked_fill(pad1, inf)
        parts_v.append(v1)
        parts_i.append(idx1)
    with torch.no_grad():
        bound = None
        if top_k is not None:
            bound = v1.abs().topk(k, dim=-1, largest=False).values[:, -1]  # (B,) >= the true K-th |SDF|
            if erf:
                depth = torch.maximum(depth, torch.relu(-v1).amax(dim=-1))

        def needed(s: torch.Tensor, wid: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
            """Whether a ball (centre SDF s, widening wid) may hold a Top-K or a deeper point."""
            keep = torch.zeros(torch.broadcast_shapes(s.shape, wid.shape), dtype=torch.bool, device=dev)
            if bound is not None:
                keep |= (s.abs() - wid) <= bound[rows]
            if erf:
                keep |= (s - wid) < -depth[rows]
            return keep

        keep1 = needed(s1, w1, torch.arange(b, device=dev)[:, None])
        if first is not None:
            keep1 &= ~first
        rows1, cl1 = keep1.nonzero(as_tuple=True)
        kids = hand.sphere_children.to(dev)[cl1]  # (S1, W), padded with C2
        ok = kids < c2
        rows2, cl2 = rows1.unsqueeze(1).expand_as(kids)[ok], kids[ok]
        cen2_t = cen2.transpose(0, 1)
        p2 = _rows(cen2_t if cen2_t.is_contiguous() else None, cen2, rows2, cl2)  # (S, 3)
        s2 = obj.sdf(p2)
        r2 = hand.subsphere_radius.to(s2)[cl2]
        in2 = _in_box(p2, r2, lower, upper)
        w2 = _widening(in2, r2, lip, err)
        if erf and rows2.numel():  # sub-spheres wholly inside tighten the depth bound
            depth = depth.scatter_reduce(0, rows2, torch.relu(-(s2 + w2)), "amax")
        keep2 = needed(s2, w2, rows2)
        rows2, cl2, s2, in2 = rows2[keep2], cl2[keep2], s2[keep2], in2[keep2]
        mem = hand.subsphere_members.to(dev)[cl2]  # (S2, G2), padded with N
        wm = _widening(in2.unsqueeze(1), hand.subsphere_member_offset.to(s2)[cl2], lip, err)
        # Level 3: each member by its own (rigid) distance to the sub-sphere centre.
        keepm = needed(s2.unsqueeze(1), wm, rows2.unsqueeze(1)) & (mem < n)
        # One nonzero over the (S2, G2) mask and index arithmetic, not two boolean-mask
        # indexings (each its own nonzero) of the big tables.
        flat_m = keepm.view(-1).nonzero().squeeze(1)
        rows3, idx3 = rows2.index_select(0, flat_m // mem.shape[1]), mem.view(-1).index_select(0, flat_m)  # by row
    # Pass 2: the members that passed.
    if rows3.numel():
        v = obj.sdf(_rows(buf_t, pts, rows3, idx3))  # (M,)
        with torch.no_grad():  # keep the Top-K candidates (|SDF| <= T) and the deepest points
            keep = torch.zeros(v.shape, dtype=torch.bool, device=dev)
            if bound is not None:
                keep |= v.abs() <= bound[rows3]
            if erf:
                depth = depth.scatter_reduce(0, rows3, torch.relu(-v), "amax")
                keep |= (v <= -depth[rows3]) & (v < 0)
            sel = keep.nonzero().squeeze(1)
            rows3, idx3 = rows3.index_select(0, sel), idx3.index_select(0, sel)
            per_row = torch.bincount(rows3, minlength=b)
            width = int(per_row.max()) if rows3.numel() else 0
            col = torch.arange(rows3.numel(), device=dev) - (per_row.cumsum(0) - per_row)[rows3]
        if width:
            block = pts.new_full((b, width), inf).index_put((rows3, col), v.index_select(0, sel))
            parts_v.append(block)
            parts_i.append(torch.zeros(b, width, dtype=torch.long, device=dev).index_put_((rows3, col), idx3))
    if not parts_v:  # ERF only, and no cluster can reach inside
        return Candidates(pts.new_full((*lead, 1), inf), torch.zeros(*lead, 1, dtype=torch.long, device=dev))
    values = torch.cat(parts_v, dim=1) if len(parts_v) > 1 else parts_v[0]
    index = torch.cat(parts_i, dim=1) if len(parts_i) > 1 else parts_i[0]
    return Candidates(values.reshape(*lead, -1), index.reshape(*lead, -1))


def grid_error(obj) -> float:
    """Largest |grid(p) - sdf_exact(p)| for p inside the box of `obj.sdf_grid` (`cell_error`)."""
    return cell_error(obj.sdf_grid)


def cell_error(grid) -> float:
    """Largest |grid(p) - sdf_exact(p)| for p inside an `SDFGrid`'s box: half a cell diagonal.

    The grid interpolates exact distances d(x_j) at the cell's corners with weights
    w_j, and d is 1-Lipschitz, so |sum_j w_j d(x_j) - d(p)| <= sum_j w_j |x_j - p|
    <= sqrt(sum_j w_j |x_j - p|^2) = sqrt(sum_a h_a^2 t_a (1 - t_a)) <= |h| / 2.
    Outside the box the extension is >= the exact distance minus the same amount.
    """
    return 0.5 * float((grid.spacing ** 2).sum() ** 0.5)


def points_below(obj, hand, points, reach: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(row, index) of every hand surface point whose grid SDF is < `reach` metres.

    The same sphere and sub-sphere bounds as `culled_surface_sdf`: a cluster whose SDF
    lower bound is >= reach holds no such point. Rows index the flattened leading dims.

    Returns:
        rows (M,), index (M,) into the N surface points, sorted by row.
    """
    surface = points.surface
    n = surface.shape[-2]
    pts = surface.reshape(-1, n, 3)
    b, dev = pts.shape[0], pts.device
    lip = _lipschitz(obj)
    cen1 = points.spheres.reshape(b, -1, 3)
    cen2 = points.subspheres.reshape(b, -1, 3)
    buf_t = pts.transpose(0, 1)
    buf_t = buf_t if buf_t.is_contiguous() else None
    with torch.no_grad():
        s1 = obj.sdf(cen1)
        rows1, cl1 = (s1 - (hand.sphere_radius.to(s1) * lip + SLACK) < reach).nonzero(as_tuple=True)
        kids = hand.sphere_children.to(dev)[cl1]
        ok = kids < cen2.shape[1]
        rows2, cl2 = rows1.unsqueeze(1).expand_as(kids)[ok], kids[ok]
        c2t = cen2.transpose(0, 1)
        s2 = obj.sdf(_rows(c2t if c2t.is_contiguous() else None, cen2, rows2, cl2))
        keep = s2 - (hand.subsphere_radius.to(s2)[cl2] * lip + SLACK) < reach
        rows2, cl2 = rows2[keep], cl2[keep]
        mem = hand.subsphere_members.to(dev)[cl2]
        rows2e = rows2.unsqueeze(1).expand_as(mem)
        if not rows2.numel():
            return rows2, rows2
        g = obj.sdf(_rows(buf_t, pts, rows2e.reshape(-1), mem.clamp_max(n - 1).reshape(-1))).view(mem.shape)
        keep = (g < reach) & (mem < n)
        return rows2e[keep], mem[keep]
