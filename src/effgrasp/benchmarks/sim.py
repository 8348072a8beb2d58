"""Benchmark and validation of the pybullet grasp evaluator.

- `run(n_grasps, workers)`: simulated grasps per second (the `sim` entry of effgrasp-bench).
  The grasps are the probe grasps of `probe_file` (good, bad and borderline, on
  procedural objects) repeated with small random perturbations, a mix of contact-rich
  and contact-free tests like a sampler's output.
- `validate(...)`: the table of docs/sim_validation.md: how each probe kind scores, and
  how verdicts move with dt and solver iterations.

    python -m effgrasp.benchmarks.sim bench --n 1000 --workers 2
    python -m effgrasp.benchmarks.sim validate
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

__all__ = ["DEFAULT_OBJECTS", "probe_file", "run", "validate"]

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
    import torch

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

        def sdf(p, obj=obj):
            with torch.no_grad():
                return (
                    obj.sdf(torch.as_tensor(p, dtype=torch.float32))
                    .numpy()
                    .astype(np.float64)
                )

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
    n_grasps: int = 200, workers: int = 2, seed: int = 0, objects=DEFAULT_OBJECTS
) -> dict:
    """Simulated grasps per second with `workers` processes (including their start-up).

    Args:
        n_grasps: grasps to simulate.
        workers: worker processes.
        seed: seed of the perturbations.
        objects: (family, seed) pairs of the probe objects.

    Returns:
        JSON-serialisable dict: grasps_per_second, seconds, n_grasps, workers,
        seconds_per_grasp_per_worker, suc6, suc1, pen_mm, setup_s (probe building).
    """
    from effgrasp.io import load_grasps
    from effgrasp.sim import evaluate

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path, _ = probe_file(Path(tmp) / "probes.pt", objects=objects)
        data = _perturbed(load_grasps(path), n_grasps, seed)
    setup = time.perf_counter() - t0
    metrics = evaluate(data, workers=workers, progress=False)
    return {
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
        "pen_mm": metrics["pen_mm"],
        "errors": metrics["errors"],
        "setup_s": setup,
    }


def validate(
    grasp_file: str | os.PathLike[str] | None = None,
    dts=(1 / 60, 1 / 120, 1 / 240),
    iterations=(10, 50, 150),
    workers: int = 2,
) -> dict:
    """Score the probe grasps under the default protocol and under dt / iteration sweeps.

    Args:
        grasp_file: probe grasp file (default: built with `probe_file` in a temp dir).
        dts: time steps to try (with solver_iterations at the default).
        iterations: solver iterations to try (with dt at the default).
        workers: worker processes.

    Returns:
        {"kinds": [...], "runs": [{"setting", "per_kind": {kind: {suc6, suc1, pen_mm,
        settle_mm, passed_directions}}}], "per_grasp": {setting: [n passed per grasp]}}.
    """
    from effgrasp.io import load_grasps
    from effgrasp.sim import SimProtocol, evaluate

    tmp = None
    if grasp_file is None:
        tmp = tempfile.TemporaryDirectory()
        grasp_file, _ = probe_file(Path(tmp.name) / "probes.pt")
    data = load_grasps(grasp_file)
    kinds = list(data["meta"]["kinds"])
    base = SimProtocol()
    settings = [("default", base)]
    # Smaller steps with the same step counts would shorten the test; scale the counts so
    # that the settle and force phases last as long as DGA's (3.3 s and 0.83 s).
    settings += [
        (
            f"dt=1/{round(1 / dt)}",
            base.replace(
                dt=dt,
                settle_steps=round(base.settle_steps * base.dt / dt),
                force_steps=round(base.force_steps * base.dt / dt),
            ),
        )
        for dt in dts
        if abs(dt - base.dt) > 1e-12
    ]
    settings += [
        (f"iters={it}", base.replace(solver_iterations=it))
        for it in iterations
        if it != base.solver_iterations
    ]
    settings += [
        ("reset_between_directions", base.replace(reset_between_directions=True))
    ]
    settings += [("no_squeeze", base.replace(squeeze=False))]
    settings += [("capsules", base.replace(collision="capsules"))]
    runs, per_grasp = [], {}
    for name, protocol in settings:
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
            }
        runs.append({"setting": name, "seconds": m["seconds"], "per_kind": per_kind})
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
            f"{run_['per_kind'][k]['suc6']:.0f} / {run_['per_kind'][k]['suc1']:.0f} "
            f"({run_['per_kind'][k]['passed_directions']:.1f})"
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
    v = sub.add_parser("validate")
    v.add_argument(
        "--grasps", default=None, help="probe grasp file (default: build one)"
    )
    v.add_argument("--workers", type=int, default=2)
    v.add_argument("--json", default=None, help="also write the raw result here")
    p = sub.add_parser("probes")
    p.add_argument("out")
    args = parser.parse_args(argv)
    if args.cmd == "bench":
        print(json.dumps(run(args.n, args.workers), indent=2))
    elif args.cmd == "probes":
        path, labels = probe_file(args.out)
        print(f"wrote {len(labels)} probe grasps to {path}")
    else:
        result = validate(args.grasps, workers=args.workers)
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2))
        print(_markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
