"""Self-guided post-training of a pretrained student (paper Sec. V-B, "Self-guidance RL").

A pretrained student ``pi_0`` (ASYNC-3PT or ASYNC-CA, from a distillation checkpoint or
its ``mjx-async export`` npz) is copied into ``pi_1`` and fine-tuned by PPO on its own env
(new motions; for ASYNC-CA with their MPC-completed guidance), with no teacher. The frozen
``pi_0`` is a pseudo-teacher acting (by its mean, on its own frozen normaliser) on the same
student observation. One minibatch loss::

    L = rl_coef * (L_clip - ent_coef * H) + lambda_act * L_act + lambda_fk * L_fk
        + lambda_se * L_se + vf_coef * L_value

    L_act = mean_b ||a1_b - a0_b||^2                                   (action level)
    L_fk  = mean_b sum_k w_k ||FK_k(q_tar(a1_b)) - FK_k(q_tar(a0_b))||^2  (FK level)
    q_tar(a) = default_pose + action_scale * clip(a, -action_clip, action_clip)

``a1`` / ``a0`` are the means of ``pi_1`` / ``pi_0``. ``FK_k`` is the origin of body ``k``
(``PostConfig.fk_bodies``, by name, weight ``fk_weights[k]``; the default upweights the
legs) from ``motion.kinematics.forward_kinematics`` of the G1 model with the floating base
at the origin (identity pose), so ``L_fk`` is in m^2 in the pelvis frame. ``L_se`` keeps
training the estimator head as in distillation. ``lambda_act = 0`` / ``lambda_fk = 0`` are
the ablations without action- / FK-level guidance (both 0: "without self-guidance").

**Critic warm start.** The value head of a distillation checkpoint is loaded when its
shapes fit (an npz export has none: a fresh critic); either way the first
``critic_warmup_iterations`` iterations train the critic alone: ``actor_gate = 0`` for
them scales the actor's Adam step to zero (``actor_step_scale``), so ``pi_1 = pi_0`` stays
unchanged while the critic learns the new rewards. The actor's gradient still feeds its
Adam moments through the warm-up: gating the loss instead (a zero gradient) would leave
them at zero while the shared step count ran on, and the first actor steps would then be
2-4.4x the learning rate (docs/training.md, "Post-training").

Gradients reach ``pi_1`` only: ``pi_0``'s actions are behind ``stop_gradient`` and ``pi_0``
is a non-donated argument outside the training state. ``pi_1``'s observation normaliser
starts at ``pi_0``'s and stays frozen unless ``freeze_normalizer=False``.

``PostConfig`` is a ``DistillConfig`` (same state, checkpoints, resume and export as a
student run); the host runner dispatches on it (``make_post_iteration``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_async.errors import ConfigError, MjxAsyncError
from mjx_async.pytree import fields_of, pytree_dataclass, static_field
from mjx_async.train import distill, optim, ppo, sharding
from mjx_async.train import networks as nets
from mjx_async.train.env_protocol import Env, env_data, env_with_data
from mjx_async.train.inference import frozen_mean_action
from mjx_async.train.normalizer import (
    NormalizerState,
    normalizer_from_moments,
    normalizer_update,
)

#: Default FK-guided bodies: legs (upweighted) then torso and arms.
LOWER_BODIES: tuple[str, ...] = (
    "left_hip_roll_link",
    "left_knee_link",
    "left_ankle_roll_link",
    "right_hip_roll_link",
    "right_knee_link",
    "right_ankle_roll_link",
)
UPPER_BODIES: tuple[str, ...] = (
    "torso_link",
    "left_elbow_link",
    "left_wrist_yaw_link",
    "right_elbow_link",
    "right_wrist_yaw_link",
)
LOWER_BODY_WEIGHT = 4.0


# ----------------------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class PostConfig(distill.DistillConfig):
    """Post-training hyper-parameters: a ``DistillConfig`` whose "teacher" is ``pi_0``.

    Inherited fields keep their meaning (``lambda_act`` is now the action-level
    self-guidance weight, ``lambda_se`` the estimator weight, ``student`` must be
    ``pi_0``'s architecture). Added:

    Attributes:
      lambda_fk: FK-level self-guidance weight (0: off).
      fk_bodies: bodies of ``L_fk`` (names of the robot model).
      fk_weights: one weight per body (default: 4 for the legs, 1 for torso / arms).
      critic_warmup_iterations: first iterations that train the critic alone.
      freeze_normalizer: keep ``pi_1``'s observation normaliser at ``pi_0``'s.
    """

    lambda_fk: float = 1.0
    fk_bodies: tuple[str, ...] = LOWER_BODIES + UPPER_BODIES
    fk_weights: tuple[float, ...] = (LOWER_BODY_WEIGHT,) * len(LOWER_BODIES) + (1.0,) * len(
        UPPER_BODIES
    )
    critic_warmup_iterations: int = 0
    freeze_normalizer: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        distill._check_weight("lambda_fk", self.lambda_fk)
        if not (
            isinstance(self.fk_bodies, tuple)
            and all(isinstance(b, str) and b for b in self.fk_bodies)
            and len(set(self.fk_bodies)) == len(self.fk_bodies)
        ):
            raise ConfigError(
                f"PostConfig.fk_bodies must be a tuple of distinct body names, got "
                f"{self.fk_bodies!r}"
            )
        if not isinstance(self.fk_weights, tuple) or len(self.fk_weights) != len(self.fk_bodies):
            raise ConfigError(
                f"PostConfig.fk_weights must give one weight per fk_bodies entry "
                f"({len(self.fk_bodies)}), got {self.fk_weights!r}"
            )
        for w in self.fk_weights:
            ok = isinstance(w, int | float) and not isinstance(w, bool) and math.isfinite(w)
            if not (ok and w >= 0):
                raise ConfigError(f"PostConfig.fk_weights must be finite and >= 0, got {w!r}")
        v = self.critic_warmup_iterations
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ConfigError(
                f"PostConfig.critic_warmup_iterations must be an integer >= 0, got {v!r}"
            )
        if not isinstance(self.freeze_normalizer, bool):
            raise ConfigError(
                f"PostConfig.freeze_normalizer must be true or false, got "
                f"{self.freeze_normalizer!r}"
            )


#: Termination terms of a post-training env: the robot fell (``fallen``: pelvis below
#: ``fall_height_m``, the evaluation's own failure; ``tilt``: pelvis beyond ``tilt_error``
#: from upright) or its physics blew up (``nan_state``). The student's tracking terms are
#: dropped: ``ee_height`` ended 92 % of the episodes on the real OOD clips after ~1 s, the
#: 0.5 m lag ``anchor_xy`` 62-76 % after ~4.5 s, and ``anchor_height`` /
#: ``anchor_orientation`` (which compare the pelvis with the clip's) fire 1.5x as often as
#: true falls, so the policy never learned what evaluation asks: not to fall over a whole
#: clip. With these terms every episode end is a fall (docs/results/post_fall_cpu has
#: what the first ASYNC-CA run made of them).
POST_TERMINATIONS: tuple[str, ...] = ("fallen", "tilt", "nan_state")


def post_env_config(env_cfg: Any) -> Any:
    """The env config a post-training run uses: its student's, with the termination terms
    ``POST_TERMINATIONS`` (``--set env.termination.terms=...`` still sets others)."""
    term = dataclasses.replace(env_cfg.termination, terms=POST_TERMINATIONS)
    return dataclasses.replace(env_cfg, termination=term)


def post_config(**changes: Any) -> PostConfig:
    """A fresh default post-training config; ``changes`` override any field."""
    return dataclasses.replace(PostConfig(), **changes)


def preset(name: str, student: distill.StudentArch) -> PostConfig:
    """The ``quick`` (CPU smoke run) or ``paper`` (one H100) post-training config for a
    ``pi_0`` of architecture ``student``.

    * ``quick``: 4 envs x 16 steps, 6 iterations, 2 of them critic-only, 2 epochs x 2
      minibatches, critic 64-64, lr 1e-4 constant.
    * ``paper``: 4,096 envs x 24 steps, 300 iterations, the first 30 critic-only, 5 epochs
      x 4 minibatches, critic 512-256-128, lr 3e-5 constant, no entropy bonus. At 1e-4
      the falls-only ASYNC-CA run clipped 15-34 % of its samples an iteration (KL
      0.011-0.029, above ``target_kl``), its entropy fell 8.3 -> 6.1 in 160 actor
      iterations and it blew up at iteration 195; at 3e-5 it clipped 6-15 % (KL
      0.005-0.011) and tracked the OOD clips as well (docs/results/post_fall_cpu).

    Both: ``lambda_act = 1``, ``lambda_fk = 1`` (legs x4), ``lambda_se = 1``.
    """
    if name == "quick":
        p = ppo.PPOConfig(
            num_envs=4,
            num_steps=16,
            num_iterations=6,
            num_epochs=2,
            num_minibatches=2,
            learning_rate=1e-4,
            policy_hidden=(64, 64),
            value_hidden=(64, 64),
        )
        warm = 2
    elif name == "paper":
        p = ppo.PPOConfig(
            num_envs=4096,
            num_steps=24,
            num_iterations=300,
            num_epochs=5,
            num_minibatches=4,
            gamma=0.99,
            gae_lambda=0.95,
            ent_coef=0.0,
            learning_rate=3e-5,
            policy_hidden=(512, 256, 128),
            value_hidden=(512, 256, 128),
        )
        warm = 30
    else:
        raise ConfigError(f"unknown post-training preset {name!r}; choose from ('quick', 'paper')")
    return PostConfig(ppo=p, student=student, critic_warmup_iterations=warm)


# ----------------------------------------------------------------------------- pi_0


@pytree_dataclass
class FrozenPolicy:
    """The frozen pretrained student ``pi_0`` (and what it brings to warm-start ``pi_1``).

    Attributes:
      params: ``pi_0``'s student parameters.
      normalizer: its observation statistics.
      value: the critic of its checkpoint, or ``None`` (an npz export has none).
      config: its ``StudentNetworks`` (static).
      normalize_obs / obs_clip: its normalisation settings (static).
      source: the file it came from (static, for messages).
    """

    params: nets.StudentParams
    normalizer: NormalizerState
    value: Any
    config: distill.StudentNetworks = static_field()
    normalize_obs: bool = static_field(default=True)
    obs_clip: float = static_field(default=5.0)
    source: str = static_field(default="")


def frozen_action(frozen: FrozenPolicy, raw_obs: jax.Array) -> jax.Array:
    """``a0 [..., A]``: ``pi_0``'s mean on raw student observations (no gradient):
    ``inference.make_inference_fn`` of its student and frozen normaliser."""
    return frozen_mean_action(frozen, raw_obs)


# ----------------------------------------------------------------------------- FK guidance


@pytree_dataclass
class GuidanceFK:
    """Constants of ``L_fk`` for one env (build with ``guidance_fk``).

    Attributes:
      tree: the robot's ``motion.kinematics.KinematicTree``.
      default_pose_rad: ``[A]``. qpos_base: ``[nq]`` qpos with the base at the identity.
      weights: ``[K]`` per body.
      action_scale / action_clip: the env's (static).
      joint_qpos_adr: ``[A]`` qpos address of each action joint (static).
      body_idx: ``[K]`` tree indices of the guided bodies (static).
    """

    tree: Any
    default_pose_rad: jax.Array
    qpos_base: jax.Array
    weights: jax.Array
    action_scale: float = static_field()
    action_clip: float = static_field()
    joint_qpos_adr: tuple[int, ...] = static_field()
    body_idx: tuple[int, ...] = static_field()


def guidance_fk(cfg: PostConfig, env: Any) -> GuidanceFK:
    """``GuidanceFK`` of ``env``'s robot, action scale / clip and ``cfg.fk_bodies``.

    Raises:
      ConfigError: a body or an action joint that the robot model does not have.
    """
    from mjx_async.motion.kinematics import g1_kinematic_tree

    tree = g1_kinematic_tree()
    robot = env.robot
    missing = [b for b in cfg.fk_bodies if b not in tree.body_names]
    if missing:
        raise ConfigError(
            f"PostConfig.fk_bodies: {missing} are not bodies of the robot model "
            f"(bodies: {tree.body_names})"
        )
    adr = []
    for name in robot.joint_names:
        if name not in tree.joint_names:
            raise ConfigError(f"action joint {name!r} is not a joint of the kinematic tree")
        adr.append(int(tree.joint_qpos_adr[tree.joint_names.index(name)]))
    qpos = np.zeros(tree.nq, np.float32)
    qpos[3] = 1.0  # the free base at the origin, identity quaternion (w first)
    return GuidanceFK(
        tree=tree,
        default_pose_rad=jnp.asarray(robot.default_joint_pos_rad, jnp.float32),
        qpos_base=jnp.asarray(qpos),
        weights=jnp.asarray(cfg.fk_weights, jnp.float32),
        action_scale=float(env.config.action_scale),
        action_clip=float(env.config.action_clip),
        joint_qpos_adr=tuple(adr),
        body_idx=tuple(tree.body_names.index(b) for b in cfg.fk_bodies),
    )


def target_joint_pos(fk: GuidanceFK, action: jax.Array) -> jax.Array:
    """``q_tar(a) = default + action_scale * clip(a)`` ``[..., A]`` (rad), as the env's PD."""
    a = jnp.clip(action, -fk.action_clip, fk.action_clip)
    return fk.default_pose_rad + fk.action_scale * a


def guided_body_pos(fk: GuidanceFK, action: jax.Array) -> jax.Array:
    """``FK(q_tar(a))``: ``[..., A] -> [..., K, 3]`` guided body origins (m), base at the
    origin."""
    from mjx_async.motion.kinematics import forward_kinematics

    q = target_joint_pos(fk, action)
    lead = q.shape[:-1]
    qpos = jnp.broadcast_to(fk.qpos_base, (*lead, fk.qpos_base.shape[-1]))
    qpos = qpos.at[..., jnp.asarray(fk.joint_qpos_adr)].set(q)
    pos, _ = forward_kinematics(fk.tree, qpos)
    return pos[..., jnp.asarray(fk.body_idx), :]


def fk_loss(fk: GuidanceFK, a1: jax.Array, a0: jax.Array) -> jax.Array:
    """``L_fk = mean_b sum_k w_k ||FK_k(q_tar(a1)) - FK_k(q_tar(a0))||^2``: ``[B, A] x2 ->
    []`` (m^2)."""
    d = guided_body_pos(fk, a1) - jax.lax.stop_gradient(guided_body_pos(fk, a0))
    per = jnp.sum(jnp.square(d), axis=-1)  # [B, K]
    return jnp.mean(jnp.sum(per * fk.weights, axis=-1))


# ----------------------------------------------------------------------------- steps


def check_env(env: Env, frozen: FrozenPolicy, cfg: PostConfig) -> None:
    """``pi_0`` must fit the env and ``cfg.student`` (raises ``ConfigError`` naming its file)."""
    ppo.check_env(env)
    net = distill.network_config(cfg, env)
    if not isinstance(frozen, FrozenPolicy):
        raise ConfigError(f"post-training needs a FrozenPolicy pi_0, got {type(frozen).__name__}")
    if frozen.config.layout != net.layout:
        raise ConfigError(
            f"{frozen.source}: pi_0's observation layout {frozen.config.layout} does not match "
            f"the env {type(env).__name__}'s {net.layout}"
        )
    if frozen.config.student != net.student:
        raise ConfigError(
            f"{frozen.source}: pi_0's network {frozen.config.student} differs from "
            f"PostConfig.student's {net.student}"
        )


def init(
    cfg: PostConfig,
    env: Env,
    frozen: FrozenPolicy,
    key: jax.Array,
    start: FrozenPolicy | None = None,
) -> distill.DistillState:
    """``distill.init`` with ``pi_1`` starting as ``start`` (params, log-std, normaliser,
    and its critic when it has one of the config's shape); ``start`` defaults to
    ``frozen`` (``pi_0``). Another ``start`` continues an earlier post-training (its
    export or checkpoint) while self-guidance keeps pulling toward the original ``pi_0``
    (``train post --from POST --prior PI_0``)."""
    return warm_state(distill.init(cfg, env, None, key), frozen if start is None else start)


def warm_state(state: distill.DistillState, frozen: FrozenPolicy) -> distill.DistillState:
    """``state`` (a fresh distillation state) starting from the pretrained ``frozen``: its
    student (policy, log-std, encoder, estimator), its normaliser and its critic when that
    has the state's shapes (else the fresh one); fresh Adam moments. Copies, never
    ``frozen``'s buffers."""
    value = state.params.value
    if frozen.value is not None and jax.tree_util.tree_structure(
        frozen.value
    ) == jax.tree_util.tree_structure(value):
        same = all(
            a.shape == b.shape
            for a, b in zip(
                jax.tree_util.tree_leaves(frozen.value),
                jax.tree_util.tree_leaves(value),
                strict=True,
            )
        )
        if same:
            value = frozen.value
    params = distill.StudentActorCriticParams(student=frozen.params, value=value)
    params = jax.tree_util.tree_map(jnp.array, params)  # a copy, never pi_0's buffers
    return state.replace(
        params=params,
        opt_state=optim.adam_init(params),
        normalizer=jax.tree_util.tree_map(jnp.array, frozen.normalizer),
    )


@pytree_dataclass
class PostMinibatch:
    """``distill.DistillMinibatch`` plus the raw observations ``pi_0`` acts on."""

    base: distill.DistillMinibatch
    raw_obs: jax.Array


@pytree_dataclass
class PostLossParts(distill.DistillLossParts):
    """The terms of ``post_loss`` (all ``[]``): ``distill.DistillLossParts`` (its
    ``action_loss`` is ``L_act`` against ``pi_0``'s actions), ``L_fk``, its weight and the
    actor gate."""

    fk_loss: jax.Array
    lambda_fk: jax.Array
    actor_gate: jax.Array


def post_loss(
    cfg: PostConfig,
    net: distill.StudentNetworks,
    fk: GuidanceFK,
    frozen: FrozenPolicy,
    params: distill.StudentActorCriticParams,
    mb: PostMinibatch,
    lambda_act: jax.Array | float,
    lambda_se: jax.Array | float,
    gate: jax.Array | float,
) -> tuple[jax.Array, PostLossParts]:
    """Total loss of one minibatch and its parts (module docstring): the distillation
    terms (``distill.loss_parts``) of ``pi_1`` labelled by ``pi_0`` (``frozen_action``
    on ``mb.raw_obs``), plus ``L_fk`` between the two means. ``gate`` (``actor_gate``) is
    recorded in the parts; it is not in the loss (``update`` gates the actor's step)."""
    p = cfg.ppo
    a0 = frozen_action(frozen, mb.raw_obs)
    terms, out, _ = distill.loss_parts(
        cfg, net, params, mb.base.replace(teacher_action=a0), lambda_act, lambda_se
    )
    parts = PostLossParts(
        **fields_of(terms),
        fk_loss=fk_loss(fk, out.mean, a0),
        lambda_fk=jnp.asarray(cfg.lambda_fk, jnp.float32),
        actor_gate=jnp.asarray(gate, jnp.float32),
    )
    actor = (
        cfg.rl_coef * (parts.policy_loss - p.ent_coef * parts.entropy)
        + parts.lambda_act * parts.action_loss
        + parts.lambda_fk * parts.fk_loss
        + parts.lambda_se * parts.estimator_loss
    )
    return actor + p.vf_coef * parts.value_loss, parts


@pytree_dataclass
class PostIterationMetrics:
    """One iteration's rollout statistics and update metrics (``ppo.UpdateMetrics`` with
    ``PostLossParts``)."""

    rollout: distill.DistillRolloutStats
    update: ppo.UpdateMetrics


def actor_gate(cfg: PostConfig, iteration: jax.Array | int) -> jax.Array:
    """1.0 once ``iteration >= critic_warmup_iterations``, else 0.0 (critic-only)."""
    it = jnp.asarray(iteration, jnp.int32)
    return (it >= cfg.critic_warmup_iterations).astype(jnp.float32)


def actor_step_scale(
    params: distill.StudentActorCriticParams, gate: jax.Array | float
) -> distill.StudentActorCriticParams:
    """``optim.adam_step``'s ``step_scale`` for ``params``: ``gate`` on every leaf of the
    student (``pi_1``: policy, log-std, encoder, estimator), 1 on the critic's."""
    g = jnp.asarray(gate, jnp.float32)
    one = jnp.ones((), jnp.float32)
    return distill.StudentActorCriticParams(
        student=jax.tree_util.tree_map(lambda _: g, params.student),
        value=jax.tree_util.tree_map(lambda _: one, params.value),
    )


def rollout(
    cfg: PostConfig, env: Env, frozen: FrozenPolicy, state: distill.DistillState
) -> tuple[distill.DistillState, distill.DistillTransition, distill.DistillRolloutStats]:
    """``pi_1`` acts (sampled) for ``num_steps``; ``teacher_action`` records ``a0`` (for the
    rollout-time ``action_mse``; the loss recomputes it from ``raw_obs``): the distillation
    rollout with pi_0 on the student observation as the labeller."""
    return distill.rollout(cfg, env, None, state, label=lambda es: frozen_action(frozen, es.obs))


def update(
    cfg: PostConfig,
    env: Env,
    frozen: FrozenPolicy,
    fk: GuidanceFK,
    state: distill.DistillState,
    batch: distill.DistillTransition,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[distill.DistillState, ppo.UpdateMetrics]:
    """GAE, then ``num_epochs`` x ``num_minibatches`` Adam steps on ``post_loss``, the
    actor's scaled by ``actor_gate`` (``actor_step_scale``: 0 through the critic warm-up)."""
    p = cfg.ppo
    net = distill.network_config(cfg, env)
    flat = PostMinibatch(
        base=distill.flat_minibatch(cfg, batch),
        raw_obs=batch.raw_obs.reshape((p.batch_size, *batch.raw_obs.shape[2:])),
    )
    lam_act, lam_se = distill.weights_at(cfg, state.iteration)
    gate = actor_gate(cfg, state.iteration)
    grad_fn = jax.value_and_grad(
        lambda prm, mb: post_loss(cfg, net, fk, frozen, prm, mb, lam_act, lam_se, gate),
        has_aux=True,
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
        step_scale=actor_step_scale(state.params, gate),
    )
    return state.replace(params=params, opt_state=opt_state, lr=lr, key=key), metrics


def train_iteration(
    cfg: PostConfig,
    env: Env,
    frozen: FrozenPolicy,
    fk: GuidanceFK,
    state: distill.DistillState,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[distill.DistillState, PostIterationMetrics]:
    """Rollout, post-training update, then (unless frozen) the normaliser update."""
    state, batch, stats = rollout(cfg, env, frozen, state)
    state, metrics = update(cfg, env, frozen, fk, state, batch, mesh)
    if cfg.ppo.normalize_obs and not cfg.freeze_normalizer:
        state = state.replace(normalizer=normalizer_update(state.normalizer, batch.raw_obs))
    state = state.replace(
        iteration=state.iteration + 1, env_steps=state.env_steps + cfg.ppo.batch_size
    )
    return state, PostIterationMetrics(rollout=stats, update=metrics)


def make_post_iteration(
    cfg: PostConfig,
    env: Env,
    frozen: FrozenPolicy,
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[distill.DistillState], tuple[distill.DistillState, PostIterationMetrics]]:
    """A jitted ``train_iteration`` for the host loop; donates its state, not ``pi_0``."""
    check_env(env, frozen, cfg)
    fk = guidance_fk(cfg, env)
    if mesh is not None:
        sharding.check_env_batch(cfg.ppo.num_envs, mesh, "ppo.num_envs")
        state_like = jax.eval_shape(
            functools.partial(init, cfg, env, frozen), jax.random.PRNGKey(0)
        )

        def step(consts: Any, s: distill.DistillState) -> Any:
            return train_iteration(cfg, env, consts[0], consts[1], s, mesh=mesh)

        sharded = sharding.shard_jit(step, mesh, state_like, leading=1)
        consts = sharding.put_replicated((frozen, fk), mesh)
        return lambda state: sharded(consts, ppo.unalias(state))
    data = env_data(env)  # the clips are an argument, not constants of the program

    def one(d: Any, consts: Any, s: distill.DistillState) -> Any:
        return train_iteration(cfg, env_with_data(env, d), consts[0], consts[1], s)

    jitted = jax.jit(one, donate_argnums=2)
    return lambda state: jitted(data, (frozen, fk), ppo.unalias(state))


# ----------------------------------------------------------------------------- loading pi_0


def is_export_name(path: Path) -> bool:
    """A ``.npz`` file that is not a checkpoint (``ckpt_<n>.npz`` / ``best.npz``)."""
    return (
        path.is_file()
        and path.suffix == ".npz"
        and not path.name.startswith("ckpt_")
        and path.name != "best.npz"
    )


def _arch_from_export(policy: Any, init_log_std: float) -> distill.StudentArch:
    s = policy.student
    conv = tuple(int(w.shape[2]) for w in s.conv_weights)
    kernel = int(s.conv_weights[0].shape[0]) if conv else 5
    enc = tuple(int(w.shape[1]) for w in s.encoder_weights)
    est = tuple(int(w.shape[1]) for w in s.estimator_weights[:-1])
    return distill.StudentArch(
        encoder=s.encoder_kind,
        encoder_hidden=enc[:-1],
        conv_channels=conv or (32, 32),
        conv_kernel=kernel,
        conv_stride=int(s.conv_stride) if conv else 2,
        latent_size=enc[-1],
        estimator_hidden=est if s.estimator_weights else (128, 64),
        policy_hidden=tuple(int(w.shape[1]) for w in policy.weights[:-1]),
        activation=policy.activation,
        init_log_std=init_log_std,
        estimator=bool(s.estimator_weights),
    )


def load_pretrained(
    path: Path, env: Any, flag: str = "--from"
) -> tuple[FrozenPolicy, distill.StudentArch]:
    """``pi_0`` from a student npz export, a distillation checkpoint file or a student run
    folder (its latest checkpoint), checked against ``env``'s observation; errors name
    it as the option ``flag`` gave it.

    Returns ``(pi_0, its StudentArch)`` (an export's is read off its layer shapes).
    Nothing is written.

    Raises:
      ConfigError: not a student export / checkpoint, or its observation layout, action
        size or networks do not match the env; names ``path`` and the mismatch.
    """
    from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError
    from mjx_async.train import checkpoint as ckpt
    from mjx_async.train.normalizer import normalizer_init
    from mjx_async.train.presets import config_from_json

    where = f"{flag} {path}"
    layout = distill.obs_layout(env)
    if is_export_name(path):
        try:
            policy = NumpyPolicy.load(path)
        except PolicyFormatError as e:
            raise ConfigError(f"{where}: not a student export nor a checkpoint ({e})") from e
        if policy.kind != "student" or policy.student is None:
            raise ConfigError(
                f"{where}: a {policy.kind!r} export is not a student; post-training starts "
                "from a student (ASYNC-3PT / ASYNC-CA) export or checkpoint"
            )
        lay = policy.student.layout
        got = distill.ObsLayout(
            lay.head_size, lay.history_len, tuple(lay.block_sizes), lay.tail_size
        )
        if got != layout or policy.action_size != env.action_size:
            raise ConfigError(
                f"{where}: its observation layout {got} / {policy.action_size} actions do not "
                f"match the env {type(env).__name__}'s {layout} / {env.action_size} actions "
                "(an ASYNC-3PT student needs the async3pt env, an ASYNC-CA one async_ca)"
            )
        arch = _arch_from_export(policy, 0.0)
        net = distill.network_config(distill.DistillConfig(student=arch), env)
        s = policy.student
        params = nets.StudentParams(
            conv=tuple(
                nets.ConvParams(w=jnp.asarray(w, jnp.float32), b=jnp.asarray(b, jnp.float32))
                for w, b in zip(s.conv_weights, s.conv_biases, strict=True)
            ),
            encoder=nets.mlp_params(s.encoder_weights, s.encoder_biases),
            estimator=nets.mlp_params(s.estimator_weights, s.estimator_biases),
            policy=nets.PolicyParams(
                mean=nets.mlp_params(policy.weights, policy.biases),
                log_std=jnp.asarray(policy.log_std, jnp.float32),
            ),
        )
        like = nets.student_init(jax.random.PRNGKey(0), net.student)
        _check_like(where, params, like)
        frozen = FrozenPolicy(
            params=params,
            normalizer=normalizer_from_moments(policy.obs_mean, policy.obs_var),
            value=None,
            config=net,
            normalize_obs=bool(policy.obs_normalize),
            obs_clip=float(policy.obs_clip),
            source=where,
        )
        return frozen, arch
    if path.is_dir():
        found = ckpt.latest_checkpoint(path)
        if found is None:
            raise ConfigError(
                f"{where}: no checkpoint in {ckpt.checkpoint_dir(path)} (pass a student run "
                "folder, one of its checkpoints, or its `mjx-async export` npz)"
            )
        path, where = found, f"{flag} {found}"
    elif not path.is_file():
        raise ConfigError(f"{where}: no such file or folder")
    try:
        arrays, info = ckpt.read_checkpoint(path)
    except (MjxAsyncError, OSError, ValueError, KeyError) as e:
        raise ConfigError(f"{where}: not a student export nor a checkpoint ({e})") from e
    if "distill" not in info.config:
        raise ConfigError(
            f"{where}: not a student checkpoint (its config has {sorted(info.config)}, no "
            "'distill'): post-training starts from a student, not a teacher"
        )
    dcfg = config_from_json(info.config["distill"], f"{path}: distill")
    net = distill.network_config(dcfg, env)
    obs_size = env.observation_size
    n_mean = arrays.get("normalizer.mean")
    saved_layout = info.config.get("networks", {}).get("layout")
    if n_mean is not None and n_mean.shape != (obs_size,):
        raise ConfigError(
            f"{where}: its observation has {n_mean.shape[0]} features, the env "
            f"{type(env).__name__}'s {obs_size} (layout {net.layout}; an ASYNC-3PT student "
            "needs the async3pt env, an ASYNC-CA one async_ca)"
        )
    if isinstance(saved_layout, dict):
        got = {k: saved_layout.get(k) for k in ("head_size", "history_len", "tail_size")}
        want = {k: getattr(net.layout, k) for k in got}
        if got != want:
            raise ConfigError(
                f"{where}: its observation layout {got} does not match the env "
                f"{type(env).__name__}'s {want}"
            )
    like_student = nets.student_init(jax.random.PRNGKey(0), net.student)
    student = _fill(where, arrays, "params.student", like_student)
    value_like = nets.value_init(jax.random.PRNGKey(0), net.value)
    try:
        value = _fill(where, arrays, "params.value", value_like)
    except ConfigError:
        value = None
    normalizer = _fill(where, arrays, "normalizer", normalizer_init(obs_size))
    frozen = FrozenPolicy(
        params=student,
        normalizer=normalizer,
        value=value,
        config=net,
        normalize_obs=dcfg.ppo.normalize_obs,
        obs_clip=dcfg.ppo.obs_clip,
        source=where,
    )
    return frozen, dcfg.student


def _check_like(where: str, tree: Any, like: Any) -> None:
    a, b = jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(like)
    if jax.tree_util.tree_structure(tree) != jax.tree_util.tree_structure(like) or any(
        x.shape != y.shape for x, y in zip(a, b, strict=True)
    ):
        raise ConfigError(f"{where}: the student's networks do not fit the env's observation")


def _fill(where: str, arrays: dict[str, np.ndarray], prefix: str, like: Any) -> Any:
    from mjx_async.train import checkpoint as ckpt

    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    values = []
    for sub, leaf in leaves:
        key = f"{prefix}.{ckpt.leaf_key(sub)}"
        if key not in arrays:
            raise ConfigError(f"{where}: leaf {key!r} is missing (not a student checkpoint?)")
        if arrays[key].shape != leaf.shape:
            raise ConfigError(
                f"{where}: leaf {key!r} has shape {arrays[key].shape}, the env's observation "
                f"needs {leaf.shape}"
            )
        values.append(jnp.asarray(arrays[key], leaf.dtype))
    return jax.tree_util.tree_unflatten(treedef, values)
