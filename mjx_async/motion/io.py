"""Motion file loaders and writers: every format in, one validated ``MotionClip`` out.

Formats (the ``fmt`` names used by ``load_motion`` and the CLI's ``--format``):

============  ==========================================================================
``csv``       LAFAN1-style G1 CSV: no header, 36 columns per row: root x, y, z (m), root
              quaternion x, y, z, w, then the 29 joint angles (rad) in
              ``robot.JOINT_NAMES`` order. The file stores no rate: ``fps`` is required.
``npz``       this project's internal clip file (``motion.clip.save_clip``), told apart
              from mjlab files by its ``format`` key.
``mjlab``     the mjlab / BeyondMimic motion npz: ``fps`` ([1] or scalar), ``joint_pos``
              [T, 29], ``joint_vel`` [T, 29], ``body_pos_w`` [T, B, 3], ``body_quat_w``
              [T, B, 4] (w, x, y, z), ``body_lin_vel_w`` / ``body_ang_vel_w`` [T, B, 3],
              bodies in model order without the world (body 0 is the pelvis). An optional
              ``body_names`` [B] array is checked against the model when present (and
              written by ``save_mjlab_npz``; mjlab itself ignores extra keys).
``pkl``       GMR / TWIST pickle of a dict: ``fps``, ``root_pos`` [T, 3], ``root_rot``
              [T, 4] (x, y, z, w), ``dof_pos`` [T, 29], optional ``local_body_pos``
              [T, L, 3] and ``link_body_list`` [L]. Read by a restricted unpickler.
              ``dof_pos`` [T, 23] of the 23-DoF G1 is imported with ``dof=23`` or when the
              pickle's ``joint_names`` / ``dof_names`` list says so (``motion.dof23``).
``holosoma``  holosoma's converted MuJoCo npz: ``joint_pos`` is the full qpos [T, 36],
              bodies are those of holosoma's model, world first, mapped by name
              (``motion.holosoma``). Told apart from mjlab files by ``joint_pos``'s width.
============  ==========================================================================

Every loader rejects bad input with ``MotionFormatError`` (cannot be parsed) or
``MotionError`` (parsed, but not a valid motion: rate, frame count, quaternion norm, joint
limits; see ``motion.clip``), naming the file and what is wrong. Nothing is written until
everything has been validated: ``import_motions`` loads every source first and only then
writes the internal npz files, each atomically.

Pickles can run arbitrary code when loaded. ``load_gmr_pickle`` never calls
``pickle.load``: ``motion.pickle_reader`` interprets the opcodes itself and builds only
dicts, lists, tuples, strings, numbers and numpy arrays, checking every declared array size
against the bytes the file holds and capping nesting depth, element count and bytes before
anything is allocated; any other global (``os.system``, ``builtins.eval``, ...) raises
``MotionFormatError`` naming it, and nothing named in the file is ever called.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import MotionError, MotionFormatError, OutputError
from mjx_async.fileio import atomic_savez
from mjx_async.motion.clip import (
    NPZ_FORMAT,
    MotionClip,
    check_fps_range,
    check_real_dtype,
    load_clip,
    save_clip,
)

#: Format names accepted by ``load_motion`` / ``import_motions``.
MOTION_FORMATS: tuple[str, ...] = ("csv", "npz", "mjlab", "pkl", "holosoma")
#: File extensions of each format (npz is shared by the internal and the mjlab format).
FORMAT_SUFFIXES: dict[str, str] = {".csv": "csv", ".npz": "npz", ".pkl": "pkl", ".pickle": "pkl"}

#: Number of CSV columns: root xyz, root quaternion xyzw, 29 joints.
CSV_NUM_COLUMNS = 36

#: Keys every mjlab motion file has to carry.
MJLAB_REQUIRED_KEYS: tuple[str, ...] = ("fps", "joint_pos", "body_pos_w", "body_quat_w")
#: Velocity keys of the mjlab layout (checked when present, written by ``save_mjlab_npz``).
MJLAB_VELOCITY_KEYS: tuple[str, ...] = (
    "joint_vel",
    "body_lin_vel_w",
    "body_ang_vel_w",
)

#: Keys every GMR / TWIST pickle has to carry.
GMR_REQUIRED_KEYS: tuple[str, ...] = ("fps", "root_pos", "root_rot", "dof_pos")

#: Relative tolerance when a given ``fps`` is compared with the rate a file stores.
_FPS_RTOL = 1e-6


# --------------------------------------------------------------------------- helpers


def quat_xyzw_to_wxyz(quat_xyzw: np.ndarray) -> np.ndarray:
    """Reorder ``[..., 4]`` quaternions from x, y, z, w (CSV, pickles) to w, x, y, z."""
    q = np.asarray(quat_xyzw)
    return q[..., [3, 0, 1, 2]]


def quat_wxyz_to_xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """Reorder ``[..., 4]`` quaternions from w, x, y, z to x, y, z, w."""
    q = np.asarray(quat_wxyz)
    return q[..., [1, 2, 3, 0]]


def _csv_column_names() -> tuple[str, ...]:
    from mjx_async.robot import JOINT_NAMES

    return ("root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", *JOINT_NAMES)


def _require_file(path: Path) -> None:
    if not path.is_file():
        raise MotionFormatError(f"{path}: no such motion file")


def _check_fps(fps: Any, where: str) -> float:
    """A positive finite frame rate, else ``MotionError`` naming ``where``."""
    if fps is None:
        raise MotionError(f"{where}: fps is required (this format stores no frame rate)")
    try:
        value = float(check_real_dtype(fps, where, "fps").item())
    except (TypeError, ValueError) as exc:
        raise MotionError(f"{where}: fps must be a number, got {fps!r}") from exc
    return check_fps_range(value, where)


def _numeric(value: Any, where: str, field: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (None: any size), else MotionFormatError
    (also for arrays of bool, complex, strings or objects)."""
    try:
        a = np.array(
            check_real_dtype(value, where, field, MotionFormatError, floating=True),
            dtype=np.float64,
        )
    except (TypeError, ValueError) as exc:
        raise MotionFormatError(f"{where}: {field} is not a numeric array ({exc})") from exc
    dims = [
        "T" if i == 0 and s is None else "*" if s is None else str(s) for i, s in enumerate(shape)
    ]
    spec = "[" + ", ".join(dims) + "]"
    if a.ndim != len(shape) or any(s is not None and a.shape[i] != s for i, s in enumerate(shape)):
        raise MotionFormatError(f"{where}: {field} must have shape {spec}, got {list(a.shape)}")
    return a


def _file_fps(value: Any, where: str) -> float:
    a = np.asarray(value)
    if a.size != 1:
        raise MotionFormatError(f"{where}: fps must be a single number, got shape {list(a.shape)}")
    return _check_fps(a.reshape(()), where)


# --------------------------------------------------------------------------- CSV


def load_g1_csv(path: str | os.PathLike[str], fps: float) -> MotionClip:
    """Load a LAFAN1-style G1 CSV (no header, 36 columns, root quaternion x, y, z, w).

    Args:
      path: the CSV file; blank lines at the end are ignored.
      fps: the file's frame rate (Hz); required, the format stores none.
    Returns:
      the validated clip, named after the file stem, root quaternion converted to w, x, y, z.
    Raises:
      MotionFormatError: a row without 36 columns, a cell that is not a number, NaN / Inf.
      MotionError: fps not positive, fewer than 2 frames, non-unit quaternion, joints far
        outside their limits.
    """
    path = Path(path)
    fps = _check_fps(fps, str(path))
    _require_file(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MotionFormatError(f"{path}: cannot read the CSV file ({exc})") from exc
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if len(lines) < 2:
        raise MotionError(f"{path}: a clip needs at least 2 frames (rows), got {len(lines)}")
    names = _csv_column_names()
    data = np.empty((len(lines), CSV_NUM_COLUMNS), dtype=np.float64)
    for r, line in enumerate(lines):
        cells = line.split(",")
        if len(cells) != CSV_NUM_COLUMNS:
            raise MotionFormatError(
                f"{path}: row {r + 1} has {len(cells)} columns, expected {CSV_NUM_COLUMNS} "
                "(root x y z, root quaternion x y z w, 29 joint angles)"
            )
        try:
            data[r] = [float(c) for c in cells]
        except ValueError:
            for c, cell in enumerate(cells):
                try:
                    float(cell)
                except ValueError:
                    raise MotionFormatError(
                        f"{path}: row {r + 1}, column {c + 1} ({names[c]}) is not a number: "
                        f"{cell.strip()!r}"
                    ) from None
    bad = np.argwhere(~np.isfinite(data))
    if bad.size:
        r, c = (int(i) for i in bad[0])
        raise MotionFormatError(
            f"{path}: row {r + 1}, column {c + 1} ({names[c]}) is {data[r, c]} "
            f"({len(bad)} non-finite cells in all)"
        )
    return MotionClip(
        name=path.stem,
        fps=fps,
        root_pos_w=data[:, 0:3],
        root_quat_w=quat_xyzw_to_wxyz(data[:, 3:7]),
        joint_pos=data[:, 7:],
        source=str(path),
        metadata={"format": "csv"},
    )


# --------------------------------------------------------------------------- mjlab npz


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    from mjx_async.readers import read_npz

    _require_file(path)
    return read_npz(path, error=MotionFormatError, what="motion file")


def _model_body_names() -> tuple[str, ...]:
    from mjx_async.robot import load_g1

    return load_g1().body_names


def _check_body_names(path: Path, file_names: list[str], model_names: tuple[str, ...]) -> None:
    for i, (got, want) in enumerate(zip(file_names, model_names, strict=False)):
        if got != want:
            raise MotionFormatError(
                f"{path}: body_names[{i}] is '{got}' but the model's body {i} is '{want}' "
                "(bodies must follow the model's order, world excluded)"
            )
    if len(file_names) != len(model_names):
        i = min(len(file_names), len(model_names))
        extra = file_names[i] if len(file_names) > i else model_names[i]
        side = "file" if len(file_names) > i else "model"
        raise MotionFormatError(
            f"{path}: the file names {len(file_names)} bodies, the model has "
            f"{len(model_names)}; first difference at index {i} ('{extra}' only in the {side})"
        )


def load_mjlab_npz(path: str | os.PathLike[str]) -> MotionClip:
    """Load an mjlab / BeyondMimic motion npz (see the module docstring for the layout).

    The root pose is body 0 of ``body_pos_w`` / ``body_quat_w`` (the pelvis). Bodies are
    checked against the G1 model: by name and order when the file has ``body_names``, else
    by count.
    """
    path = Path(path)
    data = _read_npz(path)
    where = str(path)
    missing = [k for k in MJLAB_REQUIRED_KEYS if k not in data]
    if missing:
        raise MotionFormatError(
            f"{path}: not an mjlab motion file: missing keys {missing} (found {sorted(data)})"
        )
    fps = _file_fps(data["fps"], where)
    from mjx_async.motion.holosoma import qpos_width
    from mjx_async.robot import JOINT_NAMES

    if np.ndim(data["joint_pos"]) == 2 and np.shape(data["joint_pos"])[1] == qpos_width():
        raise MotionFormatError(
            f"{path}: joint_pos has shape {list(np.shape(data['joint_pos']))}, the full MuJoCo "
            "qpos of holosoma's layout, not mjlab's [T, 29]: read it with --format holosoma "
            "(fmt='holosoma')"
        )
    joint_pos = _numeric(data["joint_pos"], where, "joint_pos", (None, len(JOINT_NAMES)))
    num_frames = joint_pos.shape[0]
    model_names = _model_body_names()
    body_pos = _numeric(data["body_pos_w"], where, "body_pos_w", (num_frames, None, 3))
    num_bodies = body_pos.shape[1]
    body_quat = _numeric(data["body_quat_w"], where, "body_quat_w", (num_frames, num_bodies, 4))
    if "body_names" in data:
        names = data["body_names"]
        if names.dtype.kind not in "US" or names.ndim != 1:
            raise MotionFormatError(f"{path}: body_names must be a 1-D array of strings")
        file_names = [str(n) for n in names]
        if len(file_names) != num_bodies:
            raise MotionFormatError(
                f"{path}: body_names has {len(file_names)} entries but body_pos_w has "
                f"{num_bodies} bodies"
            )
        _check_body_names(path, file_names, model_names)
    elif num_bodies != len(model_names):
        raise MotionFormatError(
            f"{path}: body_pos_w has {num_bodies} bodies, the G1 model has {len(model_names)} "
            f"(world excluded, first '{model_names[0]}')"
        )
    for key, width in (("joint_vel", len(JOINT_NAMES)),):
        if key in data:
            _numeric(data[key], where, key, (num_frames, width))
    for key in ("body_lin_vel_w", "body_ang_vel_w"):
        if key in data:
            _numeric(data[key], where, key, (num_frames, num_bodies, 3))
    return MotionClip(
        name=path.stem,
        fps=fps,
        root_pos_w=body_pos[:, 0],
        root_quat_w=body_quat[:, 0],
        joint_pos=joint_pos,
        source=str(path),
        metadata={"format": "mjlab"},
    )


def save_mjlab_npz(clip: MotionClip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` in the mjlab motion layout (float32, FK poses, FD velocities).

    Keys: ``fps`` [1], ``joint_pos`` / ``joint_vel`` [T, 29], ``body_pos_w`` [T, B, 3],
    ``body_quat_w`` [T, B, 4] (w, x, y, z), ``body_lin_vel_w`` / ``body_ang_vel_w``
    [T, B, 3], plus ``body_names`` [B]. Written atomically (temp file + rename).
    """
    from mjx_async.motion.kinematics import clip_kinematics, g1_kinematic_tree

    kin = clip_kinematics(clip)
    f32 = np.float32
    arrays = {
        "fps": np.array([clip.fps], dtype=f32),
        "joint_pos": clip.joint_pos.astype(f32),
        "joint_vel": kin.joint_vel.astype(f32),
        "body_pos_w": kin.body_pos_w.astype(f32),
        "body_quat_w": kin.body_quat_w.astype(f32),
        "body_lin_vel_w": kin.body_linvel_w.astype(f32),
        "body_ang_vel_w": kin.body_angvel_w.astype(f32),
        "body_names": np.array(g1_kinematic_tree().body_names),
    }
    return atomic_savez(Path(path), arrays)


# --------------------------------------------------------------------------- GMR pickle


def safe_unpickle(data: bytes, where: str) -> Any:
    """The value of a motion pickle, read by the bounded reader of ``motion.pickle_reader``
    (never ``pickle.load``); every refusal or corruption is a ``MotionFormatError``."""
    from mjx_async.motion.pickle_reader import read_motion_pickle

    return read_motion_pickle(data, where)


def load_gmr_pickle(path: str | os.PathLike[str], dof: int | None = None) -> MotionClip:
    """Load a GMR / TWIST motion pickle through the restricted unpickler.

    Required keys: ``fps``, ``root_pos`` [T, 3], ``root_rot`` [T, 4] (x, y, z, w: converted
    to w, x, y, z), ``dof_pos`` [T, 29]. Optional ``local_body_pos`` [T, L, 3] and
    ``link_body_list`` [L] are checked for consistency and otherwise unused. An optional
    joint list (``joint_names`` or ``dof_names``) maps the ``dof_pos`` columns by name.

    ``dof=23`` (or a joint list naming the 23 joints of the 23-DoF G1) reads ``dof_pos``
    [T, 23] into the 29 joints, the missing six held at the default pose
    (``motion.dof23``); without either, a 23-column ``dof_pos`` is refused.
    """
    path = Path(path)
    _require_file(path)
    where = str(path)
    from mjx_async.motion.pickle_reader import MAX_PICKLE_FILE_BYTES

    try:
        size = path.stat().st_size
        if size > MAX_PICKLE_FILE_BYTES:
            raise MotionFormatError(
                f"{path}: a {size}-byte pickle is larger than the {MAX_PICKLE_FILE_BYTES}-byte "
                "cap of motion pickles"
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise MotionFormatError(f"{path}: cannot read the pickle ({exc})") from exc
    data = safe_unpickle(raw, where)
    if not isinstance(data, dict):
        raise MotionFormatError(f"{path}: the pickle holds a {type(data).__name__}, not a dict")
    missing = [k for k in GMR_REQUIRED_KEYS if k not in data]
    if missing:
        raise MotionFormatError(
            f"{path}: not a GMR motion pickle: missing keys {missing} "
            f"(found {sorted(map(str, data))})"
        )
    from mjx_async.motion.dof23 import joint_pos_29, pickle_joint_list

    fps = _file_fps(data["fps"], where)
    joint_list, list_key = pickle_joint_list(data)
    dof_pos, dof_metadata = joint_pos_29(
        _numeric(data["dof_pos"], where, "dof_pos", (None, None)),
        where,
        "dof_pos",
        joint_names=joint_list,
        names_field=list_key,
        dof=dof,
    )
    num_frames = dof_pos.shape[0]
    root_pos = _numeric(data["root_pos"], where, "root_pos", (num_frames, 3))
    root_rot = _numeric(data["root_rot"], where, "root_rot", (num_frames, 4))
    metadata = {"format": "pkl", **dof_metadata}
    links = data.get("link_body_list")
    if links is not None:
        if not isinstance(links, list | tuple) or not all(isinstance(n, str) for n in links):
            raise MotionFormatError(f"{path}: link_body_list must be a list of strings")
        metadata["num_links"] = str(len(links))
    if data.get("local_body_pos") is not None:
        width = len(links) if links is not None else None
        _numeric(data["local_body_pos"], where, "local_body_pos", (num_frames, width, 3))
    return MotionClip(
        name=path.stem,
        fps=fps,
        root_pos_w=root_pos,
        root_quat_w=quat_xyzw_to_wxyz(root_rot),
        joint_pos=dof_pos,
        source=str(path),
        metadata=metadata,
    )


# --------------------------------------------------------------------------- dispatch


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format name of ``path`` from its extension (npz files: from their keys)."""
    path = Path(path)
    fmt = FORMAT_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise MotionFormatError(
            f"{path}: unknown motion file extension '{path.suffix}' (expected one of "
            f"{sorted(FORMAT_SUFFIXES)}; or pass fmt= one of {list(MOTION_FORMATS)})"
        )
    if fmt != "npz":
        return fmt
    from mjx_async.readers import npz_keys

    _require_file(path)
    keys = set(npz_keys(path, error=MotionFormatError, what="motion file"))
    joint_pos_shape = None
    if "joint_pos" in keys and "format" not in keys:
        from mjx_async.readers import read_npz

        arrays = read_npz(path, error=MotionFormatError, what="motion file", keys=["joint_pos"])
        joint_pos_shape = arrays["joint_pos"].shape
    if "format" in keys:
        return "npz"
    from mjx_async.motion.holosoma import looks_like_holosoma

    if looks_like_holosoma(keys, joint_pos_shape):
        return "holosoma"
    if set(MJLAB_REQUIRED_KEYS) <= keys:
        return "mjlab"
    raise MotionFormatError(
        f"{path}: an npz file that is neither an internal clip (key 'format' = {NPZ_FORMAT!r}) "
        f"nor an mjlab or holosoma motion (keys {list(MJLAB_REQUIRED_KEYS)}); found keys "
        f"{sorted(keys)}"
    )


def load_motion(
    path: str | os.PathLike[str],
    fmt: str | None = None,
    fps: float | None = None,
    *,
    default_fps: float | None = None,
    dof: int | None = None,
) -> MotionClip:
    """Load one motion file of any supported format.

    Args:
      path: the file.
      fmt: one of ``MOTION_FORMATS``; default from the extension (``detect_format``).
      fps: the frame rate; required for CSV. For formats that store their rate, a given
        ``fps`` must agree with it (else ``MotionError``).
      default_fps: the frame rate of a file that stores none (CSV), used when ``fps`` is
        None; a file that stores its own rate keeps it (this is what the CLI's ``--fps``
        passes, so one value serves a mix of CSV and pickle / npz files).
      dof: 23: the file is a 23-DoF G1 clip (GMR / TWIST pickles only; ``motion.dof23``);
        29: it is a 29-DoF one; None: the file's joint list decides, else 29.
    """
    from mjx_async.motion.dof23 import check_dof

    path = Path(path)
    dof = check_dof(dof, str(path))
    fmt = detect_format(path) if fmt is None else fmt
    if fmt not in MOTION_FORMATS:
        raise MotionFormatError(
            f"{path}: unknown motion format {fmt!r} (expected one of {list(MOTION_FORMATS)})"
        )
    if dof == 23 and fmt != "pkl":
        raise MotionFormatError(
            f"{path}: dof=23 (--dof 23) applies to GMR / TWIST pickles only, this file is "
            f"read as {fmt!r}; drop --dof 23"
        )
    if fmt == "csv":
        fps = default_fps if fps is None else fps
        if fps is None:
            raise MotionError(f"{path}: CSV motions store no frame rate: pass fps (--fps)")
        return load_g1_csv(path, fps)
    if fmt == "npz":
        _require_file(path)
        clip = load_clip(path)
    elif fmt == "mjlab":
        clip = load_mjlab_npz(path)
    elif fmt == "holosoma":
        from mjx_async.motion.holosoma import load_holosoma_npz

        clip = load_holosoma_npz(path)
    else:
        clip = load_gmr_pickle(path, dof=dof)
    if fps is not None:
        given = _check_fps(fps, str(path))
        if abs(given - clip.fps) > _FPS_RTOL * max(given, clip.fps):
            raise MotionError(
                f"{path}: the file's frame rate is {clip.fps:g} Hz but fps={given:g} was given"
            )
    return clip


def _expand_sources(
    sources: Iterable[str | os.PathLike[str]] | str | os.PathLike[str],
) -> list[Path]:
    if isinstance(sources, str | os.PathLike):
        sources = [sources]
    files: list[Path] = []
    for src in sources:
        src = Path(src)
        if src.is_dir():
            found = sorted(
                p for p in src.iterdir() if p.is_file() and p.suffix.lower() in FORMAT_SUFFIXES
            )
            if not found:
                raise MotionFormatError(
                    f"{src}: no motion files ({sorted(FORMAT_SUFFIXES)}) in this folder"
                )
            files.extend(found)
        else:
            _require_file(src)
            files.append(src)
    if not files:
        raise MotionError("no motion sources given")
    return files


def clip_file_name(name: str) -> str:
    """The internal file name of a clip: its name with unsafe characters replaced, + .npz."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) + ".npz"


def import_motions(
    sources: Iterable[str | os.PathLike[str]] | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    fmt: str | None = None,
    fps: float | None = None,
    max_joint_speed_radps: float | None = None,
    trim_start_glitches: bool = False,
    overwrite: bool = False,
    on_replace: Callable[[Path], None] | None = None,
    *,
    default_fps: float | None = None,
    dof: int | None = None,
    segment_seconds: float | None = None,
    on_too_short: Callable[[MotionClip], None] | None = None,
) -> list[Path]:
    """Convert motion files to internal npz clips in ``out_dir``; all or nothing.

    ``out_dir`` is checked first (writable, ``OutputError`` naming it). Every source (a
    file, or a folder whose motion files are taken in name order) is loaded and validated
    before the first file is written; clip names must be unique. The outputs are written
    into a staging folder inside ``out_dir`` and renamed into place only when all of them
    are written (``staged_write``): if anything fails, ``out_dir`` is left as it was, the
    clips it already held included. A clip of the same name already in ``out_dir`` is an
    ``OutputError`` naming it unless ``overwrite``; a source is never its own output.

    Args:
      sources: motion files and/or folders.
      out_dir: destination folder (created if needed).
      fmt: format of every source (default: per file, ``detect_format``).
      fps: frame rate for CSV sources (see ``load_motion``).
      default_fps: frame rate of the sources that store none (``load_motion``).
      dof: 23 for 23-DoF G1 pickles, 29, or None (``load_motion``).
      max_joint_speed_radps: if given, limit every joint's frame-to-frame speed to this
        (``motion.repair.repair_clip``: retargeting jumps become ramps; recorded in the
        clip metadata); ``None``: the joints are written as loaded.
      trim_start_glitches: drop each clip's leading frames that jump to the next one
        (``motion.repair.trim_start_glitches``, before the joint-speed limit; recorded in
        the clip metadata). A clip whose start never settles is an error.
      overwrite: replace clips of the same names in ``out_dir`` (else refused).
      on_replace: called with each existing clip that was replaced, once all are written.
      segment_seconds: if given, write each clip (after the repairs above) as its
        consecutive segments of this length instead (``motion.segment.segment_clip``:
        ``NAME__s0``, ``NAME__s1``, ...; a shorter tail is dropped). A clip shorter than
        one segment gives none; none at all is a ``MotionError``.
      on_too_short: called with each clip that gave no segment, before anything is written.
    Returns:
      the written paths, in source order.
    """
    from mjx_async.motion.repair import check_max_joint_speed, repair_clip
    from mjx_async.motion.repair import trim_start_glitches as trim_start
    from mjx_async.outputs import check_output_dir
    from mjx_async.staged_write import existing_targets, write_files_all_or_nothing

    if max_joint_speed_radps is not None:
        check_max_joint_speed(max_joint_speed_radps)
    out = check_output_dir(out_dir, "--out")
    files = _expand_sources(sources)
    clips = [load_motion(f, fmt=fmt, fps=fps, default_fps=default_fps, dof=dof) for f in files]
    if trim_start_glitches:
        clips = [trim_start(c) for c in clips]
    if max_joint_speed_radps is not None:
        clips = [repair_clip(c, max_joint_speed_radps) for c in clips]
    if segment_seconds is not None:
        files, clips = _segments_of(files, clips, segment_seconds, on_too_short)
    targets: dict[str, Path] = {}
    for f, clip in zip(files, clips, strict=True):
        fname = clip_file_name(clip.name)
        if fname in targets:
            raise MotionError(
                f"{f}: clip name '{clip.name}' is also the name of {targets[fname]} "
                f"(both would be written to {out / fname})"
            )
        targets[fname] = f
    for target in existing_targets(out, list(targets)) if out.is_dir() else []:
        src = targets[target.name]
        if os.path.samefile(src, target):
            raise OutputError(
                f"{src}: importing it into {out} would replace the source itself; choose "
                "another --out"
            )
    writers = {
        clip_file_name(clip.name): (lambda path, clip=clip: save_clip(clip, path)) for clip in clips
    }
    result = write_files_all_or_nothing(out, writers, overwrite=overwrite)
    for path in result.replaced:
        if on_replace is not None:
            on_replace(path)
    return list(result.written)


def _segments_of(
    files: list[Path],
    clips: list[MotionClip],
    seconds: float,
    on_too_short: Callable[[MotionClip], None] | None,
) -> tuple[list[Path], list[MotionClip]]:
    """The segments of ``clips`` (``motion.segment.segment_clip``), each with its source."""
    from mjx_async.motion.segment import check_segment_seconds, segment_clip

    seconds = check_segment_seconds(seconds)
    seg_files: list[Path] = []
    segs: list[MotionClip] = []
    for f, clip in zip(files, clips, strict=True):
        parts = segment_clip(clip, seconds)
        if not parts and on_too_short is not None:
            on_too_short(clip)
        seg_files += [f] * len(parts)
        segs += parts
    if not segs:
        raise MotionError(
            f"no clip of {', '.join(str(f) for f in files)} lasts one segment of {seconds:g} s "
            "(nothing written)"
        )
    return seg_files, segs


def load_motion_dir(directory: str | os.PathLike[str]) -> list[MotionClip]:
    """All internal clips (``*.npz``) of a folder, in file-name order; names must be unique."""
    directory = Path(directory)
    if not directory.is_dir():
        raise MotionError(f"{directory}: no such motion folder")
    files = sorted(directory.glob("*.npz"))
    if not files:
        raise MotionError(f"{directory}: no .npz motion clips in this folder")
    clips = [load_clip(f) for f in files]
    seen: dict[str, Path] = {}
    for f, clip in zip(files, clips, strict=True):
        if clip.name in seen:
            raise MotionError(f"{f}: clip name '{clip.name}' is also used by {seen[clip.name]}")
        seen[clip.name] = f
    return clips
