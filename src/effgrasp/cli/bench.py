"""`effgrasp-bench`: run the benchmarks and print one JSON document on stdout.

Each benchmark is a module `effgrasp.benchmarks.<name>` with a `run(**kwargs) -> dict`.
Progress goes to stderr so that stdout stays valid JSON. A benchmark that fails is
recorded as `{"error": ...}` and the others still run; the exit status is then 1.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
import sys
import time

import torch

from .. import benchmarks
from ..atomic import atomic_write_bytes
from ..benchmarks.timing import machine_info
from .errors import OneLineArgumentParser, UserError, check_output, one_line

__all__ = ["available_benchmarks", "main"]

#: Modules of effgrasp.benchmarks that are not benchmarks: the timing helpers, and the
#: evaluator's validation set (a study of the verdicts, minutes of simulation, run as
#: `python -m effgrasp.benchmarks.validation`), which has no `run`, and the simulation
#: benchmark's grasp sets and settings sweep (`python -m effgrasp.benchmarks.sim`).
_HELPERS = {"timing", "validation", "sim_grasps", "sim_sweep"}


def available_benchmarks() -> list[str]:
    """Names of the benchmark modules that ship with this install."""
    names = [m.name for m in pkgutil.iter_modules(benchmarks.__path__) if m.name not in _HELPERS]
    order = ["hand", "sdf", "mesh", "energy", "sim", "sampler", "train"]
    return sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n))


def main(argv: list[str] | None = None) -> int:
    known = available_benchmarks()
    parser = OneLineArgumentParser(prog="effgrasp-bench", description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(known),
                        help=f"comma-separated benchmarks to run (default: all of {','.join(known)})")
    parser.add_argument("--device", default="cpu", help="torch device for the tensor benchmarks (cpu, cuda)")
    parser.add_argument("--out", default=None, help="also write the JSON to this file")
    args = parser.parse_args(argv)

    chosen = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in known]
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(known)}")
    if not chosen:
        parser.error(f"--only names no benchmark; available: {', '.join(known)}")
    # Checked before minutes of benchmarks, not after.
    try:
        torch.empty(1, device=args.device)
    except (RuntimeError, AssertionError, ValueError) as exc:
        parser.error(f"--device {args.device}: not usable here ({one_line(exc)})")
    if args.out:
        try:
            check_output(args.out, "--out ")
        except UserError as exc:
            parser.error(str(exc))

    results, failed = {}, []
    for name in chosen:
        print(f"[effgrasp-bench] {name} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            module = importlib.import_module(f"{benchmarks.__name__}.{name}")
            kwargs = {"device": args.device} if "device" in module.run.__code__.co_varnames else {}
            results[name] = {**module.run(**kwargs), "wall_s": time.perf_counter() - start}
        except Exception as exc:  # one benchmark's failure must not lose the others' minutes
            results[name] = {"error": f"{type(exc).__name__}: {one_line(exc)}", "wall_s": time.perf_counter() - start}
            failed.append(name)
            print(f"[effgrasp-bench] {name} failed: {results[name]['error']}", file=sys.stderr, flush=True)
    doc = {"machine": machine_info(), "results": results}
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        atomic_write_bytes(args.out, (text + "\n").encode())
    if failed:
        print(f"effgrasp-bench: {len(failed)} of {len(chosen)} benchmarks failed ({', '.join(failed)}); the JSON "
              f"holds their errors beside the others' results", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
