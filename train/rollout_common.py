"""The rollout loop and episode bookkeeping shared by PPO (``ppo.py``) and distillation
(``distill.py``).

A rollout scans ``num_steps`` steps of a batch of ``N`` envs. Each step splits the carried
PRNG key once, ``key, k_act = jax.random.split(key)``, asks the trainer's ``act`` callback
for the actions (with ``k_act``), steps every env, and advances the per-env counters of the
running episode (return, length) and the rollout's sums over the episodes that ended::

    carry = episode_carry(env_state, episode_return, episode_length, key, reset_sampler)
    carry, extras, steps = scan_steps(step_env, act, carry, num_steps, observe)
    stats = episode_stats(carry, steps.reward, env)

``collect(state, env, act, num_steps, observe)`` runs the three on a training state
(``ppo.TrainState``, ``distill.DistillState``) and returns it advanced; ``ppo.rollout`` and
``distill.rollout`` are ``collect`` plus their own policy and batch. ``ppo.evaluate`` uses
``scan_steps`` with fresh envs and counters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, TypeVar

import jax
import jax.numpy as jnp

from mjx_async.pytree import pytree_dataclass
from mjx_async.train.env_protocol import BatchStep, Env, batched_step, reset_sampler_stats

#: ``act(k_act, env_state) -> (action [N, A], extras)``: the policy at one rollout step;
#: ``extras`` is any pytree the trainer wants stacked over the steps (``[T, ...]``).
ActFn = Callable[[jax.Array, Any], tuple[jax.Array, Any]]


class RolloutState(Protocol):
    """A training state ``collect`` can advance (``ppo.TrainState``,
    ``distill.DistillState``): the fields below and a pytree-dataclass ``replace``."""

    @property
    def env_state(self) -> Any: ...  # batched, leading axis N

    @property
    def episode_return(self) -> jax.Array: ...  # [N] float32

    @property
    def episode_length(self) -> jax.Array: ...  # [N] int32

    @property
    def key(self) -> jax.Array: ...

    @property
    def reset_sampler(self) -> Any: ...  # None without one

    def replace(self, **changes: Any) -> Any: ...


S = TypeVar("S", bound=RolloutState)


@pytree_dataclass
class EpisodeCarry:
    """Scan carry of a rollout.

    Attributes:
      env_state: batched env state (leading axis ``N``).
      episode_return: running undiscounted return of each env's episode ``[N]`` float32.
      episode_length: running length of each env's episode ``[N]`` int32.
      return_sum: sum of the returns of the episodes that ended in this rollout ``[]``.
      length_sum: sum of their lengths ``[]`` int32.
      episodes: how many ended ``[]`` int32.
      key: PRNG key.
      reset_sampler: the env's batch-level reset sampler, ``None`` without one.
      reward_term_sums: name -> ``[]`` float32 sum over the rollout's steps and envs of
        each weighted reward term (``env_state.reward_terms``; ``{}`` for an env without).
      termination_counts: name -> ``[]`` int32 number of the ended episodes that the
        termination term ended (``env_state.termination_terms``; terms may overlap).
    """

    env_state: Any
    episode_return: jax.Array
    episode_length: jax.Array
    return_sum: jax.Array
    length_sum: jax.Array
    episodes: jax.Array
    key: jax.Array
    reset_sampler: Any = None
    reward_term_sums: Any = None
    termination_counts: Any = None


@pytree_dataclass
class Steps:
    """The actions of a rollout and what the envs returned, time-major.

    Attributes:
      action: actions taken ``[T, N, A]``.
      reward: raw step rewards ``[T, N]`` float32.
      terminated: ``[T, N]`` bool.
      truncated: ``[T, N]`` bool.
      final_obs: ``observe(final_obs)`` of the state each step reached, before any
        auto-reset ``[T, N, O]`` (what the trainer bootstraps from).
      reward_groups: group name -> ``[T, N]`` float32 rewards of an env that splits its
        reward into groups (``env_state.reward_groups``, the Decoupled baseline), else
        ``None``.
    """

    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    final_obs: jax.Array
    reward_groups: Any = None


@pytree_dataclass
class RolloutStats:
    """Episode statistics of one rollout (all ``[]``).

    ``episode_return`` / ``episode_length`` average the episodes that ended during the
    rollout (0 when none did; check ``episodes``). ``reset_sampler``: the env's reset
    sampler statistics after the rollout (``env_protocol.reset_sampler_stats``, e.g.
    ``envs.sampling.SamplerSummary``), ``None`` without a sampler. ``reward_terms``:
    name -> mean per step of each weighted reward term (they sum to ``reward``);
    ``terminations``: name -> share of the ended episodes that each termination term
    ended (0 when none ended); both ``{}`` for an env that does not report them. The
    training log names them ``reward/<name>`` and ``termination/<name>``.
    """

    episode_return: jax.Array
    episode_length: jax.Array
    episodes: jax.Array
    reward: jax.Array
    reset_sampler: Any = None
    reward_terms: Any = None
    terminations: Any = None


def episode_carry(
    env_state: Any,
    episode_return: jax.Array,
    episode_length: jax.Array,
    key: jax.Array,
    reset_sampler: Any = None,
) -> EpisodeCarry:
    """The carry at the start of a rollout: the envs, their running episode counters
    (``[N]``), the key and the reset sampler; the completed-episode sums (and the reward
    term and termination counters of ``env_state``'s terms) at zero."""
    reward_names = getattr(env_state, "reward_terms", None) or {}
    term_names = getattr(env_state, "termination_terms", None) or {}
    return EpisodeCarry(
        env_state=env_state,
        episode_return=episode_return,
        episode_length=episode_length,
        return_sum=jnp.zeros((), jnp.float32),
        length_sum=jnp.zeros((), jnp.int32),
        episodes=jnp.zeros((), jnp.int32),
        key=key,
        reset_sampler=reset_sampler,
        reward_term_sums={n: jnp.zeros((), jnp.float32) for n in reward_names},
        termination_counts={n: jnp.zeros((), jnp.int32) for n in term_names},
    )


def track_episodes(carry: EpisodeCarry, nxt: Any, key: jax.Array) -> EpisodeCarry:
    """The carry after one step that produced the batched env state ``nxt``, with ``key``
    as the next key (the reset sampler is left as it was).

    An env whose step ended its episode (``terminated | truncated``) adds the episode's
    return and length to the sums and restarts its counters at 0. Every step adds its
    reward terms to ``reward_term_sums``, and every terminated env one to the
    ``termination_counts`` of each term that fired.
    """
    done = jnp.logical_or(nxt.terminated, nxt.truncated)
    ep_ret = carry.episode_return + nxt.reward.astype(jnp.float32)
    ep_len = carry.episode_length + 1
    reward_sums = {
        n: v + jnp.sum(nxt.reward_terms[n].astype(jnp.float32))
        for n, v in carry.reward_term_sums.items()
    }
    term_counts = {
        n: v + jnp.sum((nxt.termination_terms[n] & nxt.terminated).astype(jnp.int32))
        for n, v in carry.termination_counts.items()
    }
    return carry.replace(
        reward_term_sums=reward_sums,
        termination_counts=term_counts,
        env_state=nxt,
        episode_return=jnp.where(done, 0.0, ep_ret),
        episode_length=jnp.where(done, 0, ep_len),
        return_sum=carry.return_sum + jnp.sum(jnp.where(done, ep_ret, 0.0)),
        length_sum=carry.length_sum + jnp.sum(jnp.where(done, ep_len, 0)),
        episodes=carry.episodes + jnp.sum(done.astype(jnp.int32)),
        key=key,
    )


def episode_stats(carry: EpisodeCarry, rewards: jax.Array, env: Env | None = None) -> RolloutStats:
    """``RolloutStats`` of a finished rollout from its final carry and ``rewards [T, N]``;
    with ``env``, also its reset sampler statistics (``None`` without an env)."""
    n_ep = jnp.maximum(carry.episodes, 1).astype(jnp.float32)
    n_steps = float(max(rewards.size, 1))
    return RolloutStats(
        episode_return=carry.return_sum / n_ep,
        episode_length=carry.length_sum.astype(jnp.float32) / n_ep,
        episodes=carry.episodes,
        reward=jnp.mean(rewards),
        reset_sampler=None if env is None else reset_sampler_stats(env, carry.reset_sampler),
        reward_terms={n: v / n_steps for n, v in carry.reward_term_sums.items()},
        terminations={n: v.astype(jnp.float32) / n_ep for n, v in carry.termination_counts.items()},
    )


def _identity(x: jax.Array) -> jax.Array:
    return x


def _reward_groups(env_state: Any) -> dict[str, jax.Array] | None:
    groups = getattr(env_state, "reward_groups", None)
    if groups is None:
        return None
    return {k: v.astype(jnp.float32) for k, v in groups.items()}


def scan_steps(
    step_env: BatchStep,
    act: ActFn,
    carry: EpisodeCarry,
    num_steps: int,
    observe: Callable[[jax.Array], jax.Array] = _identity,
) -> tuple[EpisodeCarry, Any, Steps]:
    """``num_steps`` steps of the batch in ``carry`` under the policy ``act``.

    Each step: ``key, k_act = jax.random.split(carry.key)``; ``action, extras =
    act(k_act, env_state)``; ``sampler, nxt = step_env(reset_sampler, env_state, action)``;
    then ``track_episodes(carry, nxt, key)`` with the new sampler.

    Args:
      step_env: ``(sampler, states, actions) -> (sampler, states)``
        (``env_protocol.batched_step``).
      act: the policy (``ActFn``).
      carry: the start (``episode_carry``).
      num_steps: rollout length ``T``.
      observe: applied to each step's ``final_obs`` (e.g. the observation normaliser).

    Returns:
      ``(carry, extras [T, ...], steps)``.
    """

    def body(c: EpisodeCarry, _: None) -> tuple[EpisodeCarry, tuple[Any, Steps]]:
        key, k_act = jax.random.split(c.key)
        action, extras = act(k_act, c.env_state)
        sampler, nxt = step_env(c.reset_sampler, c.env_state, action)
        new_carry = track_episodes(c, nxt, key).replace(reset_sampler=sampler)
        step = Steps(
            action=action,
            reward=nxt.reward.astype(jnp.float32),
            terminated=nxt.terminated.astype(bool),
            truncated=nxt.truncated.astype(bool),
            final_obs=observe(nxt.final_obs),
            reward_groups=_reward_groups(nxt),
        )
        return new_carry, (extras, step)

    carry, (extras, steps) = jax.lax.scan(body, carry, None, length=num_steps)
    return carry, extras, steps


def collect(
    state: S,
    env: Env,
    act: ActFn,
    num_steps: int,
    observe: Callable[[jax.Array], jax.Array] = _identity,
) -> tuple[S, Any, Steps, RolloutStats]:
    """A rollout of ``state``'s envs: ``scan_steps`` from the state's envs, episode
    counters, key and reset sampler, stepping with ``env.batch_step`` when the env has one
    (``env_protocol.batched_step``), else ``jax.vmap(env.step)``.

    Args:
      state: a ``RolloutState`` (``ppo.TrainState``, ``distill.DistillState``).
      env: the env (one env; the batch is ``state.env_state``).
      act, num_steps, observe: as in ``scan_steps``.

    Returns:
      ``(state, extras [T, ...], steps [T, N, ...], stats)``: the state with those five
      fields advanced; ``act``'s extras and the ``Steps``; ``episode_stats`` (with the
      env's reset sampler statistics).
    """
    carry0 = episode_carry(
        state.env_state,
        state.episode_return,
        state.episode_length,
        state.key,
        state.reset_sampler,
    )
    carry, extras, steps = scan_steps(batched_step(env), act, carry0, num_steps, observe)
    new_state: S = state.replace(
        env_state=carry.env_state,
        episode_return=carry.episode_return,
        episode_length=carry.episode_length,
        key=carry.key,
        reset_sampler=carry.reset_sampler,
    )
    return new_state, extras, steps, episode_stats(carry, steps.reward, env)
