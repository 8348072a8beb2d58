"""Procedural shapes: closed, hand-sized, centred, reproducible; signs on non-convex ones."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from effgrasp.objects import SHAPE_FAMILIES, ObjectModel, make_object, make_shape
from effgrasp.objects.shapes import GRASP_WIDTH_M, MAX_EXTENT_M, MIN_EXTENT_M

REQUIRED = {"box", "cylinder", "sphere", "capsule", "ellipsoid", "convex_hull", "mug", "torus", "l_shape"}


def check_shape(mesh: trimesh.Trimesh, label: str) -> None:
    assert mesh.is_watertight and mesh.is_winding_consistent, f"{label} is not a closed, consistent surface"
    # Files merge vertices on loading; the shape must survive that too.
    assert trimesh.Trimesh(mesh.vertices, mesh.faces, process=True).is_watertight, f"{label} breaks on merge"
    assert mesh.volume > 0, f"{label} has volume {mesh.volume}"
    ext = mesh.extents
    assert MIN_EXTENT_M <= ext.max() <= MAX_EXTENT_M, f"{label} largest extent {ext.max() * 100:.1f} cm"
    assert ext.min() <= GRASP_WIDTH_M, f"{label} smallest extent {ext.min() * 100:.1f} cm"
    assert np.abs(mesh.center_mass).max() < 1e-6, f"{label} centre of mass {mesh.center_mass}"


def test_required_families_exist() -> None:
    assert REQUIRED <= set(SHAPE_FAMILIES)
    assert isinstance(SHAPE_FAMILIES, tuple)


@pytest.mark.parametrize("family", SHAPE_FAMILIES)
def test_family_is_closed_sized_and_centred(family: str) -> None:
    for seed in range(8):
        check_shape(make_shape(family, seed), f"{family}/{seed}")


@pytest.mark.parametrize("family", SHAPE_FAMILIES)
def test_family_is_reproducible(family: str) -> None:
    a, b = make_shape(family, 11), make_shape(family, 11)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert not np.array_equal(make_shape(family, 12).extents, a.extents)
    assert a.metadata["effgrasp_shape"]["family"] == family


def test_families_draw_unrelated_numbers() -> None:
    # Same seed, different family: the box's and the cylinder's sizes must not be tied.
    boxes = np.array([make_shape("box", s).extents.max() for s in range(6)])
    cylinders = np.array([make_shape("cylinder", s).extents.max() for s in range(6)])
    assert abs(np.corrcoef(boxes, cylinders)[0, 1]) < 0.99


def test_unknown_family_lists_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown shape family 'teapot'.*mug.*torus"):
        make_shape("teapot", 0)


def test_make_object() -> None:
    obj = make_object("capsule", 4, n_points=128)
    assert isinstance(obj, ObjectModel) and obj.name == "capsule_4" and obj.points.shape == (128, 3)
    np.testing.assert_array_equal(obj.mesh.vertices, make_shape("capsule", 4).vertices)


def canonical(mesh: trimesh.Trimesh, points: list[list[float]]) -> torch.Tensor:
    """Canonical-frame points moved by the shape's centring shift."""
    shift = np.asarray(mesh.metadata["effgrasp_shape"]["shift"])
    return torch.as_tensor(np.asarray(points) + shift, dtype=torch.float32)


@pytest.mark.parametrize("seed", [0, 7])
def test_mug_signs(seed: int) -> None:
    obj = make_object("mug", seed)
    p = obj.mesh.metadata["effgrasp_shape"]["params"]
    r, h, wall, bottom = p["radius"], p["height"], p["wall"], p["bottom"]
    ring, tube = p["handle_ring"], p["handle_tube"]
    q = canonical(
        obj.mesh,
        [
            [-(r - wall / 2), 0.0, h / 2],  # in the wall, opposite the handle
            [0.0, r - wall / 2, 0.7 * h],  # in the wall, side
            [0.0, 0.0, bottom / 2],  # in the base
            [r + ring, 0.0, h / 2],  # in the handle's tube, its far point
            [0.0, 0.0, 0.6 * h],  # in the cavity, on the axis
            [0.5 * (r - wall), 0.0, 0.9 * h],  # in the cavity, near the rim
            [r + 0.5 * (ring - tube), 0.0, h / 2],  # in the handle's hole
            [0.0, 0.0, 1.2 * h],  # above the mug
        ],
    )
    d = obj.sdf(q)
    assert (d[:4] < 0).all() and (d[4:] > 0).all(), d
    # The cavity is a few cm from the walls, not just "outside". (Measured off the axis:
    # on it the SDF has a kink, where trilinear interpolation is a few mm low.)
    off_axis = obj.sdf(canonical(obj.mesh, [[-0.5 * (r - wall), 0.0, 0.6 * h]]))
    assert off_axis.item() == pytest.approx(0.5 * (r - wall), abs=1e-3)


def test_torus_signs() -> None:
    obj = make_object("torus", 2)
    p = obj.mesh.metadata["effgrasp_shape"]["params"]
    big, small = p["major_radius"], p["minor_radius"]
    q = canonical(
        obj.mesh,
        [
            [0.0, 0.0, 0.0],  # the hole's centre
            [big, 0.0, 0.0],  # on the tube's centre-line
            [0.0, -big, 0.0],
            [big + 1.5 * small, 0.0, 0.0],  # just outside the rim
            [0.5 * (big - small), 0.0, 0.0],  # in the hole, off the centre
            [big + 0.5 * small, 0.0, 0.0],  # in the tube, off the centre-line
        ],
    )
    d = obj.sdf(q)
    assert d[0] > 0 and d[1] < 0 and d[2] < 0 and d[3] > 0, d
    # Closed forms away from the medial axes (where the SDF has kinks).
    assert d[4].item() == pytest.approx(0.5 * (big - small), abs=1e-3)
    assert d[5].item() == pytest.approx(-0.5 * small, abs=1e-3)


def test_l_shape_inner_corner_is_outside() -> None:
    obj = make_object("l_shape", 1)
    p = obj.mesh.metadata["effgrasp_shape"]["params"]
    t, depth = p["thickness"], p["depth"]
    q = canonical(
        obj.mesh,
        [
            [t + 0.01, depth / 2, t + 0.01],  # in the inner corner, outside both bars
            [t / 2, depth / 2, t / 2],  # where the bars meet
            [0.8 * p["long_arm"], depth / 2, t / 2],  # in the long bar
        ],
    )
    d = obj.sdf(q)
    assert d[0] > 0 and d[1] < 0 and d[2] < 0, d


@pytest.mark.slow
@pytest.mark.parametrize("family", SHAPE_FAMILIES)
def test_many_seeds_are_closed_and_sized(family: str) -> None:
    for seed in range(300):
        check_shape(make_shape(family, seed), f"{family}/{seed}")


# Volumes (cm^3) of seed 0, recorded when the families were written. A change means the
# synthetic dataset's objects changed: bump a dataset version, then update these.
SEED0_VOLUME_CM3 = {
    "box": 598.2087,
    "cylinder": 284.7057,
    "sphere": 155.0619,
    "capsule": 347.2479,
    "ellipsoid": 37.0205,
    "convex_hull": 318.2158,
    "mug": 167.2253,
    "torus": 126.4469,
    "l_shape": 171.3145,
}


@pytest.mark.parametrize("family", sorted(SEED0_VOLUME_CM3))
def test_seed0_shapes_have_not_drifted(family: str) -> None:
    assert make_shape(family, 0).volume * 1e6 == pytest.approx(SEED0_VOLUME_CM3[family], abs=1e-3)
