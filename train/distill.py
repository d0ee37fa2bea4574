"""DAgger-style teacher-student distillation with PPO (paper Sec. IV-C).

The STUDENT acts in the student env (ASYNC-3PT); a FROZEN teacher (policy parameters and
its own observation normaliser, e.g. from a PPO teacher run) labels every visited state
from ``state.teacher_obs``. One minibatch loss::

    L = rl_coef * (L_clip - ent_coef * H) + vf_coef * L_value        (PPO, ppo.py's terms)
        + lambda_act(it) * L_act + lambda_se(it) * L_se               (imitation)

    L_act = mean_b ||mu_stu(o_b) - a_tea(o^tea_b)||^2          (student MEAN action)
    L_se  = w_pos mean_b ||p_hat - p||^2 + w_rot mean_b ||r6_hat - r6||^2
            + w_h mean_b (h_hat - h)^2                           (frame drift + height)

where ``a_tea`` is the teacher's mean action on its normalised teacher observation and the
estimator targets come from ``state.estimator`` (drift position ``[3]``, drift rot6d
``[6]``, base height ``[]``). The estimate is predicted by the student's estimator head
from the history features; it is a training signal only: it never transforms the plan, and
its input to the policy MLP is behind ``stop_gradient`` (``student_forward``), so the
estimator head gets gradients through ``lambda_se`` alone. ``lambda_act`` / ``lambda_se``
can be annealed linearly over iterations (``weights_at``).

"student-scratch" (the paper's RL-only ASYNC-3PT baseline) is the same student with
``lambda_act = lambda_se = 0`` (``student_scratch_config``); it may run with
``teacher=None`` (no teacher run needed).

Structure mirrors ``ppo.py`` so one host runner can drive either::

    state = init(cfg, env, teacher, key)
    state, batch, stats = rollout(cfg, env, teacher, state)
    state, metrics = update(cfg, env, state, batch)
    state, metrics = train_iteration(cfg, env, teacher, state)
    train = make_distill_train(cfg, env, teacher)           # train(key), jit/vmap-able
    iteration = make_distill_iteration(cfg, env, teacher)   # jitted, donates its state

and shares its parts: the rollout loop and episode bookkeeping (``rollout_common``), the
pytrees it extends (``DistillTransition`` / ``DistillMinibatch`` / ``DistillLossParts``
are ``ppo.Transition`` / ``ppo.Minibatch`` / ``ppo.LossParts`` plus the labels and the
imitation terms), the PPO terms of the loss (``ppo.loss_parts``), GAE
(``ppo.flat_minibatch``), the update metrics (``ppo.UpdateMetrics``), ``ppo.sgd_epochs``,
``ppo.initial_lr`` and ``ppo.unalias``. ``loss_parts`` / ``total_loss`` are in turn the
loss of each Decoupled module and the base of post-training's. The frozen teacher acts
through ``inference.make_inference_fn``.

The student observation is one flat vector ``[head, history, tail]``; ``ObsLayout`` says
where the history sits (TrackingEnv: ``head`` = proprioception 64, ``history`` = 25 x 64
proprioceptions then 25 x 29 actions, ``tail`` = time index 1 + task 540 + 18).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mjx_async.errors import ConfigError
from mjx_async.numpy_policy import NORMALIZER_EPS, NumpyPolicy
from mjx_async.pytree import fields_of, pytree_dataclass, static_field
from mjx_async.train import networks as nets
from mjx_async.train import optim, ppo, rollout_common, sharding
from mjx_async.train.env_protocol import Env, env_data, env_with_data, init_reset_sampler
from mjx_async.train.normalizer import (
    NormalizerState,
    normalize,
    normalizer_from_moments,
    normalizer_init,
    normalizer_update,
)

#: Estimator output: frame drift position (3) + rot6d (6) + base height (1).
ESTIMATE_SIZE = 10

# ----------------------------------------------------------------------------- obs layout


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Where the history sits in a flat student observation ``[head, history, tail]``.

    The history part is ``len(history_blocks)`` blocks, each ``[history_len, width]``
    flattened row-major and stored one after the other (TrackingEnv: the proprioception
    history ``[25, 64]`` then the action history ``[25, 29]``).

    Attributes:
      head_size: features before the history.
      history_len: history steps ``L``.
      history_blocks: per-step width of each block.
      tail_size: features after the history.
    """

    head_size: int
    history_len: int
    history_blocks: tuple[int, ...]
    tail_size: int

    def __post_init__(self) -> None:
        for field in ("head_size", "tail_size"):
            v = getattr(self, field)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"ObsLayout.{field} must be an integer >= 0, got {v!r}")
        if not isinstance(self.history_len, int) or self.history_len < 1:
            raise ConfigError(f"ObsLayout.history_len must be >= 1, got {self.history_len!r}")
        blocks = self.history_blocks
        if not (
            isinstance(blocks, tuple)
            and blocks
            and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in blocks)
        ):
            raise ConfigError(
                f"ObsLayout.history_blocks must be a non-empty tuple of integers >= 1, "
                f"got {blocks!r}"
            )
        if self.current_size < 1:
            raise ConfigError("ObsLayout.head_size + tail_size must be >= 1")

    @property
    def frame_size(self) -> int:
        """Features per history step (sum of the block widths)."""
        return sum(self.history_blocks)

    @property
    def current_size(self) -> int:
        """Features of the current (non-history) observation, ``head + tail``."""
        return self.head_size + self.tail_size

    @property
    def size(self) -> int:
        """Total flat observation size."""
        return self.current_size + self.history_len * self.frame_size


def split_obs(layout: ObsLayout, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``obs [..., O] -> (current [..., head + tail], history [..., L, frame_size])``."""
    lead = obs.shape[:-1]
    L = layout.history_len
    head = obs[..., : layout.head_size]
    start = layout.head_size
    blocks = []
    for w in layout.history_blocks:
        blocks.append(obs[..., start : start + L * w].reshape((*lead, L, w)))
        start += L * w
    tail = obs[..., start:]
    return jnp.concatenate([head, tail], axis=-1), jnp.concatenate(blocks, axis=-1)


def obs_layout(env: Any) -> ObsLayout:
    """The student observation layout of ``env``.

    An env may declare it as ``env.student_obs_layout``; otherwise it is derived from a
    ``TrackingEnv``'s observation terms (``history`` term, ``config.history_len``).

    Raises:
      ConfigError: the env's observation has no history.
    """
    declared = getattr(env, "student_obs_layout", None)
    if declared is not None:
        layout = declared
    else:
        terms = getattr(env, "obs_terms", None)
        if terms is None or "history" not in terms:
            raise ConfigError(
                f"env {type(env).__name__} has no student observation history (obs_terms="
                f"{terms!r}); the student needs the 'async3pt' env or a student_obs_layout"
            )
        from mjx_async.envs.observations import OBS_TERMS

        i = terms.index("history")
        J = int(env.num_joints)
        layout = ObsLayout(
            head_size=sum(OBS_TERMS[n].size(env) for n in terms[:i]),
            history_len=int(env.config.history_len),
            history_blocks=(2 * J + 6, J),
            tail_size=sum(OBS_TERMS[n].size(env) for n in terms[i + 1 :]),
        )
    if layout.size != env.observation_size:
        raise ConfigError(
            f"ObsLayout size {layout.size} != env {type(env).__name__}.observation_size "
            f"{env.observation_size}"
        )
    return layout


def estimator_targets(estimator: Any) -> jax.Array:
    """``EstimatorTarget`` (drift_pos ``[..., 3]``, drift_rot6d ``[..., 6]``,
    base_height_m ``[...]``) -> ``[..., 10]``."""
    return jnp.concatenate(
        [estimator.drift_pos, estimator.drift_rot6d, estimator.base_height_m[..., None]],
        axis=-1,
    ).astype(jnp.float32)


# ----------------------------------------------------------------------------- teacher


@pytree_dataclass
class Teacher:
    """A frozen Gaussian teacher acting (by its mean) on its normalised teacher observation.

    Attributes:
      params: policy parameters.
      normalizer: the teacher's own observation statistics (frozen).
      config: its ``PolicyConfig`` (static).
      normalize_obs: whether the teacher was trained on normalised observations (static).
      obs_clip: clip of normalised observations (static).
    """

    params: nets.PolicyParams
    normalizer: NormalizerState
    config: nets.PolicyConfig = static_field()
    normalize_obs: bool = static_field(default=True)
    obs_clip: float = static_field(default=5.0)


def teacher_from_ppo(
    cfg: ppo.PPOConfig, state: ppo.TrainState, observation_size: int, action_size: int
) -> Teacher:
    """The frozen teacher of a PPO run: its policy and normaliser (``observation_size`` is
    the teacher env's, e.g. ``env.teacher_observation_size``)."""
    net = ppo.network_config(cfg, observation_size, action_size)
    return Teacher(
        params=state.params.policy,
        normalizer=state.normalizer,
        config=net.policy,
        normalize_obs=cfg.normalize_obs,
        obs_clip=cfg.obs_clip,
    )


def teacher_from_export(
    policy: NumpyPolicy,
    observation_size: int,
    action_size: int,
    source: str = "the exported teacher",
) -> Teacher:
    """The frozen teacher of an exported teacher npz (``mjx-async export`` of a PPO run).

    ``policy`` is the file loaded by ``mjx_async.numpy_policy.NumpyPolicy.load`` (``source``
    names it in errors). The export holds the mean MLP, the log-std and the normaliser's
    mean and variance, all the teacher acts on; the normaliser comes back as ``count = 1``
    and ``m2 = var``, so it normalises as the run's own statistics do, to float rounding
    (teacher 2431's actions agree to 3e-7 of their size).

    Raises:
      ConfigError: a student export, or sizes or normaliser settings that do not fit.
    """
    if policy.kind != "mlp":
        raise ConfigError(
            f"{source}: a {policy.kind!r} export cannot be a distillation teacher; export "
            f"the PPO teacher run (`mjx-async export TEACHER_RUN --out teacher.npz`)"
        )
    if policy.obs_size != observation_size or policy.action_size != action_size:
        raise ConfigError(
            f"{source}: the exported teacher takes {policy.obs_size} observations and gives "
            f"{policy.action_size} actions; the env's teacher observation has "
            f"{observation_size} and its action {action_size}"
        )
    if not math.isclose(policy.obs_eps, NORMALIZER_EPS, rel_tol=1e-6):
        raise ConfigError(
            f"{source}: obs_eps {policy.obs_eps} differs from the {NORMALIZER_EPS} with which "
            f"the teacher's observations are normalised"
        )
    hidden = tuple(int(w.shape[1]) for w in policy.weights[:-1])
    config = nets.PolicyConfig(observation_size, action_size, hidden, policy.activation)
    mean = nets.mlp_params(policy.weights, policy.biases)
    return Teacher(
        params=nets.PolicyParams(mean=mean, log_std=jnp.asarray(policy.log_std, jnp.float32)),
        normalizer=normalizer_from_moments(policy.obs_mean, policy.obs_var),
        config=config,
        normalize_obs=bool(policy.obs_normalize),
        obs_clip=float(policy.obs_clip),
    )


def random_teacher(
    key: jax.Array,
    observation_size: int,
    action_size: int,
    hidden: tuple[int, ...] = (32, 32),
    mean_scale: float = 1.0,
) -> Teacher:
    """A randomly initialised teacher with empty (identity) statistics (tests, smoke runs)."""
    config = nets.PolicyConfig(observation_size, action_size, hidden, mean_scale=mean_scale)
    return Teacher(
        params=nets.policy_init(key, config),
        normalizer=normalizer_init(observation_size),
        config=config,
    )


def teacher_action(teacher: Teacher, teacher_obs: jax.Array) -> jax.Array:
    """The teacher's mean action ``[..., A]`` from raw ``teacher_obs [..., O_tea]``
    (no gradient): ``inference.make_inference_fn`` of its policy and frozen normaliser."""
    # inference imports this module (the student kinds): import it when first called
    from mjx_async.train.inference import frozen_mean_action

    return frozen_mean_action(teacher, teacher_obs)


# ----------------------------------------------------------------------------- config


def _check_weight(field: str, value: Any) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and 0.0 <= value <= 1e6):
        raise ConfigError(
            f"DistillConfig.{field} must be a finite number in [0, 1e6], got {value!r}"
        )


@dataclasses.dataclass(frozen=True)
class StudentArch:
    """The student network's architecture (sizes come from the env; see
    ``nets.StudentConfig`` for the fields)."""

    encoder: nets.EncoderKind = "mlp"
    encoder_hidden: tuple[int, ...] = (256, 128)
    conv_channels: tuple[int, ...] = (32, 32)
    conv_kernel: int = 5
    conv_stride: int = 2
    latent_size: int = 64
    estimator_hidden: tuple[int, ...] = (128, 64)
    policy_hidden: tuple[int, ...] = (256, 128, 64)
    activation: nets.Activation = "elu"
    init: nets.InitKind = "orthogonal"
    init_log_std: float = 0.0
    #: The frame-drift / height estimator head (off: the "w.o. estimator" ablation, no
    #: head, no estimate in the policy input and no ``L_se``).
    estimator: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.estimator, bool):
            raise ConfigError(f"StudentArch.estimator must be a bool, got {self.estimator!r}")
        # Validate everything but the sizes through a dummy StudentConfig.
        try:
            self.network(ObsLayout(1, 1024, (1,), 0), 1)
        except ConfigError as e:
            raise ConfigError(str(e).replace("StudentConfig", "StudentArch")) from e

    def network(self, layout: ObsLayout, action_size: int) -> nets.StudentConfig:
        """The ``StudentConfig`` for ``layout`` and ``action_size``."""
        return nets.StudentConfig(
            current_size=layout.current_size,
            history_len=layout.history_len,
            frame_size=layout.frame_size,
            action_size=action_size,
            estimate_size=ESTIMATE_SIZE if self.estimator else 0,
            encoder=self.encoder,
            encoder_hidden=self.encoder_hidden,
            conv_channels=self.conv_channels,
            conv_kernel=self.conv_kernel,
            conv_stride=self.conv_stride,
            latent_size=self.latent_size,
            estimator_hidden=self.estimator_hidden,
            policy_hidden=self.policy_hidden,
            activation=self.activation,
            init=self.init,
            init_log_std=self.init_log_std,
        )


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """Distillation hyper-parameters (frozen; validated on construction).

    Attributes:
      ppo: the PPO part (rollout sizes, iterations, epochs, minibatches, GAE, clipping,
        learning rate and schedule, normaliser; ``value_hidden`` sizes the critic).
        ``policy_hidden`` / ``init_log_std`` of it are unused: see ``student``.
      lambda_act: action-distillation weight (at ``anneal_start``).
      lambda_act_end: final ``lambda_act`` of the linear anneal, or ``None`` (constant).
      lambda_se: state-estimation weight (at ``anneal_start``).
      lambda_se_end: final ``lambda_se``, or ``None`` (constant).
      anneal_start: iteration where the anneal begins.
      anneal_iterations: iterations over which the weights go linearly to their end
        values; ``None``: until ``ppo.num_iterations``.
      rl_coef: weight of the PPO surrogate and entropy terms (0: pure DAgger; the value
        loss is always trained with ``ppo.vf_coef``).
      frame_pos_weight: weight of the drift position error in ``L_se``.
      frame_rot_weight: weight of the drift rot6d error in ``L_se``.
      height_weight: weight of the base height error in ``L_se``.
      log_std_from_teacher: start the student's action log-std at the teacher's learned one
        (``init``; needs a teacher, else ``student.init_log_std`` is used). A student that
        explores with the PPO default std of 1 while the teacher acts with ~0.35 visits
        falling states the teacher never labelled well (66-step episodes in a CPU
        comparison, docs/log/benchmarks_2026-12.md).
        Off by default, as in the runs saved before the field existed; the presets of the
        imitating student tasks turn it on.
      hold_log_std: keep the action log-std where ``init`` put it (the PPO terms get no
        gradient through it, so Adam leaves it unchanged; needs no weight decay): the
        exploration noise held fixed, at the teacher's with ``log_std_from_teacher``, else
        at ``student.init_log_std``. Off by default.
      student: the student architecture.
    """

    ppo: ppo.PPOConfig = dataclasses.field(default_factory=ppo.PPOConfig)
    lambda_act: float = 1.0
    lambda_act_end: float | None = None
    lambda_se: float = 1.0
    lambda_se_end: float | None = None
    anneal_start: int = 0
    anneal_iterations: int | None = None
    rl_coef: float = 1.0
    frame_pos_weight: float = 1.0
    frame_rot_weight: float = 1.0
    height_weight: float = 1.0
    log_std_from_teacher: bool = False
    hold_log_std: bool = False
    student: StudentArch = dataclasses.field(default_factory=StudentArch)

    def __post_init__(self) -> None:
        if not isinstance(self.ppo, ppo.PPOConfig):
            raise ConfigError(f"DistillConfig.ppo must be a PPOConfig, got {self.ppo!r}")
        if not isinstance(self.student, StudentArch):
            raise ConfigError(f"DistillConfig.student must be a StudentArch, got {self.student!r}")
        for field in (
            "lambda_act",
            "lambda_se",
            "rl_coef",
            "frame_pos_weight",
            "frame_rot_weight",
            "height_weight",
        ):
            _check_weight(field, getattr(self, field))
        for field in ("lambda_act_end", "lambda_se_end"):
            if getattr(self, field) is not None:
                _check_weight(field, getattr(self, field))
        for field, lo in (("anneal_start", 0), ("anneal_iterations", 1)):
            v = getattr(self, field)
            if v is None and field == "anneal_iterations":
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(f"DistillConfig.{field} must be an integer >= {lo}, got {v!r}")
        for field in ("log_std_from_teacher", "hold_log_std"):
            if not isinstance(getattr(self, field), bool):
                raise ConfigError(
                    f"DistillConfig.{field} must be true or false, got {getattr(self, field)!r}"
                )
        if self.hold_log_std and self.ppo.adam.weight_decay:
            raise ConfigError(
                "DistillConfig.hold_log_std holds the log-std by a zero gradient, which "
                f"weight decay ({self.ppo.adam.weight_decay!r}) would still move: set "
                "ppo.adam.weight_decay to 0 or hold_log_std to false"
            )

    @property
    def anneal_length(self) -> int:
        """Iterations of the linear anneal (at least 1)."""
        if self.anneal_iterations is not None:
            return self.anneal_iterations
        return max(self.ppo.num_iterations - self.anneal_start, 1)


def distill_config(**changes: Any) -> DistillConfig:
    """A fresh default distillation config; ``changes`` override any field."""
    return dataclasses.replace(DistillConfig(), **changes)


def student_scratch_config(**changes: Any) -> DistillConfig:
    """ "student-scratch": the same student trained by PPO alone (``lambda_act = lambda_se
    = 0``; the teacher is still passed but its labels get zero weight, and its log-std is
    not copied: nothing of the teacher reaches this baseline)."""
    base = DistillConfig(lambda_act=0.0, lambda_se=0.0, log_std_from_teacher=False)
    return dataclasses.replace(base, **changes)


def weights_at(cfg: DistillConfig, iteration: jax.Array | int) -> tuple[jax.Array, jax.Array]:
    """``(lambda_act, lambda_se)`` at ``iteration`` (float32 ``[]`` each).

    ``w(it) = start + (end - start) * clip((it - anneal_start) / anneal_length, 0, 1)``;
    a weight whose ``*_end`` is ``None`` stays at its start value.
    """
    it = jnp.asarray(iteration, jnp.float32)
    frac = jnp.clip((it - cfg.anneal_start) / cfg.anneal_length, 0.0, 1.0)

    def one(start: float, end: float | None) -> jax.Array:
        if end is None:
            return jnp.asarray(start, jnp.float32)
        return jnp.asarray(start, jnp.float32) + (end - start) * frac

    return one(cfg.lambda_act, cfg.lambda_act_end), one(cfg.lambda_se, cfg.lambda_se_end)


# ----------------------------------------------------------------------------- networks


@dataclasses.dataclass(frozen=True)
class StudentNetworks:
    """The student and critic configs of a ``DistillConfig`` for an env."""

    layout: ObsLayout
    student: nets.StudentConfig
    value: nets.ValueConfig


def network_config(cfg: DistillConfig, env: Any) -> StudentNetworks:
    """Student (over the split observation) and value (over the flat observation) configs."""
    layout = obs_layout(env)
    return StudentNetworks(
        layout=layout,
        student=cfg.student.network(layout, env.action_size),
        value=nets.ValueConfig(
            obs_size=env.observation_size,
            hidden=cfg.ppo.value_hidden,
            activation=cfg.ppo.activation,
            init=cfg.ppo.init,
        ),
    )


@pytree_dataclass
class StudentActorCriticParams:
    """Student (encoder, estimator, policy) and critic parameters."""

    student: nets.StudentParams
    value: nets.MLPParams


def student_forward(
    net: StudentNetworks, params: nets.StudentParams, obs: jax.Array
) -> nets.StudentOutput:
    """The student on flat (normalised) observations ``obs [..., O]``.

    Same values as ``nets.student_apply`` on the split observation, but the estimate enters
    the policy MLP behind ``stop_gradient``: the estimator head learns from ``L_se`` only.

    Returns:
      ``StudentOutput`` (``mean``/``log_std [..., A]``, ``latent [..., L]``,
      ``estimate [..., 10]``).
    """
    cfg = net.student
    current, history = split_obs(net.layout, obs)
    latent = nets.student_encode(cfg, params, history)
    estimate = nets.student_estimate(cfg, params, latent)
    policy_in = jnp.concatenate([current, latent, jax.lax.stop_gradient(estimate)], axis=-1)
    mean, log_std = nets.policy_apply(cfg.policy, params.policy, policy_in)
    return nets.StudentOutput(mean=mean, log_std=log_std, latent=latent, estimate=estimate)


# ----------------------------------------------------------------------------- losses


def action_loss(student_mean: jax.Array, teacher_act: jax.Array) -> jax.Array:
    """``L_act = mean_b ||a_stu - a_tea||^2``: ``[B, A], [B, A] -> []`` (sum over ``A``)."""
    return jnp.mean(jnp.sum(jnp.square(student_mean - teacher_act), axis=-1))


@pytree_dataclass
class EstimatorLoss:
    """``L_se`` and its parts (all ``[]``, unweighted parts)."""

    total: jax.Array
    frame_pos: jax.Array
    frame_rot: jax.Array
    height: jax.Array


def estimator_loss(
    estimate: jax.Array,
    target: jax.Array,
    pos_weight: float = 1.0,
    rot_weight: float = 1.0,
    height_weight: float = 1.0,
) -> EstimatorLoss:
    """Frame drift + height estimation loss.

    Args:
      estimate: ``[B, 10]`` = drift position 3, drift rot6d 6, base height 1.
      target: ``[B, 10]`` in the same layout (``estimator_targets``).
      pos_weight / rot_weight / height_weight: weights of the three parts.

    Returns:
      ``EstimatorLoss`` with ``frame_pos = mean_b ||dp||^2``, ``frame_rot = mean_b ||dr6||^2``,
      ``height = mean_b dh^2`` and ``total`` their weighted sum.
    """
    sq = jnp.square(estimate - target)
    pos = jnp.mean(jnp.sum(sq[..., 0:3], axis=-1))
    rot = jnp.mean(jnp.sum(sq[..., 3:9], axis=-1))
    height = jnp.mean(sq[..., 9])
    total = pos_weight * pos + rot_weight * rot + height_weight * height
    return EstimatorLoss(total=total, frame_pos=pos, frame_rot=rot, height=height)


# ----------------------------------------------------------------------------- pytrees


@pytree_dataclass
class DistillState:
    """Everything that changes during distillation (field names follow ``ppo.TrainState``).

    Attributes:
      params: student and critic parameters.
      opt_state: Adam state of ``params``.
      normalizer: the student's observation statistics (the teacher's are frozen).
      env_state: batched student env state (leading axis ``num_envs``).
      episode_return: ``[N]``. episode_length: ``[N]`` int32.
      lr: current learning rate ``[]``.
      iteration: completed iterations ``[]`` int32.
      env_steps: env steps taken ``[]`` int32 (``iteration * batch_size``; wraps past
        2^31, so a long-run host loop should count in Python ints).
      key: PRNG key.
      reset_sampler: the env's batch-level reset sampler (as ``ppo.TrainState``), ``None``
        for an env without one.
    """

    params: StudentActorCriticParams
    opt_state: optim.AdamState
    normalizer: NormalizerState
    env_state: Any
    episode_return: jax.Array
    episode_length: jax.Array
    lr: jax.Array
    iteration: jax.Array
    env_steps: jax.Array
    key: jax.Array
    reset_sampler: Any = None


@pytree_dataclass
class DistillTransition(ppo.Transition):
    """A rollout, time-major: ``ppo.Transition`` (the student's observations, actions,
    log-probabilities, values, rewards, ends and bootstrap values) plus the labels.

    Attributes:
      teacher_action: the teacher's label at each visited state ``[T, N, A]``.
      estimator_target: frame drift + height targets ``[T, N, 10]``.
    """

    teacher_action: jax.Array
    estimator_target: jax.Array


@pytree_dataclass
class DistillRolloutStats:
    """``rollout_common.RolloutStats`` (``ppo.RolloutStats``) plus the rollout-time
    imitation errors (all ``[]``).

    ``action_mse``: ``L_act`` of the student's mean at the visited states (before the
    update; 0 with ``teacher=None``); ``estimator_mse``: ``L_se`` (unit weights) likewise.
    ``reset_sampler``, ``reward_terms``, ``terminations``: as in ``RolloutStats``.
    """

    episode_return: jax.Array
    episode_length: jax.Array
    episodes: jax.Array
    reward: jax.Array
    action_mse: jax.Array
    estimator_mse: jax.Array
    reset_sampler: Any = None
    reward_terms: Any = None
    terminations: Any = None


@pytree_dataclass
class DistillMinibatch(ppo.Minibatch):
    """Flat samples for ``distill_loss`` (``[B, ...]``): ``ppo.Minibatch`` plus the
    labels ``teacher_action [B, A]`` and ``estimator_target [B, 10]``."""

    teacher_action: jax.Array
    estimator_target: jax.Array


@pytree_dataclass
class DistillLossParts(ppo.LossParts):
    """The terms of ``distill_loss`` (all ``[]``): PPO's (``ppo.LossParts``), the
    unweighted imitation terms and the imitation weights that the loss applied.

    Attributes:
      action_loss: ``L_act``.
      estimator_loss: ``L_se`` (its parts weighted by the config's part weights).
      frame_pos_loss / frame_rot_loss / height_loss: ``L_se``'s unweighted parts.
      lambda_act / lambda_se: the weights of ``L_act`` / ``L_se`` (``weights_at``).
    """

    action_loss: jax.Array
    estimator_loss: jax.Array
    frame_pos_loss: jax.Array
    frame_rot_loss: jax.Array
    height_loss: jax.Array
    lambda_act: jax.Array
    lambda_se: jax.Array


@pytree_dataclass
class DistillIterationMetrics:
    """One iteration's rollout statistics and update metrics (``ppo.UpdateMetrics`` with
    ``DistillLossParts``)."""

    rollout: DistillRolloutStats
    update: ppo.UpdateMetrics


# ----------------------------------------------------------------------------- steps


def check_env(env: Env, teacher: Teacher | None, cfg: DistillConfig | None = None) -> None:
    """Reject an env / teacher pair that does not fit (raises ``ConfigError``).

    ``teacher=None`` is allowed only for a config whose ``lambda_act`` stays 0 (e.g.
    ``student_scratch_config``); pass ``cfg`` to check that.
    """
    ppo.check_env(env)
    obs_layout(env)
    if teacher is None:
        if cfg is not None and (cfg.lambda_act != 0.0 or cfg.lambda_act_end not in (None, 0.0)):
            raise ConfigError(
                f"DistillConfig.lambda_act={cfg.lambda_act} (lambda_act_end="
                f"{cfg.lambda_act_end}) needs a teacher, got teacher=None"
            )
        return
    if teacher.config.action_size != env.action_size:
        raise ConfigError(
            f"teacher action_size {teacher.config.action_size} != env "
            f"{type(env).__name__}.action_size {env.action_size}"
        )
    tea_size = getattr(env, "teacher_observation_size", None)
    if tea_size is not None and teacher.config.obs_size != tea_size:
        raise ConfigError(
            f"teacher obs_size {teacher.config.obs_size} != env "
            f"{type(env).__name__}.teacher_observation_size {tea_size}"
        )


def _observe(cfg: DistillConfig, normalizer: NormalizerState, obs: jax.Array) -> jax.Array:
    if cfg.ppo.normalize_obs:
        return normalize(normalizer, obs, clip=cfg.ppo.obs_clip)
    return obs


def init(cfg: DistillConfig, env: Env, teacher: Teacher | None, key: jax.Array) -> DistillState:
    """Initial student / critic parameters, optimiser, normaliser and ``num_envs`` envs.

    With ``cfg.log_std_from_teacher`` and a teacher, the student's action log-std starts at
    the teacher's (``[A]``; its mean network is still freshly initialised).
    """
    net = network_config(cfg, env)
    key, k_stu, k_val, k_env = jax.random.split(key, 4)
    student = nets.student_init(k_stu, net.student)
    if cfg.log_std_from_teacher and teacher is not None:
        tea_log_std = jnp.asarray(teacher.params.log_std, jnp.float32)
        if tea_log_std.shape != student.policy.log_std.shape:
            raise ConfigError(
                f"teacher log_std shape {tea_log_std.shape} != student "
                f"{student.policy.log_std.shape} (DistillConfig.log_std_from_teacher)"
            )
        student = student.replace(policy=student.policy.replace(log_std=tea_log_std))
    params = StudentActorCriticParams(student=student, value=nets.value_init(k_val, net.value))
    return fresh_state(cfg, env, params, key, k_env)


def fresh_state(
    cfg: DistillConfig, env: Env, params: Any, key: jax.Array, k_env: jax.Array
) -> DistillState:
    """A distillation state at iteration 0 around ``params``: fresh Adam moments and
    normaliser, ``cfg.ppo.num_envs`` envs reset from ``k_env``, ``key`` for what follows."""
    n = cfg.ppo.num_envs
    return DistillState(
        params=params,
        opt_state=optim.adam_init(params),
        normalizer=normalizer_init(env.observation_size),
        env_state=jax.vmap(env.reset)(jax.random.split(k_env, n)),
        episode_return=jnp.zeros((n,), jnp.float32),
        episode_length=jnp.zeros((n,), jnp.int32),
        lr=jnp.asarray(cfg.ppo.learning_rate, jnp.float32),
        iteration=jnp.zeros((), jnp.int32),
        env_steps=jnp.zeros((), jnp.int32),
        key=key,
        reset_sampler=init_reset_sampler(env),
    )


def rollout(
    cfg: DistillConfig,
    env: Env,
    teacher: Teacher | None,
    state: DistillState,
    label: Callable[[Any], jax.Array] | None = None,
) -> tuple[DistillState, DistillTransition, DistillRolloutStats]:
    """Run the student (sampled actions) for ``num_steps`` steps; label every state.

    The teacher labels ``env_state.teacher_obs`` and the estimator target is
    ``env_state.estimator`` of the same state the student acted on. With
    ``teacher=None`` the action labels are zeros (only valid with ``lambda_act = 0``).
    ``label``: another labeller ``label(env_state) -> [N, A]`` in the teacher's place
    (post-training: the frozen pretrained policy on the student's own observation).
    The loop, PRNG use, env stepping and episode bookkeeping are the same as
    ``ppo.rollout``'s (``rollout_common.collect``: ``env.batch_step`` with
    ``state.reset_sampler`` when the env has a batch step).

    Returns:
      ``(state, batch [T, N, ...], stats)``.
    """
    net = network_config(cfg, env)
    params = state.params
    observe = functools.partial(_observe, cfg, state.normalizer)

    def act(key: jax.Array, es: Any) -> tuple[jax.Array, tuple[jax.Array, ...]]:
        raw_obs = es.obs
        obs = observe(raw_obs)
        out = student_forward(net, params.student, obs)
        action = nets.gaussian_sample(key, out.mean, out.log_std)
        log_prob = nets.gaussian_log_prob(out.mean, out.log_std, action)
        value = nets.value_apply(net.value, params.value, obs)
        if label is not None:
            tea = label(es)
        elif teacher is None:
            tea = jnp.zeros_like(out.mean)
        else:
            tea = teacher_action(teacher, es.teacher_obs)
        est_target = estimator_targets(es.estimator)
        act_err = jnp.sum(jnp.square(out.mean - tea), axis=-1)
        if teacher is None and label is None:
            act_err = jnp.zeros_like(act_err)
        if out.estimate.shape[-1]:
            est_err = jnp.sum(jnp.square(out.estimate - est_target), axis=-1)
        else:  # no estimator head
            est_err = jnp.zeros_like(act_err)
        return action, (obs, raw_obs, log_prob, value, tea, est_target, act_err, est_err)

    new_state, extras, steps, base = rollout_common.collect(
        state, env, act, cfg.ppo.num_steps, observe
    )
    obs, raw_obs, log_prob, value, tea, est, ae, ee = extras
    batch = DistillTransition(
        obs=obs,
        raw_obs=raw_obs,
        action=steps.action,
        log_prob=log_prob,
        value=value,
        reward=steps.reward,
        terminated=steps.terminated,
        truncated=steps.truncated,
        bootstrap_value=nets.value_apply(net.value, params.value, steps.final_obs),
        teacher_action=tea,
        estimator_target=est,
    )
    stats = DistillRolloutStats(
        episode_return=base.episode_return,
        episode_length=base.episode_length,
        episodes=base.episodes,
        reward=base.reward,
        action_mse=jnp.mean(ae),
        estimator_mse=jnp.mean(ee),
        reset_sampler=base.reset_sampler,
        reward_terms=base.reward_terms,
        terminations=base.terminations,
    )
    return new_state, batch, stats


def loss_parts(
    cfg: DistillConfig,
    net: StudentNetworks,
    params: StudentActorCriticParams,
    mb: DistillMinibatch,
    lambda_act: jax.Array | float,
    lambda_se: jax.Array | float,
) -> tuple[DistillLossParts, nets.StudentOutput, jax.Array]:
    """The terms of a student's loss on a minibatch ``[B, ...]``: the PPO terms
    (``ppo.loss_parts`` of the student's Gaussian and critic), ``L_act`` against
    ``mb.teacher_action`` and ``L_se`` against ``mb.estimator_target`` (0 without an
    estimator head), with the weights ``lambda_act`` / ``lambda_se``.

    Shared by ``distill_loss``, each Decoupled module (``decoupled.module_loss``) and
    post-training (``post.post_loss``, whose labels are ``pi_0``'s actions).

    Returns:
      ``(parts, out, log_prob)``: the terms, the student's ``StudentOutput`` on ``mb.obs``
      and the log-probability ``[B]`` of ``mb.action`` under it.
    """
    out = student_forward(net, params.student, mb.obs)
    # The mean is read by L_act, then the PPO terms (then post_loss's L_fk): the backward
    # pass adds the cotangents of its uses in reverse, so this order sets their rounding.
    act = action_loss(out.mean, mb.teacher_action)
    log_std = jax.lax.stop_gradient(out.log_std) if cfg.hold_log_std else out.log_std
    log_prob = nets.gaussian_log_prob(out.mean, log_std, mb.action)
    values = nets.value_apply(net.value, params.value, mb.obs)
    rl = ppo.loss_parts(cfg.ppo, mb, log_prob, values, log_std)
    if out.estimate.shape[-1]:
        se = estimator_loss(
            out.estimate,
            mb.estimator_target,
            cfg.frame_pos_weight,
            cfg.frame_rot_weight,
            cfg.height_weight,
        )
    else:  # a student without the estimator head has no L_se
        zero = jnp.zeros((), jnp.float32)
        se = EstimatorLoss(total=zero, frame_pos=zero, frame_rot=zero, height=zero)
    parts = DistillLossParts(
        **fields_of(rl),
        action_loss=act,
        estimator_loss=se.total,
        frame_pos_loss=se.frame_pos,
        frame_rot_loss=se.frame_rot,
        height_loss=se.height,
        lambda_act=jnp.asarray(lambda_act, jnp.float32),
        lambda_se=jnp.asarray(lambda_se, jnp.float32),
    )
    return parts, out, log_prob


def total_loss(cfg: DistillConfig, parts: DistillLossParts) -> jax.Array:
    """``rl_coef * (L_clip - ent_coef * H) + vf_coef * L_value + lambda_act * L_act
    + lambda_se * L_se`` of ``parts`` (the module docstring's ``L``)."""
    p = cfg.ppo
    return (
        cfg.rl_coef * (parts.policy_loss - p.ent_coef * parts.entropy)
        + p.vf_coef * parts.value_loss
        + parts.lambda_act * parts.action_loss
        + parts.lambda_se * parts.estimator_loss
    )


def distill_loss(
    cfg: DistillConfig,
    net: StudentNetworks,
    params: StudentActorCriticParams,
    mb: DistillMinibatch,
    lambda_act: jax.Array | float,
    lambda_se: jax.Array | float,
) -> tuple[jax.Array, DistillLossParts]:
    """Total loss of one minibatch ``[M, ...]`` (``total_loss``) and its parts
    (``loss_parts``)."""
    parts, _, _ = loss_parts(cfg, net, params, mb, lambda_act, lambda_se)
    return total_loss(cfg, parts), parts


def flat_minibatch(cfg: DistillConfig, batch: DistillTransition) -> DistillMinibatch:
    """GAE over a rollout ``[T, N, ...]``, then its samples flattened to ``[T * N, ...]``
    (``ppo.flat_minibatch`` and the labels)."""

    def flat(x: jax.Array) -> jax.Array:
        return x.reshape((cfg.ppo.batch_size, *x.shape[2:]))

    return DistillMinibatch(
        **fields_of(ppo.flat_minibatch(cfg.ppo, batch)),
        teacher_action=flat(batch.teacher_action),
        estimator_target=flat(batch.estimator_target),
    )


def update(
    cfg: DistillConfig,
    env: Env,
    state: DistillState,
    batch: DistillTransition,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[DistillState, ppo.UpdateMetrics]:
    """GAE, then ``num_epochs`` x ``num_minibatches`` Adam steps on ``distill_loss``.

    ``lambda_act`` / ``lambda_se`` are ``weights_at(cfg, state.iteration)``; the learning
    rate follows ``cfg.ppo.lr_schedule`` as in ``ppo.update``. Touches neither the
    normaliser nor the envs. ``mesh``: split each minibatch across its devices.
    """
    p = cfg.ppo
    net = network_config(cfg, env)
    flat = flat_minibatch(cfg, batch)
    lam_act, lam_se = weights_at(cfg, state.iteration)
    grad_fn = jax.value_and_grad(
        lambda prm, mb: distill_loss(cfg, net, prm, mb, lam_act, lam_se), has_aux=True
    )
    key, k_epochs = jax.random.split(state.key)
    params, opt_state, lr, metrics = ppo.sgd_epochs(
        p,
        grad_fn,
        ppo.UpdateMetrics,
        state.params,
        state.opt_state,
        ppo.initial_lr(p, state.iteration, state.lr),
        flat,
        k_epochs,
        mesh,
    )
    return state.replace(params=params, opt_state=opt_state, lr=lr, key=key), metrics


def train_iteration(
    cfg: DistillConfig,
    env: Env,
    teacher: Teacher | None,
    state: DistillState,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[DistillState, DistillIterationMetrics]:
    """Rollout with labels, distillation update, then the student normaliser update.

    ``mesh``: the data-parallel mesh the state is split over (``train.sharding``), or
    ``None`` on one device.
    """
    state, batch, stats = rollout(cfg, env, teacher, state)
    state, metrics = update(cfg, env, state, batch, mesh)
    if cfg.ppo.normalize_obs:
        state = state.replace(normalizer=normalizer_update(state.normalizer, batch.raw_obs))
    state = state.replace(
        iteration=state.iteration + 1, env_steps=state.env_steps + cfg.ppo.batch_size
    )
    return state, DistillIterationMetrics(rollout=stats, update=metrics)


def make_distill_train(
    cfg: DistillConfig, env: Env, teacher: Teacher | None
) -> Callable[[jax.Array], tuple[DistillState, DistillIterationMetrics]]:
    """A pure ``train(key) -> (final DistillState, metrics [num_iterations])``.

    Runs ``cfg.ppo.num_iterations`` iterations in one ``lax.scan``; jit it and, for several
    seeds, vmap it over a ``[S]`` batch of keys (the teacher is shared).
    """
    check_env(env, teacher, cfg)

    def train(key: jax.Array) -> tuple[DistillState, DistillIterationMetrics]:
        state = init(cfg, env, teacher, key)

        def body(s: DistillState, _: None) -> tuple[DistillState, DistillIterationMetrics]:
            return train_iteration(cfg, env, teacher, s)

        return jax.lax.scan(body, state, None, length=cfg.ppo.num_iterations)

    return train


def make_distill_iteration(
    cfg: DistillConfig,
    env: Env,
    teacher: Teacher | None,
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[DistillState], tuple[DistillState, DistillIterationMetrics]]:
    """A jitted ``train_iteration`` for a host loop; donates its input state.

    The teacher's arrays are passed as (non-donated) arguments, not baked in as constants.
    Compiles once; later calls with states it returned reuse the executable.

    With a ``mesh`` (``train.sharding.data_mesh``) the envs are split across its devices;
    parameters, optimiser state, normaliser and the teacher are replicated. Pass a state
    placed by ``sharding.put_state`` (or returned by this function).
    """
    check_env(env, teacher, cfg)
    if mesh is not None:
        sharding.check_env_batch(cfg.ppo.num_envs, mesh, "ppo.num_envs")
        state_like = jax.eval_shape(
            functools.partial(init, cfg, env, teacher), jax.random.PRNGKey(0)
        )
        step = functools.partial(train_iteration, cfg, env, mesh=mesh)
        sharded = sharding.shard_jit(step, mesh, state_like, leading=1)
        teacher_on_mesh = sharding.put_replicated(teacher, mesh)

        def sharded_iteration(
            state: DistillState,
        ) -> tuple[DistillState, DistillIterationMetrics]:
            return sharded(teacher_on_mesh, ppo.unalias(state))

        return sharded_iteration
    data = env_data(env)  # the clips are an argument, not constants of the program
    jitted = jax.jit(
        lambda d, t, s: train_iteration(cfg, env_with_data(env, d), t, s), donate_argnums=2
    )

    def iteration(state: DistillState) -> tuple[DistillState, DistillIterationMetrics]:
        return jitted(data, teacher, ppo.unalias(state))

    return iteration
