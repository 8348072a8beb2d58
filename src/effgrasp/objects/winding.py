"""The ``remeshed`` rung of :func:`effgrasp.objects.repair.repair_mesh`: a closed proxy of
any triangle soup from its generalized winding number.

The winding number of the merged surface (libigl's fast winding number, Barnes-Hut on the
triangle soup; Jacobson et al. 2013, Barill et al. 2018) is taken on a regular grid, its
0.5 level set is extracted by marching cubes (libigl) and the result is decimated (libigl,
edge collapses) to at most ``target_faces`` faces. The winding number is what makes open
meshes have an inside: a cup without its bottom still encloses its wall, a box with a
missing face is still a box. A surface with no inside gives no level set and is refused.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import trimesh

from effgrasp.errors import MeshError
from effgrasp.objects.cleaning import is_solid

if TYPE_CHECKING:
    from effgrasp.objects.repair import RepairSettings

__all__ = ["winding_number_proxy"]


def winding_number_proxy(
    mesh: trimesh.Trimesh, settings: RepairSettings, name: str
) -> tuple[trimesh.Trimesh, float, bool]:
    """Marching cubes on the 0.5 level set of the winding number.

    Args:
        mesh: the cleaned source mesh, in metres.
        settings: grid spacing (`RepairSettings.spacing_for`) and ``target_faces``.
        name: file or object name for error messages.

    Returns:
        (proxy, grid spacing in metres, whether it was decimated); the proxy is closed,
        outward-wound and of positive volume.

    Raises:
        MeshError: the winding number stays below 0.5 everywhere (an open or flat
            sheet), or the level set is not a closed solid.
    """
    import igl

    lower, upper = mesh.bounds
    h = settings.spacing_for(upper - lower)
    lo = lower - 2.5 * h  # >= 2 empty layers on every side, so the level set closes
    n = (np.ceil((upper + 2.5 * h - lo) / h).astype(np.int64) + 1)
    # Long thin triangles (revolved profiles, CAD fans) make the Barnes-Hut near field
    # exact for most queries: splitting edges longer than 8 grid steps leaves the winding
    # number unchanged (it is a sum over triangles) and made a 2,100-face mug 5x faster.
    V, F = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=8 * h)
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    axes = [lo[i] + h * np.arange(n[i]) for i in range(3)]
    winding = np.empty(int(np.prod(n)), dtype=np.float64)
    # z-slabs of ~1M nodes bound the query memory; S[x + nx * (y + ny * z)] is igl's order.
    slab = max(1, int(1_000_000 // (n[0] * n[1])))
    yy, xx = np.meshgrid(axes[1], axes[0], indexing="ij")
    for z0 in range(0, n[2], slab):
        zs = axes[2][z0 : z0 + slab]
        q = np.empty((len(zs), n[1], n[0], 3))
        q[..., 0], q[..., 1], q[..., 2] = xx, yy, zs[:, None, None]
        start = z0 * n[0] * n[1]
        winding[start : start + q[..., 0].size] = igl.fast_winding_number(V, F, q.reshape(-1, 3))
    if not (winding > 0.5).any():
        raise MeshError(
            f"{name}: mesh encloses no volume (its generalized winding number stays below 0.5 everywhere: "
            f"an open or flat sheet); expected a solid object"
        )
    zz, yy3, xx3 = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    nodes = np.stack([xx3.ravel(), yy3.ravel(), zz.ravel()], axis=1)
    del zz, yy3, xx3
    verts, faces, _ = igl.marching_cubes(winding, nodes, int(n[0]), int(n[1]), int(n[2]), 0.5)
    del nodes
    proxy = trimesh.Trimesh(verts, faces, process=True)
    if proxy.volume < 0:
        proxy.invert()
    decimated = False
    if len(proxy.faces) > settings.target_faces:
        U, G, _, _ = igl.decimate(np.asfortranarray(proxy.vertices), np.asfortranarray(proxy.faces, dtype=np.int32),
                                  settings.target_faces)
        smaller = trimesh.Trimesh(U, G, process=True)
        if is_solid(smaller):  # edge collapses can pinch: keep the full proxy then
            proxy, decimated = smaller, True
    # One orientation for the whole level set: marching cubes winds every shell of it the same
    # way, so a cavity's shell faces into the cavity; turning each shell outward
    # (multibody=True) would fill the cavity and count its volume twice.
    trimesh.repair.fix_normals(proxy)
    if not is_solid(proxy):
        raise MeshError(
            f"{name}: its winding-number proxy is not a closed solid (volume {proxy.volume:.3g} m^3, "
            f"{len(proxy.faces)} faces at {1000 * h:.2f} mm): the mesh encloses almost nothing at this scale; "
            f"expected a solid object (a scene or a sheet is not one)"
        )
    return proxy, h, decimated
