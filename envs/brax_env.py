"""Brax ``Env`` API around ``TrackingEnv``, so brax's PPO (brax 0.14) can train it.

``BraxTrackingEnv`` is one unbatched env: ``reset(rng)`` / ``step(state, action)`` return a
``brax.envs.base.State`` whose ``pipeline_state`` is our ``EnvState``; ``obs``, ``reward``,
``done`` (float32, terminated or truncated) are copied out, ``metrics`` holds every
``reward/<name>`` term and the env ``Metrics``, and ``info["truncation"]`` (float32) keeps
truncation distinct from termination, as brax's GAE expects.

Our env resets finished episodes itself (and ends them at clip end / ``max_episode_steps``),
so brax's default training wrappers (``EpisodeWrapper`` + ``AutoResetWrapper``) must not be
used: they would overwrite the truncation flag from their own step counter and replace our
fresh resets with the first state. Pass ``wrap_for_brax_training`` instead::

    from brax.training.agents.ppo import train as ppo
    env = BraxTrackingEnv(TrackingEnv(bank, student_config()))
    make_policy, params, metrics = ppo.train(
        environment=env,
        wrap_env_fn=wrap_for_brax_training,   # keeps wrap_env=True (the default)
        episode_length=env.episode_length,    # only used by brax's evaluator
        action_repeat=1,
        ...
    )

``wrap_for_brax_training`` vmaps the env and adds the episode bookkeeping brax's PPO and
evaluator read from ``info`` (``steps``, ``episode_done``, ``episode_metrics``), without
touching ``done`` or ``truncation``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import VmapWrapper
from jax import Array
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_async.envs.state import EnvState
from mjx_async.envs.tracking import TrackingEnv
from mjx_async.errors import ConfigError


class BraxTrackingEnv(Env):
    """``TrackingEnv`` through brax's ``Env`` interface (one env; vmap it for a batch).

    Args:
      env: the tracking env (teacher or student config; its ``obs`` is the observation).
    """

    def __init__(self, env: TrackingEnv) -> None:
        self.env = env

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def episode_length(self) -> int:
        """The env's own episode cap (``EnvConfig.max_episode_steps``)."""
        return self.env.config.max_episode_steps

    def _state(self, s: EnvState) -> State:
        metrics = {f"reward/{k}": v for k, v in s.reward_terms.items()}
        for name, value in vars(s.metrics).items():
            metrics[f"metrics/{name}"] = jnp.asarray(value, jnp.float32)
        return State(
            pipeline_state=s,
            obs=s.obs,
            reward=s.reward,
            done=s.done.astype(jnp.float32),
            metrics=metrics,
            info={
                "truncation": s.truncated.astype(jnp.float32),
                "terminated": s.terminated.astype(jnp.float32),
            },
        )

    def reset(self, rng: Array) -> State:
        """Reset one env (``rng`` a PRNG key)."""
        return self._state(self.env.reset(rng))

    def step(self, state: State, action: Array) -> State:
        """One control step; finished envs are reset by ``TrackingEnv.step``."""
        s = self.env.step(state.pipeline_state, action)
        out = self._state(s)
        # carry the bookkeeping of outer wrappers along
        return out.replace(info={**state.info, **out.info})


class EpisodeStatsWrapper(Wrapper):
    """Episode sums of reward and metrics in ``info`` for brax's PPO / evaluator.

    Keeps the wrapped env's ``done`` and ``info["truncation"]`` unchanged.
    """

    def reset(self, rng: Array) -> State:
        state = self.env.reset(rng)
        zeros = jnp.zeros_like(state.reward)
        stats = {"sum_reward": zeros, "length": zeros}
        stats.update({k: jnp.zeros_like(v) for k, v in state.metrics.items()})
        info = {**state.info, "steps": zeros, "episode_done": zeros, "episode_metrics": stats}
        return state.replace(info=info)

    def step(self, state: State, action: Array) -> State:
        prev_done = state.info["episode_done"]
        nstate = self.env.step(state, action)
        keep = 1.0 - prev_done
        old = state.info["episode_metrics"]
        stats = {
            "sum_reward": old["sum_reward"] * keep + nstate.reward,
            "length": old["length"] * keep + 1.0,
        }
        for k, v in nstate.metrics.items():
            stats[k] = old[k] * keep + v
        info = {
            **nstate.info,
            "steps": state.info["steps"] * keep + 1.0,
            "episode_done": nstate.done,
            "episode_metrics": stats,
        }
        return nstate.replace(info=info)


def wrap_for_brax_training(
    env: Env,
    episode_length: int | None = None,
    action_repeat: int = 1,
    randomization_fn: Any = None,
) -> Env:
    """``wrap_env_fn`` for ``brax.training.agents.ppo.train.train``.

    Args:
      env: a ``BraxTrackingEnv``.
      episode_length: ignored (the env ends its own episodes); accepted for brax.
      action_repeat: must be 1 (the env's control period already sets the rate).
      randomization_fn: must be ``None``; use ``DomainRandConfig`` instead.

    Raises:
      ConfigError: ``action_repeat != 1`` or a ``randomization_fn`` is given.
    """
    del episode_length
    if action_repeat != 1:
        raise ConfigError(f"wrap_for_brax_training: action_repeat must be 1, got {action_repeat}")
    if randomization_fn is not None:
        raise ConfigError(
            "wrap_for_brax_training: randomization_fn is not supported; "
            "set EnvConfig.domain_rand (DomainRandConfig) instead"
        )
    return EpisodeStatsWrapper(VmapWrapper(env))


def device_put_replicated(x: Any, devices: Any, axis_name: str = "i") -> Any:
    """Stand-in for ``jax.device_put_replicated`` (removed from JAX 0.10, still called by
    brax 0.14.2's ``ppo.train``): every leaf of ``x`` stacked ``len(devices)`` times along a
    new leading axis, sharded over ``devices`` the way ``jax.pmap`` lays out its outputs
    (mesh axis ``axis_name``; ``"i"`` is the axis name of brax's PPO / SAC / APG). The
    matching layout matters: with any other sharding brax's first two epochs both compile.

    Install it only where JAX lacks the function, e.g.
    ``monkeypatch.setattr(jax, "device_put_replicated", device_put_replicated, raising=False)``.
    """
    sharding = NamedSharding(Mesh(np.asarray(devices), (axis_name,)), PartitionSpec(axis_name))
    return jax.tree.map(
        lambda a: jax.device_put(np.stack([np.asarray(a)] * len(devices)), sharding), x
    )


__all__ = [
    "BraxTrackingEnv",
    "EpisodeStatsWrapper",
    "device_put_replicated",
    "wrap_for_brax_training",
]
