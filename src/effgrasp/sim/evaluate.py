"""`evaluate`: a grasp file in, Suc.6 / Suc.1 / Pen / Div out, over worker processes.

Each worker process holds its own pybullet client with the hand loaded once, and keeps
every object it has seen (`effgrasp.sim.grasp_worker`). Grasps are grouped by object
and cut into chunks; a grasp's result does not depend on which worker ran it or what it
ran before (the object body is created afresh per grasp and the hand fully reset), so
the output is identical for any number of workers. A grasp that throws or blows up is
a failure with an `error` string, never a crash of the run; a worker process that dies
(killed by a signal or the out-of-memory killer, a crash inside the engine) ends the run
with :class:`SimulationWorkerError` rather than leaving it waiting for the lost grasps. The metrics are computed by
`effgrasp.sim.metrics`; the per-grasp list, the table and the JSON file come from
`effgrasp.sim.report`.

`engine` picks the physics engine: "pybullet" (default), "mujoco" (the second,
independent engine, `effgrasp.sim.mujoco_world`) or "both" (each worker runs every grasp
in both; see `effgrasp.sim.engines`). With "both" the top-level `suc6`, `suc1`, `div`,
`valid` and each per-grasp result's usual keys are **pybullet's** (the engine of every
earlier table); MuJoCo's sit beside them (`suc6_mujoco`, ..., per-grasp
`engines["mujoco"]`), with `agreement` on Suc.6. Pen does not depend on the engine.

This module imports no torch at import time (the workers import it when they start).
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from effgrasp.errors import ConfigError
from effgrasp.hand_names import GYMNASIUM_HAND
from effgrasp.sim.grasp_worker import GraspEvaluator, init_local_worker, init_worker, run_chunk
from effgrasp.sim.protocol import SimProtocol
from effgrasp.sim.report import iter_rows, object_warnings, per_grasp_rows, write_json

log = logging.getLogger(__name__)

# GraspEvaluator, iter_rows and write_json live in grasp_worker and report; they are
# re-exported here, where callers have imported them from.
__all__ = ["GraspEvaluator", "SimulationWorkerError", "default_workers", "evaluate", "iter_rows", "write_json"]


class SimulationWorkerError(RuntimeError):
    """A simulation worker process died while grasps were being tested."""


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _chunks(
    states: np.ndarray, index: np.ndarray, objects: list[dict], chunk: int
) -> list[tuple]:
    """The worker tasks: each object's grasps, in file order, cut into chunks of `chunk`.

    Args:
        states: (N, 33) states of the grasp file.
        index: (N,) object of each grasp.
        objects: the grasp file's object entries.
        chunk: grasps per task, >= 1.

    Returns:
        `run_chunk` tasks: (object entry, file indices, their states).
    """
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
    warn_objects: bool = True,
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
        warn_objects: log each object's size and SDF-grid warnings once, at the end
            (they are in its row's `repair` either way); False for a caller that prints
            them itself or has already (effgrasp-eval, effgrasp-sample).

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
        SimulationWorkerError: a worker process died (a signal, the out-of-memory
            killer, a crash inside the engine); no metrics are returned.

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
            # This process's evaluator, reused from the last call when its settings match.
            init_local_worker(protocol, seed, size_check, engine, engine_settings)
            for task in tasks:
                for i, r in run_chunk(task):
                    results[i] = r
                bar.update(len(task[1]))
        else:
            _run_in_workers(tasks, workers, (protocol.to_dict(), seed, size_check, engine, engine_settings),
                            results, bar, source)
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
        metrics["per_grasp"] = per_grasp_rows(rows, index, objects)
    if warn_objects:
        for message in object_warnings(metrics):
            log.warning("%s", message)
    return metrics


def _run_in_workers(tasks: list, workers: int, initargs: tuple, results: list, bar, source: str) -> None:
    """Run `tasks` (`run_chunk`'s) on `workers` spawned processes, filling `results`.

    Raises:
        SimulationWorkerError: a worker process died.
    """
    ctx = mp.get_context("spawn")  # fork after torch/OpenMP threads can deadlock
    # Not multiprocessing.Pool: it replaces a worker that dies and waits for the dead
    # one's tasks for ever; the executor's futures fail instead.
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=init_worker, initargs=initargs) as pool:
        futures = [pool.submit(run_chunk, task) for task in tasks]
        try:
            for future in as_completed(futures):
                chunk_results = future.result()
                for i, r in chunk_results:
                    results[i] = r
                bar.update(len(chunk_results))
        except BaseException as exc:
            # Ctrl-C, SIGTERM or a dead worker: stop the others now rather than leaving
            # the executor's exit to wait for every queued chunk.
            pool.shutdown(wait=False, cancel_futures=True)
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            if not isinstance(exc, BrokenProcessPool):
                raise
            done = sum(r is not None for r in results)
            raise SimulationWorkerError(
                f"{source}: a simulation worker process died (killed by a signal or the out-of-memory killer, "
                f"or crashed inside the physics engine) after {done} of {len(results)} grasps; no metrics were "
                f"computed. Run again with workers=1 (effgrasp-eval --workers 1) to see the crash in this "
                f"process") from exc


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
