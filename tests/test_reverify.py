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
