"""The procedural motion kinds: task-space target builders for the whole-body IK.

Each builder takes a NumPy ``Generator`` and a duration and returns ``IkTargets`` (see
``procedural_ik``) plus a JSON-friendly parameter dict. All targets are built from smooth
primitives (min-jerk keyframes, LIP centre-of-mass paths), so the IK output is smooth.

Frames used here:

* heading frame: at the pelvis, yawed with the robot's heading, z up;
* torso frame: ``torso_link`` target orientation (heading + twist, lean); hand targets are
  given in it, relative to the torso origin. The rest pose is the home keyframe's hands.

Standing kinds keep both feet planted where they start; stepping kinds (turning, walking)
use ``procedural_gait``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from mjx_async.geometry_np import quat_mul, quat_rotate
from mjx_async.motion.procedural_gait import LEFT, RIGHT, gait_trajectories, plan_footsteps
from mjx_async.motion.procedural_ik import IkTargets, Keyframes, quat_from_rpy, yaw_rotate_xy
from mjx_async.robot import G1, load_g1

FPS = 50.0


@dataclasses.dataclass(frozen=True)
class _HomeGeometry:
    """Quantities of the home pose read once from the model (heading frame at the pelvis).

    Attributes:
      torso_offset_p: [3] torso_link origin in the pelvis frame.
      rest_hands_t: [2, 3] home hand keypoints in the torso frame.
      shoulders_t: [2, 3] shoulder pitch joints in the torso frame.
      com_offset_h: [2] home centre of mass minus the feet centre, heading frame.
      feet_x_h: home foot-site x (relative to the pelvis).
      com_z_m: home centre-of-mass height.
    """

    torso_offset_p: np.ndarray
    rest_hands_t: np.ndarray
    shoulders_t: np.ndarray
    com_offset_h: np.ndarray
    feet_x_h: float
    com_z_m: float


_HOME_CACHE: dict[int, _HomeGeometry] = {}


def home_geometry(g1: G1 | None = None) -> _HomeGeometry:
    """Read ``_HomeGeometry`` from the home keyframe of ``g1`` (default: ``load_g1()``),
    cached per model."""
    g1 = g1 or load_g1()
    cached = _HOME_CACHE.get(id(g1.model))
    if cached is None:
        cached = _HOME_CACHE[id(g1.model)] = _read_home_geometry(g1)
    return cached


def _read_home_geometry(g1: G1) -> _HomeGeometry:
    m = g1.model
    d = mujoco.MjData(m)
    d.qpos[:] = g1.default_qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    pelvis = d.body("pelvis")
    torso = d.body("torso_link")
    R_p = pelvis.xmat.reshape(3, 3)
    R_t = torso.xmat.reshape(3, 3)
    hands = np.stack(
        [R_t.T @ (d.site(s).xpos - torso.xpos) for s in ("kp_left_hand", "kp_right_hand")]
    )
    shoulders = np.stack(
        [R_t.T @ (d.body(f"{s}_shoulder_pitch_link").xpos - torso.xpos) for s in ("left", "right")]
    )
    feet = np.stack([d.site(s).xpos for s in ("left_foot", "right_foot")])
    root = m.body("pelvis").id
    return _HomeGeometry(
        torso_offset_p=R_p.T @ (torso.xpos - pelvis.xpos),
        rest_hands_t=hands,
        shoulders_t=shoulders,
        com_offset_h=(d.subtree_com[root] - feet.mean(axis=0))[:2],
        feet_x_h=float(feet[:, 0].mean() - pelvis.xpos[0]),
        com_z_m=float(d.subtree_com[root][2] - feet[:, 2].mean()),
    )


# ----------------------------------------------------------------------------------------
# A pose: everything the upper-body keyframes move, packed in one vector.
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass
class Pose:
    """One keyframe of a standing motion (all relative to the standing nominal).

    Attributes:
      hands_t: [2, 3] hand keypoints in the torso frame (m).
      hand_weight: [2] hand task weight multipliers.
      torso_rpy: [3] torso roll, pitch, yaw (twist) relative to the heading (rad).
      pelvis_dz: pelvis height change (m).
      pelvis_rpy: [3] pelvis roll, pitch, yaw relative to the heading (rad).
      com_shift_h: [2] centre-of-mass shift in the heading frame (weight shift, m).
      wave_amp: [2] lateral hand oscillation amplitude (m), see ``wave``.
      hand_rot_weight: [2] weight of the hand orientation target (torso-frame identity:
        forearm forward, palms facing each other), 0 leaves the wrists to the posture task.
    """

    hands_t: np.ndarray
    hand_weight: np.ndarray
    torso_rpy: np.ndarray
    pelvis_dz: float
    pelvis_rpy: np.ndarray
    com_shift_h: np.ndarray
    wave_amp: np.ndarray
    hand_rot_weight: np.ndarray

    @staticmethod
    def rest(geo: _HomeGeometry, hand_weight: float = 1.0) -> Pose:
        return Pose(
            hands_t=geo.rest_hands_t.copy(),
            hand_weight=np.full(2, hand_weight),
            torso_rpy=np.zeros(3),
            pelvis_dz=0.0,
            pelvis_rpy=np.zeros(3),
            com_shift_h=np.zeros(2),
            wave_amp=np.zeros(2),
            hand_rot_weight=np.zeros(2),
        )

    def copy(self) -> Pose:
        return Pose.unpack(self.pack())

    def pack(self) -> np.ndarray:
        return np.concatenate(
            [
                self.hands_t.ravel(),
                self.hand_weight,
                self.torso_rpy,
                [self.pelvis_dz],
                self.pelvis_rpy,
                self.com_shift_h,
                self.wave_amp,
                self.hand_rot_weight,
            ]
        )

    @staticmethod
    def unpack(v: np.ndarray) -> Pose:
        v = np.asarray(v, dtype=float)
        return Pose(
            hands_t=v[..., 0:6].reshape(*v.shape[:-1], 2, 3).copy(),
            hand_weight=v[..., 6:8].copy(),
            torso_rpy=v[..., 8:11].copy(),
            pelvis_dz=v[..., 11].copy(),
            pelvis_rpy=v[..., 12:15].copy(),
            com_shift_h=v[..., 15:17].copy(),
            wave_amp=v[..., 17:19].copy(),
            hand_rot_weight=v[..., 19:21].copy(),
        )


#: Average speeds that set the shortest duration of a keyframe move (the min-jerk peak is
#: 1.875 times the average): hands (m/s), torso and pelvis angles (rad/s), pelvis height
#: (m/s). Targets this slow stay well inside the IK's joint speed limits.
MOVE_SPEED_HAND_M_S = 0.45
MOVE_SPEED_ANGLE_RAD_S = 0.6
MOVE_SPEED_HEIGHT_M_S = 0.2


def min_move_duration_s(a: Pose, b: Pose) -> float:
    """Shortest move from ``a`` to ``b`` at the ``MOVE_SPEED_*`` average speeds."""
    hand = float(np.max(np.linalg.norm(b.hands_t - a.hands_t, axis=-1))) / MOVE_SPEED_HAND_M_S
    angles = np.concatenate([b.torso_rpy - a.torso_rpy, b.pelvis_rpy - a.pelvis_rpy])
    angle = float(np.max(np.abs(angles))) / MOVE_SPEED_ANGLE_RAD_S
    height = abs(float(b.pelvis_dz - a.pelvis_dz)) / MOVE_SPEED_HEIGHT_M_S
    return max(hand, angle, height, 0.2)


class PoseTrack:
    """Min-jerk keyframes over ``Pose`` s (see ``Keyframes``); moves never run faster than
    ``min_move_duration_s``."""

    def __init__(self, pose0: Pose) -> None:
        self.keys = Keyframes(pose0.pack())

    @property
    def end_s(self) -> float:
        return self.keys.end_s

    @property
    def last(self) -> Pose:
        return Pose.unpack(self.keys.last)

    def move(self, dt_s: float, pose: Pose) -> PoseTrack:
        dt_s = max(float(dt_s), min_move_duration_s(self.last, pose))
        self.keys.move(dt_s, pose.pack())
        return self

    def hold(self, dt_s: float) -> PoseTrack:
        self.keys.hold(dt_s)
        return self

    def sample(self, t_s: np.ndarray) -> Pose:
        return Pose.unpack(self.keys.sample(t_s))


# ----------------------------------------------------------------------------------------
# From body-level trajectories to IK targets
# ----------------------------------------------------------------------------------------


def _mirror(p_left: np.ndarray) -> np.ndarray:
    """[2, 3] left / right hand points from a left-hand point (mirror y)."""
    p = np.asarray(p_left, dtype=float)
    return np.stack([p, p * np.array([1.0, -1.0, 1.0])])


def _assemble(
    t_s: np.ndarray,
    *,
    foot_pos_w: np.ndarray,
    foot_yaw_rad: np.ndarray,
    foot_stance: np.ndarray,
    com_xy_w: np.ndarray,
    heading_rad: np.ndarray,
    pelvis_z_m: np.ndarray,
    poses: Pose,
    hand_orientation_cost: float = 1.5,
    hand_quat_t: np.ndarray | None = None,
    wave_hz: float = 1.5,
    g1: G1 | None = None,
) -> IkTargets:
    """World-frame ``IkTargets`` from heading-relative poses and the base trajectories."""
    g1 = g1 or load_g1()
    geo = home_geometry(g1)
    n = t_s.shape[0]
    com_xy = com_xy_w + yaw_rotate_xy(heading_rad, poses.com_shift_h)
    pelvis_rpy = poses.pelvis_rpy
    pelvis_quat = quat_from_rpy(pelvis_rpy[:, 0], pelvis_rpy[:, 1], heading_rad + pelvis_rpy[:, 2])
    pelvis_pos = np.concatenate([com_xy, (pelvis_z_m + poses.pelvis_dz)[:, None]], axis=1)
    torso_rpy = poses.torso_rpy
    torso_quat = quat_from_rpy(torso_rpy[:, 0], torso_rpy[:, 1], heading_rad + torso_rpy[:, 2])
    torso_origin = pelvis_pos + quat_rotate(
        pelvis_quat, np.broadcast_to(geo.torso_offset_p, (n, 3))
    )
    hands_t = poses.hands_t.copy()
    phase = 2.0 * np.pi * wave_hz * t_s
    hands_t[:, :, 1] += poses.wave_amp * np.sin(phase)[:, None]
    hands_t[:, :, 2] -= 0.3 * poses.wave_amp * (np.sin(phase) ** 2)[:, None]
    hand_pos = torso_origin[:, None, :] + quat_rotate(torso_quat[:, None, :], hands_t)
    if hand_quat_t is None:
        hand_quat_t = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), (n, 2, 4))
    hand_quat = quat_mul(torso_quat[:, None, :], hand_quat_t)
    return IkTargets(
        fps=FPS,
        foot_pos_w=foot_pos_w,
        foot_yaw_rad=foot_yaw_rad,
        foot_stance=foot_stance,
        pelvis_pos_w=pelvis_pos,
        pelvis_quat_w=pelvis_quat,
        com_xy_w=com_xy,
        torso_quat_w=torso_quat,
        hand_pos_w=hand_pos,
        hand_weight=np.clip(poses.hand_weight, 0.0, None),
        hand_quat_w=hand_quat,
        hand_orientation_weight=hand_orientation_cost * np.clip(poses.hand_rot_weight, 0.0, None),
        posture_joint_pos_rad=g1.default_joint_pos_rad.copy(),
    )


def _time(duration_s: float) -> np.ndarray:
    n = round(duration_s * FPS) + 1
    return np.arange(n) / FPS


#: Nominal standing pelvis height (m); standing clips draw theirs within +/- 1.5 cm of it and
#: express height changes relative to it.
NOMINAL_STAND_HEIGHT_M = 0.755


def _standing_clip(
    rng: np.random.Generator,
    duration_s: float,
    g1: G1,
    track: PoseTrack,
    params: dict[str, object],
    *,
    wave_hz: float = 1.5,
) -> tuple[IkTargets, dict[str, object]]:
    """Targets of a standing clip: planted feet at a random stance width and toe-out, the
    CoM over the feet, heading 0, and the upper body from ``track``."""
    geo = home_geometry(g1)
    t_s = _time(duration_s)
    n = t_s.shape[0]
    width = rng.uniform(0.21, 0.26)
    toe_out = rng.uniform(0.0, 0.08)
    stand_z = NOMINAL_STAND_HEIGHT_M + rng.uniform(-0.015, 0.015)
    feet = np.array([[geo.feet_x_h, width / 2, 0.0], [geo.feet_x_h, -width / 2, 0.0]])
    mid = feet.mean(axis=0)[:2]
    targets = _assemble(
        t_s,
        foot_pos_w=np.broadcast_to(feet, (n, 2, 3)).copy(),
        foot_yaw_rad=np.broadcast_to(np.array([toe_out, -toe_out]), (n, 2)).copy(),
        foot_stance=np.ones((n, 2), dtype=bool),
        com_xy_w=np.broadcast_to(mid + geo.com_offset_h, (n, 2)).copy(),
        heading_rad=np.zeros(n),
        pelvis_z_m=np.full(n, stand_z),
        poses=track.sample(t_s),
        wave_hz=wave_hz,
        g1=g1,
    )
    params = {
        **params,
        "stance_width_m": round(width, 4),
        "toe_out_rad": round(toe_out, 4),
        "pelvis_height_m": round(stand_z, 4),
    }
    return targets, params


def _fill(
    duration_s: float,
    track: PoseTrack,
    next_pose: Callable[[int], tuple[Pose, float, float]],
) -> int:
    """Append (pose, move_s, hold_s) from ``next_pose(i)`` until the track covers the clip."""
    i = 0
    while track.end_s < duration_s:
        pose, move_s, hold_s = next_pose(i)
        track.move(move_s, pose).hold(hold_s)
        i += 1
    return i


def _sample_reach(rng: np.random.Generator, side: int, geo: _HomeGeometry) -> np.ndarray:
    """A random reachable hand point in the torso frame, in front of / beside the body."""
    sign = 1.0 if side == LEFT else -1.0
    shoulder = geo.shoulders_t[side]
    for _ in range(200):
        p = np.array(
            [rng.uniform(0.12, 0.46), sign * rng.uniform(-0.12, 0.48), rng.uniform(-0.28, 0.48)]
        )
        r = np.linalg.norm(p - shoulder)
        inside_torso = p[0] < 0.22 and sign * p[1] < 0.14
        low_in_front = p[2] < -0.1 and sign * p[1] < 0.18
        if 0.2 < r < 0.43 and not inside_torso and not low_in_front:
            return p
    return geo.rest_hands_t[side].copy()


# ----------------------------------------------------------------------------------------
# Standing upper-body kinds
# ----------------------------------------------------------------------------------------


def build_reach(rng: np.random.Generator, duration_s: float, g1: G1) -> tuple[IkTargets, dict]:
    """Reaching to random points with one or both hands; the torso twists and leans toward
    them and the pelvis lowers for low targets."""
    geo = home_geometry(g1)
    track = PoseTrack(Pose.rest(geo)).hold(rng.uniform(0.3, 0.8))

    def next_pose(i: int) -> tuple[Pose, float, float]:
        pose = Pose.rest(geo)
        if i > 0 and rng.uniform() < 0.15:
            return pose, rng.uniform(0.8, 1.5), rng.uniform(0.2, 0.8)
        which = rng.choice(3, p=[0.35, 0.35, 0.3])
        sides = [LEFT] if which == 0 else [RIGHT] if which == 1 else [LEFT, RIGHT]
        for s in sides:
            pose.hands_t[s] = _sample_reach(rng, s, geo)
        active = pose.hands_t[sides]
        mean = active.mean(axis=0)
        pose.torso_rpy[2] = np.clip(0.5 * np.arctan2(mean[1], max(mean[0], 0.1)), -0.5, 0.5)
        low = float(active[:, 2].min())
        if low < -0.1:
            pose.pelvis_dz = max(-0.15, (low + 0.1) * 0.8)
            pose.torso_rpy[1] = min(0.35, -(low + 0.1) * 1.2)
            pose.pelvis_rpy[1] = 0.5 * pose.torso_rpy[1]
        if float(active[:, 0].max()) > 0.38:
            pose.torso_rpy[1] += 0.1
        return pose, rng.uniform(0.7, 1.6), rng.uniform(0.1, 0.9)

    n = _fill(duration_s, track, next_pose)
    return _standing_clip(rng, duration_s, g1, track, {"num_reaches": n})


def build_wave(rng: np.random.Generator, duration_s: float, g1: G1) -> tuple[IkTargets, dict]:
    """Waving one or both hands raised beside the head, in bouts separated by rests."""
    geo = home_geometry(g1)
    which = int(rng.choice(3, p=[0.4, 0.4, 0.2]))
    sides = [LEFT] if which == 0 else [RIGHT] if which == 1 else [LEFT, RIGHT]
    wave_hz = rng.uniform(1.0, 2.0)
    track = PoseTrack(Pose.rest(geo)).hold(rng.uniform(0.3, 0.8))
    bouts = 0
    while track.end_s < duration_s:
        up = Pose.rest(geo)
        hand = np.array([rng.uniform(0.06, 0.2), rng.uniform(0.24, 0.34), rng.uniform(0.36, 0.5)])
        for s in sides:
            up.hands_t[s] = _mirror(hand)[s]
            up.wave_amp[s] = rng.uniform(0.05, 0.11)
        up.torso_rpy[0] = rng.uniform(-0.05, 0.05)
        track.move(rng.uniform(0.6, 1.0), up).hold(rng.uniform(1.5, 3.5))
        track.move(rng.uniform(0.6, 1.0), Pose.rest(geo)).hold(rng.uniform(0.4, 1.5))
        bouts += 1
    params = {"sides": [int(s) for s in sides], "wave_hz": round(wave_hz, 3), "bouts": bouts}
    return _standing_clip(rng, duration_s, g1, track, params, wave_hz=wave_hz)


#: Raised-arm poses of the left hand in the torso frame (m); the right hand mirrors them.
HANDS_UP_POSES: dict[str, tuple[float, float, float]] = {
    "overhead": (0.06, 0.13, 0.6),
    "high_v": (0.12, 0.3, 0.54),
    "t_pose": (0.0, 0.5, 0.26),
    "front_high": (0.3, 0.16, 0.45),
    "front_shoulder": (0.38, 0.18, 0.26),
}


def build_hands_up(rng: np.random.Generator, duration_s: float, g1: G1) -> tuple[IkTargets, dict]:
    """Both hands raised through overhead / V / T / forward poses, with returns to rest."""
    geo = home_geometry(g1)
    names = list(HANDS_UP_POSES)
    track = PoseTrack(Pose.rest(geo)).hold(rng.uniform(0.3, 0.8))
    chosen: list[str] = []

    def next_pose(i: int) -> tuple[Pose, float, float]:
        pose = Pose.rest(geo)
        if i > 0 and rng.uniform() < 0.25:
            chosen.append("rest")
            return pose, rng.uniform(0.7, 1.3), rng.uniform(0.3, 0.8)
        left = names[rng.integers(len(names))]
        right = left if rng.uniform() < 0.75 else names[rng.integers(len(names))]
        chosen.append(left if left == right else f"{left}/{right}")
        for s, name in ((LEFT, left), (RIGHT, right)):
            pose.hands_t[s] = _mirror(np.asarray(HANDS_UP_POSES[name]))[s]
            pose.hands_t[s] += rng.uniform(-0.035, 0.035, size=3)
        pose.torso_rpy[1] = rng.uniform(-0.08, 0.05)
        return pose, rng.uniform(0.7, 1.4), rng.uniform(0.3, 1.2)

    _fill(duration_s, track, next_pose)
    return _standing_clip(rng, duration_s, g1, track, {"poses": chosen})


def build_cross_arms(rng: np.random.Generator, duration_s: float, g1: G1) -> tuple[IkTargets, dict]:
    """Crossing the forearms in front of the chest and opening them again."""
    geo = home_geometry(g1)
    track = PoseTrack(Pose.rest(geo)).hold(rng.uniform(0.3, 0.8))
    crosses = 0
    while track.end_s < duration_s:
        crossed = Pose.rest(geo)
        top = int(rng.integers(2))  # the hand whose forearm lies in front and higher
        bottom = 1 - top
        sign_top = 1.0 if top == LEFT else -1.0
        crossed.hands_t[bottom] = [
            rng.uniform(0.2, 0.25),
            sign_top * rng.uniform(0.08, 0.13),
            rng.uniform(0.0, 0.08),
        ]
        crossed.hands_t[top] = [
            rng.uniform(0.29, 0.34),
            -sign_top * rng.uniform(0.08, 0.13),
            rng.uniform(0.16, 0.24),
        ]
        track.move(rng.uniform(1.0, 1.6), crossed).hold(rng.uniform(0.8, 2.0))
        opened = Pose.rest(geo)
        if rng.uniform() < 0.5:
            opened.hands_t = _mirror(
                np.array([0.3, rng.uniform(0.18, 0.26), rng.uniform(-0.05, 0.1)])
            )
        track.move(rng.uniform(0.9, 1.5), opened).hold(rng.uniform(0.3, 1.0))
        crosses += 1
    return _standing_clip(rng, duration_s, g1, track, {"crosses": crosses})


def _carry_pose(geo: _HomeGeometry, center_t: np.ndarray, width_m: float, tilt_m: float) -> Pose:
    pose = Pose.rest(geo)
    pose.hands_t[LEFT] = center_t + np.array([0.0, width_m / 2, tilt_m])
    pose.hands_t[RIGHT] = center_t + np.array([0.0, -width_m / 2, -tilt_m])
    pose.hand_rot_weight[:] = 1.0
    return pose


def build_carry(rng: np.random.Generator, duration_s: float, g1: G1) -> tuple[IkTargets, dict]:
    """Holding an object with both hands in front, palms facing each other, moving it about
    and sometimes lowering it (pelvis down, torso leaning)."""
    geo = home_geometry(g1)
    width = rng.uniform(0.24, 0.42)
    track = PoseTrack(Pose.rest(geo)).hold(rng.uniform(0.3, 0.6))
    lows = 0

    def next_pose(i: int) -> tuple[Pose, float, float]:
        nonlocal lows
        center = np.array(
            [rng.uniform(0.26, 0.4), rng.uniform(-0.08, 0.08), rng.uniform(-0.12, 0.2)]
        )
        pose = _carry_pose(geo, center, width, rng.uniform(-0.04, 0.04))
        pose.torso_rpy[2] = rng.uniform(-0.3, 0.3)
        if i > 0 and rng.uniform() < 0.25:
            lows += 1
            pose = _carry_pose(
                geo,
                np.array([rng.uniform(0.3, 0.38), 0.0, rng.uniform(-0.3, -0.2)]),
                width,
                0.0,
            )
            pose.pelvis_dz = rng.uniform(-0.17, -0.1)
            pose.torso_rpy[1] = rng.uniform(0.2, 0.35)
            pose.pelvis_rpy[1] = rng.uniform(0.1, 0.25)
        return pose, rng.uniform(0.9, 1.8), rng.uniform(0.3, 1.5)

    _fill(duration_s, track, next_pose)
    params = {"object_width_m": round(width, 4), "low_lifts": lows}
    return _standing_clip(rng, duration_s, g1, track, params)


# ----------------------------------------------------------------------------------------
# Height and torso kinds
# ----------------------------------------------------------------------------------------


def _arm_pose(rng: np.random.Generator, mode: str, geo: _HomeGeometry, pose: Pose) -> Pose:
    if mode == "forward":
        pose.hands_t = _mirror(
            np.array([rng.uniform(0.33, 0.4), rng.uniform(0.16, 0.22), rng.uniform(0.1, 0.2)])
        )
    elif mode == "chest":
        pose.hands_t = _mirror(
            np.array([rng.uniform(0.24, 0.28), rng.uniform(0.1, 0.14), rng.uniform(0.05, 0.12)])
        )
    elif mode == "out":
        pose.hands_t = _mirror(
            np.array([rng.uniform(0.0, 0.1), rng.uniform(0.42, 0.48), rng.uniform(0.1, 0.22)])
        )
    else:  # rest: the posture task holds the arms
        pose.hand_weight[:] = 0.15
    return pose


def build_squat(rng: np.random.Generator, duration_s: float, g1: G1) -> tuple[IkTargets, dict]:
    """Repeated squats to random depths, hips back and torso forward over planted feet."""
    geo = home_geometry(g1)
    arms = str(rng.choice(["forward", "chest", "rest"], p=[0.45, 0.25, 0.3]))
    stand = _arm_pose(rng, "rest", geo, Pose.rest(geo))
    track = PoseTrack(stand).hold(rng.uniform(0.3, 0.8))
    depths: list[float] = []
    base_z = NOMINAL_STAND_HEIGHT_M
    while track.end_s < duration_s:
        down = _arm_pose(rng, arms, geo, Pose.rest(geo))
        z = rng.uniform(0.52, 0.65)
        depths.append(round(z, 3))
        depth = (base_z - z) / 0.23
        down.pelvis_dz = z - base_z
        down.pelvis_rpy[1] = rng.uniform(0.25, 0.45) * depth + 0.05
        down.torso_rpy[1] = rng.uniform(0.15, 0.35) * depth + 0.05
        track.move(rng.uniform(1.0, 1.7), down).hold(rng.uniform(0.0, 0.6))
        track.move(rng.uniform(1.0, 1.7), stand).hold(rng.uniform(0.3, 1.0))
    return _standing_clip(rng, duration_s, g1, track, {"arms": arms, "depths_m": depths})


def build_height_change(
    rng: np.random.Generator, duration_s: float, g1: G1
) -> tuple[IkTargets, dict]:
    """Slow changes of pelvis height with weight shifts and relaxed arm poses."""
    geo = home_geometry(g1)
    track = PoseTrack(Pose.rest(geo)).hold(rng.uniform(0.3, 0.8))
    levels: list[float] = []
    base_z = NOMINAL_STAND_HEIGHT_M

    def next_pose(i: int) -> tuple[Pose, float, float]:
        mode = str(rng.choice(["rest", "forward", "chest", "out"], p=[0.4, 0.25, 0.2, 0.15]))
        pose = _arm_pose(rng, mode, geo, Pose.rest(geo))
        z = rng.uniform(0.57, 0.79)
        levels.append(round(z, 3))
        depth = max(0.0, (base_z - z) / 0.2)
        pose.pelvis_dz = z - base_z
        pose.pelvis_rpy[1] = rng.uniform(0.15, 0.35) * depth
        pose.torso_rpy[1] = rng.uniform(0.05, 0.25) * depth
        pose.com_shift_h[1] = rng.uniform(-0.04, 0.04)
        pose.pelvis_rpy[0] = -0.5 * pose.com_shift_h[1]
        return pose, rng.uniform(1.0, 2.4), rng.uniform(0.3, 1.5)

    _fill(duration_s, track, next_pose)
    return _standing_clip(rng, duration_s, g1, track, {"levels_m": levels})


def build_torso_twist_lean(
    rng: np.random.Generator, duration_s: float, g1: G1
) -> tuple[IkTargets, dict]:
    """Twisting the torso and leaning it forward, sideways and back (waist and hips)."""
    geo = home_geometry(g1)
    arms = str(rng.choice(["rest", "out", "forward"], p=[0.5, 0.25, 0.25]))
    neutral = _arm_pose(rng, arms, geo, Pose.rest(geo))
    track = PoseTrack(Pose.rest(geo)).move(1.0, neutral).hold(rng.uniform(0.2, 0.6))
    moves: list[str] = []

    def next_pose(i: int) -> tuple[Pose, float, float]:
        pose = neutral.copy()
        what = str(
            rng.choice(
                ["twist", "forward", "side", "back", "twist_lean", "neutral"],
                p=[0.25, 0.2, 0.2, 0.1, 0.15, 0.1],
            )
        )
        moves.append(what)
        if what in ("twist", "twist_lean"):
            pose.torso_rpy[2] = rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.9)
            pose.pelvis_rpy[2] = 0.15 * pose.torso_rpy[2]
        if what in ("forward", "twist_lean"):
            lean = rng.uniform(0.2, 0.75)
            pose.torso_rpy[1] = lean
            pose.pelvis_rpy[1] = 0.45 * lean
            pose.pelvis_dz = -0.05 * lean
        if what == "side":
            pose.torso_rpy[0] = rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.38)
            pose.com_shift_h[1] = -0.05 * np.sign(pose.torso_rpy[0])
        if what == "back":
            pose.torso_rpy[1] = -rng.uniform(0.08, 0.2)
        return pose, rng.uniform(0.8, 1.8), rng.uniform(0.2, 1.0)

    _fill(duration_s, track, next_pose)
    return _standing_clip(rng, duration_s, g1, track, {"arms": arms, "moves": moves})


# ----------------------------------------------------------------------------------------
# Stepping kinds
# ----------------------------------------------------------------------------------------

_WALK_KINDS = ("turn_in_place", "walk_straight", "walk_curved", "walk_backward", "walk_sideways")
#: Largest fore-aft distance between the feet in double support (m): with flat feet (no
#: heel-off) a longer step straightens the trailing knee.
MAX_STEP_LENGTH_M = 0.22


def _walk_command(
    rng: np.random.Generator, kind: str, period_s: float
) -> tuple[float, float, float]:
    """Body-frame cruise command (vx m/s, vy m/s, yaw rate rad/s) of a stepping kind."""
    sign = float(rng.choice([-1.0, 1.0]))
    vmax = MAX_STEP_LENGTH_M / period_s
    if kind == "turn_in_place":
        cmd = (0.0, 0.0, sign * rng.uniform(0.45, 0.85))
    elif kind == "walk_straight":
        cmd = (min(rng.uniform(0.2, 0.5), vmax), 0.0, rng.uniform(-0.05, 0.05))
    elif kind == "walk_curved":
        cmd = (min(rng.uniform(0.2, 0.45), 0.9 * vmax), 0.0, sign * rng.uniform(0.2, 0.5))
    elif kind == "walk_backward":
        cmd = (-min(rng.uniform(0.15, 0.32), 0.75 * vmax), 0.0, rng.uniform(-0.08, 0.08))
    elif kind == "walk_sideways":
        cmd = (rng.uniform(-0.04, 0.04), sign * rng.uniform(0.04, 0.075) / period_s, 0.0)
    else:  # pragma: no cover - guarded by build_targets
        raise KeyError(kind)
    return (float(cmd[0]), float(cmd[1]), float(cmd[2]))


def build_walk(
    kind: str, rng: np.random.Generator, duration_s: float, g1: G1
) -> tuple[IkTargets, dict]:
    """Turning in place or walking from a footstep plan (see ``procedural_gait``), with a
    LIP centre-of-mass path, swinging arms or carried hands."""
    geo = home_geometry(g1)
    t_s = _time(duration_s)
    single_s = rng.uniform(0.38, 0.5)
    double_s = rng.uniform(0.1, 0.18)
    if kind == "turn_in_place":
        single_s = rng.uniform(0.4, 0.5)
        double_s = rng.uniform(0.12, 0.2)
    period_s = single_s + double_s
    command = _walk_command(rng, kind, period_s)
    width = rng.uniform(0.22, 0.26)
    lift = rng.uniform(0.05, 0.09)
    start_s = rng.uniform(0.7, 1.1)
    end_s = 0.8
    steps_fit = int(np.floor((duration_s - start_s - end_s + double_s) / period_s))
    schedule = None
    if kind in ("walk_curved", "turn_in_place") and steps_fit > 6 and rng.uniform() < 0.35:
        flip = int(rng.integers(3, steps_fit - 3))
        schedule = np.where(np.arange(steps_fit) < flip, command[2], -command[2])
    plan = plan_footsteps(
        command,
        duration_s=duration_s,
        width_m=width,
        single_support_s=single_s,
        double_support_s=double_s,
        lift_m=lift,
        start_stand_s=start_s,
        end_stand_s=end_s,
        yaw_rate_schedule=schedule,
    )
    pelvis_z = rng.uniform(0.71, 0.75)
    gait = gait_trajectories(plan, t_s, com_height_m=geo.com_z_m - (0.78 - pelvis_z))
    # Feet in the plan are at x = 0 around the start; shift so the CoM starts over them.
    n = t_s.shape[0]
    heading = gait.heading_rad
    com_xy = gait.com_xy_w + yaw_rotate_xy(heading, np.broadcast_to(geo.com_offset_h, (n, 2)))
    arms = str(rng.choice(["swing", "carry"], p=[0.75, 0.25]))
    rest = Pose.rest(geo)
    hands = np.broadcast_to(rest.hands_t, (n, 2, 3)).copy()
    hand_weight = np.full((n, 2), 0.6)
    hand_rot_weight = np.zeros((n, 2))
    if arms == "swing":
        gain = rng.uniform(0.3, 0.55)
        rel = gait.foot_pos_w[:, :, :2] - gait.com_xy_w[:, None, :]
        forward = np.cos(heading)[:, None] * rel[..., 0] + np.sin(heading)[:, None] * rel[..., 1]
        swing = gain * forward[:, ::-1]  # each hand swings with the opposite foot
        hands[:, :, 0] += swing
        hands[:, :, 1] += np.array([0.012, -0.012])
        hands[:, :, 2] += 3.0 * swing**2
    else:
        center = np.array([rng.uniform(0.26, 0.36), 0.0, rng.uniform(-0.05, 0.15)])
        obj_w = rng.uniform(0.24, 0.4)
        carry = _carry_pose(geo, center, obj_w, 0.0)
        blend = np.clip(t_s / max(start_s, 0.5), 0.0, 1.0)
        blend = blend * blend * (3 - 2 * blend)
        hands = rest.hands_t + blend[:, None, None] * (carry.hands_t - rest.hands_t)
        hand_weight[:] = 1.0
        hand_rot_weight[:] = blend[:, None]
    lean = 0.08 * command[0] / 0.5 if command[0] > 0 else 0.0
    poses = Pose(
        hands_t=hands,
        hand_weight=hand_weight,
        torso_rpy=np.broadcast_to(np.array([0.0, lean + 0.02, 0.0]), (n, 3)).copy(),
        pelvis_dz=np.zeros(n),
        pelvis_rpy=np.broadcast_to(np.array([0.0, lean, 0.0]), (n, 3)).copy(),
        com_shift_h=np.zeros((n, 2)),
        wave_amp=np.zeros((n, 2)),
        hand_rot_weight=hand_rot_weight,
    )
    targets = _assemble(
        t_s,
        foot_pos_w=gait.foot_pos_w,
        foot_yaw_rad=gait.foot_yaw_rad,
        foot_stance=gait.foot_stance,
        com_xy_w=com_xy,
        heading_rad=heading,
        pelvis_z_m=np.full(n, pelvis_z),
        poses=poses,
        g1=g1,
    )
    params: dict[str, object] = {
        "arms": arms,
        "pelvis_height_m": round(pelvis_z, 4),
        "gait": plan.summary(),
    }
    return targets, params


#: Builders of the standing kinds, by kind name.
STANDING_BUILDERS: dict[str, Callable[[np.random.Generator, float, G1], tuple[IkTargets, dict]]] = {
    "reach": build_reach,
    "wave": build_wave,
    "hands_up": build_hands_up,
    "cross_arms": build_cross_arms,
    "carry": build_carry,
    "squat": build_squat,
    "height_change": build_height_change,
    "torso_twist_lean": build_torso_twist_lean,
}

#: Stepping kinds (footstep plans).
STEPPING_KINDS: tuple[str, ...] = _WALK_KINDS


def build_targets(
    kind: str, rng: np.random.Generator, duration_s: float, g1: G1 | None = None
) -> tuple[IkTargets, dict]:
    """IK targets and parameters of one clip of ``kind``."""
    g1 = g1 or load_g1()
    if kind in STANDING_BUILDERS:
        return STANDING_BUILDERS[kind](rng, duration_s, g1)
    if kind in STEPPING_KINDS:
        return build_walk(kind, rng, duration_s, g1)
    raise KeyError(kind)
