"""Failure-weighted adaptive sampling of reset (clip, time bin) pairs, as a pure pytree.

Each clip's valid start frames ``[0, last_start]`` are cut into bins of ``bin_steps``
frames. ``SamplerState`` carries a decayed failure count per ``(clip, bin)``; ``update``
adds the episodes that *terminated* (failures; truncations are not failures) at the bin of
their last frame; ``probabilities`` mixes a uniform distribution over valid bins with the
failure-weighted one::

    p = uniform_ratio * valid / n_valid + (1 - uniform_ratio) * failures / sum(failures)

(uniform alone while no failure has been seen). With ``max_clip_share < 1`` the
failure-weighted part gives no clip more than that share of itself: the capped clips'
excess goes to the other failing clips in proportion to their weight (water-filling),
and to the uniform part only where too few clips fail to take it. Counts feed back on
themselves (a bin drawn more often ends more episodes), so without a cap one clip that
no policy can track (e.g. a g1_moves clip whose lowest foot never comes within 2.3 cm
of the floor) can take half of all resets. ``sample`` draws a bin, then a frame
uniformly inside it; hand the result to ``TrackingEnv.reset_at``::

    sampler = sampling.init(bank.lengths, bin_steps=25, min_steps_left=1)
    clip, frame = sampling.sample(sampler, key, num_envs)
    state = jax.vmap(env.reset_at)(keys, clip, frame)
    ...
    sampler = sampling.update(sampler, state.clip_idx, state.frame_idx, state.terminated)

``sample_at`` is the same draw from given uniforms (one pair per env, by inverse CDF: no
``[num, C * B]`` noise), which the batched training step uses with each env's own reset
keys (``envs.batched``). ``summary`` condenses the distribution into a few logged scalars.

Everything is jittable; the state can ride along in a training carry.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass, static_field


@pytree_dataclass
class SamplerState:
    """Adaptive sampler state.

    Attributes:
      failures: [C, B] float32 decayed failure counts per (clip, bin).
      valid: [C, B] bool, the bin holds at least one valid start frame of the clip.
      last_start: [C] int32 last valid start frame of each clip.
      bin_steps: frames per bin (static).
      uniform_ratio: weight of the uniform part in [0, 1] (static).
      decay: multiplier of the old counts at each ``update`` in [0, 1] (static).
      max_clip_share: the most of the failure-weighted part one clip may hold, in
        (0, 1]; 1 is no cap (static).
    """

    failures: Array
    valid: Array
    last_start: Array
    bin_steps: int = static_field(default=25)
    uniform_ratio: float = static_field(default=0.1)
    decay: float = static_field(default=0.99)
    max_clip_share: float = static_field(default=1.0)


def init(
    lengths: Array | np.ndarray,
    bin_steps: int = 25,
    min_steps_left: int = 1,
    uniform_ratio: float = 0.1,
    decay: float = 0.99,
    max_clip_share: float = 1.0,
) -> SamplerState:
    """A sampler with no failures for clips of ``lengths`` [C] frames.

    Args:
      lengths: [C] frames per clip (``MotionBank.lengths``); must be concrete.
      bin_steps: frames per time bin (>= 1).
      min_steps_left: a start leaves at least this many frames (as ``EnvConfig``).
      uniform_ratio: weight of the uniform part, in [0, 1].
      decay: old-count multiplier per update, in [0, 1].
      max_clip_share: cap on one clip's share of the failure-weighted part, in (0, 1].

    Raises:
      ConfigError: a bad argument (named in the message).
    """
    lengths = np.asarray(lengths)
    if lengths.ndim != 1 or lengths.size == 0:
        raise ConfigError(f"sampling.init: lengths must be [C] with C >= 1, got {lengths.shape}")
    if not isinstance(bin_steps, int) or bin_steps < 1:
        raise ConfigError(f"sampling.init: bin_steps must be an int >= 1, got {bin_steps!r}")
    if not 0.0 <= uniform_ratio <= 1.0:
        raise ConfigError(f"sampling.init: uniform_ratio must be in [0, 1], got {uniform_ratio}")
    if not 0.0 <= decay <= 1.0:
        raise ConfigError(f"sampling.init: decay must be in [0, 1], got {decay}")
    if not 0.0 < max_clip_share <= 1.0:
        raise ConfigError(f"sampling.init: max_clip_share must be in (0, 1], got {max_clip_share}")
    last_start = np.maximum(lengths.astype(np.int64) - 1 - min_steps_left, 0)
    num_bins = int(last_start.max()) // bin_steps + 1
    valid = np.arange(num_bins)[None, :] * bin_steps <= last_start[:, None]
    return SamplerState(
        failures=jnp.zeros(valid.shape, jnp.float32),
        valid=jnp.asarray(valid),
        last_start=jnp.asarray(last_start, jnp.int32),
        bin_steps=bin_steps,
        uniform_ratio=float(uniform_ratio),
        decay=float(decay),
        max_clip_share=float(max_clip_share),
    )


def bin_of(state: SamplerState, frame_idx: Array) -> Array:
    """Bin index of ``frame_idx`` (any shape), clipped to the last bin."""
    b = jnp.asarray(frame_idx, jnp.int32) // state.bin_steps
    return jnp.clip(b, 0, state.failures.shape[1] - 1)


def capped_shares(share: Array, cap: float) -> Array:
    """``min(cap, lam * share)`` per clip, with ``lam >= 1`` the smallest that keeps the
    total at 1 (water-filling of [C] shares that sum to 1).

    Where fewer than ``1 / cap`` clips have a positive share, each of them gets ``cap``
    and the total stays below 1 (the caller gives the rest elsewhere).
    """
    ranked = jnp.sort(share)[::-1]
    j = jnp.arange(share.shape[0], dtype=jnp.float32)
    rest = jnp.cumsum(ranked[::-1])[::-1]  # sum of the shares from rank j on
    lam = (1.0 - j * cap) / jnp.where(rest > 0, rest, 1.0)
    # j clips capped is consistent when the (j+1)-th largest stays under the cap
    ok = (rest > 0) & (j * cap < 1.0) & (lam * ranked <= cap * (1.0 + 1e-6))
    lam_star = jnp.where(ok.any(), lam[jnp.argmax(ok)], jnp.inf)
    return jnp.where(share > 0, jnp.minimum(cap, lam_star * share), 0.0)


def probabilities(state: SamplerState) -> Array:
    """[C, B] sampling probabilities (zero on invalid bins, sum 1)."""
    valid = state.valid.astype(jnp.float32)
    uniform = valid / valid.sum()
    f = state.failures * valid
    total = f.sum()
    weighted = jnp.where(total > 0, f / jnp.where(total > 0, total, 1.0), uniform)
    if state.max_clip_share < 1.0:
        share = weighted.sum(axis=1)
        capped = capped_shares(share, state.max_clip_share)
        scale = jnp.where(share > 0, capped / jnp.where(share > 0, share, 1.0), 0.0)
        weighted = weighted * scale[:, None] + (1.0 - capped.sum()) * uniform
    return state.uniform_ratio * uniform + (1.0 - state.uniform_ratio) * weighted


def update(
    state: SamplerState, clip_idx: Array, frame_idx: Array, terminated: Array
) -> SamplerState:
    """Decay the counts and add one per terminated env at its (clip, bin).

    Args:
      state: the sampler.
      clip_idx, frame_idx: [N] int, the clip and frame where each env's step ended.
      terminated: [N] bool, failures (truncations must not be passed as failures).
    """
    b = bin_of(state, frame_idx)
    c = jnp.asarray(clip_idx, jnp.int32)
    add = jnp.zeros_like(state.failures).at[c, b].add(jnp.asarray(terminated, jnp.float32))
    return state.replace(failures=state.decay * state.failures + add)


def sample(state: SamplerState, key: Array, num: int) -> tuple[Array, Array]:
    """Draw ``num`` (clip, frame) start pairs: ``([num] int32, [num] int32)``."""
    k_bin, k_frame = jax.random.split(key)
    p = probabilities(state).reshape(-1)
    logits = jnp.where(p > 0, jnp.log(jnp.where(p > 0, p, 1.0)), -jnp.inf)
    flat = jax.random.categorical(k_bin, logits, shape=(num,))
    nb = state.failures.shape[1]
    clip = (flat // nb).astype(jnp.int32)
    b = (flat % nb).astype(jnp.int32)
    lo = b * state.bin_steps
    hi = jnp.minimum(lo + state.bin_steps - 1, state.last_start[clip])
    u = jax.random.uniform(k_frame, (num,))
    frame = lo + jnp.floor(u * (hi - lo + 1).astype(jnp.float32)).astype(jnp.int32)
    return clip, jnp.minimum(frame, hi)


def sample_at(state: SamplerState, u_bin: Array, u_frame: Array) -> tuple[Array, Array]:
    """The ``(clip, frame)`` start pairs of given uniforms in ``[0, 1)`` (any shape ``S``).

    ``u_bin`` picks a bin by inverse CDF of ``probabilities`` (bins of zero probability
    are never picked), ``u_frame`` a frame uniformly inside it, as ``sample`` does.

    Returns:
      ``(clip [S] int32, frame [S] int32)``.
    """
    p = probabilities(state).reshape(-1)
    cdf = jnp.cumsum(p)
    positive = p > 0
    last = jnp.max(jnp.where(positive, jnp.arange(p.size), 0))
    flat = jnp.searchsorted(cdf, jnp.asarray(u_bin, jnp.float32) * cdf[-1], side="right")
    flat = jnp.minimum(flat, last).astype(jnp.int32)
    nb = state.failures.shape[1]
    clip = flat // nb
    lo = (flat % nb) * state.bin_steps
    hi = jnp.minimum(lo + state.bin_steps - 1, state.last_start[clip])
    span = (hi - lo + 1).astype(jnp.float32)
    frame = lo + jnp.floor(jnp.asarray(u_frame, jnp.float32) * span).astype(jnp.int32)
    return clip, jnp.minimum(frame, hi)


@pytree_dataclass
class SamplerSummary:
    """Scalars that describe a sampler's distribution (all ``[]``; logged per iteration).

    Attributes:
      reset_bin_entropy: entropy of the bin distribution over ``log(valid bins)``, in
        [0, 1]: 1 is uniform, lower is concentrated on fewer bins.
      reset_top10_mass: probability on the 10% most likely valid bins (at least one bin;
        0.1 when uniform, up to 1).
      reset_failures: the sum of the decayed failure counts.
    """

    reset_bin_entropy: Array
    reset_top10_mass: Array
    reset_failures: Array


def summary(state: SamplerState) -> SamplerSummary:
    """``SamplerSummary`` of ``state`` (one sort of the ``C * B`` probabilities)."""
    p = probabilities(state).reshape(-1)
    n_valid = state.valid.sum().astype(jnp.float32)
    entropy = -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0))
    ratio = jnp.where(n_valid > 1, entropy / jnp.log(jnp.maximum(n_valid, 2.0)), 1.0)
    top_k = jnp.maximum(jnp.ceil(0.1 * n_valid), 1.0)
    ranked = jnp.sort(p)[::-1]
    top = jnp.sum(jnp.where(jnp.arange(p.size) < top_k, ranked, 0.0))
    return SamplerSummary(
        reset_bin_entropy=ratio.astype(jnp.float32),
        reset_top10_mass=top.astype(jnp.float32),
        reset_failures=jnp.sum(state.failures * state.valid),
    )
