"""Completion of one sparse plan: mink differential IK rolled over the horizon.

Paper Appendix A, with mink's differential-IK QP in place of OCS2. At planning time
``t_k`` the plan ``T_k`` holds ``H`` waypoints of the head, left hand and right hand
(``[H, 3, 7]``, spacing ``tau``) in the planning-time base frame ``b_{t_k}``. The state is
``z = [T_bk_b, q_up]`` (base pose in ``b_{t_k}``, 17 waist + arm joints) on the reduced
model of ``mpc.model`` (legs removed), starting from ``z(0) = [I, q_up(t_k)]``; the MuJoCo
world of the model *is* ``b_{t_k}``, so the plan's poses are the frame tasks' targets as
they are. The control is the generalized velocity ``nu = [xi_b, dq_up]`` (23).

Each waypoint interval is split into ``substeps`` QP steps of ``dt = tau / substeps``; step
``j`` targets the plan interpolated (lerp + slerp, Appendix B) at its end time and solves

    min_dq  sum_e |c_e (J_e dq + r_e)|^2        keypoint frame tasks (Q_e)
          + |c_q (dq_up + q_up - q_nom)|^2      posture toward the nominal upper body (Q_q)
          + |c_h (J_h dq + h_b - h_nom)|^2      base height (q_h), ``tasks.BaseHeightTask``
          + |c_R dq|^2 + lm |dq|^2              velocity damping (R)
    s.t.    joint position limits (mink ConfigurationLimit), joint and base velocity limits
            (VelocityLimit, FreeJointVelocityLimit), self-collision between the named geom
            pairs with a minimum distance (CollisionAvoidanceLimit, ``model.collision_pairs``)

and integrates ``q <- q (+) dq`` (``Configuration.integrate_inplace``). The joint-limit and
collision barriers of the paper become mink's linearized hard inequalities, with mink's
``bound_relaxation`` as the optional relaxation (``MpcConfig.collision_bound_relaxation``).
The collision bound is linearized, so a fast step that slides one geom along another can
overshoot it at second order: after each step the pairs near contact are measured and a
step that brought a pair below ``min(d_before, d_min - 1 um)`` is halved (up to four times, then
dropped), so the named pairs never come closer than the minimum distance.

Receding horizon: every QP is strictly convex, so a warm start changes only the solver's
work, not the answer. The primal start of step ``j`` is the previous plan's step at the
same absolute time, re-expressed in ``b_{t_k}`` (its base linear velocity, which MuJoCo
keeps in the world frame, is rotated by the previous solution's base orientation at
``t_k``), else this plan's previous step.

The output ``Completion`` holds ``G_k`` (base poses and upper-body joints at the ``H``
waypoints), the completed keypoints, their residuals against the plan and whether each is
tracked (within ``MpcConfig.tracked_*_tol``). An unreachable plan is not an error: the
residuals stay bounded (the QP always has the feasible ``dq = 0``) and ``reachable`` is
False. A malformed plan (wrong shape, NaN/Inf, non-unit quaternions) raises ``MpcError``.
"""

from __future__ import annotations

import dataclasses
import functools

import mink
import mujoco
import numpy as np

from mjx_async import geometry_np as se3np
from mjx_async.planner_timing import TAU_S
from mjx_async.robot import KEYPOINT_NAMES, KEYPOINT_SITE_NAMES, ROOT_BODY, UPPER_BODY_JOINT_NAMES

from .config import MpcConfig, MpcError
from .model import BASE_NQ, BASE_NV, collision_groups, collision_pairs, home_upper_body, mpc_model
from .tasks import BaseHeightTask, TangentDampingTask

#: Largest accepted deviation of a plan quaternion's norm from 1 (then renormalized).
PLAN_QUAT_NORM_TOL = 1e-3
NUM_UP = len(UPPER_BODY_JOINT_NAMES)
NUM_KP = len(KEYPOINT_NAMES)
#: Slack (m) of the post-step self-collision check (below mink's own tolerances).
_COLLISION_TOL_M = 1e-6


@dataclasses.dataclass(frozen=True, eq=False)
class Completion:
    """The completed guidance ``G_k`` of one plan and how well it tracks the plan.

    Attributes:
      tau_s: waypoint spacing (s).
      substeps: QP steps per waypoint interval.
      plan_bk: [H, 3, 7] the validated plan (unit quaternions) in ``b_{t_k}``.
      base_pose_bk: [H, 7] base (pelvis) pose in ``b_{t_k}`` at each waypoint.
      q_up: [H, 17] upper-body joints (rad), ``robot.UPPER_BODY_JOINT_NAMES`` order.
      keypoint_pose_bk: [H, 3, 7] completed keypoint poses (forward kinematics of z).
      residual_pos_m: [H, 3] |p - p_ref| per waypoint and keypoint (m).
      residual_rot_rad: [H, 3] geodesic angle between completed and planned orientation.
      tracked: [H, 3] residuals within the config's tolerances.
      step_dq: [(H-1) * substeps, 23] the QP solution of every step (tangent displacement;
        base linear part in ``b_{t_k}``, angular part in the base frame).
      step_base_quat: [(H-1) * substeps + 1, 4] base orientation at the start of each step
        (and after the last).
      qp_failures: steps where the solver found no solution (the state was held).
      collision_backtracks: step halvings after a step overshot a collision bound.
      initial_clip_rad: how far ``q_up(t_k)`` was moved to lie within the joint limits.
    """

    tau_s: float
    substeps: int
    plan_bk: np.ndarray
    base_pose_bk: np.ndarray
    q_up: np.ndarray
    keypoint_pose_bk: np.ndarray
    residual_pos_m: np.ndarray
    residual_rot_rad: np.ndarray
    tracked: np.ndarray
    step_dq: np.ndarray
    step_base_quat: np.ndarray
    qp_failures: int
    collision_backtracks: int
    initial_clip_rad: float

    @property
    def horizon(self) -> int:
        return int(self.base_pose_bk.shape[0])

    @property
    def reachable(self) -> bool:
        """Every keypoint of every waypoint tracked and every QP solved."""
        return bool(np.all(self.tracked)) and self.qp_failures == 0

    @property
    def max_residual_pos_m(self) -> float:
        return float(np.max(self.residual_pos_m))

    @property
    def max_residual_rot_rad(self) -> float:
        return float(np.max(self.residual_rot_rad))

    @property
    def qpos(self) -> np.ndarray:
        """[H, 24] reduced-model qpos (base pose, upper-body joints)."""
        return np.concatenate([self.base_pose_bk, self.q_up], axis=-1)

    def summary(self) -> str:
        """One line: reachable or not, worst residuals, failures."""
        state = "reachable" if self.reachable else "NOT reachable"
        untracked = int(np.sum(~self.tracked))
        return (
            f"{state}: max residual {100 * self.max_residual_pos_m:.2f} cm / "
            f"{np.degrees(self.max_residual_rot_rad):.2f} deg, {untracked} of "
            f"{self.tracked.size} keypoint waypoints outside tolerance, "
            f"{self.qp_failures} QP failures"
        )


# --------------------------------------------------------------------------- validation


def _where(arr_name: str, idx: tuple[int, ...], shape_names: tuple[str, ...]) -> str:
    parts = ", ".join(str(i) for i in idx)
    label = ", ".join(f"{n} {i}" for n, i in zip(shape_names, idx, strict=False))
    return f"{arr_name}[{parts}] ({label})"


def validate_plan(plan_bk: np.ndarray) -> np.ndarray:
    """Check a plan and return it as float64 with unit quaternions.

    Args:
      plan_bk: ``[H, 3, 7]`` waypoints (head, left hand, right hand), H >= 2.
    Raises:
      MpcError: naming the shape, or the first NaN/Inf or non-unit quaternion.
    """
    try:
        plan = np.array(plan_bk, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MpcError(f"plan: not a numeric array ({exc})") from exc
    if plan.ndim != 3 or plan.shape[1:] != (NUM_KP, 7) or plan.shape[0] < 2:
        raise MpcError(
            f"plan: expected shape [H, 3, 7] (H >= 2 waypoints of {', '.join(KEYPOINT_NAMES)}; "
            f"position + quaternion w, x, y, z), got {tuple(plan.shape)}"
        )
    bad = np.argwhere(~np.isfinite(plan))
    if bad.size:
        i, k, c = (int(v) for v in bad[0])
        raise MpcError(
            f"plan[{i}, {k}, {c}] (waypoint {i}, {KEYPOINT_NAMES[k]}) is {plan[i, k, c]}; "
            f"{len(bad)} non-finite values in the plan"
        )
    norms = np.linalg.norm(plan[..., 3:], axis=-1)
    off = np.argwhere(np.abs(norms - 1.0) > PLAN_QUAT_NORM_TOL)
    if off.size:
        i, k = (int(v) for v in off[0])
        raise MpcError(
            f"plan[{i}, {k}, 3:7] (waypoint {i}, {KEYPOINT_NAMES[k]}) is not a unit "
            f"quaternion: norm {norms[i, k]:.6f} (tolerance {PLAN_QUAT_NORM_TOL})"
        )
    plan[..., 3:] /= norms[..., None]
    return plan


def _validate_vector(value: np.ndarray, name: str, size: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MpcError(f"{name}: not a numeric array ({exc})") from exc
    if arr.shape != (size,):
        raise MpcError(f"{name}: expected shape ({size},), got {tuple(arr.shape)}")
    bad = np.nonzero(~np.isfinite(arr))[0]
    if bad.size:
        raise MpcError(f"{name}[{int(bad[0])}] is {arr[bad[0]]}")
    return arr


def _validate_scalar(value: float, name: str, positive: bool = False) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise MpcError(f"{name}: expected a number, got {value!r}") from exc
    if not np.isfinite(out) or (positive and out <= 0.0):
        rule = "finite and > 0" if positive else "finite"
        raise MpcError(f"{name}: must be {rule}, got {value!r}")
    return out


# --------------------------------------------------------------------------- solver


def _validated_inputs(
    plan_bk: np.ndarray,
    q_up_tk: np.ndarray,
    tau_s: float,
    up_b: np.ndarray | None,
    height_target_m: float,
) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
    """``PlanCompleter.complete``'s inputs checked: the plan ``[H, 3, 7]`` (unit
    quaternions), ``q_up_tk [17]``, ``tau_s > 0``, the height target and ``up_b [3]``
    (default +z; non-zero).

    Raises:
      MpcError: a malformed input (names it).
    """
    plan = validate_plan(plan_bk)
    q0 = _validate_vector(q_up_tk, "q_up_tk", NUM_UP)
    tau_s = _validate_scalar(tau_s, "tau_s", positive=True)
    height_target_m = _validate_scalar(height_target_m, "height_target_m")
    up = np.array([0.0, 0.0, 1.0]) if up_b is None else _validate_vector(up_b, "up_b", 3)
    if np.linalg.norm(up) < 1e-6:
        raise MpcError(f"up_b: must be a non-zero direction, got {up}")
    return plan, q0, tau_s, height_target_m, up


@dataclasses.dataclass
class _Rollout:
    """What ``PlanCompleter._roll_out`` records (``H`` waypoints, ``S`` QP steps).

    Attributes:
      base_pose: [H, 7] base pose in ``b_{t_k}``. q_up: [H, 17] joints (rad).
      kp_pose: [H, 3, 7] keypoint poses. step_dq: [S, 23] each step's displacement.
      step_quat: [S + 1, 4] base orientation at the start of each step (and after the last).
      qp_failures, collision_backtracks: counts over the steps.
    """

    base_pose: np.ndarray
    q_up: np.ndarray
    kp_pose: np.ndarray
    step_dq: np.ndarray
    step_quat: np.ndarray
    qp_failures: int = 0
    collision_backtracks: int = 0


class PlanCompleter:
    """mink tasks and limits on the reduced G1 model, reused across plans.

    One instance per process (not thread-safe: it owns a ``mink.Configuration``).

    Args:
      config: weights and limits.
    """

    def __init__(self, config: MpcConfig | None = None) -> None:
        self.config = config = MpcConfig() if config is None else config
        self.model = model = mpc_model()
        self.configuration = mink.Configuration(model, self._identity_qpos(home_upper_body()))
        self.site_ids = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in KEYPOINT_SITE_NAMES]
        )
        self.frame_tasks = [
            mink.FrameTask(site, "site", pos_cost, rot_cost)
            for site, pos_cost, rot_cost in zip(
                KEYPOINT_SITE_NAMES,
                config.keypoint_position_cost,
                config.keypoint_orientation_cost,
                strict=True,
            )
        ]
        posture_cost = np.zeros(model.nv)
        speeds: dict[str, float] = {}
        for j, name in enumerate(UPPER_BODY_JOINT_NAMES):
            waist = name.startswith("waist_")
            posture_cost[BASE_NV + j] = (
                config.posture_cost_waist if waist else config.posture_cost_arms
            )
            speeds[name] = config.max_waist_speed_rad_s if waist else config.max_arm_speed_rad_s
        self.posture_task = mink.PostureTask(model, posture_cost)
        self.height_task = BaseHeightTask(model, ROOT_BODY, config.base_height_cost)
        damping = np.concatenate(
            [
                np.full(3, config.base_linear_damping),
                np.full(3, config.base_angular_damping),
                np.full(NUM_UP, config.joint_damping),
            ]
        )
        self.damping_task = TangentDampingTask(damping)
        self.tasks: list[mink.Task] = [
            *self.frame_tasks,
            self.posture_task,
            self.height_task,
            self.damping_task,
        ]
        self.joint_limit = mink.ConfigurationLimit(model, gain=config.joint_limit_gain)
        self.limits: list[mink.Limit] = [
            self.joint_limit,
            mink.VelocityLimit(model, speeds),
            mink.FreeJointVelocityLimit(
                model,
                max_linear_velocity=config.max_base_linear_speed_m_s,
                max_angular_velocity=config.max_base_angular_speed_rad_s,
            ),
        ]
        self.collision_limit: mink.CollisionAvoidanceLimit | None = None
        if config.self_collision:
            self.collision_limit = mink.CollisionAvoidanceLimit(
                model,
                collision_groups(),
                minimum_distance_from_collisions=config.collision_min_distance_m,
                collision_detection_distance=config.collision_detection_distance_m,
                bound_relaxation=config.collision_bound_relaxation,
            )
            self.limits.append(self.collision_limit)
        self.joint_range = model.jnt_range[1:].copy()
        self._pair_ids = np.array(
            [
                [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in pair]
                for pair in collision_pairs()
            ]
        )
        self._pair_rbound = model.geom_rbound[self._pair_ids].sum(axis=-1)
        self._scratch = mujoco.MjData(model)
        self._fromto = np.empty(6)

    @staticmethod
    def _identity_qpos(q_up: np.ndarray) -> np.ndarray:
        qpos = np.zeros(BASE_NQ + NUM_UP)
        qpos[3] = 1.0
        qpos[BASE_NQ:] = q_up
        return qpos

    # ------------------------------------------------------------------ helpers

    def keypoint_poses(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """``[3, 7]`` keypoint site poses of the current (or given) data, world = b_tk."""
        data = self.configuration.data if data is None else data
        out = np.empty((NUM_KP, 7))
        for k, sid in enumerate(self.site_ids):
            out[k, :3] = data.site_xpos[sid]
            mujoco.mju_mat2Quat(out[k, 3:], data.site_xmat[sid])
        return out

    def forward_keypoints(self, qpos: np.ndarray) -> np.ndarray:
        """``[..., 3, 7]`` keypoint poses of reduced qpos ``[..., 24]`` (scratch data)."""
        qpos = np.asarray(qpos, dtype=np.float64)
        flat = qpos.reshape(-1, qpos.shape[-1])
        out = np.empty((flat.shape[0], NUM_KP, 7))
        for n, q in enumerate(flat):
            self._scratch.qpos[:] = q
            mujoco.mj_kinematics(self.model, self._scratch)
            out[n] = self.keypoint_poses(self._scratch)
        return out.reshape(*qpos.shape[:-1], NUM_KP, 7)

    def pair_distances(self, qpos: np.ndarray, max_distance_m: float = 1.0) -> np.ndarray:
        """``[..., 40]`` signed distances (m) of ``model.collision_pairs()`` at qpos ``[..., 24]``.

        Distances above ``max_distance_m`` are reported as ``max_distance_m``.
        """
        qpos = np.asarray(qpos, dtype=np.float64)
        flat = qpos.reshape(-1, qpos.shape[-1])
        out = np.empty((flat.shape[0], len(self._pair_ids)))
        for n, q in enumerate(flat):
            self._scratch.qpos[:] = q
            mujoco.mj_kinematics(self.model, self._scratch)
            for p, (a, b) in enumerate(self._pair_ids):
                out[n, p] = mujoco.mj_geomDistance(
                    self.model, self._scratch, int(a), int(b), max_distance_m, self._fromto
                )
        return out.reshape(*qpos.shape[:-1], len(self._pair_ids))

    # ------------------------------------------------------------------ completion

    def complete(
        self,
        plan_bk: np.ndarray,
        q_up_tk: np.ndarray,
        *,
        tau_s: float = TAU_S,
        up_b: np.ndarray | None = None,
        height_target_m: float = 0.0,
        previous: Completion | None = None,
        previous_offset_s: float | None = None,
    ) -> Completion:
        """Complete one plan.

        Args:
          plan_bk: ``[H, 3, 7]`` sparse plan in ``b_{t_k}`` (head, left hand, right hand).
          q_up_tk: ``[17]`` upper-body joints at ``t_k`` (clipped into the joint limits).
          tau_s: waypoint spacing (s; default ``planner_timing.TAU_S``).
          up_b: ``[3]`` world up in ``b_{t_k}`` (minus the projected gravity); default
            the base z axis.
          height_target_m: base height change to aim for, along ``up_b`` (m); 0 keeps
            the planning-time height.
          previous: the previous plan's completion (warm start).
          previous_offset_s: ``t_k - t_{k-1}`` (s), needed with ``previous``.
        Returns:
          the ``Completion`` (never raises on an unreachable plan).
        Raises:
          MpcError: malformed inputs.
        """
        plan, q0, tau_s, height_target_m, up = _validated_inputs(
            plan_bk, q_up_tk, tau_s, up_b, height_target_m
        )
        dt = tau_s / self.config.substeps
        num_steps = (plan.shape[0] - 1) * self.config.substeps
        q_start, initial_clip = self._start(q0, height_target_m, up, dt)
        warm = self._warm_start(previous, previous_offset_s, tau_s, num_steps)
        rollout = self._roll_out(plan, q_start, dt, warm)
        return self._completion(plan, tau_s, rollout, initial_clip)

    def _start(
        self, q_up_tk: np.ndarray, height_target_m: float, up_b: np.ndarray, dt: float
    ) -> tuple[np.ndarray, float]:
        """Put the model at ``z(0) = [I, q_up(t_k)]`` (joints clipped into their limits) and
        set the posture, height and collision targets of this plan.

        Returns:
          ``[17]`` the clipped joints (rad) and how far they were clipped (rad).
        """
        cfg = self.config
        q_clipped = np.clip(q_up_tk, self.joint_range[:, 0], self.joint_range[:, 1])
        initial_clip = float(np.max(np.abs(q_clipped - q_up_tk)))
        self.configuration.update(self._identity_qpos(q_clipped))
        nominal = q_clipped if cfg.posture_reference == "initial" else home_upper_body()
        self.posture_task.set_target(self._identity_qpos(nominal))
        self.height_task.set_target(height_target_m, up_b)
        if self.collision_limit is not None:
            # mink bounds a step's displacement G dq by gain * (d - d_min) / dt: scale the
            # gain by dt so that one step closes at most the configured fraction of the gap.
            self.collision_limit.gain = cfg.collision_gap_fraction * dt
        return q_clipped, initial_clip

    def _roll_out(
        self,
        plan: np.ndarray,
        q_start: np.ndarray,
        dt: float,
        warm: list[np.ndarray | None] | None,
    ) -> _Rollout:
        """Run the ``(H - 1) * substeps`` QP steps from the started state (``_start``),
        recording the state at every waypoint and every step's solution.

        Args:
          plan: ``[H, 3, 7]`` the validated plan in ``b_{t_k}``.
          q_start: ``[17]`` the (clipped) joints at ``t_k`` (rad).
          dt: QP step (s), ``tau / substeps``.
          warm: per-step primal starts (``_warm_start``) or None.
        """
        substeps = self.config.substeps
        horizon = plan.shape[0]
        num_steps = (horizon - 1) * substeps
        out = _Rollout(
            base_pose=np.empty((horizon, 7)),
            q_up=np.empty((horizon, NUM_UP)),
            kp_pose=np.empty((horizon, NUM_KP, 7)),
            step_dq=np.zeros((num_steps, self.model.nv)),
            step_quat=np.empty((num_steps + 1, 4)),
        )
        out.base_pose[0] = self._identity_qpos(q_start)[:7]
        out.q_up[0] = q_start
        out.kp_pose[0] = self.keypoint_poses()
        last_dq: np.ndarray | None = None
        data = self.configuration.data
        for j in range(num_steps):
            out.step_quat[j] = data.qpos[3:7]
            initvals = warm[j] if warm is not None and warm[j] is not None else last_dq
            dq, failed, cuts = self._qp_step(plan, j, dt, initvals)
            out.qp_failures += failed
            out.collision_backtracks += cuts
            out.step_dq[j] = dq
            last_dq = dq
            if (j + 1) % substeps == 0:
                i = (j + 1) // substeps
                out.base_pose[i] = data.qpos[:7]
                out.q_up[i] = data.qpos[BASE_NQ:]
                out.kp_pose[i] = self.keypoint_poses()
        out.step_quat[num_steps] = data.qpos[3:7]
        return out

    def _qp_step(
        self, plan: np.ndarray, step: int, dt: float, initvals: np.ndarray | None
    ) -> tuple[np.ndarray, int, int]:
        """One QP step toward the plan interpolated at the step's end time, integrated in
        place (held on a solver failure, backtracked on a collision overshoot).

        Returns:
          ``[23]`` the step's tangent displacement ``velocity * dt``, 1 if the solver found
          no solution (else 0), and the step halvings of the collision backtrack.
        """
        cfg = self.config
        configuration = self.configuration
        target = se3np.interpolate_waypoints(plan, (step + 1) / cfg.substeps)
        for task, pose in zip(self.frame_tasks, target, strict=True):
            task.set_target(mink.SE3(wxyz_xyz=np.concatenate([pose[3:], pose[:3]])))
        failed = 0
        try:
            velocity = mink.solve_ik(
                configuration,
                self.tasks,
                dt,
                cfg.solver,
                damping=cfg.lm_damping,
                limits=self.limits,
                initvals=initvals if cfg.warm_start else None,
            )
        except mink.NoSolutionFound:
            failed = 1
            velocity = np.zeros(self.model.nv)
        qpos_before = configuration.data.qpos.copy()
        configuration.integrate_inplace(velocity, dt)
        cuts = 0
        if self.collision_limit is not None and self._collision_violated(qpos_before):
            velocity, cuts = self._backtrack(qpos_before, velocity, dt)
        return velocity * dt, failed, cuts

    def _completion(
        self, plan: np.ndarray, tau_s: float, rollout: _Rollout, initial_clip: float
    ) -> Completion:
        """The ``Completion`` of a rollout: residuals against the plan and what is tracked."""
        cfg = self.config
        res_pos, res_rot = se3np.pose_residuals(plan, rollout.kp_pose)
        tracked = (res_pos <= cfg.tracked_position_tol_m) & (
            res_rot <= cfg.tracked_rotation_tol_rad
        )
        return Completion(
            tau_s=tau_s,
            substeps=cfg.substeps,
            plan_bk=plan,
            base_pose_bk=rollout.base_pose,
            q_up=rollout.q_up,
            keypoint_pose_bk=rollout.kp_pose,
            residual_pos_m=res_pos,
            residual_rot_rad=res_rot,
            tracked=tracked,
            step_dq=rollout.step_dq,
            step_base_quat=rollout.step_quat,
            qp_failures=rollout.qp_failures,
            collision_backtracks=rollout.collision_backtracks,
            initial_clip_rad=initial_clip,
        )

    def _collision_violated(self, qpos_before: np.ndarray) -> bool:
        """Did the last step bring a named pair below ``min(d_before, d_min - 1 um)``?

        mink's collision limit is a linearization: a large step that slides one geom along
        another can overshoot it at second order. Only pairs whose bounding spheres are
        within the detection distance are measured; ``d_before`` is computed only when a
        pair is below ``d_min``.
        """
        cfg = self.config
        data = self.configuration.data
        ids = self._pair_ids
        gap = np.linalg.norm(data.geom_xpos[ids[:, 0]] - data.geom_xpos[ids[:, 1]], axis=-1)
        near = np.nonzero(gap - self._pair_rbound <= cfg.collision_detection_distance_m)[0]
        floor = cfg.collision_min_distance_m - _COLLISION_TOL_M
        before: np.ndarray | None = None
        for p in near:
            a, b = int(ids[p, 0]), int(ids[p, 1])
            d = mujoco.mj_geomDistance(
                self.model, data, a, b, cfg.collision_detection_distance_m, self._fromto
            )
            if d >= floor:
                continue
            if before is None:
                self._scratch.qpos[:] = qpos_before
                mujoco.mj_kinematics(self.model, self._scratch)
                before = np.full(len(ids), np.inf)
            if not np.isfinite(before[p]):
                before[p] = mujoco.mj_geomDistance(
                    self.model,
                    self._scratch,
                    a,
                    b,
                    cfg.collision_detection_distance_m,
                    self._fromto,
                )
            # A pair that started inside d_min may not get closer than it was (up to noise).
            if d < min(floor, before[p] - 1e-7):
                return True
        return False

    def _backtrack(
        self, qpos_before: np.ndarray, velocity: np.ndarray, dt: float
    ) -> tuple[np.ndarray, int]:
        """Halve the step until no named pair overshoots (zero step as the last resort)."""
        configuration = self.configuration
        for cut, scale in enumerate((0.5, 0.25, 0.125, 0.0625), start=1):
            configuration.data.qpos[:] = qpos_before
            configuration.integrate_inplace(velocity * scale, dt)
            if not self._collision_violated(qpos_before):
                return velocity * scale, cut
        configuration.update(qpos_before)
        return np.zeros_like(velocity), 5

    def _warm_start(
        self,
        previous: Completion | None,
        offset_s: float | None,
        tau_s: float,
        num_steps: int,
    ) -> list[np.ndarray | None] | None:
        """Per-step primal starts from the previous plan's solution (None where absent)."""
        if previous is None or not self.config.warm_start:
            return None
        if offset_s is None:
            raise MpcError("previous_offset_s: required with previous= (t_k - t_{k-1}, s)")
        offset_s = _validate_scalar(offset_s, "previous_offset_s")
        if previous.substeps != self.config.substeps or abs(previous.tau_s - tau_s) > 1e-9:
            return None
        dt = tau_s / self.config.substeps
        shift = round(offset_s / dt)
        if shift < 0 or abs(shift * dt - offset_s) > 1e-6 * max(1.0, offset_s):
            return None
        prev_steps = previous.step_dq.shape[0]
        if shift >= prev_steps:
            return None
        # The new world frame b_{t_k} in the previous one: the previous solution's base at t_k.
        rot = previous.step_base_quat[shift]
        inv = se3np.quat_conj(rot)
        out: list[np.ndarray | None] = [None] * num_steps
        for j in range(min(num_steps, prev_steps - shift)):
            dq = previous.step_dq[j + shift].copy()
            dq[:3] = se3np.quat_rotate(inv, dq[:3])
            out[j] = dq
        return out


@functools.lru_cache(maxsize=4)
def plan_completer(config: MpcConfig | None = None) -> PlanCompleter:
    """The per-process ``PlanCompleter`` of a config (built on first use)."""
    return PlanCompleter(config)


def complete_plan(
    plan_bk: np.ndarray,
    q_up_tk: np.ndarray,
    config: MpcConfig | None = None,
    **kwargs,
) -> Completion:
    """``plan_completer(config).complete(plan_bk, q_up_tk, **kwargs)``."""
    return plan_completer(config).complete(plan_bk, q_up_tk, **kwargs)
