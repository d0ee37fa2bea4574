"""The brax ``Env`` wrapper: reset/step through it, and a short brax PPO run on CPU."""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest

from mjx_async.envs import TrackingEnv, student_config
from mjx_async.envs.brax_env import (
    BraxTrackingEnv,
    device_put_replicated,
    wrap_for_brax_training,
)
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

NUM_ENVS = 4
EPISODE = 8


@pytest.fixture(scope="module")
def brax_env() -> BraxTrackingEnv:
    bank = MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])
    # starts leave more than EPISODE frames, so each episode ends by the time limit or a fall
    cfg = dataclasses.replace(
        student_config(), max_episode_steps=EPISODE, min_steps_left=EPISODE + 2
    )
    return BraxTrackingEnv(TrackingEnv(bank, cfg))


@pytest.fixture(scope="module")
def wrapped(brax_env):
    env = wrap_for_brax_training(brax_env, episode_length=EPISODE, action_repeat=1)
    return env, jax.jit(env.reset), jax.jit(env.step)


def test_sizes(brax_env) -> None:
    assert brax_env.action_size == 29
    assert brax_env.observation_size == brax_env.env.observation_size


def test_reset_and_step_keep_truncation_distinct(brax_env, wrapped) -> None:
    _, reset, step = wrapped
    state = reset(jax.random.split(jax.random.PRNGKey(0), NUM_ENVS))
    assert state.obs.shape == (NUM_ENVS, brax_env.observation_size)
    assert set(state.info) >= {"truncation", "steps", "episode_done", "episode_metrics"}
    truncs, terms = [], []
    for _ in range(EPISODE):
        state = step(state, np.zeros((NUM_ENVS, 29), np.float32))
        truncs.append(np.asarray(state.info["truncation"]))
        terms.append(np.asarray(state.info["terminated"]))
        inner = state.pipeline_state
        np.testing.assert_array_equal(state.info["truncation"], inner.truncated)
        np.testing.assert_array_equal(state.done, inner.terminated | inner.truncated)
        assert not (truncs[-1] * terms[-1]).any()
        assert np.isfinite(np.asarray(state.reward)).all()
    # an env that never failed is truncated by the time limit exactly at step EPISODE
    never_failed = ~np.stack(terms).any(axis=0).astype(bool)
    np.testing.assert_array_equal(truncs[-1][never_failed], 1.0)
    assert not np.stack(truncs[:-1])[:, never_failed].any()
    length = np.asarray(state.info["episode_metrics"]["length"])
    np.testing.assert_array_equal(length[never_failed], EPISODE)


def test_bad_wrapper_arguments() -> None:
    with pytest.raises(ConfigError, match="action_repeat"):
        wrap_for_brax_training(None, action_repeat=2)  # type: ignore[arg-type]


@pytest.mark.slow
def test_brax_ppo_runs_a_few_iterations(brax_env, monkeypatch) -> None:
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    # brax 0.14.2 still calls jax.device_put_replicated, which the installed JAX removed
    monkeypatch.setattr(jax, "device_put_replicated", device_put_replicated, raising=False)

    network = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=(8,),
        value_hidden_layer_sizes=(8,),
    )
    _, params, metrics = ppo.train(
        environment=brax_env,
        wrap_env_fn=wrap_for_brax_training,
        num_timesteps=2 * NUM_ENVS * 4,
        episode_length=EPISODE,
        action_repeat=1,
        num_envs=NUM_ENVS,
        batch_size=NUM_ENVS,
        num_minibatches=1,
        unroll_length=4,
        num_updates_per_batch=1,
        num_evals=1,
        run_evals=False,
        network_factory=network,
        seed=0,
    )
    assert params is not None
    leaves = jax.tree.leaves(params)
    assert leaves and all(np.isfinite(np.asarray(x)).all() for x in leaves)
    for k, v in metrics.items():
        if isinstance(v, int | float | np.ndarray):
            assert np.isfinite(v).all(), k
