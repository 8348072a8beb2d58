"""Measure the synthesis optimiser: time per batch, filter yield, coverage, sim yield.

    python -m effgrasp.synth.measure --families box,cylinder,sphere,mug,torus --n 64 \\
        --steps 300 --seeds 0 [--sim 32] [--out grasps.pt] [--json synth_metrics.json]

Prints one JSON object: per (family, seed) the wall and CPU seconds of ``optimize``, the
geometric acceptance rate and its reasons, the octant coverage of accepted approach
directions and, with ``--sim K``, the pybullet Suc.6/Suc.1 of up to K accepted grasps
(``effgrasp.sim.evaluate``). docs/synth.md quotes its output.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

from effgrasp.hand import ShadowHand
from effgrasp.objects import make_object

from .filters import approach_directions, geometric_filter, octant_coverage
from .initialize import initialize
from .optimize import optimize


def _sim(states: torch.Tensor, family: str, seed: int, workers: int) -> dict:
    from effgrasp.sim import evaluate

    data = {
        "format": "effgrasp.grasps/1",
        "states": states.detach().cpu().float(),
        "object_index": torch.zeros(len(states), dtype=torch.int64),
        "objects": [{"name": f"{family}_{seed}", "recipe": {"family": family, "seed": seed}, "scale": 1.0}],
    }
    m = evaluate(data, workers=workers, progress=False)
    return {k: m[k] for k in ("suc6", "suc1", "pen_mm", "n", "seconds")}


def main(argv: list[str] | None = None) -> dict:
    """Run the measurement; returns (and prints) the JSON-able result."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--families", default="box,cylinder,sphere,mug,torus")
    p.add_argument("--seeds", default="0", help="comma-separated shape seeds")
    p.add_argument("--n", type=int, default=64, help="hands per object")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (1 on a shared machine: OpenMP threads spin when oversubscribed)")
    p.add_argument("--sim", type=int, default=0, help="simulate up to this many accepted grasps per object")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-squeeze", action="store_true")
    p.add_argument("--out", default=None, help="write the accepted grasps to this grasp file")
    p.add_argument("--json", default=None, help="also write the result here (pybullet's workers print to stdout)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    hand = ShadowHand()
    rows, kept, kept_index, objects = [], [], [], []
    for family in args.families.split(","):
        for seed in [int(s) for s in args.seeds.split(",")]:
            obj = make_object(family, seed)
            obj.sdf(torch.zeros(1, 3))  # build the SDF grid outside the timing
            gen = torch.Generator().manual_seed(seed)
            h0 = initialize(hand, obj, args.n, gen)
            wall, cpu = time.perf_counter(), time.process_time()
            res = optimize(hand, obj, h0, steps=args.steps, generator=gen, progress=False,
                           squeeze_steps=0 if args.no_squeeze else 40)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            f = geometric_filter(hand, obj, res.states)
            acc = f["accept"]
            row = {
                "object": obj.name, "n": args.n, "steps": args.steps,
                "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
                "accept": float(acc.float().mean()),
                "reject_pen": int((f["pen_mm"] >= 5).sum()), "reject_pen_obj": int((f["pen_obj_mm"] >= 5).sum()),
                "reject_contacts": int(((f["n_fingers"] < 3) | ~f["thumb_contact"]).sum()),
                "reject_spen": int((f["spen"] > 1e-3).sum()),
                "reject_fc": int((f["fc"] >= 0.3).sum()),
                "pen_mm_median": float(f["pen_mm"].median()), "pen_obj_mm_median": float(f["pen_obj_mm"].median()),
                "fingers_mean": float(f["n_fingers"].float().mean()), "links_mean": float(f["n_links"].float().mean()),
                "octants": octant_coverage(approach_directions(hand, res.states[acc])),
                "energy_init": res.history[0]["total"] if res.history else None,
                "energy_final": float(res.energy.mean()),
            }
            if args.sim and bool(acc.any()):
                row["sim"] = _sim(res.states[acc][: args.sim], family, seed, args.workers)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
            kept.append(res.states[acc])
            kept_index += [len(objects)] * int(acc.sum())
            objects.append(obj)
    if args.out:
        from effgrasp.io import grasps as grasp_io

        grasp_io.save_grasps(args.out, torch.cat(kept), kept_index, objects, synth={"steps": args.steps, "n": args.n})
    out = {"rows": rows, "threads": args.threads,
           "accept_mean": sum(r["accept"] for r in rows) / max(1, len(rows))}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
