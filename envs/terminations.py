"""Termination terms as small pure functions: ``fn(state, cfg) -> [] bool``.

``state`` needs ``robot`` (``RobotState``) and ``ref`` (``MotionFrame``) fields; ``cfg`` is
the ``TerminationConfig`` holding the thresholds. A clip ending is a truncation and is
decided by the env, not here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array

from mjx_async import geometry as geo

TerminationFn = Callable[[Any, Any], Array]


def anchor_height(state: Any, cfg: Any) -> Array:
    """Pelvis height differs from the reference by more than ``anchor_height_error_m``."""
    z = geo.se3_pos(state.robot.root_pose_w)[..., 2]
    return jnp.abs(state.ref.root_pos_w[..., 2] - z) > cfg.anchor_height_error_m


def anchor_xy(state: Any, cfg: Any) -> Array:
    """Pelvis more than ``anchor_xy_error_m`` from the reference's, horizontally (world).

    Without it the teacher's walks end in a standing still: the heights, the orientation
    and the pelvis-relative body poses all match, the world-frame ``anchor_pos`` kernel
    (sigma 0.3 m) is already ~0 a metre behind, and stepping only risks a fall. A teacher
    trained without it (908 iterations) "succeeded" on 16 / 16 straight walks at a
    quarter of the reference's speed, never lifting a foot 4 cm.
    """
    d = state.ref.root_pos_w[..., :2] - geo.se3_pos(state.robot.root_pose_w)[..., :2]
    return jnp.sqrt(jnp.sum(d * d, axis=-1)) > cfg.anchor_xy_error_m


def _gravity_distance(g_a: Array, g_b: Array) -> Array:
    """``|g_a - g_b|`` of two projected-gravity vectors ``[..., 3]`` (unitless, in [0, 2])."""
    d = g_a - g_b
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


def anchor_orientation(state: Any, cfg: Any) -> Array:
    """``|g_ref - g|`` of the projected gravity exceeds ``orientation_error``."""
    g_ref = geo.projected_gravity(state.ref.root_quat_w)
    return _gravity_distance(g_ref, state.robot.projected_gravity_b) > cfg.orientation_error


def fallen(state: Any, cfg: Any) -> Array:
    """Pelvis below ``fall_height_m``: the evaluation's failure (``eval.rollout``), as a
    training term. It reads the robot alone, not the reference."""
    return geo.se3_pos(state.robot.root_pose_w)[..., 2] < cfg.fall_height_m


def tilt(state: Any, cfg: Any) -> Array:
    """``|g - g_up|`` of the projected gravity exceeds ``tilt_error``, ``g_up = (0, 0, -1)``:
    the pelvis tilted from upright (1.2 is about 74 deg), whatever the reference does. Unlike
    ``anchor_orientation`` it does not end an episode where the clip leans and the robot
    stays upright."""
    g = state.robot.projected_gravity_b
    return _gravity_distance(jnp.asarray([0.0, 0.0, -1.0], g.dtype), g) > cfg.tilt_error


def ee_height(state: Any, cfg: Any) -> Array:
    """A hand keypoint or a foot site is off its reference height by the threshold."""
    hands = slice(1, 3)
    dz_hands = state.ref.keypoint_pose_w[..., hands, 2] - state.robot.keypoint_pose_w[..., hands, 2]
    dz_feet = state.ref.foot_pos_w[..., 2] - state.robot.foot_pos_w[..., 2]
    dz = jnp.concatenate([dz_hands, dz_feet], axis=-1)
    return jnp.any(jnp.abs(dz) > cfg.end_effector_height_error_m, axis=-1)


def nan_state(state: Any, cfg: Any) -> Array:
    """The physics blew up: a non-finite value in the robot state, or a joint faster than
    ``cfg.max_joint_speed_rad_s``.

    A blow-up can stay finite for a step or more before it turns NaN: joints spinning many
    times faster than any G1 motor can drive them, with joint-limit and torque penalties
    that swamp a whole PPO batch (a post-training run's mean step reward went from 0.6 to
    -1e4 and its value loss to NaN).
    """
    leaves = jax.tree.leaves(state.robot)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
    too_fast = jnp.any(jnp.abs(state.robot.joint_vel) > cfg.max_joint_speed_rad_s, axis=-1)
    return ~finite | too_fast


#: name -> termination term.
TERMINATION_TERMS: dict[str, TerminationFn] = {
    "anchor_height": anchor_height,
    "anchor_xy": anchor_xy,
    "anchor_orientation": anchor_orientation,
    "ee_height": ee_height,
    "fallen": fallen,
    "tilt": tilt,
    "nan_state": nan_state,
}


def term_flags(state: Any, cfg: Any) -> dict[str, Array]:
    """``{name: [] bool}`` of every active term in ``cfg.terms`` (logged by training as
    ``termination/<name>``, the share of ended episodes each term ended)."""
    return {name: TERMINATION_TERMS[name](state, cfg) for name in cfg.terms}


def any_flag(flags: dict[str, Array]) -> Array:
    """OR of ``term_flags``: ``[] bool`` (False when no term is active)."""
    out = jnp.zeros((), bool)
    for flag in flags.values():
        out = out | flag
    return out


def terminated(state: Any, cfg: Any) -> Array:
    """OR of the active terms in ``cfg.terms``: ``[] bool``."""
    return any_flag(term_flags(state, cfg))
