"""ObjectModel: loading, repair, errors, surface points and normals, nearest distances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import effgrasp.objects as objects
from effgrasp.objects import ObjectModel, make_shape


@pytest.fixture(scope="module")
def mug() -> ObjectModel:
    return ObjectModel.from_trimesh(make_shape("mug", 0), "mug")


def test_public_names() -> None:
    for name in ["ObjectModel", "SHAPE_FAMILIES", "make_shape", "make_object", "SDFGrid"]:
        assert name in objects.__all__ and hasattr(objects, name)


def test_attributes_of_a_box() -> None:
    mesh = trimesh.creation.box(extents=[0.06, 0.04, 0.02])
    mesh.apply_translation([0.01, 0.0, 0.0])
    obj = ObjectModel.from_trimesh(mesh, "brick", n_points=1000)
    assert obj.name == "brick" and obj.mesh_path is None and obj.scale == 1.0
    assert obj.points.shape == (1000, 3) and obj.points.dtype == torch.float32
    assert obj.normals.shape == (1000, 3) and obj.normals.dtype == torch.float32
    assert obj.volume == pytest.approx(0.06 * 0.04 * 0.02, rel=1e-9)
    np.testing.assert_allclose(obj.center, [0.01, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(obj.bounds, [[-0.02, -0.02, -0.01], [0.04, 0.02, 0.01]], atol=1e-12)
    torch.testing.assert_close(obj.normals.norm(dim=1), torch.ones(1000))
    # The source mesh is not modified.
    assert mesh.bounds[1][0] == pytest.approx(0.04)


def test_default_and_large_point_counts() -> None:
    mesh = trimesh.creation.box(extents=[0.06, 0.04, 0.02])
    assert ObjectModel.from_trimesh(mesh, "b").points.shape == (objects.DEFAULT_N_POINTS, 3)
    assert ObjectModel.from_trimesh(mesh, "b", n_points=10240).points.shape == (10240, 3)


def test_points_lie_on_the_mesh(mug: ObjectModel) -> None:
    sample = mug.points[::20].double().numpy()
    _, dist, _ = trimesh.proximity.closest_point(mug.mesh, sample)
    assert dist.max() < 1e-6, f"largest distance of a surface point to the mesh: {dist.max():.2e} m"
    # The grid agrees to within its interpolation error.
    assert mug.sdf(mug.points).abs().max() < 2e-3


def test_points_are_spread_by_area() -> None:
    # A 4:1 slab: the two big faces hold 2 * 4 / (2 * 4 + 4 * 1 + ... ) of the area.
    mesh = trimesh.creation.box(extents=[0.08, 0.08, 0.02])
    obj = ObjectModel.from_trimesh(mesh, "slab", n_points=20000)
    on_big_faces = (obj.points[:, 2].abs() > 0.0099).float().mean().item()
    expected = 2 * 0.08 * 0.08 / mesh.area
    assert on_big_faces == pytest.approx(expected, abs=0.02)


def test_normals_point_outwards(mug: ObjectModel) -> None:
    step = 0.002
    outside = mug.sdf(mug.points + step * mug.normals)
    inside = mug.sdf(mug.points - step * mug.normals)
    ok = ((outside > 0) & (inside < 0)).float().mean().item()
    # Misses are points within 2 mm of an edge (the rim, the handle's joints).
    assert ok > 0.95, f"only {ok:.1%} of normals pass sdf(p + 2mm n) > 0 > sdf(p - 2mm n)"


def test_points_are_deterministic() -> None:
    mesh = make_shape("torus", 1)
    a = ObjectModel.from_trimesh(mesh, "t", seed=5)
    b = ObjectModel.from_trimesh(mesh.copy(), "t", seed=5)
    c = ObjectModel.from_trimesh(mesh, "t", seed=6)
    assert torch.equal(a.points, b.points) and torch.equal(a.normals, b.normals)
    assert not torch.equal(a.points, c.points)


def test_nearest_surface_distance_matches_brute_force(mug: ObjectModel) -> None:
    gen = torch.Generator().manual_seed(0)
    q = 0.08 * (2 * torch.rand(3, 50, 3, generator=gen) - 1)
    dist, index = mug.nearest_surface_distance(q, return_index=True)
    assert dist.shape == (3, 50) and index.shape == (3, 50) and index.dtype == torch.long
    brute = (q[..., None, :] - mug.points).norm(dim=-1)  # (3, 50, P)
    torch.testing.assert_close(dist, brute.min(dim=-1).values, atol=1e-6, rtol=0)
    torch.testing.assert_close(mug.points[index].sub(q).norm(dim=-1), dist, atol=1e-7, rtol=0)
    assert torch.equal(mug.nearest_surface_distance(q), dist)
    # The object's own points are at distance zero from the cloud.
    assert mug.nearest_surface_distance(mug.points[:100]).max() == 0.0


def test_nearest_surface_distance_chunks_and_gradients(mug: ObjectModel) -> None:
    q = (0.05 * torch.randn(4, 300, 3, generator=torch.Generator().manual_seed(1))).requires_grad_(True)
    d_cdist, i_cdist = objects.nearest_points(q, mug.points, method="cdist", chunk_elements=mug.points.shape[0] * 7)
    d_big, i_big = objects.nearest_points(q, mug.points)
    # cdist's matrix-product form may break near-ties differently; the distances agree.
    assert (i_cdist == i_big).float().mean() > 0.99
    torch.testing.assert_close(d_cdist, d_big, atol=1e-6, rtol=0)
    d_big.sum().backward()
    direction = (q - mug.points[i_big]).detach()
    torch.testing.assert_close(q.grad, direction / direction.norm(dim=-1, keepdim=True))
    q64 = q.detach().double().requires_grad_(True)
    mug.nearest_surface_distance(q64).sum().backward()
    assert q64.grad.dtype == torch.float64 and torch.isfinite(q64.grad).all()
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        mug.nearest_surface_distance(torch.zeros(4, 2))


def test_to_changes_device_and_dtype(mug: ObjectModel) -> None:
    obj = ObjectModel.from_trimesh(make_shape("box", 0), "box")
    assert obj.to("cpu", torch.float64) is obj
    assert obj.points.dtype == torch.float64 and obj.normals.dtype == torch.float64
    assert obj.sdf(torch.zeros(2, 3, dtype=torch.float64)).dtype == torch.float64


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply"])
def test_file_round_trip_with_scale(tmp_path: Path, suffix: str) -> None:
    mesh = make_shape("mug", 3)
    path = tmp_path / f"cup{suffix}"
    mesh.export(path)
    obj = ObjectModel.from_file(path, scale=2.0, n_points=256)
    assert obj.name == "cup" and obj.mesh_path == str(path) and obj.scale == 2.0
    assert obj.volume == pytest.approx(8 * mesh.volume, rel=1e-5)
    np.testing.assert_allclose(obj.mesh.extents, 2 * mesh.extents, rtol=1e-5)


def test_glb_scene_is_concatenated(tmp_path: Path) -> None:
    a = trimesh.creation.box(extents=[0.03, 0.03, 0.03])
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a", transform=trimesh.transformations.translation_matrix([-0.05, 0, 0]))
    scene.add_geometry(b, node_name="b", transform=trimesh.transformations.translation_matrix([0.05, 0, 0]))
    path = tmp_path / "pair.glb"
    scene.export(path)
    obj = ObjectModel.from_file(path)
    assert len(obj.mesh.faces) == len(a.faces) + len(b.faces)
    assert obj.volume == pytest.approx(a.volume + b.volume, rel=1e-5)
    # Node transforms were applied: one body on each side.
    d = obj.sdf(torch.tensor([[-0.05, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    assert d[0] < 0 and d[1] < 0 and d[2] > 0


def test_repairs_a_box_with_a_hole_and_inverted_winding() -> None:
    box = trimesh.creation.box(extents=[0.05, 0.04, 0.03])
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    assert not holed.is_watertight
    obj = ObjectModel.from_trimesh(holed, "holed")
    assert obj.mesh.is_watertight and obj.volume == pytest.approx(box.volume, rel=1e-9)
    inverted = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    obj = ObjectModel.from_trimesh(inverted, "inverted", n_points=512)
    assert obj.volume > 0 and obj.sdf(torch.zeros(1, 3)).item() < 0
    assert (obj.points * obj.normals).sum(dim=1).min() > 0  # outward on a centred box


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "nope.obj"
    with pytest.raises(FileNotFoundError, match="nope.obj"):
        ObjectModel.from_file(path)


@pytest.mark.parametrize(
    "name, content",
    [("notes.txt", b"hello, not a mesh\n"), ("junk.obj", b"this is not an obj file\n"), ("empty.stl", b"")],
)
def test_non_mesh_file_raises_value_error(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError, match=name):
        ObjectModel.from_file(path)


def test_point_cloud_file_raises(tmp_path: Path) -> None:
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(path)
    with pytest.raises(ValueError, match="cloud.ply.*no triangles"):
        ObjectModel.from_file(path)


@pytest.mark.parametrize(
    "vertices, faces",
    [
        ([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], [[0, 1, 2]]),  # one open triangle
        ([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]]),  # a plane
    ],
    ids=["triangle", "plane"],
)
def test_unrepairable_mesh_raises(tmp_path: Path, vertices: list, faces: list) -> None:
    path = tmp_path / "sheet.obj"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    with pytest.raises(ValueError, match=r"sheet\.obj.*(watertight|no volume)"):
        ObjectModel.from_file(path)
    with pytest.raises(ValueError, match="expected"):
        ObjectModel.from_trimesh(trimesh.Trimesh(vertices, faces, process=False), "sheet")


def test_open_tube_gets_an_inside_from_the_winding_number() -> None:
    # A cylinder without caps: two 48-edge holes that no hole filler closes exactly. Its
    # winding number is near 1 along the axis, so the proxy is a solid rod.
    tube = trimesh.creation.cylinder(radius=0.02, height=0.1, sections=48)
    walls = tube.faces[np.abs(tube.face_normals[:, 2]) < 0.5]
    obj = ObjectModel.from_trimesh(trimesh.Trimesh(tube.vertices, walls), "tube", disk_cache=False)
    assert obj.repair["status"] == "remeshed" and obj.mesh.is_watertight
    d = obj.sdf(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.03], [0.03, 0.0, 0.0]]))
    assert d[0] < -0.015 and d[1] < -0.015 and d[2] > 0.009



@pytest.mark.parametrize("family", objects.SHAPE_FAMILIES)
def test_grids_of_the_procedural_shapes_see_their_inside(family: str) -> None:
    # Mugs with 5-8 mm walls and tori included: no thin-object warning (missed_interior).
    for seed in range(3):
        obj = objects.make_object(family, seed, n_points=64, disk_cache=False)
        assert obj.check_sdf_grid() is None, obj.repair["sdf_warning"]


def test_bad_arguments_raise() -> None:
    box = trimesh.creation.box(extents=[0.05, 0.04, 0.03])
    with pytest.raises(ValueError, match="scale"):
        ObjectModel.from_trimesh(box, "b", scale=0.0)
    with pytest.raises(ValueError, match="n_points"):
        ObjectModel.from_trimesh(box, "b", n_points=0)
    with pytest.raises(ValueError, match="Trimesh"):
        ObjectModel.from_trimesh(trimesh.Trimesh(), "empty")


def test_nearest_points_tree_cache_follows_in_place_writes() -> None:
    from effgrasp.objects.surface import nearest_points

    cloud = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    q = torch.tensor([[0.9, 0.0, 0.0]])
    assert int(nearest_points(q, cloud)[1]) == 1
    cloud[1] = torch.tensor([5.0, 0.0, 0.0])  # in place: the cached tree must not answer
    assert int(nearest_points(q, cloud)[1]) == 0
    other = torch.tensor([[0.0, 0.0, 0.0], [0.95, 0.0, 0.0]])
    assert int(nearest_points(q, other)[1]) == 1


def test_compiled_kdtree_finds_the_exact_nearest_point() -> None:
    """`effgrasp.objects.kdtree` against brute force: points inside, on and far outside
    the cloud, a cloud with duplicate points, and a one-point cloud."""
    import numpy as np

    from effgrasp.objects import kdtree

    if not kdtree.available():
        pytest.skip("numba is a dependency; without it SciPy's tree serves")
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(3000, 3)) * [0.05, 0.02, 0.08], np.repeat(rng.random((40, 3)), 3, axis=0),
              np.zeros((1, 3))]
    for cloud in clouds:
        tree = kdtree.build(cloud)
        queries = np.concatenate([rng.normal(size=(500, 3)) * 0.05, cloud[:100] + 1e-4, rng.normal(size=(200, 3))])
        found = kdtree.query(tree, queries)
        brute = np.linalg.norm(queries[:, None] - cloud[None], axis=-1)
        np.testing.assert_allclose(brute[np.arange(len(queries)), found], brute.min(axis=1), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="shape"):
        kdtree.build(np.zeros((0, 3)))


def test_bucket_search_is_exact_whenever_it_says_so() -> None:
    """`kdtree.nearest_in_buckets` (the SPF's Top-K search near the surface): where it
    reports an exact answer it must be the brute-force nearest distance, it must report
    one for most queries on a surface, and none outside the grid."""
    import numba
    import numpy as np

    from effgrasp.objects import kdtree
    from effgrasp.objects.shapes import make_object

    if not kdtree.available():
        pytest.skip("numba is a dependency; without it SciPy's tree serves")

    @numba.njit
    def search(queries, lo, size, dims, start, pts):
        out = np.empty(len(queries))
        exact = np.zeros(len(queries), dtype=np.bool_)
        for q in range(len(queries)):
            out[q], exact[q] = kdtree.nearest_in_buckets(queries[q, 0], queries[q, 1], queries[q, 2], lo, size,
                                                         dims, start, pts)
        return out, exact

    rng = np.random.default_rng(1)
    cloud = make_object("mug", seed=0).points.double().numpy()
    b = kdtree.build(cloud).buckets
    near = cloud[rng.integers(0, len(cloud), 2000)] + rng.normal(size=(2000, 3)) * 0.0005  # as the Top-K lie
    queries = np.concatenate([near, rng.normal(size=(500, 3)) * 0.1])
    d2, exact = search(queries, b.lo, b.size, b.dims, b.start, b.points)
    brute = (np.linalg.norm(queries[:, None] - cloud[None], axis=-1) ** 2).min(axis=1)
    np.testing.assert_allclose(d2[exact], brute[exact], rtol=0, atol=1e-15)
    assert (d2 >= brute - 1e-15).all()  # never nearer than the truth
    assert exact[:2000].mean() > 0.9
    outside = ((queries < b.lo) | (queries >= b.lo + b.size * b.dims)).any(axis=1)
    assert outside.any() and not exact[outside].any()


def test_a_translated_object_is_the_same_object_moved(tmp_path) -> None:
    """effgrasp-sample moves a user's mesh to its centre of mass: the copy's distances,
    points and meshes are the original's moved, with no SDF rebuild."""
    import numpy as np
    import torch
    import trimesh

    from effgrasp.objects import ObjectModel

    mesh = trimesh.creation.box((0.05, 0.08, 0.12))
    mesh.apply_translation((0.2, -0.1, 0.05))
    obj = ObjectModel.from_trimesh(mesh, "box", n_points=512, cache_dir=tmp_path)
    moved = obj.translated(-obj.center)
    assert np.allclose(moved.center, 0.0, atol=1e-9) and np.allclose(obj.center, (0.2, -0.1, 0.05))
    assert torch.allclose(moved.points, obj.points - torch.as_tensor(obj.center, dtype=torch.float32), atol=1e-7)
    assert np.allclose(moved.display_mesh.bounds, obj.display_mesh.bounds - obj.center)
    queries = torch.rand(256, 3) * 0.2 - 0.1
    shift = torch.as_tensor(obj.center, dtype=torch.float32)
    assert torch.allclose(moved.sdf(queries), obj.sdf(queries + shift), atol=1e-6)
    assert moved.sdf_grid.build_seconds == obj.sdf_grid.build_seconds  # the same values, not rebuilt
    assert moved.sdf(torch.zeros(1, 3)).item() < -0.02  # the box's centre is inside
