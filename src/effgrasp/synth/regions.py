"""Hand regions the grasp optimiser needs: palm frame, fingers, fingertip pads.

Everything here is *computed* from the hand model at construction (no hard-coded
coordinates): the palm direction is where the fingertips move when the fingers flex, pad
points are the distal-link surface points whose normals face that way (for the thumb:
face the fingers when the thumb is opposed). Index sets refer to the hand's surface
points, so they hold for every pose.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import torch

from effgrasp.hand import HandModel

__all__ = ["FINGERS", "HandRegions", "hand_regions"]

#: Finger names in the order used throughout `effgrasp.synth` (thumb first: the filter
#: and the objective always treat it specially).
FINGERS: tuple[str, ...] = ("th", "ff", "mf", "rf", "lf")

# A pad point's normal must be within ~53 degrees of the "inward" direction.
_PAD_COS = 0.6
# Thumb pose used to find the thumb pad: opposed towards the fingers (THJ3 up, a little
# THJ4 roll), the pose `initialize` starts from.
_THUMB_OPPOSED = {"THJ4": 0.3, "THJ3": 1.0}


@dataclass(frozen=True)
class HandRegions:
    """Pose-independent index sets and root-frame directions of one hand model.

    Attributes:
        palm_dir: (3,) unit vector, root frame: the direction the palm faces (where the
            fingers close to), for zero wrist joints.
        finger_dir: (3,) unit vector, root frame, orthogonal to `palm_dir`: wrist to
            fingertips at rest.
        palm_point: (3,) root frame: a point on the palm's front face (centre of the
            palm-link surface points whose normals face `palm_dir`).
        pad_index: (5, K) long, surface-point indices of the pad candidates of each
            finger in `FINGERS` order (short lists are padded by repeating entries).
        tip_keypoint: (5,) long, keypoint index of each finger's tip.
        finger_joints: list of 5 long tensors, state-independent joint indices (into q)
            of each finger.
        flex_joints: (5, 3) long, the three joints that close each finger, for the
            squeeze (four fingers: J2, J1, J0; thumb: THJ3, THJ1, THJ0 with signs in
            `flex_sign`).
        flex_sign: (5, 3) float, +1/-1: the sign of a closing step of each flex joint.
        point_finger: (N,) long, finger index of each surface point, -1 for palm/wrist.
        palm_points: (P,) long, surface indices of the palm's front face.
    """

    palm_dir: torch.Tensor
    finger_dir: torch.Tensor
    palm_point: torch.Tensor
    pad_index: torch.Tensor
    tip_keypoint: torch.Tensor
    finger_joints: list[torch.Tensor]
    flex_joints: torch.Tensor
    flex_sign: torch.Tensor
    point_finger: torch.Tensor
    palm_points: torch.Tensor


# Keyed by the hand object itself, weakly: an id() key could be reused by a new hand
# (e.g. another n_surface_points) once the old one is garbage-collected.
_CACHE: weakref.WeakKeyDictionary[HandModel, HandRegions] = weakref.WeakKeyDictionary()


def _finger_of_link(link: str) -> int:
    for i, f in enumerate(FINGERS):
        if link.startswith(f):
            return i
    return -1


def hand_regions(hand: HandModel) -> HandRegions:
    """Compute (and cache per hand object) the regions of a ShadowHand-like model.

    Args:
        hand: a hand whose links and joints are named like the ShadowHand
            (``ffdistal``, ``FFJ2``, ``THJ3``, ``palm``...).

    Returns:
        HandRegions on the hand's device.

    Raises:
        ValueError: the hand lacks a distal link, a tip keypoint or a joint used here.
    """
    if hand in _CACHE:
        return _CACHE[hand]
    names = list(hand.joint_names)
    links = list(hand.surface_links)
    dev = hand.device

    def jidx(name: str) -> int:
        if name not in names:
            raise ValueError(f"hand has no joint {name!r} (joints: {names})")
        return names.index(name)

    with torch.no_grad():
        rest = hand.rest_state(1)
        kp_rest = hand.keypoints(rest)[0]
        tips = []
        for f in FINGERS:
            cand = [i for i, k in enumerate(hand.keypoint_specs) if k.kind == "tip" and k.link.startswith(f)]
            if not cand:
                raise ValueError(f"hand has no tip keypoint on finger {f!r}")
            tips.append(cand[0])
        tip_keypoint = torch.tensor(tips, device=dev)

        # Palm direction: the fingertips' displacement when the four fingers flex at the
        # MCP (J2), orthogonalised against the finger direction.
        flexed = rest.clone()
        for f in ("FF", "MF", "RF", "LF"):
            flexed[0, 9 + jidx(f"{f}J2")] = 0.3
        kp_flex = hand.keypoints(flexed)[0]
        finger_dir = (kp_rest[tip_keypoint[1:]].mean(0) - hand.point_sets(rest).palm[0])
        finger_dir = finger_dir / finger_dir.norm()
        move = (kp_flex[tip_keypoint[1:]] - kp_rest[tip_keypoint[1:]]).mean(0)
        palm_dir = move - (move @ finger_dir) * finger_dir
        palm_dir = palm_dir / palm_dir.norm()

        pts, nrm = hand.surface_points(rest, return_normals=True)
        pts, nrm = pts[0], nrm[0]
        owner = hand.surface_link_index
        point_finger = torch.tensor([_finger_of_link(links[i]) for i in owner.tolist()], device=dev)
        if "palm" not in links:
            raise ValueError("hand has no 'palm' link")
        on_palm = owner == links.index("palm")
        front = on_palm & ((nrm @ palm_dir) > 0.9)
        palm_points = torch.nonzero(front).flatten()
        palm_point = pts[palm_points].mean(0)

        # Thumb pad: distal thumb points facing the fingers' middle phalanges when opposed.
        opposed = rest.clone()
        for j, v in _THUMB_OPPOSED.items():
            opposed[0, 9 + jidx(j)] = v
        pts_o, nrm_o = hand.surface_points(opposed, return_normals=True)
        kp_o = hand.keypoints(opposed)[0]
        mids = [i for i, k in enumerate(hand.keypoint_specs) if k.link in ("ffmiddle", "mfmiddle")]

        pads = []
        for fi, f in enumerate(FINGERS):
            link = f"{f}distal"
            if link not in links:
                raise ValueError(f"hand has no link {link!r}")
            on = owner == links.index(link)
            if f == "th":
                target = kp_o[mids].mean(0)
                d = target - pts_o[0]
                facing = ((nrm_o[0] * d).sum(-1) / d.norm(dim=-1)) > _PAD_COS
                # Distal half of the phalanx (towards the tip).
                tipward = ((pts_o[0] - kp_o[tips[0]]).norm(dim=-1) < 0.02)
            else:
                facing = (nrm @ palm_dir) > _PAD_COS
                tipward = (pts - kp_rest[tips[fi]]).norm(dim=-1) < 0.02
            sel = torch.nonzero(on & facing & tipward).flatten()
            if sel.numel() == 0:
                sel = torch.nonzero(on & facing).flatten()
            if sel.numel() == 0:
                raise ValueError(f"found no pad points on {link!r}")
            pads.append(sel)
        k = max(p.numel() for p in pads)
        pad_index = torch.stack([p.repeat((k + p.numel() - 1) // p.numel())[:k] for p in pads])

        finger_joints = [torch.tensor([i for i, n in enumerate(names) if n.lower().startswith(f)], device=dev)
                         for f in FINGERS]
        flex_names = [["THJ3", "THJ1", "THJ0"]] + [[f"{f}J2", f"{f}J1", f"{f}J0"] for f in ("FF", "MF", "RF", "LF")]
        flex_joints = torch.tensor([[jidx(n) for n in row] for row in flex_names], device=dev)
        # THJ0 closes towards negative angles (its range is [-1.57, 0]); every other
        # closing joint of this hand increases.
        flex_sign = torch.ones(5, 3, device=dev)
        lim = hand.joint_limits
        for r in range(5):
            for c in range(3):
                if float(lim[flex_joints[r, c], 1]) <= 0.0:
                    flex_sign[r, c] = -1.0

    regions = HandRegions(palm_dir=palm_dir, finger_dir=finger_dir, palm_point=palm_point, pad_index=pad_index,
                          tip_keypoint=tip_keypoint, finger_joints=finger_joints, flex_joints=flex_joints,
                          flex_sign=flex_sign, point_finger=point_finger, palm_points=palm_points)
    _CACHE[hand] = regions
    return regions
