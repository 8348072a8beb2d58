"""Hand links as convex hulls: how deep object points lie inside the hand.

The hand's surface samples cannot see a thin object part (a mug handle, a torus tube)
that passes *between* them, e.g. through a finger. Testing object points against each
link's convex hull (half-spaces ``a . x <= b`` in the link frame) can. Hulls slightly
over-estimate concave links (the palm's hollow), which errs on the side of caution.
"""

from __future__ import annotations

import weakref

import torch

from effgrasp.hand import HandModel

__all__ = ["hull_depths", "link_hulls"]

#: Links skipped with ``fingers_only`` (the optimiser's term): their bounding spheres
#: (8 cm for the palm) would pair them with most object points at every step.
_LARGE_LINKS = ("wrist", "palm", "lfmetacarpal")

# Weakly keyed by the hand (see regions._CACHE for why not id()).
_HULLS: weakref.WeakKeyDictionary[HandModel, dict] = weakref.WeakKeyDictionary()


def link_hulls(hand: HandModel) -> dict:
    """Half-spaces (a . x <= b) of every surface link's convex hull, link frame, padded.

    Returns a dict with ``names`` (L,), ``normals`` (L, F, 3), ``offsets`` (L, F) (padded
    rows have a = 0, b = +big so they never bind), ``centre`` (L, 3), ``radius`` (L,).
    """
    if hand in _HULLS:
        return _HULLS[hand]
    names, planes, centres, radii, boxes = [], [], [], [], []
    for name in hand.surface_links:
        hull = hand.description.link_meshes[name].convex_hull
        if hull.volume < 1e-8:  # degenerate helper bodies (thbase, thhub: 2 mm cubes)
            continue
        normals = torch.tensor(hull.face_normals, dtype=hand.dtype)
        offsets = (normals * torch.tensor(hull.triangles[:, 0], dtype=hand.dtype)).sum(-1)
        # Coplanar triangles repeat a plane; keep one (rounded to 0.1 mm, 1e-3 in normal).
        key_rows = torch.cat([torch.round(normals * 1000), torch.round(offsets * 1e4).unsqueeze(-1)], -1)
        uniq, inverse = torch.unique(key_rows, dim=0, return_inverse=True)
        first = torch.full((len(uniq),), len(key_rows)).scatter_reduce(0, inverse, torch.arange(len(key_rows)), "amin")
        planes.append((normals[first], offsets[first]))
        boxes.append(torch.tensor(hull.bounds, dtype=hand.dtype))  # (2, 3) local AABB
        centre = torch.as_tensor(hull.vertices.mean(0), dtype=hand.dtype)
        centres.append(centre)
        radii.append(float((torch.tensor(hull.vertices, dtype=hand.dtype) - centre).norm(dim=-1).max()))
        names.append(name)
    f = max(p[0].shape[0] for p in planes)
    nrm = torch.zeros(len(names), f, 3, dtype=hand.dtype)
    off = torch.full((len(names), f), 1e3, dtype=hand.dtype)
    for i, (a, b) in enumerate(planes):
        nrm[i, : a.shape[0]], off[i, : a.shape[0]] = a, b
    out = {"names": names, "normals": nrm.to(hand.device), "offsets": off.to(hand.device),
           "counts": [int(p[0].shape[0]) for p in planes], "box": torch.stack(boxes).to(hand.device), "centre": torch.stack(centres).to(hand.device), "radius": torch.tensor(radii, dtype=hand.dtype, device=hand.device)}
    _HULLS[hand] = out
    return out



def hull_depths(
    hand: HandModel, h: torch.Tensor, points: torch.Tensor, fingers_only: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth of object points inside link hulls, for every nearby (grasp, link, point).

    Only triples within the link's bounding sphere are formed (chosen without autograd),
    as one flat batch; the depths are differentiable w.r.t. ``h`` when it requires grad.

    Args:
        hand: the hand model.
        h: (B, 33) states.
        points: (P, 3) object surface points, object frame.
        fingers_only: skip the wrist, the palm and the little-finger metacarpal.

    Returns:
        grasp index (M,) long and depth (M,) metres (0 outside the hull).
    """
    hulls = link_hulls(hand)
    sel = [i for i, n in enumerate(hulls["names"]) if not (fingers_only and n in _LARGE_LINKS)]
    names = [hulls["names"][i] for i in sel]
    sel_t = torch.tensor(sel, device=h.device)
    f = max(hulls["counts"][i] for i in sel)  # drop padding no selected link needs
    normals, offsets = hulls["normals"][sel_t, :f], hulls["offsets"][sel_t, :f]
    centre, radius = hulls["centre"][sel_t], hulls["radius"][sel_t]
    pts = points.to(device=h.device, dtype=h.dtype)
    b = h.shape[0]
    tf = hand.link_transforms(h)
    mats = torch.stack([tf[n] for n in names], dim=1)  # (B, L, 4, 4)
    rot, trans = mats[..., :3, :3], mats[..., :3, 3]
    box = hulls["box"][sel_t]  # (L, 2, 3)
    with torch.no_grad():
        # Two cheap pre-tests before the M x F plane test: the bounding sphere, then the
        # link-frame bounding box (a finger's sphere holds many points, its box few).
        centre_w = torch.einsum("blij,lj->bli", rot, centre) + trans  # (B, L, 3)
        dist = torch.cdist(centre_w.reshape(1, -1, 3), pts.unsqueeze(0)).reshape(b, len(names), -1)
        bi, li, pi = torch.nonzero(dist < radius.view(1, -1, 1), as_tuple=True)
        local = torch.einsum("mji,mj->mi", rot[bi, li], pts[pi] - trans[bi, li])
        inside_box = ((local >= box[li, 0]) & (local <= box[li, 1])).all(-1)
        bi, li, pi = bi[inside_box], li[inside_box], pi[inside_box]
    if bi.numel() == 0:
        return bi, h.new_zeros(0)
    local = torch.einsum("mji,mj->mi", rot[bi, li], pts[pi] - trans[bi, li])  # R^T (x - t)
    slack = offsets[li] - torch.einsum("mfj,mj->mf", normals[li], local)  # (M, F)
    return bi, torch.relu(slack.amin(-1))  # > 0 only inside every half-space
