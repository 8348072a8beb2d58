"""The on-disk cache of repaired proxies: ``<cache>/proxy/<key>.npz``.

:func:`effgrasp.objects.repair.repair_mesh` caches its remeshed and united proxies here
(the cheap rungs are not worth a file), keyed by the content hash of the scaled mesh and
the settings (:func:`cache_key`), and written atomically. Unreadable or stale files are
rebuilt, never an error; a cache that cannot be written costs time, not correctness.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from effgrasp.atomic import atomic_write_bytes
from effgrasp.objects.sdf import mesh_hash

if TYPE_CHECKING:
    from effgrasp.objects.repair import RepairSettings

__all__ = ["PROXY_FORMAT", "cache_key", "read_cached", "write_cached"]

# Under the repair's name (where this was written first): one logger for the whole repair.
log = logging.getLogger("effgrasp.objects.repair")

# Bump when a cached proxy of the same key would come out differently. 3: cavities are
# kept (a hollow solid as it is, no longer its filled union; a remesh's inner shells no
# longer turned outward), and unions that vertex merging broke are kept as united.
PROXY_FORMAT = 3


def cache_key(mesh: trimesh.Trimesh, settings: RepairSettings) -> str:
    """32 hex digits of the mesh's content hash, the settings and `PROXY_FORMAT`."""
    key = f"{mesh_hash(mesh)}|{dataclasses.astuple(settings)!r}|{PROXY_FORMAT}"
    return hashlib.sha256(key.encode()).hexdigest()[:32]


def read_cached(path: Path) -> tuple[trimesh.Trimesh, dict] | None:
    """A cached proxy and its report (marked ``cached``), or None if there is none to read.

    Args:
        path: the ``.npz`` file.

    Returns:
        (mesh, report), or None for a missing, unreadable or other-format file.
    """
    if not path.is_file():
        return None
    try:
        with np.load(path) as data:
            if int(data["format"]) != PROXY_FORMAT:
                return None
            report = json.loads(str(data["report"]))
            mesh = trimesh.Trimesh(np.array(data["vertices"]), np.array(data["faces"]), process=False)
    except (OSError, KeyError, ValueError, EOFError):
        return None  # unreadable cache files are rebuilt, never an error
    return mesh, {**report, "cached": True}


def write_cached(path: Path, mesh: trimesh.Trimesh, report: dict) -> None:
    """Write a proxy and its JSON-safe report to `path` atomically; log, not raise, on failure."""
    try:
        buf = io.BytesIO()
        np.savez(buf, vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
                 report=json.dumps(report), format=PROXY_FORMAT)
        atomic_write_bytes(path, buf.getvalue())
    except OSError as exc:  # a read-only or full cache costs time, not correctness
        log.warning("could not cache the proxy mesh at %s: %s", path, exc)
