"""Whole-body differential IK (mink) behind the procedural motion generator.

A motion kind (``procedural_kinds``) describes *what* the robot should do as per-frame
task-space targets (``IkTargets``): both foot sole sites, the pelvis pose, the centre of
mass over the ground, the torso orientation, both hand keypoints and a nominal posture.
``WholeBodyIk.solve`` turns them into joint trajectories, one frame after the other, with
mink on a copy of the G1 physics model:

* tasks: ``FrameTask`` on ``left_foot`` / ``right_foot`` (high weight: stance feet stay where
  they are put; a swinging foot gets ``swing_foot_cost_scale`` of it), on the pelvis body,
  on ``torso_link`` (orientation only) and on ``kp_left_hand`` / ``kp_right_hand``
  (position, optional orientation); a ``ComTask`` on the horizontal centre of mass; a
  low-weight ``PostureTask``;
* limits: ``ConfigurationLimit`` (joint ranges with a margin), ``VelocityLimit`` (per joint
  group) and ``CollisionAvoidanceLimit`` between the arm geoms and the torso / pelvis / hip /
  thigh / shin / head geoms, between the two arms and between the two legs.

mink's collision limit bounds the displacement ``G dq`` by ``gain * (d - d_min) / dt`` (a
velocity-scaled bound on a displacement), so a gain in (0, 1] lets a sub-step close up to
``gain / dt`` times the remaining gap. ``WholeBodyIk`` sets mink's ``gain`` to
``collision_gap_fraction * dt`` for the step size it uses, which makes each step close at most
that fraction of the gap, as intended.

Each 50 Hz frame takes ``iterations_per_frame`` QP solves (daqp) from the previous frame's
solution; the first frame is converged with ``init_iterations`` solves. The targets are
smooth by construction, so one or two QPs per frame track them to well under a millimetre.

The physics model has ``contype = conaffinity = 0`` on every robot geom (its contacts are
explicit pairs), which mink's collision limit would read as "never collides": the IK model
is a copy with those bits set, which changes nothing kinematic. The copy also raises the
knees' lower limit to ``IkWeights.min_knee_rad``: a straight knee is a singularity of the
leg (bending it does not shorten the leg to first order), where differential IK gets stuck
with the leg locked; the output stays inside the real limits either way.

Everything is NumPy; nothing here imports JAX (generator workers stay light).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Sequence

import mink
import mujoco
import numpy as np

from mjx_async.errors import MotionError
from mjx_async.geometry_np import quat_from_yaw
from mjx_async.robot import G1, JOINT_NAMES, load_g1

#: Geoms of each arm checked against the body and against the other arm.
ARM_GEOMS: tuple[str, ...] = ("hand", "wrist", "elbow_yaw", "shoulder_yaw")
#: Body geoms the arms must stay clear of.
BODY_GEOMS: tuple[str, ...] = (
    "torso_collision",
    "pelvis_collision",
    "head_collision",
    "left_hip_collision",
    "left_thigh_collision",
    "left_shin_collision",
    "right_hip_collision",
    "right_thigh_collision",
    "right_shin_collision",
)
#: Geoms of each leg checked against the other leg.
LEG_GEOMS: tuple[str, ...] = ("thigh", "shin", "linkage_brace", "foot_box")


def arm_geoms(side: str) -> list[str]:
    """Collision geoms of one arm (``side`` is ``"left"`` or ``"right"``)."""
    return [f"{side}_{g}_collision" for g in ARM_GEOMS]


def leg_geoms(side: str) -> list[str]:
    """Collision geoms of one leg below the hip."""
    return [f"{side}_{g}_collision" for g in LEG_GEOMS]


def self_collision_groups() -> list[tuple[list[str], list[str]]]:
    """The geom groups kept apart: arms vs body, left arm vs right arm, left leg vs right leg."""
    arms = arm_geoms("left") + arm_geoms("right")
    return [
        (arms, list(BODY_GEOMS)),
        (arm_geoms("left"), arm_geoms("right")),
        (leg_geoms("left"), leg_geoms("right")),
    ]


# ----------------------------------------------------------------------------------------
# Small NumPy rotation helpers (w, x, y, z quaternions; vectorized over leading axes).
# ----------------------------------------------------------------------------------------


def quat_from_rpy(roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """[..., 4] quaternion of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    r, p, y = (np.asarray(v, dtype=float) * 0.5 for v in (roll_rad, pitch_rad, yaw_rad))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )


def yaw_rotate_xy(yaw_rad: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Rotate [..., 2] planar vectors by ``yaw_rad`` [...]."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def min_jerk(u: np.ndarray) -> np.ndarray:
    """The quintic 0 -> 1 blend ``10u^3 - 15u^4 + 6u^5`` (zero velocity and acceleration at
    both ends), with ``u`` clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


class Keyframes:
    """A piecewise min-jerk track through timed keyframes.

    ``hold(dt)`` keeps the last value for ``dt`` seconds; ``move(dt, value)`` blends to
    ``value`` over ``dt`` seconds with zero velocity at both ends. ``sample(t_s)`` evaluates
    the track at times ``t_s`` [T] and returns [T, *value.shape]; it holds the first and last
    values outside the keyed span.
    """

    def __init__(self, value0: np.ndarray | Sequence[float] | float) -> None:
        self.times_s: list[float] = [0.0]
        self.values: list[np.ndarray] = [np.asarray(value0, dtype=float)]

    @property
    def end_s(self) -> float:
        return self.times_s[-1]

    @property
    def last(self) -> np.ndarray:
        return self.values[-1]

    def move(self, dt_s: float, value: np.ndarray | Sequence[float] | float) -> Keyframes:
        if not dt_s > 0.0:
            raise MotionError(f"Keyframes.move: duration must be > 0 s, got {dt_s}")
        value = np.asarray(value, dtype=float)
        if value.shape != self.values[0].shape:
            raise MotionError(
                f"Keyframes.move: value shape {value.shape} != track shape {self.values[0].shape}"
            )
        self.times_s.append(self.end_s + float(dt_s))
        self.values.append(value)
        return self

    def hold(self, dt_s: float) -> Keyframes:
        return self.move(dt_s, self.last)

    def sample(self, t_s: np.ndarray) -> np.ndarray:
        key_t = np.asarray(self.times_s)
        key_v = np.stack(self.values)
        if key_t.size == 1:
            return np.broadcast_to(key_v[0], (len(t_s), *key_v.shape[1:])).copy()
        idx = np.clip(np.searchsorted(key_t, t_s, side="right") - 1, 0, key_t.size - 2)
        u = (t_s - key_t[idx]) / (key_t[idx + 1] - key_t[idx])
        s = min_jerk(u).reshape(-1, *([1] * (key_v.ndim - 1)))
        return key_v[idx] + s * (key_v[idx + 1] - key_v[idx])


def smooth_exponential(x: np.ndarray, dt_s: float, time_constant_s: float) -> np.ndarray:
    """Convolve [T, ...] with the two-sided kernel ``exp(-|tau| / Tc) / (2 Tc)``.

    This is the bounded solution of the linear inverted pendulum ``c'' = (c - p) / Tc^2``
    for a ZMP trajectory ``p``: the centre of mass over a ZMP plan. The ends are padded with
    their edge values (the robot stands still before and after the clip).
    """
    x = np.asarray(x, dtype=float)
    half = int(np.ceil(5.0 * time_constant_s / dt_s))
    tau = np.arange(-half, half + 1) * dt_s
    kernel = np.exp(-np.abs(tau) / time_constant_s)
    kernel /= kernel.sum()
    padded = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)], axis=0)
    flat = padded.reshape(padded.shape[0], -1)
    out = np.stack(
        [np.convolve(flat[:, j], kernel, mode="valid") for j in range(flat.shape[1])], axis=1
    )
    return out.reshape(x.shape)


# ----------------------------------------------------------------------------------------
# Targets and weights
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class IkTargets:
    """Per-frame whole-body IK targets, world frame, ``T`` frames at ``fps``.

    Attributes:
      fps: frame rate (Hz).
      foot_pos_w: [T, 2, 3] left / right foot sole site positions (m).
      foot_yaw_rad: [T, 2] foot headings (feet are kept flat).
      foot_stance: [T, 2] True where the foot is planted (the generator's stance).
      pelvis_pos_w: [T, 3] pelvis body position (m); only z is weighted much.
      pelvis_quat_w: [T, 4] pelvis orientation (w, x, y, z).
      com_xy_w: [T, 2] horizontal centre-of-mass target (m).
      torso_quat_w: [T, 4] torso_link orientation (w, x, y, z).
      hand_pos_w: [T, 2, 3] left / right hand keypoint positions (m).
      hand_weight: [T, 2] multiplier of the hand position cost (0 lets the posture decide).
      hand_quat_w: [T, 2, 4] hand keypoint orientations.
      hand_orientation_weight: [T, 2] weight of the hand orientation targets (0: free).
      posture_joint_pos_rad: [29] nominal joint angles of the posture task.
    """

    fps: float
    foot_pos_w: np.ndarray
    foot_yaw_rad: np.ndarray
    foot_stance: np.ndarray
    pelvis_pos_w: np.ndarray
    pelvis_quat_w: np.ndarray
    com_xy_w: np.ndarray
    torso_quat_w: np.ndarray
    hand_pos_w: np.ndarray
    hand_weight: np.ndarray
    hand_quat_w: np.ndarray
    hand_orientation_weight: np.ndarray
    posture_joint_pos_rad: np.ndarray

    def __post_init__(self) -> None:
        n = self.foot_pos_w.shape[0]
        shapes = {
            "foot_pos_w": (n, 2, 3),
            "foot_yaw_rad": (n, 2),
            "foot_stance": (n, 2),
            "pelvis_pos_w": (n, 3),
            "pelvis_quat_w": (n, 4),
            "com_xy_w": (n, 2),
            "torso_quat_w": (n, 4),
            "hand_pos_w": (n, 2, 3),
            "hand_weight": (n, 2),
            "hand_quat_w": (n, 2, 4),
            "hand_orientation_weight": (n, 2),
            "posture_joint_pos_rad": (len(JOINT_NAMES),),
        }
        for field, shape in shapes.items():
            value = np.asarray(getattr(self, field))
            if value.shape != shape:
                raise MotionError(f"IkTargets.{field}: expected shape {shape}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise MotionError(f"IkTargets.{field}: contains NaN or Inf")

    @property
    def num_frames(self) -> int:
        return int(self.foot_pos_w.shape[0])


@dataclasses.dataclass(frozen=True)
class IkWeights:
    """Task weights, limits and iteration counts of the whole-body IK.

    Costs are mink task costs (per metre for positions, per radian for orientations).
    """

    foot_position_cost: float = 300.0
    foot_orientation_cost: float = 100.0
    swing_foot_cost_scale: float = 0.5
    pelvis_position_cost: tuple[float, float, float] = (1.0, 1.0, 30.0)
    pelvis_orientation_cost: float = 10.0
    com_cost: float = 30.0
    torso_orientation_cost: float = 8.0
    hand_position_cost: float = 6.0
    posture_cost_legs: float = 0.2
    posture_cost_waist: float = 0.5
    posture_cost_arms: float = 0.3
    damping: float = 1e-3
    iterations_per_frame: int = 2
    init_iterations: int = 80
    joint_limit_margin_rad: float = 0.02
    min_knee_rad: float = 0.1
    max_speed_legs_rad_s: float = 9.0
    max_speed_waist_rad_s: float = 3.0
    max_speed_arms_rad_s: float = 6.0
    collision_gap_fraction: float = 0.5
    collision_min_distance_m: float = 0.012
    collision_detection_distance_m: float = 0.06
    solver: str = "daqp"


def joint_group(joint_name: str) -> str:
    """``"waist"``, ``"arm"`` or ``"leg"`` for a G1 joint name."""
    if joint_name.startswith("waist_"):
        return "waist"
    if any(part in joint_name for part in ("shoulder", "elbow", "wrist")):
        return "arm"
    return "leg"


def ik_model(g1: G1, min_knee_rad: float = 0.1) -> mujoco.MjModel:
    """A copy of the physics model for the IK: robot geoms pass mink's contype/conaffinity
    filter and the knees cannot straighten beyond ``min_knee_rad``."""
    model = copy.copy(g1.model)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    robot = np.arange(model.ngeom) != floor
    model.geom_contype[robot] = 1
    model.geom_conaffinity[robot] = 1
    for side in ("left", "right"):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_knee_joint")
        model.jnt_range[j, 0] = max(model.jnt_range[j, 0], min_knee_rad)
    return model


class WholeBodyIk:
    """mink tasks and limits on the G1, reused across clips (one per process).

    Args:
      g1: the G1 constants (``robot.load_g1()``).
      weights: task weights and limits.
    """

    def __init__(self, g1: G1, weights: IkWeights = IkWeights()) -> None:
        self.g1 = g1
        self.weights = weights
        self.model = ik_model(g1, weights.min_knee_rad)
        model = self.model
        self.configuration = mink.Configuration(model, g1.default_qpos.copy())
        w = weights
        self.foot_tasks = [
            mink.FrameTask(site, "site", w.foot_position_cost, w.foot_orientation_cost)
            for site in ("left_foot", "right_foot")
        ]
        self.pelvis_task = mink.FrameTask(
            "pelvis", "body", np.asarray(w.pelvis_position_cost), w.pelvis_orientation_cost
        )
        self.torso_task = mink.FrameTask("torso_link", "body", 0.0, w.torso_orientation_cost)
        self.hand_tasks = [
            mink.FrameTask(site, "site", w.hand_position_cost, 0.0)
            for site in ("kp_left_hand", "kp_right_hand")
        ]
        self.com_task = mink.ComTask(np.array([w.com_cost, w.com_cost, 0.0]))
        posture_cost = np.zeros(model.nv)
        speeds = {}
        for name, dof in zip(JOINT_NAMES, g1.joint_dof_adr, strict=True):
            group = joint_group(name)
            posture_cost[dof] = {
                "leg": w.posture_cost_legs,
                "waist": w.posture_cost_waist,
                "arm": w.posture_cost_arms,
            }[group]
            speeds[name] = {
                "leg": w.max_speed_legs_rad_s,
                "waist": w.max_speed_waist_rad_s,
                "arm": w.max_speed_arms_rad_s,
            }[group]
        self.posture_task = mink.PostureTask(model, posture_cost)
        self.tasks = [
            *self.foot_tasks,
            self.pelvis_task,
            self.torso_task,
            *self.hand_tasks,
            self.com_task,
            self.posture_task,
        ]
        self.collision_limit = mink.CollisionAvoidanceLimit(
            model,
            self_collision_groups(),
            minimum_distance_from_collisions=w.collision_min_distance_m,
            collision_detection_distance=w.collision_detection_distance_m,
        )
        self.position_limit = mink.ConfigurationLimit(
            model, min_distance_from_limits=w.joint_limit_margin_rad
        )
        self.limits_init = [self.position_limit, self.collision_limit]
        self.limits = [self.position_limit, mink.VelocityLimit(model, speeds), self.collision_limit]

    def _set_targets(self, targets: IkTargets, k: int) -> None:
        w = self.weights
        for side in range(2):
            scale = 1.0 if targets.foot_stance[k, side] else w.swing_foot_cost_scale
            foot = self.foot_tasks[side]
            foot.set_position_cost(w.foot_position_cost * scale)
            foot.set_orientation_cost(w.foot_orientation_cost * scale)
            foot.set_target(
                _se3(quat_from_yaw(targets.foot_yaw_rad[k, side]), targets.foot_pos_w[k, side])
            )
            hand = self.hand_tasks[side]
            hand.set_position_cost(w.hand_position_cost * targets.hand_weight[k, side])
            hand.set_orientation_cost(targets.hand_orientation_weight[k, side])
            hand.set_target(_se3(targets.hand_quat_w[k, side], targets.hand_pos_w[k, side]))
        self.pelvis_task.set_target(_se3(targets.pelvis_quat_w[k], targets.pelvis_pos_w[k]))
        self.torso_task.set_target(_se3(targets.torso_quat_w[k], np.zeros(3)))
        self.com_task.set_target(np.array([*targets.com_xy_w[k], 0.0]))

    def _step(self, dt_s: float, limits: list[mink.Limit]) -> None:
        cfg = self.configuration
        velocity = mink.solve_ik(
            cfg, self.tasks, dt_s, self.weights.solver, damping=self.weights.damping, limits=limits
        )
        cfg.integrate_inplace(velocity, dt_s)

    def solve(self, targets: IkTargets) -> np.ndarray:
        """Track ``targets`` frame by frame.

        Returns:
          [T, nq] qpos (root xyz, root quat wxyz, 29 joints in model order).
        """
        g1 = self.g1
        w = self.weights
        dt_s = 1.0 / targets.fps
        q0 = g1.default_qpos.copy()
        q0[:3] = targets.pelvis_pos_w[0]
        q0[3:7] = targets.pelvis_quat_w[0]
        q0[g1.joint_qpos_adr] = targets.posture_joint_pos_rad
        cfg = self.configuration
        cfg.update(q0)
        posture_q = q0.copy()
        self.posture_task.set_target(posture_q)
        self._set_targets(targets, 0)
        sub_dt_s = dt_s / w.iterations_per_frame
        # See the module docstring: mink divides the collision bound by dt.
        self.collision_limit.gain = w.collision_gap_fraction * sub_dt_s
        for _ in range(w.init_iterations):
            self._step(sub_dt_s, self.limits_init)
        out = np.empty((targets.num_frames, self.model.nq))
        out[0] = cfg.q
        for k in range(1, targets.num_frames):
            self._set_targets(targets, k)
            for _ in range(w.iterations_per_frame):
                self._step(sub_dt_s, self.limits)
            out[k] = cfg.q
        return out


def _se3(quat_wxyz: np.ndarray, pos: np.ndarray) -> mink.SE3:
    return mink.SE3(wxyz_xyz=np.concatenate([quat_wxyz, pos]))


@functools.lru_cache(maxsize=2)
def whole_body_ik(weights: IkWeights = IkWeights()) -> WholeBodyIk:
    """The per-process ``WholeBodyIk`` on the default G1 model (built on first use)."""
    return WholeBodyIk(load_g1(), weights)
