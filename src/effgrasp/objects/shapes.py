"""Procedural household-sized objects, reproducible from (family, seed).

Every shape is watertight, in metres, sized for one hand (largest extent 3-20 cm, smallest
at most 10 cm), in a canonical orientation (axes of revolution along +z), and translated
so that its centre of mass (uniform density) is the origin.

Booleans (mug, L-shape) use manifold3d, whose results are closed 2-manifolds by
construction; trimesh's own boolean engines need Blender or OpenSCAD, which are not here.

Each mesh carries ``mesh.metadata["effgrasp_shape"]``: the family, the seed, the sampled
parameters (metres, in the canonical frame) and ``shift``, the translation that moved the
centre of mass to the origin (a canonical point ``p`` is at ``p + shift``).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import manifold3d as m3
import numpy as np
import trimesh

from effgrasp.objects.model import ObjectModel

__all__ = ["MAX_EXTENT_M", "MIN_EXTENT_M", "SHAPE_FAMILIES", "make_object", "make_shape"]

# Largest extent of every shape lies in [MIN_EXTENT_M, MAX_EXTENT_M]; its smallest extent
# is at most GRASP_WIDTH_M, so some pair of faces fits between thumb and fingers.
MIN_EXTENT_M = 0.03
MAX_EXTENT_M = 0.20
GRASP_WIDTH_M = 0.10

_SECTIONS = 48  # segments around circles: ~0.1 mm chord error at a 4 cm radius
_SPHERE_SUBDIVISIONS = 3  # 1,280 faces


def _box(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    extents = np.array([rng.uniform(0.04, 0.18), rng.uniform(0.03, 0.10), rng.uniform(0.02, 0.08)])
    return trimesh.creation.box(extents=extents), {"extents": extents.tolist()}


def _cylinder(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    radius, height = rng.uniform(0.015, 0.045), rng.uniform(0.04, 0.20)
    return trimesh.creation.cylinder(radius=radius, height=height, sections=_SECTIONS), {
        "radius": radius,
        "height": height,
    }


def _sphere(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    radius = rng.uniform(0.02, 0.05)
    return trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=radius), {"radius": radius}


def _capsule(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    radius, length = rng.uniform(0.015, 0.035), rng.uniform(0.03, 0.12)
    # trimesh's height is the distance between the two hemisphere centres.
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[_SECTIONS, _SECTIONS // 2])
    return mesh, {"radius": radius, "length": length}


def _ellipsoid(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    axes = np.array([rng.uniform(0.025, 0.09), rng.uniform(0.015, 0.05), rng.uniform(0.015, 0.05)])
    mesh = trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=1.0)
    mesh.apply_scale(axes)
    return mesh, {"semi_axes": axes.tolist()}


def _convex_hull(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    n = int(rng.integers(12, 40))
    scales = np.array([rng.uniform(0.02, 0.08), rng.uniform(0.015, 0.05), rng.uniform(0.015, 0.05)])
    cloud = rng.normal(size=(n, 3)) * scales
    mesh = trimesh.convex.convex_hull(cloud)
    # Gaussian clouds have no hard size; rescale so the largest extent is drawn directly,
    # then shrink the rare near-isotropic hull until its thinnest side fits a hand.
    target = rng.uniform(0.05, 0.16)
    factor = min(target / float(np.max(mesh.extents)), 0.09 / float(np.min(mesh.extents)))
    mesh.apply_scale(factor)
    return mesh, {"n_points": n, "largest_extent": float(np.max(mesh.extents))}


def _mug(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    radius = rng.uniform(0.03, 0.045)  # outer radius of the cup
    height = rng.uniform(0.08, 0.12)
    wall = rng.uniform(0.005, 0.008)
    bottom = rng.uniform(0.006, 0.01)
    ring = rng.uniform(0.25, 0.32) * height  # handle: torus centre-line radius
    tube = rng.uniform(0.0045, 0.0065)  # handle: tube radius
    # The cup: a U-shaped (r, z) profile revolved about z, base at z = 0.
    profile = m3.CrossSection(
        [[(0.0, 0.0), (radius, 0.0), (radius, height), (radius - wall, height), (radius - wall, bottom), (0.0, bottom)]]
    )
    # Turned by half a segment so no vertex column of the cup lies in the handle's plane
    # (y = 0): there the two meshes' vertices would cross 1e-10 m apart, and trimesh's
    # vertex merging (on every load) would fuse them into non-manifold edges.
    half_segment = 180.0 / (_SECTIONS * 2)
    cup = profile.revolve(circular_segments=_SECTIONS * 2).rotate((0.0, 0.0, half_segment))
    # The handle: a torus in the x-z plane centred on the outer wall at mid-height, half
    # of it outside the cup. Its inner half is cut back to the middle of the wall, so the
    # cut lies inside the wall and no faces of the union coincide.
    handle = (
        m3.CrossSection.circle(tube, circular_segments=24)
        .translate((ring, 0.0))
        .revolve(circular_segments=_SECTIONS)
        .rotate((90.0, 0.0, 0.0))
        .translate((radius, 0.0, height / 2))
    )
    core = m3.Manifold.cylinder(
        height=height, radius_low=radius - wall / 2, circular_segments=_SECTIONS * 2
    ).rotate((0.0, 0.0, half_segment))
    mug = cup + (handle - core)
    params = {
        "radius": radius,
        "height": height,
        "wall": wall,
        "bottom": bottom,
        "handle_ring": ring,
        "handle_tube": tube,
    }
    return _from_manifold(mug), params


def _torus(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    major, minor = rng.uniform(0.03, 0.06), rng.uniform(0.008, 0.02)
    mesh = trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=_SECTIONS, minor_sections=24)
    return mesh, {"major_radius": major, "minor_radius": minor}


def _l_shape(rng: np.random.Generator) -> tuple[trimesh.Trimesh, dict]:
    long_arm, short_arm = rng.uniform(0.08, 0.16), rng.uniform(0.05, 0.12)
    thickness, depth = rng.uniform(0.015, 0.035), rng.uniform(0.02, 0.05)
    # Two bars sharing the corner at the origin: one along +x, one along +z.
    horizontal = m3.Manifold.cube((long_arm, depth, thickness))
    vertical = m3.Manifold.cube((thickness, depth, short_arm))
    params = {"long_arm": long_arm, "short_arm": short_arm, "thickness": thickness, "depth": depth}
    return _from_manifold(horizontal + vertical), params


def _from_manifold(solid: m3.Manifold) -> trimesh.Trimesh:
    out = solid.to_mesh64()
    return trimesh.Trimesh(
        vertices=np.asarray(out.vert_properties[:, :3], dtype=np.float64),
        faces=np.asarray(out.tri_verts, dtype=np.int64),
        process=True,
    )


_BUILDERS: dict[str, Callable[[np.random.Generator], tuple[trimesh.Trimesh, dict]]] = {
    "box": _box,
    "cylinder": _cylinder,
    "sphere": _sphere,
    "capsule": _capsule,
    "ellipsoid": _ellipsoid,
    "convex_hull": _convex_hull,
    "mug": _mug,
    "torus": _torus,
    "l_shape": _l_shape,
}

SHAPE_FAMILIES: tuple[str, ...] = tuple(_BUILDERS)


def make_shape(family: str, seed: int) -> trimesh.Trimesh:
    """Build the shape of ``family`` drawn with ``seed``; same vertices on every call.

    Args:
        family: one of :data:`SHAPE_FAMILIES`.
        seed: any non-negative int.

    Returns:
        A watertight mesh in metres with its centre of mass at the origin.

    Raises:
        ValueError: unknown family.
    """
    if family not in _BUILDERS:
        raise ValueError(f"unknown shape family {family!r}; known families: {', '.join(SHAPE_FAMILIES)}")
    # The family's CRC joins the seed so that e.g. box 3 and cylinder 3 draw unrelated numbers.
    rng = np.random.default_rng([zlib.crc32(family.encode()), int(seed)])
    mesh, params = _BUILDERS[family](rng)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        # A builder bug, not bad input: say which shape so it can be reproduced.
        raise RuntimeError(f"shape {family!r} seed {seed} came out open or inside-out; this is a bug")
    shift = -np.asarray(mesh.center_mass, dtype=np.float64)
    mesh.apply_translation(shift)
    mesh.metadata["effgrasp_shape"] = {"family": family, "seed": int(seed), "params": params, "shift": shift.tolist()}
    return mesh


def make_object(family: str, seed: int, **kwargs) -> ObjectModel:
    """:class:`ObjectModel` of :func:`make_shape` ``(family, seed)``, named ``"{family}_{seed}"``.

    Args:
        family: one of :data:`SHAPE_FAMILIES`.
        seed: shape seed; also the default seed of the surface sampling.
        **kwargs: keyword arguments of :meth:`ObjectModel.from_trimesh` (``scale``,
            ``n_points``, ``sdf_resolution``, ``device``, ...).
    """
    kwargs.setdefault("seed", seed)
    name = kwargs.pop("name", f"{family}_{seed}")
    return ObjectModel.from_trimesh(make_shape(family, seed), name=name, **kwargs)
