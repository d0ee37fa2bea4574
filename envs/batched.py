"""Batch-level auto-reset of ``TrackingEnv`` with failure-weighted reset sampling.

``TrackingEnv.step`` resets a finished env on its own, at a uniform clip and frame. The
adaptive sampler of ``envs.sampling`` is a table over every (clip, time bin) pair, too big
to live in each env's state and fed by the failures of the whole batch, so training steps
the batch at once and carries the sampler beside the env states::

    sampler = batched.init_sampler(env)            # None for reset_sampling.mode "uniform"
    sampler, states = batched.batch_step(env, sampler, states, actions)   # [N] envs

One ``batch_step``:

1. ``vmap(env.step_pending_reset)``: every env takes its step (``step_no_reset``) and
   splits its reset key exactly as ``step`` does;
2. with a sampler: ``sampling.update`` with the envs that *terminated* this step at their
   (clip, frame) (a truncation is not a failure; one global scatter-add over all envs,
   also when the envs are split across devices: the sampler is replicated);
3. each env draws its restart (clip, frame) from its reset key, split like ``reset``'s
   (``k_clip, k_frame, k_rest``): uniformly (``env.uniform_start``) without a sampler,
   else from the sampler (``sampling.sample_at`` of uniforms drawn from the same keys);
4. ``vmap(env.reset_at)`` at the drawn starts and ``vmap(env.merge_reset)``: finished envs
   take the reset state, keeping the fields that describe the finished step, exactly as
   ``step``.

Without a sampler this is ``jax.vmap(env.step)`` bit for bit. ``env.init_sampler`` /
``env.batch_step`` / ``env.sampler_stats`` are the same functions as methods (the optional
batch-step extension of ``train.env_protocol``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import numpy as np
from jax import Array

from mjx_async.envs import sampling
from mjx_async.envs.sampling import SamplerState

if TYPE_CHECKING:
    from mjx_async.envs.state import EnvState
    from mjx_async.envs.tracking import TrackingEnv


def init_sampler(env: TrackingEnv) -> SamplerState | None:
    """A sampler with no failures over ``env.bank``'s clips for
    ``env.config.reset_sampling`` (``None`` when its mode is ``"uniform"``)."""
    cfg = env.config.reset_sampling
    if cfg.mode == "uniform":
        return None
    return sampling.init(
        np.asarray(env.bank.lengths),
        bin_steps=cfg.bin_steps,
        min_steps_left=env.config.min_steps_left,
        uniform_ratio=cfg.uniform_ratio,
        decay=cfg.decay,
        max_clip_share=cfg.max_clip_share,
    )


def draw_starts(
    env: TrackingEnv, sampler: SamplerState | None, k_reset: Array
) -> tuple[Array, Array, Array]:
    """Restart ``(clip [N], frame [N], reset_at key [N])`` of every env from its reset key
    ``[N]`` (split like ``TrackingEnv.reset``): uniform without a sampler."""
    keys = jax.vmap(lambda k: jax.random.split(k, 3))(k_reset)
    k_clip, k_frame, k_rest = keys[:, 0], keys[:, 1], keys[:, 2]
    if sampler is None:
        clip, frame = jax.vmap(env.uniform_start)(k_clip, k_frame)
        return clip, frame, k_rest
    uniform = jax.vmap(lambda k: jax.random.uniform(k, ()))
    clip, frame = sampling.sample_at(sampler, uniform(k_clip), uniform(k_frame))
    return clip, frame, k_rest


def batch_step(
    env: TrackingEnv, sampler: SamplerState | None, state: EnvState, action: Array
) -> tuple[SamplerState | None, EnvState]:
    """Step ``[N]`` envs, update the sampler with this step's failures, reset finished envs
    at starts drawn from it.

    Args:
      env: the env (constants).
      sampler: ``init_sampler(env)`` or a later one; ``None``: uniform restarts.
      state: batched ``EnvState`` (leading axis ``N``).
      action: ``[N, action_size]``.

    Returns:
      ``(sampler, state)``: the updated sampler (``None`` stays ``None``) and the batch
      after the step, as ``jax.vmap(env.step)`` would return it but for the restarts.
    """
    nxt, k_reset = jax.vmap(env.step_pending_reset)(state, action)
    if sampler is not None:
        sampler = sampling.update(sampler, nxt.clip_idx, nxt.frame_idx, nxt.terminated)
    clip, frame, k_rest = draw_starts(env, sampler, k_reset)
    fresh = jax.vmap(env.reset_at)(k_rest, clip, frame)
    return sampler, jax.vmap(env.merge_reset)(nxt, fresh)
