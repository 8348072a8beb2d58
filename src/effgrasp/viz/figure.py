"""Headless PNG figures of grasps: a grid of objects x sampling variants (matplotlib).

Each panel draws the object's display mesh and the posed hand (decimated with libigl so
that matplotlib's 3-D polygons stay quick), viewed along a fixed direction, titled with
the grasp's verdict from the metrics JSON beside the grasp file when there is one.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import torch
import trimesh

from ..atomic import atomic_write_bytes

__all__ = ["decimated", "grasp_grid", "render_panels"]


def decimated(mesh: trimesh.Trimesh, faces: int) -> trimesh.Trimesh:
    """`mesh` with at most about `faces` faces (libigl's edge-collapse decimation)."""
    if len(mesh.faces) <= faces:
        return mesh
    import igl

    try:
        v, f, _, _ = igl.decimate(np.asfortranarray(mesh.vertices, dtype=np.float64),
                                  np.asfortranarray(mesh.faces, dtype=np.int32), int(faces))
    except Exception:  # noqa: BLE001 - a mesh libigl cannot collapse: draw it whole
        return mesh
    return trimesh.Trimesh(v, f, process=False) if len(f) else mesh


def render_panels(panels: list[dict], out: Path, columns: int, elev: float = 20.0, azim: float = -60.0) -> Path:
    """Draw panels in a grid and write a PNG (atomically).

    Args:
        panels: each {"title": str, "object": Trimesh, "hand": Trimesh | None}, row-major.
        out: the PNG path.
        columns: panels per row.
        elev, azim: the view (degrees).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    rows = max(1, -(-len(panels) // columns))
    fig = plt.figure(figsize=(3.0 * columns, 3.0 * rows))
    for i, panel in enumerate(panels):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        meshes = [(panel["object"], (0.55, 0.65, 0.8, 1.0))]
        if panel.get("hand") is not None:  # see-through, so the object behind it shows
            meshes.append((panel["hand"], (0.9, 0.6, 0.45, 0.75)))
        for mesh, colour in meshes:
            tris = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
            # Lambert shading from a fixed light, so shapes read without a renderer
            normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
            normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
            shade = 0.35 + 0.65 * np.clip(normals @ np.array([0.3, -0.5, 0.8]), 0.0, 1.0)
            colours = np.concatenate([np.clip(np.asarray(colour)[None, :3] * shade[:, None], 0, 1),
                                      np.full((len(shade), 1), colour[3])], axis=1)
            ax.add_collection3d(Poly3DCollection(tris, facecolors=colours, edgecolor="none"))
        pts = np.concatenate([np.asarray(m.vertices) for m, _ in meshes])
        centre, half = pts.mean(axis=0), 0.55 * float((pts.max(axis=0) - pts.min(axis=0)).max())
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
        ax.set_title(panel["title"], fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())
    return Path(out)


def _verdicts(grasp_file: Path) -> list[dict] | None:
    metrics = grasp_file.with_suffix(".metrics.json")
    if not metrics.is_file():
        return None
    return json.loads(metrics.read_text()).get("per_grasp")


def grasp_grid(columns: dict[str, Path], out: Path, objects: list[str] | None = None, max_objects: int = 4,
               grasp: int = 0, hand_faces: int = 4000, object_faces: int = 3000) -> Path:
    """One row per object, one column per grasp file (e.g. vanilla, guided).

    Args:
        columns: label -> grasp file; the files must hold the same objects.
        out: the PNG path.
        objects: object names to show (default: the first `max_objects` of the first file).
        max_objects: rows when `objects` is None.
        grasp: which grasp of each object (its index among that object's grasps).
        hand_faces, object_faces: decimation targets.

    Raises:
        ValueError: an object is missing from a file.
    """
    from ..hand import ShadowHand
    from ..io.grasps import load_grasps, load_object

    hand = ShadowHand()
    data = {label: load_grasps(path) for label, path in columns.items()}
    first = next(iter(data.values()))
    names = objects or [o["name"] for o in first["objects"]][:max_objects]
    panels = []
    for name in names:
        for label, d in data.items():
            entries = {o["name"]: (i, o) for i, o in enumerate(d["objects"])}
            if name not in entries:
                raise ValueError(f"{columns[label]}: no object {name!r} (has {', '.join(sorted(entries))})")
            k, entry = entries[name]
            rows = torch.nonzero(d["object_index"] == k).flatten()
            row = int(rows[min(grasp, len(rows) - 1)])
            obj = load_object(entry, n_points=1024)
            hand_mesh = decimated(hand.mesh(d["states"][row].to(hand.device)), hand_faces)
            verdict = (_verdicts(Path(columns[label])) or [None] * (row + 1))[row]
            title = f"{name}: {label}"
            if verdict:
                title += f"\nSuc.6 {'yes' if verdict.get('suc6') else 'no'}, Pen {verdict.get('pen_mm', float('nan')):.1f} mm"
            panels.append({"title": title, "object": decimated(obj.display_mesh, object_faces), "hand": hand_mesh})
    return render_panels(panels, out, columns=len(columns))
