"""Shared test helper: jit(vmap(...)) of a TrackingEnv's functions, counting step traces."""

from __future__ import annotations

import jax


class CompiledEnv:
    """Jitted, vmapped env functions; ``step_traces`` counts traces of ``step``."""

    def __init__(self, env) -> None:
        self.step_traces = 0

        def step(state, action):
            self.step_traces += 1
            return jax.vmap(env.step)(state, action)

        self.reset = jax.jit(jax.vmap(env.reset))
        self.reset_at = jax.jit(jax.vmap(env.reset_at))
        self.step = jax.jit(step)
        self.step_no_reset = jax.jit(jax.vmap(env.step_no_reset))
