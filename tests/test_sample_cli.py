"""effgrasp-sample and effgrasp-data mesh refuse, before any work, what would lose a file or
fail late: bad settings, output paths that collide with inputs or each other, incompatible
checkpoints, bad objects-file entries; and they read meshes whose text is not UTF-8.

Most tests run `sample()` in-process with the checkpoint loader and the kernel warm-up
replaced by tripwires: a refusal that comes after them is the bug being tested for.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import torch
from test_cli_errors import CKPT, CUBE_OBJ
from test_config import _compose

import effgrasp.energy.kernels as kernels
import effgrasp.modules as modules
from effgrasp.cli.data import main as data_main
from effgrasp.cli.errors import UserError
from effgrasp.cli.sample import sample
from effgrasp.cli.sample_inputs import read_objects_file
from effgrasp.cli.sample_parts import calls_kernel
from effgrasp.errors import ConfigError, InputError, MeshError
from effgrasp.io.checkpoint import load_weights, weights_mismatch
from effgrasp.objects.loading import load_mesh

DDPM_CKPT = CKPT.parent / "synthetic_small_ddpm.ckpt"
LATIN1_COMMENT = b"# caf\xe9 cr\xe9\xe9 par l'\xe9quipe\n"  # Latin-1, not valid UTF-8


@pytest.fixture
def cube(tmp_path) -> Path:
    path = tmp_path / "cube.obj"
    path.write_text(CUBE_OBJ)
    return path


@pytest.fixture
def keep(tmp_path) -> Path:
    """An existing grasp file that a refused run must leave as it was."""
    path = tmp_path / "keep.pt"
    path.write_bytes(b"the user's grasps")
    return path


@pytest.fixture
def no_work(monkeypatch) -> dict:
    """Tripwires: loading the checkpoint or starting the kernel warm-up fails the test."""
    calls = {"warm_up": 0}

    def no_load(*args, **kwargs):
        raise AssertionError("the checkpoint was loaded before the problem was found")

    def no_warm_up():
        calls["warm_up"] += 1
        raise AssertionError("the kernel warm-up started before the problem was found")

    monkeypatch.setattr(modules, "load_module", no_load)
    monkeypatch.setattr(kernels, "warm_up_in_background", no_warm_up)
    return calls


def _cfg(tmp_path: Path, *overrides: str):
    return _compose("sample", [f"ckpt_path={CKPT}", "n=2", "nfe=2", *overrides], tmp_path)


def _one_line_error(capsys, rc: int, prog: str = "effgrasp-data") -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), (rc, err)
    return lines[0]


# -- 1: the summary JSON never lands on the grasp file -------------------------------


@pytest.mark.parametrize("name", ["grasps.json", "x.metrics.json", "G.JSON"])
def test_sample_refuses_an_out_the_summary_would_overwrite(tmp_path, cube, no_work, name) -> None:
    out = tmp_path / name
    out.write_text("kept")
    with pytest.raises(UserError, match=r"out=.*must not end in \.json.*summary.*use e\.g\. out=.*\.pt"):
        sample(_cfg(tmp_path, f"object={cube}", f"out={out}", "evaluate=true"))
    assert out.read_text() == "kept"


def test_sample_refuses_a_summary_over_the_objects_file(tmp_path, cube, no_work) -> None:
    """out=objs.pt writes its summary to objs.json: the objects file it reads."""
    objs = tmp_path / "objs.json"
    objs.write_text(json.dumps([{"name": "cube", "mesh_path": str(cube), "scale": 1.0}]))
    with pytest.raises(UserError, match="its summary .*objs.json: is also an input"):
        sample(_cfg(tmp_path, f"objects_file={objs}", f"out={tmp_path / 'objs.pt'}"))


# -- 2: settings read only at the end are checked first -------------------------------


@pytest.mark.parametrize("overrides, words", [
    (["evaluate=true", "eval_engine=bogus"], ["eval_engine", "bogus", "pybullet, mujoco, both"]),
    (["rerun_mode=bogus", "rerun=RRD"], ["rerun_mode", "bogus", "mesh, points"]),
    (["n_surface_points=0"], ["n_surface_points", "got 0", ">= 1"]),
    (["n_surface_points=5"], ["n_surface_points=5", "too few"]),
    (["evaluate=true", "eval_workers=0"], ["eval_workers", "got 0", ">= 1"]),
    (["rerun_grasps=0", "rerun=RRD"], ["rerun_grasps", "got 0"]),
    (["size_check=loud"], ["size_check", "loud", "warn, error, off"]),
    (["object_points=0"], ["object_points", "got 0"]),
    (["method=rk4"], ["method", "rk4", "euler"]),
])
def test_sample_late_settings_fail_before_any_work(tmp_path, cube, keep, no_work, overrides, words) -> None:
    overrides = [o.replace("RRD", str(tmp_path / "keep.rrd")) for o in overrides]
    with pytest.raises(ConfigError) as info:
        sample(_cfg(tmp_path, f"object={cube}", f"out={keep}", *overrides))
    message = str(info.value)
    assert "\n" not in message and all(w in message for w in words), message
    assert keep.read_bytes() == b"the user's grasps" and not (tmp_path / "keep.rrd").exists()


# -- 3: output paths are checked first ----------------------------------------------


@pytest.mark.parametrize("option, match", [
    ("out=DIR", "out=.*DIR: is a directory"),
    ("rerun=DIR", "rerun=.*DIR: is a directory"),
    ("out=MESH", "out=.*cube.obj: is also an input"),
    ("out=CKPT", "out=.*synthetic_small.ckpt: is also an input"),
    ("rerun=KEEP", "rerun=.*keep.pt: is also the grasp file of out="),
    ("rerun=SUMMARY", "rerun=.*keep.json: is also the summary of out="),
    ("out=FILE/g.pt", "out=.*g.pt: .*is a file, not a folder"),
])
def test_sample_output_paths_are_checked_before_any_work(tmp_path, cube, keep, no_work, option, match) -> None:
    (tmp_path / "DIR").mkdir()
    (tmp_path / "FILE").write_text("a file")
    option = (option.replace("DIR", str(tmp_path / "DIR")).replace("MESH", str(cube)).replace("CKPT", str(CKPT))
              .replace("KEEP", str(keep)).replace("SUMMARY", str(tmp_path / "keep.json"))
              .replace("FILE", str(tmp_path / "FILE")))
    overrides = [option] if option.startswith("out=") else [f"out={keep}", option]
    with pytest.raises(UserError, match=match):
        sample(_cfg(tmp_path, f"object={cube}", *overrides))
    assert keep.read_bytes() == b"the user's grasps"
    assert not list((tmp_path / "DIR").iterdir()) and not list(tmp_path.glob(".*.tmp"))


# -- 4, 8: effgrasp-data mesh --------------------------------------------------------


@pytest.mark.parametrize("args, words", [
    (["--out", "MESH"], ["--out", "cube.obj", "is also an input"]),
    (["--out", "DIR"], ["--out", "is a directory"]),
    (["--json", "DIR"], ["--json", "is a directory"]),
    (["--json", "MESH"], ["--json", "is also an input"]),
    (["--out", "P/proxy.xyz"], ["--out", "proxy.xyz", "'.xyz'", ".obj, .stl, .ply, .glb, .off"]),
    (["--out", "P/proxy.gltf"], ["'.gltf'", ".glb"]),
    (["--out", "P/p.obj", "--json", "P/p.obj"], ["--json", "is also --out"]),
])
def test_data_mesh_refuses_bad_outputs_before_the_repair(tmp_path, cube, capsys, monkeypatch, args, words) -> None:
    import effgrasp.objects.model as model

    def no_repair(*a, **k):
        raise AssertionError("the mesh was loaded before the output path was checked")

    monkeypatch.setattr(model.ObjectModel, "from_file", no_repair)
    (tmp_path / "DIR").mkdir()
    args = [a.replace("MESH", str(cube)).replace("DIR", str(tmp_path / "DIR")).replace("P/", f"{tmp_path}/")
            for a in args]
    line = _one_line_error(capsys, data_main(["mesh", str(cube), *args]))
    assert all(w in line for w in words), line
    assert cube.read_text() == CUBE_OBJ
    assert not list((tmp_path / "DIR").iterdir()) and not list(tmp_path.glob(".*"))


def test_data_mesh_size_warning_is_printed_once_with_this_commands_option(tmp_path, cube, capsys, caplog) -> None:
    out = tmp_path / "proxy.off"
    assert data_main(["mesh", str(cube), "--scale", "100", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    everything = captured.out + captured.err + caplog.text
    assert everything.count("is outside 1 cm-50 cm") == 1, everything
    assert "is the mesh in metres? try --scale 1\n" in captured.out and "object_scale" not in everything
    assert load_mesh(out).faces.shape == (12, 3) and out.stat().st_mode & 0o044  # readable like any file
    assert data_main(["mesh", str(cube), "--scale", "100", "--size-check", "error"]) == 2
    assert "try --scale 1\n" in capsys.readouterr().err


# -- 5: a checkpoint whose weights do not fit its network ---------------------------


def test_load_weights_reports_a_mismatch_in_one_line() -> None:
    net = torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.Linear(3, 1))
    state = net.state_dict()
    assert weights_mismatch(net.state_dict(), state) is None
    load_weights(net, state, "ok.ckpt")
    partial = {k: v for k, v in state.items() if k != "1.bias"} | {"2.weight": torch.zeros(1)}
    with pytest.raises(InputError) as info:
        load_weights(net, partial, "bad.ckpt")
    assert str(info.value) == ("bad.ckpt: weights do not fit the network in its net_config (1 missing keys, e.g. "
                               "1.bias, 1 unexpected, e.g. 2.weight, 0 of another shape)")
    wider = dict(state) | {"0.weight": torch.zeros(4, 2)}
    with pytest.raises(InputError, match=r"1 of another shape, e.g. 0.weight: \(4, 2\) in the file, \(3, 2\) in"):
        load_weights(net, wider, "wide.ckpt")
    with pytest.raises(InputError, match="no 'state_dict'"):
        load_weights(net, None, "empty.ckpt")


def test_sample_an_incompatible_checkpoint_is_one_line(tmp_path, cube, keep, monkeypatch) -> None:
    """Needs `load_module` (effgrasp.modules.base) to load through `effgrasp.io.load_weights`."""
    ckpt = torch.load(CKPT, map_location="cpu", weights_only=False)
    dropped = [k for k in ckpt["state_dict"] if k.startswith("net.unet.")][:3]
    for key in dropped:
        del ckpt["state_dict"][key]
    wrong = tmp_path / "wrong.ckpt"
    torch.save(ckpt, wrong)
    monkeypatch.setattr(kernels, "warm_up_in_background", lambda: None)
    with pytest.raises(InputError) as info:
        sample(_compose("sample", [f"ckpt_path={wrong}", f"object={cube}", "n=1", "nfe=2", "guidance=none",
                                   f"out={keep}"], tmp_path))
    message = str(info.value)
    assert "\n" not in message and len(message) < 400, message
    assert f"{wrong}: weights do not fit the network in its net_config (3 missing keys, e.g. {dropped[0]}" in message
    assert keep.read_bytes() == b"the user's grasps"


# -- 5b: what the checkpoint's model kind cannot sample with ---------------------------


@pytest.mark.parametrize("overrides, words", [
    ([], ["synthetic_small_ddpm.ckpt (a 'ddpm' model) samples with guidance=gradient", "or guidance=none",
          "not EnergyFieldGuidance"]),
    (["guidance=gradient", "method=heun"], ["method=heun", "(a 'ddpm' model) samples by ancestral DDPM steps",
                                            "method=null", "method=ancestral"]),
])
def test_a_ddpm_checkpoint_refuses_flow_settings_before_any_work(tmp_path, cube, keep, no_work, overrides,
                                                                 words) -> None:
    cfg = _compose("sample", [f"ckpt_path={DDPM_CKPT}", f"object={cube}", "n=2", "nfe=2", f"out={keep}",
                              *overrides], tmp_path)
    with pytest.raises(ConfigError) as info:
        sample(cfg)
    message = str(info.value)
    assert "\n" not in message and all(w in message for w in words), message
    assert no_work["warm_up"] == 0 and keep.read_bytes() == b"the user's grasps"


def test_a_flow_checkpoint_refuses_the_ddpm_method_before_any_work(tmp_path, cube, keep, no_work) -> None:
    with pytest.raises(ConfigError, match=r"method must be one of \('euler', 'heun'\) for ckpt_path=.*"
                                          r"synthetic_small.ckpt \(a 'flow' model\), got 'ancestral'"):
        sample(_cfg(tmp_path, f"object={cube}", f"out={keep}", "method=ancestral"))


def test_train_and_sample_refuse_a_ddpm_guidance_in_the_same_words(tmp_path, cube, no_work) -> None:
    import hydra

    from effgrasp.cli.train import _check_guidance

    train_cfg = _compose("train", ["model=ddpm"], tmp_path)
    with pytest.raises(UserError) as trained:
        _check_guidance(train_cfg, hydra.utils.instantiate(train_cfg.model))
    with pytest.raises(ConfigError) as sampled:
        sample(_compose("sample", [f"ckpt_path={DDPM_CKPT}", f"object={cube}", f"out={tmp_path / 'g.pt'}"],
                        tmp_path))
    assert str(trained.value).startswith("model=ddpm samples with guidance=gradient")
    assert str(trained.value).removeprefix("model=ddpm") == str(sampled.value).split(" (a 'ddpm' model)", 1)[1]


def test_ddpm_grasps_record_ancestral_and_the_recording_ends_on_them(tmp_path, cube, monkeypatch) -> None:
    import effgrasp.viz as viz
    from effgrasp.io.grasps import load_grasps

    recorded = {}

    def fake_recording(path, mesh, hand, traj, energies, *args, **kwargs):
        recorded.update(traj=traj, energies=energies)
        return path

    monkeypatch.setattr(kernels, "warm_up_in_background", lambda: None)
    monkeypatch.setattr(viz, "write_trajectory_recording", fake_recording)
    out = tmp_path / "g.pt"
    summary = sample(_compose("sample", [f"ckpt_path={DDPM_CKPT}", f"object={cube}", "object_scale=1.0", "n=3",
                                         "nfe=3", "guidance=none", "n_surface_points=192", f"out={out}",
                                         f"rerun={tmp_path / 't.rrd'}", "rerun_grasps=2"], tmp_path))
    grasps = load_grasps(out)
    assert grasps["meta"]["method"] == "ancestral" and summary["method"] == "ancestral"
    assert json.loads(out.with_suffix(".json").read_text())["method"] == "ancestral"
    traj = recorded["traj"]
    assert traj.shape == (4, 2, 33) and torch.equal(traj[-1], grasps["states"][:2])


# -- 6: text that is not UTF-8 --------------------------------------------------------


def test_an_obj_with_a_latin1_comment_loads_as_the_clean_file(tmp_path) -> None:
    import pybullet_data

    duck = Path(pybullet_data.getDataPath()) / "duck.obj"
    latin1 = tmp_path / "duck.obj"  # beside no duck.mtl: the material is looked up and not found
    latin1.write_bytes(LATIN1_COMMENT + duck.read_bytes())
    clean = load_mesh(duck)
    assert (load_mesh(latin1).vertices == clean.vertices).all()
    beside = Path(pybullet_data.getDataPath()) / "duck.mtl"
    (tmp_path / "duck.mtl").write_bytes(beside.read_bytes())
    (tmp_path / "duckCM.png").write_bytes((beside.parent / "duckCM.png").read_bytes())
    assert load_mesh(latin1).visual.kind == clean.visual.kind == "texture"  # MTL and texture still found


@pytest.mark.parametrize("kind", ["stl_ascii", "ply_ascii", "ply_binary", "off"])
def test_other_text_formats_with_latin1_bytes_load(tmp_path, cube, kind) -> None:
    import trimesh

    mesh = load_mesh(cube)
    if kind == "stl_ascii":
        data = mesh.export(file_type="stl_ascii")
        data = data.encode() if isinstance(data, str) else data
        data, suffix = data.replace(b"solid", b"solid caf\xe9", 1), ".stl"
    elif kind.startswith("ply"):
        data = trimesh.exchange.ply.export_ply(mesh, encoding=kind.split("_")[1])
        data, suffix = data.replace(b"comment ", b"comment caf\xe9 ", 1), ".ply"
    else:
        data, suffix = LATIN1_COMMENT + trimesh.exchange.off.export_off(mesh).encode(), ".off"
    path = tmp_path / f"latin1{suffix}"
    path.write_bytes(data)
    with pytest.raises(UnicodeDecodeError):
        data.decode("utf-8")
    assert load_mesh(path).faces.shape == (12, 3)


def test_an_undecodable_file_is_not_reported_as_a_missing_module(tmp_path, monkeypatch) -> None:
    import trimesh

    def no_charset_module(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'charset_normalizer'")

    monkeypatch.setattr(trimesh, "load", no_charset_module)
    path = tmp_path / "scene.gltf"
    path.write_bytes(b'{"asset": {"generator": "caf\xe9"}}')
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    message = str(info.value)
    assert "No module" not in message and "charset" not in message, message
    assert message.endswith("could not be read as a .gltf triangle mesh (not UTF-8 text: byte 0xe9 at offset 28)")


# -- 7: objects files -----------------------------------------------------------------


def test_objects_file_mesh_paths_are_relative_to_the_json_folder(tmp_path, monkeypatch) -> None:
    folder = tmp_path / "lists"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "cube.obj").write_text(CUBE_OBJ)
    objs = folder / "objs.json"
    objs.write_text(json.dumps([{"name": "cube", "mesh_path": "meshes/cube.obj", "scale": 0.5}]))
    monkeypatch.chdir(tmp_path)  # where meshes/cube.obj does not exist
    assert read_objects_file(Path("lists/objs.json")) == [
        {"name": "cube", "mesh_path": str((folder / "meshes" / "cube.obj").resolve()), "scale": 0.5}]
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "cube.obj").write_text(CUBE_OBJ)  # one beside the cwd is not the one meant
    assert read_objects_file(objs)[0]["mesh_path"] == str((folder / "meshes" / "cube.obj").resolve())
    objs.write_text(json.dumps([{"name": "x", "mesh_path": "nope.obj"}]))
    with pytest.raises(UserError, match=r"entry 0 \(x\): no mesh file nope.obj \(relative paths are read from "):
        read_objects_file(objs)
    objs.write_text(json.dumps([{"name": "x", "mesh_path": 3}]))
    with pytest.raises(InputError, match="mesh_path must be a file path"):
        read_objects_file(objs)


def test_a_bad_later_object_fails_before_the_first_is_sampled(tmp_path, cube, keep, monkeypatch) -> None:
    from effgrasp.sampling import GraspSampler

    def no_sampling(*args, **kwargs):
        raise AssertionError("an object was sampled before every object was checked")

    monkeypatch.setattr(GraspSampler, "sample", no_sampling)
    flat = tmp_path / "tri.obj"
    flat.write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nf 1 2 3\n")  # a lone triangle: no volume
    objs = tmp_path / "objs.json"
    objs.write_text(json.dumps([{"name": "cube", "mesh_path": "cube.obj"}, {"name": "tri", "mesh_path": "tri.obj"}]))
    with pytest.raises(MeshError, match="tri.obj"):
        sample(_cfg(tmp_path, f"objects_file={objs}", f"out={keep}", "guidance=none"))
    assert keep.read_bytes() == b"the user's grasps"


# -- 9: the kernel warm-up thread -----------------------------------------------------


def test_sample_settings_fail_before_the_warm_up_thread_starts(tmp_path, cube, no_work) -> None:
    import hydra

    cfg = _cfg(tmp_path, f"object={cube}", "object_scale=-1", f"out={tmp_path / 'g.pt'}")
    assert calls_kernel(hydra.utils.instantiate(cfg.guidance), hydra.utils.instantiate(cfg.energy), "cpu")
    with pytest.raises(ConfigError, match="object_scale must be a finite number > 0"):
        sample(cfg)
    assert no_work["warm_up"] == 0


def test_sample_joins_the_warm_up_thread_before_a_late_error(tmp_path, cube, monkeypatch) -> None:
    """A problem found while the warm-up runs (here: the checkpoint) waits for the thread,
    so that the interpreter never exits with it inside numba (exit 134)."""
    release = threading.Event()

    def warm_up() -> None:
        release.wait()
        time.sleep(0.3)  # still inside the warm-up when the error reaches the caller, unless joined

    thread = threading.Thread(target=warm_up, daemon=True)

    def start():
        thread.start()
        return thread

    def bad_checkpoint(*args, **kwargs):
        release.set()  # the thread ends once the error is on its way
        raise InputError("bad.ckpt: not an effgrasp checkpoint")

    monkeypatch.setattr(kernels, "warm_up_in_background", start)
    monkeypatch.setattr(modules, "load_module", bad_checkpoint)
    with pytest.raises(InputError, match="not an effgrasp checkpoint"):
        sample(_cfg(tmp_path, f"object={cube}", f"out={tmp_path / 'g.pt'}"))
    assert thread.ident is not None and not thread.is_alive()


def test_save_grasps_writes_through_the_atomic_helper(tmp_path, monkeypatch) -> None:
    """Grasp files are written like every other output: readable by others (not mkstemp's
    0600), through `effgrasp.atomic`, and a failed write keeps the old file."""
    import os

    import effgrasp.io.grasps as grasps

    out = tmp_path / "g.pt"
    grasps.save_grasps(out, torch.zeros(2, 33), [0, 0], [{"name": "a", "mesh_path": "/a.obj"}])
    assert grasps.load_grasps(out)["states"].shape == (2, 33)
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask

    def full_disk(path, data):
        raise OSError("No space left on device")

    monkeypatch.setattr(grasps, "atomic_write_bytes", full_disk)
    with pytest.raises(OSError):
        grasps.save_grasps(out, torch.ones(1, 33), [0], [{"name": "b", "mesh_path": "/b.obj"}])
    assert grasps.load_grasps(out)["states"].shape == (2, 33) and not list(tmp_path.glob(".*"))


def test_the_default_checkpoint_is_found_from_another_folder(tmp_path, monkeypatch) -> None:
    from effgrasp.cli.config import CONF_DIR
    from effgrasp.cli.sample_inputs import checkpoint_path
    from omegaconf import OmegaConf

    monkeypatch.chdir(tmp_path)  # no checkpoints/ here
    found = checkpoint_path(OmegaConf.create({"ckpt_path": "checkpoints/synthetic_small.ckpt"}))
    assert found == CONF_DIR.parent / "checkpoints" / "synthetic_small.ckpt"
    with pytest.raises(Exception, match="checkpoint not found: ckpt_path=checkpoints/none.ckpt"):
        checkpoint_path(OmegaConf.create({"ckpt_path": "checkpoints/none.ckpt"}))


def test_evaluate_is_refused_before_sampling_where_the_grasps_pose_another_hand() -> None:
    """Bug: effgrasp-sample evaluate=true with a model of DGA states sampled everything,
    then ended in the evaluator's ValueError (a traceback, no summary)."""
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    from effgrasp.cli.sample_parts import check_evaluable
    from effgrasp.errors import ConfigError

    dga = SimpleNamespace(hand_convention="dga_urdf", data_info={"dataset": "dexgraspnet"})
    mjcf = SimpleNamespace(hand_convention="gymnasium_mjcf", data_info={"dataset": "synthetic"})
    with pytest.raises(ConfigError, match="evaluate=true: .*trained on dexgraspnet states.*drop evaluate=true"):
        check_evaluable(OmegaConf.create({"evaluate": True, "hand_urdf": None}), "dga.ckpt", dga, None)
    check_evaluable(OmegaConf.create({"evaluate": False, "hand_urdf": None}), "dga.ckpt", dga, None)
    check_evaluable(OmegaConf.create({"evaluate": True, "hand_urdf": None}), "mjcf.ckpt", mjcf, None)
    urdf = SimpleNamespace(record=lambda: {"name": "shadowhand"})
    with pytest.raises(ConfigError, match="hand_urdf=dga.urdf is another hand"):
        check_evaluable(OmegaConf.create({"evaluate": True, "hand_urdf": "dga.urdf"}), "mjcf.ckpt", mjcf, urdf)


# -- 10: the walkthrough's findings ---------------------------------------------------


def _metrics_both(errors: int, div_objects: int) -> dict:
    """What `evaluate(..., engine="both")` returns, the figures the summary keeps."""
    engine = {"suc6": 25.0, "suc1": 50.0, "valid": 25.0, "div": 0.0 if not div_objects else 0.21,
              "div_objects": div_objects, "errors": errors}
    return {"n": 4, **engine, "pen_mm": 32189.48, "valid_pen_mm": 5.0, "failed_objects": [], "objects": [],
            **{f"{k}_{name}": v for name in ("pybullet", "mujoco") for k, v in engine.items()},
            "agreement": {"agreement": 100.0, "kappa": 1.0}, "engine": "both",
            "engines": {"pybullet": {"version": "3"}, "mujoco": {"version": "4"}}, "seconds": 1.0}


def _summary(sim: dict) -> dict:
    return {"guidance": None, "n": 4, "objects": 1, "kind": "flow", "method": "euler", "nfe": 10,
            "ms_per_grasp": 1.0, "energy": {}, "grasps": "g.pt", "sim": sim}


def test_sample_summary_shows_what_effgrasp_eval_shows(capsys) -> None:
    """Walkthrough: the summary printed `Pen / Div 32189.48 mm / 0.000 rad` where eval shows
    Div '-' (no object with two Suc.6 grasps), no errors line for 3 solver blow-ups, and
    pybullet's Suc.6 / Suc.1 / valid unlabelled under eval_engine=both."""
    from effgrasp.cli.sample import _print
    from effgrasp.sim.report import sim_summary

    sim = sim_summary(_metrics_both(errors=3, div_objects=0))
    assert sim["errors"] == 3 and sim["errors_mujoco"] == 3 and sim["engines"] == ["pybullet", "mujoco"]
    _print(_summary(sim))
    out = capsys.readouterr().out
    assert "Pen / Div (Div: pybullet)     32189.48 mm / - rad\n" in out, out
    assert "Suc.6 / Suc.1 (pybullet)          25.0 / 50.0 %\n" in out, out
    assert "valid (pybullet, Pen < 5 mm)      25.0 %\n" in out, out
    assert "errors (pybullet)                    3" in out, out
    assert "per engine                   Suc.6 agreement 100.0 %\n" in out, out
    assert "    mujoco    Suc.6  25.0 %  Suc.1  50.0 %  valid  25.0 %  errors 3\n" in out, out
    _print(_summary(sim_summary({**_metrics_both(errors=0, div_objects=1), "engine": "pybullet",
                                 "engines": {"pybullet": {}}})))
    out = capsys.readouterr().out
    assert "mm / 0.210 rad" in out and "errors" not in out and "per engine" not in out, out


def test_a_folder_given_as_a_mesh_is_called_a_folder(tmp_path, cube, no_work, capsys) -> None:
    """Walkthrough: `object=DIR` said `no such mesh file`, `effgrasp-data mesh DIR` said
    `mesh file not found`: the path exists."""
    with pytest.raises(UserError, match=r"object=.*: is a folder, not a mesh file"):
        sample(_cfg(tmp_path, f"object={tmp_path}", f"out={tmp_path / 'g.pt'}"))
    objs = tmp_path / "objs.json"
    objs.write_text(json.dumps([{"name": "here", "mesh_path": "."}]))
    with pytest.raises(UserError, match=r"entry 0 \(here\): mesh_path \. is a folder, not a mesh file"):
        read_objects_file(objs)
    line = _one_line_error(capsys, data_main(["mesh", str(tmp_path)]))
    assert f"{tmp_path}: is a folder, not a mesh file" in line, line
    with pytest.raises(MeshError, match="is a folder, not a mesh file"):
        load_mesh(tmp_path)


def test_objects_file_refuses_two_entries_of_one_name(tmp_path, cube) -> None:
    """Walkthrough: two entries named alike were sampled, and every table showed two rows
    of that name."""
    objs = tmp_path / "objs.json"
    objs.write_text(json.dumps([{"name": "can", "mesh_path": "cube.obj"}, {"name": "box", "mesh_path": "cube.obj"},
                                {"name": "can", "mesh_path": "cube.obj", "scale": 0.5}]))
    with pytest.raises(InputError, match=r"objects_file=.*objs.json: entries 0 and 2 are both named 'can'"):
        read_objects_file(objs)


@pytest.mark.parametrize("option, match", [
    ("out=P/o.stl", r"out=.*o.stl: a grasp file \(a torch file\) must end in .pt, not .stl; use e.g. out=.*o.pt$"),
    ("out=P/grasps", r"out=.*grasps: a grasp file \(a torch file\) must end in .pt; use e.g. out=.*grasps.pt$"),
    ("rerun=P/r.txt", r"rerun=.*r.txt: a rerun recording must end in .rrd, not .txt; use e.g. rerun=.*r.rrd$"),
])
def test_sample_refuses_output_suffixes_that_misname_the_file(tmp_path, cube, keep, no_work, option, match) -> None:
    """Walkthrough: out=o.stl wrote a torch file that passes for a mesh, rerun=r.txt a recording."""
    option = option.replace("P/", f"{tmp_path}/")
    overrides = [option] if option.startswith("out=") else [f"out={keep}", option]
    with pytest.raises(UserError, match=match):
        sample(_cfg(tmp_path, f"object={cube}", *overrides))
    assert keep.read_bytes() == b"the user's grasps" and not list(tmp_path.glob("o.*"))


def test_sample_takes_the_output_suffixes_in_any_case(tmp_path) -> None:
    from omegaconf import OmegaConf

    from effgrasp.cli.sample_settings import output_paths

    cfg = OmegaConf.create({"out": str(tmp_path / "G.PT"), "rerun": str(tmp_path / "T.RRD"), "evaluate": False})
    assert output_paths(cfg, [])["rerun"] == tmp_path / "T.RRD"
