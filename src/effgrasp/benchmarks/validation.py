"""The evaluator's validation set: known-good and known-bad grasps, judged by both engines.

Not only the project's own probes (`effgrasp.sim.probes`): the set is built from the
embedded dataset's test grasps (verified once, so known-good) and from those grasps
spoiled in ways that must not hold:

=============  ==========================================================  ========
kind           what                                                        expected
=============  ==========================================================  ========
dataset        a test-split grasp of the embedded dataset                  holds
away_1cm       the same grasp moved 1 cm back along the palm normal        either
away_2cm       ... 2 cm                                                    either
away_5cm       ... 5 cm                                                    fails
open_30        fingers opened 30 % of the way to flat                      either
open_60        fingers opened 60 % of the way to flat                      fails
(probe kinds)  `effgrasp.sim.probes.PROBE_KINDS` on procedural objects     as there
=============  ==========================================================  ========

"Moved back along the palm normal": the palm faces the hand root's -y, so the hand moves
along +R[:, 1] (state[6:9]), away from the object. "Opened": the 22 finger joints (not the
wrist) interpolated toward the flat hand, q + f (q_open - q).

    python -m effgrasp.benchmarks.validation --out docs/results/validation.json [--per-object 2]

(the grasp file it builds goes to logs/validation/, and is reused when it is there).

writes the per-kind pass rates of each engine, the per-kind and overall Suc.6 agreement
(%, Cohen's kappa, 2x2 counts) and the time, and prints the Markdown table that
docs/sim_validation.md shows.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["SPOILED_KINDS", "build_validation_file", "markdown", "run_validation"]

#: Spoiled variants of dataset grasps: kind -> (move back along the palm normal m, opening fraction).
SPOILED_KINDS: dict[str, tuple[float, float]] = {
    "away_1cm": (0.01, 0.0),
    "away_2cm": (0.02, 0.0),
    "away_5cm": (0.05, 0.0),
    "open_30": (0.0, 0.3),
    "open_60": (0.0, 0.6),
}
# Moved back 1-2 cm, curled fingers can still hook around the object and cage it (the
# fingertips then press into its far side: Pen rises); 5 cm back, nothing reaches it.
EXPECTED: dict[str, bool | None] = {"dataset": True, "away_1cm": None, "away_2cm": None, "away_5cm": False,
                                    "open_30": None, "open_60": False}


def _spoil(states: np.ndarray, back_m: float, open_fraction: float) -> np.ndarray:
    """(N, 33) states moved back along the palm normal and/or with the fingers opened."""
    out = states.copy()
    if back_m:
        normal = out[:, 6:9] / np.linalg.norm(out[:, 6:9], axis=1, keepdims=True)
        out[:, :3] += back_m * normal
    if open_fraction:
        q = out[:, 9:]
        fingers = np.arange(2, 24)  # every joint but the wrist's two; flat is q = 0
        q[:, fingers] += open_fraction * (0.0 - q[:, fingers])
    return out


def build_validation_file(out: str | Path, dataset_root: str | Path = "data/synthetic", split: str = "test",
                          per_object: int = 2, with_probes: bool = True) -> tuple[Path, list[str]]:
    """Write the validation set as one grasp file with `meta.kinds`.

    Args:
        out: grasp file to write.
        dataset_root: the embedded dataset (or another synthetic-layout dataset).
        split: its split whose grasps are used.
        per_object: dataset grasps per object (each also spoiled in every way).
        with_probes: append the probe grasps (`effgrasp.benchmarks.sim_grasps.probe_file`).

    Returns:
        (path, kinds), kinds in file order.
    """
    import torch

    from effgrasp.benchmarks.sim_grasps import merged_grasps, probe_file
    from effgrasp.cli.data import export_dataset
    from effgrasp.io import load_grasps, save_grasps

    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp:
        gt = load_grasps(export_dataset(str(dataset_root), str(Path(tmp) / "gt.pt"), split=split, limit=per_object,
                                        per_object=True))
        base = gt["states"].numpy().astype(np.float64)
        states, index, kinds = [base], [gt["object_index"].numpy()], ["dataset"] * len(base)
        for kind, (back, opening) in SPOILED_KINDS.items():
            states.append(_spoil(base, back, opening))
            index.append(gt["object_index"].numpy())
            kinds += [kind] * len(base)
        path = save_grasps(Path(tmp) / "spoiled.pt", torch.as_tensor(np.concatenate(states), dtype=torch.float32),
                           torch.as_tensor(np.concatenate(index)), gt["objects"], kinds=kinds)
        files = [path]
        if with_probes:
            files.append(probe_file(Path(tmp) / "probes.pt")[0])
        merged = merged_grasps(files)
        final = save_grasps(out, merged["states"], merged["object_index"], merged["objects"],
                            kinds=merged["meta"]["kinds"], source=str(dataset_root), split=split)
    return final, list(merged["meta"]["kinds"])


def run_validation(grasps: str | Path, workers: int = 2, engine: str = "both") -> dict:
    """Evaluate the validation file with both engines; per-kind rates and agreement.

    Returns:
        {"engines", "seconds", "grasps_per_second", "n", "kinds": {kind: {n, expected,
        suc6_<engine>, valid_<engine>, pen_mm, agreement, kappa, table}}, "overall":
        the agreement over every grasp, "command"}.
    """
    from effgrasp.io import load_grasps
    from effgrasp.sim import evaluate
    from effgrasp.sim.agreement import compare
    from effgrasp.sim.engines import engine_names
    from effgrasp.sim.probes import PROBE_KINDS

    data = load_grasps(grasps)
    kinds = list(data["meta"]["kinds"])
    names = engine_names(engine)
    start = time.perf_counter()
    metrics = evaluate(data, workers=workers, per_grasp=True, progress=True, engine=engine)
    seconds = time.perf_counter() - start
    rows = metrics["per_grasp"]
    valid_mm = metrics.get("valid_pen_mm", 5.0)
    expected = {**PROBE_KINDS, **EXPECTED}
    out: dict = {"engines": list(names), "n": len(rows), "seconds": seconds, "grasps_per_second": len(rows) / seconds,
                 "workers": metrics["workers"], "valid_pen_mm": valid_mm, "kinds": {}}
    verdicts = {n: np.array([bool(r["engines"][n]["suc6"]) if "engines" in r else bool(r["suc6"]) for r in rows])
                for n in names}
    pen = np.array([np.nan if r["pen_mm"] is None else r["pen_mm"] for r in rows], dtype=np.float64)
    kinds_arr = np.array(kinds)
    for kind in dict.fromkeys(kinds):
        sel = kinds_arr == kind
        row: dict = {"n": int(sel.sum()), "expected": expected.get(kind), "pen_mm": float(np.nanmean(pen[sel]))}
        for n in names:
            row[f"suc6_{n}"] = 100.0 * float(verdicts[n][sel].mean())
            row[f"valid_{n}"] = 100.0 * float((verdicts[n][sel] & (pen[sel] < valid_mm)).mean())
        if len(names) == 2:
            row.update(compare(verdicts[names[0]][sel].tolist(), verdicts[names[1]][sel].tolist(), names=tuple(names)))
        out["kinds"][kind] = row
    if len(names) == 2:
        out["overall"] = compare(verdicts[names[0]].tolist(), verdicts[names[1]].tolist(), names=tuple(names))
    return out


def markdown(result: dict) -> str:
    """The per-kind table of :func:`run_validation`'s result."""
    names = result["engines"]
    head = ["kind", "n", "expected"] + [f"Suc.6 {n} %" for n in names] + [f"valid {n} %" for n in names] + ["Pen mm"]
    if len(names) == 2:
        head += ["agreement %", "kappa"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def fmt(x):
        return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.1f}" if isinstance(x, float) else str(x)

    exp = {True: "holds", False: "fails", None: "either"}
    for kind, r in result["kinds"].items():
        cells = [kind, str(r["n"]), exp[r["expected"]]] + [fmt(r[f"suc6_{n}"]) for n in names]
        cells += [fmt(r[f"valid_{n}"]) for n in names] + [fmt(r["pen_mm"])]
        if len(names) == 2:
            cells += [fmt(r["agreement"]), "-" if r["kappa"] is None else f"{r['kappa']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    if "overall" in result:
        o = result["overall"]
        lines.append(f"\nOverall: {result['n']} grasps, agreement {o['agreement']:.1f} %, kappa "
                     f"{'-' if o['kappa'] is None else format(o['kappa'], '.3f')}, 2x2 {o['confusion']}; "
                     f"{result['seconds']:.0f} s with {result['workers']} workers "
                     f"({result['grasps_per_second']:.1f} grasps/s, both engines per grasp).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m effgrasp.benchmarks.validation", description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="result JSON")
    parser.add_argument("--grasps", default=None, help="an existing validation file (default: build one next to --out)")
    parser.add_argument("--dataset", default="data/synthetic")
    parser.add_argument("--per-object", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--engine", default="both")
    args = parser.parse_args(argv)
    grasps = args.grasps
    if grasps is None:
        grasps = Path("logs") / "validation" / f"{Path(args.out).stem}.grasps.pt"
        if not Path(grasps).is_file():  # resumable: a built set is reused
            build_validation_file(grasps, args.dataset, per_object=args.per_object)
    result = run_validation(grasps, args.workers, args.engine)
    result["command"] = "python -m effgrasp.benchmarks.validation " + " ".join(argv if argv is not None else sys.argv[1:])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
