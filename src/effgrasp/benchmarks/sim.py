"""Benchmark and validation of the pybullet grasp evaluator.

- `run(n_grasps, workers)`: simulated grasps per second (the `sim` entry of effgrasp-bench),
  pybullet's at the top level and MuJoCo's under `mujoco` (`engine_throughput`, same
  grasps, run after pybullet's). The grasps are the probe grasps of `probe_file` (good, bad and borderline, on
  procedural objects) repeated with small random perturbations, a mix of contact-rich
  and contact-free tests like a sampler's output.
- `power_file(path)`: the 32 closed-finger power grasps of issue 11, touching, pushed
  1 cm in and moved 5 cm away.
- `validate(...)`: the sweep of docs/sim_validation.md: how each probe and power kind
  scores under each setting of `sweep_settings` (grip torques, angle, contact
  distance, drive gain, dt, solver iterations, the old millimetre squeeze).

    python -m effgrasp.benchmarks.sim bench --n 1000 --workers 2
    python -m effgrasp.benchmarks.sim probes /tmp/probes.pt
    python -m effgrasp.benchmarks.sim power /tmp/power.pt
    python -m effgrasp.benchmarks.sim validate --grasps /tmp/probes.pt /tmp/power.pt
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULT_OBJECTS",
    "POWER_VARIANTS",
    "engine_throughput",
    "power_file",
    "probe_file",
    "run",
    "sweep_settings",
    "validate",
]

#: Procedural objects of the probe set: (family, seed).
DEFAULT_OBJECTS = (
    ("cylinder", 0),
    ("box", 0),
    ("sphere", 0),
    ("capsule", 0),
    ("ellipsoid", 0),
    ("convex_hull", 0),
    ("mug", 0),
    ("torus", 0),
)


def probe_file(
    path: str | os.PathLike[str], objects=DEFAULT_OBJECTS, kinds=None
) -> tuple[Path, list[str]]:
    """Write a grasp file holding one probe grasp of each kind on each object.

    Args:
        path: grasp file to write.
        objects: (family, seed) pairs.
        kinds: probe kinds (default: all of `effgrasp.sim.probes.PROBE_KINDS`).

    Returns:
        (path, kinds per grasp in file order).
    """
    from effgrasp.io import load_object, save_grasps
    from effgrasp.objects import default_cache_dir
    from effgrasp.sim.penetration import HandGeometry
    from effgrasp.sim.probes import PROBE_KINDS, probe_grasp
    from effgrasp.sim.world import SimWorld

    kinds = list(kinds or PROBE_KINDS)
    world = SimWorld()
    geom = HandGeometry(world.link_names, "hulls", n_hand_points=6000)
    entries = [
        {"name": f"{f}_{s}", "recipe": {"family": f, "seed": int(s)}, "scale": 1.0}
        for f, s in objects
    ]
    states, index, labels = [], [], []
    for k, entry in enumerate(entries):
        obj = load_object(entry, cache_dir=default_cache_dir())
        points = obj.points.numpy().astype(np.float64)
        sdf = obj.sdf_numpy

        for kind in kinds:
            states.append(probe_grasp(kind, world, geom, points, sdf))
            index.append(k)
            labels.append(kind)
    world.close()
    save_grasps(
        path,
        np.asarray(states),
        index,
        entries,
        sampler="effgrasp.sim.probes",
        kinds=labels,
    )
    return Path(path), labels


#: Variants of the power grasps (`power_file`): kind -> distance moved along the palm
#: normal (m, > 0 into the object), on top of closing the palm's gap for "pushed".
POWER_VARIANTS: dict[str, float] = {
    "power": 0.0,  # fingers touching, no penetration: should hold
    "power_pushed_1cm": 0.01,  # the palm moved to the object, then 1 cm in (Pen ~ 10 mm)
    "power_away_5cm": -0.05,  # 5 cm back from the object: should fail
}


def power_file(
    path: str | os.PathLike[str],
    variants=tuple(POWER_VARIANTS),
    angles: int = 8,
    palm_gap: float = 0.003,
) -> tuple[Path, list[str]]:
    """Write the closed-finger power grasps of issue 11 to a grasp file.

    Four objects (`effgrasp.sim.probes.POWER_SHAPES`: 5 x 5 x 10 cm box, capsule 5 cm
    thick and 13 cm long, 6 x 12 cm cylinder, 7 cm sphere; meshes written beside the
    file, `<stem>_meshes/`), each wrapped from `angles` approach angles about its long
    axis: the palm `palm_gap` from the object, each finger closed until it touches
    (`wrap_grasp(contact_depth=0)`: no penetration), then moved per `POWER_VARIANTS`
    ("power_pushed_1cm" by palm_gap + 1 cm, so the palm sits 1 cm deep).

    Returns:
        (path, kind of each grasp in file order).
    """
    from effgrasp.io import load_object, save_grasps
    from effgrasp.sim.penetration import HandGeometry
    from effgrasp.sim.probes import (
        POWER_SHAPES,
        approach_rotation,
        moved_grasp,
        power_mesh,
        wrap_grasp,
    )
    from effgrasp.sim.world import SimWorld

    path = Path(path)
    mesh_dir = path.parent / f"{path.stem}_meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    world = SimWorld()
    geom = HandGeometry(world.link_names, "hulls", n_hand_points=6000)
    entries, states, index, labels = [], [], [], []
    for k, name in enumerate(POWER_SHAPES):
        mesh_path = mesh_dir / f"{name}.obj"
        power_mesh(name).export(mesh_path)
        entry = {"name": name, "mesh_path": str(mesh_path), "scale": 1.0}
        entries.append(entry)
        obj = load_object(entry)
        points = obj.points.numpy().astype(np.float64)
        sdf = obj.sdf_numpy

        for a in range(angles):
            rot = approach_rotation(a * 2 * np.pi / angles)
            state = wrap_grasp(
                world, geom, points, sdf, rot=rot, palm_gap=palm_gap, contact_depth=0.0
            )
            for kind in variants:
                move = POWER_VARIANTS[kind] + (palm_gap if kind == "power_pushed_1cm" else 0.0)
                states.append(moved_grasp(state, move))
                index.append(k)
                labels.append(kind)
    world.close()
    save_grasps(
        path,
        np.asarray(states),
        index,
        entries,
        sampler="effgrasp.benchmarks.sim.power_file",
        kinds=labels,
    )
    return path, labels


def _perturbed(data: dict, n: int, seed: int) -> dict:
    import torch

    rng = np.random.default_rng(seed)
    pick = np.arange(n) % len(data["states"])
    states = data["states"].numpy()[pick].astype(np.float64)
    states[:, :3] += rng.normal(0.0, 0.002, size=(n, 3))
    states[:, 9:] += rng.normal(0.0, 0.02, size=(n, 24))
    out = dict(data)
    out["states"] = torch.as_tensor(states, dtype=torch.float32)
    out["object_index"] = data["object_index"][torch.as_tensor(pick)]
    return out


def run(
    n_grasps: int = 200, workers: int = 2, seed: int = 0, objects=DEFAULT_OBJECTS,
    engines=("pybullet", "mujoco"),
) -> dict:
    """Simulated grasps per second with `workers` processes (including their start-up).

    Args:
        n_grasps: grasps to simulate.
        workers: worker processes.
        seed: seed of the perturbations.
        objects: (family, seed) pairs of the probe objects.
        engines: the engines timed, one after the other on the same grasps; the first
            one's figures are the top-level keys, each other's under its name.

    Returns:
        JSON-serialisable dict: grasps_per_second, seconds, n_grasps, workers,
        seconds_per_grasp_per_worker, suc6, suc1, pen_mm, setup_s (probe building),
        engine, and e.g. `mujoco`: the same figures for MuJoCo.
    """
    from effgrasp.io import load_grasps

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path, _ = probe_file(Path(tmp) / "probes.pt", objects=objects)
        data = _perturbed(load_grasps(path), n_grasps, seed)
    setup = time.perf_counter() - t0
    out = {**engine_throughput(data, workers, engines[0]), "setup_s": setup}
    for name in engines[1:]:
        out[name] = engine_throughput(data, workers, name)
    return out


def engine_throughput(data: dict, workers: int, engine: str) -> dict:
    """One engine's throughput and scores on the grasps `data` (see `run`)."""
    from effgrasp.sim import evaluate

    n_grasps = len(data["states"])
    metrics = evaluate(data, workers=workers, progress=False, engine=engine)
    return {
        "engine": engine,
        "n_grasps": n_grasps,
        "workers": metrics["workers"],
        "seconds": metrics["seconds"],
        "grasps_per_second": metrics["grasps_per_second"],
        "seconds_per_grasp_per_worker": metrics["seconds"]
        * metrics["workers"]
        / max(1, n_grasps),
        "cpu_seconds_per_grasp": metrics["cpu_seconds"] / max(1, n_grasps),
        # What `workers` free cores would give: the machine may be shared.
        "grasps_per_second_on_free_cores": metrics["workers"]
        * n_grasps
        / max(1e-9, metrics["cpu_seconds"]),
        "load_average_1min": os.getloadavg()[0],
        "target_grasps_per_second": 10.0,
        "suc6": metrics["suc6"],
        "suc1": metrics["suc1"],
        "valid": metrics["valid"],
        "pen_mm": metrics["pen_mm"],
        "errors": metrics["errors"],
    }


def sweep_settings(base=None) -> list[tuple[str, object]]:
    """The settings of docs/sim_validation.md's sweep: (name, SimProtocol) pairs.

    One change from the default per row: the grip's torque limits, angle, contact
    distance and drive gain; dt (with the step counts scaled so the settle and force
    phases last as long as DGA's 3.3 s and 0.83 s) and solver iterations; the old
    millimetre squeeze ("depth" grip) at 1, 3 and 5 mm; and the remaining switches.
    """
    from effgrasp.sim import SimProtocol
    from effgrasp.sim.protocol import LEGACY_GRIP

    base = base or SimProtocol()
    legacy = base.replace(**LEGACY_GRIP)
    out = [("default", base)]
    out += [(f"torque_scale={v}", base.replace(torque_scale=v)) for v in (0.25, 0.5, 2.0)]
    out += [(f"grip_angle={v}", base.replace(grip_angle=v)) for v in (0.05, 0.1, 0.4)]
    out += [
        (f"squeeze_distance={v * 1000:.0f}mm", base.replace(squeeze_distance=v))
        for v in (0.001, 0.002, 0.003)
    ]
    out += [
        (f"joint_position_gain={v}", base.replace(joint_position_gain=v))
        for v in (0.02, 0.1, 0.3)
    ]
    for dt in (1 / 120, 1 / 240):
        out.append(
            (
                f"dt=1/{round(1 / dt)}",
                base.replace(
                    dt=dt,
                    settle_steps=round(base.settle_steps * base.dt / dt),
                    force_steps=round(base.force_steps * base.dt / dt),
                ),
            )
        )
    out += [(f"iters={it}", base.replace(solver_iterations=it)) for it in (10, 25, 150)]
    out += [
        ("reset_between_directions", base.replace(reset_between_directions=True)),
        ("no_squeeze", base.replace(squeeze=False)),
        ("capsules", base.replace(collision="capsules")),
    ]
    out += [
        (f"old: depth {v * 1000:.0f}mm", legacy.replace(squeeze_depth=v))
        for v in (0.001, 0.003, 0.005)
    ]
    return out


def _merged(files) -> dict:
    """One grasp dict from several grasp files (objects and kinds concatenated)."""
    import torch

    from effgrasp.io import load_grasps

    parts = [load_grasps(f) for f in files]
    objects, states, index, kinds = [], [], [], []
    for d in parts:
        index.append(d["object_index"] + len(objects))
        objects += [dict(o) for o in d["objects"]]
        states.append(d["states"])
        kinds += list(d["meta"]["kinds"])
    out = dict(parts[0])
    out.update(
        states=torch.cat(states),
        object_index=torch.cat(index),
        objects=objects,
        meta={"kinds": kinds},
    )
    return out


def validate(
    grasp_files=None,
    settings=None,
    workers: int = 2,
) -> dict:
    """Score the probe and power grasps under each setting of `sweep_settings`.

    Args:
        grasp_files: grasp files with `meta.kinds` (default: `probe_file` and
            `power_file`, built in a temp dir).
        settings: (name, SimProtocol) pairs (default: `sweep_settings()`).
        workers: worker processes.

    Returns:
        {"kinds": [...], "objects": [...], "runs": [{"setting", "seconds", "protocol",
        "per_kind": {kind: {n, suc6, suc1, pen_mm, settle_mm, passed_directions}}}],
        "per_grasp": {setting: [n passed per grasp]}}.
    """
    from effgrasp.sim import evaluate

    tmp = None
    if not grasp_files:
        tmp = tempfile.TemporaryDirectory()
        grasp_files = [
            probe_file(Path(tmp.name) / "probes.pt")[0],
            power_file(Path(tmp.name) / "power.pt")[0],
        ]
    data = _merged(grasp_files)
    kinds = list(data["meta"]["kinds"])
    runs, per_grasp = [], {}
    for name, protocol in settings or sweep_settings():
        print(f"[validate] {name}", file=sys.stderr, flush=True)
        m = evaluate(
            data, workers=workers, protocol=protocol, per_grasp=True, progress=False
        )
        rows = m["per_grasp"]
        per_kind = {}
        for kind in dict.fromkeys(kinds):
            sel = [r for r, k in zip(rows, kinds) if k == kind]
            per_kind[kind] = {
                "n": len(sel),
                "suc6": 100.0 * np.mean([r["suc6"] for r in sel]),
                "suc1": 100.0 * np.mean([r["suc1"] for r in sel]),
                "passed_directions": float(
                    np.mean([sum(r["directions"].values()) for r in sel])
                ),
                "pen_mm": float(np.mean([r["pen_mm"] for r in sel])),
                "settle_mm": float(
                    np.mean([1000 * (r["settle_displacement_m"] or 0.0) for r in sel])
                ),
                "errors": int(sum(1 for r in sel if r["error"])),
            }
        runs.append(
            {
                "setting": name,
                "seconds": m["seconds"],
                "protocol": protocol.to_dict(),
                "per_kind": per_kind,
            }
        )
        per_grasp[name] = [sum(r["directions"].values()) for r in rows]
    if tmp is not None:
        tmp.cleanup()
    return {
        "kinds": kinds,
        "objects": [o["name"] for o in data["objects"]],
        "runs": runs,
        "per_grasp": per_grasp,
    }


def _markdown(result: dict) -> str:
    kinds = list(dict.fromkeys(result["kinds"]))
    lines = [
        "| setting | " + " | ".join(kinds) + " | s |",
        "|---" * (len(kinds) + 2) + "|",
    ]
    for run_ in result["runs"]:
        cells = [
            f"{run_['per_kind'][k]['suc6']:.0f} ({run_['per_kind'][k]['passed_directions']:.1f})"
            for k in kinds
        ]
        lines.append(
            f"| {run_['setting']} | "
            + " | ".join(cells)
            + f" | {run_['seconds']:.1f} |"
        )
    default = result["runs"][0]["per_kind"]
    lines += ["", "| kind | Pen mm | settle displacement mm |", "|---|---|---|"]
    lines += [
        f"| {k} | {default[k]['pen_mm']:.2f} | {default[k]['settle_mm']:.1f} |"
        for k in kinds
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    """`python -m effgrasp.benchmarks.sim {bench,validate}`."""
    parser = argparse.ArgumentParser(prog="python -m effgrasp.benchmarks.sim")
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench")
    b.add_argument("--n", type=int, default=200)
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--engines", default="pybullet,mujoco", help="comma-separated engines to time")
    v = sub.add_parser("validate")
    v.add_argument(
        "--grasps",
        nargs="*",
        default=None,
        help="grasp files with meta.kinds (default: build the probe and power files)",
    )
    v.add_argument(
        "--only", nargs="*", default=None, help="only these settings (names as printed)"
    )
    v.add_argument("--workers", type=int, default=2)
    v.add_argument("--json", default=None, help="also write the raw result here")
    p = sub.add_parser("probes")
    p.add_argument("out")
    pw = sub.add_parser("power", help="the 32 power grasps of issue 11 and their moved variants")
    pw.add_argument("out")
    args = parser.parse_args(argv)
    if args.cmd == "bench":
        print(json.dumps(run(args.n, args.workers, engines=tuple(args.engines.split(","))), indent=2))
    elif args.cmd == "power":
        path, labels = power_file(args.out)
        print(f"wrote {len(labels)} power grasps to {path}")
    elif args.cmd == "probes":
        path, labels = probe_file(args.out)
        print(f"wrote {len(labels)} probe grasps to {path}")
    else:
        settings = sweep_settings()
        if args.only:
            settings = [(n, p) for n, p in settings if n in args.only]
        result = validate(args.grasps, settings=settings, workers=args.workers)
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2))
        print(_markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
