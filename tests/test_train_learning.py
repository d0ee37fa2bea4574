"""End-to-end learning on the point-mass toy task: PPO must beat a random policy by far.

Measured on 2 CPU cores (seed 0, this config): the untrained policy (mean ~ 0, std 1:
random Gaussian actions) scores a mean episode return of about 2 (out of at most 50); after
40 iterations the deterministic policy scores about 43-44, and the last training rollout
about 41-42 (the same at seeds 0-5). The threshold 25 sits in between with a wide margin on
both sides; a sign error in the policy loss, a GAE bug or a dead optimiser stays below it.
"""

from __future__ import annotations

import functools

import jax
import pytest

from mjx_async.train import ppo
from mjx_async.train.toy import PointMass, point_mass_ppo_config

THRESHOLD = 25.0
RANDOM_CEILING = 10.0

CFG = point_mass_ppo_config()


@functools.cache
def _evaluator(deterministic: bool):
    env = PointMass()
    return jax.jit(
        lambda params, normalizer, key: ppo.evaluate(
            CFG, env, params, normalizer, key, 128, 100, deterministic=deterministic
        )
    )


@pytest.mark.slow
def test_ppo_learns_point_mass() -> None:
    env = PointMass()
    key = jax.random.PRNGKey(0)
    eval_key = jax.random.PRNGKey(1)

    untrained = ppo.init(CFG, env, key)
    random_stats = _evaluator(False)(untrained.params, untrained.normalizer, eval_key)
    random_return = float(random_stats.episode_return)
    assert int(random_stats.episodes) > 0
    assert random_return < RANDOM_CEILING, f"random policy already scores {random_return:.2f}"

    state, metrics = jax.jit(ppo.make_train(CFG, env))(key)
    trained = _evaluator(True)(state.params, state.normalizer, eval_key)
    trained_return = float(trained.episode_return)
    last_rollout = float(metrics.rollout.episode_return[-1])
    first_rollout = float(metrics.rollout.episode_return[0])
    print(
        f"random {random_return:.2f}, first rollout {first_rollout:.2f}, "
        f"last rollout {last_rollout:.2f}, trained (deterministic) {trained_return:.2f}, "
        f"threshold {THRESHOLD}"
    )
    assert int(trained.episodes) > 0
    assert trained_return > THRESHOLD, f"trained return {trained_return:.2f} <= {THRESHOLD}"
    assert last_rollout > THRESHOLD, f"last training rollout {last_rollout:.2f} <= {THRESHOLD}"
