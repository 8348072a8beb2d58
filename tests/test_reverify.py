"""Re-verifying a synthetic dataset: resumable chunks, and --apply keeps what still holds."""

from __future__ import annotations

import json

import pytest
import torch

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
