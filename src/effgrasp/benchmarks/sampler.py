"""Guided sampling as users run it: the shipped model, a mug, the physics energy.

`GraspSampler.sample` on one object (pybullet_data's `objects/mug.obj` when pybullet_data
is installed, else the procedural mug), the network fed the checkpoint's cloud size,
unguided and with `EnergyFieldGuidance` (K = 64, sigma_local 0.05, tau 0.05, s = 30) on
`PhysicsEnergy()` with 2048 hand points, for every (batch, NFE). The guided time is split
by timers switched on around the parts (`PartTimers`):

- network: every velocity evaluation (the U-Net forward; the encoder is timed apart);
- kinematics: `hand.point_sets` (forward kinematics and keypoints; the surface points
  and spheres where the caller asks for them: the fused kernel poses its own);
- sdf: the grid reads: `kernels.posed_extremes` (the fused kernel that gradient-free
  CPU calls take: posing and culling the surface points, their grid reads and the
  nearest-point search of the SPF's Top-K) and every `obj.sdf` lookup (the culled
  torch path elsewhere);
- rest: the call minus those (SRF, hand centre, proposals and weights; on the torch
  path the Top-K's nearest-point search and the culling bookkeeping).

The timers wrap the class's `sdf` method, not the object's: an `sdf` set on the object
itself means "a user's own field" to `PhysicsEnergy`, which then leaves the fused kernel
(reading the grid) aside, and the benchmark would time the slower torch path.

Without the shipped checkpoint (a source tree without `checkpoints/`) an untrained
`small` network stands in; `model` in the output says which.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import torch

from ..energy import PhysicsEnergy, kernels
from ..flow import EnergyFieldGuidance

__all__ = ["PartTimers", "default_checkpoint", "run"]

_MISSING = object()


def default_checkpoint() -> Path | None:
    """The shipped `checkpoints/synthetic_small.ckpt` of a source checkout, if present."""
    path = Path(__file__).resolve().parents[3] / "checkpoints" / "synthetic_small.ckpt"
    return path if path.is_file() else None


class PartTimers:
    """Wall-time accumulators around methods of given objects, switched on in a `with` block.

    `timers.wrap("sdf", type(obj), "sdf")` makes every `obj.sdf` call add its time to
    `timers.seconds["sdf"]` while the timers are on; nested calls of the same part (or of
    two callables wrapped under one part) are counted once. `unwrap` puts back exactly
    what was there: the owner's own attribute, or none (the inherited one).
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.on = False
        self._depth: dict[str, int] = {}
        self._wrapped: list[tuple[object, str, object]] = []

    def wrap(self, part: str, owner: object, name: str) -> None:
        inner = getattr(owner, name)
        own = vars(owner).get(name, _MISSING)
        self.seconds.setdefault(part, 0.0)
        self.calls.setdefault(part, 0)
        self._depth.setdefault(part, 0)

        def timed(*args, **kwargs):
            if not self.on or self._depth[part]:
                return inner(*args, **kwargs)
            self._depth[part] += 1
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[part] += time.perf_counter() - start
                self.calls[part] += 1
                self._depth[part] -= 1

        setattr(owner, name, timed)
        self._wrapped.append((owner, name, own))

    def reset(self) -> None:
        for k in self.seconds:
            self.seconds[k], self.calls[k] = 0.0, 0

    @contextmanager
    def active(self):
        self.on = True
        try:
            yield self
        finally:
            self.on = False

    def unwrap(self) -> None:
        for owner, name, own in reversed(self._wrapped):
            if own is _MISSING:
                delattr(owner, name)
            else:
                setattr(owner, name, own)
        self._wrapped.clear()


def _load_object(device: str):
    from ..objects import ObjectModel
    from ..objects.shapes import make_object

    try:
        import pybullet_data

        path = Path(pybullet_data.getDataPath()) / "objects" / "mug.obj"
        if path.is_file():
            # at its centre of mass, as effgrasp-sample samples a user's mesh (the file's origin is 4.4 cm off)
            mug = ObjectModel.from_file(path, scale=1.0, n_points=10240)
            return mug.translated(-mug.center).to(device), f"pybullet_data {path.name}, at its centre of mass"
    except Exception:  # noqa: BLE001 - a missing or unreadable file: the procedural mug
        pass
    return make_object("mug", seed=0).to(device), "procedural mug"


def run(device: str = "cpu", batches: tuple[int, ...] = (16, 64), nfes: tuple[int, ...] = (10, 20, 100),
        num_proposals: int = 64, n_surface_points: int = 2048, repeats: int = 1, seed: int = 0,
        ckpt_path: str | None = None, n_grasps: int | None = None) -> dict:
    """Time unguided and physics-guided sampling of `batch` grasps at each NFE.

    Args:
        device: torch device.
        batches: grasps per call (B).
        nfes: Euler steps.
        num_proposals: K of the guidance.
        n_surface_points: hand points of the energy.
        repeats: timed calls per setting (median; the first call of each setting warms up
            only for the smallest NFE).
        seed: noise and proposals.
        ckpt_path: checkpoint; None: the shipped one, else an untrained `small` network.
        n_grasps: one batch size instead of `batches` (the keys of earlier versions,
            `{unguided,guided}_nfe{N}_ms_per_sample` and `..._nfe_evaluations`, are
            written for the first batch).

    Returns:
        JSON-serialisable dict: per setting `{unguided,guided}_b{B}_nfe{N}_ms` (whole
        sample call, encoder included) and `..._ms_per_grasp`; for the guided ones
        `..._network_ms`, `..._kinematics_ms`, `..._sdf_ms`, `..._rest_ms` and
        `..._energy_calls`; plus `encode_ms`, `model` and `object`.
    """
    from ..hand import ShadowHand

    if n_grasps is not None:
        batches = (int(n_grasps),)
    ckpt = Path(ckpt_path) if ckpt_path else default_checkpoint()
    hand = ShadowHand(device=device, n_surface_points=n_surface_points)
    obj, obj_name = _load_object(device)
    if ckpt is not None:
        from ..modules import load_module

        module = load_module(ckpt, map_location=device).to(device)
        sampler = module.sampler(nfe=nfes[0], method="euler")
        net, n_points, model = sampler.net.eval(), int(module.data_info.get("num_points", 256)), str(ckpt.name)
    else:
        from ..nets import build_net
        from ..sampling import GraspSampler

        torch.manual_seed(seed)
        net = build_net("small", d_x=hand.dim).to(device).eval()
        n_points, model = int(net.config.encoder.n_points), "untrained small (no checkpoint)"
        sampler = GraspSampler(net, hand.lower, hand.upper, "state", nfe=nfes[0], method="euler",
                               joint_limits=hand.joint_limits)
    pick = torch.randperm(obj.points.shape[0], generator=torch.Generator().manual_seed(seed))[:n_points]
    points, normals = obj.points[pick], obj.normals[pick]
    obj.sdf(points[:1])  # build the SDF grid outside the timing
    energy = PhysicsEnergy()
    guidance = partial(EnergyFieldGuidance, num_proposals=num_proposals, sigma_local=0.05, tau=0.05, scale=30.0)
    timers = PartTimers()
    timers.wrap("network", net.unet, "forward")
    timers.wrap("encoder", net, "encode")
    timers.wrap("kinematics", hand, "point_sets")
    timers.wrap("sdf", type(obj), "sdf")
    timers.wrap("sdf", kernels, "posed_extremes")
    out: dict = {"device": device, "model": model, "object": obj_name, "object_points_net": n_points,
                 "num_proposals": num_proposals, "n_surface_points": hand.n_surface_points, "method": "euler",
                 "torch_threads": torch.get_num_threads(), "repeats": repeats}
    try:
        with torch.no_grad():
            start = time.perf_counter()
            net.encode(points.unsqueeze(0), normals.unsqueeze(0))
            out["encode_ms"] = 1e3 * (time.perf_counter() - start)
        for b in batches:
            for nfe in nfes:
                for name, guide in (("unguided", None), ("guided", guidance)):
                    key = f"{name}_b{b}_nfe{nfe}"
                    runs = []
                    for r in range(repeats + (1 if nfe == min(nfes) else 0)):
                        gen = torch.Generator(device=device).manual_seed(seed + r)
                        timers.reset()
                        with timers.active():
                            start = time.perf_counter()
                            res = sampler.sample(points, normals, b, guidance=guide, hand=hand, obj=obj,
                                                 energy=energy, generator=gen, nfe=nfe)
                            wall = time.perf_counter() - start
                        runs.append((wall, dict(timers.seconds), len(res.guidance_stats)))
                    if nfe == min(nfes):
                        runs = runs[1:]
                    wall, parts, n_guided = sorted(runs, key=lambda x: x[0])[len(runs) // 2]
                    out[f"{key}_ms"] = 1e3 * wall
                    out[f"{key}_ms_per_grasp"] = 1e3 * wall / b
                    if b == batches[0]:
                        out[f"{name}_nfe{nfe}_ms_per_sample"] = 1e3 * wall / b
                        out[f"{name}_nfe{nfe}_nfe_evaluations"] = res.nfe_evaluations
                    if guide is not None:
                        for part in ("network", "kinematics", "sdf"):
                            out[f"{key}_{part}_ms"] = 1e3 * parts[part]
                        out[f"{key}_rest_ms"] = 1e3 * (wall - parts["network"] - parts["kinematics"] - parts["sdf"]
                                                       - parts["encoder"])
                        out[f"{key}_energy_calls"] = n_guided
                        out[f"{key}_final_mean_energy"] = float(res.guidance_stats[-1]["energy_mean"]) \
                            if res.guidance_stats else None
    finally:
        timers.unwrap()
    return out


if __name__ == "__main__":  # python -m effgrasp.benchmarks.sampler
    import json

    print(json.dumps(run(), indent=2))
