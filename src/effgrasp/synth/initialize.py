"""Initial hand states around an object: palm towards it, fingers open, thumb opposed.

Recipe (in the spirit of DexGraspNet's initialisation, which samples hands on an inflated
convex hull looking inwards):

1. An approach direction ``u`` uniform on the sphere (``-u`` is where the palm looks,
   optionally jittered by a few degrees so the palm does not always aim at the centre).
2. A roll about ``u``: the finger direction is uniform in the plane orthogonal to ``u``.
3. Joints at an open pose (fingers almost straight, thumb turned towards opposition)
   plus small Gaussian jitter, clamped into the limits.
4. The hand starts far out along ``u`` and is *sphere-traced* in along ``-u``: each
   iteration moves it by a fraction of (min SDF over hand surface points - gap). The
   SDF is a distance bound, so this never jumps into the object and converges to the
   first pose where the nearest hand point is ``gap`` from the surface. Works for
   non-convex objects (a torus seen through its hole, a mug's handle) without a ray
   cast against the mesh.
"""

from __future__ import annotations

import math

import torch

from effgrasp.hand import HandModel
from effgrasp.hand.rotation import axis_angle_to_matrix

from .regions import hand_regions

__all__ = ["OPEN_POSE", "initialize", "sample_directions"]

#: Mean joint angles (radians) of the open pose, by joint name; unlisted joints are 0.
#: Fingers slightly bent (a small MCP/PIP flexion keeps the pads facing the object
#: when they first close), thumb opposed (THJ3 swings it in front of the palm, THJ4
#: rolls its pad towards the fingers).
OPEN_POSE: dict[str, float] = {
    "FFJ2": 0.1, "FFJ1": 0.1, "MFJ2": 0.1, "MFJ1": 0.1, "RFJ2": 0.1, "RFJ1": 0.1,
    "LFJ2": 0.1, "LFJ1": 0.1, "THJ4": 0.3, "THJ3": 0.6,
}


def sample_directions(n: int, generator: torch.Generator | None = None,
                      device: str | torch.device = "cpu") -> torch.Tensor:
    """Directions uniform on the unit sphere (normalised Gaussians).

    Args:
        n: how many.
        generator: torch RNG (CPU).

    Returns:
        (n, 3) unit vectors.
    """
    d = torch.randn(n, 3, generator=generator)
    return (d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)).to(device)


def _orthonormal(u: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """(n, 3) unit vectors orthogonal to `u` (n, 3), uniform in that plane."""
    v = torch.randn(u.shape, generator=generator).to(u)
    v = v - (v * u).sum(-1, keepdim=True) * u
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def initialize(
    hand: HandModel,
    obj,
    n: int,
    generator: torch.Generator | None = None,
    *,
    directions: torch.Tensor | None = None,
    jitter_deg: float = 10.0,
    gap: tuple[float, float] = (0.01, 0.02),
    joint_jitter: float = 0.05,
    thumb_jitter: float = 0.15,
    trace_iters: int = 40,
) -> torch.Tensor:
    """Hands around ``obj``, palm towards it, nearest hand point ``gap`` off its surface.

    Args:
        hand: the hand model.
        obj: an :class:`effgrasp.objects.ObjectModel` (needs ``.sdf`` and ``.bounds``).
        n: number of hands.
        generator: torch RNG; the same seed gives the same states.
        directions: (n, 3) approach directions (object -> hand) instead of uniform ones.
        jitter_deg: std of the tilt of the palm's viewing axis away from ``-u``, degrees.
        gap: (lo, hi) metres; each hand's clearance is uniform in it.
        joint_jitter: std (rad) of the Gaussian jitter on finger joints.
        thumb_jitter: std (rad) on the thumb joints (its opposition varies more).
        trace_iters: sphere-tracing iterations.

    Returns:
        (n, 33) states (t, rot6d, q), de-normalised, on the hand's device.

    Raises:
        ValueError: n < 1, a bad gap or directions of the wrong shape.
    """
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    lo, hi = float(gap[0]), float(gap[1])
    if not 0.0 < lo <= hi:
        raise ValueError(f"gap must be (lo, hi) with 0 < lo <= hi (metres), got {gap}")
    dev, dt = hand.device, hand.dtype
    reg = hand_regions(hand)
    if directions is None:
        u = sample_directions(n, generator, dev)
    else:
        u = torch.as_tensor(directions, dtype=dt, device=dev)
        if u.shape != (n, 3):
            raise ValueError(f"directions must be shaped ({n}, 3), got {tuple(u.shape)}")
        u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-9)

    # World triad: A = where the palm looks, B = where the fingers point, C = A x B.
    finger = _orthonormal(u, generator)
    look = -u
    if jitter_deg > 0:
        # Tilt the viewing axis about a random axis orthogonal to it.
        axis = _orthonormal(look, generator)
        angle = torch.randn(n, generator=generator).to(dev) * math.radians(jitter_deg)
        tilt = axis_angle_to_matrix(axis, angle)
        look = torch.einsum("nij,nj->ni", tilt, look)
        finger = torch.einsum("nij,nj->ni", tilt, finger)
    world = torch.stack([look, finger, torch.cross(look, finger, dim=-1)], dim=-1)  # (n, 3, 3) columns
    a, b = reg.palm_dir, reg.finger_dir
    local = torch.stack([a, b, torch.cross(a, b, dim=-1)], dim=-1)  # (3, 3) columns
    rot = world @ local.T  # maps local triad onto world triad

    q = torch.zeros(n, hand.n_joints, dtype=dt, device=dev)
    names = list(hand.joint_names)
    for j, v in OPEN_POSE.items():
        if j in names:
            q[:, names.index(j)] = v
    sigma = torch.full((hand.n_joints,), joint_jitter, dtype=dt, device=dev)
    sigma[reg.finger_joints[0]] = thumb_jitter
    wrist = [i for i, nm in enumerate(names) if nm.startswith("WR")]
    sigma[wrist] = joint_jitter / 2
    q = q + torch.randn(n, hand.n_joints, generator=generator).to(dev) * sigma
    q = torch.maximum(torch.minimum(q, hand.joint_limits[:, 1]), hand.joint_limits[:, 0])

    # Start with the palm point far out on the approach ray, then trace inwards.
    radius = float(abs(obj.bounds).max()) * math.sqrt(3.0)
    start = radius + 0.25
    gaps = lo + (hi - lo) * torch.rand(n, generator=generator).to(dev)
    palm_world = u * start
    t = palm_world - torch.einsum("nij,j->ni", rot, reg.palm_point)
    with torch.no_grad():
        for _ in range(int(trace_iters)):
            h = hand.make_state(t, rot, q)
            clearance = obj.sdf(hand.surface_points(h)).amin(dim=-1)  # (n,)
            # 0.8 of the bound: the SDF outside its grid box is an upper bound of the
            # distance, so a full step could overshoot by a little.
            step = 0.8 * (clearance - gaps)
            t = t - u * step.unsqueeze(-1)
        h = hand.make_state(t, rot, q)
    return h
