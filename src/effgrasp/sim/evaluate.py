"""`evaluate`: a grasp file in, Suc.6 / Suc.1 / Pen / Div out, over worker processes.

Each worker process holds its own pybullet client with the hand loaded once, and keeps
every object it has seen (ObjectModel + collision shape). Grasps are grouped by object
and cut into chunks; a grasp's result does not depend on which worker ran it or what it
ran before (the object body is created afresh per grasp and the hand fully reset), so
the output is identical for any number of workers. A grasp that throws or blows up is
a failure with an `error` string, never a crash of the run.

`engine` picks the physics engine: "pybullet" (default), "mujoco" (the second,
independent engine, `effgrasp.sim.mujoco_world`) or "both" (each worker runs every grasp
in both; see `effgrasp.sim.engines`). With "both" the top-level `suc6`, `suc1`, `div`,
`valid` and each per-grasp result's usual keys are **pybullet's** (the engine of every
earlier table); MuJoCo's sit beside them (`suc6_mujoco`, ..., per-grasp
`engines["mujoco"]`), with `agreement` on Suc.6. Pen does not depend on the engine.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from effgrasp.errors import ConfigError
from effgrasp.hand_names import GYMNASIUM_HAND
from effgrasp.sim.protocol import SimProtocol
from effgrasp.sim.pybullet_client import import_pybullet

__all__ = ["GraspEvaluator", "default_workers", "evaluate", "iter_rows", "write_json"]

_WORKER: GraspEvaluator | None = None

# What the metrics JSON says, per object, about how its mesh was made watertight.
_REPAIR_KEYS = ("status", "steps", "reason", "source_faces", "faces", "spacing_mm", "hausdorff_mm",
                "exposed_original_to_proxy_mm", "buried_source_fraction", "extent_m", "size_warning")


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class GraspEvaluator:
    """The per-process evaluator: one SimWorld, the hand geometry, cached objects.

    Args:
        protocol: simulation constants.
        seed: seed of the hand and object surface sampling (Pen).
        size_check: "warn", "error" (an implausibly sized object fails its grasps) or "off".
    """

    def __init__(self, protocol: SimProtocol, seed: int = 0, size_check: str = "warn",
                 engine: str = "pybullet", engine_settings: dict | None = None) -> None:
        import torch

        from effgrasp.sim.engines import engine_names, make_world
        from effgrasp.sim.penetration import HandGeometry

        torch.set_num_threads(
            1
        )  # workers are the parallelism; torch threads would fight them
        self.protocol = protocol
        self.seed = int(seed)
        self.size_check = size_check
        self.engine, self.engine_settings = engine, dict(engine_settings or {})
        self.engines = engine_names(engine)
        import_pybullet()  # silently, now: MuJoCo's objects may go through pybullet too (V-HACD)
        self.worlds = {name: make_world(name, protocol, self.engine_settings) for name in self.engines}
        self.world = self.worlds[self.engines[0]]  # the primary engine
        self.geometry = HandGeometry(
            self.world.link_names, protocol.collision, protocol.n_hand_points, seed
        )
        self._objects: dict[str, Any] = {}
        # Objects that failed to load: key -> (message, traceback). Loading is
        # deterministic, so a missing or broken mesh is tried once, not once per grasp.
        self._failed_objects: dict[str, tuple[str, str]] = {}

    def _object(self, entry: dict):
        from effgrasp.io.grasps import load_object
        from effgrasp.objects import default_cache_dir

        key = _object_key(entry)
        if key not in self._objects:
            obj = load_object(
                entry,
                n_points=self.protocol.n_object_points,
                seed=self.seed,
                cache_dir=default_cache_dir(),
                size_check=self.size_check,
            )
            for world in self.worlds.values():
                world.register_object(key, obj.mesh)
            points = obj.points.numpy().astype(np.float64)
            repair = {k: obj.repair.get(k) for k in _REPAIR_KEYS}
            self._objects[key] = (key, points, obj.sdf_numpy, repair)
        return self._objects[key]

    def run(self, entry: dict, state: np.ndarray) -> dict:
        """Test one grasp; never raises (errors go into the result's `error`)."""
        pr = self.protocol
        result: dict[str, Any] = {
            "suc6": False,
            "suc1": False,
            "directions": {d: False for d in pr.directions},
            "displacement_m": {d: None for d in pr.directions},
            "settle_displacement_m": None,
            "pen_mm": float("nan"),
            "error": None,
        }
        from effgrasp.sim.engines import failed_verdict, verdict

        result["engine"] = self.engine
        failure = self._load_failure(entry)
        if failure is not None:
            # The object itself is bad (missing or broken mesh, implausible size under
            # size_check="error"): every engine fails the grasp the same way, so that
            # `engine="both"` reports exactly what each engine alone would.
            result["error"] = result["object_error"] = failure[0]
            result["traceback"] = failure[1]
            result["engines"] = {name: failed_verdict(pr.directions, failure[0]) for name in self.engines}
            for name in self.engines:
                result[f"suc6_{name}"] = False
            return result
        try:
            key, points, sdf, repair = self._object(entry)
            result["object_repair"] = repair

            outcome, verdicts = None, {}
            for name, world in self.worlds.items():
                try:
                    out = world.run_grasp(state, key)
                except Exception as exc:  # noqa: BLE001 - one engine failing on a grasp fails it there only
                    verdicts[name] = failed_verdict(pr.directions, f"{name}: {type(exc).__name__}: {exc}")
                    continue
                verdicts[name] = verdict(out)
                outcome = outcome or out
            result["engines"] = verdicts
            primary = verdicts[self.engines[0]]
            for name, v in verdicts.items():
                result[f"suc6_{name}"] = v["suc6"]
            if outcome is None:  # every engine raised
                result["error"] = primary["error"]
                return result
            pen = self.geometry.penetration(outcome.link_frames, points, sdf)
            result["pen_mm"] = 1000.0 * pen["pen_m"]
            result["hand_in_object_mm"] = 1000.0 * pen["hand_in_object_m"]
            result["object_in_hand_mm"] = 1000.0 * pen["object_in_hand_m"]
            result.update(primary)  # suc6, suc1, directions, displacements, error
        except Exception as exc:  # noqa: BLE001 - a pybullet or Pen failure: this grasp fails, the run goes on
            result["error"] = f"{type(exc).__name__}: {exc}"
            result["traceback"] = traceback.format_exc(limit=3)
            # The grasp failed as a whole (its usual keys say so): the per-engine
            # verdicts must agree, or suc6_<engine> would disagree with suc6.
            result["engines"] = {name: failed_verdict(pr.directions, result["error"]) for name in self.engines}
            for name in self.engines:
                result[f"suc6_{name}"] = False
        return result

    def _load_failure(self, entry: dict) -> tuple[str, str] | None:
        """(message, traceback) when `entry`'s object cannot be loaded, else None (it is then cached)."""
        key = _object_key(entry)
        if key not in self._objects and key not in self._failed_objects:
            try:
                self._object(entry)
            except Exception as exc:  # noqa: BLE001 - a bad object fails its own grasps only
                self._failed_objects[key] = (f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=3))
        return self._failed_objects.get(key)


def _object_key(entry: dict) -> str:
    """The cache key of a grasp file's object entry (its whole content)."""
    return repr(sorted((k, repr(v)) for k, v in entry.items()))


def _init_worker(protocol: dict, seed: int, size_check: str = "warn", engine: str = "pybullet",
                 engine_settings: dict | None = None) -> None:
    global _WORKER
    _WORKER = GraspEvaluator(SimProtocol.from_dict(protocol), seed, size_check, engine, engine_settings)


def _run_chunk(task: tuple[dict, list[int], np.ndarray]) -> list[tuple[int, dict]]:
    entry, indices, states = task
    out = []
    for i, s in zip(indices, states):
        start = time.process_time()
        result = _WORKER.run(entry, s)
        result["_cpu_s"] = (
            time.process_time() - start
        )  # summed into metrics["cpu_seconds"]
        out.append((i, result))
    return out


def _chunks(
    states: np.ndarray, index: np.ndarray, objects: list[dict], chunk: int
) -> list[tuple]:
    tasks = []
    for k in np.unique(index):  # grouped by object: a worker reuses the object it built
        sel = np.flatnonzero(index == k)
        for start in range(0, len(sel), chunk):
            part = sel[start : start + chunk]
            tasks.append((objects[int(k)], part.tolist(), states[part]))
    return tasks


def evaluate(
    grasps: str | os.PathLike[str] | dict,
    workers: int | None = None,
    seed: int = 0,
    protocol: SimProtocol | dict | None = None,
    per_grasp: bool = False,
    progress: bool = True,
    size_check: str = "warn",
    engine: str = "pybullet",
    engine_settings: dict | None = None,
    valid_pen_mm: float | None = None,
) -> dict:
    """Simulate every grasp of a grasp file and compute the metrics.

    Args:
        grasps: a grasp-file path or a dict as returned by `effgrasp.io.load_grasps`.
        workers: worker processes, >= 1 (default: all cores); 1 runs in this process.
        seed: seed of the surface sampling used by Pen (the simulation has no randomness).
        protocol: SimProtocol (or its dict); default DGA's constants.
        per_grasp: include a `per_grasp` list, file order.
        progress: show a tqdm progress bar.
        size_check: objects whose largest extent is outside 1-50 cm: "warn" (logged, and
            in the object's `repair.size_warning`), "error" (their grasps fail with the
            message) or "off".
        engine: "pybullet", "mujoco" or "both" (see the module docstring).
        engine_settings: MuJoCo's own constants (`MujocoSettings` fields) for "mujoco"
            and "both".
        valid_pen_mm: Pen threshold of `valid` (default `metrics.VALID_PEN_MM`, 5 mm).

    Returns:
        JSON-serialisable dict: `suc6`, `suc1`, `valid` (percent), `pen_mm`, `div`
        (rad), `div_objects`, `n`, `errors`, `objects` (per-object rows), `protocol`,
        `engine`, `engines` (each engine's version and settings), `hand`, `seconds`,
        `grasps_per_second`, `cpu_seconds`, and `per_grasp` if asked (each with the
        primary engine's `suc6`, `suc1`, `directions`, ..., and `engines`: every
        engine's verdicts). With several engines also `suc6_<engine>`, ... and
        `agreement` (`effgrasp.sim.engines.add_engine_metrics`). An object that
        cannot be loaded (missing or broken mesh) fails its own grasps only: its row
        has `load_error` (the message; None for objects that loaded), its grasps'
        results `object_error`, and `failed_objects` lists every such object
        (`effgrasp.sim.metrics.aggregate`).

    Raises:
        FileNotFoundError, ValueError: a missing or malformed grasp file (naming the
            file and field), or states of a hand other than the simulated one.
        ConfigError: `workers` < 1.

    Note:
        Workers are started with the "spawn" method (forking a process that has run
        torch's OpenMP threads can deadlock), so a script calling this with
        workers > 1 needs the usual `if __name__ == "__main__":` guard.
    """
    from tqdm.auto import tqdm

    from effgrasp.io.grasps import load_grasps, validate_grasps
    from effgrasp.sim.metrics import aggregate
    from effgrasp.objects.units import check_extent
    from effgrasp.sim.urdf import hand_urdf

    check_extent(0.1, "size_check", mode=size_check)  # an unknown mode fails here, not in every grasp
    from effgrasp.sim.engines import add_engine_metrics, engine_description, engine_names
    from effgrasp.sim.metrics import VALID_PEN_MM

    engines = engine_names(engine)  # an unknown engine fails before any work
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1
    ):
        # Refused, not clamped: 0 or a negative count is a typo, not a request for one.
        raise ConfigError(f"workers must be an integer >= 1 (or None: all cores), got {workers!r}")
    valid_pen_mm = VALID_PEN_MM if valid_pen_mm is None else float(valid_pen_mm)
    engine_settings = dict(engine_settings or {})
    if "mujoco" in engines:
        from effgrasp.sim.mujoco_world import MujocoSettings

        engine_settings = MujocoSettings.from_dict(engine_settings).to_dict()  # bad fields fail here
    if isinstance(grasps, (str, os.PathLike)):
        source = str(grasps)
        data = load_grasps(grasps)
    else:
        source = "<in-memory grasps>"
        data = validate_grasps(grasps, source)
    _check_hand(data.get("hand") or {}, source)
    if protocol is None:
        protocol = SimProtocol()
    elif isinstance(protocol, dict):
        protocol = SimProtocol.from_dict(protocol)
    states = data["states"].detach().cpu().numpy().astype(np.float64)
    index = data["object_index"].detach().cpu().numpy().astype(np.int64)
    objects = [dict(o) for o in data["objects"]]
    n = len(states)
    workers = default_workers() if workers is None else int(workers)
    workers = min(workers, max(1, n))
    # Small chunks keep the bar moving and the load balanced (the last chunk is all
    # that one worker may run alone at the end); a worker keeps every object it has
    # built, so more chunks cost no rebuilds.
    chunk = max(1, min(8, math.ceil(n / (16 * workers)))) if n else 1
    tasks = _chunks(states, index, objects, chunk)
    urdf = hand_urdf(
        protocol.collision
    )  # build the cache once, before workers race for it
    results: list[dict | None] = [None] * n
    t0 = time.perf_counter()
    bar = tqdm(total=n, desc="simulating grasps", unit="grasp", disable=not progress)
    try:
        if workers == 1:
            # Reuse this process's evaluator across calls with the same settings: callers
            # such as the dataset builder evaluate many small files in a row.
            if (
                _WORKER is None
                or _WORKER.protocol != protocol
                or _WORKER.seed != int(seed)
                or _WORKER.size_check != size_check
                or _WORKER.engine != engine
                or _WORKER.engine_settings != engine_settings
            ):
                _init_worker(protocol.to_dict(), seed, size_check, engine, engine_settings)
            for task in tasks:
                for i, r in _run_chunk(task):
                    results[i] = r
                bar.update(len(task[1]))
        else:
            ctx = mp.get_context(
                "spawn"
            )  # fork after torch/OpenMP threads can deadlock
            with ctx.Pool(
                workers, initializer=_init_worker,
                initargs=(protocol.to_dict(), seed, size_check, engine, engine_settings),
            ) as pool:
                for chunk_results in pool.imap_unordered(_run_chunk, tasks):
                    for i, r in chunk_results:
                        results[i] = r
                    bar.update(len(chunk_results))
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    rows = [
        r for r in results
    ]  # every slot is filled: each task reports all its grasps
    cpu_seconds = float(sum(r.pop("_cpu_s", 0.0) for r in rows))
    metrics = aggregate(rows, states, index, objects, valid_pen_mm=valid_pen_mm)
    if len(engines) > 1:
        add_engine_metrics(metrics, rows, states, index, objects, engines, valid_pen_mm)
    metrics.update(
        {
            "source": source,
            "protocol": protocol.to_dict(),
            "engine": engine,
            "engines": {name: engine_description(name, engine_settings) for name in engines},
            "hand": {**data.get("hand", {}), "simulated": urdf.description},
            "seed": int(seed),
            "workers": workers,
            "seconds": seconds,
            "grasps_per_second": n / seconds if seconds > 0 else None,
            # CPU time the workers spent simulating (excludes start-up); n / cpu_seconds
            # is the throughput per free core, whatever else loads the machine.
            "cpu_seconds": cpu_seconds,
        }
    )
    if per_grasp:
        metrics["per_grasp"] = [
            {"index": i, "object": objects[int(index[i])]["name"],
             **_clean({k: v for k, v in r.items() if k != "object_repair"})}
            for i, r in enumerate(rows)
        ]
    return metrics


#: The one hand the evaluators simulate (`effgrasp.hand_names`, torch-free like this module).
SIMULATED_HAND = GYMNASIUM_HAND


def _check_hand(hand: dict, source: str) -> None:
    """The simulator has one hand; refuse files whose states belong to another."""
    name = hand.get("name")
    if name is not None and name != SIMULATED_HAND:
        raise ValueError(
            f"{source}: field 'hand.name' is {name!r}; the evaluators (pybullet and MuJoCo) simulate "
            f"{SIMULATED_HAND!r} only, and the states of another hand description (such as DGA's URDF: other "
            f"thumb sign and root frame) are other poses on it. Files in a DGA layout made on the simulated hand: "
            f"export them with --hand-convention gymnasium_mjcf (docs/datasets.md, 'Hand convention')"
        )
    joints = hand.get("joint_names")
    if joints is not None:
        from effgrasp.hand.assets import load_shadowhand_assets

        expected = list(load_shadowhand_assets().joint_names)
        if list(joints) != expected:
            raise ValueError(
                f"{source}: field 'hand.joint_names' {list(joints)} differs from the simulated hand's {expected}"
            )


def _clean(result: dict) -> dict:
    """JSON-safe copy of a per-grasp result (NaN -> None)."""
    out = {}
    for k, v in result.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def _mm(value: float | None) -> str:
    return f"{value:>8.2f}" if value is not None else f"{'-':>8}"


def _div(row: dict) -> str:
    # Div needs two Suc.6 grasps of one object; with none such the JSON's 0.0 is not a
    # measured spread, so the table shows "-" as it does for an unknown Pen.
    return f"{row['div']:>8.3f}" if row.get("div_objects", 1) else f"{'-':>8}"


def iter_rows(metrics: dict) -> Iterable[str]:
    """Lines of the human-readable summary table printed by `effgrasp-eval`."""
    yield f"{'object':<28} {'n':>6} {'Suc.6 %':>8} {'Suc.1 %':>8} {'Pen mm':>8} {'Div rad':>8} {'errors':>6}"
    for row in metrics["objects"]:
        yield (
            f"{row['name'][:28]:<28} {row['n']:>6d} {row['suc6']:>8.1f} {row['suc1']:>8.1f} "
            f"{_mm(row['pen_mm'])} {_div(row)} {row['errors']:>6d}"
        )
    yield (
        f"{'ALL':<28} {metrics['n']:>6d} {metrics['suc6']:>8.1f} {metrics['suc1']:>8.1f} "
        f"{_mm(metrics['pen_mm'])} {_div(metrics)} {metrics['errors']:>6d}"
    )


def write_json(metrics: dict, path: str | os.PathLike[str]) -> Path:
    """Write metrics as JSON atomically (a temp file, removed if the write fails, then a rename)."""
    import json

    from effgrasp.atomic import atomic_write_bytes

    path = Path(path)
    # Serialise first: a metrics dict that cannot be written leaves nothing behind.
    atomic_write_bytes(path, json.dumps(metrics, indent=2, allow_nan=False).encode())
    return path
