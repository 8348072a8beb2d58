"""`effgrasp-sample`: grasps from a checkpoint, vanilla or guided (Hydra config `conf/sample.yaml`).

Writes a grasp file (`out`), a JSON summary beside it (`out` with the suffix `.json`: time
per grasp, energy terms), with `evaluate=true` the metrics (`.metrics.json`) and, with
`rerun=FILE.rrd`, the sampling trajectories of the first object. Settings, inputs and these
paths are checked before any work.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from ..atomic import atomic_write_bytes
from ..errors import ConfigError, InputError
from .config import CONF_DIR, project_fallback, register_resolvers
from .errors import USER_ERRORS, UserError, check_output, one_line, unwrap_instantiation_error
from .sweep import end_job

__all__ = ["main", "sample"]

register_resolvers()


def _objects_file(path: Path) -> list[dict]:
    """Entries of an `objects_file`: a JSON list of {"name", "mesh_path", "scale"}.

    A relative `mesh_path` is read against the folder of the JSON file (not the folder the
    command runs in), so that a list and its meshes can be moved together. Every entry is
    checked here, before any work: a bad last entry must not cost the sampling of the others.

    Raises:
        UserError: no such file, or an entry's mesh file is missing.
        InputError: not JSON, not a non-empty list, or an entry without a name, a mesh
            path or a positive scale.
    """
    if not path.is_file():
        raise UserError(f"objects_file={path}: no such file")
    try:
        entries = json.loads(path.read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"objects_file={path}: not JSON ({one_line(exc)})") from exc
    if not isinstance(entries, list) or not entries:
        raise InputError(f"objects_file={path}: expected a non-empty JSON list of objects")
    folder = path.resolve().parent
    out = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not {"name", "mesh_path"} <= set(e):
            raise InputError(f"objects_file={path}: entry {i} needs 'name' and 'mesh_path' (and 'scale')")
        if not isinstance(e["mesh_path"], str) or not e["mesh_path"]:
            raise InputError(f"objects_file={path}: entry {i} ({e['name']}): mesh_path must be a file path "
                             f"(a string), got {e['mesh_path']!r}")
        scale = e.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 < float(scale) < float("inf"):
            raise InputError(f"objects_file={path}: entry {i} ({e['name']}): scale must be a number > 0, got {scale!r}")
        mesh = folder / Path(e["mesh_path"]).expanduser()  # an absolute mesh_path replaces the folder
        if not mesh.is_file():
            raise UserError(f"objects_file={path}: entry {i} ({e['name']}): no mesh file {e['mesh_path']} "
                            f"(relative paths are read from {folder})")
        out.append({"name": str(e["name"]), "mesh_path": str(mesh.resolve()), "scale": float(scale)})
    return out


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
    from effgrasp.sampling import check_count

    return check_count(key, cfg.get(key))


def _optional_count(cfg: DictConfig, key: str) -> int | None:
    """`cfg[key]` as None or an integer >= 1, else a ConfigError naming the setting."""
    if cfg.get(key) is None:
        return None
    return _count(cfg, key)


def _choice(cfg: DictConfig, key: str, choices: tuple[str, ...]) -> str:
    """`cfg[key]`, one of `choices`, else a ConfigError naming the setting and the choices."""
    value = cfg.get(key)
    if value not in choices:
        raise ConfigError(f"{key} must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


def _check_settings(cfg: DictConfig) -> None:
    """Check every plain setting before any work (model load, sampling, simulation).

    The settings read only at the end (eval_engine, rerun_mode, ...) must fail here: found
    after the sampling they cost its time, and the grasp file was already replaced.

    Raises:
        ConfigError: a setting out of its range, naming it and what was expected.
        UserError: device=cuda without a CUDA device.
    """
    from effgrasp.objects.units import SIZE_CHECKS
    from effgrasp.sampling import SAMPLER_METHODS
    from effgrasp.viz.recording import MODES

    for key in ("n", "nfe", "n_surface_points", "rerun_grasps"):
        _count(cfg, key)
    for key in ("object_points", "max_objects", "eval_workers"):
        _optional_count(cfg, key)
    seed = cfg.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"seed must be an integer, got {seed!r}")
    if cfg.get("method") is not None:  # which of them the checkpoint's kind has is checked once it is read
        _choice(cfg, "method", tuple(m for methods in SAMPLER_METHODS.values() for m in methods))
    _choice(cfg, "size_check", SIZE_CHECKS)
    _choice(cfg, "rerun_mode", MODES)
    _choice(cfg, "eval_engine", ("pybullet", "mujoco", "both"))
    if not isinstance(cfg.get("evaluate", False), bool):
        raise ConfigError(f"evaluate must be true or false, got {cfg.get('evaluate')!r}")
    device = str(cfg.device)
    if device != "cpu" and not device.startswith("cuda"):
        raise ConfigError(f"device must be cpu or cuda (cuda:N), got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("device=cuda but no CUDA device is available; use device=cpu")


def _output_paths(cfg: DictConfig, inputs: list[str]) -> dict[str, Path | None]:
    """The files this run writes, checked before any work.

    The summary goes to `out` with its suffix replaced by `.json` and, with evaluate=true,
    the metrics by `.metrics.json` (the names effgrasp-sample -m sweeps and the studies
    read): an `out` ending in `.json` would have its grasps overwritten by the summary.

    Args:
        cfg: the sample config (`out`, `rerun`, `evaluate`).
        inputs: files the run reads (checkpoint, meshes, objects file): never written.

    Returns:
        {"out", "summary", "metrics" (None without evaluate), "rerun" (None without rerun)}.

    Raises:
        UserError: a path that is a directory, under a file, an input, one of the other
            outputs, or an `out` ending in `.json`.
    """
    out = Path(str(cfg.out)).expanduser()
    if out.suffix.lower() == ".json":
        raise UserError(f"out={out}: a grasp file must not end in .json: the summary is written to out with its "
                        f"suffix replaced by .json ({out.with_suffix('.json').name}), which would overwrite the "
                        f"grasps; use e.g. out={out.with_suffix('.pt')}")
    paths: dict[str, Path | None] = {
        "out": out, "summary": out.with_suffix(".json"),
        "metrics": out.with_suffix(".metrics.json") if cfg.get("evaluate", False) else None,
        "rerun": None if cfg.get("rerun") is None else Path(str(cfg.rerun)).expanduser()}
    labels = {"out": "out=", "summary": f"out={out}: its summary ", "metrics": f"out={out}: its metrics ",
              "rerun": "rerun="}
    for key, path in paths.items():
        if path is None:
            continue
        check_output(path, labels[key], inputs)
    rerun = paths["rerun"]
    if rerun is not None:
        for key, what in (("out", "the grasp file"), ("summary", "the summary"), ("metrics", "the metrics")):
            other = paths[key]
            if other is not None and rerun.absolute() == other.absolute():
                raise UserError(f"rerun={rerun}: is also {what} of out={out}; give the trajectories their own "
                                f"file, e.g. rerun={out.with_suffix('.rrd')}")
    return paths


def _ckpt_path(cfg: DictConfig) -> Path:
    """`ckpt_path`, which must be a file (checked before any work)."""
    ckpt = project_fallback(Path(str(cfg.ckpt_path)).expanduser())  # the default, run from another folder
    if ckpt.is_dir():
        raise UserError(f"ckpt_path={ckpt}: is a directory; expected a checkpoint file (.ckpt)")
    if not ckpt.is_file():
        raise UserError(f"checkpoint not found: ckpt_path={ckpt}")
    return ckpt


def _hand(cfg: DictConfig):
    """The hand of the energies, built before any work: its settings fail early."""
    from effgrasp.hand import ShadowHand

    try:
        return ShadowHand(device=cfg.device, n_surface_points=int(cfg.n_surface_points), urdf_path=cfg.hand_urdf)
    except FileNotFoundError as exc:
        raise UserError(f"hand_urdf={cfg.hand_urdf}: {one_line(exc)}") from exc
    except ValueError as exc:  # e.g. n_surface_points too few for the hand's links
        raise ConfigError(f"hand: {one_line(exc)}") from exc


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


def _check_for_kind(cfg: DictConfig, ckpt: Path, guidance) -> None:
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


def _check_evaluable(cfg: DictConfig, ckpt: Path, module, hand) -> None:
    """Refuse evaluate=true, before any sampling, where the grasp file will say its states
    pose a hand the evaluators do not simulate (a model of DGA states, or hand_urdf=):
    the evaluator would refuse the file after all the sampling was done."""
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


def _calls_kernel(guidance, energy, device: str) -> bool:
    """Whether sampling will call the compiled SDF kernel: energy-field guidance (the
    gradient-free caller) of the paper energy with `fused`, on the CPU."""
    from effgrasp.flow import EnergyFieldGuidance

    func = getattr(guidance, "func", guidance)  # the config builds a functools.partial
    return (isinstance(func, type) and issubclass(func, EnergyFieldGuidance) and device == "cpu"
            and getattr(energy, "variant", None) == "eff" and bool(getattr(energy, "fused", False)))


def sample(cfg: DictConfig) -> dict:
    """Sample `cfg.n` grasps per object; returns the summary written beside the grasp file.

    Everything the user can get wrong is checked before the checkpoint is loaded: the
    settings, the object list, the output paths, the guidance and energy, what the
    checkpoint's model kind can sample with (guidance, method), the hand. The
    meshes given as object= or objects_file= are all loaded before the first sampling.

    Raises:
        UserError, InputError (ConfigError, MeshError), FileNotFoundError: a problem with
        the settings or input files; the message is meant to be printed as one line.
    """
    from effgrasp.io.grasps import hand_record, load_object, save_grasps
    from effgrasp.modules import load_module

    _check_settings(cfg)
    n, nfe = int(cfg.n), int(cfg.nfe)
    try:
        entries, dm = _objects(cfg)
    except USER_ERRORS:
        raise
    except Exception as exc:  # data=...: Hydra wraps what the DataModule raised
        raise unwrap_instantiation_error(exc) from exc
    ckpt = _ckpt_path(cfg)
    inputs = [str(ckpt), *(e["mesh_path"] for e in entries if e.get("mesh_path")),
              *([str(cfg.objects_file)] if cfg.get("objects_file") is not None else [])]
    paths = _output_paths(cfg, inputs)
    out = paths["out"]
    guidance = _build("guidance", cfg) if cfg.get("guidance") is not None else None
    energy = _build("energy", cfg)
    if guidance is not None:
        _check_guidance(guidance)
    _check_for_kind(cfg, ckpt, guidance)
    hand = _hand(cfg)
    size_check = str(cfg.get("size_check", "warn"))
    warm = None
    if _calls_kernel(guidance, energy, str(cfg.device)):
        from effgrasp.energy import kernels

        # Overlaps the kernel's one-off load (~0.3-0.5 s) with the checkpoint's and the
        # objects' loading, instead of paying it inside the first object's sampling.
        warm = kernels.warm_up_in_background()
    try:
        try:
            module = load_module(ckpt, map_location=cfg.device).to(cfg.device)
        except USER_ERRORS:
            raise
        except ValueError as exc:  # e.g. another model kind than the checkpoint's
            raise UserError(f"ckpt_path={ckpt}: {one_line(exc)}") from exc
        # Built here, before the meshes: it checks nfe against the model (a DDPM samples at
        # most its num_steps respaced steps).
        sampler = module.sampler(nfe=nfe, method=cfg.method)
        _check_evaluable(cfg, ckpt, module, hand)
        # The user's meshes (object=, objects_file=) are all loaded and repaired before the
        # first sampling (after the checkpoint, which takes a second where a repair can
        # take ten), so that a bad one fails before the others' work. A dataset's objects
        # (data=) were checked by check_files and load one at a time (hundreds of them
        # need not all be held at once).
        objects = None if dm is not None else [
            load_object(entry, n_points=10240, size_check=size_check).to(cfg.device) for entry in entries]
        if warm is not None:
            warm.join()
    except BaseException:
        # The warm-up thread is a daemon inside numba: an interpreter that exits while it
        # runs can abort ("terminate called without an active exception", exit 134).
        if warm is not None:
            warm.join()
        raise
    n_points = _object_points(cfg, module)
    states, index, seconds, terms = [], [], 0.0, {"total": [], "erf": [], "spf": [], "srf": []}
    first_traj = None
    from tqdm.auto import tqdm

    for k, entry in enumerate(tqdm(entries, desc="sampling", unit="object", disable=len(entries) < 2)):
        obj = objects[k] if objects is not None else \
            load_object(entry, n_points=10240, size_check=size_check).to(cfg.device)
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
    meta = {"ckpt_path": str(ckpt), "kind": sampler.kind, "nfe": sampler.nfe, "method": sampler.method,
            "guidance": None if cfg.get("guidance") is None else
            {"target": cfg.guidance._target_, **{k: v for k, v in dict(cfg.guidance).items() if not k.startswith("_")}},
            "energy": energy.config(), "seed": int(cfg.seed), "object_points": n_points}
    # The samples pose the hand of the states the model learnt, whatever objects it sampled for.
    convention = module.hand_convention
    if convention == "dga_urdf" and cfg.get("hand_urdf") is None:
        print(f"effgrasp-sample: warning: {ckpt} was trained on {module.data_info.get('dataset')} states, which "
              f"pose DGA's ShadowHand URDF; they were scored on the gymnasium MJCF hand (no hand_urdf=), and the "
              f"grasp file says whose they are, so effgrasp-eval will not simulate them (docs/datasets.md, "
              f"'Hand convention')", file=sys.stderr)
    save_grasps(out, torch.cat(states), torch.cat(index), entries, hand=hand_record(hand, convention), **meta)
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
        write_json(metrics, paths["metrics"])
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
        path = write_trajectory_recording(paths["rerun"], obj.display_mesh, hand, traj,
                                          {k: getattr(e, k).cpu() for k in terms},
                                          per_grasp[: traj.shape[1]] if per_grasp else None, mode=cfg.rerun_mode,
                                          times=torch.linspace(0, 1, traj.shape[0]), object_name=entries[0]["name"])
        summary["rerun"] = str(path)
    atomic_write_bytes(paths["summary"], (json.dumps(summary, indent=2) + "\n").encode())
    _print(summary)
    return summary


def _print(summary: dict) -> None:
    g = "none" if summary["guidance"] is None else summary["guidance"]["target"]
    print(f"\n== effgrasp-sample: {summary['n']} grasps for {summary['objects']} object(s), {summary['kind']} "
          f"{summary['method']} x {summary['nfe']} steps, "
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
    except USER_ERRORS as exc:  # bad settings or input, wherever found: one line, exit 2 (a sweep goes on)
        end_job("effgrasp-sample", exc, cfg.paths.output_dir)


def main() -> None:
    """Console entry point."""
    _hydra_main()


if __name__ == "__main__":
    sys.exit(main())
