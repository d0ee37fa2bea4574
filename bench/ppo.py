"""``mjx-async bench ppo``: our PPO iteration split into rollout and update, beside brax's PPO.

Both trainers run in ONE process, on the same env, with the same batch (``num_envs`` x
``num_steps`` samples per iteration), the same SGD (``num_epochs`` epochs of
``num_minibatches`` minibatches), the same network widths and activation, observation
normalisation, gradient clipping and learning-rate schedule (``bench_ppo_config``: the
``paper`` preset resized; ``brax_train_kwargs`` maps it onto ``brax.training.agents.ppo
.train``). The env is the registry env through ``envs.brax_env.BraxTrackingEnv`` for brax,
or the toy ``PointMass`` (``--env toy``, for checking the plumbing on a CPU).

How each number is measured (``time.perf_counter``; every timed region ends with
``jax.block_until_ready`` on its outputs):

Ours (``mjx_async.train.ppo``):

* ``compile``: ahead-of-time ``jax.jit(f).lower(...).compile()`` of three functions, each
  timed alone: the rollout (``ppo.rollout``), the update (``ppo.update`` followed by the
  normaliser update and the iteration count, i.e. the rest of ``ppo.train_iteration``) and
  the fused iteration (``ppo.train_iteration``, what ``ppo.make_iteration`` / the runner
  use). All three donate the train state.
* one warm-up call of each after compiling (not timed);
* ``rollout s`` / ``update s``: ``iterations`` host-loop iterations of the two separate
  executables, each call blocked and timed on its own; the table shows the mean per
  iteration. ``update fraction = update s / (rollout s + update s)``.
* ``env steps/s``: ``iterations`` calls of the fused iteration in a host loop (dispatched
  back to back, one block at the end): ``iterations * num_envs * num_steps / seconds``.

Brax (``brax.training.agents.ppo.train``, ``run_evals=False``, so no evaluator rollouts;
the evaluator brax builds anyway gets the toy env, to skip a second MJX reset compile):

* brax runs ``1 + brax_epochs`` "epochs" of ``iterations`` training steps each (one
  training step = ``num_envs * num_steps`` env steps + the SGD on them; brax scans over the
  steps of an epoch inside one ``pmap`` call and blocks on its metrics at the end).
  ``unroll_length = num_steps``, ``batch_size = num_envs / num_minibatches`` (so a minibatch
  holds ``num_envs * num_steps / num_minibatches`` samples, like ours),
  ``num_updates_per_batch = num_epochs``.
* brax times each epoch itself (``training/walltime`` in the metrics its ``progress_fn``
  receives). The first epoch includes the compile and is dropped; ``brax env steps/s`` is
  ``brax_epochs * iterations * num_envs * num_steps`` over the summed wall time of the
  remaining epochs. The intervals between our own ``progress_fn`` timestamps (which also
  include brax's host bookkeeping between epochs) give a second, slightly lower figure,
  kept as ``brax_callback_env_steps_per_s``.

Known differences that remain (they favour neither side by much): brax's policy is its
``normal`` distribution with a learned log-std (as ours) but its kernels are lecun-uniform
(ours orthogonal: no effect on speed); brax shuffles whole ``num_steps`` sequences into
minibatches, ours shuffles samples; ours computes one extra value pass per step on the
pre-reset observation (truncation bootstrap), brax does not bootstrap on timeouts;
ours dispatches one call per iteration, brax one per epoch. ``linear`` / ``cosine``
schedules have no brax equivalent (brax runs a constant rate then).

Absolute figures count only from the GPU::

    python3 -P -m mjx_async.bench.ppo --env async3pt    # the paper preset's sizes
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import time
from collections.abc import Iterator, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env as BraxEnv
from brax.envs.base import State as BraxState

from mjx_async.errors import ConfigError
from mjx_async.train import networks as nets
from mjx_async.train import ppo
from mjx_async.train.normalizer import normalizer_update

#: Env names the benchmark accepts: the registry's MJX envs and the toy point mass.
BENCH_ENVS: tuple[str, ...] = ("async3pt", "teacher", "toy")


def _paper_sizes() -> dict[str, Any]:
    from mjx_async.train.presets import preset

    paper = preset("teacher", "paper")
    return {
        "num_envs": paper.num_envs,
        "num_steps": paper.num_steps,
        "iterations": 10,
        "num_epochs": paper.num_epochs,
        "num_minibatches": paper.num_minibatches,
        "hidden": paper.policy_hidden,
        "brax_epochs": 2,
    }


#: Sizes of a full run (the ``paper`` preset's batch, SGD and networks, 10 timed
#: iterations, 2 timed brax epochs) and of ``--quick``.
DEFAULT_SIZES: dict[str, Any] = _paper_sizes()
QUICK_SIZES: dict[str, Any] = {
    "num_envs": 8,
    "num_steps": 8,
    "iterations": 2,
    "num_epochs": 2,
    "num_minibatches": 2,
    "hidden": (32, 32),
    "brax_epochs": 1,
}


@dataclasses.dataclass(frozen=True)
class PPOBenchResult:
    """One ``run_bench_ppo`` measurement (seconds are wall time; means per iteration).

    ``brax_*`` fields are ``nan`` when brax was not run.
    """

    env: str
    num_envs: int
    num_steps: int
    iterations: int
    num_epochs: int
    num_minibatches: int
    policy_hidden: tuple[int, ...]
    value_hidden: tuple[int, ...]
    compile_rollout_s: float
    compile_update_s: float
    compile_iteration_s: float
    rollout_s: float
    update_s: float
    iteration_s: float
    env_steps_per_s: float
    brax_first_epoch_s: float
    brax_epoch_s: float
    brax_env_steps_per_s: float
    brax_callback_env_steps_per_s: float
    finite: bool

    @property
    def update_fraction(self) -> float:
        """``update_s / (rollout_s + update_s)`` of the split timing."""
        return self.update_s / (self.rollout_s + self.update_s)

    @property
    def ratio(self) -> float:
        """Our env steps/s over brax's (``nan`` without brax)."""
        return self.env_steps_per_s / self.brax_env_steps_per_s

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.num_steps


# ----------------------------------------------------------------------------- set-up


def bench_ppo_config(
    num_envs: int,
    num_steps: int,
    iterations: int,
    policy_hidden: Sequence[int] = DEFAULT_SIZES["hidden"],
    value_hidden: Sequence[int] = DEFAULT_SIZES["hidden"],
    num_epochs: int = DEFAULT_SIZES["num_epochs"],
    num_minibatches: int = DEFAULT_SIZES["num_minibatches"],
) -> ppo.PPOConfig:
    """The ``teacher`` ``paper`` preset (adaptive-KL lr, entropy 0.005, obs normalisation,
    value clipping, grad clip 1) at the given sizes.

    Raises:
      ConfigError: a bad size, or ``num_minibatches`` not dividing ``num_envs`` (brax
        splits whole env sequences into minibatches).
    """
    from mjx_async.train.presets import preset

    if not isinstance(num_minibatches, int) or num_minibatches < 1 or num_envs % num_minibatches:
        raise ConfigError(
            f"bench ppo: num_minibatches={num_minibatches} must divide num_envs={num_envs} "
            "(brax's minibatches are whole env sequences)"
        )
    return dataclasses.replace(
        preset("teacher", "paper"),
        num_envs=num_envs,
        num_steps=num_steps,
        num_iterations=iterations,
        num_epochs=num_epochs,
        num_minibatches=num_minibatches,
        policy_hidden=tuple(policy_hidden),
        value_hidden=tuple(value_hidden),
    )


def brax_train_kwargs(cfg: ppo.PPOConfig) -> dict[str, Any]:
    """``brax.training.agents.ppo.train`` arguments equivalent to ``cfg`` (batch, SGD,
    networks, normalisation, losses, schedule); the caller adds env, steps and callbacks."""
    from brax.training.agents.ppo import networks as ppo_networks

    network_factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=cfg.policy_hidden,
        value_hidden_layer_sizes=cfg.value_hidden,
        activation=nets.ACTIVATIONS[cfg.activation],
        distribution_type="normal",
        noise_std_type="log",
        init_noise_std=math.exp(cfg.init_log_std),
    )
    return {
        "num_envs": cfg.num_envs,
        "unroll_length": cfg.num_steps,
        "batch_size": cfg.num_envs // cfg.num_minibatches,
        "num_minibatches": cfg.num_minibatches,
        "num_updates_per_batch": cfg.num_epochs,
        "learning_rate": cfg.learning_rate,
        "learning_rate_schedule": "ADAPTIVE_KL" if cfg.lr_schedule == "adaptive_kl" else None,
        "desired_kl": cfg.target_kl,
        "learning_rate_schedule_min_lr": cfg.lr_min,
        "learning_rate_schedule_max_lr": cfg.lr_max,
        "entropy_cost": cfg.ent_coef,
        "discounting": cfg.gamma,
        "gae_lambda": cfg.gae_lambda,
        "clipping_epsilon": cfg.clip_eps,
        "clipping_epsilon_value": cfg.value_clip_eps,
        "vf_loss_coefficient": cfg.vf_coef,
        "max_grad_norm": cfg.max_grad_norm,
        "normalize_advantage": cfg.normalize_advantages,
        "normalize_observations": cfg.normalize_obs,
        "reward_scaling": cfg.reward_scale,
        "action_repeat": 1,
        "network_factory": network_factory,
    }


class BraxProtocolEnv(BraxEnv):
    """Any ``train.env_protocol.Env`` (auto-resetting, one env) through brax's ``Env``
    interface, for envs without their own wrapper (the toy point mass; the MJX envs use
    ``envs.brax_env.BraxTrackingEnv``). Wrap it with ``wrap_for_brax_training``."""

    def __init__(self, env: Any) -> None:
        self.env = env

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return "jax"

    def _state(self, s: Any, info: dict[str, Any]) -> BraxState:
        done = jnp.logical_or(s.terminated, s.truncated).astype(jnp.float32)
        return BraxState(
            pipeline_state=s,
            obs=s.obs,
            reward=s.reward.astype(jnp.float32),
            done=done,
            metrics={},
            info={**info, "truncation": s.truncated.astype(jnp.float32)},
        )

    def reset(self, rng: jax.Array) -> BraxState:
        return self._state(self.env.reset(rng), {})

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        return self._state(self.env.step(state.pipeline_state, action), state.info)


def make_bench_envs(env_name: str, bank: Any = None) -> tuple[Any, Any, int]:
    """``(our env, brax env, episode length)`` of ``env_name`` (one of ``BENCH_ENVS``).

    ``bank`` (a ``MotionBank``) feeds the MJX envs; ``None`` means
    ``bench.env.bench_bank()``. Unused for ``toy``.
    """
    if env_name not in BENCH_ENVS:
        raise ConfigError(f"bench ppo: unknown env {env_name!r}; choose from {BENCH_ENVS}")
    if env_name == "toy":
        from mjx_async.train.toy import PointMass

        env = PointMass()
        return env, BraxProtocolEnv(env), env.max_steps
    from mjx_async.envs.brax_env import BraxTrackingEnv
    from mjx_async.envs.config import ResetSamplingConfig
    from mjx_async.envs.registry import get_config, make_env

    if bank is None:
        from mjx_async.bench.env import bench_bank

        bank = bench_bank()
    # uniform restarts: brax steps env.step, so both trainers run the very same env
    cfg = dataclasses.replace(get_config(env_name), reset_sampling=ResetSamplingConfig())
    env = make_env(env_name, bank, cfg)
    brax_env = BraxTrackingEnv(env)
    return env, brax_env, brax_env.episode_length


@contextlib.contextmanager
def brax_jax_compat() -> Iterator[None]:
    """Install ``envs.brax_env.device_put_replicated`` as ``jax.device_put_replicated``
    for the duration, where this JAX lacks it (brax 0.14.2 calls it)."""
    from mjx_async.envs.brax_env import device_put_replicated

    missing = not hasattr(jax, "device_put_replicated")
    if missing:
        jax.device_put_replicated = device_put_replicated  # type: ignore[attr-defined]
    try:
        yield
    finally:
        if missing:
            delattr(jax, "device_put_replicated")


# ----------------------------------------------------------------------------- timing


def _finite(tree: Any) -> bool:
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
    return all(np.isfinite(x).all() for x in leaves if np.issubdtype(x.dtype, np.number))


@dataclasses.dataclass(frozen=True)
class _OursTiming:
    compile_rollout_s: float
    compile_update_s: float
    compile_iteration_s: float
    rollout_s: float
    update_s: float
    iteration_s: float
    finite: bool


def _compile(fn: Any, *args: Any) -> tuple[Any, float]:
    start = time.perf_counter()
    compiled = jax.jit(fn, donate_argnums=0).lower(*args).compile()
    return compiled, time.perf_counter() - start


def time_ours(cfg: ppo.PPOConfig, env: Any, iterations: int, seed: int = 0) -> _OursTiming:
    """Compile, warm up and time our rollout, update and fused iteration (module doc)."""
    ppo.check_env(env)

    def rollout_fn(state: ppo.TrainState) -> Any:
        return ppo.rollout(cfg, env, state)

    def update_fn(state: ppo.TrainState, batch: ppo.Transition) -> Any:
        # the update half of ppo.train_iteration
        state, metrics = ppo.update(cfg, env, state, batch)
        if cfg.normalize_obs:
            state = state.replace(normalizer=normalizer_update(state.normalizer, batch.raw_obs))
        return state.replace(iteration=state.iteration + 1), metrics

    def iteration_fn(state: ppo.TrainState) -> Any:
        return ppo.train_iteration(cfg, env, state)

    state = ppo.unalias(jax.jit(functools.partial(ppo.init, cfg, env))(jax.random.key(seed)))
    jax.block_until_ready(state)
    rollout_c, compile_rollout_s = _compile(rollout_fn, state)
    batch_shape = jax.eval_shape(rollout_fn, state)[1]
    update_c, compile_update_s = _compile(update_fn, state, batch_shape)
    iteration_c, compile_iteration_s = _compile(iteration_fn, state)

    # warm-up (first executions: allocations, autotuning)
    state, batch, _ = rollout_c(state)
    state, _ = update_c(state, batch)
    state, _ = iteration_c(state)
    jax.block_until_ready(state)

    rollout_times, update_times = [], []
    finite = True
    for _ in range(iterations):
        start = time.perf_counter()
        state, batch, stats = rollout_c(state)
        jax.block_until_ready((state, batch, stats))
        mid = time.perf_counter()
        state, metrics = update_c(state, batch)
        jax.block_until_ready((state, metrics))
        rollout_times.append(mid - start)
        update_times.append(time.perf_counter() - mid)
        finite = finite and _finite((stats, metrics))

    start = time.perf_counter()
    outs = []
    for _ in range(iterations):
        state, m = iteration_c(state)
        outs.append(m)
    jax.block_until_ready((state, outs))
    fused_s = time.perf_counter() - start
    finite = finite and _finite((outs, state.params))
    return _OursTiming(
        compile_rollout_s=compile_rollout_s,
        compile_update_s=compile_update_s,
        compile_iteration_s=compile_iteration_s,
        rollout_s=float(np.mean(rollout_times)),
        update_s=float(np.mean(update_times)),
        iteration_s=fused_s / iterations,
        finite=finite,
    )


@dataclasses.dataclass(frozen=True)
class _BraxTiming:
    first_epoch_s: float
    epoch_s: float
    env_steps_per_s: float
    callback_env_steps_per_s: float
    finite: bool


def time_brax(
    cfg: ppo.PPOConfig,
    brax_env: Any,
    episode_length: int,
    iterations: int,
    brax_epochs: int,
    seed: int = 0,
) -> _BraxTiming:
    """Run brax's PPO for ``1 + brax_epochs`` epochs of ``iterations`` training steps and
    time it from its own per-epoch wall time, dropping the first (compile) epoch."""
    from brax.training.agents.ppo import train as brax_ppo

    from mjx_async.envs.brax_env import wrap_for_brax_training
    from mjx_async.train.toy import PointMass

    if brax_epochs < 1:
        raise ConfigError(f"bench ppo: brax_epochs must be >= 1, got {brax_epochs}")
    epochs = 1 + brax_epochs
    steps_per_epoch = iterations * cfg.num_envs * cfg.num_steps
    calls: list[tuple[float, int, dict[str, Any]]] = []

    def progress(step: int, metrics: dict[str, Any]) -> None:
        calls.append((time.perf_counter(), int(step), dict(metrics)))

    with brax_jax_compat():
        brax_ppo.train(
            environment=brax_env,
            wrap_env_fn=wrap_for_brax_training,
            num_timesteps=epochs * steps_per_epoch,
            num_evals=epochs + 1,  # brax runs num_evals - 1 epochs, one progress_fn each
            run_evals=False,
            # brax builds its evaluator even without evals (and compiles its env's reset):
            # give it the toy env so that costs nothing; it never runs
            eval_env=BraxProtocolEnv(PointMass()),
            num_eval_envs=1,
            episode_length=episode_length,
            progress_fn=progress,
            seed=seed,
            **brax_train_kwargs(cfg),
        )
    if len(calls) != epochs or calls[-1][1] != epochs * steps_per_epoch:
        raise RuntimeError(
            f"brax ran {len(calls)} epochs to step {calls[-1][1] if calls else 0}; "
            f"expected {epochs} epochs of {steps_per_epoch} steps"
        )
    walltime = [float(m["training/walltime"]) for _, _, m in calls]
    epoch_times = np.diff([0.0, *walltime])
    timed_s = float(np.sum(epoch_times[1:]))
    callback_s = calls[-1][0] - calls[0][0]
    timed_steps = brax_epochs * steps_per_epoch
    return _BraxTiming(
        first_epoch_s=float(epoch_times[0]),
        epoch_s=timed_s / brax_epochs,
        env_steps_per_s=timed_steps / timed_s,
        callback_env_steps_per_s=timed_steps / callback_s,
        finite=all(_finite(m) for _, _, m in calls),
    )


def run_bench_ppo(
    env_name: str = "async3pt",
    num_envs: int = DEFAULT_SIZES["num_envs"],
    num_steps: int = DEFAULT_SIZES["num_steps"],
    iterations: int = DEFAULT_SIZES["iterations"],
    policy_hidden: Sequence[int] = DEFAULT_SIZES["hidden"],
    value_hidden: Sequence[int] = DEFAULT_SIZES["hidden"],
    num_epochs: int = DEFAULT_SIZES["num_epochs"],
    num_minibatches: int = DEFAULT_SIZES["num_minibatches"],
    brax_epochs: int = DEFAULT_SIZES["brax_epochs"],
    *,
    bank: Any = None,
    run_brax: bool = True,
    seed: int = 0,
) -> PPOBenchResult:
    """Time our PPO (split and fused) and brax's PPO on one env and batch (module doc).

    Args:
      env_name: one of ``BENCH_ENVS``.
      num_envs, num_steps: the batch of one iteration (brax: ``num_envs``,
        ``unroll_length``).
      iterations: timed iterations of ours; training steps per brax epoch.
      policy_hidden, value_hidden: MLP widths of both trainers.
      num_epochs, num_minibatches: the SGD of one iteration.
      brax_epochs: timed brax epochs (after one compile epoch).
      bank: motion bank of the MJX envs (default ``bench_bank()``).
      run_brax: ``False`` times ours only (``brax_*`` fields ``nan``).
      seed: PRNG seed of both.
    """
    if not isinstance(iterations, int) or iterations < 1:
        raise ConfigError(f"bench ppo: iterations must be an integer >= 1, got {iterations!r}")
    cfg = bench_ppo_config(
        num_envs, num_steps, iterations, policy_hidden, value_hidden, num_epochs, num_minibatches
    )
    env, brax_env, episode_length = make_bench_envs(env_name, bank)
    ours = time_ours(cfg, env, iterations, seed)
    nan = float("nan")
    brax = _BraxTiming(nan, nan, nan, nan, True)
    if run_brax:
        brax = time_brax(cfg, brax_env, episode_length, iterations, brax_epochs, seed)
    return PPOBenchResult(
        env=env_name,
        num_envs=cfg.num_envs,
        num_steps=cfg.num_steps,
        iterations=iterations,
        num_epochs=cfg.num_epochs,
        num_minibatches=cfg.num_minibatches,
        policy_hidden=cfg.policy_hidden,
        value_hidden=cfg.value_hidden,
        compile_rollout_s=ours.compile_rollout_s,
        compile_update_s=ours.compile_update_s,
        compile_iteration_s=ours.compile_iteration_s,
        rollout_s=ours.rollout_s,
        update_s=ours.update_s,
        iteration_s=ours.iteration_s,
        env_steps_per_s=cfg.batch_size / ours.iteration_s,
        brax_first_epoch_s=brax.first_epoch_s,
        brax_epoch_s=brax.epoch_s,
        brax_env_steps_per_s=brax.env_steps_per_s,
        brax_callback_env_steps_per_s=brax.callback_env_steps_per_s,
        finite=ours.finite and brax.finite,
    )


# ----------------------------------------------------------------------------- report


def format_table(r: PPOBenchResult, device: str | None = None) -> str:
    """The markdown table of one result, with its set-up and compile times."""
    if device is None:
        device = ", ".join(sorted({d.device_kind for d in jax.devices()}))
    widths = "-".join(map(str, r.policy_hidden))
    if r.value_hidden != r.policy_hidden:
        widths += f" / value {'-'.join(map(str, r.value_hidden))}"
    lines = [
        f"PPO iteration, env `{r.env}`, {r.num_envs} envs x {r.num_steps} steps "
        f"({r.steps_per_iteration:,} env steps), {r.num_epochs} epochs x "
        f"{r.num_minibatches} minibatches, networks {widths}, {r.iterations} timed "
        f"iterations; device: {device}" + ("" if r.finite else "; NON-FINITE VALUES SEEN"),
        "",
        "| ours rollout s | ours update s | update fraction | ours env steps/s "
        "| brax env steps/s | ours / brax |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {r.rollout_s:.4f} | {r.update_s:.4f} | {100 * r.update_fraction:.1f}% "
        f"| {r.env_steps_per_s:,.0f} | {_num(r.brax_env_steps_per_s, ',.0f')} "
        f"| {_num(r.ratio, '.2f')}x |",
        "",
        f"ours: fused iteration {r.iteration_s:.4f} s; compile rollout "
        f"{r.compile_rollout_s:.1f} s, update {r.compile_update_s:.1f} s, fused iteration "
        f"{r.compile_iteration_s:.1f} s. brax: first epoch (compile + {r.iterations} steps) "
        f"{_num(r.brax_first_epoch_s, '.1f')} s, timed epoch {_num(r.brax_epoch_s, '.3f')} s; "
        f"from callback timestamps {_num(r.brax_callback_env_steps_per_s, ',.0f')} env "
        "steps/s.",
        f"targets: ours / brax >= 1.0x: {_verdict(r.ratio >= 1.0, r.ratio)}; "
        f"update < 15% of the iteration: {_verdict(r.update_fraction < 0.15, 0.0)}.",
    ]
    return "\n".join(lines)


def _num(value: float, spec: str) -> str:
    return "n/a" if math.isnan(value) else format(value, spec)


def _verdict(ok: bool, value: float) -> str:
    if math.isnan(value):
        return "n/a"
    return "met" if ok else "NOT met"


def main(argv: Sequence[str] | None = None) -> int:
    """``python3 -P -m mjx_async.bench.ppo [options]``: the same options as
    ``mjx-async bench ppo`` (see its ``--help``)."""
    import sys

    from mjx_async.cli import main as cli_main

    args = list(sys.argv[1:] if argv is None else argv)
    return cli_main(["bench", "ppo", *args])


if __name__ == "__main__":
    raise SystemExit(main())
