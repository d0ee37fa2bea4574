"""The error of reading guidance off its planning grid (``envs.guidance.mpc_guidance_at``).

A training env plans at any frame, but ``mpc complete`` completes plans on a grid
``t_k = k / rate``. The env reads the latest grid plan and re-times it by the offset
``s = t - t_k`` (``envs.guidance.retime_guidance``). This module measures what that costs:
given the completions of the same clips at a coarse rate (the training grid, e.g. 1 Hz)
and at a fine rate whose plan times include the off-grid times (e.g. 10 Hz), it compares,
for every fine plan, the re-timed coarse guidance with the fine plan's own completion
(both in the fine plan's ``b_{t}``, waypoints inside the clip only), binned by the offset.

The fine completion is what a planner completing at ``t`` itself would give, so the
difference is the lookup's error alone. For scale, each bin also reports how far the fine
completion is from the clip's own base (``ref_base_pose_bk``), the MPC's own error.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from mjx_async.errors import ConfigError
from mjx_async.planner_timing import UPDATE_RATE_HZ


@dataclasses.dataclass(frozen=True)
class LookupErrorRow:
    """Errors of the plans whose offset from the coarse grid falls in one bin.

    Attributes:
      offset_s: the bin's offset ``s`` from the latest coarse plan (s).
      plans: fine plans in the bin.
      base_pos_cm / base_rot_deg: mean over plans and waypoints of the re-timed coarse base
        against the fine completion (position in cm, rotation angle in deg).
      base_pos_p95_cm: the 95th percentile of the per-waypoint position error (cm).
      q_up_deg: mean absolute upper-body joint difference (deg).
      mpc_base_pos_cm / mpc_base_rot_deg: the fine completion against the clip's own base
        (the MPC's own error, for scale).
    """

    offset_s: float
    plans: int
    base_pos_cm: float
    base_pos_p95_cm: float
    base_rot_deg: float
    q_up_deg: float
    mpc_base_pos_cm: float
    mpc_base_rot_deg: float


def _files_by_clip(folder: Path, update_rate_hz: float) -> dict[str, dict[str, np.ndarray]]:
    from mjx_async.mpc.batches import load_guidance

    if not folder.is_dir():
        raise ConfigError(f"{folder}: guidance folder does not exist")
    out = {}
    for path in sorted(folder.glob("*.npz")):
        data = load_guidance(path)
        if abs(float(data["update_rate_hz"]) - update_rate_hz) < 1e-9:
            out[str(data["clip_name"])] = data
    if not out:
        raise ConfigError(f"{folder}: no guidance files at {update_rate_hz:g} Hz")
    return out


def _pose_errors(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation-angle (rad) differences of poses ``[..., 7]``."""
    pos = np.linalg.norm(a[..., :3] - b[..., :3], axis=-1)
    dot = np.abs(np.sum(a[..., 3:] * b[..., 3:], axis=-1))
    rot = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
    return pos, rot


def lookup_error(
    coarse: str | os.PathLike[str],
    fine: str | os.PathLike[str],
    *,
    coarse_rate_hz: float = UPDATE_RATE_HZ,
    fine_rate_hz: float = 10.0,
    clips: Sequence[str] | None = None,
) -> list[LookupErrorRow]:
    """Off-grid lookup error, one row per offset bin of ``1 / fine_rate_hz``.

    Args:
      coarse, fine: ``mpc complete`` folders of the same clips at the two rates (one folder
        may hold both).
      coarse_rate_hz: the grid the env reads (its planner's update rate).
      fine_rate_hz: a multiple of it; its plan times give the offsets.
      clips: clip names to use (default: every clip in both folders).

    Raises:
      ConfigError: folders without files at those rates, no common clip, or a fine rate
        that is not a whole multiple of the coarse one.
    """
    from mjx_async.envs.guidance import retime_guidance

    ratio = fine_rate_hz / coarse_rate_hz
    if ratio < 2 or abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"fine_rate_hz={fine_rate_hz:g} must be a whole multiple (>= 2) of "
            f"coarse_rate_hz={coarse_rate_hz:g}"
        )
    a = _files_by_clip(Path(coarse), coarse_rate_hz)
    b = _files_by_clip(Path(fine), fine_rate_hz)
    names = sorted(set(a) & set(b)) if clips is None else list(clips)
    missing = [n for n in names if n not in a or n not in b]
    if not names or missing:
        raise ConfigError(f"clips without guidance at both rates: {missing or 'all'}")
    retime = jax.jit(jax.vmap(retime_guidance, in_axes=(0, 0, 0, None)))
    bins: dict[int, list[tuple[np.ndarray, ...]]] = {}
    for name in names:
        ca, fi = a[name], b[name]
        tau = float(ca["tau_s"])
        dt = 1.0 / float(ca["timeline_fps"])
        k = np.searchsorted(ca["plan_frame"], fi["plan_frame"], side="right") - 1
        offset_s = (fi["plan_frame"] - ca["plan_frame"][k]) * dt
        got = retime(
            np.asarray(ca["base_pose_bk"][k], np.float32),
            np.asarray(ca["q_up"][k], np.float32),
            np.asarray(offset_s, np.float32),
            tau,
        )
        valid = np.asarray(fi["waypoint_valid"], bool)
        base_err = _pose_errors(np.asarray(got.base_pose_bk, np.float64), fi["base_pose_bk"])
        mpc_err = _pose_errors(fi["base_pose_bk"], fi["ref_base_pose_bk"])
        q_err = np.mean(np.abs(np.asarray(got.q_up, np.float64) - fi["q_up"]), axis=-1)
        for j, s in enumerate(offset_s):
            m = valid[j]
            b_idx = round(s * fine_rate_hz)
            errs = (base_err[0][j], base_err[1][j], q_err[j], mpc_err[0][j], mpc_err[1][j])
            bins.setdefault(b_idx, []).append(tuple(e[m] for e in errs))
    rows = []
    for b_idx in sorted(bins):
        parts = [np.concatenate([p[i] for p in bins[b_idx]]) for i in range(5)]
        rows.append(
            LookupErrorRow(
                offset_s=b_idx / fine_rate_hz,
                plans=len(bins[b_idx]),
                base_pos_cm=100.0 * float(np.mean(parts[0])),
                base_pos_p95_cm=100.0 * float(np.percentile(parts[0], 95)),
                base_rot_deg=float(np.degrees(np.mean(parts[1]))),
                q_up_deg=float(np.degrees(np.mean(parts[2]))),
                mpc_base_pos_cm=100.0 * float(np.mean(parts[3])),
                mpc_base_rot_deg=float(np.degrees(np.mean(parts[4]))),
            )
        )
    return rows


def markdown_table(rows: Sequence[LookupErrorRow]) -> str:
    """The rows as a markdown table."""
    head = (
        "| offset s (s) | plans | base pos (cm) | base pos p95 (cm) | base rot (deg) | "
        "q_up (deg) | MPC vs clip: pos (cm) | rot (deg) |\n|---|---|---|---|---|---|---|---|"
    )
    lines = [
        f"| {r.offset_s:.2f} | {r.plans} | {r.base_pos_cm:.2f} | {r.base_pos_p95_cm:.2f} | "
        f"{r.base_rot_deg:.2f} | {r.q_up_deg:.2f} | {r.mpc_base_pos_cm:.2f} | "
        f"{r.mpc_base_rot_deg:.2f} |"
        for r in rows
    ]
    return "\n".join([head, *lines])
