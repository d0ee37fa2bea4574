"""The paper's experiments as data (``SUITES``), and running one on policies and motions.

A suite is a tuple of ``SuiteRow`` s. A row names a *policy slot* (which policy: the
``--policy NAME=PATH`` name), a registry *env* (looked up in
``mjx_async.envs.registry.ENVS`` when the suite runs, so envs added later, such as
``sync_wsc`` / ``sync_wasc`` / ``async_ca``, are picked up without changing this file) and
evaluation overrides: the planner update rate, the time-index progression rate
(``rollout.EvalSettings.time_index_rate``). A row whose env is not registered or whose
slot has no policy is reported as *not available* with the reason; nothing else stops.

Suites (``SUITES``):

* ``table1``: TEACHER, Sync W.SC, Sync W.ASC, ASYNC-3PT from scratch, ASYNC-3PT, and the
  Decoupled / ASYNC-CA rows (Table I). TEACHER and Sync W.SC use information the others
  do not have; as in the paper their interval (``*_1s``) columns are shown as "/".
* ``table2``: ASYNC-3PT with and without the time index (Table II).
* ``replan``: ASYNC-3PT at plan update rates 0.5, 1, 2, 5, 10 Hz (error vs rate).
* ``speed``: ASYNC-3PT and ASYNC-CA with the reference's pace at 0.5x ... 1.5x: the clip,
  the planner's clock and the time index all run at the pace (``EnvConfig.pace``), plans
  at 2 Hz (speed and stride vs pace).
* ``ood``: the OOD post-training experiment (paper Sec. V-D, Fig. 5): ASYNC-CA zero-shot,
  ASYNC-CA post-trained with and without self-guidance, ASYNC-3PT zero-shot and
  post-trained (sparse reference only), and the synchronous baseline under asynchronous
  updates, on each motion set: success, drift ratio (``Pos_1s`` / ``Rot_1s`` over the
  post-trained ASYNC-CA row's, else ASYNC-CA zero-shot's, else the first available row's),
  the errors, the joint-limit margin and the lower-body metrics. A post-trained row names
  the slot it was post-trained from (``SuiteRow.post_from``): the report pairs them (the
  before / after table, the error distributions).

Every row runs on every motion set given (``--motions NAME=DIR``, or ``--motions-list
NAME=LIST`` with ``--motions-pool DIR``: the clips a list names, ``MotionList``;
repeatable); the ``ood`` suite is the one meant for several sets (``ood1``, ``ood2`` and,
to see forgetting, the original ``procedural`` set).

Policy slots: ``teacher``, ``sync`` (one synchronous tracker for W.SC and W.ASC),
``async3pt_scratch``, ``async3pt``, ``async3pt_no_time_index``, ``decoupled``,
``async_ca_no_estimator``, ``async_ca``, and the post-trained students of the ``ood``
suite ``async_ca_post_sg``, ``async_ca_post_nosg``, ``async3pt_post`` (``POST_SLOTS``). A
bare ``--policy PATH`` fills the rows of its own kind (a student run fills ``async3pt``, a
teacher run ``teacher``, a post-trained student the zero-shot slot of its env, ...; the
post-trained slots are only filled by name); a scripted policy (``hold``, ``replay``) or
one of unknown kind fills every row.

The env config of a row is the policy run's saved env config when the run was trained
on the row's env, else the registry default; then ``--set env.FIELD=VALUE`` overrides,
then the row's overrides. Domain randomization is always off in evaluation.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import ConfigError, MotionError
from mjx_async.eval import gait
from mjx_async.eval import metrics as mt
from mjx_async.eval.plots import interval_error_curve
from mjx_async.eval.policies import EvalPolicy, PolicyLoadError, load_policy_spec


@dataclasses.dataclass(frozen=True)
class SuiteRow:
    """One row of a suite.

    Attributes:
      label: the paper's name of the row.
      slot: policy slot (``--policy SLOT=PATH``).
      env: registry env name.
      update_rate_hz: planner update rate override (``None``: the config's).
      time_index_rate: progression rate of the observed time index alone (the planner's
        clock unchanged).
      pace: the reference's pace (``EnvConfig.pace``): the clip, the planner's clock and the
        time index all run at it (``None``: 1, the env's own clock).
      reference_only: interval metrics are not meaningful (shown as "/").
      x: the sweep value of this row (rate), ``None`` outside sweeps.
      post_from: for a post-trained row, the slot of the zero-shot policy it was
        post-trained from (the report pairs the two rows); ``None`` otherwise.
      group: the policy family the plots colour alike (``"ASYNC-CA"``); ``None``: the
        label.
    """

    label: str
    slot: str
    env: str
    update_rate_hz: float | None = None
    time_index_rate: float = 1.0
    pace: float | None = None
    reference_only: bool = False
    x: float | None = None
    post_from: str | None = None
    group: str | None = None


@dataclasses.dataclass(frozen=True)
class Suite:
    """A named experiment: rows and the table columns shown (``report.COLUMNS`` keys).

    ``ratio_slots``: the slots whose row is the drift ratios' reference on a motion set,
    in order of preference (the first that ran; else the set's first available row).
    """

    name: str
    title: str
    rows: tuple[SuiteRow, ...]
    columns: tuple[str, ...]
    x_label: str | None = None
    ratio_slots: tuple[str, ...] = ("async_ca",)


#: Table I: success and every error (``metrics.ERROR_FIELDS``).
TABLE1_COLUMNS: tuple[str, ...] = ("success_rate", *mt.ERROR_FIELDS)
#: Success and the asynchronous-interval errors (Table II, the re-planning rates).
INTERVAL_COLUMNS: tuple[str, ...] = ("success_rate", *mt.INTERVAL_FIELDS)
#: Success, robot and reference speed and stride, and Pos_1s (the speed suite).
SPEED_COLUMNS: tuple[str, ...] = ("success_rate", *mt.GAIT_FIELDS, "pos_1s_cm")
#: Success, drift ratios, the errors they divide, the margin and the lower body (OOD).
OOD_COLUMNS: tuple[str, ...] = (
    "success_rate",
    *mt.RATIO_FIELDS,
    "pos_1s_cm",
    "rot_1s_deg",
    "joint_limit_margin",
    *mt.LOWER_BODY_FIELDS,
)
REPLAN_RATES_HZ = (0.5, 1.0, 2.0, 5.0, 10.0)
SPEED_RATES = (0.5, 0.75, 1.0, 1.25, 1.5)
#: Plan update rate of the ``speed`` suite: a plan spans ``H tau`` = 1 s of the clip, so
#: at 1 Hz a pace above 1 runs out of plan before the next one arrives (the index
#: saturates after ``1 / pace`` s) and no speed above 1x can show; at 2 Hz up to pace 2 fits.
SPEED_UPDATE_RATE_HZ = 2.0
#: The speed suite's policies: (label, slot, env).
SPEED_POLICIES = (("ASYNC-3PT", "async3pt", "async3pt"), ("ASYNC-CA", "async_ca", "async_ca"))
#: Slots of the ``ood`` suite's post-trained students (``train post``): ASYNC-CA with and
#: without self-guidance (``lambda_act`` / ``lambda_fk`` 0), ASYNC-3PT (sparse reference).
POST_SLOTS: tuple[str, ...] = ("async_ca_post_sg", "async_ca_post_nosg", "async3pt_post")
#: The row every ``ood`` figure normalises the interval errors to (paper Fig. 5b).
OOD_REFERENCE_SLOT = "async_ca_post_sg"


def post_slot(env_name: str | None, name: str = "") -> str:
    """The ``ood`` suite slot of a post-trained student by its env (the ``env`` of its
    run or export metadata) and file name: ASYNC-CA (``async_ca``) is
    ``async_ca_post_nosg`` when the name says ``nosg`` (the ablation without
    self-guidance, e.g. ``student_ca_post_nosg.npz``), else ``async_ca_post_sg``;
    anything else ``async3pt_post``. An export does not record whether self-guidance was
    on (its run's ``config.json`` does: ``lambda_act`` and ``lambda_fk`` both 0 is the
    ablation), so its name must say it."""
    if env_name == "async_ca":
        flat = name.lower().replace("-", "_")
        return "async_ca_post_nosg" if "nosg" in flat or "no_sg" in flat else "async_ca_post_sg"
    return "async3pt_post"


def _suites() -> dict[str, Suite]:
    table1 = Suite(
        "table1",
        "Table I: controller designs under synchronous and asynchronous execution",
        (
            SuiteRow("TEACHER", "teacher", "teacher", reference_only=True),
            SuiteRow("Sync W.SC", "sync", "sync_wsc", reference_only=True),
            SuiteRow("Sync W.ASC", "sync", "sync_wasc"),
            SuiteRow("ASYNC-3PT from scratch", "async3pt_scratch", "async3pt"),
            SuiteRow("ASYNC-3PT", "async3pt", "async3pt"),
            SuiteRow("Decoupled", "decoupled", "decoupled"),
            SuiteRow("ASYNC-CA w.o. estimator", "async_ca_no_estimator", "async_ca"),
            SuiteRow("ASYNC-CA", "async_ca", "async_ca"),
        ),
        TABLE1_COLUMNS,
    )
    table2 = Suite(
        "table2",
        "Table II: ablation of time-indexed conditioning",
        (
            SuiteRow("w/o time index", "async3pt_no_time_index", "async3pt_no_time_index"),
            SuiteRow("w/ time index", "async3pt", "async3pt"),
        ),
        INTERVAL_COLUMNS,
    )
    replan = Suite(
        "replan",
        "Asynchronous tracking error vs re-planning frequency",
        tuple(
            SuiteRow(f"{r:g} Hz", "async3pt", "async3pt", update_rate_hz=r, x=r)
            for r in REPLAN_RATES_HZ
        ),
        INTERVAL_COLUMNS,
        x_label="plan update rate (Hz)",
    )
    speed = Suite(
        "speed",
        "Inference-time speed modulation by the time-index progression rate",
        tuple(
            SuiteRow(f"{label} {r:g}x", slot, env, update_rate_hz=SPEED_UPDATE_RATE_HZ, pace=r, x=r)
            for label, slot, env in SPEED_POLICIES
            for r in SPEED_RATES
        ),
        SPEED_COLUMNS,
        x_label="pace (time-index progression rate)",
    )
    ca, pt = "ASYNC-CA", "ASYNC-3PT"
    ood = Suite(
        "ood",
        "OOD post-training: success, drift ratio, joint-limit margin and lower body",
        (
            SuiteRow(f"{ca} zero-shot", "async_ca", "async_ca", group=ca),
            SuiteRow(
                f"{ca} post-trained w. SG",
                "async_ca_post_sg",
                "async_ca",
                post_from="async_ca",
                group=ca,
            ),
            SuiteRow(
                f"{ca} post-trained w.o. SG",
                "async_ca_post_nosg",
                "async_ca",
                post_from="async_ca",
                group=ca,
            ),
            SuiteRow(f"{pt} zero-shot", "async3pt", "async3pt", group=pt),
            SuiteRow(
                f"{pt} post-trained", "async3pt_post", "async3pt", post_from="async3pt", group=pt
            ),
            SuiteRow("Baseline (Sync W.ASC)", "sync", "sync_wasc", group="Baseline"),
        ),
        OOD_COLUMNS,
        ratio_slots=(OOD_REFERENCE_SLOT, "async_ca"),
    )
    return {s.name: s for s in (table1, table2, replan, speed, ood)}


SUITES: dict[str, Suite] = _suites()


def get_suite(name: str) -> Suite:
    if name not in SUITES:
        raise ConfigError(f"unknown suite {name!r}; choose from {sorted(SUITES)}")
    return SUITES[name]


# --------------------------------------------------------------------------- results


@dataclasses.dataclass
class RowResult:
    """One evaluated (or unavailable) row on one motion set.

    Attributes:
      row: the ``SuiteRow``. motion_set: its name.
      available: whether it ran; reason: why not.
      policy: the policy's source. env_name: the env.
      record: the ``rollout.EvalRecord`` (``None`` if not available).
      per_rollout: ``metrics.RolloutMetrics``. aggregate: ``metrics.aggregate`` plus
        ``speed_mps`` / ``stride_m`` / ``ref_*`` / ``*_ratio`` extras.
      per_clip: ``metrics.per_clip_table`` rows (plus ``fail_step``).
      seconds: wall time of the evaluation.
      clip_names / success: each rollout's clip and whether it succeeded; interval_curve:
        ``plots.interval_error_curve`` of the record. They are what the report needs
        beside ``aggregate`` and ``per_clip``, so a row restored from a report folder
        (``eval --resume``, ``record`` None) is reported like one just evaluated.
      interval_errors: ``interval_error_samples`` of the record: one ``Pos_1s`` /
        ``Rot_1s`` value per asynchronous interval of the successful rollouts, with its
        clip (the error distributions of the ``ood`` report); ``None`` for a row saved
        before they were kept.
    """

    row: SuiteRow
    motion_set: str
    available: bool
    reason: str = ""
    policy: str = ""
    env_name: str = ""
    record: Any = None
    per_rollout: Any = None
    aggregate: dict[str, float] = dataclasses.field(default_factory=dict)
    per_clip: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    seconds: float = 0.0
    clip_names: tuple[str, ...] = ()
    success: Any = None
    interval_curve: Any = None
    interval_errors: dict[str, list[Any]] | None = None

    @property
    def label(self) -> str:
        return self.row.label


@dataclasses.dataclass
class SuiteResult:
    suite: Suite
    rows: list[RowResult]
    motion_sets: dict[str, str]
    settings: Any
    rows_total: int | None = None


def summarize_record(record: Any) -> tuple[Any, dict[str, float], list[dict[str, Any]]]:
    """``(per_rollout, aggregate, per_clip)`` of an ``EvalRecord``, with speed and stride.

    ``speed_mps`` / ``stride_m`` (robot) and ``ref_speed_mps`` / ``ref_stride_m`` (the
    reference over the same steps) and the lower-body metrics (``eval.lower_body``:
    ``foot_roll_deg``, ``knee_valgus_cm``, ``foot_slip_mps``, ``joint_margin_min_rad``) are
    means over successful rollouts, like the errors.
    """
    per = mt.evaluate_rollouts(record.rollout_batch())
    agg = mt.aggregate(per)
    valid, dt, ok = record.valid, record.control_dt_s, np.asarray(per.success, bool)
    f = record.fields
    extra = {
        "speed_mps": gait.horizontal_speed(f["robot.root_pose_w"][..., :3], valid, dt),
        "ref_speed_mps": gait.horizontal_speed(f["ref.root_pos_w"], valid, dt),
        "stride_m": gait.stride_length(f["robot.foot_pos_w"], valid),
        "ref_stride_m": gait.stride_length(f["ref.foot_pos_w"], valid),
    }
    from mjx_async.eval.lower_body import lower_body_metrics

    extra.update(lower_body_metrics(record))  # foot roll, knee valgus, slip, min margin

    def mean_ok(x: np.ndarray, mask: np.ndarray) -> float:
        x = x[mask]
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else float("nan")

    for k, v in extra.items():
        agg[k] = mean_ok(v, ok)
    fail = record.fail_step
    rows = mt.per_clip_table(
        per, dict(zip(record.clip_idx.tolist(), record.clip_names, strict=True))
    )
    for r in rows:
        sel = record.clip_idx == r["clip_idx"]
        r["fail_step"] = int(fail[sel][0])
        r["steps"] = int(record.steps[sel][0])
        for k, v in extra.items():
            r[k] = mean_ok(v, sel & ok)
    return per, agg, rows


#: Decimals kept of each interval error sample (cm, deg) in a report's saved rows.
SAMPLE_DECIMALS = 2


def interval_error_samples(record: Any, success: np.ndarray) -> dict[str, list[Any]]:
    """Every asynchronous interval of the successful rollouts of ``record``: ``{"clip":
    [names], "pos_1s_cm": [...], "rot_1s_deg": [...]}``, one entry per interval (its mean
    planning-frame error over its valid steps, as ``Pos_1s`` / ``Rot_1s`` average them
    per rollout; ``SAMPLE_DECIMALS`` decimals)."""
    batch = record.rollout_batch()
    ok = np.asarray(success, bool)
    names: list[str] = []
    pos: list[float] = []
    rot: list[float] = []
    for i in np.flatnonzero(ok):
        sel = slice(i, i + 1)
        ids = mt.interval_ids(batch.steps_since_update[sel], batch.valid[sel])[0]
        keep = ids >= 0
        if not keep.any():
            continue
        k = ids[keep]
        counts = np.bincount(k)
        for err, scale, out in (
            (batch.planning_pos_err_m, 100.0, pos),
            (batch.planning_rot_err_rad, 180.0 / np.pi, rot),
        ):
            e = np.asarray(err[i], np.float64)
            e = e.mean(axis=-1) if e.ndim > 1 else e
            means = np.bincount(k, weights=e[keep]) / np.maximum(counts, 1)
            out.extend(np.round(scale * means[counts > 0], SAMPLE_DECIMALS).tolist())
        names.extend([str(record.clip_names[i])] * int((counts > 0).sum()))
    return {"clip": names, "pos_1s_cm": pos, "rot_1s_deg": rot}


def _env_entries() -> Mapping[str, Any]:
    from mjx_async.envs.registry import ENVS

    return ENVS


def row_env_config(row: SuiteRow, policy: EvalPolicy, env_sets: Sequence[str] = ()) -> Any:
    """The ``EnvConfig`` a row evaluates in (see the module docstring)."""
    from mjx_async.envs.registry import get_config
    from mjx_async.train.presets import apply_overrides

    if policy.env_config is not None and policy.env_name == row.env:
        cfg = policy.env_config
    else:
        cfg = get_config(row.env)
    if env_sets:
        _, cfg = apply_overrides(None, cfg, list(env_sets))  # type: ignore[arg-type]
    if row.update_rate_hz is not None:
        cfg = dataclasses.replace(
            cfg, planner=dataclasses.replace(cfg.planner, update_rate_hz=row.update_rate_hz)
        )
    if row.pace is not None and not cfg.pace.enabled:
        # One paced env for every pace of a sweep: the evaluation fixes each row's pace.
        from mjx_async.envs.config import PaceConfig

        lo, hi = min(*SPEED_RATES, row.pace), max(*SPEED_RATES, row.pace)
        cfg = dataclasses.replace(cfg, pace=PaceConfig(low=lo, high=hi))
    if getattr(cfg, "domain_rand", None) is not None and cfg.domain_rand.enabled:
        cfg = dataclasses.replace(
            cfg, domain_rand=dataclasses.replace(cfg.domain_rand, enabled=False)
        )
    return cfg


def check_env_sets(env_sets: Sequence[str], suite: Suite | None = None) -> None:
    """``--set`` values must be ``env.FIELD=VALUE`` (evaluation changes only the env);
    with ``suite``, they must also apply (a known field, a valid value) to the default
    config of at least one registered env of its rows, else ``ConfigError`` naming the
    field, before anything is evaluated (a value that fits some rows' envs but not
    others' leaves those rows not available, with the reason)."""
    for s in env_sets:
        if not s.startswith("env.") or "=" not in s:
            raise ConfigError(
                f"--set {s!r}: evaluation overrides env fields only, as env.FIELD=VALUE "
                "(e.g. env.planner.drop_prob=0.1)"
            )
    if suite is None or not env_sets:
        return
    from mjx_async.envs.registry import get_config
    from mjx_async.train.presets import apply_overrides

    registry = _env_entries()
    errors: list[ConfigError] = []
    for env in dict.fromkeys(r.env for r in suite.rows if r.env in registry):
        try:
            apply_overrides(None, get_config(env), list(env_sets))  # type: ignore[arg-type]
            return
        except ConfigError as e:
            errors.append(e)
    if errors:
        raise errors[0]


def select_policy(
    row: SuiteRow, named: Mapping[str, EvalPolicy], default: EvalPolicy | None
) -> tuple[EvalPolicy | None, str]:
    """The policy of a row's slot, or ``(None, reason)``."""
    if row.slot in named:
        return named[row.slot], ""
    if default is not None and (default.kind is None or default.kind == row.slot):
        return default, ""
    if default is not None:
        return None, (
            f"no policy for slot '{row.slot}' (the given policy is a '{default.kind}'; "
            f"pass --policy {row.slot}=PATH)"
        )
    return None, f"no policy for slot '{row.slot}' (pass --policy {row.slot}=PATH)"


def run_suite(
    suite: Suite,
    named: Mapping[str, str],
    default: str | None,
    motion_sets: Mapping[str, MotionSource],
    settings: Any,
    *,
    env_sets: Sequence[str] = (),
    progress: Callable[[str], None] | None = print,
    on_row: Callable[[SuiteResult], None] | None = None,
    finished: Mapping[str, Sequence[RowResult]] | None = None,
    npz_forward: str = "numpy",
    guidance: Mapping[str, Sequence[str | os.PathLike[str]]] | None = None,
) -> SuiteResult:
    """Evaluate every row of ``suite`` on every motion set.

    A row is evaluated on all motion sets at once: their clips (the first
    ``settings.max_clips`` of each) join one bank, each clip keyed by its index in its own
    set, and the record is split back per set. So a row compiles once, not once per set;
    the sets' rollouts then run in batches of ``min(num_envs, all clips)``.

    Args:
      suite: the ``Suite``.
      named: slot -> policy spec (``policies.load_policy_spec``).
      default: the bare policy spec, or ``None``.
      motion_sets: name -> folder of internal npz clips, or a ``MotionList`` (the clips a
        list names in a pool folder).
      settings: ``rollout.EvalSettings`` (a row's ``time_index_rate`` / ``update_rate_hz``
        replace its own).
      env_sets: ``env.FIELD=VALUE`` overrides of every row's env config.
      progress: called with one line per row and motion set (``None``: silent).
      on_row: called after each row, available or not, with the ``SuiteResult`` of the
        rows so far (``rows_total`` says how many there will be), e.g. a
        ``report.ReportWriter.update`` that writes finished rows as they come.
      finished: row label -> its results from an earlier run of the same evaluation
        (``report.ReportWriter.load_finished``); a row whose results cover every motion
        set is taken from there instead of being evaluated again.
      npz_forward: how exported npz policies run (``policies.npz_policy``): ``"numpy"``
        on the host, ``"jax"`` traced into the rollout.
      guidance: motion set -> folders of ``mpc complete`` files, for the rows whose env
        reads guidance (ASYNC-CA, Decoupled): each such row reads the files of its plan
        rate for every set; without guidance for every set the row is not available.

    Returns:
      a ``SuiteResult`` (unavailable rows included, with their reason), one result per
      motion set and row, grouped by motion set in the order given.

    Raises:
      PolicyLoadError: a policy spec that cannot be loaded at all.
      MotionError: a motion folder that cannot be loaded.
    """
    check_env_sets(env_sets, suite)
    say = progress or (lambda _: None)
    loaded = {slot: load_policy_spec(spec, npz_forward) for slot, spec in named.items()}
    unknown = sorted(set(loaded) - {r.slot for s in SUITES.values() for r in s.rows})
    if unknown:
        raise ConfigError(
            f"--policy: unknown slot(s) {unknown}; slots of suite {suite.name}: "
            f"{sorted({r.slot for r in suite.rows})}"
        )
    default_policy = load_policy_spec(default, npz_forward) if default is not None else None
    joint = _JointSets.load(motion_sets, settings.max_clips)
    envs: dict[tuple[str, str], Any] = {}
    evaluator: dict[str, Any] = {}  # the one compiled evaluation kept: "key", "ev"
    done: list[RowResult] = []
    sets = {k: str(v) for k, v in motion_sets.items()}
    total = len(motion_sets) * len(suite.rows)

    def in_set_order() -> list[RowResult]:
        order = {name: i for i, name in enumerate(motion_sets)}
        rows = {id(r): i for i, r in enumerate(suite.rows)}
        return sorted(done, key=lambda r: (order[r.motion_set], rows[id(r.row)]))

    kept = dict(finished or {})
    for row in suite.rows:
        old = {r.motion_set: r for r in kept.get(row.label, ())}
        if set(motion_sets) <= set(old):
            say(f"[{suite.name}] {row.label}: kept from the report being resumed")
            done.extend(dataclasses.replace(old[name], row=row) for name in motion_sets)
        else:
            done.extend(
                _run_row(
                    suite,
                    row,
                    joint,
                    loaded,
                    default_policy,
                    settings,
                    env_sets,
                    envs,
                    evaluator,
                    say,
                    guidance or {},
                )
            )
        if on_row is not None:
            results = in_set_order()
            add_drift_ratios(results, suite.ratio_slots)
            on_row(SuiteResult(suite, results, sets, settings, rows_total=total))
    if evaluator:
        evaluator.clear()
        release_compiled()
    results = in_set_order()
    add_drift_ratios(results, suite.ratio_slots)
    return SuiteResult(suite, results, sets, settings, rows_total=total)


@dataclasses.dataclass
class _JointSets:
    """The motion sets of a suite as one bank: ``set_of[i]`` / ``index_in_set[i]`` /
    ``names[i]`` of bank clip ``i`` (clips are renamed ``SET/NAME`` in the bank, so that
    two sets may hold clips of the same name)."""

    bank: Any
    set_names: tuple[str, ...]
    set_of: np.ndarray
    index_in_set: np.ndarray
    names: tuple[str, ...]

    @classmethod
    def load(cls, motion_sets: Mapping[str, MotionSource], max_clips: int | None) -> _JointSets:
        from mjx_async.motion.bank import MotionBank
        from mjx_async.motion.io import load_motion_dir

        clips, set_of, index, names = [], [], [], []
        for k, (set_name, folder) in enumerate(motion_sets.items()):
            if isinstance(folder, MotionList):
                loaded = folder.load(max_clips)
            else:
                loaded = list(load_motion_dir(folder))[:max_clips]
            for i, clip in enumerate(loaded):
                clips.append(dataclasses.replace(clip, name=f"{set_name}/{clip.name}"))
                set_of.append(k)
                index.append(i)
                names.append(clip.name)
        return cls(
            MotionBank.from_clips(clips),
            tuple(motion_sets),
            np.asarray(set_of, np.int64),
            np.asarray(index, np.int64),
            tuple(names),
        )


def _run_row(
    suite: Suite,
    row: SuiteRow,
    joint: _JointSets,
    loaded: Mapping[str, EvalPolicy],
    default_policy: EvalPolicy | None,
    settings: Any,
    env_sets: Sequence[str],
    envs: dict[tuple[str, str], Any],
    evaluator: dict[str, Any],
    say: Callable[[str], None],
    guidance: Mapping[str, Sequence[str | os.PathLike[str]]] = {},
) -> list[RowResult]:
    """Evaluate one row on every motion set at once; one ``RowResult`` per set.

    A row whose env reads guidance gets the ``guidance`` files of its update rate for every
    motion set (its env is built at that rate), or is not available.

    ``envs`` caches the envs of the suite; ``evaluator`` holds the last compiled
    evaluation, reused by the next row when only the row's rates differ (the time-index
    rate and the plan update rate are arguments of the compiled program, so a ``replan``
    or ``speed`` sweep compiles once) or when the row's policy shares its program
    (``Evaluator.shares_program``: exports of one architecture traced with
    ``--npz-forward jax`` take their arrays as an argument, so table I's from-scratch and
    ASYNC-3PT rows compile once; the Sync student has no time index, another
    architecture), and released (``release_compiled``) when a row needs another one.
    """
    from mjx_async.envs.guidance import config_uses_guidance
    from mjx_async.envs.registry import make_env
    from mjx_async.eval.rollout import Evaluator

    def unavailable(reason: str, policy: str = "") -> list[RowResult]:
        out = []
        for name in joint.set_names:
            say(f"[{suite.name}] {row.label} ({name}): not available: {reason}")
            out.append(RowResult(row, name, False, reason=reason, policy=policy, env_name=row.env))
        return out

    registry = _env_entries()
    if row.env not in registry:
        return unavailable(f"env '{row.env}' is not in the registry (known: {sorted(registry)})")
    policy, why = select_policy(row, loaded, default_policy)
    if policy is None:
        return unavailable(why)
    t0 = time.perf_counter()
    try:
        # The env without the row's update rate: the evaluation takes the rate itself.
        cfg = row_env_config(dataclasses.replace(row, update_rate_hz=None), policy, env_sets)
        guide = None
        if config_uses_guidance(cfg):
            missing = [s for s in joint.set_names if s not in guidance]
            if missing:
                return unavailable(
                    f"its env reads MPC guidance: pass --guidance NAME=DIR for motion set(s) "
                    f"{missing} (`mjx-async mpc complete --motions SET --update-rate R --out "
                    "DIR`)",
                    policy.source,
                )
            if row.update_rate_hz is not None:  # the guidance was completed at one rate
                cfg = dataclasses.replace(
                    cfg,
                    planner=dataclasses.replace(cfg.planner, update_rate_hz=row.update_rate_hz),
                )
            guide = (repr(sorted(guidance.items())), cfg.planner.update_rate_hz)
        env_key = (row.env, repr(cfg), guide)
        if env_key not in envs:
            bank_guidance = None
            if guide is not None:
                from mjx_async.envs.guidance import load_guidance_for

                bank_guidance = load_guidance_for(
                    {s: list(guidance[s]) for s in joint.set_names}, joint.bank, cfg
                )
            envs[env_key] = make_env(row.env, joint.bank, cfg, guidance=bank_guidance)
        ev_key = (env_key, settings)
        ev = evaluator.get("ev") if evaluator.get("key") == ev_key else None
        if ev is None or not ev.shares_program(policy):
            if evaluator:
                evaluator.clear()
                release_compiled()
            ev = evaluator["ev"] = Evaluator(
                envs[env_key],
                policy,
                settings,
                clip_ids=np.arange(len(joint.names)),
                key_ids=joint.index_in_set,
            )
            evaluator["key"] = ev_key
        sets = ", ".join(joint.set_names)
        say(f"[{suite.name}] {row.label} ({sets}): evaluating {policy.source} ...")
        record = ev.run(
            time_index_rate=row.time_index_rate,
            update_rate_hz=row.update_rate_hz,
            pace=row.pace,
            progress=lambda line: say(f"[{suite.name}] {row.label}: {line}"),
            policy=policy,
        )
    except (PolicyLoadError, ConfigError) as e:
        return unavailable(str(e), policy.source)
    seconds = time.perf_counter() - t0
    out = []
    for k, name in enumerate(joint.set_names):
        sel = np.flatnonzero(joint.set_of == k)
        res = RowResult(
            row=row, motion_set=name, available=True, env_name=row.env, policy=policy.source
        )
        res.record = record.subset(sel, joint.index_in_set[sel], tuple(joint.names[i] for i in sel))
        res.per_rollout, res.aggregate, res.per_clip = summarize_record(res.record)
        res.seconds = seconds
        res.clip_names = tuple(res.record.clip_names)
        res.success = np.asarray(res.per_rollout.success, bool)
        res.interval_curve = interval_error_curve(res.record, res.success)
        res.interval_errors = interval_error_samples(res.record, res.success)
        a = res.aggregate
        say(
            f"[{suite.name}] {row.label} ({name}): success {100 * a['success_rate']:.1f}%"
            f", Pos_1s {a['pos_1s_cm']:.2f} cm, Rot_1s {a['rot_1s_deg']:.2f} deg "
            f"({seconds:.1f} s for all sets)"
        )
        out.append(res)
    return out


def release_compiled() -> None:
    """Drop JAX's compiled executables once a row needs another evaluation.

    XLA:CPU keeps each executable's code in its own memory mappings. Held for a whole
    suite, one compile per row ran them out (``LLVM ERROR: Unable to allocate section
    memory`` in row 12 of a 15-row ``replan`` on CPU, with memory to spare),
    so the compiled code of an evaluation no later row reuses is released. The persistent
    compilation cache on disk is kept.
    """
    import gc

    import jax

    gc.collect()
    jax.clear_caches()


def add_drift_ratios(results: list[RowResult], ratio_slots: Sequence[str] = ("async_ca",)) -> None:
    """``pos_1s_ratio`` / ``rot_1s_ratio`` of each available row against the reference row
    of its motion set: the first of ``ratio_slots`` (the suite's) that ran, else the first
    available row; ``ratio_reference`` names it. Run over all of a report's rows whenever
    one is added or read back (a row saved before its set's reference existed holds a
    stale ratio)."""
    by_set: dict[str, list[RowResult]] = {}
    for r in results:
        by_set.setdefault(r.motion_set, []).append(r)
    for rows in by_set.values():
        ok = [r for r in rows if r.available]
        if not ok:
            continue
        preferred = [r for slot in ratio_slots for r in ok if r.row.slot == slot]
        ref = preferred[0] if preferred else ok[0]
        for r in ok:
            for m in ("pos_1s", "rot_1s"):
                unit = "cm" if m == "pos_1s" else "deg"
                r.aggregate[f"{m}_ratio"] = gait.drift_ratio(
                    r.aggregate[f"{m}_{unit}"], ref.aggregate[f"{m}_{unit}"]
                )
            r.aggregate["ratio_reference"] = ref.row.label  # type: ignore[assignment]


# --------------------------------------------------------------------------- motions


DEFAULT_EVAL_CLIPS = 8


def default_motions(out_dir: str | os.PathLike[str], num_clips: int = DEFAULT_EVAL_CLIPS) -> Path:
    """The built-in procedural set (``generate_default_set``) in ``out_dir`` (resumable)."""
    from mjx_async.motion.procedural import generate_default_set

    out = Path(out_dir)
    generate_default_set(out, num_clips=num_clips, seed=0, progress=True)
    return out


def parse_motion_args(specs: Sequence[str]) -> dict[str, str]:
    """``--motions`` values -> ``{set name: folder}`` (``NAME=DIR`` or a bare ``DIR``,
    named after the folder)."""
    out: dict[str, str] = {}
    for spec in specs:
        name, sep, rest = spec.partition("=")
        if sep and name and os.sep not in name:
            key, folder = name, rest
        else:
            key, folder = Path(spec).name or spec, spec
        if key in out:
            raise ConfigError(f"--motions: set name {key!r} is given twice")
        if not Path(folder).is_dir():
            raise MotionError(f"--motions {spec}: {folder} is not a folder")
        out[key] = folder
    return out


#: Largest clip list read (bytes): a list names clips, it is never large.
MAX_LIST_BYTES = 1 << 20


def load_clip_list(path: str | os.PathLike[str]) -> tuple[str, ...]:
    """The clip names of a list file, in its order: a CSV with a ``clip`` column (such as
    ``select-ood``'s ``ood1.csv``), a JSON object whose ``clips`` are names or objects with
    a ``clip`` (``ood1.json``) or a JSON array of names, or a text file of one name a line
    (``#`` comments and blank lines skipped).

    Raises:
      MotionError: naming the list, when it cannot be read, names no clip, or names one
        twice.
    """
    import csv
    import io
    import json

    path = Path(path)
    where = f"--motions-list {path}"
    try:
        if path.stat().st_size > MAX_LIST_BYTES:
            raise MotionError(f"{where}: over {MAX_LIST_BYTES} bytes, not a clip list")
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise MotionError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MotionError(f"{where}: cannot read it ({e})") from None
    suffix = path.suffix.lower()
    names: list[str] = []
    if suffix == ".csv":
        reader = csv.DictReader(io.StringIO(text))
        if "clip" not in (reader.fieldnames or ()):
            raise MotionError(
                f"{where}: a CSV list needs a 'clip' column (its header: {reader.fieldnames})"
            )
        names = [str(r["clip"] or "").strip() for r in reader]
    elif suffix == ".json":
        try:
            doc = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise MotionError(f"{where}: not valid JSON ({e})") from None
        items = doc.get("clips") if isinstance(doc, dict) else doc
        if not isinstance(items, list):
            raise MotionError(f"{where}: a JSON list is an array of names or has 'clips'")
        for item in items:
            name = item.get("clip") if isinstance(item, dict) else item
            if not isinstance(name, str):
                raise MotionError(f"{where}: {item!r} is not a clip name")
            names.append(name.strip())
    else:
        for line in text.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                names.append(line)
    if any(not n for n in names):
        raise MotionError(f"{where}: an entry has an empty clip name")
    if not names:
        raise MotionError(f"{where}: names no clip")
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise MotionError(f"{where}: clip {n!r} is named twice")
        seen.add(n)
    return tuple(names)


@dataclasses.dataclass(frozen=True)
class MotionList:
    """A motion set given as a list of clip names (``--motions-list``): the clips of the
    pool folders (``--motions-pool``) that the list names, in the list's order.

    Attributes:
      list_path: the list file. names: its clip names. files: the clip file of each.
      pools: the folders searched.
    """

    list_path: Path
    names: tuple[str, ...]
    files: tuple[Path, ...]
    pools: tuple[Path, ...]

    def __str__(self) -> str:
        pools = ", ".join(str(p) for p in self.pools)
        return f"{self.list_path} ({len(self.names)} clips of {pools})"

    def load(self, max_clips: int | None = None) -> list[Any]:
        """The first ``max_clips`` clips (``MotionClip``), each checked to carry its
        listed name (``MotionError`` naming the list, the clip and the file if not)."""
        from mjx_async.motion.clip import load_clip

        out = []
        for name, f in list(zip(self.names, self.files, strict=True))[:max_clips]:
            clip = load_clip(f)
            if clip.name != name:
                raise MotionError(
                    f"--motions-list {self.list_path}: clip {name!r} is {f}, which holds the "
                    f"clip {clip.name!r}"
                )
            out.append(clip)
        return out


#: What a motion set is given as: a folder of internal npz clips, or a ``MotionList``.
MotionSource = str | os.PathLike[str] | MotionList


def find_listed_clips(
    list_path: str | os.PathLike[str], pools: Sequence[str | os.PathLike[str]]
) -> MotionList:
    """The ``MotionList`` of a list file, each of its clips found in exactly one pool
    folder as ``motion.io.clip_file_name(name)`` (or ``NAME.npz``).

    Raises:
      MotionError: naming the list and the clip, for a clip no pool holds or two pools
        hold; or a pool that is not a folder; or a list that cannot be read.
    """
    from mjx_async.motion.io import clip_file_name

    list_path = Path(list_path)
    folders = tuple(Path(p) for p in pools)
    if not folders:
        raise MotionError(
            f"--motions-list {list_path}: give the folder of the clips it names with "
            "--motions-pool DIR (e.g. the clips imported with `mjx-async motions import`)"
        )
    for p in folders:
        if not p.is_dir():
            raise MotionError(f"--motions-pool {p}: not a folder")
    names = load_clip_list(list_path)
    files: list[Path] = []
    for name in names:
        stems = dict.fromkeys((clip_file_name(name), f"{name}.npz"))
        hits = [p / s for p in folders for s in stems if (p / s).is_file()]
        if not hits:
            where = ", ".join(str(p) for p in folders)
            raise MotionError(
                f"--motions-list {list_path}: clip {name!r} is not in the pool ({where} "
                f"holds no {next(iter(stems))})"
            )
        if len({h.parent for h in hits}) > 1:
            raise MotionError(
                f"--motions-list {list_path}: clip {name!r} is in two pools: {hits[0]} and "
                f"{hits[1]}"
            )
        files.append(hits[0])
    return MotionList(list_path, names, tuple(files), folders)


def parse_motion_lists(
    specs: Sequence[str], pools: Sequence[str | os.PathLike[str]]
) -> dict[str, MotionList]:
    """``--motions-list [NAME=]LIST`` values -> ``{set name: MotionList}`` (a bare LIST
    is named after its file, ``ood1.csv`` -> ``ood1``); every clip is looked up in
    ``pools`` here, before anything is evaluated or written (``find_listed_clips``)."""
    out: dict[str, MotionList] = {}
    for spec in specs:
        name, sep, rest = spec.partition("=")
        if sep and name and os.sep not in name:
            key, path = name, rest
        else:
            key, path = Path(spec).stem or spec, spec
        if key in out:
            raise ConfigError(f"--motions-list: set name {key!r} is given twice")
        out[key] = find_listed_clips(path, pools)
    return out
