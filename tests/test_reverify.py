"""Re-verifying a synthetic dataset: resumable chunks, and --apply keeps what still holds."""

from __future__ import annotations

import json

import pytest
import torch

from effgrasp.cli.data import inspect_dataset
from effgrasp.cli.data import main as data_main
from effgrasp.synth.reverify import apply_reverification, reverify


@pytest.mark.slow
def test_reverify_resumes_and_apply_drops_what_no_longer_holds(tmp_path) -> None:
    root = tmp_path / "mini"
    assert data_main(["synth", "--out", str(root), "--preset", "mini", "--no-progress"]) == 0
    path = root / "synthetic_shadowhand.pt"
    data = torch.load(path, weights_only=False)
    n = len(data["metadata"])
    data["metadata"][0]["translations"] = data["metadata"][0]["translations"] + torch.tensor([0.0, 0.3, 0.0])
    torch.save(data, path)  # grasp 0 is now a hand 30 cm off: it cannot hold
    work = tmp_path / "work"
    first = reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=work, progress=False)
    chunks = sorted((work / first["key"]).glob("chunk_*.json"))
    assert len(chunks) == -(-n // 4)
    assert first["pybullet"]["changed"] >= 1 and first["pybullet"]["changed_reasons"]
    chunks[-1].unlink()  # an interrupted run: the last chunk is recomputed, the others read
    again = reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=work, progress=False)
    assert again["pybullet"] == first["pybullet"] and again["seconds_this_run"] < first["seconds_this_run"]
    manifest = apply_reverification(root, again)
    kept = manifest["reverified"]["kept"]
    assert kept == again["valid_in_every_engine"] < n and manifest["counts"]["grasps"] == kept
    after = torch.load(path, weights_only=False)["metadata"]
    assert len(after) == kept and all(m["reverified"]["pybullet"] for m in after)
    assert json.loads((root / "manifest.json").read_text())["reverified"]["dropped"] == n - kept
    assert data_main(["inspect", str(root)]) == 0


@pytest.mark.slow
def test_apply_with_an_engine_not_run_now_uses_its_stored_verdicts(tmp_path) -> None:
    """Re-running MuJoCo alone (its scene model changed) refreshes its verdicts; the
    kept set follows pybullet's stored ones, and no pybullet simulation is repeated."""
    root = tmp_path / "mini"
    assert data_main(["synth", "--out", str(root), "--preset", "mini", "--no-progress"]) == 0
    path = root / "synthetic_shadowhand.pt"
    work = tmp_path / "work"
    first = reverify(root, engine="pybullet", workers=1, chunk=8, work_dir=work, progress=False)
    with pytest.raises(ValueError, match="mujoco"):
        apply_reverification(root, first, ["mujoco"])  # neither run nor stored
    apply_reverification(root, first)
    kept_pybullet = torch.load(path, weights_only=False)["metadata"]
    data = torch.load(path, weights_only=False)
    # Grasp 0 stored as dropped by pybullet; MuJoCo is then run on the kept grasps only.
    data["metadata"][0]["reverified"]["pybullet"] = False
    torch.save(data, path)
    mj = reverify(root, engine="mujoco", workers=1, chunk=8, work_dir=work, progress=False)
    assert mj["engines"] == ["mujoco"] and "pybullet" not in mj
    manifest = apply_reverification(root, mj, ["pybullet"])
    entry = manifest["reverified"]
    after = torch.load(path, weights_only=False)["metadata"]
    assert entry["kept"] == len(kept_pybullet) - 1 == len(after)  # only the stored pybullet failure left
    assert entry["engines"] == ["mujoco", "pybullet"] and entry["run_now"] == ["mujoco"]
    assert entry["previous"]["engines"] == ["pybullet"] and entry["agreement"]["n"] == len(kept_pybullet)
    for m in after:
        r = m["reverified"]
        assert r["pybullet"] is True and isinstance(r["mujoco"], bool)
        assert r["keys"]["mujoco"] == mj["key"] and r["keys"]["pybullet"] == first["key"]


# ---- fast tests on a fake dataset: shards of made-up grasps, a fake simulator ----------

from collections import Counter
from dataclasses import replace

from effgrasp.synth.assemble import assemble
from effgrasp.synth.build import PRESETS, build_dataset, plan_objects, shaping_settings
from effgrasp.synth.reverify import refresh_family_table

MINI = PRESETS["mini"]


def fake_dataset(root, config=MINI, skip=(), with_config=True):
    """A dataset folder as `synth` leaves it, without optimising or simulating: each object's
    shard holds made-up grasps (identity rotation, distinct translations), then `assemble`."""
    recipes = plan_objects(config)
    root.mkdir(parents=True, exist_ok=True)
    (root / "objects.json").write_text(json.dumps(recipes, indent=1))
    gen = torch.Generator().manual_seed(0)
    for j, (name, recipe) in enumerate(recipes.items()):
        if name in skip:
            continue
        n = config.grasps_per_object if recipe["split"] == "train" else config.eval_grasps_per_object
        states = torch.zeros(n, 33)
        states[:, :3] = torch.rand(n, 3, generator=gen) * 0.1
        states[:, 3] = states[:, 7] = 1.0
        sim = [{"suc6": True, "suc1": True, "directions": {d: True for d in ("+x", "-x", "+y", "-y", "+z", "-z")},
                "displacement_m": {}, "pen_mm": 1.0} for _ in range(n)]
        shard = {"name": name, "states": states, "sim": sim,
                 "stats": {"target": n, "verified": n, "optimised": 2 * n, "geometric_accepted": n, "simulated": n,
                           "seconds": 0.1}}
        if with_config:
            shard["config"] = shaping_settings(config)
        (root / "shards").mkdir(exist_ok=True)
        torch.save(shard, root / "shards" / f"{name}.pt")
    return assemble(root, config, command="fake")


def fake_verdict(state: torch.Tensor) -> dict:
    """A made-up verdict that is a function of the grasp: pen_mm identifies it, and it fails
    when its x translation is under 3 cm."""
    ok = bool(state[0] >= 0.03)
    return {"pen_mm": float(state[0]) * 100 + float(state[1]), "suc6": ok, "suc1": ok,
            "directions": {d: ok for d in ("+x", "-x", "+y", "-y", "+z", "-z")}, "error": None}


@pytest.fixture
def fake_sim(monkeypatch):
    """`effgrasp.sim.evaluate` replaced by `fake_verdict`; returns the list of batch sizes simulated."""
    import effgrasp.sim

    calls = []

    def evaluate(data, workers=1, per_grasp=True, progress=False, engine="pybullet"):
        calls.append(len(data["states"]))
        return {"per_grasp": [fake_verdict(s) for s in data["states"]]}

    monkeypatch.setattr(effgrasp.sim, "evaluate", evaluate)
    return calls


def _expected(root) -> list[float]:
    from effgrasp.io.dga import read_dga_grasps

    return [fake_verdict(s)["pen_mm"] for s in read_dga_grasps(root / "synthetic_shadowhand.pt").states]


@pytest.mark.parametrize("first,second", [(5, 4), (4, 5), (3, 10)])
def test_cached_verdicts_follow_the_grasp_not_the_chunk_number(tmp_path, fake_sim, first, second) -> None:
    """Bug: chunk files were reused by number, so a rerun with another --chunk gave grasps
    other grasps' verdicts (or crashed on a None row)."""
    root = tmp_path / "fake"
    fake_dataset(root)
    work = tmp_path / "work"
    a = reverify(root, engine="pybullet", workers=1, chunk=first, work_dir=work, progress=False)
    simulated = sum(fake_sim)
    b = reverify(root, engine="pybullet", workers=1, chunk=second, work_dir=work, progress=False)
    assert sum(fake_sim) == simulated == a["n"] == 10  # the second run reused every verdict
    rows = json.loads((work / b["key"] / "verdicts.json").read_text())["rows"]
    assert [r["pen_mm"] for r in rows] == _expected(root)
    assert a["pybullet"] == b["pybullet"]


def test_chunk_files_with_another_key_or_bad_indices_are_not_reused(tmp_path, fake_sim) -> None:
    root = tmp_path / "fake"
    fake_dataset(root)
    work = tmp_path / "work"
    a = reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=work, progress=False)
    files = sorted((work / a["key"]).glob("chunk_*.json"))
    stored = json.loads(files[0].read_text())
    files[0].write_text(json.dumps({**stored, "key": "0" * 16}))
    stored1 = json.loads(files[1].read_text())
    files[1].write_text(json.dumps({**stored1, "indices": stored1["indices"][:-1]}))  # rows no longer fit
    fake_sim.clear()
    reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=work, progress=False)
    assert sum(fake_sim) == 8
    rows = json.loads((work / a["key"] / "verdicts.json").read_text())["rows"]
    assert [r["pen_mm"] for r in rows] == _expected(root)


@pytest.mark.parametrize("option", ["--chunk", "--workers"])
def test_verify_refuses_a_zero_chunk_or_workers(tmp_path, capsys, option) -> None:
    assert data_main(["verify", str(tmp_path), option, "0", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("effgrasp-data: error: ") and f"{option} must be" in err[0]


def _family_sum(manifest: dict) -> int:
    return sum(row["verified"] for row in manifest["per_family"].values())


def test_apply_updates_the_family_table(tmp_path, fake_sim) -> None:
    root = tmp_path / "fake"
    fake_dataset(root)
    report = reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=tmp_path / "work", progress=False)
    manifest = apply_reverification(root, report)
    kept = manifest["reverified"]["kept"]
    assert 0 < kept < 10 and manifest["yield"]["verified"] == kept == _family_sum(manifest)
    recipes = json.loads((root / "objects.json").read_text())
    names = [m["object_name"] for m in torch.load(root / "synthetic_shadowhand.pt", weights_only=False)["metadata"]]
    by_family = Counter(recipes[n]["family"] for n in names)
    assert {f: r["verified"] for f, r in manifest["per_family"].items()} == {f: by_family[f] for f in manifest["per_family"]}
    # every object met its target at build time; the ones that lost grasps are below it now
    per_object = Counter(names)
    short = sorted(n for n, r in recipes.items()
                   if per_object[n] < (MINI.grasps_per_object if r["split"] == "train" else MINI.eval_grasps_per_object))
    assert short and manifest["objects_below_target"] == short
    assert inspect_dataset(str(root))["objects_below_target"] == short


def test_refresh_family_table_changes_only_the_table(tmp_path) -> None:
    root = tmp_path / "fake"
    fake_dataset(root)
    grasps = (root / "synthetic_shadowhand.pt").read_bytes()
    manifest = json.loads((root / "manifest.json").read_text())
    good = manifest["per_family"]
    stale = {f: {**r, "verified": r["verified"] + 7} for f, r in good.items()}
    (root / "manifest.json").write_text(json.dumps({**manifest, "per_family": stale, "objects_below_target": ["x"]}))
    new = refresh_family_table(root)
    recount = ("per_family", "objects_below_target")
    assert new["per_family"] == good and new["objects_below_target"] == manifest["objects_below_target"] == []
    assert {k: v for k, v in new.items() if k not in recount} == {k: v for k, v in manifest.items() if k not in recount}
    assert (root / "synthetic_shadowhand.pt").read_bytes() == grasps
    manifest["counts"]["grasps"] += 1  # a manifest that is not this file's: refused, untouched
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="counts.grasps"):
        refresh_family_table(root)
    assert json.loads((root / "manifest.json").read_text()) == manifest


@pytest.mark.parametrize("how", ["assemble", "synth"])
def test_reassembly_keeps_an_applied_reverification(tmp_path, fake_sim, how) -> None:
    """Bug: re-running synth (or --assemble-only) rebuilt the grasp file from the shards and
    brought back the grasps verify --apply had dropped."""
    root = tmp_path / "fake"
    fake_dataset(root)
    report = reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=tmp_path / "work", progress=False)
    applied = apply_reverification(root, report)
    before = torch.load(root / "synthetic_shadowhand.pt", weights_only=False)["metadata"]
    if how == "assemble":
        manifest = assemble(root, MINI)
    else:
        manifest = build_dataset(root, MINI, progress=False)  # every shard exists: builds nothing
    after = torch.load(root / "synthetic_shadowhand.pt", weights_only=False)["metadata"]
    assert len(after) == len(before) == applied["reverified"]["kept"] == manifest["counts"]["grasps"]
    assert manifest["yield"]["verified"] == _family_sum(manifest) == len(after)
    assert manifest["counts"]["grasps_per_split"] == applied["counts"]["grasps_per_split"]
    assert manifest["reverified"] == applied["reverified"]
    assert applied["objects_below_target"] and manifest["objects_below_target"] == applied["objects_below_target"]
    assert manifest["per_family"] == applied["per_family"]
    for m0, m1 in zip(before, after):
        assert m0["reverified"] == m1["reverified"] and torch.allclose(m0["translations"], m1["translations"])


def test_objects_built_after_an_apply_are_listed_as_not_reverified(tmp_path, fake_sim) -> None:
    root = tmp_path / "fake"
    last = list(plan_objects(MINI))[-1]
    fake_dataset(root, skip=(last,))
    report = reverify(root, engine="pybullet", workers=1, chunk=4, work_dir=tmp_path / "work", progress=False)
    kept = apply_reverification(root, report)["reverified"]["kept"]
    full = tmp_path / "full"
    fake_dataset(full)
    (root / "shards" / f"{last}.pt").write_bytes((full / "shards" / f"{last}.pt").read_bytes())  # "built" now
    manifest = assemble(root, MINI)
    n_last = torch.load(root / "shards" / f"{last}.pt", weights_only=False)["states"].shape[0]
    assert manifest["counts"]["grasps"] == kept + n_last and manifest["complete"]
    assert manifest["reverified"]["objects_not_reverified"] == [last]


def test_resume_with_other_settings_is_refused_naming_them(tmp_path, capsys) -> None:
    """Bug: only objects.json was compared, so other --steps / --grasps-per-object went
    through and the manifest claimed the new settings for data built with the old ones."""
    root = tmp_path / "fake"
    fake_dataset(root)
    manifest = (root / "manifest.json").read_text()
    assert data_main(["synth", "--out", str(root), "--preset", "mini", "--grasps-per-object", "6", "--steps", "50",
                      "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("effgrasp-data: error: ")
    assert "--grasps-per-object (3 there, 6 now)" in err[0] and "--steps (200 there, 50 now)" in err[0]
    assert "another --out" in err[0] and "--grasps-per-object 3 --steps 200" in err[0]
    assert (root / "manifest.json").read_text() == manifest
    assert data_main(["synth", "--out", str(root), "--preset", "mini", "--steps", "50", "--assemble-only"]) == 2
    assert (root / "manifest.json").read_text() == manifest
    (root / "manifest.json").unlink()  # an interrupted first build: the shards record the settings
    with pytest.raises(ValueError, match=r"--batch \(8 there, 4 now\)"):
        build_dataset(root, replace(MINI, batch=4), progress=False)
    assert data_main(["synth", "--out", str(root), "--preset", "mini", "--workers", "2", "--assemble-only"]) == 0


def test_a_plan_difference_names_the_split_fractions(tmp_path) -> None:
    root = tmp_path / "fake"
    fake_dataset(root, with_config=False)
    (root / "manifest.json").unlink()  # nothing records the settings but objects.json
    with pytest.raises(ValueError, match="split_fractions") as info:
        build_dataset(root, replace(MINI, split_fractions=(0.25, 0.5, 0.25)), progress=False)
    assert "objects/seed" not in str(info.value)
    with pytest.raises(ValueError, match="--seed"):
        build_dataset(root, replace(MINI, seed=1), progress=False)
