"""Env contract tests on a 2-env vmapped batch of 2 short procedural clips.

jit reset / step, shapes, no NaN over 100 random steps, auto-reset, compile-once,
termination vs truncation, plan refresh at the planner rate, estimator targets.
The compiled functions are shared by every test of this module.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_fns import CompiledEnv

from mjx_async.envs import TrackingEnv, student_config, teacher_config
from mjx_async.envs.observations import observation_terms
from mjx_async.envs.tracking import reward_log
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

NUM_ENVS = 2


@pytest.fixture(scope="module")
def bank() -> MotionBank:
    return MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])


@pytest.fixture(scope="module")
def env(bank) -> TrackingEnv:
    return TrackingEnv(bank, student_config())


@pytest.fixture(scope="module")
def fns(env) -> CompiledEnv:
    return CompiledEnv(env)


@pytest.fixture(scope="module")
def rollout(env, fns):
    """100 steps with uniform random actions in [-1, 1]: the stacked states."""
    state = fns.reset(jax.random.split(jax.random.PRNGKey(0), NUM_ENVS))
    key = jax.random.PRNGKey(1)
    states = [state]
    for _ in range(100):
        key, k = jax.random.split(key)
        action = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
        state = fns.step(state, action)
        states.append(state)
    return jax.tree.map(lambda *x: np.stack(x), *states)


def test_reset_shapes_match_sizes(env, fns) -> None:
    s = fns.reset(jax.random.split(jax.random.PRNGKey(3), NUM_ENVS))
    assert env.action_size == 29
    assert env.observation_size == 64 + 25 * (64 + 29) + 1 + 20 * 3 * 9 + 3 * 6
    assert s.obs.shape == (NUM_ENVS, env.observation_size)
    assert s.teacher_obs.shape == (NUM_ENVS, env.teacher_observation_size)
    assert s.final_obs.shape == s.obs.shape
    assert s.prop_history.shape == (NUM_ENVS, 25, 64)
    assert s.action_history.shape == (NUM_ENVS, 25, 29)
    assert s.cache.plan_bk.shape == (NUM_ENVS, 20, 3, 7)
    assert s.cache.plan_error.shape == (NUM_ENVS, 3, 6)
    assert set(s.reward_terms) == set(env.reward_names)
    assert not s.terminated.any() and not s.truncated.any()
    assert np.isfinite(np.asarray(s.obs)).all()


def test_reset_starts_on_the_reference(env, fns) -> None:
    s = fns.reset(jax.random.split(jax.random.PRNGKey(4), NUM_ENVS))
    np.testing.assert_allclose(s.robot.body_pos_w, s.ref.body_pos_w, atol=1e-5)
    np.testing.assert_allclose(
        s.robot.keypoint_pose_w[..., :3], s.ref.keypoint_pose_w[..., :3], atol=1e-5
    )
    # velocities from MJX cvel match the bank's finite differences (1 frame of lag)
    np.testing.assert_allclose(s.robot.body_linvel_w, s.ref.body_linvel_w, atol=0.05)
    np.testing.assert_allclose(s.robot.body_angvel_w, s.ref.body_angvel_w, atol=0.3)
    # a fresh plan: waypoint 0 is the robot's own keypoints in its base frame, no drift
    assert np.asarray(s.cache.valid).all()
    np.testing.assert_allclose(s.cache.plan_error, 0.0, atol=1e-4)
    np.testing.assert_allclose(s.estimator.drift_pos, 0.0, atol=1e-6)
    np.testing.assert_allclose(
        s.estimator.drift_rot6d, np.tile([1.0, 0, 0, 0, 1.0, 0], (NUM_ENVS, 1)), atol=1e-6
    )
    np.testing.assert_allclose(s.estimator.base_height_m, s.ref.root_pos_w[:, 2], atol=1e-6)
    np.testing.assert_allclose(s.metrics.local_pos_err_m, 0.0, atol=1e-5)


def test_step_compiles_once_and_rollout_has_no_nan(env, fns, rollout) -> None:
    assert fns.step_traces == 1
    for leaf in jax.tree.leaves(
        (rollout.obs, rollout.teacher_obs, rollout.reward, rollout.reward_terms, rollout.metrics)
    ):
        assert np.isfinite(np.asarray(leaf, dtype=np.float64)).all()
    assert np.isfinite(rollout.data.qpos).all()
    assert rollout.obs.shape == (101, NUM_ENVS, env.observation_size)
    logged = reward_log(jax.tree.map(lambda x: x[1], rollout))
    assert set(logged) == {f"reward/{n}" for n in env.reward_names} | {"reward/total"}
    total = sum(np.asarray(v) for k, v in logged.items() if k != "reward/total")
    np.testing.assert_allclose(total, logged["reward/total"], rtol=1e-5, atol=1e-6)


def test_auto_reset_happens(bank, rollout) -> None:
    done = rollout.terminated[1:] | rollout.truncated[1:]
    # clips have at most 101 frames: every env finishes within 100 steps
    assert done.any(axis=0).all()
    assert not (rollout.terminated & rollout.truncated).any()
    t, e = np.nonzero(done)
    # the returned state is a fresh episode (step 0, fresh plan) ...
    assert (rollout.step_count[1:][t, e] == 0).all()
    assert (rollout.cache.steps_since_update[1:][t, e] == 0).all()
    # ... while final_obs holds the finished state's observation
    assert not np.allclose(rollout.final_obs[1:][t, e], rollout.obs[1:][t, e])
    live = ~done
    np.testing.assert_array_equal(rollout.final_obs[1:][live], rollout.obs[1:][live])
    # between resets, steps and frames advance by one
    ok = ~done[1:]
    assert (np.diff(rollout.step_count[1:], axis=0)[ok] == 1).all()
    assert (np.diff(rollout.frame_idx[1:], axis=0)[ok] == 1).all()


def test_plan_refreshes_at_the_planner_rate(rollout) -> None:
    # 1 Hz at 50 Hz, no jitter or drops: n_t = step_count mod 50 within an episode
    np.testing.assert_array_equal(rollout.cache.steps_since_update, rollout.step_count % 50)


def test_clip_end_is_truncation_not_termination(env, fns, bank) -> None:
    clips = jnp.arange(NUM_ENVS, dtype=jnp.int32)
    frames = bank.lengths[clips] - 2  # one step before the clip's last frame
    s = fns.reset_at(jax.random.split(jax.random.PRNGKey(5), NUM_ENVS), clips, frames)
    s2 = fns.step(s, jnp.zeros((NUM_ENVS, env.action_size)))
    assert np.asarray(s2.truncated).all()
    assert not np.asarray(s2.terminated).any()
    assert (np.asarray(s2.step_count) == 0).all()  # auto-reset
    assert fns.step_traces == 1  # reset_at's output did not retrace step either


def test_termination_when_the_robot_falls(env, fns) -> None:
    s = fns.reset(jax.random.split(jax.random.PRNGKey(6), NUM_ENVS))
    # drop the pelvis 0.5 m below the reference: anchor height error > 0.25 m
    qpos = s.data.qpos.at[:, 2].add(-0.5)
    s = s.replace(data=s.data.replace(qpos=qpos))
    s2 = fns.step(s, jnp.zeros((NUM_ENVS, env.action_size)))
    assert np.asarray(s2.terminated).all()
    assert not np.asarray(s2.truncated).any()
    # which terms fired survives the auto-reset (the reset state has none); a jitted dict
    # comes back with its keys sorted
    assert list(s2.termination_terms) == sorted(env.config.termination.terms)
    assert np.asarray(s2.termination_terms["anchor_height"]).all()
    assert not np.asarray(s2.termination_terms["nan_state"]).any()
    assert not any(np.asarray(v).any() for v in s.termination_terms.values())


def test_a_blown_up_step_ends_the_episode_and_pays_nothing(env, fns, rollout) -> None:
    """Env 0's joints spun up to 1e4 rad/s (a blow-up the physics has not turned NaN yet)
    ends its episode on ``nan_state`` with every reward term 0; env 1 steps as usual."""
    s = fns.reset(jax.random.split(jax.random.PRNGKey(7), NUM_ENVS))
    qvel = s.data.qvel.at[0, 6:].set(1.0e4)
    s = s.replace(data=s.data.replace(qvel=qvel))
    s2 = fns.step(s, jnp.zeros((NUM_ENVS, env.action_size)))
    assert np.asarray(s2.termination_terms["nan_state"]).tolist() == [True, False]
    assert np.asarray(s2.terminated).tolist() == [True, False]
    terms = {k: np.asarray(v) for k, v in s2.reward_terms.items()}
    assert all(v[0] == 0.0 for v in terms.values())
    assert any(v[1] != 0.0 for v in terms.values())
    assert float(s2.reward[0]) == 0.0 and float(s2.reward[1]) != 0.0
    # 100 steps of uniform random actions never come near the blow-up threshold
    assert not np.asarray(rollout.termination_terms["nan_state"]).any()
    limit = env.config.termination.max_joint_speed_rad_s
    assert np.abs(rollout.data.qvel[..., 6:]).max() < limit / 2


def test_teacher_env_shapes(bank) -> None:
    teacher = TrackingEnv(bank, teacher_config())
    key = jax.random.split(jax.random.PRNGKey(0), NUM_ENVS)
    s = jax.eval_shape(jax.vmap(teacher.reset), key)
    s2 = jax.eval_shape(jax.vmap(teacher.step_no_reset), s, jnp.zeros((NUM_ENVS, 29)))
    assert s2.obs.shape == (NUM_ENVS, teacher.teacher_observation_size)
    assert teacher.observation_size == teacher.teacher_observation_size
    assert teacher.teacher_observation_size == 64 + 4 * 30 * 9 + 13 + 29
    assert set(s2.reward_terms) == set(teacher.reward_names)
    assert set(s2.termination_terms) == set(teacher.config.termination.terms)
    assert observation_terms("student", use_time_index=False) == (
        "proprio",
        "history",
        "task_plan",
        "task_error",
    )


def test_no_time_index_variant_is_one_smaller(bank, env) -> None:
    cfg = dataclasses.replace(student_config(), use_time_index=False)
    assert TrackingEnv(bank, cfg).observation_size == env.observation_size - 1


def test_bank_at_the_wrong_rate_is_rejected(bank) -> None:
    with pytest.raises(ConfigError, match="fps"):
        TrackingEnv(dataclasses.replace(bank, fps=30.0), student_config())


def test_student_observation_layout(env, rollout) -> None:
    """eq. (4): [o_prop (64), h_t (25 x 93), i_hat / H, T_k (20 x 3 x 9), Delta T_k (18)]."""
    obs = rollout.obs
    prop = np.concatenate(
        [
            rollout.robot.joint_pos,
            rollout.robot.joint_vel,
            rollout.robot.root_angvel_b,
            rollout.robot.projected_gravity_b,
        ],
        axis=-1,
    )
    np.testing.assert_allclose(obs[..., :64], prop, rtol=1e-6, atol=1e-6)
    hist = obs[..., 64 : 64 + 25 * 64].reshape(*obs.shape[:2], 25, 64)
    np.testing.assert_allclose(hist, rollout.prop_history, atol=1e-6)
    i_slot = 64 + 25 * 93
    i_hat = np.minimum(np.floor(rollout.cache.steps_since_update * 0.02 / 0.05 + 1e-6), 19)
    np.testing.assert_allclose(obs[..., i_slot], i_hat / 20.0, atol=1e-6)
    plan_pos = obs[..., i_slot + 1 : i_slot + 1 + 540].reshape(*obs.shape[:2], 20, 3, 9)[..., :3]
    np.testing.assert_allclose(plan_pos, rollout.cache.plan_bk[..., :3], atol=1e-6)
    np.testing.assert_allclose(
        obs[..., -18:], rollout.cache.plan_error.reshape(*obs.shape[:2], 18), atol=1e-6
    )


def test_history_holds_the_previous_proprioception_and_action(rollout) -> None:
    done = rollout.terminated | rollout.truncated
    prop = np.concatenate(
        [
            rollout.robot.joint_pos,
            rollout.robot.joint_vel,
            rollout.robot.root_angvel_b,
            rollout.robot.projected_gravity_b,
        ],
        axis=-1,
    )
    live = ~done[1:]
    np.testing.assert_allclose(rollout.prop_history[1:, :, -1][live], prop[:-1][live], atol=1e-6)
    np.testing.assert_allclose(
        rollout.action_history[1:, :, -1][live], rollout.last_action[1:][live], atol=1e-7
    )
    np.testing.assert_allclose(
        rollout.prop_history[1:, :, :-1][live], rollout.prop_history[:-1, :, 1:][live], atol=1e-7
    )


def test_teacher_obs_carries_the_true_frame_drift(rollout) -> None:
    # teacher obs: ... privileged [v_b (3), height (1), drift pos (3), drift rot6d (6)], a (29)
    priv = rollout.teacher_obs[..., -29 - 13 : -29]
    np.testing.assert_allclose(priv[..., 3], rollout.estimator.base_height_m, atol=1e-6)
    np.testing.assert_allclose(priv[..., 4:7], rollout.estimator.drift_pos, atol=1e-6)
    np.testing.assert_allclose(priv[..., 7:], rollout.estimator.drift_rot6d, atol=1e-6)
    assert np.abs(rollout.estimator.drift_pos).max() > 1e-3  # the base does move


def test_latency_builds_the_plan_from_the_past_reference(bank) -> None:
    from types import SimpleNamespace

    from mjx_async import geometry as geo
    from mjx_async import planner
    from mjx_async.motion.bank import bank_frame, bank_frame_at_time

    cfg = dataclasses.replace(
        student_config(), planner=dataclasses.replace(student_config().planner, latency_steps=3)
    )
    env3 = TrackingEnv(bank, cfg)
    ref_now = bank_frame(bank, 1, 50)
    robot = SimpleNamespace(
        root_pose_w=geo.se3(ref_now.root_pos_w, ref_now.root_quat_w),
        keypoint_pose_w=ref_now.keypoint_pose_w,
    )
    cache = env3.new_cache(jax.random.PRNGKey(0), jnp.int32(1), jnp.int32(50), robot)
    assert int(cache.steps_since_update) == 3
    ref_k = bank_frame(bank, 1, 47)
    future = jnp.stack(
        [bank_frame_at_time(bank, 1, 47 * 0.02 + 0.05 * i).keypoint_pose_w for i in range(20)]
    )
    robot_kp_b = geo.se3_relative(robot.root_pose_w[None], robot.keypoint_pose_w)
    expect = planner.plan_in_base_frame(future, ref_k.keypoint_pose_w, robot_kp_b)
    np.testing.assert_allclose(np.asarray(cache.plan_bk), np.asarray(expect), atol=1e-5)


def test_reference_joint_targets_track_the_keypoints_locally(env, fns, bank) -> None:
    """Actions that command the next reference joint angles keep root-relative keypoint
    errors small (checks the action -> actuator mapping and action scale)."""
    s = fns.reset_at(
        jax.random.split(jax.random.PRNGKey(7), NUM_ENVS),
        jnp.arange(NUM_ENVS),
        jnp.zeros(2, jnp.int32),
    )
    default = np.asarray(env.robot.default_joint_pos_rad)
    worst = 0.0
    for _ in range(30):
        nxt = np.asarray(bank.joint_pos[np.asarray(s.clip_idx), np.asarray(s.frame_idx) + 1])
        s = fns.step(s, jnp.asarray((nxt - default) / env.config.action_scale))
        assert not np.asarray(s.done).any()
        worst = max(worst, float(np.max(s.metrics.local_pos_err_m)))
    assert worst < 0.06
    # zero actions (default pose) are far from a reach / wave pose
    z = fns.reset_at(
        jax.random.split(jax.random.PRNGKey(7), NUM_ENVS),
        jnp.arange(NUM_ENVS),
        jnp.full(2, 40, jnp.int32),
    )
    for _ in range(10):
        z = fns.step(z, jnp.zeros((NUM_ENVS, env.action_size)))
    assert float(np.max(z.metrics.local_pos_err_m)) > 2 * worst
    assert fns.step_traces == 1


def test_dropped_updates_keep_the_stale_plan_in_the_env(bank, fns) -> None:
    """drop_prob = 1: only the reset's plan ever arrives; i_hat saturates at H - 1."""
    planner_cfg = dataclasses.replace(student_config().planner, drop_prob=1.0)
    drop_env = TrackingEnv(bank, dataclasses.replace(student_config(), planner=planner_cfg))
    step = jax.jit(jax.vmap(drop_env.step_no_reset))
    # reset states have the same structure for both envs (the planner config is not in it)
    s0 = fns.reset_at(
        jax.random.split(jax.random.PRNGKey(8), NUM_ENVS),
        jnp.arange(NUM_ENVS),
        jnp.zeros(2, jnp.int32),
    )
    s = s0
    for _ in range(60):
        s = step(s, jnp.zeros((NUM_ENVS, drop_env.action_size)))
    np.testing.assert_array_equal(s.cache.steps_since_update, [60, 60])
    np.testing.assert_array_equal(np.asarray(s.cache.plan_bk), np.asarray(s0.cache.plan_bk))
    np.testing.assert_array_equal(s.cache.steps_to_next_update, [40, 40])  # rescheduled at 50
    i_slot = 64 + 25 * 93
    np.testing.assert_allclose(s.obs[:, i_slot], 19 / 20, atol=1e-7)
