"""Batched grasp optimisation: Adam with annealed noise, then a squeeze.

DexGraspNet anneals 6,000 Metropolis-corrected Langevin steps on GPU. On a CPU budget
this module uses plain Adam on (t, rot6d, q) of every hand at once (Adam's moments are
per element, so hands never interact), with

- per-block learning rates (translation in metres, rotation 6D, joints in radians) and a
  cosine decay to ``lr_final_frac`` of them: large early steps find contact, small late
  ones settle penetration;
- Gaussian noise on the state, annealed linearly to zero by ``noise_until`` of the run
  (Langevin-like exploration, so hands do not all fall into the nearest local minimum);
- projection after every step: joints clamped into their limits, the 6D rotation
  re-orthonormalised;
- a final *squeeze*: every finger that is not yet in contact closes along the
  direction that shortens its pad distance (four fingers: only their flexion joints and
  only closing; thumb: all its joints), in small steps, until its pad touches
  (SDF < ``contact_tol``) or a step would push it into the object (> ``pen_tol``),
  which is then undone.

See docs/synth.md for the measured effect of each phase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from tqdm.auto import tqdm

from effgrasp.hand import HandModel
from effgrasp.hand.rotation import matrix_to_rot6d, rot6d_to_matrix

from .objective import GraspEnergy, GraspTerms, GraspWeights
from .regions import FINGERS, hand_regions

__all__ = ["GraspOptimizer", "OptimizeResult", "optimize", "squeeze"]


@dataclass
class OptimizeResult:
    """Outcome of :meth:`GraspOptimizer.run`.

    Attributes:
        states: (B, 33) final states (after the squeeze when enabled).
        energy: (B,) final weighted energy (before the squeeze, which only closes).
        history: per logged step, the batch means of the energy terms.
        terms: the final :class:`GraspTerms`, evaluated on ``states``.
    """

    states: torch.Tensor
    energy: torch.Tensor
    history: list[dict[str, float]] = field(default_factory=list)
    terms: GraspTerms | None = None


class GraspOptimizer:
    """Optimise a batch of hand states on one object.

    Args:
        hand: the hand model.
        obj: the object (``.sdf``).
        weights: energy weights; defaults to :class:`GraspWeights`.
        steps: Adam steps.
        lr_translation: metres per step (Adam's step is ~lr per coordinate).
        lr_rotation: per step on the 6D rotation entries.
        lr_joints: radians per step.
        lr_final_frac: the cosine schedule ends at this fraction of the learning rates.
        noise: std of the state noise at step 0, as a multiple of each block's lr.
        noise_until: fraction of the steps after which the noise is zero.
        squeeze_steps: iterations of the final squeeze (0 disables it).
        active: (B, 5) or (5,) bool, fingers pulled to the surface; None: all five.
    """

    def __init__(
        self,
        hand: HandModel,
        obj,
        weights: GraspWeights | None = None,
        *,
        steps: int = 300,
        lr_translation: float = 2e-3,
        lr_rotation: float = 1e-2,
        lr_joints: float = 3e-2,
        lr_final_frac: float = 0.05,
        noise: float = 1.0,
        noise_until: float = 0.5,
        squeeze_steps: int = 40,
        active: torch.Tensor | None = None,
    ) -> None:
        if int(steps) < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        if min(lr_translation, lr_rotation, lr_joints) <= 0:
            raise ValueError("learning rates must be > 0")
        if not 0.0 <= noise_until <= 1.0:
            raise ValueError(f"noise_until must be in [0, 1], got {noise_until}")
        self.hand, self.obj = hand, obj
        self.energy = GraspEnergy(hand, obj, weights, active=active)
        self.steps = int(steps)
        self.lrs = (float(lr_translation), float(lr_rotation), float(lr_joints))
        self.lr_final_frac = float(lr_final_frac)
        self.noise = float(noise)
        self.noise_until = float(noise_until)
        self.squeeze_steps = int(squeeze_steps)

    def _project(self, t: torch.Tensor, r: torch.Tensor, q: torch.Tensor) -> None:
        lim = self.hand.joint_limits
        q.copy_(torch.maximum(torch.minimum(q, lim[:, 1]), lim[:, 0]))
        r.copy_(matrix_to_rot6d(rot6d_to_matrix(r)))

    def run(self, h_init: torch.Tensor, generator: torch.Generator | None = None,
            progress: bool = True, log_every: int = 10) -> OptimizeResult:
        """Optimise ``h_init``.

        Args:
            h_init: (B, 33) initial states (e.g. from :func:`effgrasp.synth.initialize`).
            generator: torch RNG for the noise; the same seed gives the same result.
            progress: show a tqdm bar.
            log_every: record the term means every this many steps.

        Returns:
            OptimizeResult.

        Raises:
            ValueError: h_init not (B, 33) or not finite.
        """
        hand = self.hand
        h_init = hand.check_state(h_init)
        if h_init.ndim != 2:
            raise ValueError(f"h_init must be shaped (B, {hand.dim}), got {tuple(h_init.shape)}")
        t = h_init[:, :3].clone().requires_grad_(True)
        r = h_init[:, 3:9].clone().requires_grad_(True)
        q = h_init[:, 9:].clone().requires_grad_(True)
        params = (t, r, q)
        opt = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in zip(params, self.lrs)], betas=(0.9, 0.99))
        history: list[dict[str, float]] = []
        noise_steps = max(1, int(self.noise_until * self.steps))
        bar = tqdm(range(self.steps), desc="grasp synth", disable=not progress, leave=False)
        for k in bar:
            # Cosine decay from lr to lr_final_frac * lr.
            frac = self.lr_final_frac + (1 - self.lr_final_frac) * 0.5 * (1 + math.cos(math.pi * k / max(1, self.steps)))
            for group, lr in zip(opt.param_groups, self.lrs):
                group["lr"] = lr * frac
            terms = self.energy(torch.cat(params, dim=-1))
            opt.zero_grad(set_to_none=True)
            terms.total.sum().backward()
            opt.step()
            with torch.no_grad():
                if self.noise > 0 and k < noise_steps:
                    scale = self.noise * (1 - k / noise_steps)
                    for p, lr in zip(params, self.lrs):
                        p.add_(torch.randn(p.shape, generator=generator).to(p) * (scale * lr * frac))
                self._project(t, r, q)
            if k % log_every == 0 or k == self.steps - 1:
                m = terms.means()
                history.append({"step": k, **m})
                bar.set_postfix(E=f"{m['total']:.3f}", dis_cm=f"{100 * m['dis']:.2f}", pen_mm=f"{1000 * m['pen']:.1f}")
        bar.close()
        with torch.no_grad():
            h = torch.cat(params, dim=-1).detach()
            energy = self.energy(h).total
        if self.squeeze_steps > 0:
            h = squeeze(hand, self.obj, h, steps=self.squeeze_steps)
        with torch.no_grad():
            final = self.energy(h)
        return OptimizeResult(states=h, energy=energy, history=history, terms=final)


def _finger_point_masks(hand: HandModel) -> torch.Tensor:
    """(5, N) bool: surface points of each finger (``FINGERS`` order)."""
    reg = hand_regions(hand)
    return torch.stack([reg.point_finger == i for i in range(len(FINGERS))])


def squeeze(
    hand: HandModel,
    obj,
    h: torch.Tensor,
    *,
    steps: int = 40,
    step_rad: float = 0.03,
    contact_tol: float = 0.002,
    pen_tol: float = 0.002,
) -> torch.Tensor:
    """Close each finger until its pad touches the object (batched, no loop over hands).

    Args:
        hand: the hand model.
        obj: the object (``.sdf``).
        h: (B, 33) states.
        steps: maximum closing iterations.
        step_rad: joint-space step length per iteration, radians.
        contact_tol: a finger whose nearest pad point has SDF below this stops (metres).
        pen_tol: a step that pushes any point of the finger deeper than this is undone
            and the finger stops (metres).

    Returns:
        (B, 33) squeezed states.
    """
    reg = hand_regions(hand)
    masks = _finger_point_masks(hand).to(h.dtype)  # (5, N)
    b = h.shape[0]
    # Joints each finger may move, and whether only closing is allowed.
    move = torch.zeros(len(FINGERS), hand.n_joints, dtype=h.dtype, device=h.device)
    move[0, reg.finger_joints[0]] = 1.0  # thumb: any of its joints
    for f in range(1, len(FINGERS)):
        move[f, reg.flex_joints[f]] = 1.0
    closing_only = torch.tensor([False] + [True] * (len(FINGERS) - 1), device=h.device)
    lim = hand.joint_limits
    h = h.detach().clone()
    active = torch.ones(b, len(FINGERS), dtype=torch.bool, device=h.device)

    def measure(state: torch.Tensor):
        s = obj.sdf(hand.surface_points(state))  # (B, N)
        pad = s[:, reg.pad_index].amin(-1)  # (B, 5) signed
        pen = (torch.relu(-s).unsqueeze(1) * masks).amax(-1)  # (B, 5)
        return pad, pen

    for _ in range(int(steps)):
        q = h[:, 9:].clone().requires_grad_(True)
        state = torch.cat([h[:, :9], q], dim=-1)
        s = obj.sdf(hand.surface_points(state))
        pad = s[:, reg.pad_index].amin(-1)  # (B, 5)
        pen = (torch.relu(-s.detach()).unsqueeze(1) * masks).amax(-1)
        active &= (pad.detach() > contact_tol) & (pen < pen_tol)
        if not bool(active.any()):
            break
        # Per-finger gradients: each finger's pad distance depends only on its own joints,
        # so one backward of the sum gives all five at once.
        (grad,) = torch.autograd.grad(pad.sum(), q)
        with torch.no_grad():
            direction = torch.zeros_like(q)
            for f in range(len(FINGERS)):
                g = -grad * move[f]
                if bool(closing_only[f]):
                    # Flexion joints close towards their upper limit (positive angles).
                    g = torch.relu(g)
                g = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-9)
                direction += g * active[:, f:f + 1].to(h.dtype)
            q_new = torch.maximum(torch.minimum(q + step_rad * direction, lim[:, 1]), lim[:, 0])
            trial = torch.cat([h[:, :9], q_new], dim=-1)
            _, pen_new = measure(trial)
            bad = pen_new > pen_tol  # (B, 5) fingers whose step went in
            keep = torch.ones_like(q_new)
            for f in range(len(FINGERS)):
                keep = torch.where((bad[:, f:f + 1] & (move[f] > 0)), torch.zeros_like(keep), keep)
            h[:, 9:] = torch.where(keep > 0, q_new, q.detach())
            active &= ~bad
    return h


def optimize(
    hand: HandModel,
    obj,
    h_init: torch.Tensor,
    steps: int = 300,
    generator: torch.Generator | None = None,
    progress: bool = True,
    weights: GraspWeights | None = None,
    **kwargs,
) -> OptimizeResult:
    """Functional front of :class:`GraspOptimizer`.

    Args:
        hand: the hand model.
        obj: the object.
        h_init: (B, 33) initial states.
        steps: Adam steps.
        generator: torch RNG of the annealing noise.
        progress: tqdm bar.
        weights: energy weights.
        **kwargs: other :class:`GraspOptimizer` options (learning rates, noise, squeeze).

    Returns:
        OptimizeResult.
    """
    return GraspOptimizer(hand, obj, weights, steps=steps, **kwargs).run(h_init, generator=generator, progress=progress)
