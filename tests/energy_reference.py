"""The physics energy as it was computed before the culling (issue 12): every hand point
posed by the per-link GEMM + cat, looked up in the SDF grid by the broadcast clamp, and
(original variant) a k-d tree search for every hand point, once per term.

Kept verbatim (modulo names) so that tests and A/B timings compare against the previous
implementation, not against the new one's pieces.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from effgrasp.energy import terms
from effgrasp.energy.physics import EnergyTerms


def pose_surface(hand, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Old `point_sets`: surface (B, N, 3), keypoints (B, M, 3), palm (B, 3) for flat h (B, D)."""
    rot, t, frames = hand._frames(h)
    frames_r = torch.einsum("nij,fnjk->fnik", rot, frames[..., :3, :3])
    frames_t = torch.einsum("nij,fnj->fni", rot, frames[..., :3, 3]) + t.unsqueeze(0)
    r_s, t_s = frames_r[hand._link_frames], frames_t[hand._link_frames]
    n = r_s.shape[1]
    parts = []
    for i in range(len(hand._links)):
        posed = (r_s[i].reshape(n * 3, 3) @ hand._surface_local_t[i]).reshape(n, 3, -1)
        parts.append(posed + t_s[i].unsqueeze(-1))
    surface = torch.cat(parts, dim=2).transpose(1, 2)
    kp = torch.einsum("mnij,mj->mni", frames_r[hand._kp_frames], hand._kp_local) + frames_t[hand._kp_frames]
    palm = torch.einsum("nij,j->ni", frames_r[hand._palm_frame[0]], hand._palm_local) + frames_t[hand._palm_frame[0]]
    return surface, kp.transpose(0, 1), palm


def grid_sdf(grid, points: torch.Tensor) -> torch.Tensor:
    """Old `SDFGrid.__call__`."""
    volume = grid.values[None, None].to(points)
    lower = torch.as_tensor(grid.lower).to(points)
    upper = torch.as_tensor(grid.upper).to(points)
    flat = points.reshape(-1, 3)
    clamped = torch.maximum(torch.minimum(flat, upper), lower)
    to_box = torch.linalg.vector_norm(flat - clamped, dim=-1)
    unit = (clamped - lower) * (2.0 / (upper - lower)) - 1.0
    inside = F.grid_sample(volume, unit.view(1, -1, 1, 1, 3), mode="bilinear", padding_mode="border",
                           align_corners=True).view(-1)
    return (inside + to_box).view(points.shape[:-1])


def reference_energy(energy, hand, obj, h: torch.Tensor) -> EnergyTerms:
    """`energy(hand, obj, h)` the way it was computed before issue 12 (same settings)."""
    lead = h.shape[:-1]
    flat = hand.check_state(h).reshape(-1, hand.dim)
    surface, keypoints, palm = pose_surface(hand, flat)
    zero = torch.zeros(flat.shape[0], dtype=surface.dtype)
    obj_points = obj.points.to(surface)
    erf = spf = srf = zero
    if energy.variant == "eff":
        hand_sdf = grid_sdf(obj.sdf_grid, surface)
        if energy.use_erf:
            erf = terms.erf_eff(hand_sdf)
        if energy.use_spf:
            tips = keypoints[..., [i for i, k in enumerate(hand.keypoint_specs) if k.kind == "tip"], :]
            centre = torch.cat([tips, palm.unsqueeze(-2)], dim=-2).mean(dim=-2)
            spf = terms.spf_eff(surface, hand_sdf, centre, obj_points, obj_points.mean(dim=0), energy.top_k)
        if energy.use_srf:
            srf = terms.srf_eff(keypoints, hand.keypoint_pair_mask, energy.tau_self)
    else:
        if energy.use_erf:
            _, idx = terms.nearest_point_distance(surface, obj_points)
            normals = obj.normals.to(surface)
            signed = ((surface - obj_points[idx]) * normals[idx]).sum(-1)
            erf = torch.relu(-signed).amax(dim=-1)
        if energy.use_spf:
            dist, _ = terms.nearest_point_distance(surface, obj_points)
            close = (dist < energy.spf_threshold).to(dist.dtype)
            spf = (dist * close).sum(-1) / (close.sum(-1) + 1e-5)
        if energy.use_srf:
            srf = terms.srf_original(keypoints, energy.tau_self)
    total = energy.w_erf * erf + energy.w_spf * spf + energy.w_srf * srf
    shape = lambda x: x.reshape(lead)  # noqa: E731
    return EnergyTerms(total=shape(total), erf=shape(erf), spf=shape(spf), srf=shape(srf))
