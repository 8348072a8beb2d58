"""Watertight proxies of real-world meshes: pybullet_data's open meshes and synthetic defects.

Every defect is made from a closed shape whose exact SDF is known, so the proxy's SDF
can be checked against the truth: signs on points known to be inside and outside, and
distances to within the proxy's grid spacing.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import torch
import trimesh

from effgrasp.errors import MeshError
from effgrasp.objects import ObjectModel, make_shape
from effgrasp.objects.check import check_mesh, format_check
from effgrasp.objects.repair import RepairSettings, repair_mesh
from effgrasp.objects.sdf import exact_signed_distance
from effgrasp.objects.surface import sample_surface

DATA = Path(pybullet_data.getDataPath())
# Coarser than the default (finer of 1 mm and extent / 128) to keep the suite fast; the
# tolerances below scale with it.
SETTINGS = RepairSettings(spacing_m=1.2e-3)


def _shell(mesh: trimesh.Trimesh, n: int = 3000, band: float = 0.02, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points within ``band`` of a closed mesh's surface and their exact signed distances."""
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    p = rng.uniform(lo - band, hi + band, size=(8 * n, 3))
    d = exact_signed_distance(mesh, p)
    keep = np.abs(d) < band
    return p[keep][:n], d[keep][:n]


def _punch(mesh: trimesh.Trimesh, centres: list[np.ndarray], radius: float) -> trimesh.Trimesh:
    keep = np.ones(len(mesh.faces), dtype=bool)
    for c in centres:
        keep &= np.linalg.norm(mesh.triangles_center - c, axis=1) > radius
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def _model(mesh: trimesh.Trimesh, name: str, **kwargs) -> ObjectModel:
    return ObjectModel.from_trimesh(mesh, name, n_points=1024, disk_cache=False, repair_settings=SETTINGS, **kwargs)


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=[0.06, 0.04, 0.08]).subdivide().subdivide().subdivide()


def _sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=0.035)


def _assert_sdf_agrees(obj: ObjectModel, truth: trimesh.Trimesh, tolerance_m: float,
                       exclude: list[np.ndarray] = (), exclude_radius: float = 0.0) -> None:
    """Signs of the proxy's exact SDF agree with the truth's wherever the truth is farther
    than the tolerance from the surface, and distances agree to the tolerance."""
    p, d = _shell(truth)
    keep = np.ones(len(p), dtype=bool)
    for c in exclude:  # a hole's cap is the proxy's choice, not a defect of it
        keep &= np.linalg.norm(p - c, axis=1) > exclude_radius
    p, d = p[keep], d[keep]
    proxy = exact_signed_distance(obj.mesh, p)
    clear = np.abs(d) > tolerance_m
    wrong = np.flatnonzero(np.sign(proxy[clear]) != np.sign(d[clear]))
    assert wrong.size == 0, f"{wrong.size} of {clear.sum()} sign disagreements, e.g. at {p[clear][wrong[:3]]}"
    err = np.abs(proxy - d)
    assert err.max() <= tolerance_m, f"largest distance error {1e3 * err.max():.3f} mm > {1e3 * tolerance_m:.3f} mm"
    # The grid the energies query adds its own interpolation error (64^3 nodes, ~2 mm).
    grid = obj.sdf(torch.as_tensor(p, dtype=torch.float32)).numpy()
    assert np.abs(grid - d).max() <= tolerance_m + 1.5e-3


# -- pybullet_data's meshes, open as shipped -------------------------------------------

@pytest.mark.parametrize(
    "path, scale, status",
    [("duck.obj", 0.1, "merged"), ("soccerball.obj", 0.1, "merged"), ("cube.obj", 0.05, "merged")],
)
def test_pybullet_meshes_that_close_when_merged_by_position(path: str, scale: float, status: str) -> None:
    source = trimesh.load(DATA / path, force="mesh", process=False)
    assert not source.is_watertight  # UV seams split the vertices
    obj = ObjectModel.from_file(DATA / path, scale=scale, n_points=1024, disk_cache=False)
    assert obj.repair["status"] == status and obj.mesh.is_watertight
    assert obj.repair["hausdorff_mm"] < 1e-6  # merging moves nothing
    assert len(obj.mesh.faces) == len(source.faces)
    assert len(obj.display_mesh.vertices) == len(source.vertices)  # the source as given, for display
    on_surface, normals = sample_surface(obj.mesh, 500, seed=1)
    inside = exact_signed_distance(obj.mesh, on_surface - 0.002 * normals)
    outside = exact_signed_distance(obj.mesh, on_surface + 0.002 * normals)
    assert np.mean(inside < 0) > 0.97 and np.mean(outside > 0) > 0.97


@pytest.fixture(scope="module")
def pybullet_mug(tmp_path_factory) -> ObjectModel:
    cache = tmp_path_factory.mktemp("cache")
    return ObjectModel.from_file(DATA / "objects" / "mug.obj", n_points=2048, cache_dir=cache)


def test_pybullet_mug_is_remeshed_close_to_its_surface(pybullet_mug: ObjectModel) -> None:
    obj, r = pybullet_mug, pybullet_mug.repair
    assert r["status"] == "remeshed" and r["open_edges"] > 0 and "open or non-manifold" in r["reason"]
    assert obj.mesh.is_watertight and obj.mesh.is_winding_consistent
    # The proxy's surface lies within about one grid step of the source everywhere, but
    # for the handle's ends that the source buries inside the body.
    assert r["spacing_mm"] <= 1.0
    assert r["proxy_to_original_mm"] <= 1.5 * r["spacing_mm"]
    assert r["exposed_original_to_proxy_mm"] <= 1.5 * r["spacing_mm"]
    assert 0 < r["buried_source_fraction"] < 0.02
    # The SDF is ~0 on the exposed source surface and positive 5 mm outside the box.
    source_points, _ = sample_surface(obj.display_mesh, 2000, seed=0)
    sdf = obj.sdf(torch.as_tensor(source_points, dtype=torch.float32)).numpy()
    assert np.mean(np.abs(sdf) < 2.5e-3) > 0.98
    corner = torch.as_tensor(obj.mesh.bounds[1] + 0.005, dtype=torch.float32)
    assert obj.sdf(corner[None]).item() > 0.005


def test_proxy_is_cached_per_content_and_scale(tmp_path: Path) -> None:
    holed = _punch(_sphere(), [np.array([0.0, 0.0, 0.035])], 0.01)
    first = ObjectModel.from_trimesh(holed, "s", n_points=256, cache_dir=tmp_path, repair_settings=SETTINGS)
    again = ObjectModel.from_trimesh(holed, "s", n_points=256, cache_dir=tmp_path, repair_settings=SETTINGS)
    assert not first.repair["cached"] and again.repair["cached"]
    np.testing.assert_array_equal(first.mesh.vertices, again.mesh.vertices)
    assert len(list((tmp_path / "proxy").glob("*.npz"))) == 1 and not list((tmp_path / "proxy").glob("*.tmp"))
    scaled = ObjectModel.from_trimesh(holed, "s", scale=1.5, n_points=256, cache_dir=tmp_path, repair_settings=SETTINGS)
    assert not scaled.repair["cached"] and scaled.volume == pytest.approx(1.5**3 * first.volume, rel=0.03)
    assert len(list((tmp_path / "proxy").glob("*.npz"))) == 2


# -- synthetic defects of closed shapes --------------------------------------------------

@pytest.mark.parametrize("shape", ["box", "sphere"])
def test_punched_holes_keep_inside_and_outside(shape: str) -> None:
    closed = _box() if shape == "box" else _sphere()
    v = closed.vertices
    centres = [v[np.argmax(v[:, 2])], v[np.argmin(v[:, 0])]]
    holed = _punch(closed, centres, 0.01)
    obj = _model(holed, f"{shape}_holed")
    assert obj.repair["status"] == "remeshed"
    _assert_sdf_agrees(obj, closed, tolerance_m=SETTINGS.spacing_m, exclude=centres, exclude_radius=0.03)
    assert obj.volume == pytest.approx(closed.volume, rel=0.05)


def test_box_with_a_missing_face_is_still_a_box() -> None:
    box = trimesh.creation.box(extents=[0.07, 0.05, 0.2])  # a cereal box
    top = np.flatnonzero(box.face_normals[:, 2] > 0.9)
    open_box = trimesh.Trimesh(box.vertices, np.delete(box.faces, top, axis=0), process=False)
    obj = _model(open_box, "cereal")
    assert obj.repair["status"] == "merged"  # a quad hole: filled exactly
    assert obj.volume == pytest.approx(box.volume, rel=1e-9)
    _assert_sdf_agrees(obj, box, tolerance_m=1e-6)


def test_cup_without_a_bottom_still_has_an_inside() -> None:
    cup = make_shape("mug", 3)
    bottom = cup.triangles_center[:, 2] < cup.bounds[0, 2] + 1e-4
    assert bottom.sum() > 4
    obj = _model(trimesh.Trimesh(cup.vertices, cup.faces[~bottom], process=False), "bottomless")
    assert obj.repair["status"] == "remeshed"
    # Points inside the cup's wall stay inside; the hollow stays outside.
    _assert_sdf_agrees(obj, cup, tolerance_m=SETTINGS.spacing_m,
                       exclude=[np.array([*cup.centroid[:2], cup.bounds[0, 2]])], exclude_radius=0.06)


def test_flipped_faces_are_rewound() -> None:
    closed = make_shape("mug", 0)
    faces = closed.faces.copy()
    flip = np.random.default_rng(0).random(len(faces)) < 0.3
    faces[flip] = faces[flip][:, ::-1]
    obj = _model(trimesh.Trimesh(closed.vertices, faces, process=False), "flipped")
    assert obj.repair["status"] == "merged" and "fixed the winding" in obj.repair["steps"]
    _assert_sdf_agrees(obj, closed, tolerance_m=1e-6)


def test_vertices_split_at_uv_seams_are_merged(tmp_path: Path) -> None:
    closed = _sphere()
    # Every face with its own three vertices and UVs, as a textured OBJ export has them.
    split = trimesh.Trimesh(closed.triangles.reshape(-1, 3), np.arange(3 * len(closed.faces)).reshape(-1, 3),
                            process=False)
    uv = np.random.default_rng(0).random((len(split.vertices), 2))
    split.visual = trimesh.visual.TextureVisuals(uv=uv)
    path = tmp_path / "seams.obj"
    split.export(path)
    assert "vt " in path.read_text()
    obj = ObjectModel.from_file(path, n_points=512, disk_cache=False)
    assert obj.repair["status"] == "merged" and obj.repair["hausdorff_mm"] < 1e-3
    assert len(obj.mesh.vertices) == len(closed.vertices)
    _assert_sdf_agrees(obj, closed, tolerance_m=1e-6)


def test_millimetre_mesh_warns_and_scales(caplog: pytest.LogCaptureFixture) -> None:
    closed = _box()
    in_mm = trimesh.Trimesh(closed.vertices * 1000.0, closed.faces, process=False)
    with caplog.at_level(logging.WARNING, logger="effgrasp"):
        wrong = _model(in_mm, "box_mm")
    assert "largest extent 80 m" in wrong.repair["size_warning"]
    assert "millimetres" in caplog.text and "object_scale=0.001" in caplog.text
    with pytest.raises(MeshError, match="box_mm.*object_scale=0.001"):
        _model(in_mm, "box_mm", size_check="error")
    right = _model(in_mm, "box_mm", scale=0.001)
    assert right.repair["size_warning"] is None and right.volume == pytest.approx(closed.volume, rel=1e-9)
    _assert_sdf_agrees(right, closed, tolerance_m=1e-6)


def test_overlapping_components_are_united() -> None:
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.04])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.025)
    ball.apply_translation([0.03, 0.0, 0.0])
    both = trimesh.util.concatenate([box, ball])
    obj = _model(both, "pair")
    assert obj.repair["status"] == "merged" and "united overlapping parts" in obj.repair["steps"]
    assert obj.volume < box.volume + ball.volume - 1e-6
    # Inside either part is inside, including the overlap where the other's surface runs.
    p = torch.tensor([[-0.02, 0.0, 0.0], [0.045, 0.0, 0.0], [0.028, 0.0, 0.0], [0.03, 0.0, 0.018]])
    assert (obj.sdf(p) < 0).all()
    # Outside, the union's SDF is min of the parts' exact SDFs.
    pts, _ = _shell(box)
    truth = np.minimum(exact_signed_distance(box, pts), exact_signed_distance(ball, pts))
    out = truth > 1e-3
    np.testing.assert_allclose(exact_signed_distance(obj.mesh, pts[out]), truth[out], atol=1e-6)



def test_parts_a_float_rounding_apart_are_united() -> None:
    # A box with a ball centred on its top face: the ball's equator vertices lie on the
    # face, and 1e-9 m below it once a GLB's float32 (or an OFF's digits) rounds them.
    # The union then has ~1e-9 m edges; merging their ends broke it, and the
    # overlapping mesh was kept as "closed" (362 cm^3, +20 mm at the box's centre).
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.1])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    ball.apply_translation([0.0, 0.0, 0.05])
    equator = np.abs(ball.vertices[:, 2] - 0.05) < 1e-12
    assert equator.sum() >= 8
    vertices = ball.vertices.copy()
    vertices[equator, 2] -= 1e-9
    both = trimesh.util.concatenate([box, trimesh.Trimesh(vertices, ball.faces, process=False)])
    obj = _model(both, "rounded")
    exact = _model(trimesh.util.concatenate([box, ball]), "exact")
    assert obj.repair["status"] == "merged" and obj.repair["steps"] == ["united overlapping parts"]
    assert obj.volume == pytest.approx(exact.volume, rel=1e-6) and obj.volume < box.volume + ball.volume - 1e-5
    assert obj.mesh.is_watertight and obj.mesh.is_winding_consistent
    inside = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.04], [0.0, 0.0, 0.06], [0.02, 0.02, 0.045]])
    assert (exact_signed_distance(obj.mesh, inside) < 0).all()
    assert obj.sdf(torch.zeros(1, 3)).item() == pytest.approx(-0.024, abs=1e-3)


def test_a_union_that_is_not_a_solid_goes_to_the_remesh(monkeypatch: pytest.MonkeyPatch) -> None:
    import effgrasp.objects.repair as repair

    box = trimesh.creation.box(extents=[0.06, 0.04, 0.04])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.025)
    ball.apply_translation([0.03, 0.0, 0.0])
    broken = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)  # a union with a hole
    monkeypatch.setattr(repair, "union_parts", lambda mesh: broken)
    obj = _model(trimesh.util.concatenate([box, ball]), "pair")
    assert obj.repair["status"] == "remeshed" and "union" in obj.repair["reason"]
    assert exact_signed_distance(obj.mesh, np.array([[0.028, 0.0, 0.0]]))[0] < 0  # the overlap is inside


def _can(outer_radius: float = 0.04, height: float = 0.1, wall: float = 0.002) -> tuple[trimesh.Trimesh, ...]:
    """A sealed can with `wall`-thick walls: its outer shell, its inner shell (facing
    inward), and the two as one mesh."""
    outer = trimesh.creation.cylinder(radius=outer_radius, height=height, sections=64)
    inner = trimesh.creation.cylinder(radius=outer_radius - wall, height=height - 2 * wall, sections=64)
    inner.invert()
    return outer, inner, trimesh.util.concatenate([outer, inner])


def test_a_hollow_solid_keeps_its_cavity() -> None:
    outer, inner, can = _can()
    assert can.is_watertight and can.is_winding_consistent and can.volume > 0
    obj = _model(can, "can")
    # It was "merged: united overlapping parts", 501.8 cm^3, -38 mm in the cavity.
    assert obj.repair["status"] == "closed" and obj.repair["steps"] == []
    assert obj.volume == pytest.approx(outer.volume + inner.volume, rel=1e-9)  # inner.volume < 0
    np.testing.assert_array_equal(obj.mesh.faces, can.faces)
    wall, cavity = np.array([[0.039, 0.0, 0.0], [0.0, 0.0, 0.049]]), np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.03]])
    assert (exact_signed_distance(obj.mesh, wall) < 0).all()
    np.testing.assert_allclose(exact_signed_distance(obj.mesh, cavity), [0.038, 0.008], atol=2e-4)
    # For contact the cavity is material: no hand reaches it but through the wall, so the
    # SDF reads the depth below the outer surface there (it read +36 mm at the centre,
    # and the penetration energy was blind to a fingertip through the wall).
    assert obj.repair["sealed_shells"] == 1
    assert obj.solid.volume == pytest.approx(outer.volume, rel=1e-9)
    sdf = obj.sdf(torch.as_tensor(np.concatenate([cavity, wall]), dtype=torch.float32)).numpy()
    np.testing.assert_allclose(sdf, [-0.040, -0.010, -0.001, -0.001], atol=obj.sdf_grid.spacing.max())
    assert obj.repair["sdf_warning"] is None  # 2 mm walls, but the grid sees the filled solid
    # The cloud is of the outer surface: no point on the cavity's wall.
    np.testing.assert_allclose(exact_signed_distance(outer, obj.points.double().numpy()), 0.0, atol=1e-6)
    moved = obj.translated([0.1, 0.0, 0.0])  # effgrasp-sample's centring keeps the filled solid
    assert moved.solid.volume == pytest.approx(outer.volume, rel=1e-9) and moved.volume == pytest.approx(obj.volume)
    assert moved.sdf(torch.tensor([[0.1, 0.0, 0.0]])).item() == pytest.approx(sdf[0], abs=1e-6)


def test_a_solid_without_cavities_is_its_own_outer_solid() -> None:
    box = trimesh.creation.box(extents=[0.03, 0.03, 0.03])
    apart = box.copy()
    apart.apply_translation([0.06, 0.0, 0.0])
    for mesh in (box, trimesh.util.concatenate([box, apart])):
        obj = _model(mesh, "boxes")
        assert obj.solid is obj.mesh and obj.repair["sealed_shells"] == 0



def test_the_remesh_keeps_a_cavity() -> None:
    # A sealed can with 5 mm walls and a hole in its outer shell (its inner shell intact):
    # remeshed. The level set's inner shell faces into the cavity; it was turned outward,
    # which counted the cavity's volume twice (845 cm^3 for this 156 cm^3 can).
    outer, inner, can = _can(wall=0.005)
    lid = (can.face_normals[:, 2] > 0.9) & (can.triangles_center[:, 2] > 0.049) & (can.triangles_center[:, 0] > 0.02)
    assert 0 < lid.sum() < 20  # a sector of the lid
    holed = trimesh.Trimesh(can.vertices, can.faces[~lid], process=False)
    obj = _model(holed, "holed_can")
    assert obj.repair["status"] == "remeshed"
    assert obj.volume == pytest.approx(outer.volume + inner.volume, rel=0.05)
    d = exact_signed_distance(obj.mesh, np.array([[0.0, 0.0, 0.0], [0.0375, 0.0, 0.0], [0.0, 0.0, -0.0475]]))
    assert d[0] > 0.03 and d[1] < 0 and d[2] < 0  # the cavity; the side wall and the bottom
    assert obj.repair["sealed_shells"] >= 1 and obj.sdf(torch.zeros(1, 3)).item() < -0.03


def test_a_ball_in_a_cavity_and_crossing_shells() -> None:
    outer, inner, can = _can()
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    # A ball loose in the cavity: three nested shells, winding number 0 or 1 everywhere.
    rattle = _model(trimesh.util.concatenate([can, ball]), "rattle")
    assert rattle.repair["status"] == "closed"
    assert rattle.volume == pytest.approx(outer.volume + inner.volume + ball.volume, rel=1e-9)
    # The ball and the cavity are inside the outer shell: both filled for contact.
    assert rattle.repair["sealed_shells"] == 2 and rattle.solid.volume == pytest.approx(outer.volume, rel=1e-9)
    # A ball through the wall as well: no union keeps the cavity; the winding number does.
    ball.apply_translation([0.04, 0.0, 0.0])
    crossing = _model(trimesh.util.concatenate([can, ball]), "crossing")
    assert crossing.repair["status"] == "remeshed" and "cavities" in crossing.repair["reason"]
    d = exact_signed_distance(crossing.mesh, np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.039, 0.0, 0.03]]))
    assert d[0] > 0.02 and d[1] < 0 and d[2] < 0  # the cavity, the ball outside the can, the wall
    # An inverted part outside every other is a flipped part, made to face out as before.
    flipped = ball.copy()
    flipped.apply_translation([0.1, 0.0, 0.0])
    flipped.invert()
    fixed = _model(trimesh.util.concatenate([outer, flipped]), "flipped_part")
    assert fixed.volume == pytest.approx(outer.volume - flipped.volume, rel=1e-9)


def test_disjoint_components_are_all_kept() -> None:
    a = trimesh.creation.box(extents=[0.03, 0.03, 0.03])
    b = a.copy()
    b.apply_translation([0.06, 0.0, 0.0])
    obj = _model(trimesh.util.concatenate([a, b]), "two")
    assert obj.repair["status"] == "closed" and len(obj.mesh.split()) == 2
    assert obj.volume == pytest.approx(2 * a.volume, rel=1e-9)


# -- meshes with no volume, and other bad input ------------------------------------------

@pytest.mark.parametrize(
    "vertices, faces, match",
    [
        ([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], [[0, 1, 2]], "flat"),
        ([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]], "flat"),
        ([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0]], [[0, 1, 2]], "zero surface area"),
        ([[0, 0, 0], [0.05, 0, 0], [0, np.nan, 0]], [[0, 1, 2]], "NaN or infinite"),
        ([[0, 0, 0], [0.05, 0, 0], [0, np.inf, 0], [0, 0, 0.05]], [[0, 1, 2], [0, 1, 3]], "NaN or infinite"),
    ],
    ids=["triangle", "sheet", "zero-area", "nan", "inf"],
)
def test_meshes_without_volume_are_refused(vertices: list, faces: list, match: str) -> None:
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=float), faces, process=False)
    with pytest.raises(MeshError, match=rf"sheet.*{match}.*expected"):
        repair_mesh(mesh, "sheet")


def test_open_curved_sheet_becomes_a_thin_shell() -> None:
    # A strip of a cylinder's wall: the winding number passes 0.5 only in a thin layer on
    # its concave side, so the proxy is a shell a few grid steps thick, not a solid.
    tube = trimesh.creation.cylinder(radius=0.03, height=0.05, sections=64)
    strip = tube.faces[(np.abs(tube.face_normals[:, 2]) < 0.5) & (tube.triangles_center[:, 0] > 0.02)]
    result = repair_mesh(trimesh.Trimesh(tube.vertices, strip, process=False), "strip", SETTINGS)
    thickness = 2 * result.mesh.volume / result.mesh.area
    assert result.report["status"] == "remeshed" and thickness < 3 * SETTINGS.spacing_m



def test_open_half_cylinder_becomes_a_crescent() -> None:
    # Half a cylinder's wall (r = 4 cm, 10 cm tall, no thickness): far from a thin shell,
    # the winding number passes 0.5 in a crescent on the concave side, thickest (~25 mm)
    # midway along the arc and thinning towards its edges and ends (docs/objects.md).
    tube = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    side = (np.abs(tube.face_normals[:, 2]) < 0.5) & (tube.triangles_center[:, 0] > 0.004)
    result = repair_mesh(trimesh.Trimesh(tube.vertices, tube.faces[side], process=False), "strip", SETTINGS)
    assert result.report["status"] == "remeshed" and 100e-6 < result.mesh.volume < 140e-6

    def depth_mm(z: float, angle_deg: float) -> float:
        r = np.linspace(0.0, 0.045, 451)
        ray = np.stack([r * np.cos(np.radians(angle_deg)), r * np.sin(np.radians(angle_deg)), np.full_like(r, z)], 1)
        inside = r[exact_signed_distance(result.mesh, ray) < 0]
        return 1000.0 * (inside.max() - inside.min()) if inside.size else 0.0

    assert 20 < depth_mm(0.0, 0.0) < 30 and depth_mm(0.0, 80.0) < 6 and depth_mm(0.048, 0.0) < 4


@pytest.mark.parametrize("name, content, match", [
    ("empty.obj", b"", "empty"),
    ("cloud.xyz", b"0 0 0\n", "unknown mesh format"),
    ("junk.stl", b"solid x\n this is not an stl\n", "could not be read|no triangles"),
])
def test_bad_files_name_the_file(tmp_path: Path, name: str, content: bytes, match: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MeshError, match=rf"{name}.*({match})"):
        ObjectModel.from_file(path)


def test_check_mesh_reports_and_writes_the_proxy(tmp_path: Path, pybullet_mug: ObjectModel) -> None:
    out = tmp_path / "repaired.obj"
    info = check_mesh(DATA / "objects" / "mug.obj", out=out, cache_dir=pybullet_mug.cache_dir)
    assert info["repair"]["status"] == "remeshed" and info["repair"]["cached"]
    assert not info["source"]["closed_as_given"]
    assert trimesh.load(out, force="mesh").is_watertight
    text = "\n".join(format_check(info))
    assert "remeshed" in text and "Hausdorff" in text and "12.2 cm" in text
    assert "hollow" not in text and info["proxy"]["solid_volume_cm3"] == info["proxy"]["volume_cm3"]


def test_check_mesh_says_a_hollow_mesh_is_filled_for_contact(tmp_path: Path) -> None:
    path = tmp_path / "can.obj"
    _can()[2].export(path)
    info = check_mesh(path, cache_dir=tmp_path / "cache")
    assert info["proxy"]["volume_cm3"] == pytest.approx(67.0, abs=0.1)
    assert info["proxy"]["solid_volume_cm3"] == pytest.approx(501.8, abs=0.1)
    text = "\n".join(format_check(info))
    assert "hollow: 1 shell(s) sealed inside it" in text and "501.8 cm^3" in text


def test_check_mesh_prints_a_grid_that_misses_a_plate(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "plate.obj"
    trimesh.creation.box(extents=[0.1, 0.1, 0.0005]).export(path)
    with caplog.at_level(logging.WARNING):
        info = check_mesh(path, cache_dir=tmp_path / "cache")
    text = "\n".join(format_check(info))
    assert info["sdf"]["resolution"] == [64, 64, 64] and "sdf       64 x 64 x 64 nodes" in text
    assert text.count("WARNING") == 1 and "plate.obj: its SDF grid" in text and "sdf_resolution" in text
    assert "SDF grid" not in caplog.text  # printed once, as the size warning is


@pytest.mark.parametrize("name", ["duck", "teddy", "soccerball", "bunny"])
def test_grids_of_pybullet_meshes_see_their_inside(name: str) -> None:
    from effgrasp.study.objects import REAL_MESHES

    rel, scale = next((rel, scale) for n, rel, scale in REAL_MESHES if n == name)
    obj = ObjectModel.from_file(DATA / rel, scale=scale, n_points=64, disk_cache=False)
    assert obj.check_sdf_grid() is None, obj.repair["sdf_warning"]


def test_grid_of_the_pybullet_mug_sees_its_inside(pybullet_mug: ObjectModel) -> None:
    assert pybullet_mug.check_sdf_grid() is None


@pytest.mark.slow
def test_simulator_runs_on_repaired_objects(tmp_path: Path) -> None:
    from effgrasp.io.grasps import save_grasps
    from effgrasp.sim import evaluate

    hand_far = torch.zeros(33)
    hand_far[:3] = torch.tensor([0.0, 0.0, 0.3])
    hand_far[3:9] = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    objects = [{"name": "mug", "mesh_path": str(DATA / "objects" / "mug.obj"), "scale": 1.0},
               {"name": "duck", "mesh_path": str(DATA / "duck.obj"), "scale": 0.1},
               {"name": "bad", "mesh_path": str(tmp_path / "empty.obj"), "scale": 1.0}]
    (tmp_path / "empty.obj").write_bytes(b"")
    path = save_grasps(tmp_path / "g.pt", hand_far.repeat(3, 1), torch.tensor([0, 1, 2]), objects)
    os.environ.setdefault("EFFGRASP_CACHE", str(tmp_path / "cache"))
    metrics = evaluate(path, workers=1, per_grasp=True, progress=False)
    rows = {r["name"]: r for r in metrics["objects"]}
    assert rows["mug"]["repair"]["status"] == "remeshed" and rows["duck"]["repair"]["status"] == "merged"
    assert rows["mug"]["errors"] == 0 and rows["duck"]["errors"] == 0
    assert rows["bad"]["errors"] == 1 and "empty" in metrics["per_grasp"][2]["error"]
    assert not any(g["suc1"] for g in metrics["per_grasp"])  # a hand 30 cm away holds nothing


def test_non_manifold_edges_are_remeshed() -> None:
    # A closed box with a fin: a lone quad glued to one of its edges, so that edge has
    # three faces (the bottle of the household meshes has edges like that).
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])  # 12 faces: the corners share an edge
    v = box.vertices
    edge = [int(np.argmin(np.linalg.norm(v - c, axis=1))) for c in ([0.03, 0.02, 0.04], [0.03, 0.02, -0.04])]
    fin_v = np.array([[0.05, 0.04, 0.04], [0.05, 0.04, -0.04]])
    vertices = np.vstack([v, fin_v])
    n = len(v)
    fin = np.array([[edge[0], edge[1], n + 1], [edge[0], n + 1, n]])
    mesh = trimesh.Trimesh(vertices, np.vstack([box.faces, fin]), process=False)
    obj = _model(mesh, "finned")
    assert trimesh.grouping.group_rows(np.sort(mesh.edges, axis=1), require_count=3).size  # non-manifold
    assert obj.repair["status"] == "remeshed"
    # The box is still the solid, to within a grid step; the flat fin adds no volume.
    _assert_sdf_agrees(obj, box, tolerance_m=SETTINGS.spacing_m, exclude=[np.array([0.04, 0.03, 0.0])],
                       exclude_radius=0.03)
    assert obj.volume == pytest.approx(box.volume, rel=0.03)
