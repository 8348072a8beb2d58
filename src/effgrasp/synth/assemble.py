"""Assembly of a synthetic dataset folder: the shards (`build.build_object`'s output, one
per object) joined into the DGA-layout grasp file, the split file and the manifest.

Assembly runs at the end of every `build_dataset` and alone with
``effgrasp-data synth --assemble-only``. A dataset re-verified with ``verify --apply``
keeps that filter across re-assembly (`_reapply_reverification`).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import torch

from ..atomic import atomic_write_bytes
from ..io.dga import write_dga_grasps, write_split_json
from .build import GRASP_FILE, BuildConfig, _code_version, _shard_path, check_resume, objects_below_target

__all__ = ["assemble"]


_GEOMETRY_FIELDS = ("rotations", "joint_positions", "translations", "object_name", "scale")


def _reapply_reverification(out: Path, prior: dict, recipes: dict, shards: dict[str, dict]) -> tuple[dict, list[str]]:
    """The grasps of a re-verified dataset (``verify --apply``) that assembly keeps.

    For each object the recorded re-verification covered (``reverified.objects_verified``;
    older manifests: every object when the build was complete, else those in the grasp
    file), a shard grasp is kept only if the current grasp file still holds it (same
    object, state within 1e-4), with that file's metadata (its ``reverified`` verdicts).
    Objects built after it keep their build verdicts; their names are returned.

    Returns:
        ({name: [(shard row, metadata or None)]}, names of objects not re-verified).

    Raises:
        ValueError: the grasp file is missing, or holds a grasp no shard has (the shards
            changed since the re-verification).
    """
    from ..io.dga import read_dga_grasps

    grasp_path = out / GRASP_FILE
    if not grasp_path.is_file():
        raise ValueError(f"{out / 'manifest.json'}: records a re-verification (verify --apply) but {grasp_path} is "
                         f"missing, so it cannot be re-applied; restore the file or build into another --out")
    reverified = prior["reverified"]
    records = read_dga_grasps(grasp_path)
    metadata = torch.load(grasp_path, map_location="cpu", weights_only=False)["metadata"]
    in_file: dict[str, list[int]] = {}
    for i, name in enumerate(records.object_names):
        in_file.setdefault(name, []).append(i)
    covered = reverified.get("objects_verified")
    if covered is None:
        covered = recipes if prior.get("complete") else in_file
    covered = set(covered)
    chosen: dict[str, list] = {}
    not_reverified = []
    for name, shard in shards.items():
        if name not in covered:
            chosen[name] = [(k, None) for k in range(len(shard["states"]))]
            if len(shard["states"]):
                not_reverified.append(name)
            continue
        rows = in_file.get(name, [])
        used: set[int] = set()
        chosen[name] = []
        for k, state in enumerate(shard["states"]):
            for i in rows:
                if i not in used and float((records.states[i] - state).abs().max()) < 1e-4:
                    used.add(i)
                    chosen[name].append((k, {f: v for f, v in metadata[i].items() if f not in _GEOMETRY_FIELDS}))
                    break
        if len(used) != len(rows):
            raise ValueError(f"{grasp_path}: {len(rows) - len(used)} grasps of {name} are in no shard "
                             f"({_shard_path(out, name)} changed since verify --apply); refusing to re-assemble "
                             f"over the re-verified file")
    for name in in_file:
        if name not in shards:
            raise ValueError(f"{grasp_path}: holds grasps of {name}, which has no shard; refusing to re-assemble "
                             f"over the re-verified file")
    return chosen, sorted(not_reverified)


def assemble(out: Path, config: BuildConfig, build_seconds: float = 0.0, command: str | None = None) -> dict:
    """Join the shards into the DGA-layout grasp file, the split file and the manifest.

    A dataset re-verified with ``verify --apply`` stays re-verified: its recorded filter is
    re-applied (`_reapply_reverification`), so re-running ``synth`` or ``--assemble-only``
    never brings dropped grasps back; objects built after the re-verification are listed
    in the manifest's ``reverified.objects_not_reverified`` (run ``verify --apply`` again).

    Raises:
        ValueError: `config` differs from the settings the build was made with
            (`check_resume`), or a re-verification cannot be re-applied.
    """
    out = Path(out)
    check_resume(out, config)
    recipes = json.loads((out / "objects.json").read_text())
    manifest_path = out / "manifest.json"
    prior = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    shards = {}
    for name in recipes:
        if _shard_path(out, name).is_file():  # else not built yet: a partial build assembles what it has
            shards[name] = torch.load(_shard_path(out, name), map_location="cpu", weights_only=False)
    stats = {name: shard["stats"] for name, shard in shards.items()}
    not_reverified: list[str] = []
    if isinstance(prior.get("reverified"), dict):
        chosen, not_reverified = _reapply_reverification(out, prior, recipes, shards)
    else:
        chosen = {name: [(k, None) for k in range(len(shard["states"]))] for name, shard in shards.items()}
    states, names, extras = [], [], []
    for name, shard in shards.items():
        for k, meta in chosen[name]:
            states.append(shard["states"][k])
            names.append(name)
            extras.append(meta if meta is not None else shard["sim"][k])
    kept = {name: len(chosen[name]) for name in shards}
    splits = {s: [n for n, r in recipes.items() if r["split"] == s and n in stats] for s in ("train", "val", "test")}
    all_states = torch.stack(states) if states else torch.zeros(0, 33)
    from ..hand.description import _cached_gymnasium_description

    hand = _cached_gymnasium_description().record()
    write_dga_grasps(out / GRASP_FILE, all_states, names, 1.0,
                     info={"dataset": "effgrasp-synthetic", "hand": hand, "frame": "canonical object frame"},
                     extra_fields=extras)
    write_split_json(out / "grasp.json", splits)
    optimised = sum(s["optimised"] for s in stats.values())
    verified = len(names)
    per_family: dict[str, dict] = {}
    for name, s in stats.items():
        fam = per_family.setdefault(recipes[name]["family"], {"objects": 0, "verified": 0, "optimised": 0})
        fam["objects"] += 1
        fam["verified"] += kept[name]
        fam["optimised"] += s["optimised"]
    # from the grasps kept: a re-applied verify --apply leaves objects short of their target
    short = objects_below_target(stats, kept, recipes, config)
    manifest = {
        "format": "effgrasp.synthetic/1",
        "complete": len(stats) == len(recipes),
        "objects_built": len(stats),
        "objects_planned": len(recipes),
        "command": command or " ".join(sys.argv),
        "config": asdict(config),
        "code_version": _code_version(),
        "hand": hand,
        "counts": {"objects": len(stats), **{s: len(v) for s, v in splits.items()}, "grasps": len(names),
                   "grasps_per_split": {s: sum(kept[n] for n in v) for s, v in splits.items()}},
        "yield": {"optimised": optimised, "verified": verified, "verified_per_optimised": verified / max(1, optimised),
                  "geometric_accepted": sum(s["geometric_accepted"] for s in stats.values()),
                  "simulated": sum(s["simulated"] for s in stats.values())},
        "per_family": per_family,
        "objects_below_target": short,
        "build_seconds_this_run": build_seconds,
        "object_seconds_total": sum(s["seconds"] for s in stats.values()),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if isinstance(prior.get("reverified"), dict):
        manifest["reverified"] = {k: v for k, v in prior["reverified"].items() if k != "objects_not_reverified"}
        if not_reverified:
            manifest["reverified"]["objects_not_reverified"] = not_reverified
    atomic_write_bytes(out / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())
    return manifest
