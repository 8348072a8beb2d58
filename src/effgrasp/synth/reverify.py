"""Re-verify a synthetic-layout dataset under today's protocol, with one or both engines.

    effgrasp-data verify data/synthetic --engine both            # report only (resumable)
    effgrasp-data verify data/synthetic --engine both --apply    # then keep what still holds

The dataset's grasps were verified when it was built (``metadata[i]["suc6"]``, Pen under
``max_pen_mm``). When the evaluator changes, this simulates every grasp again in chunks;
each chunk's verdicts are written to ``<work_dir>/<key>/chunk_<size>_NNN.json`` (``key``: a
hash of the protocol, the engines' model revisions and the grasps) with the grasp indices
they belong to, so an interrupted run resumes where it stopped. Cached verdicts are
reused by grasp index, never by chunk number: a rerun with another ``--chunk`` reuses
them correctly, and a chunk file whose key, indices or rows do not fit is ignored. The report says how many grasps each engine still passes, which changed, and
why (the first direction that failed, or the settle step). ``--apply`` keeps the grasps
that are *valid* in every engine run (Suc.6 and Pen under ``max_pen_mm``), records the new
verdicts in each kept grasp's metadata (``reverified``), and rewrites the grasp file and
the manifest atomically (counts, yield and the per-family table follow the kept grasps);
the recipes, splits, point clouds and shards are untouched. Re-assembling the dataset
from its shards later (``synth`` again, ``--assemble-only``) re-applies this filter
(see ``effgrasp.synth.assemble.assemble``).

When one engine's scene model changes (its `sim.engines.REVISIONS` entry), re-run that
engine alone and let the other's stored verdicts decide, e.g.

    effgrasp-data verify data/synthetic --engine mujoco --apply --keep-engines pybullet
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from effgrasp.atomic import atomic_write_json

__all__ = ["apply_reverification", "refresh_family_table", "reverify"]

GRASP_FILE = "synthetic_shadowhand.pt"


def _grasps(root: Path) -> tuple[torch.Tensor, list[str], list[dict], list[dict]]:
    """States (N, 33), object names, the file's metadata entries and the object entries."""
    from data_modules.synthetic import SyntheticDataModule
    from effgrasp.io.dga import read_dga_grasps

    dm = SyntheticDataModule(root=root)
    records = read_dga_grasps(root / GRASP_FILE)
    metadata = torch.load(root / GRASP_FILE, map_location="cpu", weights_only=False)["metadata"]
    entries = {}
    for split in ("train", "val", "test"):
        for e in dm.objects(split):
            entries[e.name] = dict(name=e.name, mesh_path=e.mesh_path, scale=e.scale,
                                   **({"recipe": e.recipe} if e.recipe else {}))
    return records.states, list(records.object_names), metadata, [entries[n] for n in sorted(entries)]


def _cache_key(states: torch.Tensor, names) -> str:
    """Hash of the grasps, the protocol and the engines' model revisions: verdicts under
    another key (other grasps, protocol or scene model) are never reused."""
    from effgrasp.sim import SimProtocol
    from effgrasp.sim.engines import REVISIONS

    h = hashlib.sha256()
    h.update(states.numpy().tobytes())
    h.update(json.dumps([SimProtocol().to_dict(), list(names), [REVISIONS[e] for e in names]], sort_keys=True).encode())
    return h.hexdigest()[:16]


def _cached_rows(work: Path, key: str, n: int, names) -> dict[int, dict]:
    """Verdicts stored by earlier runs under ``work`` (any chunk size), by grasp index.

    A chunk file counts only if it holds ``key``, as many distinct in-range indices as
    rows, and a verdict of every engine in each row; anything else is ignored (recomputed).
    """
    cached: dict[int, dict] = {}
    for path in sorted(work.glob("chunk_*.json")):
        try:
            stored = json.loads(path.read_text())
            indices, rows = stored["indices"], stored["rows"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if (stored.get("key") != key or not isinstance(indices, list) or not isinstance(rows, list)
                or len(indices) != len(rows) or len(set(indices)) != len(indices)
                or not all(isinstance(i, int) and 0 <= i < n for i in indices)
                or not all(isinstance(r, dict) and "pen_mm" in r and all(isinstance(r.get(e), dict) for e in names)
                           for r in rows)):
            continue
        cached.update(zip(indices, rows))
    return cached


def _failure_reason(verdict: dict) -> str:
    if verdict.get("error"):
        return "error"
    for d, ok in verdict["directions"].items():
        if not ok:
            return f"first failed {d}"
    return "passed"


def reverify(root: str | Path, engine: str = "both", workers: int = 2, chunk: int = 480,
             work_dir: str | Path | None = None, progress: bool = True) -> dict:
    """Simulate every grasp of the dataset at ``root`` again; returns the report.

    Args:
        root: dataset folder (``synthetic_shadowhand.pt``, ``objects.json``, ...).
        engine: "pybullet", "mujoco" or "both".
        workers: simulator processes.
        chunk: grasps per resumable chunk.
        work_dir: where chunk results go (default ``<root>/../.reverify`` is avoided:
            ``logs/reverify/<dataset name>``).
        progress: a progress bar over chunks.

    Returns:
        JSON-safe report: ``n``, ``engines``, per engine ``suc6``/``valid`` counts and
        percentages, ``changed`` (grasps the build passed that now fail) with reasons
        and families, ``agreement`` between the engines, ``seconds``, ``key``,
        ``per_grasp_file`` (the merged verdicts).
    """
    from tqdm.auto import tqdm

    from effgrasp.sim import SimProtocol, evaluate
    from effgrasp.sim.agreement import compare
    from effgrasp.sim.engines import engine_names
    from effgrasp.sim.metrics import VALID_PEN_MM

    for option, value in (("--chunk", chunk), ("--workers", workers)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{option} must be an integer >= 1, got {value!r}")
    root = Path(root)
    names = engine_names(engine)
    states, object_names, metadata, objects = _grasps(root)
    index_of = {o["name"]: i for i, o in enumerate(objects)}
    object_index = torch.tensor([index_of[n] for n in object_names])
    manifest = json.loads((root / "manifest.json").read_text())
    max_pen = float(manifest.get("config", {}).get("max_pen_mm", VALID_PEN_MM))
    key = _cache_key(states, names)
    work = Path(work_dir) if work_dir else Path("logs") / "reverify" / root.name
    work = work / key
    n = len(states)
    order = np.argsort(object_index.numpy(), kind="stable")  # chunks hold few objects
    chunks = [order[i : i + chunk] for i in range(0, n, chunk)]
    cached = _cached_rows(work, key, n, names)
    verdicts: list[dict | None] = [cached.get(i) for i in range(n)]
    start = time.perf_counter()
    bar = tqdm(total=n, desc="re-verifying", unit="grasp", disable=not progress)
    for c, sel in enumerate(chunks):
        missing = [i for i in sel.tolist() if verdicts[i] is None]
        if missing:
            data = {"format": "effgrasp.grasps/1", "states": states[missing], "object_index": object_index[missing],
                    "objects": objects, "meta": {}}
            m = evaluate(data, workers=workers, per_grasp=True, progress=False, engine=engine)
            if len(m["per_grasp"]) != len(missing):
                raise RuntimeError(f"the simulator returned {len(m['per_grasp'])} verdicts for {len(missing)} grasps")
            for i, r in zip(missing, m["per_grasp"]):
                per_engine = r.get("engines") or {names[0]: r}
                verdicts[i] = {"pen_mm": r["pen_mm"], **{
                    e: {"suc6": bool(v["suc6"]), "suc1": bool(v["suc1"]), "directions": v["directions"],
                        "error": v.get("error")} for e, v in per_engine.items()}}
            # The whole chunk (cached rows too), so the file stands on its own; named by
            # chunk size and number, so another --chunk never overwrites it.
            atomic_write_json(work / f"chunk_{chunk}_{c:03d}.json",
                              {"key": key, "indices": sel.tolist(), "rows": [verdicts[i] for i in sel.tolist()]})
        bar.update(len(sel))
    bar.close()
    if any(v is None for v in verdicts):  # cannot happen: every index is in one chunk
        raise RuntimeError("re-verification left grasps without a verdict")
    seconds = time.perf_counter() - start
    recipes = json.loads((root / "objects.json").read_text())
    pen = np.array([np.inf if v["pen_mm"] is None else v["pen_mm"] for v in verdicts])
    report: dict = {"root": str(root), "n": n, "engines": list(names), "key": key, "max_pen_mm": max_pen,
                    "protocol": SimProtocol().to_dict(), "seconds_this_run": seconds, "work_dir": str(work)}
    valid_all = np.ones(n, dtype=bool)
    for e in names:
        suc6 = np.array([v[e]["suc6"] for v in verdicts])
        valid = suc6 & (pen < max_pen)
        valid_all &= valid
        built = np.array([bool(m.get("suc6", True)) for m in metadata])
        changed = np.flatnonzero(built & ~valid)
        report[e] = {
            "suc6": int(suc6.sum()), "suc6_percent": 100.0 * float(suc6.mean()),
            "valid": int(valid.sum()), "valid_percent": 100.0 * float(valid.mean()),
            "changed": int(len(changed)),
            "changed_reasons": dict(Counter(
                "pen over max_pen_mm" if verdicts[i][e]["suc6"] else _failure_reason(verdicts[i][e])
                for i in changed).most_common()),
            "changed_by_family": dict(Counter(recipes[object_names[i]]["family"] for i in changed).most_common()),
            "changed_by_split": dict(Counter(recipes[object_names[i]]["split"] for i in changed).most_common()),
        }
    report["valid_in_every_engine"] = int(valid_all.sum())
    if len(names) == 2:
        report["agreement"] = compare([v[names[0]]["suc6"] for v in verdicts], [v[names[1]]["suc6"] for v in verdicts],
                                      names=tuple(names))
    merged = work / "verdicts.json"
    atomic_write_json(merged, {"key": key, "engines": list(names), "rows": verdicts})
    report["per_grasp_file"] = str(merged)
    return report


def apply_reverification(root: str | Path, report: dict, keep_engines: list[str] | None = None) -> dict:
    """Keep the grasps valid in ``keep_engines`` (default: every engine of ``report``);
    rewrite the grasp file and manifest. Every kept grasp records all engines' verdicts.

    An engine of ``keep_engines`` that ``report`` did not run decides by the verdict an
    earlier re-verification stored in each grasp (``metadata[i]["reverified"][engine]``):
    re-running one engine whose model changed (``--engine mujoco``) refreshes its
    verdicts while the other engine's still apply, without simulating them again.

    Returns:
        The new manifest (its ``reverified`` entry says what was kept and why; the entry
        it replaces is kept under ``previous``).

    Raises:
        ValueError: the verdicts do not match the grasp file, or an engine of
            ``keep_engines`` was neither run nor stored for every grasp.
    """
    from effgrasp.io.dga import read_dga_grasps, write_dga_grasps
    from effgrasp.atomic import atomic_write_bytes
    from effgrasp.sim.agreement import compare
    from effgrasp.sim.engines import ENGINES

    root = Path(root)
    merged = json.loads(Path(report["per_grasp_file"]).read_text())
    verdicts = merged["rows"]
    data = torch.load(root / GRASP_FILE, map_location="cpu", weights_only=False)
    records = read_dga_grasps(root / GRASP_FILE)
    if len(verdicts) != len(records):
        raise ValueError(f"{report['per_grasp_file']}: {len(verdicts)} verdicts for {len(records)} grasps; re-run verify")
    names = report["engines"]
    if merged.get("key") != report["key"] or _cache_key(records.states, names) != report["key"]:
        raise ValueError(f"{report['per_grasp_file']}: verdicts of key {merged.get('key')}, but {root / GRASP_FILE} "
                         f"under today's protocol has key {_cache_key(records.states, names)} (the grasps or the "
                         f"protocol changed since); re-run verify")
    rule_engines = list(keep_engines or names)
    stored = [dict(m.get("reverified") or {}) for m in data["metadata"]]
    # engines whose verdict every grasp stores from an earlier re-verification
    on_file = {e for e in ENGINES if all(isinstance(s.get(e), bool) for s in stored)}
    for e in rule_engines:
        if e not in names and e not in on_file:
            raise ValueError(f"keep_engines {e!r} was not run (the report has {names}) and "
                             f"{root / GRASP_FILE} does not store its verdict for every grasp "
                             f"(metadata 'reverified'); run it with --engine {e}")

    def suc6(i: int, e: str) -> bool:
        return bool(verdicts[i][e]["suc6"]) if e in names else bool(stored[i][e])

    max_pen = report["max_pen_mm"]

    def valid(i: int, engines) -> bool:
        pen = verdicts[i]["pen_mm"]
        return pen is not None and pen < max_pen and all(suc6(i, e) for e in engines)

    keep = [i for i in range(len(verdicts)) if valid(i, rule_engines)]
    extras = []
    for i in keep:
        entry = {k: v for k, v in data["metadata"][i].items()
                 if k not in ("rotations", "joint_positions", "translations", "object_name", "scale")}
        keys = dict(stored[i].get("keys") or {e: stored[i]["key"] for e in ENGINES
                                               if e in stored[i] and "key" in stored[i]})
        keys.update({e: report["key"] for e in names})
        entry["reverified"] = {**stored[i], "key": report["key"], "keys": keys, "pen_mm": verdicts[i]["pen_mm"],
                               **{e: bool(verdicts[i][e]["suc6"]) for e in names}}
        extras.append(entry)
    manifest = json.loads((root / "manifest.json").read_text())
    counts = Counter(records.object_names[i] for i in keep)
    recipes = json.loads((root / "objects.json").read_text())
    splits = {s: [n for n, r in recipes.items() if r["split"] == s] for s in ("train", "val", "test")}
    engines = sorted({*names, *on_file})
    agreement = report.get("agreement")
    if agreement is None and len(engines) == 2:  # one engine re-run: compare with the other's stored verdicts
        agreement = compare([suc6(i, engines[0]) for i in range(len(verdicts))],
                            [suc6(i, engines[1]) for i in range(len(verdicts))], names=tuple(engines))
    valid_every = sum(valid(i, engines) for i in range(len(verdicts)))
    previous = manifest.get("reverified")
    covered_before = []
    if isinstance(previous, dict):
        covered_before = previous.get("objects_verified") or []
        previous = {k: v for k, v in previous.items() if k not in ("previous", "objects_verified")}
    manifest["counts"]["grasps"] = len(keep)
    manifest["counts"]["grasps_per_split"] = {s: sum(counts[n] for n in v) for s, v in splits.items()}
    manifest["yield"]["verified"] = len(keep)
    manifest["yield"]["verified_per_optimised"] = len(keep) / max(1, manifest["yield"]["optimised"])
    manifest["per_family"] = _family_table(manifest.get("per_family") or {}, counts, recipes, root / "manifest.json")
    manifest["objects_below_target"] = _below_target(manifest, counts, recipes, set(records.object_names))
    manifest["reverified"] = {
        "engines": engines, "run_now": names, "protocol": report["protocol"], "key": report["key"],
        "before": len(records), "kept": len(keep), "dropped": len(records) - len(keep),
        "rule": f"Suc.6 in {' and '.join(rule_engines)} and Pen < {max_pen} mm",
        "valid_in_every_engine": valid_every,
        "agreement": agreement,
        "changed": {e: {k: report[e][k] for k in ("changed", "changed_reasons", "changed_by_family")} for e in names},
        "objects_without_grasps": sorted(n for n in recipes if counts[n] == 0),
        # the objects this filter covered (their shards' other grasps were dropped):
        # re-assembly from the shards re-applies it to these (assemble.assemble)
        "objects_verified": sorted(set(records.object_names) | set(covered_before)),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "previous": previous,
    }
    # Both files only now that everything is computed (a refusal leaves the dataset as it was).
    write_dga_grasps(root / GRASP_FILE, records.states[keep], [records.object_names[i] for i in keep], 1.0,
                     info=dict(data["info"]), extra_fields=extras)
    atomic_write_bytes(root / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())
    return manifest


def _family_table(table: dict, counts: Counter, recipes: dict, where: Path) -> dict:
    """``table`` (the manifest's ``per_family``) with ``verified`` recounted from the grasps
    per object in ``counts``; ``objects`` and ``optimised`` (what the build did) kept."""
    verified = Counter()
    for name, k in counts.items():
        verified[recipes[name]["family"]] += k
    unknown = sorted(set(verified) - set(table))
    if unknown:
        raise ValueError(f"{where}: per_family has no row for {', '.join(unknown)}, which the grasp file holds; "
                         f"the manifest does not describe this dataset")
    return {fam: {**row, "verified": int(verified[fam])} for fam, row in table.items()}


def _below_target(manifest: dict, counts: Counter, recipes: dict, had_grasps: set[str]) -> list[str]:
    """`build.objects_below_target` of the grasps left, over the objects built: every
    planned one for a complete build, else those that held grasps (`had_grasps`) or
    were already short."""
    from .build import objects_below_target

    config = manifest.get("config") or {}
    if "grasps_per_object" not in config or "eval_grasps_per_object" not in config:
        return list(manifest.get("objects_below_target") or [])  # no targets recorded: keep the build's list
    built = set(recipes) if manifest.get("complete") else had_grasps | set(manifest.get("objects_below_target") or [])
    return objects_below_target(built, counts, recipes, config)


def refresh_family_table(root: str | Path) -> dict:
    """Recount the manifest's per-family ``verified`` column from the grasp file, changing
    nothing else: the grasp file, recipes and splits are only read, and the manifest is
    rewritten atomically. For datasets re-verified before ``--apply`` kept that table
    in step with the grasps (data/synthetic was one)::

        python -c "from effgrasp.synth.reverify import refresh_family_table as f; f('data/synthetic')"

    Returns:
        The new manifest.

    Raises:
        ValueError: ``yield.verified`` or ``counts.grasps`` differ from the grasp file
            (the manifest is not this dataset's), or a family of the grasps has no row.
    """
    from effgrasp.atomic import atomic_write_bytes
    from effgrasp.io.dga import read_dga_grasps

    root = Path(root)
    records = read_dga_grasps(root / GRASP_FILE)
    manifest = json.loads((root / "manifest.json").read_text())
    recipes = json.loads((root / "objects.json").read_text())
    n = len(records)
    for field, value in (("counts.grasps", manifest["counts"]["grasps"]), ("yield.verified", manifest["yield"]["verified"])):
        if value != n:
            raise ValueError(f"{root / 'manifest.json'}: {field} is {value} but {root / GRASP_FILE} holds {n} grasps; "
                             f"refusing to recount the family table of a manifest that is not this file's")
    counts = Counter(records.object_names)
    manifest["per_family"] = _family_table(manifest.get("per_family") or {}, counts, recipes, root / "manifest.json")
    manifest["objects_below_target"] = _below_target(manifest, counts, recipes, set(counts))
    atomic_write_bytes(root / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())
    return manifest
