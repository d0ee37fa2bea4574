"""Env throughput: the teacher and ASYNC-3PT student envs beside the raw physics.

Each env runs ``steps`` control steps per jitted call (vmapped ``env.step`` with random
actions, auto-reset included) at each batch size; the raw MJX physics of the same model
(same substeps, random PD targets) and C MuJoCo (``mujoco.rollout`` on all cores) run in
the same process, so the printed ratios compare like with like. Absolute figures count
only from the GPU.

    python3 -P -m mjx_async.eval.bench_env --envs 4096 8192 16384
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from typing import Any

from mjx_async.eval.bench_physics import PreparedBench, bench_c_mujoco, bench_mjx, run_prepared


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
    """The ``bench_env`` rollout of env ``name``, traced and lowered, not compiled."""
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
    args = parser.parse_args(argv)
    from mjx_async.envs.physics import physics_preset

    physics = physics_preset(args.physics)
    bank = bench_bank()
    cpu = bench_c_mujoco(args.cpu_batch, control_steps=args.steps, physics=physics)
    rows = [
        "| what | envs | env steps/s | x raw MJX (same envs) | x C MuJoCo | compile s |",
        "|---|---|---|---|---|---|",
        f"| C MuJoCo rollout, {cpu.backend} | {cpu.num_envs} | {cpu.env_steps_per_s:,.0f} "
        f"| - | 1.00 | - |",
    ]
    for n in args.envs:
        raw = bench_mjx(n, control_steps_per_call=args.steps, calls=args.calls, physics=physics)
        rows.append(
            f"| raw MJX physics | {n} | {raw.env_steps_per_s:,.0f} | 1.00 | "
            f"{raw.env_steps_per_s / cpu.env_steps_per_s:.2f} | - |"
        )
        for name in args.names:
            r = bench_env(name, bank, n, steps=args.steps, calls=args.calls, physics=physics)
            rows.append(
                f"| env {name}{'' if r.finite else ' (NON-FINITE)'} | {n} | "
                f"{r.env_steps_per_s:,.0f} | {r.env_steps_per_s / raw.env_steps_per_s:.2f} | "
                f"{r.env_steps_per_s / cpu.env_steps_per_s:.2f} | {r.compile_s:.0f} |"
            )
        print("\n".join(rows), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
