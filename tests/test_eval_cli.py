"""effgrasp-eval and the evaluation library on bad input: bad objects, bad --set values,
bad output paths, bad worker counts, empty grasp files.

The convention (README, "Commands"): a user problem ends the run with one line on
stderr, `effgrasp-eval: error: ...`, exit status 2, no traceback, and no existing file is
destroyed; a bad object fails only its own grasps. Most tests call `main()` in-process
(fast); the ones whose contract includes what C code prints on stderr (pybullet's import
banner) run the console script.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from effgrasp.cli.eval import main
from effgrasp.errors import ConfigError
from effgrasp.io import save_grasps
from effgrasp.sim import SimProtocol, evaluate, write_json
from effgrasp.sim.probes import closed_pose, state_of

BIN = Path(sys.executable).parent
PROG = "effgrasp-eval"

# A closed 6 cm cube: a valid object that loads in milliseconds.
CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (-0.03, 0.03)]
    + ["f 1 3 4", "f 1 4 2", "f 5 6 8", "f 5 8 7", "f 1 2 6", "f 1 6 5",
       "f 3 7 8", "f 3 8 4", "f 1 5 7", "f 1 7 3", "f 2 4 8", "f 2 8 6"]) + "\n"


def _far_state() -> np.ndarray:
    """(33,) a closed hand 20 cm from the object: fails all six directions, simulates fast."""
    from effgrasp.sim.urdf import hand_urdf

    return state_of(np.array([0.2, 0.0, 0.0]), np.eye(3), closed_pose(hand_urdf("hulls").joint_names))


def _grasp_file(path: Path, objects: list[dict], per_object: int = 1) -> Path:
    states = np.stack([_far_state()] * (per_object * len(objects)))
    index = [k for k in range(len(objects)) for _ in range(per_object)]
    return save_grasps(path, states, index, objects)


@pytest.fixture
def cube(tmp_path: Path) -> dict:
    path = tmp_path / "cube.obj"
    path.write_text(CUBE_OBJ)
    return {"name": "cube", "mesh_path": str(path), "scale": 1.0}


@pytest.fixture
def missing(tmp_path: Path) -> dict:
    return {"name": "ghost", "mesh_path": str(tmp_path / "nowhere" / "ghost.obj"), "scale": 1.0}


@pytest.fixture
def empty_mesh(tmp_path: Path) -> dict:
    path = tmp_path / "empty.obj"
    path.write_bytes(b"")
    return {"name": "hollow", "mesh_path": str(path), "scale": 1.0}


def _error_line(err: str) -> str:
    """The one stderr line of a refused run, checked to be `effgrasp-eval: error: ...`."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{PROG}: error: ") and "Traceback" not in err, err
    return lines[0]


def _refused(capsys, *argv: str) -> str:
    """Run main() in-process; it must end with exit status 2 and one error line."""
    try:
        status = main(list(argv))
    except SystemExit as exc:  # argparse and `fail` exit; `report` returns
        status = exc.code
    assert status == 2, status
    return _error_line(capsys.readouterr().err)


def _run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "EFFGRASP_CACHE": str(tmp_path / "cache"), "PYTHONWARNINGS": "ignore"}
    return subprocess.run([str(BIN / PROG), *args, "--no-progress"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)


# -- bug 1: --engine both with an object that fails to load ----------------------------


def test_add_engine_metrics_takes_results_without_engine_verdicts() -> None:
    """A per-grasp result with no `engines` (its object failed before any engine ran)
    counts as failed by every engine instead of raising KeyError: 'engines'."""
    from effgrasp.sim.engines import add_engine_metrics
    from effgrasp.sim.metrics import aggregate

    directions = {d: False for d in SimProtocol().directions}
    ok = {"suc6": True, "suc1": True, "directions": dict.fromkeys(directions, True), "error": None}
    rows = [
        {**ok, "pen_mm": 1.0, "engines": {"pybullet": dict(ok), "mujoco": dict(ok)}},
        {"suc6": False, "suc1": False, "directions": directions, "pen_mm": None, "error": "FileNotFoundError: x.obj",
         "object_error": "FileNotFoundError: x.obj"},
    ]
    states, index = np.zeros((2, 33)), np.array([0, 1])
    objects = [{"name": "good"}, {"name": "bad", "mesh_path": "x.obj"}]
    metrics = aggregate(rows, states, index, objects)
    add_engine_metrics(metrics, rows, states, index, objects, ("pybullet", "mujoco"), 5.0)
    assert metrics["suc6_pybullet"] == metrics["suc6_mujoco"] == 50.0
    assert metrics["errors_mujoco"] == 1 and metrics["objects"][1]["suc6_mujoco"] == 0.0
    # The agreement is over judged grasps: the one whose object never loaded is left out.
    assert metrics["agreement"]["n"] == 1 and metrics["agreement"]["unjudged"] == 1
    assert "agreement" not in metrics["objects"][1]


@pytest.mark.parametrize("bad", ["missing", "empty_mesh"])
def test_both_engines_fail_only_the_bad_objects_grasps(tmp_path, cube, bad, request) -> None:
    """`--engine both` on a file with a good and a bad object: no crash, the bad object's
    grasps fail in both engines with the reason, the good one's are simulated."""
    entry = request.getfixturevalue(bad)
    file = _grasp_file(tmp_path / "g.pt", [cube, entry])
    m = evaluate(file, workers=1, per_grasp=True, progress=False, engine="both")
    assert m["n"] == 2 and m["errors"] == 1 and m["errors_pybullet"] == 1 and m["errors_mujoco"] == 1
    good, failed = m["per_grasp"]
    assert good["error"] is None and set(good["engines"]) == {"pybullet", "mujoco"}
    assert set(failed["engines"]) == {"pybullet", "mujoco"}
    assert all(entry["mesh_path"] in v["error"] for v in failed["engines"].values())
    assert failed["suc6_pybullet"] is False and failed["suc6_mujoco"] is False
    assert [o["name"] for o in m["failed_objects"]] == [entry["name"]]
    # The agreement is over the grasps the engines judged: the bad object's are left out.
    assert m["agreement"]["n"] == 1 and m["agreement"]["unjudged"] == 1
    assert [o["name"] for o in m["agreement"]["objects"]] == [cube["name"]]


# -- bug 2: the reason of a failed object, on stderr and in the metrics JSON -------------


def test_aggregate_records_why_an_object_failed() -> None:
    from effgrasp.sim.metrics import aggregate

    fail = {"suc6": False, "suc1": False, "pen_mm": None, "error": "MeshError: e.obj: the file is empty",
            "object_error": "MeshError: e.obj: the file is empty"}
    good = {"suc6": True, "suc1": True, "pen_mm": 1.0, "error": None}
    m = aggregate([good, fail, fail], np.zeros((3, 33)), np.array([0, 1, 1]),
                  [{"name": "ok", "mesh_path": "ok.obj"}, {"name": "hollow", "mesh_path": "e.obj"}])
    assert m["objects"][0]["load_error"] is None
    assert m["objects"][1]["load_error"] == fail["error"]
    assert m["failed_objects"] == [{"name": "hollow", "index": 1, "mesh_path": "e.obj", "n": 2,
                                    "error": fail["error"]}]
    # The old keys are all still there.
    assert {"suc6", "suc1", "valid", "pen_mm", "div", "errors", "repair"} <= set(m["objects"][1])


def test_every_object_failing_is_one_line_and_exit_2(tmp_path, missing, empty_mesh, capsys) -> None:
    """Nothing could be simulated: one line naming the objects and their files, exit 2,
    and the existing metrics file is left as it was."""
    file = _grasp_file(tmp_path / "g.pt", [missing, empty_mesh], per_object=2)
    out = tmp_path / "m.json"
    out.write_text('{"kept": true}')
    line = _refused(capsys, str(file), "--out", str(out), "--engine", "both", "--workers", "1", "--no-progress")
    assert str(file) in line and "nothing was simulated" in line, line
    for entry in (missing, empty_mesh):
        assert f"'{entry['name']}'" in line and entry["mesh_path"] in line, line
    assert out.read_text() == '{"kept": true}'


def test_every_object_failing_prints_no_second_stderr_line(tmp_path, missing) -> None:
    """As the console script runs: pybullet's C import banner ("pybullet build time ...",
    on stderr) must not add a second line to the error."""
    file = _grasp_file(tmp_path / "g.pt", [missing])
    proc = _run(tmp_path, str(file), "--out", str(tmp_path / "m.json"), "--workers", "1")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    line = _error_line(proc.stderr)
    assert "'ghost'" in line and missing["mesh_path"] in line, line
    assert not (tmp_path / "m.json").exists()


@pytest.mark.slow
def test_a_failed_object_is_reported_on_stderr_and_in_the_json(tmp_path, cube, empty_mesh) -> None:
    file = _grasp_file(tmp_path / "g.pt", [cube, empty_mesh])
    out = tmp_path / "m.json"
    proc = _run(tmp_path, str(file), "--out", str(out), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if line.startswith(f"{PROG}: warning: ")]
    assert len(warnings) == 1 and "'hollow'" in warnings[0] and empty_mesh["mesh_path"] in warnings[0], proc.stderr
    m = json.loads(out.read_text())
    assert m["objects"][0]["load_error"] is None and "empty" in m["objects"][1]["load_error"]
    assert m["failed_objects"][0]["name"] == "hollow"


# -- bug 3: the output path is checked before any work ----------------------------------


def test_out_the_grasp_file_itself_is_refused_and_kept(tmp_path, cube, capsys) -> None:
    file = _grasp_file(tmp_path / "g.pt", [cube])
    before = file.read_bytes()
    line = _refused(capsys, str(file), "--out", str(file), "--no-progress")
    assert "--out" in line and "input" in line, line
    assert file.read_bytes() == before


def test_out_a_directory_is_refused_before_work(tmp_path, cube, capsys) -> None:
    file = _grasp_file(tmp_path / "g.pt", [cube])
    folder = tmp_path / "results"
    folder.mkdir()
    line = _refused(capsys, str(file), "--out", str(folder), "--no-progress")
    assert str(folder) in line and "directory" in line, line
    assert list(folder.iterdir()) == []  # no .results.xxx.tmp left beside or inside it
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_write_json_leaves_no_temp_file_and_keeps_the_old_one(tmp_path) -> None:
    out = tmp_path / "m.json"
    out.write_text("old")
    with pytest.raises(ValueError):
        write_json({"suc6": float("nan")}, out)  # NaN is refused
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


# -- bug 4: --set values typed by their field ------------------------------------------


@pytest.mark.parametrize(
    ("override", "field", "value"),
    [
        ("squeeze=false", "squeeze", False),
        ("squeeze=No", "squeeze", False),
        ("squeeze=YES", "squeeze", True),
        ("reset_between_directions=1", "reset_between_directions", True),
        ("directions=+x,-x", "directions", ("+x", "-x")),
        ("directions=['+z']", "directions", ("+z",)),
        ("gravity=0,0,-9.81", "gravity", (0.0, 0.0, -9.81)),
        ("dt=0.008333", "dt", 0.008333),
        ("solver_iterations=150", "solver_iterations", 150),
        ("collision=capsules", "collision", "capsules"),
    ],
)
def test_set_values_are_parsed_by_the_field_type(override: str, field: str, value) -> None:
    protocol = SimProtocol.from_overrides([override])
    assert getattr(protocol, field) == value and type(getattr(protocol, field)) is type(value)


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("friction=-1", ["friction", ">= 0", "-1"]),
        ("dt=abc", ["dt", "a number", "'abc'"]),
        ("dt=0", ["dt", "> 0"]),
        ("friction=abc", ["friction", "a number", "'abc'"]),
        ("squeeze=maybe", ["squeeze", "true/false", "'maybe'"]),
        ("squeeze=2", ["squeeze", "true/false"]),
        ("solver_iterations=1.5", ["solver_iterations", "an integer"]),
        ("force_steps=-1", ["force_steps", ">= 0"]),
        ("n_hand_points=0", ["n_hand_points", ">= 1"]),
        ("max_displacement=nan", ["max_displacement", "finite"]),
        ("directions=", ["directions", "at least one"]),
        ("directions=+x,+w", ["directions", "+w"]),
        ("gravity=0,0", ["gravity", "3 comma-separated numbers"]),
        ("friction", ["FIELD=VALUE", "'friction'"]),
        ("mujoco.impratio=abc", ["impratio", "a number", "'abc'"]),
        ("mujoco.impratio=-5", ["MujocoSettings.impratio must be > 0", "-5"]),
        ("mujoco.iterations=0", ["MujocoSettings.iterations must be >= 1", "0"]),
        ("mujoco.condim=2", ["MujocoSettings.condim must be 1, 3, 4 or 6", "2"]),
        ("mujoco.drive_damping=-1", ["MujocoSettings.drive_damping must be 'critical' or a number >= 0"]),
    ],
)
def test_bad_set_is_one_line_naming_the_field(tmp_path, capsys, override: str, words: list[str]) -> None:
    line = _refused(capsys, str(tmp_path / "g.pt"), "--out", str(tmp_path / "m.json"), "--set", override)
    assert "bad --set" in line and all(w in line for w in words), line


def test_protocol_refuses_wrong_types_from_the_library_too() -> None:
    with pytest.raises(ConfigError, match="squeeze must be true/false"):
        SimProtocol(squeeze="false")
    with pytest.raises(ConfigError, match="friction must be >= 0"):
        SimProtocol(friction=-1.0)
    with pytest.raises(ConfigError, match="dt must be a number"):
        SimProtocol.from_dict({"dt": "abc"})
    # A metrics file written by the old `--set squeeze=0` (stored 0) still loads, as False.
    assert SimProtocol.from_dict({"squeeze": 0}).squeeze is False


# -- bug 5: worker counts below 1 ------------------------------------------------------


@pytest.mark.parametrize("workers", ["0", "-3"])
def test_workers_below_one_are_refused(tmp_path, capsys, workers: str) -> None:
    line = _refused(capsys, str(tmp_path / "g.pt"), "--out", str(tmp_path / "m.json"), "--workers", workers)
    assert "--workers" in line and ">= 1" in line and workers in line, line


def test_evaluate_refuses_workers_below_one(tmp_path, cube) -> None:
    file = _grasp_file(tmp_path / "g.pt", [cube])
    with pytest.raises(ConfigError, match="workers must be an integer >= 1"):
        evaluate(file, workers=0, progress=False)


# -- bug 6: an empty grasp file ---------------------------------------------------------


def test_empty_grasp_file_is_refused(tmp_path, cube, capsys) -> None:
    file = save_grasps(tmp_path / "empty.pt", np.zeros((0, 33)), [], [cube])
    out = tmp_path / "m.json"
    line = _refused(capsys, str(file), "--out", str(out), "--no-progress")
    assert str(file) in line and "no grasps" in line, line
    assert not out.exists()


def test_the_table_shows_no_div_where_it_is_undefined() -> None:
    from effgrasp.sim import iter_rows

    rows = {"name": "mug", "n": 1, "suc6": 100.0, "suc1": 100.0, "pen_mm": 1.0, "div": 0.0, "div_objects": 0,
            "errors": 0}
    measured = {**rows, "name": "box", "div": 0.25, "div_objects": 1}
    lines = list(iter_rows({**measured, "name": "ALL", "objects": [rows, measured]}))
    assert lines[1].split()[5] == "-" and lines[2].split()[5] == "0.250" and lines[3].split()[5] == "0.250"


# -- the walkthrough's findings ---------------------------------------------------------


def test_a_mesh_given_as_the_grasp_file_is_one_line_naming_what_was_expected(tmp_path, capsys) -> None:
    """Walkthrough: `effgrasp-eval can.stl` printed torch's weights_only advice (load it with
    weights_only=False) instead of saying that a mesh is no grasp file."""
    import trimesh

    mesh = tmp_path / "can.stl"
    trimesh.creation.cylinder(radius=0.03, height=0.1).export(mesh)
    line = _refused(capsys, str(mesh), "--out", str(tmp_path / "m.json"))
    assert f"{mesh}: not a grasp file: expected a torch file written by effgrasp-sample or effgrasp-data export" \
        in line, line
    assert "this is not a torch file (a .stl mesh? sample grasps for it with effgrasp-sample object=" in line, line
    assert "weights_only" not in line, line


def test_a_reader_that_stops_early_ends_the_run_quietly(tmp_path, cube, monkeypatch) -> None:
    """Walkthrough: `effgrasp-eval ... | head -3` ended with a BrokenPipeError traceback. Now
    the status is 141 (128 + SIGPIPE, as for `cat`), and the metrics are written."""
    file = _grasp_file(tmp_path / "g.pt", [cube])
    read, write = os.pipe()
    os.close(read)  # the reader has gone before the first line
    with os.fdopen(write, "w") as stdout:
        monkeypatch.setattr(sys, "stdout", stdout)
        status = main([str(file), "--out", str(tmp_path / "m.json"), "--workers", "1", "--no-progress"])
        monkeypatch.undo()
    assert status == 141 and json.loads((tmp_path / "m.json").read_text())["n"] == 1


def test_size_check_error_advises_sampling_again(tmp_path, cube, capsys) -> None:
    """Walkthrough: `--size-check error` on a mesh in the wrong units advised `try
    object_scale=0.001`, an option effgrasp-eval has not: the grasps must be sampled again."""
    file = _grasp_file(tmp_path / "g.pt", [{**cube, "scale": 1000.0}])  # a 60 m cube
    line = _refused(capsys, str(file), "--out", str(tmp_path / "m.json"), "--size-check", "error",
                    "--workers", "1", "--no-progress")
    assert "largest extent 60 m" in line and line.endswith(
        "is the mesh in metres? sample again with effgrasp-sample object_scale=1"), line
    assert "try object_scale" not in line


def test_a_grid_that_misses_the_object_is_in_the_metrics(tmp_path, cube) -> None:
    """The SDF grid's check (a 0.5 mm plate has no grid node inside it, so Pen and the
    energies cannot see it) reaches the metrics JSON, not only a worker's log."""
    plate = tmp_path / "plate.obj"
    plate.write_text(CUBE_OBJ.replace("0.03", "0.05").replace(" -0.05\n", " -0.00025\n")
                     .replace(" 0.05\n", " 0.00025\n"))
    m = evaluate(_grasp_file(tmp_path / "g.pt", [cube, {"name": "plate", "mesh_path": str(plate), "scale": 1.0}]),
                 workers=1, progress=False)
    assert m["objects"][0]["repair"]["sdf_warning"] is None
    assert "plate" in m["objects"][1]["repair"]["sdf_warning"]


def _plate(tmp_path: Path) -> dict:
    plate = tmp_path / "plate.obj"
    plate.write_text(CUBE_OBJ.replace("0.03", "0.05").replace(" -0.05\n", " -0.00025\n")
                     .replace(" 0.05\n", " 0.00025\n"))
    return {"name": "plate", "mesh_path": str(plate), "scale": 1.0}


def test_object_warnings_are_printed_once_with_the_fix_for_a_grasp_file(tmp_path, cube) -> None:
    """Walkthrough: with 2 workers each object's size warning came twice (once per worker
    process), advising `try object_scale=`, an option effgrasp-eval has not."""
    file = _grasp_file(tmp_path / "g.pt", [{**cube, "scale": 1000.0}, _plate(tmp_path)], per_object=2)
    done = _run(tmp_path, str(file), "--out", str(tmp_path / "m.json"), "--workers", "2")
    assert done.returncode == 0, done.stderr
    size = [line for line in done.stderr.splitlines() if "largest extent 60 m" in line]
    grid = [line for line in done.stderr.splitlines() if "plate.obj: its SDF grid" in line]
    assert len(size) == 1 and len(grid) == 1, done.stderr
    assert size[0].startswith(f"{PROG}: warning: ") and "sample again with effgrasp-sample object_scale=1" in size[0]
    assert "sample again with a finer effgrasp-sample sdf_resolution=" in grid[0]
    assert "try object_scale" not in done.stderr


def test_evaluate_logs_each_object_warning_once(tmp_path, cube, caplog) -> None:
    file = _grasp_file(tmp_path / "g.pt", [_plate(tmp_path)], per_object=3)
    with caplog.at_level(logging.WARNING):
        evaluate(file, workers=1, progress=False)
    records = [r for r in caplog.records if "its SDF grid" in r.getMessage()]
    assert len(records) == 1 and records[0].name == "effgrasp.sim.evaluate"
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        evaluate(file, workers=1, progress=False, warn_objects=False)
    assert "its SDF grid" not in caplog.text
