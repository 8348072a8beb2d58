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

from effgrasp.viz import MODES, write_trajectory_recording

from .common import VARIANTS, check_choice, check_int, guarded, run_dir, setting_error, shared_results

__all__ = ["RerunTrajectoryCallback"]


class RerunTrajectoryCallback(L.Callback):
    """Record sampling trajectories to rerun files.

    Args:
        variants: which sampled variants to record.
        object_index: which of the sampled objects.
        n_grasps: how many of its grasps.
        mode: "points" (hand surface points; small files) or "mesh" (posed meshes).

    Raises:
        ConfigError: an unknown variant or mode, or a count out of range, naming its
            config key; at the start of training, an `object_index` past the objects
            `GuidedSamplingCallback` samples.
    """

    #: Where conf/callbacks/rerun_trajectory.yaml puts it: the prefix of the keys in messages.
    config_key = "callbacks.rerun_trajectory"

    def __init__(self, variants: tuple[str, ...] = VARIANTS, object_index: int = 0, n_grasps: int = 4,
                 mode: str = "points") -> None:
        super().__init__()
        key = self.config_key
        # Checked here: the first recording comes epochs into training, and its failure
        # would only be warned about (`guarded`).
        if isinstance(variants, str):  # variants=guided: a one-name list, not its letters
            variants = (variants,)
        self.variants = tuple(check_choice(f"{key}.variants", v, VARIANTS) for v in variants)
        self.object_index = check_int(f"{key}.object_index", object_index, 0)
        self.n_grasps = check_int(f"{key}.n_grasps", n_grasps, 1)
        self.mode = check_choice(f"{key}.mode", mode, MODES)
        self.written: list = []

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        shared_results(trainer).want_trajectories = True  # the sampler keeps its trajectories

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # After every callback's setup, so the sampling callback has said what it samples
        # (whatever the order of the callbacks).
        plan = shared_results(trainer).plan
        if plan is not None and self.object_index >= plan["objects"]:
            raise setting_error(f"{self.config_key}.object_index", self.object_index,
                                f"an integer in [0, {plan['objects'] - 1}] (the objects sampled: "
                                f"callbacks.guided_sampling.max_objects={plan['objects']})")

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
