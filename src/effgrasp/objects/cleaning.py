"""Cleaning a source mesh and telling (or making) it a solid: the cheap rungs of
:func:`effgrasp.objects.repair.repair_mesh`'s ladder.

:func:`clean_mesh` merges vertices *by position* (OBJ files split a vertex at every UV
seam and normal crease) and drops degenerate and duplicate faces; :func:`check_not_flat`
refuses a mesh in one plane or line before any work; :func:`is_solid` is the test every
proxy passes (watertight, winding-consistent, positive volume); :func:`union_parts`
unites a closed mesh's overlapping bodies with manifold3d (an exact boolean on closed
2-manifolds), so that a point inside any part is inside.
"""

from __future__ import annotations

import numpy as np
import trimesh

from effgrasp.errors import MeshError

__all__ = ["check_not_flat", "clean_mesh", "is_solid", "open_edges", "union_parts"]


def open_edges(mesh: trimesh.Trimesh) -> int:
    """How many edges of `mesh` belong to one face only (the rims of its holes)."""
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))


def clean_mesh(mesh: trimesh.Trimesh, name: str = "mesh") -> tuple[trimesh.Trimesh, list[str]]:
    """Merge vertices by position and drop degenerate and duplicate faces.

    Args:
        mesh: any triangle mesh (not modified).
        name: file or object name for error messages.

    Returns:
        The cleaned copy, and the names of the steps that changed something.

    Raises:
        MeshError: no faces, non-finite vertices, or no face with a non-zero area.
    """
    vertices = np.asarray(mesh.vertices)
    if len(mesh.faces) == 0 or len(vertices) == 0:
        raise MeshError(f"{name}: mesh has no triangles; expected a triangle mesh of a solid object")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{name}: {int(bad.sum())} of {len(vertices)} vertices are NaN or infinite "
            f"(first at index {int(np.flatnonzero(bad)[0])}); expected finite coordinates"
        )
    out = trimesh.Trimesh(vertices=vertices.copy(), faces=np.asarray(mesh.faces).copy(), process=False)
    steps = []
    n_vertices = len(out.vertices)
    # merge_tex / merge_norm: ignore UV and normal attributes, so seams close.
    out.merge_vertices(merge_tex=True, merge_norm=True)
    if len(out.vertices) < n_vertices:
        steps.append(f"merged {n_vertices - len(out.vertices)} duplicate vertices")
    n_faces = len(out.faces)
    out.update_faces(out.nondegenerate_faces())
    out.update_faces(out.unique_faces())
    out.remove_unreferenced_vertices()
    if len(out.faces) < n_faces:
        steps.append(f"dropped {n_faces - len(out.faces)} degenerate or duplicate faces")
    if len(out.faces) == 0 or not out.area > 0:
        raise MeshError(f"{name}: mesh has zero surface area ({n_faces} degenerate faces); expected a solid object")
    return out, steps


def check_not_flat(mesh: trimesh.Trimesh, name: str) -> None:
    """Refuse a mesh whose vertices lie in one plane or line (it encloses no volume).

    Raises:
        MeshError: the smallest singular value of the centred (V, 3) vertices is at most
            1e-6 of the largest.
    """
    centred = np.asarray(mesh.vertices) - np.asarray(mesh.vertices).mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False) if len(centred) >= 3 else np.zeros(3)
    if len(sv) < 3 or not sv[2] > 1e-6 * sv[0]:
        raise MeshError(
            f"{name}: mesh is flat ({len(mesh.faces)} faces in one plane or line): it encloses no volume; "
            f"expected a solid object"
        )


def is_solid(mesh: trimesh.Trimesh) -> bool:
    """Watertight, winding-consistent and of positive volume."""
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def union_parts(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """The union of a closed mesh's bodies, or None when they do not overlap.

    Raises:
        ValueError: a body is not a closed 2-manifold.
    """
    import manifold3d as m3

    bodies = mesh.split(only_watertight=False)
    if len(bodies) < 2:
        return None
    solids = [
        m3.Manifold(m3.Mesh64(vert_properties=np.asarray(b.vertices, dtype=np.float64),
                              tri_verts=np.asarray(b.faces, dtype=np.uint64)))
        for b in bodies
    ]
    if any(s.status() != m3.Error.NoError or s.is_empty() for s in solids):
        raise ValueError("a part is not a closed 2-manifold")
    union = m3.Manifold.batch_boolean(solids, m3.OpType.Add)
    if union.volume() >= (1.0 - 1e-6) * sum(b.volume for b in bodies):
        return None  # disjoint (or nested-free) parts: the mesh is fine as it is
    out = union.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)
