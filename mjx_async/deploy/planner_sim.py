"""The env's planner model over a motion clip, in NumPy (paper eqs. 1-3).

``ClipReference`` holds a 50 Hz ``MotionClip``'s pelvis and keypoint poses (C MuJoCo
forward kinematics, float64). ``make_plan`` builds the plan the env's ``new_cache``
builds (``envs.plan_cache.update_cache`` with ``mjx_async.planner``):

* ``plan_bk[i] = T_b_ee_robot(t_k) * inv(T_w_ee_ref(t_k)) * T_w_ee_ref(t_k + i tau)``;
* ``plan_error = Log(inv(T_ref_b) T_robot_b)`` per keypoint at ``t_k``, each keypoint in
  its own base frame;

with reference keypoints between frames interpolated as ``motion.bank.frame_interval``
does (lerp + slerp, times within ``FRAME_SNAP`` of a frame snap to it, clamped to the
clip). ``make_plan_at_time`` is the same plan made at a clip time between frames: the
env's ``new_cache`` with a ``PaceState`` (a paced planner, whose clip clock runs at its
pace; the plan carries the pace as its ``index_rate``). Tests check both against the env's
cache to float32 precision.
"""

from __future__ import annotations

import numpy as np

from mjx_async import geometry_np as gnp
from mjx_async.deploy import geometry as dg
from mjx_async.deploy.kinematics import KeypointKinematics
from mjx_async.deploy.messages import Plan
from mjx_async.errors import DeployError
from mjx_async.motion.clip import MotionClip
from mjx_async.robot import G1

#: As ``mjx_async.motion.bank.FRAME_SNAP``.
FRAME_SNAP = 1e-4


class ClipReference:
    """Reference poses of one clip at its frames.

    Attributes:
      clip: the clip (must be at ``fps``). root_pose_w: [T, 7]. keypoint_pose_w: [T, 3, 7].
      joint_pos_rad: [T, J].
    """

    def __init__(self, clip: MotionClip, robot: G1, fps: float = 50.0) -> None:
        if abs(float(clip.fps) - fps) > 1e-6:
            raise DeployError(
                f"clip {clip.name!r} is at {clip.fps} fps; the planner simulator needs {fps} "
                "fps (resample it: mjx_async.motion.resample.resample)"
            )
        self.clip = clip
        self.fps = float(fps)
        kin = KeypointKinematics(robot)
        root = np.concatenate([clip.root_pos_w, clip.root_quat_w], axis=-1).astype(np.float64)
        self.root_pose_w = root
        self.joint_pos_rad = np.asarray(clip.joint_pos, np.float64)
        self.keypoint_pose_w = np.stack(
            [kin.keypoints_w(root[i], self.joint_pos_rad[i]) for i in range(len(root))]
        )

    @property
    def num_frames(self) -> int:
        return int(self.root_pose_w.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    def frame_interval(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        last = self.num_frames - 1
        u = np.clip(np.asarray(t_s, np.float64) * self.fps, 0.0, float(last))
        nearest = np.round(u)
        u = np.where(np.abs(u - nearest) < FRAME_SNAP, nearest, u)
        i0 = np.minimum(np.floor(u).astype(np.int64), last)
        i1 = np.minimum(i0 + 1, last)
        return i0, i1, u - i0

    def keypoints_at(self, t_s: np.ndarray) -> np.ndarray:
        """Reference keypoints at clip times ``t_s [...]``: ``[..., 3, 7]``."""
        i0, i1, a = self.frame_interval(t_s)
        kp0, kp1 = self.keypoint_pose_w[i0], self.keypoint_pose_w[i1]
        return gnp.se3_interpolate(kp0, kp1, np.broadcast_to(a[..., None], kp0.shape[:-1]))

    def root_at(self, t_s: float) -> np.ndarray:
        """Reference pelvis pose at clip time ``t_s``: ``[7]`` (lerp + slerp between frames,
        as ``motion.bank.bank_frame_at_time``)."""
        i0, i1, a = self.frame_interval(np.asarray(t_s))
        return gnp.se3_interpolate(self.root_pose_w[i0], self.root_pose_w[i1], a)

    def frame_at(self, t_s: float) -> int:
        """Index of the frame at clip time ``t_s`` (rounded, clamped)."""
        return int(np.clip(round(t_s * self.fps), 0, self.num_frames - 1))


def make_plan(
    ref: ClipReference,
    frame_k: int,
    robot_kp_b: np.ndarray,
    *,
    horizon: int,
    tau_s: float,
    t_k_s: float,
    frame_time_s: float | None = None,
    seq: int = 0,
    source: str = "planner_sim",
) -> Plan:
    """The plan of reference frame ``frame_k`` for a robot whose keypoints in its base
    frame are ``robot_kp_b [3, 7]`` (``Plan.t_k_s = t_k_s`` on the robot's clock)."""
    frame_k = int(np.clip(frame_k, 0, ref.num_frames - 1))
    t_ref = frame_k / ref.fps + tau_s * np.arange(horizon)
    future = ref.keypoints_at(t_ref)  # [H, 3, 7]
    kp_tk = ref.keypoint_pose_w[frame_k]
    root_tk = ref.root_pose_w[frame_k]
    return _plan(future, kp_tk, root_tk, robot_kp_b, t_k_s, frame_time_s, seq, source, 1.0)


def make_plan_at_time(
    ref: ClipReference,
    clip_time_s: float,
    robot_kp_b: np.ndarray,
    *,
    horizon: int,
    tau_s: float,
    t_k_s: float,
    index_rate: float,
    frame_time_s: float | None = None,
    seq: int = 0,
    source: str = "planner_sim",
) -> Plan:
    """The plan made at clip time ``clip_time_s`` (s from the clip's first frame, clamped
    into the clip) for a robot whose keypoints in its base frame are ``robot_kp_b [3, 7]``:
    the reference at ``clip_time_s`` and its waypoints at ``clip_time_s + i tau``
    interpolated between frames, as the env's ``new_cache`` with a ``PaceState`` makes it.
    ``index_rate`` (the planner's pace) goes with the plan (``Plan.index_rate``);
    ``t_k_s`` is the planning time on the robot's clock."""
    t_k = max(float(clip_time_s), 0.0)
    future = ref.keypoints_at(t_k + tau_s * np.arange(horizon))  # [H, 3, 7]
    kp_tk = ref.keypoints_at(np.asarray(t_k))
    root_tk = ref.root_at(t_k)
    return _plan(future, kp_tk, root_tk, robot_kp_b, t_k_s, frame_time_s, seq, source, index_rate)


def _plan(
    future: np.ndarray,
    kp_tk: np.ndarray,
    root_tk: np.ndarray,
    robot_kp_b: np.ndarray,
    t_k_s: float,
    frame_time_s: float | None,
    seq: int,
    source: str,
    index_rate: float,
) -> Plan:
    """eqs. 1-3 from the reference keypoints ``future [H, 3, 7]`` and ``kp_tk [3, 7]`` and
    pelvis ``root_tk [7]`` at planning time (world), and the robot's ``robot_kp_b``."""
    rel = gnp.se3_relative(kp_tk[None], future)
    plan_bk = gnp.se3_compose(np.asarray(robot_kp_b)[None], rel)
    ref_kp_b = gnp.se3_relative(root_tk[None], kp_tk)
    err = dg.se3_error(ref_kp_b, robot_kp_b)
    return Plan(
        t_k_s=float(t_k_s),
        plan_bk=plan_bk,
        plan_error=err,
        frame_time_s=frame_time_s,
        seq=seq,
        source=source,
        index_rate=float(index_rate),
    )


def initial_state(ref: ClipReference, frame: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos [7 + J], qvel [6 + J])`` of the reference at ``frame`` as ``env.reset_at``
    sets them: pose and joints of the frame, velocities by finite differences (central
    inside the clip, one-sided at its ends; pelvis angular velocity in the pelvis frame)."""
    n = ref.num_frames
    lo, hi = max(frame - 1, 0), min(frame + 1, n - 1)
    span = (hi - lo) / ref.fps
    root = ref.root_pose_w
    linvel = (root[hi, :3] - root[lo, :3]) / span
    dq = gnp.quat_mul(root[hi, 3:], gnp.quat_conj(root[lo, 3:]))
    angvel_w = gnp.quat_log(dq) / span
    angvel_b = gnp.quat_rotate(gnp.quat_conj(root[frame, 3:]), angvel_w)
    jvel = (ref.joint_pos_rad[hi] - ref.joint_pos_rad[lo]) / span
    qpos = np.concatenate([root[frame], ref.joint_pos_rad[frame]])
    qvel = np.concatenate([linvel, angvel_b, jvel])
    return qpos, qvel
