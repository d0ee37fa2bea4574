"""Reward terms as small pure functions, and the per-step tracking metrics.

Every term has the signature ``fn(consts, before, after, params) -> []``:

* ``consts``: ``EnvConstants``;
* ``before`` / ``after``: the env state before and after the step; a term reads only their
  ``robot`` (``RobotState``), ``ref`` (``MotionFrame`` at the state's frame), ``cache``
  (``PlanCache``) and ``last_action`` fields, so any object with those fields works;
* ``params``: the term's ``RewardTerm.params`` as a dict.

The env multiplies each term by its weight (``RewardConfig``), logs it as
``reward/<name>`` and sums them. ``after.cache`` is the cache the step's action was chosen
against, advanced by one step but not yet refreshed by a planner update of this step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async import planner
from mjx_async.envs.plan_cache import PlanCache, cached_reference

RewardFn = Callable[[Any, Any, Any, Mapping[str, float]], Array]

#: Appendix B defaults.
TRACK_3PT_DEFAULTS: dict[str, float] = {"w_p": 40.0, "w_R": 40.0, "sigma_p": 0.05, "sigma_R": 0.3}


# --------------------------------------------------------------------------- 3-keypoint


def three_point_errors(ref_pose: ArrayLike, robot_pose: ArrayLike) -> tuple[Array, Array]:
    """Appendix B eqs. (ep), (eR) for keypoints in one common frame.

    Args:
      ref_pose: [..., K, 7] reference keypoint poses.
      robot_pose: [..., K, 7] robot keypoint poses, same frame.
    Returns:
      ``e_p [...]`` mean squared position error (m^2) and ``e_R [...]`` mean absolute
      rotation angle of ``q_ref q_robot^-1`` (rad).
    """
    ref_pose = jnp.asarray(ref_pose)
    robot_pose = jnp.asarray(robot_pose)
    d = geo.se3_pos(ref_pose) - geo.se3_pos(robot_pose)
    e_p = jnp.mean(jnp.sum(d * d, axis=-1), axis=-1)
    rel = geo.quat_mul(geo.se3_quat(ref_pose), geo.quat_conj(geo.se3_quat(robot_pose)))
    e_R = jnp.mean(jnp.abs(geo.quat_angle(rel)), axis=-1)
    return e_p, e_R


def track_3pt_value(
    cache: PlanCache,
    robot_kp_pose_w: ArrayLike,
    control_dt_s: float,
    waypoint_rate_hz: float,
    params: Mapping[str, float] = TRACK_3PT_DEFAULTS,
) -> Array:
    """The sliding-window pseudo-global three-keypoint reward (Appendix B, eq. r3pt).

    The cached plan is interpolated at ``u_t = clip(n_t dt nu, 0, H - 1)`` and compared with
    the robot keypoints expressed in the same planning-time base frame ``b_{t_k}``:
    ``r = dt (w_p exp(-e_p / sigma_p) + w_R exp(-e_R / sigma_R))``; zero without a valid cache.

    Args:
      cache: the plan cache (``steps_since_update`` = ``n_t``).
      robot_kp_pose_w: [3, 7] robot keypoints now (world).
      control_dt_s: ``dt``. waypoint_rate_hz: ``nu``.
      params: ``w_p``, ``w_R``, ``sigma_p``, ``sigma_R`` (missing keys take the paper values).
    """
    p = {**TRACK_3PT_DEFAULTS, **dict(params)}
    ref_bk = cached_reference(cache, control_dt_s, waypoint_rate_hz)
    robot_bk = geo.se3_relative(cache.base_pose_w[..., None, :], robot_kp_pose_w)
    e_p, e_R = three_point_errors(ref_bk, robot_bk)
    r = control_dt_s * (
        p["w_p"] * jnp.exp(-e_p / p["sigma_p"]) + p["w_R"] * jnp.exp(-e_R / p["sigma_R"])
    )
    return jnp.where(cache.valid, r, 0.0)


def track_3pt(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """Registry wrapper of ``track_3pt_value`` on ``after.cache`` and ``after.robot``."""
    del before
    return track_3pt_value(
        after.cache,
        after.robot.keypoint_pose_w,
        consts.control_dt_s,
        consts.waypoint_rate_hz,
        params,
    )


def planning_frame_error(
    cache: PlanCache, robot_kp_pose_w: ArrayLike, control_dt_s: float, tau_s: float
) -> Array:
    """Eq. (11): ``Log(inv(T_bk_ref[i_hat]) T_bk_ee(t))`` per keypoint, ``[3, 6]`` (v, w).

    ``i_hat = floor(n_t dt / tau)`` saturated at ``H - 1``; the robot keypoints are expressed
    in ``b_{t_k}`` with the (simulator-known) base pose at the update.
    """
    horizon = cache.plan_bk.shape[-3]
    i_hat = planner.time_index(cache.steps_since_update, control_dt_s, tau_s, horizon)
    ref = jnp.take(cache.plan_bk, i_hat, axis=-3)
    robot_bk = geo.se3_relative(cache.base_pose_w[..., None, :], robot_kp_pose_w)
    return geo.se3_error(ref, robot_bk)


def planning_frame_pos_rot_error(
    cache: PlanCache, robot_kp_pose_w: ArrayLike, control_dt_s: float, tau_s: float
) -> tuple[Array, Array]:
    """Mean keypoint position error (m) and angle (rad) against the plan at ``i_hat``."""
    horizon = cache.plan_bk.shape[-3]
    i_hat = planner.time_index(cache.steps_since_update, control_dt_s, tau_s, horizon)
    ref = jnp.take(cache.plan_bk, i_hat, axis=-3)
    robot_bk = geo.se3_relative(cache.base_pose_w[..., None, :], robot_kp_pose_w)
    d = geo.se3_pos(ref) - geo.se3_pos(robot_bk)
    pos = jnp.mean(jnp.linalg.norm(d, axis=-1), axis=-1)
    rot = jnp.mean(geo.quat_angle_between(geo.se3_quat(ref), geo.se3_quat(robot_bk)), axis=-1)
    return pos, rot


# --------------------------------------------------------------------------- teacher terms


def _kernel(sq_err: Array, sigma: float) -> Array:
    return jnp.exp(-sq_err / (sigma * sigma))


def _root_heading_frame(pos_w: Array, quat_w: Array) -> Array:
    return geo.heading_frame(pos_w, quat_w, keep_height=True)


def anchor_pos(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``exp(-|p_ref - p|^2 / sigma^2)`` of the pelvis position (world)."""
    d = after.ref.root_pos_w - geo.se3_pos(after.robot.root_pose_w)
    return _kernel(jnp.sum(d * d), params.get("sigma", 0.3))


def anchor_ori(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``exp(-angle^2 / sigma^2)`` of the pelvis orientation error (world)."""
    ang = geo.quat_angle_between(after.ref.root_quat_w, geo.se3_quat(after.robot.root_pose_w))
    return _kernel(ang * ang, params.get("sigma", 0.4))


def _relative_bodies(after: Any) -> tuple[Array, Array]:
    """Reference and robot body poses, each in its own pelvis heading frame: [B, 7] x 2."""
    ref_frame = _root_heading_frame(after.ref.root_pos_w, after.ref.root_quat_w)
    rob_frame = _root_heading_frame(
        geo.se3_pos(after.robot.root_pose_w), geo.se3_quat(after.robot.root_pose_w)
    )
    ref = geo.se3_relative(ref_frame[None], geo.se3(after.ref.body_pos_w, after.ref.body_quat_w))
    rob = geo.se3_relative(
        rob_frame[None], geo.se3(after.robot.body_pos_w, after.robot.body_quat_w)
    )
    return ref, rob


def body_pos(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``exp(-mean_b |p_ref,b - p_b|^2 / sigma^2)``, bodies relative to the pelvis heading."""
    ref, rob = _relative_bodies(after)
    d = geo.se3_pos(ref) - geo.se3_pos(rob)
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.get("sigma", 0.3))


def body_ori(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``exp(-mean_b angle_b^2 / sigma^2)``, bodies relative to the pelvis heading."""
    ref, rob = _relative_bodies(after)
    ang = geo.quat_angle_between(geo.se3_quat(ref), geo.se3_quat(rob))
    return _kernel(jnp.mean(ang * ang), params.get("sigma", 0.4))


def body_linvel(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``exp(-mean_b |v_ref,b - v_b|^2 / sigma^2)`` (world frame)."""
    d = after.ref.body_linvel_w - after.robot.body_linvel_w
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.get("sigma", 1.0))


def body_angvel(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``exp(-mean_b |w_ref,b - w_b|^2 / sigma^2)`` (world frame)."""
    d = after.ref.body_angvel_w - after.robot.body_angvel_w
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.get("sigma", 3.14))


# --------------------------------------------------------------------------- penalties


def action_rate(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``|a_t - a_{t-1}|^2`` (use a negative weight)."""
    d = after.last_action - before.last_action
    return jnp.sum(d * d)


def joint_limit_violation(
    joint_pos: ArrayLike, joint_range_rad: ArrayLike, soft_fraction: float = 1.0
) -> Array:
    """Sum over joints of the distance (rad) outside the soft limits.

    The soft range keeps the middle ``soft_fraction`` of each ``[lo, hi]`` interval.
    """
    q = jnp.asarray(joint_pos)
    rng = jnp.asarray(joint_range_rad)
    mid = 0.5 * (rng[..., 0] + rng[..., 1])
    half = 0.5 * (rng[..., 1] - rng[..., 0]) * soft_fraction
    below = jnp.maximum(mid - half - q, 0.0)
    above = jnp.maximum(q - (mid + half), 0.0)
    return jnp.sum(below + above, axis=-1)


def joint_limit(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``joint_limit_violation`` of the joint positions (use a negative weight)."""
    return joint_limit_violation(
        after.robot.joint_pos, consts.joint_range_rad, params.get("soft_fraction", 1.0)
    )


def torque(consts: Any, before: Any, after: Any, params: Mapping[str, float]) -> Array:
    """``sum_j (tau_j / tau_max,j)^2`` (use a negative weight)."""
    r = after.robot.joint_torque / consts.torque_limit_nm
    return jnp.sum(r * r)


#: name -> reward term function.
REWARD_TERMS: dict[str, RewardFn] = {
    "track_3pt": track_3pt,
    "anchor_pos": anchor_pos,
    "anchor_ori": anchor_ori,
    "body_pos": body_pos,
    "body_ori": body_ori,
    "body_linvel": body_linvel,
    "body_angvel": body_angvel,
    "action_rate": action_rate,
    "joint_limit": joint_limit,
    "torque": torque,
}


def joint_limit_margin(joint_pos: ArrayLike, joint_range_rad: ArrayLike) -> Array:
    """Paper Sec. VI-A: 5th percentile over joints of ``min(q - l, u - q) / (u - l)``."""
    q = jnp.asarray(joint_pos)
    rng = jnp.asarray(joint_range_rad)
    m = jnp.minimum(q - rng[..., 0], rng[..., 1] - q) / (rng[..., 1] - rng[..., 0])
    return jnp.percentile(m, 5.0, axis=-1)


def local_keypoint_error(
    ref_root_pose_w: ArrayLike,
    ref_kp_pose_w: ArrayLike,
    robot_root_pose_w: ArrayLike,
    robot_kp_pose_w: ArrayLike,
) -> tuple[Array, Array]:
    """Root-relative keypoint errors: mean position error (m) and mean angle (rad)."""
    ref = geo.se3_relative(jnp.asarray(ref_root_pose_w)[..., None, :], ref_kp_pose_w)
    rob = geo.se3_relative(jnp.asarray(robot_root_pose_w)[..., None, :], robot_kp_pose_w)
    d = geo.se3_pos(ref) - geo.se3_pos(rob)
    pos = jnp.mean(jnp.linalg.norm(d, axis=-1), axis=-1)
    rot = jnp.mean(geo.quat_angle_between(geo.se3_quat(ref), geo.se3_quat(rob)), axis=-1)
    return pos, rot
