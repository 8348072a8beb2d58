"""What the flow-matching and diffusion LightningModules share.

- The network arrives built (Hydra `_target_`); its `NetConfig` is saved in the
  checkpoint so `load_module(path)` can rebuild it without the config tree.
- State bounds, rotation mode and joint limits come from the DataModule at `setup` and
  live in buffers / the checkpoint, so a checkpoint samples on its own.
- Randomness of a training step (noise, times, dropout) is seeded by (seed, global
  step), so a run resumed from `last.ckpt` takes exactly the steps of an uninterrupted one.
- Optional EMA of the weights (`torch.optim.swa_utils.AveragedModel`), used for sampling
  and validation when on.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, ClassVar

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from ..errors import ConfigError, InputError
from ..flow.guidance import _check_range
from ..nets import ObjectConditionedNet
from ..nets.config import EncoderConfig, NetConfig, UNetConfig
from ..sampling import GraspSampler, check_count

__all__ = ["GraspGenerationModule", "CHECKPOINT_FORMAT", "checkpoint_kind", "load_module", "net_from_config_dict"]

CHECKPOINT_FORMAT = "effgrasp.ckpt/1"


def net_from_config_dict(d: dict) -> ObjectConditionedNet:
    """Rebuild a network from `dataclasses.asdict(net.config)`."""
    return ObjectConditionedNet(NetConfig(encoder=EncoderConfig(**d["encoder"]), unet=UNetConfig(**d["unet"])))


class GraspGenerationModule(L.LightningModule):
    """Base LightningModule: a network of object-conditioned hand states.

    Args:
        net: the network (`effgrasp.nets.build_net(...)`).
        optimizer: a partial `torch.optim` constructor taking the parameters (Hydra
            `_partial_: true`); default Adam, lr 1e-4 (paper).
        scheduler: optional partial LR scheduler taking the optimiser.
        ema_decay: EMA decay of the weights (None: off); the EMA weights sample and validate.
        nfe: sampling steps (paper: 100).
        method: ODE solver for flow ("euler" | "heun").
        clamp_joints: clamp sampled joints into the limits at the end.
        seed: base seed of the per-step randomness.
    """

    kind: ClassVar[str] = "base"

    def __init__(self, net: ObjectConditionedNet, optimizer: Callable | None = None, scheduler: Callable | None = None,
                 ema_decay: float | None = None, nfe: int = 100, method: str = "euler", clamp_joints: bool = True,
                 seed: int = 0) -> None:
        super().__init__()
        if ema_decay is not None:
            _check_range("ema_decay", ema_decay, lambda x: 0.0 < x < 1.0, "in (0, 1) or null")
        check_count("nfe", nfe)
        # The optimiser and scheduler partials stay out of hparams: checkpoints then load
        # with torch.load(weights_only=True), which Lightning uses when resuming.
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])
        self.net = net
        self.net_config = dataclasses.asdict(net.config)
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.ema = AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(ema_decay), use_buffers=True) \
            if ema_decay is not None else None
        d = net.d_x
        self.register_buffer("lower", -torch.ones(d))
        self.register_buffer("upper", torch.ones(d))
        self.register_buffer("joint_limits", torch.zeros(d - (9 if d == 33 else 3), 2))
        self.rotation = "state" if d == 33 else "object"
        self.data_info: dict[str, Any] = {}
        # (lower, upper, path) of an init_from checkpoint (set by effgrasp-train), for setup
        self.init_bounds: tuple[torch.Tensor, torch.Tensor, str] | None = None
        self.seed = int(seed)

    # ------------------------------------------------------------------ data wiring
    def check_cloud_size(self, num_points: int) -> None:
        """Refuse clouds smaller than the encoder's first level groups (it would refuse
        them itself, in a traceback from the first training step).

        Raises:
            ConfigError: naming data.num_points and the smallest size.
        """
        encoder = self.net.encoder.config
        need = max(encoder.centroids[0], encoder.neighbours[0])
        if num_points < need:
            raise ConfigError(f"data.num_points={num_points}: expected an integer >= {need} (the first level of "
                              f"the point-cloud encoder, model.net, groups {need} points)")

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None:
            return
        dm.setup(stage)
        if dm.state_dim != self.net.d_x:
            raise ValueError(f"the network models D = {self.net.d_x} but data '{dm.name}' with rotation={dm.rotation!r} "
                             f"yields D = {dm.state_dim}; set model.net.d_x={dm.state_dim} (or data.rotation)")
        self.check_cloud_size(dm.num_points)
        self.lower.copy_(dm.lower)
        self.upper.copy_(dm.upper)
        self._warn_if_init_bounds_differ(dm.name)
        first = 9 if dm.rotation == "state" else 3
        self.joint_limits.copy_(torch.stack([dm.lower[first:], dm.upper[first:]], dim=1))
        self.rotation = dm.rotation
        # num_points: the encoder's kNN groups span a region set by the cloud's density, so
        # sampling should feed clouds of the size it was trained on.
        # hand_convention: whose hand the training states pose, so that grasps sampled
        # from this checkpoint later are labelled with it (`io.grasps.hand_record`).
        self.data_info = {"dataset": dm.name, "rotation": dm.rotation, "bounds": dm.bounds,
                          "num_points": int(dm.num_points),
                          "hand_convention": getattr(dm, "hand_convention", "gymnasium_mjcf")}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["effgrasp"] = {"format": CHECKPOINT_FORMAT, "kind": self.kind, "net_config": self.net_config,
                                  "rotation": self.rotation, **self.data_info}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        meta = checkpoint.get("effgrasp", {})
        if meta.get("kind") not in (None, self.kind):
            raise ValueError(f"this checkpoint holds a '{meta['kind']}' model, not a '{self.kind}' one")
        self.rotation = meta.get("rotation", self.rotation)
        # When resuming, `setup` has already described the DataModule in use: keep that
        # and only fill in what it did not say (a checkpoint loaded for sampling has no
        # DataModule, so everything comes from the checkpoint).
        self._check_resumed_bounds(checkpoint)
        self._check_resumed_hand(meta)
        self.data_info = {k: meta[k] for k in ("dataset", "bounds", "num_points", "hand_convention") if k in meta} \
            | self.data_info | {"rotation": self.rotation}

    @property
    def hand_convention(self) -> str:
        """Whose hand the states this model samples pose: "gymnasium_mjcf" (the simulated
        hand) or "dga_urdf" (a model of a DGA dataset). Checkpoints from before it was
        recorded: by the dataset they were trained on."""
        info = self.data_info
        if info.get("hand_convention"):
            return str(info["hand_convention"])
        return "gymnasium_mjcf" if info.get("dataset") in (None, "synthetic") else "dga_urdf"

    def _bounds_gap(self, lower: torch.Tensor, upper: torch.Tensor) -> float:
        """Largest difference between (D,) bounds and this module's (the data's, after setup)."""
        return max(float((lower.cpu() - self.lower.cpu()).abs().max()),
                   float((upper.cpu() - self.upper.cpu()).abs().max()))

    def _warn_if_init_bounds_differ(self, dataset: str) -> None:
        """Fine-tuning (`init_from`) on data normalised with other bounds is allowed (a new
        dataset), but the weights then meet states mapped differently from the ones they
        learnt: say so once, with the size of the change."""
        init = self.init_bounds
        if init is None or init[0].shape != self.lower.shape:
            return
        gap = self._bounds_gap(init[0], init[1])
        if gap > 1e-6:
            rank_zero_warn(f"init_from={init[2]}: its weights were trained on states normalised with other bounds "
                           f"than data '{dataset}' gives (up to {gap:.4g} apart), so fine-tuning starts from a "
                           f"network that reads the states differently; data.bounds of the run it came from keeps "
                           f"them equal")

    def _check_resumed_hand(self, meta: dict) -> None:
        """Refuse to resume a model of one hand's states on data that says they pose
        another (`data.hand_convention` changed): its samples would be labelled, and
        judged, as the other hand's."""
        now, then = self.data_info.get("hand_convention"), meta.get("hand_convention")
        if "dataset" in self.data_info and now and then and now != then:
            raise ConfigError(f"the checkpoint was trained on states of hand_convention={then!r}, and data "
                              f"'{self.data_info['dataset']}' now says {now!r}; resume with "
                              f"data.hand_convention={then}, or start a new run from its weights (init_from=...)")

    def _check_resumed_bounds(self, checkpoint: dict) -> None:
        """Refuse to resume onto a DataModule that normalises with other bounds than the
        checkpoint's: Lightning restores the checkpoint's after `setup` copied the data's,
        so the batches and the sampler would use two normalisations without a word."""
        if "dataset" not in self.data_info:  # loaded for sampling: no DataModule to compare with
            return
        state = checkpoint.get("state_dict") or {}
        old_lower, old_upper = state.get("lower"), state.get("upper")
        if old_lower is None or old_upper is None or old_lower.shape != self.lower.shape:
            return
        gap = self._bounds_gap(old_lower, old_upper)
        if gap > 1e-6:
            was = (checkpoint.get("effgrasp") or {}).get("bounds")
            raise ConfigError(f"the checkpoint's normalisation bounds (bounds={was!r}) differ from data "
                              f"'{self.data_info['dataset']}' with bounds={self.data_info.get('bounds')!r} by up to "
                              f"{gap:.4g} (the bounds it computes changed since the checkpoint, or other data); "
                              f"resume with the data settings it was trained with, or start a new run from its "
                              f"weights (init_from=...)")

    # ------------------------------------------------------------------ optimisation
    def check_optimizer(self, name: str = "optimizer") -> None:
        """Build the optimiser (and scheduler) once on this module's parameters, so that a bad
        setting is found before training: Lightning builds them inside `fit`, where
        `lr=-1` is a 45-line traceback and `lr=abc` a TypeError that does not name lr.

        Args:
            name: how the user names the optimiser's section (`model.optimizer`); the
                scheduler's is the same with `scheduler`.

        Raises:
            ConfigError: naming the setting and what was expected.
        """
        if self.optimizer_factory is None:
            return
        lr = getattr(self.optimizer_factory, "keywords", {}).get("lr")
        if lr is not None and (isinstance(lr, bool) or not isinstance(lr, (int, float)) or not 0 < lr < float("inf")):
            raise ConfigError(f"{name}.lr={lr!r}: expected a number > 0")
        try:
            optimizer = self.optimizer_factory(params=self.net.parameters())
        except (TypeError, ValueError) as exc:  # torch's messages name the argument: "Invalid beta parameter ..."
            raise ConfigError(f"{name}: {exc}") from exc
        if self.scheduler_factory is not None:
            scheduler_name = name.rpartition(".")[0] + ".scheduler" if "." in name else "scheduler"
            try:
                self.scheduler_factory(optimizer=optimizer)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{scheduler_name}: {exc}") from exc

    def configure_optimizers(self):
        factory = self.optimizer_factory or (lambda params: torch.optim.Adam(params, lr=1e-4))
        opt = factory(params=self.net.parameters())
        if self.scheduler_factory is None:
            return opt
        return {"optimizer": opt, "lr_scheduler": {"scheduler": self.scheduler_factory(optimizer=opt),
                                                    "interval": "step"}}

    def step_generator(self, offset: int = 0) -> torch.Generator:
        """A generator seeded by (seed, global step): resumed runs draw what uninterrupted ones do."""
        gen = torch.Generator(device=self.device)
        gen.manual_seed(self.seed * 1_000_003 + int(self.global_step) * 7919 + offset)
        return gen

    def on_train_batch_start(self, batch, batch_idx: int) -> None:
        # Dropout draws from torch's global generator; reseeding it per step from
        # (seed, step) is what makes a resumed run bit-for-bit the uninterrupted one.
        torch.manual_seed(self.seed * 1_000_003 + int(self.global_step) * 7919 + 1)

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        if self.ema is not None:
            self.ema.update_parameters(self.net)

    def loss(self, net: ObjectConditionedNet, batch: dict, generator: torch.Generator) -> torch.Tensor:
        raise NotImplementedError

    @staticmethod
    def encode_batch(net: ObjectConditionedNet, batch: dict) -> torch.Tensor:
        """(B, T, C) context of a batch, encoding each distinct cloud once.

        Items with equal `batch["cloud_group"]` carry the same points (the DataModule's
        `grasps_per_cloud`); their context is computed once and repeated, which is the
        same tensor as encoding every item.
        """
        points, normals = batch["points"], batch.get("normals")
        group = batch.get("cloud_group")
        if group is None:
            return net.encode(points, normals)
        groups, inverse = torch.unique(group, return_inverse=True)
        if groups.numel() == group.numel():
            return net.encode(points, normals)
        rows = torch.arange(group.numel(), device=group.device)
        first = torch.full((groups.numel(),), group.numel(), dtype=torch.long, device=group.device)
        first = first.scatter_reduce(0, inverse, rows, reduce="amin")
        context = net.encode(points[first], None if normals is None else normals[first])
        return context[inverse]

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss = self.loss(self.net, batch, self.step_generator())
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=True, batch_size=batch["state"].shape[0])
        return loss

    def validation_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        gen = torch.Generator(device=self.device).manual_seed(self.seed * 31 + batch_idx)
        loss = self.loss(self.sampling_net, batch, gen)
        self.log("val/loss", loss, prog_bar=True, on_epoch=True, batch_size=batch["state"].shape[0])
        return loss

    # ------------------------------------------------------------------ sampling
    @property
    def sampling_net(self) -> ObjectConditionedNet:
        """The EMA network when EMA is on, else the trained one."""
        return self.ema.module if self.ema is not None else self.net

    def sampler(self, nfe: int | None = None, method: str | None = None) -> GraspSampler:
        """A `GraspSampler` with this module's network, bounds and settings."""
        return GraspSampler(self.sampling_net, self.lower, self.upper, rotation=self.rotation, kind=self.kind_for_sampler,
                            nfe=nfe or self.hparams.nfe, method=method or self.hparams.method,
                            joint_limits=self.joint_limits if self.hparams.clamp_joints else None,
                            **self.sampler_parts())

    kind_for_sampler: ClassVar[str] = "flow"

    def sampler_parts(self) -> dict:
        return {}


def _read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> tuple[dict, dict]:
    """The checkpoint dict and its effgrasp record, checked (see `load_module` for the errors)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        raise InputError(f"{path}: not a readable checkpoint ({exc})") from exc
    meta = ckpt.get("effgrasp") if isinstance(ckpt, dict) else None
    if not meta or meta.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not an effgrasp checkpoint (no '{CHECKPOINT_FORMAT}' record)")
    if meta.get("kind") not in ("flow", "ddpm"):
        raise InputError(f"{path}: unknown model kind {meta.get('kind')!r}")
    return ckpt, meta


def checkpoint_kind(path: str | Path) -> str:
    """The model kind ("flow" or "ddpm") of a checkpoint, without building the model.

    Reading the file takes ~50 ms for the shipped 13 MB checkpoints (the network is not
    built, no weights are copied), so a CLI can refuse settings the kind cannot sample
    with before the slower work (hand, SDF kernel, meshes).

    Raises:
        FileNotFoundError, InputError: as `load_module`.
    """
    return _read_checkpoint(path)[1]["kind"]


def load_module(path: str | Path, map_location: str | torch.device = "cpu") -> GraspGenerationModule:
    """Load a flow-matching or diffusion module from a checkpoint, whatever its config.

    Raises:
        FileNotFoundError: no such checkpoint.
        ValueError: not an effgrasp checkpoint, or unreadable.
        InputError: weights that do not fit the network of the checkpoint's net_config.
    """
    from .diffusion import DiffusionModule
    from .flow_matching import FlowMatchingModule

    path = Path(path)
    ckpt, meta = _read_checkpoint(path, map_location)
    cls = {"flow": FlowMatchingModule, "ddpm": DiffusionModule}[meta["kind"]]
    hparams = {k: v for k, v in ckpt.get("hyper_parameters", {}).items() if k not in ("optimizer", "scheduler")}
    module = cls(net=net_from_config_dict(meta["net_config"]), **hparams)
    module.on_load_checkpoint(ckpt)
    from ..io.checkpoint import load_weights

    load_weights(module, ckpt.get("state_dict"), path)  # a mismatch is one line, not a RuntimeError
    return module.eval()
