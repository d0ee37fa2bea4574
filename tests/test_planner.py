"""Planner commands: eq. (2) frames, the time index, interpolation at u_t (hand values)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async import planner


def _pose(p, yaw=0.0):
    return np.concatenate([np.asarray(p, float), np.asarray(geo.quat_from_yaw(yaw))])


def test_plan_is_relative_motion_composed_with_robot_fk():
    # Reference keypoint moves +0.1 m along world x per waypoint, reference base yawed 90 deg.
    H = 4
    ref_w = np.stack(
        [np.stack([_pose([1.0 + 0.1 * i, 0.0, 1.0], np.pi / 2)] * 3) for i in range(H)]
    )
    ref_tk = ref_w[0]
    # Robot's own keypoint at t_k: 0.3 m ahead in its base frame, no rotation.
    robot_b = np.stack([_pose([0.3, 0.0, 0.5])] * 3)
    plan = np.asarray(planner.plan_in_base_frame(ref_w, ref_tk, robot_b))
    assert plan.shape == (H, 3, 7)
    # The motion is +x in the world = -y in the keypoint frame (yawed +90 deg); the robot's
    # keypoint frame is aligned with its base, so the plan moves along -y of b_tk.
    for i in range(H):
        np.testing.assert_allclose(plan[i, 0, :3], [0.3, -0.1 * i, 0.5], atol=1e-6)
        np.testing.assert_allclose(np.abs(plan[i, 0, 3:]), [1, 0, 0, 0], atol=1e-6)


def test_reference_plan_is_plan_of_a_robot_on_the_reference():
    rng = np.random.default_rng(0)
    H = 5
    root = _pose(rng.normal(size=3), 0.7)
    kp_w = np.stack(
        [np.stack([_pose(rng.normal(size=3), rng.normal()) for _ in range(3)]) for _ in range(H)]
    )
    robot_b = np.asarray(geo.se3_relative(root, kp_w[0]))
    a = planner.plan_in_base_frame(kp_w, kp_w[0], robot_b)
    b = planner.reference_plan(kp_w, root)
    np.testing.assert_allclose(a[..., :3], b[..., :3], atol=1e-5)
    assert np.all(np.asarray(geo.quat_angle_between(a[..., 3:], b[..., 3:])) < 1e-3)
    # Delta T_k of a robot exactly on the reference is zero.
    err = planner.plan_time_error(robot_b, robot_b)
    np.testing.assert_allclose(err, 0.0, atol=1e-6)


@pytest.mark.parametrize(
    ("steps", "expected"),
    [(0, 0), (1, 0), (2, 0), (3, 1), (5, 2), (10, 4), (47, 18), (50, 19), (500, 19)],
)
def test_time_index(steps, expected):
    # dt = 20 ms, tau = 50 ms: i_hat = floor(0.4 n), saturating at H - 1 = 19.
    assert int(planner.time_index(steps, 0.02, 0.05, 20)) == expected


def test_interpolate_plan_hand_values():
    H = 3
    plan = np.stack([np.stack([_pose([i * 1.0, 0, 0], i * 0.2)] * 2) for i in range(H)])
    mid = np.asarray(planner.interpolate_plan(plan, 0.5))
    np.testing.assert_allclose(mid[:, :3], [[0.5, 0, 0]] * 2, atol=1e-6)
    np.testing.assert_allclose(np.asarray(geo.yaw_from_quat(mid[:, 3:])), [0.1, 0.1], atol=1e-6)
    end = np.asarray(planner.interpolate_plan(plan, 7.0))  # clipped to H - 1
    np.testing.assert_allclose(end[:, :3], [[2.0, 0, 0]] * 2, atol=1e-6)
    u = planner.continuous_index(np.array([0, 1, 100]), 0.02, 20.0, H)
    np.testing.assert_allclose(u, [0.0, 0.4, 2.0], atol=1e-6)
    batched = jax.jit(planner.interpolate_plan)(np.stack([plan, plan]), np.array([0.25, 1.75]))
    assert batched.shape == (2, 2, 7)
    np.testing.assert_allclose(batched[:, 0, 0], [0.25, 1.75], atol=1e-6)
