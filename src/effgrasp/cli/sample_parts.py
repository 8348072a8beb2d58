"""The parts `effgrasp-sample` builds (guidance, energy, hand) and their checks against the checkpoint.

Each is built or checked before the first grasp is sampled: a bad guidance or energy
setting, a checkpoint whose model kind cannot sample with them, a hand the evaluators
do not simulate under evaluate=true.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import hydra
from omegaconf import DictConfig

from ..errors import ConfigError, InputError
from .errors import UserError, one_line, unwrap_instantiation_error

if TYPE_CHECKING:
    from effgrasp.hand import ShadowHand
    from effgrasp.modules import GraspGenerationModule

__all__ = ["build_hand", "build_section", "calls_kernel", "check_evaluable", "check_for_kind", "check_guidance"]


def build_hand(cfg: DictConfig) -> ShadowHand:
    """The hand of the energies, built before any work: its settings fail early.

    Raises:
        UserError: hand_urdf= names no readable file.
        ConfigError: a bad hand setting (e.g. n_surface_points).
    """
    from effgrasp.hand import ShadowHand

    try:
        return ShadowHand(device=cfg.device, n_surface_points=int(cfg.n_surface_points), urdf_path=cfg.hand_urdf)
    except FileNotFoundError as exc:
        raise UserError(f"hand_urdf={cfg.hand_urdf}: {one_line(exc)}") from exc
    except ValueError as exc:  # e.g. n_surface_points too few for the hand's links
        raise ConfigError(f"hand: {one_line(exc)}") from exc


def build_section(section: str, cfg: DictConfig) -> Any:
    """`hydra.utils.instantiate(cfg[section])`; a bad setting becomes one line that starts
    with the section (e.g. "energy: w_erf must be finite and >= 0 ..., got -1").

    Args:
        section: the config key, e.g. "guidance" or "energy".
        cfg: the sample config.

    Raises:
        ConfigError, InputError: a range check of the library failed.
        UserError: another error Hydra wrapped (e.g. an unknown `_target_`).
    """
    from hydra.errors import InstantiationException

    try:
        return hydra.utils.instantiate(cfg[section])
    except Exception as exc:
        inner = exc
        while isinstance(inner, InstantiationException) and inner.__cause__ is not None:
            inner = inner.__cause__
        if isinstance(inner, InputError):  # a range check of the library: keep it an InputError
            kind = ConfigError if isinstance(inner, ConfigError) else InputError
            raise kind(f"{section}: {one_line(inner)}") from exc
        error = unwrap_instantiation_error(exc)
        if error is exc:
            raise
        raise UserError(f"{section}: {error}") from exc


def check_guidance(factory: Any) -> None:
    """`effgrasp.sampling.check_guidance_factory` on the `guidance` config, before a
    checkpoint is loaded or a grasp is sampled."""
    from effgrasp.sampling import check_guidance_factory

    check_guidance_factory(factory)


def check_for_kind(cfg: DictConfig, ckpt: Path, guidance: Any) -> None:
    """Refuse what the checkpoint's model kind cannot sample with (a DDPM and the
    energy-field guidance or method=heun), once its kind is read: reading it costs
    ~50 ms, so this comes before the hand, the kernel warm-up and the model.

    The checks are the library's (`check_ddpm_guidance`, shared with effgrasp-train and
    `GaussianDiffusion.sample`; `sampler_method`, shared with `GraspSampler`).

    Raises:
        ConfigError: naming the checkpoint, its kind and the settings that work.
        InputError, FileNotFoundError: not a readable effgrasp checkpoint.
    """
    from effgrasp.flow import check_ddpm_guidance
    from effgrasp.modules import checkpoint_kind
    from effgrasp.sampling import sampler_method

    kind = checkpoint_kind(ckpt)
    subject = f"ckpt_path={ckpt} (a {kind!r} model)"
    sampler_method(kind, cfg.get("method"), subject)
    if kind == "ddpm":
        check_ddpm_guidance(guidance, subject)


def check_evaluable(cfg: DictConfig, ckpt: Path, module: GraspGenerationModule, hand: ShadowHand) -> None:
    """Refuse evaluate=true, before any sampling, where the grasp file will say its states
    pose a hand the evaluators do not simulate (a model of DGA states, or hand_urdf=):
    the evaluator would refuse the file after all the sampling was done.

    Raises:
        ConfigError: evaluate=true with states of another hand than the simulated one.
    """
    from effgrasp.io.grasps import hand_record
    from effgrasp.sim.evaluate import SIMULATED_HAND

    if not cfg.get("evaluate"):
        return
    name = hand_record(hand, module.hand_convention).get("name")
    if name != SIMULATED_HAND:
        why = (f"{ckpt} was trained on {module.data_info.get('dataset')} states, which pose DGA's ShadowHand URDF"
               if module.hand_convention == "dga_urdf" else f"hand_urdf={cfg.get('hand_urdf')} is another hand")
        raise ConfigError(f"evaluate=true: {why}, and the evaluators simulate {SIMULATED_HAND!r} only "
                          f"(docs/datasets.md, 'Hand convention'); drop evaluate=true")


def calls_kernel(guidance: Any, energy: Any, device: str) -> bool:
    """Whether sampling will call the compiled SDF kernel: energy-field guidance (the
    gradient-free caller) of the paper energy with `fused`, on the CPU.

    Args:
        guidance: the guidance partial (or None).
        energy: the energy object.
        device: the sampling device.
    """
    from effgrasp.flow import EnergyFieldGuidance

    func = getattr(guidance, "func", guidance)  # the config builds a functools.partial
    return (isinstance(func, type) and issubclass(func, EnergyFieldGuidance) and device == "cpu"
            and getattr(energy, "variant", None) == "eff" and bool(getattr(energy, "fused", False)))
