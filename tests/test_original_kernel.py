"""The compiled search behind DGA's original energy forms (`effgrasp.energy.original_kernel`).

It must give the terms of the k-d tree search over every hand point: same nearest cloud
points, and only skip points that could change neither term.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from effgrasp.benchmarks.energy import near_states, random_states
from effgrasp.energy import PhysicsEnergy, kernels, original_kernel, terms
from effgrasp.hand import ShadowHand
from effgrasp.objects.shapes import make_object

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is a dependency; without it the kernel is off")


@pytest.fixture(scope="module")
def hand() -> ShadowHand:
    return ShadowHand(n_surface_points=2048)


@pytest.fixture(scope="module", params=["mug", "torus", "box", "duck"])
def shape(request):
    if request.param == "duck":  # a real mesh (pybullet_data), whose normals DGA's sign reads as they come
        import pybullet_data

        from effgrasp.objects import ObjectModel

        return ObjectModel.from_file(Path(pybullet_data.getDataPath()) / "duck.obj", scale=0.05)
    return make_object(request.param, seed=0)


def _posed(hand: ShadowHand, obj, which: str):
    """`HandPoints` of the energy benchmark's state sets, (4, 64) states of 2048 points."""
    h = random_states(hand, 256, seed=2).reshape(4, 64, -1) if which == "random" else near_states(hand, obj, 4, 64, seed=2)
    with torch.no_grad():
        return hand.point_sets(h)


def _points(hand: ShadowHand, obj, which: str) -> torch.Tensor:
    """(4, 64, 2048, 3) hand points of the energy benchmark's state sets."""
    return _posed(hand, obj, which).surface


def _truth(obj, pts: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest-point distance and DGA's signed value (p - x) . n of every point."""
    cloud, normals = obj.points.double().numpy(), obj.normals.double().numpy()
    flat = pts.reshape(-1, 3).double().numpy()
    dist, at = cKDTree(cloud).query(flat, k=1)
    signed = ((flat - cloud[at]) * normals[at]).sum(-1)
    return dist.reshape(pts.shape[:-1]), signed.reshape(pts.shape[:-1])


@pytest.mark.parametrize("which", ["near", "random"])
def test_terms_equal_the_search_over_every_point(hand: ShadowHand, shape, which: str) -> None:
    posed = _posed(hand, shape, which)
    pts = posed.surface
    index = original_kernel.cloud_index(shape.points, shape.normals)
    erf, spf = original_kernel.original_terms(hand.cluster_layout(), posed.link_rotations, posed.link_translations,
                                              index, 0.02)
    erf, spf = erf.reshape(pts.shape[:-2]), spf.reshape(pts.shape[:-2])
    dist, near = terms.nearest_point_distance(pts, shape.points)
    ref_erf = terms.erf_original(pts, shape.points, shape.normals, nearest=near)
    ref_spf = terms.spf_original(pts, shape.points, 0.02, distance=dist)
    assert float(ref_erf.max()) > 0.005, "the states should include penetrating hands"
    assert torch.allclose(erf, ref_erf, atol=1e-7, rtol=0)
    assert torch.allclose(spf, ref_spf, atol=1e-7, rtol=0)


@pytest.mark.parametrize("use", [(True, True), (True, False), (False, True)])
@pytest.mark.parametrize("which", ["near", "random"])
def test_skipped_points_could_change_neither_term(hand: ShadowHand, shape, which: str, use) -> None:
    """A skipped point must be >= the SPF threshold from every cloud point (when the SPF is
    on) and on the outer side of its nearest point's tangent plane (when the ERF is on);
    a searched point must get its exact nearest point."""
    erf, spf = use
    pts = _points(hand, shape, which)
    index = original_kernel.cloud_index(shape.points, shape.normals)
    found = original_kernel.nearest_or_skip(pts, index, 0.02, erf=erf, spf=spf).numpy()
    dist, signed = _truth(shape, pts)
    skipped = found < 0
    assert skipped.mean() > 0.3, "most far points should be skipped"
    if spf:
        assert (dist[skipped] >= 0.02).all()
    if erf:
        assert (signed[skipped] >= 0).all()
    cloud = shape.points.double().numpy()
    got = np.linalg.norm(pts.double().numpy()[~skipped] - cloud[found[~skipped]], axis=-1)
    np.testing.assert_allclose(got, dist[~skipped], rtol=0, atol=1e-12)  # ties may pick another point


@pytest.mark.parametrize("which", ["near", "far"])
def test_candidate_lists_hold_the_nearest_point_of_any_point_in_their_cell(shape, which: str) -> None:
    index = original_kernel.cloud_index(shape.points, shape.normals)
    field = getattr(index, which)
    rng = np.random.default_rng(0)
    counts = np.diff(field.offsets)
    listed = np.flatnonzero(counts > 0)
    cells = rng.choice(listed, size=2000)
    n = field.bound.shape[0]
    corner = np.stack([cells // (n * n), (cells // n) % n, cells % n], axis=-1)
    p = field.lo + (corner + rng.random((cells.size, 3))) * field.size  # anywhere in the cell
    dist, _ = cKDTree(index.tree.points).query(p, k=1)
    best = np.array([np.linalg.norm(index.tree.points[field.candidates[field.offsets[c]:field.offsets[c + 1]]] - q,
                                    axis=-1).min() for c, q in zip(cells, p)])
    np.testing.assert_allclose(best, dist, rtol=0, atol=1e-12)
    if which == "near":
        assert counts[listed].mean() < 16, "near the surface a cell's list should be short"


def test_a_cloud_gets_its_index_once_searched_enough(monkeypatch) -> None:
    obj = make_object("cylinder", seed=3)
    monkeypatch.setattr(original_kernel, "BUILD_AFTER_QUERIES", 1000)
    assert original_kernel.index_when_worth_it(obj.points, obj.normals, 600) is None
    index = original_kernel.index_when_worth_it(obj.points, obj.normals, 600)
    assert isinstance(index, original_kernel.CloudIndex)
    assert original_kernel.index_when_worth_it(obj.points, obj.normals, 1) is index
    other = make_object("cylinder", seed=4)  # another cloud counts from zero
    assert original_kernel.index_when_worth_it(other.points, other.normals, 600) is None


def test_energy_values_and_gradients_match_the_scipy_search(hand: ShadowHand) -> None:
    obj = make_object("mug", seed=0)
    h = near_states(hand, obj, 2, 64, seed=4)
    fast, slow = PhysicsEnergy(variant="original"), PhysicsEnergy(variant="original", fused=False)
    original_kernel.cloud_index(obj.points, obj.normals)  # built: every call takes it
    assert fast._original_index(hand, obj, h) is not None and slow._original_index(hand, obj, h) is None
    with torch.no_grad():
        a, b = fast(hand, obj, h), slow(hand, obj, h)
    for name in ("erf", "spf", "srf", "total"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=1e-7, rtol=0), name
    grads = []
    for energy in (fast, slow):
        x = h.clone().requires_grad_(True)
        energy(hand, obj, x).total.sum().backward()
        grads.append(x.grad)
    assert grads[0].abs().sum() > 0
    torch.testing.assert_close(grads[0], grads[1], atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("kwargs", [{"use_erf": False}, {"use_spf": False}, {"spf_threshold": 0.05}])
def test_term_switches_and_threshold_match_the_search_over_every_point(hand: ShadowHand, kwargs: dict) -> None:
    """The compiled search's skips (cell codes, whole sub-spheres) depend on which terms
    are on and on the SPF threshold: each setting must still give the terms of the
    search over every point."""
    from energy_reference import reference_energy

    obj = make_object("mug", seed=0)
    original_kernel.cloud_index(obj.points, obj.normals)  # built: the call takes it
    h = torch.cat([near_states(hand, obj, 2, 32, seed=6).reshape(64, -1), random_states(hand, 64, seed=6)])
    energy = PhysicsEnergy(variant="original", **kwargs)
    assert energy._original_index(hand, obj, h) is not None
    with torch.no_grad():
        new, old = energy(hand, obj, h), reference_energy(energy, hand, obj, h)
    for name in ("erf", "spf", "total"):
        assert torch.allclose(getattr(new, name), getattr(old, name), atol=1e-7, rtol=0), (kwargs, name)
