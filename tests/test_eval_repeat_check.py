"""``mjx_async.bench.repeat_check``: the record comparison on hand-made records, and the
command on CPU (deterministic: every run identical, exit 0; bad arguments exit 2)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from eval_common import ENV_SETS, NUM_ENVS, write_clips

from mjx_async.bench.repeat_check import compare_records, main
from mjx_async.eval.rollout import METRIC_KEYS, EvalRecord


def _record(n: int = 3, t: int = 6) -> EvalRecord:
    fields = {k: np.zeros((n, t), np.float32) for k in METRIC_KEYS}
    fields["robot.root_pose_w"] = np.zeros((n, t, 7), np.float32)
    fields["robot.root_pose_w"][..., 2] = 0.8
    fields["robot.keypoint_pose_w"] = np.zeros((n, t, 3, 7), np.float32)
    fields["robot.joint_pos"] = np.zeros((n, t, 29), np.float32)
    fields["frame_idx"] = np.tile(np.arange(t, dtype=np.int32), (n, 1))
    return EvalRecord(
        clip_idx=np.arange(n),
        clip_names=tuple(f"c{i}" for i in range(n)),
        steps=np.full(n, t),
        fields=fields,
        control_dt_s=0.02,
        joint_range_rad=np.zeros((0, 2)),
        joint_names=(),
        keypoint_names=(),
    )


def test_identical_records_compare_identical_nan_included() -> None:
    a = _record()
    a.fields["robot.root_pose_w"][0, 3, 0] = np.nan
    b = dataclasses.replace(a, fields={k: v.copy() for k, v in a.fields.items()})
    d = compare_records(a, b)
    assert d.identical and d.fields == {} and d.first_step == -1 and d.outcome_flips == []


def test_a_difference_is_located_measured_and_an_outcome_flip_named() -> None:
    a = _record()
    b = dataclasses.replace(a, fields={k: v.copy() for k, v in a.fields.items()})
    b.fields["robot.root_pose_w"][1, 4, 0] += 1e-6  # a rounding difference at step 4
    b.fields["robot.root_pose_w"][2, 2, 1] -= 0.25  # and a larger one at step 2
    key = METRIC_KEYS[0]
    b.fields[key][2, 5] = np.nan  # clip c2 fails at step 5 in the second run only
    d = compare_records(a, b)
    assert not d.identical
    assert d.fields["robot.root_pose_w"] == pytest.approx(0.25)
    assert np.isnan(d.fields[key])  # differs only where one run is not finite
    assert d.first_step == 2
    assert d.outcome_flips == ["c2"] and d.fail_steps == {"c2": (-1, 5)}


def test_records_of_other_clips_or_fields_are_refused() -> None:
    a = _record()
    with pytest.raises(ValueError, match="different clips"):
        compare_records(a, dataclasses.replace(a, clip_names=("x", "y", "z")))
    fewer = {k: v for k, v in a.fields.items() if k != "frame_idx"}
    with pytest.raises(ValueError, match="different fields"):
        compare_records(a, dataclasses.replace(a, fields=fewer))


def test_the_command_finds_cpu_runs_identical(tmp_path: Path, capsys) -> None:
    clips = write_clips(tmp_path / "clips")
    out = tmp_path / "verdict.json"
    argv = ["--policy", "async3pt=hold", "--motions", f"procedural={clips}", "--runs", "2"]
    argv += ["--num-envs", str(NUM_ENVS), "--max-seconds", "1", "--out", str(out)]
    for s in ENV_SETS:
        argv += ["--set", s]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "run 2 [procedural]: identical to run 1" in text and "IDENTICAL over 2 runs" in text
    verdict = json.loads(out.read_text())
    assert verdict["identical"] and len(verdict["runs"]) == 2
    assert verdict["runs"][0]["rollouts"] == 2 and "(cpu, " in verdict["platform"]


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--runs", "1"], "--runs must be >= 2"),
        (["--row", "no such row"], "is not a row of table2"),
        (["--policy", "no/such.npz"], "no such file or folder"),
    ],
)
def test_bad_arguments_exit_2(extra, needle, tmp_path: Path, capsys) -> None:
    argv = ["--motions", f"procedural={tmp_path}"]
    argv += extra if "--policy" in extra else ["--policy", "async3pt=hold", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
