"""Completion of one plan: tracking, limits, self-collision, graceful failure, bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.mpc.completion import PlanCompleter, complete_plan, validate_plan
from mjx_async.mpc.config import MpcConfig, MpcError
from mjx_async.mpc.model import collision_pairs, home_upper_body
from mjx_async.mpc.synthetic import synthetic_plan

H = 20


@pytest.fixture(scope="module")
def completer() -> PlanCompleter:
    return PlanCompleter()


@pytest.fixture(scope="module")
def no_collision() -> PlanCompleter:
    return PlanCompleter(dataclasses.replace(MpcConfig(), self_collision=False))


def _static_plan(completer: PlanCompleter, q_up: np.ndarray) -> np.ndarray:
    kp = completer.forward_keypoints(completer._identity_qpos(q_up))
    return np.repeat(kp[None], H, axis=0)


def _ramp(plan: np.ndarray, keypoint: int, goal_pos: np.ndarray) -> np.ndarray:
    """Move one keypoint's position linearly to ``goal_pos`` over the horizon."""
    out = plan.copy()
    s = np.linspace(0.0, 1.0, plan.shape[0])[:, None]
    out[:, keypoint, :3] = plan[0, keypoint, :3] + s * (goal_pos - plan[0, keypoint, :3])
    return out


@pytest.mark.parametrize("seed", range(6))
def test_reachable_plan_is_tracked_to_1cm_2deg(completer, seed):
    sp = synthetic_plan(completer, np.random.default_rng(seed))
    result = completer.complete(sp.plan_bk, sp.q_up[0], tau_s=sp.tau_s)
    assert result.max_residual_pos_m < 0.01
    assert result.max_residual_rot_rad < math.radians(2.0)
    assert result.reachable and "NOT" not in result.summary()
    assert result.base_pose_bk.shape == (H, 7) and result.q_up.shape == (H, 17)
    np.testing.assert_allclose(result.base_pose_bk[0], [0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(result.q_up[0], sp.q_up[0])
    # the base follows the true base (up to the waist/base redundancy)
    base_err = np.linalg.norm(result.base_pose_bk[:, :3] - sp.base_pose_bk[:, :3], axis=-1)
    assert np.max(base_err) < 0.05
    # the completed keypoints are the forward kinematics of the completed state
    np.testing.assert_allclose(
        completer.forward_keypoints(result.qpos), result.keypoint_pose_bk, atol=1e-9
    )


def test_static_plan_keeps_the_robot_still(completer):
    q0 = home_upper_body()
    result = completer.complete(_static_plan(completer, q0), q0)
    assert np.max(np.abs(result.base_pose_bk[:, :3])) < 1e-4
    assert np.max(np.abs(result.q_up - q0)) < 1e-3
    assert result.reachable


def test_joint_limits_hold(completer):
    q0 = home_upper_body()
    # the left hand is sent far up and behind the head: the shoulder runs into its limits
    plan = _ramp(_static_plan(completer, q0), 1, np.array([-0.6, 0.3, 0.9]))
    result = completer.complete(plan, q0)
    lo, hi = completer.joint_range[:, 0], completer.joint_range[:, 1]
    assert np.all(result.q_up >= lo - 1e-9) and np.all(result.q_up <= hi + 1e-9)
    assert np.min(np.minimum(result.q_up - lo, hi - result.q_up)) < 0.05  # a limit was active
    # a start outside the limits is moved inside, and the result says by how much
    q_bad = q0.copy()
    q_bad[3] = hi[3] + 0.1
    clipped = completer.complete(_static_plan(completer, q0), q_bad)
    assert clipped.initial_clip_rad == pytest.approx(0.1)
    assert np.all(clipped.q_up <= hi + 1e-9)


def test_self_collision_pairs_keep_the_minimum_distance(completer, no_collision):
    q0 = home_upper_body()
    d_min = completer.config.collision_min_distance_m
    assert np.min(completer.pair_distances(completer._identity_qpos(q0))) > d_min
    # the right hand is driven through the torso to the left side, then the left hand
    # across to the right: arms against the trunk and against each other
    plans = [
        _ramp(_static_plan(completer, q0), 2, np.array([0.05, 0.25, 0.15])),
        _ramp(_static_plan(completer, q0), 1, np.array([0.25, -0.3, 0.0])),
    ]
    for plan in plans:
        result = completer.complete(plan, q0)
        distances = completer.pair_distances(result.qpos)
        assert distances.shape == (H, len(collision_pairs()))
        assert np.min(distances) >= d_min - 1e-5
        assert not result.reachable  # the plan asks for a collision
        # without the limit the same plan does collide (the test can fail)
        free = no_collision.complete(plan, q0)
        assert np.min(no_collision.pair_distances(free.qpos)) < 0.0


def test_unreachable_plan_degrades_gracefully(completer):
    q0 = home_upper_body()
    plan = _ramp(_static_plan(completer, q0), 1, np.array([0.0, 3.0, 0.0]))  # 3 m to the left
    result = completer.complete(plan, q0)
    assert not result.reachable
    assert "NOT reachable" in result.summary()
    assert np.all(np.isfinite(result.qpos))
    assert result.qp_failures == 0
    # bounded: never worse than standing still (3 m on one hand) in the tracking cost
    assert result.max_residual_pos_m < 3.0
    assert np.sum(result.residual_pos_m[-1] ** 2) < 3.0**2
    assert np.all(result.tracked[0]) and not np.all(result.tracked[-1])


def test_warm_start_changes_nothing_but_the_solver_work(completer):
    rng = np.random.default_rng(3)
    sp = synthetic_plan(completer, rng)
    warm = PlanCompleter(dataclasses.replace(MpcConfig(), warm_start=True))
    first = warm.complete(sp.plan_bk, sp.q_up[0])
    # the next plan, 2 waypoints later, re-expressed in the base frame at that time
    from mjx_async import geometry_np as se3np

    T_k = sp.base_pose_bk[2]
    nxt = se3np.se3_relative(T_k[None, None], sp.plan_bk)
    nxt = np.concatenate([nxt[2:], np.repeat(nxt[-1:], 2, axis=0)])
    hot = warm.complete(nxt, sp.q_up[2], previous=first, previous_offset_s=2 * sp.tau_s)
    cold = completer.complete(nxt, sp.q_up[2])
    np.testing.assert_allclose(hot.qpos, cold.qpos, atol=1e-6)
    with pytest.raises(MpcError, match="previous_offset_s"):
        warm.complete(nxt, sp.q_up[2], previous=first)


def test_height_target_and_up_direction(completer):
    q0 = home_upper_body()
    base = _static_plan(completer, q0)
    lowered = base.copy()
    lowered[:, :, 2] -= np.linspace(0.0, 0.1, H)[:, None]  # everything 10 cm down
    result = completer.complete(lowered, q0)
    assert result.base_pose_bk[-1, 2] < -0.08  # the base goes down with the keypoints
    assert result.reachable


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda p: p[:, :2], r"shape \[H, 3, 7\]"),
        (lambda p: p[:1], r"H >= 2"),
        (lambda p: p.reshape(H, 21), r"shape"),
        (lambda p: _set(p, (4, 1, 0), np.nan), r"plan\[4, 1, 0\] \(waypoint 4, left_hand\) is nan"),
        (lambda p: _set(p, (7, 2, 5), np.inf), r"waypoint 7, right_hand"),
        (lambda p: _set(p, (3, 0, 3), 2.0), r"waypoint 3, head\) is not a unit quaternion"),
        (lambda p: np.full(p.shape, "x"), r"not a numeric array"),
    ],
)
def test_malformed_plans_are_rejected(completer, mutate, match):
    plan = _static_plan(completer, home_upper_body())
    with pytest.raises(MpcError, match=match):
        completer.complete(mutate(plan), home_upper_body())


def _set(plan: np.ndarray, idx, value) -> np.ndarray:
    out = plan.copy()
    out[idx] = value
    return out


def test_malformed_states_are_rejected(completer):
    q0 = home_upper_body()
    plan = _static_plan(completer, q0)
    with pytest.raises(MpcError, match=r"q_up_tk: expected shape \(17,\)"):
        completer.complete(plan, q0[:5])
    with pytest.raises(MpcError, match=r"q_up_tk\[2\] is nan"):
        completer.complete(plan, _set(q0, 2, np.nan))
    with pytest.raises(MpcError, match="tau_s"):
        completer.complete(plan, q0, tau_s=0.0)
    with pytest.raises(MpcError, match="up_b"):
        completer.complete(plan, q0, up_b=np.zeros(3))
    with pytest.raises(MpcError, match="height_target_m"):
        completer.complete(plan, q0, height_target_m=float("inf"))


def test_validate_plan_normalizes_quaternions():
    plan = np.zeros((3, 3, 7))
    plan[..., 3] = 1.0 + 5e-4
    out = validate_plan(plan)
    np.testing.assert_allclose(np.linalg.norm(out[..., 3:], axis=-1), 1.0)


def test_complete_plan_uses_a_cached_completer():
    q0 = home_upper_body()
    c = PlanCompleter()
    plan = _static_plan(c, q0)
    assert complete_plan(plan, q0).reachable


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("keypoint_position_cost", (1.0, 2.0)),
        ("keypoint_orientation_cost", (1.0, -1.0, 1.0)),
        ("posture_cost_arms", -0.1),
        ("lm_damping", 0.0),
        ("substeps", 0),
        ("substeps", 2.5),
        ("collision_gap_fraction", 1.5),
        ("collision_min_distance_m", 0.5),
        ("posture_reference", "sideways"),
        ("warm_start", "yes"),
        ("max_arm_speed_rad_s", float("nan")),
    ],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ConfigError, match=f"MpcConfig.{field}"):
        MpcConfig(**{field: value})


def test_config_json_round_trip():
    cfg = MpcConfig(substeps=2, posture_reference="home")
    assert MpcConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ConfigError, match="unknown"):
        MpcConfig.from_json('{"nope": 1}')
