"""Evaluation pieces without an env: gait statistics, the record -> metrics plumbing, the
suites as data, policy / motion argument parsing and the markdown / CSV report, all
against hand-computed values."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mjx_async.errors import ConfigError, MotionError
from mjx_async.eval import gait, plots, report
from mjx_async.eval import metrics as mt
from mjx_async.eval.policies import EvalPolicy, hold_policy, parse_policy_args
from mjx_async.eval.rollout import METRIC_KEYS, EvalRecord, EvalSettings
from mjx_async.eval.suites import (
    SUITES,
    RowResult,
    SuiteResult,
    add_drift_ratios,
    check_env_sets,
    get_suite,
    parse_motion_args,
    select_policy,
    summarize_record,
)

# --------------------------------------------------------------------------- gait


def test_speed_by_hand() -> None:
    pos = np.zeros((2, 4, 3))
    pos[0, :, 0] = [0.0, 0.1, 0.2, 5.0]  # the last step is padding
    pos[1, :, 1] = [0.0, 0.3, 0.0, 0.0]  # 0.6 m of path over 0.2 s
    valid = np.array([[1, 1, 1, 0], [1, 1, 1, 1]], bool)
    valid[1] = [1, 1, 1, 0]
    np.testing.assert_allclose(gait.horizontal_speed(pos, valid, 0.1), [1.0, 3.0])
    assert np.isnan(gait.horizontal_speed(pos, np.eye(2, 4, dtype=bool), 0.1)).all()


def test_touchdowns_and_strides_by_hand() -> None:
    h = np.array([0.0, 0.0, 0.05, 0.08, 0.01, 0.0, 0.06, 0.0])
    np.testing.assert_array_equal(gait.touchdowns(h), [4, 7])
    # A dip that never rises above the swing height is not a step.
    np.testing.assert_array_equal(gait.touchdowns([0.0, 0.03, 0.0, 0.03, 0.0]), [])
    feet = np.zeros((1, 8, 2, 3))
    feet[0, :, 0, 2] = h  # left foot steps at t = 4 (x = 0.3) and t = 7 (x = 0.8)
    feet[0, :, 0, 0] = [0, 0, 0.1, 0.2, 0.3, 0.3, 0.6, 0.8]
    feet[0, :, 1, 2] = 0.01  # right foot planted: no strides
    np.testing.assert_allclose(gait.stride_length(feet, np.ones((1, 8), bool)), [0.5])
    feet[0, :, 0, 2] = 0.0
    assert np.isnan(gait.stride_length(feet, np.ones((1, 8), bool))).all()


def test_drift_ratio() -> None:
    assert gait.drift_ratio(3.0, 2.0) == 1.5
    assert np.isnan(gait.drift_ratio(3.0, 0.0)) and np.isnan(gait.drift_ratio(np.nan, 1.0))


# --------------------------------------------------------------------------- records


def _record(n_steps: int = 4) -> EvalRecord:
    """Two rollouts; rollout 1 falls at step 2 (NaN afterwards), rollout 0's clip has 3 steps."""
    N, T, J = 2, n_steps, 3
    f: dict[str, np.ndarray] = {k: np.zeros((N, T), np.float32) for k in METRIC_KEYS}
    f["metrics.planning_pos_err_m"][0] = [0.01, 0.03, 0.10, 99.0]
    f["metrics.local_pos_err_m"][0] = [0.02, 0.02, 0.05, 99.0]
    f["vel.planning_lin_err"][0] = [1.0, 3.0, 4.0, 99.0]
    f["steps_since_update"][:] = [[1, 2, 1, 2], [1, 2, 3, 4]]
    f["metrics.fallen"][1] = [0, 0, 1, 1]
    f["metrics.planning_pos_err_m"][1] = [0.5, 0.5, np.nan, np.nan]
    q = np.zeros((N, T, J))
    q[0, :, 2] = [0.5, 0.5, 1.2, 0.0]
    f["robot.joint_pos"] = q
    f["robot.root_pose_w"] = np.tile([0, 0, 0.7, 1, 0, 0, 0], (N, T, 1)).astype(float)
    f["robot.keypoint_pose_w"] = np.tile([0, 0, 1, 1, 0, 0, 0], (N, T, 3, 1)).astype(float)
    f["robot.root_pose_w"][1, 3, 0] = np.nan
    f["ref.root_pos_w"] = np.zeros((N, T, 3))
    f["ref.keypoint_pose_w"] = f["robot.keypoint_pose_w"].copy()
    f["robot.foot_pos_w"] = np.zeros((N, T, 2, 3))
    f["ref.foot_pos_w"] = np.zeros((N, T, 2, 3))
    return EvalRecord(
        clip_idx=np.array([0, 1]),
        clip_names=("a", "b"),
        steps=np.array([3, 4]),
        fields=f,
        control_dt_s=0.02,
        joint_range_rad=np.array([[-1.0, 1.0]] * J),
        joint_names=("j0", "j1", "j2"),
        keypoint_names=("head", "left", "right"),
    )


def test_record_valid_steps_failures_and_metrics_by_hand() -> None:
    rec = _record()
    np.testing.assert_array_equal(rec.fail_step, [-1, 2])
    np.testing.assert_array_equal(rec.valid, [[1, 1, 1, 0], [1, 1, 1, 0]])
    per = mt.evaluate_rollouts(rec.rollout_batch())
    np.testing.assert_array_equal(per.success, [True, False])
    # intervals {0.01, 0.03}, {0.10} -> (2 + 10) / 2 = 6 cm; local (2 + 2 + 5) / 3 = 3 cm
    np.testing.assert_allclose(per.pos_1s_cm[0], 6.0, rtol=1e-6)
    np.testing.assert_allclose(per.pos_loc_cm[0], 3.0, rtol=1e-6)
    np.testing.assert_allclose(per.linvel_1s[0], (2.0 + 4.0) / 2)
    # margins per frame (5th percentile of [0.5, 0.5, 0.25], [.., -0.1]):
    # q = 0, 0, 0.5: m = [0.5, 0.5, 0.25] -> 0.25 + 0.1 * 0.25 = 0.275
    # q = 0, 0, 1.2: m = [0.5, 0.5, -0.1] -> -0.1 + 0.1 * 0.6 = -0.04
    np.testing.assert_allclose(per.joint_limit_margin[0], (0.275 + 0.275 - 0.04) / 3)
    _, agg, rows = summarize_record(rec)
    assert agg["success_rate"] == 0.5
    np.testing.assert_allclose(agg["pos_1s_cm"], 6.0, rtol=1e-6)  # the fall is left out
    assert [r["fail_step"] for r in rows] == [-1, 2]
    assert rows[1]["success_rate"] == 0.0


def test_report_table_and_csv(tmp_path: Path) -> None:
    rec = _record()
    per, agg, rows = summarize_record(rec)
    suite = get_suite("table1")
    ok = RowResult(
        suite.rows[4],
        "m",
        True,
        policy="p",
        record=rec,
        per_rollout=per,
        aggregate=agg,
        per_clip=rows,
    )
    ref = RowResult(
        suite.rows[0],
        "m",
        True,
        policy="t",
        record=rec,
        per_rollout=per,
        aggregate=agg,
        per_clip=rows,
    )
    missing = RowResult(suite.rows[1], "m", False, reason="env 'sync_wsc' is not in the registry")
    result = SuiteResult(suite, [ref, missing, ok], {"m": "/x"}, EvalSettings())
    table = report.markdown_table(result)
    lines = table.splitlines()
    assert lines[0].startswith("| Method | Succ. (%) | Pos_1s (cm) |")
    assert lines[2].startswith("| TEACHER | 50.00 | / | / | 3.00 |")
    assert lines[3].startswith("| Sync W.SC | not available |")
    assert lines[4].startswith("| ASYNC-3PT | 50.00 | 6.00 | ")
    assert "Sync W.SC: env 'sync_wsc' is not in the registry" in table
    assert "\n/: not applicable" in table  # the "/" cells say what they mean
    n, k = int(agg["num_rollouts"]), int(agg["num_success"])
    lo, hi = mt.wilson_interval(k, n)
    counts = f"{k} of {n} ({100 * lo:.0f}-{100 * hi:.0f} %)"
    assert f"Successes with 95 % Wilson intervals: TEACHER {counts}; ASYNC-3PT {counts}." in table
    plain = SuiteResult(suite, [missing, ok], {"m": "/x"}, EvalSettings())
    assert "/: not applicable" not in report.markdown_table(plain)
    index = report.write_report(result, tmp_path / "rep")
    text = index.read_text()
    assert "/: not applicable" in text
    for link in ("aggregate.csv", "plots/interval_error.png", "plots/per_clip_success.png"):
        assert link in text and (tmp_path / "rep" / link).is_file()
    with (tmp_path / "rep" / "aggregate.csv").open() as f:
        agg_rows = list(csv.DictReader(f))
    assert [r["status"] for r in agg_rows] == ["ok", "not available", "ok"]
    np.testing.assert_allclose(float(agg_rows[2]["pos_1s_cm"]), 6.0, rtol=1e-6)
    assert (tmp_path / "rep" / "per_clip" / "m__async_3pt.csv").is_file()


def test_format_value_units() -> None:
    assert report.format_value("success_rate", 0.995) == "99.50"
    assert report.format_value("linvel_1s", 0.4512) == "0.451"
    assert report.format_value("pos_1s_cm", float("nan")) == "nan"
    assert report.slug("Sync W.SC") == "sync_w_sc"


def test_metric_columns_are_defined_once() -> None:
    """The report's headers and CSV columns and every suite's columns come from
    ``metrics.METRIC_COLUMNS``; the paper's columns keep their order and headers."""
    keys = [c.key for c in mt.METRIC_COLUMNS]
    assert len(set(keys)) == len(keys)
    assert list(report.COLUMNS) == keys
    assert ("num_rollouts", "num_success", *keys) == report.CSV_KEYS
    assert report.COLUMNS["pos_1s_cm"] == ("Pos_1s (cm)", 1.0, 2)
    assert report.COLUMNS["success_rate"] == ("Succ. (%)", 100.0, 2)
    assert SUITES["table1"].columns == ("success_rate", *mt.ERROR_FIELDS)
    assert SUITES["table2"].columns == (
        "success_rate",
        "pos_1s_cm",
        "rot_1s_deg",
        "linvel_1s",
        "angvel_1s",
    )
    for suite in SUITES.values():
        assert set(suite.columns) <= set(keys), suite.name
    per = mt.RolloutMetrics(
        success=np.array([True]),
        clip_idx=np.array([0]),
        **{name: np.array([1.0]) for name in mt.ERROR_FIELDS},
    )
    assert set(mt.aggregate(per)) <= set(report.CSV_KEYS)


# --------------------------------------------------------------------------- suites


def test_suites_follow_the_paper() -> None:
    assert set(SUITES) == {"table1", "table2", "replan", "speed", "ood"}
    labels = [r.label for r in SUITES["table1"].rows]
    assert labels[:5] == [
        "TEACHER",
        "Sync W.SC",
        "Sync W.ASC",
        "ASYNC-3PT from scratch",
        "ASYNC-3PT",
    ]
    assert "ASYNC-CA" in labels
    assert [r.update_rate_hz for r in SUITES["replan"].rows] == [0.5, 1.0, 2.0, 5.0, 10.0]
    speed = SUITES["speed"].rows
    assert [r.pace for r in speed] == [0.5, 0.75, 1.0, 1.25, 1.5] * 2
    assert [r.slot for r in speed] == ["async3pt"] * 5 + ["async_ca"] * 5
    assert {r.update_rate_hz for r in speed} == {2.0} and {r.time_index_rate for r in speed} == {1}
    assert [r.env for r in SUITES["table2"].rows] == ["async3pt_no_time_index", "async3pt"]
    with pytest.raises(ConfigError, match="unknown suite"):
        get_suite("table3")


def test_policy_slots() -> None:
    row = SUITES["table1"].rows[0]  # teacher
    student = EvalPolicy("s", "runs/s", kind="async3pt")
    assert select_policy(row, {}, hold_policy())[0].name == "hold"  # scripted: any slot
    pol, why = select_policy(row, {}, student)
    assert pol is None and "pass --policy teacher=PATH" in why
    assert select_policy(SUITES["table1"].rows[4], {}, student)[0] is student
    assert select_policy(row, {"teacher": student}, None)[0] is student


def test_parse_policy_and_motion_args(tmp_path: Path) -> None:
    assert parse_policy_args(["teacher=runs/t", "runs/s"]) == ({"teacher": "runs/t"}, "runs/s")
    assert parse_policy_args(["hold"]) == ({}, "hold")
    with pytest.raises(ConfigError, match="two policies"):
        parse_policy_args(["a", "b"])
    with pytest.raises(ConfigError, match="twice"):
        parse_policy_args(["x=a", "x=b"])
    (tmp_path / "ood1").mkdir()
    assert parse_motion_args([f"a={tmp_path / 'ood1'}", str(tmp_path / "ood1")]) == {
        "a": str(tmp_path / "ood1"),
        "ood1": str(tmp_path / "ood1"),
    }
    with pytest.raises(MotionError, match="not a folder"):
        parse_motion_args([str(tmp_path / "nope")])
    check_env_sets(["env.planner.drop_prob=0.1"])
    with pytest.raises(ConfigError, match=r"env\.FIELD=VALUE"):
        check_env_sets(["num_envs=8"])


def test_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="num_envs"):
        EvalSettings(num_envs=0)
    with pytest.raises(ConfigError, match="max_steps"):
        EvalSettings(max_steps=0)


def test_report_table_row_without_success_shows_dash() -> None:
    rec = _record()
    per, agg, rows = summarize_record(rec)
    failed = {k: (0.0 if k == "success_rate" else float("nan")) for k in agg}
    suite = get_suite("table2")
    row = RowResult(
        suite.rows[0], "m", True, policy="p", record=rec, per_rollout=per,
        aggregate=failed, per_clip=rows,
    )  # fmt: skip
    table = report.markdown_table(SuiteResult(suite, [row], {"m": "/x"}, EvalSettings()))
    body = table.splitlines()[2]
    assert body.startswith(f"| {suite.rows[0].label} | 0.00 | - | - |"), body
    assert "no successful rollout" in table


def _clip(success: float, robot_mps: float, ref_mps: float) -> dict[str, float]:
    return {"num_success": success, "speed_mps": robot_mps, "ref_speed_mps": ref_mps}


def test_locomotion_check_flags_a_policy_that_stands(tmp_path: Path) -> None:
    suite = get_suite("table1")
    stands = [
        _clip(1.0, 0.05, 0.30),
        _clip(1.0, 0.10, 0.30),
        _clip(0.0, 0.00, 0.40),  # fell: not counted
        _clip(1.0, 0.01, 0.02),  # a standing reference: not locomotion
        _clip(1.0, float("nan"), 0.3),  # no speed (too short): skipped
    ]
    walks = [_clip(1.0, 0.27, 0.30)]
    still = [_clip(1.0, 0.01, 0.02)]
    rows = [
        RowResult(suite.rows[0], "m", True, per_clip=stands),
        RowResult(suite.rows[4], "m", True, per_clip=walks),
        RowResult(suite.rows[3], "m", True, per_clip=still),
        RowResult(suite.rows[1], "m", False, reason="no policy"),
    ]
    text = report.locomotion_table(SuiteResult(suite, rows, {"m": "/x"}, EvalSettings()))
    lines = text.splitlines()
    assert lines[2] == f"| m | {suite.rows[0].label} | 2 | 0.075 | 0.300 | 0.25 **behind** |"
    assert lines[3] == f"| m | {suite.rows[4].label} | 1 | 0.270 | 0.300 | 0.90 |"
    assert len([ln for ln in lines if ln.startswith("| m |")]) == 2  # no moving clip: no line
    assert "stays upright without following the motion" in text
    only_still = SuiteResult(suite, [rows[2]], {"m": "/x"}, EvalSettings())
    assert report.locomotion_table(only_still) == ""


def test_finished_rows_reload_for_a_resume_of_the_same_evaluation_only(tmp_path: Path) -> None:
    """Each finished row leaves rows/<set>__<row>.json after its files; a ReportWriter with
    the same resume_key reloads it (no record, the same aggregate, per-clip rows, outcomes
    and interval curve, its files kept) and reports it like the original; another key, a
    missing per-clip file or a foreign row label is skipped; a corrupt file is an error."""
    rec = _record()
    per, agg, rows = summarize_record(rec)
    suite = get_suite("table1")
    ok = RowResult(
        suite.rows[4], "m", True, policy="p", env_name="async3pt", record=rec,
        per_rollout=per, aggregate=agg, per_clip=rows, seconds=1.5,
    )  # fmt: skip
    missing = RowResult(suite.rows[1], "m", False, reason="no policy")
    key = {"suite": "table1", "policies": ["async3pt=p"]}
    first = report.ReportWriter(tmp_path / "rep")
    first.resume_key = key
    first.update(SuiteResult(suite, [missing, ok], {"m": "/x"}, EvalSettings()))
    saved = tmp_path / "rep" / "rows" / "m__async_3pt.json"
    assert saved.is_file() and sorted(p.name for p in saved.parent.iterdir()) == [saved.name]
    index_before = (tmp_path / "rep" / "index.md").read_text()

    again = report.ReportWriter(tmp_path / "rep")
    again.resume_key = key
    found = again.load_finished(suite)
    assert list(found) == ["ASYNC-3PT"]
    (back,) = found["ASYNC-3PT"]
    assert back.record is None and back.row is suite.rows[4] and back.seconds == 1.5
    assert back.aggregate["success_rate"] == agg["success_rate"]
    np.testing.assert_allclose(back.aggregate["pos_1s_cm"], agg["pos_1s_cm"])
    assert [r["fail_step"] for r in back.per_clip] == [r["fail_step"] for r in rows]
    assert back.clip_names == tuple(rec.clip_names)
    np.testing.assert_array_equal(back.success, per.success)
    for a, b in zip(back.interval_curve, plots.interval_error_curve(rec, per.success), strict=True):
        np.testing.assert_allclose(a, b)
    again.update(SuiteResult(suite, [missing, back], {"m": "/x"}, EvalSettings()))
    assert (tmp_path / "rep" / "index.md").read_text() == index_before

    other = report.ReportWriter(tmp_path / "rep")
    other.resume_key = {**key, "policies": ["async3pt=q"]}
    assert other.load_finished(suite) == {}
    assert again.load_finished(get_suite("table2")) == {}  # no row of that label there
    (tmp_path / "rep" / "per_clip" / "m__async_3pt.csv").unlink()
    assert again.load_finished(suite) == {}  # its files are gone: it runs again
    # with row keys (eval.command.row_resume_keys) a row is saved and kept under its own
    # key: another report-level key (other policies) keeps it, another row key does not;
    # a row saved under the whole evaluation's key (before row keys) is still kept
    (tmp_path / "rep" / "per_clip" / "m__async_3pt.csv").write_text("clip\n")
    row_key = {"suite": "table1", "policy": "p", "policy_sha256": "aa"}
    legacy = report.ReportWriter(tmp_path / "rep")
    legacy.resume_key, legacy.row_keys = key, {"ASYNC-3PT": row_key}
    assert list(legacy.load_finished(suite)) == ["ASYNC-3PT"]
    third = report.ReportWriter(tmp_path / "rep3")
    third.resume_key, third.row_keys = key, {"ASYNC-3PT": row_key}
    third.update(SuiteResult(suite, [missing, ok], {"m": "/x"}, EvalSettings()))
    row_file = json.loads((tmp_path / "rep3" / "rows" / "m__async_3pt.json").read_text())
    assert row_file["resume_key"] == row_key
    more = report.ReportWriter(tmp_path / "rep3")
    more.resume_key = {**key, "policies": ["async3pt=p", "teacher=t"]}
    more.row_keys = {"ASYNC-3PT": row_key, "TEACHER": {**row_key, "policy": "t"}}
    assert list(more.load_finished(suite)) == ["ASYNC-3PT"]
    # a row key written before a setting existed matches one with that setting's default
    more.row_keys = {"ASYNC-3PT": {**row_key, "settings": {"seed": 0}}}
    row_file["resume_key"] = {**row_key, "settings": {"seed": 0, "pace": None}}
    saved3 = tmp_path / "rep3" / "rows" / "m__async_3pt.json"
    saved3.write_text(json.dumps(row_file))
    assert list(more.load_finished(suite)) == ["ASYNC-3PT"]
    more.row_keys = {"ASYNC-3PT": {**row_key, "settings": {"seed": 0, "pace": 1.5}}}
    assert more.load_finished(suite) == {}
    more.row_keys = {"ASYNC-3PT": {**row_key, "policy_sha256": "bb"}}  # the file changed
    assert more.load_finished(suite) == {}
    assert more.not_kept == []  # its slot is given (another file): nothing to warn about
    # a resume that leaves the row's slot out does not keep it, and says which row it was
    more.row_keys = {"TEACHER": {**row_key, "policy": "t"}}
    assert more.load_finished(suite) == {}
    assert more.not_kept == ["ASYNC-3PT (m): p"]
    saved.write_text('{"label": "ASYNC-3PT", "resume_key"')
    with pytest.raises(ConfigError, match=r"cannot read the finished row .*m__async_3pt\.json"):
        again.load_finished(suite)


def test_report_has_the_locomotion_check_when_clips_move(tmp_path: Path) -> None:
    rec = _record()
    per, agg, rows = summarize_record(rec)
    moving = [dict(r, speed_mps=0.05, ref_speed_mps=0.3, num_success=1.0) for r in rows]
    suite = get_suite("table1")
    row = RowResult(
        suite.rows[0], "m", True, policy="t", record=rec, per_rollout=per,
        aggregate=agg, per_clip=moving,
    )  # fmt: skip
    index = report.write_report(SuiteResult(suite, [row], {"m": "/x"}, EvalSettings()), tmp_path)
    text = index.read_text()
    assert "## Locomotion check" in text and "**behind**" in text


def _two_set_result() -> SuiteResult:
    """table1 with TEACHER (reference only), a row that could not run and ASYNC-3PT, on
    two motion sets, from the hand-made record."""
    rec = _record()
    per, agg, rows = summarize_record(rec)
    suite = get_suite("table1")
    out: list[RowResult] = []
    for m in ("a", "b"):
        for row in (suite.rows[0], suite.rows[4]):
            out.append(
                RowResult(
                    row,
                    m,
                    True,
                    policy="p",
                    env_name=row.env,
                    record=rec,
                    per_rollout=per,
                    aggregate=agg,
                    per_clip=rows,
                    seconds=2.0,
                )
            )
        out.append(RowResult(suite.rows[1], m, False, reason="no policy for slot 'sync'"))
    return SuiteResult(suite, out, {"a": "/a", "b": "/b"}, EvalSettings(num_envs=2))


def test_interval_plot_has_a_column_per_set_and_leaves_out_reference_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The interval-error plot draws only rows with interval columns (not TEACHER's "/"),
    one column per motion set, each label one colour in every column."""
    from matplotlib.figure import Figure

    drawn: list[tuple[list[str], list[Any]]] = []
    real_savefig = Figure.savefig

    def spy(fig: Any, path: Any, **kw: Any) -> None:
        if str(path).endswith("interval_error.png"):
            for ax in fig.axes:
                drawn.append(([ln.get_label() for ln in ax.lines],
                              [ln.get_color() for ln in ax.lines]))  # fmt: skip
        real_savefig(fig, path, **kw)

    monkeypatch.setattr(Figure, "savefig", spy)
    index = report.write_report(_two_set_result(), tmp_path / "rep")
    monkeypatch.undo()
    assert "plots/interval_error.png" in index.read_text()
    assert len(drawn) == 4  # 2 rows (position, rotation) x 2 motion sets
    for labels, colors in drawn:
        assert labels == ["ASYNC-3PT"]  # TEACHER is reference-only: no interval curve
        assert colors == drawn[0][1]
    with pytest.raises(ValueError, match="1 panel names for 2 curves"):
        t = np.array([0.02])
        plots.plot_interval_errors([("x", t, t, t)] * 2, tmp_path / "p.png", panels=["a"])
    c = plots.label_colors(["x", "y", "x"])
    assert list(c) == ["x", "y"] and c["x"] != c["y"]
    # a report of reference-only rows alone has no interval plot
    only_ref = _two_set_result()
    only_ref.rows[:] = [r for r in only_ref.rows if r.label == "TEACHER"]
    text = report.write_report(only_ref, tmp_path / "ref").read_text()
    assert "interval_error.png" not in text
    assert not (tmp_path / "ref" / "plots" / "interval_error.png").exists()


def test_rewrite_report_redraws_from_saved_rows_only(tmp_path: Path) -> None:
    """rewrite_report (mjx-async replot) rebuilds a folder's summary from results.json and
    rows/*.json: every file but the PNGs comes out byte for byte the same, the plots come
    back, partial reports stay partial, and a broken folder is an error naming the file."""
    from mjx_async.cli import main

    result = _two_set_result()
    add_drift_ratios(result.rows, result.suite.ratio_slots)  # as evaluate_suite does
    result.rows_total = len(result.rows) + 3  # partial: three rows still to run
    out = tmp_path / "rep"
    writer = report.ReportWriter(out, command="mjx-async eval ...", platform="cpu")
    writer.resume_key = {"suite": "table1"}
    writer.update(result)
    summary = ("index.md", "table.md", "aggregate.csv", "results.json")
    before = {p: (out / p).read_bytes() for p in summary}
    assert b"Partial report: 6 of 9 rows" in before["index.md"]
    assert b"per_clip/b__async_3pt.csv" in before["index.md"]
    for png in (out / "plots").glob("*.png"):
        png.unlink()
    for p in summary[:3]:
        (out / p).unlink()
    assert main(["replot", str(out)]) == 0
    for p in summary:
        assert (out / p).read_bytes() == before[p], p
    assert (out / "plots" / "interval_error.png").is_file()
    assert (out / "plots" / "per_clip_success.png").is_file()

    (out / "rows" / "b__async_3pt.json").unlink()
    with pytest.raises(ConfigError, match=r"cannot read the finished row .*b__async_3pt\.json"):
        report.rewrite_report(out)
    shutil.rmtree(out / "rows")
    with pytest.raises(ConfigError, match=r"has no rows/ folder"):
        report.rewrite_report(out)
    (out / "results.json").write_text('{"suite": "table1", "rows"')
    with pytest.raises(ConfigError, match=r"results\.json is not a readable report summary"):
        report.rewrite_report(out)
    assert main(["replot", str(tmp_path / "nothing")]) == 2
