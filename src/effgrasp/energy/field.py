"""The physics energy seen from the sampler's space (normalised network states).

The guidance (`effgrasp.flow.guidance.EnergyFieldGuidance`) works on normalised states
of shape (B, K, D) and needs one energy per proposal, (B, K). This module does the
wiring the paper's step iii implies: de-normalise, express the state in the object's
canonical frame (undoing the random object rotation of DGA's `rotation: object` mode),
and evaluate `PhysicsEnergy` on the object, all in one batched call.
"""

from __future__ import annotations

import torch

from ..hand.normalization import denormalize
from ..hand.rotation import matrix_to_rot6d
from .physics import EnergyTerms, PhysicsEnergy

__all__ = ["SamplerSpaceEnergy", "to_canonical_states"]


def to_canonical_states(x: torch.Tensor, rotation_mode: str, object_rotation: torch.Tensor | None) -> torch.Tensor:
    """De-normalised sampler states -> canonical-frame 33-D hand states.

    Args:
        x: (B, ..., D) de-normalised states: D = 33 (`state` mode) or 27 (`object` mode,
            `[t', q]` of an unrotated hand in the frame of the object rotated by Q).
        rotation_mode: "state" or "object".
        object_rotation: (B, 3, 3) the rotations Q applied to the object (object mode).

    Returns:
        (B, ..., 33) states `[t, rot6d(R), q]` in the object's own frame: R = Q^T, t = Q^T t'.
    """
    if rotation_mode == "state":
        return x
    if rotation_mode != "object":
        raise ValueError(f"rotation_mode must be 'state' or 'object', got {rotation_mode!r}")
    if object_rotation is None:
        raise ValueError("object rotation mode needs the (B, 3, 3) object rotations")
    b = x.shape[0]
    extra = x.dim() - 2
    q_t = object_rotation.transpose(1, 2).reshape(b, *([1] * extra), 3, 3)
    t = (q_t @ x[..., :3].unsqueeze(-1)).squeeze(-1)
    r6 = matrix_to_rot6d(q_t).expand(*x.shape[:-1], 6)
    return torch.cat([t, r6, x[..., 3:]], dim=-1)


class SamplerSpaceEnergy:
    """`energy_fn(x (B, K, D)) -> (B, K)` for the guidance, from a hand, an object and bounds.

    Args:
        hand: `HandModel` the states are for.
        obj: `ObjectModel` (object frame = the states' canonical frame).
        energy: the `PhysicsEnergy` to evaluate.
        lower, upper: (D,) normalisation bounds of the sampler's states.
        rotation_mode: "state" (33-D) or "object" (27-D, see `to_canonical_states`).
        object_rotation: (B, 3, 3) per-grasp object rotations for object mode.

    Attributes:
        last_terms: the `EnergyTerms` of the latest call (for logging), or None.
    """

    def __init__(self, hand, obj, energy: PhysicsEnergy, lower: torch.Tensor, upper: torch.Tensor,
                 rotation_mode: str = "state", object_rotation: torch.Tensor | None = None) -> None:
        self.hand, self.obj, self.energy = hand, obj, energy
        self.lower, self.upper = lower, upper
        self.rotation_mode = rotation_mode
        self.object_rotation = object_rotation
        self.last_terms: EnergyTerms | None = None
        self.calls = 0

    def states(self, x: torch.Tensor) -> torch.Tensor:
        """(B, ..., D) normalised -> (B, ..., 33) canonical de-normalised states."""
        raw = denormalize(x, self.lower.to(x.device), self.upper.to(x.device))
        rot = None if self.object_rotation is None else self.object_rotation.to(x.device)
        return to_canonical_states(raw, self.rotation_mode, rot)

    def terms(self, x: torch.Tensor) -> EnergyTerms:
        """All energy terms of normalised states (B, ..., D)."""
        return self.energy(self.hand, self.obj, self.states(x))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Total energy (B, K) of normalised proposals x (B, K, D)."""
        self.calls += 1
        self.last_terms = self.terms(x)
        return self.last_terms.total
