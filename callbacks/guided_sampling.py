"""GuidedSamplingCallback: sample grasps for validation objects, vanilla and guided side by side.

Every `every_n_epochs` validations, for the first `max_objects` objects of the split, it
samples `grasps_per_object` grasps with the module's sampler once per variant
(`vanilla`: no guidance; `guided`: the configured guidance with the configured energy),
logs the final grasps' energy terms (`val/<variant>/erf|spf|srf|total`) and the time per
grasp, and writes one grasp file per variant into `<run dir>/samples/`. The simulation
and rerun callbacks read what it produced from `common.shared_results(trainer).samples`
(also kept as `latest`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn

from data_modules.checks import SPLITS
from effgrasp.energy import PhysicsEnergy
from effgrasp.errors import ConfigError
from effgrasp.io.grasps import hand_record, load_object, save_grasps
from effgrasp.sampling import check_guidance_factory

from .common import announce, check_choice, check_int, due, guarded, run_dir, setting_error, shared_results

__all__ = ["GuidedSamplingCallback"]


def _checked_urdf(key: str, path: str | None) -> str | None:
    """`hand_urdf` with `~` expanded, if it names a file (the hand is built at the first
    evaluation, epochs in)."""
    if path is None:
        return None
    expanded = Path(str(path)).expanduser()
    if not expanded.is_file():
        raise setting_error(key, str(path), "a hand URDF file or null; there is no such file")
    return str(expanded)


class GuidedSamplingCallback(L.Callback):
    """Sample and score grasps on validation objects during training.

    Args:
        every_n_epochs: run on epochs N, 2N, ... and the last one (0: never).
        split: the DataModule split whose objects are sampled ("train", "val" or "test").
        max_objects: how many of its objects (`objects()` order: each object at its
            smallest scale by name, then the other scales).
        grasps_per_object: grasps per object and variant.
        guidance: a guidance factory (Hydra partial of `EnergyFieldGuidance` /
            `GradientGuidance`) for the `guided` variant; None runs vanilla only.
        energy: the energy for guidance and for the logged energy terms.
        nfe: sampling steps (None: the module's).
        n_surface_points: hand surface points for the energies.
        hand_urdf: the hand description of the dataset (None: gymnasium-robotics MJCF).
        seed: sampling seed (fixed, so epochs are comparable).
        keep_trajectories: keep ODE trajectories (set automatically when a
            `RerunTrajectoryCallback` asks for them through `shared_results`).

    Raises:
        ConfigError: a setting out of range (an unknown split, a count < 1, a missing
            `hand_urdf`, a guidance argument), naming its config key; at `setup`, a split
            without grasps or an nfe the model's sampler does not take.
    """

    #: Where conf/callbacks/guided_sampling.yaml puts it: the prefix of the keys in messages.
    config_key = "callbacks.guided_sampling"

    def __init__(self, every_n_epochs: int = 5, split: str = "val", max_objects: int = 4, grasps_per_object: int = 8,
                 guidance: Callable | None = None, energy: PhysicsEnergy | None = None, nfe: int | None = None,
                 n_surface_points: int = 1024, hand_urdf: str | None = None, seed: int = 0,
                 keep_trajectories: bool = False) -> None:
        super().__init__()
        key = self.config_key
        # Checked here, not at the first evaluation: that comes epochs into training, and
        # its failure would only be warned about (`guarded`).
        self.every_n_epochs = check_int(f"{key}.every_n_epochs", every_n_epochs, 0)
        self.split = check_choice(f"{key}.split", split, SPLITS)
        self.max_objects = check_int(f"{key}.max_objects", max_objects, 1)
        self.grasps_per_object = check_int(f"{key}.grasps_per_object", grasps_per_object, 1)
        # None is the module's nfe; 0 must not fall back to it silently (`sampler(nfe=0)`).
        self.nfe = None if nfe is None else check_int(f"{key}.nfe", nfe, 1)
        self.n_surface_points = check_int(f"{key}.n_surface_points", n_surface_points, 1)
        self.seed = check_int(f"{key}.seed", seed, 0)
        self.hand_urdf = _checked_urdf(f"{key}.hand_urdf", hand_urdf)
        check_guidance_factory(guidance)
        self.variants = {"vanilla": None} | ({"guided": guidance} if guidance is not None else {})
        self.energy = energy or PhysicsEnergy()
        self.keep_trajectories = bool(keep_trajectories)
        self.latest: dict | None = None
        self._hand = None
        self._objects: dict[str, object] = {}

    def hand(self, device: torch.device):
        if self._hand is None:
            from effgrasp.hand import ShadowHand

            self._hand = ShadowHand(n_surface_points=self.n_surface_points, urdf_path=self.hand_urdf)
        return self._hand.to(device)

    def object_model(self, entry: dict, device: torch.device):
        if entry["name"] not in self._objects:
            self._objects[entry["name"]] = load_object(entry, n_points=2048)
        return self._objects[entry["name"]].to(device)

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        self._check_against(getattr(trainer, "datamodule", None), pl_module)
        shared_results(trainer).plan = {"objects": self.max_objects}
        # The DGA datasets' states are poses of DGA's URDF hand; posed on the MJCF hand
        # they put the thumb and the wrist elsewhere, and every val/ figure is of other grasps.
        dm = getattr(trainer, "datamodule", None)
        convention = getattr(dm, "hand_convention", None)
        if convention == "dga_urdf" and self.hand_urdf is None:
            rank_zero_warn(f"guided_sampling: {type(dm).__name__}'s states are in DGA's ShadowHand URDF convention "
                           f"(the last thumb joint has the opposite sign, the root frame differs) and are posed here "
                           f"on the gymnasium-robotics MJCF hand: the logged energies are of other grasps, and the "
                           f"grasp files say whose states they are, so they are not simulated. Set "
                           f"callbacks.guided_sampling.hand_urdf to DGA's URDF for the energies "
                           f"(docs/datasets.md, 'Hand convention')")

    def _check_against(self, dm: object, pl_module: object) -> None:
        """The settings that need the data and the model: a split with grasps (the
        DataModule has read its files before the callbacks' `setup`), and an nfe the
        model's sampler takes (a DDPM's respaced steps are at most its num_steps)."""
        datasets = getattr(dm, "datasets", None) or {}
        if self.split in datasets and len(datasets[self.split]) == 0:
            raise setting_error(f"{self.config_key}.split", self.split,
                                f"a split with grasps; {type(dm).__name__}'s {self.split} split has none")
        num_steps = getattr(getattr(pl_module, "diffusion", None), "num_steps", None)
        if self.nfe is not None and num_steps is not None and self.nfe > num_steps:
            raise setting_error(f"{self.config_key}.nfe", self.nfe,
                                f"an integer in [1, {num_steps}] (the DDPM's model.num_steps)")

    @torch.no_grad()
    @guarded("guided_sampling")
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not due(trainer, self.every_n_epochs):
            return
        shared = shared_results(trainer)
        self.keep_trajectories = self.keep_trajectories or shared.want_trajectories
        dm = trainer.datamodule
        device = pl_module.device
        entries = [dict(name=o.name, mesh_path=o.mesh_path, scale=o.scale, **({"recipe": o.recipe} if o.recipe else {}))
                   for o in dm.objects(self.split)[: self.max_objects]]
        hand = self.hand(device)
        sampler = pl_module.sampler(nfe=self.nfe)
        out_dir = run_dir(trainer) / "samples"
        latest = {"epoch": trainer.current_epoch, "objects": entries, "files": {}, "trajectories": {},
                  "sampler": sampler, "hand": hand, "energy": self.energy,
                  "grasps_per_object": self.grasps_per_object, "object_model": self.object_model}
        was_training = pl_module.training
        pl_module.eval()
        # One line per phase: with the defaults this takes tens of seconds after the
        # validation bar has finished, which otherwise reads as a hang.
        announce(f"[guided_sampling] epoch {trainer.current_epoch}: sampling {len(entries)} objects x "
                       f"{self.grasps_per_object} grasps ({', '.join(self.variants)}, NFE {sampler.nfe})")
        started = time.perf_counter()
        for variant, guidance in self.variants.items():
            states, index, trajs, seconds = [], [], [], 0.0
            terms = {"total": [], "erf": [], "spf": [], "srf": []}
            for k, entry in enumerate(entries):
                obj = self.object_model(entry, device)
                points, normals = dm.object_points(entry["name"], entry["scale"], seed=self.seed)
                gen = torch.Generator(device=device).manual_seed(self.seed * 1009 + k)
                res = sampler.sample(points, normals, self.grasps_per_object, guidance=guidance, hand=hand, obj=obj,
                                     energy=self.energy, generator=gen, return_trajectory=self.keep_trajectories)
                e = self.energy(hand, obj, res.states)
                for name in terms:
                    terms[name].append(getattr(e, name))
                states.append(res.states.cpu())
                index.append(torch.full((self.grasps_per_object,), k, dtype=torch.long))
                trajs.append(sampler.trajectory_states(res).cpu() if self.keep_trajectories else None)
                seconds += res.seconds
            n = len(entries) * self.grasps_per_object
            for name, values in terms.items():
                pl_module.log(f"val/{variant}/{name}", torch.cat(values).mean(), sync_dist=False)
            pl_module.log(f"val/{variant}/ms_per_grasp", 1e3 * seconds / n)
            path = save_grasps(out_dir / f"epoch{trainer.current_epoch:03d}_{variant}.pt", torch.cat(states),
                               torch.cat(index), entries,
                               hand=hand_record(hand, getattr(pl_module, "hand_convention", None)),
                               variant=variant,
                               epoch=trainer.current_epoch, nfe=sampler.nfe, method=sampler.method,
                               kind=sampler.kind, energy=self.energy.config())
            latest["files"][variant] = Path(path)
            latest["trajectories"][variant] = trajs
        if was_training:
            pl_module.train()
        announce(f"[guided_sampling] epoch {trainer.current_epoch}: done in {time.perf_counter() - started:.0f} s")
        self.latest = shared.samples = latest
