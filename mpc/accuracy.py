"""How well the completed base matches a clip's own base, from guidance files.

Each guidance file (``batches``) carries, for every plan ``k`` and waypoint ``i``, the
completed base ``base_pose_bk`` and the reference's own base ``ref_base_pose_bk``, both in
``b_{t_k}``. Over the valid waypoints (inside the clip) this module reports:

* base position error ``|p_mpc - p_ref|`` (cm): mean, and mean at the last waypoint;
* base heading error (deg): the difference of the yaw angles of the two base
  orientations in the world (``R_w_bk R_bk_b``, ``root_pose_w_tk`` of the file);
* upper-body joint error ``|q_up - q_up_ref|`` (deg, mean over the 17 waist and arm
  joints);
* the same three errors of the "hold" baseline (the base and the joints stay where they
  were at ``t_k``), for scale;
* keypoint residuals against the plan (cm / deg): mean, 95th percentile, max;
* the fraction of reachable plans and the median solve time (ms).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mjx_async import geometry_np as se3np

from .batches import load_guidance

#: Column order of ``accuracy_rows`` / ``markdown_table``.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("plans", "plans"),
    ("base_pos_cm", "base pos (cm)"),
    ("base_pos_end_cm", "base pos @H (cm)"),
    ("hold_pos_cm", "hold pos (cm)"),
    ("heading_deg", "heading (deg)"),
    ("hold_heading_deg", "hold heading (deg)"),
    ("joints_deg", "joints (deg)"),
    ("hold_joints_deg", "hold joints (deg)"),
    ("kp_pos_cm", "kp pos (cm)"),
    ("kp_pos_p95_cm", "kp pos p95 (cm)"),
    ("kp_pos_max_cm", "kp pos max (cm)"),
    ("kp_rot_deg", "kp rot (deg)"),
    ("kp_rot_p95_deg", "kp rot p95 (deg)"),
    ("reachable", "reachable"),
    ("solve_ms", "solve (ms)"),
)


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def error_arrays(data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-waypoint errors ``[K, H]`` (the joint ones averaged over the joints), the
    keypoint residuals ``[K, H, 3]`` and the valid mask."""
    base = np.asarray(data["base_pose_bk"], dtype=np.float64)
    ref = np.asarray(data["ref_base_pose_bk"], dtype=np.float64)
    q_w = np.asarray(data["root_pose_w_tk"], dtype=np.float64)[:, None, 3:]
    yaw_mpc = se3np.yaw_from_quat(se3np.quat_mul(q_w, base[..., 3:]))
    yaw_ref = se3np.yaw_from_quat(se3np.quat_mul(q_w, ref[..., 3:]))
    yaw_hold = se3np.yaw_from_quat(np.broadcast_to(q_w, ref[..., 3:].shape))
    q_up = np.asarray(data["q_up"], dtype=np.float64)
    q_up_ref = np.asarray(data["ref_q_up"], dtype=np.float64)
    return {
        "valid": np.asarray(data["waypoint_valid"], dtype=bool),
        "base_pos_m": np.linalg.norm(base[..., :3] - ref[..., :3], axis=-1),
        "hold_pos_m": np.linalg.norm(ref[..., :3], axis=-1),
        "heading_rad": np.abs(_wrap(yaw_mpc - yaw_ref)),
        "hold_heading_rad": np.abs(_wrap(yaw_hold - yaw_ref)),
        "joints_rad": np.mean(np.abs(q_up - q_up_ref), axis=-1),
        "hold_joints_rad": np.mean(np.abs(q_up_ref[:, :1] - q_up_ref), axis=-1),
        "kp_pos_m": np.asarray(data["residual_pos_m"], dtype=np.float64),
        "kp_rot_rad": np.asarray(data["residual_rot_rad"], dtype=np.float64),
    }


def summarize(errors: Sequence[dict[str, np.ndarray]], extra: Sequence[dict] = ()) -> dict:
    """Pool the errors of one or more files into one row of ``COLUMNS``."""
    cat = lambda key: np.concatenate([e[key][e["valid"]].ravel() for e in errors])  # noqa: E731
    end = np.concatenate([e["base_pos_m"][:, -1][e["valid"][:, -1]] for e in errors])
    kp_pos = cat("kp_pos_m")
    kp_rot = cat("kp_rot_rad")
    row = {
        "plans": int(sum(e["valid"].shape[0] for e in errors)),
        "base_pos_cm": 100.0 * float(np.mean(cat("base_pos_m"))),
        "base_pos_end_cm": 100.0 * float(np.mean(end)) if end.size else float("nan"),
        "hold_pos_cm": 100.0 * float(np.mean(cat("hold_pos_m"))),
        "heading_deg": float(np.degrees(np.mean(cat("heading_rad")))),
        "hold_heading_deg": float(np.degrees(np.mean(cat("hold_heading_rad")))),
        "joints_deg": float(np.degrees(np.mean(cat("joints_rad")))),
        "hold_joints_deg": float(np.degrees(np.mean(cat("hold_joints_rad")))),
        "kp_pos_cm": 100.0 * float(np.mean(kp_pos)),
        "kp_pos_p95_cm": 100.0 * float(np.percentile(kp_pos, 95)),
        "kp_pos_max_cm": 100.0 * float(np.max(kp_pos)),
        "kp_rot_deg": float(np.degrees(np.mean(kp_rot))),
        "kp_rot_p95_deg": float(np.degrees(np.percentile(kp_rot, 95))),
    }
    if extra:
        row["reachable"] = float(np.mean(np.concatenate([x["reachable"] for x in extra])))
        row["solve_ms"] = 1e3 * float(np.median(np.concatenate([x["solve_time_s"] for x in extra])))
    return row


def accuracy_rows(paths: Sequence[str | os.PathLike[str]]) -> list[tuple[str, dict]]:
    """One row per guidance file (or every ``*.npz`` of a folder), then ``"all"``."""
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        files.extend(sorted(p.glob("*.npz")) if p.is_dir() else [p])
    rows = []
    errs, extras = [], []
    for f in files:
        data = load_guidance(f)
        e = error_arrays(data)
        x = {"reachable": data["reachable"], "solve_time_s": data["solve_time_s"]}
        rows.append((str(data["clip_name"]), summarize([e], [x])))
        errs.append(e)
        extras.append(x)
    if errs:
        rows.append(("all", summarize(errs, extras)))
    return rows


def markdown_table(rows: Sequence[tuple[str, dict]]) -> str:
    """The rows as a Markdown table (``COLUMNS`` order)."""
    head = "| clip | " + " | ".join(label for _, label in COLUMNS) + " |"
    sep = "|---|" + "---:|" * len(COLUMNS)
    lines = [head, sep]
    for name, row in rows:
        cells = []
        for key, _ in COLUMNS:
            v = row.get(key, float("nan"))
            if key == "plans":
                cells.append(str(v))
            elif key == "reachable":
                cells.append(f"{100.0 * v:.0f}%")
            else:
                cells.append(f"{v:.2f}")
        label = f"**{name}**" if name == "all" else name
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
