"""The messages between the runner's parts, and the checks a received plan must pass.

* ``RobotState``: what the robot interface reads (joint encoders, IMU; the simulator also
  knows the floating base in the world, a real robot does not).
* ``JointCommand``: PD joint targets with their gains (what Unitree's LowCmd carries).
* ``Plan``: one planner update ``T_k`` as the env defines it: ``plan_bk [H, 3, 7]`` in the
  robot's base frame at planning time ``b_{t_k}``, ``plan_error [3, 6]`` (``Delta T_k``),
  the planning time ``t_k_s`` on the robot's clock, the ``index_rate`` at which the
  planner means its waypoints to be consumed (its pace), and for ASYNC-CA the guidance.

``check_plan`` returns ``None`` for a usable plan, else the reason it is rejected (the
runner logs it and keeps its last good plan).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjx_async.errors import DeployError

#: Quaternions of a plan must have a norm within this of 1.
QUAT_NORM_TOL = 1e-3
#: A plan's planning time may be this far ahead of the runner's clock (clock skew).
FUTURE_TOL_S = 1e-3
#: The range of a pace / index rate (reference seconds per robot second), as the env's
#: ``PaceConfig``.
PACE_MIN, PACE_MAX = 0.25, 2.0


def pace_ok(value: object) -> bool:
    """Whether ``value`` is a number in ``[PACE_MIN, PACE_MAX]``."""
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and PACE_MIN <= value <= PACE_MAX
    )


def check_pace(value: object, what: str) -> float:
    """``value`` as a float if it is a pace in ``[PACE_MIN, PACE_MAX]``.

    Raises:
      DeployError: naming ``what`` (the option or field) and the value.
    """
    if not pace_ok(value):
        raise DeployError(
            f"{what} must be a pace in [{PACE_MIN:g}, {PACE_MAX:g}] (reference seconds per "
            f"robot second), got {value!r}"
        )
    return float(value)  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class RobotState:
    """One reading of the robot.

    Attributes:
      time_s: the robot clock (s) of the reading.
      joint_pos_rad: [J] joint angles, ``robot.JOINT_NAMES`` order.
      joint_vel_radps: [J] joint velocities.
      base_quat_w: [4] pelvis orientation (w, x, y, z) from the IMU / state estimator.
      base_angvel_b_radps: [3] pelvis angular velocity in the pelvis frame (gyroscope).
      joint_torque_nm: [J] measured or estimated joint torques (NaN when unknown).
      base_pos_w: [3] pelvis position in the world when known (simulation, motion
        capture), else ``None``; only metrics and logs use it, never the policy.
      base_linvel_w: [3] pelvis linear velocity (world) when known, else ``None``.
    """

    time_s: float
    joint_pos_rad: np.ndarray
    joint_vel_radps: np.ndarray
    base_quat_w: np.ndarray
    base_angvel_b_radps: np.ndarray
    joint_torque_nm: np.ndarray
    base_pos_w: np.ndarray | None = None
    base_linvel_w: np.ndarray | None = None

    def is_finite(self) -> bool:
        parts = [self.joint_pos_rad, self.joint_vel_radps, self.base_quat_w]
        parts.append(self.base_angvel_b_radps)
        return bool(np.isfinite(self.time_s) and all(np.all(np.isfinite(p)) for p in parts))

    @property
    def base_pose_w(self) -> np.ndarray | None:
        """[7] pelvis pose in the world, or ``None`` when the position is unknown."""
        if self.base_pos_w is None:
            return None
        return np.concatenate([self.base_pos_w, self.base_quat_w])


@dataclasses.dataclass(frozen=True)
class JointCommand:
    """PD targets for every joint: ``tau = kp (q_target - q) - kd qd`` on the robot.

    Attributes:
      time_s: the robot clock when the command was made.
      q_target_rad: [J] joint targets (always finite).
      kp: [J] stiffness (N m / rad). kd: [J] damping (N m s / rad).
      mode: what produced it: ``ramp``, ``wait``, ``policy``, ``hold`` or ``stop``.
    """

    time_s: float
    q_target_rad: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    mode: str


@dataclasses.dataclass(frozen=True)
class Plan:
    """One planner update.

    Attributes:
      t_k_s: planning time ``t_k`` on the robot's clock (s); the time index counts from it.
      plan_bk: [H, 3, 7] head / left hand / right hand waypoints ``t_k + i tau`` in
        ``b_{t_k}`` (m, wxyz).
      plan_error: [3, 6] ``Delta T_k``: ``Log(inv(T_ref) T_robot)`` per keypoint at ``t_k``
        (zeros when the planner has no reference of its own, e.g. teleoperation).
      frame_time_s: the robot clock of the state whose base frame the plan is expressed
        in (``t_k_s`` for a planner that plans from the state at ``t_k``; the arrival
        time for the env's planner model, which uses the robot at arrival).
      seq: sender's sequence number. source: sender's name.
      guidance_base_bk: [H, 7] ASYNC-CA base trajectory in ``b_{t_k}`` or ``None``.
      guidance_q_up_rad: [H, 17] ASYNC-CA upper-body joint reference or ``None``.
      index_rate: the time index's progression the planner intends, in plan seconds per
        robot second (its pace: waypoints ``tau`` apart in the clip's time, consumed in
        ``H tau / index_rate`` s; ``i_hat = floor(index_rate n dt / tau)``), in
        ``[PACE_MIN, PACE_MAX]``; 1 (the default, and for messages or recordings without
        it) is the unpaced clock.
    """

    t_k_s: float
    plan_bk: np.ndarray
    plan_error: np.ndarray
    frame_time_s: float | None = None
    seq: int = 0
    source: str = ""
    guidance_base_bk: np.ndarray | None = None
    guidance_q_up_rad: np.ndarray | None = None
    index_rate: float = 1.0

    @property
    def frame_s(self) -> float:
        return float(self.t_k_s if self.frame_time_s is None else self.frame_time_s)


def _finite_array(x: object) -> np.ndarray | None:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return a


def check_plan(
    plan: object,
    *,
    horizon: int,
    now_s: float,
    last_t_k_s: float | None,
    needs_guidance: bool = False,
    num_upper_joints: int = 17,
) -> str | None:
    """``None`` if ``plan`` may replace the cached plan at ``now_s``, else why not.

    Rejected: not a ``Plan``; ``plan_bk`` not ``[horizon, 3, 7]`` or ``plan_error`` not
    ``[3, 6]``; NaN / inf anywhere; a quaternion whose norm is off 1 by more than
    ``QUAT_NORM_TOL``; ``t_k_s`` or ``frame_time_s`` later than ``now_s`` (a timestamp
    from the future); ``t_k_s`` not later than the last accepted plan's (out of order or
    repeated); an ``index_rate`` that is not a number in ``[PACE_MIN, PACE_MAX]``; missing
    or malformed guidance for a policy that reads it.
    """
    if not isinstance(plan, Plan):
        return f"not a Plan ({type(plan).__name__})"
    t = plan.t_k_s
    if not isinstance(t, int | float) or not np.isfinite(t):
        return f"t_k_s={t!r} is not a finite number"
    p = _finite_array(plan.plan_bk)
    e = _finite_array(plan.plan_error)
    if p is None or p.shape != (horizon, 3, 7):
        shape = None if p is None else list(p.shape)
        return f"plan_bk has shape {shape}, expected [{horizon}, 3, 7]"
    if e is None or e.shape != (3, 6):
        return f"plan_error has shape {None if e is None else list(e.shape)}, expected [3, 6]"
    if not np.all(np.isfinite(p)):
        return "plan_bk contains NaN or inf"
    if not np.all(np.isfinite(e)):
        return "plan_error contains NaN or inf"
    norms = np.linalg.norm(p[..., 3:7], axis=-1)
    bad = np.abs(norms - 1.0) > QUAT_NORM_TOL
    if np.any(bad):
        i, k = np.argwhere(bad)[0]
        return (
            f"plan_bk[{i}, {k}] quaternion has norm {norms[i, k]:.6f} (not unit within "
            f"{QUAT_NORM_TOL})"
        )
    if t > now_s + FUTURE_TOL_S:
        return f"t_k_s={t:.4f} is in the future (now {now_s:.4f})"
    f = plan.frame_s
    if not np.isfinite(f) or f > now_s + FUTURE_TOL_S:
        return f"frame_time_s={f!r} is not finite or in the future (now {now_s:.4f})"
    if last_t_k_s is not None and t <= last_t_k_s:
        return f"t_k_s={t:.4f} is not after the cached plan's t_k_s={last_t_k_s:.4f} (out of order)"
    if not pace_ok(plan.index_rate):
        return f"index_rate={plan.index_rate!r} is not a pace in [{PACE_MIN:g}, {PACE_MAX:g}]"
    if needs_guidance:
        gb = _finite_array(plan.guidance_base_bk) if plan.guidance_base_bk is not None else None
        gq = _finite_array(plan.guidance_q_up_rad) if plan.guidance_q_up_rad is not None else None
        if gb is None or gb.shape != (horizon, 7) or not np.all(np.isfinite(gb)):
            return f"guidance_base_bk missing or not a finite [{horizon}, 7] array (ASYNC-CA)"
        if gq is None or gq.shape != (horizon, num_upper_joints) or not np.all(np.isfinite(gq)):
            return (
                f"guidance_q_up_rad missing or not a finite [{horizon}, {num_upper_joints}] "
                "array (ASYNC-CA)"
            )
        gn = np.linalg.norm(gb[..., 3:7], axis=-1)
        if np.any(np.abs(gn - 1.0) > QUAT_NORM_TOL):
            return "guidance_base_bk has a non-unit quaternion"
    return None


# --------------------------------------------------------------------------- JSON layout
#: The JSON layout of a plan (the ZeroMQ message and the MCAP ``/deploy/plan`` channel):
#: ``{"t_k_s": float, "frame_time_s": float | null, "seq": int, "source": str,
#: "horizon": H, "plan_bk": [H * 3 * 7 floats, row-major over (waypoint, keypoint,
#: x y z qw qx qy qz)], "plan_error": [3 * 6 floats], "guidance_base_bk": [H * 7] | null,
#: "guidance_q_up_rad": [H * 17] | null, "index_rate": float}``; a message without
#: ``index_rate`` (or with ``null``) reads as 1 (earlier recordings and planners).
PLAN_JSON_KEYS: tuple[str, ...] = ("t_k_s", "plan_bk", "plan_error")


def _flat(a: np.ndarray | None) -> list[float] | None:
    return None if a is None else [float(x) for x in np.asarray(a, np.float64).reshape(-1)]


def plan_to_json(plan: Plan) -> dict[str, object]:
    """``plan`` as the JSON object of ``PLAN_JSON_KEYS`` (see the layout above)."""
    return {
        "t_k_s": float(plan.t_k_s),
        "frame_time_s": None if plan.frame_time_s is None else float(plan.frame_time_s),
        "seq": int(plan.seq),
        "source": str(plan.source),
        "horizon": int(np.asarray(plan.plan_bk).shape[0]),
        "plan_bk": _flat(plan.plan_bk),
        "plan_error": _flat(plan.plan_error),
        "guidance_base_bk": _flat(plan.guidance_base_bk),
        "guidance_q_up_rad": _flat(plan.guidance_q_up_rad),
        "index_rate": float(plan.index_rate),
    }


def plan_from_json(msg: object) -> Plan | str:
    """A ``Plan`` from its JSON object, or the reason it cannot be read (shapes are checked
    later by ``check_plan``; a wrong element count leaves the flat array as it is)."""
    if not isinstance(msg, dict):
        return f"message is a {type(msg).__name__}, not a JSON object"
    missing = [k for k in PLAN_JSON_KEYS if k not in msg]
    if missing:
        return f"message lacks {missing}"
    try:
        h = int(msg.get("horizon") or 0)
        plan_bk = np.asarray(msg["plan_bk"], np.float64)
        if h > 0 and plan_bk.size == h * 21:
            plan_bk = plan_bk.reshape(h, 3, 7)
        err = np.asarray(msg["plan_error"], np.float64)
        if err.size == 18:
            err = err.reshape(3, 6)
        gb = msg.get("guidance_base_bk")
        gq = msg.get("guidance_q_up_rad")
        gb_a = None if gb is None else np.asarray(gb, np.float64)
        gq_a = None if gq is None else np.asarray(gq, np.float64)
        if gb_a is not None and h > 0 and gb_a.size == h * 7:
            gb_a = gb_a.reshape(h, 7)
        if gq_a is not None and h > 0 and gq_a.size % h == 0:
            gq_a = gq_a.reshape(h, -1)
        ft = msg.get("frame_time_s")
        rate = msg.get("index_rate")
        return Plan(
            t_k_s=float(msg["t_k_s"]),
            plan_bk=plan_bk,
            plan_error=err,
            frame_time_s=None if ft is None else float(ft),
            seq=int(msg.get("seq", 0)),
            source=str(msg.get("source", "")),
            guidance_base_bk=gb_a,
            guidance_q_up_rad=gq_a,
            index_rate=1.0 if rate is None else float(rate),
        )
    except (TypeError, ValueError) as e:
        return f"message fields are not numbers of the documented layout ({e})"


def state_to_json(state: RobotState) -> dict[str, object]:
    """The robot state a network planner needs (published by ``ZmqPlanSource``):
    ``{"time_s", "joint_pos_rad" [J], "joint_vel_radps" [J], "base_quat_w" [4],
    "base_angvel_b_radps" [3], "base_pos_w" [3] | null}``."""
    return {
        "time_s": float(state.time_s),
        "joint_pos_rad": _flat(state.joint_pos_rad),
        "joint_vel_radps": _flat(state.joint_vel_radps),
        "base_quat_w": _flat(state.base_quat_w),
        "base_angvel_b_radps": _flat(state.base_angvel_b_radps),
        "base_pos_w": _flat(state.base_pos_w),
    }
