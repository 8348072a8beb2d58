"""LightningModules: training, checkpoints (kind checks, exact resume) and sampling."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from test_data_modules import write_fixture

from callbacks import ModelCheckpoint
from data_modules.dexgraspnet import DexGraspNetDataModule
from effgrasp.energy import PhysicsEnergy
from effgrasp.errors import ConfigError
from effgrasp.flow import EnergyFieldGuidance
from effgrasp.hand import ShadowHand
from effgrasp.modules import DiffusionModule, FlowMatchingModule, load_module
from effgrasp.nets import build_net
from effgrasp.objects.shapes import make_object
from effgrasp.sampling import GraspSampler


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("dexgraspnet")
    write_fixture(DexGraspNetDataModule, root)
    return root


def _trainer(tmp_path, **kwargs) -> L.Trainer:
    return L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                     default_root_dir=tmp_path, deterministic=True, **kwargs)


@pytest.mark.parametrize("cls", [FlowMatchingModule, DiffusionModule])
def test_fast_dev_run_and_checkpoint_round_trip(tmp_path, data_root, cls) -> None:
    dm = DexGraspNetDataModule(root=data_root, num_points=256, batch_size=8)
    module = cls(build_net("small", 33), nfe=4)
    trainer = _trainer(tmp_path, max_epochs=1, enable_checkpointing=False)
    trainer.fit(module, dm)
    assert trainer.global_step == 2  # 12 training grasps / batch 8
    assert torch.allclose(module.lower, dm.lower) and module.data_info["dataset"] == "dexgraspnet"
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    loaded = load_module(path)
    assert type(loaded) is cls and loaded.rotation == "state"
    assert loaded.data_info["num_points"] == module.data_info["num_points"] == 256
    for a, b in zip(module.net.state_dict().values(), loaded.net.state_dict().values()):
        assert torch.equal(a, b)
    pts, nrm = dm.object_points("obj_d", 1.0, n=256)
    out = loaded.sampler().sample(pts, nrm, 3, generator=torch.Generator().manual_seed(0), return_trajectory=True)
    assert out.states.shape == (3, 33) and out.trajectory.shape == (5, 3, 33)
    assert torch.isfinite(out.states).all()
    lim = dm.lower[9:], dm.upper[9:]
    assert ((out.states[:, 9:] >= lim[0] - 1e-5) & (out.states[:, 9:] <= lim[1] + 1e-5)).all()


def test_checkpoint_of_another_kind_is_refused(tmp_path, data_root) -> None:
    dm = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8)
    trainer = _trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    trainer.fit(DiffusionModule(build_net("small", 33), nfe=2), dm)
    trainer.save_checkpoint(tmp_path / "ddpm.ckpt")
    flow = FlowMatchingModule(build_net("small", 33))
    with pytest.raises(ValueError, match="'ddpm' model"):
        flow.on_load_checkpoint(torch.load(tmp_path / "ddpm.ckpt", weights_only=False))
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.ckpt"):
        load_module(tmp_path / "junk.ckpt")
    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        load_module(tmp_path / "missing.ckpt")


def test_state_size_mismatch_is_reported_before_training(tmp_path, data_root) -> None:
    dm = DexGraspNetDataModule(root=data_root, num_points=128, rotation="object")
    with pytest.raises(ValueError, match="D = 33 .* D = 27"):
        _trainer(tmp_path, max_steps=1).fit(FlowMatchingModule(build_net("small", 33)), dm)


class _CtrlCInValidation(L.Callback):
    """Ctrl-C in the first epoch's validation, as during the evaluation callbacks."""

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch == 0:
            raise KeyboardInterrupt


@pytest.mark.parametrize("grasps_per_cloud, interrupt", [(1, False), (3, False), (1, True)],
                         ids=["1", "3", "ctrl-c-in-validation"])
def test_resume_matches_uninterrupted_training(tmp_path, data_root, grasps_per_cloud: int, interrupt: bool) -> None:
    def run(directory, epochs, ckpt_path=None, extra=()) -> tuple[FlowMatchingModule, L.Trainer]:
        L.seed_everything(0, workers=True)
        dm = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8, grasps_per_cloud=grasps_per_cloud)
        module = FlowMatchingModule(build_net("small", 33), ema_decay=0.9)
        ckpt = ModelCheckpoint(dirpath=directory, save_last=True)
        trainer = _trainer(directory, max_epochs=epochs, callbacks=[*extra, ckpt], num_sanity_val_steps=0)
        trainer.fit(module, dm, ckpt_path=ckpt_path)
        return module, trainer

    straight, t_straight = run(tmp_path / "a", 2)
    if interrupt:  # the epoch is kept although Lightning never reached its own save
        with pytest.raises(SystemExit):
            run(tmp_path / "b", 2, extra=[_CtrlCInValidation()])
        assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=False)["global_step"] == 2
    else:
        run(tmp_path / "b", 1)
    resumed, t_resumed = run(tmp_path / "b", 2, ckpt_path=tmp_path / "b" / "last.ckpt")
    assert t_straight.global_step == t_resumed.global_step == 4
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), f"{name} differs after resume"
    # Resuming from a checkpoint that predates a data_info field keeps what setup() found.
    old = torch.load(tmp_path / "b" / "last.ckpt", weights_only=False)
    del old["effgrasp"]["num_points"]
    resumed.on_load_checkpoint(old)
    assert resumed.data_info["num_points"] == 128 and resumed.data_info["dataset"] == "dexgraspnet"
    opt_a = t_straight.optimizers[0].state_dict()["state"]
    opt_b = t_resumed.optimizers[0].state_dict()["state"]
    for k in opt_a:
        assert torch.allclose(opt_a[k]["exp_avg"], opt_b[k]["exp_avg"], atol=1e-7)
        assert int(opt_a[k]["step"]) == int(opt_b[k]["step"]) == 4


def test_guided_sampling_calls_the_energy_once_per_step(data_root) -> None:
    dm = DexGraspNetDataModule(root=data_root, num_points=256, bounds="hand")
    dm.setup()
    module = FlowMatchingModule(build_net("small", 33), nfe=6)
    module.lower.copy_(dm.lower)
    module.upper.copy_(dm.upper)
    hand = ShadowHand(n_surface_points=256)
    obj = make_object("box", seed=0, n_points=1024)
    calls = []

    def factory(energy_fn):
        def counted(x):
            calls.append(tuple(x.shape))
            return energy_fn(x)

        return EnergyFieldGuidance(counted, num_proposals=8, sigma_local=0.1, tau=0.05, scale=30.0)

    out = module.sampler().sample(obj.points[:256], obj.normals[:256], 4, guidance=factory, hand=hand, obj=obj,
                                  energy=PhysicsEnergy(), generator=torch.Generator().manual_seed(1))
    assert calls == [(4, 8, 33)] * 6
    assert torch.isfinite(out.states).all() and len(out.guidance_stats) == 6
    with pytest.raises(ValueError, match="hand and the object"):
        module.sampler().sample(obj.points[:256], None, 2, guidance=factory)


def test_ddpm_physics_losses_train_and_are_off_by_default(tmp_path, data_root) -> None:
    dm = DexGraspNetDataModule(root=data_root, num_points=256, batch_size=8, bounds="hand")
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    plain = DiffusionModule(build_net("small", 33))
    physics = DiffusionModule(build_net("small", 33), physics_weights={"erf": 0.3, "spf": 1.0, "srf": 1.0},
                              physics_points=128)
    physics.net.load_state_dict(plain.net.state_dict())
    for m in (plain, physics):
        m.lower.copy_(dm.lower)
        m.upper.copy_(dm.upper)
    gen = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    base, extra = plain.loss(plain.net, batch, gen()), physics.loss(physics.net, batch, gen())
    assert plain.physics_weights is None and extra > base  # same noise draw, plus non-negative terms
    extra.backward()
    assert all(p.grad is not None for p in physics.net.parameters() if p.requires_grad)
    with pytest.raises(ValueError, match="physics_weights"):
        DiffusionModule(build_net("small", 33), physics_weights={"pen": 1.0})


def test_ddpm_physics_losses_refuse_dga_states_on_the_mjcf_hand(tmp_path, data_root) -> None:
    weights = {"erf": 0.3, "spf": 1.0, "srf": 1.0}
    dga = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8)
    with pytest.raises(ConfigError, match=r"hand_convention=dga_urdf.*model\.hand_urdf"):
        _trainer(tmp_path, max_steps=1, enable_checkpointing=False).fit(
            DiffusionModule(build_net("small", 33), nfe=2, physics_weights=weights, physics_points=64), dga)
    # the same files labelled as poses of the simulated hand train, and so do DGA states without physics losses
    mjcf = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8, hand_convention="gymnasium_mjcf")
    trainer = _trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    trainer.fit(DiffusionModule(build_net("small", 33), nfe=2, physics_weights=weights, physics_points=64), mjcf)
    assert trainer.global_step == 1
    trainer = _trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    trainer.fit(DiffusionModule(build_net("small", 33), nfe=2), dga)
    assert trainer.global_step == 1


@pytest.mark.parametrize("cls", [FlowMatchingModule, DiffusionModule])
def test_fast_dev_run_on_the_shipped_synthetic_dataset(tmp_path, cls) -> None:
    from data_modules.synthetic import SyntheticDataModule

    dm = SyntheticDataModule(num_points=256, batch_size=16)
    trainer = _trainer(tmp_path, fast_dev_run=True)
    trainer.fit(cls(build_net("small", 33), nfe=2), dm)
    assert trainer.global_step == 1 and dm.name == "synthetic"


# -- GraspSampler: input dtypes, n, trajectories, methods, rotations -------------------------


def _sampler(kind: str = "flow", rotation: str = "state", **kwargs) -> GraspSampler:
    """An untrained small network behind a GraspSampler with tight joint limits (so the
    final clamp changes the states) and the hand's state bounds."""
    from effgrasp.flow import GaussianDiffusion

    dim = 33 if rotation == "state" else 27
    torch.manual_seed(0)
    net = build_net("small", dim).eval()
    lower = -torch.ones(dim)
    upper = torch.ones(dim)
    lower[:3], upper[:3] = -0.1, 0.1  # metres
    limits = torch.tensor([[-0.2, 0.2]]).expand(24, 2).clone()
    extra = {"diffusion": GaussianDiffusion(num_steps=10)} if kind == "ddpm" else {}
    return GraspSampler(net, lower, upper, rotation=rotation, kind=kind, nfe=4, joint_limits=limits,
                        **extra, **kwargs)


def _cloud() -> tuple[torch.Tensor, torch.Tensor]:
    obj = make_object("box", seed=0, n_points=256)
    return obj.points, obj.normals


def test_sampler_casts_float64_clouds_to_the_network_dtype() -> None:
    pts, nrm = _cloud()
    sampler = _sampler()
    single = sampler.sample(pts.float(), nrm.float(), 3, generator=torch.Generator().manual_seed(0))
    double = sampler.sample(pts.double(), nrm.double(), 3, generator=torch.Generator().manual_seed(0))
    assert double.states.dtype == torch.float32
    assert torch.equal(double.states, single.states)


@pytest.mark.parametrize("n", [2.5, "3", 0, True, None])
def test_sampler_n_must_be_an_integer(n) -> None:
    pts, nrm = _cloud()
    with pytest.raises(ConfigError, match=r"n \(grasps\) must be an integer >= 1, got " + repr(n).replace("(", r"\(")):
        _sampler().sample(pts, nrm, n)


@pytest.mark.parametrize("kind, rotation", [("flow", "state"), ("ddpm", "state"), ("flow", "object")])
def test_trajectory_ends_on_the_saved_grasps(kind: str, rotation: str) -> None:
    pts, nrm = _cloud()
    sampler = _sampler(kind, rotation)
    res = sampler.sample(pts, nrm, 6, generator=torch.Generator().manual_seed(0), return_trajectory=True)
    frames = sampler.trajectory_states(res)
    assert frames.shape == (res.trajectory.shape[0], 6, 33)
    assert torch.equal(frames[-1], res.states)
    # The solver's own last state precedes the clamp: it is what the frames used to end on.
    assert not torch.equal(res.trajectory[-1], res.x1)


@pytest.mark.parametrize("kind, rotation", [("flow", "state"), ("ddpm", "state"), ("flow", "object"),
                                            ("ddpm", "object")])
def test_saved_rotations_are_orthonormal(kind: str, rotation: str) -> None:
    from effgrasp.hand import rot6d_to_matrix

    pts, nrm = _cloud()
    sampler = _sampler(kind, rotation)
    res = sampler.sample(pts, nrm, 16, generator=torch.Generator().manual_seed(0), return_trajectory=True)
    for states in (res.states, *sampler.trajectory_states(res)):
        a1, a2 = states[:, 3:6], states[:, 6:9]
        assert torch.allclose(a1.norm(dim=-1), torch.ones(16), atol=1e-5)
        assert torch.allclose(a2.norm(dim=-1), torch.ones(16), atol=1e-5)
        assert float((a1 * a2).sum(-1).abs().max()) < 1e-5
    rot = rot6d_to_matrix(res.states[:, 3:9])
    assert torch.allclose(rot.det(), torch.ones(16), atol=1e-5)


def test_orthonormalised_states_have_the_energies_of_the_raw_ones() -> None:
    from effgrasp.hand.normalization import denormalize
    from effgrasp.sampling import orthonormal_states

    hand = ShadowHand(n_surface_points=256)
    obj = make_object("box", seed=0, n_points=1024)
    sampler = GraspSampler(build_net("small", 33).eval(), hand.lower, hand.upper, nfe=3,
                           joint_limits=hand.joint_limits)
    res = sampler.sample(obj.points[:256], obj.normals[:256], 8, generator=torch.Generator().manual_seed(0))
    raw = denormalize(res.x1, hand.lower, hand.upper)
    r = raw[:, 3:9]
    assert float((r[:, :3].norm(dim=-1) - 1).abs().max()) > 0.05  # the network's r is not orthonormal
    assert torch.allclose(orthonormal_states(raw), res.states)
    energy = PhysicsEnergy()
    before, after = energy(hand, obj, raw), energy(hand, obj, res.states)
    for term in ("total", "erf", "spf", "srf"):
        assert torch.allclose(getattr(before, term), getattr(after, term), rtol=1e-5, atol=1e-6), term


def test_ddpm_samples_by_ancestral_steps_and_refuses_ode_methods() -> None:
    pts, nrm = _cloud()
    assert _sampler("ddpm").method == "ancestral" and _sampler("flow").method == "euler"
    for method in ("heun", "euler"):
        with pytest.raises(ConfigError, match=f"method={method}: a 'ddpm' model samples by ancestral DDPM steps"):
            _sampler("ddpm", method=method)
        with pytest.raises(ConfigError, match=f"method={method}:.*ancestral"):
            _sampler("ddpm").sample(pts, nrm, 2, method=method)
    with pytest.raises(ConfigError, match=r"method must be one of \('euler', 'heun'\) for a 'flow' model"):
        _sampler("flow", method="ancestral")
    module = DiffusionModule(build_net("small", 33), num_steps=10, nfe=4, method="euler")  # older configs' value
    assert module.hparams.method == "ancestral" and module.sampler().method == "ancestral"
    with pytest.raises(ConfigError, match="method=heun"):
        DiffusionModule(build_net("small", 33), method="heun")


def test_ddpm_module_stores_the_capped_nfe_it_samples_with() -> None:
    pts, nrm = _cloud()
    module = DiffusionModule(build_net("small", 33), num_steps=10, nfe=500)
    assert module.hparams.nfe == 10
    sampler = module.sampler()
    assert sampler.nfe == 10
    out = sampler.sample(pts, nrm, 2, generator=torch.Generator().manual_seed(0))
    assert out.nfe_evaluations == 10
    with pytest.raises(ConfigError, match=r"nfe must be an integer in \[1, 10\] for a DDPM.*got 11"):
        module.sampler(nfe=11)


@pytest.mark.parametrize("kwargs, words", [
    ({"physics_weights": {"erf": float("nan")}}, ["physics_weights", "finite", "erf"]),
    ({"physics_weights": {"spf": float("inf")}}, ["physics_weights", "finite", "spf"]),
    ({"physics_weights": {"srf": -1.0}}, ["physics_weights", "non-negative", "srf"]),
    ({"physics_weights": {"erf": "0.3"}}, ["physics_weights", "erf"]),
    ({"ema_decay": float("nan")}, ["ema_decay", "(0, 1)", "nan"]),
    ({"nfe": 2.5}, ["nfe", "integer", "2.5"]),
    ({"physics_points": 0}, ["physics_points", "got 0"]),
])
def test_module_settings_refuse_non_finite_and_non_integer_values(kwargs: dict, words: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        DiffusionModule(build_net("small", 33), **kwargs)
    assert all(w in str(info.value) for w in words), str(info.value)


def test_resuming_onto_data_of_other_bounds_is_refused(tmp_path, data_root) -> None:
    """Bug: Lightning restores the checkpoint's bounds after `setup` copied the data's, so
    a run resumed with other bounds (e.g. `bounds: dga` before and after they changed for
    `rotation: state`) normalised batches and samples two ways without a word."""
    def run(bounds: str, ckpt_path=None) -> None:
        dm = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8, bounds=bounds)
        trainer = _trainer(tmp_path, max_epochs=1 if ckpt_path is None else 2,
                           callbacks=[ModelCheckpoint(dirpath=tmp_path, save_last=True)], num_sanity_val_steps=0)
        trainer.fit(FlowMatchingModule(build_net("small", 33)), dm, ckpt_path=ckpt_path)

    run("hand")
    with pytest.raises(ValueError, match=r"normalisation bounds \(bounds='hand'\) differ from data 'dexgraspnet' with bounds='dga'"):
        run("dga", ckpt_path=tmp_path / "last.ckpt")
    meta = torch.load(tmp_path / "last.ckpt", weights_only=False)["effgrasp"]
    assert meta["hand_convention"] == "dga_urdf"  # grasps sampled from it are labelled with it
    # nor onto data that says its states pose another hand (bounds kept equal)
    dm = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8, bounds="hand",
                               hand_convention="gymnasium_mjcf")
    trainer = _trainer(tmp_path, max_epochs=2, num_sanity_val_steps=0, enable_checkpointing=False)
    with pytest.raises(ValueError, match="trained on states of hand_convention='dga_urdf'.*now says 'gymnasium_mjcf'"):
        trainer.fit(FlowMatchingModule(build_net("small", 33)), dm, ckpt_path=tmp_path / "last.ckpt")
    assert load_module(tmp_path / "last.ckpt").hand_convention == "dga_urdf"


def test_fine_tuning_from_other_bounds_warns(tmp_path, data_root) -> None:
    """init_from copies only the weights; on data of other bounds they meet states
    normalised differently, which was silent."""
    dm = DexGraspNetDataModule(root=data_root, num_points=128, batch_size=8, bounds="dga")
    module = FlowMatchingModule(build_net("small", 33))
    module.init_bounds = (-torch.ones(33), torch.ones(33), "old.ckpt")
    trainer = _trainer(tmp_path, max_steps=1, enable_checkpointing=False)
    with pytest.warns(UserWarning, match="init_from=old.ckpt: its weights were trained on states normalised"):
        trainer.fit(module, dm)
