"""The physics-configuration study: env and raw physics throughput of each variant.

One process measures, in priority order, until ``--deadline`` seconds have passed (the
rest is skipped and says so, so that a job with a wall-clock limit still leaves a
table):

1. C MuJoCo (``mujoco.rollout`` on all cores) on the ``faithful`` model: the CPU baseline.
2. For each ``--env-presets`` preset and each of its batch sizes: the raw MJX physics
   of that preset (same substeps, random PD targets) and each ``--names`` env on it
   (``bench.env``: vmapped ``env.step`` with random actions, auto-reset included), with
   the env / raw ratio of the same call.
3. For each variant of ``VARIANTS`` (contact set, solver / line-search iterations,
   timestep x substeps, Jacobian layout) at ``--variant-envs``: the raw MJX physics.

Every rollout of 2. and 3. is traced first and compiled up front, ``--compile-threads`` at
a time (XLA compiles without the GIL: nine G1 programs take about as long as the slowest
two instead of their sum), then they are timed one after the other, alone on the device.
Each result row is printed (markdown) as soon as it is measured, and the whole table is
written to ``--out`` if given. Fidelity figures come from ``bench.physics_fidelity``.

    python3 -P -m mjx_async.bench.physics_study --out study.md
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from mjx_async.envs.physics import PhysicsConfig, physics_preset
from mjx_async.envs.physics import substeps as physics_substeps


def _variant(contacts: str, it: int, ls: int, dt: float, **kw) -> tuple[str, PhysicsConfig]:
    cfg = PhysicsConfig(
        contacts=contacts, solver_iterations=it, ls_iterations=ls, timestep_s=dt, **kw
    )
    n = round(0.02 / dt)
    extra = "".join(f", {k}={v}" for k, v in kw.items())
    return f"{contacts}, {it}/{ls} it, {dt * 1000:g} ms x {n}{extra}", cfg


#: Raw-physics variants of the study (label, config), the shipped scene first.
VARIANTS: tuple[tuple[str, PhysicsConfig], ...] = (
    _variant("full", 5, 8, 0.004),
    _variant("full", 2, 4, 0.005),
    _variant("floor", 2, 4, 0.005),
    _variant("feet", 5, 8, 0.004),
    _variant("feet", 2, 4, 0.005),
    _variant("feet_hands_legs", 5, 8, 0.004),
    _variant("feet_hands_legs", 3, 6, 0.005),
    _variant("feet_hands_legs", 2, 4, 0.005),
    _variant("feet_hands_legs", 1, 4, 0.005),
    _variant("feet_hands_legs", 2, 4, 0.01),
    _variant("feet_hands_legs", 2, 4, 0.005, jacobian="dense"),
    # (MJX has no elliptic cone for condim-1 contacts, which the hand-leg pairs are)
    _variant("feet", 2, 4, 0.005, cone="elliptic"),
    _variant("feet_hands_legs", 2, 4, 0.004),
    _variant("feet_hands_legs", 5, 8, 0.005),
    _variant("full", 5, 8, 0.005),
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--env-presets",
        nargs="+",
        default=["fast=8192,32768", "faithful=8192"],
        help="PRESET=N,N,...: the presets whose envs are measured, and at which batch sizes",
    )
    parser.add_argument("--names", nargs="*", default=["async3pt"])
    parser.add_argument("--variant-envs", type=int, default=8192)
    parser.add_argument("--steps", type=int, default=20, help="control steps per jit call")
    parser.add_argument("--calls", type=int, default=3, help="timed calls")
    parser.add_argument("--cpu-batch", type=int, default=2048)
    parser.add_argument("--deadline", type=float, default=480.0, help="seconds")
    parser.add_argument("--skip-variants", action="store_true")
    parser.add_argument(
        "--compile-threads",
        type=int,
        default=8,
        help="rollouts compiled at once before timing (1: compile each just before it runs)",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)

    import jax

    from mjx_async.bench.env import bench_bank, prepare_env, time_env
    from mjx_async.bench.physics import (
        PreparedBench,
        bench_c_mujoco,
        compile_all,
        prepare_mjx,
        time_mjx,
    )

    t0 = time.perf_counter()
    rows = [
        "| what | physics | envs | env steps/s | physics steps/s | x raw MJX (same preset, "
        "envs) | x C MuJoCo | compile s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    skipped: list[str] = []

    def emit(row: str) -> None:
        rows.append(row)
        print(row, flush=True)
        if args.out is not None:
            args.out.write_text("\n".join([*rows, "", *skipped]) + "\n")

    def late(what: str) -> bool:
        if time.perf_counter() - t0 > args.deadline:
            skipped.append(f"- skipped (deadline {args.deadline:.0f} s): {what}")
            print(skipped[-1], flush=True)
            return True
        return False

    print(f"device: {jax.devices()[0].device_kind}, backend {jax.default_backend()}", flush=True)
    cpu = bench_c_mujoco(args.cpu_batch, control_steps=args.steps)
    emit(
        f"| C MuJoCo rollout, {cpu.backend} | faithful | {cpu.num_envs} | "
        f"{cpu.env_steps_per_s:,.0f} | {cpu.physics_steps_per_s:,.0f} | - | 1.00 | - |"
    )
    bank = bench_bank() if args.names else None
    # (kind, label, preset or None, envs, physics, env name or None), in priority order
    plan = []
    for item in args.env_presets:
        preset, _, sizes = item.partition("=")
        physics = physics_preset(preset)
        for n in [int(x) for x in sizes.split(",") if x] or [8192]:
            plan.append(("raw", preset, n, physics, None))
            plan += [("env", preset, n, physics, name) for name in args.names]
    if not args.skip_variants:
        plan += [("variant", lab, args.variant_envs, phys, None) for lab, phys in VARIANTS]

    def prepare(entry):
        kind, _, n, physics, name = entry
        if kind == "env":
            return prepare_env(name, bank, n, steps=args.steps, physics=physics)
        return prepare_mjx(n, control_steps_per_call=args.steps, physics=physics)

    # per row: None (not traced yet), a PreparedBench, or the exception that stopped it
    prepared: list = [None] * len(plan)
    if args.compile_threads > 1:
        t = time.perf_counter()
        for i, entry in enumerate(plan):
            if time.perf_counter() - t0 > args.deadline:
                break  # the rest is compiled (and reported skipped) below
            try:
                prepared[i] = prepare(entry)
            except Exception as e:
                prepared[i] = e
        ids = [i for i, p in enumerate(prepared) if isinstance(p, PreparedBench)]
        traced = [prepared[i] for i in ids]
        traced_s = time.perf_counter() - t
        errors = compile_all(traced, threads=args.compile_threads, keep_errors=True)
        for i, err in zip(ids, errors, strict=True):
            if err is not None:
                prepared[i] = err
        print(
            f"traced {len(traced)} rollouts in {traced_s:.0f} s, compiled them "
            f"{args.compile_threads} at a time in {time.perf_counter() - t - traced_s:.0f} s",
            flush=True,
        )
    raw = None
    for i, (kind, label, n, physics, name) in enumerate(plan):
        what = {"raw": f"{label} at {n} envs", "env": f"env {name} {label} at {n} envs"}.get(
            kind, f"variant {label}"
        )
        if late(what):
            prepared[i] = None
            continue
        p, prepared[i] = prepared[i], None  # its buffers are donated and freed as it runs
        try:
            p = prepare(plan[i]) if p is None else p
            if isinstance(p, Exception):
                raise p
            r = time_env(name, p, calls=args.calls) if kind == "env" else time_mjx(p, args.calls)
        except Exception as e:  # one row's failure (e.g. an unsupported option) is reported
            failed = f"{type(e).__name__}: {' '.join(str(e).split())[:160]}"
            emit(f"| {what}: FAILED ({failed}) | - | {n} | - | - | - | - | - |")
            raw = None if kind == "raw" else raw  # no ratio against another preset's raw
            continue
        if kind == "env":
            sub = physics_substeps(physics, 0.02)
            ratio = f"{r.env_steps_per_s / raw.env_steps_per_s:.2f}" if raw else "-"
            emit(
                f"| env {name}{'' if r.finite else ' (NON-FINITE)'} | {label} | {n} | "
                f"{r.env_steps_per_s:,.0f} | {r.env_steps_per_s * sub:,.0f} | {ratio} | "
                f"{r.env_steps_per_s / cpu.env_steps_per_s:.2f} | {r.compile_s:.0f} |"
            )
            continue
        compile_s = p.compile_s
        raw = r if kind == "raw" else None
        emit(
            f"| raw MJX physics | {label} | {n} | {r.env_steps_per_s:,.0f} | "
            f"{r.physics_steps_per_s:,.0f} | {'1.00' if kind == 'raw' else '-'} | "
            f"{r.env_steps_per_s / cpu.env_steps_per_s:.2f} | {compile_s:.0f} |"
        )
    print("\n".join([*rows, "", *skipped]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
