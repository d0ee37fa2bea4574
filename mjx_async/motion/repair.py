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
