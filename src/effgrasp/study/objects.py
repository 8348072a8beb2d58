"""Real meshes no training shape resembles, for the generalisation study.

All ship inside pybullet's `pybullet_data` (installed with pybullet), so nothing is
downloaded. Scales: the URDF's where pybullet ships one (duck 0.05, teddy 0.1, the
`random_urdfs` 0.015); the soccer ball's URDF scale gives a 1 m ball and the bunny has
none, so those two are scaled to hand size (8 cm ball, bunny 12 cm tall).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..atomic import atomic_write_json

__all__ = ["REAL_MESHES", "real_objects", "write_objects_file"]

#: (name, path under pybullet_data, scale)
REAL_MESHES = (
    ("duck", "duck.obj", 0.05),
    ("mug", "objects/mug.obj", 1.0),
    ("teddy", "teddy2_VHACD_CHs.obj", 0.1),
    ("soccerball", "soccerball.obj", 0.08),
    ("bunny", "bunny.obj", 0.06),
)


def _urdf_scale(urdf: Path) -> float:
    match = re.search(r'<mesh[^>]*scale="([0-9.eE+-]+)', urdf.read_text())
    return float(match.group(1)) if match else 1.0


def real_objects(n_random: int = 20) -> list[dict]:
    """Object entries ({"name", "mesh_path", "scale"}) of the five named meshes and the
    first `n_random` `random_urdfs` objects at their URDF scale.

    Raises:
        FileNotFoundError: pybullet_data lacks a mesh (names it).
    """
    import pybullet_data

    root = Path(pybullet_data.getDataPath())
    out = []
    for name, rel, scale in REAL_MESHES:
        path = root / rel
        if not path.is_file():
            raise FileNotFoundError(f"pybullet_data has no {rel} (looked in {root})")
        out.append({"name": name, "mesh_path": str(path), "scale": scale})
    for i in range(n_random):
        folder = root / "random_urdfs" / f"{i:03d}"
        urdf, mesh = folder / f"{i:03d}.urdf", folder / f"{i:03d}.obj"
        if not mesh.is_file():
            raise FileNotFoundError(f"pybullet_data has no random_urdfs/{i:03d}/{i:03d}.obj")
        out.append({"name": f"random_{i:03d}", "mesh_path": str(mesh),
                    "scale": _urdf_scale(urdf) if urdf.is_file() else 1.0})
    return out


def write_objects_file(path: str | Path, n_random: int = 20) -> Path:
    """Write `real_objects` as the JSON list `effgrasp-sample objects_file=...` reads."""
    atomic_write_json(Path(path), real_objects(n_random))
    return Path(path)
