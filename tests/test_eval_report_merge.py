"""``mjx-async merge-reports`` (eval.report_merge): reports of one suite, each with some of
its rows, merged into one report with every row, its plots and drift ratios, resumable
with every part's policies; reports that cannot share one report refused before anything
is written. Synthetic results (no env, no compile)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mjx_async.cli import main
from mjx_async.errors import ConfigError
from mjx_async.eval import report
from mjx_async.eval.report_merge import merge_reports
from mjx_async.eval.rollout import EvalSettings, canonical_settings
from mjx_async.eval.suites import RowResult, SuiteResult, add_drift_ratios, get_suite

CLIPS = ("c0", "c1", "c2", "c3")
SETS = {"ood1": "/o1", "ood2": "/o2"}
SUITE = get_suite("ood")
POS_CM = {0: 12.0, 1: 6.0, 2: 7.0, 3: 14.0, 4: 10.0, 5: 20.0}  # by suite row


def _row(i: int, motion_set: str) -> RowResult:
    row = SUITE.rows[i]
    ok = np.array([1, 1, i % 2, 0], bool)
    pos = POS_CM[i]
    per_clip = [
        {"clip_idx": k, "clip": c, "num_success": float(o), "pos_1s_cm": pos + k}
        for k, (c, o) in enumerate(zip(CLIPS, ok, strict=True))
    ]
    return RowResult(
        row,
        motion_set,
        True,
        policy=f"{row.slot}.npz",
        env_name=row.env,
        aggregate={
            "success_rate": float(ok.mean()),
            "num_rollouts": 4.0,
            "num_success": float(ok.sum()),
            "pos_1s_cm": pos,
            "rot_1s_deg": 2 * pos,
            "joint_limit_margin": 0.1,
        },
        per_clip=per_clip,
        clip_names=CLIPS,
        success=ok,
        interval_curve=(np.arange(3) * 0.02, np.full(3, pos), np.full(3, 2 * pos)),
    )


def _part(
    out: Path,
    rows: range,
    *,
    seed: int = 1,
    platform: str = "gpu X",
    guidance: list[str] | None = None,
) -> Path:
    """A report of suite ``ood`` on SETS whose suite rows ``rows`` ran (the others: not
    available), written as ``eval`` writes it (resume key, row keys, platform)."""
    settings = EvalSettings(seed=seed)
    results = [
        _row(i, s)
        if i in rows
        else RowResult(SUITE.rows[i], s, False, reason=f"no policy for slot {SUITE.rows[i].slot!r}")
        for s in SETS
        for i in range(len(SUITE.rows))
    ]
    add_drift_ratios(results, SUITE.ratio_slots)
    policies = sorted(f"{SUITE.rows[i].slot}={SUITE.rows[i].slot}.npz" for i in rows)
    key: dict[str, Any] = {
        "suite": "ood",
        "policies": policies,
        "motion_sets": SETS,
        "settings": canonical_settings(dataclasses.asdict(settings)),
        "env_sets": ["env.planner.update_jitter_s=0.1"],
        **({"guidance": guidance} if guidance else {}),
    }
    shared = {k: key[k] for k in ("suite", "motion_sets", "settings", "env_sets")}
    command = f"mjx-async eval rows {list(rows)}"
    writer = report.ReportWriter(out, command=command, platform=platform)
    writer.resume_key = key
    writer.row_keys = {
        SUITE.rows[i].label: {**shared, "platform": platform, "policy": f"{SUITE.rows[i].slot}.npz"}
        for i in rows
    }
    writer.update(SuiteResult(SUITE, results, SETS, settings))
    return out


def test_merge_two_parts_into_one_resumable_report(tmp_path: Path) -> None:
    a = _part(tmp_path / "a", range(0, 3), guidance=["ood1=/g", "ood2=/g"])
    b = _part(tmp_path / "b", range(3, 6))
    assert "not available" in (a / "table.md").read_text()
    out = tmp_path / "merged"
    assert main(["merge-reports", str(a), str(b), "--out", str(out)]) == 0
    table = (out / "table.md").read_text()
    assert "not available" not in table
    for s in SETS:
        for row in SUITE.rows:
            assert f"| {s} | {row.label} |" in table
    summary = json.loads((out / "results.json").read_text())
    assert summary["complete"] and summary["rows_done"] == 12
    assert summary["command"] == "mjx-async eval rows [0, 1, 2] ; mjx-async eval rows [3, 4, 5]"
    assert summary["resume_key"]["policies"] == sorted(f"{r.slot}={r.slot}.npz" for r in SUITE.rows)
    assert summary["resume_key"]["guidance"] == ["ood1=/g", "ood2=/g"]
    assert [(r["motion_set"], r["method"]) for r in summary["rows"]] == [
        (s, row.label) for s in SETS for row in SUITE.rows
    ]
    # part b had no reference row: its drift ratios are taken again against a's
    by_row = {(r["motion_set"], r["method"]): r for r in summary["rows"]}
    ratio = by_row[("ood1", "ASYNC-3PT zero-shot")]["pos_1s_ratio"]
    assert ratio == pytest.approx(POS_CM[3] / POS_CM[1])
    assert len(list((out / "rows").glob("*.json"))) == 12
    assert (out / "per_clip" / "ood2__baseline_sync_w_asc.csv").read_text() == (
        b / "per_clip" / "ood2__baseline_sync_w_asc.csv"
    ).read_text()
    assert (out / "plots" / "ood_summary.png").stat().st_size > 5000
    assert "Platform: gpu X" in (out / "index.md").read_text()
    # resumable: an eval giving every slot keeps all twelve rows
    again = report.ReportWriter(out)
    again.resume_key = summary["resume_key"]
    shared = {k: again.resume_key[k] for k in ("suite", "motion_sets", "settings", "env_sets")}
    again.row_keys = {
        r.label: {**shared, "platform": "gpu X", "policy": f"{r.slot}.npz"} for r in SUITE.rows
    }
    kept = again.load_finished(SUITE)
    assert sorted(kept) == sorted(r.label for r in SUITE.rows)
    assert all(len(v) == 2 for v in kept.values())


def test_merge_refuses_parts_that_cannot_share_a_report(tmp_path: Path) -> None:
    a = _part(tmp_path / "a", range(0, 3))
    out = tmp_path / "out"

    def refused(match: str, *sources: Path, dest: Path = out) -> None:
        with pytest.raises(ConfigError, match=match):
            merge_reports(list(sources), dest)
        assert not out.exists() or not any(out.iterdir())

    refused(r"evaluated in both .*a and .*twin", a, _part(tmp_path / "twin", range(2, 4)))
    refused(r"settings differs", a, _part(tmp_path / "seed2", range(3, 6), seed=2))
    refused(r"another platform", a, _part(tmp_path / "cpu", range(3, 6), platform="cpu"))
    g1 = _part(tmp_path / "g1", range(0, 3), guidance=["ood1=/g1"])
    g2 = _part(tmp_path / "g2", range(3, 6), guidance=["ood1=/g2"])
    refused(r"guidance of motion set 'ood1' from /g2", g1, g2)
    b = _part(tmp_path / "b", range(3, 6))
    refused(r"at least two", a)
    refused(r"given twice", a, a)
    refused(r"is one of the reports", a, b, dest=a)
    (tmp_path / "empty").mkdir()
    refused(r"holds no report \(no results\.json\)", a, tmp_path / "empty")
    broken = tmp_path / "broken"
    shutil.copytree(b, broken)
    (broken / "rows" / "ood1__baseline_sync_w_asc.json").unlink()
    refused(r"ood1__baseline_sync_w_asc\.json", a, broken)
    (broken / "rows").mkdir(exist_ok=True)
    shutil.copy2(b / "rows" / "ood1__baseline_sync_w_asc.json", broken / "rows")
    (broken / "per_clip" / "ood1__baseline_sync_w_asc.csv").unlink()
    refused(r"names per_clip/ood1__baseline_sync_w_asc\.csv, which is not in", a, broken)
    odd = tmp_path / "odd"
    shutil.copytree(b, odd)
    summary = json.loads((odd / "results.json").read_text())
    summary["rows"][0]["method"] = "Another controller"
    (odd / "results.json").write_text(json.dumps(summary))
    refused(r"names a row 'Another controller' that suite 'ood' does not have", a, odd)
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ConfigError, match="already holds files"):
        merge_reports([a, b], out)
    assert (out / "keep.txt").read_text() == "mine"
    assert main(["merge-reports", str(a), str(b), "--out", str(out)]) == 2
