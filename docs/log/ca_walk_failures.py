"""How the ASYNC-CA student falls on the procedural side and back steps ASYNC-3PT tracks.

docs/results/table1_ca_cpu found six procedural clips (walk_backward 003-005,
walk_sideways 002, 006, 007) that the committed ASYNC-CA student loses and the committed
ASYNC-3PT student tracks. This script looks at those rollouts step by step; it changes no
library behaviour. Two stages, from the repository root, with ``JAX_PLATFORMS=cpu``:

``run``: table I's ASYNC-3PT and ASYNC-CA rows (``eval.suites`` rows of the ``table1``
suite) through ``eval.suites.run_suite`` with the settings of table1_ca_cpu's run: the
120-clip procedural set in one batch of 120 (the first batch of that run held exactly
those clips), seed 0, 10 s, plans at 1 Hz, 10 Hz guidance, the NumPy forward (the CLI's
default). Saves the recorded fields of the walk_backward / walk_sideways rollouts and every
clip's fail step to ``--save``::

    .venv/bin/python docs/log/ca_walk_failures.py run --motions /tmp/cadiag/procedural \\
        --guidance /tmp/cadiag/guid10 --save /tmp/cadiag/records.npz

``analyze``: per clip and policy, the fall time and diagnostics over the second before the
tilt onset (first step with pelvis roll or pitch above ``TILT_DEG``) of the rollout that falls
(a rollout that stays up is measured over the other policy's window on that clip), from the
start to that onset, and over the last second up to the fall; ``per_clip.csv`` and plots::

    .venv/bin/python docs/log/ca_walk_failures.py analyze --save /tmp/cadiag/records.npz \\
        --motions /tmp/cadiag/procedural --guidance /tmp/cadiag/guid10 \\
        --out docs/results/ca_walk_failures_cpu

Frames: "heading frame" is the clip's pelvis heading (yaw) at the same frame (``x``
forward, ``y`` left). Lag: reference pelvis minus robot pelvis, horizontal, in that frame
(``lag_long``: along x, ``lag_lat``: along y; positive: the robot is behind / to the right
of the clip). Guidance base: the completed base the ASYNC-CA env reads, put in the world
through the plan's base ``b_{t_k}`` (``cache.base_pose_w``) and interpolated at the
tracked plan's ``u = n dt nu`` as ``envs.rewards.track_base_value`` does; the offset
``robot - guidance`` is in the same heading frame. Feet: ``robot.foot_pos_w`` (sole sites)
expressed in the robot pelvis heading frame; ``foot_sep_lat`` = left y - right y (negative:
crossed), ``foot_dist`` = horizontal distance between the soles; knee distance between the
two knee link origins (FK, ``eval.lower_body.lower_body_frames``). Leg joint margin: the
smallest ``min(q - lo, hi - q)`` over the 12 leg joints, with the joint named.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Any

import numpy as np

ROWS = (("ASYNC-3PT", "async3pt"), ("ASYNC-CA", "async_ca"))
POLICIES = {
    "async3pt": "docs/results/policies/student.npz",
    "async_ca": "docs/results/policies/student_ca.npz",
}
KEEP = ("walk_backward", "walk_sideways")
FIELDS = (
    "robot.root_pose_w",
    "robot.foot_pos_w",
    "robot.joint_pos",
    "ref.root_pos_w",
    "ref.foot_pos_w",
    "cache.base_pose_w",
    "frame_idx",
    "steps_since_update",
    "metrics.planning_pos_err_m",
)
DT = 0.02
WINDOW_S = 1.0


# --------------------------------------------------------------------------- run


def cmd_run(args: argparse.Namespace) -> int:
    from mjx_async.eval.command import enable_gpu_determinism, max_steps_of
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import Suite, get_suite, run_suite

    enable_gpu_determinism()
    table1 = get_suite("table1")
    rows = tuple(r for r in table1.rows if r.label in {label for label, _ in ROWS})
    suite = Suite("ca_walk_failures", table1.title, rows, table1.columns)
    settings = EvalSettings(seed=0, num_envs=args.num_envs, max_steps=max_steps_of(10.0))
    result = run_suite(
        suite,
        {slot: POLICIES[slot] for _, slot in ROWS},
        None,
        {"procedural": args.motions},
        settings,
        npz_forward="numpy",
        guidance={"procedural": [args.guidance]},
    )
    out: dict[str, Any] = {}
    for r in result.rows:
        rec = r.record
        slot = r.row.slot
        names = list(rec.clip_names)
        fail = rec.fail_step
        out[f"{slot}/all_clips"] = np.array(names)
        out[f"{slot}/all_fail_step"] = fail
        sel = [i for i, c in enumerate(names) if c.startswith(KEEP)]
        out[f"{slot}/clips"] = np.array([names[i] for i in sel])
        out[f"{slot}/fail_step"] = fail[sel]
        out[f"{slot}/steps"] = rec.steps[sel]
        for k in FIELDS:
            out[f"{slot}/{k}"] = np.asarray(rec.fields[k])[sel]
        out["joint_range_rad"] = rec.joint_range_rad
        out["joint_names"] = np.array(rec.joint_names)
        lost = [(names[i], int(fail[i])) for i in range(len(names)) if fail[i] >= 0]
        print(f"{r.label}: {len(lost)} falls {lost} ({r.seconds:.0f} s)")
    Path(args.save).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.save, **out)
    print(args.save)
    return 0


# --------------------------------------------------------------------------- geometry


def yaw_of(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(np.asarray(quat_wxyz, np.float64), -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def roll_pitch_of(quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w, x, y, z = np.moveaxis(np.asarray(quat_wxyz, np.float64), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    return roll, pitch


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    qv = np.concatenate([np.zeros((*v.shape[:-1], 1)), v], -1)
    conj = q * np.array([1, -1, -1, -1])
    return quat_mul(quat_mul(q, qv), conj)[..., 1:]


def to_heading(vec_xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Horizontal world vectors ``[..., 2]`` in the frame of heading ``yaw`` (x fwd, y left)."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = vec_xy[..., 0], vec_xy[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y], -1)


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def guidance_base_w(g: Any, base_w: np.ndarray, frame: np.ndarray, n: np.ndarray) -> np.ndarray:
    """World guidance base ``[T, 7]`` of one rollout: the grid plan at or before the plan's
    frame ``frame - n``, re-timed by its offset (nearest waypoint interpolation in position,
    nearest in rotation), applied to ``b_{t_k}`` = ``base_w``."""
    plan_frame = np.asarray(g["plan_frame"])
    bk = np.asarray(g["base_pose_bk"], np.float64)  # [K, H, 7]
    horizon = bk.shape[1]
    out = np.zeros((len(frame), 7))
    tau = float(g["tau_s"])
    for t in range(len(frame)):
        fk = max(int(frame[t]) - int(n[t]), 0)
        k = max(int(np.sum(plan_frame <= fk)) - 1, 0)
        off = (fk - plan_frame[k]) * DT
        u = np.clip((off + n[t] * DT) / tau, 0, horizon - 1)
        i0 = int(np.floor(u))
        i1 = min(i0 + 1, horizon - 1)
        w = u - i0
        # relative to the waypoint at the offset (on the 1 Hz plans here: offset 0)
        p = (1 - w) * bk[k, i0, :3] + w * bk[k, i1, :3]
        q = bk[k, i0 if w < 0.5 else i1, 3:]
        if off > 0:
            raise SystemExit("off-grid plan: not expected at 1 Hz plans on a 10 Hz grid")
        bq = base_w[t, 3:]
        out[t, :3] = base_w[t, :3] + quat_rotate(bq[None], p[None])[0]
        out[t, 3:] = quat_mul(bq[None], q[None])[0]
    return out


# --------------------------------------------------------------------------- analyze


def load_guidance(folder: Path, clip: str) -> dict[str, Any]:
    with np.load(folder / f"{clip}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def clip_quat(motions: Path, clip: str) -> np.ndarray:
    from mjx_async.motion.io import load_motion

    m = load_motion(motions / f"{clip}.npz")
    return np.asarray(m.root_quat_w, np.float64)


def rollout_series(
    z: Any, slot: str, i: int, motions: Path, guid: Path, names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Per-step diagnostics of rollout ``i`` of ``slot`` (valid steps only)."""
    from mjx_async.eval.lower_body import lower_body_frames

    clip = str(z[f"{slot}/clips"][i])
    fail = int(z[f"{slot}/fail_step"][i])
    n_steps = fail + 1 if fail >= 0 else int(z[f"{slot}/steps"][i])
    f = {k: np.asarray(z[f"{slot}/{k}"][i, :n_steps], np.float64) for k in FIELDS}
    root = f["robot.root_pose_w"]
    frame = f["frame_idx"].astype(int)
    ref_q = clip_quat(motions, clip)[np.clip(frame, 0, None)]
    ref_yaw = yaw_of(ref_q)
    rob_yaw = yaw_of(root[:, 3:])
    lag = to_heading(f["ref.root_pos_w"][:, :2] - root[:, :2], ref_yaw)
    gb = guidance_base_w(
        load_guidance(guid, clip),
        f["cache.base_pose_w"],
        frame,
        f["steps_since_update"].astype(int),
    )
    rg = to_heading(root[:, :2] - gb[:, :2], ref_yaw)
    gref = to_heading(f["ref.root_pos_w"][:, :2] - gb[:, :2], ref_yaw)
    feet = to_heading(f["robot.foot_pos_w"][:, :, :2] - root[:, None, :2], rob_yaw[:, None])
    ref_feet = to_heading(
        f["ref.foot_pos_w"][:, :, :2] - f["ref.root_pos_w"][:, None, :2], ref_yaw[:, None]
    )
    roll, pitch = roll_pitch_of(root[:, 3:])
    q = f["robot.joint_pos"]
    rng = np.asarray(z["joint_range_rad"], np.float64)
    margin = np.minimum(q - rng[:, 0], rng[:, 1] - q)[:, :12]
    fr = lower_body_frames(root[None], q[None], names)
    knee = fr["knee"][0]
    ankle = fr["ankle"][0]
    foot_lat = fr["foot_lateral"][0]  # [T, 2, 3]
    foot_yaw = np.arctan2(-foot_lat[..., 0], foot_lat[..., 1])  # yaw of the foot's x axis
    return {
        "t": (np.arange(n_steps) + 1) * DT,
        "lag_long": lag[:, 0],
        "lag_lat": lag[:, 1],
        "rob_minus_guid_long": rg[:, 0],
        "rob_minus_guid_lat": rg[:, 1],
        "ref_minus_guid": np.linalg.norm(gref, axis=-1),
        "heading_err_deg": np.degrees(wrap(rob_yaw - ref_yaw)),
        "guid_heading_err_deg": np.degrees(wrap(rob_yaw - yaw_of(gb[:, 3:]))),
        "roll_deg": np.degrees(roll),
        "pitch_deg": np.degrees(pitch),
        "pelvis_z": root[:, 2],
        "foot_sep_lat": feet[:, 0, 1] - feet[:, 1, 1],
        "ref_foot_sep_lat": ref_feet[:, 0, 1] - ref_feet[:, 1, 1],
        "foot_dist": np.linalg.norm(
            f["robot.foot_pos_w"][:, 0, :2] - f["robot.foot_pos_w"][:, 1, :2], axis=-1
        ),
        "knee_dist": np.linalg.norm(knee[:, 0, :2] - knee[:, 1, :2], axis=-1),
        "ankle_dist": np.linalg.norm(ankle[:, 0, :2] - ankle[:, 1, :2], axis=-1),
        "foot_z_l": f["robot.foot_pos_w"][:, 0, 2],
        "foot_z_r": f["robot.foot_pos_w"][:, 1, 2],
        "foot_yaw_rel_l_deg": np.degrees(wrap(foot_yaw[:, 0] - rob_yaw)),
        "foot_yaw_rel_r_deg": np.degrees(wrap(foot_yaw[:, 1] - rob_yaw)),
        "leg_margin": margin.min(axis=1),
        "leg_margin_joint": margin.argmin(axis=1),
        "foot_xy_l": f["robot.foot_pos_w"][:, 0, :2],
        "foot_xy_r": f["robot.foot_pos_w"][:, 1, :2],
        "planning_pos_err_cm": 100 * f["metrics.planning_pos_err_m"],
        # feet and pelvis in the clip's initial heading frame, from their first position
        "foot_h_l": to_heading(
            f["robot.foot_pos_w"][:, 0, :2] - f["robot.foot_pos_w"][0, 0, :2], ref_yaw[0]
        ),
        "foot_h_r": to_heading(
            f["robot.foot_pos_w"][:, 1, :2] - f["robot.foot_pos_w"][0, 1, :2], ref_yaw[0]
        ),
        "ref_foot_h_l": to_heading(
            f["ref.foot_pos_w"][:, 0, :2] - f["ref.foot_pos_w"][0, 0, :2], ref_yaw[0]
        ),
        "ref_foot_h_r": to_heading(
            f["ref.foot_pos_w"][:, 1, :2] - f["ref.foot_pos_w"][0, 1, :2], ref_yaw[0]
        ),
        "pelvis_h": to_heading(root[:, :2] - root[0, :2], ref_yaw[0]),
        "ref_pelvis_h": to_heading(
            f["ref.root_pos_w"][:, :2] - f["ref.root_pos_w"][0, :2], ref_yaw[0]
        ),
        "ref_foot_z_l": f["ref.foot_pos_w"][:, 0, 2],
        "ref_foot_z_r": f["ref.foot_pos_w"][:, 1, 2],
        "ref_yaw_deg": np.degrees(ref_yaw - ref_yaw[0]),
    }


def touchdowns(z_foot: np.ndarray) -> np.ndarray:
    from mjx_async.eval import gait

    return np.asarray(gait.touchdowns(z_foot), int)


TILT_DEG = 10.0
NARROW_M = 0.10


def first(mask: np.ndarray) -> int:
    """Index of the first true entry (-1: none)."""
    return int(np.argmax(mask)) if mask.any() else -1


def tilt_onset(s: dict[str, np.ndarray]) -> int:
    """First step with ``|roll|`` or ``|pitch|`` above ``TILT_DEG`` (-1: never)."""
    return first((np.abs(s["roll_deg"]) > TILT_DEG) | (np.abs(s["pitch_deg"]) > TILT_DEG))


def summarize(
    s: dict[str, np.ndarray], end: int, names: tuple[str, ...], walk_axis: int
) -> dict[str, Any]:
    """Diagnostics over the ``WINDOW_S`` before step ``end`` and over steps ``[0, end)``.

    ``walk_axis``: 0 for a backward walk (x), 1 for a sideways walk (y) of the heading frame.
    """
    lo = max(0, end - int(WINDOW_S / DT))
    w = slice(lo, end)
    j = int(s["leg_margin_joint"][w][np.argmin(s["leg_margin"][w])])
    td = [touchdowns(s[k]) for k in ("foot_z_l", "foot_z_r")]
    ref_td = [touchdowns(s[k]) for k in ("ref_foot_z_l", "ref_foot_z_r")]
    n_td = sum(int((t < end).sum()) for t in td)
    n_ref_td = sum(int((t < end).sum()) for t in ref_td)
    first_td = min([int(t[0]) for t in td if t.size] or [-1])
    first_ref_td = min([int(t[0]) for t in ref_td if t.size] or [-1])
    narrow = first(s["foot_sep_lat"][:end] < NARROW_M)
    e = end - 1
    return {
        "pelvis_moved_cm": 100 * float(s["pelvis_h"][e, walk_axis]),
        "clip_moved_cm": 100 * float(s["ref_pelvis_h"][e, walk_axis]),
        "foot_l_moved_cm": 100 * float(s["foot_h_l"][e, walk_axis]),
        "foot_r_moved_cm": 100 * float(s["foot_h_r"][e, walk_axis]),
        "clip_foot_l_moved_cm": 100 * float(s["ref_foot_h_l"][e, walk_axis]),
        "clip_foot_r_moved_cm": 100 * float(s["ref_foot_h_r"][e, walk_axis]),
        "touchdowns": n_td,
        "clip_touchdowns": n_ref_td,
        "first_touchdown_s": round((first_td + 1) * DT, 2) if first_td >= 0 else "",
        "clip_first_touchdown_s": round((first_ref_td + 1) * DT, 2) if first_ref_td >= 0 else "",
        "w_lag_long_cm": 100 * float(np.mean(s["lag_long"][w])),
        "w_lag_lat_cm": 100 * float(np.mean(s["lag_lat"][w])),
        "w_rob_minus_guid_cm": 100
        * float(np.mean(np.hypot(s["rob_minus_guid_long"][w], s["rob_minus_guid_lat"][w]))),
        "all_rob_minus_guid_cm": 100
        * float(np.mean(np.hypot(s["rob_minus_guid_long"][:end], s["rob_minus_guid_lat"][:end]))),
        "w_heading_err_deg": float(np.mean(s["heading_err_deg"][w])),
        "w_max_abs_roll_deg": float(np.max(np.abs(s["roll_deg"][w]))),
        "w_max_abs_pitch_deg": float(np.max(np.abs(s["pitch_deg"][w]))),
        "w_min_foot_sep_lat_cm": 100 * float(np.min(s["foot_sep_lat"][w])),
        "w_min_foot_dist_cm": 100 * float(np.min(s["foot_dist"][w])),
        "w_min_knee_dist_cm": 100 * float(np.min(s["knee_dist"][w])),
        "w_max_abs_foot_yaw_deg": float(
            np.max(np.abs(np.r_[s["foot_yaw_rel_l_deg"][w], s["foot_yaw_rel_r_deg"][w]]))
        ),
        "w_min_leg_margin_rad": float(np.min(s["leg_margin"][w])),
        "w_min_leg_margin_joint": names[j],
        "all_min_foot_sep_lat_cm": 100 * float(np.min(s["foot_sep_lat"][:end])),
        "first_narrow_s": round((narrow + 1) * DT, 2) if narrow >= 0 else "",
        "clip_min_foot_sep_lat_cm": 100 * float(np.min(s["ref_foot_sep_lat"][:end])),
    }


def cmd_analyze(args: argparse.Namespace) -> int:
    z = np.load(args.save, allow_pickle=False)
    names = tuple(str(n) for n in z["joint_names"])
    motions, guid, out = Path(args.motions), Path(args.guidance), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    clips = [str(c) for c in z["async_ca/clips"]]
    series: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    fails: dict[tuple[str, str], int] = {}
    for _, slot in ROWS:
        for i, c in enumerate(z[f"{slot}/clips"]):
            series[(slot, str(c))] = rollout_series(z, slot, i, motions, guid, names)
            fails[(slot, str(c))] = int(z[f"{slot}/fail_step"][i])
    table = []
    for c in clips:
        onsets = {slot: tilt_onset(series[(slot, c)]) for _, slot in ROWS}
        fallen = [onsets[slot] for _, slot in ROWS if fails[(slot, c)] >= 0]
        for label, slot in ROWS:
            s = series[(slot, c)]
            f = fails[(slot, c)]
            n = len(s["t"])
            # window end: this rollout's tilt onset if it fell, else the other's onset
            # (the same part of the clip), else the whole rollout
            end = onsets[slot] if f >= 0 else (min(fallen) if fallen else n)
            end = n if end < 1 else min(end, n)
            row = {
                "clip": c,
                "policy": label,
                "fell_at_s": round((f + 1) * DT, 2) if f >= 0 else "",
                "tilt_onset_s": round((onsets[slot] + 1) * DT, 2) if onsets[slot] >= 0 else "",
                "window_end_s": round(end * DT, 2),
            }
            axis = 1 if "sideways" in c else 0
            row.update(summarize(s, end, names, axis))
            # the last WINDOW_S up to the fall (fall included), for the rollouts that fall
            last = slice(max(0, n - int(WINDOW_S / DT)), n)
            guid = s["rob_minus_guid_lat" if axis else "rob_minus_guid_long"][last]
            fell = f >= 0
            row["fall_s_rob_minus_guid_along_cm"] = 100 * float(np.mean(guid)) if fell else ""
            row["fall_s_max_abs_roll_deg"] = (
                float(np.max(np.abs(s["roll_deg"][last]))) if fell else ""
            )
            row["fall_s_min_foot_sep_lat_cm"] = (
                100 * float(np.min(s["foot_sep_lat"][last])) if fell else ""
            )
            table.append(row)
    with (out / "per_clip.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        for r in table:
            w.writerow({k: round(v, 2) if isinstance(v, float) else v for k, v in r.items()})
    print(out / "per_clip.csv")
    for c in args.plot.split(","):
        plot_clip(series, fails, c, out / f"{c}.png")
    return 0


def plot_clip(series: dict, fails: dict, clip: str, path: Path) -> None:
    """Six panels over time, both policies (ASYNC-3PT blue, ASYNC-CA red, clip black)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ax_w = 1 if "sideways" in clip else 0  # the walking axis of the heading frame
    along, across = (
        ("lateral (y)", "longitudinal (x)") if ax_w else ("longitudinal (x)", "lateral (y)")
    )
    guid_key = "rob_minus_guid_lat" if ax_w else "rob_minus_guid_long"
    fig, axes = plt.subplots(6, 1, figsize=(8, 13), sharex=True)
    for (label, slot), color in zip(ROWS, ("tab:blue", "tab:red"), strict=True):
        s = series[(slot, clip)]
        t = s["t"]
        f = fails[(slot, clip)]
        ref = slot == "async3pt"  # draw the clip once
        axes[0].plot(t, 100 * s["pelvis_h"][:, ax_w], color=color, label=label)
        axes[1].plot(t, 100 * s["pelvis_h"][:, 1 - ax_w], color=color)
        axes[2].plot(t, 100 * s[guid_key], color=color)
        axes[3].plot(t, 100 * s["foot_sep_lat"], color=color)
        axes[4].plot(t, 100 * s["foot_h_l"][:, ax_w], color=color, label=f"{label} left")
        axes[4].plot(t, 100 * s["foot_h_r"][:, ax_w], color=color, ls="--", label=f"{label} right")
        axes[5].plot(t, s["roll_deg"], color=color)
        axes[5].plot(t, s["pitch_deg"], color=color, ls=":")
        if ref:
            axes[0].plot(t, 100 * s["ref_pelvis_h"][:, ax_w], "k", lw=0.8, label="clip")
            axes[1].plot(t, 100 * s["ref_pelvis_h"][:, 1 - ax_w], "k", lw=0.8)
            axes[3].plot(t, 100 * s["ref_foot_sep_lat"], "k", lw=0.8)
            axes[4].plot(t, 100 * s["ref_foot_h_l"][:, ax_w], "k", lw=0.8, label="clip left")
            axes[4].plot(
                t, 100 * s["ref_foot_h_r"][:, ax_w], "k", lw=0.8, ls="--", label="clip right"
            )
        for ax in axes:
            if f >= 0:
                ax.axvline((f + 1) * DT, color=color, ls="--", lw=0.8)
    titles = (
        f"pelvis displacement, {along} (cm)",
        f"pelvis displacement, {across} (cm)",
        f"robot - guidance base, {along} (cm)",
        "feet: left y - right y\nin pelvis heading (cm)",
        f"foot displacement, {along} (cm)",
        "pelvis roll (solid),\npitch (dotted) (deg)",
    )
    for ax, title in zip(axes, titles, strict=True):
        ax.set_ylabel(title, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[4].legend(fontsize=6, ncol=3)
    axes[-1].set_xlabel("time (s); dashed vertical: fall")
    fig.suptitle(f"{clip}: ASYNC-3PT vs ASYNC-CA (CPU, plans 1 Hz, 10 Hz guidance)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--motions", required=True)
    r.add_argument("--guidance", required=True)
    r.add_argument("--save", required=True)
    r.add_argument("--num-envs", type=int, default=120)
    a = sub.add_parser("analyze")
    a.add_argument("--save", required=True)
    a.add_argument("--motions", required=True)
    a.add_argument("--guidance", required=True)
    a.add_argument("--out", required=True)
    a.add_argument("--plot", default="walk_sideways_006,walk_backward_004")
    args = p.parse_args(argv)
    return cmd_run(args) if args.cmd == "run" else cmd_analyze(args)


if __name__ == "__main__":
    raise SystemExit(main())
