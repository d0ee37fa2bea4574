"""Cut a clip into consecutive segments of one length, each a clip of its own.

Every evaluation starts a clip on its reference at the first frame and runs it once, with
no random draw (``eval.rollout``), so a set of a few long clips gives only a few outcomes.
Cut into segments of, for example, 10 s (Table I's horizon) the same motion gives several
outcomes per clip. Segment ``k`` of clip ``NAME`` is the clip ``NAME__sK`` spanning clip
time ``[k S, (k + 1) S]`` (``round(S * fps) + 1`` frames; consecutive segments share their
boundary frame); a tail shorter than ``S`` is dropped. The segment's metadata names the
clip it came from and its start time, so a per-clip report can be traced back.
"""

from __future__ import annotations

import dataclasses
import math

from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip

#: Separator between a clip's name and a segment index (``walk__s3``).
SEGMENT_SEPARATOR = "__s"


def check_segment_seconds(seconds: float) -> float:
    """``seconds`` as a float, or ``MotionError`` unless it is finite and > 0."""
    try:
        value = float(seconds)
    except (TypeError, ValueError):
        raise MotionError(f"segment length must be a number of seconds, got {seconds!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise MotionError(f"segment length must be a finite number of seconds > 0, got {value}")
    return value


def segment_frames(clip: MotionClip, seconds: float) -> int:
    """Frame steps per segment of ``clip`` (``round(seconds * fps)``); ``MotionError`` when
    that is under one frame step (a segment needs 2 frames)."""
    seconds = check_segment_seconds(seconds)
    n = round(seconds * clip.fps)
    if n < 1:
        raise MotionError(
            f"{clip.source or clip.name}: a {seconds:g} s segment is under one frame step at "
            f"{clip.fps:g} Hz"
        )
    return n


def segment_clip(clip: MotionClip, seconds: float) -> list[MotionClip]:
    """The whole ``seconds``-long segments of ``clip``, in time order (possibly none)."""
    n = segment_frames(clip, seconds)
    out = []
    for k in range((clip.joint_pos.shape[0] - 1) // n):
        frames = slice(k * n, (k + 1) * n + 1)
        out.append(
            dataclasses.replace(
                clip,
                name=f"{clip.name}{SEGMENT_SEPARATOR}{k}",
                root_pos_w=clip.root_pos_w[frames],
                root_quat_w=clip.root_quat_w[frames],
                joint_pos=clip.joint_pos[frames],
                metadata={
                    **clip.metadata,
                    "segment_of": clip.name,
                    "segment_start_s": f"{k * n / clip.fps:g}",
                    "segment_seconds": f"{n / clip.fps:g}",
                },
            )
        )
    return out
