"""The MPC's kinematic model: the G1 floating base and upper body, legs removed.

The decision variables of the completion are the floating-base twist (6) and the 17
upper-body joint velocities, so the QP runs on a reduced copy of the physics model:

* both leg subtrees (``left_hip_pitch_link``, ``right_hip_pitch_link`` and below) are
  deleted: no keypoint depends on a leg joint (the head sits on ``torso_link``, the hands
  on the wrists, all children of the pelvis through the waist), so this is exact for the
  tracked keypoints, and the lower body is "held" in the strongest sense;
* actuators, contact pairs and excludes, sensors and keyframes are dropped (kinematics
  only), and so is the floor;
* the robot geoms get ``contype = conaffinity = 1``: the physics model sets both to 0
  (its contacts are explicit pairs), which mink's collision limit reads as "never
  collides". Nothing kinematic changes.

The reduced ``qpos`` is ``[24]`` = base position (3), base quaternion (w, x, y, z), then
the 17 joints of ``robot.UPPER_BODY_JOINT_NAMES`` in that order (checked on load); ``qvel``
is ``[23]`` = base linear velocity in the parent (world = ``b_{t_k}``) frame, base angular
velocity in the base frame (MuJoCo's free-joint convention), 17 joint velocities.

Self-collision pairs (``collision_pairs``): every geom of each arm (shoulder yaw, elbow,
wrist, hand capsules) against the torso capsule, the head sphere (also on ``torso_link``)
and the pelvis sphere, and each geom of the left arm against each geom of the right arm:
24 + 16 = 40 geom pairs. The legs are not in the model, so arm-thigh contact is not
checked (the legs' pose is unknown to the MPC anyway).
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from mjx_async.errors import RobotModelError
from mjx_async.robot import (
    KEYPOINT_SITE_NAMES,
    ROOT_BODY,
    UPPER_BODY_JOINT_NAMES,
    load_g1,
    load_spec,
)

#: Roots of the deleted leg subtrees.
LEG_ROOT_BODIES: tuple[str, ...] = ("left_hip_pitch_link", "right_hip_pitch_link")
#: Per-arm collision geoms (suffixes after ``left_`` / ``right_``).
ARM_GEOM_SUFFIXES: tuple[str, ...] = (
    "shoulder_yaw_collision",
    "elbow_yaw_collision",
    "wrist_collision",
    "hand_collision",
)
#: Trunk geoms the arms must stay clear of.
TRUNK_GEOMS: tuple[str, ...] = ("torso_collision", "head_collision", "pelvis_collision")

#: Free-joint qpos width (position + quaternion) and dof width (linear + angular).
BASE_NQ = 7
BASE_NV = 6


def arm_geoms(side: str) -> tuple[str, ...]:
    """Collision geoms of one arm, ``side`` in ``("left", "right")``."""
    return tuple(f"{side}_{s}" for s in ARM_GEOM_SUFFIXES)


def collision_groups() -> list[tuple[list[str], list[str]]]:
    """mink geom groups: (both arms, trunk) and (left arm, right arm)."""
    arms = [*arm_geoms("left"), *arm_geoms("right")]
    return [(arms, list(TRUNK_GEOMS)), (list(arm_geoms("left")), list(arm_geoms("right")))]


def collision_pairs() -> list[tuple[str, str]]:
    """The 40 named geom pairs kept ``collision_min_distance_m`` apart."""
    pairs = []
    for group_a, group_b in collision_groups():
        pairs.extend((a, b) for a in group_a for b in group_b)
    return pairs


def build_mpc_model() -> mujoco.MjModel:
    """Compile the reduced model (see the module docstring)."""
    spec = load_spec()
    for name in LEG_ROOT_BODIES:
        body = spec.body(name)
        if body is None:
            raise RobotModelError(f"the G1 scene has no body '{name}' (leg root)")
        spec.delete(body)
    for items in (spec.actuators, spec.pairs, spec.excludes, spec.sensors, spec.keys):
        for item in list(items):
            spec.delete(item)
    floor = spec.geom("floor")
    if floor is not None:
        spec.delete(floor)
    try:
        model = spec.compile()
    except Exception as exc:
        raise RobotModelError(f"cannot compile the MPC model: {exc}") from exc
    model.geom_contype[:] = 1
    model.geom_conaffinity[:] = 1
    _check(model)
    return model


def _check(model: mujoco.MjModel) -> None:
    if model.njnt != 1 + len(UPPER_BODY_JOINT_NAMES):
        raise RobotModelError(f"MPC model: expected 18 joints, found {model.njnt}")
    if model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or model.body(1).name != ROOT_BODY:
        raise RobotModelError("MPC model: the first joint must be the pelvis free joint")
    names = tuple(model.joint(j).name for j in range(1, model.njnt))
    if names != UPPER_BODY_JOINT_NAMES:
        raise RobotModelError(f"MPC model joints {names} != UPPER_BODY_JOINT_NAMES")
    for j in range(1, model.njnt):
        if model.jnt_qposadr[j] != BASE_NQ + j - 1 or model.jnt_dofadr[j] != BASE_NV + j - 1:
            raise RobotModelError("MPC model: joint addresses are not contiguous")
    for site in KEYPOINT_SITE_NAMES:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site) < 0:
            raise RobotModelError(f"MPC model: keypoint site '{site}' is missing")
    for a, b in collision_pairs():
        for g in (a, b):
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) < 0:
                raise RobotModelError(f"MPC model: collision geom '{g}' is missing")


@functools.lru_cache(maxsize=1)
def mpc_model() -> mujoco.MjModel:
    """The reduced model, compiled once per process (shared: copy before editing)."""
    return build_mpc_model()


def upper_body_limits() -> np.ndarray:
    """``[17, 2]`` joint ranges (rad) of the upper-body joints."""
    model = mpc_model()
    return model.jnt_range[1:].copy()


def home_upper_body() -> np.ndarray:
    """``[17]`` upper-body joints of the home keyframe."""
    g1 = load_g1()
    return g1.default_joint_pos_rad[g1.upper_body_joint_idx].copy()


def state_qpos(base_pose_bk: np.ndarray, q_up: np.ndarray) -> np.ndarray:
    """Reduced ``qpos [..., 24]`` from base poses ``[..., 7]`` and joints ``[..., 17]``."""
    return np.concatenate([np.asarray(base_pose_bk), np.asarray(q_up)], axis=-1)


def full_qpos(
    base_pose: np.ndarray, q_up: np.ndarray, leg_joint_pos: np.ndarray | None = None
) -> np.ndarray:
    """Full G1 ``qpos [..., 36]`` (for FK checks and rendering); legs default to home.

    Args:
      base_pose: ``[..., 7]`` pelvis pose in the frame the full model's world stands for.
      q_up: ``[..., 17]`` upper-body joints.
      leg_joint_pos: ``[..., 12]`` leg joints (default: the home keyframe's).
    """
    g1 = load_g1()
    base_pose = np.asarray(base_pose, dtype=np.float64)
    batch = base_pose.shape[:-1]
    joints = np.broadcast_to(g1.default_joint_pos_rad, (*batch, 29)).copy()
    joints[..., g1.upper_body_joint_idx] = q_up
    if leg_joint_pos is not None:
        legs = np.setdiff1d(np.arange(29), g1.upper_body_joint_idx)
        joints[..., legs] = leg_joint_pos
    qpos = np.zeros((*batch, g1.model.nq))
    qpos[..., :7] = base_pose
    qpos[..., g1.joint_qpos_adr] = joints
    return qpos
