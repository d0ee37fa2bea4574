"""Pictures of a completed plan: planned vs completed keypoints, the base path, residuals.

``plot_completion`` draws one plan (all in ``b_{t_k}``): a top view and a side view of the
planned keypoints (dashed, hollow markers) and the completed ones (solid), the completed
base path with its heading (black; the reference base in grey when known), the keypoint
residuals over the horizon and the upper-body joints. ``completion_video_frames`` renders
the completed state with the planned keypoints as red spheres (needs offscreen OpenGL).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mjx_async import geometry_np as se3np
from mjx_async.planner_timing import TAU_S
from mjx_async.robot import KEYPOINT_NAMES, UPPER_BODY_JOINT_NAMES

from .batches import load_guidance

_COLORS = ("tab:purple", "tab:blue", "tab:red")


def guidance_plan(data: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
    """Plan ``k`` of a loaded guidance file as float64 arrays (``plot_completion``'s input)."""
    num = int(data["plan_time_s"].shape[0])
    if not 0 <= k < num:
        from .config import MpcError

        raise MpcError(f"plan index {k} out of range: the file has {num} plans (0..{num - 1})")
    keys = (
        "plan_bk",
        "keypoint_pose_bk",
        "base_pose_bk",
        "q_up",
        "residual_pos_m",
        "residual_rot_rad",
        "ref_base_pose_bk",
        "root_pose_w_tk",
    )
    out = {key: np.asarray(data[key][k], dtype=np.float64) for key in keys if key in data}
    out["tau_s"] = np.asarray(float(data["tau_s"]))
    out["plan_time_s"] = np.asarray(float(data["plan_time_s"][k]))
    return out


def plot_completion(
    plan_bk: np.ndarray,
    keypoint_pose_bk: np.ndarray,
    base_pose_bk: np.ndarray,
    q_up: np.ndarray,
    path: str | os.PathLike[str],
    *,
    tau_s: float = TAU_S,
    ref_base_pose_bk: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Save a PNG of one completed plan.

    Args:
      plan_bk: [H, 3, 7] planned keypoints; keypoint_pose_bk: [H, 3, 7] completed ones.
      base_pose_bk: [H, 7] completed base; q_up: [H, 17] completed joints.
      path: the PNG.
      tau_s: waypoint spacing (s).
      ref_base_pose_bk: [H, 7] the reference's own base, drawn when given.
      title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res_pos, res_rot = se3np.pose_residuals(plan_bk, keypoint_pose_bk)
    s = np.arange(plan_bk.shape[0]) * tau_s
    fig = plt.figure(figsize=(13, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 3)
    for col, (a, b, label) in enumerate(((0, 1, "top view (x-y)"), (0, 2, "side view (x-z)"))):
        ax = fig.add_subplot(grid[col, 0])
        for k, name in enumerate(KEYPOINT_NAMES):
            ax.plot(
                plan_bk[:, k, a],
                plan_bk[:, k, b],
                "o--",
                mfc="none",
                ms=4,
                lw=0.8,
                color=_COLORS[k],
                label=f"{name} planned",
            )
            ax.plot(
                keypoint_pose_bk[:, k, a],
                keypoint_pose_bk[:, k, b],
                "-",
                lw=1.8,
                color=_COLORS[k],
                label=f"{name} completed",
            )
        ax.plot(base_pose_bk[:, a], base_pose_bk[:, b], "k.-", lw=2, label="base (completed)")
        if ref_base_pose_bk is not None:
            ax.plot(
                ref_base_pose_bk[:, a],
                ref_base_pose_bk[:, b],
                ".-",
                color="0.6",
                lw=1.2,
                label="base (reference)",
            )
        heading = se3np.quat_rotate(base_pose_bk[:, 3:], np.array([0.1, 0.0, 0.0]))
        ax.quiver(
            base_pose_bk[::4, a],
            base_pose_bk[::4, b],
            heading[::4, a],
            heading[::4, b],
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.004,
            color="k",
        )
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{'xyz'[a]}_bk (m)")
        ax.set_ylabel(f"{'xyz'[b]}_bk (m)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if col == 0:
            ax.legend(fontsize=6, ncol=2)
    ax = fig.add_subplot(grid[0, 1])
    for k, name in enumerate(KEYPOINT_NAMES):
        ax.plot(s, 100.0 * res_pos[:, k], color=_COLORS[k], label=name)
    ax.axhline(1.0, color="k", lw=0.6, ls=":")
    ax.set_ylabel("position residual (cm)")
    ax.set_title("keypoint residuals")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(grid[1, 1])
    for k, name in enumerate(KEYPOINT_NAMES):
        ax.plot(s, np.degrees(res_rot[:, k]), color=_COLORS[k], label=name)
    ax.axhline(2.0, color="k", lw=0.6, ls=":")
    ax.set_ylabel("rotation residual (deg)")
    ax.set_xlabel("s (s after t_k)")
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(grid[0, 2])
    for axis, label in enumerate("xyz"):
        ax.plot(s, base_pose_bk[:, axis], label=f"base {label}")
        if ref_base_pose_bk is not None:
            ax.plot(s, ref_base_pose_bk[:, axis], ls="--", color=f"C{axis}", lw=0.8)
    ax.set_ylabel("base position in b_tk (m)")
    ax.set_title("base (dashed: reference)" if ref_base_pose_bk is not None else "base")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(grid[1, 2])
    for j, name in enumerate(UPPER_BODY_JOINT_NAMES):
        ax.plot(s, q_up[:, j], lw=0.8, label=name.replace("_joint", "") if j < 3 else None)
    ax.set_ylabel("upper-body joints (rad)")
    ax.set_xlabel("s (s after t_k)")
    ax.legend(fontsize=6)
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_guidance_file(
    guidance: str | os.PathLike[str], k: int, path: str | os.PathLike[str]
) -> Path:
    """``plot_completion`` of plan ``k`` of a guidance file."""
    data = load_guidance(guidance)
    p = guidance_plan(data, k)
    title = f"{data['clip_name']}: plan {k} at t_k = {float(p['plan_time_s']):.2f} s"
    return plot_completion(
        p["plan_bk"],
        p["keypoint_pose_bk"],
        p["base_pose_bk"],
        p["q_up"],
        path,
        tau_s=float(p["tau_s"]),
        ref_base_pose_bk=p.get("ref_base_pose_bk"),
        title=title,
    )


def completion_video_frames(
    plan_bk: np.ndarray,
    base_pose_bk: np.ndarray,
    q_up: np.ndarray,
    *,
    root_pose_w_tk: np.ndarray | None = None,
    repeat: int = 2,
    width: int = 480,
    height: int = 360,
):
    """RGB frames of the completed state at each waypoint (each shown ``repeat`` times).

    ``b_{t_k}`` is placed at ``root_pose_w_tk`` (default: the home pelvis pose); the legs
    stand in the home posture; the planned keypoints are red spheres.
    """
    from mjx_async.render import render_qpos_frames
    from mjx_async.robot import load_g1

    from .model import full_qpos

    if root_pose_w_tk is None:
        root_pose_w_tk = load_g1().default_qpos[:7]
    base_w = se3np.se3_compose(root_pose_w_tk[None], base_pose_bk)
    kp_w = se3np.se3_compose(root_pose_w_tk[None, None], plan_bk)[..., :3]
    qpos = np.repeat(full_qpos(base_w, q_up), repeat, axis=0)
    markers = np.repeat(kp_w, repeat, axis=0)
    return render_qpos_frames(qpos, width=width, height=height, markers_w=markers)
