"""`effgrasp-study`: the paper's experiments, one resumable command each.

    effgrasp-study main                 # DDPM / DDPM + gradient / flow / flow + gradient / flow + EFF
    effgrasp-study nfe                  # Suc.6 and Pen against NFE (and time)
    effgrasp-study ablation             # energy terms, paper Table 3 lines a-f
    effgrasp-study sensitivity          # s, tau, weights, K, sigma_local
    effgrasp-study report               # Markdown tables + PNG figures under docs/results/
    effgrasp-study main --dry-run       # what would run

A finished cell is never recomputed (its record `cell.json` is written last); rerun the
same command after an interruption. Different --objects / --grasps / --nfe / --seed make
different cells.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import USER_ERRORS, OneLineArgumentParser, UserError, check_output_dir, fail

__all__ = ["main"]


def _parser() -> OneLineArgumentParser:
    from ..study.cells import STUDIES, StudyOptions

    d = StudyOptions()
    p = OneLineArgumentParser(prog="effgrasp-study", description=__doc__.splitlines()[0])
    p.add_argument("study", choices=[*STUDIES, "report", "list"], help="a study, report, or list (its cells)")
    p.add_argument("--objects", type=int, default=d.objects, help=f"objects of the split (default {d.objects})")
    p.add_argument("--grasps", type=int, default=d.grasps, help=f"grasps per object (default {d.grasps})")
    p.add_argument("--nfe", type=int, default=d.nfe, help=f"steps where a cell does not set them (default {d.nfe})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"sampling seed (default {d.seed})")
    p.add_argument("--split", default=d.split, choices=("train", "val", "test"),
                   help=f"synthetic split whose objects are sampled (default {d.split})")
    p.add_argument("--engine", default=d.engine, choices=["pybullet", "mujoco", "both"],
                   help=f"simulator(s) of the verdicts (default {d.engine})")
    p.add_argument("--workers", type=int, default=None, help="simulation processes (default: all cores)")
    p.add_argument("--flow-ckpt", default=d.flow_ckpt, help=f"flow-matching checkpoint (default {d.flow_ckpt})")
    p.add_argument("--ddpm-ckpt", default=d.ddpm_ckpt, help=f"DDPM checkpoint (default {d.ddpm_ckpt})")
    p.add_argument("--heldout-ckpt", default=d.heldout_ckpt,
                   help="flow model trained without the held-out families (experiment=synthetic_small_heldout)")
    p.add_argument("--only", default=None, help="comma-separated cell names to run")
    p.add_argument("--logs", default="logs/studies", help="where the cells' files go (default logs/studies)")
    p.add_argument("--results", default="docs/results", help="tables and figures (default docs/results)")
    p.add_argument("--replace-results", action="store_true",
                   help="let a run replace a --results table made with other settings (refused by default)")
    p.add_argument("--dry-run", action="store_true", help="print the cells that would run")
    return p


def _report(results: Path) -> None:
    from ..study.report import update_results_md, write_reports

    if not results.is_dir():
        raise UserError(f"--results {results}: no such folder (the tables of a study run are written there)")
    if not any(results.glob("*_cells.json")):
        raise UserError(f"--results {results}: no <study>_cells.json there; run a study into it first")
    written = write_reports(results)
    for path in written:
        print(path)
    pages = [p for p in written if p.suffix == ".md"]
    gather = results.parent / "RESULTS.md"
    # Only a `results` folder beside an existing RESULTS.md (docs/results by default)
    # feeds it: a side folder (--results docs/results/check, or docs/smoke beside
    # docs/RESULTS.md) must neither create a stray RESULTS.md nor rewrite the real one.
    if pages and gather.is_file() and results.name == "results":
        print(update_results_md(gather, pages))
    elif pages:
        print(f"[effgrasp-study] {gather} does not exist: tables written under {results} only")




def _check_folders(logs: Path, results: Path) -> None:
    """Refuse, before any cell runs (hours at full size), folders the run cannot write
    (`check_output_dir`: a file, below a file, unwritable), and logs inside the results folder (docs/results by default,
    which is committed)."""
    for option, path in (("--logs ", logs), ("--results ", results)):
        check_output_dir(path, option)
    if logs.resolve().is_relative_to(results.resolve()):
        raise UserError(f"--logs {logs} is inside --results {results}: the cells' grasp files would go into the "
                        f"tables' folder; give --logs a folder of its own (default logs/studies)")


def _check_results_folder(study: str, options, results: Path, replace: bool) -> None:
    """Refuse, before any cell runs, to replace a results folder's table of `study` that
    was made with other settings (a smoke run over the published docs/results tables).

    Raises:
        UserError: the folder's table has other settings and `replace` is off.
    """
    import dataclasses
    import json

    table = results / f"{study}_cells.json"
    if replace or not table.is_file():
        return
    try:
        recorded = json.loads(table.read_text())[0]["options"]
    except (ValueError, LookupError, TypeError):
        return  # not a table this tool wrote: run_study rewrites it as before
    mine = dataclasses.asdict(options)
    from ..study.runner import TABLE_SETTINGS

    differ = [k for k in TABLE_SETTINGS if k in recorded and recorded[k] != mine[k]]
    if differ:
        theirs = ", ".join(f"{k}={recorded[k]}" for k in differ)
        ours = ", ".join(f"{k}={mine[k]}" for k in differ)
        raise UserError(f"{table} is the {study} table of other settings ({theirs}; this run: {ours}); "
                        f"pass --results DIR to write this run's table elsewhere, or --replace-results to "
                        f"replace it")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from ..errors import ConfigError
    from ..study import StudyOptions, cells_of, run_study

    try:
        for name in ("objects", "grasps", "nfe"):
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name} must be >= 1, got {getattr(args, name)}")
        if args.study == "report":
            _report(Path(args.results))
            return 0
        if args.study == "list":
            from ..study.cells import STUDIES

            for study in STUDIES:
                for cell in cells_of(study):
                    print(f"{study:12s} {cell.name:22s} {cell.model:5s} {' '.join(cell.overrides)}")
            return 0
        options = StudyOptions(split=args.split, objects=args.objects, grasps=args.grasps, nfe=args.nfe,
                               seed=args.seed, engine=args.engine, workers=args.workers, flow_ckpt=args.flow_ckpt,
                               ddpm_ckpt=args.ddpm_ckpt, heldout_ckpt=args.heldout_ckpt)
        only = None
        if args.only is not None:
            only = [c.strip() for c in args.only.split(",")]
            if not all(only):  # "" or "flow," would run every cell, or look for a cell named ""
                raise ConfigError(f"--only {args.only!r}: expected comma-separated cell names (effgrasp-study list)")
        if not args.dry_run:
            _check_folders(Path(args.logs), Path(args.results))
            _check_results_folder(args.study, options, Path(args.results), args.replace_results)
        run_study(args.study, options, Path(args.logs), Path(args.results), only=only, dry_run=args.dry_run)
        if not args.dry_run:
            _report(Path(args.results))
    except USER_ERRORS as exc:
        fail("effgrasp-study", exc)
    except KeyboardInterrupt:
        # A cell's record is written last, so an interrupted cell is simply not finished.
        print("\neffgrasp-study: interrupted; finished cells are kept, and the same command resumes",
              file=sys.stderr, flush=True)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
