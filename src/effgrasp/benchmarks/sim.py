"""Benchmark of the grasp evaluators, and the command line of the simulation tools.

- `run(n_grasps, workers)`: simulated grasps per second (the `sim` entry of effgrasp-bench),
  pybullet's at the top level and MuJoCo's under `mujoco` (`engine_throughput`, same
  grasps, run after pybullet's). The grasps are the probe grasps of `probe_file` (good,
  bad and borderline, on procedural objects) repeated with small random perturbations, a
  mix of contact-rich and contact-free tests like a sampler's output.
- The grasp sets (`probe_file`, `power_file`) live in `effgrasp.benchmarks.sim_grasps`,
  the settings sweep (`validate`, `sweep_settings`) in `effgrasp.benchmarks.sim_sweep`;
  both are importable from here too.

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

from ..atomic import atomic_write_bytes
from .sim_grasps import DEFAULT_OBJECTS, POWER_VARIANTS, power_file, probe_file
from .sim_sweep import sweep_markdown, sweep_settings, validate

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
            atomic_write_bytes(args.json, json.dumps(result, indent=2).encode())  # NaN kept, as before
        print(sweep_markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
