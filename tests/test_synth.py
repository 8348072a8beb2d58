"""Tests of the grasp synthesis optimiser (effgrasp.synth)."""

from __future__ import annotations

import math

import pytest
import torch
import trimesh

from effgrasp.hand import ShadowHand
from effgrasp.objects import ObjectModel, make_object
from effgrasp.synth import (
    FINGERS,
    GraspEnergy,
    GraspWeights,
    approach_directions,
    contact_normals,
    geometric_filter,
    hand_regions,
    initialize,
    object_in_hand_depth,
    octant_coverage,
    optimize,
    simplex_projection,
    squeeze,
)
from effgrasp.synth.objective import _best_weights


@pytest.fixture(scope="module")
def hand() -> ShadowHand:
    return ShadowHand()


@pytest.fixture(scope="module")
def box() -> ObjectModel:
    # A small, graspable box (6 x 5 x 4 cm).
    return ObjectModel.from_trimesh(trimesh.creation.box(extents=(0.06, 0.05, 0.04)), "small_box", n_points=2048)


@pytest.fixture(scope="module")
def sphere() -> ObjectModel:
    return ObjectModel.from_trimesh(trimesh.creation.icosphere(subdivisions=3, radius=0.035), "sphere", n_points=2048)


@pytest.fixture(scope="module")
def box_run(hand, box):
    gen = torch.Generator().manual_seed(0)
    h0 = initialize(hand, box, 16, gen)
    res = optimize(hand, box, h0, steps=150, generator=gen, progress=False)
    return h0, res


def _palm_pose(hand, h):
    reg = hand_regions(hand)
    _, rot, _ = hand.split_state(h)
    palm_dir = rot @ reg.palm_dir
    palm_point = h[:, :3] + torch.einsum("nij,j->ni", rot, reg.palm_point)
    return palm_dir, palm_point


# ------------------------------------------------------------------ regions
def test_regions_palm_direction_is_where_fingers_close(hand):
    reg = hand_regions(hand)
    assert reg.pad_index.shape[0] == len(FINGERS)
    assert abs(float(reg.palm_dir @ reg.finger_dir)) < 1e-5
    # Every pad normal of the four fingers faces the palm side at rest.
    _, nrm = hand.surface_points(hand.rest_state(1), return_normals=True)
    cos = nrm[0, reg.pad_index[1:].flatten()] @ reg.palm_dir
    assert float(cos.min()) > 0.5


# ------------------------------------------------------------------ initialize
def test_initialize_palm_faces_object_without_penetration(hand, box):
    h = initialize(hand, box, 32, torch.Generator().manual_seed(1))
    assert h.shape == (32, hand.dim) and bool(torch.isfinite(h).all())
    palm_dir, palm_point = _palm_pose(hand, h)
    to_object = -palm_point / palm_point.norm(dim=-1, keepdim=True)
    cos = (palm_dir * to_object).sum(-1)
    assert float(cos.min()) > 0.7, f"worst palm-to-object cosine {float(cos.min()):.3f}"
    clearance = box.sdf(hand.surface_points(h)).amin(-1)
    assert float(clearance.min()) > 0.005, f"closest hand point {1000 * float(clearance.min()):.1f} mm"
    assert float(clearance.max()) < 0.03
    lim = hand.joint_limits
    assert bool(((h[:, 9:] >= lim[:, 0]) & (h[:, 9:] <= lim[:, 1])).all())


def test_initialize_is_deterministic_and_covers_the_sphere(hand, box):
    a = initialize(hand, box, 16, torch.Generator().manual_seed(3))
    b = initialize(hand, box, 16, torch.Generator().manual_seed(3))
    c = initialize(hand, box, 16, torch.Generator().manual_seed(4))
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    big = initialize(hand, box, 64, torch.Generator().manual_seed(0))
    assert octant_coverage(approach_directions(hand, big)) == 1.0


def test_initialize_rejects_bad_arguments(hand, box):
    with pytest.raises(ValueError, match="n must be"):
        initialize(hand, box, 0)
    with pytest.raises(ValueError, match="gap"):
        initialize(hand, box, 2, gap=(0.02, 0.01))
    with pytest.raises(ValueError, match="directions"):
        initialize(hand, box, 2, directions=torch.ones(3, 3))


# ------------------------------------------------------------------ objective pieces
def test_simplex_projection_closed_form():
    v = torch.tensor([[0.5, 0.5, 0.5], [2.0, 0.0, 0.0], [0.3, 0.2, -1.0]])
    p = simplex_projection(v)
    expected = torch.tensor([[1 / 3, 1 / 3, 1 / 3], [1.0, 0.0, 0.0], [0.55, 0.45, 0.0]])
    assert torch.allclose(p, expected, atol=1e-6), f"max diff {float((p - expected).abs().max())}"


def test_force_closure_weights_antipodal_vs_same_side():
    # Two antipodal contacts on the x axis with inward-opposed normals: closure, residual 0.
    x = torch.tensor([[[0.03, 0, 0], [-0.03, 0, 0], [0, 0.03, 0]]])
    n = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]]])
    wrench = torch.cat([n, torch.cross(x, n, dim=-1)], -1).transpose(1, 2)
    lam = _best_weights(wrench, torch.ones(1, 3, dtype=torch.bool), iters=200)
    assert float((wrench @ lam.unsqueeze(-1)).norm()) < 1e-3
    # All normals the same way: no weights can cancel them (residual = 1).
    same = torch.cat([n[:, :1].expand(1, 3, 3), torch.zeros(1, 3, 3)], -1).transpose(1, 2)
    lam = _best_weights(same, torch.ones(1, 3, dtype=torch.bool))
    assert math.isclose(float((same @ lam.unsqueeze(-1)).norm()), 1.0, rel_tol=1e-4)


def test_contact_normals_on_a_sphere(sphere):
    d = torch.nn.functional.normalize(torch.randn(50, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    n = contact_normals(sphere, d * 0.035)
    cos = (n * d).sum(-1)
    assert float(cos.min()) > 0.99, f"worst cosine {float(cos.min()):.4f}"


def test_energy_shapes_and_errors(hand, box):
    h = initialize(hand, box, 3, torch.Generator().manual_seed(0))
    terms = GraspEnergy(hand, box)(h)
    assert terms.total.shape == (3,) and terms.finger_dist.shape == (3, 5) and terms.contacts.shape == (3, 5, 3)
    assert float(terms.pen.max()) == 0.0  # initial hands are off the surface
    with pytest.raises(ValueError, match="shaped"):
        GraspEnergy(hand, box)(h[0])


# ------------------------------------------------------------------ optimisation
def test_optimize_lowers_energy_and_makes_grasps(hand, box, box_run):
    h0, res = box_run
    assert bool(torch.isfinite(res.states).all())
    energy0 = GraspEnergy(hand, box)(h0).total
    assert float(res.energy.mean()) < 0.2 * float(energy0.mean())
    sdf = box.sdf(hand.surface_points(res.states))
    pen_mm = 1000 * torch.relu(-sdf).amax(-1)
    assert float((pen_mm < 3.0).float().mean()) >= 0.9, f"max penetration per hand (mm): {pen_mm.tolist()}"
    tips = hand.keypoints(res.states)[:, hand_regions(hand).tip_keypoint]  # (B, 5, 3)
    near = box.sdf(tips) < 0.01
    frac = float((near.sum(-1) >= 3).float().mean())
    assert frac >= 0.8, f"hands with >= 3 fingertips within 1 cm: {frac:.2f}"
    # The thumb takes part (its pad, not necessarily the tip keypoint, touches).
    thumb = geometric_filter(hand, box, res.states)["thumb_contact"]
    assert float(thumb.float().mean()) >= 0.9


def test_geometric_filter_accepts_most_optimised_grasps(hand, box, box_run):
    _, res = box_run
    f = geometric_filter(hand, box, res.states)
    assert f["accept"].shape == (16,) and f["finger_contact"].shape == (16, 5)
    assert float(f["accept"].float().mean()) >= 0.6, {k: v.tolist() for k, v in f.items()}
    assert float(f["fc"].median()) < 0.1


def test_geometric_filter_rejects_far_and_penetrating_hands(hand, box):
    h = initialize(hand, box, 4, torch.Generator().manual_seed(0))
    far = geometric_filter(hand, box, h)
    assert not bool(far["accept"].any()) and int(far["n_fingers"].max()) == 0
    # Push the hands 3 cm further in along their palm direction: deep penetration.
    palm_dir, _ = _palm_pose(hand, h)
    inside = h.clone()
    inside[:, :3] += 0.05 * palm_dir
    f = geometric_filter(hand, box, inside)
    assert float(f["pen_mm"].min()) > 5.0 and not bool(f["accept"].any())
    with pytest.raises(ValueError, match="min_fingers"):
        geometric_filter(hand, box, h, min_fingers=0)


def test_object_in_hand_depth_sees_a_thin_rod_through_a_finger(hand):
    # A 4 mm rod through the middle of the index finger's middle phalanx: no hand sample
    # point is inside the rod, but the rod is inside the finger.
    h = hand.rest_state(1)
    centre = hand.keypoints(h)[0, 1]  # ffmiddle centre
    rod = trimesh.creation.cylinder(radius=0.002, height=0.06, sections=16)
    rod.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    rod.apply_translation(centre.numpy())
    obj = ObjectModel.from_trimesh(rod, "rod", n_points=512)
    assert float(object_in_hand_depth(hand, obj, h)[0]) > 0.004
    # The optimiser's version of the check is differentiable and pushes the finger off.
    hg = h.clone().requires_grad_(True)
    terms = GraspEnergy(hand, obj, GraspWeights(pen_obj=300.0))(hg)
    assert float(terms.pen_obj[0].detach()) > 0.0
    terms.pen_obj.sum().backward()
    assert bool(torch.isfinite(hg.grad).all()) and float(hg.grad.abs().sum()) > 0.0
    away = h.clone()
    away[0, 2] -= 0.5
    assert float(object_in_hand_depth(hand, obj, away)[0]) == 0.0


def test_optimize_is_deterministic(hand, box):
    h0 = initialize(hand, box, 4, torch.Generator().manual_seed(7))
    a = optimize(hand, box, h0, steps=15, generator=torch.Generator().manual_seed(1), progress=False)
    b = optimize(hand, box, h0, steps=15, generator=torch.Generator().manual_seed(1), progress=False)
    assert torch.equal(a.states, b.states)


def test_optimize_rejects_bad_input(hand, box):
    with pytest.raises(ValueError, match="33"):
        optimize(hand, box, torch.zeros(4, 30), steps=1, progress=False)
    with pytest.raises(ValueError, match="steps"):
        optimize(hand, box, hand.rest_state(2), steps=-1, progress=False)


def test_squeeze_closes_fingers_without_penetrating(hand, sphere):
    gen = torch.Generator().manual_seed(2)
    h0 = initialize(hand, sphere, 8, gen)
    res = optimize(hand, sphere, h0, steps=60, generator=gen, progress=False, squeeze_steps=0)
    reg = hand_regions(hand)

    def pads(h):
        return sphere.sdf(hand.surface_points(h)[:, reg.pad_index]).amin(-1)  # (B, 5)

    after = squeeze(hand, sphere, res.states)
    assert float(pads(after).mean()) <= float(pads(res.states).mean()) + 1e-6
    # Only joints move.
    assert torch.equal(after[:, :9], res.states[:, :9])
    depth = torch.relu(-sphere.sdf(hand.surface_points(after))).amax(-1)
    before = torch.relu(-sphere.sdf(hand.surface_points(res.states))).amax(-1)
    assert bool((depth <= torch.maximum(before, torch.full_like(before, 0.0025))).all())


# ------------------------------------------------------------------ slow: families and simulation
@pytest.mark.slow
@pytest.mark.parametrize("family", ["box", "cylinder", "sphere", "mug", "torus"])
def test_families_acceptance(hand, family):
    obj = make_object(family, 0)
    gen = torch.Generator().manual_seed(0)
    res = optimize(hand, obj, initialize(hand, obj, 32, gen), steps=300, generator=gen, progress=False)
    f = geometric_filter(hand, obj, res.states)
    # The mug loses a third of its hands to the handle passing into the fingers
    # (object-in-hand check; not yet an energy term).
    floor = 0.45 if family == "mug" else 0.6
    assert float(f["accept"].float().mean()) >= floor


@pytest.mark.slow
def test_simulator_holds_most_accepted_box_grasps(hand):
    pytest.importorskip("pybullet")
    sim = pytest.importorskip("effgrasp.sim")
    obj = make_object("box", 0)
    gen = torch.Generator().manual_seed(0)
    res = optimize(hand, obj, initialize(hand, obj, 16, gen), steps=300, generator=gen, progress=False)
    acc = geometric_filter(hand, obj, res.states)["accept"]
    data = {"format": "effgrasp.grasps/1", "states": res.states[acc].float(),
            "object_index": torch.zeros(int(acc.sum()), dtype=torch.int64),
            "objects": [{"name": "box_0", "recipe": {"family": "box", "seed": 0}, "scale": 1.0}]}
    m = sim.evaluate(data, workers=1, progress=False)
    # Measured (docs/synth.md, 32 of 64 hands): Suc.6 72 %, Suc.1 94 % on this box.
    assert m["suc6"] >= 40.0 and m["suc1"] >= 70.0, m


def test_synthesize_returns_accepted_grasps(hand, box):
    from effgrasp.synth import synthesize

    res = synthesize(hand, box, 6, torch.Generator().manual_seed(5), rounds=2, steps=150, progress=False)
    assert res.states.shape[1] == hand.dim and 1 <= res.states.shape[0] <= 6
    assert res.attempts >= 6 and res.rounds <= 2
    assert bool(geometric_filter(hand, box, res.states)["accept"].all())
    with pytest.raises(ValueError, match="rounds"):
        synthesize(hand, box, 2, rounds=0)


def test_regions_follow_each_hand_model():
    # Caches are per hand object: a hand with another surface sampling gets its own pads.
    a, b = ShadowHand(n_surface_points=1024), ShadowHand(n_surface_points=2048)
    ra, rb = hand_regions(a), hand_regions(b)
    assert int(ra.pad_index.max()) < 1024 and ra.point_finger.shape == (1024,)
    assert rb.point_finger.shape == (2048,)


@pytest.mark.parametrize("option,value", [("--max-attempts", "0"), ("--batch", "0"), ("--workers", "0"),
                                          ("--steps", "-1"), ("--objects", "2"), ("--grasps-per-object", "0"),
                                          ("--seed", "-1")])
def test_synth_refuses_bad_numbers_before_creating_anything(tmp_path, capsys, option, value):
    """Bug: --max-attempts 0 built an empty dataset, --batch 0 became 1, --workers 0 was
    accepted, and --steps -1 failed (as 'steps') after the folder and objects.json existed."""
    from effgrasp.cli.data import main as data_main

    out = tmp_path / "new"
    assert data_main(["synth", "--out", str(out), "--preset", "mini", option, value, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("effgrasp-data: error: ") and f"{option} must be" in err[0]
    assert value in err[0] and not out.exists()
