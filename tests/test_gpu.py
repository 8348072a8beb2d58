"""GPU paths (`make test-gpu` on a CUDA machine; deselected on CPU-only machines and CI)."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from test_config import _compose, _instantiate_train_parts
from test_data_modules import write_fixture

from data_modules.dexgraspnet import DexGraspNetDataModule
from effgrasp.energy import PhysicsEnergy
from effgrasp.flow import EnergyFieldGuidance
from effgrasp.hand import ShadowHand
from effgrasp.modules import FlowMatchingModule
from effgrasp.nets import build_net
from effgrasp.objects.shapes import make_object

pytestmark = pytest.mark.gpu


def test_gpu_trainer_configs_build(tmp_path) -> None:
    for trainer in ("gpu", "ddp"):
        _instantiate_train_parts(_compose("train", [f"trainer={trainer}", "trainer.devices=1"], tmp_path))


def test_fit_and_guided_sampling_on_cuda(tmp_path) -> None:
    write_fixture(DexGraspNetDataModule, tmp_path / "d")
    dm = DexGraspNetDataModule(root=tmp_path / "d", num_points=256, batch_size=8, bounds="hand", grasps_per_cloud=2)
    module = FlowMatchingModule(build_net("small", 33), nfe=4)
    L.Trainer(accelerator="gpu", devices=1, max_epochs=1, logger=False, enable_checkpointing=False,
              default_root_dir=tmp_path).fit(module, dm)
    module = module.cuda()
    hand = ShadowHand(device="cuda", n_surface_points=512)
    obj = make_object("mug", 0).to("cuda")
    gen = torch.Generator(device="cuda").manual_seed(0)
    out = module.sampler().sample(obj.points[:256], obj.normals[:256], 8,
                                  guidance=lambda fn: EnergyFieldGuidance(fn, num_proposals=16), hand=hand, obj=obj,
                                  energy=PhysicsEnergy(), generator=gen)
    assert out.states.device.type == "cuda" and torch.isfinite(out.states).all()
    e_gpu = PhysicsEnergy()(hand, obj, out.states)
    e_cpu = PhysicsEnergy()(ShadowHand(n_surface_points=512), make_object("mug", 0), out.states.cpu())  # fused CPU kernel
    assert torch.allclose(e_gpu.total.cpu(), e_cpu.total, atol=1e-4)
