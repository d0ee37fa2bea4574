"""The duck-typed environment protocol the training core is written against.

An environment object holds constants only; ``reset`` and ``step`` are pure functions of
ONE environment (the trainer vmaps them over ``num_envs``)::

    state = env.reset(key)             # key: PRNG key []
    state = env.step(state, action)    # action: [action_size]

The state is a pytree with at least:

* ``obs [observation_size]``: the observation the policy acts on next (after an
  auto-reset, the first observation of the new episode).
* ``reward []``: reward of the step that produced this state (0 after ``reset``).
* ``terminated [] bool``: the step ended the episode in a terminal state (no bootstrap).
* ``truncated [] bool``: the step ended the episode by a time limit or clip end
  (bootstrap from ``final_obs``).
* ``final_obs [observation_size]``: the observation the step reached *before* any
  auto-reset. Equal to ``obs`` when the step did not end an episode.

Optional fields for distillation: ``teacher_obs`` (the privileged observation) and
``estimator_target`` (e.g. frame drift and height for the student's estimator head).

Optional batch step (``BatchStepEnv``; ``TrackingEnv`` has it, the toy envs do not): an
env that resets finished envs at the batch level, from a sampler pytree carried in the
train state (e.g. failure-weighted reset sampling, ``envs.batched``)::

    sampler = env.init_sampler()                          # a pytree, or None
    sampler, states = env.batch_step(sampler, states, actions)   # [N] envs at once
    stats = env.sampler_stats(sampler)                    # scalars to log, or None

The trainers go through ``init_reset_sampler`` / ``batched_step`` / ``reset_sampler_stats``,
which fall back to ``None`` and ``jax.vmap(env.step)`` for an env without it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import jax


@runtime_checkable
class EnvState(Protocol):
    """Fields the trainer reads from an environment state (one env, no batch axis)."""

    @property
    def obs(self) -> jax.Array: ...  # [observation_size]

    @property
    def reward(self) -> jax.Array: ...  # []

    @property
    def terminated(self) -> jax.Array: ...  # [] bool

    @property
    def truncated(self) -> jax.Array: ...  # [] bool

    @property
    def final_obs(self) -> jax.Array: ...  # [observation_size]


@runtime_checkable
class Env(Protocol):
    """A single-environment, auto-resetting, pure-functional environment."""

    @property
    def observation_size(self) -> int: ...

    @property
    def action_size(self) -> int: ...

    def reset(self, key: jax.Array) -> Any:
        """Initial state of one environment (``reward = 0``, not done)."""
        ...

    def step(self, state: Any, action: jax.Array) -> Any:
        """Advance one environment by one control step, auto-resetting when done."""
        ...


@runtime_checkable
class BatchStepEnv(Env, Protocol):
    """An ``Env`` that also steps a whole batch with a batch-level auto-reset."""

    def init_sampler(self) -> Any:
        """The initial reset-sampler pytree (replicated across devices), or ``None``."""
        ...

    def batch_step(self, sampler: Any, states: Any, actions: jax.Array) -> tuple[Any, Any]:
        """``(sampler, states)`` after one step of every env of the batch ``[N]``."""
        ...

    def sampler_stats(self, sampler: Any) -> Any:
        """A pytree of ``[]`` scalars describing the sampler (logged), or ``None``."""
        ...


BatchStep = Callable[[Any, Any, jax.Array], tuple[Any, Any]]


def has_batch_step(env: Any) -> bool:
    """``env`` provides ``init_sampler`` and ``batch_step``."""
    return callable(getattr(env, "init_sampler", None)) and callable(
        getattr(env, "batch_step", None)
    )


def init_reset_sampler(env: Any) -> Any:
    """``env.init_sampler()``, or ``None`` for an env without a batch step."""
    return env.init_sampler() if has_batch_step(env) else None


def batched_step(env: Any) -> BatchStep:
    """``(sampler, states, actions) -> (sampler, states)``: ``env.batch_step``, or
    ``jax.vmap(env.step)`` with the sampler passed through."""
    if has_batch_step(env):
        return env.batch_step
    step = jax.vmap(env.step)

    def plain(sampler: Any, states: Any, actions: jax.Array) -> tuple[Any, Any]:
        return sampler, step(states, actions)

    return plain


def reset_sampler_stats(env: Any, sampler: Any) -> Any:
    """``env.sampler_stats(sampler)``, or ``None`` (no sampler, or no such method)."""
    stats = getattr(env, "sampler_stats", None)
    if sampler is None or not callable(stats):
        return None
    return stats(sampler)


def env_data(env: Any) -> Any:
    """The clip arrays of an env whose class has ``with_data`` (``(bank, guidance)``, on
    the device), to pass to a jitted function as an argument; ``None`` for any other env.

    A jitted training iteration that closes over the env holds every clip as a constant of
    its program (and the MPC guidance with it): with long real clips that is GBs, which
    XLA compiles slowly. ``env_with_data`` inside the jitted function reads them from the
    argument instead.
    """
    # the env's own class must define it: a wrapper that forwards attributes to an inner
    # env would hand back the inner env, without the wrapper
    if not callable(getattr(type(env), "with_data", None)):
        return None
    return jax.device_put((env.bank, env.guidance))


def env_with_data(env: Any, data: Any) -> Any:
    """``env`` reading the (traced) clip arrays ``data`` of ``env_data``; ``env`` itself
    when ``data`` is ``None``."""
    return env if data is None else env.with_data(*data)
