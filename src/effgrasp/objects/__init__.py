"""Object geometry: meshes, surface point clouds, signed distance fields, procedural shapes.

Everything is in metres. ``ObjectModel`` is the one type the energies, the networks and
the simulator read; ``effgrasp.objects.shapes`` makes reproducible household-sized meshes.
"""

from effgrasp.objects.loading import MESH_SUFFIXES, load_mesh, make_watertight
from effgrasp.objects.model import DEFAULT_N_POINTS, ObjectModel
from effgrasp.objects.sdf import SDFGrid, default_cache_dir, mesh_hash
from effgrasp.objects.shapes import SHAPE_FAMILIES, make_object, make_shape
from effgrasp.objects.surface import nearest_points, sample_surface

__all__ = [
    "DEFAULT_N_POINTS",
    "MESH_SUFFIXES",
    "SHAPE_FAMILIES",
    "ObjectModel",
    "SDFGrid",
    "default_cache_dir",
    "load_mesh",
    "make_object",
    "make_shape",
    "make_watertight",
    "mesh_hash",
    "nearest_points",
    "sample_surface",
]
