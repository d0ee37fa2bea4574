"""``MotionBank``: many clips packed into padded device arrays for the vmapped envs.

Clips are resampled to the control rate (``clip.CONTROL_FPS`` = 50 Hz), their body and
keypoint poses and velocities computed once by FK (``kinematics.clip_kinematics``), and
stacked into ``[num_clips, max_frames, ...]`` arrays. A clip shorter than ``max_frames``
is padded by repeating its last frame, so reading past a clip's end returns its last
frame even without clamping.

``bank_frame`` reads one frame (index clamped into ``[0, lengths[clip] - 1]``);
``bank_frame_at_time`` interpolates between frames (lerp, slerp for quaternions, SE(3)
interpolation for keypoint poses), clamped to the clip's time span. Both are pure, jittable
and vmappable over clip indices and frame indices / times; ``clip_idx`` is clamped into
``[0, num_clips - 1]`` by JAX's gather semantics.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async.errors import MotionError
from mjx_async.motion.clip import CONTROL_FPS, MotionClip
from mjx_async.motion.kinematics import clip_kinematics
from mjx_async.motion.resample import resample
from mjx_async.pytree import pytree_dataclass, static_field

#: Per-frame fields of the bank, in the order of ``MotionFrame``.
FRAME_FIELDS: tuple[str, ...] = (
    "root_pos_w",
    "root_quat_w",
    "joint_pos",
    "joint_vel",
    "root_linvel_w",
    "root_angvel_w",
    "body_pos_w",
    "body_quat_w",
    "body_linvel_w",
    "body_angvel_w",
    "keypoint_pose_w",
    "foot_pos_w",
)


@pytree_dataclass
class MotionFrame:
    """One reference frame (any leading batch shape ``[...]`` under vmap).

    Attributes:
      root_pos_w: [3] pelvis position (m), world frame.
      root_quat_w: [4] pelvis orientation (w, x, y, z), world frame.
      joint_pos: [29] joint angles (rad). joint_vel: [29] joint velocities (rad/s).
      root_linvel_w: [3] (m/s). root_angvel_w: [3] (rad/s), world frame.
      body_pos_w: [B, 3] (m). body_quat_w: [B, 4]. body_linvel_w: [B, 3] (m/s).
      body_angvel_w: [B, 3] (rad/s). All world frame, bodies in model order w/o world.
      keypoint_pose_w: [3, 7] head / left hand / right hand poses, world frame.
      foot_pos_w: [2, 3] left / right foot sole sites (m), world frame.
    """

    root_pos_w: Array
    root_quat_w: Array
    joint_pos: Array
    joint_vel: Array
    root_linvel_w: Array
    root_angvel_w: Array
    body_pos_w: Array
    body_quat_w: Array
    body_linvel_w: Array
    body_angvel_w: Array
    keypoint_pose_w: Array
    foot_pos_w: Array


@pytree_dataclass
class MotionBank:
    """Clips at ``fps`` packed into padded arrays (``N`` clips, ``T`` = longest clip).

    Attributes:
      lengths: [N] int32 frames of each clip (>= 2).
      root_pos_w: [N, T, 3]. root_quat_w: [N, T, 4] (w, x, y, z).
      joint_pos: [N, T, 29] (rad). joint_vel: [N, T, 29] (rad/s).
      root_linvel_w: [N, T, 3] (m/s). root_angvel_w: [N, T, 3] (rad/s).
      body_pos_w: [N, T, B, 3]. body_quat_w: [N, T, B, 4].
      body_linvel_w: [N, T, B, 3]. body_angvel_w: [N, T, B, 3].
      keypoint_pose_w: [N, T, 3, 7]. foot_pos_w: [N, T, 2, 3].
      fps: frame rate of every clip (Hz), static.
      names: [N] clip names, static.
    """

    lengths: Array
    root_pos_w: Array
    root_quat_w: Array
    joint_pos: Array
    joint_vel: Array
    root_linvel_w: Array
    root_angvel_w: Array
    body_pos_w: Array
    body_quat_w: Array
    body_linvel_w: Array
    body_angvel_w: Array
    keypoint_pose_w: Array
    foot_pos_w: Array
    fps: float = static_field(default=CONTROL_FPS)
    names: tuple[str, ...] = static_field(default=())

    @property
    def num_clips(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def max_frames(self) -> int:
        return int(self.root_pos_w.shape[1])

    @property
    def dt_s(self) -> float:
        return 1.0 / self.fps

    @property
    def durations_s(self) -> Array:
        """[N] clip durations ``(lengths - 1) / fps`` (s)."""
        return (self.lengths - 1).astype(jnp.float32) / self.fps

    @classmethod
    def from_clips(cls, clips: Sequence[MotionClip], fps: float = CONTROL_FPS) -> MotionBank:
        """Resample every clip to ``fps``, run FK once, and pad to the longest clip.

        Raises:
          MotionError: no clips, two clips with the same name, or a clip whose frames or
            kinematics are not finite in float32 (named, with the field and frame), found
            here before anything is compiled.
        """
        clips = list(clips)
        if not clips:
            raise MotionError("a MotionBank needs at least one clip")
        seen: dict[str, str] = {}
        for c in clips:
            if c.name in seen:
                raise MotionError(
                    f"clip name '{c.name}' appears twice ({seen[c.name] or '?'} and "
                    f"{c.source or '?'})"
                )
            seen[c.name] = c.source
        per_clip: list[dict[str, np.ndarray]] = []
        for c in clips:
            r = resample(c, fps)
            k = clip_kinematics(r)
            per_clip.append(
                {
                    "root_pos_w": r.root_pos_w,
                    "root_quat_w": r.root_quat_w,
                    "joint_pos": r.joint_pos,
                    "joint_vel": k.joint_vel,
                    "root_linvel_w": k.root_linvel_w,
                    "root_angvel_w": k.root_angvel_w,
                    "body_pos_w": k.body_pos_w,
                    "body_quat_w": k.body_quat_w,
                    "body_linvel_w": k.body_linvel_w,
                    "body_angvel_w": k.body_angvel_w,
                    "keypoint_pose_w": k.keypoint_pose_w,
                    "foot_pos_w": k.foot_pos_w,
                }
            )
            _check_finite(c, per_clip[-1])
        lengths = np.array([d["root_pos_w"].shape[0] for d in per_clip], dtype=np.int32)
        max_t = int(lengths.max())

        def pad(a: np.ndarray) -> np.ndarray:
            extra = max_t - a.shape[0]
            return np.concatenate([a, np.repeat(a[-1:], extra, axis=0)]) if extra else a

        fields = {
            f: jnp.asarray(np.stack([pad(d[f]) for d in per_clip]), dtype=jnp.float32)
            for f in FRAME_FIELDS
        }
        return cls(
            lengths=jnp.asarray(lengths),
            fps=float(fps),
            names=tuple(c.name for c in clips),
            **fields,
        )


def _check_finite(clip: MotionClip, fields: dict[str, np.ndarray]) -> None:
    """``MotionError`` naming the clip, field and frame of the first value that is not
    finite in float32 (the bank's dtype)."""
    for field, a in fields.items():
        with np.errstate(over="ignore", invalid="ignore"):
            bad = ~np.isfinite(np.asarray(a, np.float32))
        if np.any(bad):
            frame = int(np.argwhere(bad)[0][0])
            raise MotionError(
                f"clip '{clip.name}' ({clip.source or 'no source'}): {field} at frame {frame} "
                f"(of the {clip.num_frames}-frame clip resampled to the bank's rate) is not "
                "finite in float32; fix or drop the clip"
            )


def _clamp_frame(bank: MotionBank, clip_idx: Array, frame_idx: ArrayLike) -> Array:
    last = bank.lengths[clip_idx] - 1
    return jnp.clip(jnp.asarray(frame_idx, jnp.int32), 0, last)


def bank_frame(bank: MotionBank, clip_idx: ArrayLike, frame_idx: ArrayLike) -> MotionFrame:
    """Frame ``frame_idx`` of clip ``clip_idx`` (scalars), clamped to the clip's frames.

    Args:
      bank: the motion bank.
      clip_idx: ``[]`` int clip index.
      frame_idx: ``[]`` int frame index; below 0 gives frame 0, past the end the last frame.
    Returns:
      the ``MotionFrame`` (vmap for batches).
    """
    clip_idx = jnp.asarray(clip_idx, jnp.int32)
    frame = _clamp_frame(bank, clip_idx, frame_idx)
    return MotionFrame(**{f: getattr(bank, f)[clip_idx, frame] for f in FRAME_FIELDS})


_QUAT_FIELDS = ("root_quat_w", "body_quat_w")


#: Times within this many frames of a whole frame are that frame (float32 ``t * fps``
#: of an exact frame time can land just below it, which would pick the previous frame).
FRAME_SNAP = 1e-4


def frame_interval(
    bank: MotionBank, clip_idx: ArrayLike, t_s: ArrayLike
) -> tuple[Array, Array, Array]:
    """The frames around time ``t_s`` of clip ``clip_idx`` and the weight of the second.

    Returns ``(i0, i1, alpha)`` (shapes of ``t_s``) with the time clamped into the clip,
    ``i1 = min(i0 + 1, last)`` and ``alpha`` in ``[0, 1)``; a time within ``FRAME_SNAP``
    frames of a whole frame gives exactly that frame (``alpha = 0``).
    """
    clip_idx = jnp.asarray(clip_idx, jnp.int32)
    last = bank.lengths[clip_idx] - 1
    u = jnp.clip(jnp.asarray(t_s, jnp.float32) * bank.fps, 0.0, last.astype(jnp.float32))
    nearest = jnp.round(u)
    u = jnp.where(jnp.abs(u - nearest) < FRAME_SNAP, nearest, u)
    i0 = jnp.minimum(jnp.floor(u).astype(jnp.int32), last)
    i1 = jnp.minimum(i0 + 1, last)
    return i0, i1, u - i0.astype(jnp.float32)


def bank_frame_at_time(bank: MotionBank, clip_idx: ArrayLike, t_s: ArrayLike) -> MotionFrame:
    """The reference of clip ``clip_idx`` at time ``t_s`` (s from its first frame).

    Interpolates between the neighbouring frames: lerp for positions, angles and
    velocities, ``slerp`` for quaternions, ``se3_interpolate`` for keypoint poses. Times
    are clamped into ``[0, duration]``.

    Args:
      bank: the motion bank.
      clip_idx: ``[]`` int clip index.
      t_s: ``[]`` time (s).
    """
    clip_idx = jnp.asarray(clip_idx, jnp.int32)
    i0, i1, alpha = frame_interval(bank, clip_idx, t_s)
    out = {}
    for f in FRAME_FIELDS:
        a = getattr(bank, f)[clip_idx, i0]
        b = getattr(bank, f)[clip_idx, i1]
        if f in _QUAT_FIELDS:
            out[f] = geo.slerp(a, b, jnp.broadcast_to(alpha, a.shape[:-1]))
        elif f == "keypoint_pose_w":
            out[f] = geo.se3_interpolate(a, b, jnp.broadcast_to(alpha, a.shape[:-1]))
        else:
            out[f] = a + alpha * (b - a)
    return MotionFrame(**out)
