"""`effgrasp-sample`: grasps from a checkpoint, vanilla or guided (Hydra config `conf/sample.yaml`).

Writes a grasp file (`out`), a JSON summary beside it (time per grasp, energy terms) and,
with `rerun=FILE.rrd`, the sampling trajectories of the first object.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from .config import CONF_DIR, register_resolvers
from .errors import UserError, fail, unwrap_instantiation_error

__all__ = ["main", "sample"]

register_resolvers()


def _objects(cfg: DictConfig) -> tuple[list[dict], object]:
    """Object entries to sample for, and the DataModule (or None)."""
    if cfg.object is not None and cfg.get("data") is not None:
        raise UserError("give either object=MESH or data=DATASET, not both")
    if cfg.object is not None:
        path = Path(str(cfg.object)).expanduser()
        if not path.is_file():
            raise UserError(f"object={path}: no such mesh file")
        return [{"name": path.stem, "mesh_path": str(path.resolve()), "scale": float(cfg.object_scale)}], None
    if cfg.get("data") is None:
        raise UserError("nothing to sample for: give object=MESH (and object_scale=S) or data=DATASET split=test")
    dm = hydra.utils.instantiate(cfg.data)
    dm.check_files()
    entries = [dict(name=o.name, mesh_path=o.mesh_path, scale=o.scale, **({"recipe": o.recipe} if o.recipe else {}))
               for o in dm.objects(cfg.split)]
    return entries[: cfg.max_objects] if cfg.max_objects else entries, dm


def _object_points(cfg: DictConfig, module) -> int:
    """Object points fed to the network: `object_points`, or null for the checkpoint's
    training cloud size (the encoder's nominal size for checkpoints that do not say)."""
    n = cfg.get("object_points")
    if n is None:
        n = module.data_info.get("num_points", module.net.config.encoder.n_points)
    if int(n) < 1:
        raise UserError(f"object_points must be >= 1, got {n}")
    return int(n)


def sample(cfg: DictConfig) -> dict:
    """Sample `cfg.n` grasps per object; returns the summary written beside the grasp file."""
    from effgrasp.hand import ShadowHand
    from effgrasp.io.grasps import load_object, save_grasps
    from effgrasp.modules import load_module

    if int(cfg.n) < 1 or int(cfg.nfe) < 1:
        raise UserError(f"n and nfe must be >= 1, got n={cfg.n}, nfe={cfg.nfe}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("device=cuda but no CUDA device is available; use device=cpu")
    ckpt = Path(str(cfg.ckpt_path)).expanduser()
    try:
        module = load_module(ckpt, map_location=cfg.device).to(cfg.device)
        entries, dm = _objects(cfg)
        guidance = hydra.utils.instantiate(cfg.guidance) if cfg.get("guidance") is not None else None
        energy = hydra.utils.instantiate(cfg.energy)
    except Exception as exc:
        raise unwrap_instantiation_error(exc) from exc
    n_points = _object_points(cfg, module)
    hand = ShadowHand(device=cfg.device, n_surface_points=int(cfg.n_surface_points), urdf_path=cfg.hand_urdf)
    sampler = module.sampler(nfe=int(cfg.nfe), method=cfg.method)
    states, index, seconds, terms = [], [], 0.0, {"total": [], "erf": [], "spf": [], "srf": []}
    first_traj = None
    from tqdm.auto import tqdm

    for k, entry in enumerate(tqdm(entries, desc="sampling", unit="object", disable=len(entries) < 2)):
        obj = load_object(entry, n_points=10240).to(cfg.device)
        if dm is not None:
            points, normals = dm.object_points(entry["name"], entry["scale"], n=n_points, seed=cfg.seed)
        else:
            pick = torch.randperm(obj.points.shape[0], generator=torch.Generator().manual_seed(cfg.seed))
            points, normals = obj.points[pick[:n_points]], obj.normals[pick[:n_points]]
        gen = torch.Generator(device=cfg.device).manual_seed(int(cfg.seed) * 1009 + k)
        keep_traj = cfg.rerun is not None and k == 0
        res = sampler.sample(points, normals, int(cfg.n), guidance=guidance, hand=hand, obj=obj, energy=energy,
                             generator=gen, return_trajectory=keep_traj)
        e = energy(hand, obj, res.states)
        for name in terms:
            terms[name].append(getattr(e, name).cpu())
        states.append(res.states.cpu())
        index.append(torch.full((int(cfg.n),), k, dtype=torch.long))
        seconds += res.seconds
        if keep_traj:
            first_traj = (sampler.trajectory_states(res).cpu(), obj)
    out = Path(str(cfg.out)).expanduser()
    meta = {"ckpt_path": str(ckpt), "kind": sampler.kind, "nfe": sampler.nfe, "method": sampler.method,
            "guidance": None if cfg.get("guidance") is None else
            {"target": cfg.guidance._target_, **{k: v for k, v in dict(cfg.guidance).items() if not k.startswith("_")}},
            "energy": energy.config(), "seed": int(cfg.seed), "object_points": n_points}
    save_grasps(out, torch.cat(states), torch.cat(index), entries, hand=hand.record(), **meta)
    n_total = len(entries) * int(cfg.n)
    summary = {"grasps": str(out), "objects": len(entries), "n": n_total, "seconds": seconds,
               "ms_per_grasp": 1e3 * seconds / n_total, **meta,
               "energy": {name: {"mean": float(torch.cat(v).mean()), "median": float(torch.cat(v).median())}
                          for name, v in terms.items()}}
    per_grasp = None
    if cfg.get("evaluate", False):
        from effgrasp.sim import evaluate, write_json

        metrics = evaluate(out, workers=cfg.get("eval_workers"), per_grasp=True, progress=True)
        write_json(metrics, out.with_suffix(".metrics.json"))
        summary["sim"] = {k: metrics.get(k) for k in ("suc6", "suc1", "pen_mm", "div", "n")}
        per_grasp = metrics.get("per_grasp")
    if first_traj is not None:
        from effgrasp.viz import write_trajectory_recording

        traj, obj = first_traj
        traj = traj[:, : int(cfg.rerun_grasps)]
        e = energy(hand, obj, traj.to(cfg.device))
        path = write_trajectory_recording(Path(str(cfg.rerun)).expanduser(), obj.mesh, hand, traj,
                                          {k: getattr(e, k).cpu() for k in terms},
                                          per_grasp[: traj.shape[1]] if per_grasp else None, mode=cfg.rerun_mode,
                                          times=torch.linspace(0, 1, traj.shape[0]))
        summary["rerun"] = str(path)
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    _print(summary)
    return summary


def _print(summary: dict) -> None:
    g = "none" if summary["guidance"] is None else summary["guidance"]["target"]
    print(f"\n== effgrasp-sample: {summary['n']} grasps for {summary['objects']} object(s), {summary['kind']} "
          f"{summary['method'] if summary['kind'] == 'flow' else 'ancestral'} x {summary['nfe']} steps, "
          f"guidance={g.rsplit('.', 1)[-1]}")
    print(f"  time per grasp               {summary['ms_per_grasp']:9.1f} ms")
    for name, stats in summary["energy"].items():
        unit = "" if name == "total" else " m"
        print(f"  {name:<6} mean / median       {stats['mean']:9.4f} / {stats['median']:.4f}{unit}")
    if summary.get("sim"):
        sim = summary["sim"]
        print(f"  Suc.6 / Suc.1                {sim['suc6']:9.1f} / {sim['suc1']:.1f} %")
        print(f"  Pen / Div                    {sim['pen_mm']:9.2f} mm / {sim['div'] or 0.0:.3f} rad")
    print(f"  grasps                       {summary['grasps']}")
    if summary.get("rerun"):
        print(f"  rerun                        {summary['rerun']}   (play: rerun {summary['rerun']})")


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="sample")
def _hydra_main(cfg: DictConfig) -> None:
    try:
        sample(cfg)
    except UserError as exc:
        fail("effgrasp-sample", exc)


def main() -> None:
    """Console entry point."""
    _hydra_main()


if __name__ == "__main__":
    sys.exit(main())
