"""Text summaries of motion clips and motion sets (used by the CLI)."""

from __future__ import annotations

import collections
import os
from collections.abc import Sequence
from pathlib import Path

from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip, load_clip


def _clip_paths(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.glob("*.npz"))
    return [path]


def summarize_clips(clips: Sequence[MotionClip]) -> str:
    """A table of one line per clip plus totals and the worst plausibility figures."""
    from mjx_async.motion.quality import JOINT_SPEED_WARN_RADPS, clip_quality

    if not clips:
        return "no clips"
    rows = []
    kinds: collections.Counter[str] = collections.Counter()
    kind_seconds: collections.Counter[str] = collections.Counter()
    worst = {"slip_m": 0.0, "penetration_m": 0.0, "limit_entries": 0}
    for clip in clips:
        q = clip_quality(clip)
        kind = clip.metadata.get("kind", clip.source.split(":")[0] or "?")
        kinds[kind] += 1
        kind_seconds[kind] += q.duration_s
        worst["slip_m"] = max(worst["slip_m"], q.foot_slip_m)
        worst["penetration_m"] = max(worst["penetration_m"], q.foot_penetration_m)
        worst["limit_entries"] += q.joint_limit_violations
        rows.append(
            f"{clip.name:<28} {q.duration_s:7.1f} s {q.fps:6.1f} Hz  "
            f"pelvis z {q.pelvis_height_min_m:.2f}-{q.pelvis_height_max_m:.2f} m  "
            f"lowest foot {q.lowest_foot_height_min_m * 100:+.1f}.."
            f"{q.lowest_foot_height_max_m * 100:+.1f} cm  "
            f"slip {q.foot_slip_m * 100:.2f} cm  pen {q.foot_penetration_m * 1000:.1f} mm  "
            f"limit viol {q.joint_limit_violations}  at limit {q.joint_at_limit_fraction:.0%}  "
            f"max jspeed {q.joint_speed_max_radps:.1f} rad/s"
            + (
                f" (frame {q.joint_speed_worst_frame}: GLITCH?)"
                if q.joint_speed_max_radps > JOINT_SPEED_WARN_RADPS
                else ""
            )
            + (f"  start glitch {q.start_glitch_frames} frame(s)" if q.start_glitch_frames else "")
        )
    total_s = sum(kind_seconds.values())
    lines = [*rows, ""]
    lines.append(f"{len(clips)} clips, {total_s / 60.0:.1f} min in all")
    for kind in sorted(kinds):
        lines.append(f"  {kind:<24} {kinds[kind]:4d} clips {kind_seconds[kind] / 60.0:6.1f} min")
    lines.append(
        f"worst foot slip {worst['slip_m'] * 100:.2f} cm, worst floor penetration "
        f"{worst['penetration_m'] * 1000:.1f} mm, joint-limit violations {worst['limit_entries']}"
    )
    return "\n".join(lines)


def summarize_motion_dir(path: str | os.PathLike[str]) -> str:
    """Summary of a folder of internal npz clips."""
    paths = _clip_paths(Path(path))
    clips = [load_clip(p) for p in paths if p.name != "manifest.json"]
    return f"motion set {path}\n" + summarize_clips(clips)


def describe_paths(
    paths: Sequence[str | os.PathLike[str]],
    *,
    fmt: str | None = None,
    fps: float | None = None,
    default_fps: float | None = None,
    dof: int | None = None,
) -> str:
    """``motions info``: full figures for one clip, a table for several or for a folder.

    ``fps`` must match every file's rate; ``default_fps`` is the rate of the files that
    store none (CSV) and leaves the others alone; ``dof`` as in ``io.load_motion``.
    """
    from mjx_async.motion.io import load_motion
    from mjx_async.motion.quality import clip_quality, format_quality

    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise MotionError(f"{p}: no such file or folder")
        files.extend(_clip_paths(p))
    clips = [load_motion(f, fmt=fmt, fps=fps, default_fps=default_fps, dof=dof) for f in files]
    notes = [line for clip in clips for line in import_notes(clip)]
    if len(clips) == 1:
        clip = clips[0]
        text = f"{clip.name} ({clip.source})\n{format_quality(clip_quality(clip))}"
    else:
        text = summarize_clips(clips)
    return "\n".join([text, *notes])


def import_notes(clip: MotionClip) -> list[str]:
    """One line per thing a loader left out or filled in (from the clip's metadata)."""
    meta = clip.metadata
    notes = []
    if "ignored_bodies" in meta:
        names = meta["ignored_bodies"].split(",")
        notes.append(
            f"note: {clip.name}: {len(names)} bodies of the file are not in the G1 model and "
            f"were ignored ({', '.join(names)})"
        )
    if "ignored_keys" in meta:
        notes.append(f"note: {clip.name}: not imported: {meta['ignored_keys']}")
    if "held_joints" in meta:
        notes.append(
            f"note: {clip.name}: a {meta.get('source_dof', '?')}-DoF clip; held at the default "
            f"pose: {meta['held_joints']}"
        )
    return notes
