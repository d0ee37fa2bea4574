"""holosoma's MuJoCo motion npz (the ``holosoma`` format).

amazon-far/holosoma converts its retargeted G1 motions for whole-body tracking with
``data_conversion/convert_data_format_mj.py``, which replays the motion in holosoma's own
MuJoCo model of the G1 and records every frame. The file resembles the mjlab / BeyondMimic
npz but differs in three ways, so it is read as a format of its own:

=====================  ========================================================================
key                    holosoma layout
=====================  ========================================================================
``fps``                [1], the output rate (Hz)
``joint_pos``          [T, 36]: the full MuJoCo ``qpos``: root x, y, z (m), root quaternion
                       w, x, y, z, then the 29 joint angles (rad) (mjlab: [T, 29] joints only)
``joint_vel``          [T, 35]: the full ``qvel`` (root linear, root angular, 29 joints)
``body_pos_w``         [T, B, 3]: ``xpos`` of *every* body of holosoma's model, the world at
                       index 0 (B = 51 for its ``g1_29dof``), in holosoma's body order
``body_quat_w``        [T, B, 4]: ``xquat`` (w, x, y, z), same bodies
``body_lin_vel_w``,    [T, B, 3], same bodies (optional here)
``body_ang_vel_w``
``joint_names``        [29] hinge joint names, qpos order (optional here; mapped by name)
``body_names``         [B] body names, ``world`` first (required: bodies are mapped by name)
``object_*``           with-object variant only: ``object_pos_w`` [T, 3], ``object_quat_w``
                       [T, 4], ``object_lin_vel_w`` / ``object_ang_vel_w`` [T, 3]
=====================  ========================================================================

holosoma's model has bodies this project's G1 model lacks (the world, ``pelvis_contour_link``,
the ankle intermediate links and ankle-roll contact spheres, ``waist_support_link``, the
rubber hands with their thumb / pinky points). Those are ignored, and their names recorded in
the clip's metadata (``ignored_bodies``). Every body of the project's model must be present
by name. The ``object_*`` trajectory is not imported either (``ignored_keys`` in the
metadata): a ``MotionClip`` holds the robot only.

The clip is the root pose and the joints of ``joint_pos``. The file's body poses are a
check: the pelvis orientation in ``body_quat_w`` must match the qpos root quaternion
(``ROOT_QUAT_TOL_RAD``; catches a file whose quaternion is not w, x, y, z), and every model
body's position in ``body_pos_w`` must match this project's forward kinematics of the clip
within ``BODY_POS_TOL_M``. That tolerance is loose on purpose: holosoma's model places some
body origins differently from MuJoCo Menagerie's (its ``waist_roll_link`` origin is 9 mm
below Menagerie's and its ``torso_link`` origin 1 cm above; the waist joints turn about
those origins), while a joint or body that is not where its name says is off by decimetres.
The largest deviation found is recorded in the metadata (``body_pos_max_dev_m``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mjx_async.errors import MotionError, MotionFormatError
from mjx_async.motion.clip import MotionClip

#: Keys every holosoma motion file has to carry.
HOLOSOMA_REQUIRED_KEYS: tuple[str, ...] = (
    "fps",
    "joint_pos",
    "body_pos_w",
    "body_quat_w",
    "body_names",
)
#: Width of the free joint's part of qpos (position 3 + quaternion 4) and of qvel (6).
ROOT_QPOS_WIDTH = 7
ROOT_QVEL_WIDTH = 6
#: Prefix of the object-trajectory keys of holosoma's with-object variant.
OBJECT_KEY_PREFIX = "object_"
#: Largest accepted distance (m) between a body's position in the file and the FK of the clip.
BODY_POS_TOL_M = 0.05
#: Largest accepted angle (rad) between the pelvis ``body_quat_w`` and the qpos quaternion.
ROOT_QUAT_TOL_RAD = 1e-2


def qpos_width() -> int:
    """36: the width of holosoma's ``joint_pos`` (root 7 + the 29 joints)."""
    from mjx_async.robot import JOINT_NAMES

    return ROOT_QPOS_WIDTH + len(JOINT_NAMES)


def looks_like_holosoma(keys: Iterable[str], joint_pos_shape: tuple[int, ...] | None) -> bool:
    """Whether an npz with ``keys`` and this ``joint_pos`` shape is in holosoma's layout.

    It is when it has the keys of ``HOLOSOMA_REQUIRED_KEYS`` and ``joint_pos`` is
    ``[T, 36]`` (the full qpos); an mjlab file's ``joint_pos`` is ``[T, 29]``.
    """
    keys = set(keys)
    return (
        set(HOLOSOMA_REQUIRED_KEYS) <= keys
        and joint_pos_shape is not None
        and len(joint_pos_shape) == 2
        and joint_pos_shape[1] == qpos_width()
    )


def _names(value: np.ndarray, where: str, field: str) -> list[str]:
    if value.dtype.kind not in "US" or value.ndim != 1:
        raise MotionFormatError(f"{where}: {field} must be a 1-D array of strings")
    names = [str(n) for n in value]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MotionFormatError(f"{where}: {field} has names more than once: {dup}")
    return names


def _model_body_positions(qpos: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """Body names (world excluded) and ``[T, B, 3]`` positions of the G1 model at ``qpos``."""
    import mujoco

    from mjx_async.robot import load_g1

    g1 = load_g1()
    model = g1.model
    data = mujoco.MjData(model)
    full = np.repeat(g1.default_qpos[None, :], qpos.shape[0], axis=0)
    full[:, :ROOT_QPOS_WIDTH] = qpos[:, :ROOT_QPOS_WIDTH]
    full[:, g1.joint_qpos_adr] = qpos[:, ROOT_QPOS_WIDTH:]
    out = np.empty((qpos.shape[0], model.nbody - 1, 3))
    for t in range(qpos.shape[0]):
        data.qpos[:] = full[t]
        mujoco.mj_kinematics(model, data)
        out[t] = data.xpos[1:]
    return g1.body_names, out


def load_holosoma_npz(path: str | os.PathLike[str]) -> MotionClip:
    """Load holosoma's converted MuJoCo motion npz (layout in the module docstring).

    Returns:
      the validated clip: root pose and joints from ``joint_pos`` (the qpos; joints mapped
      by ``joint_names`` when present), named after the file stem.
    Raises:
      MotionFormatError: a missing key, a wrong shape, a joint or body list that does not
        name the model's joints / bodies, a pelvis orientation that differs from the qpos
        quaternion.
      MotionError: a body far from where the clip's forward kinematics puts it, and the
        ``MotionClip`` checks (rate, frame count, unit quaternion, joint limits).
    """
    from mjx_async.motion.dof23 import joint_pos_29
    from mjx_async.motion.io import _file_fps, _numeric, _read_npz

    path = Path(path)
    data = _read_npz(path)
    where = str(path)
    missing = [k for k in HOLOSOMA_REQUIRED_KEYS if k not in data]
    if missing:
        raise MotionFormatError(
            f"{path}: not a holosoma motion file: missing keys {missing} (found "
            f"{sorted(data)}); an mjlab / BeyondMimic npz is read with --format mjlab"
        )
    fps = _file_fps(data["fps"], where)
    width = qpos_width()
    qpos = _numeric(data["joint_pos"], where, "joint_pos", (None, width))
    num_frames = qpos.shape[0]
    joints, _ = joint_pos_29(
        qpos[:, ROOT_QPOS_WIDTH:],
        where,
        f"joint_pos[:, {ROOT_QPOS_WIDTH}:]",
        joint_names=data.get("joint_names"),
        allow_23=False,
    )
    if "joint_vel" in data:
        _numeric(data["joint_vel"], where, "joint_vel", (num_frames, width - 1))
    body_pos = _numeric(data["body_pos_w"], where, "body_pos_w", (num_frames, None, 3))
    num_bodies = body_pos.shape[1]
    body_quat = _numeric(data["body_quat_w"], where, "body_quat_w", (num_frames, num_bodies, 4))
    for key in ("body_lin_vel_w", "body_ang_vel_w"):
        if key in data:
            _numeric(data[key], where, key, (num_frames, num_bodies, 3))
    file_names = _names(data["body_names"], where, "body_names")
    if len(file_names) != num_bodies:
        raise MotionFormatError(
            f"{path}: body_names has {len(file_names)} entries but body_pos_w has "
            f"{num_bodies} bodies"
        )
    from mjx_async.robot import ROOT_BODY, load_g1

    model_names = load_g1().body_names
    index = {n: i for i, n in enumerate(file_names)}
    absent = [n for n in model_names if n not in index]
    if absent:
        raise MotionFormatError(
            f"{path}: body_names lacks bodies of the G1 model: {absent} (bodies are mapped "
            f"by name; the file names {file_names})"
        )
    root_pos = qpos[:, 0:3]
    root_quat = qpos[:, 3:7]
    pelvis_q = body_quat[:, index[ROOT_BODY]]
    norms = np.linalg.norm(root_quat, axis=1) * np.linalg.norm(pelvis_q, axis=1)
    cos_half = np.abs(np.sum(root_quat * pelvis_q, axis=1)) / np.maximum(norms, 1e-12)
    angle = 2.0 * np.arccos(np.clip(cos_half, -1.0, 1.0))
    worst = int(np.argmax(angle))
    if angle[worst] > ROOT_QUAT_TOL_RAD:
        raise MotionFormatError(
            f"{path}: the root quaternion joint_pos[{worst}, 3:7] (read as w, x, y, z) is "
            f"{angle[worst]:.3f} rad from body_quat_w of '{ROOT_BODY}' at that frame "
            f"(tolerance {ROOT_QUAT_TOL_RAD} rad): not holosoma's qpos layout"
        )
    clip = MotionClip(
        name=path.stem,
        fps=fps,
        root_pos_w=root_pos,
        root_quat_w=root_quat,
        joint_pos=joints,
        source=str(path),
        metadata={"format": "holosoma"},
    )
    fk_names, fk_pos = _model_body_positions(clip.qpos)
    cols = [index[n] for n in fk_names]
    dev = np.linalg.norm(body_pos[:, cols] - fk_pos, axis=2)
    frame, b = (int(i) for i in np.unravel_index(np.argmax(dev), dev.shape))
    if dev[frame, b] > BODY_POS_TOL_M:
        raise MotionError(
            f"{path}: body_pos_w of '{fk_names[b]}' (column {cols[b]}) is "
            f"{dev[frame, b]:.3f} m from where the G1 model's forward kinematics of "
            f"joint_pos puts it at frame {frame} (tolerance {BODY_POS_TOL_M} m): the file's "
            "joints or bodies are not in the order its joint_names / body_names say, or it "
            "is not a G1 motion"
        )
    extra = [n for n in file_names if n not in set(model_names)]
    object_keys = sorted(k for k in data if k.startswith(OBJECT_KEY_PREFIX))
    metadata = dict(clip.metadata)
    metadata["body_pos_max_dev_m"] = f"{dev[frame, b]:.4f}"
    if extra:
        metadata["ignored_bodies"] = ",".join(extra)
    if object_keys:
        metadata["ignored_keys"] = ",".join(object_keys)
        metadata["note"] = "object trajectory (object_*) not imported: a clip holds the robot"
    return clip.replace(metadata=metadata)
