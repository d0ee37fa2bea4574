"""Offline guidance batches: every plan of every clip, completed, one npz file per clip.

``complete_clips`` takes whole clips, resamples each to the control timeline (50 Hz,
``motion.resample``, the ``MotionBank`` timeline), builds the sparse plan an env would see
at every planning time of a grid (``t_k = k / update_rate_hz``, ``k = 0 .. floor(duration *
update_rate_hz)``), completes it with ``PlanCompleter`` (each plan may warm-start from the
previous one, ``MpcConfig.warm_start``) and writes one guidance file per clip. The plans
of each clip are cut into chunks of consecutive plans (``CHUNK_PLANS``) that run in
parallel on all cores (spawned processes, one ``PlanCompleter`` each), with a progress
bar over plans; since every QP is strictly convex the files do not depend on the chunking
or the number of processes.

The plan at ``t_k`` is the one of a robot exactly on the reference (``planner.
reference_plan``, eq. 2 with ``T_bk_ee(t_k)`` the reference's own keypoints): the
reference keypoints at ``t_{k,i} = t_k + (i - 1) tau`` expressed in the reference pelvis
frame at ``t_k``. Keypoints and root poses between 50 Hz frames are interpolated as
``bank_frame_at_time`` does (lerp + slerp); times past the clip's end read its last frame
(``waypoint_valid`` says which). The initial state is the reference's upper-body joints at
``t_k``, the up direction its gravity (``up_b = R_w_bk^T e_z``), the height target 0.

Resume: a clip whose file exists with the same format, config, update rate, horizon and
spacing is skipped (a file written with an older key name, ``guidance_file.RENAMED_KEYS``,
counts as the same); each file is written atomically (``<name>.npz.tmp`` then rename), so
an interrupted run leaves only whole files (its stale ``*.tmp`` files are removed). A file
written with different settings is an error unless ``overwrite=True``; one this command
wrote that cannot be read any more is recomputed. Only files this command wrote are ever
replaced (``guidance_dir``): an output folder holding other npz files (motion clips, ...)
is refused before any work, and so is an unwritable one. Non-finite guidance is never
written.

The guidance file layout (format tag, every key with its shape and frame) is defined in
``mjx_async.guidance_file``, with the one reader (``read_guidance_file``) that
``load_guidance`` and the env's loader share.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import functools
import multiprocessing
import os
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mjx_async import geometry_np as se3np
from mjx_async import guidance_file
from mjx_async.fileio import atomic_savez
from mjx_async.planner_timing import HORIZON, TAU_S
from mjx_async.robot import KEYPOINT_NAMES, UPPER_BODY_JOINT_NAMES

from .config import GuidanceReadError, MpcConfig, MpcError

#: Format tag of the guidance files (``mjx_async.guidance_file`` defines the format).
FORMAT = guidance_file.FORMAT
#: The clip timeline of the guidance (the control rate).
TIMELINE_FPS = guidance_file.TIMELINE_FPS
#: Plans per worker task (consecutive plans of one clip).
CHUNK_PLANS = 64
#: Keys compared to decide whether an existing file can be kept.
_SETTINGS_KEYS = ("format", "config_json", "update_rate_hz", "horizon", "tau_s")


@dataclasses.dataclass(frozen=True)
class ClipJob:
    """One clip on the 50 Hz timeline, as plain arrays (cheap to send to a worker).

    A job may hold only a slice of its clip (``slice_frames``): frames ``first_frame ..
    first_frame + len - 1`` of a clip of ``total_frames`` frames.

    Attributes:
      name, source: the clip's name and source.
      root_pos_w: [T, 3]; root_quat_w: [T, 4] (w, x, y, z); joint_pos: [T, 29].
      out_path: where the guidance file goes.
      first_frame: clip frame of row 0 (0 for a whole clip).
      total_frames: frames of the whole clip (default: ``T``).
    """

    name: str
    source: str
    root_pos_w: np.ndarray
    root_quat_w: np.ndarray
    joint_pos: np.ndarray
    out_path: Path
    first_frame: int = 0
    total_frames: int | None = None

    @property
    def num_frames(self) -> int:
        """Frames of the whole clip."""
        return int(self.root_pos_w.shape[0]) if self.total_frames is None else self.total_frames

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / TIMELINE_FPS

    def slice_frames(self, lo: int, hi: int) -> ClipJob:
        """The job restricted to clip frames ``lo .. hi`` (inclusive)."""
        a, b = lo - self.first_frame, hi - self.first_frame + 1
        if a < 0 or b > self.root_pos_w.shape[0] or a >= b:
            raise MpcError(f"{self.name}: frames {lo}..{hi} are not in this job")
        return dataclasses.replace(
            self,
            root_pos_w=self.root_pos_w[a:b],
            root_quat_w=self.root_quat_w[a:b],
            joint_pos=self.joint_pos[a:b],
            first_frame=lo,
            total_frames=self.num_frames,
        )


@dataclasses.dataclass(frozen=True)
class BatchSettings:
    """What every plan of a batch shares (defaults: ``mjx_async.planner_timing``'s).

    Attributes:
      config: the MPC.
      update_rate_hz: plans per second of the grid ``t_k = k / update_rate_hz`` (Hz).
      horizon: waypoints per plan ``H``.
      tau_s: waypoint spacing (s), ``1 / waypoint_rate_hz``.
    """

    config: MpcConfig
    update_rate_hz: float
    horizon: int = HORIZON
    tau_s: float = TAU_S

    def __post_init__(self) -> None:
        for field in ("update_rate_hz", "tau_s"):
            value = getattr(self, field)
            if not np.isfinite(value) or value <= 0.0:
                raise MpcError(f"{field}: must be finite and > 0, got {value!r}")
        if not isinstance(self.horizon, int) or self.horizon < 2:
            raise MpcError(f"horizon: must be an integer >= 2, got {self.horizon!r}")


def plan_times_s(duration_s: float, update_rate_hz: float) -> np.ndarray:
    """``[K]`` planning times ``k / update_rate_hz`` for ``k = 0 .. floor(duration * rate)``."""
    num = int(np.floor(duration_s * update_rate_hz + 1e-6)) + 1
    return np.arange(num, dtype=np.float64) / update_rate_hz


def num_plans(job: ClipJob, update_rate_hz: float) -> int:
    return int(plan_times_s(job.duration_s, update_rate_hz).shape[0])


def _frame_index(times_s: np.ndarray, last: int) -> np.ndarray:
    """Continuous 50 Hz frame index of times (clamped to the clip), snapped onto frames."""
    u = np.clip(np.asarray(times_s) * TIMELINE_FPS, 0.0, last)
    nearest = np.rint(u)
    return np.where(np.abs(u - nearest) < 1e-6, nearest, u)


def _frames_needed(job: ClipJob, settings: BatchSettings, start: int, stop: int) -> tuple[int, int]:
    """First and last clip frame read by plans ``start .. stop - 1``."""
    t_k = plan_times_s(job.duration_s, settings.update_rate_hz)[start:stop]
    last = job.num_frames - 1
    lo = int(np.floor(_frame_index(t_k[:1], last)[0]))
    hi_time = t_k[-1] + settings.tau_s * (settings.horizon - 1)
    hi = min(last, int(np.floor(_frame_index(np.array([hi_time]), last)[0])) + 1)
    return lo, hi


# --------------------------------------------------------------------------- one clip


def _clip_fk(job: ClipJob) -> tuple[np.ndarray, np.ndarray]:
    """``[T, 3, 7]`` keypoint poses and ``[T, 7]`` root poses (world) by C MuJoCo FK."""
    import mujoco

    from mjx_async.robot import load_g1

    g1 = load_g1()
    model = g1.model
    data = mujoco.MjData(model)
    rows = job.root_pos_w.shape[0]
    kp = np.empty((rows, len(KEYPOINT_NAMES), 7))
    qpos = np.zeros(model.nq)
    for t in range(rows):
        qpos[:3] = job.root_pos_w[t]
        qpos[3:7] = job.root_quat_w[t]
        qpos[g1.joint_qpos_adr] = job.joint_pos[t]
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        for k, sid in enumerate(g1.keypoint_site_ids):
            kp[t, k, :3] = data.site_xpos[sid]
            mujoco.mju_mat2Quat(kp[t, k, 3:], data.site_xmat[sid])
    root = np.concatenate([job.root_pos_w, job.root_quat_w], axis=-1)
    return kp, root


def _at_times(
    frames: np.ndarray, times_s: np.ndarray, kind: str, first_frame: int, last_frame: int
) -> np.ndarray:
    """Interpolate 50 Hz ``frames [T, ...]`` (clip frames ``first_frame ..``) at ``times_s``.

    Times past the clip's end read its last frame. ``kind``: ``"pose"`` (``[..., 7]``,
    lerp + slerp, like ``bank_frame_at_time``) or ``"vector"`` (lerp).
    """
    u = _frame_index(times_s, last_frame) - first_frame
    top = frames.shape[0] - 1
    if np.any(u < -1e-9) or np.any(u > top + 1e-9):
        raise MpcError("internal: interpolation outside the frames of this job")
    u = np.clip(u, 0.0, top)
    lo = np.minimum(np.floor(u).astype(np.int64), top)
    hi = np.minimum(lo + 1, top)
    alpha = u - lo
    a, b = frames[lo], frames[hi]
    if kind == "pose":
        extra = a.ndim - alpha.ndim - 1
        alpha_b = np.broadcast_to(alpha.reshape(alpha.shape + (1,) * extra), a.shape[:-1])
        out = se3np.se3_interpolate(a, b, alpha_b)
        on = np.broadcast_to((alpha == 0.0).reshape(alpha.shape + (1,) * (extra + 1)), a.shape)
        return np.where(on, a, out)
    shape = alpha.shape + (1,) * (a.ndim - alpha.ndim)
    return a + alpha.reshape(shape) * (b - a)


def clip_plans(
    job: ClipJob, settings: BatchSettings, start: int = 0, stop: int | None = None
) -> dict[str, np.ndarray]:
    """The sparse plans, initial states and reference values of planning times ``start ..
    stop - 1`` (default: all) of a clip.

    Returns a dict of the guidance file's input keys: ``plan_time_s [K]``, ``plan_frame
    [K]``, ``waypoint_time_s [K, H]``, ``waypoint_valid [K, H]``, ``root_pose_w_tk [K, 7]``,
    ``up_bk [K, 3]``, ``q_up_tk [K, 17]``, ``plan_bk [K, H, 3, 7]``, ``ref_base_pose_bk
    [K, H, 7]``, ``ref_q_up [K, H, 17]`` (float64).
    """
    from mjx_async.robot import load_g1

    up_idx = load_g1().upper_body_joint_idx
    t_k = plan_times_s(job.duration_s, settings.update_rate_hz)[start:stop]
    kp_w, root_w = _clip_fk(job)
    last = job.num_frames - 1
    at = functools.partial(_at_times, first_frame=job.first_frame, last_frame=last)
    t_ki = t_k[:, None] + settings.tau_s * np.arange(settings.horizon)
    root_tk = at(root_w, t_k, "pose")  # [K, 7]
    kp_ki = at(kp_w, t_ki, "pose")  # [K, H, 3, 7]
    root_ki = at(root_w, t_ki, "pose")  # [K, H, 7]
    q_ki = at(job.joint_pos[:, up_idx], t_ki, "vector")  # [K, H, 17]
    inv_root = se3np.se3_inverse(root_tk)
    plan = se3np.se3_compose(inv_root[:, None, None, :], kp_ki)
    ref_base = se3np.se3_compose(inv_root[:, None, :], root_ki)
    up = se3np.quat_rotate(se3np.quat_conj(root_tk[:, 3:]), np.array([0.0, 0.0, 1.0]))
    return {
        "plan_time_s": t_k,
        "plan_frame": np.rint(t_k * TIMELINE_FPS).astype(np.int64),
        "waypoint_time_s": t_ki,
        "waypoint_valid": t_ki <= job.duration_s + 1e-9,
        "root_pose_w_tk": root_tk,
        "up_bk": up,
        "q_up_tk": q_ki[:, 0],
        "plan_bk": plan,
        "ref_base_pose_bk": ref_base,
        "ref_q_up": q_ki,
    }


def complete_clip(
    job: ClipJob, settings: BatchSettings, start: int = 0, stop: int | None = None
) -> dict[str, np.ndarray]:
    """Complete plans ``start .. stop - 1`` (default: all) of one clip, each warm-started
    from the one before; the guidance file's per-plan arrays."""
    from .completion import plan_completer

    completer = plan_completer(settings.config)
    inputs = clip_plans(job, settings, start, stop)
    num = inputs["plan_time_s"].shape[0]
    h = settings.horizon
    nk = len(KEYPOINT_NAMES)
    out = {
        "base_pose_bk": np.empty((num, h, 7)),
        "q_up": np.empty((num, h, len(UPPER_BODY_JOINT_NAMES))),
        "keypoint_pose_bk": np.empty((num, h, nk, 7)),
        "residual_pos_m": np.empty((num, h, nk)),
        "residual_rot_rad": np.empty((num, h, nk)),
        "tracked": np.empty((num, h, nk), dtype=bool),
        "reachable": np.empty(num, dtype=bool),
        "qp_failures": np.empty(num, dtype=np.int32),
        "collision_backtracks": np.empty(num, dtype=np.int32),
        "initial_clip_rad": np.empty(num),
        "solve_time_s": np.empty(num),
    }
    previous = None
    for k in range(num):
        begin = time.perf_counter()
        result = completer.complete(
            inputs["plan_bk"][k],
            inputs["q_up_tk"][k],
            tau_s=settings.tau_s,
            up_b=inputs["up_bk"][k],
            previous=previous,
            previous_offset_s=1.0 / settings.update_rate_hz,
        )
        out["solve_time_s"][k] = time.perf_counter() - begin
        for key in (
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
        ):
            out[key][k] = getattr(result, key)
        previous = result
    inputs.pop("q_up_tk")
    return {**inputs, **out}


def run_chunk(job: ClipJob, settings: BatchSettings, start: int, stop: int) -> tuple:
    """Worker task: ``(clip name, start, arrays)`` of plans ``start .. stop - 1``."""
    return job.name, start, complete_clip(job, settings, start, stop)


def _file_arrays(
    job: ClipJob, settings: BatchSettings, arrays: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    keep64 = {"plan_time_s", "waypoint_time_s", "solve_time_s"}
    out: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "clip_name": np.array(job.name),
        "clip_source": np.array(job.source),
        "timeline_fps": np.array(TIMELINE_FPS),
        "timeline_num_frames": np.array(job.num_frames, dtype=np.int64),
        "update_rate_hz": np.array(float(settings.update_rate_hz)),
        "tau_s": np.array(float(settings.tau_s)),
        "horizon": np.array(settings.horizon, dtype=np.int64),
        "joint_names": np.array(UPPER_BODY_JOINT_NAMES),
        "keypoint_names": np.array(KEYPOINT_NAMES),
        "config_json": np.array(settings.config.to_json()),
    }
    for key, value in arrays.items():
        if value.dtype == np.float64 and key not in keep64:
            value = value.astype(np.float32)
        out[key] = value
    return out


def write_clip(
    job: ClipJob, settings: BatchSettings, arrays: dict[str, np.ndarray]
) -> dict[str, float | str | int]:
    """Write one clip's guidance file atomically; a short summary for the log.

    Raises ``MpcError`` naming the clip, the array and the plan if a value is NaN or Inf
    (nothing is written then)."""
    for key, value in arrays.items():
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            k = int(np.argwhere(~np.isfinite(value))[0][0])
            raise MpcError(
                f"{job.name} ({job.source or 'no source'}): {key} of plan {k} is not finite; "
                f"{job.out_path} is not written (check the clip: motions info)"
            )
    contents = _file_arrays(job, settings, arrays)
    guidance_file.check_guidance_file(job.out_path, contents, error=MpcError)
    atomic_savez(job.out_path, contents)
    valid = arrays["waypoint_valid"]
    return {
        "clip": job.name,
        "plans": int(arrays["plan_time_s"].shape[0]),
        "seconds": float(np.sum(arrays["solve_time_s"])),
        "reachable_fraction": float(np.mean(arrays["reachable"])),
        "mean_residual_pos_m": float(np.mean(arrays["residual_pos_m"][valid])),
    }


# --------------------------------------------------------------------------- files


def load_guidance(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a guidance file (all keys), checking its format tag and layout
    (``guidance_file.read_guidance_file`` and ``check_guidance_file``).

    Raises ``GuidanceReadError`` (an ``MpcError``) when the file cannot be read at all
    (missing, truncated, corrupt) and plain ``MpcError`` for a readable npz of another kind
    or a guidance file whose layout is broken.
    """
    data = guidance_file.read_guidance_file(path, error=GuidanceReadError, format_error=MpcError)
    guidance_file.check_guidance_file(path, data, error=MpcError)
    return data


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _settings_match(path: Path, settings: BatchSettings, job: ClipJob) -> bool | None:
    """True: same settings; False: different settings; None: unreadable (recompute if
    this command wrote it)."""
    try:
        data = load_guidance(path)
    except (MpcError, zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError):
        return None
    want = _file_arrays(job, settings, {})
    for key in _SETTINGS_KEYS:
        if key not in data or str(data[key]) != str(want[key]):
            return False
    return int(data.get("timeline_num_frames", -1)) == job.num_frames


def guidance_path(out_dir: str | os.PathLike[str], clip_name: str) -> Path:
    from mjx_async.motion.io import clip_file_name

    return Path(out_dir) / clip_file_name(clip_name)


def make_job(clip, out_dir: str | os.PathLike[str]) -> ClipJob:
    """A ``ClipJob`` from a ``MotionClip`` (resampled to the 50 Hz timeline)."""
    from mjx_async.motion.resample import resample

    clip50 = clip if abs(clip.fps - TIMELINE_FPS) < 1e-9 else resample(clip, TIMELINE_FPS)
    return ClipJob(
        name=clip.name,
        source=clip.source,
        root_pos_w=np.asarray(clip50.root_pos_w, dtype=np.float64),
        root_quat_w=np.asarray(clip50.root_quat_w, dtype=np.float64),
        joint_pos=np.asarray(clip50.joint_pos, dtype=np.float64),
        out_path=guidance_path(out_dir, clip.name),
    )


def complete_clips(
    clips: Sequence,
    out_dir: str | os.PathLike[str],
    settings: BatchSettings,
    *,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> list[dict[str, float | str | int]]:
    """Complete every plan of every clip into ``out_dir`` (resumable, see module docstring).

    Args:
      clips: ``MotionClip`` objects (any rate; resampled to 50 Hz).
      out_dir: output folder (created).
      settings: update rate, horizon, spacing and MPC config.
      workers: processes (default: all cores; 1 runs in this process).
      overwrite: recompute files written with different settings instead of failing.
      progress: show a tqdm bar over plans.
    Returns:
      one summary per clip computed now (skipped clips are not listed).

    Workers are spawned processes: a script that calls this with ``workers > 1`` needs the
    usual ``if __name__ == "__main__":`` guard (the ``mjx-async`` command has it).
    """
    out = Path(out_dir)  # created by complete_jobs once its checks pass
    return complete_jobs(
        [make_job(c, out) for c in clips],
        settings,
        workers=workers,
        overwrite=overwrite,
        progress=progress,
    )


def complete_jobs(
    jobs: Sequence[ClipJob],
    settings: BatchSettings,
    *,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    chunk_plans: int = CHUNK_PLANS,
) -> list[dict[str, float | str | int]]:
    """``complete_clips`` on prepared ``ClipJob`` objects (each names its output file).

    The plans of every clip are cut into chunks of ``chunk_plans`` consecutive plans (each
    chunk warm-started within itself) so that long clips spread over all cores; a clip's
    file is written when its last chunk is done.
    """
    from mjx_async.outputs import check_output_dir

    from . import guidance_dir

    names = [str(j.out_path) for j in jobs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise MpcError(f"clips map to the same guidance file: {dupes}")
    folders = sorted({j.out_path.parent for j in jobs})
    for folder in folders:  # before any work, and nothing written if any is refused
        check_output_dir(folder, "--out")
        guidance_dir.check_guidance_folder(
            folder, [j.out_path for j in jobs if j.out_path.parent == folder], FORMAT
        )
    for job in jobs:
        if job.source and _same_file(Path(job.source), job.out_path):
            raise MpcError(f"{job.out_path}: the guidance file would replace its own source clip")
    owned = {folder: guidance_dir.read_manifest(folder) for folder in folders}
    todo: dict[str, ClipJob] = {}
    for job in jobs:
        if job.out_path.exists():
            match = _settings_match(job.out_path, settings, job)
            if match:
                continue
            if match is None and not guidance_dir.written_by_us(
                job.out_path, owned[job.out_path.parent], FORMAT
            ):
                raise MpcError(
                    f"{job.out_path}: not a guidance file that mpc complete wrote; refusing "
                    "to replace it (move it away or choose another --out)"
                )
            if match is False and not overwrite:
                raise MpcError(
                    f"{job.out_path}: written with other settings (config, update rate, horizon, "
                    "tau or clip length); use another --out folder or --overwrite"
                )
        todo[job.name] = job
    for job in jobs:  # a temp file of ours that a crash left
        job.out_path.with_name(job.out_path.name + ".tmp").unlink(missing_ok=True)
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
        # Known as ours before they are written: one a crash leaves unreadable is redone.
        mine = [j.out_path.name for j in todo.values() if j.out_path.parent == folder]
        if mine:
            guidance_dir.record_written(folder, mine)
    chunk_plans = max(1, int(chunk_plans))
    tasks: list[tuple[ClipJob, int, int]] = []
    for job in sorted(todo.values(), key=lambda j: -j.num_frames):
        total = num_plans(job, settings.update_rate_hz)
        for start in range(0, total, chunk_plans):
            stop = min(start + chunk_plans, total)
            lo, hi = _frames_needed(job, settings, start, stop)
            tasks.append((job.slice_frames(lo, hi), start, stop))
    pending = {name: num_plans(job, settings.update_rate_hz) for name, job in todo.items()}
    parts: dict[str, dict[int, dict[str, np.ndarray]]] = {name: {} for name in todo}
    workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    from tqdm import tqdm

    bar = tqdm(total=sum(pending.values()), unit="plan", disable=not progress, desc="mpc")
    summaries: list[dict[str, float | str | int]] = []

    def collect(name: str, start: int, arrays: dict[str, np.ndarray]) -> None:
        parts[name][start] = arrays
        done = int(arrays["plan_time_s"].shape[0])
        pending[name] -= done
        bar.update(done)
        if pending[name] == 0:
            by_start = parts.pop(name)
            chunks = [by_start[k] for k in sorted(by_start)]
            merged = {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}
            summaries.append(write_clip(todo[name], settings, merged))

    try:
        if workers == 1 or len(tasks) <= 1:
            for job, start, stop in tasks:
                collect(*run_chunk(job, settings, start, stop))
        else:
            ctx = multiprocessing.get_context("spawn")
            pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx)
            try:
                futures = [pool.submit(run_chunk, j, settings, a, b) for j, a, b in tasks]
                for fut in cf.as_completed(futures):
                    collect(*fut.result())
            except BaseException:
                # Finished clips are on disk already; drop the queued chunks and stop.
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
    finally:
        bar.close()
    return summaries
