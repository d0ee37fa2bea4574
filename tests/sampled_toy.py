"""A test-only toy env with the optional batch step (``train.env_protocol.BatchStepEnv``).

``SampledPointMass`` is ``train.toy.PointMass`` plus a failure-weighted reset sampler over
two fake "clips" of ``max_steps + 2`` frames: an episode's clip is the half of the arena
it ended in (``x < 0``: 0, else 1), its frame the step count it reached; a finished env
restarts at ``x = -1 + 2 frame / max_steps`` for a frame drawn from the sampler. No MJX:
PPO / distillation / runner / sharding plumbing of the sampler in seconds.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_async.envs import sampling
from mjx_async.train import toy

NUM_CLIPS = 2


@dataclasses.dataclass(frozen=True)
class SampledPointMass(toy.PointMass):
    """``PointMass`` (small arena: frequent terminations) with a batch-level reset sampler."""

    arena_half_size_m: float = 1.2
    bin_steps: int = 10

    def init_sampler(self) -> sampling.SamplerState:
        lengths = np.full((NUM_CLIPS,), self.max_steps + 2)
        return sampling.init(lengths, bin_steps=self.bin_steps, uniform_ratio=0.2, decay=0.9)

    def batch_step(self, sampler, state, action):
        nxt = jax.vmap(self.step)(state, action)
        clip = (nxt.final_obs[:, 0] >= 0).astype(jnp.int32)
        sampler = sampling.update(sampler, clip, state.step_count + 1, nxt.terminated)
        keys = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, 7)))(nxt.key)
        uniform = jax.vmap(lambda k: jax.random.uniform(k, ()))
        _, frame = sampling.sample_at(sampler, uniform(keys[:, 0]), uniform(keys[:, 1]))

        def restart(s, f):
            pos = jnp.where(s.terminated | s.truncated, s.pos_m.at[0].set(f), s.pos_m)
            return s.replace(pos_m=pos, obs=self._obs(pos, s.vel_mps, s.target_m))

        x0 = -1.0 + 2.0 * frame.astype(jnp.float32) / self.max_steps
        return sampler, jax.vmap(restart)(nxt, x0)

    def sampler_stats(self, sampler):
        return sampling.summary(sampler)
