"""Observation terms as small pure functions, and the observation sets.

A term is ``ObsTerm(fn, size)``: ``fn(env, state) -> [n]`` reads the env's constants (the
bank, the config) and the state; ``size(env) -> n``. An observation set is a tuple of term
names concatenated in order:

* ``student`` (paper eq. 4): ``[o_prop, h_t, i_hat, T_k, Delta T_k]`` with
  ``o_prop = [q (29), qdot (29), omega_b (3), g_b (3)]`` (64), the history of the last
  ``L_h`` proprioceptions and actions (``L_h * (64 + 29)``), ``i_hat / H`` (1, dropped when
  ``use_time_index`` is off), ``T_k`` as position + 6-D rotation per waypoint and keypoint
  (``H * 3 * 9``) and ``Delta T_k`` (``3 * 6``);
* ``async_ca`` (paper Sec. V-A): the student set followed by the guidance of the cached
  plan, the base trajectory in ``b_{t_k}`` as position + 6-D rotation per waypoint
  (``H * 9``) and the upper-body joint reference (``H * 17``, rad);
* ``teacher``: ``o_prop``, the future whole-body reference (every body's pose relative to
  the robot pelvis, position + 6-D rotation, at ``teacher_future_frames``), privileged
  ``[root linear velocity (pelvis frame), root height, true frame drift pos + 6-D]`` and the
  last action.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from mjx_async import geometry as geo
from mjx_async import planner
from mjx_async.envs.plan_cache import frame_drift, plan_steps

#: Proprioception size: q, qdot (29 each), base angular velocity, projected gravity.
POSE_FEATURES = 9  # position (3) + 6-D rotation


class ObsTerm(NamedTuple):
    fn: Callable[[Any, Any], Array]
    size: Callable[[Any], int]


def proprioception(robot: Any) -> Array:
    """``o_prop = [q, qdot, omega_b, g_b]``: ``[2 * J + 6]``."""
    return jnp.concatenate(
        [robot.joint_pos, robot.joint_vel, robot.root_angvel_b, robot.projected_gravity_b],
        axis=-1,
    )


def pose_features(pose: Array) -> Array:
    """Position + 6-D rotation of poses ``[..., 7]`` -> ``[..., 9]``."""
    return jnp.concatenate([geo.se3_pos(pose), geo.rot6d_from_quat(geo.se3_quat(pose))], -1)


def _prop(env: Any, state: Any) -> Array:
    return proprioception(state.robot)


def _history(env: Any, state: Any) -> Array:
    return jnp.concatenate([state.prop_history.reshape(-1), state.action_history.reshape(-1)])


def _time_index(env: Any, state: Any) -> Array:
    p = env.config.planner
    i_hat = planner.time_index(plan_steps(state.cache), env.config.control_dt_s, p.tau_s, p.horizon)
    return (i_hat.astype(jnp.float32) / p.horizon)[None]


def _task_plan(env: Any, state: Any) -> Array:
    return pose_features(state.cache.plan_bk).reshape(-1)


def _task_error(env: Any, state: Any) -> Array:
    return state.cache.plan_error.reshape(-1)


def _guidance_base(env: Any, state: Any) -> Array:
    return pose_features(state.guide.base_pose_bk).reshape(-1)


def _guidance_joints(env: Any, state: Any) -> Array:
    return state.guide.q_up.reshape(-1)


def _future_bodies(env: Any, state: Any) -> Array:
    bank = env.bank
    offsets = jnp.asarray(env.config.teacher_future_frames, jnp.int32)
    if state.pace is None:
        frames = state.frame_idx + offsets
    else:  # the future as the paced reference plays it, at the nearest frames
        now = state.pace.clip_time_s / env.config.control_dt_s
        frames = jnp.round(now + state.pace.pace * offsets).astype(jnp.int32)
    frames = jnp.clip(frames, 0, bank.lengths[state.clip_idx] - 1)
    pos = bank.body_pos_w[state.clip_idx, frames]  # [F, B, 3]
    quat = bank.body_quat_w[state.clip_idx, frames]  # [F, B, 4]
    rel = geo.se3_relative(state.robot.root_pose_w, geo.se3(pos, quat))
    return pose_features(rel).reshape(-1)


def _privileged(env: Any, state: Any) -> Array:
    root = state.robot.root_pose_w
    v_b = geo.quat_rotate_inv(geo.se3_quat(root), state.robot.root_linvel_w)
    drift = frame_drift(state.cache, root)
    return jnp.concatenate([v_b, geo.se3_pos(root)[2:3], pose_features(drift)])


def _last_action(env: Any, state: Any) -> Array:
    return state.last_action


def _num_joints(env: Any) -> int:
    return int(env.num_joints)


OBS_TERMS: dict[str, ObsTerm] = {
    "proprio": ObsTerm(_prop, lambda env: 2 * _num_joints(env) + 6),
    "history": ObsTerm(_history, lambda env: env.config.history_len * (3 * _num_joints(env) + 6)),
    "time_index": ObsTerm(_time_index, lambda env: 1),
    "task_plan": ObsTerm(
        _task_plan, lambda env: env.config.planner.horizon * env.num_keypoints * POSE_FEATURES
    ),
    "task_error": ObsTerm(_task_error, lambda env: env.num_keypoints * 6),
    "guidance_base": ObsTerm(
        _guidance_base, lambda env: env.config.planner.horizon * POSE_FEATURES
    ),
    "guidance_joints": ObsTerm(
        _guidance_joints,
        lambda env: env.config.planner.horizon * len(env.robot.upper_body_joint_idx),
    ),
    "future_bodies": ObsTerm(
        _future_bodies,
        lambda env: len(env.config.teacher_future_frames) * env.num_bodies * POSE_FEATURES,
    ),
    "privileged": ObsTerm(_privileged, lambda env: 3 + 1 + POSE_FEATURES),
    "last_action": ObsTerm(_last_action, _num_joints),
}


#: Terms that read ``state.guide`` (the env must build ASYNC-CA guidance).
GUIDANCE_TERMS: frozenset[str] = frozenset({"guidance_base", "guidance_joints"})


def observation_terms(observation_set: str, use_time_index: bool = True) -> tuple[str, ...]:
    """Term names of ``"student"``, ``"async_ca"`` or ``"teacher"``."""
    if observation_set in ("student", "async_ca"):
        time = ("time_index",) if use_time_index else ()
        student = ("proprio", "history", *time, "task_plan", "task_error")
        if observation_set == "async_ca":
            return (*student, "guidance_base", "guidance_joints")
        return student
    if observation_set == "teacher":
        return ("proprio", "future_bodies", "privileged", "last_action")
    raise KeyError(f"unknown observation set {observation_set!r}")


def observation(env: Any, state: Any, terms: tuple[str, ...]) -> Array:
    """Concatenate the terms: ``[sum of sizes]`` (float32)."""
    parts = [OBS_TERMS[n].fn(env, state).astype(jnp.float32) for n in terms]
    return jnp.concatenate(parts, axis=-1)


def observation_size(env: Any, terms: tuple[str, ...]) -> int:
    return sum(OBS_TERMS[n].size(env) for n in terms)
