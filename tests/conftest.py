"""Shared test set-up: on-disk caches go to a per-session temporary folder."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    # Tests must neither read a developer's ~/.cache/effgrasp (stale SDF grids, URDFs)
    # nor leave files there.
    previous = os.environ.get("EFFGRASP_CACHE")
    os.environ["EFFGRASP_CACHE"] = str(tmp_path_factory.mktemp("effgrasp-cache"))
    yield
    if previous is None:
        os.environ.pop("EFFGRASP_CACHE", None)
    else:
        os.environ["EFFGRASP_CACHE"] = previous


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread() -> None:
    # The suite runs on 2 cores (CI) next to worker processes of the simulator: for the
    # tests' small tensors extra intra-op threads only spin and contend (measured 5-25x
    # slower with 2 threads under load).
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
