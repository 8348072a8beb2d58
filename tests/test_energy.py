"""Physics energies: closed-form situations, batching, weights, variants and switches."""

from __future__ import annotations

import pytest
import torch
import trimesh

from effgrasp.energy import PhysicsEnergy
from effgrasp.hand import ShadowHand, random_rotation_matrix
from effgrasp.objects import ObjectModel


@pytest.fixture(scope="module")
def hand() -> ShadowHand:
    return ShadowHand(n_surface_points=1024)


@pytest.fixture(scope="module")
def cube() -> ObjectModel:
    return ObjectModel.from_trimesh(trimesh.creation.box(extents=(0.05, 0.05, 0.05)), "cube5")


def _slab_under_palm(hand: ShadowHand, depth: float) -> ObjectModel:
    """A large slab whose top face sits `depth` above the flat rest hand's lowest (min-y)
    surface point, so that point, and no other as deep, is `depth` inside."""
    pts = hand.surface_points(hand.rest_state(1))[0]
    y_min = float(pts[:, 1].min())
    top = y_min + depth
    slab = trimesh.creation.box(extents=(0.30, 0.10, 0.32))
    slab.apply_translation([0.03, top - 0.05, 0.11])
    return ObjectModel.from_trimesh(slab, f"slab_{depth}", sdf_resolution=96)


def test_far_hand_has_large_spf_and_no_penetration(hand: ShadowHand, cube: ObjectModel) -> None:
    h = hand.rest_state(1)
    h[0, :3] = torch.tensor([0.5, 0.0, 0.0])
    e = PhysicsEnergy()(hand, cube, h)
    assert float(e.erf) == 0.0
    assert float(e.spf) > 0.4  # ~0.5 m of centre distance plus the contact distance


@pytest.mark.parametrize("depth", [0.005, 0.01, 0.02])
def test_erf_equals_push_depth(hand: ShadowHand, depth: float) -> None:
    slab = _slab_under_palm(hand, depth)
    e = PhysicsEnergy()(hand, slab, hand.rest_state(1))
    assert abs(float(e.erf) - depth) < 1e-3, f"ERF {float(e.erf):.4f} m for a {depth} m push"
    original = PhysicsEnergy(variant="original")(hand, slab, hand.rest_state(1))
    # The point-cloud sign is only as fine as the cloud's spacing on a large face.
    assert abs(float(original.erf) - depth) < 3e-3


def test_srf_zero_for_open_hand_positive_for_crossed_fingers(hand: ShadowHand, cube: ObjectModel) -> None:
    energy = PhysicsEnergy()
    open_hand = hand.rest_state(1)
    open_hand[0, :3] = torch.tensor([0.0, 0.3, 0.0])
    assert float(energy(hand, cube, open_hand).srf) == 0.0
    crossed = open_hand.clone()
    crossed[0, 9 + hand.joint_names.index("FFJ3")] = 0.349
    crossed[0, 9 + hand.joint_names.index("MFJ3")] = -0.349
    assert float(energy(hand, cube, crossed).srf) > 0.01
    fist = open_hand.clone()
    for name in ("FFJ2", "FFJ1", "FFJ0", "MFJ2", "MFJ1", "MFJ0", "RFJ2", "RFJ1", "RFJ0"):
        fist[0, 9 + hand.joint_names.index(name)] = 1.4
    assert float(energy(hand, cube, fist).srf) == 0.0, "flexing a finger is not self-penetration"


def _random_grasps(hand: ShadowHand, shape: tuple[int, ...], seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    n = int(torch.tensor(shape).prod())
    lo, hi = hand.joint_limits[:, 0], hand.joint_limits[:, 1]
    q = lo + (hi - lo) * torch.rand(n, hand.n_joints, generator=g)
    t = 0.08 * torch.randn(n, 3, generator=g)
    return hand.make_state(t, random_rotation_matrix(n, generator=g), q).reshape(*shape, hand.dim)


@pytest.mark.parametrize("variant", ["eff", "original"])
def test_total_is_weighted_sum_and_batched_equals_loop(hand: ShadowHand, cube: ObjectModel, variant: str) -> None:
    energy = PhysicsEnergy(w_erf=0.3, w_spf=0.7, w_srf=1.1, variant=variant)
    h = _random_grasps(hand, (3, 4), seed=0)
    e = energy(hand, cube, h)
    assert e.total.shape == e.erf.shape == e.spf.shape == e.srf.shape == (3, 4)
    assert torch.allclose(e.total, 0.3 * e.erf + 0.7 * e.spf + 1.1 * e.srf, atol=1e-7)
    assert (e.erf > 0).any() and (e.srf >= 0).all()
    for i in range(3):
        for k in range(4):
            single = energy(hand, cube, h[i, k])
            for name in ("total", "erf", "spf", "srf"):
                assert torch.allclose(getattr(single, name), getattr(e, name)[i, k], atol=1e-6), (name, i, k)


def test_switches_zero_a_term_and_drop_it_from_the_total(hand: ShadowHand, cube: ObjectModel) -> None:
    h = _random_grasps(hand, (6,), seed=1)
    full = PhysicsEnergy()(hand, cube, h)
    no_spf = PhysicsEnergy(use_spf=False)(hand, cube, h)
    assert torch.equal(no_spf.spf, torch.zeros(6))
    assert torch.allclose(no_spf.total, 0.4 * (full.erf + full.srf), atol=1e-7)
    assert torch.allclose(no_spf.erf, full.erf)


def test_energy_is_differentiable(hand: ShadowHand, cube: ObjectModel) -> None:
    h = _random_grasps(hand, (5,), seed=2).requires_grad_(True)
    PhysicsEnergy()(hand, cube, h).total.sum().backward()
    assert h.grad is not None and torch.isfinite(h.grad).all() and h.grad.abs().sum() > 0


def test_spf_decreases_as_the_hand_approaches(hand: ShadowHand, cube: ObjectModel) -> None:
    h = hand.rest_state(4)
    h[:, 1] = torch.tensor([0.40, 0.25, 0.12, 0.06])
    spf = PhysicsEnergy()(hand, cube, h).spf
    assert (spf[1:] < spf[:-1]).all(), spf


@pytest.mark.parametrize(
    "kwargs, match",
    [({"variant": "dga"}, "variant"), ({"w_erf": -1.0}, "w_erf"), ({"tau_self": 0.0}, "tau_self"),
     ({"top_k": 0}, "top_k")],
)
def test_bad_settings_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PhysicsEnergy(**kwargs)


def test_sampler_space_energy_matches_direct_call(hand: ShadowHand, cube: ObjectModel) -> None:
    from effgrasp.energy import SamplerSpaceEnergy

    h = _random_grasps(hand, (2, 3), seed=4)
    fn = SamplerSpaceEnergy(hand, cube, PhysicsEnergy(), hand.lower, hand.upper)
    out = fn(hand.normalize(h))
    assert out.shape == (2, 3) and fn.calls == 1
    assert torch.allclose(out, PhysicsEnergy()(hand, cube, h).total, atol=1e-5)


def test_object_rotation_mode_states_map_back_to_canonical() -> None:
    from effgrasp.energy import to_canonical_states
    from effgrasp.hand import matrix_to_rot6d, rot6d_to_matrix

    g = torch.Generator().manual_seed(0)
    rot = random_rotation_matrix(4, generator=g)  # canonical hand rotations R
    t = torch.randn(4, 3, generator=g)
    q = torch.rand(4, 24, generator=g)
    obj_rot = rot.transpose(1, 2)  # rotating the object by Q = R^T leaves the hand unrotated
    t_prime = (obj_rot @ t.unsqueeze(-1)).squeeze(-1)
    x = torch.cat([t_prime, q], dim=-1).unsqueeze(1).expand(4, 5, 27)  # (B, K, 27)
    canon = to_canonical_states(x, "object", obj_rot)
    assert canon.shape == (4, 5, 33)
    assert torch.allclose(canon[:, 0, :3], t, atol=1e-5)
    assert torch.allclose(rot6d_to_matrix(canon[:, 0, 3:9]), rot, atol=1e-5)
    assert torch.allclose(canon[:, 0, 3:9], matrix_to_rot6d(rot), atol=1e-5)
    assert torch.equal(canon[..., 9:], x[..., 3:])
