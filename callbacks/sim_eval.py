"""SimulationEvalCallback: the pybullet evaluation of the grasps `GuidedSamplingCallback` wrote.

Logs `val/<variant>/suc6|suc1|pen_mm|div` for every variant and `val/suc6`, `val/suc1`,
`val/pen_mm`, `val/div` for the primary one (the guided variant when present), so that
`ModelCheckpoint(monitor="val/suc6", mode="max")` can select checkpoints. Metrics JSON
is written next to each grasp file.
"""

from __future__ import annotations

import lightning as L

from .common import guarded
from .guided_sampling import GuidedSamplingCallback

__all__ = ["SimulationEvalCallback"]

METRICS = ("suc6", "suc1", "pen_mm", "div")


class SimulationEvalCallback(L.Callback):
    """Simulate the latest sampled grasps and log the paper's metrics.

    Args:
        workers: simulation worker processes (None: all cores).
        primary: the variant whose metrics are logged without prefix ("guided", or
            "vanilla" when there is no guidance).
        protocol: overrides of `effgrasp.sim.SimProtocol` fields (dict).
    """

    def __init__(self, workers: int | None = None, primary: str = "guided", protocol: dict | None = None) -> None:
        super().__init__()
        self.workers, self.primary, self.protocol = workers, primary, dict(protocol or {})
        self.latest: dict | None = None
        self._done_epoch: int | None = None

    @guarded("sim_eval")
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        from effgrasp.sim import SimProtocol, evaluate, write_json

        sampling = next((cb for cb in trainer.callbacks if isinstance(cb, GuidedSamplingCallback)), None)
        if sampling is None or sampling.latest is None or sampling.latest["epoch"] != trainer.current_epoch:
            return
        if self._done_epoch == trainer.current_epoch:
            return
        protocol = SimProtocol(**self.protocol)
        results = {}
        for variant, path in sampling.latest["files"].items():
            metrics = evaluate(path, workers=self.workers, protocol=protocol, per_grasp=True, progress=False)
            write_json(metrics, path.with_suffix(".metrics.json"))
            results[variant] = metrics
            for key in METRICS:
                if metrics.get(key) is not None:
                    pl_module.log(f"val/{variant}/{key}", float(metrics[key]))
        primary = self.primary if self.primary in results else next(iter(results))
        for key in METRICS:
            if results[primary].get(key) is not None:
                pl_module.log(f"val/{key}", float(results[primary][key]))
        self.latest = {"epoch": trainer.current_epoch, "metrics": results}
        self._done_epoch = trainer.current_epoch
