"""Failure-weighted adaptive sampling: hand-checked probabilities, updates, sampling."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.envs import sampling
from mjx_async.errors import ConfigError


def _sampler(uniform_ratio: float = 0.5, decay: float = 1.0) -> sampling.SamplerState:
    # lengths 22 and 32, min_steps_left 1 -> last_start 20 and 30; bins of 10 frames:
    # clip 0 has bins {0, 1, 2} (starts 0, 10, 20), clip 1 has bins {0, 1, 2, 3}.
    return sampling.init(np.array([22, 32]), bin_steps=10, uniform_ratio=uniform_ratio, decay=decay)


def test_init_marks_valid_bins() -> None:
    s = _sampler()
    np.testing.assert_array_equal(s.valid, [[1, 1, 1, 0], [1, 1, 1, 1]])
    np.testing.assert_array_equal(s.last_start, [20, 30])
    np.testing.assert_allclose(sampling.probabilities(s), np.asarray(s.valid) / 7.0)


def test_probabilities_by_hand() -> None:
    s = _sampler(uniform_ratio=0.5)
    # failures: clip 0 bin 1 twice, clip 1 bin 3 once, a truncation (not counted)
    s = sampling.update(
        s,
        clip_idx=jnp.array([0, 0, 1, 1]),
        frame_idx=jnp.array([12, 19, 35, 5]),
        terminated=jnp.array([True, True, True, False]),
    )
    np.testing.assert_allclose(s.failures, [[0, 2, 0, 0], [0, 0, 0, 1]])
    p = np.asarray(sampling.probabilities(s))
    expected = 0.5 * np.array([[1, 1, 1, 0], [1, 1, 1, 1]]) / 7 + 0.5 * np.array(
        [[0, 2 / 3, 0, 0], [0, 0, 0, 1 / 3]]
    )
    np.testing.assert_allclose(p, expected, rtol=1e-6)
    assert p.sum() == pytest.approx(1.0)


def test_decay_scales_old_counts() -> None:
    s = _sampler(decay=0.5)
    one = dict(clip_idx=jnp.array([1]), frame_idx=jnp.array([0]), terminated=jnp.array([True]))
    s = sampling.update(sampling.update(s, **one), **one)
    assert float(s.failures[1, 0]) == pytest.approx(1.5)


def test_a_bin_that_fails_more_is_sampled_more() -> None:
    s = _sampler(uniform_ratio=0.2)
    s = sampling.update(s, jnp.array([1, 1, 1, 0]), jnp.array([21, 22, 29, 0]), jnp.ones(4, bool))
    clip, frame = jax.jit(sampling.sample, static_argnums=2)(s, jax.random.PRNGKey(0), 20000)
    clip, frame = np.asarray(clip), np.asarray(frame)
    hot = np.mean((clip == 1) & (frame // 10 == 2))
    cold = np.mean((clip == 1) & (frame // 10 == 0))
    p = np.asarray(sampling.probabilities(s))
    assert hot == pytest.approx(p[1, 2], abs=0.015)
    assert cold == pytest.approx(p[1, 0], abs=0.015)
    assert hot > 5 * cold


def test_samples_stay_inside_bins_and_valid_starts() -> None:
    s = _sampler()
    clip, frame = sampling.sample(s, jax.random.PRNGKey(1), 5000)
    clip, frame = np.asarray(clip), np.asarray(frame)
    last = np.array([20, 30])[clip]
    assert (frame >= 0).all() and (frame <= last).all()
    assert set(np.unique(frame[clip == 0])) == set(range(21))
    assert set(np.unique(frame[clip == 1])) == set(range(31))


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ConfigError, match="bin_steps"):
        sampling.init(np.array([10]), bin_steps=0)
    with pytest.raises(ConfigError, match="uniform_ratio"):
        sampling.init(np.array([10]), uniform_ratio=1.5)
