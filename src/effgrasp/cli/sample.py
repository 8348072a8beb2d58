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

from ..errors import ConfigError, InputError
from .config import CONF_DIR, register_resolvers
from .errors import USER_ERRORS, UserError, fail, one_line, unwrap_instantiation_error

__all__ = ["main", "sample"]

register_resolvers()


def _objects_file(path: Path) -> list[dict]:
    """Entries of an `objects_file`: a JSON list of {"name", "mesh_path", "scale"}."""
    if not path.is_file():
        raise UserError(f"objects_file={path}: no such file")
    try:
        entries = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"objects_file={path}: not JSON ({exc})") from exc
    if not isinstance(entries, list) or not entries:
        raise InputError(f"objects_file={path}: expected a non-empty JSON list of objects")
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not {"name", "mesh_path"} <= set(e):
            raise InputError(f"objects_file={path}: entry {i} needs 'name' and 'mesh_path' (and 'scale')")
        scale = e.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 < float(scale) < float("inf"):
            raise InputError(f"objects_file={path}: entry {i} ({e['name']}): scale must be a number > 0, got {scale!r}")
        if not Path(e["mesh_path"]).expanduser().is_file():
            raise UserError(f"objects_file={path}: entry {i} ({e['name']}): no mesh file {e['mesh_path']}")
    return [{"name": str(e["name"]), "mesh_path": str(Path(e["mesh_path"]).expanduser().resolve()),
             "scale": float(e.get("scale", 1.0))} for e in entries]


def _objects(cfg: DictConfig) -> tuple[list[dict], object]:
    """Object entries to sample for, and the DataModule (or None)."""
    given = [k for k in ("object", "objects_file", "data") if cfg.get(k) is not None]
    if len(given) > 1:
        raise UserError(f"give one of object=MESH, objects_file=LIST.json or data=DATASET, not {' and '.join(given)}")
    if cfg.get("objects_file") is not None:
        entries = _objects_file(Path(str(cfg.objects_file)).expanduser())
        return entries[: cfg.max_objects] if cfg.max_objects else entries, None
    if cfg.object is not None:
        path = Path(str(cfg.object)).expanduser()
        if not path.is_file():
            raise UserError(f"object={path}: no such mesh file")
        scale = cfg.object_scale
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 < float(scale) < float("inf"):
            raise ConfigError(f"object_scale must be a finite number > 0 (metres per mesh unit), got {scale!r}")
        return [{"name": path.stem, "mesh_path": str(path.resolve()), "scale": float(scale)}], None
    if cfg.get("data") is None:
        raise UserError("nothing to sample for: give object=MESH (and object_scale=S), objects_file=LIST.json "
                        "or data=DATASET split=test")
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


def _count(cfg: DictConfig, key: str) -> int:
    """`cfg[key]` as an integer >= 1, else a ConfigError naming the setting."""
    value = cfg.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{key} must be an integer >= 1, got {value!r}")
    return value


def _build(section: str, cfg: DictConfig):
    """`hydra.utils.instantiate(cfg[section])`; a bad setting becomes one line that starts
    with the section (e.g. "energy: w_erf must be finite and >= 0 ..., got -1")."""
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


def _check_guidance(factory) -> None:
    """Build the guidance partial once with a stand-in energy, so that its settings are
    checked (e.g. guidance.tau=0) before a checkpoint is loaded or a grasp is sampled."""
    if not callable(factory):
        raise ConfigError(f"guidance must build a guidance object (a _partial_: true config), got {factory!r}")
    try:
        factory(lambda x: x.new_zeros(x.shape[:-1]))
    except InputError as exc:
        raise ConfigError(f"guidance: {one_line(exc)}") from exc
    except TypeError as exc:  # an unknown or missing argument, e.g. +guidance.foo=1
        raise ConfigError(f"guidance: {one_line(exc)}") from exc


def _calls_kernel(guidance, energy, device: str) -> bool:
    """Whether sampling will call the compiled SDF kernel: energy-field guidance (the
    gradient-free caller) of the paper energy with `fused`, on the CPU."""
    from effgrasp.flow import EnergyFieldGuidance

    func = getattr(guidance, "func", guidance)  # the config builds a functools.partial
    return (isinstance(func, type) and issubclass(func, EnergyFieldGuidance) and device == "cpu"
            and getattr(energy, "variant", None) == "eff" and bool(getattr(energy, "fused", False)))


def sample(cfg: DictConfig) -> dict:
    """Sample `cfg.n` grasps per object; returns the summary written beside the grasp file.

    Raises:
        UserError, InputError (ConfigError, MeshError), FileNotFoundError: a problem with
        the settings or input files; the message is meant to be printed as one line.
    """
    from effgrasp.hand import ShadowHand
    from effgrasp.io.grasps import load_object, save_grasps
    from effgrasp.modules import load_module

    n, nfe = _count(cfg, "n"), _count(cfg, "nfe")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("device=cuda but no CUDA device is available; use device=cpu")
    ckpt = Path(str(cfg.ckpt_path)).expanduser()
    guidance = _build("guidance", cfg) if cfg.get("guidance") is not None else None
    energy = _build("energy", cfg)
    if guidance is not None:
        _check_guidance(guidance)
    warm = None
    if _calls_kernel(guidance, energy, str(cfg.device)):
        from effgrasp.energy import kernels

        # Overlaps the kernel's one-off load (~0.3-0.5 s) with the checkpoint's and the
        # objects' loading, instead of paying it inside the first object's sampling.
        warm = kernels.warm_up_in_background()
    try:
        module = load_module(ckpt, map_location=cfg.device).to(cfg.device)
        entries, dm = _objects(cfg)
    except Exception as exc:
        raise unwrap_instantiation_error(exc) from exc
    n_points = _object_points(cfg, module)
    sampler = module.sampler(nfe=nfe, method=cfg.method)
    hand = ShadowHand(device=cfg.device, n_surface_points=int(cfg.n_surface_points), urdf_path=cfg.hand_urdf)
    states, index, seconds, terms = [], [], 0.0, {"total": [], "erf": [], "spf": [], "srf": []}
    first_traj = None
    if warm is not None:
        warm.join()
    from tqdm.auto import tqdm

    for k, entry in enumerate(tqdm(entries, desc="sampling", unit="object", disable=len(entries) < 2)):
        obj = load_object(entry, n_points=10240, size_check=str(cfg.get("size_check", "warn"))).to(cfg.device)
        if dm is not None:
            points, normals = dm.object_points(entry["name"], entry["scale"], n=n_points, seed=cfg.seed)
        else:
            pick = torch.randperm(obj.points.shape[0], generator=torch.Generator().manual_seed(cfg.seed))
            points, normals = obj.points[pick[:n_points]], obj.normals[pick[:n_points]]
        gen = torch.Generator(device=cfg.device).manual_seed(int(cfg.seed) * 1009 + k)
        keep_traj = cfg.rerun is not None and k == 0
        res = sampler.sample(points, normals, n, guidance=guidance, hand=hand, obj=obj, energy=energy,
                             generator=gen, return_trajectory=keep_traj)
        e = energy(hand, obj, res.states)
        for name in terms:
            terms[name].append(getattr(e, name).cpu())
        states.append(res.states.cpu())
        index.append(torch.full((n,), k, dtype=torch.long))
        seconds += res.seconds
        if keep_traj:
            first_traj = (sampler.trajectory_states(res).cpu(), obj)
    out = Path(str(cfg.out)).expanduser()
    meta = {"ckpt_path": str(ckpt), "kind": sampler.kind, "nfe": sampler.nfe, "method": sampler.method,
            "guidance": None if cfg.get("guidance") is None else
            {"target": cfg.guidance._target_, **{k: v for k, v in dict(cfg.guidance).items() if not k.startswith("_")}},
            "energy": energy.config(), "seed": int(cfg.seed), "object_points": n_points}
    save_grasps(out, torch.cat(states), torch.cat(index), entries, hand=hand.record(), **meta)
    n_total = len(entries) * n
    summary = {"grasps": str(out), "objects": len(entries), "n": n_total, "seconds": seconds,
               "ms_per_grasp": 1e3 * seconds / n_total, **meta,
               "energy": {name: {"mean": float(torch.cat(v).mean()), "median": float(torch.cat(v).median())}
                          for name, v in terms.items()}}
    per_grasp = None
    if cfg.get("evaluate", False):
        from effgrasp.sim import evaluate, write_json

        metrics = evaluate(out, workers=cfg.get("eval_workers"), per_grasp=True, progress=True,
                           engine=str(cfg.get("eval_engine", "pybullet")))
        write_json(metrics, out.with_suffix(".metrics.json"))
        summary["sim"] = {k: metrics[k] for k in metrics
                          if k.split("_")[0] in ("suc6", "suc1", "valid", "div") or k in ("pen_mm", "n", "engine")}
        if "agreement" in metrics:
            summary["sim"]["agreement"] = metrics["agreement"]["agreement"]
        per_grasp = metrics.get("per_grasp")
    if first_traj is not None:
        from effgrasp.viz import write_trajectory_recording

        traj, obj = first_traj
        traj = traj[:, : int(cfg.rerun_grasps)]
        e = energy(hand, obj, traj.to(cfg.device))
        path = write_trajectory_recording(Path(str(cfg.rerun)).expanduser(), obj.display_mesh, hand, traj,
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
        if "suc6_mujoco" in sim and "suc6_pybullet" in sim:
            print(f"  Suc.6 pybullet / MuJoCo      {sim['suc6_pybullet']:9.1f} / {sim['suc6_mujoco']:.1f} %"
                  f"   (agreement {sim.get('agreement', float('nan')):.1f} %)")
        if sim.get("valid") is not None:
            print(f"  valid (Suc.6, Pen < 5 mm)    {sim['valid']:9.1f} %")
        print(f"  Pen / Div                    {sim['pen_mm']:9.2f} mm / {sim['div'] or 0.0:.3f} rad")
    print(f"  grasps                       {summary['grasps']}")
    if summary.get("rerun"):
        print(f"  rerun                        {summary['rerun']}   (play: rerun {summary['rerun']})")


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="sample")
def _hydra_main(cfg: DictConfig) -> None:
    try:
        sample(cfg)
    except USER_ERRORS as exc:  # bad settings or input, wherever found: one line, exit 2
        fail("effgrasp-sample", exc)


def main() -> None:
    """Console entry point."""
    _hydra_main()


if __name__ == "__main__":
    sys.exit(main())
