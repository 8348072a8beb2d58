"""`effgrasp-eval GRASPS.pt --out metrics.json [--workers N] [--per-grasp]`.

Simulates every grasp of a grasp file with the pybullet protocol (effgrasp.sim), writes
the metrics JSON and prints a short table. Protocol constants can be overridden with
`--set field=value` (e.g. `--set dt=0.00833 --set solver_iterations=150`).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Sequence

from .errors import OneLineArgumentParser, fail, report

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of effgrasp-eval."""
    parser = OneLineArgumentParser(
        prog="effgrasp-eval",
        description="Simulate grasps in pybullet: Suc.6, Suc.1, Pen (mm), Div.",
    )
    parser.add_argument(
        "grasps",
        help="grasp file written by effgrasp.io.save_grasps (effgrasp.grasps/1)",
    )
    parser.add_argument("--out", required=True, help="metrics JSON to write")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes (default: all cores)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the Pen surface sampling"
    )
    parser.add_argument(
        "--per-grasp",
        action="store_true",
        help="add a per_grasp list (file order) to the JSON",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--size-check",
        choices=("warn", "error", "off"),
        default="warn",
        help="objects whose largest extent is outside 1-50 cm (wrong units?): warn (default), "
        "error (their grasps fail with the message) or off",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a SimProtocol field (repeatable), e.g. --set dt=0.008333 --set reset_between_directions=True",
    )
    return parser


def _protocol(overrides: Sequence[str]):
    """The SimProtocol with the `--set` overrides; a bad one ends the run (one line, exit 2)."""
    from effgrasp.sim import SimProtocol

    values = {}
    for item in overrides:
        if "=" not in item:
            fail("effgrasp-eval", f"--set expects FIELD=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            values[key.strip()] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            values[key.strip()] = raw  # a bare string such as collision=capsules
    try:
        return SimProtocol().replace(**values) if values else SimProtocol()
    except (TypeError, ValueError) as exc:
        fail("effgrasp-eval", f"bad --set: {exc}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    from effgrasp.sim import evaluate, iter_rows, write_json

    protocol = _protocol(args.set)
    try:
        metrics = evaluate(
            args.grasps,
            workers=args.workers,
            seed=args.seed,
            protocol=protocol,
            per_grasp=args.per_grasp,
            progress=not args.no_progress,
            size_check=args.size_check,
        )
    except (FileNotFoundError, ValueError) as exc:  # InputError (bad grasp file) included
        return report("effgrasp-eval", exc)
    write_json(metrics, args.out)
    for line in iter_rows(metrics):
        print(line)
    print(
        f"{metrics['n']} grasps in {metrics['seconds']:.1f} s ({metrics['grasps_per_second']:.1f} grasps/s, "
        f"{metrics['workers']} workers); metrics written to {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
