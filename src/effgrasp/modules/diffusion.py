"""DiffusionModule: the DDPM baseline as in DGA (100 steps, linear beta 1e-4..1e-2, noise
prediction with the same U-Net, L1 loss), sampled by ancestral steps (respaced)."""

from __future__ import annotations

import math
import numbers
from typing import Callable

import torch
import torch.nn.functional as F

from ..errors import ConfigError
from ..flow import GaussianDiffusion
from ..nets import ObjectConditionedNet
from ..sampling import check_count, sampler_method
from .base import GraspGenerationModule

__all__ = ["DiffusionModule"]

PHYSICS_TERMS = ("erf", "spf", "srf")


def _check_physics_weights(weights: dict[str, float]) -> dict[str, float]:
    """`weights` as a dict of finite, non-negative floats over DGA's terms, else a ConfigError.

    Each value is tested for being a finite number >= 0 (not for `w < 0`, which a NaN
    passes and a string breaks with a TypeError).
    """
    try:
        items = dict(weights)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"physics_weights must be a mapping of {PHYSICS_TERMS} to weights, got {weights!r}") from exc
    unknown = set(items) - set(PHYSICS_TERMS)
    bad = {k: w for k, w in items.items()
           if isinstance(w, bool) or not isinstance(w, numbers.Real) or not 0.0 <= float(w) < math.inf}
    if unknown or bad:
        raise ConfigError(f"physics_weights takes finite, non-negative 'erf', 'spf', 'srf', got {items}"
                          + (f" (unknown: {sorted(unknown)})" if unknown else "")
                          + (f" (not finite and >= 0: {sorted(bad)})" if bad else ""))
    return {k: float(w) for k, w in items.items()}


class DiffusionModule(GraspGenerationModule):
    """DDPM on hand states.

    Args:
        net: noise-prediction network (same architecture as the flow model).
        num_steps: T (DGA: 100).
        beta_start, beta_end: linear schedule (DGA: 1e-4, 1e-2).
        loss_type: "l1" (DGA) or "l2".
        physics_weights: DGA's optional physics training losses on the predicted clean
            state, as {"erf": w, "spf": w, "srf": w} (None: off, the default). They need
            the hand the states belong to (`hand_urdf`, default gymnasium-robotics MJCF;
            refused at setup for a DGA dataset's states without it).
        physics_points: object points per grasp used by those losses.
        nfe: respaced sampling steps, capped at num_steps (the capped value is stored).
        method: "ancestral", the DDPM's only one ("euler", in older configs and
            checkpoints, is read as it; "heun" is refused).
        **kwargs: see `GraspGenerationModule`.

    Raises:
        ConfigError: a schedule, nfe, method, physics weight or point count out of range;
            at setup, physics losses on a DGA dataset's states without `hand_urdf`.
    """

    kind = "ddpm"
    kind_for_sampler = "ddpm"

    def __init__(self, net: ObjectConditionedNet, num_steps: int = 100, beta_start: float = 1e-4,
                 beta_end: float = 1e-2, loss_type: str = "l1", optimizer: Callable | None = None,
                 scheduler: Callable | None = None, ema_decay: float | None = None, nfe: int = 100,
                 method: str = "ancestral", clamp_joints: bool = True, seed: int = 0,
                 physics_weights: dict[str, float] | None = None, physics_points: int = 512,
                 hand_urdf: str | None = None) -> None:
        # Built (and so checked) first: the cap on nfe below needs a valid num_steps.
        diffusion = GaussianDiffusion(num_steps, beta_start, beta_end, loss_type)
        check_count("nfe", nfe)
        # "euler" is read as the default because conf/model/ddpm.yaml and the checkpoints
        # written so far carry it, although a DDPM never ran it; heun (or any other) is refused.
        sampler_method("ddpm", None if method == "euler" else method)
        super().__init__(net, optimizer=optimizer, scheduler=scheduler, ema_decay=ema_decay, nfe=min(nfe, num_steps),
                         method="ancestral", clamp_joints=clamp_joints, seed=seed)
        # save_hyperparameters read this __init__'s own arguments: store what is used (the
        # capped nfe, the ancestral method), so hparams, checkpoints and sampler() agree.
        self.hparams["nfe"] = min(nfe, num_steps)
        self.hparams["method"] = "ancestral"
        self.diffusion = diffusion
        weights = _check_physics_weights(physics_weights) if physics_weights is not None else {}
        self.physics_weights = weights or None  # {} is off, as None is
        check_count("physics_points", physics_points)
        self._hand = None

    def setup(self, stage: str) -> None:
        super().setup(stage)
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        self._check_physics_hand(getattr(dm, "hand_convention", None))

    def _check_physics_hand(self, convention: str | None) -> None:
        """Refuse physics losses that would pose a DGA dataset's states on the MJCF hand.

        Those states pose DGA's URDF hand (the last thumb joint has the opposite sign, the
        root frame differs), so the losses would push the model towards other grasps'
        physics for the whole run; the sampling callback only warns, as it only reports.

        Raises:
            ConfigError: physics weights are on, the states are "dga_urdf" and no
                `hand_urdf` is given.
        """
        if self.physics_weights is not None and convention == "dga_urdf" and self.hparams.hand_urdf is None:
            raise ConfigError("model.physics_weights: this dataset's states pose DGA's ShadowHand URDF "
                              "(hand_convention=dga_urdf), and the physics losses would pose them on the "
                              "gymnasium-robotics MJCF hand; set model.hand_urdf to DGA's URDF, or "
                              "model.physics_weights=null (docs/datasets.md, 'Hand convention')")

    def _physics_loss(self, batch: dict, x0_hat: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        from ..energy.batched import batched_original_terms
        from ..energy.field import to_canonical_states
        from ..hand import ShadowHand
        from ..hand.normalization import denormalize

        if self._hand is None:
            self._hand = ShadowHand(device=self.device, n_surface_points=512, urdf_path=self.hparams.hand_urdf)
        raw = denormalize(x0_hat, self.lower, self.upper)
        if self.rotation == "object":
            # The batch's points are already rotated by R^T: the hand is unrotated there.
            eye = torch.eye(3, device=raw.device).expand(raw.shape[0], 3, 3)
            raw = to_canonical_states(raw, "object", eye)
        pts = self._hand.to(self.device).point_sets(raw)
        p = batch["points"].shape[1]
        pick = torch.randperm(p, generator=generator, device=generator.device)[: self.hparams.physics_points]
        terms = batched_original_terms(pts.surface, pts.keypoints, batch["points"][:, pick], batch["normals"][:, pick])
        return sum(w * terms[k].mean() for k, w in self.physics_weights.items())

    def loss(self, net: ObjectConditionedNet, batch: dict, generator: torch.Generator) -> torch.Tensor:
        context = self.encode_batch(net, batch)
        if self.physics_weights is None:
            return self.diffusion.loss(net.bind(context), batch["state"], generator)
        # The noise loss as GaussianDiffusion.loss computes it, keeping the predicted noise
        # for the clean-state estimate the physics losses need (DGA).
        x0 = batch["state"]
        n = torch.randint(0, self.diffusion.num_steps, (x0.shape[0],), generator=generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device)
        x_n = self.diffusion.q_sample(x0, n, noise)
        eps = net(x_n, self.diffusion.time_input(n, x0.dtype), context)
        base = F.l1_loss(eps, noise) if self.diffusion.loss_type == "l1" else F.mse_loss(eps, noise)
        return base + self._physics_loss(batch, self.diffusion.predict_x0(x_n, eps, n), generator)

    def sampler_parts(self) -> dict:
        return {"diffusion": self.diffusion}
