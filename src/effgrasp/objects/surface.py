"""Surface point clouds of meshes and nearest-point queries against them."""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from . import kdtree

__all__ = ["cloud_tree", "nearest_points", "sample_surface"]


def sample_surface(mesh: trimesh.Trimesh, n_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sample points uniformly by area on a mesh, with their faces' outward normals.

    Written out here rather than calling ``trimesh.sample`` so that the points for a
    (mesh, n_points, seed) stay the same across trimesh versions.

    Args:
        mesh: triangle mesh with outward winding.
        n_points: number of points N.
        seed: seed of the numpy generator.

    Returns:
        points: (N, 3) float64 array on the surface.
        normals: (N, 3) float64 array of unit outward face normals.
    """
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    rng = np.random.default_rng(seed)
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    cdf = np.cumsum(areas)
    face = np.searchsorted(cdf, rng.random(n_points) * cdf[-1], side="right")
    face = np.minimum(face, len(areas) - 1)  # guards the u == 1.0 edge of the float range
    # Uniform barycentric coordinates: fold the unit square's upper half onto the lower.
    uv = rng.random((n_points, 2))
    flip = uv.sum(axis=1) > 1.0
    uv[flip] = 1.0 - uv[flip]
    tri = np.asarray(mesh.triangles, dtype=np.float64)[face]  # (N, 3 corners, 3)
    points = tri[:, 0] + uv[:, :1] * (tri[:, 1] - tri[:, 0]) + uv[:, 1:] * (tri[:, 2] - tri[:, 0])
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[face]
    return points, normals


_TREES: dict[tuple, tuple[torch.Tensor, object]] = {}


def cloud_tree(points: torch.Tensor):
    """The k-d tree of a cloud (compiled `kdtree.KDTree` where numba runs, else SciPy's),
    kept for the guidance's many calls on one object's cloud (building it costs ~1-10 ms,
    a tenth of an energy call). Keyed on the tensor's storage, version counter (bumped by
    in-place writes) and shape; the entry holds the tensor itself, so its storage cannot
    be freed and reused by another cloud while the entry lives."""
    key = (points.data_ptr(), points._version, tuple(points.shape), str(points.dtype), str(points.device))
    entry = _TREES.get(key)
    if entry is None:
        if len(_TREES) >= 8:
            _TREES.pop(next(iter(_TREES)))
        cloud = points.detach().double().cpu().numpy()
        entry = _TREES[key] = (points, kdtree.build(cloud) if kdtree.available() else cKDTree(cloud))
    return entry[1]


def nearest_points(
    queries: torch.Tensor, points: torch.Tensor, method: str = "auto", chunk_elements: int = 1 << 24
) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance from each query to its nearest point of a cloud, and that point's index.

    The search is a k-d tree on the CPU (the compiled `effgrasp.objects.kdtree` where
    numba runs, else SciPy's) and chunked ``torch.cdist`` elsewhere (``chunk_elements``
    query-point pairs at a time, not B*N*P). Measured on the 2-core CPU, 512,000
    queries against 4,096 points: SciPy's tree 0.32 s, cdist 4.9 s. Either way the
    returned distance is recomputed exactly from the chosen point, so it is accurate
    near zero and differentiable w.r.t. both inputs.

    Args:
        queries: (..., 3) floating tensor.
        points: (P, 3) tensor (moved to the queries' device and dtype).
        method: "kdtree", "cdist", or "auto" (k-d tree on the CPU, cdist elsewhere).
        chunk_elements: largest number of query-point pairs held at once by cdist.

    Returns:
        distance: (...) tensor, dtype of ``queries``.
        index: (...) int64 tensor into ``points``.
    """
    if points.ndim != 2 or points.shape[-1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points must have shape (P, 3) with P >= 1, got {tuple(points.shape)}")
    if method not in ("auto", "kdtree", "cdist"):
        raise ValueError(f"method must be 'auto', 'kdtree' or 'cdist', got {method!r}")
    if method == "auto":
        method = "kdtree" if queries.device.type == "cpu" else "cdist"
    points = points.to(device=queries.device, dtype=queries.dtype)
    flat = queries.reshape(-1, 3)
    with torch.no_grad():  # the search needs no graph; the exact distance below has one
        if flat.shape[0] == 0:
            index = torch.zeros(0, dtype=torch.long, device=flat.device)
        elif method == "kdtree":
            tree, asked = cloud_tree(points), flat.detach().double().cpu().numpy()
            if isinstance(tree, kdtree.KDTree):
                found = kdtree.query(tree, asked, threads=torch.get_num_threads())
            else:
                _, found = tree.query(asked, k=1, workers=-1)
            index = torch.from_numpy(np.asarray(found, dtype=np.int64)).to(flat.device)
        else:
            step = max(1, chunk_elements // points.shape[0])
            chunks = [torch.cdist(flat[i : i + step], points).argmin(dim=-1) for i in range(0, flat.shape[0], step)]
            index = torch.cat(chunks)
    distance = torch.linalg.vector_norm(flat - points[index], dim=-1)
    return distance.view(queries.shape[:-1]), index.view(queries.shape[:-1])
