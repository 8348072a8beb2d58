"""The evaluator's settings sweep of docs/sim_validation.md.

`validate(...)` scores the probe and power grasps (`effgrasp.benchmarks.sim_grasps`)
under each setting of `sweep_settings` (grip torques, angle, contact distance, drive
gain, dt, solver iterations, the old millimetre squeeze); `sweep_markdown` prints the
tables the page shows (`python -m effgrasp.benchmarks.sim validate`).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from .sim_grasps import merged_grasps, power_file, probe_file

__all__ = ["sweep_markdown", "sweep_settings", "validate"]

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
    data = merged_grasps(grasp_files)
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


def sweep_markdown(result: dict) -> str:
    """The Markdown tables of docs/sim_validation.md from a `validate` result."""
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
