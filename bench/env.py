"""Env throughput: the teacher and ASYNC-3PT student envs beside the raw physics.

Each env runs ``steps`` control steps per jitted call (vmapped ``env.step`` with random
actions, auto-reset included) at each batch size; the raw MJX physics of the same model
(same substeps, random PD targets) and C MuJoCo (``mujoco.rollout`` on all cores) run in
the same process, so the printed ratios compare like with like. Absolute figures count
only from the GPU. The table is ``bench.physics_study``'s for one preset without its
variants (every rollout compiled up front, then timed alone).

    mjx-async bench env --envs 4096 8192 16384
    python3 -P -m mjx_async.bench.env --envs 4096 8192 16384
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from typing import Any

from mjx_async.bench.physics import PreparedBench, run_prepared


@dataclasses.dataclass(frozen=True)
class EnvBenchResult:
    env: str
    num_envs: int
    env_steps_per_s: float
    seconds: float
    compile_s: float
    finite: bool


def bench_bank(num_clips: int = 8, duration_s: float = 12.0, seed: int = 0):
    """A small motion bank of procedural clips of every kind (generated here)."""
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.procedural import MOTION_KINDS, generate_clip

    clips = [
        generate_clip(MOTION_KINDS[i % len(MOTION_KINDS)], seed=seed + i, duration_s=duration_s)
        for i in range(num_clips)
    ]
    return MotionBank.from_clips(clips)


def prepare_env(
    name: str, bank, num_envs: int, *, steps: int = 20, physics: Any = None
) -> PreparedBench:
    """The ``bench.env`` rollout of env ``name``, traced and lowered, not compiled."""
    import jax

    from mjx_async.envs.registry import get_config, make_env

    cfg = get_config(name)
    if physics is not None:
        cfg = dataclasses.replace(cfg, physics=physics)
    env = make_env(name, bank, cfg)
    step = jax.vmap(env.step)

    def rollout(state, key):
        keys = jax.random.split(key, steps)

        def one(s, k):
            action = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return step(s, action), None

        state, _ = jax.lax.scan(one, state, keys)
        return state

    run = jax.jit(rollout, donate_argnums=0)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    key = jax.random.PRNGKey(1)
    return PreparedBench(
        lowered=run.lower(state, key),
        state=state,
        arg=lambda i: jax.random.PRNGKey(1 + i),
        num_envs=num_envs,
        control_steps=steps,
    )


def time_env(name: str, prepared: PreparedBench, calls: int = 5) -> EnvBenchResult:
    """Time a ``prepare_env`` rollout (compiling it first if needed). ``compile_s`` is the
    compile plus the first call."""
    import jax.numpy as jnp

    compile_before = prepared.compile_s if prepared.compiled is not None else 0.0
    state, seconds, first_s = run_prepared(prepared, calls)
    finite = bool(jnp.all(jnp.isfinite(state.obs)))
    return EnvBenchResult(
        name,
        prepared.num_envs,
        prepared.num_envs * prepared.control_steps * calls / seconds,
        seconds,
        compile_before + first_s,
        finite,
    )


def bench_env(
    name: str, bank, num_envs: int, *, steps: int = 20, calls: int = 5, physics: Any = None
) -> EnvBenchResult:
    """Env steps per second of the registered env ``name`` at ``num_envs``, with its
    default physics or ``physics`` (an ``envs.physics.PhysicsConfig``)."""
    return time_env(name, prepare_env(name, bank, num_envs, steps=steps, physics=physics), calls)


def study_argv(
    envs: Sequence[int],
    names: Sequence[str],
    *,
    steps: int = 20,
    calls: int = 5,
    cpu_batch: int = 2048,
    physics: str = "fast",
    compile_threads: int = 8,
    deadline_s: float = 1e9,
    out: str | None = None,
) -> list[str]:
    """The ``bench.physics_study`` arguments of this benchmark: the env rows of one preset
    at each batch size beside its raw physics, and C MuJoCo, without the variants."""
    argv = ["--env-presets", f"{physics}={','.join(str(n) for n in envs)}", "--names", *names]
    argv += ["--steps", str(steps), "--calls", str(calls), "--cpu-batch", str(cpu_batch)]
    argv += ["--compile-threads", str(compile_threads), "--deadline", str(deadline_s)]
    argv += ["--skip-variants"] + (["--out", out] if out else [])
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[4096, 8192, 16384])
    parser.add_argument("--names", nargs="+", default=["async3pt", "teacher"])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--calls", type=int, default=5)
    parser.add_argument("--cpu-batch", type=int, default=2048)
    parser.add_argument(
        "--physics", default="fast", help="physics preset of the envs and the raw physics"
    )
    parser.add_argument("--compile-threads", type=int, default=8)
    parser.add_argument("--deadline", type=float, default=1e9, help="seconds")
    parser.add_argument("--out", default=None, help="also write the table here")
    return run_from_args(parser.parse_args(argv))


def run_from_args(args: argparse.Namespace) -> int:
    """Run the benchmark for the parsed options of ``mjx-async bench env`` (or ``main``):
    ``envs``, ``names``, ``steps``, ``calls``, ``cpu_batch``, ``physics``,
    ``compile_threads``, ``deadline``, ``out``."""
    from mjx_async.bench import physics_study

    return physics_study.main(
        study_argv(
            args.envs,
            args.names,
            steps=args.steps,
            calls=args.calls,
            cpu_batch=args.cpu_batch,
            physics=args.physics,
            compile_threads=args.compile_threads,
            deadline_s=args.deadline,
            out=None if args.out is None else str(args.out),
        )
    )


if __name__ == "__main__":
    raise SystemExit(main())
