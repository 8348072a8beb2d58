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


# ---------------------------------------------------------------- issue 12: culling
# The culled energies against the implementation they replaced (tests/energy_reference.py),
# on the states guidance evaluates: grasps touching the object, proposals around them
# (the guidance's sigma_local = 0.05 in normalised space) and hands far away.


@pytest.fixture(scope="module")
def hand2048() -> ShadowHand:
    return ShadowHand(n_surface_points=2048)


@pytest.fixture(scope="module")
def mug() -> ObjectModel:
    from effgrasp.objects.shapes import make_object

    return make_object("mug", seed=0)


def _realistic_states(hand: ShadowHand, obj: ObjectModel, n_grasps: int = 24, n_proposals: int = 16,
                      n_far: int = 32, seed: int = 0) -> torch.Tensor:
    """(n_grasps * (1 + n_proposals) + n_far, D) states: palms put on the object's surface
    (between 1 cm inside and 3 cm outside along the normal), proposals around them, far hands."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = hand.joint_limits[:, 0], hand.joint_limits[:, 1]
    q = lo + (hi - lo) * (0.2 + 0.6 * torch.rand(n_grasps, hand.n_joints, generator=g))
    rot = random_rotation_matrix(n_grasps, generator=g)
    h = hand.make_state(torch.zeros(n_grasps, 3), rot, q)
    palm = hand.point_sets(h).palm
    pick = torch.randint(0, obj.points.shape[0], (n_grasps,), generator=g)
    offset = -0.01 + 0.04 * torch.rand(n_grasps, 1, generator=g)
    h[:, :3] = obj.points[pick] + offset * obj.normals[pick] - palm
    x = hand.normalize(h)
    proposals = x.unsqueeze(1) + 0.05 * torch.randn(n_grasps, n_proposals, hand.dim, generator=g)
    near = torch.cat([h, hand.denormalize(proposals.reshape(-1, hand.dim))])
    far = _random_grasps(hand, (n_far,), seed=seed + 1)
    far[:, :3] += torch.tensor([0.45, -0.2, 0.3])
    return torch.cat([near, far])


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("variant", ["eff", "original"])
def test_energies_equal_the_previous_implementation(hand2048: ShadowHand, mug: ObjectModel, variant: str,
                                                    fused: bool) -> None:
    from energy_reference import reference_energy

    h = torch.cat([_realistic_states(hand2048, mug), _random_grasps(hand2048, (64,), seed=7)])
    energy = PhysicsEnergy(variant=variant, fused=fused)
    with torch.no_grad():
        new, old = energy(hand2048, mug, h), reference_energy(energy, hand2048, mug, h)
    assert (old.erf > 0).float().mean() > 0.2, "the states should include penetrating grasps"
    for name in ("erf", "spf", "srf", "total"):
        diff = float((getattr(new, name) - getattr(old, name)).abs().max())
        assert diff <= 1e-4, f"{variant} {name}: {diff * 1e3:.4f} mm from the previous implementation"
    # SDFGrid now feeds grid_sample p * factor + offset (no clamp of its own): the same
    # interpolation up to float32 rounding (~4e-8 m), far inside the 0.1 mm budget.


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("states", ["random", "near"])
def test_paper_energy_within_a_tenth_of_a_millimetre_on_the_benchmark_states(
        hand2048: ShadowHand, mug: ObjectModel, states: str, fused: bool) -> None:
    """Issue 12 item 2: ERF and SPF within 0.1 mm of the previous implementation on the
    energy benchmark's state sets (fewer grasps), SRF unchanged."""
    from energy_reference import reference_energy

    from effgrasp.benchmarks.energy import near_states, random_states

    h = (random_states(hand2048, 256, seed=3).reshape(4, 64, -1) if states == "random"
         else near_states(hand2048, mug, 4, 64, seed=3))
    energy = PhysicsEnergy(fused=fused)
    assert energy._use_kernel(mug, h) == fused  # the fused kernel serves these no-grad CPU calls
    with torch.no_grad():
        new, old = energy(hand2048, mug, h), reference_energy(energy, hand2048, mug, h)
    for name in ("erf", "spf"):
        diff = float((getattr(new, name) - getattr(old, name)).abs().max())
        assert diff <= 1e-4, f"{states} {name}: {diff * 1e3:.4f} mm from the previous implementation"
    assert torch.equal(new.srf, old.srf)


@pytest.mark.parametrize("fused", [True, False])
def test_culling_switches_and_the_erf_only_ablation_match(hand2048: ShadowHand, mug: ObjectModel,
                                                          fused: bool) -> None:
    from energy_reference import reference_energy

    h = _realistic_states(hand2048, mug, n_grasps=8, n_proposals=8, n_far=8, seed=3)
    for kwargs in ({"use_spf": False}, {"use_erf": False}, {"use_erf": False, "use_spf": False}, {"top_k": 1},
                   {"top_k": 5000}):
        energy = PhysicsEnergy(fused=fused, **kwargs)
        with torch.no_grad():
            new, old = energy(hand2048, mug, h), reference_energy(energy, hand2048, mug, h)
        for name in ("erf", "spf", "total"):
            assert torch.allclose(getattr(new, name), getattr(old, name), atol=1e-6, rtol=0), (kwargs, name)


def test_original_reach_keeps_the_spf_and_only_drops_far_sign_artefacts(hand2048: ShadowHand, mug: ObjectModel) -> None:
    h = torch.cat([_realistic_states(hand2048, mug, seed=5), _random_grasps(hand2048, (64,), seed=8)])
    with torch.no_grad():
        exact = PhysicsEnergy(variant="original")(hand2048, mug, h)
        culled = PhysicsEnergy(variant="original", original_reach=0.02)(hand2048, mug, h)
        assert torch.allclose(culled.spf, exact.spf, atol=1e-6, rtol=0)
        assert torch.equal(culled.srf, exact.srf)
        # A max over a subset of the points: never more, and equal unless a point 2 cm
        # or more outside the object "penetrates" through its nearest cloud point's plane.
        assert (culled.erf <= exact.erf + 1e-7).all()
        grid = mug.sdf_grid
        pts = hand2048.surface_points(h)
        _, idx = mug.nearest_surface_distance(pts, return_index=True)
        depth = torch.relu(-((pts - mug.points[idx]) * mug.normals[idx]).sum(-1))
        far_artefact = (depth * (mug.sdf(pts) >= 0.02 + 0.5 * float((grid.spacing ** 2).sum() ** 0.5))).amax(-1)
        same = far_artefact < exact.erf - 1e-7  # the deepest point is a near one
        assert torch.allclose(culled.erf[same], exact.erf[same], atol=1e-7, rtol=0)


def test_culled_energy_gradients_equal_the_previous_ones(hand2048: ShadowHand, mug: ObjectModel) -> None:
    """GradientGuidance differentiates the energy w.r.t. the states: same gradient as before."""
    from energy_reference import reference_energy

    h0 = _realistic_states(hand2048, mug, n_grasps=6, n_proposals=3, n_far=4, seed=11)
    grads = []
    for fn in (lambda h: PhysicsEnergy()(hand2048, mug, h), lambda h: reference_energy(PhysicsEnergy(), hand2048, mug, h)):
        h = h0.clone().requires_grad_(True)
        fn(h).total.sum().backward()
        grads.append(h.grad)
    assert torch.isfinite(grads[0]).all() and grads[0].abs().sum() > 0
    torch.testing.assert_close(grads[0], grads[1], atol=1e-5, rtol=1e-4)


def test_gradient_guidance_runs_on_the_physics_energy(hand2048: ShadowHand, mug: ObjectModel) -> None:
    from effgrasp.energy import SamplerSpaceEnergy
    from effgrasp.flow.gradient import GradientGuidance

    fn = SamplerSpaceEnergy(hand2048, mug, PhysicsEnergy(), hand2048.lower, hand2048.upper)
    guide = GradientGuidance(fn, scale=1.0, through_model=False)
    x = hand2048.normalize(_realistic_states(hand2048, mug, n_grasps=4, n_proposals=1, n_far=2, seed=2))
    out = guide(x, torch.zeros_like(x), torch.full((x.shape[0],), 0.5))
    assert torch.isfinite(out.g).all() and (out.g.norm(dim=-1) > 0).all()


def test_every_surface_point_lies_in_its_spheres(hand2048: ShadowHand) -> None:
    h = _random_grasps(hand2048, (16,), seed=9)
    ps = hand2048.point_sets(h, spheres=True)
    n = hand2048.n_surface_points
    for centres, members, radius in ((ps.spheres, hand2048.sphere_members, hand2048.sphere_radius),
                                     (ps.subspheres, hand2048.subsphere_members, hand2048.subsphere_radius)):
        ok = members < n
        pts = ps.surface[:, members.clamp_max(n - 1)]  # (B, C, G, 3)
        d = (pts - centres.unsqueeze(2)).norm(dim=-1) - radius[:, None]
        assert float(d[:, ok].max()) < 1e-6
        assert torch.equal(torch.sort(members[ok]).values, torch.arange(n)), "each point in exactly one sphere"
    assert torch.equal(hand2048.surface_sphere_index[hand2048.sphere_members[0, :3]], torch.zeros(3, dtype=torch.long))


def test_fused_kernel_only_serves_gradient_free_cpu_calls(hand2048: ShadowHand, mug: ObjectModel) -> None:
    """Autograd callers (gradient guidance) keep the differentiable torch path, and a
    patched object SDF is honoured (the kernel reads the grid directly)."""
    from effgrasp.energy import kernels

    assert kernels.available()
    energy = PhysicsEnergy()
    h = _random_grasps(hand2048, (4,), seed=1).requires_grad_(True)
    assert not energy._use_kernel(mug, h)
    energy(hand2048, mug, h).total.sum().backward()
    assert h.grad is not None and torch.isfinite(h.grad).all()
    with torch.no_grad():
        assert energy._use_kernel(mug, h)
    assert not PhysicsEnergy(variant="original")._use_kernel(mug, h.detach())
    patched = ObjectModel(mug.mesh, "patched", n_points=256)
    patched.sdf = lambda p: torch.zeros(p.shape[:-1])
    assert not energy._use_kernel(patched, h.detach())


def test_kernel_warm_up_loads_the_signature_the_guidance_calls(hand2048: ShadowHand, mug: ObjectModel) -> None:
    """`kernels.warm_up` (which effgrasp-sample runs while it loads the checkpoint) must
    load the specialisation that a guidance call then uses, or the one-off load still
    falls inside the timed sampling. Compared through numba's types of the arguments, so
    that kernels loaded by earlier tests in this process cannot hide a mismatch."""
    import numba

    from effgrasp.energy import kernels

    seen = []
    real = kernels._posed
    try:
        kernels._posed = lambda *args: seen.append(tuple(numba.typeof(a) for a in args)) or real(*args)
        kernels.warm_up()
        with torch.no_grad():
            PhysicsEnergy()(hand2048, mug, _random_grasps(hand2048, (2, 3), seed=4))
    finally:
        kernels._posed = real
    assert len(seen) == 2 and seen[0] == seen[1], seen
    thread = kernels.warm_up_in_background()
    thread.join(timeout=60)
    assert not thread.is_alive()


@pytest.mark.parametrize("states", ["random", "near"])
@pytest.mark.parametrize("erf, top_k", [(True, 20), (False, 20), (True, None), (True, 1)])
def test_posed_kernel_equals_every_point_looked_up(hand2048: ShadowHand, mug: ObjectModel, states: str,
                                                   erf: bool, top_k: int | None) -> None:
    """The kernel poses the surface points itself and reads only those the sphere bounds
    cannot rule out: its depth and Top-K must equal those of every posed point looked
    up with `obj.sdf`, its points must be the kinematics' points, and it must actually
    skip points on these states."""
    from effgrasp.benchmarks.energy import near_states, random_states
    from effgrasp.energy import kernels

    h = (random_states(hand2048, 128, seed=5) if states == "random"
         else near_states(hand2048, mug, 4, 32, seed=5).reshape(128, -1))
    with torch.no_grad():
        ps = hand2048.point_sets(h)
        full = mug.sdf(ps.surface)  # (B, N)
        depth, top, read = kernels.posed_extremes(hand2048.cluster_layout(), ps.link_rotations,
                                                  ps.link_translations, mug.sdf_grid, top_k, erf=erf, counts=True)
    n = hand2048.n_surface_points
    assert 0 < float(read.float().mean()) < 0.5 * n, "the culling should skip most points"
    if erf:
        assert torch.allclose(depth, torch.relu(-full).amax(-1), atol=1e-6, rtol=0)
        assert float(depth.max()) > 0 or states == "random"
    else:
        assert torch.equal(depth, torch.zeros_like(depth))
    if top_k is None:
        assert top is None
        return
    want = full.abs().topk(top_k, dim=-1, largest=False).values
    assert torch.allclose(top.values.sort(-1).values, want, atol=1e-6, rtol=0)
    assert torch.allclose(top.values, full.abs().gather(-1, top.index), atol=1e-6, rtol=0)
    posed = torch.gather(ps.surface, 1, top.index.unsqueeze(-1).expand(-1, -1, 3))
    assert torch.allclose(top.points, posed, atol=1e-6, rtol=0)
