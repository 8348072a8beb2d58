"""The grasp-test engines behind `evaluate(..., engine=...)`: pybullet and MuJoCo.

- `engine_names("both")` -> ("pybullet", "mujoco"): the engines an `engine` argument
  runs, the first one being the *primary* engine whose verdicts fill the usual keys
  (`suc6`, `suc1`, `directions`, ...) of the per-grasp results and of the metrics.
- `make_world(name, protocol, settings)`: a world with `link_names`,
  `register_object(key, mesh)`, `run_grasp(state, key) -> GraspOutcome`, `close()`.
- `verdict(outcome)`: the per-grasp fields one engine decides.
- `add_engine_metrics(metrics, rows, ...)`: for more than one engine, the per-engine
  keys (`suc6_<engine>`, `suc1_<engine>`, `div_<engine>`, `valid_<engine>`, also per
  object) and the Suc.6 agreement of the first two (`agreement`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["ENGINES", "add_engine_metrics", "engine_description", "engine_names", "make_world", "verdict"]

#: Engine names accepted by `evaluate(..., engine=...)` besides "both".
ENGINES = ("pybullet", "mujoco")


def engine_names(engine: str | Sequence[str]) -> tuple[str, ...]:
    """The engines an `engine` argument runs, primary first.

    Args:
        engine: "pybullet", "mujoco", "both" (pybullet then mujoco) or a sequence.

    Raises:
        ValueError: an unknown engine name.
    """
    names = ("pybullet", "mujoco") if engine == "both" else (engine,) if isinstance(engine, str) else tuple(engine)
    bad = [n for n in names if n not in ENGINES]
    if bad or not names:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)} or 'both', got {engine!r}")
    return tuple(dict.fromkeys(names))


def make_world(name: str, protocol, settings: dict | None = None):
    """A world of engine `name` for `protocol` (settings: MuJoCo's `MujocoSettings` fields)."""
    if name == "pybullet":
        from effgrasp.sim.world import SimWorld

        return SimWorld(protocol)
    from effgrasp.sim.mujoco_world import MujocoWorld

    return MujocoWorld(protocol, settings)


#: Bumped when an engine's model of the scene changes in a way that can move verdicts
#: (recorded in every metrics JSON, and part of the re-verification chunks' key, so
#: chunks simulated by an older model are not reused). 2: MuJoCo's compound objects are
#: one geom per convex part (were their convex hull).
REVISIONS = {"pybullet": 1, "mujoco": 2}


def engine_description(name: str, settings: dict | None = None) -> dict:
    """What the metrics JSON records about an engine: name, version, model revision, own settings."""
    if name == "pybullet":
        import importlib.metadata

        try:
            version = importlib.metadata.version("pybullet")
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover - installed from source
            version = None
        return {"engine": "pybullet", "version": version, "revision": REVISIONS["pybullet"], "settings": {}}
    import mujoco

    from effgrasp.sim.mujoco_world import MujocoSettings

    return {"engine": "mujoco", "version": mujoco.__version__, "revision": REVISIONS["mujoco"],
            "settings": MujocoSettings.from_dict(settings).to_dict()}


def verdict(outcome) -> dict:
    """The per-grasp fields an engine decides, from its GraspOutcome (JSON-safe)."""
    result = {
        "suc6": False,
        "suc1": False,
        "directions": dict(outcome.passed),
        "displacement_m": {d: (None if math.isnan(v) else v) for d, v in outcome.displacement.items()},
        "settle_displacement_m": outcome.settle_displacement,
        "error": outcome.error,
    }
    if outcome.error is None:
        result["suc6"] = all(outcome.passed.values())
        result["suc1"] = any(outcome.passed.values())
    return result


def failed_verdict(directions: Sequence[str], error: str) -> dict:
    """The verdict of an engine that raised on a grasp."""
    return {
        "suc6": False,
        "suc1": False,
        "directions": {d: False for d in directions},
        "displacement_m": {d: None for d in directions},
        "settle_displacement_m": None,
        "error": error,
    }


_PER_ENGINE = ("suc6", "suc1", "div", "div_objects", "valid", "errors")


def _engine_verdict(row: dict, name: str) -> dict:
    """Engine `name`'s verdict in a per-grasp result; a failed one when the result has none.

    The evaluator gives every result all its engines' verdicts, also when the object
    failed to load; a result without them (one from an older evaluator) failed before
    any engine ran, so every engine failed it, with its error.
    """
    verdict_ = (row.get("engines") or {}).get(name)
    if verdict_ is not None:
        return verdict_
    return failed_verdict(list(row.get("directions") or ()), row.get("error") or f"{name}: no verdict")


def add_engine_metrics(metrics: dict, rows: Sequence[dict], states, index, objects, engines: Sequence[str],
                       valid_pen_mm: float) -> None:
    """Per-engine metrics and the Suc.6 agreement, into `metrics` (in place).

    `metrics` holds the primary engine's aggregate (the usual keys); every engine gets
    `suc6_<engine>`, `suc1_<engine>`, `div_<engine>`, `div_objects_<engine>`,
    `valid_<engine>`, `errors_<engine>` overall and in each object row, and with two
    engines `agreement` (see `effgrasp.sim.agreement.compare_by_object`) plus
    `agreement` and `kappa` in each object row.
    """
    from effgrasp.sim.agreement import compare_by_object
    from effgrasp.sim.metrics import aggregate

    verdicts = {}
    for name in engines:
        sub = [{**_engine_verdict(r, name), "pen_mm": r["pen_mm"] if r["pen_mm"] is not None else float("nan")}
               for r in rows]
        m = aggregate(sub, states, index, objects, valid_pen_mm=valid_pen_mm)
        for key in _PER_ENGINE:
            metrics[f"{key}_{name}"] = m[key]
        for row, erow in zip(metrics["objects"], m["objects"]):
            for key in _PER_ENGINE:
                row[f"{key}_{name}"] = erow[key]
        verdicts[name] = [bool(r["suc6"]) for r in sub]
    if len(engines) >= 2:
        a, b = engines[0], engines[1]
        # Grasps of an object that never loaded were judged by neither engine: counted,
        # they would add agreeing "fails" (a file with one bad object read 75 % for 50 %).
        judged = np.array([not r.get("object_error") for r in rows], dtype=bool)
        agreement = compare_by_object(np.asarray(verdicts[a])[judged], np.asarray(verdicts[b])[judged],
                                      np.asarray(index)[judged], objects, names=(a, b))
        agreement["engines"] = [a, b]
        agreement["on"] = "suc6"
        agreement["unjudged"] = int((~judged).sum())
        metrics["agreement"] = agreement
        by_index = {r["index"]: r for r in agreement["objects"]}
        for row in metrics["objects"]:
            arow = by_index.get(row["index"])
            if arow is not None:
                row["agreement"], row["kappa"] = arow["agreement"], arow["kappa"]
