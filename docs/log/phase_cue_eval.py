"""Which cue sets the student's phase: the ``speed`` suite's cues taken apart.

The ``speed`` suite (``mjx-async eval --suite speed``) runs the whole loop at a pace ``s``:
the clip, the planner's clock and the observed time index all at ``s``. This script runs
the cases of docs/results/speed_cpu_pace (issue 51 item 7) through the Python API, as the
CLI has no flag for the last two; it changes no library behaviour:

* ``pace``: the ``speed`` suite itself (its ASYNC-3PT rows; the ASYNC-CA rows are not
  available), for ``clip_window.csv`` (below) beside the report ``mjx-async eval`` wrote.
* ``index``: the observed time index alone at rate ``s`` (``SuiteRow.time_index_rate``,
  ``EvalSettings.time_index_rate``); clip, planner clock and plans at the true clock,
  plans at 2 Hz like the ``speed`` suite.
* ``no_time_index``: the no-time-index student (slot and env ``async3pt_no_time_index``)
  with the whole loop at pace ``s`` (the ``speed`` suite's rows, for that student).
* ``teacher``: the privileged teacher (slot and env ``teacher``) with the whole loop at
  pace ``s``: whether the policy the students distil from can walk at the pace.

With ``--out`` a case writes an ordinary report folder (``report.ReportWriter``, as
``mjx-async eval`` does; without its ``rows/``, which only the built-in suites can read
back) and ``clip_window.csv``: robot and reference speed and cadence per clip and rate
over windows that compare the same part of each clip (``_windows``). Evaluation on CPU is
deterministic: a rerun gives the same per-clip numbers. Usage, from the repository root::

    export JAX_PLATFORMS=cpu
    .venv/bin/python docs/log/phase_cue_eval.py pace \\
        --policy docs/results/policies/student.npz --motions /tmp/phase/walks \\
        --window-csv docs/results/speed_cpu_pace/clip_window.csv --num-envs 48
    .venv/bin/python docs/log/phase_cue_eval.py index \\
        --policy docs/results/policies/student.npz --motions /tmp/phase/walks \\
        --out docs/results/speed_cpu_pace/index_only --num-envs 48
    .venv/bin/python docs/log/phase_cue_eval.py no_time_index \\
        --policy docs/results/policies/student_no_time_index.npz --motions /tmp/phase/walks \\
        --out docs/results/speed_cpu_pace/no_time_index --num-envs 48
"""

from __future__ import annotations

import argparse
import csv
import shlex
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.eval import gait
from mjx_async.eval.command import enable_gpu_determinism, max_steps_of, platform_description
from mjx_async.eval.report import ReportWriter
from mjx_async.eval.rollout import EvalSettings
from mjx_async.eval.suites import (
    SPEED_COLUMNS,
    SPEED_RATES,
    SPEED_UPDATE_RATE_HZ,
    Suite,
    SuiteRow,
    get_suite,
    run_suite,
)

X_LABEL = "rate s"
#: The windows of ``clip_window.csv``. The whole-rollout speed of the report mixes parts of
#: the clip that differ with the pace: a procedural walk starts from standing (pelvis 0.07
#: m/s in its first second, about 0.3 m/s from 2 s on) and slows to a stop in its last ~2
#: s, and 8 s of rollout cover clip time 0-4 s at pace 0.5 but 0-12 s at 1.5; the robot too
#: starts from standing, on the wall clock.
#: ``clip_2_4``: clip time 2-4 s (the same part of every clip at every rate; at a high pace
#: it falls in the robot's first seconds). ``steady``: wall time >= ``STEADY_WALL_S`` and
#: clip time in [``CLIP_START_S``, length - ``CLIP_END_S``] (both clocks past their start,
#: the clip not yet slowing down).
CLIP_START_S, CLIP_END_S, STEADY_WALL_S = 2.0, 2.5, 3.0
#: Decimals kept in ``clip_window.csv`` (m/s and touchdowns/s).
CSV_DECIMALS = 4


def _windows(n: int, dt: float, pace: float, length_s: float) -> dict[str, np.ndarray]:
    wall = dt * np.arange(n)
    clip = pace * wall
    return {
        "clip_2_4": np.flatnonzero((clip >= CLIP_START_S) & (clip <= 4.0)),
        "steady": np.flatnonzero(
            (wall >= STEADY_WALL_S) & (clip >= CLIP_START_S) & (clip <= length_s - CLIP_END_S)
        ),
    }


def clip_window_rows(result: Any, lengths_s: dict[str, float]) -> list[dict[str, Any]]:
    """Per window (``_windows``), row and clip: robot and reference horizontal pelvis speed
    (path length over wall time) and cadence (touchdowns of both feet per wall second;
    ``gait.touchdowns`` on the whole rollout, counted inside the window)."""
    out = []
    for r in result.rows:
        if not r.available:
            continue
        rec, pace = r.record, r.row.pace or 1.0
        dt = rec.control_dt_s
        f = rec.fields
        for i, clip in enumerate(rec.clip_names):
            n = int(np.asarray(rec.valid[i], bool).sum())
            for window, sel in _windows(n, dt, pace, lengths_s[clip]).items():
                row: dict[str, Any] = {
                    "window": window,
                    "label": r.label,
                    "rate": r.row.x,
                    "clip": clip,
                    "success": int(bool(r.success[i])),
                    "steps_in_window": int(sel.size),
                }
                for who, root, feet in (
                    ("robot", f["robot.root_pose_w"], f["robot.foot_pos_w"]),
                    ("ref", f["ref.root_pos_w"], f["ref.foot_pos_w"]),
                ):
                    if sel.size < 2:
                        row[f"{who}_speed_mps"] = row[f"{who}_cadence_hz"] = float("nan")
                        continue
                    xy = np.asarray(root[i, sel, :2], np.float64)
                    wall = (sel.size - 1) * dt
                    path = np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum()
                    row[f"{who}_speed_mps"] = float(path / wall)
                    tds = sum(
                        int(np.isin(gait.touchdowns(feet[i, :n, k, 2]), sel).sum())
                        for k in range(feet.shape[2])
                    )
                    row[f"{who}_cadence_hz"] = tds / wall
                out.append(row)
    return out


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(
            {k: round(v, CSV_DECIMALS) if isinstance(v, float) else v for k, v in r.items()}
            for r in rows
        )


def _sweep(label: str, slot: str, field: str) -> tuple[SuiteRow, ...]:
    """One row per rate ``r`` of ``SPEED_RATES`` with ``r`` as the row's ``field``
    (``pace`` or ``time_index_rate``), plans at the ``speed`` suite's rate."""
    return tuple(
        SuiteRow(
            f"{label} {r:g}x",
            slot,
            slot,
            update_rate_hz=SPEED_UPDATE_RATE_HZ,
            x=r,
            **{field: r},
        )
        for r in SPEED_RATES
    )


def make_suite(case: str) -> tuple[Suite, str]:
    """The suite of ``case`` and the slot its policy fills."""
    if case == "pace":
        return get_suite("speed"), "async3pt"
    if case == "index":
        rows = _sweep("ASYNC-3PT index", "async3pt", "time_index_rate")
        title = "Observed time index alone at rate s (clip and planner at the true clock)"
        return Suite("speed_index_only", title, rows, SPEED_COLUMNS, x_label=X_LABEL), "async3pt"
    if case == "no_time_index":
        slot = "async3pt_no_time_index"
        rows = _sweep("w/o time index", slot, "pace")
        title = "No-time-index student with the whole loop at pace s"
        return Suite("speed_no_time_index", title, rows, SPEED_COLUMNS, x_label=X_LABEL), slot
    if case == "teacher":
        rows = _sweep("TEACHER", "teacher", "pace")
        title = "The privileged teacher with the whole loop at pace s"
        return Suite("speed_teacher", title, rows, SPEED_COLUMNS, x_label=X_LABEL), "teacher"
    raise SystemExit(f"unknown case {case!r}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", choices=("pace", "index", "no_time_index", "teacher"))
    p.add_argument("--policy", required=True)
    p.add_argument("--motions", required=True, help="folder of internal npz clips")
    p.add_argument("--out", default=None, help="report folder (none: no report)")
    p.add_argument(
        "--window-csv",
        default=None,
        help="where clip_window.csv goes (default: OUT/clip_window.csv)",
    )
    p.add_argument("--max-seconds", type=float, default=8.0)
    p.add_argument("--num-envs", type=int, default=24)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    enable_gpu_determinism()  # as mjx-async eval does (no effect on CPU)
    suite, slot = make_suite(args.case)
    settings = EvalSettings(
        seed=args.seed, num_envs=args.num_envs, max_steps=max_steps_of(args.max_seconds)
    )
    given = sys.argv[1:] if argv is None else argv
    writer = None
    if args.out is not None:
        writer = ReportWriter(
            args.out,
            command="python docs/log/phase_cue_eval.py " + " ".join(shlex.quote(a) for a in given),
            platform=platform_description(),
        )
    result = run_suite(
        suite,
        {slot: args.policy},
        None,
        {"walks": args.motions},
        settings,
        on_row=None if writer is None else writer.update,
        npz_forward="jax",
    )
    if writer is not None:
        print(writer.update(result))
        # The saved rows are for `mjx-async replot` / `eval --resume`, which know only the
        # built-in suites: they cannot read this custom suite's, so they are not kept.
        if args.case != "pace":
            shutil.rmtree(Path(args.out) / "rows", ignore_errors=True)
    window_csv = args.window_csv or (
        None if args.out is None else Path(args.out) / "clip_window.csv"
    )
    if window_csv is not None:
        from mjx_async.motion.io import load_motion_dir

        lengths = {c.name: c.duration_s for c in load_motion_dir(args.motions)}
        write_csv(Path(window_csv), clip_window_rows(result, lengths))
        print(window_csv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
