"""Loading and repairing big meshes: seconds and peak memory of mesh -> proxy -> SDF grid.

Each case runs in a fresh child process (``python -m effgrasp.benchmarks.mesh --case``),
so that its peak resident memory (``ru_maxrss``) is its own and nothing is cached.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["run"]

#: (name, icosphere subdivisions, open) -> 20 * 4**s faces: 7 gives 327,680, 8 gives 1,310,720.
CASES = {
    "sphere_1m_closed": (8, False),
    "sphere_1m_open": (8, True),
    "sphere_330k_open": (7, True),
}


def _make(subdivisions: int, open_: bool, path: Path) -> int:
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05)
    if open_:  # a 1.5 cm cap punched out of the top: the mesh has a hole no filler closes
        keep = mesh.triangles_center[:, 2] < 0.045
        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    mesh.export(path)
    return len(mesh.faces)


def _case(name: str) -> dict:
    """One case, in this process: write the mesh, then time load + repair + SDF grid."""
    import resource

    import torch

    from effgrasp.objects import ObjectModel

    torch.set_num_threads(2)
    subdivisions, open_ = CASES[name]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.ply"  # binary PLY: the file read is not what is timed
        faces = _make(subdivisions, open_, path)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        start = time.perf_counter()
        obj = ObjectModel.from_file(path, disk_cache=False)
        repaired = time.perf_counter()
        grid = obj.sdf_grid
        done = time.perf_counter()
        inside = float(obj.sdf(torch.zeros(1, 3)).item())
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "source_faces": faces,
        "status": obj.repair["status"],
        "proxy_faces": len(obj.mesh.faces),
        "spacing_mm": obj.repair["spacing_mm"],
        "hausdorff_mm": obj.repair["hausdorff_mm"],
        "load_and_repair_s": repaired - start,
        "sdf_grid_s": done - repaired,
        "sdf_grid_resolution": list(grid.resolution),
        "total_s": done - start,
        "peak_rss_mib": peak_kib / 1024.0,
        "rss_before_mib": before / 1024.0,
        "sdf_at_centre_m": inside,
    }


def run(cases: str = ",".join(CASES)) -> dict:
    """Time every case in its own child process.

    Args:
        cases: comma-separated names of :data:`CASES`.

    Returns:
        ``{case: {source_faces, status, proxy_faces, load_and_repair_s, sdf_grid_s,
        total_s, peak_rss_mib, ...}}``.
    """
    out = {}
    for name in [c for c in cases.split(",") if c]:
        if name not in CASES:
            raise ValueError(f"unknown mesh case {name!r}; expected one of {', '.join(CASES)}")
        print(f"[effgrasp-bench] mesh: {name}", file=sys.stderr, flush=True)
        proc = subprocess.run([sys.executable, "-m", "effgrasp.benchmarks.mesh", "--case", name],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            out[name] = {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
            continue
        out[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--case", required=True, choices=sorted(CASES))
    print(json.dumps(_case(parser.parse_args().case)))
