"""Geometric acceptance of synthesised grasps, and the diversity of approach directions.

The filter computes what a physics check would want to know first, per grasp:

- ``pen_mm``: the deepest hand surface point inside the object (object SDF), mm;
- ``finger_contact`` / ``n_fingers``: which fingers have some surface point within
  ``contact_mm`` of the object (the thumb is required: without it nothing opposes);
- ``n_links``: how many hand links are within ``contact_mm`` (a link is a phalanx, the
  palm, ...);
- ``pen_obj_mm``: the deepest *object* surface point inside the hand, with every link
  approximated by its convex hull. The hand-point check alone misses thin parts (a mug
  handle, a torus tube) that pass between the hand's sample points, e.g. through a
  finger; hulls slightly over-estimate concave links (the palm's hollow), which errs on
  the side of rejecting;
- ``spen``: self-penetration of the keypoints (same form as the objective), metres;
- ``fc``: the force-closure residual of the objective (best simplex weights on the
  fingertip pads). In pybullet, box grasps with fc < 0.3 held in all six directions
  2.5x as often as the rest (50 % vs 11 %, docs/synth.md), so it is part of the check.

A grasp is accepted when max(pen_mm, pen_obj_mm) < ``max_pen_mm``, the thumb and at least
``min_fingers - 1`` other fingers are in contact, spen <= ``max_spen`` and fc < ``max_fc``.
"""

from __future__ import annotations

import torch

from effgrasp.hand import HandModel

from .hulls import hull_depths
from .objective import GraspEnergy, GraspWeights
from .regions import FINGERS, hand_regions

__all__ = ["approach_directions", "geometric_filter", "object_in_hand_depth", "octant_coverage"]

def object_in_hand_depth(hand: HandModel, obj, h: torch.Tensor, points: torch.Tensor | None = None) -> torch.Tensor:
    """Deepest object surface point inside any link's convex hull, per grasp.

    Only (grasp, link, point) triples within the link's bounding sphere are tested, as
    one flat batch (no loop over grasps).

    Args:
        hand: the hand model.
        obj: the object (``.points`` is used unless ``points`` is given).
        h: (B, 33) states.
        points: (P, 3) object surface points, object frame.

    Returns:
        (B,) depth in metres (0 where nothing is inside).
    """
    pts = obj.points if points is None else points
    with torch.no_grad():
        bi, depth = hull_depths(hand, h, pts)
        return h.new_zeros(h.shape[0]).scatter_reduce(0, bi, depth, reduce="amax")


def geometric_filter(
    hand: HandModel,
    obj,
    h: torch.Tensor,
    *,
    max_pen_mm: float = 5.0,
    contact_mm: float = 5.0,
    min_fingers: int = 3,
    max_spen: float = 1e-3,
    tau_self: float = 0.015,
    max_fc: float = 0.3,
) -> dict[str, torch.Tensor]:
    """Per-grasp geometric quantities and the acceptance mask.

    Args:
        hand: the hand model.
        obj: the object (``.sdf``).
        h: (B, 33) states.
        max_pen_mm: accept below this max penetration depth, mm.
        contact_mm: a point within this of the surface (SDF < contact_mm) is in contact.
        min_fingers: fingers in contact needed, the thumb included.
        max_spen: accept self-penetration up to this (keypoint form, metres).
        max_fc: accept force-closure residuals below this (``inf`` disables the check).
        tau_self: self-penetration safety distance, metres. 1.5 cm, less than the
            objective's 2 cm: ShadowHand's neighbouring fingers sit 2.2 cm apart (centre to
            centre) and touch side by side at ~2 cm, which is no collision.

    Returns:
        dict of (B,) tensors: ``accept`` (bool), ``pen_mm``, ``pen_obj_mm``, ``n_fingers``, ``n_links``,
        ``thumb_contact`` (bool), ``spen``, ``fc``, ``min_dist_mm`` (closest hand point), and
        ``finger_contact`` (B, 5) bool in ``FINGERS`` order.

    Raises:
        ValueError: h not (B, 33) or min_fingers not in 1..5.
    """
    if h.ndim != 2 or h.shape[-1] != hand.dim:
        raise ValueError(f"h must be shaped (B, {hand.dim}), got {tuple(h.shape)}")
    if not 1 <= int(min_fingers) <= len(FINGERS):
        raise ValueError(f"min_fingers must be in 1..{len(FINGERS)}, got {min_fingers}")
    reg = hand_regions(hand)
    with torch.no_grad():
        ps = hand.point_sets(h)
        sdf = obj.sdf(ps.surface)  # (B, N)
        pen_mm = 1000.0 * torch.relu(-sdf).amax(-1)
        near = sdf < contact_mm / 1000.0  # (B, N)
        finger_masks = torch.stack([reg.point_finger == i for i in range(len(FINGERS))])  # (5, N)
        finger_contact = (near.unsqueeze(1) & finger_masks).any(-1)  # (B, 5)
        n_links_total = len(hand.surface_links)
        link_masks = torch.nn.functional.one_hot(hand.surface_link_index, n_links_total).T.bool()  # (L, N)
        n_links = (near.unsqueeze(1) & link_masks).any(-1).sum(-1)
        d = torch.cdist(ps.keypoints, ps.keypoints)
        spen = (torch.relu(tau_self - d) * hand.keypoint_pair_mask).sum(dim=(-2, -1))
        n_fingers = finger_contact.sum(-1)
        thumb = finger_contact[:, 0]
        pen_obj_mm = 1000.0 * object_in_hand_depth(hand, obj, h)
        fc = GraspEnergy(hand, obj, GraspWeights(pen_obj=0.0))(h).fc
        accept = (fc < max_fc) & (pen_mm < max_pen_mm) & (pen_obj_mm < max_pen_mm) & thumb & (n_fingers >= int(min_fingers)) & (spen <= max_spen)
    return {
        "accept": accept,
        "pen_mm": pen_mm,
        "pen_obj_mm": pen_obj_mm,
        "n_fingers": n_fingers,
        "n_links": n_links,
        "thumb_contact": thumb,
        "finger_contact": finger_contact,
        "spen": spen,
        "fc": fc,
        "min_dist_mm": 1000.0 * sdf.amin(-1),
    }


def approach_directions(hand: HandModel, h: torch.Tensor) -> torch.Tensor:
    """Unit approach directions (object -> hand, i.e. opposite to where the palm looks).

    Args:
        hand: the hand model.
        h: (B, 33) states.

    Returns:
        (B, 3) unit vectors in the object frame.
    """
    reg = hand_regions(hand)
    _, rot, _ = hand.split_state(h)
    return -(rot @ reg.palm_dir)


def octant_coverage(directions: torch.Tensor) -> float:
    """Fraction of the 8 octants of the sphere that hold at least one direction.

    Args:
        directions: (B, 3).

    Returns:
        In [0, 1] (0 for an empty batch).
    """
    if directions.numel() == 0:
        return 0.0
    code = ((directions > 0).long() * torch.tensor([1, 2, 4], device=directions.device)).sum(-1)
    return float(torch.unique(code).numel()) / 8.0
