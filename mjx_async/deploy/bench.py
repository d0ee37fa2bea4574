"""``mjx-async bench deploy``: the runner's policy step and its 50 Hz loop jitter."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np


def bench_deploy(
    policy_path: str | os.PathLike[str], steps: int = 3000, realtime_seconds: float = 10.0
) -> dict[str, Any]:
    """Policy step (observation assembly + NumPy forward) p50 / p99 over ``steps`` calls,
    and the lateness of each tick of a real-time run (C MuJoCo robot, planner simulator on
    a built-in clip) of ``realtime_seconds``."""
    from mjx_async.deploy.observation import ObservationBuilder, PlanFeatures, proprioception
    from mjx_async.deploy.planner_sim import ClipReference, initial_state, make_plan
    from mjx_async.deploy.policy import load_checked_policy
    from mjx_async.deploy.robots import SimRobot, load_sim_robot_model
    from mjx_async.deploy.sim2sim import SimSettings, load_clip_spec, run_clip
    from mjx_async.planner_timing import UPDATE_RATE_HZ

    g1 = load_sim_robot_model("faithful")
    policy, spec = load_checked_policy(policy_path, g1.joint_names)
    clip = load_clip_spec("wave:0:8")
    ref = ClipReference(clip, g1)
    qpos, qvel = initial_state(ref, 0)
    robot = SimRobot(g1, policy.kp, policy.kd, qpos, qvel)
    state = robot.read_state()
    from mjx_async.deploy.kinematics import KeypointKinematics

    kp_b = KeypointKinematics(g1).keypoints_b(state.joint_pos_rad)
    feats = PlanFeatures.of(
        make_plan(ref, 0, kp_b, horizon=spec.horizon, tau_s=spec.tau_s, t_k_s=0.0)
    )
    b = ObservationBuilder(spec, len(g1.joint_names))
    b.reset(proprioception(state))
    times = np.empty(steps)
    for i in range(steps):
        c0 = time.perf_counter()
        prop = proprioception(state)
        obs = b.observe(prop, feats, i % 50)
        a = policy.forward(obs).action
        b.push(prop, a)
        times[i] = time.perf_counter() - c0
    warm = times[min(100, steps // 10) :]
    out: dict[str, Any] = {
        "policy": str(Path(policy_path)),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, numpy {np.__version__}",
        "policy_step_p50_ms": 1e3 * float(np.percentile(warm, 50)),
        "policy_step_p99_ms": 1e3 * float(np.percentile(warm, 99)),
        "policy_step_steps": int(warm.size),
    }
    if realtime_seconds > 0:
        st = SimSettings(update_rate_hz=UPDATE_RATE_HZ, realtime=True)
        run = run_clip(policy, spec, clip, st, max_seconds=realtime_seconds)
        late = np.asarray(run.result.records.loop_lateness_s[1:])
        out.update(
            {
                "loop_ticks": int(late.size),
                "loop_lateness_p50_ms": 1e3 * float(np.percentile(late, 50)),
                "loop_lateness_p99_ms": 1e3 * float(np.percentile(late, 99)),
                "loop_lateness_max_ms": 1e3 * float(late.max()),
                "loop_policy_step_p99_ms": 1e3
                * float(np.nanpercentile(run.result.records.policy_step_s, 99)),
                "loop_fell": bool(run.result.fell),
            }
        )
    return out


def format_bench(out: dict[str, Any]) -> str:
    lines = [
        f"policy: {out['policy']} ({out['machine']})",
        f"policy step (observation + NumPy forward): p50 {out['policy_step_p50_ms']:.3f} ms, "
        f"p99 {out['policy_step_p99_ms']:.3f} ms over {out['policy_step_steps']} steps",
    ]
    if "loop_ticks" in out:
        lines.append(
            f"50 Hz loop (real time, C MuJoCo robot): lateness p50 "
            f"{out['loop_lateness_p50_ms']:.3f} ms, p99 {out['loop_lateness_p99_ms']:.3f} ms, "
            f"max {out['loop_lateness_max_ms']:.3f} ms over {out['loop_ticks']} ticks"
        )
    return "\n".join(lines)
