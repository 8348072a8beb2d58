"""Validation callbacks: sampling, simulation and rerun during a (tiny) training run."""

from __future__ import annotations

import functools
import logging
from types import SimpleNamespace

import lightning as L
import pytest
import torch
from rerun.chunk import RrdReader
from test_data_modules import write_fixture

from callbacks import GuidedSamplingCallback, RerunTrajectoryCallback, SimulationEvalCallback
from data_modules.dexgraspnet import DexGraspNetDataModule
from effgrasp.energy import PhysicsEnergy
from effgrasp.errors import ConfigError
from effgrasp.flow import EnergyFieldGuidance
from effgrasp.io.grasps import load_grasps, save_grasps
from effgrasp.modules import FlowMatchingModule
from effgrasp.nets import build_net


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("dexgraspnet")
    write_fixture(DexGraspNetDataModule, root)
    return root


def _fit(tmp_path, data_root, callbacks, epochs: int = 2) -> tuple[L.Trainer, FlowMatchingModule]:
    # the fixture's states are of the simulated hand (the file layout is DGA's)
    dm = DexGraspNetDataModule(root=data_root, num_points=256, batch_size=8, bounds="hand",
                               hand_convention="gymnasium_mjcf")
    module = FlowMatchingModule(build_net("small", 33), nfe=3)
    trainer = L.Trainer(accelerator="cpu", max_epochs=epochs, logger=L.pytorch.loggers.CSVLogger(tmp_path),
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        num_sanity_val_steps=0, default_root_dir=tmp_path, callbacks=callbacks)
    trainer.fit(module, dm)
    return trainer, module


def _sampling(**kwargs) -> GuidedSamplingCallback:
    guidance = functools.partial(EnergyFieldGuidance, num_proposals=4, sigma_local=0.05, tau=0.05, scale=30.0)
    return GuidedSamplingCallback(every_n_epochs=2, max_objects=1, grasps_per_object=2, guidance=guidance,
                                  energy=PhysicsEnergy(), n_surface_points=256, **kwargs)


def test_sampling_and_rerun_callbacks_write_files_and_log(tmp_path, data_root, caplog) -> None:
    sampling, rerun = _sampling(), RerunTrajectoryCallback(n_grasps=2)
    with caplog.at_level(logging.INFO):
        trainer, _ = _fit(tmp_path, data_root, [sampling, rerun])
    # The evaluation says what it does (it runs long after the validation bar has ended).
    assert "[guided_sampling] epoch 1: sampling 1 objects x 2 grasps (vanilla, guided, NFE 3)" in caplog.text
    assert sampling.keep_trajectories, "a rerun callback asks the sampler to keep trajectories"
    assert sampling.latest["epoch"] == 1  # epoch 2 of 2 (every_n_epochs=2), not epoch 1
    for variant in ("vanilla", "guided"):
        grasps = load_grasps(sampling.latest["files"][variant])
        assert grasps["states"].shape == (2, 33) and grasps["meta"]["variant"] == variant
        assert f"val/{variant}/erf" in trainer.callback_metrics
        rrd = tmp_path / "rerun" / f"epoch001_{variant}.rrd"
        assert rrd.is_file()
        entities = RrdReader(rrd).store().schema().entity_paths()
        assert "/grasps/1/hand" in entities and "/energy/spf/0" in entities


def test_a_failing_evaluation_does_not_stop_training(tmp_path, data_root, monkeypatch) -> None:
    sampling = _sampling()

    def broken(*args, **kwargs):
        raise RuntimeError("simulated sampler failure")

    monkeypatch.setattr(FlowMatchingModule, "sampler", broken)
    with pytest.warns(UserWarning, match="guided_sampling failed"):
        trainer, _ = _fit(tmp_path, data_root, [sampling])
    assert trainer.current_epoch == 2 and sampling.failures == 1
    assert trainer.callback_metrics["val/guided_sampling_failed"] == 1.0


@pytest.mark.slow
def test_simulation_callback_logs_paper_metrics(tmp_path, data_root) -> None:
    sampling, sim = _sampling(), SimulationEvalCallback(workers=1)
    trainer, _ = _fit(tmp_path, data_root, [sampling, sim])
    for key in ("val/suc6", "val/suc1", "val/pen_mm", "val/guided/suc6", "val/vanilla/suc1"):
        assert key in trainer.callback_metrics, key
    assert 0.0 <= float(trainer.callback_metrics["val/suc6"]) <= 100.0
    assert (tmp_path / "samples" / "epoch001_guided.metrics.json").is_file()


def test_grasps_of_another_hand_are_not_simulated_and_dga_states_on_the_mjcf_hand_are_flagged(tmp_path) -> None:
    """Bugs: with hand_urdf (DGA's datasets) every evaluation epoch failed in the evaluator
    with the same error; without it the DGA states were posed on the MJCF hand silently."""
    from effgrasp.sim.evaluate import SIMULATED_HAND

    def samples(name: str) -> dict:  # a grasp file whose states pose hand `name`
        path = tmp_path / f"{name}.pt"
        save_grasps(path, torch.zeros(1, 33), torch.zeros(1, dtype=torch.long), [{"name": "o", "mesh_path": "o.obj"}],
                    hand={"name": name})
        return {"files": {"guided": path}}

    sim = SimulationEvalCallback(workers=1)
    assert sim._simulable(samples(SIMULATED_HAND))
    with pytest.warns(UserWarning, match="simulate 'shadowhand_gymnasium_robotics' only"):
        assert not sim._simulable(samples("shadowhand"))
    assert not sim._simulable(samples("shadowhand"))  # warned once per run, not every epoch

    trainer = _StubTrainer(SimpleNamespace(hand_convention="dga_urdf"))
    with pytest.warns(UserWarning, match="DGA's ShadowHand URDF convention"):
        _sampling().setup(trainer, None, "fit")
    import warnings

    urdf = tmp_path / "dga.urdf"
    urdf.write_text("<robot/>")  # only named here: the hand is built at the first evaluation
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _sampling(hand_urdf=str(urdf)).setup(trainer, None, "fit")  # the user said which hand
        _sampling().setup(_StubTrainer(SimpleNamespace(hand_convention="gymnasium_mjcf")), None, "fit")


class _StubTrainer:
    """What the callbacks' `setup` reads of a trainer (weak-referenceable, as a Trainer is,
    for `shared_results`)."""

    def __init__(self, datamodule: object = None) -> None:
        self.datamodule = datamodule


_G, _R = "callbacks.guided_sampling", "callbacks.rerun_trajectory"
_BAD_SETTINGS = [
    (GuidedSamplingCallback, {"split": "tset"}, f"{_G}.split='tset': expected one of train, val, test"),
    (GuidedSamplingCallback, {"nfe": 0}, f"{_G}.nfe=0: expected an integer >= 1"),
    (GuidedSamplingCallback, {"max_objects": 2.5}, f"{_G}.max_objects=2.5: expected an integer >= 1"),
    (GuidedSamplingCallback, {"grasps_per_object": 0}, f"{_G}.grasps_per_object=0: expected an integer >= 1"),
    (GuidedSamplingCallback, {"every_n_epochs": -1}, f"{_G}.every_n_epochs=-1: expected an integer >= 0"),
    (GuidedSamplingCallback, {"n_surface_points": 0}, f"{_G}.n_surface_points=0: expected an integer >= 1"),
    (GuidedSamplingCallback, {"hand_urdf": "/no/such/hand.urdf"},
     f"{_G}.hand_urdf='/no/such/hand.urdf': expected a hand URDF file or null; there is no such file"),
    (GuidedSamplingCallback, {"guidance": functools.partial(EnergyFieldGuidance, tau=0.0)},
     "guidance.tau must be finite and > 0 (e.g. 0.01..1), got 0.0"),
    (RerunTrajectoryCallback, {"variants": ["vanilla", "guidded"]},
     f"{_R}.variants='guidded': expected one of vanilla, guided"),
    (RerunTrajectoryCallback, {"mode": "mesh3d"}, f"{_R}.mode='mesh3d': expected one of mesh, points"),
    (RerunTrajectoryCallback, {"n_grasps": 0}, f"{_R}.n_grasps=0: expected an integer >= 1"),
    (RerunTrajectoryCallback, {"object_index": -1}, f"{_R}.object_index=-1: expected an integer >= 0"),
]


@pytest.mark.parametrize("cls, kwargs, message", _BAD_SETTINGS, ids=[str(k) for _, k, _ in _BAD_SETTINGS])
def test_bad_settings_are_refused_when_the_callback_is_built(cls, kwargs: dict, message: str) -> None:
    """Bug: a typo surfaced at the first evaluation (epochs in) as a warning with a bare KeyError."""
    with pytest.raises(ConfigError) as error:
        cls(**kwargs)
    assert str(error.value) == message


def test_settings_that_need_the_data_or_the_model_are_refused_before_training(tmp_path, data_root) -> None:
    no_test_grasps = SimpleNamespace(datasets={"train": [0], "val": [0], "test": []})
    with pytest.raises(ConfigError, match=r"callbacks.guided_sampling.split='test': expected a split with grasps"):
        _sampling(split="test").setup(_StubTrainer(no_test_grasps), None, "fit")
    ddpm = SimpleNamespace(diffusion=SimpleNamespace(num_steps=10))
    with pytest.raises(ConfigError, match=r"callbacks.guided_sampling.nfe=20: expected an integer in \[1, 10\]"):
        _sampling(nfe=20).setup(_StubTrainer(), ddpm, "fit")
    # object_index against the objects sampled, whatever the order of the callbacks; raised
    # by fit (an evaluation's error would only be warned about)
    rerun = RerunTrajectoryCallback(object_index=1)
    with pytest.raises(ConfigError, match=r"rerun_trajectory.object_index=1: expected an integer in \[0, 0\]"):
        _fit(tmp_path, data_root, [rerun, _sampling()])
