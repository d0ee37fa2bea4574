"""Optax-free PPO: GAE, losses, and a jittable, seed-vmappable training loop.

Layers, from the bottom:

* Pure math: ``gae``, ``policy_loss``, ``value_loss``, ``entropy_bonus``, ``approx_kl``.
  Shapes are in the docstrings; tests derive their values by hand.
* ``PPOConfig``: one frozen, validated config (``ConfigError`` names the field).
* Module-level steps over a ``TrainState`` pytree, each a pure function::

      state = init(cfg, env, key)
      state, batch, stats = rollout(cfg, env, state)     # num_steps x num_envs
      state, update_metrics = update(cfg, env, state, batch)
      state, metrics = train_iteration(cfg, env, state)  # rollout + update + normaliser

* ``make_train(cfg, env) -> train(key) -> (TrainState, IterationMetrics [num_iterations])``
  composes them with ``lax.scan`` over iterations; ``train`` can be jitted and vmapped over
  seeds. For a host loop (logging, checkpoints and eval outside jit) use
  ``make_iteration(cfg, env)``, a jitted ``train_iteration`` that donates its state.

The env follows ``mjx_async.train.env_protocol.Env`` (one env; vmapped here). An env with
the optional batch step (``env_protocol.BatchStepEnv``, e.g. ``TrackingEnv`` with adaptive
reset sampling) is stepped with ``env.batch_step``; its reset sampler rides in
``TrainState.reset_sampler`` (checkpointed with the rest) and its statistics in
``RolloutStats.reset_sampler``.

Shared with distillation (``distill.py``, and through it the Decoupled baseline and
post-training): the rollout loop and episode bookkeeping (``rollout_common``, which also
defines ``RolloutStats``), the rollout and minibatch pytrees (``Transition``,
``Minibatch``, which theirs extend), GAE and flattening (``flat_minibatch``), the PPO terms
of a loss (``loss_parts`` -> ``LossParts``, which their loss parts extend), the update
metrics (``UpdateMetrics``), the SGD loop ``sgd_epochs``, ``initial_lr`` and ``unalias``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, Literal

import jax
import jax.numpy as jnp

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass
from mjx_async.train import networks as nets
from mjx_async.train import optim, rollout_common, sharding
from mjx_async.train.env_protocol import Env, env_data, env_with_data, init_reset_sampler
from mjx_async.train.normalizer import (
    NormalizerState,
    normalize,
    normalizer_init,
    normalizer_update,
)
from mjx_async.train.rollout_common import RolloutStats  # also public as ppo.RolloutStats

LRSchedule = Literal["constant", "linear", "cosine", "adaptive_kl"]
LR_SCHEDULES: tuple[str, ...] = ("constant", "linear", "cosine", "adaptive_kl")

# ----------------------------------------------------------------------------- pure math


def gae(
    rewards: jax.Array,
    values: jax.Array,
    bootstrap_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation that bootstraps on truncation, not on termination.

    With ``done_t = terminated_t | truncated_t``::

        delta_t = r_t + gamma (1 - terminated_t) V'_t - V_t
        A_t = delta_t + gamma lam (1 - done_t) A_{t+1},   A_T = 0

    where ``V'_t = bootstrap_values[t]`` is the value of the state reached by step ``t``
    (for a truncated step: of the final observation before the auto-reset).

    Args:
      rewards: ``[T, N]``.
      values: ``V(s_t)``, ``[T, N]``.
      bootstrap_values: ``V(s_{t+1})`` before any reset, ``[T, N]``.
      terminated: ``[T, N]`` bool; a terminal step does not bootstrap.
      truncated: ``[T, N]`` bool; a truncated step bootstraps from ``bootstrap_values``
        but does not carry the advantage across the episode boundary.
      gamma: discount.
      lam: GAE lambda.

    Returns:
      ``(advantages [T, N], returns [T, N])`` with ``returns = advantages + values``.
    """
    term = terminated.astype(rewards.dtype)
    cont = 1.0 - jnp.logical_or(terminated, truncated).astype(rewards.dtype)
    deltas = rewards + gamma * (1.0 - term) * bootstrap_values - values

    def body(next_adv: jax.Array, xs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        delta, c = xs
        adv = delta + gamma * lam * c * next_adv
        return adv, adv

    _, advantages = jax.lax.scan(body, jnp.zeros_like(rewards[0]), (deltas, cont), reverse=True)
    return advantages, advantages + values


def policy_loss(
    log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array, clip_eps: float
) -> tuple[jax.Array, jax.Array]:
    """PPO clipped-surrogate loss (to minimise).

    ``loss = -mean(min(ratio A, clip(ratio, 1 - eps, 1 + eps) A))``, ``ratio =
    exp(log_prob - old_log_prob)``.

    Args:
      log_prob: log-probability of the taken actions under the current policy ``[B]``.
      old_log_prob: the same under the rollout policy ``[B]``.
      advantages: ``[B]`` (normalised or not, as the caller decides).
      clip_eps: clip range ``eps``.

    Returns:
      ``(loss [], clip_fraction [])``: the fraction of samples with ``|ratio - 1| > eps``.
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    unclipped = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages
    loss = -jnp.mean(jnp.minimum(unclipped, clipped))
    clip_fraction = jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32))
    return loss, clip_fraction


def value_loss(
    values: jax.Array,
    old_values: jax.Array,
    returns: jax.Array,
    clip_eps: float | None = None,
) -> jax.Array:
    """Value regression loss ``0.5 mean((V - R)^2)``, optionally clipped.

    With ``clip_eps``: ``V_c = old + clip(V - old, -eps, eps)`` and the loss is
    ``0.5 mean(max((V - R)^2, (V_c - R)^2))``.

    Args:
      values: current predictions ``[B]``.
      old_values: predictions at rollout time ``[B]``.
      returns: regression targets ``[B]``.
      clip_eps: clip range, or ``None`` for the plain squared error.

    Returns:
      ``[]``.
    """
    sq = jnp.square(values - returns)
    if clip_eps is not None:
        v_clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
        sq = jnp.maximum(sq, jnp.square(v_clipped - returns))
    return 0.5 * jnp.mean(sq)


def entropy_bonus(log_std: jax.Array) -> jax.Array:
    """Mean entropy of diagonal Gaussians, ``log_std [B, A]`` (or ``[A]``) -> ``[]``.

    The PPO loss subtracts ``ent_coef * entropy_bonus``.
    """
    return jnp.mean(nets.gaussian_entropy(log_std))


def approx_kl(log_prob: jax.Array, old_log_prob: jax.Array) -> jax.Array:
    """Approximate ``KL(old || new)`` from samples of the old policy, ``[B] -> []``.

    Uses the non-negative, low-variance estimator ``mean((r - 1) - log r)`` with
    ``log r = log_prob - old_log_prob``.
    """
    log_ratio = log_prob - old_log_prob
    return jnp.mean(jnp.expm1(log_ratio) - log_ratio)


# ----------------------------------------------------------------------------- config


def _check_int(field: str, value: Any, lo: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise ConfigError(f"PPOConfig.{field} must be an integer >= {lo}, got {value!r}")


def _check_float(field: str, value: Any, lo: float, hi: float) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(
            f"PPOConfig.{field} must be a finite number in [{lo}, {hi}], got {value!r}"
        )


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (frozen; validated on construction).

    Attributes:
      num_envs: parallel environments ``N``.
      num_steps: rollout length per iteration ``T``.
      num_iterations: rollout + update iterations run by ``make_train``'s ``train``.
      num_epochs: passes over each rollout.
      num_minibatches: minibatches per epoch; must divide ``num_envs * num_steps``.
      gamma: discount, in [0, 1].
      gae_lambda: GAE lambda, in [0, 1].
      clip_eps: policy ratio clip range.
      value_clip_eps: value clip range, or ``None`` for an unclipped value loss.
      vf_coef: value-loss weight.
      ent_coef: entropy-bonus weight.
      max_grad_norm: global-norm gradient clip, or ``None`` for none.
      learning_rate: initial (or constant) learning rate.
      lr_schedule: ``constant``, ``linear`` / ``cosine`` (to ``lr_end`` over the
        iterations) or ``adaptive_kl`` (per minibatch, from the approximate KL).
      lr_end: final learning rate of ``linear`` / ``cosine``.
      target_kl: KL target of ``adaptive_kl``.
      lr_min: lower bound of ``adaptive_kl``.
      lr_max: upper bound of ``adaptive_kl``.
      adam: Adam / AdamW hyper-parameters.
      normalize_obs: keep a running observation normaliser (updated after each update).
      obs_clip: clip of normalised observations.
      normalize_advantages: standardise advantages per minibatch.
      reward_scale: multiplies rewards before GAE (metrics report raw rewards).
      policy_hidden: policy mean MLP widths.
      value_hidden: value MLP widths.
      activation: hidden activation of both networks.
      init: weight init kind of both networks.
      init_log_std: initial policy log-std.
    """

    num_envs: int = 256
    num_steps: int = 32
    num_iterations: int = 100
    num_epochs: int = 4
    num_minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    value_clip_eps: float | None = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float | None = 1.0
    learning_rate: float = 3e-4
    lr_schedule: LRSchedule = "constant"
    lr_end: float = 0.0
    target_kl: float = 0.01
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    adam: optim.AdamConfig = dataclasses.field(default_factory=optim.AdamConfig)
    normalize_obs: bool = True
    obs_clip: float = 5.0
    normalize_advantages: bool = True
    reward_scale: float = 1.0
    policy_hidden: tuple[int, ...] = (256, 128, 64)
    value_hidden: tuple[int, ...] = (256, 128, 64)
    activation: nets.Activation = "elu"
    init: nets.InitKind = "orthogonal"
    init_log_std: float = 0.0

    def __post_init__(self) -> None:
        for field in ("num_envs", "num_steps", "num_iterations", "num_epochs", "num_minibatches"):
            _check_int(field, getattr(self, field), 1)
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ConfigError(
                f"PPOConfig.num_minibatches={self.num_minibatches} must divide num_envs * "
                f"num_steps = {self.num_envs} * {self.num_steps}"
            )
        _check_float("gamma", self.gamma, 0.0, 1.0)
        _check_float("gae_lambda", self.gae_lambda, 0.0, 1.0)
        _check_float("clip_eps", self.clip_eps, 1e-6, 10.0)
        if self.value_clip_eps is not None:
            _check_float("value_clip_eps", self.value_clip_eps, 1e-6, 1e6)
        _check_float("vf_coef", self.vf_coef, 0.0, 1e6)
        _check_float("ent_coef", self.ent_coef, 0.0, 1e6)
        if self.max_grad_norm is not None:
            _check_float("max_grad_norm", self.max_grad_norm, 1e-12, 1e12)
        _check_float("learning_rate", self.learning_rate, 1e-12, 10.0)
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(
                f"PPOConfig.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}"
            )
        _check_float("lr_end", self.lr_end, 0.0, 10.0)
        _check_float("target_kl", self.target_kl, 1e-12, 1e3)
        _check_float("lr_min", self.lr_min, 0.0, 10.0)
        _check_float("lr_max", self.lr_max, self.lr_min, 10.0)
        if not isinstance(self.adam, optim.AdamConfig):
            raise ConfigError(f"PPOConfig.adam must be an AdamConfig, got {self.adam!r}")
        _check_float("obs_clip", self.obs_clip, 1e-6, 1e12)
        _check_float("reward_scale", self.reward_scale, -1e12, 1e12)
        _check_float("init_log_std", self.init_log_std, -20.0, 5.0)
        for field in ("normalize_obs", "normalize_advantages"):
            if not isinstance(getattr(self, field), bool):
                raise ConfigError(f"PPOConfig.{field} must be a bool, got {getattr(self, field)!r}")
        for field in ("policy_hidden", "value_hidden"):
            widths = getattr(self, field)
            if not isinstance(widths, tuple) or not all(
                isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths
            ):
                raise ConfigError(
                    f"PPOConfig.{field} must be a tuple of integers >= 1, got {widths!r}"
                )
        if self.activation not in nets.ACTIVATIONS:
            raise ConfigError(
                f"PPOConfig.activation must be one of {tuple(nets.ACTIVATIONS)}, "
                f"got {self.activation!r}"
            )
        if self.init not in nets.INIT_KINDS:
            raise ConfigError(f"PPOConfig.init must be one of {nets.INIT_KINDS}, got {self.init!r}")

    @property
    def batch_size(self) -> int:
        """Samples per rollout, ``num_envs * num_steps``."""
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        """Samples per minibatch."""
        return self.batch_size // self.num_minibatches


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig:
    """The two network configs of a ``PPOConfig`` for an env's sizes."""

    policy: nets.PolicyConfig
    value: nets.ValueConfig


def network_config(cfg: PPOConfig, observation_size: int, action_size: int) -> ActorCriticConfig:
    """Policy and value configs for ``observation_size`` and ``action_size``."""
    return ActorCriticConfig(
        policy=nets.PolicyConfig(
            obs_size=observation_size,
            action_size=action_size,
            hidden=cfg.policy_hidden,
            activation=cfg.activation,
            init=cfg.init,
            init_log_std=cfg.init_log_std,
        ),
        value=nets.ValueConfig(
            obs_size=observation_size,
            hidden=cfg.value_hidden,
            activation=cfg.activation,
            init=cfg.init,
        ),
    )


# ----------------------------------------------------------------------------- pytrees


@pytree_dataclass
class ActorCriticParams:
    """Policy and value parameters."""

    policy: nets.PolicyParams
    value: nets.MLPParams


@pytree_dataclass
class TrainState:
    """Everything that changes during training.

    Attributes:
      params: network parameters.
      opt_state: Adam state of ``params``.
      normalizer: observation statistics.
      env_state: batched env state (leading axis ``num_envs``).
      episode_return: running undiscounted return of each env's episode ``[N]``.
      episode_length: running length of each env's episode ``[N]`` int32.
      lr: current learning rate ``[]``.
      iteration: completed iterations ``[]`` int32.
      key: PRNG key.
      reset_sampler: the env's batch-level reset sampler (``env_protocol.BatchStepEnv``,
        e.g. ``envs.sampling.SamplerState``; replicated across devices), ``None`` for an
        env without one (no leaves).
    """

    params: ActorCriticParams
    opt_state: optim.AdamState
    normalizer: NormalizerState
    env_state: Any
    episode_return: jax.Array
    episode_length: jax.Array
    lr: jax.Array
    iteration: jax.Array
    key: jax.Array
    reset_sampler: Any = None


@pytree_dataclass
class Transition:
    """A rollout, time-major.

    Attributes:
      obs: observations the policy saw (normalised if ``normalize_obs``) ``[T, N, O]``.
      raw_obs: the same before normalisation ``[T, N, O]`` (feeds the normaliser).
      action: sampled actions ``[T, N, A]``.
      log_prob: their log-probability under the rollout policy ``[T, N]``.
      value: ``V(obs)`` ``[T, N]``.
      reward: raw step rewards ``[T, N]``.
      terminated: ``[T, N]`` bool.
      truncated: ``[T, N]`` bool.
      bootstrap_value: ``V(final_obs)`` of the state each step reached ``[T, N]``.
    """

    obs: jax.Array
    raw_obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    bootstrap_value: jax.Array


@pytree_dataclass
class Minibatch:
    """Flattened samples for the PPO loss (``[B, ...]`` or ``[M, ...]`` per minibatch).

    Attributes:
      obs: policy inputs ``[B, O]``.
      action: taken actions ``[B, A]``.
      log_prob: rollout-policy log-probabilities ``[B]``.
      value: rollout-time values ``[B]`` (for value clipping).
      advantage: GAE advantages ``[B]``.
      target: value targets (GAE returns) ``[B]``.
    """

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    advantage: jax.Array
    target: jax.Array


@pytree_dataclass
class LossParts:
    """The PPO terms of one minibatch (all ``[]``, unweighted; ``loss_parts``).

    The losses built on PPO extend it with their own terms (``distill.DistillLossParts``,
    ``post.PostLossParts``); ``sgd_epochs`` reads ``approx_kl`` of any of them.
    """

    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    approx_kl: jax.Array
    clip_fraction: jax.Array


@pytree_dataclass
class UpdateMetrics:
    """Means over all minibatch steps of one update (all ``[]``).

    The one update-metrics type of PPO, distillation and post-training: ``parts`` is the
    loss's ``LossParts`` (or its extension, e.g. ``distill.DistillLossParts``). The runner
    logs every leaf by its field name (``total_loss``, ``policy_loss``, ..., ``lr``).

    Attributes:
      total_loss: the minimised loss.
      parts: its terms.
      grad_norm: global norm of the gradient before clipping.
      lr: the learning rate of the step.
    """

    total_loss: jax.Array
    parts: LossParts
    grad_norm: jax.Array
    lr: jax.Array


@pytree_dataclass
class IterationMetrics:
    """One iteration's rollout statistics and update metrics."""

    rollout: RolloutStats
    update: UpdateMetrics


# ----------------------------------------------------------------------------- steps


def _observe(cfg: PPOConfig, normalizer: NormalizerState, obs: jax.Array) -> jax.Array:
    if cfg.normalize_obs:
        return normalize(normalizer, obs, clip=cfg.obs_clip)
    return obs


def check_env(env: Env) -> None:
    """Reject an env whose sizes are not positive integers (raises ``ConfigError``)."""
    for field in ("observation_size", "action_size"):
        value = getattr(env, field, None)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(
                f"env {type(env).__name__}.{field} must be an integer >= 1, got {value!r}"
            )
    for method in ("reset", "step"):
        if not callable(getattr(env, method, None)):
            raise ConfigError(f"env {type(env).__name__} has no callable {method}()")


def init(cfg: PPOConfig, env: Env, key: jax.Array) -> TrainState:
    """Initial parameters, optimiser state, normaliser, ``num_envs`` reset envs and the
    env's reset sampler (``env.init_sampler()``; ``None`` for an env without one)."""
    net = network_config(cfg, env.observation_size, env.action_size)
    key, k_pol, k_val, k_env = jax.random.split(key, 4)
    params = ActorCriticParams(
        policy=nets.policy_init(k_pol, net.policy), value=nets.value_init(k_val, net.value)
    )
    env_state = jax.vmap(env.reset)(jax.random.split(k_env, cfg.num_envs))
    return TrainState(
        params=params,
        opt_state=optim.adam_init(params),
        normalizer=normalizer_init(env.observation_size),
        env_state=env_state,
        episode_return=jnp.zeros((cfg.num_envs,), jnp.float32),
        episode_length=jnp.zeros((cfg.num_envs,), jnp.int32),
        lr=jnp.asarray(cfg.learning_rate, jnp.float32),
        iteration=jnp.zeros((), jnp.int32),
        key=key,
        reset_sampler=init_reset_sampler(env),
    )


def rollout(
    cfg: PPOConfig, env: Env, state: TrainState
) -> tuple[TrainState, Transition, RolloutStats]:
    """Run the current policy for ``num_steps`` steps in every env.

    Observations are normalised with ``state.normalizer`` (fixed during the rollout);
    ``bootstrap_value`` is the value of each step's ``final_obs`` (the pre-reset
    observation), so truncated steps bootstrap from the episode they ended. The loop,
    PRNG use and episode bookkeeping are ``rollout_common.collect``'s: the batch steps
    with ``env.batch_step`` and ``state.reset_sampler`` when the env has a batch step
    (``env_protocol.batched_step``), else with ``jax.vmap(env.step)``.

    Returns:
      ``(state, batch, stats)``: the state with advanced envs, episode counters and key;
      the time-major ``Transition [T, N, ...]``; episode statistics of the rollout.
    """
    net = network_config(cfg, env.observation_size, env.action_size)
    params = state.params
    observe = functools.partial(_observe, cfg, state.normalizer)

    def act(key: jax.Array, env_state: Any) -> tuple[jax.Array, tuple[jax.Array, ...]]:
        raw_obs = env_state.obs
        obs = observe(raw_obs)
        mean, log_std = nets.policy_apply(net.policy, params.policy, obs)
        action = nets.gaussian_sample(key, mean, log_std)
        log_prob = nets.gaussian_log_prob(mean, log_std, action)
        value = nets.value_apply(net.value, params.value, obs)
        return action, (obs, raw_obs, log_prob, value)

    new_state, extras, steps, stats = rollout_common.collect(
        state, env, act, cfg.num_steps, observe
    )
    obs, raw_obs, log_prob, value = extras
    batch = Transition(
        obs=obs,
        raw_obs=raw_obs,
        action=steps.action,
        log_prob=log_prob,
        value=value,
        reward=steps.reward,
        terminated=steps.terminated,
        truncated=steps.truncated,
        bootstrap_value=nets.value_apply(net.value, params.value, steps.final_obs),
    )
    return new_state, batch, stats


def loss_parts(
    cfg: PPOConfig,
    mb: Minibatch,
    log_prob: jax.Array,
    values: jax.Array,
    log_std: jax.Array,
) -> LossParts:
    """The PPO terms of a minibatch, shared by every loss trained with PPO (``ppo_loss``,
    ``distill.distill_loss`` and through it the Decoupled modules, ``post.post_loss``).

    The advantages ``mb.advantage`` are standardised over the minibatch when
    ``cfg.normalize_advantages``; then ``policy_loss`` (clipped surrogate and clip fraction,
    ``cfg.clip_eps``), ``value_loss`` (``cfg.value_clip_eps``), ``entropy_bonus`` and
    ``approx_kl``, all against the rollout's ``mb.log_prob`` / ``mb.value`` / ``mb.target``.

    Args:
      mb: the minibatch (a ``Minibatch`` or an extension of it) ``[B, ...]``.
      log_prob: log-probability of ``mb.action`` under the current policy ``[B]``.
      values: the current critic's values ``[B]``.
      log_std: the current policy's log-std ``[B, A]`` (or ``[A]``).
    """
    adv = mb.advantage
    if cfg.normalize_advantages:
        adv = (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)
    pg, clip_fraction = policy_loss(log_prob, mb.log_prob, adv, cfg.clip_eps)
    return LossParts(
        policy_loss=pg,
        value_loss=value_loss(values, mb.value, mb.target, cfg.value_clip_eps),
        entropy=entropy_bonus(log_std),
        approx_kl=approx_kl(log_prob, mb.log_prob),
        clip_fraction=clip_fraction,
    )


def ppo_loss(
    cfg: PPOConfig, net: ActorCriticConfig, params: ActorCriticParams, mb: Minibatch
) -> tuple[jax.Array, LossParts]:
    """Total PPO loss of one minibatch ``[M, ...]`` and its parts (``loss_parts``).

    ``total = policy_loss + vf_coef * value_loss - ent_coef * entropy``.
    """
    mean, log_std = nets.policy_apply(net.policy, params.policy, mb.obs)
    log_prob = nets.gaussian_log_prob(mean, log_std, mb.action)
    values = nets.value_apply(net.value, params.value, mb.obs)
    parts = loss_parts(cfg, mb, log_prob, values, log_std)
    total = parts.policy_loss + cfg.vf_coef * parts.value_loss - cfg.ent_coef * parts.entropy
    return total, parts


def initial_lr(cfg: PPOConfig, iteration: jax.Array, lr_state: jax.Array) -> jax.Array:
    """The learning rate an update starts from: scheduled from ``iteration`` for
    ``linear`` / ``cosine``, ``cfg.learning_rate`` for ``constant``, else the adapted
    ``lr_state`` carried in the train state (``adaptive_kl``)."""
    if cfg.lr_schedule in ("linear", "cosine"):
        sched = optim.ScheduleConfig(
            cfg.lr_schedule, cfg.learning_rate, cfg.lr_end, cfg.num_iterations
        )
        return optim.schedule_value(sched, iteration)
    if cfg.lr_schedule == "constant":
        return jnp.asarray(cfg.learning_rate, jnp.float32)
    return lr_state


def sgd_epochs(
    cfg: PPOConfig,
    grad_fn: Callable[[Any, Any], tuple[tuple[jax.Array, Any], Any]],
    metrics_of: Callable[[jax.Array, Any, jax.Array, jax.Array], Any],
    params: Any,
    opt_state: optim.AdamState,
    lr: jax.Array,
    flat: Any,
    key: jax.Array,
    mesh: jax.sharding.Mesh | None = None,
    step_scale: Any = None,
) -> tuple[Any, optim.AdamState, jax.Array, Any]:
    """``cfg.num_epochs`` epochs of ``cfg.num_minibatches`` clipped Adam steps.

    Shared by PPO and distillation. Each epoch draws a fresh permutation of the
    ``cfg.batch_size`` samples of ``flat`` (a pytree of ``[batch_size, ...]`` arrays): the
    same global minibatches on any number of devices. With a ``mesh`` (data parallelism,
    ``train.sharding``) each minibatch is split across its devices along the sample axis;
    the loss is still the mean over the whole minibatch, so the gradient is too.

    Args:
      grad_fn: ``(params, minibatch) -> ((total_loss, parts), grads)``; ``parts`` has an
        ``approx_kl`` field (used by the ``adaptive_kl`` schedule after every minibatch).
      metrics_of: ``(total_loss, parts, grad_norm, lr) -> metrics pytree`` of one step.
      mesh: the data-parallel mesh (``train.sharding.data_mesh``), or ``None`` (one device:
        nothing is constrained).
      step_scale: ``optim.adam_step``'s per-leaf step multiplier (e.g. post-training's
        critic warm-up holds the actor still), or ``None``.
    Returns:
      ``(params, opt_state, lr, metrics)`` with the metrics averaged over all steps.
    """

    def minibatch_step(carry, mb):
        params, opt_state, lr = carry
        (total, parts), grads = grad_fn(params, mb)
        if cfg.max_grad_norm is not None:
            grads, grad_norm = optim.clip_by_global_norm(grads, cfg.max_grad_norm)
        else:
            grad_norm = optim.global_norm(grads)
        params, opt_state = optim.adam_step(params, grads, opt_state, lr, cfg.adam, step_scale)
        metrics = metrics_of(total, parts, grad_norm, lr)
        if cfg.lr_schedule == "adaptive_kl":
            lr = optim.kl_adaptive_lr(lr, parts.approx_kl, cfg.target_kl, cfg.lr_min, cfg.lr_max)
        return (params, opt_state, lr), metrics

    def epoch(carry, key):
        perm = jax.random.permutation(key, cfg.batch_size)
        shuffled = jax.tree_util.tree_map(
            lambda x: x[perm].reshape((cfg.num_minibatches, cfg.minibatch_size, *x.shape[1:])),
            flat,
        )
        return jax.lax.scan(minibatch_step, carry, sharding.constrain_minibatches(shuffled, mesh))

    (params, opt_state, lr), metrics = jax.lax.scan(
        epoch, (params, opt_state, lr), jax.random.split(key, cfg.num_epochs)
    )
    return params, opt_state, lr, jax.tree_util.tree_map(jnp.mean, metrics)


def flat_minibatch(cfg: PPOConfig, batch: Transition) -> Minibatch:
    """GAE over a rollout ``[T, N, ...]`` (rewards times ``cfg.reward_scale``), then its
    samples flattened to ``[T * N, ...]`` (the PPO fields of any rollout built on
    ``Transition``, e.g. ``distill.DistillTransition``)."""
    advantages, returns = gae(
        batch.reward * cfg.reward_scale,
        batch.value,
        batch.bootstrap_value,
        batch.terminated,
        batch.truncated,
        cfg.gamma,
        cfg.gae_lambda,
    )
    flat = Minibatch(
        obs=batch.obs,
        action=batch.action,
        log_prob=batch.log_prob,
        value=batch.value,
        advantage=advantages,
        target=returns,
    )
    return jax.tree_util.tree_map(lambda x: x.reshape((cfg.batch_size, *x.shape[2:])), flat)


def update(
    cfg: PPOConfig,
    env: Env,
    state: TrainState,
    batch: Transition,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[TrainState, UpdateMetrics]:
    """GAE, then ``num_epochs`` epochs of ``num_minibatches`` Adam steps on the PPO loss.

    Each epoch draws a fresh permutation of the ``num_envs * num_steps`` samples. The
    learning rate comes from ``cfg.lr_schedule``: a function of ``state.iteration`` for
    ``constant`` / ``linear`` / ``cosine``, adapted after every minibatch from its
    approximate KL for ``adaptive_kl``. Does not touch the normaliser or the envs. ``mesh``:
    split each minibatch across its devices (``sgd_epochs``).
    """
    net = network_config(cfg, env.observation_size, env.action_size)
    flat = flat_minibatch(cfg, batch)
    grad_fn = jax.value_and_grad(functools.partial(ppo_loss, cfg, net), has_aux=True)

    key, k_epochs = jax.random.split(state.key)
    params, opt_state, lr, metrics = sgd_epochs(
        cfg,
        grad_fn,
        UpdateMetrics,
        state.params,
        state.opt_state,
        initial_lr(cfg, state.iteration, state.lr),
        flat,
        k_epochs,
        mesh,
    )
    new_state = state.replace(params=params, opt_state=opt_state, lr=lr, key=key)
    return new_state, metrics


def train_iteration(
    cfg: PPOConfig, env: Env, state: TrainState, mesh: jax.sharding.Mesh | None = None
) -> tuple[TrainState, IterationMetrics]:
    """Rollout, PPO update, then the normaliser update with the rollout's raw observations.

    ``mesh``: the data-parallel mesh the state is split over (``train.sharding``), or
    ``None`` on one device; the result is the same up to float reduction order.
    """
    state, batch, stats = rollout(cfg, env, state)
    state, metrics = update(cfg, env, state, batch, mesh)
    if cfg.normalize_obs:
        state = state.replace(normalizer=normalizer_update(state.normalizer, batch.raw_obs))
    state = state.replace(iteration=state.iteration + 1)
    return state, IterationMetrics(rollout=stats, update=metrics)


def make_train(
    cfg: PPOConfig, env: Env
) -> Callable[[jax.Array], tuple[TrainState, IterationMetrics]]:
    """A pure ``train(key) -> (final TrainState, IterationMetrics [num_iterations])``.

    ``train`` runs ``cfg.num_iterations`` iterations in one ``lax.scan``; wrap it in
    ``jax.jit`` and, for several seeds, ``jax.vmap`` over a ``[S]`` batch of keys.
    """
    check_env(env)

    def train(key: jax.Array) -> tuple[TrainState, IterationMetrics]:
        state = init(cfg, env, key)

        def body(s: TrainState, _: None) -> tuple[TrainState, IterationMetrics]:
            return train_iteration(cfg, env, s)

        return jax.lax.scan(body, state, None, length=cfg.num_iterations)

    return train


def unalias(tree: Any) -> Any:
    """Copy leaves that are the same array object as an earlier leaf (donation needs
    distinct buffers; e.g. an env's ``reset`` may return ``final_obs is obs``).

    Shared by the host-loop iterations of PPO and distillation (``make_iteration``,
    ``distill.make_distill_iteration``), which donate their input state."""
    seen: set[int] = set()

    def one(x: Any) -> Any:
        if isinstance(x, jax.Array):
            if id(x) in seen:
                return jnp.copy(x)
            seen.add(id(x))
        return x

    return jax.tree_util.tree_map(one, tree)


def make_iteration(
    cfg: PPOConfig, env: Env, mesh: jax.sharding.Mesh | None = None
) -> Callable[[TrainState], tuple[TrainState, IterationMetrics]]:
    """A jitted ``train_iteration`` for a host loop (logging, checkpoints, eval outside jit).

    The input state's buffers are donated to the output: do not reuse a state after passing
    it in. Compiles once; every later call with a state it returned reuses the executable.

    With a ``mesh`` (``train.sharding.data_mesh``) the envs are split across its devices
    and everything else is replicated; pass a state placed by ``sharding.put_state`` (or
    returned by this function). ``cfg.num_envs`` must divide by the device count.
    """
    check_env(env)
    if mesh is not None:
        sharding.check_env_batch(cfg.num_envs, mesh)
        state_like = jax.eval_shape(functools.partial(init, cfg, env), jax.random.PRNGKey(0))
        step = functools.partial(train_iteration, cfg, env, mesh=mesh)
        sharded = sharding.shard_jit(step, mesh, state_like)
        return lambda state: sharded(unalias(state))
    data = env_data(env)  # the clips are an argument, not constants of the program
    jitted = jax.jit(lambda d, s: train_iteration(cfg, env_with_data(env, d), s), donate_argnums=1)

    def iteration(state: TrainState) -> tuple[TrainState, IterationMetrics]:
        return jitted(data, unalias(state))

    return iteration


def evaluate(
    cfg: PPOConfig,
    env: Env,
    params: ActorCriticParams,
    normalizer: NormalizerState,
    key: jax.Array,
    num_envs: int,
    num_steps: int,
    deterministic: bool = True,
) -> RolloutStats:
    """Run a policy (its mean if ``deterministic``) in ``num_envs`` fresh envs.

    Returns the statistics of the episodes that ended within ``num_steps`` steps.
    Finished envs restart through ``env.step`` (uniform restarts, no reset sampler).
    """
    net = network_config(cfg, env.observation_size, env.action_size)
    k_env, k_act = jax.random.split(key)
    env_state = jax.vmap(env.reset)(jax.random.split(k_env, num_envs))
    vstep = jax.vmap(env.step)

    def step_env(sampler: None, states: Any, action: jax.Array) -> tuple[None, Any]:
        return sampler, vstep(states, action)

    def act(k: jax.Array, env_state: Any) -> tuple[jax.Array, None]:
        obs = _observe(cfg, normalizer, env_state.obs)
        mean, log_std = nets.policy_apply(net.policy, params.policy, obs)
        return (mean if deterministic else nets.gaussian_sample(k, mean, log_std)), None

    zeros = jnp.zeros((num_envs,), jnp.float32)
    carry0 = rollout_common.episode_carry(env_state, zeros, zeros.astype(jnp.int32), k_act)
    carry, _, steps = rollout_common.scan_steps(step_env, act, carry0, num_steps)
    return rollout_common.episode_stats(carry, steps.reward)
