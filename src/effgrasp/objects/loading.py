"""Reading meshes from disk and making sure they are closed volumes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

__all__ = ["MESH_SUFFIXES", "load_mesh", "make_watertight"]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


def load_mesh(path: str | os.PathLike[str]) -> trimesh.Trimesh:
    """Read a triangle mesh with trimesh; a scene's geometries become one mesh.

    Args:
        path: a .obj, .stl, .ply, .glb, .gltf or .off file.

    Returns:
        The mesh, in the file's own units and frame (vertices merged by trimesh).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file cannot be read as a mesh, or holds no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    try:
        loaded = trimesh.load(path, force=None)
    except Exception as exc:  # trimesh raises many types for bad files; one message for all
        raise ValueError(
            f"could not read {path} as a triangle mesh (expected one of {', '.join(MESH_SUFFIXES)}): {exc}"
        ) from exc
    if isinstance(loaded, trimesh.Scene):
        # Scene.to_mesh applies each node's transform before concatenating.
        meshes = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        loaded = loaded.to_mesh() if meshes else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        kind = type(loaded).__name__ if loaded is not None else "no geometry"
        raise ValueError(f"{path} holds no triangles ({kind}); expected a triangle mesh")
    return loaded


def make_watertight(mesh: trimesh.Trimesh, name: str = "mesh") -> trimesh.Trimesh:
    """Return a closed, outward-wound copy of ``mesh``, repairing it if needed.

    Repairs tried, in order: merge duplicate vertices, drop degenerate and duplicate
    faces, fill holes, then make the winding consistent and outward (per body).

    Args:
        mesh: any triangle mesh.
        name: the file or object name, for the error message.

    Returns:
        A new mesh with ``is_watertight`` and ``is_winding_consistent`` true and a
        positive volume.

    Raises:
        ValueError: still open, or enclosing no volume, after the repairs.
    """
    mesh = mesh.copy()
    if not mesh.is_watertight:
        mesh.merge_vertices()
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.update_faces(mesh.unique_faces())
        mesh.remove_unreferenced_vertices()
        trimesh.repair.fill_holes(mesh)
    # fix_normals makes the winding consistent and each body's normals point outwards;
    # the SDF's sign depends on it, so it runs even for meshes that are already closed.
    trimesh.repair.fix_normals(mesh, multibody=True)
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        open_edges = len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))
        raise ValueError(
            f"{name}: mesh is not watertight after repair (merge vertices, fill holes, fix winding); "
            f"expected a closed surface, every edge shared by exactly two faces "
            f"({len(mesh.faces)} faces, {open_edges} open edges)"
        )
    # Filling the holes of an open sheet (a plane, a lone triangle) closes it into a
    # flat shell with no inside; reject it instead of making an SDF with no negative part.
    extent = float(np.max(mesh.extents)) if len(mesh.vertices) else 0.0
    if not mesh.volume > 1e-6 * extent**3:
        raise ValueError(
            f"{name}: mesh encloses no volume (volume {mesh.volume:.3g}, largest extent {extent:.3g}); "
            f"expected a closed solid, not an open or flat sheet"
        )
    return mesh
