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
from effgrasp.sim.probes import (
    aligned_rotation,
    approach_rotation,
    far_grasp,
    moved_grasp,
    power_mesh,
    probe_grasp,
    wrap_grasp,
)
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
    assert p.grip == "torque" and len(p.joint_torques) == 24 and len(p.grip_closing) == 24
    assert SimProtocol.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    scaled = p.replace(torque_scale=0.5, joint_torques=list(p.joint_torques))
    assert isinstance(scaled.joint_torques, tuple)  # lists (JSON, --set) become tuples
    assert scaled.torque_limits()[2] == pytest.approx(0.45)  # FFJ3: 0.9 N m x 0.5
    assert SimProtocol.from_dict(json.loads(json.dumps(scaled.to_dict()))) == scaled
    with pytest.raises(ValueError, match="directions"):
        SimProtocol(directions=("+w",))
    with pytest.raises(ValueError, match="unknown fields"):
        SimProtocol.from_dict({"dtt": 0.1})
    with pytest.raises(ValueError, match="grip"):
        SimProtocol(grip="squeeze")
    with pytest.raises(ValueError, match="joint_torques"):
        SimProtocol(joint_torques=(1.0,) * 20)


def test_old_protocol_json_loads_as_it_was_run():
    """A metrics file's protocol from before the bounded grip (no `grip` field) reruns
    the millimetre squeeze it was made with, not the new default."""
    from effgrasp.sim.protocol import LEGACY_GRIP

    old = SimProtocol().to_dict()
    for key in ("grip", "grip_angle", "grip_closing", "joint_torques", "torque_scale"):
        old.pop(key)
    old["joint_position_gain"] = 0.3
    loaded = SimProtocol.from_dict(old)
    assert loaded == SimProtocol().replace(**LEGACY_GRIP)
    assert loaded.grip == "depth" and loaded.torque_limits() == (10.0,) * 24
    # A partial dict is not an old protocol: the missing fields take the defaults.
    assert SimProtocol.from_dict({"dt": 0.01}).grip == "torque"


def test_torque_limits_are_the_mjcf_actuators():
    """Each joint's limit is the forcerange of the MJCF actuator driving it (gear 1); the
    unactuated distal J0 joints take their J1's, the tendon-coupled pair's motor."""
    from effgrasp.hand.assets import load_shadowhand_assets
    from effgrasp.sim.protocol import SHADOWHAND_JOINT_TORQUES

    assets = load_shadowhand_assets()
    model = assets.model
    by_joint = {}
    for a in range(model.nu):
        assert model.actuator_trntype[a] == 0 and model.actuator_gear[a, 0] == 1.0
        joint = model.joint(int(model.actuator_trnid[a, 0])).name.removeprefix("robot0:")
        by_joint[joint] = float(model.actuator_forcerange[a, 1])
    names = list(assets.joint_names)
    for name, limit in zip(names, SHADOWHAND_JOINT_TORQUES):
        finger_j0 = name[:2] in ("FF", "MF", "RF", "LF") and name[2:] == "J0"
        source = name[:3] + "1" if finger_j0 else name
        assert limit == pytest.approx(by_joint[source]), name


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
    assert all(out.passed.values()), out.displacement  # >= 4 of 6 before the bounded grip


@pytest.fixture(scope="module")
def power(world: SimWorld, geom: HandGeometry, tmp_path_factory):
    """Issue 11's power grasps, face-on (approach angle 0), fingers closed until they
    touch (no penetration), palm 3 mm off: {name: (mesh path, ObjectModel, state)}."""
    folder = tmp_path_factory.mktemp("power")
    out = {}
    for name in ("box", "cylinder", "sphere"):
        path = folder / f"{name}.obj"
        power_mesh(name).export(path)
        obj = ObjectModel.from_file(path)
        points = obj.points.numpy().astype(np.float64)
        state = wrap_grasp(
            world, geom, points, _sdf(obj), rot=approach_rotation(0.0), contact_depth=0.0
        )
        world.register_object("power_" + name, obj.mesh)
        out[name] = (str(path), obj, state)
    return out


def _settled_normal_force(world: SimWorld, state: np.ndarray, key: str) -> float:
    """Total hand-object normal force (N) after the grip and settle phase."""
    c = world.client
    q = np.clip(state[9:], world.lower, world.upper)
    if world._slept:
        world._load_hand()
    world._set_sleep(False)
    world._set_hand(state[:3], rot6d_to_matrix_np(state[3:9]), q)
    world._remove_object()
    world._object, world._key = world._spawn_object(key), key
    c.performCollisionDetection()
    world._drive(world._targets(q))
    for _ in range(world.protocol.settle_steps):
        c.stepSimulation()
    force = float(sum(p[9] for p in c.getContactPoints(world.hand, world._object)))
    world._remove_object()
    return force


@pytest.mark.slow
def test_bounded_grip_presses_where_the_millimetre_squeeze_did_not(power):
    """The cause of issue 11: with targets 1 mm past contact a touching box grasp ends
    the settle phase pressing with almost nothing (0.44 N measured), and loses the box
    in the first directions; the bounded grip presses with a few newtons (2.9 N)."""
    from effgrasp.sim.protocol import LEGACY_GRIP

    _, obj, state = power["box"]
    old = SimWorld(SimProtocol().replace(**LEGACY_GRIP))
    old.register_object("power_box", obj.mesh)
    new = SimWorld(SimProtocol())
    new.register_object("power_box", obj.mesh)
    try:
        assert _settled_normal_force(old, state, "power_box") < 1.0
        assert _settled_normal_force(new, state, "power_box") > 2.0
        assert sum(old.run_grasp(state, "power_box").passed.values()) < 6
    finally:
        old.close()
        new.close()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["box", "cylinder", "sphere"])
def test_touching_wrap_holds(world: SimWorld, geom: HandGeometry, power, name: str):
    """Fingers closed until they touch, no penetration: holds all six directions."""
    _, obj, state = power[name]
    world._set_hand(state[:3], rot6d_to_matrix_np(state[3:9]), state[9:])
    pen = geom.penetration(world.link_frames(), obj.points.numpy().astype(np.float64), _sdf(obj))
    assert pen["pen_m"] < 5e-4, pen  # touching, not penetrating
    out = world.run_grasp(state, "power_" + name)
    assert out.error is None
    assert all(out.passed.values()), out.displacement


@pytest.mark.slow
@pytest.mark.parametrize("name", ["box", "cylinder"])
def test_hand_5cm_away_fails(world: SimWorld, power, name: str):
    _, _, state = power[name]
    out = world.run_grasp(moved_grasp(state, -0.05), "power_" + name)
    assert out.error is None
    assert not any(out.passed.values()), out.displacement


@pytest.mark.parametrize("name", ["cylinder", "sphere"])
def test_power_grasp_pushed_1cm_reports_pen_about_10mm(
    world: SimWorld, geom: HandGeometry, power, name: str
):
    """The palm moved to the object (3 mm) and then 1 cm in: Pen reads 10 mm within the
    hull's and the point sampling's errors (measured 9.9-10.8 mm); touching: ~0."""
    _, obj, state = power[name]
    points = obj.points.numpy().astype(np.float64)
    depths = []
    for move in (0.0, 0.003 + 0.01):
        s = moved_grasp(state, move)
        world._set_hand(s[:3], rot6d_to_matrix_np(s[3:9]), s[9:])
        depths.append(1000 * geom.penetration(world.link_frames(), points, _sdf(obj))["pen_m"])
    assert depths[0] < 0.5 and depths[1] == pytest.approx(10.0, abs=1.5), depths


@pytest.mark.slow
def test_workers_give_identical_results(
    tmp_path, world: SimWorld, geom: HandGeometry, box_file, power
):
    path, obj = box_file
    points = obj.points.numpy().astype(np.float64)
    states = [
        probe_grasp(k, world, geom, points, _sdf(obj))
        for k in ("wrap", "open", "far", "one_finger")
    ]
    objects, index = [_entry(path)], [0] * 4
    for name, (mesh_path, _, state) in power.items():
        objects.append({"name": name, "mesh_path": mesh_path, "scale": 1.0})
        states += [state, moved_grasp(state, -0.05), moved_grasp(state, 0.013)]
        index += [len(objects) - 1] * 3
    file = save_grasps(tmp_path / "g.pt", np.stack(states), index, objects)
    one = evaluate(file, workers=1, per_grasp=True, progress=False)
    two = evaluate(file, workers=2, per_grasp=True, progress=False)
    assert one["per_grasp"] == two["per_grasp"]
    verdicts = [r["suc6"] for r in one["per_grasp"]]
    # The test means something only if the verdicts differ: the touching power grasps
    # hold, the far and 5 cm-away hands do not.
    assert verdicts[2] is False and all(verdicts[4::3]) and not any(verdicts[5::3])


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


def test_a_worker_that_dies_ends_the_run_with_an_error_not_a_hang(tmp_path, world: SimWorld, box_file):
    """Walkthrough: `timeout 240 effgrasp-train ...` sent SIGTERM to the process group
    during the validation's simulation; its workers died and multiprocessing.Pool waited
    for their lost tasks for ever (over 6 minutes at 0 % CPU, until killed by hand)."""
    import multiprocessing as mp
    import os
    import signal
    import threading
    import time

    from effgrasp.sim.evaluate import SimulationWorkerError

    path, _ = box_file
    state = far_grasp(world)
    file = save_grasps(tmp_path / "g.pt", np.stack([state] * 400), [0] * 400, [_entry(path)])
    outcome: dict = {}

    def run() -> None:
        try:
            outcome["metrics"] = evaluate(file, workers=2, progress=False)
        except Exception as exc:  # noqa: BLE001 - the test inspects it
            outcome["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 120
    while not mp.active_children() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(3.0)  # the workers are up and simulating
    victim = mp.active_children()[0]
    os.kill(victim.pid, signal.SIGKILL)
    thread.join(timeout=120)
    assert not thread.is_alive(), "evaluate() hung after a worker died"
    assert isinstance(outcome.get("error"), SimulationWorkerError), outcome
    assert "worker process died" in str(outcome["error"]) and "workers=1" in str(outcome["error"])
