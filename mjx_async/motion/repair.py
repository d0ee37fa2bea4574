"""Repair of retargeting glitches in a ``MotionClip``: joint jumps faster than a limit.

Retargeted mocap sometimes switches IK branch between two frames: an arm joint jumps by
more than a radian in 1/60 s (20-76 rad/s in 13 of the 15 g1_moves clips; the first frame
of two TWIST2 walks jumps 0.7 rad at 30 fps). No robot can follow such a jump, and
reference state initialisation at such a frame copies its huge joint velocity.

``limit_joint_speed`` bounds every joint's speed between consecutive frames by
``max_speed_radps``: a slew-rate limiter run forward in time and one run backward, then
averaged. Each pass keeps to the limit, so their mean does too. Where the clip already
keeps to the limit, both passes equal it and nothing changes. A jump becomes a ramp
centred on it. The root pose is left alone. ``repair_clip`` applies it to a clip and
records what it did in the metadata.

Teleoperation captures can also start with frames that do not belong to the motion: four
of the five TWIST2 walks begin with 1-3 frames whose root sits 1-5 cm (walk_004: metres)
from the next frame's (the recorder's origin) and whose legs are 0.3-0.75 rad off. The
following frames move a few millimetres each. A reset at frame 0 copies that jump as a
0.4-1.5 m/s root velocity and a 10-22 rad/s joint velocity, and the robot stumbles within
a second. ``start_glitch_frames`` counts such leading frames. A frame counts when its step
to the next frame (root or some joint) is faster than a floor (``root_floor_mps``,
``joint_floor_radps``) and than ``ratio`` times the median step over the ``lookahead``
steps after it. A clip that starts already moving has steps of similar size, so the ratio
test keeps its first frame. ``trim_start_glitches`` drops the frames it counts and records
that in the metadata.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip


def _slew(q: np.ndarray, step: float) -> np.ndarray:
    out = q.copy()
    for t in range(1, len(q)):
        d = q[t] - out[t - 1]
        out[t] = np.where(np.abs(d) <= step, q[t], out[t - 1] + np.clip(d, -step, step))
    return out


def check_max_joint_speed(max_speed_radps: object) -> float:
    """The limit as a float; ``MotionError`` naming it unless finite and > 0 rad/s."""
    ok = isinstance(max_speed_radps, int | float) and not isinstance(max_speed_radps, bool)
    if not ok or not math.isfinite(max_speed_radps) or max_speed_radps <= 0:  # type: ignore[arg-type]
        raise MotionError(
            f"max joint speed must be a finite number > 0 rad/s, got {max_speed_radps!r}"
        )
    return float(max_speed_radps)  # type: ignore[arg-type]


def limit_joint_speed(joint_pos: np.ndarray, fps: float, max_speed_radps: float) -> np.ndarray:
    """``joint_pos`` ``[T, J]`` (rad) with every joint's frame-to-frame speed at most
    ``max_speed_radps`` (rad/s), changed only around the frames that exceed it."""
    q = np.asarray(joint_pos, dtype=np.float64)
    step = check_max_joint_speed(max_speed_radps) / float(fps)
    # Two passes that each keep to the limit; a float64 rounding slack keeps their mean at
    # or under it.
    step *= 1.0 - 1e-12
    forward = _slew(q, step)
    backward = _slew(q[::-1], step)[::-1]
    return 0.5 * (forward + backward)


def repair_clip(clip: MotionClip, max_joint_speed_radps: float) -> MotionClip:
    """``clip`` with its joint speeds limited (``limit_joint_speed``). The metadata gets
    ``repair_max_joint_speed_radps`` and ``repair_frames_changed`` (frames where some
    joint moved by more than 1e-9 rad)."""
    q = np.asarray(clip.joint_pos, dtype=np.float64)
    fixed = limit_joint_speed(q, clip.fps, max_joint_speed_radps)
    changed = int(np.count_nonzero(np.abs(fixed - q).max(axis=1) > 1e-9))
    metadata = {
        **clip.metadata,
        "repair_max_joint_speed_radps": f"{float(max_joint_speed_radps):g}",
        "repair_frames_changed": str(changed),
    }
    return clip.replace(joint_pos=fixed.astype(clip.joint_pos.dtype), metadata=metadata)


START_GLITCH_MAX_FRAMES = 5


def _step_speeds(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    """[T - 1] root speed (m/s) and largest joint speed (rad/s) between consecutive frames."""
    fps = float(clip.fps)
    root = np.linalg.norm(np.diff(np.asarray(clip.root_pos_w, np.float64), axis=0), axis=1)
    joint = np.abs(np.diff(np.asarray(clip.joint_pos, np.float64), axis=0)).max(axis=1)
    return root * fps, joint * fps


def start_glitch_frames(
    clip: MotionClip,
    *,
    root_floor_mps: float = 0.3,
    joint_floor_radps: float = 6.0,
    ratio: float = 5.0,
    lookahead: int = 10,
    max_frames: int = START_GLITCH_MAX_FRAMES,
) -> int:
    """How many leading frames of ``clip`` jump to the next one (module docstring).

    Counts frames from the start while each one's step is a glitch, at most
    ``max_frames``: a clip whose start does not settle within them has a glitch count of
    ``max_frames`` and ``trim_start_glitches`` refuses it.
    """
    root, joint = _step_speeds(clip)
    n = 0
    while n < min(max_frames, len(root) - 1):
        after = slice(n + 1, n + 1 + lookahead)
        root_ref = ratio * float(np.median(root[after]))
        joint_ref = ratio * float(np.median(joint[after]))
        jumps = root[n] > max(root_floor_mps, root_ref) or joint[n] > max(
            joint_floor_radps, joint_ref
        )
        if not jumps:
            break
        n += 1
    return n


def trim_start_glitches(
    clip: MotionClip, max_frames: int = START_GLITCH_MAX_FRAMES, **thresholds: float
) -> MotionClip:
    """``clip`` without its leading glitch frames (``start_glitch_frames``, which gets
    ``max_frames`` and the ``thresholds``). The metadata gets
    ``repair_start_frames_dropped``. A clip without them comes back with only that
    metadata entry ("0") added.

    Raises:
      MotionError: the start does not settle within ``max_frames`` frames, or too few
        frames would be left; names the clip.
    """
    n = start_glitch_frames(clip, max_frames=max_frames, **thresholds)
    if n >= max_frames:
        raise MotionError(
            f"clip '{clip.name}': its first {max_frames} frames all jump to the next one (root "
            "or joints far faster than the frames after them); the start does not settle, "
            "so trimming it would be a guess: cut the clip by hand"
        )
    if clip.num_frames - n < 2:
        raise MotionError(f"clip '{clip.name}': only {clip.num_frames - n} frame(s) left")
    metadata = {**clip.metadata, "repair_start_frames_dropped": str(n)}
    return clip.replace(
        root_pos_w=clip.root_pos_w[n:],
        root_quat_w=clip.root_quat_w[n:],
        joint_pos=clip.joint_pos[n:],
        metadata=metadata,
    )
