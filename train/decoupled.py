"""The Decoupled baseline (paper Sec. V-C, Table I): base tracking and upper-body tracking
as two separate control modules, trained with ``student-ca``'s distillation + PPO loop.

The env is ``decoupled`` (``envs.config.decoupled_config``): the ASYNC-CA env, same
observation, MPC guidance and terminations, with its reward split into two groups
(``GroupedRewardConfig``; ``EnvState.reward_groups``). Two modules (``ModuleSpec``) act on
it, each with its own observation (a selection of the env's observation terms), network
(a ``student-ca``-kind student: history encoder, optional estimator head, policy MLP), critic
and reward:

* ``lower`` drives the 12 leg joints; it reads ``proprio``, ``history``, ``time_index`` and
  ``guidance_base`` (the completed base trajectory) and is trained on the ``lower_body``
  reward (``track_base`` + the legs' regularization). It has the drift / height estimator
  head and ``L_se`` (the frame drift is the base's).
* ``upper`` drives the 17 waist and arm joints; it reads ``proprio``, ``history``,
  ``time_index``, ``task_plan``, ``task_error`` and ``guidance_joints`` and is trained on the
  ``upper_body`` reward (``track_3pt`` + ``guidance_joints`` + the upper body's
  regularization). No estimator head.

Both modules see the whole robot's proprioception and history (the shared history block
of the env's observation, with all 29 joints and actions: the state is the robot's, not a
module's). The joints are named (``robot.JOINT_NAMES`` minus / ``UPPER_BODY_JOINT_NAMES``)
and looked up in the env's joint order; a module's actions are in that order.

The policy is a product of the two modules' diagonal Gaussians. One minibatch loss is the
sum of the modules' losses, each of the ``distill.distill_loss`` form on its own terms::

    L_m = rl_coef * (L_clip,m - ent_coef * H_m) + vf_coef * L_value,m
          + lambda_act * L_act,m + lambda_se * L_se,m          (L_se only with a head)

    L_clip,m: PPO's clipped surrogate with ratio exp(log pi_m(a_m) - log pi_m,old(a_m))
      (the module's own joints) and the module's own advantage A_m: GAE of its own
      reward group under its own critic V_m (on its own observation)
    L_act,m = mean_b ||mu_m(o_b) - a_tea(o^tea_b)[joints_m]||^2

so no gradient of one module's loss reaches the other's parameters. Gradients are clipped
per module (``ppo.max_grad_norm`` each), so one module's gradient size cannot shrink the
other's step either; the Adam state is per parameter. What the modules share: the
observation normaliser's statistics (of the one flat observation), the learning rate (a
constant in the presets; ``adaptive_kl`` reads the product policy's KL) and the rollout.

The training state is ``distill.DistillState`` with ``params`` a ``DecoupledParams``
(``params.lower`` / ``params.upper``, each a ``distill.StudentActorCriticParams``), so the
runner's checkpoints, exact resume and sharding apply unchanged. ``mjx-async export`` writes
one npz with both sub-policies and their observation / joint index maps
(``mjx_async.export.decoupled_policy_arrays``; ``NumpyPolicy`` kind ``decoupled``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass
from mjx_async.robot import JOINT_NAMES, UPPER_BODY_JOINT_NAMES
from mjx_async.train import distill, optim, ppo, rollout_common, sharding
from mjx_async.train import networks as nets
from mjx_async.train.env_protocol import Env, env_data, env_with_data
from mjx_async.train.normalizer import normalize, normalizer_update

#: The two modules, in the order of every ``[..., M]`` axis of this module.
MODULES: tuple[str, ...] = ("lower", "upper")
#: The leg joints (every joint that is not upper body), in ``robot.JOINT_NAMES`` order.
LOWER_BODY_JOINT_NAMES: tuple[str, ...] = tuple(
    n for n in JOINT_NAMES if n not in UPPER_BODY_JOINT_NAMES
)


# ----------------------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class ModuleSpec:
    """One control module of the Decoupled policy.

    Attributes:
      joints: the joints it drives (names of the env's robot; its actions follow the
        env's joint order).
      obs_terms: the env observation terms it reads (``envs.observations.OBS_TERMS``
        names, taken in the env's order; ``history`` is required: it feeds the encoder).
      reward_group: the env reward group it is trained on (``GroupedRewardConfig``).
      estimator: it has the drift / height estimator head and ``L_se``.
    """

    joints: tuple[str, ...]
    obs_terms: tuple[str, ...]
    reward_group: str
    estimator: bool = False

    def __post_init__(self) -> None:
        for field in ("joints", "obs_terms"):
            v = getattr(self, field)
            if not (isinstance(v, tuple) and v and all(isinstance(n, str) and n for n in v)) or len(
                set(v)
            ) != len(v):
                raise ConfigError(
                    f"ModuleSpec.{field} must be a tuple of distinct names, got {v!r}"
                )
        if "history" not in self.obs_terms:
            raise ConfigError(
                f"ModuleSpec.obs_terms must include 'history' (the encoder's input), got "
                f"{self.obs_terms!r}"
            )
        if not isinstance(self.reward_group, str) or not self.reward_group:
            raise ConfigError(
                f"ModuleSpec.reward_group must be a non-empty name, got {self.reward_group!r}"
            )
        if not isinstance(self.estimator, bool):
            raise ConfigError(f"ModuleSpec.estimator must be a bool, got {self.estimator!r}")


def lower_body_module() -> ModuleSpec:
    """The legs: proprioception, history, time index and the completed base trajectory;
    the ``lower_body`` reward; the estimator head."""
    return ModuleSpec(
        joints=LOWER_BODY_JOINT_NAMES,
        obs_terms=("proprio", "history", "time_index", "guidance_base"),
        reward_group="lower_body",
        estimator=True,
    )


def upper_body_module() -> ModuleSpec:
    """Waist and arms: proprioception, history, time index, the 3-point plan and its error
    and the completed upper-body joints; the ``upper_body`` reward; no estimator."""
    return ModuleSpec(
        joints=UPPER_BODY_JOINT_NAMES,
        obs_terms=(
            "proprio",
            "history",
            "time_index",
            "task_plan",
            "task_error",
            "guidance_joints",
        ),
        reward_group="upper_body",
        estimator=False,
    )


@dataclasses.dataclass(frozen=True)
class DecoupledConfig(distill.DistillConfig):
    """A ``DistillConfig`` for two modules. Inherited fields keep their meaning for each
    module (``student`` sizes both networks; a module has the estimator head when its
    ``ModuleSpec.estimator`` and ``student.estimator`` are both on; ``ppo.value_hidden``
    sizes both critics; ``ppo.max_grad_norm`` clips each module's gradient). Added:

    Attributes:
      lower: the lower-body (legs) module.
      upper: the upper-body (waist + arms) module.
    """

    lower: ModuleSpec = dataclasses.field(default_factory=lower_body_module)
    upper: ModuleSpec = dataclasses.field(default_factory=upper_body_module)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in MODULES:
            if not isinstance(getattr(self, name), ModuleSpec):
                raise ConfigError(
                    f"DecoupledConfig.{name} must be a ModuleSpec, got {getattr(self, name)!r}"
                )
        both = set(self.lower.joints) & set(self.upper.joints)
        if both:
            raise ConfigError(
                f"DecoupledConfig.lower.joints and .upper.joints share {sorted(both)}"
            )
        if self.lower.reward_group == self.upper.reward_group:
            raise ConfigError(
                "DecoupledConfig.lower.reward_group and .upper.reward_group are both "
                f"{self.lower.reward_group!r}; each module needs its own reward"
            )


def decoupled_config(**changes: Any) -> DecoupledConfig:
    """A fresh default Decoupled config; ``changes`` override any field."""
    return dataclasses.replace(DecoupledConfig(), **changes)


# ----------------------------------------------------------------------------- networks


@dataclasses.dataclass(frozen=True)
class ModuleNetworks:
    """One module's networks and where its inputs and outputs sit.

    Attributes:
      obs_segments: ``((term, start, stop), ...)``: the module's observation is these
        slices of the flat env observation, concatenated in this order.
      joint_index: indices into the env's joints of the module's actions (ascending).
      net: its student (``layout`` of its own observation) and critic (over it).
      reward_group: the env reward group it is trained on.
    """

    obs_segments: tuple[tuple[str, int, int], ...]
    joint_index: tuple[int, ...]
    net: distill.StudentNetworks
    reward_group: str

    @property
    def obs_size(self) -> int:
        return sum(b - a for _, a, b in self.obs_segments)

    @property
    def obs_index(self) -> np.ndarray:
        """``[O_m]`` int64 indices into the flat env observation."""
        return np.concatenate([np.arange(a, b) for _, a, b in self.obs_segments])


@dataclasses.dataclass(frozen=True)
class DecoupledNetworks:
    """The two modules' ``ModuleNetworks`` and the env's action size."""

    lower: ModuleNetworks
    upper: ModuleNetworks
    action_size: int

    def modules(self) -> tuple[tuple[str, ModuleNetworks], ...]:
        return tuple((name, getattr(self, name)) for name in MODULES)


def module_networks(
    cfg: distill.DistillConfig,
    spec: ModuleSpec,
    where: str,
    obs_segments: Sequence[tuple[str, int]],
    history_len: int,
    history_blocks: tuple[int, ...],
    joint_names: Sequence[str],
) -> ModuleNetworks:
    """A module's networks on a flat observation made of ``obs_segments`` (``(term,
    size)`` in order), whose ``history`` term is ``history_len`` steps of
    ``history_blocks``, for a robot with ``joint_names``.

    Raises:
      ConfigError: a term or joint of ``spec`` that the env does not have (names
        ``where``, e.g. ``DecoupledConfig.lower``).
    """
    names = [n for n, _ in obs_segments]
    missing = [t for t in spec.obs_terms if t not in names]
    if missing:
        raise ConfigError(
            f"{where}.obs_terms: {missing} are not terms of the env's observation {names}"
        )
    bad = [j for j in spec.joints if j not in joint_names]
    if bad:
        raise ConfigError(f"{where}.joints: {bad} are not joints of the env's robot")
    starts = np.cumsum([0, *[int(s) for _, s in obs_segments]])
    chosen = [
        (n, int(starts[i]), int(starts[i + 1]))
        for i, (n, _) in enumerate(obs_segments)
        if n in spec.obs_terms
    ]
    terms = [n for n, _, _ in chosen]
    h = terms.index("history")
    sizes = [b - a for _, a, b in chosen]
    layout = distill.ObsLayout(
        head_size=sum(sizes[:h]),
        history_len=int(history_len),
        history_blocks=tuple(int(w) for w in history_blocks),
        tail_size=sum(sizes[h + 1 :]),
    )
    if layout.history_len * layout.frame_size != sizes[h]:
        raise ConfigError(
            f"{where}: the history term has {sizes[h]} features, not {history_len} steps of "
            f"{history_blocks}"
        )
    joint_index = tuple(sorted(list(joint_names).index(j) for j in spec.joints))
    arch = dataclasses.replace(cfg.student, estimator=cfg.student.estimator and spec.estimator)
    net = distill.StudentNetworks(
        layout=layout,
        student=arch.network(layout, len(joint_index)),
        value=nets.ValueConfig(
            obs_size=layout.size,
            hidden=cfg.ppo.value_hidden,
            activation=cfg.ppo.activation,
            init=cfg.ppo.init,
        ),
    )
    return ModuleNetworks(
        obs_segments=tuple(chosen),
        joint_index=joint_index,
        net=net,
        reward_group=spec.reward_group,
    )


def networks_for(
    cfg: DecoupledConfig,
    obs_segments: Sequence[tuple[str, int]],
    history_len: int,
    history_blocks: tuple[int, ...],
    joint_names: Sequence[str],
) -> DecoupledNetworks:
    """Both modules' networks (``module_networks``); every joint must be driven by one.

    Raises:
      ConfigError: a joint of ``joint_names`` that no module drives.
    """
    mods = {
        name: module_networks(
            cfg,
            getattr(cfg, name),
            f"DecoupledConfig.{name}",
            obs_segments,
            history_len,
            history_blocks,
            joint_names,
        )
        for name in MODULES
    }
    driven = {i for m in mods.values() for i in m.joint_index}
    free = [j for i, j in enumerate(joint_names) if i not in driven]
    if free:
        raise ConfigError(
            f"DecoupledConfig: joint(s) {free} are driven by neither module (lower.joints / "
            "upper.joints)"
        )
    return DecoupledNetworks(lower=mods["lower"], upper=mods["upper"], action_size=len(joint_names))


def network_config(cfg: DecoupledConfig, env: Any) -> DecoupledNetworks:
    """``networks_for`` the env's observation terms, history and robot joints (a
    ``TrackingEnv``: ``obs_terms``, ``config.history_len``, ``robot.joint_names``)."""
    from mjx_async.envs.observations import OBS_TERMS

    terms = getattr(env, "obs_terms", None)
    robot = getattr(env, "robot", None)
    if terms is None or robot is None:
        raise ConfigError(
            f"env {type(env).__name__} has no observation terms or robot; the Decoupled "
            "policy trains on the 'decoupled' env"
        )
    layout = distill.obs_layout(env)
    segments = tuple((t, int(OBS_TERMS[t].size(env))) for t in terms)
    return networks_for(
        cfg, segments, layout.history_len, layout.history_blocks, tuple(robot.joint_names)
    )


# ----------------------------------------------------------------------------- forward


@pytree_dataclass
class DecoupledParams:
    """Each module's student and critic parameters."""

    lower: distill.StudentActorCriticParams
    upper: distill.StudentActorCriticParams


def init_params(key: jax.Array, networks: DecoupledNetworks) -> DecoupledParams:
    """Freshly initialised students and critics of both modules."""
    keys = jax.random.split(key, 2 * len(MODULES))
    modules = {
        name: distill.StudentActorCriticParams(
            student=nets.student_init(keys[2 * i], m.net.student),
            value=nets.value_init(keys[2 * i + 1], m.net.value),
        )
        for i, (name, m) in enumerate(networks.modules())
    }
    return DecoupledParams(**modules)


def select_obs(module: ModuleNetworks, obs: jax.Array) -> jax.Array:
    """The module's observation ``[..., O_m]`` out of the flat ``obs [..., O]``."""
    return jnp.concatenate([obs[..., a:b] for _, a, b in module.obs_segments], axis=-1)


def assemble_actions(networks: DecoupledNetworks, parts: Sequence[jax.Array]) -> jax.Array:
    """The env's action ``[..., A]`` from the modules' ``[..., A_m]`` (``MODULES``
    order): each output at its module's ``joint_index``."""
    order = np.concatenate([m.joint_index for _, m in networks.modules()])
    inverse = np.argsort(order)
    return jnp.concatenate(list(parts), axis=-1)[..., inverse]


def module_forward(
    module: ModuleNetworks, params: nets.StudentParams, obs: jax.Array
) -> nets.StudentOutput:
    """The module's student on the flat (normalised) env observation ``obs [..., O]``
    (``distill.student_forward`` on ``select_obs``)."""
    return distill.student_forward(module.net, params, select_obs(module, obs))


def decoupled_mean(
    networks: DecoupledNetworks, params: DecoupledParams, obs: jax.Array
) -> jax.Array:
    """The deterministic action (both modules' means) ``[..., A]`` of ``obs [..., O]``."""
    means = [
        module_forward(m, getattr(params, name).student, obs).mean for name, m in networks.modules()
    ]
    return assemble_actions(networks, means)


# ----------------------------------------------------------------------------- pytrees


@pytree_dataclass
class DecoupledTransition:
    """A rollout, time-major (``M = 2`` modules, ``MODULES`` order).

    Attributes:
      obs / raw_obs: flat observations, normalised / raw ``[T, N, O]``.
      action: sampled actions of both modules ``[T, N, A]`` (env joint order).
      log_prob, value, reward, bootstrap_value: per module ``[T, N, M]`` (each module's
        own joints, critic and reward group).
      terminated, truncated: ``[T, N]``.
      teacher_action: ``[T, N, A]``. estimator_target: ``[T, N, 10]``.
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
    teacher_action: jax.Array
    estimator_target: jax.Array


@pytree_dataclass
class DecoupledMinibatch:
    """Flat samples ``[B, ...]``; ``log_prob``, ``value``, ``advantage``, ``target`` are
    ``[B, M]`` (one column per module)."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    advantage: jax.Array
    target: jax.Array
    teacher_action: jax.Array
    estimator_target: jax.Array


@pytree_dataclass
class ModuleLossParts:
    """One module's loss and its terms (all ``[]``; ``unclipped_grad_norm`` is filled in by
    ``update``): the values of ``distill.DistillLossParts`` (``kl`` is its ``approx_kl``)
    under the names the training log has for them (``update/lower/kl``, ...; a
    ``DistillLossParts`` here would add ``lambda_*`` / ``approx_kl`` leaves that collide
    with the update's own and rename them)."""

    loss: jax.Array
    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    kl: jax.Array
    clip_fraction: jax.Array
    action_loss: jax.Array
    estimator_loss: jax.Array
    frame_pos_loss: jax.Array
    frame_rot_loss: jax.Array
    height_loss: jax.Array
    unclipped_grad_norm: jax.Array


@pytree_dataclass
class DecoupledLossParts:
    """Both modules' parts and the product policy's approximate KL (read by the
    ``adaptive_kl`` schedule)."""

    lower: ModuleLossParts
    upper: ModuleLossParts
    approx_kl: jax.Array


@pytree_dataclass
class DecoupledUpdateMetrics:
    """Means over all minibatch steps of one update (all ``[]``): the total loss, the
    product policy's KL, the imitation weights, the norm of the (per-module clipped)
    gradient, the learning rate, and each module's ``ModuleLossParts``."""

    total_loss: jax.Array
    approx_kl: jax.Array
    lambda_act: jax.Array
    lambda_se: jax.Array
    grad_norm: jax.Array
    lr: jax.Array
    lower: ModuleLossParts
    upper: ModuleLossParts


@pytree_dataclass
class DecoupledRolloutStats:
    """``distill.DistillRolloutStats`` of the product policy plus the mean per step of
    each module's reward group (``[]`` each)."""

    base: distill.DistillRolloutStats
    reward_lower: jax.Array
    reward_upper: jax.Array


@pytree_dataclass
class DecoupledIterationMetrics:
    """One iteration's rollout statistics and update metrics."""

    rollout: DecoupledRolloutStats
    update: DecoupledUpdateMetrics


# ----------------------------------------------------------------------------- steps


def check_env(env: Env, teacher: distill.Teacher | None, cfg: DecoupledConfig) -> None:
    """``distill.check_env``, the modules' terms and joints against the env, and the
    modules' reward groups against the env's (raises ``ConfigError``)."""
    distill.check_env(env, teacher, cfg)
    network_config(cfg, env)
    groups = [g for g, _ in getattr(env, "reward_groups", ())]
    for name in MODULES:
        group = getattr(cfg, name).reward_group
        if group not in groups:
            raise ConfigError(
                f"DecoupledConfig.{name}.reward_group {group!r} is not a reward group of env "
                f"{type(env).__name__} (groups: {groups}); the Decoupled policy trains on the "
                "'decoupled' env"
            )


def _observe(cfg: distill.DistillConfig, normalizer: Any, obs: jax.Array) -> jax.Array:
    if cfg.ppo.normalize_obs:
        return normalize(normalizer, obs, clip=cfg.ppo.obs_clip)
    return obs


def init(
    cfg: DecoupledConfig, env: Env, teacher: distill.Teacher | None, key: jax.Array
) -> distill.DistillState:
    """Initial module parameters (each student and critic), optimiser, normaliser and
    ``num_envs`` envs. With ``cfg.log_std_from_teacher`` and a teacher, each module's
    action log-std starts at the teacher's of its joints."""
    networks = network_config(cfg, env)
    key, k_params, k_env = jax.random.split(key, 3)
    params = init_params(k_params, networks)
    if cfg.log_std_from_teacher and teacher is not None:
        tea = jnp.asarray(teacher.params.log_std, jnp.float32)
        if tea.shape != (networks.action_size,):
            raise ConfigError(
                f"teacher log_std shape {tea.shape} != ({networks.action_size},) "
                "(DistillConfig.log_std_from_teacher)"
            )
        changes = {}
        for name, m in networks.modules():
            p = getattr(params, name)
            policy = p.student.policy.replace(log_std=tea[np.asarray(m.joint_index)])
            changes[name] = p.replace(student=p.student.replace(policy=policy))
        params = params.replace(**changes)
    return distill.fresh_state(cfg, env, params, key, k_env)


def rollout(
    cfg: DecoupledConfig,
    env: Env,
    teacher: distill.Teacher | None,
    state: distill.DistillState,
) -> tuple[distill.DistillState, DecoupledTransition, DecoupledRolloutStats]:
    """Both modules act (sampled) for ``num_steps`` steps; the teacher labels every state.

    Each step splits its action key once per module; the env's ``reward_groups`` give
    each module's reward. Otherwise as ``distill.rollout``.

    Raises:
      ConfigError: the env reports no reward groups (it is not the ``decoupled`` env).
    """
    networks = network_config(cfg, env)
    params = state.params
    observe = functools.partial(_observe, cfg, state.normalizer)

    def act(key: jax.Array, es: Any) -> tuple[jax.Array, tuple[jax.Array, ...]]:
        raw_obs = es.obs
        obs = observe(raw_obs)
        keys = jax.random.split(key, len(MODULES))
        actions, means, log_probs, values = [], [], [], []
        est_err = jnp.zeros(obs.shape[:-1], jnp.float32)
        est_target = distill.estimator_targets(es.estimator)
        for k, (name, m) in zip(keys, networks.modules(), strict=True):
            p = getattr(params, name)
            x = select_obs(m, obs)
            out = distill.student_forward(m.net, p.student, x)
            a = nets.gaussian_sample(k, out.mean, out.log_std)
            actions.append(a)
            means.append(out.mean)
            log_probs.append(nets.gaussian_log_prob(out.mean, out.log_std, a))
            values.append(nets.value_apply(m.net.value, p.value, x))
            if out.estimate.shape[-1]:
                est_err = est_err + jnp.sum(jnp.square(out.estimate - est_target), axis=-1)
        action = assemble_actions(networks, actions)
        mean = assemble_actions(networks, means)
        if teacher is None:
            tea = jnp.zeros_like(mean)
            act_err = jnp.zeros(mean.shape[:-1], jnp.float32)
        else:
            tea = distill.teacher_action(teacher, es.teacher_obs)
            act_err = jnp.sum(jnp.square(mean - tea), axis=-1)
        extras = (
            obs,
            raw_obs,
            jnp.stack(log_probs, axis=-1),
            jnp.stack(values, axis=-1),
            tea,
            est_target,
            act_err,
            est_err,
        )
        return action, extras

    new_state, extras, steps, base = rollout_common.collect(
        state, env, act, cfg.ppo.num_steps, observe
    )
    if steps.reward_groups is None:
        raise ConfigError(
            f"env {type(env).__name__} reports no reward groups (EnvState.reward_groups); "
            "the Decoupled policy trains on the 'decoupled' env"
        )
    obs, raw_obs, log_prob, value, tea, est, ae, ee = extras
    reward = jnp.stack([steps.reward_groups[m.reward_group] for _, m in networks.modules()], -1)
    bootstrap = jnp.stack(
        [
            nets.value_apply(
                m.net.value, getattr(params, name).value, select_obs(m, steps.final_obs)
            )
            for name, m in networks.modules()
        ],
        axis=-1,
    )
    batch = DecoupledTransition(
        obs=obs,
        raw_obs=raw_obs,
        action=steps.action,
        log_prob=log_prob,
        value=value,
        reward=reward,
        terminated=steps.terminated,
        truncated=steps.truncated,
        bootstrap_value=bootstrap,
        teacher_action=tea,
        estimator_target=est,
    )
    stats = DecoupledRolloutStats(
        base=distill.DistillRolloutStats(
            episode_return=base.episode_return,
            episode_length=base.episode_length,
            episodes=base.episodes,
            reward=base.reward,
            action_mse=jnp.mean(ae),
            estimator_mse=jnp.mean(ee),
            reset_sampler=base.reset_sampler,
            reward_terms=base.reward_terms,
            terminations=base.terminations,
        ),
        reward_lower=jnp.mean(reward[..., 0]),
        reward_upper=jnp.mean(reward[..., 1]),
    )
    return new_state, batch, stats


def flat_minibatch(cfg: DecoupledConfig, batch: DecoupledTransition) -> DecoupledMinibatch:
    """GAE of each module (its reward, value and bootstrap column) over a rollout
    ``[T, N, ...]``, then the samples flattened to ``[T * N, ...]``."""
    p = cfg.ppo
    adv, ret = [], []
    for g in range(len(MODULES)):
        a, r = ppo.gae(
            batch.reward[..., g] * p.reward_scale,
            batch.value[..., g],
            batch.bootstrap_value[..., g],
            batch.terminated,
            batch.truncated,
            p.gamma,
            p.gae_lambda,
        )
        adv.append(a)
        ret.append(r)
    flat = DecoupledMinibatch(
        obs=batch.obs,
        action=batch.action,
        log_prob=batch.log_prob,
        value=batch.value,
        advantage=jnp.stack(adv, axis=-1),
        target=jnp.stack(ret, axis=-1),
        teacher_action=batch.teacher_action,
        estimator_target=batch.estimator_target,
    )
    return jax.tree_util.tree_map(lambda x: x.reshape((p.batch_size, *x.shape[2:])), flat)


def module_loss(
    cfg: distill.DistillConfig,
    module: ModuleNetworks,
    params: distill.StudentActorCriticParams,
    mb: DecoupledMinibatch,
    column: int,
    lambda_act: jax.Array | float,
    lambda_se: jax.Array | float,
) -> tuple[jax.Array, ModuleLossParts, jax.Array]:
    """One module's loss on a minibatch ``[B, ...]`` (module docstring): the distillation
    loss (``distill.loss_parts``, ``distill.total_loss``) of its student and critic on
    its observation, its actions ``mb.action[:, joint_index]``, its ``column`` of
    ``log_prob`` / ``value`` / ``advantage`` / ``target``, and the teacher's actions of
    its joints.

    Returns:
      ``(loss [], parts, log_prob [B])`` (``log_prob``: the module's Gaussian at its
      actions under ``params``).
    """
    idx = np.asarray(module.joint_index)
    own = distill.DistillMinibatch(
        obs=select_obs(module, mb.obs),
        action=mb.action[..., idx],
        log_prob=mb.log_prob[..., column],
        value=mb.value[..., column],
        advantage=mb.advantage[..., column],
        target=mb.target[..., column],
        teacher_action=mb.teacher_action[..., idx],
        estimator_target=mb.estimator_target,
    )
    terms, _, log_prob = distill.loss_parts(cfg, module.net, params, own, lambda_act, lambda_se)
    loss = distill.total_loss(cfg, terms)
    # the logged names of a module's terms (update/<module>/kl, ...) are ModuleLossParts'
    parts = ModuleLossParts(
        loss=loss,
        policy_loss=terms.policy_loss,
        value_loss=terms.value_loss,
        entropy=terms.entropy,
        kl=terms.approx_kl,
        clip_fraction=terms.clip_fraction,
        action_loss=terms.action_loss,
        estimator_loss=terms.estimator_loss,
        frame_pos_loss=terms.frame_pos_loss,
        frame_rot_loss=terms.frame_rot_loss,
        height_loss=terms.height_loss,
        unclipped_grad_norm=jnp.zeros((), jnp.float32),
    )
    return loss, parts, log_prob


def decoupled_loss(
    cfg: DecoupledConfig,
    networks: DecoupledNetworks,
    params: DecoupledParams,
    mb: DecoupledMinibatch,
    lambda_act: jax.Array | float,
    lambda_se: jax.Array | float,
) -> tuple[jax.Array, DecoupledLossParts]:
    """The sum of the modules' ``module_loss`` es, and its parts."""
    losses, parts, log_probs = {}, {}, []
    for g, (name, m) in enumerate(networks.modules()):
        losses[name], parts[name], lp = module_loss(
            cfg, m, getattr(params, name), mb, g, lambda_act, lambda_se
        )
        log_probs.append(lp)
    joint_lp = sum(log_probs[1:], log_probs[0])
    joint_old = jnp.sum(mb.log_prob, axis=-1)
    total = losses["lower"] + losses["upper"]
    return total, DecoupledLossParts(
        lower=parts["lower"], upper=parts["upper"], approx_kl=ppo.approx_kl(joint_lp, joint_old)
    )


def update(
    cfg: DecoupledConfig,
    env: Env,
    state: distill.DistillState,
    batch: DecoupledTransition,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[distill.DistillState, DecoupledUpdateMetrics]:
    """GAE per module, then ``num_epochs`` x ``num_minibatches`` Adam steps on
    ``decoupled_loss``, each module's gradient clipped to ``ppo.max_grad_norm`` on its
    own; the learning rate follows ``ppo.lr_schedule`` as in ``distill.update``."""
    p = cfg.ppo
    networks = network_config(cfg, env)
    flat = flat_minibatch(cfg, batch)
    lam_act, lam_se = distill.weights_at(cfg, state.iteration)
    value_and_grad = jax.value_and_grad(
        lambda prm, mb: decoupled_loss(cfg, networks, prm, mb, lam_act, lam_se), has_aux=True
    )

    def grad_fn(
        prm: DecoupledParams, mb: DecoupledMinibatch
    ) -> tuple[tuple[jax.Array, DecoupledLossParts], DecoupledParams]:
        (total, parts), grads = value_and_grad(prm, mb)
        clipped, norms = {}, {}
        for name in MODULES:
            g = getattr(grads, name)
            if p.max_grad_norm is not None:
                clipped[name], norms[name] = optim.clip_by_global_norm(g, p.max_grad_norm)
            else:
                clipped[name], norms[name] = g, optim.global_norm(g)
        parts = parts.replace(
            **{n: getattr(parts, n).replace(unclipped_grad_norm=norms[n]) for n in MODULES}
        )
        return (total, parts), DecoupledParams(**clipped)

    def metrics_of(
        total: jax.Array, parts: DecoupledLossParts, grad_norm: jax.Array, lr: jax.Array
    ) -> DecoupledUpdateMetrics:
        return DecoupledUpdateMetrics(
            total_loss=total,
            approx_kl=parts.approx_kl,
            lambda_act=lam_act,
            lambda_se=lam_se,
            grad_norm=grad_norm,
            lr=lr,
            lower=parts.lower,
            upper=parts.upper,
        )

    key, k_epochs = jax.random.split(state.key)
    params, opt_state, lr, metrics = ppo.sgd_epochs(
        dataclasses.replace(p, max_grad_norm=None),  # clipped per module in grad_fn
        grad_fn,
        metrics_of,
        state.params,
        state.opt_state,
        ppo.initial_lr(p, state.iteration, state.lr),
        flat,
        k_epochs,
        mesh,
    )
    return state.replace(params=params, opt_state=opt_state, lr=lr, key=key), metrics


def train_iteration(
    cfg: DecoupledConfig,
    env: Env,
    teacher: distill.Teacher | None,
    state: distill.DistillState,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[distill.DistillState, DecoupledIterationMetrics]:
    """Rollout with labels, the update, then the normaliser update (as
    ``distill.train_iteration``)."""
    state, batch, stats = rollout(cfg, env, teacher, state)
    state, metrics = update(cfg, env, state, batch, mesh)
    if cfg.ppo.normalize_obs:
        state = state.replace(normalizer=normalizer_update(state.normalizer, batch.raw_obs))
    state = state.replace(
        iteration=state.iteration + 1, env_steps=state.env_steps + cfg.ppo.batch_size
    )
    return state, DecoupledIterationMetrics(rollout=stats, update=metrics)


def make_decoupled_iteration(
    cfg: DecoupledConfig,
    env: Env,
    teacher: distill.Teacher | None,
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[distill.DistillState], tuple[distill.DistillState, DecoupledIterationMetrics]]:
    """A jitted ``train_iteration`` for the host loop; donates its state, not the teacher
    (as ``distill.make_distill_iteration``, with or without a ``mesh``)."""
    check_env(env, teacher, cfg)
    if mesh is not None:
        sharding.check_env_batch(cfg.ppo.num_envs, mesh, "ppo.num_envs")
        state_like = jax.eval_shape(
            functools.partial(init, cfg, env, teacher), jax.random.PRNGKey(0)
        )
        step = functools.partial(train_iteration, cfg, env, mesh=mesh)
        sharded = sharding.shard_jit(step, mesh, state_like, leading=1)
        teacher_on_mesh = sharding.put_replicated(teacher, mesh)
        return lambda state: sharded(teacher_on_mesh, ppo.unalias(state))
    data = env_data(env)  # the clips are an argument, not constants of the program
    jitted = jax.jit(
        lambda d, t, s: train_iteration(cfg, env_with_data(env, d), t, s), donate_argnums=2
    )
    return lambda state: jitted(data, teacher, ppo.unalias(state))


# ----------------------------------------------------------------------------- export


def export_parts(networks: DecoupledNetworks) -> tuple[Any, ...]:
    """The ``mjx_async.export.DecoupledPart`` of each module (``network_config`` of a
    run): its networks, checkpoint leaves (``params.<module>.student``), observation
    slices and joints."""
    from mjx_async.export import DecoupledPart

    return tuple(
        DecoupledPart(
            name=name,
            net=m.net,
            leaf_prefix=f"params.{name}.student",
            obs_segments=m.obs_segments,
            joint_index=m.joint_index,
        )
        for name, m in networks.modules()
    )
