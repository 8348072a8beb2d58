"""`effgrasp-sample`: grasps from a checkpoint, vanilla or guided (Hydra config `conf/sample.yaml`).

Writes a grasp file (`out`), a JSON summary beside it (`out` with the suffix `.json`: time
per grasp, energy terms), with `evaluate=true` the metrics (`.metrics.json`) and, with
`rerun=FILE.rrd`, the sampling trajectories of the first object. Settings, inputs and these
paths are checked before any work: the settings and output paths by
`effgrasp.cli.sample_settings`, the objects and the checkpoint by `effgrasp.cli.sample_inputs`,
the guidance, energy and hand (and what the checkpoint can sample with) by
`effgrasp.cli.sample_parts`.
"""

from __future__ import annotations

import json
import sys

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from ..atomic import atomic_write_bytes
from ..errors import ConfigError
from .config import CONF_DIR, end_refused_job, note_job_start, note_launch, register_resolvers
from .errors import USER_ERRORS, UserError, one_line, unwrap_instantiation_error
from .sample_inputs import checkpoint_path, object_entries, object_points
from .sample_parts import build_hand, build_section, calls_kernel, check_evaluable, check_for_kind, check_guidance
from .sample_settings import check_settings, output_paths

__all__ = ["main", "sample"]

register_resolvers()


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

    check_settings(cfg)
    n, nfe = int(cfg.n), int(cfg.nfe)
    try:
        entries, dm = object_entries(cfg)
    except USER_ERRORS:
        raise
    except Exception as exc:  # data=...: Hydra wraps what the DataModule raised
        raise unwrap_instantiation_error(exc) from exc
    if cfg.get("sdf_resolution") is not None:
        if dm is not None:  # a dataset's objects keep the grid its training and checks used
            raise ConfigError("sdf_resolution applies to object= / objects_file= meshes, not to data= objects")
        resolution = _sdf_resolution(cfg.sdf_resolution)
        entries = [{**e, "sdf_resolution": resolution} for e in entries]
    ckpt = checkpoint_path(cfg)
    inputs = [str(ckpt), *(e["mesh_path"] for e in entries if e.get("mesh_path")),
              *([str(cfg.objects_file)] if cfg.get("objects_file") is not None else [])]
    paths = output_paths(cfg, inputs)
    out = paths["out"]
    guidance = build_section("guidance", cfg) if cfg.get("guidance") is not None else None
    energy = build_section("energy", cfg)
    if guidance is not None:
        check_guidance(guidance)
    check_for_kind(cfg, ckpt, guidance)
    hand = build_hand(cfg)
    size_check = str(cfg.get("size_check", "warn"))
    centre = cfg.get("centre_objects", True)
    if not isinstance(centre, bool):
        raise ConfigError(f"centre_objects must be true or false, got {centre!r}")
    warm = None
    if calls_kernel(guidance, energy, str(cfg.device)):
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
        check_evaluable(cfg, ckpt, module, hand)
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
    n_points = object_points(cfg, module)
    states, index, seconds, terms = [], [], 0.0, {"total": [], "erf": [], "spf": [], "srf": []}
    first_traj = None
    # A user's mesh sits where its file put it (CAD origins are often a corner or the
    # table), while the model learnt objects centred on their centre of mass: grasps of a
    # can 10 cm off its origin held 4x less often. Each is sampled moved to its centre and
    # the grasps are moved back, so the saved states are in the file's frame.
    offsets = [(o.center if centre else np.zeros(3)) for o in objects] if objects is not None else None
    from tqdm.auto import tqdm

    for k, entry in enumerate(tqdm(entries, desc="sampling", unit="object", disable=len(entries) < 2)):
        obj = objects[k] if objects is not None else \
            load_object(entry, n_points=10240, size_check=size_check).to(cfg.device)
        if dm is not None:
            points, normals = dm.object_points(entry["name"], entry["scale"], n=n_points, seed=cfg.seed)
            where = obj
        else:
            where = obj.translated(-offsets[k]) if offsets[k].any() else obj
            pick = torch.randperm(where.points.shape[0], generator=torch.Generator().manual_seed(cfg.seed))
            points, normals = where.points[pick[:n_points]], where.normals[pick[:n_points]]
        gen = torch.Generator(device=cfg.device).manual_seed(int(cfg.seed) * 1009 + k)
        keep_traj = cfg.rerun is not None and k == 0
        res = sampler.sample(points, normals, n, guidance=guidance, hand=hand, obj=where, energy=energy,
                             generator=gen, return_trajectory=keep_traj)
        e = energy(hand, where, res.states)
        for name in terms:
            terms[name].append(getattr(e, name).cpu())
        shift = torch.zeros(res.states.shape[-1], dtype=res.states.dtype)
        if offsets is not None:
            shift[:3] = torch.as_tensor(offsets[k], dtype=res.states.dtype)  # t only: R is unchanged
        states.append(res.states.cpu() + shift)
        index.append(torch.full((n,), k, dtype=torch.long))
        seconds += res.seconds
        if keep_traj:
            # the recording's energies are of the object sampled (its cloud's index is built
            # already); only the hands shown are moved into the file's frame
            first_traj = (sampler.trajectory_states(res).cpu(), where, shift, obj)
    meta = {"ckpt_path": str(ckpt), "kind": sampler.kind, "nfe": sampler.nfe, "method": sampler.method,
            "guidance": None if cfg.get("guidance") is None else
            {"target": cfg.guidance._target_, **{k: v for k, v in dict(cfg.guidance).items() if not k.startswith("_")}},
            "energy": energy.config(), "seed": int(cfg.seed), "object_points": n_points}
    if offsets is not None:
        meta["centre_objects"] = centre
        if centre:  # where each mesh was sampled from: its centre of mass in the file's frame, metres
            meta["sampled_at_centre"] = {e["name"]: [round(float(v), 6) for v in c] for e, c in zip(entries, offsets)}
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
        from effgrasp.sim.report import sim_summary

        metrics = evaluate(out, workers=cfg.get("eval_workers"), per_grasp=True, progress=True,
                           engine=str(cfg.get("eval_engine", "pybullet")),
                           warn_objects=False)  # logged once already, when the objects were loaded here
        write_json(metrics, paths["metrics"])
        summary["sim"] = sim_summary(metrics)
        per_grasp = metrics.get("per_grasp")
    if first_traj is not None:
        from effgrasp.viz import write_trajectory_recording

        traj, where, shift, obj = first_traj
        traj = traj[:, : int(cfg.rerun_grasps)]
        e = energy(hand, where, traj.to(cfg.device))
        path = write_trajectory_recording(paths["rerun"], obj.display_mesh, hand, traj + shift,
                                          {k: getattr(e, k).cpu() for k in terms},
                                          per_grasp[: traj.shape[1]] if per_grasp else None, mode=cfg.rerun_mode,
                                          times=torch.linspace(0, 1, traj.shape[0]), object_name=entries[0]["name"])
        summary["rerun"] = str(path)
    atomic_write_bytes(paths["summary"], (json.dumps(summary, indent=2) + "\n").encode())
    _print(summary)
    return summary


def _sdf_resolution(value) -> list[int]:
    """`sdf_resolution=` as three node counts, checked (an int >= 2 or three of them).

    Raises:
        ConfigError: anything else.
    """
    from omegaconf import ListConfig

    values = list(value) if isinstance(value, (list, tuple, ListConfig)) else [value] * 3
    if len(values) != 3 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in values):
        raise ConfigError(f"sdf_resolution must be an int >= 2 or three of them ([nx, ny, nz]), got {value!r}")
    return [int(v) for v in values]


def _print(summary: dict) -> None:
    """Print the run's summary (`sample`'s return value) as a short table."""
    g = "none" if summary["guidance"] is None else summary["guidance"]["target"]
    print(f"\n== effgrasp-sample: {summary['n']} grasps for {summary['objects']} object(s), {summary['kind']} "
          f"{summary['method']} x {summary['nfe']} steps, "
          f"guidance={g.rsplit('.', 1)[-1]}")
    print(f"  time per grasp               {summary['ms_per_grasp']:9.1f} ms")
    for name, stats in summary["energy"].items():
        unit = "" if name == "total" else " m"
        print(f"  {name:<6} mean / median       {stats['mean']:9.4f} / {stats['median']:.4f}{unit}")
    if summary.get("sim"):
        # The figures of effgrasp-eval's output, formatted by the same code: each names
        # the engine whose verdicts it counts (the primary one's with eval_engine=both).
        from effgrasp.sim.report import div_text, engine_rows, engines_of, pen_text

        def row(label: str, value: str) -> None:
            print(f"  {label:<29}{value}")

        sim = summary["sim"]
        engine = engines_of(sim)[0]
        row(f"Suc.6 / Suc.1 ({engine})", f"{sim['suc6']:9.1f} / {sim['suc1']:.1f} %")
        if sim.get("valid") is not None:
            row(f"valid ({engine}, Pen < {sim.get('valid_pen_mm', 5.0):g} mm)", f"{sim['valid']:9.1f} %")
        row(f"Pen / Div (Div: {engine})", f"{pen_text(sim['pen_mm']):>9} mm / {div_text(sim)} rad")
        if sim.get("errors"):
            row(f"errors ({engine})", f"{sim['errors']:9d}   (grasps whose simulation failed: see the metrics JSON)")
        per_engine = engine_rows(sim)
        if per_engine:
            agreement = sim.get("agreement")
            row("per engine", "Suc.6 agreement " + ("-" if agreement is None else f"{agreement:.1f} %"))
            for line in per_engine:
                print(f"  {line}")
    print(f"  grasps                       {summary['grasps']}")
    if summary.get("rerun"):
        print(f"  rerun                        {summary['rerun']}   (play: rerun {summary['rerun']})")


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="sample")
def _hydra_main(cfg: DictConfig) -> None:
    """The Hydra job: `sample(cfg)`; a user error ends it as one line (`end_refused_job`: exit 2,
    a sweep goes on; the run directory goes where it holds nothing but Hydra's files)."""
    log_name = f"{cfg.task_name}.log"  # conf/hydra/default.yaml: ${hydra.runtime.output_dir}/${task_name}.log
    note_job_start(cfg.paths.output_dir, log_name)
    try:
        sample(cfg)
    except USER_ERRORS as exc:  # bad settings or input, wherever found: one line, exit 2 (a sweep goes on)
        end_refused_job("effgrasp-sample", exc, cfg.paths.output_dir, log_name)


def main() -> None:
    """Console entry point."""
    note_launch(sys.argv[1:])
    _hydra_main()


if __name__ == "__main__":
    sys.exit(main())
