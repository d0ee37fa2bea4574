"""ASYNC-CA guidance: completed base and upper-body joint trajectories for every plan.

The ASYNC-CA env (paper Sec. V) observes and is rewarded against, for its current plan
``T_k``, the floating-base trajectory ``T_bk_b(t_{k,i})`` (in ``b_{t_k}``) and the 17
upper-body joints ``q_up(t_{k,i})`` over the same ``H`` waypoints (``GuidanceRef``). It
comes from one of two sources, named by ``TrackingEnv.guidance_source``:

* ``"mpc"``: a ``GuidanceBank`` of precomputed MPC completions (``mjx-async mpc
  complete`` folders, layout in ``mjx_async.guidance_file``), read by
  ``load_guidance_bank``: one file per clip of the ``MotionBank`` (matched by clip name),
  plans on the grid ``t_k = k / update_rate_hz`` of the clip's 50 Hz timeline, packed into
  padded arrays ``[num_clips, max_plans, H, ...]`` with their planning frames;
* ``"reference (no MPC guidance given)"`` (``SOURCE_REFERENCE``): the motion's own pelvis
  and upper-body joints, from the ``MotionBank`` at ``t_{k,i}``, in the reference pelvis
  frame at ``t_k`` (the same shapes; ``reference_guidance_at``). A warning is logged once
  when an env falls back to it.

Looking up an env plan (``mpc_guidance_at``): the env's planning frame ``f_k`` (the frame
of ``t_k``, ``frame_idx - steps_since_update``) reads the latest grid plan ``k`` with
``plan_frame[k] <= f_k``. On the grid (``f_k = plan_frame[k]``: an env reset at a grid
frame with jitter-free updates at the grid rate and no latency, as in evaluation) that is
the file's plan exactly. Off the grid (random reset frames in training), the grid plan is
re-timed: waypoint ``i`` reads it at ``s + (i - 1) tau`` with ``s = (f_k - plan_frame[k])
dt`` (lerp / slerp between its waypoints, clamped at its last waypoint, which is held),
re-expressed relative to its base at ``s`` so that waypoint 1 is again the identity.

The grid should therefore be finer than the planner: a re-timed plan has only
``H - s / tau`` waypoints of its own and holds the last one for the rest, so at a 1 Hz grid
(H tau = 1 s) an env plan 0.9 s off the grid gets a base that stops after 0.1 s (11.7 cm
mean, 53 cm p95 off a fresh completion on walks; ``eval.guidance_lookup``). Training
envs reset at any frame, so ``load_guidance_for`` takes the finest grid whose rate is a
whole multiple of the planner's update rate (``grid_serves_rate``): a 10 Hz grid serves
updates at 0.5, 1, 2, 5 and 10 Hz exactly on the grid and re-times by at most 0.08 s
(0.3-0.6 cm) off it.

The completed base starts at the identity (the MPC's ``z(0) = [I, q_up(t_k)]``) and its
``q_up`` at the *reference's* joints at ``t_k``: the offline completion of the reference
plan, not of the env's (robot-anchored) plan, which only exists at run time.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async import guidance_file
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank, bank_frame_at_time
from mjx_async.planner_timing import HORIZON, TAU_S, UPDATE_RATE_HZ
from mjx_async.pytree import pytree_dataclass, static_field

#: Format tag of ``mpc complete`` files (defined in ``mjx_async.guidance_file``).
GUIDANCE_FORMAT = guidance_file.FORMAT
#: ``guidance_source`` values.
SOURCE_MPC = "mpc"
SOURCE_REFERENCE = "reference (no MPC guidance given)"
#: Padding of ``GuidanceBank.plan_frame`` past a clip's last plan (never <= a frame).
_NO_PLAN = np.iinfo(np.int32).max

_log = logging.getLogger(__name__)
_warned_reference = False


class GuidanceError(ConfigError):
    """Guidance files that do not fit the env (names the file, the key and the mismatch)."""


@pytree_dataclass
class GuidanceRef:
    """The guidance of one env's current plan (leading batch dims under vmap).

    Attributes:
      base_pose_bk: [H, 7] floating-base pose at ``t_{k,i}`` in ``b_{t_k}`` (waypoint 1 is
        the identity).
      q_up: [H, 17] upper-body joints (``robot.UPPER_BODY_JOINT_NAMES``) at ``t_{k,i}`` (rad).
    """

    base_pose_bk: Array
    q_up: Array


@pytree_dataclass
class GuidanceBank:
    """MPC guidance of every clip of a ``MotionBank``, padded (``N`` clips, ``K`` plans).

    Attributes:
      base_pose_bk: [N, K, H, 7] completed base poses (``b_{t_k}`` of each plan).
      q_up: [N, K, H, 17] completed upper-body joints (rad).
      plan_frame: [N, K] int32 50 Hz frame of each planning time; padding is int32 max.
      num_plans: [N] int32 plans of each clip.
      update_rate_hz, tau_s, horizon: the planner grid (static): its plans per second,
        waypoint spacing (s) and waypoints per plan.
      names: [N] clip names, the bank's order (static).
      files: [N] the file each clip was read from (static, for messages).
    """

    base_pose_bk: Array
    q_up: Array
    plan_frame: Array
    num_plans: Array
    update_rate_hz: float = static_field(default=UPDATE_RATE_HZ)
    tau_s: float = static_field(default=TAU_S)
    horizon: int = static_field(default=HORIZON)
    names: tuple[str, ...] = static_field(default=())
    files: tuple[str, ...] = static_field(default=())

    @property
    def num_clips(self) -> int:
        return int(self.num_plans.shape[0])


# --------------------------------------------------------------------------- loading


def _read(path: Path, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """A guidance file's arrays (only ``keys`` and its format tag, when given)."""
    return guidance_file.read_guidance_file(
        path,
        error=GuidanceError,
        keys=keys,
        hint="run `mjx-async mpc complete` again to recompute it",
    )


def _need(data: dict[str, np.ndarray], key: str, path: Path) -> np.ndarray:
    return guidance_file.guidance_value(data, key, path, GuidanceError)


def load_guidance_bank(
    folders: str
    | os.PathLike[str]
    | Sequence[str | os.PathLike[str]]
    | Mapping[str, Sequence[str | os.PathLike[str]]],
    bank: MotionBank,
    *,
    update_rate_hz: float,
    horizon: int,
    tau_s: float,
) -> GuidanceBank:
    """Read ``mpc complete`` output folders into a ``GuidanceBank`` aligned with ``bank``.

    Every clip of ``bank`` needs one file (matched by the file's ``clip_name``; files of
    other clips are ignored) written on the bank's timeline (same fps and frame count), at
    the env planner's update rate, horizon and waypoint spacing, with finite ``base_pose_bk``
    and ``q_up``.

    Args:
      folders: one folder or several (searched together; a clip in two is an error), or a
        mapping ``{prefix: folders}`` for a bank whose clips are named ``prefix/clip``
        (an evaluation's joint bank of several motion sets): the files of those folders
        then match ``prefix/<clip_name>``. Files of other update rates are skipped, so one
        folder may hold the completions of several rates.
      bank: the env's motion bank.
      update_rate_hz, horizon, tau_s: the guidance grid to read (``PlannerConfig.
        update_rate_hz`` or a whole multiple of it, ``horizon``, ``tau_s``).

    Raises:
      GuidanceError: no files, a missing clip, a clip found twice, other settings, wrong
        shapes or non-finite values (the message names the file, key and values).
    """
    if isinstance(folders, str | os.PathLike):
        folders = [folders]
    if isinstance(folders, Mapping):
        groups = [(f"{prefix}/", [Path(f) for f in fs]) for prefix, fs in folders.items()]
    else:
        groups = [("", [Path(f) for f in folders])]
    dirs = [d for _, ds in groups for d in ds]
    if not dirs:
        raise GuidanceError("load_guidance_bank: no guidance folder given")
    by_name: dict[str, tuple[Path, dict[str, np.ndarray]]] = {}
    other_rate: dict[str, tuple[Path, dict[str, np.ndarray]]] = {}
    for prefix, d in ((p, d) for p, ds in groups for d in ds):
        if not d.is_dir():
            raise GuidanceError(f"{d}: guidance folder does not exist")
        for path in sorted(d.glob("*.npz")):
            data = _read(path)
            name = prefix + str(_need(data, "clip_name", path))
            rate = float(_need(data, "update_rate_hz", path))
            if abs(rate - float(update_rate_hz)) > 1e-6 * max(1.0, abs(float(update_rate_hz))):
                other_rate.setdefault(name, (path, data))  # another rate's completion
                continue
            if name in by_name:
                raise GuidanceError(
                    f"clip '{name}' has two guidance files: {by_name[name][0]} and {path}"
                )
            by_name[name] = (path, data)
    # A clip completed only at other rates is checked (and refused, naming the file and
    # both rates) below instead of being reported missing.
    for name, entry in other_rate.items():
        by_name.setdefault(name, entry)
    if not by_name:
        raise GuidanceError(f"no guidance files (*.npz) in {[str(d) for d in dirs]}")
    if not bank.names:
        raise GuidanceError("the MotionBank has no clip names to match guidance files by")
    missing = [n for n in bank.names if n not in by_name]
    if missing:
        raise GuidanceError(
            f"no guidance for {len(missing)} of the bank's {bank.num_clips} clips in "
            f"{[str(d) for d in dirs]}: missing {missing[:5]}{' ...' if len(missing) > 5 else ''}"
            f"; guidance clips found: {sorted(by_name)[:5]}"
            f"{' ...' if len(by_name) > 5 else ''} (clip names must match)"
        )
    lengths = np.asarray(jax.device_get(bank.lengths))
    per_clip = []
    for c, name in enumerate(bank.names):
        path, data = by_name[name]
        expected = {
            "update_rate_hz": (update_rate_hz, "the env planner's update_rate_hz"),
            "tau_s": (tau_s, "the env planner's waypoint spacing tau_s"),
            "horizon": (horizon, "the env planner's horizon"),
            "timeline_fps": (bank.fps, "the MotionBank's fps"),
            "timeline_num_frames": (int(lengths[c]), f"the bank's length of clip '{name}'"),
        }
        frames = guidance_file.check_guidance_file(
            path, data, error=GuidanceError, expected=expected
        )
        per_clip.append((path, frames, data["base_pose_bk"], data["q_up"]))
    kmax = max(p[1].shape[0] for p in per_clip)

    def pad(a: np.ndarray, fill: float | int) -> np.ndarray:
        extra = kmax - a.shape[0]
        if not extra:
            return a
        return np.concatenate([a, np.full((extra, *a.shape[1:]), fill, a.dtype)])

    return GuidanceBank(
        base_pose_bk=jnp.asarray(
            np.stack([pad(np.asarray(p[2], np.float32), 0.0) for p in per_clip]), jnp.float32
        ),
        q_up=jnp.asarray(
            np.stack([pad(np.asarray(p[3], np.float32), 0.0) for p in per_clip]), jnp.float32
        ),
        plan_frame=jnp.asarray(
            np.stack([pad(p[1].astype(np.int32), _NO_PLAN) for p in per_clip]), jnp.int32
        ),
        num_plans=jnp.asarray([p[1].shape[0] for p in per_clip], jnp.int32),
        update_rate_hz=float(update_rate_hz),
        tau_s=float(tau_s),
        horizon=int(horizon),
        names=tuple(bank.names),
        files=tuple(str(p[0]) for p in per_clip),
    )


def grid_serves_rate(grid_rate_hz: float, update_rate_hz: float) -> bool:
    """Whether plans updated at ``update_rate_hz`` from frame 0 all fall on the guidance
    grid of ``grid_rate_hz`` (a whole multiple: a 10 Hz grid serves 0.5, 1, 2, 5, 10 Hz)."""
    ratio = float(grid_rate_hz) / float(update_rate_hz)
    return ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) < 1e-6


def guidance_rates(
    folders: str
    | os.PathLike[str]
    | Sequence[str | os.PathLike[str]]
    | Mapping[str, Sequence[str | os.PathLike[str]]],
) -> list[float]:
    """The update rates (Hz) of the guidance files in ``folders``, ascending."""
    if isinstance(folders, str | os.PathLike):
        folders = [folders]
    dirs = (
        [Path(f) for fs in folders.values() for f in fs]
        if isinstance(folders, Mapping)
        else [Path(f) for f in folders]
    )
    rates = set()
    for d in dirs:
        if not d.is_dir():
            raise GuidanceError(f"{d}: guidance folder does not exist")
        for path in d.glob("*.npz"):
            rates.add(float(_read(path, ["update_rate_hz"])["update_rate_hz"]))
    return sorted(rates)


def load_guidance_for(
    folders: str
    | os.PathLike[str]
    | Sequence[str | os.PathLike[str]]
    | Mapping[str, Sequence[str | os.PathLike[str]]],
    bank: MotionBank,
    config: object,
) -> GuidanceBank:
    """``load_guidance_bank`` with the planner settings of an ``EnvConfig``, on the finest
    guidance grid in ``folders`` whose rate is a whole multiple of the planner's update rate
    (``grid_serves_rate``: its plans then include every on-grid plan of the env, and an
    off-grid plan reads a completion at most one grid period old; see the module docstring).

    Raises:
      GuidanceError: a synchronous planner, no files at a rate that serves the planner's
        (the message lists the rates found), or any ``load_guidance_bank`` refusal.
    """
    p = config.planner  # type: ignore[attr-defined]
    if p.synchronous:
        raise GuidanceError("guidance needs an asynchronous planner (PlannerConfig.synchronous)")
    rates = guidance_rates(folders)
    serving = [r for r in rates if grid_serves_rate(r, p.update_rate_hz)]
    if rates and not serving:
        raise GuidanceError(
            f"guidance in {folders} is completed at {rates} Hz; the env's planner updates at "
            f"{p.update_rate_hz:g} Hz: complete the clips at a whole multiple of it "
            "(`mjx-async mpc complete --update-rate 10` serves 0.5, 1, 2, 5 and 10 Hz)"
        )
    rate = serving[-1] if serving else p.update_rate_hz
    return load_guidance_bank(folders, bank, update_rate_hz=rate, horizon=p.horizon, tau_s=p.tau_s)


def config_uses_guidance(config: object) -> bool:
    """Whether an ``EnvConfig``'s observation or reward reads guidance (``TrackingEnv.
    uses_guidance`` before the env is built)."""
    from mjx_async.envs.observations import GUIDANCE_TERMS as OBS_TERMS
    from mjx_async.envs.observations import observation_terms
    from mjx_async.envs.rewards import GUIDANCE_TERMS as REWARD_TERMS

    c = config  # an EnvConfig
    obs = set(observation_terms(c.observation_set, c.use_time_index))  # type: ignore[attr-defined]
    rewards = {t.name for t in c.reward.terms}  # type: ignore[attr-defined]
    return bool(obs & OBS_TERMS or rewards & REWARD_TERMS)


def warn_reference_guidance(env_name: str = "") -> None:
    """Log once per process that an env uses the motion's own base / joints as guidance."""
    global _warned_reference
    if _warned_reference:
        return
    _warned_reference = True
    _log.warning(
        "%sno MPC guidance given: the guidance observations and rewards use the motion's "
        "own base and upper-body joints (guidance_source = %r)",
        f"{env_name}: " if env_name else "",
        SOURCE_REFERENCE,
    )


@contextlib.contextmanager
def reference_guidance_unannounced() -> Iterator[None]:
    """Build envs without ``warn_reference_guidance``'s message (e.g. one that only sizes an
    export's observations, never rolled out); an env built afterwards still warns."""
    global _warned_reference
    before = _warned_reference
    _warned_reference = True
    try:
        yield
    finally:
        _warned_reference = before


# --------------------------------------------------------------------------- lookup


def _sample_poses(poses: Array, u: Array) -> Array:
    """Poses ``[H, 7]`` at continuous waypoint indices ``u [M]`` (clamped): ``[M, 7]``."""
    h = poses.shape[-2]
    u = jnp.clip(u, 0.0, h - 1.0)
    lo = jnp.floor(u).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, h - 1)
    return geo.se3_interpolate(poses[lo], poses[hi], u - lo)


def _sample_vectors(values: Array, u: Array) -> Array:
    """Rows ``[H, J]`` at continuous indices ``u [M]`` (clamped, lerp): ``[M, J]``."""
    h = values.shape[-2]
    u = jnp.clip(u, 0.0, h - 1.0)
    lo = jnp.floor(u).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, h - 1)
    a = (u - lo)[:, None]
    return values[lo] + a * (values[hi] - values[lo])


def retime_guidance(
    base_pose_bk: ArrayLike, q_up: ArrayLike, offset_s: ArrayLike, tau_s: float
) -> GuidanceRef:
    """One plan's guidance read ``offset_s`` after its planning time (see module docstring).

    Args:
      base_pose_bk: [H, 7] the plan's base poses (in its own ``b_{t_k}``).
      q_up: [H, 17] its joints.
      offset_s: [] time from the plan's ``t_k`` to the env's (>= 0).
      tau_s: waypoint spacing.
    Returns:
      ``GuidanceRef`` at ``offset_s + (i - 1) tau``, base relative to the base at
      ``offset_s``; exactly the inputs when ``offset_s == 0`` and the plan's first base
      pose is the identity.
    """
    base = jnp.asarray(base_pose_bk, jnp.float32)
    q = jnp.asarray(q_up, jnp.float32)
    h = base.shape[-2]
    u = jnp.asarray(offset_s, jnp.float32) / tau_s + jnp.arange(h, dtype=jnp.float32)
    poses = _sample_poses(base, u)
    anchored = geo.se3_relative(poses[:1], poses)
    at_grid = jnp.asarray(offset_s) <= 0.0
    return GuidanceRef(
        base_pose_bk=jnp.where(at_grid, base, anchored),
        q_up=jnp.where(at_grid, q, _sample_vectors(q, u)),
    )


def mpc_guidance_at(
    guidance: GuidanceBank, clip_idx: ArrayLike, frame_k: ArrayLike, control_dt_s: float
) -> GuidanceRef:
    """The guidance of an env plan made at frame ``frame_k`` of clip ``clip_idx`` (scalars).

    Reads the latest grid plan at or before ``frame_k``, re-timed (``retime_guidance``).
    """
    clip = jnp.asarray(clip_idx, jnp.int32)
    f = jnp.maximum(jnp.asarray(frame_k, jnp.int32), 0)
    frames = guidance.plan_frame[clip]
    count = jnp.sum(frames <= f).astype(jnp.int32)
    k = jnp.clip(count - 1, 0, guidance.num_plans[clip] - 1)
    offset_s = (f - frames[k]).astype(jnp.float32) * control_dt_s
    return retime_guidance(
        guidance.base_pose_bk[clip, k], guidance.q_up[clip, k], offset_s, guidance.tau_s
    )


def reference_guidance_at(
    bank: MotionBank,
    clip_idx: ArrayLike,
    frame_k: ArrayLike,
    *,
    control_dt_s: float,
    tau_s: float,
    horizon: int,
    upper_body_joint_idx: Sequence[int] | np.ndarray,
) -> GuidanceRef:
    """The fallback guidance: the motion's own pelvis and upper-body joints at ``t_{k,i}``.

    ``t_{k,i} = frame_k dt + (i - 1) tau`` (interpolated, clamped to the clip, as
    ``bank_frame_at_time``); poses relative to the pelvis at ``t_k`` (waypoint 1 is the
    identity), the same as the guidance files' ``ref_base_pose_bk`` / ``ref_q_up``.
    """
    clip = jnp.asarray(clip_idx, jnp.int32)
    t_k = jnp.maximum(jnp.asarray(frame_k, jnp.int32), 0).astype(jnp.float32) * control_dt_s
    times = t_k + tau_s * jnp.arange(horizon, dtype=jnp.float32)
    frames = jax.vmap(lambda t: bank_frame_at_time(bank, clip, t))(times)
    root = geo.se3(frames.root_pos_w, frames.root_quat_w)
    idx = jnp.asarray(np.asarray(upper_body_joint_idx), jnp.int32)
    return GuidanceRef(
        base_pose_bk=geo.se3_relative(root[:1], root).astype(jnp.float32),
        q_up=jnp.take(frames.joint_pos, idx, axis=-1).astype(jnp.float32),
    )


def planning_frame_index(frame_idx: ArrayLike, steps_since_update: ArrayLike) -> Array:
    """The frame of the cached plan's ``t_k``: ``max(frame_idx - n_t, 0)``.

    Holds for fresh, latent and stale (dropped-update) caches alike: the frame and the
    cache's step count advance together.
    """
    return jnp.maximum(jnp.asarray(frame_idx) - jnp.asarray(steps_since_update), 0).astype(
        jnp.int32
    )
