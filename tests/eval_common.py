"""Shared set-up of the evaluation tests: two short procedural clips written to a folder,
and the env overrides that make the planning-frame metric exact (waypoints at the control
rate, a horizon longer than the 1 s plan interval).

``test_eval_rollout`` and ``test_eval_cli`` build the very same env and settings, so the
second compile of the jitted evaluation is a persistent-cache hit.
"""

from __future__ import annotations

from pathlib import Path

CLIPS = (("reach", 0, 3.0), ("walk_straight", 1, 3.0))
ENV_SETS = ("env.planner.waypoint_rate_hz=50", "env.planner.horizon=60")
NUM_ENVS = 2


def write_clips(folder: Path) -> Path:
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    folder.mkdir(parents=True, exist_ok=True)
    for kind, seed, duration in CLIPS:
        clip = generate_clip(kind, seed, duration)
        save_clip(clip, folder / f"{clip.name}.npz")
    return folder
