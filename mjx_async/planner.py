"""Sparse three-keypoint planner commands (paper Sec. IV, eqs. 1-3, and Appendix B).

At a planning time ``t_k`` the planner emits ``H`` future waypoints of the head, left hand
and right hand, spaced ``tau_s`` apart (``t_{k,i} = t_k + (i - 1) tau``, ``i = 1..H``), as
poses in the robot's base (pelvis) frame at planning time, ``b_{t_k}``:

    T_bk_ee_ref(t_{k,i}) = T_bk_ee(t_k) * inv(T_w_ee_ref(t_k)) * T_w_ee_ref(t_{k,i})

i.e. the reference's relative motion of each keypoint, ``ee_{t_k}`` -> ``ee_{t_{k,i}}``,
composed with the robot's own keypoint pose from forward kinematics at ``t_k``. The plan
stays in ``b_{t_k}`` until the next update. Everything here is pure JAX over arrays:

* poses are ``[..., 7]`` (position m, quaternion w, x, y, z), see ``mjx_async.geometry``;
* a plan is ``[..., H, 3, 7]`` (waypoint, keypoint in ``robot.KEYPOINT_NAMES`` order).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo

# The planner's timing defaults (paper: 20 waypoints at 20 Hz, a 0.95 s horizon, updated at
# 1 Hz), defined once in the JAX-free ``mjx_async.planner_timing``.
from mjx_async.planner_timing import HORIZON as HORIZON
from mjx_async.planner_timing import TAU_S as TAU_S
from mjx_async.planner_timing import UPDATE_RATE_HZ as UPDATE_RATE_HZ
from mjx_async.planner_timing import WAYPOINT_RATE_HZ as WAYPOINT_RATE_HZ


def waypoint_times_s(t_k_s: ArrayLike, horizon: int, tau_s: float) -> Array:
    """``t_{k,i} = t_k + (i - 1) tau`` for ``i = 1..H``: ``[..., H]``."""
    return jnp.asarray(t_k_s)[..., None] + tau_s * jnp.arange(horizon)


def plan_in_base_frame(
    ref_kp_pose_w: ArrayLike, ref_kp_pose_w_tk: ArrayLike, robot_kp_pose_b_tk: ArrayLike
) -> Array:
    """Eq. (2): the planner command ``T_k`` in the planning-time base frame.

    Args:
      ref_kp_pose_w: ``[..., H, 3, 7]`` reference keypoint poses at ``t_{k,i}`` (world).
      ref_kp_pose_w_tk: ``[..., 3, 7]`` reference keypoint poses at ``t_k`` (world).
      robot_kp_pose_b_tk: ``[..., 3, 7]`` the robot's keypoints at ``t_k`` in its own base
        frame (forward kinematics of ``q_{t_k}``).
    Returns:
      ``[..., H, 3, 7]`` ``T_bk_ee_ref(t_{k,i})``.
    """
    rel = geo.se3_relative(jnp.asarray(ref_kp_pose_w_tk)[..., None, :, :], ref_kp_pose_w)
    return geo.se3_compose(jnp.asarray(robot_kp_pose_b_tk)[..., None, :, :], rel)


def reference_plan(ref_kp_pose_w: ArrayLike, ref_root_pose_w_tk: ArrayLike) -> Array:
    """The plan of a robot that is exactly on the reference at ``t_k``.

    Then ``T_bk_ee(t_k)`` is the reference's own keypoint in its base frame and eq. (2)
    reduces to the reference keypoints expressed in the reference base frame at ``t_k``.

    Args:
      ref_kp_pose_w: ``[..., H, 3, 7]`` reference keypoint poses at ``t_{k,i}`` (world).
      ref_root_pose_w_tk: ``[..., 7]`` reference pelvis pose at ``t_k`` (world).
    Returns:
      ``[..., H, 3, 7]``.
    """
    root = jnp.asarray(ref_root_pose_w_tk)[..., None, None, :]
    return geo.se3_relative(root, ref_kp_pose_w)


def plan_time_error(ref_kp_pose_b_tk: ArrayLike, robot_kp_pose_b_tk: ArrayLike) -> Array:
    """``Delta T_k``: reference vs robot keypoints at ``t_k``, each in its own base frame.

    Args:
      ref_kp_pose_b_tk: ``[..., 3, 7]`` reference keypoints in the reference base frame.
      robot_kp_pose_b_tk: ``[..., 3, 7]`` robot keypoints in the robot base frame.
    Returns:
      ``[..., 3, 6]`` ``Log(inv(T_ref) T_robot)`` per keypoint (v, w).
    """
    return geo.se3_error(ref_kp_pose_b_tk, robot_kp_pose_b_tk)


def time_index(
    steps_since_update: ArrayLike, control_dt_s: float, tau_s: float, horizon: int
) -> Array:
    """``i_hat = floor((t - t_k) / tau)``, saturated at ``H - 1`` (stale plans).

    Computed from the integer step count with a small guard so that exact multiples
    (e.g. 5 steps of 20 ms at tau = 50 ms = 2) do not round down.
    """
    n = jnp.asarray(steps_since_update)
    raw = jnp.floor(n * (control_dt_s / tau_s) + 1e-6).astype(jnp.int32)
    return jnp.clip(raw, 0, horizon - 1)


def interpolate_plan(plan: ArrayLike, u: ArrayLike) -> Array:
    """Appendix B: the cached plan at the continuous index ``u`` (lerp + slerp).

    Args:
      plan: ``[..., H, K, 7]`` cached waypoints.
      u: ``[...]`` continuous index; clipped to ``[0, H - 1]``.
    Returns:
      ``[..., K, 7]`` poses between waypoints ``floor(u)`` and ``min(floor(u) + 1, H - 1)``.
    """
    plan = jnp.asarray(plan)
    horizon = plan.shape[-3]
    u = jnp.clip(jnp.asarray(u, dtype=plan.dtype), 0.0, horizon - 1.0)
    lo = jnp.floor(u).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, horizon - 1)
    alpha = u - lo
    take = lambda idx: jnp.take_along_axis(  # noqa: E731
        plan, idx[..., None, None, None], axis=-3
    )[..., 0, :, :]
    a, b = take(lo), take(hi)
    return geo.se3_interpolate(a, b, jnp.broadcast_to(alpha[..., None], a.shape[:-1]))


def continuous_index(
    steps_since_update: ArrayLike, control_dt_s: float, waypoint_rate_hz: float, horizon: int
) -> Array:
    """``u_t = clip(n_t * dt * nu, 0, H - 1)`` (Appendix B; ``nu = waypoint_rate_hz``)."""
    n = jnp.asarray(steps_since_update)
    return jnp.clip(n * control_dt_s * waypoint_rate_hz, 0.0, horizon - 1.0)
