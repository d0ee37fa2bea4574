"""``mjx-async bench mpc``: how long one plan takes, and batch throughput.

Three measurements, all on synthetic data (no files needed, ``mpc.synthetic``):

1. ``single``: median wall time to complete one independent 20-waypoint plan in this
   process (one core), over ``num_plans`` reachable synthetic plans after a warm-up;
   also without the self-collision limit, to show its cost;
2. ``receding``: the same along a synthetic clip planned at 10 Hz, with the receding-
   horizon warm start on and off (the QPs are strictly convex, so the answers agree; only
   the solver's work differs);
3. ``batch``: plans per second of ``batches.complete_jobs`` over ``num_clips`` synthetic
   clips at 10 Hz on all cores (spawned processes, start-up included), and on one worker.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mjx_async.mpc.batches import BatchSettings, complete_jobs
from mjx_async.mpc.completion import PlanCompleter
from mjx_async.mpc.config import MpcConfig
from mjx_async.mpc.synthetic import synthetic_clip_job, synthetic_plan


def _time_plans(completer: PlanCompleter, plans, warmup: int = 5) -> np.ndarray:
    for sp in plans[:warmup]:
        completer.complete(sp.plan_bk, sp.q_up[0], tau_s=sp.tau_s)
    times = []
    for sp in plans:
        start = time.perf_counter()
        completer.complete(sp.plan_bk, sp.q_up[0], tau_s=sp.tau_s)
        times.append(time.perf_counter() - start)
    return np.asarray(times)


def bench_single(num_plans: int = 200, seed: int = 0, config: MpcConfig | None = None) -> dict:
    """Median / p90 ms per plan on one core, with and without the collision limit."""
    config = MpcConfig() if config is None else config
    completer = PlanCompleter(config)
    rng = np.random.default_rng(seed)
    plans = [synthetic_plan(completer, rng) for _ in range(num_plans)]
    times = _time_plans(completer, plans)
    no_col = _time_plans(PlanCompleter(dataclasses.replace(config, self_collision=False)), plans)
    qps = (plans[0].plan_bk.shape[0] - 1) * config.substeps
    return {
        "plans": num_plans,
        "horizon": int(plans[0].plan_bk.shape[0]),
        "qp_per_plan": qps,
        "median_ms": 1e3 * float(np.median(times)),
        "p90_ms": 1e3 * float(np.percentile(times, 90)),
        "per_qp_ms": 1e3 * float(np.median(times)) / qps,
        "median_ms_no_collision": 1e3 * float(np.median(no_col)),
    }


def bench_receding(
    duration_s: float = 20.0, update_rate_hz: float = 10.0, config: MpcConfig | None = None
) -> dict:
    """Median ms per plan along one synthetic clip, warm start on / off."""
    from mjx_async.mpc.batches import complete_clip

    config = MpcConfig() if config is None else config
    job = synthetic_clip_job(0, duration_s, Path("unused.npz"))
    out = {}
    for warm in (True, False):
        settings = BatchSettings(dataclasses.replace(config, warm_start=warm), update_rate_hz)
        complete_clip(job, settings)  # warm-up (process-level caches)
        arrays = complete_clip(job, settings)
        key = "warm" if warm else "cold"
        out[f"median_ms_{key}"] = 1e3 * float(np.median(arrays["solve_time_s"]))
        out[f"base_{key}"] = arrays["base_pose_bk"]
    out["max_base_difference_m"] = float(
        np.max(np.abs(out.pop("base_warm")[..., :3] - out.pop("base_cold")[..., :3]))
    )
    out["plans"] = int(arrays["plan_time_s"].shape[0])
    return out


def bench_batch(
    num_clips: int = 8,
    duration_s: float = 20.0,
    update_rate_hz: float = 10.0,
    workers: int | None = None,
    config: MpcConfig | None = None,
) -> dict:
    """Plans per second over synthetic clips, on ``workers`` processes and on one."""
    config = MpcConfig() if config is None else config
    workers = (os.cpu_count() or 1) if workers is None else workers
    settings = BatchSettings(config, update_rate_hz)
    out: dict = {"clips": num_clips, "workers": workers}
    for label, n in (("all_cores", workers), ("one_worker", 1)):
        with tempfile.TemporaryDirectory() as tmp:
            jobs = [
                synthetic_clip_job(s, duration_s, Path(tmp) / f"synthetic_{s:03d}.npz")
                for s in range(num_clips)
            ]
            start = time.perf_counter()
            summaries = complete_jobs(jobs, settings, workers=n, progress=False)
            wall = time.perf_counter() - start
        plans = sum(int(s["plans"]) for s in summaries)
        out["plans"] = plans
        out[f"plans_per_s_{label}"] = plans / wall
        out[f"wall_s_{label}"] = wall
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``'s ``model name``), else the platform's."""
    import platform

    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _load_average() -> str:
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:
        return "unknown"


def run_bench(
    num_plans: int = 200,
    num_clips: int = 8,
    clip_seconds: float = 20.0,
    workers: int | None = None,
    seed: int = 0,
) -> str:
    """All three measurements as a short report."""
    import platform

    single = bench_single(num_plans, seed)
    receding = bench_receding(clip_seconds)
    batch = bench_batch(num_clips, clip_seconds, workers=workers)
    lines = [
        f"machine: {cpu_model()}, {os.cpu_count()} cores, load average "
        f"{_load_average()}, python {platform.python_version()}",
        f"single plan (H={single['horizon']}, {single['qp_per_plan']} QPs, one core, "
        f"{single['plans']} synthetic plans): median {single['median_ms']:.2f} ms, "
        f"p90 {single['p90_ms']:.2f} ms ({single['per_qp_ms']:.3f} ms per QP); "
        f"without self-collision {single['median_ms_no_collision']:.2f} ms "
        f"[target <= 20 ms: {'met' if single['median_ms'] <= 20.0 else 'MISSED'}]",
        f"receding horizon at 10 Hz ({receding['plans']} plans): warm start "
        f"{receding['median_ms_warm']:.2f} ms, cold {receding['median_ms_cold']:.2f} ms, "
        f"max base difference {receding['max_base_difference_m']:.2e} m",
        f"batch ({batch['clips']} clips x {clip_seconds:g} s at 10 Hz = {batch['plans']} plans): "
        f"{batch['plans_per_s_all_cores']:.1f} plans/s on {batch['workers']} workers "
        f"({batch['wall_s_all_cores']:.1f} s), {batch['plans_per_s_one_worker']:.1f} plans/s "
        f"on 1 ({batch['wall_s_one_worker']:.1f} s)",
    ]
    return "\n".join(lines)
