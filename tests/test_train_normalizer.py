"""Running observation normaliser against numpy's mean / variance over all batches."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.train.normalizer import (
    normalize,
    normalizer_from_moments,
    normalizer_init,
    normalizer_update,
)


def test_batches_match_numpy_mean_and_var() -> None:
    rng = np.random.default_rng(0)
    batches = [
        rng.normal(loc=[3.0, -1.0, 0.0], scale=[2.0, 0.1, 5.0], size=(n, 3)).astype(np.float32)
        for n in (7, 64, 1, 200)
    ]
    update = jax.jit(normalizer_update)
    state = normalizer_init(3)
    for b in batches:
        state = update(state, jnp.asarray(b))
    data = np.concatenate(batches)
    assert float(state.count) == len(data)
    np.testing.assert_allclose(np.asarray(state.mean), data.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(state.var), data.var(0), rtol=1e-4)


def test_leading_axes_are_samples() -> None:
    x = jnp.arange(24.0).reshape(2, 4, 3)
    state = normalizer_update(normalizer_init(3), x)
    flat = np.arange(24.0).reshape(8, 3)
    np.testing.assert_allclose(np.asarray(state.mean), flat.mean(0))
    np.testing.assert_allclose(np.asarray(state.var), flat.var(0), rtol=1e-6)


def test_normalize_hand_values_and_clip() -> None:
    state = normalizer_update(normalizer_init(2), jnp.array([[0.0, 10.0], [2.0, 10.0]]))
    # mean [1, 10], var [1, 0]
    z = normalize(state, jnp.array([3.0, 10.0]), clip=5.0)
    np.testing.assert_allclose(np.asarray(z), [2.0, 0.0], atol=1e-6)
    z = normalize(state, jnp.array([100.0, 11.0]), clip=5.0)
    np.testing.assert_allclose(np.asarray(z), [5.0, 5.0])  # both clipped


def test_empty_normalizer_is_identity() -> None:
    x = jnp.array([0.3, -2.0, 4.0])
    np.testing.assert_allclose(
        np.asarray(normalize(normalizer_init(3), x)), np.asarray(x), rtol=1e-6
    )


def test_normalizer_is_a_pytree() -> None:
    state = normalizer_update(normalizer_init(2), jnp.ones((3, 2)))
    leaves = jax.tree_util.tree_leaves(state)
    assert len(leaves) == 3
    stacked = jax.vmap(lambda b: normalizer_update(normalizer_init(2), b))(jnp.ones((4, 3, 2)))
    assert stacked.mean.shape == (4, 2)
    assert float(stacked.count[0]) == pytest.approx(3.0)


def test_statistics_from_exported_moments_normalise_as_the_run_did() -> None:
    """An export keeps the mean and variance; ``normalizer_from_moments`` brings them back
    as statistics that normalise as the run's own, to float rounding."""
    rng = np.random.default_rng(1)
    data = rng.normal(loc=[3.0, -1.0], scale=[2.0, 0.1], size=(50, 2)).astype(np.float32)
    state = normalizer_update(normalizer_init(2), jnp.asarray(data))
    back = normalizer_from_moments(np.asarray(state.mean), np.asarray(state.var))
    np.testing.assert_array_equal(np.asarray(back.var), np.asarray(state.var))
    x = jnp.asarray(data[:5] * 1.5)
    np.testing.assert_allclose(
        np.asarray(normalize(back, x)), np.asarray(normalize(state, x)), rtol=1e-6, atol=1e-6
    )
