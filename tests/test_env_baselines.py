"""Sync W.SC / W.ASC baselines: the current-frame reinterpretation of a cached plan by hand,
its reward, the shared observation layout, the registry names eval expects, and one
contract test per env (which also checks the env's per-step velocity errors against
``eval.rollout.record_step``)."""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_fns import CompiledEnv

from mjx_async import geometry as geo
from mjx_async.envs.baselines import current_frame_cache, current_frame_targets_w
from mjx_async.envs.plan_cache import PlanCache, advance_cache, empty_cache
from mjx_async.envs.registry import ENVS, make_env
from mjx_async.envs.rewards import (
    SlidingWindowParams,
    planning_frame_pos_rot_error,
    track_3pt,
    track_3pt_current_frame,
    track_3pt_value,
)
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

NUM_ENVS = 2
DT, NU = 0.02, 20.0
CONSTS = SimpleNamespace(control_dt_s=DT, waypoint_rate_hz=NU)
P3 = SlidingWindowParams(w_p=40.0, w_R=40.0, sigma_p=0.05, sigma_R=0.3)


def _synthetic_cache() -> PlanCache:
    """H = 3, keypoints 0.2 m apart in y, moving +0.1 m in x per waypoint; planned at the
    world origin 7 steps ago (a stale plan)."""
    x = jnp.array([0.1, 0.2, 0.3])[:, None]
    y = jnp.array([-0.2, 0.0, 0.2])[None, :]
    pos = jnp.stack(jnp.broadcast_arrays(x, y, jnp.zeros((1, 1))), axis=-1)  # [3, 3, 3]
    return empty_cache(3).replace(
        plan_bk=geo.se3(pos, geo.quat_identity((3, 3))),
        plan_error=jnp.arange(18.0).reshape(3, 6),
        steps_since_update=jnp.int32(7),
        steps_to_next_update=jnp.int32(43),
        valid=jnp.ones((), bool),
    )


YAW90 = geo.quat_from_yaw(jnp.float32(math.pi / 2))
ROOT = geo.se3(jnp.array([1.0, 2.0, 0.8]), YAW90)  # the robot's base now: drifted, turned


def test_current_frame_cache_by_hand() -> None:
    cache = _synthetic_cache()
    view = current_frame_cache(cache, ROOT)
    np.testing.assert_array_equal(view.plan_bk, cache.plan_bk)  # the waypoints as they are
    np.testing.assert_array_equal(view.plan_error, cache.plan_error)
    assert int(view.steps_since_update) == 0  # "fresh": the index does not advance
    assert int(view.steps_to_next_update) == 43 and bool(view.valid)
    np.testing.assert_allclose(view.base_pose_w, ROOT)
    np.testing.assert_allclose(view.frame_pg_w, ROOT, atol=1e-6)  # level base: heading = base
    # waypoint 0 relative to the current base: (0.1, y) turned 90 deg -> (-y, 0.1), + root
    t0 = current_frame_targets_w(cache, ROOT, DT, NU)
    np.testing.assert_allclose(
        t0[:, :3], [[1.2, 2.1, 0.8], [1.0, 2.1, 0.8], [0.8, 2.1, 0.8]], atol=1e-6
    )
    np.testing.assert_allclose(t0[:, 3:], np.tile(YAW90, (3, 1)), atol=1e-6)
    # one step later (u = 0.4): 0.04 m further along the base's x axis (world +y)
    t1 = current_frame_targets_w(cache, ROOT, DT, NU, steps_since_update=1)
    np.testing.assert_allclose(t1[:, 1], [2.14, 2.14, 2.14], atol=1e-6)
    # the true plan: in b_tk (the world origin here) at u = 7 * 0.4 = 2.8 -> clipped to 2
    true_ref = geo.se3_compose(cache.base_pose_w[None], cache.plan_bk[2])
    np.testing.assert_allclose(true_ref[:, :3], [[0.3, -0.2, 0], [0.3, 0, 0], [0.3, 0.2, 0]])


def test_current_frame_reward_by_hand() -> None:
    cache = advance_cache(_synthetic_cache())  # the tracked cache of the step
    before = SimpleNamespace(robot=SimpleNamespace(root_pose_w=ROOT))
    on_target = current_frame_targets_w(_synthetic_cache(), ROOT, DT, NU, steps_since_update=1)
    after = SimpleNamespace(cache=cache, robot=SimpleNamespace(keypoint_pose_w=on_target))
    r = track_3pt_current_frame(CONSTS, before, after, P3)
    np.testing.assert_allclose(r, DT * 80.0, rtol=1e-5)
    # 0.1 m off in world x on every keypoint: e_p = 0.01
    shifted = on_target.at[:, 0].add(0.1)
    after2 = SimpleNamespace(cache=cache, robot=SimpleNamespace(keypoint_pose_w=shifted))
    r2 = track_3pt_current_frame(CONSTS, before, after2, P3)
    np.testing.assert_allclose(r2, DT * 40.0 * (math.exp(-0.2) + 1.0), rtol=1e-5)
    # the true (planning-frame) reward of the same robot is much lower: it has drifted
    assert float(track_3pt(CONSTS, before, after, P3)) < 0.5 * float(r)


def test_under_a_synchronous_planner_the_reinterpretation_is_the_plan_itself() -> None:
    """A fresh plan built at the previous step's base: W.ASC's reward is W.SC's."""
    key = jax.random.PRNGKey(0)
    k1, k2, k3 = jax.random.split(key, 3)
    plan = geo.se3(
        0.3 * jax.random.normal(k1, (4, 3, 3)),
        geo.quat_normalize(jax.random.normal(k2, (4, 3, 4))),
    )
    fresh = empty_cache(4).replace(plan_bk=plan, base_pose_w=ROOT, valid=jnp.ones((), bool))
    robot_kp = geo.se3(
        jnp.array([1.0, 2.0, 1.0]) + 0.2 * jax.random.normal(k3, (3, 3)), plan[1, :, 3:]
    )
    tracked = advance_cache(fresh)
    before = SimpleNamespace(robot=SimpleNamespace(root_pose_w=ROOT))
    after = SimpleNamespace(cache=tracked, robot=SimpleNamespace(keypoint_pose_w=robot_kp))
    np.testing.assert_allclose(
        track_3pt_current_frame(CONSTS, before, after, P3),
        track_3pt_value(tracked, robot_kp, DT, NU, P3),
        rtol=1e-6,
    )


def test_registry_has_the_env_names_eval_expects() -> None:
    from mjx_async.eval.suites import SUITES

    wanted = {row.env for suite in SUITES.values() for row in suite.rows}
    assert wanted <= set(ENVS)
    for name in ("sync_wsc", "sync_wasc", "async_ca", "async3pt_no_time_index", "decoupled"):
        assert name in ENVS


# --------------------------------------------------------------------------- envs


@pytest.fixture(scope="module")
def bank() -> MotionBank:
    return MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])


@pytest.fixture(scope="module")
def wsc(bank):
    return make_env("sync_wsc", bank)


@pytest.fixture(scope="module")
def wasc(bank):
    return make_env("sync_wasc", bank)


def test_sync_envs_share_one_observation_layout(wsc, wasc, bank) -> None:
    assert wsc.obs_terms == wasc.obs_terms == ("proprio", "history", "task_plan", "task_error")
    assert wsc.observation_size == wasc.observation_size
    assert wsc.observation_size == make_env("async3pt", bank).observation_size - 1
    assert wsc.config.planner.synchronous and not wasc.config.planner.synchronous
    assert wasc.config.planner.update_rate_hz == 1.0
    assert wsc.config.planner.horizon == wasc.config.planner.horizon == 20
    assert wsc.config.planner.tau_s == wasc.config.planner.tau_s == 0.05
    assert "track_3pt" in wsc.reward_names
    assert "track_3pt_current_frame" in wasc.reward_names
    assert wsc.guidance_source is None and wasc.guidance_source is None


def _rollout(env, fns: CompiledEnv, steps: int = 20):
    s = fns.reset_at(
        jax.random.split(jax.random.PRNGKey(0), NUM_ENVS),
        jnp.arange(NUM_ENVS, dtype=jnp.int32),
        jnp.array([0, 13], jnp.int32),
    )
    key = jax.random.PRNGKey(1)
    states = [s]
    for _ in range(steps):
        key, k = jax.random.split(key)
        a = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
        s = fns.step(s, a)
        states.append(s)
    assert fns.step_traces == 1
    for st in states:
        assert st.obs.shape == (NUM_ENVS, env.observation_size)
        for leaf in jax.tree.leaves((st.obs, st.reward, st.reward_terms, st.metrics)):
            assert np.isfinite(np.asarray(leaf, np.float64)).all()
    return states


def _live_pairs(states):
    """(before, after) pairs of steps that did not end (no auto-reset in between)."""
    for before, after in itertools.pairwise(states):
        if not np.asarray(after.done).any():
            yield before, after


def test_sync_wsc_env_contract(wsc) -> None:
    """jit, shapes, finite, compile once; the plan is rebuilt every step in the current base
    (its waypoint 0 is the robot's own keypoints in b_t)."""
    states = _rollout(wsc, CompiledEnv(wsc))
    for st in states:
        np.testing.assert_array_equal(st.cache.steps_since_update, 0)
        kp_b = geo.se3_relative(st.robot.root_pose_w[:, None], st.robot.keypoint_pose_w)
        np.testing.assert_allclose(st.cache.plan_bk[:, 0, :, :3], kp_b[..., :3], atol=1e-5)
        np.testing.assert_allclose(st.cache.base_pose_w, st.robot.root_pose_w, atol=1e-6)


def test_sync_wasc_env_contract(wasc) -> None:
    """jit, shapes, finite, compile once; the cached plan is re-fed unchanged; metrics are
    the true planning-frame ones; the reward is the current-frame reading; the env's
    velocity errors equal eval's finite differences."""
    from mjx_async.eval.rollout import record_step

    states = _rollout(wasc, CompiledEnv(wasc))
    plan_slot = 64 + 25 * 93
    for st in states:
        np.testing.assert_array_equal(st.cache.steps_since_update, st.step_count % 50)
        obs_plan = st.obs[:, plan_slot : plan_slot + 540].reshape(NUM_ENVS, 20, 3, 9)
        np.testing.assert_allclose(obs_plan[..., :3], st.cache.plan_bk[..., :3], atol=1e-6)
    np.testing.assert_array_equal(states[-1].cache.plan_bk, states[0].cache.plan_bk)
    pairs = list(_live_pairs(states))
    assert len(pairs) >= 10
    params = wasc.config.reward.terms[0].typed_params()
    vm_err = jax.vmap(lambda c, kp: planning_frame_pos_rot_error(c, kp, DT, 0.05))
    vm_rew = jax.vmap(lambda b, a: track_3pt_current_frame(wasc.consts, b, a, params))
    for before, after in pairs:
        tracked = advance_cache(before.cache)
        pos, rot = vm_err(tracked, after.robot.keypoint_pose_w)
        np.testing.assert_allclose(after.metrics.planning_pos_err_m, pos, atol=1e-6)
        np.testing.assert_allclose(after.metrics.planning_rot_err_rad, rot, atol=1e-6)
        np.testing.assert_allclose(
            after.reward_terms["track_3pt_current_frame"], vm_rew(before, after), rtol=1e-5
        )
        rec = record_step(wasc, before, after, record_plans=False)
        m = after.metrics
        for env_field, eval_key in (
            ("planning_linvel_err", "vel.planning_lin_err"),
            ("planning_angvel_err", "vel.planning_ang_err"),
            ("local_linvel_err", "vel.local_lin_err"),
            ("local_angvel_err", "vel.local_ang_err"),
        ):
            np.testing.assert_allclose(
                getattr(m, env_field), rec[eval_key], rtol=1e-4, atol=1e-5, err_msg=env_field
            )
    # the drift grows within the interval while the observed plan stays put
    drift = np.linalg.norm(states[-1].estimator.drift_pos, axis=-1)
    assert (drift > 1e-3).all()
    np.testing.assert_array_equal(states[0].metrics.planning_linvel_err, 0.0)  # reset state
