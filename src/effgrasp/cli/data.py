"""`effgrasp-data`: build, inspect and export grasp datasets.

    effgrasp-data synth --out data/synthetic [--objects 300 --grasps-per-object 40 --workers 2 --seed 0]
    effgrasp-data synth --out /tmp/mini --preset mini        # a tiny dataset for tests (< 2 min)
    effgrasp-data inspect data/synthetic
    effgrasp-data export data/synthetic --split test --limit 64 --out gt.pt   # then effgrasp-eval gt.pt
    effgrasp-data export /data/DexGraspNet --dataset dexgraspnet --split test --out gt.pt
    effgrasp-data mesh can.obj --scale 0.001 --out can_repaired.obj   # what will be done to a mesh
    effgrasp-data verify data/synthetic --engine both [--apply]        # re-simulate under today's protocol
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

import torch

from ..io.grasps import HAND_CONVENTIONS
from .errors import USER_ERRORS, OneLineArgumentParser, UserError, check_output, report

__all__ = ["main", "build_parser", "inspect_dataset", "export_dataset"]

DATASETS = {
    "synthetic": "data_modules.synthetic.SyntheticDataModule",
    "dexgraspnet": "data_modules.dexgraspnet.DexGraspNetDataModule",
    "unidexgrasp": "data_modules.unidexgrasp.UniDexGraspDataModule",
    "realdex": "data_modules.realdex.RealDexDataModule",
    "dexgrab": "data_modules.dexgrab.DexGRABDataModule",
    "multidex": "data_modules.multidex.MultiDexDataModule",
}


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog="effgrasp-data", description="Build, inspect and export grasp datasets.")
    sub = parser.add_subparsers(dest="command", required=True)
    synth = sub.add_parser("synth", help="build (or resume) the synthetic dataset")
    synth.add_argument("--out", required=True, help="dataset folder (resumes an interrupted build there)")
    synth.add_argument("--preset", choices=("full", "mini"), default="full",
                       help="full: the 300 objects of the shipped dataset (a long build, resumable); mini: 4 objects (~30 s) "
                            "(default full)")
    for name, kind in (("objects", int), ("grasps-per-object", int), ("eval-grasps-per-object", int),
                       ("workers", int), ("seed", int), ("steps", int), ("batch", int), ("max-attempts", int)):
        synth.add_argument(f"--{name}", type=kind, default=None, help="override the preset's value")
    synth.add_argument("--require", choices=("suc6", "suc1"), default=None,
                       help="the simulated verdict a grasp needs to be kept (default: the preset's)")
    synth.add_argument("--no-progress", action="store_true", help="no progress bar")
    synth.add_argument("--assemble-only", action="store_true",
                       help="write the dataset files from the shards built so far (a partial build), build nothing")
    inspect = sub.add_parser("inspect", help="counts, splits, yield and a per-family table")
    inspect.add_argument("dir")
    inspect.add_argument("--dataset", choices=sorted(DATASETS), default="synthetic")
    verify = sub.add_parser("verify", help="re-simulate every grasp of a synthetic dataset under today's protocol "
                                           "(resumable); --apply keeps what is still valid")
    verify.add_argument("dir")
    verify.add_argument("--engine", choices=("pybullet", "mujoco", "both"), default="both",
                        help="simulator(s) that re-judge every grasp (default both)")
    verify.add_argument("--workers", type=int, default=2, help="simulation processes (default 2)")
    verify.add_argument("--chunk", type=int, default=480, help="grasps per resumable chunk")
    verify.add_argument("--work-dir", default=None, help="chunk results (default logs/reverify/<dir name>)")
    verify.add_argument("--apply", action="store_true",
                        help="rewrite the grasp file and manifest, keeping the grasps valid in every engine")
    verify.add_argument("--keep-engines", default=None,
                        help="with --apply: comma-separated engines whose verdict decides (default: all run); "
                             "an engine not run now decides by the verdicts an earlier re-verification stored")
    verify.add_argument("--json", default=None, help="also write the report here")
    verify.add_argument("--no-progress", action="store_true", help="no progress bar")
    mesh = sub.add_parser("mesh", help="check a mesh before use: extents, closed or not, the repair, volume, "
                                       "proxy-to-source distance")
    mesh.add_argument("mesh", help="mesh file (.obj, .stl, .ply, .glb, .gltf, .off)")
    mesh.add_argument("--scale", type=float, default=1.0, help="multiplies the file's vertices (to metres)")
    mesh.add_argument("--out", default=None,
                      help="also write the watertight proxy here: .obj, .stl, .ply, .glb or .off (e.g. repaired.obj)")
    mesh.add_argument("--size-check", choices=("warn", "error", "off"), default="warn",
                      help="largest extent outside 1-50 cm: warn (default), error or off")
    mesh.add_argument("--json", default=None, help="also write the report as JSON here")
    export = sub.add_parser("export", help="write a split's grasps as a grasp file (for effgrasp-eval / rerun)")
    export.add_argument("dir")
    export.add_argument("--dataset", choices=sorted(DATASETS), default="synthetic")
    export.add_argument("--split", choices=("train", "val", "test"), default="test")
    export.add_argument("--limit", type=int, default=None, help="at most this many grasps (per object entry, i.e. object and scale, with --per-object)")
    export.add_argument("--per-object", action="store_true",
                        help="apply --limit per object entry (an object at several scales has one per scale)")
    export.add_argument("--hand-convention", choices=HAND_CONVENTIONS, default=None,
                        help="whose hand the states pose (default: the dataset's; gymnasium_mjcf for files in a DGA "
                             "layout made on the simulated hand, which effgrasp-eval can then judge)")
    export.add_argument("--out", required=True)
    return parser


def _module(dataset: str, root: str, **kwargs):
    import importlib

    mod, _, cls = DATASETS[dataset].rpartition(".")
    return getattr(importlib.import_module(mod), cls)(root=root, **{k: v for k, v in kwargs.items() if v is not None})


def inspect_dataset(root: str, dataset: str = "synthetic") -> dict:
    """Counts per split, yield and per-family figures (those of the manifest if present)."""
    dm = _module(dataset, root)
    info = dm.describe()
    manifest_path = Path(root) / "manifest.json"
    if manifest_path.is_file():
        manifest = json.loads(manifest_path.read_text())
        info["yield"] = manifest.get("yield")
        info["per_family"] = manifest.get("per_family")
        info["built_by"] = manifest.get("command")
        info["code_version"] = manifest.get("code_version")
        info["objects_below_target"] = manifest.get("objects_below_target")
        config = manifest.get("config") or {}
        if "grasps_per_object" in config and "eval_grasps_per_object" in config:
            info["targets"] = {"train": config["grasps_per_object"], "eval": config["eval_grasps_per_object"]}
    return info


def export_dataset(root: str, out: str, dataset: str = "synthetic", split: str = "test", limit: int | None = None,
                   per_object: bool = False, hand_convention: str | None = None) -> Path:
    """Write a split's grasps as an `effgrasp.grasps/1` file (de-normalised, canonical frame),
    labelled with the hand the dataset's states pose (`hand_record`)."""
    from effgrasp.io.grasps import hand_record, save_grasps

    dm = _module(dataset, root, hand_convention=hand_convention)
    dm.setup()
    # One entry per object and scale: a DexGraspNet object's grasps at 0.06 and at 0.12
    # hold on two different meshes.
    entries, entry_of = dm.objects_of_grasps(split)
    ds = dm.datasets[split]
    chosen, index, counts = [], [], {}
    for gi, e in zip(ds.indices.tolist(), entry_of.tolist()):
        counts[e] = counts.get(e, 0) + 1
        if limit is not None and (counts[e] if per_object else len(chosen) + 1) > limit:
            continue
        chosen.append(gi)
        index.append(e)
    if not chosen:
        raise ValueError(f"{root}: split {split!r} has no grasps")
    states = dm.records.states[chosen]
    objects = [dict(name=e.name, mesh_path=e.mesh_path, scale=e.scale, **({"recipe": e.recipe} if e.recipe else {}))
               for e in entries]
    used = sorted(set(index))
    remap = {old: new for new, old in enumerate(used)}
    object_index = torch.tensor([remap[i] for i in index])
    return save_grasps(out, states, object_index, [objects[i] for i in used], hand=hand_record(None, dm.hand_convention),
                       source=str(root), dataset=dataset, split=split, ground_truth=True)


def _print_inspect(info: dict) -> None:
    print(f"dataset {info['name']} at {info['root']} (state dim {info['state_dim']}, bounds {info['bounds']})")
    # `objects` counts those with grasps; `listed` those on the split list (DexGRAB's and
    # MultiDex's fixed lists name objects a release may not have grasps for).
    print(f"  {'split':<8}{'objects':>8}{'grasps':>9}{'listed':>8}")
    for split, row in info["splits"].items():
        print(f"  {split:<8}{row['objects']:>8}{row['grasps']:>9}{row.get('listed', row['objects']):>8}")
    if info.get("yield"):
        y = info["yield"]
        print(f"  yield: {y['verified']} verified of {y['optimised']} optimised "
              f"({100 * y['verified_per_optimised']:.1f} %), {y['geometric_accepted']} passed the geometric filter")
    if info.get("per_family"):
        print(f"  {'family':<12}{'objects':>8}{'verified':>10}{'yield %':>9}")
        for fam, row in sorted(info["per_family"].items()):
            print(f"  {fam:<12}{row['objects']:>8}{row['verified']:>10}{100 * row['verified'] / max(1, row['optimised']):>9.1f}")
    if info.get("objects_below_target"):
        targets = info.get("targets")
        print(f"  below target: {len(info['objects_below_target'])} objects hold fewer grasps than the build's target"
              + (f" ({targets['train']} train, {targets['eval']} val/test)" if targets else ""))


def _check_mesh_outputs(args: argparse.Namespace, check_proxy_path) -> None:
    """`effgrasp-data mesh`: refuse, before the repair, an --out or --json that would
    destroy a file (the source mesh, the other output) or that cannot be written.

    Raises:
        UserError: a directory, the source mesh, or --json and --out the same file.
        InputError: an --out suffix that no mesh exporter writes.
    """
    if args.out is not None:
        check_output(args.out, "--out ", [args.mesh])
        check_proxy_path(args.out, "--out ")
    if args.json is not None:
        if args.out is not None and Path(args.json).resolve() == Path(args.out).resolve():
            raise UserError(f"--json {args.json}: is also --out; give the report and the proxy a file each")
        check_output(args.json, "--json ", [args.mesh])


def _dataset_outputs(args: argparse.Namespace) -> None:
    """`export --out` and `verify --json`, refused before any work where a write would
    destroy something: a directory, or any file of the dataset they read (its grasp file,
    its split file, a shard)."""
    root = Path(args.dir)
    inputs = [p for p in root.rglob("*") if p.is_file()] if root.is_dir() else []
    if args.command == "export":
        check_output(args.out, "--out ", inputs)
        if Path(args.out).suffix.lower() == ".json":
            raise UserError(f"--out {args.out}: a grasp file is a torch file, not JSON; use e.g. "
                            f"--out {Path(args.out).with_suffix('.pt')}")
        if args.limit is not None and args.limit < 1:
            raise UserError(f"--limit must be >= 1, got {args.limit}")
    elif args.command == "verify" and args.json is not None:
        check_output(args.json, "--json ", inputs)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command in ("export", "verify"):
            _dataset_outputs(args)
        if args.command == "synth":
            from effgrasp.synth.build import PRESETS, build_dataset

            overrides = {k: v for k, v in {
                "objects": args.objects, "grasps_per_object": args.grasps_per_object,
                "eval_grasps_per_object": args.eval_grasps_per_object, "workers": args.workers, "seed": args.seed,
                "steps": args.steps, "batch": args.batch, "max_attempts": args.max_attempts,
                "require": args.require}.items() if v is not None}
            config = dataclasses.replace(PRESETS[args.preset], **overrides)
            command = "effgrasp-data " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
            if args.assemble_only:
                from effgrasp.synth.assemble import assemble

                manifest = assemble(Path(args.out), config, command=command)
            else:
                manifest = build_dataset(args.out, config, progress=not args.no_progress, command=command)
            print(json.dumps({k: manifest[k] for k in ("counts", "yield", "build_seconds_this_run")}, indent=1))
        elif args.command == "inspect":
            _print_inspect(inspect_dataset(args.dir, args.dataset))
        elif args.command == "verify":
            from effgrasp.synth.reverify import apply_reverification, reverify

            verified = reverify(args.dir, engine=args.engine, workers=args.workers, chunk=args.chunk,
                                work_dir=args.work_dir, progress=not args.no_progress)
            if args.apply:
                keep = args.keep_engines.split(",") if args.keep_engines else None
                verified["manifest_reverified"] = apply_reverification(args.dir, verified, keep)["reverified"]
            if args.json:
                from effgrasp.sim import write_json

                write_json(verified, args.json)
            print(json.dumps({k: v for k, v in verified.items() if k != "protocol"}, indent=1))
        elif args.command == "mesh":
            from effgrasp.objects.check import check_mesh, check_proxy_path, format_check

            _check_mesh_outputs(args, check_proxy_path)
            info = check_mesh(args.mesh, scale=args.scale, out=args.out, size_check=args.size_check)
            print("\n".join(format_check(info)))
            if args.json:
                from effgrasp.sim import write_json

                write_json(info, args.json)
        else:
            path = export_dataset(args.dir, args.out, args.dataset, args.split, args.limit, args.per_object,
                                  args.hand_convention)
            print(f"wrote {path}")
    except (*USER_ERRORS, ValueError) as exc:  # InputError (bad files, settings) included
        return report("effgrasp-data", exc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
