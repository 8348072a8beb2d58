"""The weighted physics energy E = w_ERF E_ERF + w_SPF E_SPF + w_SRF E_SRF (paper Eq. 10)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import torch

from ..errors import ConfigError
from ..objects.surface import cloud_tree
from . import kernels, original_kernel, terms
from .cull import SLACK, culled_surface_sdf, grid_error, points_below

__all__ = ["EnergyTerms", "PhysicsEnergy", "VARIANTS"]

VARIANTS = ("eff", "original")



@dataclass(frozen=True)
class EnergyTerms:
    """Energy of a batch of grasps; every field is shaped like the states' leading dims.

    Attributes:
        total: weighted sum of the enabled terms.
        erf: external-penetration term (metres), unweighted.
        spf: surface-pulling term (metres), unweighted.
        srf: self-penetration term (sum of metres), unweighted.
    """

    total: torch.Tensor
    erf: torch.Tensor
    spf: torch.Tensor
    srf: torch.Tensor

    def means(self) -> dict[str, float]:
        """Batch means of every term, for logging."""
        return {k: float(getattr(self, k).detach().float().mean()) for k in ("total", "erf", "spf", "srf")}


def _is_number(value: object, ok) -> bool:
    """`value` is a real number (not a bool or string) and `ok(float(value))`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    return bool(ok(float(value)))


def _hand_centre(hand, pts) -> torch.Tensor:
    """c_hand of the SPF: the mean of the fingertip keypoints and the palm centre, (..., 3)."""
    tips = pts.keypoints[..., [i for i, k in enumerate(hand.keypoint_specs) if k.kind == "tip"], :]
    return torch.cat([tips, pts.palm.unsqueeze(-2)], dim=-2).mean(dim=-2)


def _can_cull(hand, obj) -> bool:
    """The hand has culling spheres and the object a grid with a Lipschitz bound."""
    return hasattr(hand, "subsphere_radius") and getattr(getattr(obj, "sdf_grid", None), "lipschitz", None) is not None


class PhysicsEnergy:
    """The physics energy of grasps on an object, paper Sec. 2.2.

    Called as `energy(hand, obj, h)` with a `HandModel`, an `ObjectModel` and states
    `h (..., D)` (de-normalised, object frame). Disabled terms are not computed and
    read as zeros.

    Hand centre of the SPF (c_hand): the mean of the five fingertip keypoints and the
    palm centre. In an enclosing grasp that point lies inside the object near its
    centre, so pulling it to the object centre (c_obj, the mean of the object's point
    cloud) closes the hand around the object, where the palm centre alone would be
    pulled into the object.

    Args:
        w_erf, w_spf, w_srf: term weights (paper: 0.4 each).
        variant: "eff" (the paper's forms, Eqs. 7-9) or "original" (DGA's forms, the
            paper's ablation line f: mean-of-max signed penetration from nearest
            object points and normals, thresholded surface pulling, DGA's pair sum).
        use_erf, use_spf, use_srf: switch each term on or off (ablation lines a-e).
        tau_self: SRF safety distance, metres (DGA: 0.02).
        top_k: K of the SPF's Top-K contact refinement.
        spf_threshold: distance under which the original SPF counts a point, metres.
        original_reach: `original` variant only. None (default): every hand point gets
            its nearest cloud point (one k-d tree search shared by the ERF and the SPF),
            DGA's values exactly. A distance r >= 0 (metres): hand points whose grid SDF
            is >= max(spf_threshold, r) + the grid's error are skipped (~5-20x fewer
            searches). The SPF stays exact (those points are farther than
            spf_threshold from every cloud point); the ERF loses DGA's sign artefacts
            at those points: a point that far outside "penetrates" only when its nearest
            cloud point's normal misdescribes the surface there (measured on the mug,
            r = 0.02: 11% of random states lose up to 4.3 mm).
        fused: gradient-free CPU calls of the paper forms (energy-field guidance) use
            the compiled one-pass kernel `effgrasp.energy.kernels` (same terms within
            float rounding; SPF within 0.1 mm where a Top-K near-tie flips) instead of
            the culled torch lookups; CPU calls of the original forms search the nearest
            cloud points with `effgrasp.energy.original_kernel` (exact; it skips only
            points that cannot change a term) instead of searching every point, once
            an object's cloud has been searched enough to repay building its index.
            False: always the torch path and the search over every point.

    Raises:
        ConfigError: unknown variant, a negative or non-finite weight, non-positive
            tau_self, top_k not an integer >= 1, negative spf_threshold (a ValueError
            subclass; the message names the setting, the value and the range).
    """

    def __init__(
        self,
        w_erf: float = 0.4,
        w_spf: float = 0.4,
        w_srf: float = 0.4,
        variant: str = "eff",
        use_erf: bool = True,
        use_spf: bool = True,
        use_srf: bool = True,
        tau_self: float = 0.02,
        top_k: int = 20,
        spf_threshold: float = 0.02,
        original_reach: float | None = None,
        fused: bool = True,
    ) -> None:
        if variant not in VARIANTS:
            raise ConfigError(f"energy variant must be one of {VARIANTS}, got {variant!r}")
        for name, w in (("w_erf", w_erf), ("w_spf", w_spf), ("w_srf", w_srf)):
            if not _is_number(w, lambda x: 0.0 <= x < math.inf):
                raise ConfigError(f"{name} must be finite and >= 0 (paper: 0.4), got {w!r}")
        if not _is_number(tau_self, lambda x: 0.0 < x < math.inf):
            raise ConfigError(f"tau_self must be finite and > 0 (metres, DGA: 0.02), got {tau_self!r}")
        if isinstance(top_k, bool) or not isinstance(top_k, numbers.Integral) or top_k < 1:
            raise ConfigError(f"top_k must be an integer >= 1 (default 20), got {top_k!r}")
        if original_reach is not None and not _is_number(original_reach, lambda x: 0.0 <= x < math.inf):
            raise ConfigError(f"original_reach must be None or finite and >= 0 (metres), got {original_reach!r}")
        if not _is_number(spf_threshold, lambda x: 0.0 <= x < math.inf):
            raise ConfigError(f"spf_threshold must be finite and >= 0 (metres, default 0.02), got {spf_threshold!r}")
        self.w_erf, self.w_spf, self.w_srf = float(w_erf), float(w_spf), float(w_srf)
        self.variant = variant
        self.use_erf, self.use_spf, self.use_srf = bool(use_erf), bool(use_spf), bool(use_srf)
        self.tau_self = float(tau_self)
        self.top_k = int(top_k)
        self.spf_threshold = float(spf_threshold)
        self.original_reach = None if original_reach is None else float(original_reach)
        self.fused = bool(fused)

    def __repr__(self) -> str:
        on = [n for n, u in (("erf", self.use_erf), ("spf", self.use_spf), ("srf", self.use_srf)) if u]
        return (f"PhysicsEnergy(variant={self.variant!r}, w=({self.w_erf}, {self.w_spf}, {self.w_srf}), "
                f"terms={on}, tau_self={self.tau_self}, top_k={self.top_k})")

    def config(self) -> dict:
        """The settings, for run records and grasp files."""
        return {
            "variant": self.variant, "w_erf": self.w_erf, "w_spf": self.w_spf, "w_srf": self.w_srf,
            "use_erf": self.use_erf, "use_spf": self.use_spf, "use_srf": self.use_srf,
            "tau_self": self.tau_self, "top_k": self.top_k, "spf_threshold": self.spf_threshold,
            "original_reach": self.original_reach, "fused": self.fused,
        }

    def _original_reach(self, hand, obj) -> float | None:
        """The SDF beyond which a hand point is skipped by the original forms, or None
        (no culling: no spheres or grid, or a threshold the grid's margin cannot vouch for)."""
        if self.original_reach is None or not _can_cull(hand, obj):
            return None
        grid = obj.sdf_grid
        margin = float(min((obj.mesh.bounds[0] - grid.lower).min(), (grid.upper - obj.mesh.bounds[1]).min()))
        if margin < self.spf_threshold:
            return None
        return max(self.spf_threshold, self.original_reach) + grid_error(obj) + SLACK

    def _original_culled(self, hand, obj, pts, obj_points: torch.Tensor, zero: torch.Tensor, reach: float):
        """DGA's ERF and SPF from one nearest-point search over the hand points near the object.

        A hand point whose grid SDF is >= reach = max(spf_threshold, original_reach) +
        the grid's error is more than spf_threshold from the surface, so from every cloud
        point (the cloud lies on that surface): it never counts in the SPF, exactly. It
        is also >= original_reach outside the object, where DGA's sign (the nearest
        cloud point's normal) is positive unless the cloud misplaces it; such a point is
        taken as not penetrating. `reach` is `_original_reach`'s.
        """
        rows, idx = points_below(obj, hand, pts, reach)
        surface = pts.surface.reshape(-1, pts.surface.shape[-2], 3)
        p = surface[rows, idx]
        near = terms.nearest_point_distance(p, obj_points)[1] if rows.numel() else rows
        return self._original_scatter(obj, surface, rows, p, near, obj_points, zero)

    def _original_scatter(self, obj, surface: torch.Tensor, rows: torch.Tensor, p: torch.Tensor,
                          near: torch.Tensor, obj_points: torch.Tensor, zero: torch.Tensor):
        """DGA's ERF and SPF of grasps from some of their hand points and those points'
        nearest cloud points (the other points count in neither term).

        Args:
            surface: (G, N, 3) hand points of the G grasps; rows: (M,) grasp of each
                point taken; p: (M, 3) those points; near: (M,) their nearest cloud point.
        """
        erf = torch.zeros(surface.shape[0], dtype=zero.dtype, device=zero.device)
        spf = erf
        if rows.numel():
            offset = p - obj_points[near]
            dist = torch.linalg.vector_norm(offset, dim=-1)
            if self.use_erf:
                normals = obj.normals.to(p)
                signed = (offset * normals[near]).sum(-1)
                erf = erf.scatter_reduce(0, rows, torch.relu(-signed), "amax", include_self=True)
            if self.use_spf:
                close = (dist < self.spf_threshold).to(dist.dtype)
                total = erf.new_zeros(erf.shape).index_add(0, rows, dist * close)
                count = erf.new_zeros(erf.shape).index_add(0, rows, close)
                spf = total / (count + 1e-5)
        shape = zero.shape
        return (erf.reshape(shape) if self.use_erf else zero), (spf.reshape(shape) if self.use_spf else zero)

    def _original_index(self, hand, obj, h: torch.Tensor):
        """The compiled search's index of the object's cloud for this CPU call of the
        original forms on states `h`, or None (search every point: off, not on a CPU, or
        not yet worth building)."""
        if not (self.fused and h.device.type == "cpu" and kernels.available()
                and getattr(obj, "normals", None) is not None):
            return None
        return original_kernel.index_when_worth_it(obj.points, obj.normals, h[..., 0].numel() * hand.n_surface_points)

    def _original_compiled(self, index, hand, pts, obj, obj_points: torch.Tensor, zero: torch.Tensor):
        """DGA's ERF and SPF through `original_kernel`: in the kernel without autograd
        (which poses the points itself); with it, the kernel's nearest points and torch's
        distances (same values, and the gradients of the search over every point: a
        skipped point adds nothing)."""
        surface = pts.surface
        if surface is None or not (torch.is_grad_enabled() and surface.requires_grad):
            erf, spf = original_kernel.original_terms(hand.cluster_layout(), pts.link_rotations,
                                                      pts.link_translations, index, self.spf_threshold,
                                                      self.use_erf, self.use_spf)
            return ((erf.reshape(zero.shape) if self.use_erf else zero),
                    (spf.reshape(zero.shape) if self.use_spf else zero))
        flat = surface.reshape(-1, surface.shape[-2], 3)
        found = original_kernel.nearest_or_skip(surface, index, self.spf_threshold, self.use_erf,
                                                self.use_spf).reshape(flat.shape[:2])
        rows, cols = (found >= 0).nonzero(as_tuple=True)
        near = found[rows, cols]
        return self._original_scatter(obj, flat, rows, flat[rows, cols], near, obj_points, zero)

    def _use_kernel(self, obj, h: torch.Tensor) -> bool:
        """The fused kernel serves gradient-free CPU calls of the paper forms on a grid SDF
        (the guidance's); autograd callers and other objects take the torch path."""
        if not self.fused or self.variant != "eff" or not (self.use_erf or self.use_spf):
            return False
        if h.device.type != "cpu" or (torch.is_grad_enabled() and h.requires_grad):
            return False
        from ..objects import ObjectModel

        return isinstance(obj, ObjectModel) and "sdf" not in vars(obj) and kernels.available()

    def _fused(self, hand, obj, h: torch.Tensor) -> EnergyTerms:
        """`__call__` through `kernels.posed_extremes`: the same terms, the surface points
        posed and culled inside the kernel (the kinematics pose only the keypoints)."""
        with torch.no_grad():
            pts = hand.point_sets(h, surface=False)
            zero = torch.zeros(pts.palm.shape[:-1], dtype=pts.palm.dtype, device=pts.palm.device)
            obj_points = obj.points.to(zero.device, zero.dtype)
            depth, top = kernels.posed_extremes(hand.cluster_layout(), pts.link_rotations, pts.link_translations,
                                                obj.sdf_grid, self.top_k if self.use_spf else None,
                                                erf=self.use_erf, cloud=cloud_tree(obj_points) if self.use_spf else None)
            erf = depth.reshape(zero.shape) if self.use_erf else zero
            spf = srf = zero
            if self.use_spf:  # Eq. 8 as `terms.spf_eff` computes it, the Top-K's cloud distances searched in the kernel
                spf = (_hand_centre(hand, pts) - obj_points.mean(dim=0)).norm(dim=-1) + top.near.reshape(zero.shape)
            if self.use_srf:
                srf = terms.srf_eff(pts.keypoints, hand.keypoint_pair_mask, self.tau_self)
            total = self.w_erf * erf + self.w_spf * spf + self.w_srf * srf
            return EnergyTerms(total=total, erf=erf, spf=spf, srf=srf)

    def __call__(self, hand, obj, h: torch.Tensor) -> EnergyTerms:
        """Energies of states `h (..., D)` on object `obj`.

        Returns:
            EnergyTerms, each field shaped `h.shape[:-1]`.
        """
        if self._use_kernel(obj, h):
            return self._fused(hand, obj, h)
        cull = (self.use_erf or self.use_spf) and _can_cull(hand, obj) and (
            self.variant == "eff" or self.original_reach is not None)
        searched = self.variant == "original" and (self.use_erf or self.use_spf)
        reach = self._original_reach(hand, obj) if searched else None
        # The original forms' compiled search, which poses the points itself without autograd.
        index = self._original_index(hand, obj, h) if searched and reach is None else None
        posed_only = index is not None and not (torch.is_grad_enabled() and h.requires_grad)
        pts = hand.point_sets(h, spheres=cull, surface=not posed_only)
        zero = torch.zeros(pts.palm.shape[:-1], dtype=pts.palm.dtype, device=pts.palm.device)
        obj_points = obj.points.to(zero.device, zero.dtype)
        erf = spf = srf = zero
        if self.variant == "eff":
            centre = _hand_centre(hand, pts) if self.use_spf else None
            if cull:  # exact: only the points that can decide the ERF or the Top-K are looked up
                cand = culled_surface_sdf(obj, hand, pts, self.top_k if self.use_spf else None, erf=self.use_erf)
                if self.use_erf:
                    erf = terms.erf_eff(cand.values)
                if self.use_spf:
                    spf = terms.spf_eff(pts.surface, cand.values, centre, obj_points, obj_points.mean(dim=0),
                                        self.top_k, index=cand.index)
            elif self.use_erf or self.use_spf:
                hand_sdf = obj.sdf(pts.surface)
                if self.use_erf:
                    erf = terms.erf_eff(hand_sdf)
                if self.use_spf:
                    spf = terms.spf_eff(pts.surface, hand_sdf, centre, obj_points, obj_points.mean(dim=0), self.top_k)
            if self.use_srf:
                srf = terms.srf_eff(pts.keypoints, hand.keypoint_pair_mask, self.tau_self)
        else:
            if reach is not None:
                erf, spf = self._original_culled(hand, obj, pts, obj_points, zero, reach)
            elif index is not None:
                erf, spf = self._original_compiled(index, hand, pts, obj, obj_points, zero)
            elif self.use_erf or self.use_spf:  # one nearest-point search for both terms
                dist, near = terms.nearest_point_distance(pts.surface, obj_points)
                if self.use_erf:
                    normals = obj.normals.to(pts.surface.device, pts.surface.dtype)
                    erf = terms.erf_original(pts.surface, obj_points, normals, nearest=near)
                if self.use_spf:
                    spf = terms.spf_original(pts.surface, obj_points, self.spf_threshold, distance=dist)
            if self.use_srf:
                srf = terms.srf_original(pts.keypoints, self.tau_self)
        total = self.w_erf * erf + self.w_spf * spf + self.w_srf * srf
        return EnergyTerms(total=total, erf=erf, spf=spf, srf=srf)
