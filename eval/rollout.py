"""Deterministic batched evaluation rollouts: every clip of a ``MotionBank`` from its start.

``Evaluator(env, policy, settings).run()`` evaluates clip ``c`` (``c < max_clips``) once,
from frame 0, with the PRNG key ``fold_in(PRNGKey(seed), c)``, for ``min(length_c - 1,
max_steps)`` control steps with ``env.step_no_reset`` (no auto-reset, no early termination:
the clip runs to its end, or until the robot falls). Clips run ``num_envs`` at a time (the
last batch padded with copies that are thrown away) in jitted ``lax.scan`` chunks of
``chunk_steps`` steps; the host stops a batch early once every rollout in it has ended.
One compile per (env, policy, settings); the time-index rate and the plan update rate are
traced arguments of it (``run(time_index_rate=..., update_rate_hz=...)``), so sweeps over
them reuse it. The host only moves the recorded arrays. A
clip's rollout does not depend on the other clips in its batch, but a batch of another
size is another compiled program whose float rounding can differ, enough to flip a
rollout that nearly falls (``docs/evaluation.md``).

Conventions (also in ``docs/evaluation.md``):

* **Steps.** Record ``t`` describes the state after control step ``t + 1``; the metrics
  are ``state.metrics`` of that step (evaluated against the plan the action was chosen
  against, ``advance_cache(before.cache)``), and ``steps_since_update`` is that tracked
  plan's counter (``1, 2, ..., 0 + period`` within an interval), so a plan update shows
  as a counter that does not grow, as ``mjx_async.eval.metrics`` expects.
* **Failure.** A rollout fails at its first step with ``metrics.fallen`` (pelvis below
  ``TerminationConfig.fall_height_m``) or a non-finite robot state / error (the physics
  blew up). Its steps after the failure are not valid (the episode ends there). The env's
  other termination terms (height / orientation / hand error thresholds) do not end an
  evaluation rollout; ``terminated`` is recorded for reference.
* **Velocity errors.** Not in the env's ``Metrics``; computed here per step from the
  previous and current state by finite differences over one control step, mean over the
  three keypoints of ``|v_robot - v_ref|``:

  - planning frame (``LinVel_1s`` / ``AngVel_1s``): robot keypoints expressed in the
    tracked plan's base frame ``b_{t_k}``, against the cached plan interpolated at the
    continuous index ``u = n dt / tau`` (Appendix B) at ``n - 1`` and ``n``;
  - local (``LinVel_loc`` / ``AngVel_loc``): keypoints relative to the robot's own root
    against the reference keypoints relative to the reference root.

  Linear velocity is the position difference over ``dt`` (m/s); angular velocity is
  ``so3_log(q_t q_{t-1}^-1) / dt`` in the same frame's axes (rad/s).
* **Time-index progression rate** (the ``speed`` suite). The env has no such config
  field, so evaluation overrides the observation: the ``time_index`` entry ``i_hat / H``
  of the student observation is replaced by ``min(floor(rate n dt / tau), H - 1) / H``
  before the policy sees it (at rate 1 this is the env's own value; the rate is a traced
  argument, so all rates share one compile). Rewards, metrics and the planner keep the true clock.
* **Replay mode** (``policies.replay_policy``): instead of physics, each step puts the
  robot on the reference at the next frame (``env.reset_at``'s state initialisation) and
  keeps the env's plan cache logic (``advance_cache`` / ``new_cache`` / ``planner_tick``).
  Local errors are then zero; planning-frame errors are zero when the waypoint spacing
  equals the control period (otherwise eq. (11)'s ``i_hat = floor(n dt / tau)`` lags the
  robot by up to ``tau - dt``), up to the env's float32 plan sampling, which now and then
  puts a waypoint one frame early (docs/evaluation.md, "Known limitation").
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_async.errors import ConfigError
from mjx_async.eval.metrics import RolloutBatch
from mjx_async.eval.policies import EvalPolicy
from mjx_async.train.env_protocol import env_data, env_with_data

#: Per-step scalar fields of a record (besides the arrays of the robot / reference).
METRIC_KEYS: tuple[str, ...] = (
    "metrics.planning_pos_err_m",
    "metrics.planning_rot_err_rad",
    "metrics.local_pos_err_m",
    "metrics.local_rot_err_rad",
    "metrics.joint_limit_margin",
    "metrics.fallen",
    "vel.planning_lin_err",
    "vel.planning_ang_err",
    "vel.local_lin_err",
    "vel.local_ang_err",
    "steps_since_update",
    "terminated",
    "reward",
)


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """How to evaluate.

    Attributes:
      seed: base PRNG seed (clip ``c`` uses ``fold_in(PRNGKey(seed), c)``).
      num_envs: rollouts per batch.
      max_clips: evaluate only the first clips of the bank (``None``: all).
      max_steps: cap on the control steps per clip (``None``: the whole clip).
      chunk_steps: steps per jitted ``lax.scan`` call.
      time_index_rate: progression rate of the observed time index (1: unchanged).
      update_rate_hz: plan updates per second (``None``: the env config's own rate).
      pace: the reference's pace in every rollout (``EnvConfig.pace``; the clip plays
        ``pace`` s per control step, plans come from its clock and the time index runs at
        ``pace``; a rollout lasts ``(length - 1) / pace`` steps). ``None``: 1 in an env
        with a pace; an env without one takes only ``None``.
      record_plans: also record the tracked plan ``[H, 3, 7]`` every step (MCAP logs).
      action_noise_std: std of Gaussian noise added to every action before the env clips
        and scales it (action units: ``EnvConfig.action_scale`` rad of PD target each), as
        PPO's sampled actions explore in training; drawn from each env's state key, so a
        seed gives the same noise again. ``0``: the policy's own actions (the default).
    """

    seed: int = 0
    num_envs: int = 16
    max_clips: int | None = None
    max_steps: int | None = None
    chunk_steps: int = 50
    time_index_rate: float = 1.0
    update_rate_hz: float | None = None
    pace: float | None = None
    record_plans: bool = False
    action_noise_std: float = 0.0

    def __post_init__(self) -> None:
        for name, lo in (("num_envs", 1), ("chunk_steps", 1), ("seed", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(f"EvalSettings.{name} must be an integer >= {lo}, got {v!r}")
        for name in ("max_clips", "max_steps"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
                raise ConfigError(f"EvalSettings.{name} must be None or an integer >= 1, got {v!r}")
        a = self.action_noise_std
        if not (
            isinstance(a, int | float) and not isinstance(a, bool) and math.isfinite(a) and a >= 0
        ):
            raise ConfigError(
                f"EvalSettings.action_noise_std must be a finite number >= 0, got {a!r}"
            )
        r = self.time_index_rate
        if not (isinstance(r, int | float) and math.isfinite(r) and 0.0 < r <= 10.0):
            raise ConfigError(f"EvalSettings.time_index_rate must be in (0, 10], got {r!r}")
        u = self.update_rate_hz
        if u is not None and not (
            isinstance(u, int | float) and not isinstance(u, bool) and 0.5 <= u <= 10.0
        ):
            raise ConfigError(
                f"EvalSettings.update_rate_hz must be None or in [0.5, 10], got {u!r}"
            )
        v = self.pace
        if v is not None and not (
            isinstance(v, int | float) and not isinstance(v, bool) and 0.25 <= v <= 2.0
        ):
            raise ConfigError(f"EvalSettings.pace must be None or in [0.25, 2], got {v!r}")


#: ``EvalSettings`` fields added after reports with a ``resume_key`` were written, with the
#: value those reports were made with. A setting at that value is left out of a key, so a
#: report written before the field (no entry) and one written after (the default) both
#: stay resumable.
SETTINGS_ADDED_LATER: dict[str, Any] = {"pace": None, "action_noise_std": 0.0}


def canonical_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """``settings`` (``dataclasses.asdict`` of an ``EvalSettings``, as in a resume key)
    without the fields of ``SETTINGS_ADDED_LATER`` that hold their earlier value."""
    return {
        k: v
        for k, v in settings.items()
        if not (k in SETTINGS_ADDED_LATER and v == SETTINGS_ADDED_LATER[k])
    }


@dataclasses.dataclass(frozen=True)
class EvalRecord:
    """Host arrays of one evaluation: ``N`` rollouts (one per clip) of up to ``T`` steps.

    Attributes:
      clip_idx: [N] bank clip of each rollout.
      clip_names: [N] its name.
      steps: [N] control steps each rollout was meant to run (clip length - 1, capped).
      fields: dotted name -> ``[N, T, ...]`` (``METRIC_KEYS`` plus ``robot.joint_pos``
        [J], ``robot.root_pose_w`` [7], ``robot.keypoint_pose_w`` [3, 7],
        ``robot.foot_pos_w`` [2, 3], ``ref.root_pos_w`` [3], ``ref.keypoint_pose_w``
        [3, 7], ``ref.foot_pos_w`` [2, 3], ``cache.base_pose_w`` [7], ``frame_idx`` and,
        with ``record_plans``, ``cache.plan_bk`` [H, 3, 7]).
      control_dt_s: control period (s).
      joint_range_rad: [J, 2] joint limits. joint_names / keypoint_names: for logs.
      policy: the policy's name. settings: the ``EvalSettings``.
    """

    clip_idx: np.ndarray
    clip_names: tuple[str, ...]
    steps: np.ndarray
    fields: dict[str, np.ndarray]
    control_dt_s: float
    joint_range_rad: np.ndarray
    joint_names: tuple[str, ...]
    keypoint_names: tuple[str, ...]
    policy: str = ""
    settings: EvalSettings = dataclasses.field(default_factory=EvalSettings)

    @property
    def num_rollouts(self) -> int:
        return int(self.clip_idx.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.fields["metrics.fallen"].shape[1])

    def _in_clip(self) -> np.ndarray:
        return np.arange(self.num_steps)[None, :] < self.steps[:, None]

    def _bad(self) -> np.ndarray:
        """[N, T] fallen or non-finite state on steps inside the clip."""
        bad = self.fields["metrics.fallen"].astype(bool).copy()
        for key in ("robot.root_pose_w", "robot.keypoint_pose_w", "robot.joint_pos"):
            a = self.fields[key]
            bad |= ~np.all(np.isfinite(a.reshape(a.shape[0], a.shape[1], -1)), axis=-1)
        for key in METRIC_KEYS:
            bad |= ~np.isfinite(self.fields[key].astype(np.float64))
        return bad & self._in_clip()

    @property
    def fail_step(self) -> np.ndarray:
        """[N] first failing step (-1: never failed)."""
        bad = self._bad()
        return np.where(bad.any(axis=1), bad.argmax(axis=1), -1)

    @property
    def failed(self) -> np.ndarray:
        """[N] bool, the robot fell (or the physics blew up)."""
        return self.fail_step >= 0

    @property
    def valid(self) -> np.ndarray:
        """[N, T] steps that belong to each episode (inside the clip, up to the failure)."""
        fail = self.fail_step
        last = np.where(fail >= 0, fail, self.steps - 1)
        return np.arange(self.num_steps)[None, :] <= last[:, None]

    def rollout_batch(self) -> RolloutBatch:
        """The metrics' ``RolloutBatch`` (joint-limit margin from the joint positions).

        Non-finite values of failed rollouts (which only count towards the success rate)
        are replaced by 0.
        """
        failed = self.failed[:, None]

        def f(key: str) -> np.ndarray:
            a = self.fields[key].astype(np.float64)
            fill = failed if a.ndim == 2 else failed[..., None]
            return np.where(fill & ~np.isfinite(a), 0.0, a)

        return RolloutBatch(
            fallen=self._bad(),
            steps_since_update=self.fields["steps_since_update"],
            planning_pos_err_m=f("metrics.planning_pos_err_m"),
            planning_rot_err_rad=f("metrics.planning_rot_err_rad"),
            local_pos_err_m=f("metrics.local_pos_err_m"),
            local_rot_err_rad=f("metrics.local_rot_err_rad"),
            joint_pos_rad=f("robot.joint_pos"),
            joint_range_rad=self.joint_range_rad,
            planning_linvel_err=f("vel.planning_lin_err"),
            planning_angvel_err=f("vel.planning_ang_err"),
            local_linvel_err=f("vel.local_lin_err"),
            local_angvel_err=f("vel.local_ang_err"),
            valid=self.valid,
            clip_idx=self.clip_idx,
        )

    def subset(
        self, rows: np.ndarray, clip_idx: np.ndarray, clip_names: tuple[str, ...]
    ) -> EvalRecord:
        """The record of rollouts ``rows`` alone, renumbered ``clip_idx`` / renamed
        ``clip_names`` (one motion set of an evaluation over several)."""
        rows = np.asarray(rows, np.int64)
        return dataclasses.replace(
            self,
            clip_idx=np.asarray(clip_idx, np.int64),
            clip_names=tuple(clip_names),
            steps=self.steps[rows],
            fields={k: v[rows] for k, v in self.fields.items()},
        )

    def episode_fields(self, i: int) -> dict[str, np.ndarray]:
        """Rollout ``i``'s valid steps: dotted name -> ``[T_i, ...]``."""
        n = int(self.valid[i].sum())
        return {k: v[i, :n] for k, v in self.fields.items()}


# --------------------------------------------------------------------------- JAX parts


def time_index_offset(env: Any) -> int | None:
    """Index of the ``time_index`` entry in ``env``'s observation (``None`` if absent)."""
    from mjx_async.envs.observations import OBS_TERMS

    terms = tuple(getattr(env, "obs_terms", ()))
    if "time_index" not in terms:
        return None
    i = terms.index("time_index")
    return int(sum(OBS_TERMS[n].size(env) for n in terms[:i]))


def _velocity_errors(a0: Any, a1: Any, b0: Any, b1: Any, dt: float) -> tuple[Any, Any]:
    """Mean over keypoints of ``|v_a - v_b|`` and ``|w_a - w_b|`` of poses ``[..., K, 7]``
    at two times ``dt`` apart (a: robot, b: reference)."""
    import jax.numpy as jnp

    from mjx_async import geometry as geo

    def vel(p0: Any, p1: Any) -> tuple[Any, Any]:
        v = (geo.se3_pos(p1) - geo.se3_pos(p0)) / dt
        dq = geo.quat_mul(geo.se3_quat(p1), geo.quat_conj(geo.se3_quat(p0)))
        return v, geo.so3_log(dq) / dt

    va, wa = vel(a0, a1)
    vb, wb = vel(b0, b1)
    lin = jnp.mean(jnp.linalg.norm(va - vb, axis=-1), axis=-1)
    ang = jnp.mean(jnp.linalg.norm(wa - wb, axis=-1), axis=-1)
    return lin, ang


def record_step(env: Any, before: Any, after: Any, record_plans: bool) -> dict[str, Any]:
    """What one (batched) step records: ``{dotted name: [N, ...]}`` (see ``EvalRecord``)."""
    import jax.numpy as jnp

    from mjx_async import geometry as geo
    from mjx_async import planner
    from mjx_async.envs.plan_cache import plan_steps

    cfg = env.config
    dt, p = float(cfg.control_dt_s), cfg.planner
    cache = before.cache  # the plan `after` was evaluated against, before its advance
    n = cache.steps_since_update + 1
    base = cache.base_pose_w[..., None, :]
    u0 = planner.continuous_index(plan_steps(cache), dt, p.waypoint_rate_hz, p.horizon)
    u1 = planner.continuous_index(plan_steps(cache, 1), dt, p.waypoint_rate_hz, p.horizon)
    plan_lin, plan_ang = _velocity_errors(
        geo.se3_relative(base, before.robot.keypoint_pose_w),
        geo.se3_relative(base, after.robot.keypoint_pose_w),
        planner.interpolate_plan(cache.plan_bk, u0),
        planner.interpolate_plan(cache.plan_bk, u1),
        dt,
    )

    def rel_robot(s: Any) -> Any:
        return geo.se3_relative(s.robot.root_pose_w[..., None, :], s.robot.keypoint_pose_w)

    def rel_ref(s: Any) -> Any:
        root = geo.se3(s.ref.root_pos_w, s.ref.root_quat_w)[..., None, :]
        return geo.se3_relative(root, s.ref.keypoint_pose_w)

    loc_lin, loc_ang = _velocity_errors(
        rel_robot(before), rel_robot(after), rel_ref(before), rel_ref(after), dt
    )
    m = after.metrics
    out = {
        "metrics.planning_pos_err_m": m.planning_pos_err_m,
        "metrics.planning_rot_err_rad": m.planning_rot_err_rad,
        "metrics.local_pos_err_m": m.local_pos_err_m,
        "metrics.local_rot_err_rad": m.local_rot_err_rad,
        "metrics.joint_limit_margin": m.joint_limit_margin,
        "metrics.fallen": m.fallen,
        "vel.planning_lin_err": plan_lin,
        "vel.planning_ang_err": plan_ang,
        "vel.local_lin_err": loc_lin,
        "vel.local_ang_err": loc_ang,
        "steps_since_update": n,
        "terminated": after.terminated,
        "reward": after.reward,
        "frame_idx": after.frame_idx,
        "robot.joint_pos": after.robot.joint_pos,
        "robot.root_pose_w": after.robot.root_pose_w,
        "robot.keypoint_pose_w": after.robot.keypoint_pose_w,
        "robot.foot_pos_w": after.robot.foot_pos_w,
        "ref.root_pos_w": after.ref.root_pos_w,
        "ref.keypoint_pose_w": after.ref.keypoint_pose_w,
        "ref.foot_pos_w": after.ref.foot_pos_w,
        "cache.base_pose_w": cache.base_pose_w,
    }
    if record_plans:
        out["cache.plan_bk"] = cache.plan_bk
    return {k: jnp.asarray(v) for k, v in out.items()}


def replay_step(env: Any, state: Any) -> Any:
    """One kinematic replay step of one env: the robot is put on the reference at the next
    frame; the plan cache advances and refreshes as in ``env.step``."""
    import jax
    import jax.numpy as jnp

    from mjx_async.envs.plan_cache import advance_cache, planner_tick

    key, k_plan, k_drop, k_reset = jax.random.split(state.key, 4)
    frame = state.frame_idx + 1
    on_ref = env.reset_at(k_reset, state.clip_idx, frame)
    tracked = advance_cache(state.cache)
    after = state.replace(
        data=on_ref.data,
        robot=on_ref.robot,
        ref=on_ref.ref,
        frame_idx=frame,
        step_count=state.step_count + 1,
        cache=tracked,
        key=key,
    )
    metrics = env.metrics(after)
    dropped = jax.random.uniform(k_drop, ()) < env.config.planner.drop_prob
    fresh = env.new_cache(k_plan, state.clip_idx, frame, on_ref.robot)
    return after.replace(
        cache=planner_tick(tracked, fresh, dropped),
        metrics=metrics,
        terminated=jnp.zeros((), bool),
        reward=jnp.zeros((), jnp.float32),
    )


def _action_noise(key: Any, size: int) -> Any:
    """Standard normal action noise of one env's step, from its state key (folded with a
    constant, so the env's own draws from that key are not repeated)."""
    import jax

    return jax.random.normal(jax.random.fold_in(key, 0x0A17), (size,))


def scaled_time_index(env: Any, steps_since_update: Any, rate: float) -> Any:
    """``min(floor(rate n dt / tau), H - 1) / H``: ``[N]`` (the observation's encoding)."""
    import jax.numpy as jnp

    from mjx_async import planner

    p = env.config.planner
    i_hat = planner.time_index(
        jnp.asarray(steps_since_update, jnp.float32) * rate,
        env.config.control_dt_s,
        p.tau_s,
        p.horizon,
    )
    return i_hat.astype(jnp.float32) / p.horizon


# --------------------------------------------------------------------------- evaluator


class Evaluator:
    """Jitted evaluation of one policy in one env (compiled once, reusable).

    Args:
      env: a ``TrackingEnv`` (its bank holds the clips to evaluate).
      policy: an ``EvalPolicy`` (bound to ``env`` here).
      settings: ``EvalSettings``.
      clip_ids: the bank clips to evaluate, in order (default: the first
        ``settings.max_clips``, or all).
      key_ids: per evaluated clip, the id its PRNG key is folded from (default: its bank
        index). A bank that joins several motion sets keys each clip by its index in its
        own set, so that it rolls out as it would in that set's own bank.

    Raises:
      ConfigError: a time-index rate != 1 for an env without the time index; clip ids
        out of the bank, or key ids of another length.
      PolicyLoadError: the policy does not fit the env.
    """

    def __init__(
        self,
        env: Any,
        policy: EvalPolicy,
        settings: EvalSettings,
        clip_ids: Any = None,
        key_ids: Any = None,
    ) -> None:
        import jax

        self.env, self.policy, self.settings = env, policy, settings
        bank = env.bank
        if clip_ids is None:
            n = (
                bank.num_clips
                if settings.max_clips is None
                else min(settings.max_clips, bank.num_clips)
            )
            clip_ids = np.arange(n)
        self.clip_ids = np.asarray(clip_ids, np.int64).reshape(-1)
        n = len(self.clip_ids)
        if n == 0 or self.clip_ids.min() < 0 or self.clip_ids.max() >= bank.num_clips:
            raise ConfigError(
                f"clip_ids must be 1 or more bank clips in [0, {bank.num_clips}), got "
                f"{self.clip_ids.tolist()[:8]}"
            )
        self.key_ids = None if key_ids is None else np.asarray(key_ids, np.int64).reshape(-1)
        if self.key_ids is not None and self.key_ids.shape != self.clip_ids.shape:
            raise ConfigError(
                f"key_ids has {self.key_ids.size} entries for {n} clip_ids; give one per clip"
            )
        self._lengths = np.asarray(jax.device_get(bank.lengths)).astype(np.int64)
        self._bank_steps = self._steps_at(settings.pace)  # per bank clip
        self.batch = min(settings.num_envs, n)
        self._offset = time_index_offset(env)
        # The plan update period is a traced argument where the env allows it (an
        # asynchronous planner without precomputed MPC guidance), like the time-index rate:
        # every rate then shares one compiled program.
        planner = env.config.planner
        self._dynamic_period = (
            not planner.synchronous
            and getattr(env, "guidance", None) is None
            and hasattr(env, "with_update_period")
        )
        # The pace is a traced argument in an env with one (``with_fixed_pace``).
        pace_cfg = getattr(env.config, "pace", None)
        self._dynamic_pace = bool(pace_cfg is not None and pace_cfg.enabled) and hasattr(
            env, "with_fixed_pace"
        )
        self._check_rates(settings.time_index_rate, settings.update_rate_hz)
        self._check_pace(settings.pace)
        apply, params, self.program = policy.bind_apply(env)
        self._params = jax.device_put(params)
        replay = policy.mode == "replay"
        record_plans = settings.record_plans
        offset, dynamic, paced = self._offset, self._dynamic_period, self._dynamic_pace
        noise_std = float(settings.action_noise_std)

        # The clips (and their guidance) are arguments of the compiled functions, not
        # constants closed over: long real clips are GBs, which XLA compiles slowly.
        self._data = env_data(env)

        def env_at(period: Any, pace: Any, data: Any) -> Any:
            e = env_with_data(env, data)
            e = e.with_update_period(period) if dynamic else e
            return e.with_fixed_pace(pace) if paced else e

        def chunk(
            state: Any, rate: Any, period: Any, pace: Any, params: Any, data: Any
        ) -> tuple[Any, dict[str, Any]]:
            def body(carry: tuple[Any, Any, Any], _: Any) -> tuple[tuple[Any, Any, Any], Any]:
                state, rate, period = carry
                e = env_at(period, pace, data)
                if replay:
                    nxt = jax.vmap(functools.partial(replay_step, e))(state)
                else:
                    obs = state.obs
                    if offset is not None:
                        ti = scaled_time_index(e, state.cache.steps_since_update, rate)
                        obs = obs.at[:, offset].set(ti)
                    action = apply(params, obs)
                    if noise_std > 0.0:
                        action = action + noise_std * jax.vmap(_action_noise, (0, None))(
                            state.key, action.shape[-1]
                        )
                    nxt = jax.vmap(e.step_no_reset)(state, action)
                return (nxt, rate, period), record_step(e, state, nxt, record_plans)

            (state, _, _), rec = jax.lax.scan(
                body, (state, rate, period), None, length=settings.chunk_steps
            )
            return state, rec

        def reset(keys: Any, clips: Any, frames: Any, period: Any, pace: Any, data: Any) -> Any:
            return jax.vmap(env_at(period, pace, data).reset_at)(keys, clips, frames)

        self._chunk_fn = jax.jit(chunk)
        self._reset_fn = jax.jit(reset)
        self._ran = False  # the first run compiles (progress says so)

    def _check_rates(self, time_index_rate: float, update_rate_hz: float | None) -> None:
        EvalSettings(time_index_rate=time_index_rate, update_rate_hz=update_rate_hz)  # ranges
        env = self.env
        if time_index_rate != 1.0 and self._offset is None:
            raise ConfigError(
                f"time_index_rate={time_index_rate}: env {type(env).__name__} has no time index "
                f"in its observation (obs_terms={tuple(getattr(env, 'obs_terms', ()))})"
            )
        own = env.config.planner.update_rate_hz
        if update_rate_hz is None or self._dynamic_period or update_rate_hz == own:
            return
        why = (
            "its planner is synchronous"
            if env.config.planner.synchronous
            else f"its MPC guidance was completed for {own:g} Hz"
        )
        raise ConfigError(
            f"update_rate_hz={update_rate_hz:g}: env {type(env).__name__} cannot plan at another "
            f"rate ({why})"
        )

    def _check_pace(self, pace: float | None) -> None:
        EvalSettings(pace=pace)  # range
        if pace is not None and pace != 1.0 and self.policy.mode == "replay":
            raise ConfigError(
                f"pace={pace:g}: the kinematic replay steps the reference frame by frame; "
                "it plays at pace 1 only"
            )
        if pace is not None and not self._dynamic_pace:
            raise ConfigError(
                f"pace={pace:g}: env {type(self.env).__name__} has no pace; evaluate in an env "
                "config with one (--set env.pace.low=0.5 --set env.pace.high=1.5)"
            )

    def _steps_at(self, pace: float | None) -> np.ndarray:
        """[clips] control steps of each bank clip's rollout at ``pace``: ``ceil((length -
        1) / pace)`` (the clip played to its end), capped by ``max_steps``."""
        frames = np.maximum(self._lengths - 1, 1)
        steps = frames if pace is None else np.ceil(frames / pace - 1e-6).astype(np.int64)
        if self.settings.max_steps is not None:
            steps = np.minimum(steps, self.settings.max_steps)
        return steps.astype(np.int64)

    def _period_steps(self, update_rate_hz: float | None) -> Any:
        import jax.numpy as jnp

        cfg = self.env.config
        planner = cfg.planner
        if update_rate_hz is not None and self._dynamic_period:
            planner = dataclasses.replace(planner, update_rate_hz=float(update_rate_hz))
        return jnp.int32(planner.update_period_steps(cfg.control_dt_s))

    @property
    def steps(self) -> np.ndarray:
        """[N] control steps of each evaluated clip at the settings' pace (its length - 1,
        capped)."""
        return self._bank_steps[self.clip_ids]

    def _keys(self, ids: np.ndarray) -> Any:
        import jax

        base = jax.random.PRNGKey(self.settings.seed)
        return jax.numpy.stack([jax.random.fold_in(base, int(c)) for c in ids])

    def shares_program(self, policy: EvalPolicy) -> bool:
        """Whether ``run(policy=policy)`` can reuse this evaluation's compile: ``policy``
        binds to the same ``program`` (its arrays are the program's argument), or it is
        the evaluator's own policy.

        Raises:
          PolicyLoadError: ``policy`` does not fit the env.
        """
        if policy is self.policy:
            return True
        return self.program is not None and policy.bind_apply(self.env)[2] == self.program

    def run(
        self,
        *,
        time_index_rate: float | None = None,
        update_rate_hz: float | None = None,
        pace: float | None = None,
        policy: EvalPolicy | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> EvalRecord:
        """Evaluate every clip; returns the host ``EvalRecord``.

        ``time_index_rate`` / ``update_rate_hz`` / ``pace`` replace the settings' values
        for this run without a new compile (``None``: the settings' own). ``policy``
        evaluates another policy of the same compiled program (``shares_program``) in the
        same way: its arrays replace the evaluator's own (``None``: the evaluator's
        policy). ``progress`` is called with a line when the first batch starts compiling
        and after each batch of clips.

        Raises:
          ConfigError: a rate out of range, a time-index rate for an env without the time
            index, an update rate that the env cannot take (synchronous planner,
            precomputed MPC guidance), or a ``policy`` of another program.
          PolicyLoadError: ``policy`` does not fit the env.
        """
        import jax
        import jax.numpy as jnp

        params = self._params
        if policy is None or policy is self.policy:
            policy = self.policy
        else:
            _, other, program = policy.bind_apply(self.env)
            if self.program is None or program != self.program:
                raise ConfigError(
                    f"policy {policy.source} does not share the compiled evaluation of "
                    f"{self.policy.source}; make an Evaluator for it"
                )
            params = jax.device_put(other)
        s = self.settings
        rate = s.time_index_rate if time_index_rate is None else float(time_index_rate)
        update = s.update_rate_hz if update_rate_hz is None else float(update_rate_hz)
        self._check_rates(rate, update)
        pace = s.pace if pace is None else float(pace)
        self._check_pace(pace)
        settings = dataclasses.replace(s, time_index_rate=rate, update_rate_hz=update, pace=pace)
        period = self._period_steps(update)
        rate_arg = jnp.float32(rate)
        pace_arg = jnp.float32(1.0 if pace is None else pace)
        bank_steps = self._steps_at(pace)
        clip_steps = bank_steps[self.clip_ids]
        B = self.batch
        total = int(clip_steps.max())
        key_ids = self.clip_ids if self.key_ids is None else self.key_ids
        parts: list[dict[str, np.ndarray]] = []
        say = progress or (lambda _: None)
        num_batches = -(-len(self.clip_ids) // B)
        t_run = time.perf_counter()
        if not self._ran:
            say(f"compiling the evaluation ({num_batches} batch(es) of {B} clips to run) ...")
        for start in range(0, len(self.clip_ids), B):
            pos = np.arange(start, min(start + B, len(self.clip_ids)))
            real = len(pos)
            pos = np.concatenate([pos, np.repeat(pos[-1:], B - real)])
            padded = self.clip_ids[pos]
            state = self._reset_fn(
                self._keys(key_ids[pos]),
                jnp.asarray(padded, jnp.int32),
                jnp.zeros(B, jnp.int32),
                period,
                pace_arg,
                self._data,
            )
            chunks: list[dict[str, np.ndarray]] = []
            steps = bank_steps[padded]
            fell = np.zeros(B, bool)
            t = 0
            while t < int(steps[:real].max()):
                state, rec = self._chunk_fn(state, rate_arg, period, pace_arg, params, self._data)
                rec = jax.device_get(rec)
                chunks.append(rec)
                k = min(self.settings.chunk_steps, total - t)
                inside = (t + np.arange(k))[:, None] < steps[None, :]
                bad = np.asarray(rec["metrics.fallen"][:k], bool) | ~np.isfinite(
                    np.asarray(rec["metrics.planning_pos_err_m"][:k], np.float64)
                )
                fell |= np.any(bad & inside, axis=0)
                t += self.settings.chunk_steps
                if np.all((fell | (steps <= t))[:real]):
                    break
            batch = {
                key: np.swapaxes(np.concatenate([c[key] for c in chunks], axis=0), 0, 1)[:real]
                for key in chunks[0]
            }
            parts.append(batch)
            done = start // B + 1
            if num_batches > 1:
                say(
                    f"batch {done}/{num_batches} done ({start + real} of "
                    f"{len(self.clip_ids)} clips, {time.perf_counter() - t_run:.0f} s)"
                )
        self._ran = True
        fields: dict[str, np.ndarray] = {}
        for key in parts[0]:
            arrs = []
            for part in parts:
                a = part[key][:, :total]
                if a.shape[1] < total:  # batch ended early: repeat its last step (invalid)
                    pad = np.repeat(a[:, -1:], total - a.shape[1], axis=1)
                    a = np.concatenate([a, pad], axis=1)
                arrs.append(a)
            fields[key] = np.concatenate(arrs, axis=0)
        robot = self.env.robot
        return EvalRecord(
            clip_idx=self.clip_ids.copy(),
            clip_names=tuple(self.env.bank.names[int(c)] for c in self.clip_ids)
            if self.env.bank.names
            else tuple(f"clip_{int(c)}" for c in self.clip_ids),
            steps=clip_steps.copy(),
            fields=fields,
            control_dt_s=float(self.env.config.control_dt_s),
            joint_range_rad=np.asarray(robot.joint_range_rad, np.float64),
            joint_names=tuple(robot.joint_names),
            keypoint_names=_keypoint_names(),
            policy=policy.name,
            settings=settings,
        )


def _keypoint_names() -> tuple[str, ...]:
    from mjx_async.robot import KEYPOINT_NAMES

    return tuple(KEYPOINT_NAMES)


def evaluate(env: Any, policy: EvalPolicy, settings: EvalSettings | None = None) -> EvalRecord:
    """``Evaluator(env, policy, settings).run()``."""
    return Evaluator(env, policy, settings or EvalSettings()).run()
