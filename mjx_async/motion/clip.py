"""The validated ``MotionClip``: one G1 reference motion on the host, in numpy.

A clip is the minimal, format-independent description of a motion: the rate, the root
(pelvis) pose in the world frame, and the 29 joint angles in ``robot.JOINT_NAMES`` order.
Everything else (body and keypoint poses, velocities) is derived by forward kinematics
(``mjx_async.motion.kinematics``).

Validation runs in the constructor, so a ``MotionClip`` that exists is valid:

* ``fps`` a real number in ``[MIN_FPS_HZ, MAX_FPS_HZ]``; at least 2 frames; a duration
  of at most ``MAX_DURATION_S``;
* shapes ``root_pos_w [T, 3]``, ``root_quat_w [T, 4]`` (w, x, y, z), ``joint_pos [T, 29]``;
* arrays of real numbers (floating point or integer: bool, complex, string and object
  arrays are refused), every value finite;
* root positions within physical range: ``|x|, |y| <= MAX_ROOT_HORIZONTAL_M``,
  ``|z| <= MAX_ROOT_HEIGHT_M``;
* root quaternions of unit norm within ``QUAT_NORM_TOL`` (then renormalized), else an error;
* joint angles no more than ``JOINT_LIMIT_TOL_RAD`` outside the model's limits (values
  within that tolerance are kept as they are; ``info`` reports them).

Errors are ``MotionError`` and name the clip (its ``source``), the field and the value.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import MotionError, MotionFormatError

#: Largest accepted deviation of a root quaternion's norm from 1 (then renormalized).
QUAT_NORM_TOL = 1e-2
#: Largest accepted excursion of a joint angle beyond its limit (rad).
JOINT_LIMIT_TOL_RAD = 0.2
#: Accepted frame rates (Hz): motion capture runs at 24-1000 Hz; a rate outside this range
#: is a unit mistake (or a corrupt file), not a motion.
MIN_FPS_HZ = 1.0
MAX_FPS_HZ = 10_000.0
#: Longest accepted clip (s): one hour.
MAX_DURATION_S = 3600.0
#: Largest accepted horizontal pelvis distance from the world origin (m).
MAX_ROOT_HORIZONTAL_M = 10_000.0
#: Largest accepted pelvis height above or below the world origin (m).
MAX_ROOT_HEIGHT_M = 10.0
#: The project's control rate (Hz): clips are resampled to it for the envs.
CONTROL_FPS = 50.0

#: Format tag stored in the internal npz files.
NPZ_FORMAT = "mjx_async.motion_clip/1"


def _joint_range() -> np.ndarray:
    from mjx_async.robot import load_g1

    return load_g1().joint_range_rad


@dataclasses.dataclass(frozen=True, eq=False)
class MotionClip:
    """One reference motion of the G1.

    Attributes:
      name: short identifier (unique inside a motion set).
      fps: frame rate (Hz), > 0.
      root_pos_w: [T, 3] pelvis position in the world frame (m).
      root_quat_w: [T, 4] pelvis orientation in the world frame, w, x, y, z (unit).
      joint_pos: [T, 29] joint angles (rad), ``robot.JOINT_NAMES`` order.
      source: where the clip came from (a file path, or ``procedural:<kind>``).
      metadata: plain string metadata (generator parameters, licence, ...).
    """

    name: str
    fps: float
    root_pos_w: np.ndarray
    root_quat_w: np.ndarray
    joint_pos: np.ndarray
    source: str = ""
    metadata: dict[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        where = self.source or self.name
        fps = check_fps_range(_as_float(self.fps, where, "fps"), where)
        object.__setattr__(self, "fps", fps)
        from mjx_async.robot import JOINT_NAMES

        arrays = {}
        for field, width in (
            ("root_pos_w", 3),
            ("root_quat_w", 4),
            ("joint_pos", len(JOINT_NAMES)),
        ):
            arrays[field] = _as_matrix(getattr(self, field), where, field, width)
        lengths = {f: a.shape[0] for f, a in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise MotionError(f"{where}: fields have different frame counts {lengths}")
        n = lengths["root_pos_w"]
        if n < 2:
            raise MotionError(f"{where}: a clip needs at least 2 frames, got {n}")
        if (n - 1) / fps > MAX_DURATION_S:
            raise MotionError(
                f"{where}: {n} frames at {fps:g} Hz last {(n - 1) / fps:.6g} s, more than "
                f"the {MAX_DURATION_S:g} s a clip may last (a wrong fps?)"
            )
        _check_root_range(arrays["root_pos_w"], where)
        norms = np.linalg.norm(arrays["root_quat_w"], axis=1)
        bad = np.nonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)[0]
        if bad.size:
            raise MotionError(
                f"{where}: root_quat_w is not a unit quaternion at frame {int(bad[0])} "
                f"(norm {norms[bad[0]]:.6f}; {bad.size} frames off by more than {QUAT_NORM_TOL})"
            )
        quat = arrays["root_quat_w"] / norms[:, None]
        # q and -q are one rotation: pick signs so consecutive frames lie in one hemisphere
        # (first frame w >= 0), which keeps slerp and finite differences continuous.
        dots = np.sum(quat[1:] * quat[:-1], axis=1)
        signs = np.cumprod(
            np.concatenate([[1.0 if quat[0, 0] >= 0 else -1.0], np.where(dots < 0, -1.0, 1.0)])
        )
        quat = quat * signs[:, None]
        arrays["root_quat_w"] = quat
        rng = _joint_range()
        q = arrays["joint_pos"]
        excess = np.maximum(rng[:, 0] - q, q - rng[:, 1])
        worst = np.unravel_index(np.argmax(excess), excess.shape)
        if excess[worst] > JOINT_LIMIT_TOL_RAD:
            frame, j = int(worst[0]), int(worst[1])
            raise MotionError(
                f"{where}: joint_pos[{frame}, {j}] ({JOINT_NAMES[j]}) = {q[worst]:.4f} rad is "
                f"{excess[worst]:.4f} rad outside its limits [{rng[j, 0]:.4f}, {rng[j, 1]:.4f}]"
            )
        for field, a in arrays.items():
            a.setflags(write=False)
            object.__setattr__(self, field, a)
        if not isinstance(self.name, str) or not self.name:
            raise MotionError(f"{where}: name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "metadata", {str(k): str(v) for k, v in self.metadata.items()})

    @property
    def num_frames(self) -> int:
        return int(self.root_pos_w.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    @property
    def qpos(self) -> np.ndarray:
        """[T, 36] MuJoCo qpos (root xyz, root quat wxyz, 29 joints)."""
        return np.concatenate([self.root_pos_w, self.root_quat_w, self.joint_pos], axis=1)

    def replace(self, **changes: Any) -> MotionClip:
        return dataclasses.replace(self, **changes)


def check_fps_range(fps: float, where: str) -> float:
    """``fps`` if it is finite and in ``[MIN_FPS_HZ, MAX_FPS_HZ]``, else ``MotionError``."""
    if not np.isfinite(fps) or not MIN_FPS_HZ <= fps <= MAX_FPS_HZ:
        raise MotionError(
            f"{where}: fps must be a positive frame rate in [{MIN_FPS_HZ:g}, {MAX_FPS_HZ:g}] Hz, "
            f"got {fps!r}"
        )
    return fps


def check_real_dtype(
    value: Any,
    where: str,
    field: str,
    error: type[MotionError] = MotionError,
    *,
    floating: bool = False,
) -> np.ndarray:
    """``value`` as an array if it holds real numbers (floating point, or also integer
    unless ``floating``: a scalar such as ``fps = 30`` may be an int, a pose or joint
    array may not), else ``error`` naming the field and its dtype (bool, complex, string,
    object, ...)."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise error(f"{where}: {field} is not a numeric array ({exc})") from exc
    if a.dtype.kind not in ("f" if floating else "fiu"):
        raise error(f"{where}: {field} must hold real floating-point numbers, got dtype {a.dtype}")
    return a


def _check_root_range(root_pos_w: np.ndarray, where: str) -> None:
    limits = np.array([MAX_ROOT_HORIZONTAL_M, MAX_ROOT_HORIZONTAL_M, MAX_ROOT_HEIGHT_M])
    out = np.abs(root_pos_w) > limits
    if np.any(out):
        frame, col = (int(i) for i in np.argwhere(out)[0])
        raise MotionError(
            f"{where}: root_pos_w[{frame}, {col}] = {root_pos_w[frame, col]:.6g} m is outside "
            f"the physical range +-{limits[col]:g} m ({'xyz'[col]}; "
            f"{int(np.count_nonzero(np.any(out, axis=1)))} frames out of range; a unit "
            "mistake such as mm for m?)"
        )


def _as_float(value: Any, where: str, field: str) -> float:
    a = check_real_dtype(value, where, field)
    try:
        return float(a.item())
    except (TypeError, ValueError) as exc:
        raise MotionError(f"{where}: {field} must be a number, got {value!r}") from exc


def _as_matrix(value: Any, where: str, field: str, width: int) -> np.ndarray:
    try:
        a = np.array(check_real_dtype(value, where, field, floating=True), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionError(f"{where}: {field} is not numeric ({exc})") from exc
    if a.ndim != 2 or a.shape[1] != width:
        raise MotionError(f"{where}: {field} must have shape [T, {width}], got {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        frame, col = np.argwhere(~np.isfinite(a))[0]
        raise MotionError(f"{where}: {field}[{frame}, {col}] is {a[frame, col]} (NaN or Inf)")
    return a


def save_clip(clip: MotionClip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` to the internal npz format, atomically (temp file + rename)."""
    from mjx_async.fileio import atomic_savez

    arrays = {
        "format": np.array(NPZ_FORMAT),
        "name": np.array(clip.name),
        "fps": np.array(clip.fps),
        "root_pos_w": clip.root_pos_w,
        "root_quat_w": clip.root_quat_w,
        "joint_pos": clip.joint_pos,
        "source": np.array(clip.source),
        "metadata": np.array(json.dumps(clip.metadata, sort_keys=True)),
    }
    return atomic_savez(path, arrays)


def load_clip(path: str | os.PathLike[str]) -> MotionClip:
    """Read a clip written by ``save_clip`` (validated again on load)."""
    from mjx_async.readers import read_npz

    path = Path(path)
    data = read_npz(path, error=MotionFormatError, what="motion clip")
    if str(data.get("format", "")) != NPZ_FORMAT:
        raise MotionFormatError(f"{path}: not an mjx_async motion clip (format {NPZ_FORMAT!r})")
    missing = [
        k for k in ("name", "fps", "root_pos_w", "root_quat_w", "joint_pos") if k not in data
    ]
    if missing:
        raise MotionFormatError(f"{path}: missing fields {missing}")
    try:
        metadata = json.loads(str(data.get("metadata", "{}")))
    except json.JSONDecodeError as exc:
        raise MotionFormatError(f"{path}: metadata is not valid JSON ({exc})") from exc
    return MotionClip(
        name=str(data["name"]),
        fps=data["fps"],
        root_pos_w=data["root_pos_w"],
        root_quat_w=data["root_quat_w"],
        joint_pos=data["joint_pos"],
        source=str(data.get("source", path)) or str(path),
        metadata=metadata,
    )
