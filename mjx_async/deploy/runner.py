"""The 50 Hz robot-side loop: plan cache, history, time index, policy, safety, log.

Each control step ``j`` at ``t = j dt`` (``Runner.step``):

1. the robot interface steps to ``t`` (a simulated robot) and is read; a reading that is
   not newer than the last one or not finite counts as stale;
2. plan sources get the state (``on_state``); with a ``SimClock`` the runner waits for
   their threads (``settle``);
3. metrics of the step against the cached plan (simulation: world poses known) - before
   new plans are applied, as the env evaluates the plan the action was chosen against;
4. every plan delivered since the last step is checked (``messages.check_plan``): a
   rejected one is logged with its reason, the cache keeps the last good plan. The newest
   accepted plan becomes the cache; ``b_{t_k}`` is the robot's base pose at the plan's
   ``frame_time_s`` (looked up in the runner's own state history);
5. mode: ``ramp`` (start-up, current pose -> default pose), ``wait`` (default pose until
   the first plan), ``policy``, ``hold`` (no plan for ``plan_timeout_s``: ramp from the
   last target to the default pose; state stale: keep the last target), ``stop``;
6. in ``policy`` mode the observation (``ObservationBuilder``: ``n_t = round((t - t_k) /
   dt)``, the time index ``floor(r n_t dt / tau)`` at the index rate ``r``: the cached
   plan's ``index_rate``, its planner's pace, unless ``RunnerConfig.pace`` overrides it)
   goes through ``NumpyPolicy``; the clipped action gives the targets
   ``default + action_scale * action`` and enters the history;
7. targets are clamped (``safety.clamp_targets``) and sent with the export's kp / kd.

``Runner.run`` loops until ``duration_s``, a fall (simulation, ``stop_on_fall``) or Ctrl-C,
then sends a last ``stop`` command (hold the current pose) and closes everything.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from typing import Any

import numpy as np

from mjx_async import geometry_np as gnp
from mjx_async.deploy import geometry as dg
from mjx_async.deploy.clock import Clock, RealClock, SimClock
from mjx_async.deploy.log import ERROR, INFO, WARNING, DeployLog
from mjx_async.deploy.messages import (
    JointCommand,
    Plan,
    RobotState,
    check_pace,
    check_plan,
    plan_to_json,
)
from mjx_async.deploy.observation import (
    ObservationBuilder,
    PlanFeatures,
    proprioception,
    time_index,
)
from mjx_async.deploy.planner_sim import ClipReference
from mjx_async.deploy.policy import PolicySpec
from mjx_async.deploy.robots import RobotInterface
from mjx_async.deploy.safety import SafetyConfig, clamp_targets, ramp
from mjx_async.deploy.sources import PlanSource
from mjx_async.errors import DeployError
from mjx_async.numpy_policy import NumpyPolicy

MODES: tuple[str, ...] = ("ramp", "wait", "policy", "hold", "stop")


@dataclasses.dataclass(frozen=True)
class RunnerConfig:
    """How the runner runs.

    Attributes:
      realtime: pace the loop by the wall clock (else as fast as possible, simulated time).
      duration_s: stop after this long (``None``: until Ctrl-C).
      safety: the ``SafetyConfig``.
      stop_on_fall: stop when the pelvis is below ``fall_height_m`` (simulation).
      fall_height_m: the env's ``TerminationConfig.fall_height_m``.
      pace: the time index's rate (plan seconds per robot second, in [0.25, 2]) for every
        plan, overriding the plans' own ``index_rate``; ``None`` (the default): each
        cached plan's ``index_rate`` (1 for plans that carry none). A policy follows the
        pace only if it was trained with one (``EnvConfig.pace``).
    """

    realtime: bool = False
    duration_s: float | None = 10.0
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)
    stop_on_fall: bool = True
    fall_height_m: float = 0.35
    pace: float | None = None

    def __post_init__(self) -> None:
        if self.pace is not None:
            check_pace(self.pace, "RunnerConfig.pace")


@dataclasses.dataclass
class StepRecord:
    """Per-step arrays of a run (``RunResult.records``), for metrics and tests."""

    time_s: list[float] = dataclasses.field(default_factory=list)
    mode: list[str] = dataclasses.field(default_factory=list)
    steps_since_update: list[int] = dataclasses.field(default_factory=list)
    planning_pos_err_m: list[float] = dataclasses.field(default_factory=list)
    planning_rot_err_rad: list[float] = dataclasses.field(default_factory=list)
    local_pos_err_m: list[float] = dataclasses.field(default_factory=list)
    local_rot_err_rad: list[float] = dataclasses.field(default_factory=list)
    fallen: list[bool] = dataclasses.field(default_factory=list)
    joint_pos_rad: list[np.ndarray] = dataclasses.field(default_factory=list)
    target_rad: list[np.ndarray] = dataclasses.field(default_factory=list)
    obs: list[np.ndarray | None] = dataclasses.field(default_factory=list)
    policy_step_s: list[float] = dataclasses.field(default_factory=list)
    loop_lateness_s: list[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class RunResult:
    records: StepRecord
    accepted: int = 0
    rejected: list[tuple[float, str]] = dataclasses.field(default_factory=list)
    events: list[tuple[float, str]] = dataclasses.field(default_factory=list)
    fell: bool = False
    interrupted: bool = False
    steps: int = 0


class Runner:
    """The robot-side loop (see the module docstring).

    Args:
      policy / spec: the exported policy and its checked layout (``policy.check_policy``).
      robot: the ``RobotInterface``.
      source: the ``PlanSource`` (started by ``run``).
      config: the ``RunnerConfig``.
      joint_range_rad: [J, 2] joint limits. torque_limit_nm: [J] motor torque limits.
      log: the MCAP log, or ``None``.
      reference: the clip the planner tracks (simulation metrics), or ``None``.
      clip_start_s: clip time at robot time 0.
      clip_pace: the reference's clip seconds per robot second (the planner simulator's
        pace): the local metrics compare the robot with the clip at ``clip_start_s +
        clip_pace t`` (between frames interpolated when it is not 1).
      keypoints_w: callable giving the robot's world keypoints ``[3, 7]`` (simulation).
      record_obs: keep every observation in ``records.obs`` (tests).
      on_step: called as ``on_step(runner, t)`` after every control step (a viewer's sync,
        a video's plan markers; ``plan_points_w`` gives the cached plan in the world).
    """

    def __init__(
        self,
        policy: NumpyPolicy,
        spec: PolicySpec,
        robot: RobotInterface,
        source: PlanSource,
        config: RunnerConfig,
        joint_range_rad: np.ndarray,
        torque_limit_nm: np.ndarray,
        log: DeployLog | None = None,
        reference: ClipReference | None = None,
        clip_start_s: float = 0.0,
        clip_pace: float = 1.0,
        keypoints_w: Any = None,
        record_obs: bool = False,
        on_step: Any = None,
    ) -> None:
        self.on_step = on_step
        self.policy, self.spec, self.robot, self.source = policy, spec, robot, source
        self.cfg, self.log, self.reference = config, log, reference
        self.clip_start_s = clip_start_s
        self.clip_pace = check_pace(clip_pace, "Runner.clip_pace")
        self.keypoints_w = keypoints_w
        self.record_obs = record_obs
        self.dt = spec.control_dt_s
        self.J = len(policy.joint_names)
        self.joint_range = np.asarray(joint_range_rad, np.float64)
        self.torque_limit = np.asarray(torque_limit_nm, np.float64)
        self.kp = policy.kp.astype(np.float64)
        self.kd = policy.kd.astype(np.float64)
        self.default = policy.default_pose.astype(np.float64)
        self.clock: Clock = RealClock() if config.realtime else SimClock(start_s=-1.0)
        robot.bind_clock(self.clock)
        self.builder = ObservationBuilder(spec, self.J)
        self.cache: PlanFeatures | None = None
        self.cache_base_w: np.ndarray | None = None
        self.last_accept_s: float | None = None
        self.last_state: RobotState | None = None
        self.last_fresh_s = 0.0
        self.start_q: np.ndarray | None = None
        self.target = self.default.copy()
        self.hold_from: np.ndarray | None = None
        self.hold_start_s = 0.0
        self.mode = "ramp"
        self.needs_reset = True
        self._bases: deque[tuple[float, np.ndarray]] = deque(maxlen=1024)
        self.result = RunResult(records=StepRecord())

    # ------------------------------------------------------------------ events

    def _event(self, t: float, level: int, msg: str) -> None:
        self.result.events.append((t, msg))
        if self.log is not None:
            self.log.event(t, level, msg)

    def _set_mode(self, t: float, mode: str, why: str = "") -> None:
        if mode != self.mode:
            self._event(
                t,
                INFO if mode in ("policy", "wait") else WARNING,
                f"mode {self.mode} -> {mode}" + (f": {why}" if why else ""),
            )
            self.mode = mode

    # ------------------------------------------------------------------ plans

    def _base_at(self, t_s: float) -> np.ndarray | None:
        for ts, pose in reversed(self._bases):
            if ts <= t_s + 1e-9:
                return pose
        return self._bases[0][1] if self._bases else None

    def _take_plans(self, t: float) -> None:
        for item, _sent in self.source.poll():
            if isinstance(item, str):
                self.result.rejected.append((t, item))
                self._event(t, WARNING, f"plan rejected: {item}")
                if self.log is not None:
                    self.log.plan(t, None, False, item)
                continue
            last = None if self.cache is None else self.cache.plan.t_k_s
            reason = check_plan(
                item,
                horizon=self.spec.horizon,
                now_s=t,
                last_t_k_s=last,
                needs_guidance=self.spec.uses_guidance,
            )
            pj = _safe_json(item)
            if reason is not None:
                self.result.rejected.append((t, reason))
                self._event(t, WARNING, f"plan seq {item.seq} rejected: {reason}")
                if self.log is not None:
                    self.log.plan(t, pj, False, reason)
                continue
            self.cache = PlanFeatures.of(item)
            self.cache_base_w = self._base_at(item.frame_s)
            self.last_accept_s = t
            self.result.accepted += 1
            if self.log is not None:
                self.log.plan(t, pj, True, "")

    def steps_since_update(self, t: float) -> int:
        assert self.cache is not None
        return round((t - self.cache.plan.t_k_s) / self.dt)

    @property
    def index_rate(self) -> float:
        """The time index's rate now: ``RunnerConfig.pace`` if set, else the cached plan's
        ``index_rate`` (1 before the first plan)."""
        if self.cfg.pace is not None:
            return float(self.cfg.pace)
        return 1.0 if self.cache is None else float(self.cache.plan.index_rate)

    # ------------------------------------------------------------------ metrics

    def _metrics(self, t: float, state: RobotState, j: int) -> dict[str, float]:
        out: dict[str, float] = {}
        base = state.base_pose_w
        if self.cache is None or base is None or self.keypoints_w is None:
            return out
        kp_w = self.keypoints_w()
        n = self.steps_since_update(t)
        out["steps_since_update"] = n
        if self.cache_base_w is not None:
            i_hat = time_index(n, self.dt, self.spec.tau_s, self.spec.horizon, self.index_rate)
            ref = np.asarray(self.cache.plan.plan_bk[i_hat], np.float64)
            rob = gnp.se3_relative(self.cache_base_w[None], kp_w)
            out["planning_pos_err_m"] = float(
                np.mean(np.linalg.norm(ref[:, :3] - rob[:, :3], axis=-1))
            )
            out["planning_rot_err_rad"] = float(
                np.mean(dg.quat_angle_between(ref[:, 3:], rob[:, 3:]))
            )
        if self.reference is not None:
            ref = self.reference
            if self.clip_pace == 1.0:
                f = ref.frame_at(t + self.clip_start_s)
                root_r, kp_r = ref.root_pose_w[f], ref.keypoint_pose_w[f]
            else:
                c = self.clip_start_s + self.clip_pace * t
                root_r, kp_r = ref.root_at(c), ref.keypoints_at(np.asarray(c))
            rr = gnp.se3_relative(root_r[None], kp_r)
            rb = gnp.se3_relative(base[None], kp_w)
            out["local_pos_err_m"] = float(np.mean(np.linalg.norm(rr[:, :3] - rb[:, :3], axis=-1)))
            out["local_rot_err_rad"] = float(np.mean(dg.quat_angle_between(rr[:, 3:], rb[:, 3:])))
        out["fallen"] = float(base[2] < self.cfg.fall_height_m)
        return out

    # ------------------------------------------------------------------ one step

    def step(self, j: int, t: float) -> bool:
        """One control step at robot time ``t``; ``False`` when the run must end."""
        cfg, sc = self.cfg, self.cfg.safety
        state = self.robot.read_state()
        fresh = state.is_finite() and (
            self.last_state is None or state.time_s > self.last_state.time_s
        )
        if fresh:
            self.last_state = state
            self.last_fresh_s = t
            if state.base_pose_w is not None:
                self._bases.append((state.time_s, state.base_pose_w))
            self.source.on_state(state)
        if isinstance(self.clock, SimClock):
            # The state at t is with the sources before their threads may act on time t.
            self.clock.advance(t)
            self.clock.settle()
        if self.source.error is not None:
            raise DeployError(f"plan source {self.source.name} failed: {self.source.error!r}")
        metrics = self._metrics(t, state, j) if fresh else {}
        self._take_plans(t)
        if self.start_q is None:
            if self.last_state is None:
                raise DeployError("no finite robot state at start; the runner does not start")
            self.start_q = self.last_state.joint_pos_rad.astype(np.float64).copy()
            self.target = self.start_q.copy()

        obs = action = None
        t_policy = float("nan")
        stale_state = (not state.is_finite()) or (t - self.last_fresh_s > sc.state_timeout_s - 1e-9)
        plan_stale = self.last_accept_s is not None and (t - self.last_accept_s) > sc.plan_timeout_s
        if stale_state:
            self._set_mode(t, "hold", "robot state stale or not finite")
            self.hold_from = None  # keep the last target as it is
            self.needs_reset = True
        elif t < sc.ramp_s - 1e-9:
            self._set_mode(t, "ramp")
            self.target = ramp(self.start_q, self.default, t, sc.ramp_s)
        elif self.cache is None:
            self._set_mode(t, "wait", "no plan yet")
            self.target = ramp(self.start_q, self.default, t, sc.ramp_s)
        elif plan_stale:
            if self.mode != "hold" or self.hold_from is None:
                self._set_mode(t, "hold", f"no plan for {t - self.last_accept_s:.2f} s")
                self.hold_from = self.target.copy()
                self.hold_start_s = t
                self.needs_reset = True
            self.target = ramp(self.hold_from, self.default, t - self.hold_start_s, sc.hold_ramp_s)
        elif self.mode == "hold" and not sc.resume_after_hold:
            pass
        else:
            self._set_mode(t, "policy")
            s = self.last_state
            assert s is not None
            c0 = time.perf_counter()
            prop = proprioception(s)
            if self.needs_reset or not self.builder.ready:
                self.builder.reset(prop)
                self.needs_reset = False
            obs = self.builder.observe(
                prop, self.cache, self.steps_since_update(t), self.index_rate
            )
            out = self.policy.forward(obs)
            t_policy = time.perf_counter() - c0
            a = np.clip(out.action, -self.spec.action_clip, self.spec.action_clip).astype(
                np.float32
            )
            if not np.all(np.isfinite(a)):
                self._set_mode(t, "hold", "policy output not finite")
                self.hold_from, self.hold_start_s = self.target.copy(), t
                self.needs_reset = True
            else:
                action = a
                self.builder.push(prop, a)
                self.target = self.default + self.policy.action_scale.astype(np.float64) * a
        q = self.last_state.joint_pos_rad if self.last_state is not None else self.target
        qd = self.last_state.joint_vel_radps if self.last_state is not None else np.zeros(self.J)
        if stale_state:
            qd = np.zeros(self.J)
        fallback = self.target if np.all(np.isfinite(self.target)) else self.default
        sent, _ = clamp_targets(
            self.target, q, qd, self.kp, self.kd, self.joint_range, self.torque_limit, fallback, sc
        )
        self.robot.send(JointCommand(t, sent, self.kp, self.kd, self.mode))
        self._record(t, state, metrics, obs, sent, t_policy)
        if self.log is not None:
            kp = self.keypoints_w() if self.keypoints_w is not None else None
            self.log.state(t, state.joint_pos_rad, state.base_pose_w, kp, self.cache_base_w)
            m = dict(metrics)
            m["mode"] = float(MODES.index(self.mode))
            m["policy_step_ms"] = 1e3 * t_policy
            self.log.step(t, obs, action, sent, self.mode, m)
        if self.on_step is not None:
            self.on_step(self, t)
        if cfg.stop_on_fall and metrics.get("fallen", 0.0) > 0.5:
            self.result.fell = True
            self._event(t, ERROR, "the robot fell (pelvis below the fall height)")
            return False
        return True

    def _record(self, t, state, metrics, obs, sent, t_policy) -> None:
        r = self.result.records
        r.time_s.append(t)
        r.mode.append(self.mode)
        r.steps_since_update.append(int(metrics.get("steps_since_update", -1)))
        for k in (
            "planning_pos_err_m",
            "planning_rot_err_rad",
            "local_pos_err_m",
            "local_rot_err_rad",
        ):
            getattr(r, k).append(float(metrics.get(k, np.nan)))
        r.fallen.append(bool(metrics.get("fallen", 0.0) > 0.5))
        r.joint_pos_rad.append(np.asarray(state.joint_pos_rad, np.float64).copy())
        r.target_rad.append(sent)
        r.obs.append(obs if self.record_obs else None)
        r.policy_step_s.append(t_policy)

    # ------------------------------------------------------------------ loop

    def plan_points_w(self) -> np.ndarray:
        """``[H * 3, 3]`` world positions of the cached plan's waypoints, placed as the
        runner reads them: in the base frame the robot had at the plan's ``t_k``
        (``[0, 3]`` before the first plan)."""
        if self.cache is None or self.cache_base_w is None:
            return np.zeros((0, 3))
        plan = np.asarray(self.cache.plan.plan_bk, np.float64).reshape(-1, 7)
        base = np.broadcast_to(np.asarray(self.cache_base_w, np.float64), plan.shape)
        return gnp.se3_compose(base, plan)[:, :3]

    def run(self) -> RunResult:
        """Run until ``duration_s``, a fall or Ctrl-C (see the module docstring)."""
        clock = self.clock
        self.source.start(clock)
        n_steps = None if self.cfg.duration_s is None else round(self.cfg.duration_s / self.dt) + 1
        j = 0
        try:
            while n_steps is None or j < n_steps:
                t = j * self.dt
                if isinstance(clock, SimClock):
                    self.robot.advance_to(t)
                else:
                    lateness = _sleep_until(clock, t)
                    self.result.records.loop_lateness_s.append(lateness)
                    self.robot.advance_to(clock.now())
                if not self.step(j, t):
                    j += 1
                    break
                j += 1
        except KeyboardInterrupt:
            self.result.interrupted = True
            self._event(j * self.dt, WARNING, "interrupted (Ctrl-C): holding the current pose")
        finally:
            self.result.steps = j
            self._stop(j * self.dt)
        return self.result

    def _stop(self, t: float) -> None:
        self.mode = "stop"
        try:
            s = self.robot.read_state()
            q = s.joint_pos_rad if s.is_finite() else self.target
            self.robot.send(JointCommand(t, np.asarray(q, np.float64), self.kp, self.kd, "stop"))
        finally:
            self.clock.stop()
            self.source.stop()
            self.robot.close()
            if self.log is not None:
                self.log.close(
                    {
                        "steps": str(self.result.steps),
                        "accepted_plans": str(self.result.accepted),
                        "rejected_plans": str(len(self.result.rejected)),
                    }
                )


def _safe_json(plan: Plan) -> dict[str, Any] | None:
    try:
        d = plan_to_json(plan)
    except (TypeError, ValueError):
        return None
    import math

    def ok(v: Any) -> bool:
        if isinstance(v, float):
            return math.isfinite(v)
        if isinstance(v, list):
            return all(ok(x) for x in v)
        return True

    return d if all(ok(v) for v in d.values()) else None


#: The loop sleeps until this long before a tick, then spins (OS sleeps overshoot by
#: up to a few ms on a loaded machine).
SPIN_S = 0.004


def _sleep_until(clock: Clock, t_s: float) -> float:
    """Sleep until ``clock.now() >= t_s`` (coarse sleep, then a spin); the lateness (s)."""
    while True:
        dt = t_s - clock.now()
        if dt <= 0:
            return -dt
        if dt > SPIN_S:
            time.sleep(dt - SPIN_S)
