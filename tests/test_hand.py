"""ShadowHand model: kinematics against MuJoCo, rotations, point sets, normalisation, errors."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
import trimesh

from effgrasp.hand import (
    HandModel,
    ShadowHand,
    from_urdf,
    load_shadowhand_assets,
    matrix_to_rot6d,
    random_rotation_matrix,
    rot6d_to_matrix,
)
from effgrasp.hand.assets import PREFIX, ROOT_BODY


@pytest.fixture(scope="module")
def hand() -> ShadowHand:
    return ShadowHand(n_surface_points=1024)


def _random_states(hand: ShadowHand, n: int, seed: int, base: bool = True) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = hand.joint_limits[:, 0], hand.joint_limits[:, 1]
    q = lo + (hi - lo) * torch.rand(n, hand.n_joints, generator=g)
    if base:
        rot = random_rotation_matrix(n, generator=g)
        t = 0.2 * (torch.rand(n, 3, generator=g) - 0.5)
    else:
        rot = torch.eye(3).expand(n, 3, 3)
        t = torch.zeros(n, 3)
    return hand.make_state(t, rot, q)


def _mujoco_relative_poses(q: np.ndarray) -> dict[str, np.ndarray]:
    """Body poses relative to the hand root frame, from MuJoCo's own kinematics."""
    model = load_shadowhand_assets().model
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)

    def pose(b: int) -> np.ndarray:
        mat = np.eye(4)
        mat[:3, :3] = data.xmat[b].reshape(3, 3)
        mat[:3, 3] = data.xpos[b]
        return mat

    # Root frame = parent of the wrist body composed with the wrist's fixed offset.
    wrist = model.body(ROOT_BODY)
    offset = np.eye(4)
    offset[:3, 3] = wrist.pos
    root = pose(int(wrist.parentid[0])) @ offset
    inv_root = np.linalg.inv(root)
    return {
        model.body(b).name[len(PREFIX):]: inv_root @ pose(b)
        for b in range(model.nbody)
        if model.body(b).name.startswith(PREFIX) and b > int(wrist.parentid[0])
    }


def test_forward_kinematics_matches_mujoco(hand: ShadowHand) -> None:
    h = _random_states(hand, 200, seed=1)
    ours = hand.link_transforms(h)
    base = torch.eye(4).repeat(200, 1, 1)
    base[:, :3, :3] = rot6d_to_matrix(h[:, 3:9])
    base[:, :3, 3] = h[:, :3]
    worst_pos, worst_rot = 0.0, 0.0
    for i in range(200):
        ref = _mujoco_relative_poses(h[i, 9:].double().numpy())
        for name, rel in ref.items():
            expected = base[i].double().numpy() @ rel
            got = ours[name][i].double().numpy()
            worst_pos = max(worst_pos, np.abs(got[:3, 3] - expected[:3, 3]).max())
            worst_rot = max(worst_rot, np.abs(got[:3, :3] - expected[:3, :3]).max())
    assert len(ref) == 24, sorted(ref)
    assert worst_pos < 1e-5, f"largest position difference to MuJoCo: {worst_pos:.3e} m"
    assert worst_rot < 1e-5, f"largest rotation-matrix difference to MuJoCo: {worst_rot:.3e}"


def test_fingertip_keypoints_near_mujoco_tip_sites(hand: ShadowHand) -> None:
    model = load_shadowhand_assets().model
    data = mujoco.MjData(model)
    h = _random_states(hand, 1, seed=3, base=False)
    data.qpos[:] = h[0, 9:].double().numpy()
    mujoco.mj_kinematics(model, data)
    wrist = model.body(ROOT_BODY)
    root_pos = data.xpos[int(wrist.parentid[0])] + data.xmat[int(wrist.parentid[0])].reshape(3, 3) @ wrist.pos
    root_rot = data.xmat[int(wrist.parentid[0])].reshape(3, 3)
    kp = hand.keypoints(h)[0].double().numpy()
    tips = [i for i, k in enumerate(hand.keypoint_specs) if k.kind == "tip"]
    assert len(tips) == 5
    for i in tips:
        finger = hand.keypoint_specs[i].link[:2]
        site = root_rot.T @ (data.site_xpos[model.site(f"{PREFIX}S_{finger}tip").id] - root_pos)
        assert np.linalg.norm(kp[i] - site) < 0.012, (finger, kp[i], site)


def test_rotation_round_trips() -> None:
    rot = random_rotation_matrix(500, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(rot @ rot.transpose(1, 2), torch.eye(3).expand(500, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(500), atol=1e-5)
    r6 = matrix_to_rot6d(rot)
    assert torch.allclose(matrix_to_rot6d(rot6d_to_matrix(r6)), r6, atol=1e-5)
    assert torch.allclose(rot6d_to_matrix(r6), rot, atol=1e-5)
    # A noisy 6-vector still decodes to a proper rotation.
    noisy = rot6d_to_matrix(r6 + 0.3 * torch.randn(500, 6, generator=torch.Generator().manual_seed(1)))
    assert torch.allclose(torch.linalg.det(noisy), torch.ones(500), atol=1e-5)


def test_surface_points_lie_on_posed_link_meshes(hand: ShadowHand) -> None:
    h = _random_states(hand, 3, seed=5)
    pts, nrm = hand.surface_points(h, return_normals=True)
    assert pts.shape == (3, hand.n_surface_points, 3) and nrm.shape == pts.shape
    assert torch.allclose(nrm.norm(dim=-1), torch.ones(3, hand.n_surface_points), atol=1e-4)
    for i in range(3):
        mesh = hand.mesh(h[i])
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts[i].double().numpy())
        assert dist.max() < 1e-5, f"surface point {dist.argmax()} is {dist.max():.2e} m off the posed mesh"


def test_surface_points_are_reproducible_and_cover_every_link() -> None:
    a, b = ShadowHand(n_surface_points=512, seed=7), ShadowHand(n_surface_points=512, seed=7)
    h = a.rest_state(2)
    assert torch.equal(a.surface_points(h), b.surface_points(h))
    assert a.n_surface_points == 512
    counts = torch.bincount(a.surface_link_index, minlength=len(a.surface_links))
    assert (counts >= 8).all() and "forearm" not in a.surface_links
    c = ShadowHand(n_surface_points=512, seed=8)
    assert not torch.equal(a.surface_points(h), c.surface_points(h))


def test_leading_dimensions_and_gradients(hand: ShadowHand) -> None:
    h = _random_states(hand, 6, seed=9).reshape(2, 3, hand.dim).requires_grad_(True)
    pts = hand.surface_points(h)
    kp = hand.keypoints(h)
    assert pts.shape == (2, 3, hand.n_surface_points, 3)
    assert kp.shape == (2, 3, hand.n_keypoints, 3)
    flat = hand.surface_points(h.detach().reshape(6, hand.dim))
    assert torch.allclose(pts.detach().reshape(6, -1, 3), flat)
    (pts.square().sum() + kp.sum()).backward()
    assert h.grad is not None and torch.isfinite(h.grad).all() and h.grad[..., 9:].abs().sum() > 0


def test_normalisation_round_trip_and_bounds(hand: ShadowHand) -> None:
    h = _random_states(hand, 50, seed=11)
    x = hand.normalize(h)
    assert torch.allclose(hand.denormalize(x), h, atol=1e-5)
    assert x[:, 9:].abs().max() <= 1.0 + 1e-5
    limits = torch.cat([hand.joint_limits[:, 0], hand.joint_limits[:, 1]])
    corners = hand.rest_state(2)
    corners[0, 9:], corners[1, 9:] = limits[: hand.n_joints], limits[hand.n_joints:]
    assert torch.allclose(hand.normalize(corners)[:, 9:], torch.tensor([[-1.0], [1.0]]).expand(2, 24), atol=1e-5)
    hand2 = ShadowHand(n_surface_points=256, translation_bounds=[[-0.1, -0.2, -0.3], [0.1, 0.2, 0.3]])
    t = torch.tensor([[0.1, -0.2, 0.0]])
    state = torch.cat([t, hand2.rest_state(1)[:, 3:]], dim=-1)
    assert torch.allclose(hand2.normalize(state)[0, :3], torch.tensor([1.0, -1.0, 0.0]), atol=1e-6)
    before = hand2.lower.clone(), hand2.upper.clone()
    with pytest.raises(ValueError, match="lower >= upper"):
        hand2.set_bounds((0.1, 0.1))
    # a refused call leaves the bounds in use as they were (it had overwritten them)
    assert torch.equal(hand2.lower, before[0]) and torch.equal(hand2.upper, before[1])


def test_description_and_joint_layout(hand: ShadowHand) -> None:
    assert hand.dim == 33 and len(hand.joint_names) == 24
    assert hand.joint_names[:3] == ("WRJ1", "WRJ0", "FFJ3") and hand.joint_names[-1] == "THJ0"
    assert hand.joint_limits.shape == (24, 2) and hand.joint_limits.dtype == torch.float32
    assert hand.mjcf_path.name == "robot.xml" and hand.mjcf_path.is_file()
    assert "gymnasium_robotics" in str(hand.mjcf_path)
    rec = hand.record()
    assert rec["dim"] == 33 and rec["name"] == "shadowhand_gymnasium_robotics"


@pytest.mark.parametrize(
    "bad, match",
    [
        (torch.zeros(4, 32), r"\(\.\.\., 33\)"),
        (torch.zeros(33, 1), r"\(\.\.\., 33\)"),
        (torch.full((2, 33), float("nan")), "NaN"),
    ],
)
def test_bad_states_raise(hand: ShadowHand, bad: torch.Tensor, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        hand.surface_points(bad)


def test_mesh_takes_one_state(hand: ShadowHand) -> None:
    with pytest.raises(ValueError, match="one state"):
        hand.mesh(hand.rest_state(2))


def test_missing_urdf_raises(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        ShadowHand(urdf_path=tmp_path / "missing.urdf")


def _write_finger_urdf(tmp_path) -> None:
    """A two-joint planar finger: palm box, proximal and distal links 5 cm long."""
    for name, ext in (("palm", (0.08, 0.02, 0.08)), ("phal", (0.015, 0.015, 0.05))):
        box = trimesh.creation.box(extents=ext)
        if name == "phal":
            box.apply_translation([0, 0, 0.025])
        box.export(tmp_path / f"{name}.obj")
    joints = ""
    parent = "palm"
    for i, (link, z) in enumerate((("fproximal", 0.04), ("fdistal", 0.05))):
        joints += f"""
  <link name="{link}"><visual><geometry><mesh filename="package://hand/phal.obj"/></geometry></visual></link>
  <joint name="J{i}" type="revolute"><parent link="{parent}"/><child link="{link}"/>
    <origin xyz="0 0 {z}" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="0" upper="1.5" effort="1" velocity="1"/></joint>"""
        parent = link
    (tmp_path / "finger.urdf").write_text(f"""<?xml version="1.0"?>
<robot name="finger">
  <link name="palm"><visual><geometry><mesh filename="palm.obj"/></geometry></visual></link>{joints}
</robot>""")


def test_urdf_hand_description(tmp_path) -> None:
    _write_finger_urdf(tmp_path)
    desc = from_urdf(tmp_path / "finger.urdf")
    model = HandModel(desc, n_surface_points=128)
    assert model.dim == 11 and model.joint_names == ("J0", "J1")
    h = torch.zeros(2, 11)
    h[:, 3] = 1.0  # R = I: first column (1,0,0)
    h[:, 7] = 1.0  # second column (0,1,0)
    h[1, 9] = np.pi / 2  # bend the proximal joint 90 degrees about x
    tf = model.link_transforms(h)
    # Straight finger: distal frame at z = 0.04 + 0.05; bent: the distal offset turns to -y.
    assert torch.allclose(tf["fdistal"][0, :3, 3], torch.tensor([0.0, 0.0, 0.09]), atol=1e-6)
    assert torch.allclose(tf["fdistal"][1, :3, 3], torch.tensor([0.0, -0.05, 0.04]), atol=1e-6)
    tips = [k for k in model.keypoint_specs if k.kind == "tip"]
    assert len(tips) == 1 and abs(tips[0].local[2] - 0.05) < 1e-6
    assert model.record()["source"].endswith("finger.urdf")


def test_urdf_with_missing_mesh_names_it(tmp_path) -> None:
    _write_finger_urdf(tmp_path)
    (tmp_path / "phal.obj").unlink()
    with pytest.raises(FileNotFoundError, match="phal.obj"):
        from_urdf(tmp_path / "finger.urdf")
