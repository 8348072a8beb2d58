"""SimulationEvalCallback: the simulated evaluation of the grasps `GuidedSamplingCallback` wrote.

Logs `val/<variant>/suc6|suc1|pen_mm|div|valid` for every variant and `val/suc6`,
`val/suc1`, `val/pen_mm`, `val/div`, `val/valid` for the primary one (the guided variant
when present), so that `ModelCheckpoint(monitor="val/suc6", mode="max")` can select
checkpoints. `engine` picks the physics engine ("pybullet", "mujoco" or "both"; with
"both" the unprefixed metrics are pybullet's, and `val/<variant>/suc6_mujoco`,
`val/<variant>/suc6_pybullet` and `val/<variant>/agreement` are logged beside them).
Metrics JSON is written next to each grasp file. The samples come from, and the
results go to, `common.shared_results(trainer)`.
"""

from __future__ import annotations

import time

import lightning as L
from lightning.pytorch.utilities import rank_zero_warn
from omegaconf import OmegaConf

from effgrasp.errors import ConfigError

from .common import VARIANTS, announce, check_choice, check_int, guarded, setting_error, shared_results

__all__ = ["SimulationEvalCallback"]

METRICS = ("suc6", "suc1", "pen_mm", "div", "valid")


class SimulationEvalCallback(L.Callback):
    """Simulate the latest sampled grasps and log the paper's metrics.

    Args:
        workers: simulation worker processes (None: all cores).
        primary: the variant whose metrics are logged without prefix ("guided", or
            "vanilla" when there is no guidance).
        protocol: overrides of `effgrasp.sim.SimProtocol` fields (dict).
        engine: "pybullet", "mujoco" or "both" (`effgrasp.sim.evaluate`'s engine).
        engine_settings: overrides of `effgrasp.sim.mujoco_world.MujocoSettings` (dict).
    """

    def __init__(self, workers: int | None = None, primary: str = "guided", protocol: dict | None = None,
                 engine: str = "pybullet", engine_settings: dict | None = None) -> None:
        super().__init__()
        from effgrasp.sim import SimProtocol
        from effgrasp.sim.engines import engine_names
        from effgrasp.sim.mujoco_world import MujocoSettings

        # Checked when the callback is built, not at the first evaluation, epochs in.
        try:
            engine_names(engine)
        except ValueError:
            raise setting_error("callbacks.sim_eval.engine", engine, "one of pybullet, mujoco, both") from None
        check_choice("callbacks.sim_eval.primary", primary, VARIANTS)
        if workers is not None:
            check_int("callbacks.sim_eval.workers", workers, 1)
        for key, build, value in (("protocol", SimProtocol.from_dict, protocol),
                                  ("engine_settings", MujocoSettings.from_dict, engine_settings)):
            try:
                build(OmegaConf.to_container(value) if OmegaConf.is_config(value) else dict(value or {}))
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"callbacks.sim_eval.{key}: {' '.join(str(exc).split())}") from None
        self.workers, self.primary, self.protocol = workers, primary, dict(protocol or {})
        self.engine, self.engine_settings = engine, dict(engine_settings or {})
        self.latest: dict | None = None
        self._done_epoch: int | None = None
        self._skipped_hand: str | None = None

    def _simulable(self, samples: dict) -> bool:
        """False (with one warning per run) when the samples pose a hand the evaluators do
        not simulate: a DGA dataset's states (`hand_convention`), with or without
        `hand_urdf`. Evaluating them failed every evaluation epoch with the same error."""
        from effgrasp.io.grasps import load_grasps
        from effgrasp.sim.evaluate import SIMULATED_HAND

        files = list((samples.get("files") or {}).values())
        name = load_grasps(files[0])["hand"].get("name") if files else None
        if name in (None, SIMULATED_HAND):
            return True
        if self._skipped_hand != name:
            self._skipped_hand = name
            rank_zero_warn(f"sim_eval: the sampled grasps are states of the hand {name!r}; the "
                           f"evaluators simulate {SIMULATED_HAND!r} only, so no val/suc6 is logged in this run "
                           f"(docs/datasets.md, 'Hand convention')")
        return False

    @guarded("sim_eval")
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        from effgrasp.sim import SimProtocol, evaluate, write_json

        shared = shared_results(trainer)
        samples = shared.samples_of(trainer.current_epoch)
        if samples is None:
            return
        if self._done_epoch == trainer.current_epoch:
            return
        if not self._simulable(samples):
            return
        protocol = SimProtocol(**self.protocol)
        results = {}
        announce(f"[sim_eval] epoch {trainer.current_epoch}: simulating {', '.join(samples['files'])} "
                       f"({self.engine})")
        started = time.perf_counter()
        for variant, path in samples["files"].items():
            metrics = evaluate(path, workers=self.workers, protocol=protocol, per_grasp=True, progress=False,
                               engine=self.engine, engine_settings=self.engine_settings)
            write_json(metrics, path.with_suffix(".metrics.json"))
            results[variant] = metrics
            for key, value in _loggable(metrics).items():
                pl_module.log(f"val/{variant}/{key}", value)
            for name in metrics.get("engines", {}) if len(metrics.get("engines", {})) > 1 else ():
                pl_module.log(f"val/{variant}/suc6_{name}", float(metrics[f"suc6_{name}"]))
            if metrics.get("agreement", {}).get("agreement") is not None:
                pl_module.log(f"val/{variant}/agreement", float(metrics["agreement"]["agreement"]))
        primary = self.primary if self.primary in results else next(iter(results))
        for key, value in _loggable(results[primary]).items():
            pl_module.log(f"val/{key}", value)
        announce(f"[sim_eval] epoch {trainer.current_epoch}: "
                       + ", ".join(f"{v} Suc.6 {m['suc6']:.1f} %" for v, m in results.items())
                       + f" ({time.perf_counter() - started:.0f} s)")
        self.latest = shared.simulations = {"epoch": trainer.current_epoch, "engine": self.engine, "metrics": results}
        self._done_epoch = trainer.current_epoch


def _loggable(metrics: dict) -> dict[str, float]:
    """The METRICS that `metrics` measured: an unmeasured Div (`div_measured`) logged as
    0 would draw a false drop in TensorBoard's curve (effgrasp-eval prints "-")."""
    from effgrasp.sim.report import div_measured

    out = {key: float(metrics[key]) for key in METRICS if metrics.get(key) is not None}
    if not div_measured(metrics):
        out.pop("div", None)
    return out
