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

``HistoryPointMass`` wraps it with what a distillation student needs (an observation
history, a teacher observation and estimator targets), for fast distillation tests.
"""

from __future__ import annotations

import dataclasses
from typing import Any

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


@pytree_dataclass
class HistoryPointMassState:
    """State of one ``HistoryPointMass`` env: the point mass plus the student's extras.

    Attributes:
      mass: the wrapped ``PointMassState``.
      history: the last ``history_len`` point-mass observations, oldest first
        ``[L, 6]`` (zeros at reset).
      obs: student observation ``[6 + 6 L]`` = ``[current obs, history]``.
      final_obs: the same before any auto-reset.
      teacher_obs: the plain point-mass observation ``[6]``.
      estimator: ``envs.state.EstimatorTarget``: drift position =
        ``(target - pos, 0)``, drift rot6d = identity, base height = speed (m/s).
      reward / terminated / truncated: of the last step, as ``PointMassState``.
    """

    mass: PointMassState
    history: jax.Array
    obs: jax.Array
    final_obs: jax.Array
    teacher_obs: jax.Array
    estimator: Any
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@dataclasses.dataclass(frozen=True)
class HistoryPointMass:
    """``PointMass`` with a student observation history, teacher observation and estimator
    targets: the distillation interface of ``train.distill`` without MJX (tests, plumbing
    of benchmarks). ``student_obs_layout``: head 6 (current), ``history_len`` x 6, no tail.
    """

    mass: PointMass = dataclasses.field(default_factory=PointMass)
    history_len: int = 4

    def __post_init__(self) -> None:
        if not isinstance(self.history_len, int) or self.history_len < 1:
            raise ConfigError(
                f"HistoryPointMass.history_len must be an integer >= 1, got {self.history_len!r}"
            )

    @property
    def observation_size(self) -> int:
        """``6 (1 + history_len)``."""
        return 6 * (1 + self.history_len)

    @property
    def action_size(self) -> int:
        """2."""
        return 2

    @property
    def teacher_observation_size(self) -> int:
        """6 (the plain point-mass observation)."""
        return 6

    @property
    def student_obs_layout(self) -> Any:
        """The ``distill.ObsLayout`` of the student observation."""
        from mjx_async.train.distill import ObsLayout

        return ObsLayout(
            head_size=6, history_len=self.history_len, history_blocks=(6,), tail_size=0
        )

    @staticmethod
    def _estimator(mass: PointMassState) -> Any:
        from mjx_async.envs.state import EstimatorTarget  # here: importing envs loads mujoco

        offset = mass.target_m - mass.pos_m
        return EstimatorTarget(
            drift_pos=jnp.concatenate([offset, jnp.zeros((1,), jnp.float32)]),
            drift_rot6d=jnp.asarray([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], jnp.float32),
            base_height_m=jnp.linalg.norm(mass.vel_mps),
        )

    def _wrap(self, mass: PointMassState, history: jax.Array, final_obs: jax.Array):
        return HistoryPointMassState(
            mass=mass,
            history=history,
            obs=jnp.concatenate([mass.obs, history.reshape(-1)]),
            final_obs=final_obs,
            teacher_obs=mass.obs,
            estimator=self._estimator(mass),
            reward=mass.reward,
            terminated=mass.terminated,
            truncated=mass.truncated,
        )

    def reset(self, key: jax.Array) -> HistoryPointMassState:
        """A fresh point-mass episode with an all-zero history."""
        mass = self.mass.reset(key)
        history = jnp.zeros((self.history_len, 6), jnp.float32)
        return self._wrap(mass, history, jnp.concatenate([mass.obs, history.reshape(-1)]))

    def step(self, state: HistoryPointMassState, action: jax.Array) -> HistoryPointMassState:
        """One point-mass step; the history shifts in the observation acted on (and is
        cleared again by an auto-reset)."""
        mass = self.mass.step(state.mass, action)
        shifted = jnp.concatenate([state.history[1:], state.mass.obs[None]], axis=0)
        done = mass.terminated | mass.truncated
        final_obs = jnp.concatenate([mass.final_obs, shifted.reshape(-1)])
        history = jnp.where(done, jnp.zeros_like(shifted), shifted)
        return self._wrap(mass, history, final_obs)
