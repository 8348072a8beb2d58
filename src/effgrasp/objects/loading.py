"""Reading meshes from disk, as they are: open, textured, multi-part, any units.

Nothing is repaired here (see :mod:`effgrasp.objects.repair`): the mesh comes back with
its file's vertices, faces and visual attributes, so that it can be shown as it is.
"""

from __future__ import annotations

import os
from pathlib import Path

import trimesh

from effgrasp.errors import MeshError

__all__ = ["MESH_SUFFIXES", "load_mesh", "make_watertight"]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


def load_mesh(path: str | os.PathLike[str]) -> trimesh.Trimesh:
    """Read a triangle mesh with trimesh; a scene's geometries become one mesh.

    Args:
        path: a .obj, .stl, .ply, .glb, .gltf or .off file.

    Returns:
        The mesh in the file's own units and frame, vertices as the file has them
        (``process=False``: UV seams stay split until the repair merges by position).
        A scene's nodes are placed with their transforms and concatenated.

    Raises:
        FileNotFoundError: no file at ``path``.
        MeshError: an unknown suffix, an empty or unreadable file, or no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unknown mesh format {suffix or '(no suffix)'!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty; expected a triangle mesh ({suffix})")
    try:
        loaded = trimesh.load(path, force=None, process=False)
    except Exception as exc:  # trimesh raises many types for bad files; one message for all
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise MeshError(f"{path}: could not be read as a {suffix} triangle mesh ({detail})") from exc
    if isinstance(loaded, trimesh.Scene):
        # Scene.to_mesh applies each node's transform before concatenating.
        meshes = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        loaded = loaded.to_mesh() if meshes else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        kind = type(loaded).__name__ if loaded is not None else "no geometry"
        raise MeshError(f"{path}: holds no triangles ({kind}); expected a triangle mesh")
    return loaded


def make_watertight(mesh: trimesh.Trimesh, name: str = "mesh") -> trimesh.Trimesh:
    """A closed, outward-wound proxy of ``mesh`` (``repair_mesh(mesh, name).mesh``, not cached).

    Raises:
        MeshError: the mesh has no volume (see :func:`effgrasp.objects.repair.repair_mesh`).
    """
    from effgrasp.objects.repair import repair_mesh

    return repair_mesh(mesh, name).mesh
