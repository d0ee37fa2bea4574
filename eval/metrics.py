"""The paper's evaluation metrics (Sec. V) as pure NumPy functions over recorded rollouts.

Inputs are per-step arrays of a batch of ``N`` rollouts of ``T`` control steps (50 Hz),
as recorded from ``EnvState`` (``metrics``, ``cache.steps_since_update``,
``robot.joint_pos``), collected in a ``RolloutBatch``. Nothing here imports JAX.

Definitions and interpretations (the paper leaves these open; this module fixes them):

* **Valid steps.** ``valid [N, T]`` marks the recorded steps of each rollout (rollouts may
  be padded to a common ``T``); padded steps are ignored everywhere. Every rollout needs at
  least one valid step.
* **Success.** A rollout fails when ``fallen`` is true on any of its valid steps; the
  success rate is the fraction of successful rollouts over *all* rollouts.
* **Keypoint errors.** Error inputs are ``[N, T, K]`` per keypoint or ``[N, T]`` already
  averaged over keypoints (``envs`` ``Metrics`` stores the latter); a ``[N, T, K]`` input is
  averaged over ``K`` first. Positions are metres in, centimetres out; rotations are the
  rotation angle in radians in, degrees out (eq. 11: ``|Log(inv(T_ref) T)|`` split into
  translation norm and rotation angle, both in the planning frame ``b_{t_k}``).
* **Asynchronous intervals (``*_1s``).** An interval starts at the first valid step and
  at every valid step whose ``steps_since_update`` is not larger than the previous valid
  step's (a plan update resets the counter). A rollout's interval metric is the mean over
  its intervals of the mean over each interval's valid steps, so a short last interval
  counts as much as a full one.
* **Local metrics (``*_loc``).** The mean over the rollout's valid steps (no intervals).
* **Velocity errors.** ``LinVel`` / ``AngVel`` are per-step norms of the keypoint
  velocity error (m/s, rad/s), given as ``[N, T(, K)]`` error norms computed by the
  caller in the planning frame (interval) or the root frame (local); they are averaged
  exactly like the position errors. They are optional; missing ones give NaN.
* **Joint-limit margin.** Per frame ``m_tj = min(q_tj - l_j, u_j - q_tj) / (u_j - l_j)``,
  its 5th percentile over joints (``numpy.percentile``, method ``"linear"``), averaged
  over the rollout's valid frames. A per-frame margin ``[N, T]`` (as in ``Metrics``) can be
  given instead of joint positions.
* **Aggregation.** Each rollout counts once (rollouts are not weighted by length).
  Errors and margins are means over *successful* rollouts only; with no successful
  rollout they are NaN. ``aggregate`` reports the success rate as a fraction in [0, 1].

The metric columns of every table and CSV an evaluation writes (``eval.report``,
``eval.suites``) are defined here once: ``METRIC_COLUMNS`` (key, header, scale, decimals)
in CSV order, and the groups the suites show (``ERROR_FIELDS``, ``INTERVAL_FIELDS``,
``GAIT_FIELDS``, ``RATIO_FIELDS``, ``LOWER_BODY_FIELDS``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from mjx_async.errors import MjxAsyncError

#: Per-rollout error / margin fields of ``RolloutMetrics`` (aggregated over successes).
ERROR_FIELDS: tuple[str, ...] = (
    "pos_1s_cm",
    "rot_1s_deg",
    "pos_loc_cm",
    "rot_loc_deg",
    "linvel_1s",
    "angvel_1s",
    "linvel_loc",
    "angvel_loc",
    "joint_limit_margin",
)

#: Counts of an ``aggregate`` row.
COUNT_FIELDS: tuple[str, ...] = ("num_rollouts", "num_success")
#: The asynchronous-interval errors (``*_1s``), a subset of ``ERROR_FIELDS``.
INTERVAL_FIELDS: tuple[str, ...] = ("pos_1s_cm", "rot_1s_deg", "linvel_1s", "angvel_1s")
#: Robot and reference speed and stride (``eval.gait``, added by ``suites.summarize_record``).
GAIT_FIELDS: tuple[str, ...] = ("speed_mps", "ref_speed_mps", "stride_m", "ref_stride_m")
#: ``Pos_1s`` / ``Rot_1s`` over a reference row's (``suites``, the OOD suite).
RATIO_FIELDS: tuple[str, ...] = ("pos_1s_ratio", "rot_1s_ratio")
#: Lower-body naturalness (``eval.lower_body``).
LOWER_BODY_FIELDS: tuple[str, ...] = (
    "foot_roll_deg",
    "knee_valgus_cm",
    "foot_slip_mps",
    "joint_margin_min_rad",
)


@dataclasses.dataclass(frozen=True)
class MetricColumn:
    """A metric as tables show it: ``header``, ``scale * value`` with ``decimals``."""

    key: str
    header: str
    scale: float = 1.0
    decimals: int = 2


#: Every metric column of the tables and CSVs, in CSV order (the paper's units: success in
#: percent, positions in cm, rotations in degrees).
METRIC_COLUMNS: tuple[MetricColumn, ...] = (
    MetricColumn("success_rate", "Succ. (%)", 100.0, 2),
    MetricColumn("pos_1s_cm", "Pos_1s (cm)", 1.0, 2),
    MetricColumn("rot_1s_deg", "Rot_1s (deg)", 1.0, 2),
    MetricColumn("pos_loc_cm", "Pos_loc (cm)", 1.0, 2),
    MetricColumn("rot_loc_deg", "Rot_loc (deg)", 1.0, 2),
    MetricColumn("linvel_1s", "LinVel_1s (m/s)", 1.0, 3),
    MetricColumn("angvel_1s", "AngVel_1s (rad/s)", 1.0, 3),
    MetricColumn("linvel_loc", "LinVel_loc (m/s)", 1.0, 3),
    MetricColumn("angvel_loc", "AngVel_loc (rad/s)", 1.0, 3),
    MetricColumn("joint_limit_margin", "Joint margin", 1.0, 3),
    MetricColumn("speed_mps", "Speed (m/s)", 1.0, 3),
    MetricColumn("ref_speed_mps", "Ref. speed (m/s)", 1.0, 3),
    MetricColumn("stride_m", "Stride (m)", 1.0, 3),
    MetricColumn("ref_stride_m", "Ref. stride (m)", 1.0, 3),
    MetricColumn("pos_1s_ratio", "Pos_1s ratio", 1.0, 2),
    MetricColumn("rot_1s_ratio", "Rot_1s ratio", 1.0, 2),
    MetricColumn("foot_roll_deg", "Foot roll (deg)", 1.0, 2),
    MetricColumn("knee_valgus_cm", "Knee valgus (cm)", 1.0, 2),
    MetricColumn("foot_slip_mps", "Foot slip (m/s)", 1.0, 3),
    MetricColumn("joint_margin_min_rad", "Min joint margin (rad)", 1.0, 3),
)

MARGIN_PERCENTILE = 5.0


class MetricsError(MjxAsyncError, ValueError):
    """Invalid rollout arrays given to the metrics (names the field and what is wrong)."""


# --------------------------------------------------------------------------- validation


def _as_float(name: str, x: object, n: int, t: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim not in (2, 3) or a.shape[:2] != (n, t):
        raise MetricsError(f"{name}: expected shape [N={n}, T={t}] or [N, T, K], got {a.shape}")
    return a


def _check_finite(name: str, a: np.ndarray, valid: np.ndarray) -> None:
    v = a[valid] if a.ndim == 2 else a[valid].reshape(-1)
    if not np.all(np.isfinite(v)):
        raise MetricsError(f"{name}: NaN or inf on valid steps")


def _per_step(a: np.ndarray) -> np.ndarray:
    """``[N, T, K] -> [N, T]`` mean over keypoints; ``[N, T]`` unchanged."""
    return a.mean(axis=-1) if a.ndim == 3 else a


@dataclasses.dataclass(frozen=True)
class RolloutBatch:
    """Recorded per-step arrays of ``N`` rollouts of up to ``T`` steps.

    Attributes:
      fallen: [N, T] bool, robot on the floor at that step.
      steps_since_update: [N, T] int, control steps since the last plan update (``n_t``).
      planning_pos_err_m: [N, T] or [N, T, K] position error in ``b_{t_k}`` (m).
      planning_rot_err_rad: same shape, rotation angle in ``b_{t_k}`` (rad).
      local_pos_err_m: [N, T] or [N, T, K] root-relative position error (m).
      local_rot_err_rad: same shape, root-relative rotation angle (rad).
      joint_pos_rad: [N, T, J] joint positions, or None when ``joint_limit_margin`` is given.
      joint_range_rad: [J, 2] lower / upper limits (needed with ``joint_pos_rad``).
      joint_limit_margin: [N, T] per-frame margin (5th percentile), alternative input.
      planning_linvel_err: optional [N, T(, K)] linear velocity error norm, planning frame (m/s).
      planning_angvel_err: optional, angular velocity error norm, planning frame (rad/s).
      local_linvel_err: optional, linear velocity error norm, root frame (m/s).
      local_angvel_err: optional, angular velocity error norm, root frame (rad/s).
      valid: [N, T] bool recorded (non-padded) steps; None means all.
      clip_idx: [N] int clip of each rollout; None means all 0.
    """

    fallen: np.ndarray
    steps_since_update: np.ndarray
    planning_pos_err_m: np.ndarray
    planning_rot_err_rad: np.ndarray
    local_pos_err_m: np.ndarray
    local_rot_err_rad: np.ndarray
    joint_pos_rad: np.ndarray | None = None
    joint_range_rad: np.ndarray | None = None
    joint_limit_margin: np.ndarray | None = None
    planning_linvel_err: np.ndarray | None = None
    planning_angvel_err: np.ndarray | None = None
    local_linvel_err: np.ndarray | None = None
    local_angvel_err: np.ndarray | None = None
    valid: np.ndarray | None = None
    clip_idx: np.ndarray | None = None

    def __post_init__(self) -> None:
        fallen = np.asarray(self.fallen)
        if fallen.ndim != 2:
            raise MetricsError(f"fallen: expected shape [N, T], got {fallen.shape}")
        n, t = fallen.shape
        if n == 0 or t == 0:
            raise MetricsError(f"fallen: empty batch, shape {fallen.shape}")
        set_ = object.__setattr__
        set_(self, "fallen", fallen.astype(bool))
        valid = np.ones((n, t), bool) if self.valid is None else np.asarray(self.valid)
        if valid.shape != (n, t):
            raise MetricsError(f"valid: expected shape {(n, t)}, got {valid.shape}")
        valid = valid.astype(bool)
        if not valid.any(axis=1).all():
            bad = np.flatnonzero(~valid.any(axis=1)).tolist()
            raise MetricsError(f"valid: rollouts {bad} have no valid step")
        set_(self, "valid", valid)
        ssu = np.asarray(self.steps_since_update)
        if ssu.shape != (n, t):
            raise MetricsError(f"steps_since_update: expected shape {(n, t)}, got {ssu.shape}")
        set_(self, "steps_since_update", ssu)
        for name in (
            "planning_pos_err_m",
            "planning_rot_err_rad",
            "local_pos_err_m",
            "local_rot_err_rad",
            "planning_linvel_err",
            "planning_angvel_err",
            "local_linvel_err",
            "local_angvel_err",
        ):
            x = getattr(self, name)
            if x is None:
                continue
            a = _as_float(name, x, n, t)
            _check_finite(name, a, valid)
            set_(self, name, a)
        if self.joint_limit_margin is not None:
            m = np.asarray(self.joint_limit_margin, dtype=np.float64)
            if m.shape != (n, t):
                raise MetricsError(f"joint_limit_margin: expected shape {(n, t)}, got {m.shape}")
            _check_finite("joint_limit_margin", m, valid)
            set_(self, "joint_limit_margin", m)
        elif self.joint_pos_rad is not None:
            q = np.asarray(self.joint_pos_rad, dtype=np.float64)
            if q.ndim != 3 or q.shape[:2] != (n, t):
                raise MetricsError(f"joint_pos_rad: expected shape [{n}, {t}, J], got {q.shape}")
            if self.joint_range_rad is None:
                raise MetricsError("joint_range_rad: required with joint_pos_rad")
            rng = np.asarray(self.joint_range_rad, dtype=np.float64)
            if rng.shape != (q.shape[2], 2):
                raise MetricsError(
                    f"joint_range_rad: expected shape {(q.shape[2], 2)}, got {rng.shape}"
                )
            if not np.all(rng[:, 1] > rng[:, 0]):
                raise MetricsError("joint_range_rad: every upper limit must exceed its lower")
            _check_finite("joint_pos_rad", q, valid)
            set_(self, "joint_pos_rad", q)
            set_(self, "joint_range_rad", rng)
        else:
            raise MetricsError("joint_pos_rad or joint_limit_margin: one is required")
        clip = np.zeros(n, np.int64) if self.clip_idx is None else np.asarray(self.clip_idx)
        if clip.shape != (n,):
            raise MetricsError(f"clip_idx: expected shape ({n},), got {clip.shape}")
        set_(self, "clip_idx", clip.astype(np.int64))


# --------------------------------------------------------------------------- building blocks


def success(fallen: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Per-rollout success: ``[N, T]`` bool fallen -> ``[N]`` bool, no valid step fallen.

    Example: ``fallen = [[0, 0, 1], [0, 0, 0]]`` -> ``[False, True]``; with
    ``valid = [[1, 1, 0], [1, 1, 1]]`` the first fall is padding -> ``[True, True]``.
    """
    f = np.asarray(fallen, bool)
    v = np.ones_like(f) if valid is None else np.asarray(valid, bool)
    return ~np.any(f & v, axis=1)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` (fractions) of a success rate of
    ``successes`` in ``n`` trials; ``z = 1.96``: 95 %. ``(nan, nan)`` for ``n = 0``.
    Raises ``MetricsError`` unless ``0 <= successes <= n``."""
    if not 0 <= successes <= n:
        raise MetricsError(f"wilson_interval: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * float(np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def interval_ids(steps_since_update: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[N, T]`` int interval index of each step (-1 on invalid steps).

    A new interval starts at the first valid step and whenever the counter does not grow
    from the previous valid step. Example: ``[0, 1, 2, 0, 1, 0]`` -> ``[0, 0, 0, 1, 1, 2]``.
    """
    s = np.asarray(steps_since_update)
    v = np.asarray(valid, bool)
    out = np.full(s.shape, -1, np.int64)
    for i in range(s.shape[0]):
        idx = np.flatnonzero(v[i])
        si = s[i, idx]
        start = np.ones(idx.size, bool)
        start[1:] = si[1:] <= si[:-1]
        out[i, idx] = np.cumsum(start) - 1
    return out


def step_mean(err: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[N, T(, K)] -> [N]`` mean over keypoints, then over valid steps.

    Example: ``err = [[1, 3, 100]]``, ``valid = [[1, 1, 0]]`` -> ``[2]``.
    """
    e = _per_step(np.asarray(err, np.float64))
    v = np.asarray(valid, bool)
    return np.where(v, e, 0.0).sum(axis=1) / v.sum(axis=1)


def interval_mean(err: np.ndarray, steps_since_update: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[N, T(, K)] -> [N]``: mean over keypoints, over each interval's steps, then intervals.

    Example: ``err = [[1, 3, 10]]`` with ``steps_since_update = [[0, 1, 0]]`` has intervals
    ``{1, 3}`` and ``{10}`` -> ``(2 + 10) / 2 = [6]`` (the step mean would be 14/3).
    """
    e = _per_step(np.asarray(err, np.float64))
    ids = interval_ids(steps_since_update, valid)
    out = np.empty(e.shape[0])
    for i in range(e.shape[0]):
        m = ids[i] >= 0
        k = ids[i, m]
        sums = np.bincount(k, weights=e[i, m])
        counts = np.bincount(k)
        out[i] = np.mean(sums / counts)
    return out


def joint_limit_margin_frames(joint_pos_rad: np.ndarray, joint_range_rad: np.ndarray) -> np.ndarray:
    """``[..., J]`` joint positions, ``[J, 2]`` limits -> ``[...]`` per-frame margin.

    ``m_j = min(q_j - l_j, u_j - q_j) / (u_j - l_j)``, then the 5th percentile over joints
    (numpy ``linear``). Example: limits ``[-1, 1]`` x 3, ``q = [0, 0.5, 1.2]`` gives
    ``m = [0.5, 0.25, -0.1]``; sorted ``[-0.1, 0.25, 0.5]``, the 5th percentile sits at rank
    ``0.05 * 2 = 0.1``: ``-0.1 + 0.1 * 0.35 = -0.065``.
    """
    q = np.asarray(joint_pos_rad, np.float64)
    rng = np.asarray(joint_range_rad, np.float64)
    lo, hi = rng[:, 0], rng[:, 1]
    m = np.minimum(q - lo, hi - q) / (hi - lo)
    return np.percentile(m, MARGIN_PERCENTILE, axis=-1, method="linear")


# --------------------------------------------------------------------------- per rollout


@dataclasses.dataclass(frozen=True)
class RolloutMetrics:
    """Per-rollout metrics, each ``[N]``: success (bool), clip_idx (int) and ``ERROR_FIELDS``.

    Units: ``*_cm`` centimetres, ``*_deg`` degrees, ``linvel_*`` m/s, ``angvel_*`` rad/s,
    ``joint_limit_margin`` a fraction of the joint range. Missing velocity inputs are NaN.
    """

    success: np.ndarray
    clip_idx: np.ndarray
    pos_1s_cm: np.ndarray
    rot_1s_deg: np.ndarray
    pos_loc_cm: np.ndarray
    rot_loc_deg: np.ndarray
    linvel_1s: np.ndarray
    angvel_1s: np.ndarray
    linvel_loc: np.ndarray
    angvel_loc: np.ndarray
    joint_limit_margin: np.ndarray


def evaluate_rollouts(batch: RolloutBatch) -> RolloutMetrics:
    """Per-rollout metrics of a validated ``RolloutBatch`` (see the module docstring)."""
    v = batch.valid
    assert v is not None
    ssu = batch.steps_since_update
    n = v.shape[0]
    nan = np.full(n, np.nan)

    def interval(x: np.ndarray | None, scale: float = 1.0) -> np.ndarray:
        return nan.copy() if x is None else scale * interval_mean(x, ssu, v)

    def local(x: np.ndarray | None, scale: float = 1.0) -> np.ndarray:
        return nan.copy() if x is None else scale * step_mean(x, v)

    if batch.joint_limit_margin is not None:
        margin_frames = batch.joint_limit_margin
    else:
        assert batch.joint_pos_rad is not None and batch.joint_range_rad is not None
        margin_frames = joint_limit_margin_frames(batch.joint_pos_rad, batch.joint_range_rad)
    deg = 180.0 / np.pi
    return RolloutMetrics(
        success=success(batch.fallen, v),
        clip_idx=np.asarray(batch.clip_idx),
        pos_1s_cm=interval(batch.planning_pos_err_m, 100.0),
        rot_1s_deg=interval(batch.planning_rot_err_rad, deg),
        pos_loc_cm=local(batch.local_pos_err_m, 100.0),
        rot_loc_deg=local(batch.local_rot_err_rad, deg),
        linvel_1s=interval(batch.planning_linvel_err),
        angvel_1s=interval(batch.planning_angvel_err),
        linvel_loc=local(batch.local_linvel_err),
        angvel_loc=local(batch.local_angvel_err),
        joint_limit_margin=step_mean(margin_frames, v),
    )


# --------------------------------------------------------------------------- aggregation


def aggregate(per_rollout: RolloutMetrics) -> dict[str, float]:
    """Batch metrics: ``success_rate`` over all rollouts, ``ERROR_FIELDS`` over successes.

    Also ``num_rollouts`` and ``num_success``. Example: successes ``[True, False]`` with
    ``pos_1s_cm = [2, 1000]`` -> ``success_rate = 0.5``, ``pos_1s_cm = 2``.
    """
    ok = np.asarray(per_rollout.success, bool)
    out: dict[str, float] = {
        "num_rollouts": float(ok.size),
        "num_success": float(ok.sum()),
        "success_rate": float(ok.mean()) if ok.size else float("nan"),
    }
    for name in ERROR_FIELDS:
        x = np.asarray(getattr(per_rollout, name), np.float64)
        out[name] = float(x[ok].mean()) if ok.any() else float("nan")
    return out


def _select(per_rollout: RolloutMetrics, mask: np.ndarray) -> RolloutMetrics:
    return RolloutMetrics(
        **{
            f.name: np.asarray(getattr(per_rollout, f.name))[mask]
            for f in dataclasses.fields(per_rollout)
        }
    )


def per_clip_table(
    per_rollout: RolloutMetrics, clip_names: Sequence[str] | Mapping[int, str] | None = None
) -> list[dict[str, float | int | str]]:
    """One ``aggregate`` row per clip (sorted by clip index) with ``clip_idx`` and ``clip``.

    ``clip_names`` maps a clip index to its name (default ``"clip_<idx>"``).
    """
    clips = np.asarray(per_rollout.clip_idx)
    rows: list[dict[str, float | int | str]] = []
    for c in np.unique(clips):
        ci = int(c)
        if clip_names is None:
            name = f"clip_{ci}"
        elif isinstance(clip_names, Mapping):
            name = str(clip_names.get(ci, f"clip_{ci}"))
        else:
            name = str(clip_names[ci]) if 0 <= ci < len(clip_names) else f"clip_{ci}"
        row: dict[str, float | int | str] = {"clip_idx": ci, "clip": name}
        row.update(aggregate(_select(per_rollout, clips == c)))
        rows.append(row)
    return rows


def evaluate(batch: RolloutBatch) -> dict[str, float]:
    """``aggregate(evaluate_rollouts(batch))``."""
    return aggregate(evaluate_rollouts(batch))
