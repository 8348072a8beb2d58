"""The MuJoCo engine: same kinematics as pybullet, verdicts on known grasps, jam, workers,
and the agreement report of `--engine both`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from effgrasp.io import save_grasps
from effgrasp.objects import ObjectModel
from effgrasp.sim import SimProtocol, evaluate
from effgrasp.sim.agreement import compare
from effgrasp.sim.mujoco_world import MujocoSettings, MujocoWorld
from effgrasp.sim.penetration import HandGeometry
from effgrasp.sim.probes import probe_grasp
from effgrasp.sim.world import SimWorld, rot6d_to_matrix_np

#: MuJoCo's default contact softness (solref 0.02 s, solimp 0.9-0.95): the setting in
#: which a jammed palm stays jammed.
SOFT = {"solref": (0.02, 1.0), "solimp": (0.9, 0.95, 0.001, 0.5, 2.0)}


@pytest.fixture(scope="module")
def pb_world() -> SimWorld:
    w = SimWorld(SimProtocol())
    yield w
    w.close()


@pytest.fixture(scope="module")
def geom(pb_world: SimWorld) -> HandGeometry:
    return HandGeometry(pb_world.link_names, "hulls", n_hand_points=6000)


@pytest.fixture(scope="module")
def box(tmp_path_factory) -> tuple[str, ObjectModel]:
    """An 8 x 5 x 5 cm box as a mesh file, and its ObjectModel."""
    path = tmp_path_factory.mktemp("meshes") / "box.obj"
    trimesh.creation.box(extents=(0.08, 0.05, 0.05)).export(path)
    return str(path), ObjectModel.from_file(path)


@pytest.fixture(scope="module")
def mj(box) -> MujocoWorld:
    w = MujocoWorld(SimProtocol())
    w.register_object("box", box[1].mesh)
    return w


def _sdf(obj: ObjectModel):
    def f(p: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return obj.sdf(torch.as_tensor(p, dtype=torch.float32)).numpy().astype(np.float64)

    return f


@pytest.fixture(scope="module")
def probes(pb_world, geom, box) -> dict[str, np.ndarray]:
    _, obj = box
    points = obj.points.numpy().astype(np.float64)
    return {k: probe_grasp(k, pb_world, geom, points, _sdf(obj)) for k in ("wrap", "pushed_1cm", "open")}


def _entry(path: str) -> dict:
    return {"name": "box", "mesh_path": path, "scale": 1.0}


def test_settings_round_trip_and_validation():
    s = MujocoSettings()
    assert s.cone == "elliptic" and s.impratio >= 10 and s.noslip_iterations > 0
    assert MujocoSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    with pytest.raises(ValueError, match="unknown fields"):
        MujocoSettings.from_dict({"impratoi": 1})
    with pytest.raises(ValueError, match="cone"):
        MujocoSettings(cone="round")


def test_link_frames_match_pybullet(mj: MujocoWorld, pb_world: SimWorld):
    """Both engines pose the same hand: link frames agree at random states."""
    rng = np.random.default_rng(0)
    om = mj._models["box"]
    for _ in range(5):
        q = rng.uniform(mj.lower, mj.upper)
        rot = rot6d_to_matrix_np(rng.normal(size=6))
        t = rng.normal(scale=0.1, size=3)
        mj._reset(om, t, rot, q)
        pb_world._set_hand(t, rot, q)
        assert mj.link_names == pb_world.link_names
        np.testing.assert_allclose(mj.link_frames_of(om), pb_world.link_frames(), atol=1e-5)


def test_free_object_travel_matches_the_damping_law(mj: MujocoWorld):
    """No hand in reach: each direction moves the object about the free-body distance
    (a = 0.5 m/s^2, damping 10 /s: a/c (T - (1 - e^-cT)/c) = 3.3-3.7 cm), as in pybullet."""
    out = mj.run_grasp(_far(1.0), "box")
    c, a, t = 10.0, 0.5, 50 / 60
    from_rest = a / c * (t - (1 - np.exp(-c * t)) / c)
    assert out.error is None
    assert out.displacement["+x"] == pytest.approx(from_rest, rel=0.15)
    assert not any(out.passed.values()), out.displacement


def _far(distance: float = 0.05) -> np.ndarray:
    """A closed hand `distance` (plus the hand's size) from the object along +x."""
    from effgrasp.sim.probes import closed_pose, state_of

    from effgrasp.hand.assets import load_shadowhand_assets

    names = load_shadowhand_assets().joint_names
    return state_of(np.array([distance + 0.1, 0.0, 0.0]), np.eye(3), closed_pose(names))


def test_touching_wrap_passes(mj: MujocoWorld, probes):
    """A wrap probe touches without penetrating (Pen 0.5 mm): it holds all six."""
    out = mj.run_grasp(probes["wrap"], "box")
    assert out.error is None
    assert all(out.passed.values()), out.displacement


def test_hand_5cm_away_fails(mj: MujocoWorld):
    out = mj.run_grasp(_far(0.05), "box")
    assert out.error is None
    assert not any(out.passed.values()), out.displacement


def _settled_depth(world: MujocoWorld, state: np.ndarray) -> tuple[float, float]:
    """(deepest contact before, after the grip and 200 settle steps), metres."""
    pr, om = world.protocol, world._models["box"]
    q = np.clip(state[9:], world.lower, world.upper)
    world._reset(om, state[:3], rot6d_to_matrix_np(state[3:9]), q)
    d = om.data
    before = -min([c.dist for c in d.contact[: d.ncon]] or [0.0])
    world._steps(om, pr.settle_steps, None, ramp=(q, world._grip_targets(om, q)))
    after = -min([c.dist for c in d.contact[: d.ncon]] or [0.0])
    return before, after


def test_jammed_palm_is_not_held(mj: MujocoWorld, probes):
    """An open hand whose palm is pushed 1 cm into the box (Pen ~ 10 mm) holds nothing:
    the overlap alone is no grasp."""
    out = mj.run_grasp(probes["pushed_1cm"], "box")
    assert out.error is None and not all(out.passed.values()), out.displacement


def test_jammed_grasp_is_expelled_not_clamped(mj: MujocoWorld, box, probes):
    """The wrap pushed 1 cm into the box: the stiff contacts resolve the overlap during
    the settle phase (under 1 mm left, against the grip's torque), so whatever holds
    the object afterwards is the grip, not the penetration. With MuJoCo's default soft
    contacts the overlap persists as a spring clamping the object (the issue's 100 %
    for jammed grasps): this test tells the two settings apart."""
    jammed = probes["wrap"].copy()
    jammed[:3] -= rot6d_to_matrix_np(jammed[3:9])[:, 1] * 0.01  # root -y: into the object
    before, after = _settled_depth(mj, jammed)
    assert before > 0.005, before  # deeply jammed (the contact depth along its own normal)
    assert after < 0.001, after
    soft = MujocoWorld(SimProtocol(), MujocoSettings(**SOFT))
    soft.register_object("box", box[1].mesh)
    _, soft_after = _settled_depth(soft, jammed)
    assert soft_after > 0.0015, (after, soft_after)


#: A grasp of the embedded dataset (object l_shape_020: two bars, two convex parts;
#: Pen 1.9 mm) that pybullet holds: the hand starts 2.2 and 2.3 mm deep in the two parts.
L_SHAPE_GRASP = [
    -0.1093142181634903, 0.10851748287677765, 0.06302830576896667, -0.7108820676803589, -0.3774159848690033,
    -0.5934677720069885, -0.3134676218032837, 0.9253972172737122, -0.2130211591720581, -0.14046405255794525,
    0.3706356883049011, -0.3210037052631378, 1.0013362169265747, 1.0597772598266602, 1.0058330297470093,
    0.13413426280021667, 0.6332433819770813, 0.38968625664711, 0.5665143132209778, 0.1838858425617218,
    0.4245977997779846, 0.44277527928352356, 0.5259267687797546, 0.7850000262260437, -0.026961857452988625,
    0.6689528226852417, 0.09104879200458527, 0.0, -0.05370650067925453, 0.7263875007629395,
    0.09320802986621857, -0.1296323537826538, -0.4008710980415344,
]


def test_compound_object_keeps_its_convex_parts_and_is_not_ejected():
    """MuJoCo's object is one mesh geom per convex part of the OBJ pybullet loads, not
    the convex hull of the whole object. (trimesh 5 reads that OBJ as a single geometry,
    and MuJoCo hulls each mesh geom: the L-shape's inner
    corner was filled, this grasp started 2.1 cm deep in it and the object was thrown
    32 cm during the settle phase; pybullet: 2.2 cm.) The parts of the one body never
    collide with each other, and the grasp, a few mm deep in both parts, settles as in
    pybullet and holds."""
    from effgrasp.io.grasps import load_object
    from effgrasp.sim.decomposition import convex_parts_file
    from effgrasp.sim.mujoco_world import object_parts

    mesh = load_object({"name": "l_shape_020", "recipe": {"family": "l_shape", "seed": 20}, "scale": 1.0}).mesh
    path, _ = convex_parts_file(mesh)
    groups = sum(line.startswith("o ") for line in path.read_text().splitlines())
    parts = object_parts(mesh)
    from effgrasp.sim.decomposition import convex_parts

    assert len(convex_parts(mesh)) == len(parts)  # the trimesh view of the same parts
    assert len(parts) == groups >= 2
    hull_volume = sum(trimesh.convex.convex_hull(p).volume for p in parts)
    assert hull_volume < 1.1 * mesh.volume < 1.1 * mesh.convex_hull.volume  # the corner is not filled
    world = MujocoWorld(SimProtocol())
    world.register_object("l", mesh)
    om = world._models["l"]
    assert len(om.obj_geoms) == len(parts)
    world._reset(om, np.array([1.0, 0.0, 0.0]), np.eye(3), np.zeros(24))  # hand 1 m away
    assert om.data.ncon == 0  # no part-part contacts
    state = np.asarray(L_SHAPE_GRASP)
    world._reset(om, state[:3], rot6d_to_matrix_np(state[3:9]), np.clip(state[9:], world.lower, world.upper))
    d = om.data
    depth = {}
    for c in d.contact[: d.ncon]:
        part = int(c.geom[1] if int(om.model.geom_bodyid[c.geom[1]]) == om.obj_body else c.geom[0])
        depth[part] = max(depth.get(part, 0.0), -float(c.dist))
    assert len(depth) >= 2 and 0.001 < max(depth.values()) < 0.005, depth  # a few mm in two parts
    out = world.run_grasp(state, "l")
    assert out.error is None
    assert out.settle_displacement < 0.035, out.settle_displacement  # before: 0.32 m
    assert all(out.passed.values()), out.displacement


def test_agreement_statistics_by_hand():
    # 10 grasps: both pass 4, a only 1, b only 2, both fail 3.
    a = [1, 1, 1, 1, 1, 0, 0, 0, 0, 0]
    b = [1, 1, 1, 1, 0, 1, 1, 0, 0, 0]
    out = compare(a, b, names=("pybullet", "mujoco"))
    assert out["confusion"] == {"both_pass": 4, "pybullet_only": 1, "mujoco_only": 2, "both_fail": 3}
    p_o, p_e = 0.7, 0.5 * 0.6 + 0.5 * 0.4
    assert out["agreement"] == pytest.approx(70.0)
    assert out["kappa"] == pytest.approx((p_o - p_e) / (1 - p_e))  # 0.4
    assert compare([1, 0], [1, 0])["kappa"] == 1.0 and compare([1, 1], [0, 0])["kappa"] == 0.0
    assert compare([1, 1], [1, 1])["kappa"] == 1.0  # all agree, chance 1: defined as 1


def _grasp_file(tmp_path, box, probes) -> str:
    path, _ = box
    states = np.stack([probes["wrap"], _far(0.05), probes["open"], probes["pushed_1cm"]])
    return str(save_grasps(tmp_path / "g.pt", states, [0] * 4, [_entry(path)]))


def _confusion(rows, a: str, b: str) -> dict:
    va = [r["engines"][a]["suc6"] for r in rows]
    vb = [r["engines"][b]["suc6"] for r in rows]
    return {
        "both_pass": sum(x and y for x, y in zip(va, vb)),
        f"{a}_only": sum(x and not y for x, y in zip(va, vb)),
        f"{b}_only": sum(y and not x for x, y in zip(va, vb)),
        "both_fail": sum(not x and not y for x, y in zip(va, vb)),
    }


@pytest.mark.slow
def test_both_engines_report_agreement_consistent_with_the_rows(tmp_path, box, probes):
    from effgrasp.cli.eval import main

    file = _grasp_file(tmp_path, box, probes)
    out = tmp_path / "m.json"
    assert main([file, "--out", str(out), "--engine", "both", "--workers", "1", "--per-grasp", "--no-progress"]) == 0
    m = json.loads(out.read_text())
    assert m["engine"] == "both" and set(m["engines"]) == {"pybullet", "mujoco"}
    assert m["engines"]["mujoco"]["settings"]["cone"] == "elliptic"
    rows = m["per_grasp"]
    table = _confusion(rows, "pybullet", "mujoco")
    ag = m["agreement"]
    assert ag["confusion"] == table
    n = len(rows)
    p_o = (table["both_pass"] + table["both_fail"]) / n
    pa = (table["both_pass"] + table["pybullet_only"]) / n
    pb = (table["both_pass"] + table["mujoco_only"]) / n
    p_e = pa * pb + (1 - pa) * (1 - pb)
    assert ag["agreement"] == pytest.approx(100 * p_o)
    assert ag["kappa"] == pytest.approx((p_o - p_e) / (1 - p_e) if p_e < 1 else 1.0)
    assert ag["objects"][0]["confusion"] == table  # one object: its row is the whole table
    # The top-level keys are pybullet's; each engine's own beside them.
    assert m["suc6"] == m["suc6_pybullet"] == 100.0 * np.mean([r["engines"]["pybullet"]["suc6"] for r in rows])
    assert m["suc6_mujoco"] == 100.0 * np.mean([r["engines"]["mujoco"]["suc6"] for r in rows])
    assert [r["suc6"] for r in rows] == [r["engines"]["pybullet"]["suc6"] for r in rows]
    # The touching wrap holds in both engines, the far hand in neither.
    assert rows[0]["suc6_pybullet"] and rows[0]["suc6_mujoco"]
    assert not rows[1]["suc1"] and not rows[1]["engines"]["mujoco"]["suc1"]
    # valid: Suc.6 and Pen < 5 mm; the jammed palm (Pen ~ 10 mm) is never valid.
    assert rows[3]["pen_mm"] > 5.0
    valid = [r["suc6"] and r["pen_mm"] < m["valid_pen_mm"] for r in rows]
    assert m["valid"] == pytest.approx(100.0 * np.mean(valid))


@pytest.mark.slow
def test_mujoco_verdicts_identical_for_1_and_2_workers(tmp_path, box, probes):
    file = _grasp_file(tmp_path, box, probes)
    one = evaluate(file, workers=1, per_grasp=True, progress=False, engine="mujoco")
    two = evaluate(file, workers=2, per_grasp=True, progress=False, engine="mujoco")
    assert one["per_grasp"] == two["per_grasp"]
    assert one["engine"] == "mujoco" and one["per_grasp"][0]["suc6"]  # the wrap holds
    # And a grasp's verdict does not depend on the grasp before it (the data is reset).
    world = MujocoWorld(SimProtocol())
    world.register_object("box", box[1].mesh)
    fresh = world.run_grasp(probes["open"], "box").displacement
    world.run_grasp(probes["wrap"], "box")
    assert world.run_grasp(probes["open"], "box").displacement == fresh


def test_callbacks_read_each_other_through_common_only():
    """The evaluation callbacks share results through `callbacks.common.EvalResults`:
    no callback module imports another one (the imports used to form a circle)."""
    import ast
    from pathlib import Path

    import callbacks
    from callbacks import SimulationEvalCallback

    root = Path(callbacks.__file__).parent
    modules = {p.stem for p in root.glob("*.py")} - {"__init__", "common"}
    for stem in modules:
        tree = ast.parse((root / f"{stem}.py").read_text())
        imported = {
            (node.module or "").split(".")[-1]
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").startswith("callbacks"))
        }
        assert not imported & modules, (stem, imported & modules)
    assert SimulationEvalCallback(engine="both").engine == "both"
    with pytest.raises(ValueError, match="engine"):
        SimulationEvalCallback(engine="physx")


def test_mujoco_warnings_go_to_the_logger_not_a_file(tmp_path, monkeypatch, caplog, mj: MujocoWorld):
    """MuJoCo's default handler appends its warnings to MUJOCO_LOG.TXT in the working
    directory (one appeared in the project root during a study); MujocoWorld routes
    them to the `effgrasp.sim.mujoco` logger. An unstable step makes one here."""
    import logging

    import mujoco

    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body></worldbody></mujoco>")
    data = mujoco.MjData(model)
    data.qvel[:] = 1e300
    with caplog.at_level(logging.DEBUG, logger="effgrasp.sim.mujoco"):
        mujoco.mj_step(model, data)
    assert "MuJoCo:" in caplog.text and not (tmp_path / "MUJOCO_LOG.TXT").exists()
