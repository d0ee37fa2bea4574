"""The asynchronous reference cache (paper eqs. 1-3, Appendix B) as a pure pytree.

At an update (planning time ``t_k``) the cache stores

* ``plan_bk [H, 3, 7]``: the plan ``T_k`` in the robot's base frame at ``t_k`` (eq. 2):
  the reference's keypoint motion ``ee_{t_k} -> ee_{t_{k,i}}`` composed with the robot's own
  keypoints in its base frame (``mjx_async.planner.plan_in_base_frame``);
* ``plan_error [3, 6]``: ``Delta T_k``, reference vs robot keypoints at ``t_k``, each in its
  own base frame (``mjx_async.planner.plan_time_error``);
* ``base_pose_w [7]``: the robot's base pose ``b_{t_k}`` in the world (for rewards,
  metrics and the frame-drift target; never observed by the student);
* ``frame_pg_w [7]``: the pseudo-global frame, robot root position and heading (yaw only)
  at the update;
* the step counters and a ``valid`` flag;
* ``index_rate``, only in an env with a pace (``EnvConfig.pace``): the time index's
  progression in plan steps per control step (``None``: 1).

``advance_cache`` counts one control step. ``planner_tick`` decides whether a scheduled
update happens now (and whether it is dropped) and applies it; a dropped update keeps the
stale plan, so the time index keeps growing and saturates at ``H - 1``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async import planner
from mjx_async.motion.bank import MotionBank, frame_interval
from mjx_async.pytree import pytree_dataclass


@pytree_dataclass
class PlanCache:
    """The cached sparse plan of one env (leading batch dims under vmap).

    Attributes:
      plan_bk: [H, 3, 7] keypoint waypoints in ``b_{t_k}`` (head, left hand, right hand).
      plan_error: [3, 6] ``Delta T_k`` = Log(inv(T_ref) T_robot) per keypoint at ``t_k``.
      steps_since_update: [] int32 control steps since ``t_k`` (``n_t``).
      steps_to_next_update: [] int32 control steps until the next scheduled update.
      frame_pg_w: [7] pseudo-global frame (root position, heading-only rotation) at ``t_k``.
      base_pose_w: [7] robot base pose ``b_{t_k}`` in the world.
      valid: [] bool, a plan has been received.
      index_rate: [] float32 plan seconds per control second (the episode's pace), or
        ``None`` (1: an env without a pace; the pytree then has no such leaf).
    """

    plan_bk: Array
    plan_error: Array
    steps_since_update: Array
    steps_to_next_update: Array
    frame_pg_w: Array
    base_pose_w: Array
    valid: Array
    index_rate: Array | None = None


def plan_steps(cache: PlanCache, offset: ArrayLike = 0) -> Array:
    """Plan time since ``t_k`` in control steps, ``(n_t + offset) * index_rate``: what every
    time index (``i_hat``, the continuous ``u_t``) is computed from. ``[]``, int32 without
    an index rate, float32 with one."""
    n = cache.steps_since_update + jnp.asarray(offset, jnp.int32)
    if cache.index_rate is None:
        return n
    return n.astype(jnp.float32) * cache.index_rate


def empty_cache(horizon: int, num_keypoints: int = 3) -> PlanCache:
    """An invalid cache of identity poses (no plan received yet)."""
    return PlanCache(
        plan_bk=geo.se3_identity((horizon, num_keypoints)),
        plan_error=jnp.zeros((num_keypoints, 6), jnp.float32),
        steps_since_update=jnp.zeros((), jnp.int32),
        steps_to_next_update=jnp.zeros((), jnp.int32),
        frame_pg_w=geo.se3_identity(()),
        base_pose_w=geo.se3_identity(()),
        valid=jnp.zeros((), bool),
    )


def update_cache(
    ref_kp_pose_w_future: ArrayLike,
    ref_kp_pose_w_tk: ArrayLike,
    ref_root_pose_w_tk: ArrayLike,
    robot_root_pose_w: ArrayLike,
    robot_kp_pose_w: ArrayLike,
    steps_to_next_update: ArrayLike,
    steps_since_update: ArrayLike = 0,
    index_rate: ArrayLike | None = None,
) -> PlanCache:
    """A fresh cache at planning time ``t_k`` (eqs. 1-3).

    Args:
      ref_kp_pose_w_future: [H, 3, 7] reference keypoints at ``t_{k,i}`` (world).
      ref_kp_pose_w_tk: [3, 7] reference keypoints at ``t_k`` (world).
      ref_root_pose_w_tk: [7] reference pelvis at ``t_k`` (world).
      robot_root_pose_w: [7] robot pelvis now (world): defines ``b_{t_k}``.
      robot_kp_pose_w: [3, 7] robot keypoints now (world); eq. (1) in ``b_{t_k}``.
      steps_to_next_update: [] int steps until the next scheduled update.
      steps_since_update: [] int initial step count (the latency, normally 0).
      index_rate: [] the episode's pace (``PlanCache.index_rate``), or ``None``.
    """
    robot_root = jnp.asarray(robot_root_pose_w, jnp.float32)
    robot_kp_b = geo.se3_relative(robot_root[..., None, :], robot_kp_pose_w)
    plan_bk = planner.plan_in_base_frame(ref_kp_pose_w_future, ref_kp_pose_w_tk, robot_kp_b)
    ref_kp_b = geo.se3_relative(jnp.asarray(ref_root_pose_w_tk)[..., None, :], ref_kp_pose_w_tk)
    return PlanCache(
        plan_bk=plan_bk.astype(jnp.float32),
        plan_error=planner.plan_time_error(ref_kp_b, robot_kp_b).astype(jnp.float32),
        steps_since_update=jnp.asarray(steps_since_update, jnp.int32),
        steps_to_next_update=jnp.asarray(steps_to_next_update, jnp.int32),
        frame_pg_w=geo.heading_frame(
            robot_root[..., :3], robot_root[..., 3:], keep_height=True
        ).astype(jnp.float32),
        base_pose_w=robot_root,
        valid=jnp.ones((), bool),
        index_rate=None if index_rate is None else jnp.asarray(index_rate, jnp.float32),
    )


def advance_cache(cache: PlanCache) -> PlanCache:
    """One control step: ``n_t += 1``, one step closer to the next scheduled update."""
    return cache.replace(
        steps_since_update=cache.steps_since_update + 1,
        steps_to_next_update=cache.steps_to_next_update - 1,
    )


def select_cache(pred: ArrayLike, on_true: PlanCache, on_false: PlanCache) -> PlanCache:
    """Leafwise ``where(pred, on_true, on_false)`` for a scalar ``pred``."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def planner_tick(cache: PlanCache, fresh: PlanCache, dropped: ArrayLike) -> PlanCache:
    """Apply a scheduled update to an advanced cache.

    If ``cache.steps_to_next_update <= 0`` an update is due: it is ``fresh`` unless
    ``dropped``, in which case the stale plan (and its growing step count) is kept and only
    the next update is rescheduled (``fresh.steps_to_next_update``). Otherwise ``cache``.

    Args:
      cache: the cache after ``advance_cache``.
      fresh: the cache an update now would give (``update_cache``).
      dropped: [] bool, this update is lost.
    """
    due = cache.steps_to_next_update <= 0
    stale = cache.replace(steps_to_next_update=fresh.steps_to_next_update)
    return select_cache(due & ~dropped, fresh, select_cache(due, stale, cache))


def reference_keypoints_at(bank: MotionBank, clip_idx: ArrayLike, t_s: ArrayLike) -> Array:
    """Reference keypoint poses of clip ``clip_idx`` at times ``t_s [...]``: ``[..., 3, 7]``.

    Interpolated between frames (lerp + slerp), clamped to the clip's time span; times at
    a whole frame give that frame exactly (``motion.bank.frame_interval``).
    """
    clip_idx = jnp.asarray(clip_idx, jnp.int32)
    i0, i1, alpha = frame_interval(bank, clip_idx, t_s)
    kp = bank.keypoint_pose_w[clip_idx]
    a, b = kp[i0], kp[i1]
    alpha = jnp.broadcast_to(alpha[..., None], a.shape[:-1])
    return geo.se3_interpolate(a, b, alpha)


def interval_steps(
    key: Array, period_steps: int, jitter_steps: float, *, synchronous: bool
) -> Array:
    """Steps until the next update: ``period + round(U(-jitter, jitter))``, at least 1."""
    if synchronous or jitter_steps <= 0.0:
        return jnp.asarray(period_steps, jnp.int32)
    noise = jax.random.uniform(key, (), minval=-jitter_steps, maxval=jitter_steps)
    return jnp.maximum(1, jnp.round(period_steps + noise)).astype(jnp.int32)


def cached_reference(cache: PlanCache, control_dt_s: float, waypoint_rate_hz: float) -> Array:
    """The cached plan interpolated at ``u_t`` (Appendix B): ``[3, 7]`` in ``b_{t_k}``."""
    horizon = cache.plan_bk.shape[-3]
    u = planner.continuous_index(plan_steps(cache), control_dt_s, waypoint_rate_hz, horizon)
    return planner.interpolate_plan(cache.plan_bk, u)


def frame_drift(cache: PlanCache, root_pose_w: ArrayLike) -> Array:
    """True frame drift ``T_{b_tk b_t}`` (pose of the current base in ``b_{t_k}``): [7]."""
    return geo.se3_relative(cache.base_pose_w, root_pose_w)
