"""The pybullet grasp evaluator: URDF fidelity, the force test, Pen, determinism, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from effgrasp.io import save_grasps
from effgrasp.objects import ObjectModel
from effgrasp.sim import SimProtocol, evaluate
from effgrasp.sim.penetration import HandGeometry
from effgrasp.sim.probes import aligned_rotation, far_grasp, probe_grasp, wrap_grasp
from effgrasp.sim.world import SimWorld, rot6d_to_matrix_np


@pytest.fixture(scope="module")
def world() -> SimWorld:
    w = SimWorld(SimProtocol())
    yield w
    w.close()


@pytest.fixture(scope="module")
def geom(world: SimWorld) -> HandGeometry:
    return HandGeometry(world.link_names, "hulls", n_hand_points=6000)


def _sdf(obj: ObjectModel):
    def f(p: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return (
                obj.sdf(torch.as_tensor(p, dtype=torch.float32))
                .numpy()
                .astype(np.float64)
            )

    return f


@pytest.fixture(scope="module")
def box_file(tmp_path_factory) -> tuple[str, ObjectModel]:
    """A 5 x 5 x 8 cm box as a mesh file, and its ObjectModel."""
    path = tmp_path_factory.mktemp("meshes") / "box.obj"
    trimesh.creation.box(extents=(0.08, 0.05, 0.05)).export(path)
    return str(path), ObjectModel.from_file(path)


def _entry(path: str) -> dict:
    return {"name": "box", "mesh_path": path, "scale": 1.0}


def test_protocol_round_trip_and_validation():
    p = SimProtocol()
    assert (
        p.dt == pytest.approx(1 / 60) and p.friction == 2.0 and p.force_density == 500.0
    )
    assert SimProtocol.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    with pytest.raises(ValueError, match="directions"):
        SimProtocol(directions=("+w",))
    with pytest.raises(ValueError, match="unknown fields"):
        SimProtocol.from_dict({"dtt": 0.1})


def test_urdf_link_poses_match_mujoco(world: SimWorld):
    import mujoco

    from effgrasp.hand.assets import load_shadowhand_assets

    assets = load_shadowhand_assets()
    model, data = assets.model, mujoco.MjData(assets.model)
    forearm = model.body("robot0:forearm").id
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(10):
        q = rng.uniform(assets.joint_limits[:, 0], assets.joint_limits[:, 1]).astype(
            np.float64
        )
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        rot_f = data.xmat[forearm].reshape(3, 3)
        root = (
            data.xpos[forearm] + rot_f @ model.body("robot0:wrist").pos
        )  # the hand root frame
        world._set_hand(np.zeros(3), np.eye(3), q)
        frames = world.link_frames()
        for i, name in enumerate(world.link_names):
            b = model.body("robot0:" + name).id
            worst = max(
                worst,
                float(np.abs(frames[i, :3, 3] - rot_f.T @ (data.xpos[b] - root)).max()),
            )
            worst = max(
                worst,
                float(
                    np.abs(
                        frames[i, :3, :3] - rot_f.T @ data.xmat[b].reshape(3, 3)
                    ).max()
                ),
            )
    assert worst < 1e-5, f"largest URDF-vs-MuJoCo difference {worst:.2e}"


def test_far_hand_fails_all_six(world: SimWorld, box_file):
    _, obj = box_file
    world.register_object("box", obj.mesh)
    out = world.run_grasp(far_grasp(world, distance=0.1), "box")
    assert out.error is None
    assert not any(out.passed.values()), out.displacement


def test_free_object_moves_under_the_force(world: SimWorld, box_file):
    """No hand within reach: each direction moves the object by the free-body distance."""
    _, obj = box_file
    world.register_object("box", obj.mesh)
    state = far_grasp(world, distance=1.0)
    out = world.run_grasp(state, "box")
    # a = 500 N/m^3 / 1000 kg/m^3 = 0.5 m/s^2, damping 10 /s: from rest x(T) = a/c (T - (1 - e^-cT)/c)
    c, a, t = 10.0, 0.5, 50 / 60
    from_rest = a / c * (t - (1 - np.exp(-c * t)) / c)
    assert out.displacement["+x"] == pytest.approx(from_rest, rel=0.15)
    assert all(d > 0.02 for d in out.displacement.values()), out.displacement


def test_pushed_1cm_reports_pen_about_10mm(
    world: SimWorld, geom: HandGeometry, box_file
):
    _, obj = box_file
    points = obj.points.numpy().astype(np.float64)
    state = probe_grasp("pushed_1cm", world, geom, points, _sdf(obj))
    world._set_hand(state[:3], rot6d_to_matrix_np(state[3:9]), state[9:])
    pen = HandGeometry(world.link_names, "hulls").penetration(
        world.link_frames(), points, _sdf(obj)
    )
    assert pen["pen_m"] * 1000 == pytest.approx(10.0, abs=1.5), pen


def test_evaluate_is_deterministic_and_reports(tmp_path, world: SimWorld, box_file):
    path, _ = box_file
    states = np.stack([far_grasp(world), far_grasp(world, distance=0.05)])
    file = save_grasps(
        tmp_path / "g.pt", states, [0, 0], [_entry(path)], sampler="test"
    )
    a = evaluate(file, workers=1, per_grasp=True, progress=False)
    b = evaluate(file, workers=1, per_grasp=True, progress=False)
    for m in (a, b):
        for key in ("seconds", "grasps_per_second", "cpu_seconds"):
            m.pop(key)
    assert a == b
    assert a["n"] == 2 and a["suc6"] == 0.0 and a["suc1"] == 0.0 and a["errors"] == 0
    assert a["protocol"] == SimProtocol().to_dict()
    assert a["hand"]["simulated"]["collision"] == "hulls"
    row = a["per_grasp"][0]
    assert set(row["directions"]) == {"+x", "-x", "+y", "-y", "+z", "-z"}
    assert all(v > 0.02 for v in row["displacement_m"].values())
    json.dumps(a, allow_nan=False)


def test_broken_object_is_an_error_not_a_crash(tmp_path, world: SimWorld, box_file):
    path, _ = box_file
    states = np.stack([far_grasp(world)] * 2)
    objects = [
        _entry(path),
        {"name": "ghost", "mesh_path": str(tmp_path / "missing.obj"), "scale": 1.0},
    ]
    file = save_grasps(tmp_path / "g.pt", states, [0, 1], objects)
    m = evaluate(file, workers=1, per_grasp=True, progress=False)
    assert m["n"] == 2 and m["errors"] == 1
    assert m["per_grasp"][0]["error"] is None
    assert (
        "missing.obj" in m["per_grasp"][1]["error"]
        and m["per_grasp"][1]["suc1"] is False
    )


def test_cli_writes_json_and_prints_table(tmp_path, world: SimWorld, box_file, capsys):
    from effgrasp.cli.eval import main

    path, _ = box_file
    file = save_grasps(tmp_path / "g.pt", far_grasp(world)[None], [0], [_entry(path)])
    out = tmp_path / "metrics.json"
    assert (
        main(
            [
                str(file),
                "--out",
                str(out),
                "--workers",
                "1",
                "--per-grasp",
                "--no-progress",
            ]
        )
        == 0
    )
    metrics = json.loads(out.read_text())
    assert metrics["n"] == 1 and len(metrics["per_grasp"]) == 1
    assert "Suc.6" in capsys.readouterr().out
    assert main([str(tmp_path / "nope.pt"), "--out", str(out)]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_enclosing_grasp_holds(world: SimWorld, geom: HandGeometry, shape: str):
    if shape == "box":
        mesh = trimesh.creation.box(extents=(0.08, 0.05, 0.05))
    else:
        mesh = trimesh.creation.cylinder(radius=0.025, height=0.1, sections=48)
    obj = ObjectModel.from_trimesh(mesh, shape)
    points = obj.points.numpy().astype(np.float64)
    world.register_object(shape, obj.mesh)
    state = wrap_grasp(world, geom, points, _sdf(obj), rot=aligned_rotation(points))
    out = world.run_grasp(state, shape)
    assert out.error is None
    assert sum(out.passed.values()) >= 4, out.displacement


@pytest.mark.slow
def test_workers_give_identical_results(
    tmp_path, world: SimWorld, geom: HandGeometry, box_file
):
    path, obj = box_file
    points = obj.points.numpy().astype(np.float64)
    states = [
        probe_grasp(k, world, geom, points, _sdf(obj))
        for k in ("wrap", "open", "far", "one_finger")
    ]
    file = save_grasps(tmp_path / "g.pt", np.stack(states), [0] * 4, [_entry(path)])
    one = evaluate(file, workers=1, per_grasp=True, progress=False)
    two = evaluate(file, workers=2, per_grasp=True, progress=False)
    assert one["per_grasp"] == two["per_grasp"]
    assert one["per_grasp"][0]["suc1"] and not one["per_grasp"][2]["suc1"]


@pytest.mark.slow
def test_benchmark_runs():
    from effgrasp.benchmarks.sim import run

    result = run(n_grasps=16, workers=2, objects=(("box", 0), ("sphere", 1)))
    json.dumps(result)
    assert result["n_grasps"] == 16 and result["grasps_per_second"] > 0


def test_other_hand_is_refused(tmp_path, world: SimWorld, box_file):
    path, _ = box_file
    file = save_grasps(
        tmp_path / "g.pt",
        far_grasp(world)[None],
        [0],
        [_entry(path)],
        hand={"name": "allegro"},
    )
    with pytest.raises(ValueError, match="hand.name"):
        evaluate(file, workers=1, progress=False)


def test_result_does_not_depend_on_the_grasp_before(world: SimWorld, geom: HandGeometry, box_file):
    """A far grasp (the hand sleeps through it) must leave no trace in the next one."""
    _, obj = box_file
    world.register_object("box", obj.mesh)
    state = probe_grasp("open", world, geom, obj.points.numpy().astype(np.float64), _sdf(obj))
    fresh = SimWorld(SimProtocol())
    fresh.register_object("box", obj.mesh)
    expected = fresh.run_grasp(state, "box").displacement
    fresh.close()
    world.run_grasp(far_grasp(world), "box")
    assert world.run_grasp(state, "box").displacement == expected


def test_contact_shortcut_agrees_with_the_distance_query(world: SimWorld, geom: HandGeometry, box_file):
    """`_within` answers from the contact manifold where it can: it must say what
    `getClosestPoints` says, for a hand in contact and for one far away."""
    _, obj = box_file
    world.register_object("box", obj.mesh)
    points = obj.points.numpy().astype(np.float64)
    touching = probe_grasp("pushed_1cm", world, geom, points, _sdf(obj))
    c = world.client
    for state, expect_contact in ((touching, True), (far_grasp(world, distance=0.1), False)):
        world._set_hand(state[:3], rot6d_to_matrix_np(state[3:9]), state[9:])
        world._remove_object()
        world._object, world._key = world._spawn_object("box"), "box"
        c.performCollisionDetection()
        assert bool(c.getContactPoints(world.hand, world._object)) == expect_contact
        for margin in (0.001, 0.03, 0.08, 0.2):
            exact = bool(c.getClosestPoints(world.hand, world._object, distance=margin))
            assert world._within(margin) == exact, (expect_contact, margin)
    world._remove_object()


def test_box_cull_keeps_every_positive_depth(world: SimWorld, geom: HandGeometry, box_file):
    """Pen culls object points by each hull's box; the depths inside must not change."""
    _, obj = box_file
    points = obj.points.numpy().astype(np.float64)
    state = probe_grasp("pushed_1cm", world, geom, points, _sdf(obj))
    world._set_hand(state[:3], rot6d_to_matrix_np(state[3:9]), state[9:])
    frames = world.link_frames()
    full = geom.inside_depth(points, frames)
    culled = geom.inside_depth(points, frames, inside_only=True)
    inside = full > 0
    assert inside.sum() > 10
    np.testing.assert_array_equal(culled[inside], full[inside])
    assert np.all(culled[~inside] <= 0)
