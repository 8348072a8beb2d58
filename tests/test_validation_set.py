"""The evaluator's validation set: spoiled grasps are spoiled the way their names say."""

from __future__ import annotations

import numpy as np
import torch

from effgrasp.benchmarks.validation import SPOILED_KINDS, _spoil, markdown
from effgrasp.hand import ShadowHand, random_rotation_matrix


def test_moved_back_along_the_palm_normal_moves_the_palm_away() -> None:
    hand = ShadowHand(n_surface_points=256)
    g = torch.Generator().manual_seed(0)
    rot = random_rotation_matrix(4, generator=g)
    q = hand.joint_limits.mean(dim=1).expand(4, -1)
    states = hand.make_state(torch.zeros(4, 3), rot, q).double().numpy()
    moved = _spoil(states, 0.02, 0.0)
    palm = hand.point_sets(torch.as_tensor(states, dtype=torch.float32)).palm.numpy()
    palm_moved = hand.point_sets(torch.as_tensor(moved, dtype=torch.float32)).palm.numpy()
    step = palm_moved - palm
    np.testing.assert_allclose(np.linalg.norm(step, axis=1), 0.02, atol=1e-6)
    # The palm faces the root's -y: moving back is along +R[:, 1], away from what it faces.
    np.testing.assert_allclose(step / 0.02, rot[:, :, 1].numpy(), atol=1e-5)
    np.testing.assert_array_equal(moved[:, 3:], states[:, 3:])


def test_opening_moves_the_fingers_toward_flat_and_keeps_the_wrist() -> None:
    states = np.zeros((2, 33))
    states[:, 6] = 1.0
    states[:, 3] = 1.0
    states[:, 9:] = 0.8
    opened = _spoil(states, 0.0, SPOILED_KINDS["open_60"][1])
    np.testing.assert_allclose(opened[:, 11:], 0.8 * 0.4)
    np.testing.assert_array_equal(opened[:, 9:11], states[:, 9:11])
    np.testing.assert_array_equal(opened[:, :9], states[:, :9])


def test_markdown_has_a_row_per_kind_and_the_overall_agreement() -> None:
    row = {"n": 2, "expected": True, "pen_mm": 1.0, "suc6_pybullet": 50.0, "suc6_mujoco": 100.0,
           "valid_pybullet": 50.0, "valid_mujoco": 100.0, "agreement": 50.0, "kappa": 0.0}
    result = {"engines": ["pybullet", "mujoco"], "n": 2, "seconds": 1.0, "grasps_per_second": 2.0, "workers": 1,
              "kinds": {"dataset": row},
              "overall": {"agreement": 50.0, "kappa": 0.0, "confusion": {"both_pass": 1}}}
    text = markdown(result)
    assert "| dataset | 2 | holds | 50.0 | 100.0 |" in text and "agreement 50.0 %" in text
