"""Normalisation bounds of a grasp DataModule's states: which set applies (`resolve_bounds`)
and the (D,) lower and upper ends it gives (`normalization_bounds`).

The network sees each state dimension mapped from [lower, upper] to [-1, 1]
(`effgrasp.hand.normalization`). Three sets, `BOUNDS`:
- "hand": the ShadowHand's joint limits and +-0.3 m of translation;
- "dga": DexGrasp-Anything's fixed bounds (its URDF's joint ranges), with the translation
  widened in `rotation: state` to hold every rotation of DGA's object-frame box;
- "data": the training states' range + 5 %.

D is 33 with `rotation: state` and 27 with `rotation: object` (the 6D rotation is not a
state dimension there). `GraspDataModule.setup` calls these once, on its training split.
"""

from __future__ import annotations

import torch

from effgrasp.errors import ConfigError
from effgrasp.hand.normalization import (
    DGA_JOINT_LOWER,
    DGA_JOINT_UPPER,
    DGA_TRANSLATION_LOWER,
    DGA_TRANSLATION_UPPER,
)
from effgrasp.hand.rotation import rot6d_to_matrix

from .settings import check_choice

__all__ = ["BOUNDS", "bounds_states", "normalization_bounds", "object_frame_states", "resolve_bounds"]

BOUNDS = ("hand", "dga", "data")


def resolve_bounds(bounds: str | None, default_bounds: str, hand_convention: str) -> str:
    """The bounds set a DataModule uses: `bounds`, or its default for the hand its states pose.

    Args:
        bounds: `data.bounds` as configured (None: the default).
        default_bounds: the dataset's default (`GraspDataModule.default_bounds`).
        hand_convention: whose hand the states pose ("dga_urdf" or "gymnasium_mjcf").

    Returns:
        One of `BOUNDS`.

    Raises:
        ConfigError: a name not in `BOUNDS`, or "dga" for states of the simulated hand.
    """
    # DGA's fixed bounds hold its URDF's joint ranges (the last thumb joint in [0, 1]):
    # states of the simulated hand (THJ0 in [-1.571, 0]) take the hand's own limits.
    bounds = bounds or ("hand" if hand_convention == "gymnasium_mjcf" else default_bounds)
    check_choice("data.bounds", bounds, BOUNDS)
    if bounds == "dga" and hand_convention == "gymnasium_mjcf":
        raise ConfigError("data.bounds=dga holds DGA's URDF joint ranges (its last thumb joint in [0, 1], the "
                          "simulated hand's in [-1.571, 0]), and the sampler clamps into them; states of the "
                          "simulated hand (hand_convention=gymnasium_mjcf) take data.bounds=hand or data")
    return bounds


def object_frame_states(states: torch.Tensor) -> torch.Tensor:
    """Canonical states in the object-rotated frame.

    Args:
        states: (N, 33) canonical states `[t, rot6d(R), q]`.

    Returns:
        (N, 27) `[R^T t, q]`.
    """
    rot = rot6d_to_matrix(states[:, 3:9])
    return torch.cat([torch.einsum("nji,nj->ni", rot, states[:, :3]), states[:, 9:]], dim=1)


def bounds_states(states: torch.Tensor, rotation: str) -> torch.Tensor:
    """The training states the "data" bounds are taken from, in the 33-D layout.

    Args:
        states: (N, 33) canonical training states.
        rotation: "state" (returned as they are) or "object" (`[R^T t, 0 (6), q]`: the
            translation the network sees, and a rotation slot `normalization_bounds`
            drops).

    Returns:
        (N, 33).
    """
    if rotation != "object":
        return states
    object_frame = object_frame_states(states)
    return torch.cat([object_frame[:, :3], torch.zeros(len(object_frame), 6), object_frame[:, 3:]], dim=1)


def normalization_bounds(bounds: str, rotation: str, train_states: torch.Tensor) -> tuple[torch.Tensor,
                                                                                       torch.Tensor]:
    """The lower and upper ends of each state dimension.

    Args:
        bounds: one of `BOUNDS`.
        rotation: "state" or "object".
        train_states: (N, 33) training states (`bounds_states`); read only for "data",
            which needs N >= 1 (the caller refuses an empty training split first).

    Returns:
        lower, upper: (D,) float32 each, D = 33 ("state") or 27 ("object").
    """
    if bounds == "hand":
        from effgrasp.hand import ShadowHand

        hand = ShadowHand(n_surface_points=256)
        lower, upper = hand.lower.cpu(), hand.upper.cpu()
    elif bounds == "dga":
        ones = torch.ones(6)
        t_lower, t_upper = torch.tensor(DGA_TRANSLATION_LOWER), torch.tensor(DGA_TRANSLATION_UPPER)
        if rotation == "state":
            # DGA's translation bounds are of R^T t (its object-rotated frame); the 33-D
            # state holds t itself, which can point anywhere. The cube of the farthest
            # corner's distance holds every rotation of DGA's box (with the box itself,
            # in-box translations of rotated grasps normalised to -2.9 .. 6.0).
            reach = torch.maximum(t_lower.abs(), t_upper.abs()).norm()
            t_lower, t_upper = -reach.expand(3), reach.expand(3)
        lower = torch.cat([t_lower, -ones, torch.tensor(DGA_JOINT_LOWER)])
        upper = torch.cat([t_upper, ones, torch.tensor(DGA_JOINT_UPPER)])
    else:
        lo, hi = train_states.min(dim=0).values, train_states.max(dim=0).values
        pad = 0.05 * (hi - lo).clamp_min(1e-3)
        lower, upper = lo - pad, hi + pad
        lower[3:9], upper[3:9] = -1.0, 1.0
    if rotation == "object":
        keep = torch.cat([torch.arange(3), torch.arange(9, lower.shape[0])])
        lower, upper = lower[keep], upper[keep]
    return lower.float(), upper.float()
