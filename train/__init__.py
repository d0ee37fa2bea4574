"""Optax-free PPO, distillation and checkpoints (installed as ``mjx_async.train``).

Modules:

* ``optim``: Adam / AdamW over pytrees, global-norm clipping, LR schedules, KL-adaptive LR.
* ``networks``: MLPs, Gaussian policy, value function and the student (history encoder +
  estimator head) as pure ``init`` / ``apply`` functions over parameter pytrees.
* ``normalizer``: running mean / variance observation normaliser.
* ``ppo``: GAE, PPO losses, ``PPOConfig``, ``init`` / ``rollout`` / ``update`` and
  ``make_train(cfg, env) -> train(key)``.
* ``distill``: teacher-student distillation (DAgger + PPO) on the same loop.
* ``rollout_common``: the rollout loop and episode bookkeeping of ``ppo`` and ``distill``.
* ``env_protocol``: the duck-typed env interface the trainer is written against.
* ``toy``: a point-mass task implementing that interface (tests and smoke runs).
* ``checkpoint``: atomic npz checkpoints of a state pytree (last K + best), template-checked
  loading, ``latest_checkpoint``.
* ``runner``: the host loop ``run_training`` (checkpoints, exact resume, CSV / TensorBoard
  / plots, progress bar, NaN stop).
* ``sharding``: data parallelism over several devices (envs and minibatches split along a
  1-D mesh ``data``, parameters replicated); ``distributed``: multi-process start-up from
  the environment (NCCL options). The benchmarks live in ``mjx_async.bench``.
"""

from mjx_async.train.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from mjx_async.train.env_protocol import Env, EnvState
from mjx_async.train.ppo import (
    IterationMetrics,
    PPOConfig,
    TrainState,
    Transition,
    evaluate,
    gae,
    init,
    make_iteration,
    make_train,
    rollout,
    train_iteration,
    update,
)
from mjx_async.train.runner import RunResult, TrainingDivergedError, run_training

__all__ = [
    "CheckpointError",
    "Env",
    "EnvState",
    "IterationMetrics",
    "PPOConfig",
    "RunResult",
    "TrainState",
    "TrainingDivergedError",
    "Transition",
    "evaluate",
    "gae",
    "init",
    "latest_checkpoint",
    "load_checkpoint",
    "make_iteration",
    "make_train",
    "rollout",
    "run_training",
    "save_checkpoint",
    "train_iteration",
    "update",
]
