"""SDF grid: closed forms (sphere, box), the outside-the-box branch, gradients, caching,
and the warning for a grid that misses a thin object's inside."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
import trimesh

from effgrasp.objects import ObjectModel, SDFGrid

SPHERE_R = 0.04
BOX_HALF = np.array([0.04, 0.025, 0.015])
MARGIN = 0.02


@pytest.fixture(scope="module")
def sphere() -> ObjectModel:
    # Subdivision 4: the facets sit at most ~0.03 mm inside the true sphere.
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=SPHERE_R)
    return ObjectModel.from_trimesh(mesh, "sphere", sdf_resolution=64, sdf_margin=MARGIN)


@pytest.fixture(scope="module")
def box() -> ObjectModel:
    mesh = trimesh.creation.box(extents=2 * BOX_HALF)
    return ObjectModel.from_trimesh(mesh, "box", sdf_resolution=64, sdf_margin=MARGIN)


def box_sdf(p: np.ndarray) -> np.ndarray:
    """Closed-form SDF of the axis-aligned box of half-extents BOX_HALF."""
    q = np.abs(p) - BOX_HALF
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def points_in_box(lo: np.ndarray, hi: np.ndarray, n: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.as_tensor(lo + (hi - lo) * rng.random((n, 3)), dtype=torch.float32)


def test_sphere_matches_closed_form_inside_grid(sphere: ObjectModel) -> None:
    grid = sphere.sdf_grid
    p = points_in_box(grid.lower, grid.upper, 50_000)
    expected = np.linalg.norm(p.double().numpy(), axis=1) - SPHERE_R
    err = np.abs(sphere.sdf(p).double().numpy() - expected)
    assert err.max() < 1e-3, f"largest |sdf - (|p| - r)| = {err.max() * 1e3:.3f} mm"
    assert np.median(err) < 1e-4, f"median error {np.median(err) * 1e3:.3f} mm"


def test_box_matches_closed_form_inside_grid(box: ObjectModel) -> None:
    grid = box.sdf_grid
    p = points_in_box(grid.lower, grid.upper, 50_000, seed=1)
    err = np.abs(box.sdf(p).double().numpy() - box_sdf(p.double().numpy()))
    assert err.max() < 1e-3, f"largest |sdf - box closed form| = {err.max() * 1e3:.3f} mm"


def test_signs_inside_and_outside(box: ObjectModel) -> None:
    p = torch.tensor([[0.0, 0.0, 0.0], [0.035, 0.02, 0.01], [0.05, 0.0, 0.0], [0.0, 0.0, 0.03]])
    d = box.sdf(p)
    assert d[0] < 0 and d[1] < 0 and d[2] > 0 and d[3] > 0, d


def test_outside_padded_box_is_upper_bound_and_continuous(sphere: ObjectModel, box: ObjectModel) -> None:
    # On the axes the formula |p - c| + grid(c) is exact for a sphere.
    far = torch.tensor([[1.0, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 0.2]])
    expected = far.norm(dim=1) - SPHERE_R
    assert torch.allclose(sphere.sdf(far), expected, atol=1e-3), (sphere.sdf(far), expected)
    # Off the axes it is positive and never below the true distance.
    rng = np.random.default_rng(2)
    direction = rng.normal(size=(2000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    p = torch.as_tensor(direction * rng.uniform(0.1, 2.0, size=(2000, 1)), dtype=torch.float32)
    est = box.sdf(p).double().numpy()
    true = box_sdf(p.double().numpy())
    assert (est > 0).all()
    assert (est >= true - 1e-3).all(), f"largest under-estimate {(true - est).max() * 1e3:.3f} mm"
    # Continuous across the box faces: just inside and just outside agree.
    upper = torch.as_tensor(box.sdf_grid.upper, dtype=torch.float64)
    face = torch.tensor([[upper[0].item(), 0.01, 0.005]], dtype=torch.float64)
    step = torch.tensor([[1e-5, 0.0, 0.0]], dtype=torch.float64)
    assert abs(box.sdf(face - step).item() - box.sdf(face + step).item()) < 1e-4


def test_gradient_points_along_the_normal(sphere: ObjectModel) -> None:
    rng = np.random.default_rng(3)
    direction = rng.normal(size=(500, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # Half near the surface inside the grid, half far outside the padded box.
    radius = np.concatenate([rng.uniform(0.03, 0.055, 250), rng.uniform(0.2, 1.0, 250)])[:, None]
    p = torch.as_tensor(direction * radius, dtype=torch.float32).requires_grad_(True)
    sphere.sdf(p).sum().backward()
    grad = p.grad
    assert torch.isfinite(grad).all()
    cosine = torch.nn.functional.cosine_similarity(grad, p.detach(), dim=1)
    assert cosine[:250].min() > 0.99, f"near the surface: smallest cosine(grad, radial) = {cosine[:250].min():.4f}"
    # Outside the padded box the estimate is an upper bound whose gradient mixes the
    # direction to the box with the grid's gradient at the box: away from the object,
    # but not radial.
    assert cosine[250:].min() > 0.8, f"far away: smallest cosine(grad, radial) = {cosine[250:].min():.4f}"


def test_shapes_dtypes_and_empty_queries(box: ObjectModel) -> None:
    p = torch.zeros(2, 3, 5, 3, dtype=torch.float64)
    out = box.sdf(p)
    assert out.shape == (2, 3, 5) and out.dtype == torch.float64
    assert box.sdf(torch.zeros(0, 3)).shape == (0,)
    assert box.sdf(torch.zeros(3)).shape == ()


@pytest.mark.parametrize("shape", [(10, 2), (4,), (5, 3, 4)])
def test_bad_query_shape_raises(box: ObjectModel, shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        box.sdf(torch.zeros(shape))


def test_integer_query_raises(box: ObjectModel) -> None:
    with pytest.raises(TypeError, match="floating"):
        box.sdf(torch.zeros(4, 3, dtype=torch.long))


def test_disk_cache_round_trip(tmp_path, box: ObjectModel) -> None:
    built = SDFGrid.from_mesh(box.mesh, resolution=16, margin=MARGIN, cache_dir=tmp_path)
    files = list((tmp_path / "sdf").iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz", files  # no temp file left behind
    again = SDFGrid.from_mesh(box.mesh, resolution=16, margin=MARGIN, cache_dir=tmp_path)
    assert again.build_seconds == 0.0 and built.build_seconds > 0.0
    assert torch.equal(again.values, built.values)
    np.testing.assert_array_equal(again.lower, built.lower)
    # Other settings are other keys, not a stale hit.
    SDFGrid.from_mesh(box.mesh, resolution=17, margin=MARGIN, cache_dir=tmp_path)
    assert len(list((tmp_path / "sdf").iterdir())) == 2


def test_corrupt_cache_file_is_rebuilt(tmp_path, box: ObjectModel) -> None:
    SDFGrid.from_mesh(box.mesh, resolution=16, margin=MARGIN, cache_dir=tmp_path)
    (cached,) = (tmp_path / "sdf").iterdir()
    cached.write_bytes(b"not a grid")
    rebuilt = SDFGrid.from_mesh(box.mesh, resolution=16, margin=MARGIN, cache_dir=tmp_path)
    assert rebuilt.build_seconds > 0.0
    assert SDFGrid.load(cached).values.shape == (16, 16, 16)
    with pytest.raises(ValueError, match="not an effgrasp SDF grid"):
        SDFGrid.load(tmp_path / "missing.npz")


def test_default_disk_cache_follows_env(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("EFFGRASP_CACHE", str(tmp_path / "env-cache"))
    mesh = trimesh.creation.box(extents=[0.05, 0.04, 0.03])
    ObjectModel.from_trimesh(mesh, "a", sdf_resolution=10, disk_cache=False).sdf(torch.zeros(1, 3))
    assert not (tmp_path / "env-cache").exists()
    ObjectModel.from_trimesh(mesh, "a", sdf_resolution=10).sdf(torch.zeros(1, 3))
    assert len(list((tmp_path / "env-cache" / "sdf").glob("*.npz"))) == 1


def test_unwritable_cache_warns_and_still_answers(tmp_path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    mesh = trimesh.creation.box(extents=[0.05, 0.04, 0.03])
    obj = ObjectModel.from_trimesh(mesh, "a", sdf_resolution=10, cache_dir=blocker)
    with pytest.warns(RuntimeWarning, match="could not cache"):
        assert obj.sdf(torch.zeros(1, 3)).item() < 0


def test_object_uses_cache_dir(tmp_path) -> None:
    mesh = trimesh.creation.box(extents=[0.05, 0.04, 0.03])
    ObjectModel.from_trimesh(mesh, "a", sdf_resolution=12, cache_dir=tmp_path).sdf(torch.zeros(1, 3))
    second = ObjectModel.from_trimesh(mesh, "b", sdf_resolution=12, cache_dir=tmp_path)
    second.sdf(torch.zeros(1, 3))
    assert second.sdf_grid.build_seconds == 0.0


def test_bad_grid_settings_raise() -> None:
    mesh = trimesh.creation.box(extents=[0.05, 0.04, 0.03])
    with pytest.raises(ValueError, match="margin"):
        SDFGrid.from_mesh(mesh, resolution=8, margin=0.0)
    with pytest.raises(ValueError, match="resolution"):
        SDFGrid.from_mesh(mesh, resolution=(8, 8))


@pytest.mark.gpu
def test_cuda_query_matches_cpu(box: ObjectModel) -> None:
    p = points_in_box(box.sdf_grid.lower - 0.05, box.sdf_grid.upper + 0.05, 10_000)
    on_gpu = box.sdf(p.cuda())
    assert on_gpu.device.type == "cuda"
    torch.testing.assert_close(on_gpu.cpu(), box.sdf(p), atol=1e-6, rtol=0)


def test_benchmark_runs_and_is_json() -> None:
    import json

    from effgrasp.benchmarks import sdf as bench

    out = bench.run(n_queries=20_000, resolution=16, repeats=1, builds=1, n_accuracy=500)
    json.dumps(out)
    for key in ["sdf_build_s", "sdf_queries_per_s", "n_queries", "grid_resolution", "device"]:
        assert key in out, key
    assert out["n_queries"] == 20_000 and out["grid_resolution"] == [16, 16, 16] and out["sdf_queries_per_s"] > 0
    # A 16^3 grid (7 mm spacing) cannot resolve the mug's 5-8 mm wall: no accuracy check here.
    assert 0.0 <= out["near_surface_sign_agreement"] <= 1.0


def test_lipschitz_bound_holds_inside_outside_and_across_the_box(sphere: ObjectModel, box: ObjectModel) -> None:
    """The energies' culling relies on |sdf(p) - sdf(q)| <= L |p - q| everywhere (issue 12)."""
    for obj in (sphere, box):
        grid = obj.sdf_grid
        lip = grid.lipschitz
        assert 1.0 < lip < 3 ** 0.5 + 1e-2  # exact node distances: at most sqrt(3), up to rounding
        p = points_in_box(grid.lower - 0.06, grid.upper + 0.06, 20_000)
        q = p + 0.01 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1))
        gap = (obj.sdf(p) - obj.sdf(q)).abs() - lip * (p - q).norm(dim=-1)
        assert float(gap.max()) <= 1e-6
        # The bound is per cell (issue 12): check the field's gradient at many points,
        # which random pairs rarely align with; it reaches most of the bound somewhere.
        x = points_in_box(grid.lower - 0.02, grid.upper + 0.02, 200_000).requires_grad_(True)
        (grad,) = torch.autograd.grad(obj.sdf(x).sum(), x)
        steepest = float(grad.norm(dim=-1).max())
        assert steepest <= lip + 1e-4, (steepest, lip)
        assert steepest >= 0.75 * lip, (steepest, lip)


def test_grid_error_bound_against_exact_distances(sphere: ObjectModel) -> None:
    from effgrasp.energy.cull import grid_error
    from effgrasp.objects.sdf import exact_signed_distance

    grid = sphere.sdf_grid
    p = points_in_box(grid.lower, grid.upper, 5_000)
    exact = torch.from_numpy(exact_signed_distance(sphere.mesh, p.double().numpy())).float()
    assert float((sphere.sdf(p) - exact).abs().max()) <= grid_error(sphere) + 1e-6


def test_a_grid_that_misses_a_thin_plate_warns_once(tmp_path, caplog: pytest.LogCaptureFixture) -> None:
    # A closed 10 x 10 cm plate 0.5 mm thick: no node of the 64^3 grid (spacing 2.5 mm
    # across, 0.96 mm through) lies inside it, so the field is positive all through it
    # and the penetration energy is blind to a hand cutting through it.
    plate = trimesh.creation.box(extents=[0.1, 0.1, 0.0005])
    centre = torch.zeros(1, 3)
    for attempt in range(2):  # built, then read from the disk cache: checked both times
        obj = ObjectModel.from_trimesh(plate, "plate", n_points=256, cache_dir=tmp_path)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="effgrasp.objects.model"):
            assert obj.sdf(centre).item() > 0
            obj.sdf(centre)
            obj.translated([0.01, 0.0, 0.0]).sdf(centre)
        messages = [r.getMessage() for r in caplog.records]
        assert len(messages) == 1, messages
        assert messages[0].startswith("plate: its SDF grid (64 x 64 x 64 nodes") and "sdf_resolution" in messages[0]
        assert " 0% of its volume" in messages[0] and obj.repair["sdf_warning"] == messages[0]
    # What the message says to do: more nodes through the plate.
    finer = ObjectModel.from_trimesh(plate, "plate", n_points=256, disk_cache=False, sdf_resolution=(64, 64, 256))
    assert finer.check_sdf_grid() is None and finer.repair["sdf_warning"] is None
    assert finer.sdf(centre).item() < 0


def test_missed_interior_is_quiet_for_walls_the_grid_resolves(box: ObjectModel) -> None:
    from effgrasp.objects.sdf import missed_interior

    assert missed_interior(box.sdf_grid, box.mesh, "box") is None
    # A sealed can with 2 mm walls at ~2.5 mm spacing: nodes still fall in its walls.
    outer = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    inner = trimesh.creation.cylinder(radius=0.038, height=0.096, sections=64)
    inner.invert()
    can = ObjectModel.from_trimesh(trimesh.util.concatenate([outer, inner]), "can", n_points=256, disk_cache=False)
    assert can.check_sdf_grid() is None
