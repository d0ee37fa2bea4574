"""C MuJoCo as the env's simulator (sim-to-sim evaluation): host substeps, JAX env logic."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from env_fns import CompiledEnv

from mjx_async.envs import TrackingEnv, student_config
from mjx_async.envs.config import DomainRandConfig
from mjx_async.envs.physics import physics_preset
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

FAITHFUL_C = dataclasses.replace(physics_preset("faithful"), simulator="c_mujoco")


@pytest.fixture(scope="module")
def env() -> TrackingEnv:
    bank = MotionBank.from_clips([generate_clip("wave", 0, 2.0)])
    return TrackingEnv(bank, dataclasses.replace(student_config(), physics=FAITHFUL_C))


@pytest.fixture(scope="module")
def fns(env) -> CompiledEnv:
    return CompiledEnv(env)


def _actions(seed: int, steps: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, (steps, n, 29)).astype(np.float32)


def test_steps_match_a_plain_c_mujoco_loop(env, fns) -> None:
    """Three env steps of 2 envs == the same PD targets stepped by hand in C MuJoCo."""
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    state = fns.reset_at(keys, jnp.zeros(2, jnp.int32), jnp.array([3, 20], jnp.int32))
    model = env.robot.model
    datas = [mujoco.MjData(model) for _ in range(2)]
    for i, d in enumerate(datas):
        d.qpos[:] = np.asarray(state.data.qpos[i], np.float64)
        d.qvel[:] = np.asarray(state.data.qvel[i], np.float64)
    acts = _actions(1, 3, 2)
    for a in acts:
        state = fns.step_no_reset(state, jnp.asarray(a))
        for i, d in enumerate(datas):
            d.ctrl[env.robot.actuator_ids] = env.robot.default_joint_pos_rad + 0.25 * a[i]
            for _ in range(env.substeps):
                mujoco.mj_step(model, d)
            # float32 round trips of qpos / qvel between the calls: agree to ~1e-5
            np.testing.assert_allclose(np.asarray(state.data.qpos[i]), d.qpos, atol=1e-4)
            d.qpos[:] = np.asarray(state.data.qpos[i], np.float64)
            d.qvel[:] = np.asarray(state.data.qvel[i], np.float64)
    # The derived quantities the env reads were recomputed from the new state.
    site = np.asarray(state.robot.keypoint_pose_w[0, 0, :3])
    mujoco.mj_forward(model, datas[0])
    np.testing.assert_allclose(site, datas[0].site_xpos[env.robot.keypoint_site_ids[0]], atol=1e-4)
    assert np.all(np.isfinite(np.asarray(state.obs)))
    assert float(state.data.time[0]) == pytest.approx(3 * env.substeps * env.robot.physics_dt_s)


def test_auto_reset_rollout_is_finite_and_compiles_once(env, fns) -> None:
    state = fns.reset(jax.random.split(jax.random.PRNGKey(1), 2))
    before = fns.step_traces
    for a in _actions(2, 30, 2):
        state = fns.step(state, jnp.asarray(a))
    assert fns.step_traces - before <= 1
    assert np.all(np.isfinite(np.asarray(state.obs)))


def test_bad_simulator_and_randomization_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"PhysicsConfig\.simulator"):
        dataclasses.replace(FAITHFUL_C, simulator="bullet")
    bank = MotionBank.from_clips([generate_clip("wave", 0, 1.0)])
    cfg = dataclasses.replace(
        student_config(), physics=FAITHFUL_C, domain_rand=DomainRandConfig(enabled=True)
    )
    with pytest.raises(ConfigError, match="domain randomization"):
        TrackingEnv(bank, cfg)
