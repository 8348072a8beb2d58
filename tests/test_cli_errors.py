"""Bad input and bad settings end the CLIs with one line on stderr and exit status 2.

The console scripts run as a user runs them (subprocesses); the config errors that need
no process of their own go through `sample()` in-process, which must raise an
`InputError` before any work.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from test_config import _compose

from effgrasp.cli.errors import OneLineArgumentParser, fail, one_line, unwrap_instantiation_error
from effgrasp.cli.sample import sample
from effgrasp.errors import ConfigError, InputError, MeshError

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
CKPT = REPO / "checkpoints" / "synthetic_small.ckpt"

# A closed 6 cm cube: a valid object, so that a failure is the setting's, not the mesh's.
CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (-0.03, 0.03)]
    + ["f 1 3 4", "f 1 4 2", "f 5 6 8", "f 5 8 7", "f 1 2 6", "f 1 6 5",
       "f 3 7 8", "f 3 8 4", "f 1 5 7", "f 1 7 3", "f 2 4 8", "f 2 8 6"]) + "\n"


@pytest.fixture
def cube(tmp_path) -> Path:
    path = tmp_path / "cube.obj"
    path.write_text(CUBE_OBJ)
    return path


def _run(tmp_path: Path, script: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "EFFGRASP_CACHE": str(tmp_path / "cache"),
           "PYTHONWARNINGS": "ignore"}  # a library's deprecation warning is not part of the contract
    env.pop("HYDRA_FULL_ERROR", None)
    return subprocess.run([str(BIN / script), *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)


def _sample(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    return _run(tmp_path, "effgrasp-sample", f"ckpt_path={CKPT}", "n=2", "nfe=2",
                f"hydra.run.dir={tmp_path / 'run'}", *overrides)


def _one_error_line(proc: subprocess.CompletedProcess, prog: str) -> str:
    """Exit 2, exactly one non-empty stderr line `prog: error: ...`, no traceback anywhere."""
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, (proc.returncode, out[-3000:])
    assert "Traceback" not in out and "HYDRA_FULL_ERROR" not in out, out[-3000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    return lines[0]


# -- effgrasp-sample, as a subprocess -------------------------------------------------


def test_sample_guidance_tau_zero_fails_before_sampling(tmp_path, cube) -> None:
    line = _one_error_line(_sample(tmp_path, f"object={cube}", "guidance.tau=0"), "effgrasp-sample")
    assert "tau" in line and "got 0" in line and "> 0" in line, line
    assert not (tmp_path / "run" / "grasps.pt").exists()


def test_sample_missing_mesh_file(tmp_path) -> None:
    missing = tmp_path / "no_such_mug.obj"
    line = _one_error_line(_sample(tmp_path, f"object={missing}"), "effgrasp-sample")
    assert str(missing) in line, line


def test_sample_empty_mesh_file(tmp_path) -> None:
    empty = tmp_path / "empty.obj"
    empty.write_bytes(b"")
    line = _one_error_line(_sample(tmp_path, f"object={empty}", "guidance=none"), "effgrasp-sample")
    assert str(empty) in line, line
    assert not (tmp_path / "run" / "grasps.pt").exists()


def test_sample_unknown_mesh_format(tmp_path) -> None:
    odd = tmp_path / "points.xyz"
    odd.write_text("0 0 0\n1 0 0\n0 1 0\n")
    line = _one_error_line(_sample(tmp_path, f"object={odd}", "guidance=none"), "effgrasp-sample")
    assert str(odd) in line, line


def test_sample_flat_sheet_is_one_line(tmp_path) -> None:
    sheet = tmp_path / "sheet.obj"
    sheet.write_text("v 0 0 0\nv 0.05 0 0\nv 0.05 0.05 0\nv 0 0.05 0\nf 1 2 3\nf 1 3 4\n")
    line = _one_error_line(_sample(tmp_path, f"object={sheet}", "guidance=none"), "effgrasp-sample")
    assert str(sheet) in line and "no volume" in line, line


@pytest.mark.parametrize("text, words", [
    ("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nf 1 2 3\n", ["flat", "no volume"]),            # one triangle
    ("v 0 0 0\nv 0.05 0 0\nv 0.1 0 0\nf 1 2 3\n", ["zero surface area"]),              # zero area
    ("v 0 0 0\nv 0.05 0 0\nv 0 nan 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\n", ["NaN or infinite"]),
    ("v 0 0 0\nv 0.05 0 0\nv 0 inf 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\n", ["NaN or infinite"]),
], ids=["triangle", "zero-area", "nan", "inf"])
def test_sample_meshes_with_no_volume_raise_mesh_errors(tmp_path, text, words) -> None:
    mesh = tmp_path / "bad.obj"
    mesh.write_text(text)
    cfg = _compose("sample", [f"ckpt_path={CKPT}", f"object={mesh}", "n=2", "nfe=2", "guidance=none",
                              f"out={tmp_path / 'g.pt'}"], tmp_path)
    with pytest.raises(MeshError) as info:
        sample(cfg)
    message = str(info.value)
    assert "\n" not in message and str(mesh) in message and all(w in message for w in words), message


def test_sample_size_check_error_names_the_fix(tmp_path, cube) -> None:
    cfg = _compose("sample", [f"ckpt_path={CKPT}", f"object={cube}", "object_scale=1000", "size_check=error",
                              "n=2", "nfe=2", "guidance=none", f"out={tmp_path / 'g.pt'}"], tmp_path)
    with pytest.raises(MeshError, match=r"cube.obj: largest extent 60 m .*is the mesh in metres\? try object_scale=1$"):
        sample(cfg)


# -- effgrasp-sample config errors, in-process -----------------------------------------


@pytest.mark.parametrize("overrides, words", [
    (["guidance.num_proposals=0"], ["guidance", "num_proposals", "got 0", ">= 1"]),
    (["energy.w_erf=-0.5"], ["energy", "w_erf", "-0.5", ">= 0"]),
    (["guidance=gradient", "guidance.scale=-2"], ["guidance", "scale", "-2"]),
    (["method=rk4"], ["method", "rk4", "euler"]),
    (["nfe=0"], ["nfe", "got 0"]),
])
def test_sample_bad_settings_raise_input_errors_before_work(tmp_path, cube, overrides, words) -> None:
    out = tmp_path / "g.pt"
    cfg = _compose("sample", [f"ckpt_path={CKPT}", f"object={cube}", "n=2", "nfe=2", f"out={out}", *overrides],
                   tmp_path)
    with pytest.raises(InputError) as info:
        sample(cfg)
    message = str(info.value)
    assert isinstance(info.value, ConfigError) and "\n" not in message
    assert all(w in message for w in words), message
    assert not out.exists()


# -- effgrasp-eval and effgrasp-data ----------------------------------------------------


def test_eval_missing_grasp_file(tmp_path) -> None:
    missing = tmp_path / "no_grasps.pt"
    line = _one_error_line(_run(tmp_path, "effgrasp-eval", str(missing), "--out", str(tmp_path / "m.json")),
                           "effgrasp-eval")
    assert str(missing) in line, line


def test_eval_bad_set_and_bad_arguments_are_one_line(tmp_path) -> None:
    grasps, out = str(tmp_path / "g.pt"), str(tmp_path / "m.json")
    line = _one_error_line(_run(tmp_path, "effgrasp-eval", grasps, "--out", out, "--set", "no_such_field=1"),
                           "effgrasp-eval")
    assert "no_such_field" in line, line
    line = _one_error_line(_run(tmp_path, "effgrasp-eval", grasps, "--workers", "many", "--out", out),
                           "effgrasp-eval")
    assert "--workers" in line and "many" in line, line


def test_data_export_missing_dir(tmp_path) -> None:
    missing = tmp_path / "no_dataset"
    line = _one_error_line(_run(tmp_path, "effgrasp-data", "export", str(missing), "--out", str(tmp_path / "gt.pt")),
                           "effgrasp-data")
    assert str(missing) in line, line


# -- the helpers ------------------------------------------------------------------------


def test_fail_prints_a_multi_line_message_as_one_line(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        fail("effgrasp-x", MeshError("bad.obj: no triangles\n  expected a triangle mesh\n"))
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err == "effgrasp-x: error: bad.obj: no triangles expected a triangle mesh\n"
    assert one_line(ValueError()) == "ValueError"


def test_argparse_errors_are_one_line(capsys) -> None:
    parser = OneLineArgumentParser(prog="effgrasp-x")
    parser.add_argument("path")
    parser.add_argument("--n", type=int)
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["p", "--n", "two"])
    assert info.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("effgrasp-x: error: argument --n") and "'two'" in lines[0]


def test_unwrap_instantiation_error_gives_one_line_for_input_errors() -> None:
    import hydra

    cfg = OmegaConf.create({"_target_": "effgrasp.energy.PhysicsEnergy", "top_k": 0})
    with pytest.raises(Exception) as info:
        hydra.utils.instantiate(cfg)
    error = unwrap_instantiation_error(info.value)
    assert "top_k must be an integer >= 1" in str(error) and "got 0" in str(error) and "\n" not in str(error)
    multi = hydra.errors.InstantiationException("wrapped")
    multi.__cause__ = ConfigError("first line\nsecond line")
    assert str(unwrap_instantiation_error(multi)) == "first line second line"
