"""A small pure-JAX task implementing the trainer's env protocol: a 2-D point mass.

The mass starts at rest at a random position in ``[-1, 1]^2`` and must reach and hold a
random target in the same square. Actions are forces in ``[-1, 1]^2`` (clipped). The
episode is *truncated* after ``max_steps`` steps and *terminated* when the mass leaves the
arena ``|x|, |y| > arena_half_size``. The env auto-resets after a done step and exposes the
pre-reset observation as ``final_obs``.

Reward per step: ``exp(-|p - target| / distance_scale_m) - action_cost * |a|^2``: in
``(0, 1]`` near the target, so leaving the arena early (termination) forfeits reward.

Observation ``[6]``: position ``[2]``, velocity ``[2]`` and the target offset
``target - position`` ``[2]``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass
from mjx_async.train.ppo import PPOConfig


@pytree_dataclass
class PointMassState:
    """State of one point-mass env.

    Attributes:
      pos_m: position ``[2]``.
      vel_mps: velocity ``[2]``.
      target_m: target position ``[2]``.
      step_count: steps taken in the current episode, int32 ``[]``.
      key: PRNG key for the next reset.
      obs: observation ``[6]`` (after any auto-reset).
      final_obs: observation reached by the last step before any auto-reset ``[6]``.
      reward: reward of the last step ``[]``.
      terminated: the last step left the arena ``[]`` bool.
      truncated: the last step hit the time limit (and did not leave the arena) ``[]`` bool.
    """

    pos_m: jax.Array
    vel_mps: jax.Array
    target_m: jax.Array
    step_count: jax.Array
    key: jax.Array
    obs: jax.Array
    final_obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@dataclasses.dataclass(frozen=True)
class PointMass:
    """The point-mass reaching task (constants only; ``reset``/``step`` are pure).

    Attributes:
      dt_s: control step.
      max_steps: steps until truncation.
      arena_half_size_m: leaving ``[-a, a]^2`` terminates.
      accel_per_action: acceleration per unit action (m/s^2).
      damping_per_s: linear velocity damping rate (1/s).
      distance_scale_m: reward length scale.
      action_cost: weight of the squared-action penalty.
    """

    dt_s: float = 0.1
    max_steps: int = 50
    arena_half_size_m: float = 2.0
    accel_per_action: float = 4.0
    damping_per_s: float = 1.0
    distance_scale_m: float = 0.3
    action_cost: float = 0.01

    def __post_init__(self) -> None:
        for field in ("dt_s", "arena_half_size_m", "accel_per_action", "distance_scale_m"):
            value = getattr(self, field)
            if not (isinstance(value, int | float) and value > 0):
                raise ConfigError(f"PointMass.{field} must be > 0, got {value!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ConfigError(
                f"PointMass.max_steps must be an integer >= 1, got {self.max_steps!r}"
            )
        for field in ("damping_per_s", "action_cost"):
            value = getattr(self, field)
            if not (isinstance(value, int | float) and value >= 0):
                raise ConfigError(f"PointMass.{field} must be >= 0, got {value!r}")

    @property
    def observation_size(self) -> int:
        """Observation features (6)."""
        return 6

    @property
    def action_size(self) -> int:
        """Action dimensions (2)."""
        return 2

    @staticmethod
    def _obs(pos: jax.Array, vel: jax.Array, target: jax.Array) -> jax.Array:
        return jnp.concatenate([pos, vel, target - pos])

    def reset(self, key: jax.Array) -> PointMassState:
        """A fresh episode: position and target uniform in ``[-1, 1]^2``, at rest."""
        key, k_pos, k_target = jax.random.split(key, 3)
        pos = jax.random.uniform(k_pos, (2,), jnp.float32, -1.0, 1.0)
        target = jax.random.uniform(k_target, (2,), jnp.float32, -1.0, 1.0)
        vel = jnp.zeros((2,), jnp.float32)
        obs = self._obs(pos, vel, target)
        return PointMassState(
            pos_m=pos,
            vel_mps=vel,
            target_m=target,
            step_count=jnp.zeros((), jnp.int32),
            key=key,
            obs=obs,
            final_obs=obs,
            reward=jnp.zeros((), jnp.float32),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
        )

    def step(self, state: PointMassState, action: jax.Array) -> PointMassState:
        """One step of semi-implicit Euler, reward, done flags, auto-reset."""
        key, reset_key = jax.random.split(state.key)
        a = jnp.clip(action, -1.0, 1.0)
        vel = state.vel_mps * (1.0 - self.damping_per_s * self.dt_s)
        vel = vel + self.accel_per_action * self.dt_s * a
        pos = state.pos_m + self.dt_s * vel
        dist = jnp.linalg.norm(pos - state.target_m)
        reward = jnp.exp(-dist / self.distance_scale_m) - self.action_cost * jnp.sum(a * a)
        step_count = state.step_count + 1
        terminated = jnp.any(jnp.abs(pos) > self.arena_half_size_m)
        truncated = (step_count >= self.max_steps) & ~terminated
        final_obs = self._obs(pos, vel, state.target_m)
        stepped = state.replace(
            pos_m=pos,
            vel_mps=vel,
            step_count=step_count,
            key=key,
            obs=final_obs,
            final_obs=final_obs,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
        )
        fresh = self.reset(reset_key).replace(
            final_obs=final_obs, reward=reward, terminated=terminated, truncated=truncated
        )
        done = terminated | truncated
        return jax.tree_util.tree_map(lambda f, s: jnp.where(done, f, s), fresh, stepped)


def point_mass_ppo_config(**changes: object) -> PPOConfig:
    """A fresh PPO config that solves ``PointMass()`` in about 40 iterations on a CPU.

    64 envs x 32 steps, 4 epochs x 4 minibatches, 32x32 networks, lr 3e-3, gamma 0.95;
    ``changes`` override any field (validated as usual).
    """
    base = PPOConfig(
        num_envs=64,
        num_steps=32,
        num_iterations=40,
        num_epochs=4,
        num_minibatches=4,
        gamma=0.95,
        learning_rate=3e-3,
        policy_hidden=(32, 32),
        value_hidden=(32, 32),
    )
    return dataclasses.replace(base, **changes)
