"""Networks as pure ``init`` / ``apply`` functions over parameter pytrees (no flax).

* ``MLPConfig`` + ``mlp_init`` / ``mlp_apply``: a dense stack, orthogonal or LeCun-normal
  init, ELU / tanh / ReLU hidden activations, linear output.
* Gaussian policy (``PolicyConfig``, ``policy_init``, ``policy_apply``): an MLP for the
  mean and a state-independent log-std vector; ``gaussian_log_prob``, ``gaussian_entropy``
  and ``gaussian_sample`` work on any ``(mean, log_std)``.
* Value function (``value_init``, ``value_apply``): an MLP with a scalar output.
* Student (``StudentConfig``, ``student_init``, ``student_apply``): a history encoder (MLP
  over the flattened ``[history_len, frame_size]`` history, or a 1-D convolution over time)
  whose latent feeds an estimator head (e.g. frame drift pos 3 + rot6d 6 + height 1) and,
  with the current observation and the estimate, a Gaussian policy.

Parameters are plain pytrees (tuples of ``DenseParams`` and dataclasses), so they can be
vmapped over seeds, saved leaf by leaf and exported to NumPy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Literal

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass

Activation = Literal["elu", "tanh", "relu"]
ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "elu": jax.nn.elu,
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
}
InitKind = Literal["orthogonal", "lecun"]
INIT_KINDS: tuple[str, ...] = ("orthogonal", "lecun")
EncoderKind = Literal["mlp", "conv"]
ENCODER_KINDS: tuple[str, ...] = ("mlp", "conv")

_LOG_2PI = math.log(2.0 * math.pi)


def _check_pos_int(owner: str, field: str, value: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ConfigError(f"{owner}.{field} must be an integer >= 1, got {value!r}")


def _check_sizes(owner: str, field: str, value: tuple[int, ...]) -> None:
    if not isinstance(value, tuple) or not all(
        isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value
    ):
        raise ConfigError(f"{owner}.{field} must be a tuple of integers >= 1, got {value!r}")


def _check_choice(owner: str, field: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{owner}.{field} must be one of {choices}, got {value!r}")


# ----------------------------------------------------------------------------- dense / MLP


@pytree_dataclass
class DenseParams:
    """One affine layer ``y = x @ w + b``: ``w [in, out]``, ``b [out]``."""

    w: jax.Array
    b: jax.Array


MLPParams = tuple[DenseParams, ...]


def mlp_params(weights: Sequence[ArrayLike], biases: Sequence[ArrayLike]) -> MLPParams:
    """float32 ``MLPParams`` of per-layer ``w [in, out]`` / ``b [out]`` arrays (an exported
    npz's layers, ``NumpyPolicy.weights`` / ``biases``, back into the training pytree)."""
    return tuple(
        DenseParams(w=jnp.asarray(w, jnp.float32), b=jnp.asarray(b, jnp.float32))
        for w, b in zip(weights, biases, strict=True)
    )


@dataclasses.dataclass(frozen=True)
class MLPConfig:
    """A dense network ``in_size -> hidden... -> out_size`` (linear output layer).

    Attributes:
      in_size: input features.
      hidden: hidden layer widths (may be empty: a single affine map).
      out_size: output features.
      activation: hidden activation, one of ``elu``, ``tanh``, ``relu``.
      init: ``orthogonal`` (gain sqrt(2) for hidden layers) or ``lecun`` (normal,
        variance 1 / fan_in); biases start at zero.
      final_scale: multiplies the output layer's initial weights (e.g. 0.01 for a policy
        mean, 1.0 for a value head).
    """

    in_size: int
    hidden: tuple[int, ...]
    out_size: int
    activation: Activation = "elu"
    init: InitKind = "orthogonal"
    final_scale: float = 1.0

    def __post_init__(self) -> None:
        _check_pos_int("MLPConfig", "in_size", self.in_size)
        _check_sizes("MLPConfig", "hidden", self.hidden)
        _check_pos_int("MLPConfig", "out_size", self.out_size)
        _check_choice("MLPConfig", "activation", self.activation, tuple(ACTIVATIONS))
        _check_choice("MLPConfig", "init", self.init, INIT_KINDS)


def _init_weight(key: jax.Array, fan_in: int, fan_out: int, kind: str, gain: float) -> jax.Array:
    if kind == "orthogonal":
        return jax.nn.initializers.orthogonal(scale=gain)(key, (fan_in, fan_out), jnp.float32)
    return gain * jax.random.normal(key, (fan_in, fan_out), jnp.float32) / jnp.sqrt(fan_in)


def dense_init(
    key: jax.Array, in_size: int, out_size: int, init: InitKind = "orthogonal", gain: float = 1.0
) -> DenseParams:
    """One layer: weights ``[in_size, out_size]`` by ``init`` times ``gain``, zero bias."""
    return DenseParams(
        w=_init_weight(key, in_size, out_size, init, gain), b=jnp.zeros((out_size,), jnp.float32)
    )


def mlp_init(key: jax.Array, cfg: MLPConfig) -> MLPParams:
    """Parameters of ``cfg``: a tuple of ``len(cfg.hidden) + 1`` ``DenseParams``."""
    sizes = (cfg.in_size, *cfg.hidden, cfg.out_size)
    keys = jax.random.split(key, len(sizes) - 1)
    hidden_gain = math.sqrt(2.0) if cfg.init == "orthogonal" else 1.0
    layers = []
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:], strict=True)):
        last = i == len(sizes) - 2
        layers.append(
            dense_init(k, n_in, n_out, cfg.init, cfg.final_scale if last else hidden_gain)
        )
    return tuple(layers)


def mlp_apply(cfg: MLPConfig, params: MLPParams, x: jax.Array) -> jax.Array:
    """``x [..., in_size] -> [..., out_size]``; hidden layers use ``cfg.activation``."""
    act = ACTIVATIONS[cfg.activation]
    for i, layer in enumerate(params):
        x = x @ layer.w + layer.b
        if i < len(params) - 1:
            x = act(x)
    return x


# ----------------------------------------------------------------------------- Gaussian


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, x: jax.Array) -> jax.Array:
    """Log-density of a diagonal Gaussian, summed over the last axis.

    Args:
      mean: ``[..., A]``.
      log_std: ``[..., A]`` or ``[A]`` (broadcast against ``mean``).
      x: ``[..., A]``.

    Returns:
      ``[...]``.
    """
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * jnp.square(z) - log_std - 0.5 * _LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian: ``sum(log_std + 0.5 log(2 pi e))`` over ``[..., A]``."""
    return jnp.sum(log_std + 0.5 * (_LOG_2PI + 1.0), axis=-1)


def gaussian_sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """A reparameterised sample ``mean + exp(log_std) * eps``, shaped like ``mean``."""
    eps = jax.random.normal(key, jnp.shape(mean), jnp.result_type(mean))
    return mean + jnp.exp(log_std) * eps


# ----------------------------------------------------------------------------- actor-critic


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """A Gaussian policy with an MLP mean and a state-independent log-std.

    Attributes:
      obs_size: observation features.
      action_size: action dimensions.
      hidden: hidden widths of the mean MLP.
      activation: hidden activation.
      init: weight init kind (see ``MLPConfig``).
      init_log_std: initial value of every log-std entry.
      mean_scale: initial scale of the mean's output layer (small keeps early actions
        near zero).
    """

    obs_size: int
    action_size: int
    hidden: tuple[int, ...] = (256, 128, 64)
    activation: Activation = "elu"
    init: InitKind = "orthogonal"
    init_log_std: float = 0.0
    mean_scale: float = 0.01

    def __post_init__(self) -> None:
        # The MLP config validates sizes, activation and init.
        _ = self.mean_mlp

    @property
    def mean_mlp(self) -> MLPConfig:
        """The mean network's ``MLPConfig``."""
        return MLPConfig(
            self.obs_size,
            self.hidden,
            self.action_size,
            self.activation,
            self.init,
            self.mean_scale,
        )


@pytree_dataclass
class PolicyParams:
    """Gaussian policy parameters: ``mean`` MLP and ``log_std [A]``."""

    mean: MLPParams
    log_std: jax.Array


def policy_init(key: jax.Array, cfg: PolicyConfig) -> PolicyParams:
    """Initial policy parameters."""
    return PolicyParams(
        mean=mlp_init(key, cfg.mean_mlp),
        log_std=jnp.full((cfg.action_size,), cfg.init_log_std, jnp.float32),
    )


def policy_apply(
    cfg: PolicyConfig, params: PolicyParams, obs: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """``obs [..., O] -> (mean [..., A], log_std [..., A])`` (log-std broadcast)."""
    mean = mlp_apply(cfg.mean_mlp, params.mean, obs)
    return mean, jnp.broadcast_to(params.log_std, mean.shape)


@dataclasses.dataclass(frozen=True)
class ValueConfig:
    """A value MLP ``obs [..., O] -> [...]``."""

    obs_size: int
    hidden: tuple[int, ...] = (256, 128, 64)
    activation: Activation = "elu"
    init: InitKind = "orthogonal"

    def __post_init__(self) -> None:
        _ = self.mlp

    @property
    def mlp(self) -> MLPConfig:
        """The value network's ``MLPConfig`` (one output, unit output scale)."""
        return MLPConfig(self.obs_size, self.hidden, 1, self.activation, self.init, 1.0)


def value_init(key: jax.Array, cfg: ValueConfig) -> MLPParams:
    """Initial value-network parameters."""
    return mlp_init(key, cfg.mlp)


def value_apply(cfg: ValueConfig, params: MLPParams, obs: jax.Array) -> jax.Array:
    """``obs [..., O] -> value [...]``."""
    return mlp_apply(cfg.mlp, params, obs)[..., 0]


# ----------------------------------------------------------------------------- student


@dataclasses.dataclass(frozen=True)
class StudentConfig:
    """A student policy with a history encoder and an estimator head.

    Inputs are the current observation ``[current_size]`` and a history
    ``[history_len, frame_size]`` (oldest first). The encoder maps the history to a latent
    ``[latent_size]``; the estimator head maps the latent to ``[estimate_size]`` (e.g. 10:
    frame drift position 3 + rot6d 6 + height 1); the policy mean sees
    ``concat(current, latent, estimate)``.

    Attributes:
      current_size: features of the current observation.
      history_len: history steps (e.g. 25).
      frame_size: features per history step.
      action_size: action dimensions.
      estimate_size: estimator output size; 0: no estimator head (the ablation), the
        policy mean sees ``concat(current, latent)``.
      encoder: ``mlp`` (over the flattened history) or ``conv`` (1-D over time).
      encoder_hidden: hidden widths of the MLP encoder (``mlp``) or of the dense layers
        after the convolutions (``conv``).
      conv_channels: output channels of each conv layer (``conv`` only).
      conv_kernel: kernel length of each conv layer (``conv`` only).
      conv_stride: stride of each conv layer (``conv`` only).
      latent_size: encoder output size.
      estimator_hidden: hidden widths of the estimator head.
      policy_hidden: hidden widths of the policy mean MLP.
      activation: hidden activation everywhere.
      init: weight init kind.
      init_log_std: initial log-std.
    """

    current_size: int
    history_len: int
    frame_size: int
    action_size: int
    estimate_size: int = 10
    encoder: EncoderKind = "mlp"
    encoder_hidden: tuple[int, ...] = (256, 128)
    conv_channels: tuple[int, ...] = (32, 32)
    conv_kernel: int = 5
    conv_stride: int = 2
    latent_size: int = 64
    estimator_hidden: tuple[int, ...] = (128, 64)
    policy_hidden: tuple[int, ...] = (256, 128, 64)
    activation: Activation = "elu"
    init: InitKind = "orthogonal"
    init_log_std: float = 0.0

    def __post_init__(self) -> None:
        name = "StudentConfig"
        for field in ("current_size", "history_len", "frame_size", "action_size"):
            _check_pos_int(name, field, getattr(self, field))
        for field in ("latent_size", "conv_kernel", "conv_stride"):
            _check_pos_int(name, field, getattr(self, field))
        e = self.estimate_size
        if not isinstance(e, int) or isinstance(e, bool) or e < 0:
            raise ConfigError(f"{name}.estimate_size must be an integer >= 0, got {e!r}")
        for field in ("encoder_hidden", "conv_channels", "estimator_hidden", "policy_hidden"):
            _check_sizes(name, field, getattr(self, field))
        _check_choice(name, "encoder", self.encoder, ENCODER_KINDS)
        _check_choice(name, "activation", self.activation, tuple(ACTIVATIONS))
        _check_choice(name, "init", self.init, INIT_KINDS)
        if self.encoder == "conv" and self.conv_out_len < 1:
            raise ConfigError(
                f"{name}.conv_kernel={self.conv_kernel} / conv_stride={self.conv_stride} leave "
                f"no output steps for history_len={self.history_len}"
            )

    @property
    def conv_out_len(self) -> int:
        """Time steps left after the ('valid') convolutions."""
        n = self.history_len
        for _ in self.conv_channels:
            n = (n - self.conv_kernel) // self.conv_stride + 1
        return n

    @property
    def encoder_mlp(self) -> MLPConfig:
        """Dense part of the encoder (after the convolutions when ``encoder == 'conv'``)."""
        if self.encoder == "mlp":
            in_size = self.history_len * self.frame_size
        else:
            in_size = self.conv_out_len * self.conv_channels[-1]
        return MLPConfig(
            in_size, self.encoder_hidden, self.latent_size, self.activation, self.init, 1.0
        )

    @property
    def estimator_mlp(self) -> MLPConfig:
        """The estimator head's ``MLPConfig``."""
        return MLPConfig(
            self.latent_size,
            self.estimator_hidden,
            self.estimate_size,
            self.activation,
            self.init,
            1.0,
        )

    @property
    def policy(self) -> PolicyConfig:
        """The Gaussian policy over ``concat(current, latent, estimate)``."""
        return PolicyConfig(
            obs_size=self.current_size + self.latent_size + self.estimate_size,
            action_size=self.action_size,
            hidden=self.policy_hidden,
            activation=self.activation,
            init=self.init,
            init_log_std=self.init_log_std,
        )


@pytree_dataclass
class ConvParams:
    """A 1-D convolution over time: ``w [kernel, in_channels, out_channels]``, ``b [out]``."""

    w: jax.Array
    b: jax.Array


@pytree_dataclass
class StudentParams:
    """Student parameters: conv layers (empty for an MLP encoder), encoder, estimator,
    policy."""

    conv: tuple[ConvParams, ...]
    encoder: MLPParams
    estimator: MLPParams
    policy: PolicyParams


@pytree_dataclass
class StudentOutput:
    """``student_apply`` output: ``mean``/``log_std [..., A]``, ``latent [..., L]``,
    ``estimate [..., E]``."""

    mean: jax.Array
    log_std: jax.Array
    latent: jax.Array
    estimate: jax.Array


def student_init(key: jax.Array, cfg: StudentConfig) -> StudentParams:
    """Initial student parameters."""
    k_conv, k_enc, k_est, k_pol = jax.random.split(key, 4)
    conv = []
    if cfg.encoder == "conv":
        in_ch = cfg.frame_size
        for k, out_ch in zip(
            jax.random.split(k_conv, len(cfg.conv_channels)), cfg.conv_channels, strict=True
        ):
            fan_in = cfg.conv_kernel * in_ch
            w = _init_weight(k, fan_in, out_ch, cfg.init, math.sqrt(2.0))
            conv.append(
                ConvParams(
                    w=w.reshape(cfg.conv_kernel, in_ch, out_ch),
                    b=jnp.zeros((out_ch,), jnp.float32),
                )
            )
            in_ch = out_ch
    return StudentParams(
        conv=tuple(conv),
        encoder=mlp_init(k_enc, cfg.encoder_mlp),
        estimator=mlp_init(k_est, cfg.estimator_mlp) if cfg.estimate_size else (),
        policy=policy_init(k_pol, cfg.policy),
    )


def _conv1d(x: jax.Array, layer: ConvParams, stride: int) -> jax.Array:
    """``x [B, T, C_in] -> [B, T', C_out]`` ('valid' padding)."""
    y = jax.lax.conv_general_dilated(
        x,
        layer.w,
        window_strides=(stride,),
        padding="VALID",
        dimension_numbers=("NWC", "WIO", "NWC"),
    )
    return y + layer.b


def student_encode(cfg: StudentConfig, params: StudentParams, history: jax.Array) -> jax.Array:
    """``history [..., history_len, frame_size] -> latent [..., latent_size]``."""
    batch_shape = history.shape[:-2]
    h = history.reshape((-1, cfg.history_len, cfg.frame_size))
    if cfg.encoder == "conv":
        act = ACTIVATIONS[cfg.activation]
        for layer in params.conv:
            h = act(_conv1d(h, layer, cfg.conv_stride))
    latent = mlp_apply(cfg.encoder_mlp, params.encoder, h.reshape((h.shape[0], -1)))
    return latent.reshape((*batch_shape, cfg.latent_size))


def student_estimate(cfg: StudentConfig, params: StudentParams, latent: jax.Array) -> jax.Array:
    """The estimator head: ``latent [..., Z] -> [..., estimate_size]`` (an empty
    ``[..., 0]`` for a student without the head)."""
    if not cfg.estimate_size:
        return jnp.zeros((*latent.shape[:-1], 0), latent.dtype)
    return mlp_apply(cfg.estimator_mlp, params.estimator, latent)


def student_apply(
    cfg: StudentConfig, params: StudentParams, current: jax.Array, history: jax.Array
) -> StudentOutput:
    """Run the student.

    Args:
      current: ``[..., current_size]``.
      history: ``[..., history_len, frame_size]``.

    Returns:
      ``StudentOutput`` with ``mean``/``log_std [..., A]``, ``latent [..., latent_size]``,
      ``estimate [..., estimate_size]``.
    """
    latent = student_encode(cfg, params, history)
    estimate = student_estimate(cfg, params, latent)
    mean, log_std = policy_apply(
        cfg.policy, params.policy, jnp.concatenate([current, latent, estimate], axis=-1)
    )
    return StudentOutput(mean=mean, log_std=log_std, latent=latent, estimate=estimate)
