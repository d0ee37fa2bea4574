"""Data-parallel scaling of the student distillation iteration over 1, 2, 4, 8 devices.

::

    python3 -P -m mjx_async.bench.scaling --devices 1 2 4 8            # paper student preset
    python3 -P -m mjx_async.bench.scaling --devices 1 2 4 8 --weak     # num_envs x devices
    mjx-async bench scaling --devices 1 2 4 8                          # the same

For each device count ``N`` (one process; the first ``N`` local devices, ``train.sharding``)
this builds the ``student`` task's ``paper`` preset (``presets.preset("student",
"paper")``: 8,192 envs x 24 steps, 5 epochs x 4 minibatches) with a random teacher of the
paper teacher's widths (the weights do not change the work), on the ``async3pt`` env (or
the toy ``HistoryPointMass``, ``--env toy``, to check the plumbing on a CPU), and measures
with ``time.perf_counter``:

* ``first_s``: the first call of ``distill.make_distill_iteration(cfg, env, teacher, mesh)``
  on a fresh state: the compile plus one iteration;
* one more warm-up call (not timed);
* ``iteration_s``: ``iterations`` calls dispatched back to back, blocked once at the end,
  divided by ``iterations``; ``env_steps_per_s = num_envs * num_steps / iteration_s``;
* ``speedup``: ``env_steps_per_s`` over the first row's; ``efficiency = speedup * N0 / N``
  (``N0``: the first row's device count). Strong scaling (default) keeps the preset's
  total batch, so one iteration is the same computation on every row (same results up to
  float reduction order); ``--weak`` multiplies ``num_envs`` by ``N / N0`` (a bigger
  batch, different training).

The table is markdown (for BENCHMARKS.md); ``--json PATH`` also writes the rows. NVLink
multicast stays off (``distributed.nvlink_multicast_off``, set before the GPUs start).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import time
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from mjx_async.errors import ConfigError

#: Envs the scaling benchmark accepts: the MJX student env and the toy history point mass.
SCALING_ENVS: tuple[str, ...] = ("async3pt", "toy")


@dataclasses.dataclass(frozen=True)
class ScalingRow:
    """One device count's measurement (seconds are wall time)."""

    env: str
    devices: int
    num_envs: int
    num_steps: int
    iterations: int
    first_s: float
    iteration_s: float
    env_steps_per_s: float
    speedup: float
    efficiency: float
    finite: bool


def scaling_config(
    num_envs: int | None = None,
    num_steps: int | None = None,
    num_epochs: int | None = None,
    num_minibatches: int | None = None,
    quick: bool = False,
) -> Any:
    """The ``student`` task's ``paper`` (or ``quick``) ``DistillConfig``, resized by any
    size given."""
    from mjx_async.train import presets

    cfg = presets.preset("student", "quick" if quick else "paper")
    given = {
        "num_envs": num_envs,
        "num_steps": num_steps,
        "num_epochs": num_epochs,
        "num_minibatches": num_minibatches,
    }
    changes = {k: v for k, v in given.items() if v is not None}
    return dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, **changes))


def make_scaling_env(env_name: str, teacher_hidden: tuple[int, ...]) -> tuple[Any, Any]:
    """``(env, random teacher)`` of ``env_name`` (one of ``SCALING_ENVS``)."""
    from mjx_async.train import distill

    if env_name not in SCALING_ENVS:
        raise ConfigError(f"bench scaling: unknown env {env_name!r}; choose from {SCALING_ENVS}")
    if env_name == "toy":
        from mjx_async.train.toy import HistoryPointMass

        env: Any = HistoryPointMass()
    else:
        from mjx_async.bench.env import bench_bank
        from mjx_async.envs.registry import make_env

        env = make_env(env_name, bench_bank())
    teacher = distill.random_teacher(
        jax.random.PRNGKey(1), env.teacher_observation_size, env.action_size, teacher_hidden
    )
    return env, teacher


def _finite(tree: Any) -> bool:
    return all(
        bool(np.all(np.isfinite(np.asarray(x))))
        for x in jax.tree_util.tree_leaves(jax.device_get(tree))
        if np.issubdtype(np.asarray(x).dtype, np.inexact)
    )


def time_devices(cfg: Any, env: Any, teacher: Any, devices: int, iterations: int) -> dict:
    """Time the distillation iteration of ``cfg`` on the first ``devices`` devices
    (module docstring); returns the raw numbers of one row."""
    from mjx_async.train import distill, sharding

    mesh = sharding.mesh_for(devices)
    sharding.check_env_batch(cfg.ppo.num_envs, mesh, "ppo.num_envs")
    init_fn = functools.partial(distill.init, cfg, env, teacher)
    if mesh is None:
        state = jax.jit(init_fn)(jax.random.PRNGKey(0))
    else:
        like = jax.eval_shape(init_fn, jax.random.PRNGKey(0))
        shardings = sharding.state_shardings(mesh, like)
        state = jax.jit(init_fn, out_shardings=shardings)(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    iteration = distill.make_distill_iteration(cfg, env, teacher, mesh)
    start = time.perf_counter()
    state, metrics = iteration(state)
    jax.block_until_ready((state, metrics))
    first_s = time.perf_counter() - start
    state, metrics = iteration(state)  # warm-up
    jax.block_until_ready((state, metrics))
    outs = []
    start = time.perf_counter()
    for _ in range(iterations):
        state, metrics = iteration(state)
        outs.append(metrics)
    jax.block_until_ready((state, outs))
    elapsed = time.perf_counter() - start
    iteration_s = elapsed / iterations
    return {
        "first_s": first_s,
        "iteration_s": iteration_s,
        "env_steps_per_s": cfg.ppo.batch_size / iteration_s,
        "finite": _finite((outs, state.params)),
    }


def run_scaling(
    env_name: str,
    device_counts: Sequence[int],
    *,
    iterations: int = 5,
    weak: bool = False,
    num_envs: int | None = None,
    num_steps: int | None = None,
    num_epochs: int | None = None,
    num_minibatches: int | None = None,
    quick: bool = False,
) -> list[ScalingRow]:
    """One ``ScalingRow`` per device count (module docstring)."""
    from mjx_async.train import presets

    counts = list(device_counts)
    if not counts or any(not isinstance(n, int) or n < 1 for n in counts):
        raise ConfigError(f"bench scaling: device counts must be integers >= 1, got {counts}")
    if not isinstance(iterations, int) or iterations < 1:
        raise ConfigError(f"bench scaling: iterations must be >= 1, got {iterations!r}")
    available = len(jax.local_devices())
    if max(counts) > available:
        raise ConfigError(
            f"bench scaling: {max(counts)} devices asked for, this process has {available} "
            f"{jax.local_devices()[0].platform} device(s)"
        )
    base = scaling_config(num_envs, num_steps, num_epochs, num_minibatches, quick)
    teacher_cfg = presets.preset("teacher", "quick" if quick else "paper")
    env, teacher = make_scaling_env(env_name, teacher_cfg.policy_hidden)
    rows: list[ScalingRow] = []
    for n in counts:
        cfg = base
        if weak:
            if (base.ppo.num_envs * n) % counts[0]:
                raise ConfigError(
                    f"bench scaling --weak: num_envs {base.ppo.num_envs} x {n} / {counts[0]} "
                    "is not an integer"
                )
            envs_n = base.ppo.num_envs * n // counts[0]
            cfg = dataclasses.replace(base, ppo=dataclasses.replace(base.ppo, num_envs=envs_n))
        raw = time_devices(cfg, env, teacher, n, iterations)
        ref = rows[0].env_steps_per_s if rows else raw["env_steps_per_s"]
        speedup = raw["env_steps_per_s"] / ref
        rows.append(
            ScalingRow(
                env=env_name,
                devices=n,
                num_envs=cfg.ppo.num_envs,
                num_steps=cfg.ppo.num_steps,
                iterations=iterations,
                first_s=raw["first_s"],
                iteration_s=raw["iteration_s"],
                env_steps_per_s=raw["env_steps_per_s"],
                speedup=speedup,
                efficiency=speedup * counts[0] / n,
                finite=raw["finite"],
            )
        )
    return rows


def format_table(rows: Sequence[ScalingRow], device: str | None = None) -> str:
    """A markdown table of ``rows`` with a one-line header naming the device kind."""
    if device is None:
        device = jax.local_devices()[0].device_kind
    head = (
        f"student distillation iteration, env {rows[0].env}, {rows[0].num_steps} steps "
        f"per iteration, {rows[0].iterations} timed iterations, device: {device}\n\n"
        "| devices | num_envs | first call s | s / iteration | env steps/s | speedup "
        "| efficiency | finite |\n"
        "|---:|---:|---:|---:|---:|---:|---:|:---:|"
    )

    def num(v: float, spec: str) -> str:
        return "n/a" if math.isnan(v) else format(v, spec)

    lines = [
        f"| {r.devices} | {r.num_envs} | {num(r.first_s, '.1f')} | {num(r.iteration_s, '.4f')} "
        f"| {num(r.env_steps_per_s, ',.0f')} | {num(r.speedup, '.2f')} "
        f"| {num(r.efficiency, '.2f')} | {'yes' if r.finite else 'NO'} |"
        for r in rows
    ]
    return "\n".join([head, *lines])


def run_from_args(args: argparse.Namespace) -> int:
    """Run the benchmark for the parsed options of ``mjx-async bench scaling``; print the
    table. Returns 0, or 1 when a row had a non-finite metric or parameter."""
    from mjx_async.train import distributed

    distributed.nvlink_multicast_off()
    rows = run_scaling(
        args.env,
        args.devices,
        iterations=args.iterations,
        weak=args.weak,
        num_envs=args.envs,
        num_steps=args.steps,
        num_epochs=args.epochs,
        num_minibatches=args.minibatches,
        quick=args.quick,
    )
    print(format_table(rows), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([dataclasses.asdict(r) for r in rows], indent=1))
    return 0 if all(r.finite for r in rows) else 1


def main(argv: Sequence[str] | None = None) -> int:
    """``python3 -P -m mjx_async.bench.scaling [options]``: the options of ``mjx-async
    bench scaling`` (see its ``--help``)."""
    import sys

    from mjx_async.cli import main as cli_main

    args = list(sys.argv[1:] if argv is None else argv)
    return cli_main(["bench", "scaling", *args])


if __name__ == "__main__":
    raise SystemExit(main())
