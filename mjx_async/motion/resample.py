"""Resample a ``MotionClip`` to another frame rate.

Output frame ``k`` sits at ``t_k = k / fps`` seconds after the clip's first frame (the start
time is kept) for ``k = 0 .. floor(duration_s * fps)``, so the last output frame lies at or
before the clip's last frame. Root positions and joint angles are interpolated linearly
between the two neighbouring source frames, the root quaternion by ``geometry_np.slerp``
(NumPy, float64: clips of many lengths would otherwise compile JAX's eager ops per length).
A sample that falls exactly on a source frame copies that frame.

The original rate is recorded in ``metadata["source_fps"]`` (kept from the first resampling
when a clip is resampled again).
"""

from __future__ import annotations

import numpy as np

from mjx_async import geometry_np as gnp
from mjx_async.errors import MotionError
from mjx_async.motion.clip import CONTROL_FPS, MotionClip

#: Slack (in output frames) when counting how many output frames fit in the clip, so that
#: a duration of exactly k / fps is not lost to rounding.
_FRAME_SLACK = 1e-6


def sample_times_s(duration_s: float, fps: float) -> np.ndarray:
    """``[K]`` output sample times ``k / fps`` (s) for ``k = 0 .. floor(duration_s * fps)``."""
    num = int(np.floor(duration_s * fps + _FRAME_SLACK)) + 1
    return np.arange(num, dtype=np.float64) / fps


def interpolation_weights(
    times_s: np.ndarray, src_fps: float, num_src_frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source frame pair and blend of each sample time.

    Args:
      times_s: ``[K]`` sample times from the clip's first frame (s).
      src_fps: the source rate (Hz).
      num_src_frames: ``T`` source frames.
    Returns:
      i0: ``[K]`` int, i1: ``[K]`` int (= ``min(i0 + 1, T - 1)``), alpha: ``[K]`` in [0, 1].
    """
    u = np.clip(np.asarray(times_s, dtype=np.float64) * src_fps, 0.0, num_src_frames - 1)
    # Snap samples that are within rounding of a source frame onto it.
    nearest = np.rint(u)
    u = np.where(np.abs(u - nearest) < 1e-9, nearest, u)
    i0 = np.minimum(np.floor(u).astype(np.int64), num_src_frames - 1)
    i1 = np.minimum(i0 + 1, num_src_frames - 1)
    alpha = u - i0
    return i0, i1, alpha


def resample(clip: MotionClip, fps: float = CONTROL_FPS) -> MotionClip:
    """The clip resampled to ``fps`` (lerp for positions and joints, slerp for the root).

    Args:
      clip: the source clip (``T`` frames at ``clip.fps``).
      fps: the target rate (Hz), finite and > 0.
    Returns:
      a new ``MotionClip`` at ``fps`` with ``floor(duration_s * fps) + 1`` frames.
    """
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0.0:
        raise MotionError(f"{clip.source or clip.name}: resample fps must be > 0, got {fps!r}")
    i0, i1, alpha = interpolation_weights(
        sample_times_s(clip.duration_s, fps), clip.fps, clip.num_frames
    )
    if alpha.shape[0] < 2:
        raise MotionError(
            f"{clip.source or clip.name}: {clip.duration_s:.4f} s is too short to resample "
            f"at {fps} Hz (fewer than 2 frames)"
        )
    a = alpha[:, None]
    root_pos = (1.0 - a) * clip.root_pos_w[i0] + a * clip.root_pos_w[i1]
    joint_pos = (1.0 - a) * clip.joint_pos[i0] + a * clip.joint_pos[i1]
    on_frame = alpha == 0.0
    slerped = gnp.slerp(clip.root_quat_w[i0], clip.root_quat_w[i1], alpha)
    root_quat = np.where(on_frame[:, None], clip.root_quat_w[i0], slerped)
    metadata = dict(clip.metadata)
    metadata.setdefault("source_fps", repr(clip.fps))
    return MotionClip(
        name=clip.name,
        fps=fps,
        root_pos_w=root_pos,
        root_quat_w=root_quat,
        joint_pos=joint_pos,
        source=clip.source,
        metadata=metadata,
    )
