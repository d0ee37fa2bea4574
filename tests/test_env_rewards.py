"""Reward terms and metrics against hand-computed values (Appendix B, penalties, eq. 11)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async.envs import rewards
from mjx_async.envs.plan_cache import PlanCache
from mjx_async.envs.state import EnvConstants

DT = 0.02
NU = 20.0


def _pose(pos, yaw):
    return np.asarray(geo.se3(jnp.asarray(pos, jnp.float32), geo.quat_from_yaw(yaw)))


def _known_cache(base_pose_w, steps: int, valid: bool = True) -> PlanCache:
    """Plan: keypoint k at (0.1 i, 0.2 k, 1.0), yaw 0.5 i rad at waypoint i."""
    H = 20
    plan = np.stack(
        [np.stack([_pose([0.1 * i, 0.2 * k, 1.0], 0.5 * i) for k in range(3)]) for i in range(H)]
    )
    return PlanCache(
        plan_bk=jnp.asarray(plan),
        plan_error=jnp.zeros((3, 6)),
        steps_since_update=jnp.asarray(steps, jnp.int32),
        steps_to_next_update=jnp.asarray(50 - steps, jnp.int32),
        frame_pg_w=jnp.asarray(base_pose_w),
        base_pose_w=jnp.asarray(base_pose_w),
        valid=jnp.asarray(valid),
    )


def _robot_kp_w(base_pose_w):
    """Robot keypoints: 0.1 m off in x on the head only; every yaw 0.3 rad past the plan."""
    # u = 1 * 0.02 * 20 = 0.4: reference at x = 0.04, yaw = 0.2.
    kp_b = np.stack([_pose([0.04 + (0.1 if k == 0 else 0.0), 0.2 * k, 1.0], 0.5) for k in range(3)])
    return geo.se3_compose(jnp.asarray(base_pose_w)[None], kp_b)


def test_track_3pt_hand_computed() -> None:
    base = _pose([1.0, 2.0, 0.8], 0.3)
    value = rewards.track_3pt_value(_known_cache(base, 1), _robot_kp_w(base), DT, NU)
    # e_p = 0.1^2 / 3, e_R = 0.3: r = 0.02 * (40 exp(-(0.01/3)/0.05) + 40 exp(-0.3/0.3))
    expected = 0.02 * (40 * math.exp(-(0.01 / 3) / 0.05) + 40 * math.exp(-1.0))
    assert expected == pytest.approx(1.0427, abs=1e-4)
    assert float(value) == pytest.approx(expected, rel=1e-5)


def test_track_3pt_registry_term_and_invalid_cache() -> None:
    base = _pose([1.0, 2.0, 0.8], 0.3)
    consts = EnvConstants(
        joint_range_rad=jnp.zeros((2, 2)),
        torque_limit_nm=jnp.ones(2),
        default_joint_pos_rad=jnp.zeros(2),
        control_dt_s=DT,
        waypoint_rate_hz=NU,
        horizon=20,
    )
    after = SimpleNamespace(cache=_known_cache(base, 1), robot=SimpleNamespace())
    after.robot.keypoint_pose_w = _robot_kp_w(base)
    r = rewards.REWARD_TERMS["track_3pt"](consts, None, after, rewards.TRACK_3PT_DEFAULTS)
    assert float(r) == pytest.approx(1.042709, rel=1e-5)
    after.cache = _known_cache(base, 1, valid=False)
    assert (
        float(rewards.REWARD_TERMS["track_3pt"](consts, None, after, rewards.TRACK_3PT_DEFAULTS))
        == 0.0
    )


def test_track_3pt_perfect_tracking_gives_the_maximum() -> None:
    base = _pose([0.0, 0.0, 0.8], -1.0)
    cache = _known_cache(base, 0)
    kp_w = geo.se3_compose(jnp.asarray(base)[None], cache.plan_bk[0])
    assert float(rewards.track_3pt_value(cache, kp_w, DT, NU)) == pytest.approx(0.02 * 80, 1e-5)


def test_planning_frame_error_eq11() -> None:
    base = _pose([1.0, 2.0, 0.8], 0.3)
    # 3 steps: i_hat = floor(3 * 0.02 / 0.05) = 1 -> waypoint 1 (x = 0.1, yaw 0.5).
    cache = _known_cache(base, 3)
    kp_b = np.stack([_pose([0.1, 0.2 * k + 0.05, 1.0], 0.5) for k in range(3)])
    kp_w = geo.se3_compose(jnp.asarray(base)[None], kp_b)
    xi = rewards.planning_frame_error(cache, kp_w, DT, 1.0 / NU)
    # same rotation: Log is the offset expressed in the waypoint frame (yawed by 0.5 rad).
    offset = np.array([0.05 * math.sin(0.5), 0.05 * math.cos(0.5), 0.0])
    np.testing.assert_allclose(np.asarray(xi[:, :3]), np.tile(offset, (3, 1)), atol=1e-5)
    np.testing.assert_allclose(np.asarray(xi[:, 3:]), 0.0, atol=1e-5)
    pos, rot = rewards.planning_frame_pos_rot_error(cache, kp_w, DT, 1.0 / NU)
    assert float(pos) == pytest.approx(0.05, abs=1e-5)
    assert float(rot) == pytest.approx(0.0, abs=1e-3)


def test_penalties_hand_computed() -> None:
    consts = EnvConstants(
        joint_range_rad=jnp.array([[-1.0, 1.0], [0.0, 2.0]]),
        torque_limit_nm=jnp.array([20.0, 40.0]),
        default_joint_pos_rad=jnp.zeros(2),
    )
    robot = SimpleNamespace(joint_pos=jnp.array([0.7, 0.2]), joint_torque=jnp.array([10.0, -20.0]))
    before = SimpleNamespace(last_action=jnp.zeros(2))
    after = SimpleNamespace(robot=robot, last_action=jnp.array([1.0, 2.0]))
    # soft fraction 0.5: soft ranges [-0.5, 0.5] and [0.5, 1.5] -> 0.2 + 0.3
    half = rewards.JointLimitParams(soft_fraction=0.5)
    jl = rewards.REWARD_TERMS["joint_limit"](consts, before, after, half)
    assert float(jl) == pytest.approx(0.5, abs=1e-6)
    full = rewards.JOINT_LIMIT_DEFAULTS
    none = rewards.NoParams()
    assert float(rewards.REWARD_TERMS["joint_limit"](consts, before, after, full)) == 0.0
    assert float(rewards.REWARD_TERMS["torque"](consts, before, after, none)) == pytest.approx(0.5)
    assert float(rewards.REWARD_TERMS["action_rate"](consts, before, after, none)) == 5.0


def test_joint_limit_margin_percentile() -> None:
    rng = jnp.tile(jnp.array([[0.0, 1.0]]), (21, 1))
    q = jnp.linspace(0.0, 0.5, 21)  # margins 0, 0.025, ..., 0.5
    # 5th percentile of 21 evenly spaced values = the second smallest
    assert float(rewards.joint_limit_margin(q, rng)) == pytest.approx(0.025, abs=1e-6)
    assert float(rewards.joint_limit_margin(jnp.array([-0.1, 0.5]), rng[:2])) < 0.0


def test_teacher_kernels_are_one_on_the_reference_and_drop_with_error() -> None:
    quat = geo.quat_from_yaw(jnp.array([0.1, 0.2]))
    ref = SimpleNamespace(
        root_pos_w=jnp.array([0.0, 0.0, 0.8]),
        root_quat_w=geo.quat_from_yaw(0.0),
        body_pos_w=jnp.array([[0.0, 0.0, 0.8], [0.1, 0.0, 0.5]]),
        body_quat_w=quat,
        body_linvel_w=jnp.ones((2, 3)),
        body_angvel_w=jnp.zeros((2, 3)),
    )
    robot = SimpleNamespace(
        root_pose_w=geo.se3(ref.root_pos_w, ref.root_quat_w),
        body_pos_w=ref.body_pos_w,
        body_quat_w=quat,
        body_linvel_w=ref.body_linvel_w,
        body_angvel_w=ref.body_angvel_w,
    )
    after = SimpleNamespace(ref=ref, robot=robot)
    for name in ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_linvel", "body_angvel"):
        defaults = rewards.REWARD_SPECS[name].defaults
        assert float(rewards.REWARD_TERMS[name](None, None, after, defaults)) == pytest.approx(1.0)
    robot.root_pose_w = geo.se3(jnp.array([0.3, 0.0, 0.8]), ref.root_quat_w)
    # exp(-0.3^2 / 0.3^2) = exp(-1)
    v = rewards.REWARD_TERMS["anchor_pos"](None, None, after, rewards.KernelParams(0.3))
    assert float(v) == pytest.approx(math.exp(-1.0), rel=1e-5)


def test_feet_pos_is_heading_relative_and_penalises_a_foot_left_on_the_ground() -> None:
    yaw = 0.7
    ref = SimpleNamespace(
        root_pos_w=jnp.array([1.0, 2.0, 0.78]),
        root_quat_w=geo.quat_from_yaw(yaw),
        # the left foot is lifted 0.1 m, the right foot stands
        foot_pos_w=jnp.array([[1.1, 2.1, 0.1], [0.9, 1.9, 0.0]]),
    )
    # the robot at another place and heading, feet at the same pelvis-relative offsets
    shift, turn = jnp.array([-3.0, 0.5, 0.0]), geo.quat_from_yaw(-1.2)
    rel = ref.foot_pos_w - ref.root_pos_w * jnp.array([1.0, 1.0, 0.0])
    rel = geo.quat_rotate(turn[None], rel)
    root_w = ref.root_pos_w + shift
    robot = SimpleNamespace(
        root_pose_w=geo.se3(root_w, geo.quat_mul(turn, ref.root_quat_w)),
        foot_pos_w=rel + root_w * jnp.array([1.0, 1.0, 0.0]),
    )
    after = SimpleNamespace(ref=ref, robot=robot)
    term = rewards.REWARD_TERMS["feet_pos"]
    assert float(term(None, None, after, rewards.KernelParams(0.1))) == pytest.approx(1.0, abs=1e-5)
    # a shuffling robot: the lifted foot stays on the floor (0.1 m off) -> exp(-(0.01 / 2) / 0.01)
    robot.foot_pos_w = robot.foot_pos_w.at[0, 2].set(0.0)
    got = float(term(None, None, after, rewards.KernelParams(0.1)))
    assert got == pytest.approx(math.exp(-0.5), rel=1e-4)
    # the pelvis height does not enter: lowering the robot's pelvis changes nothing
    robot.root_pose_w = geo.se3(
        root_w - jnp.array([0.0, 0.0, 0.2]), geo.se3_quat(robot.root_pose_w)
    )
    assert float(term(None, None, after, rewards.KernelParams(0.1))) == pytest.approx(got, rel=1e-5)


def test_keypoint_ori_is_heading_relative_and_scores_a_hand_yaw() -> None:
    yaw = 0.4
    kp_quat = geo.quat_from_yaw(jnp.array([0.0, 0.2, -0.1]) + yaw)
    ref = SimpleNamespace(
        root_pos_w=jnp.array([0.5, -1.0, 0.78]),
        root_quat_w=geo.quat_from_yaw(yaw),
        keypoint_pose_w=geo.se3(
            jnp.array([[0.5, -1.0, 1.2], [0.7, -0.8, 1.0], [0.7, -1.2, 1.0]]), kp_quat
        ),
    )
    # the robot elsewhere, turned by -1.1 rad: the same keypoint orientations relative to it
    turn = geo.quat_from_yaw(-1.1)
    robot = SimpleNamespace(
        root_pose_w=geo.se3(jnp.array([3.0, 2.0, 0.78]), geo.quat_mul(turn, ref.root_quat_w)),
        keypoint_pose_w=geo.se3(
            jnp.array([[3.0, 2.0, 1.2], [3.2, 2.2, 1.0], [3.2, 1.8, 1.0]]),
            geo.quat_mul(jnp.broadcast_to(turn, (3, 4)), kp_quat),
        ),
    )
    after = SimpleNamespace(ref=ref, robot=robot)
    term = rewards.REWARD_TERMS["keypoint_ori"]
    sigma = rewards.REWARD_SPECS["keypoint_ori"].defaults.sigma
    assert sigma == pytest.approx(0.4)
    got = float(term(None, None, after, rewards.KernelParams(0.4)))
    assert got == pytest.approx(1.0, abs=1e-5)
    # the right hand 0.3 rad off in yaw: mean angle^2 = 0.09 / 3 -> exp(-0.03 / 0.16)
    quat = geo.se3_quat(robot.keypoint_pose_w)
    quat = quat.at[2].set(geo.quat_mul(geo.quat_from_yaw(0.3), quat[2]))
    robot.keypoint_pose_w = geo.se3(geo.se3_pos(robot.keypoint_pose_w), quat)
    got = float(term(None, None, after, rewards.KernelParams(0.4)))
    assert got == pytest.approx(math.exp(-0.03 / 0.16), rel=1e-4)
