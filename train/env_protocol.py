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
"""

from __future__ import annotations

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
