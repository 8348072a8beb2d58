"""Build the embedded synthetic grasp dataset: procedural objects, optimised grasps,
verified in pybullet, stored in DGA's layout.

Layout of a dataset folder (`data/synthetic/` ships with the project):
- `objects.json`: `{name: {"family", "seed", "scale", "split"}}`, the recipes; meshes and
  point clouds are rebuilt from them deterministically (no mesh files are stored);
- `synthetic_shadowhand.pt`: DGA's layout (`info`, `metadata` with `rotations`,
  `joint_positions`, `translations`, `object_name`, `scale`), each entry also holding the
  simulation verdict (`suc6`, `suc1`, `directions`, `displacement_m`, `pen_mm`);
- `grasp.json`: `_train_split`, `_val_split`, `_test_split`, `_all_split`;
- `manifest.json`: how it was built (command, seed, code version, counts, yield, time);
- `shards/{name}.pt`: one finished object each (with the settings that made it), so an
  interrupted build resumes; a resume with other settings is refused (`check_resume`).
  `effgrasp.synth.assemble` joins the shards into the other files.

Building one object: `synthesize` (initialise, optimise, squeeze, geometric filter) in
rounds until `grasps_per_object` grasps pass the simulation (Suc.6 by default) with
penetration under `max_pen_mm`, or `max_attempts` hands were optimised.
"""

from __future__ import annotations

import io
import json
import subprocess
import tempfile
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..atomic import atomic_write_bytes

__all__ = ["GRASP_FILE", "PRESETS", "SHAPING_SETTINGS", "BuildConfig", "build_dataset", "build_object",
           "check_resume", "object_target", "objects_below_target", "plan_objects", "shaping_settings",
           "target_grasps"]

GRASP_FILE = "synthetic_shadowhand.pt"


@dataclass
class BuildConfig:
    """Settings of a synthetic dataset build.

    Attributes:
        objects: number of objects (split train / val / test by `split_fractions`).
        grasps_per_object: verified grasps wanted per training object.
        eval_grasps_per_object: verified grasps wanted per val / test object.
        seed: master seed (object recipes, splits, optimisation).
        steps: optimiser steps per batch.
        batch: hands optimised per round.
        max_attempts: most hands optimised per object before giving up on the target.
        require: "suc6" (all six directions hold) or "suc1".
        max_pen_mm: largest accepted penetration, mm.
        split_fractions: train / val / test fractions of the objects.
        workers: objects built in parallel (processes).
        n_surface_points: hand surface points for the optimiser.
    """

    objects: int = 300
    grasps_per_object: int = 40
    eval_grasps_per_object: int = 16
    seed: int = 0
    steps: int = 300
    batch: int = 64
    max_attempts: int = 512
    require: str = "suc6"
    max_pen_mm: float = 5.0
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    workers: int = 2
    n_surface_points: int = 2048

    def __post_init__(self) -> None:
        """Check every setting before anything is built or written (messages name the
        `effgrasp-data synth` option)."""
        least = {"objects": (3, "one object per split"), "grasps_per_object": (1, ""),
                 "eval_grasps_per_object": (1, ""), "seed": (0, ""), "steps": (0, ""), "batch": (1, ""),
                 "max_attempts": (1, ""), "workers": (1, ""), "n_surface_points": (1, "")}
        for field, (low, why) in least.items():
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{_option(field)} must be an integer >= {low}{f' ({why})' if why else ''}, "
                                 f"got {value!r}")
        if self.require not in ("suc6", "suc1"):
            raise ValueError(f"--require must be 'suc6' or 'suc1', got {self.require!r}")
        if not self.max_pen_mm > 0:
            raise ValueError(f"max_pen_mm must be > 0, got {self.max_pen_mm!r}")
        if (len(self.split_fractions) != 3 or any(not f >= 0 for f in self.split_fractions)
                or abs(sum(self.split_fractions) - 1.0) > 1e-6):
            raise ValueError(f"split_fractions must be 3 fractions >= 0 summing to 1, got {self.split_fractions}")


# The settings that shape the data (all but `workers`): a resumed build must match them.
SHAPING_SETTINGS = ("objects", "grasps_per_object", "eval_grasps_per_object", "seed", "steps", "batch",
                    "max_attempts", "require", "max_pen_mm", "split_fractions", "n_surface_points")
_OPTIONS = {"objects", "grasps_per_object", "eval_grasps_per_object", "seed", "steps", "batch", "max_attempts",
            "require", "workers"}


def _option(field: str) -> str:
    """The `effgrasp-data synth` option of a setting (`--steps`), or the setting's name
    where only a preset sets it (`split_fractions`)."""
    return "--" + field.replace("_", "-") if field in _OPTIONS else field


def shaping_settings(config: BuildConfig) -> dict:
    """The settings of `config` that shape the data, JSON-safe (as the manifest records them)."""
    values = asdict(config)
    return {k: (list(values[k]) if isinstance(values[k], tuple) else values[k]) for k in SHAPING_SETTINGS}


PRESETS = {
    "full": BuildConfig(),
    # Tests and smoke runs: a handful of objects, few grasps, short optimisation.
    "mini": BuildConfig(objects=4, grasps_per_object=3, eval_grasps_per_object=2, steps=200, batch=8,
                        max_attempts=32, split_fractions=(0.5, 0.25, 0.25), workers=1, n_surface_points=1024),
}


def plan_objects(config: BuildConfig) -> dict[str, dict]:
    """The object recipes and their splits, reproducible from the config.

    Families are interleaved (every family in every split), seeds drawn per family.
    """
    from ..objects.shapes import SHAPE_FAMILIES

    rng = np.random.default_rng(config.seed)
    names = []
    per_family: dict[str, int] = {}
    for i in range(config.objects):
        family = SHAPE_FAMILIES[i % len(SHAPE_FAMILIES)]
        k = per_family.get(family, 0)
        per_family[family] = k + 1
        names.append((f"{family}_{k:03d}", family, int(config.seed * 100_003 + k)))
    order = rng.permutation(len(names))
    n_train = max(1, int(round(config.split_fractions[0] * len(names))))
    n_val = max(1, int(round(config.split_fractions[1] * len(names))))
    splits = {}
    for rank, j in enumerate(order):
        splits[j] = "train" if rank < n_train else ("val" if rank < n_train + n_val else "test")
    return {name: {"family": family, "seed": seed, "scale": 1.0, "split": splits[j]}
            for j, (name, family, seed) in enumerate(names)}


def _code_version() -> str:
    from .. import __version__

    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+{rev}" if rev else __version__


def object_target(config: BuildConfig | dict, split: str) -> int:
    """Verified grasps a build aims for per object of `split` (a config or its dict)."""
    values = asdict(config) if isinstance(config, BuildConfig) else config
    return int(values["grasps_per_object"] if split == "train" else values["eval_grasps_per_object"])


def objects_below_target(built, counts, recipes: dict, config: BuildConfig | dict) -> list[str]:
    """The built objects holding fewer grasps than their split's target (sorted): what
    the manifest's ``objects_below_target`` and ``effgrasp-data inspect`` report, from
    the grasps the dataset holds now (after ``verify --apply`` too).

    Args:
        built: names of the objects built (planned objects not reached are not short).
        counts: grasps per object now (a Counter or dict).
        recipes: the plan (``objects.json``), for each object's split.
        config: the build's settings.
    """
    return sorted(n for n in built if n in recipes
                  and counts.get(n, 0) < object_target(config, recipes[n]["split"]))


def build_object(name: str, recipe: dict, config: BuildConfig, progress: bool = False) -> dict:
    """Synthesise and verify the grasps of one object.

    Returns:
        {"name", "states" (M, 33), "sim" (M dicts), "stats": {...}}.
    """
    from ..hand import ShadowHand
    from ..io.grasps import save_grasps
    from ..objects.shapes import make_object
    from ..sim import evaluate
    from .synthesize import synthesize

    start = time.perf_counter()
    target = object_target(config, recipe["split"])
    hand = ShadowHand(n_surface_points=config.n_surface_points)
    obj = make_object(recipe["family"], recipe["seed"])
    # crc32, not hash(): str hashes change between processes.
    gen = torch.Generator().manual_seed(config.seed * 7_919 + recipe["seed"] * 31 + zlib.crc32(name.encode()))
    kept_states, kept_sim = [], []
    attempts = geometric = simulated = 0
    entry = {"name": name, "recipe": {"family": recipe["family"], "seed": recipe["seed"]}, "scale": recipe["scale"]}

    while len(kept_states) < target and attempts < config.max_attempts:
        # Size the round for the shortfall at the ~60 % yield measured (docs/synth.md), so
        # val/test objects with small targets do not optimise a full training batch.
        want = int(np.ceil((target - len(kept_states)) / 0.6)) + 2
        batch = max(1, min(config.batch, want, config.max_attempts - attempts))
        res = synthesize(hand, obj, batch, gen, rounds=1, steps=config.steps, progress=progress)
        attempts += res.attempts
        geometric += int(res.states.shape[0])
        if res.states.shape[0] == 0:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            path = save_grasps(Path(tmp) / "candidates.pt", res.states, torch.zeros(len(res.states), dtype=torch.long),
                               [entry])
            metrics = evaluate(path, workers=1, per_grasp=True, progress=False)
        simulated += len(metrics["per_grasp"])
        for state, row in zip(res.states, metrics["per_grasp"]):
            ok = bool(row.get(config.require)) and (row.get("pen_mm") is not None and row["pen_mm"] < config.max_pen_mm)
            if ok and len(kept_states) < target:
                kept_states.append(state)
                kept_sim.append({k: row.get(k) for k in ("suc6", "suc1", "directions", "displacement_m", "pen_mm")})
    states = torch.stack(kept_states) if kept_states else torch.zeros(0, 33)
    return {"name": name, "states": states, "sim": kept_sim,
            "stats": {"target": target, "verified": len(kept_states), "optimised": attempts,
                      "geometric_accepted": geometric, "simulated": simulated,
                      "seconds": time.perf_counter() - start}}


def _shard_path(out: Path, name: str) -> Path:
    return out / "shards" / f"{name}.pt"


def _build_one(args: tuple[str, dict, dict, str]) -> str:
    name, recipe, config_dict, out = args
    torch.set_num_threads(1)  # one object per process: processes, not threads, use the cores
    config = BuildConfig(**{**config_dict, "split_fractions": tuple(config_dict["split_fractions"])})
    result = build_object(name, recipe, config)
    result["config"] = shaping_settings(config)  # a resumed build is checked against it
    buffer = io.BytesIO()
    torch.save(result, buffer)
    atomic_write_bytes(_shard_path(Path(out), name), buffer.getvalue())
    return name


def _plan_difference(existing: dict, recipes: dict) -> str:
    """What differs between two object plans, in terms of the settings that make them."""
    if set(existing) != set(recipes):
        return f"the objects (--objects: {len(existing)} planned there, {len(recipes)} now)"
    if any(existing[n].get("seed") != recipes[n]["seed"] for n in recipes):
        return "the object seeds (--seed)"
    if any(existing[n].get("split") != recipes[n]["split"] for n in recipes):
        return "the splits (split_fractions, set by --preset; or --seed)"
    return "the object recipes"


def check_resume(out: Path, config: BuildConfig) -> dict:
    """Refuse to resume or re-assemble the build in `out` with settings other than those
    it was made with; returns the object plan of `config`.

    Every setting that shapes the data (`SHAPING_SETTINGS`) is compared with those the
    manifest and each shard record, then the object plan with `objects.json`. `workers`
    may change.

    Raises:
        ValueError: one line naming each differing setting with both values.
    """
    out = Path(out)
    recipes = plan_objects(config)
    now = shaping_settings(config)
    recorded: list[tuple[str, dict]] = []
    manifest_path = out / "manifest.json"
    if manifest_path.is_file():
        recorded.append((str(manifest_path), json.loads(manifest_path.read_text()).get("config") or {}))
    for shard in sorted((out / "shards").glob("*.pt")):
        settings = torch.load(shard, map_location="cpu", weights_only=False).get("config")
        if settings is not None:
            recorded.append((str(shard), settings))
    for where, settings in recorded:
        differ = [k for k in SHAPING_SETTINGS if k in settings and
                  (list(settings[k]) if isinstance(settings[k], (list, tuple)) else settings[k]) != now[k]]
        if differ:
            there = ", ".join(f"{_option(k)} ({settings[k]!r} there, {now[k]!r} now)" for k in differ)
            flags = " ".join(f"{_option(k)} {settings[k]}" for k in differ if k in _OPTIONS)
            same = f" ({flags}{', and its --preset' if len(flags.split()) != 2 * len(differ) else ''})" if flags else \
                " (its --preset)"
            raise ValueError(f"{out}: holds a build made with other settings ({where}): {there}; "
                             f"use another --out, or resume with the settings it was made with{same}")
    plan_path = out / "objects.json"
    if plan_path.is_file():
        existing = json.loads(plan_path.read_text())
        if existing != recipes:
            raise ValueError(f"{plan_path}: this folder holds a build with other settings "
                             f"({_plan_difference(existing, recipes)} differ); use another --out, "
                             f"or resume with the settings it was made with")
    return recipes


def build_dataset(out: str | Path, config: BuildConfig, progress: bool = True, command: str | None = None) -> dict:
    """Build (or resume building) a dataset into `out`; returns the manifest.

    Objects whose shard exists are skipped; each shard is written atomically, so an
    interrupted build continues where it stopped and never leaves half a file.
    """
    from tqdm.auto import tqdm

    out = Path(out)
    recipes = check_resume(out, config)  # before anything is created
    out.mkdir(parents=True, exist_ok=True)
    plan_path = out / "objects.json"
    if not plan_path.is_file():
        atomic_write_bytes(plan_path, (json.dumps(recipes, indent=1) + "\n").encode())
    pending = [n for n in recipes if not _shard_path(out, n).is_file()]
    start = time.perf_counter()
    cfg = asdict(config)
    tasks = [(n, recipes[n], cfg, str(out)) for n in pending]
    bar = tqdm(total=len(recipes), initial=len(recipes) - len(pending), desc="objects", unit="obj", disable=not progress)
    if config.workers <= 1 or len(tasks) <= 1:
        for task in tasks:
            _build_one(task)
            bar.update(1)
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(config.workers) as pool:
            for _ in pool.imap_unordered(_build_one, tasks):
                bar.update(1)
    bar.close()
    from .assemble import assemble

    return assemble(out, config, build_seconds=time.perf_counter() - start, command=command)


def target_grasps(config: BuildConfig) -> int:
    """Grasps a complete build would hold."""
    n_train = max(1, int(round(config.split_fractions[0] * config.objects)))
    return n_train * config.grasps_per_object + (config.objects - n_train) * config.eval_grasps_per_object


