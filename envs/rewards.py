"""Reward terms as small pure functions, and the per-step tracking metrics.

Every term has the signature ``fn(consts, before, after, params) -> []``:

* ``consts``: ``EnvConstants``;
* ``before`` / ``after``: the env state before and after the step; a term reads only their
  ``robot`` (``RobotState``), ``ref`` (``MotionFrame`` at the state's frame), ``cache``
  (``PlanCache``), ``last_action`` and, for the ASYNC-CA terms (``GUIDANCE_TERMS``),
  ``guide`` (``envs.guidance.GuidanceRef`` of the cached plan) fields, so any object with
  those fields works;
* ``params``: the term's typed params (``RewardSpec.defaults``' class, e.g.
  ``KernelParams``), built from ``RewardTerm.params`` by ``term_params``.

Each term is registered once in ``REWARD_SPECS`` with its function and its params with
their defaults (the only defaults there are); ``envs.config.RewardTerm`` checks its params
against them when the config is built (an unknown key or a value that is not a number is a
``ConfigError`` naming the term and the key).

The env multiplies each term by its weight (``RewardConfig``), logs it as
``reward/<name>`` and sums them. ``after.cache`` is the cache the step's action was chosen
against, advanced by one step but not yet refreshed by a planner update of this step.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async import planner
from mjx_async.envs.baselines import current_frame_cache
from mjx_async.envs.plan_cache import PlanCache, advance_cache, cached_reference, plan_steps
from mjx_async.envs.state import EnvConstants, EnvState
from mjx_async.errors import ConfigError

# --------------------------------------------------------------------------- params


@dataclasses.dataclass(frozen=True)
class SlidingWindowParams:
    """Params of a sliding-window reward ``dt (w_p exp(-e_p / sigma_p) + w_R exp(-e_R /
    sigma_R))`` (Appendix B).

    Attributes:
      w_p, w_R: position and rotation weights.
      sigma_p: position temperature (m^2, of the mean squared position error).
      sigma_R: rotation temperature (rad, of the mean rotation angle).
    """

    w_p: float
    w_R: float  # noqa: N815 (the paper's symbol)
    sigma_p: float
    sigma_R: float  # noqa: N815 (the paper's symbol)


@dataclasses.dataclass(frozen=True)
class KernelParams:
    """Params of an ``exp(-err^2 / sigma^2)`` kernel; ``sigma`` in the error's unit."""

    sigma: float


@dataclasses.dataclass(frozen=True)
class JointLimitParams:
    """``soft_fraction``: the middle fraction of each joint range that is not penalised."""

    soft_fraction: float


@dataclasses.dataclass(frozen=True)
class NoParams:
    """A term without params."""


RewardParams = SlidingWindowParams | KernelParams | JointLimitParams | NoParams
RewardFn = Callable[[EnvConstants, EnvState, EnvState, Any], Array]

#: Appendix B defaults.
TRACK_3PT_DEFAULTS = SlidingWindowParams(w_p=40.0, w_R=40.0, sigma_p=0.05, sigma_R=0.3)
#: Base sliding-window reward defaults (the paper gives no constants; half the keypoint
#: weights, the same temperatures).
TRACK_BASE_DEFAULTS = SlidingWindowParams(w_p=20.0, w_R=20.0, sigma_p=0.05, sigma_R=0.3)
#: The ASYNC-CA upper-body joint kernel (rad).
GUIDANCE_JOINTS_DEFAULTS = KernelParams(sigma=0.3)
#: No soft margin: the model's joint limits.
JOINT_LIMIT_DEFAULTS = JointLimitParams(soft_fraction=1.0)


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
    params: SlidingWindowParams = TRACK_3PT_DEFAULTS,
) -> Array:
    """The sliding-window pseudo-global three-keypoint reward (Appendix B, eq. r3pt).

    The cached plan is interpolated at ``u_t = clip(n_t dt nu, 0, H - 1)`` and compared with
    the robot keypoints expressed in the same planning-time base frame ``b_{t_k}``:
    ``r = dt (w_p exp(-e_p / sigma_p) + w_R exp(-e_R / sigma_R))``; zero without a valid cache.

    Args:
      cache: the plan cache (``steps_since_update`` = ``n_t``).
      robot_kp_pose_w: [3, 7] robot keypoints now (world).
      control_dt_s: ``dt``. waypoint_rate_hz: ``nu``.
      params: ``w_p``, ``w_R``, ``sigma_p``, ``sigma_R`` (default: the paper's values).
    """
    ref_bk = cached_reference(cache, control_dt_s, waypoint_rate_hz)
    robot_bk = geo.se3_relative(cache.base_pose_w[..., None, :], robot_kp_pose_w)
    e_p, e_R = three_point_errors(ref_bk, robot_bk)
    return jnp.where(cache.valid, _sliding_window_reward(e_p, e_R, control_dt_s, params), 0.0)


def _sliding_window_reward(
    e_p: Array, e_R: Array, control_dt_s: float, params: SlidingWindowParams
) -> Array:
    """``dt (w_p exp(-e_p / sigma_p) + w_R exp(-e_R / sigma_R))``."""
    return control_dt_s * (
        params.w_p * jnp.exp(-e_p / params.sigma_p) + params.w_R * jnp.exp(-e_R / params.sigma_R)
    )


def track_3pt(
    consts: EnvConstants, before: EnvState, after: EnvState, params: SlidingWindowParams
) -> Array:
    """Registry wrapper of ``track_3pt_value`` on ``after.cache`` and ``after.robot``."""
    del before
    return track_3pt_value(
        after.cache,
        after.robot.keypoint_pose_w,
        consts.control_dt_s,
        consts.waypoint_rate_hz,
        params,
    )


def track_3pt_current_frame(
    consts: EnvConstants, before: EnvState, after: EnvState, params: SlidingWindowParams
) -> Array:
    """Sync W.ASC: ``track_3pt`` toward the plan as a synchronous policy reads it.

    The plan the action was chosen against is taken as fresh in the base of the state it
    was observed in (``before.robot.root_pose_w``; ``baselines.current_frame_cache``) and
    advanced one step, i.e. the instantaneous target ``T_w_b(t-1) interp(T_k, dt nu)``. With
    a synchronous planner (no latency) this is ``track_3pt`` itself (Sync W.SC).
    """
    view = advance_cache(current_frame_cache(after.cache, before.robot.root_pose_w))
    return track_3pt_value(
        view, after.robot.keypoint_pose_w, consts.control_dt_s, consts.waypoint_rate_hz, params
    )


def track_base_value(
    cache: PlanCache,
    guide_base_pose_bk: ArrayLike,
    robot_root_pose_w: ArrayLike,
    control_dt_s: float,
    waypoint_rate_hz: float,
    params: SlidingWindowParams = TRACK_BASE_DEFAULTS,
) -> Array:
    """ASYNC-CA sliding-window base tracking reward (Appendix B's form, for the pelvis).

    The guidance base trajectory ``[H, 7]`` (in ``b_{t_k}``) is interpolated at ``u_t =
    clip(n_t dt nu, 0, H - 1)`` and compared with the robot's base in ``b_{t_k}`` (the true
    frame drift): ``e_p = |p_ref - p|^2``, ``e_R = angle(q_ref q^-1)``, ``r = dt (w_p
    exp(-e_p / sigma_p) + w_R exp(-e_R / sigma_R))``; zero without a valid cache.

    Args:
      cache: the tracked plan cache (``n_t``, ``base_pose_w`` = ``b_{t_k}``).
      guide_base_pose_bk: [H, 7] the plan's guidance base poses.
      robot_root_pose_w: [7] the robot's pelvis now (world).
      control_dt_s, waypoint_rate_hz: ``dt``, ``nu``.
      params: ``w_p``, ``w_R``, ``sigma_p``, ``sigma_R`` (default: ``TRACK_BASE_DEFAULTS``).
    """
    guide = jnp.asarray(guide_base_pose_bk)
    u = planner.continuous_index(plan_steps(cache), control_dt_s, waypoint_rate_hz, guide.shape[-2])
    ref_bk = planner.interpolate_plan(guide[..., :, None, :], u)  # [..., 1, 7]
    robot_bk = geo.se3_relative(cache.base_pose_w, robot_root_pose_w)[..., None, :]
    e_p, e_R = three_point_errors(ref_bk, robot_bk)
    return jnp.where(cache.valid, _sliding_window_reward(e_p, e_R, control_dt_s, params), 0.0)


def track_base(
    consts: EnvConstants, before: EnvState, after: EnvState, params: SlidingWindowParams
) -> Array:
    """Registry wrapper of ``track_base_value`` on ``after.cache`` / ``after.guide``."""
    del before
    return track_base_value(
        after.cache,
        after.guide.base_pose_bk,
        after.robot.root_pose_w,
        consts.control_dt_s,
        consts.waypoint_rate_hz,
        params,
    )


def guidance_joints_value(
    cache: PlanCache,
    guide_q_up: ArrayLike,
    robot_q_up: ArrayLike,
    control_dt_s: float,
    waypoint_rate_hz: float,
    sigma: float = GUIDANCE_JOINTS_DEFAULTS.sigma,
) -> Array:
    """ASYNC-CA upper-body joint tracking: ``exp(-mean_j (q_ref,j(u_t) - q_j)^2 / sigma^2)``.

    The guidance joints ``[H, 17]`` are interpolated linearly at ``u_t`` (as the plan);
    zero without a valid cache.
    """
    q = jnp.asarray(guide_q_up)
    h = q.shape[-2]
    u = planner.continuous_index(plan_steps(cache), control_dt_s, waypoint_rate_hz, h)
    lo = jnp.floor(u).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, h - 1)
    a = jnp.take_along_axis(q, lo[..., None, None], axis=-2)[..., 0, :]
    b = jnp.take_along_axis(q, hi[..., None, None], axis=-2)[..., 0, :]
    ref = a + (u - lo)[..., None] * (b - a)
    d = ref - jnp.asarray(robot_q_up)
    return jnp.where(cache.valid, _kernel(jnp.mean(d * d, axis=-1), sigma), 0.0)


def guidance_joints(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """Registry wrapper of ``guidance_joints_value`` (``params``: ``sigma``, rad)."""
    del before
    idx = jnp.asarray(consts.upper_body_joints, jnp.int32)
    return guidance_joints_value(
        after.cache,
        after.guide.q_up,
        jnp.take(after.robot.joint_pos, idx, axis=-1),
        consts.control_dt_s,
        consts.waypoint_rate_hz,
        params.sigma,
    )


def planning_frame_error(
    cache: PlanCache, robot_kp_pose_w: ArrayLike, control_dt_s: float, tau_s: float
) -> Array:
    """Eq. (11): ``Log(inv(T_bk_ref[i_hat]) T_bk_ee(t))`` per keypoint, ``[3, 6]`` (v, w).

    ``i_hat = floor(n_t dt / tau)`` saturated at ``H - 1``; the robot keypoints are expressed
    in ``b_{t_k}`` with the (simulator-known) base pose at the update.
    """
    horizon = cache.plan_bk.shape[-3]
    i_hat = planner.time_index(plan_steps(cache), control_dt_s, tau_s, horizon)
    ref = jnp.take(cache.plan_bk, i_hat, axis=-3)
    robot_bk = geo.se3_relative(cache.base_pose_w[..., None, :], robot_kp_pose_w)
    return geo.se3_error(ref, robot_bk)


def planning_frame_pos_rot_error(
    cache: PlanCache, robot_kp_pose_w: ArrayLike, control_dt_s: float, tau_s: float
) -> tuple[Array, Array]:
    """Mean keypoint position error (m) and angle (rad) against the plan at ``i_hat``."""
    horizon = cache.plan_bk.shape[-3]
    i_hat = planner.time_index(plan_steps(cache), control_dt_s, tau_s, horizon)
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


def anchor_pos(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-|p_ref - p|^2 / sigma^2)`` of the pelvis position (world)."""
    d = after.ref.root_pos_w - geo.se3_pos(after.robot.root_pose_w)
    return _kernel(jnp.sum(d * d), params.sigma)


def anchor_ori(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-angle^2 / sigma^2)`` of the pelvis orientation error (world)."""
    ang = geo.quat_angle_between(after.ref.root_quat_w, geo.se3_quat(after.robot.root_pose_w))
    return _kernel(ang * ang, params.sigma)


def _relative_bodies(after: EnvState) -> tuple[Array, Array]:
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


def body_pos(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-mean_b |p_ref,b - p_b|^2 / sigma^2)``, bodies relative to the pelvis heading."""
    ref, rob = _relative_bodies(after)
    d = geo.se3_pos(ref) - geo.se3_pos(rob)
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.sigma)


def body_ori(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-mean_b angle_b^2 / sigma^2)``, bodies relative to the pelvis heading."""
    ref, rob = _relative_bodies(after)
    ang = geo.quat_angle_between(geo.se3_quat(ref), geo.se3_quat(rob))
    return _kernel(jnp.mean(ang * ang), params.sigma)


def keypoint_ori(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-mean_k angle_k^2 / sigma^2)`` of the three keypoints (head, palms), each
    relative to its own pelvis heading frame.

    The orientation the 3-point metrics score (``Rot_loc``, ``Rot_1s``). In ``body_ori``
    the two wrist links are 2 of 30 bodies, so a hand's yaw error costs the teacher little.
    """
    ref_frame = _root_heading_frame(after.ref.root_pos_w, after.ref.root_quat_w)
    rob_frame = _root_heading_frame(
        geo.se3_pos(after.robot.root_pose_w), geo.se3_quat(after.robot.root_pose_w)
    )
    ref = geo.se3_relative(ref_frame[None], after.ref.keypoint_pose_w)
    rob = geo.se3_relative(rob_frame[None], after.robot.keypoint_pose_w)
    ang = geo.quat_angle_between(geo.se3_quat(ref), geo.se3_quat(rob))
    return _kernel(jnp.mean(ang * ang), params.sigma)


def body_linvel(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-mean_b |v_ref,b - v_b|^2 / sigma^2)`` (world frame)."""
    d = after.ref.body_linvel_w - after.robot.body_linvel_w
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.sigma)


def body_angvel(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-mean_b |w_ref,b - w_b|^2 / sigma^2)`` (world frame)."""
    d = after.ref.body_angvel_w - after.robot.body_angvel_w
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.sigma)


def feet_pos(
    consts: EnvConstants, before: EnvState, after: EnvState, params: KernelParams
) -> Array:
    """``exp(-mean_f |p_ref,f - p_f|^2 / sigma^2)`` of the two sole sites, each in its own
    ground-level pelvis heading frame (so z is the height above the floor and x, y the
    placement relative to the pelvis).

    With ``body_pos``'s 0.3 m a foot that slides instead of stepping loses almost nothing;
    a tighter ``sigma`` (0.1 m) rewards lifting and placing the feet like the reference.
    """
    ref_frame = geo.heading_frame(after.ref.root_pos_w, after.ref.root_quat_w)
    rob_frame = geo.heading_frame(
        geo.se3_pos(after.robot.root_pose_w), geo.se3_quat(after.robot.root_pose_w)
    )
    ref = geo.se3_apply(geo.se3_inverse(ref_frame)[None], after.ref.foot_pos_w)
    rob = geo.se3_apply(geo.se3_inverse(rob_frame)[None], after.robot.foot_pos_w)
    d = ref - rob
    return _kernel(jnp.mean(jnp.sum(d * d, axis=-1)), params.sigma)


# --------------------------------------------------------------------------- penalties


def action_rate(consts: EnvConstants, before: EnvState, after: EnvState, params: NoParams) -> Array:
    """``|a_t - a_{t-1}|^2`` (use a negative weight)."""
    d = after.last_action - before.last_action
    return jnp.sum(d * d)


def joint_limit_violation(
    joint_pos: ArrayLike,
    joint_range_rad: ArrayLike,
    soft_fraction: float = JOINT_LIMIT_DEFAULTS.soft_fraction,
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


def joint_limit(
    consts: EnvConstants, before: EnvState, after: EnvState, params: JointLimitParams
) -> Array:
    """``joint_limit_violation`` of the joint positions (use a negative weight)."""
    return joint_limit_violation(
        after.robot.joint_pos, consts.joint_range_rad, params.soft_fraction
    )


def torque(consts: EnvConstants, before: EnvState, after: EnvState, params: NoParams) -> Array:
    """``sum_j (tau_j / tau_max,j)^2`` (use a negative weight)."""
    r = after.robot.joint_torque / consts.torque_limit_nm
    return jnp.sum(r * r)


@dataclasses.dataclass(frozen=True)
class RewardSpec:
    """A registered term: its function and its params, holding their defaults."""

    fn: RewardFn
    defaults: RewardParams


# --------------------------------------------------------------------------- joint groups

#: Joint groups of the group-restricted penalties (the Decoupled baseline's two modules).
JOINT_GROUPS: tuple[str, ...] = ("lower_body", "upper_body")


def joint_group_indices(consts: Any, group: str) -> tuple[int, ...]:
    """Indices into the joints of ``group``: ``"upper_body"`` is
    ``consts.upper_body_joints`` (waist + arms, ``robot.UPPER_BODY_JOINT_NAMES``),
    ``"lower_body"`` every other joint (the legs), both in joint order."""
    upper = tuple(int(i) for i in consts.upper_body_joints)
    if group == "upper_body":
        return upper
    if group == "lower_body":
        n = int(consts.joint_range_rad.shape[-2])
        return tuple(i for i in range(n) if i not in upper)
    raise KeyError(f"unknown joint group {group!r}; known: {JOINT_GROUPS}")


def _on_joint_group(
    name: str, penalty: Callable[[EnvConstants, EnvState, EnvState, Any, Array], Array], group: str
) -> RewardFn:
    def term(consts: EnvConstants, before: EnvState, after: EnvState, params: Any) -> Array:
        idx = jnp.asarray(joint_group_indices(consts, group), jnp.int32)
        return penalty(consts, before, after, params, idx)

    term.__name__ = f"{name}_{group}"
    term.__doc__ = f"``{name}`` over the {group} joints only (``joint_group_indices``)."
    return term


def _action_rate_on(
    consts: EnvConstants, before: EnvState, after: EnvState, params: NoParams, idx: Array
) -> Array:
    d = jnp.take(after.last_action, idx, axis=-1) - jnp.take(before.last_action, idx, axis=-1)
    return jnp.sum(d * d)


def _joint_limit_on(
    consts: EnvConstants, before: EnvState, after: EnvState, params: JointLimitParams, idx: Array
) -> Array:
    return joint_limit_violation(
        jnp.take(after.robot.joint_pos, idx, axis=-1),
        jnp.take(consts.joint_range_rad, idx, axis=-2),
        params.soft_fraction,
    )


def _torque_on(
    consts: EnvConstants, before: EnvState, after: EnvState, params: NoParams, idx: Array
) -> Array:
    r = jnp.take(after.robot.joint_torque, idx, axis=-1) / jnp.take(
        consts.torque_limit_nm, idx, axis=-1
    )
    return jnp.sum(r * r)


#: ``action_rate`` / ``joint_limit`` / ``torque`` restricted to one joint group, named
#: ``<term>_<group>`` (e.g. ``torque_lower_body``); the two groups' terms sum to the
#: whole-body term.
GROUP_PENALTY_SPECS: dict[str, RewardSpec] = {
    f"{name}_{group}": RewardSpec(_on_joint_group(name, fn, group), defaults)
    for name, fn, defaults in (
        ("action_rate", _action_rate_on, NoParams()),
        ("joint_limit", _joint_limit_on, JOINT_LIMIT_DEFAULTS),
        ("torque", _torque_on, NoParams()),
    )
    for group in JOINT_GROUPS
}


#: name -> the term's function and params with defaults: the one registry of terms.
REWARD_SPECS: dict[str, RewardSpec] = {
    "track_3pt": RewardSpec(track_3pt, TRACK_3PT_DEFAULTS),
    "track_3pt_current_frame": RewardSpec(track_3pt_current_frame, TRACK_3PT_DEFAULTS),
    "track_base": RewardSpec(track_base, TRACK_BASE_DEFAULTS),
    "guidance_joints": RewardSpec(guidance_joints, GUIDANCE_JOINTS_DEFAULTS),
    "anchor_pos": RewardSpec(anchor_pos, KernelParams(sigma=0.3)),
    "anchor_ori": RewardSpec(anchor_ori, KernelParams(sigma=0.4)),
    "body_pos": RewardSpec(body_pos, KernelParams(sigma=0.3)),
    "body_ori": RewardSpec(body_ori, KernelParams(sigma=0.4)),
    "keypoint_ori": RewardSpec(keypoint_ori, KernelParams(sigma=0.4)),
    "body_linvel": RewardSpec(body_linvel, KernelParams(sigma=1.0)),
    "body_angvel": RewardSpec(body_angvel, KernelParams(sigma=3.14)),
    "feet_pos": RewardSpec(feet_pos, KernelParams(sigma=0.1)),
    "action_rate": RewardSpec(action_rate, NoParams()),
    "joint_limit": RewardSpec(joint_limit, JOINT_LIMIT_DEFAULTS),
    "torque": RewardSpec(torque, NoParams()),
    **GROUP_PENALTY_SPECS,
}
#: name -> reward term function.
REWARD_TERMS: dict[str, RewardFn] = {name: spec.fn for name, spec in REWARD_SPECS.items()}


def term_params(
    name: str, params: Iterable[tuple[str, float]] | Mapping[str, float] = ()
) -> RewardParams:
    """The typed params of term ``name``: its defaults with ``params`` (``RewardTerm.params``
    pairs, or a mapping) in their place.

    Raises:
      ConfigError: an unknown term, a key the term does not take, a key given twice, or a
        value that is not a finite real number (the message names the term and the key).
    """
    if name not in REWARD_SPECS:
        raise ConfigError(f"unknown reward term {name!r}; known: {sorted(REWARD_SPECS)}")
    defaults = REWARD_SPECS[name].defaults
    pairs = list(params.items()) if isinstance(params, Mapping) else list(params)
    known = [f.name for f in dataclasses.fields(defaults)]
    given: dict[str, float] = {}
    for key, value in pairs:
        if key not in known:
            takes = f"takes {known}" if known else "takes no params"
            raise ConfigError(f"RewardTerm({name}).params: unknown key {key!r}; {name} {takes}")
        if key in given:
            raise ConfigError(f"RewardTerm({name}).params: key {key!r} is given twice")
        if (
            not isinstance(value, numbers.Real)
            or isinstance(value, bool)
            or not math.isfinite(value)
        ):
            raise ConfigError(
                f"RewardTerm({name}).params[{key!r}] must be a finite number, got {value!r}"
            )
        given[key] = float(value)
    return dataclasses.replace(defaults, **given)


def default_params(name: str) -> tuple[tuple[str, float], ...]:
    """Term ``name``'s defaults as ``RewardTerm.params`` pairs (field order)."""
    return tuple(dataclasses.asdict(term_params(name)).items())


def grouped_reward(
    terms: Mapping[str, Array], groups: tuple[tuple[str, tuple[str, ...]], ...]
) -> tuple[Array, dict[str, Array]]:
    """``(reward, {group: reward})`` of weighted term values ``terms`` split into
    ``groups`` (``GroupedRewardConfig.groups``): each group's reward is the sum of its
    terms, the scalar reward the sum of the groups (``[]`` float32 each)."""
    zero = jnp.zeros((), jnp.float32)
    out = {g: sum((terms[n] for n in names), zero) for g, names in groups}
    return sum(out.values(), zero), out


#: Terms that read ``after.guide`` (the env must build ASYNC-CA guidance).
GUIDANCE_TERMS: frozenset[str] = frozenset({"track_base", "guidance_joints"})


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


# --------------------------------------------------------------------------- velocities


def _fd_velocity(pose0: Array, pose1: Array, dt: float) -> tuple[Array, Array]:
    """Finite-difference linear (m/s) and angular (rad/s) velocity of poses ``[..., 7]``.

    ``(p1 - p0) / dt`` and ``so3_log(q1 q0^-1) / dt`` (the frame's axes).
    """
    v = (geo.se3_pos(pose1) - geo.se3_pos(pose0)) / dt
    dq = geo.quat_mul(geo.se3_quat(pose1), geo.quat_conj(geo.se3_quat(pose0)))
    return v, geo.so3_log(dq) / dt


def keypoint_velocity_errors(
    robot0: ArrayLike, robot1: ArrayLike, ref0: ArrayLike, ref1: ArrayLike, dt: float
) -> tuple[Array, Array]:
    """Mean over keypoints of ``|v_robot - v_ref|`` (m/s) and ``|w_robot - w_ref|`` (rad/s).

    Velocities are finite differences over one control step ``dt`` of keypoint poses
    ``[..., K, 7]`` in one common frame, at the previous (``*0``) and current (``*1``) step.
    """
    va, wa = _fd_velocity(jnp.asarray(robot0), jnp.asarray(robot1), dt)
    vb, wb = _fd_velocity(jnp.asarray(ref0), jnp.asarray(ref1), dt)
    lin = jnp.mean(jnp.linalg.norm(va - vb, axis=-1), axis=-1)
    ang = jnp.mean(jnp.linalg.norm(wa - wb, axis=-1), axis=-1)
    return lin, ang


def planning_frame_velocity_error(
    cache: PlanCache,
    robot_kp_pose_w_prev: ArrayLike,
    robot_kp_pose_w: ArrayLike,
    control_dt_s: float,
    waypoint_rate_hz: float,
) -> tuple[Array, Array]:
    """``LinVel_1s`` / ``AngVel_1s`` ingredients of one step (eval/metrics.py).

    The robot keypoints at the previous and current step, both in the tracked plan's
    ``b_{t_k}``, against the cached plan interpolated at ``u(n - 1)`` and ``u(n)``
    (Appendix B's continuous index of ``plan_steps``: ``n_t`` scaled by the pace).

    Args:
      cache: the tracked cache (advanced to the current step, not yet refreshed).
      robot_kp_pose_w_prev: [3, 7] keypoints at the previous step (world).
      robot_kp_pose_w: [3, 7] keypoints now (world).
    """
    horizon = cache.plan_bk.shape[-3]
    u0 = planner.continuous_index(plan_steps(cache, -1), control_dt_s, waypoint_rate_hz, horizon)
    u1 = planner.continuous_index(plan_steps(cache), control_dt_s, waypoint_rate_hz, horizon)
    base = cache.base_pose_w[..., None, :]
    return keypoint_velocity_errors(
        geo.se3_relative(base, robot_kp_pose_w_prev),
        geo.se3_relative(base, robot_kp_pose_w),
        planner.interpolate_plan(cache.plan_bk, u0),
        planner.interpolate_plan(cache.plan_bk, u1),
        control_dt_s,
    )


def local_velocity_error(
    ref_root_prev: ArrayLike,
    ref_kp_prev: ArrayLike,
    ref_root: ArrayLike,
    ref_kp: ArrayLike,
    robot_root_prev: ArrayLike,
    robot_kp_prev: ArrayLike,
    robot_root: ArrayLike,
    robot_kp: ArrayLike,
    control_dt_s: float,
) -> tuple[Array, Array]:
    """``LinVel_loc`` / ``AngVel_loc`` ingredients: keypoints relative to their own root.

    Robot keypoints relative to the robot pelvis vs reference keypoints relative to the
    reference pelvis, each at the previous and current step (roots ``[7]``, keypoints
    ``[3, 7]``, world).
    """

    def rel(root: ArrayLike, kp: ArrayLike) -> Array:
        return geo.se3_relative(jnp.asarray(root)[..., None, :], kp)

    return keypoint_velocity_errors(
        rel(robot_root_prev, robot_kp_prev),
        rel(robot_root, robot_kp),
        rel(ref_root_prev, ref_kp_prev),
        rel(ref_root, ref_kp),
        control_dt_s,
    )
