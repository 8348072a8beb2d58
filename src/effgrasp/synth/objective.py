"""The grasp energy the synthesis optimiser minimises, batched over hands.

    E = w_dis E_dis + w_pen E_pen + w_pen_obj E_pen_obj + w_spen E_spen + w_fc E_fc + w_joint E_joint

after DexGraspNet (Wang et al., ICRA 2023), with these choices:

- E_dis (contact distance): for each finger of ``FINGERS`` the smallest |SDF| over its
  pad candidates (distal-link surface points facing the palm, see :mod:`.regions`),
  weighted (thumb x2: without the thumb there is no opposition), summed. DexGraspNet
  draws 4 contact points among candidates all over the hand and re-draws them during
  annealing; fixed pads make plain gradient descent well posed and give fingertip
  (precision-to-power) grasps, the squeeze then adds phalanx contacts.
- E_pen (penetration): sum over hand surface points of ReLU(-SDF), metres. The sum, not
  the max (ERF of the paper), so every point inside gets a gradient.
- E_spen (self-penetration): ``sum relu(tau - d_ij)`` over the hand's collidable
  keypoint pairs (``hand.keypoint_pair_mask``), tau = 2 cm as in DGA.
- E_fc (force closure): DexGraspNet's ``|| G c ||`` with G = [I; [x_i]x] stacked over the
  contacts x_i (the nearest pad point of every finger, object frame, origin = centre of
  mass) and c the contact normals (unit SDF gradients by central differences, so they
  depend smoothly on x). DexGraspNet weighs every contact equally, which makes a thumb
  opposing four fingers *bad* (sum of normals = 3n); here the contact weights lambda
  are the best ones on the simplex, ``E_fc = min_{lambda in simplex} ||G (lambda o c)||``,
  found by projected gradient under no_grad; by the envelope theorem the gradient with
  lambda held fixed is the gradient of the minimum.
- E_pen_obj (object in hand): sum of the depths of object points (every 4th) inside the
  convex hulls of the finger links (:mod:`.hulls`): the SDF term cannot see a thin
  part that passes between the hand's sample points, e.g. a mug handle through a finger.
- E_joint: ReLU distance outside the joint limits (the optimiser also clamps q, so this
  is ~0; it is kept so the energy of an arbitrary state is meaningful).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from effgrasp.hand import HandModel

from .hulls import hull_depths
from .regions import FINGERS, hand_regions

# Hand points farther than this from the surface skip the differentiable SDF query.
_NEAR = 0.01

__all__ = ["GraspEnergy", "GraspTerms", "GraspWeights", "contact_normals", "simplex_projection"]


@dataclass
class GraspWeights:
    """Weights of the synthesis energy (see the module docstring for the terms).

    Defaults were tuned on box/cylinder/sphere/mug/torus with 64 hands (docs/synth.md):
    w_pen > w_dis so that a contact is never bought with penetration; w_spen = w_dis
    (at 10 the little and ring fingers crowded each other in ~40 % of hands); w_fc = 5
    (E_fc is O(1) while E_dis is O(cm) per finger: at 5 opposition shapes the grasp
    without dragging pads off the surface).
    """

    dis: float = 100.0
    pen: float = 300.0
    # Object points inside finger hulls. Off by default: on the five test objects it
    # raised the mug's acceptance 0.64 -> 0.84 but lowered sphere/torus/box (0.94 -> 0.78,
    # 0.92 -> 0.84, 0.63 -> 0.56) and cost 1.5x the time; use 300 for handled objects.
    pen_obj: float = 0.0
    spen: float = 100.0
    fc: float = 5.0
    joint: float = 10.0
    thumb: float = 2.0  # extra factor on the thumb's contact distance
    fc_min_share: float = 0.0  # least share of the contact weight per finger (see _best_weights)
    tau_self: float = 0.02  # metres


@dataclass
class GraspTerms:
    """Energy terms of a batch of hands; every field is (B,) (``total`` is weighted).

    Attributes:
        total: weighted sum.
        dis: sum of per-finger pad distances, metres.
        pen: sum of penetration depths of hand surface points, metres.
        pen_obj: sum of depths of object points inside the finger links' hulls, metres.
        spen: self-penetration, metres.
        fc: force-closure residual (unitless, <= 1).
        joint: joint-limit violation, radians.
        finger_dist: (B, 5) per-finger pad distance (|SDF|), metres.
        contacts: (B, 5, 3) nearest pad point per finger.
        normals: (B, 5, 3) unit object normals at ``contacts``.
    """

    total: torch.Tensor
    dis: torch.Tensor
    pen: torch.Tensor
    pen_obj: torch.Tensor
    spen: torch.Tensor
    fc: torch.Tensor
    joint: torch.Tensor
    finger_dist: torch.Tensor
    contacts: torch.Tensor
    normals: torch.Tensor

    def means(self) -> dict[str, float]:
        """Batch means of the scalar terms (for logs and progress bars)."""
        return {k: float(getattr(self, k).detach().mean()) for k in ("total", "dis", "pen", "pen_obj", "spen", "fc", "joint")}


def contact_normals(obj, points: torch.Tensor, eps: float = 2e-3) -> torch.Tensor:
    """Unit outward normals from central differences of the object SDF.

    Differentiable with respect to ``points`` (a trilinear SDF has piecewise-constant
    autograd normals; differences over ``eps`` smooth them over the grid cells).

    Args:
        obj: object with ``.sdf``.
        points: (..., 3) query points, metres.
        eps: half the difference step, metres.

    Returns:
        (..., 3) unit vectors.
    """
    offsets = torch.eye(3, dtype=points.dtype, device=points.device) * eps  # (3, 3)
    probe = torch.cat([points.unsqueeze(-2) + offsets, points.unsqueeze(-2) - offsets], dim=-2)  # (..., 6, 3)
    s = obj.sdf(probe)
    grad = (s[..., :3] - s[..., 3:]) / (2 * eps)
    return grad / grad.norm(dim=-1, keepdim=True).clamp_min(1e-6)


def simplex_projection(v: torch.Tensor) -> torch.Tensor:
    """Euclidean projection of each row onto the probability simplex.

    Args:
        v: (..., K).

    Returns:
        (..., K), non-negative, rows summing to 1.
    """
    k = v.shape[-1]
    u, _ = torch.sort(v, dim=-1, descending=True)
    css = u.cumsum(-1) - 1.0
    ind = torch.arange(1, k + 1, dtype=v.dtype, device=v.device)
    cond = (u - css / ind) > 0
    rho = cond.to(v.dtype).cumsum(-1).argmax(-1, keepdim=True)  # last True
    theta = css.gather(-1, rho) / (rho + 1).to(v.dtype)
    return torch.relu(v - theta)


def _best_weights(wrench: torch.Tensor, mask: torch.Tensor, iters: int = 30, min_share: float = 0.0) -> torch.Tensor:
    """argmin over the simplex (restricted to ``mask``) of ||wrench @ lambda||^2.

    Args:
        wrench: (B, 6, K) contact wrench columns.
        mask: (B, K) bool, contacts that may carry weight.
        iters: projected-gradient iterations.
        min_share: every allowed contact carries at least ``min_share / K_allowed``
            (0: free weights; 1: DexGraspNet's equal weights).

    Returns:
        (B, K) weights, zero where ``mask`` is False, rows summing to 1.
    """
    with torch.no_grad():
        m = mask.to(wrench.dtype)
        count = m.sum(-1, keepdim=True).clamp_min(1.0)
        floor = m * (min_share / count)  # (B, K)
        free = 1.0 - min_share  # mass left to distribute: lambda = floor + free * mu
        gram = wrench.transpose(1, 2) @ wrench  # (B, K, K)
        # Step 1/L with L the largest eigenvalue bound (trace) keeps PGD monotone.
        step = 1.0 / (gram.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-6) * max(free, 1e-6) ** 2)  # (B,)
        mu = m / count
        big = torch.finfo(wrench.dtype).max / 4
        if free > 0:
            for _ in range(iters):
                lam = floor + free * mu
                g = free * (gram @ lam.unsqueeze(-1)).squeeze(-1)
                mu = mu - step.unsqueeze(-1) * g
                mu = simplex_projection(torch.where(mask, mu, torch.full_like(mu, -big)))
        return floor + free * mu


class GraspEnergy:
    """Batched, differentiable synthesis energy of hands on one object.

    Args:
        hand: the hand model.
        obj: the object (``.sdf``).
        weights: term weights; defaults to :class:`GraspWeights`.
        active: (B, 5) or (5,) bool, fingers whose pads are pulled to the surface and take
            part in force closure (thumb first, ``FINGERS`` order); None: all five.
    """

    def __init__(self, hand: HandModel, obj, weights: GraspWeights | None = None,
                 active: torch.Tensor | None = None) -> None:
        self.hand, self.obj = hand, obj
        self.weights = weights or GraspWeights()
        self.regions = hand_regions(hand)
        self.active = active
        finger_w = torch.ones(len(FINGERS), dtype=hand.dtype, device=hand.device)
        finger_w[0] = self.weights.thumb
        self.finger_weight = finger_w
        # Every 4th object point (1,024 of the default 4,096, ~5 mm apart on a mug) is
        # dense enough to find a handle inside a finger and keeps the term cheap.
        self.object_points = obj.points[::4] if hasattr(obj, "points") else None

    def config(self) -> dict:
        """The weights as a plain dict (stored next to synthesised grasps)."""
        return asdict(self.weights)

    def _penetration(self, surface: torch.Tensor) -> torch.Tensor:
        """(B,) sum of ReLU(-SDF) over the (B, N, 3) hand surface points.

        Only points within ``_NEAR`` of the surface can be inside or get there in one
        step, so the SDF is queried with autograd only at those (a few percent of the
        hand): the SDF's backward costs ~3x its forward on the CPU, and this makes a
        64-hand step several times cheaper. Flat gathers, no loop over hands.
        """
        b = surface.shape[0]
        with torch.no_grad():
            near = self.obj.sdf(surface) < _NEAR  # (B, N)
        bi, ni = torch.nonzero(near, as_tuple=True)
        depth = torch.relu(-self.obj.sdf(surface[bi, ni]))  # (M,)
        return surface.new_zeros(b).index_add(0, bi, depth)

    def __call__(self, h: torch.Tensor) -> GraspTerms:
        """Evaluate the energy.

        Args:
            h: (B, 33) states.

        Returns:
            GraspTerms with (B,) fields.

        Raises:
            ValueError: h is not (B, D).
        """
        if h.ndim != 2 or h.shape[-1] != self.hand.dim:
            raise ValueError(f"h must be shaped (B, {self.hand.dim}), got {tuple(h.shape)}")
        w, reg = self.weights, self.regions
        b = h.shape[0]
        ps = self.hand.point_sets(h)
        pen = self._penetration(ps.surface)
        if w.pen_obj > 0:
            bi, depth = hull_depths(self.hand, h, self.object_points, fingers_only=True)
            pen_obj = h.new_zeros(b).index_add(0, bi, depth)
        else:
            pen_obj = h.new_zeros(b)
        pad_sdf = self.obj.sdf(ps.surface[:, reg.pad_index.flatten()]).view(b, *reg.pad_index.shape)  # (B, 5, K)
        finger_dist, arg = pad_sdf.abs().min(dim=-1)  # (B, 5)
        active = torch.ones(b, len(FINGERS), dtype=torch.bool, device=h.device) if self.active is None \
            else self.active.to(h.device).expand(b, len(FINGERS))
        act_f = active.to(h.dtype)
        dis = (finger_dist * self.finger_weight * act_f).sum(-1)

        idx = reg.pad_index.unsqueeze(0).expand(b, -1, -1).gather(-1, arg.unsqueeze(-1)).squeeze(-1)  # (B, 5)
        contacts = ps.surface.gather(1, idx.unsqueeze(-1).expand(b, len(FINGERS), 3))  # (B, 5, 3)
        normals = contact_normals(self.obj, contacts)
        torque = torch.cross(contacts, normals, dim=-1)
        wrench = torch.cat([normals, torque], dim=-1).transpose(1, 2)  # (B, 6, 5)
        lam = _best_weights(wrench, active, min_share=w.fc_min_share)
        fc = (wrench @ lam.unsqueeze(-1)).squeeze(-1).norm(dim=-1)

        d = torch.cdist(ps.keypoints, ps.keypoints)
        spen = (torch.relu(w.tau_self - d) * self.hand.keypoint_pair_mask).sum(dim=(-2, -1))

        q = h[:, 9:]
        lim = self.hand.joint_limits
        joint = (torch.relu(q - lim[:, 1]) + torch.relu(lim[:, 0] - q)).sum(-1)

        total = w.dis * dis + w.pen * pen + w.pen_obj * pen_obj + w.spen * spen + w.fc * fc + w.joint * joint
        return GraspTerms(total=total, dis=dis, pen=pen, pen_obj=pen_obj, spen=spen, fc=fc, joint=joint,
                          finger_dist=finger_dist, contacts=contacts, normals=normals)
