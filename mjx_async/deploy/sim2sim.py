"""Sim-to-sim through the runner: the committed student in C MuJoCo, plans from the
planner simulator, scored with the paper's metrics (``mjx_async.eval.metrics``).

Each clip runs as the MJX evaluation runs it (``eval.rollout``): the robot starts on the
reference at frame 0 (``planner_sim.initial_state``), the planner's first plan is there at
once (``PlannerSimulator(prime=True)``, as at an env reset), the run lasts ``length - 1``
control steps or until the pelvis is below 0.35 m; step ``t``'s metrics are those of the
state after control step ``t + 1`` against the plan its action was chosen against.
``compare_mjx`` evaluates the same clips in the MJX env (JAX; a lab comparison, not part
of the runner) for the report.

At a pace ``s`` (``SimSettings.pace``) the planner simulator plays the clip at ``s``
clip seconds per robot second, its plans carry ``s`` as their index rate (the runner's
time index progresses at ``s``), and a run lasts ``ceil((length - 1) / s)`` control steps
(the clip played to its end), as ``EvalSettings(pace=s)`` runs the MJX evaluation.

Clips: a path to a motion file (any format ``motion.io.load_motion`` reads; resampled to
50 Hz), or a built-in procedural clip ``KIND:SEED:DURATION_S`` (generated once, in a child
process, into ``cache_dir``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.deploy.log import DeployLog
from mjx_async.deploy.messages import check_pace
from mjx_async.deploy.planner_sim import ClipReference, initial_state
from mjx_async.deploy.policy import PolicySpec, load_checked_policy
from mjx_async.deploy.robots import SimRobot, load_sim_robot_model
from mjx_async.deploy.runner import Runner, RunnerConfig, RunResult
from mjx_async.deploy.safety import SafetyConfig
from mjx_async.deploy.sources import PlannerSimulator
from mjx_async.errors import DeployError
from mjx_async.motion.clip import MotionClip
from mjx_async.numpy_policy import NumpyPolicy
from mjx_async.planner_timing import UPDATE_RATE_HZ

#: The built-in clips of ``deploy sim2sim --suite builtin``.
BUILTIN_SUITE: tuple[str, ...] = (
    "wave:0:8",
    "reach:1:8",
    "hands_up:2:8",
    "squat:3:8",
    "walk_straight:4:8",
)
DEFAULT_CACHE = Path("runs") / "deploy" / "clips"


def load_clip_spec(spec: str, cache_dir: str | os.PathLike[str] = DEFAULT_CACHE) -> MotionClip:
    """The clip of ``spec`` (a motion file, or ``KIND:SEED:DURATION_S``) at 50 Hz."""
    from mjx_async.motion.clip import load_clip

    path = Path(spec)
    if path.exists():
        from mjx_async.motion.io import load_motion
        from mjx_async.motion.resample import resample

        clip = load_motion(path)
        return clip if abs(clip.fps - 50.0) < 1e-6 else resample(clip, 50.0)
    parts = spec.split(":")
    if len(parts) != 3:
        raise DeployError(
            f"clip {spec!r}: neither an existing motion file nor KIND:SEED:DURATION_S "
            "(e.g. wave:0:8)"
        )
    kind, seed, dur = parts
    try:
        seed_i, dur_f = int(seed), float(dur)
    except ValueError as e:
        raise DeployError(f"clip {spec!r}: SEED must be an integer, DURATION_S a number") from e
    out = Path(cache_dir) / f"{kind}_{seed_i:03d}_{dur_f:g}s.npz"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "mjx_async.deploy.make_clip", kind, str(seed_i), str(dur_f)]
        done = subprocess.run([*cmd, str(out)], capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["?"]
            raise DeployError(f"clip {spec!r}: the procedural generator failed: {tail[0]}")
    return load_clip(out)


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Planner and physics of a sim-to-sim run.

    Attributes:
      update_rate_hz / latency_s / jitter_s / drop_prob / frame: ``PlannerSimulator``.
      physics: C MuJoCo preset of the robot (``faithful`` / ``fast``).
      realtime: pace by the wall clock.
      seed: the planner's random stream.
      pace: the reference's pace (clip seconds per robot second, in [0.25, 2]; see the
        module docstring). A policy follows it only if it was trained with one.
    """

    update_rate_hz: float = UPDATE_RATE_HZ
    latency_s: float = 0.0
    jitter_s: float = 0.0
    drop_prob: float = 0.0
    frame: str = "arrival"
    physics: str = "faithful"
    realtime: bool = False
    seed: int = 0
    pace: float = 1.0

    def __post_init__(self) -> None:
        check_pace(self.pace, "SimSettings.pace")


def run_steps(num_frames: int, pace: float = 1.0) -> int:
    """Control steps of a run over a clip of ``num_frames`` frames at ``pace``:
    ``ceil((num_frames - 1) / pace)`` (``eval.rollout``'s rule; ``num_frames - 1`` at 1)."""
    frames = num_frames - 1
    return frames if pace == 1.0 else math.ceil(frames / pace - 1e-6)


@dataclasses.dataclass
class ClipRun:
    name: str
    result: RunResult
    seconds: float
    #: [T, nq] the robot's qpos at every control step (``run_clip(record_qpos=True)``).
    qpos: np.ndarray | None = None
    #: per control step, the cached plan's waypoint positions in the world ``[P, 3]``.
    plan_points_w: list[np.ndarray] | None = None


def run_clip(
    policy: NumpyPolicy,
    spec: PolicySpec,
    clip: MotionClip,
    settings: SimSettings,
    *,
    log_path: str | os.PathLike[str] | None = None,
    max_seconds: float | None = None,
    record_qpos: bool = False,
    on_step: Any = None,
) -> ClipRun:
    """One clip through the runner (see the module docstring); ``record_qpos`` keeps the
    robot's qpos and the cached plan's world waypoints of every control step
    (``ClipRun.qpos``, ``ClipRun.plan_points_w``, to render the run); ``on_step`` is the
    runner's per-step hook (``Runner``; a viewer's sync)."""
    g1 = load_sim_robot_model(settings.physics)
    ref = ClipReference(clip, g1)
    qpos, qvel = initial_state(ref, 0)
    robot = SimRobot(g1, policy.kp, policy.kd, qpos, qvel, record_qpos=record_qpos)
    points: list[np.ndarray] | None = [] if record_qpos else None
    source = PlannerSimulator(
        ref,
        g1,
        horizon=spec.horizon,
        tau_s=spec.tau_s,
        update_rate_hz=settings.update_rate_hz,
        control_dt_s=spec.control_dt_s,
        jitter_s=settings.jitter_s,
        drop_prob=settings.drop_prob,
        latency_s=settings.latency_s,
        frame=settings.frame,
        seed=settings.seed,
        pace=settings.pace,
    )
    duration = run_steps(ref.num_frames, settings.pace) * spec.control_dt_s
    if max_seconds is not None:
        duration = min(duration, max_seconds)
    cfg = RunnerConfig(
        realtime=settings.realtime,
        duration_s=duration,
        safety=SafetyConfig(ramp_s=0.0, plan_timeout_s=max(3.0, 2.5 / settings.update_rate_hz)),
    )
    log = DeployLog(log_path, g1.joint_names) if log_path is not None else None
    runner = Runner(
        policy,
        spec,
        robot,
        source,
        cfg,
        g1.joint_range_rad,
        g1.torque_limit_nm,
        log=log,
        reference=ref,
        clip_pace=settings.pace,
        keypoints_w=robot.keypoints_w,
        on_step=_chain(points.append if points is not None else None, on_step),
    )
    t0 = time.perf_counter()
    result = runner.run()
    seconds = time.perf_counter() - t0
    qpos_log = np.asarray(robot.qpos_log) if robot.qpos_log else None
    return ClipRun(clip.name, result, seconds, qpos_log, points)


def _chain(record: Any, hook: Any) -> Any:
    """One ``on_step`` hook from a plan-point recorder (``list.append``) and a user hook."""
    if record is None and hook is None:
        return None

    def on_step(runner: Any, t: float) -> None:
        if record is not None:
            record(runner.plan_points_w())
        if hook is not None:
            hook(runner, t)

    return on_step


def rollout_batch(runs: Sequence[ClipRun], joint_range_rad: np.ndarray) -> Any:
    """The ``eval.metrics.RolloutBatch`` of runs (step 0, the start state, left out)."""
    from mjx_async.eval.metrics import RolloutBatch

    recs = [r.result.records for r in runs]
    T = max(len(r.time_s) - 1 for r in recs)
    n = len(recs)
    J = joint_range_rad.shape[0]
    out: dict[str, np.ndarray] = {
        "fallen": np.zeros((n, T), bool),
        "steps_since_update": np.zeros((n, T), np.int64),
        "valid": np.zeros((n, T), bool),
        "joint_pos_rad": np.zeros((n, T, J)),
    }
    errs = ("planning_pos_err_m", "planning_rot_err_rad", "local_pos_err_m", "local_rot_err_rad")
    for k in errs:
        out[k] = np.zeros((n, T))
    for i, r in enumerate(recs):
        m = len(r.time_s) - 1
        out["valid"][i, :m] = True
        out["fallen"][i, :m] = r.fallen[1:]
        out["steps_since_update"][i, :m] = r.steps_since_update[1:]
        out["joint_pos_rad"][i, :m] = np.stack(r.joint_pos_rad[1:])
        for k in errs:
            out[k][i, :m] = np.nan_to_num(np.asarray(getattr(r, k)[1:], np.float64), nan=0.0)
    return RolloutBatch(joint_range_rad=joint_range_rad, clip_idx=np.arange(n), **out)


def score(runs: Sequence[ClipRun], joint_range_rad: np.ndarray) -> tuple[dict, list[dict]]:
    """``(aggregate, per_clip rows)`` of runs with ``eval.metrics``."""
    from mjx_async.eval import metrics as mt

    per = mt.evaluate_rollouts(rollout_batch(runs, joint_range_rad))
    return mt.aggregate(per), mt.per_clip_table(per, [r.name for r in runs])


def compare_mjx(
    policy_path: str | os.PathLike[str],
    clips: Sequence[MotionClip],
    settings: SimSettings,
    simulator: str = "mjx",
    max_seconds: float | None = None,
) -> tuple[dict, list[dict]]:
    """The MJX evaluation (``eval.rollout``) of the same clips, rate, latency and pace: JAX.

    ``simulator``: ``mjx`` (the ``fast`` preset the student was trained in) or ``c_mujoco``
    (the env's JAX logic over C MuJoCo of ``settings.physics``). A pace other than 1 runs
    in an env with one (``EnvConfig.pace``) at ``EvalSettings(pace=settings.pace)``.
    """
    from mjx_async.envs.config import PaceConfig, PlannerConfig, student_config
    from mjx_async.envs.physics import physics_preset
    from mjx_async.envs.registry import make_env
    from mjx_async.eval import metrics as mt
    from mjx_async.eval.policies import npz_policy
    from mjx_async.eval.rollout import EvalSettings, evaluate
    from mjx_async.motion.bank import MotionBank

    lat = round(settings.latency_s / 0.02)
    cfg = student_config()
    physics = cfg.physics
    if simulator == "c_mujoco":
        physics = dataclasses.replace(physics_preset(settings.physics), simulator="c_mujoco")
    cfg = dataclasses.replace(
        cfg,
        physics=physics,
        planner=PlannerConfig(update_rate_hz=settings.update_rate_hz, latency_steps=lat),
    )
    pace = None
    if settings.pace != 1.0:
        pace = settings.pace
        cfg = dataclasses.replace(cfg, pace=PaceConfig(low=pace, high=pace))
    env = make_env("async3pt", MotionBank.from_clips(list(clips)), cfg)
    steps = None if max_seconds is None else round(max_seconds / 0.02)
    es = EvalSettings(num_envs=len(clips), max_steps=steps, pace=pace)
    rec = evaluate(env, npz_policy(policy_path), es)
    per = mt.evaluate_rollouts(rec.rollout_batch())
    return mt.aggregate(per), mt.per_clip_table(per, [c.name for c in clips])


REPORT_FIELDS = ("success_rate", "pos_1s_cm", "rot_1s_deg", "pos_loc_cm", "rot_loc_deg")


def sim2sim_report(
    policy_path: str | os.PathLike[str],
    clip_specs: Sequence[str],
    rates_hz: Sequence[float],
    latencies_ms: Sequence[float],
    out_dir: str | os.PathLike[str],
    *,
    physics: str = "faithful",
    mjx: Sequence[str] = (),
    max_seconds: float | None = None,
    cache_dir: str | os.PathLike[str] = DEFAULT_CACHE,
    progress: Any = print,
    pace: float = 1.0,
) -> dict[str, Any]:
    """Runner vs MJX evaluation over clips, rates and latencies at one ``pace`` (both
    sides: ``SimSettings.pace``, ``compare_mjx``): ``out/results.json`` and
    ``out/report.md``; returns the results."""
    check_pace(pace, "sim2sim_report(pace=...)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clips = [load_clip_spec(s, cache_dir) for s in clip_specs]
    g1 = load_sim_robot_model(physics)
    policy, spec = load_checked_policy(policy_path, g1.joint_names)
    rows: list[dict[str, Any]] = []
    for rate in rates_hz:
        for lat in latencies_ms:
            st = SimSettings(
                update_rate_hz=rate, latency_s=lat / 1000.0, physics=physics, pace=pace
            )
            runs = [run_clip(policy, spec, c, st, max_seconds=max_seconds) for c in clips]
            agg, per_clip = score(runs, g1.joint_range_rad)
            method = f"runner (C MuJoCo {physics})"
            row = {"update_rate_hz": rate, "latency_ms": lat, "method": method}
            row.update({"aggregate": agg, "per_clip": per_clip})
            row["seconds"] = sum(r.seconds for r in runs)
            rows.append(row)
            progress(_line(row))
            for sim in mjx:
                agg, per_clip = compare_mjx(policy_path, clips, st, sim, max_seconds)
                label = "MJX eval (fast preset)" if sim == "mjx" else f"eval, C MuJoCo {physics}"
                row = {"update_rate_hz": rate, "latency_ms": lat, "method": label}
                row.update({"aggregate": agg, "per_clip": per_clip})
                rows.append(row)
                progress(_line(row))
    results = {
        "policy": str(policy_path),
        "clips": list(clip_specs),
        "physics": physics,
        "max_seconds": max_seconds,
        "pace": pace,
        "rows": rows,
    }
    (out / "results.json").write_text(json.dumps(results, indent=1, default=float))
    (out / "report.md").write_text(_markdown(results))
    return results


def _fmt(x: float, pct: bool = False) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    return f"{100 * x:.1f}" if pct else f"{x:.2f}"


def _line(row: dict[str, Any]) -> str:
    a = row["aggregate"]
    return (
        f"{row['update_rate_hz']:g} Hz, {row['latency_ms']:g} ms, {row['method']}: success "
        f"{_fmt(a['success_rate'], True)} %, Pos_1s {_fmt(a['pos_1s_cm'])} cm, Rot_1s "
        f"{_fmt(a['rot_1s_deg'])} deg"
    )


def _markdown(res: dict[str, Any]) -> str:
    lines = [
        "# Sim-to-sim through the robot-side runner",
        "",
        f"Policy `{res['policy']}`; clips {', '.join(f'`{c}`' for c in res['clips'])}; robot "
        f"physics C MuJoCo `{res['physics']}`"
        + (f"; pace {res['pace']:g}" if res.get("pace", 1.0) != 1.0 else "")
        + (f"; first {res['max_seconds']:g} s of each clip" if res["max_seconds"] else "")
        + ".",
        "",
        "| Rate (Hz) | Latency (ms) | Method | Succ. (%) | Pos_1s (cm) | Rot_1s (deg) | "
        "Pos_loc (cm) | Rot_loc (deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        a = r["aggregate"]
        lines.append(
            f"| {r['update_rate_hz']:g} | {r['latency_ms']:g} | {r['method']} | "
            f"{_fmt(a['success_rate'], True)} | {_fmt(a['pos_1s_cm'])} | {_fmt(a['rot_1s_deg'])} | "
            f"{_fmt(a['pos_loc_cm'])} | {_fmt(a['rot_loc_deg'])} |"
        )
    lines += ["", "## Per clip", ""]
    lines.append("| Rate | Latency | Method | Clip | Success | Pos_1s (cm) | Rot_1s (deg) |")
    lines.append("|---|---|---|---|---|---|---|")
    for r in res["rows"]:
        for c in r["per_clip"]:
            lines.append(
                f"| {r['update_rate_hz']:g} | {r['latency_ms']:g} | {r['method']} | {c['clip']} | "
                f"{int(c['num_success'])}/{int(c['num_rollouts'])} | {_fmt(c['pos_1s_cm'])} | "
                f"{_fmt(c['rot_1s_deg'])} |"
            )
    return "\n".join(lines) + "\n"
