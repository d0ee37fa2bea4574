"""The reference's pace (``EnvConfig.pace``): the clip clock, the plans it samples and the
time index all progress at the episode's pace; off, the env is the unpaced one."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async import planner
from mjx_async.envs import TrackingEnv, student_config
from mjx_async.envs.config import EnvConfig, PaceConfig
from mjx_async.envs.observations import OBS_TERMS
from mjx_async.envs.plan_cache import plan_steps
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank, bank_frame_at_time
from mjx_async.motion.procedural import generate_clip

DT = 0.02


@pytest.fixture(scope="module")
def bank() -> MotionBank:
    return MotionBank.from_clips([generate_clip("walk_straight", 0, 3.0)])


def paced_config(low: float = 0.5, high: float = 1.5, prob: float = 1.0) -> EnvConfig:
    return dataclasses.replace(student_config(), pace=PaceConfig(low=low, high=high, prob=prob))


@pytest.fixture(scope="module")
def paced_env(bank) -> TrackingEnv:
    return TrackingEnv(bank, paced_config())


def run_steps(env: TrackingEnv, n: int, frame: int = 10):
    """``n`` zero-action steps from frame ``frame`` of clip 0: the states, stacked."""
    reset = jax.jit(env.reset_at)
    step = jax.jit(env.step_no_reset)
    state = reset(jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(frame))
    out = [state]
    zero = jnp.zeros((env.action_size,), jnp.float32)
    for _ in range(n):
        state = step(state, zero)
        out.append(state)
    return out


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"low": 0.1}, "low"),
        ({"high": 2.5}, "high"),
        ({"prob": 1.5}, "prob"),
        ({"low": 1.2, "high": 0.8}, "low"),
    ],
)
def test_bad_pace_config_is_refused_naming_the_field(kwargs, field) -> None:
    with pytest.raises(ConfigError, match=f"PaceConfig.{field}"):
        PaceConfig(**kwargs)


def test_default_pace_is_off_and_the_state_has_no_pace(bank) -> None:
    assert not PaceConfig().enabled
    assert not PaceConfig(low=0.5, high=1.5, prob=0.0).enabled
    assert PaceConfig(low=0.5, high=1.5, prob=0.5).enabled
    env = TrackingEnv(bank, student_config())
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert state.pace is None and state.cache.index_rate is None
    with pytest.raises(ConfigError, match="has no pace"):
        env.with_fixed_pace(0.5)


def test_a_fixed_pace_of_one_is_the_unpaced_env(bank) -> None:
    """Without jitter, drops or randomization no key changes a rollout, so pace 1 must give
    the unpaced env's observations and rewards."""
    plain = run_steps(TrackingEnv(bank, student_config()), 60)
    paced = run_steps(TrackingEnv(bank, paced_config()).with_fixed_pace(1.0), 60)
    for a, b in zip(plain, paced, strict=True):
        np.testing.assert_allclose(np.asarray(b.obs), np.asarray(a.obs), atol=2e-5)
        np.testing.assert_allclose(float(b.reward), float(a.reward), atol=1e-5)
        assert int(b.frame_idx) == int(a.frame_idx)


@pytest.mark.parametrize("pace", [0.5, 1.5])
def test_the_clip_clock_and_the_reference_run_at_the_pace(bank, paced_env, pace) -> None:
    states = run_steps(paced_env.with_fixed_pace(pace), 30, frame=10)
    for n, s in enumerate(states):
        t = 10 * DT + pace * n * DT
        np.testing.assert_allclose(float(s.pace.clip_time_s), t, atol=1e-5)
        assert int(s.frame_idx) == int(np.floor(t / DT + 1e-4))
        want = bank_frame_at_time(bank, 0, t)
        np.testing.assert_allclose(np.asarray(s.ref.root_pos_w), want.root_pos_w, atol=1e-5)
        np.testing.assert_allclose(
            np.asarray(s.ref.joint_vel), pace * np.asarray(want.joint_vel), atol=1e-4
        )


def test_the_time_index_progresses_at_the_pace(paced_env) -> None:
    """``i_hat = floor(s n dt / tau)``: at pace 0.5 after 10 steps (0.2 s) the index is 2,
    at 1.5 it is 6 (tau = 0.05 s); the observation holds ``i_hat / H``."""
    p = paced_env.config.planner
    for pace, n, want in ((0.5, 10, 2), (1.5, 10, 6), (1.5, 40, p.horizon - 1)):
        s = run_steps(paced_env.with_fixed_pace(pace), n)[-1]
        assert int(s.cache.steps_since_update) == n
        assert float(plan_steps(s.cache)) == pytest.approx(pace * n)
        i_hat = int(planner.time_index(plan_steps(s.cache), DT, p.tau_s, p.horizon))
        assert i_hat == want
        ti = paced_env.obs_terms.index("time_index")
        offset = sum(OBS_TERMS[name].size(paced_env) for name in paced_env.obs_terms[:ti])
        assert float(s.obs[offset]) == pytest.approx(want / p.horizon)


def test_a_plan_is_sampled_from_the_clip_clock(bank, paced_env) -> None:
    """A plan made at clip time ``c`` holds the reference at ``c + i tau`` (clip time),
    composed with the robot's keypoints (eqs. 1-2), whatever the pace."""
    from mjx_async.envs.state import PaceState

    c = 0.73
    ref_now = bank_frame_at_time(bank, 0, c)
    robot = SimpleNamespace(
        root_pose_w=geo.se3(ref_now.root_pos_w, ref_now.root_quat_w),
        keypoint_pose_w=ref_now.keypoint_pose_w,
    )
    pace = PaceState(pace=jnp.float32(1.5), clip_time_s=jnp.float32(c))
    cache = paced_env.new_cache(jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(36), robot, pace)
    assert float(cache.index_rate) == pytest.approx(1.5)
    future = jnp.stack(
        [bank_frame_at_time(bank, 0, c + 0.05 * i).keypoint_pose_w for i in range(20)]
    )
    robot_kp_b = geo.se3_relative(robot.root_pose_w[None], robot.keypoint_pose_w)
    expect = planner.plan_in_base_frame(future, ref_now.keypoint_pose_w, robot_kp_b)
    np.testing.assert_allclose(np.asarray(cache.plan_bk), np.asarray(expect), atol=1e-5)


def test_the_sliding_window_target_follows_the_paced_index(paced_env) -> None:
    """The reward's interpolated plan point is at ``u = s n dt / tau``: at pace 0.5 after 20
    steps it is waypoint 4, the plan point at pace 1 after 10 steps."""
    from mjx_async.envs.plan_cache import cached_reference

    p = paced_env.config.planner
    s = run_steps(paced_env.with_fixed_pace(0.5), 20)[-1]
    got = cached_reference(s.cache, DT, p.waypoint_rate_hz)
    np.testing.assert_allclose(np.asarray(got), np.asarray(s.cache.plan_bk[4]), atol=1e-5)


def test_episodes_draw_their_pace_in_range(bank) -> None:
    env = TrackingEnv(bank, paced_config(0.6, 1.4, prob=0.5))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), 256))
    paces = np.asarray(states.pace.pace)
    assert paces.min() >= 0.6 - 1e-6 and paces.max() <= 1.4 + 1e-6
    ones = np.isclose(paces, 1.0)
    assert 0.35 < ones.mean() < 0.65  # prob 0.5 of drawing, else 1
    assert np.ptp(paces[~ones]) > 0.5
    np.testing.assert_allclose(np.asarray(states.cache.index_rate), paces)


def test_a_pace_that_outruns_the_planner_is_named() -> None:
    """H tau = 20 x 0.05 = 1 s of clip per plan: at pace 1.5 it lasts 0.67 s of wall time,
    shorter than the 1 s between plans at 1 Hz (the student default), not than 0.5 s at
    2 Hz; a 1.5 pace needs plans at >= 1.5 Hz."""
    from mjx_async.envs.config import PlannerConfig, pace_outruns_plans

    cfg = paced_config(high=1.5)
    assert cfg.planner.update_rate_hz == 1.0
    msg = pace_outruns_plans(cfg)
    assert msg is not None
    assert "pace.high=1.5" in msg and "0.67 s" in msg and "update_rate_hz >= 1.5" in msg
    at_2hz = dataclasses.replace(cfg, planner=PlannerConfig(update_rate_hz=2.0))
    assert pace_outruns_plans(at_2hz) is None
    assert pace_outruns_plans(paced_config(high=1.0)) is None  # 1 s of plan every 1 s
    assert pace_outruns_plans(student_config()) is None  # no pace
    sync = dataclasses.replace(cfg, planner=PlannerConfig(synchronous=True))
    assert pace_outruns_plans(sync) is None


def test_training_warns_when_the_pace_outruns_the_planner(tmp_path) -> None:
    from mjx_async.cli import _build_env
    from mjx_async.motion.clip import save_clip

    save_clip(generate_clip("walk_straight", 0, 3.0), tmp_path / "walk.npz")
    with pytest.warns(UserWarning, match="outruns the planner"):
        _build_env("async3pt", paced_config(high=1.5), tmp_path)
