"""Every Hydra config group option and every experiment composes and instantiates."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

from effgrasp.cli.config import CONF_DIR

REPO = Path(__file__).resolve().parents[1]


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def _compose(name: str, overrides: list[str], tmp_path) -> DictConfig:
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(name, overrides=overrides)
    with open_dict(cfg):
        cfg.paths.root_dir = str(REPO)
        cfg.paths.log_dir = str(tmp_path / "logs")
        cfg.paths.output_dir = str(tmp_path / "run")
    return cfg


def _instantiate_train_parts(cfg: DictConfig) -> None:
    dm = hydra.utils.instantiate(cfg.data)
    assert dm.state_dim == (33 if cfg.data.rotation == "state" else 27)
    model = hydra.utils.instantiate(cfg.model)
    assert model.net.d_x == dm.state_dim
    if cfg.get("guidance") is not None:
        factory = hydra.utils.instantiate(cfg.guidance)
        guidance = factory(lambda x: x.sum(-1))  # any energy_fn: validates every guidance argument
        assert guidance.scale >= 0
    energy = hydra.utils.instantiate(cfg.energy)
    assert energy.variant in ("eff", "original")
    for conf in (cfg.get("callbacks") or {}).values():
        if conf is not None and "_target_" in conf:
            hydra.utils.instantiate(conf)
    for conf in (cfg.get("logger") or {}).values():
        if conf is not None and "_target_" in conf:
            hydra.utils.instantiate(conf)
    trainer_cfg = cfg.trainer
    if trainer_cfg.accelerator == "gpu" and not torch.cuda.is_available():
        # Composed and checked; built on the CPU here (tests/test_gpu.py builds it on a GPU).
        with open_dict(trainer_cfg):
            trainer_cfg.accelerator, trainer_cfg.devices = "cpu", 1
            trainer_cfg.pop("strategy", None)
            trainer_cfg.pop("sync_batchnorm", None)
    hydra.utils.instantiate(trainer_cfg, logger=False)


GROUPS = ["data", "model", "model/net", "sampler", "guidance", "energy", "trainer", "logger", "callbacks", "debug"]


@pytest.mark.parametrize("group, option", [(g, o) for g in GROUPS for o in _options(g)])
def test_every_train_group_option_instantiates(tmp_path, group: str, option: str) -> None:
    overrides = [f"{group}={option}"]
    if group == "sampler" and option == "ddpm":
        overrides.append("model=ddpm")
    cfg = _compose("train", overrides, tmp_path)
    _instantiate_train_parts(cfg)


@pytest.mark.parametrize("experiment", _options("experiment"))
def test_every_experiment_instantiates(tmp_path, experiment: str) -> None:
    cfg = _compose("train", [f"experiment={experiment}"], tmp_path)
    assert cfg.task_name != "train", "an experiment names its task"
    _instantiate_train_parts(cfg)


@pytest.mark.parametrize("study", _options("study"))
def test_sample_config_and_studies_compose(tmp_path, study: str) -> None:
    cfg = _compose("sample", [f"study={study}"], tmp_path)
    assert cfg.evaluate is True and cfg.data._target_.endswith("SyntheticDataModule")
    hydra.utils.instantiate(cfg.energy)
    base = _compose("sample", ["guidance=none", "object=mug.obj"], tmp_path)
    assert base.guidance is None and base.get("data") is None


@pytest.mark.parametrize("launcher", _options("hydra/launcher"))
def test_launchers_compose(tmp_path, launcher: str) -> None:
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    assert "Launcher" in cfg.hydra.launcher._target_


def test_paper_defaults_are_the_papers() -> None:
    cfg = _compose("train", [], Path("/tmp"))
    assert cfg.model.sigma_min == 1e-5 and cfg.model.optimizer.lr == 1e-4
    assert cfg.sampler.nfe == 100 and cfg.sampler.method == "euler"
    assert cfg.guidance.scale == 30.0 and cfg.guidance.tau == 0.05
    assert (cfg.energy.w_erf, cfg.energy.w_spf, cfg.energy.w_srf) == (0.4, 0.4, 0.4)
