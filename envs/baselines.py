"""The synchronous baselines' view of the plan cache (paper Table I, Sync W.SC / W.ASC).

A synchronous tracker (``sync_wsc``) is trained with a plan refreshed at every control step,
built in the robot's current base frame (``PlannerConfig.synchronous``): the plan it
observes always starts *now*, in *its current* base. Deployed under asynchronous updates
(``sync_wasc``), it is fed the cached plan unchanged at every step (no time index, the same
observation layout), so it reads the cached waypoints, expressed in ``b_{t_k}``, as if they
had just arrived relative to its current base ``b_t``: the index does not advance and the
frame drift ``b_{t_k} -> b_t`` is ignored, which makes execution within an interval
open-loop with respect to that drift (paper Sec. VI-B).

``current_frame_cache`` is that reinterpretation as a ``PlanCache``: the same waypoints and
``Delta T_k``, re-anchored at the current base with a fresh step count. The env's metrics
always use the true cache (planning frame ``b_{t_k}``, true elapsed steps); only the
``track_3pt_current_frame`` reward term (``envs.rewards``) reads the reinterpreted one.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async.envs.plan_cache import PlanCache, cached_reference


def current_frame_cache(
    cache: PlanCache, root_pose_w: ArrayLike, steps_since_update: ArrayLike = 0
) -> PlanCache:
    """``cache`` as a synchronous policy reads it at a step whose base is ``root_pose_w``.

    The waypoints ``plan_bk`` and ``plan_error`` are kept as they are, but taken to be
    relative to the current base (``base_pose_w = root_pose_w``, pseudo-global frame at its
    root and heading) and fresh (``steps_since_update``, 0 by default: the plan starts at the
    step it is observed, whatever the planner's latency). ``valid`` and the schedule are
    kept.

    Args:
      cache: the true cache (plan in ``b_{t_k}``).
      root_pose_w: [7] the robot's base pose at the step the plan is read (world).
      steps_since_update: [] int the step count of the reinterpreted plan.
    """
    root = jnp.asarray(root_pose_w, jnp.float32)
    return cache.replace(
        base_pose_w=root,
        frame_pg_w=geo.heading_frame(root[..., :3], root[..., 3:], keep_height=True).astype(
            jnp.float32
        ),
        steps_since_update=jnp.broadcast_to(
            jnp.asarray(steps_since_update, jnp.int32), jnp.shape(cache.steps_since_update)
        ),
    )


def current_frame_targets_w(
    cache: PlanCache,
    root_pose_w: ArrayLike,
    control_dt_s: float,
    waypoint_rate_hz: float,
    steps_since_update: ArrayLike = 0,
) -> Array:
    """World keypoint targets of the reinterpreted plan: ``[3, 7]``.

    ``T_w_bt * interpolate(plan_bk, u)`` with ``u = n dt nu`` of the reinterpreted step
    count ``n`` (0: waypoint 0, the instantaneous target a synchronous policy chases).
    """
    view = current_frame_cache(cache, root_pose_w, steps_since_update)
    ref_b = cached_reference(view, control_dt_s, waypoint_rate_hz)
    return geo.se3_compose(view.base_pose_w[..., None, :], ref_b)
