"""Typed pytrees of the tracking envs: constants, robot snapshot, metrics, env state.

Reward, observation and termination terms read ``RobotState`` (quantities derived from the
MJX data once per step), the reference ``MotionFrame`` and the ``PlanCache``, never the raw
MJX data, so each term can be evaluated by hand on small arrays.
"""

from __future__ import annotations

from typing import Any

from jax import Array

from mjx_async.envs.plan_cache import PlanCache
from mjx_async.motion.bank import MotionFrame
from mjx_async.planner_timing import HORIZON, WAYPOINT_RATE_HZ
from mjx_async.pytree import pytree_dataclass, static_field


@pytree_dataclass
class EnvConstants:
    """Per-env constants the terms need (numpy/JAX arrays, never changed).

    Attributes:
      joint_range_rad: [29, 2] lower / upper joint limits.
      torque_limit_nm: [29] actuator force limits.
      default_joint_pos_rad: [29] nominal pose (the action offset).
      control_dt_s: control period (s), static.
      waypoint_rate_hz: plan waypoint rate ``nu`` (Hz), static.
      horizon: plan length ``H``, static.
      upper_body_joints: indices into the 29 joints of the 17 upper-body joints
        (``robot.UPPER_BODY_JOINT_NAMES``), static; read by the ASYNC-CA joint reward.
    """

    joint_range_rad: Array
    torque_limit_nm: Array
    default_joint_pos_rad: Array
    control_dt_s: float = static_field(default=0.02)
    waypoint_rate_hz: float = static_field(default=WAYPOINT_RATE_HZ)
    horizon: int = static_field(default=HORIZON)
    upper_body_joints: tuple[int, ...] = static_field(default=())


@pytree_dataclass
class RobotState:
    """The simulated robot after a step, in the frames the terms use.

    Attributes:
      root_pose_w: [7] pelvis pose (world).
      root_linvel_w: [3] pelvis linear velocity (world, m/s).
      root_angvel_b: [3] pelvis angular velocity (pelvis frame, rad/s).
      projected_gravity_b: [3] unit gravity direction in the pelvis frame.
      joint_pos: [29] (rad). joint_vel: [29] (rad/s). joint_torque: [29] actuator force (N m).
      keypoint_pose_w: [3, 7] head / left hand / right hand (world).
      body_pos_w: [B, 3]. body_quat_w: [B, 4]. body_linvel_w: [B, 3]. body_angvel_w: [B, 3]:
        every body but the world, model order (as in the motion bank).
      foot_pos_w: [2, 3] left / right foot sole sites (world).
    """

    root_pose_w: Array
    root_linvel_w: Array
    root_angvel_b: Array
    projected_gravity_b: Array
    joint_pos: Array
    joint_vel: Array
    joint_torque: Array
    keypoint_pose_w: Array
    body_pos_w: Array
    body_quat_w: Array
    body_linvel_w: Array
    body_angvel_w: Array
    foot_pos_w: Array


@pytree_dataclass
class Metrics:
    """Per-step diagnostics (paper Sec. VI-A).

    Attributes:
      planning_pos_err_m: [] mean keypoint position error in ``b_{t_k}`` vs the plan at
        ``i_hat`` (eq. 11, the ``Pos_1s`` ingredient).
      planning_rot_err_rad: [] mean keypoint rotation error, same frames.
      local_pos_err_m: [] mean keypoint position error, each in its own root frame.
      local_rot_err_rad: [] mean keypoint rotation error, root-relative.
      joint_limit_margin: [] 5th percentile over joints of the normalized limit margin.
      fallen: [] bool, pelvis below the fall height.
      planning_linvel_err: [] mean keypoint linear velocity error in ``b_{t_k}`` (m/s),
        ``LinVel_1s``'s ingredient; planning_angvel_err: [] angular (rad/s).
      local_linvel_err: [] mean root-relative keypoint linear velocity error (m/s),
        ``LinVel_loc``'s ingredient; local_angvel_err: [] angular (rad/s).

    The velocity errors are finite differences over the step that produced the state,
    defined as in ``mjx_async.eval.rollout`` (``envs.rewards.planning_frame_velocity_error``,
    ``local_velocity_error``): the robot's keypoints at the previous and current step in
    the tracked plan's ``b_{t_k}`` against the cached plan at ``u(n - 1)``, ``u(n)``; and
    root-relative robot vs reference keypoints. They are 0 in a reset state (no step yet).
    """

    planning_pos_err_m: Array
    planning_rot_err_rad: Array
    local_pos_err_m: Array
    local_rot_err_rad: Array
    joint_limit_margin: Array
    fallen: Array
    planning_linvel_err: Array
    planning_angvel_err: Array
    local_linvel_err: Array
    local_angvel_err: Array


@pytree_dataclass
class EstimatorTarget:
    """Targets of the student's auxiliary head (paper Sec. IV-B-2).

    Attributes:
      drift_pos: [3] position of ``b_t`` in ``b_{t_k}`` (m).
      drift_rot6d: [6] rotation of ``b_t`` in ``b_{t_k}`` (6-D, ``geometry.rot6d_from_quat``).
      base_height_m: [] pelvis height (m).
    """

    drift_pos: Array
    drift_rot6d: Array
    base_height_m: Array


@pytree_dataclass
class PaceState:
    """The paced reference clock of one episode (``EnvConfig.pace``).

    Attributes:
      pace: [] float32 reference seconds per control second.
      clip_time_s: [] float32 the reference clip's time now (s from its first frame);
        ``EnvState.frame_idx`` is the frame at or before it.
    """

    pace: Array
    clip_time_s: Array


@pytree_dataclass
class EnvState:
    """The full state of one tracking env (leading batch dims under vmap).

    Attributes:
      data: the MJX physics data.
      robot: ``RobotState`` derived from ``data``.
      ref: the reference ``MotionFrame`` at the current frame.
      clip_idx: [] int32 clip in the bank. frame_idx: [] int32 current frame of the clip.
      step_count: [] int32 control steps since reset.
      cache: the asynchronous ``PlanCache``.
      prop_history: [L, P] past proprioception, oldest first.
      action_history: [L, A] past actions, oldest first.
      last_action: [A] the action applied in the step that produced this state.
      key: PRNG key for the next step.
      obs: [O] the configured observation (student or teacher).
      teacher_obs: [O_teacher] the teacher observation (for distillation).
      final_obs: [O] the observation of the finished state before an auto-reset (equals
        ``obs`` when no reset happened); bootstraps truncated episodes.
      estimator: ``EstimatorTarget`` (frame drift and height).
      reward: [] total reward of the step.
      reward_terms: name -> [] weighted term (logged as ``reward/<name>``).
      terminated: [] bool failure. truncated: [] bool clip end / time limit.
      termination_terms: name -> [] bool, which active termination terms fired at this
        step (their OR is ``terminated``; all False in a reset state).
      metrics: ``Metrics``.
      domain: ``randomization.DomainParams`` of this episode, ``None`` when domain
        randomization is off.
      guide: ``guidance.GuidanceRef`` of ``cache``'s plan (ASYNC-CA), ``None`` in envs
        without guidance.
      reward_groups: group name -> [] reward of the step's group (the sum of its
        weighted terms) in an env whose reward is a ``config.GroupedRewardConfig`` (the
        Decoupled baseline; ``reward`` is their sum), ``None`` otherwise.
      pace: ``PaceState`` of an env with a pace (``EnvConfig.pace``), else ``None``.
    """

    data: Any
    robot: RobotState
    ref: MotionFrame
    clip_idx: Array
    frame_idx: Array
    step_count: Array
    cache: PlanCache
    prop_history: Array
    action_history: Array
    last_action: Array
    key: Array
    obs: Array
    teacher_obs: Array
    final_obs: Array
    estimator: EstimatorTarget
    reward: Array
    reward_terms: dict[str, Array]
    terminated: Array
    truncated: Array
    termination_terms: dict[str, Array]
    metrics: Metrics
    domain: Any = None
    guide: Any = None
    reward_groups: Any = None
    pace: PaceState | None = None

    @property
    def done(self) -> Array:
        return self.terminated | self.truncated
