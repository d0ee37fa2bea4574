"""Optax-free optimisers over pytrees: Adam, AdamW, global-norm clipping, LR schedules.

Everything here is a pure function of arrays and pytrees, so it runs inside ``jit``,
``vmap`` and ``lax.scan``. The optimiser state is an ``AdamState`` pytree (step count and
the first and second moment estimates, each shaped like the parameters).

Update rule (Kingma & Ba, with AdamW's decoupled weight decay, Loshchilov & Hutter)::

    m_t = b1 m_{t-1} + (1 - b1) g_t           v_t = b2 v_{t-1} + (1 - b2) g_t^2
    m^_t = m_t / (1 - b1^t)                   v^_t = v_t / (1 - b2^t)
    p_t = p_{t-1} - lr (m^_t / (sqrt(v^_t) + eps) + weight_decay p_{t-1})

``weight_decay = 0`` is plain Adam.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass

PyTree = Any
ScheduleKind = Literal["constant", "linear", "cosine"]
SCHEDULE_KINDS: tuple[str, ...] = ("constant", "linear", "cosine")


def _finite(owner: str, field: str, value: float, lo: float, hi: float) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"{owner}.{field} must be a finite number in [{lo}, {hi}], got {value!r}")


@dataclasses.dataclass(frozen=True)
class AdamConfig:
    """Hyper-parameters of Adam / AdamW (``weight_decay > 0`` makes it AdamW).

    Attributes:
      b1: decay of the first-moment estimate, in [0, 1).
      b2: decay of the second-moment estimate, in [0, 1).
      eps: added to ``sqrt(v^)`` in the denominator.
      weight_decay: decoupled weight decay (multiplied by the learning rate), >= 0.
    """

    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    weight_decay: float = 0.0

    def __post_init__(self) -> None:
        _finite("AdamConfig", "b1", self.b1, 0.0, 1.0 - 1e-12)
        _finite("AdamConfig", "b2", self.b2, 0.0, 1.0 - 1e-12)
        _finite("AdamConfig", "eps", self.eps, 0.0, 1.0)
        _finite("AdamConfig", "weight_decay", self.weight_decay, 0.0, 1e3)


@pytree_dataclass
class AdamState:
    """Adam's state.

    Attributes:
      step: number of updates applied so far, int32 ``[]``.
      mu: first-moment estimate, a pytree shaped like the parameters.
      nu: second-moment estimate, a pytree shaped like the parameters.
    """

    step: jax.Array
    mu: PyTree
    nu: PyTree


def adam_init(params: PyTree) -> AdamState:
    """Zero moments shaped like ``params`` and a zero step count."""
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return AdamState(
        step=jnp.zeros((), jnp.int32), mu=zeros, nu=jax.tree_util.tree_map(jnp.zeros_like, params)
    )


def adam_step(
    params: PyTree,
    grads: PyTree,
    state: AdamState,
    lr: jax.Array | float,
    cfg: AdamConfig,
    step_scale: PyTree | None = None,
) -> tuple[PyTree, AdamState]:
    """One Adam / AdamW step.

    Args:
      params: current parameters (any pytree of float arrays).
      grads: gradient of the loss, same structure and shapes as ``params``.
      state: the optimiser state from ``adam_init`` or a previous step.
      lr: learning rate, a float or a ``[]`` array (may be traced: schedules, KL-adaptive).
      cfg: the static hyper-parameters.
      step_scale: ``None``, or a multiplier of each leaf's step, same structure as
        ``params`` (leaves ``[]`` or broadcastable). The moments follow ``grads`` whatever
        the scale, so a leaf held still (scale 0) while its gradient is real starts moving
        with moments of that gradient, at steps of about ``lr``. Held still by a zero
        gradient instead, its moments would start from zero late in the shared step count
        and its first steps would be 2-4.4x ``lr`` after 600 held steps (its second moment is
        bias-corrected by a step count it never had).

    Returns:
      ``(new_params, new_state)``.
    """
    step = state.step + 1
    t = step.astype(jnp.float32)
    mu = jax.tree_util.tree_map(lambda m, g: cfg.b1 * m + (1.0 - cfg.b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(
        lambda v, g: cfg.b2 * v + (1.0 - cfg.b2) * jnp.square(g), state.nu, grads
    )
    corr1 = 1.0 - cfg.b1**t
    corr2 = 1.0 - cfg.b2**t

    def _apply(p: jax.Array, m: jax.Array, v: jax.Array, scale: Any = None) -> jax.Array:
        direction = (m / corr1) / (jnp.sqrt(v / corr2) + cfg.eps)
        if cfg.weight_decay:
            direction = direction + cfg.weight_decay * p
        if scale is not None:
            direction = scale * direction
        return p - lr * direction

    scales = () if step_scale is None else (step_scale,)
    new_params = jax.tree_util.tree_map(_apply, params, mu, nu, *scales)
    return new_params, AdamState(step=step, mu=mu, nu=nu)


def global_norm(tree: PyTree) -> jax.Array:
    """Euclidean norm of all leaves of ``tree`` taken together, ``[]``."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves))


def clip_by_global_norm(grads: PyTree, max_norm: float) -> tuple[PyTree, jax.Array]:
    """Scale ``grads`` so that their global norm is at most ``max_norm``.

    Returns:
      ``(clipped_grads, norm_before_clipping [])``. Gradients whose norm is already below
      ``max_norm`` are returned unchanged.
    """
    norm = global_norm(grads)
    scale = jnp.where(norm < max_norm, 1.0, max_norm / jnp.maximum(norm, 1e-30))
    return jax.tree_util.tree_map(lambda g: g * scale.astype(g.dtype), grads), norm


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """A learning-rate schedule over ``total_steps`` steps.

    Attributes:
      kind: ``constant`` (always ``init_value``), ``linear`` (``init_value`` to
        ``end_value``), or ``cosine`` (half cosine from ``init_value`` to ``end_value``).
      init_value: learning rate at step 0, > 0.
      end_value: learning rate at and after ``total_steps`` (ignored by ``constant``).
      total_steps: schedule length, >= 1.
    """

    kind: ScheduleKind = "constant"
    init_value: float = 3e-4
    end_value: float = 0.0
    total_steps: int = 1

    def __post_init__(self) -> None:
        if self.kind not in SCHEDULE_KINDS:
            raise ConfigError(
                f"ScheduleConfig.kind must be one of {SCHEDULE_KINDS}, got {self.kind!r}"
            )
        _finite("ScheduleConfig", "init_value", self.init_value, 1e-12, 10.0)
        _finite("ScheduleConfig", "end_value", self.end_value, 0.0, 10.0)
        if (
            not isinstance(self.total_steps, int)
            or isinstance(self.total_steps, bool)
            or self.total_steps < 1
        ):
            raise ConfigError(
                f"ScheduleConfig.total_steps must be an integer >= 1, got {self.total_steps!r}"
            )


def schedule_value(cfg: ScheduleConfig, step: jax.Array | int) -> jax.Array:
    """Learning rate of ``cfg`` at ``step`` (an int or a traced int ``[]``), float32 ``[]``."""
    frac = jnp.clip(jnp.asarray(step, jnp.float32) / cfg.total_steps, 0.0, 1.0)
    if cfg.kind == "constant":
        return jnp.asarray(cfg.init_value, jnp.float32)
    if cfg.kind == "linear":
        return jnp.asarray(cfg.init_value + (cfg.end_value - cfg.init_value) * frac, jnp.float32)
    cos = 0.5 * (1.0 + jnp.cos(jnp.pi * frac))
    return jnp.asarray(cfg.end_value + (cfg.init_value - cfg.end_value) * cos, jnp.float32)


def kl_adaptive_lr(
    lr: jax.Array | float,
    kl: jax.Array | float,
    target_kl: float,
    min_lr: float,
    max_lr: float,
    factor: float = 1.5,
) -> jax.Array:
    """KL-adaptive learning rate (the rule of rsl_rl / legged_gym PPO).

    ``lr / factor`` if ``kl > 2 target_kl``, ``lr * factor`` if ``kl < target_kl / 2``,
    else ``lr``; the result is clipped to ``[min_lr, max_lr]``. All ``[]``.
    """
    lr = jnp.asarray(lr, jnp.float32)
    lr = jnp.where(
        kl > 2.0 * target_kl, lr / factor, jnp.where(kl < 0.5 * target_kl, lr * factor, lr)
    )
    return jnp.clip(lr, min_lr, max_lr)
