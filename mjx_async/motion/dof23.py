"""Joint columns of motion files: the 29-DoF G1, or the 23-DoF G1 imported into it.

The 23-DoF G1 (Unitree's ``g1_23dof`` model, e.g. ``g1_23dof_rev_1_0`` in Unitree's
``unitree_ros`` / ``unitree_rl_gym`` ``g1_description``) has no wrist pitch / yaw joints
and a single waist joint (yaw). Its 23 hinge joints, in MJCF / URDF order, are the legs
(12, as on the 29-DoF G1), ``waist_yaw_joint``, then each arm's shoulder pitch, roll, yaw,
elbow and wrist roll, left arm first (``G1_23DOF_JOINT_NAMES``).

A 23-DoF clip is imported into the 29-DoF model column by column, by joint name; the six
joints the 23-DoF G1 lacks (``HELD_JOINT_NAMES``: waist roll / pitch, both wrists' pitch
and yaw) are held at the model's default pose (the ``home`` keyframe,
``G1.default_joint_pos_rad``; 0 rad for all six). This happens only when the caller says
the file is a 23-DoF clip (``dof=23``, the CLI's ``--dof 23``) or the file's own joint list
names the 23 joints: a bare ``[T, 23]`` array is refused with an error that says so, since
23 columns could as well be a truncated or foreign layout.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mjx_async.errors import MotionError, MotionFormatError

#: The 23 hinge joints of the 23-DoF G1, in its MJCF order.
G1_23DOF_JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
)

#: Joints of the 29-DoF model that the 23-DoF G1 lacks, in ``robot.JOINT_NAMES`` order.
HELD_JOINT_NAMES: tuple[str, ...] = (
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)

#: Values accepted for ``dof`` (None: the file's own joint list, else 29).
SUPPORTED_DOFS: tuple[int, ...] = (23, 29)

#: Pickle keys that may hold a file's joint list (first one present wins).
JOINT_LIST_KEYS: tuple[str, ...] = ("joint_names", "dof_names")


def check_dof(dof: Any, where: str) -> int | None:
    """``dof`` as an int in ``SUPPORTED_DOFS`` (or None), else ``MotionError``."""
    if dof is None:
        return None
    if isinstance(dof, bool) or not isinstance(dof, int | np.integer) or dof not in SUPPORTED_DOFS:
        raise MotionError(f"{where}: dof must be one of {list(SUPPORTED_DOFS)}, got {dof!r}")
    return int(dof)


def _joint_list(value: Any, where: str, field: str) -> list[str]:
    if isinstance(value, np.ndarray):
        if value.ndim != 1 or value.dtype.kind not in "US":
            raise MotionFormatError(f"{where}: {field} must be a 1-D array of joint names")
        return [str(n) for n in value]
    if not isinstance(value, list | tuple) or not all(isinstance(n, str) for n in value):
        raise MotionFormatError(f"{where}: {field} must be a list of joint names (strings)")
    return list(value)


def _variant_of_names(names: list[str], where: str, field: str) -> int:
    """29 or 23: which G1 the joint list ``names`` describes, else MotionFormatError."""
    from mjx_async.robot import JOINT_NAMES

    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MotionFormatError(f"{where}: {field} names joints more than once: {dup}")
    unknown = [n for n in names if n not in JOINT_NAMES]
    if unknown:
        raise MotionFormatError(
            f"{where}: {field} has joints the G1 model does not know: {unknown}"
        )
    if set(names) == set(JOINT_NAMES):
        return 29
    if set(names) == set(G1_23DOF_JOINT_NAMES):
        return 23
    missing = [n for n in G1_23DOF_JOINT_NAMES if n not in names]
    raise MotionFormatError(
        f"{where}: {field} names {len(names)} joints, neither the 29 of the G1 nor the 23 of "
        f"the 23-DoF G1 (missing {missing or [n for n in JOINT_NAMES if n not in names]})"
    )


def joint_pos_29(
    joint_pos: np.ndarray,
    where: str,
    field: str,
    *,
    joint_names: Any = None,
    names_field: str = "joint_names",
    dof: int | None = None,
    allow_23: bool = True,
) -> tuple[np.ndarray, dict[str, str]]:
    """A file's joint columns as ``[T, 29]`` angles in ``robot.JOINT_NAMES`` order.

    Args:
      joint_pos: ``[T, J]`` joint angles (rad) as stored in the file.
      where: the file (for error messages).
      field: the name of ``joint_pos`` in the file.
      joint_names: the file's joint list ``[J]`` (names of the columns), or None: the
        columns follow ``robot.JOINT_NAMES`` (J = 29) or ``G1_23DOF_JOINT_NAMES`` (J = 23,
        only with ``dof=23``).
      names_field: the name of ``joint_names`` in the file.
      dof: 23 or 29: what the caller says the file is; None: the joint list decides, else
        29.
      allow_23: False where the format has no 23-DoF variant (the 23-DoF case is refused).
    Returns:
      the ``[T, 29]`` angles and metadata entries (``source_dof``, ``held_joints`` for
      a 23-DoF clip; empty for a 29-DoF one).
    Raises:
      MotionFormatError: a wrong column count, a joint list that does not match the columns
        or names unknown, duplicate or missing joints; ``[T, 23]`` without ``dof=23`` or a
        joint list; ``dof=23`` on a 29-joint file (and the reverse).
    """
    from mjx_async.robot import JOINT_NAMES

    dof = check_dof(dof, where)
    a = np.asarray(joint_pos)
    width = a.shape[1] if a.ndim == 2 else None
    names = None if joint_names is None else _joint_list(joint_names, where, names_field)
    if names is not None:
        if a.ndim != 2 or width != len(names):
            raise MotionFormatError(
                f"{where}: {names_field} names {len(names)} joints but {field} has shape "
                f"{list(a.shape)} (expected [T, {len(names)}])"
            )
        variant = _variant_of_names(names, where, names_field)
    elif width in SUPPORTED_DOFS:
        variant = int(width)
    else:
        raise MotionFormatError(
            f"{where}: {field} must have shape [T, 29] (or [T, 23] for a 23-DoF G1 clip), "
            f"got {list(a.shape)}"
        )
    if variant == 23 and not allow_23:
        raise MotionFormatError(
            f"{where}: {field} holds the 23 joints of the 23-DoF G1, which this format does "
            "not support (23-DoF clips are read from GMR / TWIST pickles only)"
        )
    if dof == 23 and variant == 29:
        raise MotionFormatError(
            f"{where}: the file has the 29 joints of the 29-DoF G1 but dof=23 (--dof 23) "
            "was given; drop --dof 23, it is only for 23-DoF clips"
        )
    if dof == 29 and variant == 23:
        raise MotionFormatError(
            f"{where}: {field} has 23 joints (the 23-DoF G1) but dof=29 (--dof 29) was given; "
            "import it with --dof 23 (dof=23)"
        )
    if variant == 23 and names is None and dof != 23:
        raise MotionFormatError(
            f"{where}: {field} has 23 joints, not the 29 of the G1 model: this looks like a "
            "clip of the 23-DoF G1 (no wrist pitch / yaw, waist yaw only). Import it with "
            "--dof 23 (dof=23 in load_motion): wrist pitch / yaw and waist roll / pitch are "
            "then held at the default pose"
        )
    order = list(JOINT_NAMES if variant == 29 else G1_23DOF_JOINT_NAMES)
    column = {n: i for i, n in enumerate(names if names is not None else order)}
    if variant == 29:
        return a[:, [column[n] for n in JOINT_NAMES]], {}
    from mjx_async.robot import load_g1

    out = np.repeat(load_g1().default_joint_pos_rad[None, :], a.shape[0], axis=0)
    for j, n in enumerate(JOINT_NAMES):
        if n in column:
            out[:, j] = a[:, column[n]]
    return out, {"source_dof": "23", "held_joints": ",".join(HELD_JOINT_NAMES)}


def pickle_joint_list(data: dict[Any, Any]) -> tuple[Any, str]:
    """The joint list of a motion pickle and its key (``JOINT_LIST_KEYS``), or (None, '')."""
    for key in JOINT_LIST_KEYS:
        if data.get(key) is not None:
            return data[key], key
    return None, ""
