"""`effgrasp-eval GRASPS.pt --out metrics.json [--workers N] [--per-grasp] [--engine E]`.

Simulates every grasp of a grasp file with the protocol of effgrasp.sim, writes the
metrics JSON and prints a short table. Protocol constants can be overridden with
`--set field=value` (e.g. `--set dt=0.00833 --set solver_iterations=150`), MuJoCo's own
settings with `--set mujoco.field=value` (e.g. `--set mujoco.impratio=20`).
`--engine pybullet|mujoco|both` picks the engine; `both` also prints the two engines'
Suc.6 agreement, Cohen's kappa and the 2x2 table, overall and per object.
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
        description="Simulate grasps in pybullet and/or MuJoCo: Suc.6, Suc.1, Pen (mm), Div, valid.",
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
        "--engine",
        choices=("pybullet", "mujoco", "both"),
        default="pybullet",
        help="physics engine (default pybullet); both: run the two and report their agreement",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a SimProtocol field (repeatable), e.g. --set dt=0.008333 --set reset_between_directions=True; "
        "mujoco.FIELD=VALUE overrides a MujocoSettings field",
    )
    return parser


def _mujoco_settings(overrides: Sequence[str]) -> dict:
    """The `--set mujoco.FIELD=VALUE` overrides as a MujocoSettings dict (bad: exit 2)."""
    from effgrasp.sim.mujoco_world import MujocoSettings

    values = {}
    for item in overrides:
        key, raw = item.split("=", 1)
        try:
            values[key.strip().removeprefix("mujoco.")] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            values[key.strip().removeprefix("mujoco.")] = raw
    try:
        return MujocoSettings.from_dict(values).to_dict()
    except (TypeError, ValueError) as exc:
        fail("effgrasp-eval", f"bad --set: {exc}")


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

    ours = [s for s in args.set if s.strip().startswith("mujoco.")]
    protocol = _protocol([s for s in args.set if s not in ours])
    settings = _mujoco_settings(ours)
    try:
        metrics = evaluate(
            args.grasps,
            workers=args.workers,
            seed=args.seed,
            protocol=protocol,
            per_grasp=args.per_grasp,
            progress=not args.no_progress,
            size_check=args.size_check,
            engine=args.engine,
            engine_settings=settings,
        )
    except (FileNotFoundError, ValueError) as exc:  # InputError (bad grasp file) included
        return report("effgrasp-eval", exc)
    write_json(metrics, args.out)
    for line in iter_rows(metrics):
        print(line)
    for line in _engine_lines(metrics):
        print(line)
    print(
        f"{metrics['n']} grasps in {metrics['seconds']:.1f} s ({metrics['grasps_per_second']:.1f} grasps/s, "
        f"{metrics['workers']} workers); metrics written to {args.out}"
    )
    return 0


def _engine_lines(metrics: dict) -> list[str]:
    """The engine(s), the strict valid rate, and with two engines their agreement."""
    from effgrasp.sim.agreement import iter_agreement_rows

    names = list(metrics.get("engines", {})) or ["pybullet"]
    lines = [f"engine: {metrics.get('engine', 'pybullet')}; valid (Suc.6 and Pen < {metrics['valid_pen_mm']:g} mm): "
             f"{metrics['valid']:.1f} %" + (f" ({names[0]}'s, as the table above)" if len(names) > 1 else "")]
    if len(names) > 1:
        for name in names:
            lines.append(f"  {name:<9} Suc.6 {metrics[f'suc6_{name}']:5.1f} %  Suc.1 {metrics[f'suc1_{name}']:5.1f} %  "
                         f"valid {metrics[f'valid_{name}']:5.1f} %  errors {metrics[f'errors_{name}']}")
        lines += iter_agreement_rows(metrics["agreement"], tuple(metrics["agreement"]["engines"]))
    return lines


if __name__ == "__main__":
    sys.exit(main())
