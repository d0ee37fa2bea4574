"""Raw physics throughput of the G1 model: MJX (batched, jitted) beside C MuJoCo.

This is the baseline every env benchmark is compared with: the same model, the same
substeps per 50 Hz control step, random PD targets about the home pose, no env logic.
Both are run in the same process so their ratio is meaningful; absolute figures count
only when taken on the GPU.

    python -m mjx_async.bench.physics --envs 4096 16384 --cpu-batch 512
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class PhysicsBenchResult:
    """One throughput measurement."""

    backend: str  # "mjx" or "c-mujoco"
    num_envs: int
    substeps: int
    physics_steps_per_s: float
    env_steps_per_s: float
    seconds: float
    note: str = ""


def _control_noise(rng: np.random.Generator, shape: tuple[int, ...], scale: float) -> np.ndarray:
    return (scale * rng.standard_normal(shape)).astype(np.float32)


@dataclasses.dataclass
class PreparedBench:
    """A jitted benchmark rollout split into compile and timing, so that several can be
    compiled at once (``compile_all``: XLA compiles without the GIL) and timed one by one.

    Attributes:
      lowered: the ``jax.stages.Lowered`` rollout ``(state, arg) -> state``, its state
        argument donated.
      state: the initial batched state (consumed by ``run_prepared``).
      arg: ``arg(i)`` is the ``i``-th call's second argument (call 0 is the warm-up).
      num_envs / control_steps: batch size and 50 Hz control steps per call.
      substeps: physics steps per control step (raw physics rows; 0 if not recorded).
      compiled: the executable once ``compile`` ran; ``compile_s`` its compile time.
    """

    lowered: Any
    state: Any
    arg: Callable[[int], Any]
    num_envs: int
    control_steps: int
    substeps: int = 0
    compiled: Any = None
    compile_s: float = float("nan")

    def compile(self) -> PreparedBench:
        if self.compiled is None:
            start = time.perf_counter()
            self.compiled = self.lowered.compile()
            self.compile_s = time.perf_counter() - start
        return self


def compile_all(
    prepared: Sequence[PreparedBench], threads: int = 8, *, keep_errors: bool = False
) -> list[Exception | None]:
    """Compile every benchmark, ``threads`` at a time (1: one after the other).

    With ``keep_errors`` a benchmark that fails to compile is left uncompiled and its
    exception returned at its index (``None`` for the others); without, the first error
    is raised.
    """

    def one(p: PreparedBench) -> Exception | None:
        try:
            p.compile()
        except Exception as e:
            if not keep_errors:
                raise
            return e
        return None

    if threads <= 1:
        return [one(p) for p in prepared]
    with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(one, prepared))


def run_prepared(p: PreparedBench, calls: int) -> tuple[Any, float, float]:
    """Warm up once, then time ``calls`` calls: ``(final state, seconds, first-call s)``
    where the first call's seconds include the compile if it had not happened yet."""
    import jax

    start = time.perf_counter()
    p.compile()
    state = p.compiled(p.state, p.arg(0))
    p.state = None  # donated
    jax.block_until_ready(state)
    first_s = time.perf_counter() - start
    start = time.perf_counter()
    for i in range(calls):
        state = p.compiled(state, p.arg(i + 1))
    jax.block_until_ready(state)
    return state, time.perf_counter() - start, first_s


def prepare_mjx(
    num_envs: int,
    *,
    control_steps_per_call: int = 20,
    target_noise_rad: float = 0.1,
    seed: int = 0,
    physics: Any = None,
) -> PreparedBench:
    """The raw MJX physics rollout of ``bench_mjx``, traced and lowered, not compiled."""
    import jax
    import jax.numpy as jnp

    from mjx_async.envs import physics as physics_lib
    from mjx_async.versions import check_versions, import_mjx

    mjx = import_mjx()

    check_versions()
    physics = physics_lib.physics_preset("faithful") if physics is None else physics
    g1 = physics_lib.load_robot(physics)
    substeps = physics_lib.substeps(physics, g1.control_dt_s)
    mx = physics_lib.put_model(g1.model, physics)
    home_q = jnp.asarray(g1.default_qpos, jnp.float32)
    home_ctrl = jnp.asarray(g1.default_joint_pos_rad, jnp.float32)

    def init(key):
        d = mjx.make_data(mx)
        noise = 0.02 * jax.random.normal(key, (g1.num_joints,))
        return d.replace(qpos=home_q.at[7:].add(noise), ctrl=home_ctrl)

    def control_step(d, key):
        ctrl = home_ctrl + target_noise_rad * jax.random.normal(key, (g1.num_joints,))
        d = d.replace(ctrl=ctrl)
        d = jax.lax.fori_loop(0, substeps, lambda _, x: mjx.step(mx, x), d)
        return d, None

    def rollout(d, key):
        keys = jax.random.split(key, control_steps_per_call)
        d, _ = jax.lax.scan(control_step, d, keys)
        return d

    batched = jax.jit(jax.vmap(rollout), donate_argnums=0)
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    data = jax.jit(jax.vmap(init))(keys)
    return PreparedBench(
        lowered=batched.lower(data, keys),
        state=data,
        arg=lambda i: keys if i == 0 else jax.random.split(jax.random.PRNGKey(i), num_envs),
        num_envs=num_envs,
        control_steps=control_steps_per_call,
        substeps=substeps,
    )


def time_mjx(prepared: PreparedBench, calls: int = 5) -> PhysicsBenchResult:
    """Time a ``prepare_mjx`` rollout (compiling it first if needed)."""
    import jax
    import jax.numpy as jnp

    data, seconds, _ = run_prepared(prepared, calls)
    env_steps = prepared.num_envs * prepared.control_steps * calls
    substeps = prepared.substeps
    finite = bool(jnp.all(jnp.isfinite(data.qpos)))
    return PhysicsBenchResult(
        backend=f"mjx ({jax.default_backend()})",
        num_envs=prepared.num_envs,
        substeps=substeps,
        physics_steps_per_s=env_steps * substeps / seconds,
        env_steps_per_s=env_steps / seconds,
        seconds=seconds,
        note="" if finite else "non-finite state!",
    )


def bench_mjx(
    num_envs: int,
    *,
    control_steps_per_call: int = 20,
    calls: int = 5,
    target_noise_rad: float = 0.1,
    seed: int = 0,
    physics: Any = None,
) -> PhysicsBenchResult:
    """MJX physics: ``num_envs`` G1s, ``control_steps_per_call`` 50 Hz steps per jit call.

    ``physics``: an ``envs.physics.PhysicsConfig`` (default: the ``faithful`` preset, the
    scene as shipped).
    """
    prepared = prepare_mjx(
        num_envs,
        control_steps_per_call=control_steps_per_call,
        target_noise_rad=target_noise_rad,
        seed=seed,
        physics=physics,
    )
    return time_mjx(prepared, calls)


def bench_c_mujoco(
    num_envs: int,
    *,
    control_steps: int = 20,
    threads: int | None = None,
    target_noise_rad: float = 0.1,
    seed: int = 0,
    physics: Any = None,
) -> PhysicsBenchResult:
    """C MuJoCo through ``mujoco.rollout`` on ``threads`` cores (default: all), on the
    model of ``physics`` (default: the ``faithful`` preset)."""
    import mujoco
    from mujoco import rollout

    from mjx_async.envs import physics as physics_lib

    physics = physics_lib.physics_preset("faithful") if physics is None else physics
    g1 = physics_lib.load_robot(physics)
    model = g1.model
    substeps = round(g1.control_dt_s / g1.physics_dt_s)
    threads = threads or os.cpu_count() or 1
    datas = [mujoco.MjData(model) for _ in range(threads)]
    rng = np.random.default_rng(seed)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(model)
    d.qpos[:] = g1.default_qpos
    state0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, state0, spec)
    initial = np.tile(state0, (num_envs, 1))
    targets = g1.default_joint_pos_rad + _control_noise(
        rng, (num_envs, control_steps, g1.num_joints), target_noise_rad
    )
    control = np.repeat(targets, substeps, axis=1)  # hold each target for the substeps
    rollout.rollout(model, datas, initial[:1], control[:1, :substeps])  # warm-up
    start = time.perf_counter()
    rollout.rollout(model, datas, initial, control)
    seconds = time.perf_counter() - start
    env_steps = num_envs * control_steps
    return PhysicsBenchResult(
        backend=f"c-mujoco ({threads} threads)",
        num_envs=num_envs,
        substeps=substeps,
        physics_steps_per_s=env_steps * substeps / seconds,
        env_steps_per_s=env_steps / seconds,
        seconds=seconds,
    )


def format_results(results: Sequence[PhysicsBenchResult]) -> str:
    """A markdown table, each row with its ratio to the C MuJoCo row."""
    cpu = [r for r in results if r.backend.startswith("c-mujoco")]
    base = cpu[0].physics_steps_per_s if cpu else None
    lines = [
        "| backend | envs | substeps | physics steps/s | env steps/s | x C MuJoCo | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        ratio = f"{r.physics_steps_per_s / base:.2f}" if base else "-"
        lines.append(
            f"| {r.backend} | {r.num_envs} | {r.substeps} | {r.physics_steps_per_s:,.0f} | "
            f"{r.env_steps_per_s:,.0f} | {ratio} | {r.note} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[4096, 8192, 16384])
    parser.add_argument("--cpu-batch", type=int, default=256, help="C MuJoCo rollouts")
    parser.add_argument("--steps", type=int, default=20, help="control steps per jit call")
    parser.add_argument("--calls", type=int, default=5)
    args = parser.parse_args(argv)
    results = [bench_c_mujoco(args.cpu_batch, control_steps=args.steps)]
    for n in args.envs:
        results.append(bench_mjx(n, control_steps_per_call=args.steps, calls=args.calls))
        print(format_results(results), flush=True)
    print(format_results(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
