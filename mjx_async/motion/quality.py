"""Quality figures of a ``MotionClip``: keypoint workspace, heights, feet, joint limits.

``clip_quality`` runs FK once (``kinematics.clip_kinematics``) and reports plain numbers in
a frozen ``ClipQuality``; ``format_quality`` renders them for the CLI. Used by the motion
import / info commands and by the procedural generator's checks.

Frames: ``_w`` is the world frame; ``_heading`` is the root heading frame of each frame
(origin at the pelvis projected on z = 0, yaw of the pelvis, z up), so its z is height
above the floor and x points where the robot faces.

Feet are the model's foot sole sites (``robot.FOOT_SITE_NAMES``); heights are their z.

Stance and slip (per foot). A foot is in stance at a frame when both hold:

* its height is below ``floor + STANCE_HEIGHT_M``, where ``floor`` is the clip's floor
  level: the ``FLOOR_PERCENTILE``-th percentile over frames of the lowest foot height (a
  robust "lowest foot height": a few glitched frames do not move it);
* its vertical speed is below ``STANCE_VSPEED_MPS`` and its horizontal speed below
  ``STANCE_HSPEED_MPS`` (central differences): a foot sweeping low over the floor faster
  than that is a low swing, not a slipping stance foot.

Foot slip is the largest horizontal distance a foot site moves from where it stood at the
start of a contiguous stance phase, over all stance phases of both feet (m): slow drift
of a planted foot accumulates over the phase.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from mjx_async import geometry as geo
from mjx_async.motion.clip import MotionClip
from mjx_async.motion.kinematics import ClipKinematics, _bucket, _pad_last, clip_kinematics
from mjx_async.motion.repair import start_glitch_frames

#: A joint within this of a limit counts as at the limit (rad).
AT_LIMIT_RAD = 0.01
#: ``format_quality`` flags joint speeds above this (rad/s).
JOINT_SPEED_WARN_RADPS = 15.0

#: A foot within this height of the clip's floor level may be in stance (m).
STANCE_HEIGHT_M = 0.025
#: ... and only if its vertical speed is below this (m/s) ...
STANCE_VSPEED_MPS = 0.15
#: ... and its horizontal speed below this (m/s).
STANCE_HSPEED_MPS = 0.5
#: Percentile of the per-frame lowest foot height taken as the clip's floor level.
FLOOR_PERCENTILE = 5.0


@dataclasses.dataclass(frozen=True, eq=False)
class ClipQuality:
    """Quality figures of one clip (arrays are read-only numpy).

    Attributes:
      name, source: the clip's name and source.
      duration_s: ``(T - 1) / fps``.
      fps: frame rate (Hz).
      num_frames: ``T``.
      keypoint_pos_min_w, keypoint_pos_max_w: [3, 3] per keypoint (head, left hand, right
        hand) per axis (x, y, z): min / max position in the world frame (m).
      keypoint_pos_min_heading, keypoint_pos_max_heading: [3, 3] the same in the root
        heading frame (m).
      pelvis_height_min_m, pelvis_height_max_m: pelvis (root) height range (m).
      lowest_foot_height_min_m, lowest_foot_height_max_m: min / max over frames of the
        lower foot site's height (m); the max is large during jumps or flight phases.
      foot_floor_m: the clip's floor level used for stance (see module docstring) (m).
      foot_penetration_m: deepest foot site below z = 0 (m, >= 0; 0 if none).
      foot_slip_m: largest horizontal stance displacement of a foot site (m).
      stance_fraction: fraction of (frame, foot) pairs in stance.
      root_speed_max_mps: largest pelvis linear speed (m/s).
      root_angvel_max_radps: largest pelvis angular speed (rad/s).
      joint_limit_violations: number of (frame, joint) entries outside the joint limits.
      joint_limit_max_excess_rad: largest excursion beyond a limit (rad, 0 if none).
      joint_limit_worst_joint: the joint of that excursion ("" if none).
      joint_speed_max_radps: largest joint speed between two consecutive frames
        (|delta q| x fps, rad/s); above ``JOINT_SPEED_WARN_RADPS`` it is likely a glitch that
        kicks a robot reset there (reference state initialisation copies it).
      joint_speed_worst_joint / joint_speed_worst_frame: where it is (frame ``i``: between
        frames ``i`` and ``i + 1``; "" and -1 for a one-frame clip).
      joint_at_limit_fraction: fraction of frames with some joint within
        ``AT_LIMIT_RAD`` of a limit (retargeting that clamps, e.g. knees locked straight).
      joint_at_limit_worst_joint: the joint most often there ("" if none).
      start_glitch_frames: leading frames that jump to the next one
        (``motion.repair.start_glitch_frames``; ``motions import --trim-start-glitches``
        drops them).
    """

    name: str
    source: str
    duration_s: float
    fps: float
    num_frames: int
    keypoint_pos_min_w: np.ndarray
    keypoint_pos_max_w: np.ndarray
    keypoint_pos_min_heading: np.ndarray
    keypoint_pos_max_heading: np.ndarray
    pelvis_height_min_m: float
    pelvis_height_max_m: float
    lowest_foot_height_min_m: float
    lowest_foot_height_max_m: float
    foot_floor_m: float
    foot_penetration_m: float
    foot_slip_m: float
    stance_fraction: float
    root_speed_max_mps: float
    root_angvel_max_radps: float
    joint_limit_violations: int
    joint_limit_max_excess_rad: float
    joint_limit_worst_joint: str
    joint_speed_max_radps: float = 0.0
    joint_speed_worst_joint: str = ""
    joint_speed_worst_frame: int = -1
    joint_at_limit_fraction: float = 0.0
    joint_at_limit_worst_joint: str = ""
    start_glitch_frames: int = 0

    def to_dict(self) -> dict[str, object]:
        """Plain Python values (lists for arrays), e.g. for JSON."""
        out: dict[str, object] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def stance_mask(foot_pos_w: np.ndarray, fps: float) -> tuple[np.ndarray, float]:
    """Stance flags ``[T, 2]`` of the foot sites and the clip's floor level (m).

    Args:
      foot_pos_w: ``[T, 2, 3]`` foot site positions in the world frame (m).
      fps: frame rate (Hz).
    """
    z = foot_pos_w[..., 2]
    floor = float(np.percentile(z.min(axis=1), FLOOR_PERCENTILE))
    vel = np.gradient(foot_pos_w, 1.0 / fps, axis=0, edge_order=1)
    speed_h = np.linalg.norm(vel[..., :2], axis=-1)
    stance = (
        (z < floor + STANCE_HEIGHT_M)
        & (np.abs(vel[..., 2]) < STANCE_VSPEED_MPS)
        & (speed_h < STANCE_HSPEED_MPS)
    )
    return stance, floor


def stance_slip_m(foot_pos_w: np.ndarray, stance: np.ndarray) -> float:
    """Largest horizontal distance from a stance phase's first position (m).

    Args:
      foot_pos_w: ``[T, F, 3]`` foot positions (m).
      stance: ``[T, F]`` stance flags.
    """
    slip = 0.0
    for f in range(stance.shape[1]):
        flags = stance[:, f].astype(np.int8)
        edges = np.diff(np.concatenate([[0], flags, [0]]))
        starts = np.nonzero(edges == 1)[0]
        ends = np.nonzero(edges == -1)[0]
        for s, e in zip(starts, ends, strict=True):
            xy = foot_pos_w[s:e, f, :2]
            slip = max(slip, float(np.max(np.linalg.norm(xy - xy[0], axis=1))))
    return slip


@jax.jit
def _keypoints_in_heading_frame(root_pos_w, root_quat_w, kp_pos_w):
    heading = geo.heading_frame(root_pos_w, root_quat_w)  # [P, 7]
    return geo.se3_apply(geo.se3_inverse(heading)[:, None], kp_pos_w)


def clip_quality(clip: MotionClip, kinematics: ClipKinematics | None = None) -> ClipQuality:
    """Compute the quality figures of ``clip`` (FK once; pass ``kinematics`` to reuse it)."""
    from mjx_async.robot import JOINT_NAMES, load_g1

    kin = clip_kinematics(clip) if kinematics is None else kinematics
    kp_pos_w = np.asarray(kin.keypoint_pose_w[..., :3], dtype=np.float64)  # [T, 3, 3]
    # Padded to the FK's bucket length: one compile serves clips of many lengths.
    n, padded = clip.num_frames, _bucket(clip.num_frames)
    kp_pos_h = np.asarray(
        _keypoints_in_heading_frame(
            _pad_last(clip.root_pos_w, padded),
            _pad_last(clip.root_quat_w, padded),
            _pad_last(kp_pos_w, padded),
        ),
        np.float64,
    )[:n]

    foot = np.asarray(kin.foot_pos_w, dtype=np.float64)
    lowest = foot[..., 2].min(axis=1)
    stance, floor = stance_mask(foot, clip.fps)

    rng = load_g1().joint_range_rad
    q = clip.joint_pos
    excess = np.maximum(rng[:, 0] - q, q - rng[:, 1])
    violations = int(np.count_nonzero(excess > 0.0))
    worst = np.unravel_index(int(np.argmax(excess)), excess.shape)
    speed = np.abs(np.diff(q, axis=0)) * clip.fps  # [T - 1, J]
    fast = np.unravel_index(int(np.argmax(speed)), speed.shape) if speed.size else (-1, -1)
    at_limit = excess > -AT_LIMIT_RAD  # [T, J]
    limit_joint = int(np.argmax(at_limit.sum(axis=0)))

    def ro(a: np.ndarray) -> np.ndarray:
        a = np.array(a, dtype=np.float64)
        a.setflags(write=False)
        return a

    return ClipQuality(
        name=clip.name,
        source=clip.source,
        duration_s=float(clip.duration_s),
        fps=float(clip.fps),
        num_frames=clip.num_frames,
        keypoint_pos_min_w=ro(kp_pos_w.min(axis=0)),
        keypoint_pos_max_w=ro(kp_pos_w.max(axis=0)),
        keypoint_pos_min_heading=ro(kp_pos_h.min(axis=0)),
        keypoint_pos_max_heading=ro(kp_pos_h.max(axis=0)),
        pelvis_height_min_m=float(clip.root_pos_w[:, 2].min()),
        pelvis_height_max_m=float(clip.root_pos_w[:, 2].max()),
        lowest_foot_height_min_m=float(lowest.min()),
        lowest_foot_height_max_m=float(lowest.max()),
        foot_floor_m=floor,
        foot_penetration_m=float(max(0.0, -foot[..., 2].min())),
        foot_slip_m=stance_slip_m(foot, stance),
        stance_fraction=float(stance.mean()),
        root_speed_max_mps=float(np.linalg.norm(kin.root_linvel_w, axis=-1).max()),
        root_angvel_max_radps=float(np.linalg.norm(kin.root_angvel_w, axis=-1).max()),
        joint_limit_violations=violations,
        joint_limit_max_excess_rad=float(max(0.0, excess[worst])),
        joint_limit_worst_joint=JOINT_NAMES[worst[1]] if violations else "",
        joint_speed_max_radps=float(speed[fast]) if speed.size else 0.0,
        joint_speed_worst_joint=JOINT_NAMES[fast[1]] if speed.size else "",
        joint_speed_worst_frame=int(fast[0]),
        joint_at_limit_fraction=float(at_limit.any(axis=1).mean()),
        joint_at_limit_worst_joint=JOINT_NAMES[limit_joint] if at_limit.any() else "",
        start_glitch_frames=start_glitch_frames(clip),
    )


def format_quality(q: ClipQuality) -> str:
    """A few human-readable lines for the CLI."""
    from mjx_async.robot import KEYPOINT_NAMES

    lines = [
        f"{q.name}: {q.num_frames} frames at {q.fps:g} Hz ({q.duration_s:.2f} s)"
        + (f"  [{q.source}]" if q.source else ""),
        f"  pelvis height {q.pelvis_height_min_m:.3f} .. {q.pelvis_height_max_m:.3f} m; "
        f"max root speed {q.root_speed_max_mps:.2f} m/s, {q.root_angvel_max_radps:.2f} rad/s",
        f"  lowest foot {q.lowest_foot_height_min_m * 100:.1f} .. "
        f"{q.lowest_foot_height_max_m * 100:.1f} cm; "
        f"penetration {q.foot_penetration_m * 100:.1f} cm; slip {q.foot_slip_m * 100:.1f} cm "
        f"(stance {q.stance_fraction:.0%})",
    ]
    for k, name in enumerate(KEYPOINT_NAMES):
        lo, hi = q.keypoint_pos_min_heading[k], q.keypoint_pos_max_heading[k]
        ranges = ", ".join(f"{a} {lo[i]:+.2f}..{hi[i]:+.2f}" for i, a in enumerate("xyz"))
        lines.append(f"  {name:<10s} (heading frame, m) {ranges}")
    if q.joint_limit_violations:
        lines.append(
            f"  joint limits: {q.joint_limit_violations} violations, worst "
            f"{q.joint_limit_worst_joint} by {q.joint_limit_max_excess_rad:.3f} rad"
        )
    else:
        lines.append("  joint limits: ok")
    if q.joint_at_limit_fraction > 0:
        lines.append(
            f"  at a joint limit (within {AT_LIMIT_RAD} rad) in {q.joint_at_limit_fraction:.0%} "
            f"of frames, most often {q.joint_at_limit_worst_joint}"
        )
    flag = "  (GLITCH?)" if q.joint_speed_max_radps > JOINT_SPEED_WARN_RADPS else ""
    lines.append(
        f"  max joint speed {q.joint_speed_max_radps:.1f} rad/s ({q.joint_speed_worst_joint}, "
        f"frame {q.joint_speed_worst_frame}){flag}"
    )
    if q.start_glitch_frames:
        lines.append(
            f"  start glitch: the first {q.start_glitch_frames} frame(s) jump to the next "
            "one (import with --trim-start-glitches to drop them)"
        )
    return "\n".join(lines)
