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
