"""`effgrasp-eval GRASPS.pt --out metrics.json [--workers N] [--per-grasp] [--engine E]`.

Simulates every grasp of a grasp file with the protocol of effgrasp.sim, writes the
metrics JSON and prints a short table. Protocol constants can be overridden with
`--set field=value` (e.g. `--set dt=0.00833 --set solver_iterations=150`), MuJoCo's own
settings with `--set mujoco.field=value` (e.g. `--set mujoco.impratio=20`). Values are
read by the field's type (`effgrasp.typed_fields.parse_field_value`): flags take
true/false, 1/0 or yes/no, tuples a comma list (`--set directions=+x,-x`); a value of
the wrong type or out of range ends the run with one line naming the field (exit 2).
`--engine pybullet|mujoco|both` picks the engine; `both` also prints the two engines'
Suc.6 agreement, Cohen's kappa and the 2x2 table, overall and per object.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .errors import USER_ERRORS, OneLineArgumentParser, UserError, check_output, fail, one_line, print_lines, report

PROG = "effgrasp-eval"

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of effgrasp-eval."""
    parser = OneLineArgumentParser(
        prog=PROG,
        description="Simulate grasps in pybullet and/or MuJoCo: Suc.6, Suc.1, Pen (mm), Div, valid.",
    )
    parser.add_argument(
        "grasps",
        help="grasp file written by effgrasp.io.save_grasps (effgrasp.grasps/1)",
    )
    parser.add_argument("--out", required=True, help="metrics JSON to write")
    parser.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="worker processes, >= 1 (default: all cores)",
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
        help="override a SimProtocol field (repeatable), e.g. --set dt=0.008333 --set reset_between_directions=true "
        "--set directions=+x,-x; mujoco.FIELD=VALUE overrides a MujocoSettings field",
    )
    return parser


def _positive_int(text: str) -> int:
    """argparse type of --workers: an integer >= 1 (0 or a negative count is refused, not clamped)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return value


def _mujoco_settings(overrides: Sequence[str]) -> dict:
    """The `--set mujoco.FIELD=VALUE` overrides as a MujocoSettings dict (bad: exit 2)."""
    from effgrasp.sim.mujoco_world import MujocoSettings
    from effgrasp.typed_fields import parse_overrides

    try:
        # Typed by MujocoSettings' own field types, as the protocol's fields are.
        values = parse_overrides(MujocoSettings, [item.strip().removeprefix("mujoco.") for item in overrides])
        return MujocoSettings.from_dict(values).to_dict()
    except (TypeError, ValueError) as exc:
        fail(PROG, f"bad --set: {one_line(exc)}")


def _protocol(overrides: Sequence[str]):
    """The SimProtocol with the `--set` overrides; a bad one ends the run (one line, exit 2)."""
    from effgrasp.sim import SimProtocol

    try:
        return SimProtocol.from_overrides(overrides)
    except (TypeError, ValueError) as exc:  # ConfigError: no '=', unknown field, bad type or range
        fail(PROG, f"bad --set: {one_line(exc)}")


def _load_failures(metrics: dict) -> list[tuple[str, int]]:
    """(description, grasps) of each object that failed to load: its name, its file and why."""
    from effgrasp.sim.report import resample_advice

    out = []
    for f in metrics.get("failed_objects", []):
        where = f.get("mesh_path")
        file = f" ({where})" if where and str(where) not in f["error"] else ""  # most messages name it already
        out.append((f"object {f['name']!r}{file}: {resample_advice(one_line(f['error']))}", int(f["n"])))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    from effgrasp.io.grasps import load_grasps
    from effgrasp.sim import evaluate, iter_rows, write_json
    from effgrasp.sim.evaluate import SimulationWorkerError
    from effgrasp.sim.report import object_warnings

    ours = [s for s in args.set if s.strip().startswith("mujoco.")]
    protocol = _protocol([s for s in args.set if s not in ours])
    settings = _mujoco_settings(ours)
    try:
        out = check_output(args.out, "--out ", [args.grasps])
        # Read once here so that an empty file is refused before the workers start
        # (evaluate reads it again: a grasp file is small next to its simulation).
        if len(load_grasps(args.grasps)["states"]) == 0:
            raise UserError(f"{args.grasps}: the grasp file holds no grasps (field 'states' has 0 rows); "
                            "nothing to evaluate")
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
            warn_objects=False,  # printed below, once, as this command's warnings
        )
    except (*USER_ERRORS, ValueError) as exc:  # InputError (bad grasp file, bad setting) included
        return report(PROG, exc)
    except SimulationWorkerError as exc:  # not the user's input: exit 1, but one line all the same
        report(PROG, exc)
        return 1
    failures = _load_failures(metrics)
    if failures and len(failures) == len(metrics["objects"]):
        # Nothing was simulated: no metrics file (an existing one keeps its results).
        shown = "; ".join(text for text, _ in failures[:3])
        shown += f"; and {len(failures) - 3} more" if len(failures) > 3 else ""
        return report(PROG, f"{args.grasps}: no object could be loaded, nothing was simulated: {shown}")
    for text, n in failures:
        print(f"{PROG}: warning: {text}; its {n} grasp(s) count as failed", file=sys.stderr, flush=True)
    for text in object_warnings(metrics):
        print(f"{PROG}: warning: {text}", file=sys.stderr, flush=True)
    try:
        write_json(metrics, out)
    except OSError as exc:
        return report(PROG, f"--out {args.out}: cannot write the metrics: {exc.strerror or exc}")
    # The metrics file is written: a reader that stops early (`| head`) loses nothing.
    return print_lines([
        *iter_rows(metrics), *_engine_lines(metrics),
        f"{metrics['n']} grasps in {metrics['seconds']:.1f} s ({metrics['grasps_per_second']:.1f} grasps/s, "
        f"{metrics['workers']} workers); metrics written to {args.out}"])


def _engine_lines(metrics: dict) -> list[str]:
    """The engine(s), the strict valid rate, and with two engines their agreement."""
    from effgrasp.sim.agreement import iter_agreement_rows
    from effgrasp.sim.report import engine_rows, engines_of

    names = engines_of(metrics)
    lines = [f"engine: {metrics.get('engine', 'pybullet')}; valid (Suc.6 and Pen < {metrics['valid_pen_mm']:g} mm): "
             f"{metrics['valid']:.1f} %" + (f" ({names[0]}'s, as the table above)" if len(names) > 1 else "")]
    lines += engine_rows(metrics)
    if len(names) > 1:
        lines += iter_agreement_rows(metrics["agreement"], tuple(metrics["agreement"]["engines"]))
    return lines


if __name__ == "__main__":
    sys.exit(main())
