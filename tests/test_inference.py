"""``train.inference.make_inference_fn``: the one builder of a trained policy's action."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.train import networks as nets
from mjx_async.train.inference import make_inference_fn
from mjx_async.train.normalizer import normalize, normalizer_init, normalizer_update


def test_ppo_policy_is_the_mean_on_the_normalised_observation() -> None:
    cfg = nets.PolicyConfig(obs_size=5, action_size=3, hidden=(8,), activation="elu")
    params = nets.policy_init(jax.random.PRNGKey(1), cfg)
    obs = jax.random.normal(jax.random.PRNGKey(2), (4, 5)) * 3.0 + 1.0
    norm = normalizer_update(normalizer_init(5), obs)

    act = make_inference_fn(cfg, params, norm, normalize_obs=True, obs_clip=2.0)
    want = nets.policy_apply(cfg, params, normalize(norm, obs, clip=2.0))[0]
    np.testing.assert_array_equal(np.asarray(act(obs)), np.asarray(want))

    raw = make_inference_fn(cfg, params, norm, normalize_obs=False, obs_clip=2.0)
    np.testing.assert_array_equal(
        np.asarray(raw(obs)), np.asarray(nets.policy_apply(cfg, params, obs)[0])
    )


def test_an_unknown_network_is_an_error() -> None:
    with pytest.raises(ConfigError, match="no inference for a dict"):
        make_inference_fn({}, None, normalizer_init(2), normalize_obs=False, obs_clip=1.0)
