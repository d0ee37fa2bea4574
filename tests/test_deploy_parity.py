"""The runner's observation and the planner simulator's plans equal the MJX env's.

The env (``make_env('async3pt')``, C MuJoCo physics so that it compiles quickly) runs the
committed student; the runner is stepped on the env's own states and given the env's
plans, and its observation must equal ``state.obs`` to float32 precision at every step.
The planner simulator's plan for the env's robot state must equal the env's cache.
The paced case: an env with a pace (``EnvConfig.pace``) at ``with_fixed_pace(0.7)``
against the runner at pace 0.7 (the plans' ``index_rate``, or ``RunnerConfig.pace``), and
the paced planner simulator's plan (``make_plan_at_time``) against the paced env's cache.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from deploy_helpers import STUDENT, ManualSource

from mjx_async import geometry as geo
from mjx_async.deploy import geometry as dg
from mjx_async.deploy.messages import Plan, RobotState
from mjx_async.deploy.observation import time_index
from mjx_async.deploy.planner_sim import (
    ClipReference,
    initial_state,
    make_plan,
    make_plan_at_time,
)
from mjx_async.deploy.policy import load_checked_policy
from mjx_async.deploy.robots import RobotInterface
from mjx_async.deploy.runner import Runner, RunnerConfig
from mjx_async.deploy.safety import SafetyConfig
from mjx_async.envs.config import PaceConfig, PlannerConfig, student_config
from mjx_async.envs.physics import physics_preset
from mjx_async.envs.registry import make_env
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

LATENCY = 2
PERIOD_STEPS = 10
STEPS = 45
PACE = 0.7
#: Index of the time index entry in the student observation (proprio 64, history 2325).
TIME_INDEX = 64 + 2325


def _rollout(pace: float | None):
    """The env (at ``with_fixed_pace(pace)`` in an env with a pace, or the unpaced one)
    running the committed student for ``STEPS`` steps: ``(clip, env, policy, spec, host
    states)``."""
    clip = generate_clip("wave", 0, 2.0)
    bank = MotionBank.from_clips([clip])
    physics = dataclasses.replace(physics_preset("faithful"), simulator="c_mujoco")
    cfg = dataclasses.replace(
        student_config(),
        physics=physics,
        planner=PlannerConfig(update_rate_hz=1.0 / (PERIOD_STEPS * 0.02), latency_steps=LATENCY),
    )
    if pace is not None:
        cfg = dataclasses.replace(cfg, pace=PaceConfig(low=0.5, high=1.5))
    env = make_env("async3pt", bank, cfg)
    if pace is not None:
        env = env.with_fixed_pace(pace)
    reset_at = jax.jit(env.reset_at)
    step = jax.jit(env.step_no_reset)
    policy, spec = load_checked_policy(STUDENT, env.robot.joint_names)
    state = reset_at(jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(0))
    states = [state]
    for _ in range(STEPS):
        a = np.clip(policy.action(np.asarray(state.obs)), -10.0, 10.0)
        state = step(state, jnp.asarray(a))
        states.append(state)
    host = [jax.tree.map(np.asarray, s) for s in states]
    return clip, env, policy, spec, host


@pytest.fixture(scope="module")
def setup():
    return _rollout(None)


@pytest.fixture(scope="module")
def paced():
    return _rollout(PACE)


def _robot_state(env, s, t: float) -> RobotState:
    qpos = np.asarray(s.data.qpos, np.float64)
    qvel = np.asarray(s.data.qvel, np.float64)
    return RobotState(
        time_s=t,
        joint_pos_rad=qpos[env.robot.joint_qpos_adr],
        joint_vel_radps=qvel[env.robot.joint_dof_adr],
        base_quat_w=qpos[3:7],
        base_angvel_b_radps=qvel[3:6],
        joint_torque_nm=np.zeros(29),
        base_pos_w=qpos[:3],
    )


class EnvMirror(RobotInterface):
    """The env's state as the robot (commands are ignored: the env steps itself)."""

    def __init__(self, names) -> None:
        self.joint_names = names
        self.state: RobotState | None = None

    def read_state(self) -> RobotState:
        assert self.state is not None
        return self.state

    def send(self, cmd) -> None:
        assert np.all(np.isfinite(cmd.q_target_rad))


def _updates(host) -> list[int]:
    ssu = [int(s.cache.steps_since_update) for s in host]
    return [0] + [j for j in range(1, len(ssu)) if ssu[j] <= ssu[j - 1]]


def _check_runner(env, policy, spec, host, *, index_rate: float, runner_pace: float | None):
    """Step the runner on the env's states and plans (each plan sent with ``index_rate =
    index_rate``); its observation must equal the env's, the time index exactly."""
    updates = _updates(host)
    assert len(updates) >= 4  # several plan updates inside the window
    robot = EnvMirror(env.robot.joint_names)
    source = ManualSource()
    cfg = RunnerConfig(
        duration_s=None, safety=SafetyConfig(ramp_s=0.0, plan_timeout_s=10.0), pace=runner_pace
    )
    runner = Runner(
        policy, spec, robot, source, cfg,
        env.robot.joint_range_rad, env.robot.torque_limit_nm, record_obs=True,
    )  # fmt: skip
    source.start(runner.clock)
    dt = 0.02
    try:
        for j, s in enumerate(host):
            t = j * dt
            robot.state = _robot_state(env, s, t)
            if j in updates:
                n = int(s.cache.steps_since_update)
                source.send(
                    Plan(
                        t_k_s=t - n * dt,
                        plan_bk=np.asarray(s.cache.plan_bk, np.float64),
                        plan_error=np.asarray(s.cache.plan_error, np.float64),
                        frame_time_s=t,
                        seq=j,
                        index_rate=index_rate,
                    )
                )
            runner.step(j, t)
            obs = runner.result.records.obs[-1]
            assert obs is not None, f"no policy step at {j}"
            want = np.asarray(s.obs)
            np.testing.assert_allclose(obs, want, rtol=0, atol=2e-5, err_msg=f"step {j}")
            # the time index segment exactly
            assert obs[TIME_INDEX] == want[TIME_INDEX], f"time index at step {j}"
    finally:
        runner.clock.stop()
    assert runner.result.accepted == len(updates)
    assert not runner.result.rejected


def test_runner_observation_equals_env(setup) -> None:
    _, env, policy, spec, host = setup
    _check_runner(env, policy, spec, host, index_rate=1.0, runner_pace=None)


@pytest.mark.parametrize("how", ["plan_index_rate", "runner_override"])
def test_runner_observation_equals_paced_env(paced, how: str) -> None:
    """At pace 0.7: the runner follows the index rate its plans carry (what the paced
    planner simulator sends), or ``RunnerConfig.pace`` overrides plans that carry none."""
    _, env, policy, spec, host = paced
    rate = host[0].cache.index_rate
    assert rate is not None and float(rate) == np.float32(PACE)
    # the paced index differs from the unpaced one inside the window (the test can tell)
    ssu = [int(s.cache.steps_since_update) for s in host]
    args = (0.02, spec.tau_s, spec.horizon)
    assert any(time_index(n, *args, PACE) != time_index(n, *args) for n in ssu)
    if how == "plan_index_rate":
        _check_runner(env, policy, spec, host, index_rate=float(rate), runner_pace=None)
    else:
        _check_runner(env, policy, spec, host, index_rate=1.0, runner_pace=PACE)


def test_planner_simulator_plans_equal_env_cache(setup) -> None:
    clip, env, _, spec, host = setup
    ref = ClipReference(clip, env.robot)
    from mjx_async.deploy.kinematics import KeypointKinematics

    kin = KeypointKinematics(env.robot)
    for j in _updates(host)[1:]:
        s = host[j]
        q = np.asarray(s.data.qpos, np.float64)[env.robot.joint_qpos_adr]
        plan = make_plan(
            ref, j - LATENCY, kin.keypoints_b(q), horizon=spec.horizon, tau_s=spec.tau_s,
            t_k_s=(j - LATENCY) * 0.02,
        )  # fmt: skip
        np.testing.assert_allclose(plan.plan_bk, np.asarray(s.cache.plan_bk), atol=2e-4)
        np.testing.assert_allclose(plan.plan_error, np.asarray(s.cache.plan_error), atol=2e-4)


def test_paced_planner_simulator_plans_equal_paced_env_cache(paced) -> None:
    """The paced env's plan at update step ``j`` is made at clip time ``PACE (j -
    latency) dt`` (the env starts at frame 0): ``make_plan_at_time`` of the same robot
    state equals its cache, between frames included, and carries the pace."""
    clip, env, _, spec, host = paced
    ref = ClipReference(clip, env.robot)
    from mjx_async.deploy.kinematics import KeypointKinematics

    kin = KeypointKinematics(env.robot)
    off_frame = 0
    for j in _updates(host):
        s = host[j]
        q = np.asarray(s.data.qpos, np.float64)[env.robot.joint_qpos_adr]
        c_k = max(PACE * (j - LATENCY) * 0.02, 0.0)
        off_frame += abs(c_k * 50.0 - round(c_k * 50.0)) > 1e-3
        plan = make_plan_at_time(
            ref, c_k, kin.keypoints_b(q), horizon=spec.horizon, tau_s=spec.tau_s,
            t_k_s=(j - LATENCY) * 0.02, index_rate=PACE,
        )  # fmt: skip
        np.testing.assert_allclose(plan.plan_bk, np.asarray(s.cache.plan_bk), atol=2e-4)
        np.testing.assert_allclose(plan.plan_error, np.asarray(s.cache.plan_error), atol=2e-4)
        assert np.float32(plan.index_rate) == s.cache.index_rate
    assert off_frame >= 2  # planning times between frames were compared


def test_initial_state_equals_env_reset(setup) -> None:
    clip, env, _, _, host = setup
    qpos, qvel = initial_state(ClipReference(clip, env.robot), 0)
    np.testing.assert_allclose(qpos, np.asarray(host[0].data.qpos), atol=1e-5)
    np.testing.assert_allclose(qvel, np.asarray(host[0].data.qvel), atol=1e-3)


def test_numpy_geometry_equals_jax() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    T = np.concatenate([rng.normal(size=(50, 3)), q], -1)
    T[:5, 3:] = [1.0, 1e-6, 0.0, 0.0]  # tiny angles
    np.testing.assert_allclose(dg.se3_log(T), np.asarray(geo.se3_log(jnp.asarray(T))), atol=1e-5)
    np.testing.assert_allclose(
        dg.rot6d_from_quat(q), np.asarray(geo.rot6d_from_quat(jnp.asarray(q))), atol=1e-6
    )
    np.testing.assert_allclose(
        dg.projected_gravity(q), np.asarray(geo.projected_gravity(jnp.asarray(q))), atol=1e-6
    )
