"""The per-process grasp evaluator: what each of `evaluate`'s worker processes holds and runs.

Each worker process holds its own pybullet client with the hand loaded once, and keeps
every object it has seen (ObjectModel + collision shape). A grasp's result does not
depend on which worker ran it or what it ran before (the object body is created afresh
per grasp and the hand fully reset). A grasp that throws or blows up is a failure with an
`error` string, never a crash of the run.

`init_worker` and `run_chunk` are what a worker process runs: they stay module-level
functions, since the "spawn" start method pickles them by qualified name. Like
`effgrasp.sim.evaluate`, this module imports no torch at import time.
"""

from __future__ import annotations

import logging
import time
import traceback
from contextlib import contextmanager
from typing import Any

import numpy as np

from effgrasp.sim.protocol import SimProtocol
from effgrasp.sim.pybullet_client import import_pybullet

__all__ = ["GraspEvaluator", "init_local_worker", "init_worker", "run_chunk"]

# What the metrics JSON says, per object, about how its mesh was made watertight.
_REPAIR_KEYS = ("status", "steps", "reason", "source_faces", "faces", "spacing_mm", "hausdorff_mm",
                "exposed_original_to_proxy_mm", "buried_source_fraction", "extent_m", "size_warning",
                "sdf_warning")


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
            # Its warnings go into the report, which `evaluate` prints once: logged here
            # they came once per worker process, with effgrasp-sample's advice.
            with _quiet_object_logs():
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
            obj.check_sdf_grid(log_warning=False)  # Pen reads it anyway: built now, its check in the report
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


#: This process's evaluator: set by `init_worker` (a pool's initializer, or
#: `init_local_worker` for workers=1), used by `run_chunk`.
_WORKER: GraspEvaluator | None = None


@contextmanager
def _quiet_object_logs():
    """Hold back effgrasp.objects' warnings (size, SDF grid) and info (repairs) for a while."""
    logger = logging.getLogger("effgrasp.objects")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def init_worker(protocol: dict, seed: int, size_check: str = "warn", engine: str = "pybullet",
                engine_settings: dict | None = None) -> None:
    """Build this process's evaluator (the pool's initializer).

    Args:
        protocol: `SimProtocol.to_dict()` (a dict pickles across the spawn).
        seed: seed of the surface sampling used by Pen.
        size_check: "warn", "error" or "off".
        engine: "pybullet", "mujoco" or "both".
        engine_settings: MuJoCo's `MujocoSettings` fields.
    """
    global _WORKER
    _WORKER = GraspEvaluator(SimProtocol.from_dict(protocol), seed, size_check, engine, engine_settings)


def init_local_worker(protocol: SimProtocol, seed: int, size_check: str, engine: str,
                      engine_settings: dict) -> None:
    """Make sure this process has an evaluator with these settings (workers=1).

    Reuse this process's evaluator across calls with the same settings: callers such as
    the dataset builder evaluate many small files in a row.

    Args:
        protocol: simulation constants.
        seed: seed of the surface sampling used by Pen.
        size_check: "warn", "error" or "off".
        engine: "pybullet", "mujoco" or "both".
        engine_settings: MuJoCo's `MujocoSettings` fields (already checked).
    """
    if (
        _WORKER is None
        or _WORKER.protocol != protocol
        or _WORKER.seed != int(seed)
        or _WORKER.size_check != size_check
        or _WORKER.engine != engine
        or _WORKER.engine_settings != engine_settings
    ):
        init_worker(protocol.to_dict(), seed, size_check, engine, engine_settings)


def run_chunk(task: tuple[dict, list[int], np.ndarray]) -> list[tuple[int, dict]]:
    """Test a chunk of one object's grasps on this process's evaluator.

    Args:
        task: (object entry, file indices of the grasps, their states (n, 33)).

    Returns:
        (file index, per-grasp result) for every grasp of the chunk; each result has
        `_cpu_s`, the CPU time its test took.
    """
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
