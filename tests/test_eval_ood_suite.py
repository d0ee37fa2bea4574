"""The ``ood`` suite of the OOD post-training experiment (paper Sec. V-D, Figs. 5 and 7):
its rows and post-trained slots, rows without a policy reported as not available, motion
sets given as clip lists (``--motions-list``, refused before anything is written when a
clip is missing), the per-interval error samples by hand, and the report's Fig. 5 / Fig. 7
plots and before / after table from a synthetic result (no env, no compile)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mjx_async.errors import ConfigError, MotionError
from mjx_async.eval import plots, report
from mjx_async.eval.rollout import METRIC_KEYS, EvalRecord, EvalSettings
from mjx_async.eval.suites import (
    OOD_REFERENCE_SLOT,
    POST_SLOTS,
    SUITES,
    MotionList,
    RowResult,
    SuiteResult,
    add_drift_ratios,
    find_listed_clips,
    get_suite,
    interval_error_samples,
    load_clip_list,
    parse_motion_lists,
    post_slot,
    select_policy,
)

REPO = Path(__file__).resolve().parents[1]
LISTS = REPO / "docs" / "results" / "ood_selection"

# --------------------------------------------------------------------------- rows


def test_ood_rows_slots_and_pairs() -> None:
    suite = get_suite("ood")
    got = [(r.label, r.slot, r.env, r.post_from) for r in suite.rows]
    assert got == [
        ("ASYNC-CA zero-shot", "async_ca", "async_ca", None),
        ("ASYNC-CA post-trained w. SG", "async_ca_post_sg", "async_ca", "async_ca"),
        ("ASYNC-CA post-trained w.o. SG", "async_ca_post_nosg", "async_ca", "async_ca"),
        ("ASYNC-3PT zero-shot", "async3pt", "async3pt", None),
        ("ASYNC-3PT post-trained", "async3pt_post", "async3pt", "async3pt"),
        ("Baseline (Sync W.ASC)", "sync", "sync_wasc", None),
    ]
    assert set(POST_SLOTS) == {r.slot for r in suite.rows if r.post_from}
    assert suite.ratio_slots[0] == OOD_REFERENCE_SLOT == "async_ca_post_sg"
    for key in ("success_rate", "pos_1s_cm", "rot_1s_deg", "joint_limit_margin"):
        assert key in suite.columns
    assert {"foot_roll_deg", "knee_valgus_cm", "foot_slip_mps"} <= set(suite.columns)
    # the report's styles: zero-shot rows are the ones a post-trained row started from
    styles = [report.ood_style(r, suite) for r in suite.rows]
    assert styles == ["zero_shot", "post", "post", "zero_shot", "post", "baseline"]
    # a post-trained slot is filled by name only: a bare student fills the zero-shot row
    from mjx_async.eval.policies import EvalPolicy

    student = EvalPolicy("s", "s.npz", kind="async3pt")
    post_row = next(r for r in suite.rows if r.slot == "async3pt_post")
    pol, why = select_policy(post_row, {}, student)
    assert pol is None and "pass --policy async3pt_post=PATH" in why
    assert select_policy(post_row, {"async3pt_post": student}, None)[0] is student
    # the other suites keep their labels (table1's ASYNC-CA row is its zero-shot one)
    assert [r.label for r in SUITES["table1"].rows][-1] == "ASYNC-CA"


def test_post_slot_of_an_export_by_env_and_name() -> None:
    assert post_slot("async_ca", "student_ca_post_sg") == "async_ca_post_sg"
    assert post_slot("async_ca", "student_ca_post_nosg") == "async_ca_post_nosg"
    assert post_slot("async_ca", "ca-post-no-sg") == "async_ca_post_nosg"
    assert post_slot("async3pt", "student_post") == "async3pt_post"
    assert post_slot(None) == "async3pt_post"
    assert {post_slot("async_ca", n) for n in ("x", "nosg")} | {post_slot("async3pt")} == set(
        POST_SLOTS
    )


def test_rows_without_a_policy_are_not_available(tmp_path: Path) -> None:
    """No policy at all: every row of every set is reported, not available, naming the
    slot to fill; the table says "not available" like table I's."""
    from eval_common import write_clips

    from mjx_async.eval.suites import run_suite

    clips = write_clips(tmp_path / "clips")
    lst = tmp_path / "ood1.csv"
    lst.write_text("clip,set\nwalk_straight_001,ood1\n")
    sets: dict[str, Any] = {"procedural": str(clips)}
    sets.update(parse_motion_lists([f"ood1={lst}"], [clips]))
    result = run_suite(get_suite("ood"), {}, None, sets, EvalSettings(), progress=None)
    assert [(r.motion_set, r.available) for r in result.rows] == [
        (s, False) for s in ("procedural", "ood1") for _ in range(6)
    ]
    table = report.markdown_table(result)
    assert table.count("| not available |") == 12
    for slot in ("async_ca_post_sg", "async_ca_post_nosg", "async3pt_post", "sync"):
        assert f"pass --policy {slot}=PATH" in table
    assert "ood1.csv (1 clips of" in result.motion_sets["ood1"]
    index = report.write_report(result, tmp_path / "rep")
    assert "Before / after" not in index.read_text()  # no pair ran
    # an unknown slot is still refused
    with pytest.raises(ConfigError, match="unknown slot"):
        run_suite(get_suite("ood"), {"async_ca_post": "hold"}, None, sets, EvalSettings())


# --------------------------------------------------------------------------- lists


def test_the_committed_ood_lists_read_as_their_json() -> None:
    for name, n in (("ood1", 21), ("ood2", 11)):
        names = load_clip_list(LISTS / f"{name}.csv")
        assert len(names) == n
        assert names == load_clip_list(LISTS / f"{name}.json")
        doc = json.loads((LISTS / "selection.json").read_text())
        assert list(names) == doc[name]


def test_clip_list_formats_and_bad_lists(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("# a comment\nx\n\ny  # trailing\n")
    assert load_clip_list(tmp_path / "a.txt") == ("x", "y")
    (tmp_path / "b.json").write_text(json.dumps(["y", "x"]))
    assert load_clip_list(tmp_path / "b.json") == ("y", "x")
    (tmp_path / "c.json").write_text(json.dumps({"clips": [{"clip": "x"}, "y"]}))
    assert load_clip_list(tmp_path / "c.json") == ("x", "y")
    bad = {
        "d.csv": ("name\nx\n", "needs a 'clip' column"),
        "e.csv": ("clip\n", "names no clip"),
        "f.txt": ("x\nx\n", "'x' is named twice"),
        "g.json": ('{"clips": [3]}', "is not a clip name"),
        "h.json": ("{", "not valid JSON"),
    }
    for name, (text, match) in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(MotionError, match=match) as e:
            load_clip_list(tmp_path / name)
        assert str(tmp_path / name) in str(e.value)
    with pytest.raises(MotionError, match="no such file"):
        load_clip_list(tmp_path / "none.csv")


def _pool(folder: Path, *names: str) -> Path:
    """A pool folder whose files are never read by the lookups (only their names)."""
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / f"{n}.npz").write_bytes(b"not read")
    return folder


def test_listed_clips_are_found_in_exactly_one_pool(tmp_path: Path) -> None:
    pool = _pool(tmp_path / "pool", "B_A", "B_B")
    other = _pool(tmp_path / "other", "B_C", "B_A")
    lst = tmp_path / "ood1.csv"
    lst.write_text("clip\nB_B\nB_A\n")
    got = find_listed_clips(lst, [pool])
    assert got.names == ("B_B", "B_A")
    assert got.files == (pool / "B_B.npz", pool / "B_A.npz")
    with pytest.raises(MotionError, match="'B_A' is in two pools"):
        find_listed_clips(lst, [pool, other])
    lst.write_text("clip\nB_B\nB_Gone\n")
    with pytest.raises(MotionError) as e:
        find_listed_clips(lst, [pool])
    assert str(lst) in str(e.value) and "'B_Gone' is not in the pool" in str(e.value)
    with pytest.raises(MotionError, match="--motions-pool"):
        find_listed_clips(lst, [])


def test_bare_list_names_its_set_after_the_file(tmp_path: Path) -> None:
    pool = _pool(tmp_path / "pool", "B_A")
    (tmp_path / "ood2.csv").write_text("clip\nB_A\n")
    sets = parse_motion_lists([str(tmp_path / "ood2.csv")], [pool])
    assert list(sets) == ["ood2"] and isinstance(sets["ood2"], MotionList)
    with pytest.raises(ConfigError, match="given twice"):
        parse_motion_lists([str(tmp_path / "ood2.csv"), f"ood2={tmp_path / 'ood2.csv'}"], [pool])


def test_eval_refuses_a_list_naming_a_missing_clip_before_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mjx_async.cli import main

    pool = _pool(tmp_path / "pool", "B_A")
    lst = tmp_path / "ood1.csv"
    lst.write_text("clip\nB_A\nB_Missing\n")
    out = tmp_path / "report"
    base = ["eval", "--suite", "ood", "--policy", "hold", "--out", str(out)]
    assert main([*base, "--motions-list", f"ood1={lst}", "--motions-pool", str(pool)]) == 2
    err = capsys.readouterr().err
    assert str(lst) in err and "'B_Missing'" in err and err.count("\n") == 1
    assert not out.exists()
    assert main([*base, "--motions-pool", str(pool)]) == 2  # a pool without a list
    assert "give a list" in capsys.readouterr().err
    assert main([*base, "--motions-list", str(lst)]) == 2  # a list without a pool
    assert "--motions-pool DIR" in capsys.readouterr().err
    assert not out.exists()


def test_a_listed_set_loads_its_clips_in_list_order(tmp_path: Path) -> None:
    from eval_common import write_clips

    clips = write_clips(tmp_path / "clips")
    lst = tmp_path / "l.txt"
    lst.write_text("walk_straight_001\nreach_000\n")
    listed = find_listed_clips(lst, [clips])
    assert [c.name for c in listed.load()] == ["walk_straight_001", "reach_000"]
    assert [c.name for c in listed.load(1)] == ["walk_straight_001"]
    # a file that holds another clip than its name says
    wrong = MotionList(lst, ("reach_000",), (clips / "walk_straight_001.npz",), (clips,))
    with pytest.raises(MotionError, match="holds the clip 'walk_straight_001'"):
        wrong.load()


# --------------------------------------------------------------------------- samples


def _record() -> EvalRecord:
    """Rollout 0 succeeds (3 steps, plan updates after step 2: intervals {1, 3} and {10}
    cm); rollout 1 falls at step 2."""
    N, T, J = 2, 4, 3
    f: dict[str, np.ndarray] = {k: np.zeros((N, T), np.float32) for k in METRIC_KEYS}
    f["metrics.planning_pos_err_m"][0] = [0.01, 0.03, 0.10, 99.0]
    f["metrics.planning_rot_err_rad"][0] = [0.0, np.pi / 90, np.pi / 18, 99.0]
    f["steps_since_update"][:] = [[1, 2, 1, 2], [1, 2, 3, 4]]
    f["metrics.fallen"][1] = [0, 0, 1, 1]
    f["robot.joint_pos"] = np.zeros((N, T, J))
    f["robot.root_pose_w"] = np.tile([0, 0, 0.7, 1, 0, 0, 0], (N, T, 1)).astype(float)
    f["robot.keypoint_pose_w"] = np.tile([0, 0, 1, 1, 0, 0, 0], (N, T, 3, 1)).astype(float)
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


def test_interval_error_samples_by_hand() -> None:
    rec = _record()
    got = interval_error_samples(rec, np.array([True, False]))
    assert got["clip"] == ["a", "a"]
    np.testing.assert_allclose(got["pos_1s_cm"], [2.0, 10.0])
    np.testing.assert_allclose(got["rot_1s_deg"], [1.0, 10.0])
    assert interval_error_samples(rec, np.array([False, False]))["clip"] == []


# --------------------------------------------------------------------------- report

CLIPS = ("c0", "c1", "c2", "c3")


def _row(row: Any, motion_set: str, success: list[int], pos: float, samples: bool = True) -> Any:
    ok = np.asarray(success, bool)
    agg = {
        "success_rate": float(ok.mean()),
        "pos_1s_cm": pos,
        "rot_1s_deg": 2 * pos,
        "joint_limit_margin": 0.1 - 0.01 * pos,
        "foot_roll_deg": pos / 2,
        "num_rollouts": 4.0,
        "num_success": float(ok.sum()),
    }
    per_clip = [
        {
            "clip_idx": i,
            "clip": c,
            "num_success": float(o),
            "pos_1s_cm": pos + i if o else float("nan"),
            "rot_1s_deg": 2 * pos + i if o else float("nan"),
        }
        for i, (c, o) in enumerate(zip(CLIPS, ok, strict=True))
    ]
    ie: dict[str, list[Any]] = {"clip": [], "pos_1s_cm": [], "rot_1s_deg": []}
    for c, o in zip(CLIPS, ok, strict=True):
        if o:
            ie["clip"] += [c] * 5
            ie["pos_1s_cm"] += list(pos * np.linspace(0.5, 1.5, 5))
            ie["rot_1s_deg"] += list(2 * pos * np.linspace(0.5, 1.5, 5))
    return RowResult(
        row,
        motion_set,
        True,
        policy="p.npz",
        env_name=row.env,
        aggregate=agg,
        per_clip=per_clip,
        clip_names=CLIPS,
        success=ok,
        interval_curve=(np.arange(3) * 0.02, np.full(3, pos), np.full(3, 2 * pos)),
        interval_errors=ie if samples else None,
    )


def _result(with_reference: bool = True, samples: bool = True) -> SuiteResult:
    suite = get_suite("ood")
    r = suite.rows
    rows = []
    for s in ("ood1", "ood2", "procedural"):
        rows += [
            _row(r[0], s, [1, 0, 1, 0], 12.0, samples),
            _row(r[1], s, [1, 1, 1, 0], 6.0, samples)
            if with_reference
            else RowResult(r[1], s, False, reason="no policy for slot 'async_ca_post_sg'"),
            _row(r[2], s, [1, 1, 1, 1], 7.0, samples),
            _row(r[3], s, [1, 0, 0, 0], 14.0, samples),
            RowResult(r[4], s, False, reason="no policy for slot 'async3pt_post'"),
            _row(r[5], s, [0, 0, 1, 0], 20.0, samples),
        ]
    add_drift_ratios(rows, suite.ratio_slots)
    sets = {"ood1": "/o1", "ood2": "/o2", "procedural": "/p"}
    return SuiteResult(suite, rows, sets, EvalSettings())


def test_ood_report_writes_fig5_fig7_and_the_before_after_table(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    text = report.write_report(_result(), out).read_text()
    for name in ("ood_summary.png", "ood_errors_ood1.png", "ood_errors_procedural.png"):
        assert (out / "plots" / name).stat().st_size > 5000, name
        assert f"plots/{name}" in text
    assert "ratios over 'ASYNC-CA post-trained w. SG'" in text
    flat = text.replace("\n", " ")
    assert "reference row of the same motion set (ASYNC-CA post-trained w. SG on every" in flat
    assert "one sample per interval" in text
    # before / after: each post-trained row against its zero-shot row, per set
    after = text.split("## Before / after post-training")[1].split("## Plots")[0]
    lines = [x for x in after.splitlines() if x.startswith("| ood1 |")]
    assert len(lines) == 2  # the two ASYNC-CA post-trained rows; ASYNC-3PT's did not run
    assert lines[0].startswith(
        "| ood1 | ASYNC-CA post-trained w. SG | ASYNC-CA zero-shot | 50.00 -> 75.00 (+25.00) "
        "| 12.00 -> 6.00 (-6.00) |"
    )
    assert "| procedural | ASYNC-CA post-trained w.o. SG |" in after  # forgetting
    table = (out / "table.md").read_text()
    assert "| ood1 | ASYNC-CA zero-shot | 50.00 | 2.00 | 2.00 |" in table
    # the saved rows keep the interval samples; a replot draws the same figures
    text_row = (out / "rows" / "ood1__async_ca_zero_shot.json").read_text()
    saved = json.loads(text_row)
    assert saved["interval_errors"]["clips"] == ["c0", "c2"]
    assert saved["interval_errors"]["clip"] == [0] * 5 + [1] * 5
    assert len(text_row.splitlines()[-2]) > 100  # the samples on one line
    assert saved["label"] == "ASYNC-CA zero-shot" and "resume_key" in saved
    (out / "plots" / "ood_summary.png").unlink()
    # a row saved before its set's reference row existed holds a stale ratio (its own):
    # a replot takes the ratios again from the rows as they are now
    saved["aggregate"]["pos_1s_ratio"] = saved["aggregate"]["rot_1s_ratio"] = 1.0
    (out / "rows" / "ood1__async_ca_zero_shot.json").write_text(json.dumps(saved))
    assert "one sample per interval" in report.rewrite_report(out).read_text()
    assert (out / "plots" / "ood_summary.png").is_file()
    assert "| ood1 | ASYNC-CA zero-shot | 50.00 | 2.00 | 2.00 |" in (out / "table.md").read_text()


def test_ood_report_without_the_reference_row_says_so(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    text = report.write_report(_result(with_reference=False), out).read_text()
    assert "ratios not drawn: no 'ASYNC-CA post-trained w. SG' row" in text
    assert "--policy async_ca_post_sg=PATH" in text
    assert (out / "plots" / "ood_summary.png").is_file()
    assert "(ASYNC-CA zero-shot on every set)" in text.replace("\n", " ")  # the table's


def test_error_distributions_fall_back_to_per_clip_errors(tmp_path: Path) -> None:
    """Rows saved without interval samples (an older report): one sample per clip, on
    the clips every row of the family completes (c0 and c2 for ASYNC-CA)."""
    result = _result(samples=False)
    suite = result.suite
    rows = [r for r in result.rows if r.motion_set == "ood1" and r.available]
    families, unit, note = report._error_families(suite, rows)
    assert unit == "clip" and "one sample per clip" in note
    assert [f[0] for f in families] == ["ASYNC-CA"]  # ASYNC-3PT has no post-trained row
    _, clip_note, samples = families[0]
    assert clip_note == "2 clip(s) every row completes"
    assert [s.label for s in samples] == ["zero-shot", "post-trained w. SG", "post-trained w.o. SG"]
    assert list(samples[0].pos_cm) == [12.0, 14.0]  # c0, c2 of the zero-shot row
    path = plots.plot_error_distributions(families, tmp_path / "d.png", unit=unit)
    assert path.stat().st_size > 5000


def test_plot_ood_summary_draws_with_nan_and_without_reference(tmp_path: Path) -> None:
    nan = float("nan")
    entries = [
        plots.OodEntry("A zero", "A", "zero_shot", {"success": [10, nan], "margin": [0.1, 0.2]}),
        plots.OodEntry("A post", "A", "post", {"success": [90, 80], "pos_ratio": [1, 1]}),
        plots.OodEntry("A post 2", "A", "post", {"success": [85, 70]}),
        plots.OodEntry("Baseline", "Baseline", "baseline", {"success": [5, 0]}),
    ]
    for ref in ("A post", None):
        p = plots.plot_ood_summary(["s1", "s2"], entries, tmp_path / f"{ref}.png", reference=ref)
        assert p.stat().st_size > 5000
