"""Help texts a new user reads: every train task named, every option and column explained."""

from __future__ import annotations

import argparse

import pytest

from mjx_async.cli import build_parser
from mjx_async.train import presets


def _sub(parser: argparse.ArgumentParser, name: str) -> tuple[argparse.ArgumentParser, str]:
    """The sub-command parser ``name`` of ``parser`` and its one-line summary."""
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    summary = next(c.help for c in action._choices_actions if c.dest == name)
    return action.choices[name], summary or ""


def test_train_summary_names_every_task() -> None:
    _, summary = _sub(build_parser(), "train")
    missing = [t for t in presets.TASKS if t not in summary.replace(",", " ").split()]
    assert not missing, f"`mjx-async --help` train summary leaves out {missing}: {summary!r}"


def test_bench_mpc_has_a_description() -> None:
    bench, _ = _sub(build_parser(), "bench")
    mpc, summary = _sub(bench, "mpc")
    assert summary and mpc.description and "--plans" in mpc.description


def test_render_size_and_accuracy_hold_columns_are_explained() -> None:
    motions, _ = _sub(build_parser(), "motions")
    render, _ = _sub(motions, "render")
    for flag in ("--width", "--height"):
        action = next(a for a in render._actions if flag in a.option_strings)
        assert action.help and "pixels" in action.help, flag
    mpc, _ = _sub(build_parser(), "mpc")
    accuracy, _ = _sub(mpc, "accuracy")
    assert "'hold pos'" in (accuracy.description or "")


def test_checkpoint_env_state_limit_is_a_size_in_mib() -> None:
    parser = build_parser()
    base = ["train", "teacher", "--preset", "quick", "--out", "r"]
    assert parser.parse_args(base).checkpoint_env_state_max_bytes == 64 * 2**20
    args = parser.parse_args([*base, "--checkpoint-env-state-max-mib", "0.5"])
    assert args.checkpoint_env_state_max_bytes == 2**19
    for bad in ("-1", "nan", "lots"):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([*base, "--checkpoint-env-state-max-mib", bad])
        assert exc.value.code == 2, bad
