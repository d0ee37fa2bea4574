"""Pictures of a motion clip: keypoint trajectories, the base path and the footprints."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mjx_async.motion.clip import MotionClip
from mjx_async.robot import KEYPOINT_NAMES

_COLORS = ("tab:purple", "tab:blue", "tab:red")


def plot_clip(clip: MotionClip, path: str | os.PathLike[str]) -> Path:
    """Save a PNG: head / hand positions over time (world x, y, z), a top view of the
    pelvis path, keypoints and feet, and the foot heights (stance and swing).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_async.motion.kinematics import clip_kinematics

    kin = clip_kinematics(clip)
    kp_pos_w = np.asarray(kin.keypoint_pose_w)[..., :3]  # [T, 3, 3]
    foot_pos_w = np.asarray(kin.foot_pos_w)  # [T, 2, 3]
    t_s = np.arange(clip.num_frames) / clip.fps

    fig = plt.figure(figsize=(13, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 3)
    for axis, label in enumerate("xyz"):
        ax = fig.add_subplot(grid[axis, 0])
        for k, name in enumerate(KEYPOINT_NAMES):
            ax.plot(t_s, kp_pos_w[:, k, axis], color=_COLORS[k], label=name)
        ax.plot(t_s, clip.root_pos_w[:, axis], color="k", lw=1, ls="--", label="pelvis")
        ax.set_ylabel(f"{label}_w (m)")
        ax.grid(alpha=0.3)
        if axis == 0:
            ax.legend(fontsize=7, ncol=4, loc="upper left")
            ax.set_title("keypoints in the world frame")
    ax.set_xlabel("time (s)")

    top = fig.add_subplot(grid[:, 1])
    top.plot(clip.root_pos_w[:, 0], clip.root_pos_w[:, 1], "k-", lw=2, label="pelvis")
    for k, name in enumerate(KEYPOINT_NAMES):
        top.plot(kp_pos_w[:, k, 0], kp_pos_w[:, k, 1], color=_COLORS[k], lw=0.8, label=name)
    for f, name in enumerate(("left foot", "right foot")):
        top.scatter(foot_pos_w[::5, f, 0], foot_pos_w[::5, f, 1], s=4, label=name)
    top.set_aspect("equal", adjustable="datalim")
    top.set_title("top view (world x-y, m)")
    top.legend(fontsize=7)
    top.grid(alpha=0.3)

    feet = fig.add_subplot(grid[0, 2])
    for f, name in enumerate(("left", "right")):
        feet.plot(t_s, foot_pos_w[:, f, 2] * 100.0, label=name)
    feet.axhline(0.0, color="k", lw=0.5)
    feet.set_ylabel("foot sole z (cm)")
    feet.legend(fontsize=7)
    feet.grid(alpha=0.3)

    height = fig.add_subplot(grid[1, 2])
    height.plot(t_s, clip.root_pos_w[:, 2], "k")
    height.set_ylabel("pelvis z (m)")
    height.grid(alpha=0.3)

    joints = fig.add_subplot(grid[2, 2])
    joints.plot(t_s, clip.joint_pos, lw=0.6)
    joints.set_ylabel("joints (rad)")
    joints.set_xlabel("time (s)")
    joints.grid(alpha=0.3)

    fig.suptitle(f"{clip.name}  ({clip.duration_s:.1f} s at {clip.fps:g} Hz, {clip.source})")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
