"""Run one suite row several times in one process and say whether the runs agree.

``mjx-async eval`` is deterministic on CPU (``tests/test_eval_rollout.py``). On a GPU, XLA
may sum with atomics and autotune kernels, so two runs of the same compiled evaluation can
round differently, and a balance the policy only just holds can end in a fall in one run
and not the other. This check measures that: it evaluates the row ``--runs`` times (one
compile: the suite's evaluator is reused) and compares every recorded field bit for bit.

    python -m mjx_async.bench.repeat_check --suite table2 --row "w/ time index" \\
        --policy async3pt=docs/results/policies/student.npz --motions procedural=DIR \\
        --max-clips 60 --max-seconds 10 --num-envs 60 [--no-gpu-deterministic] [--out F.json]

It prints one line per run (time, successes) and a verdict: identical, or which fields
differ, by how much, from which step, and which clips changed outcome. Exit status 0 when
every run is identical to the first, 1 when not, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import ConfigError


@dataclasses.dataclass
class RecordDiff:
    """How a repeated evaluation's record differs from the first run's.

    Attributes:
      identical: every field equal bit for bit (NaN equal to NaN).
      fields: dotted field name -> max abs difference, for the fields that differ.
      first_step: the first control step at which any field differs (-1: none).
      outcome_flips: names of the clips that failed in one run and not the other.
      fail_steps: clip name -> (first run's, this run's) fail step, for the flips.
    """

    identical: bool
    fields: dict[str, float]
    first_step: int
    outcome_flips: list[str]
    fail_steps: dict[str, tuple[int, int]]


def compare_records(first: Any, other: Any) -> RecordDiff:
    """Compare two ``rollout.EvalRecord`` of the same clips (same shapes and names)."""
    if tuple(first.clip_names) != tuple(other.clip_names):
        raise ValueError("the records hold different clips")
    if set(first.fields) != set(other.fields):
        odd = sorted(set(first.fields) ^ set(other.fields))
        raise ValueError(f"the records hold different fields: {odd}")
    fields: dict[str, float] = {}
    first_step = -1
    for key in sorted(first.fields):
        a, b = np.asarray(first.fields[key]), np.asarray(other.fields[key])
        if a.shape != b.shape:
            raise ValueError(f"field {key}: shapes {a.shape} and {b.shape}")
        same = (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b
        if same.all():
            continue
        both = np.isfinite(a) & np.isfinite(b) if a.dtype.kind == "f" else np.ones_like(same)
        diff = np.abs(a.astype(np.float64) - b.astype(np.float64))
        fields[key] = float(diff[both & ~same].max()) if (both & ~same).any() else float("nan")
        steps = np.flatnonzero((~same).reshape(*same.shape[:2], -1).any(axis=(0, 2)))
        if steps.size and (first_step < 0 or steps[0] < first_step):
            first_step = int(steps[0])
    fa, fb = np.asarray(first.failed), np.asarray(other.failed)
    flips = [first.clip_names[i] for i in np.flatnonzero(fa != fb)]
    sa, sb = np.asarray(first.fail_step), np.asarray(other.fail_step)
    fail_steps = {first.clip_names[i]: (int(sa[i]), int(sb[i])) for i in np.flatnonzero(fa != fb)}
    return RecordDiff(not fields, fields, first_step, flips, fail_steps)


def _parser() -> argparse.ArgumentParser:
    from mjx_async.eval.command import add_run_arguments

    p = argparse.ArgumentParser(
        prog="python -m mjx_async.bench.repeat_check",
        description="Evaluate one suite row several times in one process and compare the "
        "runs bit for bit (GPU run-to-run determinism).",
    )
    p.add_argument("--suite", default="table2", help="suite holding the row")
    p.add_argument("--row", default="w/ time index", help="the row's label in that suite")
    p.add_argument("--policy", action="append", default=[], required=True, metavar="[SLOT=]P")
    p.add_argument("--motions", action="append", default=[], required=True, metavar="NAME=DIR")
    p.add_argument("--runs", type=int, default=2, help="evaluations of the row (>= 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-clips", type=int, default=None)
    p.add_argument("--max-seconds", type=float, default=None)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--set", action="append", default=[], metavar="env.FIELD=VALUE")
    add_run_arguments(p)
    p.add_argument("--out", type=Path, default=None, help="write the verdict as JSON here")
    return p


def run(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    args = _parser().parse_args(argv)
    from mjx_async.eval.command import (
        enable_gpu_determinism,
        max_steps_of,
        platform_description,
    )

    if args.gpu_deterministic:
        enable_gpu_determinism()
    if args.runs < 2:
        raise ConfigError(f"--runs must be >= 2, got {args.runs}")
    from mjx_async.eval.policies import parse_policy_args
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import Suite, get_suite, parse_motion_args, run_suite

    suite = get_suite(args.suite)
    rows = [r for r in suite.rows if r.label == args.row]
    if not rows:
        raise ConfigError(
            f"--row {args.row!r} is not a row of {suite.name} "
            f"(rows: {[r.label for r in suite.rows]})"
        )
    settings = EvalSettings(
        seed=args.seed,
        num_envs=args.num_envs,
        max_clips=args.max_clips,
        max_steps=max_steps_of(args.max_seconds),
    )
    named, default = parse_policy_args(args.policy)
    repeated = Suite(suite.name, suite.title, tuple(rows) * args.runs, suite.columns)
    platform = platform_description()
    print(f"repeat_check: {platform}")
    stamps = [time.perf_counter()]
    result = run_suite(
        repeated,
        named,
        default,
        parse_motion_args(args.motions),
        settings,
        env_sets=args.set,
        progress=None,
        on_row=lambda _: stamps.append(time.perf_counter()),
        npz_forward=args.npz_forward,
    )
    sets = list(dict.fromkeys(r.motion_set for r in result.rows))
    by_run: list[list[Any]] = [[] for _ in range(args.runs)]
    for i, r in enumerate(result.rows):  # grouped by set, then by row
        if not r.available:
            raise ConfigError(f"row {args.row!r} is not available: {r.reason}")
        by_run[i % args.runs].append(r)
    runs_out = []
    for k in range(args.runs):
        ok = sum(int(np.sum(~np.asarray(r.record.failed))) for r in by_run[k])
        n = sum(r.record.num_rollouts for r in by_run[k])
        secs = stamps[k + 1] - stamps[k]
        print(f"repeat_check: run {k + 1}: {ok}/{n} rollouts succeed, {secs:.1f} s")
        runs_out.append({"successes": ok, "rollouts": n, "seconds": secs})
    verdicts = []
    for k in range(1, args.runs):
        for a, b in zip(by_run[0], by_run[k], strict=True):
            d = compare_records(a.record, b.record)
            verdicts.append({"run": k + 1, "motion_set": a.motion_set, **dataclasses.asdict(d)})
            if d.identical:
                print(f"repeat_check: run {k + 1} [{a.motion_set}]: identical to run 1")
            else:
                worst = sorted(d.fields.items(), key=lambda kv: -kv[1])[:4]
                print(
                    f"repeat_check: run {k + 1} [{a.motion_set}]: {len(d.fields)} field(s) "
                    f"differ from step {d.first_step} (largest: "
                    + ", ".join(f"{f} {v:.3g}" for f, v in worst)
                    + f"); {len(d.outcome_flips)} clip(s) changed outcome {d.outcome_flips}"
                )
    identical = all(v["identical"] for v in verdicts)
    print(f"repeat_check: {'IDENTICAL' if identical else 'DIFFERENT'} over {args.runs} runs")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            json.dumps(
                {
                    "platform": platform,
                    "argv": list(sys.argv[1:] if argv is None else argv),
                    "motion_sets": sets,
                    "runs": runs_out,
                    "comparisons": verdicts,
                    "identical": identical,
                },
                indent=1,
            )
        )
    return 0 if identical else 1


def main(argv: Sequence[str] | None = None) -> int:
    """``run`` with bad arguments reported in one line and exit status 2."""
    from mjx_async.errors import MjxAsyncError

    try:
        return run(argv)
    except (ConfigError, MjxAsyncError) as e:
        print(f"repeat_check: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
