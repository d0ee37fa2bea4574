"""The MPC guidance file: its format tag, its arrays, and the one reader and validator.

``mjx-async mpc complete`` (``mjx_async.mpc.batches``) writes one guidance file per clip;
the ASYNC-CA env (``mjx_async.envs.guidance``), the MPC's accuracy and plot tools and the
evaluation's lookup study read them. All of them use this module: ``FORMAT`` and the key
names below, ``read_guidance_file`` (the npz read and the format check) and
``check_guidance_file`` (the layout, and optionally the planner settings a reader needs).
Files written before a key was renamed carry its old name (``RENAMED_KEYS``);
``read_guidance_file`` returns it under the current one, so every reader sees the names
below.

Layout (``<out>/<clip file name>.npz``, format ``FORMAT``; ``K`` plans, ``H`` waypoints,
float32 unless noted; frames: ``bk`` = the reference pelvis frame at ``t_k``, ``w`` = the
clip's world):

======================  ===============  ==================================================
key                     shape            meaning
======================  ===============  ==================================================
format                  str              ``"mjx_async.mpc_guidance/1"``
clip_name, clip_source  str              the clip
timeline_fps            float64          50.0: the clip timeline ``plan_frame`` indexes
timeline_num_frames     int64            frames of the clip at ``timeline_fps``
update_rate_hz, tau_s   float64          grid plans per second (Hz), waypoint spacing (s)
horizon                 int64            ``H``
joint_names             [17] str         ``robot.UPPER_BODY_JOINT_NAMES``
keypoint_names          [3] str          ``robot.KEYPOINT_NAMES``
config_json             str              the resolved ``MpcConfig``
plan_time_s             [K] float64      ``t_k`` (s from the clip's first frame)
plan_frame              [K] int64        ``round(t_k * timeline_fps)``
waypoint_time_s         [K, H] float64   ``t_{k,i}`` (not clamped)
waypoint_valid          [K, H] bool      ``t_{k,i} <=`` the clip's duration
root_pose_w_tk          [K, 7]           reference pelvis pose at ``t_k`` (world)
up_bk                   [K, 3]           world +z in ``b_{t_k}``
plan_bk                 [K, H, 3, 7]     the sparse input plan ``T_k``
base_pose_bk            [K, H, 7]        completed base pose (``G_k``)
q_up                    [K, H, 17]       completed upper-body joints (``G_k``, rad)
keypoint_pose_bk        [K, H, 3, 7]     keypoints of the completed state
residual_pos_m          [K, H, 3]        |completed - planned| keypoint position (m)
residual_rot_rad        [K, H, 3]        completed vs planned keypoint angle (rad)
tracked                 [K, H, 3] bool   residual within the config's tolerances
reachable               [K] bool         every waypoint tracked, every QP solved
qp_failures             [K] int32        QP steps without a solution (state held)
collision_backtracks    [K] int32        step halvings that kept the pairs apart
initial_clip_rad        [K]              how far ``q_up(t_k)`` was clipped into limits
solve_time_s            [K] float64      wall time of each completion
ref_base_pose_bk        [K, H, 7]        the reference's own pelvis in ``b_{t_k}`` (eval only)
ref_q_up                [K, H, 17]       the reference's own upper-body joints (eval only)
======================  ===============  ==================================================

An env on the same timeline reads plan ``k`` at ``t_k`` (``k = floor(t * update_rate_hz)``
when its planner runs on this grid) and the waypoint ``i = i_hat`` of ``base_pose_bk`` /
``q_up``; ``ref_*`` are the clip's own values, for evaluating the completion, never inputs.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Mapping
from pathlib import Path
from types import MappingProxyType

import numpy as np

from mjx_async.errors import FileFormatError
from mjx_async.robot import UPPER_BODY_JOINT_NAMES

#: Name and version of the guidance file format; ``FORMAT`` is the tag every file carries.
FORMAT_NAME = "mjx_async.mpc_guidance"
FORMAT_VERSION = 1
FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
#: The clip timeline of the guidance (the control rate, frames per second).
TIMELINE_FPS = 50.0

#: Per-file scalars and names (the table above, in order).
HEADER_KEYS: tuple[str, ...] = (
    "format",
    "clip_name",
    "clip_source",
    "timeline_fps",
    "timeline_num_frames",
    "update_rate_hz",
    "tau_s",
    "horizon",
    "joint_names",
    "keypoint_names",
    "config_json",
)
#: Per-plan arrays (leading axis ``K``), in the table's order.
PLAN_KEYS: tuple[str, ...] = (
    "plan_time_s",
    "plan_frame",
    "waypoint_time_s",
    "waypoint_valid",
    "root_pose_w_tk",
    "up_bk",
    "plan_bk",
    "base_pose_bk",
    "q_up",
    "keypoint_pose_bk",
    "residual_pos_m",
    "residual_rot_rad",
    "tracked",
    "reachable",
    "qp_failures",
    "collision_backtracks",
    "initial_clip_rad",
    "solve_time_s",
    "ref_base_pose_bk",
    "ref_q_up",
)
#: The planner grid a file was completed on: what a reader must match.
GRID_KEYS: tuple[str, ...] = (
    "update_rate_hz",
    "tau_s",
    "horizon",
    "timeline_fps",
    "timeline_num_frames",
)
#: The completed guidance an env reads (``[K, H, 7]`` base poses, ``[K, H, 17]`` joints).
GUIDANCE_KEYS: tuple[str, ...] = ("base_pose_bk", "q_up")
#: Keys that files of this format carried under an older name, ``{old: current}``: the
#: planning-time grid rate was ``plan_rate_hz`` before the planner's update rate had one
#: name (``mjx_async.planner_timing``). Read under the current name; never written.
RENAMED_KEYS: Mapping[str, str] = MappingProxyType({"plan_rate_hz": "update_rate_hz"})


def read_guidance_file(
    path: str | os.PathLike[str],
    *,
    error: type[Exception] = FileFormatError,
    format_error: type[Exception] | None = None,
    keys: Collection[str] | None = None,
    hint: str = "",
) -> dict[str, np.ndarray]:
    """A guidance file's arrays (all of them, or only ``keys`` and the format tag), under
    the current key names (``RENAMED_KEYS``: a file written with an old name reads the same).

    Args:
      path: the file.
      error: raised when the file cannot be read at all (missing, truncated, corrupt, a
        missing key of ``keys``); the caller's typed error.
      format_error: raised for a readable npz whose ``format`` is not ``FORMAT``
        (default: ``error``).
      keys: read only these members (others are left unread).
      hint: what the user can do, appended to unreadable-file messages.
    Returns:
      ``{key: array}``.
    Raises:
      error, format_error: the message names the file (and the tag found).
    """
    from mjx_async.readers import read_npz

    path = Path(path)
    data = read_npz(
        path,
        error=error,
        what="guidance file",
        hint=hint,
        keys=None if keys is None else ["format", *(k for k in keys if k != "format")],
        renamed=RENAMED_KEYS,
    )
    tag = data.get("format")
    found = str(tag) if tag is not None and tag.shape == () else "?"
    if found != FORMAT:
        raise (format_error or error)(
            f"{path}: not an MPC guidance file (format {found!r}, expected {FORMAT!r})"
        )
    return data


def guidance_value(
    data: Mapping[str, np.ndarray], key: str, path: str | os.PathLike[str], error: type[Exception]
) -> np.ndarray:
    """``data[key]``, or ``error`` naming the file and the missing key."""
    if key not in data:
        raise error(f"{path}: key '{key}' is missing")
    return data[key]


def _scalar(
    data: Mapping[str, np.ndarray], key: str, path: str | os.PathLike[str], error: type[Exception]
) -> float:
    value = np.asarray(guidance_value(data, key, path, error))
    if value.shape != () or value.dtype.kind not in "biuf":
        raise error(f"{path}: {key} must be a number, got {value.dtype} of shape {value.shape}")
    return float(value)


def _close(got: float, want: float) -> bool:
    return abs(got - float(want)) <= 1e-6 * max(1.0, abs(float(want)))


def check_guidance_file(
    path: str | os.PathLike[str],
    data: Mapping[str, np.ndarray],
    *,
    error: type[Exception] = FileFormatError,
    expected: Mapping[str, tuple[float, str]] | None = None,
) -> np.ndarray:
    """Check a read guidance file's layout, and its grid against what a reader needs.

    Checked: every ``expected`` grid key (``GRID_KEYS``: ``{key: (value, what the value
    is)}``) equals the file's; ``joint_names`` are ``robot.UPPER_BODY_JOINT_NAMES``;
    ``plan_frame`` is ``[K]`` (``K >= 1``), starts at 0 and increases; ``base_pose_bk`` is
    ``[K, H, 7]`` and ``q_up`` ``[K, H, 17]`` (``H`` the file's ``horizon``), both finite.

    Args:
      path: the file (for messages).
      data: its arrays (``read_guidance_file``), with at least ``GRID_KEYS``,
        ``joint_names``, ``plan_frame`` and ``GUIDANCE_KEYS``.
      error: the exception raised.
      expected: grid values the reader needs, e.g. ``{"horizon": (20, "the env
        planner's horizon")}``.
    Returns:
      ``[K]`` int64 ``plan_frame``.
    Raises:
      error: the message names the file, the clip, the key and both values.
    """
    clip = data.get("clip_name")
    where = f"{path} (clip '{clip}')" if clip is not None and clip.shape == () else f"{path}"
    for key, (want, what) in (expected or {}).items():
        got = _scalar(data, key, path, error)
        if not _close(got, want):
            raise error(f"{where}: {key} = {got:g} does not match {what} ({float(want):g})")
    horizon = _scalar(data, "horizon", path, error)
    if not (np.isfinite(horizon) and horizon == round(horizon) and horizon >= 1):
        raise error(f"{where}: horizon = {horizon:g} is not a positive whole number")
    joints = tuple(str(j) for j in np.ravel(guidance_value(data, "joint_names", path, error)))
    if joints != tuple(UPPER_BODY_JOINT_NAMES):
        raise error(f"{where}: joint_names {joints} are not robot.UPPER_BODY_JOINT_NAMES")
    frames = np.asarray(guidance_value(data, "plan_frame", path, error))
    num = int(frames.shape[0]) if frames.ndim == 1 else -1
    shapes = {
        "plan_frame": (num,),
        "base_pose_bk": (num, int(horizon), 7),
        "q_up": (num, int(horizon), len(UPPER_BODY_JOINT_NAMES)),
    }
    for key, shape in shapes.items():
        arr = np.asarray(guidance_value(data, key, path, error))
        if num < 1 or arr.shape != shape:
            raise error(
                f"{where}: {key} has shape {arr.shape}, expected {shape} "
                "([plans, horizon, ...], at least one plan)"
            )
    if frames.dtype.kind not in "biuf" or frames[0] != 0 or np.any(np.diff(frames) <= 0):
        raise error(
            f"{where}: plan_frame must start at 0 and increase, got {frames[:5].tolist()} ..."
        )
    for key in GUIDANCE_KEYS:
        arr = np.asarray(data[key])
        if arr.dtype.kind not in "biuf":
            raise error(f"{where}: {key} must be numbers, got {arr.dtype}")
        bad = ~np.all(np.isfinite(arr.astype(np.float64).reshape(num, -1)), axis=1)
        if bad.any():
            raise error(
                f"{where}: {key} has NaN or inf in {int(bad.sum())} plan(s), first plan "
                f"{int(np.argmax(bad))} (t_k = {int(frames[np.argmax(bad)])} frames)"
            )
    return frames.astype(np.int64)
