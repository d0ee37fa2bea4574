"""Running mean / variance observation normaliser as a pytree (parallel Welford merge).

The state keeps ``count``, ``mean`` and ``m2`` (sum of squared deviations from the mean);
``normalizer_update`` merges a whole batch at once with Chan et al.'s parallel formula::

    n = n_a + n_b,  delta = mean_b - mean_a
    mean = mean_a + delta n_b / n
    m2 = m2_a + m2_b + delta^2 n_a n_b / n

so updating batch by batch gives the same statistics as one pass over all the data.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from mjx_async.numpy_policy import NORMALIZER_EPS
from mjx_async.pytree import pytree_dataclass


@pytree_dataclass
class NormalizerState:
    """Running statistics of ``[D]`` features.

    Attributes:
      count: samples seen, float32 ``[]``.
      mean: running mean ``[D]``.
      m2: running sum of squared deviations ``[D]`` (variance = ``m2 / count``).
    """

    count: jax.Array
    mean: jax.Array
    m2: jax.Array

    @property
    def var(self) -> jax.Array:
        """Population variance ``[D]`` (1 before any data, so normalising is the identity)."""
        return jnp.where(self.count > 0, self.m2 / jnp.maximum(self.count, 1.0), 1.0)


def normalizer_init(size: int) -> NormalizerState:
    """Empty statistics over ``size`` features (mean 0, variance 1)."""
    return NormalizerState(
        count=jnp.zeros((), jnp.float32),
        mean=jnp.zeros((size,), jnp.float32),
        m2=jnp.zeros((size,), jnp.float32),
    )


def normalizer_from_moments(mean: ArrayLike, var: ArrayLike) -> NormalizerState:
    """Statistics that normalise as ``mean [D]`` / ``var [D]`` do: ``count = 1``,
    ``m2 = var`` (an exported npz's ``obs_mean`` / ``obs_var`` back into the training
    pytree; equal to the run's own statistics up to float rounding)."""
    return NormalizerState(
        count=jnp.ones((), jnp.float32),
        mean=jnp.asarray(mean, jnp.float32),
        m2=jnp.asarray(var, jnp.float32),
    )


def normalizer_update(state: NormalizerState, batch: jax.Array) -> NormalizerState:
    """Merge ``batch [..., D]`` (all leading axes are samples) into ``state``."""
    x = batch.reshape((-1, state.mean.shape[-1])).astype(jnp.float32)
    n_b = jnp.asarray(x.shape[0], jnp.float32)
    mean_b = jnp.mean(x, axis=0)
    m2_b = jnp.sum(jnp.square(x - mean_b), axis=0)
    n = state.count + n_b
    delta = mean_b - state.mean
    mean = state.mean + delta * (n_b / n)
    m2 = state.m2 + m2_b + jnp.square(delta) * (state.count * n_b / n)
    return NormalizerState(count=n, mean=mean, m2=m2)


def normalize(
    state: NormalizerState, x: jax.Array, clip: float = 5.0, eps: float = NORMALIZER_EPS
) -> jax.Array:
    """``(x - mean) / sqrt(var + eps)`` clipped to ``[-clip, clip]``; ``x [..., D]``."""
    z = (x - state.mean) / jnp.sqrt(state.var + eps)
    return jnp.clip(z, -clip, clip)
