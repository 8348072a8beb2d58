"""RerunTrajectoryCallback: a `.rrd` of sampling trajectories per evaluation.

For one validation object and a few of its grasps (from `GuidedSamplingCallback`), it
writes `<run dir>/rerun/epochNNN_<variant>.rrd`: the object mesh, each hand at every ODE
step on the `flow_step` timeline, the energy terms per step as scalar series, and the
final simulation verdict when `SimulationEvalCallback` ran (both read from
`common.shared_results(trainer)`). Headless: files only;
`rerun FILE.rrd` plays one back.
"""

from __future__ import annotations

import lightning as L
import torch

from effgrasp.viz import write_trajectory_recording

from .common import guarded, run_dir, shared_results

__all__ = ["RerunTrajectoryCallback"]


class RerunTrajectoryCallback(L.Callback):
    """Record sampling trajectories to rerun files.

    Args:
        variants: which sampled variants to record.
        object_index: which of the sampled objects.
        n_grasps: how many of its grasps.
        mode: "points" (hand surface points; small files) or "mesh" (posed meshes).
    """

    def __init__(self, variants: tuple[str, ...] = ("vanilla", "guided"), object_index: int = 0, n_grasps: int = 4,
                 mode: str = "points") -> None:
        super().__init__()
        self.variants, self.object_index = tuple(variants), int(object_index)
        self.n_grasps, self.mode = int(n_grasps), mode
        self.written: list = []

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        shared_results(trainer).want_trajectories = True  # the sampler keeps its trajectories

    @torch.no_grad()
    @guarded("rerun_trajectory")
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        shared = shared_results(trainer)
        latest = shared.samples_of(trainer.current_epoch)
        if latest is None:
            return
        sim_latest = shared.simulations_of(latest["epoch"])
        entry = latest["objects"][self.object_index]
        obj = latest["object_model"](entry, pl_module.device)
        hand, energy = latest["hand"], latest["energy"]
        per = latest["grasps_per_object"]
        for variant in self.variants:
            trajs = latest["trajectories"].get(variant)
            if not trajs or trajs[self.object_index] is None:
                continue
            traj = trajs[self.object_index][:, : self.n_grasps]  # (S + 1, n, 33)
            terms = energy(hand, obj, traj.to(pl_module.device))
            energies = {k: getattr(terms, k).cpu() for k in ("total", "erf", "spf", "srf")}
            sim_rows = None
            if sim_latest is not None and variant in sim_latest["metrics"]:
                rows = sim_latest["metrics"][variant].get("per_grasp") or []
                sim_rows = rows[self.object_index * per: self.object_index * per + self.n_grasps]
            path = run_dir(trainer) / "rerun" / f"epoch{latest['epoch']:03d}_{variant}.rrd"
            times = torch.linspace(0.0, 1.0, traj.shape[0])
            self.written.append(write_trajectory_recording(path, obj.display_mesh, hand, traj, energies, sim_rows,
                                                           mode=self.mode, name=f"effgrasp-{variant}", times=times,
                                                           object_name=entry["name"]))
