"""Reachable synthetic plans: keypoints of a known smooth state trajectory.

A random smooth trajectory of the MPC state ``z(s) = [T_bk_b(s), q_up(s)]`` with
``z(0) = [I, q_up0]`` is drawn (base: a slow drift and turn; joints: the home posture plus
low-frequency sinusoids inside the limits), and its keypoints (forward kinematics on the
MPC model) are the plan. Such a plan is reachable by construction: the true state tracks
it exactly while staying within the joint and velocity limits, and draws whose named geom
pairs come closer than ``min_clearance_m`` are redrawn. Used by the tests and by
``mjx-async bench mpc`` (no data files needed).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_async import geometry_np as se3np
from mjx_async.planner_timing import HORIZON, TAU_S
from mjx_async.robot import UPPER_BODY_JOINT_NAMES

from .completion import NUM_UP, PlanCompleter
from .model import home_upper_body, upper_body_limits

#: Shoulder roll offsets that lift the arms away from the trunk (left +, right -).
_ARMS_OUT = np.zeros(NUM_UP)
_ARMS_OUT[UPPER_BODY_JOINT_NAMES.index("left_shoulder_roll_joint")] = 0.3
_ARMS_OUT[UPPER_BODY_JOINT_NAMES.index("right_shoulder_roll_joint")] = -0.3
#: Spread of the random start posture per joint (the waist moves less).
_SPREAD = np.r_[[0.3] * 3, [1.0] * (NUM_UP - 3)]


@dataclasses.dataclass(frozen=True)
class SyntheticPlan:
    """A plan with the state trajectory that produced it.

    Attributes:
      plan_bk: [H, 3, 7] keypoint poses in ``b_{t_k}``.
      base_pose_bk: [H, 7] the true base poses.
      q_up: [H, 17] the true upper-body joints.
      tau_s: waypoint spacing (s).
    """

    plan_bk: np.ndarray
    base_pose_bk: np.ndarray
    q_up: np.ndarray
    tau_s: float


def synthetic_plan(
    completer: PlanCompleter,
    rng: np.random.Generator,
    *,
    horizon: int = HORIZON,
    tau_s: float = TAU_S,
    base_speed_m_s: float = 0.4,
    base_turn_rad_s: float = 0.5,
    joint_amplitude_rad: float = 0.35,
    min_clearance_m: float = 0.03,
    max_tries: int = 200,
) -> SyntheticPlan:
    """Draw a reachable plan (see the module docstring).

    Args:
      completer: provides the model's forward kinematics and pair distances.
      rng: numpy random generator.
      horizon: waypoints H.
      tau_s: spacing (s).
      base_speed_m_s: largest base drift speed (m/s).
      base_turn_rad_s: largest base yaw rate (rad/s).
      joint_amplitude_rad: largest sinusoid amplitude of each joint around its start.
      min_clearance_m: every named geom pair stays at least this far apart.
    """
    limits = upper_body_limits()
    s = np.arange(horizon) * tau_s
    for _ in range(max_tries):
        q_start = home_upper_body() + _ARMS_OUT + rng.uniform(-0.3, 0.3, NUM_UP) * _SPREAD
        freq = rng.uniform(0.3, 1.2, NUM_UP)
        phase = rng.uniform(0.0, 2.0 * np.pi, NUM_UP)
        amp = rng.uniform(0.2, 1.0, NUM_UP) * joint_amplitude_rad
        amp[:3] *= 0.3  # waist moves less
        q = q_start + amp * (np.sin(2 * np.pi * freq * s[:, None] + phase) - np.sin(phase))
        q = np.clip(q, limits[:, 0] + 0.05, limits[:, 1] - 0.05)
        q[0] = np.clip(q_start, limits[:, 0] + 0.05, limits[:, 1] - 0.05)
        vel = rng.uniform(-1.0, 1.0, 3) * np.array([base_speed_m_s, base_speed_m_s, 0.1])
        yaw_rate = rng.uniform(-1.0, 1.0) * base_turn_rad_s
        tilt_rate = rng.uniform(-0.1, 0.1, 2)
        pos = vel[None, :] * s[:, None]
        rotvec = np.stack([tilt_rate[0] * s, tilt_rate[1] * s, yaw_rate * s], axis=-1)
        base = np.concatenate([pos, se3np.quat_exp(rotvec)], axis=-1)
        base[0] = [0, 0, 0, 1, 0, 0, 0]
        qpos = np.concatenate([base, q], axis=-1)
        if np.min(completer.pair_distances(qpos, max_distance_m=0.5)) < min_clearance_m:
            continue
        plan = completer.forward_keypoints(qpos)
        return SyntheticPlan(plan_bk=plan, base_pose_bk=base, q_up=q, tau_s=tau_s)
    raise RuntimeError(f"no collision-free synthetic plan in {max_tries} draws")


def synthetic_clip_job(seed: int, duration_s: float, out_path):
    """A synthetic 50 Hz clip (``batches.ClipJob``) for throughput benchmarks.

    The pelvis walks at up to 0.4 m/s with a slow turn and a small bob; the legs hold the
    home posture; the upper body follows the home posture plus low-frequency sinusoids.
    """
    from mjx_async.robot import load_g1

    from .batches import TIMELINE_FPS, ClipJob

    g1 = load_g1()
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration_s * TIMELINE_FPS) + 1) / TIMELINE_FPS
    speed = rng.uniform(0.1, 0.4)
    yaw = rng.uniform(-0.3, 0.3) * t + 0.2 * np.sin(0.5 * t)
    heading = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    xy = np.cumsum(speed * heading, axis=0) / TIMELINE_FPS
    z = g1.default_qpos[2] + 0.01 * np.sin(2 * np.pi * 1.5 * t)
    root_pos = np.concatenate([xy, z[:, None]], axis=-1)
    root_quat = se3np.quat_exp(np.stack([0 * t, 0.05 * np.sin(t), yaw], axis=-1))
    limits = upper_body_limits()
    freq = rng.uniform(0.2, 0.8, NUM_UP)
    phase = rng.uniform(0.0, 2.0 * np.pi, NUM_UP)
    amp = rng.uniform(0.1, 0.4, NUM_UP)
    amp[:3] *= 0.3
    q_up = home_upper_body() + _ARMS_OUT + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    q_up = np.clip(q_up, limits[:, 0] + 0.05, limits[:, 1] - 0.05)
    joints = np.broadcast_to(g1.default_joint_pos_rad, (t.size, 29)).copy()
    joints[:, g1.upper_body_joint_idx] = q_up
    return ClipJob(
        name=f"synthetic_{seed:03d}",
        source=f"synthetic:{seed}",
        root_pos_w=root_pos,
        root_quat_w=root_quat,
        joint_pos=joints,
        out_path=out_path,
    )
