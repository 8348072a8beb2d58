"""Cleaning a source mesh and telling (or making) it a solid: the cheap rungs of
:func:`effgrasp.objects.repair.repair_mesh`'s ladder.

:func:`clean_mesh` merges vertices *by position* (OBJ files split a vertex at every UV
seam and normal crease) and drops degenerate and duplicate faces; :func:`check_not_flat`
refuses a mesh in one plane or line before any work; :func:`is_solid` is the test every
proxy passes (watertight, winding-consistent, positive volume); :func:`inward_shells`
tells a valid hollow solid (a sealed can: its inner shell faces inward) from parts to
unite; :func:`union_parts` unites a closed mesh's overlapping bodies with manifold3d (an
exact boolean on closed 2-manifolds), so that a point inside any part is inside;
:func:`outer_solid` is a valid solid as a hand can meet it, its sealed insides filled.
"""

from __future__ import annotations

import numpy as np
import trimesh

from effgrasp.errors import MeshError

__all__ = ["check_not_flat", "clean_mesh", "inward_shells", "is_solid", "open_edges", "outer_solid", "union_parts"]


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


def _solids(bodies: list[trimesh.Trimesh]) -> list:
    """Each closed body as a manifold3d Manifold, wound outward whatever its own orientation.

    Raises:
        ValueError: a body is not a closed 2-manifold.
    """
    import manifold3d as m3

    solids = []
    for body in bodies:
        faces = np.asarray(body.faces)
        if body.volume < 0:
            faces = faces[:, ::-1]
        solid = m3.Manifold(m3.Mesh64(vert_properties=np.asarray(body.vertices, dtype=np.float64),
                                      tri_verts=np.ascontiguousarray(faces, dtype=np.uint64)))
        if solid.status() != m3.Error.NoError or solid.is_empty():
            raise ValueError("a part is not a closed 2-manifold")
        solids.append(solid)
    return solids


def inward_shells(mesh: trimesh.Trimesh) -> tuple[int, bool]:
    """How many of a closed, consistently wound mesh's shells are cavities, and whether
    the mesh is a valid solid as it is.

    A shell wound inward (negative volume) inside another shell is a cavity: a hollow
    can is an outer shell facing out and an inner one facing in. The mesh is a valid
    solid as it is when its winding number is 0 or 1 everywhere: no two shells cross,
    and each shell separates a region of winding number 0 from one of 1 (an inward shell
    lies in material, an outward one in empty space). ``fix_normals(multibody=True)``
    would turn the cavities outward, and the union of the parts would then fill them.

    Args:
        mesh: watertight, winding-consistent mesh.

    Returns:
        (cavities, valid): the number of inward shells that lie inside another shell
        (0 when no shell faces inward; then nothing is computed), and whether the
        winding number is 0 or 1 everywhere (decided from exact manifold3d
        intersections of the shells, pair by pair).

    Raises:
        ValueError: a shell is not a closed 2-manifold.
    """
    if mesh.body_count < 2:  # one shell (a vertex-graph count, ~10x cheaper than splitting)
        return 0, bool(mesh.volume > 0)
    shells = mesh.split(only_watertight=False)
    signs = np.array([1 if s.volume > 0 else -1 for s in shells])
    if len(shells) < 2 or (signs > 0).all():
        return 0, bool((signs > 0).all())
    solids = _solids(shells)
    volumes = np.array([s.volume() for s in solids])
    bounds = np.array([s.bounds for s in shells])  # (k, 2, 3)
    inside = np.zeros((len(shells), len(shells)), dtype=bool)  # inside[i, j]: shell i lies in shell j
    crossing = False
    for i in range(len(shells)):
        for j in range(i + 1, len(shells)):
            if (bounds[i, 0] > bounds[j, 1]).any() or (bounds[j, 0] > bounds[i, 1]).any():
                continue  # boxes apart: disjoint
            common = (solids[i] ^ solids[j]).volume()
            tolerance = 1e-6 * min(volumes[i], volumes[j])
            if common <= tolerance:
                continue
            if common < min(volumes[i], volumes[j]) - tolerance:
                crossing = True
            elif volumes[i] < volumes[j]:
                inside[i, j] = True
            else:
                inside[j, i] = True
    cavities = int(((signs < 0) & inside.any(axis=1)).sum())
    outside_winding = inside.astype(np.int64) @ signs  # winding number just outside each shell
    binary = ((outside_winding == 0) & (signs > 0)) | ((outside_winding == 1) & (signs < 0))
    return cavities, bool(not crossing and binary.all())


def outer_solid(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """The solid a hand can meet: `mesh` without the shells inside its other shells.

    A sealed can's cavity (and a ball loose in it) cannot be reached without passing
    through the wall, so for contact it is material: a fingertip in it is as deep in the
    object as its distance to the outer surface, not outside. The SDF grid, the surface
    cloud and the simulator's convex parts are of this solid; mass and inertia stay the
    proxy's (the can is as light as its walls).

    Args:
        mesh: a valid solid (watertight, consistently wound, its winding number 0 or 1
            everywhere: every proxy of :func:`effgrasp.objects.repair.repair_mesh`).

    Returns:
        (solid, dropped): `mesh` itself when no shell lies inside another (one body, or
        bodies wound outward only, which a valid solid keeps apart), else a new mesh of
        the outermost shells; and the number of shells dropped.
    """
    if mesh.body_count < 2:  # a vertex-graph count, ~100x cheaper than splitting
        return mesh, 0
    shells = mesh.split(only_watertight=False)
    if all(s.volume > 0 for s in shells):
        return mesh, 0
    import igl  # imported here: only hollow meshes need it

    # The shells of a valid solid do not cross, so one of a shell's vertices tells
    # whether it lies in another (its winding number there is +-1, sign by orientation).
    probes = np.array([s.vertices[0] for s in shells], dtype=np.float64)
    inside = np.zeros(len(shells), dtype=bool)
    for j, shell in enumerate(shells):
        winding = igl.fast_winding_number(np.asarray(shell.vertices, dtype=np.float64),
                                          np.asarray(shell.faces, dtype=np.int64), probes)
        winding[j] = 0.0
        inside |= np.abs(winding) > 0.5
    if not inside.any():
        return mesh, 0
    outer = [s for s, hidden in zip(shells, inside) if not hidden]
    return trimesh.util.concatenate(outer), int(inside.sum())


def union_parts(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """The union of a closed mesh's bodies, or None when they do not overlap.

    The union is manifold3d's mesh with its coincident vertices merged (trimesh's
    ``process=True``, 1e-8 m) where that leaves it a closed solid, else as manifold3d
    made it: where one part's vertex lies within float rounding of another's face (a
    GLB's float32 or an OFF's digits leave parts ~1e-9 m apart where an OBJ's 8
    decimals make them meet), the union has edges ~1e-9 m long, and merging their ends
    makes its edges non-manifold.

    Raises:
        ValueError: a body is not a closed 2-manifold.
    """
    import manifold3d as m3

    if mesh.body_count < 2:
        return None
    bodies = mesh.split(only_watertight=False)
    if len(bodies) < 2:
        return None
    union = m3.Manifold.batch_boolean(_solids(bodies), m3.OpType.Add)
    if union.volume() >= (1.0 - 1e-6) * sum(b.volume for b in bodies):
        return None  # disjoint (or nested-free) parts: the mesh is fine as it is
    out = union.to_mesh64()
    vertices, faces = np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts)
    merged = trimesh.Trimesh(vertices, faces, process=True)
    return merged if is_solid(merged) else trimesh.Trimesh(vertices, faces, process=False)
